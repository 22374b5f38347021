//! Cameras (DESIGN §1): pinhole intrinsics, poses `T_world_from_camera`, `camera.json`, and
//! the `trajectory.log` pose format of Redwood / Open3D.

use crate::atomic::{read_json, write_json_atomic};
use crate::error::{CoreError, Result};
use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A rigid pose. By convention `T_world_from_camera` maps camera-frame points to the world.
pub type Pose = Isometry3<f64>;

/// Pinhole intrinsics in pixels for an image of `width × height` (OpenCV convention, pixel
/// centres at integer coordinates, 0-based).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: usize,
    pub height: usize,
}

/// The default horizontal field of view used when a photo carries no focal length (DESIGN §1).
pub const DEFAULT_HFOV_DEG: f64 = 60.0;

impl Intrinsics {
    /// The NYU Depth v2 colour camera at 640×480 (from the NYU toolbox; its cx, cy are on
    /// MATLAB's 1-based pixel grid, as the HHA reference expects).
    #[allow(clippy::excessive_precision)]
    pub fn nyu_v2() -> Self {
        Intrinsics {
            fx: 518.857_901_174_501_88,
            fy: 519.469_611_121_274_85,
            cx: 325.582_449_411_190_34,
            cy: 253.736_166_334_004_65,
            width: 640,
            height: 480,
        }
    }

    /// The PrimeSense / Kinect default camera at 640×480 (fx = fy = 525, centre 319.5, 239.5):
    /// Redwood's documented camera, and what Open3D uses for its TUM and SUN RGB-D sample frames.
    pub fn primesense() -> Self {
        Intrinsics {
            fx: 525.0,
            fy: 525.0,
            cx: 319.5,
            cy: 239.5,
            width: 640,
            height: 480,
        }
    }

    /// Intrinsics with square pixels and the principal point at the image centre for a given
    /// horizontal field of view (radians).
    pub fn from_horizontal_fov(width: usize, height: usize, hfov: f64) -> Self {
        let fx = width as f64 / 2.0 / (hfov / 2.0).tan();
        Intrinsics {
            fx,
            fy: fx,
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
            width,
            height,
        }
    }

    /// Intrinsics from a 35 mm-equivalent focal length (EXIF `FocalLengthIn35mmFilm`):
    /// `fx = f35 · width / 36` (DESIGN §1).
    pub fn from_focal_35mm(width: usize, height: usize, f35_mm: f64) -> Self {
        let fx = f35_mm * width as f64 / 36.0;
        Intrinsics {
            fx,
            fy: fx,
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
            width,
            height,
        }
    }

