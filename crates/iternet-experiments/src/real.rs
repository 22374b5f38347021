//! Real RGB-D frames with sensor depth (`../shared/data/rgbd-frames`) and the scores of a
//! predicted depth map against them (issue #11 "real-photo scoring"): the paper's metrics on
//! the metric prediction, the same metrics after median scaling (the usual protocol for
//! monocular depth of unknown scale), and the scale ratio `median(gt) / median(pred)` that says
//! how far the metric scale is off.

use std::path::Path;

use iternet_core::io::{DepthEncoding, read_depth_nonempty, read_photo};
use iternet_core::{DepthMap, Intrinsics, RgbImage};
use iternet_eval::depth::{Crop, DepthMetrics, image_metrics, median_scale};
use serde::Serialize;

use crate::ExperimentError;

/// One real frame: photo, sensor depth (metres, 0 = missing) and the camera.
#[derive(Debug, Clone)]
pub struct RealFrame {
    /// Short name, e.g. `redwood-00000`, `TUM`.
    pub name: String,
    pub rgb: RgbImage,
    pub depth: DepthMap,
    pub intrinsics: Intrinsics,
}

/// The frames of `rgbd-frames/` (its README lists them): Redwood 00000–00004, and the single
/// TUM, SUN RGB-D and NYU Depth v2 frames. A missing or unreadable file is an error naming it.
pub fn load_real_frames(root: &Path) -> Result<Vec<RealFrame>, ExperimentError> {
    let mut specs: Vec<(
        String,
        std::path::PathBuf,
        std::path::PathBuf,
        DepthEncoding,
        Intrinsics,
    )> = (0..5)
        .map(|i| {
            (
                format!("redwood-{i:05}"),
                root.join(format!("redwood/color/{i:05}.jpg")),
                root.join(format!("redwood/depth/{i:05}.png")),
                DepthEncoding::MILLIMETRES,
                Intrinsics::primesense(),
            )
        })
        .collect();
    let single = root.join("single");
    specs.push((
        "TUM".into(),
        single.join("TUM_color.png"),
        single.join("TUM_depth.png"),
        DepthEncoding::Scaled {
            units_per_metre: 5000.0,
        },
        Intrinsics::primesense(),
    ));
    specs.push((
        "SUN".into(),
        single.join("SUN_color.jpg"),
        single.join("SUN_depth.png"),
        DepthEncoding::SunRgbd,
        Intrinsics::primesense(),
    ));
    specs.push((
        "NYU".into(),
        single.join("NYU_color.ppm"),
        single.join("NYU_depth.pgm"),
        DepthEncoding::NyuRawKinect,
        Intrinsics::nyu_v2(),
    ));
    specs
        .into_iter()
        .map(|(name, color, depth, encoding, intrinsics)| {
            let rgb = read_photo(&color)?.rgb;
            let depth_map = read_depth_nonempty(&depth, encoding)?;
            if depth_map.size() != rgb.size() {
                return Err(ExperimentError::Source(format!(
                    "{}: depth is {}x{} but the photo {} is {}x{}",
                    depth.display(),
                    depth_map.width,
                    depth_map.height,
                    color.display(),
                    rgb.width,
                    rgb.height
                )));
            }
            Ok(RealFrame {
                name,
                rgb,
                depth: depth_map,
                intrinsics,
            })
        })
        .collect()
}

/// Scores of one predicted depth map against a frame's sensor depth.
#[derive(Debug, Clone, Serialize)]
pub struct RealScore {
    pub name: String,
    /// The metric prediction as it is.
    pub metric: DepthMetrics,
    /// The prediction times `scale_ratio`.
    pub median_scaled: DepthMetrics,
    /// `median(gt) / median(pred)` over valid pixels: 1 is the right metric scale, > 1 means the
    /// prediction puts the scene too close.
    pub scale_ratio: f64,
}

/// Scores `pred` (at the frame's size) against `frame`'s sensor depth.
pub fn score_real(frame: &RealFrame, pred: &DepthMap) -> Result<RealScore, ExperimentError> {
    let invalid = |cause: String| ExperimentError::Source(format!("{}: {cause}", frame.name));
    let metrics = |p: &DepthMap| -> Result<DepthMetrics, ExperimentError> {
        image_metrics(p, &frame.depth, Crop::None)
            .map_err(|e| invalid(e.to_string()))?
            .map(|(m, _)| m)
            .ok_or_else(|| invalid("no pixel with valid sensor depth and prediction".into()))
    };
    let metric = metrics(pred)?;
    let scale_ratio = median_scale(pred, &frame.depth)
        .ok_or_else(|| invalid("no pixel with valid sensor depth and prediction".into()))?;
    let scaled = pred.map(|&d| d * scale_ratio as f32);
    Ok(RealScore {
        name: frame.name.clone(),
        metric,
        median_scaled: metrics(&scaled)?,
        scale_ratio,
    })
}

