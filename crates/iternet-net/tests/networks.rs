//! Block-level tests of the IterNet networks (tiny preset): shapes, the CRF's identity and
//! smoothing, unpooling, gradients reaching every parameter, and over-fitting a few images.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{GradientsParams, SgdConfig, momentum::MomentumConfig};
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use iternet_net::blocks::{pool_with_indices, unpool};
use iternet_net::crf::{CrfBlock, CrfGuidance, CrfWindow, GuidanceKind};
use iternet_net::preset::NUM_LABELS;
use iternet_net::train::{masked_l1, seg_loss};
use iternet_net::{IterNet, Preset, with_generator};

fn device() -> Device {
    iternet_net::cpu_device()
}

fn values(t: Tensor<4>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_into_vec().unwrap()
}

#[test]
fn every_block_has_the_documented_shapes() {
    let dev = device();
    let config = Preset::Tiny.config();
    let model = IterNet::new(&config, &dev);
    let [h, w] = config.depth_size;
    let rgb =
        with_generator(|| Tensor::<4>::random([2, 3, h, w], Distribution::Normal(0.0, 1.0), &dev));
    let colour = with_generator(|| {
        Tensor::<4>::random([2, 3, h, w], Distribution::Uniform(0.0, 255.0), &dev)
    });
    let labels = with_generator(|| {
        Tensor::<3, Int>::random([2, h, w], Distribution::Uniform(0.0, 41.0), &dev)
    });
    let out = model.depth.forward(rgb.clone(), colour.clone(), None);
    assert_eq!(out.sides.len(), 5);
    for s in &out.sides {
        assert_eq!(s.dims(), [2, 1, h, w]);
    }
    assert_eq!(out.cascade.dims(), [2, 1, h, w]);
    assert!(out.semantic.is_none());
    let with = model.depth.forward(rgb.clone(), colour, Some(labels));
    assert_eq!(with.semantic.unwrap().dims(), [2, 1, h, w]);
    assert_eq!(with.depth.dims(), [2, 1, h, w]);
    let scores = model.seg.forward(rgb.clone(), rgb);
    assert_eq!(scores.dims(), [2, NUM_LABELS, h, w]);
    for p in [Preset::Small, Preset::Paper] {
        let c = p.config();
        assert_eq!(c.depth_size[0] % 32, 0, "{p:?} depth input divisible by 2⁵");
        assert_eq!(c.depth_size[1] % 32, 0);
        assert_eq!(c.seg_size[0] % 8, 0, "{p:?} seg input at output stride 8");
    }
}

#[test]
fn unpooling_puts_each_maximum_back_where_it_was() {
    let dev = device();
    let v: Vec<f32> = (0..16).map(|i| ((i * 7) % 16) as f32).collect();
    let x = Tensor::<4>::from_data(TensorData::new(v.clone(), [1, 1, 4, 4]), &dev);
    let (pooled, idx) = pool_with_indices(x);
    let back = values(unpool(pooled, idx, [4, 4]));
    for by in 0..2 {
        for bx in 0..2 {
            let cells: Vec<usize> = (0..4)
                .map(|k| (by * 2 + k / 2) * 4 + bx * 2 + k % 2)
                .collect();
            let max = cells.iter().map(|&i| v[i]).fold(f32::MIN, f32::max);
            for &i in &cells {
                let expect = if v[i] == max { max } else { 0.0 };
                assert_eq!(back[i], expect, "cell {i}");
            }
        }
    }
}

fn flat_guidance(h: usize, w: usize, dev: &Device) -> CrfGuidance {
    CrfGuidance::new(
        Tensor::<4>::full([1, 3, h, w], 100.0, dev),
        GuidanceKind::Colour { theta_beta: 10.0 },
        CrfWindow {
            window: 5,
            dilation: 2,
            theta_alpha: 4.0,
            theta_gamma: 1.0,
        },
    )
}

