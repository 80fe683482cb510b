//! The time-varying input delay (`[plant.delay]`) through the whole lockstep simulation: a
//! seeded jitter repeats bit for bit, another seed or none gives another run.

use std::path::Path;
use twip_config::Scenario;
use twip_lockstep::sim::{self, SimRun};

fn run_with(sets: &[&str]) -> SimRun {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("launch.toml");
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let scenario = match Scenario::load(&path, &sets) {
        Ok(s) => s,
        Err(e) => panic!("{sets:?}: {e}"),
    };
    match sim::run(&scenario) {
        Ok(r) => r,
        Err(e) => panic!("{sets:?}: {e}"),
    }
}

fn bits(run: &SimRun) -> Vec<u64> {
    run.rows.iter().flat_map(|r| r.values()).map(f64::to_bits).collect()
}

#[test]
fn a_seeded_jitter_repeats_bit_for_bit_and_another_seed_does_not() {
    let jitter = [
        "plant.delay.jitter=exponential",
        "plant.delay.jitter_s=0.002",
        "plant.delay.seed=4",
    ];
    let (a, b) = (run_with(&jitter), run_with(&jitter));
    assert!(bits(&a) == bits(&b), "two runs with the same seed differ");
    assert_eq!(a.summary, b.summary);
    assert!(!a.summary.fell, "2 ms of jitter on a 10 ms delay should not topple it");
    let other = run_with(&[
        "plant.delay.jitter=exponential",
        "plant.delay.jitter_s=0.002",
        "plant.delay.seed=5",
    ]);
    assert!(bits(&a) != bits(&other), "another seed gave the same run");
    let constant = run_with(&[]);
    assert!(bits(&a) != bits(&constant), "the jitter changed nothing");
    // A jitter of zero width is the constant delay, bit for bit.
    let zero = run_with(&["plant.delay.jitter=normal", "plant.delay.jitter_s=0"]);
    assert!(bits(&zero) == bits(&constant), "zero jitter is not the constant delay");
}
