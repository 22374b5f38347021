//! Dense correspondences between placed views, for a second pass of the joint refinement
//! ([`crate::refine`]).
//!
//! SIFT leaves a few dozen verified matches per pair on indoor photos, and the poses they
//! give (≈ 0.5° / 3 cm) are what limits multi-view stereo ([`crate::stereo`]). Once the
//! views are placed, every well-textured corner of one photo can be found in another: its
//! position there is predicted from the current pose and the corrected predicted depth, and
//! found by a 2-D search for the best zero-mean normalised cross-correlation (ZNCC) of a
//! square patch around that prediction (KLT-style tracking seeded by geometry rather than
//! by motion). A correspondence is kept only at a clear, interior, sub-pixel peak that the
//! reverse search confirms. Corners are the pixels whose structure tensor's smaller
//! eigenvalue is large (Shi & Tomasi 1994), on a grid so that they spread over the image.

use crate::place::ViewImage;
use crate::refine::{DepthCorrection, Observation, Track, project, ray_point};
use crate::twoview::sample_depth;
use iternet_core::{Intrinsics, Pose, luma};
use rayon::prelude::*;

/// Settings of [`dense_tracks`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DenseConfig {
    /// Matching width (px; height keeps the aspect ratio).
    pub width: usize,
    /// One candidate corner per `grid × grid` cell.
    pub grid: usize,
    /// Patch radius (the patch is `2r + 1` square).
    pub patch_radius: usize,
    /// Search radius around the predicted position (px, at the matching width).
    pub search_radius: usize,
    /// Smallest accepted ZNCC.
    pub min_score: f32,
    /// The best score farther than 1.5 px from the peak must be at least this much lower.
    pub min_uniqueness: f32,
    /// Smallest structure-tensor eigenvalue of a corner (mean squared gradient, grey levels²).
    pub min_corner: f32,
    /// Largest distance (px) between a pixel and where the reverse search takes it back.
    pub max_round_trip_px: f64,
    /// Passes of matching + refinement in [`crate::place::place_views`], each from the poses
    /// of the one before.
    pub passes: usize,
}

impl Default for DenseConfig {
    fn default() -> Self {
        DenseConfig {
            width: 320,
            grid: 8,
            patch_radius: 4,
            search_radius: 6,
            min_score: 0.85,
            min_uniqueness: 0.02,
            min_corner: 10.0,
            max_round_trip_px: 0.75,
            passes: 2,
        }
    }
}

/// A photo at the matching size.
struct Gray {
    data: Vec<f32>,
    w: usize,
    h: usize,
    k: Intrinsics,
}

impl Gray {
    fn new(view: &ViewImage<'_>, width: usize) -> Gray {
        let (pw, ph) = view.rgb.size();
        let w = width.min(pw).max(16);
        let h = ((ph as f64 * w as f64 / pw as f64).round() as usize).max(16);
        Gray {
            data: view.rgb.resized(w, h).data.iter().map(luma).collect(),
            w,
            h,
            k: view.intrinsics.scaled_to(w, h),
        }
    }

    fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.w + x]
    }

    /// The patch of radius `r` at integer `(x, y)`, mean-subtracted and unit-norm; `None` at
    /// the border or without texture.
    fn patch(&self, x: isize, y: isize, r: usize) -> Option<Vec<f32>> {
        let mut p = Vec::new();
        self.patch_into(x, y, r, &mut p).then_some(p)
    }

    /// [`Self::patch`] into `p` (reused: the search scores 169 patches per corner); false at
    /// the border or without texture.
    fn patch_into(&self, x: isize, y: isize, r: usize, p: &mut Vec<f32>) -> bool {
        let r = r as isize;
        if x < r || y < r || x + r >= self.w as isize || y + r >= self.h as isize {
            return false;
        }
        p.clear();
        for dy in -r..=r {
            let row = (y + dy) as usize * self.w;
            p.extend_from_slice(&self.data[row + (x - r) as usize..=row + (x + r) as usize]);
        }
        let mean = p.iter().sum::<f32>() / p.len() as f32;
        p.iter_mut().for_each(|v| *v -= mean);
        let norm = p.iter().map(|v| v * v).sum::<f32>().sqrt();
        if norm <= 1e-3 {
            return false;
        }
        p.iter_mut().for_each(|v| *v /= norm);
        true
    }

    /// Smaller eigenvalue of the structure tensor (mean over the patch) at `(x, y)`.
    fn cornerness(&self, x: usize, y: usize, r: usize) -> f32 {
        if x < r + 1 || y < r + 1 || x + r + 1 >= self.w || y + r + 1 >= self.h {
            return 0.0;
        }
        let (mut a, mut b, mut c) = (0f32, 0f32, 0f32);
        for yy in y - r..=y + r {
            for xx in x - r..=x + r {
                let gx = 0.5 * (self.at(xx + 1, yy) - self.at(xx - 1, yy));
                let gy = 0.5 * (self.at(xx, yy + 1) - self.at(xx, yy - 1));
                a += gx * gx;
                b += gx * gy;
                c += gy * gy;
            }
        }
        let n = ((2 * r + 1) * (2 * r + 1)) as f32;
        let (a, b, c) = (a / n, b / n, c / n);
        0.5 * (a + c) - (0.25 * (a - c) * (a - c) + b * b).sqrt()
    }

    /// Matching-size pixel → photo pixel.
    fn to_photo(&self, p: [f64; 2], photo: &Intrinsics) -> [f64; 2] {
        let sx = self.w as f64 / photo.width as f64;
        let sy = self.h as f64 / photo.height as f64;
        [(p[0] + 0.5) / sx - 0.5, (p[1] + 0.5) / sy - 0.5]
    }
}

/// The best ZNCC of `patch` in `img` over integer positions within `radius` of `centre`,
/// refined to sub-pixel by a parabola along each axis. `None` unless the peak is interior,
/// at least `min_score` and unique by `min_uniqueness`.
fn search(
    img: &Gray,
    patch: &[f32],
    centre: (isize, isize),
    radius: usize,
    cfg: &DenseConfig,
) -> Option<([f64; 2], f32)> {
    let rr = radius as isize;
    let side = 2 * rr + 1;
    let mut scores = vec![f32::NAN; (side * side) as usize];
    let mut q = Vec::with_capacity(patch.len());
    for dy in -rr..=rr {
        for dx in -rr..=rr {
            if img.patch_into(centre.0 + dx, centre.1 + dy, cfg.patch_radius, &mut q) {
                let s: f32 = patch.iter().zip(&q).map(|(a, b)| a * b).sum();
                scores[((dy + rr) * side + dx + rr) as usize] = s;
            }
        }
    }
    let (best_i, best) = scores
        .iter()
        .enumerate()
        .filter(|(_, s)| !s.is_nan())
        .max_by(|a, b| a.1.total_cmp(b.1))?;
    let (bx, by) = (best_i as isize % side, best_i as isize / side);
    if *best < cfg.min_score || bx == 0 || by == 0 || bx == side - 1 || by == side - 1 {
        return None;
    }
    let rival = scores
        .iter()
        .enumerate()
        .filter(|(i, s)| {
            let (x, y) = (*i as isize % side, *i as isize / side);
            !s.is_nan() && ((x - bx).pow(2) + (y - by).pow(2)) as f64 > 2.25
        })
        .map(|(_, s)| *s)
        .fold(f32::NEG_INFINITY, f32::max);
    if rival > best - cfg.min_uniqueness {
        return None;
    }
    let at = |x: isize, y: isize| scores[(y * side + x) as usize];
    let parabola = |a: f32, b: f32, c: f32| -> f64 {
        let den = a - 2.0 * b + c;
        if a.is_nan() || c.is_nan() || den >= 0.0 {
            0.0
        } else {
            (0.5 * (a - c) / den).clamp(-0.5, 0.5) as f64
        }
    };
    let ox = parabola(at(bx - 1, by), *best, at(bx + 1, by));
    let oy = parabola(at(bx, by - 1), *best, at(bx, by + 1));
    Some((
        [
            (centre.0 + bx - rr) as f64 + ox,
            (centre.1 + by - rr) as f64 + oy,
        ],
        *best,
    ))
}

