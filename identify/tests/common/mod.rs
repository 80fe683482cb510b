//! Traces from the rig's own lockstep runs with a known plant mismatch.

#![allow(dead_code)]

use std::path::Path;
use twip_config::Scenario;
use twip_identify::Trace;

/// The shipped launch.toml.
pub const LAUNCH_TOML: &str = include_str!("../../../launch.toml");

/// The scenario the user has: the shipped launch.toml, `duration_s` long, with `extra` set.
pub fn nominal(duration_s: f64, extra: &[&str]) -> Scenario {
    let mut overrides = vec![format!("rig.duration_s={duration_s}")];
    overrides.extend(extra.iter().map(|s| s.to_string()));
    Scenario::from_toml(LAUNCH_TOML, Path::new("launch.toml"), &overrides).expect("the shipped launch.toml validates")
}

/// `nominal` with the true plant's `truth` overrides, run in lockstep: the recording.
pub fn recorded(nominal: &Scenario, truth: &[String]) -> Trace {
    let truth = nominal.with_overrides(truth).expect("the true plant validates");
    let run = twip_lockstep::sim::run(&truth).expect("the lockstep run");
    assert!(!run.summary.fell, "the true plant fell: {truth:?}");
    Trace::from_run(&run)
}

/// Gaussian noise of `std` per channel on every state sample (seeded).
pub fn add_noise(trace: &mut Trace, std: [f64; 4], seed: u64) {
    let mut rng = twip_plant::SplitMix64(seed);
    for s in &mut trace.states {
        for (x, sd) in s.state.iter_mut().zip(std) {
            *x += sd * rng.normal();
        }
    }
}

/// `key=value` strings.
pub fn sets(pairs: &[(&str, f64)]) -> Vec<String> {
    pairs.iter().map(|(k, v)| format!("{k}={v}")).collect()
}

/// |a/b − 1|.
pub fn rel(a: f64, b: f64) -> f64 {
    (a / b - 1.0).abs()
}
