//! What the network commands share: loading a model (a file, a run directory or the bundled
//! one), choosing intrinsics for a photo and the test-time averaging switches
//! (`--no-mirror-average`, `--zoom-average`).

use std::path::Path;

use anyhow::{Context, Result};
use iternet_core::Intrinsics;
use iternet_core::io::{self, Photo};
use iternet_net::IterNet;
use iternet_recon::ModelChoice;

/// Test-time averaging (`--no-mirror-average`, `--zoom-average`), flattened into every
/// command that runs the networks.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct TestTimeArgs {
    /// Skip test-time mirror averaging (by default every network pass also runs on the
    /// mirrored photo and the two are averaged): half the network time, slightly worse depth
    /// and labels.
    #[arg(long)]
    no_mirror_average: bool,
    /// Also run the photo's centre crop of this fraction of its size (0.5–0.95, same focal
    /// length) and average the two depths in log space inside the crop: about twice the
    /// network time; a little better shape on the real frames for every model tried, worse
    /// depth on some generated rooms (README, round 15). Off by default.
    #[arg(long, value_name = "FRACTION", value_parser = parse_zoom)]
    zoom_average: Option<f32>,
}

impl TestTimeArgs {
    /// `InferenceOptions::mirror_average` / `ReconstructConfig::mirror_average`.
    pub fn mirror(self) -> bool {
        !self.no_mirror_average
    }

    /// `InferenceOptions::zoom_average` / `ReconstructConfig::zoom_average`.
    pub fn zoom(self) -> Option<f32> {
        self.zoom_average
    }
}

/// The alternating inference's options of a command: K, its test-time averaging and how the
/// semantic branch refines the depth.
pub fn inference_options(
    iterations: usize,
    averaging: TestTimeArgs,
    refinement: RefinementArgs,
) -> iternet_net::InferenceOptions {
    iternet_net::InferenceOptions {
        iterations,
        mirror_average: averaging.mirror(),
        zoom_average: averaging.zoom(),
        refinement: refinement.refinement(),
        ..Default::default()
    }
}

fn parse_zoom(s: &str) -> Result<f32, String> {
    let r = iternet_net::ZOOM_AVERAGE_RANGE;
    parse_within(s, *r.start(), *r.end())
}

/// `--semantic-strength`, `--no-label-crf` and `--confidence-gate`: how DepthNet's semantic
/// branch refines the depth at inference (`iternet_net::SemanticRefinement`), flattened into
/// the commands that run the networks. The defaults are the network as trained.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct RefinementArgs {
    /// Scale of the semantic branch's depth correction (1: as trained; 0: none).
    #[arg(long, default_value_t = 1.0, value_parser = parse_strength)]
    semantic_strength: f32,
    /// Skip CRF5, the label-guided CRF, after the semantic branch's correction.
    #[arg(long)]
    no_label_crf: bool,
    /// Weight the semantic refinement's change to the depth per pixel by pᵞ, p being SegNet's
    /// probability of the label it gave the pixel (0: no gate, the network as trained).
    #[arg(long, value_name = "GAMMA", default_value_t = 0.0, value_parser = parse_gate)]
    confidence_gate: f32,
}

fn parse_gate(s: &str) -> Result<f32, String> {
    parse_within(s, 0.0, 8.0)
}

fn parse_strength(s: &str) -> Result<f32, String> {
    parse_within(s, 0.0, 2.0)
}

/// A number within `lo..=hi`, or a message saying why `s` is not one.
fn parse_within(s: &str, lo: f32, hi: f32) -> Result<f32, String> {
    let v: f32 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if !(lo..=hi).contains(&v) {
        return Err(format!("{v} is outside {lo}–{hi}"));
    }
    Ok(v)
}

impl RefinementArgs {
    pub fn refinement(self) -> iternet_net::SemanticRefinement {
        iternet_net::SemanticRefinement {
            strength: self.semantic_strength,
            label_crf: !self.no_label_crf,
            confidence_power: self.confidence_gate,
        }
    }
}

/// Loads `--model` (a `.bpk` file or a training run directory holding `model.bpk`), or the
/// bundled model when none is given. Returns the model and a description for logs/reports.
pub fn load_model(path: Option<&Path>) -> Result<(IterNet, String)> {
    let choice = path.map_or(ModelChoice::Bundled, |p| ModelChoice::File(p.to_path_buf()));
    iternet_recon::load_model(&choice).with_context(|| match path {
        Some(p) => format!("loading the model {}", p.display()),
        None => "loading the bundled model".into(),
    })
}

pub use iternet_recon::IntrinsicsSource;

/// `--intrinsics fx,fy,cx,cy` (parsed at the photo's size), else `--fov`, else EXIF, else 60°
/// (`iternet_recon::choose_intrinsics`).
pub fn choose_intrinsics(
    photo: &Photo,
    intrinsics: Option<&str>,
    fov_deg: Option<f64>,
) -> Result<(Intrinsics, IntrinsicsSource)> {
    let (w, h) = photo.rgb.size();
    let given = intrinsics
        .map(|text| super::parse_intrinsics(text, w, h))
        .transpose()?;
    Ok(iternet_recon::choose_intrinsics(photo, given, fov_deg)?)
}

/// Reads a photo, naming the file on failure.
pub fn read_photo(path: &Path) -> Result<Photo> {
    io::read_photo(path).with_context(|| format!("reading the photo {}", path.display()))
}
