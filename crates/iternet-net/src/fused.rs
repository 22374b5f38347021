//! Fused training operations with hand-written backward passes (a burn backend extension on Flex
//! and `Autodiff<Flex>`, as [`crate::fastconv`]).
//!
//! burn 0.22 runs each tensor operation as its own pass over memory with a fresh result and an
//! autodiff node. At SegNet's small working sizes that per-operation cost, not arithmetic,
//! dominates a training step (issue #11, item 4). Written as one pass each:
//!
//! - [`upsampled_cross_entropy`]: SegNet's loss — its stride-8 class scores upsampled bilinearly
//!   to the label map (align-corners, as [`crate::blocks::resize_bilinear`]), log-softmax over
//!   the 41 classes, the mean negative log-likelihood over non-void pixels (DESIGN §5, the paper's
//!   cross-entropy, §IV-A). The full-resolution scores are never stored: the gradient with
//!   respect to the low-resolution scores, `Uᵀ (softmax − onehot) / N`, is computed with the
//!   loss and kept until the backward pass. As a graph of burn operations (matmul ×2,
//!   transposes, permute, log-softmax, gather, mask, mean) the same loss took a quarter of a
//!   SegNet training step.
//!
//! - [`max_pool2x2`] and [`unpool`]: 2×2 max pooling that records each cell's argmax (its flat
//!   index in the input plane, burn's convention) and the SegNet unpooling that scatters back to
//!   those positions; their gradients are a scatter and a gather at the same indices. burn-flex
//!   pools through its generic 3-D kernel and differentiates unpooling as a scatter of a zero map.
//!
//! - [`batch_norm_relu_train`]: batch normalisation with the batch's statistics followed by
//!   ReLU, the training-time half of every conv + BN + ReLU layer ([`crate::blocks::ConvBnRelu`]):
//!   statistics, normalisation and the ReLU in two passes, the backward pass in two more
//!   (burn-flex computes the statistics through transposed copies and differentiates BN and
//!   ReLU as separate operations).
//!
//! - [`lstm_recurrence`]: the LSTM recurrence of SegNet's context scans over all steps of all
//!   sequences (forward) and its backpropagation through time (backward). As burn operations
//!   each step was a dozen small tensors with their own autodiff nodes — 100+ steps per SegNet
//!   pass made the BiLSTMs 30 % of a training step.
//!
//! - [`window_sum`]: the continuous CRF's bilateral message, `Σ_t w[t, p] · x[p + offset_t]`
//!   over a dilated k×k window ([`crate::crf`]). As `unfold` × weights → sum it materialised
//!   k² copies of the depth map per mean-field iteration (20 per DepthNet pass).
//!
//! Values and gradients equal the unfused burn operations within float rounding (tests below).

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::{FloatTensor, IntTensor};
use burn::backend::{Autodiff, Backend, Dispatch, Flex, backend_extension};
use burn::tensor::{DType, Device, Int, Tensor, TensorData};
use rayon::prelude::*;

use crate::blocks::resize_bilinear;
use crate::fastconv::{dims4, flex_tensor, slice_of, values};
use crate::loss::seg_loss;

/// The backend operations of this module (Flex forward; `Autodiff<Flex>` forward + backward).
#[backend_extension(Flex, Autodiff)]
pub trait FusedOps: Backend {
    /// See [`upsampled_cross_entropy`]; `labels` holds one class id per output pixel,
    /// `[B, size[0], size[1]]` row-major.
    fn fused_upsampled_cross_entropy(
        scores: FloatTensor<Self>,
        labels: std::sync::Arc<Vec<u8>>,
        size: [usize; 2],
    ) -> FloatTensor<Self>;

