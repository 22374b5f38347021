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

/// Rows (5 bits, MSB = left column) of a 5×7 bitmap glyph; lowercase letters use the capitals.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x0A, 0x04, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '.' => [0, 0, 0, 0, 0, 0x0C, 0x0C],
        ',' => [0, 0, 0, 0, 0x0C, 0x04, 0x08],
        '-' => [0, 0, 0, 0x1F, 0, 0, 0],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '=' => [0, 0, 0x1F, 0, 0x1F, 0, 0],
        '<' => [0x02, 0x04, 0x08, 0x10, 0x08, 0x04, 0x02],
        '>' => [0x08, 0x04, 0x02, 0x01, 0x02, 0x04, 0x08],
        ':' => [0, 0x0C, 0x0C, 0, 0x0C, 0x0C, 0],
        '/' => [0, 0x01, 0x02, 0x04, 0x08, 0x10, 0],
        '+' => [0, 0x04, 0x04, 0x1F, 0x04, 0x04, 0],
        _ => [0; 7],
    }
}

/// Width in pixels of `text` drawn at `scale` by [`draw_text`].
pub fn text_width(text: &str, scale: usize) -> usize {
    text.chars().count() * 6 * scale
}

/// Draws `text` with its top-left corner at `(x, y)` in a 5×7 bitmap font, `scale` pixels per
/// font pixel (for labels on plots and contact sheets; ASCII letters, digits and `.,-%()=<>:/+`).
pub fn draw_text(img: &mut RgbImage, x: i64, y: i64, text: &str, colour: [u8; 3], scale: usize) {
    let s = scale.max(1) as i64;
    for (i, c) in text.chars().enumerate() {
        let rows = glyph(c);
        let ox = x + i as i64 * 6 * s;
        for (r, bits) in rows.iter().enumerate() {
            for col in 0..5 {
                if bits >> (4 - col) & 1 == 1 {
                    for dy in 0..s {
                        for dx in 0..s {
                            put(img, ox + col * s + dx, y + r as i64 * s + dy, colour);
                        }
                    }
                }
            }
        }
    }
}

fn put(img: &mut RgbImage, x: i64, y: i64, colour: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as usize) < img.width && (y as usize) < img.height {
        img.data[y as usize * img.width + x as usize] = colour;
    }
}

/// A straight line of the given thickness (pixels) from `a` to `b`.
pub fn draw_line(
    img: &mut RgbImage,
    a: (f64, f64),
    b: (f64, f64),
    colour: [u8; 3],
    thickness: usize,
) {
    let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
    let r = thickness as i64 / 2;
    for i in 0..=steps {
        let t = i as f64 / steps as f64;
        let (x, y) = (
            (a.0 + (b.0 - a.0) * t).round() as i64,
            (a.1 + (b.1 - a.1) * t).round() as i64,
        );
        for dy in -r..=r {
            for dx in -r..=r {
                put(img, x + dx, y + dy, colour);
            }
        }
    }
}

/// A filled square marker of half-size `r` centred at `(x, y)`.
pub fn draw_marker(img: &mut RgbImage, x: f64, y: f64, r: i64, colour: [u8; 3]) {
    for dy in -r..=r {
        for dx in -r..=r {
            put(img, x.round() as i64 + dx, y.round() as i64 + dy, colour);
        }
    }
}