#[test]
fn crf_with_zero_weights_returns_the_observation() {
    let dev = device();
    let (h, w) = (16, 20);
    let init =
        with_generator(|| Tensor::<4>::random([1, 1, h, w], Distribution::Uniform(1.0, 3.0), &dev));
    let obs =
        with_generator(|| Tensor::<4>::random([1, 1, h, w], Distribution::Uniform(1.0, 3.0), &dev));
    let crf = CrfBlock::with_weights(6, 0.0, 0.0, &dev);
    let out = crf.forward(init, obs.clone(), &flat_guidance(h, w, &dev));
    assert_eq!(values(out), values(obs));
}

#[test]
fn crf_smooths_a_noisy_ramp_and_stops_at_guidance_edges() {
    let dev = device();
    let (h, w) = (24, 32);
    let mut rng = iternet_geometry::SplitMix64::new(3);
    let ramp: Vec<f32> = (0..h * w).map(|i| 1.0 + (i % w) as f32 * 0.05).collect();
    let noisy: Vec<f32> = ramp
        .iter()
        .map(|r| r + (rng.unit() as f32 - 0.5) * 0.4)
        .collect();
    let t = Tensor::<4>::from_data(TensorData::new(noisy.clone(), [1, 1, h, w]), &dev);
    let out = values(CrfBlock::new(6, &dev).forward(t.clone(), t, &flat_guidance(h, w, &dev)));
    let rmse = |a: &[f32]| {
        let inner: Vec<f32> = (0..h * w)
            .filter(|i| (3..w - 3).contains(&(i % w)) && (3..h - 3).contains(&(i / w)))
            .map(|i| a[i] - ramp[i])
            .collect();
        (inner.iter().map(|e| e * e).sum::<f32>() / inner.len() as f32).sqrt()
    };
    let (before, after) = (rmse(&noisy), rmse(&out));
    assert!(after < 0.5 * before, "noise rmse {before} → {after}");

    // A step edge in the guidance keeps the bilateral term from averaging across it.
    let step: Vec<f32> = (0..h * w)
        .map(|i| if i % w < w / 2 { 1.0 } else { 3.0 })
        .collect();
    let guide: Vec<f32> = (0..3 * h * w)
        .map(|i| {
            if (i % (h * w)) % w < w / 2 {
                20.0
            } else {
                220.0
            }
        })
        .collect();
    let g = CrfGuidance::new(
        Tensor::<4>::from_data(TensorData::new(guide, [1, 3, h, w]), &dev),
        GuidanceKind::Colour { theta_beta: 10.0 },
        CrfWindow {
            window: 5,
            dilation: 2,
            theta_alpha: 4.0,
            theta_gamma: 1.0,
        },
    );
    let st = Tensor::<4>::from_data(TensorData::new(step.clone(), [1, 1, h, w]), &dev);
    let edge_aware =
        values(CrfBlock::with_weights(6, 0.0, 5.0, &dev).forward(st.clone(), st.clone(), &g));
    let blind = values(CrfBlock::with_weights(6, 0.0, 5.0, &dev).forward(
        st.clone(),
        st,
        &flat_guidance(h, w, &dev),
    ));
    let at_edge = (h / 2) * w + w / 2 - 1;
    assert!(
        (edge_aware[at_edge] - 1.0).abs() < 1e-3,
        "edge-aware {}",
        edge_aware[at_edge]
    );
    assert!(
        (blind[at_edge] - 1.0).abs() > 0.1,
        "unguided filter blurs the step: {}",
        blind[at_edge]
    );
}

struct GradCheck<'a> {
    grads: &'a burn::tensor::Gradients,
    missing: Vec<String>,
    total: usize,
}

impl ModuleVisitor for GradCheck<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        // Batch-norm running statistics are visited too; they are state, not trainable.
        if !param.val().is_require_grad() {
            return;
        }
        self.total += 1;
        let g = param.val().grad(self.grads);
        let ok = g.is_some_and(|g| g.abs().sum().into_scalar::<f32>() > 0.0);
        if !ok {
            let what = match param.val().grad(self.grads) {
                None => "none".to_string(),
                Some(g) => format!("zero (|g| = {})", g.abs().sum().into_scalar::<f32>()),
            };
            self.missing
                .push(format!("{:?}: {what}", param.val().dims()));
        }
    }
}

