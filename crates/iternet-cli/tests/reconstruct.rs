//! `iternet reconstruct`, `predict` and `demo` end to end with the bundled model: outputs,
//! the report in headless Chromium, and bad input (message naming the file, non-zero exit,
//! nothing written).

use std::path::Path;
use std::process::{Command, Output};

mod common;
use common::{assert_fails, iternet, s, shared_data};

fn assert_ok(o: &Output) {
    assert!(
        o.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn redwood(i: usize) -> String {
    s(&shared_data().join(format!("rgbd-frames/redwood/color/{i:05}.jpg"))).to_string()
}

/// `chromium` under a two-minute `timeout` where coreutils has one (a hung browser must not hang
/// the test suite).
fn browser(chromium: &str) -> Command {
    if Command::new("timeout")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
    {
        let mut c = Command::new("timeout");
        c.args(["120", chromium]);
        c
    } else {
        Command::new(chromium)
    }
}

/// A skipped browser check: a message, and a failure where CI=true (CI installs Debian's
/// `chromium`, see `.ci/run`), so that a skip never passes unnoticed there.
fn skip_browser_check(why: &str) {
    let message = format!("SKIPPED the browser check: {why}");
    if std::env::var("CI").is_ok_and(|v| v == "true" || v == "1") {
        panic!("{message} (CI=true: the browser check must run)");
    }
    eprintln!("{message}");
}

/// Opens `report` in headless Chromium; returns the viewer's status line, or `None` (see
/// [`skip_browser_check`]) where Chromium is not installed or does not run. With
/// `screenshot`, also writes a 1280×900 PNG of the page there.
fn chromium_viewer_status(report: &Path, screenshot: Option<&Path>) -> Option<String> {
    let chromium = ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find(|c| {
            Command::new(c)
                .arg("--version")
                .output()
                .is_ok_and(|o| o.status.success())
        });
    let Some(chromium) = chromium else {
        skip_browser_check("no Chromium found (install Debian's `chromium` to run it)");
        return None;
    };
    let url = format!("file://{}", report.canonicalize().unwrap().display());
    let mut args = vec![
        "--headless=new".to_string(),
        "--no-sandbox".into(),
        "--disable-gpu".into(),
        "--enable-unsafe-swiftshader".into(),
        "--use-angle=swiftshader".into(),
        "--window-size=1280,900".into(),
        "--virtual-time-budget=10000".into(),
    ];
    if let Some(p) = screenshot {
        let mut a = args.clone();
        a.push(format!("--screenshot={}", p.display()));
        a.push(url.clone());
        let o = browser(chromium).args(&a).output().unwrap();
        assert!(
            p.is_file(),
            "{chromium} wrote no screenshot to {}: {}",
            p.display(),
            String::from_utf8_lossy(&o.stderr)
        );
    }
    args.push("--dump-dom".into());
    args.push(url);
    let o = browser(chromium).args(&args).output().unwrap();
    let dom = String::from_utf8_lossy(&o.stdout);
    let Some(start) = dom.find("<pre id=\"viewer-status\">").map(|i| i + 24) else {
        // The browser itself did not run (sandbox, display, missing libraries): an
        // environment problem, not a report problem.
        let err = String::from_utf8_lossy(&o.stderr);
        skip_browser_check(&format!(
            "{chromium} produced no page ({}): {}",
            o.status,
            err.lines().rev().take(3).collect::<Vec<_>>().join(" | ")
        ));
        return None;
    };
    let end = start + dom[start..].find('<').unwrap();
    Some(dom[start..end].to_string())
}

#[test]
fn reconstruct_redwood_photos_and_view_the_report_in_chromium() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("room");
    let o = iternet(&[
        "reconstruct",
        &redwood(0),
        &redwood(2),
        &redwood(4),
        "--out",
        s(&out),
        "--split-classes",
    ]);
    assert_ok(&o);
    for f in [
        "scene.ply",
        "poses.json",
        "summary.json",
        "report.html",
        "views/00_00000_rgb.png",
        "views/02_00004_labels_k3_color.png",
        "views/01_00002_depth_fused.png",
        "views/01_00002_depth_fused_color.png",
    ] {
        assert!(out.join(f).exists(), "missing {f}");
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    let views = summary["views"].as_array().unwrap();
    assert_eq!(views.len(), 3);
    assert_eq!(
        views[0]["intrinsics"]["source"],
        "default 60° horizontal field of view (no EXIF focal length)"
    );
    assert_eq!(views[0]["convergence"].as_array().unwrap().len(), 3);
    assert!(
        summary["timings_s"]["predict_per_view"]
            .as_array()
            .unwrap()
            .len()
            == 3
    );
    let cloud = iternet_core::ply::read_ply_requiring(&out.join("scene.ply"), true, true).unwrap();
    assert_eq!(cloud.len() as u64, summary["points"].as_u64().unwrap());
    assert!(cloud.views.is_some());
    assert!(std::fs::read_dir(out.join("classes")).unwrap().count() >= 1);
    // The plausible room shape: depths within a room and a scene a few metres across.
    let (lo, hi) = cloud
        .points
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), p| (a.min(p.z), b.max(p.z)));
    assert!(lo > 0.0 && hi < 8.0, "depth range {lo}..{hi}");
    // Every placed photo's depth went through the multi-view stereo refinement and the
    // summary says how much of it took stereo depth: the outer photos (10 cm apart) some, the
    // middle one (5 cm from each) none — too short a baseline for the stereo's rule.
    let accepted: Vec<f64> = summary["placement"]["views"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| {
            assert_eq!(v["stereo"]["sources"], 2, "{}", v["stereo"]);
            v["stereo"]["accepted_fraction"].as_f64().unwrap()
        })
        .collect();
    assert!(
        accepted.iter().all(|a| (0.0..=1.0).contains(a)),
        "{accepted:?}"
    );
    assert!(accepted[0] > 0.02 && accepted[2] > 0.02, "{accepted:?}");
    assert!(summary["timings_s"]["stereo"].as_f64().unwrap() > 0.0);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("stereo depth") && html.contains("% of pixels (median change"));
    assert!(html.contains("depth fused into the scene"));
    // Every view's placement and depth correction are shown (issue #10).
    assert!(html.contains("How each view was placed") && html.contains("features: "));
    assert!(
        !html.contains("<script src=") && !html.contains("<link "),
        "the report loads nothing from outside"
    );
    // ITERNET_SCREENSHOT=path also writes a screenshot of the report there.
    let shot = std::env::var_os("ITERNET_SCREENSHOT").map(std::path::PathBuf::from);
    if let Some(status) = chromium_viewer_status(&out.join("report.html"), shot.as_deref()) {
        assert!(status.starts_with("ok points="), "viewer status: {status}");
        let lit: usize = status
            .split("lit_pixels=")
            .nth(1)
            .unwrap()
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!(lit > 5000, "the 3D view is blank: {status}");
    }
}

