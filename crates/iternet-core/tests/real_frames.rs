//! The depth encodings of the real frames in `../shared/data/rgbd-frames/single` decode to
//! plausible indoor depth (metres) of the colour image's size.

use iternet_core::io::{DepthEncoding, check_same_size, read_depth, read_rgb};
use std::path::PathBuf;

fn single() -> PathBuf {
    iternet_core::reference::shared_data_dir()
        .unwrap()
        .join("rgbd-frames/single")
}

#[test]
fn nyu_sun_tum_depth_decode_to_metres() {
    let d = single();
    for (rgb, depth, enc) in [
        (
            "NYU_color.ppm",
            "NYU_depth.pgm",
            DepthEncoding::NyuRawKinect,
        ),
        ("SUN_color.jpg", "SUN_depth.png", DepthEncoding::SunRgbd),
        ("TUM_color.png", "TUM_depth.png", "tum".parse().unwrap()),
    ] {
        let colour = read_rgb(&d.join(rgb)).unwrap();
        let depth_map = read_depth(&d.join(depth), enc).unwrap();
        check_same_size(&d.join(depth), &depth_map, rgb, &colour).unwrap();
        let mut valid: Vec<f32> = depth_map
            .data
            .iter()
            .copied()
            .filter(|&v| v > 0.0)
            .collect();
        let frac = valid.len() as f64 / depth_map.len() as f64;
        valid.sort_by(f32::total_cmp);
        let median = valid[valid.len() / 2];
        eprintln!(
            "{depth}: {:.1}% valid, median {median:.2} m, range {:.2}–{:.2} m",
            100.0 * frac,
            valid[0],
            valid[valid.len() - 1]
        );
        assert!(frac > 0.5, "{depth}: only {frac} valid");
        assert!((0.5..6.0).contains(&median), "{depth}: median {median} m");
        assert!(
            valid[valid.len() - 1] <= 10.5,
            "{depth}: max {}",
            valid[valid.len() - 1]
        );
    }
}
