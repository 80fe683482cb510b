//! The rig as a terminal runs it: Ctrl-C to the whole foreground process group, a start on
//! time, and a report that compares a run stopped early with a lockstep twin of what it recorded.
//!
//! Each test runs the real binary on a rig of its own (removed afterwards), under a time limit;
//! the tests take the rig in turn.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

mod common;

use common::{TestRig, signal_group, turn, wait_with_limit};
use std::time::Duration;

/// The files a stopped run leaves, each written by the process that owns it: the monitor's
/// summary (not the launcher's stand-in), report and recordings, with the launcher's verdict.
fn assert_complete_run_folder(rig: &TestRig, label: &str) {
    for f in [
        "summary.json",
        "report.md",
        "run.png",
        "run.mcap",
        "state.csv",
        "torque.csv",
        "events.csv",
    ] {
        assert!(rig.out().join(f).is_file(), "{label}: no {f}");
    }
    let s = rig.summary();
    assert!(s.get("note").is_none(), "{label}: the monitor wrote no summary: {s}");
    assert!(
        s["samples"]["state"].as_u64().unwrap() > 200,
        "{label}: {}",
        s["samples"]
    );
    assert_eq!(s["interrupted"], true, "{label}: the monitor saw the stop");
    let report = std::fs::read_to_string(rig.out().join("report.md")).unwrap();
    assert!(report.starts_with("# Real-time rig run"), "{label}: {report}");
    assert!(
        report.contains("## Verdict\n\n**interrupted** (exit code 130)"),
        "{label}: {report}"
    );
}

#[test]
fn ctrl_c_from_a_terminal_ends_the_run_as_interrupted_whichever_process_sees_it_first() {
    // A terminal sends SIGINT to every process of its foreground group: the launcher and its three
    // children get it at once, and the children may exit (130, stopped) before the launcher's
    // own handler has run. Several tries, as the order varies from run to run.
    let _turn = turn();
    for attempt in 0..4 {
        let label = format!("attempt {attempt}");
        let rig = TestRig::new(&format!("pgint{attempt}"));
        let mut child = rig.spawn_in_own_group(&["rig.duration_s=30"]);
        rig.wait_for_motion(Duration::from_secs(30));
        std::thread::sleep(Duration::from_millis(700 + 150 * attempt));
        signal_group(child.id(), "INT");
        let status = wait_with_limit(&mut child, Duration::from_secs(40));
        let s = rig.summary();
        assert_eq!(status.code(), Some(130), "{label}: verdict {}", s["verdict"]);
        assert_eq!(s["outcome"], "interrupted", "{label}: {}", s["verdict"]);
        assert!(s["verdict"]["failure"].is_null(), "{label}: {}", s["verdict"]);
        assert_complete_run_folder(&rig, &label);
    }
}
