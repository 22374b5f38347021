//! Feature placement alone on every scene of a dataset, with per-view pose errors and every
//! pair's two-view report: the quick loop for tuning `iternet_views` (the full comparison is
//! `iternet eval registration`).
//!
//! `cargo run --release -p iternet-experiments --example place_views -- DATASET pred:DIR`
//! (or `gt` / `corrupt` for the depth). Settings from the environment: `DEPTH_SIGMA`, `ADAPT`,
//! `DEPTH_PRIORS` (0: one σ for every prior), `POSES_OUT` (a directory: each scene's placed
//! poses as JSON), `REFINE_ITERS` (0: the spanning tree's poses unrefined), `CONTRAST`, `RATIO`, `MIN_INLIERS`,
//! `UPSAMPLE_BELOW`, `PNP_PX`, `MAX_FEATURES`, `ROT_DIS`; the Manhattan-frame parts:
//! `NO_STRUCTURE=1` (no structure path), `STRUCT_MIN`, `STRUCT_LOOSE`, `STRUCT_MARGIN`,
//! `STRUCT_SIGMA`, `STRUCT_EDIS`, `NO_PRIOR=1` (no rotation priors), `PRIOR_SIGMA`,
//! `PRIOR_GATE`, `LINE_BLUR` (the line detector's blur), `NO_FRAME_LOCK=1`, `LOCK_TRIGGER`,
//! `LOCK_MAX`, `LOCK_SIGMA` (`PlaceConfig::frame_lock`), `STRUCT_VIEW_SIGMA` (`PlaceConfig::structure_view_sigma_deg`, ≤ 0: none), `NO_POOLED=1` (`PlaceConfig::pooled_structure` off); `PROBE_UNPLACED=1` also prints, for each view left unplaced, how many of its descriptor matches to the placed views the *true* pose explains (within 4 / 10 px at 320 px, the 3-D points from the placed views' corrected depth and estimated poses) and how far its frame lies from the true rotation; `SENSOR=1` starts from `PlaceConfig::sensor_depth()` as `eval registration`
//! does for exact depth. The last line also counts the views within 5° / 10 cm after scaling each
//! scene's translations by the factor that fits them best to the truth (what the network's
//! global depth scale costs).
//! `FULL=1` runs the whole pipeline (placement, guarded polish, fusion) and prints each view's
//! feature pose, ICP candidate and guard decision; `INIT_GLOBAL=1` adds the FPFH initialiser;
//! `PLANE=true|false` switches the 7D point-to-plane polish.
//! Each placed view's line ends with `frame Δ`: the angle from its rotation to the nearest
//! rotation its photo's Manhattan frame and view 0's allow (`None` without both frames); each
//! pair's line ends with `pair frame Δ`, the same for the pair's own rotation and its two
//! photos' frames (on RN / RN2 / RW / RW2 / RW3's predicted depth it is about the pair's
//! rotation error wherever it exceeds 2°).

use iternet_core::dataset::Dataset;
use iternet_experiments::scene::{DepthSource, LabelSource, load_scene};
use iternet_geometry::rigid::pose_error;
use iternet_views::manhattan::frame_gap;
use iternet_views::place::{PlaceConfig, place_views};

