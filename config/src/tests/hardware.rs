//! `[plant.hardware]`, `[plant.hardware.can]` and `[emulator]`: ranges, the rules between their
//! keys, and who is blamed.

use super::{assert_blamed, error_text, load};
use crate::hardware::{CanInterface, CanMotors};

#[test]
fn bad_hardware_values_from_set_blame_the_set() {
    let can = "[plant.hardware]\nprofile = \"can\"\n";
    assert_blamed(&[
        (
            "",
            &["plant.hardware.baud=5"],
            "--set plant.hardware.baud=5: key `plant.hardware.baud` = 5 is out of range",
        ),
        (
            "[plant.hardware]\nbaud = 5\n",
            &[],
            "test.toml: key `plant.hardware.baud`",
        ),
        // A driver's own check, and a rule between keys: the --set of either key is blamed.
        (
            can,
            &["plant.hardware.can.node_ids=[0, 64]"],
            "--set plant.hardware.can.node_ids=[0, 64]: key `plant.hardware.can.node_ids`",
        ),
        (
            can,
            &["plant.hardware.can.heartbeat_rate_hz=10"],
            "--set plant.hardware.can.heartbeat_rate_hz=10: key `plant.hardware.can.heartbeat_timeout_s`",
        ),
        (
            "",
            &["emulator.fault_node=2"],
            "--set emulator.fault_node=2: key `emulator.fault_node` = 2",
        ),
    ]);
}

#[test]
fn bad_hardware_values_name_the_key_and_the_range() {
    // (file, overrides, words the message must contain)
    let can = "[plant.hardware]\nprofile = \"can\"\n";
    let cases: &[(&str, &[&str], &[&str])] = &[
        (
            "",
            &["plant.hardware.wheel_radius_m=0"],
            &["plant.hardware.wheel_radius_m", "[0.001, 10] m"],
        ),
        (
            "",
            &["plant.hardware.gear_ratio=0"],
            &["plant.hardware.gear_ratio", "[0.001, 10000]"],
        ),
        (
            "",
            &["plant.hardware.counts_per_rev=0"],
            &["plant.hardware.counts_per_rev` = 0", "at least 1"],
        ),
        (
            "",
            &["plant.hardware.direction=[1, 0]"],
            &["plant.hardware.direction[1]", "+1 or -1"],
        ),
        (
            "",
            &["plant.hardware.torque_limit_nm=[1, -1]"],
            &["plant.hardware.torque_limit_nm[1]", "[0, 10000] N·m"],
        ),
        (
            "",
            &["plant.hardware.slew_nm_per_s=0"],
            &["plant.hardware.slew_nm_per_s", "[0.001, 1e9]"],
        ),
        (
            "",
            &["plant.hardware.arm_angle_rad=1"],
            &["plant.hardware.arm_angle_rad", "(0, plant.fall_angle_rad] rad"],
        ),
        (
            "",
            &["plant.hardware.arm_hold_s=61"],
            &["plant.hardware.arm_hold_s", "[0, 60] s"],
        ),
        (
            "",
            &["plant.hardware.watchdog_ms=0"],
            &["plant.hardware.watchdog_ms", "1..=1000 ms"],
        ),
        (
            "",
            &["plant.hardware.stale_timeout_s=0"],
            &["plant.hardware.stale_timeout_s", "[0.001, 10] s"],
        ),
        (
            "",
            &["plant.hardware.max_wheel_rate_rad_s=0.5"],
            &["plant.hardware.max_wheel_rate_rad_s", "[1, 100000] rad/s"],
        ),
        (
            "",
            &["plant.hardware.imu.up_axis=\"y\""],
            &["plant.hardware.imu.up_axis` = y", "three different axes"],
        ),
        (
            "",
            &["plant.hardware.imu.sign=0"],
            &["plant.hardware.imu.sign", "+1 or -1"],
        ),
        (
            "",
            &["plant.hardware.imu.pitch_offset_rad=2"],
            &["plant.hardware.imu.pitch_offset_rad", "[-1, 1] rad"],
        ),
        (
            "",
            &["emulator.wheel_rate_hz=0"],
            &["emulator.wheel_rate_hz", "1..=10000 Hz"],
        ),
        (
            "",
            &["emulator.gyro_bias_rad_s=-11"],
            &["emulator.gyro_bias_rad_s", "[0, 10]"],
        ),
        (
            "",
            &["emulator.clock_drift_ppm=2000"],
            &["emulator.clock_drift_ppm", "[-1000, 1000] ppm"],
        ),
        (
            "",
            &["emulator.fault_node=2"],
            &["emulator.fault_node", "0 (left) or 1 (right)"],
        ),
        (
            "",
            &["emulator.fault=\"node-lost\""],
            &["emulator.fault` = NodeLost", "plant.hardware.profile = \"can\""],
        ),
        (
            can,
            &["plant.hardware.can.interface=\"can0\""],
            &["plant.hardware.can.interface", "slcan:<serial port>"],
        ),
        (
            can,
            &["plant.hardware.can.bit_rate=800000"],
            &["plant.hardware.can.bit_rate` = 800000", "in the canable dialect"],
        ),
        (
            can,
            &[
                "plant.hardware.can.interface=\"socketcan:can0\"",
                "plant.hardware.can.bit_rate=5000",
            ],
            &["plant.hardware.can.bit_rate", "10000..=1000000 bit/s (classic CAN)"],
        ),
        (
            can,
            &["plant.hardware.can.slcan_baud=10"],
            &["plant.hardware.can.slcan_baud", "1200..=12000000"],
        ),
        (
            can,
            &["plant.hardware.can.heartbeat_timeout_s=0.02"],
            &[
                "plant.hardware.can.heartbeat_timeout_s",
                "two heartbeat periods",
                "0.04 s",
            ],
        ),
        (
            can,
            &["plant.hardware.can.vel_limit_turn_s=10"],
            &["plant.hardware.can.vel_limit_turn_s", "or neither"],
        ),
        (
            can,
            &[
                "plant.hardware.can.protocol=\"mit\"",
                "plant.hardware.can.mit_model=\"AK1\"",
            ],
            &["plant.hardware.can.mit_model", "AK80-9", "mit_ranges"],
        ),
        (
            can,
            &["plant.hardware.can.protocol=\"mit\""],
            &[
                "plant.hardware.torque_limit_nm",
                "torque range of plant.hardware.can.mit_model = \"AK80-9\"",
            ],
        ),
        (
            can,
            &["plant.hardware.can.encoder_rate_hz=10000"],
            &["plant.hardware.can.bit_rate` = 1000000", "a bus load of at most"],
        ),
        (
            can,
            &[
                "plant.hardware.can.protocol=\"moteus\"",
                "plant.hardware.can.interface=\"slcan:/dev/ttyACM1\"",
            ],
            &[
                "plant.hardware.can.interface",
                "CAN-FD",
                "fdcanusb:",
                "classic CAN only",
            ],
        ),
        (
            can,
            &[
                "plant.hardware.can.protocol=\"moteus\"",
                "plant.hardware.can.data_bit_rate=500000",
            ],
            &["plant.hardware.can.data_bit_rate", "1000000..=8000000"],
        ),
        (
            can,
            &[
                "plant.hardware.can.protocol=\"moteus\"",
                "plant.hardware.can.moteus_watchdog_s=0",
            ],
            &["plant.hardware.can.moteus_watchdog_s", "[0.001, 32.767] s"],
        ),
        (
            can,
            &[
                "plant.hardware.can.protocol=\"moteus\"",
                "plant.hardware.can.node_ids=[1, 200]",
            ],
            &["plant.hardware.can.node_ids", "1..=127"],
        ),
        (
            can,
            &[
                "plant.hardware.can.protocol=\"moteus\"",
                "plant.hardware.can.bit_rate=500000",
                "plant.hardware.can.data_bit_rate=2000000",
            ],
            &["plant.hardware.can.bit_rate", "99.6 %", "data_bit_rate"],
        ),
    ];
    for (text, overrides, words) in cases {
        let message = error_text(text, overrides);
        assert!(message.starts_with("--set "), "{overrides:?}: {message}");
        for w in *words {
            assert!(message.contains(w), "{text:?} {overrides:?}: {message:?} lacks {w:?}");
        }
    }
}

