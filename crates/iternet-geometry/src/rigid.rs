//! Closed-form rigid and similarity fits between corresponding point sets: weighted
//! Kabsch / Umeyama (Umeyama 1991) by SVD of the 3×3 cross-covariance, with the reflection
//! fix `S = diag(1, 1, sign(det(U Vᵀ)))`. Used by every ICP variant of the registration
//! (paper §III-C) and for evaluating poses.

use crate::GeometryError;
use iternet_core::Pose;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// A similarity transform `x ↦ s R x + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    pub scale: f64,
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
}

/// The rigid transform `T` minimising `Σ wᵢ ‖T srcᵢ − dstᵢ‖²` (weights default to 1).
pub fn fit_rigid(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    weights: Option<&[f64]>,
) -> Result<Pose, GeometryError> {
    let s = fit(src, dst, weights, false)?;
    Ok(Isometry3::from_parts(
        Translation3::from(s.translation),
        UnitQuaternion::from_rotation_matrix(&s.rotation),
    ))
}

/// The similarity transform minimising `Σ wᵢ ‖s R srcᵢ + t − dstᵢ‖²` (Umeyama).
pub fn fit_similarity(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    weights: Option<&[f64]>,
) -> Result<Similarity, GeometryError> {
    fit(src, dst, weights, true)
}

fn fit(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    weights: Option<&[f64]>,
    with_scale: bool,
) -> Result<Similarity, GeometryError> {
    if src.len() != dst.len() {
        return Err(GeometryError::SizeMismatch(format!(
            "{} source points but {} target points",
            src.len(),
            dst.len()
        )));
    }
    if let Some(w) = weights {
        if w.len() != src.len() {
            return Err(GeometryError::SizeMismatch(format!(
                "{} weights for {} point pairs",
                w.len(),
                src.len()
            )));
        }
        if w.iter().any(|&x| !(x.is_finite() && x >= 0.0)) {
            return Err(GeometryError::Degenerate(
                "weights must be finite and ≥ 0".into(),
            ));
        }
    }
    if src.len() < 3 {
        return Err(GeometryError::Degenerate(format!(
            "a rigid fit needs at least 3 point pairs, got {}",
            src.len()
        )));
    }
    let weight = |i: usize| weights.map_or(1.0, |w| w[i]);
    let total: f64 = (0..src.len()).map(weight).sum();
    if total.is_nan() || total <= 0.0 {
        return Err(GeometryError::Degenerate("all weights are zero".into()));
    }
    let mut mu_s = Vector3::zeros();
    let mut mu_d = Vector3::zeros();
    for i in 0..src.len() {
        mu_s += weight(i) * src[i].coords;
        mu_d += weight(i) * dst[i].coords;
    }
    mu_s /= total;
    mu_d /= total;
    let mut cov = Matrix3::zeros();
    let mut var_s = 0.0;
    for i in 0..src.len() {
        let a = src[i].coords - mu_s;
        let b = dst[i].coords - mu_d;
        cov += weight(i) * b * a.transpose();
        var_s += weight(i) * a.norm_squared();
    }
    cov /= total;
    var_s /= total;
    if !cov.iter().all(|v| v.is_finite()) {
        return Err(GeometryError::Degenerate("non-finite coordinates".into()));
    }
    let svd = cov.svd(true, true);
    let (u, v_t) = (svd.u.unwrap(), svd.v_t.unwrap());
    let sv = svd.singular_values;
    // Rank check: the points must not all be collinear (second singular value ~ 0).
    let scale_ref = sv[0].max(1e-300);
    if sv[1] / scale_ref < 1e-9 {
        return Err(GeometryError::Degenerate(
            "point pairs are collinear or coincident; rotation is undetermined".into(),
        ));
    }
    let d = (u * v_t).determinant().signum();
    let s_fix = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, if d == 0.0 { 1.0 } else { d }));
    let r = u * s_fix * v_t;
    let scale = if with_scale {
        (sv[0] + sv[1] + s_fix[(2, 2)] * sv[2]) / var_s
    } else {
        1.0
    };
    let rotation = Rotation3::from_matrix_unchecked(r);
    let translation = mu_d - scale * (rotation * mu_s);
    Ok(Similarity {
        scale,
        rotation,
        translation,
    })
}

