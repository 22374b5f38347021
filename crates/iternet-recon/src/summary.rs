//! `summary.json`: the typed record of a reconstruction, written once by
//! [`crate::Reconstruction::write`], read back by the report and printed by the CLI.
//!
//! The JSON keys are those of earlier versions (`model`, `views`, `points`, `classes`,
//! `notices`, `timings_s`, and for the demo `scene`, `evaluation`, `render_seconds`); a value
//! that does not exist is `null` or absent, never a stand-in number.

use iternet_eval::depth::DepthMetrics;
use iternet_eval::recon::ReconMetrics;
use iternet_eval::registration::PoseError;
use iternet_eval::seg::SegMetrics;
use serde::{Deserialize, Serialize};

/// The whole of `summary.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Summary {
    /// Which weights were used.
    pub model: String,
    pub views: Vec<ViewSummary>,
    /// Points of the fused scene.
    pub points: usize,
    /// Points per class in the fused scene (classes with points only).
    pub classes: Vec<ClassCount>,
    pub notices: Vec<String>,
    /// How the feature pipeline placed each view (method `iternet`).
    #[serde(default, skip_deserializing)]
    pub placement: Option<crate::PlacementSummary>,
    pub timings_s: TimingSummary,
    /// The generated scene (demo only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<SceneSummary>,
    /// Scores against the ground truth (demo only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evaluation: Option<Evaluation>,
    /// Seconds spent rendering the scene (demo only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub render_seconds: Option<f64>,
}

/// One input view.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ViewSummary {
    pub name: String,
    pub width: usize,
    pub height: usize,
    pub intrinsics: IntrinsicsSummary,
    /// Points of the view's cloud that entered registration.
    pub cloud_points: usize,
    pub registered: bool,
    /// Why the view could not be registered.
    pub failure: Option<String>,
    /// Fitness of the ICP result (`None` for the reference view or without ICP).
    pub fitness: Option<f64>,
    pub inlier_rmse_m: Option<f64>,
    /// Classes refined by the local per-label stage.
    pub local_labels: Vec<String>,
    /// Change between consecutive iterations of the alternating inference.
    pub convergence: Vec<IterationChange>,
    pub seconds: ViewSeconds,
}

/// The pinhole intrinsics of a view and where they came from.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct IntrinsicsSummary {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub source: String,
}

/// Seconds spent on one view.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ViewSeconds {
    pub predict: Option<f64>,
    pub cloud: Option<f64>,
}

/// Change from iteration `iteration − 1` to `iteration` (needs no ground truth).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationChange {
    pub iteration: usize,
    /// Mean |Δdepth| over the pixels (m).
    pub mean_abs_depth_change_m: f64,
    /// Fraction of pixels whose label changed (`None` where an iteration has no labels).
    pub labels_changed_fraction: Option<f64>,
}

/// Points of one class.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ClassCount {
    pub id: u8,
    pub name: String,
    pub points: usize,
}

/// Seconds per stage.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TimingSummary {
    pub model_load: f64,
    pub predict_per_view: Vec<f64>,
    pub cloud_per_view: Vec<f64>,
    /// Keypoints and descriptors of every photo (feature-based placement only).
    #[serde(default)]
    pub features: f64,
    /// Matching, two-view geometry and the joint refinement.
    #[serde(default)]
    pub view_geometry: f64,
    /// Multi-view stereo refinement of the placed views' depth and its fusion.
    #[serde(default)]
    pub stereo: f64,
    pub registration: f64,
    pub total: f64,
    pub per_view_end_to_end: f64,
}

/// The generated scene of the demo.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SceneSummary {
    pub id: String,
    pub room_type: String,
    pub views: usize,
    pub view_overlaps: Vec<f64>,
    pub seed: u64,
}

/// Scores of a reconstruction against the ground truth.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Evaluation {
    /// Depth and segmentation over all views after each iteration 0..=K.
    pub per_iteration: Vec<IterationScore>,
    /// Per view, the error of its estimated pose (`None` where it was not registered).
    pub pose_errors: Vec<Option<PoseError>>,
    /// The fused cloud against the ground-truth points (first camera's frame).
    pub reconstruction: ReconMetrics,
}

/// Depth and segmentation after one iteration.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct IterationScore {
    pub iteration: usize,
    pub depth: DepthMetrics,
    /// `None` for iteration 0 (no labels yet).
    pub seg: Option<SegScores>,
}

/// The set-level segmentation figures (percent).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SegScores {
    pub pixel_acc: f64,
    pub mean_acc: f64,
    pub miou: f64,
    pub fw_iou: f64,
}

impl From<&SegMetrics> for SegScores {
    fn from(s: &SegMetrics) -> Self {
        SegScores {
            pixel_acc: s.pixel_acc,
            mean_acc: s.mean_acc,
            miou: s.miou,
            fw_iou: s.fw_iou,
        }
    }
}

impl Summary {
    /// Views that got a pose (the first one included).
    pub fn registered(&self) -> usize {
        self.views.iter().filter(|v| v.registered).count()
    }
}