#[test]
fn hardware_defaults_validate_for_both_profiles() {
    let serial = match load("[plant]\nbackend = \"hardware\"\n", &[]) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    assert!(serial.hardware.can.is_none());
    assert_eq!(serial.hardware.port, std::path::Path::new("/dev/ttyACM0"));
    // The CAN profile with the emulator: the bridge talks to the emulated adapter beside its link.
    let can = match load(
        "[plant]\nbackend = \"hardware\"\n[plant.hardware]\nprofile = \"can\"\n[emulator]\nenabled = true\n",
        &["emulator.fault=\"bus-off\""],
    ) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    let profile = can.hardware.can.as_ref().map(|p| (&p.interface, p.motors));
    assert!(
        matches!(profile, Some((CanInterface::Slcan(link), CanMotors::Odrive(..))) if link.ends_with("twip-emulator.can")),
        "{profile:?}"
    );
    assert!(can.hardware.emulator.imu_only);
    assert_eq!(can.hardware.bridge.link.torque.direction, [1.0, 1.0]);
    assert!(can.hardware.can_fault.is_some());
    // moteus: an fdcanusb by default, the emulator's beside its link.
    let moteus = |e: &str| {
        load(
            &format!("[plant]\nbackend = \"hardware\"\n[plant.hardware]\nprofile = \"can\"\n[plant.hardware.can]\nprotocol = \"moteus\"\n[emulator]\nenabled = {e}\n"),
            &[],
        )
        .unwrap_or_else(|err| panic!("{err}"))
    };
    let hw = moteus("false").hardware.can.unwrap_or_else(|| panic!("no CAN profile"));
    assert_eq!(hw.interface, CanInterface::Fdcanusb("/dev/ttyACM0".into()));
    assert!(matches!(hw.motors, CanMotors::Moteus(c, _) if c.ids == [1, 2] && c.watchdog_ns == 50_000_000));
    assert_eq!(hw.data_bit_rate, 5_000_000);
    let emulated = moteus("true").hardware.can.unwrap_or_else(|| panic!("no CAN profile"));
    assert!(
        matches!(&emulated.interface, CanInterface::Fdcanusb(link) if link.ends_with("twip-emulator.can")),
        "{:?}",
        emulated.interface
    );
}
