//! Rotation from room structure (DESIGN §6b, issue #10): indoor rooms are "Manhattan worlds" —
//! floor and ceiling perpendicular to gravity, walls along two perpendicular horizontal
//! directions. A view's Manhattan frame fixes its rotation in the room up to the four quarter
//! turns about gravity, so two views' relative rotation has four candidates
//! ([`relative_rotations`]) without a single image match.
//!
//! Where the frame comes from: [`manhattan_frame`] takes it from depth normals (gravity by the
//! HHA estimator, the wall direction by a histogram of horizontal normal angles modulo 90°) —
//! right on sensor depth, but a monocular prediction's normals are warped (2–11° off in gravity,
//! 4–45° in all on the generated wide rooms); so the pipeline takes it from the photo's
//! vanishing points ([`crate::lines`]) and uses [`depth_down`] only to tell which of them is
//! vertical.
//!
//! [`structure_pose`] then needs only the translation from the matches: two matches determine
//! it (PnP with the rotation fixed, [`known_rotation_translation`]), so a RANSAC over pairs of
//! matches finds it among the few correct matches of a wide-baseline pair, where full PnP's
//! three-point samples and a twenty-inlier rule do not.

use crate::features::Features;
use crate::twoview::Correspondences;
use iternet_core::{DepthMap, Intrinsics, LabelMap, Pose, is_valid_depth};
use iternet_geometry::SplitMix64;
use iternet_geometry::hha::{REFERENCE_GRAVITY_STAGES, estimate_gravity};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// A view's Manhattan frame in its camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ManhattanFrame {
    /// `R_camera_from_room`: columns = the wall direction, gravity ("down"), their cross
    /// product.
    pub rotation: Rotation3<f64>,
    /// How Manhattan the view looks: from depth normals, the fraction of horizontal normals
    /// within ±5° of the wall direction (modulo 90°; ~0.1 for random directions); from
    /// vanishing points, the fraction of line segments that one of the three directions
    /// explains.
    pub wall_support: f64,
    /// Normals (or line segments) that voted for the wall direction.
    pub wall_normals: usize,
}

/// Settings of [`manhattan_frame`].
#[derive(Debug, Clone, PartialEq)]
pub struct ManhattanConfig {
    /// Normals from neighbours this fraction of the image width apart (smooths the depth's
    /// pixel noise; walls are large).
    pub normal_step: f64,
    /// A normal within this angle (degrees) of horizontal votes for the wall direction.
    pub wall_tolerance_deg: f64,
    /// A frame needs at least this many wall votes and this support.
    pub min_wall_normals: usize,
    pub min_wall_support: f64,
}

impl Default for ManhattanConfig {
    fn default() -> Self {
        ManhattanConfig {
            normal_step: 1.0 / 64.0,
            wall_tolerance_deg: 10.0,
            min_wall_normals: 200,
            min_wall_support: 0.25,
        }
    }
}

/// NYU-40 labels of the room's shell (wall, floor, ceiling): the surfaces that are Manhattan
/// by construction, unlike furniture that may stand at any angle.
const SHELL: [u8; 3] = [1, 2, 22];

/// A normal of the depth map and the label at its pixel.
type LabelledNormal = (Vector3<f64>, Option<u8>);

/// Normals of the depth map on a grid (central differences `step` pixels apart; no normal
/// across a depth edge), oriented towards the camera, with the label at each.
fn depth_normals(
    depth: &DepthMap,
    k: &Intrinsics,
    labels: Option<&LabelMap>,
    step: usize,
) -> Vec<LabelledNormal> {
    let (w, h) = depth.size();
    let point = |u: usize, v: usize| -> Option<Vector3<f64>> {
        let d = *depth.get(u, v);
        is_valid_depth(d).then(|| Vector3::from(k.backproject(u as f64, v as f64, d as f64)))
    };
    let mut out = Vec::new();
    let stride = step.max(1);
    let mut v = step;
    while v + step < h {
        let mut u = step;
        while u + step < w {
            let c = point(u, v);
            let (l, r, t, b) = (
                point(u - step, v),
                point(u + step, v),
                point(u, v - step),
                point(u, v + step),
            );
            if let (Some(c), Some(l), Some(r), Some(t), Some(b)) = (c, l, r, t, b) {
                // No normal across a depth edge: the four neighbours within 10 % of the centre
                // depth per pixel of separation.
                let smooth = [l, r, t, b]
                    .iter()
                    .all(|p| (p.z - c.z).abs() < 0.1 * c.z * (step as f64 / 4.0).max(1.0));
                let n = (r - l).cross(&(b - t));
                if smooth && n.norm() > 0.0 {
                    let mut n = n.normalize();
                    if n.dot(&c) > 0.0 {
                        n = -n;
                    }
                    let label = labels.map(|m| *m.get(u, v)).filter(|&x| x != 0);
                    out.push((n, label));
                }
            }
            u += stride;
        }
        v += stride;
    }
    out
}