#[test]
fn bad_inputs_fail_clearly_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    // Not an image.
    let junk = dir.path().join("notes.jpg");
    std::fs::write(&junk, b"this is not a photo").unwrap();
    assert_fails(
        &iternet(&["reconstruct", &redwood(0), s(&junk), "--out", s(&out)]),
        "notes.jpg",
    );
    assert!(!out.exists());
    // A photo cut short (an interrupted copy): the JPEG decoder alone would grey its rest.
    let cut = dir.path().join("cut.jpg");
    let bytes = std::fs::read(redwood(2)).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
    let o = iternet(&["reconstruct", &redwood(0), s(&cut), "--out", s(&out)]);
    assert_fails(&o, "cut.jpg");
    assert!(String::from_utf8_lossy(&o.stderr).contains("truncated JPEG"));
    assert!(!out.exists());
    // Missing file.
    assert_fails(
        &iternet(&["reconstruct", "/nonexistent/a.jpg", "--out", s(&out)]),
        "/nonexistent/a.jpg",
    );
    // A blank photo has no usable depth.
    let blank = dir.path().join("sky.png");
    iternet_core::io::write_rgb_png(
        &blank,
        &iternet_core::ImageBuf::filled(64, 48, [120, 170, 230]),
    )
    .unwrap();
    assert_fails(
        &iternet(&["reconstruct", &redwood(0), s(&blank), "--out", s(&out)]),
        "sky",
    );
    assert!(!out.exists());
    // Very different sizes.
    let tiny = dir.path().join("thumb.png");
    let img = iternet_core::io::read_rgb(Path::new(&redwood(0)))
        .unwrap()
        .resized(40, 30);
    iternet_core::io::write_rgb_png(&tiny, &img).unwrap();
    assert_fails(
        &iternet(&["reconstruct", &redwood(0), s(&tiny), "--out", s(&out)]),
        "very different sizes",
    );
    // No image at all.
    assert_fails(&iternet(&["reconstruct", "--out", s(&out)]), "IMAGES");
    // A model of the wrong kind.
    let model = dir.path().join("tiny.bpk");
    let net = iternet_net::IterNet::new(
        &iternet_net::Preset::Tiny.config(),
        &iternet_net::cpu_device(),
    );
    net.save(&model).unwrap();
    let fake = dir.path().join("fake.bpk");
    std::fs::write(&fake, b"BURNPACK? no").unwrap();
    assert_fails(
        &iternet(&[
            "reconstruct",
            &redwood(0),
            "--out",
            s(&out),
            "--model",
            s(&fake),
        ]),
        "fake.bpk",
    );
    assert!(!out.exists());
    // The tiny model is a valid model and works (any preset loads by its own metadata).
    assert_ok(&iternet(&[
        "predict",
        &redwood(0),
        "--out",
        s(&dir.path().join("p")),
        "--model",
        s(&model),
        "--iterations",
        "1",
    ]));
    // One photo: single-view reconstruction with a notice; an existing --out is refused.
    let o = iternet(&["reconstruct", &redwood(0), "--out", s(&out)]);
    assert_ok(&o);
    assert!(String::from_utf8_lossy(&o.stderr).contains("single-view"));
    assert_fails(
        &iternet(&["reconstruct", &redwood(0), "--out", s(&out)]),
        "exists; pass --force",
    );
    assert!(out.join(".iternet-output").is_file(), "output not marked");
    // A killed run's temporary beside --out goes on the rerun; a live process's stays.
    let stale = dir.path().join(".out.tmp-4194305");
    std::fs::create_dir_all(stale.join("views")).unwrap();
    let live = dir.path().join(".out.tmp-1");
    std::fs::create_dir(&live).unwrap();
    assert_ok(&iternet(&[
        "reconstruct",
        &redwood(0),
        "--out",
        s(&out),
        "--force",
    ]));
    assert!(!stale.exists(), "stale temporary directory left behind");
    assert!(live.exists(), "a live process's temporary was removed");
    // --force replaces only a directory this tool wrote: a user's folder is refused by name,
    // before any work, and nothing in it is deleted.
    let thesis = dir.path().join("thesis");
    std::fs::create_dir(&thesis).unwrap();
    std::fs::write(thesis.join("chapter1.tex"), b"my thesis").unwrap();
    let o = iternet(&["reconstruct", &redwood(0), "--out", s(&thesis), "--force"]);
    assert_fails(&o, s(&thesis));
    assert_fails(&o, "not an output directory written by iternet");
    assert_eq!(
        std::fs::read(thesis.join("chapter1.tex")).unwrap(),
        b"my thesis"
    );
    assert_eq!(std::fs::read_dir(&thesis).unwrap().count(), 1);
    // K is honoured or refused with the allowed range, never clamped.
    let k0 = dir.path().join("k0");
    assert_fails(
        &iternet(&[
            "reconstruct",
            &redwood(0),
            "--out",
            s(&k0),
            "--iterations",
            "0",
        ]),
        "1..=20",
    );
    assert!(!k0.exists());
}

