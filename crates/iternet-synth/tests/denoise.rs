//! Denoiser acceptance: a denoised 16 spp view is closer to a 1024 spp render of the same view
//! than the raw 16 spp image by at least 2× (RMSE of the tone-mapped 8-bit images), and it
//! does not blur across object boundaries.

use iternet_core::Intrinsics;
use iternet_synth::cameras::{Baseline, choose_views};
use iternet_synth::denoise::{DenoiseSettings, auto_exposure, denoise, tonemap};
use iternet_synth::generate::scene_seed;
use iternet_synth::layout::generate;
use iternet_synth::render::{RenderScene, RenderSettings};

fn rmse(a: &[[u8; 3]], b: &[[u8; 3]], mask: &[bool]) -> f64 {
    let (mut s, mut n) = (0f64, 0usize);
    for i in 0..a.len() {
        if !mask[i] {
            continue;
        }
        for c in 0..3 {
            s += (a[i][c] as f64 - b[i][c] as f64).powi(2);
        }
        n += 3;
    }
    (s / n as f64).sqrt()
}

#[test]
fn denoised_16spp_is_twice_as_close_to_1024spp() {
    let (seed, room) = scene_seed(7, 2);
    let layout = generate(seed, room);
    let scene = RenderScene::new(&layout.geometry);
    let k = Intrinsics::from_horizontal_fov(96, 72, 60f64.to_radians());
    let views = choose_views(&layout, &scene, &k, 1, Baseline::Wide, seed);
    let pose = &views.poses[0];
    let noisy = scene.render(
        &k,
        pose,
        &RenderSettings {
            spp: 16,
            max_depth: 5,
            seed: 1,
        },
    );
    let reference = scene.render(
        &k,
        pose,
        &RenderSettings {
            spp: 1024,
            max_depth: 5,
            seed: 2,
        },
    );
    let exposure = auto_exposure(&reference.radiance);
    let ref8 = tonemap(&reference.radiance, exposure);
    let raw8 = tonemap(&noisy.radiance, exposure);
    let den8 = tonemap(&denoise(&noisy, &DenoiseSettings::default()), exposure);
    let all = vec![true; ref8.len()];
    let (e_raw, e_den) = (rmse(&raw8, &ref8, &all), rmse(&den8, &ref8, &all));
    eprintln!(
        "RMSE vs 1024 spp: raw 16 spp {e_raw:.2}, denoised {e_den:.2} (ratio {:.2})",
        e_raw / e_den
    );
    assert!(e_raw >= 2.0 * e_den, "raw {e_raw} vs denoised {e_den}");
    // Pixels on object boundaries (a 4-neighbour with another instance): still improved,
    // i.e. the filter does not smear one object into the next.
    let (w, h) = (k.width, k.height);
    let edge: Vec<bool> = (0..w * h)
        .map(|i| {
            let (u, v) = (i % w, i / w);
            let id = noisy.instance[i];
            [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)]
                .iter()
                .any(|(du, dv)| {
                    let (uu, vv) = (u as i64 + du, v as i64 + dv);
                    uu >= 0
                        && vv >= 0
                        && (uu as usize) < w
                        && (vv as usize) < h
                        && noisy.instance[vv as usize * w + uu as usize] != id
                })
        })
        .collect();
    let (r_edge, d_edge) = (rmse(&raw8, &ref8, &edge), rmse(&den8, &ref8, &edge));
    eprintln!(
        "on {} boundary pixels: raw {r_edge:.2}, denoised {d_edge:.2}",
        edge.iter().filter(|&&e| e).count()
    );
    assert!(
        d_edge < r_edge,
        "denoising blurred object boundaries: {d_edge} ≥ {r_edge}"
    );
    // Depth and labels come from the exact primary hit and are identical for any spp.
    assert_eq!(noisy.depth, reference.depth);
    assert_eq!(noisy.label, reference.label);
}
