//! Two-view geometry of one photo pair (DESIGN §6b): PnP from each view's predicted depth
//! (metric; its error is only the source view's depth error), the 5-point essential matrix
//! (rotation from pixels alone) as the check, and the homography for degeneracy — all RANSAC
//! estimators from `kornia-3d`. Every decision is recorded in a [`PairReport`].

use crate::features::Features;
use crate::guided::{GuidedConfig, guided_pose};
use crate::manhattan::{ManhattanFrame, StructureConfig, structure_pose};
use iternet_core::{DepthMap, Intrinsics, Pose, is_valid_depth};
use kornia_3d::pnp::{
    LMRefineParams, PnPMethod, RansacParams as PnpRansacParams, refine_pose_lm, solve_pnp_ransac,
};
use kornia_3d::pose::{
    RansacParams as TwoViewRansacParams, decompose_essential, ransac_essential_5pt,
    ransac_homography,
};
use kornia_3d::ransac::RobustKernelKind;
use kornia_algebra::{Mat3AF32, Mat3F64, Vec2F32, Vec2F64, Vec3AF32};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion};
use serde::Serialize;

/// Acceptance rules and RANSAC settings of a pair. Pixel thresholds are given for a 640 px
/// wide photo and scale with the width.
#[derive(Debug, Clone, PartialEq)]
pub struct TwoViewConfig {
    pub pnp_threshold_px: f64,
    pub essential_threshold_px: f64,
    pub homography_threshold_px: f64,
    pub pnp_iterations: usize,
    pub essential_iterations: usize,
    /// A pair needs at least this many PnP inliers ...
    pub min_inliers: usize,
    /// ... and this fraction of its matches.
    pub min_inlier_ratio: f64,
    /// The essential matrix's rotation and PnP's must agree within this (degrees) when E is
    /// well conditioned. 5: on the generated narrow rooms with predicted depth true pairs
    /// disagreed by up to ~7° (PnP bent by the depth's warp, E by a short baseline), and 10°
    /// placed one more of their 18 views within 5° / 10 cm — but on the wide rooms with exact
    /// depth it let in two pairs of 20–24 inliers whose PnP was 5–9° wrong (14 of 18 placed
    /// instead of 17): an unplaced view is better than a wrong one.
    pub max_rotation_disagreement_deg: f64,
    /// A pair whose PnP the essential matrix contradicts is given E's rotation and the
    /// translation from the depth ([`essential_pose`]) instead of being rejected, when that
    /// pose explains enough matches: PnP's rotation is the one a warped monocular depth bends.
    pub essential_fallback: bool,
    /// Homography inliers above this fraction of E's mark a planar / pure-rotation pair
    /// (COLMAP's rule), where E's rotation check is skipped.
    pub homography_ratio: f64,
    /// A pair that full PnP cannot verify is tried with its rotation from the two views'
    /// Manhattan frames ([`crate::manhattan::structure_pose`]) when both have one; `None`
    /// switches it off.
    pub structure: Option<StructureConfig>,
    /// A pair still unverified after that, with a view the others left unplaced, is tried by
    /// guided matching ([`crate::guided::guided_pose`]); `None` switches it off.
    pub guided: Option<GuidedConfig>,
    pub seed: u64,
}

impl TwoViewConfig {
    /// PnP inliers a pair of `matches` matches needs: [`Self::min_inliers`] and
    /// [`Self::min_inlier_ratio`] of them.
    pub fn needed_inliers(&self, matches: usize) -> usize {
        self.min_inliers
            .max((self.min_inlier_ratio * matches as f64).ceil() as usize)
    }
}

impl Default for TwoViewConfig {
    fn default() -> Self {
        TwoViewConfig {
            pnp_threshold_px: 6.0,
            essential_threshold_px: 2.0,
            homography_threshold_px: 4.0,
            pnp_iterations: 2000,
            essential_iterations: 2000,
            min_inliers: 20,
            min_inlier_ratio: 0.15,
            max_rotation_disagreement_deg: 5.0,
            essential_fallback: true,
            homography_ratio: 0.8,
            structure: Some(StructureConfig::default()),
            guided: Some(GuidedConfig::default()),
            seed: 0,
        }
    }
}

