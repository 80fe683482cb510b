//! `[plant.hardware.can]`: the motors on a CAN bus, into the ODrive, MIT or moteus drivers' and
//! their emulated drives' configurations ([`CanProfile`]).

use super::cross_keys;
use crate::checker::{Checker, closed};
use crate::error::ConfigError;
use crate::hardware::{CanInterface, CanMotors, CanProfile};
use crate::schema::{
    CanSection, DialectName, EmulatorSection, HardwareSection, MitFirmwareName, ProtocolName, ReplyStyleName,
};
use twip_bridge::can::mit::{EmulatedMitConfig, MitConfig, MitFirmware, MitRanges};
use twip_bridge::can::moteus::{EmulatedMoteusConfig, MoteusConfig};
use twip_bridge::can::odrive::{EmulatedOdriveConfig, OdriveConfig, OdriveGeneration};
use twip_bridge::can::slcan::{Dialect, ReplyStyle};
use twip_shared_types::{TimeNs, seconds_to_ns};

/// The CAN profile of `h` (motors limited to `limit`, N·m at the shafts), its emulated robot per
/// `e`, commanded every `control_period_ns`.
pub(super) fn validate(
    check: &Checker<'_>,
    h: &HardwareSection,
    e: &EmulatorSection,
    limit: &[f64; 2],
    control_period_ns: TimeNs,
) -> Result<CanProfile, ConfigError> {
    let c = &h.can;
    let key = |k: &str| format!("plant.hardware.can.{k}");
    let text = c.interface.as_deref().unwrap_or(if c.protocol == ProtocolName::Moteus {
        "fdcanusb:/dev/ttyACM0"
    } else {
        "slcan:/dev/ttyACM0"
    });
    let interface = CanInterface::parse(text).map_err(|why| check.error(&key("interface"), text, &why))?;
    let dialect = match c.dialect {
        DialectName::Canable => Dialect::Canable,
        DialectName::Lawicel => Dialect::Lawicel,
    };
    cross_keys::slcan_bit_rate(check, c, &interface, dialect)?;
    check.within(
        &key("bit_rate"),
        c.bit_rate,
        10_000..=1_000_000,
        "10000..=1000000 bit/s (classic CAN)",
    )?;
    check.within(&key("slcan_baud"), c.slcan_baud, 1200..=12_000_000, "1200..=12000000")?;
    check.within(
        &key("data_bit_rate"),
        c.data_bit_rate,
        1_000_000..=8_000_000,
        "1000000..=8000000 bit/s",
    )?;
    let arm_timeout_s = c.arm_timeout_s.unwrap_or(match c.protocol {
        ProtocolName::Mit | ProtocolName::Moteus => 0.1,
        _ => 0.2,
    });
    #[rustfmt::skip]
    let ranges = [
        ("plant.hardware.can.encoder_rate_hz", c.encoder_rate_hz, closed(1.0, 10_000.0), "[1, 10000] Hz"),
        ("plant.hardware.can.heartbeat_rate_hz", c.heartbeat_rate_hz, closed(0.1, 1000.0), "[0.1, 1000] Hz"),
        ("plant.hardware.can.heartbeat_timeout_s", c.heartbeat_timeout_s, closed(1e-3, 10.0), "[0.001, 10] s"),
        ("plant.hardware.can.arm_timeout_s", arm_timeout_s, closed(1e-3, 10.0), "[0.001, 10] s"),
        ("plant.hardware.can.reply_timeout_s", c.reply_timeout_s, closed(1e-3, 10.0), "[0.001, 10] s"),
        ("plant.hardware.can.moteus_watchdog_s", c.moteus_watchdog_s, closed(1e-3, 32.767), "[0.001, 32.767] s"),
    ];
    check.ranges(&ranges)?;
    cross_keys::heartbeats(check, c)?;
    let drive = Drive {
        torque_limit_nm: limit[0].max(limit[1]),
        arm_timeout_ns: seconds_to_ns(arm_timeout_s),
        control_period_ns,
    };
    let motors = match c.protocol {
        ProtocolName::Odrive05 => odrive(check, h, OdriveGeneration::Odrive05, &drive)?,
        ProtocolName::Odrive06 => odrive(check, h, OdriveGeneration::Odrive06, &drive)?,
        ProtocolName::Mit => mit(check, h, e, &drive)?,
        ProtocolName::Moteus => moteus(check, h, &drive)?,
    };
    if !e.enabled {
        // With the emulator the adapter is its own (an fdcanusb for an FD protocol).
        cross_keys::fd_interface(check, &interface, &motors)?;
    }
    let bus_load = cross_keys::bus_capacity(check, c, &motors, control_period_ns)?;
    Ok(CanProfile {
        interface,
        bit_rate: c.bit_rate,
        data_bit_rate: c.data_bit_rate,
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

/// What every protocol's driver gets besides its own section.
struct Drive {
    /// The larger motor's torque limit, N·m at the shaft.
    torque_limit_nm: f64,
    /// Both drives must confirm arming within this long.
    arm_timeout_ns: TimeNs,
    /// The command period (`controller.period_s`).
    control_period_ns: TimeNs,
}

/// ODrive CANSimple of `generation`: the host driver and the two emulated drives.
fn odrive(
    check: &Checker<'_>,
    h: &HardwareSection,
    generation: OdriveGeneration,
    drive: &Drive,
) -> Result<CanMotors, ConfigError> {
    let c = &h.can;
    let mut d = OdriveConfig::defaults(generation);
    d.node_ids = c.node_ids.unwrap_or([0, 1]);
    d.direction = h.direction;
    d.gear_ratio = h.gear_ratio;
    d.encoder_period_ns = (1e9 / c.encoder_rate_hz).round() as TimeNs;
    d.control_period_ns = drive.control_period_ns;
    d.heartbeat_timeout_ns = seconds_to_ns(c.heartbeat_timeout_s);
    d.arm_timeout_ns = drive.arm_timeout_ns;
    d.torque_limit_nm = drive.torque_limit_nm;
    d.torque_constant_nm_per_a = c.torque_constant_nm_per_a;
    d.limits = cross_keys::odrive_limits(check, c)?;
    d.validate()
        .map_err(|why| check.driver_error("plant.hardware.can", &why))?;
    let emulated = d.node_ids.map(|id| {
        let mut x = EmulatedOdriveConfig::for_rig(generation, id, drive.torque_limit_nm * 1.5, h.watchdog_ms);
        x.encoder_period_ns = d.encoder_period_ns;
        x.heartbeat_period_ns = (1e9 / c.heartbeat_rate_hz).round() as TimeNs;
        if let Some(kt) = c.torque_constant_nm_per_a {
            x.torque_constant_nm_per_a = kt;
        }
        x
    });
    Ok(CanMotors::Odrive(d, emulated))
}

/// MIT mode: the host driver and the two emulated motors (firmware per `e`).
fn mit(check: &Checker<'_>, h: &HardwareSection, e: &EmulatorSection, drive: &Drive) -> Result<CanMotors, ConfigError> {
    let c = &h.can;
    let ranges = mit_ranges(check, c)?;
    cross_keys::mit_torque(check, c, &ranges, drive.torque_limit_nm)?;
    let mut d = MitConfig::defaults(ranges);
    d.motor_ids = c.node_ids.unwrap_or([1, 2]);
    d.master_id = c.mit_master_id;
    d.direction = h.direction;
    d.gear_ratio = h.gear_ratio;
    d.reply_timeout_ns = seconds_to_ns(c.reply_timeout_s);
    d.reply_period_ns = drive.control_period_ns;
    d.arm_timeout_ns = drive.arm_timeout_ns;
    d.torque_limit_nm = drive.torque_limit_nm;
    d.validate()
        .map_err(|why| check.driver_error("plant.hardware.can", &why))?;
    let firmware = match e.mit_firmware {
        MitFirmwareName::Bgkatz => MitFirmware::Bgkatz,
        MitFirmwareName::Cubemars => MitFirmware::CubeMars,
    };
    let emulated = d.motor_ids.map(|id| {
        let mut x = EmulatedMitConfig::new(firmware, id, ranges);
        x.master_id = d.master_id;
        x
    });
    Ok(CanMotors::Mit(d, emulated))
}

/// moteus: the host driver and the two emulated controllers (their torque range the limit's 1.5×,
/// as the emulated ODrives'; `servo.timeout_mode` = 0).
fn moteus(check: &Checker<'_>, h: &HardwareSection, drive: &Drive) -> Result<CanMotors, ConfigError> {
    let c = &h.can;
    let mut d = MoteusConfig::defaults();
    d.ids = c.node_ids.unwrap_or([1, 2]);
    d.direction = h.direction;
    d.gear_ratio = h.gear_ratio;
    d.reply_timeout_ns = seconds_to_ns(c.reply_timeout_s);
    d.reply_period_ns = drive.control_period_ns;
    d.arm_timeout_ns = drive.arm_timeout_ns;
    d.torque_limit_nm = drive.torque_limit_nm;
    d.max_reported_torque_nm = drive.torque_limit_nm * 2.0;
    d.watchdog_ns = seconds_to_ns(c.moteus_watchdog_s);
    d.data_bit_rate = c.data_bit_rate;
    d.validate()
        .map_err(|why| check.driver_error("plant.hardware.can", &why))?;
    let emulated = d.ids.map(|id| {
        let mut x = EmulatedMoteusConfig::new(id);
        x.max_torque_nm = drive.torque_limit_nm * 1.5;
        x
    });
    Ok(CanMotors::Moteus(d, emulated))
}

/// The MIT motors' value ranges: `mit_ranges` when given, else `mit_model`'s preset.
fn mit_ranges(check: &Checker<'_>, c: &CanSection) -> Result<MitRanges, ConfigError> {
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
            check.error(
                "plant.hardware.can.mit_model",
                &c.mit_model,
                &format!("one of {} (or give [plant.hardware.can.mit_ranges])", names.join(", ")),
            )
        })?,
    };
    ranges
        .validate()
        .map_err(|why| check.driver_error("plant.hardware.can.mit_ranges", &why))?;
    Ok(ranges)
}
