//! The rules between keys: values each in range on their own that cannot run together. Every
//! such rule of `launch.toml` is here, so that they can be read (and kept consistent) at once.
//! [`check`] runs those of the core sections after each key was checked on its own; the
//! hardware's and the faults' are called by their validators where the values they relate are
//! at hand (a driver's torque range, the bus load of the configured messages).
//!
//! | rule | keys |
//! | --- | --- |
//! | the predictor buffer covers the design's delay | `controller.max_delay_s` ≥ `controller.design_delay_s` (measured delay) |
//! | a boundary layer has a width | `controller.boundary_width` > 0 with `switching_law = "saturation"` |
//! | the plant integrates on one grid | `controller.period_s`, `plant.sensor_period_s` whole multiples of `plant.step_s` |
//! | a varying delay is simulated | `plant.delay` constant unless `plant.backend = "simulation"` |
//! | the body starts upright | \|`plant.initial_state[0]`\| < `plant.fall_angle_rad` |
//! | watchdogs outlast their streams | `plant.controller_timeout_s`, `controller.plant_timeout_s` against both periods |
//! | a cycle's wait fits its period and budget | `controller.sample_wait_s`, `wake_lead_s`, `lateness_budget_s`, `period_s` |
//! | faults come within the run | `faults[i].at_s` ≤ `rig.duration_s` |
//! | arming is below a fall | `plant.hardware.arm_angle_rad` ≤ `plant.fall_angle_rad` |
//! | an SLCAN adapter knows the bit rate | `plant.hardware.can.bit_rate` in the `dialect`'s table |
//! | heartbeats are not lost by jitter | `can.heartbeat_timeout_s` ≥ 2 / `can.heartbeat_rate_hz` |
//! | one Set_Limits frame | `can.vel_limit_turn_s` and `can.current_limit_a` both or neither |
//! | MIT motors can give the torque | `plant.hardware.torque_limit_nm` ≤ the `can.mit_model`'s range |
//! | the bus carries the traffic | `can.bit_rate` (and `can.data_bit_rate` for CAN-FD) against the command and cyclic message rates |
//! | CAN-FD needs an FD adapter | `can.protocol = "moteus"` needs `can.interface` fdcanusb or socketcan |
//! | CAN faults need CAN | `emulator.fault` = motor-error, node-lost, bus-off, drive-timeout need `profile = "can"` |

use super::rig::MAX_DURATION_S;
use crate::checker::Checker;
use crate::error::ConfigError;
use crate::hardware::{CanInterface, CanMotors};
use crate::schema::{
    CanSection, ControllerSection, DelaySourceName, EmulatorSection, FaultName, HardwareSection, JitterName,
    LaunchFile, PlantBackend, PlantSection, RigSection, SwitchingLawName,
};
use twip_bridge::can::load::{MAX_SAFE_LOAD, bus_load};
use twip_bridge::can::mit::MitRanges;
use twip_bridge::can::odrive::OdriveLimits;
use twip_bridge::can::slcan::Dialect;
use twip_plant::PlantConfig;
use twip_shared_types::{TimeNs, seconds_to_ns};

/// The plant's integration grid and the periods on it, ns.
pub(super) struct Grid {
    /// `plant.step_s`.
    pub step_ns: TimeNs,
    /// `controller.period_s`.
    pub period_ns: TimeNs,
    /// `plant.sensor_period_s`.
    pub sensor_period_ns: TimeNs,
}