fn env<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let ds = Dataset::open(std::path::Path::new(&args[1]))?;
    let depth = DepthSource::parse(args.get(2).map_or("gt", |s| s.as_str()))?;
    let labels = LabelSource::resolve(&depth, None)?;
    let mut cfg = if std::env::var("SENSOR").is_ok() {
        PlaceConfig::sensor_depth()
    } else {
        PlaceConfig::default()
    };
    cfg.refine.depth_sigma = env("DEPTH_SIGMA", cfg.refine.depth_sigma);
    cfg.refine.adapt_depth_sigma = env("ADAPT", cfg.refine.adapt_depth_sigma);
    let cap = env(
        "DEPTH_PRIORS",
        cfg.refine.depth_prior_observations.unwrap_or(0.0),
    );
    cfg.refine.depth_prior_observations = (cap > 0.0).then_some(cap);
    cfg.refine.max_iterations = env("REFINE_ITERS", cfg.refine.max_iterations);
    cfg.features.contrast_threshold = env("CONTRAST", cfg.features.contrast_threshold);
    cfg.features.ratio = env("RATIO", cfg.features.ratio);
    cfg.features.upsample_below_width = env("UPSAMPLE_BELOW", cfg.features.upsample_below_width);
    cfg.features.max_features = env("MAX_FEATURES", cfg.features.max_features);
    cfg.two_view.min_inliers = env("MIN_INLIERS", cfg.two_view.min_inliers);
    cfg.two_view.pnp_threshold_px = env("PNP_PX", cfg.two_view.pnp_threshold_px);
    cfg.two_view.max_rotation_disagreement_deg =
        env("ROT_DIS", cfg.two_view.max_rotation_disagreement_deg);
    if let Some(st) = cfg.two_view.structure.as_mut() {
        st.min_inliers = env("STRUCT_MIN", st.min_inliers);
        st.loose_deg = env("STRUCT_LOOSE", st.loose_deg);
        st.margin = env("STRUCT_MARGIN", st.margin);
        st.rotation_sigma_deg = env("STRUCT_SIGMA", st.rotation_sigma_deg);
        st.max_essential_disagreement_deg = env("STRUCT_EDIS", st.max_essential_disagreement_deg);
    }
    cfg.lines.blur_sigma = env("LINE_BLUR", cfg.lines.blur_sigma);
    if std::env::var("NO_GUIDED").is_ok() {
        cfg.two_view.guided = None;
    }
    if let Some(g) = cfg.two_view.guided.as_mut() {
        g.min_inliers = env("GUIDED_MIN", g.min_inliers);
        g.margin = env("GUIDED_MARGIN", g.margin);
        g.ratio = env("GUIDED_RATIO", g.ratio);
        g.rival_radius = env("GUIDED_RIVAL", g.rival_radius);
        g.depth_agreement = env("GUIDED_AGREE", g.depth_agreement);
        g.iterations = env("GUIDED_ITERS", g.iterations);
        g.rotation_sigma_deg = env("GUIDED_SIGMA", g.rotation_sigma_deg);
        g.prior_gate_deg = env("GUIDED_GATE", g.prior_gate_deg);
    }
    if std::env::var("NO_STRUCTURE").is_ok() {
        cfg.two_view.structure = None;
    }
    if std::env::var("NO_PRIOR").is_ok() {
        cfg.rotation_prior_sigma_deg = None;
    }
    cfg.rotation_prior_sigma_deg = cfg.rotation_prior_sigma_deg.map(|s| env("PRIOR_SIGMA", s));
    cfg.rotation_prior_gate_deg = env("PRIOR_GATE", cfg.rotation_prior_gate_deg);
    if std::env::var("NO_FRAME_LOCK").is_ok() {
        cfg.frame_lock = None;
    }
    if let Some(lock) = cfg.frame_lock.as_mut() {
        lock.trigger_deg = env("LOCK_TRIGGER", lock.trigger_deg);
        lock.max_deg = env("LOCK_MAX", lock.max_deg);
        lock.sigma_deg = env("LOCK_SIGMA", lock.sigma_deg);
    }
    if std::env::var("NO_POOLED").is_ok() {
        cfg.pooled_structure = false;
    }
    // Structure-only views in the refinement held at this σ (degrees); ≤ 0: kept unrefined.
    let held = env(
        "STRUCT_VIEW_SIGMA",
        cfg.structure_view_sigma_deg.unwrap_or(0.0),
    );
    cfg.structure_view_sigma_deg = (held > 0.0).then_some(held);
    let (mut ok, mut total) = (0, 0);
    let mut scaled_ok = 0;
    let t = std::time::Instant::now();
    for scene in ds.scenes(None)? {
        let loaded = load_scene(&ds, &scene, &depth, &labels)?;
        let truth = loaded.relative_truth();
        if std::env::var("FULL").is_ok() {
            full(&loaded, &cfg, &truth, &scene, &mut ok, &mut total)?;
            continue;
        }
        let images = loaded.images();
        let p = place_views(&images, &cfg);
        // How far a placed view's rotation lies from its frame's nearest candidate relative
        // to view 0's.
        let view_gap = |v: usize, pose: &iternet_core::Pose| -> Option<f64> {
            let (fv, f0) = (p.frames[v].as_ref()?, p.frames[0].as_ref()?);
            frame_gap(fv, f0, &pose.rotation).map(|(_, gap)| gap)
        };
        // The scene's translations scaled by the factor that fits them best to the truth: how
        // many views the network's global depth scale alone costs.
        let placed: Vec<(usize, iternet_core::Pose)> = p
            .views
            .iter()
            .enumerate()
            .skip(1)
            .filter_map(|(v, fp)| fp.pose.map(|q| (v, q)))
            .collect();
        let (num, den) = placed.iter().fold((0.0, 0.0), |(a, b), (v, q)| {
            let t = q.translation.vector;
            (
                a + t.dot(&truth[*v].translation.vector),
                b + t.norm_squared(),
            )
        });
        let s = if den > 0.0 { num / den } else { 1.0 };
        for (v, q) in &placed {
            let mut q = *q;
            q.translation.vector *= s;
            let (rot, tr) = pose_error(&q, &truth[*v]);
            scaled_ok += usize::from(rot < 5.0 && tr < 0.1);
        }
        if std::env::var("PROBE_UNPLACED").is_ok() {
            use iternet_views::refine::{project, ray_point};
            use iternet_views::twoview::sample_depth;
            let n = images.len();
            for u in 1..n {
                if p.views[u].pose.is_some() {
                    continue;
                }
                let (mut total, mut near4, mut near10, mut placed_to) = (0, 0, 0, 0);
                for pm in &p.matches {
                    let (q, flip) = if pm.i == u {
                        (pm.j, true)
                    } else if pm.j == u {
                        (pm.i, false)
                    } else {
                        continue;
                    };
                    let Some(pose_q) = p.views[q].pose else {
                        continue;
                    };
                    placed_to += 1;
                    for &(a, b) in &pm.matches {
                        let (kq, ku) = if flip { (b, a) } else { (a, b) };
                        let px = p.keypoints[q][kq];
                        let Some(d) = sample_depth(images[q].depth, px) else {
                            continue;
                        };
                        let d = p.views[q].correction.apply(d);
                        let xw = pose_q * ray_point(&images[q].intrinsics, px, d);
                        let xu = truth[u].inverse() * xw;
                        total += 1;
                        if let Some(uv) = project(&images[u].intrinsics, &xu) {
                            let e = (uv[0] - p.keypoints[u][ku][0])
                                .hypot(uv[1] - p.keypoints[u][ku][1]);
                            let scale = images[u].rgb.width as f64 / 320.0;
                            near4 += usize::from(e < 4.0 * scale);
                            near10 += usize::from(e < 10.0 * scale);
                        }
                    }
                }
                println!(
                    "{scene} PROBE unplaced view {u}: pooled matches to {placed_to} placed views: {total}, within 4 px of the true pose {near4}, 10 px {near10}; frame {:.1?}° from the truth",
                    view_gap(u, &truth[u])
                );
            }
        }
        println!("{scene} best global scale {s:.3}");
        println!("{scene} depth prior σ {:.3}", p.depth_sigma);
        for r in &p.pairs {
            let err = r.j_from_i.map(|p| {
                let (a, b) = pose_error(&p, &(truth[r.j].inverse() * truth[r.i]));
                format!("{a:.2}° {:.1} cm", b * 100.0)
            });
            // How far the pair's rotation lies from the nearest one its two frames allow.
            let pair_gap = r.j_from_i.and_then(|q| {
                let (fi, fj) = (p.frames[r.i].as_ref()?, p.frames[r.j].as_ref()?);
                frame_gap(fi, fj, &q.rotation).map(|(_, gap)| gap)
            });
            println!(
                "{scene} pair {}-{}: {} matches, pnp {} E {:?} H {:?} dis {:.2?} {} {} {:?} pair frame Δ {:.1?}",
                r.i,
                r.j,
                r.matches,
                r.pnp_inliers,
                r.essential_inliers,
                r.homography_inliers,
                r.rotation_disagreement_deg,
                r.reason.clone().unwrap_or_else(|| "ok".into()),
                if r.from_structure {
                    "STRUCTURE"
                } else if r.from_essential {
                    "ESSENTIAL"
                } else if r.from_guided {
                    "GUIDED"
                } else {
                    ""
                },
                err,
                pair_gap
            );
        }
        if let Ok(dir) = std::env::var("POSES_OUT") {
            let poses: Vec<Option<[[f64; 4]; 4]>> = p
                .views
                .iter()
                .map(|fp| fp.pose.as_ref().map(iternet_core::camera::pose_to_rows))
                .collect();
            std::fs::create_dir_all(&dir)?;
            let path = std::path::Path::new(&dir).join(format!("{scene}.json"));
            iternet_core::atomic::write_json_atomic(&path, &poses)?;
        }
        let final_poses = p.poses();
        for (v, fp) in p.views.iter().enumerate().skip(1) {
            total += 1;
            let (rot0, t0) = pose_error(&iternet_core::Pose::identity(), &truth[v]);
            match fp.pose {
                Some(pose) => {
                    let (rot, tr) = pose_error(&pose, &truth[v]);
                    ok += usize::from(rot < 5.0 && tr < 0.1);
                    println!(
                        "{scene} view {v}: {rot:.2}° {:.1} cm (motion {rot0:.1}° {:.1} cm) kp {} obs {} reproj {:.2?} corr {:.3}/{:.3} frame Δ {:.1?}° support {:?} frame lines {:?}",
                        tr * 100.0,
                        t0 * 100.0,
                        fp.keypoints,
                        fp.observations,
                        fp.median_reprojection_px,
                        fp.correction.scale,
                        fp.correction.shift,
                        view_gap(v, &pose),
                        p.match_support(&images, &final_poses, v, &pose),
                        p.frames[v]
                            .as_ref()
                            .map(|f| (f.wall_normals, (f.wall_support * 100.0).round()))
                    );
                }
                None => println!(
                    "{scene} view {v}: unplaced (motion {rot0:.1}° {:.1} cm)",
                    t0 * 100.0
                ),
            }
        }
    }
    println!(
        "placed within 5° / 10 cm: {ok}/{total} in {:.1} s (with each scene's best global scale: {scaled_ok}/{total})",
        t.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The whole `iternet` pipeline (placement, guarded polish, fusion) on one scene, with the
/// polish decision of every view next to the errors of the feature pose and of the ICP
/// candidate (`INIT_GLOBAL=1` adds the FPFH initialiser like `--init global`).
fn full(
    loaded: &iternet_experiments::scene::SceneViews,
    cfg: &PlaceConfig,
    truth: &[iternet_core::Pose],
    scene: &str,
    ok: &mut usize,
    total: &mut usize,
) -> Result<(), Box<dyn std::error::Error>> {
    use iternet_register::MethodSpec;
    use iternet_views::scene::{CloudConfig, SceneConfig, place_and_fuse};
    let images = loaded.images();
    let mut registration = MethodSpec::Iternet.pipeline();
    if std::env::var("INIT_GLOBAL").is_ok() {
        registration.global_init = Some(Default::default());
    }
    registration.icp.plane_polish = env("PLANE", registration.icp.plane_polish);
    let scfg = SceneConfig {
        place: cfg.clone(),
        registration,
        cloud: CloudConfig {
            width: images.iter().map(|v| v.rgb.width).max().unwrap_or(0),
            voxel: 0.02,
            ..CloudConfig::default()
        },
        ..SceneConfig::default()
    };
    let r = place_and_fuse(&images, &scfg)?;
    for (v, true_pose) in truth.iter().enumerate().skip(1) {
        *total += 1;
        let err = |p: &Option<iternet_core::Pose>| {
            p.map(|p| {
                let (a, b) = pose_error(&p, true_pose);
                format!("{a:.2}° {:.1} cm", b * 100.0)
            })
            .unwrap_or_else(|| "-".into())
        };
        let fin = r.registration.views[v].pose;
        if let Some(p) = fin {
            let (a, b) = pose_error(&p, true_pose);
            *ok += usize::from(a < 5.0 && b < 0.1);
        }
        let vp = &r.views[v];
        let polish = vp.polish.as_ref().map(|p| {
            format!(
                "d² {:.1?} reproj {:.2?}→{:.2?} fit {:.2} {}",
                p.mahalanobis,
                p.reprojection_before_px,
                p.reprojection_after_px,
                p.fitness,
                p.reason
            )
        });
        let candidate = r.registration.views[v]
            .global
            .as_ref()
            .map(|g| g.transformation);
        println!(
            "{scene} view {v}: final {} | features {} | icp {} | {:?} | {}",
            err(&fin),
            err(&r.placement.views[v].pose),
            err(&candidate),
            vp.placed_by,
            polish.unwrap_or_default()
        );
    }
    Ok(())
}
