//! Training-mode batch normalisation + ReLU with its gradients.

use burn::backend::Dispatch;
use burn::backend::Flex;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops};
use burn::backend::flex::FlexTensor;
use burn::tensor::{DType, Tensor};
use rayon::prelude::*;

use super::math::{BLOCK, LANES, lane_sum, vectorised_kernel};
use super::{FusedOps, on_flex};
use crate::fastconv::{dims4, flex_tensor, slice_of, uninit_vec, values};
use std::mem::MaybeUninit;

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

/// `Σ g·(x − mean)` in the lanes and blocks of [`lane_sum`] (`g`, `x` of one block).
#[inline(always)]
fn lane_dot_centred(g: &[f32], x: &[f32], mean: f32) -> f64 {
    let ((gc, gr), (xc, xr)) = (g.as_chunks::<LANES>(), x.as_chunks::<LANES>());
    let mut lanes = [0f32; LANES];
    for (ga, xa) in gc.iter().zip(xc) {
        for l in 0..LANES {
            lanes[l] += ga[l] * (xa[l] - mean);
        }
    }
    let rest: f64 = gr
        .iter()
        .zip(xr)
        .map(|(&g, &x)| (g * (x - mean)) as f64)
        .sum();
    lanes.iter().map(|&l| l as f64).sum::<f64>() + rest
}

/// `(Σ g, Σ g·(x − mean))` with `g = dy` where `y > 0` (the ReLU passes) and 0 elsewhere, in
/// the lanes and blocks of [`lane_sum`]: each block's `g` is written out first, so that each
/// sum is a single-accumulator loop that vectorises.
#[inline(always)]
fn masked_grad_sums(x: &[f32], y: &[f32], dy: &[f32], mean: f32) -> (f64, f64) {
    let mut block = [0f32; BLOCK];
    let (mut total_g, mut total_gx) = (0f64, 0f64);
    for ((xb, yb), db) in x.chunks(BLOCK).zip(y.chunks(BLOCK)).zip(dy.chunks(BLOCK)) {
        let g = &mut block[..xb.len()];
        for ((o, &yv), &dv) in g.iter_mut().zip(yb).zip(db) {
            *o = if yv > 0.0 { dv } else { 0.0 };
        }
        total_g += lane_sum(g, |v| v);
        total_gx += lane_dot_centred(g, xb, mean);
    }
    (total_g, total_gx)
}

vectorised_kernel! {
/// Channel `ch`'s `(Σ g, Σ g·(x − mean))` over the batch ([`masked_grad_sums`] per plane).
fn channel_grad_sums(tensors: [&[f32]; 3], dims: [usize; 3], ch: usize, mean: f32) -> (f64, f64) {
    let ([x, y, dy], [b, c, n]) = (tensors, dims);
    let (mut g, mut gx) = (0f64, 0f64);
    for i in 0..b {
        let r = (i * c + ch) * n..(i * c + ch + 1) * n;
        let (pg, pgx) = masked_grad_sums(&x[r.clone()], &y[r.clone()], &dy[r], mean);
        g += pg;
        gx += pgx;
    }
    (g, gx)
}
}

/// Per channel of `x` (`[B, C, N]`): mean and biased variance (two passes; [`lane_sum`]).
fn channel_stats(x: &[f32], [b, c, n]: [usize; 3]) -> (Vec<f32>, Vec<f32>) {
    (0..c)
        .into_par_iter()
        .map(|ch| channel_mean_var(x, [b, c, n], ch))
        .unzip()
}

vectorised_kernel! {
/// Channel `ch`'s mean and biased variance.
fn channel_mean_var(x: &[f32], dims: [usize; 3], ch: usize) -> (f32, f32) {
    let [b, c, n] = dims;
    let count = (b * n) as f64;
    // Plain loops: a closure between the kernel and `lane_sum` would be compiled on its own,
    // for the baseline target.
    let mut sum = 0f64;
    for i in 0..b {
        sum += lane_sum(&x[(i * c + ch) * n..][..n], |v| v);
    }
    let m = (sum / count) as f32;
    let mut squares = 0f64;
    for i in 0..b {
        squares += lane_sum(&x[(i * c + ch) * n..][..n], |v| (v - m) * (v - m));
    }
    (m, (squares / count) as f32)
}
}

