//! Building blocks shared by both sub-networks: conv + BN + ReLU, pooling that keeps the argmax
//! indices, SegNet unpooling with those indices, and fixed resizing.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, IndexingUpdateOp, Int, Tensor};

use crate::fastconv::conv_module;
use crate::fused::batch_norm_relu_train;

/// 3×3 (or k×k) convolution, batch normalisation and ReLU.
#[derive(Module, Debug)]
pub struct ConvBnRelu {
    pub conv: Conv2d,
    pub bn: BatchNorm,
}

impl ConvBnRelu {
    pub fn new(c_in: usize, c_out: usize, kernel: usize, dilation: usize, device: &Device) -> Self {
        let pad = dilation * (kernel / 2);
        ConvBnRelu {
            conv: Conv2dConfig::new([c_in, c_out], [kernel, kernel])
                .with_dilation([dilation, dilation])
                .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
                .init(device),
            bn: BatchNormConfig::new(c_out).init(device),
        }
    }

    /// In training (an autodiff device and the BN layer's training flag on) BN + ReLU run as
    /// one fused operation ([`crate::fused::batch_norm_relu_train`]) and the running statistics
    /// are updated as burn's `BatchNorm` does; at inference it is burn's `BatchNorm`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = conv_module(&self.conv, x);
        if !(y.device().is_autodiff() && self.bn.training.is_enabled()) {
            return relu(self.bn.forward(y));
        }
        let bn = &self.bn;
        let (out, mean, variance) =
            batch_norm_relu_train(y, bn.gamma.val(), bn.beta.val(), bn.epsilon);
        let device = out.device();
        let m = bn.momentum;
        let running = |state: &burn::module::RunningState<Tensor<1>>, batch: Tensor<1>| {
            let old = state.value_sync().to_device(&device);
            state.update(old.mul_scalar(1.0 - m).add(batch.mul_scalar(m)).detach());
        };
        running(&bn.running_mean, mean);
        running(&bn.running_var, variance);
        out
    }
}

/// A stack of [`ConvBnRelu`] layers of one width.
#[derive(Module, Debug)]
pub struct ConvStage {
    pub layers: Vec<ConvBnRelu>,
}

impl ConvStage {
    pub fn new(c_in: usize, c_out: usize, n: usize, dilation: usize, device: &Device) -> Self {
        let layers = (0..n.max(1))
            .map(|i| {
                ConvBnRelu::new(
                    if i == 0 { c_in } else { c_out },
                    c_out,
                    3,
                    dilation,
                    device,
                )
            })
            .collect();
        ConvStage { layers }
    }

    pub fn forward(&self, mut x: Tensor<4>) -> Tensor<4> {
        for layer in &self.layers {
            x = layer.forward(x);
        }
        x
    }
}

/// 1×1 convolution with bias (heads, fusion).
pub fn conv1x1(c_in: usize, c_out: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([c_in, c_out], [1, 1]).init(device)
}

/// k×k convolution with "same" padding and the given dilation.
pub fn conv_same(
    c_in: usize,
    c_out: usize,
    kernel: usize,
    dilation: usize,
    device: &Device,
) -> Conv2d {
    let pad = dilation * (kernel / 2);
    Conv2dConfig::new([c_in, c_out], [kernel, kernel])
        .with_dilation([dilation, dilation])
        .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
        .init(device)
}

/// 2×2 max pooling that also returns, per output cell, the flat index (within its input plane)
/// of the maximum — what SegNet's decoder unpools with ([`crate::fused::max_pool2x2`]).
pub fn pool_with_indices(x: Tensor<4>) -> (Tensor<4>, Tensor<4, Int>) {
    crate::fused::max_pool2x2(x)
}

/// 2×2 max pooling.
pub fn pool(x: Tensor<4>) -> Tensor<4> {
    pool_with_indices(x).0
}

/// SegNet unpooling: scatters the values of `x` (`[B, C, h, w]`) into a zero map of
/// `[B, C, size[0], size[1]]` at the argmax positions `indices` recorded by
/// [`pool_with_indices`] ([`crate::fused::unpool`]).
pub fn unpool(x: Tensor<4>, indices: Tensor<4, Int>, size: [usize; 2]) -> Tensor<4> {
    crate::fused::unpool(x, indices, size)
}

