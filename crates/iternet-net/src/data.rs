//! Training and evaluation samples: dataset frames at a network's input size, with HHA of the
//! ground-truth depth, and the augmentation of training batches (flips, scale crops, colour
//! jitter; DESIGN §5 "Training").

use std::path::Path;

use iternet_core::dataset::{Dataset, FrameRef};
use iternet_core::{DepthMap, Intrinsics, LabelMap, RgbImage, is_valid_depth};
use iternet_geometry::SplitMix64;
use rayon::prelude::*;

use crate::NetError;
use crate::model::hha_of;

/// One frame at a network's input size.
#[derive(Debug, Clone)]
pub struct Sample {
    pub id: FrameRef,
    pub rgb: RgbImage,
    pub depth: DepthMap,
    pub labels: LabelMap,
    /// HHA of the ground-truth depth (present when the loader was asked for it).
    pub hha: Option<RgbImage>,
    /// HHA of the depth the current DepthNet predicts for this frame (seg-ft trains on a mix,
    /// so that SegNet also works with the HHA it gets at test time).
    pub hha_predicted: Option<RgbImage>,
    /// Labels the current SegNet predicts for this frame in IterNet's first iteration (from the
    /// HHA of DepthNet's depth): with `TrainOptions::predicted_labels`, depth-sem and depth-ft
    /// train the semantic branch on a mix, so that it also works with the labels it gets at
    /// test time.
    pub labels_predicted: Option<LabelMap>,
    /// Intrinsics at this size.
    pub intrinsics: Intrinsics,
}

/// Opens a dataset and lists the frames of `split`; an empty split is an error naming the
/// dataset.
pub fn open_split(root: &Path, split: &str) -> Result<(Dataset, Vec<FrameRef>), NetError> {
    let data_err = |cause: String| NetError::Data {
        path: root.to_path_buf(),
        cause,
    };
    let dataset = Dataset::open(root).map_err(|e| data_err(e.to_string()))?;
    let frames = dataset
        .frames(Some(split))
        .map_err(|e| data_err(e.to_string()))?;
    if frames.is_empty() {
        return Err(data_err(format!("split `{split}` has no frames")));
    }
    Ok((dataset, frames))
}

/// Loads every frame of `split` at `[height, width]`; `with_hha` also encodes HHA of the
/// ground-truth depth. Frames without labels are an error (the networks are trained jointly).
pub fn load_split(
    root: &Path,
    split: &str,
    size: [usize; 2],
    with_hha: bool,
) -> Result<Vec<Sample>, NetError> {
    let data_err = |cause: String| NetError::Data {
        path: root.to_path_buf(),
        cause,
    };
    let (dataset, frames) = open_split(root, split)?;
    let [h, w] = size;
    frames
        .par_iter()
        .map(|id| {
            let frame = dataset.load(id).map_err(|e| data_err(e.to_string()))?;
            let labels = frame.labels.ok_or_else(|| {
                data_err(format!("frame {}/{} has no label.png", id.scene, id.view))
            })?;
            let intrinsics = frame.camera.intrinsics.scaled_to(w, h);
            let depth = frame.depth.resize_nearest(w, h);
            let hha = if with_hha {
                Some(hha_of(&depth, &intrinsics)?)
            } else {
                None
            };
            Ok(Sample {
                id: id.clone(),
                rgb: frame.rgb.resized(w, h),
                depth,
                labels: labels.resize_nearest(w, h),
                hha,
                hha_predicted: None,
                labels_predicted: None,
                intrinsics,
            })
        })
        .collect()
}

/// The largest zoom of the training crops unless a run sets its own (every run before the
/// option used it).
pub const DEFAULT_MAX_ZOOM: f64 = 1.25;

/// The largest zooms a run may ask for (a crop of at least half the image).
pub const MAX_ZOOM_RANGE: std::ops::RangeInclusive<f64> = 1.0..=2.0;

