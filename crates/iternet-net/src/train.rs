//! Training: the paper's sequential stages (DESIGN §5 "Training"; Yang et al. 2020 §IV-A), SGD
//! with momentum 0.9 (dampening 0, as PyTorch/Caffe) and weight decay, step learning-rate
//! decay (×0.9), augmentation, validation after every epoch, and checkpoints that make a run
//! resumable after a kill without losing a finished epoch.
//!
//! Run directory layout:
//! * `state.json` — the options, every finished epoch's record and the current checkpoint
//!   names; written last (atomically) after each epoch, so it is the commit point;
//! * `checkpoint-NNNN.bpk` / `optimizer-NNNN.bpk` — weights and SGD momentum after epoch NNNN;
//! * `model.bpk` — the latest weights (what `predict` loads from a run directory);
//! * `metrics.json` — the per-epoch history (a copy of the records, for plotting).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use burn::module::Module;
use burn::optim::momentum::MomentumConfig;
use burn::optim::{GradientsParams, ModuleOptimizer, SgdConfig, decay::WeightDecayConfig};
use burn::tensor::{Device, Int, Tensor};
use iternet_core::labels::ClassSet;
use iternet_core::{DepthMap, RgbImage};
use iternet_eval::depth::{Crop, DepthEvaluator};
use iternet_eval::seg::SegEvaluator;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::NetError;
use crate::camera::CanonicalCamera;
use crate::data::{Sample, augment, load_split, shuffled};
use crate::fused::upsampled_cross_entropy;
pub use crate::loss::{DepthLoss, masked_l1, seg_loss};
use crate::model::IterNet;
use crate::preset::Preset;
use crate::tensors;

/// File-format tag of `state.json`.
pub const RUN_FORMAT: &str = "iternet-run-1";

/// Which sub-network a stage trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Network {
    Depth,
    Seg,
}

/// One of the paper's sequential training stages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Stage {
    /// DepthNet on RGB → depth: side outputs and CRF cascade, all supervised.
    DepthRgb,
    /// The semantic branch on ground-truth labels: its correction of the (fixed) RGB cascade
    /// and CRF5, which fuses the corrected depth with the cascade's.
    DepthSem,
    /// RGB + ground-truth labels → depth end to end (CRF5), at a 10× lower rate.
    DepthFt,
    /// SegNet's RGB branch (HHA input zero) → labels.
    SegRgb,
    /// SegNet's depth branch alone (RGB branch off) on HHA of the ground-truth depth → labels.
    SegHha,
    /// Both SegNet branches end to end at a 10× lower rate; half the samples get the HHA of
    /// the current DepthNet's prediction instead of the ground truth's (what SegNet sees at
    /// test time), and 20 % get no HHA (so the F-D ablation is in distribution).
    SegFt,
}

impl Stage {
    pub const ALL: [Stage; 6] = [
        Stage::DepthRgb,
        Stage::DepthSem,
        Stage::DepthFt,
        Stage::SegRgb,
        Stage::SegHha,
        Stage::SegFt,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stage::DepthRgb => "depth-rgb",
            Stage::DepthSem => "depth-sem",
            Stage::DepthFt => "depth-ft",
            Stage::SegRgb => "seg-rgb",
            Stage::SegHha => "seg-hha",
            Stage::SegFt => "seg-ft",
        }
    }

    /// A stage name or `all` (the six stages in order).
    pub fn parse_list(text: &str) -> Result<Vec<Stage>, NetError> {
        if text == "all" {
            return Ok(Stage::ALL.to_vec());
        }
        text.split(',')
            .map(|t| {
                Stage::ALL.into_iter().find(|s| s.name() == t.trim()).ok_or_else(|| {
                    NetError::Config(format!(
                        "unknown stage `{t}` (depth-rgb, depth-sem, depth-ft, seg-rgb, seg-hha, seg-ft, all)"
                    ))
                })
            })
            .collect()
    }

    pub fn network(self) -> Network {
        match self {
            Stage::DepthRgb | Stage::DepthSem | Stage::DepthFt => Network::Depth,
            _ => Network::Seg,
        }
    }

    fn is_fine_tuning(self) -> bool {
        matches!(self, Stage::DepthFt | Stage::SegFt)
    }

    /// Paper weight decay: 5e-4 for depth, 5e-3 for segmentation.
    fn weight_decay(self) -> f64 {
        match self.network() {
            Network::Depth => 5e-4,
            Network::Seg => 5e-3,
        }
    }

    /// Default epochs of this stage for a preset.
    pub fn default_epochs(self, preset: Preset) -> usize {
        match preset {
            Preset::Tiny => 2,
            Preset::Small | Preset::Medium | Preset::SmallHr => match self {
                Stage::DepthRgb => 14,
                Stage::DepthSem => 3,
                Stage::DepthFt => 4,
                Stage::SegRgb => 10,
                Stage::SegHha => 6,
                Stage::SegFt => 10,
            },
            Preset::Paper => match self {
                Stage::DepthRgb | Stage::SegRgb => 100,
                _ => 30,
            },
        }
    }
}

