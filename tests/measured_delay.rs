//! `controller.delay = "measured"`: the estimate converges to the plant's delay (constant,
//! drifting, jittered) within stated bounds, in lockstep and on the real-time rig, and the
//! design's delay (the default) is the pre-feature lockstep bit for bit.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code

mod common;

use common::{TestRig, turn, wait_with_limit};
use std::time::Duration;
use twip_config::Scenario;
use twip_controller::{Controller, Design, Measurement};
use twip_lockstep::sim::{self, SimRow};
use twip_plant::Plant;
use twip_shared_types::{TimeNs, ns_to_seconds};

const MS: TimeNs = 1_000_000;

fn scenario(sets: &[&str]) -> Scenario {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Scenario::paper().with_overrides(&sets).unwrap()
}

/// Per control step: (t, delay bridged, delay of the design in use, designs swapped in).
fn trace(s: &Scenario) -> (sim::SimSummary, Vec<(f64, TimeNs, f64, u64)>) {
    let mut rows = Vec::new();
    let summary = sim::run_observed(s, |row: &SimRow, c: &Controller| {
        rows.push((row.t_s, c.delay_ns(), c.design().params.delay_s, c.designs_installed()));
    })
    .unwrap();
    (summary, rows)
}

/// A constant 20 ms under a 10 ms design: the first report (the command of t = 0, acting at
/// 20 ms, seen by the step after) gives 20 ms exactly, and the design follows once.
#[test]
fn lockstep_a_constant_delay_is_measured_exactly_and_the_design_follows() {
    let s = scenario(&[
        "rig.duration_s=3",
        "plant.input_delay_s=0.02",
        "controller.design_delay_s=0.01",
        "controller.delay=\"measured\"",
    ]);
    let (summary, rows) = trace(&s);
    assert!(!summary.fell);
    for &(t, bridged, design, installs) in &rows {
        if t < 0.0205 {
            // Before any command acted: the design's 10 ms, the design of 10 ms.
            assert_eq!((bridged, design, installs), (10 * MS, 0.01, 0), "t = {t}");
        } else if t > 0.0215 {
            assert_eq!((bridged, design, installs), (20 * MS, 0.02, 1), "t = {t}");
        }
    }
}

/// τ(t) = 10 ms + 0.001 · t over 25 s (to 35 ms). The window's median is the delay of the
/// command issued (N − 1)/2 periods before the newest one reported, which itself was issued
/// about τ + a period and a plant step before now: the estimate trails the delay of a command
/// issued now by at most r · (τ + (N + 3)/2 · P) (87 µs at the end), never leads it, and the
/// design stays within the tolerance of it.
#[test]
fn lockstep_a_drifting_delay_is_tracked_within_the_stated_lag() {
    let rate = 0.001;
    let s = scenario(&[
        "plant.input_delay_s=0.01",
        "plant.delay.drift_s_per_s=0.001",
        "controller.delay=\"measured\"",
    ]);
    let window = s.measured_delay.unwrap().window as f64;
    let period_s = ns_to_seconds(s.period_ns);
    let tolerance = s.measured_delay.unwrap().redesign_tolerance_s;
    let (summary, rows) = trace(&s);
    assert!(!summary.fell);
    let mut worst: f64 = 0.0;
    for &(t, bridged, design, _) in rows.iter().filter(|r| r.0 > 0.5) {
        let truth = 0.01 + rate * t;
        let estimate = ns_to_seconds(bridged);
        let bound = rate * (truth + (window + 3.0) / 2.0 * period_s) + 1e-9;
        assert!(
            estimate <= truth + 1e-9 && truth - estimate <= bound,
            "t = {t}: estimate {estimate} vs τ {truth} (lag bound {bound})"
        );
        assert!(
            (design - estimate).abs() <= tolerance + 1e-5,
            "t = {t}: design {design}"
        );
        worst = worst.max(truth - estimate);
    }
    // 25 ms of drift at a 1 ms tolerance: a re-design every millisecond of it.
    let installs = rows.last().unwrap().3;
    assert!((23..=26).contains(&installs), "{installs} designs swapped in");
    assert!(
        worst > 0.5 * rate * (window - 1.0) / 2.0 * period_s,
        "the lag is real: {worst}"
    );
}