    /// Parses `"fx,fy,cx,cy"` for an image of the given size.
    pub fn parse(text: &str, width: usize, height: usize) -> std::result::Result<Self, String> {
        let values: Vec<f64> = text
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|e| format!("intrinsics '{text}': {e} (expected fx,fy,cx,cy)"))?;
        let [fx, fy, cx, cy] = values[..] else {
            return Err(format!(
                "intrinsics '{text}': expected 4 comma-separated numbers fx,fy,cx,cy, got {}",
                values.len()
            ));
        };
        let k = Intrinsics {
            fx,
            fy,
            cx,
            cy,
            width,
            height,
        };
        k.validate().map(|_| k)
    }

    /// Checks that the focal lengths are positive, every value finite and the principal point
    /// inside the image (`[-0.5, width - 0.5] × [-0.5, height - 0.5]`, pixel centres at
    /// integers; not checked for an image of unknown size). A principal point outside is the
    /// mark of intrinsics for another resolution or a typo: every ray would be bent.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let all = [self.fx, self.fy, self.cx, self.cy];
        if all.iter().any(|v| !v.is_finite()) || self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(format!(
                "intrinsics fx={} fy={} cx={} cy={}: focal lengths must be positive and all values finite",
                self.fx, self.fy, self.cx, self.cy
            ));
        }
        let inside = |c: f64, size: usize| size == 0 || (-0.5..=size as f64 - 0.5).contains(&c);
        if !inside(self.cx, self.width) || !inside(self.cy, self.height) {
            return Err(format!(
                "intrinsics fx={} fy={} cx={} cy={}: the principal point lies outside the {}×{} image \
                 (intrinsics of another resolution? cx, cy are pixels of this photo)",
                self.fx, self.fy, self.cx, self.cy, self.width, self.height
            ));
        }
        Ok(())
    }

    /// The same camera for an image resized to `width × height` (pixel-centre convention).
    pub fn scaled_to(&self, width: usize, height: usize) -> Self {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Intrinsics {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
            width,
            height,
        }
    }

    /// The 3×3 calibration matrix K.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Horizontal field of view in radians.
    pub fn horizontal_fov(&self) -> f64 {
        2.0 * (self.width as f64 / 2.0 / self.fx).atan()
    }

    /// Back-projects pixel `(u, v)` at planar depth `z`: `X = (u − cx) Z / fx`, `Y = (v − cy) Z / fy`.
    #[inline]
    pub fn backproject(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        [(u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z]
    }

    /// Projects a camera-frame point to `(u, v, z)`; `None` behind the camera.
    #[inline]
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 3]> {
        (p[2] > 0.0).then(|| {
            [
                self.fx * p[0] / p[2] + self.cx,
                self.fy * p[1] / p[2] + self.cy,
                p[2],
            ]
        })
    }
}

/// Builds a pose from a row-major 4×4 matrix, re-orthonormalising its rotation block.
/// Fails when the block is far from a rotation (|det − 1| > 1e-3 or not orthogonal).
pub fn pose_from_matrix(m: &Matrix4<f64>) -> std::result::Result<Pose, String> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err("pose contains a non-finite value".into());
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let ortho = (r.transpose() * r - Matrix3::identity()).abs().max();
    if ortho > 1e-3 || (r.determinant() - 1.0).abs() > 1e-3 {
        return Err(format!(
            "pose rotation block is not a rotation (orthogonality error {ortho:.2e}, det {:.4})",
            r.determinant()
        ));
    }
    let rot = Rotation3::from_matrix(&r);
    let t = Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    Ok(Isometry3::from_parts(
        t,
        UnitQuaternion::from_rotation_matrix(&rot),
    ))
}

/// Row-major 4×4 array of a pose (the JSON form).
pub fn pose_to_rows(pose: &Pose) -> [[f64; 4]; 4] {
    let m = pose.to_homogeneous();
    let mut rows = [[0.0; 4]; 4];
    for (r, row) in rows.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = m[(r, c)];
        }
    }
    rows
}

/// Pose from a row-major 4×4 array.
pub fn pose_from_rows(rows: &[[f64; 4]; 4]) -> std::result::Result<Pose, String> {
    let m = Matrix4::from_fn(|r, c| rows[r][c]);
    pose_from_matrix(&m)
}

/// The on-disk `camera.json` of a view (DESIGN §2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraFile {
    pub intrinsics: Intrinsics,
    /// Row-major `T_world_from_camera`.
    #[serde(rename = "T_world_from_camera")]
    pub t_world_from_camera: [[f64; 4]; 4],
}

/// A view's camera: intrinsics and pose.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    pub world_from_camera: Pose,
}

impl Camera {
    /// Reads `camera.json`.
    pub fn read(path: &Path) -> Result<Self> {
        let file: CameraFile = read_json(path)?;
        file.intrinsics
            .validate()
            .map_err(|m| CoreError::format(path, m))?;
        let pose =
            pose_from_rows(&file.t_world_from_camera).map_err(|m| CoreError::format(path, m))?;
        Ok(Camera {
            intrinsics: file.intrinsics,
            world_from_camera: pose,
        })
    }