/// Everything that defines a training run (stored in `state.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    pub preset: Preset,
    pub stages: Vec<Stage>,
    /// Epochs per stage (overrides the preset's defaults).
    pub epochs: Option<usize>,
    /// Batch size (default 8).
    pub batch: usize,
    /// Base learning rate (fine-tuning stages use a tenth of it).
    pub lr: f64,
    /// Multiply the rate by 0.9 every this many epochs of a stage.
    pub decay_every: usize,
    pub seed: u64,
    pub train_split: String,
    pub val_split: String,
    /// Use only the first N training frames (over-fitting checks).
    pub max_train_frames: Option<usize>,
    /// Start from these weights (a model file of the same preset) instead of a random
    /// initialisation.
    #[serde(default)]
    pub init: Option<PathBuf>,
    /// Weights of the depth loss terms (runs written before it existed used the paper's L1).
    #[serde(default)]
    pub depth_loss: DepthLoss,
    /// Apply the camera effects of real photos to training images (runs written before it
    /// existed had none).
    #[serde(default)]
    pub camera_effects: bool,
    /// Fraction of depth-sem / depth-ft training samples whose semantic-branch input is the
    /// labels the model's own SegNet predicts (IterNet's first iteration) instead of the
    /// ground truth (runs written before it existed used the ground truth only: 0).
    #[serde(default)]
    pub predicted_labels: f64,
    /// seg-ft's predicted HHA comes from the depth after this many seg → depth rounds of the
    /// alternating inference (0: DepthNet's RGB-only depth, what SegNet sees in iteration 1;
    /// K: what it sees in iteration K + 1). Runs written before it existed used 0.
    #[serde(default)]
    pub predicted_hha_iterations: usize,
    /// Learning-rate multiplier of the CRF blocks' two weights (w_s, w_b; Caffe's `lr_mult`).
    /// Each is one scalar shared by every pixel, so its mean-loss gradient is tiny and at the
    /// network's rate it stays where DESIGN §5 initialises it (3, 5): measured on the bundled
    /// round 9, CRF5 had moved to 2.98 / 4.88 after all of its training. Runs written before it
    /// existed used 1.
    #[serde(default = "one")]
    pub crf_lr_mult: f64,
    /// How the semantic branch's output meets the cascade's depth in the trained model; a
    /// starting model of the other mode has its branch's last layer zeroed
    /// ([`crate::depth::DepthNet::set_correction`]). None: the starting model's (runs written
    /// before it existed).
    #[serde(default)]
    pub semantic_correction: Option<crate::depth::SemanticCorrection>,
    /// The largest zoom of the augmentation's crops (1–2; the crop's focal length grows with
    /// it, so the canonical-camera target shrinks by it: the wider the range, the more the
    /// network must read scale from the image rather than assume it). Runs written before it
    /// existed used [`crate::data::DEFAULT_MAX_ZOOM`].
    #[serde(default = "default_max_zoom")]
    pub max_zoom: f64,
}

fn one() -> f64 {
    1.0
}

fn default_max_zoom() -> f64 {
    crate::data::DEFAULT_MAX_ZOOM
}

impl TrainOptions {
    pub fn new(preset: Preset) -> Self {
        TrainOptions {
            preset,
            stages: Stage::ALL.to_vec(),
            epochs: None,
            batch: 8,
            lr: 0.01,
            decay_every: if preset == Preset::Paper { 20 } else { 4 },
            seed: 0,
            train_split: "train".into(),
            val_split: "val".into(),
            max_train_frames: None,
            init: None,
            depth_loss: DepthLoss::default(),
            camera_effects: true,
            predicted_labels: 0.0,
            predicted_hha_iterations: 0,
            crf_lr_mult: 1.0,
            semantic_correction: None,
            max_zoom: crate::data::DEFAULT_MAX_ZOOM,
        }
    }