/// The depth's normals (with labels) and gravity ("down", camera frame) from them by the HHA
/// estimator; `None` when the depth has too few valid normals.
fn normals_and_down(
    depth: &DepthMap,
    k: &Intrinsics,
    labels: Option<&LabelMap>,
    cfg: &ManhattanConfig,
) -> Option<(Vec<LabelledNormal>, Vector3<f64>)> {
    let step = ((k.width as f64 * cfg.normal_step).round() as usize).max(1);
    let normals = depth_normals(depth, k, labels, step);
    if normals.len() < cfg.min_wall_normals {
        return None;
    }
    let all: Vec<Vector3<f64>> = normals.iter().map(|(n, _)| *n).collect();
    let down = estimate_gravity(&all, &REFERENCE_GRAVITY_STAGES).normalize();
    Some((normals, down))
}

/// Gravity ("down", camera frame) from the depth's normals by the HHA estimator; `None` when
/// the depth has too few valid normals. Rough on predicted depth (2–11° on the generated wide
/// rooms), enough to tell which vanishing direction is vertical ([`crate::lines`]).
pub fn depth_down(depth: &DepthMap, k: &Intrinsics, cfg: &ManhattanConfig) -> Option<Vector3<f64>> {
    normals_and_down(depth, k, None, cfg).map(|(_, down)| down)
}