/// The rules between the core sections' keys (each key already in range); returns the grid.
pub(super) fn check(check: &Checker<'_>, file: &LaunchFile) -> Result<Grid, ConfigError> {
    let (c, p) = (&file.controller, &file.plant);
    if c.delay == DelaySourceName::Measured && c.max_delay_s < c.design_delay_s {
        return Err(check.inconsistent(
            ("controller.max_delay_s", c.max_delay_s),
            ("controller.design_delay_s", c.design_delay_s),
            "the predictor buffer must cover the design's delay: make controller.max_delay_s at least \
             controller.design_delay_s",
        ));
    }
    if c.switching_law == SwitchingLawName::Saturation {
        check.positive("controller.boundary_width", c.boundary_width)?;
    }
    let step = ("plant.step_s", p.step_s);
    let period_ns = whole_steps(check, ("controller.period_s", c.period_s), step)?;
    if p.backend != PlantBackend::Simulation && (p.delay.jitter != JitterName::None || p.delay.drift_s_per_s != 0.0) {
        return Err(check.error_with(
            "plant.delay",
            &["plant.backend"],
            &format!("{:?}", p.delay.jitter).to_lowercase(),
            "a varying delay applies to the simulated plant only (plant.backend = \"simulation\")",
        ));
    }
    if p.initial_state[0].abs() >= p.fall_angle_rad {
        return Err(check.error_with(
            "plant.initial_state[0]",
            &["plant.fall_angle_rad"],
            &p.initial_state[0].to_string(),
            &format!("|φ(0)| must be below plant.fall_angle_rad = {}", p.fall_angle_rad),
        ));
    }
    let sensor_period_ns = whole_steps(check, ("plant.sensor_period_s", p.sensor_period_s), step)?;
    let grid = Grid {
        step_ns: seconds_to_ns(p.step_s),
        period_ns,
        sensor_period_ns,
    };
    watchdogs(check, c, p, &grid)?;
    Ok(grid)
}

/// The `interval` in ns when it is a whole number of plant `step`s (both `(key, seconds)`, the
/// step already checked > 0); else an error naming both keys.
fn whole_steps(check: &Checker<'_>, interval: (&str, f64), step: (&str, f64)) -> Result<TimeNs, ConfigError> {
    let interval_ns = seconds_to_ns(interval.1);
    let step_ns = seconds_to_ns(step.1);
    if step_ns > 0 && interval_ns.is_multiple_of(step_ns) {
        Ok(interval_ns)
    } else {
        Err(check.inconsistent(
            interval,
            step,
            &format!(
                "{} must be divided by {} into whole steps (the plant integrates on that grid)",
                interval.0, step.0
            ),
        ))
    }
}

/// A watchdog must outlast this many periods of the stream it watches (plus its own check
/// interval), so that one or two late or lost samples are jitter, not a lost peer.
pub const WATCHDOG_MIN_PERIODS: u64 = 3;

