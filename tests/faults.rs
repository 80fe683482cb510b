//! The rig under faults and hostile neighbours: one owner per role, supervision, verdicts that
//! name the real cause, the zero-torque latch, the miss budget, a full disk, and every kind of
//! the `[[faults]]` schedule. Each test runs the real binary on a rig of its own.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

mod common;

use common::{TestRig, alive, signal, turn, wait_with_limit};
use std::time::{Duration, Instant};

fn verdict(rig: &TestRig) -> serde_json::Value {
    rig.summary()["verdict"].clone()
}

fn failure(rig: &TestRig) -> (String, String) {
    let f = &verdict(rig)["failure"];
    (
        f["service"].as_str().unwrap_or("").to_string(),
        f["how"].as_str().unwrap_or("").to_string(),
    )
}

fn fault_row(rig: &TestRig, index: usize) -> serde_json::Value {
    verdict(rig)["faults"][index].clone()
}

fn csv(rig: &TestRig, file: &str) -> (Vec<String>, Vec<Vec<f64>>) {
    twip_monitor::read_csv(&rig.out().join(file)).unwrap()
}

fn col(cols: &[String], name: &str) -> usize {
    cols.iter()
        .position(|c| c == name)
        .unwrap_or_else(|| panic!("no column {name}"))
}

#[test]
fn a_process_that_holds_no_role_cannot_drive_the_plant() {
    use iceoryx2::prelude::*;
    use twip_shared_types::payload::TorqueSample;
    let _turn = turn();
    let rig = TestRig::new("rogue");
    let mut child = rig.spawn(&["rig.duration_s=4"]);
    rig.wait_for_motion(Duration::from_secs(20));
    // A publisher on the rig's torque service that never took the controller role: full torque.
    let config = twip_common::transport::rig_config(&rig.name).unwrap();
    let node = NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let name = ServiceName::new(&format!("twip/{}/torque", rig.name)).unwrap();
    let service = node
        .service_builder(&name)
        .publish_subscribe::<TorqueSample>()
        .max_publishers(4)
        .max_subscribers(8)
        .max_nodes(16)
        .history_size(0)
        .subscriber_max_buffer_size(256)
        .enable_safe_overflow(true)
        .open_or_create()
        .unwrap();
    let publisher = service.publisher_builder().create().unwrap();
    for i in 0..300u64 {
        let now = twip_runtime::monotonic_now_ns();
        let _ = publisher.send_copy(TorqueSample {
            seq: 1_000_000 + i,
            issued_ns: now,
            acts_at_ns: now,
            sent_ns: now,
            torque_nm: 100.0,
            ..TorqueSample::default()
        });
        std::thread::sleep(Duration::from_millis(2));
    }
    let status = wait_with_limit(&mut child, Duration::from_secs(40));
    drop((publisher, service, node));
    assert_eq!(
        status.code(),
        Some(5),
        "a foreign publisher fails the run with its own code"
    );
    assert_eq!(failure(&rig), ("rig".into(), "foreign_publisher".into()));
    let s = rig.summary();
    assert_eq!(s["fell"], false, "100 N·m would have thrown the pendulum over");
    assert!(s["phi_max_rad"].as_f64().unwrap() < 0.2);
    assert!(!rig.events("foreign_sample").is_empty());
    assert!(
        s["samples"]["foreign"].as_u64().unwrap() > 0,
        "the monitor counted them too"
    );
    // No command the plant applied was the rogue's: the applied torque never reached 100 N·m.
    let (cols, rows) = csv(&rig, "state.csv");
    let u = col(&cols, "applied_torque_nm");
    assert!(rows.iter().all(|r| r[u].abs() < 99.0));
}

