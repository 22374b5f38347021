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
//! Values and gradients equal the unfused burn operations within float rounding (the tests of
//! each submodule). `mod.rs` holds the backend extension and its two implementations; each
//! submodule one operation: its public function, kernels and backward step.

mod loss;
mod lstm;
pub(crate) mod math;
mod norm;
mod pool;
mod window;

pub use loss::upsampled_cross_entropy;
pub use lstm::lstm_recurrence;
pub use norm::batch_norm_relu_train;
pub use pool::{max_pool2x2, unpool};
pub use window::window_sum;

use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::ops::{Backward, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::{FloatTensor, IntTensor};
use burn::backend::{Autodiff, Backend, Flex, backend_extension};

use crate::fastconv::{flex_tensor, on_flex, slice_of, values};
use loss::{CrossEntropyBackward, flex_cross_entropy};
use lstm::{LstmBackward, flex_lstm};
use norm::{BnReluBackward, flex_bn_relu};
use pool::{PoolBackward, UnpoolBackward, flex_pool, flex_unpool, indices_i64};
use window::{WindowSumBackward, window_dims, window_sum_forward};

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
fn max_abs_diff(a: burn::tensor::Tensor<4>, b: burn::tensor::Tensor<4>) -> f32 {
    (a - b).abs().max().into_scalar::<f32>()
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Device, Int, Tensor, TensorData};

    use super::math::{avx2_enabled, set_baseline_only};
    use super::*;

    fn values(n: usize, seed: u32, scale: f32) -> Vec<f32> {
        (0..n)
            .map(|i| {
                let v = (i as u32).wrapping_mul(2_654_435_761) ^ seed.wrapping_mul(40_503);
                ((v % 2001) as f32 / 1000.0 - 1.0) * scale
            })
            .collect()
    }

    fn bits<const D: usize>(t: Tensor<D>) -> Vec<u32> {
        t.into_data()
            .try_to_vec::<f32>()
            .expect("f32")
            .iter()
            .map(|v| v.to_bits())
            .collect()
    }

    /// Every fused operation forward and backward on a small graph: the outputs and the
    /// gradients of all inputs, as raw bits.
    fn run_graph() -> Vec<Vec<u32>> {
        let device = Device::flex().autodiff();
        let tensor = |shape: [usize; 4], seed, scale| {
            let n = shape.iter().product();
            Tensor::<4>::from_data(TensorData::new(values(n, seed, scale), shape), &device)
                .require_grad()
        };
        // Batch norm + ReLU → 2×2 pooling → unpooling.
        let x = tensor([2, 3, 8, 10], 1, 2.0);
        let gamma = Tensor::<1>::from_data(TensorData::new(vec![1.3, 0.7, 1.1], [3]), &device)
            .require_grad();
        let beta = Tensor::<1>::from_data(TensorData::new(vec![0.1, -0.2, 0.3], [3]), &device)
            .require_grad();
        let (y, mean, var) = batch_norm_relu_train(x.clone(), gamma.clone(), beta.clone(), 1e-5);
        let (pooled, indices) = max_pool2x2(y.clone());
        let unpooled = unpool(pooled.clone() * 1.5, indices, [8, 10]);
        // The CRF's window sum, 3×3 (four stored taps), on one channel of the pooled map.
        let depth = tensor([2, 1, 4, 5], 2, 3.0);
        let weights = Tensor::<3>::from_data(
            TensorData::new(values(2 * 4 * 20, 3, 0.5), [2, 4, 20]),
            &device,
        )
        .require_grad();
        let message = window_sum(
            depth.clone() + pooled.clone().narrow(1, 0, 1),
            weights.clone(),
            3,
            1,
        );
        // An LSTM recurrence both ways (H = 16: the AVX2 loops run full width).
        let projected = Tensor::<3>::from_data(
            TensorData::new(values(3 * 5 * 64, 4, 1.5), [3, 5, 64]),
            &device,
        )
        .require_grad();
        let hidden =
            Tensor::<2>::from_data(TensorData::new(values(16 * 64, 5, 0.4), [16, 64]), &device)
                .require_grad();
        let forward = lstm_recurrence(projected.clone(), hidden.clone(), false).expect("flex");
        let backward = lstm_recurrence(projected.clone(), hidden.clone(), true).expect("flex");
        // The upsampled cross-entropy of 41 class scores at stride 8 of a 16×24 label map.
        let scores = tensor([2, 41, 2, 3], 6, 4.0);
        let labels = Tensor::<3, Int>::from_data(
            TensorData::new(
                (0..2 * 16 * 24)
                    .map(|i| ((i as u32).wrapping_mul(40_503) % 41) as i64)
                    .collect::<Vec<_>>(),
                [2, 16, 24],
            ),
            &device,
        );
        let ce = upsampled_cross_entropy(scores.clone(), labels);
        let weight = |shape: [usize; 4], seed| {
            let n = shape.iter().product();
            Tensor::<4>::from_data(TensorData::new(values(n, seed, 1.0), shape), &device)
        };
        let total = (unpooled.clone() * weight([2, 3, 8, 10], 7)).sum()
            + (message.clone() * weight([2, 1, 4, 5], 8)).sum()
            + (forward.clone() * weight([3, 5, 16, 1], 9).reshape([3, 5, 16])).sum()
            + (backward.clone() * weight([3, 5, 16, 1], 10).reshape([3, 5, 16])).sum()
            + ce.clone();
        let grads = total.backward();
        vec![
            bits(y),
            bits(mean),
            bits(var),
            bits(unpooled),
            bits(message),
            bits(forward),
            bits(backward),
            bits(ce),
            bits(x.grad(&grads).expect("x")),
            bits(gamma.grad(&grads).expect("γ")),
            bits(beta.grad(&grads).expect("β")),
            bits(depth.grad(&grads).expect("depth")),
            bits(weights.grad(&grads).expect("weights")),
            bits(projected.grad(&grads).expect("projected")),
            bits(hidden.grad(&grads).expect("hidden")),
            bits(scores.grad(&grads).expect("scores")),
        ]
    }

    /// The kernels' AVX2 + FMA versions (where the CPU has them) give the baseline versions'
    /// values and gradients bit for bit: no reassociation, no contraction into FMAs.
    #[test]
    fn every_kernel_gives_the_same_bits_with_and_without_avx2() {
        let has_avx2 = avx2_enabled();
        set_baseline_only(true);
        let baseline = run_graph();
        set_baseline_only(false);
        let vectorised = run_graph();
        if !has_avx2 {
            eprintln!("this CPU has no AVX2 + FMA: both runs used the baseline kernels");
        }
        let names = [
            "bn output",
            "bn mean",
            "bn variance",
            "unpooled",
            "window sum",
            "lstm forward",
            "lstm reverse",
            "cross-entropy",
            "dx",
            "dγ",
            "dβ",
            "d depth",
            "d weights",
            "d projected",
            "d hidden weights",
            "d scores",
        ];
        for ((a, b), name) in baseline.iter().zip(&vectorised).zip(names) {
            assert!(!a.is_empty(), "{name} is empty");
            assert_eq!(a, b, "{name} differs between the baseline and AVX2 kernels");
        }
    }
}
