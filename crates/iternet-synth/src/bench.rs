//! The render benchmark: a fixed room rendered at fixed settings, with an export of the same
//! plain-diffuse scene that `scripts/bench_mitsuba.py` renders with Mitsuba 3's `path`
//! integrator for a side-by-side throughput and radiance comparison (DESIGN §3).

use crate::cameras::{Baseline, choose_views};
use crate::generate::scene_seed;
use crate::layout::generate;
use crate::render::{RenderScene, RenderSettings};
use crate::scene::SceneGeometry;
use iternet_core::atomic::{write_atomic, write_json_atomic};
use iternet_core::{CoreError, Intrinsics, Pose};
use std::io::Write;
use std::path::Path;

/// The benchmark scene: scene 2 of seed 7 (a bedroom), its first view.
pub fn benchmark_scene(width: usize, height: usize) -> (SceneGeometry, Intrinsics, Pose) {
    let (seed, room) = scene_seed(7, 2);
    let layout = generate(seed, room);
    let k = Intrinsics::from_horizontal_fov(width, height, 60f64.to_radians());
    let scene = RenderScene::new(&layout.geometry);
    let views = choose_views(&layout, &scene, &k, 1, Baseline::Wide, seed);
    (layout.geometry, k, views.poses[0])
}

/// Result of one benchmark render.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchResult {
    pub triangles: usize,
    pub width: usize,
    pub height: usize,
    pub spp: u32,
    pub max_depth: u32,
    pub threads: usize,
    pub samples: u64,
    pub wall_seconds: f64,
    pub cpu_seconds: f64,
    pub msamples_per_cpu_second: f64,
    /// Mean linear radiance per channel.
    pub mean_radiance: [f64; 3],
}

/// Process CPU time (user + system) in seconds from `/proc/self/stat`, if available.
pub fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let after = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = after.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

/// Renders the plain-diffuse benchmark scene and measures throughput.
pub fn run(width: usize, height: usize, spp: u32, max_depth: u32) -> BenchResult {
    let (geometry, k, pose) = benchmark_scene(width, height);
    let scene = RenderScene::plain_diffuse(&geometry);
    let settings = RenderSettings {
        spp,
        max_depth,
        seed: 1,
    };
    // Warm-up (page faults, thread pool start) on a tiny render.
    let _ = scene.render(
        &k.scaled_to(16, 12),
        &pose,
        &RenderSettings {
            spp: 1,
            ..settings.clone()
        },
    );
    let cpu0 = process_cpu_seconds();
    let t0 = std::time::Instant::now();
    let out = scene.render(&k, &pose, &settings);
    let wall = t0.elapsed().as_secs_f64();
    let threads = rayon::current_num_threads();
    let cpu = match (cpu0, process_cpu_seconds()) {
        (Some(a), Some(b)) if b > a => b - a,
        _ => wall * threads as f64,
    };
    let n = out.radiance.len() as f64;
    let mut mean = [0f64; 3];
    for c in &out.radiance {
        for i in 0..3 {
            mean[i] += c[i] as f64 / n;
        }
    }
    BenchResult {
        triangles: scene.bvh.len(),
        width,
        height,
        spp,
        max_depth,
        threads,
        samples: out.samples,
        wall_seconds: wall,
        cpu_seconds: cpu,
        msamples_per_cpu_second: out.samples as f64 / cpu / 1e6,
        mean_radiance: mean,
    }
}

/// Exports the plain-diffuse benchmark scene for Mitsuba: one OBJ per material under `dir`
/// and `bench_scene.json` with the camera and each mesh's reflectance / emission.
pub fn export(
    dir: &Path,
    width: usize,
    height: usize,
    spp: u32,
    max_depth: u32,
) -> Result<(), CoreError> {
    let (geometry, k, pose) = benchmark_scene(width, height);
    let mut meshes = Vec::new();
    for (mi, mat) in geometry.materials.iter().enumerate() {
        let patches: Vec<_> = geometry
            .patches
            .iter()
            .filter(|p| p.material as usize == mi)
            .collect();
        if patches.is_empty() {
            continue;
        }
        let file = format!("mesh_{mi:03}.obj");
        let path = dir.join(&file);
        let err = |e: std::io::Error| CoreError::Io {
            path: path.clone(),
            cause: e,
        };
        write_atomic(&path, |w| {
            let mut n = 0usize;
            for p in &patches {
                for v in &p.vertices {
                    writeln!(w, "v {} {} {}", v.x, v.y, v.z).map_err(err)?;
                }
                // Triangulate as the renderer does (fan).
                for i in 1..p.vertices.len() - 1 {
                    writeln!(w, "f {} {} {}", n + 1, n + i + 1, n + i + 2).map_err(err)?;
                }
                n += p.vertices.len();
            }
            Ok(())
        })?;
        meshes.push(serde_json::json!({
            "file": file,
            "reflectance": mat.texture.mean(),
            "emission": mat.emission,
        }));
    }
    let rot = pose.rotation.to_rotation_matrix();
    let origin = pose.translation.vector;
    let forward = rot * nalgebra::Vector3::z();
    let down = rot * nalgebra::Vector3::y();
    write_json_atomic(
        &dir.join("bench_scene.json"),
        &serde_json::json!({
            "width": width, "height": height, "spp": spp, "max_depth": max_depth,
            "hfov_deg": k.horizontal_fov().to_degrees(),
            "origin": [origin.x, origin.y, origin.z],
            "target": [origin.x + forward.x, origin.y + forward.y, origin.z + forward.z],
            "up": [-down.x, -down.y, -down.z],
            "meshes": meshes,
        }),
    )
}