#[test]
fn a_held_role_is_refused_with_the_rig_the_role_and_the_holder() {
    let _turn = turn();
    let rig = TestRig::new("held");
    let mut child = rig.spawn(&["rig.duration_s=4"]);
    rig.wait_for_motion(Duration::from_secs(20));
    let controller_pid = rig.pid_of("controller");
    for (service, holder) in [("controller", controller_pid), ("plant", rig.pid_of("plant"))] {
        let out = rig.service(service, &[]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{stderr}");
        for w in [
            format!("rig {:?}", rig.name),
            format!("the {service} role is held by pid {holder}"),
        ] {
            assert!(stderr.contains(&w), "{stderr:?} lacks {w:?}");
        }
    }
    let status = wait_with_limit(&mut child, Duration::from_secs(40));
    assert_eq!(status.code(), Some(0), "the running rig is not disturbed");
    assert!(rig.summary()["verdict"]["failure"].is_null());

    // A controller started first holds the role: the launch is refused before anything starts.
    let rig2 = TestRig::new("held2");
    let mut squatter = std::process::Command::new(env!("CARGO_BIN_EXE_twip-rig"))
        .arg("controller")
        .arg("--config")
        .arg(rig2.config())
        .args(rig2.sets(&["rig.connect_timeout_s=30"]))
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_twip-rig"))
        .arg("launch")
        .arg(rig2.config())
        .args(rig2.sets(&[]))
        .output()
        .unwrap();
    let _ = squatter.kill();
    let _ = squatter.wait();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains(&format!("the controller role by pid {}", squatter.id())),
        "{stderr}"
    );
    assert!(!rig2.out().join("processes.json").exists(), "nothing was spawned");
}

