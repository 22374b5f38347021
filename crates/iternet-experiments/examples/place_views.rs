//! Feature placement alone on every scene of a dataset, with per-view pose errors and every
//! pair's two-view report: the quick loop for tuning `iternet_views` (the full comparison is
//! `iternet eval registration`).
//!
//! `cargo run --release -p iternet-experiments --example place_views -- DATASET pred:DIR`
//! (or `gt` / `corrupt` for the depth). Settings from the environment: `DEPTH_SIGMA`,
//! `CONTRAST`, `RATIO`, `MIN_INLIERS`, `UPSAMPLE_BELOW`, `PNP_PX`, `MAX_FEATURES`.

use iternet_core::dataset::Dataset;
use iternet_experiments::scene::{DepthSource, LabelSource, load_scene};
use iternet_geometry::rigid::pose_error;
use iternet_views::place::{PlaceConfig, place_views};

fn env<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let ds = Dataset::open(std::path::Path::new(&args[1]))?;
    let depth = DepthSource::parse(args.get(2).map_or("gt", |s| s.as_str()))?;
    let labels = LabelSource::resolve(&depth, None)?;
    let mut cfg = PlaceConfig::default();
    cfg.refine.depth_sigma = env("DEPTH_SIGMA", cfg.refine.depth_sigma);
    cfg.features.contrast_threshold = env("CONTRAST", cfg.features.contrast_threshold);
    cfg.features.ratio = env("RATIO", cfg.features.ratio);
    cfg.features.upsample_below_width = env("UPSAMPLE_BELOW", cfg.features.upsample_below_width);
    cfg.features.max_features = env("MAX_FEATURES", cfg.features.max_features);
    cfg.two_view.min_inliers = env("MIN_INLIERS", cfg.two_view.min_inliers);
    cfg.two_view.pnp_threshold_px = env("PNP_PX", cfg.two_view.pnp_threshold_px);
    cfg.two_view.max_rotation_disagreement_deg =
        env("ROT_DIS", cfg.two_view.max_rotation_disagreement_deg);
    let (mut ok, mut total) = (0, 0);
    let t = std::time::Instant::now();
    for scene in ds.scenes(None)? {
        let loaded = load_scene(&ds, &scene, &depth, &labels)?;
        let truth = loaded.relative_truth();
        let p = place_views(&loaded.images(), &cfg);
        for r in &p.pairs {
            println!(
                "{scene} pair {}-{}: {} matches, pnp {} E {:?} H {:?} dis {:.2?} {}",
                r.i,
                r.j,
                r.matches,
                r.pnp_inliers,
                r.essential_inliers,
                r.homography_inliers,
                r.rotation_disagreement_deg,
                r.reason.clone().unwrap_or_else(|| "ok".into())
            );
        }
        for (v, fp) in p.views.iter().enumerate().skip(1) {
            total += 1;
            let (rot0, t0) = pose_error(&iternet_core::Pose::identity(), &truth[v]);
            match fp.pose {
                Some(pose) => {
                    let (rot, tr) = pose_error(&pose, &truth[v]);
                    ok += usize::from(rot < 5.0 && tr < 0.1);
                    println!(
                        "{scene} view {v}: {rot:.2}° {:.1} cm (motion {rot0:.1}° {:.1} cm) kp {} obs {} reproj {:.2?} corr {:.3}/{:.3}",
                        tr * 100.0,
                        t0 * 100.0,
                        fp.keypoints,
                        fp.observations,
                        fp.median_reprojection_px,
                        fp.correction.scale,
                        fp.correction.shift
                    );
                }
                None => println!(
                    "{scene} view {v}: unplaced (motion {rot0:.1}° {:.1} cm)",
                    t0 * 100.0
                ),
            }
        }
    }
    println!(
        "placed within 5° / 10 cm: {ok}/{total} in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    Ok(())
}
