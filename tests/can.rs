//! The CAN profile without hardware: the paper's controller balancing the emulated robot (IMU on
//! the serial link, two ODrives or two MIT motors on an emulated 1 Mbit/s bus behind an SLCAN
//! adapter, or two moteus on a 1 / 5 Mbit/s CAN-FD bus behind an fdcanusb) in process on a
//! simulated clock (repeatable, not timed); the faults that must
//! disarm; and `twip-rig emulate` + `hw probe --can` through real pseudo-terminals.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

mod common;

use std::process::Command;
use twip_bridge::arming::DisarmReason;
use twip_bridge::can::DriveFault;
use twip_bridge::can::bus::CanFault;
use twip_bridge::can::loopback::{self, CanLoopbackConfig, CanLoopbackReport};
use twip_bridge::can::mit::MitMotors;
use twip_bridge::can::moteus::MoteusMotors;
use twip_bridge::can::odrive::OdriveMotors;
use twip_bridge::can::slcan::ReplyStyle;
use twip_config::Scenario;
use twip_config::hardware::CanMotors;
use twip_controller::{Controller, Design, Measurement};

const MS: u64 = 1_000_000;

/// The paper's scenario with its motors on CAN, `protocol` and these further overrides.
fn can_scenario(protocol: &str, extra: &[&str]) -> Scenario {
    let mut sets = vec![
        "plant.hardware.profile=\"can\"".to_string(),
        format!("plant.hardware.can.protocol=\"{protocol}\""),
        // ±65 N·m: the paper's 50 N·m per wheel fits (AK80-9's ±18 would not).
        "plant.hardware.can.mit_model=\"AK10-9\"".to_string(),
    ];
    if protocol == "moteus" {
        // CAN-FD: an fdcanusb (the emulator replaces the path with its own link).
        sets.push("plant.hardware.can.interface=\"fdcanusb:/dev/ttyACM1\"".to_string());
    }
    sets.extend(extra.iter().map(|s| s.to_string()));
    Scenario::paper().with_overrides(&sets).unwrap()
}

/// The bridge and the CAN robot of `scenario`, driven by the paper's controller (silent after
/// `silent_after` commands if given), with `faults` after the motion start.
fn can_run(scenario: &Scenario, faults: Vec<(u64, CanFault)>, duration_ns: Option<u64>) -> CanLoopbackReport {
    let hw = &scenario.hardware;
    let can = hw.can.as_ref().expect("the CAN profile");
    let mut robot = can.emulator_config(hw.emulator);
    robot.reply_style = ReplyStyle::Lawicel;
    let config = CanLoopbackConfig {
        bridge: hw.bridge,
        robot,
        control_period_ns: scenario.period_ns,
        duration_ns: duration_ns.unwrap_or(scenario.duration_ns),
        start_margin_ns: 50 * MS,
        controller_timeout_ns: scenario.realtime.controller_timeout_ns,
        faults,
        arm_timeout_ns: 5_000 * MS,
    };
    let design = Design::new(scenario.design).unwrap();
    let mut controller: Option<Controller> = None;
    let law = scenario.law;
    let step = move |sampled_ns, state, now| {
        let c = controller.get_or_insert_with(|| Controller::new(design.clone(), law, now));
        Some(c.step(&Measurement { sampled_ns, state }, now).torque_nm)
    };
    match can.motors {
        CanMotors::Odrive(c, _) => loopback::run(&config, OdriveMotors::new(c).unwrap(), can.emulated_drives(), step),
        CanMotors::Mit(c, _) => loopback::run(&config, MitMotors::new(c).unwrap(), can.emulated_drives(), step),
        CanMotors::Moteus(c, _) => loopback::run(&config, MoteusMotors::new(c).unwrap(), can.emulated_drives(), step),
    }
}

fn balances_like_lockstep(protocol: &str) {
    let scenario = can_scenario(protocol, &[]);
    let lockstep = twip_lockstep::sim::run(&scenario).unwrap().summary;
    let r = can_run(&scenario, Vec::new(), None);
    assert_eq!(
        r.run.disarmed.map(|d| d.0),
        Some(DisarmReason::Finished),
        "{:?}",
        r.run.disarmed
    );
    assert!(!r.run.fell);
    assert_eq!(r.run.bad_frames, 0);
    assert_eq!(r.adapter.bad_lines + r.fdcanusb.other, 0);
    assert_eq!(r.adapter.errors + r.fdcanusb.err, 0, "the adapter refused frames");
    eprintln!(
        "{protocol}: max |φ| {:.6} rad (lockstep {:.6}), final x {:.4} m, bus {:.1} % busy",
        r.run.max_abs_phi(),
        lockstep.phi_max_rad,
        r.run.final_x(),
        r.bus_load * 100.0
    );
    common::assert_agrees_with_lockstep(protocol, r.run.max_abs_phi(), r.run.final_x(), &lockstep);
    // The drives were driven, and stopped at the end.
    assert!(r.run.max_applied_nm > 0.1, "{}", r.run.max_applied_nm);
    assert!(r.run.zero_torque_after_ns.is_some());
}

