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