    pub fn epochs_of(&self, stage: Stage) -> usize {
        self.epochs
            .unwrap_or_else(|| stage.default_epochs(self.preset))
    }

    fn learning_rate(&self, stage: Stage, epoch: usize) -> f64 {
        let base = if stage.is_fine_tuning() {
            self.lr * 0.1
        } else {
            self.lr
        };
        base * 0.9f64.powi((epoch / self.decay_every.max(1)) as i32)
    }
}

/// One finished epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    pub stage: Stage,
    /// 1-based epoch within the stage.
    pub epoch: usize,
    pub learning_rate: f64,
    pub train_loss: f64,
    pub images_per_second: f64,
    pub seconds: f64,
    /// Validation metrics: `depth_rel`, `depth_rms` (depth stages) or `miou`, `pixel_acc`.
    pub val: BTreeMap<String, f64>,
}

/// The persistent state of a run directory.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunState {
    pub format: String,
    pub options: TrainOptions,
    pub history: Vec<EpochRecord>,
    /// Weights after the last finished epoch.
    pub checkpoint: Option<String>,
    /// SGD state after the last finished epoch, and the stage it belongs to.
    pub optimizer: Option<String>,
    pub optimizer_stage: Option<Stage>,
}

impl RunState {
    pub fn read(run: &Path) -> Result<Self, NetError> {
        let path = run.join("state.json");
        let text = std::fs::read_to_string(&path).map_err(|e| NetError::Io {
            path: path.clone(),
            cause: e.to_string(),
        })?;
        let state: RunState = serde_json::from_str(&text).map_err(|e| NetError::Io {
            path: path.clone(),
            cause: format!("corrupt run state: {e}"),
        })?;
        if state.format != RUN_FORMAT {
            return Err(NetError::Io {
                path,
                cause: format!("run format `{}`, expected `{RUN_FORMAT}`", state.format),
            });
        }
        Ok(state)
    }

    fn epochs_done(&self, stage: Stage) -> usize {
        self.history.iter().filter(|r| r.stage == stage).count()
    }

    /// The next stage with epochs left, and how many of its epochs are done.
    pub fn next(&self) -> Option<(Stage, usize)> {
        self.options
            .stages
            .iter()
            .map(|&s| (s, self.epochs_done(s)))
            .find(|&(s, done)| done < self.options.epochs_of(s))
    }
}

/// Progress reports of [`train`].
#[derive(Debug, Clone)]
pub enum TrainEvent<'a> {
    Loaded {
        split: &'a str,
        frames: usize,
    },
    StageStart {
        stage: Stage,
        epoch: usize,
        epochs: usize,
        batches: usize,
    },
    Batch {
        stage: Stage,
        epoch: usize,
        batch: usize,
        loss: f64,
        images_per_second: f64,
    },
    EpochEnd(&'a EpochRecord),
}

/// Where a run's data comes from: one or more datasets whose train (and val) splits are
/// concatenated, e.g. the paper-style rooms and handheld photos of other rooms.
pub struct TrainData<'a> {
    pub datasets: Vec<&'a Path>,
}

impl<'a> TrainData<'a> {
    pub fn one(dataset: &'a Path) -> Self {
        TrainData {
            datasets: vec![dataset],
        }
    }

    /// Every dataset's frames of `split`, in the order the datasets were given.
    fn load(&self, split: &str, size: [usize; 2], hha: bool) -> Result<Vec<Sample>, NetError> {
        let mut all = Vec::new();
        for d in &self.datasets {
            all.extend(load_split(d, split, size, hha)?);
        }
        Ok(all)
    }
}

fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> Result<(), NetError> {
    iternet_core::atomic::write_json_atomic(path, value).map_err(|e| NetError::Io {
        path: path.to_path_buf(),
        cause: e.to_string(),
    })
}

fn sgd(stage: Stage) -> ModuleOptimizer {
    SgdConfig::new()
        .with_momentum(Some(MomentumConfig {
            momentum: 0.9,
            dampening: 0.0,
            nesterov: false,
        }))
        .with_weight_decay(Some(WeightDecayConfig {
            penalty: stage.weight_decay() as f32,
        }))
        .init()
}

/// Multiplies the gradients of every CRF block's weights by `factor`: with momentum SGD, the
/// same as a `factor` times higher learning rate for them (`TrainOptions::crf_lr_mult`).
fn scale_crf_gradients(model: &IterNet, grads: &mut GradientsParams, factor: f64) {
    let blocks = model
        .depth
        .cascade
        .iter()
        .chain([&model.depth.semantic_crf]);
    for block in blocks {
        for id in [block.w_spatial.id, block.w_bilateral.id] {
            if let Some(g) = grads.remove::<1>(id) {
                grads.register(id, g.mul_scalar(factor));
            }
        }
    }
}

