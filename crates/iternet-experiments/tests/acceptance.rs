//! Registration acceptance on generated rooms with exact depth and labels (issue #5):
//! narrow baselines (≤ 15°, ≤ 0.3 m) register from identity; wide baselines (≤ 60°, ≤ 1.5 m)
//! register with the FPFH + RANSAC initialiser. Success = rotation < 5° and translation < 0.1 m.

use iternet_core::dataset::Dataset;
use iternet_register::evaluate::{DepthSource, MethodSpec, evaluate};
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

#[test]
fn narrow_views_register_from_identity() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset(tmp.path(), "narrow", 3, 4, 31);
    let scenes = ds.scenes(None).unwrap();
    let r = evaluate(
        &ds,
        &scenes,
        &[MethodSpec::Iternet],
        &DepthSource::GroundTruth,
        0.02,
        None,
        &|_| {},
    )
    .unwrap();
    eprintln!("{:?}", r[0]);
    assert_eq!(r[0].views, 9);
    assert!(r[0].success_rate >= 95.0, "success {}%", r[0].success_rate);
    assert!(r[0].median_rotation_deg < 0.5 && r[0].median_translation_m < 0.01);
}

#[test]
fn wide_views_register_with_the_global_initialiser() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset(tmp.path(), "wide", 3, 3, 32);
    let scenes = ds.scenes(None).unwrap();
    let g = GlobalConfig::default();
    let r = evaluate(
        &ds,
        &scenes,
        &[MethodSpec::Iternet],
        &DepthSource::GroundTruth,
        0.02,
        Some(&g),
        &|_| {},
    )
    .unwrap();
    eprintln!("{:?}", r[0]);
    assert_eq!(r[0].views, 6);
    assert!(r[0].success_rate >= 80.0, "success {}%", r[0].success_rate);
}
