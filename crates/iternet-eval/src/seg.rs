//! Segmentation metrics (DESIGN §7) from one confusion matrix over all labelled pixels of a
//! set: rows = ground truth, columns = prediction; ground-truth void pixels are ignored; a void
//! prediction on a labelled pixel counts as wrong.

use crate::EvalError;
use crate::table;
use iternet_core::LabelMap;
use iternet_core::labels::ClassSet;
use serde::{Deserialize, Serialize};

/// Per-class figures (percent).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassMetrics {
    pub id: u8,
    pub name: String,
    /// Ground-truth pixels of the class.
    pub gt_pixels: u64,
    /// Pixels predicted as the class (on labelled pixels).
    pub pred_pixels: u64,
    /// diag / row, `None` when the class is absent from the ground truth.
    pub accuracy: Option<f64>,
    /// diag / (row + col − diag), `None` when the class is absent from both maps.
    pub iou: Option<f64>,
}

/// Set-level segmentation metrics, in percent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegMetrics {
    pub pixel_acc: f64,
    pub mean_acc: f64,
    pub miou: f64,
    pub fw_iou: f64,
    pub per_class: Vec<ClassMetrics>,
    pub n_images: usize,
    pub n_pixels: u64,
    pub classes: usize,
}

impl SegMetrics {
    /// Summary and per-class tables.
    pub fn table(&self, name: &str) -> String {
        let summary = table::render(
            &[
                "",
                "pixel acc %",
                "mean acc %",
                "mIoU %",
                "fwIoU %",
                "pixels",
            ],
            &[vec![
                name.to_string(),
                format!("{:.2}", self.pixel_acc),
                format!("{:.2}", self.mean_acc),
                format!("{:.2}", self.miou),
                format!("{:.2}", self.fw_iou),
                self.n_pixels.to_string(),
            ]],
        );
        let opt = |v: Option<f64>| v.map_or("—".to_string(), |x| format!("{x:.2}"));
        let rows: Vec<Vec<String>> = self
            .per_class
            .iter()
            .filter(|c| c.gt_pixels > 0 || c.pred_pixels > 0)
            .map(|c| {
                vec![
                    c.id.to_string(),
                    c.name.clone(),
                    c.gt_pixels.to_string(),
                    opt(c.accuracy),
                    opt(c.iou),
                ]
            })
            .collect();
        format!(
            "{summary}\n{}",
            table::render(&["id", "class", "gt pixels", "acc %", "IoU %"], &rows)
        )
    }
}

/// A confusion matrix accumulated over images.
#[derive(Debug, Clone)]
pub struct SegEvaluator {
    set: ClassSet,
    /// `(classes + 1)²`, index `gt * (classes + 1) + pred`; row 0 (void GT) stays empty.
    matrix: Vec<u64>,
    n_images: usize,
}

impl SegEvaluator {
    pub fn new(set: ClassSet) -> Self {
        let n = set.num_classes() + 1;
        SegEvaluator {
            set,
            matrix: vec![0; n * n],
            n_images: 0,
        }
    }

    /// Adds one image pair of NYU-40 ids (mapped into the class set).
    pub fn add(&mut self, pred: &LabelMap, gt: &LabelMap) -> Result<(), EvalError> {
        if pred.size() != gt.size() {
            return Err(EvalError::SizeMismatch(format!(
                "prediction is {}x{}, ground truth is {}x{}",
                pred.width, pred.height, gt.width, gt.height
            )));
        }
        let n = self.set.num_classes() + 1;
        for (&p, &g) in pred.data.iter().zip(&gt.data) {
            let g = self.set.map(g) as usize;
            if g == 0 {
                continue;
            }
            let p = (self.set.map(p) as usize).min(n - 1);
            self.matrix[g * n + p] += 1;
        }
        self.n_images += 1;
        Ok(())
    }

    /// The raw confusion matrix (row = GT, column = prediction).
    pub fn matrix(&self) -> &[u64] {
        &self.matrix
    }

