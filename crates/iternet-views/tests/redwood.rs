//! Real photos: Redwood frames 0, 2 and 4 of `../shared/data/rgbd-frames` (1.5° / 5 cm and
//! 3° / 10 cm apart per `trajectory.log`). With the sensor's depth under a per-view scale error
//! of ±10 % — what a monocular network gets wrong — the feature pipeline places the views
//! within 0.5° / 2 cm and recovers each view's scale error; 3-D↔3-D registration of the same
//! clouds cannot (every view's scale differs).

use iternet_core::camera::read_trajectory_log;
use iternet_core::io::{DepthEncoding, read_depth, read_rgb};
use iternet_core::{DepthMap, Intrinsics, RgbImage};
use iternet_geometry::rigid::pose_error;
use iternet_views::place::{PlaceConfig, ViewImage, place_views};
use iternet_views::scene::{SceneConfig, place_and_fuse};
use std::path::PathBuf;

fn redwood() -> PathBuf {
    iternet_core::reference::shared_data_dir()
        .unwrap()
        .join("rgbd-frames/redwood")
}

fn frames(scales: &[f32]) -> Vec<(RgbImage, DepthMap)> {
    let r = redwood();
    [0, 2, 4]
        .iter()
        .zip(scales)
        .map(|(i, s)| {
            let rgb = read_rgb(&r.join(format!("color/0000{i}.jpg"))).unwrap();
            let depth = read_depth(
                &r.join(format!("depth/0000{i}.png")),
                DepthEncoding::MILLIMETRES,
            )
            .unwrap()
            .map(|d| d * s);
            (rgb, depth)
        })
        .collect()
}

#[test]
fn views_placed_under_per_view_depth_scale_errors() {
    let scales = [1.1f32, 0.9, 1.0];
    let data = frames(&scales);
    let k = Intrinsics::parse("525,525,319.5,239.5", 640, 480).unwrap();
    let views: Vec<ViewImage<'_>> = data
        .iter()
        .map(|(rgb, depth)| ViewImage {
            rgb,
            intrinsics: k,
            depth,
            labels: None,
        })
        .collect();
    let traj = read_trajectory_log(&redwood().join("trajectory.log")).unwrap();
    let truth: Vec<_> = [0, 2, 4]
        .iter()
        .map(|&i| traj[0].inverse() * traj[i])
        .collect();

    let placement = place_views(&views, &PlaceConfig::default());
    for p in &placement.pairs {
        eprintln!("{p:?}");
        assert!(p.accepted, "pair {}-{}: {:?}", p.i, p.j, p.reason);
    }
    for (v, fp) in placement.views.iter().enumerate() {
        let (rot, t) = pose_error(&fp.pose.expect("placed"), &truth[v]);
        eprintln!(
            "view {v}: {rot:.3}° {:.2} cm, correction {:?}, reprojection {:?} px",
            t * 100.0,
            fp.correction,
            fp.median_reprojection_px
        );
        assert!(rot < 0.5 && t < 0.02, "view {v}: {rot}° {t} m");
        // The fitted correction undoes the scale error (up to the common gauge) at the view's
        // median depth (scale and shift trade off over one view's depth range).
        let mut d: Vec<f32> = data[v]
            .1
            .data
            .iter()
            .copied()
            .filter(|d| *d > 0.0)
            .collect();
        d.sort_by(f32::total_cmp);
        let m = d[d.len() / 2] as f64;
        let undone = fp.correction.apply(m) / m * scales[v] as f64;
        assert!(
            (undone - 1.0).abs() < 0.05,
            "view {v}: correction × error = {undone}"
        );
    }

    // The whole pipeline (guarded ICP polish, fusion) keeps them there.
    let scene = place_and_fuse(&views, &SceneConfig::default()).unwrap();
    for (v, r) in scene.registration.views.iter().enumerate() {
        let (rot, t) = pose_error(&r.pose.expect("placed"), &truth[v]);
        eprintln!(
            "fused view {v}: {rot:.3}° {:.2} cm {:?}",
            t * 100.0,
            scene.views[v].polish
        );
        assert!(rot < 0.5 && t < 0.02, "view {v}: {rot}° {t} m");
    }
}
