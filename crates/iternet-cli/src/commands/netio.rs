//! What the network commands share: loading a model (a file, a run directory or the bundled
//! one), choosing intrinsics for a photo, and writing per-iteration predictions.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use iternet_core::io::{self, Photo};
use iternet_core::{Intrinsics, LabelMap};
use iternet_net::{IterNet, Iteration};

/// The bundled `small` model (trained on generated rooms; README "Bundled model").
pub const BUNDLED_MODEL: &[u8] = include_bytes!("../../../../models/iternet-small.bpk");

/// Loads `--model` (a `.bpk` file or a training run directory holding `model.bpk`), or the
/// bundled model when none is given. Returns the model and a description for logs/reports.
pub fn load_model(path: Option<&Path>) -> Result<(IterNet, String)> {
    let device = iternet_net::cpu_device();
    match path {
        None => {
            let model = IterNet::from_bytes(
                BUNDLED_MODEL.to_vec(),
                Path::new("<bundled model>"),
                &device,
            )?;
            let name = format!("bundled {} model", model.config.preset.name());
            Ok((model, name))
        }
        Some(p) => {
            let file: PathBuf = if p.is_dir() {
                p.join("model.bpk")
            } else {
                p.to_path_buf()
            };
            let model = IterNet::load(&file, &device)
                .with_context(|| format!("loading the model {}", file.display()))?;
            let name = format!("{} ({} preset)", file.display(), model.config.preset.name());
            Ok((model, name))
        }
    }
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

/// Writes depth (16-bit mm + colour map) and labels (ids + colour) of every iteration as
/// `{stem}_depth_k{k}.png`, `{stem}_depth_k{k}_color.png`, `{stem}_labels_k{k}.png`,
/// `{stem}_labels_k{k}_color.png`. The colour map spans the 2–98 % depth range of the last
/// iteration so all iterations are comparable.
pub fn write_iterations(dir: &Path, stem: &str, iterations: &[Iteration]) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let range = iterations.last().map(|it| depth_range(&it.depth));
    for (k, it) in iterations.iter().enumerate() {
        let p = dir.join(format!("{stem}_depth_k{k}.png"));
        io::write_depth_png(&p, &it.depth)?;
        written.push(p);
        let p = dir.join(format!("{stem}_depth_k{k}_color.png"));
        io::write_rgb_png(&p, &io::colorize_depth(&it.depth, range))?;
        written.push(p);
        if let Some(labels) = &it.labels {
            written.extend(write_labels(dir, &format!("{stem}_labels_k{k}"), labels)?);
        }
    }
    Ok(written)
}

fn write_labels(dir: &Path, name: &str, labels: &LabelMap) -> Result<Vec<PathBuf>> {
    let ids = dir.join(format!("{name}.png"));
    io::write_labels_png(&ids, labels)?;
    let colour = dir.join(format!("{name}_color.png"));
    io::write_rgb_png(&colour, &io::colorize_labels(labels))?;
    Ok(vec![ids, colour])
}

/// 2nd and 98th percentile of the valid depths.
pub fn depth_range(depth: &iternet_core::DepthMap) -> (f32, f32) {
    let mut v: Vec<f32> = depth
        .data
        .iter()
        .copied()
        .filter(|d| iternet_core::is_valid_depth(*d))
        .collect();
    if v.is_empty() {
        return (0.5, 5.0);
    }
    v.sort_by(f32::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q) as usize];
    (at(0.02), at(0.98).max(at(0.02) + 1e-3))
}
