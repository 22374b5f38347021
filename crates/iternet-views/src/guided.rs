//! Guided matching for match-starved pairs (DESIGN §6b; Hartley & Zisserman §11.7 "guided
//! matching", COLMAP's `guided_matching`): a pose hypothesis predicts where each keypoint of
//! view i lands in view j — a short segment of the epipolar line, from the keypoint's
//! predicted depth within a range — and the keypoint is matched to the nearest descriptor
//! among view j's keypoints near that segment, with Lowe's ratio against the keypoints of a
//! wider neighbourhood. The global ratio test of [`crate::features::match_features`] rejects
//! most correct matches of a wide pair, because some other keypoint of the whole photo looks
//! almost as alike; inside the search region that rival is usually gone.
//!
//! Measured on the generated wide rooms (RW2, 12 rooms × 4 views, bundled model's depth,
//! `examples/guided_probe.rs`, whose own matcher searches 6 px around the segment with the
//! rival ring at 5×, without the one-to-one rule): over the 72 pairs the global ratio test keeps 1232 correct
//! matches of 2873; matching guided by the true pose along the predicted depth's segment finds
//! 1976 correct of 3295, and a hypothesis 10° off the truth gathers about a fifth as many
//! matches — so the count after guided matching tells right hypotheses from wrong ones.
//!
//! Hypotheses ([`guided_pose`]): PnP on the pair's ratio-test matches (even when it had too
//! few inliers to be accepted), and each rotation candidate of the two views' Manhattan frames
//! with the translation from a two-point RANSAC over each keypoint's nearest descriptors
//! ([`crate::manhattan::known_rotation_translation`]). Each is grown by rounds of guided
//! matching and refinement with a shrinking search radius, then scored by the matches that
//! guided matching from both views' depth finds at agreeing depth factors (`verify`); the
//! best is kept when it explains enough matches and clearly more than any pose of another
//! rotation.

use crate::features::{Features, squared_distances};
use crate::manhattan::{
    ManhattanFrame, known_rotation_translation, refine_with_rotation_prior, relative_rotations,
};
use crate::twoview::{Correspondences, sample_depth, width_scale};
use iternet_core::{DepthMap, Intrinsics, Pose};
use iternet_geometry::median;
use nalgebra::{DMatrix, Point3, Rotation3, UnitQuaternion};

/// Settings of guided matching; pixel sizes are for a 640 px wide photo and scale with the
/// width.
#[derive(Debug, Clone, PartialEq)]
pub struct GuidedConfig {
    /// Search radius of each round around the predicted segment, loose to tight; a last
    /// round runs at the PnP gate.
    pub radii_px: Vec<f64>,
    /// The segment spans these factors of the keypoint's predicted depth.
    pub depth_range: (f64, f64),
    /// Lowe's ratio against the second nearest descriptor within `rival_radius` radii.
    pub ratio: f32,
    pub rival_radius: f64,
    /// A verified match's depth factor lies, in both views, within this relative distance of
    /// the pair's median one (see `verify`; a view whose segment is shorter than two PnP gates
    /// is exempt).
    pub depth_agreement: f64,
    /// Nearest descriptors per keypoint offered to the translation search of a Manhattan
    /// rotation candidate.
    pub neighbours: usize,
    /// At most this many of them (the closest descriptors).
    pub max_putative: usize,
    /// RANSAC samples of that translation search.
    pub iterations: usize,
    /// The refinement's prior on a Manhattan candidate's rotation (σ, degrees) ...
    pub rotation_sigma_deg: f64,
    /// ... also for a PnP hypothesis whose rotation is within this angle (degrees) of one.
    pub prior_gate_deg: f64,
    /// A pose is kept with at least this many guided matches within the PnP gate of their
    /// segments ...
    pub min_inliers: usize,
    /// ... and this many times the best other pose's whose rotation differs by more than
    /// `distinct_deg`.
    pub margin: f64,
    pub distinct_deg: f64,
    /// A well-supported essential matrix vetoes a pose whose rotation it contradicts by more
    /// than this (degrees; [`crate::twoview::add_guided`]), as in the structure path.
    pub max_essential_disagreement_deg: f64,
    pub seed: u64,
}

