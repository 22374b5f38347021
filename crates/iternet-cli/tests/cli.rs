//! End-to-end tests of the `iternet` binary on real reference data and on small generated
//! inputs: outputs, metrics JSON and bad-input behaviour (message, exit code, no output).

use iternet_core::io::{write_depth_png, write_labels_png, write_rgb_png};
use iternet_core::ply::{read_ply, read_ply_requiring};
use iternet_core::{DepthMap, ImageBuf, LabelMap};
use iternet_geometry::spatial::PointIndex;
use std::path::PathBuf;
use std::process::Command;

mod common;
use common::{assert_fails, iternet, s, shared_data};

#[test]
fn redwood_frames_coincide_in_the_world_frame() {
    let r = shared_data().join("rgbd-frames/redwood");
    let dir = tempfile::tempdir().unwrap();
    let mut clouds = Vec::new();
    for i in [0, 4] {
        let out = dir.path().join(format!("f{i}.ply"));
        let o = iternet(&[
            "cloud",
            "--rgb",
            s(&r.join(format!("color/0000{i}.jpg"))),
            "--depth",
            s(&r.join(format!("depth/0000{i}.png"))),
            "--depth-scale",
            "1000",
            "--intrinsics",
            "525,525,319.5,239.5",
            "--pose",
            &format!("{}:{i}", s(&r.join("trajectory.log"))),
            "--out",
            s(&out),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        clouds.push(read_ply_requiring(&out, true, true).unwrap());
    }
    // Median nearest-neighbour distance from frame 0 to frame 4 over the overlap (points
    // whose neighbour is within 10 cm).
    let index = PointIndex::new(&clouds[1].points);
    let mut d: Vec<f32> = clouds[0]
        .points
        .iter()
        .filter_map(|p| index.nearest(p).map(|(_, d2)| d2.sqrt()))
        .filter(|&d| d < 0.10)
        .collect();
    let overlap = d.len() as f64 / clouds[0].len() as f64;
    d.sort_by(f32::total_cmp);
    let median = d[d.len() / 2];
    eprintln!(
        "overlap {:.1}%, median NN distance {:.2} mm",
        100.0 * overlap,
        median * 1e3
    );
    assert!(overlap > 0.8, "overlap only {overlap}");
    assert!(median <= 0.015, "median NN distance {median} m");
}

#[test]
fn hha_cli_writes_the_reference_encoding() {
    let h = shared_data().join("hha-nyu");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("hha.png");
    let o = iternet(&[
        "hha",
        "--depth",
        s(&h.join("depth.png")),
        "--raw-depth",
        s(&h.join("raw_depth.png")),
        "--depth-scale",
        "10000",
        "--intrinsics",
        "518.857901174501,519.469611121274,325.582449411190,253.736166334004",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ours = iternet_core::io::read_rgb(&out).unwrap();
    let reference = iternet_core::io::read_rgb(&h.join("matlab_hha.png")).unwrap();
    let same = ours
        .data
        .iter()
        .zip(&reference.data)
        .filter(|(a, b)| a[0] == b[0])
        .count();
    assert!(same as f64 / ours.len() as f64 > 0.99);
}

#[test]
fn eval_commands_write_hand_checkable_json() {
    let dir = tempfile::tempdir().unwrap();
    let (pred, gt) = (dir.path().join("pred"), dir.path().join("gt"));
    // Two images: rel errors 0.5 and 0.1 → mean 0.3.
    write_depth_png(&pred.join("a.png"), &DepthMap::filled(4, 3, 1.5)).unwrap();
    write_depth_png(&gt.join("a.png"), &DepthMap::filled(4, 3, 1.0)).unwrap();
    write_depth_png(&pred.join("b.png"), &DepthMap::filled(4, 3, 2.2)).unwrap();
    write_depth_png(&gt.join("b.png"), &DepthMap::filled(4, 3, 2.0)).unwrap();
    let json = dir.path().join("depth.json");
    let o = iternet(&[
        "eval",
        "depth",
        "--pred",
        s(&pred),
        "--gt",
        s(&gt),
        "--json",
        s(&json),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert!((v["rel"].as_f64().unwrap() - 0.3).abs() < 1e-6);
    assert_eq!(v["delta1"].as_f64().unwrap(), 0.5);
    assert_eq!(v["n_images"], 2);
    assert_eq!(v["n_pixels"], 24);
    for key in [
        "log10",
        "rms",
        "sq_rel",
        "rms_log",
        "silog",
        "delta2",
        "delta3",
        "delta115_1",
        "delta115_2",
        "delta115_3",
    ] {
        assert!(v[key].is_number(), "missing {key}");
    }

    let (lp, lg) = (dir.path().join("lp"), dir.path().join("lg"));
    write_labels_png(
        &lp.join("x.png"),
        &LabelMap::from_vec(2, 2, vec![1, 2, 2, 0]).unwrap(),
    )
    .unwrap();
    write_labels_png(
        &lg.join("x.png"),
        &LabelMap::from_vec(2, 2, vec![1, 2, 1, 0]).unwrap(),
    )
    .unwrap();
    let json = dir.path().join("seg.json");
    let o = iternet(&[
        "eval",
        "seg",
        "--pred",
        s(&lp),
        "--gt",
        s(&lg),
        "--json",
        s(&json),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert!((v["pixel_acc"].as_f64().unwrap() - 200.0 / 3.0).abs() < 1e-9);
    // IoU: wall 1/2, floor 1/2 → 50.
    assert!((v["miou"].as_f64().unwrap() - 50.0).abs() < 1e-9);
    assert!(v["per_class"].is_array() && v["fw_iou"].is_number() && v["mean_acc"].is_number());
}

#[test]
fn eval_recon_on_ply_files() {
    let dir = tempfile::tempdir().unwrap();
    let r = shared_data().join("rgbd-frames/redwood");
    let ply = dir.path().join("f.ply");
    let o = iternet(&[
        "cloud",
        "--rgb",
        s(&r.join("color/00000.jpg")),
        "--depth",
        s(&r.join("depth/00000.png")),
        "--intrinsics",
        "525,525,319.5,239.5",
        "--voxel",
        "0.02",
        "--ascii",
        "--normals",
        "--out",
        s(&ply),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (cloud, fields) = read_ply(&ply).unwrap();
    assert!(fields.normal && cloud.len() > 1000);
    let json = dir.path().join("r.json");
    let o = iternet(&[
        "eval",
        "recon",
        "--pred",
        s(&ply),
        "--gt",
        s(&ply),
        "--json",
        s(&json),
    ]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(v["accuracy"].as_f64().unwrap(), 0.0);
    assert_eq!(v["fscore"].as_f64().unwrap(), 100.0);
    assert_eq!(v["threshold"].as_f64().unwrap(), 0.1);
    // A PLY without z.
    let bad = dir.path().join("bad.ply");
    std::fs::write(&bad, "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n0 0\n").unwrap();
    let o = iternet(&["eval", "recon", "--pred", s(&bad), "--gt", s(&ply)]);
    assert_fails(
        &o,
        "bad.ply: PLY vertex element lacks required properties: z",
    );
}

#[test]
fn bad_inputs_fail_cleanly_without_output() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_rgb_png(&d.join("rgb.png"), &ImageBuf::filled(8, 6, [9, 9, 9])).unwrap();
    write_depth_png(&d.join("depth.png"), &DepthMap::filled(8, 6, 1.0)).unwrap();
    write_depth_png(&d.join("small.png"), &DepthMap::filled(4, 3, 1.0)).unwrap();
    write_depth_png(&d.join("zeros.png"), &DepthMap::filled(8, 6, 0.0)).unwrap();
    write_labels_png(&d.join("labels.png"), &LabelMap::filled(8, 6, 41)).unwrap();
    std::fs::write(
        d.join("trunc.png"),
        &std::fs::read(d.join("depth.png")).unwrap()[..40],
    )
    .unwrap();
    let out = d.join("out.ply");
    let cloud = |depth: &str, extra: &[&str]| {
        let mut args = vec![
            "cloud".to_string(),
            "--rgb".into(),
            s(&d.join("rgb.png")).into(),
            "--depth".into(),
            s(&d.join(depth)).into(),
            "--intrinsics".into(),
            "10,10,3.5,2.5".into(),
            "--out".into(),
            s(&out).into(),
        ];
        args.extend(extra.iter().map(|x| x.to_string()));
        let refs: Vec<&str> = args.iter().map(|x| x.as_str()).collect();
        iternet(&refs)
    };
    assert_fails(&cloud("missing.png", &[]), "missing.png");
    assert_fails(
        &cloud("small.png", &[]),
        "small.png: size 4x3 does not match the colour image (8x6)",
    );
    assert_fails(
        &cloud("zeros.png", &[]),
        "zeros.png: depth map has no valid pixel",
    );
    assert_fails(&cloud("trunc.png", &[]), "trunc.png");
    let labels = d.join("labels.png");
    assert_fails(
        &cloud("depth.png", &["--labels", s(&labels)]),
        "label id 41 at pixel (u=0, v=0) is above 40",
    );
    assert_fails(
        &cloud("depth.png", &["--pose", "nofile.log:0"]),
        "nofile.log",
    );
    assert!(!out.exists(), "a failed run left {}", out.display());
    // No stray temporary files either.
    let leftovers: Vec<_> = std::fs::read_dir(d)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty());
    // And the good case works.
    let o = cloud("depth.png", &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(read_ply(&out).unwrap().0.len(), 48);

    let hha_out = d.join("hha.png");
    let o = iternet(&[
        "hha",
        "--depth",
        s(&d.join("zeros.png")),
        "--intrinsics",
        "10,10,3.5,2.5",
        "--out",
        s(&hha_out),
    ]);
    assert_fails(&o, "no measured depth pixel");
    assert!(!hha_out.exists());
}

#[test]
fn synth_cli_rejects_bad_shards_and_settings() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let o = iternet(&[
        "synth",
        "--out",
        s(&out),
        "--scenes",
        "2",
        "--shard-index",
        "2",
        "--shard-count",
        "2",
    ]);
    assert_fails(&o, "shard index 2 must be below the shard count 2");
    let o = iternet(&["synth", "--out", s(&out), "--scenes", "0"]);
    assert_fails(&o, "--scenes must be at least 1");
    // One scene with one bad setting: refused with its message.
    let one_scene = |setting: &[&str], message: &str| {
        let mut args = vec!["synth", "--out", s(&out), "--scenes", "1"];
        args.extend_from_slice(setting);
        assert_fails(&iternet(&args), message);
    };
    one_scene(&["--spp", "0"], "--spp must be");
    one_scene(&["--width", "99999"], "resolution");
    one_scene(&["--rooms", "corridor,attic"], "unknown room type 'attic'");
    assert!(!out.exists());
    // The Kubernetes index is picked up from the environment.
    let o = Command::new(env!("CARGO_BIN_EXE_iternet"))
        .args([
            "synth",
            "--out",
            s(&out),
            "--scenes",
            "2",
            "--views",
            "1",
            "--width",
            "32",
            "--height",
            "24",
            "--spp",
            "1",
            "--shard-count",
            "2",
        ])
        .env("JOB_COMPLETION_INDEX", "1")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.join("scenes/000001/views/00/camera.json").exists());
    assert!(
        !out.join("scenes/000000").exists(),
        "shard 1 of 2 must not render scene 0"
    );
    let sheet = dir.path().join("sheet.png");
    let o = iternet(&["show", "--dataset", s(&out), "--out", s(&sheet)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(sheet.exists());
}

#[test]
fn register_views_from_directories() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    let o = iternet(&[
        "synth",
        "--out",
        s(&ds),
        "--scenes",
        "1",
        "--views",
        "3",
        "--width",
        "96",
        "--height",
        "72",
        "--spp",
        "1",
        "--baseline",
        "narrow",
        "--seed",
        "4",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let views: Vec<PathBuf> = (0..3)
        .map(|v| ds.join(format!("scenes/000000/views/{v:02}")))
        .collect();
    let out = dir.path().join("reg");
    let mut args = vec!["register", "--out", s(&out), "--views"];
    args.extend(views.iter().map(|p| s(p)));
    let o = iternet(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let poses: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("poses.json")).unwrap()).unwrap();
    let v = poses["views"].as_array().unwrap();
    assert_eq!(v.len(), 3);
    for view in v {
        assert_eq!(view["error"]["success"], true, "{view}");
    }
    // One view: its cloud, no registration.
    let one = dir.path().join("one");
    let o = iternet(&["register", "--out", s(&one), "--views", s(&views[0])]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(read_ply(&one.join("scene.ply")).unwrap().0.len() > 100);
    // The evaluation reads predicted depth from pred:DIR/<scene>/<view>.png (here: the exact
    // depth, so every method must succeed), and names a missing prediction.
    let pred = dir.path().join("pred/000000");
    std::fs::create_dir_all(&pred).unwrap();
    for (v, view) in views.iter().enumerate() {
        std::fs::copy(view.join("depth.png"), pred.join(format!("{v:02}.png"))).unwrap();
    }
    let json = dir.path().join("reg.json");
    let depth_arg = format!("pred:{}", s(&dir.path().join("pred")));
    // Labels follow the depth: without predicted label maps the run stops, naming the file
    // (it used to fall back to the ground-truth labels silently and exit 0).
    let o = iternet(&[
        "eval",
        "registration",
        "--dataset",
        s(&ds),
        "--split",
        "all",
        "--depth",
        &depth_arg,
    ]);
    assert_fails(&o, "pred/000000/00_labels.png: predicted label map missing");
    let o = iternet(&[
        "register",
        "--dataset",
        s(&ds),
        "--scene",
        "000000",
        "--depth",
        &depth_arg,
        "--out",
        s(&dir.path().join("regpred")),
    ]);
    assert_fails(&o, "00_labels.png");
    // Ground-truth labels chosen explicitly.
    let o = iternet(&[
        "eval",
        "registration",
        "--dataset",
        s(&ds),
        "--split",
        "all",
        "--depth",
        &depth_arg,
        "--labels",
        "gt",
        "--methods",
        "global-only,ransac",
        "--per-view",
        "--json",
        s(&json),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    for m in r["methods"].as_array().unwrap() {
        assert_eq!(m["successes"], 2, "{m}");
        // Every counted view has its row: views 1 and 2 of the scene, placed within 5° / 10 cm,
        // with the true motion they were placed across.
        let rows = m["per_view"].as_array().unwrap();
        assert_eq!(rows.len(), 2, "{m}");
        for (i, v) in rows.iter().enumerate() {
            assert_eq!(v["view"], i + 1);
            assert_eq!(v["success"], true, "{v}");
            assert_eq!(v["worse_than_not_moving"], false, "{v}");
            assert!(v["translation_m"].as_f64().unwrap() < 0.1, "{v}");
            assert!(v["motion_translation_m"].as_f64().unwrap() > 0.0, "{v}");
        }
    }
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("global-only, per view:"), "{stdout}");
    assert!(stdout.contains("| true motion (° / cm) |"), "{stdout}");
    std::fs::remove_file(pred.join("02.png")).unwrap();
    let o = iternet(&[
        "eval",
        "registration",
        "--dataset",
        s(&ds),
        "--split",
        "all",
        "--depth",
        &depth_arg,
        "--labels",
        "gt",
    ]);
    assert_fails(&o, "02.png");
    // A view directory without camera.json nor --intrinsics.
    let bare = dir.path().join("bare");
    std::fs::create_dir_all(&bare).unwrap();
    for f in ["rgb.png", "depth.png"] {
        std::fs::copy(views[1].join(f), bare.join(f)).unwrap();
    }
    let o = iternet(&[
        "register",
        "--out",
        s(&dir.path().join("x")),
        "--views",
        s(&views[0]),
        s(&bare),
    ]);
    assert_fails(&o, "no camera.json and no --intrinsics");
}

#[test]
fn out_of_range_flags_are_refused_not_clamped() {
    let dir = tempfile::tempdir().unwrap();
    let d = s(dir.path());
    let out = dir.path().join("run");
    assert_fails(
        &iternet(&["train", "--data", d, "--out", s(&out), "--batch", "1"]),
        "2..=4096",
    );
    assert_fails(
        &iternet(&["train", "--data", d, "--out", s(&out), "--max-zoom", "0.5"]),
        "--max-zoom must be within 1–2, got 0.5",
    );
    assert!(!out.exists());
    assert_fails(
        &iternet(&["eval", "ablation", "--data", d, "--iterations", "0"]),
        "1..=20",
    );
    assert_fails(
        &iternet(&["bench", "net", "--batch", "1", "--presets", "tiny"]),
        "2..=4096",
    );
}

/// `iternet eval real`: every real frame scored (a row per frame in real.md, a picture per
/// frame), and a missing data directory is an error naming the file it looked for, with
/// nothing written.
#[test]
fn eval_real_scores_every_frame_and_names_a_missing_file() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("real");
    let o = iternet(&[
        "eval",
        "real",
        "--data",
        s(&shared_data().join("rgbd-frames")),
        "--out",
        s(&out),
        "--iterations",
        "1",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("real.md")).unwrap();
    for frame in ["redwood-00000", "redwood-00004", "TUM", "SUN", "NYU"] {
        assert!(md.contains(&format!("| {frame} |")), "{md}");
        assert!(out.join(format!("{frame}.png")).exists());
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("real.json")).unwrap()).unwrap();
    let ratio = json[0]["frames"][0]["scale_ratio"].as_f64().unwrap();
    assert!(ratio > 0.1 && ratio < 10.0, "{ratio}");
    // The crop consistency of every frame: a number, and the bundled small network's is
    // above 1 (it reads little scale from apparent size: README, round 15).
    assert!(md.contains("centre crop 0.75 / whole"), "{md}");
    let crops = json[0]["centre_crop_0_75_over_whole"].as_array().unwrap();
    assert_eq!(crops.len(), 8);
    for c in crops {
        let c = c.as_f64().unwrap();
        assert!(c > 1.0 && c < 1.5, "{c}");
    }

    let missing = tmp.path().join("nowhere");
    let out2 = tmp.path().join("real2");
    let o = iternet(&["eval", "real", "--data", s(&missing), "--out", s(&out2)]);
    assert_fails(&o, "nowhere/redwood/color/00000.jpg");
    assert!(!out2.exists());
}
