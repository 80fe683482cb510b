//! `[plant.hardware]` and `[emulator]`: the schema of the hardware bridge and of its emulator,
//! and their validation into the `twip-bridge` core's types (errors name the key and the range,
//! as everywhere in `launch.toml`).

use crate::ConfigError;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use twip_bridge::can::bus::{CanEmulatorConfig, CanFault};
use twip_bridge::can::load::MAX_SAFE_LOAD;
use twip_bridge::can::mit::{EmulatedMit, EmulatedMitConfig, MitConfig, MitFirmware, MitRanges};
use twip_bridge::can::odrive::{EmulatedOdrive, EmulatedOdriveConfig, OdriveConfig, OdriveGeneration, OdriveLimits};
use twip_bridge::can::slcan::{Dialect, ReplyStyle};
use twip_bridge::can::{DriveFault, EmulatedDrive};
use twip_bridge::core::BridgeConfig;
use twip_bridge::emulator::{EmulatorConfig, Fault};
use twip_bridge::estimator::ImuMounting;
use twip_bridge::plausibility::{Limits, WheelLimits};
use twip_plant::PlantConfig;
use twip_shared_types::{TimeNs, seconds_to_ns};

/// Where the CAN bus is: the `interface` string of `[plant.hardware.can]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CanInterface {
    /// An SLCAN adapter on this serial port.
    Slcan(PathBuf),
    /// A Linux CAN network interface (can0).
    SocketCan(String),
}

impl CanInterface {
    /// Parses `slcan:/dev/ttyACM0` or `socketcan:can0`.
    pub fn parse(text: &str) -> Result<Self, String> {
        match text.split_once(':') {
            Some(("slcan", path)) if !path.is_empty() => Ok(Self::Slcan(PathBuf::from(path))),
            Some(("socketcan", name)) if !name.is_empty() && name.len() < 16 && !name.contains('/') => {
                Ok(Self::SocketCan(name.to_owned()))
            }
            _ => Err(format!(
                "\"{text}\" is not a CAN interface: \"slcan:<serial port>\" (e.g. slcan:/dev/ttyACM0) or \
                 \"socketcan:<interface>\" (e.g. socketcan:can0, at most 15 characters)"
            )),
        }
    }
}

impl std::fmt::Display for CanInterface {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Slcan(p) => write!(f, "slcan:{}", p.display()),
            Self::SocketCan(n) => write!(f, "socketcan:{n}"),
        }
    }
}

/// Where the CAN profile's SLCAN adapter is linked: beside the serial link, `<link>.can`.
pub fn can_link(link: &Path) -> PathBuf {
    let mut name = link.as_os_str().to_owned();
    name.push(".can");
    PathBuf::from(name)
}

/// `plant.backend`: what plays the plant.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlantBackend {
    /// The simulated TWIP (`twip-rig plant`).
    #[default]
    Simulation,
    /// The hardware bridge to a microcontroller on a serial port (`src/rig/bridge.rs`).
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
    fn index(self) -> usize {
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

/// The validated hardware configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct Hardware {
    /// What plays the plant.
    pub backend: PlantBackend,
    /// The port the bridge opens (the emulator's link when the emulator is enabled).
    pub port: PathBuf,
    /// The bridge core's configuration.
    pub bridge: BridgeConfig,
    /// The emulator's.
    pub emulator: EmulatorConfig,
    /// The launcher starts the emulator.
    pub emulator_enabled: bool,
    /// Where the emulator links its pseudo-terminal.
    pub emulator_link: PathBuf,
    /// A fault for the emulator, and when (ns after its start).
    pub fault: Option<(TimeNs, Fault)>,
    /// The CAN profile, when `plant.hardware.profile = "can"`.
    pub can: Option<CanProfile>,
    /// A fault for the emulated CAN robot, and when (ns after its start).
    pub can_fault: Option<(TimeNs, CanFault)>,
}

