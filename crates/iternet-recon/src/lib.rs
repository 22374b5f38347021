//! Photos in, labelled 3D room out (the whole pipeline of Yang et al. 2020, Fig. 1).
//!
//! This crate owns the end-to-end reconstruction: for each photo, IterNet's alternating
//! inference gives depth and labels ([`iternet_net`]); each view becomes a coloured, labelled
//! camera-frame cloud; the joint global (7D) + local (per-label) registration of
//! [`iternet_register`] aligns and fuses them; [`Reconstruction::write`] writes the scene
//! (PLY), poses, per-view predictions, a summary and the self-contained HTML report with an
//! interactive 3D viewer ([`report`]).
//!
//! ```no_run
//! use iternet_recon::{ReconstructConfig, Reconstructor, ViewInput};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let views: Vec<ViewInput> = ["a.jpg", "b.jpg", "c.jpg"]
//!     .iter()
//!     .map(|p| ViewInput::from_photo(std::path::Path::new(p), None))
//!     .collect::<Result<_, _>>()?;
//! let reconstruction = Reconstructor::new(ReconstructConfig::default())?.run(&views, &mut |_| {})?;
//! reconstruction.write(std::path::Path::new("room"), false)?;
//! # Ok(()) }
//! ```

pub mod report;
pub mod summary;

use std::path::{Path, PathBuf};
use std::time::Instant;

use iternet_core::io::{Photo, read_photo};
use iternet_core::{DepthMap, Intrinsics, PointCloud, Pose, RgbImage};
use iternet_net::{InferenceOptions, IterNet, Iteration};
use iternet_register::MethodSpec;
use iternet_register::fusion::{PipelineConfig, PipelineResult, register_views};
use iternet_views::place::ViewImage;
use iternet_views::refine::DepthCorrection;
use iternet_views::scene::{
    CloudConfig, SceneConfig, SceneError, ViewPlacement, place_and_fuse_from_best_reference,
    view_cloud,
};
use iternet_views::twoview::PairReport;
use serde::Serialize;

/// The bundled `small` IterNet model (trained on generated rooms; see README "Bundled model").
pub const BUNDLED_MODEL: &[u8] = include_bytes!("../../../models/iternet-small.bpk");

