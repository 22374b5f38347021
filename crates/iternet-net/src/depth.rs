//! DepthNet: the depth sub-network of IterNet (Yang et al. 2020 §III-A; DESIGN §5).
//!
//! A VGG-like encoder whose 2×2 max-pooling keeps the argmax indices, a SegNet-style decoder
//! that unpools with them, five side outputs (one per decoder scale, upsampled to the input
//! size), the cascade of four continuous-CRF blocks that fuses them coarse to fine (multi-scale
//! CCRF of Xu et al. 2017), and IterNet's semantic branch: the label map → 7×7 conv + ReLU →
//! 1×1 conv → a depth observation that a fifth CRF, guided by the labels, fuses with the
//! cascade's output. With no labels (the first IterNet iteration) the output is the cascade's.
//!
//! One deliberate choice where DESIGN §5 leaves room: the semantic branch predicts a
//! label-dependent *correction* and CRF5's observation is `cascade + correction`. Labels alone
//! cannot say how far away this image's wall is, so an absolute label-only depth (we trained
//! one first: validation rel 0.24 against the cascade's 0.14) is an observation worse than the
//! cascade that CRF5 can only blend in, and made the labelled output worse than the unlabelled
//! one. As a residual, a zero correction reproduces the cascade and CRF5 becomes a
//! label-guided refinement (edge-aware smoothing within each labelled region plus per-class
//! offsets).

use burn::module::Module;
use burn::nn::conv::Conv2d;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Int, Tensor};
use serde::{Deserialize, Serialize};

use crate::blocks::{ConvStage, conv_same, conv1x1, pool_with_indices, resize_bilinear, unpool};
use crate::crf::{CrfBlock, CrfGuidance, CrfWindow, GuidanceKind};
use crate::fastconv::conv_module;
use crate::preset::{NUM_LABELS, NetConfig};

/// Depth (metres) that every depth head adds to its output, so that an untrained head starts at
/// a typical indoor distance.
pub const DEPTH_OFFSET: f32 = 2.5;

/// Width of the label embedding in front of the semantic branch's 7×7 conv (DESIGN §5 allows
/// one-hot or embedded labels; the embedding makes the 7×7 conv 5× cheaper than on 41 one-hot
/// channels).
pub const SEMANTIC_EMBEDDING: usize = 8;

/// How the semantic branch's output combines with the cascade's depth `d` to form CRF5's
/// observation (a property of the trained model, stored in its file).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SemanticCorrection {
    /// `d + c`, c in metres of the canonical camera (Yang et al. §III-A; model files written
    /// before the choice existed).
    #[default]
    Additive,
    /// `d · exp(c)`: c is a change of log depth, so the same label says "3 % further" in a
    /// small room and a large one. The cascade's errors are multiplicative per class (furniture
    /// about 10 % too far, walls and floor 4 % too near on the renders: README, "Round 14"),
    /// which an additive offset in metres cannot express across room sizes.
    Multiplicative,
}

impl SemanticCorrection {
    pub fn name(self) -> &'static str {
        match self {
            SemanticCorrection::Additive => "additive",
            SemanticCorrection::Multiplicative => "multiplicative",
        }
    }

    pub fn parse(text: &str) -> Result<Self, String> {
        match text {
            "additive" => Ok(SemanticCorrection::Additive),
            "multiplicative" => Ok(SemanticCorrection::Multiplicative),
            other => Err(format!(
                "unknown semantic correction `{other}` (additive, multiplicative)"
            )),
        }
    }

    /// CRF5's observation from the cascade's depth and the branch's (scaled) output.
    pub fn apply(self, cascade: Tensor<4>, correction: Tensor<4>) -> Tensor<4> {
        match self {
            SemanticCorrection::Additive => cascade + correction,
            SemanticCorrection::Multiplicative => cascade * correction.exp(),
        }
    }
}

/// How the semantic branch refines the cascade's depth at inference: `strength` scales its
/// correction (1: as trained), `label_crf` runs CRF5, the label-guided CRF, on the corrected
/// depth (off: the corrected depth is the output). The default is the network as trained
/// (Yang et al. §III-A). On rooms the model never saw, with *predicted* labels, both parts made
/// depth worse than the cascade alone — CRF5 smooths along wrong label boundaries and the
/// correction adds wrong classes' offsets — and a quarter of the correction without CRF5 made it
/// better (README, "Ablation"); the weaker setting is offered, not the default.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SemanticRefinement {
    pub strength: f32,
    pub label_crf: bool,
    /// Exponent γ of a per-pixel confidence gate: the refinement's change to the cascade's
    /// depth is weighted by pᵞ, p being SegNet's softmax probability of the label it gave
    /// the pixel, so unsure labels leave the cascade's depth alone. 0 (the default): no gate,
    /// the network as trained. Applied by the alternating inference (`IterNet::infer`), which
    /// has the class scores; [`DepthNet::refine_with_labels_as`] sees hard labels only.
    pub confidence_power: f32,
}

