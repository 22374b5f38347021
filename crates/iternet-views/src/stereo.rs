//! Multi-view stereo refinement of the placed views' monocular depth (beyond the paper:
//! once the features have placed the cameras, the photos themselves measure depth wherever
//! they have texture).
//!
//! For each placed view (the *reference*), a plane sweep (Collins 1996; Gallup et al. 2007)
//! over fronto-parallel planes sampled uniformly in inverse depth warps every other placed
//! view's grayscale photo into the reference through the plane's homography
//! `H = K_s (R + t nᵀ / d) K_r⁻¹` (`(R, t)` = `T_source_from_reference`, `n = (0, 0, 1)`), and
//! scores the warped image against the reference by zero-mean normalised cross-correlation
//! (ZNCC) over a square window from separable window sums. Per pixel, the score of a plane is
//! the mean of the best two sources (the others may be occluded there), and only planes within
//! ±[`StereoConfig::prior_range`] of the view's corrected predicted depth are searched, so the
//! monocular depth is the prior that rules out far-off matches. A plane is scored only at the
//! pixels that search it (about a sixth of the image each with the defaults), and warped only
//! where their windows reach.
//!
//! A pixel's stereo depth (parabola-refined in inverse depth) is accepted only where the
//! reference window has texture, the best score is high, the peak is unique (no other plane
//! outside its neighbourhood scores nearly as well) and the baseline resolves depth there
//! (adjacent planes move the window by enough pixels in some source). Accepted pixels take the
//! stereo depth; the rest keep the prior scaled by the ratio stereo / prior spread from nearby
//! accepted pixels (normalised convolution), which fades to 1 away from any.

use iternet_core::{DepthMap, Intrinsics, Pose};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use serde::Serialize;

/// Settings of [`refine_depth`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoConfig {
    /// Fronto-parallel planes of the sweep (uniform in inverse depth over the scene's range).
    pub planes: usize,
    /// ZNCC window radius (px; the window is `2r + 1` square).
    pub window_radius: usize,
    /// Only depths within prior·(1 ± this) are searched.
    pub prior_range: f64,
    /// Smallest accepted mean ZNCC of the best two sources.
    pub min_score: f32,
    /// The best plane outside ±3 planes of the peak must score at least this much lower.
    pub min_uniqueness: f32,
    /// Smallest standard deviation of the reference window (grey levels of 255).
    pub min_texture: f32,
    /// Smallest shift (px) of the window in the source that moves most between the two ends
    /// of the searched range: below it the baseline does not resolve depth there. 6 px: on
    /// the Redwood photos (5–10 cm baselines, poses ≈ 2 cm off) 4 px let stereo worsen the
    /// fused depth (median-scaled rel 0.180 → 0.199), 6 px leaves it at 0.182 and keeps the
    /// demo room's gain (fused accuracy 11.9 → 8.1 cm).
    pub min_range_shift_px: f64,
    /// σ (px) of the normalised convolution that spreads the stereo / prior ratio.
    pub spread_sigma_px: f64,
    /// Weight of the ratio 1 (the prior as it is) in the spread, against accepted pixels'
    /// Gaussian weights.
    pub spread_prior_weight: f64,
}

impl Default for StereoConfig {
    fn default() -> Self {
        StereoConfig {
            planes: 64,
            window_radius: 3,
            prior_range: 0.3,
            min_score: 0.8,
            min_uniqueness: 0.05,
            min_texture: 4.0,
            min_range_shift_px: 6.0,
            spread_sigma_px: 6.0,
            spread_prior_weight: 1.0,
        }
    }
}

/// A placed view as the sweep sees it.
#[derive(Debug, Clone)]
pub struct StereoView {
    /// Grayscale photo (0..255) at the resolution of `intrinsics`.
    pub gray: Vec<f32>,
    /// Corrected predicted depth (m, 0 where invalid), same resolution.
    pub depth: DepthMap,
    pub intrinsics: Intrinsics,
    /// `T_first_from_view`.
    pub pose: Pose,
}

