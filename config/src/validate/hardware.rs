//! `plant.backend` and `[plant.hardware]` into the bridge core's configuration, with the emulator
//! and the CAN profile built alike ([`Hardware`]). Checked whatever the backend, so a file that
//! switches to the hardware later is valid already.

use super::cross_keys;
use super::{can, emulator};
use crate::checker::{Checker, closed};
use crate::error::ConfigError;
use crate::hardware::{CanInterface, CanMotors, Hardware, can_link};
use crate::schema::{EmulatorSection, HardwareProfile, HardwareSection, PlantSection};
use twip_bridge::core::BridgeConfig;
use twip_bridge::estimator::ImuMounting;
use twip_bridge::plausibility::{Limits, WheelLimits};
use twip_plant::PlantConfig;
use twip_shared_types::{TimeNs, seconds_to_ns};

/// `p`'s hardware sections and `e` for a rig whose plant is `plant`.
pub(super) fn validate(
    check: &Checker<'_>,
    p: &PlantSection,
    e: &EmulatorSection,
    plant: &PlantConfig,
    control_period_ns: TimeNs,
) -> Result<Hardware, ConfigError> {
    let h = &p.hardware;
    let (radius, limit) = check_keys(check, h, plant)?;
    emulator::check(check, e)?;
    let mut bridge = bridge_config(h, plant, radius, limit);
    let mut emulator = emulator::config(e, h, plant, &bridge, limit);
    let can = match h.profile {
        HardwareProfile::Serial => None,
        HardwareProfile::Can => {
            // The drivers apply the mounting direction themselves: the torque map only splits
            // and scales (N·m at the motor shafts, wheel-forward positive).
            let link = &mut bridge.link;
            link.torque.direction = [1.0, 1.0];
            emulator.imu_only = true;
            let mut can = can::validate(check, h, e, &limit, control_period_ns)?;
            // The driver's own arm timeout (a named fault) comes before the link's.
            let driver_arm_ns = match can.motors {
                CanMotors::Odrive(d, _) => d.arm_timeout_ns,
                CanMotors::Mit(d, _) => d.arm_timeout_ns,
                CanMotors::Moteus(d, _) => d.arm_timeout_ns,
            };
            link.arm_ack_timeout_ns = link.arm_ack_timeout_ns.max(driver_arm_ns + 50_000_000);
            if e.enabled {
                let link = can_link(&e.link);
                can.interface = if can.motors.needs_fd() {
                    CanInterface::Fdcanusb(link)
                } else {
                    CanInterface::Slcan(link)
                };
            }
            Some(can)
        }
    };
    cross_keys::can_fault(check, e, can.is_some())?;
    Ok(Hardware {
        backend: p.backend,
        port: if e.enabled { e.link.clone() } else { h.port.clone() },
        bridge,
        emulator,
        emulator_enabled: e.enabled,
        emulator_link: e.link.clone(),
        fault: emulator::serial_fault(e),
        can,
        can_fault: emulator::can_fault(e),
    })
}

/// The `[plant.hardware]` keys; returns the wheel radius and the per-motor torque limits, their
/// defaults filled in from the plant.
fn check_keys(check: &Checker<'_>, h: &HardwareSection, plant: &PlantConfig) -> Result<(f64, [f64; 2]), ConfigError> {
    let key = |k: &str| format!("plant.hardware.{k}");
    check.within(&key("baud"), h.baud, 1200..=12_000_000, "1200..=12000000")?;
    let radius = h.wheel_radius_m.unwrap_or(plant.params.wheel_radius_m);
    check.range(&key("wheel_radius_m"), radius, closed(1e-3, 10.0), "[0.001, 10] m")?;
    // Before the torque limits, whose default it divides.
    check.range(&key("gear_ratio"), h.gear_ratio, closed(1e-3, 1e4), "[0.001, 10000]")?;
    check.within(&key("counts_per_rev"), h.counts_per_rev, 1..=u32::MAX, "at least 1")?;
    for (i, &d) in h.direction.iter().enumerate() {
        check.sign(&format!("{}[{i}]", key("direction")), d)?;
    }
    let limit = h
        .torque_limit_nm
        .unwrap_or([plant.torque_limit_nm / 2.0 / h.gear_ratio; 2]);
    for (i, &l) in limit.iter().enumerate() {
        let k = format!("{}[{i}]", key("torque_limit_nm"));
        check.range(&k, l, closed(0.0, 1e4), "[0, 10000] N·m")?;
    }
    cross_keys::arm_angle(check, h, plant)?;
    check.within(&key("watchdog_ms"), h.watchdog_ms, 1..=1000, "1..=1000 ms")?;
    if let Some(rate) = h.max_wheel_rate_rad_s {
        check.range(
            &key("max_wheel_rate_rad_s"),
            rate,
            closed(1.0, 1e5),
            "[1, 100000] rad/s",
        )?;
    }
    let imu = &h.imu;
    if imu.forward_axis == imu.up_axis || imu.gyro_axis == imu.forward_axis || imu.gyro_axis == imu.up_axis {
        return Err(check.error(
            &key("imu.up_axis"),
            &format!("{:?}", imu.up_axis).to_lowercase(),
            "gyro_axis, forward_axis and up_axis must be three different axes",
        ));
    }
    check.sign(&key("imu.sign"), imu.sign)?;
    #[rustfmt::skip]
    let ranges = [
        ("plant.hardware.slew_nm_per_s", h.slew_nm_per_s, closed(1e-3, 1e9), "[0.001, 1e9] N·m/s"),
        ("plant.hardware.arm_hold_s", h.arm_hold_s, closed(0.0, 60.0), "[0, 60] s"),
        ("plant.hardware.device_timeout_s", h.device_timeout_s, closed(1e-3, 10.0), "[0.001, 10] s"),
        ("plant.hardware.stale_timeout_s", h.stale_timeout_s, closed(1e-3, 10.0), "[0.001, 10] s"),
        ("plant.hardware.arm_ack_timeout_s", h.arm_ack_timeout_s, closed(1e-3, 10.0), "[0.001, 10] s"),
        ("plant.hardware.imu.pitch_offset_rad", imu.pitch_offset_rad, closed(-1.0, 1.0), "[-1, 1] rad"),
        ("plant.hardware.imu.filter_time_constant_s", imu.filter_time_constant_s, closed(1e-3, 100.0), "[0.001, 100] s"),
    ];
    check.ranges(&ranges)?;
    Ok((radius, limit))
}

/// The bridge core's configuration for the serial profile, from keys already checked.
fn bridge_config(h: &HardwareSection, plant: &PlantConfig, radius: f64, limit: [f64; 2]) -> BridgeConfig {
    let mut bridge = BridgeConfig::defaults(plant);
    let link = &mut bridge.link;
    let imu = &h.imu;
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
    bridge
}