/// Errors of the reconstruction; each names the view or file it concerns.
#[derive(Debug, thiserror::Error)]
pub enum ReconError {
    #[error(transparent)]
    Net(#[from] iternet_net::NetError),
    #[error(transparent)]
    Core(#[from] iternet_core::CoreError),
    #[error("registration: {0}")]
    Register(#[from] iternet_register::RegisterError),
    #[error("view {view}: {cause}")]
    View { view: String, cause: String },
    #[error("{0}")]
    Input(String),
    #[error("{path}: {cause}")]
    Output { path: PathBuf, cause: String },
}

/// Which weights to use.
#[derive(Debug, Clone, Default)]
pub enum ModelChoice {
    #[default]
    Bundled,
    /// A `.bpk` model file or a training run directory holding `model.bpk`.
    File(PathBuf),
}

/// Settings of [`Reconstructor`].
#[derive(Debug, Clone)]
pub struct ReconstructConfig {
    pub model: ModelChoice,
    /// K, the seg → depth rounds of the alternating inference.
    pub iterations: usize,
    /// Test-time mirror averaging of every network pass ([`InferenceOptions::mirror_average`]).
    pub mirror_average: bool,
    /// Test-time zoom averaging ([`InferenceOptions::zoom_average`]; default off).
    pub zoom_average: Option<f32>,
    /// How the semantic branch refines the depth ([`InferenceOptions::refinement`]; default:
    /// the network as trained).
    pub refinement: iternet_net::SemanticRefinement,
    /// Registration method (the paper's joint 7D global + local method by default).
    pub method: MethodSpec,
    /// Also start each view from the FPFH + RANSAC global estimate (needed for sparse,
    /// wide-baseline photos; DESIGN §6).
    pub global_init: bool,
    /// Views are back-projected at this width (height keeps the aspect ratio).
    pub cloud_width: usize,
    /// Voxel size (m) of each view's cloud.
    pub voxel: f64,
    /// Predicted depth beyond this (m) is dropped: indoor rooms, and the far tail of a
    /// monocular estimate is its least reliable part.
    pub max_depth: f32,
    /// Relative depth jump that marks a flying pixel at an object boundary.
    pub flying_pixel_jump: f32,
    /// Refine the placed views' depth by multi-view stereo before fusion
    /// (`iternet_views::stereo`; feature-based placement only).
    pub stereo: bool,
}

impl Default for ReconstructConfig {
    fn default() -> Self {
        ReconstructConfig {
            model: ModelChoice::Bundled,
            iterations: 3,
            mirror_average: true,
            zoom_average: None,
            refinement: iternet_net::SemanticRefinement::default(),
            method: MethodSpec::Iternet,
            global_init: true,
            cloud_width: 256,
            voxel: 0.02,
            max_depth: 8.0,
            flying_pixel_jump: 0.06,
            stereo: true,
        }
    }
}

/// One input photo with its intrinsics.
#[derive(Debug, Clone)]
pub struct ViewInput {
    pub name: String,
    pub rgb: RgbImage,
    pub intrinsics: Intrinsics,
    /// Where the intrinsics came from (for the report).
    pub intrinsics_source: String,
}

impl ViewInput {
    /// Reads a photo; intrinsics from `intrinsics` if given, else its EXIF 35 mm focal length,
    /// else the default 60° horizontal field of view (DESIGN §1).
    pub fn from_photo(path: &Path, intrinsics: Option<Intrinsics>) -> Result<Self, ReconError> {
        let photo = read_photo(path)?;
        let (intrinsics, source) = choose_intrinsics(&photo, intrinsics, None)?;
        Ok(ViewInput {
            name: photo_name(path),
            rgb: photo.rgb,
            intrinsics,
            intrinsics_source: source.describe().to_string(),
        })
    }
}

/// A view name from a photo's file stem.
pub fn photo_name(path: &Path) -> String {
    path.file_stem()
        .map_or_else(|| "view".into(), |s| s.to_string_lossy().into_owned())
}

/// Where a photo's intrinsics came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum IntrinsicsSource {
    /// Given explicitly (`--intrinsics`).
    Flag,
    /// From a given horizontal field of view (`--fov`).
    FovFlag,
    Exif,
    DefaultFov,
    /// The default 60° because the EXIF focal length gives a field of view outside
    /// [`MIN_FOV_DEG`]–[`MAX_FOV_DEG`] (a corrupt or placeholder tag).
    DefaultFovExifImplausible,
}

impl IntrinsicsSource {
    pub fn describe(self) -> &'static str {
        match self {
            IntrinsicsSource::Flag => "--intrinsics",
            IntrinsicsSource::FovFlag => "--fov",
            IntrinsicsSource::Exif => "EXIF 35 mm focal length",
            IntrinsicsSource::DefaultFov => {
                "default 60° horizontal field of view (no EXIF focal length)"
            }
            IntrinsicsSource::DefaultFovExifImplausible => {
                "default 60° horizontal field of view (the EXIF 35 mm focal length gives a field \
                 of view outside 10–170°: ignored)"
            }
        }
    }
}

/// The open range of `--fov` (degrees).
pub const MIN_FOV_DEG: f64 = 10.0;
pub const MAX_FOV_DEG: f64 = 170.0;

/// Whether a horizontal field of view (degrees) lies in the open range a pinhole photo can
/// have (false for NaN).
fn plausible_fov(deg: f64) -> bool {
    deg > MIN_FOV_DEG && deg < MAX_FOV_DEG
}

/// DESIGN §1: `given` intrinsics, else a horizontal field of view `fov_deg`, else the photo's
/// EXIF 35 mm focal length, else 60°.
pub fn choose_intrinsics(
    photo: &Photo,
    given: Option<Intrinsics>,
    fov_deg: Option<f64>,
) -> Result<(Intrinsics, IntrinsicsSource), ReconError> {
    let (w, h) = photo.rgb.size();
    if let Some(k) = given {
        return Ok((k, IntrinsicsSource::Flag));
    }
    if let Some(f) = fov_deg {
        // Beyond these a pinhole model of a photo is meaningless (telephoto lenses reach ~10°,
        // fisheyes are not pinhole); a typo here would silently give the wrong metric scale.
        if !plausible_fov(f) {
            return Err(ReconError::Input(format!(
                "--fov {f}: a photo's horizontal field of view must be between {MIN_FOV_DEG}° \
                 and {MAX_FOV_DEG}° (phone cameras: 60–80°)"
            )));
        }
        return Ok((
            Intrinsics::from_horizontal_fov(w, h, f.to_radians()),
            IntrinsicsSource::FovFlag,
        ));
    }
    let mut source = IntrinsicsSource::DefaultFov;
    if let Some(f35) = photo.focal_35mm {
        let k = Intrinsics::from_focal_35mm(w, h, f35);
        let fov = k.horizontal_fov().to_degrees();
        if plausible_fov(fov) {
            return Ok((k, IntrinsicsSource::Exif));
        }
        // Written by the camera, not typed by the user: a logged default, not an error.
        tracing::warn!(
            "EXIF 35 mm focal length {f35} mm means a {fov:.1}° field of view: ignored, 60° \
             assumed (pass --fov or --intrinsics if you know the camera)"
        );
        source = IntrinsicsSource::DefaultFovExifImplausible;
    }
    Ok((
        Intrinsics::from_horizontal_fov(w, h, 60f64.to_radians()),
        source,
    ))
}

/// Progress of [`Reconstructor::run`].
#[derive(Debug, Clone)]
pub enum ReconEvent<'a> {
    /// IterNet on view `index` of `count`.
    Predict {
        index: usize,
        count: usize,
        name: &'a str,
    },
    /// Back-projecting view `index`.
    Cloud {
        index: usize,
        count: usize,
        name: &'a str,
    },
    Register {
        views: usize,
    },
}

