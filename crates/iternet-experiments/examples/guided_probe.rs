//! How many correct SIFT correspondences a wide pair has, and how many matching could find:
//! Lowe's global ratio test, mutual nearest neighbours without it, and matching guided by the
//! true pose (with the true depth: an upper bound; with the predicted depth along the epipolar
//! segment of 0.7–1.4 times it: what a right pose hypothesis buys).
//!
//! `cargo run --release -p iternet-experiments --example guided_probe -- DATASET pred:DIR`

use iternet_core::dataset::Dataset;
use iternet_experiments::scene::{DepthSource, LabelSource, load_scene};
use iternet_views::features::{FeatureConfig, extract, match_features};
use iternet_views::twoview::sample_depth;
use nalgebra::Point3;

fn dist2(a: &[f32], b: &[f32]) -> f32 {
    (2.0 - 2.0 * a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>()).max(0.0)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let ds = Dataset::open(std::path::Path::new(&args[1]))?;
    let pred = DepthSource::parse(&args[2])?;
    let gt = DepthSource::parse("gt")?;
    let labels = LabelSource::resolve(&gt, None)?;
    let radius: f64 = std::env::var("RADIUS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(6.0);
    let ratio: f32 = std::env::var("GRATIO")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.9);
    let maxd: f32 = std::env::var("MAXD")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10.0);
    let cfg = FeatureConfig::default();
    let mut wrong_sum = [0usize; 2];
    let d = 128;
    let mut sums = [0usize; 7];
    for scene in ds.scenes(None)? {
        let g = load_scene(&ds, &scene, &gt, &labels)?;
        let p = load_scene(&ds, &scene, &pred, &labels)?;
        let truth = g.relative_truth();
        let feats: Vec<_> = g
            .views
            .iter()
            .map(|v| extract(&v.frame.rgb, &cfg))
            .collect::<Result<_, _>>()?;
        let n = g.views.len();
        for i in 0..n {
            for j in i + 1..n {
                let (fi, fj) = (&feats[i], &feats[j]);
                let ki = g.views[i].frame.camera.intrinsics;
                let kj = g.views[j].frame.camera.intrinsics;
                let j_from_i = truth[j].inverse() * truth[i];
                let project_with =
                    |pose: &iternet_core::Pose, a: usize, z: f64| -> Option<[f64; 2]> {
                        let x = ki.backproject(fi.pixels[a][0], fi.pixels[a][1], z);
                        let q = pose * Point3::new(x[0], x[1], x[2]);
                        kj.project([q.x, q.y, q.z]).map(|r| [r[0], r[1]])
                    };
                let project = |a: usize, z: f64| project_with(&j_from_i, a, z);
                let truth_px = |a: usize| -> Option<[f64; 2]> {
                    let z = sample_depth(&g.views[i].frame.depth, fi.pixels[a])?;
                    project(a, z)
                };
                let correct = |a: usize, b: usize| -> bool {
                    truth_px(a).is_some_and(|t| {
                        let q = fj.pixels[b];
                        (t[0] - q[0]).hypot(t[1] - q[1]) < 4.0
                    })
                };
                let m = match_features(fi, fj, None, &cfg);
                let m_ok = m.iter().filter(|&&(a, b)| correct(a, b)).count();
                let loose = FeatureConfig {
                    ratio: 1.0,
                    ..cfg.clone()
                };
                let mm = match_features(fi, fj, None, &loose);
                let mm_ok = mm.iter().filter(|&&(a, b)| correct(a, b)).count();
                // Guided: among j's keypoints near the predicted position, the nearest descriptor,
                // with a ratio against the second nearest in a 5× wider neighbourhood.
                let guided = |near: &dyn Fn(usize, [f64; 2]) -> Option<f64>| -> (usize, usize) {
                    let (mut all, mut ok) = (0, 0);
                    for a in 0..fi.len() {
                        let da = &fi.descriptors[a * d..(a + 1) * d];
                        let (mut b1, mut d1, mut d2) = (usize::MAX, f32::MAX, f32::MAX);
                        for b in 0..fj.len() {
                            let Some(e) = near(a, fj.pixels[b]) else {
                                continue;
                            };
                            let dd = dist2(da, &fj.descriptors[b * d..(b + 1) * d]);
                            if e <= radius {
                                if dd < d1 {
                                    if b1 != usize::MAX {
                                        d2 = d2.min(d1);
                                    }
                                    d1 = dd;
                                    b1 = b;
                                } else {
                                    d2 = d2.min(dd);
                                }
                            } else if e <= 5.0 * radius {
                                d2 = d2.min(dd);
                            }
                        }
                        if b1 != usize::MAX && d1 < ratio * ratio * d2 && d1 < maxd {
                            all += 1;
                            ok += usize::from(correct(a, b1));
                        }
                    }
                    (all, ok)
                };
                let truth_pos: Vec<Option<[f64; 2]>> = (0..fi.len()).map(truth_px).collect();
                let (g_all, g_ok) =
                    guided(&|a, q| truth_pos[a].map(|t| (t[0] - q[0]).hypot(t[1] - q[1])));
                // Predicted depth: the segment between 0.7× and 1.4× its depth.
                let along = |pose: &iternet_core::Pose| -> (usize, usize) {
                    let segs: Vec<Option<([f64; 2], [f64; 2])>> = (0..fi.len())
                        .map(|a| {
                            let z = sample_depth(&p.views[i].frame.depth, fi.pixels[a])?;
                            Some((
                                project_with(pose, a, 0.7 * z)?,
                                project_with(pose, a, 1.4 * z)?,
                            ))
                        })
                        .collect();
                    guided(&|a, q| {
                        let (s0, s1) = segs[a]?;
                        let (dx, dy) = (s1[0] - s0[0], s1[1] - s0[1]);
                        let l2 = (dx * dx + dy * dy).max(1e-9);
                        let t = (((q[0] - s0[0]) * dx + (q[1] - s0[1]) * dy) / l2).clamp(0.0, 1.0);
                        Some((q[0] - s0[0] - t * dx).hypot(q[1] - s0[1] - t * dy))
                    })
                };
                let (p_all, p_ok) = along(&j_from_i);
                // Wrong hypotheses: the true pose turned by 10° about each axis in turn.
                let mut wrong = Vec::new();
                for axis in [
                    nalgebra::Vector3::x_axis(),
                    nalgebra::Vector3::y_axis(),
                    nalgebra::Vector3::z_axis(),
                ] {
                    let r = nalgebra::UnitQuaternion::from_axis_angle(&axis, 10f64.to_radians());
                    let mut q = j_from_i;
                    q.rotation = r * q.rotation;
                    wrong.push(along(&q).0);
                }
                wrong_sum[0] += wrong.iter().sum::<usize>();
                wrong_sum[1] += wrong.iter().copied().max().unwrap_or(0);
                print!("wrong {wrong:?} ");
                // The library's grown hypotheses (PnP on the ratio matches + Manhattan
                // candidates), each with its error, and the true pose grown the same way.
                {
                    use iternet_views::guided::{GuidedConfig, grown_hypotheses};
                    let pc = iternet_views::place::PlaceConfig::default();
                    let dj = &p.views[j].frame.depth;
                    let di = &p.views[i].frame.depth;
                    let frame = |v: usize| {
                        let segs =
                            iternet_views::lines::detect_segments(&g.views[v].frame.rgb, &pc.lines);
                        let down = iternet_views::manhattan::depth_down(
                            &p.views[v].frame.depth,
                            &g.views[v].frame.camera.intrinsics,
                            &pc.manhattan,
                        );
                        iternet_views::lines::vanishing_frame(
                            &segs,
                            &g.views[v].frame.camera.intrinsics,
                            down,
                            &pc.lines,
                        )
                    };
                    let (mi, mj) = (frame(i), frame(j));
                    let thr = pc.two_view.pnp_threshold_px * ki.width as f64 / 640.0;
                    let gc = GuidedConfig::default();
                    let hyps = grown_hypotheses(
                        (fi, fj),
                        (&ki, &kj),
                        (di, dj),
                        mi.as_ref().zip(mj.as_ref()),
                        &[],
                        thr,
                        &gc,
                    );
                    let tr = grown_hypotheses(
                        (fi, fj),
                        (&ki, &kj),
                        (di, dj),
                        None,
                        &[j_from_i],
                        thr,
                        &gc,
                    );
                    let errs: Vec<String> = hyps
                        .iter()
                        .take(4)
                        .map(|h| {
                            let (a, b) =
                                iternet_geometry::rigid::pose_error(&h.j_from_i, &j_from_i);
                            format!("{}:{a:.1}°/{:.0}cm", h.verified.len(), b * 100.0)
                        })
                        .collect();
                    let trs: Vec<String> = tr
                        .iter()
                        .map(|h| {
                            let (a, b) =
                                iternet_geometry::rigid::pose_error(&h.j_from_i, &j_from_i);
                            format!("{}:{a:.1}°/{:.0}cm", h.verified.len(), b * 100.0)
                        })
                        .collect();
                    print!("truth-grown {trs:?} manhattan {errs:?} ");
                }
                println!(
                    "{scene} {i}-{j}: kp {}/{} ratio {}/{} mutual {}/{} guided-true {}/{} guided-pred {}/{}",
                    fi.len(),
                    fj.len(),
                    m_ok,
                    m.len(),
                    mm_ok,
                    mm.len(),
                    g_ok,
                    g_all,
                    p_ok,
                    p_all
                );
                for (s, v) in sums
                    .iter_mut()
                    .zip([m_ok, m.len(), mm_ok, g_ok, g_all, p_ok, p_all])
                {
                    *s += v;
                }
            }
        }
    }
    println!(
        "wrong hypotheses: mean {:.0} max-sum {}",
        wrong_sum[0] as f64 / 3.0,
        wrong_sum[1]
    );
    println!(
        "sum ratio {}/{} mutual-correct {} guided-true {}/{} guided-pred {}/{}",
        sums[0], sums[1], sums[2], sums[3], sums[4], sums[5], sums[6]
    );
    Ok(())
}
