//! The ablation study of Yang et al. 2020, Table VIII and Fig. 14, on a dataset split:
//! the full model (F), depth without semantics (F-S: DepthNet's semantic branch off), and
//! segmentation without depth (F-D: SegNet's HHA input zeroed), plus the metrics of F after
//! every iteration 0..K of the alternating inference (the convergence curve).

use std::path::Path;

use iternet_core::labels::ClassSet;
use iternet_eval::depth::{Crop, DepthEvaluator, DepthMetrics};
use iternet_eval::seg::{SegEvaluator, SegMetrics};
use serde::Serialize;

use crate::NetError;
use crate::model::{InferenceOptions, IterNet, Iteration};
use iternet_core::{DepthMap, LabelMap};

/// Depth and segmentation metrics of one configuration (segmentation absent for iteration 0).
#[derive(Debug, Clone, Serialize)]
pub struct VariantMetrics {
    pub name: String,
    pub depth: DepthMetrics,
    pub seg: Option<SegMetrics>,
}

/// The whole study.
#[derive(Debug, Clone, Serialize)]
pub struct Ablation {
    pub split: String,
    pub frames: usize,
    pub iterations: usize,
    /// F, F-S and F-D at iteration K.
    pub variants: Vec<VariantMetrics>,
    /// F after iterations 0..=K.
    pub convergence: Vec<VariantMetrics>,
}

struct Accumulator {
    depth: DepthEvaluator,
    seg: SegEvaluator,
    has_seg: bool,
}

impl Accumulator {
    fn new() -> Self {
        Accumulator {
            depth: DepthEvaluator::new(Crop::None),
            seg: SegEvaluator::new(ClassSet::Nyu40),
            has_seg: false,
        }
    }

    fn finish(&self, name: &str) -> Result<VariantMetrics, NetError> {
        let e = |e: iternet_eval::EvalError| NetError::Input(e.to_string());
        Ok(VariantMetrics {
            name: name.into(),
            depth: self.depth.finish().map_err(e)?,
            seg: if self.has_seg {
                Some(self.seg.finish().map_err(e)?)
            } else {
                None
            },
        })
    }
}

/// Depth and segmentation metrics of the alternating inference after each iteration 0..=K over
/// a set of views: the convergence curve of Fig. 14, shared by the ablation study and the
/// demo's scoring.
pub struct IterationScorer {
    per_iteration: Vec<Accumulator>,
}

impl IterationScorer {
    /// A scorer for iterations 0..=`iterations`.
    pub fn new(iterations: usize) -> Self {
        IterationScorer {
            per_iteration: (0..=iterations).map(|_| Accumulator::new()).collect(),
        }
    }

    /// Adds one view's outputs (iterations 0..=K) against its ground truth; labels are scored
    /// where both the iteration and the ground truth have them.
    pub fn add(
        &mut self,
        outputs: &[Iteration],
        gt_depth: &DepthMap,
        gt_labels: Option<&LabelMap>,
    ) -> Result<(), NetError> {
        if outputs.len() != self.per_iteration.len() {
            return Err(NetError::Input(format!(
                "{} iterations to score, expected {}",
                outputs.len(),
                self.per_iteration.len()
            )));
        }
        let eval_err = |e: iternet_eval::EvalError| NetError::Input(e.to_string());
        for (acc, it) in self.per_iteration.iter_mut().zip(outputs) {
            acc.depth.add(&it.depth, gt_depth).map_err(eval_err)?;
            if let (Some(l), Some(g)) = (&it.labels, gt_labels) {
                acc.seg.add(l, g).map_err(eval_err)?;
                acc.has_seg = true;
            }
        }
        Ok(())
    }

    /// The metrics after each iteration, named `iteration k`.
    pub fn finish(&self) -> Result<Vec<VariantMetrics>, NetError> {
        self.per_iteration
            .iter()
            .enumerate()
            .map(|(k, acc)| acc.finish(&format!("iteration {k}")))
            .collect()
    }

    /// The accumulator of iteration K.
    fn last(&self) -> &Accumulator {
        self.per_iteration.last().expect("iterations 0..=K")
    }
}

/// Runs the study on every frame of `split` (ground truth at the dataset's resolution) with
/// `options`' iterations and mirror averaging; F-S and F-D switch off their part of it.
pub fn run_ablation(
    model: &IterNet,
    root: &Path,
    split: &str,
    options: InferenceOptions,
    on_frame: &mut dyn FnMut(usize, usize),
) -> Result<Ablation, NetError> {
    let iterations = options.iterations;
    let data_err = |cause: String| NetError::Data {
        path: root.to_path_buf(),
        cause,
    };
    let (dataset, frames) = crate::data::open_split(root, split)?;
    if iterations == 0 {
        return Err(NetError::Input(
            "the ablation needs K ≥ 1 iterations (F-S and F-D differ from F only after \
             iteration 0)"
                .into(),
        ));
    }
    let mut per_iteration = IterationScorer::new(iterations);
    let mut no_sem = Accumulator::new();
    let mut no_depth = Accumulator::new();
    let eval_err = |e: iternet_eval::EvalError| NetError::Input(e.to_string());
    for (i, id) in frames.iter().enumerate() {
        let frame = dataset.load(id).map_err(|e| data_err(e.to_string()))?;
        let gt_labels = frame
            .labels
            .as_ref()
            .ok_or_else(|| data_err(format!("frame {}/{} has no labels", id.scene, id.view)))?;
        let k = &frame.camera.intrinsics;
        let full = model.infer(
            &frame.rgb,
            k,
            InferenceOptions {
                semantic_branch: true,
                depth_for_seg: true,
                ..options
            },
        )?;
        per_iteration.add(&full, &frame.depth, Some(gt_labels))?;
        let variants = [
            (
                &mut no_sem,
                InferenceOptions {
                    semantic_branch: false,
                    depth_for_seg: true,
                    ..options
                },
            ),
            (
                &mut no_depth,
                InferenceOptions {
                    semantic_branch: true,
                    depth_for_seg: false,
                    ..options
                },
            ),
        ];
        for (acc, options) in variants {
            let out = model.infer(&frame.rgb, k, options)?;
            let last = out.last().expect("K ≥ 1 iterations");
            acc.depth.add(&last.depth, &frame.depth).map_err(eval_err)?;
            acc.seg
                .add(last.labels.as_ref().expect("labels"), gt_labels)
                .map_err(eval_err)?;
            acc.has_seg = true;
        }
        on_frame(i + 1, frames.len());
    }
    let convergence = per_iteration.finish()?;
    let variants = vec![
        per_iteration.last().finish("F")?,
        no_sem.finish("F-S")?,
        no_depth.finish("F-D")?,
    ];
    Ok(Ablation {
        split: split.into(),
        frames: frames.len(),
        iterations,
        variants,
        convergence,
    })
}
