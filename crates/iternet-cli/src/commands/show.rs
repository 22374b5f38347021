//! `iternet show`: a contact sheet of a dataset scene (colour | depth | labels per view).

use anyhow::{Context, Result};
use clap::Args;
use iternet_core::dataset::Dataset;
use iternet_core::io::{colorize_depth, colorize_labels, write_rgb_png};
use iternet_core::{ImageBuf, RgbImage};
use std::path::PathBuf;

/// Write a PNG with one row per view: the colour image, the depth map (near = blue, far =
/// red, invalid = black) and the NYU-40 labels in their palette.
#[derive(Args, Debug)]
pub struct ShowArgs {
    /// Dataset directory (iternet-rgbd or plain layout).
    #[arg(long)]
    dataset: PathBuf,
    /// Scene id (default: the first scene).
    #[arg(long)]
    scene: Option<String>,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
}

/// Places images side by side in rows (all images of a row share a height).
pub fn contact_sheet(rows: &[Vec<RgbImage>], gap: usize) -> RgbImage {
    let width = rows
        .iter()
        .map(|r| r.iter().map(|i| i.width + gap).sum::<usize>())
        .max()
        .unwrap_or(0);
    let height: usize = rows
        .iter()
        .map(|r| r.iter().map(|i| i.height).max().unwrap_or(0) + gap)
        .sum();
    let mut sheet = ImageBuf::filled(width.max(1), height.max(1), [255u8, 255, 255]);
    let mut y0 = 0;
    for row in rows {
        let mut x0 = 0;
        for img in row {
            for v in 0..img.height {
                for u in 0..img.width {
                    *sheet.get_mut(x0 + u, y0 + v) = *img.get(u, v);
                }
            }
            x0 += img.width + gap;
        }
        y0 += row.iter().map(|i| i.height).max().unwrap_or(0) + gap;
    }
    sheet
}

pub fn run(args: ShowArgs) -> Result<()> {
    let ds = Dataset::open(&args.dataset)?;
    let scene = match &args.scene {
        Some(s) => s.clone(),
        None => ds
            .scenes(None)?
            .into_iter()
            .next()
            .context("dataset has no scene")?,
    };
    let frames: Vec<_> = ds
        .frames(None)?
        .into_iter()
        .filter(|f| f.scene == scene)
        .collect();
    if frames.is_empty() {
        anyhow::bail!("{}: scene '{scene}' has no view", args.dataset.display());
    }
    let mut rows = Vec::new();
    for f in &frames {
        let frame = ds.load(f)?;
        let mut row = vec![frame.rgb.clone(), colorize_depth(&frame.depth, None)];
        if let Some(l) = &frame.labels {
            row.push(colorize_labels(l));
        }
        rows.push(row);
    }
    write_rgb_png(&args.out, &contact_sheet(&rows, 4))?;
    tracing::info!(
        "wrote {} ({} views of scene {scene})",
        args.out.display(),
        frames.len()
    );
    Ok(())
}
