//! Joint refinement of every view (DESIGN §6b): a bundle adjustment whose points are anchored
//! on the predicted depth, with a per-view affine depth correction `d' = a·d + b` among the
//! unknowns.
//!
//! Unknowns: the poses `T_first_from_view` of views 1..n (view 0 fixes the frame), `ln a_i` and
//! `b_i` of every view, and one log-depth `ρ_t` per track along the ray of its reference
//! observation. Residuals (all robust, Huber):
//! - reprojection of the track's point into each other view that saw it (σ in pixels);
//! - depth priors: `ρ_t − ln(a_r·d_r + b_r)` in the reference view and
//!   `ln z_j − ln(a_j·d_j + b_j)` in every other view with a predicted depth (weak, see
//!   [`RefineConfig::depth_sigma`], so local warps of the monocular depth are absorbed by the
//!   track depths);
//! - gauge: `Σ_i ln((a_i·m_i + b_i)/m_i) = 0` at each view's median predicted depth `m_i` —
//!   the scene's metric scale is that of all views' predicted depth together, not the first
//!   view's alone; weak priors `b_i ~ N(0, σ_b·m_i)`, `ln a_i ~ N(0, σ_a)`.
//!
//! The normal equations are solved by Levenberg–Marquardt with the Schur complement on the
//! track depths (each is one scalar, so the point block is diagonal); Jacobians are central
//! differences of the residual blocks (≤ 17 parameters each). Poses are updated on the
//! manifold: `T ← T · Iso(τ, ω)`. At the solution the inverse of the same Schur complement
//! gives each pose's marginal covariance ([`pose_covariance`]), by which the
//! guard of [`crate::scene`] tells a move the matches allow from one they contradict
//! ([`move_mahalanobis`]).

use iternet_core::{Intrinsics, Pose};
use nalgebra::{DMatrix, DVector, Isometry3, Matrix6, Point3, Vector3};

/// One view's observation of a track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    pub view: usize,
    /// Pixel `(u, v)` in that view's photo.
    pub pixel: [f64; 2],
    /// The predicted depth at that pixel (m), when valid.
    pub depth: Option<f64>,
}

/// A 3-D point seen by several views; its position is parametrised by the depth along the
/// reference observation's ray (the reference must have a predicted depth).
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    pub reference: Observation,
    pub others: Vec<Observation>,
}

/// An affine correction of a view's predicted depth: `d' = scale · d + shift`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DepthCorrection {
    pub scale: f64,
    pub shift: f64,
}

impl DepthCorrection {
    pub const IDENTITY: DepthCorrection = DepthCorrection {
        scale: 1.0,
        shift: 0.0,
    };
    pub fn apply(&self, d: f64) -> f64 {
        self.scale * d + self.shift
    }
}

/// Settings of [`refine`].
#[derive(Debug, Clone, PartialEq)]
pub struct RefineConfig {
    /// Standard deviation of a reprojection (pixels).
    pub pixel_sigma: f64,
    /// Huber threshold of the normalised reprojection residual (in σ units).
    pub pixel_huber: f64,
    /// Standard deviation of a depth prior in log depth. Weak by default (1.0): the tracks'
    /// structure comes from triangulation where the views have parallax and the predicted
    /// depth sets the metric scale; measured on the Redwood photos with the bundled model's
    /// depth, σ = 0.1 bends the poses to the network's wrong depth shape (2.7° / 18 cm off for
    /// a 3° / 10 cm motion), σ = 1 gives 0.18° / 5 cm, the rest being the depth's scale error.
    pub depth_sigma: f64,
    /// Huber threshold of the normalised depth residual (in σ units).
    pub depth_huber: f64,
    /// A view's depth priors together weigh at most as much as this many independent ones:
    /// view v's σ is `depth_sigma · max(1, √(n_v / this))` for its `n_v` depth priors
    /// (`None`: `depth_sigma` for every prior). The network's depth error is a warp
    /// correlated over the photo, not independent per pixel, so a view with 2000 tracks does
    /// not know its depth better than one with 200 does — but at one σ for all, its priors
    /// outweigh the reprojections ten times as much and bend its pose to the warp. Measured
    /// with `examples/place_views` (bundled model's depth): the five Redwood photos 00000–00004
    /// (about 2000 priors per view) place 00004 0.58° / 4.7 cm off at σ = 1 for every prior and
    /// 0.20° / 2.7 cm at σ = 3, while the generated wide rooms RW (25–190 priors per view)
    /// drop from 9/18 to 6/18 views within 5° / 10 cm at σ = 5 for every prior.
    pub depth_prior_observations: Option<f64>,
    /// Prior standard deviation of each view's depth shift, as a fraction of the view's median
    /// depth.
    pub shift_sigma: f64,
    /// Prior standard deviation of each view's log depth scale.
    pub log_scale_sigma: f64,
    /// Estimate the per-view depth correction (else it stays the identity).
    pub estimate_correction: bool,
    /// After a first solve at [`Self::depth_sigma`], refit at the depth error the data show
    /// ([`depth_residual_spread`], clamped to `[min_depth_sigma, depth_sigma]`): accurate
    /// depth (a depth sensor, exact renders) then anchors the points tightly. Off by default:
    /// measured on the generated narrow rooms (`place_views` example), exact depth placed
    /// 17/18 views within 5° / 10 cm without it and 18/18 with it (estimates 0.02–0.08), the
    /// bundled model's depth 11/18 without and 9/18 with it (estimates 0.06–0.15) — its error
    /// is correlated over the image, which one σ per scene does not describe.
    pub adapt_depth_sigma: bool,
    pub min_depth_sigma: f64,
    /// Tracks that enter the estimate: triangulated to this log-depth error or better ...
    pub adapt_max_triangulation_error: f64,
    /// ... at least this many of them, else σ stays.
    pub adapt_min_tracks: usize,
    /// σ stays unless the estimate is below this: a prediction that far off is no shape
    /// prior, and where the views' baseline is short the solution leans on the prior (the
    /// Redwood photos: an estimate of 0.56 refitted gave 0.23° / 3.2 cm and 0.51° / 6.8 cm off
    /// `trajectory.log`, σ = 1 gives 0.07° / 2.4 cm and 0.18° / 5.1 cm).
    pub adapt_max_sigma: f64,
    pub max_iterations: usize,
}

