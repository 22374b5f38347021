//! The ICP loop shared by every registration method (Open3D-style: a method object decides
//! correspondences and the transform estimate; the loop, convergence test and result type are
//! common, so baselines and IterNet are compared under one interface).

use crate::RegisterError;
use iternet_core::{PointCloud, Pose};
use iternet_geometry::rigid::fit_rigid;
use iternet_geometry::spatial::{LabelIndex, PointIndex};
use nalgebra::{Isometry3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6};
use rayon::prelude::*;
use std::collections::VecDeque;
use std::sync::OnceLock;

/// Registration method.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// Position + colour + label (paper Eq. (6)–(7)): same-label candidates within the gate,
    /// best by `‖Δxyz‖² + w1 ‖Δrgb‖²`, Kabsch.
    SevenD,
    /// Position + colour, no semantic term (the "global without semantics" baseline).
    ColorOnly,
    /// Nearest neighbour in 3D, Kabsch (standard point-to-point ICP).
    PointToPoint,
    /// Nearest neighbour in 3D, linearised point-to-plane (needs target normals).
    PointToPlane,
}

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Method::SevenD => "7d",
            Method::ColorOnly => "color-only",
            Method::PointToPoint => "point-to-point",
            Method::PointToPlane => "point-to-plane",
        }
    }
}

/// ICP settings (DESIGN §6 constants by default).
#[derive(Debug, Clone, PartialEq)]
pub struct IcpConfig {
    /// Correspondence gate (m).
    pub max_distance: f32,
    /// Colour weight (rgb in [0, 1]).
    pub w1: f32,
    /// Semantic weight; with the gate it makes the 7D search a same-label search.
    pub w2: f32,
    pub max_iterations: usize,
    /// Stop when an iteration moves the estimate by less than this (rad and m).
    pub epsilon: f64,
    /// Minimum number of correspondences for a fit.
    pub min_correspondences: usize,
    /// Coarse gates (m) run to convergence before the final `max_distance`, so that motions
    /// beyond the 5 cm gate converge; coarse stages match each point to its nearest neighbour
    /// (of the same label for the 7D method), the final stage uses the exact metric.
    pub coarse_gates: Vec<f32>,
    /// Iteration cap and convergence threshold of each coarse stage.
    pub coarse_iterations: usize,
    pub coarse_epsilon: f64,
    /// Iterations of the final full-resolution pass once the exact metric has converged on a
    /// sub-sample of the source.
    pub polish_iterations: usize,
    /// The 7D method's exact-metric stages estimate each update point-to-plane on its 7D
    /// correspondences (the target's normals; Chen & Medioni 1992) instead of point-to-point
    /// Kabsch, which creeps along planes and stops short. Needs a target prepared with
    /// [`Target::for_config`].
    pub plane_polish: bool,
}

impl Default for IcpConfig {
    fn default() -> Self {
        IcpConfig {
            max_distance: 0.05,
            w1: 0.1,
            w2: 10.0,
            max_iterations: 60,
            epsilon: 1e-5,
            min_correspondences: 30,
            coarse_gates: vec![0.4, 0.2, 0.1],
            coarse_iterations: 10,
            coarse_epsilon: 1e-4,
            polish_iterations: 1,
            plane_polish: true,
        }
    }
}

/// The outcome of a registration (Open3D's `RegistrationResult`).
#[derive(Debug, Clone)]
pub struct RegistrationResult {
    /// `T_target_from_source`.
    pub transformation: Pose,
    /// Fraction of source points with a correspondence at the end.
    pub fitness: f64,
    /// RMS 3D distance of the final correspondences (m).
    pub inlier_rmse: f64,
    pub correspondences: usize,
    pub iterations: usize,
    pub converged: bool,
    /// The loop stopped early because the pose left the region the caller's leash allows
    /// ([`register_leashed`]); `transformation` is the first pose outside it.
    pub left_leash: bool,
}

/// A target prepared once for repeated queries.
pub struct Target<'a> {
    cloud: &'a PointCloud,
    /// The method it was prepared for.
    method: Method,
    index: PointIndex,
    labels: Option<LabelIndex>,
    /// Present when the method needs normals; the cloud's own, or estimated on first use
    /// (a leashed or converged loop that never reaches its point-to-plane stage never pays
    /// for them).
    normals: Option<OnceLock<Vec<Vector3<f32>>>>,
}

