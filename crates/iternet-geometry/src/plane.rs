//! Plane fitting: RANSAC on minimal 3-point samples followed by a least-squares refit to the
//! inliers (eigenvector of the inlier covariance). Used by the plane-constraint filter before
//! fusion (DESIGN §4) and to find floors.

use crate::normals::smallest_eigenvector;
use crate::{GeometryError, SplitMix64};
use nalgebra::{Matrix3, Point3, Vector3};

/// A plane `normal · x + offset = 0` with a unit normal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub normal: Vector3<f64>,
    pub offset: f64,
}

impl Plane {
    /// Signed distance of `p` to the plane.
    #[inline]
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) + self.offset
    }

    /// Orthogonal projection of `p` onto the plane.
    pub fn project(&self, p: &Point3<f64>) -> Point3<f64> {
        p - self.normal * self.distance(p)
    }

    /// Least-squares plane through points (≥ 3, not collinear).
    pub fn fit_least_squares(points: &[Point3<f64>]) -> Result<Plane, GeometryError> {
        if points.len() < 3 {
            return Err(GeometryError::Degenerate(format!(
                "a plane needs ≥ 3 points, got {}",
                points.len()
            )));
        }
        let mean = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / points.len() as f64;
        let cov = points.iter().fold(Matrix3::zeros(), |a, p| {
            let d = p.coords - mean;
            a + d * d.transpose()
        });
        let eig = nalgebra::SymmetricEigen::new(cov);
        let mut ev: Vec<f64> = eig.eigenvalues.iter().copied().collect();
        ev.sort_by(f64::total_cmp);
        if ev[1] <= 1e-12 * ev[2].max(1e-300) {
            return Err(GeometryError::Degenerate("points are collinear".into()));
        }
        let normal = smallest_eigenvector(&cov);
        Ok(Plane {
            normal,
            offset: -normal.dot(&mean),
        })
    }
}

/// RANSAC settings.
#[derive(Debug, Clone, PartialEq)]
pub struct RansacConfig {
    /// Inlier distance threshold (m).
    pub threshold: f64,
    /// Maximum number of minimal samples.
    pub iterations: usize,
    /// Stop early once this confidence of having sampled an all-inlier triple is reached.
    pub confidence: f64,
    pub seed: u64,
}

impl Default for RansacConfig {
    fn default() -> Self {
        RansacConfig {
            threshold: 0.02,
            iterations: 500,
            confidence: 0.999,
            seed: 0x1ce,
        }
    }
}

/// The result of [`ransac_plane`].
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneFit {
    pub plane: Plane,
    /// Indices of the inliers of the refined plane.
    pub inliers: Vec<usize>,
}

/// Finds the dominant plane of `points` by RANSAC, refined by least squares on its inliers.
pub fn ransac_plane(
    points: &[Point3<f64>],
    config: &RansacConfig,
) -> Result<PlaneFit, GeometryError> {
    let n = points.len();
    if n < 3 {
        return Err(GeometryError::Degenerate(format!(
            "RANSAC plane fitting needs ≥ 3 points, got {n}"
        )));
    }
    let mut rng = SplitMix64::new(config.seed);
    let mut best: Option<(usize, Plane)> = None;
    let mut needed = config.iterations;
    let mut it = 0;
    while it < needed.min(config.iterations) {
        it += 1;
        let (a, b, c) = (rng.below(n), rng.below(n), rng.below(n));
        if a == b || b == c || a == c {
            continue;
        }
        let normal = (points[b] - points[a]).cross(&(points[c] - points[a]));
        let Some(normal) = normal.try_normalize(1e-12) else {
            continue;
        };
        let plane = Plane {
            normal,
            offset: -normal.dot(&points[a].coords),
        };
        let count = points
            .iter()
            .filter(|p| plane.distance(p).abs() <= config.threshold)
            .count();
        if best.is_none_or(|(c, _)| count > c) {
            best = Some((count, plane));
            let ratio = count as f64 / n as f64;
            let p_good = ratio.powi(3);
            if p_good > 0.0 && p_good < 1.0 {
                let k = ((1.0 - config.confidence).ln() / (1.0 - p_good).ln()).ceil();
                needed = (k as usize).max(1);
            } else if p_good >= 1.0 {
                needed = 0;
            }
        }
    }
    let (_, plane) = best.ok_or_else(|| {
        GeometryError::Degenerate("no non-collinear triple of points found".into())
    })?;
    let inliers: Vec<usize> = (0..n)
        .filter(|&i| plane.distance(&points[i]).abs() <= config.threshold)
        .collect();
    let inlier_pts: Vec<Point3<f64>> = inliers.iter().map(|&i| points[i]).collect();
    let mut refined = Plane::fit_least_squares(&inlier_pts).unwrap_or(plane);
    if refined.normal.dot(&plane.normal) < 0.0 {
        refined.normal = -refined.normal;
        refined.offset = -refined.offset;
    }
    let inliers = (0..n)
        .filter(|&i| refined.distance(&points[i]).abs() <= config.threshold)
        .collect();
    Ok(PlaneFit {
        plane: refined,
        inliers,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_noisy_plane_among_outliers() {
        let mut rng = SplitMix64::new(7);
        let normal = Vector3::new(0.2, -0.3, 0.93).normalize();
        let offset = -1.5;
        // In-plane basis.
        let e1 = normal.cross(&Vector3::x()).normalize();
        let e2 = normal.cross(&e1);
        let mut pts = Vec::new();
        for _ in 0..700 {
            let (a, b) = (rng.unit() * 4.0 - 2.0, rng.unit() * 4.0 - 2.0);
            let noise = (rng.unit() - 0.5) * 0.01;
            pts.push(Point3::from(e1 * a + e2 * b + normal * (-offset + noise)));
        }
        for _ in 0..300 {
            pts.push(Point3::new(
                rng.unit() * 4.0,
                rng.unit() * 4.0,
                rng.unit() * 4.0,
            ));
        }
        let fit = ransac_plane(&pts, &RansacConfig::default()).unwrap();
        let n = if fit.plane.normal.dot(&normal) < 0.0 {
            -fit.plane.normal
        } else {
            fit.plane.normal
        };
        assert!(n.dot(&normal) > 0.9999, "normal {n:?}");
        assert!(fit.inliers.len() >= 700 && fit.inliers.len() < 760);
        let collinear: Vec<_> = (0..10).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        assert!(ransac_plane(&collinear, &RansacConfig::default()).is_err());
    }
}
