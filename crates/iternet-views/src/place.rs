//! Placing every view from image features and predicted depth (DESIGN §6b): features per
//! photo, matches and two-view geometry for every pair (not only consecutive ones), the view
//! graph's maximum spanning tree for initial poses, then one joint refinement of all poses,
//! per-view depth corrections and track depths ([`crate::refine`]).

use crate::dense::{DenseConfig, dense_tracks};
use crate::features::{FeatureConfig, Features, extract, match_features};
use crate::graph::{Edge, UnionFind, spanning_tree_poses};
use crate::lines::{LineConfig, detect_segments, vanishing_frame};
use crate::manhattan::{ManhattanConfig, ManhattanFrame, depth_down, frame_gap};
use crate::refine::{
    DepthCorrection, Observation, RefineConfig, RefineResult, RotationPrior, Track,
    depth_residual_spread, pose_covariance, project, ray_point, refine_corrections,
    refine_with_rotation_priors, reprojection_errors, view_reprojection_errors,
};
use crate::twoview::{
    PairGeometry, PairReport, TwoViewConfig, add_guided, add_structure, sample_depth, two_view,
};
use iternet_core::{DepthMap, Intrinsics, LabelMap, Pose, RgbImage};
use iternet_geometry::median;
use nalgebra::{Matrix6, Point3, UnitQuaternion};
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;

/// One photo with its predicted depth (and labels) at the photo's resolution.
#[derive(Debug, Clone, Copy)]
pub struct ViewImage<'a> {
    pub rgb: &'a RgbImage,
    pub intrinsics: Intrinsics,
    pub depth: &'a DepthMap,
    pub labels: Option<&'a LabelMap>,
}

/// When a view's descriptor matches support a pose ([`Placement::match_support`]): a view
/// with at least `min_matches` matches to the placed views needs `min_agreeing` of them, and
/// the fraction `min_fraction` of them, to agree with it; one with fewer cannot be judged.
///
/// A fraction, not only a count, because a pose that is wrong but not far off gathers chance
/// agreements in proportion to the matches. Measured on the generated wide rooms RW / RW2
/// (`eval registration --per-view` and `place_views`, which print the counts; round 12
/// model): the wrong poses — from the depth-only path 7.8–29° / 0.5–0.9 m off, from a guided
/// pair 15° / 75 cm off — had 2 of 78, 4 of 86, 3 of 95 and 6 of 103 agreeing (2.6–5.8 %);
/// the far-off depth-only poses that the count alone refused 4 of 877 (0.5 %); every right
/// feature pose of RN / RN2 / RW / RW2 13–57 %, and the right depth-only poses with exact
/// depth 7 of 100 to 12 of 23 (7–52 %) but for one (2 of 59: a pair whose matches are almost
/// all wrong). 6.5 % lies between the two.
#[derive(Debug, Clone, PartialEq)]
pub struct SupportRule {
    pub min_matches: usize,
    pub min_agreeing: usize,
    pub min_fraction: f64,
}

impl Default for SupportRule {
    fn default() -> Self {
        SupportRule {
            min_matches: 10,
            min_agreeing: 2,
            min_fraction: 0.065,
        }
    }
}

impl SupportRule {
    /// Whether `total` matches are enough to judge a pose by.
    pub fn judges(&self, total: usize) -> bool {
        total >= self.min_matches
    }

    /// How many of `total` matches must agree with a pose.
    pub fn required(&self, total: usize) -> usize {
        let share = (self.min_fraction * total as f64 - 1e-9).ceil().max(0.0) as usize;
        self.min_agreeing.max(share)
    }

    /// Whether `agreeing` of `total` matches support a pose.
    pub fn holds(&self, agreeing: usize, total: usize) -> bool {
        agreeing >= self.required(total)
    }
}

/// Settings of [`place_views`].
#[derive(Debug, Clone, PartialEq)]
pub struct PlaceConfig {
    pub features: FeatureConfig,
    /// Line segments and vanishing points of each photo (its Manhattan frame).
    pub lines: LineConfig,
    pub manhattan: ManhattanConfig,
    /// σ (degrees) of the joint refinement's prior on each view's rotation from the Manhattan
    /// frames of its photo and the first one; `None`: no prior.
    pub rotation_prior_sigma_deg: Option<f64>,
    /// A frame's rotation becomes a prior only within this angle (degrees) of the view's pose
    /// from the view graph. 12°: on the generated wide rooms RW the spanning tree put two
    /// views of one room 11–12° off their frames' candidate (1.0–1.5° from the truth); with
    /// the gate at 8° they stayed 11–12° / 50–63 cm off, at 12° the prior brings them to
    /// 1.1° / 4.5–10 cm (`place_views PRIOR_GATE=…`: 12–25° all alike, RN 17 → 18 of 18).
    pub rotation_prior_gate_deg: f64,
    pub two_view: TwoViewConfig,
    pub refine: RefineConfig,
    /// Dense correspondences between the placed photos for a second refinement pass
    /// ([`crate::dense`]); `None`: the feature tracks only.
    pub dense: Option<DenseConfig>,
    /// When a view's descriptor matches support a pose: a placed view whose final pose fails
    /// it loses the pose ([`FeaturePlacement::unsupported`]), and a depth-only pose must pass
    /// it too ([`crate::scene`]).
    pub support: SupportRule,
    /// A pose that no feature geometry gave (the depth-only path of [`crate::scene`]) must
    /// lie within this angle (degrees) of the nearest rotation its photo's Manhattan frame and
    /// the first photo's allow, when both photos have one ([`crate::manhattan::nearest_relative_rotation`]).
    /// Round 22, `eval registration --init global` with the candidates logged: on predicted
    /// depth every depth-only candidate of RW3 lay 6–39° from it, among them the one the
    /// support rule let through (16° / 74 cm off, 15.9° from the frames, 7 of 49 matches
    /// agreeing); with exact depth the right ones lie 0.07–2.0° from it on RW / RW2 / RW3 and
    /// one 11.5° (a frame 11.6° off), so [`PlaceConfig::sensor_depth`] has no gate.
    pub depth_only_frame_gate_deg: Option<f64>,
    /// When the joint refinement leaves a view's rotation clearly off the one its photo's
    /// Manhattan frame allows, solve once more with every view's rotation held to its frame's
    /// ([`FrameLock`]); `None`: never ([`PlaceConfig::sensor_depth`]).
    pub frame_lock: Option<FrameLock>,
    /// A view that only structure pairs reach ([`crate::manhattan::structure_pose`]: too few
    /// matches for PnP) joins the joint refinement with its rotation held, at this σ
    /// (degrees), to the one its photo's Manhattan frame and the first photo's allow (the
    /// candidate nearest its pair's): its matches to every placed view and their dense
    /// correspondences then fix its translation, where the structure pair's was fitted to
    /// one pair's few matches. `None`: it keeps its pair's pose, unrefined. Round 24,
    /// `place_views` with predicted depth, this alone: the wide sets RW / RW2 / RW3 / RW4 / RW5
    /// place 12 / 24 / 21 / 29 / 21 of 18 / 36 / 36 / 36 / 36 views within 5° / 10 cm instead
    /// of 12 / 24 / 20 / 28 / 18 (RW3 scene 0 view 3: 2.83° / 16.5 cm → 0.30° / 2.0 cm; RW5
    /// scene 4 view 2: 2.06° / 20.0 cm → 0.28° / 5.2 cm), RN / RN2 unchanged; σ 0.1° gives the
    /// same, 0.5° less (RW2 22, RW4 27, RW5 20). Before the frames held their rotation (round
    /// 20) the refinement had turned such a view's 0.33° / 7 cm into 6.1° / 39 cm. With the
    /// guided pairs off such views kept as well, `eval registration --init global` places 141
    /// of the six wide sets' 198 views instead of 131 (README, round 24).
    pub structure_view_sigma_deg: Option<f64>,
    /// A view that no pair places (after the structure path and guided matching) is placed
    /// from its descriptor matches to every placed view at once, under the rotations its
    /// Manhattan frame and the first photo's allow, by the structure path's rules
    /// ([`crate::manhattan::pooled_structure_pose`]); it then joins the refinement as a
    /// structure view. Needs [`TwoViewConfig::structure`]. Round 24, `place_views` on the
    /// wide sets RW / RW2 / RW3 / RW4 / RW5 / RW6: 12 / 29 / 25 / 29 / 27 / 27 views within 5° /
    /// 10 cm instead of 12 / 24 / 22 / 29 / 22 / 27 — of the 20 views it places, 13 within
    /// those limits, 6 off by translation (12–21 cm) and one by its photo's frame, 11.5° off
    /// (RW scene 0 view 1: 11.5° / 56 cm); RN / RN2 unchanged.
    pub pooled_structure: bool,
}

