//! Accuracy of every view's Manhattan frame (vanishing points of its line segments, or with
//! `DEPTH_FRAMES=1` its depth normals) against the frame from the exact depth, and of every
//! pair's best relative-rotation candidate against the truth:
//! `cargo run --release -p iternet-experiments --example manhattan_probe -- DATASET pred:DIR`
//! (`MIN_LEN`, `MIN_GRAD`, `BLUR`, `INLIER_DEG`, `ELONG` override the line settings;
//! `DUMP=DIR` writes each photo's segments and frame to `DIR/SCENE_VIEW.json`).

use iternet_core::dataset::Dataset;
use iternet_experiments::scene::{DepthSource, LabelSource, load_scene};
use iternet_views::manhattan::{
    ManhattanConfig, manhattan_frame, relative_rotations, rotation_angle,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let ds = Dataset::open(std::path::Path::new(&args[1]))?;
    let depth = DepthSource::parse(args.get(2).map_or("gt", |s| s.as_str()))?;
    let labels = LabelSource::resolve(&depth, None)?;
    let mcfg = ManhattanConfig::default();
    for scene in ds.scenes(None)? {
        let loaded = load_scene(&ds, &scene, &depth, &labels)?;
        let truth = loaded.relative_truth();
        let images = loaded.images();
        let mut lcfg = iternet_views::lines::LineConfig::default();
        let envf = |n: &str, d: f64| {
            std::env::var(n)
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(d)
        };
        lcfg.min_length = envf("MIN_LEN", lcfg.min_length);
        lcfg.min_gradient = envf("MIN_GRAD", lcfg.min_gradient as f64) as f32;
        lcfg.blur_sigma = envf("BLUR", lcfg.blur_sigma);
        lcfg.inlier_deg = envf("INLIER_DEG", lcfg.inlier_deg);
        lcfg.min_elongation = envf("ELONG", lcfg.min_elongation);
        let frames: Vec<_> = if std::env::var("DEPTH_FRAMES").is_ok() {
            images
                .iter()
                .map(|v| manhattan_frame(v.depth, &v.intrinsics, v.labels, &mcfg))
                .collect()
        } else {
            images
                .iter()
                .enumerate()
                .map(|(vi, v)| {
                    let segs = iternet_views::lines::detect_segments(v.rgb, &lcfg);
                    let down = iternet_views::manhattan::depth_down(v.depth, &v.intrinsics, &mcfg);
                    let f =
                        iternet_views::lines::vanishing_frame(&segs, &v.intrinsics, down, &lcfg);
                    println!("{} segments", segs.len());
                    if let Ok(dir) = std::env::var("DUMP") {
                        // JSON: the segments' end points and the frame's R_camera_from_room
                        // (column-major), for a look at what the frame explains.
                        let segs: Vec<_> = segs
                            .iter()
                            .map(|l| [l.a[0], l.a[1], l.b[0], l.b[1]])
                            .collect();
                        let rot = f.map_or("null".to_string(), |f| {
                            format!("{:?}", f.rotation.matrix().as_slice())
                        });
                        let path = format!("{dir}/{scene}_{vi}.json");
                        let json = format!("{{\"segments\": {segs:?}, \"frame\": {rot}}}");
                        if let Err(e) = std::fs::write(&path, json) {
                            eprintln!("{path}: {e}");
                        }
                    }
                    f
                })
                .collect()
        };
        let gt_loaded = load_scene(
            &ds,
            &scene,
            &DepthSource::parse("gt")?,
            &LabelSource::resolve(&DepthSource::parse("gt")?, None)?,
        )?;
        let gt_images = gt_loaded.images();
        for (v, f) in frames.iter().enumerate() {
            let g = manhattan_frame(
                gt_images[v].depth,
                &gt_images[v].intrinsics,
                gt_images[v].labels,
                &mcfg,
            );
            let down_err = match (f, g) {
                (Some(f), Some(g)) => {
                    let a = f.rotation.matrix().column(1).into_owned();
                    let b = g.rotation.matrix().column(1).into_owned();
                    let yaw = rotation_angle(&relative_rotations(&g, f)[0]).to_degrees();
                    Some((a.angle(&b).to_degrees(), yaw))
                }
                _ => None,
            };
            println!(
                "{scene} view {v}: frame {:?} down/yaw err vs gt {:?}",
                f.map(|f| (f.wall_support, f.wall_normals)),
                down_err
            );
        }
        for i in 0..images.len() {
            for j in i + 1..images.len() {
                let true_rel = truth[j].inverse() * truth[i];
                let (Some(fi), Some(fj)) = (frames[i], frames[j]) else {
                    println!("{scene} {i}-{j}: no frame");
                    continue;
                };
                let err = relative_rotations(&fi, &fj)
                    .iter()
                    .map(|r| {
                        rotation_angle(&(r * true_rel.rotation.to_rotation_matrix().inverse()))
                            .to_degrees()
                    })
                    .fold(f64::MAX, f64::min);
                println!(
                    "{scene} {i}-{j}: motion {:.1}°, best candidate {err:.2}° off",
                    true_rel.rotation.angle().to_degrees()
                );
            }
        }
    }
    Ok(())
}