    /// Writes `camera.json` atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        let file = CameraFile {
            intrinsics: self.intrinsics,
            t_world_from_camera: pose_to_rows(&self.world_from_camera),
        };
        write_json_atomic(path, &file)
    }
}

/// Reads intrinsics from a file: a `camera.json`, a JSON object with `fx fy cx cy width height`,
/// Open3D's `PinholeCameraIntrinsic` JSON (`width`, `height`, column-major `intrinsic_matrix`),
/// or a text file holding a 3×3 K matrix (9 numbers) or `fx fy cx cy` (then `width`/`height`
/// come from the arguments).
pub fn read_intrinsics_file(path: &Path, width: usize, height: usize) -> Result<Intrinsics> {
    let text = std::fs::read_to_string(path).map_err(|e| CoreError::io(path, e))?;
    let k = if text.trim_start().starts_with('{') {
        let value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| CoreError::Json {
                path: path.to_path_buf(),
                cause: e,
            })?;
        let obj = value.get("intrinsics").unwrap_or(&value);
        if let Some(m) = obj.get("intrinsic_matrix").and_then(|m| m.as_array()) {
            let m: Vec<f64> = m.iter().filter_map(|v| v.as_f64()).collect();
            if m.len() != 9 {
                return Err(CoreError::format(
                    path,
                    "intrinsic_matrix must hold 9 numbers",
                ));
            }
            let dim = |key: &str, default: usize| {
                obj.get(key)
                    .and_then(|v| v.as_u64())
                    .map(|v| v as usize)
                    .unwrap_or(default)
            };
            // Open3D stores K column-major.
            Intrinsics {
                fx: m[0],
                fy: m[4],
                cx: m[6],
                cy: m[7],
                width: dim("width", width),
                height: dim("height", height),
            }
        } else {
            let mut obj = obj.clone();
            if let Some(map) = obj.as_object_mut() {
                map.entry("width").or_insert(width.into());
                map.entry("height").or_insert(height.into());
            }
            serde_json::from_value(obj).map_err(|e| CoreError::Json {
                path: path.to_path_buf(),
                cause: e,
            })?
        }
    } else {
        let nums: Vec<f64> = text
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|s| !s.is_empty())
            .map(|s| s.parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|e| CoreError::format(path, format!("not a number: {e}")))?;
        match nums.len() {
            9 => Intrinsics {
                fx: nums[0],
                fy: nums[4],
                cx: nums[2],
                cy: nums[5],
                width,
                height,
            },
            4 => Intrinsics {
                fx: nums[0],
                fy: nums[1],
                cx: nums[2],
                cy: nums[3],
                width,
                height,
            },
            n => {
                return Err(CoreError::format(
                    path,
                    format!(
                        "expected a 3x3 matrix (9 numbers) or fx fy cx cy (4), found {n} numbers"
                    ),
                ));
            }
        }
    };
    k.validate().map_err(|m| CoreError::format(path, m))?;
    Ok(k)
}

