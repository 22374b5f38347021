//! `cargo run --release -p iternet-net --example interpolate_models -- A.bpk B.bpk ALPHA OUT.bpk [SEED]`:
//! writes `(1 − ALPHA)·A + ALPHA·B`; a `small` A is first widened to B's preset with SEED (the
//! seed of the run that widened it).
use std::path::Path;

use iternet_net::IterNet;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [a, b, alpha, out] = &args[..4] else {
        return Err("usage: A.bpk B.bpk ALPHA OUT.bpk [SEED]".into());
    };
    let seed: u64 = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(0);
    let device = iternet_net::cpu_device();
    let b = IterNet::load(Path::new(b), &device)?;
    let a = IterNet::load_initial(Path::new(a), &b.config, seed, &device)?;
    a.interpolated(&b, alpha.parse()?)?.save(Path::new(out))?;
    Ok(())
}
