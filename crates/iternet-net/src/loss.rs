//! Training losses: the paper's L1 depth loss and cross-entropy (Yang et al. 2020 §IV-A), and
//! the two losses modern monocular depth adds for scale-consistent shape and sharp edges:
//!
//! * the scale-invariant log loss of Eigen et al. (NIPS 2014, eq. 4) with BTS's λ = 0.85
//!   (Lee et al. 2019): with `g = log p − log t` over an image's valid pixels,
//!   `L = mean(g²) − λ · mean(g)²` — it scores the shape of the depth map and leaves
//!   (1 − λ) of the weight on its overall scale;
//! * the multi-scale gradient-matching loss of MegaDepth (Li & Snavely, CVPR 2018, eq. 3): the
//!   same log-depth residual `R = log p − log t`, its horizontal and vertical differences
//!   `|∇ₓR| + |∇ᵧR|` averaged over pixel pairs that are both valid, at four scales (every
//!   2ᵏ-th pixel, k = 0..3), summed — a depth edge in the wrong place or blurred across
//!   several pixels costs, a uniform scale error does not.
//!
//! * the mean absolute log error `mean |log p − log t|` — for errors of a few per cent the
//!   relative error `|p − t| / t` that the paper's tables report (Table I–III, "rel"), where L1
//!   in metres weighs a far pixel's error as much as a near pixel's of the same size in metres
//!   and so favours far surfaces over near ones.
//!
//! Every loss is a mean over the valid pixels of the batch (`mask` 1 = valid), so a batch of
//! empty masks gives 0 rather than NaN.

use burn::nn::loss::CrossEntropyLossConfig;
use burn::tensor::{Int, Tensor, s};
use serde::{Deserialize, Serialize};

/// BTS's variance weight of the scale-invariant log loss.
pub const SILOG_LAMBDA: f32 = 0.85;
/// Scales of the gradient-matching loss (strides 1, 2, 4, 8).
pub const GRADIENT_SCALES: usize = 4;
/// Depth below which predictions are clamped before the logarithm (m).
const MIN_LOG_DEPTH: f32 = 1e-3;

/// Mean absolute error over valid pixels (L1 depth loss).
pub fn masked_l1(pred: Tensor<4>, gt: Tensor<4>, mask: Tensor<4>) -> Tensor<1> {
    let n = mask.clone().sum().clamp_min(1.0);
    ((pred - gt).abs() * mask).sum() / n
}

/// Mean absolute log error `mean |log p − log t|` over valid pixels (≈ the relative error).
pub fn log_l1(pred: Tensor<4>, gt: Tensor<4>, mask: Tensor<4>) -> Tensor<1> {
    let n = mask.clone().sum().clamp_min(1.0);
    log_residual(pred, gt, mask).abs().sum() / n
}

/// `log p − log t` on valid pixels, 0 elsewhere.
fn log_residual(pred: Tensor<4>, gt: Tensor<4>, mask: Tensor<4>) -> Tensor<4> {
    // Invalid targets are 0: give them a harmless value before the logarithm.
    let safe_gt = gt.clone() * mask.clone() + (mask.clone().neg() + 1.0);
    (pred.clamp_min(MIN_LOG_DEPTH).log() - safe_gt.clamp_min(MIN_LOG_DEPTH).log()) * mask
}

/// Scale-invariant log loss (Eigen et al. 2014, eq. 4; λ = [`SILOG_LAMBDA`]), per image and
/// averaged over the images of the batch that have valid pixels.
pub fn silog(pred: Tensor<4>, gt: Tensor<4>, mask: Tensor<4>) -> Tensor<1> {
    let [b, _, _, _] = pred.dims();
    let g = log_residual(pred, gt, mask.clone());
    let n = mask.sum_dims(&[1, 2, 3]).reshape([b]);
    let has = n.clone().greater_elem(0.0).float();
    let n = n.clamp_min(1.0);
    let mean_sq = g.clone().square().sum_dims(&[1, 2, 3]).reshape([b]) / n.clone();
    let mean = g.sum_dims(&[1, 2, 3]).reshape([b]) / n;
    let per_image = (mean_sq - mean.square().mul_scalar(SILOG_LAMBDA)) * has.clone();
    per_image.sum() / has.sum().clamp_min(1.0)
}