/// What the refinement did to one view.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StereoStats {
    /// Fraction of the view's valid pixels whose stereo depth was accepted.
    pub accepted_fraction: f64,
    /// Median |stereo − prior| / prior over accepted pixels.
    pub median_change: f64,
    /// Other views the sweep used.
    pub sources: usize,
}

/// The planes one pixel searches, `k_lo..=k_hi` (prior·(1 ± range)), and the width of that
/// range in planes (fractional: the range's ends need not fall on planes).
#[derive(Debug, Clone, Copy)]
struct Search {
    k_lo: usize,
    k_hi: usize,
    range_planes: f64,
}

/// Half-open column range `[start, end)` of one image row; empty when `start >= end`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Span {
    start: usize,
    end: usize,
}

impl Span {
    const EMPTY: Span = Span {
        start: usize::MAX,
        end: 0,
    };

    fn is_empty(self) -> bool {
        self.start >= self.end
    }

    /// The smallest span holding both.
    fn hull(self, other: Span) -> Span {
        Span {
            start: self.start.min(other.start),
            end: self.end.max(other.end),
        }
    }

    /// Grown by `r` on both sides, clamped to a row of `w` pixels.
    fn dilated(self, r: usize, w: usize) -> Span {
        if self.is_empty() {
            return self;
        }
        Span {
            start: self.start.saturating_sub(r),
            end: (self.end + r).min(w),
        }
    }
}

/// Box sums of a `w × h` image over `(2r+1)²` windows (clamped at the borders: the window
/// shrinks), separable: a sliding sum along each row (a row is short enough that the f32
/// running total does not drift measurably on grey levels about 128), then the rows added.
fn box_sum(img: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let mut rows = vec![0f32; w * h];
    for y in 0..h {
        let line = &img[y * w..(y + 1) * w];
        let dst = &mut rows[y * w..(y + 1) * w];
        let mut acc: f32 = line[..(r + 1).min(w)].iter().sum();
        dst[0] = acc;
        for x in 1..w {
            if x + r < w {
                acc += line[x + r];
            }
            if x > r {
                acc -= line[x - r - 1];
            }
            dst[x] = acc;
        }
    }
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
        let dst = &mut out[y * w..(y + 1) * w];
        for yy in y0..y1 {
            for (d, v) in dst.iter_mut().zip(&rows[yy * w..(yy + 1) * w]) {
                *d += v;
            }
        }
    }
    out
}

/// The number of pixels of each clamped `(2r+1)²` window of a `w × h` image.
fn box_count(w: usize, h: usize, r: usize) -> Vec<f32> {
    let span = |i: usize, n: usize| ((i + r + 1).min(n) - i.saturating_sub(r)) as f32;
    (0..w * h)
        .map(|i| span(i % w, w) * span(i / w, h))
        .collect()
}

fn bilinear(img: &[f32], w: usize, h: usize, x: f64, y: f64) -> Option<f32> {
    if !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f64 && y <= (h - 1) as f64) {
        return None;
    }
    let x0 = (x.floor() as usize).min(w - 2);
    let y0 = (y.floor() as usize).min(h - 2);
    let fx = (x - x0 as f64) as f32;
    let fy = (y - y0 as f64) as f32;
    let i = y0 * w + x0;
    let top = img[i] * (1.0 - fx) + img[i + 1] * fx;
    let bottom = img[i + w] * (1.0 - fx) + img[i + w + 1] * fx;
    Some(top * (1.0 - fy) + bottom * fy)
}

fn kinv(k: &Intrinsics) -> Matrix3<f64> {
    Matrix3::new(
        1.0 / k.fx,
        0.0,
        -k.cx / k.fx,
        0.0,
        1.0 / k.fy,
        -k.cy / k.fy,
        0.0,
        0.0,
        1.0,
    )
}

/// ZNCC of the reference against one source warped through the plane at depth `d`, for
/// every pixel (NaN where the window leaves the source or has no texture).
struct Reference<'a> {
    view: &'a StereoView,
    /// Grey levels − 128.
    centred: Vec<f32>,
    /// Pixels per window.
    count: Vec<f32>,
    mean: Vec<f32>,
    std: Vec<f32>,
    r: usize,
}

