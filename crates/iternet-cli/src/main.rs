//! `iternet` — reconstruct and understand indoor rooms from a handful of photos.
//!
//! A thin layer over the library crates: it parses arguments, reads and writes files, shows
//! progress and reports errors with context. It contains no algorithm of its own.

use anyhow::Result;
use clap::{Parser, Subcommand};
use tracing_subscriber::EnvFilter;

mod chart;
mod commands;
mod progress;

/// mimalloc instead of the system allocator: a network training step allocates and frees
/// hundreds of tensors of up to several MB, which glibc's malloc returns to the kernel and
/// faults back in (page zeroing and TLB shootdowns were a quarter of a SegNet step); mimalloc
/// keeps them. Measured with `iternet bench net` (README, "Training throughput").
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// mimalloc's `mi_option_purge_delay` (position 15 of `mi_option_e` in the bundled v3
/// `mimalloc.h`; libmimalloc-sys names only the stable options). Purging freed memory back to
/// the kernel after its default delay (1 s) re-faulted and re-zeroed the training step's tensors.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Keeps freed memory in the process (no purging), before the first large allocation.
fn configure_allocator() {
    // SAFETY: called once at the start of `main`, before any other thread exists
    // (mimalloc's option setters are not thread safe).
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
}

/// IterNet in Rust: joint depth + semantics from sparse photos of a room, fused into one
/// labelled 3D point cloud (Yang et al., IEEE TIP 2020).
///
/// Conventions: metres, OpenCV camera frame (x right, y down, z forward), depth PNGs in
/// millimetres (0 = invalid), NYU-40 label ids (0 = void), PLY clouds with x y z, red green
/// blue, label.
#[derive(Parser, Debug)]
#[command(name = "iternet", version, propagate_version = true)]
struct Cli {
    /// More log output (-v debug, -vv trace). RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// Only warnings and errors.
    #[arg(short, long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Render a small room, reconstruct it, evaluate it and write the 3D scene and a report
    /// (the README's main command).
    Demo(commands::demo::DemoArgs),
    /// Encode a depth map as an HHA image (disparity, height, angle to gravity).
    Hha(commands::hha::HhaArgs),
    /// Back-project an RGB-D frame (and labels) to a coloured, labelled PLY point cloud.
    Cloud(commands::cloud::CloudArgs),
    /// Evaluate depth, segmentation or reconstruction with the paper's metrics.
    #[command(subcommand)]
    Eval(commands::eval::EvalCommand),
    /// Generate a synthetic RGB-D + semantic dataset of procedural, path-traced rooms.
    Synth(commands::synth::SynthArgs),
    /// Contact sheet of a dataset scene: colour | depth | labels for every view.
    Show(commands::show::ShowArgs),
    /// Register and fuse the views of a scene (joint 7D global + per-label local alignment).
    Register(commands::register::RegisterArgs),
    /// Photos in, labelled 3D room out: IterNet per photo, registration, fusion, report.
    Reconstruct(commands::reconstruct::ReconstructArgs),
    /// Depth and labels per photo with the IterNet alternating inference.
    Predict(commands::predict::PredictArgs),
    /// Train the IterNet networks (the paper's sequential stages; checkpoints, --resume).
    Train(commands::train::TrainArgs),
    /// Micro-benchmarks of the pipeline stages.
    #[command(subcommand)]
    Bench(commands::bench::BenchCommand),
}

fn main() -> std::process::ExitCode {
    configure_allocator();
    let cli = Cli::parse();
    let default_level = match (cli.quiet, cli.verbose) {
        (true, _) => "warn",
        (false, 0) => "info",
        (false, 1) => "debug",
        _ => "trace",
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default_level)),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .init();
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Demo(args) => commands::demo::run(args),
        Command::Hha(args) => commands::hha::run(args),
        Command::Cloud(args) => commands::cloud::run(args),
        Command::Eval(cmd) => commands::eval::run(cmd),
        Command::Bench(cmd) => commands::bench::run(cmd),
        Command::Train(args) => commands::train::run(args),
        Command::Predict(args) => commands::predict::run(args),
        Command::Reconstruct(args) => commands::reconstruct::run(args),
        Command::Synth(args) => commands::synth::run(args),
        Command::Show(args) => commands::show::run(args),
        Command::Register(args) => commands::register::run(args),
    }
}

#[cfg(test)]
mod tests {
    /// `MI_OPTION_PURGE_DELAY` is the option that mimalloc's environment variable
    /// `MIMALLOC_PURGE_DELAY` sets: this test binary rerun with the variable set reads it back
    /// through the index.
    #[test]
    fn the_purge_delay_option_is_the_one_we_set() {
        let status = std::process::Command::new(std::env::current_exe().expect("test binary"))
            .args([
                "--ignored",
                "--exact",
                "tests::purge_delay_from_the_environment",
            ])
            .env("MIMALLOC_PURGE_DELAY", "-3")
            .status()
            .expect("rerun the test binary");
        assert!(status.success(), "option 15 is not MIMALLOC_PURGE_DELAY");
    }

    #[test]
    #[ignore = "run by the_purge_delay_option_is_the_one_we_set with MIMALLOC_PURGE_DELAY=-3"]
    fn purge_delay_from_the_environment() {
        // SAFETY: reading an option is a plain lookup.
        let value = unsafe { libmimalloc_sys::mi_option_get(super::MI_OPTION_PURGE_DELAY) };
        assert_eq!(value, -3);
    }
}