/// The real-time timing keys against each other: each watchdog against the stream it watches
/// and the loop that checks it, the controller's sample wait and deadline budget against its
/// period. All are in range on their own; together they would fail a healthy run.
fn watchdogs(check: &Checker<'_>, c: &ControllerSection, p: &PlantSection, grid: &Grid) -> Result<(), ConfigError> {
    let (period_ns, sensor_period_ns) = (grid.period_ns, grid.sensor_period_ns);
    let s = |ns: TimeNs| ns as f64 / 1e9;
    let period = ("controller.period_s", c.period_s);
    let sensor_period = ("plant.sensor_period_s", p.sensor_period_s);
    // The plant hears a command every control period and looks at its watchdog once per sensor
    // period; the larger term is named beside the timeout.
    let need_ns = WATCHDOG_MIN_PERIODS * period_ns + sensor_period_ns;
    if seconds_to_ns(p.controller_timeout_s) < need_ns {
        let (partner, other) = if sensor_period_ns > WATCHDOG_MIN_PERIODS * period_ns {
            (sensor_period, period)
        } else {
            (period, sensor_period)
        };
        return Err(check.inconsistent_with(
            ("plant.controller_timeout_s", p.controller_timeout_s),
            partner,
            &[other.0],
            &format!(
                "the plant's command watchdog must outlast {WATCHDOG_MIN_PERIODS} control periods plus one \
                 plant.sensor_period_s (its check interval), {} s, or it latches zero torque in a healthy run; \
                 raise plant.controller_timeout_s or shorten {}",
                s(need_ns),
                partner.0
            ),
        ));
    }
    // The controller hears a state every sensor period and looks once per control period.
    let need_ns = WATCHDOG_MIN_PERIODS * sensor_period_ns + period_ns;
    if seconds_to_ns(c.plant_timeout_s) < need_ns {
        let (partner, other) = if period_ns > WATCHDOG_MIN_PERIODS * sensor_period_ns {
            (period, sensor_period)
        } else {
            (sensor_period, period)
        };
        return Err(check.inconsistent_with(
            ("controller.plant_timeout_s", c.plant_timeout_s),
            partner,
            &[other.0],
            &format!(
                "the controller's state watchdog must outlast {WATCHDOG_MIN_PERIODS} sensor periods plus one \
                 controller.period_s (its check interval), {} s, or it declares the plant lost in a healthy \
                 run; raise controller.plant_timeout_s or shorten {}",
                s(need_ns),
                partner.0
            ),
        ));
    }
    let sample_wait_ns = seconds_to_ns(c.sample_wait_s);
    let budget_ns = seconds_to_ns(c.lateness_budget_s);
    if sample_wait_ns >= period_ns {
        return Err(check.inconsistent(
            ("controller.sample_wait_s", c.sample_wait_s),
            ("controller.period_s", c.period_s),
            "a cycle's wait for its state must end within its period: make controller.sample_wait_s \
             shorter than controller.period_s",
        ));
    }
    if sample_wait_ns + seconds_to_ns(c.wake_lead_s) >= period_ns {
        return Err(check.inconsistent_with(
            ("controller.wake_lead_s", c.wake_lead_s),
            ("controller.sample_wait_s", c.sample_wait_s),
            &["controller.period_s"],
            "a cycle wakes controller.wake_lead_s before its sample and waits up to controller.sample_wait_s \
             after it, which must end within controller.period_s: shorten one of them",
        ));
    }
    if budget_ns > period_ns {
        return Err(check.inconsistent(
            ("controller.lateness_budget_s", c.lateness_budget_s),
            ("controller.period_s", c.period_s),
            "a cycle later than its period overran the next one yet would not count as a deadline miss: \
             make controller.lateness_budget_s at most controller.period_s",
        ));
    }
    if sample_wait_ns >= budget_ns {
        return Err(check.inconsistent(
            ("controller.sample_wait_s", c.sample_wait_s),
            ("controller.lateness_budget_s", c.lateness_budget_s),
            "the budget counts the wait for the state, so every cycle that waits its full \
             controller.sample_wait_s would be a deadline miss: make it shorter than \
             controller.lateness_budget_s",
        ));
    }
    if sample_wait_ns + seconds_to_ns(c.wake_lead_s) >= budget_ns {
        return Err(check.inconsistent_with(
            ("controller.wake_lead_s", c.wake_lead_s),
            ("controller.lateness_budget_s", c.lateness_budget_s),
            &["controller.sample_wait_s"],
            "the budget counts a cycle from its wake-up, controller.wake_lead_s before its sample, so one \
             that waits its full controller.sample_wait_s would be a deadline miss: make the two together \
             shorter than controller.lateness_budget_s",
        ));
    }
    Ok(())
}

/// `faults[i].at_s`: within the run (until stopped: within the longest run).
pub(super) fn fault_start(check: &Checker<'_>, i: usize, at_s: f64, rig: &RigSection) -> Result<(), ConfigError> {
    let horizon_s = if rig.duration_s == 0.0 {
        MAX_DURATION_S
    } else {
        rig.duration_s
    };
    if (0.0..=horizon_s).contains(&at_s) {
        return Ok(());
    }
    Err(check.error_with(
        &format!("faults[{i}].at_s"),
        &["rig.duration_s"],
        &at_s.to_string(),
        &format!("allowed [0, {horizon_s}] s (rig.duration_s)"),
    ))
}

