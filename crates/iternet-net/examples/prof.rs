use burn::nn::BiLstmConfig;
use burn::tensor::{Distribution, Tensor};
use std::time::Instant;
fn time<F: FnMut()>(name: &str, mut f: F) {
    f();
    let t = Instant::now();
    for _ in 0..5 {
        f();
    }
    println!("{name}: {:.1} ms", t.elapsed().as_secs_f64() * 1e3 / 5.0);
}
fn main() {
    let dev = iternet_net::cpu_device().autodiff();
    let lstm = BiLstmConfig::new(64, 16, true).init(&dev);
    let x = Tensor::<3>::random([96, 16, 64], Distribution::Normal(0.0, 1.0), &dev);
    time("bilstm fwd+bwd [96,16,64]", || {
        let (o, _) = lstm.forward(x.clone(), None);
        let _ = o.sum().backward();
    });
    let conv = iternet_net::blocks::ConvBnRelu::new(16, 16, 3, 1, &dev);
    let y = Tensor::<4>::random([8, 16, 96, 128], Distribution::Normal(0.0, 1.0), &dev);
    time("convbnrelu 16->16 fwd+bwd [8,16,96,128]", || {
        let _ = conv.forward(y.clone()).sum().backward();
    });
    let c = iternet_net::Preset::Small.config();
    let seg = iternet_net::seg::SegNet::new(&c, &dev);
    let rgb = Tensor::<4>::random([8, 3, 96, 128], Distribution::Normal(0.0, 1.0), &dev);
    time("segnet fwd only", || {
        let _ = seg.forward(rgb.clone(), rgb.clone()).into_data();
    });
    time("segnet fwd+bwd", || {
        let _ = seg.forward(rgb.clone(), rgb.clone()).sum().backward();
    });
    let up =
        Tensor::<4>::random([8, 41, 12, 16], Distribution::Normal(0.0, 1.0), &dev).require_grad();
    time("interp 41ch 12x16->96x128 fwd+bwd", || {
        let _ = iternet_net::blocks::resize_bilinear(up.clone(), [96, 128])
            .sum()
            .backward();
    });
    let crf = iternet_net::crf::CrfBlock::new(4, &dev);
    let h =
        Tensor::<4>::random([8, 1, 96, 128], Distribution::Normal(0.0, 1.0), &dev).require_grad();
    let col = Tensor::<4>::random([8, 3, 96, 128], Distribution::Uniform(0.0, 255.0), &dev);
    let win = iternet_net::crf::CrfWindow {
        window: 5,
        dilation: 6,
        theta_alpha: 8.0,
        theta_gamma: 1.0,
    };
    time("guidance", || {
        let g = iternet_net::crf::CrfGuidance::new(
            col.clone(),
            iternet_net::crf::GuidanceKind::Colour { theta_beta: 10.0 },
            win,
        );
        let _ = g.size();
    });
    let g = iternet_net::crf::CrfGuidance::new(
        col.clone(),
        iternet_net::crf::GuidanceKind::Colour { theta_beta: 10.0 },
        win,
    );
    time("crf block (4 it) fwd+bwd", || {
        let _ = crf.forward(h.clone(), h.clone(), &g).sum().backward();
    });
    let dn = iternet_net::depth::DepthNet::new(&c, &dev);
    time("depth sides fwd+bwd", || {
        let s = dn.side_outputs(rgb.clone());
        let mut l = s[0].clone().sum();
        for x in &s[1..] {
            l = l + x.clone().sum();
        }
        let _ = l.backward();
    });
}
