//! The full view-placement pipeline of `iternet reconstruct`: feature geometry first
//! ([`crate::place`]), every view's depth corrected by its fitted scale and shift, then the
//! paper's 7D global + per-label local registration (§III-C) as a guarded polish, and fusion.
//!
//! The guard ("never worse than the evidence"): an ICP update of a feature-placed view is kept
//! only if it does not contradict the feature geometry — its squared Mahalanobis distance
//! under the refined pose's covariance is at most [`Guard::max_mahalanobis`], so a move along
//! a direction the matches leave loose (the rotation–translation ambiguity of a narrow field
//! of view) is allowed and a slide across well-constrained ones is not — it stays within the
//! hard limits [`Guard::max_rotation_deg`] / [`Guard::max_translation`], and it does not raise
//! the median reprojection error of the view's verified matches. A view without feature evidence is placed by the depth-only path (FPFH +
//! RANSAC initialiser and 7D ICP against the views placed so far) only when that registration
//! is convincing — supported by the view's descriptor matches ([`PlaceConfig::support`], the rule
//! every feature pose passes too) or, for a view with too few matches to judge by, fitness ≥
//! [`Guard::min_fallback_fitness`], and on predicted depth turned as the photos' Manhattan
//! frames allow ([`PlaceConfig::depth_only_frame_gate_deg`]); otherwise it is reported as
//! unplaced with the reason, and left out of the fused cloud.
//!
//! The frame is view 0's, or that of the first view of a larger group of views that agree
//! among themselves when view 0 links to fewer of them ([`place_and_fuse_from_best_reference`]).

use crate::graph::larger_group_without_view_0;
use crate::manhattan::frame_gap;
use crate::place::{
    FeaturePlacement, PhotoEvidence, PlaceConfig, Placement, ViewImage, place_views,
    place_views_with,
};
use crate::refine::DepthCorrection;
use crate::stereo::{StereoConfig, StereoStats, StereoView, refine_depth};
use iternet_core::{DepthMap, Intrinsics, PointCloud, Pose, luma};
use iternet_geometry::backproject::{backproject, remove_flying_pixels};
use iternet_geometry::rigid::pose_error;
use iternet_geometry::voxel::voxel_downsample;
use iternet_register::filter::filter_view;
use iternet_register::fusion::{
    PipelineConfig, PipelineResult, ViewResult, apply_local, fuse, local_refine,
};
use iternet_register::global::{global_register, view_gravity};
use iternet_register::icp::{
    IcpConfig, RegistrationResult, Target, register_leashed, register_prepared,
};
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;

/// How a view's cloud is made from its (corrected) depth.
#[derive(Debug, Clone, PartialEq)]
pub struct CloudConfig {
    /// Back-projection width (height keeps the aspect ratio).
    pub width: usize,
    /// Voxel size (m).
    pub voxel: f64,
    /// Depth beyond this (m) is dropped.
    pub max_depth: f32,
    /// Relative depth jump that marks a flying pixel.
    pub flying_pixel_jump: f32,
}

impl Default for CloudConfig {
    fn default() -> Self {
        CloudConfig {
            width: 256,
            voxel: 0.02,
            max_depth: 8.0,
            flying_pixel_jump: 0.06,
        }
    }
}

/// Errors of the scene pipeline.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("view {view}: {cause}")]
    View { view: usize, cause: String },
    #[error("no view given")]
    Empty,
}

/// One view's predicted depth under `correction` at the back-projection resolution (0 beyond
/// `max_depth` and on flying pixels), with the intrinsics of that resolution.
pub fn corrected_depth(
    view: &ViewImage<'_>,
    correction: &DepthCorrection,
    cfg: &CloudConfig,
) -> (DepthMap, Intrinsics) {
    let (w, h) = view.rgb.size();
    let cw = cfg.width.min(w).max(8);
    let ch = ((h as f64 * cw as f64 / w as f64).round() as usize).max(8);
    let k = view.intrinsics.scaled_to(cw, ch);
    let max = cfg.max_depth;
    let depth = view.depth.resize_nearest(cw, ch).map(|&d| {
        if d > 0.0 && d.is_finite() {
            let c = correction.apply(d as f64) as f32;
            if c > 0.05 && c < max { c } else { 0.0 }
        } else {
            0.0
        }
    });
    (remove_flying_pixels(&depth, cfg.flying_pixel_jump), k)
}

/// The camera-frame cloud of one view from its predicted depth under `correction`.
pub fn view_cloud(
    view: &ViewImage<'_>,
    correction: &DepthCorrection,
    cfg: &CloudConfig,
) -> Result<PointCloud, String> {
    let (depth, k) = corrected_depth(view, correction, cfg);
    cloud_from_depth(view, &depth, &k, cfg)
}

/// The camera-frame cloud of one view from a depth map at the back-projection resolution
/// (as [`corrected_depth`] makes it) with its intrinsics `k`.
pub fn cloud_from_depth(
    view: &ViewImage<'_>,
    depth: &DepthMap,
    k: &Intrinsics,
    cfg: &CloudConfig,
) -> Result<PointCloud, String> {
    let (cw, ch) = depth.size();
    let rgb = view.rgb.resized(cw, ch);
    let max = cfg.max_depth;
    let labels = view.labels.map(|l| l.resize_nearest(cw, ch));
    let cloud = backproject(depth, k, Some(&rgb), labels.as_ref()).map_err(|e| e.to_string())?;
    let cloud = voxel_downsample(&cloud, cfg.voxel).map_err(|e| e.to_string())?;
    if cloud.len() < 200 {
        return Err(format!(
            "no usable depth: only {} points within {max} m",
            cloud.len()
        ));
    }
    Ok(cloud)
}