fn range_error(path: &Path, key: &str, value: impl ToString, allowed: &str) -> ConfigError {
    ConfigError::Range {
        path: path.to_owned(),
        set: None,
        key: key.to_owned(),
        value: value.to_string(),
        allowed: allowed.to_owned(),
    }
}

fn check(path: &Path, key: &str, value: f64, low: f64, high: f64, allowed: &str) -> Result<(), ConfigError> {
    if value.is_finite() && value >= low && value <= high {
        Ok(())
    } else {
        Err(range_error(path, key, value, &format!("allowed {allowed}")))
    }
}

fn sign(path: &Path, key: &str, value: f64) -> Result<(), ConfigError> {
    if value == 1.0 || value == -1.0 {
        Ok(())
    } else {
        Err(range_error(path, key, value, "+1 or -1"))
    }
}

/// Validates the sections for a rig whose plant is `plant`.
pub fn validate(
    backend: PlantBackend,
    h: &HardwareSection,
    e: &EmulatorSection,
    plant: &PlantConfig,
    control_period_ns: TimeNs,
    path: &Path,
) -> Result<Hardware, ConfigError> {
    let key = |k: &str| format!("plant.hardware.{k}");
    if !(1200..=12_000_000).contains(&h.baud) {
        return Err(range_error(path, &key("baud"), h.baud, "1200..=12000000"));
    }
    let radius = h.wheel_radius_m.unwrap_or(plant.params.wheel_radius_m);
    check(path, &key("wheel_radius_m"), radius, 1e-3, 10.0, "[0.001, 10] m")?;
    check(path, &key("gear_ratio"), h.gear_ratio, 1e-3, 1e4, "[0.001, 10000]")?;
    if h.counts_per_rev == 0 {
        return Err(range_error(path, &key("counts_per_rev"), 0, "at least 1"));
    }
    for (i, &d) in h.direction.iter().enumerate() {
        sign(path, &format!("{}[{i}]", key("direction")), d)?;
    }
    let limit = h
        .torque_limit_nm
        .unwrap_or([plant.torque_limit_nm / 2.0 / h.gear_ratio; 2]);
    for (i, &l) in limit.iter().enumerate() {
        check(
            path,
            &format!("{}[{i}]", key("torque_limit_nm")),
            l,
            0.0,
            1e4,
            "[0, 10000] N·m",
        )?;
    }
    check(
        path,
        &key("slew_nm_per_s"),
        h.slew_nm_per_s,
        1e-3,
        1e9,
        "[0.001, 1e9] N·m/s",
    )?;
    check(
        path,
        &key("arm_angle_rad"),
        h.arm_angle_rad,
        1e-4,
        plant.fall_angle_rad,
        "(0, plant.fall_angle_rad] rad",
    )?;
    check(path, &key("arm_hold_s"), h.arm_hold_s, 0.0, 60.0, "[0, 60] s")?;
    if h.watchdog_ms == 0 || h.watchdog_ms > 1000 {
        return Err(range_error(path, &key("watchdog_ms"), h.watchdog_ms, "1..=1000 ms"));
    }
    for (k, v) in [
        ("device_timeout_s", h.device_timeout_s),
        ("stale_timeout_s", h.stale_timeout_s),
        ("arm_ack_timeout_s", h.arm_ack_timeout_s),
    ] {
        check(path, &key(k), v, 1e-3, 10.0, "[0.001, 10] s")?;
    }
    if let Some(rate) = h.max_wheel_rate_rad_s {
        check(path, &key("max_wheel_rate_rad_s"), rate, 1.0, 1e5, "[1, 100000] rad/s")?;
    }
    let imu = &h.imu;
    if imu.forward_axis == imu.up_axis || imu.gyro_axis == imu.forward_axis || imu.gyro_axis == imu.up_axis {
        return Err(range_error(
            path,
            &key("imu.up_axis"),
            format!("{:?}", imu.up_axis).to_lowercase(),
            "gyro_axis, forward_axis and up_axis must be three different axes",
        ));
    }
    sign(path, &key("imu.sign"), imu.sign)?;
    check(
        path,
        &key("imu.pitch_offset_rad"),
        imu.pitch_offset_rad,
        -1.0,
        1.0,
        "[-1, 1] rad",
    )?;
    check(
        path,
        &key("imu.filter_time_constant_s"),
        imu.filter_time_constant_s,
        1e-3,
        100.0,
        "[0.001, 100] s",
    )?;
    let ekey = |k: &str| format!("emulator.{k}");
    for (k, rate) in [("imu_rate_hz", e.imu_rate_hz), ("wheel_rate_hz", e.wheel_rate_hz)] {
        if !(1..=10_000).contains(&rate) {
            return Err(range_error(path, &ekey(k), rate, "1..=10000 Hz"));
        }
    }
    for (k, v) in [
        ("gyro_noise_rad_s", e.gyro_noise_rad_s),
        ("gyro_bias_rad_s", e.gyro_bias_rad_s.abs()),
        ("accel_noise_m_s2", e.accel_noise_m_s2),
    ] {
        check(path, &ekey(k), v, 0.0, 10.0, "[0, 10]")?;
    }
    check(
        path,
        &ekey("clock_drift_ppm"),
        e.clock_drift_ppm,
        -1000.0,
        1000.0,
        "[-1000, 1000] ppm",
    )?;
    check(path, &ekey("fault_at_s"), e.fault_at_s, 0.0, 3600.0, "[0, 3600] s")?;

    let mut bridge = BridgeConfig::defaults(plant);
    let link = &mut bridge.link;
    link.baud = h.baud;
    link.estimator.imu = ImuMounting {
        gyro_axis: imu.gyro_axis.index(),
        forward_axis: imu.forward_axis.index(),
        up_axis: imu.up_axis.index(),
        sign: imu.sign,
        pitch_offset_rad: imu.pitch_offset_rad,
    };
    link.estimator.filter_time_constant_s = imu.filter_time_constant_s;
    link.estimator.use_fused_pitch = imu.use_fused_pitch;
    link.estimator.wheels.wheel_radius_m = radius;
    link.estimator.wheels.gear_ratio = h.gear_ratio;
    link.estimator.wheels.counts_per_rev = h.counts_per_rev;
    link.estimator.wheels.direction = h.direction;
    link.torque.gear_ratio = h.gear_ratio;
    link.torque.direction = h.direction;
    link.torque.limit_nm = limit;
    link.torque.slew_nm_per_s = h.slew_nm_per_s;
    link.arming.enabled = h.armed;
    link.arming.dry_run = h.dry_run;
    link.arming.arm_angle_rad = h.arm_angle_rad;
    link.arming.arm_hold_ns = seconds_to_ns(h.arm_hold_s);
    link.watchdog_ms = h.watchdog_ms;
    link.device_timeout_ns = seconds_to_ns(h.device_timeout_s);
    link.stale_timeout_ns = seconds_to_ns(h.stale_timeout_s);
    link.max_bad_frames = h.max_bad_frames;
    link.max_bad_samples = h.max_bad_samples;
    link.arm_ack_timeout_ns = seconds_to_ns(h.arm_ack_timeout_s);
    // The wheels' bounds from the model and the torque a motor may give its wheel.
    let wheel_torque_nm = limit[0].max(limit[1]) * h.gear_ratio;
    link.limits = Limits::new(
        WheelLimits::for_rig(&plant.params, wheel_torque_nm, h.max_wheel_rate_rad_s),
        link.stale_timeout_ns,
    );

    // The emulated robot is built like the configured one, so the two agree by construction.
    let mut emulator = EmulatorConfig::new(*plant);
    emulator.imu_rate_hz = e.imu_rate_hz;
    emulator.wheel_rate_hz = e.wheel_rate_hz;
    emulator.counts_per_rev = h.counts_per_rev;
    emulator.gear_ratio = h.gear_ratio;
    emulator.direction = h.direction;
    emulator.imu = link.estimator.imu;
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
    let fault = match e.fault {
        FaultName::None | FaultName::MotorError | FaultName::NodeLost | FaultName::BusOff => None,
        FaultName::LinkDrop => Some(Fault::LinkDrop),
        FaultName::Corrupt => Some(Fault::Corrupt { frames: 20 }),
        FaultName::Driver => Some(Fault::Driver),
    }
    .map(|f| (seconds_to_ns(e.fault_at_s), f));
    let can = match h.profile {
        HardwareProfile::Serial => None,
        HardwareProfile::Can => {
            // The drivers apply the mounting direction themselves: the torque map only splits
            // and scales (N·m at the motor shafts, wheel-forward positive).
            link.torque.direction = [1.0, 1.0];
            emulator.imu_only = true;
            let mut can = validate_can(h, e, &limit, control_period_ns, path)?;
            // The driver's own arm timeout (a named fault) comes before the link's.
            let driver_arm_ns = match can.motors {
                CanMotors::Odrive(d, _) => d.arm_timeout_ns,
                CanMotors::Mit(d, _) => d.arm_timeout_ns,
            };
            link.arm_ack_timeout_ns = link.arm_ack_timeout_ns.max(driver_arm_ns + 50_000_000);
            if e.enabled {
                can.interface = CanInterface::Slcan(can_link(&e.link));
            }
            Some(can)
        }
    };
    if e.fault_node > 1 {
        return Err(range_error(
            path,
            &ekey("fault_node"),
            e.fault_node,
            "0 (left) or 1 (right)",
        ));
    }
    let can_fault = match e.fault {
        FaultName::MotorError => Some(CanFault::Drive(e.fault_node, DriveFault::MotorError)),
        FaultName::NodeLost => Some(CanFault::Drive(e.fault_node, DriveFault::Lost)),
        FaultName::BusOff => Some(CanFault::BusOff),
        _ => None,
    }
    .map(|f| (seconds_to_ns(e.fault_at_s), f));
    if can_fault.is_some() && can.is_none() {
        return Err(range_error(
            path,
            &ekey("fault"),
            format!("{:?}", e.fault),
            "motor-error, node-lost and bus-off need plant.hardware.profile = \"can\"",
        ));
    }
    Ok(Hardware {
        backend,
        port: if e.enabled { e.link.clone() } else { h.port.clone() },
        bridge,
        emulator,
        emulator_enabled: e.enabled,
        emulator_link: e.link.clone(),
        fault,
        can,
        can_fault,
    })
}

