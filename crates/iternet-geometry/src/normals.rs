//! Point-cloud normals by principal component analysis of the k nearest neighbours, oriented
//! towards a viewpoint (the camera centre for a single view).

use crate::spatial::PointIndex;
use iternet_core::PointCloud;
use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use rayon::prelude::*;

/// Estimates a unit normal per point from its `k` nearest neighbours (k ≥ 3), flipped to face
/// `viewpoint`. Points with fewer than 3 neighbours get the direction towards the viewpoint.
pub fn estimate_normals(cloud: &PointCloud, k: usize, viewpoint: Point3<f32>) -> Vec<Vector3<f32>> {
    let index = PointIndex::new(&cloud.points);
    let k = k.max(3);
    cloud
        .points
        .par_iter()
        .map(|p| {
            let neighbours = index.nearest_k(p, k);
            let to_view = (viewpoint - p).try_normalize(1e-12).unwrap_or(Vector3::z());
            if neighbours.len() < 3 {
                return to_view;
            }
            let n = neighbours.len() as f64;
            let mean = neighbours
                .iter()
                .fold(Vector3::<f64>::zeros(), |acc, &(i, _)| {
                    acc + cloud.points[i].coords.cast()
                })
                / n;
            let cov = neighbours
                .iter()
                .fold(Matrix3::<f64>::zeros(), |acc, &(i, _)| {
                    let d = cloud.points[i].coords.cast::<f64>() - mean;
                    acc + d * d.transpose()
                });
            let normal = smallest_eigenvector(&cov).cast::<f32>();
            if normal.dot(&to_view) < 0.0 {
                -normal
            } else {
                normal
            }
        })
        .collect()
}

/// Unit eigenvector of a symmetric 3×3 matrix for its smallest eigenvalue.
pub fn smallest_eigenvector(m: &Matrix3<f64>) -> Vector3<f64> {
    let eig = SymmetricEigen::new(*m);
    let i = eig.eigenvalues.imin();
    eig.eigenvectors.column(i).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_normals_face_the_viewpoint() {
        let mut c = PointCloud::default();
        for i in 0..20 {
            for j in 0..20 {
                // Plane z = 2 + 0.5 x.
                let x = i as f32 * 0.05;
                c.push(Point3::new(x, j as f32 * 0.05, 2.0 + 0.5 * x), [0; 3], 1);
            }
        }
        let normals = estimate_normals(&c, 10, Point3::origin());
        let expected = Vector3::new(0.5f32, 0.0, -1.0).normalize();
        for n in normals {
            assert!(n.dot(&expected) > 0.9999, "{n:?}");
        }
    }
}