/// The joint refinement's second solve with the rotations held to the photos' Manhattan
/// frames (round 23). On predicted depth a placed view whose rotation lies ≥ 2.5° from the
/// nearest rotation its frame and the first photo's allow was off on every such view
/// measured (5 of 5 on RN / RN2 / RW / RW2 / RW3 / RW4, rotation error ≈ that angle, 12–21 cm),
/// while below 2.5° none of 138 placed views was more than 2° off: the few matches of a wide
/// pair on a warped depth bend the rotation and the translation with it, more than a σ-0.5°
/// prior holds (Huber-capped, [`RotationPrior::HUBER`]). Holding every view to its frame then
/// places RW3 scene 10's three views 1.4° / 7 cm, 0.4° / 4 cm and 1.8° / 9 cm off instead of
/// 2.7–3.9° / 12–21 cm (`place_views` RW3 17 → 20 of 36, RW4 27 → 28, RN / RN2 / RW / RW2
/// unchanged; `eval registration --init global` RW3 20 → 23, RW4 27 → 28); holding only the
/// trigger views gave RW4 27 (one view fixed, one spoilt), a looser σ less (0.1°: RW3 19,
/// RW4 27; 0.15°: 18, 27).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameLock {
    /// A view at least this far (degrees) from its frame's rotation triggers the lock ...
    pub trigger_deg: f64,
    /// ... and one farther than this neither triggers nor is held (its frame is likely
    /// wrong: [`PlaceConfig::rotation_prior_gate_deg`]'s prior stays).
    pub max_deg: f64,
    /// σ (degrees) of the held views' rotation priors: 0.01° holds them in effect (0.05° gives
    /// the same placements).
    pub sigma_deg: f64,
}

impl Default for FrameLock {
    fn default() -> Self {
        FrameLock {
            trigger_deg: 2.5,
            max_deg: 6.0,
            sigma_deg: 0.01,
        }
    }
}

impl PlaceConfig {
    /// For depth from a sensor (or exact renders): the refinement measures the depth prior's
    /// σ from the data ([`RefineConfig::adapt_depth_sigma`]) and the structure path is off —
    /// such depth registers a match-starved view precisely by itself (FPFH + 7D ICP), where
    /// the structure path's pose would stand unpolished: on the generated wide rooms with exact
    /// depth it placed 13 instead of 17 of 18 views within 5° / 10 cm. Nor is PnP's rotation
    /// overruled by the essential matrix's ([`TwoViewConfig::essential_fallback`]): exact depth
    /// does not bend PnP, so a disagreement means a poor E (with it on, those rooms placed 15
    /// instead of 18 of 18). Nor guided matching ([`TwoViewConfig::guided`]): there the
    /// views it would reach are better placed by the depth-only registration, whose ICP on
    /// exact depth lands within 0.1°, while the feature pose and its covariance hold the guarded
    /// polish back (wide rooms: 17 instead of 18 of 18, median 0.81° / 4.8 cm instead of
    /// 0.13° / 0.7 cm).
    pub fn sensor_depth() -> Self {
        let mut cfg = PlaceConfig::default();
        cfg.refine.adapt_depth_sigma = true;
        cfg.two_view.structure = None;
        cfg.two_view.essential_fallback = false;
        cfg.two_view.guided = None;
        // Sensor depth registers right to 0.1°, more surely than a frame is right.
        cfg.depth_only_frame_gate_deg = None;
        cfg.frame_lock = None;
        cfg.structure_view_sigma_deg = None;
        cfg
    }
}

impl Default for PlaceConfig {
    fn default() -> Self {
        PlaceConfig {
            features: FeatureConfig::default(),
            lines: LineConfig::default(),
            manhattan: ManhattanConfig::default(),
            rotation_prior_sigma_deg: Some(0.5),
            rotation_prior_gate_deg: 12.0,
            two_view: TwoViewConfig::default(),
            refine: RefineConfig::default(),
            dense: Some(DenseConfig::default()),
            support: SupportRule::default(),
            depth_only_frame_gate_deg: Some(5.0),
            frame_lock: Some(FrameLock::default()),
            structure_view_sigma_deg: Some(0.01),
            pooled_structure: true,
        }
    }
}

/// Whether the solution (`poses`, the track's refined `depth`) reprojects the track's point
/// within `threshold` pixels of observation `o`.
fn explains(
    track: &Track,
    depth: f64,
    o: &Observation,
    poses: &[Pose],
    k: &[Intrinsics],
    threshold: f64,
) -> bool {
    let x = crate::refine::track_point(track, depth, poses, k);
    project(&k[o.view], &(poses[o.view].inverse() * x))
        .is_some_and(|q| (q[0] - o.pixel[0]).hypot(q[1] - o.pixel[1]) < threshold)
}

/// How one view was placed by the feature geometry.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FeaturePlacement {
    /// `T_first_from_view`; `None` when no verified pair connects it to view 0.
    pub pose: Option<Pose>,
    /// Reached only over a pair whose rotation came from the Manhattan frames
    /// ([`crate::manhattan::structure_pose`]): its pose is that pair's, or, with
    /// [`PlaceConfig::structure_view_sigma_deg`], refined with its rotation held to its frame's
    /// (then `observations` > 0).
    pub by_structure: bool,
    /// The photo's Manhattan frame from its vanishing points, when it has one.
    pub room_frame: Option<RoomFrameReport>,
    pub correction: DepthCorrection,
    /// The spanning-tree parent and the inliers of that edge.
    pub parent: Option<usize>,
    pub parent_inliers: usize,
    /// Verified observations of this view that entered the refinement.
    pub observations: usize,
    /// Median reprojection error of those observations after refinement (pixels).
    pub median_reprojection_px: Option<f64>,
    pub keypoints: usize,
    /// Covariance of the pose from the refinement ([`crate::refine::pose_covariance`]).
    #[serde(skip)]
    pub pose_covariance: Option<Matrix6<f64>>,
    /// Why the feature geometry's pose was dropped: the view's descriptor matches do not
    /// support it ([`PlaceConfig::support`]).
    pub unsupported: Option<String>,
}

impl FeaturePlacement {
    /// Squared Mahalanobis distance of `candidate` from the feature pose under the pose's
    /// covariance (`None` when the view has no feature pose or covariance): how strongly the
    /// image evidence contradicts the move. Along directions the features do not constrain
    /// (the rotation–translation ambiguity of a narrow field of view) a move costs little.
    pub fn move_mahalanobis(&self, candidate: &Pose) -> Option<f64> {
        crate::refine::move_mahalanobis(&self.pose?, &self.pose_covariance?, candidate)
    }
}

/// What a view's vanishing points gave ([`crate::lines::vanishing_frame`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RoomFrameReport {
    /// Line segments along the wall direction.
    pub wall_segments: usize,
    /// Fraction of the segments that the frame's three directions explain.
    pub explained: f64,
    /// The joint refinement held the view's rotation to the frame's (σ in degrees).
    pub rotation_prior_deg: Option<f64>,
}

/// The descriptor matches of views `i < j` (keypoint indices), before any verification.
#[derive(Debug, Clone, PartialEq)]
pub struct PairMatches {
    pub i: usize,
    pub j: usize,
    pub matches: Vec<(usize, usize)>,
}

/// The outcome of [`place_views`].
#[derive(Debug, Clone)]
pub struct Placement {
    pub views: Vec<FeaturePlacement>,
    pub pairs: Vec<PairReport>,
    /// Every pair's descriptor matches (verified or not) and every view's keypoints, to test
    /// poses that the feature geometry did not produce ([`Placement::match_support`]).
    pub matches: Vec<PairMatches>,
    pub keypoints: Vec<Vec<[f64; 2]>>,
    /// Each photo's Manhattan frame from its vanishing points (`None`: none found, or the
    /// Manhattan parts are off).
    pub frames: Vec<Option<ManhattanFrame>>,
    /// The pixel distance under which a match supports a pose (the PnP gate at this width, at
    /// least 3 px).
    pub support_threshold_px: f64,
    /// The tracks and their refined depths (for the guard of later stages).
    pub tracks: Vec<Track>,
    pub track_depths: Vec<f64>,
    pub intrinsics: Vec<Intrinsics>,
    /// The depth prior's σ (log depth) of the final refinement: the configured one, or the
    /// spread the data showed ([`RefineConfig::adapt_depth_sigma`]).
    pub depth_sigma: f64,
    pub seconds_features: f64,
    pub seconds_geometry: f64,
}

impl Placement {
    /// Median reprojection error (pixels) of the observations that involve `view`, with the
    /// poses `poses` (the guard's score).
    pub fn view_reprojection(&self, poses: &[Pose], view: usize) -> Option<f64> {
        median(&view_reprojection_errors(
            &self.tracks,
            &self.track_depths,
            poses,
            &self.intrinsics,
            view,
        ))
    }

