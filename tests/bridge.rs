//! The hardware path without hardware: the paper's controller balancing the emulated device
//! through the real byte protocol, in process on a simulated clock (repeatable, not timed), and
//! the `emulate` and `hw probe` shells through a real pseudo-terminal.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use twip_bridge::arming::DisarmReason;
use twip_bridge::core::BridgeConfig;
use twip_bridge::emulator::EmulatorConfig;
use twip_bridge::loopback::{self, LoopbackConfig};
use twip_config::Scenario;
use twip_controller::{Controller, Design, Measurement};

/// The bridge and the emulator of `scenario`, driven by the paper's controller.
fn hardware_run(scenario: &Scenario) -> loopback::LoopbackReport {
    let hw = &scenario.hardware;
    let config = LoopbackConfig {
        bridge: BridgeConfig { ..hw.bridge },
        device: EmulatorConfig { ..hw.emulator },
        control_period_ns: scenario.period_ns,
        duration_ns: scenario.duration_ns,
        start_margin_ns: 50_000_000,
        controller_timeout_ns: scenario.realtime.controller_timeout_ns,
        faults: Vec::new(),
        arm_timeout_ns: 5_000_000_000,
    };
    let design = Design::new(scenario.design).unwrap();
    let mut controller: Option<Controller> = None;
    loopback::run(&config, |sampled_ns, state, now| {
        let c = controller.get_or_insert_with(|| Controller::new(design.clone(), scenario.law, now));
        Some(c.step(&Measurement { sampled_ns, state }, now).torque_nm)
    })
}

#[test]
fn the_paper_scenario_balances_through_the_emulated_link_like_lockstep() {
    let _turn = common::turn();
    let scenario = Scenario::paper();
    let lockstep = twip_lockstep::sim::run(&scenario).unwrap().summary;
    let hw = hardware_run(&scenario);
    assert_eq!(
        hw.disarmed.map(|d| d.0),
        Some(DisarmReason::Finished),
        "{:?}",
        hw.disarmed
    );
    assert!(!hw.fell);
    assert_eq!(hw.bad_frames, 0);
    common::assert_agrees_with_lockstep("serial", hw.max_abs_phi(), hw.final_x(), &lockstep);
}

#[test]
fn emulate_and_probe_talk_through_a_pseudo_terminal() {
    let dir = tempfile::tempdir().unwrap();
    let (mut emulator, link) = start_emulator(dir.path(), &[]);
    let exe = env!("CARGO_BIN_EXE_twip-rig");
    let probe = Command::new(exe)
        .args(["hw", "probe", "-c", "launch.toml", "--seconds", "1", "--port"])
        .arg(&link)
        .output()
        .unwrap();
    let _ = emulator.kill();
    let _ = emulator.wait();
    let stdout = String::from_utf8_lossy(&probe.stdout);
    assert!(
        probe.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&probe.stderr)
    );
    assert!(
        stdout.contains("protocol 1 (compatible): IMU 1000 Hz, wheels 1000 Hz"),
        "{stdout}"
    );
    assert!(stdout.contains("φ = "), "{stdout}");
    assert!(stdout.contains(" 0 bad frames"), "{stdout}");
}

/// `twip-rig emulate` on a PTY in `dir`; returns the child and the link, once it exists.
fn start_emulator(dir: &std::path::Path, sets: &[&str]) -> (std::process::Child, std::path::PathBuf) {
    let link = dir.join("tty");
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let exe = std::path::Path::new(env!("CARGO_BIN_EXE_twip-rig"));
    let child = twip_bridge_service::emulate::spawn(exe, std::path::Path::new("launch.toml"), &sets, &link).unwrap();
    (child, link)
}

/// The full rig, the plant role played by the bridge against the emulator, for `seconds`.
fn launch_on_emulator(
    tag: &str,
    seconds: f64,
    emulator_sets: &[&str],
    extra: &[&str],
) -> (std::process::ExitStatus, String) {
    let dir = tempfile::tempdir().unwrap();
    let (mut emulator, link) = start_emulator(dir.path(), emulator_sets);
    let rig = format!("t{}_{tag}", std::process::id());
    let out = dir.path().join("run");
    let sets = [
        format!("rig.name={rig}"),
        format!("rig.out_dir=\"{}\"", out.display()),
        format!("rig.duration_s={seconds}"),
        "rig.max_deadline_miss_fraction=1".into(),
        "plant.backend=hardware".into(),
        format!("plant.hardware.port=\"{}\"", link.display()),
        // Timing on a shared 2-core VM is not what this checks: watchdogs that only a dead
        // process trips.
        "plant.controller_timeout_s=0.5".into(),
        "controller.plant_timeout_s=0.5".into(),
    ];
    let status = launch_and_wait(sets.iter().map(String::as_str).chain(extra.iter().copied()));
    let _ = emulator.kill();
    let _ = emulator.wait();
    twip_common::transport::remove_rig_files(&rig);
    let summary = std::fs::read_to_string(out.join("summary.json")).unwrap_or_default();
    (status, summary)
}