/// The default of [`RefineConfig::depth_prior_observations`].
pub const DEPTH_PRIOR_OBSERVATIONS: f64 = 200.0;

impl Default for RefineConfig {
    fn default() -> Self {
        RefineConfig {
            pixel_sigma: 1.0,
            pixel_huber: 3.0,
            depth_sigma: 1.0,
            depth_huber: 2.0,
            depth_prior_observations: Some(DEPTH_PRIOR_OBSERVATIONS),
            shift_sigma: 0.1,
            log_scale_sigma: 0.5,
            estimate_correction: true,
            adapt_depth_sigma: false,
            min_depth_sigma: 0.01,
            adapt_max_triangulation_error: 0.05,
            adapt_min_tracks: 20,
            adapt_max_sigma: 0.25,
            max_iterations: 60,
        }
    }
}

/// Result of [`refine`].
#[derive(Debug, Clone)]
pub struct RefineResult {
    /// `T_first_from_view` per view (view 0 is the identity it was given).
    pub poses: Vec<Pose>,
    pub corrections: Vec<DepthCorrection>,
    /// Depth of each track along its reference ray (m).
    pub track_depths: Vec<f64>,
    /// Robust cost before and after.
    pub initial_cost: f64,
    pub final_cost: f64,
    pub iterations: usize,
}

/// The 3-D point of `track` in the world (first view) frame for a given depth.
pub fn track_point(track: &Track, depth: f64, poses: &[Pose], k: &[Intrinsics]) -> Point3<f64> {
    let r = &track.reference;
    poses[r.view] * ray_point(&k[r.view], r.pixel, depth)
}

/// The point at depth `z` on the ray through `pixel`.
pub fn ray_point(k: &Intrinsics, pixel: [f64; 2], z: f64) -> Point3<f64> {
    Point3::new(
        (pixel[0] - k.cx) / k.fx * z,
        (pixel[1] - k.cy) / k.fy * z,
        z,
    )
}

/// Projects a camera-frame point; `None` behind the camera.
pub fn project(k: &Intrinsics, p: &Point3<f64>) -> Option<[f64; 2]> {
    (p.z > 1e-6).then(|| [k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy])
}

/// Reprojection error (pixels) of every observation other than the reference, per view.
pub fn reprojection_errors(
    tracks: &[Track],
    depths: &[f64],
    poses: &[Pose],
    k: &[Intrinsics],
) -> Vec<Vec<f64>> {
    let mut out = vec![Vec::new(); poses.len()];
    each_reprojection(tracks, depths, poses, k, None, |reference, observer, e| {
        out[observer].push(e);
        // The reference view is charged too, so both ends of a match count.
        out[reference].push(e);
    });
    out
}

/// The reprojection errors of [`reprojection_errors`] that involve `view` only (the other
/// tracks are not evaluated).
pub fn view_reprojection_errors(
    tracks: &[Track],
    depths: &[f64],
    poses: &[Pose],
    k: &[Intrinsics],
    view: usize,
) -> Vec<f64> {
    let mut out = Vec::new();
    each_reprojection(tracks, depths, poses, k, Some(view), |_, _, e| out.push(e));
    out
}

/// Calls `f(reference view, observing view, error in pixels)` for every non-reference
/// observation (behind the camera: 1000 px), restricted to those involving `only`.
fn each_reprojection(
    tracks: &[Track],
    depths: &[f64],
    poses: &[Pose],
    k: &[Intrinsics],
    only: Option<usize>,
    mut f: impl FnMut(usize, usize, f64),
) {
    for (t, &d) in tracks.iter().zip(depths) {
        let r = t.reference.view;
        let involved = |o: &Observation| only.is_none_or(|v| v == r || v == o.view);
        if !t.others.iter().any(involved) {
            continue;
        }
        let x = track_point(t, d, poses, k);
        for o in t.others.iter().filter(|o| involved(o)) {
            let p = poses[o.view].inverse() * x;
            let e = project(&k[o.view], &p).map_or(1e3, |q| {
                ((q[0] - o.pixel[0]).powi(2) + (q[1] - o.pixel[1]).powi(2)).sqrt()
            });
            f(r, o.view, e);
        }
    }
}

/// The error of the predicted depth that the triangulated structure shows, after a
/// refinement under a weak depth prior (variance-component estimation, one component).
///
/// Only tracks whose rays meet at an angle `α` that determines their depth to better than
/// [`RefineConfig::adapt_max_triangulation_error`] in log depth (`σ_px / (f·α)`, with σ = one
/// pixel) take part: their refined depth is mostly triangulation, so `ln z − ln d'` (the
/// corrected prediction of the reference view) measures the prediction's error (plus a little
/// triangulation noise: the estimate errs on the weak side). Returns the robust spread
/// `1.4826 · median |ln z − ln d'|`, or `None` with fewer than
/// [`RefineConfig::adapt_min_tracks`] such tracks — short baselines (hand-held photos a
/// few centimetres apart) cannot tell, and comparing the views' predictions with each other
/// instead would see the network's error, which nearby views share, as agreement.
pub fn depth_residual_spread(
    tracks: &[Track],
    result: &RefineResult,
    k: &[Intrinsics],
    cfg: &RefineConfig,
) -> Option<f64> {
    let mut abs = Vec::new();
    for (t, &d) in tracks.iter().zip(&result.track_depths) {
        let r = &t.reference;
        let Some(pred) = r
            .depth
            .map(|p| result.corrections[r.view].apply(p))
            .filter(|&p| p > 1e-3)
        else {
            continue;
        };
        let x = track_point(t, d, &result.poses, k);
        let ray = |v: usize| (x - result.poses[v].translation.vector).coords.normalize();
        let from_reference = ray(r.view);
        let angle = t
            .others
            .iter()
            .map(|o| from_reference.angle(&ray(o.view)))
            .fold(0.0, f64::max);
        let error = 1.0 / (k[r.view].fx * angle.max(1e-9));
        if error <= cfg.adapt_max_triangulation_error && d > 1e-3 {
            abs.push((d.ln() - pred.ln()).abs());
        }
    }
    if abs.len() < cfg.adapt_min_tracks.max(1) {
        return None;
    }
    iternet_geometry::median(&abs).map(|m| 1.4826 * m)
}

