//! Sparse camera views (DESIGN §3): 3–5 views per room at person height (1.2–1.8 m), looking
//! into the room with a small downward pitch and roll, ~60° horizontal field of view. Each view
//! after the first is drawn within the baseline limits of its predecessor (`narrow`: ≤ 15° and
//! ≤ 0.3 m, as the paper sampled NYUv2; `wide`: ≤ 60° and ≤ 1.5 m) until the fraction of its
//! predecessor's pixels it also sees lies in the overlap band.
//!
//! [`CameraStyle::Handheld`] widens the placements to the photos people take with a phone:
//! 0.8–1.8 m high, pitch from 10° up to 35° down, and in about a third of the rooms a first
//! view that is a close-up of a piece of furniture 0.7–2 m away rather than a view across the
//! room (the views after it follow the baseline rules as before).

use crate::bvh::Ray;
use crate::layout::{GRID, Layout};
use crate::render::RenderScene;
use crate::scene::{P3, V3};
use iternet_core::{Intrinsics, Pose};
use iternet_geometry::SplitMix64;
use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};

/// Baseline between consecutive views.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Baseline {
    Narrow,
    Wide,
}

impl Baseline {
    /// `(max rotation in degrees, max translation in m, overlap band)`.
    pub fn limits(self) -> (f64, f64, (f64, f64)) {
        match self {
            // With ≤ 15° and ≤ 0.3 m a 60° view keeps most of its predecessor in sight, so
            // the band's upper end cannot be enforced; the lower end still is.
            Baseline::Narrow => (15.0, 0.3, (0.2, 1.0)),
            Baseline::Wide => (60.0, 1.5, (0.2, 0.6)),
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Baseline::Narrow => "narrow",
            Baseline::Wide => "wide",
        }
    }
}

/// Where cameras stand and look.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CameraStyle {
    /// The paper's NYUv2-like views: 1.2–1.8 m high, 5–20° down, across the room.
    Room,
    /// Handheld photos: 0.8–1.8 m, 10° up to 35° down, close-ups of furniture as well.
    Handheld,
}

impl CameraStyle {
    pub fn parse(text: &str) -> Option<Self> {
        match text {
            "room" => Some(CameraStyle::Room),
            "handheld" => Some(CameraStyle::Handheld),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            CameraStyle::Room => "room",
            CameraStyle::Handheld => "handheld",
        }
    }
    /// Camera height range (m).
    fn heights(self) -> (f64, f64) {
        match self {
            CameraStyle::Room => (1.2, 1.8),
            CameraStyle::Handheld => (0.8, 1.8),
        }
    }
    /// A downward pitch (radians) drawn from this style's range.
    fn pitch(self, rng: &mut SplitMix64) -> f64 {
        match self {
            CameraStyle::Room => (5.0 + 15.0 * rng.unit()).to_radians(),
            CameraStyle::Handheld => (-10.0 + 45.0 * rng.unit()).to_radians(),
        }
    }
    /// `(5th-percentile depth, median depth)` a usable view must exceed (m).
    fn min_depths(self) -> (f32, f32) {
        match self {
            CameraStyle::Room => (0.6, 1.3),
            CameraStyle::Handheld => (0.3, 0.6),
        }
    }
}

/// A camera pose from position, heading (about +z), downward pitch and roll (radians).
pub fn look_pose(position: [f64; 3], yaw: f64, pitch: f64, roll: f64) -> Pose {
    let f = nalgebra::Vector3::new(
        yaw.cos() * pitch.cos(),
        yaw.sin() * pitch.cos(),
        -pitch.sin(),
    );
    let r0 = nalgebra::Vector3::new(yaw.sin(), -yaw.cos(), 0.0);
    let d0 = f.cross(&r0);
    let (s, c) = roll.sin_cos();
    let r = r0 * c + d0 * s;
    let d = -r0 * s + d0 * c;
    let m = Matrix3::from_columns(&[r, d, f]);
    Pose::from_parts(
        Translation3::new(position[0], position[1], position[2]),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m)),
    )
}

