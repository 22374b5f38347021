//! The registration comparison over a dataset (the paper's Table VI on our data): every method
//! registers the views of every scene; poses are compared with the true ones
//! ([`iternet_eval::registration`]: rotation and translation error, success = < 5° and
//! < 0.1 m) and the fused cloud with the scene's ground-truth points in the first view's frame.
//!
//! Every figure covers the same views and scenes for every method:
//! - every view after the first of each evaluated scene counts in every pose statistic; a view
//!   that was not registered, or whose scene failed as a whole, counts as a failure (180° / ∞);
//! - reconstruction metrics are the mean over the scenes in which *every* method produced a
//!   fused cloud ([`RegistrationReport::recon_scenes`]); the scenes a method could not fuse are
//!   listed per method, and a method with no such scene has no value (`None`), not zero;
//! - scenes with fewer than two views cannot be registered and are listed in
//!   [`RegistrationReport::skipped`].

use iternet_core::dataset::{Dataset, FrameRef};
use iternet_eval::registration::{RegistrationStats, RegistrationSummary};
use iternet_register::MethodSpec;
use iternet_register::fusion::{PipelineConfig, register_views};
use iternet_register::global::GlobalConfig;
use serde::{Deserialize, Serialize};

use crate::ExperimentError;
use crate::scene::{DepthSource, LabelSource, SceneViews, gt_points_in_frame, load_frames};
use iternet_register::RegisterError;
use iternet_register::fusion::PipelineResult;
use iternet_views::scene::{CloudConfig, SceneConfig, place_and_fuse};

/// The full `iternet` pipeline on a loaded scene: feature placement on the photos with the
/// scene's depth and labels, depth correction, guarded polish with `polish` (the paper's
/// method), fusion. Clouds at the frames' resolution on `voxel`-metre voxels, like the
/// depth-only methods' clouds. With `sensor_depth` (the dataset's exact depth) the placement
/// is [`iternet_views::place::PlaceConfig::sensor_depth`]: the refinement measures the depth
/// prior's σ from the data instead of assuming the loose σ of monocular predictions, the
/// structure path is off, and so is the stereo refinement (exact depth needs none). With
/// `stereo`, predicted depth is refined by [`iternet_views::stereo`] before fusion; with
/// `dense`, the placement's refinement gets the dense correspondences of
/// [`iternet_views::dense`].
fn place_scene(
    loaded: &SceneViews,
    polish: PipelineConfig,
    voxel: f64,
    sensor_depth: bool,
    stereo: bool,
    dense: bool,
) -> Result<PipelineResult, RegisterError> {
    let images = loaded.images();
    let width = images.iter().map(|v| v.rgb.width).max().unwrap_or(0);
    let mut place = if sensor_depth {
        iternet_views::place::PlaceConfig::sensor_depth()
    } else {
        iternet_views::place::PlaceConfig::default()
    };
    if !dense {
        place.dense = None;
    }
    let cfg = SceneConfig {
        place,
        registration: polish,
        cloud: CloudConfig {
            width,
            voxel,
            ..CloudConfig::default()
        },
        stereo: (stereo && !sensor_depth).then(iternet_views::stereo::StereoConfig::default),
        ..SceneConfig::default()
    };
    place_and_fuse(&images, &cfg)
        .map(|s| s.registration)
        .map_err(|e| RegisterError::Degenerate(e.to_string()))
}

/// The distance threshold τ of the reconstruction metrics (m, DESIGN §7).
pub const RECON_THRESHOLD_M: f64 = 0.1;

/// A scene left out of the comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkippedScene {
    pub scene: String,
    /// Its number of views (fewer than two).
    pub views: usize,
}

/// A scene in which a method failed as a whole.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneFailure {
    pub scene: String,
    pub error: String,
}

/// Per-method results over the dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodSummary {
    pub method: String,
    /// Pose statistics over every view after the first of every evaluated scene.
    #[serde(flatten)]
    pub registration: RegistrationSummary,
    /// Scenes whose registration failed as a whole (their views count as failures).
    pub failed_scenes: Vec<SceneFailure>,
    /// Scenes without a fused cloud to score (left out of every method's reconstruction means).
    pub unfused_scenes: Vec<String>,
    /// Mean over [`RegistrationReport::recon_scenes`] of the accuracy (m, τ = 0.1 m).
    pub accuracy: Option<f64>,
    /// Mean completeness (%) over the same scenes.
    pub completeness: Option<f64>,
    /// Mean F-score (%) over the same scenes.
    pub fscore: Option<f64>,
    /// Registration time over all scenes (s).
    pub seconds: f64,
}

/// The whole comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegistrationReport {
    /// Scenes evaluated (two or more views).
    pub scenes: Vec<String>,
    /// Scenes left out because they have fewer than two views.
    pub skipped: Vec<SkippedScene>,
    /// Scenes in which every method produced a fused cloud: the set the reconstruction means
    /// are taken over.
    pub recon_scenes: Vec<String>,
    pub methods: Vec<MethodSummary>,
}