#[test]
fn the_paper_scenario_balances_on_the_emulated_odrive_pair_like_lockstep() {
    let _turn = common::turn();
    balances_like_lockstep("odrive-0.6");
}

#[test]
fn the_paper_scenario_balances_on_the_emulated_mit_pair_like_lockstep() {
    let _turn = common::turn();
    balances_like_lockstep("mit");
}

#[test]
fn the_paper_scenario_balances_on_the_emulated_moteus_pair_like_lockstep() {
    let _turn = common::turn();
    balances_like_lockstep("moteus");
    // Every command frame is CAN-FD through the fdcanusb, each answered OK.
    let r = can_run(&can_scenario("moteus", &[]), Vec::new(), Some(500 * MS));
    let c = r.fdcanusb;
    assert!(c.frames > 0 && c.ok > 0 && c.err == 0 && c.ok <= r.frames_sent, "{c:?}");
}

/// A fault 0.5 s into the motion must disarm for `reason` and leave the drives at zero torque.
fn fault_disarms(protocol: &str, fault: CanFault, reason: DisarmReason, within_ns: u64) {
    let scenario = can_scenario(protocol, &[]);
    let r = can_run(&scenario, vec![(500 * MS, fault)], Some(3_000 * MS));
    let (got, at) = r.run.disarmed.expect("disarmed");
    assert_eq!(got, reason, "{protocol} {fault:?}");
    assert!(
        (500 * MS..=500 * MS + within_ns).contains(&at),
        "{protocol} {fault:?}: at {at}"
    );
    assert!(
        r.run.zero_torque_after_ns.is_some_and(|z| z <= 100 * MS),
        "{protocol} {fault:?}: zero torque after {:?}",
        r.run.zero_torque_after_ns
    );
}

#[test]
fn a_motor_error_disarms_with_a_device_fault_and_zero_torque() {
    let _turn = common::turn();
    for p in ["odrive-0.5", "odrive-0.6", "mit", "moteus"] {
        fault_disarms(
            p,
            CanFault::Drive(1, DriveFault::MotorError),
            DisarmReason::DeviceFault,
            120 * MS,
        );
    }
}

#[test]
fn a_lost_node_disarms_with_a_device_fault_and_zero_torque() {
    let _turn = common::turn();
    // ODrive: no heartbeat for heartbeat_timeout_s (0.35 s); MIT: no reply for 20 ms. The lost
    // node's own torque: zero at once (it is gone); the other one's on the disarm.
    fault_disarms(
        "odrive-0.6",
        CanFault::Drive(0, DriveFault::Lost),
        DisarmReason::DeviceFault,
        400 * MS,
    );
    fault_disarms(
        "mit",
        CanFault::Drive(0, DriveFault::Lost),
        DisarmReason::DeviceFault,
        40 * MS,
    );
    // moteus: no reply for plant.hardware.can.reply_timeout_s (20 ms).
    fault_disarms(
        "moteus",
        CanFault::Drive(0, DriveFault::Lost),
        DisarmReason::DeviceFault,
        40 * MS,
    );
}

#[test]
fn a_moteus_watchdog_timeout_disarms_with_its_fault_named() {
    use twip_bridge::motors::MotorHealth;
    let _turn = common::turn();
    // The right controller's watchdog fires (as if the commands had stopped reaching it): it
    // latches the position timeout mode (11); the host hears it in the next reply, stops both,
    // and names it: kind 4 (timeout) of wheel 1.
    let scenario = can_scenario("moteus", &[]);
    let r = can_run(
        &scenario,
        vec![(500 * MS, CanFault::Drive(1, DriveFault::Timeout))],
        Some(3_000 * MS),
    );
    let (reason, at) = r.run.disarmed.expect("disarmed");
    assert_eq!(reason, DisarmReason::DeviceFault);
    assert!((500 * MS..=510 * MS).contains(&at), "at {at}");
    assert_eq!(r.final_health, Some(MotorHealth::Fault(0x41)));
    assert!(r.run.zero_torque_after_ns.is_some_and(|z| z <= 20 * MS));
}