/// Batch tensors of one stage.
struct Batch {
    rgb: Tensor<4>,
    colour: Tensor<4>,
    depth: Tensor<4>,
    mask: Tensor<4>,
    labels: Tensor<3, Int>,
    hha: Tensor<4>,
}

/// `f / f_c` of a depth-stage sample ([`crate::camera`]): the sample is at DepthNet's input
/// size, with its intrinsics at that size.
fn sample_factor(s: &Sample, canonical: &CanonicalCamera) -> f32 {
    let (w, h) = s.depth.size();
    canonical.metric_factor(&s.intrinsics, [h, w])
}

/// One batch of `stage`. `dropout_seed` is set for training batches: it draws which samples get
/// predicted rather than ground-truth inputs (seg-ft: HHA, and no HHA at all for 20 %; depth-sem
/// and depth-ft: labels, for a fraction `predicted_labels` of the samples).
fn make_batch(
    samples: &[Sample],
    stage: Stage,
    canonical: &CanonicalCamera,
    dropout_seed: Option<u64>,
    predicted_labels: f64,
    device: &Device,
) -> Batch {
    let rgb: Vec<_> = samples.iter().map(|s| &s.rgb).collect();
    // Depth stages learn canonical-camera depth: metric depth over each sample's `f / f_c`.
    // (Segmentation stages never read the depth target.)
    let canonical_depth: Vec<iternet_core::DepthMap>;
    let depth: Vec<_> = if stage.network() == Network::Depth {
        canonical_depth = samples
            .iter()
            .map(|s| {
                let inv = 1.0 / sample_factor(s, canonical);
                s.depth.map(|&d| d * inv)
            })
            .collect();
        canonical_depth.iter().collect()
    } else {
        samples.iter().map(|s| &s.depth).collect()
    };
    let labels: Vec<_> = match (stage, dropout_seed) {
        (Stage::DepthSem | Stage::DepthFt, Some(seed)) if predicted_labels > 0.0 => {
            let mut rng = iternet_geometry::SplitMix64::new(seed ^ 0x5e3a_1abe_15ed_0001);
            samples
                .iter()
                .map(|s| match &s.labels_predicted {
                    Some(p) if rng.unit() < predicted_labels => p,
                    _ => &s.labels,
                })
                .collect()
        }
        _ => samples.iter().map(|s| &s.labels).collect(),
    };
    let (depth, mask) = tensors::depth_target(&depth, device);
    let [b, _, h, w] = depth.dims();
    let hha = match stage {
        Stage::SegHha | Stage::SegFt => {
            let mut rng = dropout_seed.map(iternet_geometry::SplitMix64::new);
            let mut keep = Vec::with_capacity(b);
            let imgs: Vec<_> = samples
                .iter()
                .map(|s| {
                    let gt = s.hha.as_ref().expect("HHA loaded");
                    match (stage, rng.as_mut()) {
                        (Stage::SegFt, Some(rng)) => {
                            keep.push(if rng.unit() < 0.2 { 0.0 } else { 1.0 });
                            match &s.hha_predicted {
                                Some(pred) if rng.unit() < 0.5 => pred,
                                _ => gt,
                            }
                        }
                        _ => {
                            keep.push(1.0);
                            gt
                        }
                    }
                })
                .collect();
            tensors::hha_input(&imgs, device)
                * Tensor::<4>::from_data(burn::tensor::TensorData::new(keep, [b, 1, 1, 1]), device)
        }
        _ => Tensor::zeros([b, 3, h, w], device),
    };
    Batch {
        rgb: tensors::normalise_rgb(&rgb, device),
        colour: tensors::colour_guidance(&rgb, device),
        depth,
        mask,
        labels: tensors::label_ids(&labels, device),
        hha,
    }
}

