//! Real photos end to end: Redwood frames 0, 2 and 4 of `../shared/data/rgbd-frames` through the
//! whole pipeline with the bundled model (no sensor depth) land near the poses of their
//! `trajectory.log` — and much nearer than not moving them (true motions 1.5° / 4.7 cm and
//! 3.0° / 9.8 cm). Issue #10 asks for 2° / 5 cm, asserted here; measured 0.04° / 1.8 cm and
//! 0.12° / 3.9 cm with the model bundled in issue #11's first round (the previous model: 0.07° /
//! 2.4 cm and 0.18° / 5.1 cm), the translation limited by the metric scale of the predicted
//! depth.

use iternet_core::Intrinsics;
use iternet_core::camera::read_trajectory_log;
use iternet_geometry::rigid::pose_error;
use iternet_recon::{ReconstructConfig, Reconstructor, ViewInput};

/// The Redwood frames of `../shared/data`.
fn redwood_dir() -> std::path::PathBuf {
    iternet_core::reference::shared_data_dir()
        .unwrap()
        .join("rgbd-frames/redwood")
}

/// Redwood frame `i` with the intrinsics `k`.
fn redwood_photo(i: usize, k: Intrinsics) -> ViewInput {
    ViewInput::from_photo(&redwood_dir().join(format!("color/0000{i}.jpg")), Some(k)).unwrap()
}

/// The Redwood camera.
fn redwood_k() -> Intrinsics {
    Intrinsics::parse("525,525,319.5,239.5", 640, 480).unwrap()
}

#[test]
fn redwood_photos_are_placed_near_their_trajectory() {
    let r = redwood_dir();
    let views: Vec<ViewInput> = [0, 2, 4].map(|i| redwood_photo(i, redwood_k())).to_vec();
    let rec = Reconstructor::new(ReconstructConfig::default())
        .unwrap()
        .run(&views, &mut |_| {})
        .unwrap();
    let traj = read_trajectory_log(&r.join("trajectory.log")).unwrap();
    let placement = rec
        .placement
        .as_ref()
        .expect("the iternet method places by features");
    for (v, frame) in [(1, 2), (2, 4)] {
        let truth = traj[0].inverse() * traj[frame];
        let (rot0, t0) = pose_error(&iternet_core::Pose::identity(), &truth);
        let pose = rec.poses()[v].expect("placed");
        let (rot, t) = pose_error(&pose, &truth);
        eprintln!(
            "view {v}: {rot:.2}° {:.1} cm (motion {rot0:.2}° {:.1} cm), {:?}",
            t * 100.0,
            t0 * 100.0,
            placement.views[v].placed_by
        );
        assert!(rot < 2.0, "view {v}: {rot}°");
        assert!(
            t < 0.05 && t < 0.6 * t0,
            "view {v}: {t} m for a motion of {t0} m"
        );
    }
}