#[test]
fn gradients_reach_every_parameter() {
    let dev = device().autodiff();
    let config = Preset::Tiny.config();
    let model = IterNet::new_seeded(&config, &dev, 5);
    let [h, w] = config.depth_size;
    let rgb =
        with_generator(|| Tensor::<4>::random([2, 3, h, w], Distribution::Normal(0.0, 1.0), &dev));
    let colour = with_generator(|| {
        Tensor::<4>::random([2, 3, h, w], Distribution::Uniform(0.0, 255.0), &dev)
    });
    let hha =
        with_generator(|| Tensor::<4>::random([2, 3, h, w], Distribution::Normal(0.0, 1.0), &dev));
    let labels = with_generator(|| {
        Tensor::<3, Int>::random([2, h, w], Distribution::Uniform(1.0, 41.0), &dev)
    });
    let gt =
        with_generator(|| Tensor::<4>::random([2, 1, h, w], Distribution::Uniform(1.0, 5.0), &dev));
    let mask = Tensor::<4>::ones([2, 1, h, w], &dev);
    let out = model
        .depth
        .forward(rgb.clone(), colour, Some(labels.clone()));
    let mut loss = masked_l1(out.depth, gt.clone(), mask.clone());
    for s in out.sides {
        loss = loss + masked_l1(s, gt.clone(), mask.clone());
    }
    loss = loss + seg_loss(model.seg.forward(rgb, hha), labels);
    let grads = loss.backward();
    let mut check = GradCheck {
        grads: &grads,
        missing: Vec::new(),
        total: 0,
    };
    model.visit(&mut check);
    assert!(check.total > 50, "visited {} parameters", check.total);
    assert!(
        check.missing.is_empty(),
        "no gradient for {:?}",
        check.missing
    );
}

#[test]
fn tiny_model_overfits_a_handful_of_images() {
    let dev = device().autodiff();
    let config = Preset::Tiny.config();
    let mut model = IterNet::new_seeded(&config, &dev, 11);
    let [h, w] = config.depth_size;
    // Four smooth "rooms": depth varies with position and the colour follows the depth.
    let mut rgb = Vec::new();
    let mut depth = Vec::new();
    for k in 0..4 {
        let d: Vec<f32> = (0..h * w)
            .map(|i| 1.5 + k as f32 * 0.5 + ((i % w) as f32 / w as f32) * (1.0 + k as f32 * 0.3))
            .collect();
        for c in 0..3 {
            rgb.extend(d.iter().map(|v| (v - 2.5) * (1.0 + c as f32 * 0.2)));
        }
        depth.extend(d);
    }
    let rgb = Tensor::<4>::from_data(TensorData::new(rgb, [4, 3, h, w]), &dev);
    let colour = rgb.clone().mul_scalar(40.0).add_scalar(128.0);
    let gt = Tensor::<4>::from_data(TensorData::new(depth, [4, 1, h, w]), &dev);
    let mask = Tensor::<4>::ones([4, 1, h, w], &dev);
    let mut optim = SgdConfig::new()
        .with_momentum(Some(MomentumConfig {
            momentum: 0.9,
            dampening: 0.0,
            nesterov: false,
        }))
        .init();
    let mut first = None;
    let mut last = f32::MAX;
    for _ in 0..150 {
        let out = model.depth.forward(rgb.clone(), colour.clone(), None);
        let mut loss = masked_l1(out.cascade, gt.clone(), mask.clone());
        for s in out.sides {
            loss = loss + masked_l1(s, gt.clone(), mask.clone()).div_scalar(5.0);
        }
        last = loss.clone().into_scalar::<f32>();
        first.get_or_insert(last);
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(0.02, model, grads);
    }
    let first = first.unwrap();
    assert!(
        last * 10.0 <= first,
        "loss {first} → {last}: less than a 10× drop"
    );
}

#[test]
fn matrix_bilinear_resize_equals_burns_interpolate() {
    let dev = device();
    for (from, to) in [
        ([12, 16], [96, 128]),
        ([3, 4], [32, 32]),
        ([7, 5], [7, 9]),
        ([20, 30], [10, 13]),
    ] {
        let x = with_generator(|| {
            Tensor::<4>::random(
                [2, 3, from[0], from[1]],
                Distribution::Normal(0.0, 1.0),
                &dev,
            )
        });
        let a = values(iternet_net::blocks::resize_bilinear(x.clone(), to));
        let b = values(iternet_net::blocks::resize_bilinear_reference(x, to));
        let worst = a
            .iter()
            .zip(&b)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "{from:?} → {to:?}: max difference {worst}");
    }
}