impl<'a> Target<'a> {
    /// Indexes `cloud` for `method` under the default [`IcpConfig`] (normals, estimated if
    /// absent, for point-to-plane and for the 7D method's point-to-plane polish).
    pub fn new(cloud: &'a PointCloud, method: Method) -> Self {
        Self::for_config(cloud, method, &IcpConfig::default())
    }

    /// Indexes `cloud` for `method` under `cfg`: with normals for point-to-plane, and for the
    /// 7D method when `cfg.plane_polish` asks for them.
    pub fn for_config(cloud: &'a PointCloud, method: Method, cfg: &IcpConfig) -> Self {
        let with_normals =
            method == Method::PointToPlane || (method == Method::SevenD && cfg.plane_polish);
        let labels =
            matches!(method, Method::SevenD).then(|| LabelIndex::new(&cloud.points, &cloud.labels));
        Target {
            cloud,
            method,
            index: PointIndex::new(&cloud.points),
            labels,
            normals: with_normals.then(OnceLock::new),
        }
    }

    /// The target's normals, when it was prepared for them: the cloud's own, else estimated
    /// (16 neighbours, oriented towards the cloud's centroid) the first time they are asked for.
    fn normals(&self) -> Option<&[Vector3<f32>]> {
        let cell = self.normals.as_ref()?;
        if let Some(n) = &self.cloud.normals {
            return Some(n);
        }
        Some(cell.get_or_init(|| {
            let cloud = self.cloud;
            let centroid = cloud
                .points
                .iter()
                .fold(Vector3::zeros(), |a, p| a + p.coords)
                / cloud.len().max(1) as f32;
            iternet_geometry::normals::estimate_normals(cloud, 16, Point3::from(centroid))
        }))
    }
}

impl Target<'_> {
    /// The method this target was prepared for.
    pub fn method(&self) -> Method {
        self.method
    }

    /// Whether the target holds what `method` needs: the per-label index for 7D, normals for
    /// point-to-plane (the other methods need only the spatial index every target has).
    pub fn supports(&self, method: Method) -> bool {
        match method {
            Method::SevenD => self.labels.is_some(),
            Method::PointToPlane => self.normals.is_some(),
            Method::ColorOnly | Method::PointToPoint => true,
        }
    }
}

/// Finds the correspondence of one (transformed) source point.
fn correspond(
    t: &Target,
    p: &Point3<f32>,
    color: [u8; 3],
    label: u8,
    method: Method,
    cfg: &IcpConfig,
    gate: Option<f32>,
) -> Option<usize> {
    if let Some(g) = gate {
        let nn = match (method, &t.labels) {
            (Method::SevenD, Some(l)) => l.nearest(label, p),
            _ => t.index.nearest(p),
        };
        return nn.filter(|&(_, d2)| d2 <= g * g).map(|(i, _)| i);
    }
    match method {
        Method::SevenD => t
            .labels
            .as_ref()
            .and_then(|l| l.best_match(label, p, color, &t.cloud.colors, cfg.w1, cfg.max_distance))
            .map(|m| m.index),
        Method::ColorOnly => {
            let mut best: Option<(usize, f32)> = None;
            for (i, d2) in t.index.within(p, cfg.max_distance) {
                let c = t.cloud.colors[i];
                let dc: f32 = (0..3)
                    .map(|k| ((c[k] as f32 - color[k] as f32) / 255.0).powi(2))
                    .sum();
                let d = d2 + cfg.w1 * dc;
                if best.is_none_or(|b| d < b.1 || (d == b.1 && i < b.0)) {
                    best = Some((i, d));
                }
            }
            best.map(|b| b.0)
        }
        Method::PointToPoint | Method::PointToPlane => t
            .index
            .nearest(p)
            .filter(|&(_, d2)| d2 <= cfg.max_distance * cfg.max_distance)
            .map(|(i, _)| i),
    }
}

/// Stops an ICP stage caught in a limit cycle: the exact-metric stages can visit the same few
/// correspondence sets in turn (on the Redwood photos, point-to-plane steps of 0.03° / 0.7 mm
/// that repeat every 4 iterations), so the step never falls below the convergence threshold
/// and the stage ran to its iteration cap. A set seen again within the last
/// [`Self::MEMORY`] iterations means the cycle has closed: the pose only goes round it.
#[derive(Debug, Default)]
struct CycleDetector {
    recent: VecDeque<Vec<(usize, usize)>>,
}

impl CycleDetector {
    const MEMORY: usize = 4;

