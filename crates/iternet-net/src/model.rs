//! The IterNet model (both sub-networks), its file format and the alternating inference of
//! DESIGN §5 / Yang et al. 2020 §III (Fig. 2): depth⁰ = DepthNet(rgb) with the semantic branch
//! off; for k = 1..K: labelsᵏ = SegNet(rgb, HHA(depthᵏ⁻¹)), depthᵏ = DepthNet(rgb, labelsᵏ).

use std::path::Path;

use burn::module::Module;
use burn::store::{BurnpackStore, ModuleSnapshot};
use burn::tensor::{Device, Tensor};
use iternet_core::{DepthMap, Intrinsics, LabelMap, RgbImage};
use iternet_geometry::hha::{self, HhaConfig};

use crate::NetError;
use crate::blocks::resize_bilinear;
use crate::camera::CanonicalCamera;
use crate::depth::{DepthNet, SemanticCorrection, SemanticRefinement};
use crate::preset::{NetConfig, Preset};
use crate::seg::SegNet;
use crate::tensors;

/// Version of the model-file layout written in its metadata.
pub const MODEL_FORMAT: &str = "iternet-model-1";

#[derive(Module, Debug)]
pub struct IterNet {
    pub depth: DepthNet,
    pub seg: SegNet,
    #[module(skip)]
    pub config: NetConfig,
    /// The camera DepthNet's output refers to (see [`crate::camera`]).
    #[module(skip)]
    pub canonical: CanonicalCamera,
}

/// What an IterNet run gives for one image, at the image's own size.
#[derive(Debug, Clone)]
pub struct Iteration {
    /// `depthᵏ` (k = 0 is the RGB-only estimate).
    pub depth: DepthMap,
    /// `labelsᵏ` (`None` for k = 0).
    pub labels: Option<LabelMap>,
}

/// Switches of the alternating inference (the ablations of Table VIII).
#[derive(Debug, Clone, Copy)]
pub struct InferenceOptions {
    /// K: number of seg → depth rounds after the initial depth.
    pub iterations: usize,
    /// Feed the labels to DepthNet's semantic branch (off: the F-S ablation).
    pub semantic_branch: bool,
    /// Feed HHA(depth) to SegNet (off: zero HHA, the F-D ablation).
    pub depth_for_seg: bool,
    /// Test-time mirror averaging: every pass also runs on the mirrored photo, and the depth
    /// and class scores of the two are averaged (the mirror's flipped back) before the next
    /// pass — about twice the network time.
    pub mirror_average: bool,
    /// Test-time zoom averaging: the photo's centre crop of this fraction of its size (same
    /// focal length, see [`ZOOM_AVERAGE_RANGE`]) is run through the whole inference too, and
    /// inside the crop every iteration's depth is the geometric mean of the two (labels stay
    /// the whole photo's) — about twice the network time. The small network reads little
    /// scale from apparent size, so a crop is put further off than the same pixels in the
    /// whole photo; the mean of the two views of them is what it measured better on the real
    /// frames (README, round 15). None: off.
    pub zoom_average: Option<f32>,
    /// How the semantic branch refines the depth (default: as trained).
    pub refinement: SemanticRefinement,
}

/// The centre crop of a photo at the same focal length (its intrinsics shifted, not scaled):
/// what [`InferenceOptions::zoom_average`] merges, and what `iternet eval real` compares the
/// whole photo's depth with.
#[derive(Debug, Clone)]
pub struct CentreCrop {
    pub rgb: RgbImage,
    pub intrinsics: Intrinsics,
    /// The crop's top-left pixel in the photo.
    pub x0: usize,
    pub y0: usize,
}

impl CentreCrop {
    /// The centre `fraction` (of width and height) of `rgb`, at least one pixel.
    pub fn of(rgb: &RgbImage, intrinsics: &Intrinsics, fraction: f32) -> CentreCrop {
        let (w, h) = rgb.size();
        let (cw, ch) = (
            ((w as f32 * fraction).round() as usize).clamp(1, w),
            ((h as f32 * fraction).round() as usize).clamp(1, h),
        );
        let (x0, y0) = ((w - cw) / 2, (h - ch) / 2);
        CentreCrop {
            rgb: rgb.crop_resize([x0 as f32, y0 as f32, cw as f32, ch as f32], cw, ch),
            intrinsics: Intrinsics {
                cx: intrinsics.cx - x0 as f64,
                cy: intrinsics.cy - y0 as f64,
                width: cw,
                height: ch,
                ..*intrinsics
            },
            x0,
            y0,
        }
    }

