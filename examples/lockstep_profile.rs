//! Runs the paper's 25 s scenario in lockstep `n` times (default 1), keeping every row, as
//! `bench --only compute` times it, and prints the summary and the wall time per run: a fixed
//! workload for a profiler (`valgrind --tool=callgrind target/release/examples/lockstep_profile`).

use std::time::Instant;

fn main() {
    let runs: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(1);
    let scenario = twip_rig::config::Scenario::paper();
    let mut times = Vec::with_capacity(runs);
    for _ in 0..runs {
        let started = Instant::now();
        match twip_rig::sim::run(&scenario) {
            Ok(run) => {
                times.push(started.elapsed().as_secs_f64() * 1e3);
                if times.len() == 1 {
                    let s = &run.summary;
                    let last = run.rows.last().map(|r| r.state).unwrap_or_default();
                    println!(
                        "J {:e} x_final {:e} phi_max {:e} state {last:?}",
                        s.cost_j, s.x_final_m, s.phi_max_rad
                    );
                }
            }
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(1);
            }
        }
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{runs} runs: min {:.2} ms, p50 {:.2} ms",
        times[0],
        times[times.len() / 2]
    );
}