    /// Whether `pairs` repeats one of the last [`Self::MEMORY`] sets; remembers it.
    fn closes(&mut self, pairs: &[(usize, usize)]) -> bool {
        if self.recent.iter().any(|p| p == pairs) {
            return true;
        }
        if self.recent.len() == Self::MEMORY {
            self.recent.pop_front();
        }
        self.recent.push_back(pairs.to_vec());
        false
    }
}

/// Registers `source` to `target` starting from `init` (`T_target_from_source`).
pub fn register(
    source: &PointCloud,
    target: &PointCloud,
    init: &Pose,
    cfg: &IcpConfig,
    method: Method,
) -> Result<RegistrationResult, RegisterError> {
    let t = Target::for_config(target, method, cfg);
    register_prepared(source, &t, init, cfg, method)
}

/// As [`register`] with a target indexed once (for several sources or methods).
pub fn register_prepared(
    source: &PointCloud,
    t: &Target,
    init: &Pose,
    cfg: &IcpConfig,
    method: Method,
) -> Result<RegistrationResult, RegisterError> {
    register_leashed(source, t, init, cfg, method, &|_| true)
}

/// As [`register_prepared`], stopping as soon as an update takes the pose to where
/// `leash(pose)` is false — for a caller that will refuse any result out there (the guarded
/// polish of a feature pose), the remaining iterations are wasted. The result then says
/// `left_leash`, and its pose is that first pose outside.
pub fn register_leashed(
    source: &PointCloud,
    t: &Target,
    init: &Pose,
    cfg: &IcpConfig,
    method: Method,
    leash: &dyn Fn(&Pose) -> bool,
) -> Result<RegistrationResult, RegisterError> {
    if !t.supports(method) {
        return Err(RegisterError::TargetMethod {
            prepared: t.method,
            requested: method,
        });
    }
    let plane_polish = method == Method::SevenD && cfg.plane_polish;
    if plane_polish && t.normals.is_none() {
        return Err(RegisterError::Degenerate(
            "the 7D point-to-plane polish needs target normals: prepare the target with Target::for_config".into(),
        ));
    }
    if source.len() < cfg.min_correspondences || t.cloud.len() < cfg.min_correspondences {
        return Err(RegisterError::Degenerate(format!(
            "{} source and {} target points (need ≥ {})",
            source.len(),
            t.cloud.len(),
            cfg.min_correspondences
        )));
    }
    let mut pose = *init;
    let mut iterations = 0;
    let mut converged = false;
    let mut pairs: Vec<(usize, usize)> = Vec::new();
    let mut left_leash = false;
    // Stages: (coarse gate, or None for the exact final metric; source stride). Coarse stages
    // use a sub-sample of at most ~`COARSE_POINTS` source points, the final metric first runs on
    // every `sub_stride`-th point (at most ~`SUBSAMPLED_POINTS`; cheap iterations while the pose still moves), then polishes on all.
    const COARSE_POINTS: usize = 30_000;
    const SUBSAMPLED_POINTS: usize = 25_000;
    let coarse_stride = source.len().div_ceil(COARSE_POINTS).max(1);
    let sub_stride = source.len().div_ceil(SUBSAMPLED_POINTS).max(4);
    let mut stages: Vec<(Option<f32>, usize)> = cfg
        .coarse_gates
        .iter()
        .filter(|&&g| g > cfg.max_distance)
        .map(|&g| (Some(g), coarse_stride))
        .collect();
    if source.len() >= 16 * cfg.min_correspondences {
        stages.push((None, sub_stride));
    }
    stages.push((None, 1));
    let n_stages = stages.len();
    'stages: for (si, &(gate, stride)) in stages.iter().enumerate() {
        converged = false;
        let mut previous_step: Option<Vector6<f64>> = None;
        let (max_iter, eps) = match (gate, stride) {
            (Some(_), _) => (cfg.coarse_iterations, cfg.coarse_epsilon),
            // The full-resolution pass after a converged sub-sampled pass only polishes.
            (None, 1) if n_stages > 1 && stages[si - 1].0.is_none() => {
                (cfg.polish_iterations, cfg.epsilon)
            }
            (None, _) => (cfg.max_iterations, cfg.epsilon),
        };
        let stage_start = std::time::Instant::now();
        let stage_iter0 = iterations;
        let mut cycle = CycleDetector::default();
        for _ in 0..max_iter {
            iterations += 1;
            let m = pose.to_homogeneous().cast::<f32>();
            let r = m.fixed_view::<3, 3>(0, 0).into_owned();
            let tr = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
            pairs = (0..source.len())
                .into_par_iter()
                .step_by(stride)
                .filter_map(|i| {
                    let p = Point3::from(r * source.points[i].coords + tr);
                    correspond(t, &p, source.colors[i], source.labels[i], method, cfg, gate)
                        .map(|j| (i, j))
                })
                .collect();
            if pairs.len() < cfg.min_correspondences {
                return Err(RegisterError::Degenerate(format!(
                    "only {} correspondences within {} m after {iterations} iterations (views may not overlap)",
                    pairs.len(),
                    gate.unwrap_or(cfg.max_distance)
                )));
            }
            // The exact-metric stages of the 7D polish solve point-to-plane on the 7D pairs.
            let plane_step = method == Method::PointToPlane || (plane_polish && gate.is_none());
            let step = match method {
                _ if plane_step => point_to_plane_step(source, t, &pose, &pairs)?,
                _ => {
                    let src: Vec<Point3<f64>> = pairs
                        .iter()
                        .map(|&(i, _)| pose * source.points[i].cast::<f64>())
                        .collect();
                    let dst: Vec<Point3<f64>> = pairs
                        .iter()
                        .map(|&(_, j)| t.cloud.points[j].cast::<f64>())
                        .collect();
                    fit_rigid(&src, &dst, None)
                        .map_err(|e| RegisterError::Degenerate(e.to_string()))?
                }
            };
            let small = step.rotation.angle() < eps && step.translation.vector.norm() < eps;
            let converging = small || cycle.closes(&pairs);
            pose = if converging {
                step * pose
            } else {
                // Point-to-point updates creep along planes in ever smaller, aligned steps; when
                // two successive steps point the same way, take the step twice (the line
                // extrapolation of Besl & McKay 1992, §IV-C, in its simplest form). The next
                // correspondence pass corrects any overshoot.
                let v = Vector6::new(
                    step.rotation.scaled_axis().x,
                    step.rotation.scaled_axis().y,
                    step.rotation.scaled_axis().z,
                    step.translation.vector.x,
                    step.translation.vector.y,
                    step.translation.vector.z,
                );
                let aligned = !plane_step
                    && previous_step
                        .is_some_and(|u: Vector6<f64>| u.dot(&v) > 0.95 * u.norm() * v.norm());
                previous_step = Some(v);
                if aligned {
                    step * step * pose
                } else {
                    step * pose
                }
            };
            if !leash(&pose) {
                left_leash = true;
                tracing::debug!(
                    "ICP {} stage gate {:?} stride {stride}: left the leash after {} iterations",
                    method.name(),
                    gate,
                    iterations - stage_iter0
                );
                break 'stages;
            }
            if converging {
                converged = true;
                break;
            }
        }
        tracing::debug!(
            "ICP {} stage gate {:?} stride {stride}: {} iterations in {:.3} s, {} correspondences",
            method.name(),
            gate,
            iterations - stage_iter0,
            stage_start.elapsed().as_secs_f64(),
            pairs.len()
        );
    }
    let rmse = (pairs
        .iter()
        .map(|&(i, j)| {
            ((pose * source.points[i].cast::<f64>()) - t.cloud.points[j].cast::<f64>())
                .norm_squared()
        })
        .sum::<f64>()
        / pairs.len().max(1) as f64)
        .sqrt();
    Ok(RegistrationResult {
        transformation: pose,
        fitness: pairs.len() as f64 / source.len() as f64,
        inlier_rmse: rmse,
        correspondences: pairs.len(),
        iterations,
        converged,
        left_leash,
    })
}