#[test]
fn predict_reads_grayscale_16_bit_photos_and_writes_outputs_at_their_size() {
    let dir = tempfile::tempdir().unwrap();
    let gray = dir.path().join("gray16.png");
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(150, 101, |x, y| {
        image::Luma([((x * 400 + y * 250) % 65535) as u16])
    });
    img.save(&gray).unwrap();
    let out = dir.path().join("pred");
    assert_ok(&iternet(&[
        "predict",
        s(&gray),
        "--out",
        s(&out),
        "--iterations",
        "1",
        "--fov",
        "70",
    ]));
    let d = iternet_core::io::read_depth(
        &out.join("gray16_depth_k1.png"),
        iternet_core::io::DepthEncoding::Scaled {
            units_per_metre: 1000.0,
        },
    )
    .unwrap();
    assert_eq!(d.size(), (150, 101));
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("predictions.json")).unwrap()).unwrap();
    assert_eq!(summary["images"][0]["intrinsics_source"], "fov-flag");
}

#[test]
fn predict_writes_every_iteration_for_real_photos_of_any_format() {
    let dir = tempfile::tempdir().unwrap();
    let single = shared_data().join("rgbd-frames/single");
    let out = dir.path().join("pred");
    let o = iternet(&[
        "predict",
        s(&single.join("NYU_color.ppm")),
        s(&single.join("SUN_color.jpg")),
        s(&single.join("TUM_color.png")),
        "--out",
        s(&out),
        "--iterations",
        "2",
    ]);
    assert_ok(&o);
    for stem in ["NYU_color", "SUN_color", "TUM_color"] {
        for k in 0..=2 {
            let d = iternet_core::io::read_depth(
                &out.join(format!("{stem}_depth_k{k}.png")),
                iternet_core::io::DepthEncoding::Scaled {
                    units_per_metre: 1000.0,
                },
            )
            .unwrap();
            let rgb = iternet_core::io::read_rgb(&single.join(format!(
                "{stem}.{}",
                match stem {
                    "NYU_color" => "ppm",
                    "SUN_color" => "jpg",
                    _ => "png",
                }
            )))
            .unwrap();
            assert_eq!(d.size(), rgb.size(), "outputs at the input size");
            assert!(d.valid_count() == d.len());
            if k > 0 {
                assert!(out.join(format!("{stem}_labels_k{k}.png")).exists());
            }
        }
    }
}