    /// Every crop pixel `(u, v)` with the photo pixel `(u + x0, v + y0)` it shows.
    fn pixels(&self) -> impl Iterator<Item = ((usize, usize), (usize, usize))> + '_ {
        let (cw, ch) = self.rgb.size();
        (0..ch).flat_map(move |v| (0..cw).map(move |u| ((u, v), (u + self.x0, v + self.y0))))
    }

    /// The median over the crop of `crop_depth / whole_depth` (pixels valid in both): 1 when
    /// the network gives the same pixels the same metric depth in the crop as in the photo.
    pub fn depth_ratio(&self, whole_depth: &DepthMap, crop_depth: &DepthMap) -> Option<f64> {
        let mut ratios: Vec<f64> = self
            .pixels()
            .map(|((u, v), (x, y))| (*whole_depth.get(x, y), *crop_depth.get(u, v)))
            .filter(|&(a, b)| a > 0.0 && b > 0.0)
            .map(|(a, b)| b as f64 / a as f64)
            .collect();
        if ratios.is_empty() {
            return None;
        }
        ratios.sort_by(f64::total_cmp);
        Some(ratios[ratios.len() / 2])
    }

    /// `whole_depth` with the geometric mean of it and `crop_depth` inside the crop (where
    /// both are valid).
    fn merge_into(&self, whole_depth: &mut DepthMap, crop_depth: &DepthMap) {
        for ((u, v), (x, y)) in self.pixels() {
            let (a, b) = (*whole_depth.get(x, y), *crop_depth.get(u, v));
            if a > 0.0 && b > 0.0 {
                *whole_depth.get_mut(x, y) = (a * b).sqrt();
            }
        }
    }
}

/// The crop fractions [`InferenceOptions::zoom_average`] accepts.
pub const ZOOM_AVERAGE_RANGE: std::ops::RangeInclusive<f32> = 0.5..=0.95;

impl Default for InferenceOptions {
    fn default() -> Self {
        InferenceOptions {
            iterations: 3,
            semantic_branch: true,
            depth_for_seg: true,
            mirror_average: false,
            zoom_average: None,
            refinement: SemanticRefinement::default(),
        }
    }
}

/// Runs `draw` holding the lock under which this crate draws from burn's random generator.
///
/// burn draws random tensors — and initialises a parameter lazily, at its first use — from
/// the device's one process-wide generator. A draw on another thread between a seeded build's
/// `seed` and its last draw interleaves with it, and that build is then no longer a function
/// of its seed. Every model this crate builds draws all its parameters at once under this
/// lock ([`drawn`]); code that draws random tensors while models may be built on other
/// threads (parallel tests, several runs in one process) draws under it too.
pub fn with_generator<T>(draw: impl FnOnce() -> T) -> T {
    static GENERATOR: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = GENERATOR.lock().unwrap_or_else(|e| e.into_inner());
    draw()
}

/// Builds a module and draws every parameter it has, under [`with_generator`]'s lock.
pub(crate) fn drawn<M: Module>(build: impl FnOnce() -> M) -> M {
    struct Draw;
    impl burn::module::ModuleVisitor for Draw {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            let _ = param.val();
        }
    }
    with_generator(|| {
        let module = build();
        module.visit(&mut Draw);
        module
    })
}

impl IterNet {
    /// A model with freshly drawn parameters (see [`drawn`]; [`IterNet::new_seeded`] for a
    /// reproducible one).
    pub fn new(config: &NetConfig, device: &Device) -> Self {
        drawn(|| IterNet::assemble(config, device))
    }

    fn assemble(config: &NetConfig, device: &Device) -> Self {
        IterNet {
            depth: DepthNet::new(config, device),
            seg: SegNet::new(config, device),
            config: config.clone(),
            canonical: CanonicalCamera::default(),
        }
    }

    /// A model initialised from `seed` alone, whatever else runs in the process (see
    /// [`drawn`]).
    pub fn new_seeded(config: &NetConfig, device: &Device, seed: u64) -> Self {
        drawn(|| {
            device.seed(seed);
            IterNet::assemble(config, device)
        })
    }