/// Normal jitter σ = 0.2 ms around 20 ms (narrow enough against the 1 ms period that the
/// plant's order clamp practically never binds, so the achieved delays are the draws): after
/// the window fills, every estimate is within 4.5 standard errors of the median of N = 101,
/// 4.5 × 1.2533 σ/√N = 0.112 ms, of 20 ms.
#[test]
fn lockstep_a_jittered_delay_is_estimated_within_the_median_standard_error() {
    let sigma = 0.2e-3;
    let s = scenario(&[
        "rig.duration_s=10",
        "plant.input_delay_s=0.02",
        "plant.delay.jitter=\"normal\"",
        "plant.delay.jitter_s=0.0002",
        "plant.delay.seed=4",
        "controller.delay=\"measured\"",
    ]);
    let window = s.measured_delay.unwrap().window as f64;
    let bound = 4.5 * 1.2533 * sigma / window.sqrt();
    let (summary, rows) = trace(&s);
    assert!(!summary.fell);
    let settled = rows.iter().filter(|r| r.0 > 0.2);
    let worst = settled.map(|r| (ns_to_seconds(r.1) - 0.02).abs()).fold(0.0, f64::max);
    assert!(worst < bound, "worst |estimate − τ| {worst} s against {bound} s");
    assert!(worst > 0.0, "jitter reaches the estimate");
    // Designs: one for the jump from 10 ms; the estimate's wander stays inside the tolerance.
    assert_eq!(rows.last().unwrap().3, 1);
}

/// The default (`controller.delay = "design"`) is the lockstep loop without the feature: the
/// cores stepped exactly as before it existed (no reports fed, no re-design), bit for bit. Both
/// sides take the plain computation (library trig in every RK4 stage, X̄ by `eval`); the fast
/// path's agreement with it, to 1e-12, is `sim`'s own test.
#[test]
fn the_designs_delay_is_the_pre_feature_lockstep_bit_for_bit() {
    for sets in [
        &["rig.duration_s=5"][..],
        &["rig.duration_s=5", "plant.input_delay_s=0.02"],
        &[
            "rig.duration_s=5",
            "plant.delay.jitter=\"normal\"",
            "plant.delay.jitter_s=0.001",
            "plant.delay.seed=1",
            "controller.delay=\"design\"",
        ],
    ] {
        let s = scenario(sets);
        let got = sim::run_plain(&s).unwrap().summary;
        let (j, phi_max, x_final, u_max, phi_dot, x_dot) = without_the_feature(&s);
        assert_eq!(got.cost_j.to_bits(), j.to_bits(), "{sets:?}: J");
        assert_eq!(got.phi_max_rad.to_bits(), phi_max.to_bits(), "{sets:?}");
        assert_eq!(got.x_final_m.to_bits(), x_final.to_bits(), "{sets:?}");
        assert_eq!(got.u_max_abs_nm.to_bits(), u_max.to_bits(), "{sets:?}");
        let half = (sim::CHATTER_HALF_WINDOW_NS / s.period_ns) as usize;
        assert_eq!(
            got.chatter_phi_dot_rad_s,
            sim::chatter_index(&phi_dot, half),
            "{sets:?}"
        );
        assert_eq!(got.chatter_x_dot_m_s, sim::chatter_index(&x_dot, half), "{sets:?}");
    }
}

/// The lockstep of the paper's scenario written out with the bare cores: J (eq. 21), max |φ|,
/// final x, max |u|, and the φ̇ and ẋ series the chattering indices are taken over.
fn without_the_feature(s: &Scenario) -> (f64, f64, f64, f64, Vec<f64>, Vec<f64>) {
    let mut controller = Controller::new(Design::new(s.design).unwrap(), s.law, 0);
    let mut plant = Plant::new(s.plant, 0);
    let target = s.design.target.state();
    let (q, r) = (s.design.q_diag, s.design.r);
    let weighted = |x: &[f64; 4], t_ns: TimeNs| {
        let xbar = target.eval(ns_to_seconds(t_ns));
        (0..4).map(|i| q[i] * (x[i] - xbar[i]).powi(2)).sum::<f64>()
    };
    let h = ns_to_seconds(s.plant.step_ns);
    let (mut cost, mut last_weighted) = (0.0, weighted(&plant.state(), 0));
    let (mut phi_max, mut u_max): (f64, f64) = (0.0, 0.0);
    let (mut phi_dot, mut x_dot) = (Vec::new(), Vec::new());
    for k in 0..s.duration_ns / s.period_ns {
        let now = k * s.period_ns;
        let state = plant.state();
        let out = controller.step(&Measurement { sampled_ns: now, state }, now);
        plant.command(out.issued_ns, out.torque_nm);
        phi_max = phi_max.max(state[0].abs());
        u_max = u_max.max(out.torque_nm.abs());
        phi_dot.push(state[1]);
        x_dot.push(state[3]);
        for _ in 0..s.period_ns / s.plant.step_ns {
            let report = plant.advance_plain();
            let w = weighted(&plant.state(), plant.time_ns());
            cost += 0.5 * h * (0.5 * (last_weighted + w) + r * report.motor_torque_nm.powi(2));
            last_weighted = w;
        }
        assert!(plant.fall().is_none());
    }
    let end = plant.state();
    phi_max = phi_max.max(end[0].abs());
    phi_dot.push(end[1]);
    x_dot.push(end[3]);
    (cost, phi_max, end[2], u_max, phi_dot, x_dot)
}