impl Default for GuidedConfig {
    fn default() -> Self {
        GuidedConfig {
            radii_px: vec![48.0, 24.0, 12.0],
            depth_range: (0.7, 1.4),
            ratio: 0.9,
            rival_radius: 2.0,
            depth_agreement: 0.15,
            neighbours: 2,
            max_putative: 2000,
            iterations: 1000,
            rotation_sigma_deg: 2.0,
            prior_gate_deg: 8.0,
            min_inliers: 20,
            margin: 1.5,
            distinct_deg: 10.0,
            max_essential_disagreement_deg: 8.0,
            seed: 0,
        }
    }
}

/// Distance from `q` to the segment `s0`–`s1`, and the parameter (0 at `s0`, 1 at `s1`) of
/// the nearest point.
fn segment_distance(q: [f64; 2], s0: [f64; 2], s1: [f64; 2]) -> (f64, f64) {
    let (dx, dy) = (s1[0] - s0[0], s1[1] - s0[1]);
    let l2 = dx * dx + dy * dy;
    let t = if l2 > 1e-12 {
        (((q[0] - s0[0]) * dx + (q[1] - s0[1]) * dy) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    ((q[0] - s0[0] - t * dx).hypot(q[1] - s0[1] - t * dy), t)
}

/// Samples of the depth factor along a keypoint's segment (log-spaced over the range): the
/// projection of a ray is a straight line, but depth is not linear along it.
const FACTOR_SAMPLES: usize = 12;

/// One guided match and the factor of the source keypoint's predicted depth at which its ray
/// passes nearest the destination keypoint.
#[derive(Debug, Clone, Copy, PartialEq)]
struct GuidedMatch {
    src: usize,
    dst: usize,
    depth_factor: f64,
    /// Length of the searched segment (px): on a short one (near the epipole, or little
    /// parallax) the factor is decided by keypoint noise.
    segment_px: f64,
}

/// One pair direction: source view (features, depth, intrinsics), destination view, and the
/// pair's descriptor distances (view i's keypoints in rows; `transposed` when the source is
/// view j, so both directions share one matrix).
struct Direction<'a> {
    src: (&'a Features, &'a DepthMap, &'a Intrinsics),
    dst: (&'a Features, &'a Intrinsics),
    distances: &'a DMatrix<f32>,
    transposed: bool,
    /// The destination keypoints bucketed by position.
    grid: Grid,
}

/// Keypoints bucketed on a square grid, so that the search near a segment visits only the
/// cells its neighbourhood overlaps (a full scan of 3000 keypoints per keypoint cost seconds
/// per pair at 1600 px).
struct Grid {
    cell: f64,
    cols: usize,
    rows: usize,
    cells: Vec<Vec<usize>>,
}

impl Grid {
    fn new(pixels: &[[f64; 2]], width: usize, height: usize, cell: f64) -> Self {
        let cell = cell.max(1.0);
        let cols = ((width as f64 / cell).ceil() as usize).max(1);
        let rows = ((height as f64 / cell).ceil() as usize).max(1);
        let mut cells = vec![Vec::new(); cols * rows];
        for (b, p) in pixels.iter().enumerate() {
            let (c, r) = (Self::index(p[0], cell, cols), Self::index(p[1], cell, rows));
            cells[r * cols + c].push(b);
        }
        Grid {
            cell,
            cols,
            rows,
            cells,
        }
    }

    fn index(x: f64, cell: f64, n: usize) -> usize {
        ((x / cell).floor().max(0.0) as usize).min(n - 1)
    }

    /// Keypoints in the cells that the bounding box of `s0`–`s1` grown by `reach` overlaps
    /// (a superset of those within `reach` of the segment).
    fn near(&self, s0: [f64; 2], s1: [f64; 2], reach: f64) -> impl Iterator<Item = usize> + '_ {
        let (c0, c1) = (
            Self::index(s0[0].min(s1[0]) - reach, self.cell, self.cols),
            Self::index(s0[0].max(s1[0]) + reach, self.cell, self.cols),
        );
        let (r0, r1) = (
            Self::index(s0[1].min(s1[1]) - reach, self.cell, self.rows),
            Self::index(s0[1].max(s1[1]) + reach, self.cell, self.rows),
        );
        (r0..=r1).flat_map(move |r| {
            (c0..=c1).flat_map(move |c| self.cells[r * self.cols + c].iter().copied())
        })
    }
}

impl Direction<'_> {
    /// Squared descriptor distance of source keypoint `a` and destination keypoint `b`.
    fn distance(&self, a: usize, b: usize) -> f32 {
        if self.transposed {
            self.distances[(b, a)]
        } else {
            self.distances[(a, b)]
        }
    }

    /// Matches guided by `dst_from_src` (see the module doc), one-to-one (a destination
    /// keypoint keeps its nearest source descriptor).
    fn guided_matches(
        &self,
        dst_from_src: &Pose,
        radius: f64,
        cfg: &GuidedConfig,
    ) -> Vec<GuidedMatch> {
        let (fs, ds, ks) = self.src;
        let (fd, kd) = self.dst;
        let project = |p: [f64; 2], z: f64| -> Option<[f64; 2]> {
            let x = ks.backproject(p[0], p[1], z);
            let q = dst_from_src * Point3::new(x[0], x[1], x[2]);
            kd.project([q.x, q.y, q.z]).map(|r| [r[0], r[1]])
        };
        let lo = cfg.depth_range.0.max(1e-3).ln();
        let hi = cfg
            .depth_range
            .1
            .max(cfg.depth_range.0 * (1.0 + 1e-6))
            .max(1e-3)
            .ln();
        let log_factors: Vec<f64> = (0..FACTOR_SAMPLES)
            .map(|k| lo + (hi - lo) * k as f64 / (FACTOR_SAMPLES - 1) as f64)
            .collect();
        let r2 = cfg.ratio * cfg.ratio;
        let mut best_of_dst: Vec<Option<(GuidedMatch, f32)>> = vec![None; fd.len()];
        for a in 0..fs.len() {
            let p = fs.pixels[a];
            let Some(z) = sample_depth(ds, p) else {
                continue;
            };
            let Some(along): Option<Vec<[f64; 2]>> = log_factors
                .iter()
                .map(|f| project(p, z * f.exp()))
                .collect()
            else {
                continue;
            };
            let (s0, s1) = (along[0], along[FACTOR_SAMPLES - 1]);
            let (mut b1, mut t1, mut d1, mut d2) = (usize::MAX, 0.0, f32::MAX, f32::MAX);
            let reach = cfg.rival_radius * radius;
            for b in self.grid.near(s0, s1, reach) {
                let (e, t) = segment_distance(fd.pixels[b], s0, s1);
                if e > reach {
                    continue;
                }
                let d = self.distance(a, b);
                if e <= radius && d < d1 {
                    d2 = d2.min(d1);
                    (b1, t1, d1) = (b, t, d);
                } else {
                    d2 = d2.min(d);
                }
            }
            if b1 == usize::MAX || d1 >= r2 * d2 || best_of_dst[b1].is_some_and(|(_, d)| d <= d1) {
                continue;
            }
            // The depth factor at parameter t1: piecewise linear between the samples.
            let ts: Vec<f64> = along
                .iter()
                .map(|q| segment_distance(*q, s0, s1).1)
                .collect();
            let k = ts
                .iter()
                .position(|&t| t >= t1)
                .unwrap_or(FACTOR_SAMPLES - 1)
                .max(1);
            let w = ((t1 - ts[k - 1]) / (ts[k] - ts[k - 1]).max(1e-12)).clamp(0.0, 1.0);
            let log_factor = log_factors[k - 1] + w * (log_factors[k] - log_factors[k - 1]);
            let segment_px = (s1[0] - s0[0]).hypot(s1[1] - s0[1]);
            let m = GuidedMatch {
                src: a,
                dst: b1,
                depth_factor: if segment_px > 1e-6 {
                    log_factor.exp()
                } else {
                    1.0
                },
                segment_px,
            };
            best_of_dst[b1] = Some((m, d1));
        }
        best_of_dst.into_iter().flatten().map(|(m, _)| m).collect()
    }

    /// Each source keypoint's `k` nearest destination descriptors (the translation search's
    /// putative matches).
    fn nearest(&self, k: usize) -> Vec<(usize, usize)> {
        let (ns, nd) = (self.src.0.len(), self.dst.0.len());
        let k = k.min(nd);
        let mut out = Vec::with_capacity(ns * k);
        let mut idx: Vec<usize> = Vec::with_capacity(nd);
        for a in 0..ns {
            if k == 0 {
                break;
            }
            idx.clear();
            idx.extend(0..nd);
            idx.select_nth_unstable_by(k - 1, |&x, &y| {
                self.distance(a, x).total_cmp(&self.distance(a, y))
            });
            out.extend(idx[..k].iter().map(|&b| (a, b)));
        }
        out
    }

    /// Grows `dst_from_src` by rounds of guided matching and refinement (the rotation held to
    /// `prior` when given); the final pose, `None` when the first round finds < 6 matches.
    fn grow(
        &self,
        start: &Pose,
        prior: Option<&Rotation3<f64>>,
        threshold_px: f64,
        scale: f64,
        cfg: &GuidedConfig,
    ) -> Option<Pose> {
        let (fs, ds, ks) = self.src;
        let (fd, kd) = self.dst;
        let mut pose = *start;
        let radii: Vec<f64> = cfg
            .radii_px
            .iter()
            .map(|r| (r * scale).max(threshold_px))
            .chain([threshold_px])
            .collect();
        let mut first = true;
        for &radius in &radii {
            let m: Vec<(usize, usize)> = self
                .guided_matches(&pose, radius, cfg)
                .iter()
                .map(|m| (m.src, m.dst))
                .collect();
            // The refinement takes the guided matches that the pose reprojects within the
            // round's radius: a match elsewhere on its segment (another depth) is either wrong
            // or has its depth off, and either pulls the pose away (from the true pose with
            // exact depth, refining on all of them drifted 0.3–5°; refining on all of them in
            // the first round only widened the reach of a hypothesis but let one grow into a
            // pose 78° off on the generated wide rooms). A hypothesis must thus be within
            // about the first radius of the truth.
            let corr = Correspondences::new(&m, (fs, ds, ks), fd);
            let subset = corr.inliers(kd, &pose, radius);
            if subset.len() < 6 {
                if first {
                    return None;
                }
                break;
            }
            first = false;
            pose = match prior {
                Some(r) => refine_with_rotation_prior(
                    &corr,
                    kd,
                    &pose,
                    r,
                    &subset,
                    cfg.rotation_sigma_deg.to_radians(),
                    scale,
                ),
                None => corr.refine(kd, &pose, &subset, scale),
            };
        }
        Some(pose)
    }
}

