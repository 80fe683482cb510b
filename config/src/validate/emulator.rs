//! `[emulator]`: the emulated microcontroller, built like the configured robot so that the two
//! agree by construction.

use crate::checker::{Checker, closed};
use crate::error::ConfigError;
use crate::schema::{EmulatorSection, FaultName, HardwareSection};
use twip_bridge::can::DriveFault;
use twip_bridge::can::bus::CanFault;
use twip_bridge::core::BridgeConfig;
use twip_bridge::emulator::{EmulatorConfig, Fault};
use twip_plant::PlantConfig;
use twip_shared_types::{TimeNs, seconds_to_ns};

/// The `[emulator]` keys, each on its own.
pub(super) fn check(check: &Checker<'_>, e: &EmulatorSection) -> Result<(), ConfigError> {
    let key = |k: &str| format!("emulator.{k}");
    for (k, rate) in [("imu_rate_hz", e.imu_rate_hz), ("wheel_rate_hz", e.wheel_rate_hz)] {
        check.within(&key(k), rate, 1..=10_000, "1..=10000 Hz")?;
    }
    #[rustfmt::skip]
    let ranges = [
        ("emulator.gyro_noise_rad_s", e.gyro_noise_rad_s, closed(0.0, 10.0), "[0, 10]"),
        ("emulator.gyro_bias_rad_s", e.gyro_bias_rad_s.abs(), closed(0.0, 10.0), "[0, 10]"),
        ("emulator.accel_noise_m_s2", e.accel_noise_m_s2, closed(0.0, 10.0), "[0, 10]"),
        ("emulator.clock_drift_ppm", e.clock_drift_ppm, closed(-1000.0, 1000.0), "[-1000, 1000] ppm"),
        ("emulator.fault_at_s", e.fault_at_s, closed(0.0, 3600.0), "[0, 3600] s"),
    ];
    check.ranges(&ranges)?;
    check.within(&key("fault_node"), e.fault_node, 0..=1, "0 (left) or 1 (right)")
}

/// The emulated device of a rig with `h`'s hardware and `bridge`'s IMU mounting.
pub(super) fn config(
    e: &EmulatorSection,
    h: &HardwareSection,
    plant: &PlantConfig,
    bridge: &BridgeConfig,
    limit: [f64; 2],
) -> EmulatorConfig {
    let mut emulator = EmulatorConfig::new(*plant);
    emulator.imu_rate_hz = e.imu_rate_hz;
    emulator.wheel_rate_hz = e.wheel_rate_hz;
    emulator.counts_per_rev = h.counts_per_rev;
    emulator.gear_ratio = h.gear_ratio;
    emulator.direction = h.direction;
    emulator.imu = bridge.link.estimator.imu;
    emulator.gyro_noise_rad_s = e.gyro_noise_rad_s;
    emulator.gyro_bias_rad_s = e.gyro_bias_rad_s;
    emulator.accel_noise_m_s2 = e.accel_noise_m_s2;
    emulator.linear_acceleration = e.linear_acceleration;
    emulator.send_fused_pitch = e.send_fused_pitch;
    emulator.send_encoder_velocity = e.send_encoder_velocity;
    emulator.seed = e.seed;
    emulator.clock_drift_ppm = e.clock_drift_ppm;
    emulator.baud = h.baud;
    emulator.max_torque_nm = (limit[0].max(limit[1]) * 1.5) as f32;
    emulator
}

/// The serial device's fault, and when (ns after the device starts).
pub(super) fn serial_fault(e: &EmulatorSection) -> Option<(TimeNs, Fault)> {
    match e.fault {
        FaultName::None | FaultName::MotorError | FaultName::NodeLost | FaultName::BusOff | FaultName::DriveTimeout => {
            None
        }
        FaultName::LinkDrop => Some(Fault::LinkDrop),
        FaultName::Corrupt => Some(Fault::Corrupt { frames: 20 }),
        FaultName::Driver => Some(Fault::Driver),
    }
    .map(|f| (seconds_to_ns(e.fault_at_s), f))
}

/// The CAN robot's fault, and when.
pub(super) fn can_fault(e: &EmulatorSection) -> Option<(TimeNs, CanFault)> {
    match e.fault {
        FaultName::MotorError => Some(CanFault::Drive(e.fault_node, DriveFault::MotorError)),
        FaultName::NodeLost => Some(CanFault::Drive(e.fault_node, DriveFault::Lost)),
        FaultName::BusOff => Some(CanFault::BusOff),
        FaultName::DriveTimeout => Some(CanFault::Drive(e.fault_node, DriveFault::Timeout)),
        _ => None,
    }
    .map(|f| (seconds_to_ns(e.fault_at_s), f))
}