/// One Gauss–Newton step of point-to-plane ICP (small-angle linearisation).
fn point_to_plane_step(
    source: &PointCloud,
    t: &Target,
    pose: &Pose,
    pairs: &[(usize, usize)],
) -> Result<Pose, RegisterError> {
    let normals = t.normals().ok_or(RegisterError::TargetMethod {
        prepared: t.method,
        requested: Method::PointToPlane,
    })?;
    let (mut ata, mut atb) = (Matrix6::<f64>::zeros(), Vector6::<f64>::zeros());
    for &(i, j) in pairs {
        let p = (pose * source.points[i].cast::<f64>()).coords;
        let q = t.cloud.points[j].cast::<f64>().coords;
        let n = normals[j].cast::<f64>();
        let a = p.cross(&n);
        let row = Vector6::new(a.x, a.y, a.z, n.x, n.y, n.z);
        let r = (p - q).dot(&n);
        ata += row * row.transpose();
        atb -= row * r;
    }
    let x = ata.cholesky().map(|c| c.solve(&atb)).ok_or_else(|| {
        RegisterError::Degenerate(
            "point-to-plane system is singular (planar or degenerate overlap)".into(),
        )
    })?;
    Ok(Isometry3::from_parts(
        Translation3::new(x[3], x[4], x[5]),
        UnitQuaternion::from_scaled_axis(Vector3::new(x[0], x[1], x[2])),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_correspondence_set_seen_again_closes_the_cycle() {
        let set = |k: usize| vec![(k, k + 1), (k + 2, k + 3)];
        let mut cycle = CycleDetector::default();
        // A period-4 cycle closes on its fifth set.
        for k in 0..4 {
            assert!(!cycle.closes(&set(k)), "set {k} is new");
        }
        assert!(cycle.closes(&set(0)));
        // Sets that keep changing never close; one older than the memory is forgotten.
        let mut cycle = CycleDetector::default();
        for k in 0..6 {
            assert!(!cycle.closes(&set(k)));
        }
        assert!(!cycle.closes(&set(1)), "set 1 was 5 sets ago");
        // Sets compare as sequences (ICP lists its pairs in source order, so a repeated set
        // repeats in the same order).
        let mut cycle = CycleDetector::default();
        assert!(!cycle.closes(&[(1, 2), (3, 4)]));
        assert!(!cycle.closes(&[(3, 4), (1, 2)]));
    }

    #[test]
    fn a_target_prepared_for_another_method_is_an_error_not_a_panic() {
        let target = corner(20);
        let source = target.transformed(&Pose::translation(0.01, 0.0, 0.0));
        let cfg = IcpConfig::default();
        let t = Target::new(&target, Method::PointToPoint);
        for m in [Method::PointToPlane, Method::SevenD] {
            let err = register_prepared(&source, &t, &Pose::identity(), &cfg, m).unwrap_err();
            assert!(
                matches!(err, RegisterError::TargetMethod { prepared: Method::PointToPoint, requested } if requested == m),
                "{err}"
            );
        }
        // Methods that need only the spatial index work on any target.
        let t = Target::new(&target, Method::SevenD);
        assert!(
            register_prepared(&source, &t, &Pose::identity(), &cfg, Method::PointToPoint).is_ok()
        );
    }

    /// A box-shaped room corner with floor (label 2) and two walls (label 1), textured.
    pub(crate) fn corner(n: usize) -> PointCloud {
        corner_sampled(n, 0.0)
    }

    /// [`corner`] sampled on a grid shifted by `offset` cells (another view's samples of the
    /// same surfaces: no point coincides with one of the unshifted grid).
    fn corner_sampled(n: usize, offset: f32) -> PointCloud {
        let mut c = PointCloud::default();
        for i in 0..n {
            for j in 0..n {
                let (a, b) = (
                    (i as f32 + offset) * 2.0 / n as f32,
                    (j as f32 + offset) * 2.0 / n as f32,
                );
                let tex = |x: f32, y: f32| {
                    (((x * 7.0).sin() * (y * 5.0).cos() * 0.5 + 0.5) * 255.0) as u8
                };
                c.push(Point3::new(a, b, 0.0), [tex(a, b), 40, 40], 2);
                c.push(Point3::new(a, 0.0, b), [40, tex(a, b), 40], 1);
                c.push(Point3::new(0.0, a, b), [40, 40, tex(a, b)], 1);
                if i % 4 == 0 && j % 4 == 0 {
                    // A box on the floor (label 3) to break the symmetry.
                    c.push(Point3::new(0.8 + a * 0.1, 0.8, b * 0.1), [200, 200, 0], 3);
                }
            }
        }
        c
    }

    #[test]
    fn all_methods_recover_a_small_motion() {
        let target = corner(60);
        let truth = Isometry3::new(
            Vector3::new(0.02, -0.015, 0.01),
            Vector3::new(0.01, -0.02, 0.015),
        );
        let source = target.transformed(&truth.inverse());
        for method in [
            Method::SevenD,
            Method::ColorOnly,
            Method::PointToPoint,
            Method::PointToPlane,
        ] {
            let r = register(
                &source,
                &target,
                &Pose::identity(),
                &IcpConfig::default(),
                method,
            )
            .unwrap();
            let (rot, tr) = iternet_geometry::rigid::pose_error(&r.transformation, &truth);
            assert!(
                rot < 0.05 && tr < 0.002,
                "{}: {rot}° {tr} m after {} iterations",
                method.name(),
                r.iterations
            );
            assert!(r.fitness > 0.9);
        }
    }

    /// A leash that the motion to recover leaves stops the loop at the first pose outside it;
    /// one that holds everywhere gives exactly `register_prepared`'s result.
    #[test]
    fn a_leashed_registration_stops_at_the_first_pose_outside_the_leash() {
        let target = corner(60);
        let truth = Isometry3::new(
            Vector3::new(0.02, -0.015, 0.01),
            Vector3::new(0.01, -0.02, 0.015),
        );
        let source = target.transformed(&truth.inverse());
        let cfg = IcpConfig::default();
        let t = Target::for_config(&target, Method::SevenD, &cfg);
        let init = Pose::identity();
        let free = register_prepared(&source, &t, &init, &cfg, Method::SevenD).unwrap();
        let loose = register_leashed(&source, &t, &init, &cfg, Method::SevenD, &|_| true).unwrap();
        assert!(!free.left_leash && !loose.left_leash);
        assert_eq!(free.transformation, loose.transformation);
        assert_eq!(free.iterations, loose.iterations);
        // The truth moves 2.9 cm: a 1 cm leash stops the loop on its way there.
        let visited = std::cell::RefCell::new(Vec::new());
        let within_1cm = |p: &Pose| {
            visited.borrow_mut().push(*p);
            p.translation.vector.norm() <= 0.01
        };
        let r = register_leashed(&source, &t, &init, &cfg, Method::SevenD, &within_1cm).unwrap();
        let visited = visited.into_inner();
        assert!(r.left_leash && !r.converged);
        assert!(r.transformation.translation.vector.norm() > 0.01);
        assert_eq!(
            r.transformation,
            *visited.last().unwrap(),
            "the first pose outside"
        );
        assert!(
            visited[..visited.len() - 1]
                .iter()
                .all(|p| p.translation.vector.norm() <= 0.01)
        );
        assert!(
            r.iterations < free.iterations,
            "{} vs {}",
            r.iterations,
            free.iterations
        );
    }

    /// Two samplings of the same surfaces: point-to-point pairs are off by up to half a grid
    /// cell along the planes, so Kabsch stops short; the point-to-plane polish on the same 7D
    /// pairs measures only the distance across the planes and lands on the truth.
    #[test]
    fn plane_polish_is_more_precise_than_kabsch_on_resampled_surfaces() {
        let target = corner(60);
        let truth = Isometry3::new(
            Vector3::new(0.02, -0.015, 0.01),
            Vector3::new(0.01, -0.02, 0.015),
        );
        let source = corner_sampled(60, 0.5).transformed(&truth.inverse());
        let run = |plane_polish: bool| {
            let cfg = IcpConfig {
                plane_polish,
                ..IcpConfig::default()
            };
            let r = register(&source, &target, &Pose::identity(), &cfg, Method::SevenD).unwrap();
            iternet_geometry::rigid::pose_error(&r.transformation, &truth)
        };
        let (kabsch, plane) = (run(false), run(true));
        eprintln!(
            "7D on resampled surfaces: Kabsch {kabsch:?}, point-to-plane polish {plane:?} (°, m)"
        );
        assert!(
            plane.0 < 0.02 && plane.1 < 0.0005,
            "plane polish: {plane:?}"
        );
        assert!(
            plane.0 < kabsch.0 && plane.1 < kabsch.1,
            "plane {plane:?} vs Kabsch {kabsch:?}"
        );
        // A target prepared without normals is refused rather than silently polished by Kabsch.
        let without_normals = IcpConfig {
            plane_polish: false,
            ..IcpConfig::default()
        };
        let t = Target::for_config(&target, Method::SevenD, &without_normals);
        let cfg = IcpConfig {
            plane_polish: true,
            ..IcpConfig::default()
        };
        assert!(register_prepared(&source, &t, &Pose::identity(), &cfg, Method::SevenD).is_err());
    }

    #[test]
    fn disjoint_clouds_are_reported() {
        let target = corner(20);
        let source = target.transformed(&Pose::translation(10.0, 0.0, 0.0));
        let err = register(
            &source,
            &target,
            &Pose::identity(),
            &IcpConfig::default(),
            Method::SevenD,
        )
        .unwrap_err();
        assert!(err.to_string().contains("correspondences"), "{err}");
    }
}