/// The loss a stage minimises.
fn stage_loss(model: &IterNet, stage: Stage, loss: &DepthLoss, batch: Batch) -> Tensor<1> {
    let Batch {
        rgb,
        colour,
        depth,
        mask,
        labels,
        hha,
    } = batch;
    match stage {
        Stage::DepthRgb => {
            let out = model.depth.forward(rgb, colour, None);
            let sides = out.sides.len() as f32;
            let mut total = loss.of(out.cascade, depth.clone(), mask.clone());
            for side in out.sides {
                total = total + loss.of(side, depth.clone(), mask.clone()).div_scalar(sides);
            }
            total
        }
        Stage::DepthSem => {
            // The branch learns its correction on top of the (fixed) RGB cascade, which runs
            // without autodiff — in inference mode (batch norm on its running statistics), as
            // it runs at test time, and because a detached autodiff graph that backward never
            // reaches is never freed (tracel-ai/burn#4970: it grew to 24 GB in two epochs).
            let cascade = model
                .depth
                .valid()
                .forward(rgb.inner(), colour.inner(), None)
                .cascade
                .autodiff();
            // Both what the branch observes and what CRF5 makes of it are supervised: CRF5 is
            // trained here on the labels the branch is given (with `predicted_labels`, those of
            // SegNet), so it learns how far to trust label boundaries it will see at test time.
            // (Before round 10 only the observation was, and CRF5 learnt its weights in depth-ft,
            // from labels that were ground truth half the time: on rooms the model never saw
            // it made the depth worse than the observation it smooths.)
            let (observation, refined) = model.depth.refine_with_labels(cascade, labels);
            loss.of(observation, depth.clone(), mask.clone()) + loss.of(refined, depth, mask)
        }
        Stage::DepthFt => {
            // The cascade stays supervised so that the semantic-branch-off model (F-S) remains
            // a valid estimator; the final CRF5 output is what the stage fine-tunes.
            let out = model.depth.forward(rgb, colour, Some(labels));
            loss.of(out.depth, depth.clone(), mask.clone()) + loss.of(out.cascade, depth, mask)
        }
        Stage::SegHha => upsampled_cross_entropy(model.seg.coarse_scores(None, hha), labels),
        Stage::SegRgb | Stage::SegFt => {
            upsampled_cross_entropy(model.seg.coarse_scores(Some(rgb), hha), labels)
        }
    }
}

/// Validation metrics of `stage` on `samples` with the inference model.
pub fn validate(
    model: &IterNet,
    stage: Stage,
    samples: &[Sample],
    device: &Device,
) -> Result<BTreeMap<String, f64>, NetError> {
    let mut out = BTreeMap::new();
    match stage.network() {
        Network::Depth => {
            let mut eval = DepthEvaluator::new(Crop::None);
            for chunk in samples.chunks(8) {
                let batch = make_batch(chunk, stage, &model.canonical, None, 0.0, device);
                let pred = match stage {
                    Stage::DepthRgb => model.depth.forward(batch.rgb, batch.colour, None).depth,
                    _ => {
                        model
                            .depth
                            .forward(batch.rgb, batch.colour, Some(batch.labels))
                            .depth
                    }
                };
                for (p, s) in tensors::to_depth_maps(pred).iter().zip(chunk) {
                    let factor = sample_factor(s, &model.canonical);
                    eval.add(&p.map(|&d| d * factor), &s.depth)
                        .map_err(|e| NetError::Input(e.to_string()))?;
                }
            }
            let m = eval.finish().map_err(|e| NetError::Input(e.to_string()))?;
            out.insert("depth_rel".into(), m.rel);
            out.insert("depth_rms".into(), m.rms);
        }
        Network::Seg => {
            let mut eval = SegEvaluator::new(ClassSet::Nyu40);
            for chunk in samples.chunks(8) {
                let batch = make_batch(chunk, stage, &model.canonical, None, 0.0, device);
                let rgb = (stage != Stage::SegHha).then_some(batch.rgb);
                let scores = model.seg.forward_branches(rgb, batch.hha);
                for (p, s) in tensors::to_label_maps(scores).iter().zip(chunk) {
                    eval.add(p, &s.labels)
                        .map_err(|e| NetError::Input(e.to_string()))?;
                }
            }
            let m = eval.finish().map_err(|e| NetError::Input(e.to_string()))?;
            out.insert("miou".into(), m.miou);
            out.insert("pixel_acc".into(), m.pixel_acc);
        }
    }
    Ok(out)
}

/// The metric depth `model`'s DepthNet (semantic branch off, as in IterNet's first iteration)
/// predicts for each sample, at DepthNet's input size.
fn first_iteration_depth(model: &IterNet, chunk: &[Sample], device: &Device) -> Vec<DepthMap> {
    let [dh, dw] = model.config.depth_size;
    let rgb: Vec<_> = chunk.iter().map(|s| s.rgb.resized(dw, dh)).collect();
    let refs: Vec<_> = rgb.iter().collect();
    let out = model.depth.forward(
        tensors::normalise_rgb(&refs, device),
        tensors::colour_guidance(&refs, device),
        None,
    );
    tensors::to_depth_maps(out.depth)
        .into_iter()
        .zip(chunk)
        .map(|(d, s)| {
            let factor = model.metric_factor(&s.intrinsics);
            d.map(|&x| x * factor)
        })
        .collect()
}

