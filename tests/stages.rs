//! Per-stage timing and the stage trace of the real-time rig (issue 20 §4): `launch --trace 1`
//! gives a `trace.json` that parses as Chrome trace JSON, one track per process and stage;
//! `summary.json` has each process's stages, every stage counting every cycle; a killed process
//! leaves no part, and the merge goes on without it.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code

mod common;

use common::{TestRig, signal, turn, wait_with_limit};
use serde_json::Value;
use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::Duration;

const CONTROLLER: [&str; 5] = ["wait", "compute", "publish", "book", "idle"];
const PLANT: [&str; 6] = ["receive", "integrate", "publish", "lookahead", "book", "idle"];

/// Complete events by track name.
type Tracks = BTreeMap<String, Vec<Value>>;

/// The trace's processes by name: pid, the stage names of its tracks (tid order), and its
/// complete events by track name.
fn processes(trace: &Value) -> BTreeMap<String, (u64, Vec<String>, Tracks)> {
    let events = trace["traceEvents"].as_array().expect("traceEvents is an array");
    let mut by_pid: BTreeMap<u64, (String, BTreeMap<u64, String>, Tracks)> = BTreeMap::new();
    for e in events {
        let pid = e["pid"].as_u64().expect("every event has a pid");
        let entry = by_pid.entry(pid).or_default();
        match (e["ph"].as_str(), e["name"].as_str()) {
            (Some("M"), Some("process_name")) => entry.0 = e["args"]["name"].as_str().unwrap().to_string(),
            (Some("M"), Some("thread_name")) => {
                entry.1.insert(
                    e["tid"].as_u64().unwrap(),
                    e["args"]["name"].as_str().unwrap().to_string(),
                );
            }
            (Some("M"), _) => {}
            (Some("X"), Some(name)) => {
                assert!(e["ts"].as_f64().is_some_and(f64::is_finite), "{e}");
                assert!(e["dur"].as_f64().is_some_and(|d| d >= 0.0), "{e}");
                entry.2.entry(name.to_string()).or_default().push(e.clone());
            }
            other => panic!("an event that is neither metadata nor complete: {other:?} {e}"),
        }
    }
    by_pid
        .into_iter()
        .map(|(pid, (name, tracks, events))| (name, (pid, tracks.into_values().collect(), events)))
        .collect()
}