    /// See [`batch_norm_relu_train`]: the output and the batch's mean and biased variance.
    fn fused_batch_norm_relu(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// See [`window_sum`].
    fn fused_window_sum(
        x: FloatTensor<Self>,
        weights: FloatTensor<Self>,
        window: usize,
        dilation: usize,
    ) -> FloatTensor<Self>;

    /// See [`lstm_recurrence`].
    fn fused_lstm_recurrence(
        projected: FloatTensor<Self>,
        hidden_weights: FloatTensor<Self>,
        reverse: bool,
    ) -> FloatTensor<Self>;

    /// See [`max_pool2x2`]: the pooled values and the argmax indices (i64).
    fn fused_max_pool2x2(x: FloatTensor<Self>) -> (FloatTensor<Self>, IntTensor<Self>);

    /// See [`unpool`]; `indices` as returned by `fused_max_pool2x2`.
    fn fused_unpool(
        x: FloatTensor<Self>,
        indices: IntTensor<Self>,
        size: [usize; 2],
    ) -> FloatTensor<Self>;
}

/// Whether `device` computes on Flex (with or without autodiff), where these kernels apply.
fn on_flex(device: &Device) -> bool {
    let flex = Device::flex();
    *device == flex || *device == flex.autodiff()
}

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

/// 2×2 max pooling with stride 2 (odd sizes floored) of `x` `[B, C, H, W]`: the pooled map
/// and, per output cell, the flat index within its `H × W` plane of the maximum (the first of
/// equal values in row-major order; a NaN wins, as burn's). The values and indices of burn's
/// `max_pool2d_with_indices`.
pub fn max_pool2x2(x: Tensor<4>) -> (Tensor<4>, Tensor<4, Int>) {
    if !on_flex(&x.device()) || x.dtype() != DType::F32 {
        return burn::tensor::module::max_pool2d_with_indices(
            x,
            burn::tensor::ops::MaxPoolOptions::new([2, 2]),
        );
    }
    let (values, indices) = <Dispatch as FusedOps>::fused_max_pool2x2(x.into_dispatch());
    (
        Tensor::from_dispatch(values),
        Tensor::from_dispatch(indices),
    )
}

/// SegNet unpooling: the values of `x` (`[B, C, h, w]`) written into a zero map of
/// `[B, C, size[0], size[1]]` at the argmax positions `indices` of [`max_pool2x2`]
/// (a scatter-add, as burn's `scatter` with `IndexingUpdateOp::Add` on a zero map).
pub fn unpool(x: Tensor<4>, indices: Tensor<4, Int>, size: [usize; 2]) -> Tensor<4> {
    if !on_flex(&x.device()) || x.dtype() != DType::F32 {
        return crate::blocks::unpool_reference(x, indices, size);
    }
    Tensor::from_dispatch(<Dispatch as FusedOps>::fused_unpool(
        x.into_dispatch(),
        indices.into_dispatch(),
        size,
    ))
}

/// `relu(γ·(x − μ)/√(σ² + ε) + β)` with μ, σ² the mean and biased variance of each channel
/// over the batch and the pixels (`x` `[B, C, H, W]`, `gamma` and `beta` `[C]`): the output of
/// `relu(batch_norm_train(…).output)` and the batch statistics `(μ, σ²)` (detached), what a
/// training-mode `BatchNorm` computes before it updates its running statistics.
pub fn batch_norm_relu_train(
    x: Tensor<4>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    epsilon: f64,
) -> (Tensor<4>, Tensor<1>, Tensor<1>) {
    if !on_flex(&x.device()) || x.dtype() != DType::F32 {
        let r = burn::tensor::module::batch_norm_train(x, gamma, beta, epsilon);
        return (
            burn::tensor::activation::relu(r.output),
            r.mean.detach(),
            r.variance.detach(),
        );
    }
    let (y, mean, var) = <Dispatch as FusedOps>::fused_batch_norm_relu(
        x.into_dispatch(),
        gamma.into_dispatch(),
        beta.into_dispatch(),
        epsilon,
    );
    (
        Tensor::from_dispatch(y),
        Tensor::<1>::from_dispatch(mean).detach(),
        Tensor::<1>::from_dispatch(var).detach(),
    )
}

/// The recurrence of a standard LSTM from a zero state over `projected` (`[N, T, 4H]`: each
/// step's input projection plus both biases, gates stacked input, forget, output, cell) with
/// the hidden weights `hidden_weights` (`[H, 4H]`, the same stacking), backwards in time if
/// `reverse`: the hidden states `[N, T, H]`, with
///
/// ```text
/// z = projected[t] + h·W_h,  i, f, o = σ(z_i, z_f, z_o),  g = tanh(z_g)
/// c = f ⊙ c + i ⊙ g,  h = o ⊙ tanh(c)
/// ```
///
/// `None` where this kernel does not apply (another backend or dtype): the caller runs the
/// steps as tensor operations.
pub fn lstm_recurrence(
    projected: Tensor<3>,
    hidden_weights: Tensor<2>,
    reverse: bool,
) -> Option<Tensor<3>> {
    if !on_flex(&projected.device()) || projected.dtype() != DType::F32 {
        return None;
    }
    Some(Tensor::from_dispatch(
        <Dispatch as FusedOps>::fused_lstm_recurrence(
            projected.into_dispatch(),
            hidden_weights.into_dispatch(),
            reverse,
        ),
    ))
}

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

// ---------------------------------------------------------------------------------------------
// The kernels on plain slices.

/// Sizes of a window sum: images, rows, columns, window taps per side, dilation.
#[derive(Clone, Copy, Debug)]
struct WindowDims {
    b: usize,
    h: usize,
    w: usize,
    k: usize,
    d: usize,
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

fn window_sum_forward(x: &[f32], weights: &[f32], d: WindowDims) -> Vec<f32> {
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

fn window_dims(x: &[usize], weights: &[usize], k: usize, d: usize) -> WindowDims {
    let [b, c, h, w] = dims4(x);
    assert!(
        c == 1 && weights == [b, k * k, h * w],
        "window sum: input {x:?} and weights {weights:?} for a {k}×{k} window"
    );
    WindowDims { b, h, w, k, d }
}

/// `σ(x)` from [`exp_nonpositive`] (of −|x|, so nothing overflows).
#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    let e = exp_nonpositive(-x.abs());
    let s = 1.0 / (1.0 + e);
    if x >= 0.0 { s } else { 1.0 - s }
}

/// `tanh(x)` from [`exp_nonpositive`]: `sign(x)·(1 − e^−2|x|) / (1 + e^−2|x|)`.
#[inline(always)]
fn tanh(x: f32) -> f32 {
    let e = exp_nonpositive(-2.0 * x.abs());
    let t = (1.0 - e) / (1.0 + e);
    t.copysign(x)
}

/// Sizes of an LSTM recurrence: sequences, steps, hidden width.
#[derive(Clone, Copy, Debug)]
struct LstmDims {
    n: usize,
    t: usize,
    h: usize,
}

impl LstmDims {
    /// The time steps in the order the recurrence visits them.
    fn order(&self, reverse: bool) -> Vec<usize> {
        if reverse {
            (0..self.t).rev().collect()
        } else {
            (0..self.t).collect()
        }
    }
}

/// What the forward recurrence keeps: hidden states `[N, T, H]`, the gate activations
/// `[N, T, 4H]` (i, f, o, g) and the cell states `[N, T, H]`.
struct LstmForward {
    hidden: Vec<f32>,
    gates: Vec<f32>,
    cells: Vec<f32>,
}

fn lstm_forward(projected: &[f32], wh: &[f32], d: LstmDims, reverse: bool) -> LstmForward {
    let (t, h) = (d.t, d.h);
    let g4 = 4 * h;
    let mut out = LstmForward {
        hidden: vec![0f32; d.n * t * h],
        gates: vec![0f32; d.n * t * g4],
        cells: vec![0f32; d.n * t * h],
    };
    if out.hidden.is_empty() {
        return out;
    }
    let order = d.order(reverse);
    out.hidden
        .par_chunks_mut(t * h)
        .zip(out.gates.par_chunks_mut(t * g4))
        .zip(out.cells.par_chunks_mut(t * h))
        .zip(projected.par_chunks(t * g4))
        .for_each(|(((hs, gs), cs), proj)| {
            let mut hidden = vec![0f32; h];
            let mut cell = vec![0f32; h];
            let mut z = vec![0f32; g4];
            for &step in &order {
                z.copy_from_slice(&proj[step * g4..(step + 1) * g4]);
                for (&hk, row) in hidden.iter().zip(wh.chunks_exact(g4)) {
                    for (zj, &w) in z.iter_mut().zip(row) {
                        *zj += hk * w;
                    }
                }
                let gate = &mut gs[step * g4..(step + 1) * g4];
                let (sig, cand) = gate.split_at_mut(3 * h);
                for (a, &v) in sig.iter_mut().zip(&z[..3 * h]) {
                    *a = sigmoid(v);
                }
                for (a, &v) in cand.iter_mut().zip(&z[3 * h..]) {
                    *a = tanh(v);
                }
                let (i, rest) = gate.split_at(h);
                let (f, rest) = rest.split_at(h);
                let (o, g) = rest.split_at(h);
                for k in 0..h {
                    cell[k] = f[k] * cell[k] + i[k] * g[k];
                    hidden[k] = o[k] * tanh(cell[k]);
                }
                cs[step * h..(step + 1) * h].copy_from_slice(&cell);
                hs[step * h..(step + 1) * h].copy_from_slice(&hidden);
            }
        });
    out
}

/// Backpropagation through time: the gradients of `projected` (`[N, T, 4H]`) and of the
/// hidden weights (`[H, 4H]`) for the gradient `d_hidden` of the hidden states.
fn lstm_backward(
    fwd: &LstmForward,
    wh: &[f32],
    d_hidden: &[f32],
    d: LstmDims,
    reverse: bool,
) -> (Vec<f32>, Vec<f32>) {
    let (t, h) = (d.t, d.h);
    let g4 = 4 * h;
    let mut d_proj = vec![0f32; d.n * t * g4];
    if d_proj.is_empty() {
        return (d_proj, vec![0f32; h * g4]);
    }
    let order = d.order(reverse);
    let d_wh = d_proj
        .par_chunks_mut(t * g4)
        .enumerate()
        .fold(
            || vec![0f32; h * g4],
            |mut d_wh, (s, dp)| {
                let (hs, cs) = (
                    &fwd.hidden[s * t * h..][..t * h],
                    &fwd.cells[s * t * h..][..t * h],
                );
                let gs = &fwd.gates[s * t * g4..][..t * g4];
                let dh_out = &d_hidden[s * t * h..][..t * h];
                let mut dh_next = vec![0f32; h];
                let mut dc_next = vec![0f32; h];
                for (pos, &step) in order.iter().enumerate().rev() {
                    let prev = pos.checked_sub(1).map(|p| order[p]);
                    let gate = &gs[step * g4..(step + 1) * g4];
                    let (i, f, o, g) = (
                        &gate[..h],
                        &gate[h..2 * h],
                        &gate[2 * h..3 * h],
                        &gate[3 * h..],
                    );
                    let dz = &mut dp[step * g4..(step + 1) * g4];
                    for k in 0..h {
                        let dh = dh_out[step * h + k] + dh_next[k];
                        let c = cs[step * h + k];
                        let c_prev = prev.map_or(0.0, |p| cs[p * h + k]);
                        let tc = tanh(c);
                        let dc = dc_next[k] + dh * o[k] * (1.0 - tc * tc);
                        dz[k] = dc * g[k] * i[k] * (1.0 - i[k]);
                        dz[h + k] = dc * c_prev * f[k] * (1.0 - f[k]);
                        dz[2 * h + k] = dh * tc * o[k] * (1.0 - o[k]);
                        dz[3 * h + k] = dc * i[k] * (1.0 - g[k] * g[k]);
                        dc_next[k] = dc * f[k];
                    }
                    // dW_h += h_prevᵀ·dz ; dh_prev = dz·W_hᵀ
                    if let Some(p) = prev {
                        for k in 0..h {
                            let hk = hs[p * h + k];
                            let row = &wh[k * g4..(k + 1) * g4];
                            let mut acc = 0f32;
                            for ((dw, &w), &z) in d_wh[k * g4..(k + 1) * g4]
                                .iter_mut()
                                .zip(row)
                                .zip(dz.iter())
                            {
                                *dw += hk * z;
                                acc += w * z;
                            }
                            dh_next[k] = acc;
                        }
                    } else {
                        dh_next.fill(0.0);
                    }
                }
                d_wh
            },
        )
        .reduce(
            || vec![0f32; h * g4],
            |mut a, b| {
                a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
                a
            },
        );
    (d_proj, d_wh)
}

fn lstm_dims(projected: &[usize], hidden_weights: &[usize]) -> LstmDims {
    let [n, t, g4]: [usize; 3] = projected.try_into().unwrap_or_else(|_| {
        panic!("LSTM: projected inputs of shape {projected:?}, not [N, T, 4H]")
    });
    assert!(
        g4 % 4 == 0 && hidden_weights == [g4 / 4, g4],
        "LSTM: hidden weights {hidden_weights:?} for {g4} gate inputs"
    );
    LstmDims { n, t, h: g4 / 4 }
}

fn flex_lstm(
    projected: &FlexTensor,
    wh: &FlexTensor,
    reverse: bool,
) -> (LstmForward, LstmDims, FlexTensor) {
    let (p, p_shape) = values(projected);
    let (w, w_shape) = values(wh);
    let d = lstm_dims(&p_shape, &w_shape);
    let fwd = lstm_forward(slice_of(&p), slice_of(&w), d, reverse);
    (fwd, d, w)
}

/// Per channel of `x` (`[B, C, N]`): mean and biased variance (accumulated in f64).
fn channel_stats(x: &[f32], [b, c, n]: [usize; 3]) -> (Vec<f32>, Vec<f32>) {
    (0..c)
        .into_par_iter()
        .map(|ch| {
            let planes = (0..b).map(|i| &x[(i * c + ch) * n..][..n]);
            let count = (b * n) as f64;
            let mean = planes
                .clone()
                .flat_map(|p| p.iter())
                .map(|&v| v as f64)
                .sum::<f64>()
                / count;
            let var = planes
                .flat_map(|p| p.iter())
                .map(|&v| (v as f64 - mean) * (v as f64 - mean))
                .sum::<f64>()
                / count;
            (mean as f32, var as f32)
        })
        .unzip()
}

/// The forward pass: `relu(γ·x̂ + β)` plane by plane.
fn bn_relu_forward(
    x: &[f32],
    dims: [usize; 3],
    gamma: &[f32],
    beta: &[f32],
    mean: &[f32],
    inv_std: &[f32],
) -> Vec<f32> {
    let [_, c, n] = dims;
    let mut y = vec![0f32; x.len()];
    if y.is_empty() {
        return y;
    }
    y.par_chunks_mut(n)
        .zip(x.par_chunks(n))
        .enumerate()
        .for_each(|(p, (out, src))| {
            let ch = p % c;
            let scale = gamma[ch] * inv_std[ch];
            let shift = beta[ch] - mean[ch] * scale;
            for (o, &v) in out.iter_mut().zip(src) {
                *o = (v * scale + shift).max(0.0);
            }
        });
    y
}

/// The backward pass: (dx, dγ, dβ) for the output gradient `dy`, with `y` the forward output
/// (its zeros are the ReLU's cut).
#[allow(clippy::too_many_arguments)]
fn bn_relu_backward(
    x: &[f32],
    y: &[f32],
    dy: &[f32],
    dims: [usize; 3],
    gamma: &[f32],
    mean: &[f32],
    inv_std: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let [b, c, n] = dims;
    let count = (b * n) as f64;
    // Per channel Σg and Σg·x̂, g = dy where y > 0.
    let (sum_g, sum_gx): (Vec<f64>, Vec<f64>) = (0..c)
        .into_par_iter()
        .map(|ch| {
            let (mut sg, mut sgx) = (0f64, 0f64);
            for i in 0..b {
                let at = (i * c + ch) * n;
                let (xs, ys, ds) = (&x[at..at + n], &y[at..at + n], &dy[at..at + n]);
                let (mut pg, mut pgx) = (0f32, 0f32);
                for ((&xv, &yv), &dv) in xs.iter().zip(ys).zip(ds) {
                    let g = if yv > 0.0 { dv } else { 0.0 };
                    pg += g;
                    pgx += g * (xv - mean[ch]);
                }
                sg += pg as f64;
                sgx += pgx as f64 * inv_std[ch] as f64;
            }
            (sg, sgx)
        })
        .unzip();
    let mut dx = vec![0f32; x.len()];
    if !dx.is_empty() {
        dx.par_chunks_mut(n).enumerate().for_each(|(p, out)| {
            let ch = p % c;
            let at = p * n;
            let (xs, ys, ds) = (&x[at..at + n], &y[at..at + n], &dy[at..at + n]);
            let k = gamma[ch] * inv_std[ch];
            let mean_g = (sum_g[ch] / count) as f32;
            let mean_gx = (sum_gx[ch] / count) as f32;
            for (((o, &xv), &yv), &dv) in out.iter_mut().zip(xs).zip(ys).zip(ds) {
                let g = if yv > 0.0 { dv } else { 0.0 };
                let xhat = (xv - mean[ch]) * inv_std[ch];
                *o = k * (g - mean_g - xhat * mean_gx);
            }
        });
    }
    let dgamma = sum_gx.iter().map(|&v| v as f32).collect();
    let dbeta = sum_g.iter().map(|&v| v as f32).collect();
    (dx, dgamma, dbeta)
}

/// 2×2 max pooling of contiguous `[planes, h, w]` data: values and flat argmax indices.
fn pool_forward(x: &[f32], planes: usize, h: usize, w: usize) -> (Vec<f32>, Vec<i64>) {
    let (oh, ow) = (h / 2, w / 2);
    let mut values = vec![0f32; planes * oh * ow];
    let mut indices = vec![0i64; planes * oh * ow];
    if values.is_empty() {
        return (values, indices);
    }
    values
        .par_chunks_mut(oh * ow)
        .zip(indices.par_chunks_mut(oh * ow))
        .enumerate()
        .for_each(|(p, (vals, idx))| {
            let plane = &x[p * h * w..(p + 1) * h * w];
            for (y, (vals, idx)) in vals
                .chunks_exact_mut(ow)
                .zip(idx.chunks_exact_mut(ow))
                .enumerate()
            {
                let (r0, r1) = (2 * y * w, (2 * y + 1) * w);
                let (top, bottom) = (&plane[r0..r0 + 2 * ow], &plane[r1..r1 + 2 * ow]);
                for (xo, (((v, i), t), b)) in vals
                    .iter_mut()
                    .zip(idx.iter_mut())
                    .zip(top.chunks_exact(2))
                    .zip(bottom.chunks_exact(2))
                    .enumerate()
                {
                    // scan order: top-left, top-right, bottom-left, bottom-right
                    let (mut best, mut at) = (t[0], r0 + 2 * xo);
                    for (cand, pos) in [
                        (t[1], r0 + 2 * xo + 1),
                        (b[0], r1 + 2 * xo),
                        (b[1], r1 + 2 * xo + 1),
                    ] {
                        if cand > best || cand.is_nan() {
                            best = cand;
                            at = pos;
                        }
                    }
                    *v = best;
                    *i = at as i64;
                }
            }
        });
    (values, indices)
}

/// Scatter-add of `src` (`[planes, n]`) into zero planes of `plane_len` at `indices`.
fn scatter_planes(src: &[f32], indices: &[i64], planes: usize, plane_len: usize) -> Vec<f32> {
    let mut out = vec![0f32; planes * plane_len];
    if out.is_empty() || src.is_empty() {
        return out;
    }
    let n = src.len() / planes;
    out.par_chunks_mut(plane_len)
        .zip(src.par_chunks(n).zip(indices.par_chunks(n)))
        .for_each(|(dst, (vals, idx))| {
            for (&v, &i) in vals.iter().zip(idx) {
                dst[i as usize] += v;
            }
        });
    out
}

/// Gather of `src` planes (`[planes, plane_len]`) at `indices` (`[planes, n]`).
fn gather_planes(src: &[f32], indices: &[i64], planes: usize, plane_len: usize) -> Vec<f32> {
    let mut out = vec![0f32; indices.len()];
    if out.is_empty() {
        return out;
    }
    let n = indices.len() / planes;
    out.par_chunks_mut(n)
        .zip(indices.par_chunks(n).zip(src.par_chunks(plane_len)))
        .for_each(|(dst, (idx, plane))| {
            for (o, &i) in dst.iter_mut().zip(idx) {
                *o = plane[i as usize];
            }
        });
    out
}

/// Indices as a contiguous i64 Flex tensor (those of `fused_max_pool2x2` already are).
fn indices_i64(t: &FlexTensor) -> FlexTensor {
    let t = t.to_contiguous();
    if t.dtype() == DType::I64 {
        t
    } else {
        FlexTensor::from_data(t.into_data().convert::<i64>())
    }
}

fn slice_i64(t: &FlexTensor) -> &[i64] {
    let start = t.layout().start_offset();
    let len = t.layout().num_elements();
    &t.storage::<i64>()[start..start + len]
}

fn flex_pool(x: &FlexTensor) -> (FlexTensor, FlexTensor, Vec<usize>) {
    let (x, shape) = values(x);
    let [b, c, h, w] = dims4(&shape);
    assert!(h >= 2 && w >= 2, "2×2 max pooling of a {h}×{w} map");
    let (pooled, indices) = pool_forward(slice_of(&x), b * c, h, w);
    let out_shape = vec![b, c, h / 2, w / 2];
    (
        FlexTensor::from_data(TensorData::new(pooled, out_shape.clone())),
        FlexTensor::from_data(TensorData::new(indices, out_shape)),
        shape,
    )
}

fn flex_unpool(x: &FlexTensor, indices: &FlexTensor, size: [usize; 2]) -> FlexTensor {
    let (x, shape) = values(x);
    let [b, c, _, _] = dims4(&shape);
    let indices = indices_i64(indices);
    let (values, idx) = (slice_of(&x), slice_i64(&indices));
    assert_eq!(
        idx.len(),
        values.len(),
        "unpool: {} indices for {} values",
        idx.len(),
        values.len()
    );
    let plane = size[0] * size[1];
    assert!(
        idx.iter().all(|&i| (0..plane as i64).contains(&i)),
        "unpool: an index outside the {}×{} plane",
        size[0],
        size[1]
    );
    let out = scatter_planes(values, idx, b * c, plane);
    FlexTensor::from_data(TensorData::new(out, [b, c, size[0], size[1]]))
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

/// `eˣ` for `x ≤ 0` (the log-softmax's shifted scores), to a few ulp: `x = n·ln 2 + r` with
/// |r| ≤ ½ ln 2 (Cody–Waite, ln 2 in two parts), `eʳ` as its degree-7 Taylor polynomial, `2ⁿ`
/// set in the exponent bits. Branch-free, so the class loops vectorise (libm's `expf` does
/// not); below e⁻⁸⁷ it gives 0, not a denormal.
#[inline(always)]
fn exp_nonpositive(x: f32) -> f32 {
    const ROUND: f32 = 12_582_912.0; // 1.5·2²³: adding and subtracting it rounds to an integer
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.max(-87.0);
    let n = (x * std::f32::consts::LOG2_E + ROUND) - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let mut p = 1.0 / 5040.0;
    for c in [
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = p * r + c;
    }
    let e = p * f32::from_bits((((n as i32) + 127) as u32) << 23);
    if x <= -87.0 { 0.0 } else { e }
}

/// Per image: the summed negative log-likelihood, the number of labelled pixels, and (when
/// asked) the gradient of the *sum* with respect to the image's low-resolution scores.
fn image_cross_entropy(
    scores: &[f32],
    labels: &[u8],
    dims: [usize; 3],
    size: [usize; 2],
    want_grad: bool,
) -> (f64, usize, Vec<f32>) {
    let [classes, h, w] = dims;
    let [oh, ow] = size;
    let (ytaps, xtaps) = (taps(h, oh), taps(w, ow));
    let plane = oh * ow;
    // Full-resolution scores, class-major: rows first (h × ow), then columns.
    let mut full = vec![0f32; classes * plane];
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
            image_cross_entropy(
                &scores[i * image..(i + 1) * image],
                &labels[i * pixels..(i + 1) * pixels],
                [c, h, w],
                size,
                want_grad,
            )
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

// ---------------------------------------------------------------------------------------------
// Flex tensors in and out.

fn flex_cross_entropy(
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

/// What the forward pass of batch norm + ReLU computes and its backward pass needs.
struct BnRelu {
    y: FlexTensor,
    mean: Vec<f32>,
    var: Vec<f32>,
    inv_std: Vec<f32>,
    dims: [usize; 3],
}

fn flex_bn_relu(x: &FlexTensor, gamma: &FlexTensor, beta: &FlexTensor, epsilon: f64) -> BnRelu {
    let (x, shape) = values(x);
    let [b, c, h, w] = dims4(&shape);
    let (gamma, _) = values(gamma);
    let (beta, _) = values(beta);
    let (gamma, beta) = (slice_of(&gamma), slice_of(&beta));
    assert!(
        gamma.len() == c && beta.len() == c,
        "batch norm: {} / {} parameters for {c} channels",
        gamma.len(),
        beta.len()
    );
    let dims = [b, c, h * w];
    let (mean, var) = channel_stats(slice_of(&x), dims);
    let inv_std: Vec<f32> = var
        .iter()
        .map(|&v| (1.0 / (v as f64 + epsilon).sqrt()) as f32)
        .collect();
    let y = bn_relu_forward(slice_of(&x), dims, gamma, beta, &mean, &inv_std);
    BnRelu {
        y: flex_tensor(y, shape),
        mean,
        var,
        inv_std,
        dims,
    }
}

impl FusedOps for Flex {
    fn fused_window_sum(
        x: FlexTensor,
        weights: FlexTensor,
        window: usize,
        dilation: usize,
    ) -> FlexTensor {
        let (x, shape) = values(&x);
        let (wt, w_shape) = values(&weights);
        let d = window_dims(&shape, &w_shape, window, dilation);
        flex_tensor(window_sum_forward(slice_of(&x), slice_of(&wt), d), shape)
    }

    fn fused_lstm_recurrence(
        projected: FlexTensor,
        hidden_weights: FlexTensor,
        reverse: bool,
    ) -> FlexTensor {
        let (fwd, d, _) = flex_lstm(&projected, &hidden_weights, reverse);
        flex_tensor(fwd.hidden, vec![d.n, d.t, d.h])
    }

    fn fused_batch_norm_relu(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        epsilon: f64,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        let r = flex_bn_relu(&x, &gamma, &beta, epsilon);
        let c = r.dims[1];
        (
            r.y,
            flex_tensor(r.mean, vec![c]),
            flex_tensor(r.var, vec![c]),
        )
    }

    fn fused_upsampled_cross_entropy(
        scores: FlexTensor,
        labels: std::sync::Arc<Vec<u8>>,
        size: [usize; 2],
    ) -> FlexTensor {
        flex_cross_entropy(&scores, &labels, size, false).0
    }

    fn fused_max_pool2x2(x: FlexTensor) -> (FlexTensor, FlexTensor) {
        let (values, indices, _) = flex_pool(&x);
        (values, indices)
    }

    fn fused_unpool(x: FlexTensor, indices: FlexTensor, size: [usize; 2]) -> FlexTensor {
        flex_unpool(&x, &indices, size)
    }
}

#[derive(Debug)]
struct BnReluBackward;

/// The input, the output, γ, and the statistics of a batch norm + ReLU.
type BnReluState = (
    FlexTensor,
    FlexTensor,
    FlexTensor,
    Vec<f32>,
    Vec<f32>,
    [usize; 3],
);

impl Backward<Flex, 3> for BnReluBackward {
    type State = BnReluState;

    fn backward(self, ops: Ops<BnReluState, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let (x, y, gamma, mean, inv_std, dims) = ops.state;
        let (grad, shape) = values(&grad);
        let (dx, dgamma, dbeta) = bn_relu_backward(
            slice_of(&x),
            slice_of(&y),
            slice_of(&grad),
            dims,
            slice_of(&gamma),
            &mean,
            &inv_std,
        );
        let c = dims[1];
        let [px, pg, pb] = ops.parents;
        for (parent, g) in [
            (px, flex_tensor(dx, shape)),
            (pg, flex_tensor(dgamma, vec![c])),
            (pb, flex_tensor(dbeta, vec![c])),
        ] {
            if let Some(node) = parent {
                grads.register::<Flex>(node.id, g);
            }
        }
    }
}

#[derive(Debug)]
struct WindowSumBackward;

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

#[derive(Debug)]
struct LstmBackward;

impl Backward<Flex, 2> for LstmBackward {
    /// The forward recurrence's states, the hidden weights (contiguous), the sizes, the direction.
    type State = (std::sync::Arc<LstmForward>, FlexTensor, LstmDims, bool);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let (fwd, wh, d, reverse) = ops.state;
        let (grad, _) = values(&grad);
        let (d_proj, d_wh) = lstm_backward(&fwd, slice_of(&wh), slice_of(&grad), d, reverse);
        let [pp, pw] = ops.parents;
        if let Some(node) = pp {
            grads.register::<Flex>(node.id, flex_tensor(d_proj, vec![d.n, d.t, 4 * d.h]));
        }
        if let Some(node) = pw {
            grads.register::<Flex>(node.id, flex_tensor(d_wh, vec![d.h, 4 * d.h]));
        }
    }
}

impl std::fmt::Debug for LstmForward {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "LstmForward({} states)", self.hidden.len())
    }
}

#[derive(Debug)]
struct PoolBackward;

impl Backward<Flex, 1> for PoolBackward {
    /// The argmax indices (contiguous i64) and the input's shape.
    type State = (FlexTensor, Vec<usize>);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let [Some(node)] = ops.parents else {
            return;
        };
        let (indices, shape) = ops.state;
        let [b, c, h, w] = dims4(&shape);
        let (grad, _) = values(&grad);
        let dx = scatter_planes(slice_of(&grad), slice_i64(&indices), b * c, h * w);
        grads.register::<Flex>(node.id, FlexTensor::from_data(TensorData::new(dx, shape)));
    }
}

#[derive(Debug)]
struct UnpoolBackward;

impl Backward<Flex, 1> for UnpoolBackward {
    /// The indices (contiguous i64), the input's shape and the output plane's length.
    type State = (FlexTensor, Vec<usize>, usize);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let [Some(node)] = ops.parents else {
            return;
        };
        let (indices, shape, plane) = ops.state;
        let [b, c, _, _] = dims4(&shape);
        let (grad, _) = values(&grad);
        let dx = gather_planes(slice_of(&grad), slice_i64(&indices), b * c, plane);
        grads.register::<Flex>(node.id, FlexTensor::from_data(TensorData::new(dx, shape)));
    }
}

