//! Pictures for people: an orthographic top-down splat of a point cloud (by colour or by
//! label), used by reports. Depth and label colourisation live in [`crate::io`].

use crate::cloud::PointCloud;
use crate::image_buf::{ImageBuf, RgbImage};
use crate::labels;
use nalgebra::Vector3;

/// How points are coloured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColorBy {
    Rgb,
    Label,
}

/// Renders `cloud` seen from above along −`up` (orthographic, `size` pixels on the longer
/// side, white background); higher points are drawn over lower ones, and points above
/// `max_height` (m above the lowest point, e.g. the ceiling) are skipped.
pub fn top_down(
    cloud: &PointCloud,
    up: Vector3<f32>,
    size: usize,
    color_by: ColorBy,
    max_height: f32,
) -> RgbImage {
    let up = up.try_normalize(1e-9).unwrap_or(Vector3::z());
    let e1 = up
        .cross(&Vector3::x())
        .try_normalize(1e-6)
        .unwrap_or_else(|| up.cross(&Vector3::y()).normalize());
    let e2 = up.cross(&e1);
    let proj: Vec<(f32, f32, f32)> = cloud
        .points
        .iter()
        .map(|p| (p.coords.dot(&e1), p.coords.dot(&e2), p.coords.dot(&up)))
        .collect();
    if proj.is_empty() {
        return ImageBuf::filled(size, size, [255, 255, 255]);
    }
    let lo_h = proj.iter().map(|p| p.2).fold(f32::INFINITY, f32::min);
    let keep: Vec<usize> = (0..proj.len())
        .filter(|&i| proj[i].2 - lo_h <= max_height)
        .collect();
    let (mut a0, mut a1, mut b0, mut b1) = (
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::INFINITY,
        f32::NEG_INFINITY,
    );
    for &i in &keep {
        a0 = a0.min(proj[i].0);
        a1 = a1.max(proj[i].0);
        b0 = b0.min(proj[i].1);
        b1 = b1.max(proj[i].1);
    }
    let span = (a1 - a0).max(b1 - b0).max(1e-3);
    let scale = (size as f32 - 9.0) / span;
    let (w, h) = (
        ((a1 - a0) * scale) as usize + 9,
        ((b1 - b0) * scale) as usize + 9,
    );
    let mut img = ImageBuf::filled(w, h, [255u8, 255, 255]);
    let mut zbuf = vec![f32::NEG_INFINITY; w * h];
    let r = ((0.012 * scale).round() as isize).clamp(0, 4);
    for &i in &keep {
        let (a, b, z) = proj[i];
        let (u, v) = (
            ((a - a0) * scale) as isize + 4,
            ((b1 - b) * scale) as isize + 4,
        );
        let c = match color_by {
            ColorBy::Rgb => cloud.colors[i],
            ColorBy::Label => labels::color(cloud.labels[i]),
        };
        for dv in -r..=r {
            for du in -r..=r {
                let (x, y) = (u + du, v + dv);
                if x < 0 || y < 0 || x >= w as isize || y >= h as isize {
                    continue;
                }
                let k = y as usize * w + x as usize;
                if z > zbuf[k] {
                    zbuf[k] = z;
                    img.data[k] = c;
                }
            }
        }
    }
    img
}
