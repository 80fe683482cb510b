//! `[plant.hardware]` and `[emulator]`: the schema of the hardware bridge and of its emulator,
//! and their validation into the `twip-bridge` core's types (errors name the key and the range,
//! as everywhere in `launch.toml`).

use crate::config::ConfigError;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use twip_bridge::core::BridgeConfig;
use twip_bridge::emulator::{EmulatorConfig, Fault};
use twip_bridge::estimator::ImuMounting;
use twip_plant::PlantConfig;
use twip_shared_types::{TimeNs, seconds_to_ns};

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
    /// How long the device may take to confirm arming, s.
    pub arm_ack_timeout_s: f64,
    /// `[plant.hardware.imu]`.
    pub imu: ImuSection,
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
            arm_ack_timeout_s: l.arm_ack_timeout_ns as f64 * 1e-9,
            imu: ImuSection::default(),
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
    link.arm_ack_timeout_ns = seconds_to_ns(h.arm_ack_timeout_s);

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
        FaultName::None => None,
        FaultName::LinkDrop => Some(Fault::LinkDrop),
        FaultName::Corrupt => Some(Fault::Corrupt { frames: 20 }),
        FaultName::Driver => Some(Fault::Driver),
    }
    .map(|f| (seconds_to_ns(e.fault_at_s), f));
    Ok(Hardware {
        backend,
        port: if e.enabled { e.link.clone() } else { h.port.clone() },
        bridge,
        emulator,
        emulator_enabled: e.enabled,
        emulator_link: e.link.clone(),
        fault,
    })
}