#[test]
fn bus_off_disarms_with_its_own_reason_and_the_drives_stop_on_their_watchdogs() {
    let _turn = common::turn();
    // The adapter refuses every frame (BEL): the host sees three refusals and disarms; the
    // drives hear nothing more and stop on their own timeouts (ODrive watchdog 50 ms, MIT 25 ms).
    // moteus: the fdcanusb answers ERR; the controllers time out after moteus_watchdog_s (50 ms).
    for p in ["odrive-0.6", "mit", "moteus"] {
        fault_disarms(p, CanFault::BusOff, DisarmReason::BusOff, 10 * MS);
    }
}

#[test]
fn the_can_profile_is_refused_above_70_percent_bus_load() {
    let err = Scenario::paper()
        .with_overrides(&[
            "plant.hardware.profile=\"can\"".into(),
            "plant.hardware.can.bit_rate=500000".into(),
        ])
        .unwrap_err()
        .to_string();
    // By hand (ISO 11898-1 lengths with worst-case stuffing: 4 data bytes 95 bits, 8 bytes 135,
    // an RTR 55): per axis a Set_Input_Torque and an encoder estimate every ms, a heartbeat
    // every 20 ms, and the 0.6 torque check (Get_Torques RTR + answer) every 50 ms:
    // 2 × (95 000 + 135 000 + 135 × 50 + 190 × 20) = 481 100 bit/s, 96.2 % of 500 kbit/s.
    assert!(
        err.contains("plant.hardware.can.bit_rate") && err.contains("96.2 %"),
        "{err}"
    );
    let ok = can_scenario("odrive-0.6", &[]);
    let load = ok.hardware.can.as_ref().unwrap().bus_load;
    assert!((load - 0.4811).abs() < 1e-6, "{load}");
    // MIT at 1 kHz: 2 × (135 + 135) × 1000 = 540 000 bit/s of 1 Mbit/s.
    let mit = can_scenario("mit", &[]).hardware.can.unwrap().bus_load;
    assert!((mit - 0.54).abs() < 1e-9, "{mit}");
    // moteus at 1 kHz on CAN-FD (ISO 11898-1:2015 lengths, worst-case stuffing): the 32-byte
    // command with an extended id is 56 bits at 1 Mbit/s and 360 at 5 Mbit/s (128 µs), the
    // 24-byte reply 33 + 280 bits (89 µs): 2 × 217 µs per ms = 43.4 %. At 500 k / 2 M each
    // period takes 996 µs: refused.
    let moteus = can_scenario("moteus", &[]).hardware.can.unwrap().bus_load;
    assert!((moteus - 0.434).abs() < 1e-9, "{moteus}");
    let err = Scenario::paper()
        .with_overrides(&[
            "plant.hardware.profile=\"can\"".into(),
            "plant.hardware.can.protocol=\"moteus\"".into(),
            "plant.hardware.can.interface=\"fdcanusb:/dev/ttyACM0\"".into(),
            "plant.hardware.can.bit_rate=500000".into(),
            "plant.hardware.can.data_bit_rate=2000000".into(),
        ])
        .unwrap_err()
        .to_string();
    assert!(err.contains("99.6 %") && err.contains("data_bit_rate"), "{err}");
}