impl Default for SemanticRefinement {
    fn default() -> Self {
        SemanticRefinement {
            strength: 1.0,
            label_crf: true,
            confidence_power: 0.0,
        }
    }
}

/// Everything the depth network computes for one batch, each `[B, 1, H, W]` at input size.
#[derive(Debug, Clone)]
pub struct DepthOutput {
    /// Side outputs, coarsest (side 5, 1/16 scale) first.
    pub sides: Vec<Tensor<4>>,
    /// Output of the CRF cascade (CRF4).
    pub cascade: Tensor<4>,
    /// CRF5's observation (cascade + the semantic branch's correction), when labels were given.
    pub semantic: Option<Tensor<4>>,
    /// Final depth: CRF5's output with labels, else `cascade`.
    pub depth: Tensor<4>,
}

#[derive(Module, Debug)]
pub struct DepthNet {
    pub encoder: Vec<ConvStage>,
    pub decoder: Vec<ConvStage>,
    pub side_heads: Vec<Conv2d>,
    pub cascade: Vec<CrfBlock>,
    pub semantic_embed: Conv2d,
    pub semantic_conv: Conv2d,
    pub semantic_head: Conv2d,
    pub semantic_crf: CrfBlock,
    #[module(skip)]
    pub window: CrfWindowConfig,
    /// How the semantic branch's output meets the cascade's depth.
    #[module(skip)]
    pub correction: SemanticCorrection,
}

/// The CRF settings a [`DepthNet`] carries (plain data, not parameters).
#[derive(Debug, Clone, Copy)]
pub struct CrfWindowConfig {
    pub window: usize,
    pub dilation: usize,
    pub theta_alpha: f32,
    pub theta_beta: f32,
    pub theta_gamma: f32,
}

impl CrfWindowConfig {
    /// The CRF settings of `config`.
    pub fn of(config: &NetConfig) -> Self {
        CrfWindowConfig {
            window: config.crf_window,
            dilation: config.crf_dilation(),
            theta_alpha: config.crf_theta_alpha,
            theta_beta: config.crf_theta_beta,
            theta_gamma: config.crf_theta_gamma,
        }
    }
}

impl DepthNet {
    pub fn new(config: &NetConfig, device: &Device) -> Self {
        let w = config.depth_widths;
        let mut encoder = Vec::new();
        let mut c_in = 3;
        for (&width, &convs) in w.iter().zip(&config.depth_convs) {
            encoder.push(ConvStage::new(c_in, width, convs, 1, device));
            c_in = width;
        }
        // decoder[s] runs at scale 1/2^s after unpooling stage s and maps w[s] → w[s−1].
        let decoder = (0..5)
            .map(|s: usize| ConvStage::new(w[s], w[s.saturating_sub(1)], 1, 1, device))
            .collect();
        let side_heads = (0..5usize)
            .map(|s| conv1x1(w[s.saturating_sub(1)], 1, device))
            .collect();
        let cascade = (0..4)
            .map(|_| CrfBlock::new(config.crf_iterations, device))
            .collect();
        DepthNet {
            encoder,
            decoder,
            side_heads,
            cascade,
            semantic_embed: conv1x1(NUM_LABELS, SEMANTIC_EMBEDDING, device),
            semantic_conv: conv_same(SEMANTIC_EMBEDDING, config.semantic_width, 7, 1, device),
            semantic_head: conv1x1(config.semantic_width, 1, device),
            semantic_crf: CrfBlock::new(config.crf_iterations, device),
            window: CrfWindowConfig::of(config),
            correction: SemanticCorrection::default(),
        }
    }

    /// Switches how the semantic branch's output meets the cascade's depth. A change zeroes
    /// the branch's last layer, so that the branch starts from no correction (the old mode's
    /// weights mean something else in the new one); the same mode leaves it as it is.
    pub fn set_correction(&mut self, correction: SemanticCorrection) {
        if self.correction == correction {
            return;
        }
        self.correction = correction;
        let head = &mut self.semantic_head;
        head.weight = burn::module::Param::from_tensor(head.weight.val().zeros_like());
        head.bias = head
            .bias
            .take()
            .map(|b| burn::module::Param::from_tensor(b.val().zeros_like()));
    }

    fn crf_window(&self) -> CrfWindow {
        CrfWindow {
            window: self.window.window,
            dilation: self.window.dilation,
            theta_alpha: self.window.theta_alpha,
            theta_gamma: self.window.theta_gamma,
        }
    }

