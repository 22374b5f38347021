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

use iternet_core::Pose;
use iternet_core::dataset::{Dataset, FrameRef};
use iternet_eval::registration::{PoseError, RegistrationStats, RegistrationSummary};
use iternet_register::MethodSpec;
use iternet_register::fusion::{PipelineConfig, register_views};
use iternet_register::global::GlobalConfig;
use serde::{Deserialize, Serialize};

use crate::ExperimentError;
use crate::scene::{DepthSource, LabelSource, SceneViews, gt_points_in_frame, load_frames};
use iternet_register::RegisterError;
use iternet_register::fusion::{PipelineResult, ViewResult};
use iternet_views::scene::{CloudConfig, SceneConfig, place_and_fuse_from_best_reference};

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
) -> Result<(PipelineResult, Vec<String>, Vec<usize>), RegisterError> {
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
    place_and_fuse_from_best_reference(&images, &cfg)
        .map(|(s, order)| {
            let placed_by = s.views.iter().map(placed_by_name).collect();
            (s.registration, placed_by, order)
        })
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

/// One view's outcome under one method: what a researcher looks at to see *which* views fail.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewOutcome {
    pub scene: String,
    /// Index of the view in its scene (1.. : the first view defines the frame).
    pub view: usize,
    /// Whether the method gave the view a pose.
    pub registered: bool,
    /// Rotation error (degrees; 180 for an unregistered view).
    pub rotation_deg: f64,
    /// Translation error (m; `null` for an unregistered view).
    pub translation_m: Option<f64>,
    /// Within 5° and 0.1 m.
    pub success: bool,
    /// |estimated translation| / |true translation|: below or above 1 where the error is the
    /// scene's scale (monocular depth sets it), `null` when unregistered or not moved.
    pub translation_ratio: Option<f64>,
    /// Angle (degrees) between the estimated and the true translation directions.
    pub translation_direction_deg: Option<f64>,
    /// The true motion of the view from the first (the error of not moving it at all).
    pub motion_rotation_deg: f64,
    pub motion_translation_m: f64,
    /// Registered, and both its errors exceed the true motion: not moving the view would
    /// have been better (a bug or a wrong match, never acceptable).
    pub worse_than_not_moving: bool,
    /// Why the view (or its whole scene) was not registered.
    pub failure: Option<String>,
    /// For an unregistered view whose depth-only registration a guard refused: that
    /// registration's rotation and translation error (how much the refusal cost, or saved).
    pub refused_rotation_deg: Option<f64>,
    pub refused_translation_m: Option<f64>,
    /// What placed the view (`iternet` method: `features`, `structure`, `depth-registration`
    /// with how many of its descriptor matches agree, e.g. `depth-registration (2/50 agree)`,
    /// `unplaced`, with `+polish` where the guarded ICP polish moved it); `None` for the
    /// depth-only methods.
    pub placed_by: Option<String>,
    /// The view whose camera frame the pose is in and against which it is scored: 0, or the
    /// view the `iternet` method chose because the first one linked to fewer views
    /// ([`iternet_views::graph::reference_view`]).
    #[serde(default)]
    pub reference_view: usize,
}

/// The name of what placed a view, as [`ViewOutcome::placed_by`] gives it.
fn placed_by_name(view: &iternet_views::scene::ViewPlacement) -> String {
    use iternet_views::scene::PlacedBy;
    let path = match view.placed_by {
        PlacedBy::Reference => "reference".to_string(),
        PlacedBy::Features { .. } => "features".to_string(),
        PlacedBy::Structure { .. } => "structure".to_string(),
        PlacedBy::DepthRegistration {
            matches_agreeing,
            matches,
            ..
        } => format!("depth-registration ({matches_agreeing}/{matches} agree)"),
        PlacedBy::Unplaced { .. } => "unplaced".to_string(),
    };
    let polished = view.polish.as_ref().is_some_and(|p| p.accepted);
    format!("{path}{}", if polished { "+polish" } else { "" })
}

