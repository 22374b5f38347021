//! `iternet bench ...`: quick throughput measurements of pipeline stages on fixed inputs.
//! Criterion benches (`cargo bench`) give the statistically careful numbers; these commands
//! give a user a figure for their own machine in one line.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use iternet_core::Intrinsics;
use iternet_core::io::{self, DepthEncoding};
use iternet_geometry::hha::{self, HhaConfig};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// HHA encoding of a depth frame, single-threaded (default: the NYU reference frame).
    Hha(HhaBenchArgs),
    /// Path-tracing throughput on the fixed benchmark room (plain diffuse materials), in
    /// million samples per CPU-second; --export writes the same scene for
    /// scripts/bench_mitsuba.py.
    Render(RenderBenchArgs),
    /// Two-view registration on a fixed pair of ~200k-point clouds of the benchmark room (the
    /// second camera 10° and 20 cm from the first): time and pose error per method; --export
    /// writes the pair as PLY for scripts/bench_open3d.py.
    Register(RegisterBenchArgs),
    /// IterNet networks per preset: training images/s of DepthNet and SegNet (forward +
    /// backward + SGD step, batch --batch) and forward latency per image, plus the full
    /// alternating inference (K = 3) on a 320×240 photo. Compare the training figures with
    /// scripts/bench_torch.py (the same `small` architecture in PyTorch).
    Net(NetBenchArgs),
    /// End-to-end reconstruction of a few photos (default: the Redwood frames 00000, 00002
    /// and 00004 of ../shared/data with their intrinsics), repeated with the model loaded once:
    /// median and fastest time per stage and per view, against issue #11's 1 s per view.
    Reconstruct(ReconstructBenchArgs),
}

#[derive(Args, Debug)]
pub struct ReconstructBenchArgs {
    /// Photos of one room (default: Redwood 00000, 00002, 00004 from $ITERNET_SHARED_DATA
    /// or ../shared/data, with --intrinsics 525,525,319.5,239.5).
    images: Vec<PathBuf>,
    /// Intrinsics fx,fy,cx,cy in pixels (same for every photo).
    #[arg(long)]
    intrinsics: Option<String>,
    /// Horizontal field of view of every photo, degrees.
    #[arg(long, conflicts_with = "intrinsics")]
    fov: Option<f64>,
    /// Timed runs after one untimed warm-up run.
    #[arg(long, default_value_t = 5, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=1000))]
    runs: usize,
    /// Model file or training run directory (default: the bundled small model).
    #[arg(long)]
    model: Option<PathBuf>,
    #[command(flatten)]
    stereo: super::reconstruct::StereoArgs,
    /// Threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Write every run's timings and the medians as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct NetBenchArgs {
    /// Presets to measure (comma-separated: tiny, small, medium, small-hr, paper).
    #[arg(long, default_value = "tiny,small")]
    presets: String,
    /// Batch size of the timed training steps (at least 2 for batch normalisation).
    #[arg(long, default_value_t = 8, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(2..=4096))]
    batch: usize,
    /// Timed repetitions per measurement (median reported).
    #[arg(long, default_value_t = 5, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=1000))]
    iters: usize,
    /// Threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Write the results as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Instead of the presets: the `small` SegNet's training step split into forward and
    /// backward, and each of its 3×3 conv + BN + ReLU layer shapes timed on its own (compare
    /// with `scripts/bench_torch.py --layers`).
    #[arg(long)]
    layers: bool,
}

#[derive(Args, Debug)]
pub struct RegisterBenchArgs {
    /// Render width (height = 3/4); 576 gives ~249k points per view.
    #[arg(long, default_value_t = 576)]
    width: usize,
    /// Registration threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Export source.ply, target.ply and truth.json here.
    #[arg(long)]
    export: Option<PathBuf>,
    /// Write the results as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct RenderBenchArgs {
    #[arg(long, default_value_t = 320)]
    width: usize,
    #[arg(long, default_value_t = 240)]
    height: usize,
    #[arg(long, default_value_t = 64)]
    spp: u32,
    #[arg(long, default_value_t = 5)]
    max_depth: u32,
    /// Render threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Export the scene (OBJ per material + bench_scene.json) to this directory.
    #[arg(long)]
    export: Option<PathBuf>,
    /// Write the result as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct HhaBenchArgs {
    /// Directory holding depth.png and raw_depth.png (1/10000 m) of the NYU case.
    #[arg(long, default_value = "../shared/data/hha-nyu")]
    data: PathBuf,
    /// Timed repetitions.
    #[arg(long, default_value_t = 20)]
    repeat: usize,
}

pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Net(a) => net(a),
        BenchCommand::Hha(a) => bench_hha(a),
        BenchCommand::Render(a) => bench_render(a),
        BenchCommand::Register(a) => bench_register(a),
        BenchCommand::Reconstruct(a) => bench_reconstruct(a),
    }
}

/// One stage's times over the runs (s).
#[derive(Debug, serde::Serialize)]
struct StageTimes {
    stage: &'static str,
    median: f64,
    min: f64,
    runs: Vec<f64>,
}

impl StageTimes {
    fn new(stage: &'static str, runs: Vec<f64>) -> Self {
        let mut sorted = runs.clone();
        sorted.sort_by(f64::total_cmp);
        StageTimes {
            stage,
            median: sorted[sorted.len() / 2],
            min: sorted[0],
            runs,
        }
    }
}

fn bench_reconstruct(args: ReconstructBenchArgs) -> Result<()> {
    use iternet_recon::{ModelChoice, ReconstructConfig, Reconstructor};
    super::set_threads(args.threads);
    let (images, intrinsics) = if args.images.is_empty() {
        let dir = iternet_core::reference::shared_data_dir()
            .map_err(anyhow::Error::msg)?
            .join("rgbd-frames/redwood/color");
        let photos = ["00000.jpg", "00002.jpg", "00004.jpg"].map(|f| dir.join(f));
        let intrinsics = args.intrinsics.clone().or_else(|| {
            args.fov
                .is_none()
                .then(|| "525,525,319.5,239.5".to_string())
        });
        (photos.to_vec(), intrinsics)
    } else {
        (args.images.clone(), args.intrinsics.clone())
    };
    let views = super::reconstruct::read_views(&images, intrinsics.as_deref(), args.fov)?;
    let config = ReconstructConfig {
        model: args
            .model
            .clone()
            .map_or(ModelChoice::Bundled, ModelChoice::File),
        stereo: args.stereo.enabled(),
        ..ReconstructConfig::default()
    };
    let reconstructor = Reconstructor::new(config).context("loading the model")?;
    let pb = crate::progress::bar(args.runs as u64 + 1, "bench reconstruct");
    let mut timings = Vec::new();
    for run in 0..=args.runs {
        pb.set_message(if run == 0 {
            "warm-up".to_string()
        } else {
            format!("run {run}")
        });
        let r = reconstructor.run(&views, &mut |_| {})?;
        if run > 0 {
            timings.push(r.timings);
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    let n = views.len() as f64;
    let stage = |name, f: &dyn Fn(&iternet_recon::Timings) -> f64| {
        StageTimes::new(name, timings.iter().map(f).collect())
    };
    let stages = vec![
        stage("network (all views)", &|t| t.predict_per_view.iter().sum()),
        stage("clouds", &|t| t.cloud_per_view.iter().sum()),
        stage("features", &|t| t.features),
        stage("view geometry", &|t| t.view_geometry),
        stage("stereo", &|t| t.stereo),
        stage("registration (all of it)", &|t| t.registration),
        stage("total", &|t| t.total),
        stage("per view", &|t| t.total / n),
    ];
    println!(
        "reconstruct {} photos ({}), {} runs after a warm-up, {} threads:",
        views.len(),
        views
            .iter()
            .map(|v| format!("{}×{}", v.rgb.width, v.rgb.height))
            .collect::<Vec<_>>()
            .join(", "),
        args.runs,
        rayon::current_num_threads()
    );
    for s in &stages {
        println!(
            "  {:<26} median {:6.3} s   min {:6.3} s",
            s.stage, s.median, s.min
        );
    }
    let per_view = stages.last().expect("per view");
    println!(
        "per view: median {:.3} s = {:.2}× issue #11's 1 s (fastest run {:.2}×)",
        per_view.median, per_view.median, per_view.min
    );
    if let Some(path) = &args.json {
        super::write_json(path, &stages)?;
    }
    Ok(())
}

fn bench_hha(args: HhaBenchArgs) -> Result<()> {
    let enc = DepthEncoding::Scaled {
        units_per_metre: 10000.0,
    };
    let depth = io::read_depth(&args.data.join("depth.png"), enc)?;
    let raw = io::read_u16(&args.data.join("raw_depth.png"))?;
    let missing: Vec<bool> = raw.data.iter().map(|&v| v == 0).collect();
    let k = Intrinsics {
        width: depth.width,
        height: depth.height,
        ..Intrinsics::nyu_v2()
    };
    let config = HhaConfig::default();
    hha::encode(&depth, &missing, &k, &config).context("warm-up run")?;
    let mut times = Vec::with_capacity(args.repeat.max(1));
    for _ in 0..args.repeat.max(1) {
        let t = Instant::now();
        std::hint::black_box(hha::encode(&depth, &missing, &k, &config)?);
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "HHA {}x{} one core: median {:.2} ms, min {:.2} ms over {} runs (target ≤ 50 ms)",
        depth.width,
        depth.height,
        times[times.len() / 2],
        times[0],
        times.len()
    );
    Ok(())
}

fn bench_render(args: RenderBenchArgs) -> Result<()> {
    super::set_threads(args.threads);
    if let Some(dir) = &args.export {
        iternet_synth::bench::export(dir, args.width, args.height, args.spp, args.max_depth)
            .with_context(|| format!("exporting the benchmark scene to {}", dir.display()))?;
        tracing::info!("exported the benchmark scene to {}", dir.display());
    }
    let r = iternet_synth::bench::run(args.width, args.height, args.spp, args.max_depth);
    println!(
        "render {}x{} {} spp max depth {}: {} triangles, {} threads, {:.2} s wall, {:.2} CPU-s, {:.3} M samples per CPU-second, mean radiance [{:.4}, {:.4}, {:.4}]",
        r.width,
        r.height,
        r.spp,
        r.max_depth,
        r.triangles,
        r.threads,
        r.wall_seconds,
        r.cpu_seconds,
        r.msamples_per_cpu_second,
        r.mean_radiance[0],
        r.mean_radiance[1],
        r.mean_radiance[2]
    );
    if let Some(path) = &args.json {
        super::write_json(path, &r)?;
    }
    Ok(())
}

fn bench_register(args: RegisterBenchArgs) -> Result<()> {
    use iternet_core::ply::{PlyFormat, write_ply};
    use iternet_geometry::backproject::backproject;
    use iternet_geometry::rigid::pose_error;
    use iternet_register::icp::{IcpConfig, Method, register};
    use iternet_synth::render::{RenderScene, RenderSettings};
    super::set_threads(args.threads);
    let (w, h) = (args.width, args.width * 3 / 4);
    let (geometry, _, pose_a) = iternet_synth::bench::benchmark_scene(w, h);
    let k = Intrinsics::from_horizontal_fov(w, h, 60f64.to_radians());
    // The second camera: 10° about the vertical and 20 cm sideways.
    let offset = nalgebra::Isometry3::new(
        nalgebra::Vector3::new(0.2, 0.0, 0.0),
        nalgebra::Vector3::new(0.0, 10f64.to_radians(), 0.0),
    );
    let pose_b = pose_a * offset;
    let scene = RenderScene::new(&geometry);
    let mut clouds = Vec::new();
    for pose in [&pose_a, &pose_b] {
        let r = scene.render(
            &k,
            pose,
            &RenderSettings {
                spp: 16,
                max_depth: 3,
                seed: 3,
            },
        );
        // Photo-like colour: denoised 16 spp.
        let radiance = iternet_synth::denoise::denoise(&r, &Default::default());
        let exposure = iternet_synth::denoise::auto_exposure(&radiance);
        let rgb = iternet_core::ImageBuf::from_vec(
            w,
            h,
            iternet_synth::denoise::tonemap(&radiance, exposure),
        )
        .expect("sized");
        let depth = iternet_core::ImageBuf::from_vec(w, h, r.depth.clone()).expect("sized");
        let labels = iternet_core::ImageBuf::from_vec(w, h, r.label.clone()).expect("sized");
        clouds.push(backproject(&depth, &k, Some(&rgb), Some(&labels))?);
    }
    let (target, source) = (&clouds[0], &clouds[1]);
    let truth = pose_a.inverse() * pose_b; // T_target_from_source
    if let Some(dir) = &args.export {
        write_ply(
            &dir.join("target.ply"),
            target,
            PlyFormat::BinaryLittleEndian,
        )?;
        write_ply(
            &dir.join("source.ply"),
            source,
            PlyFormat::BinaryLittleEndian,
        )?;
        super::write_json(
            &dir.join("truth.json"),
            &serde_json::json!({"T_target_from_source": iternet_core::camera::pose_to_rows(&truth)}),
        )?;
    }
    println!(
        "pair: {} and {} points, {} threads, initial offset 10° / 20 cm",
        source.len(),
        target.len(),
        rayon::current_num_threads()
    );
    let mut results = Vec::new();
    for method in [
        Method::SevenD,
        Method::PointToPlane,
        Method::ColorOnly,
        Method::PointToPoint,
    ] {
        let t = Instant::now();
        let r = register(
            source,
            target,
            &nalgebra::Isometry3::identity(),
            &IcpConfig::default(),
            method,
        );
        let secs = t.elapsed().as_secs_f64();
        match r {
            Ok(r) => {
                let (rot, tr) = pose_error(&r.transformation, &truth);
                println!(
                    "{:<15} {:>7.2} s  rotation error {:.4}°  translation error {:.3} cm  fitness {:.3}  ({} iterations)",
                    method.name(),
                    secs,
                    rot,
                    100.0 * tr,
                    r.fitness,
                    r.iterations
                );
                results.push(serde_json::json!({"method": method.name(), "seconds": secs, "rotation_deg": rot, "translation_m": tr, "fitness": r.fitness, "iterations": r.iterations}));
            }
            Err(e) => {
                println!("{:<15} {:>7.2} s  failed: {e}", method.name(), secs);
                results.push(serde_json::json!({"method": method.name(), "seconds": secs, "failed": e.to_string()}));
            }
        }
    }
    if let Some(path) = &args.json {
        super::write_json(
            path,
            &serde_json::json!({"source_points": source.len(), "target_points": target.len(), "threads": rayon::current_num_threads(), "results": results}),
        )?;
    }
    Ok(())
}

fn net(a: NetBenchArgs) -> Result<()> {
    super::set_threads(a.threads);
    if a.layers {
        let r = iternet_net::bench::profile_seg(a.batch, a.iters);
        println!(
            "small SegNet training step, batch {}: {:.1} ms (forward {:.1}, backward {:.1})",
            r.batch, r.step_ms, r.step_forward_ms, r.step_backward_ms
        );
        for l in &r.layers {
            println!(
                "  conv + BN + ReLU {:<22} {:>6.2} ms (forward {:.2})",
                l.layer, l.ms, l.forward_ms
            );
        }
        if let Some(p) = &a.json {
            super::write_json(p, &r)?;
        }
        return Ok(());
    }
    let presets = a
        .presets
        .split(',')
        .map(|p| iternet_net::Preset::parse(p.trim()))
        .collect::<Result<Vec<_>, _>>()?;
    let mut results = Vec::new();
    for p in presets {
        tracing::info!("measuring preset {}", p.name());
        let r = iternet_net::bench::bench_preset(p, a.batch, a.iters);
        println!(
            "{:>6}: {:>9} params | train img/s: depth {:.2}, seg {:.2} (batch {}) | forward ms/img: depth {:.1}, seg {:.1} | IterNet K=3 on 320x240: {:.0} ms ({:.0} ms mirror-averaged)",
            p.name(),
            r.parameters,
            r.depth_train_images_per_s,
            r.seg_train_images_per_s,
            r.batch,
            r.depth_forward_ms,
            r.seg_forward_ms,
            r.iternet_k3_ms,
            r.iternet_k3_mirror_ms
        );
        results.push(r);
    }
    if let Some(p) = &a.json {
        super::write_json(p, &results)?;
    }
    Ok(())
}
