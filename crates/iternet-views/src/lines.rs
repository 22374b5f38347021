//! Straight line segments of a photo and its Manhattan frame from their vanishing points
//! (DESIGN §6b, issue #10). Rooms are built along three perpendicular directions (gravity and
//! two wall directions); the edges of walls, floor, ceiling, doors, windows and most furniture
//! run along them, so their image segments meet at three orthogonal vanishing points. These
//! give the camera's rotation in the room up to the cube's symmetries from pixels alone —
//! where predicted depth's normals are 2–11° off in gravity and 4–45° in all (measured on the
//! generated wide rooms).
//!
//! - [`detect_segments`]: line-support regions grown over pixels of similar gradient
//!   orientation (the region growing of LSD, von Gioi et al., TPAMI 2010, without its
//!   a-contrario validation), each fitted by weighted PCA; Gaussian blur and Sobel gradients
//!   from `kornia-imgproc`.
//! - [`vanishing_frame`]: three orthogonal vanishing directions by RANSAC over hypotheses from
//!   two segments of one direction and one of another (the 2-line minimal solver of Lu et al.,
//!   WACV 2017), refined as one rotation by Gauss–Newton on the segments' residuals; the
//!   direction nearest the (rough) gravity of the depth becomes "down".

use crate::manhattan::ManhattanFrame;
use iternet_core::{Intrinsics, RgbImage};
use iternet_geometry::SplitMix64;
use kornia_image::{Image, ImageSize};
use kornia_imgproc::filter::{gaussian_blur, spatial_gradient_float};
use nalgebra::{Matrix3, Rotation3, Vector3};

/// A straight segment between two pixel positions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineSegment {
    pub a: [f64; 2],
    pub b: [f64; 2],
}

impl LineSegment {
    pub fn length(&self) -> f64 {
        (self.a[0] - self.b[0]).hypot(self.a[1] - self.b[1])
    }
}

/// Settings of [`detect_segments`] and [`vanishing_frame`].
#[derive(Debug, Clone, PartialEq)]
pub struct LineConfig {
    /// Gaussian blur before the gradients (pixels at 640 px width; scales with the width).
    pub blur_sigma: f64,
    /// Gradient magnitude (of 0..1 luminance) below which a pixel belongs to no segment.
    pub min_gradient: f32,
    /// Pixels join a region when their edge direction is within this angle (degrees).
    pub angle_tolerance_deg: f64,
    /// A segment is kept when at least this long (fraction of the image width) and this many
    /// times longer than wide.
    pub min_length: f64,
    pub min_elongation: f64,
    /// At most this many segments (longest first) enter the vanishing-point search.
    pub max_segments: usize,
    /// A segment supports a vanishing direction within this angle (degrees).
    pub inlier_deg: f64,
    pub iterations: usize,
    /// A frame needs segments on "down" and on at least one wall direction, this many each.
    pub min_segments_per_direction: usize,
    /// Photos wider than this are searched downscaled to it.
    pub max_width: usize,
    pub seed: u64,
}

impl Default for LineConfig {
    fn default() -> Self {
        LineConfig {
            blur_sigma: 1.0,
            min_gradient: 0.02,
            angle_tolerance_deg: 22.5,
            min_length: 0.03,
            min_elongation: 4.0,
            max_segments: 200,
            inlier_deg: 1.0,
            iterations: 4000,
            min_segments_per_direction: 4,
            max_width: 1024,
            seed: 11,
        }
    }
}

