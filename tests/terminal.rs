//! The rig as a terminal runs it: Ctrl-C to the whole foreground process group, a start on
//! time, and a report that compares a run stopped early with a lockstep twin of what it recorded.
//!
//! Each test runs the real binary on a rig of its own (removed afterwards), under a time limit;
//! the tests take the rig in turn.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

mod common;

use common::{TestRig, signal, signal_group, turn, wait_with_limit};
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

/// The `| control steps | rig | lockstep | |` row of report.md.
fn control_steps(report: &str) -> (u64, u64) {
    let row = report
        .lines()
        .find(|l| l.starts_with("| control steps |"))
        .unwrap_or_else(|| panic!("no control steps row in:\n{report}"));
    let cells: Vec<&str> = row.split('|').map(str::trim).collect();
    (cells[2].parse().unwrap(), cells[3].parse().unwrap())
}

#[test]
fn a_run_stopped_early_is_compared_with_a_lockstep_twin_of_the_span_it_recorded() {
    let _turn = turn();
    let rig = TestRig::new("twinspan");
    let mut child = rig.spawn(&["rig.duration_s=20"]);
    rig.wait_for_motion(Duration::from_secs(30));
    std::thread::sleep(Duration::from_secs(2));
    signal(child.id(), "INT");
    let status = wait_with_limit(&mut child, Duration::from_secs(40));
    assert_eq!(status.code(), Some(130));
    let s = rig.summary();
    let recorded_s = s["duration_s"].as_f64().unwrap();
    assert!((1.0..15.0).contains(&recorded_s), "stopped early: {recorded_s} s");
    let report = std::fs::read_to_string(rig.out().join("report.md")).unwrap();
    // The twin ran the recorded span at the controller's 1 kHz: as many steps as the span has
    // periods (rounded up), and the rig issued one command per period it ran (a stall skips some).
    let (rig_steps, twin_steps) = control_steps(&report);
    let span_periods = (recorded_s * 1000.0).ceil() as u64;
    assert!(
        twin_steps.abs_diff(span_periods) <= 1,
        "twin steps {twin_steps} for {recorded_s} s recorded:\n{report}"
    );
    assert!(
        rig_steps <= twin_steps + 1 && rig_steps + twin_steps / 50 >= twin_steps,
        "rig {rig_steps} vs twin {twin_steps} steps"
    );
    // The report says which span was compared, and why.
    let span = format!("{:.3} s", twin_steps as f64 / 1000.0);
    assert!(
        report.contains(&span) && report.contains("stopped before the 20.000 s configured"),
        "{span} not explained in:\n{report}"
    );
}

#[test]
fn the_plant_wakes_on_time_from_the_motion_start() {
    // The plant's first wake-up of the motion (the deadline at the start instant) is as punctual
    // as its loop usually is: nothing is set up between the start instant and that wake-up. Its
    // lateness is read off the first state sample of the motion, which the plant samples when it
    // wakes; "usually" is the run's own p99 of the plant's wake-up lateness, with 250 µs for the
    // work between its wake-up and the sample and for this shared VM.
    let _turn = turn();
    let rig = TestRig::new("ontime");
    let mut child = rig.spawn(&["rig.duration_s=2"]);
    let status = wait_with_limit(&mut child, Duration::from_secs(60));
    assert_eq!(status.code(), Some(0));
    let s = rig.summary();
    let p99_ns = s["timing"]["plant"]["wake_lateness"]["p99_ns"].as_f64().unwrap();

    let (columns, rows) = twip_monitor::read_csv(&rig.out().join("state.csv")).unwrap();
    let col = |name: &str| columns.iter().position(|c| c == name).unwrap();
    let (sampled, start) = (col("sampled_ns"), col("motion_start_ns"));
    let first = rows
        .iter()
        .find(|r| r[start] > 0.0 && r[sampled] >= r[start])
        .expect("a state sample of the motion");
    let first_lateness_ns = first[sampled] - first[start];
    assert!(
        first_lateness_ns <= p99_ns + 250_000.0,
        "the first wake-up of the motion came {:.0} µs after the start (p99 of the run {:.0} µs)",
        first_lateness_ns / 1e3,
        p99_ns / 1e3
    );
    // No stall at the start (the run's others, if any, are the VM's and not asserted on).
    let early_stalls: Vec<_> = rig
        .events("stalled")
        .into_iter()
        .filter(|e| e["t_s"].as_f64().is_some_and(|t| t < 0.1))
        .collect();
    assert!(early_stalls.is_empty(), "{early_stalls:?}");
}

#[test]
fn an_e_typed_in_the_terminal_view_is_an_emergency_stop_named_tui() {
    use serialport::SerialPort;
    use std::io::{Read, Write};
    use std::sync::atomic::{AtomicBool, Ordering};
    let _turn = turn();
    let rig = TestRig::new("tui_estop");
    let (mut master, slave) = serialport::TTYPort::pair().unwrap();
    master.set_timeout(Duration::from_millis(100)).unwrap();
    let slave_path = slave.name().unwrap();
    let size = std::process::Command::new("stty")
        .args(["-F", &slave_path, "rows", "40", "cols", "120"])
        .status()
        .unwrap();
    assert!(size.success());
    let terminal = || {
        std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&slave_path)
            .unwrap()
    };
    // The launcher on a terminal, as a user's shell runs it: in a session of its own whose
    // controlling terminal is the pseudo-terminal (`setsid --ctty`), so the monitor draws its
    // view there and reads its keys from /dev/tty.
    let mut launcher = std::process::Command::new("setsid")
        .args(["--ctty", "--wait", env!("CARGO_BIN_EXE_twip-rig")])
        .arg("launch")
        .arg(rig.config())
        .args(rig.sets(&["rig.duration_s=30"]))
        .stdin(terminal())
        .stdout(terminal())
        .stderr(terminal())
        .spawn()
        .unwrap();
    // The view's output is read all along, so that the monitor never blocks on a full terminal.
    let ended = std::sync::Arc::new(AtomicBool::new(false));
    let mut reader = master.try_clone_native().unwrap();
    let screen = {
        let ended = ended.clone();
        std::thread::spawn(move || {
            let (mut all, mut buf) = (Vec::new(), [0u8; 4096]);
            while !ended.load(Ordering::Relaxed) {
                match reader.read(&mut buf) {
                    Ok(n) => all.extend_from_slice(&buf[..n]),
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                    Err(_) => break,
                }
            }
            String::from_utf8_lossy(&all).into_owned()
        })
    };
    rig.wait_for_motion(Duration::from_secs(30));
    std::thread::sleep(Duration::from_millis(500));
    master.write_all(b"E").unwrap();
    let status = wait_with_limit(&mut launcher, Duration::from_secs(30));
    ended.store(true, Ordering::Relaxed);
    let screen = screen.join().unwrap();
    let tail: String = screen
        .chars()
        .rev()
        .take(3000)
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .collect();
    assert_eq!(status.code(), Some(38), "exit {status}; the terminal showed: {tail}");
    let verdict = &rig.summary()["verdict"];
    assert_eq!(verdict["outcome"], "emergency_stop", "{verdict}");
    assert!(verdict.to_string().contains("EMERGENCY STOP by tui"), "{verdict}");
    // The view was drawn on the terminal (its tabs), and the key came through it.
    assert!(screen.contains("charts") && screen.contains("timing"), "{screen}");
    drop(slave);
}
