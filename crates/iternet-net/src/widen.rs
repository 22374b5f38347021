//! A model's start for a larger preset: function-preserving widening of DepthNet
//! (Net2WiderNet: Chen, Goodfellow & Shlens, "Net2Net: Accelerating Learning via Knowledge
//! Transfer", ICLR 2016, §2.2), so that a wider preset starts from a trained narrower model
//! instead of from scratch.
//!
//! Every conv + BN + ReLU layer of the encoder and decoder gets more output channels; new
//! channel `c'` copies old channel `g(c') = c' mod C` (its filter, bias and BN parameters and
//! running statistics), so it computes the same activation. The layer that reads those channels
//! splits each old input weight among the copies with factors that sum to one, so its output is
//! unchanged. The factors are unequal (seeded), which breaks the copies' symmetry: equal
//! factors would give them equal gradients for ever. The same `g` serves every channel space of
//! one width, so an unpooling in the decoder uses, for each copy, the pooling indices of the
//! encoder channel it copies — the widened network computes exactly the narrower one's
//! function (in inference and in training, where a copy's batch statistics equal its
//! original's), and only training makes the copies differ.
//!
//! The same entry point ([`IterNet::adapted_to`]) moves DepthNet to another input size (e.g.
//! `small` → `small-hr`, 96×128 → 192×256): the weights stay, and the CRFs' pixel scales (θα
//! and the bilateral window's dilation, θγ) follow the resolution.

use std::path::Path;

use burn::module::{Param, RunningState};
use burn::nn::BatchNorm;
use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Tensor};

use crate::NetError;
use crate::blocks::{ConvBnRelu, ConvStage};
use crate::depth::{CrfWindowConfig, DepthNet};
use crate::interpolate::detached_copy;
use crate::model::IterNet;
use crate::preset::NetConfig;
use crate::seg::SegNet;
use crate::tensors::{from_floats, to_floats};

/// How the channels of a widened space map onto the narrower one's.
#[derive(Debug, Clone, PartialEq)]
struct Mapping {
    /// `source[c']`: the old channel new channel `c'` copies.
    source: Vec<usize>,
    /// `share[c']`: the fraction of old channel `source[c']`'s outgoing weights that copy
    /// `c'` carries; the shares of one old channel's copies sum to one.
    share: Vec<f32>,
}

impl Mapping {
    /// `old` channels widened to `new` (≥ `old`); shares drawn from `seed`.
    fn new(old: usize, new: usize, seed: u64) -> Self {
        let source: Vec<usize> = (0..new).map(|c| c % old).collect();
        // A copy's raw share is 1 ± 0.3 (splitmix64 per channel), normalised per old channel.
        let raw: Vec<f32> = (0..new)
            .map(|c| {
                if new == old {
                    return 1.0;
                }
                let mut z = seed
                    .wrapping_add(0x9E37_79B9_7F4A_7C15)
                    .wrapping_mul(c as u64 + 1);
                z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                z ^= z >> 31;
                let u = (z >> 40) as f32 / (1u64 << 24) as f32; // [0, 1)
                0.7 + 0.6 * u
            })
            .collect();
        let mut total = vec![0f32; old];
        for (c, r) in raw.iter().enumerate() {
            total[source[c]] += r;
        }
        let share = raw
            .iter()
            .enumerate()
            .map(|(c, r)| r / total[source[c]])
            .collect();
        Mapping { source, share }
    }
}

/// The rows (along dimension 0, `row` values each) of `v` that `source` names, in its order.
fn gather(v: &[f32], row: usize, source: &[usize]) -> Vec<f32> {
    source
        .iter()
        .flat_map(|&s| v[s * row..(s + 1) * row].iter().copied())
        .collect()
}

/// `t` (`[C, ...]`) with its rows taken by `source`.
fn gather_rows<const D: usize>(t: Tensor<D>, source: &[usize], device: &Device) -> Tensor<D> {
    let (v, mut dims) = to_floats(t);
    let row = v.len() / dims[0];
    dims[0] = source.len();
    from_floats(gather(&v, row, source), dims, device)
}