impl<'a> Reference<'a> {
    fn new(view: &'a StereoView, r: usize) -> Self {
        let (w, h) = view.depth.size();
        // Grey levels about 128: ZNCC does not change, the f32 sums of squares stay small.
        let centred: Vec<f32> = view.gray.iter().map(|g| g - 128.0).collect();
        let n = box_count(w, h, r);
        let s = box_sum(&centred, w, h, r);
        let sq: Vec<f32> = centred.iter().map(|g| g * g).collect();
        let s2 = box_sum(&sq, w, h, r);
        let mean: Vec<f32> = s.iter().zip(&n).map(|(s, n)| s / n).collect();
        let std: Vec<f32> = s2
            .iter()
            .zip(&n)
            .zip(&mean)
            .map(|((s2, n), m)| (s2 / n - m * m).max(0.0).sqrt())
            .collect();
        Reference {
            view,
            centred,
            count: n,
            mean,
            std,
            r,
        }
    }

    /// Homography reference pixel → source pixel of the plane `z = d` (reference frame).
    fn homography(&self, source: &StereoView, d: f64) -> Matrix3<f64> {
        let s_from_r = source.pose.inverse() * self.view.pose;
        let rot = s_from_r.rotation.to_rotation_matrix().into_inner();
        let t = s_from_r.translation.vector;
        let n = Vector3::new(0.0, 0.0, 1.0);
        source.intrinsics.matrix() * (rot + t * n.transpose() / d) * kinv(&self.view.intrinsics)
    }

    /// ZNCC of the reference against `source` warped through the plane `z = d`, at the
    /// pixels of each row's `scored` span (NaN elsewhere, where the window leaves the source
    /// or where either window has no texture). Only the rows and columns those windows cover
    /// are warped: a pixel searches a few of the planes (its prior's range), so most of each
    /// plane's image is never looked at.
    fn zncc(&self, source: &StereoView, d: f64, scored: &[Span]) -> Vec<f32> {
        let (w, h) = self.view.depth.size();
        let (sw, sh) = source.depth.size();
        let r = self.r;
        let hm = self.homography(source, d);
        let step = hm.column(0).into_owned();
        // Row sums of the window statistics (valid, warped, warped², warped × reference) on
        // every row some scored window reaches, over the columns it needs. Each sum adds its
        // window's pixels in order (no running total), so a pixel's score does not depend on
        // which other pixels are scored.
        let mut row_sums = vec![[0f32; 4]; w * h];
        let mut stats = vec![[0f32; 4]; w];
        for yy in 0..h {
            let need = (yy.saturating_sub(r)..(yy + r + 1).min(h))
                .fold(Span::EMPTY, |acc, y| acc.hull(scored[y]));
            if need.is_empty() {
                continue;
            }
            let warp = need.dilated(r, w);
            let base = hm * Vector3::new(0.0, yy as f64, 1.0);
            let reference = &self.centred[yy * w..(yy + 1) * w];
            for x in warp.start..warp.end {
                let p = base + step * x as f64;
                let g = (p.z > 1e-9)
                    .then(|| bilinear(&source.gray, sw, sh, p.x / p.z, p.y / p.z))
                    .flatten();
                stats[x] = match g {
                    Some(g) => {
                        let g = g - 128.0;
                        [1.0, g, g * g, g * reference[x]]
                    }
                    None => [0.0; 4],
                };
            }
            for x in need.start..need.end {
                let mut acc = [0f32; 4];
                for s in &stats[x.saturating_sub(r)..(x + r + 1).min(w)] {
                    accumulate(&mut acc, *s);
                }
                row_sums[yy * w + x] = acc;
            }
        }
        let mut out = vec![f32::NAN; w * h];
        for (y, span) in scored.iter().enumerate() {
            let rows = y.saturating_sub(r)..(y + r + 1).min(h);
            for x in span.start..span.end.min(w) {
                let i = y * w + x;
                let mut sum = [0f32; 4];
                for yy in rows.clone() {
                    accumulate(&mut sum, row_sums[yy * w + x]);
                }
                let [sv, sw_, sw2, sx] = sum;
                let n = self.count[i];
                if sv < n - 0.5 {
                    continue;
                }
                let m = sw_ / n;
                let var = (sw2 / n - m * m).max(0.0);
                let cov = sx / n - m * self.mean[i];
                let denom = var.sqrt() * self.std[i];
                if denom >= 1e-3 {
                    out[i] = cov / denom;
                }
            }
        }
        out
    }
}