/// What to run: methods, sources and registration settings.
#[derive(Debug, Clone)]
pub struct RegistrationExperiment {
    pub methods: Vec<MethodSpec>,
    pub depth: DepthSource,
    pub labels: LabelSource,
    /// Voxel size (m) for down-sampling each view.
    pub voxel: f64,
    /// A global initialiser for every method (else each method's own).
    pub global_init: Option<GlobalConfig>,
    /// Refine predicted depth by multi-view stereo before fusion (`iternet` method only).
    pub stereo: bool,
    /// Dense correspondences in the placement's refinement (`iternet` method only).
    pub dense: bool,
}

/// Runs every method on every scene of `scenes`; `on_scene` is called before each scene.
pub fn evaluate(
    ds: &Dataset,
    scenes: &[String],
    exp: &RegistrationExperiment,
    on_scene: &dyn Fn(&str),
) -> Result<RegistrationReport, ExperimentError> {
    let frames_all = ds.frames(None)?;
    let n_methods = exp.methods.len();
    let mut stats: Vec<RegistrationStats> = vec![RegistrationStats::default(); n_methods];
    let mut failed: Vec<Vec<SceneFailure>> = vec![Vec::new(); n_methods];
    let mut seconds = vec![0.0; n_methods];
    // recon[scene][method]: accuracy, completeness, F-score.
    let mut recon: Vec<(String, Vec<Option<[f64; 3]>>)> = Vec::new();
    let mut evaluated = Vec::new();
    let mut skipped = Vec::new();
    for scene in scenes {
        on_scene(scene);
        let frames: Vec<FrameRef> = frames_all
            .iter()
            .filter(|f| &f.scene == scene)
            .cloned()
            .collect();
        if frames.len() < 2 {
            skipped.push(SkippedScene {
                scene: scene.clone(),
                views: frames.len(),
            });
            continue;
        }
        evaluated.push(scene.clone());
        let loaded = load_frames(ds, scene, &frames, &exp.depth, &exp.labels)?;
        let clouds = loaded.clouds(exp.voxel)?;
        let truth = loaded.relative_truth();
        let world_from_first = loaded.world_poses()[0];
        let gt = gt_points_in_frame(ds, scene, &world_from_first, false, false)?;
        let mut scene_recon = Vec::with_capacity(n_methods);
        for (mi, m) in exp.methods.iter().enumerate() {
            let t = std::time::Instant::now();
            let base = m.pipeline();
            let cfg = PipelineConfig {
                global_init: exp.global_init.clone().or(base.global_init.clone()),
                ..base
            };
            let result = if m.uses_features() {
                place_scene(
                    &loaded,
                    cfg,
                    exp.voxel,
                    matches!(exp.depth, DepthSource::GroundTruth),
                    exp.stereo,
                    exp.dense,
                )
            } else {
                register_views(&clouds, &cfg)
            };
            seconds[mi] += t.elapsed().as_secs_f64();
            let result = match result {
                Ok(r) => r,
                Err(e) => {
                    stats[mi].add_failed_views(clouds.len() - 1);
                    failed[mi].push(SceneFailure {
                        scene: scene.clone(),
                        error: e.to_string(),
                    });
                    scene_recon.push(None);
                    continue;
                }
            };
            for (vi, v) in result.views.iter().enumerate().skip(1) {
                stats[mi].add(v.pose.as_ref(), &truth[vi]);
            }
            scene_recon.push(
                iternet_eval::recon::evaluate(&result.fused.points, &gt.points, RECON_THRESHOLD_M)
                    .ok()
                    .map(|r| [r.accuracy, r.completeness, r.fscore]),
            );
        }
        recon.push((scene.clone(), scene_recon));
    }
    let recon_scenes: Vec<String> = recon
        .iter()
        .filter(|(_, r)| r.iter().all(Option::is_some))
        .map(|(s, _)| s.clone())
        .collect();
    let methods = exp
        .methods
        .iter()
        .enumerate()
        .map(|(mi, m)| {
            let common: Vec<[f64; 3]> = recon
                .iter()
                .filter_map(|(_, r)| r.iter().all(Option::is_some).then(|| r[mi]).flatten())
                .collect();
            let mean = |k: usize| {
                (!common.is_empty())
                    .then(|| common.iter().map(|r| r[k]).sum::<f64>() / common.len() as f64)
            };
            MethodSummary {
                method: m.name().into(),
                registration: stats[mi].summary(),
                failed_scenes: failed[mi].clone(),
                unfused_scenes: recon
                    .iter()
                    .filter(|(_, r)| r[mi].is_none())
                    .map(|(s, _)| s.clone())
                    .collect(),
                accuracy: mean(0),
                completeness: mean(1),
                fscore: mean(2),
                seconds: seconds[mi],
            }
        })
        .collect();
    Ok(RegistrationReport {
        scenes: evaluated,
        skipped,
        recon_scenes,
        methods,
    })
}