/// `plant.hardware.arm_angle_rad`: upright for arming is below a fall.
pub(super) fn arm_angle(check: &Checker<'_>, h: &HardwareSection, plant: &PlantConfig) -> Result<(), ConfigError> {
    if (1e-4..=plant.fall_angle_rad).contains(&h.arm_angle_rad) {
        return Ok(());
    }
    Err(check.error_with(
        "plant.hardware.arm_angle_rad",
        &["plant.fall_angle_rad"],
        &h.arm_angle_rad.to_string(),
        "allowed (0, plant.fall_angle_rad] rad",
    ))
}

/// `plant.hardware.can.bit_rate` on an SLCAN adapter: one of its dialect's S0..S8.
pub(super) fn slcan_bit_rate(
    check: &Checker<'_>,
    c: &CanSection,
    interface: &CanInterface,
    dialect: Dialect,
) -> Result<(), ConfigError> {
    if matches!(interface, CanInterface::Slcan(_)) && dialect.setup_digit(c.bit_rate).is_none() {
        let rates = dialect.bit_rates().map(|r| r.to_string()).join(", ");
        return Err(check.error_with(
            "plant.hardware.can.bit_rate",
            &["plant.hardware.can.interface", "plant.hardware.can.dialect"],
            &c.bit_rate.to_string(),
            &format!(
                "one of {rates} (an SLCAN adapter's S0..S8 in the {:?} dialect)",
                c.dialect
            )
            .to_lowercase(),
        ));
    }
    Ok(())
}

/// `plant.hardware.can.interface`: CAN-FD frames need an FD adapter (an SLCAN adapter speaks
/// classic CAN only).
pub(super) fn fd_interface(
    check: &Checker<'_>,
    interface: &CanInterface,
    motors: &CanMotors,
) -> Result<(), ConfigError> {
    if motors.needs_fd() && matches!(interface, CanInterface::Slcan(_)) {
        return Err(check.error_with(
            "plant.hardware.can.interface",
            &["plant.hardware.can.protocol"],
            &interface.to_string(),
            "a CAN-FD interface for protocol = \"moteus\": \"fdcanusb:<serial port>\" or \"socketcan:<interface>\" \
             with FD enabled (SLCAN carries classic CAN only)",
        ));
    }
    Ok(())
}

/// `plant.hardware.can.heartbeat_timeout_s`: at least two heartbeat periods.
pub(super) fn heartbeats(check: &Checker<'_>, c: &CanSection) -> Result<(), ConfigError> {
    if c.heartbeat_timeout_s * c.heartbeat_rate_hz < 2.0 {
        return Err(check.error_with(
            "plant.hardware.can.heartbeat_timeout_s",
            &["plant.hardware.can.heartbeat_rate_hz"],
            &c.heartbeat_timeout_s.to_string(),
            &format!(
                "at least two heartbeat periods (2 / heartbeat_rate_hz = {} s)",
                2.0 / c.heartbeat_rate_hz
            ),
        ));
    }
    Ok(())
}

/// ODrive's Set_Limits: `vel_limit_turn_s` and `current_limit_a` together, or neither.
pub(super) fn odrive_limits(check: &Checker<'_>, c: &CanSection) -> Result<Option<OdriveLimits>, ConfigError> {
    match (c.vel_limit_turn_s, c.current_limit_a) {
        (None, None) => Ok(None),
        (Some(v), Some(a)) => Ok(Some(OdriveLimits {
            vel_limit_turn_s: v,
            current_limit_a: a,
        })),
        _ => Err(check.error_with(
            "plant.hardware.can.vel_limit_turn_s",
            &["plant.hardware.can.current_limit_a"],
            &format!("{:?} / current_limit_a {:?}", c.vel_limit_turn_s, c.current_limit_a),
            "both vel_limit_turn_s and current_limit_a, or neither (one Set_Limits frame)",
        )),
    }
}

