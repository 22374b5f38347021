//! Depth and label sources of the scene loader and the bookkeeping of the registration
//! comparison, on a small generated dataset.

use iternet_core::dataset::Dataset;
use iternet_core::io;
use iternet_experiments::registration::{RegistrationExperiment, evaluate};
use iternet_experiments::{DepthSource, ExperimentError, LabelSource, load_scene};
use iternet_register::MethodSpec;
use iternet_synth::generate::{Shard, SynthConfig, generate_dataset};
use std::path::Path;

fn dataset(dir: &Path, scenes: usize, views: usize) -> Dataset {
    let cfg = SynthConfig {
        scenes,
        views,
        width: 64,
        height: 48,
        spp: 1,
        seed: 5,
        baseline: "narrow".into(),
        ..SynthConfig::default()
    };
    generate_dataset(dir, &cfg, Shard::ALL, &|_| {}).unwrap();
    Dataset::open(dir).unwrap()
}

/// Writes every view's ground-truth depth as a "prediction" under `pred/<scene>/<view>.png`.
fn write_predicted_depth(ds: &Dataset, pred: &Path) {
    for f in ds.frames(None).unwrap() {
        let frame = ds.load(&f).unwrap();
        std::fs::create_dir_all(pred.join(&f.scene)).unwrap();
        io::write_depth_png(
            &pred.join(&f.scene).join(format!("{}.png", f.view)),
            &frame.depth,
        )
        .unwrap();
    }
}

#[test]
fn predicted_depth_without_predicted_labels_is_an_error_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset(&tmp.path().join("ds"), 1, 2);
    let pred = tmp.path().join("pred");
    write_predicted_depth(&ds, &pred);
    let scene = ds.scenes(None).unwrap()[0].clone();
    let depth = DepthSource::Predicted(pred.clone());
    // Labels follow the depth: the predicted label maps are required.
    let labels = LabelSource::resolve(&depth, None).unwrap();
    let err = load_scene(&ds, &scene, &depth, &labels).unwrap_err();
    let missing = pred.join(&scene).join("00_labels.png");
    match &err {
        ExperimentError::MissingPredictedLabels { path } => assert_eq!(path, &missing),
        other => panic!("unexpected error {other}"),
    }
    assert!(err.to_string().contains(&missing.display().to_string()));
    // The same through the registration comparison.
    let exp = RegistrationExperiment {
        methods: vec![MethodSpec::Icp],
        depth: depth.clone(),
        labels,
        voxel: 0.05,
        global_init: None,
        stereo: true,
        dense: true,
    };
    assert!(matches!(
        evaluate(&ds, std::slice::from_ref(&scene), &exp, &|_| {}),
        Err(ExperimentError::MissingPredictedLabels { .. })
    ));
    // Ground-truth labels chosen explicitly: loads, with the dataset's labels.
    let gt_labels = LabelSource::resolve(&depth, Some("gt")).unwrap();
    let loaded = load_scene(&ds, &scene, &depth, &gt_labels).unwrap();
    let frame = ds.load(&loaded.views[0].id).unwrap();
    assert_eq!(loaded.views[0].frame.labels, frame.labels);
    // Predicted labels present: they are used.
    for v in &loaded.views {
        let mut l = v.frame.labels.clone().unwrap();
        l.data.iter_mut().for_each(|x| *x = 7);
        io::write_labels_png(
            &pred.join(&scene).join(format!("{}_labels.png", v.id.view)),
            &l,
        )
        .unwrap();
    }
    let loaded = load_scene(
        &ds,
        &scene,
        &depth,
        &LabelSource::resolve(&depth, None).unwrap(),
    )
    .unwrap();
    assert!(
        loaded.views[0]
            .frame
            .labels
            .as_ref()
            .unwrap()
            .data
            .iter()
            .all(|&x| x == 7)
    );
}

#[test]
fn corrupted_depth_differs_between_scenes() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset(tmp.path(), 2, 2);
    let scenes = ds.scenes(None).unwrap();
    let corrupt = DepthSource::parse("corrupt").unwrap();
    // The ratio corrupted / exact at each pixel of view 0: with the old length-based seed both
    // scenes drew the same scale and warp, so the ratio maps were equal up to noise.
    let ratios: Vec<f64> = scenes
        .iter()
        .map(|s| {
            let exact =
                load_scene(&ds, s, &DepthSource::GroundTruth, &LabelSource::GroundTruth).unwrap();
            let bad = load_scene(&ds, s, &corrupt, &LabelSource::GroundTruth).unwrap();
            let (e, b) = (&exact.views[0].frame.depth, &bad.views[0].frame.depth);
            let r: Vec<f64> = e
                .data
                .iter()
                .zip(&b.data)
                .filter(|(x, _)| **x > 0.0)
                .map(|(x, y)| (*y / *x) as f64)
                .collect();
            r.iter().sum::<f64>() / r.len() as f64
        })
        .collect();
    eprintln!("mean ratio per scene: {ratios:?}");
    assert!((ratios[0] - ratios[1]).abs() > 1e-3, "{ratios:?}");
}

#[test]
fn scenes_with_one_view_are_listed_as_skipped() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset(tmp.path(), 2, 2);
    let scenes = ds.scenes(None).unwrap();
    // Make the second scene a one-view scene.
    std::fs::remove_file(ds.scene_dir(&scenes[1]).join("views/01/camera.json")).unwrap();
    let exp = RegistrationExperiment {
        methods: vec![MethodSpec::Icp, MethodSpec::Iternet],
        depth: DepthSource::GroundTruth,
        labels: LabelSource::GroundTruth,
        voxel: 0.05,
        global_init: None,
        stereo: true,
        dense: true,
    };
    let r = evaluate(&ds, &scenes, &exp, &|_| {}).unwrap();
    assert_eq!(r.scenes, vec![scenes[0].clone()]);
    assert_eq!(r.skipped.len(), 1);
    assert_eq!(
        (r.skipped[0].scene.as_str(), r.skipped[0].views),
        (scenes[1].as_str(), 1)
    );
    for m in &r.methods {
        // One scene of two views: one view to register per method, the same for all.
        assert_eq!(m.registration.views, 1);
        assert_eq!(r.recon_scenes, vec![scenes[0].clone()]);
        assert!(m.accuracy.is_some());
    }
}
