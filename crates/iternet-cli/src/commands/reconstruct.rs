//! `iternet reconstruct`: photos in, labelled 3D room out (a thin layer over
//! [`iternet_recon::Reconstructor`]).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use iternet_recon::{
    ModelChoice, ReconEvent, ReconstructConfig, Reconstructor, ViewInput, WriteOptions,
};
use iternet_register::MethodSpec;

use super::netio;
use crate::progress;

/// `--no-stereo`, flattened into `reconstruct` and `demo`.
#[derive(Args, Debug, Clone, Copy)]
pub struct StereoArgs {
    /// Fuse each view's predicted depth as the feature placement corrected it, without the
    /// multi-view stereo refinement (by default the placed photos are matched densely — a
    /// plane sweep with the predicted depth as the prior — and the textured parts of every
    /// view take the stereo depth).
    #[arg(long)]
    no_stereo: bool,
}

impl StereoArgs {
    /// `ReconstructConfig::stereo`.
    pub fn enabled(self) -> bool {
        !self.no_stereo
    }
}

#[derive(Args, Debug)]
#[command(
    after_help = "Writes into --out (created atomically: complete or absent):
  scene.ply      fused cloud: x y z, red green blue, NYU-40 label, view (first camera's frame)
  classes/*.ply  one cloud per class (with --split-classes)
  poses.json     T_first_from_view per photo (null where it could not be registered)
  views/         per photo: the photo, depth (16-bit mm + colour) and labels (ids + colour) of
                 every iteration
  summary.json   timings per stage and view, points, registration quality, class histogram
  report.html    one self-contained page: photos, depth, labels, convergence, registration and
                 an interactive 3D viewer (orbit, zoom, photo/semantic colours, hide classes)

Intrinsics: --intrinsics, else --fov, else the photo's EXIF 35 mm focal length, else a 60°
horizontal field of view; the choice per photo is logged and in summary.json.

Example:
  iternet reconstruct room1.jpg room2.jpg room3.jpg --out my-room"
)]
pub struct ReconstructArgs {
    /// 1–N photos of one room (JPEG/PNG/PPM, any size; EXIF orientation honoured).
    #[arg(required = true)]
    images: Vec<PathBuf>,
    /// Output directory (must not exist unless --force).
    #[arg(long)]
    out: PathBuf,
    /// Replace an existing output directory written by iternet (one with a .iternet-output
    /// marker); any other directory is refused and left untouched.
    #[arg(long)]
    force: bool,
    /// Model file or training run directory (default: the bundled small model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// K: segmentation → depth rounds of the alternating inference (1–20).
    #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=20), default_value_t = 3)]
    iterations: usize,
    #[command(flatten)]
    averaging: super::netio::TestTimeArgs,
    #[command(flatten)]
    refinement: super::netio::RefinementArgs,
    #[command(flatten)]
    stereo: StereoArgs,
    /// Horizontal field of view of every photo, degrees (between 10 and 170).
    #[arg(long, conflicts_with = "intrinsics")]
    fov: Option<f64>,
    /// Intrinsics fx,fy,cx,cy in pixels (same for every photo).
    #[arg(long)]
    intrinsics: Option<String>,
    /// Registration method: iternet (image features place the views, each view's depth is
    /// corrected by a fitted scale and shift, the paper's 7D global + per-label local
    /// registration polishes under a guard), paper (the 7D registration on the clouds alone),
    /// global-only, no-semantic, icp, icp-plane, ransac.
    #[arg(long, default_value = "iternet")]
    method: String,
    /// Start each view from the previous one only (no FPFH + RANSAC initialisation).
    #[arg(long)]
    no_global_init: bool,
    /// Also write one PLY per class under classes/.
    #[arg(long)]
    split_classes: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

pub fn run(args: ReconstructArgs) -> Result<()> {
    super::set_threads(args.threads);
    // Refused before any work unless --out is absent, or --force and an output of this tool.
    iternet_core::outdir::check_replaceable(&args.out, args.force)?;
    let method = MethodSpec::parse(&args.method).with_context(|| {
        format!(
            "unknown --method {} (iternet, global-only, no-semantic, icp, icp-plane, ransac)",
            args.method
        )
    })?;
    // Read and check every photo before any work.
    let views = read_views(&args.images, args.intrinsics.as_deref(), args.fov)?;
    let config = ReconstructConfig {
        model: args
            .model
            .clone()
            .map_or(ModelChoice::Bundled, ModelChoice::File),
        iterations: args.iterations,
        mirror_average: args.averaging.mirror(),
        zoom_average: args.averaging.zoom(),
        refinement: args.refinement.refinement(),
        stereo: args.stereo.enabled(),
        method,
        global_init: !args.no_global_init,
        ..ReconstructConfig::default()
    };
    let reconstructor = Reconstructor::new(config).context("loading the model")?;
    let reconstruction = run_with_progress(&reconstructor, &views)?;
    for n in &reconstruction.notices {
        tracing::warn!("{n}");
    }
    let summary = reconstruction
        .write_with(
            &args.out,
            args.force,
            &WriteOptions {
                split_classes: args.split_classes,
                ..WriteOptions::default()
            },
        )
        .with_context(|| format!("writing {}", args.out.display()))?;
    print_summary(&summary, &args.out);
    Ok(())
}

/// Reads every photo and chooses its intrinsics (`--intrinsics`, else `--fov`, else EXIF,
/// else the default field of view; logged per photo).
pub fn read_views(
    images: &[PathBuf],
    intrinsics: Option<&str>,
    fov: Option<f64>,
) -> Result<Vec<ViewInput>> {
    let mut views = Vec::new();
    for path in images {
        let photo = netio::read_photo(path)?;
        let (k, source) = netio::choose_intrinsics(&photo, intrinsics, fov)
            .with_context(|| format!("intrinsics of {}", path.display()))?;
        tracing::info!(
            "{}: {}×{}, intrinsics from {}",
            path.display(),
            photo.rgb.width,
            photo.rgb.height,
            source.describe()
        );
        views.push(ViewInput {
            name: iternet_recon::photo_name(path),
            rgb: photo.rgb,
            intrinsics: k,
            intrinsics_source: source.describe().to_string(),
        });
    }
    Ok(views)
}

/// Runs the reconstructor with a progress bar naming the stage and the view.
pub fn run_with_progress(
    r: &Reconstructor,
    views: &[ViewInput],
) -> Result<iternet_recon::Reconstruction> {
    let pb = progress::bar(2 * views.len() as u64 + 1, "reconstruct");
    let result = r.run(views, &mut |e| match e {
        ReconEvent::Predict { index, count, name } => {
            pb.set_message(format!("IterNet {}/{count} {name}", index + 1));
            pb.set_position(2 * index as u64);
        }
        ReconEvent::Cloud { index, count, name } => {
            pb.set_message(format!("cloud {}/{count} {name}", index + 1));
            pb.set_position(2 * index as u64 + 1);
        }
        ReconEvent::Register { views } => {
            pb.set_message(format!("register {views} views"));
            pb.set_position(2 * views as u64);
        }
    });
    pb.finish_and_clear();
    Ok(result?)
}

pub fn print_summary(summary: &iternet_recon::summary::Summary, out: &std::path::Path) {
    let t = &summary.timings_s;
    println!(
        "{} points from {} photos; registered {}/{}; {:.1} s total ({:.1} s per view)",
        summary.points,
        summary.views.len(),
        summary.registered(),
        summary.views.len(),
        t.total,
        t.per_view_end_to_end
    );
    println!(
        "Outputs in {}: scene.ply, poses.json, summary.json, views/, report.html",
        out.display()
    );
}