/// Line segments of `rgb` (see the module doc), in its pixel coordinates. A photo wider than
/// [`LineConfig::max_width`] is searched at that width (vanishing points need no more) and the
/// segments scaled back.
pub fn detect_segments(rgb: &RgbImage, cfg: &LineConfig) -> Vec<LineSegment> {
    let (w, h) = rgb.size();
    if let Some((small, up)) = rgb.shrunk_to_width(cfg.max_width.max(8)) {
        return detect_segments(&small, cfg)
            .into_iter()
            .map(|l| LineSegment {
                a: up(l.a),
                b: up(l.b),
            })
            .collect();
    }
    if w < 8 || h < 8 {
        return Vec::new();
    }
    let gray: Vec<f32> = rgb
        .data
        .iter()
        .map(|p| iternet_core::luma(p) / 255.0)
        .collect();
    let sigma = (cfg.blur_sigma * w as f64 / 640.0).max(0.6) as f32;
    let Some((gx, gy)) = gradients_replicating_the_border(&gray, w, h, sigma) else {
        return Vec::new();
    };
    let (gx, gy) = (gx.as_slice(), gy.as_slice());
    // kornia's Sobel is normalised (1/8): luminance change per pixel.
    let magnitude: Vec<f32> = gx.iter().zip(gy).map(|(x, y)| x.hypot(*y)).collect();
    // The edge (level-line) direction, perpendicular to the gradient.
    let angle: Vec<f64> = gx
        .iter()
        .zip(gy)
        .map(|(x, y)| (*x as f64).atan2(-*y as f64))
        .collect();
    let mut order: Vec<usize> = (0..w * h)
        .filter(|&p| {
            let (u, v) = (p % w, p / w);
            u > 0 && v > 0 && u + 1 < w && v + 1 < h && magnitude[p] >= cfg.min_gradient
        })
        .collect();
    order.sort_by(|&a, &b| magnitude[b].total_cmp(&magnitude[a]));
    let mut used = vec![false; w * h];
    let tol = cfg.angle_tolerance_deg.to_radians();
    let min_len = cfg.min_length * w as f64;
    let mut segments = Vec::new();
    let mut region = Vec::new();
    for &seed in &order {
        if used[seed] {
            continue;
        }
        region.clear();
        region.push(seed);
        used[seed] = true;
        let (mut sx, mut sy) = (angle[seed].cos(), angle[seed].sin());
        let mut region_angle = angle[seed];
        let mut head = 0;
        while head < region.len() {
            let p = region[head];
            head += 1;
            let (u, v) = ((p % w) as isize, (p / w) as isize);
            for dv in -1..=1 {
                for du in -1..=1 {
                    let (x, y) = (u + du, v + dv);
                    if x < 1 || y < 1 || x as usize + 1 >= w || y as usize + 1 >= h {
                        continue;
                    }
                    let q = y as usize * w + x as usize;
                    if used[q] || magnitude[q] < cfg.min_gradient {
                        continue;
                    }
                    let d = (angle[q] - region_angle + std::f64::consts::PI)
                        .rem_euclid(std::f64::consts::TAU)
                        - std::f64::consts::PI;
                    if d.abs() > tol {
                        continue;
                    }
                    used[q] = true;
                    region.push(q);
                    sx += angle[q].cos();
                    sy += angle[q].sin();
                    region_angle = sy.atan2(sx);
                }
            }
        }
        if (region.len() as f64) < min_len {
            continue;
        }
        if let Some(s) = fit_segment(&region, w, &magnitude, min_len, cfg.min_elongation) {
            segments.push(s);
        }
    }
    segments.sort_by(|a, b| b.length().total_cmp(&a.length()));
    segments
}

