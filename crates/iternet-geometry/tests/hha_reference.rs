//! Conformance of the HHA encoder with the original MATLAB output on the NYU case of
//! `../shared/data/hha-nyu` (DESIGN §4; issue acceptance: disparity ±1 on ≥ 99.5 %, height ±2
//! on ≥ 99 %, angle ±3 on ≥ 95 % of pixels with raw depth > 0).

use iternet_core::Intrinsics;
use iternet_core::io::{DepthEncoding, read_depth, read_rgb, read_u16};
use iternet_geometry::hha::{HhaConfig, encode};
use std::path::PathBuf;

fn shared_data() -> PathBuf {
    iternet_core::reference::shared_data_dir().unwrap()
}

#[test]
fn matches_matlab_reference() {
    let dir = shared_data().join("hha-nyu");
    let enc = DepthEncoding::Scaled {
        units_per_metre: 10000.0,
    };
    let depth = read_depth(&dir.join("depth.png"), enc).unwrap();
    let raw = read_u16(&dir.join("raw_depth.png")).unwrap();
    let reference = read_rgb(&dir.join("matlab_hha.png")).unwrap();
    let k = Intrinsics::nyu_v2();
    let missing: Vec<bool> = raw.data.iter().map(|&v| v == 0).collect();
    let hha = encode(&depth, &missing, &k, &HhaConfig::default()).unwrap();
    let mut within = [0usize; 3];
    let tol = [1i32, 2, 3];
    let mut total = 0usize;
    let mut max_err = [0i32; 3];
    for (i, _) in missing.iter().enumerate().filter(|(_, m)| !**m) {
        total += 1;
        for c in 0..3 {
            let e = (hha.image.data[i][c] as i32 - reference.data[i][c] as i32).abs();
            max_err[c] = max_err[c].max(e);
            if e <= tol[c] {
                within[c] += 1;
            }
        }
    }
    let frac: Vec<f64> = within.iter().map(|&w| w as f64 / total as f64).collect();
    eprintln!(
        "HHA agreement over {total} measured pixels: disparity ±1 {:.4}%, height ±2 {:.4}%, angle ±3 {:.4}% (max errors {max_err:?}); gravity {:?}",
        100.0 * frac[0],
        100.0 * frac[1],
        100.0 * frac[2],
        hha.gravity_down
    );
    assert!(frac[0] >= 0.995, "disparity agreement {}", frac[0]);
    assert!(frac[1] >= 0.99, "height agreement {}", frac[1]);
    assert!(frac[2] >= 0.95, "angle agreement {}", frac[2]);
}
