//! # iternet-experiments — experiment harnesses over datasets
//!
//! The algorithm crates work on in-memory data; this crate owns what experiments add around
//! them:
//!
//! - [`scene`]: the one scene loader, [`load_scene`]`(dataset, scene, depth source, label
//!   source)`, used by every caller that registers dataset views (`iternet register`,
//!   `iternet eval registration`, the demo's scoring). Depth comes from the dataset, from the
//!   monocular-depth corruption model or from predicted PNGs; labels come from where the depth
//!   comes from unless chosen explicitly, and a missing predicted label map is an error naming
//!   the file.
//! - [`registration`]: every method of [`iternet_register::MethodSpec`] on every scene (the
//!   paper's Table VI): pose errors and the success rule of [`iternet_eval::registration`], in
//!   which every view counts, and reconstruction metrics averaged over the same scenes for
//!   every method.
//! - [`real`]: the real RGB-D frames of `../shared/data/rgbd-frames` and the scores of a
//!   predicted depth map against their sensor depth (metric, median-scaled, scale ratio).
//!
//! Datasets are read through `iternet-core` only; metrics come from `iternet-eval`.

pub mod real;
pub mod registration;
pub mod scene;

pub use scene::{DepthSource, LabelSource, SceneViews, load_scene};

use std::path::PathBuf;

/// Errors of experiments; each names the file or scene it concerns.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error(transparent)]
    Core(#[from] iternet_core::CoreError),
    /// A view's depth could not be turned into a cloud.
    #[error("scene {scene}, view {view}: {cause}")]
    Cloud {
        scene: String,
        view: String,
        cause: iternet_geometry::GeometryError,
    },
    /// Labels were to come from predictions, but the predicted label map is absent.
    #[error(
        "{}: predicted label map missing (labels follow the predicted depth; write them with \
         `iternet predict --dataset`, or choose ground-truth labels explicitly)",
        path.display()
    )]
    MissingPredictedLabels { path: PathBuf },
    /// A depth or label source that cannot be used.
    #[error("{0}")]
    Source(String),
    /// The scene has no view in the dataset.
    #[error("{}: scene '{scene}' has no view", root.display())]
    NoScene { root: PathBuf, scene: String },
}