/// The frames issue #11's real-photo targets are stated on.
pub const TARGET_FRAMES: [&str; 4] = ["redwood-00000", "redwood-00004", "TUM", "SUN"];

/// Issue #11's real-photo targets over [`TARGET_FRAMES`]: the mean median-scaled δ<1.25
/// (target ≥ 0.75) and how many frames have their metric scale within 0.8–1.25.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RealSummary {
    pub mean_median_scaled_delta1: f64,
    pub scale_within: usize,
    pub frames: usize,
}

/// [`RealSummary`] of `scores`; `None` when a target frame is missing from them.
pub fn summarise_targets(scores: &[RealScore]) -> Option<RealSummary> {
    let picked: Vec<&RealScore> = TARGET_FRAMES
        .iter()
        .map(|name| scores.iter().find(|s| s.name == *name))
        .collect::<Option<_>>()?;
    let n = picked.len();
    Some(RealSummary {
        mean_median_scaled_delta1: picked.iter().map(|s| s.median_scaled.delta1).sum::<f64>()
            / n as f64,
        scale_within: picked
            .iter()
            .filter(|s| (0.8..=1.25).contains(&s.scale_ratio))
            .count(),
        frames: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shared() -> std::path::PathBuf {
        iternet_core::reference::shared_data_dir()
            .expect("../shared/data")
            .join("rgbd-frames")
    }

    #[test]
    fn every_real_frame_loads_with_plausible_depth() {
        let frames = load_real_frames(&shared()).expect("../shared/data/rgbd-frames");
        assert_eq!(frames.len(), 8);
        for f in &frames {
            let valid: Vec<f32> = f
                .depth
                .data
                .iter()
                .copied()
                .filter(|&d| d > 0.1 && d < 10.0)
                .collect();
            assert!(
                valid.len() > f.depth.len() / 3,
                "{}: {} valid",
                f.name,
                valid.len()
            );
            let mean = valid.iter().sum::<f32>() / valid.len() as f32;
            assert!((0.5..6.0).contains(&mean), "{}: mean depth {mean}", f.name);
        }
    }

    #[test]
    fn a_prediction_twice_too_far_scores_ratio_one_half() {
        let frames = load_real_frames(&shared()).unwrap();
        let f = &frames[0];
        let pred = f.depth.map(|&d| if d > 0.0 { 2.0 * d } else { 1.0 });
        let s = score_real(f, &pred).unwrap();
        assert!((s.scale_ratio - 0.5).abs() < 1e-3, "{}", s.scale_ratio);
        assert!((s.metric.rel - 1.0).abs() < 1e-3);
        assert!(s.median_scaled.rel < 1e-3 && s.median_scaled.delta1 > 0.999);
    }

    #[test]
    fn a_missing_frame_is_an_error_naming_it() {
        let err = load_real_frames(Path::new("/nonexistent/rgbd")).unwrap_err();
        assert!(
            err.to_string()
                .contains("/nonexistent/rgbd/redwood/color/00000.jpg"),
            "{err}"
        );
    }

    #[test]
    fn the_target_summary_averages_the_four_frames_and_counts_scales_in_range() {
        let frames = load_real_frames(&shared()).unwrap();
        // Each frame's sensor depth scaled by its own factor: δ = 1 after median scaling, the
        // scale ratio is 1 / factor.
        let factors = |name: &str| match name {
            "redwood-00000" => 1.0,
            "redwood-00004" => 1.5,
            "TUM" => 0.9,
            "SUN" => 0.5,
            _ => 3.0,
        };
        let scores: Vec<RealScore> = frames
            .iter()
            .map(|f| {
                let pred = f
                    .depth
                    .map(|&d| if d > 0.0 { d * factors(&f.name) } else { 2.0 });
                score_real(f, &pred).unwrap()
            })
            .collect();
        let s = summarise_targets(&scores).unwrap();
        assert_eq!(s.frames, 4);
        assert!((s.mean_median_scaled_delta1 - 1.0).abs() < 1e-9, "{s:?}");
        // Ratios 1, 0.67, 1.11, 2: two within 0.8–1.25.
        assert_eq!(s.scale_within, 2);
        let without_sun: Vec<RealScore> = scores.into_iter().filter(|s| s.name != "SUN").collect();
        assert_eq!(summarise_targets(&without_sun), None);
    }
}