#[test]
fn a_traced_run_gives_a_perfetto_trace_and_per_stage_statistics() {
    let _turn = turn();
    let rig = TestRig::new("trace");
    let mut child = Command::new(env!("CARGO_BIN_EXE_twip-rig"))
        .arg("launch")
        .arg(rig.config())
        .args(rig.sets(&["rig.duration_s=2.5"]))
        .args(["--trace", "1"])
        .spawn()
        .unwrap();
    let status = wait_with_limit(&mut child, Duration::from_secs(60));
    assert_eq!(status.code(), Some(0), "the run finishes");

    let text = std::fs::read_to_string(rig.out().join("trace.json")).expect("trace.json in the run folder");
    let trace: Value = serde_json::from_str(&text).expect("trace.json is JSON");
    let procs = processes(&trace);
    assert_eq!(procs.keys().collect::<Vec<_>>(), ["controller", "plant"]);
    for (name, stages) in [("controller", &CONTROLLER[..]), ("plant", &PLANT[..])] {
        let (pid, tracks, events) = &procs[name];
        assert_ne!(*pid, 0);
        let mut expected = vec!["cycle".to_string()];
        expected.extend(stages.iter().map(|s| s.to_string()));
        assert_eq!(tracks, &expected, "{name}: one track per stage");
        let cycles = &events["cycle"];
        // The first second of a 1 kHz loop: about 1000 cycles (a loaded machine skips some).
        assert!(
            (900..=1_010).contains(&cycles.len()),
            "{name}: {} cycles traced",
            cycles.len()
        );
        for stage in stages {
            assert_eq!(events[*stage].len(), cycles.len(), "{name}: {stage} in every cycle");
        }
        // The stages of each cycle tile it: each starts where the one before ended, the last
        // ends at the cycle's end; cycles follow each other.
        for (k, cycle) in cycles.iter().enumerate() {
            let start = cycle["ts"].as_f64().unwrap();
            let mut at = start;
            for stage in stages {
                let e = &events[*stage][k];
                assert!((e["ts"].as_f64().unwrap() - at).abs() < 1e-3, "{name} cycle {k}: {e}");
                at += e["dur"].as_f64().unwrap();
            }
            assert!(
                (at - start - cycle["dur"].as_f64().unwrap()).abs() < 1e-3,
                "{name} cycle {k}"
            );
            if let Some(next) = cycles.get(k + 1) {
                assert!(
                    (next["ts"].as_f64().unwrap() - at).abs() < 1e-3,
                    "{name}: cycle {k} ends at the next"
                );
            }
        }
        // Times from the rig's start instant: the first cycles within a few ms of 0.
        let first = cycles[0]["ts"].as_f64().unwrap();
        assert!(
            (-5_000.0..5_000.0).contains(&first),
            "{name}: first cycle at {first} µs"
        );
    }
    for process in ["controller", "plant"] {
        assert!(
            !rig.out().join(format!("trace-{process}.part.json")).exists(),
            "the merged parts are removed"
        );
    }

    let s = rig.summary();
    for (role, stages) in [("controller", &CONTROLLER[..]), ("plant", &PLANT[..])] {
        let t = &s["timing"][role];
        assert_eq!(t["is_final"], true, "{role}");
        let cycles = t["cycles"].as_u64().unwrap();
        assert!(cycles > 2_000, "{role}: {cycles} cycles");
        let rows = t["stages"].as_array().unwrap();
        let names: Vec<&str> = rows.iter().map(|r| r["stage"].as_str().unwrap()).collect();
        assert_eq!(names, stages, "{role}");
        for r in rows {
            assert_eq!(r["count"].as_u64(), Some(cycles), "{role}: {r}");
            let (p50, p99, max) = (
                r["p50_ns"].as_u64().unwrap(),
                r["p99_ns"].as_u64().unwrap(),
                r["max_ns"].as_u64().unwrap(),
            );
            assert!(p50 <= p99 && p99 <= max, "{role}: {r}");
        }
        // The mean cycle is the mean of the stages' sum: about the 1 ms period.
        let cycle_ns: f64 = rows.iter().map(|r| r["mean_ns"].as_f64().unwrap()).sum();
        assert!((0.9e6..1.1e6).contains(&cycle_ns), "{role}: mean cycle {cycle_ns} ns");
    }
    let report = std::fs::read_to_string(rig.out().join("report.md")).unwrap();
    assert!(
        report.contains("Stages of a controller cycle") && report.contains("| lookahead |"),
        "{report}"
    );
}

#[test]
fn a_killed_process_leaves_no_part_and_the_trace_has_the_others() {
    let _turn = turn();
    let rig = TestRig::new("tracekill");
    let mut child = Command::new(env!("CARGO_BIN_EXE_twip-rig"))
        .arg("launch")
        .arg(rig.config())
        .args(rig.sets(&["rig.duration_s=20", "plant.controller_timeout_s=0.1", "rig.trace_s=5"]))
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    rig.wait_for_motion(Duration::from_secs(30));
    std::thread::sleep(Duration::from_millis(1_500));
    signal(rig.pid_of("controller"), "KILL");
    let stderr = child.stderr.take().unwrap();
    let log = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap_or_default());
    let status = wait_with_limit(&mut child, Duration::from_secs(40));
    assert_eq!(status.code(), Some(3), "the launcher reports a dead service");
    let log = log.join().unwrap();
    assert!(
        log.contains("trace-controller.part.json") && log.contains("missing"),
        "the missing part is named: {log}"
    );
    let trace: Value = serde_json::from_str(&std::fs::read_to_string(rig.out().join("trace.json")).unwrap()).unwrap();
    let procs = processes(&trace);
    assert_eq!(procs.keys().collect::<Vec<_>>(), ["plant"]);
    assert!(procs["plant"].2["cycle"].len() > 1_000, "the plant traced on");
}
