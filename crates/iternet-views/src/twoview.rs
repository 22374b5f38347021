//! Two-view geometry of one photo pair (DESIGN §6b): PnP from each view's predicted depth
//! (metric; its error is only the source view's depth error), the 5-point essential matrix
//! (rotation from pixels alone) as the check, and the homography for degeneracy — all RANSAC
//! estimators from `kornia-3d`. Every decision is recorded in a [`PairReport`].

use crate::features::Features;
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
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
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
    /// Homography inliers above this fraction of E's mark a planar / pure-rotation pair
    /// (COLMAP's rule), where E's rotation check is skipped.
    pub homography_ratio: f64,
    pub seed: u64,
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
            homography_ratio: 0.8,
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
    /// Why it was rejected, when it was.
    pub reason: Option<String>,
}

/// A pair's result: the report, `T_j_from_i` and the verified matches (keypoint indices).
#[derive(Debug, Clone)]
pub struct PairGeometry {
    pub report: PairReport,
    pub j_from_i: Option<Pose>,
    pub verified: Vec<(usize, usize)>,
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

/// One PnP direction: 3-D points from `src` view's depth at its keypoints, pixels of `dst`.
/// Returns `T_dst_from_src`, the inlier match indices.
fn pnp(
    matches: &[(usize, usize)],
    src: (&Features, &DepthMap, &Intrinsics),
    dst: (&Features, &Intrinsics),
    cfg: &TwoViewConfig,
    scale: f64,
) -> Option<(Pose, Vec<usize>)> {
    let mut world = Vec::new();
    let mut image = Vec::new();
    let mut index = Vec::new();
    for (m, &(a, b)) in matches.iter().enumerate() {
        let p = src.0.pixels[a];
        let Some(z) = sample_depth(src.1, p) else {
            continue;
        };
        let x = src.2.backproject(p[0], p[1], z);
        world.push(Vec3AF32::new(x[0] as f32, x[1] as f32, x[2] as f32));
        let q = dst.0.pixels[b];
        image.push(Vec2F32::new(q[0] as f32, q[1] as f32));
        index.push(m);
    }
    if world.len() < 6 {
        return None;
    }
    let k = k_f32(dst.1);
    let params = PnpRansacParams {
        max_iterations: cfg.pnp_iterations,
        reproj_threshold_px: (cfg.pnp_threshold_px * scale) as f32,
        confidence: 0.9999,
        random_seed: Some(cfg.seed),
        refine: true,
        sprt: None,
    };
    let res = solve_pnp_ransac(&world, &image, &k, None, PnPMethod::AP3PDefault, &params).ok()?;
    let (wi, ii): (Vec<Vec3AF32>, Vec<Vec2F32>) =
        res.inliers.iter().map(|&q| (world[q], image[q])).unzip();
    let lm = LMRefineParams {
        robust: RobustKernelKind::Huber,
        robust_scale_sq: (2.0 * scale * scale) as f32,
        ..LMRefineParams::default()
    };
    let pose = refine_pose_lm(
        &wi,
        &ii,
        &k,
        &res.pose.rotation,
        &res.pose.translation,
        None,
        &lm,
    )
    .unwrap_or(res.pose);
    let r: [f32; 9] = pose.rotation.into();
    let t = pose.translation;
    let pose = pose_from_rt(r.map(|v| v as f64), [t.x as f64, t.y as f64, t.z as f64]);
    // Re-score the inliers under the refined pose.
    let thr = cfg.pnp_threshold_px * scale;
    let inliers = (0..world.len())
        .filter(|&q| {
            let x = pose
                * nalgebra::Point3::new(world[q].x as f64, world[q].y as f64, world[q].z as f64);
            dst.1
                .project([x.x, x.y, x.z])
                .is_some_and(|p| (p[0] - image[q].x as f64).hypot(p[1] - image[q].y as f64) < thr)
        })
        .map(|q| index[q])
        .collect();
    Some((pose, inliers))
}

/// Estimates and verifies the geometry of views `i` and `j` from their matches.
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
    let scale = ki.width.max(kj.width) as f64 / 640.0;
    let mut report = PairReport {
        i,
        j,
        matches: matches.len(),
        pnp_inliers: 0,
        pnp_from: i,
        essential_inliers: None,
        homography_inliers: None,
        rotation_disagreement_deg: None,
        degenerate: false,
        accepted: false,
        reason: None,
    };
    let reject = |mut report: PairReport, why: String| {
        report.reason = Some(why);
        PairGeometry {
            report,
            j_from_i: None,
            verified: Vec::new(),
        }
    };
    if matches.len() < cfg.min_inliers {
        let why = format!("{} matches (< {})", matches.len(), cfg.min_inliers);
        return reject(report, why);
    }
    let swapped: Vec<(usize, usize)> = matches.iter().map(|&(a, b)| (b, a)).collect();
    let forward = pnp(matches, (fi, di, ki), (fj, kj), cfg, scale);
    let backward = pnp(&swapped, (fj, dj, kj), (fi, ki), cfg, scale);
    let (j_from_i, inliers, from) = match (forward, backward) {
        (Some(f), Some(b)) if b.1.len() > f.1.len() => (b.0.inverse(), b.1, j),
        (Some(f), _) => (f.0, f.1, i),
        (None, Some(b)) => (b.0.inverse(), b.1, j),
        (None, None) => return reject(report, "PnP found no pose".into()),
    };
    report.pnp_inliers = inliers.len();
    report.pnp_from = from;

    // The essential matrix from pixels alone, and the homography for degeneracy.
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
    report.essential_inliers = essential.as_ref().map(|e| e.inlier_count);
    report.homography_inliers = homography.as_ref().map(|h| h.inlier_count);
    if let Some(e) = &essential {
        report.degenerate = homography
            .as_ref()
            .is_some_and(|h| h.inlier_count as f64 > cfg.homography_ratio * e.inlier_count as f64);
        if let Some(candidates) = decompose_essential(&e.model) {
            let disagreement = candidates
                .iter()
                .map(|(r, t)| {
                    let r: [f64; 9] = (*r).into();
                    let p = pose_from_rt(r, [t.x, t.y, t.z]);
                    p.rotation.angle_to(&j_from_i.rotation).to_degrees()
                })
                .fold(f64::MAX, f64::min);
            report.rotation_disagreement_deg = Some(disagreement);
        }
    }
    let needed = cfg
        .min_inliers
        .max((cfg.min_inlier_ratio * matches.len() as f64).ceil() as usize);
    if inliers.len() < needed {
        let why = format!(
            "{} PnP inliers of {} matches (need {needed})",
            inliers.len(),
            matches.len()
        );
        return reject(report, why);
    }
    if let (Some(d), false) = (report.rotation_disagreement_deg, report.degenerate)
        && d > cfg.max_rotation_disagreement_deg
        && report
            .essential_inliers
            .is_some_and(|n| n >= cfg.min_inliers)
    {
        let why = format!(
            "essential-matrix and PnP rotations disagree by {d:.1}° (> {}°)",
            cfg.max_rotation_disagreement_deg
        );
        return reject(report, why);
    }
    report.accepted = true;
    // Verified matches: PnP's inliers (adding the essential matrix's own inliers let in
    // matches along epipolar lines and placed fewer views: 4 vs 11 of 18 on generated rooms).
    let verified = inliers.iter().map(|&m| matches[m]).collect();
    PairGeometry {
        report,
        j_from_i: Some(j_from_i),
        verified,
    }
}