/// Multi-scale gradient-matching loss on log depth (Li & Snavely 2018, eq. 3), summed over
/// [`GRADIENT_SCALES`] scales; a scale stops the sum once the image is under 2 pixels.
pub fn gradient_matching(pred: Tensor<4>, gt: Tensor<4>, mask: Tensor<4>) -> Tensor<1> {
    let mut r = log_residual(pred, gt, mask.clone());
    let mut m = mask;
    let mut total: Option<Tensor<1>> = None;
    for k in 0..GRADIENT_SCALES {
        if k > 0 {
            r = r.slice(s![.., .., ..;2, ..;2]);
            m = m.slice(s![.., .., ..;2, ..;2]);
        }
        let [_, _, h, w] = r.dims();
        if h < 2 || w < 2 {
            break;
        }
        let dx_mask =
            m.clone().slice(s![.., .., .., 1..]) * m.clone().slice(s![.., .., .., ..w - 1]);
        let dy_mask =
            m.clone().slice(s![.., .., 1.., ..]) * m.clone().slice(s![.., .., ..h - 1, ..]);
        let dx = (r.clone().slice(s![.., .., .., 1..]) - r.clone().slice(s![.., .., .., ..w - 1]))
            .abs()
            * dx_mask.clone();
        let dy = (r.clone().slice(s![.., .., 1.., ..]) - r.clone().slice(s![.., .., ..h - 1, ..]))
            .abs()
            * dy_mask.clone();
        let pairs = (dx_mask.sum() + dy_mask.sum()).clamp_min(1.0);
        let term = (dx.sum() + dy.sum()) / pairs;
        total = Some(match total {
            Some(t) => t + term,
            None => term,
        });
    }
    total.expect("at least one scale (the input is ≥ 2×2)")
}

/// Weights of the depth loss terms (stored in a run's options; the paper's loss is L1 alone).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthLoss {
    pub l1: f64,
    /// Weight of [`silog`].
    pub silog: f64,
    /// Weight of [`gradient_matching`].
    pub gradient: f64,
    /// Weight of [`log_l1`] (absent from run files written before it existed: 0).
    #[serde(default)]
    pub log: f64,
}

impl Default for DepthLoss {
    /// The paper's loss: L1 alone.
    fn default() -> Self {
        DepthLoss {
            l1: 1.0,
            silog: 0.0,
            gradient: 0.0,
            log: 0.0,
        }
    }
}

impl DepthLoss {
    /// L1 (which alone carries the metric scale) plus the shape and edge terms. For errors of
    /// rel ≈ 0.1–0.15 at room distances the L1 term is a few tenths of a metre, `silog` a few
    /// hundredths and `gradient` about a tenth; the weights bring both near the L1 term.
    pub fn sharp() -> Self {
        DepthLoss {
            l1: 1.0,
            silog: 4.0,
            gradient: 2.0,
            log: 0.0,
        }
    }

    /// Parses `l1=1,silog=2,gradient=1,log=1` (any subset; missing terms are 0), `paper` or
    /// `sharp`.
    pub fn parse(text: &str) -> Result<Self, String> {
        match text {
            "paper" => return Ok(DepthLoss::default()),
            "sharp" => return Ok(DepthLoss::sharp()),
            _ => {}
        }
        let mut out = DepthLoss {
            l1: 0.0,
            silog: 0.0,
            gradient: 0.0,
            log: 0.0,
        };
        for part in text.split(',') {
            let (name, value) = part.split_once('=').ok_or_else(|| {
                format!("`{part}`: expected NAME=WEIGHT (l1, silog, gradient, log)")
            })?;
            let w: f64 = value
                .trim()
                .parse()
                .map_err(|_| format!("`{part}`: weight is not a number"))?;
            if !(w.is_finite() && w >= 0.0) {
                return Err(format!("`{part}`: weight must be finite and ≥ 0"));
            }
            match name.trim() {
                "l1" => out.l1 = w,
                "silog" => out.silog = w,
                "gradient" => out.gradient = w,
                "log" => out.log = w,
                other => {
                    return Err(format!(
                        "unknown depth loss term `{other}` (l1, silog, gradient, log)"
                    ));
                }
            }
        }
        if out.l1 + out.silog + out.gradient + out.log == 0.0 {
            return Err("every depth loss weight is 0".into());
        }
        Ok(out)
    }

