//! Would test-time zoom averaging help the real frames? `cargo run --release -p
//! iternet-experiments --example zoom_average_probe -- MODEL.bpk [ZOOM]`: each real frame of
//! `../shared/data/rgbd-frames` is predicted whole (mirror averaging, K = 3) and as its centre
//! crop of ZOOM × its size (default 0.75; the crop keeps the focal length, so the canonical
//! camera sees it closer up); inside the crop the two depths are averaged in log space
//! (`InferenceOptions::zoom_average`). Prints both scores per frame, the crop's depth over the
//! whole photo's on the same pixels, and the target frames' mean median-scaled δ<1.25.
use std::path::Path;

use iternet_experiments::real::{TARGET_FRAMES, load_real_frames, score_real};
use iternet_net::{CentreCrop, InferenceOptions, IterNet};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let model = args.first().ok_or("usage: MODEL.bpk [ZOOM]")?;
    let zoom: f32 = args.get(1).map(|z| z.parse()).transpose()?.unwrap_or(0.75);
    let device = iternet_net::cpu_device();
    let net = IterNet::load(Path::new(model), &device)?;
    let root = iternet_core::reference::shared_data_dir()?.join("rgbd-frames");
    let options = InferenceOptions {
        mirror_average: true,
        ..Default::default()
    };
    let (mut whole_sum, mut both_sum) = (0.0, 0.0);
    for frame in load_real_frames(&root)? {
        let whole = net.infer(&frame.rgb, &frame.intrinsics, options)?;
        let whole = &whole.last().expect("K = 3").depth;
        let crop = CentreCrop::of(&frame.rgb, &frame.intrinsics, zoom);
        let zoomed = net.infer(&crop.rgb, &crop.intrinsics, options)?;
        let zoomed = &zoomed.last().expect("K = 3").depth;
        let averaged = InferenceOptions {
            zoom_average: Some(zoom),
            ..options
        };
        let both = net.infer(&frame.rgb, &frame.intrinsics, averaged)?;
        let both = &both.last().expect("K = 3").depth;
        let (s_whole, s_both) = (score_real(&frame, whole)?, score_real(&frame, both)?);
        println!(
            "{:14} whole δ {:.3} scale {:.2} | averaged δ {:.3} scale {:.2} | crop / whole depth median {:.3}",
            frame.name,
            s_whole.median_scaled.delta1,
            s_whole.scale_ratio,
            s_both.median_scaled.delta1,
            s_both.scale_ratio,
            crop.depth_ratio(whole, zoomed).unwrap_or(f64::NAN)
        );
        if TARGET_FRAMES.contains(&frame.name.as_str()) {
            whole_sum += s_whole.median_scaled.delta1 / 4.0;
            both_sum += s_both.median_scaled.delta1 / 4.0;
        }
    }
    println!(
        "target frames' mean median-scaled δ<1.25: whole {whole_sum:.3}, zoom-averaged {both_sum:.3}"
    );
    Ok(())
}
