//! Training runs on a tiny generated dataset: a run killed mid-epoch and resumed ends with the
//! same metrics history as an uninterrupted run; model files round-trip and bad ones are
//! rejected with the file named.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use iternet_net::train::{RunState, Stage, TrainData, TrainEvent, TrainOptions, train};
use iternet_net::{IterNet, NetError, Preset};
use iternet_synth::generate::{Shard, SynthConfig, generate_dataset};

fn tiny_dataset(dir: &Path) {
    let config = SynthConfig {
        scenes: 3,
        views: 4,
        width: 48,
        height: 36,
        spp: 2,
        seed: 4,
        ..SynthConfig::default()
    };
    generate_dataset(dir, &config, Shard::ALL, &|_| {}).unwrap();
}

fn options() -> TrainOptions {
    let mut o = TrainOptions::new(Preset::Tiny);
    o.stages = vec![Stage::DepthRgb, Stage::SegFt];
    o.epochs = Some(2);
    o.batch = 2;
    o.seed = 9;
    o
}

/// A new run of `options` on `data` in `dir`, trained to the end (nothing cancels it, nothing
/// observes it).
fn train_run(
    dir: &Path,
    options: TrainOptions,
    data: &Path,
) -> Result<RunState, iternet_net::NetError> {
    train(
        dir,
        Some(options),
        TrainData::one(data),
        false,
        &AtomicBool::new(false),
        &mut |_| {},
    )
}

/// The first epoch's training loss of a one-epoch run of `stage` in `dir/name`, with `configure`
/// applied to the options.
fn first_epoch_loss(
    dir: &Path,
    data: &Path,
    name: &str,
    stage: Stage,
    configure: impl Fn(&mut TrainOptions),
) -> f64 {
    let mut o = options();
    o.stages = vec![stage];
    o.epochs = Some(1);
    configure(&mut o);
    let state = train_run(&dir.join(name), o, data).unwrap();
    state.history[0].train_loss
}

/// Everything but the timings is reproducible (up to summation order in the last digits).
fn same_epoch(a: &iternet_net::train::EpochRecord, b: &iternet_net::train::EpochRecord) {
    assert_eq!(
        (a.stage, a.epoch, a.learning_rate),
        (b.stage, b.epoch, b.learning_rate)
    );
    let close = |x: f64, y: f64| (x - y).abs() <= 1e-6 * (1.0 + x.abs());
    assert!(
        close(a.train_loss, b.train_loss),
        "{:?} {}: loss {} vs {}",
        a.stage,
        a.epoch,
        a.train_loss,
        b.train_loss
    );
    assert_eq!(
        a.val.keys().collect::<Vec<_>>(),
        b.val.keys().collect::<Vec<_>>()
    );
    for (k, v) in &a.val {
        assert!(
            close(*v, b.val[k]),
            "{:?} {}: {k} {v} vs {}",
            a.stage,
            a.epoch,
            b.val[k]
        );
    }
}

/// `predicted_labels` swaps the semantic branch's ground-truth input for the labels the model's
/// own SegNet predicts: the same run with it on sees other inputs (another loss), reproducibly.
#[test]
fn depth_stages_can_train_the_semantic_branch_on_predicted_labels() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    let run = |name: &str, fraction: f64| {
        first_epoch_loss(tmp.path(), &data, name, Stage::DepthSem, |o| {
            o.predicted_labels = fraction
        })
    };
    let ground_truth = run("gt", 0.0);
    let predicted = run("pred", 1.0);
    let predicted_again = run("pred-again", 1.0);
    assert!(ground_truth.is_finite() && predicted.is_finite());
    assert!(
        (ground_truth - predicted).abs() > 1e-6 * ground_truth.abs(),
        "the semantic branch saw the same labels: loss {ground_truth} both ways"
    );
    assert!(
        (predicted - predicted_again).abs() <= 1e-6 * (1.0 + predicted.abs()),
        "predicted-label training is not reproducible: {predicted} vs {predicted_again}"
    );
}

fn scalar(p: &burn::module::Param<burn::tensor::Tensor<1>>) -> f32 {
    p.val().into_data().try_to_vec::<f32>().unwrap()[0]
}