/// Seconds spent per stage.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Timings {
    pub model_load: f64,
    pub predict_per_view: Vec<f64>,
    pub cloud_per_view: Vec<f64>,
    /// Keypoints and descriptors of every photo (feature-based placement only).
    pub features: f64,
    /// Matching, two-view geometry and the joint refinement.
    pub view_geometry: f64,
    /// Multi-view stereo refinement of the placed views' depth and its fusion.
    pub stereo: f64,
    /// Everything from the predictions to the fused cloud (features, geometry, polish, fusion).
    pub registration: f64,
    pub total: f64,
}

/// How the feature pipeline placed each view, and every pair's geometry.
#[derive(Debug, Clone, Serialize)]
pub struct PlacementSummary {
    pub views: Vec<ViewPlacement>,
    pub pairs: Vec<PairReport>,
    /// σ of the depth prior (log depth) of the joint refinement: the weak default, or the
    /// error of the predicted depth that well-triangulated matches showed.
    pub depth_prior_sigma: f64,
}

/// Everything a reconstruction produced.
#[derive(Debug, Clone)]
pub struct ViewOutput {
    pub input: ViewInput,
    /// Depth and labels after iterations 0..=K, at the photo's size.
    pub iterations: Vec<Iteration>,
    /// The camera-frame cloud that entered registration.
    pub cloud: PointCloud,
    /// The depth the fused scene took from this view (feature placement only): the
    /// prediction corrected by the view's scale and shift, refined by multi-view stereo where
    /// the photos allow it; at the back-projection resolution.
    pub fused_depth: Option<DepthMap>,
}

#[derive(Debug, Clone)]
pub struct Reconstruction {
    pub model: String,
    pub views: Vec<ViewOutput>,
    /// Registration result; the fused cloud is in the first view's camera frame.
    pub registration: PipelineResult,
    pub timings: Timings,
    /// Notices for the user (single view, views left out, ...).
    pub notices: Vec<String>,
    /// The feature-based placement (method `iternet`); `None` for the depth-only methods.
    pub placement: Option<PlacementSummary>,
}