impl ViewOutcome {
    fn new(scene: &str, view: usize, result: &ViewResult, truth: &Pose) -> Self {
        let error = result
            .pose
            .as_ref()
            .map_or(PoseError::FAILED, |p| PoseError::of(p, truth));
        let true_t = truth.translation.vector;
        let (ratio, direction) = match &result.pose {
            Some(p) if true_t.norm() > 1e-6 => {
                let t = p.translation.vector;
                let cos = t.dot(&true_t) / (t.norm() * true_t.norm()).max(1e-12);
                (
                    Some(t.norm() / true_t.norm()),
                    (t.norm() > 1e-9).then(|| cos.clamp(-1.0, 1.0).acos().to_degrees()),
                )
            }
            _ => (None, None),
        };
        let refused = result
            .pose
            .is_none()
            .then(|| {
                result
                    .global
                    .as_ref()
                    .map(|r| PoseError::of(&r.transformation, truth))
            })
            .flatten();
        let motion = PoseError::of(&Pose::identity(), truth);
        ViewOutcome {
            worse_than_not_moving: result.pose.is_some()
                && error.rotation_deg > motion.rotation_deg
                && error.translation_m > motion.translation_m,
            motion_rotation_deg: motion.rotation_deg,
            motion_translation_m: motion.translation_m,
            scene: scene.into(),
            view,
            registered: result.pose.is_some(),
            rotation_deg: error.rotation_deg,
            translation_m: error
                .translation_m
                .is_finite()
                .then_some(error.translation_m),
            success: error.success(),
            translation_ratio: ratio,
            translation_direction_deg: direction,
            failure: result.failure.clone(),
            refused_rotation_deg: refused.map(|e| e.rotation_deg),
            refused_translation_m: refused.map(|e| e.translation_m),
            placed_by: None,
            reference_view: 0,
        }
    }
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
    /// Every counted view, in scene order.
    pub per_view: Vec<ViewOutcome>,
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
    let mut per_view: Vec<Vec<ViewOutcome>> = vec![Vec::new(); n_methods];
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
                register_views(&clouds, &cfg).map(|r| (r, Vec::new(), (0..clouds.len()).collect()))
            };
            seconds[mi] += t.elapsed().as_secs_f64();
            let (result, placed_by, order) = match result {
                Ok(r) => r,
                Err(e) => {
                    stats[mi].add_failed_views(clouds.len() - 1);
                    per_view[mi].extend((1..clouds.len()).map(|view| {
                        let unregistered = ViewResult {
                            pose: None,
                            global: None,
                            local_labels: Vec::new(),
                            failure: Some(format!("scene failed: {e}")),
                        };
                        ViewOutcome::new(scene, view, &unregistered, &truth[view])
                    }));
                    failed[mi].push(SceneFailure {
                        scene: scene.clone(),
                        error: e.to_string(),
                    });
                    scene_recon.push(None);
                    continue;
                }
            };
            // The result's k-th view is the scene's view order[k], in the frame of order[0]:
            // the truth and the surface samples are taken in that frame too.
            let reference = order[0];
            let in_reference_frame;
            let (truth, gt) = if reference == 0 {
                (&truth, &gt)
            } else {
                let world = loaded.world_poses();
                let inv = world[reference].inverse();
                let t: Vec<Pose> = order.iter().map(|&v| inv * world[v]).collect();
                in_reference_frame = (
                    t,
                    gt_points_in_frame(ds, scene, &world[reference], false, false)?,
                );
                (&in_reference_frame.0, &in_reference_frame.1)
            };
            for (k, v) in result.views.iter().enumerate().skip(1) {
                stats[mi].add(v.pose.as_ref(), &truth[k]);
                per_view[mi].push(ViewOutcome {
                    placed_by: placed_by.get(k).cloned(),
                    reference_view: reference,
                    ..ViewOutcome::new(scene, order[k], v, &truth[k])
                });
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
                per_view: std::mem::take(&mut per_view[mi]),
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

#[cfg(test)]
mod tests {
    use super::*;
    use iternet_register::icp::RegistrationResult;
    use nalgebra::{Translation3, UnitQuaternion};

    fn pose(x: f64, y: f64, yaw_deg: f64) -> Pose {
        Pose::from_parts(
            Translation3::new(x, y, 0.0),
            UnitQuaternion::from_euler_angles(0.0, yaw_deg.to_radians(), 0.0),
        )
    }

    fn view(pose: Option<Pose>, refused: Option<Pose>) -> ViewResult {
        ViewResult {
            failure: pose.is_none().then(|| "no evidence".to_string()),
            pose,
            global: refused.map(|transformation| RegistrationResult {
                transformation,
                fitness: 0.3,
                inlier_rmse: 0.05,
                correspondences: 10,
                iterations: 5,
                converged: true,
                left_leash: false,
            }),
            local_labels: Vec::new(),
        }
    }

    #[test]
    fn a_view_at_the_wrong_scale_reports_its_length_ratio_and_direction() {
        // True motion 1 m along x and 10° of yaw; the estimate has the right direction and
        // rotation but 80 % of the length: a 20 cm error that is the scene's scale.
        let truth = pose(1.0, 0.0, 10.0);
        let o = ViewOutcome::new("s", 1, &view(Some(pose(0.8, 0.0, 10.0)), None), &truth);
        assert!(o.registered && !o.success && !o.worse_than_not_moving);
        assert!((o.translation_m.unwrap() - 0.2).abs() < 1e-9);
        assert!((o.translation_ratio.unwrap() - 0.8).abs() < 1e-9);
        assert!(o.translation_direction_deg.unwrap() < 1e-6);
        assert!((o.motion_rotation_deg - 10.0).abs() < 1e-9);
        assert!((o.motion_translation_m - 1.0).abs() < 1e-9);
        // The right length in a direction 90° off.
        let o = ViewOutcome::new("s", 1, &view(Some(pose(0.0, 1.0, 10.0)), None), &truth);
        assert!((o.translation_ratio.unwrap() - 1.0).abs() < 1e-9);
        assert!((o.translation_direction_deg.unwrap() - 90.0).abs() < 1e-6);
    }

    #[test]
    fn a_placement_farther_off_than_the_true_motion_is_flagged_worse_than_not_moving() {
        let truth = pose(0.1, 0.0, 3.0);
        let o = ViewOutcome::new("s", 2, &view(Some(pose(-0.3, 0.2, -8.0)), None), &truth);
        assert!(o.worse_than_not_moving, "{o:?}");
        // Worse in translation only: not flagged (the rotation gained).
        let o = ViewOutcome::new("s", 2, &view(Some(pose(-0.3, 0.2, 3.0)), None), &truth);
        assert!(!o.worse_than_not_moving, "{o:?}");
        // Not registered: never flagged, the refused registration's error is reported.
        let o = ViewOutcome::new("s", 2, &view(None, Some(pose(0.1, 0.5, 3.0))), &truth);
        assert!(!o.registered && !o.worse_than_not_moving && o.translation_m.is_none());
        assert_eq!(o.rotation_deg, PoseError::FAILED.rotation_deg);
        assert!((o.refused_translation_m.unwrap() - 0.5).abs() < 1e-9);
        assert!(o.refused_rotation_deg.unwrap() < 1e-6);
        assert!(o.translation_ratio.is_none() && o.failure.is_some());
    }
}
