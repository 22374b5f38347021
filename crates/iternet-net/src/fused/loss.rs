//! SegNet's loss in one pass: bilinear upsampling of the stride-8 scores, log-softmax, masked
//! mean NLL, and the gradient of the low-resolution scores.

use burn::backend::Flex;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops};
use burn::backend::flex::FlexTensor;
use burn::tensor::{DType, Int, Tensor, TensorData};
use rayon::prelude::*;

use super::math::{exp_nonpositive, vectorised_kernel};
use super::{FusedOps, on_flex};
use crate::blocks::resize_bilinear;
use crate::fastconv::{LOSS_SCORES, dims4, flex_tensor, slice_of, values, with_scratch};
use crate::loss::seg_loss;
use burn::backend::Dispatch;

/// Cross-entropy over classes 1..40 (void, class 0, ignored) of `scores` (`[B, 41, h, w]`, any
/// stride) upsampled bilinearly (align-corners) to the size of `labels` (`[B, H, W]`): the
/// value of `seg_loss(resize_bilinear(scores, [H, W]), labels)`, in one pass. A batch without
/// a single labelled pixel gives 0 and no gradient (burn's masked mean would give NaN).
pub fn upsampled_cross_entropy(scores: Tensor<4>, labels: Tensor<3, Int>) -> Tensor<1> {
    let [_, classes, _, _] = scores.dims();
    let [_, h, w] = labels.dims();
    if !on_flex(&scores.device()) || scores.dtype() != DType::F32 || classes > 256 {
        return seg_loss(resize_bilinear(scores, [h, w]), labels);
    }
    let ids: Vec<u8> = labels
        .into_data()
        .convert::<i64>()
        .iter::<i64>()
        .map(|l| {
            assert!(
                (0..classes as i64).contains(&l),
                "label {l} outside the {classes} classes of the scores"
            );
            l as u8
        })
        .collect();
    Tensor::from_dispatch(<Dispatch as FusedOps>::fused_upsampled_cross_entropy(
        scores.into_dispatch(),
        std::sync::Arc::new(ids),
        [h, w],
    ))
}

/// One output sample of 1-D align-corners linear interpolation: the two input samples and the
/// weight of the second (the rule of `blocks::interpolation_matrix`).
#[derive(Clone, Copy)]
struct Tap {
    i0: usize,
    i1: usize,
    t: f32,
}

fn taps(n: usize, m: usize) -> Vec<Tap> {
    (0..m)
        .map(|i| {
            let src = if m > 1 {
                i as f32 * (n - 1) as f32 / (m - 1) as f32
            } else {
                0.0
            };
            let i0 = (src.floor() as usize).min(n - 1);
            Tap {
                i0,
                i1: (i0 + 1).min(n - 1),
                t: src - i0 as f32,
            }
        })
        .collect()
}

