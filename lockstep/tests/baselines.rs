//! The built-in baselines in lockstep on the shipped scenario (launch.toml: ω(t) at 200 Hz,
//! the back-and-forth target): each balances it without input delay, through the same
//! `Controller::step` as the paper's law.

use std::path::Path;
use twip_config::Scenario;
use twip_lockstep::sim::{self, SimSummary};

/// The shipped launch file with `sets` applied, run in lockstep.
fn run(sets: &[&str]) -> SimSummary {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch.toml");
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let scenario = match Scenario::load(&path, &sets) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    match sim::run_metrics(&scenario) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    }
}

/// Stands the 25 s, leaning less than `max_phi` and ending within 0.5 m of x̄(25 s) ≈ 0.
fn assert_balances(s: &SimSummary, max_phi: f64, what: &str) {
    assert!(!s.fell, "{what} fell at {:?}: {s:?}", s.fell_at_s);
    assert!((s.duration_s - 25.0).abs() < 1e-9, "{what}: {s:?}");
    assert!(s.phi_max_rad < max_phi, "{what}: max |φ| {}", s.phi_max_rad);
    assert!(s.x_final_m.abs() < 0.5, "{what}: final x {}", s.x_final_m);
    // It went after the target (which peaks at 13.3 m), not stood still.
    assert!(s.x_peak_m > 1.0, "{what}: travel {}", s.x_peak_m);
}

#[test]
fn lqr_balances_the_shipped_scenario_without_delay() {
    let s = run(&["controller.law=\"lqr\"", "plant.input_delay_s=0"]);
    assert_balances(&s, 0.2, "lqr");
    // No switching: far less chattering than the paper's sign law on the same run.
    let paper = run(&["plant.input_delay_s=0", "controller.design_delay_s=0"]);
    assert!(
        s.chatter_phi_dot_rad_s < 0.5 * paper.chatter_phi_dot_rad_s,
        "lqr {} vs paper {}",
        s.chatter_phi_dot_rad_s,
        paper.chatter_phi_dot_rad_s
    );
}

#[test]
fn the_default_pid_balances_the_shipped_scenario_with_and_without_delay() {
    let s = run(&["controller.law=\"pid\"", "plant.input_delay_s=0"]);
    assert_balances(&s, 0.2, "pid without delay");
    // Its lean is bounded by max_pitch_rad (0.15) plus the inner loop's overshoot.
    let delayed = run(&["controller.law=\"pid\""]);
    assert_balances(&delayed, 0.25, "pid with the shipped 10 ms delay");
    // The PID's output is its torque alone.
    let zero_gains = run(&[
        "controller.law=\"pid\"",
        "controller.pid.pitch_kp=0",
        "plant.input_delay_s=0",
    ]);
    assert!(zero_gains.fell, "no pitch feedback must fall: {zero_gains:?}");
}