#[test]
fn can_keys_are_validated_by_name() {
    let err = |sets: &[&str]| {
        let mut all = vec!["plant.hardware.profile=\"can\"".to_string()];
        all.extend(sets.iter().map(|s| s.to_string()));
        Scenario::paper().with_overrides(&all).unwrap_err().to_string()
    };
    assert!(err(&["plant.hardware.can.interface=\"can0\""]).contains("plant.hardware.can.interface"));
    assert!(err(&["plant.hardware.can.protocol=\"canopen\""]).contains("plant.hardware.can.protocol"));
    assert!(err(&["plant.hardware.can.bit_rate=800000"]).contains("plant.hardware.can.bit_rate"));
    assert!(err(&["plant.hardware.can.node_ids=[3, 3]"]).contains("plant.hardware.can.node_ids"));
    assert!(err(&["plant.hardware.can.node_ids=[0, 64]"]).contains("plant.hardware.can.node_ids"));
    let mit = err(&[
        "plant.hardware.can.protocol=\"mit\"",
        "plant.hardware.can.mit_model=\"AK99\"",
    ]);
    assert!(
        mit.contains("plant.hardware.can.mit_model") && mit.contains("AK80-9"),
        "{mit}"
    );
    // The paper's 50 N·m per wheel is beyond an AK80-9's ±18 N·m.
    let mit = err(&["plant.hardware.can.protocol=\"mit\""]);
    assert!(mit.contains("plant.hardware.torque_limit_nm"), "{mit}");
    assert!(err(&["emulator.fault=\"bus-off\"", "plant.hardware.profile=\"serial\""]).contains("emulator.fault"));
    // moteus: CAN-FD needs an FD interface; its own keys by name.
    let slcan = err(&[
        "plant.hardware.can.protocol=\"moteus\"",
        "plant.hardware.can.interface=\"slcan:/dev/ttyACM0\"",
    ]);
    assert!(
        slcan.contains("plant.hardware.can.interface") && slcan.contains("fdcanusb:"),
        "{slcan}"
    );
    let m = |k: &str| {
        err(&[
            "plant.hardware.can.protocol=\"moteus\"",
            "plant.hardware.can.interface=\"fdcanusb:/dev/ttyACM0\"",
            k,
        ])
    };
    assert!(m("plant.hardware.can.data_bit_rate=10000000").contains("plant.hardware.can.data_bit_rate"));
    assert!(m("plant.hardware.can.moteus_watchdog_s=40").contains("plant.hardware.can.moteus_watchdog_s"));
    let ids = m("plant.hardware.can.node_ids=[0, 2]");
    assert!(
        ids.contains("plant.hardware.can.node_ids") && ids.contains("1..=127"),
        "{ids}"
    );
    // S7 is 800 kbit/s on a Lawicel adapter.
    let s = Scenario::paper()
        .with_overrides(&[
            "plant.hardware.profile=\"can\"".into(),
            "plant.hardware.can.dialect=\"lawicel\"".into(),
            "plant.hardware.can.bit_rate=800000".into(),
            "plant.hardware.can.encoder_rate_hz=200".into(),
        ])
        .unwrap();
    assert_eq!(s.hardware.can.unwrap().bit_rate, 800_000);
}

