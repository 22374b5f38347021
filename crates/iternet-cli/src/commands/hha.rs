//! `iternet hha`: HHA encoding of a depth map (DESIGN §4).

use super::{parse_intrinsics, require_extension};
use anyhow::{Context, Result, bail};
use clap::Args;
use iternet_core::io::{self, DepthEncoding};
use iternet_geometry::hha::{self, HhaConfig};
use std::path::PathBuf;

/// Encode depth as HHA: R = horizontal disparity, G = height above the lowest point (cm),
/// B = angle between the surface normal and gravity (+38). Matches the original MATLAB code
/// of Gupta et al. (2014).
#[derive(Args, Debug)]
#[command(
    after_help = "Example (the NYU reference case):\n  iternet hha --depth ../shared/data/hha-nyu/depth.png \\\n    --raw-depth ../shared/data/hha-nyu/raw_depth.png --depth-scale 10000 \\\n    --intrinsics 518.8579,519.4696,325.5824,253.7362 --out hha.png"
)]
pub struct HhaArgs {
    /// Depth image (16-bit PNG/PGM), typically hole-filled.
    #[arg(long)]
    depth: PathBuf,
    /// Raw (measured) depth whose zeros mark missing pixels; without it, the invalid pixels of
    /// --depth are the missing ones.
    #[arg(long)]
    raw_depth: Option<PathBuf>,
    /// Depth units per metre (1000 = mm), or one of mm, tum, sun, nyu-raw.
    #[arg(long, default_value = "1000")]
    depth_scale: String,
    /// Camera intrinsics fx,fy,cx,cy in pixels.
    #[arg(long)]
    intrinsics: String,
    /// Treat cx, cy as 0-based (OpenCV) instead of the reference's 1-based MATLAB grid.
    #[arg(long)]
    zero_based: bool,
    /// Output 8-bit RGB PNG.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: HhaArgs) -> Result<()> {
    require_extension(&args.out, &["png"], "output")?;
    let encoding: DepthEncoding = args.depth_scale.parse().map_err(anyhow::Error::msg)?;
    let depth = io::read_depth(&args.depth, encoding)?;
    let missing: Vec<bool> = match &args.raw_depth {
        Some(raw_path) => {
            let raw = io::read_u16(raw_path)?;
            io::check_same_size(raw_path, &raw, "--depth", &depth)?;
            raw.data.iter().map(|&v| v == 0).collect()
        }
        None => depth
            .data
            .iter()
            .map(|&d| !iternet_core::image_buf::is_valid_depth(d))
            .collect(),
    };
    if missing.iter().all(|&m| m) {
        bail!(
            "{}: no measured depth pixel (all zero or invalid)",
            args.raw_depth.as_ref().unwrap_or(&args.depth).display()
        );
    }
    let k = parse_intrinsics(&args.intrinsics, depth.width, depth.height)?;
    let config = HhaConfig {
        one_based_pixels: !args.zero_based,
        ..HhaConfig::default()
    };
    let start = std::time::Instant::now();
    let result = hha::encode(&depth, &missing, &k, &config)
        .with_context(|| format!("encoding {}", args.depth.display()))?;
    tracing::info!(
        "HHA {}x{} in {:.1} ms; gravity (camera frame) [{:.4}, {:.4}, {:.4}], lowest point {:.1} cm",
        depth.width,
        depth.height,
        start.elapsed().as_secs_f64() * 1e3,
        result.gravity_down.x,
        result.gravity_down.y,
        result.gravity_down.z,
        result.lowest_point_cm
    );
    io::write_rgb_png(&args.out, &result.image)?;
    tracing::info!("wrote {}", args.out.display());
    Ok(())
}