    /// The five side outputs (coarsest first), each upsampled to the input size.
    /// `rgb` is `[B, 3, H, W]`, normalised (see [`crate::tensors::normalise_rgb`]).
    pub fn side_outputs(&self, rgb: Tensor<4>) -> Vec<Tensor<4>> {
        let [_, _, h, w] = rgb.dims();
        let mut x = rgb;
        let mut pools = Vec::new();
        for stage in &self.encoder {
            x = stage.forward(x);
            let [_, _, sh, sw] = x.dims();
            let (pooled, indices) = pool_with_indices(x);
            pools.push((indices, [sh, sw]));
            x = pooled;
        }
        let mut sides = Vec::with_capacity(5);
        for s in (0..5).rev() {
            let (indices, size) = pools[s].clone();
            x = self.decoder[s].forward(unpool(x, indices, size));
            let side = conv_module(&self.side_heads[s], x.clone()).add_scalar(DEPTH_OFFSET);
            sides.push(resize_bilinear(side, [h, w]));
        }
        sides
    }

    /// The semantic branch alone: one-hot labels `[B, 41, H, W]` → a learned 8-d label
    /// embedding (1×1 conv) → 7×7 conv + ReLU → 1×1 conv → a depth correction that
    /// [`DepthNet::correction`] combines with the cascade's estimate into CRF5's observation
    /// (metres added, or log depth).
    pub fn semantic_correction(&self, onehot: Tensor<4>) -> Tensor<4> {
        let embedded = conv_module(&self.semantic_embed, onehot);
        let hidden = relu(conv_module(&self.semantic_conv, embedded));
        conv_module(&self.semantic_head, hidden)
    }

    /// The semantic branch and CRF5 on a cascade output (`[B, 1, H, W]`) and label ids
    /// (`[B, H, W]`): returns CRF5's observation and its output. The cascade does not depend on
    /// the labels, so the alternating inference computes it once and calls this per iteration.
    pub fn refine_with_labels(
        &self,
        cascade: Tensor<4>,
        labels: Tensor<3, Int>,
    ) -> (Tensor<4>, Tensor<4>) {
        self.refine_with_labels_as(cascade, labels, SemanticRefinement::default())
    }

    /// [`DepthNet::refine_with_labels`] with the correction scaled and CRF5 optional
    /// ([`SemanticRefinement`]); the default is the trained network.
    pub fn refine_with_labels_as(
        &self,
        cascade: Tensor<4>,
        labels: Tensor<3, Int>,
        refinement: SemanticRefinement,
    ) -> (Tensor<4>, Tensor<4>) {
        let onehot = crate::tensors::one_hot(labels.clone());
        let correction = self.semantic_correction(onehot);
        let correction = if refinement.strength == 1.0 {
            correction
        } else {
            correction.mul_scalar(refinement.strength)
        };
        let semantic = self.correction.apply(cascade.clone(), correction);
        if !refinement.label_crf {
            return (semantic.clone(), semantic);
        }
        let [b, h, w] = labels.dims();
        let ids = labels.float().reshape([b, 1, h, w]);
        let label_guidance = CrfGuidance::new(ids, GuidanceKind::Labels, self.crf_window());
        let depth = self
            .semantic_crf
            .forward(cascade, semantic.clone(), &label_guidance);
        (semantic, depth)
    }

