//! Conversions between the project's images and network tensors.

use burn::tensor::{Device, Int, Tensor, TensorData};
use iternet_core::{DepthMap, ImageBuf, LabelMap};

use crate::preset::NUM_LABELS;

/// ImageNet channel means and deviations (0..1 scale) the RGB inputs are normalised with.
const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Planar `[B, 3, H, W]` values of equally sized 8-bit images, through `f` per channel value.
fn planar(images: &[&ImageBuf<[u8; 3]>], f: impl Fn(usize, u8) -> f32) -> (Vec<f32>, [usize; 4]) {
    let (w, h) = images[0].size();
    let mut out = Vec::with_capacity(images.len() * 3 * w * h);
    for img in images {
        assert_eq!(img.size(), (w, h), "batch images must share one size");
        for c in 0..3 {
            out.extend(img.data.iter().map(|p| f(c, p[c])));
        }
    }
    (out, [images.len(), 3, h, w])
}

/// Normalised RGB network input `[B, 3, H, W]`.
pub fn normalise_rgb(images: &[&ImageBuf<[u8; 3]>], device: &Device) -> Tensor<4> {
    let (v, shape) = planar(images, |c, x| (x as f32 / 255.0 - MEAN[c]) / STD[c]);
    Tensor::from_data(TensorData::new(v, shape), device)
}

/// Colour guidance `[B, 3, H, W]` on the 0..255 scale (CRF bilateral term).
pub fn colour_guidance(images: &[&ImageBuf<[u8; 3]>], device: &Device) -> Tensor<4> {
    let (v, shape) = planar(images, |_, x| x as f32);
    Tensor::from_data(TensorData::new(v, shape), device)
}

/// HHA input `[B, 3, H, W]`, centred: `(x/255 − 0.5) / 0.25`.
pub fn hha_input(images: &[&ImageBuf<[u8; 3]>], device: &Device) -> Tensor<4> {
    let (v, shape) = planar(images, |_, x| (x as f32 / 255.0 - 0.5) / 0.25);
    Tensor::from_data(TensorData::new(v, shape), device)
}

/// Depth targets `[B, 1, H, W]` (invalid pixels as 0) and the valid mask (1/0) of the same shape.
pub fn depth_target(maps: &[&DepthMap], device: &Device) -> (Tensor<4>, Tensor<4>) {
    let (w, h) = maps[0].size();
    let mut depth = Vec::with_capacity(maps.len() * w * h);
    let mut mask = Vec::with_capacity(maps.len() * w * h);
    for m in maps {
        for &d in &m.data {
            let ok = iternet_core::is_valid_depth(d);
            depth.push(if ok { d } else { 0.0 });
            mask.push(if ok { 1.0 } else { 0.0 });
        }
    }
    let shape = [maps.len(), 1, h, w];
    (
        Tensor::from_data(TensorData::new(depth, shape), device),
        Tensor::from_data(TensorData::new(mask, shape), device),
    )
}

/// Label ids `[B, H, W]`.
pub fn label_ids(maps: &[&LabelMap], device: &Device) -> Tensor<3, Int> {
    let (w, h) = maps[0].size();
    let v: Vec<i64> = maps
        .iter()
        .flat_map(|m| m.data.iter().map(|&l| l as i64))
        .collect();
    Tensor::from_data(TensorData::new(v, [maps.len(), h, w]), device)
}

/// One-hot `[B, 41, H, W]` of label ids `[B, H, W]`.
pub fn one_hot(labels: Tensor<3, Int>) -> Tensor<4> {
    labels.one_hot_fill::<4>(NUM_LABELS, 1.0, 0.0, 1).float()
}

/// A tensor's values (row-major) and shape.
pub fn to_floats<const D: usize>(t: Tensor<D>) -> (Vec<f32>, [usize; D]) {
    let dims = t.dims();
    let v = t
        .into_data()
        .convert::<f32>()
        .try_into_vec()
        .expect("f32 tensor");
    (v, dims)
}

/// A tensor of `dims` from row-major values.
pub fn from_floats<const D: usize>(v: Vec<f32>, dims: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(v, dims), device)
}

/// Depth maps from a `[B, 1, H, W]` tensor (values clamped to ≥ 1 mm).
pub fn to_depth_maps(t: Tensor<4>) -> Vec<DepthMap> {
    let [b, _, h, w] = t.dims();
    let v: Vec<f32> = t
        .into_data()
        .convert::<f32>()
        .try_into_vec()
        .expect("f32 tensor");
    v.chunks(h * w)
        .take(b)
        .map(|c| ImageBuf::from_vec(w, h, c.iter().map(|&d| d.max(1e-3)).collect()).expect("size"))
        .collect()
}

/// SegNet's confidence in the labels [`to_label_maps`] gives: the softmax probability of the
/// winning class among classes 1..40, `[B, 1, H, W]` from scores `[B, 41, H, W]`.
pub fn label_confidence(scores: Tensor<4>) -> Tensor<4> {
    let [b, c, h, w] = scores.dims();
    let scores = scores.slice([0..b, 1..c, 0..h, 0..w]);
    burn::tensor::activation::softmax(scores, 1).max_dim(1)
}

/// Labels (argmax over classes 1..40; void is never predicted) from scores `[B, 41, H, W]`.
pub fn to_label_maps(scores: Tensor<4>) -> Vec<LabelMap> {
    let [b, c, h, w] = scores.dims();
    let scores = scores.slice([0..b, 1..c, 0..h, 0..w]);
    let ids: Vec<i64> = scores
        .argmax(1)
        .into_data()
        .convert::<i64>()
        .try_into_vec()
        .expect("int tensor");
    ids.chunks(h * w)
        .take(b)
        .map(|c| {
            ImageBuf::from_vec(w, h, c.iter().map(|&i| (i + 1) as u8).collect()).expect("size")
        })
        .collect()
}