/// `twip-rig launch launch.toml --set …` with a time limit (a wedged rig fails fast).
fn launch_and_wait<'a>(sets: impl Iterator<Item = &'a str>) -> std::process::ExitStatus {
    let mut command = Command::new(env!("CARGO_BIN_EXE_twip-rig"));
    command.args(["launch", "launch.toml"]);
    for s in sets {
        command.arg("--set").arg(s);
    }
    let mut child = command.stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            return child.wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A 2 s run on the emulator with `extra` that ends well, upright, the motors driven; its summary.
fn balances_on_emulator(tag: &str, extra: &[&str]) -> serde_json::Value {
    let mut sets = vec![
        "plant.hardware.device_timeout_s=0.5",
        "plant.hardware.stale_timeout_s=0.5",
    ];
    sets.extend_from_slice(extra);
    let (status, summary) = launch_on_emulator(tag, 2.0, &[], &sets);
    assert!(status.success(), "{tag}: {status}: {summary}");
    let s: serde_json::Value = serde_json::from_str(&summary).unwrap();
    assert_eq!(s["fell"], false, "{tag}");
    assert!(
        s["phi_max_rad"].as_f64().unwrap() > 0.05,
        "{tag}: the emulated motors were driven"
    );
    s
}

#[test]
fn the_rig_runs_on_the_bridge_and_a_dropped_link_ends_it_with_a_fault() {
    let _turn = common::turn();
    // Both real-time runs in one test: they take the machine in turn.
    balances_on_emulator("hw_ok", &[]);

    // The link drops 1.5 s after the device starts (the run is armed by then): the bridge
    // disarms on the device's silence and the rig ends with a failure, not a completed run.
    let (status, summary) = launch_on_emulator(
        "hw_drop",
        10.0,
        &["emulator.fault=\"link-drop\"", "emulator.fault_at_s=1.5"],
        &[],
    );
    assert!(!status.success(), "{summary}");
    assert!(summary.contains("disarmed"), "{summary}");
}

#[test]
fn the_rig_on_the_bridge_steps_on_each_device_sample() {
    let _turn = common::turn();
    // `controller.trigger = "sample"`: the controller asleep on the bridge's state event, one
    // step per sample of the device, at the device's phase instead of the controller's grid.
    let s = balances_on_emulator("hw_sample", &["controller.trigger=sample", "controller.wake=event"]);
    // A cycle per device sample (1 kHz), about 1 ms apart, each answered soon after it was
    // published.
    let controller = &s["timing"]["controller"];
    let cycles = controller["cycles"].as_u64().unwrap() + controller["skipped_cycles"].as_u64().unwrap();
    assert!((1_800..=2_100).contains(&cycles), "{controller}");
    let period = controller["period"]["p50_ns"].as_u64().unwrap();
    assert!((800_000..=1_200_000).contains(&period), "{controller}");
    assert!(
        controller["wake_lateness"]["p50_ns"].as_u64().unwrap() < 500_000,
        "{controller}"
    );
    let torques = s["samples"]["torque"].as_u64().unwrap();
    assert!(
        torques + 100 >= controller["cycles"].as_u64().unwrap(),
        "{torques} commands: {controller}"
    );
}

#[test]
fn with_no_injected_delay_the_bridge_takes_each_command_between_its_ticks() {
    let _turn = common::turn();
    // τ = 0 (the hardware's own delay only): the bridge looks for the command of each sample it
    // published between its ticks, and sends it as soon as it comes.
    let s = balances_on_emulator(
        "hw_tau0",
        &[
            "controller.trigger=sample",
            "controller.wake=event",
            "plant.input_delay_s=0",
        ],
    );
    let plant = &s["timing"]["plant"];
    let acted = plant["achieved_delay"]["count"].as_u64().unwrap();
    let torques = s["samples"]["torque"].as_u64().unwrap();
    // Every command acted (one per sample, 2 s at 1 kHz), none was left for a later one.
    assert!(
        torques > 1_500 && acted + 50 >= torques,
        "{acted} of {torques} acted: {plant}"
    );
}

#[test]
fn hardware_keys_are_validated_by_name() {
    let err = |set: &str| {
        Scenario::paper()
            .with_overrides(&[set.to_string()])
            .unwrap_err()
            .to_string()
    };
    assert!(err("plant.hardware.direction=[1, 0]").contains("plant.hardware.direction[1]"));
    assert!(err("plant.hardware.watchdog_ms=0").contains("plant.hardware.watchdog_ms"));
    assert!(err("plant.hardware.imu.up_axis=\"y\"").contains("three different axes"));
    assert!(err("plant.backend=\"motors\"").contains("plant.backend"));
    assert!(err("emulator.imu_rate_hz=0").contains("emulator.imu_rate_hz"));
    let s = Scenario::paper()
        .with_overrides(&["emulator.enabled=true".into(), "plant.backend=hardware".into()])
        .unwrap();
    assert_eq!(s.hardware.port, s.hardware.emulator_link);
}

#[test]
fn the_full_rig_balances_the_paper_scenario_on_the_emulator_the_launcher_starts() {
    let _turn = common::turn();
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("emulator-link");
    let out = dir.path().join("run");
    let rig = format!("t{}_hw_enabled", std::process::id());
    let sets = [
        format!("rig.name={rig}"),
        format!("rig.out_dir=\"{}\"", out.display()),
        "rig.max_deadline_miss_fraction=1".into(),
        "plant.backend=hardware".into(),
        "emulator.enabled=true".into(),
        format!("emulator.link=\"{}\"", link.display()),
        "plant.controller_timeout_s=0.5".into(),
        "controller.plant_timeout_s=0.5".into(),
        "plant.hardware.device_timeout_s=0.5".into(),
        "plant.hardware.stale_timeout_s=0.5".into(),
    ];
    let status = launch_and_wait(sets.iter().map(String::as_str));
    twip_common::transport::remove_rig_files(&rig);
    let summary = std::fs::read_to_string(out.join("summary.json")).unwrap_or_default();
    assert!(status.success(), "{status}: {summary}");
    let s: serde_json::Value = serde_json::from_str(&summary).unwrap();
    assert_eq!(s["fell"], false);
    assert!(
        s["phi_max_rad"].as_f64().unwrap() > 0.05,
        "the emulated motors were driven"
    );
    assert!(!link.exists(), "the emulator was stopped and removed its link");
}