/// The Manhattan frame of one view from its (predicted) depth and labels; `None` when the
/// view shows too little wall-like structure.
pub fn manhattan_frame(
    depth: &DepthMap,
    k: &Intrinsics,
    labels: Option<&LabelMap>,
    cfg: &ManhattanConfig,
) -> Option<ManhattanFrame> {
    let (normals, down) = normals_and_down(depth, k, labels, cfg)?;
    // Horizontal basis: the camera's x axis made horizontal, and down × it.
    let x = Vector3::x();
    let e1 = (x - down * down.dot(&x)).try_normalize(1e-9)?;
    let e2 = down.cross(&e1);
    // Shell surfaces when labels say where they are (furniture may be turned), else all.
    let has_shell = normals
        .iter()
        .filter(|(_, l)| l.is_some_and(|l| SHELL.contains(&l)))
        .count()
        >= cfg.min_wall_normals;
    let sin_tol = cfg.wall_tolerance_deg.to_radians().sin();
    let mut histogram = [0.0f64; 360];
    let mut votes = 0usize;
    let mut angles = Vec::new();
    for (n, l) in &normals {
        if has_shell && !l.is_some_and(|l| SHELL.contains(&l)) {
            continue;
        }
        if n.dot(&down).abs() > sin_tol {
            continue;
        }
        // 4θ folds the four wall directions onto one; one bin per degree of 4θ.
        let theta = n.dot(&e2).atan2(n.dot(&e1));
        let a = (4.0 * theta).rem_euclid(std::f64::consts::TAU);
        histogram[(a.to_degrees() as usize).min(359)] += 1.0;
        angles.push(a);
        votes += 1;
    }
    if votes < cfg.min_wall_normals {
        return None;
    }
    // The peak of the histogram smoothed over ±8 bins (±2° of θ), refined by the circular mean
    // of the votes within ±20° of 4θ (±5° of θ).
    let smoothed = |b: usize| -> f64 { (0..17).map(|o| histogram[(b + 360 + o - 8) % 360]).sum() };
    let peak = (0..360)
        .max_by(|&a, &b| smoothed(a).total_cmp(&smoothed(b)))
        .expect("bins") as f64
        + 0.5;
    let peak = peak.to_radians();
    let window = 20f64.to_radians();
    let (mut s, mut c, mut inside) = (0.0, 0.0, 0usize);
    for &a in &angles {
        let d = (a - peak + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        if d.abs() < window {
            s += a.sin();
            c += a.cos();
            inside += 1;
        }
    }
    let wall_support = inside as f64 / votes as f64;
    if wall_support < cfg.min_wall_support {
        return None;
    }
    let theta = s.atan2(c) / 4.0;
    let wall = e1 * theta.cos() + e2 * theta.sin();
    let third = wall.cross(&down);
    let m = Matrix3::from_columns(&[wall, down, third]);
    Some(ManhattanFrame {
        rotation: Rotation3::from_matrix_unchecked(m),
        wall_support,
        wall_normals: votes,
    })
}

/// The four candidates for `R_j_from_i` that two Manhattan frames allow (a quarter turn about
/// gravity each), the smallest rotation first.
pub fn relative_rotations(i: &ManhattanFrame, j: &ManhattanFrame) -> Vec<Rotation3<f64>> {
    let mut out: Vec<Rotation3<f64>> = (0..4)
        .map(|q| {
            let turn = Rotation3::from_axis_angle(
                &Vector3::y_axis(),
                q as f64 * std::f64::consts::FRAC_PI_2,
            );
            j.rotation * turn * i.rotation.inverse()
        })
        .collect();
    // Angles by quaternion: `Rotation3::angle` takes acos of a trace that rounding can push
    // past 1 (NaN for a rotation next to the identity).
    out.sort_by(|a, b| rotation_angle(a).total_cmp(&rotation_angle(b)));
    out
}

/// Of the candidates for `T_first_from_view`'s rotation that the view's frame and the first
/// photo's allow ([`relative_rotations`]), the one nearest `rotation`.
pub fn nearest_relative_rotation(
    view: &ManhattanFrame,
    first: &ManhattanFrame,
    rotation: &UnitQuaternion<f64>,
) -> Option<UnitQuaternion<f64>> {
    relative_rotations(view, first)
        .into_iter()
        .map(|r| UnitQuaternion::from_rotation_matrix(&r))
        .min_by(|a, b| a.angle_to(rotation).total_cmp(&b.angle_to(rotation)))
}

/// [`nearest_relative_rotation`] and the angle (degrees) from `rotation` to it: how far a pose
/// lies from what the two frames allow.
pub fn frame_gap(
    view: &ManhattanFrame,
    first: &ManhattanFrame,
    rotation: &UnitQuaternion<f64>,
) -> Option<(UnitQuaternion<f64>, f64)> {
    let nearest = nearest_relative_rotation(view, first, rotation)?;
    Some((nearest, nearest.angle_to(rotation).to_degrees()))
}

/// The angle of a rotation (radians), robust next to the identity.
pub fn rotation_angle(r: &Rotation3<f64>) -> f64 {
    UnitQuaternion::from_rotation_matrix(r).angle()
}

/// Settings of [`structure_pose`].
#[derive(Debug, Clone, PartialEq)]
pub struct StructureConfig {
    /// The translation search admits matches within this angle of the candidate rotation's
    /// prediction (degrees; the frames' error), before the full pose is refined.
    pub loose_deg: f64,
    /// After refinement: at least this many matches within the PnP gate ... (7, round 21;
    /// 8 before: at 7 two more RW2 pairs are verified, 0.6° / 6 cm and 0.7° / 7 cm off, and
    /// nothing else changes on RN / RN2 / RW / RW2 with `place_views STRUCT_MIN=…`; 6 the
    /// same; every pose must then pass [`crate::place::SupportRule`] as well)
    pub min_inliers: usize,
    /// ... this many times the best other rotation candidate's ...
    pub margin: f64,
    /// ... and a rotation within this angle (degrees) of the candidate.
    pub max_rotation_change_deg: f64,
    /// The refinement's prior on the rotation: the candidate, with this σ (degrees). 0.5°, as
    /// the joint refinement's prior: on the generated wide rooms the frames' candidates lie
    /// 0.2–2° from the truth while a structure pair's 8–20 matches on predicted depth bent
    /// the rotation at σ = 2° (`place_views STRUCT_SIGMA=…`, round 20: RW 9 → 10 of 18,
    /// median 1.24° / 9.3 cm → 1.21° / 8.0 cm; RW2 16 of 36 at both, median 2.25° / 13.6 cm →
    /// 1.49° / 12.2 cm; 0.25° and 1° no better).
    pub rotation_sigma_deg: f64,
    /// The essential matrix, when it has at least `min_inliers` inliers and the pair is not
    /// degenerate, vetoes a pose whose rotation it contradicts by more than this (degrees).
    /// 6° (round 22; 8° before), since the frames come within 2° of the truth on 71 of the 72
    /// wide views of RW / RW2 (`manhattan_probe`; 60 of 72 before the border and refinement
    /// fixes of [`crate::lines`]): a frame 11.6° off then no longer passes as a structure
    /// pose 11° / 54 cm off. `place_views STRUCT_EDIS=…` on RW / RW2, views within 5° / 10 cm:
    /// 8° 13 / 20, 7° 13 / 20, **6° 12 / 24**, 5° 11 / 24, 4° 11 / 23; one view more than 10°
    /// off at 7–8°, none at ≤ 6°; RN / RN2 unchanged.
    pub max_essential_disagreement_deg: f64,
    pub iterations: usize,
    pub seed: u64,
}

impl Default for StructureConfig {
    fn default() -> Self {
        StructureConfig {
            loose_deg: 3.5,
            min_inliers: 7,
            margin: 1.5,
            max_rotation_change_deg: 5.0,
            rotation_sigma_deg: 0.5,
            max_essential_disagreement_deg: 6.0,
            iterations: 500,
            seed: 0,
        }
    }
}

/// The pose of a pair from its Manhattan frames and its matches ([`structure_pose`]).
#[derive(Debug, Clone, PartialEq)]
pub struct StructurePose {
    pub j_from_i: Pose,
    /// Verified matches (indices into the pair's matches).
    pub inliers: Vec<usize>,
    /// Verified matches of the best other rotation candidate.
    pub runner_up: usize,
    /// Angle between the refined rotation and its candidate (degrees).
    pub rotation_change_deg: f64,
    /// Which view's depth gave the kept direction.
    pub from_i: bool,
}

/// `T_j_from_i` of a pair whose full PnP failed (wide baseline: too few correct matches for
/// three-point samples), from its two Manhattan frames: for each of the four candidate
/// rotations and both directions, the translation by [`known_rotation_translation`] under a
/// loose gate, then the full pose refined (Levenberg–Marquardt) on those matches and
/// re-scored under the PnP gate `threshold_px`. The best candidate is kept when its verified
/// matches reach [`StructureConfig::min_inliers`], beat every other candidate by the margin
/// and its rotation stayed near the candidate; `None` otherwise.
#[allow(clippy::too_many_arguments)]
pub fn structure_pose(
    matches: &[(usize, usize)],
    (fi, fj): (&Features, &Features),
    (ki, kj): (&Intrinsics, &Intrinsics),
    (di, dj): (&DepthMap, &DepthMap),
    (mi, mj): (&ManhattanFrame, &ManhattanFrame),
    threshold_px: f64,
    cfg: &StructureConfig,
) -> Option<StructurePose> {
    let swapped: Vec<(usize, usize)> = matches.iter().map(|&(a, b)| (b, a)).collect();
    let forward = Correspondences::new(matches, (fi, di, ki), fj);
    let backward = Correspondences::new(&swapped, (fj, dj, kj), fi);
    let scale = crate::twoview::width_scale(ki, kj);
    // Per rotation candidate, its better direction (`runner_up` is filled in at the end).
    let mut results: Vec<Option<StructurePose>> = Vec::new();
    for r in relative_rotations(mi, mj) {
        let mut best: Option<StructurePose> = None;
        for (corr, k_dst, rotation, from_i) in
            [(&forward, kj, r, true), (&backward, ki, r.inverse(), false)]
        {
            let Some((pose, inliers, change)) =
                fit_under_rotation(corr, k_dst, &rotation, threshold_px, scale, cfg)
            else {
                continue;
            };
            if best
                .as_ref()
                .is_none_or(|b| inliers.len() > b.inliers.len())
            {
                best = Some(StructurePose {
                    j_from_i: if from_i { pose } else { pose.inverse() },
                    inliers,
                    runner_up: 0,
                    rotation_change_deg: change,
                    from_i,
                });
            }
        }
        results.push(best);
    }
    let count = |p: &Option<StructurePose>| p.as_ref().map_or(0, |p| p.inliers.len());
    results.sort_by_key(|p| std::cmp::Reverse(count(p)));
    let runner_up = results.get(1).map_or(0, count);
    let mut best = results.into_iter().next().flatten()?;
    best.runner_up = runner_up;
    let n = best.inliers.len();
    (n >= cfg.min_inliers && n as f64 >= cfg.margin * runner_up as f64).then_some(best)
}

/// `T_dst_from_src` with its rotation near `rotation` (a frames' candidate): the translation
/// by [`known_rotation_translation`] under a loose gate, then the full pose refined under the
/// rotation prior while the gate shrinks to `threshold_px`. The pose, its inliers (as
/// `corr.index`) and the rotation's change from the candidate (degrees); `None` when fewer
/// than 4 correspondences agree or the rotation moved more than `cfg.max_rotation_change_deg`.
fn fit_under_rotation(
    corr: &Correspondences,
    k_dst: &Intrinsics,
    rotation: &Rotation3<f64>,
    threshold_px: f64,
    scale: f64,
    cfg: &StructureConfig,
) -> Option<(Pose, Vec<usize>, f64)> {
    let loose = k_dst.fx.min(k_dst.fy) * cfg.loose_deg.to_radians().tan();
    let (mut pose, mut subset) =
        known_rotation_translation(rotation, corr, k_dst, loose, cfg.iterations, cfg.seed)?;
    if subset.len() < 4 {
        return None;
    }
    // Refine on the matches within a gate that shrinks from the loose one to the PnP gate, so
    // the outliers a loose gate admits let go as the pose sharpens.
    let sigma = cfg.rotation_sigma_deg.to_radians();
    for gate in [loose / 2.0, loose / 4.0, threshold_px, threshold_px] {
        if subset.len() < 3 {
            break;
        }
        pose = refine_with_rotation_prior(corr, k_dst, &pose, rotation, &subset, sigma, scale);
        subset = corr.inliers(k_dst, &pose, gate.max(threshold_px));
    }
    let change = UnitQuaternion::from_rotation_matrix(rotation)
        .angle_to(&pose.rotation)
        .to_degrees();
    if change > cfg.max_rotation_change_deg {
        return None;
    }
    Some((
        pose,
        subset.iter().map(|&q| corr.index[q]).collect(),
        change,
    ))
}

/// `T_view_from_first` of a view that no pair places, from its matches to every placed view
/// at once (`corr`: 3-D points in the first camera's frame from the placed views' depth and
/// poses, the view's pixels), under the rotation candidates its frame and the first photo's
/// allow (`candidates`, `R_view_from_first`), with [`structure_pose`]'s rules: the best
/// candidate's inliers (as `corr.index`) at least `cfg.min_inliers` and `cfg.margin` times
/// the runner-up's. Its pose, inliers and the runner-up's count.
pub fn pooled_structure_pose(
    corr: &Correspondences,
    k_view: &Intrinsics,
    candidates: &[Rotation3<f64>],
    threshold_px: f64,
    cfg: &StructureConfig,
) -> Option<(Pose, Vec<usize>, usize)> {
    let scale = crate::twoview::width_scale(k_view, k_view);
    let mut found: Vec<(Pose, Vec<usize>)> = candidates
        .iter()
        .filter_map(|r| fit_under_rotation(corr, k_view, r, threshold_px, scale, cfg))
        .map(|(pose, inliers, _)| (pose, inliers))
        .collect();
    found.sort_by_key(|(_, inliers)| std::cmp::Reverse(inliers.len()));
    let runner_up = found.get(1).map_or(0, |(_, i)| i.len());
    let (pose, inliers) = found.into_iter().next()?;
    let n = inliers.len();
    (n >= cfg.min_inliers && n as f64 >= cfg.margin * runner_up as f64)
        .then_some((pose, inliers, runner_up))
}

/// Levenberg–Marquardt on the full pose `T_dst_from_src` over the correspondences `subset`:
/// reprojection residuals (pixels, Huber at 2 px scaled with the width) and a prior pulling the
/// rotation towards `candidate` with σ `sigma` (radians) — the frames fix the rotation
/// roughly, the few matches of a wide pair fix the rest; without the prior a handful of matches
/// with monocular depth slides the rotation (5–45° on the generated wide rooms).
pub fn refine_with_rotation_prior(
    corr: &Correspondences,
    k: &Intrinsics,
    pose: &Pose,
    candidate: &Rotation3<f64>,
    subset: &[usize],
    sigma: f64,
    scale: f64,
) -> Pose {
    let huber = 2.0 * scale;
    let points: Vec<(Vector3<f64>, [f64; 2])> = subset
        .iter()
        .map(|&q| {
            let w = corr.world[q];
            (
                Vector3::new(w.x as f64, w.y as f64, w.z as f64),
                [corr.image[q].x as f64, corr.image[q].y as f64],
            )
        })
        .collect();
    let apply = |pose: &Pose, d: &[f64; 6]| -> Pose {
        let dr = UnitQuaternion::from_scaled_axis(Vector3::new(d[0], d[1], d[2]));
        Isometry3::from_parts(
            Translation3::from(pose.translation.vector + Vector3::new(d[3], d[4], d[5])),
            dr * pose.rotation,
        )
    };
    let residuals = |pose: &Pose| -> Vec<f64> {
        let mut r = Vec::with_capacity(2 * points.len() + 3);
        for (x, px) in &points {
            let p = pose.rotation * x + pose.translation.vector;
            if p.z <= 1e-6 {
                r.extend([100.0, 100.0]);
                continue;
            }
            r.push(k.fx * p.x / p.z + k.cx - px[0]);
            r.push(k.fy * p.y / p.z + k.cy - px[1]);
        }
        let dev = (candidate.inverse() * pose.rotation.to_rotation_matrix()).scaled_axis();
        r.extend((dev / sigma).iter().copied());
        r
    };
    // Huber-weighted cost of a residual vector.
    let cost = |r: &[f64]| -> f64 {
        let n = points.len();
        let mut c: f64 = r[2 * n..].iter().map(|v| v * v).sum();
        for p in 0..n {
            let e = r[2 * p].hypot(r[2 * p + 1]);
            c += if e <= huber {
                e * e
            } else {
                huber * (2.0 * e - huber)
            };
        }
        c
    };
    // Levenberg–Marquardt with a numeric Jacobian (six unknowns, a few dozen residuals).
    let mut current = *pose;
    let mut r0 = residuals(&current);
    let mut c0 = cost(&r0);
    let mut lambda = 1e-3;
    for _ in 0..30 {
        let weights: Vec<f64> = (0..r0.len())
            .map(|i| {
                if i >= 2 * points.len() {
                    return 1.0;
                }
                let p = i / 2;
                let e = r0[2 * p].hypot(r0[2 * p + 1]);
                if e <= huber { 1.0 } else { huber / e }
            })
            .collect();
        let mut jac = nalgebra::DMatrix::<f64>::zeros(r0.len(), 6);
        for c in 0..6 {
            let mut d = [0.0; 6];
            d[c] = 1e-7;
            let r1 = residuals(&apply(&current, &d));
            for (row, (a, b)) in r1.iter().zip(&r0).enumerate() {
                jac[(row, c)] = (a - b) / 1e-7;
            }
        }
        let w = nalgebra::DVector::from_vec(weights);
        let r = nalgebra::DVector::from_column_slice(&r0);
        let jtw = jac.transpose() * nalgebra::DMatrix::from_diagonal(&w);
        let h = &jtw * &jac;
        let g = &jtw * &r;
        let mut improved = false;
        for _ in 0..8 {
            let mut damped = h.clone();
            for k in 0..6 {
                damped[(k, k)] += lambda * h[(k, k)].max(1e-9);
            }
            let Some(step) = damped.lu().solve(&(-&g)) else {
                lambda *= 4.0;
                continue;
            };
            if !step.iter().all(|v| v.is_finite()) {
                lambda *= 4.0;
                continue;
            }
            let d = [step[0], step[1], step[2], step[3], step[4], step[5]];
            let candidate_pose = apply(&current, &d);
            let r1 = residuals(&candidate_pose);
            let c1 = cost(&r1);
            if c1 < c0 {
                current = candidate_pose;
                r0 = r1;
                improved = c0 - c1 > 1e-10 * c0.max(1e-12);
                c0 = c1;
                lambda = (lambda / 3.0).max(1e-9);
                break;
            }
            lambda *= 4.0;
        }
        if !improved {
            break;
        }
    }
    current
}

/// Translation of `T_dst_from_src` given its rotation, from correspondences (3-D points of
/// the source view's depth, pixels of the destination). Each gives two linear equations
/// `[y]× (R X + t) = 0` in `t` (y = the pixel's ray); RANSAC over pairs (every pair when
/// there are few), least squares on the inliers within `threshold_px`. Returns the pose and
/// the inlier correspondence indices.
pub fn known_rotation_translation(
    rotation: &Rotation3<f64>,
    corr: &Correspondences,
    k_dst: &Intrinsics,
    threshold_px: f64,
    iterations: usize,
    seed: u64,
) -> Option<(Pose, Vec<usize>)> {
    let data: Vec<(Vector3<f64>, Vector3<f64>, [f64; 2])> = (0..corr.len())
        .map(|q| {
            let w = corr.world[q];
            let px = [corr.image[q].x as f64, corr.image[q].y as f64];
            let y = Vector3::new(
                (px[0] - k_dst.cx) / k_dst.fx,
                (px[1] - k_dst.cy) / k_dst.fy,
                1.0,
            );
            (
                rotation * Vector3::new(w.x as f64, w.y as f64, w.z as f64),
                y.normalize(),
                px,
            )
        })
        .collect();
    let n = data.len();
    if n < 2 {
        return None;
    }
    let solve = |idx: &[usize]| -> Option<Vector3<f64>> {
        let mut ata = Matrix3::zeros();
        let mut atb = Vector3::zeros();
        for &q in idx {
            let (rx, y, _) = &data[q];
            let s = y.cross_matrix();
            let sts = s.transpose() * s;
            ata += sts;
            atb -= sts * rx;
        }
        ata.try_inverse().map(|inv| inv * atb)
    };
    let inliers_of = |t: &Vector3<f64>| -> Vec<usize> {
        (0..n)
            .filter(|&q| {
                let (rx, _, px) = &data[q];
                let p = rx + t;
                k_dst
                    .project([p.x, p.y, p.z])
                    .is_some_and(|r| (r[0] - px[0]).hypot(r[1] - px[1]) < threshold_px)
            })
            .collect()
    };
    let samples: Vec<(usize, usize)> = if n * (n - 1) / 2 <= iterations {
        (0..n)
            .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
            .collect()
    } else {
        let mut rng = SplitMix64::new(seed);
        (0..iterations)
            .map(|_| {
                let a = rng.below(n);
                let b = (a + 1 + rng.below(n - 1)) % n;
                (a, b)
            })
            .collect()
    };
    let mut best: Vec<usize> = Vec::new();
    for (a, b) in samples {
        if let Some(t) = solve(&[a, b]) {
            let inliers = inliers_of(&t);
            if inliers.len() > best.len() {
                best = inliers;
            }
        }
    }
    if best.len() < 2 {
        return None;
    }
    // Least squares on the inliers, re-scored until stable (at most three times).
    let mut t = solve(&best)?;
    for _ in 0..3 {
        let inliers = inliers_of(&t);
        if inliers.len() < 2 || inliers == best {
            break;
        }
        best = inliers;
        t = solve(&best)?;
    }
    let pose = Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(rotation),
    );
    Some((pose, best))
}

