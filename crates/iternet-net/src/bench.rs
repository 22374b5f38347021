//! Throughput measurement behind `iternet bench net`: forward latency per image (inference
//! module, full alternating inference) and training images/s (forward + backward + SGD step)
//! of each sub-network, on synthetic inputs of the preset's size.

use std::time::Instant;

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Distribution, Int, Tensor};
use iternet_core::{Intrinsics, RgbImage};
use serde::Serialize;

use crate::fused::upsampled_cross_entropy;
use crate::model::{InferenceOptions, IterNet};
use crate::preset::{NUM_LABELS, Preset};
use crate::train::masked_l1;

/// Measured figures of one preset.
#[derive(Debug, Clone, Serialize)]
pub struct NetBench {
    pub preset: Preset,
    pub parameters: usize,
    pub batch: usize,
    /// Training images per second of DepthNet (RGB + labels → depth, end to end).
    pub depth_train_images_per_s: f64,
    /// Training images per second of SegNet (RGB + HHA → labels).
    pub seg_train_images_per_s: f64,
    /// Milliseconds per image of one DepthNet forward pass (batch 1, semantic branch on).
    pub depth_forward_ms: f64,
    /// Milliseconds per image of one SegNet forward pass (batch 1).
    pub seg_forward_ms: f64,
    /// Milliseconds of the full alternating inference (K = 3) on one 320×240 photo.
    pub iternet_k3_ms: f64,
    /// The same with test-time mirror averaging (what `reconstruct` runs by default).
    pub iternet_k3_mirror_ms: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Random network inputs of `batch` images of `size`: normalised RGB, a 0..255 image (DepthNet's
/// colour guidance, or SegNet's HHA) and label ids.
fn random_inputs(
    batch: usize,
    [h, w]: [usize; 2],
    device: &burn::tensor::Device,
) -> (Tensor<4>, Tensor<4>, Tensor<3, Int>) {
    crate::with_generator(|| {
        (
            Tensor::random([batch, 3, h, w], Distribution::Normal(0.0, 1.0), device),
            Tensor::random([batch, 3, h, w], Distribution::Uniform(0.0, 255.0), device),
            Tensor::random(
                [batch, h, w],
                Distribution::Uniform(0.0, NUM_LABELS as f64),
                device,
            ),
        )
    })
}

/// Runs `iters` timed steps (after one warm-up) of each measurement.
pub fn bench_preset(preset: Preset, batch: usize, iters: usize) -> NetBench {
    let config = preset.config();
    let device = crate::cpu_device().autodiff();
    let mut model = IterNet::new_seeded(&config, &device, 1);
    let parameters = model.parameter_count();
    let [h, w] = config.depth_size;
    let (rgb, colour, labels) = random_inputs(batch, [h, w], &device);
    let depth = crate::with_generator(|| {
        Tensor::<4>::random([batch, 1, h, w], Distribution::Uniform(0.5, 6.0), &device)
    });
    let mask = Tensor::<4>::ones([batch, 1, h, w], &device);
    let mut optim = burn::optim::SgdConfig::new().init();
    let mut time_steps = |model: &mut IterNet, depth_net: bool| {
        let mut times = Vec::new();
        for i in 0..=iters {
            let t = Instant::now();
            let loss = if depth_net {
                let out = model
                    .depth
                    .forward(rgb.clone(), colour.clone(), Some(labels.clone()));
                masked_l1(out.depth, depth.clone(), mask.clone())
            } else {
                upsampled_cross_entropy(
                    model.seg.coarse_scores(Some(rgb.clone()), colour.clone()),
                    labels.clone(),
                )
            };
            let grads = GradientsParams::from_grads(loss.backward(), &*model);
            *model = optim.step(1e-4, model.clone(), grads);
            if i > 0 {
                times.push(t.elapsed().as_secs_f64());
            }
        }
        batch as f64 / median(times)
    };
    let depth_train = time_steps(&mut model, true);
    let seg_train = time_steps(&mut model, false);

    let inference = model.valid();
    let dev = crate::cpu_device();
    let (rgb1, colour1, labels1) = random_inputs(1, [h, w], &dev);
    let timed = |f: &dyn Fn()| {
        let mut t = Vec::new();
        for i in 0..=iters {
            let s = Instant::now();
            f();
            if i > 0 {
                t.push(s.elapsed().as_secs_f64() * 1e3);
            }
        }
        median(t)
    };
    let depth_forward_ms = timed(&|| {
        let out = inference
            .depth
            .forward(rgb1.clone(), colour1.clone(), Some(labels1.clone()));
        let _ = out.depth.into_data();
    });
    let seg_forward_ms = timed(&|| {
        let _ = inference
            .seg
            .forward(rgb1.clone(), colour1.clone())
            .into_data();
    });
    let photo = RgbImage::from_vec(
        320,
        240,
        (0..320 * 240)
            .map(|i| [(i % 251) as u8, (i % 241) as u8, (i % 239) as u8])
            .collect(),
    )
    .expect("size");
    let k = Intrinsics::from_horizontal_fov(320, 240, 60f64.to_radians());
    let iternet_k3 = |mirror_average: bool| {
        let options = InferenceOptions {
            mirror_average,
            ..Default::default()
        };
        timed(&|| {
            inference.infer(&photo, &k, options).expect("inference");
        })
    };
    let (iternet_k3_ms, iternet_k3_mirror_ms) = (iternet_k3(false), iternet_k3(true));
    NetBench {
        preset,
        parameters,
        batch,
        depth_train_images_per_s: depth_train,
        seg_train_images_per_s: seg_train,
        depth_forward_ms,
        seg_forward_ms,
        iternet_k3_ms,
        iternet_k3_mirror_ms,
    }
}

/// One conv + BN + ReLU layer of the `small` SegNet, timed in training.
#[derive(Debug, Clone, Serialize)]
pub struct LayerBench {
    /// `"c_in->c_out @HxW dil d"`.
    pub layer: String,
    /// Forward + backward (input and weight gradients), ms, median.
    pub ms: f64,
    /// Forward alone, ms, median.
    pub forward_ms: f64,
}

/// The `small` SegNet's training step split into forward and backward, and its 3×3
/// conv + BN + ReLU layer shapes one by one (what `iternet bench net --layers` prints;
/// `scripts/bench_torch.py --layers` times the same in PyTorch).
#[derive(Debug, Clone, Serialize)]
pub struct SegProfile {
    pub batch: usize,
    /// Forward pass and loss, ms, median.
    pub step_forward_ms: f64,
    /// `loss.backward()`, ms, median.
    pub step_backward_ms: f64,
    /// The whole step with the SGD update, ms, median.
    pub step_ms: f64,
    pub layers: Vec<LayerBench>,
}

/// The layer shapes of the `small` SegNet's RGB branch (batch, then `c_in, c_out, H, W,
/// dilation`); the first takes the image, so it has no input gradient.
pub const SEG_LAYER_SHAPES: [(usize, usize, usize, usize, usize); 6] = [
    (3, 16, 96, 128, 1),
    (16, 32, 48, 64, 1),
    (32, 48, 24, 32, 1),
    (48, 48, 24, 32, 1),
    (48, 64, 12, 16, 2),
    (64, 64, 12, 16, 4),
];

/// Measures [`SegProfile`] at `batch` over `iters` timed repetitions (after one warm-up).
pub fn profile_seg(batch: usize, iters: usize) -> SegProfile {
    use crate::blocks::ConvBnRelu;
    let config = Preset::Small.config();
    let device = crate::cpu_device().autodiff();
    let mut model = IterNet::new_seeded(&config, &device, 1);
    let (rgb, hha, labels) = random_inputs(batch, config.seg_size, &device);
    let mut optim = burn::optim::SgdConfig::new().init();
    let (mut forward, mut backward, mut step) = (vec![], vec![], vec![]);
    for i in 0..=iters {
        let t = Instant::now();
        let loss = upsampled_cross_entropy(
            model.seg.coarse_scores(Some(rgb.clone()), hha.clone()),
            labels.clone(),
        );
        let t_forward = t.elapsed().as_secs_f64();
        let grads = loss.backward();
        let t_backward = t.elapsed().as_secs_f64();
        let grads = GradientsParams::from_grads(grads, &model);
        model = optim.step(1e-4, model.clone(), grads);
        if i > 0 {
            forward.push(t_forward * 1e3);
            backward.push((t_backward - t_forward) * 1e3);
            step.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    let layers = SEG_LAYER_SHAPES
        .iter()
        .map(|&(c_in, c_out, lh, lw, dilation)| {
            let layer = crate::model::drawn(|| ConvBnRelu::new(c_in, c_out, 3, dilation, &device));
            let x = crate::with_generator(|| {
                Tensor::<4>::random(
                    [batch, c_in, lh, lw],
                    Distribution::Normal(0.0, 1.0),
                    &device,
                )
            });
            let x = if c_in == 3 { x } else { x.require_grad() };
            let (mut total, mut fwd) = (vec![], vec![]);
            for i in 0..=iters {
                let t = Instant::now();
                let y = layer.forward(x.clone());
                let _: f32 = y.clone().sum().into_scalar();
                let t_forward = t.elapsed().as_secs_f64();
                let grads = y.sum().backward();
                let _ = layer.conv.weight.val().grad(&grads);
                if i > 0 {
                    total.push(t.elapsed().as_secs_f64() * 1e3);
                    fwd.push(t_forward * 1e3);
                }
            }
            LayerBench {
                layer: format!("{c_in}->{c_out} @{lh}x{lw} dil {dilation}"),
                ms: median(total),
                forward_ms: median(fwd),
            }
        })
        .collect();
    SegProfile {
        batch,
        step_forward_ms: median(forward),
        step_backward_ms: median(backward),
        step_ms: median(step),
        layers,
    }
}
