//! `iternet predict`: per-image depth and labels from the IterNet alternating inference.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use super::netio;
use crate::progress;

#[derive(Args, Debug)]
#[command(
    after_help = "Writes, per image STEM and iteration k (0 = RGB-only depth, 1..K after each
segmentation → depth round): STEM_depth_kK.png (16-bit millimetres), STEM_depth_kK_color.png,
STEM_labels_kK.png (NYU-40 ids) and STEM_labels_kK_color.png, plus predictions.json.

Example:
  iternet predict photo1.jpg photo2.jpg --out pred --iterations 3"
)]
pub struct PredictArgs {
    /// Photos (JPEG/PNG/PPM, any size; EXIF orientation honoured).
    #[arg(required_unless_present = "dataset")]
    images: Vec<PathBuf>,
    /// Instead of photos: every frame of a dataset split, with the dataset's intrinsics,
    /// written as OUT/<scene>/<view>.png (final depth, mm) and OUT/<scene>/<view>_labels.png —
    /// the layout `iternet eval registration --depth pred:OUT` reads.
    #[arg(long, conflicts_with = "images")]
    dataset: Option<PathBuf>,
    /// Split of --dataset (`all` for every scene).
    #[arg(long, default_value = "test")]
    split: String,
    /// Output directory (created; existing files of the same names are replaced).
    #[arg(long)]
    out: PathBuf,
    /// Model file or training run directory (default: the bundled small model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// K: segmentation → depth rounds after the initial depth (the paper: no gain after 3).
    #[arg(long, default_value_t = 3)]
    iterations: usize,
    #[command(flatten)]
    averaging: netio::TestTimeArgs,
    #[command(flatten)]
    refinement: netio::RefinementArgs,
    /// Intrinsics fx,fy,cx,cy in pixels of the photo (default: EXIF, else 60° FOV).
    #[arg(long, conflicts_with = "fov")]
    intrinsics: Option<String>,
    /// Horizontal field of view in degrees (between 10 and 170).
    #[arg(long)]
    fov: Option<f64>,
}

pub fn run(args: PredictArgs) -> Result<()> {
    let (model, model_name) = netio::load_model(args.model.as_deref())?;
    tracing::info!("model: {model_name}");
    if let Some(data) = &args.dataset {
        return predict_dataset(&model, data, &args);
    }
    // Read everything first: a bad file fails before any output is written.
    let photos = args
        .images
        .iter()
        .map(|p| netio::read_photo(p).map(|ph| (p.clone(), ph)))
        .collect::<Result<Vec<_>>>()?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let pb = progress::bar(photos.len() as u64, "predict");
    let mut summary = Vec::new();
    for (path, photo) in &photos {
        let (k, source) = netio::choose_intrinsics(photo, args.intrinsics.as_deref(), args.fov)?;
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "image".into());
        pb.set_message(stem.clone());
        let started = std::time::Instant::now();
        let iterations = model
            .infer(
                &photo.rgb,
                &k,
                netio::inference_options(args.iterations, args.averaging, args.refinement),
            )
            .with_context(|| format!("predicting {}", path.display()))?;
        let seconds = started.elapsed().as_secs_f64();
        iternet_recon::report::write_iterations(&args.out, &stem, &iterations)?;
        tracing::info!(
            "{}: {}×{}, intrinsics from {}, {:.2} s",
            path.display(),
            photo.rgb.width,
            photo.rgb.height,
            source.describe(),
            seconds
        );
        summary.push(serde_json::json!({
            "image": path, "stem": stem, "width": photo.rgb.width, "height": photo.rgb.height,
            "intrinsics": [k.fx, k.fy, k.cx, k.cy], "intrinsics_source": source, "seconds": seconds,
            "iterations": iterations.len() - 1,
        }));
        pb.inc(1);
    }
    pb.finish_and_clear();
    super::write_json(
        &args.out.join("predictions.json"),
        &serde_json::json!({ "model": model_name, "images": summary }),
    )?;
    tracing::info!("wrote {} in {}", photos.len(), args.out.display());
    Ok(())
}

fn predict_dataset(
    model: &iternet_net::IterNet,
    data: &std::path::Path,
    args: &PredictArgs,
) -> Result<()> {
    let ds = iternet_core::dataset::Dataset::open(data)?;
    let frames = ds.frames((args.split != "all").then_some(args.split.as_str()))?;
    anyhow::ensure!(
        !frames.is_empty(),
        "{}: split `{}` has no frames",
        data.display(),
        args.split
    );
    let pb = progress::bar(frames.len() as u64, "predict");
    for f in &frames {
        let frame = ds.load(f)?;
        let its = model.infer(
            &frame.rgb,
            &frame.camera.intrinsics,
            netio::inference_options(args.iterations, args.averaging, args.refinement),
        )?;
        let last = its.last().expect("iterations");
        let dir = args.out.join(&f.scene);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        iternet_core::io::write_depth_png(&dir.join(format!("{}.png", f.view)), &last.depth)?;
        if let Some(l) = &last.labels {
            iternet_core::io::write_labels_png(&dir.join(format!("{}_labels.png", f.view)), l)?;
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    tracing::info!(
        "wrote predictions of {} frames to {}",
        frames.len(),
        args.out.display()
    );
    Ok(())
}
