//! The paper's Sect. 4 scenario in lockstep, against the numbers the paper prints.
//!
//! Golden values are the paper's (`../shared/reference/README.md`): |φ| < 0.13 rad, travel about
//! 3.2 m, back to the start. Everything else compares two runs of the rig with each other.

use std::path::Path;
use twip_config::Scenario;
use twip_lockstep::sim::{self, SimRun};

fn shipped() -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("launch.toml");
    match Scenario::load(&path, &[]) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    }
}

fn run_with(sets: &[&str]) -> SimRun {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let scenario = match shipped().with_overrides(&sets) {
        Ok(s) => s,
        Err(e) => panic!("{sets:?}: {e}"),
    };
    match sim::run(&scenario) {
        Ok(r) => r,
        Err(e) => panic!("{sets:?}: {e}"),
    }
}

#[test]
fn default_scenario_keeps_the_pendulum_up_travels_3_2_m_and_returns() {
    let run = run_with(&[]);
    let s = &run.summary;
    assert!(!s.fell);
    assert!(s.phi_max_rad < 0.13, "max |φ| = {}", s.phi_max_rad);
    assert!((3.1..=3.4).contains(&s.x_peak_m), "travel {} m", s.x_peak_m);
    assert!(s.x_final_m.abs() < 0.05, "final x {} m", s.x_final_m);
    assert_eq!(s.steps, 25_000);
    assert_eq!(s.plant_steps, 250_000);
    assert_eq!(s.saturated_steps, 0);
}

#[test]
fn linear_plant_reproduces_the_same_motion() {
    let s = run_with(&["plant.mode=linear"]).summary;
    assert!(
        s.phi_max_rad < 0.13 && (3.1..=3.4).contains(&s.x_peak_m) && s.x_final_m.abs() < 0.05,
        "{s:?}"
    );
}

#[test]
fn ismc_rejects_a_torque_bias_clearly_better_than_optimal_tracking() {
    let ismc = run_with(&["plant.disturbance.torque_bias_nm=3"]).summary;
    let lqr = run_with(&["plant.disturbance.torque_bias_nm=3", "controller.switching=false"]).summary;
    assert!(!ismc.fell && !lqr.fell);
    // Back at the start at the end: ISMC within a quarter of optimal tracking's miss, and the
    // peak travel of ISMC stays near the nominal 3.2 m while optimal tracking falls short.
    assert!(
        ismc.x_final_m.abs() < 0.25 * lqr.x_final_m.abs(),
        "ISMC {} m vs LQR {} m",
        ismc.x_final_m,
        lqr.x_final_m
    );
    assert!(lqr.x_final_m.abs() > 0.5, "the bias must matter: {}", lqr.x_final_m);
    assert!((ismc.x_peak_m - 3.2).abs() < (lqr.x_peak_m - 3.2).abs());
}

#[test]
fn a_large_push_without_switching_is_reported_as_a_fall() {
    let run = run_with(&[
        "plant.disturbance.push_nm=500",
        "plant.disturbance.push_at_s=5",
        "plant.disturbance.push_for_s=0.2",
        "controller.switching=false",
    ]);
    let s = &run.summary;
    assert!(s.fell);
    let at = s.fell_at_s.unwrap_or(f64::NAN);
    assert!((5.0..6.0).contains(&at), "fell at {at}");
    assert!(s.duration_s < 6.0, "the run stops at the fall");
}

#[test]
fn lockstep_runs_are_bit_for_bit_deterministic() {
    let (a, b) = (run_with(&[]), run_with(&[]));
    assert_eq!(a.rows.len(), b.rows.len());
    let bits = |run: &SimRun| -> Vec<u64> { run.rows.iter().flat_map(|r| r.values()).map(f64::to_bits).collect() };
    assert!(bits(&a) == bits(&b), "two runs differ");
    assert_eq!(a.summary, b.summary);
}

#[test]
fn the_predictor_matters_under_delay() {
    // Without the predictor the delayed feedback chatters far more (the reason for Theorem 1).
    let with = run_with(&[]).summary;
    let without = run_with(&["controller.predictor=false"]).summary;
    assert!(
        without.chatter_phi_dot_rad_s > 3.0 * with.chatter_phi_dot_rad_s,
        "{without:?} vs {with:?}"
    );
}

#[test]
fn omega_frequency_and_nominal_case_change_little() {
    let base = run_with(&[]).summary;
    let slow = run_with(&["plant.disturbance.omega_hz=0.02"]).summary;
    let nominal = run_with(&["plant.disturbance.f=[0, 0, 0]"]).summary;
    for other in [&slow, &nominal] {
        assert!(
            (other.cost_j - base.cost_j).abs() / base.cost_j < 0.02,
            "{} vs {}",
            other.cost_j,
            base.cost_j
        );
        assert!((other.phi_max_rad - base.phi_max_rad).abs() < 0.005);
    }
}