/// Sobel gradients of the Gaussian-blurred luminance `gray` (`w × h`), computed on a copy
/// padded by replicating its border. kornia's filters treat pixels outside the image as zero,
/// which darkens the blurred image along its border: the gradient there is a straight edge
/// along every image row and column near the border (15 % of the segments, a fifth of their
/// length, on the generated wide rooms), and those edges vote for the camera's own axes as
/// vanishing directions. With the border replicated the gradient across it is zero.
fn gradients_replicating_the_border(
    gray: &[f32],
    w: usize,
    h: usize,
    sigma: f32,
) -> Option<(Vec<f32>, Vec<f32>)> {
    // The blur's kernel radius (kornia's size for sigma: 2 · round(4σ) + 1) and the Sobel's.
    let pad = (4.0 * sigma).round() as usize + 1;
    let (pw, ph) = (w + 2 * pad, h + 2 * pad);
    let padded: Vec<f32> = (0..ph)
        .flat_map(|y| {
            let sy = y.saturating_sub(pad).min(h - 1);
            (0..pw).map(move |x| gray[sy * w + x.saturating_sub(pad).min(w - 1)])
        })
        .collect();
    let size = ImageSize {
        width: pw,
        height: ph,
    };
    let src = Image::<f32, 1>::new(size, padded).ok()?;
    let mut blurred = Image::<f32, 1>::from_size_val(size, 0.0).ok()?;
    let mut gx = Image::<f32, 1>::from_size_val(size, 0.0).ok()?;
    let mut gy = Image::<f32, 1>::from_size_val(size, 0.0).ok()?;
    gaussian_blur(&src, &mut blurred, (0, 0), (sigma, sigma)).ok()?;
    spatial_gradient_float(&blurred, &mut gx, &mut gy).ok()?;
    let crop = |g: &[f32]| -> Vec<f32> {
        (0..h)
            .flat_map(|y| {
                g[(y + pad) * pw + pad..(y + pad) * pw + pad + w]
                    .iter()
                    .copied()
            })
            .collect()
    };
    Some((crop(gx.as_slice()), crop(gy.as_slice())))
}

/// Weighted PCA of a region's pixels: the principal axis, its extent and the width across it.
fn fit_segment(
    region: &[usize],
    w: usize,
    magnitude: &[f32],
    min_len: f64,
    min_elongation: f64,
) -> Option<LineSegment> {
    let (mut sw, mut cx, mut cy) = (0.0, 0.0, 0.0);
    for &p in region {
        let m = magnitude[p] as f64;
        sw += m;
        cx += m * (p % w) as f64;
        cy += m * (p / w) as f64;
    }
    let (cx, cy) = (cx / sw, cy / sw);
    let (mut xx, mut xy, mut yy) = (0.0, 0.0, 0.0);
    for &p in region {
        let m = magnitude[p] as f64;
        let (dx, dy) = ((p % w) as f64 - cx, (p / w) as f64 - cy);
        xx += m * dx * dx;
        xy += m * dx * dy;
        yy += m * dy * dy;
    }
    let theta = 0.5 * (2.0 * xy).atan2(xx - yy);
    let (dx, dy) = (theta.cos(), theta.sin());
    let (mut lo, mut hi, mut spread) = (f64::MAX, f64::MIN, 0.0);
    for &p in region {
        let (ox, oy) = ((p % w) as f64 - cx, (p / w) as f64 - cy);
        let t = ox * dx + oy * dy;
        lo = lo.min(t);
        hi = hi.max(t);
        spread += (ox * -dy + oy * dx).powi(2);
    }
    let length = hi - lo;
    let width = 2.0 * (spread / region.len() as f64).sqrt() + 1.0;
    (length >= min_len && length >= min_elongation * width).then_some(LineSegment {
        a: [cx + lo * dx, cy + lo * dy],
        b: [cx + hi * dx, cy + hi * dy],
    })
}

/// The normal of a segment's interpretation plane (through the camera centre) and its weight.
fn plane_normal(s: &LineSegment, k: &Intrinsics) -> Vector3<f64> {
    let ray = |p: [f64; 2]| Vector3::new((p[0] - k.cx) / k.fx, (p[1] - k.cy) / k.fy, 1.0);
    ray(s.a).cross(&ray(s.b)).normalize()
}

/// The refined frame replaces the RANSAC hypothesis unless it explains less than this share
/// of the segment length the hypothesis did (the refinement trades a few segments at the
/// inlier angle's edge for a better fit of the others, so "no less" would undo it).
const REFINED_KEEPS: f64 = 0.5;
/// The most the depth's rough gravity may lie from the image's down axis to pick "down".
const MAX_ROUGH_DOWN_TILT_DEG: f64 = 45.0;

