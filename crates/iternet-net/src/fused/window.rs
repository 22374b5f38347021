//! The continuous CRF's bilateral message as a weighted window sum, with its gradients.

use burn::backend::Dispatch;
use burn::backend::Flex;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops};
use burn::backend::flex::FlexTensor;
use burn::tensor::{DType, Tensor};
use rayon::prelude::*;

use super::math::vectorised_kernel;
use super::{FusedOps, on_flex};
use crate::fastconv::{dims4, flex_tensor, slice_of, values};

/// The message of a symmetric window: `out[p] = Σ_q w(p, q) · x[q]` over the taps `q = p + o`
/// of a k×k window with dilation `dilation` (zero outside the image), `w(p, q) = w(q, p)`.
/// `x` is `[B, 1, H, W]`; `weights` `[B, (k²−1)/2, H·W]` holds, for each tap `o` before the
/// centre in row-major order, `w(p, p + o)` at `p` — the opposite tap's weight at `p` is the
/// one stored at `p − o`, so half the taps carry the whole window (the CRF's bilateral weights,
/// a spatial Gaussian times a range kernel, are symmetric; the centre tap is 0). The operator
/// is symmetric, so its gradient with respect to `x` is the same window sum of the output's
/// gradient.
pub fn window_sum(x: Tensor<4>, weights: Tensor<3>, window: usize, dilation: usize) -> Tensor<4> {
    if !on_flex(&x.device()) || x.dtype() != DType::F32 {
        return window_sum_reference(x, weights, window, dilation);
    }
    Tensor::from_dispatch(<Dispatch as FusedOps>::fused_window_sum(
        x.into_dispatch(),
        weights.into_dispatch(),
        window,
        dilation,
    ))
}

/// [`window_sum`] as burn operations: the full k² weights from the half (the opposite tap's
/// weight is the stored one shifted by the tap's offset), then `unfold` × weights → sum.
pub fn window_sum_reference(
    x: Tensor<4>,
    weights: Tensor<3>,
    window: usize,
    dilation: usize,
) -> Tensor<4> {
    let [b, _, h, w] = x.dims();
    let d = WindowDims {
        b,
        h,
        w,
        k: window,
        d: dilation,
    };
    let half: Vec<f32> = weights
        .clone()
        .into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32 weights");
    let full = full_weights(&half, d);
    let full = Tensor::<3>::from_data(
        burn::tensor::TensorData::new(full, [b, window * window, h * w]),
        &weights.device(),
    );
    let geometry = crate::fastconv::ConvGeometry {
        stride: [1, 1],
        padding: [(window / 2) * dilation; 2],
        dilation: [dilation; 2],
    };
    let taps = crate::fastconv::unfold4d(x, [window, window], geometry);
    (taps * full).sum_dim(1).reshape([b, 1, h, w])
}

/// All k² taps' weights `[B, k², H·W]` of a symmetric window from the half `[B, (k²−1)/2, H·W]`.
fn full_weights(half: &[f32], d: WindowDims) -> Vec<f32> {
    let (plane, k2) = (d.h * d.w, d.k * d.k);
    let taps = d.taps();
    let nh = d.half_taps();
    let mut full = vec![0f32; d.b * k2 * plane];
    for b in 0..d.b {
        for (t, &(dy, dx, [y0, y1, x0, x1])) in taps[..nh].iter().enumerate() {
            let src = &half[(b * nh + t) * plane..][..plane];
            let opposite = k2 - 1 - t;
            for y in y0..y1 {
                for x in x0..x1 {
                    let p = y * d.w + x;
                    let q = ((y as isize + dy) as usize) * d.w + (x as isize + dx) as usize;
                    full[(b * k2 + t) * plane + p] = src[p];
                    full[(b * k2 + opposite) * plane + q] = src[p];
                }
            }
        }
    }
    full
}

/// Sizes of a window sum: images, rows, columns, window taps per side, dilation.
#[derive(Clone, Copy, Debug)]
pub(super) struct WindowDims {
    pub(super) b: usize,
    pub(super) h: usize,
    pub(super) w: usize,
    pub(super) k: usize,
    pub(super) d: usize,
}