/// Dense correspondences between every pair of `views` (placed at `poses`, their predicted
/// depth corrected by `corrections`), as two-view tracks in photo pixels with the raw
/// predicted depth at each observation (the form [`crate::refine::refine`] takes).
pub fn dense_tracks(
    views: &[&ViewImage<'_>],
    poses: &[Pose],
    corrections: &[DepthCorrection],
    cfg: &DenseConfig,
) -> Vec<Track> {
    let grays: Vec<Gray> = views.iter().map(|v| Gray::new(v, cfg.width)).collect();
    let n = views.len();
    let pairs: Vec<(usize, usize)> = (0..n)
        .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
        .collect();
    let r = cfg.patch_radius;
    // Candidate corners of each view: the strongest pixel of each grid cell.
    let corners: Vec<Vec<(usize, usize)>> = grays
        .par_iter()
        .map(|g| {
            let mut out = Vec::new();
            for cy in (0..g.h).step_by(cfg.grid) {
                for cx in (0..g.w).step_by(cfg.grid) {
                    let mut best = (cfg.min_corner, None);
                    for y in cy..(cy + cfg.grid).min(g.h) {
                        for x in cx..(cx + cfg.grid).min(g.w) {
                            let c = g.cornerness(x, y, r);
                            if c > best.0 {
                                best = (c, Some((x, y)));
                            }
                        }
                    }
                    out.extend(best.1);
                }
            }
            out
        })
        .collect();
    pairs
        .par_iter()
        .flat_map_iter(|&(a, b)| {
            let (ga, gb) = (&grays[a], &grays[b]);
            let b_from_a = poses[b].inverse() * poses[a];
            let photo_a = &views[a].intrinsics;
            let photo_b = &views[b].intrinsics;
            corners[a].iter().filter_map(move |&(x, y)| {
                let pa = ga.to_photo([x as f64, y as f64], photo_a);
                let da = sample_depth(views[a].depth, pa)?;
                let d = corrections[a].apply(da);
                if d <= 0.05 {
                    return None;
                }
                let q = b_from_a * ray_point(&ga.k, [x as f64, y as f64], d);
                if q.z <= 0.05 {
                    return None;
                }
                let [u, v] = project(&gb.k, &q)?;
                let pred = (u.round() as isize, v.round() as isize);
                let patch = ga.patch(x as isize, y as isize, r)?;
                let (found, _) = search(gb, &patch, pred, cfg.search_radius, cfg)?;
                // The reverse search from the found position must come back.
                let fb = (found[0].round() as isize, found[1].round() as isize);
                let back_patch = gb.patch(fb.0, fb.1, r)?;
                let (back, _) = search(ga, &back_patch, (x as isize, y as isize), 2, cfg)?;
                // The patch at the rounded position sits (fb − found) from the match, so the
                // reverse search should land that far from (x, y).
                let drift = [
                    back[0] - x as f64 - (fb.0 as f64 - found[0]),
                    back[1] - y as f64 - (fb.1 as f64 - found[1]),
                ];
                if drift[0].hypot(drift[1]) > cfg.max_round_trip_px {
                    return None;
                }
                let pb = gb.to_photo(found, photo_b);
                Some(Track {
                    reference: Observation {
                        view: a,
                        pixel: pa,
                        depth: Some(da),
                    },
                    others: vec![Observation {
                        view: b,
                        pixel: pb,
                        depth: sample_depth(views[b].depth, pb),
                    }],
                })
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::refine::{RefineConfig, refine};
    use crate::stereo::testing::{k, pose, view};
    use iternet_core::{DepthMap, RgbImage};
    use iternet_geometry::rigid::pose_error;
    use nalgebra::{Translation3, UnitQuaternion};

    /// The synthetic scene's photos (grey as RGB) and true depth from three poses.
    fn photos(poses: &[Pose]) -> Vec<(RgbImage, DepthMap)> {
        poses
            .iter()
            .map(|p| {
                let (v, depth) = view(*p);
                let (w, h) = depth.size();
                let rgb = RgbImage::from_vec(
                    w,
                    h,
                    v.gray
                        .iter()
                        .map(|g| {
                            let g = g.round().clamp(0.0, 255.0) as u8;
                            [g, g, g]
                        })
                        .collect(),
                )
                .unwrap();
                (rgb, depth)
            })
            .collect()
    }

    #[test]
    fn dense_matches_land_on_the_true_projection_and_fix_a_perturbed_pose() {
        let truth = [pose(0.0, 0.0), pose(0.3, -2.0), pose(-0.3, 2.5)];
        let data = photos(&truth);
        // The other views' predicted depth 8 % too near and the second view 1° / 3 cm off:
        // the prediction of where a corner lands is a few pixels wrong, the search finds it
        // anyway. (View 0's depth sets the metric scale.)
        let predicted: Vec<DepthMap> = data
            .iter()
            .enumerate()
            .map(|(i, (_, d))| d.map(|z| if i == 0 { *z } else { z * 0.92 }))
            .collect();
        let images: Vec<ViewImage<'_>> = data
            .iter()
            .zip(&predicted)
            .map(|((rgb, _), depth)| ViewImage {
                rgb,
                intrinsics: k(),
                depth,
                labels: None,
            })
            .collect();
        let refs: Vec<&ViewImage<'_>> = images.iter().collect();
        let off = Pose::from_parts(
            Translation3::new(0.03, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 1f64.to_radians(), 0.0),
        );
        let start = [truth[0], truth[1] * off, truth[2]];
        let tracks = dense_tracks(
            &refs,
            &start,
            &[DepthCorrection::IDENTITY; 3],
            &DenseConfig {
                width: 120,
                grid: 4,
                ..DenseConfig::default()
            },
        );
        assert!(tracks.len() > 200, "{} tracks", tracks.len());
        // Each match against the true projection of its reference pixel.
        let errors: Vec<f64> = tracks
            .iter()
            .map(|t| {
                let r = &t.reference;
                let o = &t.others[0];
                let z = crate::twoview::sample_depth(&data[r.view].1, r.pixel).unwrap();
                let kk = k();
                let x = nalgebra::Point3::new(
                    (r.pixel[0] - kk.cx) / kk.fx * z,
                    (r.pixel[1] - kk.cy) / kk.fy * z,
                    z,
                );
                let q = truth[o.view].inverse() * (truth[r.view] * x);
                let u = kk.fx * q.x / q.z + kk.cx;
                let v = kk.fy * q.y / q.z + kk.cy;
                (u - o.pixel[0]).hypot(v - o.pixel[1])
            })
            .collect();
        let good = errors.iter().filter(|&&e| e < 0.5).count();
        assert!(
            good as f64 > 0.9 * errors.len() as f64,
            "{good} of {} within 0.5 px",
            errors.len()
        );
        // The joint refinement on them puts the perturbed view back.
        let ks = [k(); 3];
        let r = refine(&tracks, &ks, &start, &RefineConfig::default());
        let (before_deg, before_m) = pose_error(&start[1], &truth[1]);
        let (rot, tr) = pose_error(&r.poses[1], &truth[1]);
        assert!(before_deg > 0.9 && before_m > 0.02);
        // The rotation exactly, the baseline's direction too; its length rests on the weak
        // depth prior (σ = 1 in log depth) like any monocular scale.
        let direction = r.poses[1]
            .translation
            .vector
            .angle(&truth[1].translation.vector)
            .to_degrees();
        assert!(rot < 0.1, "{rot:.3}°");
        assert!(direction < 1.0, "direction {direction:.2}° off");
        assert!(tr < before_m, "{:.2} cm", 100.0 * tr);
    }
}