/// MIT: the motor model's torque range covers `plant.hardware.torque_limit_nm`.
pub(super) fn mit_torque(
    check: &Checker<'_>,
    c: &CanSection,
    ranges: &MitRanges,
    torque_limit_nm: f64,
) -> Result<(), ConfigError> {
    let reach = f64::from(ranges.t_max.min(-ranges.t_min));
    if torque_limit_nm > reach {
        return Err(check.error_with(
            "plant.hardware.torque_limit_nm",
            &[
                "plant.hardware.can.protocol",
                "plant.hardware.can.mit_model",
                "plant.hardware.can.mit_ranges",
            ],
            &torque_limit_nm.to_string(),
            &format!(
                "at most {reach} N·m per motor: the torque range of plant.hardware.can.mit_model = \"{}\" \
                 (set plant.hardware.torque_limit_nm, or another model)",
                c.mit_model
            ),
        ));
    }
    Ok(())
}

/// `plant.hardware.can.bit_rate` carries the configured traffic (the drivers count their own:
/// commands at `controller.period_s`, cyclic messages, checks); returns the bus load, 0..1.
pub(super) fn bus_capacity(
    check: &Checker<'_>,
    c: &CanSection,
    motors: &CanMotors,
    control_period_ns: TimeNs,
) -> Result<f64, ConfigError> {
    let control_hz = 1e9 / control_period_ns.max(1) as f64;
    let (load, what) = match motors {
        CanMotors::Odrive(d, emulated) => (
            bus_load(d.bus_load_bits_per_s(emulated[0].heartbeat_period_ns), c.bit_rate),
            "two axes × (Set_Input_Torque per command + encoder estimates at plant.hardware.can.encoder_rate_hz \
             + heartbeats at plant.hardware.can.heartbeat_rate_hz + the torque check)",
        ),
        CanMotors::Mit(d, _) => (
            bus_load(d.bus_load_bits_per_s(control_period_ns, 8), c.bit_rate),
            "two motors × (a command and its 8-byte reply per command)",
        ),
        CanMotors::Moteus(d, _) => (
            d.bus_load(control_period_ns, c.bit_rate),
            "two controllers × (a 32-byte CAN-FD command with its query and a 24-byte reply per command, the \
             data phase at plant.hardware.can.data_bit_rate)",
        ),
    };
    if load > MAX_SAFE_LOAD {
        return Err(check.error_with(
            "plant.hardware.can.bit_rate",
            &[
                "plant.hardware.can.protocol",
                "plant.hardware.can.data_bit_rate",
                "plant.hardware.can.encoder_rate_hz",
                "plant.hardware.can.heartbeat_rate_hz",
                "controller.period_s",
            ],
            &c.bit_rate.to_string(),
            &format!(
                "a bus load of at most {:.0} %: the configured messages take {:.1} % of {} bit/s ({what}, \
                 {control_hz:.0} commands/s from controller.period_s): raise the bit rate or lower the rates",
                MAX_SAFE_LOAD * 100.0,
                load * 100.0,
                c.bit_rate,
            ),
        ));
    }
    Ok(load)
}

/// `emulator.fault`: the CAN robot's faults need the CAN profile.
pub(super) fn can_fault(check: &Checker<'_>, e: &EmulatorSection, can_profile: bool) -> Result<(), ConfigError> {
    let needs_can = matches!(
        e.fault,
        FaultName::MotorError | FaultName::NodeLost | FaultName::BusOff | FaultName::DriveTimeout
    );
    if needs_can && !can_profile {
        return Err(check.error_with(
            "emulator.fault",
            &["plant.hardware.profile"],
            &format!("{:?}", e.fault),
            "motor-error, node-lost, bus-off and drive-timeout need plant.hardware.profile = \"can\"",
        ));
    }
    Ok(())
}