/// The pipeline: a loaded model and its settings.
pub struct Reconstructor {
    model: IterNet,
    model_name: String,
    config: ReconstructConfig,
    load_seconds: f64,
}

/// Loads a model file or a run directory's `model.bpk`.
pub fn load_model(choice: &ModelChoice) -> Result<(IterNet, String), ReconError> {
    let device = iternet_net::cpu_device();
    Ok(match choice {
        ModelChoice::Bundled => {
            let m = IterNet::from_bytes(
                BUNDLED_MODEL.to_vec(),
                Path::new("<bundled model>"),
                &device,
            )?;
            let name = format!("bundled {} model", m.config.preset.name());
            (m, name)
        }
        ModelChoice::File(p) => {
            let file = if p.is_dir() {
                p.join("model.bpk")
            } else {
                p.clone()
            };
            let m = IterNet::load(&file, &device)?;
            let name = format!("{} ({} preset)", file.display(), m.config.preset.name());
            (m, name)
        }
    })
}

impl Reconstructor {
    /// Loads the model of `config`; a configuration the pipeline cannot honour (K = 0) is an
    /// error.
    pub fn new(config: ReconstructConfig) -> Result<Self, ReconError> {
        Self::check_config(&config)?;
        let t = Instant::now();
        let (model, model_name) = load_model(&config.model)?;
        Ok(Reconstructor {
            model,
            model_name,
            config,
            load_seconds: t.elapsed().as_secs_f64(),
        })
    }

    /// A reconstructor around an already loaded model.
    pub fn with_model(
        model: IterNet,
        model_name: String,
        config: ReconstructConfig,
    ) -> Result<Self, ReconError> {
        Self::check_config(&config)?;
        Ok(Reconstructor {
            model,
            model_name,
            config,
            load_seconds: 0.0,
        })
    }

    /// K ≥ 1: the point cloud takes its labels from the last iteration, and iteration 0 has
    /// none.
    fn check_config(config: &ReconstructConfig) -> Result<(), ReconError> {
        if config.iterations == 0 {
            return Err(ReconError::Input(
                "iterations (K) must be at least 1: labels come from the first segmentation \
                 round"
                    .into(),
            ));
        }
        Ok(())
    }

    pub fn model(&self) -> &IterNet {
        &self.model
    }

    /// Rejects inputs the pipeline cannot use, before any work.
    fn check_inputs(views: &[ViewInput]) -> Result<(), ReconError> {
        if views.is_empty() {
            return Err(ReconError::Input("no image given".into()));
        }
        for v in views {
            let n = v.rgb.len() as f64;
            let mean = v.rgb.data.iter().map(|p| p[1] as f64).sum::<f64>() / n;
            let var = v
                .rgb
                .data
                .iter()
                .map(|p| (p[1] as f64 - mean).powi(2))
                .sum::<f64>()
                / n;
            if var.sqrt() < 1.5 {
                return Err(ReconError::View {
                    view: v.name.clone(),
                    cause: "the photo is blank (one flat colour): nothing to estimate depth from"
                        .into(),
                });
            }
            v.intrinsics.validate().map_err(|cause| ReconError::View {
                view: v.name.clone(),
                cause,
            })?;
        }
        let px: Vec<f64> = views.iter().map(|v| v.rgb.len() as f64).collect();
        let (lo, hi) = px
            .iter()
            .fold((f64::MAX, 0f64), |(a, b), &p| (a.min(p), b.max(p)));
        if hi > 16.0 * lo {
            let small = &views[px.iter().position(|&p| p == lo).unwrap_or(0)];
            let large = &views[px.iter().position(|&p| p == hi).unwrap_or(0)];
            return Err(ReconError::Input(format!(
                "photos of very different sizes: {} is {}×{}, {} is {}×{} (more than 16× the pixels); \
                 resize them or pass photos from one camera",
                small.name,
                small.rgb.width,
                small.rgb.height,
                large.name,
                large.rgb.width,
                large.rgb.height
            )));
        }
        Ok(())
    }

