//! `iternet register`: joint global (7D) + local (per-label) registration and fusion of the
//! views of a scene (paper §III-C).

use anyhow::{Context, Result, bail};
use clap::Args;
use iternet_core::camera::pose_to_rows;
use iternet_core::dataset::{Dataset, Frame};
use iternet_core::ply::{PlyFormat, write_ply};
use iternet_core::{PointCloud, Pose};
use iternet_eval::registration::PoseError;
use iternet_experiments::scene::view_cloud;
use iternet_experiments::{DepthSource, LabelSource, load_scene};
use iternet_register::MethodSpec;
use iternet_register::fusion::{PipelineResult, register_views};
use std::path::{Path, PathBuf};

/// Register the views of a dataset scene (colour + depth + labels + intrinsics) into one
/// labelled point cloud in the first view's frame. Writes scene.ply (fused, with view ids),
/// poses.json (estimated T_first_from_view per view with fitness / RMSE, and the error against
/// the dataset's poses) and view_NN.ply (each registered view).
#[derive(Args, Debug)]
pub struct RegisterArgs {
    /// View directories, in order, each with rgb.png, depth.png (16-bit mm), optional
    /// label.png, and camera.json or the --intrinsics flag (the iternet-rgbd view layout).
    #[arg(long, num_args = 1.., conflicts_with_all = ["dataset", "scene"], required_unless_present = "dataset")]
    views: Vec<PathBuf>,
    /// Intrinsics fx,fy,cx,cy for --views directories without camera.json.
    #[arg(long)]
    intrinsics: Option<String>,
    /// Dataset directory (iternet-rgbd); with --scene.
    #[arg(long, requires = "scene")]
    dataset: Option<PathBuf>,
    /// Scene id of --dataset.
    #[arg(long)]
    scene: Option<String>,
    /// Depth of --dataset views: gt, corrupt (the monocular-prediction model of
    /// iternet_register::corrupt), or pred:DIR for predicted depth PNGs (mm) at
    /// DIR/<scene>/<view>.png.
    #[arg(long, default_value = "gt")]
    depth: String,
    /// Labels of --dataset views: by default from where the depth comes from (the dataset's
    /// for gt and corrupt, DIR/<scene>/<view>_labels.png for pred:DIR, each of which must
    /// exist); gt for the dataset's labels, pred for the maps beside --depth pred:DIR,
    /// pred:DIR for another directory.
    #[arg(long, requires = "dataset")]
    labels: Option<String>,
    /// Registration method on the clouds alone: paper (7D global + plane filter + local
    /// per-label stage + fusion, the paper's method), global-only (7D global), no-semantic (colour without the semantic
    /// term), icp (point-to-point), icp-plane (point-to-plane), ransac (FPFH + RANSAC alone).
    /// (`iternet`, which places views from image features, needs photos: use `iternet
    /// reconstruct` or `iternet eval registration`.)
    #[arg(long, default_value = "paper", value_parser = parse_method)]
    method: MethodSpec,
    /// Initialisation: identity (each view from the previous view's estimate) or global (also
    /// FPFH + RANSAC, label-aware and gravity-constrained, for wide baselines).
    #[arg(long, default_value = "identity", value_parser = ["identity", "global"])]
    init: String,
    /// Voxel size (m) for down-sampling each view before registration.
    #[arg(long, default_value_t = 0.02)]
    voxel: f64,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

fn parse_method(text: &str) -> std::result::Result<MethodSpec, String> {
    MethodSpec::parse(text).ok_or_else(|| {
        let names: Vec<&str> = MethodSpec::ALL.iter().map(|m| m.name()).collect();
        format!("unknown method '{text}' (one of {})", names.join(", "))
    })
}

/// A frame's camera-frame cloud from its own depth, down-sampled.
pub fn frame_cloud(frame: &Frame, voxel: f64) -> Result<PointCloud> {
    Ok(view_cloud(frame, &frame.depth, voxel)?)
}

/// Writes the outputs of a registration run; `truth` holds dataset poses `T_world_from_view`.
pub fn write_outputs(
    out: &Path,
    views: &[PointCloud],
    names: &[String],
    result: &PipelineResult,
    truth: Option<&[Pose]>,
) -> Result<serde_json::Value> {
    write_ply(
        &out.join("scene.ply"),
        &result.fused,
        PlyFormat::BinaryLittleEndian,
    )?;
    let mut entries = Vec::new();
    for (i, v) in result.views.iter().enumerate() {
        let mut e = serde_json::json!({ "view": names[i] });
        if let Some(p) = &v.pose {
            let mut c = iternet_register::fusion::apply_local(&views[i], p, &v.local_labels);
            c.set_view(i as u8);
            write_ply(
                &out.join(format!("view_{i:02}.ply")),
                &c,
                PlyFormat::BinaryLittleEndian,
            )?;
            e["T_first_from_view"] = serde_json::json!(pose_to_rows(p));
            if let Some(g) = &v.global {
                e["global"] = serde_json::json!({"fitness": g.fitness, "inlier_rmse": g.inlier_rmse, "iterations": g.iterations, "converged": g.converged});
            }
            e["local_labels"] = serde_json::json!(
                v.local_labels
                    .iter()
                    .map(|(l, _)| iternet_core::labels::name(*l))
                    .collect::<Vec<_>>()
            );
            if let Some(t) = truth {
                let e_pose = PoseError::of(p, &(t[0].inverse() * t[i]));
                e["error"] = serde_json::json!({"rotation_deg": e_pose.rotation_deg, "translation_m": e_pose.translation_m, "success": e_pose.success()});
            }
        }
        if let Some(f) = &v.failure {
            e["unregistered"] = serde_json::json!(f);
        }
        entries.push(e);
    }
    let summary = serde_json::json!({ "views": entries, "points": result.fused.len() });
    super::write_json(&out.join("poses.json"), &summary)?;
    Ok(summary)
}

pub fn run(args: RegisterArgs) -> Result<()> {
    let mut clouds = Vec::new();
    let mut truth = Vec::new();
    let mut names = Vec::new();
    let have_truth;
    if let (Some(dataset), Some(scene)) = (&args.dataset, &args.scene) {
        let ds = Dataset::open(dataset)?;
        let depth = DepthSource::parse(&args.depth)?;
        let labels = LabelSource::resolve(&depth, args.labels.as_deref())?;
        let loaded = load_scene(&ds, scene, &depth, &labels)?;
        tracing::info!(
            "scene {scene}: {} views, depth {}, labels {}",
            loaded.views.len(),
            args.depth,
            labels.describe()
        );
        clouds = loaded.clouds(args.voxel)?;
        truth = loaded.world_poses();
        names = loaded.names();
        have_truth = true;
    } else {
        for dir in &args.views {
            let label = dir.join("label.png");
            let camera_path = dir.join("camera.json");
            let frame = iternet_core::dataset::load_frame(
                &dir.join("rgb.png"),
                &dir.join("depth.png"),
                label.exists().then_some(label.as_path()),
                iternet_core::io::DepthEncoding::MILLIMETRES,
                |w, h| match (&args.intrinsics, camera_path.exists()) {
                    (Some(text), _) => Ok(iternet_core::camera::Camera {
                        intrinsics: iternet_core::Intrinsics::parse(text, w, h)
                            .map_err(|m| iternet_core::CoreError::invalid(dir, m))?,
                        world_from_camera: Pose::identity(),
                    }),
                    (None, true) => iternet_core::camera::Camera::read(&camera_path),
                    (None, false) => Err(iternet_core::CoreError::invalid(
                        dir,
                        "no camera.json and no --intrinsics",
                    )),
                },
            )?;
            clouds.push(
                frame_cloud(&frame, args.voxel)
                    .with_context(|| format!("view {}", dir.display()))?,
            );
            truth.push(frame.camera.world_from_camera);
            names.push(
                dir.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
            );
        }
        // Poses in camera.json files are compared only if they are not all identity.
        have_truth = args.intrinsics.is_none() && truth.iter().any(|p| p != &Pose::identity());
    }
    if clouds.len() == 1 {
        tracing::warn!("one view: writing its cloud without registration");
    }
    if args.method.uses_features() {
        anyhow::bail!(
            "method iternet places views from image features and needs the photos: use \
             `iternet reconstruct PHOTOS...` or `iternet eval registration --dataset D`; on \
             clouds alone use --method paper (the paper's 7D registration)"
        );
    }
    let start = std::time::Instant::now();
    let mut cfg = args.method.pipeline();
    if args.init == "global" {
        cfg.global_init = Some(iternet_register::global::GlobalConfig::default());
    }
    let result = register_views(&clouds, &cfg)?;
    tracing::info!(
        "registered {} views in {:.2} s",
        clouds.len(),
        start.elapsed().as_secs_f64()
    );
    if clouds.len() > 1 && result.views.iter().skip(1).all(|v| v.pose.is_none()) {
        bail!(
            "no view could be registered to the first: {}",
            result.views[1].failure.clone().unwrap_or_default()
        );
    }
    let summary = write_outputs(
        &args.out,
        &clouds,
        &names,
        &result,
        have_truth.then_some(truth.as_slice()),
    )?;
    for v in summary["views"].as_array().unwrap() {
        match (&v["error"], &v["unregistered"]) {
            (serde_json::Value::Object(e), _) => println!(
                "view {}: rotation error {:.3}°, translation error {:.4} m{}",
                v["view"].as_str().unwrap_or(""),
                e["rotation_deg"].as_f64().unwrap_or(0.0),
                e["translation_m"].as_f64().unwrap_or(0.0),
                if e["success"].as_bool() == Some(true) {
                    ""
                } else {
                    "  (failed: ≥ 5° or ≥ 0.1 m)"
                }
            ),
            (_, serde_json::Value::String(why)) => println!(
                "view {}: unregistered ({why})",
                v["view"].as_str().unwrap_or("")
            ),
            _ => {}
        }
    }
    println!(
        "fused {} points → {}",
        result.fused.len(),
        args.out.join("scene.ply").display()
    );
    Ok(())
}