/// `acc += v`, channel by channel.
fn accumulate(acc: &mut [f32; 4], v: [f32; 4]) {
    for (a, v) in acc.iter_mut().zip(v) {
        *a += v;
    }
}

/// One pass of a zero-padded 1-D filter `kernel` (odd length, centred) over a `w × h` image
/// along rows (`step` 1) or columns (`step` w).
fn gaussian_pass(img: &[f64], w: usize, h: usize, kernel: &[f64], step: usize) -> Vec<f64> {
    let radius = (kernel.len() / 2) as isize;
    let len = if step == 1 { w } else { h } as isize;
    (0..w * h)
        .map(|i| {
            let at = if step == 1 { i % w } else { i / w } as isize;
            kernel
                .iter()
                .enumerate()
                .map(|(j, kv)| (at + j as isize - radius, kv))
                .filter(|(p, _)| *p >= 0 && *p < len)
                .map(|(p, kv)| kv * img[(i as isize + (p - at) * step as isize) as usize])
                .sum()
        })
        .collect()
}

/// Refines `views[reference]`'s depth by the plane sweep against the other views (see the
/// module doc); returns the refined depth and what was done. With no other view the depth is
/// returned as it is.
pub fn refine_depth(
    views: &[StereoView],
    reference: usize,
    cfg: &StereoConfig,
) -> (DepthMap, StereoStats) {
    let rv = &views[reference];
    let (w, h) = rv.depth.size();
    let sources: Vec<&StereoView> = views
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != reference)
        .map(|(_, v)| v)
        .collect();
    let mut valid_depths: Vec<f32> = rv
        .depth
        .data
        .iter()
        .copied()
        .filter(|d| *d > 0.0 && d.is_finite())
        .collect();
    if sources.is_empty() || valid_depths.len() < 100 {
        return (rv.depth.clone(), StereoStats::default());
    }
    valid_depths.sort_by(f32::total_cmp);
    let lo = valid_depths[valid_depths.len() / 100] as f64 / (1.0 + cfg.prior_range);
    let hi = valid_depths[valid_depths.len() * 99 / 100] as f64 * (1.0 + cfg.prior_range);
    let (inv_near, inv_far) = (1.0 / lo.max(0.1), 1.0 / hi);
    let planes = cfg.planes.max(8);
    let depth_of = |k: f64| 1.0 / (inv_near + (inv_far - inv_near) * k / (planes - 1) as f64);
    let started = std::time::Instant::now();
    let reference_img = Reference::new(rv, cfg.window_radius);

    let source_from_reference: Vec<Pose> =
        sources.iter().map(|s| s.pose.inverse() * rv.pose).collect();
    let reference_kinv = kinv(&rv.intrinsics);
    let shift_at = |x: usize, y: usize, k: usize| -> f64 {
        // Largest window shift between planes k and k+1 over the sources.
        let (d0, d1) = (depth_of(k as f64), depth_of((k + 1) as f64));
        let pr = reference_kinv * Vector3::new(x as f64, y as f64, 1.0);
        sources
            .iter()
            .zip(&source_from_reference)
            .map(|(s, s_from_r)| {
                let project = |d: f64| {
                    let q = s_from_r * nalgebra::Point3::from(pr * d);
                    let k = &s.intrinsics;
                    (k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy)
                };
                let (a, b) = (project(d0), project(d1));
                (a.0 - b.0).hypot(a.1 - b.1)
            })
            .fold(0.0, f64::max)
    };
    // The planes each pixel searches, prior·(1 ± range) (inverse depth decreases with k);
    // `None` where no depth found there could be accepted: no prior, no texture, fewer than
    // three planes in range (the peak must lie inside it), or a baseline that does not
    // resolve the range at any peak it could have (the test of the peak loop below, at its
    // most lenient) — so a view whose baseline is too short for stereo costs no sweep.
    let kf = |d: f64| (1.0 / d - inv_near) / (inv_far - inv_near) * (planes - 1) as f64;
    let search: Vec<Option<Search>> = (0..w * h)
        .into_par_iter()
        .map(|i| {
            let prior = rv.depth.data[i] as f64;
            if !(prior > 0.0 && prior.is_finite()) || reference_img.std[i] < cfg.min_texture {
                return None;
            }
            let k_lo = kf(prior / (1.0 + cfg.prior_range)).floor().max(0.0) as usize;
            let k_hi = (kf(prior * (1.0 + cfg.prior_range)).ceil() as usize).min(planes - 1);
            if k_hi < k_lo + 2 {
                return None;
            }
            let range_planes =
                (kf(prior * (1.0 + cfg.prior_range)) - kf(prior / (1.0 + cfg.prior_range))).abs();
            let (x, y) = (i % w, i / w);
            let widest = (k_lo + 1..k_hi)
                .map(|k| shift_at(x, y, k))
                .fold(0.0, f64::max);
            (widest * range_planes >= cfg.min_range_shift_px).then_some(Search {
                k_lo,
                k_hi,
                range_planes,
            })
        })
        .collect();
    if search.iter().all(Option::is_none) {
        // Nothing can be accepted: the result of the full sweep, without it.
        tracing::debug!("stereo of a {w}×{h} view: no pixel where the baseline resolves depth");
        let stats = StereoStats {
            accepted_fraction: 0.0,
            median_change: 0.0,
            sources: sources.len(),
        };
        return (rv.depth.clone(), stats);
    }
    // Per plane and row, the columns of the pixels that search the plane.
    let mut scored = vec![vec![Span::EMPTY; h]; planes];
    for (i, range) in search.iter().enumerate() {
        if let Some(Search { k_lo, k_hi, .. }) = *range {
            let (x, y) = (i % w, i / w);
            for spans in &mut scored[k_lo..=k_hi] {
                spans[y] = spans[y].hull(Span {
                    start: x,
                    end: x + 1,
                });
            }
        }
    }

    // scores[k][i]: mean ZNCC of the best two sources at plane k, pixel i (NaN where pixel i
    // does not search plane k).
    let scores: Vec<Vec<f32>> = (0..planes)
        .into_par_iter()
        .map(|k| {
            let d = depth_of(k as f64);
            let per_source: Vec<Vec<f32>> = sources
                .iter()
                .map(|s| reference_img.zncc(s, d, &scored[k]))
                .collect();
            (0..w * h)
                .map(|i| {
                    let mut best = [f32::NEG_INFINITY; 2];
                    for s in &per_source {
                        let z = s[i];
                        if z.is_nan() {
                            continue;
                        }
                        if z > best[0] {
                            best[1] = best[0];
                            best[0] = z;
                        } else if z > best[1] {
                            best[1] = z;
                        }
                    }
                    match (best[0].is_finite(), best[1].is_finite()) {
                        (true, true) => 0.5 * (best[0] + best[1]),
                        (true, false) => best[0],
                        _ => f32::NAN,
                    }
                })
                .collect()
        })
        .collect();

    let seconds_sweep = started.elapsed().as_secs_f64();
    // Per pixel: the peak within the prior's range.
    let mut stereo = vec![f32::NAN; w * h];
    let mut weight = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let Some(Search {
                k_lo,
                k_hi,
                range_planes,
            }) = search[i]
            else {
                continue;
            };
            let mut best = (f32::NEG_INFINITY, usize::MAX);
            for (k, s) in scores.iter().enumerate().take(k_hi + 1).skip(k_lo) {
                let v = s[i];
                if v > best.0 {
                    best = (v, k);
                }
            }
            if best.1 == usize::MAX || best.0 < cfg.min_score {
                continue;
            }
            let kb = best.1;
            if kb == k_lo || kb == k_hi {
                continue; // the peak is at the edge of the searched range
            }
            let shift = shift_at(x, y, kb);
            // Planes within a window shift of the peak are its own slope, not rivals.
            let exclusion = ((cfg.window_radius as f64 / shift.max(1e-3)).ceil() as usize).max(3);
            let rival = (k_lo..=k_hi)
                .filter(|k| k.abs_diff(kb) > exclusion)
                .map(|k| scores[k][i])
                .filter(|v| !v.is_nan())
                .fold(f32::NEG_INFINITY, f32::max);
            if rival > best.0 - cfg.min_uniqueness {
                continue;
            }
            if shift * range_planes < cfg.min_range_shift_px {
                continue;
            }
            let (a, b, c) = (scores[kb - 1][i], best.0, scores[kb + 1][i]);
            let offset = if a.is_nan() || c.is_nan() {
                0.0
            } else {
                let den = a - 2.0 * b + c;
                if den < 0.0 {
                    (0.5 * (a - c) / den).clamp(-0.5, 0.5)
                } else {
                    0.0
                }
            };
            stereo[i] = depth_of(kb as f64 + offset as f64) as f32;
            weight[i] = b;
        }
    }

    let seconds_peaks = started.elapsed().as_secs_f64() - seconds_sweep;
    // Spread the stereo / prior ratio (normalised convolution, separable Gaussian).
    let sigma = cfg.spread_sigma_px.max(0.5);
    let radius = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f64> = (-radius..=radius)
        .map(|d| (-(d * d) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let mut num = vec![0f64; w * h];
    let mut den = vec![0f64; w * h];
    for i in 0..w * h {
        if !stereo[i].is_nan() {
            let wgt = weight[i] as f64;
            num[i] = wgt * stereo[i] as f64 / rv.depth.data[i] as f64;
            den[i] = wgt;
        }
    }
    let blur = |img: &[f64]| gaussian_pass(&gaussian_pass(img, w, h, &kernel, 1), w, h, &kernel, w);
    let num = blur(&num);
    let den = blur(&den);
    let mut out = rv.depth.clone();
    let mut changes = Vec::new();
    let mut valid = 0usize;
    for i in 0..w * h {
        let prior = rv.depth.data[i];
        if !(prior > 0.0 && prior.is_finite()) {
            continue;
        }
        valid += 1;
        if !stereo[i].is_nan() {
            out.data[i] = stereo[i];
            changes.push(((stereo[i] - prior) / prior).abs());
        } else {
            let ratio = (num[i] + cfg.spread_prior_weight) / (den[i] + cfg.spread_prior_weight);
            out.data[i] = (prior as f64 * ratio) as f32;
        }
    }
    changes.sort_by(f32::total_cmp);
    tracing::debug!(
        "stereo of a {w}×{h} view against {} sources: {} pixels accepted; sweep {seconds_sweep:.3} s, peaks {seconds_peaks:.3} s, spread {:.3} s",
        sources.len(),
        changes.len(),
        started.elapsed().as_secs_f64() - seconds_sweep - seconds_peaks
    );
    let stats = StereoStats {
        accepted_fraction: changes.len() as f64 / valid.max(1) as f64,
        median_change: changes.get(changes.len() / 2).copied().unwrap_or(0.0) as f64,
        sources: sources.len(),
    };
    (out, stats)
}

/// A synthetic textured scene rendered from any pose (tests of this module and
/// [`crate::dense`]).
#[cfg(test)]
pub(crate) mod testing {
    use super::*;
    use nalgebra::{Point3, Translation3, UnitQuaternion};

    pub const W: usize = 120;
    pub const H: usize = 90;

    pub fn k() -> Intrinsics {
        Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 59.5,
            cy: 44.5,
            width: W,
            height: H,
        }
    }

    /// Grey level of a surface point: smooth, non-periodic texture.
    pub fn texture(p: &Point3<f64>) -> f32 {
        let (x, y) = (p.x + 0.3 * p.z, p.y - 0.2 * p.z);
        (128.0
            + 40.0 * (9.0 * x).sin() * (7.0 * y + 1.0).sin()
            + 30.0 * (23.0 * x + 11.0 * y).sin()
            + 20.0 * (31.0 * y - 5.0 * x * x).cos()) as f32
    }

    /// A wall at z = 3 and a box face at z = 2 (|x|, |y| < 0.4) in the first camera's frame:
    /// the first hit of the ray from `origin` along `dir`.
    pub fn hit(origin: &Point3<f64>, dir: &Vector3<f64>) -> Point3<f64> {
        let t_box = (2.0 - origin.z) / dir.z;
        let p = origin + dir * t_box;
        if t_box > 0.0 && p.x.abs() < 0.4 && p.y.abs() < 0.4 {
            return p;
        }
        origin + dir * ((3.0 - origin.z) / dir.z)
    }

    /// A rendered view at `pose` with its true depth.
    pub fn view(pose: Pose) -> (StereoView, DepthMap) {
        let ki = kinv(&k());
        let mut gray = vec![0f32; W * H];
        let mut depth = DepthMap::filled(W, H, 0.0);
        let origin = Point3::from(pose.translation.vector);
        for y in 0..H {
            for x in 0..W {
                let ray_cam = ki * Vector3::new(x as f64, y as f64, 1.0);
                let p = hit(&origin, &(pose.rotation * ray_cam));
                gray[y * W + x] = texture(&p);
                *depth.get_mut(x, y) = pose.inverse_transform_point(&p).z as f32;
            }
        }
        let sv = StereoView {
            gray,
            depth: depth.clone(),
            intrinsics: k(),
            pose,
        };
        (sv, depth)
    }

    pub fn pose(x: f64, yaw_deg: f64) -> Pose {
        Pose::from_parts(
            Translation3::new(x, 0.02 * x, 0.0),
            UnitQuaternion::from_euler_angles(0.0, yaw_deg.to_radians(), 0.0),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::testing::*;
    use super::*;

    fn mean_rel(a: &DepthMap, truth: &DepthMap) -> f64 {
        let n = a.data.len() as f64;
        a.data
            .iter()
            .zip(&truth.data)
            .map(|(a, t)| ((a - t) / t).abs() as f64)
            .sum::<f64>()
            / n
    }

    #[test]
    fn the_sweep_recovers_depth_a_scaled_prior_got_wrong() {
        let mut views: Vec<StereoView> = Vec::new();
        let mut truth = Vec::new();
        for (x, yaw) in [(0.0, 0.0), (0.45, -2.0), (-0.45, 2.5)] {
            let (v, t) = view(pose(x, yaw));
            views.push(v);
            truth.push(t);
        }
        // The reference's prior is 15 % too far everywhere.
        views[0].depth = truth[0].map(|d| d * 1.15);
        let before = mean_rel(&views[0].depth, &truth[0]);
        let (refined, stats) = refine_depth(&views, 0, &StereoConfig::default());
        let after = mean_rel(&refined, &truth[0]);
        assert_eq!(stats.sources, 2);
        assert!(stats.accepted_fraction > 0.8, "{stats:?}");
        assert!((before - 0.15).abs() < 1e-3);
        assert!(
            after < 0.01,
            "mean rel {before:.3} → {after:.3} ({stats:?})"
        );
        // Both depths of the scene are found, not one plane: the box face and the wall.
        let box_px = (44 * W + 60, 2.0f32);
        let wall_px = (10 * W + 5, 3.0f32);
        for (i, z) in [box_px, wall_px] {
            assert!(
                (refined.data[i] - z).abs() < 0.05,
                "pixel {i}: {}",
                refined.data[i]
            );
        }
    }

    /// ZNCC of one window computed directly in f64 (the definition).
    fn zncc_by_definition(
        reference: &Reference,
        source: &StereoView,
        d: f64,
        x: usize,
        y: usize,
    ) -> f64 {
        let hm = reference.homography(source, d);
        let r = reference.r as isize;
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for yy in (y as isize - r).max(0)..(y as isize + r + 1).min(H as isize) {
            for xx in (x as isize - r).max(0)..(x as isize + r + 1).min(W as isize) {
                let p = hm * Vector3::new(xx as f64, yy as f64, 1.0);
                let Some(g) = bilinear(&source.gray, W, H, p.x / p.z, p.y / p.z) else {
                    return f64::NAN;
                };
                a.push(reference.view.gray[yy as usize * W + xx as usize] as f64);
                b.push(g as f64);
            }
        }
        let n = a.len() as f64;
        let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
        let cov: f64 = a
            .iter()
            .zip(&b)
            .map(|(a, b)| (a - ma) * (b - mb))
            .sum::<f64>()
            / n;
        let va: f64 = a.iter().map(|a| (a - ma).powi(2)).sum::<f64>() / n;
        let vb: f64 = b.iter().map(|b| (b - mb).powi(2)).sum::<f64>() / n;
        cov / (va * vb).sqrt()
    }

    #[test]
    fn a_pixels_score_is_the_definitions_whichever_pixels_are_scored() {
        let (a, _) = view(pose(0.0, 0.0));
        let (b, _) = view(pose(0.45, -2.0));
        let reference = Reference::new(&a, 3);
        let every = vec![Span { start: 0, end: W }; H];
        // A block in the middle, a lone pixel at a corner, rows left out.
        let mut some = vec![Span::EMPTY; H];
        for spans in &mut some[20..60] {
            *spans = Span { start: 30, end: 90 };
        }
        some[0] = Span { start: 0, end: 1 };
        for d in [1.8, 2.0, 2.5, 3.0] {
            let all = reference.zncc(&b, d, &every);
            let part = reference.zncc(&b, d, &some);
            let mut compared = 0;
            for (y, span) in some.iter().enumerate() {
                for x in 0..W {
                    let i = y * W + x;
                    let scored = x >= span.start && x < span.end;
                    if !scored {
                        assert!(part[i].is_nan(), "({x}, {y}) was not asked for");
                        continue;
                    }
                    assert_eq!(part[i].to_bits(), all[i].to_bits(), "({x}, {y}) at d {d}");
                    let truth = zncc_by_definition(&reference, &b, d, x, y);
                    assert_eq!(
                        truth.is_nan(),
                        all[i].is_nan(),
                        "({x}, {y}) at d {d}: {truth}"
                    );
                    if !truth.is_nan() {
                        assert!(
                            (truth - all[i] as f64).abs() < 1e-4,
                            "({x}, {y}): {truth} vs {}",
                            all[i]
                        );
                        compared += 1;
                    }
                }
            }
            assert!(compared > 1500, "{compared}");
        }
    }

    #[test]
    fn without_a_baseline_or_texture_the_prior_stands() {
        // Two cameras at the same place: depth is not observable.
        let (a, truth) = view(pose(0.0, 0.0));
        let (mut b, _) = view(pose(0.0, 0.0));
        b.depth = truth.clone();
        let mut views = vec![a, b];
        views[0].depth = truth.map(|d| d * 1.1);
        let (refined, stats) = refine_depth(&views, 0, &StereoConfig::default());
        assert_eq!(stats.accepted_fraction, 0.0);
        assert_eq!(refined, views[0].depth);
        // A blank photo pair with a baseline: no texture, nothing accepted either.
        let (mut a, _) = view(pose(0.0, 0.0));
        let (mut c, _) = view(pose(0.2, 0.0));
        a.gray.iter_mut().for_each(|g| *g = 100.0);
        c.gray.iter_mut().for_each(|g| *g = 100.0);
        a.depth = truth.map(|d| d * 1.1);
        let (refined, stats) = refine_depth(&[a.clone(), c], 0, &StereoConfig::default());
        assert_eq!(stats.accepted_fraction, 0.0);
        assert_eq!(refined, a.depth);
    }
}