/// Depth (planar) of a coarse grid of centre rays; 0 where nothing is hit.
fn probe(
    scene: &RenderScene,
    k: &Intrinsics,
    pose: &Pose,
    step: usize,
) -> Vec<(usize, usize, f32, P3)> {
    let rot: Matrix3<f32> = pose.rotation.to_rotation_matrix().matrix().cast();
    let o = P3::from(pose.translation.vector.cast::<f32>());
    let mut out = Vec::new();
    for v in (step / 2..k.height).step_by(step) {
        for u in (step / 2..k.width).step_by(step) {
            let dir = rot
                * V3::new(
                    ((u as f64 - k.cx) / k.fx) as f32,
                    ((v as f64 - k.cy) / k.fy) as f32,
                    1.0,
                );
            if let Some(h) = scene.bvh.intersect(&Ray::new(o, dir), 1e-4, f32::INFINITY) {
                out.push((u, v, h.t, o + dir * h.t));
            }
        }
    }
    out
}

/// Fraction of view `a`'s (probed) pixels that view `b` sees unoccluded.
pub fn overlap(scene: &RenderScene, k: &Intrinsics, a: &Pose, b: &Pose) -> f64 {
    let samples = probe(scene, k, a, 4);
    if samples.is_empty() {
        return 0.0;
    }
    let b_inv = b.inverse();
    let ob = P3::from(b.translation.vector.cast::<f32>());
    let mut seen = 0usize;
    for (_, _, _, x) in &samples {
        let pc = b_inv * nalgebra::Point3::new(x.x as f64, x.y as f64, x.z as f64);
        let Some(q) = k.project([pc.x, pc.y, pc.z]) else {
            continue;
        };
        if q[0] < -0.5 || q[1] < -0.5 || q[0] > k.width as f64 - 0.5 || q[1] > k.height as f64 - 0.5
        {
            continue;
        }
        let to = x - ob;
        let dist = to.norm();
        if !scene
            .bvh
            .occluded(&Ray::new(ob, to / dist), 1e-4, dist * (1.0 - 2e-3) - 1e-3)
        {
            seen += 1;
        }
    }
    seen as f64 / samples.len() as f64
}

/// Views of a room and the overlap of each consecutive pair.
#[derive(Debug, Clone)]
pub struct ViewSet {
    pub poses: Vec<Pose>,
    pub overlaps: Vec<f64>,
}

fn rotation_angle_deg(a: &Pose, b: &Pose) -> f64 {
    (a.rotation.inverse() * b.rotation).angle().to_degrees()
}

/// Chooses `n` views in `layout` (deterministic for `seed`) in the paper's [`CameraStyle::Room`].
pub fn choose_views(
    layout: &Layout,
    scene: &RenderScene,
    k: &Intrinsics,
    n: usize,
    baseline: Baseline,
    seed: u64,
) -> ViewSet {
    choose_styled_views(layout, scene, k, n, baseline, CameraStyle::Room, seed)
}