/// Squared Mahalanobis distance of `candidate` from `pose` under `covariance` (of the update
/// `pose · Iso(τ, ω)`, as [`pose_covariance`]); `None` if it is singular.
pub fn move_mahalanobis(pose: &Pose, covariance: &Matrix6<f64>, candidate: &Pose) -> Option<f64> {
    let delta = pose.inverse() * candidate;
    let w = delta.rotation.scaled_axis();
    let t = delta.translation.vector;
    let d = nalgebra::Vector6::new(t.x, t.y, t.z, w.x, w.y, w.z);
    let info = covariance.try_inverse()?;
    Some((d.transpose() * info * d)[(0, 0)])
}

struct Layout {
    n: usize,
    /// The poses are given, not unknowns ([`refine_corrections`]).
    poses_fixed: bool,
}

impl Layout {
    /// Offset of view v's 6 pose parameters (views 1..n), unless the poses are fixed.
    fn pose(&self, v: usize) -> Option<usize> {
        (v > 0 && !self.poses_fixed).then(|| 6 * (v - 1))
    }
    fn pose_parameters(&self) -> usize {
        if self.poses_fixed {
            0
        } else {
            6 * (self.n - 1)
        }
    }
    /// Offset of view v's (ln a, b).
    fn correction(&self, v: usize) -> usize {
        self.pose_parameters() + 2 * v
    }
    fn cameras(&self) -> usize {
        self.pose_parameters() + 2 * self.n
    }
}

#[derive(Clone)]
struct State {
    poses: Vec<Pose>,
    log_a: Vec<f64>,
    b: Vec<f64>,
    rho: Vec<f64>,
    /// Median predicted depth of each view's observations (m): the scale of its shift
    /// prior and of the gauge.
    median_depth: Vec<f64>,
    /// σ of each view's depth priors (log depth; [`RefineConfig::depth_prior_observations`]).
    depth_sigma: Vec<f64>,
    /// Per view, an optional prior on its rotation `R_first_from_view` ([`RotationPrior`]).
    rotation_priors: Vec<Option<RotationPrior>>,
}

/// A prior on one view's rotation (`R_first_from_view`), e.g. from the Manhattan frames of
/// its photo and the first one ([`crate::manhattan`]): residual `log(R̂⁻¹ R) / σ`, Huber at
/// [`RotationPrior::HUBER`] σ so that a wrong frame pulls with bounded force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotationPrior {
    pub rotation: nalgebra::UnitQuaternion<f64>,
    /// σ (radians).
    pub sigma: f64,
}

impl RotationPrior {
    pub const HUBER: f64 = 2.0;

    fn residual(&self, pose: &Pose) -> Vector3<f64> {
        (self.rotation.inverse() * pose.rotation).scaled_axis() / self.sigma
    }
}

fn rotation_prior_cost(s: &State) -> f64 {
    s.rotation_priors
        .iter()
        .zip(&s.poses)
        .filter_map(|(p, pose)| {
            p.map(|p| huber_cost(p.residual(pose).norm(), RotationPrior::HUBER))
        })
        .sum()
}

fn perturb(pose: &Pose, d: &[f64]) -> Pose {
    pose * Isometry3::new(
        Vector3::new(d[0], d[1], d[2]),
        Vector3::new(d[3], d[4], d[5]),
    )
}

fn log_depth(a_log: f64, b: f64, d: f64) -> f64 {
    (a_log.exp() * d + b).max(1e-3).ln()
}

/// Residuals of one observation (2 reprojection, 1 depth prior if the view has depth), given
/// the reference pose, the observing pose, the observing view's correction and ρ.
#[allow(clippy::too_many_arguments)]
fn obs_residuals(
    track: &Track,
    o: &Observation,
    k: &[Intrinsics],
    pose_r: &Pose,
    pose_j: &Pose,
    (log_a_j, b_j, sigma_j): (f64, f64, f64),
    rho: f64,
    cfg: &RefineConfig,
) -> [f64; 3] {
    let r = &track.reference;
    let x = pose_r * ray_point(&k[r.view], r.pixel, rho.exp());
    let p = pose_j.inverse() * x;
    let kj = &k[o.view];
    // Behind the camera: a large but smooth residual pushes the point forward.
    let z = p.z.max(1e-3);
    let q = [kj.fx * p.x / z + kj.cx, kj.fy * p.y / z + kj.cy];
    let e_depth = match o.depth {
        Some(d) if d > 0.0 => (z.ln() - log_depth(log_a_j, b_j, d)) / sigma_j,
        _ => 0.0,
    };
    [
        (q[0] - o.pixel[0]) / cfg.pixel_sigma,
        (q[1] - o.pixel[1]) / cfg.pixel_sigma,
        e_depth,
    ]
}

fn huber_weight(e: f64, k: f64) -> f64 {
    if e <= k { 1.0 } else { k / e }
}

fn huber_cost(e: f64, k: f64) -> f64 {
    if e <= k {
        0.5 * e * e
    } else {
        k * (e - 0.5 * k)
    }
}

/// One residual block's linearisation: residual, Jacobians over the listed camera parameters
/// and over the track's ρ, and the robust weight of each residual row.
struct Block {
    r: Vec<f64>,
    w: Vec<f64>,
    cams: Vec<usize>,
    jc: Vec<Vec<f64>>, // per residual row, one value per entry of `cams`
    jp: Vec<f64>,      // per residual row
}

const H: f64 = 1e-6;

fn total_cost(tracks: &[Track], k: &[Intrinsics], s: &State, cfg: &RefineConfig) -> f64 {
    let mut c = 0.0;
    for (t, track) in tracks.iter().enumerate() {
        let r = &track.reference;
        let d = r.depth.expect("reference depth checked in refine");
        let e = (s.rho[t] - log_depth(s.log_a[r.view], s.b[r.view], d)) / s.depth_sigma[r.view];
        c += huber_cost(e.abs(), cfg.depth_huber);
        for o in &track.others {
            let res = obs_residuals(
                track,
                o,
                k,
                &s.poses[r.view],
                &s.poses[o.view],
                (s.log_a[o.view], s.b[o.view], s.depth_sigma[o.view]),
                s.rho[t],
                cfg,
            );
            c += huber_cost(res[0].hypot(res[1]), cfg.pixel_huber);
            c += huber_cost(res[2].abs(), cfg.depth_huber);
        }
    }
    c + prior_cost(s, cfg) + rotation_prior_cost(s)
}