/// depth-sem trains the semantic branch *and* CRF5 on the fixed RGB cascade, and
/// `crf_lr_mult` makes CRF5's weights move much further in the same epoch.
#[test]
fn depth_sem_trains_crf5_on_the_fixed_cascade_and_crf_lr_mult_speeds_its_weights() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    let device = iternet_net::cpu_device();
    let init = IterNet::new_seeded(&Preset::Tiny.config(), &device, 3);
    let init_path = tmp.path().join("init.bpk");
    init.save(&init_path).unwrap();
    let trained = |name: &str, mult: f64| {
        first_epoch_loss(tmp.path(), &data, name, Stage::DepthSem, |o| {
            o.init = Some(init_path.clone());
            o.crf_lr_mult = mult;
        });
        IterNet::load(&tmp.path().join(name).join("model.bpk"), &device).unwrap()
    };
    let plain = trained("plain", 1.0);
    let fast = trained("fast", 100.0);
    let moved = |m: &IterNet| {
        (scalar(&m.depth.semantic_crf.w_spatial) - scalar(&init.depth.semantic_crf.w_spatial)).abs()
            + (scalar(&m.depth.semantic_crf.w_bilateral)
                - scalar(&init.depth.semantic_crf.w_bilateral))
            .abs()
    };
    assert!(moved(&plain) > 0.0, "depth-sem left CRF5 untrained");
    assert!(
        moved(&fast) > 10.0 * moved(&plain),
        "crf_lr_mult 100 moved CRF5 by {} vs {} at 1",
        moved(&fast),
        moved(&plain)
    );
    for m in [&plain, &fast] {
        for (a, b) in m.depth.cascade.iter().zip(&init.depth.cascade) {
            assert_eq!(
                scalar(&a.w_spatial),
                scalar(&b.w_spatial),
                "the cascade trained"
            );
            assert_eq!(scalar(&a.w_bilateral), scalar(&b.w_bilateral));
        }
        let side = |n: &IterNet| n.depth.side_heads[0].weight.val().into_data();
        assert_eq!(side(m), side(&init), "a side head trained in depth-sem");
    }
}

#[test]
fn a_killed_run_resumes_from_its_last_checkpoint_with_the_same_history() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    let never = AtomicBool::new(false);

    let full = tmp.path().join("full");
    let reference = train_run(&full, options(), &data).unwrap();
    assert_eq!(reference.history.len(), 4);

    // "Kill" the second run in the middle of its third epoch (the first of seg-ft, which also
    // trains on HHA of predicted depth).
    let run = tmp.path().join("killed");
    let cancel = AtomicBool::new(false);
    let mut batches_seen = 0;
    let result = train(
        &run,
        Some(options()),
        TrainData::one(&data),
        false,
        &cancel,
        &mut |e| {
            if let TrainEvent::Batch {
                stage: Stage::SegFt,
                ..
            } = e
            {
                batches_seen += 1;
                if batches_seen == 2 {
                    cancel.store(true, Ordering::Relaxed);
                }
            }
        },
    );
    assert!(matches!(result, Err(NetError::Interrupted)), "{result:?}");
    let saved = RunState::read(&run).unwrap();
    assert_eq!(
        saved.history.len(),
        2,
        "the two finished epochs are on disk"
    );
    for (a, b) in saved.history.iter().zip(&reference.history) {
        same_epoch(a, b);
    }

    // Starting again without --resume refuses to overwrite the run.
    let err = train_run(&run, options(), &data).unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");

    let resumed = train(&run, None, TrainData::one(&data), true, &never, &mut |_| {}).unwrap();
    assert_eq!(resumed.history.len(), 4);
    for (a, b) in resumed.history.iter().zip(&reference.history) {
        same_epoch(a, b);
    }
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(metrics.as_array().unwrap().len(), 4);
    // Only the last checkpoint is kept.
    let ckpts = std::fs::read_dir(&run)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with("checkpoint-")
        })
        .count();
    assert_eq!(ckpts, 1);

    // The run's model loads; a file of another preset or a non-model file is refused.
    let device = iternet_net::cpu_device();
    let model = IterNet::load(&run.join("model.bpk"), &device).unwrap();
    assert_eq!(model.config.preset, Preset::Tiny);
    let err = IterNet::load_expecting(&run.join("model.bpk"), Preset::Small, &device).unwrap_err();
    assert!(err.to_string().contains("expected `small`"), "{err}");
    let junk = tmp.path().join("junk.bpk");
    std::fs::write(&junk, b"not a model at all").unwrap();
    let err = IterNet::load(&junk, &device).unwrap_err().to_string();
    assert!(err.contains("junk.bpk"), "{err}");
    let err = IterNet::load(&tmp.path().join("absent.bpk"), &device)
        .unwrap_err()
        .to_string();
    assert!(err.contains("absent.bpk"), "{err}");
}