/// HHA of each depth map at `[h, w]`, with the sample's intrinsics scaled to that size.
fn hha_at(
    chunk: &[Sample],
    depths: &[DepthMap],
    [h, w]: [usize; 2],
) -> Result<Vec<RgbImage>, NetError> {
    chunk
        .par_iter()
        .zip(depths.par_iter())
        .map(|(s, d)| crate::model::hha_of(&d.resize_nearest(w, h), &s.intrinsics.scaled_to(w, h)))
        .collect()
}

/// Fills `hha_predicted` of every sample with the HHA of what `model`'s DepthNet (semantic
/// branch off, as in the first IterNet iteration) predicts for it.
fn add_predicted_hha(
    model: &IterNet,
    samples: &mut [Sample],
    iterations: usize,
) -> Result<(), NetError> {
    let device = crate::cpu_device();
    for chunk in samples.chunks_mut(8) {
        let depths = if iterations == 0 {
            first_iteration_depth(model, chunk, &device)
        } else {
            // The depth after `iterations` seg → depth rounds, as `IterNet::infer` gives it.
            chunk
                .iter()
                .map(|s| {
                    let options = crate::model::InferenceOptions {
                        iterations,
                        ..Default::default()
                    };
                    let mut out = model.infer(&s.rgb, &s.intrinsics, options)?;
                    Ok(out.pop().expect("iterations 0..=K").depth)
                })
                .collect::<Result<Vec<_>, NetError>>()?
        };
        let (w, h) = chunk[0].rgb.size();
        let hhas = hha_at(chunk, &depths, [h, w])?;
        for (s, hha) in chunk.iter_mut().zip(hhas) {
            s.hha_predicted = Some(hha);
        }
    }
    Ok(())
}

/// Fills `labels_predicted` of every sample with the labels of IterNet's first iteration:
/// `model`'s SegNet on the RGB and the HHA of its DepthNet's depth, as [`IterNet::infer`]
/// computes them.
fn add_predicted_labels(model: &IterNet, samples: &mut [Sample]) -> Result<(), NetError> {
    let device = crate::cpu_device();
    let [sh, sw] = model.config.seg_size;
    for chunk in samples.chunks_mut(8) {
        let depths = first_iteration_depth(model, chunk, &device);
        // As `IterNet::infer`: HHA of the depth resized to SegNet's input size.
        let hhas = hha_at(chunk, &depths, model.config.seg_size)?;
        let rgb: Vec<_> = chunk.iter().map(|s| s.rgb.resized(sw, sh)).collect();
        let scores = model.seg.forward(
            tensors::normalise_rgb(&rgb.iter().collect::<Vec<_>>(), &device),
            tensors::hha_input(&hhas.iter().collect::<Vec<_>>(), &device),
        );
        for (s, labels) in chunk.iter_mut().zip(tensors::to_label_maps(scores)) {
            let (w, h) = s.rgb.size();
            s.labels_predicted = Some(labels.resize_nearest(w, h));
        }
    }
    let mut eval = SegEvaluator::new(ClassSet::Nyu40);
    for s in samples.iter() {
        let predicted = s.labels_predicted.as_ref().expect("filled above");
        eval.add(predicted, &s.labels)
            .map_err(|e| NetError::Input(e.to_string()))?;
    }
    let m = eval.finish().map_err(|e| NetError::Input(e.to_string()))?;
    tracing::info!(
        "labels of the first iteration predicted for {} training frames: pixel accuracy {:.2} %, \
         mIoU {:.2} %",
        samples.len(),
        m.pixel_acc,
        m.miou
    );
    Ok(())
}

/// Starts (`resume = false`, `run` must not hold a run) or resumes a training run and trains
/// until every stage is done or `cancel` is set (then returns [`NetError::Interrupted`] with
/// every finished epoch saved).
/// The smallest batch [`train`] accepts (batch normalisation needs two samples).
pub const MIN_BATCH: usize = 2;