/// Bad input of issue #10 in one run: a textureless photo (a blank wall: a smooth gradient
/// with sensor noise), a second copy of the first photo, a photo of another room (SUN), and a
/// photo at half the resolution (frame 4 at 320×240, its intrinsics scaled). Each gets a
/// per-view verdict and the others are still placed; nothing panics. Then the three photos
/// with intrinsics 30 % off: placed, with a larger error, not a failure.
#[test]
fn bad_photos_get_a_verdict_and_the_others_are_placed() {
    use iternet_views::scene::PlacedBy;
    let data = iternet_core::reference::shared_data_dir().unwrap();
    let r = redwood_dir();
    let k = redwood_k();
    let photo = |i: usize| redwood_photo(i, k);
    let mut rng = iternet_geometry::SplitMix64::new(3);
    let wall_pixels = (0..640 * 480)
        .map(|i| {
            let g = 150.0 + 30.0 * (i / 640) as f64 / 480.0 + (rng.next_u64() % 5) as f64 - 2.0;
            [g as u8, (g - 5.0) as u8, (g - 12.0) as u8]
        })
        .collect();
    let wall = ViewInput {
        name: "wall".into(),
        rgb: iternet_core::RgbImage::from_vec(640, 480, wall_pixels).unwrap(),
        intrinsics: k,
        intrinsics_source: "test".into(),
    };
    let mut copy = photo(0);
    copy.name = "copy-of-0".into();
    let other_room =
        ViewInput::from_photo(&data.join("rgbd-frames/single/SUN_color.jpg"), None).unwrap();
    let full = photo(4);
    let small = ViewInput {
        name: "small-4".into(),
        rgb: full.rgb.resized(320, 240),
        intrinsics: k.scaled_to(320, 240),
        intrinsics_source: "test".into(),
    };
    let views = vec![photo(0), photo(2), wall, copy, other_room, small];
    let rec = Reconstructor::new(ReconstructConfig::default())
        .unwrap()
        .run(&views, &mut |_| {})
        .unwrap();
    let placement = rec.placement.as_ref().unwrap();
    let by = |v: usize| &placement.views[v].placed_by;
    for (v, view) in views.iter().enumerate() {
        eprintln!("{}: {:?} {:?}", view.name, by(v), rec.poses()[v]);
    }
    // The textureless photo and the other room: unplaced with a reason, or low confidence.
    for v in [2, 4] {
        match by(v) {
            PlacedBy::Unplaced { reason } => assert!(!reason.is_empty()),
            other => assert_eq!(placement.views[v].confidence, "low", "{other:?}"),
        }
        assert!(
            rec.notices.iter().any(|n| n.contains(&views[v].name)),
            "no notice for {}: {:?}",
            views[v].name,
            rec.notices
        );
    }
    // The copy is named as such, lands on the first photo; the real photos are placed by their
    // features.
    assert!(
        rec.notices
            .iter()
            .any(|n| n.contains("copy-of-0 has the same pixels as")),
        "no notice for the copy: {:?}",
        rec.notices
    );
    let (rot, t) = pose_error(
        &rec.poses()[3].expect("copy placed"),
        &iternet_core::Pose::identity(),
    );
    assert!(
        rot < 0.5 && t < 0.02,
        "copy of view 0 placed {rot}° / {t} m away"
    );
    let traj = read_trajectory_log(&r.join("trajectory.log")).unwrap();
    for (v, frame) in [(1, 2), (5, 4)] {
        assert!(matches!(by(v), PlacedBy::Features { .. }), "{:?}", by(v));
        let (rot, t) = pose_error(&rec.poses()[v].unwrap(), &(traj[0].inverse() * traj[frame]));
        assert!(rot < 2.0 && t < 0.1, "{}: {rot}° / {t} m", views[v].name);
    }

    // Intrinsics 30 % off (fx = fy = 682 instead of 525).
    let off = Intrinsics::parse("682,682,319.5,239.5", 640, 480).unwrap();
    let views: Vec<ViewInput> = [0, 2, 4].iter().map(|&i| redwood_photo(i, off)).collect();
    let rec = Reconstructor::new(ReconstructConfig::default())
        .unwrap()
        .run(&views, &mut |_| {})
        .unwrap();
    for (v, frame) in [(1, 2), (2, 4)] {
        let pose = rec.poses()[v].expect("placed despite wrong intrinsics");
        let (rot, t) = pose_error(&pose, &(traj[0].inverse() * traj[frame]));
        eprintln!(
            "intrinsics 30 % off, view {v}: {rot:.2}° {:.1} cm",
            t * 100.0
        );
        assert!(rot < 5.0 && t < 0.2, "view {v}: {rot}° / {t} m");
    }
}

/// A photo of another room given first (SUN) links to none of the Redwood photos: the scene is
/// placed in the frame of the first Redwood photo instead, listed first with a notice, and the
/// other two land near their trajectory; the stray photo gets a verdict of its own.
#[test]
fn a_first_photo_of_another_room_does_not_take_the_others_with_it() {
    use iternet_views::scene::PlacedBy;
    let data = iternet_core::reference::shared_data_dir().unwrap();
    let r = redwood_dir();
    let other_room =
        ViewInput::from_photo(&data.join("rgbd-frames/single/SUN_color.jpg"), None).unwrap();
    let mut views = vec![other_room];
    views.extend([0, 2, 4].map(|i| redwood_photo(i, redwood_k())));
    let rec = Reconstructor::new(ReconstructConfig::default())
        .unwrap()
        .run(&views, &mut |_| {})
        .unwrap();
    let names: Vec<&str> = rec.views.iter().map(|o| o.input.name.as_str()).collect();
    assert_eq!(names[0], views[1].name, "{names:?}");
    assert!(names.contains(&views[0].name.as_str()), "{names:?}");
    assert!(
        rec.notices
            .iter()
            .any(|n| n.contains(&views[0].name) && n.contains("in the frame of")),
        "{:?}",
        rec.notices
    );
    let placement = rec.placement.as_ref().unwrap();
    let traj = read_trajectory_log(&r.join("trajectory.log")).unwrap();
    for (name, frame) in [(&views[2].name, 2), (&views[3].name, 4)] {
        let v = names.iter().position(|n| n == name).unwrap();
        assert!(
            matches!(placement.views[v].placed_by, PlacedBy::Features { .. }),
            "{name}: {:?}",
            placement.views[v].placed_by
        );
        let (rot, t) = pose_error(&rec.poses()[v].unwrap(), &(traj[0].inverse() * traj[frame]));
        assert!(rot < 2.0 && t < 0.05, "{name}: {rot}° / {t} m");
    }
    let stray = names.iter().position(|n| *n == views[0].name).unwrap();
    match &placement.views[stray].placed_by {
        PlacedBy::Unplaced { reason } => assert!(!reason.is_empty()),
        other => assert_eq!(placement.views[stray].confidence, "low", "{other:?}"),
    }
}
