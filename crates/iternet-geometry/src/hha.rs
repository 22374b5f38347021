//! HHA depth encoding of Gupta et al. (ECCV 2014), the depth input of IterNet's semantic
//! sub-network (paper §III-B; DESIGN §4). Matches the original MATLAB code (`saveHHA`,
//! `processDepthImage`, `computeNormalsSquareSupport`, `getYDir`, `getRMatrix`), checked
//! against its output on `../shared/data/hha-nyu`.
//!
//! Channels: horizontal disparity `31000 / max(z_cm, 100)`, height above the lowest point
//! (cm), and the angle between the local surface normal and gravity (degrees + 38); each
//! rounded to nearest and saturated to 0..=255.
//!
//! Normals are least-squares planes over a `(2R+1)²` window of valid neighbours. The window
//! sums are evaluated in pixel offsets from the window centre (exact integer moments plus
//! float sums of `1/Z`), which is algebraically identical to the MATLAB normal equations
//! (`N ∝ adj(AᵀA)·Aᵀb` transforms covariantly under the affine change of coordinates) but
//! avoids the catastrophic cancellation a naive integral image of `(X/Z)²` would suffer.

use crate::GeometryError;
use iternet_core::{DepthMap, ImageBuf, Intrinsics};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// The reference's gravity-estimation stages, `(threshold in degrees, iterations)`: 5
/// iterations at 45°, then 5 at 15° ([`estimate_gravity`]).
pub const REFERENCE_GRAVITY_STAGES: [(f64, usize); 2] = [(45.0, 5), (15.0, 5)];

/// Settings of the HHA encoder. [`HhaConfig::default`] is the reference (MATLAB) behaviour.
#[derive(Debug, Clone, PartialEq)]
pub struct HhaConfig {
    /// Window radius for the normals of the angle channel (3).
    pub normal_radius: usize,
    /// Window radius for the normals used by the gravity estimate (10).
    pub gravity_radius: usize,
    /// `(threshold in degrees, iterations)` of each gravity-estimation stage.
    pub gravity_stages: Vec<(f64, usize)>,
    /// Use MATLAB's 1-based pixel coordinates (`u + 1`, `v + 1`) in the back-projection, as the
    /// reference does with its intrinsics (DESIGN §4). Set to `false` for intrinsics in the
    /// 0-based OpenCV convention of the rest of the project.
    pub one_based_pixels: bool,
}

impl Default for HhaConfig {
    fn default() -> Self {
        HhaConfig {
            normal_radius: 3,
            gravity_radius: 10,
            gravity_stages: REFERENCE_GRAVITY_STAGES.to_vec(),
            one_based_pixels: true,
        }
    }
}

/// The full result of HHA encoding, with the geometric by-products the registration uses.
#[derive(Debug, Clone)]
pub struct Hha {
    /// `[disparity, height, angle]` per pixel, 8-bit.
    pub image: ImageBuf<[u8; 3]>,
    /// Estimated gravity ("down", +y in the camera frame when the camera is level) as a unit
    /// vector in the camera frame.
    pub gravity_down: Vector3<f64>,
    /// Height in cm of the lowest point below the camera along gravity (the floor estimate,
    /// before the −130 cm fallback).
    pub lowest_point_cm: f64,
    /// Unit normals (radius `normal_radius`), NaN where undefined.
    pub normals: Vec<Vector3<f64>>,
}