/// What the pair's geometry gave and why it was accepted or not.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairReport {
    pub i: usize,
    pub j: usize,
    pub matches: usize,
    /// Inliers of the kept PnP direction.
    pub pnp_inliers: usize,
    /// Which view's depth gave the kept PnP (`i` or `j`).
    pub pnp_from: usize,
    pub essential_inliers: Option<usize>,
    pub homography_inliers: Option<usize>,
    /// Angle between E's rotation and PnP's (degrees).
    pub rotation_disagreement_deg: Option<f64>,
    /// Planar or pure-rotation pair (homography explains the matches).
    pub degenerate: bool,
    pub accepted: bool,
    /// The pose's rotation came from the Manhattan frames (vanishing points), the pair having
    /// failed full PnP ([`crate::manhattan::structure_pose`]).
    pub from_structure: bool,
    /// The pose's rotation came from the essential matrix, PnP's having disagreed with it
    /// ([`TwoViewConfig::essential_fallback`]); then `rotation_disagreement_deg` is PnP's and
    /// `pnp_inliers` the matches the essential-matrix pose explains.
    pub from_essential: bool,
    /// Verified matches of the best other rotation candidate, when the structure path ran.
    pub structure_runner_up: Option<usize>,
    /// The pose came from guided matching ([`crate::guided::guided_pose`]); then
    /// `pnp_inliers` counts the guided matches it explains.
    pub from_guided: bool,
    /// Guided matches of the best other, different pose, when guided matching ran.
    pub guided_runner_up: Option<usize>,
    /// Why it was rejected, when it was.
    pub reason: Option<String>,
    /// The accepted `T_j_from_i`.
    pub j_from_i: Option<Pose>,
}

impl PairReport {
    /// The report of pair (`i`, `j`) with `matches` matches before any geometry: nothing
    /// verified, nothing accepted.
    pub fn new(i: usize, j: usize, matches: usize) -> Self {
        PairReport {
            i,
            j,
            matches,
            pnp_inliers: 0,
            pnp_from: i,
            essential_inliers: None,
            homography_inliers: None,
            rotation_disagreement_deg: None,
            degenerate: false,
            accepted: false,
            from_structure: false,
            from_essential: false,
            structure_runner_up: None,
            from_guided: false,
            guided_runner_up: None,
            reason: None,
            j_from_i: None,
        }
    }

    /// Appends `; note` to the reason the pair was refused, if it has one.
    fn append_reason(&mut self, note: &str) {
        if let Some(r) = &mut self.reason {
            r.push_str("; ");
            r.push_str(note);
        }
    }

    /// Records what the pair's epipolar check found.
    fn record_epipolar(&mut self, epipolar: &EpipolarCheck) {
        self.essential_inliers = epipolar.essential_inliers;
        self.homography_inliers = epipolar.homography_inliers;
        self.degenerate = epipolar.degenerate;
    }
}

/// A pair's result: the report, `T_j_from_i` and the verified matches (keypoint indices).
#[derive(Debug, Clone)]
pub struct PairGeometry {
    pub report: PairReport,
    pub j_from_i: Option<Pose>,
    pub verified: Vec<(usize, usize)>,
    /// The epipolar check, when the pair got that far (kept for [`add_structure`]).
    pub epipolar: Option<EpipolarCheck>,
    /// `T_j_from_i` of each PnP direction that found a pose, accepted or not (`None`: PnP did
    /// not run); [`add_guided`] grows them.
    pub pnp_poses: Option<Vec<Pose>>,
    /// The report as it was before [`add_guided`] accepted the pair (restored when the
    /// guided pose is dropped, [`PairGeometry::drop_guided`]).
    pub before_guided: Option<Box<PairReport>>,
}

impl PairGeometry {
    fn with_pnp_poses(mut self, poses: &[Option<Pose>]) -> Self {
        self.pnp_poses = Some(poses.iter().flatten().copied().collect());
        self
    }

    /// Undoes [`add_guided`]'s acceptance: the pair's report as before, with `why` added to
    /// its reason.
    pub fn drop_guided(&mut self, why: &str) {
        let Some(before) = self.before_guided.take() else {
            return;
        };
        self.report = *before;
        self.j_from_i = None;
        self.verified.clear();
        let reason = self.report.reason.get_or_insert_with(String::new);
        if !reason.is_empty() {
            reason.push_str("; ");
        }
        reason.push_str(why);
    }
}

/// Pixel thresholds are set for a 640 px wide photo; the factor for a pair.
pub(crate) fn width_scale(ki: &Intrinsics, kj: &Intrinsics) -> f64 {
    ki.width.max(kj.width) as f64 / 640.0
}

/// The predicted depth at a sub-pixel position: bilinear where the four neighbours are valid
/// and within 10 % of each other (no blending across a depth edge), else the nearest valid.
pub fn sample_depth(depth: &DepthMap, p: [f64; 2]) -> Option<f64> {
    let (w, h) = depth.size();
    if !(p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= (w - 1) as f64 && p[1] <= (h - 1) as f64) {
        return None;
    }
    let (u0, v0) = (p[0].floor() as usize, p[1].floor() as usize);
    let (u1, v1) = ((u0 + 1).min(w - 1), (v0 + 1).min(h - 1));
    let (fu, fv) = (p[0] - u0 as f64, p[1] - v0 as f64);
    let q = [
        *depth.get(u0, v0),
        *depth.get(u1, v0),
        *depth.get(u0, v1),
        *depth.get(u1, v1),
    ];
    if q.iter().all(|&d| is_valid_depth(d)) {
        let (lo, hi) = q
            .iter()
            .fold((f32::MAX, 0f32), |(a, b), &d| (a.min(d), b.max(d)));
        if hi < 1.1 * lo {
            let top = q[0] as f64 * (1.0 - fu) + q[1] as f64 * fu;
            let bottom = q[2] as f64 * (1.0 - fu) + q[3] as f64 * fu;
            return Some(top * (1.0 - fv) + bottom * fv);
        }
    }
    let d = *depth.get(p[0].round() as usize, p[1].round() as usize);
    is_valid_depth(d).then_some(d as f64)
}

