//! Fast Point Feature Histograms (Rusu, Blodow, Beetz, ICRA 2009): 33-bin descriptors of the
//! local surface shape, the standard input of global registration (FPFH + RANSAC).
//!
//! For a point pair `(p_s, n_s)`, `(p_t, n_t)` with `d = p_t − p_s`: the Darboux frame
//! `u = n_s`, `v = u × d/‖d‖`, `w = u × v` gives `α = v·n_t`, `φ = u·d/‖d‖`,
//! `θ = atan2(w·n_t, u·n_t)`, each histogrammed in 11 bins (SPFH); the FPFH of a point adds
//! its neighbours' SPFHs weighted by inverse distance, and each block is normalised to 100.

use iternet_core::PointCloud;
use iternet_geometry::spatial::PointIndex;
use nalgebra::Vector3;
use rayon::prelude::*;

/// Descriptor length.
pub const FPFH_DIM: usize = 33;

/// One descriptor per point of `cloud` (normals required), from neighbours within `radius`
/// (at most `max_nn`, the nearest kept).
pub fn fpfh(
    cloud: &PointCloud,
    normals: &[Vector3<f32>],
    radius: f32,
    max_nn: usize,
) -> Vec<[f32; FPFH_DIM]> {
    let index = PointIndex::new(&cloud.points);
    let neighbours: Vec<Vec<(usize, f32)>> = cloud
        .points
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let mut nb: Vec<(usize, f32)> = index
                .within(p, radius)
                .into_iter()
                .filter(|&(j, _)| j != i)
                .collect();
            if nb.len() > max_nn {
                nb.select_nth_unstable_by(max_nn, |a, b| a.1.total_cmp(&b.1));
                nb.truncate(max_nn);
            }
            nb
        })
        .collect();
    let spfh: Vec<[f32; FPFH_DIM]> = (0..cloud.len())
        .into_par_iter()
        .map(|i| {
            let mut h = [0f32; FPFH_DIM];
            let nb = &neighbours[i];
            if nb.is_empty() {
                return h;
            }
            let w = 100.0 / nb.len() as f32;
            for &(j, _) in nb {
                if let Some((a, f, t)) = pair_features(
                    &cloud.points[i].coords,
                    &normals[i],
                    &cloud.points[j].coords,
                    &normals[j],
                ) {
                    h[bin(a, -1.0, 1.0)] += w;
                    h[11 + bin(f, -1.0, 1.0)] += w;
                    h[22 + bin(t, -std::f32::consts::PI, std::f32::consts::PI)] += w;
                }
            }
            h
        })
        .collect();
    (0..cloud.len())
        .into_par_iter()
        .map(|i| {
            let mut f = spfh[i];
            let nb = &neighbours[i];
            if !nb.is_empty() {
                let k = nb.len() as f32;
                for &(j, d2) in nb {
                    let wgt = 1.0 / (d2.sqrt().max(1e-6) * k);
                    for b in 0..FPFH_DIM {
                        f[b] += wgt * spfh[j][b];
                    }
                }
            }
            for block in 0..3 {
                let s: f32 = f[block * 11..block * 11 + 11].iter().sum();
                if s > 0.0 {
                    for v in &mut f[block * 11..block * 11 + 11] {
                        *v *= 100.0 / s;
                    }
                }
            }
            f
        })
        .collect()
}

fn bin(x: f32, lo: f32, hi: f32) -> usize {
    (((x - lo) / (hi - lo) * 11.0).floor() as isize).clamp(0, 10) as usize
}

fn pair_features(
    ps: &Vector3<f32>,
    ns: &Vector3<f32>,
    pt: &Vector3<f32>,
    nt: &Vector3<f32>,
) -> Option<(f32, f32, f32)> {
    let d = pt - ps;
    let dist = d.norm();
    if dist <= 0.0 {
        return None;
    }
    // PCL's choice of source: the point whose normal makes the smaller angle with the line.
    let (ps_n, pt_n, d) = if ns.dot(&d).abs() / dist >= nt.dot(&d).abs() / dist {
        (ns, nt, d)
    } else {
        (nt, ns, -d)
    };
    let dn = d / dist;
    let u = *ps_n;
    let v = u.cross(&dn);
    if v.norm() < 1e-9 {
        return None;
    }
    let v = v.normalize();
    let w = u.cross(&v);
    Some((v.dot(pt_n), u.dot(&dn), w.dot(pt_n).atan2(u.dot(pt_n))))
}

#[cfg(test)]
mod tests {
    use super::*;
    use iternet_geometry::normals::estimate_normals;
    use nalgebra::{Isometry3, Point3};

    #[test]
    fn descriptors_are_invariant_to_rigid_motion() {
        let mut c = PointCloud::default();
        for i in 0..30 {
            for j in 0..30 {
                let (a, b) = (i as f32 * 0.03, j as f32 * 0.03);
                c.push(Point3::new(a, b, 0.2 * (a * 3.0).sin()), [0; 3], 1);
            }
        }
        let n = estimate_normals(&c, 12, Point3::new(0.0, 0.0, 5.0));
        let f = fpfh(&c, &n, 0.1, 100);
        let motion = Isometry3::new(Vector3::new(0.3, -0.2, 1.0), Vector3::new(0.4, 0.1, -0.3));
        let c2 = c.transformed(&motion);
        let n2: Vec<_> = n
            .iter()
            .map(|v| motion.rotation.cast::<f32>() * v)
            .collect();
        let f2 = fpfh(&c2, &n2, 0.1, 100);
        for i in [100, 400, 465] {
            let diff: f32 = (0..FPFH_DIM).map(|b| (f[i][b] - f2[i][b]).abs()).sum();
            assert!(diff < 1.0, "point {i}: descriptor changed by {diff}");
            let s: f32 = f[i].iter().sum();
            assert!((s - 300.0).abs() < 1e-2);
        }
    }
}