/// The real-time rig: the plant reports when each command acted, the controller measures 20 ms
/// under its 10 ms design and its commands say so (`acts_at_ns − issued_ns` in `torque.csv` is
/// the delay bridged). The simulated plant applies a command exactly τ after its stamp (the RK4
/// step is split there), so the estimate is 20 ms to within the late commands a loaded machine
/// makes, which the median ignores: within 50 µs from 0.5 s on.
#[test]
fn rig_the_measured_delay_converges_to_the_plants() {
    let _turn = turn();
    let rig = TestRig::new("measured");
    let mut child = rig.spawn(&[
        "rig.duration_s=2",
        "plant.input_delay_s=0.02",
        "controller.design_delay_s=0.01",
        "controller.delay=\"measured\"",
    ]);
    let status = wait_with_limit(&mut child, Duration::from_secs(60));
    assert_eq!(status.code(), Some(0));
    assert_eq!(rig.summary()["fell"], false);
    let text = std::fs::read_to_string(rig.out().join("torque.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let column = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (t, issued, acts) = (column("t_s"), column("issued_ns"), column("acts_at_ns"));
    let mut late = Vec::new();
    let mut first_commands = Vec::new();
    for line in lines {
        let v: Vec<&str> = line.split(',').collect();
        let t_s: f64 = v[t].parse().unwrap();
        let bridged = v[acts].parse::<u64>().unwrap() - v[issued].parse::<u64>().unwrap();
        if t_s < 0.015 {
            first_commands.push(bridged);
        } else if t_s > 0.5 {
            late.push(bridged);
        }
    }
    assert!(
        !first_commands.is_empty() && first_commands.iter().all(|&d| d == 10 * MS),
        "before any command acted, the design's 10 ms: {first_commands:?}"
    );
    assert!(late.len() > 1_000, "{} commands after 0.5 s", late.len());
    let worst = late.iter().map(|&d| d.abs_diff(20 * MS)).max().unwrap();
    assert!(worst <= 50_000, "the bridged delay is off 20 ms by up to {worst} ns");
}

/// The study behind `paper`'s informative rows: with the design kept at 10 ms under a 20 ms
/// plant, chattering is the Fig. 6 effect (several times the exact design's); the measured
/// delay takes it to within 20 % of the exact design's and J to within 0.1 %; under jitter it
/// still removes most of the mismatch.
#[test]
fn the_study_shows_the_measured_delay_closing_the_gap() {
    use twip_rig::paper::delay_study::{StudyController, study};
    let cases = study(&Scenario::paper()).unwrap();
    assert_eq!(cases.len(), 6);
    for jitter in [false, true] {
        let of = |c| cases.iter().find(|x| x.jitter == jitter && x.controller == c).unwrap();
        let (fixed, measured, exact) = (
            of(StudyController::Fixed),
            of(StudyController::Measured),
            of(StudyController::Exact),
        );
        for case in [fixed, measured, exact] {
            assert!(!case.summary.fell, "{case:?}");
        }
        let chatter = |c: &twip_rig::paper::delay_study::StudyCase| c.summary.chatter_phi_dot_rad_s;
        let gap_fixed = chatter(fixed) - chatter(exact);
        let gap_measured = chatter(measured) - chatter(exact);
        assert!(gap_fixed > 0.0, "jitter {jitter}: the kept design chatters more");
        assert!(
            gap_measured < 0.2 * gap_fixed.max(chatter(exact)),
            "jitter {jitter}: measured {} vs fixed {} and exact {}",
            chatter(measured),
            chatter(fixed),
            chatter(exact)
        );
        let j_gap = (measured.summary.cost_j - exact.summary.cost_j).abs() / exact.summary.cost_j;
        assert!(
            j_gap < 0.001,
            "jitter {jitter}: J {} vs {}",
            measured.summary.cost_j,
            exact.summary.cost_j
        );
        assert_eq!(measured.designs_installed, 1, "jitter {jitter}");
    }
    let constant = cases
        .iter()
        .find(|c| !c.jitter && c.controller == StudyController::Fixed)
        .unwrap();
    let exact = cases
        .iter()
        .find(|c| !c.jitter && c.controller == StudyController::Exact)
        .unwrap();
    assert!(constant.summary.chatter_phi_dot_rad_s > 3.0 * exact.summary.chatter_phi_dot_rad_s);
}