/// Random augmentation of one training sample, reproducible from `seed`:
/// horizontal flip (p = ½), a crop of scale s ∈ [1, `max_zoom`] (1.25 unless a run asks for
/// more: [`DEFAULT_MAX_ZOOM`]) resized back to the input size
/// (the depth stays metric and the intrinsics follow the crop: the focal length grows by s,
/// so the canonical-camera target of [`crate::camera`] shrinks by s, as Eigen et al. divide
/// depth by s), brightness / contrast / saturation jitter of ±20 %, and with
/// `camera_effects` the effects of real photos ([`crate::photo::camera_effects`]).
pub fn augment(sample: &Sample, seed: u64, camera_effects: bool, max_zoom: f32) -> Sample {
    let mut rng = SplitMix64::new(seed);
    let (w, h) = sample.rgb.size();
    let s = 1.0 + (max_zoom - 1.0) * rng.unit() as f32;
    let (cw, ch) = (w as f32 / s, h as f32 / s);
    let x0 = rng.unit() as f32 * (w as f32 - cw);
    let y0 = rng.unit() as f32 * (h as f32 - ch);
    let window = [x0, y0, cw, ch];
    let flip = rng.unit() < 0.5;
    let mut rgb = sample.rgb.crop_resize(window, w, h);
    let mut depth = sample
        .depth
        .crop_resize_nearest(window, w, h)
        .map(|&d| if is_valid_depth(d) { d } else { 0.0 });
    let mut intrinsics = crop_intrinsics(&sample.intrinsics, window, w, h);
    let mut labels = sample.labels.crop_resize_nearest(window, w, h);
    let mut hha = sample.hha.as_ref().map(|x| x.crop_resize(window, w, h));
    let mut hha_predicted = sample
        .hha_predicted
        .as_ref()
        .map(|x| x.crop_resize(window, w, h));
    let mut labels_predicted = sample
        .labels_predicted
        .as_ref()
        .map(|x| x.crop_resize_nearest(window, w, h));
    if flip {
        rgb = rgb.flipped_horizontal();
        depth = depth.flipped_horizontal();
        labels = labels.flipped_horizontal();
        hha = hha.map(|x| x.flipped_horizontal());
        hha_predicted = hha_predicted.map(|x| x.flipped_horizontal());
        labels_predicted = labels_predicted.map(|x| x.flipped_horizontal());
        intrinsics.cx = (w as f64 - 1.0) - intrinsics.cx;
    }
    let brightness = 0.8 + 0.4 * rng.unit() as f32;
    let contrast = 0.8 + 0.4 * rng.unit() as f32;
    let saturation = 0.8 + 0.4 * rng.unit() as f32;
    let mean = rgb.data.iter().map(iternet_core::luma).sum::<f32>() / rgb.len().max(1) as f32;
    for p in &mut rgb.data {
        let y = iternet_core::luma(p);
        for c in p.iter_mut() {
            let v = y + (*c as f32 - y) * saturation;
            let v = mean + (v - mean) * contrast;
            *c = (v * brightness).round().clamp(0.0, 255.0) as u8;
        }
    }
    if camera_effects {
        rgb =
            crate::photo::camera_effects(&rgb, &mut SplitMix64::new(seed ^ 0x00ca_3e2a_effe_c75e));
    }
    Sample {
        id: sample.id.clone(),
        rgb,
        depth,
        labels,
        hha,
        hha_predicted,
        labels_predicted,
        intrinsics,
    }
}

/// The intrinsics of the window `[x0, y0, w, h]` of an image (pixel centres at integer
/// coordinates, as `crop_resize` samples) resized to `out_w × out_h`.
pub fn crop_intrinsics(k: &Intrinsics, window: [f32; 4], out_w: usize, out_h: usize) -> Intrinsics {
    let [x0, y0, cw, ch] = window.map(f64::from);
    let (sx, sy) = (out_w as f64 / cw, out_h as f64 / ch);
    Intrinsics {
        fx: k.fx * sx,
        fy: k.fy * sy,
        cx: (k.cx + 0.5 - x0) * sx - 0.5,
        cy: (k.cy + 0.5 - y0) * sy - 0.5,
        width: out_w,
        height: out_h,
    }
}

/// A permutation of `0..n` from `seed` (Fisher–Yates).
pub fn shuffled(n: usize, seed: u64) -> Vec<usize> {
    let mut rng = SplitMix64::new(seed);
    let mut v: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        v.swap(i, rng.below(i + 1));
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Sample {
        let (w, h) = (64, 48);
        Sample {
            id: FrameRef {
                scene: "000000".into(),
                view: "00".into(),
            },
            rgb: RgbImage::filled(w, h, [120, 110, 100]),
            depth: DepthMap::filled(w, h, 2.0),
            labels: LabelMap::filled(w, h, 1),
            hha: None,
            hha_predicted: None,
            labels_predicted: None,
            intrinsics: Intrinsics::from_horizontal_fov(w, h, 60f64.to_radians()),
        }
    }

    /// The crop zoom is drawn from 1..max_zoom and the focal length follows it; a wider range
    /// reaches zooms the default never does, and at the default the draw is what every run
    /// before the option drew (the same seed gives the same crop).
    #[test]
    fn crops_zoom_within_their_range_and_the_focal_follows() {
        let s = sample();
        let zooms = |max: f32| -> Vec<f64> {
            (0..200)
                .map(|seed| augment(&s, seed, false, max).intrinsics.fx / s.intrinsics.fx)
                .collect()
        };
        let (default, wide) = (zooms(DEFAULT_MAX_ZOOM as f32), zooms(1.6));
        let max = |z: &[f64]| z.iter().cloned().fold(f64::MIN, f64::max);
        let min = |z: &[f64]| z.iter().cloned().fold(f64::MAX, f64::min);
        assert!(min(&default) >= 1.0 - 1e-9 && max(&default) <= 1.25 + 1e-6);
        assert!(max(&default) > 1.2, "{}", max(&default));
        assert!(
            max(&wide) > 1.5 && max(&wide) <= 1.6 + 1e-6,
            "{}",
            max(&wide)
        );
        // Same seed, same fraction of the range: the default's draw of the formula before it.
        for (d, w) in default.iter().zip(&wide) {
            assert!(
                ((d - 1.0) / 0.25 - (w - 1.0) / 0.6).abs() < 1e-4,
                "{d} vs {w}"
            );
        }
        // The metric depth is untouched by the crop (the canonical target shrinks instead).
        let out = augment(&s, 3, false, 1.6);
        assert!(out.depth.data.iter().all(|&d| d == 2.0));
    }
}