/// A 64×48 test photo: red and green ramps across and down, `blue(i)` for pixel `i`; and the
/// intrinsics of a 60° horizontal field of view.
fn ramp_photo(blue: impl Fn(usize) -> u8) -> (iternet_core::RgbImage, iternet_core::Intrinsics) {
    let (w, h) = (64usize, 48usize);
    let rgb = iternet_core::RgbImage::from_vec(
        w,
        h,
        (0..w * h)
            .map(|i| [(i % w * 4) as u8, (i / w * 5) as u8, blue(i)])
            .collect(),
    )
    .unwrap();
    (
        rgb,
        iternet_core::Intrinsics::from_horizontal_fov(w, h, 60f64.to_radians()),
    )
}

/// The canonical camera (`iternet_net::camera`): the same pixels declared with a 1.5× longer
/// focal length come out 1.5× deeper (iteration 0, before labels and HHA enter), and a resized
/// photo with its scaled intrinsics gives the same depth.
#[test]
fn inference_scales_depth_by_the_focal_ratio() {
    let dev = device();
    let model = IterNet::new_seeded(&Preset::Tiny.config(), &dev, 3);
    let (rgb, k) = ramp_photo(|_| 90);
    let long = iternet_core::Intrinsics {
        fx: k.fx * 1.5,
        fy: k.fy * 1.5,
        ..k
    };
    let options = iternet_net::InferenceOptions {
        iterations: 0,
        ..Default::default()
    };
    let at = |k: &iternet_core::Intrinsics| model.infer(&rgb, k, options).unwrap().remove(0).depth;
    let (base, longer) = (at(&k), at(&long));
    for (a, b) in base.data.iter().zip(&longer.data) {
        assert!((b / a - 1.5).abs() < 1e-4, "{a} → {b}");
    }
    assert!((model.metric_factor(&k) - 1.0).abs() < 1e-6);
}

/// Test-time mirror averaging: with it, the mirrored photo gives exactly the mirrored depth and
/// labels (the network alone does not: a seeded net is not mirror-symmetric).
#[test]
fn mirror_averaging_makes_inference_mirror_symmetric() {
    let dev = device();
    let model = IterNet::new_seeded(&Preset::Tiny.config(), &dev, 5);
    let (rgb, k) = ramp_photo(|i| ((i * 7) % 251) as u8);
    let mirror = rgb.flipped_horizontal();
    // Zero HHA (F-D) keeps SegNet's input an exact mirror, so its labels must mirror too.
    let run = |photo: &iternet_core::RgbImage, mirror_average: bool| {
        let options = iternet_net::InferenceOptions {
            iterations: 1,
            depth_for_seg: false,
            mirror_average,
            ..Default::default()
        };
        model.infer(photo, &k, options).unwrap()
    };
    let largest_gap = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs() / x.abs().max(1e-6))
            .fold(0f32, f32::max)
    };
    for mirror_average in [false, true] {
        let (plain, flipped) = (run(&rgb, mirror_average), run(&mirror, mirror_average));
        for it in 0..=1 {
            let back = flipped[it].depth.flipped_horizontal();
            let gap = largest_gap(&plain[it].depth.data, &back.data);
            if mirror_average {
                assert!(
                    gap < 1e-5,
                    "iteration {it}: mirrored depth differs by {gap}"
                );
            } else {
                assert!(
                    gap > 1e-4,
                    "the net alone is mirror-symmetric (gap {gap}): test is void"
                );
            }
        }
        if mirror_average {
            let a = plain[1].labels.as_ref().unwrap();
            let b = flipped[1].labels.as_ref().unwrap().flipped_horizontal();
            let same = a.data.iter().zip(&b.data).filter(|(x, y)| x == y).count();
            assert!(
                same as f64 >= 0.99 * a.data.len() as f64,
                "{same} of {} labels mirror",
                a.data.len()
            );
        }
    }
}