    /// Metrics over everything added so far.
    pub fn finish(&self) -> Result<SegMetrics, EvalError> {
        let n = self.set.num_classes() + 1;
        let total: u64 = self.matrix.iter().sum();
        if total == 0 {
            return Err(EvalError::Empty("no labelled ground-truth pixel".into()));
        }
        let row = |c: usize| -> u64 { (0..n).map(|p| self.matrix[c * n + p]).sum() };
        let col = |c: usize| -> u64 { (1..n).map(|g| self.matrix[g * n + c]).sum() };
        let diag = |c: usize| self.matrix[c * n + c];
        let trace: u64 = (1..n).map(diag).sum();
        let mut per_class = Vec::with_capacity(n - 1);
        let (mut acc_sum, mut acc_n, mut iou_sum, mut iou_n, mut fw) =
            (0.0, 0usize, 0.0, 0usize, 0.0);
        for c in 1..n {
            let (r, k, d) = (row(c), col(c), diag(c));
            let accuracy = (r > 0).then(|| 100.0 * d as f64 / r as f64);
            let union = r + k - d;
            let iou = (union > 0).then(|| 100.0 * d as f64 / union as f64);
            if let Some(a) = accuracy {
                acc_sum += a;
                acc_n += 1;
            }
            if let Some(i) = iou {
                iou_sum += i;
                iou_n += 1;
                fw += r as f64 / total as f64 * i;
            }
            per_class.push(ClassMetrics {
                id: c as u8,
                name: self.set.name(c as u8).to_string(),
                gt_pixels: r,
                pred_pixels: k,
                accuracy,
                iou,
            });
        }
        Ok(SegMetrics {
            pixel_acc: 100.0 * trace as f64 / total as f64,
            mean_acc: acc_sum / acc_n.max(1) as f64,
            miou: iou_sum / iou_n.max(1) as f64,
            fw_iou: fw,
            per_class,
            n_images: self.n_images,
            n_pixels: total,
            classes: n - 1,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_confusion() {
        // GT:   1 1 1 2 | 2 0 0 3
        // pred: 1 1 2 2 | 0 5 1 3
        let gt = LabelMap::from_vec(4, 2, vec![1, 1, 1, 2, 2, 0, 0, 3]).unwrap();
        let pred = LabelMap::from_vec(4, 2, vec![1, 1, 2, 2, 0, 5, 1, 3]).unwrap();
        let mut e = SegEvaluator::new(ClassSet::Nyu40);
        e.add(&pred, &gt).unwrap();
        let m = e.finish().unwrap();
        // 6 labelled pixels; correct: 1,1,2,3 → 4.
        assert_eq!(m.n_pixels, 6);
        assert!((m.pixel_acc - 400.0 / 6.0).abs() < 1e-9);
        // acc: class1 2/3, class2 1/2 (void prediction is wrong), class3 1/1.
        assert!((m.mean_acc - 100.0 * (2.0 / 3.0 + 0.5 + 1.0) / 3.0).abs() < 1e-9);
        // IoU: class1 2/(3+2-2)=2/3; class2 1/(2+2-1)=1/3; class3 1/1. Class 5 predicted only
        // on void GT → ignored (absent from both over labelled pixels); other classes absent.
        let iou = [2.0 / 3.0, 1.0 / 3.0, 1.0];
        assert!((m.miou - 100.0 * iou.iter().sum::<f64>() / 3.0).abs() < 1e-9);
        let fw = 100.0 * (3.0 / 6.0 * iou[0] + 2.0 / 6.0 * iou[1] + 1.0 / 6.0 * iou[2]);
        assert!((m.fw_iou - fw).abs() < 1e-9);
        assert_eq!(m.per_class[4].iou, None);
        assert_eq!(m.per_class[0].pred_pixels, 2);
    }

    #[test]
    fn thirteen_class_grouping_merges_classes() {
        // wall (1) and door (8) are both "wall" in the 13-class set.
        let gt = LabelMap::from_vec(2, 1, vec![1, 8]).unwrap();
        let pred = LabelMap::from_vec(2, 1, vec![8, 1]).unwrap();
        let mut e40 = SegEvaluator::new(ClassSet::Nyu40);
        e40.add(&pred, &gt).unwrap();
        assert_eq!(e40.finish().unwrap().pixel_acc, 0.0);
        let mut e13 = SegEvaluator::new(ClassSet::Nyu13);
        e13.add(&pred, &gt).unwrap();
        let m = e13.finish().unwrap();
        assert_eq!(m.pixel_acc, 100.0);
        assert_eq!(m.classes, 13);
    }

    #[test]
    fn all_void_ground_truth_is_an_error() {
        let mut e = SegEvaluator::new(ClassSet::Nyu40);
        e.add(&LabelMap::filled(2, 2, 3), &LabelMap::filled(2, 2, 0))
            .unwrap();
        assert!(e.finish().is_err());
        assert!(
            e.add(&LabelMap::filled(3, 2, 3), &LabelMap::filled(2, 2, 0))
                .is_err()
        );
    }
}