/// Rotation angle (degrees) and translation distance (metres) between two poses:
/// the registration error of DESIGN §7.
pub fn pose_error(estimate: &Pose, truth: &Pose) -> (f64, f64) {
    let delta = truth.inverse() * estimate;
    (
        delta.rotation.angle().to_degrees(),
        (estimate.translation.vector - truth.translation.vector).norm(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SplitMix64;
    use proptest::prelude::*;

    fn cloud(n: usize, seed: u64) -> Vec<Point3<f64>> {
        let mut rng = SplitMix64::new(seed);
        (0..n)
            .map(|_| Point3::new(rng.unit() * 4.0 - 2.0, rng.unit() * 3.0, rng.unit() * 5.0))
            .collect()
    }

    proptest! {
        #[test]
        fn random_rigid_transform_is_recovered(
            axis in prop::array::uniform3(-1.0f64..1.0),
            angle in -3.1f64..3.1,
            t in prop::array::uniform3(-5.0f64..5.0),
            seed in 0u64..1000,
        ) {
            let axis = Vector3::from(axis);
            prop_assume!(axis.norm() > 1e-3);
            let truth = Isometry3::new(Vector3::from(t), axis.normalize() * angle);
            let src = cloud(50, seed);
            let dst: Vec<_> = src.iter().map(|p| truth * p).collect();
            let est = fit_rigid(&src, &dst, None).unwrap();
            let diff = (est.to_homogeneous() - truth.to_homogeneous()).abs().max();
            prop_assert!(diff < 1e-6, "max matrix difference {diff}");
        }

        #[test]
        fn similarity_recovers_scale(scale in 0.2f64..5.0, seed in 0u64..1000) {
            let rot = Rotation3::from_euler_angles(0.3, -0.2, 1.1);
            let t = Vector3::new(0.5, -1.0, 2.0);
            let src = cloud(30, seed);
            let dst: Vec<_> = src.iter().map(|p| Point3::from(scale * (rot * p.coords) + t)).collect();
            let s = fit_similarity(&src, &dst, None).unwrap();
            prop_assert!((s.scale - scale).abs() < 1e-6 * scale);
            prop_assert!((s.rotation.matrix() - rot.matrix()).abs().max() < 1e-6);
            prop_assert!((s.translation - t).norm() < 1e-6);
        }
    }

    #[test]
    fn weights_ignore_outliers_and_reflection_is_avoided() {
        let truth = Isometry3::new(Vector3::new(0.1, 0.2, 0.3), Vector3::new(0.0, 0.5, 0.0));
        let src = cloud(40, 9);
        let mut dst: Vec<_> = src.iter().map(|p| truth * p).collect();
        let mut w = vec![1.0; 40];
        for i in 0..5 {
            dst[i].x += 10.0;
            w[i] = 0.0;
        }
        let est = fit_rigid(&src, &dst, Some(&w)).unwrap();
        let (rot_err, t_err) = pose_error(&est, &truth);
        assert!(rot_err < 1e-6 && t_err < 1e-6);
        // A mirrored target must still give a proper rotation.
        let mirrored: Vec<_> = src.iter().map(|p| Point3::new(-p.x, p.y, p.z)).collect();
        let est = fit_rigid(&src, &mirrored, None).unwrap();
        assert!((est.rotation.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn degenerate_inputs_fail() {
        let line: Vec<_> = (0..10).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        assert!(fit_rigid(&line, &line, None).is_err());
        assert!(fit_rigid(&line[..2], &line[..2], None).is_err());
        assert!(fit_rigid(&line, &line[..5], None).is_err());
    }
}