/// Frames for the tests of this crate.
#[cfg(test)]
pub(crate) mod testing {
    use super::*;

    /// A frame of full support with `rotation` (`R_camera_from_room`).
    pub(crate) fn frame(rotation: Rotation3<f64>) -> ManhattanFrame {
        ManhattanFrame {
            rotation,
            wall_support: 1.0,
            wall_normals: 1000,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::testing::frame;
    use super::*;
    use kornia_algebra::{Vec2F32, Vec3AF32};

    fn k() -> Intrinsics {
        Intrinsics::from_horizontal_fov(320, 240, 60f64.to_radians())
    }

    /// Points 2–5 m in front of the source camera seen by a destination camera turned 30° and
    /// moved 0.8 m; `outliers` of them get a random pixel.
    fn pair(outliers: usize) -> (Correspondences, Pose) {
        let truth = Isometry3::from_parts(
            Translation3::new(0.8, -0.05, 0.2),
            UnitQuaternion::from_euler_angles(0.03, 0.52, -0.02),
        );
        let k = k();
        let mut rng = SplitMix64::new(3);
        let mut c = Correspondences {
            world: Vec::new(),
            image: Vec::new(),
            index: Vec::new(),
        };
        while c.len() < 40 {
            let (u, v, z) = (
                rng.unit() * 320.0,
                rng.unit() * 240.0,
                2.0 + 3.0 * rng.unit(),
            );
            let x = Vector3::from(k.backproject(u, v, z));
            let y = truth * nalgebra::Point3::from(x);
            let Some(p) = k.project([y.x, y.y, y.z]) else {
                continue;
            };
            if !(0.0..320.0).contains(&p[0]) || !(0.0..240.0).contains(&p[1]) {
                continue;
            }
            let p = if c.len() < outliers {
                [rng.unit() * 320.0, rng.unit() * 240.0]
            } else {
                [p[0], p[1]]
            };
            c.index.push(c.len());
            c.world
                .push(Vec3AF32::new(x.x as f32, x.y as f32, x.z as f32));
            c.image.push(Vec2F32::new(p[0] as f32, p[1] as f32));
        }
        (c, truth)
    }

    #[test]
    fn translation_from_a_known_rotation_ignores_outliers() {
        let (c, truth) = pair(25);
        let r = truth.rotation.to_rotation_matrix();
        let (pose, inliers) = known_rotation_translation(&r, &c, &k(), 2.0, 500, 0).unwrap();
        assert!(
            inliers.len() >= 15 && inliers.iter().all(|&q| q >= 25),
            "{inliers:?}"
        );
        let err = (pose.translation.vector - truth.translation.vector).norm();
        assert!(err < 1e-3, "translation off by {err} m");
    }

    #[test]
    fn the_prior_refinement_corrects_a_rough_rotation() {
        let (c, truth) = pair(0);
        let k = k();
        // The frames' rotation 1.5° off; its translation from the loose gate.
        let rough = Rotation3::from_axis_angle(&Vector3::x_axis(), 1.5f64.to_radians())
            * truth.rotation.to_rotation_matrix();
        let (start, loose) = known_rotation_translation(&rough, &c, &k, 20.0, 500, 0).unwrap();
        let all: Vec<usize> = (0..c.len()).collect();
        assert!(loose.len() > 30);
        let refined =
            refine_with_rotation_prior(&c, &k, &start, &rough, &all, 2f64.to_radians(), 0.5);
        let rot = refined.rotation.angle_to(&truth.rotation).to_degrees();
        let tr = (refined.translation.vector - truth.translation.vector).norm();
        assert!(rot < 0.05 && tr < 0.005, "{rot}° {tr} m");
        // A strong prior holds the rotation near the candidate instead.
        let held = refine_with_rotation_prior(&c, &k, &start, &rough, &all, 1e-4, 0.5);
        let moved = UnitQuaternion::from_rotation_matrix(&rough)
            .angle_to(&held.rotation)
            .to_degrees();
        assert!(moved < 0.1, "{moved}°");
    }

    #[test]
    fn relative_rotation_candidates_contain_the_truth() {
        let room_from_i = Rotation3::from_euler_angles(0.1, 0.7, -0.05);
        let turn = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.4);
        // Camera i sees the room through room_from_i⁻¹; camera j is turned about gravity,
        // and its frame's wall axis is the room's other wall direction (a quarter turn).
        let quarter = Rotation3::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2);
        let i_from_room = room_from_i.inverse();
        let j_from_room = turn * i_from_room;
        let truth = j_from_room * i_from_room.inverse();
        let cands = relative_rotations(&frame(i_from_room), &frame(j_from_room * quarter));
        let best = cands
            .iter()
            .map(|c| rotation_angle(&(c * truth.inverse())))
            .fold(f64::MAX, f64::min);
        assert!(best < 1e-9, "{best}");
        assert_eq!(cands.len(), 4);
    }

