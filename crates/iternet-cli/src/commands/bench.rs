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
        BenchCommand::Hha(a) => bench_hha(a),
        BenchCommand::Render(a) => bench_render(a),
    }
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
    if let Some(t) = args.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(t.max(1))
            .build_global()
            .ok();
    }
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
