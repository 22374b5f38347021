//! Golden test of `IterNet::infer` with the bundled model: a fixed input (Redwood colour frame
//! 0 of `../shared/data`, resized to the small preset's 128×96, 60° field of view), K = 3, and
//! committed outputs per iteration — depth statistics and sampled pixels at a relative
//! tolerance of 1e-4, and label histograms and sampled labels within a few pixels.
//!
//! Any change to the model file, the networks, the CRF or the alternating inference that moves
//! an output fails here. After an intended change, regenerate the expected values with
//! `ITERNET_BLESS=1 cargo test --release -p iternet-recon --test golden_inference` and commit
//! `tests/golden/infer_redwood_128x96.json` with the change that explains it.

use std::path::PathBuf;

use iternet_core::Intrinsics;
use iternet_net::{InferenceOptions, Iteration};
use iternet_recon::{ModelChoice, load_model};
use serde::{Deserialize, Serialize};

const W: usize = 128;
const H: usize = 96;
/// Pixels sampled on a regular 4×4 grid.
const GRID: usize = 4;

#[derive(Debug, Serialize, Deserialize)]
struct Golden {
    input: String,
    iterations: Vec<IterationStats>,
}

#[derive(Debug, Serialize, Deserialize)]
struct IterationStats {
    k: usize,
    depth_mean: f64,
    depth_min: f32,
    depth_max: f32,
    /// Depth (m) at the grid pixels, row by row.
    depth_samples: Vec<f32>,
    /// Pixels per NYU-40 id (41 entries); absent for iteration 0.
    label_histogram: Option<Vec<usize>>,
    label_samples: Option<Vec<u8>>,
}

fn grid() -> Vec<(usize, usize)> {
    let mut g = Vec::new();
    for j in 0..GRID {
        for i in 0..GRID {
            g.push(((2 * i + 1) * W / (2 * GRID), (2 * j + 1) * H / (2 * GRID)));
        }
    }
    g
}

fn stats(k: usize, it: &Iteration) -> IterationStats {
    let d = &it.depth;
    assert_eq!(d.size(), (W, H));
    let n = d.data.len() as f64;
    IterationStats {
        k,
        depth_mean: d.data.iter().map(|&x| x as f64).sum::<f64>() / n,
        depth_min: d.data.iter().copied().fold(f32::MAX, f32::min),
        depth_max: d.data.iter().copied().fold(f32::MIN, f32::max),
        depth_samples: grid().iter().map(|&(u, v)| d.data[v * W + u]).collect(),
        label_histogram: it.labels.as_ref().map(|l| {
            let mut h = vec![0usize; 41];
            for &x in &l.data {
                h[x as usize] += 1;
            }
            h
        }),
        label_samples: it
            .labels
            .as_ref()
            .map(|l| grid().iter().map(|&(u, v)| l.data[v * W + u]).collect()),
    }
}

fn golden_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden/infer_redwood_128x96.json")
}

fn close(what: &str, got: f64, want: f64) {
    let tol = 1e-4 * want.abs().max(1.0);
    assert!(
        (got - want).abs() <= tol,
        "{what}: got {got}, expected {want} (tolerance {tol})"
    );
}

#[test]
fn bundled_model_inference_matches_the_committed_outputs() {
    let photo = iternet_core::reference::shared_data_dir()
        .unwrap()
        .join("rgbd-frames/redwood/color/00000.jpg");
    let rgb = iternet_core::io::read_rgb(&photo).unwrap().resized(W, H);
    let k = Intrinsics::from_horizontal_fov(W, H, 60f64.to_radians());
    let (model, _) = load_model(&ModelChoice::Bundled).unwrap();
    let out = model
        .infer(
            &rgb,
            &k,
            InferenceOptions {
                iterations: 3,
                ..Default::default()
            },
        )
        .unwrap();
    assert_eq!(out.len(), 4, "iterations 0..=3");
    let got = Golden {
        input: format!("rgbd-frames/redwood/color/00000.jpg resized to {W}x{H}, 60° hfov, K = 3"),
        iterations: out.iter().enumerate().map(|(k, it)| stats(k, it)).collect(),
    };
    if std::env::var_os("ITERNET_BLESS").is_some() {
        std::fs::create_dir_all(golden_path().parent().unwrap()).unwrap();
        std::fs::write(golden_path(), serde_json::to_vec_pretty(&got).unwrap()).unwrap();
        eprintln!("wrote {}", golden_path().display());
        return;
    }
    let want: Golden = serde_json::from_slice(&std::fs::read(golden_path()).unwrap()).unwrap();
    assert_eq!(got.input, want.input);
    assert_eq!(got.iterations.len(), want.iterations.len());
    for (g, w) in got.iterations.iter().zip(&want.iterations) {
        let k = g.k;
        close(&format!("k{k} depth mean"), g.depth_mean, w.depth_mean);
        close(
            &format!("k{k} depth min"),
            g.depth_min as f64,
            w.depth_min as f64,
        );
        close(
            &format!("k{k} depth max"),
            g.depth_max as f64,
            w.depth_max as f64,
        );
        for (i, (a, b)) in g.depth_samples.iter().zip(&w.depth_samples).enumerate() {
            close(&format!("k{k} depth sample {i}"), *a as f64, *b as f64);
        }
        match (&g.label_histogram, &w.label_histogram) {
            (None, None) => {}
            (Some(a), Some(b)) => {
                // Ties of the arg-max may flip under floating-point noise: a few pixels only.
                let moved: usize = a.iter().zip(b).map(|(x, y)| x.abs_diff(*y)).sum();
                assert!(
                    moved <= W * H / 500,
                    "k{k} label histogram moved by {moved} pixels:\n got {a:?}\nwant {b:?}"
                );
                let (sa, sb) = (g.label_samples.as_ref(), w.label_samples.as_ref());
                let differ = sa
                    .unwrap()
                    .iter()
                    .zip(sb.unwrap())
                    .filter(|(x, y)| x != y)
                    .count();
                assert!(differ <= 1, "k{k}: {differ} sampled labels differ");
            }
            (a, b) => panic!("k{k}: labels present {} vs {}", a.is_some(), b.is_some()),
        }
    }
}