/// The guided matches `(keypoint of i, keypoint of j)` that `j_from_i` verifies: found by
/// guided matching within the PnP gate from view i's depth and from view j's, and in both
/// directions at a depth factor within [`GuidedConfig::depth_agreement`] of the pair's median
/// factor. The segment alone admits any keypoint near the epipolar line over the whole depth
/// range — a free pose fits itself to ~20 such chance matches of a repeated texture — while
/// a right pose puts most of its matches at one scale of the predicted depth, in both views.
fn verify(
    forward: &Direction,
    backward: &Direction,
    j_from_i: &Pose,
    threshold_px: f64,
    cfg: &GuidedConfig,
) -> Vec<(usize, usize)> {
    // Log depth factors; `None` where the segment is shorter than two gates (no evidence).
    let factor =
        |m: &GuidedMatch| (m.segment_px >= 2.0 * threshold_px).then(|| m.depth_factor.ln());
    let fwd = forward.guided_matches(j_from_i, threshold_px, cfg);
    let back: std::collections::HashMap<(usize, usize), Option<f64>> = backward
        .guided_matches(&j_from_i.inverse(), threshold_px, cfg)
        .into_iter()
        .map(|m| ((m.dst, m.src), factor(&m)))
        .collect();
    // (match, log factor in i, log factor in j)
    type Found = ((usize, usize), Option<f64>, Option<f64>);
    let both: Vec<Found> = fwd
        .iter()
        .filter_map(|m| {
            let g = back.get(&(m.src, m.dst))?;
            Some(((m.src, m.dst), factor(m), *g))
        })
        .collect();
    let mi = median(&both.iter().filter_map(|b| b.1).collect::<Vec<_>>()).unwrap_or(0.0);
    let mj = median(&both.iter().filter_map(|b| b.2).collect::<Vec<_>>()).unwrap_or(0.0);
    let tol = (1.0 + cfg.depth_agreement).ln();
    let agrees = |f: Option<f64>, m: f64| f.is_none_or(|f| (f - m).abs() <= tol);
    both.into_iter()
        .filter(|&(_, fi, fj)| agrees(fi, mi) && agrees(fj, mj))
        .map(|(m, _, _)| m)
        .collect()
}