impl WindowDims {
    /// Per tap, in row-major order: the row and column offset, and the output rows / columns
    /// `[lo, hi)` whose source pixel is inside the image.
    fn taps(&self) -> Vec<(isize, isize, [usize; 4])> {
        let half = (self.k / 2) as isize;
        let d = self.d as isize;
        let range = |off: isize, n: usize| {
            let lo = (-off).clamp(0, n as isize) as usize;
            let hi = (n as isize - off).clamp(0, n as isize) as usize;
            (lo, hi.max(lo))
        };
        let mut out = Vec::with_capacity(self.k * self.k);
        for ty in 0..self.k as isize {
            for tx in 0..self.k as isize {
                let (dy, dx) = ((ty - half) * d, (tx - half) * d);
                let (y0, y1) = range(dy, self.h);
                let (x0, x1) = range(dx, self.w);
                out.push((dy, dx, [y0, y1, x0, x1]));
            }
        }
        out
    }

    /// The stored taps: those before the centre.
    fn half_taps(&self) -> usize {
        (self.k * self.k) / 2
    }
}

/// `out = W x` for the symmetric window `W` of [`window_sum`] (also its gradient: `Wᵀ = W`).
pub(super) fn window_sum_forward(x: &[f32], weights: &[f32], d: WindowDims) -> Vec<f32> {
    let plane = d.h * d.w;
    let taps = d.taps();
    let nh = d.half_taps();
    let mut out = vec![0f32; d.b * plane];
    if out.is_empty() {
        return out;
    }
    out.par_chunks_mut(plane).enumerate().for_each(|(b, o)| {
        let img = &x[b * plane..(b + 1) * plane];
        let wb = &weights[b * nh * plane..][..nh * plane];
        window_image(o, img, wb, &taps[..nh], d)
    });
    out
}

vectorised_kernel! {
/// One image's window sum `o += W img` over the stored half of the taps (`weights` `[nh,
/// plane]`).
fn window_image(
    o: &mut [f32],
    img: &[f32],
    weights: &[f32],
    taps: &[(isize, isize, [usize; 4])],
    d: WindowDims,
) {
    let plane = d.h * d.w;
    for (t, &(dy, dx, [y0, y1, x0, x1])) in taps.iter().enumerate() {
        let wt = &weights[t * plane..][..plane];
        let n = x1 - x0;
        for y in y0..y1 {
            let (p, q) = (
                y * d.w + x0,
                ((y as isize + dy) as usize) * d.w + (x0 as isize + dx) as usize,
            );
            let wr = &wt[p..p + n];
            // out[p] += w(p, p+o)·x[p+o] ; out[p+o] += w(p, p+o)·x[p]
            for ((v, &wv), &s) in o[p..p + n].iter_mut().zip(wr).zip(&img[q..q + n]) {
                *v += wv * s;
            }
            for ((v, &wv), &s) in o[q..q + n].iter_mut().zip(wr).zip(&img[p..p + n]) {
                *v += wv * s;
            }
        }
    }
}
}

/// The gradient of the stored weights: `dw[t, p] = g[p]·x[p+o] + g[p+o]·x[p]`.
fn window_sum_weight_grad(x: &[f32], grad: &[f32], d: WindowDims) -> Vec<f32> {
    let plane = d.h * d.w;
    let taps = d.taps();
    let nh = d.half_taps();
    let mut dw = vec![0f32; d.b * nh * plane];
    if dw.is_empty() {
        return dw;
    }
    dw.par_chunks_mut(nh * plane)
        .enumerate()
        .for_each(|(b, dwb)| {
            let (img, g) = (
                &x[b * plane..(b + 1) * plane],
                &grad[b * plane..(b + 1) * plane],
            );
            for (t, &(dy, dx, [y0, y1, x0, x1])) in taps[..nh].iter().enumerate() {
                let n = x1 - x0;
                for y in y0..y1 {
                    let (p, q) = (
                        y * d.w + x0,
                        ((y as isize + dy) as usize) * d.w + (x0 as isize + dx) as usize,
                    );
                    for (i, o) in dwb[t * plane + p..][..n].iter_mut().enumerate() {
                        *o = g[p + i] * img[q + i] + g[q + i] * img[p + i];
                    }
                }
            }
        });
    dw
}

pub(super) fn window_dims(x: &[usize], weights: &[usize], k: usize, d: usize) -> WindowDims {
    let [b, c, h, w] = dims4(x);
    assert!(
        k % 2 == 1 && c == 1 && weights == [b, (k * k) / 2, h * w],
        "window sum: input {x:?} and weights {weights:?} for a symmetric {k}×{k} window"
    );
    WindowDims { b, h, w, k, d }
}