#[derive(Debug)]
struct CrossEntropyBackward;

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

impl<C: CheckpointStrategy> FusedOps for Autodiff<Flex, C> {
    fn fused_upsampled_cross_entropy(
        scores: FloatTensor<Self>,
        labels: std::sync::Arc<Vec<u8>>,
        size: [usize; 2],
    ) -> FloatTensor<Self> {
        match CrossEntropyBackward
            .prepare::<C>([scores.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let (loss, grad) = flex_cross_entropy(scores.primitive(), &labels, size, true);
                prep.finish(grad.expect("asked for the gradient"), loss)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(flex_cross_entropy(scores.primitive(), &labels, size, false).0)
            }
        }
    }

    fn fused_batch_norm_relu(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let r = flex_bn_relu(x.primitive(), gamma.primitive(), beta.primitive(), epsilon);
        let c = r.dims[1];
        let mean = <FloatTensor<Self>>::new(flex_tensor(r.mean.clone(), vec![c]));
        let var = <FloatTensor<Self>>::new(flex_tensor(r.var, vec![c]));
        let y = match BnReluBackward
            .prepare::<C>([x.node(), gamma.node(), beta.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let (x, _) = values(x.primitive());
                let (g, _) = values(gamma.primitive());
                prep.finish((x, r.y.clone(), g, r.mean, r.inv_std, r.dims), r.y)
            }
            OpsKind::UnTracked(prep) => prep.finish(r.y),
        };
        (y, mean, var)
    }