#[test]
fn an_empty_split_is_an_error_naming_the_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    let mut o = options();
    o.val_split = "nosuchsplit".into();
    let err = train_run(&tmp.path().join("run"), o, &data)
        .unwrap_err()
        .to_string();
    assert!(err.contains("data"), "{err}");
}

#[test]
fn init_starts_from_given_weights_and_refuses_another_preset() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    let mut o = options();
    o.stages = vec![Stage::DepthRgb];
    o.epochs = Some(1);
    let first = train_run(&tmp.path().join("a"), o.clone(), &data).unwrap();
    // Continuing from run a's weights is not the same as starting from the seed again.
    let mut from_a = o.clone();
    from_a.init = Some(tmp.path().join("a").join("model.bpk"));
    let second = train_run(&tmp.path().join("b"), from_a, &data).unwrap();
    assert_ne!(first.history[0].train_loss, second.history[0].train_loss);
    // A `small` model cannot seed a `tiny` run.
    let small = tmp.path().join("small.bpk");
    IterNet::new(&Preset::Small.config(), &iternet_net::cpu_device())
        .save(&small)
        .unwrap();
    let mut wrong = o;
    wrong.init = Some(small);
    let err = train_run(&tmp.path().join("c"), wrong, &data)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("small.bpk") && err.contains("expected `tiny`"),
        "{err}"
    );
}

/// A `small` model seeds a `medium` run by widening it (`IterNet::load_initial`): at a zero
/// learning rate the two runs see the same batches with the same function, so the `medium`
/// run's training loss and validation equal those of the `small` run from the same file — they
/// would not if the run started from a random `medium` model.
#[test]
fn a_small_model_seeds_a_medium_run_with_the_same_function() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    let small = tmp.path().join("small.bpk");
    IterNet::new_seeded(&Preset::Small.config(), &iternet_net::cpu_device(), 3)
        .save(&small)
        .unwrap();
    let run = |preset: Preset, name: &str, init: bool| {
        let mut o = TrainOptions::new(preset);
        o.stages = vec![Stage::DepthRgb];
        o.epochs = Some(1);
        o.batch = 2;
        o.seed = 9;
        o.lr = 0.0;
        o.init = init.then(|| small.clone());
        let state = train_run(&tmp.path().join(name), o, &data).unwrap();
        state.history[0].clone()
    };
    let narrow = run(Preset::Small, "small", true);
    let wide = run(Preset::Medium, "medium", true);
    let random = run(Preset::Medium, "random", false);
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-4 * a.abs().max(1.0);
    assert!(
        close(narrow.train_loss, wide.train_loss),
        "{} vs {}",
        narrow.train_loss,
        wide.train_loss
    );
    assert!(!close(narrow.train_loss, random.train_loss));
    for key in ["depth_rel", "depth_rms"] {
        assert!(
            close(narrow.val[key], wide.val[key]),
            "{key}: {:?} vs {:?}",
            narrow.val,
            wide.val
        );
    }
    let model = IterNet::load(
        &tmp.path().join("medium").join("model.bpk"),
        &iternet_net::cpu_device(),
    )
    .unwrap();
    assert_eq!(model.config.preset, Preset::Medium);
}

/// `predicted_hha_iterations` makes seg-ft's predicted HHA come from the depth after that many
/// rounds of the alternating inference instead of DepthNet's first depth: another input,
/// another loss, reproducibly.
#[test]
fn seg_ft_can_train_on_the_hha_of_later_iterations() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    let run = |name: &str, iterations: usize| {
        first_epoch_loss(tmp.path(), &data, name, Stage::SegFt, |o| {
            o.predicted_hha_iterations = iterations
        })
    };
    let first = run("first", 0);
    let later = run("later", 2);
    let later_again = run("later-again", 2);
    assert!(first.is_finite() && later.is_finite());
    assert!(
        (first - later).abs() > 1e-6 * first.abs(),
        "seg-ft saw the same HHA: loss {first} both ways"
    );
    assert!(
        (later - later_again).abs() <= 1e-6 * (1.0 + later.abs()),
        "not reproducible: {later} vs {later_again}"
    );
}
