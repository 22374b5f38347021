//! `iternet demo`: the README's main command. Renders a small room with the built-in
//! generator (fixed seed), reconstructs it from the rendered photos alone with the bundled
//! IterNet model (depth and labels predicted, poses estimated), evaluates every stage against
//! the renderer's ground truth and writes the 3D scene, a summary and the HTML report.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use iternet_core::dataset::Dataset;
use iternet_core::labels::ClassSet;
use iternet_core::ply::read_ply_requiring;
use iternet_eval::depth::{Crop, DepthEvaluator};
use iternet_eval::recon;
use iternet_eval::seg::SegEvaluator;
use iternet_geometry::rigid::pose_error;
use iternet_recon::{ModelChoice, ReconstructConfig, Reconstructor, ViewInput, WriteOptions};
use iternet_synth::generate::{Shard, SynthConfig, generate_dataset};
use serde_json::json;

/// Render a room (fixed seed, 4 views), reconstruct it from the photos with the bundled model,
/// evaluate against the known geometry, and write scene.ply, poses.json, summary.json,
/// views/, report.html and the rendered dataset/.
#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Output directory.
    #[arg(long, default_value = "iternet-demo")]
    out: PathBuf,
    /// Replace an existing output directory written by iternet (one with a .iternet-output
    /// marker); any other directory is refused and left untouched.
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
    /// Number of views (3–5 in the paper).
    #[arg(long, default_value_t = 4)]
    views: usize,
    /// Model file or training run directory (default: the bundled model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// K: iterations of the alternating inference (1–20).
    #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=20), default_value_t = 3)]
    iterations: usize,
}

pub fn run(args: DemoArgs) -> Result<()> {
    // Refused before any work unless --out is absent, or --force and an output of this tool.
    iternet_core::outdir::check_replaceable(&args.out, args.force)?;
    for stale in iternet_core::outdir::remove_stale(&args.out)? {
        tracing::info!("removed {} left by a killed run", stale.display());
    }
    let t_all = Instant::now();
    let name = args
        .out
        .file_name()
        .map_or_else(|| "demo".into(), |n| n.to_string_lossy().into_owned());
    let data = args
        .out
        .with_file_name(format!(".{name}-dataset.tmp-{}", std::process::id()));
    if data.exists() {
        std::fs::remove_dir_all(&data).with_context(|| format!("removing {}", data.display()))?;
    }
    let result = run_in(&args, &data, t_all);
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&data);
    }
    result
}