/// Chooses `n` views in `layout` (deterministic for `seed`) placed as `style` says.
pub fn choose_styled_views(
    layout: &Layout,
    scene: &RenderScene,
    k: &Intrinsics,
    n: usize,
    baseline: Baseline,
    style: CameraStyle,
    seed: u64,
) -> ViewSet {
    let mut rng = SplitMix64::new(seed ^ 0xca3e_7a5e);
    let free: Vec<usize> = (0..layout.free.len()).filter(|&c| layout.free[c]).collect();
    let cell_pos = |c: usize, rng: &mut SplitMix64| {
        [
            ((c % layout.grid_w) as f64 + rng.unit()) * GRID as f64,
            ((c / layout.grid_w) as f64 + rng.unit()) * GRID as f64,
        ]
    };
    let is_free = |x: f64, y: f64| {
        let (cx, cy) = ((x / GRID as f64).floor(), (y / GRID as f64).floor());
        cx >= 0.0
            && cy >= 0.0
            && (cx as usize) < layout.grid_w
            && (cy as usize) < layout.grid_h
            && layout.free[cy as usize * layout.grid_w + cx as usize]
    };
    let centroid = {
        let n = layout.polygon.len() as f64;
        let s = layout
            .polygon
            .iter()
            .fold([0.0, 0.0], |a, p| [a[0] + p[0], a[1] + p[1]]);
        [s[0] / n, s[1] / n]
    };
    // A view is usable when it looks into the room (no wall right in front); its score
    // prefers views across the room that see many objects.
    let score = |pose: &Pose| -> Option<f64> {
        let samples = probe(scene, k, pose, 8);
        let mut d: Vec<f32> = samples.iter().map(|s| s.2).collect();
        if d.len() < (k.width / 8) * (k.height / 8) * 9 / 10 {
            return None;
        }
        d.sort_by(f32::total_cmp);
        let (min_near, min_median) = style.min_depths();
        if d[d.len() / 20] <= min_near || d[d.len() / 2] <= min_median {
            return None;
        }
        let rot: Matrix3<f32> = pose.rotation.to_rotation_matrix().matrix().cast();
        let o = P3::from(pose.translation.vector.cast::<f32>());
        let mut instances = std::collections::BTreeSet::new();
        for v in (4..k.height).step_by(8) {
            for u in (4..k.width).step_by(8) {
                let dir = rot
                    * V3::new(
                        ((u as f64 - k.cx) / k.fx) as f32,
                        ((v as f64 - k.cy) / k.fy) as f32,
                        1.0,
                    );
                if let Some(h) = scene.bvh.intersect(&Ray::new(o, dir), 1e-4, f32::INFINITY) {
                    instances.insert(scene.bvh.triangles[h.triangle as usize].instance);
                }
            }
        }
        Some(match style {
            CameraStyle::Room => d[d.len() / 2] as f64 + 0.15 * instances.len() as f64,
            // Handheld photos are not chosen for seeing far: only for seeing things.
            CameraStyle::Handheld => 0.15 * instances.len() as f64,
        })
    };
    let (z_min, z_max) = style.heights();
    // Handheld close-ups: the first view looks at a piece of furniture from 0.7–2 m.
    let close_up = style == CameraStyle::Handheld && rng.unit() < 0.35;
    let furniture: Vec<&iternet_core::dataset::SceneObject> = layout
        .objects
        .iter()
        .filter(|o| o.obb.half_extents.iter().all(|&e| e > 0.1))
        .collect();
    // First view: the best-scoring of up to 30 usable candidates.
    let mut first: Option<(f64, Pose, f64)> = None;
    let mut fallback = None;
    let mut found = 0;
    for _ in 0..400 {
        if free.is_empty() || found >= 30 {
            break;
        }
        let (pose, yaw) = if close_up && !furniture.is_empty() {
            let target = furniture[rng.below(furniture.len())].obb.center;
            let r = 0.7 + 1.3 * rng.unit();
            let a = rng.unit() * std::f64::consts::TAU;
            let (x, y) = (target[0] + r * a.cos(), target[1] + r * a.sin());
            if !is_free(x, y) {
                continue;
            }
            let z = z_min + (z_max - z_min) * rng.unit();
            let yaw =
                (target[1] - y).atan2(target[0] - x) + (rng.unit() - 0.5) * 20f64.to_radians();
            let pitch = ((z - target[2]).atan2(r) + (rng.unit() - 0.5) * 10f64.to_radians())
                .clamp(-10f64.to_radians(), 35f64.to_radians());
            let roll = (rng.unit() - 0.5) * 6f64.to_radians();
            (look_pose([x, y, z], yaw, pitch, roll), yaw)
        } else {
            // (The draws in the order of the original room-style placement.)
            let c = free[rng.below(free.len())];
            let [x, y] = cell_pos(c, &mut rng);
            let z = z_min + (z_max - z_min) * rng.unit();
            let to_centre = (centroid[1] - y).atan2(centroid[0] - x);
            let yaw = to_centre + (rng.unit() - 0.5) * 80f64.to_radians();
            let pitch = style.pitch(&mut rng);
            let roll = (rng.unit() - 0.5) * 6f64.to_radians();
            (look_pose([x, y, z], yaw, pitch, roll), yaw)
        };
        if fallback.is_none() {
            fallback = Some((pose, yaw));
        }
        if let Some(sc) = score(&pose) {
            found += 1;
            if first.as_ref().is_none_or(|f| sc > f.0) {
                first = Some((sc, pose, yaw));
            }
        }
    }
    let first = first.map(|(_, p, y)| (p, y));
    let (mut pose, mut yaw) = first.or(fallback).unwrap_or((
        look_pose([centroid[0], centroid[1], 1.5], 0.0, 0.1, 0.0),
        0.0,
    ));
    let (max_rot, max_t, band) = baseline.limits();
    let mut poses = vec![pose];
    let mut overlaps = Vec::new();
    let sweep = if rng.unit() < 0.5 { 1.0 } else { -1.0 };
    for _ in 1..n {
        // (band miss, −score, pose, yaw, overlap): in-band first, then the best score.
        let mut best: Option<(f64, f64, Pose, f64, f64)> = None;
        let mut in_band = 0;
        for attempt in 0..200 {
            if in_band >= 12 {
                break;
            }
            let t = pose.translation.vector;
            let dist = max_t * rng.unit().sqrt();
            let ang = rng.unit() * std::f64::consts::TAU;
            let (x, y) = (t.x + dist * ang.cos(), t.y + dist * ang.sin());
            if !is_free(x, y) {
                continue;
            }
            let z = (t.z + (rng.unit() - 0.5) * 0.2).clamp(z_min, z_max);
            let dyaw = sweep * (0.3 + 0.7 * rng.unit()) * (max_rot - 3.0).to_radians();
            let new_yaw = yaw + if attempt % 3 == 2 { -dyaw } else { dyaw };
            let pitch = style.pitch(&mut rng);
            let roll = (rng.unit() - 0.5) * 6f64.to_radians();
            let candidate = look_pose([x, y, z], new_yaw, pitch, roll);
            if rotation_angle_deg(&pose, &candidate) > max_rot {
                continue;
            }
            let Some(sc) = score(&candidate) else {
                continue;
            };
            let ov = overlap(scene, k, &pose, &candidate);
            let miss = if ov < band.0 {
                band.0 - ov
            } else if ov > band.1 {
                ov - band.1
            } else {
                0.0
            };
            if miss == 0.0 {
                in_band += 1;
            }
            let key = (miss, -sc);
            if best.as_ref().is_none_or(|b| key < (b.0, b.1)) {
                best = Some((miss, -sc, candidate, new_yaw, ov));
            }
        }
        let best = best.map(|(m, _, p, y, o)| (m, p, y, o));
        let (_, p, y, ov) = best.unwrap_or((1.0, pose, yaw, 1.0));
        pose = p;
        yaw = y;
        poses.push(pose);
        overlaps.push(ov);
    }
    ViewSet { poses, overlaps }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_pose_is_a_proper_camera() {
        let p = look_pose([1.0, 2.0, 1.5], 0.3, 0.2, 0.05);
        let r = p.rotation.to_rotation_matrix();
        assert!((r.matrix().determinant() - 1.0).abs() < 1e-12);
        // Camera +z (forward) points down by the pitch.
        let f = r * nalgebra::Vector3::z();
        assert!((f.z + 0.2f64.sin()).abs() < 1e-12);
        // Camera +y (image down) has a negative world z component.
        assert!((r * nalgebra::Vector3::y()).z < -0.9);
    }
}
