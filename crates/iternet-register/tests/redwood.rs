//! Real data: Redwood frames 0 and 4 of `../shared/data/rgbd-frames` (real depth, labels all
//! void; about 3° and 10 cm apart) register from identity to within 0.5° / 2 cm of the relative
//! pose given by their `trajectory.log`.

use iternet_core::Intrinsics;
use iternet_core::camera::read_trajectory_log;
use iternet_core::io::{DepthEncoding, read_depth, read_rgb};
use iternet_geometry::backproject::backproject;
use iternet_geometry::rigid::pose_error;
use iternet_geometry::voxel::voxel_downsample;
use iternet_register::fusion::{PipelineConfig, register_views};
use iternet_register::icp::Method;
use std::path::PathBuf;

fn redwood() -> PathBuf {
    iternet_core::reference::shared_data_dir()
        .unwrap()
        .join("rgbd-frames/redwood")
}

#[test]
fn redwood_frames_register_from_identity() {
    let r = redwood();
    let k = Intrinsics::parse("525,525,319.5,239.5", 640, 480).unwrap();
    let clouds: Vec<_> = [0, 4]
        .iter()
        .map(|i| {
            let rgb = read_rgb(&r.join(format!("color/0000{i}.jpg"))).unwrap();
            let depth = read_depth(
                &r.join(format!("depth/0000{i}.png")),
                DepthEncoding::MILLIMETRES,
            )
            .unwrap();
            voxel_downsample(&backproject(&depth, &k, Some(&rgb), None).unwrap(), 0.01).unwrap()
        })
        .collect();
    let poses = read_trajectory_log(&r.join("trajectory.log")).unwrap();
    let truth = poses[0].inverse() * poses[4];
    let (rot0, t0) = pose_error(&nalgebra::Isometry3::identity(), &truth);
    eprintln!("initial offset {rot0:.2}° {:.1} cm", 100.0 * t0);
    for method in [Method::SevenD, Method::PointToPlane] {
        let cfg = PipelineConfig {
            method,
            local: false,
            ..PipelineConfig::default()
        };
        let t = std::time::Instant::now();
        let result = register_views(&clouds, &cfg).unwrap();
        eprintln!(
            "{} took {:.2} s, {} iterations",
            method.name(),
            t.elapsed().as_secs_f64(),
            result.views[1].global.as_ref().unwrap().iterations
        );
        let est = result.views[1].pose.expect("registered");
        let (rot, t) = pose_error(&est, &truth);
        eprintln!("{}: {rot:.3}° {:.2} cm", method.name(), 100.0 * t);
        assert!(rot < 0.5 && t < 0.02, "{}: {rot}° {t} m", method.name());
    }
}