    /// Runs IterNet on every view, back-projects, registers and fuses.
    pub fn run(
        &self,
        views: &[ViewInput],
        progress: &mut dyn FnMut(ReconEvent<'_>),
    ) -> Result<Reconstruction, ReconError> {
        let t_all = Instant::now();
        Self::check_inputs(views)?;
        let mut notices = Vec::new();
        if views.len() == 1 {
            notices.push("one photo: single-view reconstruction (no registration)".to_string());
        }
        for (j, v) in views.iter().enumerate() {
            if let Some(u) = views[..j]
                .iter()
                .find(|u| u.rgb.size() == v.rgb.size() && u.rgb.data == v.rgb.data)
            {
                notices.push(format!(
                    "photo {} has the same pixels as {}: a copy shows nothing new of the room \
                     (no baseline to triangulate over)",
                    v.name, u.name
                ));
            }
        }
        let mut timings = Timings {
            model_load: self.load_seconds,
            ..Timings::default()
        };
        let mut outputs = Vec::with_capacity(views.len());
        let options = InferenceOptions {
            iterations: self.config.iterations,
            mirror_average: self.config.mirror_average,
            zoom_average: self.config.zoom_average,
            refinement: self.config.refinement,
            ..Default::default()
        };
        for (i, v) in views.iter().enumerate() {
            progress(ReconEvent::Predict {
                index: i,
                count: views.len(),
                name: &v.name,
            });
            let t = Instant::now();
            let iterations = self.model.infer(&v.rgb, &v.intrinsics, options)?;
            timings.predict_per_view.push(t.elapsed().as_secs_f64());

            progress(ReconEvent::Cloud {
                index: i,
                count: views.len(),
                name: &v.name,
            });
            let t = Instant::now();
            let cloud = self.view_cloud(v, iterations.last().expect("K ≥ 1"))?;
            timings.cloud_per_view.push(t.elapsed().as_secs_f64());
            outputs.push(ViewOutput {
                input: v.clone(),
                iterations,
                cloud,
                fused_depth: None,
            });
        }
        progress(ReconEvent::Register { views: views.len() });
        let t = Instant::now();
        let mut cfg: PipelineConfig = self.config.method.pipeline();
        if self.config.global_init && cfg.global_init.is_none() {
            cfg.global_init = Some(iternet_register::global::GlobalConfig::default());
        }
        let mut placement = None;
        let registration = if self.config.method == MethodSpec::Iternet {
            // Image features place the views; each view's depth is corrected by its fitted
            // scale and shift; the paper's 7D registration polishes under a guard (DESIGN §6b).
            let images: Vec<ViewImage<'_>> = outputs
                .iter()
                .map(|o| {
                    let last = o.iterations.last().expect("K ≥ 1");
                    ViewImage {
                        rgb: &o.input.rgb,
                        intrinsics: o.input.intrinsics,
                        depth: &last.depth,
                        labels: last.labels.as_ref(),
                    }
                })
                .collect();
            let scene_cfg = SceneConfig {
                registration: cfg,
                cloud: self.cloud_config(),
                stereo: self
                    .config
                    .stereo
                    .then(iternet_views::stereo::StereoConfig::default),
                ..SceneConfig::default()
            };
            let (scene, order) =
                place_and_fuse_from_best_reference(&images, &scene_cfg).map_err(|e| match e {
                    SceneError::View { view, cause } => ReconError::View {
                        view: views[view].name.clone(),
                        cause,
                    },
                    SceneError::Empty => ReconError::Input("no image given".into()),
                })?;
            if order[0] != 0 {
                // Another photo defines the frame: every per-view output follows its order.
                notices.push(format!(
                    "photo {} links to fewer of the other photos than {} does, so the scene is in the \
                     frame of {} (listed first)",
                    views[0].name, views[order[0]].name, views[order[0]].name
                ));
                let mut slots: Vec<Option<ViewOutput>> = outputs.drain(..).map(Some).collect();
                outputs = order
                    .iter()
                    .map(|&v| slots[v].take().expect("order is a permutation"))
                    .collect();
                let reorder = |t: &[f64]| order.iter().map(|&v| t[v]).collect::<Vec<f64>>();
                timings.predict_per_view = reorder(&timings.predict_per_view);
                timings.cloud_per_view = reorder(&timings.cloud_per_view);
            }
            timings.features = scene.seconds_features;
            timings.view_geometry = scene.seconds_geometry;
            timings.stereo = scene.seconds_stereo;
            for ((o, c), d) in outputs.iter_mut().zip(scene.clouds).zip(scene.depths) {
                if let Some(c) = c {
                    o.cloud = c;
                }
                o.fused_depth = d;
            }
            placement = Some(PlacementSummary {
                views: scene.views,
                pairs: scene.placement.pairs,
                depth_prior_sigma: scene.placement.depth_sigma,
            });
            scene.registration
        } else {
            let clouds: Vec<PointCloud> = outputs.iter().map(|o| o.cloud.clone()).collect();
            register_views(&clouds, &cfg)?
        };
        timings.registration = t.elapsed().as_secs_f64();
        // Views named by their number and file stem, as their files in `views/` are (photos in
        // different folders may share a stem).
        for (i, (o, r)) in outputs.iter().zip(&registration.views).enumerate() {
            if let Some(why) = &r.failure {
                notices.push(format!(
                    "view {i:02} ({}) could not be registered and is left out: {why}",
                    o.input.name
                ));
            }
        }
        if let Some(p) = &placement {
            for (i, (o, v)) in outputs.iter().zip(&p.views).enumerate() {
                if let iternet_views::scene::PlacedBy::DepthRegistration {
                    fitness,
                    matches_agreeing,
                    matches,
                } = v.placed_by
                {
                    notices.push(format!(
                        "view {i:02} ({}): no verified feature geometry to the other photos; \
                         placed by depth-only registration (fitness {fitness:.2}, \
                         {matches_agreeing} of {matches} descriptor matches agree; low \
                         confidence)",
                        o.input.name
                    ));
                }
            }
        }
        timings.total = t_all.elapsed().as_secs_f64() + self.load_seconds;
        Ok(Reconstruction {
            model: self.model_name.clone(),
            views: outputs,
            registration,
            timings,
            notices,
            placement,
        })
    }

    fn cloud_config(&self) -> CloudConfig {
        CloudConfig {
            width: self.config.cloud_width,
            voxel: self.config.voxel,
            max_depth: self.config.max_depth,
            flying_pixel_jump: self.config.flying_pixel_jump,
        }
    }

    /// The camera-frame cloud of one view from its final depth and labels (uncorrected).
    fn view_cloud(&self, v: &ViewInput, it: &Iteration) -> Result<PointCloud, ReconError> {
        let image = ViewImage {
            rgb: &v.rgb,
            intrinsics: v.intrinsics,
            depth: &it.depth,
            labels: it.labels.as_ref(),
        };
        view_cloud(&image, &DepthCorrection::IDENTITY, &self.cloud_config()).map_err(|cause| {
            ReconError::View {
                view: v.name.clone(),
                cause: format!("{cause} (is it a photo of a room?)"),
            }
        })
    }
}

impl Reconstruction {
    /// Each view's pose `T_first_from_view` (`None` where it could not be registered).
    pub fn poses(&self) -> Vec<Option<Pose>> {
        self.registration.views.iter().map(|v| v.pose).collect()
    }

