//! `plant.backend`, `[plant.hardware]`, `[plant.hardware.imu]` and `[plant.hardware.can]`: the
//! hardware bridge as written.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use twip_bridge::core::BridgeConfig;
use twip_plant::PlantConfig;

/// `plant.backend`: what plays the plant.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlantBackend {
    /// The simulated TWIP (`twip-rig plant`).
    #[default]
    Simulation,
    /// The hardware bridge to a microcontroller on a serial port (`services/bridge`).
    Hardware,
}

/// An IMU axis name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AxisName {
    /// x.
    X,
    /// y.
    Y,
    /// z.
    Z,
}

impl AxisName {
    pub(crate) fn index(self) -> usize {
        self as usize
    }
}

/// `[plant.hardware.imu]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImuSection {
    /// The gyro axis the body pitches about.
    pub gyro_axis: AxisName,
    /// The accelerometer axis pointing forward when upright.
    pub forward_axis: AxisName,
    /// The accelerometer axis pointing up when upright.
    pub up_axis: AxisName,
    /// +1 or −1: makes the IMU's pitch the rig's φ.
    pub sign: f64,
    /// The IMU's pitch when the body is upright, rad.
    pub pitch_offset_rad: f64,
    /// Time constant of the complementary filter, s.
    pub filter_time_constant_s: f64,
    /// Use the device's fused pitch when it sends one.
    pub use_fused_pitch: bool,
}

impl Default for ImuSection {
    fn default() -> Self {
        Self {
            gyro_axis: AxisName::Y,
            forward_axis: AxisName::X,
            up_axis: AxisName::Z,
            sign: 1.0,
            pitch_offset_rad: 0.0,
            filter_time_constant_s: 0.5,
            use_fused_pitch: true,
        }
    }
}

/// `[plant.hardware]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HardwareSection {
    /// The serial port of the microcontroller.
    pub port: PathBuf,
    /// Its baud rate (8N1; ignored by USB CDC devices).
    pub baud: u32,
    /// r, m (default: the plant's `wheel_radius_m`).
    pub wheel_radius_m: Option<f64>,
    /// Motor revolutions per wheel revolution.
    pub gear_ratio: f64,
    /// Encoder counts per motor revolution (after quadrature decoding).
    pub counts_per_rev: u32,
    /// +1 or −1 per wheel [left, right]: positive counts and torque drive the rig forward.
    pub direction: [f64; 2],
    /// Torque limit per motor [left, right], N·m at the shaft (default: plant.torque_limit_nm / 2
    /// / gear_ratio).
    pub torque_limit_nm: Option<[f64; 2]>,
    /// Largest change of a motor's torque per second, N·m/s at the shaft.
    pub slew_nm_per_s: f64,
    /// May the bridge arm at all (false: it only publishes the state).
    pub armed: bool,
    /// Run everything, never arm the device, send zero torque.
    pub dry_run: bool,
    /// |φ| below this counts as upright for arming, rad.
    pub arm_angle_rad: f64,
    /// How long φ must stay upright before arming, s.
    pub arm_hold_s: f64,
    /// The device watchdog requested on arming, ms.
    pub watchdog_ms: u16,
    /// No frame from the device for this long while armed disarms, s.
    pub device_timeout_s: f64,
    /// No IMU or wheel sample for this long while armed disarms, s.
    pub stale_timeout_s: f64,
    /// More bad frames than this within 0.1 s disarms.
    pub max_bad_frames: u32,
    /// More bad samples (values that fail their plausibility check) than this within 0.1 s
    /// disarms.
    pub max_bad_samples: u32,
    /// The fastest a wheel turns relative to the body, rad/s at the wheel (default: what a free
    /// wheel reaches in 2 s at the torque limit, at least 100 rad/s).
    pub max_wheel_rate_rad_s: Option<f64>,
    /// How long the device may take to confirm arming, s.
    pub arm_ack_timeout_s: f64,
    /// `[plant.hardware.imu]`.
    pub imu: ImuSection,
    /// Where the motors are: "serial" (the microcontroller drives them) or "can".
    pub profile: HardwareProfile,
    /// `[plant.hardware.can]`: the motors on a CAN bus (profile = "can").
    pub can: CanSection,
}

impl Default for HardwareSection {
    fn default() -> Self {
        let d = BridgeConfig::defaults(&PlantConfig::paper());
        let l = d.link;
        Self {
            port: PathBuf::from("/dev/ttyACM0"),
            baud: l.baud,
            wheel_radius_m: None,
            gear_ratio: l.torque.gear_ratio,
            counts_per_rev: l.estimator.wheels.counts_per_rev,
            direction: l.torque.direction,
            torque_limit_nm: None,
            slew_nm_per_s: l.torque.slew_nm_per_s,
            armed: l.arming.enabled,
            dry_run: l.arming.dry_run,
            arm_angle_rad: l.arming.arm_angle_rad,
            arm_hold_s: l.arming.arm_hold_ns as f64 * 1e-9,
            watchdog_ms: l.watchdog_ms,
            device_timeout_s: l.device_timeout_ns as f64 * 1e-9,
            stale_timeout_s: l.stale_timeout_ns as f64 * 1e-9,
            max_bad_frames: l.max_bad_frames,
            max_bad_samples: l.max_bad_samples,
            max_wheel_rate_rad_s: None,
            arm_ack_timeout_s: l.arm_ack_timeout_ns as f64 * 1e-9,
            imu: ImuSection::default(),
            profile: HardwareProfile::Serial,
            can: CanSection::default(),
        }
    }
}

