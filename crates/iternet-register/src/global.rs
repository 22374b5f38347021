//! The global initialiser for wide baselines (no pose prior): FPFH correspondences between
//! points of equal label, RANSAC over minimal triples with edge-length pruning and a gravity
//! constraint (the rotation must map the source view's gravity onto the target's, within
//! `gravity_tolerance_deg`), refined by least squares on the inliers. Its pose is handed to
//! the 7D ICP.

use crate::RegisterError;
use crate::features::{FPFH_DIM, fpfh};
use iternet_core::{PointCloud, Pose};
use iternet_geometry::SplitMix64;
use iternet_geometry::normals::estimate_normals;
use iternet_geometry::rigid::fit_rigid;
use iternet_geometry::voxel::voxel_downsample;
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

/// Settings of the FPFH + RANSAC initialiser.
#[derive(Debug, Clone, PartialEq)]
pub struct GlobalConfig {
    /// Down-sampling voxel (m); feature radius = 5 voxels, inlier distance = 1.5 voxels.
    pub voxel: f64,
    pub max_iterations: usize,
    /// Match features only between points of the same label.
    pub label_aware: bool,
    /// Reject hypotheses that tilt gravity by more than this (degrees); `None` = no check.
    pub gravity_tolerance_deg: Option<f64>,
    pub seed: u64,
}

impl Default for GlobalConfig {
    fn default() -> Self {
        GlobalConfig {
            voxel: 0.05,
            max_iterations: 20_000,
            label_aware: true,
            gravity_tolerance_deg: Some(10.0),
            seed: 7,
        }
    }
}

/// Gravity ("down") of a view's cloud in its camera frame, by the HHA estimator on its normals.
pub fn view_gravity(cloud: &PointCloud) -> Vector3<f64> {
    let normals = estimate_normals(cloud, 16, Point3::origin());
    let n: Vec<Vector3<f64>> = normals.iter().map(|v| v.cast::<f64>()).collect();
    iternet_geometry::hha::estimate_gravity(&n, &iternet_geometry::hha::REFERENCE_GRAVITY_STAGES)
}

/// Estimates `T_target_from_source` without a prior. `gravity` = (source, target) down
/// vectors in their own frames, if known.
pub fn global_register(
    source: &PointCloud,
    target: &PointCloud,
    gravity: Option<(Vector3<f64>, Vector3<f64>)>,
    cfg: &GlobalConfig,
) -> Result<(Pose, usize), RegisterError> {
    let s = voxel_downsample(source, cfg.voxel)
        .map_err(|e| RegisterError::Degenerate(e.to_string()))?;
    let t = voxel_downsample(target, cfg.voxel)
        .map_err(|e| RegisterError::Degenerate(e.to_string()))?;
    if s.len() < 10 || t.len() < 10 {
        return Err(RegisterError::Degenerate(format!(
            "{} / {} points after down-sampling",
            s.len(),
            t.len()
        )));
    }
    let radius = (5.0 * cfg.voxel) as f32;
    // Normals face each cloud's frame origin (the source view's camera; for a fused target, the
    // first view's camera) — FPFH only needs them consistently oriented.
    let ns = estimate_normals(&s, 16, Point3::origin());
    let nt = estimate_normals(&t, 16, Point3::origin());
    let fs = fpfh(&s, &ns, radius, 100);
    let ft = fpfh(&t, &nt, radius, 100);
    // Nearest target descriptor per source point (same label when label-aware).
    let corr: Vec<(usize, usize)> = (0..s.len())
        .into_par_iter()
        .filter_map(|i| {
            let mut best = (usize::MAX, f32::INFINITY);
            for (j, (fj, &lj)) in ft.iter().zip(&t.labels).enumerate() {
                if cfg.label_aware && s.labels[i] != lj {
                    continue;
                }
                let d: f32 = (0..FPFH_DIM).map(|b| (fs[i][b] - fj[b]).powi(2)).sum();
                if d < best.1 {
                    best = (j, d);
                }
            }
            (best.0 != usize::MAX).then_some((i, best.0))
        })
        .collect();
    if corr.len() < 3 {
        return Err(RegisterError::Degenerate(format!(
            "only {} feature correspondences",
            corr.len()
        )));
    }
    let sp: Vec<Point3<f64>> = corr.iter().map(|&(i, _)| s.points[i].cast()).collect();
    let tp: Vec<Point3<f64>> = corr.iter().map(|&(_, j)| t.points[j].cast()).collect();
    let inlier_d2 = (1.5 * cfg.voxel).powi(2);
    let cos_tol = cfg.gravity_tolerance_deg.map(|d| d.to_radians().cos());
    let mut rng = SplitMix64::new(cfg.seed);
    let mut best: Option<(usize, Pose)> = None;
    for _ in 0..cfg.max_iterations {
        let idx = [
            rng.below(corr.len()),
            rng.below(corr.len()),
            rng.below(corr.len()),
        ];
        if idx[0] == idx[1] || idx[1] == idx[2] || idx[0] == idx[2] {
            continue;
        }
        // Edge-length pruning (similarity ≥ 0.9).
        let ok = (0..3).all(|a| {
            let b = (a + 1) % 3;
            let ls = (sp[idx[a]] - sp[idx[b]]).norm();
            let lt = (tp[idx[a]] - tp[idx[b]]).norm();
            ls.min(lt) >= 0.9 * ls.max(lt) && ls > 2.0 * cfg.voxel
        });
        if !ok {
            continue;
        }
        let Ok(pose) = fit_rigid(&idx.map(|k| sp[k]), &idx.map(|k| tp[k]), None) else {
            continue;
        };
        let tilted = match (cos_tol, gravity) {
            (Some(c), Some((gs, gt))) => (pose.rotation * gs).dot(&gt) < c,
            _ => false,
        };
        if tilted {
            continue;
        }
        let inliers = sp
            .iter()
            .zip(&tp)
            .filter(|(a, b)| (pose * *a - *b).norm_squared() <= inlier_d2)
            .count();
        if best.as_ref().is_none_or(|b| inliers > b.0) {
            best = Some((inliers, pose));
        }
    }
    let (count, pose) = best
        .ok_or_else(|| RegisterError::Degenerate("RANSAC found no consistent hypothesis".into()))?;
    // Least-squares refit on the inliers.
    let (a, b): (Vec<_>, Vec<_>) = sp
        .iter()
        .zip(&tp)
        .filter(|(a, b)| (pose * *a - *b).norm_squared() <= inlier_d2)
        .map(|(a, b)| (*a, *b))
        .unzip();
    let refined = fit_rigid(&a, &b, None).unwrap_or(pose);
    Ok((refined, count))
}