    /// How many of `view`'s descriptor matches with the views placed in `poses` agree with
    /// `candidate` as its pose, and how many there are: a match agrees when the point that one
    /// view's corrected depth gives at its keypoint reprojects within
    /// [`Placement::support_threshold_px`] of the other keypoint (either direction). Image
    /// evidence for a pose found from depth alone; a textureless view has few matches to
    /// judge by.
    pub fn match_support(
        &self,
        views: &[ViewImage<'_>],
        poses: &[Option<Pose>],
        view: usize,
        candidate: &Pose,
    ) -> (usize, usize) {
        let (mut agree, mut total) = (0, 0);
        let point = |v: usize, pixel: [f64; 2]| {
            sample_depth(views[v].depth, pixel).map(|d| {
                ray_point(
                    &views[v].intrinsics,
                    pixel,
                    self.views[v].correction.apply(d),
                )
            })
        };
        // Does the point `x` (in the frame `to` maps from) reproject within the gate of `px`?
        let close = |x: Option<Point3<f64>>, to: &Pose, k: &Intrinsics, px: [f64; 2]| {
            x.and_then(|x| project(k, &(to * x)))
                .is_some_and(|q| (q[0] - px[0]).hypot(q[1] - px[1]) < self.support_threshold_px)
        };
        for pm in &self.matches {
            let other = match (pm.i == view, pm.j == view) {
                (true, _) => pm.j,
                (_, true) => pm.i,
                _ => continue,
            };
            let Some(other_pose) = poses[other] else {
                continue;
            };
            let view_from_other = candidate.inverse() * other_pose;
            let other_from_view = view_from_other.inverse();
            let (kv, ko) = (&views[view].intrinsics, &views[other].intrinsics);
            for &(a, b) in &pm.matches {
                let (iv, io) = if pm.i == view { (a, b) } else { (b, a) };
                let (pv, po) = (self.keypoints[view][iv], self.keypoints[other][io]);
                total += 1;
                if close(point(other, po), &view_from_other, kv, pv)
                    || close(point(view, pv), &other_from_view, ko, po)
                {
                    agree += 1;
                }
            }
        }
        (agree, total)
    }

    /// Every view's pose (`None`: unplaced).
    pub fn poses(&self) -> Vec<Option<Pose>> {
        self.views.iter().map(|v| v.pose).collect()
    }

    /// Drops the pose of every view but the first whose descriptor matches to the other
    /// placed views do not support it (`rule`), with the reason in
    /// [`FeaturePlacement::unsupported`]: a wrong pose that the feature geometry verified
    /// (a guided or structure pair whose few matches fit it by chance) is then left to the
    /// depth-only path, which must pass the same rule.
    fn drop_unsupported(&mut self, views: &[ViewImage<'_>], rule: &SupportRule) {
        let poses = self.poses();
        for (v, pose) in poses.iter().enumerate().skip(1) {
            let Some(pose) = pose else { continue };
            let (agreeing, total) = self.match_support(views, &poses, v, pose);
            if rule.judges(total) && !rule.holds(agreeing, total) {
                let fp = &mut self.views[v];
                fp.unsupported = Some(format!(
                    "its feature pose is not supported by the photo: {agreeing} of its {total} \
                     descriptor matches agree (need {})",
                    rule.required(total)
                ));
                fp.pose = None;
                fp.by_structure = false;
                fp.pose_covariance = None;
            }
        }
    }
}

/// Builds multi-view tracks from verified pairwise matches; a track seen twice in one view
/// (inconsistent matching) is dropped. The reference observation is the one with a depth in
/// the lowest-numbered view.
fn build_tracks(
    views: &[ViewImage<'_>],
    features: &[Features],
    pairs: &[PairGeometry],
) -> Vec<Track> {
    let offsets: Vec<usize> = features
        .iter()
        .scan(0, |acc, f| {
            let o = *acc;
            *acc += f.len();
            Some(o)
        })
        .collect();
    let total = features.iter().map(|f| f.len()).sum();
    // Union-find over (view, keypoint) nodes, merging pairwise matches into tracks.
    let mut uf = UnionFind::new(total);
    let mut used = vec![false; total];
    for p in pairs.iter().filter(|p| p.report.accepted) {
        let (i, j) = (p.report.i, p.report.j);
        for &(a, b) in &p.verified {
            let (x, y) = (offsets[i] + a, offsets[j] + b);
            used[x] = true;
            used[y] = true;
            uf.union(x, y);
        }
    }
    let mut groups: std::collections::BTreeMap<usize, Vec<(usize, usize)>> = Default::default();
    for (v, f) in features.iter().enumerate() {
        for k in 0..f.len() {
            let node = offsets[v] + k;
            if used[node] {
                groups.entry(uf.find(node)).or_default().push((v, k));
            }
        }
    }
    let mut tracks = Vec::new();
    for (_, members) in groups {
        let mut seen = vec![false; views.len()];
        if members
            .iter()
            .any(|&(v, _)| std::mem::replace(&mut seen[v], true))
        {
            continue;
        }
        let obs: Vec<Observation> = members
            .iter()
            .map(|&(v, k)| {
                let pixel = features[v].pixels[k];
                Observation {
                    view: v,
                    pixel,
                    depth: sample_depth(views[v].depth, pixel),
                }
            })
            .collect();
        let Some(r) = obs.iter().position(|o| o.depth.is_some()) else {
            continue;
        };
        let mut others = obs.clone();
        let reference = others.remove(r);
        tracks.push(Track { reference, others });
    }
    tracks
}

/// Runs `retry` (in parallel) on every rejected pair with a view that `initial` (the
/// spanning tree so far) leaves unplaced: the second chances of match-starved pairs.
fn retry_unreached(
    pairs: &mut [PairGeometry],
    raw: &[PairMatches],
    initial: &[Option<Pose>],
    retry: impl Fn(&mut PairGeometry, &PairMatches) + Sync + Send,
) {
    pairs
        .par_iter_mut()
        .zip(raw)
        .filter(|(g, _)| {
            let r = &g.report;
            !r.accepted && (initial[r.i].is_none() || initial[r.j].is_none())
        })
        .for_each(|(g, m)| retry(g, m));
}

/// Views the pairs leave unplaced (`initial`), each placed from its descriptor matches to
/// every placed view at once under the rotations its frame and the first photo's allow
/// ([`crate::manhattan::pooled_structure_pose`]; the 3-D points from the placed views' depth
/// and tree poses). A view so placed turns each of its pairs to a placed view with inliers into
/// an accepted structure pair whose verified matches are those inliers. Returns whether any
/// view was placed.
#[allow(clippy::too_many_arguments)]
fn place_pooled(
    views: &[ViewImage<'_>],
    features: &[Features],
    frames: &[Option<ManhattanFrame>],
    raw: &[PairMatches],
    pairs: &mut [PairGeometry],
    initial: &[Option<Pose>],
    threshold_px: f64,
    cfg: &crate::manhattan::StructureConfig,
) -> bool {
    use crate::twoview::Correspondences;
    let Some(first) = frames.first().and_then(Option::as_ref) else {
        return false;
    };
    let mut added = false;
    for u in 1..views.len() {
        let Some(frame_u) = frames[u].as_ref().filter(|_| initial[u].is_none()) else {
            continue;
        };
        // (pair index, match index) of each correspondence.
        let mut source: Vec<(usize, usize)> = Vec::new();
        let mut corr = Correspondences {
            world: Vec::new(),
            image: Vec::new(),
            index: Vec::new(),
        };
        for (pi, pm) in raw.iter().enumerate() {
            // The pair's matches as (placed view's keypoint, this view's).
            let (q, matches) = match (pm.i == u, pm.j == u) {
                (true, false) => (pm.j, pm.matches.iter().map(|&(a, b)| (b, a)).collect()),
                (false, true) => (pm.i, pm.matches.clone()),
                _ => continue,
            };
            let Some(pose_q) = initial[q] else { continue };
            let src = (&features[q], views[q].depth, &views[q].intrinsics);
            corr.extend_from(&matches, src, &features[u], &pose_q, |m| {
                source.push((pi, m));
                source.len() - 1
            });
        }
        let candidates = crate::manhattan::relative_rotations(first, frame_u);
        let Some((u_from_first, inliers, runner_up)) = crate::manhattan::pooled_structure_pose(
            &corr,
            &views[u].intrinsics,
            &candidates,
            threshold_px,
            cfg,
        ) else {
            continue;
        };
        tracing::debug!(
            "view {u}: placed by {} of its {} matches to the placed views at once (runner-up {runner_up})",
            inliers.len(),
            corr.len()
        );
        let first_from_u = u_from_first.inverse();
        let pose = |v: usize| {
            if v == u {
                Some(first_from_u)
            } else {
                initial[v]
            }
        };
        // Each pair of the view with a placed one and inliers: a structure pair with the
        // pooled pose and those inliers.
        for (pi, pm) in raw.iter().enumerate() {
            if pm.i != u && pm.j != u {
                continue;
            }
            let (Some(pose_i), Some(pose_j)) = (pose(pm.i), pose(pm.j)) else {
                continue;
            };
            let verified: Vec<(usize, usize)> = inliers
                .iter()
                .filter(|&&c| source[c].0 == pi)
                .map(|&c| pm.matches[source[c].1])
                .collect();
            if verified.is_empty() {
                continue;
            }
            let j_from_i = pose_j.inverse() * pose_i;
            let g = &mut pairs[pi];
            g.report.accepted = true;
            g.report.from_structure = true;
            g.report.structure_runner_up = Some(runner_up);
            g.report.pnp_inliers = verified.len();
            g.report.reason = None;
            g.report.j_from_i = Some(j_from_i);
            g.j_from_i = Some(j_from_i);
            g.verified = verified;
        }
        added = true;
    }
    added
}

/// Drops the guided pairs of which neither view is `anchored` (placed where the joint
/// refinement will move it: by the spanning tree without structure edges, or a structure-only
/// view held to its frame): such a pair hangs off an unrefined structure pose, and its own
/// pose would stand unrefined on top of that one.
fn drop_unanchored_guided(pairs: &mut [PairGeometry], anchored: &[Option<Pose>]) {
    for g in pairs.iter_mut().filter(|g| g.report.from_guided) {
        let (i, j) = (g.report.i, g.report.j);
        if anchored[i].is_none() && anchored[j].is_none() {
            let why = format!(
                "guided matching verified a pose ({} matches), dropped: neither view is placed \
                 by feature pairs",
                g.report.pnp_inliers
            );
            g.drop_guided(&why);
        }
    }
}

/// The prior on the rotation `T_first_from_view` of a view from its photo's Manhattan frame
/// and the first photo's: of the four candidates ([`crate::manhattan::nearest_relative_rotation`]), the one nearest the
/// view's spanning-tree pose `tree`, if within `gate_deg` of it (else the frame or the pose is
/// wrong), with σ `sigma_deg`.
fn manhattan_prior(
    view: &ManhattanFrame,
    first: &ManhattanFrame,
    tree: &Pose,
    sigma_deg: f64,
    gate_deg: f64,
) -> Option<RotationPrior> {
    let (best, gap) = frame_gap(view, first, &tree.rotation)?;
    (gap <= gate_deg).then_some(RotationPrior {
        rotation: best,
        sigma: sigma_deg.to_radians(),
    })
}

/// The rotation priors under which the views that only structure pairs reach join the joint
/// refinement ([`PlaceConfig::structure_view_sigma_deg`] = `sigma_deg`): each view other than
/// the first that `refined` leaves out and the spanning tree placed (`initial`) is held to the
/// rotation its frame and the first photo's allow nearest its tree pose (within `gate_deg`);
/// `None` for every other view, and for all without `sigma_deg` or the first photo's frame.
fn held_structure_priors(
    refined: &[bool],
    initial: &[Option<Pose>],
    frames: &[Option<ManhattanFrame>],
    sigma_deg: Option<f64>,
    gate_deg: f64,
) -> Vec<Option<RotationPrior>> {
    (0..refined.len())
        .map(|v| {
            if v == 0 || refined[v] {
                return None;
            }
            manhattan_prior(
                frames[v].as_ref()?,
                frames.first()?.as_ref()?,
                &initial[v]?,
                sigma_deg?,
                gate_deg,
            )
        })
        .collect()
}

/// For each reached view (`reached[k]`, pose `poses[k]`) other than the first, the nearest
/// rotation its frame and the first photo's allow and the angle (degrees) to it
/// ([`frame_gap`]); `None` where either photo has no frame.
fn frame_nearest(
    reached: &[usize],
    frames: &[Option<ManhattanFrame>],
    poses: &[Pose],
) -> Vec<Option<(UnitQuaternion<f64>, f64)>> {
    reached
        .iter()
        .zip(poses)
        .map(|(&v, pose)| {
            if v == 0 {
                return None;
            }
            frame_gap(
                frames[v].as_ref()?,
                frames.first()?.as_ref()?,
                &pose.rotation,
            )
        })
        .collect()
}

/// [`FrameLock`]'s trial for the views (`reached[k]`) that `result` leaves farther than
/// `lock.max_deg` from their frames' rotation: solved again with them and every other view held
/// to its frame (`priors` for the views without one), kept — the solve and its priors — only
/// if each such view's median reprojection error does not grow, i.e. if its frame explains its
/// matches at least as well as its pose. `None` when no view is that far or the trial is
/// refused. RW6 scene 3 view 2, whose pairs were all 4.6–11.7° off, lay 13.8° from its frame:
/// 13.56° / 57.0 cm → 0.31° / 2.0 cm off, median reprojection 0.57 → 0.50 px (`place_views`
/// RW6 26 → 27 of 36, the other sets unchanged: no other view lies that far).
#[allow(clippy::too_many_arguments)]
fn hold_far_views(
    tracks: &[Track],
    k: &[Intrinsics],
    result: &RefineResult,
    priors: &[Option<RotationPrior>],
    reached: &[usize],
    frames: &[Option<ManhattanFrame>],
    lock: &FrameLock,
    rc: &RefineConfig,
) -> Option<(RefineResult, Vec<Option<RotationPrior>>)> {
    let far: Vec<usize> = frame_nearest(reached, frames, &result.poses)
        .iter()
        .enumerate()
        .filter(|(_, nearest)| nearest.is_some_and(|(_, gap)| gap > lock.max_deg))
        .map(|(k, _)| k)
        .collect();
    if far.is_empty() {
        return None;
    }
    let held = frame_locked_priors(reached, frames, &result.poses, priors, lock, f64::INFINITY)?;
    let trial = refine_with_rotation_priors(tracks, k, &result.poses, &held, rc);
    let before = reprojection_errors(tracks, &result.track_depths, &result.poses, k);
    let after = reprojection_errors(tracks, &trial.track_depths, &trial.poses, k);
    let explained =
        |k: usize| matches!((median(&before[k]), median(&after[k])), (Some(b), Some(a)) if a <= b);
    let kept = far.iter().all(|&k| explained(k));
    tracing::debug!(
        "views {:?} beyond {}° of their frames held to them: {}",
        far.iter().map(|&k| reached[k]).collect::<Vec<_>>(),
        lock.max_deg,
        if kept {
            "kept"
        } else {
            "their matches explained worse, not kept"
        }
    );
    kept.then_some((trial, held))
}

/// The rotation priors of [`FrameLock`]'s second solve, or `None` when no view triggers it:
/// each reached view (`reached[k]`, pose `poses[k]`) other than the first within `max_deg`
/// (`lock.max_deg`, or farther for the trial of views beyond it) of the nearest rotation its
/// frame and the first photo's allow is held to that rotation with σ `lock.sigma_deg`; the
/// others keep `priors[k]`.
fn frame_locked_priors(
    reached: &[usize],
    frames: &[Option<ManhattanFrame>],
    poses: &[Pose],
    priors: &[Option<RotationPrior>],
    lock: &FrameLock,
    max_deg: f64,
) -> Option<Vec<Option<RotationPrior>>> {
    let mut locked = priors.to_vec();
    let mut triggered = false;
    for (k, nearest) in frame_nearest(reached, frames, poses)
        .into_iter()
        .enumerate()
    {
        let Some((nearest, gap)) = nearest.filter(|&(_, gap)| gap <= max_deg) else {
            continue;
        };
        if gap >= lock.trigger_deg {
            tracing::debug!(
                "view {}: {gap:.2}° from its frame's rotation: frame lock",
                reached[k]
            );
            triggered = true;
        }
        locked[k] = Some(RotationPrior {
            rotation: nearest,
            sigma: lock.sigma_deg.to_radians(),
        });
    }
    triggered.then_some(locked)
}

/// What each photo shows on its own, before any pair is matched: its keypoints and its
/// Manhattan frame (`None`: none found, or the Manhattan parts are off), and the seconds they
/// took. They do not depend on the order of the photos, so a second placement of the same
/// photos in another order ([`crate::scene::place_and_fuse_from_best_reference`]) reuses them.
#[derive(Debug, Clone)]
pub struct PhotoEvidence {
    pub features: Vec<Features>,
    pub frames: Vec<Option<ManhattanFrame>>,
    pub seconds: f64,
}

impl PhotoEvidence {
    /// Every photo's features and, where `cfg` uses them, its Manhattan frame from its
    /// vanishing points (gravity's sign from its depth).
    pub fn of(views: &[ViewImage<'_>], cfg: &PlaceConfig) -> Self {
        let t = Instant::now();
        let features: Vec<Features> = views
            .par_iter()
            .map(|v| {
                extract(v.rgb, &cfg.features).unwrap_or_else(|e| {
                    tracing::warn!("features: {e}");
                    Features::default()
                })
            })
            .collect();
        let frames: Vec<Option<ManhattanFrame>> = if cfg.two_view.structure.is_some()
            || cfg.two_view.guided.is_some()
            || cfg.rotation_prior_sigma_deg.is_some()
        {
            views
                .par_iter()
                .map(|v| {
                    let segments = detect_segments(v.rgb, &cfg.lines);
                    let down = depth_down(v.depth, &v.intrinsics, &cfg.manhattan);
                    vanishing_frame(&segments, &v.intrinsics, down, &cfg.lines)
                })
                .collect()
        } else {
            vec![None; views.len()]
        };
        PhotoEvidence {
            features,
            frames,
            seconds: t.elapsed().as_secs_f64(),
        }
    }

    /// The evidence of the photos in the order `order` (`order[k]`: the photo now `k`th).
    pub fn reordered(&self, order: &[usize]) -> Self {
        PhotoEvidence {
            features: order.iter().map(|&v| self.features[v].clone()).collect(),
            frames: order.iter().map(|&v| self.frames[v]).collect(),
            seconds: self.seconds,
        }
    }
}

/// Places `views` (see the module doc). View 0 defines the frame.
pub fn place_views(views: &[ViewImage<'_>], cfg: &PlaceConfig) -> Placement {
    place_views_with(views, PhotoEvidence::of(views, cfg), cfg)
}

/// [`place_views`] from the photos' `evidence` ([`PhotoEvidence::of`] the same `views`).
pub fn place_views_with(
    views: &[ViewImage<'_>],
    evidence: PhotoEvidence,
    cfg: &PlaceConfig,
) -> Placement {
    let n = views.len();
    let PhotoEvidence {
        features,
        frames,
        seconds: seconds_features,
    } = evidence;
    let t = Instant::now();
    // Pixel gates scale with the widest photo (PnP's is set for 640 px).
    let width_scale = views.iter().map(|v| v.rgb.width).max().unwrap_or(640) as f64 / 640.0;
    let pair_ids: Vec<(usize, usize)> = (0..n)
        .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
        .collect();
    // First pass: full PnP only. The structure path (rotation from the Manhattan frames)
    // then runs only on the match-starved pairs of views that pass left unconnected to view 0,
    // so it can add views but not disturb those the features placed.
    let (mut pairs, raw): (Vec<PairGeometry>, Vec<PairMatches>) = pair_ids
        .par_iter()
        .map(|&(i, j)| {
            let labels = views[i].labels.zip(views[j].labels);
            let m = match_features(&features[i], &features[j], labels, &cfg.features);
            let g = two_view(
                (i, j),
                &features[i],
                &features[j],
                &views[i].intrinsics,
                &views[j].intrinsics,
                views[i].depth,
                views[j].depth,
                &m,
                &cfg.two_view,
            );
            (g, PairMatches { i, j, matches: m })
        })
        .unzip();
    // The view graph's edges over the accepted pairs that `keep` admits.
    let edges_where = |pairs: &[PairGeometry], keep: &dyn Fn(&PairReport) -> bool| -> Vec<Edge> {
        pairs
            .iter()
            .filter(|p| keep(&p.report))
            .filter_map(|p| {
                p.j_from_i.map(|pose| Edge {
                    i: p.report.i,
                    j: p.report.j,
                    j_from_i: pose,
                    weight: p.report.pnp_inliers as f64,
                })
            })
            .collect()
    };
    let edges_of = |pairs: &[PairGeometry]| edges_where(pairs, &|_| true);
    let (mut initial, mut links) = spanning_tree_poses(n, &edges_of(&pairs));
    // Views the joint refinement will move: those full PnP reached (and, below, guided pairs).
    let mut refined: Vec<bool> = initial.iter().map(Option::is_some).collect();
    if cfg.two_view.structure.is_some() && initial.iter().any(Option::is_none) {
        retry_unreached(&mut pairs, &raw, &initial, |g, m| {
            let (i, j) = (m.i, m.j);
            if let (Some(fi), Some(fj)) = (&frames[i], &frames[j]) {
                add_structure(
                    g,
                    (&features[i], &features[j]),
                    (&views[i].intrinsics, &views[j].intrinsics),
                    (views[i].depth, views[j].depth),
                    (fi, fj),
                    &m.matches,
                    &cfg.two_view,
                );
            }
        });
        (initial, links) = spanning_tree_poses(n, &edges_of(&pairs));
    }
    // Guided matching for the pairs of views that feature pairs leave unplaced (match-starved
    // wide pairs), including views placed only by a structure pair: a guided pair can link
    // them to the views the joint refinement moves (round 22: RW scene 2 hung on one
    // structure pair and two unrefined essential-matrix pairs, 3.6–4.4° / 24–33 cm off; with
    // a guided pair to view 0 the refinement places them 0.6–1.2° / 4–9 cm off).
    let non_structure = |pairs: &[PairGeometry]| edges_where(pairs, &|r| !r.from_structure);
    let (by_features, _) = spanning_tree_poses(n, &non_structure(&pairs));
    if cfg.two_view.guided.is_some() && by_features.iter().any(Option::is_none) {
        retry_unreached(&mut pairs, &raw, &by_features, |g, m| {
            let (i, j) = (m.i, m.j);
            add_guided(
                g,
                (&features[i], &features[j]),
                (&views[i].intrinsics, &views[j].intrinsics),
                (views[i].depth, views[j].depth),
                frames[i].as_ref().zip(frames[j].as_ref()),
                &m.matches,
                &cfg.two_view,
            );
        });
        // Views reached over guided pairs join the refinement: their pairs carry 20–60
        // verified matches (a structure pair's few do not hold a view; see below). Measured
        // with feature placement alone on the generated wide rooms RW: 13 of 18 views within
        // 5° / 10 cm with them in the refinement, 12 with their pairs' poses kept, 11 without
        // guided matching. A guided pair that the tree without structure edges does not reach
        // is dropped: chains of such unrefined poses put RW's scene 1 views 8–10° off. One
        // off a structure-only view that the refinement will hold to its frame is kept: the
        // refinement then moves both (`place_views`, predicted depth: RW3 21 → 22 and RW5 21 →
        // 22 of 36 views within 5° / 10 cm, RW's scene 4 view 3 placed 0.2° / 19 cm off where
        // it was unplaced, RN / RN2 / RW2 / RW4 / RW6 unchanged).
        let (by_features, _) = spanning_tree_poses(n, &non_structure(&pairs));
        let anchored = match cfg.structure_view_sigma_deg {
            None => by_features.clone(),
            Some(_) => {
                let (by_structure, _) =
                    spanning_tree_poses(n, &edges_where(&pairs, &|r| !r.from_guided));
                let reached: Vec<bool> = by_features.iter().map(Option::is_some).collect();
                let held = held_structure_priors(
                    &reached,
                    &by_structure,
                    &frames,
                    cfg.structure_view_sigma_deg,
                    cfg.rotation_prior_gate_deg,
                );
                by_features
                    .iter()
                    .zip(&by_structure)
                    .zip(&held)
                    .map(|((f, s), h)| f.or(h.and(*s)))
                    .collect()
            }
        };
        drop_unanchored_guided(&mut pairs, &anchored);
        for (reached, pose) in refined.iter_mut().zip(&by_features) {
            *reached |= pose.is_some();
        }
        (initial, links) = spanning_tree_poses(n, &edges_of(&pairs));
    }
    if cfg.pooled_structure
        && let Some(structure) = &cfg.two_view.structure
        && initial.iter().any(Option::is_none)
    {
        let added = place_pooled(
            views,
            &features,
            &frames,
            &raw,
            &mut pairs,
            &initial,
            cfg.two_view.pnp_threshold_px * width_scale,
            structure,
        );
        if added {
            (initial, links) = spanning_tree_poses(n, &edges_of(&pairs));
        }
    }
    for p in &pairs {
        tracing::debug!("pair {:?}", p.report);
    }
    // Views full PnP or guided pairs reached are refined, and those only structure pairs
    // reach when their rotation can be held to their frame's
    // ([`PlaceConfig::structure_view_sigma_deg`]); the others keep no pose, or the pose of
    // their structure edge.
    let held_structure = held_structure_priors(
        &refined,
        &initial,
        &frames,
        cfg.structure_view_sigma_deg,
        cfg.rotation_prior_gate_deg,
    );
    for (reached, held) in refined.iter_mut().zip(&held_structure) {
        *reached |= held.is_some();
    }
    let reached: Vec<usize> = (0..n).filter(|&v| refined[v]).collect();
    let mut index_of = vec![usize::MAX; n];
    for (k, &v) in reached.iter().enumerate() {
        index_of[v] = k;
    }
    let intrinsics: Vec<Intrinsics> = views.iter().map(|v| v.intrinsics).collect();
    let all_tracks = build_tracks(views, &features, &pairs);
    // Restrict to reached views, renumbered.
    let sub_tracks: Vec<Track> = all_tracks
        .iter()
        .filter_map(|t| {
            let keep = |o: &Observation| index_of[o.view] != usize::MAX;
            let map = |o: &Observation| Observation {
                view: index_of[o.view],
                ..*o
            };
            if !keep(&t.reference) {
                return None;
            }
            let others: Vec<Observation> = t.others.iter().filter(|o| keep(o)).map(map).collect();
            (!others.is_empty()).then(|| Track {
                reference: map(&t.reference),
                others,
            })
        })
        .collect();
    let sub_k: Vec<Intrinsics> = reached.iter().map(|&v| intrinsics[v]).collect();
    let sub_init: Vec<Pose> = reached
        .iter()
        .map(|&v| initial[v].expect("reached"))
        .collect();
    // Rotation priors from the Manhattan frames: each view's candidate nearest its tree pose
    // (when within `prior_gate_deg` of it: else the frame or the pose is wrong).
    let priors: Vec<Option<RotationPrior>> = reached
        .iter()
        .map(|&v| {
            if held_structure[v].is_some() {
                return held_structure[v];
            }
            let sigma = cfg.rotation_prior_sigma_deg?;
            if v == 0 {
                return None;
            }
            manhattan_prior(
                frames[v].as_ref()?,
                frames[0].as_ref()?,
                &initial[v]?,
                sigma,
                cfg.rotation_prior_gate_deg,
            )
        })
        .collect();
    let solve = |tracks: &[Track], init: &[Pose], rc: &RefineConfig| {
        refine_with_rotation_priors(tracks, &sub_k, init, &priors, rc)
    };
    let mut result = solve(&sub_tracks, &sub_init, &cfg.refine);
    // Drop observations far off after the first pass and refine again.
    // Two thirds of the PnP gate, scaled with the width like it (4 px at 640 px by default).
    let threshold = cfg.two_view.pnp_threshold_px * 2.0 / 3.0 * width_scale;
    let cleaned: Vec<Track> = sub_tracks
        .iter()
        .zip(&result.track_depths)
        .filter_map(|(t, &d)| {
            let others: Vec<Observation> = t
                .others
                .iter()
                .filter(|o| explains(t, d, o, &result.poses, &sub_k, threshold))
                .copied()
                .collect();
            (!others.is_empty()).then_some(Track {
                reference: t.reference,
                others,
            })
        })
        .collect();
    if cleaned.len() < sub_tracks.len() && !cleaned.is_empty() {
        result = solve(&cleaned, &result.poses, &cfg.refine);
    }
    let tracks = if cleaned.is_empty() {
        sub_tracks
    } else {
        cleaned
    };
    let mut depth_sigma = cfg.refine.depth_sigma;
    if cfg.refine.adapt_depth_sigma
        && let Some(spread) = depth_residual_spread(&tracks, &result, &sub_k, &cfg.refine)
    {
        let sigma = spread.clamp(cfg.refine.min_depth_sigma, cfg.refine.depth_sigma);
        if spread <= cfg.refine.adapt_max_sigma && sigma < cfg.refine.depth_sigma {
            let adapted = RefineConfig {
                depth_sigma: sigma,
                ..cfg.refine.clone()
            };
            result = solve(&tracks, &result.poses, &adapted);
            depth_sigma = sigma;
        }
    }
    // Further passes with dense correspondences between the placed photos: each finds them
    // from the poses of the pass before and solves; the last drops those its solution does
    // not explain (reprojection beyond the cleaning threshold) and solves again.
    let mut tracks = tracks;
    if let (Some(dc), true) = (&cfg.dense, reached.len() >= 2) {
        let started = Instant::now();
        let sub_views: Vec<&ViewImage<'_>> = reached.iter().map(|&v| &views[v]).collect();
        let rc = RefineConfig {
            depth_sigma,
            ..cfg.refine.clone()
        };
        let feature_tracks = tracks.clone();
        let mut found = 0;
        for pass in 0..dc.passes {
            let dense = dense_tracks(&sub_views, &result.poses, &result.corrections, dc);
            found = dense.len();
            if dense.is_empty() {
                break;
            }
            let mut all = feature_tracks.clone();
            all.extend(dense);
            let solved = solve(&all, &result.poses, &rc);
            if pass + 1 < dc.passes {
                // The next pass matches again from these poses.
                result = solved;
                continue;
            }
            let kept: Vec<Track> = all
                .iter()
                .zip(&solved.track_depths)
                .filter(|(t, d)| {
                    t.others
                        .iter()
                        .all(|o| explains(t, **d, o, &solved.poses, &sub_k, threshold))
                })
                .map(|(t, _)| t.clone())
                .collect();
            result = if kept.len() < all.len() {
                solve(&kept, &solved.poses, &rc)
            } else {
                solved
            };
            tracks = kept;
        }
        tracing::debug!(
            "dense correspondences: {found} (last pass), {} tracks kept, {:.2} s",
            tracks.len(),
            started.elapsed().as_secs_f64()
        );
    }
    // The settings of the final solve, its covariance and the refitted corrections.
    let final_rc = RefineConfig {
        depth_sigma,
        ..cfg.refine.clone()
    };
    // The rotation priors of the final solve: the frame lock's where it fired.
    let mut in_effect = priors.clone();
    if let Some(lock) = &cfg.frame_lock {
        if let Some(locked) = frame_locked_priors(
            &reached,
            &frames,
            &result.poses,
            &in_effect,
            lock,
            lock.max_deg,
        ) {
            result =
                refine_with_rotation_priors(&tracks, &sub_k, &result.poses, &locked, &final_rc);
            in_effect = locked;
        }
        // A view farther than `max_deg` from its frame: either the frame is wrong or the pose
        // is (`hold_far_views`).
        if let Some((held, priors)) = hold_far_views(
            &tracks, &sub_k, &result, &in_effect, &reached, &frames, lock, &final_rc,
        ) {
            result = held;
            in_effect = priors;
        }
    }
    // The σ (degrees) each view's rotation was held with in the final solve.
    let prior_deg: Vec<Option<f64>> = in_effect
        .iter()
        .map(|p| p.map(|p| p.sigma.to_degrees()))
        .collect();
    // The covariance of the final solution only (the guard's evidence).
    let covariance = pose_covariance(&tracks, &sub_k, &result, &final_rc);
    tracing::debug!("depth prior σ {depth_sigma:.3} (log depth)");
    // The corrections fusion applies: refitted with the poses held, every prior at σ (the
    // solve above loosened the priors of views with many tracks so they do not bend the poses).
    if cfg.refine.estimate_correction && cfg.refine.depth_prior_observations.is_some() {
        let refit = refine_corrections(&tracks, &sub_k, &result.poses, &final_rc);
        tracing::debug!(
            "corrections refitted with the poses held: {:?} -> {:?}",
            result.corrections,
            refit.corrections
        );
        result.corrections = refit.corrections;
    }
    let errors = reprojection_errors(&tracks, &result.track_depths, &result.poses, &sub_k);
    // Views placed by structure edges: their tree pose relative to their parent, chained onto
    // the parent's refined pose (parents first).
    let mut final_pose: Vec<Option<Pose>> = (0..n)
        .map(|v| (index_of[v] != usize::MAX).then(|| result.poses[index_of[v]]))
        .collect();
    loop {
        let mut changed = false;
        for v in 0..n {
            if final_pose[v].is_some() || initial[v].is_none() {
                continue;
            }
            let Some(link) = links[v] else { continue };
            if let (Some(parent), Some(init_parent), Some(init_v)) =
                (final_pose[link.parent], initial[link.parent], initial[v])
            {
                final_pose[v] = Some(parent * init_parent.inverse() * init_v);
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    let views_out = (0..n)
        .map(|v| {
            let k = index_of[v];
            let placed = k != usize::MAX;
            FeaturePlacement {
                pose: final_pose[v],
                by_structure: held_structure[v].is_some() || (!placed && final_pose[v].is_some()),
                room_frame: frames[v].map(|f| RoomFrameReport {
                    wall_segments: f.wall_normals,
                    explained: f.wall_support,
                    rotation_prior_deg: if placed { prior_deg[k] } else { None },
                }),
                correction: if placed {
                    result.corrections[k]
                } else {
                    DepthCorrection::IDENTITY
                },
                parent: links[v].map(|l| l.parent),
                parent_inliers: links[v].map_or(0, |l| l.weight as usize),
                observations: if placed { errors[k].len() } else { 0 },
                median_reprojection_px: if placed { median(&errors[k]) } else { None },
                keypoints: features[v].len(),
                pose_covariance: if placed { covariance[k] } else { None },
                unsupported: None,
            }
        })
        .collect();
    // The tracks of the guard, in the original view numbering.
    let tracks_full: Vec<Track> = tracks
        .iter()
        .map(|t| {
            let back = |o: &Observation| Observation {
                view: reached[o.view],
                ..*o
            };
            Track {
                reference: back(&t.reference),
                others: t.others.iter().map(back).collect(),
            }
        })
        .collect();
    let mut placement = Placement {
        views: views_out,
        pairs: pairs.into_iter().map(|p| p.report).collect(),
        matches: raw,
        keypoints: features.into_iter().map(|f| f.pixels).collect(),
        frames,
        // At least 3 px: keypoints and sampled depth err by about a pixel at any image size.
        support_threshold_px: (cfg.two_view.pnp_threshold_px * width_scale).max(3.0),
        tracks: tracks_full,
        track_depths: result.track_depths,
        intrinsics,
        depth_sigma,
        seconds_features,
        seconds_geometry: 0.0,
    };
    placement.drop_unsupported(views, &cfg.support);
    placement.seconds_geometry = t.elapsed().as_secs_f64();
    placement
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    /// Four views whose frames allow `R_first_from_view` = 20° about gravity; views 1–3 placed
    /// 1°, 3° and 8° off it. View 2 triggers the lock; views 1 and 2 are held to the frames'
    /// rotation at the lock's σ, view 3 (its frame likely wrong) keeps its prior. Without a
    /// view ≥ 2.5° off nothing is locked.
    #[test]
    fn a_view_off_its_frame_holds_every_view_to_the_frames() {
        use crate::manhattan::testing::frame;
        use nalgebra::{Rotation3, Vector3};
        let truth = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 20f64.to_radians());
        let room = frame(truth.to_rotation_matrix().inverse());
        let frames = vec![
            Some(frame(Rotation3::identity())),
            Some(room),
            Some(room),
            Some(room),
        ];
        let off = |deg: f64| {
            let tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), deg.to_radians());
            Pose::from_parts(Translation3::new(0.5, 0.0, 0.1), tilt * truth)
        };
        let weak = |rotation| {
            Some(RotationPrior {
                rotation,
                sigma: 0.5f64.to_radians(),
            })
        };
        let priors = vec![None, weak(truth), weak(truth), weak(truth)];
        let lock = FrameLock::default();
        let reached = [0, 1, 2, 3];
        let poses = [Pose::identity(), off(1.0), off(3.0), off(8.0)];
        let locked = frame_locked_priors(&reached, &frames, &poses, &priors, &lock, lock.max_deg)
            .expect("view 2 is 3° off its frame");
        assert_eq!(locked[0], None);
        for held in &locked[1..3] {
            let held = held.expect("held");
            assert!(held.rotation.angle_to(&truth) < 1e-9);
            assert!((held.sigma - lock.sigma_deg.to_radians()).abs() < 1e-12);
        }
        assert_eq!(locked[3], priors[3], "a view 8° off keeps its prior");
        let calm = [Pose::identity(), off(1.0), off(2.0), off(8.0)];
        assert_eq!(
            frame_locked_priors(&reached, &frames, &calm, &priors, &lock, lock.max_deg),
            None,
            "no view between 2.5° and 6° off its frame"
        );
        let no_first = vec![None, Some(room), Some(room), Some(room)];
        assert_eq!(
            frame_locked_priors(&reached, &no_first, &poses, &priors, &lock, lock.max_deg),
            None,
            "no frame for the first photo"
        );
    }

    /// A view 13° from its frame's rotation: held to the frame when the frame explains its
    /// matches better (the pose was wrong), left alone when it explains them worse (the frame
    /// was wrong); nothing is tried while every view is near its frame.
    #[test]
    fn a_view_far_from_its_frame_is_held_only_if_its_matches_agree() {
        use crate::manhattan::testing::frame;
        use crate::refine::{refine, testing::scene};
        use iternet_geometry::rigid::pose_error;
        use nalgebra::Vector3;
        let (tracks, k, truth) = scene(&[(1.0, 0.0); 3], 0.02);
        let rc = RefineConfig::default();
        let (reached, lock, none) = ([0, 1, 2], FrameLock::default(), [None; 3]);
        let frame_of = |r: UnitQuaternion<f64>| Some(frame(r.to_rotation_matrix().inverse()));
        let right_frames: Vec<_> = truth.iter().map(|p| frame_of(p.rotation)).collect();
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 13f64.to_radians());
        let wrong = tilt * truth[2].rotation;
        let right = refine(&tracks, &k, &truth, &rc);
        // The pose wrong, the frame right.
        let mut off = right.clone();
        off.poses[2] = Pose::from_parts(off.poses[2].translation, wrong);
        let (held, priors) = hold_far_views(
            &tracks,
            &k,
            &off,
            &none,
            &reached,
            &right_frames,
            &lock,
            &rc,
        )
        .expect("the frame explains the matches better");
        let (rot, trans) = pose_error(&held.poses[2], &truth[2]);
        assert!(rot < 0.1 && trans < 0.02, "{rot}° / {trans} m");
        let sigma = priors[2].expect("held").sigma;
        assert!((sigma - lock.sigma_deg.to_radians()).abs() < 1e-12);
        // The pose right, the frame wrong; and every view near its frame.
        let held_from = |frames: &[Option<ManhattanFrame>]| {
            hold_far_views(&tracks, &k, &right, &none, &reached, frames, &lock, &rc)
        };
        let mut wrong_frames = right_frames.clone();
        wrong_frames[2] = frame_of(wrong);
        assert!(held_from(&wrong_frames).is_none());
        assert!(held_from(&right_frames).is_none());
    }

    /// View 2 reached only by a structure pair whose pose has the frames' rotation and a
    /// translation 25 cm off: held to its frame's rotation it joins the refinement, whose
    /// tracks (depth 10 % off per point) put it within 3 cm. No view full PnP reached is held,
    /// nor any without the first photo's frame, an unplaced one, or any with the setting off.
    #[test]
    fn a_structure_view_joins_the_refinement_held_to_its_frame() {
        use crate::manhattan::testing::frame;
        use crate::refine::testing::scene;
        use iternet_geometry::rigid::pose_error;
        use nalgebra::Vector3;
        let (tracks, k, truth) = scene(&[(1.0, 0.0); 3], 0.1);
        let frames: Vec<Option<ManhattanFrame>> = truth
            .iter()
            .map(|p| Some(frame(p.rotation.to_rotation_matrix().inverse())))
            .collect();
        let mut initial: Vec<Option<Pose>> = truth.iter().copied().map(Some).collect();
        let shifted = truth[2].translation.vector + Vector3::new(0.2, 0.0, -0.15);
        initial[2] = Some(Pose::from_parts(shifted.into(), truth[2].rotation));
        let refined = [true, true, false];
        let held = held_structure_priors(&refined, &initial, &frames, Some(0.01), 12.0);
        assert!(held[0].is_none() && held[1].is_none(), "{held:?}");
        let prior = held[2].expect("view 2 is held");
        assert!(prior.rotation.angle_to(&truth[2].rotation) < 1e-9);
        assert!((prior.sigma - 0.01f64.to_radians()).abs() < 1e-12);
        let start: Vec<Pose> = initial.iter().map(|p| p.expect("placed")).collect();
        let (_, before) = pose_error(&start[2], &truth[2]);
        let solved =
            refine_with_rotation_priors(&tracks, &k, &start, &held, &RefineConfig::default());
        let (rot, trans) = pose_error(&solved.poses[2], &truth[2]);
        eprintln!("structure view: {before:.3} m before, {rot:.3}° / {trans:.3} m after");
        assert!(rot < 0.05 && trans < 0.03, "{rot}° / {trans} m");
        let none = |initial: &[Option<Pose>], frames: &[Option<ManhattanFrame>], sigma| {
            held_structure_priors(&refined, initial, frames, sigma, 12.0)
                .iter()
                .all(Option::is_none)
        };
        assert!(none(&initial, &frames, None));
        let mut no_first = frames.clone();
        no_first[0] = None;
        assert!(none(&initial, &no_first, Some(0.01)));
        let mut unplaced = initial.clone();
        unplaced[2] = None;
        assert!(none(&unplaced, &frames, Some(0.01)));
    }

    /// Views 1 and 2 of a wall 3 m in front of view 0, each with 40 descriptor matches to
    /// view 0 of which 12 are right; view 1 placed at its true pose, view 2 at one 8° / 30 cm
    /// off. The support rule drops view 2's pose and keeps view 1's.
    #[test]
    fn a_pose_that_its_descriptor_matches_refute_is_dropped() {
        let k = Intrinsics {
            fx: 300.0,
            fy: 300.0,
            cx: 160.0,
            cy: 120.0,
            width: 320,
            height: 240,
        };
        let turn = |yaw_deg: f64, x: f64| {
            Pose::from_parts(
                Translation3::new(x, 0.0, 0.0),
                UnitQuaternion::from_euler_angles(0.0, yaw_deg.to_radians(), 0.0),
            )
        };
        let truth = [Pose::identity(), turn(5.0, 0.3), turn(-6.0, -0.4)];
        let depth = DepthMap::filled(320, 240, 3.0);
        let rgb = RgbImage::filled(320, 240, [128, 128, 128]);
        let views: Vec<ViewImage<'_>> = (0..3)
            .map(|_| ViewImage {
                rgb: &rgb,
                intrinsics: k,
                depth: &depth,
                labels: None,
            })
            .collect();
        // View 0's keypoints on a grid; the others' where those points truly land.
        let first: Vec<[f64; 2]> = (0..40)
            .map(|q| [60.0 + 25.0 * (q % 8) as f64, 50.0 + 35.0 * (q / 8) as f64])
            .collect();
        let seen_from = |v: usize| -> Vec<[f64; 2]> {
            first
                .iter()
                .map(|&px| {
                    let x = truth[v].inverse() * ray_point(&k, px, 3.0);
                    project(&k, &x).expect("in front")
                })
                .collect()
        };
        // 12 right matches, 28 to another keypoint 9 grid cells on.
        let matches: Vec<(usize, usize)> = (0..40)
            .map(|q| (q, if q < 12 { q } else { (q + 9) % 40 }))
            .collect();
        let placed = |pose: Pose| FeaturePlacement {
            pose: Some(pose),
            by_structure: true,
            room_frame: None,
            correction: DepthCorrection::IDENTITY,
            parent: Some(0),
            parent_inliers: 20,
            observations: 0,
            median_reprojection_px: None,
            keypoints: 40,
            pose_covariance: None,
            unsupported: None,
        };
        let mut placement = Placement {
            views: vec![
                placed(truth[0]),
                placed(truth[1]),
                placed(truth[2] * turn(8.0, 0.3)),
            ],
            pairs: Vec::new(),
            matches: [1, 2]
                .map(|j| PairMatches {
                    i: 0,
                    j,
                    matches: matches.clone(),
                })
                .to_vec(),
            keypoints: vec![first.clone(), seen_from(1), seen_from(2)],
            frames: vec![None; 3],
            support_threshold_px: 3.0,
            tracks: Vec::new(),
            track_depths: Vec::new(),
            intrinsics: vec![k; 3],
            depth_sigma: 1.0,
            seconds_features: 0.0,
            seconds_geometry: 0.0,
        };
        let poses = placement.poses();
        let (right, total) = placement.match_support(&views, &poses, 1, &truth[1]);
        assert_eq!((right, total), (12, 40));
        let (wrong, _) = placement.match_support(&views, &poses, 2, &poses[2].unwrap());
        assert!(wrong < 3, "{wrong} of 40 agree with the wrong pose");
        placement.drop_unsupported(&views, &SupportRule::default());
        assert!(placement.views[1].pose.is_some() && placement.views[1].unsupported.is_none());
        let dropped = &placement.views[2];
        assert!(dropped.pose.is_none() && !dropped.by_structure);
        let why = dropped.unsupported.as_deref().unwrap();
        assert!(
            why.contains(&format!(
                "{wrong} of its 40 descriptor matches agree (need 3)"
            )),
            "{why}"
        );
        // The count alone (2 agreeing, no share) would not have told.
        let count_only = SupportRule {
            min_fraction: 0.0,
            ..SupportRule::default()
        };
        assert_eq!(count_only.required(40), 2);
        assert_eq!(SupportRule::default().required(40), 3);
    }

    #[test]
    fn the_support_rule_needs_a_share_of_the_matches() {
        let rule = SupportRule::default();
        // The wrong poses of the generated wide rooms (`SupportRule`'s doc) ...
        for (agreeing, total) in [(2, 78), (4, 86), (3, 95), (6, 103)] {
            assert!(!rule.holds(agreeing, total), "{agreeing} of {total}");
        }
        // ... and right ones.
        for (agreeing, total) in [(7, 100), (10, 86), (3, 22), (4, 26), (5, 31), (22, 167)] {
            assert!(rule.holds(agreeing, total), "{agreeing} of {total}");
        }
        // Few matches: the count rules; fewer than 10 cannot judge.
        assert_eq!(rule.required(10), 2);
        assert!(rule.judges(10) && !rule.judges(9));
        assert_eq!(rule.required(200), 13);
    }

    fn guided(i: usize, j: usize) -> PairGeometry {
        let before = PairReport {
            pnp_inliers: 8,
            reason: Some("8 PnP inliers of 30 matches (need 20)".into()),
            ..PairReport::new(i, j, 30)
        };
        let report = PairReport {
            pnp_inliers: 25,
            accepted: true,
            from_guided: true,
            guided_runner_up: Some(5),
            reason: None,
            j_from_i: Some(Pose::identity()),
            ..before.clone()
        };
        PairGeometry {
            report,
            j_from_i: Some(Pose::identity()),
            verified: vec![(0, 0); 25],
            epipolar: None,
            pnp_poses: None,
            before_guided: Some(Box::new(before)),
        }
    }

    #[test]
    fn the_manhattan_prior_is_the_candidate_nearest_the_tree_pose_within_the_gate() {
        use crate::manhattan::testing::frame;
        use nalgebra::{Rotation3, UnitQuaternion, Vector3};
        // The first photo's room frame is its camera's; the view's camera is turned 30° about
        // gravity and tilted 10° down, so T_first_from_view's rotation is the inverse of that.
        let camera_from_room = Rotation3::from_axis_angle(&Vector3::x_axis(), 10f64.to_radians())
            * Rotation3::from_axis_angle(&Vector3::y_axis(), 30f64.to_radians());
        let (view, first) = (frame(camera_from_room), frame(Rotation3::identity()));
        let truth = UnitQuaternion::from_rotation_matrix(&camera_from_room.inverse());
        let off = |deg: f64, base: UnitQuaternion<f64>| {
            let tilt = UnitQuaternion::from_axis_angle(
                &nalgebra::Unit::new_normalize(Vector3::new(1.0, 0.3, -0.2)),
                deg.to_radians(),
            );
            Pose::from_parts(Vector3::new(0.5, 0.0, 0.2).into(), tilt * base)
        };
        let gate = PlaceConfig::default().rotation_prior_gate_deg;
        // A tree pose 10° off (the wide rooms' case) is pulled towards the frames' rotation.
        let prior = manhattan_prior(&view, &first, &off(10.0, truth), 0.5, gate)
            .expect("10° is within the gate");
        assert!(prior.rotation.angle_to(&truth).to_degrees() < 1e-9);
        assert!((prior.sigma - 0.5f64.to_radians()).abs() < 1e-12);
        // Beyond the gate the frame or the pose is wrong: no prior.
        assert!(manhattan_prior(&view, &first, &off(gate + 2.0, truth), 0.5, gate).is_none());
        // Near another of the four candidates (a quarter turn about gravity), that one.
        let quarter =
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2);
        let other = quarter * truth;
        let prior = manhattan_prior(&view, &first, &off(4.0, other), 0.5, gate).expect("within");
        assert!(prior.rotation.angle_to(&other).to_degrees() < 1e-9);
    }

    #[test]
    fn a_guided_pair_off_the_feature_tree_is_dropped() {
        // Views 0 and 1 placed by feature pairs; 2 only over a structure pair; 3 not at all.
        let by_features = [Some(Pose::identity()), Some(Pose::identity()), None, None];
        let mut pairs = vec![guided(1, 3), guided(2, 3)];
        drop_unanchored_guided(&mut pairs, &by_features);
        assert!(pairs[0].report.accepted && pairs[0].j_from_i.is_some());
        let dropped = &pairs[1];
        assert!(!dropped.report.accepted && dropped.j_from_i.is_none());
        assert!(dropped.verified.is_empty() && !dropped.report.from_guided);
        assert!(
            dropped
                .report
                .reason
                .as_deref()
                .unwrap_or("")
                .contains("dropped")
        );
    }
}