/// `plant.hardware.profile`: where the motors are.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HardwareProfile {
    /// The microcontroller of docs/serial-protocol.md drives the motors and reads the encoders.
    #[default]
    Serial,
    /// The motors are on a CAN bus (`[plant.hardware.can]`); the serial device is the IMU only.
    Can,
}

/// `plant.hardware.can.protocol`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum ProtocolName {
    /// ODrive CANSimple of firmware 0.5.x (ODrive v3).
    #[serde(rename = "odrive-0.5")]
    Odrive05,
    /// ODrive CANSimple of firmware 0.6.x (ODrive Pro, S1, Micro).
    #[default]
    #[serde(rename = "odrive-0.6")]
    Odrive06,
    /// MIT mode (mini-cheetah firmware, CubeMars AK and clones).
    #[serde(rename = "mit")]
    Mit,
    /// mjbots moteus (r4, n1, c1): the register protocol over CAN-FD.
    #[serde(rename = "moteus")]
    Moteus,
}

/// `plant.hardware.can.dialect`: what the adapter's `S7` means.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DialectName {
    /// CANable and candleLight-derived: S7 = 750 kbit/s.
    #[default]
    Canable,
    /// Lawicel and Linux slcan: S7 = 800 kbit/s.
    Lawicel,
}

/// `[plant.hardware.can.mit_ranges]`: a motor model's value ranges, when it has no preset.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MitRangesSection {
    /// Position range, rad.
    pub p_min: f32,
    /// Position range, rad.
    pub p_max: f32,
    /// Velocity range, rad/s.
    pub v_min: f32,
    /// Velocity range, rad/s.
    pub v_max: f32,
    /// Torque range, N·m.
    pub t_min: f32,
    /// Torque range, N·m.
    pub t_max: f32,
    /// Position gain range, N·m/rad.
    pub kp_min: f32,
    /// Position gain range.
    pub kp_max: f32,
    /// Velocity gain range, N·m·s/rad.
    pub kd_min: f32,
    /// Velocity gain range.
    pub kd_max: f32,
}

/// `[plant.hardware.can]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CanSection {
    /// "slcan:/dev/ttyACM0", "socketcan:can0" or (CAN-FD) "fdcanusb:/dev/ttyACM0" (default:
    /// "slcan:/dev/ttyACM0", for an FD protocol "fdcanusb:/dev/ttyACM0").
    pub interface: Option<String>,
    /// The bus's bit rate, bit/s (set on the drives the same); CAN-FD's nominal rate.
    pub bit_rate: u32,
    /// moteus: the CAN-FD data phase's bit rate, bit/s (moteus and the fdcanusb: 5 Mbit/s).
    pub data_bit_rate: u32,
    /// moteus: the watchdog each command sets (register 0x027), s; overrides
    /// `servo.default_timeout_s`.
    pub moteus_watchdog_s: f64,
    /// The SLCAN adapter's dialect (what S7 means).
    pub dialect: DialectName,
    /// The SLCAN adapter's serial baud (ignored by USB CDC adapters).
    pub slcan_baud: u32,
    /// "odrive-0.5", "odrive-0.6", "mit" or "moteus".
    pub protocol: ProtocolName,
    /// The wheels' node (ODrive), motor (MIT) or controller (moteus `id.id`) ids, [left, right]
    /// (default [0, 1] for ODrive, [1, 2] for MIT and moteus).
    pub node_ids: Option<[u8; 2]>,
    /// ODrive: encoder estimates per second each drive is set to send
    /// (`axis.config.can.encoder_rate_ms` on 0.5, `encoder_msg_rate_ms` on 0.6).
    pub encoder_rate_hz: f64,
    /// ODrive: heartbeats per second each drive is set to send.
    pub heartbeat_rate_hz: f64,
    /// ODrive: no heartbeat for this long is a lost node, s.
    pub heartbeat_timeout_s: f64,
    /// Both drives must confirm arming within this long, s (default 0.2 for ODrive: a
    /// heartbeat must report closed loop; 0.1 for MIT: a reply to the enter frame).
    pub arm_timeout_s: Option<f64>,
    /// ODrive: the motors' torque constant, N·m/A (lets 0.5 check the applied torque).
    pub torque_constant_nm_per_a: Option<f64>,
    /// ODrive: velocity limit sent at arm (Set_Limits), turns/s; with `current_limit_a`.
    pub vel_limit_turn_s: Option<f64>,
    /// ODrive: current limit sent at arm (Set_Limits), A.
    pub current_limit_a: Option<f64>,
    /// MIT: the motor model's preset ("AK80-9", "AK80-6", "AK10-9", "AK60-6", "AK70-10",
    /// "AK80-64", "bgkatz-default"), unless `mit_ranges` is given.
    pub mit_model: String,
    /// MIT: custom value ranges (override `mit_model`).
    pub mit_ranges: Option<MitRangesSection>,
    /// MIT: the id the motors reply to.
    pub mit_master_id: u16,
    /// MIT and moteus: a motor silent for this long is lost, s.
    pub reply_timeout_s: f64,
}

impl Default for CanSection {
    fn default() -> Self {
        Self {
            interface: None,
            bit_rate: 1_000_000,
            data_bit_rate: 5_000_000,
            moteus_watchdog_s: 0.05,
            dialect: DialectName::Canable,
            slcan_baud: 115_200,
            protocol: ProtocolName::Odrive06,
            node_ids: None,
            encoder_rate_hz: 1000.0,
            heartbeat_rate_hz: 50.0,
            heartbeat_timeout_s: 0.1,
            arm_timeout_s: None,
            torque_constant_nm_per_a: None,
            vel_limit_turn_s: None,
            current_limit_a: None,
            mit_model: "AK80-9".into(),
            mit_ranges: None,
            mit_master_id: 0,
            reply_timeout_s: 0.02,
        }
    }
}
