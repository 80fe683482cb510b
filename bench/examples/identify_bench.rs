//! The `identify` group of `twip-rig bench` alone, without the CLI:
//! `cargo run --release -p twip-bench --example identify_bench [-- --quick]`.

fn main() -> anyhow::Result<()> {
    let quick = std::env::args().any(|a| a == "--quick");
    for s in twip_bench::identify::run(&twip_config::Scenario::paper(), quick)? {
        println!(
            "{:<32} n = {}  p50 {:9.3} ms  min {:9.3} ms  max {:9.3} ms  ratio p50 {:.2}  ({})",
            s.name,
            s.count,
            s.p50_ns * 1e-6,
            s.min_ns * 1e-6,
            s.max_ns * 1e-6,
            s.ratio_p50,
            s.conditions
        );
    }
    Ok(())
}
