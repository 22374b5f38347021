//! Acceptance tests of the generator on the command
//! (`--scenes 4 --views 4 --width 160 --height 120 --spp 16 --seed 7`): geometry, labels,
//! overlap, determinism, sharding and resumption.

use iternet_core::dataset::{Dataset, FrameRef};
use iternet_core::io::read_u16;
use iternet_core::ply::read_ply_requiring;
use iternet_geometry::backproject::backproject;
use iternet_geometry::spatial::PointIndex;
use iternet_synth::generate::{Shard, SynthConfig, generate_dataset};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

fn config() -> SynthConfig {
    SynthConfig {
        scenes: 4,
        views: 4,
        width: 160,
        height: 120,
        spp: 16,
        seed: 7,
        ..SynthConfig::default()
    }
}

fn all_files(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().to_string_lossy().into_owned(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

#[test]
fn generated_dataset_is_exact_consistent_and_reproducible() {
    let tmp = tempfile::tempdir().unwrap();
    let a = tmp.path().join("a");
    generate_dataset(&a, &config(), Shard::ALL, &|_| {}).unwrap();
    let ds = Dataset::open(&a).unwrap();
    let scenes = ds.scenes(None).unwrap();
    assert_eq!(scenes.len(), 4);
    let mut classes = std::collections::BTreeSet::new();
    for scene in &scenes {
        let info = ds.scene_info(scene).unwrap();
        let gt =
            read_ply_requiring(&ds.scene_dir(scene).join("gt_points.ply"), true, true).unwrap();
        let index = PointIndex::new(&gt.points);
        let class_of: BTreeMap<u32, u8> = info.objects.iter().map(|o| (o.id, o.class)).collect();
        let frames: Vec<FrameRef> = ds
            .frames(None)
            .unwrap()
            .into_iter()
            .filter(|f| &f.scene == scene)
            .collect();
        assert_eq!(frames.len(), 4);
        let mut loaded = Vec::new();
        for f in &frames {
            let frame = ds.load(f).unwrap();
            let labels = frame.labels.clone().unwrap();
            // Back-projection with the pose lands on the ground-truth surface samples.
            let mut cloud =
                backproject(&frame.depth, &frame.camera.intrinsics, None, Some(&labels)).unwrap();
            assert_eq!(
                cloud.len(),
                frame.depth.len(),
                "every pixel of a closed room sees a surface"
            );
            cloud.transform(&frame.camera.world_from_camera);
            let near = cloud
                .points
                .iter()
                .filter(|p| index.nearest(p).is_some_and(|(_, d2)| d2.sqrt() <= 0.01))
                .count();
            let frac = near as f64 / cloud.len() as f64;
            assert!(
                frac >= 0.99,
                "scene {scene} view {}: only {:.2}% of pixels within 1 cm of gt_points",
                f.view,
                100.0 * frac
            );
            // Labels agree with the object each pixel sees.
            let inst = read_u16(
                &ds.scene_dir(scene)
                    .join("views")
                    .join(&f.view)
                    .join("instance.png"),
            )
            .unwrap();
            for (i, &id) in inst.data.iter().enumerate() {
                let expected = class_of.get(&(id as u32)).copied();
                assert_eq!(
                    Some(labels.data[i]),
                    expected,
                    "scene {scene} view {} pixel {i}: instance {id}",
                    f.view
                );
                classes.insert(labels.data[i]);
            }
            loaded.push(frame);
        }
        // Consecutive overlap within the band, recorded and recomputed from the written depth.
        assert_eq!(info.view_overlaps.len(), 3);
        for (i, &ov) in info.view_overlaps.iter().enumerate() {
            assert!(
                (0.2..=0.6).contains(&ov),
                "scene {scene}: overlap {i}→{} is {ov}",
                i + 1
            );
            let measured = reprojected_overlap(&loaded[i], &loaded[i + 1]);
            assert!(
                (measured - ov).abs() < 0.1,
                "scene {scene}: recorded overlap {ov}, re-measured {measured}"
            );
        }
    }
    assert!(
        classes.len() >= 12,
        "only {} classes visible: {classes:?}",
        classes.len()
    );

    // Same seed, rendered as two shards with a resumed view: identical bytes.
    let b = tmp.path().join("b");
    for index in 0..2 {
        generate_dataset(&b, &config(), Shard { index, count: 2 }, &|_| {}).unwrap();
    }
    let view = b.join("scenes/000001/views/02");
    std::fs::remove_file(view.join("camera.json")).unwrap();
    std::fs::remove_file(view.join("rgb.png")).unwrap();
    // What a `kill -9` leaves: temporaries of a process that is gone (a pid above the kernel's
    // maximum), and one of a live process (pid 1) that a rerun must not touch.
    let dead = 4_194_305u32;
    let stale = [
        b.join(format!("scenes/000001/.gt_points.ply.{dead}.tmp")),
        view.join(format!(".rgb.png.{dead}.tmp")),
        b.join(format!(".dataset.json.{dead}.tmp")),
    ];
    for p in &stale {
        std::fs::write(p, b"partial").unwrap();
    }
    let live = b.join("scenes/000000/views/00/.rgb.png.1.tmp");
    std::fs::write(&live, b"being written").unwrap();
    let rendered = AtomicUsize::new(0);
    generate_dataset(&b, &config(), Shard::ALL, &|e| {
        if !e.skipped {
            rendered.fetch_add(1, Ordering::Relaxed);
        }
    })
    .unwrap();
    assert_eq!(
        rendered.load(Ordering::Relaxed),
        1,
        "a rerun must render only the missing view"
    );
    for p in &stale {
        assert!(!p.exists(), "stale temporary {} left behind", p.display());
    }
    assert!(live.exists(), "a live process's temporary was removed");
    std::fs::remove_file(&live).unwrap();
    let (fa, fb) = (all_files(&a), all_files(&b));
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (name, bytes) in &fa {
        assert!(bytes == &fb[name], "{name} differs between runs");
    }
}

/// Fraction of `a`'s pixels that `b` sees, from depth maps only (z-buffer test, 3 % tolerance).
fn reprojected_overlap(a: &iternet_core::dataset::Frame, b: &iternet_core::dataset::Frame) -> f64 {
    let ka = &a.camera.intrinsics;
    let kb = &b.camera.intrinsics;
    let b_from_a = b.camera.world_from_camera.inverse() * a.camera.world_from_camera;
    let (mut seen, mut total) = (0usize, 0usize);
    for v in 0..ka.height {
        for u in 0..ka.width {
            let z = *a.depth.get(u, v) as f64;
            if z <= 0.0 {
                continue;
            }
            total += 1;
            let p = b_from_a * nalgebra::Point3::from(ka.backproject(u as f64, v as f64, z));
            let Some(q) = kb.project([p.x, p.y, p.z]) else {
                continue;
            };
            let (ub, vb) = (q[0].round(), q[1].round());
            if ub < 0.0 || vb < 0.0 || ub >= kb.width as f64 || vb >= kb.height as f64 {
                continue;
            }
            let zb = *b.depth.get(ub as usize, vb as usize) as f64;
            if (zb - p.z).abs() <= 0.03 * p.z + 0.01 {
                seen += 1;
            }
        }
    }
    seen as f64 / total.max(1) as f64
}

#[test]
fn bad_settings_are_rejected_and_nothing_is_overwritten() {
    let tmp = tempfile::tempdir().unwrap();
    for bad in [
        SynthConfig {
            scenes: 0,
            ..config()
        },
        SynthConfig {
            views: 0,
            ..config()
        },
        SynthConfig { spp: 0, ..config() },
        SynthConfig {
            width: 100_000,
            ..config()
        },
        SynthConfig {
            baseline: "medium".into(),
            ..config()
        },
    ] {
        let err = generate_dataset(&tmp.path().join("x"), &bad, Shard::ALL, &|_| {}).unwrap_err();
        assert!(!err.to_string().is_empty());
        assert!(!tmp.path().join("x").exists());
    }
    let d = tmp.path().join("d");
    let small = SynthConfig {
        scenes: 1,
        views: 1,
        width: 32,
        height: 24,
        spp: 1,
        ..config()
    };
    generate_dataset(&d, &small, Shard::ALL, &|_| {}).unwrap();
    let before = all_files(&d);
    let other = SynthConfig {
        spp: 2,
        ..small.clone()
    };
    let err = generate_dataset(&d, &other, Shard::ALL, &|_| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("other settings"), "{err}");
    assert_eq!(before, all_files(&d));
    // A non-empty directory that is not a dataset is refused too.
    std::fs::write(tmp.path().join("e.txt"), "x").unwrap();
    let err = generate_dataset(tmp.path(), &small, Shard::ALL, &|_| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("not empty"), "{err}");
}

/// Handheld cameras (issue #11): heights 0.8–1.8 m and pitch from 10° up to 35° down, with
/// close-ups nearer than the room style allows; a field-of-view range gives each room its own
/// lens, reproducibly, within the range.
#[test]
fn handheld_cameras_and_per_room_fields_of_view_stay_in_their_ranges() {
    use iternet_synth::cameras::{Baseline, CameraStyle, choose_styled_views};
    use iternet_synth::generate::scene_seed;
    use iternet_synth::render::RenderScene;
    let config = SynthConfig {
        hfov_deg: 45.0,
        hfov_max_deg: Some(80.0),
        cameras: "handheld".into(),
        ..config()
    };
    config.validate().unwrap();
    let mut fovs = Vec::new();
    let (mut lowest, mut highest, mut min_pitch, mut max_pitch) =
        (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for k in 0..12 {
        let (seed, room) = scene_seed(config.seed, k);
        let kmat = config.scene_intrinsics(seed);
        assert_eq!(kmat, config.scene_intrinsics(seed), "reproducible");
        let fov = kmat.horizontal_fov().to_degrees();
        assert!((45.0..=80.0).contains(&fov), "{fov}");
        fovs.push(fov);
        let layout = iternet_synth::layout::generate(seed, room);
        let scene = RenderScene::new(&layout.geometry);
        let views = choose_styled_views(
            &layout,
            &scene,
            &kmat,
            3,
            Baseline::Narrow,
            CameraStyle::Handheld,
            seed,
        );
        for p in &views.poses {
            let z = p.translation.vector.z;
            let forward = p.rotation * nalgebra::Vector3::z();
            let pitch_down = (-forward.z).asin().to_degrees();
            assert!((0.79..=1.81).contains(&z), "scene {k}: height {z}");
            // Roll of ±3° tilts the forward axis by at most that much more.
            assert!(
                (-13.0..=38.0).contains(&pitch_down),
                "scene {k}: pitch {pitch_down}"
            );
            lowest = lowest.min(z);
            highest = highest.max(z);
            min_pitch = min_pitch.min(pitch_down);
            max_pitch = max_pitch.max(pitch_down);
        }
    }
    // The ranges are used, not just allowed: low and high cameras, upward and steep views.
    assert!(lowest < 1.1 && highest > 1.5, "heights {lowest}..{highest}");
    assert!(
        min_pitch < 0.0 && max_pitch > 25.0,
        "pitch {min_pitch}..{max_pitch}"
    );
    let spread = fovs.iter().cloned().fold(f64::MIN, f64::max)
        - fovs.iter().cloned().fold(f64::MAX, f64::min);
    assert!(spread > 15.0, "fields of view {fovs:?}");
    // A decreasing range and an unknown style are refused.
    for bad in [
        SynthConfig {
            hfov_max_deg: Some(40.0),
            ..config.clone()
        },
        SynthConfig {
            cameras: "drone".into(),
            ..config.clone()
        },
    ] {
        assert!(bad.validate().is_err());
    }
}

/// Corridors and open-plan rooms (issue #11's data variety: the long and large spaces photos
/// show, which the seven standard room types never have): opt-in through `rooms`, so every
/// recorded seed keeps drawing the rooms it drew; a corridor is long and narrow with doors
/// along it and a row of lights, an open plan is large; a corridor dataset renders and its
/// views see further than the same seeds' standard rooms.
#[test]
fn corridors_and_open_plans_are_opt_in_long_and_large() {
    use iternet_synth::generate::{scene_seed, scene_seed_among};
    use iternet_synth::layout::{RoomType, generate};
    // The default draws exactly what scene_seed always drew, and dataset.json omits it.
    let standard = config();
    for k in 0..50 {
        assert_eq!(standard.scene(k).unwrap(), scene_seed(standard.seed, k));
    }
    assert!(
        serde_json::to_value(&standard)
            .unwrap()
            .get("rooms")
            .is_none()
    );
    let all = SynthConfig {
        rooms: "all".into(),
        ..config()
    };
    assert_eq!(all.room_types().unwrap().len(), 9);
    let chosen: std::collections::BTreeSet<&str> =
        (0..60).map(|k| all.scene(k).unwrap().1.name()).collect();
    assert_eq!(chosen.len(), 9, "{chosen:?}");
    for bad in ["hall", "corridor,,kitchen", ""] {
        let cfg = SynthConfig {
            rooms: bad.into(),
            ..config()
        };
        let err = cfg.validate().unwrap_err().to_string();
        assert!(err.contains("unknown room type"), "{bad}: {err}");
    }
    // The footprint's extent along x and y.
    let extent = |layout: &iternet_synth::layout::Layout| {
        let max = |axis: usize| layout.polygon.iter().map(|p| p[axis]).fold(0.0, f64::max);
        (max(0), max(1))
    };
    // Corridors: 1.5–2.6 m by 6–12 m, several doors, a light every 2.5 m or so.
    for k in 0..8 {
        let (seed, room) = scene_seed_among(3, k, &[RoomType::Corridor]);
        assert_eq!(room, RoomType::Corridor);
        let layout = generate(seed, room);
        let (xs, ys) = extent(&layout);
        let (short, long) = (xs.min(ys), xs.max(ys));
        assert!(
            (1.5..=2.6).contains(&short) && (6.0..=12.0).contains(&long),
            "{xs} × {ys}"
        );
        let doors = layout
            .objects
            .iter()
            .filter(|o| o.class_name == "door")
            .count();
        assert!(doors >= 2, "scene {k}: {doors} doors");
        assert!(
            layout.lights.len() >= 3,
            "scene {k}: {} lights",
            layout.lights.len()
        );
        assert!(layout.free.iter().any(|&f| f), "scene {k}: no free floor");
        let (seed, room) = scene_seed_among(3, k, &[RoomType::OpenPlan]);
        let layout = generate(seed, room);
        let (xs, ys) = extent(&layout);
        assert!(xs >= 6.5 && ys >= 5.0, "open plan {xs} × {ys}");
        let sofas = layout
            .objects
            .iter()
            .filter(|o| o.class_name == "sofa")
            .count();
        let tables = layout
            .objects
            .iter()
            .filter(|o| o.class_name == "table")
            .count();
        assert!(
            sofas + tables >= 2,
            "open plan {k}: {sofas} sofas, {tables} tables"
        );
    }
    // Rendered: the first views down the corridors see further than standard rooms'.
    let tiny = |rooms: &str| SynthConfig {
        scenes: 4,
        views: 2,
        width: 64,
        height: 48,
        spp: 2,
        seed: 11,
        rooms: rooms.into(),
        ..SynthConfig::default()
    };
    let far = |rooms: &str| -> f64 {
        let dir = tempfile::tempdir().unwrap();
        generate_dataset(dir.path(), &tiny(rooms), Shard::ALL, &|_| {}).unwrap();
        let ds = Dataset::open(dir.path()).unwrap();
        let json: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join("dataset.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(
            json["generator"].get("rooms").and_then(|r| r.as_str()),
            (rooms != "standard").then_some(rooms)
        );
        let mut p90 = Vec::new();
        for frame in ds.frames(None).unwrap().iter().filter(|f| f.view == "00") {
            let view = ds.load(frame).unwrap();
            let mut d: Vec<f32> = view
                .depth
                .data
                .iter()
                .copied()
                .filter(|&d| d > 0.0)
                .collect();
            d.sort_by(f32::total_cmp);
            p90.push(d[d.len() * 9 / 10] as f64);
        }
        p90.iter().sum::<f64>() / p90.len() as f64
    };
    let (corridor, standard) = (far("corridor"), far("standard"));
    assert!(
        corridor > 5.0 && corridor > standard + 1.0,
        "90th-percentile depth: corridors {corridor:.2} m, standard rooms {standard:.2} m"
    );
}