    /// `T_j_from_i` of the wall pairs below: turned 30°, moved 0.6 m.
    fn wall_pair_truth() -> Pose {
        Isometry3::from_parts(
            Translation3::new(0.6, 0.0, 0.1),
            UnitQuaternion::from_euler_angles(0.0, 0.52, 0.0),
        )
    }

    /// `n` matches between two photos of a fronto-parallel wall 3 m in front of view i, view j
    /// at `j_from_i`; the first `outliers` of them go to a random pixel of view j.
    fn wall_matches(
        j_from_i: &Pose,
        n: usize,
        outliers: usize,
        seed: u64,
    ) -> (Features, Features, Vec<(usize, usize)>) {
        let k = k();
        let mut rng = SplitMix64::new(seed);
        let (mut fi, mut fj) = (Features::default(), Features::default());
        let mut matches = Vec::new();
        while matches.len() < n {
            let p = [rng.unit() * 319.0, rng.unit() * 239.0];
            let x = Vector3::from(k.backproject(p[0], p[1], 3.0));
            let y = j_from_i * nalgebra::Point3::from(x);
            let Some(q) = k.project([y.x, y.y, y.z]) else {
                continue;
            };
            if !(0.0..319.0).contains(&q[0]) || !(0.0..239.0).contains(&q[1]) {
                continue;
            }
            let q = if matches.len() < outliers {
                [rng.unit() * 319.0, rng.unit() * 239.0]
            } else {
                [q[0], q[1]]
            };
            matches.push((fi.pixels.len(), fj.pixels.len()));
            fi.pixels.push(p);
            fj.pixels.push(q);
        }
        (fi, fj, matches)
    }