fn k_f64(k: &Intrinsics) -> Mat3F64 {
    Mat3F64::from_cols_array(&[k.fx, 0.0, 0.0, 0.0, k.fy, 0.0, k.cx, k.cy, 1.0])
}

fn k_f32(k: &Intrinsics) -> Mat3AF32 {
    Mat3AF32::from_cols_array(&[
        k.fx as f32,
        0.0,
        0.0,
        0.0,
        k.fy as f32,
        0.0,
        k.cx as f32,
        k.cy as f32,
        1.0,
    ])
}

fn pose_from_rt(r: [f64; 9], t: [f64; 3]) -> Pose {
    // kornia matrices are column-major, like nalgebra's storage.
    let m = Matrix3::from_column_slice(&r);
    let rot = Rotation3::from_matrix(&m);
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// Matches of one PnP direction: 3-D points from the source view's depth at its keypoints,
/// pixels of the destination view, and the match each came from.
pub struct Correspondences {
    pub world: Vec<Vec3AF32>,
    pub image: Vec<Vec2F32>,
    pub index: Vec<usize>,
}

impl Correspondences {
    pub fn new(
        matches: &[(usize, usize)],
        src: (&Features, &DepthMap, &Intrinsics),
        dst: &Features,
    ) -> Self {
        let mut c = Correspondences {
            world: Vec::new(),
            image: Vec::new(),
            index: Vec::new(),
        };
        c.extend_from(matches, src, dst, &Pose::identity(), |m| m);
        c
    }

    /// Appends the correspondences of `matches` (source keypoint, destination keypoint) whose
    /// source pixel has a depth, the source's 3-D points moved by `world_from_src`; each is
    /// indexed `index(m)` for its match `m`.
    pub fn extend_from(
        &mut self,
        matches: &[(usize, usize)],
        src: (&Features, &DepthMap, &Intrinsics),
        dst: &Features,
        world_from_src: &Pose,
        mut index: impl FnMut(usize) -> usize,
    ) {
        for (m, &(a, b)) in matches.iter().enumerate() {
            let p = src.0.pixels[a];
            let Some(z) = sample_depth(src.1, p) else {
                continue;
            };
            let x = world_from_src * Point3::from(src.2.backproject(p[0], p[1], z));
            self.world
                .push(Vec3AF32::new(x.x as f32, x.y as f32, x.z as f32));
            let q = dst.pixels[b];
            self.image.push(Vec2F32::new(q[0] as f32, q[1] as f32));
            self.index.push(index(m));
        }
    }

    pub fn len(&self) -> usize {
        self.world.len()
    }

    pub fn is_empty(&self) -> bool {
        self.world.is_empty()
    }

    /// Correspondence indices that `pose` (`T_dst_from_src`) reprojects within `threshold`.
    pub fn inliers(&self, k: &Intrinsics, pose: &Pose, threshold: f64) -> Vec<usize> {
        (0..self.len())
            .filter(|&q| {
                let w = self.world[q];
                let x = pose * nalgebra::Point3::new(w.x as f64, w.y as f64, w.z as f64);
                k.project([x.x, x.y, x.z]).is_some_and(|p| {
                    (p[0] - self.image[q].x as f64).hypot(p[1] - self.image[q].y as f64) < threshold
                })
            })
            .collect()
    }

    /// Levenberg–Marquardt (Huber, `kornia-3d`) of the full pose on the correspondences
    /// `subset`, from `pose`; the pose unchanged when LM fails.
    pub fn refine(&self, k: &Intrinsics, pose: &Pose, subset: &[usize], scale: f64) -> Pose {
        if subset.len() < 3 {
            return *pose;
        }
        let (wi, ii): (Vec<Vec3AF32>, Vec<Vec2F32>) = subset
            .iter()
            .map(|&q| (self.world[q], self.image[q]))
            .unzip();
        let r = pose.rotation.to_rotation_matrix();
        let m = r.matrix();
        let rot = Mat3AF32::from_cols_array(&[
            m[(0, 0)] as f32,
            m[(1, 0)] as f32,
            m[(2, 0)] as f32,
            m[(0, 1)] as f32,
            m[(1, 1)] as f32,
            m[(2, 1)] as f32,
            m[(0, 2)] as f32,
            m[(1, 2)] as f32,
            m[(2, 2)] as f32,
        ]);
        let t = pose.translation.vector;
        let lm = LMRefineParams {
            robust: RobustKernelKind::Huber,
            robust_scale_sq: (2.0 * scale * scale) as f32,
            ..LMRefineParams::default()
        };
        let tr = Vec3AF32::new(t.x as f32, t.y as f32, t.z as f32);
        match refine_pose_lm(&wi, &ii, &k_f32(k), &rot, &tr, None, &lm) {
            Ok(p) => {
                let r: [f32; 9] = p.rotation.into();
                let t = p.translation;
                pose_from_rt(r.map(|v| v as f64), [t.x as f64, t.y as f64, t.z as f64])
            }
            Err(_) => *pose,
        }
    }
}

/// One PnP direction: 3-D points from `src` view's depth at its keypoints, pixels of `dst`.
/// Returns `T_dst_from_src`, the inlier match indices.
fn pnp(
    matches: &[(usize, usize)],
    src: (&Features, &DepthMap, &Intrinsics),
    dst: (&Features, &Intrinsics),
    cfg: &TwoViewConfig,
    scale: f64,
) -> Option<(Pose, Vec<usize>)> {
    let c = Correspondences::new(matches, src, dst.0);
    if c.len() < 6 {
        return None;
    }
    let params = PnpRansacParams {
        max_iterations: cfg.pnp_iterations,
        reproj_threshold_px: (cfg.pnp_threshold_px * scale) as f32,
        confidence: 0.9999,
        random_seed: Some(cfg.seed),
        refine: true,
        sprt: None,
    };
    let res = solve_pnp_ransac(
        &c.world,
        &c.image,
        &k_f32(dst.1),
        None,
        PnPMethod::AP3PDefault,
        &params,
    )
    .ok()?;
    let r: [f32; 9] = res.pose.rotation.into();
    let t = res.pose.translation;
    let ransac_pose = pose_from_rt(r.map(|v| v as f64), [t.x as f64, t.y as f64, t.z as f64]);
    let pose = c.refine(dst.1, &ransac_pose, &res.inliers, scale);
    // Re-score the inliers under the refined pose.
    let inliers = c
        .inliers(dst.1, &pose, cfg.pnp_threshold_px * scale)
        .into_iter()
        .map(|q| c.index[q])
        .collect();
    Some((pose, inliers))
}

/// The pair's epipolar geometry from pixels alone: the 5-point essential matrix's rotations
/// and the homography (planar / pure-rotation degeneracy, COLMAP's rule).
#[derive(Debug, Clone)]
pub struct EpipolarCheck {
    pub essential_inliers: Option<usize>,
    pub homography_inliers: Option<usize>,
    pub degenerate: bool,
    rotations: Vec<UnitQuaternion<f64>>,
}

impl EpipolarCheck {
    pub fn new(
        matches: &[(usize, usize)],
        (fi, fj): (&Features, &Features),
        (ki, kj): (&Intrinsics, &Intrinsics),
        cfg: &TwoViewConfig,
    ) -> Self {
        let scale = width_scale(ki, kj);
        let x1: Vec<Vec2F64> = matches
            .iter()
            .map(|&(a, _)| Vec2F64::new(fi.pixels[a][0], fi.pixels[a][1]))
            .collect();
        let x2: Vec<Vec2F64> = matches
            .iter()
            .map(|&(_, b)| Vec2F64::new(fj.pixels[b][0], fj.pixels[b][1]))
            .collect();
        let e_params = TwoViewRansacParams {
            max_iterations: cfg.essential_iterations,
            threshold: cfg.essential_threshold_px * scale,
            min_inliers: 8,
            random_seed: Some(cfg.seed),
            refit: false,
        };
        let h_params = TwoViewRansacParams {
            max_iterations: 1000,
            threshold: cfg.homography_threshold_px * scale,
            min_inliers: 4,
            random_seed: Some(cfg.seed),
            refit: true,
        };
        let essential = ransac_essential_5pt(&x1, &x2, &k_f64(ki), &k_f64(kj), &e_params).ok();
        let homography = ransac_homography(&x1, &x2, &h_params).ok();
        let essential_inliers = essential.as_ref().map(|e| e.inlier_count);
        let homography_inliers = homography.as_ref().map(|h| h.inlier_count);
        let degenerate = match (essential_inliers, homography_inliers) {
            (Some(e), Some(h)) => h as f64 > cfg.homography_ratio * e as f64,
            _ => false,
        };
        let rotations = essential
            .and_then(|e| decompose_essential(&e.model))
            .map(|c| {
                c.iter()
                    .map(|(r, t)| {
                        let r: [f64; 9] = (*r).into();
                        pose_from_rt(r, [t.x, t.y, t.z]).rotation
                    })
                    .collect()
            })
            .unwrap_or_default();
        EpipolarCheck {
            essential_inliers,
            homography_inliers,
            degenerate,
            rotations,
        }
    }

    /// The essential matrix's rotation nearest `pose`'s.
    pub fn nearest_rotation(&self, pose: &Pose) -> Option<UnitQuaternion<f64>> {
        self.rotations
            .iter()
            .min_by(|a, b| {
                a.angle_to(&pose.rotation)
                    .total_cmp(&b.angle_to(&pose.rotation))
            })
            .copied()
    }

    /// `pose`'s disagreement with the essential matrix (degrees) when it exceeds `limit_deg`
    /// and E can judge: not degenerate, with at least `min_inliers` inliers.
    pub fn contradiction(&self, pose: &Pose, limit_deg: f64, min_inliers: usize) -> Option<f64> {
        let d = self.disagreement(pose)?;
        (d > limit_deg
            && !self.degenerate
            && self.essential_inliers.is_some_and(|n| n >= min_inliers))
        .then_some(d)
    }

    /// Angle (degrees) between `pose`'s rotation and the nearest of the essential matrix's.
    pub fn disagreement(&self, pose: &Pose) -> Option<f64> {
        self.rotations
            .iter()
            .map(|r| r.angle_to(&pose.rotation).to_degrees())
            .reduce(f64::min)
    }
}

/// Estimates and verifies the geometry of views `i` and `j` from their matches: full PnP from
/// either view's depth, checked by the essential matrix and the homography.
#[allow(clippy::too_many_arguments)]
pub fn two_view(
    (i, j): (usize, usize),
    fi: &Features,
    fj: &Features,
    ki: &Intrinsics,
    kj: &Intrinsics,
    di: &DepthMap,
    dj: &DepthMap,
    matches: &[(usize, usize)],
    cfg: &TwoViewConfig,
) -> PairGeometry {
    let mut epipolar = None;
    let mut g = feature_two_view((i, j), fi, fj, ki, kj, di, dj, matches, cfg, &mut epipolar);
    g.epipolar = epipolar;
    g
}

/// σ of the prior that holds an essential-matrix pose's rotation to E's while its translation
/// is refined: 1° let the refinement bend it back towards PnP's (2.3° off the truth against E's
/// 0.6° in the unit test below); 0.3°, 0.1° and 1° place the same views on the generated rooms.
const ESSENTIAL_ROTATION_SIGMA_DEG: f64 = 0.3;

/// The pose of a pair whose PnP the essential matrix contradicts, with E's rotation (the
/// candidate nearest PnP's) and the translation from the depth of the view PnP used
/// ([`crate::manhattan::known_rotation_translation`], refined with the rotation held to E's);
/// `None` unless it explains at least `needed` matches.
#[allow(clippy::too_many_arguments)]
fn essential_pose(
    matches: &[(usize, usize)],
    (fi, fj): (&Features, &Features),
    (ki, kj): (&Intrinsics, &Intrinsics),
    (di, dj): (&DepthMap, &DepthMap),
    from_i: bool,
    epipolar: &EpipolarCheck,
    pnp_j_from_i: &Pose,
    needed: usize,
    cfg: &TwoViewConfig,
    scale: f64,
) -> Option<(Pose, Vec<(usize, usize)>)> {
    let r_j_from_i = epipolar.nearest_rotation(pnp_j_from_i)?;
    let threshold = cfg.pnp_threshold_px * scale;
    // Correspondence q is match corr.index[q] in either direction.
    let (corr, k_dst, rotation) = if from_i {
        (
            Correspondences::new(matches, (fi, di, ki), fj),
            kj,
            r_j_from_i,
        )
    } else {
        let swapped: Vec<(usize, usize)> = matches.iter().map(|&(a, b)| (b, a)).collect();
        (
            Correspondences::new(&swapped, (fj, dj, kj), fi),
            ki,
            r_j_from_i.inverse(),
        )
    };
    let rot = rotation.to_rotation_matrix();
    let (mut pose, mut subset) = crate::manhattan::known_rotation_translation(
        &rot,
        &corr,
        k_dst,
        threshold,
        cfg.pnp_iterations,
        cfg.seed,
    )?;
    for _ in 0..2 {
        if subset.len() < 3 {
            return None;
        }
        pose = crate::manhattan::refine_with_rotation_prior(
            &corr,
            k_dst,
            &pose,
            &rot,
            &subset,
            ESSENTIAL_ROTATION_SIGMA_DEG.to_radians(),
            scale,
        );
        subset = corr.inliers(k_dst, &pose, threshold);
    }
    if subset.len() < needed {
        return None;
    }
    let verified = subset.iter().map(|&q| matches[corr.index[q]]).collect();
    Some((if from_i { pose } else { pose.inverse() }, verified))
}

/// Gives a pair that [`two_view`] left match-starved (too few PnP inliers) a second chance: the
/// structure path of [`crate::manhattan::structure_pose`] from the two views' Manhattan
/// frames, vetoed by a well-supported essential matrix. A pair that full PnP placed but the
/// essential matrix contradicted keeps its verdict (measured on the generated narrow rooms,
/// letting the structure path overrule those placed 1–2 fewer views of 54). Does nothing
/// unless `cfg.structure` is set.
#[allow(clippy::too_many_arguments)]
pub fn add_structure(
    g: &mut PairGeometry,
    (fi, fj): (&Features, &Features),
    (ki, kj): (&Intrinsics, &Intrinsics),
    (di, dj): (&DepthMap, &DepthMap),
    (mi, mj): (&ManhattanFrame, &ManhattanFrame),
    matches: &[(usize, usize)],
    cfg: &TwoViewConfig,
) {
    let Some(structure) = &cfg.structure else {
        return;
    };
    if g.report.accepted
        || matches.len() < structure.min_inliers
        || g.report.pnp_inliers >= cfg.needed_inliers(matches.len())
    {
        return;
    }
    let epipolar = g
        .epipolar
        .get_or_insert_with(|| EpipolarCheck::new(matches, (fi, fj), (ki, kj), cfg));
    let found = structure_pose(
        matches,
        (fi, fj),
        (ki, kj),
        (di, dj),
        (mi, mj),
        cfg.pnp_threshold_px * width_scale(ki, kj),
        structure,
    );
    // The essential matrix vetoes a rotation it contradicts when it is well supported.
    let veto = found.as_ref().and_then(|p| {
        epipolar.contradiction(
            &p.j_from_i,
            structure.max_essential_disagreement_deg,
            structure.min_inliers,
        )
    });
    g.report.record_epipolar(epipolar);
    match (found, veto) {
        (Some(_), Some(d)) => {
            g.report.append_reason(&format!(
                "the Manhattan candidate's rotation and the essential matrix's disagree by {d:.1}°"
            ));
        }
        (Some(p), None) => {
            g.report.rotation_disagreement_deg = epipolar.disagreement(&p.j_from_i);
            g.report.accepted = true;
            g.report.from_structure = true;
            g.report.structure_runner_up = Some(p.runner_up);
            g.report.pnp_inliers = p.inliers.len();
            g.report.pnp_from = if p.from_i { g.report.i } else { g.report.j };
            g.report.reason = None;
            g.report.j_from_i = Some(p.j_from_i);
            g.j_from_i = Some(p.j_from_i);
            g.verified = p.inliers.iter().map(|&m| matches[m]).collect();
        }
        (None, _) => {
            g.report
                .append_reason("no Manhattan rotation candidate verified");
        }
    }
}

/// Gives a pair that neither full PnP nor the structure path verified a last chance: guided
/// matching ([`crate::guided::guided_pose`]) from PnP's poses on the ratio-test matches and
/// from the Manhattan frames' rotation candidates. A pair that full PnP could place but the
/// essential matrix vetoed keeps its verdict (as in [`add_structure`]), and a guided pose that
/// a well-supported essential matrix (≥ [`TwoViewConfig::min_inliers`] inliers, not
/// degenerate) contradicts by more than [`GuidedConfig::max_essential_disagreement_deg`] is
/// refused. Does nothing unless `cfg.guided` is set.
#[allow(clippy::too_many_arguments)]
pub fn add_guided(
    g: &mut PairGeometry,
    (fi, fj): (&Features, &Features),
    (ki, kj): (&Intrinsics, &Intrinsics),
    (di, dj): (&DepthMap, &DepthMap),
    frames: Option<(&ManhattanFrame, &ManhattanFrame)>,
    matches: &[(usize, usize)],
    cfg: &TwoViewConfig,
) {
    let Some(guided) = &cfg.guided else {
        return;
    };
    if g.report.accepted || g.report.pnp_inliers >= cfg.needed_inliers(matches.len()) {
        return;
    }
    let scale = width_scale(ki, kj);
    let hypotheses: Vec<Pose> = g.pnp_poses.clone().unwrap_or_else(|| {
        // PnP did not run (too few matches for a pair): its poses on what there is.
        let swapped: Vec<(usize, usize)> = matches.iter().map(|&(a, b)| (b, a)).collect();
        [
            pnp(matches, (fi, di, ki), (fj, kj), cfg, scale).map(|p| p.0),
            pnp(&swapped, (fj, dj, kj), (fi, ki), cfg, scale).map(|p| p.0.inverse()),
        ]
        .into_iter()
        .flatten()
        .collect()
    });
    let threshold = cfg.pnp_threshold_px * scale;
    let found = guided_pose(
        (fi, fj),
        (ki, kj),
        (di, dj),
        frames,
        &hypotheses,
        threshold,
        guided,
    );
    let epipolar = g
        .epipolar
        .get_or_insert_with(|| EpipolarCheck::new(matches, (fi, fj), (ki, kj), cfg));
    g.report.record_epipolar(epipolar);
    let veto = found.as_ref().and_then(|p| {
        epipolar.contradiction(
            &p.best.j_from_i,
            guided.max_essential_disagreement_deg,
            cfg.min_inliers,
        )
    });
    match (found, veto) {
        (Some(_), Some(d)) => {
            g.report.append_reason(&format!(
                "the guided pose and the essential matrix disagree by {d:.1}°"
            ));
        }
        (Some(p), None) => {
            let best = p.best;
            g.before_guided = Some(Box::new(g.report.clone()));
            g.report.rotation_disagreement_deg = epipolar.disagreement(&best.j_from_i);
            g.report.accepted = true;
            g.report.from_structure = false;
            g.report.from_guided = true;
            g.report.guided_runner_up = Some(p.runner_up);
            g.report.pnp_inliers = best.verified.len();
            g.report.pnp_from = if best.from_i { g.report.i } else { g.report.j };
            g.report.reason = None;
            g.report.j_from_i = Some(best.j_from_i);
            g.j_from_i = Some(best.j_from_i);
            g.verified = best.verified;
        }
        (None, _) => {
            g.report.append_reason("guided matching verified no pose");
        }
    }
}

/// Full PnP from either view's depth, verified by the essential matrix and the homography
/// (computed into `epipolar` when the pair gets that far).
#[allow(clippy::too_many_arguments)]
fn feature_two_view(
    (i, j): (usize, usize),
    fi: &Features,
    fj: &Features,
    ki: &Intrinsics,
    kj: &Intrinsics,
    di: &DepthMap,
    dj: &DepthMap,
    matches: &[(usize, usize)],
    cfg: &TwoViewConfig,
    epipolar: &mut Option<EpipolarCheck>,
) -> PairGeometry {
    let scale = width_scale(ki, kj);
    let mut report = PairReport::new(i, j, matches.len());
    let reject = |mut report: PairReport, why: String| {
        report.reason = Some(why);
        PairGeometry {
            report,
            j_from_i: None,
            verified: Vec::new(),
            epipolar: None,
            pnp_poses: None,
            before_guided: None,
        }
    };
    if matches.len() < cfg.min_inliers {
        let why = format!("{} matches (< {})", matches.len(), cfg.min_inliers);
        return reject(report, why);
    }
    let swapped: Vec<(usize, usize)> = matches.iter().map(|&(a, b)| (b, a)).collect();
    let forward = pnp(matches, (fi, di, ki), (fj, kj), cfg, scale);
    let backward = pnp(&swapped, (fj, dj, kj), (fi, ki), cfg, scale);
    let pnp_poses = [
        forward.as_ref().map(|f| f.0),
        backward.as_ref().map(|b| b.0.inverse()),
    ];
    let reject = |report: PairReport, why: String| reject(report, why).with_pnp_poses(&pnp_poses);
    let (j_from_i, inliers, from) = match (forward, backward) {
        (Some(f), Some(b)) if b.1.len() > f.1.len() => (b.0.inverse(), b.1, j),
        (Some(f), _) => (f.0, f.1, i),
        (None, Some(b)) => (b.0.inverse(), b.1, j),
        (None, None) => return reject(report, "PnP found no pose".into()),
    };
    report.pnp_inliers = inliers.len();
    report.pnp_from = from;

    let epipolar =
        epipolar.get_or_insert_with(|| EpipolarCheck::new(matches, (fi, fj), (ki, kj), cfg));
    report.record_epipolar(epipolar);
    report.rotation_disagreement_deg = epipolar.disagreement(&j_from_i);
    let needed = cfg.needed_inliers(matches.len());
    if inliers.len() < needed {
        let why = format!(
            "{} PnP inliers of {} matches (need {needed})",
            inliers.len(),
            matches.len()
        );
        return reject(report, why);
    }
    // Verified matches: PnP's inliers (adding the essential matrix's own inliers let in
    // matches along epipolar lines and placed fewer views: 4 vs 11 of 18 on generated rooms).
    let mut accepted = (j_from_i, inliers.iter().map(|&m| matches[m]).collect());
    if let Some(d) = epipolar.contradiction(
        &j_from_i,
        cfg.max_rotation_disagreement_deg,
        cfg.min_inliers,
    ) {
        let fallback = cfg
            .essential_fallback
            .then(|| {
                essential_pose(
                    matches,
                    (fi, fj),
                    (ki, kj),
                    (di, dj),
                    from == i,
                    epipolar,
                    &j_from_i,
                    needed,
                    cfg,
                    scale,
                )
            })
            .flatten();
        let Some(essential) = fallback else {
            let why = format!(
                "essential-matrix and PnP rotations disagree by {d:.1}° (> {}°)",
                cfg.max_rotation_disagreement_deg
            );
            return reject(report, why);
        };
        report.from_essential = true;
        report.pnp_inliers = essential.1.len();
        accepted = essential;
    }
    let (pose, verified) = accepted;
    report.accepted = true;
    report.j_from_i = Some(pose);
    PairGeometry {
        report,
        j_from_i: Some(pose),
        verified,
        epipolar: None,
        pnp_poses: None,
        before_guided: None,
    }
    .with_pnp_poses(&pnp_poses)
}

/// The wide pair the tests of this module and of [`crate::guided`] are built on.
#[cfg(test)]
pub(crate) mod fixtures {
    use super::*;

    pub fn k() -> Intrinsics {
        Intrinsics {
            fx: 250.0,
            fy: 250.0,
            cx: 159.5,
            cy: 119.5,
            width: 320,
            height: 240,
        }
    }

    /// True depth of view i: about 2.4–4.5 m, far from planar (a plane makes E
    /// ill-conditioned).
    pub fn surface(u: f64, v: f64) -> f64 {
        3.2 + 0.6 * (u / 320.0) + 0.9 * (u / 45.0).sin() * (v / 38.0).cos()
    }

    /// `T_j_from_i` of the pair: 0.8 m and 25° apart.
    pub fn truth() -> Pose {
        Isometry3::from_parts(
            Translation3::new(0.8, -0.05, 0.15),
            UnitQuaternion::from_euler_angles(0.02, 0.44, -0.01),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::fixtures::{k, surface, truth};
    use super::*;
    use iternet_geometry::SplitMix64;
    use iternet_geometry::rigid::pose_error;

    /// A wide pair (0.8 m, 25° apart) of exact, lightly noisy pixels, with view i's depth
    /// warped by `tilt` (relative change from the top edge to the bottom) as monocular depth
    /// is; view j has no depth (only PnP from i is possible).
    fn pair(
        tilt: f64,
    ) -> (
        Features,
        Features,
        DepthMap,
        DepthMap,
        Vec<(usize, usize)>,
        Pose,
    ) {
        let truth = truth();
        let k = k();
        let mut depth = DepthMap::filled(320, 240, 0.0);
        for v in 0..240 {
            for u in 0..320 {
                let (x, y) = (u as f64, v as f64);
                *depth.get_mut(u, v) = (surface(x, y) * (1.0 + tilt * (y / 240.0 - 0.5))) as f32;
            }
        }
        let mut rng = SplitMix64::new(11);
        let (mut fi, mut fj) = (Vec::new(), Vec::new());
        while fi.len() < 80 {
            let (u, v) = (rng.unit() * 319.0, rng.unit() * 239.0);
            let x = k.backproject(u, v, surface(u, v));
            let y = truth * nalgebra::Point3::new(x[0], x[1], x[2]);
            let Some(p) = k.project([y.x, y.y, y.z]) else {
                continue;
            };
            if !(0.0..320.0).contains(&p[0]) || !(0.0..240.0).contains(&p[1]) {
                continue;
            }
            fi.push([u, v]);
            fj.push([
                p[0] + 0.3 * (rng.unit() - 0.5),
                p[1] + 0.3 * (rng.unit() - 0.5),
            ]);
        }
        let matches = (0..fi.len()).map(|m| (m, m)).collect();
        let features = |pixels| Features {
            pixels,
            descriptors: Vec::new(),
        };
        (
            features(fi),
            features(fj),
            depth,
            DepthMap::filled(320, 240, 0.0),
            matches,
            truth,
        )
    }

    #[test]
    fn a_pnp_bent_by_warped_depth_takes_the_essential_rotation() {
        let (fi, fj, di, dj, matches, truth) = pair(0.4);
        // Stricter than the default 5° so that this mildly warped pair trips the check.
        let on = TwoViewConfig {
            max_rotation_disagreement_deg: 1.5,
            ..TwoViewConfig::default()
        };
        let off = TwoViewConfig {
            essential_fallback: false,
            ..on.clone()
        };
        let g = two_view((0, 1), &fi, &fj, &k(), &k(), &di, &dj, &matches, &off);
        let disagreement = g.report.rotation_disagreement_deg.expect("E was estimated");
        assert!(!g.report.accepted, "{:?}", g.report);
        assert!(disagreement > 3.0, "{:?}", g.report);

        let g = two_view((0, 1), &fi, &fj, &k(), &k(), &di, &dj, &matches, &on);
        assert!(
            g.report.accepted && g.report.from_essential,
            "{:?}",
            g.report
        );
        let pose = g.j_from_i.expect("accepted");
        let (rot, _) = pose_error(&pose, &truth);
        // E's own rotation is 0.56° off here (pixel noise).
        assert!(
            rot < 1.0,
            "rotation {rot:.2}° off (PnP's was {disagreement:.1}°)"
        );
        // The direction is the essential matrix's, the length the depth's (scaled by its
        // warp, so only roughly).
        let (t, tt) = (pose.translation.vector, truth.translation.vector);
        assert!(t.angle(&tt).to_degrees() < 3.0, "{t} vs {tt}");
        assert!((t.norm() / tt.norm() - 1.0).abs() < 0.2, "{t} vs {tt}");
        assert!(g.verified.len() >= on.needed_inliers(matches.len()));
    }

    #[test]
    fn a_pair_on_exact_depth_keeps_its_pnp() {
        let (fi, fj, di, dj, matches, truth) = pair(0.0);
        let g = two_view(
            (0, 1),
            &fi,
            &fj,
            &k(),
            &k(),
            &di,
            &dj,
            &matches,
            &TwoViewConfig::default(),
        );
        assert!(
            g.report.accepted && !g.report.from_essential,
            "{:?}",
            g.report
        );
        let (rot, tr) = pose_error(&g.j_from_i.expect("accepted"), &truth);
        assert!(rot < 0.2 && tr < 0.01, "{rot:.3}° {tr:.4} m");
    }
}