#[test]
fn no_service_outlives_a_killed_launcher() {
    let _turn = turn();
    let rig = TestRig::new("orphans");
    let mut child = rig.spawn(&["rig.duration_s=30"]);
    rig.wait_for_motion(Duration::from_secs(20));
    let pids: Vec<(&str, u32)> = ["plant", "controller", "monitor"]
        .into_iter()
        .map(|r| (r, rig.pid_of(r)))
        .collect();
    let killed = Instant::now();
    signal(child.id(), "KILL");
    let _ = child.wait();
    let mut gone = Vec::new();
    while gone.len() < pids.len() && killed.elapsed() < Duration::from_secs(10) {
        for (role, pid) in &pids {
            if !alive(*pid) && !gone.iter().any(|(r, _)| r == role) {
                gone.push((*role, killed.elapsed()));
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    eprintln!("exit after the launcher's SIGKILL: {gone:?}");
    assert_eq!(gone.len(), 3, "every service exits: {gone:?}");
    // The safety-relevant two go to their safe state at once (generous for a loaded VM; the
    // note gives the measured figures), nowhere near the 30 s of the run.
    for (role, after) in &gone {
        if *role != "monitor" {
            assert!(*after < Duration::from_secs(1), "{role} took {after:?}");
        }
    }
    let (cols, rows) = csv(&rig, "events.csv");
    let kind = col(&cols, "kind");
    let launcher_lost = twip_shared_types::payload::EventKind::LauncherLost as u32 as f64;
    assert!(
        rows.iter().any(|r| r[kind] == launcher_lost),
        "the plant reported the lost launcher"
    );
}

#[test]
fn every_period_without_a_command_counts_against_the_budget() {
    let _turn = turn();
    // Four 35 ms controller stalls in a 5 s run: 140 periods (2.8 %) without a command.
    let stalls: String = [1.0, 2.0, 3.0, 4.0]
        .iter()
        .map(|t| format!("[[faults]]\nkind = \"controller_stall\"\nat_s = {t}\nfor_s = 0.035\n"))
        .collect();
    let rig = TestRig::with_extra("budget", &stalls);
    let mut child = rig.spawn(&["rig.duration_s=5", "rig.max_deadline_miss_fraction=0.02"]);
    let status = wait_with_limit(&mut child, Duration::from_secs(40));
    assert_eq!(status.code(), Some(4), "out of budget");
    assert_eq!(failure(&rig).1, "deadline_budget");
    let controller = &rig.summary()["timing"]["controller"];
    let without = controller["periods_without_command"].as_u64().unwrap();
    assert!(without >= 4 * 34, "{without} periods without a command");
    for i in 0..4 {
        assert_eq!(fault_row(&rig, i)["detected_by"], "stalled (controller)");
    }
}

#[test]
fn zero_torque_follows_the_last_command_stamp_by_the_timeout() {
    let _turn = turn();
    let rig = TestRig::with_extra(
        "latch",
        "[[faults]]\nkind = \"kill\"\nat_s = 1.5\nservice = \"controller\"\nsignal = \"KILL\"\n",
    );
    let mut child = rig.spawn(&["rig.duration_s=5", "plant.controller_timeout_s=0.05"]);
    let status = wait_with_limit(&mut child, Duration::from_secs(40));
    assert_eq!(status.code(), Some(3));
    assert_eq!(failure(&rig), ("controller".into(), "died".into()));
    let lost = rig.events("controller_lost");
    let lost_ns = lost[0]["t_ns"].as_u64().unwrap();
    let (cols, rows) = csv(&rig, "torque.csv");
    let issued = col(&cols, "issued_ns");
    let last_stamp = rows.iter().map(|r| r[issued] as u64).max().unwrap();
    let after = lost_ns - last_stamp;
    // From the command's own stamp, to the plant step (0.1 ms): the old latch took 51–52 ms.
    assert!(
        (50_000_000..=50_100_000).contains(&after),
        "zero torque {after} ns after the last stamp"
    );
    let (cols, rows) = csv(&rig, "state.csv");
    let (sampled, u) = (col(&cols, "sampled_ns"), col(&cols, "applied_torque_nm"));
    let later: Vec<_> = rows.iter().filter(|r| r[sampled] as u64 >= lost_ns).collect();
    assert!(!later.is_empty() && later.iter().all(|r| r[u] == 0.0));
    let row = fault_row(&rig, 0);
    assert_eq!(row["kind"], "kill");
    assert!(row["safe_state_at_s"].as_f64().is_some(), "{row}");
}

#[test]
fn faults_the_rig_absorbs_or_rejects_are_reported_one_by_one() {
    let _turn = turn();
    let schedule = r#"
[[faults]]
kind = "sensor_bias"
at_s = 0.5
for_s = 0.2
bias = [0.05, 0.0, 0.0, 0.0]
[[faults]]
kind = "sensor_noise"
at_s = 1.0
for_s = 0.2
std = [0.001, 0.0, 0.0, 0.0]
seed = 3
[[faults]]
kind = "latency_spike"
at_s = 1.5
for_s = 0.2
extra_s = 0.004
[[faults]]
kind = "non_finite_torque"
at_s = 2.0
for_s = 0.01
[[faults]]
kind = "non_finite_state"
at_s = 2.5
for_s = 0.01
[[faults]]
kind = "controller_stall"
at_s = 3.0
for_s = 0.03
"#;
    let rig = TestRig::with_extra("absorbed", schedule);
    let mut child = rig.spawn(&["rig.duration_s=4"]);
    let status = wait_with_limit(&mut child, Duration::from_secs(40));
    assert_eq!(status.code(), Some(0), "every one of these is survived");
    let expect = [
        ("sensor_bias", None),
        ("sensor_noise", None),
        ("latency_spike", None),
        ("non_finite_torque", Some("sample_rejected (plant)")),
        ("non_finite_state", Some("sample_rejected (controller)")),
        ("controller_stall", Some("stalled (controller)")),
    ];
    for (i, (kind, by)) in expect.iter().enumerate() {
        let row = fault_row(&rig, i);
        assert_eq!(row["kind"], *kind);
        let injected = row["injected_at_s"].as_f64().unwrap_or(f64::NAN);
        let at = [0.5, 1.0, 1.5, 2.0, 2.5, 3.0][i];
        assert!((injected - at).abs() < 0.05, "{kind} injected at {injected}");
        match by {
            Some(by) => assert_eq!(row["detected_by"], *by, "{row}"),
            None => assert_eq!(row["outcome"], "absorbed", "{row}"),
        }
    }
    // What the controller saw: φ jumps by the bias at the window's edges.
    let (cols, rows) = csv(&rig, "state.csv");
    let (t, phi) = (col(&cols, "t_s"), col(&cols, "phi_rad"));
    let at = |s: f64| rows.iter().find(|r| r[t] >= s).map(|r| r[phi]).unwrap();
    assert!((at(0.5001) - at(0.4985) - 0.05).abs() < 0.005);
    // The spike shows in the achieved delay: τ + 4 ms at most, never less than τ.
    let delay = &rig.summary()["timing"]["plant"]["achieved_delay"];
    assert!(delay["max_ns"].as_u64().unwrap() >= 13_900_000, "{delay}");
    assert!(delay["min_ns"].as_u64().unwrap() >= 9_990_000, "{delay}");
    // The NaN torques never acted.
    let u = col(&cols, "applied_torque_nm");
    assert!(rows.iter().all(|r| r[u].is_finite()));
}

#[test]
fn lost_commands_or_states_end_in_a_safe_state_named_by_cause() {
    let _turn = turn();
    // A silent plant is still one when the samples pace the controller (`trigger = "sample"`).
    let cases = [
        ("drop_commands", "controller", "controller_lost (plant)", "clock"),
        ("drop_state", "plant", "plant_lost (controller)", "clock"),
        ("drop_state", "plant", "plant_lost (controller)", "sample"),
    ];
    for (kind, blamed, by, trigger) in cases {
        let rig = TestRig::with_extra(
            &format!("lost_{kind}_{trigger}"),
            &format!("[[faults]]\nkind = \"{kind}\"\nat_s = 1.0\nfor_s = 0.5\n"),
        );
        let case = format!("{kind}, trigger = {trigger}");
        let trigger_set = format!("controller.trigger={trigger}");
        let mut child = rig.spawn(&[
            "rig.duration_s=4",
            "plant.controller_timeout_s=0.05",
            "controller.plant_timeout_s=0.05",
            &trigger_set,
        ]);
        let status = wait_with_limit(&mut child, Duration::from_secs(40));
        assert_eq!(status.code(), Some(3), "{case}");
        let judged = verdict(&rig);
        assert_eq!(failure(&rig), (blamed.into(), "silent".into()), "{case}: {judged}");
        let row = fault_row(&rig, 0);
        assert_eq!(row["detected_by"], by, "{row}");
        let detected = row["detected_at_s"].as_f64().unwrap();
        assert!((1.04..1.2).contains(&detected), "{case}: detected at {detected}");
        assert!(row["safe_state_at_s"].as_f64().is_some(), "{row}");
    }
}

#[test]
fn a_frozen_sensor_stops_the_controller() {
    let _turn = turn();
    let rig = TestRig::with_extra(
        "frozen",
        "[[faults]]\nkind = \"frozen_sensor\"\nat_s = 1.0\nfor_s = 1.0\n",
    );
    let mut child = rig.spawn(&["rig.duration_s=4", "plant.controller_timeout_s=0.05"]);
    let status = wait_with_limit(&mut child, Duration::from_secs(40));
    assert_eq!(status.code(), Some(3));
    assert_eq!(failure(&rig), ("plant".into(), "frozen_sensor".into()));
    let row = fault_row(&rig, 0);
    assert_eq!(row["detected_by"], "frozen_sensor (controller)");
    let detected = row["detected_at_s"].as_f64().unwrap();
    assert!((1.015..1.1).contains(&detected), "detected at {detected}");
    assert!(row["safe_state_at_s"].as_f64().unwrap() > detected, "then zero torque");
}

#[test]
fn a_frozen_controller_is_blamed_not_the_plant_that_reported_it() {
    let _turn = turn();
    let rig = TestRig::with_extra(
        "sigstop",
        "[[faults]]\nkind = \"kill\"\nat_s = 1.0\nservice = \"controller\"\nsignal = \"STOP\"\n",
    );
    let mut child = rig.spawn(&["rig.duration_s=6", "plant.controller_timeout_s=0.05"]);
    let status = wait_with_limit(&mut child, Duration::from_secs(60));
    assert_eq!(status.code(), Some(3));
    let f = &verdict(&rig)["failure"];
    assert_eq!(f["service"], "controller", "{f}");
    assert_eq!(f["how"], "stalled", "{f}");
    assert!(f["detail"].as_str().unwrap().contains("SIGSTOP"), "{f}");
    let timeline = verdict(&rig)["timeline"].to_string();
    assert!(timeline.contains("zero torque latched"), "{timeline}");
    let report = std::fs::read_to_string(rig.out().join("report.md")).unwrap();
    assert!(
        report.contains("## Verdict") && report.contains("the controller was stopped"),
        "{report}"
    );
}

#[test]
fn a_full_disk_stops_the_rig_and_leaves_readable_files_and_a_summary() {
    if twip_common::shm::euid() != 0 {
        // Mounting a small filesystem needs root (CI runs as root); the recording-failure path
        // is covered there.
        eprintln!("skipped: not root");
        return;
    }
    let _turn = turn();
    let rig = TestRig::new("diskfull");
    let mount = tempfile::tempdir().unwrap();
    let mounted = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=48m", "tmpfs"])
        .arg(mount.path())
        .status()
        .is_ok_and(|s| s.success());
    if !mounted {
        // Root without CAP_SYS_ADMIN (a container): no small filesystem to fill.
        eprintln!("skipped: cannot mount a tmpfs here");
        return;
    }
    let out_dir = mount.path().join("run");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_twip-rig"))
        .arg("launch")
        .arg(rig.config())
        .args(rig.sets(&["rig.duration_s=20", &format!("rig.out_dir=\"{}\"", out_dir.display())]))
        .spawn()
        .unwrap();
    // Once recording, fill the disk to about 2.5 MB short (the preflight saw enough room): the
    // monitor stops below 3 MiB, before any write fails.
    let events = out_dir.join("events.csv");
    let deadline = Instant::now() + Duration::from_secs(20);
    while !std::fs::read_to_string(&events).is_ok_and(|t| t.lines().count() > 1) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    let free = {
        let out = std::process::Command::new("df")
            .args(["--output=avail", "-B1"])
            .arg(mount.path())
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .nth(1)
            .unwrap()
            .trim()
            .parse::<u64>()
            .unwrap()
    };
    std::fs::write(mount.path().join("filler"), vec![0u8; (free - 2_500_000) as usize]).unwrap();
    let status = wait_with_limit(&mut child, Duration::from_secs(60));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("summary.json")).unwrap()).unwrap();
    let mcap_ok = std::fs::read(out_dir.join("run.mcap"))
        .ok()
        .is_some_and(|b| mcap::read::footer(&b).is_ok() && mcap::read::Summary::read(&b).is_ok_and(|s| s.is_some()));
    let _ = std::process::Command::new("umount").arg(mount.path()).status();
    assert_eq!(status.code(), Some(3));
    assert_eq!(summary["verdict"]["failure"]["how"], "recording_failed", "{summary}");
    let error = summary["recording_error"].as_str().unwrap_or("");
    assert!(error.contains("nearly full") && error.contains("bytes free"), "{error}");
    assert!(mcap_ok, "run.mcap is finished with its summary and index");
    let safe = summary["verdict"]["timeline"].to_string();
    assert!(safe.contains("stopped: zero torque"), "{safe}");
}