/// Limits of the ICP polish and of the depth-only fallback.
#[derive(Debug, Clone, PartialEq)]
pub struct Guard {
    /// Largest squared Mahalanobis distance of a kept move from the feature pose. 25 (χ² with
    /// 6 degrees of freedom, p ≈ 3·10⁻⁴): measured on the generated narrow rooms, ICP moves
    /// that improved exact-depth poses scored 5–23, slides on predicted depth 42–29 000.
    pub max_mahalanobis: f64,
    /// Hard limits of a kept move, whatever the covariance says.
    pub max_rotation_deg: f64,
    pub max_translation: f64,
    /// Limits of each label's move in the per-label local stage.
    pub local_max_rotation_deg: f64,
    pub local_max_translation: f64,
    /// The reprojection median may grow by this factor plus [`Guard::reprojection_slack_px`]
    /// at most.
    pub max_reprojection_growth: f64,
    /// Pixels the reprojection median may grow by. 0.25: measured on the generated narrow rooms
    /// with exact depth, 1 px placed 16/18 views within 5° / 10 cm and 0.25 px 17/18.
    pub reprojection_slack_px: f64,
    /// A depth-only placement of a view without descriptor matches needs this fitness ...
    pub min_fallback_fitness: f64,
    /// ... one with enough descriptor matches to the placed views to judge by needs them to
    /// support it ([`PlaceConfig::support`], the rule the feature poses pass too) and this
    /// fitness.
    pub min_supported_fitness: f64,
    /// The polish's ICP stops once its pose is this many times beyond a limit (the rotation,
    /// the translation, or the Mahalanobis distance, i.e. `leash²` times
    /// [`Guard::max_mahalanobis`]), and so does each label's ICP of the local stage beyond its
    /// limits: a move out there is refused, and ICP on predicted depth slides on rather than
    /// coming back (on the generated rooms, the demo and the Redwood
    /// photos no polish stopped this way would have been kept; the feature poses' covariance
    /// is so tight that most stop after one or two of their 30–40 iterations).
    pub leash: f64,
}

impl Default for Guard {
    fn default() -> Self {
        Guard {
            max_mahalanobis: 25.0,
            max_rotation_deg: 5.0,
            max_translation: 0.2,
            local_max_rotation_deg: 2.0,
            local_max_translation: 0.05,
            max_reprojection_growth: 1.0,
            reprojection_slack_px: 0.25,
            min_fallback_fitness: 0.6,
            min_supported_fitness: 0.2,
            leash: 4.0,
        }
    }
}

impl Guard {
    /// Whether a polish of the feature placement `fp` (pose `feature_pose`) at `candidate`
    /// is still within [`Guard::leash`] times every limit of [`judge_polish`].
    pub fn leash_holds(
        &self,
        fp: &FeaturePlacement,
        feature_pose: &Pose,
        candidate: &Pose,
    ) -> bool {
        let k = self.leash;
        let (rot, tr) = pose_error(candidate, feature_pose);
        rot <= k * self.max_rotation_deg
            && tr <= k * self.max_translation
            && fp
                .move_mahalanobis(candidate)
                .is_none_or(|d| d <= k * k * self.max_mahalanobis)
    }
}

/// Settings of [`place_and_fuse`].
#[derive(Debug, Clone, PartialEq)]
pub struct SceneConfig {
    pub place: PlaceConfig,
    /// The paper's registration (method, local stage, plane filter, fusion radius); its
    /// `local_max_deviation` is replaced by the guard's limits.
    pub registration: PipelineConfig,
    /// Run the 7D ICP polish on feature-placed views.
    pub polish: bool,
    pub guard: Guard,
    pub cloud: CloudConfig,
    /// Multi-view stereo refinement of the placed views' depth before fusion
    /// ([`crate::stereo`]); `None` fuses the corrected predicted depth.
    pub stereo: Option<StereoConfig>,
}

impl Default for SceneConfig {
    fn default() -> Self {
        SceneConfig {
            place: PlaceConfig::default(),
            registration: PipelineConfig {
                filter: Some(iternet_register::filter::FilterConfig::default()),
                ..PipelineConfig::default()
            },
            polish: true,
            guard: Guard::default(),
            cloud: CloudConfig::default(),
            stereo: Some(StereoConfig::default()),
        }
    }
}

/// What placed a view.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "method", rename_all = "kebab-case")]
pub enum PlacedBy {
    /// View 0 defines the frame.
    Reference,
    /// Image features: PnP + essential matrix in the view graph, joint refinement.
    Features {
        parent: usize,
        inliers: usize,
        observations: usize,
    },
    /// Over a match-starved pair whose rotation came from the two views' Manhattan frames
    /// (vanishing points) and translation from `inliers` matches to view `parent`; refined
    /// from `observations` verified matches with the rotation held to the frame's (none: the
    /// pair's pose as it came).
    Structure {
        parent: usize,
        inliers: usize,
        observations: usize,
    },
    /// No verified feature geometry: depth-only registration (FPFH + RANSAC, 7D ICP), with
    /// the descriptor matches that agree with it out of those it has to the placed views.
    DepthRegistration {
        fitness: f64,
        matches_agreeing: usize,
        matches: usize,
    },
    Unplaced {
        reason: String,
    },
}

