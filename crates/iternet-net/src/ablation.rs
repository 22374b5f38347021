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
use crate::model::{InferenceOptions, IterNet};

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

/// Runs the study on every frame of `split` (ground truth at the dataset's resolution).
pub fn run_ablation(
    model: &IterNet,
    root: &Path,
    split: &str,
    iterations: usize,
    on_frame: &mut dyn FnMut(usize, usize),
) -> Result<Ablation, NetError> {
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
    let mut per_iteration: Vec<Accumulator> =
        (0..=iterations).map(|_| Accumulator::new()).collect();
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
                iterations,
                ..Default::default()
            },
        )?;
        for (acc, it) in per_iteration.iter_mut().zip(&full) {
            acc.depth.add(&it.depth, &frame.depth).map_err(eval_err)?;
            if let Some(l) = &it.labels {
                acc.seg.add(l, gt_labels).map_err(eval_err)?;
                acc.has_seg = true;
            }
        }
        let variants = [
            (
                &mut no_sem,
                InferenceOptions {
                    iterations,
                    semantic_branch: false,
                    depth_for_seg: true,
                },
            ),
            (
                &mut no_depth,
                InferenceOptions {
                    iterations,
                    semantic_branch: true,
                    depth_for_seg: false,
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
    let convergence = per_iteration
        .iter()
        .enumerate()
        .map(|(k, acc)| acc.finish(&format!("iteration {k}")))
        .collect::<Result<Vec<_>, _>>()?;
    let variants = vec![
        per_iteration[iterations].finish("F")?,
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