    /// Full forward pass. `colour` is the guidance image `[B, 3, H, W]` on the 0..255 scale;
    /// `labels` (ids `[B, H, W]`) switch the semantic branch on.
    pub fn forward(
        &self,
        rgb: Tensor<4>,
        colour: Tensor<4>,
        labels: Option<Tensor<3, Int>>,
    ) -> DepthOutput {
        let sides = self.side_outputs(rgb);
        let window = self.crf_window();
        let guidance = CrfGuidance::new(
            colour,
            GuidanceKind::Colour {
                theta_beta: self.window.theta_beta,
            },
            window,
        );
        let mut p = sides[0].clone();
        for (block, side) in self.cascade.iter().zip(&sides[1..]) {
            p = block.forward(p, side.clone(), &guidance);
        }
        let cascade = p;
        let (semantic, depth) = match labels {
            Some(labels) => {
                let (semantic, depth) = self.refine_with_labels(cascade.clone(), labels);
                (Some(semantic), depth)
            }
            None => (None, cascade.clone()),
        };
        DepthOutput {
            sides,
            cascade,
            semantic,
            depth,
        }
    }
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Device, Distribution, Int, Tensor};

    use super::{SemanticCorrection, SemanticRefinement};
    use crate::model::IterNet;
    use crate::preset::{NUM_LABELS, Preset};

    fn max_abs_diff(a: Tensor<4>, b: Tensor<4>) -> f32 {
        (a - b).abs().max().into_scalar()
    }

    /// A random cascade depth (1–4 m) and random label ids at the tiny preset's depth size.
    fn random_cascade_and_labels(device: &Device) -> (Tensor<4>, Tensor<3, Int>) {
        let [h, w] = Preset::Tiny.config().depth_size;
        crate::with_generator(|| {
            (
                Tensor::<4>::random([1, 1, h, w], Distribution::Uniform(1.0, 4.0), device),
                Tensor::<3, Int>::random(
                    [1, h, w],
                    Distribution::Uniform(0.0, NUM_LABELS as f64),
                    device,
                ),
            )
        })
    }

    /// The multiplicative correction: switching zeroes the branch's output (the observation is
    /// the cascade), a trained branch scales depth by exp(c) — so a cascade twice as far gives
    /// an observation exactly twice as far, where the additive one adds the same metres.
    #[test]
    fn the_multiplicative_correction_starts_at_identity_and_scales_with_the_depth() {
        let device = Device::flex();
        let mut model = IterNet::new_seeded(&Preset::Tiny.config(), &device, 5);
        let (cascade, labels) = random_cascade_and_labels(&device);
        let no_crf = SemanticRefinement {
            label_crf: false,
            ..SemanticRefinement::default()
        };
        let additive = model.depth.clone();
        let (near, _) = additive.refine_with_labels_as(cascade.clone(), labels.clone(), no_crf);
        let (far, _) =
            additive.refine_with_labels_as(cascade.clone().mul_scalar(2.0), labels.clone(), no_crf);
        let offset = near.clone() - cascade.clone();
        assert!(
            max_abs_diff(far - cascade.clone().mul_scalar(2.0), offset.clone()) < 1e-5,
            "additive: the same metres at twice the depth"
        );

        model
            .depth
            .set_correction(SemanticCorrection::Multiplicative);
        let (obs, _) = model
            .depth
            .refine_with_labels_as(cascade.clone(), labels.clone(), no_crf);
        assert_eq!(
            max_abs_diff(obs, cascade.clone()),
            0.0,
            "a fresh switch is identity"
        );
        // The branch as trained (the additive model's weights back in the head) under the new
        // mode: exp(c) times the depth, at any depth.
        model.depth.semantic_head = additive.semantic_head.clone();
        let (obs, _) = model
            .depth
            .refine_with_labels_as(cascade.clone(), labels.clone(), no_crf);
        let expected = cascade.clone() * offset.exp();
        assert!(max_abs_diff(obs.clone(), expected) < 1e-5);
        let (obs_far, _) = model.depth.refine_with_labels_as(
            cascade.clone().mul_scalar(2.0),
            labels.clone(),
            no_crf,
        );
        assert!(max_abs_diff(obs_far, obs.mul_scalar(2.0)) < 1e-5);
        // Switching to the mode it has changes nothing.
        let before = model.depth.semantic_head.weight.val();
        model
            .depth
            .set_correction(SemanticCorrection::Multiplicative);
        assert_eq!(
            max_abs_diff(before, model.depth.semantic_head.weight.val()),
            0.0
        );
        assert_eq!(
            SemanticCorrection::parse("multiplicative"),
            Ok(SemanticCorrection::Multiplicative)
        );
        assert!(SemanticCorrection::parse("times").is_err());
    }

    /// The default refinement is the trained network's; without CRF5 the output is the
    /// cascade plus the scaled correction (0: the cascade itself).
    #[test]
    fn semantic_refinement_scales_the_correction_and_skips_crf5() {
        let device = Device::flex();
        let model = IterNet::new_seeded(&Preset::Tiny.config(), &device, 3);
        let (cascade, labels) = random_cascade_and_labels(&device);
        let net = &model.depth;
        let trained = net.refine_with_labels(cascade.clone(), labels.clone());
        let default = net.refine_with_labels_as(
            cascade.clone(),
            labels.clone(),
            SemanticRefinement::default(),
        );
        assert_eq!(max_abs_diff(trained.1.clone(), default.1), 0.0);
        let correction = trained.0.clone() - cascade.clone();
        assert!(max_abs_diff(correction.clone(), correction.zeros_like()) > 0.0);
        let off = |strength| SemanticRefinement {
            strength,
            label_crf: false,
            ..SemanticRefinement::default()
        };
        let (obs, out) = net.refine_with_labels_as(cascade.clone(), labels.clone(), off(0.25));
        assert_eq!(
            max_abs_diff(obs, out.clone()),
            0.0,
            "without CRF5 the observation is the output"
        );
        let expected = cascade.clone() + correction.mul_scalar(0.25);
        assert!(max_abs_diff(out, expected) < 1e-6);
        let (_, none) = net.refine_with_labels_as(cascade.clone(), labels, off(0.0));
        assert_eq!(max_abs_diff(none, cascade), 0.0);
    }
}
