//! Ground-truth surface samples (`gt_points.ply`, DESIGN §2): a regular grid on every patch,
//! spacing ≤ 1.2 cm (≥ 1 point per 2 cm² as required, and every surface point within
//! spacing/√2 ≈ 0.85 cm of a sample), with colour (sRGB of the albedo) and label.

use crate::render::RenderScene;
use crate::scene::{SceneGeometry, V3};
use crate::texture::linear_to_srgb;
use iternet_core::PointCloud;
use nalgebra::Point3;

/// Samples every patch of `geometry` on a grid of at most `spacing` metres.
pub fn sample_surfaces(geometry: &SceneGeometry, scene: &RenderScene, spacing: f32) -> PointCloud {
    let mut cloud = PointCloud::default();
    for patch in &geometry.patches {
        let n = patch.normal();
        let v0 = patch.vertices[0];
        // In-plane frame: first edge direction and n × it.
        let Some(e1) = (patch.vertices[1] - v0).try_normalize(1e-9) else {
            continue;
        };
        let e2 = n.cross(&e1);
        let coords: Vec<(f32, f32)> = patch
            .vertices
            .iter()
            .map(|p| ((p - v0).dot(&e1), (p - v0).dot(&e2)))
            .collect();
        let (mut lo, mut hi) = (
            (f32::INFINITY, f32::INFINITY),
            (f32::NEG_INFINITY, f32::NEG_INFINITY),
        );
        for &(a, b) in &coords {
            lo = (lo.0.min(a), lo.1.min(b));
            hi = (hi.0.max(a), hi.1.max(b));
        }
        let (na, nb) = (
            ((hi.0 - lo.0) / spacing).ceil().max(1.0) as usize,
            ((hi.1 - lo.1) / spacing).ceil().max(1.0) as usize,
        );
        let (da, db) = ((hi.0 - lo.0) / na as f32, (hi.1 - lo.1) / nb as f32);
        let mat = &scene.materials[patch.material as usize];
        let inside = |a: f32, b: f32| {
            (0..coords.len()).all(|i| {
                let (p, q) = (coords[i], coords[(i + 1) % coords.len()]);
                (q.0 - p.0) * (b - p.1) - (q.1 - p.1) * (a - p.0) >= -1e-6
            })
        };
        let class = scene.instance_class[patch.instance as usize];
        for i in 0..na {
            for j in 0..nb {
                let (a, b) = (lo.0 + (i as f32 + 0.5) * da, lo.1 + (j as f32 + 0.5) * db);
                if !inside(a, b) {
                    continue;
                }
                let p = v0 + e1 * a + e2 * b;
                let albedo = if mat.is_emissive() {
                    [1.0; 3]
                } else {
                    let tri = crate::scene::Triangle::new(
                        v0,
                        v0 + e1,
                        v0 + e2,
                        patch.material,
                        patch.instance,
                    );
                    scene_albedo(scene, &tri, &p, &n)
                };
                let color = albedo.map(|c| (linear_to_srgb(c) * 255.0).round() as u8);
                cloud.push(Point3::new(p.x, p.y, p.z), color, class);
            }
        }
    }
    cloud
}

fn scene_albedo(
    scene: &RenderScene,
    tri: &crate::scene::Triangle,
    p: &Point3<f32>,
    n: &V3,
) -> [f32; 3] {
    scene.albedo_at(tri, p, n)
}
