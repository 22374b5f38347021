//! Per-view clean-up before fusion (DESIGN §4; the paper follows superpixel plane fitting):
//! plane-constraint filtering of planar classes (wall, floor, ceiling, door, window, picture,
//! blinds, mirror, floor mat, whiteboard) — planes are extracted per class by sequential RANSAC +
//! least squares, points near a plane are snapped onto it and points of a planar class on no
//! plane are dropped — and statistical outlier removal for everything else (mean distance to
//! the k nearest neighbours above μ + nσ). Flying pixels at depth discontinuities are removed on
//! the depth map by [`iternet_geometry::backproject::remove_flying_pixels`].

use iternet_core::PointCloud;
use iternet_core::labels::PLANAR;
use iternet_geometry::plane::{RansacConfig, ransac_plane};
use iternet_geometry::spatial::PointIndex;
use nalgebra::Point3;
use rayon::prelude::*;

/// Filter settings.
#[derive(Debug, Clone, PartialEq)]
pub struct FilterConfig {
    /// Points within this distance of a plane are snapped onto it (m).
    pub snap_distance: f64,
    /// A plane needs at least this many inliers.
    pub min_plane_points: usize,
    /// At most this many planes per class.
    pub max_planes: usize,
    /// Statistical outlier removal: neighbours and the σ multiplier.
    pub sor_k: usize,
    pub sor_sigma: f64,
}

impl Default for FilterConfig {
    fn default() -> Self {
        FilterConfig {
            snap_distance: 0.03,
            min_plane_points: 150,
            max_planes: 4,
            sor_k: 8,
            sor_sigma: 2.5,
        }
    }
}

/// What the filter did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FilterReport {
    pub planes: usize,
    pub snapped: usize,
    pub dropped_off_plane: usize,
    pub dropped_outliers: usize,
}

/// Filters one view's cloud.
pub fn filter_view(cloud: &PointCloud, cfg: &FilterConfig) -> (PointCloud, FilterReport) {
    let mut out = cloud.clone();
    let mut keep = vec![true; cloud.len()];
    let mut report = FilterReport::default();
    for &label in PLANAR.iter() {
        let mut remaining: Vec<usize> = (0..cloud.len())
            .filter(|&i| cloud.labels[i] == label)
            .collect();
        if remaining.len() < cfg.min_plane_points {
            continue;
        }
        for plane_no in 0..cfg.max_planes {
            if remaining.len() < cfg.min_plane_points {
                break;
            }
            let pts: Vec<Point3<f64>> = remaining.iter().map(|&i| cloud.points[i].cast()).collect();
            let rc = RansacConfig {
                threshold: cfg.snap_distance,
                seed: label as u64 * 31 + plane_no as u64,
                ..RansacConfig::default()
            };
            let Ok(fit) = ransac_plane(&pts, &rc) else {
                break;
            };
            if fit.inliers.len() < cfg.min_plane_points {
                break;
            }
            report.planes += 1;
            for &k in &fit.inliers {
                let i = remaining[k];
                out.points[i] = fit.plane.project(&pts[k]).cast();
                report.snapped += 1;
            }
            let inlier: std::collections::HashSet<usize> = fit.inliers.iter().copied().collect();
            remaining = remaining
                .iter()
                .enumerate()
                .filter(|(k, _)| !inlier.contains(k))
                .map(|(_, &i)| i)
                .collect();
        }
        // Points of a planar class on none of its planes.
        if report.planes > 0 {
            for &i in &remaining {
                keep[i] = false;
                report.dropped_off_plane += 1;
            }
        }
    }
    // Statistical outlier removal on everything that is left.
    let index = PointIndex::new(&out.points);
    let mean_d: Vec<f64> = out
        .points
        .par_iter()
        .map(|p| {
            let nb = index.nearest_k(p, cfg.sor_k + 1);
            let n = nb.len().saturating_sub(1).max(1) as f64;
            nb.iter()
                .skip(1)
                .map(|(_, d2)| (*d2 as f64).sqrt())
                .sum::<f64>()
                / n
        })
        .collect();
    let n = mean_d.len().max(1) as f64;
    let mu = mean_d.iter().sum::<f64>() / n;
    let sd = (mean_d.iter().map(|d| (d - mu).powi(2)).sum::<f64>() / n).sqrt();
    for (i, &d) in mean_d.iter().enumerate() {
        if keep[i] && d > mu + cfg.sor_sigma * sd {
            keep[i] = false;
            report.dropped_outliers += 1;
        }
    }
    let kept: Vec<usize> = (0..out.len()).filter(|&i| keep[i]).collect();
    (out.select(&kept), report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use iternet_geometry::SplitMix64;

    #[test]
    fn noisy_wall_is_snapped_and_outliers_dropped() {
        let mut rng = SplitMix64::new(5);
        let mut c = PointCloud::default();
        for i in 0..40 {
            for j in 0..40 {
                let noise = (rng.unit() as f32 - 0.5) * 0.02;
                c.push(
                    Point3::new(i as f32 * 0.02, j as f32 * 0.02, 2.0 + noise),
                    [200; 3],
                    1,
                );
            }
        }
        // A wall-labelled point far off the plane and a lone floating box point.
        c.push(Point3::new(0.3, 0.3, 2.5), [200; 3], 1);
        c.push(Point3::new(5.0, 5.0, 5.0), [10; 3], 29);
        for i in 0..30 {
            c.push(Point3::new(0.2 + i as f32 * 0.01, 0.2, 1.5), [10; 3], 29);
        }
        let (f, r) = filter_view(&c, &FilterConfig::default());
        assert_eq!(r.planes, 1);
        assert_eq!(r.dropped_off_plane, 1);
        assert!(r.dropped_outliers >= 1);
        assert!(
            !f.points
                .iter()
                .any(|p| (p - Point3::new(5.0, 5.0, 5.0)).norm() < 1e-3)
        );
        for (p, &l) in f.points.iter().zip(&f.labels) {
            if l == 1 {
                assert!((p.z - 2.0).abs() < 1e-3, "wall point {p:?} not snapped");
            }
        }
    }
}