    fn fused_window_sum(
        x: FloatTensor<Self>,
        weights: FloatTensor<Self>,
        window: usize,
        dilation: usize,
    ) -> FloatTensor<Self> {
        let (xv, shape) = values(x.primitive());
        let (wt, w_shape) = values(weights.primitive());
        let d = window_dims(&shape, &w_shape, window, dilation);
        let out = flex_tensor(window_sum_forward(slice_of(&xv), slice_of(&wt), d), shape);
        match WindowSumBackward
            .prepare::<C>([x.node(), weights.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => prep.finish((xv, wt, d), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }

    fn fused_lstm_recurrence(
        projected: FloatTensor<Self>,
        hidden_weights: FloatTensor<Self>,
        reverse: bool,
    ) -> FloatTensor<Self> {
        let (fwd, d, wh) = flex_lstm(projected.primitive(), hidden_weights.primitive(), reverse);
        let out = flex_tensor(fwd.hidden.clone(), vec![d.n, d.t, d.h]);
        match LstmBackward
            .prepare::<C>([projected.node(), hidden_weights.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => prep.finish((std::sync::Arc::new(fwd), wh, d, reverse), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }

    fn fused_max_pool2x2(x: FloatTensor<Self>) -> (FloatTensor<Self>, IntTensor<Self>) {
        let (values, indices, shape) = flex_pool(x.primitive());
        let out = match PoolBackward
            .prepare::<C>([x.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => prep.finish((indices.clone(), shape), values),
            OpsKind::UnTracked(prep) => prep.finish(values),
        };
        (out, indices)
    }

    fn fused_unpool(
        x: FloatTensor<Self>,
        indices: IntTensor<Self>,
        size: [usize; 2],
    ) -> FloatTensor<Self> {
        let out = flex_unpool(x.primitive(), &indices, size);
        let shape = x.primitive().layout().shape().to_vec();
        match UnpoolBackward
            .prepare::<C>([x.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                prep.finish((indices_i64(&indices), shape, size[0] * size[1]), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    fn max_abs_diff(a: Tensor<4>, b: Tensor<4>) -> f32 {
        (a - b).abs().max().into_scalar::<f32>()
    }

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

    #[test]
    fn sigmoid_and_tanh_match_libm() {
        for i in -4000..=4000 {
            let x = i as f32 * 0.005;
            assert!(
                (sigmoid(x) - 1.0 / (1.0 + (-x).exp())).abs() < 1e-6,
                "σ({x})"
            );
            assert!((tanh(x) - x.tanh()).abs() < 1e-6, "tanh({x})");
        }
        assert_eq!(
            (sigmoid(200.0), sigmoid(-200.0), tanh(-50.0)),
            (1.0, 0.0, -1.0)
        );
    }

    #[test]
    fn exp_nonpositive_is_exp() {
        let mut worst = 0f64;
        for i in 0..200_000 {
            let x = -(i as f32) * 1e-3 * 0.5; // 0 … −100
            let (ours, libm) = (exp_nonpositive(x) as f64, (x as f64).exp());
            if libm > 1e-37 {
                worst = worst.max((ours - libm).abs() / libm);
            } else {
                assert!(ours < 1e-36, "e^{x} = {ours}");
            }
        }
        assert!(worst < 5e-7, "relative error {worst}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(exp_nonpositive(f32::NEG_INFINITY), 0.0);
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

    /// Pooling and unpooling equal burn's max_pool2d_with_indices and scatter, values, indices
    /// and gradients, on an odd size and with ties (ReLU zeros).
    #[test]
    fn pooling_matches_burn() {
        let device = Device::flex().autodiff();
        for shape in [[2, 3, 8, 6], [1, 2, 7, 5]] {
            let x = Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device);
            let x = burn::tensor::activation::relu(x); // ties at zero
            let a = x.clone().require_grad();
            let b = x.require_grad();
            let (pa, ia) = max_pool2x2(a.clone());
            let (pb, ib) = burn::tensor::module::max_pool2d_with_indices(
                b.clone(),
                burn::tensor::ops::MaxPoolOptions::new([2, 2]),
            );
            assert_eq!(pa.dims(), pb.dims());
            assert_eq!(max_abs_diff(pa.clone(), pb.clone()), 0.0);
            let (ia_v, ib_v) = (
                ia.clone()
                    .into_data()
                    .convert::<i64>()
                    .try_into_vec::<i64>()
                    .unwrap(),
                ib.clone()
                    .into_data()
                    .convert::<i64>()
                    .try_into_vec::<i64>()
                    .unwrap(),
            );
            assert_eq!(ia_v, ib_v, "argmax indices");
            let size = [shape[2], shape[3]];
            let ua = unpool(pa.clone() * 1.5, ia, size);
            let ub = crate::blocks::unpool_reference(pb.clone() * 1.5, ib, size);
            assert_eq!(max_abs_diff(ua.clone(), ub.clone()), 0.0);
            // a loss that weighs every output differently
            let weights = Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device);
            let pw = Tensor::<4>::random(pa.dims(), Distribution::Normal(0.0, 1.0), &device);
            let la = (ua * weights.clone()).sum() + (pa * pw.clone()).sum();
            let lb = (ub * weights).sum() + (pb * pw).sum();
            let ga = a.grad(&la.backward()).expect("grad");
            let gb = b.grad(&lb.backward()).expect("grad");
            assert!(gb.clone().abs().max().into_scalar::<f32>() > 0.1);
            assert!(max_abs_diff(ga, gb) < 1e-6, "pooling gradients differ");
        }
    }

    /// Batch norm + ReLU equals burn's batch_norm_train + relu: output, statistics and the
    /// gradients of x, γ and β.
    #[test]
    fn batch_norm_relu_matches_burn() {
        let device = Device::flex().autodiff();
        for shape in [[4, 3, 6, 5], [2, 16, 12, 16]] {
            let c = shape[1];
            let x = Tensor::<4>::random(shape, Distribution::Normal(0.5, 2.0), &device);
            let gamma = Tensor::<1>::random([c], Distribution::Uniform(0.5, 1.5), &device);
            let beta = Tensor::<1>::random([c], Distribution::Normal(0.0, 0.5), &device);
            let (xa, ga, ba) = (
                x.clone().require_grad(),
                gamma.clone().require_grad(),
                beta.clone().require_grad(),
            );
            let (xb, gb, bb) = (x.require_grad(), gamma.require_grad(), beta.require_grad());
            let (ya, mean_a, var_a) =
                batch_norm_relu_train(xa.clone(), ga.clone(), ba.clone(), 1e-5);
            let r =
                burn::tensor::module::batch_norm_train(xb.clone(), gb.clone(), bb.clone(), 1e-5);
            let yb = burn::tensor::activation::relu(r.output);
            assert!(
                max_abs_diff(ya.clone(), yb.clone()) < 1e-5,
                "outputs differ"
            );
            let d1 = (mean_a - r.mean).abs().max().into_scalar::<f32>();
            let d2 = (var_a - r.variance).abs().max().into_scalar::<f32>();
            assert!(d1 < 1e-5 && d2 < 1e-4, "statistics differ by {d1} / {d2}");
            let weights = Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device);
            let grads_a = (ya * weights.clone()).sum().backward();
            let grads_b = (yb * weights).sum().backward();
            let dx = max_abs_diff(xa.grad(&grads_a).unwrap(), xb.grad(&grads_b).unwrap());
            let scale = xb.grad(&grads_b).unwrap().abs().max().into_scalar::<f32>();
            assert!(
                scale > 1e-3 && dx < 1e-4 * scale.max(1.0),
                "dx differs by {dx}"
            );
            let dg = (ga.grad(&grads_a).unwrap() - gb.grad(&grads_b).unwrap())
                .abs()
                .max();
            let db = (ba.grad(&grads_a).unwrap() - bb.grad(&grads_b).unwrap())
                .abs()
                .max();
            let (dg, db) = (dg.into_scalar::<f32>(), db.into_scalar::<f32>());
            assert!(dg < 1e-3 && db < 1e-3, "dγ / dβ differ by {dg} / {db}");
        }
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