/// The ICP polish of one feature-placed view.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PolishReport {
    pub accepted: bool,
    pub moved_deg: f64,
    pub moved_m: f64,
    pub fitness: f64,
    pub reprojection_before_px: Option<f64>,
    pub reprojection_after_px: Option<f64>,
    /// Squared Mahalanobis distance of the move under the feature pose's covariance
    /// ([`crate::place::FeaturePlacement::move_mahalanobis`]).
    pub mahalanobis: Option<f64>,
    pub reason: String,
}

/// Per-view outcome of [`place_and_fuse`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ViewPlacement {
    pub placed_by: PlacedBy,
    /// `high` (≥ 50 verified observations), `medium` (features, fewer), `low` (depth only),
    /// `none` (unplaced).
    pub confidence: &'static str,
    pub correction: DepthCorrection,
    pub keypoints: usize,
    pub median_reprojection_px: Option<f64>,
    pub polish: Option<PolishReport>,
    /// The photo's Manhattan frame from its vanishing points, when it has one.
    pub room_frame: Option<crate::place::RoomFrameReport>,
    /// Why the feature geometry's pose was dropped, when it was (its descriptor matches did
    /// not support it: [`crate::place::FeaturePlacement::unsupported`]).
    pub feature_pose_refused: Option<String>,
    /// What the multi-view stereo refinement did to the view's depth (`None`: not refined).
    pub stereo: Option<StereoStats>,
}

/// The fused scene with every view's placement.
#[derive(Debug, Clone)]
pub struct SceneResult {
    /// Poses, fused cloud and per-view ICP results in the registration crate's form.
    pub registration: PipelineResult,
    pub views: Vec<ViewPlacement>,
    pub placement: Placement,
    /// The cloud of each view (its corrected depth) that entered fusion; `None` where it had
    /// no usable depth.
    pub clouds: Vec<Option<PointCloud>>,
    pub seconds_features: f64,
    pub seconds_geometry: f64,
    pub seconds_fusion: f64,
    /// Seconds of the stereo refinement and the fusion of its depth (0 when off).
    pub seconds_stereo: f64,
    /// The depth each placed view's fused cloud came from, at the back-projection resolution:
    /// the corrected prediction, refined by stereo where it ran; `None` for unplaced views.
    pub depths: Vec<Option<DepthMap>>,
}

/// The guard's decision on an ICP update `candidate` of view `view`, whose feature pose is
/// `poses[view]` (see the module doc): kept only if its Mahalanobis distance under the pose's
/// covariance, its size and the reprojection error of the view's verified matches allow it.
pub fn judge_polish(
    placement: &Placement,
    poses: &[Option<Pose>],
    view: usize,
    candidate: &Pose,
    fitness: f64,
    guard: &Guard,
) -> PolishReport {
    let feature_pose = poses[view].unwrap_or_else(Pose::identity);
    let (rot, tr) = pose_error(candidate, &feature_pose);
    let mahalanobis = placement.views[view].move_mahalanobis(candidate);
    let all = |poses: &[Option<Pose>]| -> Vec<Pose> {
        poses
            .iter()
            .map(|p| p.unwrap_or_else(Pose::identity))
            .collect()
    };
    let before = placement.view_reprojection(&all(poses), view);
    let mut trial = poses.to_vec();
    trial[view] = Some(*candidate);
    let after = placement.view_reprojection(&all(&trial), view);
    let reproj_ok = match (before, after) {
        (Some(b), Some(a)) => a <= b * guard.max_reprojection_growth + guard.reprojection_slack_px,
        _ => true,
    };
    let small = rot <= guard.max_rotation_deg && tr <= guard.max_translation;
    let consistent = mahalanobis.is_none_or(|d| d <= guard.max_mahalanobis);
    let accepted = small && consistent && reproj_ok;
    let reason = if accepted {
        "kept: consistent with the feature geometry, reprojection error did not grow".to_string()
    } else if !consistent {
        format!(
            "rejected: contradicts the feature geometry (Mahalanobis² {:.0} > {}; moves \
             {rot:.2}° / {:.1} cm)",
            mahalanobis.unwrap_or(0.0),
            guard.max_mahalanobis,
            tr * 100.0
        )
    } else if !small {
        format!(
            "rejected: moves {rot:.2}° / {:.1} cm (limit {}° / {} cm)",
            tr * 100.0,
            guard.max_rotation_deg,
            guard.max_translation * 100.0
        )
    } else {
        format!(
            "rejected: reprojection error {:.2} → {:.2} px",
            before.unwrap_or(0.0),
            after.unwrap_or(0.0)
        )
    };
    PolishReport {
        accepted,
        moved_deg: rot,
        moved_m: tr,
        fitness,
        reprojection_before_px: before,
        reprojection_after_px: after,
        mahalanobis,
        reason,
    }
}