/// Gauge and priors. The gauge keeps the scene's metric scale that of the predicted depth
/// over all views: `Σ_i ln((a_i·m_i + b_i) / m_i) = 0` at each view's median depth `m_i` (a
/// shared shift is a scale change for small baselines, so fixing `Σ ln a_i` alone lets the
/// shifts inflate the scene).
fn prior_residuals(s: &State, cfg: &RefineConfig) -> Vec<f64> {
    let n = s.b.len();
    let gauge: f64 = (0..n)
        .map(|v| {
            let m = s.median_depth[v];
            log_depth(s.log_a[v], s.b[v], m) - m.ln()
        })
        .sum();
    let mut r = vec![gauge * 100.0];
    for v in 0..n {
        r.push(s.b[v] / (cfg.shift_sigma * s.median_depth[v]));
        r.push(s.log_a[v] / cfg.log_scale_sigma);
    }
    r
}

fn prior_cost(s: &State, cfg: &RefineConfig) -> f64 {
    prior_residuals(s, cfg).iter().map(|r| 0.5 * r * r).sum()
}

/// Linearises every residual block at `s`.
fn linearise(
    tracks: &[Track],
    k: &[Intrinsics],
    s: &State,
    lay: &Layout,
    cfg: &RefineConfig,
) -> Vec<(usize, Block)> {
    let mut blocks = Vec::new();
    for (t, track) in tracks.iter().enumerate() {
        let r = &track.reference;
        let d = r.depth.expect("reference depth checked in refine");
        // Reference depth prior: depends on (ln a_r, b_r) and ρ.
        {
            let sigma = s.depth_sigma[r.view];
            let f = |la: f64, b: f64, rho: f64| (rho - log_depth(la, b, d)) / sigma;
            let (la, b, rho) = (s.log_a[r.view], s.b[r.view], s.rho[t]);
            let e = f(la, b, rho);
            let c0 = lay.correction(r.view);
            let mut cams = Vec::new();
            let mut jc = Vec::new();
            if cfg.estimate_correction {
                cams = vec![c0, c0 + 1];
                jc = vec![vec![
                    (f(la + H, b, rho) - f(la - H, b, rho)) / (2.0 * H),
                    (f(la, b + H, rho) - f(la, b - H, rho)) / (2.0 * H),
                ]];
            } else {
                jc.push(vec![]);
            }
            blocks.push((
                t,
                Block {
                    r: vec![e],
                    w: vec![huber_weight(e.abs(), cfg.depth_huber)],
                    cams,
                    jc,
                    jp: vec![1.0 / sigma],
                },
            ));
        }
        for o in &track.others {
            let (pr, pj) = (s.poses[r.view], s.poses[o.view]);
            let (la, b, rho) = (s.log_a[o.view], s.b[o.view], s.rho[t]);
            let sigma_j = s.depth_sigma[o.view];
            let eval = |pr: &Pose, pj: &Pose, la: f64, b: f64, rho: f64| {
                obs_residuals(track, o, k, pr, pj, (la, b, sigma_j), rho, cfg)
            };
            let r0 = eval(&pr, &pj, la, b, rho);
            let mut cams = Vec::new();
            let mut cols: Vec<[f64; 3]> = Vec::new();
            let diff = |a: [f64; 3], b: [f64; 3]| {
                [
                    (a[0] - b[0]) / (2.0 * H),
                    (a[1] - b[1]) / (2.0 * H),
                    (a[2] - b[2]) / (2.0 * H),
                ]
            };
            if let Some(off) = lay.pose(r.view) {
                for q in 0..6 {
                    let mut dp = [0.0; 6];
                    dp[q] = H;
                    let plus = eval(&perturb(&pr, &dp), &pj, la, b, rho);
                    dp[q] = -H;
                    let minus = eval(&perturb(&pr, &dp), &pj, la, b, rho);
                    cams.push(off + q);
                    cols.push(diff(plus, minus));
                }
            }
            if let Some(off) = lay.pose(o.view) {
                for q in 0..6 {
                    let mut dp = [0.0; 6];
                    dp[q] = H;
                    let plus = eval(&pr, &perturb(&pj, &dp), la, b, rho);
                    dp[q] = -H;
                    let minus = eval(&pr, &perturb(&pj, &dp), la, b, rho);
                    cams.push(off + q);
                    cols.push(diff(plus, minus));
                }
            }
            if cfg.estimate_correction && o.depth.is_some() {
                let c0 = lay.correction(o.view);
                cams.push(c0);
                cols.push(diff(
                    eval(&pr, &pj, la + H, b, rho),
                    eval(&pr, &pj, la - H, b, rho),
                ));
                cams.push(c0 + 1);
                cols.push(diff(
                    eval(&pr, &pj, la, b + H, rho),
                    eval(&pr, &pj, la, b - H, rho),
                ));
            }
            let jrho = diff(
                eval(&pr, &pj, la, b, rho + H),
                eval(&pr, &pj, la, b, rho - H),
            );
            let wp = huber_weight(r0[0].hypot(r0[1]), cfg.pixel_huber);
            let wd = huber_weight(r0[2].abs(), cfg.depth_huber);
            let jc = (0..3)
                .map(|row| cols.iter().map(|c| c[row]).collect())
                .collect();
            blocks.push((
                t,
                Block {
                    r: r0.to_vec(),
                    w: vec![wp, wp, wd],
                    cams,
                    jc,
                    jp: jrho.to_vec(),
                },
            ));
        }
    }
    blocks
}

/// The Gauss–Newton normal equations at `s`: the camera block (poses, corrections), the
/// gradient, and per track its coupling to the cameras, its (scalar) Hessian and gradient.
struct NormalEquations {
    hcc: DMatrix<f64>,
    gc: DVector<f64>,
    hpc: Vec<DVector<f64>>,
    hpp: Vec<f64>,
    gp: Vec<f64>,
}

