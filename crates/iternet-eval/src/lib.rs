//! # iternet-eval — the metrics of the paper (DESIGN §7)
//!
//! - [`depth`]: per-image depth errors (rel, log10, rms, sq_rel, rms_log, silog, δ < 1.25ᵏ and
//!   δ < 1.15ᵏ) averaged over images, with the valid-pixel rule and the optional Eigen crop;
//! - [`seg`]: one confusion matrix over a whole set → pixel accuracy, mean accuracy, mean IoU,
//!   frequency-weighted IoU and per-class figures, for NYU-40 or the 13-class grouping;
//! - [`recon`]: accuracy / completeness / precision / recall / F-score of a reconstructed cloud
//!   against a ground-truth cloud at a distance threshold τ;
//! - [`registration`]: rotation / translation error of estimated poses, the success rule
//!   (< 5°, < 0.1 m) and statistics in which every view counts.
//!
//! Every result serialises to JSON with the keys the CLI documents and renders as a text table.
//! This crate computes numbers only: it reads no files and knows nothing of networks.
//!
//! ```
//! use iternet_core::DepthMap;
//! use iternet_eval::depth::{DepthEvaluator, Crop};
//! let gt = DepthMap::filled(4, 4, 2.0);
//! let pred = DepthMap::filled(4, 4, 2.4);
//! let mut eval = DepthEvaluator::new(Crop::None);
//! eval.add(&pred, &gt).unwrap();
//! let m = eval.finish().unwrap();
//! assert!((m.rel - 0.2).abs() < 1e-6);
//! assert_eq!(m.delta1, 1.0);
//! ```

pub mod depth;
pub mod recon;
pub mod registration;
pub mod seg;
pub mod table;

/// Errors of metric computation.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("size mismatch: {0}")]
    SizeMismatch(String),
    #[error("nothing to evaluate: {0}")]
    Empty(String),
}