vectorised_kernel! {
/// Per image: the summed negative log-likelihood, the number of labelled pixels, and (when
/// asked) the gradient of the *sum* with respect to the image's low-resolution scores.
fn image_cross_entropy(
    scores: &[f32],
    labels: &[u8],
    dims: [usize; 3],
    size: [usize; 2],
    want_grad: bool,
    full: &mut [f32],
) -> (f64, usize, Vec<f32>) {
    let [classes, h, w] = dims;
    let [oh, ow] = size;
    let (ytaps, xtaps) = (taps(h, oh), taps(w, ow));
    let plane = oh * ow;
    // Full-resolution scores, class-major (`full`: scratch of classes·plane values, all
    // written here first): rows first (h × ow), then columns.
    let full = &mut full[..classes * plane];
    let mut rows = vec![0f32; h * ow];
    for c in 0..classes {
        let low = &scores[c * h * w..(c + 1) * h * w];
        for (j, out) in rows.chunks_mut(ow).enumerate() {
            let src = &low[j * w..(j + 1) * w];
            for (o, tap) in out.iter_mut().zip(&xtaps) {
                *o = src[tap.i0] * (1.0 - tap.t) + src[tap.i1] * tap.t;
            }
        }
        let dst = &mut full[c * plane..(c + 1) * plane];
        for (y, tap) in ytaps.iter().enumerate() {
            let (r0, r1) = (&rows[tap.i0 * ow..][..ow], &rows[tap.i1 * ow..][..ow]);
            for ((o, a), b) in dst[y * ow..(y + 1) * ow].iter_mut().zip(r0).zip(r1) {
                *o = a * (1.0 - tap.t) + b * tap.t;
            }
        }
    }
    // Log-softmax per pixel in blocks of pixels (class loops over contiguous rows); `full`
    // becomes softmax − onehot on labelled pixels and 0 on void ones.
    const BLOCK: usize = 256;
    let (mut nll, mut count) = (0f64, 0usize);
    let mut max = [0f32; BLOCK];
    let mut sum = [0f32; BLOCK];
    let mut picked = [0f32; BLOCK];
    for start in (0..plane).step_by(BLOCK) {
        let len = BLOCK.min(plane - start);
        let (max, sum, picked) = (&mut max[..len], &mut sum[..len], &mut picked[..len]);
        let block_labels = &labels[start..start + len];
        max.fill(f32::NEG_INFINITY);
        sum.fill(0.0);
        for c in 0..classes {
            let row = &full[c * plane + start..][..len];
            for (((m, p), &v), &l) in max
                .iter_mut()
                .zip(picked.iter_mut())
                .zip(row)
                .zip(block_labels)
            {
                *m = m.max(v);
                if l as usize == c {
                    *p = v;
                }
            }
        }
        for c in 0..classes {
            let row = &mut full[c * plane + start..][..len];
            for ((v, s), &m) in row.iter_mut().zip(sum.iter_mut()).zip(max.iter()) {
                let e = exp_nonpositive(*v - m);
                *s += e;
                if want_grad {
                    *v = e;
                }
            }
        }
        // `sum` becomes the factor from exp(v − m) to the softmax: 1/Σ, 0 on void pixels.
        for ((s, &l), (&m, &v)) in sum
            .iter_mut()
            .zip(block_labels)
            .zip(max.iter().zip(picked.iter()))
        {
            if l == 0 {
                *s = 0.0;
            } else {
                count += 1;
                nll += (m + s.ln() - v) as f64;
                *s = 1.0 / *s;
            }
        }
        if want_grad {
            for c in 0..classes {
                let row = &mut full[c * plane + start..][..len];
                for (v, &f) in row.iter_mut().zip(sum.iter()) {
                    *v *= f;
                }
            }
            for (i, &l) in block_labels.iter().enumerate() {
                if l != 0 {
                    full[l as usize * plane + start + i] -= 1.0;
                }
            }
        }
    }
    if !want_grad {
        return (nll, count, Vec::new());
    }
    // The adjoint of the upsampling: columns first, then rows.
    let mut grad = vec![0f32; classes * h * w];
    for c in 0..classes {
        let g = &full[c * plane..(c + 1) * plane];
        rows.fill(0.0);
        for (y, tap) in ytaps.iter().enumerate() {
            let src = &g[y * ow..(y + 1) * ow];
            for (o, &v) in rows[tap.i0 * ow..][..ow].iter_mut().zip(src) {
                *o += v * (1.0 - tap.t);
            }
            for (o, &v) in rows[tap.i1 * ow..][..ow].iter_mut().zip(src) {
                *o += v * tap.t;
            }
        }
        let dst = &mut grad[c * h * w..(c + 1) * h * w];
        for (j, row) in rows.chunks(ow).enumerate() {
            let out = &mut dst[j * w..(j + 1) * w];
            for (&v, tap) in row.iter().zip(&xtaps) {
                out[tap.i0] += v * (1.0 - tap.t);
                out[tap.i1] += v * tap.t;
            }
        }
    }
    (nll, count, grad)
}
}

/// The mean loss and, when asked, its gradient with respect to `scores` (`[B, C, h, w]`).
fn cross_entropy(
    scores: &[f32],
    shape: [usize; 4],
    labels: &[u8],
    size: [usize; 2],
    want_grad: bool,
) -> (f32, Vec<f32>) {
    let [b, c, h, w] = shape;
    let (image, pixels) = (c * h * w, size[0] * size[1]);
    assert_eq!(
        labels.len(),
        b * pixels,
        "cross-entropy: {} labels for {b} images of {}×{}",
        labels.len(),
        size[0],
        size[1]
    );
    let per_image: Vec<(f64, usize, Vec<f32>)> = (0..b)
        .into_par_iter()
        .map(|i| {
            with_scratch(&LOSS_SCORES, c * pixels, |full| {
                image_cross_entropy(
                    &scores[i * image..(i + 1) * image],
                    &labels[i * pixels..(i + 1) * pixels],
                    [c, h, w],
                    size,
                    want_grad,
                    full,
                )
            })
        })
        .collect();
    let count: usize = per_image.iter().map(|p| p.1).sum();
    if count == 0 {
        return (0.0, vec![0.0; if want_grad { scores.len() } else { 0 }]);
    }
    let nll: f64 = per_image.iter().map(|p| p.0).sum();
    let scale = 1.0 / count as f32;
    let grad = if want_grad {
        per_image
            .into_iter()
            .flat_map(|p| p.2)
            .map(|g| g * scale)
            .collect()
    } else {
        Vec::new()
    };
    ((nll / count as f64) as f32, grad)
}