/// Places view `v`, which has no verified feature geometry, by the depth-only path (FPFH +
/// RANSAC initialiser and 7D ICP against the fused views, see the module doc): the pose, the
/// registration tried (also when refused), how it was placed and the confidence.
#[allow(clippy::too_many_arguments)]
fn depth_only_placement(
    cloud: &PointCloud,
    fused: &PointCloud,
    target: &Target,
    placement: &Placement,
    views: &[ViewImage<'_>],
    poses: &[Option<Pose>],
    v: usize,
    cfg: &SceneConfig,
) -> (
    Option<Pose>,
    Option<RegistrationResult>,
    PlacedBy,
    &'static str,
) {
    let reg = &cfg.registration;
    let mut starts = vec![Pose::identity()];
    let gc = reg.global_init.clone().unwrap_or_default();
    let gravity = (view_gravity(cloud), view_gravity(fused));
    if let Ok((p, _)) = global_register(cloud, fused, Some(gravity), &gc) {
        starts.push(p);
    }
    let candidates: Vec<_> = starts
        .iter()
        .filter_map(|s| register_prepared(cloud, target, s, &reg.icp, reg.method).ok())
        .map(|r| {
            let support = placement.match_support(views, poses, v, &r.transformation);
            (r, support)
        })
        .collect();
    // A view with descriptor matches is judged by them, a textureless one by fitness.
    let matched = candidates.first().map_or(0, |(_, (_, total))| *total);
    let textured = cfg.place.support.judges(matched);
    let best = candidates.into_iter().max_by(|(a, (sa, _)), (b, (sb, _))| {
        if textured {
            sa.cmp(sb).then(a.fitness.total_cmp(&b.fitness))
        } else {
            a.fitness.total_cmp(&b.fitness)
        }
    });
    let Some((r, (agreeing, total))) = best else {
        let reason = "no verified feature matches and depth-only registration failed".into();
        return (None, None, PlacedBy::Unplaced { reason }, "none");
    };
    let convincing = if textured {
        cfg.place.support.holds(agreeing, total) && r.fitness >= cfg.guard.min_supported_fitness
    } else {
        r.fitness >= cfg.guard.min_fallback_fitness
    };
    let frame_gap_deg = frame_gap_deg(placement, v, &r.transformation);
    tracing::debug!(
        "view {v}: depth-only candidate, {agreeing} of {total} matches agree, fitness {:.2}, \
         {frame_gap_deg:?}° from the frames' rotation",
        r.fitness
    );
    let off_frames = match (frame_gap_deg, cfg.place.depth_only_frame_gate_deg) {
        (Some(gap), Some(gate)) if gap > gate => Some((gap, gate)),
        _ => None,
    };
    // The feature geometry either verified nothing for the view or gave it a pose its
    // matches refuted (`Placement::drop_unsupported`).
    let features = placement.views[v]
        .unsupported
        .as_deref()
        .unwrap_or("no verified feature geometry");
    if convincing && let Some((gap, gate)) = off_frames {
        let reason = format!(
            "{features}, and depth-only registration ({agreeing} of {total} descriptor matches \
             agree, fitness {:.2}) turns the view {gap:.1}° away from the nearest rotation the \
             photos' Manhattan frames allow (at most {gate}°)",
            r.fitness
        );
        return (None, Some(r), PlacedBy::Unplaced { reason }, "none");
    }
    if convincing {
        let placed_by = PlacedBy::DepthRegistration {
            fitness: r.fitness,
            matches_agreeing: agreeing,
            matches: total,
        };
        return (Some(r.transformation), Some(r), placed_by, "low");
    }
    let reason = if textured && cfg.place.support.holds(agreeing, total) {
        format!(
            "{features}, and depth-only registration is not convincing: {agreeing} of its \
             {total} descriptor matches agree, but its fitness is {:.2} < {}",
            r.fitness, cfg.guard.min_supported_fitness
        )
    } else if textured {
        format!(
            "{features}, and depth-only registration (fitness {:.2}) is not supported by the \
             photo: {agreeing} of its {total} descriptor matches agree (need {})",
            r.fitness,
            cfg.place.support.required(total)
        )
    } else {
        format!(
            "no verified feature matches to the other views, and depth-only registration is not \
             convincing (fitness {:.2} < {})",
            r.fitness, cfg.guard.min_fallback_fitness
        )
    };
    (None, Some(r), PlacedBy::Unplaced { reason }, "none")
}

/// How far (degrees) the rotation of `pose`, view `v`'s `T_first_from_view`, lies from the
/// nearest rotation its photo's Manhattan frame and the first photo's allow; `None` without
/// both frames.
fn frame_gap_deg(placement: &Placement, v: usize, pose: &Pose) -> Option<f64> {
    let (fv, f0) = (
        placement.frames.get(v)?.as_ref()?,
        placement.frames.first()?.as_ref()?,
    );
    frame_gap(fv, f0, &pose.rotation).map(|(_, gap)| gap)
}

/// Places, corrects, polishes and fuses `views` (see the module doc), in the frame of view 0.
pub fn place_and_fuse(
    views: &[ViewImage<'_>],
    cfg: &SceneConfig,
) -> Result<SceneResult, SceneError> {
    if views.is_empty() {
        return Err(SceneError::Empty);
    }
    fuse_placement(views, place_views(views, &cfg.place), cfg)
}

/// [`place_and_fuse`], from another view when the first photo links to fewer of the others
/// than another group of them does ([`larger_group_without_view_0`]) and view 0's frame
/// places fewer views than that group holds: the views are then placed again with
/// that group's first view as the reference, and that result is kept if it places more
/// views. (With sensor depth the depth-only path usually joins the groups from view 0, and
/// the first result stands.) Returns the result for the views in the order `order` (the
/// reference first, the others in their given order; `0..n` for view 0): `result.views[k]`,
/// `result.registration.views[k]`, its poses and its clouds belong to `views[order[k]]`.
pub fn place_and_fuse_from_best_reference(
    views: &[ViewImage<'_>],
    cfg: &SceneConfig,
) -> Result<(SceneResult, Vec<usize>), SceneError> {
    if views.is_empty() {
        return Err(SceneError::Empty);
    }
    let n = views.len();
    let evidence = PhotoEvidence::of(views, &cfg.place);
    let placement = place_views_with(views, evidence.clone(), &cfg.place);
    let links: Vec<(usize, usize)> = placement
        .pairs
        .iter()
        .filter(|p| p.accepted)
        .map(|p| (p.i, p.j))
        .collect();
    let group = larger_group_without_view_0(n, &links);
    // A first photo without usable depth fails the scene; another reference may not.
    let first = fuse_placement(views, placement, cfg);
    let placed = |r: &SceneResult| {
        r.registration
            .views
            .iter()
            .filter(|v| v.pose.is_some())
            .count()
    };
    let placed_first = first.as_ref().map_or(0, placed);
    let identity: Vec<usize> = (0..n).collect();
    let Some((reference, _)) = group.filter(|&(_, size)| placed_first < size) else {
        return first.map(|r| (r, identity));
    };
    let order: Vec<usize> = std::iter::once(reference)
        .chain((0..n).filter(|&v| v != reference))
        .collect();
    let reordered: Vec<ViewImage<'_>> = order.iter().map(|&v| views[v]).collect();
    // The photos' features and frames do not depend on their order: only the pairs are redone.
    let replaced = place_views_with(&reordered, evidence.reordered(&order), &cfg.place);
    match (first, fuse_placement(&reordered, replaced, cfg)) {
        (first, Ok(second)) if placed(&second) > placed_first => {
            tracing::info!(
                "photo 1 links to fewer photos than photo {} does: that one defines the frame \
                 ({} of {n} views placed, {placed_first} from photo 1{})",
                reference + 1,
                placed(&second),
                if first.is_err() { ", which failed" } else { "" }
            );
            Ok((second, order))
        }
        (Ok(first), _) => Ok((first, identity)),
        (Err(e), _) => Err(e),
    }
}

/// Corrects, polishes and fuses `views` as `placement` (of the same views) placed them.
fn fuse_placement(
    views: &[ViewImage<'_>],
    placement: Placement,
    cfg: &SceneConfig,
) -> Result<SceneResult, SceneError> {
    let t = Instant::now();
    // The local per-label stage obeys the guard's limits too.
    let reg = &PipelineConfig {
        local_max_deviation: (
            cfg.guard.local_max_rotation_deg,
            cfg.guard.local_max_translation,
        ),
        local_leash: cfg.guard.leash,
        ..cfg.registration.clone()
    };
    // Each view's corrected depth, made once: its cloud now, the stereo's prior later.
    let corrected: Vec<(DepthMap, Intrinsics)> = views
        .par_iter()
        .zip(&placement.views)
        .map(|(v, p)| corrected_depth(v, &p.correction, &cfg.cloud))
        .collect();
    // The plane-constraint filter, for every cloud that enters fusion.
    let filtered = |c: PointCloud| match &reg.filter {
        Some(f) => filter_view(&c, f).0,
        None => c,
    };
    let clouds: Vec<Option<PointCloud>> = views
        .par_iter()
        .zip(&corrected)
        .map(|(v, (depth, k))| cloud_from_depth(v, depth, k, &cfg.cloud).ok().map(filtered))
        .collect();
    tracing::debug!(
        "clouds of {} views (corrected depth, plane filter): {:.2} s",
        clouds.len(),
        t.elapsed().as_secs_f64()
    );
    let Some(first) = clouds[0].clone() else {
        return Err(SceneError::View {
            view: 0,
            cause: "no usable depth in the reference view".into(),
        });
    };
    let mut fused = first;
    fused.set_view(0);
    let mut weights = vec![1u32; fused.len()];
    let n = views.len();
    let mut poses = placement.poses();
    let mut results: Vec<Option<ViewResult>> = vec![None; n];
    let mut reports: Vec<Option<ViewPlacement>> = vec![None; n];
    results[0] = Some(ViewResult {
        pose: Some(Pose::identity()),
        global: None,
        local_labels: vec![],
        failure: None,
    });
    reports[0] = Some(ViewPlacement {
        placed_by: PlacedBy::Reference,
        confidence: "high",
        correction: placement.views[0].correction,
        keypoints: placement.views[0].keypoints,
        median_reprojection_px: placement.views[0].median_reprojection_px,
        polish: None,
        room_frame: placement.views[0].room_frame,
        feature_pose_refused: None,
        stereo: None,
    });
    // Feature-placed views first (their poses are the evidence), then the rest.
    let order: Vec<usize> = (1..n)
        .filter(|&v| poses[v].is_some())
        .chain((1..n).filter(|&v| poses[v].is_none()))
        .collect();
    for v in order {
        let fp = &placement.views[v];
        let Some(cloud) = &clouds[v] else {
            poses[v] = None;
            results[v] = Some(ViewResult {
                pose: None,
                global: None,
                local_labels: vec![],
                failure: Some("no usable depth".into()),
            });
            reports[v] = Some(ViewPlacement {
                placed_by: PlacedBy::Unplaced {
                    reason: "no usable depth".into(),
                },
                confidence: "none",
                correction: fp.correction,
                keypoints: fp.keypoints,
                median_reprojection_px: None,
                polish: None,
                room_frame: fp.room_frame,
                feature_pose_refused: fp.unsupported.clone(),
                stereo: None,
            });
            continue;
        };
        let started = Instant::now();
        let target = Target::for_config(&fused, reg.method, &reg.icp);
        let (pose, global, placed_by, polish, confidence) = if fp.by_structure {
            // Few matches, and a rotation held by the frames that no ICP move should undo: the
            // pose stands. (Letting the descriptor matches arbitrate between it and the ICP
            // pose failed: on the wide rooms with exact depth they agreed as often with a pose
            // 3.6° / 20 cm off as with ICP's 0.04° / 0.1 cm.)
            let placed_by = PlacedBy::Structure {
                parent: fp.parent.unwrap_or(0),
                inliers: fp.parent_inliers,
                observations: fp.observations,
            };
            let confidence = if fp.observations >= 50 {
                "medium"
            } else {
                "low"
            };
            (poses[v], None, placed_by, None, confidence)
        } else if let Some(feature_pose) = poses[v] {
            let mut pose = feature_pose;
            let mut polish = None;
            let mut global = None;
            if cfg.polish {
                // From a feature pose the ICP starts within centimetres: the exact 5 cm metric
                // from the start, as the per-label local stage does (the coarse 40 / 20 / 10 cm
                // gates are for depth-only starts).
                let polish_icp = IcpConfig {
                    coarse_gates: Vec::new(),
                    ..reg.icp.clone()
                };
                let leash = |p: &Pose| cfg.guard.leash_holds(fp, &feature_pose, p);
                let polished = register_leashed(
                    cloud,
                    &target,
                    &feature_pose,
                    &polish_icp,
                    reg.method,
                    &leash,
                );
                match polished {
                    Ok(r) => {
                        let candidate = r.transformation;
                        let mut report =
                            judge_polish(&placement, &poses, v, &candidate, r.fitness, &cfg.guard);
                        if r.left_leash {
                            let plural = if r.iterations == 1 { "" } else { "s" };
                            report.reason += &format!(
                                "; ICP stopped after {} iteration{plural}, {}× beyond the guard's \
                                 limits",
                                r.iterations, cfg.guard.leash
                            );
                        }
                        let accepted = report.accepted;
                        polish = Some(report);
                        if accepted {
                            pose = candidate;
                        }
                        global = Some(r);
                    }
                    Err(e) => {
                        polish = Some(PolishReport {
                            accepted: false,
                            moved_deg: 0.0,
                            moved_m: 0.0,
                            fitness: 0.0,
                            reprojection_before_px: None,
                            reprojection_after_px: None,
                            mahalanobis: None,
                            reason: format!("ICP failed: {e}"),
                        })
                    }
                }
            }
            let placed_by = PlacedBy::Features {
                parent: fp.parent.unwrap_or(0),
                inliers: fp.parent_inliers,
                observations: fp.observations,
            };
            let confidence = if fp.observations >= 50 {
                "high"
            } else {
                "medium"
            };
            (Some(pose), global, placed_by, polish, confidence)
        } else {
            // No feature evidence: the depth-only path, kept only when convincing.
            let (pose, global, placed_by, confidence) =
                depth_only_placement(cloud, &fused, &target, &placement, views, &poses, v, cfg);
            (pose, global, placed_by, None, confidence)
        };
        drop(target);
        let placed_s = started.elapsed().as_secs_f64();
        poses[v] = pose;
        let mut local = Vec::new();
        if let Some(pose) = pose {
            if reg.local {
                local = local_refine(cloud, &fused, &pose, reg);
            }
            let mut registered = apply_local(cloud, &pose, &local);
            registered.set_view(v as u8);
            let local_s = started.elapsed().as_secs_f64() - placed_s;
            fuse(&mut fused, &mut weights, &registered, reg.fusion_radius);
            tracing::debug!(
                "view {v}: placement / polish {placed_s:.2} s, local stage {local_s:.2} s, \
                 fusion {:.2} s ({} points fused)",
                started.elapsed().as_secs_f64() - placed_s - local_s,
                fused.len()
            );
        }
        let failure = match &placed_by {
            PlacedBy::Unplaced { reason } => Some(reason.clone()),
            _ => None,
        };
        results[v] = Some(ViewResult {
            pose,
            global,
            local_labels: local,
            failure,
        });
        reports[v] = Some(ViewPlacement {
            placed_by,
            confidence,
            correction: fp.correction,
            keypoints: fp.keypoints,
            median_reprojection_px: fp.median_reprojection_px,
            polish,
            room_frame: fp.room_frame,
            feature_pose_refused: fp.unsupported.clone(),
            stereo: None,
        });
    }
    // Multi-view stereo on the placed views, then fusion of the refined depth with the same
    // poses and per-label transforms.
    let started = Instant::now();
    let mut clouds = clouds;
    let mut stereo_stats: Vec<Option<StereoStats>> = vec![None; n];
    let placed: Vec<usize> = (0..n)
        .filter(|&v| poses[v].is_some() && clouds[v].is_some())
        .collect();
    let mut depths: Vec<Option<DepthMap>> = vec![None; n];
    for &v in &placed {
        depths[v] = Some(corrected[v].0.clone());
    }
    if let (Some(sc), true) = (&cfg.stereo, placed.len() >= 2) {
        let stereo_views: Vec<StereoView> = placed
            .iter()
            .map(|&v| {
                let (depth, intrinsics) = corrected[v].clone();
                let (w, h) = depth.size();
                StereoView {
                    gray: views[v].rgb.resized(w, h).data.iter().map(luma).collect(),
                    depth,
                    intrinsics,
                    pose: poses[v].expect("placed"),
                }
            })
            .collect();
        // Each view's sweep reads the others' photos and poses only: all views in parallel.
        type Refined = (usize, PointCloud, DepthMap, Option<StereoStats>);
        let refined: Vec<Refined> = placed
            .par_iter()
            .enumerate()
            .map(|(j, &v)| {
                let (depth, stats) = refine_depth(&stereo_views, j, sc);
                if stats.accepted_fraction == 0.0 {
                    // Nothing accepted leaves the depth as it was: so is its cloud.
                    let cloud = clouds[v].clone().expect("placed views have a cloud");
                    return (v, cloud, depth, Some(stats));
                }
                let refined =
                    cloud_from_depth(&views[v], &depth, &stereo_views[j].intrinsics, &cfg.cloud);
                match refined {
                    Ok(c) => (v, filtered(c), depth, Some(stats)),
                    // A refined depth that leaves no usable cloud keeps the corrected one.
                    Err(_) => (
                        v,
                        clouds[v].clone().expect("placed views have a cloud"),
                        stereo_views[j].depth.clone(),
                        None,
                    ),
                }
            })
            .collect();
        for (v, .., stats) in &refined {
            stereo_stats[*v] = *stats;
        }
        if refined.first().is_some_and(|(v, ..)| *v == 0) {
            let mut fused_again = PointCloud::with_capacity(0);
            let mut weights_again = Vec::new();
            for (v, cloud, depth, _) in refined {
                let local = &results[v].as_ref().expect("visited").local_labels;
                let mut registered = apply_local(&cloud, &poses[v].expect("placed"), local);
                registered.set_view(v as u8);
                // Into the empty cloud the first view goes whole.
                fuse(
                    &mut fused_again,
                    &mut weights_again,
                    &registered,
                    reg.fusion_radius,
                );
                clouds[v] = Some(cloud);
                depths[v] = Some(depth);
            }
            fused = fused_again;
        }
        tracing::debug!(
            "stereo refinement of {} views: {:.2} s",
            placed.len(),
            started.elapsed().as_secs_f64()
        );
    }
    for (r, s) in reports.iter_mut().zip(stereo_stats) {
        if let Some(r) = r {
            r.stereo = s;
        }
    }
    Ok(SceneResult {
        seconds_stereo: started.elapsed().as_secs_f64(),
        depths,
        registration: PipelineResult {
            fused,
            views: results
                .into_iter()
                .map(|r| r.expect("every view visited"))
                .collect(),
        },
        views: reports
            .into_iter()
            .map(|r| r.expect("every view visited"))
            .collect(),
        seconds_features: placement.seconds_features,
        seconds_geometry: placement.seconds_geometry,
        placement,
        clouds,
        seconds_fusion: t.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::place::FeaturePlacement;
    use crate::refine::testing::{AFFINE_ERRORS, scene};
    use crate::refine::{RefineConfig, pose_covariance, refine};
    use nalgebra::{Isometry3, Vector3};

    /// A placement as `place_views` leaves it, from the refinement of a synthetic scene.
    fn placement() -> (Placement, Vec<Pose>) {
        let (tracks, k, truth) = scene(&AFFINE_ERRORS, 0.02);
        let r = refine(&tracks, &k, &truth, &RefineConfig::default());
        let covariance = pose_covariance(&tracks, &k, &r, &RefineConfig::default());
        let views = (0..3)
            .map(|v| FeaturePlacement {
                pose: Some(r.poses[v]),
                by_structure: false,
                room_frame: None,
                correction: r.corrections[v],
                parent: (v > 0).then_some(0),
                parent_inliers: 100,
                observations: 100,
                median_reprojection_px: None,
                keypoints: 150,
                pose_covariance: covariance[v],
                unsupported: None,
            })
            .collect();
        let placement = Placement {
            views,
            pairs: vec![],
            matches: vec![],
            keypoints: vec![vec![]; 3],
            frames: vec![None; 3],
            support_threshold_px: 3.0,
            tracks,
            track_depths: r.track_depths.clone(),
            intrinsics: k,
            depth_sigma: 1.0,
            seconds_features: 0.0,
            seconds_geometry: 0.0,
        };
        (placement, truth)
    }

    #[test]
    fn a_pose_is_measured_against_the_rotation_the_frames_allow() {
        use crate::manhattan::testing::frame;
        let (mut placement, truth) = placement();
        // The room seen from view 0, and from view 1 as the true pose turns it.
        let room = nalgebra::Rotation3::from_euler_angles(0.2, 0.5, -0.1);
        let view_from_first = truth[1].rotation.inverse().to_rotation_matrix();
        assert_eq!(frame_gap_deg(&placement, 1, &truth[1]), None);
        placement.frames = vec![Some(frame(room)), Some(frame(view_from_first * room)), None];
        let gap = frame_gap_deg(&placement, 1, &truth[1]).unwrap();
        assert!(gap < 1e-6, "{gap}");
        // A pose turned 15° about gravity (the room's vertical in view 1's camera), or a quarter
        // turn plus 3°: 15° and 3° away.
        let gravity = (view_from_first * room) * Vector3::y();
        let turned = |deg: f64| truth[1] * Isometry3::rotation(gravity * deg.to_radians());
        let gap = frame_gap_deg(&placement, 1, &turned(15.0)).unwrap();
        assert!((gap - 15.0).abs() < 0.01, "{gap}");
        let gap = frame_gap_deg(&placement, 1, &turned(93.0)).unwrap();
        assert!((gap - 3.0).abs() < 0.01, "{gap}");
        // No frame for the photo: no gap.
        assert_eq!(frame_gap_deg(&placement, 2, &truth[2]), None);
    }

    #[test]
    fn guard_keeps_the_feature_pose_when_icp_would_slide() {
        let (placement, _) = placement();
        let poses = placement.poses();
        let guard = Guard::default();
        // ICP on warped depth slides 1.5° / 4 cm — inside the hard limits.
        let slide = poses[1].unwrap()
            * Isometry3::new(Vector3::new(0.04, 0.0, 0.0), Vector3::new(0.0, 0.026, 0.0));
        let report = judge_polish(&placement, &poses, 1, &slide, 0.9, &guard);
        assert!(!report.accepted, "{report:?}");
        assert!(
            report.reason.contains("contradicts the feature geometry"),
            "{}",
            report.reason
        );
    }

    /// The leash holds wherever the guard could still keep a move and lets go only well
    /// beyond it: every move the guard keeps is inside, and so is one 3.9× its Mahalanobis
    /// distance; at 4.1× (or 4.1× a hard limit) it has let go.
    #[test]
    fn the_polish_leash_lets_go_only_far_beyond_what_the_guard_keeps() {
        let (placement, truth) = placement();
        let poses = placement.poses();
        let guard = Guard::default();
        let (fp, feature_pose) = (&placement.views[2], poses[2].unwrap());
        assert!(judge_polish(&placement, &poses, 2, &truth[2], 0.9, &guard).accepted);
        assert!(guard.leash_holds(fp, &feature_pose, &truth[2]));
        // A move along one axis, scaled to a given Mahalanobis distance (it grows as the
        // square of the step for a small step).
        let along = |metres: f64| feature_pose * Pose::translation(metres, 0.0, 0.0);
        let unit = fp.move_mahalanobis(&along(1e-3)).unwrap().sqrt();
        let at_distance = |sigmas: f64| along(1e-3 * sigmas / unit);
        let limit = guard.max_mahalanobis.sqrt();
        let kept = at_distance(0.9 * limit);
        assert!(
            judge_polish(&placement, &poses, 2, &kept, 0.9, &guard)
                .mahalanobis
                .unwrap()
                < 25.0
        );
        assert!(guard.leash_holds(fp, &feature_pose, &kept));
        assert!(guard.leash_holds(fp, &feature_pose, &at_distance(3.9 * limit)));
        assert!(!guard.leash_holds(fp, &feature_pose, &at_distance(4.1 * limit)));
        // The hard limits: 4 × 20 cm and 4 × 5°, whatever the covariance says.
        let loose = FeaturePlacement {
            pose_covariance: None,
            ..fp.clone()
        };
        let shifted = |m: f64| feature_pose * Pose::translation(0.0, m, 0.0);
        assert!(guard.leash_holds(&loose, &feature_pose, &shifted(0.79)));
        assert!(!guard.leash_holds(&loose, &feature_pose, &shifted(0.81)));
        let turned = |deg: f64| {
            feature_pose
                * Isometry3::new(Vector3::zeros(), Vector3::new(0.0, deg.to_radians(), 0.0))
        };
        assert!(guard.leash_holds(&loose, &feature_pose, &turned(19.9)));
        assert!(!guard.leash_holds(&loose, &feature_pose, &turned(20.1)));
    }

    #[test]
    fn guard_takes_a_move_the_features_allow() {
        let (placement, truth) = placement();
        let poses = placement.poses();
        // The truth is within the features' uncertainty of their pose.
        let report = judge_polish(&placement, &poses, 2, &truth[2], 0.9, &Guard::default());
        assert!(report.accepted, "{report:?}");
        assert!(report.mahalanobis.is_some_and(|d| d < 25.0));
    }
}