/// A pair's pose from guided matching ([`guided_pose`]): the best grown hypothesis and the
/// verified matches of the best pose of another rotation.
#[derive(Debug, Clone, PartialEq)]
pub struct GuidedPose {
    pub best: Grown,
    pub runner_up: usize,
}

/// One grown hypothesis of [`grown_hypotheses`].
#[derive(Debug, Clone, PartialEq)]
pub struct Grown {
    pub j_from_i: Pose,
    /// Guided matches `(keypoint of i, keypoint of j)` that both directions find.
    pub verified: Vec<(usize, usize)>,
    pub from_i: bool,
    pub from_manhattan: bool,
}

/// `T_j_from_i` of a pair that the ratio-test matches could not verify, by guided matching
/// from every hypothesis (see the module doc); `None` unless the best explains
/// [`GuidedConfig::min_inliers`] matches and beats every different pose by the margin.
#[allow(clippy::too_many_arguments)]
pub fn guided_pose(
    features: (&Features, &Features),
    intrinsics: (&Intrinsics, &Intrinsics),
    depths: (&DepthMap, &DepthMap),
    frames: Option<(&ManhattanFrame, &ManhattanFrame)>,
    pnp_hypotheses: &[Pose],
    threshold_px: f64,
    cfg: &GuidedConfig,
) -> Option<GuidedPose> {
    let results = grown_hypotheses(
        features,
        intrinsics,
        depths,
        frames,
        pnp_hypotheses,
        threshold_px,
        cfg,
    );
    let (best, rest) = results.split_first()?;
    // Another pose is a rival when its rotation differs: the two directions of one rotation
    // candidate, or PnP grown next to it, land within a few degrees but centimetres apart.
    let distinct = |p: &Pose| {
        UnitQuaternion::angle_to(&p.rotation, &best.j_from_i.rotation).to_degrees()
            > cfg.distinct_deg
    };
    let runner_up = rest
        .iter()
        .filter(|r| distinct(&r.j_from_i))
        .map(|r| r.verified.len())
        .max()
        .unwrap_or(0);
    let n = best.verified.len();
    (n >= cfg.min_inliers && n as f64 >= cfg.margin * runner_up as f64).then(|| GuidedPose {
        best: best.clone(),
        runner_up,
    })
}

