//! HHA encoding of one 640×480 NYU frame (`../shared/data/hha-nyu`) on one core.
//! Issue target: ≤ 50 ms. Run: `cargo bench -p iternet-geometry --bench hha`.

use criterion::{Criterion, criterion_group, criterion_main};
use iternet_core::Intrinsics;
use iternet_core::io::{DepthEncoding, read_depth, read_u16};
use iternet_geometry::hha::{HhaConfig, encode};

fn bench_hha(c: &mut Criterion) {
    let dir = iternet_core::reference::shared_data_dir()
        .expect("reference data")
        .join("hha-nyu");
    let depth = read_depth(
        &dir.join("depth.png"),
        DepthEncoding::Scaled {
            units_per_metre: 10000.0,
        },
    )
    .expect("hha-nyu/depth.png");
    let raw = read_u16(&dir.join("raw_depth.png")).expect("hha-nyu/raw_depth.png");
    let missing: Vec<bool> = raw.data.iter().map(|&v| v == 0).collect();
    let k = Intrinsics::nyu_v2();
    let config = HhaConfig::default();
    // The encoder is single-threaded: this measures one core.
    c.bench_function("hha_640x480_one_core", |b| {
        b.iter(|| encode(&depth, &missing, &k, &config).unwrap())
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench_hha
}
criterion_main!(benches);