    /// `f / f_c` for a photo with `intrinsics` (any size): DepthNet's canonical depth times
    /// this is metric depth.
    pub fn metric_factor(&self, intrinsics: &Intrinsics) -> f32 {
        self.canonical
            .metric_factor(intrinsics, self.config.depth_size)
    }

    /// Number of scalar parameters.
    pub fn parameter_count(&self) -> usize {
        self.num_params()
    }

    /// Writes the weights with the preset and format in the file's metadata, atomically
    /// (temporary file + rename).
    pub fn save(&self, path: &Path) -> Result<(), NetError> {
        let tmp = path.with_extension("bpk.tmp");
        let config = serde_json::to_string(&self.config).expect("config serialises");
        let mut store = BurnpackStore::from_file(&tmp)
            .auto_extension(false)
            .overwrite(true)
            .metadata("iternet.format", MODEL_FORMAT)
            .metadata("iternet.preset", self.config.preset.name())
            .metadata("iternet.config", config)
            .metadata(
                "iternet.canonical_hfov_deg",
                self.canonical.hfov_deg.to_string(),
            )
            .metadata("iternet.semantic_correction", self.depth.correction.name());
        self.save_into(&mut store).map_err(|e| NetError::Model {
            path: path.to_path_buf(),
            cause: e.to_string(),
        })?;
        std::fs::rename(&tmp, path).map_err(|e| NetError::Io {
            path: path.to_path_buf(),
            cause: e.to_string(),
        })
    }

    /// Loads a model file written by [`IterNet::save`].
    pub fn load(path: &Path, device: &Device) -> Result<Self, NetError> {
        let bytes = std::fs::read(path).map_err(|e| NetError::Io {
            path: path.to_path_buf(),
            cause: e.to_string(),
        })?;
        Self::from_bytes(bytes, path, device)
    }

    /// Loads a model from the bytes of a model file (`origin` names it in errors).
    pub fn from_bytes(bytes: Vec<u8>, origin: &Path, device: &Device) -> Result<Self, NetError> {
        let err = |cause: String| NetError::Model {
            path: origin.to_path_buf(),
            cause,
        };
        let bytes = burn_pack::Bytes::from_bytes_vec(bytes);
        let reader = burn_pack::Reader::from_bytes(bytes.clone())
            .map_err(|e| err(format!("not a burnpack model file: {e}")))?;
        let meta = reader.metadata();
        match meta.get("iternet.format").map(String::as_str) {
            Some(MODEL_FORMAT) => {}
            Some(other) => {
                return Err(err(format!(
                    "model format `{other}`, this build reads `{MODEL_FORMAT}`"
                )));
            }
            None => {
                return Err(err(
                    "no iternet.format metadata: not an IterNet model".into()
                ));
            }
        }
        let config: NetConfig = meta
            .get("iternet.config")
            .ok_or_else(|| err("no iternet.config metadata".into()))
            .and_then(|c| serde_json::from_str(c).map_err(|e| err(format!("bad config: {e}"))))?;
        if config != config.preset.config() {
            return Err(err(format!(
                "the file's `{}` configuration differs from this build's preset",
                config.preset.name()
            )));
        }
        let canonical = match meta.get("iternet.canonical_hfov_deg") {
            Some(text) => text
                .parse::<f64>()
                .map_err(|e| e.to_string())
                .and_then(CanonicalCamera::new)
                .map_err(|e| err(format!("bad iternet.canonical_hfov_deg `{text}`: {e}")))?,
            None => {
                tracing::info!(
                    "{}: no canonical camera recorded; using the {}° of the renders it was trained on",
                    origin.display(),
                    crate::camera::CANONICAL_HFOV_DEG
                );
                CanonicalCamera::default()
            }
        };
        let correction = match meta.get("iternet.semantic_correction") {
            Some(text) => SemanticCorrection::parse(text).map_err(err)?,
            // Files written before the choice existed: the paper's additive correction.
            None => SemanticCorrection::Additive,
        };
        let mut model = IterNet::new(&config, device);
        model.canonical = canonical;
        model.depth.correction = correction;
        let mut store = BurnpackStore::from_bytes(Some(bytes));
        let result = model
            .load_from(&mut store)
            .map_err(|e| err(e.to_string()))?;
        if !result.errors.is_empty() || !result.missing.is_empty() {
            return Err(err(format!(
                "weights do not match the `{}` architecture: {} errors, {} missing",
                config.preset.name(),
                result.errors.len(),
                result.missing.len()
            )));
        }
        Ok(model)
    }