fn normal_equations(
    tracks: &[Track],
    intrinsics: &[Intrinsics],
    s: &State,
    lay: &Layout,
    cfg: &RefineConfig,
) -> NormalEquations {
    let n = s.poses.len();
    let nc = lay.cameras();
    let blocks = linearise(tracks, intrinsics, s, lay, cfg);
    let nt = tracks.len();
    let mut hcc = DMatrix::<f64>::zeros(nc, nc);
    let mut gc = DVector::<f64>::zeros(nc);
    let mut hpc = vec![DVector::<f64>::zeros(nc); nt];
    let mut hpp = vec![0.0; nt];
    let mut gp = vec![0.0; nt];
    for (t, b) in &blocks {
        for row in 0..b.r.len() {
            let (w, r, jp) = (b.w[row], b.r[row], b.jp[row]);
            let jc = &b.jc[row];
            for (a, &ia) in b.cams.iter().enumerate() {
                gc[ia] += w * jc[a] * r;
                hpc[*t][ia] += w * jp * jc[a];
                for (c, &ic) in b.cams.iter().enumerate() {
                    hcc[(ia, ic)] += w * jc[a] * jc[c];
                }
            }
            hpp[*t] += w * jp * jp;
            gp[*t] += w * jp * r;
        }
    }
    // Priors (linear or nearly: exact Jacobians).
    {
        let pr = prior_residuals(s, cfg);
        let mut rows: Vec<(f64, Vec<(usize, f64)>)> = Vec::new();
        if cfg.estimate_correction {
            // The gauge row: ∂/∂ln a and ∂/∂b of 100·ln(a·m + b); the priors are linear.
            let mut gauge_row = Vec::new();
            for v in 0..n {
                let m = s.median_depth[v];
                let a_m = s.log_a[v].exp() * m;
                let corrected = a_m + s.b[v];
                let (d_log_a, d_b) = if corrected > 1e-3 {
                    (100.0 * a_m / corrected, 100.0 / corrected)
                } else {
                    (0.0, 0.0) // clamped in `log_depth`
                };
                gauge_row.push((lay.correction(v), d_log_a));
                gauge_row.push((lay.correction(v) + 1, d_b));
            }
            rows.push((pr[0], gauge_row));
            for v in 0..n {
                rows.push((
                    pr[1 + 2 * v],
                    vec![(
                        lay.correction(v) + 1,
                        1.0 / (cfg.shift_sigma * s.median_depth[v]),
                    )],
                ));
                rows.push((
                    pr[2 + 2 * v],
                    vec![(lay.correction(v), 1.0 / cfg.log_scale_sigma)],
                ));
            }
        } else {
            // Keep the (unused) correction parameters well-posed.
            for v in 0..n {
                rows.push((0.0, vec![(lay.correction(v), 1.0)]));
                rows.push((0.0, vec![(lay.correction(v) + 1, 1.0)]));
            }
        }
        for (r, js) in rows {
            for &(a, ja) in &js {
                gc[a] += ja * r;
                for &(c, jcv) in &js {
                    hcc[(a, c)] += ja * jcv;
                }
            }
        }
    }
    // Rotation priors: numeric Jacobians over the view's six pose parameters.
    for v in 1..n {
        let (Some(prior), Some(off)) = (s.rotation_priors[v], lay.pose(v)) else {
            continue;
        };
        let r0 = prior.residual(&s.poses[v]);
        let w = huber_weight(r0.norm(), RotationPrior::HUBER);
        let mut jac = nalgebra::Matrix3x6::<f64>::zeros();
        for q in 0..6 {
            let mut dp = [0.0; 6];
            dp[q] = H;
            let plus = prior.residual(&perturb(&s.poses[v], &dp));
            dp[q] = -H;
            let minus = prior.residual(&perturb(&s.poses[v], &dp));
            jac.set_column(q, &((plus - minus) / (2.0 * H)));
        }
        for a in 0..6 {
            gc[off + a] += w * jac.column(a).dot(&r0);
            for c in 0..6 {
                hcc[(off + a, off + c)] += w * jac.column(a).dot(&jac.column(c));
            }
        }
    }
    NormalEquations {
        hcc,
        gc,
        hpc,
        hpp,
        gp,
    }
}

/// The tracks [`refine`] uses: those whose reference observation has a depth.
fn usable_tracks(tracks: &[Track]) -> Vec<Track> {
    tracks
        .iter()
        .filter(|t| t.reference.depth.is_some_and(|d| d > 0.0))
        .cloned()
        .collect()
}

/// Median predicted depth of each view's observations (m), at least 0.1.
fn median_depths(tracks: &[Track], n: usize) -> Vec<f64> {
    (0..n)
        .map(|v| {
            let d: Vec<f64> = tracks
                .iter()
                .flat_map(|t| std::iter::once(&t.reference).chain(&t.others))
                .filter(|o| o.view == v)
                .filter_map(|o| o.depth)
                .collect();
            iternet_geometry::median(&d).unwrap_or(1.0).max(0.1)
        })
        .collect()
}

/// σ of each view's depth priors: [`RefineConfig::depth_sigma`], loosened for a view with more
/// than [`RefineConfig::depth_prior_observations`] priors so that together they weigh as much
/// as that many.
fn view_depth_sigmas(tracks: &[Track], n: usize, cfg: &RefineConfig) -> Vec<f64> {
    let mut count = vec![0usize; n];
    for o in tracks
        .iter()
        .flat_map(|t| std::iter::once(&t.reference).chain(&t.others))
    {
        if o.depth.is_some_and(|d| d > 0.0) && o.view < n {
            count[o.view] += 1;
        }
    }
    count
        .iter()
        .map(|&c| match cfg.depth_prior_observations {
            Some(cap) if cap > 0.0 => cfg.depth_sigma * (c as f64 / cap).sqrt().max(1.0),
            _ => cfg.depth_sigma,
        })
        .collect()
}

