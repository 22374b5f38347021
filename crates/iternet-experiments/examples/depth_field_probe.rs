//! How much of a view's predicted-depth error a per-view correction of each kind could remove,
//! if it were fitted to the truth (an oracle bound for the per-view depth alignment of
//! DESIGN §6b): the mean absolute depth error (cm) of each view raw, after the best scale,
//! the best scale + shift, and the best smooth field `d' = d · s(u, v) + b` with `s` a
//! polynomial of degree 1 or 2 in the normalised pixel coordinates.
//!
//! `cargo run --release -p iternet-experiments --example depth_field_probe -- DATASET pred:DIR`

use iternet_core::dataset::Dataset;
use iternet_experiments::scene::{DepthSource, LabelSource, load_scene};
use nalgebra::{DMatrix, DVector};

/// Basis functions of the field: scale terms (times d) of degree ≤ `degree`, then a shift if
/// `shift`.
fn basis(d: f64, u: f64, v: f64, degree: usize, shift: bool) -> Vec<f64> {
    let mut b = vec![d];
    if degree >= 1 {
        b.extend([d * u, d * v]);
    }
    if degree >= 2 {
        b.extend([d * u * u, d * u * v, d * v * v]);
    }
    if shift {
        b.push(1.0);
    }
    b
}

/// `|row · x − truth|`: one sample's error under the fitted field.
fn residual(row: &[f64], x: &DVector<f64>, truth: f64) -> f64 {
    (row.iter().zip(x.iter()).map(|(a, b)| a * b).sum::<f64>() - truth).abs()
}

/// Least squares with a few reweighting passes (Huber-like, 10 cm), returning the mean abs error.
fn fit_error(samples: &[(f64, f64, f64, f64)], degree: usize, shift: bool) -> f64 {
    let rows: Vec<Vec<f64>> = samples
        .iter()
        .map(|&(d, u, v, _)| basis(d, u, v, degree, shift))
        .collect();
    let n = rows[0].len();
    let mut w = vec![1.0; samples.len()];
    let mut x = DVector::zeros(n);
    for _ in 0..5 {
        let mut ata = DMatrix::<f64>::zeros(n, n);
        let mut atb = DVector::<f64>::zeros(n);
        for ((r, s), wi) in rows.iter().zip(samples).zip(&w) {
            for i in 0..n {
                atb[i] += wi * r[i] * s.3;
                for j in 0..n {
                    ata[(i, j)] += wi * r[i] * r[j];
                }
            }
        }
        x = ata.lu().solve(&atb).unwrap_or(x);
        for ((r, s), wi) in rows.iter().zip(samples).zip(w.iter_mut()) {
            let e = residual(r, &x, s.3);
            *wi = if e < 0.1 { 1.0 } else { 0.1 / e };
        }
    }
    rows.iter()
        .zip(samples)
        .map(|(r, s)| residual(r, &x, s.3))
        .sum::<f64>()
        / samples.len() as f64
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let ds = Dataset::open(std::path::Path::new(&args[1]))?;
    let pred = DepthSource::parse(&args[2])?;
    let labels = LabelSource::GroundTruth;
    let kinds = ["raw", "scale", "scale+shift", "field deg 1", "field deg 2"];
    let mut totals = vec![0.0; kinds.len()];
    let mut count = 0;
    println!(
        "{:<24} {}",
        "view",
        kinds.map(|k| format!("{k:>12}")).join("")
    );
    for scene in ds.scenes(None)? {
        let p = load_scene(&ds, &scene, &pred, &labels)?;
        let g = load_scene(&ds, &scene, &DepthSource::GroundTruth, &labels)?;
        for (pv, gv) in p.views.iter().zip(&g.views) {
            let (w, h) = pv.frame.depth.size();
            let mut samples = Vec::new();
            for y in (0..h).step_by(2) {
                for x in (0..w).step_by(2) {
                    let d = *pv.frame.depth.get(x, y) as f64;
                    let t = *gv.frame.depth.get(x, y) as f64;
                    if d > 0.05 && t > 0.05 && d.is_finite() && t.is_finite() && t < 8.0 {
                        let u = 2.0 * x as f64 / w as f64 - 1.0;
                        let v = 2.0 * y as f64 / h as f64 - 1.0;
                        samples.push((d, u, v, t));
                    }
                }
            }
            if samples.len() < 100 {
                continue;
            }
            let raw = samples.iter().map(|s| (s.0 - s.3).abs()).sum::<f64>() / samples.len() as f64;
            let errs = [
                raw,
                fit_error(&samples, 0, false),
                fit_error(&samples, 0, true),
                fit_error(&samples, 1, true),
                fit_error(&samples, 2, true),
            ];
            println!(
                "{:<24} {}",
                format!("{}/{}", scene, pv.id.view),
                errs.map(|e| format!("{:>12.1}", e * 100.0)).join("")
            );
            for (t, e) in totals.iter_mut().zip(errs) {
                *t += e;
            }
            count += 1;
        }
    }
    println!(
        "{:<24} {}",
        format!("mean of {count} (cm)"),
        totals
            .iter()
            .map(|t| format!("{:>12.1}", t / count as f64 * 100.0))
            .collect::<Vec<_>>()
            .join("")
    );
    Ok(())
}
