//! `iternet train`: the paper's sequential training stages with checkpoints and `--resume`.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result};
use clap::Args;
use iternet_net::Preset;
use iternet_net::train::{self, Stage, TrainData, TrainEvent, TrainOptions};

use crate::progress;

#[derive(Args, Debug)]
#[command(after_help = "Stages (DESIGN §5, run in this order by `all`):
  depth-rgb  DepthNet on RGB → depth (side outputs + CRF cascade supervised)
  depth-sem  the semantic branch and CRF5 on ground-truth labels → depth (cascade fixed)
  depth-ft   RGB + ground-truth labels → depth end to end (lr / 10)
  seg-rgb    SegNet's RGB branch (HHA input zero) → labels
  seg-hha    SegNet with HHA of the ground-truth depth → labels
  seg-ft     both SegNet branches end to end (lr / 10)

Every finished epoch is checkpointed atomically in OUT (state.json, checkpoint-NNNN.bpk,
optimizer-NNNN.bpk, model.bpk, metrics.json). Kill the run at any time and continue with
the same command plus --resume: it restarts the interrupted epoch from the last checkpoint.

Example (the bundled model, see README):
  iternet synth --out data/train128 --scenes 120 --views 5 --width 128 --height 96 --spp 16 --seed 1000
  iternet train --data data/train128 --out runs/small --preset small --seed 1")]