/// The marginal covariance of each view's pose update `T · Iso(τ, ω)` (τ in m, ω in rad) at
/// the solution `result` of [`refine`] on the same `tracks` and `cfg`: the inverse of the Schur
/// complement of the normal equations on the track depths (Gauss–Newton, Huber weights,
/// residuals in units of their σ). `None` for view 0 (it fixes the frame) or when the system
/// is singular.
pub fn pose_covariance(
    tracks: &[Track],
    intrinsics: &[Intrinsics],
    result: &RefineResult,
    cfg: &RefineConfig,
) -> Vec<Option<Matrix6<f64>>> {
    let tracks = usable_tracks(tracks);
    let n = result.poses.len();
    let lay = Layout {
        n,
        poses_fixed: false,
    };
    let s = State {
        poses: result.poses.clone(),
        log_a: result.corrections.iter().map(|c| c.scale.ln()).collect(),
        b: result.corrections.iter().map(|c| c.shift).collect(),
        rho: result.track_depths.iter().map(|d| d.ln()).collect(),
        median_depth: median_depths(&tracks, n),
        depth_sigma: view_depth_sigmas(&tracks, n, cfg),
        rotation_priors: vec![None; n],
    };
    let ne = normal_equations(&tracks, intrinsics, &s, &lay, cfg);
    let mut schur = ne.hcc.clone();
    for (c, &h) in ne.hpc.iter().zip(&ne.hpp) {
        if h > 1e-12 {
            schur -= c * c.transpose() / h;
        }
    }
    let Some(inv) = schur.try_inverse() else {
        return vec![None; n];
    };
    (0..n)
        .map(|v| {
            lay.pose(v)
                .map(|o| Matrix6::from_fn(|r, c| inv[(o + r, o + c)]))
        })
        .collect()
}

/// Refines poses, per-view depth corrections and track depths jointly (see the module doc).
/// `poses[0]` is kept fixed; tracks whose reference has no depth are ignored.
pub fn refine(
    tracks: &[Track],
    intrinsics: &[Intrinsics],
    initial_poses: &[Pose],
    cfg: &RefineConfig,
) -> RefineResult {
    refine_with_rotation_priors(tracks, intrinsics, initial_poses, &[], cfg)
}

/// The per-view depth corrections and track depths that agree best with `tracks` seen from
/// the given `poses`, which stay as they are (the same residuals and priors as [`refine`],
/// every depth prior at `cfg.depth_sigma`: [`RefineConfig::depth_prior_observations`] is not
/// applied). Issue #10's per-view depth alignment: the poses come from a solve whose depth
/// priors are loosened where they are many, the correction that fusion applies from this one.
pub fn refine_corrections(
    tracks: &[Track],
    intrinsics: &[Intrinsics],
    poses: &[Pose],
    cfg: &RefineConfig,
) -> RefineResult {
    let one_sigma = RefineConfig {
        depth_prior_observations: None,
        ..cfg.clone()
    };
    solve(tracks, intrinsics, poses, &[], &one_sigma, true)
}

/// [`refine`] with a prior on the rotation of some views (`priors[v]`, missing = none).
pub fn refine_with_rotation_priors(
    tracks: &[Track],
    intrinsics: &[Intrinsics],
    initial_poses: &[Pose],
    priors: &[Option<RotationPrior>],
    cfg: &RefineConfig,
) -> RefineResult {
    solve(tracks, intrinsics, initial_poses, priors, cfg, false)
}