#[test]
fn demo_reconstructs_a_generated_room_from_its_photos_and_refuses_to_overwrite() {
    let dir = tempfile::tempdir().unwrap();
    // --force never replaces a directory this tool did not write.
    let mine = dir.path().join("mine");
    std::fs::create_dir(&mine).unwrap();
    std::fs::write(mine.join("notes.txt"), b"keep me").unwrap();
    let o = iternet(&["demo", "--out", s(&mine), "--force"]);
    assert_fails(&o, s(&mine));
    assert_fails(&o, "not an output directory written by iternet");
    assert_eq!(std::fs::read(mine.join("notes.txt")).unwrap(), b"keep me");
    assert_eq!(std::fs::read_dir(&mine).unwrap().count(), 1);
    assert_fails(
        &iternet(&[
            "demo",
            "--out",
            s(&dir.path().join("k0")),
            "--iterations",
            "0",
        ]),
        "1..=20",
    );
    let out = dir.path().join("demo");
    let args = [
        "demo",
        "--out",
        s(&out),
        "--width",
        "128",
        "--height",
        "96",
        "--spp",
        "8",
        "--views",
        "3",
    ];
    let o = iternet(&args);
    assert_ok(&o);
    for f in [
        "scene.ply",
        "poses.json",
        "summary.json",
        "report.html",
        "views",
        "dataset/dataset.json",
    ] {
        assert!(out.join(f).exists(), "missing {f}");
    }
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("depth rel") && stdout.contains("fused scene vs gt_points"),
        "{stdout}"
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    let per_it = summary["evaluation"]["per_iteration"].as_array().unwrap();
    assert_eq!(per_it.len(), 4, "iterations 0..=3");
    // The bundled model (round 12) on this room (seed 11, 128×96, 3 views) measured depth rel
    // 0.0898 and mIoU 37.7 % at K = 3 (`iternet demo --width 128 --height 96 --spp 8 --views
    // 3`; round 11: 0.0905 and 33.5 %; round 9: 0.0869 and 40.2 %; round 5: 0.1040 and
    // 24.4 %, without mirror averaging 0.1123 and 23.9 %; round 3: 0.1573 and 21.9 %; round 2:
    // 0.1846 and 16.5 %): a band around them, so that
    // a regression of the model or of inference fails here (the golden inference test in
    // iternet-recon pins the outputs exactly).
    let rel = per_it[3]["depth"]["rel"].as_f64().unwrap();
    assert!((0.075..0.11).contains(&rel), "depth rel {rel}");
    let miou = per_it[3]["seg"]["miou"].as_f64().unwrap();
    assert!(miou > 32.0, "mIoU {miou}");
    assert!(
        summary["evaluation"]["reconstruction"]["accuracy"]
            .as_f64()
            .unwrap()
            < 0.5
    );
    let o = iternet(&args);
    assert_fails(&o, "exists; pass --force");
    assert!(out.join("report.html").exists());
    assert!(out.join(".iternet-output").is_file(), "output not marked");
}

/// `iternet bench reconstruct`: the whole run timed per stage (the JSON has every stage, each
/// time positive, the parts within the whole), and a missing photo is an error naming it.
#[test]
fn bench_reconstruct_times_every_stage_and_names_a_missing_photo() {
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("bench.json");
    let o = iternet(&[
        "bench",
        "reconstruct",
        &redwood(0),
        &redwood(2),
        "--intrinsics",
        "525,525,319.5,239.5",
        "--runs",
        "1",
        "--json",
        s(&json),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("issue #11's 1 s"), "{stdout}");
    let stages: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let time = |name: &str| {
        let stage = stages
            .as_array()
            .unwrap()
            .iter()
            .find(|st| st["stage"] == name)
            .unwrap_or_else(|| panic!("no stage {name} in {stages}"));
        assert_eq!(stage["runs"].as_array().unwrap().len(), 1);
        stage["median"].as_f64().unwrap()
    };
    let (total, registration, per_view) = (
        time("total"),
        time("registration (all of it)"),
        time("per view"),
    );
    assert!(registration > 0.0 && registration < total, "{stages}");
    assert!(time("features") < registration && time("stereo") < registration);
    assert!((per_view - total / 2.0).abs() < 1e-9, "{stages}");
    let missing = tmp.path().join("missing.jpg");
    assert_fails(
        &iternet(&[
            "bench",
            "reconstruct",
            &redwood(0),
            s(&missing),
            "--runs",
            "1",
        ]),
        "missing.jpg",
    );
}
