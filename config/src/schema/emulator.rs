//! `[emulator]`: the emulated microcontroller (and CAN robot) of the hardware bridge.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use twip_bridge::emulator::EmulatorConfig;
use twip_plant::PlantConfig;

/// A fault the emulator injects, by name.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultName {
    /// None.
    #[default]
    None,
    /// The link drops.
    LinkDrop,
    /// 20 frames each way get a flipped byte.
    Corrupt,
    /// A motor driver faults.
    Driver,
    /// CAN profile: drive `emulator.fault_node` reports a motor error.
    MotorError,
    /// CAN profile: drive `emulator.fault_node` falls silent.
    NodeLost,
    /// CAN profile: the adapter's controller goes bus-off.
    BusOff,
    /// CAN profile: drive `emulator.fault_node`'s command watchdog fires (moteus: the position
    /// timeout mode).
    DriveTimeout,
}

/// `[emulator]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmulatorSection {
    /// The launcher starts `twip-rig emulate` and points the bridge at it.
    pub enabled: bool,
    /// Where `twip-rig emulate` links its pseudo-terminal (the bridge's port when enabled).
    pub link: PathBuf,
    /// IMU samples per second.
    pub imu_rate_hz: u32,
    /// Wheel samples per second.
    pub wheel_rate_hz: u32,
    /// Gyro noise, rad/s.
    pub gyro_noise_rad_s: f64,
    /// Gyro bias, rad/s.
    pub gyro_bias_rad_s: f64,
    /// Accelerometer noise, m/s².
    pub accel_noise_m_s2: f64,
    /// Add the axle's linear acceleration to the accelerometer.
    pub linear_acceleration: bool,
    /// Send a fused pitch.
    pub send_fused_pitch: bool,
    /// Send encoder velocities.
    pub send_encoder_velocity: bool,
    /// Noise seed.
    pub seed: u64,
    /// The device clock's drift, ppm.
    pub clock_drift_ppm: f64,
    /// A fault to inject.
    pub fault: FaultName,
    /// When, s after the device starts.
    pub fault_at_s: f64,
    /// CAN profile: the drive (0 left, 1 right) a drive fault hits.
    pub fault_node: usize,
    /// CAN profile: how the emulated SLCAN adapter answers ("lawicel": CR/BEL and z; "silent":
    /// nothing, like the CANable firmware).
    pub can_reply_style: ReplyStyleName,
    /// CAN profile, MIT: the emulated motors' firmware ("bgkatz" or "cubemars").
    pub mit_firmware: MitFirmwareName,
}

impl Default for EmulatorSection {
    fn default() -> Self {
        let e = EmulatorConfig::new(PlantConfig::paper());
        Self {
            enabled: false,
            link: PathBuf::from("/tmp/twip-emulator"),
            imu_rate_hz: e.imu_rate_hz,
            wheel_rate_hz: e.wheel_rate_hz,
            gyro_noise_rad_s: e.gyro_noise_rad_s,
            gyro_bias_rad_s: e.gyro_bias_rad_s,
            accel_noise_m_s2: e.accel_noise_m_s2,
            linear_acceleration: e.linear_acceleration,
            send_fused_pitch: e.send_fused_pitch,
            send_encoder_velocity: e.send_encoder_velocity,
            seed: e.seed,
            clock_drift_ppm: e.clock_drift_ppm,
            fault: FaultName::None,
            fault_at_s: 5.0,
            fault_node: 0,
            can_reply_style: ReplyStyleName::Lawicel,
            mit_firmware: MitFirmwareName::Cubemars,
        }
    }
}

/// `emulator.can_reply_style`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReplyStyleName {
    /// CR/BEL to commands, `z`/`Z` to frames.
    #[default]
    Lawicel,
    /// No acknowledgement at all (stock CANable firmware).
    Silent,
}

/// `emulator.mit_firmware`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MitFirmwareName {
    /// bgkatz/motorcontrol: the reply ends with the bus voltage.
    Bgkatz,
    /// CubeMars AK: temperature and an error code.
    #[default]
    Cubemars,
}