#[test]
fn the_socketcan_path_says_what_the_kernel_lacks() {
    let probe = Command::new(env!("CARGO_BIN_EXE_twip-rig"))
        .args([
            "hw",
            "probe",
            "-c",
            "launch.toml",
            "--seconds",
            "0.2",
            "--can",
            "socketcan:can0",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&probe.stderr);
    assert!(!probe.status.success());
    // This machine's kernel has no AF_CAN; a kernel with it but no can0 says so instead.
    assert!(
        (stderr.contains("no CAN sockets") && stderr.contains("can_raw") && stderr.contains("slcan:"))
            || stderr.contains("no such interface"),
        "{stderr}"
    );
}

#[test]
fn probe_lists_both_nodes_of_an_emulated_bus() {
    let _turn = common::turn();
    for (protocol, expect) in [
        ("odrive-0.6", ["ODrive node 0", "ODrive node 1"]),
        ("mit", ["MIT motor id 1", "MIT motor id 2"]),
        ("moteus", ["moteus id 1: ", "moteus id 2: "]),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let link = dir.path().join("tty");
        let sets = vec![
            "plant.hardware.profile=\"can\"".to_string(),
            format!("plant.hardware.can.protocol=\"{protocol}\""),
            "plant.hardware.can.mit_model=\"AK10-9\"".to_string(),
        ];
        let exe = std::path::Path::new(env!("CARGO_BIN_EXE_twip-rig"));
        let mut emulator =
            twip_bridge_service::emulate::spawn(exe, std::path::Path::new("launch.toml"), &sets, &link).unwrap();
        let can_link = twip_bridge_service::emulate::can_link(&link);
        let mut probe = Command::new(exe);
        probe.args(["hw", "probe", "-c", "launch.toml", "--seconds", "1"]);
        for s in &sets {
            probe.arg("--set").arg(s);
        }
        let adapter = if protocol == "moteus" { "fdcanusb" } else { "slcan" };
        let probe = probe
            .arg("--can")
            .arg(format!("{adapter}:{}", can_link.display()))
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
        for e in expect {
            assert!(stdout.contains(e), "{protocol}: {e} not in\n{stdout}");
        }
        let named = stdout
            .lines()
            .filter(|l| l.starts_with("ODrive node") || l.starts_with("MIT motor id") || l.starts_with("moteus id"))
            .collect::<Vec<_>>();
        assert_eq!(named.len(), 2, "{stdout}");
        // Each with its state (an unfed ODrive 0.5/0.6 watchdog shows as WATCHDOG_TIMER_EXPIRED:
        // the probe never feeds it).
        assert!(named.iter().all(|l| l.contains("errors ")), "{stdout}");
        if protocol == "moteus" {
            // Mode, voltage and fault, and never armed: stopped.
            assert!(
                named
                    .iter()
                    .all(|l| l.contains("mode 0 (stopped), 24.0 V") && l.contains("errors NONE")),
                "{stdout}"
            );
        }
    }
}

/// `twip-rig launch` with the emulator the launcher starts, the CAN profile and `extra` keys;
/// returns the exit status and the summary.
fn launch_can(tag: &str, seconds: f64, extra: &[&str]) -> (std::process::ExitStatus, String) {
    use std::process::Stdio;
    use std::time::Duration;
    let dir = tempfile::tempdir().unwrap();
    let rig = format!("t{}_{tag}", std::process::id());
    let out = dir.path().join("run");
    let mut sets = vec![
        format!("rig.name={rig}"),
        format!("rig.out_dir=\"{}\"", out.display()),
        format!("rig.duration_s={seconds}"),
        "rig.max_deadline_miss_fraction=1".into(),
        "plant.backend=hardware".into(),
        "emulator.enabled=true".into(),
        format!("emulator.link=\"{}\"", dir.path().join("link").display()),
        "plant.hardware.profile=\"can\"".into(),
        "plant.hardware.can.mit_model=\"AK10-9\"".into(),
        // Timing on a shared 2-core VM is not what this checks: watchdogs that only a dead
        // process trips.
        "plant.controller_timeout_s=0.5".into(),
        "controller.plant_timeout_s=0.5".into(),
        "plant.hardware.device_timeout_s=0.5".into(),
        "plant.hardware.stale_timeout_s=0.5".into(),
    ];
    sets.extend(extra.iter().map(|s| s.to_string()));
    let mut command = Command::new(env!("CARGO_BIN_EXE_twip-rig"));
    command.args(["launch", "launch.toml"]);
    for s in &sets {
        command.arg("--set").arg(s);
    }
    let mut child = command.stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let status = common::wait_with_limit(&mut child, Duration::from_secs(60));
    twip_common::transport::remove_rig_files(&rig);
    let summary = std::fs::read_to_string(out.join("summary.json")).unwrap_or_default();
    (status, summary)
}

#[test]
fn the_real_time_rig_balances_on_both_emulated_can_pairs_and_bus_off_ends_it() {
    let _turn = common::turn();
    // All real-time runs in one test: they take the machine in turn.
    for protocol in ["odrive-0.5", "mit", "moteus"] {
        let p = format!("plant.hardware.can.protocol=\"{protocol}\"");
        let (status, summary) = launch_can(&format!("can_{}", protocol.replace(['-', '.'], "")), 2.0, &[&p]);
        assert!(status.success(), "{protocol}: {status}: {summary}");
        let s: serde_json::Value = serde_json::from_str(&summary).unwrap();
        assert_eq!(s["fell"], false, "{protocol}");
        let phi_max = s["phi_max_rad"].as_f64().unwrap();
        assert!(phi_max > 0.05, "{protocol}: the emulated drives were driven");
        if protocol == "moteus" {
            // The same 2 s in lockstep: max |φ| within 10 %.
            let lockstep = twip_lockstep::sim::run(&can_scenario("moteus", &["rig.duration_s=2"]))
                .unwrap()
                .summary;
            eprintln!(
                "moteus real-time: max |φ| {phi_max:.6} rad, lockstep {:.6}",
                lockstep.phi_max_rad
            );
            assert!(
                (phi_max - lockstep.phi_max_rad).abs() <= 0.1 * lockstep.phi_max_rad,
                "moteus: max |φ| {phi_max} vs lockstep {}",
                lockstep.phi_max_rad
            );
        }
    }
    // Bus-off 1.5 s after the emulator starts (armed by then): the bridge disarms with its own
    // exit code and the rig ends with a failure.
    let (status, summary) = launch_can(
        "can_busoff",
        10.0,
        &["emulator.fault=\"bus-off\"", "emulator.fault_at_s=1.5"],
    );
    assert!(!status.success(), "{summary}");
    assert!(summary.contains("disarmed"), "{summary}");
    assert!(summary.contains("bus_off"), "the verdict names the reason: {summary}");
    // A moteus watchdog timeout 1.5 s in: the bridge hears the timeout mode and disarms as a
    // device fault.
    let (status, summary) = launch_can(
        "can_moteus_timeout",
        10.0,
        &[
            "plant.hardware.can.protocol=\"moteus\"",
            "emulator.fault=\"drive-timeout\"",
            "emulator.fault_at_s=1.5",
        ],
    );
    assert!(!status.success(), "{summary}");
    assert!(
        summary.contains("device_fault"),
        "the verdict names the reason: {summary}"
    );
}