pub struct TrainArgs {
    /// Dataset directory (iternet-rgbd layout with train/val splits); repeat to train on the
    /// union of several datasets' splits (e.g. room-style and handheld renders).
    #[arg(long, required = true)]
    data: Vec<PathBuf>,
    /// Run directory (checkpoints, metrics.json, model.bpk).
    #[arg(long)]
    out: PathBuf,
    /// Architecture size: tiny, small, medium (small with a DepthNet twice as wide), small-hr
    /// (small with DepthNet at 192×256; `--init` a small model) or paper.
    #[arg(long, default_value = "small")]
    preset: String,
    /// Stage(s) to run: one name, a comma-separated list, or `all`.
    #[arg(long, default_value = "all")]
    stage: String,
    /// Epochs per stage (default: the preset's schedule).
    #[arg(long)]
    epochs: Option<usize>,
    /// Batch size (at least 2: batch normalisation needs two samples).
    #[arg(long, default_value_t = 8, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(2..=4096))]
    batch: usize,
    /// Base learning rate (fine-tuning stages use a tenth).
    #[arg(long, default_value_t = 0.01)]
    lr: f64,
    /// Multiply the learning rate by 0.9 every this many epochs (default 4; 20 for paper).
    #[arg(long)]
    decay_every: Option<usize>,
    /// Seed of initialisation, shuffling and augmentation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Start from the weights of this model file instead of a random initialisation, e.g. to
    /// run later stages on a model trained earlier. The file is of the same preset, or of one
    /// that the run's preset widens (a `small` model starts a `medium` run: its DepthNet is
    /// widened so that it computes the same depth, Net2Net).
    #[arg(long)]
    init: Option<PathBuf>,
    /// Depth loss: `paper` (L1 on every output), `sharp` (L1 + 4 × scale-invariant log +
    /// 2 × multi-scale gradient matching, the edge-aware losses of modern monocular depth), or
    /// weights such as `l1=1,silog=2,gradient=1,log=1` (`log`: mean absolute log error, which
    /// is about the relative error the depth tables report).
    #[arg(long, default_value = "paper")]
    depth_loss: String,
    /// Train on the clean renders only (no exposure, white balance, vignetting, blur, sensor
    /// noise or JPEG effects of real photos).
    #[arg(long)]
    no_camera_effects: bool,
    /// Fraction (0–1) of depth-sem / depth-ft samples whose semantic-branch input is the labels
    /// the model's own SegNet predicts in IterNet's first iteration, instead of the ground truth,
    /// so the branch learns to use the labels it gets at test time (0: ground truth only, the
    /// paper's schedule).
    #[arg(long, default_value_t = 0.0)]
    predicted_labels: f64,
    /// seg-ft trains SegNet half on the HHA of the model's own depth: the depth after this many
    /// seg → depth rounds of the alternating inference (0: the RGB-only depth SegNet sees in
    /// iteration 1; 3: the depth it sees in iteration 4), so that later iterations see what
    /// SegNet was trained on.
    #[arg(long, default_value_t = 0)]
    predicted_hha_iterations: usize,
    /// Learning-rate multiplier of the CRF blocks' weights (w_s, w_b; Caffe's lr_mult): one
    /// scalar each for the whole image, they barely move at the network's rate (1: as before).
    #[arg(long, default_value_t = 1.0)]
    crf_lr_mult: f64,
    /// Largest zoom of the training crops (1–2): each sample is cropped to 1/s of its size,
    /// s drawn from 1..MAX, and resized back, its focal length growing by s (1.25: as every
    /// run before the flag).
    #[arg(long, default_value_t = iternet_net::data::DEFAULT_MAX_ZOOM)]
    max_zoom: f64,
    /// Continue the run in --out from its last checkpoint (options come from its state.json).
    #[arg(long)]
    resume: bool,
    /// How the semantic branch's output meets the cascade's depth: `additive` (the paper's
    /// d + c, c in metres) or `multiplicative` (d · exp(c): the same label means the same
    /// relative change in any room). A starting model of the other kind has the branch's last
    /// layer zeroed, so train depth-sem after switching. Default: the starting model's.
    #[arg(long)]
    semantic_correction: Option<String>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

pub fn run(args: TrainArgs) -> Result<()> {
    super::set_threads(args.threads);
    let preset = Preset::parse(&args.preset)?;
    let mut options = TrainOptions::new(preset);
    options.stages = Stage::parse_list(&args.stage)?;
    options.epochs = args.epochs;
    options.batch = args.batch;
    options.lr = args.lr;
    if let Some(d) = args.decay_every {
        options.decay_every = d;
    }
    options.seed = args.seed;
    options.init = args.init.clone();
    options.camera_effects = !args.no_camera_effects;
    let zooms = iternet_net::data::MAX_ZOOM_RANGE;
    anyhow::ensure!(
        zooms.contains(&args.max_zoom),
        "--max-zoom must be within {}–{}, got {}",
        zooms.start(),
        zooms.end(),
        args.max_zoom
    );
    options.max_zoom = args.max_zoom;
    options.semantic_correction = args
        .semantic_correction
        .as_deref()
        .map(iternet_net::SemanticCorrection::parse)
        .transpose()
        .map_err(anyhow::Error::msg)?;
    anyhow::ensure!(
        (0.0..=1.0).contains(&args.predicted_labels),
        "--predicted-labels {} is not a fraction between 0 and 1",
        args.predicted_labels
    );
    options.predicted_labels = args.predicted_labels;
    anyhow::ensure!(
        args.predicted_hha_iterations <= 20,
        "--predicted-hha-iterations {} is more than 20 rounds",
        args.predicted_hha_iterations
    );
    options.predicted_hha_iterations = args.predicted_hha_iterations;
    anyhow::ensure!(
        args.crf_lr_mult.is_finite() && (0.0..=10_000.0).contains(&args.crf_lr_mult),
        "--crf-lr-mult {} is outside 0–10000",
        args.crf_lr_mult
    );
    options.crf_lr_mult = args.crf_lr_mult;
    options.depth_loss = train::DepthLoss::parse(&args.depth_loss)
        .map_err(|e| anyhow::anyhow!("--depth-loss: {e}"))?;
    let cancel = AtomicBool::new(false);
    let mut bar: Option<indicatif::ProgressBar> = None;
    let mut observer = |event: TrainEvent<'_>| match event {
        TrainEvent::Loaded { split, frames } => tracing::info!("loaded {frames} {split} frames"),
        TrainEvent::StageStart {
            stage,
            epoch,
            epochs,
            batches,
        } => {
            let pb = progress::bar(
                batches as u64,
                &format!("{} {epoch}/{epochs}", stage.name()),
            );
            bar = Some(pb);
        }
        TrainEvent::Batch {
            loss,
            images_per_second,
            batch,
            ..
        } => {
            if let Some(pb) = &bar {
                pb.set_position(batch as u64);
                pb.set_prefix(format!("loss {loss:.4} {images_per_second:.1} img/s"));
            }
        }
        TrainEvent::EpochEnd(record) => {
            if let Some(pb) = bar.take() {
                pb.finish_and_clear();
            }
            let val: Vec<String> = record
                .val
                .iter()
                .map(|(k, v)| format!("{k} {v:.4}"))
                .collect();
            tracing::info!(
                "{} epoch {}: loss {:.4}, {:.1} img/s, lr {:.2e}, val {}",
                record.stage.name(),
                record.epoch,
                record.train_loss,
                record.images_per_second,
                record.learning_rate,
                val.join(", ")
            );
        }
    };
    let state = train::train(
        &args.out,
        (!args.resume || !args.out.join("state.json").exists()).then_some(options),
        TrainData {
            datasets: args.data.iter().map(PathBuf::as_path).collect(),
        },
        args.resume,
        &cancel,
        &mut observer,
    )
    .with_context(|| format!("training into {}", args.out.display()))?;
    tracing::info!(
        "done: {} epochs; model in {}",
        state.history.len(),
        args.out.join("model.bpk").display()
    );
    Ok(())
}
