//! `iternet eval depth|seg|recon`: the paper's metrics (DESIGN §7) over whole sets.

use super::write_json;
use crate::progress;
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use iternet_core::io::{self, DepthEncoding};
use iternet_core::labels::ClassSet;
use iternet_core::ply::read_ply;
use iternet_eval::depth::{Crop, DepthEvaluator};
use iternet_eval::recon;
use iternet_eval::registration::fmt_opt;
use iternet_eval::seg::SegEvaluator;
use std::path::{Path, PathBuf};

#[derive(Subcommand, Debug)]
pub enum EvalCommand {
    /// Depth metrics (rel, log10, rms, sq_rel, rms_log, silog, δ<1.25ᵏ, δ<1.15ᵏ) over the
    /// images of --pred matched by file name in --gt; each metric is the mean over images.
    Depth(DepthArgs),
    /// Segmentation metrics (pixel acc, mean acc, mIoU, fwIoU, per class) from one confusion
    /// matrix over all images; ground-truth void (0) is ignored.
    Seg(SegArgs),
    /// Reconstruction accuracy / completeness / precision / recall / F-score of a cloud
    /// against a ground-truth cloud (both in the same frame).
    Recon(ReconArgs),
    /// Registration of every scene's views by each method: success rate (< 5°, < 0.1 m),
    /// median pose errors over every view (unregistered views count as 180° / ∞) and
    /// reconstruction accuracy / completeness / F-score of the fused cloud against
    /// gt_points.ply over the scenes every method fused (the paper's Table VI).
    Registration(RegistrationArgs),
    /// The paper's ablation (Table VIII, Fig. 14) on a dataset split: full model F, F-S
    /// (DepthNet's semantic branch off), F-D (SegNet without depth: HHA zeroed), and the
    /// metrics after each iteration of the alternating inference, as tables, JSON and a
    /// convergence plot (PNG).
    Ablation(AblationArgs),
    /// Depth of a model on the real RGB-D frames of ../shared/data/rgbd-frames (Redwood
    /// 00000–00004, TUM, SUN RGB-D, NYU Depth v2) against their sensor depth: rel, rms and
    /// δ<1.25 of the metric prediction and after median scaling, and the scale ratio
    /// median(sensor) / median(prediction) per frame, and the crop consistency of the
    /// camera-aware depth (the median ratio of the centre crop's depth at the same focal, 0.75
    /// of the size, to the whole photo's over the same pixels: 1 is consistent, > 1 puts a
    /// zoomed view further away); a picture per frame (photo | sensor depth
    /// | predicted depth [of --before and] of --model, one colour scale), real.json and real.md
    /// in --out.
    Real(RealArgs),
}

#[derive(Args, Debug)]
pub struct RealArgs {
    /// Model file or training run directory (default: the bundled model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// A second model scored beside it (a "before" column in the pictures and rows in the
    /// table), e.g. the bundled model against a newly trained one.
    #[arg(long)]
    before: Option<PathBuf>,
    /// The rgbd-frames directory (default: $ITERNET_SHARED_DATA/rgbd-frames or
    /// ../shared/data/rgbd-frames).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Output directory for the pictures, real.json and real.md (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Rounds K of the alternating inference (the last one is scored).
    #[arg(long, default_value_t = 3, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(0..=10))]
    iterations: usize,
    #[command(flatten)]
    averaging: super::netio::TestTimeArgs,
    #[command(flatten)]
    refinement: super::netio::RefinementArgs,
}