    /// The fused, labelled cloud (first camera frame, rotated so that +y is up is left to the
    /// viewer; PLY keeps the camera frame of DESIGN §1).
    pub fn fused(&self) -> &PointCloud {
        &self.registration.fused
    }

    /// Writes every output into `dir`: `scene.ply`, optional `classes/CLASS.ply`, `poses.json`,
    /// `views/NAME_*.png`, `summary.json` and `report.html`. Everything is written into a
    /// temporary sibling directory first and renamed at the end, so `dir` is either complete or
    /// absent. An existing `dir` is an error unless `force`, and even then it is replaced only
    /// if it is an output directory of this tool (or empty; see [`iternet_core::outdir`]):
    /// anything else is refused and nothing is deleted.
    pub fn write(&self, dir: &Path, force: bool) -> Result<summary::Summary, ReconError> {
        self.write_with(dir, force, &WriteOptions::default())
    }

    pub fn write_with(
        &self,
        dir: &Path,
        force: bool,
        opts: &WriteOptions,
    ) -> Result<summary::Summary, ReconError> {
        report::write_outputs(self, dir, force, opts)
    }
}

/// Extras of [`Reconstruction::write_with`].
#[derive(Debug, Clone, Default)]
pub struct WriteOptions {
    /// Also write one PLY per class under `classes/`.
    pub split_classes: bool,
    /// The generated scene, recorded in `summary.json` (the demo).
    pub scene: Option<summary::SceneSummary>,
    /// Scores against a ground truth, recorded in `summary.json` and shown in the report.
    pub evaluation: Option<summary::Evaluation>,
    /// Seconds spent rendering the input (the demo).
    pub render_seconds: Option<f64>,
    /// Title of the report.
    pub title: Option<String>,
    /// A note shown at the top of the report.
    pub note: Option<String>,
    /// The command recorded in the output directory's marker (default `reconstruct`).
    pub command: Option<String>,
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), ReconError> {
    iternet_core::atomic::write_json_atomic(path, value).map_err(|e| ReconError::Output {
        path: path.to_path_buf(),
        cause: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn photo(focal_35mm: Option<f64>) -> Photo {
        Photo {
            rgb: RgbImage::filled(64, 48, [0, 0, 0]),
            focal_35mm,
            orientation: 1,
        }
    }

    #[test]
    fn absurd_fields_of_view_are_refused_and_the_fallbacks_named() {
        for fov in [0.0, 10.0, 170.0, 200.0, f64::NAN] {
            let err = choose_intrinsics(&photo(None), None, Some(fov)).unwrap_err();
            assert!(err.to_string().contains("--fov"), "{err}");
        }
        let (k, source) = choose_intrinsics(&photo(None), None, Some(70.0)).unwrap();
        assert_eq!(source, IntrinsicsSource::FovFlag);
        assert!((k.horizontal_fov().to_degrees() - 70.0).abs() < 1e-9);
        let (_, source) = choose_intrinsics(&photo(Some(28.0)), None, None).unwrap();
        assert_eq!(source, IntrinsicsSource::Exif);
        let (k, source) = choose_intrinsics(&photo(None), None, None).unwrap();
        assert_eq!(source, IntrinsicsSource::DefaultFov);
        assert!((k.horizontal_fov().to_degrees() - 60.0).abs() < 1e-9);
        // A placeholder or corrupt EXIF focal length (1 mm: 173°; 5000 mm: 0.4°) is not
        // believed: the logged default, named as such.
        for f35 in [1.0, 5000.0] {
            let (k, source) = choose_intrinsics(&photo(Some(f35)), None, None).unwrap();
            assert_eq!(
                source,
                IntrinsicsSource::DefaultFovExifImplausible,
                "{f35} mm"
            );
            assert!((k.horizontal_fov().to_degrees() - 60.0).abs() < 1e-9);
            assert!(source.describe().contains("EXIF"));
        }
        // A real telephoto (200 mm: 10.3°) and ultra-wide (13 mm: 108°) are believed.
        for f35 in [13.0, 200.0] {
            let (_, source) = choose_intrinsics(&photo(Some(f35)), None, None).unwrap();
            assert_eq!(source, IntrinsicsSource::Exif, "{f35} mm");
        }
    }
}