/// Every hypothesis grown by guided matching and re-scored, most verified matches first.
#[allow(clippy::too_many_arguments)]
pub fn grown_hypotheses(
    (fi, fj): (&Features, &Features),
    (ki, kj): (&Intrinsics, &Intrinsics),
    (di, dj): (&DepthMap, &DepthMap),
    frames: Option<(&ManhattanFrame, &ManhattanFrame)>,
    pnp_hypotheses: &[Pose],
    threshold_px: f64,
    cfg: &GuidedConfig,
) -> Vec<Grown> {
    if fi.len() < cfg.min_inliers || fj.len() < cfg.min_inliers {
        return Vec::new();
    }
    let scale = width_scale(ki, kj);
    let distances = squared_distances(fi, fj);
    let cell = 16.0 * scale;
    let forward = Direction {
        src: (fi, di, ki),
        dst: (fj, kj),
        distances: &distances,
        transposed: false,
        grid: Grid::new(&fj.pixels, kj.width, kj.height, cell),
    };
    let backward = Direction {
        src: (fj, dj, kj),
        dst: (fi, ki),
        distances: &distances,
        transposed: true,
        grid: Grid::new(&fi.pixels, ki.width, ki.height, cell),
    };
    // Grown poses as T_j_from_i (verified below).
    let mut results: Vec<Grown> = Vec::new();
    let mut keep = |from_i: bool, out: Option<Pose>, from_manhattan: bool| {
        if let Some(pose) = out {
            results.push(Grown {
                j_from_i: if from_i { pose } else { pose.inverse() },
                verified: Vec::new(),
                from_i,
                from_manhattan,
            });
        }
    };
    // A PnP hypothesis grows under the prior of the Manhattan candidate nearest its rotation,
    // when one is within `prior_gate_deg`: free, it bends to the predicted depth's warp.
    let candidates: Vec<Rotation3<f64>> =
        frames.map_or_else(Vec::new, |(mi, mj)| relative_rotations(mi, mj));
    for h in pnp_hypotheses {
        let prior = candidates
            .iter()
            .map(|r| {
                (
                    r,
                    UnitQuaternion::from_rotation_matrix(r).angle_to(&h.rotation),
                )
            })
            .filter(|(_, a)| a.to_degrees() <= cfg.prior_gate_deg)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(r, _)| *r);
        let inverse = prior.map(|r| r.inverse());
        keep(
            true,
            forward.grow(h, prior.as_ref(), threshold_px, scale, cfg),
            false,
        );
        keep(
            false,
            backward.grow(&h.inverse(), inverse.as_ref(), threshold_px, scale, cfg),
            false,
        );
    }
    if !candidates.is_empty() {
        let loose = cfg
            .radii_px
            .first()
            .map_or(threshold_px, |r| (r * scale).max(threshold_px));
        // The translation search's putative matches: each keypoint's nearest descriptors, at
        // most `max_putative` of them (the closest): its cost grows with their number.
        let putative = |dir: &Direction| {
            let mut nearest = dir.nearest(cfg.neighbours);
            if nearest.len() > cfg.max_putative {
                nearest.sort_by(|x, y| dir.distance(x.0, x.1).total_cmp(&dir.distance(y.0, y.1)));
                nearest.truncate(cfg.max_putative);
            }
            Correspondences::new(&nearest, dir.src, dir.dst.0)
        };
        let (putative_i, putative_j) = (putative(&forward), putative(&backward));
        for r in &candidates {
            for (dir, corr, rotation, from_i) in [
                (&forward, &putative_i, *r, true),
                (&backward, &putative_j, r.inverse(), false),
            ] {
                let Some((start, _)) = known_rotation_translation(
                    &rotation,
                    corr,
                    dir.dst.1,
                    loose,
                    cfg.iterations,
                    cfg.seed,
                ) else {
                    continue;
                };
                let grown = dir.grow(&start, Some(&rotation), threshold_px, scale, cfg);
                keep(from_i, grown, true);
            }
        }
    }
    for r in &mut results {
        r.verified = verify(&forward, &backward, &r.j_from_i, threshold_px, cfg);
    }
    results.sort_by_key(|r| std::cmp::Reverse(r.verified.len()));
    results
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::{FeatureConfig, match_features};
    use crate::twoview::fixtures::{k, surface, truth};
    use iternet_geometry::SplitMix64;
    use iternet_geometry::rigid::pose_error;
    use kornia_imgproc::features::DESCR_LEN;
    use nalgebra::{Isometry3, Translation3, Vector3};

    /// A unit 128-d descriptor: `a` · group base + `b` · the point's own + `c` · noise.
    fn descriptor(parts: [(&[f32], f32); 3]) -> Vec<f32> {
        let mut d = vec![0f32; DESCR_LEN];
        for (v, w) in parts {
            for (x, y) in d.iter_mut().zip(v) {
                *x += w * y;
            }
        }
        let n = d.iter().map(|x| x * x).sum::<f32>().sqrt();
        d.iter().map(|x| x / n).collect()
    }

    fn random_vector(rng: &mut SplitMix64) -> Vec<f32> {
        (0..DESCR_LEN).map(|_| rng.unit() as f32 - 0.5).collect()
    }

    /// A wide pair (0.8 m, 25°) of a repeated texture: every keypoint's descriptor is one of
    /// ten patterns plus a little of its own, so across the whole photo each has many near
    /// twins and Lowe's global ratio test fails, while near the right position it has none.
    /// View i's depth is warped by `tilt` (relative change top to bottom); view j's depth is
    /// the true surface seen from j. Returns (features i, j, depth i, j, true matches).
    fn pair(tilt: f64) -> (Features, Features, DepthMap, DepthMap, Vec<(usize, usize)>) {
        let (k, truth) = (k(), truth());
        let mut rng = SplitMix64::new(5);
        let bases: Vec<Vec<f32>> = (0..10).map(|_| random_vector(&mut rng)).collect();
        let mut di = DepthMap::filled(320, 240, 0.0);
        let mut dj = DepthMap::filled(320, 240, 0.0);
        for v in 0..240 {
            for u in 0..320 {
                let (x, y) = (u as f64, v as f64);
                *di.get_mut(u, v) = (surface(x, y) * (1.0 + tilt * (y / 240.0 - 0.5))) as f32;
            }
        }
        // View j's depth by splatting the surface at half-pixel steps (nearest wins).
        for v2 in 0..480 {
            for u2 in 0..640 {
                let (u, v) = (u2 as f64 / 2.0, v2 as f64 / 2.0);
                let x = k.backproject(u, v, surface(u, v));
                let q = truth * Point3::new(x[0], x[1], x[2]);
                let Some(p) = k.project([q.x, q.y, q.z]) else {
                    continue;
                };
                let (pu, pv) = (p[0].round(), p[1].round());
                if (0.0..320.0).contains(&pu) && (0.0..240.0).contains(&pv) {
                    let z = dj.get_mut(pu as usize, pv as usize);
                    if *z == 0.0 || (q.z as f32) < *z {
                        *z = q.z as f32;
                    }
                }
            }
        }
        let (mut fi, mut fj) = (Features::default(), Features::default());
        let mut truth_matches = Vec::new();
        while truth_matches.len() < 120 {
            let (u, v) = (5.0 + rng.unit() * 309.0, 5.0 + rng.unit() * 229.0);
            let x = k.backproject(u, v, surface(u, v));
            let q = truth * Point3::new(x[0], x[1], x[2]);
            let Some(p) = k.project([q.x, q.y, q.z]) else {
                continue;
            };
            if !(5.0..314.0).contains(&p[0]) || !(5.0..234.0).contains(&p[1]) {
                continue;
            }
            let base = &bases[truth_matches.len() % bases.len()];
            let own = random_vector(&mut rng);
            let (ni, nj) = (random_vector(&mut rng), random_vector(&mut rng));
            truth_matches.push((fi.len(), fj.len()));
            fi.pixels.push([u, v]);
            fi.descriptors
                .extend(descriptor([(base, 1.0), (&own, 0.1), (&ni, 0.2)]));
            fj.pixels.push([
                p[0] + 0.3 * (rng.unit() - 0.5),
                p[1] + 0.3 * (rng.unit() - 0.5),
            ]);
            fj.descriptors
                .extend(descriptor([(base, 1.0), (&own, 0.1), (&nj, 0.2)]));
        }
        (fi, fj, di, dj, truth_matches)
    }

    /// The PnP gate of `TwoViewConfig::default()` at 320 px.
    fn threshold() -> f64 {
        6.0 * 320.0 / 640.0
    }

    /// Matches that are the true correspondences.
    fn correct(m: &[(usize, usize)], truth: &[(usize, usize)]) -> usize {
        m.iter().filter(|x| truth.contains(x)).count()
    }

    #[test]
    fn the_global_ratio_test_loses_a_repeated_texture() {
        let (fi, fj, _, _, truth) = pair(0.0);
        let m = match_features(&fi, &fj, None, &FeatureConfig::default());
        assert!(
            correct(&m, &truth) < 30,
            "{} of {} correct",
            correct(&m, &truth),
            m.len()
        );
    }

    #[test]
    fn a_rough_hypothesis_grows_into_the_pose() {
        for tilt in [0.0, 0.15] {
            let (fi, fj, di, dj, truth_m) = pair(tilt);
            let rough = Isometry3::from_parts(
                Translation3::new(0.92, 0.0, 0.05),
                UnitQuaternion::from_euler_angles(0.02, 0.44 + 2f64.to_radians(), 0.01),
            );
            let (k, cfg) = (k(), GuidedConfig::default());
            let found = guided_pose(
                (&fi, &fj),
                (&k, &k),
                (&di, &dj),
                None,
                &[rough],
                threshold(),
                &cfg,
            )
            .expect("a pose");
            let (rot, tr) = pose_error(&found.best.j_from_i, &truth());
            assert!(rot < 1.0 + 5.0 * tilt, "tilt {tilt}: {rot:.2}°");
            assert!(tr < 0.05 + 0.8 * tilt, "tilt {tilt}: {:.1} cm", tr * 100.0);
            let right = correct(&found.best.verified, &truth_m);
            assert!(
                right >= 80,
                "tilt {tilt}: {right} correct of {}",
                found.best.verified.len()
            );
            assert!(right as f64 >= 0.95 * found.best.verified.len() as f64);
        }
    }

    #[test]
    fn a_manhattan_candidate_needs_no_hypothesis() {
        let (fi, fj, di, dj, _) = pair(0.0);
        let room = ManhattanFrame {
            rotation: Rotation3::from_axis_angle(&Vector3::x_axis(), 0.1),
            wall_support: 0.5,
            wall_normals: 100,
        };
        let r_true = truth().rotation.to_rotation_matrix();
        // A PnP hypothesis nowhere near (40° off), which grows into nothing.
        let far_off = Isometry3::from_parts(
            Translation3::new(-0.5, 0.2, 0.6),
            UnitQuaternion::from_euler_angles(0.02, 0.44 - 40f64.to_radians(), -0.01),
        );
        // View j's frame 0.5° off the truth, as vanishing points give it.
        let err = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.5f64.to_radians());
        let seen_from_j = ManhattanFrame {
            rotation: err * r_true * room.rotation,
            ..room
        };
        let k = k();
        let found = guided_pose(
            (&fi, &fj),
            (&k, &k),
            (&di, &dj),
            Some((&room, &seen_from_j)),
            &[far_off],
            threshold(),
            &GuidedConfig::default(),
        )
        .expect("a pose");
        let (rot, tr) = pose_error(&found.best.j_from_i, &truth());
        assert!(found.best.from_manhattan, "{found:?}");
        assert!(rot < 1.0 && tr < 0.05, "{rot:.2}° {:.1} cm", tr * 100.0);
        // The other three quarter turns explain far fewer matches.
        assert!(found.runner_up * 3 < found.best.verified.len(), "{found:?}");
    }

    #[test]
    fn a_hypothesis_far_off_is_dropped_not_bent() {
        // 15° off (≈ 65 px here, beyond the first radius): no pose, or the right one — never
        // one the hypothesis bent the matches to.
        let (fi, fj, di, dj, _) = pair(0.0);
        let k = k();
        let off = Isometry3::from_parts(
            Translation3::new(0.8, -0.05, 0.15),
            UnitQuaternion::from_euler_angles(0.02, 0.44 + 15f64.to_radians(), -0.01),
        );
        let found = guided_pose(
            (&fi, &fj),
            (&k, &k),
            (&di, &dj),
            None,
            &[off],
            threshold(),
            &GuidedConfig::default(),
        );
        if let Some(p) = found {
            let (rot, tr) = pose_error(&p.best.j_from_i, &truth());
            assert!(rot < 1.0 && tr < 0.05, "{rot:.2}° {:.1} cm", tr * 100.0);
        }
    }

    #[test]
    fn views_that_do_not_overlap_get_no_pose() {
        // View j's keypoints moved to random places: the same descriptors (each with a dozen
        // twins), no geometry behind them. Even the true pose as the hypothesis must not
        // confirm itself.
        let (fi, mut fj, di, dj, _) = pair(0.0);
        let mut rng = SplitMix64::new(9);
        for p in &mut fj.pixels {
            *p = [5.0 + rng.unit() * 309.0, 5.0 + rng.unit() * 229.0];
        }
        let k = k();
        let rough = Isometry3::from_parts(
            Translation3::new(0.92, 0.0, 0.05),
            UnitQuaternion::from_euler_angles(0.02, 0.44 + 2f64.to_radians(), 0.01),
        );
        let room = ManhattanFrame {
            rotation: Rotation3::identity(),
            wall_support: 0.5,
            wall_normals: 100,
        };
        let seen_from_j = ManhattanFrame {
            rotation: truth().rotation.to_rotation_matrix(),
            ..room
        };
        let found = guided_pose(
            (&fi, &fj),
            (&k, &k),
            (&di, &dj),
            Some((&room, &seen_from_j)),
            &[truth(), rough],
            threshold(),
            &GuidedConfig::default(),
        );
        assert!(found.is_none(), "{found:?}");
    }

    #[test]
    fn matches_must_agree_with_both_views_depth() {
        // View j's depth broken into 8×8 blocks, each off by a random factor 0.6–1.5: the
        // pixels still fit the true pose, the depth no longer does. With the rule, most
        // matches go; without it (a tolerance of 10) they stay.
        let (fi, fj, di, mut dj, _) = pair(0.0);
        let true_dj = dj.clone();
        let mut rng = SplitMix64::new(4);
        let factors: Vec<f32> = (0..40 * 30)
            .map(|_| (0.6f64.ln() + rng.unit() * (1.5f64 / 0.6).ln()).exp() as f32)
            .collect();
        for v in 0..240 {
            for u in 0..320 {
                *dj.get_mut(u, v) *= factors[(v / 8) * 40 + u / 8];
            }
        }
        let k = k();
        let count = |depth_j: &DepthMap, agreement: f64| {
            let cfg = GuidedConfig {
                depth_agreement: agreement,
                ..GuidedConfig::default()
            };
            grown_hypotheses(
                (&fi, &fj),
                (&k, &k),
                (&di, depth_j),
                None,
                &[truth()],
                threshold(),
                &cfg,
            )
            .first()
            .map_or(0, |g| g.verified.len())
        };
        let (right, broken, unchecked) =
            (count(&true_dj, 0.15), count(&dj, 0.15), count(&dj, 10.0));
        assert!(right >= 80, "{right}");
        assert!(broken * 2 < right, "{broken} of {right}");
        assert!(unchecked * 10 > right * 7, "{unchecked} of {right}");
    }
}
