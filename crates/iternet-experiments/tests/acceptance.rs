//! Registration acceptance on generated rooms with exact depth and labels (issue #5):
//! narrow baselines (≤ 15°, ≤ 0.3 m) register from identity; wide baselines (≤ 60°, ≤ 1.5 m)
//! register with the FPFH + RANSAC initialiser. Success = rotation < 5° and translation < 0.1 m.

use iternet_core::dataset::Dataset;
use iternet_experiments::registration::{RegistrationExperiment, evaluate};
use iternet_experiments::{DepthSource, LabelSource};
use iternet_register::MethodSpec;
use iternet_register::global::GlobalConfig;
use iternet_synth::generate::{Shard, SynthConfig, generate_dataset};

fn dataset(
    dir: &std::path::Path,
    baseline: &str,
    scenes: usize,
    views: usize,
    seed: u64,
) -> Dataset {
    let cfg = SynthConfig {
        scenes,
        views,
        width: 128,
        height: 96,
        spp: 1,
        seed,
        baseline: baseline.into(),
        ..SynthConfig::default()
    };
    generate_dataset(dir, &cfg, Shard::ALL, &|_| {}).unwrap();
    Dataset::open(dir).unwrap()
}

fn experiment(global_init: Option<GlobalConfig>) -> RegistrationExperiment {
    RegistrationExperiment {
        methods: vec![MethodSpec::Iternet],
        depth: DepthSource::GroundTruth,
        labels: LabelSource::GroundTruth,
        voxel: 0.02,
        global_init,
        stereo: true,
        dense: true,
    }
}

#[test]
fn narrow_views_register_from_identity() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset(tmp.path(), "narrow", 3, 4, 31);
    let scenes = ds.scenes(None).unwrap();
    let r = evaluate(&ds, &scenes, &experiment(None), &|_| {}).unwrap();
    let m = &r.methods[0].registration;
    eprintln!("{m:?}");
    assert_eq!(m.views, 9);
    assert!(
        m.success_rate.unwrap() >= 95.0,
        "success {:?}%",
        m.success_rate
    );
    assert!(m.median_rotation_deg.unwrap() < 0.5 && m.median_translation_m.unwrap() < 0.01);
    assert_eq!(r.recon_scenes.len(), 3);
    assert!(r.skipped.is_empty());
}

#[test]
fn wide_views_register_with_the_global_initialiser() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset(tmp.path(), "wide", 3, 3, 32);
    let scenes = ds.scenes(None).unwrap();
    let r = evaluate(
        &ds,
        &scenes,
        &experiment(Some(GlobalConfig::default())),
        &|_| {},
    )
    .unwrap();
    let m = &r.methods[0].registration;
    eprintln!("{m:?}");
    assert_eq!(m.views, 6);
    assert!(
        m.success_rate.unwrap() >= 80.0,
        "success {:?}%",
        m.success_rate
    );
}