/// Reads a `trajectory.log` (Redwood / Open3D): blocks of a header line `i j k` followed by
/// four rows of a camera-to-world 4×4 matrix. Returns the poses in file order.
pub fn read_trajectory_log(path: &Path) -> Result<Vec<Pose>> {
    let text = std::fs::read_to_string(path).map_err(|e| CoreError::io(path, e))?;
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    if lines.is_empty() || !lines.len().is_multiple_of(5) {
        return Err(CoreError::format(
            path,
            format!(
                "expected blocks of 5 lines (header + 4 matrix rows), found {} non-empty lines",
                lines.len()
            ),
        ));
    }
    let mut poses = Vec::with_capacity(lines.len() / 5);
    for (b, block) in lines.chunks(5).enumerate() {
        let mut m = Matrix4::zeros();
        for r in 0..4 {
            let row: Vec<f64> = block[r + 1]
                .split_whitespace()
                .map(|s| s.parse::<f64>())
                .collect::<std::result::Result<_, _>>()
                .map_err(|e| CoreError::format(path, format!("line {}: {e}", b * 5 + r + 2)))?;
            if row.len() != 4 {
                return Err(CoreError::format(
                    path,
                    format!(
                        "line {}: expected 4 numbers, found {}",
                        b * 5 + r + 2,
                        row.len()
                    ),
                ));
            }
            for c in 0..4 {
                m[(r, c)] = row[c];
            }
        }
        let pose = pose_from_matrix(&m)
            .map_err(|msg| CoreError::format(path, format!("pose {b}: {msg}")))?;
        poses.push(pose);
    }
    Ok(poses)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fov_and_35mm_agree() {
        // 36 mm film width at f35 = 31.18 mm ↔ 60° horizontal FOV.
        let a = Intrinsics::from_horizontal_fov(640, 480, 60f64.to_radians());
        let f35 = 18.0 / (30f64.to_radians()).tan();
        let b = Intrinsics::from_focal_35mm(640, 480, f35);
        assert!((a.fx - b.fx).abs() < 1e-9);
        assert!((a.horizontal_fov().to_degrees() - 60.0).abs() < 1e-9);
    }

    #[test]
    fn project_inverts_backproject() {
        let k = Intrinsics::parse("525,525,319.5,239.5", 640, 480).unwrap();
        let p = k.backproject(100.0, 400.0, 2.0);
        let q = k.project(p).unwrap();
        assert!((q[0] - 100.0).abs() < 1e-12 && (q[1] - 400.0).abs() < 1e-12);
        assert!(Intrinsics::parse("1,2,3", 1, 1).is_err());
        assert!(Intrinsics::parse("-1,2,3,4", 1, 1).is_err());
    }

    /// A principal point outside the photo (intrinsics of the full-size photo given for a
    /// smaller one, a typo) is refused; anywhere inside, edges included, is accepted.
    #[test]
    fn a_principal_point_outside_the_image_is_refused() {
        for ok in [
            "525,525,319.5,239.5",
            "525,525,-0.5,-0.5",
            "525,525,639.5,479.5",
            "500,500,10,470",
        ] {
            assert!(Intrinsics::parse(ok, 640, 480).is_ok(), "{ok}");
        }
        for bad in [
            "525,525,5000,239.5",
            "525,525,319.5,-3",
            "525,525,640,239.5",
            "1500,1500,959.5,539.5",
        ] {
            let e = Intrinsics::parse(bad, 640, 480).unwrap_err();
            assert!(e.contains("outside the 640×480 image"), "{bad}: {e}");
        }
        // The full-size camera, correct for its own photo, is refused for a half-size copy.
        let full = "1500,1500,959.5,539.5";
        assert!(Intrinsics::parse(full, 1920, 1080).is_ok());
        assert!(Intrinsics::parse(full, 640, 480).is_err());
    }

    #[test]
    fn scaling_keeps_centre() {
        let k = Intrinsics::from_horizontal_fov(640, 480, 1.0);
        let s = k.scaled_to(320, 240);
        assert!((s.cx - 159.5).abs() < 1e-12);
        assert!((s.horizontal_fov() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn camera_json_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("camera.json");
        let cam = Camera {
            intrinsics: Intrinsics::from_horizontal_fov(320, 240, 1.0),
            world_from_camera: Isometry3::new(
                nalgebra::Vector3::new(1.0, 2.0, 3.0),
                nalgebra::Vector3::new(0.1, -0.2, 0.3),
            ),
        };
        cam.write(&path).unwrap();
        let back = Camera::read(&path).unwrap();
        assert!(
            (back.world_from_camera.to_homogeneous() - cam.world_from_camera.to_homogeneous())
                .abs()
                .max()
                < 1e-12
        );
        std::fs::write(&path, "{\"intrinsics\": 3}").unwrap();
        let err = Camera::read(&path).unwrap_err().to_string();
        assert!(err.contains("camera.json"), "{err}");
    }
}
