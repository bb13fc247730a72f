fn main() {
    let batch: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(1 << 16);
    let r =
        ngp_core::bench::bench_nerf_field(batch, std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(3.0));
    println!("{r:?}");
}
