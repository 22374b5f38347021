//! `iternet synth`: the synthetic RGB-D + semantic dataset generator (DESIGN §3).

use crate::progress;
use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use iternet_synth::generate::{Shard, SynthConfig, ViewEvent, generate_dataset};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// Generate procedural rooms, path-trace sparse views and write an iternet-rgbd dataset
/// (rgb, exact depth, NYU-40 labels, instance ids, normals, albedo, cameras, ground-truth
/// surface points, train/val/test splits).
///
/// Reruns skip finished views, so a killed job resumes where it stopped. Shards render
/// disjoint scene subsets whose union equals the unsharded run; without --shard-index the
/// shard comes from SLURM_ARRAY_TASK_ID / SLURM_ARRAY_TASK_COUNT or JOB_COMPLETION_INDEX.
#[derive(Args, Debug)]
#[command(
    after_help = "Example:\n  iternet synth --out data/rooms --scenes 4 --views 4 --width 160 --height 120 --spp 16 --seed 7"
)]
pub struct SynthArgs {
    /// Output dataset directory.
    #[arg(long)]
    out: PathBuf,
    /// Number of scenes (rooms) in the whole dataset.
    #[arg(long)]
    scenes: usize,
    /// Views per room (3–5 in the paper).
    #[arg(long, default_value_t = 4)]
    views: usize,
    #[arg(long, default_value_t = 320)]
    width: usize,
    #[arg(long, default_value_t = 240)]
    height: usize,
    /// Samples per pixel.
    #[arg(long, default_value_t = 64)]
    spp: u32,
    /// Maximum path length in segments (Mitsuba's max_depth).
    #[arg(long, default_value_t = 5)]
    max_depth: u32,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Baseline between consecutive views: narrow (≤ 15°, ≤ 0.3 m) or wide (≤ 60°, ≤ 1.5 m).
    #[arg(long, value_enum, default_value_t = BaselineArg::Wide)]
    baseline: BaselineArg,
    /// Horizontal field of view in degrees, or a range `MIN-MAX` from which each room draws
    /// its own (one lens per room), e.g. 45-80 for training data that covers phone cameras.
    #[arg(long, default_value = "60")]
    fov: String,
    /// Camera placement: room (the paper's views across the room, 1.2–1.8 m, 5–20° down) or
    /// handheld (0.8–1.8 m, 10° up to 35° down, close-ups of furniture in a third of the rooms).
    #[arg(long, default_value = "room", value_parser = ["room", "handheld"])]
    cameras: String,
    /// Room types to draw from: standard (bedroom, living_room, dining_room, kitchen, office,
    /// bathroom, study — what every dataset before this flag used), all (also corridor: long
    /// hallways with doors along both walls; open_plan: 6.5–10 m living + dining spaces), or a
    /// comma-separated list of those names, e.g. corridor,open_plan.
    #[arg(long, default_value = "standard")]
    rooms: String,
    /// Keep the raw path-traced image (no à-trous denoising).
    #[arg(long)]
    no_denoise: bool,
    /// Also write scene.obj + scene.mtl per room.
    #[arg(long)]
    export_obj: bool,
    /// This process's shard (0-based).
    #[arg(long)]
    shard_index: Option<usize>,
    /// Number of shards.
    #[arg(long)]
    shard_count: Option<usize>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum BaselineArg {
    Narrow,
    Wide,
}

fn env_usize(name: &str) -> Result<Option<usize>> {
    match std::env::var(name) {
        Ok(v) => v
            .trim()
            .parse()
            .map(Some)
            .with_context(|| format!("{name}='{v}' is not a number")),
        Err(_) => Ok(None),
    }
}

/// The shard from flags, else SLURM / Kubernetes indexed-job variables.
fn resolve_shard(args: &SynthArgs) -> Result<Shard> {
    let index = match args.shard_index {
        Some(i) => Some(i),
        None => match env_usize("SLURM_ARRAY_TASK_ID")? {
            Some(i) => Some(i - env_usize("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0)),
            None => env_usize("JOB_COMPLETION_INDEX")?,
        },
    };
    let count = match args.shard_count {
        Some(c) => Some(c),
        None => env_usize("SLURM_ARRAY_TASK_COUNT")?,
    };
    match (index, count) {
        (None, None) => Ok(Shard::ALL),
        (Some(_), None) => bail!(
            "a shard index is set but no count: pass --shard-count (or SLURM_ARRAY_TASK_COUNT)"
        ),
        (None, Some(_)) => bail!(
            "--shard-count needs --shard-index (or SLURM_ARRAY_TASK_ID / JOB_COMPLETION_INDEX)"
        ),
        (Some(i), Some(c)) => {
            if c == 0 || i >= c {
                bail!("shard index {i} must be below the shard count {c}");
            }
            Ok(Shard { index: i, count: c })
        }
    }
}

/// `--fov 60` or `--fov 45-80`.
fn parse_fov(text: &str) -> Result<(f64, Option<f64>)> {
    let num = |t: &str| -> Result<f64> {
        t.trim()
            .parse::<f64>()
            .with_context(|| format!("--fov {text}: `{t}` is not a number of degrees"))
    };
    match text.split_once('-') {
        Some((a, b)) => Ok((num(a)?, Some(num(b)?))),
        None => Ok((num(text)?, None)),
    }
}

pub fn run(args: SynthArgs) -> Result<()> {
    let shard = resolve_shard(&args)?;
    let (fov_min, fov_max) = parse_fov(&args.fov)?;
    let config = SynthConfig {
        scenes: args.scenes,
        views: args.views,
        width: args.width,
        height: args.height,
        spp: args.spp,
        max_depth: args.max_depth,
        seed: args.seed,
        denoise: !args.no_denoise,
        baseline: match args.baseline {
            BaselineArg::Narrow => "narrow".into(),
            BaselineArg::Wide => "wide".into(),
        },
        hfov_deg: fov_min,
        hfov_max_deg: fov_max,
        cameras: args.cameras.clone(),
        rooms: args.rooms.clone(),
        gt_spacing: 0.012,
        export_obj: args.export_obj,
    };
    config.validate()?;
    super::set_threads(args.threads);
    let my_scenes = (0..config.scenes).filter(|&k| shard.contains(k)).count();
    tracing::info!(
        "rendering {my_scenes} of {} scenes (shard {}/{}) × {} views at {}x{}, {} spp → {}",
        config.scenes,
        shard.index,
        shard.count,
        config.views,
        config.width,
        config.height,
        config.spp,
        args.out.display()
    );
    let pb = progress::bar((my_scenes * config.views) as u64, "views");
    let samples = AtomicU64::new(0);
    let start = Instant::now();
    let on_view = |e: ViewEvent| {
        let total = samples.fetch_add(e.samples, Ordering::Relaxed) + e.samples;
        let rate = total as f64 / start.elapsed().as_secs_f64().max(1e-9) / 1e6;
        pb.set_message(format!("{rate:.2} MS/s"));
        pb.inc(1);
        if e.skipped {
            tracing::debug!("scene {} view {} already done, skipped", e.scene, e.view);
        }
    };
    generate_dataset(&args.out, &config, shard, &on_view)
        .with_context(|| format!("generating {}", args.out.display()))?;
    pb.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    tracing::info!(
        "done in {secs:.1} s: {:.2} million samples ({:.2} M samples/s wall)",
        samples.load(Ordering::Relaxed) as f64 / 1e6,
        samples.load(Ordering::Relaxed) as f64 / secs / 1e6
    );
    Ok(())
}