/// Test-time zoom averaging: outside the centre crop every iteration's depth is the whole
/// photo's, inside it the geometric mean of the whole photo's and the crop's own inference
/// (the crop keeps the focal length: its intrinsics are shifted, not scaled); labels stay the
/// whole photo's; a fraction outside 0.5–0.95 is refused.
#[test]
fn zoom_averaging_merges_the_centre_crop_in_log_space() {
    let dev = device();
    let model = IterNet::new_seeded(&Preset::Tiny.config(), &dev, 9);
    let (rgb, k) = ramp_photo(|i| ((i * 11) % 241) as u8);
    let plain = iternet_net::InferenceOptions {
        iterations: 1,
        ..Default::default()
    };
    let zoomed = iternet_net::InferenceOptions {
        zoom_average: Some(0.75),
        ..plain
    };
    let whole = model.infer(&rgb, &k, plain).unwrap();
    let merged = model.infer(&rgb, &k, zoomed).unwrap();
    let (w, h) = rgb.size();
    let (cw, ch) = (
        (w as f32 * 0.75).round() as usize,
        (h as f32 * 0.75).round() as usize,
    );
    let (x0, y0) = ((w - cw) / 2, (h - ch) / 2);
    let crop = rgb.crop_resize([x0 as f32, y0 as f32, cw as f32, ch as f32], cw, ch);
    let k_crop = iternet_core::Intrinsics {
        cx: k.cx - x0 as f64,
        cy: k.cy - y0 as f64,
        width: cw,
        height: ch,
        ..k
    };
    let cropped = model.infer(&crop, &k_crop, plain).unwrap();
    let mut inside_differs = false;
    for it in 0..=1 {
        for v in 0..h {
            for u in 0..w {
                let (a, m) = (*whole[it].depth.get(u, v), *merged[it].depth.get(u, v));
                let in_crop = (x0..x0 + cw).contains(&u) && (y0..y0 + ch).contains(&v);
                let expected = if in_crop {
                    (a * *cropped[it].depth.get(u - x0, v - y0)).sqrt()
                } else {
                    a
                };
                assert!(
                    (m - expected).abs() <= 1e-6 * expected.abs().max(1.0),
                    "iteration {it} ({u}, {v}): {m} vs {expected}"
                );
                inside_differs |= in_crop && (m - a).abs() > 1e-4 * a;
            }
        }
    }
    assert!(inside_differs, "the crop changed nothing: test is void");
    assert_eq!(
        merged[1].labels.as_ref().unwrap().data,
        whole[1].labels.as_ref().unwrap().data
    );
    for bad in [0.3, 1.0] {
        let options = iternet_net::InferenceOptions {
            zoom_average: Some(bad),
            ..plain
        };
        let err = model.infer(&rgb, &k, options).unwrap_err().to_string();
        assert!(err.contains("crop fraction"), "{bad}: {err}");
    }
}

/// The confidence gate of `SemanticRefinement::confidence_power`: γ = 0 is the trained
/// refinement; with γ > 0 each pixel moves from the cascade's depth (iteration 0) by pᵞ of the
/// refinement's change, so a higher γ keeps every pixel closer to the cascade, and an untrained
/// SegNet (p ≈ 1/40 for every class) leaves the depth at the cascade's under a large γ.
#[test]
fn the_confidence_gate_scales_the_refinement_by_label_probability() {
    let dev = device();
    let model = IterNet::new_seeded(&Preset::Tiny.config(), &dev, 7);
    let (rgb, k) = ramp_photo(|i| ((i * 3) % 199) as u8);
    let run = |power: f32| {
        let options = iternet_net::InferenceOptions {
            iterations: 1,
            refinement: iternet_net::SemanticRefinement {
                confidence_power: power,
                ..Default::default()
            },
            ..Default::default()
        };
        model.infer(&rgb, &k, options).unwrap()
    };
    let trained = run(0.0);
    let default = model
        .infer(
            &rgb,
            &k,
            iternet_net::InferenceOptions {
                iterations: 1,
                ..Default::default()
            },
        )
        .unwrap();
    assert_eq!(trained[1].depth.data, default[1].depth.data);
    let cascade = &trained[0].depth.data;
    let change = |its: &[iternet_net::Iteration]| -> Vec<f32> {
        its[1]
            .depth
            .data
            .iter()
            .zip(cascade)
            .map(|(d, c)| (d - c).abs())
            .collect()
    };
    let (full, half, none) = (change(&trained), change(&run(1.0)), change(&run(8.0)));
    let total = |v: &[f32]| v.iter().sum::<f32>();
    assert!(
        total(&full) > 1e-3,
        "the refinement changed nothing to gate"
    );
    assert!(
        total(&half) < 0.2 * total(&full),
        "γ = 1: {} vs {}",
        total(&half),
        total(&full)
    );
    assert!(total(&half) > 0.0);
    assert!(
        none.iter().zip(cascade).all(|(d, c)| *d <= 1e-4 * c),
        "γ = 8 left a pixel away from the cascade's depth"
    );
}