// ===== The CAN profile =====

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
    /// "slcan:/dev/ttyACM0" or "socketcan:can0".
    pub interface: String,
    /// The bus's bit rate, bit/s (set on the drives the same).
    pub bit_rate: u32,
    /// The SLCAN adapter's dialect (what S7 means).
    pub dialect: DialectName,
    /// The SLCAN adapter's serial baud (ignored by USB CDC adapters).
    pub slcan_baud: u32,
    /// "odrive-0.5", "odrive-0.6" or "mit".
    pub protocol: ProtocolName,
    /// The wheels' node (ODrive) or motor (MIT) ids, [left, right] (default [0, 1] for ODrive,
    /// [1, 2] for MIT).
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
    /// MIT: a motor silent for this long is lost, s.
    pub reply_timeout_s: f64,
}

impl Default for CanSection {
    fn default() -> Self {
        Self {
            interface: "slcan:/dev/ttyACM0".into(),
            bit_rate: 1_000_000,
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

/// The motors' protocol, configured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CanMotors {
    /// ODrive CANSimple: the host driver's and the two emulated drives' settings.
    Odrive(OdriveConfig, [EmulatedOdriveConfig; 2]),
    /// MIT mode.
    Mit(MitConfig, [EmulatedMitConfig; 2]),
}

/// The validated CAN profile.
#[derive(Clone, Debug, PartialEq)]
pub struct CanProfile {
    /// Where the bus is.
    pub interface: CanInterface,
    /// Bit/s.
    pub bit_rate: u32,
    /// The SLCAN dialect.
    pub dialect: Dialect,
    /// The SLCAN port's baud.
    pub slcan_baud: u32,
    /// The protocol and its drivers.
    pub motors: CanMotors,
    /// The emulated adapter's reply style.
    pub reply_style: ReplyStyle,
    /// The configured cyclic messages' share of the bus, 0..1.
    pub bus_load: f64,
}

impl CanProfile {
    /// The emulated drives of this configuration (left, right).
    pub fn emulated_drives(&self) -> Vec<Box<dyn EmulatedDrive + Send>> {
        match self.motors {
            CanMotors::Odrive(_, d) => d
                .iter()
                .map(|c| Box::new(EmulatedOdrive::new(*c)) as Box<dyn EmulatedDrive + Send>)
                .collect(),
            CanMotors::Mit(_, d) => d
                .iter()
                .map(|c| Box::new(EmulatedMit::new(*c)) as Box<dyn EmulatedDrive + Send>)
                .collect(),
        }
    }

    /// The robot behind the emulated adapter, around the serial `device`.
    pub fn emulator_config(&self, device: EmulatorConfig) -> CanEmulatorConfig {
        CanEmulatorConfig {
            device,
            bit_rate: self.bit_rate,
            reply_style: self.reply_style,
            dialect: self.dialect,
            usb_latency_ns: 0,
        }
    }
}

fn validate_can(
    h: &HardwareSection,
    e: &EmulatorSection,
    limit: &[f64; 2],
    control_period_ns: TimeNs,
    path: &Path,
) -> Result<CanProfile, ConfigError> {
    let c = &h.can;
    let key = |k: &str| format!("plant.hardware.can.{k}");
    let interface =
        CanInterface::parse(&c.interface).map_err(|why| range_error(path, &key("interface"), &c.interface, &why))?;
    let dialect = match c.dialect {
        DialectName::Canable => Dialect::Canable,
        DialectName::Lawicel => Dialect::Lawicel,
    };
    if matches!(interface, CanInterface::Slcan(_)) && dialect.setup_digit(c.bit_rate).is_none() {
        let rates = dialect.bit_rates().map(|r| r.to_string()).join(", ");
        return Err(range_error(
            path,
            &key("bit_rate"),
            c.bit_rate,
            &format!(
                "one of {rates} (an SLCAN adapter's S0..S8 in the {:?} dialect)",
                c.dialect
            )
            .to_lowercase(),
        ));
    }
    if !(10_000..=1_000_000).contains(&c.bit_rate) {
        return Err(range_error(
            path,
            &key("bit_rate"),
            c.bit_rate,
            "10000..=1000000 bit/s (classic CAN)",
        ));
    }
    if !(1200..=12_000_000).contains(&c.slcan_baud) {
        return Err(range_error(path, &key("slcan_baud"), c.slcan_baud, "1200..=12000000"));
    }
    check(
        path,
        &key("encoder_rate_hz"),
        c.encoder_rate_hz,
        1.0,
        10_000.0,
        "[1, 10000] Hz",
    )?;
    check(
        path,
        &key("heartbeat_rate_hz"),
        c.heartbeat_rate_hz,
        0.1,
        1000.0,
        "[0.1, 1000] Hz",
    )?;
    check(
        path,
        &key("heartbeat_timeout_s"),
        c.heartbeat_timeout_s,
        1e-3,
        10.0,
        "[0.001, 10] s",
    )?;
    if c.heartbeat_timeout_s * c.heartbeat_rate_hz < 2.0 {
        return Err(range_error(
            path,
            &key("heartbeat_timeout_s"),
            c.heartbeat_timeout_s,
            &format!(
                "at least two heartbeat periods (2 / heartbeat_rate_hz = {} s)",
                2.0 / c.heartbeat_rate_hz
            ),
        ));
    }
    let arm_timeout_s = c
        .arm_timeout_s
        .unwrap_or(if c.protocol == ProtocolName::Mit { 0.1 } else { 0.2 });
    check(path, &key("arm_timeout_s"), arm_timeout_s, 1e-3, 10.0, "[0.001, 10] s")?;
    check(
        path,
        &key("reply_timeout_s"),
        c.reply_timeout_s,
        1e-3,
        10.0,
        "[0.001, 10] s",
    )?;
    let torque_limit_nm = limit[0].max(limit[1]);
    let watchdog_ms = h.watchdog_ms;
    let motors = match c.protocol {
        ProtocolName::Odrive05 | ProtocolName::Odrive06 => {
            let generation = if c.protocol == ProtocolName::Odrive05 {
                OdriveGeneration::Odrive05
            } else {
                OdriveGeneration::Odrive06
            };
            let mut d = OdriveConfig::defaults(generation);
            d.node_ids = c.node_ids.unwrap_or([0, 1]);
            d.direction = h.direction;
            d.gear_ratio = h.gear_ratio;
            d.encoder_period_ns = (1e9 / c.encoder_rate_hz).round() as TimeNs;
            d.control_period_ns = control_period_ns;
            d.heartbeat_timeout_ns = seconds_to_ns(c.heartbeat_timeout_s);
            d.arm_timeout_ns = seconds_to_ns(arm_timeout_s);
            d.torque_limit_nm = torque_limit_nm;
            d.torque_constant_nm_per_a = c.torque_constant_nm_per_a;
            d.limits = match (c.vel_limit_turn_s, c.current_limit_a) {
                (None, None) => None,
                (Some(v), Some(a)) => Some(OdriveLimits {
                    vel_limit_turn_s: v,
                    current_limit_a: a,
                }),
                _ => {
                    return Err(range_error(
                        path,
                        &key("vel_limit_turn_s"),
                        format!("{:?} / current_limit_a {:?}", c.vel_limit_turn_s, c.current_limit_a),
                        "both vel_limit_turn_s and current_limit_a, or neither (one Set_Limits frame)",
                    ));
                }
            };
            d.validate()
                .map_err(|why| driver_error(path, "plant.hardware.can", &why))?;
            let emulated = d.node_ids.map(|id| {
                let mut x = EmulatedOdriveConfig::for_rig(generation, id, torque_limit_nm * 1.5, watchdog_ms);
                x.encoder_period_ns = d.encoder_period_ns;
                x.heartbeat_period_ns = (1e9 / c.heartbeat_rate_hz).round() as TimeNs;
                if let Some(kt) = c.torque_constant_nm_per_a {
                    x.torque_constant_nm_per_a = kt;
                }
                x
            });
            CanMotors::Odrive(d, emulated)
        }
        ProtocolName::Mit => {
            let ranges = match c.mit_ranges {
                Some(r) => MitRanges {
                    p_min: r.p_min,
                    p_max: r.p_max,
                    v_min: r.v_min,
                    v_max: r.v_max,
                    t_min: r.t_min,
                    t_max: r.t_max,
                    kp_min: r.kp_min,
                    kp_max: r.kp_max,
                    kd_min: r.kd_min,
                    kd_max: r.kd_max,
                },
                None => MitRanges::preset(&c.mit_model).ok_or_else(|| {
                    let names: Vec<&str> = MitRanges::PRESETS.iter().map(|(n, _)| *n).collect();
                    range_error(
                        path,
                        &key("mit_model"),
                        &c.mit_model,
                        &format!("one of {} (or give [plant.hardware.can.mit_ranges])", names.join(", ")),
                    )
                })?,
            };
            ranges
                .validate()
                .map_err(|why| driver_error(path, "plant.hardware.can.mit_ranges", &why))?;
            let reach = f64::from(ranges.t_max.min(-ranges.t_min));
            if torque_limit_nm > reach {
                return Err(range_error(
                    path,
                    "plant.hardware.torque_limit_nm",
                    torque_limit_nm,
                    &format!(
                        "at most {reach} N·m per motor: the torque range of plant.hardware.can.mit_model = \"{}\" \
                         (set plant.hardware.torque_limit_nm, or another model)",
                        c.mit_model
                    ),
                ));
            }
            let mut d = MitConfig::defaults(ranges);
            d.motor_ids = c.node_ids.unwrap_or([1, 2]);
            d.master_id = c.mit_master_id;
            d.direction = h.direction;
            d.gear_ratio = h.gear_ratio;
            d.reply_timeout_ns = seconds_to_ns(c.reply_timeout_s);
            d.reply_period_ns = control_period_ns;
            d.arm_timeout_ns = seconds_to_ns(arm_timeout_s);
            d.torque_limit_nm = torque_limit_nm;
            d.validate()
                .map_err(|why| driver_error(path, "plant.hardware.can", &why))?;
            let firmware = match e.mit_firmware {
                MitFirmwareName::Bgkatz => MitFirmware::Bgkatz,
                MitFirmwareName::Cubemars => MitFirmware::CubeMars,
            };
            let emulated = d.motor_ids.map(|id| {
                let mut x = EmulatedMitConfig::new(firmware, id, ranges);
                x.master_id = d.master_id;
                x
            });
            CanMotors::Mit(d, emulated)
        }
    };
    let control_hz = 1e9 / control_period_ns.max(1) as f64;
    // The drivers know their own traffic (commands, cyclic messages, the checks they make).
    let (bits_per_s, what) = match &motors {
        CanMotors::Odrive(d, emulated) => (
            d.bus_load_bits_per_s(emulated[0].heartbeat_period_ns),
            "two axes × (Set_Input_Torque per command + encoder estimates at plant.hardware.can.encoder_rate_hz \
             + heartbeats at plant.hardware.can.heartbeat_rate_hz + the torque check)",
        ),
        CanMotors::Mit(d, _) => (
            d.bus_load_bits_per_s(control_period_ns, 8),
            "two motors × (a command and its 8-byte reply per command)",
        ),
    };
    let bus_load = twip_bridge::can::load::bus_load(bits_per_s, c.bit_rate);
    if bus_load > MAX_SAFE_LOAD {
        return Err(range_error(
            path,
            &key("bit_rate"),
            c.bit_rate,
            &format!(
                "a bus load of at most {:.0} %: the configured messages take {:.1} % of {} bit/s ({what}, \
                 {control_hz:.0} commands/s from controller.period_s): raise the bit rate or lower the rates",
                MAX_SAFE_LOAD * 100.0,
                bus_load * 100.0,
                c.bit_rate,
            ),
        ));
    }
    Ok(CanProfile {
        interface,
        bit_rate: c.bit_rate,
        dialect,
        slcan_baud: c.slcan_baud,
        motors,
        reply_style: match e.can_reply_style {
            ReplyStyleName::Lawicel => ReplyStyle::Lawicel,
            ReplyStyleName::Silent => ReplyStyle::Silent,
        },
        bus_load,
    })
}

/// A driver's own validation message ("node_ids[1] = 64: allowed 0..=63") under `section`.
fn driver_error(path: &Path, section: &str, why: &str) -> ConfigError {
    let (field, rest) = why.split_once(" = ").unwrap_or(("", why));
    let field = field.split('[').next().unwrap_or(field);
    let key = match field {
        "node_ids" | "motor_ids" => format!("{section}.node_ids"),
        "" => section.to_owned(),
        f => format!("{section}.{f}"),
    };
    let (value, allowed) = rest.split_once(": ").unwrap_or((rest, ""));
    range_error(path, &key, value, allowed)
}
