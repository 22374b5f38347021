//! The continuous CRF's bilateral message as a weighted window sum, with its gradients.

use burn::backend::Dispatch;
use burn::backend::Flex;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops};
use burn::backend::flex::FlexTensor;
use burn::tensor::{DType, Tensor};
use rayon::prelude::*;

use super::{FusedOps, on_flex};
use crate::fastconv::{dims4, flex_tensor, slice_of, values};

/// `out[b, 0, p] = Σ_t weights[b, t, p] · x[b, 0, p + offset_t]` for `x` `[B, 1, H, W]` and
/// `weights` `[B, k², H·W]`, the taps of a k×k window with dilation `dilation` in row-major
/// order (zero outside the image): the value of `(unfold4d(x) * weights).sum_dim(1)` with
/// `unfold4d`'s padding `(k/2)·dilation`.
pub fn window_sum(x: Tensor<4>, weights: Tensor<3>, window: usize, dilation: usize) -> Tensor<4> {
    let [b, _, h, w] = x.dims();
    if !on_flex(&x.device()) || x.dtype() != DType::F32 {
        let half = window / 2;
        let geometry = crate::fastconv::ConvGeometry {
            stride: [1, 1],
            padding: [half * dilation; 2],
            dilation: [dilation; 2],
        };
        let taps = crate::fastconv::unfold4d(x, [window, window], geometry);
        return (taps * weights).sum_dim(1).reshape([b, 1, h, w]);
    }
    Tensor::from_dispatch(<Dispatch as FusedOps>::fused_window_sum(
        x.into_dispatch(),
        weights.into_dispatch(),
        window,
        dilation,
    ))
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
    /// Per tap: the row and column offset, and the output rows / columns `[lo, hi)` whose
    /// source pixel is inside the image.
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
}

pub(super) fn window_sum_forward(x: &[f32], weights: &[f32], d: WindowDims) -> Vec<f32> {
    let plane = d.h * d.w;
    let taps = d.taps();
    let mut out = vec![0f32; d.b * plane];
    if out.is_empty() {
        return out;
    }
    out.par_chunks_mut(plane).enumerate().for_each(|(b, o)| {
        let img = &x[b * plane..(b + 1) * plane];
        for (t, &(dy, dx, [y0, y1, x0, x1])) in taps.iter().enumerate() {
            let wt = &weights[(b * taps.len() + t) * plane..][..plane];
            for y in y0..y1 {
                let sy = (y as isize + dy) as usize;
                let src = &img[sy * d.w..(sy + 1) * d.w];
                let row = y * d.w;
                let sx0 = (x0 as isize + dx) as usize;
                for ((o, &wv), &v) in o[row + x0..row + x1]
                    .iter_mut()
                    .zip(&wt[row + x0..row + x1])
                    .zip(&src[sx0..sx0 + (x1 - x0)])
                {
                    *o += wv * v;
                }
            }
        }
    });
    out
}

