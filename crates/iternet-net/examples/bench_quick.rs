fn main() {
    let p = iternet_net::Preset::parse(&std::env::args().nth(1).unwrap_or("small".into())).unwrap();
    let r = iternet_net::bench::bench_preset(p, 8, 3);
    println!("{}", serde_json::to_string_pretty(&r).unwrap());
}