/// The columns of a rotation.
fn columns(r: &Rotation3<f64>) -> [Vector3<f64>; 3] {
    let m = r.matrix();
    [m.column(0).into(), m.column(1).into(), m.column(2).into()]
}

/// The Manhattan frame of a photo from its segments (see the module doc); `rough_down` picks
/// which vanishing direction is gravity (the camera's image-down axis when `None`). `None`
/// when the segments show fewer than two supported directions.
pub fn vanishing_frame(
    segments: &[LineSegment],
    k: &Intrinsics,
    rough_down: Option<Vector3<f64>>,
    cfg: &LineConfig,
) -> Option<ManhattanFrame> {
    let segs = &segments[..segments.len().min(cfg.max_segments)];
    if segs.len() < 2 * cfg.min_segments_per_direction {
        return None;
    }
    let normals: Vec<Vector3<f64>> = segs.iter().map(|s| plane_normal(s, k)).collect();
    let weights: Vec<f64> = segs.iter().map(|s| s.length()).collect();
    let sin_tol = cfg.inlier_deg.to_radians().sin();
    let score = |d: &[Vector3<f64>; 3]| -> f64 {
        normals
            .iter()
            .zip(&weights)
            .filter(|(n, _)| d.iter().any(|v| n.dot(v).abs() < sin_tol))
            .map(|(_, w)| w)
            .sum()
    };
    let n = normals.len();
    let mut rng = SplitMix64::new(cfg.seed);
    let mut best: Option<([Vector3<f64>; 3], f64)> = None;
    for _ in 0..cfg.iterations {
        let (a, b, c) = (rng.below(n), rng.below(n), rng.below(n));
        if a == b || b == c || a == c {
            continue;
        }
        let Some(d1) = normals[a].cross(&normals[b]).try_normalize(1e-6) else {
            continue;
        };
        let Some(d2) = d1.cross(&normals[c]).try_normalize(1e-6) else {
            continue;
        };
        let d = [d1, d2, d1.cross(&d2)];
        let s = score(&d);
        if best.as_ref().is_none_or(|b| s > b.1) {
            best = Some((d, s));
        }
    }
    let (found, found_score) = best?;
    // Refine the three directions together, as one rotation: Gauss–Newton on SO(3) over the
    // residuals nᵢ · d_k(i) of the segments within the inlier angle of a direction. Refining
    // each direction on its own (the vector most orthogonal to its segments' normals) fails
    // when a direction's few segments lie on one image line: their normals span one plane,
    // any vector in it fits, and the re-orthogonalised frame lost every segment (measured on
    // the generated wide rooms: a frame of 44 true segments refined to 5).
    let nearest = |d: &[Vector3<f64>; 3], nv: &Vector3<f64>| {
        (0..3)
            .map(|q| (q, nv.dot(&d[q])))
            .fold(
                (0, f64::MAX),
                |b, x| if x.1.abs() < b.1.abs() { x } else { b },
            )
    };
    let mut rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&found));
    for _ in 0..5 {
        let d = columns(&rot);
        let (mut h, mut g) = (Matrix3::<f64>::zeros(), Vector3::<f64>::zeros());
        for (nv, w) in normals.iter().zip(&weights) {
            let (q, e) = nearest(&d, nv);
            if e.abs() < sin_tol {
                // d/dδ of nᵀ (exp([δ]×) d) at δ = 0 is (d × n)ᵀ.
                let j = d[q].cross(nv);
                h += *w * j * j.transpose();
                g += *w * e * j;
            }
        }
        let damped = h + Matrix3::identity() * (1e-9 * h.trace()).max(1e-12);
        let Some(step) = damped.cholesky().map(|c| c.solve(&(-g))) else {
            break;
        };
        rot = Rotation3::new(step) * rot;
        if step.norm() < 1e-9 {
            break;
        }
    }
    let refined = columns(&rot);
    // The refinement may not lose most of what the hypothesis explained.
    let d = if score(&refined) >= REFINED_KEEPS * found_score {
        refined
    } else {
        found
    };
    let mut support = [0usize; 3];
    for nv in &normals {
        let (q, e) = nearest(&d, nv);
        if e.abs() < sin_tol {
            support[q] += 1;
        }
    }
    // The depth's gravity decides only if it is one a handheld photo can have: within
    // `MAX_ROUGH_DOWN_TILT_DEG` of the image's down axis (pitch −35° … +10° and a little
    // roll). On predicted depth it is sometimes a wall's normal, and a horizontal vanishing
    // direction became "down" (RN2: 3 of 48 photos, 90° off with the true vertical among
    // their directions to 0.1°).
    let image_down = Vector3::y();
    let rough = rough_down
        .and_then(|r| r.try_normalize(1e-9))
        .filter(|r| r.dot(&image_down) >= MAX_ROUGH_DOWN_TILT_DEG.to_radians().cos())
        .unwrap_or(image_down);
    let (down_idx, _) = (0..3)
        .map(|q| (q, d[q].dot(&rough).abs()))
        .fold((0, -1.0), |b, x| if x.1 > b.1 { x } else { b });
    let down = if d[down_idx].dot(&rough) < 0.0 {
        -d[down_idx]
    } else {
        d[down_idx]
    };
    let others: Vec<usize> = (0..3).filter(|&q| q != down_idx).collect();
    // The wall direction with more segments (either: the other is a quarter turn away).
    let wall_idx = if support[others[0]] >= support[others[1]] {
        others[0]
    } else {
        others[1]
    };
    if support[down_idx] < cfg.min_segments_per_direction
        || support[wall_idx] < cfg.min_segments_per_direction
    {
        return None;
    }
    let wall = d[wall_idx];
    let third = wall.cross(&down);
    let explained: usize = support.iter().sum();
    Some(ManhattanFrame {
        rotation: Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[wall, down, third])),
        wall_support: explained as f64 / n as f64,
        wall_normals: support[wall_idx],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::manhattan::testing::frame;
    use crate::manhattan::{relative_rotations, rotation_angle};

    /// A photo of dark line segments along the three axes of a room turned 25° about gravity
    /// and seen pitched 15° down, 2–6 m away, on a light background with mild noise.
    fn manhattan_photo(k: &Intrinsics, camera_from_room: &Rotation3<f64>) -> RgbImage {
        let (w, h) = (k.width, k.height);
        let mut img = RgbImage::filled(w, h, [200, 200, 200]);
        let mut rng = SplitMix64::new(9);
        for axis in 0..3 {
            let mut dir = Vector3::zeros();
            dir[axis] = 1.0;
            let d = camera_from_room * dir;
            for _ in 0..12 {
                let c = Vector3::new(
                    -2.0 + 4.0 * rng.unit(),
                    -1.5 + 3.0 * rng.unit(),
                    2.5 + 3.5 * rng.unit(),
                );
                for s in 0..400 {
                    let p = c + d * (s as f64 / 400.0 - 0.5) * 1.2;
                    if let Some(q) = k.project([p.x, p.y, p.z]) {
                        for (du, dv) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                            let (u, v) = (q[0].round() as i64 + du, q[1].round() as i64 + dv);
                            if u >= 0 && v >= 0 && (u as usize) < w && (v as usize) < h {
                                *img.get_mut(u as usize, v as usize) = [40, 40, 40];
                            }
                        }
                    }
                }
            }
        }
        for p in &mut img.data {
            let n = (rng.unit() * 12.0) as u8;
            *p = [
                p[0].saturating_add(n),
                p[1].saturating_add(n),
                p[2].saturating_add(n),
            ];
        }
        img
    }

    /// How far `frame` lies from the room frame `camera_from_room`, up to the quarter turns
    /// about gravity (degrees).
    fn frame_error_deg(found: &ManhattanFrame, camera_from_room: &Rotation3<f64>) -> f64 {
        rotation_angle(&relative_rotations(found, &frame(*camera_from_room))[0]).to_degrees()
    }

    #[test]
    fn the_image_border_is_not_a_line() {
        // A plain photo has no straight edges; with kornia's zero padding the blurred border
        // darkened and every side of the photo came out as a segment.
        for w in [320, 640, 1280] {
            let plain = RgbImage::filled(w, w * 3 / 4, [200, 190, 180]);
            let segments = detect_segments(&plain, &LineConfig::default());
            assert!(segments.is_empty(), "{w} px: {segments:?}");
        }
        // An edge that reaches the border keeps its length.
        let mut img = RgbImage::filled(320, 240, [200, 200, 200]);
        for v in 0..240 {
            for u in 160..320 {
                *img.get_mut(u, v) = [60, 60, 60];
            }
        }
        let segments = detect_segments(&img, &LineConfig::default());
        assert_eq!(segments.len(), 1, "{segments:?}");
        assert!(segments[0].length() > 230.0, "{segments:?}");
    }

    /// The image segments of 3-D lines along `axis` of the room (`camera_from_room`), each
    /// through a point `c` and `half` metres to either side of it.
    fn room_segments(
        k: &Intrinsics,
        camera_from_room: &Rotation3<f64>,
        lines: &[(usize, Vector3<f64>, f64)],
    ) -> Vec<LineSegment> {
        lines
            .iter()
            .filter_map(|&(axis, c, half)| {
                let d = camera_from_room * Vector3::ith(axis, 1.0);
                let a = k.project([c.x - d.x * half, c.y - d.y * half, c.z - d.z * half])?;
                let b = k.project([c.x + d.x * half, c.y + d.y * half, c.z + d.z * half])?;
                Some(LineSegment {
                    a: [a[0], a[1]],
                    b: [b[0], b[1]],
                })
            })
            .collect()
    }

    #[test]
    fn a_direction_seen_along_one_image_line_does_not_break_the_frame() {
        let k = Intrinsics::from_horizontal_fov(320, 240, 60f64.to_radians());
        let camera_from_room = Rotation3::from_axis_angle(&Vector3::x_axis(), -20f64.to_radians())
            * Rotation3::from_axis_angle(&Vector3::y_axis(), 35f64.to_radians());
        let mut rng = SplitMix64::new(5);
        let mut lines = Vec::new();
        // Many segments along gravity and one wall direction, spread over the photo ...
        for axis in [0, 1] {
            for _ in 0..15 {
                let c = Vector3::new(
                    -1.5 + 3.0 * rng.unit(),
                    -1.0 + 2.0 * rng.unit(),
                    3.0 + 2.0 * rng.unit(),
                );
                lines.push((axis, c, 0.4));
            }
        }
        // ... and the other wall direction only on one 3-D line (a shelf edge, split in
        // pieces by the objects on it), so its segments' interpretation planes coincide.
        let shelf = Vector3::new(0.2, 0.3, 3.5);
        let along = camera_from_room * Vector3::z();
        for s in [-0.6, -0.2, 0.2, 0.6] {
            lines.push((2, shelf + along * s, 0.15));
        }
        let mut segments = room_segments(&k, &camera_from_room, &lines);
        // Half a pixel of noise on every end point.
        for seg in &mut segments {
            for p in [&mut seg.a, &mut seg.b] {
                p[0] += rng.unit() - 0.5;
                p[1] += rng.unit() - 0.5;
            }
        }
        segments.sort_by(|a, b| b.length().total_cmp(&a.length()));
        let frame = vanishing_frame(&segments, &k, None, &LineConfig::default()).expect("frame");
        let err = frame_error_deg(&frame, &camera_from_room);
        assert!(err < 1.5, "frame {err}° off");
        assert!(frame.wall_support > 0.9, "{frame:?}");
    }

    #[test]
    fn a_sideways_depth_gravity_does_not_pick_a_wall_direction_as_down() {
        let k = Intrinsics::from_horizontal_fov(320, 240, 60f64.to_radians());
        // Room axes: x, z walls, y down; the camera pitched 14° down, turned 30°.
        let camera_from_room = Rotation3::from_axis_angle(&Vector3::x_axis(), -14f64.to_radians())
            * Rotation3::from_axis_angle(&Vector3::y_axis(), 30f64.to_radians());
        let mut rng = SplitMix64::new(8);
        let lines: Vec<_> = (0..36)
            .map(|i| {
                let c = Vector3::new(
                    -1.5 + 3.0 * rng.unit(),
                    -1.0 + 2.0 * rng.unit(),
                    3.0 + 2.0 * rng.unit(),
                );
                (i % 3, c, 0.4)
            })
            .collect();
        let mut segments = room_segments(&k, &camera_from_room, &lines);
        segments.sort_by(|a, b| b.length().total_cmp(&a.length()));
        let true_down = camera_from_room * Vector3::y();
        let cfg = LineConfig::default();
        // A rough gravity near the truth picks the true vertical.
        let near = vanishing_frame(
            &segments,
            &k,
            Some(true_down + Vector3::new(0.2, 0.0, 0.1)),
            &cfg,
        )
        .expect("frame");
        assert!(near.rotation.matrix().column(1).dot(&true_down) > 0.999);
        // One along a wall's normal (what predicted depth sometimes gives) is not a handheld
        // photo's gravity: the image's down axis decides instead.
        let sideways = camera_from_room * Vector3::x();
        let frame = vanishing_frame(&segments, &k, Some(sideways), &cfg).expect("frame");
        let down = frame.rotation.matrix().column(1).into_owned();
        assert!(
            down.dot(&true_down) > 0.999,
            "down {down:?}, truth {true_down:?}"
        );
    }

    #[test]
    fn vanishing_points_recover_the_room_frame() {
        let k = Intrinsics::from_horizontal_fov(320, 240, 60f64.to_radians());
        // Room axes: x = a wall direction, y = down, z = the other wall direction.
        let camera_from_room = Rotation3::from_axis_angle(&Vector3::x_axis(), -15f64.to_radians())
            * Rotation3::from_axis_angle(&Vector3::y_axis(), 25f64.to_radians());
        let img = manhattan_photo(&k, &camera_from_room);
        let segments = detect_segments(&img, &LineConfig::default());
        assert!(segments.len() >= 20, "{} segments", segments.len());
        let frame = vanishing_frame(&segments, &k, None, &LineConfig::default()).expect("frame");
        // Equal up to the quarter turns about gravity.
        let err = frame_error_deg(&frame, &camera_from_room);
        assert!(err < 0.5, "frame {err}° off");
        // Gravity points down the image (its sign from the camera's image-down axis).
        assert!(frame.rotation.matrix().column(1).dot(&Vector3::y()) > 0.9);
        // The same room photographed at 4× the resolution is searched at 1024 px and gives
        // the same frame.
        let k4 = Intrinsics::from_horizontal_fov(1280, 960, 60f64.to_radians());
        let big = manhattan_photo(&k4, &camera_from_room);
        let frame4 = vanishing_frame(
            &detect_segments(&big, &LineConfig::default()),
            &k4,
            None,
            &LineConfig::default(),
        )
        .expect("frame of the large photo");
        let err4 = frame_error_deg(&frame4, &camera_from_room);
        assert!(err4 < 0.5, "large photo's frame {err4}° off");
        // A photo without straight edges has no frame.
        let mut rng = SplitMix64::new(1);
        let mut noise = RgbImage::filled(320, 240, [0, 0, 0]);
        for p in &mut noise.data {
            let v = (rng.unit() * 255.0) as u8;
            *p = [v, v, v];
        }
        let none = vanishing_frame(
            &detect_segments(&noise, &LineConfig::default()),
            &k,
            None,
            &LineConfig::default(),
        );
        assert!(none.is_none(), "{none:?}");
    }
}
