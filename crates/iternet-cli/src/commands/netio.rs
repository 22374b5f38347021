//! What the network commands share: loading a model (a file, a run directory or the bundled
//! one) and choosing intrinsics for a photo.

use std::path::Path;

use anyhow::{Context, Result};
use iternet_core::Intrinsics;
use iternet_core::io::{self, Photo};
use iternet_net::IterNet;
use iternet_recon::ModelChoice;

/// Loads `--model` (a `.bpk` file or a training run directory holding `model.bpk`), or the
/// bundled model when none is given. Returns the model and a description for logs/reports.
pub fn load_model(path: Option<&Path>) -> Result<(IterNet, String)> {
    let choice = path.map_or(ModelChoice::Bundled, |p| ModelChoice::File(p.to_path_buf()));
    iternet_recon::load_model(&choice).with_context(|| match path {
        Some(p) => format!("loading the model {}", p.display()),
        None => "loading the bundled model".into(),
    })
}

/// Where a photo's intrinsics came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum IntrinsicsSource {
    Flag,
    FovFlag,
    Exif,
    DefaultFov,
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
        }
    }
}

/// DESIGN §1: `--intrinsics`, else `--fov`, else the EXIF 35 mm focal length, else 60°.
pub fn choose_intrinsics(
    photo: &Photo,
    intrinsics: Option<&str>,
    fov_deg: Option<f64>,
) -> Result<(Intrinsics, IntrinsicsSource)> {
    let (w, h) = photo.rgb.size();
    if let Some(text) = intrinsics {
        return Ok((super::parse_intrinsics(text, w, h)?, IntrinsicsSource::Flag));
    }
    if let Some(f) = fov_deg {
        anyhow::ensure!(
            f > 1.0 && f < 179.0,
            "--fov {f}: must be between 1 and 179 degrees"
        );
        return Ok((
            Intrinsics::from_horizontal_fov(w, h, f.to_radians()),
            IntrinsicsSource::FovFlag,
        ));
    }
    if let Some(f35) = photo.focal_35mm {
        return Ok((
            Intrinsics::from_focal_35mm(w, h, f35),
            IntrinsicsSource::Exif,
        ));
    }
    Ok((
        Intrinsics::from_horizontal_fov(w, h, 60f64.to_radians()),
        IntrinsicsSource::DefaultFov,
    ))
}

/// Reads a photo, naming the file on failure.
pub fn read_photo(path: &Path) -> Result<Photo> {
    io::read_photo(path).with_context(|| format!("reading the photo {}", path.display()))
}