/// Gradients of the window sum: of `x` (`dx[p + offset_t] += w[t, p] · g[p]`) and, when asked,
/// of the weights (`dw[t, p] = g[p] · x[p + offset_t]`).
fn window_sum_backward(
    x: &[f32],
    weights: &[f32],
    grad: &[f32],
    d: WindowDims,
    want_weights: bool,
) -> (Vec<f32>, Vec<f32>) {
    let plane = d.h * d.w;
    let taps = d.taps();
    let k2 = taps.len();
    let mut dx = vec![0f32; d.b * plane];
    let mut dw = vec![0f32; if want_weights { weights.len() } else { 0 }];
    if dx.is_empty() {
        return (dx, dw);
    }
    let dw_chunks: Vec<Option<&mut [f32]>> = if want_weights {
        dw.chunks_mut(k2 * plane).map(Some).collect()
    } else {
        (0..d.b).map(|_| None).collect()
    };
    dx.par_chunks_mut(plane)
        .zip(dw_chunks)
        .enumerate()
        .for_each(|(b, (dxi, mut dwi))| {
            let img = &x[b * plane..(b + 1) * plane];
            let g = &grad[b * plane..(b + 1) * plane];
            for (t, &(dy, dx_off, [y0, y1, x0, x1])) in taps.iter().enumerate() {
                let wt = &weights[(b * k2 + t) * plane..][..plane];
                for y in y0..y1 {
                    let sy = (y as isize + dy) as usize;
                    let row = y * d.w;
                    let sx0 = (x0 as isize + dx_off) as usize;
                    let n = x1 - x0;
                    for ((o, &wv), &gv) in dxi[sy * d.w + sx0..][..n]
                        .iter_mut()
                        .zip(&wt[row + x0..row + x1])
                        .zip(&g[row + x0..row + x1])
                    {
                        *o += wv * gv;
                    }
                    if let Some(dwi) = dwi.as_deref_mut() {
                        let dst = &mut dwi[t * plane + row + x0..][..n];
                        for ((o, &gv), &v) in dst
                            .iter_mut()
                            .zip(&g[row + x0..row + x1])
                            .zip(&img[sy * d.w + sx0..][..n])
                        {
                            *o = gv * v;
                        }
                    }
                }
            }
        });
    (dx, dw)
}

pub(super) fn window_dims(x: &[usize], weights: &[usize], k: usize, d: usize) -> WindowDims {
    let [b, c, h, w] = dims4(x);
    assert!(
        c == 1 && weights == [b, k * k, h * w],
        "window sum: input {x:?} and weights {weights:?} for a {k}×{k} window"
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
        let (dx, dw) = window_sum_backward(
            slice_of(&x),
            slice_of(&wt),
            slice_of(&grad),
            d,
            pw.is_some(),
        );
        if let Some(node) = px {
            grads.register::<Flex>(node.id, flex_tensor(dx, vec![d.b, 1, d.h, d.w]));
        }
        if let Some(node) = pw {
            grads.register::<Flex>(node.id, flex_tensor(dw, vec![d.b, d.k * d.k, d.h * d.w]));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::max_abs_diff;
    use super::*;
    use burn::tensor::{Device, Distribution};

    /// The window sum equals unfold × weights → sum (values and both gradients), with a
    /// dilation that puts taps outside the image.
    #[test]
    fn window_sum_matches_unfold() {
        let device = Device::flex().autodiff();
        for (shape, k, d) in [([2, 1, 9, 11], 5, 2), ([1, 1, 4, 3], 3, 3)] {
            let [b, _, h, w] = shape;
            let x = Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device);
            let wt =
                Tensor::<3>::random([b, k * k, h * w], Distribution::Uniform(0.0, 1.0), &device);
            let (xa, wa) = (x.clone().require_grad(), wt.clone().require_grad());
            let (xb, wb) = (x.require_grad(), wt.require_grad());
            let ours = window_sum(xa.clone(), wa.clone(), k, d);
            let half = k / 2;
            let geometry = crate::fastconv::ConvGeometry {
                stride: [1, 1],
                padding: [half * d; 2],
                dilation: [d; 2],
            };
            let theirs = (crate::fastconv::unfold4d(xb.clone(), [k, k], geometry) * wb.clone())
                .sum_dim(1)
                .reshape([b, 1, h, w]);
            assert!(
                max_abs_diff(ours.clone(), theirs.clone()) < 1e-5,
                "values differ"
            );
            let g = Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device);
            let ga = (ours * g.clone()).sum().backward();
            let gb = (theirs * g).sum().backward();
            assert!(
                max_abs_diff(xa.grad(&ga).unwrap(), xb.grad(&gb).unwrap()) < 1e-5,
                "dx"
            );
            let dw: f32 = (wa.grad(&ga).unwrap() - wb.grad(&gb).unwrap())
                .abs()
                .max()
                .into_scalar();
            assert!(dw < 1e-5, "dw differs by {dw}");
        }
    }
}