#[derive(Args, Debug)]
pub struct RegistrationArgs {
    /// Dataset directory (iternet-rgbd).
    #[arg(long)]
    dataset: PathBuf,
    /// Split to evaluate (train, val, test; "all" for every scene).
    #[arg(long, default_value = "test")]
    split: String,
    /// Comma-separated methods: iternet (image features + per-view depth correction + guarded
    /// 7D polish), paper (7D global + plane filter + per-label local on the clouds alone),
    /// global-only, no-semantic, icp, icp-plane, ransac.
    #[arg(
        long,
        default_value = "iternet,paper,global-only,no-semantic,icp,icp-plane,ransac"
    )]
    methods: String,
    /// View depth: gt (exact), corrupt (smooth per-view scale and warp plus noise, the model of
    /// monocular predictions documented in iternet_register::corrupt, seeded per scene and
    /// view) or pred:DIR (predicted depth PNGs in millimetres at DIR/<scene>/<view>.png;
    /// `iternet predict --dataset` writes them with the label maps).
    #[arg(long, default_value = "gt")]
    depth: String,
    /// View labels: by default they come from where the depth comes from (the dataset's for gt
    /// and corrupt, DIR/<scene>/<view>_labels.png for pred:DIR, each of which must exist);
    /// gt for the dataset's labels, pred for the maps beside --depth pred:DIR, pred:DIR for
    /// another directory.
    #[arg(long)]
    labels: Option<String>,
    /// Voxel size (m) for down-sampling each view.
    #[arg(long, default_value_t = 0.02)]
    voxel: f64,
    /// Initialisation: identity (each view from the previous view's estimate, as the paper) or
    /// global (also try the FPFH + RANSAC initialiser, for wide baselines).
    #[arg(long, default_value = "identity", value_parser = ["identity", "global"])]
    init: String,
    #[command(flatten)]
    stereo: super::reconstruct::StereoArgs,
    /// Place the views from the SIFT tracks alone, without the dense correspondences of the
    /// refinement's later passes (an ablation of the `iternet` method).
    #[arg(long)]
    no_dense: bool,
    /// Also print every view's outcome per method: its pose error, the true motion (the error
    /// of not moving it), the estimated / true translation length and direction (where a
    /// translation error is the scene's scale or a wrong direction), and for a view left
    /// unregistered why, and how far off the refused depth-only registration was. The JSON
    /// has the same under `methods[].per_view`.
    #[arg(long)]
    per_view: bool,
    /// Write the results as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// The per-view table of `eval registration --per-view`.
fn print_per_view(report: &iternet_experiments::registration::RegistrationReport) {
    for m in &report.methods {
        let rows: Vec<Vec<String>> = m
            .per_view
            .iter()
            .map(|v| {
                let outcome = if v.success {
                    "ok".to_string()
                } else if v.worse_than_not_moving {
                    "WORSE than not moving".to_string()
                } else if v.registered {
                    "off".to_string()
                } else {
                    format!("unregistered: {}", v.failure.as_deref().unwrap_or("—"))
                };
                vec![
                    v.scene.clone(),
                    v.view.to_string(),
                    if v.registered {
                        format!("{:.2}", v.rotation_deg)
                    } else {
                        "—".into()
                    },
                    fmt_opt(v.translation_m.map(|t| 100.0 * t), 1),
                    format!(
                        "{:.1} / {:.1}",
                        v.motion_rotation_deg,
                        100.0 * v.motion_translation_m
                    ),
                    fmt_opt(v.translation_ratio, 2),
                    fmt_opt(v.translation_direction_deg, 1),
                    match (v.refused_rotation_deg, v.refused_translation_m) {
                        (Some(r), Some(t)) => format!("{r:.1} / {:.1}", 100.0 * t),
                        _ => "—".into(),
                    },
                    match (&v.placed_by, v.reference_view) {
                        (Some(p), 0) => p.clone(),
                        (Some(p), r) => format!("{p} (frame of view {r})"),
                        (None, _) => "—".into(),
                    },
                    outcome,
                ]
            })
            .collect();
        println!(
            "{}, per view:\n{}",
            m.method,
            iternet_eval::table::render(
                &[
                    "scene",
                    "view",
                    "rot (°)",
                    "trans (cm)",
                    "true motion (° / cm)",
                    "|t| ratio",
                    "t direction (°)",
                    "refused (° / cm)",
                    "placed by",
                    "outcome"
                ],
                &rows
            )
        );
    }
}