/// Encodes `depth` (metres; hole-filled or raw) as HHA. `missing[i]` marks pixels whose depth
/// was not measured (the reference takes this from the raw depth); they do not contribute to
/// the normals but still receive values, exactly as in the MATLAB code.
pub fn encode(
    depth: &DepthMap,
    missing: &[bool],
    k: &Intrinsics,
    config: &HhaConfig,
) -> Result<Hha, GeometryError> {
    let (w, h) = depth.size();
    if missing.len() != depth.len() {
        return Err(GeometryError::SizeMismatch(format!(
            "missing-pixel mask has {} entries for a {w}x{h} depth map",
            missing.len()
        )));
    }
    if depth.is_empty() {
        return Err(GeometryError::Degenerate("empty depth map".into()));
    }
    let offset = if config.one_based_pixels { 1.0 } else { 0.0 };
    // Depth in centimetres (z = 100·D) and the unmasked point cloud.
    let z_cm: Vec<f64> = depth.data.iter().map(|&d| 100.0 * d as f64).collect();
    let valid: Vec<bool> = (0..depth.len())
        .map(|i| !missing[i] && z_cm[i].is_finite() && z_cm[i] > 0.0)
        .collect();
    if !valid.iter().any(|&v| v) {
        return Err(GeometryError::Degenerate(
            "depth map has no valid (measured, positive) pixel".into(),
        ));
    }
    let point = |i: usize| -> Vector3<f64> {
        let (u, v) = ((i % w) as f64 + offset, (i / w) as f64 + offset);
        let z = z_cm[i];
        Vector3::new((u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z)
    };

    let sums = WindowSums::new(w, h, &z_cm, &valid);
    let normals_angle = sums.normals(config.normal_radius, k, offset, &point);
    let normals_gravity = if config.gravity_radius == config.normal_radius {
        normals_angle.clone()
    } else {
        sums.normals(config.gravity_radius, k, offset, &point)
    };

    let gravity = estimate_gravity(&normals_gravity, &config.gravity_stages);
    let rotation = rotation_between(&Vector3::y(), &gravity);
    // Height: −y of the cloud rotated by Rᵀ, i.e. h = −(R e_y)·p = −gravity·p for R ≠ I.
    let row_y = rotation.transpose().row(1).transpose();
    let mut heights: Vec<f64> = (0..depth.len()).map(|i| -row_y.dot(&point(i))).collect();
    let lowest = heights
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(f64::INFINITY, f64::min);
    let floor = if lowest > -90.0 { -130.0 } else { lowest };
    for v in &mut heights {
        *v -= floor;
    }

    let data = (0..depth.len())
        .map(|i| {
            let disparity = 31000.0 / z_cm[i].max(100.0);
            let n = normals_angle[i];
            // MATLAB's max(-1, NaN) is -1, so an undefined normal gives 180°.
            let cos = n.dot(&gravity);
            let angle = if cos.is_nan() {
                180.0
            } else {
                cos.clamp(-1.0, 1.0).acos().to_degrees()
            };
            [
                matlab_u8(disparity),
                matlab_u8(heights[i]),
                matlab_u8(angle + 128.0 - 90.0),
            ]
        })
        .collect();
    Ok(Hha {
        image: ImageBuf {
            width: w,
            height: h,
            data,
        },
        gravity_down: gravity,
        lowest_point_cm: lowest,
        normals: normals_angle,
    })
}

/// MATLAB's `uint8()`: round half away from zero, saturate, NaN → 0.
#[inline]
fn matlab_u8(v: f64) -> u8 {
    if v.is_nan() {
        0
    } else {
        v.round().clamp(0.0, 255.0) as u8
    }
}

/// Integral images of the per-pixel terms of the normal equations, in pixel coordinates.
struct WindowSums {
    w: usize,
    h: usize,
    /// `(w + 1) × (h + 1)` cumulative sums.
    table: Vec<Moments>,
}

#[derive(Clone, Copy, Default)]
struct Moments {
    n: i64,
    su: i64,
    sv: i64,
    suu: i64,
    svv: i64,
    suv: i64,
    c: f64,
    cu: f64,
    cv: f64,
}

impl Moments {
    #[inline]
    fn combine(a: &Moments, b: &Moments, c: &Moments, d: &Moments) -> Moments {
        // a − b − c + d
        Moments {
            n: a.n - b.n - c.n + d.n,
            su: a.su - b.su - c.su + d.su,
            sv: a.sv - b.sv - c.sv + d.sv,
            suu: a.suu - b.suu - c.suu + d.suu,
            svv: a.svv - b.svv - c.svv + d.svv,
            suv: a.suv - b.suv - c.suv + d.suv,
            c: a.c - b.c - c.c + d.c,
            cu: a.cu - b.cu - c.cu + d.cu,
            cv: a.cv - b.cv - c.cv + d.cv,
        }
    }
}

impl WindowSums {
    fn new(w: usize, h: usize, z_cm: &[f64], valid: &[bool]) -> Self {
        let stride = w + 1;
        let mut table = vec![Moments::default(); stride * (h + 1)];
        for v in 0..h {
            let mut row = Moments::default();
            for u in 0..w {
                let i = v * w + u;
                if valid[i] {
                    let (ui, vi) = (u as i64, v as i64);
                    let c = 1.0 / z_cm[i];
                    row.n += 1;
                    row.su += ui;
                    row.sv += vi;
                    row.suu += ui * ui;
                    row.svv += vi * vi;
                    row.suv += ui * vi;
                    row.c += c;
                    row.cu += c * u as f64;
                    row.cv += c * v as f64;
                }
                let above = table[v * stride + u + 1];
                table[(v + 1) * stride + u + 1] = Moments {
                    n: above.n + row.n,
                    su: above.su + row.su,
                    sv: above.sv + row.sv,
                    suu: above.suu + row.suu,
                    svv: above.svv + row.svv,
                    suv: above.suv + row.suv,
                    c: above.c + row.c,
                    cu: above.cu + row.cu,
                    cv: above.cv + row.cv,
                };
            }
        }
        WindowSums { w, h, table }
    }

    /// Unit normals for window radius `r`, oriented as the reference does; NaN where the
    /// window has no usable plane.
    fn normals(
        &self,
        r: usize,
        k: &Intrinsics,
        offset: f64,
        point: &dyn Fn(usize) -> Vector3<f64>,
    ) -> Vec<Vector3<f64>> {
        let (w, h) = (self.w, self.h);
        let stride = w + 1;
        let mut out = Vec::with_capacity(w * h);
        for v in 0..h {
            let v0 = v.saturating_sub(r);
            let v1 = (v + r + 1).min(h);
            for u in 0..w {
                let u0 = u.saturating_sub(r);
                let u1 = (u + r + 1).min(w);
                let m = Moments::combine(
                    &self.table[v1 * stride + u1],
                    &self.table[v0 * stride + u1],
                    &self.table[v1 * stride + u0],
                    &self.table[v0 * stride + u0],
                );
                let (ui, vi) = (u as i64, v as i64);
                // Moments of the offsets du = u_j − u, dv = v_j − v (exact integers).
                let sdu = m.su - ui * m.n;
                let sdv = m.sv - vi * m.n;
                let sduu = m.suu - 2 * ui * m.su + ui * ui * m.n;
                let sdvv = m.svv - 2 * vi * m.sv + vi * vi * m.n;
                let sduv = m.suv - ui * m.sv - vi * m.su + ui * vi * m.n;
                let (a1, a2, a3, a4, a5, a6) = (
                    sduu as f64,
                    sduv as f64,
                    sdu as f64,
                    sdvv as f64,
                    sdv as f64,
                    m.n as f64,
                );
                let b1 = m.cu - u as f64 * m.c;
                let b2 = m.cv - v as f64 * m.c;
                let b3 = m.c;
                // adj(AᵀA)·Aᵀb of the symmetric system [a1 a2 a3; a2 a4 a5; a3 a5 a6].
                let adj_a = a4 * a6 - a5 * a5;
                let adj_d = -(a2 * a6 - a3 * a5);
                let adj_g = a2 * a5 - a3 * a4;
                let adj_e = a1 * a6 - a3 * a3;
                let adj_h = -(a1 * a5 - a2 * a3);
                let adj_k = a1 * a4 - a2 * a2;
                let n1 = adj_a * b1 + adj_d * b2 + adj_g * b3;
                let n2 = adj_d * b1 + adj_e * b2 + adj_h * b3;
                let n3 = adj_g * b1 + adj_h * b2 + adj_k * b3;
                // Back to the reference's coordinates [X/Z, Y/Z, 1] (affine, det > 0).
                let pu = u as f64 + offset - k.cx;
                let pv = v as f64 + offset - k.cy;
                let mut n = Vector3::new(k.fx * n1, k.fy * n2, n3 - pu * n1 - pv * n2);
                let norm = n.norm();
                if !norm.is_finite() || norm <= 0.0 {
                    out.push(Vector3::repeat(f64::NAN));
                    continue;
                }
                n /= norm;
                if n.z < 0.0 {
                    n = -n;
                }
                let s = n.dot(&point(v * w + u));
                if s < 0.0 {
                    n = -n;
                }
                out.push(n);
            }
        }
        out
    }
}

/// Gravity direction from a normal field (reference `getYDir`): starting from the camera's
/// image-down axis, each iteration splits normals into those nearly parallel to the current
/// estimate (floor, ceiling, table tops) and those nearly perpendicular (walls), and takes the
/// eigenvector of `Σ_W nnᵀ − Σ_F nnᵀ` with the smallest eigenvalue.
pub fn estimate_gravity(normals: &[Vector3<f64>], stages: &[(f64, usize)]) -> Vector3<f64> {
    let mut y = Vector3::y();
    for &(thresh_deg, iterations) in stages {
        let (cos_t, sin_t) = (thresh_deg.to_radians().cos(), thresh_deg.to_radians().sin());
        for _ in 0..iterations {
            let mut a = [0.0f64; 6];
            for n in normals {
                let s = y.dot(n);
                if s.is_nan() {
                    continue;
                }
                let sign = if s.abs() > cos_t {
                    -1.0
                } else if s.abs() < sin_t {
                    1.0
                } else {
                    continue;
                };
                a[0] += sign * n.x * n.x;
                a[1] += sign * n.x * n.y;
                a[2] += sign * n.x * n.z;
                a[3] += sign * n.y * n.y;
                a[4] += sign * n.y * n.z;
                a[5] += sign * n.z * n.z;
            }
            let m = Matrix3::new(a[0], a[1], a[2], a[1], a[3], a[4], a[2], a[4], a[5]);
            let eig = SymmetricEigen::new(m);
            let (imin, _) =
                eig.eigenvalues
                    .iter()
                    .enumerate()
                    .fold(
                        (0, f64::INFINITY),
                        |best, (i, &e)| if e < best.1 { (i, e) } else { best },
                    );
            let new_y: Vector3<f64> = eig.eigenvectors.column(imin).into_owned();
            y = if y.dot(&new_y) < 0.0 { -new_y } else { new_y };
        }
    }
    y
}

/// Rotation taking unit vector `from` onto unit vector `to` (Rodrigues; reference
/// `getRMatrix`): identity when the angle is at most 0.1°.
pub fn rotation_between(from: &Vector3<f64>, to: &Vector3<f64>) -> Matrix3<f64> {
    let axis = from.cross(to);
    let phi = from.dot(to).clamp(-1.0, 1.0).acos();
    if phi.to_degrees().abs() <= 0.1 || axis.norm() == 0.0 {
        return Matrix3::identity();
    }
    let ax = axis / axis.norm();
    let s = Matrix3::new(0.0, -ax.z, ax.y, ax.z, 0.0, -ax.x, -ax.y, ax.x, 0.0);
    Matrix3::identity() + s * phi.sin() + s * s * (1.0 - phi.cos())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera 1.5 m above a floor, pitched down by 20°, with a wall ahead.
    fn synthetic_room(pitch: f64) -> (DepthMap, Intrinsics) {
        let k = Intrinsics::from_horizontal_fov(160, 120, 60f64.to_radians());
        let (w, h) = (160, 120);
        let mut depth = DepthMap::filled(w, h, 0.0);
        // Camera frame: y down. World: floor at y_w = 1.5 (down), wall at z_w = 4.
        let (c, s) = (pitch.cos(), pitch.sin());
        for v in 0..h {
            for u in 0..w {
                let ray = Vector3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0);
                // Camera pitched down: world ray = Rx(pitch) ray.
                let wr = Vector3::new(ray.x, c * ray.y + s * ray.z, -s * ray.y + c * ray.z);
                let t_floor = if wr.y > 1e-9 {
                    1.5 / wr.y
                } else {
                    f64::INFINITY
                };
                let t_wall = if wr.z > 1e-9 {
                    4.0 / wr.z
                } else {
                    f64::INFINITY
                };
                let t = t_floor.min(t_wall);
                *depth.get_mut(u, v) = t as f32; // ray has z = 1 in camera frame: t is z-depth
            }
        }
        (depth, k)
    }

    #[test]
    fn gravity_of_a_pitched_camera_is_recovered() {
        for pitch_deg in [0.0f64, 10.0, 20.0] {
            let pitch = pitch_deg.to_radians();
            let (depth, k) = synthetic_room(pitch);
            let missing = vec![false; depth.len()];
            let cfg = HhaConfig {
                one_based_pixels: false,
                ..HhaConfig::default()
            };
            let hha = encode(&depth, &missing, &k, &cfg).unwrap();
            // World down (0,1,0) seen from the pitched camera: Rx(pitch)ᵀ · (0,1,0).
            let expected = Vector3::new(0.0, pitch.cos(), pitch.sin());
            let err = hha
                .gravity_down
                .dot(&expected)
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees();
            assert!(err < 0.5, "pitch {pitch_deg}°: gravity off by {err}°");
            // Floor pixels: angle ≈ 0° → channel ≈ 38; wall pixels ≈ 90° → 128.
            let floor_px = hha.image.get(80, 115)[2];
            let wall_px = hha.image.get(80, 20)[2];
            assert!(
                (floor_px as i32 - 38).abs() <= 2,
                "floor angle channel {floor_px}"
            );
            assert!(
                (wall_px as i32 - 128).abs() <= 2,
                "wall angle channel {wall_px}"
            );
            // Height of floor pixels ≈ 0 above the −130 cm fallback? The floor is 150 cm
            // below the camera, so the lowest point is the floor: height ≈ 0.
            assert!(hha.image.get(80, 115)[1] <= 2);
        }
    }

    #[test]
    fn plane_normals_are_exact() {
        // A tilted plane: every window normal must equal the plane normal.
        let k = Intrinsics::from_horizontal_fov(64, 48, 1.0);
        let n_true = Vector3::new(0.3, -0.4, -1.0).normalize();
        let d = 2.0; // plane n·X = −d  (facing the camera)
        let mut depth = DepthMap::filled(64, 48, 0.0);
        for v in 0..48 {
            for u in 0..64 {
                let ray = Vector3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0);
                *depth.get_mut(u, v) = (-d / n_true.dot(&ray)) as f32;
            }
        }
        let missing = vec![false; depth.len()];
        let cfg = HhaConfig {
            one_based_pixels: false,
            ..HhaConfig::default()
        };
        let hha = encode(&depth, &missing, &k, &cfg).unwrap();
        for n in &hha.normals {
            // Orientation rule of the reference: n_z ≥ 0, then n·p ≥ 0.
            let err = n.dot(&n_true).abs();
            assert!(err > 1.0 - 1e-6, "normal {n:?} vs {n_true:?}");
        }
    }

    #[test]
    fn bad_input_is_rejected() {
        let depth = DepthMap::filled(4, 4, 1.0);
        let k = Intrinsics::from_horizontal_fov(4, 4, 1.0);
        assert!(encode(&depth, &[false; 3], &k, &HhaConfig::default()).is_err());
        assert!(encode(&depth, &[true; 16], &k, &HhaConfig::default()).is_err());
    }
}
