//! Camera-aware metric depth with the bundled model (issue #11, `iternet_net::camera`): the
//! same scene through another focal length should give the same metric depth.
//!
//! A centred crop of a photo is what a longer lens at the same place sees. A network that
//! judges distance by apparent size sees everything larger on the crop — closer, in its
//! canonical camera — and the focal ratio `f / f_c` (larger by the zoom) undoes that. Resizing a
//! photo changes nothing, because the network input is resized anyway (asserted to 2 %).
//!
//! Measured with the bundled model on Redwood frame 4 and a 1.25× crop: the rescaled depth of
//! the crop is 1.19× the full view's over the same pixels — the small network barely uses
//! apparent size (its canonical depth for the crop is 0.95× the full view's where 0.8× would
//! be right), so the rescaling over-corrects for it. The test pins that state: within 25 %
//! (the rescaling applied twice, or the factor inverted, gives 1.48× or 0.76× and fails), and
//! the measured ratio is printed; the mechanism itself is tested exactly on the tiny model
//! (`iternet-net`, `inference_scales_depth_by_the_focal_ratio`).

use iternet_core::io::read_photo;
use iternet_core::reference::shared_data_dir;
use iternet_core::{DepthMap, Intrinsics};
use iternet_net::InferenceOptions;
use iternet_net::data::crop_intrinsics;
use iternet_recon::{ModelChoice, load_model};

/// Median predicted depth over the window `[x0, y0, w, h]` of `depth` (its own pixels).
fn window_median(depth: &DepthMap, window: [usize; 4]) -> f32 {
    let [x0, y0, w, h] = window;
    let v: Vec<f64> = (y0..y0 + h)
        .flat_map(|y| (x0..x0 + w).map(move |x| (x, y)))
        .map(|(x, y)| *depth.get(x, y) as f64)
        .collect();
    iternet_geometry::median(&v).expect("a non-empty window") as f32
}

#[test]
fn a_zoomed_photo_gives_the_same_metric_depth() {
    let (model, _) = load_model(&ModelChoice::Bundled).unwrap();
    let photo = read_photo(
        &shared_data_dir()
            .unwrap()
            .join("rgbd-frames/redwood/color/00004.jpg"),
    )
    .unwrap()
    .rgb;
    let k = Intrinsics::primesense();
    let options = InferenceOptions::default();
    let last = |rgb: &iternet_core::RgbImage, k: &Intrinsics| {
        model.infer(rgb, k, options).unwrap().pop().unwrap().depth
    };
    let full = last(&photo, &k);

    // Resizing: the same metric depth (the network sees the same input).
    let half = last(&photo.resized(320, 240), &k.scaled_to(320, 240));
    let (m_full, m_half) = (
        window_median(&full, [0, 0, 640, 480]),
        window_median(&half, [0, 0, 320, 240]),
    );
    assert!(
        (m_half / m_full - 1.0).abs() < 0.02,
        "resized: {m_half} vs {m_full}"
    );

    // A centred 1.25× zoom: the 512×384 centre, with the intrinsics of that crop.
    // (At scale 1 `crop_resize` copies the window's pixels exactly.)
    let window = [64.0, 48.0, 512.0, 384.0];
    let crop = photo.crop_resize(window, 512, 384);
    let k_crop = crop_intrinsics(&k, window, 512, 384);
    let zoomed = last(&crop, &k_crop);
    let factor = model.metric_factor(&k_crop) / model.metric_factor(&k);
    assert!((factor - 1.25).abs() < 1e-4, "focal ratio {factor}");
    // The same scene pixels: the crop's centre half against the full view's.
    let m_zoom = window_median(&zoomed, [128, 96, 256, 192]);
    let m_same = window_median(&full, [192, 144, 256, 192]);
    let ratio = m_zoom / m_same;
    eprintln!("1.25× zoom: {m_zoom:.3} m vs {m_same:.3} m over the same pixels, ratio {ratio:.3}");
    assert!(
        (ratio - 1.0).abs() < 0.25,
        "zoomed {m_zoom} m vs full {m_same} m over the same pixels (ratio {ratio:.3})"
    );
}
