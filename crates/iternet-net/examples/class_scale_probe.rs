//! How far a per-class depth scale could take the semantic branch: fits, on one dataset's
//! training split, the median of `log(true / cascade)` over the pixels of each *predicted*
//! class (IterNet's first iteration, mirror-averaged), and applies those factors to the
//! cascade of another dataset's frames. Prints rel and mean |log| of the cascade, of the
//! cascade times the fitted per-class factor, of one fitted global factor, and of per-class
//! factors fitted on the test frames themselves (an oracle bound).
//!
//! `cargo run --release -p iternet-net --example class_scale_probe -- MODEL FIT_DATA TEST_DATA
//! [FRAMES] [augment]` — FIT_DATA's `train` split (its first FRAMES frames, default 300; with
//! `augment`, each one augmented as training does), TEST_DATA's `all` split.

use std::path::Path;

use iternet_net::{InferenceOptions, IterNet};

const CLASSES: usize = iternet_net::preset::NUM_LABELS;
/// A class needs this many pixels to get a factor of its own (else 1).
const MIN_PIXELS: usize = 500;

/// A frame's first-iteration cascade depth (metric, network size), predicted labels and truth.
struct Frame {
    cascade: Vec<f32>,
    labels: Vec<u8>,
    truth: Vec<f32>,
}

fn frames(model: &IterNet, root: &str, split: &str, limit: usize, augment: bool) -> Vec<Frame> {
    let size = model.config.depth_size;
    let samples = iternet_net::data::load_split(Path::new(root), split, size, false)
        .unwrap_or_else(|e| panic!("{root}: {e}"));
    let options = InferenceOptions {
        iterations: 1,
        mirror_average: true,
        ..InferenceOptions::default()
    };
    samples
        .iter()
        .take(limit)
        .enumerate()
        .map(|(i, s)| {
            let s = if augment {
                iternet_net::data::augment(s, 77 + i as u64 * 7919, true)
            } else {
                s.clone()
            };
            let it = model
                .infer(&s.rgb, &s.intrinsics, options)
                .expect("inference");
            Frame {
                cascade: it[0].depth.data.clone(),
                labels: it[1].labels.as_ref().expect("K = 1").data.clone(),
                truth: s.depth.data.clone(),
            }
        })
        .collect()
}

/// Valid pixels of every frame as (cascade, class, truth).
fn pixels(frames: &[Frame]) -> impl Iterator<Item = (f64, usize, f64)> + '_ {
    frames.iter().flat_map(|f| {
        f.cascade
            .iter()
            .zip(&f.labels)
            .zip(&f.truth)
            .filter(|((d, _), t)| **t > 0.0 && t.is_finite() && **d > 0.0)
            .map(|((d, l), t)| (*d as f64, *l as usize, *t as f64))
    })
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Per-class log factors (`global`: one for every class).
fn fit(frames: &[Frame], global: bool) -> [f64; CLASSES] {
    let mut per: Vec<Vec<f64>> = vec![Vec::new(); CLASSES];
    for (d, l, t) in pixels(frames) {
        per[if global { 0 } else { l }].push(t.ln() - d.ln());
    }
    if global {
        return [median(per.swap_remove(0)); CLASSES];
    }
    let mut out = [0.0; CLASSES];
    for (c, v) in per.into_iter().enumerate() {
        if v.len() >= MIN_PIXELS {
            out[c] = median(v);
        }
    }
    out
}

/// (rel, mean |log|) of the cascade times each class's factor.
fn score(frames: &[Frame], log_factor: &[f64; CLASSES]) -> (f64, f64) {
    let (mut rel, mut log, mut n) = (0.0, 0.0, 0usize);
    for (d, l, t) in pixels(frames) {
        let p = d * log_factor[l].exp();
        rel += (p - t).abs() / t;
        log += (p.ln() - t.ln()).abs();
        n += 1;
    }
    (rel / n as f64, log / n as f64)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [model, fit_data, test_data] = &args[..3] else {
        eprintln!("usage: MODEL FIT_DATA TEST_DATA [FRAMES] [augment]");
        std::process::exit(2);
    };
    let limit = args.get(3).and_then(|n| n.parse().ok()).unwrap_or(300);
    let augment = args.iter().any(|a| a == "augment");
    let device = iternet_net::cpu_device();
    let model = IterNet::load(Path::new(model), &device).expect("model");
    let train = frames(&model, fit_data, "train", limit, augment);
    let test = frames(&model, test_data, "all", usize::MAX, false);
    let per_class = fit(&train, false);
    let shown: Vec<_> = per_class
        .iter()
        .enumerate()
        .filter(|(_, x)| **x != 0.0)
        .map(|(c, x)| format!("{}:{:+.3}", iternet_core::labels::name(c as u8), x))
        .collect();
    println!(
        "log factors fitted on {fit_data} (augmented: {augment}): {}",
        shown.join(" ")
    );
    let fmt = |(rel, log): (f64, f64)| format!("rel {rel:.4}, mean |log| {log:.4}");
    println!(
        "{test_data}, cascade:                  {}",
        fmt(score(&test, &[0.0; CLASSES]))
    );
    println!(
        "{test_data}, fitted global factor:     {}",
        fmt(score(&test, &fit(&train, true)))
    );
    println!(
        "{test_data}, fitted per-class factors: {}",
        fmt(score(&test, &per_class))
    );
    println!(
        "{test_data}, oracle per-class factors: {}",
        fmt(score(&test, &fit(&test, false)))
    );
}