/// A conv with its input channels widened by `input` and its output channels by `output`.
fn widen_conv(
    conv: &Conv2d,
    input: Option<&Mapping>,
    output: Option<&Mapping>,
    device: &Device,
) -> Conv2d {
    let mut out = conv.clone();
    let (mut w, mut dims) = to_floats(conv.weight.val());
    if let Some(m) = input {
        let [o, i, kh, kw] = dims;
        let k = kh * kw;
        let mut widened = Vec::with_capacity(o * m.source.len() * k);
        for oc in 0..o {
            for (&s, &share) in m.source.iter().zip(&m.share) {
                let at = (oc * i + s) * k;
                widened.extend(w[at..at + k].iter().map(|x| x * share));
            }
        }
        w = widened;
        dims[1] = m.source.len();
    }
    let mut bias = conv.bias.as_ref().map(|b| b.val());
    if let Some(m) = output {
        w = gather(&w, dims[1] * dims[2] * dims[3], &m.source);
        dims[0] = m.source.len();
        bias = bias.map(|b| gather_rows(b, &m.source, device));
    }
    out.weight = Param::from_tensor(from_floats(w, dims, device));
    out.bias = bias.map(Param::from_tensor);
    out
}

fn widen_bn(bn: &BatchNorm, output: &Mapping, device: &Device) -> BatchNorm {
    let mut out = bn.clone();
    out.gamma = Param::from_tensor(gather_rows(bn.gamma.val(), &output.source, device));
    out.beta = Param::from_tensor(gather_rows(bn.beta.val(), &output.source, device));
    out.running_mean = RunningState::new(gather_rows(
        bn.running_mean.value_sync(),
        &output.source,
        device,
    ));
    out.running_var = RunningState::new(gather_rows(
        bn.running_var.value_sync(),
        &output.source,
        device,
    ));
    out
}

fn widen_layer(
    layer: &ConvBnRelu,
    input: Option<&Mapping>,
    output: &Mapping,
    device: &Device,
) -> ConvBnRelu {
    ConvBnRelu {
        conv: widen_conv(&layer.conv, input, Some(output), device),
        bn: widen_bn(&layer.bn, output, device),
    }
}

/// `stage` with its first layer reading `input` channels and every layer writing `output`.
fn widen_stage(
    stage: &ConvStage,
    input: Option<&Mapping>,
    output: &Mapping,
    device: &Device,
) -> ConvStage {
    let layers = stage
        .layers
        .iter()
        .enumerate()
        .map(|(k, l)| widen_layer(l, if k == 0 { input } else { Some(output) }, output, device))
        .collect();
    ConvStage { layers }
}

/// DepthNet of `old` widths widened to `new` (each stage at least as wide); the CRF cascade
/// and the semantic branch, which do not depend on the widths, are copied.
fn widen_depth(
    net: &DepthNet,
    old: [usize; 5],
    new: [usize; 5],
    seed: u64,
    device: &Device,
) -> DepthNet {
    let maps: Vec<Mapping> = (0..5)
        .map(|s| Mapping::new(old[s], new[s], seed.wrapping_add(s as u64)))
        .collect();
    let below = |s: usize| &maps[s.saturating_sub(1)];
    let encoder = net
        .encoder
        .iter()
        .enumerate()
        .map(|(s, stage)| widen_stage(stage, (s > 0).then(|| &maps[s - 1]), &maps[s], device))
        .collect();
    // decoder[s] maps stage s's channels to stage s − 1's (stage 0: to its own).
    let decoder = net
        .decoder
        .iter()
        .enumerate()
        .map(|(s, stage)| widen_stage(stage, Some(&maps[s]), below(s), device))
        .collect();
    let side_heads = net
        .side_heads
        .iter()
        .enumerate()
        .map(|(s, head)| widen_conv(head, Some(below(s)), None, device))
        .collect();
    DepthNet {
        encoder,
        decoder,
        side_heads,
        ..net.clone()
    }
}

impl IterNet {
    /// The model a training run of `config` starts from: the file at `path` if it is of
    /// `config`'s preset, else that model adapted to `config` ([`IterNet::adapted_to`]; e.g. a
    /// `small` model for a `medium` or `small-hr` run). Any other preset is an error naming the
    /// file.
    pub fn load_initial(
        path: &Path,
        config: &NetConfig,
        seed: u64,
        device: &Device,
    ) -> Result<IterNet, NetError> {
        let model = IterNet::load(path, device)?;
        if model.config.preset == config.preset {
            return Ok(model);
        }
        let adapted = model
            .adapted_to(config, seed)
            .map_err(|_| NetError::Model {
                path: path.to_path_buf(),
                cause: format!(
                    "model is `{}`, expected `{}` (or a preset it widens or resamples)",
                    model.config.preset.name(),
                    config.preset.name()
                ),
            })?;
        tracing::info!(
            "{}: `{}` model adapted to `{}` ({} → {} parameters; DepthNet at {:?} → {:?})",
            path.display(),
            model.config.preset.name(),
            config.preset.name(),
            model.parameter_count(),
            adapted.parameter_count(),
            model.config.depth_size,
            config.depth_size
        );
        Ok(adapted)
    }