    /// Loads a model and checks it is of `preset`.
    pub fn load_expecting(path: &Path, preset: Preset, device: &Device) -> Result<Self, NetError> {
        let model = Self::load(path, device)?;
        if model.config.preset != preset {
            return Err(NetError::Model {
                path: path.to_path_buf(),
                cause: format!(
                    "model is `{}`, expected `{}`",
                    model.config.preset.name(),
                    preset.name()
                ),
            });
        }
        Ok(model)
    }

    /// DepthNet's cascade output (semantic branch off) for each of `photos` resized to the
    /// preset, as `[B, 1, h, w]` at the preset size.
    fn depth_pass(&self, photos: &[&RgbImage], device: &Device) -> Tensor<4> {
        let [h, w] = self.config.depth_size;
        let small: Vec<RgbImage> = photos.iter().map(|p| p.resized(w, h)).collect();
        let small: Vec<&RgbImage> = small.iter().collect();
        let input = tensors::normalise_rgb(&small, device);
        let colour = tensors::colour_guidance(&small, device);
        self.depth.forward(input, colour, None).depth
    }

    /// Labels at the preset's seg size from the normalised seg-size RGB input of the photo
    /// (and its mirror under mirror averaging) and (optionally) the depth map HHA is computed
    /// from (`None`: zero HHA, the F-D input).
    fn seg_pass(
        &self,
        rgb_input: Tensor<4>,
        depth: Option<&DepthMap>,
        k: &Intrinsics,
        device: &Device,
    ) -> Result<(LabelMap, Tensor<4>), NetError> {
        let [h, w] = self.config.seg_size;
        let batch = rgb_input.dims()[0];
        let hha = match depth {
            Some(d) => mirrored_batch(
                tensors::hha_input(
                    &[&hha_of(&d.resize_nearest(w, h), &k.scaled_to(w, h))?],
                    device,
                ),
                batch,
            ),
            None => Tensor::zeros([batch, 3, h, w], device),
        };
        let scores = mirror_merged(self.seg.forward(rgb_input, hha));
        let labels = tensors::to_label_maps(scores.clone()).remove(0);
        Ok((labels, scores))
    }

    /// The alternating inference on one image; `intrinsics` are those of `rgb` (any size) and
    /// set the metric scale of the depth ([`crate::camera`]). Returns iterations 0..=K at the
    /// image's size.
    pub fn infer(
        &self,
        rgb: &RgbImage,
        intrinsics: &Intrinsics,
        options: InferenceOptions,
    ) -> Result<Vec<Iteration>, NetError> {
        if rgb.is_empty() {
            return Err(NetError::Input("empty image".into()));
        }
        if let Some(zoom) = options.zoom_average {
            return self.infer_zoom_averaged(rgb, intrinsics, options, zoom);
        }
        let device = self
            .devices()
            .into_iter()
            .next()
            .unwrap_or_else(Device::flex);
        let (w, h) = rgb.size();
        let [dh, dw] = self.config.depth_size;
        // Work at the preset size; bring outputs back to the input size at the end.
        // DepthNet works in the canonical camera; every depth that leaves it (the outputs and
        // the HHA input of SegNet) is metric.
        let factor = self.metric_factor(intrinsics);
        let to_input = |t: Tensor<4>| {
            tensors::to_depth_maps(resize_bilinear(t.mul_scalar(factor), [h, w])).remove(0)
        };
        let to_preset = |t: Tensor<4>| tensors::to_depth_maps(t.mul_scalar(factor)).remove(0);
        let k_depth = intrinsics.scaled_to(dw, dh);
        // The cascade does not depend on the labels: compute it once, refine it per iteration.
        // Under mirror averaging every pass sees the batch [photo, mirrored photo].
        let mirrored = options.mirror_average.then(|| rgb.flipped_horizontal());
        let photos: Vec<&RgbImage> = std::iter::once(rgb).chain(mirrored.as_ref()).collect();
        let cascade = self.depth_pass(&photos, &device);
        let depth_0 = mirror_merged(cascade.clone());
        let mut depth_t = depth_0.clone();
        let mut out = vec![Iteration {
            depth: to_input(depth_t.clone()),
            labels: None,
        }];
        // The seg network's RGB input is the same in every iteration.
        let [sh, sw] = self.config.seg_size;
        let seg_photos: Vec<RgbImage> = photos.iter().map(|p| p.resized(sw, sh)).collect();
        let seg_rgb = tensors::normalise_rgb(&seg_photos.iter().collect::<Vec<_>>(), &device);
        for _ in 0..options.iterations {
            let depth_small = options.depth_for_seg.then(|| to_preset(depth_t.clone()));
            let (labels_seg, scores) =
                self.seg_pass(seg_rgb.clone(), depth_small.as_ref(), &k_depth, &device)?;
            if options.semantic_branch {
                let small = labels_seg.resize_nearest(dw, dh);
                let flipped = mirrored.as_ref().map(|_| small.flipped_horizontal());
                let maps: Vec<&LabelMap> =
                    std::iter::once(&small).chain(flipped.as_ref()).collect();
                let ids = tensors::label_ids(&maps, &device);
                let refined = mirror_merged(
                    self.depth
                        .refine_with_labels_as(cascade.clone(), ids, options.refinement)
                        .1,
                );
                let power = options.refinement.confidence_power;
                depth_t = if power > 0.0 {
                    let gate = resize_bilinear(
                        tensors::label_confidence(scores).powf_scalar(power),
                        [dh, dw],
                    );
                    depth_0.clone() + gate * (refined - depth_0.clone())
                } else {
                    refined
                };
            }
            out.push(Iteration {
                depth: to_input(depth_t.clone()),
                labels: Some(labels_seg.resize_nearest(w, h)),
            });
        }
        Ok(out)
    }