#[derive(Args, Debug)]
pub struct DepthArgs {
    /// Directory of predicted depth PNGs.
    #[arg(long)]
    pred: PathBuf,
    /// Directory of ground-truth depth PNGs with the same file names.
    #[arg(long)]
    gt: PathBuf,
    /// Depth units per metre of both directories (default 1000 = mm); or mm, tum, sun.
    #[arg(long, default_value = "1000")]
    depth_scale: String,
    /// Units of the ground truth if they differ from --depth-scale.
    #[arg(long)]
    gt_depth_scale: Option<String>,
    /// Evaluate only the Eigen crop (NYUv2 protocol).
    #[arg(long, value_enum, default_value_t = CropArg::None)]
    crop: CropArg,
    /// Write the metrics as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum CropArg {
    None,
    Eigen,
}

#[derive(Args, Debug)]
pub struct SegArgs {
    /// Directory of predicted 8-bit label PNGs (NYU-40 ids).
    #[arg(long)]
    pred: PathBuf,
    /// Directory of ground-truth label PNGs with the same file names.
    #[arg(long)]
    gt: PathBuf,
    /// Evaluate on the 40 NYU classes or the standard 13-class grouping.
    #[arg(long, default_value = "40", value_parser = ["40", "13"])]
    classes: String,
    /// Write the metrics as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct ReconArgs {
    /// Reconstructed PLY cloud.
    #[arg(long)]
    pred: PathBuf,
    /// Ground-truth PLY cloud in the same frame.
    #[arg(long)]
    gt: PathBuf,
    /// Distance threshold τ in metres for completeness / precision.
    #[arg(long, default_value_t = 0.1)]
    threshold: f64,
    /// Write the metrics as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

pub fn run(cmd: EvalCommand) -> Result<()> {
    match cmd {
        EvalCommand::Depth(a) => depth(a),
        EvalCommand::Seg(a) => seg(a),
        EvalCommand::Recon(a) => recon_cmd(a),
        EvalCommand::Registration(a) => registration(a),
        EvalCommand::Ablation(a) => ablation(a),
        EvalCommand::Real(a) => real(a),
    }
}

/// PNG files of `pred` paired with the same names in `gt`; a missing counterpart is an error.
fn paired_files(pred: &Path, gt: &Path) -> Result<Vec<(PathBuf, PathBuf)>> {
    for dir in [pred, gt] {
        if !dir.is_dir() {
            bail!("{}: not a directory", dir.display());
        }
    }
    let mut names: Vec<String> = std::fs::read_dir(pred)
        .with_context(|| format!("listing {}", pred.display()))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.to_ascii_lowercase().ends_with(".png") && !n.starts_with('.'))
        .collect();
    names.sort();
    if names.is_empty() {
        bail!("{}: no PNG file to evaluate", pred.display());
    }
    names
        .into_iter()
        .map(|n| {
            let g = gt.join(&n);
            if !g.exists() {
                bail!("{}: no ground truth for prediction {n}", g.display());
            }
            Ok((pred.join(&n), g))
        })
        .collect()
}