    /// A model of `config` that starts from what `self` computes, where `config` is `self`'s
    /// configuration with a DepthNet at least as wide in every stage (e.g. `small` → `medium`:
    /// the same function, see the module doc; `seed` draws the copies' weight shares) and/or
    /// DepthNet at another input size with the CRFs' pixel scales θα, θγ to match (e.g. `small`
    /// → `small-hr`: the same weights at twice the resolution, so every filter sees half the
    /// image it saw — a start for fine-tuning, not the same function). Any other difference is
    /// an error.
    pub fn adapted_to(&self, config: &NetConfig, seed: u64) -> Result<IterNet, NetError> {
        let old = self.config.depth_widths;
        let new = config.depth_widths;
        let same_otherwise = NetConfig {
            preset: config.preset,
            depth_widths: new,
            depth_size: config.depth_size,
            crf_theta_alpha: config.crf_theta_alpha,
            crf_theta_gamma: config.crf_theta_gamma,
            ..self.config.clone()
        } == *config;
        if !same_otherwise || old.iter().zip(&new).any(|(o, n)| n < o) {
            return Err(NetError::Config(format!(
                "a `{}` model cannot be adapted to `{}`: only DepthNet's widths (growing), its \
                 input size and the CRFs' pixel scales may differ",
                self.config.preset.name(),
                config.preset.name()
            )));
        }
        let device = self.depth.side_heads[0].weight.val().device();
        // A copy of SegNet that shares no batch-norm statistics with `self` (a clone would);
        // the DepthNet parts copied by clone below (CRF blocks, semantic branch) have none.
        let seg = detached_copy(
            crate::model::drawn(|| SegNet::new(config, &device)),
            &self.seg,
        );
        let mut depth = widen_depth(&self.depth, old, new, seed, &device);
        depth.window = CrfWindowConfig::of(config);
        Ok(IterNet {
            depth,
            seg,
            config: config.clone(),
            canonical: self.canonical,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::preset::Preset;
    use burn::tensor::Distribution;

    #[test]
    fn shares_of_each_channel_sum_to_one_and_differ() {
        let m = Mapping::new(3, 7, 5);
        assert_eq!(m.source, vec![0, 1, 2, 0, 1, 2, 0]);
        for c in 0..3 {
            let s: f32 = (0..7)
                .filter(|&k| m.source[k] == c)
                .map(|k| m.share[k])
                .sum();
            assert!((s - 1.0).abs() < 1e-6, "channel {c}: {s}");
        }
        assert!((m.share[0] - m.share[3]).abs() > 1e-4, "{:?}", m.share);
        assert_eq!(Mapping::new(4, 4, 5).share, vec![1.0; 4]);
    }

    fn max_abs_diff(a: Tensor<4>, b: Tensor<4>) -> f32 {
        (a - b).abs().max().into_scalar()
    }

    /// The widened DepthNet computes the narrow one's side outputs and cascade (random
    /// weights and random BN statistics, so every copied quantity matters).
    #[test]
    fn widening_preserves_depthnet() {
        let device = crate::cpu_device();
        let narrow_cfg = Preset::Tiny.config();
        let mut model = IterNet::new_seeded(&narrow_cfg, &device, 4);
        let randomise = |bn: &mut BatchNorm, seed: u64| {
            let c = bn.gamma.val().dims()[0];
            let r = |lo, hi| Tensor::<1>::random([c], Distribution::Uniform(lo, hi), &device);
            crate::with_generator(|| {
                device.seed(seed);
                bn.gamma = Param::from_tensor(r(0.5, 1.5));
                bn.beta = Param::from_tensor(r(-0.3, 0.3));
                bn.running_mean = RunningState::new(r(-0.5, 0.5));
                bn.running_var = RunningState::new(r(0.5, 2.0));
            });
        };
        let mut seed = 10;
        for stage in model
            .depth
            .encoder
            .iter_mut()
            .chain(model.depth.decoder.iter_mut())
        {
            for layer in &mut stage.layers {
                randomise(&mut layer.bn, seed);
                seed += 1;
            }
        }
        let mut wide_cfg = narrow_cfg.clone();
        wide_cfg.depth_widths = narrow_cfg.depth_widths.map(|w| 2 * w + 1);
        let wide = model.adapted_to(&wide_cfg, 3).unwrap();
        assert!(wide.parameter_count() > model.parameter_count());
        let [h, w] = narrow_cfg.depth_size;
        let (rgb, colour) = crate::with_generator(|| {
            (
                Tensor::<4>::random([2, 3, h, w], Distribution::Normal(0.0, 1.0), &device),
                Tensor::<4>::random([2, 3, h, w], Distribution::Uniform(0.0, 255.0), &device),
            )
        });
        let a = model.depth.forward(rgb.clone(), colour.clone(), None);
        let b = wide.depth.forward(rgb, colour, None);
        for (s, (x, y)) in a.sides.iter().zip(&b.sides).enumerate() {
            let d = max_abs_diff(x.clone(), y.clone());
            assert!(d < 1e-4, "side {s}: {d}");
        }
        let d = max_abs_diff(a.cascade, b.cascade);
        assert!(d < 1e-4, "cascade: {d}");
    }

    #[test]
    fn only_depthnet_widths_may_grow() {
        let device = crate::cpu_device();
        let model = IterNet::new_seeded(&Preset::Tiny.config(), &device, 1);
        let mut narrower = Preset::Tiny.config();
        narrower.depth_widths[2] -= 1;
        assert!(model.adapted_to(&narrower, 0).is_err());
        let mut other = Preset::Tiny.config();
        other.seg_widths[0] += 4;
        assert!(model.adapted_to(&other, 0).is_err());
        assert!(model.adapted_to(&Preset::Tiny.config(), 0).is_ok());
    }

    /// `small` → `small-hr`: the same weights, the CRF scales doubled with the resolution;
    /// SegNet's size (or anything else) differing is refused.
    #[test]
    fn a_small_model_resamples_to_small_hr() {
        let device = crate::cpu_device();
        let model = IterNet::new_seeded(&Preset::Small.config(), &device, 2);
        let hr = model.adapted_to(&Preset::SmallHr.config(), 0).unwrap();
        assert_eq!(hr.config, Preset::SmallHr.config());
        assert_eq!(hr.parameter_count(), model.parameter_count());
        assert_eq!(hr.depth.window.dilation, 2 * model.depth.window.dilation);
        assert_eq!(
            hr.depth.window.theta_gamma,
            2.0 * model.depth.window.theta_gamma
        );
        let a = to_floats(model.depth.side_heads[2].weight.val());
        let b = to_floats(hr.depth.side_heads[2].weight.val());
        assert_eq!(a, b);
        let mut other = Preset::SmallHr.config();
        other.seg_size = [192, 256];
        assert!(model.adapted_to(&other, 0).is_err());
    }

    /// The bundled `small` model widened to `medium` gives the same depth and labels through
    /// the whole alternating inference.
    #[test]
    fn the_bundled_model_widened_to_medium_infers_the_same() {
        let device = crate::cpu_device();
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../models/iternet-small.bpk"
        ));
        let small = IterNet::load(path, &device).unwrap();
        let medium = IterNet::load_initial(path, &Preset::Medium.config(), 7, &device).unwrap();
        assert_eq!(medium.config.preset, Preset::Medium);
        assert!(medium.parameter_count() > small.parameter_count() + 500_000);
        let (w, h) = (160, 120);
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                let v = |f: f32| (127.0 + 120.0 * f.sin()) as u8;
                [v(x * 0.11 + y * 0.02), v(y * 0.07), v((x + y) * 0.05)]
            })
            .collect();
        let rgb = iternet_core::RgbImage::from_vec(w, h, data).unwrap();
        let k = iternet_core::Intrinsics::primesense().scaled_to(w, h);
        let options = crate::InferenceOptions::default();
        let a = small.infer(&rgb, &k, options).unwrap();
        let b = medium.infer(&rgb, &k, options).unwrap();
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            let worst = x
                .depth
                .data
                .iter()
                .zip(&y.depth.data)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0, f32::max);
            assert!(worst < 1e-3, "iteration {i}: depth differs by {worst} m");
            if let (Some(l), Some(m)) = (&x.labels, &y.labels) {
                let same = l.data.iter().zip(&m.data).filter(|(p, q)| p == q).count();
                assert!(
                    same as f64 >= 0.999 * l.data.len() as f64,
                    "iteration {i}: {same}"
                );
            }
        }
    }
}