fn run_in(args: &DemoArgs, data: &Path, t_all: Instant) -> Result<()> {
    let config = SynthConfig {
        scenes: 1,
        views: args.views,
        width: args.width,
        height: args.height,
        spp: args.spp,
        seed: args.seed,
        baseline: "narrow".into(),
        ..SynthConfig::default()
    };
    tracing::info!(
        "[1/4] rendering a {}×{} room, {} views at {} spp",
        args.width,
        args.height,
        args.views,
        args.spp
    );
    let t = Instant::now();
    generate_dataset(data, &config, Shard::ALL, &|e| {
        tracing::info!("      view {} rendered", e.view)
    })?;
    let t_render = t.elapsed().as_secs_f64();

    let ds = Dataset::open(data)?;
    let frames = ds.frames(None)?;
    let scene_id = frames[0].scene.clone();
    let scene_info = ds.scene_info(&scene_id)?;
    let mut views = Vec::new();
    let mut truth = Vec::new();
    let mut gt = Vec::new();
    for f in &frames {
        let frame = ds.load(f)?;
        // Only the photo and its intrinsics go in; depth, labels and poses are kept for scoring.
        views.push(ViewInput {
            name: format!("view{}", f.view),
            rgb: frame.rgb.clone(),
            intrinsics: frame.camera.intrinsics,
            intrinsics_source: "the generator's camera".into(),
        });
        truth.push(frame.camera.world_from_camera);
        gt.push(frame);
    }

    tracing::info!(
        "[2/4] IterNet on each photo (K = {}), [3/4] joint registration and fusion",
        args.iterations
    );
    let reconstructor = Reconstructor::new(ReconstructConfig {
        model: args
            .model
            .clone()
            .map_or(ModelChoice::Bundled, ModelChoice::File),
        iterations: args.iterations,
        ..ReconstructConfig::default()
    })?;
    let r = super::reconstruct::run_with_progress(&reconstructor, &views)?;

    tracing::info!("[4/4] evaluating against the renderer's ground truth");
    let k_max = r.views[0].iterations.len();
    let mut per_iteration = Vec::new();
    for k in 0..k_max {
        let mut de = DepthEvaluator::new(Crop::None);
        let mut se = SegEvaluator::new(ClassSet::Nyu40);
        let mut has_seg = false;
        for (v, frame) in r.views.iter().zip(&gt) {
            let it = &v.iterations[k];
            de.add(&it.depth, &frame.depth)?;
            if let (Some(l), Some(g)) = (&it.labels, &frame.labels) {
                se.add(l, g)?;
                has_seg = true;
            }
        }
        let seg = if has_seg { Some(se.finish()?) } else { None };
        per_iteration.push(json!({
            "iteration": k,
            "depth": de.finish()?,
            "seg": seg.map(|s| json!({"pixel_acc": s.pixel_acc, "mean_acc": s.mean_acc, "miou": s.miou, "fw_iou": s.fw_iou})),
        }));
    }
    let pose_errors: Vec<serde_json::Value> = r
        .poses()
        .iter()
        .zip(&truth)
        .map(|(p, t)| match p {
            Some(p) => {
                let (rot, trans) = pose_error(p, &(truth[0].inverse() * t));
                json!({"rotation_deg": rot, "translation_m": trans})
            }
            None => serde_json::Value::Null,
        })
        .collect();
    let gt_world = read_ply_requiring(&ds.scene_dir(&scene_id).join("gt_points.ply"), true, true)?;
    let gt_first = gt_world.transformed(&truth[0].inverse());
    let metrics = recon::evaluate(&r.fused().points, &gt_first.points, 0.1)?;
    let evaluation = json!({
        "per_iteration": per_iteration,
        "pose_errors": pose_errors,
        "reconstruction": metrics,
    });
    let extra = json!({
        "scene": {"id": scene_id, "room_type": scene_info.room_type, "views": frames.len(), "view_overlaps": scene_info.view_overlaps, "seed": args.seed},
        "evaluation": evaluation,
        "render_seconds": t_render,
    });
    let summary = r.write_with(
        &args.out,
        args.force,
        &WriteOptions {
            extra_summary: Some(extra),
            title: Some(format!("IterNet demo — {} (generated scene {scene_id})", scene_info.room_type.replace('_', " "))),
            note: Some(format!(
                "A room rendered by the built-in path tracer (seed {}). Only the photos and their intrinsics went into the reconstruction: \
                 depth and labels were predicted by {}, poses estimated by the joint global + local registration. \
                 The generator's ground truth is used only for the scores below.",
                args.seed, r.model
            )),
            command: Some("demo".into()),
            ..WriteOptions::default()
        },
    )?;
    let dataset_dest = args.out.join("dataset");
    std::fs::rename(data, &dataset_dest)
        .with_context(|| format!("moving the rendered room to {}", dataset_dest.display()))?;

    println!(
        "\nPer-view depth and labels against the renderer's ground truth ({} views):",
        r.views.len()
    );
    let header = [
        "iteration",
        "depth rel",
        "depth rms (m)",
        "δ<1.25",
        "pixel acc %",
        "mIoU %",
    ];
    let rows: Vec<Vec<String>> = summary["evaluation"]["per_iteration"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|row| {
            vec![
                row["iteration"].to_string(),
                format!("{:.4}", row["depth"]["rel"].as_f64().unwrap_or(f64::NAN)),
                format!("{:.4}", row["depth"]["rms"].as_f64().unwrap_or(f64::NAN)),
                format!("{:.4}", row["depth"]["delta1"].as_f64().unwrap_or(f64::NAN)),
                row["seg"]["pixel_acc"]
                    .as_f64()
                    .map_or("–".into(), |f| format!("{f:.2}")),
                row["seg"]["miou"]
                    .as_f64()
                    .map_or("–".into(), |f| format!("{f:.2}")),
            ]
        })
        .collect();
    println!("{}", iternet_eval::table::render(&header, &rows));
    for (i, e) in pose_errors.iter().enumerate().skip(1) {
        match e.as_object() {
            Some(e) => println!(
                "view {i}: pose error {:.2}°, {:.1} cm",
                e["rotation_deg"].as_f64().unwrap_or(f64::NAN),
                100.0 * e["translation_m"].as_f64().unwrap_or(f64::NAN)
            ),
            None => println!("view {i}: not registered"),
        }
    }
    println!("{}", metrics.table("fused scene vs gt_points"));
    let total = t_all.elapsed().as_secs_f64();
    println!(
        "done in {total:.1} s (render {t_render:.1} s, reconstruction {:.1} s). Outputs in {}:",
        r.timings.total,
        args.out.display()
    );
    for f in [
        "report.html",
        "scene.ply",
        "poses.json",
        "summary.json",
        "views/",
        "dataset/",
    ] {
        println!("  {}", args.out.join(f).display());
    }
    Ok(())
}