fn depth(args: DepthArgs) -> Result<()> {
    let enc: DepthEncoding = args.depth_scale.parse().map_err(anyhow::Error::msg)?;
    let gt_enc: DepthEncoding = match &args.gt_depth_scale {
        Some(s) => s.parse().map_err(anyhow::Error::msg)?,
        None => enc,
    };
    let crop = match args.crop {
        CropArg::None => Crop::None,
        CropArg::Eigen => Crop::Eigen,
    };
    let pairs = paired_files(&args.pred, &args.gt)?;
    let mut eval = DepthEvaluator::new(crop);
    let pb = progress::bar(pairs.len() as u64, "depth");
    for (p, g) in &pairs {
        let pred = io::read_depth(p, enc)?;
        let gt = io::read_depth(g, gt_enc)?;
        io::check_same_size(p, &pred, "its ground truth", &gt)?;
        if eval.add(&pred, &gt)?.is_none() {
            tracing::warn!("{}: no valid pixel, skipped", g.display());
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    let m = eval
        .finish()
        .with_context(|| format!("evaluating {}", args.pred.display()))?;
    println!("{}", m.table("depth"));
    if let Some(path) = &args.json {
        write_json(path, &m)?;
        tracing::info!("wrote {}", path.display());
    }
    Ok(())
}

fn seg(args: SegArgs) -> Result<()> {
    let set = if args.classes == "13" {
        ClassSet::Nyu13
    } else {
        ClassSet::Nyu40
    };
    let pairs = paired_files(&args.pred, &args.gt)?;
    let mut eval = SegEvaluator::new(set);
    let pb = progress::bar(pairs.len() as u64, "labels");
    for (p, g) in &pairs {
        let pred = io::read_labels(p)?;
        let gt = io::read_labels(g)?;
        io::check_same_size(p, &pred, "its ground truth", &gt)?;
        eval.add(&pred, &gt)?;
        pb.inc(1);
    }
    pb.finish_and_clear();
    let m = eval
        .finish()
        .with_context(|| format!("evaluating {}", args.pred.display()))?;
    println!("{}", m.table(&format!("{}-class", m.classes)));
    if let Some(path) = &args.json {
        write_json(path, &m)?;
        tracing::info!("wrote {}", path.display());
    }
    Ok(())
}

fn recon_cmd(args: ReconArgs) -> Result<()> {
    let (pred, _) = read_ply(&args.pred)?;
    let (gt, _) = read_ply(&args.gt)?;
    let m = recon::evaluate(&pred.points, &gt.points, args.threshold).with_context(|| {
        format!(
            "comparing {} with {}",
            args.pred.display(),
            args.gt.display()
        )
    })?;
    println!("{}", m.table("reconstruction"));
    if let Some(path) = &args.json {
        write_json(path, &m)?;
        tracing::info!("wrote {}", path.display());
    }
    Ok(())
}

fn registration(args: RegistrationArgs) -> Result<()> {
    use iternet_experiments::registration::{RegistrationExperiment, evaluate};
    use iternet_experiments::{DepthSource, LabelSource};
    use iternet_register::MethodSpec;
    let ds = iternet_core::dataset::Dataset::open(&args.dataset)?;
    let scenes = ds.scenes(if args.split == "all" {
        None
    } else {
        Some(args.split.as_str())
    })?;
    if scenes.is_empty() {
        bail!(
            "{}: split '{}' has no scene",
            args.dataset.display(),
            args.split
        );
    }
    let methods: Vec<MethodSpec> = args
        .methods
        .split(',')
        .map(|m| MethodSpec::parse(m.trim()).with_context(|| format!("unknown method '{m}'")))
        .collect::<Result<_>>()?;
    let depth = DepthSource::parse(&args.depth)?;
    let labels = LabelSource::resolve(&depth, args.labels.as_deref())?;
    let pb = progress::bar(scenes.len() as u64, "scenes");
    let exp = RegistrationExperiment {
        methods,
        depth,
        labels,
        voxel: args.voxel,
        global_init: (args.init == "global").then(iternet_register::global::GlobalConfig::default),
        stereo: args.stereo.enabled(),
        dense: !args.no_dense,
    };
    let report = evaluate(&ds, &scenes, &exp, &|_| pb.inc(1))?;
    pb.finish_and_clear();
    let rows: Vec<Vec<String>> = report
        .methods
        .iter()
        .map(|r| {
            let g = &r.registration;
            vec![
                r.method.clone(),
                format!("{}/{}", g.successes, g.views),
                fmt_opt(g.success_rate, 1),
                fmt_opt(g.median_rotation_deg, 3),
                fmt_opt(g.median_translation_m.map(|t| 100.0 * t), 2),
                fmt_opt(r.accuracy.map(|a| 100.0 * a), 2),
                fmt_opt(r.completeness, 2),
                fmt_opt(r.fscore, 2),
                format!("{:.1}", r.seconds),
            ]
        })
        .collect();
    println!(
        "{} scenes ({} views to register), depth {}, labels {}, init {}:\n{}",
        report.scenes.len(),
        report.methods.first().map_or(0, |m| m.registration.views),
        args.depth,
        exp.labels.describe(),
        args.init,
        iternet_eval::table::render(
            &[
                "method",
                "success",
                "success %",
                "median rot (°)",
                "median trans (cm)",
                "accuracy (cm)",
                "completeness %",
                "F-score %",
                "time (s)"
            ],
            &rows
        )
    );
    println!(
        "Pose columns: every view after each scene's first; unregistered views count as 180° / ∞. \
         Reconstruction columns: mean over the {} of {} scenes that every method fused.",
        report.recon_scenes.len(),
        report.scenes.len()
    );
    for m in &report.methods {
        let worse = m
            .per_view
            .iter()
            .filter(|v| v.worse_than_not_moving)
            .count();
        if worse > 0 {
            println!(
                "{}: {worse} of {} registered views placed worse than not moving them (both \
                 errors above the true motion)",
                m.method, m.registration.registered
            );
        }
        for f in &m.failed_scenes {
            println!("{}: scene {} failed: {}", m.method, f.scene, f.error);
        }
        if !m.unfused_scenes.is_empty() {
            println!(
                "{}: no fused cloud for scene(s) {}",
                m.method,
                m.unfused_scenes.join(", ")
            );
        }
    }
    if args.per_view {
        print_per_view(&report);
    }
    for s in &report.skipped {
        println!(
            "skipped scene {}: {} view(s), registration needs 2",
            s.scene, s.views
        );
    }
    if let Some(path) = &args.json {
        write_json(
            path,
            &serde_json::json!({
                "dataset": args.dataset,
                "split": args.split,
                "depth": args.depth,
                "labels": exp.labels.describe(),
                "init": args.init,
                "scenes": report.scenes,
                "skipped": report.skipped,
                "recon_scenes": report.recon_scenes,
                "methods": report.methods,
            }),
        )?;
    }
    Ok(())
}

#[derive(Args, Debug)]
pub struct AblationArgs {
    /// Model file or training run directory (default: the bundled model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Dataset (iternet-rgbd layout).
    #[arg(long)]
    data: PathBuf,
    #[arg(long, default_value = "test")]
    split: String,
    /// K, the iterations of the alternating inference (1–20).
    #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=20), default_value_t = 5)]
    iterations: usize,
    #[command(flatten)]
    averaging: super::netio::TestTimeArgs,
    #[command(flatten)]
    refinement: super::netio::RefinementArgs,
    /// Write all metrics as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the convergence plot (depth rel and mIoU against the iteration) as PNG.
    #[arg(long)]
    plot: Option<PathBuf>,
}

fn ablation(a: AblationArgs) -> Result<()> {
    if let Some(p) = &a.plot {
        super::require_extension(p, &["png"], "--plot")?;
    }
    let (model, name) = super::netio::load_model(a.model.as_deref())?;
    tracing::info!("model: {name}");
    let pb = crate::progress::bar(0, "ablation");
    let refinement = a.refinement.refinement();
    let study = iternet_net::ablation::run_ablation(
        &model,
        &a.data,
        &a.split,
        super::netio::inference_options(a.iterations, a.averaging, a.refinement),
        &mut |i, n| {
            pb.set_length(n as u64);
            pb.set_position(i as u64);
        },
    )
    .with_context(|| format!("ablation on {} split {}", a.data.display(), a.split))?;
    pb.finish_and_clear();
    let header = [
        "",
        "depth rel",
        "depth rms",
        "δ<1.25",
        "pixel acc %",
        "mIoU %",
    ];
    let row = |v: &iternet_net::ablation::VariantMetrics| {
        let (acc, miou) = v
            .seg
            .as_ref()
            .map(|s| (format!("{:.2}", s.pixel_acc), format!("{:.2}", s.miou)))
            .unwrap_or(("–".into(), "–".into()));
        vec![
            v.name.clone(),
            format!("{:.4}", v.depth.rel),
            format!("{:.4}", v.depth.rms),
            format!("{:.4}", v.depth.delta1),
            acc,
            miou,
        ]
    };
    println!(
        "Ablation (Table VIII) on {} frames of `{}`, K = {}{}:",
        study.frames,
        study.split,
        study.iterations,
        if refinement == iternet_net::SemanticRefinement::default() {
            String::new()
        } else {
            format!(
                ", semantic correction × {}{}{}",
                refinement.strength,
                if refinement.label_crf {
                    ""
                } else {
                    ", no CRF5"
                },
                if refinement.confidence_power > 0.0 {
                    format!(
                        ", gated by label confidence^{}",
                        refinement.confidence_power
                    )
                } else {
                    String::new()
                }
            )
        }
    );
    println!(
        "{}",
        iternet_eval::table::render(&header, &study.variants.iter().map(row).collect::<Vec<_>>())
    );
    println!("Convergence of F (Fig. 14):");
    println!(
        "{}",
        iternet_eval::table::render(
            &header,
            &study.convergence.iter().map(row).collect::<Vec<_>>()
        )
    );
    if let Some(p) = &a.json {
        super::write_json(p, &study)?;
    }
    if let Some(p) = &a.plot {
        let depth: Vec<f64> = study.convergence.iter().map(|v| v.depth.rel).collect();
        let miou: Vec<f64> = study
            .convergence
            .iter()
            .skip(1)
            .map(|v| v.seg.as_ref().map_or(0.0, |s| s.miou))
            .collect();
        let png = crate::chart::convergence_png(&depth, &miou);
        iternet_core::io::write_rgb_png(p, &png)?;
        tracing::info!("convergence plot: {}", p.display());
    }
    Ok(())
}

fn real(args: RealArgs) -> Result<()> {
    use iternet_core::io::{colorize_depth, write_rgb_png};
    use iternet_experiments::real::{RealScore, load_real_frames, score_real};
    let data = match &args.data {
        Some(d) => d.clone(),
        None => iternet_core::reference::shared_data_dir()
            .map_err(anyhow::Error::msg)?
            .join("rgbd-frames"),
    };
    let frames = load_real_frames(&data)
        .with_context(|| format!("loading the real frames of {}", data.display()))?;
    // The models: `--before` (optional) then `--model`, each scored on every frame.
    let mut models = Vec::new();
    if let Some(before) = &args.before {
        models.push(super::netio::load_model(Some(before.as_path()))?);
    }
    models.push(super::netio::load_model(args.model.as_deref())?);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let options = super::netio::inference_options(args.iterations, args.averaging, args.refinement);
    let pb = progress::bar(frames.len() as u64, "real frames");
    // scores[model][frame], and the crop consistency of each.
    let mut scores: Vec<Vec<RealScore>> = vec![Vec::new(); models.len()];
    let mut crop_ratios: Vec<Vec<Option<f64>>> = vec![Vec::new(); models.len()];
    const CROP_CHECK: f32 = 0.75;
    for frame in &frames {
        // photo | sensor depth | each model's prediction, on the sensor's colour scale.
        let (w, h) = (320, 240);
        let range = iternet_recon::report::depth_range(&frame.depth);
        let mut row = vec![
            frame.rgb.resized(w, h),
            colorize_depth(&frame.depth, Some(range)).resized(w, h),
        ];
        for (mi, (model, _)) in models.iter().enumerate() {
            let its = model
                .infer(&frame.rgb, &frame.intrinsics, options)
                .with_context(|| format!("running the model on {}", frame.name))?;
            let pred = &its.last().expect("iteration 0 exists").depth;
            // Crop consistency (issue #11, camera-aware depth): the centre crop at the same
            // focal should give the same pixels the same metric depth.
            let crop = iternet_net::CentreCrop::of(&frame.rgb, &frame.intrinsics, CROP_CHECK);
            let crop_its = model
                .infer(&crop.rgb, &crop.intrinsics, options)
                .with_context(|| format!("running the model on {}'s centre crop", frame.name))?;
            let crop_depth = &crop_its.last().expect("iteration 0 exists").depth;
            crop_ratios[mi].push(crop.depth_ratio(pred, crop_depth));
            scores[mi].push(score_real(frame, pred)?);
            row.push(colorize_depth(pred, Some(range)).resized(w, h));
        }
        let mut sheet = iternet_core::RgbImage::filled(row.len() * (w + 4) - 4, h, [255, 255, 255]);
        for (c, img) in row.iter().enumerate() {
            for y in 0..h {
                for x in 0..w {
                    *sheet.get_mut(c * (w + 4) + x, y) = *img.get(x, y);
                }
            }
        }
        let path = args.out.join(format!("{}.png", frame.name));
        write_rgb_png(&path, &sheet).with_context(|| format!("writing {}", path.display()))?;
        pb.inc(1);
    }
    pb.finish_and_clear();
    let header = [
        "frame",
        "model",
        "rel",
        "rms",
        "δ<1.25",
        "rel (median-scaled)",
        "rms (median-scaled)",
        "δ<1.25 (median-scaled)",
        "scale ratio",
        "centre crop 0.75 / whole",
    ];
    let mut rows: Vec<Vec<String>> = Vec::new();
    for fi in 0..frames.len() {
        for (((_, description), model_scores), ratios) in
            models.iter().zip(&scores).zip(&crop_ratios)
        {
            let s = &model_scores[fi];
            rows.push(vec![
                s.name.clone(),
                description.clone(),
                format!("{:.3}", s.metric.rel),
                format!("{:.3}", s.metric.rms),
                format!("{:.3}", s.metric.delta1),
                format!("{:.3}", s.median_scaled.rel),
                format!("{:.3}", s.median_scaled.rms),
                format!("{:.3}", s.median_scaled.delta1),
                format!("{:.2}", s.scale_ratio),
                ratios[fi].map_or("–".into(), |r| format!("{r:.2}")),
            ]);
        }
    }
    let text = iternet_eval::table::render(&header, &rows);
    println!("{text}");
    let mut md = format!(
        "| {} |\n|{}\n",
        header.join(" | "),
        "---|".repeat(header.len())
    );
    for r in &rows {
        md += &format!("| {} |\n", r.join(" | "));
    }
    let summaries: Vec<_> = models
        .iter()
        .zip(&scores)
        .map(|((_, d), s)| (d, iternet_experiments::real::summarise_targets(s)))
        .collect();
    for (description, summary) in &summaries {
        if let Some(s) = summary {
            let line = format!(
                "{description}: over {} (issue #11), mean median-scaled δ<1.25 {:.3} (target ≥ 0.75), \
                 metric scale within 0.8–1.25 on {} of {} frames",
                iternet_experiments::real::TARGET_FRAMES.join(", "),
                s.mean_median_scaled_delta1,
                s.scale_within,
                s.frames
            );
            println!("{line}");
            md += &format!("\n{line}\n");
        }
    }
    let md_path = args.out.join("real.md");
    iternet_core::atomic::write_bytes_atomic(&md_path, md.as_bytes())
        .with_context(|| format!("writing {}", md_path.display()))?;
    let json: Vec<_> = models
        .iter()
        .zip(&scores)
        .zip(&summaries)
        .zip(&crop_ratios)
        .map(|((((_, d), s), (_, summary)), crops)| {
            serde_json::json!({
                "model": d,
                "frames": s,
                "targets": summary,
                "centre_crop_0_75_over_whole": crops,
            })
        })
        .collect();
    write_json(&args.out.join("real.json"), &json)?;
    tracing::info!("wrote {}", args.out.display());
    Ok(())
}
