//! `iternet demo`: the README's main command. Renders a small room with the built-in
//! generator, turns each view into a labelled cloud, registers and fuses the views with the
//! joint 7D global + per-label local method, evaluates against the known geometry and writes
//! the 3D scene, a summary and an HTML report.

use super::register::{frame_cloud, write_outputs};
use crate::report;
use anyhow::{Context, Result, bail};
use clap::Args;
use iternet_core::dataset::Dataset;
use iternet_core::io::{colorize_depth, colorize_labels};
use iternet_core::ply::read_ply_requiring;
use iternet_core::viz::{ColorBy, top_down};
use iternet_eval::recon;
use iternet_register::fusion::register_views;
use iternet_synth::generate::{Shard, SynthConfig, generate_dataset};
use std::path::PathBuf;
use std::time::Instant;

/// Run the whole pipeline on an embedded default: render a room (fixed seed, 4 views),
/// reconstruct it, evaluate it and write scene.ply, poses.json, summary.json and report.html.
///
/// Until the bundled IterNet model lands, each view's depth and labels are the renderer's
/// exact buffers (the stage the networks will replace is named in the report).
#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Output directory.
    #[arg(long, default_value = "iternet-demo")]
    out: PathBuf,
    /// Replace an existing output directory.
    #[arg(long)]
    force: bool,
    /// Scene seed.
    #[arg(long, default_value_t = 11)]
    seed: u64,
    #[arg(long, default_value_t = 256)]
    width: usize,
    #[arg(long, default_value_t = 192)]
    height: usize,
    #[arg(long, default_value_t = 32)]
    spp: u32,
}

pub fn run(args: DemoArgs) -> Result<()> {
    if args.out.exists() {
        if !args.force {
            bail!(
                "{} exists; pass --force to replace it or choose another --out",
                args.out.display()
            );
        }
        std::fs::remove_dir_all(&args.out)
            .with_context(|| format!("removing {}", args.out.display()))?;
    }
    let t_all = Instant::now();
    let data = args.out.join("dataset");
    let config = SynthConfig {
        scenes: 1,
        views: 4,
        width: args.width,
        height: args.height,
        spp: args.spp,
        seed: args.seed,
        baseline: "narrow".into(),
        ..SynthConfig::default()
    };
    tracing::info!(
        "[1/4] rendering a {}x{} room, 4 views at {} spp",
        args.width,
        args.height,
        args.spp
    );
    let t = Instant::now();
    generate_dataset(&data, &config, Shard::ALL, &|e| {
        tracing::info!("      view {} rendered", e.view)
    })?;
    let t_render = t.elapsed().as_secs_f64();

    tracing::info!("[2/4] per-view depth and labels → point clouds");
    let t = Instant::now();
    let ds = Dataset::open(&data)?;
    let frames = ds.frames(None)?;
    let scene_id = frames[0].scene.clone();
    let scene_info = ds.scene_info(&scene_id)?;
    let mut clouds = Vec::new();
    let mut truth = Vec::new();
    let mut names = Vec::new();
    let mut view_images = Vec::new();
    for f in &frames {
        let frame = ds.load(f)?;
        clouds.push(frame_cloud(&frame, 0.02)?);
        truth.push(frame.camera.world_from_camera);
        names.push(f.view.clone());
        let labels = frame
            .labels
            .as_ref()
            .context("generated view without labels")?;
        view_images.push(report::ViewImages {
            name: format!("view {}", f.view),
            rgb: frame.rgb.clone(),
            depth: colorize_depth(&frame.depth, None),
            labels: colorize_labels(labels),
        });
    }
    let t_clouds = t.elapsed().as_secs_f64();

    tracing::info!("[3/4] joint global (7D) + local (per-label) registration and fusion");
    let t = Instant::now();
    let result = register_views(
        &clouds,
        &iternet_register::evaluate::MethodSpec::Iternet.pipeline(),
    )?;
    let t_register = t.elapsed().as_secs_f64();
    let summary = write_outputs(&args.out, &clouds, &names, &result, Some(&truth))?;

    tracing::info!("[4/4] evaluating against the known geometry");
    let gt_world = read_ply_requiring(&ds.scene_dir(&scene_id).join("gt_points.ply"), true, true)?;
    let gt_first = gt_world.transformed(&truth[0].inverse());
    let metrics = recon::evaluate(&result.fused.points, &gt_first.points, 0.1)?;
    let up_first = (truth[0].inverse().rotation * nalgebra::Vector3::z()).cast::<f32>();
    let views_json = summary["views"].clone();
    let hist = result.fused.label_histogram();
    let classes: Vec<serde_json::Value> = (0..=40u8)
        .filter(|&l| hist[l as usize] > 0)
        .map(|l| serde_json::json!({"id": l, "name": iternet_core::labels::name(l), "points": hist[l as usize]}))
        .collect();
    let total = t_all.elapsed().as_secs_f64();
    let summary_json = serde_json::json!({
        "scene": {"id": scene_id, "room_type": scene_info.room_type, "views": frames.len(), "view_overlaps": scene_info.view_overlaps},
        "depth_and_labels": "rendered ground truth (the bundled IterNet model replaces this stage once trained)",
        "timings_s": {"render": t_render, "clouds": t_clouds, "registration": t_register, "total": total},
        "points": result.fused.len(),
        "registration": views_json,
        "reconstruction": metrics,
        "classes": classes,
    });
    super::write_json(&args.out.join("summary.json"), &summary_json)?;
    let html = report::render(&report::Report {
        title: format!("IterNet demo — {} (scene {scene_id})", scene_info.room_type.replace('_', " ")),
        note: "Depth and labels of each view are the renderer's exact buffers: the bundled IterNet model (issue #4) will predict them from the photos alone.".into(),
        views: view_images,
        top_rgb: top_down(&result.fused, up_first, 480, ColorBy::Rgb, 2.2),
        top_labels: top_down(&result.fused, up_first, 480, ColorBy::Label, 2.2),
        summary: summary_json.clone(),
    });
    iternet_core::atomic::write_bytes_atomic(&args.out.join("report.html"), html.as_bytes())?;

    println!("{}", metrics.table("fused scene vs gt_points"));
    for v in summary_json["registration"].as_array().unwrap() {
        if let Some(e) = v["error"].as_object() {
            println!(
                "view {}: registered with rotation error {:.3}°, translation error {:.2} cm",
                v["view"].as_str().unwrap_or(""),
                e["rotation_deg"].as_f64().unwrap_or(f64::NAN),
                100.0 * e["translation_m"].as_f64().unwrap_or(f64::NAN)
            );
        }
    }
    println!("\ndone in {total:.1} s. Outputs in {}:", args.out.display());
    for f in [
        "scene.ply",
        "poses.json",
        "summary.json",
        "report.html",
        "dataset/",
    ] {
        println!("  {}", args.out.join(f).display());
    }
    Ok(())
}