    /// [`structure_pose`] of a wall pair: both photos at [`k`], both views' depth `depth`, the
    /// frames `R_camera_from_room` of view i and j, the PnP gate 3 px.
    fn place_wall_pair(
        matches: &[(usize, usize)],
        features: (&Features, &Features),
        depth: &DepthMap,
        (mi, mj): (Rotation3<f64>, Rotation3<f64>),
        cfg: &StructureConfig,
    ) -> Option<StructurePose> {
        let k = k();
        structure_pose(
            matches,
            features,
            (&k, &k),
            (depth, depth),
            (&frame(mi), &frame(mj)),
            3.0,
            cfg,
        )
    }

    /// Two photos of a wall 3 m away, the second turned 30° and moved 0.6 m, 30 matches of
    /// which 12 are wrong: the structure path recovers the pose from the frames' candidates;
    /// with a second frame 20° off no candidate verifies.
    /// Ten right correspondences among forty (as a view's matches to all placed views
    /// together give, where each pair alone has too few): under the four candidates of a frame
    /// 1° off, the pose comes within 1° / 5 cm with the right candidate; six right ones are
    /// too few.
    #[test]
    fn pooled_matches_place_a_view_under_its_frames_candidates() {
        use nalgebra::{Rotation3, Vector3};
        let k = k();
        let candidates = |truth: &Pose| -> Vec<Rotation3<f64>> {
            let off = Rotation3::from_axis_angle(&Vector3::x_axis(), 1f64.to_radians());
            (0..4)
                .map(|q| {
                    let turn = Rotation3::from_axis_angle(
                        &Vector3::y_axis(),
                        q as f64 * std::f64::consts::FRAC_PI_2,
                    );
                    off * truth.rotation.to_rotation_matrix() * turn
                })
                .collect()
        };
        let cfg = StructureConfig::default();
        let (corr, truth) = pair(30);
        let (pose, inliers, runner_up) =
            pooled_structure_pose(&corr, &k, &candidates(&truth), 2.0, &cfg).expect("placed");
        let (rot, trans) = iternet_geometry::rigid::pose_error(&pose, &truth);
        assert!(rot < 1.0 && trans < 0.05, "{rot}° / {trans} m");
        assert!(
            inliers.len() >= 10 && runner_up * 2 <= inliers.len(),
            "{inliers:?} {runner_up}"
        );
        assert!(
            inliers.iter().all(|&i| i >= 30),
            "only right ones: {inliers:?}"
        );
        let (few, truth) = pair(34);
        assert!(pooled_structure_pose(&few, &k, &candidates(&truth), 2.0, &cfg).is_none());
    }

