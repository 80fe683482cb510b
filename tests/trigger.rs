//! `controller.trigger = "sample"`: the controller steps on each state sample as it arrives
//! instead of on its own deadlines, and the rig still holds the paper's scenario up; each command
//! answers a sample of its own, shortly after its publication, and the timing statistics describe
//! the sample-paced loop.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

mod common;

use common::{TestRig, turn, wait_with_limit};
use std::collections::HashMap;
use std::path::Path;
use std::time::Duration;

/// A CSV file of the run: its header and its rows as numbers (NaN where not a number).
fn csv(rig: &TestRig, name: &str) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(rig.out().join(name)).unwrap();
    let mut lines = text.lines();
    let cols = lines.next().unwrap().split(',').map(str::to_string).collect();
    let rows = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap_or(f64::NAN)).collect())
        .collect();
    (cols, rows)
}

fn col(cols: &[String], name: &str) -> usize {
    cols.iter().position(|c| c == name).unwrap()
}

#[test]
fn a_sample_paced_controller_balances_and_answers_each_sample_as_it_arrives() {
    let _turn = turn();
    let rig = TestRig::new("trig_s");
    let sets = ["rig.duration_s=2", "controller.trigger=sample", "controller.wake=event"];
    let mut child = rig.spawn(&sets);
    let status = wait_with_limit(&mut child, Duration::from_secs(60));
    assert_eq!(status.code(), Some(0));
    let s = rig.summary();

    // It balances as lockstep does (the clock's grid and the plant's are the same here).
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("launch.toml");
    let scenario = twip_config::Scenario::load(&path, &["rig.duration_s=2".to_string()]).unwrap();
    let reference = twip_lockstep::sim::run(&scenario).unwrap().summary;
    assert_eq!(s["fell"], false);
    let phi = s["phi_max_rad"].as_f64().unwrap();
    assert!(
        (phi - reference.phi_max_rad).abs() < 0.05 * reference.phi_max_rad,
        "φ_max {phi} vs lockstep {}",
        reference.phi_max_rad
    );

    // Each command answers a sample of its own, issued shortly after that sample's publication
    // (none before it); only a sample later than half a period gives a stale cycle, a second
    // command on the newest sample, as the clock's loop would.
    let controller = &s["timing"]["controller"];
    let stale = controller["stale_cycles"].as_u64().unwrap();
    let (scols, states) = csv(&rig, "state.csv");
    let (seq, sent) = (col(&scols, "seq"), col(&scols, "sent_ns"));
    let published: HashMap<u64, f64> = states.iter().map(|r| (r[seq] as u64, r[sent])).collect();
    let (tcols, torques) = csv(&rig, "torque.csv");
    let (state_seq, issued) = (col(&tcols, "state_seq"), col(&tcols, "issued_ns"));
    assert!(torques.len() > 1_800, "{} commands in 2 s", torques.len());
    let mut repeats = 0;
    for pair in torques.windows(2) {
        assert!(
            pair[1][state_seq] >= pair[0][state_seq],
            "samples out of order: {pair:?}"
        );
        repeats += u64::from(pair[1][state_seq] == pair[0][state_seq]);
    }
    assert!(
        repeats <= stale && stale < 100,
        "{repeats} samples answered twice, {stale} stale cycles"
    );
    let mut reactions: Vec<f64> = Vec::new();
    for (i, row) in torques.iter().enumerate() {
        if i > 0 && torques[i - 1][state_seq] == row[state_seq] {
            continue; // a stale cycle's command
        }
        let Some(&at) = published.get(&(row[state_seq] as u64)) else {
            continue; // the monitor recorded the command, not (yet) its sample
        };
        let reaction = row[issued] - at;
        assert!(reaction >= 0.0, "a command before its sample: {row:?}");
        reactions.push(reaction);
    }
    assert!(
        reactions.len() > 1_800,
        "{} commands matched to their samples",
        reactions.len()
    );
    reactions.sort_by(f64::total_cmp);
    let median = reactions[reactions.len() / 2];
    assert!(median < 500_000.0, "median publish → command {median} ns");

    // The statistics are the sample-paced loop's: one cycle per sample at the 1 kHz rate (and
    // the stale ones), the period between samples about 1 ms, the lateness the reaction to a
    // publication.
    let cycles = controller["cycles"].as_u64().unwrap();
    let skipped = controller["skipped_cycles"].as_u64().unwrap();
    assert!((1_900..=2_010 + stale).contains(&(cycles + skipped)), "{controller}");
    let period = &controller["period"];
    let p50 = period["p50_ns"].as_u64().unwrap();
    assert!((900_000..=1_100_000).contains(&p50), "period between samples: {period}");
    let lateness = &controller["wake_lateness"];
    assert!(lateness["p50_ns"].as_u64().unwrap() < 500_000, "{lateness}");
    assert!(controller["compute"]["count"].as_u64().unwrap() > 1_800, "{controller}");
}