vectorised_kernel! {
/// `out = relu(src·scale + shift)` (every element of `out` written).
fn affine_relu(out: &mut [MaybeUninit<f32>], src: &[f32], scale: f32, shift: f32) {
    for (o, &v) in out.iter_mut().zip(src) {
        o.write((v * scale + shift).max(0.0));
    }
}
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
    if x.is_empty() {
        return Vec::new();
    }
    let fill = |y: &mut [MaybeUninit<f32>]| {
        y.par_chunks_mut(n)
            .zip(x.par_chunks(n))
            .enumerate()
            .for_each(|(p, (out, src))| {
                let ch = p % c;
                let scale = gamma[ch] * inv_std[ch];
                let shift = beta[ch] - mean[ch] * scale;
                affine_relu(out, src, scale, shift)
            })
    };
    // SAFETY: the planes of `y` and `x` pair up one to one and `affine_relu` writes each.
    unsafe { uninit_vec(x.len(), fill) }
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
    if x.is_empty() {
        // No values (an empty batch or plane): no gradient to spread, and `par_chunks_mut`
        // below would be given a chunk size of 0.
        let c = dims[1];
        return (Vec::new(), vec![0.0; c], vec![0.0; c]);
    }
    let [b, c, n] = dims;
    let count = (b * n) as f64;
    // Per channel Σg and Σg·x̂, g = dy where y > 0.
    let (sum_g, sum_gx): (Vec<f64>, Vec<f64>) = (0..c)
        .into_par_iter()
        .map(|ch| {
            let (sg, sgx) = channel_grad_sums([x, y, dy], dims, ch, mean[ch]);
            (sg, sgx * inv_std[ch] as f64)
        })
        .unzip();
    let fill = |dx: &mut [MaybeUninit<f32>]| {
        dx.par_chunks_mut(n).enumerate().for_each(|(p, out)| {
            let ch = p % c;
            let at = p * n;
            let (xs, ys, ds) = (&x[at..at + n], &y[at..at + n], &dy[at..at + n]);
            let k = gamma[ch] * inv_std[ch];
            let means = [(sum_g[ch] / count) as f32, (sum_gx[ch] / count) as f32];
            bn_relu_input_grad(out, [xs, ys, ds], k, means, mean[ch], inv_std[ch])
        })
    };
    // SAFETY: each plane of `dx` is written by `bn_relu_input_grad` (its inputs have its length).
    let dx = unsafe { uninit_vec(x.len(), fill) };
    let dgamma = sum_gx.iter().map(|&v| v as f32).collect();
    let dbeta = sum_g.iter().map(|&v| v as f32).collect();
    (dx, dgamma, dbeta)
}

vectorised_kernel! {
/// `dx = k·(g − mean(g) − x̂·mean(g·x̂))` with `g = dy` where `y > 0`, for one plane.
fn bn_relu_input_grad(
    out: &mut [MaybeUninit<f32>],
    planes: [&[f32]; 3],
    k: f32,
    means: [f32; 2],
    mean: f32,
    inv_std: f32,
) {
    let ([xs, ys, ds], [mean_g, mean_gx]) = (planes, means);
    for (((o, &xv), &yv), &dv) in out.iter_mut().zip(xs).zip(ys).zip(ds) {
        let g = if yv > 0.0 { dv } else { 0.0 };
        let xhat = (xv - mean) * inv_std;
        o.write(k * (g - mean_g - xhat * mean_gx));
    }
}
}

/// What the forward pass of batch norm + ReLU computes and its backward pass needs.
pub(super) struct BnRelu {
    pub(super) y: FlexTensor,
    pub(super) mean: Vec<f32>,
    pub(super) var: Vec<f32>,
    pub(super) inv_std: Vec<f32>,
    pub(super) dims: [usize; 3],
}

pub(super) fn flex_bn_relu(
    x: &FlexTensor,
    gamma: &FlexTensor,
    beta: &FlexTensor,
    epsilon: f64,
) -> BnRelu {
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

#[derive(Debug)]
pub(super) struct BnReluBackward;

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

#[cfg(test)]
mod tests {
    use super::super::max_abs_diff;
    use super::*;
    use burn::tensor::{Device, Distribution};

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
}