    #[test]
    fn structure_pose_places_a_match_starved_pair() {
        let truth = wall_pair_truth();
        let depth = DepthMap::filled(320, 240, 3.0);
        let (fi, fj, matches) = wall_matches(&truth, 30, 12, 4);
        let mi = Rotation3::from_euler_angles(0.05, 0.3, 0.0);
        let mj = truth.rotation.to_rotation_matrix() * mi;
        let cfg = StructureConfig::default();
        let place =
            |mj: Rotation3<f64>| place_wall_pair(&matches, (&fi, &fj), &depth, (mi, mj), &cfg);
        let got = place(mj).expect("placed");
        let rot = got.j_from_i.rotation.angle_to(&truth.rotation).to_degrees();
        let tr = (got.j_from_i.translation.vector - truth.translation.vector).norm();
        assert!(rot < 0.1 && tr < 0.01, "{rot}° {tr} m");
        assert!(
            got.inliers.len() >= 16 && got.inliers.iter().all(|&m| m >= 12),
            "{:?}",
            got.inliers
        );
        let off = Rotation3::from_axis_angle(&Vector3::x_axis(), 20f64.to_radians()) * mj;
        let wrong = place(off);
        assert!(wrong.is_none(), "{wrong:?}");
    }

    /// The same kind of pair with 20 correct matches but view i's depth warped as a network's
    /// is (+15 % at the left edge, −15 % at the right), and frames 0.3° off: the rotation
    /// prior must hold the rotation near the frames' candidate, which the few matches lifted
    /// by the warped depth would bend — at σ = 2° (before round 20) the pose comes out
    /// 3.6° / 16.7 cm off, at the default 0.5° 0.86° / 4.6 cm.
    #[test]
    fn structure_pose_holds_the_frames_rotation_against_a_warped_depth() {
        let truth = wall_pair_truth();
        let warp = |u: f64| 1.0 + 0.3 * (0.5 - u / 320.0);
        let mut depth = DepthMap::filled(320, 240, 3.0);
        for v in 0..240 {
            for u in 0..320 {
                *depth.get_mut(u, v) = (3.0 * warp(u as f64)) as f32;
            }
        }
        let (fi, fj, matches) = wall_matches(&truth, 20, 0, 9);
        let mi = Rotation3::from_euler_angles(0.05, 0.3, 0.0);
        let frame_error = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.3f64.to_radians());
        let mj = frame_error * truth.rotation.to_rotation_matrix() * mi;
        let place = |sigma: f64| {
            let cfg = StructureConfig {
                rotation_sigma_deg: sigma,
                ..StructureConfig::default()
            };
            let got =
                place_wall_pair(&matches, (&fi, &fj), &depth, (mi, mj), &cfg).expect("placed");
            (
                got.j_from_i.rotation.angle_to(&truth.rotation).to_degrees(),
                (got.j_from_i.translation.vector - truth.translation.vector).norm(),
            )
        };
        let loose = place(2.0);
        assert!(loose.0 > 2.0, "the warp bends a loose prior: {loose:?}");
        let (rot, tr) = place(StructureConfig::default().rotation_sigma_deg);
        assert!(rot < 1.2 && tr < 0.07, "{rot}° {tr} m (σ = 2°: {loose:?})");
    }
}
