//! How far a per-class depth scale could take the semantic branch: fits, on one dataset's
//! training split, the median of `log(true / cascade)` over the pixels of each *predicted*
//! class (IterNet's first iteration, mirror-averaged), and applies those factors to the
//! cascade of another dataset's frames. Prints rel and mean |log| of the cascade, of the
//! cascade times the fitted per-class factor, of one fitted global factor, and of per-class
//! factors fitted on the test frames themselves (an oracle bound).
//!
//! With `binned`, a factor per class *and* band of the cascade's own depth (< 1.5, 1.5–2.5,
//! 2.5–3.5, ≥ 3.5 m): what a branch that also sees the depth it corrects could learn.
//!
//! `cargo run --release -p iternet-net --example class_scale_probe -- MODEL FIT_DATA[,FIT_DATA…]
//! TEST_DATA[,TEST_DATA…] [FRAMES] [augment] [binned]` — each FIT_DATA's `train` split (its
//! first FRAMES frames, default 300; with `augment`, each one augmented as training does), each
//! TEST_DATA's `all` split, scored one by one.

use std::path::Path;

use iternet_net::{InferenceOptions, IterNet};

const CLASSES: usize = iternet_net::preset::NUM_LABELS;
/// Upper edges of the cascade-depth bands of `binned` (m).
const BANDS: [f64; 3] = [1.5, 2.5, 3.5];
const BINS: usize = CLASSES * (BANDS.len() + 1);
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
                iternet_net::data::augment(
                    s,
                    77 + i as u64 * 7919,
                    true,
                    iternet_net::data::DEFAULT_MAX_ZOOM as f32,
                )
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

/// The factor a pixel of `class` at cascade depth `d` gets.
fn key(d: f64, class: usize, binned: bool) -> usize {
    if binned {
        class * (BANDS.len() + 1) + BANDS.iter().filter(|&&e| d >= e).count()
    } else {
        class
    }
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

/// Log factors per key (`global`: one for every pixel).
fn fit(frames: &[Frame], global: bool, binned: bool) -> Vec<f64> {
    let mut per: Vec<Vec<f64>> = vec![Vec::new(); BINS];
    for (d, l, t) in pixels(frames) {
        per[if global { 0 } else { key(d, l, binned) }].push(t.ln() - d.ln());
    }
    if global {
        return vec![median(per.swap_remove(0)); BINS];
    }
    per.into_iter()
        .map(|v| {
            if v.len() >= MIN_PIXELS {
                median(v)
            } else {
                0.0
            }
        })
        .collect()
}

/// (rel, mean |log|) of the cascade times each pixel's factor.
fn score(frames: &[Frame], log_factor: &[f64], binned: bool) -> (f64, f64) {
    let (mut rel, mut log, mut n) = (0.0, 0.0, 0usize);
    for (d, l, t) in pixels(frames) {
        let p = d * log_factor[key(d, l, binned)].exp();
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
    let binned = args.iter().any(|a| a == "binned");
    let device = iternet_net::cpu_device();
    let model = IterNet::load(Path::new(model), &device).expect("model");
    let train: Vec<Frame> = fit_data
        .split(',')
        .flat_map(|d| frames(&model, d, "train", limit, augment))
        .collect();
    let fitted = fit(&train, false, binned);
    if !binned {
        let shown: Vec<_> = fitted[..CLASSES]
            .iter()
            .enumerate()
            .filter(|(_, x)| **x != 0.0)
            .map(|(c, x)| format!("{}:{:+.3}", iternet_core::labels::name(c as u8), x))
            .collect();
        println!(
            "log factors fitted on {fit_data} (augmented: {augment}): {}",
            shown.join(" ")
        );
    }
    let global = fit(&train, true, false);
    let fmt = |(rel, log): (f64, f64)| format!("rel {rel:.4}, mean |log| {log:.4}");
    let per = if binned {
        "per-class-and-depth"
    } else {
        "per-class"
    };
    for test_data in test_data.split(',') {
        let test = frames(&model, test_data, "all", usize::MAX, false);
        let none = vec![0.0; BINS];
        println!(
            "{test_data}, cascade:                  {}",
            fmt(score(&test, &none, false))
        );
        println!(
            "{test_data}, fitted global factor:     {}",
            fmt(score(&test, &global, false))
        );
        println!(
            "{test_data}, fitted {per} factors: {}",
            fmt(score(&test, &fitted, binned))
        );
        let oracle = fit(&test, false, binned);
        println!(
            "{test_data}, oracle {per} factors: {}",
            fmt(score(&test, &oracle, binned))
        );
    }
}