    /// The weighted loss of one depth output.
    pub fn of(&self, pred: Tensor<4>, gt: Tensor<4>, mask: Tensor<4>) -> Tensor<1> {
        let mut loss = masked_l1(pred.clone(), gt.clone(), mask.clone()).mul_scalar(self.l1);
        if self.log > 0.0 {
            loss = loss + log_l1(pred.clone(), gt.clone(), mask.clone()).mul_scalar(self.log);
        }
        if self.silog > 0.0 {
            loss = loss + silog(pred.clone(), gt.clone(), mask.clone()).mul_scalar(self.silog);
        }
        if self.gradient > 0.0 {
            loss = loss + gradient_matching(pred, gt, mask).mul_scalar(self.gradient);
        }
        loss
    }
}

/// Cross-entropy over classes 1..40, void (0) ignored.
pub fn seg_loss(scores: Tensor<4>, labels: Tensor<3, Int>) -> Tensor<1> {
    let [b, c, h, w] = scores.dims();
    let logits = scores.permute([0, 2, 3, 1]).reshape([b * h * w, c]);
    let targets = labels.reshape([b * h * w]);
    CrossEntropyLossConfig::new()
        .with_pad_tokens(Some(vec![0]))
        .init(&logits.device())
        .forward(logits, targets)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    fn t(v: &[f32], h: usize, w: usize) -> Tensor<4> {
        Tensor::from_data(TensorData::new(v.to_vec(), [1, 1, h, w]), &Device::flex())
    }

    fn value(x: Tensor<1>) -> f32 {
        x.into_scalar::<f32>()
    }

    #[test]
    fn silog_matches_the_hand_computation() {
        // g = log(2/1), log(1/1), log(e) on three valid pixels; the fourth is invalid.
        let e = std::f32::consts::E;
        let pred = t(&[2.0, 1.0, e, 5.0], 2, 2);
        let gt = t(&[1.0, 1.0, 1.0, 0.0], 2, 2);
        let mask = t(&[1.0, 1.0, 1.0, 0.0], 2, 2);
        let l2 = 2f32.ln();
        let mean_sq = (l2 * l2 + 0.0 + 1.0) / 3.0;
        let mean = (l2 + 0.0 + 1.0) / 3.0;
        let expected = mean_sq - SILOG_LAMBDA * mean * mean;
        assert!((value(silog(pred, gt, mask)) - expected).abs() < 1e-5);
    }

    #[test]
    fn log_l1_matches_the_hand_computation_and_weighs_near_errors_more() {
        // |log 2|, |log 1|, |log 0.5| on three valid pixels; the fourth is invalid.
        let pred = t(&[2.0, 1.0, 0.5, 5.0], 2, 2);
        let gt = t(&[1.0, 1.0, 1.0, 0.0], 2, 2);
        let mask = t(&[1.0, 1.0, 1.0, 0.0], 2, 2);
        let expected = 2.0 * 2f32.ln() / 3.0;
        let got = value(log_l1(pred, gt, mask.clone()));
        assert!((got - expected).abs() < 1e-5, "{got} vs {expected}");
        // The same 0.5 m error costs four times as much at 1 m as at 4 m (L1: the same).
        let one = t(&[1.0], 1, 1);
        let near = value(log_l1(t(&[1.5], 1, 1), one.clone(), one.clone()));
        let far = value(log_l1(t(&[4.5], 1, 1), t(&[4.0], 1, 1), one.clone()));
        assert!((near / far - 1.5f32.ln() / 1.125f32.ln()).abs() < 1e-3);
        // Combined with the other terms by its weight.
        let loss = DepthLoss {
            l1: 0.0,
            silog: 0.0,
            gradient: 0.0,
            log: 2.0,
        };
        let combined = value(loss.of(t(&[1.5], 1, 1), one.clone(), one));
        assert!((combined - 2.0 * near).abs() < 1e-6);
    }

    #[test]
    fn silog_forgives_most_of_a_global_scale() {
        let gt = t(&[1.0, 2.0, 3.0, 4.0], 2, 2);
        let mask = t(&[1.0; 4], 2, 2);
        let scaled = gt.clone().mul_scalar(1.5);
        let l = value(silog(scaled, gt.clone(), mask.clone()));
        // g = log 1.5 everywhere: (1 − λ) log²1.5.
        let expected = (1.0 - SILOG_LAMBDA) * 1.5f32.ln().powi(2);
        assert!((l - expected).abs() < 1e-5, "{l} vs {expected}");
        // An empty mask gives 0, not NaN.
        let none = t(&[0.0; 4], 2, 2);
        assert_eq!(value(silog(gt.clone(), gt, none)), 0.0);
    }

    #[test]
    fn gradient_matching_matches_the_hand_computation() {
        // 2×4 residual R = log(pred/gt): log 2 at (0,1), 0 elsewhere; all valid.
        let gt = t(&[1.0; 8], 2, 4);
        let pred = t(&[1.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0], 2, 4);
        let mask = t(&[1.0; 8], 2, 4);
        let l2 = 2f32.ln();
        // Scale 1: horizontal pairs 2×3 = 6, two of them differ by log 2; vertical pairs 4,
        // one differs: 3 log 2 / 10. Scale 2 is 1×2: the sum stops.
        let expected = 3.0 * l2 / 10.0;
        let l = value(gradient_matching(pred, gt, mask));
        assert!((l - expected).abs() < 1e-5, "{l} vs {expected}");
    }

    #[test]
    fn gradient_matching_ignores_scale_and_invalid_pairs() {
        let gt = t(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 2, 3);
        let mask = t(&[1.0, 1.0, 0.0, 1.0, 1.0, 1.0], 2, 3);
        let l = value(gradient_matching(
            gt.clone().mul_scalar(3.0),
            gt.clone(),
            mask.clone(),
        ));
        assert!(l.abs() < 1e-6, "a global scale costs nothing: {l}");
        // A wrong value next to an invalid pixel counts only through its valid pairs: valid
        // pairs are (0,0)-(0,1), (1,0)-(1,1), (1,1)-(1,2) horizontally and (0,0)-(1,0),
        // (0,1)-(1,1) vertically; pixel (0,1) off by ×2 is in two of the five.
        let pred = t(&[1.0, 4.0, 3.0, 4.0, 5.0, 6.0], 2, 3);
        let l = value(gradient_matching(pred, gt, mask));
        let expected = 2.0 * 2f32.ln() / 5.0;
        assert!((l - expected).abs() < 1e-5, "{l} vs {expected}");
    }

    #[test]
    fn depth_loss_parses_and_refuses_nonsense() {
        assert_eq!(DepthLoss::parse("paper").unwrap(), DepthLoss::default());
        let d = DepthLoss::parse("l1=1, silog=0.5").unwrap();
        assert_eq!((d.l1, d.silog, d.gradient, d.log), (1.0, 0.5, 0.0, 0.0));
        let d = DepthLoss::parse("log=1").unwrap();
        assert_eq!((d.l1, d.silog, d.gradient, d.log), (0.0, 0.0, 0.0, 1.0));
        assert!(DepthLoss::parse("log=0").is_err());
        assert!(DepthLoss::parse("l2=1").is_err());
        assert!(DepthLoss::parse("l1=-1").is_err());
        assert!(DepthLoss::parse("l1=0").is_err());
        assert!(DepthLoss::parse("l1=nan").is_err());
    }
}
