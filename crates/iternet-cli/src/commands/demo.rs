//! `iternet demo`: the README's main command. Renders a small room with the built-in
//! generator (fixed seed), reconstructs it from the rendered photos alone with the bundled
//! IterNet model (depth and labels predicted, poses estimated), evaluates every stage against
//! the renderer's ground truth and writes the 3D scene, a summary and the HTML report.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use iternet_core::dataset::Dataset;
use iternet_eval::recon;
use iternet_eval::registration::{PoseError, fmt_opt};
use iternet_experiments::scene::gt_points_in_frame;
use iternet_experiments::{DepthSource, LabelSource, load_scene};
use iternet_net::ablation::IterationScorer;
use iternet_recon::summary::{Evaluation, IterationScore, SceneSummary, SegScores};
use iternet_recon::{ModelChoice, ReconstructConfig, Reconstructor, ViewInput, WriteOptions};
use iternet_synth::generate::{Shard, SynthConfig, generate_dataset};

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
    /// Render width: 512 px gives image features enough texture to place the views.
    #[arg(long, default_value_t = 512)]
    width: usize,
    #[arg(long, default_value_t = 384)]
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
    #[command(flatten)]
    averaging: super::netio::TestTimeArgs,
    #[command(flatten)]
    refinement: super::netio::RefinementArgs,
    #[command(flatten)]
    stereo: super::reconstruct::StereoArgs,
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
    let scene_id = ds.scenes(None)?[0].clone();
    let scene_info = ds.scene_info(&scene_id)?;
    let gt = load_scene(
        &ds,
        &scene_id,
        &DepthSource::GroundTruth,
        &LabelSource::GroundTruth,
    )?;
    // Only the photo and its intrinsics go in; depth, labels and poses are kept for scoring.
    let views: Vec<ViewInput> = gt
        .views
        .iter()
        .map(|v| ViewInput {
            name: format!("view{}", v.id.view),
            rgb: v.frame.rgb.clone(),
            intrinsics: v.frame.camera.intrinsics,
            intrinsics_source: "the generator's camera".into(),
        })
        .collect();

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
        mirror_average: args.averaging.mirror(),
        zoom_average: args.averaging.zoom(),
        refinement: args.refinement.refinement(),
        stereo: args.stereo.enabled(),
        ..ReconstructConfig::default()
    })?;
    let r = super::reconstruct::run_with_progress(&reconstructor, &views)?;

    tracing::info!("[4/4] evaluating against the renderer's ground truth");
    let mut scorer = IterationScorer::new(args.iterations);
    for (v, g) in r.views.iter().zip(&gt.views) {
        scorer.add(&v.iterations, &g.frame.depth, g.frame.labels.as_ref())?;
    }
    let per_iteration: Vec<IterationScore> = scorer
        .finish()?
        .into_iter()
        .enumerate()
        .map(|(k, m)| IterationScore {
            iteration: k,
            depth: m.depth,
            seg: m.seg.as_ref().map(SegScores::from),
        })
        .collect();
    let truth = gt.relative_truth();
    let pose_errors: Vec<Option<PoseError>> = r
        .poses()
        .iter()
        .zip(&truth)
        .map(|(p, t)| p.as_ref().map(|p| PoseError::of(p, t)))
        .collect();
    let gt_first = gt_points_in_frame(&ds, &scene_id, &gt.world_poses()[0], true, true)?;
    let metrics = recon::evaluate(&r.fused().points, &gt_first.points, 0.1)?;
    let evaluation = Evaluation {
        per_iteration,
        pose_errors,
        reconstruction: metrics.clone(),
    };
    let summary = r.write_with(
        &args.out,
        args.force,
        &WriteOptions {
            scene: Some(SceneSummary {
                id: scene_id.clone(),
                room_type: scene_info.room_type.clone(),
                views: gt.views.len(),
                view_overlaps: scene_info.view_overlaps.clone(),
                seed: args.seed,
            }),
            evaluation: Some(evaluation),
            render_seconds: Some(t_render),
            title: Some(format!("IterNet demo — {} (generated scene {scene_id})", scene_info.room_type.replace('_', " "))),
            note: Some(format!(
                "A room rendered by the built-in path tracer (seed {}). Only the photos and their intrinsics went into the reconstruction: \
                 depth and labels were predicted by {}, the views placed from image features and the room's vanishing points, \
                 polished by the paper's joint global + local registration where the features allow it. \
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
    let evaluation = summary
        .evaluation
        .as_ref()
        .expect("the demo scores its output");
    let rows: Vec<Vec<String>> = evaluation
        .per_iteration
        .iter()
        .map(|row| {
            vec![
                row.iteration.to_string(),
                format!("{:.4}", row.depth.rel),
                format!("{:.4}", row.depth.rms),
                format!("{:.4}", row.depth.delta1),
                fmt_opt(row.seg.as_ref().map(|s| s.pixel_acc), 2),
                fmt_opt(row.seg.as_ref().map(|s| s.miou), 2),
            ]
        })
        .collect();
    println!("{}", iternet_eval::table::render(&header, &rows));
    for (i, e) in evaluation.pose_errors.iter().enumerate().skip(1) {
        match e {
            Some(e) => println!(
                "view {i}: pose error {:.2}°, {:.1} cm",
                e.rotation_deg,
                100.0 * e.translation_m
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