/// Every parameter of `model`, flattened in visiting order.
fn all_floats(model: &IterNet) -> Vec<f32> {
    struct Collect(Vec<f32>);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0
                .extend(iternet_net::tensors::to_floats(param.val()).0);
        }
    }
    let mut collect = Collect(Vec::new());
    model.visit(&mut collect);
    collect.0
}

/// A seeded model is a function of its seed alone while other threads build, blend and widen
/// models (burn draws lazy parameters from one process-wide generator; an unlocked draw on
/// another thread used to interleave with the seeded one — the CI failure of a resumed
/// training run that started from other weights than the uninterrupted one).
#[test]
fn a_seeded_model_is_the_same_while_other_threads_build_models() {
    let dev = device();
    let tiny = Preset::Tiny.config();
    let reference = all_floats(&IterNet::new_seeded(&tiny, &dev, 7));
    let stop = std::sync::atomic::AtomicBool::new(false);
    std::thread::scope(|scope| {
        scope.spawn(|| {
            let base = IterNet::new(&tiny, &dev);
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let other = IterNet::new(&tiny, &dev);
                let _ = base.interpolated(&other, 0.5).unwrap();
            }
        });
        for round in 0..40 {
            let again = all_floats(&IterNet::new_seeded(&tiny, &dev, 7));
            if again != reference {
                stop.store(true, std::sync::atomic::Ordering::Relaxed);
                panic!("round {round}: the seeded model differs from the one built alone");
            }
        }
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
    });
}

/// A model file keeps the semantic correction it was trained with (the file of a model
/// switched to the multiplicative one loads as multiplicative and infers the same depth); a
/// file of the paper's kind loads as additive.
#[test]
fn the_semantic_correction_round_trips_through_the_model_file() {
    use iternet_net::SemanticCorrection;
    let dev = device();
    let dir = tempfile::tempdir().unwrap();
    let tiny = Preset::Tiny.config();
    let additive = IterNet::new_seeded(&tiny, &dev, 11);
    let mut multiplicative = IterNet::new_seeded(&tiny, &dev, 11);
    multiplicative
        .depth
        .set_correction(SemanticCorrection::Multiplicative);
    // A non-zero head, so that the two kinds infer different depth.
    multiplicative.depth.semantic_head = additive.depth.semantic_head.clone();
    let (a_path, m_path) = (dir.path().join("a.bpk"), dir.path().join("m.bpk"));
    additive.save(&a_path).unwrap();
    multiplicative.save(&m_path).unwrap();
    let a = IterNet::load(&a_path, &dev).unwrap();
    let m = IterNet::load(&m_path, &dev).unwrap();
    assert_eq!(a.depth.correction, SemanticCorrection::Additive);
    assert_eq!(m.depth.correction, SemanticCorrection::Multiplicative);
    let (photo, k) = ramp_photo(|i| (i % 97) as u8);
    let depth = |model: &IterNet| {
        let it = model
            .infer(&photo, &k, iternet_net::InferenceOptions::default())
            .unwrap();
        it.last().unwrap().depth.data.clone()
    };
    assert_eq!(depth(&m), depth(&multiplicative));
    assert_ne!(depth(&m), depth(&a));
}
