//! Reconstruction metrics (DESIGN §7; Tanks-and-Temples style): accuracy = mean distance from
//! reconstructed points to the nearest ground-truth point (m); completeness (= recall) = % of
//! ground-truth points with a reconstructed point within τ; precision = % of reconstructed
//! points within τ of the ground truth; F-score = 2PR / (P + R).

use crate::EvalError;
use crate::table;
use iternet_geometry::spatial::PointIndex;
use nalgebra::Point3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Reconstruction quality of a cloud against ground truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReconMetrics {
    /// Mean nearest-neighbour distance, reconstruction → GT (m).
    pub accuracy: f64,
    /// % of GT points within τ of the reconstruction.
    pub completeness: f64,
    /// % of reconstructed points within τ of the GT.
    pub precision: f64,
    /// Same as completeness (%).
    pub recall: f64,
    /// Harmonic mean of precision and recall (%).
    pub fscore: f64,
    /// τ (m).
    pub threshold: f64,
    pub n_pred: usize,
    pub n_gt: usize,
}

impl ReconMetrics {
    pub const HEADER: [&'static str; 8] = [
        "",
        "accuracy (m)",
        "completeness %",
        "precision %",
        "recall %",
        "F-score %",
        "τ (m)",
        "points",
    ];

    /// One row under [`ReconMetrics::HEADER`].
    pub fn row(&self, name: &str) -> Vec<String> {
        vec![
            name.to_string(),
            format!("{:.4}", self.accuracy),
            format!("{:.2}", self.completeness),
            format!("{:.2}", self.precision),
            format!("{:.2}", self.recall),
            format!("{:.2}", self.fscore),
            format!("{:.3}", self.threshold),
            self.n_pred.to_string(),
        ]
    }

    /// A one-row text table.
    pub fn table(&self, name: &str) -> String {
        table::render(&Self::HEADER, &[self.row(name)])
    }
}

/// Nearest-neighbour distance of each query point to the indexed set (m).
pub fn nearest_distances(index: &PointIndex, queries: &[Point3<f32>]) -> Vec<f64> {
    queries
        .par_iter()
        .map(|q| {
            index
                .nearest(q)
                .map_or(f64::INFINITY, |(_, d2)| (d2 as f64).sqrt())
        })
        .collect()
}

/// Compares a reconstructed cloud with the ground truth at threshold `tau` (m).
pub fn evaluate(
    pred: &[Point3<f32>],
    gt: &[Point3<f32>],
    tau: f64,
) -> Result<ReconMetrics, EvalError> {
    if pred.is_empty() {
        return Err(EvalError::Empty("reconstructed cloud has no point".into()));
    }
    if gt.is_empty() {
        return Err(EvalError::Empty("ground-truth cloud has no point".into()));
    }
    if !(tau.is_finite() && tau > 0.0) {
        return Err(EvalError::Empty(format!(
            "threshold must be positive, got {tau}"
        )));
    }
    let gt_index = PointIndex::new(gt);
    let pred_index = PointIndex::new(pred);
    let d_pred = nearest_distances(&gt_index, pred);
    let d_gt = nearest_distances(&pred_index, gt);
    let accuracy = d_pred.iter().sum::<f64>() / d_pred.len() as f64;
    let precision =
        100.0 * d_pred.iter().filter(|&&d| d <= tau).count() as f64 / d_pred.len() as f64;
    let recall = 100.0 * d_gt.iter().filter(|&&d| d <= tau).count() as f64 / d_gt.len() as f64;
    let fscore = if precision + recall > 0.0 {
        2.0 * precision * recall / (precision + recall)
    } else {
        0.0
    };
    Ok(ReconMetrics {
        accuracy,
        completeness: recall,
        precision,
        recall,
        fscore,
        threshold: tau,
        n_pred: pred.len(),
        n_gt: gt.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_reconstruction() {
        // GT on a line x = 0..9 (spacing 1); prediction: 3 points at distances 0, 0.05, 0.5.
        let gt: Vec<_> = (0..10).map(|i| Point3::new(i as f32, 0.0, 0.0)).collect();
        let pred = vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.05, 0.0),
            Point3::new(5.0, 0.5, 0.0),
        ];
        let m = evaluate(&pred, &gt, 0.1).unwrap();
        assert!((m.accuracy - 0.55 / 3.0).abs() < 1e-6);
        assert!((m.precision - 200.0 / 3.0).abs() < 1e-9);
        assert!((m.completeness - 20.0).abs() < 1e-9);
        let f = 2.0 * (200.0 / 3.0) * 20.0 / (200.0 / 3.0 + 20.0);
        assert!((m.fscore - f).abs() < 1e-9);
        assert!(evaluate(&[], &gt, 0.1).is_err());
        assert!(evaluate(&pred, &gt, 0.0).is_err());
    }
}