/// [`unpool`] as burn operations: burn has no max-unpool op; a scatter over the flattened
/// plane is one and stays differentiable in `x`. The reference of the fused kernel and its
/// fallback on other backends.
pub fn unpool_reference(x: Tensor<4>, indices: Tensor<4, Int>, size: [usize; 2]) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    let zeros = Tensor::<3>::zeros([b, c, size[0] * size[1]], &x.device());
    zeros
        .scatter(
            2,
            indices.reshape([b, c, h * w]),
            x.reshape([b, c, h * w]),
            IndexingUpdateOp::Add,
        )
        .reshape([b, c, size[0], size[1]])
}

/// `[1, n, m]` matrix of 1-D linear interpolation from `n` to `m` samples with aligned
/// corners (output sample `i` sits at `i·(n−1)/(m−1)` of the input), for right-multiplication.
fn interpolation_matrix(n: usize, m: usize, device: &Device) -> Tensor<3> {
    let mut a = vec![0f32; n * m];
    for i in 0..m {
        let src = if m > 1 {
            i as f32 * (n - 1) as f32 / (m - 1) as f32
        } else {
            0.0
        };
        let j0 = (src.floor() as usize).min(n - 1);
        let j1 = (j0 + 1).min(n - 1);
        let t = src - j0 as f32;
        a[j0 * m + i] += 1.0 - t;
        a[j1 * m + i] += t;
    }
    Tensor::from_data(burn::tensor::TensorData::new(a, [1, n, m]), device)
}

/// Bilinear resizing (align-corners, as `interpolate`'s default) to `[height, width]`,
/// computed as two matrix products with fixed interpolation matrices: the same values as
/// burn's `interpolate` ([`resize_bilinear_reference`]), several times faster to
/// differentiate on the CPU (DESIGN §5 suggests fixed interpolation matrices).
pub fn resize_bilinear(x: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    if [h, w] == size {
        return x;
    }
    let device = x.device();
    let [oh, ow] = size;
    let rows = x
        .reshape([b * c, h, w])
        .matmul(interpolation_matrix(w, ow, &device)); // [N, h, W]
    let cols = rows
        .swap_dims(1, 2)
        .matmul(interpolation_matrix(h, oh, &device)); // [N, W, H]
    cols.swap_dims(1, 2).reshape([b, c, oh, ow])
}

/// Bilinear resizing with burn's `interpolate` (align-corners).
pub fn resize_bilinear_reference(x: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
    interpolate(
        x,
        InterpolateOptions::new(InterpolateMode::Bilinear).with_output_size(size),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    /// The fused training path of a conv + BN + ReLU layer gives burn's output and leaves the
    /// same running statistics; at inference (no autodiff) the layer is burn's.
    #[test]
    fn conv_bn_relu_training_matches_burns_batch_norm() {
        let device = Device::flex().autodiff();
        let layer = ConvBnRelu::new(3, 5, 3, 1, &device);
        // Same weights, its own running statistics (a clone would share them).
        let reference =
            ConvBnRelu::new(3, 5, 3, 1, &device).load_record(layer.clone().into_record());
        let x = Tensor::<4>::random([3, 3, 9, 7], Distribution::Normal(0.5, 1.0), &device);
        let ours = layer.forward(x.clone());
        let conv = conv_module(&reference.conv, x);
        let theirs = relu(reference.bn.forward(conv));
        let diff: f32 = (ours - theirs).abs().max().into_scalar();
        assert!(diff < 1e-5, "outputs differ by {diff}");
        let moved: f32 = layer.bn.running_mean.value_sync().abs().max().into_scalar();
        assert!(moved > 1e-3, "the running mean moved from zero");
        for (a, b) in [
            (
                layer.bn.running_mean.value_sync(),
                reference.bn.running_mean.value_sync(),
            ),
            (
                layer.bn.running_var.value_sync(),
                reference.bn.running_var.value_sync(),
            ),
        ] {
            let d: f32 = (a - b).abs().max().into_scalar();
            assert!(d < 1e-5, "running statistics differ by {d}");
        }
    }
}
