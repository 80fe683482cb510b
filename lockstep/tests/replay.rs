//! Replay against recordings whose commands are known: a lockstep run of each built-in law,
//! written as the monitor would record it (times shifted to a motion start of 1 s), must replay
//! bit for bit; a change of the controller must show, from its first command.

#![allow(clippy::unwrap_used)]

use std::path::Path;
use twip_config::Scenario;
use twip_lockstep::replay::{ReplayError, replay, resimulate};
use twip_lockstep::sim;
use twip_monitor::playback::{Playback, RecordedCommand, RecordedState};

const START_NS: u64 = 1_000_000_000;

fn scenario(sets: &[&str]) -> Scenario {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch.toml")).unwrap();
    let mut all = vec!["rig.duration_s=1.5".to_owned()];
    all.extend(sets.iter().map(|s| s.to_string()));
    Scenario::from_toml(&text, Path::new("launch.toml"), &all).unwrap()
}

/// The recording a rig with a perfect clock would leave: one state per period, one command
/// computed from it at the sampling instant.
fn recording_of(scenario: &Scenario) -> Playback {
    let run = sim::run(scenario).unwrap();
    let period = scenario.period_ns;
    let mut p = Playback::default();
    for (k, row) in run.rows.iter().take(run.rows.len() - 1).enumerate() {
        let k = k as u64;
        let t = START_NS + k * period;
        p.states.push(RecordedState {
            seq: k,
            sampled_ns: t,
            motion_start_ns: START_NS,
            phi_rad: row.state[0],
            phi_dot_rad_s: row.state[1],
            x_m: row.state[2],
            x_dot_m_s: row.state[3],
            applied_torque_nm: 0.0,
            acting_issued_ns: 0,
            acting_since_ns: 0,
            flags: 0,
            accepted: 1,
        });
        p.commands.push(RecordedCommand {
            seq: k,
            issued_ns: t,
            acts_at_ns: t + scenario.plant.input_delay_ns,
            state_seq: k,
            state_sampled_ns: t,
            torque_nm: row.u,
            u0_nm: row.u0,
            u1_nm: row.u1,
            s: row.s,
            status: 0,
            accepted: 1,
        });
    }
    p
}

#[test]
fn each_built_in_law_replays_its_own_commands_bit_for_bit() {
    for law in ["paper", "lqr", "pid"] {
        let set = format!("controller.law={law}");
        let s = scenario(&[&set]);
        let r = replay(&s, &recording_of(&s)).unwrap();
        assert_eq!(r.compared, 1500, "{law}");
        assert!(r.exact(), "{law}: {:?}", r.first_divergence);
        assert_eq!(r.max_abs_diff_nm, 0.0, "{law}");
    }
}

#[test]
fn a_changed_controller_diverges_from_its_first_command_and_is_measured() {
    let recorded = scenario(&[]);
    let playback = recording_of(&recorded);
    let changed = scenario(&["controller.switching=false"]);
    let r = replay(&changed, &playback).unwrap();
    let d = r.first_divergence.unwrap();
    // Without the switched part u1 of eq. (19) the command is u0 alone, whose predictor now holds
    // the changed commands: the difference is u1 to first order (here within ±30 % in RMS).
    let first_switched = playback.commands.iter().position(|c| c.u1_nm != 0.0).unwrap();
    assert_eq!(d.seq, first_switched as u64);
    let rms_u1 = (playback.commands.iter().map(|c| c.u1_nm * c.u1_nm).sum::<f64>() / 1500.0).sqrt();
    let ratio = r.rms_diff_nm / rms_u1;
    assert!(
        (0.7..1.3).contains(&ratio),
        "RMS Δu {} vs RMS u1 {rms_u1}",
        r.rms_diff_nm
    );
    assert!(r.max_abs_diff_nm >= r.rms_diff_nm);
}

#[test]
fn gaps_and_a_missing_state_are_noted_and_an_external_law_is_refused() {
    let s = scenario(&[]);
    let mut p = recording_of(&s);
    p.commands.remove(700);
    p.states.retain(|x| x.seq != 900);
    let r = replay(&s, &p).unwrap();
    assert_eq!(r.compared, 1498);
    assert!(r.notes.iter().any(|n| n.contains("gaps")), "{:?}", r.notes);
    assert!(r.notes.iter().any(|n| n.contains("lacks")), "{:?}", r.notes);
    // The controller missed command 700's step: it differs from there on, not before.
    assert_eq!(
        r.first_divergence.map(|d| d.seq >= 701),
        Some(true),
        "{:?}",
        r.first_divergence
    );
    let external = scenario(&["controller.law=external", "controller.external.command=[\"true\"]"]);
    assert!(matches!(replay(&external, &p), Err(ReplayError::ExternalLaw)));
    let mut empty = p.clone();
    empty.states.clear();
    let e = replay(&s, &empty).unwrap_err().to_string();
    assert!(e.contains("no state sample after the motion started"), "{e}");
}

#[test]
fn resimulating_with_a_changed_delay_is_the_lockstep_run_with_it() {
    let s = scenario(&[]);
    let p = recording_of(&s);
    let same = resimulate(&s, &p).unwrap();
    assert_eq!(same.rms_diff, [0.0; 4]);
    let later = scenario(&["plant.input_delay_s=0.025"]);
    let r = resimulate(&later, &p).unwrap();
    assert_eq!(r.summary, sim::run(&later).unwrap().summary);
    assert!(r.rms_diff[0] > 0.0 && r.compared_s > 1.4, "{:?}", r.rms_diff);
}