fn solve(
    tracks: &[Track],
    intrinsics: &[Intrinsics],
    initial_poses: &[Pose],
    priors: &[Option<RotationPrior>],
    cfg: &RefineConfig,
    poses_fixed: bool,
) -> RefineResult {
    let n = initial_poses.len();
    let tracks = usable_tracks(tracks);
    let lay = Layout { n, poses_fixed };
    let nc = lay.cameras();
    let mut s = State {
        poses: initial_poses.to_vec(),
        log_a: vec![0.0; n],
        b: vec![0.0; n],
        rho: tracks
            .iter()
            .map(|t| t.reference.depth.unwrap_or(1.0).ln())
            .collect(),
        median_depth: median_depths(&tracks, n),
        depth_sigma: view_depth_sigmas(&tracks, n, cfg),
        rotation_priors: (0..n).map(|v| priors.get(v).copied().flatten()).collect(),
    };
    let initial_cost = total_cost(&tracks, intrinsics, &s, cfg);
    let mut cost = initial_cost;
    let mut lambda = 1e-3;
    let mut iterations = 0;
    for _ in 0..cfg.max_iterations {
        iterations += 1;
        let NormalEquations {
            hcc,
            gc,
            hpc,
            hpp,
            gp,
        } = normal_equations(&tracks, intrinsics, &s, &lay, cfg);
        let nt = tracks.len();
        let mut improved = false;
        for _attempt in 0..10 {
            // Schur complement on the (scalar) track depths.
            let mut s_mat = hcc.clone();
            for i in 0..nc {
                s_mat[(i, i)] += lambda * hcc[(i, i)].max(1e-9) + 1e-12;
            }
            let mut rhs = -gc.clone();
            let hpp_d: Vec<f64> = hpp.iter().map(|h| h * (1.0 + lambda) + 1e-12).collect();
            for t in 0..nt {
                let inv = 1.0 / hpp_d[t];
                s_mat -= &hpc[t] * hpc[t].transpose() * inv;
                rhs += &hpc[t] * (gp[t] * inv);
            }
            let Some(chol) = s_mat.clone().cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let dc = chol.solve(&rhs);
            let mut trial = s.clone();
            for v in 1..n {
                if let Some(off) = lay.pose(v) {
                    let d: Vec<f64> = (0..6).map(|q| dc[off + q]).collect();
                    trial.poses[v] = perturb(&s.poses[v], &d);
                }
            }
            if cfg.estimate_correction {
                for v in 0..n {
                    trial.log_a[v] += dc[lay.correction(v)];
                    trial.b[v] += dc[lay.correction(v) + 1];
                }
            }
            for t in 0..nt {
                let dp = (-gp[t] - hpc[t].dot(&dc)) / hpp_d[t];
                trial.rho[t] += dp;
            }
            let c = total_cost(&tracks, intrinsics, &trial, cfg);
            if c.is_finite() && c < cost {
                let rel = (cost - c) / cost.max(1e-12);
                s = trial;
                cost = c;
                lambda = (lambda * 0.3).max(1e-9);
                improved = rel > 1e-7;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    RefineResult {
        poses: s.poses,
        corrections: s
            .log_a
            .iter()
            .zip(&s.b)
            .map(|(la, b)| DepthCorrection {
                scale: la.exp(),
                shift: *b,
            })
            .collect(),
        track_depths: s.rho.iter().map(|r| r.exp()).collect(),
        initial_cost,
        final_cost: cost,
        iterations,
    }
}

/// A synthetic three-view scene for the tests of this crate.
#[cfg(test)]
pub(crate) mod testing {
    use super::*;
    use iternet_geometry::SplitMix64;
    use nalgebra::{Translation3, UnitQuaternion};

    /// Per-view (scale, shift) errors of the predicted depth in the tests' scenes (scales with
    /// geometric mean 1).
    pub(crate) const AFFINE_ERRORS: [(f64, f64); 3] =
        [(1.1, 0.0), (0.95, 0.1), (1.0 / (1.1 * 0.95), -0.1)];

    pub(crate) fn uniform(rng: &mut SplitMix64, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (rng.next_u64() as f64 / u64::MAX as f64)
    }

    /// `truth` with every view but the first moved by `offset` (in its own frame).
    pub(crate) fn offset_poses(truth: &[Pose], offset: Isometry3<f64>) -> Vec<Pose> {
        truth
            .iter()
            .enumerate()
            .map(|(i, p)| if i == 0 { *p } else { p * offset })
            .collect()
    }

    /// Each recovered correction within 0.03 of its scale and 0.1 m of its shift.
    pub(crate) fn assert_corrections(found: &[DepthCorrection], expected: &[(f64, f64)]) {
        for (v, (c, &(a, b))) in found.iter().zip(expected).enumerate() {
            assert!(
                (c.scale - a).abs() < 0.03,
                "view {v}: scale {} vs {a}",
                c.scale
            );
            assert!(
                (c.shift - b).abs() < 0.1,
                "view {v}: shift {} vs {b}",
                c.shift
            );
        }
    }

    /// Three views of a random room-sized point set; each view's "predicted" depth is the
    /// true depth under its own affine error (scales with geometric mean 1), times
    /// `1 + noise · U(−1, 1)`.
    pub(crate) fn scene(
        corrections: &[(f64, f64)],
        noise: f64,
    ) -> (Vec<Track>, Vec<Intrinsics>, Vec<Pose>) {
        let k = Intrinsics::from_horizontal_fov(320, 240, 60f64.to_radians());
        let truth = vec![
            Pose::identity(),
            Isometry3::from_parts(
                Translation3::new(0.25, 0.02, 0.05),
                UnitQuaternion::from_euler_angles(0.01, -0.12, 0.02),
            ),
            Isometry3::from_parts(
                Translation3::new(0.5, -0.03, 0.1),
                UnitQuaternion::from_euler_angles(-0.02, -0.22, 0.01),
            ),
        ];
        let mut rng = SplitMix64::new(7);
        let mut tracks = Vec::new();
        while tracks.len() < 150 {
            let x = Point3::new(
                uniform(&mut rng, -1.5, 2.0),
                uniform(&mut rng, -1.0, 1.0),
                uniform(&mut rng, 2.0, 5.0),
            );
            let mut obs = Vec::new();
            for (v, pose) in truth.iter().enumerate() {
                let p = pose.inverse() * x;
                let Some(q) = project(&k, &p) else { continue };
                if q[0] < 0.0 || q[1] < 0.0 || q[0] > 319.0 || q[1] > 239.0 {
                    continue;
                }
                let (a, b) = corrections[v];
                let noisy = p.z * (1.0 + noise * uniform(&mut rng, -1.0, 1.0));
                // predicted = (true - b) / a, so that a·predicted + b = true.
                obs.push(Observation {
                    view: v,
                    pixel: [q[0] + 0.3 * uniform(&mut rng, -1.0, 1.0), q[1]],
                    depth: Some((noisy - b) / a),
                });
            }
            if obs.len() >= 2 {
                tracks.push(Track {
                    reference: obs[0],
                    others: obs[1..].to_vec(),
                });
            }
        }
        (tracks, vec![k; 3], truth)
    }
}

#[cfg(test)]
mod tests {
    use super::testing::{AFFINE_ERRORS, assert_corrections, offset_poses, scene};
    use super::*;
    use iternet_geometry::rigid::pose_error;
    use nalgebra::UnitQuaternion;

    #[test]
    fn recovers_poses_and_depth_corrections() {
        let (tracks, k, truth) = scene(&AFFINE_ERRORS, 0.02);
        // Start from poses 3° / 15 cm off.
        let start = offset_poses(
            &truth,
            Isometry3::new(
                Vector3::new(0.1, -0.05, 0.1),
                Vector3::new(0.03, 0.04, -0.02),
            ),
        );
        let r = refine(&tracks, &k, &start, &RefineConfig::default());
        assert!(r.final_cost < r.initial_cost);
        for (v, truth) in truth.iter().enumerate().skip(1) {
            let (rot, tr) = pose_error(&r.poses[v], truth);
            assert!(rot < 0.3 && tr < 0.02, "view {v}: {rot}° {tr} m");
        }
        assert_corrections(&r.corrections, &AFFINE_ERRORS);
    }

    /// Photos a few centimetres apart (the Redwood photos: 5–10 cm), 2000 tracks each, and a
    /// predicted depth tilted across the photo, which no affine correction absorbs. At one σ
    /// for every prior the 2000 priors turn the views towards the tilt (0.03°; measured with
    /// a depth ±30 % at the edges); weighed as 200, the reprojections hold them (0.002°).
    #[test]
    fn many_depth_priors_of_a_warped_depth_do_not_bend_the_poses() {
        use super::testing::uniform;
        use nalgebra::Translation3;
        let k = Intrinsics::from_horizontal_fov(640, 480, 60f64.to_radians());
        let truth = [
            Pose::identity(),
            Isometry3::from_parts(
                Translation3::new(0.05, 0.0, 0.01),
                UnitQuaternion::from_euler_angles(0.0, -0.015, 0.0),
            ),
            Isometry3::from_parts(
                Translation3::new(0.10, 0.01, 0.02),
                UnitQuaternion::from_euler_angles(0.005, -0.03, 0.0),
            ),
        ];
        // The predicted depth 30 % too near at the left edge and 30 % too far at the right.
        let warp = |q: [f64; 2]| 1.0 + 0.3 * (q[0] / 320.0 - 1.0);
        let mut rng = iternet_geometry::SplitMix64::new(11);
        let mut tracks = Vec::new();
        while tracks.len() < 2000 {
            let x = Point3::new(
                uniform(&mut rng, -1.5, 1.5),
                uniform(&mut rng, -1.0, 1.0),
                uniform(&mut rng, 1.5, 4.0),
            );
            let obs: Vec<Observation> = truth
                .iter()
                .enumerate()
                .filter_map(|(v, pose)| {
                    let p = pose.inverse() * x;
                    let q = project(&k, &p)?;
                    let inside = (0.0..639.0).contains(&q[0]) && (0.0..479.0).contains(&q[1]);
                    inside.then(|| Observation {
                        view: v,
                        pixel: [
                            q[0] + 0.3 * uniform(&mut rng, -1.0, 1.0),
                            q[1] + 0.3 * uniform(&mut rng, -1.0, 1.0),
                        ],
                        depth: Some(p.z * warp(q)),
                    })
                })
                .collect();
            if obs.len() == truth.len() {
                tracks.push(Track {
                    reference: obs[0],
                    others: obs[1..].to_vec(),
                });
            }
        }
        let ks = vec![k; 3];
        let solve = |cap: Option<f64>| {
            let cfg = RefineConfig {
                depth_prior_observations: cap,
                ..RefineConfig::default()
            };
            let r = refine(&tracks, &ks, &truth, &cfg);
            pose_error(&r.poses[2], &truth[2])
        };
        let (rot_all, tr_all) = solve(None);
        let (rot_capped, tr_capped) = solve(Some(DEPTH_PRIOR_OBSERVATIONS));
        eprintln!(
            "one σ for all: {rot_all:.3}° {:.2} cm; capped: {rot_capped:.3}° {:.2} cm",
            tr_all * 100.0,
            tr_capped * 100.0
        );
        assert!(
            rot_capped < 0.3 * rot_all && tr_capped < 1.1 * tr_all,
            "capped {rot_capped}° {tr_capped} m vs one σ for all {rot_all}° {tr_all} m"
        );
    }

    #[test]
    fn corrections_refitted_with_the_poses_held_recover_scale_and_shift() {
        let (tracks, k, truth) = scene(&AFFINE_ERRORS, 0.02);
        // The poses 1° / 3 cm off: they must come back exactly as given.
        let held = offset_poses(
            &truth,
            Isometry3::new(Vector3::new(0.03, 0.0, 0.0), Vector3::new(0.0, 0.017, 0.0)),
        );
        let r = refine_corrections(&tracks, &k, &held, &RefineConfig::default());
        assert_eq!(r.poses, held);
        let at_truth = refine_corrections(&tracks, &k, &truth, &RefineConfig::default());
        assert_corrections(&at_truth.corrections, &AFFINE_ERRORS);
    }

    #[test]
    fn depth_spread_measures_the_depth_error() {
        // U(−e, e) has a standard deviation of e / √3.
        for noise in [0.0, 0.03, 0.1] {
            let (tracks, k, truth) = scene(&AFFINE_ERRORS, noise);
            let r = refine(&tracks, &k, &truth, &RefineConfig::default());
            let spread =
                depth_residual_spread(&tracks, &r, &k, &RefineConfig::default()).expect("depths");
            let expected = noise / 3f64.sqrt();
            assert!(
                (spread - expected).abs() < 0.3 * expected + 0.008,
                "noise {noise}: spread {spread}, expected {expected}"
            );
        }
    }

    #[test]
    fn covariance_admits_the_truth_and_refuses_a_slide() {
        let (tracks, k, truth) = scene(&AFFINE_ERRORS, 0.02);
        let r = refine(&tracks, &k, &truth, &RefineConfig::default());
        let covariance = pose_covariance(&tracks, &k, &r, &RefineConfig::default());
        assert!(covariance[0].is_none(), "view 0 fixes the frame");
        for (v, true_pose) in truth.iter().enumerate().skip(1) {
            let cov = covariance[v].expect("covariance");
            let to_truth = move_mahalanobis(&r.poses[v], &cov, true_pose).unwrap();
            assert!(to_truth < 25.0, "view {v}: truth at d² {to_truth}");
            // What an ICP on warped depth does: 2° and 10 cm the matches do not allow.
            let slide = r.poses[v]
                * Isometry3::new(Vector3::new(0.1, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.035));
            let d2 = move_mahalanobis(&r.poses[v], &cov, &slide).unwrap();
            assert!(d2 > 100.0, "view {v}: slide at d² {d2}");
        }
    }

    /// A view seen by few tracks with monocular-like depth (10 % noise): the joint refinement
    /// alone lets its rotation slide; a correct rotation prior holds it, and a wrong one (10°
    /// off) pulls with bounded force (Huber), not all the way.
    #[test]
    fn a_rotation_prior_holds_a_weakly_observed_view() {
        let (mut tracks, k, truth) = scene(&[(1.0, 0.0); 3], 0.1);
        let mut kept = 0;
        let mut rng = iternet_geometry::SplitMix64::new(5);
        for t in &mut tracks {
            t.others.retain(|o| {
                o.view != 2 || {
                    kept += 1;
                    kept <= 10
                }
            });
            // Keypoints of a noisy photo: ±2 px.
            for o in t.others.iter_mut().filter(|o| o.view == 2) {
                o.pixel[0] += 4.0 * (rng.unit() - 0.5);
                o.pixel[1] += 4.0 * (rng.unit() - 0.5);
            }
        }
        tracks.retain(|t| !t.others.is_empty());
        let start = truth.clone();
        let cfg = RefineConfig::default();
        let free = refine(&tracks, &k, &start, &cfg);
        let prior = |r: UnitQuaternion<f64>| {
            let mut p = vec![None; 3];
            p[2] = Some(RotationPrior {
                rotation: r,
                sigma: 1f64.to_radians(),
            });
            p
        };
        let held =
            refine_with_rotation_priors(&tracks, &k, &start, &prior(truth[2].rotation), &cfg);
        let wrong =
            truth[2].rotation * UnitQuaternion::from_euler_angles(0.0, 10f64.to_radians(), 0.0);
        let pulled = refine_with_rotation_priors(&tracks, &k, &start, &prior(wrong), &cfg);
        let err = |r: &RefineResult| pose_error(&r.poses[2], &truth[2]).0;
        eprintln!(
            "free {:.3}° held {:.3}° wrong prior {:.3}°",
            err(&free),
            err(&held),
            err(&pulled)
        );
        // Measured: free 0.91°, held 0.66°, wrong prior 2.34°.
        assert!(
            err(&held) < 0.8 * err(&free),
            "{} vs {}",
            err(&held),
            err(&free)
        );
        assert!(err(&pulled) < 4.0, "{}", err(&pulled));
    }
}