    /// [`IterNet::infer`] with [`InferenceOptions::zoom_average`] `zoom`: the whole photo and
    /// its centre crop, each iteration's depth merged inside the crop.
    fn infer_zoom_averaged(
        &self,
        rgb: &RgbImage,
        intrinsics: &Intrinsics,
        options: InferenceOptions,
        zoom: f32,
    ) -> Result<Vec<Iteration>, NetError> {
        if !ZOOM_AVERAGE_RANGE.contains(&zoom) {
            return Err(NetError::Input(format!(
                "zoom averaging needs a crop fraction within {}–{}, got {zoom}",
                ZOOM_AVERAGE_RANGE.start(),
                ZOOM_AVERAGE_RANGE.end()
            )));
        }
        let single = InferenceOptions {
            zoom_average: None,
            ..options
        };
        let mut whole = self.infer(rgb, intrinsics, single)?;
        let crop = CentreCrop::of(rgb, intrinsics, zoom);
        let zoomed = self.infer(&crop.rgb, &crop.intrinsics, single)?;
        for (it, z) in whole.iter_mut().zip(&zoomed) {
            crop.merge_into(&mut it.depth, &z.depth);
        }
        Ok(whole)
    }
}

/// `[2, C, H, W]` outputs for a photo and its mirror as one `[1, C, H, W]`: their mean with the
/// mirror's flipped back (a batch of one is returned as it is).
fn mirror_merged(t: Tensor<4>) -> Tensor<4> {
    let [b, c, h, w] = t.dims();
    if b < 2 {
        return t;
    }
    let photo = t.clone().slice([0..1, 0..c, 0..h, 0..w]);
    let mirror = t.slice([1..2, 0..c, 0..h, 0..w]).flip([3]);
    (photo + mirror).div_scalar(2.0)
}

/// The input `[1, C, H, W]` of a photo as the batch of `batch` (1 or 2: with its mirror).
fn mirrored_batch(t: Tensor<4>, batch: usize) -> Tensor<4> {
    if batch < 2 {
        return t;
    }
    Tensor::cat(vec![t.clone(), t.flip([3])], 0)
}

/// HHA image of a (predicted or ground-truth) depth map with 0-based intrinsics.
pub fn hha_of(depth: &DepthMap, k: &Intrinsics) -> Result<RgbImage, NetError> {
    let missing: Vec<bool> = depth
        .data
        .iter()
        .map(|&d| !iternet_core::is_valid_depth(d))
        .collect();
    let config = HhaConfig {
        one_based_pixels: false,
        ..HhaConfig::default()
    };
    hha::encode(depth, &missing, k, &config)
        .map(|h| h.image)
        .map_err(|e| NetError::Input(format!("HHA encoding failed: {e}")))
}