#[derive(Debug)]
pub(super) struct WindowSumBackward;

impl Backward<Flex, 2> for WindowSumBackward {
    /// The input and the weights (contiguous), the sizes.
    type State = (FlexTensor, FlexTensor, WindowDims);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let (x, wt, d) = ops.state;
        let (grad, _) = values(&grad);
        let [px, pw] = ops.parents;
        if let Some(node) = px {
            let dx = window_sum_forward(slice_of(&grad), slice_of(&wt), d);
            grads.register::<Flex>(node.id, flex_tensor(dx, vec![d.b, 1, d.h, d.w]));
        }
        if let Some(node) = pw {
            let dw = window_sum_weight_grad(slice_of(&x), slice_of(&grad), d);
            grads.register::<Flex>(
                node.id,
                flex_tensor(dw, vec![d.b, d.half_taps(), d.h * d.w]),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::max_abs_diff;
    use super::*;
    use burn::tensor::{Device, Distribution};

    /// The symmetric window sum equals unfold × the full weights → sum (values and both
    /// gradients), with a dilation that puts taps outside the image; the full weights from the
    /// half are symmetric (w(p, q) = w(q, p)).
    #[test]
    fn window_sum_matches_unfold() {
        let device = Device::flex().autodiff();
        for (shape, k, d) in [
            ([2, 1, 9, 11], 5, 2),
            ([1, 1, 4, 3], 3, 3),
            ([1, 1, 6, 7], 3, 1),
        ] {
            let [b, _, h, w] = shape;
            let nh = (k * k) / 2;
            let x = Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device);
            let wt = Tensor::<3>::random([b, nh, h * w], Distribution::Uniform(0.0, 1.0), &device);
            let (xa, wa) = (x.clone().require_grad(), wt.clone().require_grad());
            let ours = window_sum(xa.clone(), wa.clone(), k, d);
            // the reference: full weights (constant), unfold, sum
            let dims = WindowDims { b, h, w, k, d };
            let half: Vec<f32> = wt.clone().into_data().try_to_vec().unwrap();
            let full = full_weights(&half, dims);
            let offsets = dims.taps();
            for t in 0..k * k {
                let (dy, dx, [y0, y1, x0, x1]) = offsets[t];
                for y in y0..y1 {
                    for xx in x0..x1 {
                        let p = y * w + xx;
                        let q = ((y as isize + dy) as usize) * w + (xx as isize + dx) as usize;
                        let back = k * k - 1 - t;
                        assert_eq!(full[t * h * w + p], full[back * h * w + q], "symmetric");
                    }
                }
            }
            let xb = x.require_grad();
            let reference = window_sum_reference(xb.clone(), wt, k, d);
            assert!(
                max_abs_diff(ours.clone(), reference.clone()) < 1e-5,
                "values differ"
            );
            let g = Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device);
            let ga = (ours * g.clone()).sum().backward();
            let gb = (reference * g.clone()).sum().backward();
            assert!(
                max_abs_diff(xa.grad(&ga).unwrap(), xb.grad(&gb).unwrap()) < 1e-5,
                "dx"
            );
            // dw against a finite difference of one stored weight per tap
            let dw = wa
                .grad(&ga)
                .unwrap()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap();
            for t in 0..nh {
                let p = (t * 7 + 3) % (h * w);
                let eps = 1e-2;
                let mut bumped = half.clone();
                bumped[t * h * w + p] += eps;
                let bumped = Tensor::<3>::from_data(
                    burn::tensor::TensorData::new(bumped, [b, nh, h * w]),
                    &device,
                );
                let f = |wts: Tensor<3>| -> f32 {
                    (window_sum(xa.clone().detach(), wts, k, d) * g.clone())
                        .sum()
                        .into_scalar()
                };
                let numeric = (f(bumped)
                    - f(Tensor::from_data(
                        burn::tensor::TensorData::new(half.clone(), [b, nh, h * w]),
                        &device,
                    )))
                    / eps;
                assert!(
                    (numeric - dw[t * h * w + p]).abs() < 1e-2,
                    "dw tap {t}: {numeric} vs {}",
                    dw[t * h * w + p]
                );
            }
        }
    }
}