pub(super) fn flex_cross_entropy(
    scores: &FlexTensor,
    labels: &[u8],
    size: [usize; 2],
    want_grad: bool,
) -> (FlexTensor, Option<FlexTensor>) {
    let (scores, shape) = values(scores);
    let (loss, grad) = cross_entropy(slice_of(&scores), dims4(&shape), labels, size, want_grad);
    let loss = FlexTensor::from_data(TensorData::new(vec![loss], [1]));
    let grad = want_grad.then(|| FlexTensor::from_data(TensorData::new(grad, shape)));
    (loss, grad)
}

#[derive(Debug)]
pub(super) struct CrossEntropyBackward;

impl Backward<Flex, 1> for CrossEntropyBackward {
    /// The gradient of the loss with respect to the scores, computed with the loss.
    type State = FlexTensor;

    fn backward(self, ops: Ops<FlexTensor, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let upstream = grads.consume::<Flex>(&ops.node);
        let [Some(node)] = ops.parents else {
            return;
        };
        let (upstream, _) = values(&upstream);
        let g = slice_of(&upstream).first().copied().unwrap_or(0.0);
        let (state, shape) = values(&ops.state);
        let grad = slice_of(&state).iter().map(|v| v * g).collect();
        grads.register::<Flex>(node.id, flex_tensor(grad, shape));
    }
}

#[cfg(test)]
mod tests {
    use super::super::max_abs_diff;
    use super::*;
    use burn::tensor::{Device, Distribution};

    /// Loss and gradient equal burn's resize + cross-entropy, with void pixels, at SegNet's
    /// stride 8 and at an odd size.
    #[test]
    fn upsampled_cross_entropy_matches_burn() {
        let device = Device::flex().autodiff();
        for (low, size) in [([3, 41, 12, 16], [96, 128]), ([2, 5, 7, 5], [20, 13])] {
            let scores = Tensor::<4>::random(low, Distribution::Normal(0.0, 2.0), &device);
            // about a fifth of the pixels void (class 0)
            let labels = Tensor::<3, Int>::random(
                [low[0], size[0], size[1]],
                Distribution::Uniform(-(low[1] as f64) / 4.0, low[1] as f64),
                &device,
            )
            .clamp_min(0);
            let a = scores.clone().require_grad();
            let b = scores.require_grad();
            let fused = upsampled_cross_entropy(a.clone(), labels.clone());
            let reference = seg_loss(resize_bilinear(b.clone(), size), labels);
            let (lf, lr) = (
                fused.clone().into_scalar::<f32>(),
                reference.clone().into_scalar::<f32>(),
            );
            assert!(
                (lf - lr).abs() < 1e-5 * lr.abs().max(1.0),
                "loss {lf} vs {lr}"
            );
            // a non-unit upstream gradient
            let ga = a.grad(&fused.mul_scalar(3.0).backward()).expect("grad");
            let gb = b.grad(&reference.mul_scalar(3.0).backward()).expect("grad");
            let scale = gb.clone().abs().max().into_scalar::<f32>();
            assert!(scale > 1e-4, "the reference gradient is not trivially zero");
            let diff = max_abs_diff(ga, gb);
            assert!(
                diff < 1e-5 * scale.max(1.0),
                "gradients differ by {diff} (scale {scale})"
            );
        }
    }

    /// Without autodiff the loss alone; with every pixel void, 0 and a zero gradient.
    #[test]
    fn upsampled_cross_entropy_inference_and_all_void() {
        let device = Device::flex();
        let scores = Tensor::<4>::random([2, 4, 3, 3], Distribution::Normal(0.0, 1.0), &device);
        let labels = Tensor::<3, Int>::random([2, 9, 9], Distribution::Uniform(0.0, 4.0), &device);
        let fused = upsampled_cross_entropy(scores.clone(), labels.clone()).into_scalar::<f32>();
        let reference = seg_loss(resize_bilinear(scores, [9, 9]), labels).into_scalar::<f32>();
        assert!((fused - reference).abs() < 1e-5, "{fused} vs {reference}");

        let device = Device::flex().autodiff();
        let scores = Tensor::<4>::random([2, 4, 3, 3], Distribution::Normal(0.0, 1.0), &device)
            .require_grad();
        let void = Tensor::<3, Int>::zeros([2, 9, 9], &device);
        let loss = upsampled_cross_entropy(scores.clone(), void);
        assert_eq!(loss.clone().into_scalar::<f32>(), 0.0);
        let g = scores.grad(&loss.backward()).expect("grad");
        assert_eq!(g.abs().sum().into_scalar::<f32>(), 0.0);
    }

    #[test]
    #[should_panic(expected = "outside the 4 classes")]
    fn upsampled_cross_entropy_refuses_a_label_beyond_the_classes() {
        let device = Device::flex();
        let scores = Tensor::<4>::zeros([1, 4, 2, 2], &device);
        let labels = Tensor::<3, Int>::full([1, 4, 4], 7, &device);
        let _ = upsampled_cross_entropy(scores, labels);
    }
}
