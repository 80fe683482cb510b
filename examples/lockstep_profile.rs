//! Runs the paper's 25 s scenario in lockstep `n` times (default 1), keeping every row, as
//! `bench --only compute` times it, and prints the summary and the wall time per run: a fixed
//! workload for a profiler (`valgrind --tool=callgrind target/release/examples/lockstep_profile`).
//! With `plain` as the second argument it also runs [`twip_lockstep::sim::run_plain`] once and
//! prints each column's largest deviation from it, relative to the column's largest magnitude.

use std::time::Instant;

fn main() {
    let runs: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(1);
    let compare = std::env::args().nth(2).is_some_and(|a| a == "plain");
    let scenario = twip_config::Scenario::paper();
    let mut times = Vec::with_capacity(runs);
    let mut first = None;
    for _ in 0..runs.max(1) {
        let started = Instant::now();
        match twip_lockstep::sim::run(&scenario) {
            Ok(run) => {
                times.push(started.elapsed().as_secs_f64() * 1e3);
                if first.is_none() {
                    let s = &run.summary;
                    let last = run.rows.last().map(|r| r.state).unwrap_or_default();
                    println!(
                        "J {:e} x_final {:e} phi_max {:e} state {last:?}",
                        s.cost_j, s.x_final_m, s.phi_max_rad
                    );
                    first = Some(run);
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
    if let (true, Some(fast)) = (compare, first) {
        let plain = match twip_lockstep::sim::run_plain(&scenario) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(1);
            }
        };
        for (column, name) in twip_lockstep::sim::CSV_COLUMNS.iter().enumerate() {
            let scale = plain.rows.iter().map(|r| r.values()[column].abs()).fold(0.0, f64::max);
            let worst = fast
                .rows
                .iter()
                .zip(&plain.rows)
                .map(|(a, b)| (a.values()[column] - b.values()[column]).abs())
                .fold(0.0, f64::max);
            println!(
                "{name}: max |fast − plain| / max |plain| = {:.2e}",
                worst / scale.max(f64::MIN_POSITIVE)
            );
        }
    }
}
