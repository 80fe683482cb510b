//! `controller.wake = "event"`: the controller sleeps on the plant's state event instead of
//! busy-polling, and the rig still runs the paper's scenario as the lockstep simulation does.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

mod common;

use common::{TestRig, turn, wait_with_limit};
use std::path::Path;
use std::time::Duration;

#[test]
fn an_event_woken_controller_holds_the_pendulum_up_like_lockstep_and_sleeps_for_its_state() {
    let _turn = turn();
    let rig = TestRig::new("wake_ev");
    let mut child = rig.spawn(&["rig.duration_s=3", "controller.wake=event"]);
    let status = wait_with_limit(&mut child, Duration::from_secs(60));
    assert_eq!(status.code(), Some(0));
    let s = rig.summary();

    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("launch.toml");
    let scenario = twip_config::Scenario::load(&path, &["rig.duration_s=3".to_string()]).unwrap();
    let reference = twip_lockstep::sim::run(&scenario).unwrap().summary;
    assert_eq!(s["fell"], false);
    for (key, expected) in [("phi_max_rad", reference.phi_max_rad), ("x_peak_m", reference.x_peak_m)] {
        let got = s[key].as_f64().unwrap();
        assert!(
            (got - expected).abs() < 0.05 * expected,
            "{key} {got} vs lockstep {expected}"
        );
    }
    // Fresh samples nearly every cycle: the event (or its timeout) brought each deadline's state.
    let controller = &s["timing"]["controller"];
    let cycles = controller["cycles"].as_u64().unwrap();
    let stale = controller["stale_cycles"].as_u64().unwrap();
    assert!(cycles > 2_000 && stale * 10 < cycles, "{controller}");
    // Besides the one timer sleep per cycle, it slept waiting for the state: more voluntary
    // context switches than cycles (a busy-polling controller has about one per cycle).
    let switches = s["cpu"]["controller"]["voluntary_switches"].as_u64().unwrap();
    assert!(
        switches > cycles + cycles / 10,
        "{switches} voluntary switches in {cycles} cycles"
    );
}

#[test]
fn a_rig_name_too_long_for_an_event_sockets_path_is_refused_before_anything_starts() {
    // 50 characters fit iceoryx2's 255-byte file names (the limit is 56) but no Unix socket path
    // (108 bytes) wherever the rig's directory is: `<root>/<prefix><id>.event` has 58 more.
    let rig = TestRig::new("wake_long");
    let name = format!("rig.name={}", "n".repeat(50));
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_twip-rig"))
        .arg("launch")
        .arg(rig.config())
        .args(rig.sets(&["rig.duration_s=1", "controller.wake=event", &name]))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_ne!(output.status.code(), Some(0), "{stderr}");
    for part in [
        "rig.name",
        "50 characters",
        "Unix socket",
        "at most 108",
        "controller.wake = \"poll\"",
    ] {
        assert!(stderr.contains(part), "{part:?} missing from: {stderr}");
    }
    // Refused before any process started: nothing was recorded.
    assert!(!rig.out().join("events.csv").exists());
}