pub fn train(
    run: &Path,
    options: Option<TrainOptions>,
    data: TrainData<'_>,
    resume: bool,
    cancel: &AtomicBool,
    observer: &mut dyn FnMut(TrainEvent<'_>),
) -> Result<RunState, NetError> {
    let io = |path: &Path, e: std::io::Error| NetError::Io {
        path: path.to_path_buf(),
        cause: e.to_string(),
    };
    if let Some(o) = &options
        && o.batch < MIN_BATCH
    {
        return Err(NetError::Input(format!(
            "batch size {}: must be at least {MIN_BATCH} (batch normalisation needs two samples)",
            o.batch
        )));
    }
    if let Some(o) = &options
        && !crate::data::MAX_ZOOM_RANGE.contains(&o.max_zoom)
    {
        let r = crate::data::MAX_ZOOM_RANGE;
        return Err(NetError::Input(format!(
            "max zoom {}: must be within {}–{} (crops of 1/zoom of the image)",
            o.max_zoom,
            r.start(),
            r.end()
        )));
    }
    if data.datasets.is_empty() {
        return Err(NetError::Config("no training dataset given".into()));
    }
    let state_path = run.join("state.json");
    let mut state = if state_path.exists() {
        if !resume {
            return Err(NetError::Io {
                path: run.to_path_buf(),
                cause: "already holds a training run; pass --resume to continue it or choose another --out".into(),
            });
        }
        let state = RunState::read(run)?;
        if let Some(o) = &options
            && o.preset != state.options.preset
        {
            return Err(NetError::Config(format!(
                "{} was started with preset `{}`, not `{}`",
                run.display(),
                state.options.preset.name(),
                o.preset.name()
            )));
        }
        state
    } else {
        let options = options.ok_or_else(|| NetError::Io {
            path: state_path.clone(),
            cause: "no run to resume here".into(),
        })?;
        std::fs::create_dir_all(run).map_err(|e| io(run, e))?;
        RunState {
            format: RUN_FORMAT.into(),
            options,
            history: Vec::new(),
            checkpoint: None,
            optimizer: None,
            optimizer_stage: None,
        }
    };
    let options = state.options.clone();
    let config = options.preset.config();
    let device = crate::cpu_device().autodiff();
    let mut model = match &state.checkpoint {
        Some(name) => IterNet::load(&run.join(name), &device)?,
        None => match &options.init {
            Some(path) => IterNet::load_initial(path, &config, options.seed, &device)?,
            None => IterNet::new_seeded(&config, &device, options.seed),
        },
    };
    if let Some(correction) = options.semantic_correction
        && model.depth.correction != correction
    {
        tracing::info!(
            "semantic correction {} → {}: the branch's last layer starts from zero",
            model.depth.correction.name(),
            correction.name()
        );
        model.depth.set_correction(correction);
    }

    let mut loaded: Option<(Network, Vec<Sample>, Vec<Sample>)> = None;
    while let Some((stage, done)) = state.next() {
        if loaded.as_ref().map(|l| l.0) != Some(stage.network()) {
            let (size, hha) = match stage.network() {
                Network::Depth => (config.depth_size, false),
                Network::Seg => (config.seg_size, true),
            };
            let mut train = data.load(&options.train_split, size, hha)?;
            if let Some(n) = options.max_train_frames {
                train.truncate(n);
            }
            observer(TrainEvent::Loaded {
                split: &options.train_split,
                frames: train.len(),
            });
            let val = data.load(&options.val_split, size, hha)?;
            observer(TrainEvent::Loaded {
                split: &options.val_split,
                frames: val.len(),
            });
            loaded = Some((stage.network(), train, val));
        }
        if stage == Stage::SegFt
            && let Some((_, train, _)) = loaded.as_mut()
            && train.iter().any(|s| s.hha_predicted.is_none())
        {
            add_predicted_hha(&model.valid(), train, options.predicted_hha_iterations)?;
        }
        if matches!(stage, Stage::DepthSem | Stage::DepthFt)
            && options.predicted_labels > 0.0
            && let Some((_, train, _)) = loaded.as_mut()
            && train.iter().any(|s| s.labels_predicted.is_none())
        {
            add_predicted_labels(&model.valid(), train)?;
        }
        let (_, train_set, val_set) = loaded.as_ref().expect("loaded above");
        let mut optim = sgd(stage);
        if state.optimizer_stage == Some(stage)
            && let Some(name) = &state.optimizer
        {
            let path = run.join(name);
            optim = optim.load(&path).map_err(|e| NetError::Io {
                path: path.clone(),
                cause: e.to_string(),
            })?;
        }
        let epochs = options.epochs_of(stage);
        let batch = options.batch.min(train_set.len().max(MIN_BATCH));
        if batch < options.batch {
            tracing::warn!(
                "{} training frames: batches of {batch} instead of {}",
                train_set.len(),
                options.batch
            );
        }
        let batches = train_set.len() / batch;
        if batches == 0 {
            return Err(NetError::Data {
                path: data
                    .datasets
                    .first()
                    .map(|p| p.to_path_buf())
                    .unwrap_or_default(),
                cause: format!(
                    "{} training frames are fewer than one batch of {batch}",
                    train_set.len()
                ),
            });
        }
        for epoch in done..epochs {
            observer(TrainEvent::StageStart {
                stage,
                epoch: epoch + 1,
                epochs,
                batches,
            });
            let lr = options.learning_rate(stage, epoch);
            let stage_seed = options.seed ^ ((stage as u64 + 1) << 40) ^ ((epoch as u64 + 1) << 20);
            let order = shuffled(train_set.len(), stage_seed);
            let started = Instant::now();
            let mut loss_sum = 0.0;
            for (bi, chunk) in order.chunks_exact(batch).enumerate() {
                let samples: Vec<Sample> = chunk
                    .par_iter()
                    .map(|&i| {
                        augment(
                            &train_set[i],
                            stage_seed.wrapping_add(i as u64 * 7919),
                            options.camera_effects,
                            options.max_zoom as f32,
                        )
                    })
                    .collect();
                let b = make_batch(
                    &samples,
                    stage,
                    &model.canonical,
                    Some(stage_seed.wrapping_add(bi as u64)),
                    options.predicted_labels,
                    &device,
                );
                let loss = stage_loss(&model, stage, &options.depth_loss, b);
                let value = loss.clone().into_scalar::<f32>() as f64;
                if !value.is_finite() {
                    return Err(NetError::Config(format!(
                        "loss became {value} in stage {} epoch {} batch {}: lower --lr",
                        stage.name(),
                        epoch + 1,
                        bi + 1
                    )));
                }
                let mut grads = GradientsParams::from_grads(loss.backward(), &model);
                if options.crf_lr_mult != 1.0 {
                    scale_crf_gradients(&model, &mut grads, options.crf_lr_mult);
                }
                model = optim.step(lr, model, grads);
                loss_sum += value;
                let seen = (bi + 1) * batch;
                observer(TrainEvent::Batch {
                    stage,
                    epoch: epoch + 1,
                    batch: bi + 1,
                    loss: value,
                    images_per_second: seen as f64 / started.elapsed().as_secs_f64().max(1e-9),
                });
                if cancel.load(Ordering::Relaxed) {
                    return Err(NetError::Interrupted);
                }
            }
            let seconds = started.elapsed().as_secs_f64();
            let val = validate(&model.valid(), stage, val_set, &crate::cpu_device())?;
            let record = EpochRecord {
                stage,
                epoch: epoch + 1,
                learning_rate: lr,
                train_loss: loss_sum / batches as f64,
                images_per_second: (batches * batch) as f64 / seconds.max(1e-9),
                seconds,
                val,
            };
            // Commit: weights and optimizer first, then the state that names them.
            let n = state.history.len() + 1;
            let ckpt = format!("checkpoint-{n:04}.bpk");
            let opt_name = format!("optimizer-{n:04}.bpk");
            model.save(&run.join(&ckpt))?;
            let opt_tmp = run.join(format!("{opt_name}.tmp"));
            optim.save(&opt_tmp).map_err(|e| NetError::Io {
                path: opt_tmp.clone(),
                cause: e.to_string(),
            })?;
            let opt_final = run.join(&opt_name);
            std::fs::rename(&opt_tmp, &opt_final).map_err(|e| io(&opt_final, e))?;
            let previous: Vec<PathBuf> = [state.checkpoint.take(), state.optimizer.take()]
                .into_iter()
                .flatten()
                .map(|p| run.join(p))
                .collect();
            state.history.push(record.clone());
            state.checkpoint = Some(ckpt);
            state.optimizer = Some(opt_name);
            state.optimizer_stage = Some(stage);
            write_json_atomic(&state_path, &state)?;
            write_json_atomic(&run.join("metrics.json"), &state.history)?;
            model.save(&run.join("model.bpk"))?;
            for p in previous {
                let _ = std::fs::remove_file(p);
            }
            observer(TrainEvent::EpochEnd(&record));
        }
    }
    Ok(state)
}
