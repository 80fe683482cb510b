//! The ODrive host driver: its configuration, its faults, and the CANSimple state machine that
//! the [`CanDriver`] skeleton runs for two axes ([`OdriveMotors`]).

use super::codec::*;
use crate::can::drive::{
    CanDriver, DriveSample, DriverFault, Outbox, Phase, Protocol, Settings, check_directions, check_distinct,
    check_nonzero, check_positive, side,
};
use crate::can::{CanFrame, Frame};
use crate::cause::DriveProtocol;
use crate::plausibility::{Field, Violation, finite_within};
use std::f64::consts::TAU;
use twip_shared_types::TimeNs;

/// Optional Set_Limits sent at arm (0.5's velocity limit also limits torque in torque mode).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdriveLimits {
    /// `controller.config.vel_limit`, turns/s (motor side).
    pub vel_limit_turn_s: f64,
    /// `motor.config.current_lim`, A.
    pub current_limit_a: f64,
}

/// The host driver's configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdriveConfig {
    /// Firmware generation.
    pub generation: OdriveGeneration,
    /// CAN node ids, [left, right] (0..=63).
    pub node_ids: [u8; 2],
    /// +1 when the drive's positive direction drives the wheel forward, else −1.
    pub direction: [f64; 2],
    /// Drive turns per wheel turn (1 when the drive's encoder reads the wheel).
    pub gear_ratio: f64,
    /// The encoder-estimate period the drives are set to, ns.
    pub encoder_period_ns: TimeNs,
    /// The control period, ns (encoder estimates must come at least this often).
    pub control_period_ns: TimeNs,
    /// No heartbeat for this long: the node is lost, ns.
    pub heartbeat_timeout_ns: TimeNs,
    /// Both axes must report closed loop within this long after the arm request, ns.
    pub arm_timeout_ns: TimeNs,
    /// Commands are clamped to ±this, N·m at the motor shaft.
    pub torque_limit_nm: f64,
    /// The motor's torque constant, N·m/A: lets the driver check a 0.5 drive's torque setpoint
    /// (Get_Iq) against the command. `None`: unchecked on 0.5 (0.6 has Get_Torques).
    pub torque_constant_nm_per_a: Option<f64>,
    /// Set_Limits sent at arm, if any.
    pub limits: Option<OdriveLimits>,
}

impl OdriveConfig {
    /// Defaults for a 1 kHz loop on drives set to send encoder estimates every 1 ms and
    /// heartbeats every 20 ms (0.5.6 defaults to 10 ms and 100 ms, `axis 0.5.6` axis.hpp
    /// l.57-58: at 100 ms, arming takes up to 100 ms to confirm and a lost node 100 ms more to
    /// detect; 20 ms costs 1.4 % of a 1 Mbit/s bus for two axes).
    pub fn defaults(generation: OdriveGeneration) -> Self {
        Self {
            generation,
            node_ids: [0, 1],
            direction: [1.0, -1.0],
            gear_ratio: 1.0,
            encoder_period_ns: 1_000_000,
            control_period_ns: 1_000_000,
            heartbeat_timeout_ns: 100_000_000,
            arm_timeout_ns: 200_000_000,
            torque_limit_nm: 1.0,
            torque_constant_nm_per_a: None,
            limits: None,
        }
    }

    /// The bus load of this driver and its two drives, bit/s (worst-case stuffing): per control
    /// period a Set_Input_Torque per axis, an encoder estimate per axis every
    /// `encoder_period_ns`, a heartbeat per axis every `heartbeat_period_ns` (the drives'
    /// setting), and the torque-setpoint check (an RTR and its answer per axis every 50 ms).
    pub fn bus_load_bits_per_s(&self, heartbeat_period_ns: TimeNs) -> f64 {
        use crate::can::frame_bits;
        let per_s = |period_ns: TimeNs| 1e9 / period_ns.max(1) as f64;
        let torque = f64::from(frame_bits(&frames::set_input_torque(0, 0.0)));
        let eight = f64::from(frame_bits(&frame(0, cmd::GET_ENCODER_ESTIMATES, &[0; 8])));
        let rtr = f64::from(frame_bits(&frames::request(0, cmd::GET_IQ)));
        let checked = self.generation == OdriveGeneration::Odrive06 || self.torque_constant_nm_per_a.is_some();
        let check = if checked {
            (rtr + eight) * per_s(TRAP_CHECK_PERIOD_NS)
        } else {
            0.0
        };
        2.0 * (torque * per_s(self.control_period_ns)
            + eight * per_s(self.encoder_period_ns)
            + eight * per_s(heartbeat_period_ns)
            + check)
    }

    /// Checks the values; the error names the field, the value and the allowed range.
    pub fn validate(&self) -> Result<(), String> {
        for (k, &id) in self.node_ids.iter().enumerate() {
            if id > 63 {
                return Err(format!(
                    "node_ids[{k}] = {id}: allowed 0..=63 (6-bit CANSimple node id)"
                ));
            }
        }
        check_distinct("node_ids", self.node_ids, "nodes")?;
        check_directions(&self.direction)?;
        check_positive("gear_ratio", self.gear_ratio)?;
        check_positive("torque_limit_nm", self.torque_limit_nm)?;
        check_nonzero(&[
            ("encoder_period_ns", self.encoder_period_ns),
            ("control_period_ns", self.control_period_ns),
            ("heartbeat_timeout_ns", self.heartbeat_timeout_ns),
            ("arm_timeout_ns", self.arm_timeout_ns),
        ])?;
        if let Some(kt) = self.torque_constant_nm_per_a {
            check_positive("torque_constant_nm_per_a", kt)?;
        }
        if let Some(l) = self.limits
            && !(l.vel_limit_turn_s > 0.0 && l.current_limit_a.is_finite() && l.current_limit_a > 0.0)
        {
            return Err(format!(
                "limits = {l:?}: vel_limit_turn_s allowed > 0 (inf disables), current_limit_a > 0"
            ));
        }
        Ok(())
    }
}

/// Why the ODrive driver stopped; its [`code`](DriverFault::code) is what `MotorHealth::Fault`
/// carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OdriveFault {
    /// A heartbeat reported an axis error (armed, or arming).
    AxisError {
        /// 0 left, 1 right.
        wheel: usize,
        /// The heartbeat's error word.
        axis_error: u32,
        /// The axis state then.
        state: u8,
    },
    /// An armed axis left closed-loop control with no error reported.
    LeftClosedLoop {
        /// 0 left, 1 right.
        wheel: usize,
        /// The state it went to.
        state: u8,
    },
    /// No heartbeat for longer than the timeout.
    HeartbeatLost {
        /// 0 left, 1 right.
        wheel: usize,
        /// Silent this long when detected, ns.
        silent_ns: TimeNs,
    },
    /// The axis did not reach closed loop within the arm timeout.
    ArmTimeout {
        /// 0 left, 1 right.
        wheel: usize,
        /// Its state then.
        state: u8,
    },
}

impl DriverFault for OdriveFault {
    fn wheel(&self) -> usize {
        match *self {
            Self::AxisError { wheel, .. }
            | Self::LeftClosedLoop { wheel, .. }
            | Self::HeartbeatLost { wheel, .. }
            | Self::ArmTimeout { wheel, .. } => wheel,
        }
    }

    /// 1 axis error, 2 left closed loop, 3 lost, 4 arm timeout.
    fn kind(&self) -> u16 {
        match self {
            Self::AxisError { .. } => 1,
            Self::LeftClosedLoop { .. } => 2,
            Self::HeartbeatLost { .. } => 3,
            Self::ArmTimeout { .. } => 4,
        }
    }

    /// The axis error; 0 for the faults the driver found itself.
    fn word(&self) -> u32 {
        match *self {
            Self::AxisError { axis_error, .. } => axis_error,
            _ => 0,
        }
    }
}

/// Error details asked from a drive after a heartbeat reported an error.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct ErrorDetail {
    motor_05: Option<u64>,
    encoder_05: Option<u32>,
    controller_05: Option<u32>,
    sensorless_05: Option<u32>,
    active_06: Option<u32>,
    disarm_reason_06: Option<u32>,
}

/// What the driver knows of one axis beyond the skeleton's bookkeeping.
#[derive(Clone, Copy, Debug, Default)]
struct AxisView {
    heartbeat: Option<Heartbeat>,
    detail: ErrorDetail,
    detail_asked: bool,
    encoder_ns: Option<TimeNs>,
    /// Encoder frames since `window_start_ns` (the rate is measured over a span of wall time).
    intervals: u32,
    window_start_ns: TimeNs,
    measured_period_ns: Option<TimeNs>,
    rate_checked: bool,
    torque_report: Option<f64>,
    trap_strikes: u32,
    warned_error: u32,
}

/// Encoder intervals averaged before the rate check, at least.
const RATE_CHECK_SAMPLES: u32 = 50;
/// The wall time the rate is measured over, at least: an adapter that hands over frames in
/// batches (USB transfers) stamps a batch's frames alike, so intervals alone could read 0 ms.
const RATE_WINDOW_NS: TimeNs = 200_000_000;
/// Heartbeats within this long after the arm request may predate it.
const ARM_GRACE_NS: TimeNs = 5_000_000;
/// The torque setpoint is checked against the command this often while armed.
const TRAP_CHECK_PERIOD_NS: TimeNs = 50_000_000;

/// The queue key of a CANSimple frame: its identifier and kind (a request is not a command).
type Key = (u32, bool);

fn queue(out: &mut Outbox<Key>, frame: CanFrame) {
    out.queue((frame.raw_id(), frame.is_remote_frame()), frame);
}

/// CANSimple's half of [`OdriveMotors`]: the configuration and what the driver tracks per axis.
#[derive(Clone, Debug)]
pub struct Odrive {
    config: OdriveConfig,
    axes: [AxisView; 2],
    /// The commands (the one before and the last, drive side) when the setpoint was asked.
    checked_nm: [Option<(f64, f64)>; 2],
    next_trap_check_ns: TimeNs,
}

/// Two ODrive axes (one per wheel) over CANSimple: the [`MotorDriver`](crate::motors::MotorDriver)
/// of the CAN profile.
///
/// Arming: Clear_Errors, optional Set_Limits, Set_Controller_Mode(TORQUE_CONTROL, PASSTHROUGH),
/// Set_Axis_State(CLOSED_LOOP_CONTROL); armed once both heartbeats (heard after the request)
/// report closed loop and no error. Every command is a Set_Input_Torque per axis. Every fault
/// (an axis error, an axis leaving closed loop, a lost heartbeat, an arm timeout) sends Estop,
/// zero torque and IDLE to both axes and latches until [`clear_fault`](CanDriver::clear_fault).
pub type OdriveMotors = CanDriver<Odrive>;

impl Odrive {
    /// The heartbeat error word and the details asked, by name.
    fn describe_errors(&self, wheel: usize, axis_error: u32) -> String {
        let g = self.config.generation;
        let d = &self.axes[wheel].detail;
        let mut s = format!("{}", FlagNames::new(u64::from(axis_error), g.axis_error_table()));
        match g {
            OdriveGeneration::Odrive05 => {
                let parts: [(&str, Option<u64>, FlagTable); 4] = [
                    ("MOTOR_ERROR", d.motor_05, MOTOR_ERRORS_05),
                    ("ENCODER_ERROR", d.encoder_05.map(u64::from), ENCODER_ERRORS_05),
                    ("CONTROLLER_ERROR", d.controller_05.map(u64::from), CONTROLLER_ERRORS_05),
                    ("SENSORLESS_ERROR", d.sensorless_05.map(u64::from), SENSORLESS_ERRORS_05),
                ];
                for (name, bits, table) in parts {
                    if let Some(bits) = bits.filter(|&b| b != 0) {
                        s.push_str(&format!("; {name}: {}", FlagNames::new(bits, table)));
                    }
                }
                if d.controller_05.is_some_and(|c| c & 1 != 0) {
                    s.push_str(
                        " (OVERSPEED: |vel| > vel_limit_tolerance × controller.config.vel_limit, \
                         checked in torque mode too: raise vel_limit or set enable_overspeed_error = False)",
                    );
                }
            }
            OdriveGeneration::Odrive06 => {
                if let Some(a) = d.active_06 {
                    s.push_str(&format!(
                        "; active_errors: {}",
                        FlagNames::new(u64::from(a), ODRIVE_ERRORS_06)
                    ));
                }
                if let Some(r) = d.disarm_reason_06 {
                    s.push_str(&format!(
                        "; disarm_reason: {}",
                        FlagNames::new(u64::from(r), ODRIVE_ERRORS_06)
                    ));
                }
            }
        }
        s
    }

    /// The Get_* requests that name the errors a heartbeat flags.
    fn ask_error_details(&self, wheel: usize, hb: &Heartbeat, out: &mut Outbox<Key>) {
        let node = self.config.node_ids[wheel];
        match (self.config.generation, hb.detail) {
            (
                OdriveGeneration::Odrive05,
                HeartbeatDetail::V05 {
                    motor_error,
                    encoder_error,
                    controller_error,
                    ..
                },
            ) => {
                if motor_error || hb.axis_error & 0x40 != 0 {
                    queue(out, frames::request(node, cmd::GET_ERROR));
                }
                if encoder_error || hb.axis_error & 0x100 != 0 {
                    queue(out, frames::request(node, cmd::GET_ENCODER_ERROR_05));
                }
                if controller_error || hb.axis_error & 0x200 != 0 {
                    queue(out, frames::request(node, cmd::GET_CONTROLLER_ERROR_05));
                }
                if hb.axis_error & 0x80 != 0 {
                    queue(out, frames::request(node, cmd::GET_SENSORLESS_ERROR_05));
                }
            }
            _ => queue(out, frames::request(node, cmd::GET_ERROR)),
        }
    }

    /// Counts an encoder frame of `wheel` at `now_ns` into the rate's window; the mean period
    /// when the first window closes off the configuration (slower than 1.5 × the control
    /// period, or off the configured period by half).
    fn measure_rate(&mut self, now_ns: TimeNs, wheel: usize) -> Option<TimeNs> {
        let (control_ns, expected_ns) = (self.config.control_period_ns, self.config.encoder_period_ns);
        let axis = &mut self.axes[wheel];
        let first = axis.encoder_ns.is_none();
        axis.encoder_ns = Some(now_ns);
        if first {
            axis.window_start_ns = now_ns;
            return None;
        }
        if axis.intervals == 0 && now_ns == axis.window_start_ns {
            // The rest of a batch stamped like the window's start: produced before it.
            return None;
        }
        axis.intervals += 1;
        let span = now_ns.saturating_sub(axis.window_start_ns);
        if axis.intervals < RATE_CHECK_SAMPLES || span < RATE_WINDOW_NS {
            return None;
        }
        let mean = span / u64::from(axis.intervals);
        axis.measured_period_ns = Some(mean);
        axis.intervals = 0;
        axis.window_start_ns = now_ns;
        if axis.rate_checked {
            return None;
        }
        axis.rate_checked = true;
        let slow = mean * 2 > control_ns * 3;
        let off = mean * 2 > expected_ns * 3 || mean * 3 < expected_ns * 2;
        (slow || off).then_some(mean)
    }
}

impl Protocol for Odrive {
    type Config = OdriveConfig;
    type Fault = OdriveFault;
    type Key = Key;
    const PROTOCOL: DriveProtocol = DriveProtocol::Odrive;

    fn new(config: OdriveConfig) -> Result<Self, String> {
        config.validate()?;
        Ok(Self {
            config,
            axes: [AxisView::default(); 2],
            checked_nm: [None; 2],
            next_trap_check_ns: 0,
        })
    }

    fn config(&self) -> &OdriveConfig {
        &self.config
    }

    fn settings(&self) -> Settings {
        let c = &self.config;
        Settings {
            torque_limit_nm: c.torque_limit_nm,
            silence_timeout_ns: c.heartbeat_timeout_ns,
            arm_timeout_ns: c.arm_timeout_ns,
            // 0.5.6 checks the watchdog in IDLE too (main.cpp l.410-420): feed it every period.
            idle_period_ns: c.control_period_ns,
        }
    }

    fn start_warnings(&self) -> Vec<String> {
        let c = &self.config;
        if c.encoder_period_ns <= c.control_period_ns {
            return Vec::new();
        }
        vec![format!(
            "ODrive encoder estimates are configured every {:.1} ms, slower than the control period \
             ({:.1} ms): set {} = {} on both axes",
            c.encoder_period_ns as f64 * 1e-6,
            c.control_period_ns as f64 * 1e-6,
            c.generation.encoder_rate_setting(),
            (c.control_period_ns / 1_000_000).max(1)
        )]
    }

    fn arm_warnings(&self, watchdog_ms: u16) -> Vec<String> {
        let g = self.config.generation;
        let mut w = vec![format!(
            "ODrive ({g}): the device watchdog cannot be checked over CANSimple; make sure \
             axis.config.watchdog_timeout = {:.3} and axis.config.enable_watchdog = True are saved on both axes \
             (every frame to an axis feeds it)",
            f64::from(watchdog_ms) * 1e-3
        )];
        if g == OdriveGeneration::Odrive05 && self.config.limits.is_none() {
            w.push(
                "ODrive 0.5: controller.config.vel_limit (default 2 turn/s) also limits torque in torque mode \
                 (enable_torque_mode_vel_limit, default True) and trips OVERSPEED above vel_limit_tolerance × \
                 vel_limit: set limits in the configuration (sent as Set_Limits) or raise vel_limit on the drives"
                    .to_string(),
            );
        }
        if g == OdriveGeneration::Odrive05 && self.config.torque_constant_nm_per_a.is_none() {
            w.push(
                "ODrive 0.5: no torque_constant_nm_per_a configured: the drive's torque setpoint (Get_Iq) is not \
                 checked against the commands"
                    .to_string(),
            );
        }
        w
    }

    fn who(&self, wheel: usize) -> String {
        format!("{} ODrive (node {})", side(wheel), self.config.node_ids[wheel])
    }

    /// "MOTOR_FAILED; MOTOR_ERROR: PHASE_RESISTANCE_OUT_OF_RANGE (state IDLE)".
    fn describe(&self, fault: &OdriveFault) -> String {
        match *fault {
            OdriveFault::AxisError {
                wheel,
                axis_error,
                state,
            } => format!(
                "{} (state {})",
                self.describe_errors(wheel, axis_error),
                axis_state_name(state)
            ),
            OdriveFault::LeftClosedLoop { state, .. } => {
                format!(
                    "left closed-loop control for {} with no error reported",
                    axis_state_name(state)
                )
            }
            OdriveFault::HeartbeatLost { silent_ns, .. } => format!(
                "heartbeat lost (silent {:.0} ms, timeout {:.0} ms)",
                silent_ns as f64 * 1e-6,
                self.config.heartbeat_timeout_ns as f64 * 1e-6
            ),
            OdriveFault::ArmTimeout { state, .. } => format!(
                "not in CLOSED_LOOP_CONTROL {:.0} ms after the arm request (state {}): is the axis calibrated?",
                self.config.arm_timeout_ns as f64 * 1e-6,
                axis_state_name(state)
            ),
        }
    }

    fn lost(&self, wheel: usize, silent_ns: TimeNs) -> OdriveFault {
        OdriveFault::HeartbeatLost { wheel, silent_ns }
    }

    fn arm_timeout(&self, wheel: usize) -> OdriveFault {
        let state = self.axes[wheel].heartbeat.map_or(0, |h| h.axis_state);
        OdriveFault::ArmTimeout { wheel, state }
    }

    fn torque(&self, wheel: usize, nm: f64) -> (f64, Key, CanFrame) {
        // No negative zero on the wire.
        let drive_nm = if nm == 0.0 {
            0.0
        } else {
            (nm * self.config.direction[wheel]) as f32
        };
        let f = frames::set_input_torque(self.config.node_ids[wheel], drive_nm);
        (nm, (f.raw_id(), false), f)
    }

    fn feeds(&self, wheel: usize, key: &Key) -> bool {
        key.0 == u32::from(can_id(self.config.node_ids[wheel], cmd::SET_INPUT_TORQUE))
    }

    fn disarm_frames(&self, wheel: usize, out: &mut Outbox<Key>) {
        let node = self.config.node_ids[wheel];
        queue(out, frames::set_input_torque(node, 0.0));
        queue(out, frames::set_axis_state(node, axis_state::IDLE));
    }

    /// Estop, zero torque, IDLE.
    fn stop_frames(&self, wheel: usize, out: &mut Outbox<Key>) {
        queue(out, frames::estop(self.config.node_ids[wheel]));
        self.disarm_frames(wheel, out);
    }

    fn on_arm(driver: &mut OdriveMotors, now_ns: TimeNs) {
        let c = driver.proto.config;
        for k in 0..2 {
            driver.proto.axes[k].trap_strikes = 0;
            let node = c.node_ids[k];
            let out = &mut driver.outbox;
            queue(out, frames::clear_errors(c.generation, node));
            if let Some(l) = c.limits {
                queue(
                    out,
                    frames::set_limits(node, l.vel_limit_turn_s as f32, l.current_limit_a as f32),
                );
            }
            queue(
                out,
                frames::set_controller_mode(node, CONTROL_MODE_TORQUE, INPUT_MODE_PASSTHROUGH),
            );
            queue(out, frames::set_input_torque(node, 0.0));
            queue(out, frames::set_axis_state(node, axis_state::CLOSED_LOOP_CONTROL));
        }
        driver.proto.next_trap_check_ns = now_ns + TRAP_CHECK_PERIOD_NS;
    }

    fn on_frame(driver: &mut OdriveMotors, now_ns: TimeNs, frame: &CanFrame) {
        if frame.is_extended() || frame.is_remote_frame() {
            return;
        }
        let (node, cmd) = split_id(frame.raw_id() as u16);
        let Some(wheel) = driver.proto.config.node_ids.iter().position(|&n| n == node) else {
            return;
        };
        let Some(message) = DriveMessage::decode(driver.proto.config.generation, cmd, frame.data()) else {
            return;
        };
        let detail = &mut driver.proto.axes[wheel].detail;
        match message {
            DriveMessage::Heartbeat(hb) => driver.on_heartbeat(now_ns, wheel, hb),
            DriveMessage::EncoderEstimates { pos_turns, vel_turns_s } => {
                driver.on_encoder(now_ns, wheel, pos_turns, vel_turns_s)
            }
            DriveMessage::MotorError05(e) => detail.motor_05 = Some(e),
            DriveMessage::EncoderError05(e) => detail.encoder_05 = Some(e),
            DriveMessage::ControllerError05(e) => detail.controller_05 = Some(e),
            DriveMessage::SensorlessError05(e) => detail.sensorless_05 = Some(e),
            DriveMessage::Error06 {
                active_errors,
                disarm_reason,
            } => {
                detail.active_06 = Some(active_errors);
                detail.disarm_reason_06 = Some(disarm_reason);
            }
            DriveMessage::Iq { setpoint_a, .. } => {
                if let Some(kt) = driver.proto.config.torque_constant_nm_per_a {
                    driver.torque_report(wheel, f64::from(setpoint_a) * kt);
                }
            }
            DriveMessage::Torques06 { target_nm, .. } => driver.torque_report(wheel, f64::from(target_nm)),
            DriveMessage::BusVoltageCurrent { .. } => {}
        }
    }

    /// Armed, the drives' torque setpoints are asked every 50 ms (see `on_torque_report`).
    fn poll(driver: &mut OdriveMotors, now_ns: TimeNs) {
        if driver.phase() != Phase::Armed || now_ns < driver.proto.next_trap_check_ns {
            return;
        }
        let c = driver.proto.config;
        driver.proto.next_trap_check_ns = now_ns + TRAP_CHECK_PERIOD_NS;
        let ask = match c.generation {
            OdriveGeneration::Odrive05 => c.torque_constant_nm_per_a.map(|_| cmd::GET_IQ),
            OdriveGeneration::Odrive06 => Some(cmd::GET_TORQUES_06),
        };
        let Some(ask) = ask else { return };
        let (previous, commanded) = (driver.previous_nm(), driver.commanded_nm());
        for k in 0..2 {
            let d = c.direction[k];
            driver.proto.checked_nm[k] = Some((previous[k] * d, commanded[k] * d));
            queue(&mut driver.outbox, frames::request(c.node_ids[k], ask));
        }
    }

    /// The drives' own torque setpoints when they report them (Get_Torques on 0.6, Get_Iq × the
    /// torque constant on 0.5), else the commanded torques.
    fn applied_nm(driver: &OdriveMotors) -> [f64; 2] {
        let commanded = driver.commanded_nm();
        [0, 1].map(|k| driver.proto.axes[k].torque_report.unwrap_or(commanded[k]))
    }
}

impl OdriveMotors {
    /// The newest heartbeat of each wheel.
    pub fn heartbeats(&self) -> [Option<Heartbeat>; 2] {
        [self.proto.axes[0].heartbeat, self.proto.axes[1].heartbeat]
    }

    /// The measured encoder-estimate period of each wheel (the mean over the last window of at
    /// least 50 intervals and 200 ms), ns.
    pub fn measured_encoder_period_ns(&self) -> [Option<TimeNs>; 2] {
        [
            self.proto.axes[0].measured_period_ns,
            self.proto.axes[1].measured_period_ns,
        ]
    }

    fn on_heartbeat(&mut self, now_ns: TimeNs, wheel: usize, hb: Heartbeat) {
        if hb.axis_error != 0 && self.phase() == Phase::Disarmed && self.fault().is_none() {
            let axis = &mut self.proto.axes[wheel];
            if axis.warned_error != hb.axis_error {
                axis.warned_error = hb.axis_error;
                let text = format!(
                    "{}: reports {} while disarmed (cleared at arm)",
                    self.proto.who(wheel),
                    FlagNames::new(
                        u64::from(hb.axis_error),
                        self.proto.config.generation.axis_error_table()
                    )
                );
                self.warn(text);
            }
        }
        self.heard(wheel, now_ns);
        let axis = &mut self.proto.axes[wheel];
        axis.heartbeat = Some(hb);
        if hb.axis_error == 0 {
            axis.detail_asked = false;
            axis.detail = ErrorDetail::default();
            axis.warned_error = 0;
        } else if !axis.detail_asked {
            axis.detail_asked = true;
            // Before a trip's Estop, so that the answer shows the drive's own errors.
            self.proto.ask_error_details(wheel, &hb, &mut self.outbox);
        }
        self.heartbeat_phase(now_ns, wheel, hb);
    }

    fn heartbeat_phase(&mut self, now_ns: TimeNs, wheel: usize, hb: Heartbeat) {
        let closed = hb.axis_state == axis_state::CLOSED_LOOP_CONTROL;
        let fault = match self.phase() {
            Phase::Arming { since_ns } if now_ns.saturating_sub(since_ns) < ARM_GRACE_NS => None,
            Phase::Arming { .. } | Phase::Armed if hb.axis_error != 0 => Some(OdriveFault::AxisError {
                wheel,
                axis_error: hb.axis_error,
                state: hb.axis_state,
            }),
            Phase::Arming { .. } => {
                self.set_ready(wheel, closed);
                None
            }
            Phase::Armed if !closed => Some(OdriveFault::LeftClosedLoop {
                wheel,
                state: hb.axis_state,
            }),
            Phase::Armed | Phase::Disarmed => None,
        };
        if let Some(f) = fault {
            self.trip(f);
        }
    }

    /// Checks an encoder estimate (see [`CanDriver::check_sample`]); a bad one is rejected and
    /// the axis keeps its last good reading.
    fn on_encoder(&mut self, now_ns: TimeNs, wheel: usize, pos_turns: f32, vel_turns_s: f32) {
        let c = self.proto.config;
        let pos = f64::from(pos_turns);
        let w = wheel as u8;
        let sample = DriveSample {
            angle: pos,
            rate: f64::from(vel_turns_s),
            period_ns: c.encoder_period_ns,
            unit_per_rad: c.gear_ratio / TAU,
            // An f32's rounding at this position, and a thousandth of a turn.
            quantum: 1e-3 + pos.abs() * f64::from(f32::EPSILON),
            fields: (Field::OdrivePosition(w), Field::OdriveVelocity(w)),
        };
        match self.check_sample(now_ns, wheel, &sample) {
            Ok(r) => self.accept(wheel, &r),
            Err(v) => {
                // A bad sample: the axis keeps its last good reading.
                self.reject(v);
                return;
            }
        }
        if let Some(mean) = self.proto.measure_rate(now_ns, wheel) {
            let text = format!(
                "{}: encoder estimates arrive every {:.2} ms (configured {:.2} ms, control period {:.2} ms): set \
                 {} = {} on the drive",
                self.proto.who(wheel),
                mean as f64 * 1e-6,
                c.encoder_period_ns as f64 * 1e-6,
                c.control_period_ns as f64 * 1e-6,
                c.generation.encoder_rate_setting(),
                (c.control_period_ns / 1_000_000).max(1)
            );
            self.warn(text);
        }
        let scale = c.direction[wheel] * TAU / c.gear_ratio;
        let rate = f64::from(vel_turns_s) * scale;
        self.read_wheel(now_ns, wheel, pos * scale, rate.is_finite().then_some(rate));
    }

    /// A torque setpoint a drive reports: finite and within twice the configured limit.
    fn check_torque_report(&self, wheel: usize, drive_nm: f64) -> Result<(), Violation> {
        finite_within(
            Field::OdriveTorque(wheel as u8),
            drive_nm,
            2.0 * self.proto.config.torque_limit_nm,
        )
    }

    fn torque_report(&mut self, wheel: usize, drive_nm: f64) {
        match self.check_torque_report(wheel, drive_nm) {
            Ok(()) => self.on_torque_report(wheel, drive_nm),
            Err(v) => self.reject(v),
        }
    }

    /// The drive's torque setpoint against the command: 0.5.6 limits torque near the velocity
    /// limit even in torque mode (`controller 0.5.6` controller.cpp l.137-141 and l.387-394,
    /// `enable_torque_mode_vel_limit = true`, `vel_limit = 2` turn/s, `vel_gain = 1/6`
    /// N·m/(turn/s) by default, controller.hpp l.28-47): at standstill that caps torque at
    /// 0.33 N·m.
    ///
    /// The drive answers at once while its control loop may still act on the command before:
    /// a strike needs both commands of one sign and the setpoint under 80 % of the smaller.
    fn on_torque_report(&mut self, wheel: usize, drive_nm: f64) {
        let c = self.proto.config;
        self.proto.axes[wheel].torque_report = Some(drive_nm * c.direction[wheel]);
        let Some((before, last)) = self.proto.checked_nm[wheel].take() else {
            return;
        };
        let commanded = if before.abs() < last.abs() { before } else { last };
        if self.phase() != Phase::Armed || before * last <= 0.0 || commanded.abs() < 0.1 * c.torque_limit_nm {
            return;
        }
        let axis = &mut self.proto.axes[wheel];
        if drive_nm * commanded.signum() >= 0.8 * commanded.abs() {
            axis.trap_strikes = 0;
            return;
        }
        axis.trap_strikes += 1;
        if axis.trap_strikes != 3 {
            return;
        }
        let hint = match c.generation {
            OdriveGeneration::Odrive05 => {
                "ODrive 0.5 limits torque near controller.config.vel_limit even in torque mode \
                 (enable_torque_mode_vel_limit, default True; vel_limit default 2 turn/s): set \
                 axis.controller.config.enable_torque_mode_vel_limit = False or raise vel_limit \
                 (Set_Limits), and check motor.config.current_lim"
            }
            OdriveGeneration::Odrive06 => {
                "check controller.config.enable_torque_mode_vel_limit / vel_limit, \
                 motor.config.current_lim and motor.config.torque_lim"
            }
        };
        let text = format!(
            "{}: the drive's torque setpoint is {drive_nm:.3} N·m for a command of {commanded:.3} N·m: {hint}",
            self.proto.who(wheel)
        );
        self.warn(text);
    }
}

#[cfg(test)]
mod tests {
    use super::super::emulator::{EmulatedOdrive, EmulatedOdriveConfig};
    use super::*;
    use crate::can::drive::testing::{MS, Rig, bytes};
    use crate::can::{DriveFault, EmulatedDrive, ShaftTruth};
    use crate::motors::{MotorDriver, MotorHealth};
    use crate::plausibility::{Check, WheelLimits};

    /// Two emulated axes (set up by `tweak`) and the host driver on one bus.
    fn two_axes(
        generation: OdriveGeneration,
        tweak: impl Fn(&mut EmulatedOdriveConfig),
    ) -> Rig<OdriveMotors, EmulatedOdrive> {
        let mut config = OdriveConfig::defaults(generation);
        config.gear_ratio = 2.0;
        config.torque_constant_nm_per_a = Some(0.05);
        let drives = [0, 1].map(|k| {
            let mut c = EmulatedOdriveConfig::for_rig(generation, config.node_ids[k], 2.0, 50);
            tweak(&mut c);
            EmulatedOdrive::new(c)
        });
        Rig::new(OdriveMotors::new(config).unwrap(), drives)
    }

    /// Arms after 150 ms disarmed, within 200 ms.
    fn arm(rig: &mut Rig<OdriveMotors, EmulatedOdrive>) {
        rig.run(150, None);
        assert_eq!(rig.host.health(), MotorHealth::Disarmed);
        rig.host.arm(rig.now, 50);
        let armed = rig.run_until(200, Some([0.0; 2]), |h| h.health() == MotorHealth::Armed);
        assert!(
            armed,
            "not armed: {:?} {:?}",
            rig.host.health(),
            rig.host.describe_fault()
        );
    }

    #[test]
    fn arms_commands_and_reads_the_wheels() {
        for generation in [OdriveGeneration::Odrive05, OdriveGeneration::Odrive06] {
            let mut rig = two_axes(generation, |_| {});
            assert_eq!(rig.host.health(), MotorHealth::Unknown);
            arm(&mut rig);
            // The arm sequence, per node, in order.
            let node1: Vec<u8> = rig
                .sent
                .iter()
                .filter(|f| split_id(f.raw_id() as u16).0 == 1)
                .map(|f| split_id(f.raw_id() as u16).1)
                .skip_while(|&c| c != cmd::CLEAR_ERRORS)
                .take(4)
                .collect();
            assert_eq!(
                node1,
                vec![
                    cmd::CLEAR_ERRORS,
                    cmd::SET_CONTROLLER_MODE,
                    cmd::SET_INPUT_TORQUE,
                    cmd::SET_AXIS_STATE
                ]
            );
            assert!(
                rig.drives
                    .iter()
                    .all(|d| d.axis_state() == axis_state::CLOSED_LOOP_CONTROL)
            );
            // Torque reaches the shafts with the mounting direction (left +1, right −1).
            rig.run(5, Some([0.5, 0.25]));
            assert_eq!(rig.drives[0].shaft_torque_nm(), 0.5);
            assert_eq!(rig.drives[1].shaft_torque_nm(), -0.25);
            // And is clamped to the host's limit (1 N·m).
            rig.run(2, Some([3.0, -3.0]));
            assert_eq!(rig.drives[0].shaft_torque_nm(), 1.0);
            assert_eq!(rig.drives[1].shaft_torque_nm(), 1.0);
            // The shafts (motor side, gear 2) at one motor turn forward each: half a wheel turn.
            rig.shaft = [
                ShaftTruth {
                    angle_rad: TAU,
                    rate_rad_s: TAU,
                },
                ShaftTruth {
                    angle_rad: -TAU,
                    rate_rad_s: -TAU,
                },
            ];
            rig.host.take_wheels();
            rig.run(3, Some([0.0; 2]));
            let w = rig.host.take_wheels().unwrap();
            for k in 0..2 {
                assert!((w.angle_rad[k] - TAU / 2.0).abs() < 1e-6, "{generation} {w:?}");
                assert!((w.rate_rad_s[k].unwrap() - TAU / 2.0).abs() < 1e-6);
            }
            assert_eq!(w.t_us, rig.now / 1000);
            // Disarm = idle, zero torque.
            rig.host.disarm(rig.now);
            rig.run(2, None);
            assert!(rig.drives.iter().all(|d| d.axis_state() == axis_state::IDLE));
            assert_eq!(rig.host.health(), MotorHealth::Disarmed);
        }
    }

    /// After the fault: Estop, zero torque and IDLE to both nodes, in that order.
    fn assert_stop_frames(sent: &[CanFrame], from: usize) {
        for node in [0u8, 1] {
            let ours: Vec<&CanFrame> = sent[from..]
                .iter()
                .filter(|f| split_id(f.raw_id() as u16).0 == node && !f.is_remote_frame())
                .collect();
            let at = ours
                .iter()
                .position(|f| split_id(f.raw_id() as u16).1 == cmd::ESTOP)
                .unwrap_or_else(|| panic!("no Estop to node {node}"));
            assert_eq!(
                bytes(ours[at + 1]),
                bytes(&frames::set_input_torque(node, 0.0)),
                "node {node}"
            );
            assert_eq!(
                bytes(ours[at + 2]),
                bytes(&frames::set_axis_state(node, axis_state::IDLE))
            );
            // Every torque command after the stop is zero.
            for f in &ours[at..] {
                if split_id(f.raw_id() as u16).1 == cmd::SET_INPUT_TORQUE {
                    assert_eq!(f.data(), &[0, 0, 0, 0]);
                }
            }
        }
    }

    #[test]
    fn a_motor_error_is_a_named_fault_and_stops_both_axes() {
        let mut rig = two_axes(OdriveGeneration::Odrive05, |_| {});
        arm(&mut rig);
        rig.run(10, Some([0.5, 0.5]));
        let before = rig.sent.len();
        rig.drives[1].inject(DriveFault::MotorError);
        rig.run(120, Some([0.5, 0.5]));
        assert_eq!(rig.host.health(), MotorHealth::Fault(0x11));
        assert_eq!(
            rig.host.describe_fault().unwrap(),
            "right ODrive (node 1): MOTOR_FAILED; MOTOR_ERROR: CURRENT_LIMIT_VIOLATION (state IDLE)"
        );
        assert_stop_frames(&rig.sent, before);
        assert!(rig.drives.iter().all(|d| d.shaft_torque_nm() == 0.0));
        // Commands after the fault are zero, and arming is refused until the fault is cleared.
        rig.host.arm(rig.now, 50);
        rig.run(200, Some([0.5, 0.5]));
        assert_eq!(rig.drives[0].shaft_torque_nm(), 0.0);
        assert_eq!(rig.host.health(), MotorHealth::Fault(0x11));
    }

    #[test]
    fn the_06_error_is_named_from_get_error() {
        let mut rig = two_axes(OdriveGeneration::Odrive06, |_| {});
        arm(&mut rig);
        rig.drives[0].inject(DriveFault::MotorError);
        rig.run(120, Some([0.2, 0.2]));
        assert_eq!(rig.host.health(), MotorHealth::Fault(0x10));
        assert_eq!(
            rig.host.describe_fault().unwrap(),
            "left ODrive (node 0): CURRENT_LIMIT_VIOLATION; active_errors: CURRENT_LIMIT_VIOLATION; \
             disarm_reason: CURRENT_LIMIT_VIOLATION (state IDLE)"
        );
    }

    #[test]
    fn a_lost_heartbeat_is_a_fault_and_the_lost_drive_stops_on_its_watchdog() {
        let mut rig = two_axes(OdriveGeneration::Odrive05, |_| {});
        arm(&mut rig);
        rig.run(5, Some([0.5, 0.5]));
        let before = rig.sent.len();
        rig.drives[0].inject(DriveFault::Lost);
        // Cut off, the left drive is no longer fed: 50 ms later its watchdog idles it.
        rig.run(60, Some([0.5, 0.5]));
        assert_eq!(rig.drives[0].shaft_torque_nm(), 0.0);
        assert_eq!(rig.drives[0].axis_error(), 0x800);
        let mut detected = None;
        for k in 0..500 {
            rig.step(Some([0.5, 0.5]));
            if rig.host.health() != MotorHealth::Armed {
                detected = Some(k);
                break;
            }
        }
        assert_eq!(
            rig.host.health(),
            MotorHealth::Fault(0x30),
            "{:?}",
            rig.host.describe_fault()
        );
        assert!(detected.is_some());
        assert!(
            rig.host
                .describe_fault()
                .unwrap()
                .starts_with("left ODrive (node 0): heartbeat lost")
        );
        assert_stop_frames(&rig.sent, before);
        assert_eq!(rig.drives[1].shaft_torque_nm(), 0.0);
    }

    #[test]
    fn a_silent_host_trips_the_drives_watchdog_which_the_host_then_names() {
        let mut rig = two_axes(OdriveGeneration::Odrive06, |_| {});
        arm(&mut rig);
        rig.run(5, Some([0.5, 0.5]));
        rig.host_alive = false;
        rig.run(49, None);
        assert_eq!(rig.drives[0].shaft_torque_nm(), 0.5, "fed until 49 ms ago");
        rig.run(2, None);
        assert!(
            rig.drives
                .iter()
                .all(|d| d.shaft_torque_nm() == 0.0 && d.axis_state() == axis_state::IDLE)
        );
        rig.host_alive = true;
        rig.run(120, Some([0.5, 0.5]));
        let text = rig.host.describe_fault().unwrap();
        assert!(text.contains("WATCHDOG_TIMER_EXPIRED"), "{text}");
    }

    #[test]
    fn closed_loop_is_refused_while_the_cause_of_an_error_remains() {
        let mut rig = two_axes(OdriveGeneration::Odrive05, |_| {});
        rig.drives[0].inject(DriveFault::MotorError);
        rig.run(150, None);
        let warnings = rig.host.take_warnings();
        assert!(
            warnings
                .iter()
                .any(|w| w.contains("left ODrive (node 0): reports MOTOR_FAILED while disarmed")),
            "{warnings:?}"
        );
        rig.host.arm(rig.now, 50);
        rig.run(200, Some([0.5, 0.5]));
        assert_eq!(rig.host.health(), MotorHealth::Fault(0x10));
        assert_eq!(rig.drives[0].axis_state(), axis_state::IDLE);
        // The cause gone and the fault cleared, the next arm succeeds.
        rig.drives[0].inject(DriveFault::Restore);
        rig.host.clear_fault();
        arm(&mut rig);
    }

    #[test]
    fn a_slow_encoder_rate_is_measured_and_the_setting_named() {
        for (generation, setting) in [
            (OdriveGeneration::Odrive05, "axis.config.can.encoder_rate_ms = 1"),
            (OdriveGeneration::Odrive06, "axis.config.can.encoder_msg_rate_ms = 1"),
        ] {
            // The drives left at 0.5.6's default of 10 ms.
            let mut rig = two_axes(generation, |c| c.encoder_period_ns = 10 * MS);
            rig.run(700, None);
            let p = rig.host.measured_encoder_period_ns();
            assert_eq!(p, [Some(10 * MS); 2]);
            let warnings = rig.host.take_warnings();
            assert_eq!(
                warnings.iter().filter(|w| w.contains(setting)).count(),
                2,
                "{warnings:?}"
            );
            // At 1 ms: no warning.
            let mut rig = two_axes(generation, |_| {});
            rig.run(700, None);
            assert_eq!(rig.host.measured_encoder_period_ns(), [Some(MS); 2]);
            assert!(rig.host.take_warnings().is_empty());
        }
    }

    #[test]
    fn encoder_frames_handed_over_in_batches_read_their_true_rate() {
        // An adapter on USB may hand over a backlog at once, every frame stamped alike (here
        // the first 100 ms, then 10 ms at a time): the rate is measured over wall time, so 1 ms
        // frames read 1 ms and nothing is warned (intervals alone read 0.00 ms).
        let mut rig = two_axes(OdriveGeneration::Odrive06, |_| {});
        let mut batch = Vec::new();
        for _ in 0..700 {
            rig.now += MS;
            for (d, s) in rig.drives.iter_mut().zip(rig.shaft) {
                d.poll(rig.now, s, &mut |f| batch.push(f));
            }
            if rig.now >= 100 * MS && rig.now.is_multiple_of(10 * MS) {
                for f in batch.drain(..) {
                    rig.host.on_can(rig.now, &f);
                }
            }
        }
        let periods = rig.host.measured_encoder_period_ns();
        for p in periods {
            let p = p.unwrap_or_default();
            assert!(p.abs_diff(MS) <= MS / 20, "{periods:?}");
        }
        let warnings = rig.host.take_warnings();
        assert!(!warnings.iter().any(|w| w.contains("encoder")), "{warnings:?}");
    }

    #[test]
    fn the_05_velocity_limit_in_torque_mode_is_detected_and_set_limits_cures_it() {
        // 0.5.6 defaults: vel_limit 2 turn/s, vel_gain 1/6: at standstill torque ≤ 1/3 N·m.
        let trap = |c: &mut EmulatedOdriveConfig| c.torque_mode_vel_limit = Some((2.0, 1.0 / 6.0));
        let mut rig = two_axes(OdriveGeneration::Odrive05, trap);
        arm(&mut rig);
        let arm_warnings = rig.host.take_warnings();
        assert!(arm_warnings.iter().any(|w| w.contains("watchdog cannot be checked")));
        assert!(arm_warnings.iter().any(|w| w.contains("vel_limit")));
        rig.run(200, Some([0.9, 0.9]));
        assert!((rig.drives[0].shaft_torque_nm() - 1.0 / 3.0).abs() < 1e-9);
        let w = rig.host.take_warnings();
        assert_eq!(
            w.iter().filter(|w| w.contains("enable_torque_mode_vel_limit")).count(),
            2,
            "{w:?}"
        );
        assert!(w[0].contains("0.333 N·m for a command of 0.900 N·m"), "{w:?}");

        let mut rig = two_axes(OdriveGeneration::Odrive05, trap);
        let mut config = *rig.host.config();
        config.limits = Some(OdriveLimits {
            vel_limit_turn_s: f64::INFINITY,
            current_limit_a: 20.0,
        });
        rig.host = OdriveMotors::new(config).unwrap();
        arm(&mut rig);
        rig.run(200, Some([0.9, 0.9]));
        assert!((rig.drives[0].shaft_torque_nm() - 0.9).abs() < 1e-6);
        assert!(!rig.host.take_warnings().iter().any(|w| w.contains("setpoint")));
    }

    #[test]
    fn a_fast_changing_command_is_no_torque_cut() {
        // No velocity limit: commands that flip sign every period draw no warning.
        let mut rig = two_axes(OdriveGeneration::Odrive06, |_| {});
        arm(&mut rig);
        rig.host.take_warnings();
        for k in 0..600 {
            let t = if k % 2 == 0 { 0.9 } else { -0.9 };
            rig.step(Some([t, 0.3 + 0.6 * f64::from(k % 7) / 6.0]));
        }
        let w = rig.host.take_warnings();
        assert!(w.is_empty(), "{w:?}");
    }

    #[test]
    fn bus_load_from_the_frame_lengths() {
        // Worst-case bits of a standard frame of n bytes, 3-bit interframe space included:
        // 8n + 47 + ⌊(34 + 8n − 1)/4⌋ → 4 bytes: 95, 8 bytes: 135, RTR (no data field): 55.
        // At 1 kHz, encoder estimates every 1 ms, heartbeats every 20 ms, checks every 50 ms:
        // 2·(1000·95 + 1000·135 + 50·135 + 20·(55 + 135)) = 481 100 bit/s: 48 % of 1 Mbit/s.
        let mut c = OdriveConfig::defaults(OdriveGeneration::Odrive06);
        assert!((c.bus_load_bits_per_s(20 * MS) - 481_100.0).abs() < 1e-6);
        // 0.5 without a torque constant: no check; heartbeats at the firmware's 100 ms.
        c.generation = OdriveGeneration::Odrive05;
        assert!((c.bus_load_bits_per_s(100 * MS) - 2.0 * (95_000.0 + 135_000.0 + 1350.0)).abs() < 1e-6);
    }

    #[test]
    fn bad_configurations_are_refused_with_the_field_named() {
        let mut c = OdriveConfig::defaults(OdriveGeneration::Odrive05);
        c.node_ids = [0, 64];
        assert!(OdriveMotors::new(c).unwrap_err().contains("node_ids[1] = 64"));
        c.node_ids = [2, 2];
        assert!(OdriveMotors::new(c).unwrap_err().contains("distinct"));
        let mut c = OdriveConfig::defaults(OdriveGeneration::Odrive06);
        c.direction[0] = 0.5;
        assert!(OdriveMotors::new(c).unwrap_err().contains("direction[0] = 0.5"));
        assert_eq!(
            OdriveGeneration::from_name("odrive-0.6"),
            Some(OdriveGeneration::Odrive06)
        );
        assert_eq!(OdriveGeneration::from_name("odrive-0.4"), None);
    }

    /// An encoder-estimate frame of `node`.
    fn estimate(node: u8, pos_turns: f32, vel_turns_s: f32) -> CanFrame {
        frame(node, cmd::GET_ENCODER_ESTIMATES, &two_f32(pos_turns, vel_turns_s))
    }

    /// A driver with the paper's wheel bounds (100 rad/s, 400 rad/s²... through a 2:1 gear).
    fn bounded() -> OdriveMotors {
        let mut config = OdriveConfig::defaults(OdriveGeneration::Odrive06);
        config.gear_ratio = 2.0;
        let mut m = OdriveMotors::new(config).unwrap();
        m.set_wheel_limits(WheelLimits {
            rate_rad_s: 100.0,
            accel_rad_s2: 400.0,
        });
        m
    }

    #[test]
    fn implausible_encoder_estimates_are_rejected_and_never_read() {
        // 100 rad/s at the wheel = 100 · 2 / 2π = 31.8 turns/s at the drive.
        let cases: [(f32, f32, Field, Check); 5] = [
            (f32::NAN, 0.0, Field::OdrivePosition(0), Check::NotFinite),
            (0.0, f32::INFINITY, Field::OdriveVelocity(0), Check::NotFinite),
            (0.0, 1e30, Field::OdriveVelocity(0), Check::Range),
            // 1 ms after 0: 1000 turns is no wheel's motion.
            (1000.0, 0.0, Field::OdrivePosition(0), Check::Jump),
            // 30 turns/s (possible) while the position stands still.
            (0.0, 30.0, Field::OdriveVelocity(0), Check::RateMismatch),
        ];
        for (pos, vel, field, check) in cases {
            let mut m = bounded();
            m.on_can(0, &estimate(0, 0.0, 0.0));
            m.on_can(0, &estimate(1, 0.0, 0.0));
            assert_eq!(m.take_rejection(), None);
            let before = m.take_wheels();
            assert!(before.is_some());
            m.on_can(MS, &estimate(0, pos, vel));
            let v = m.take_rejection().unwrap_or_else(|| panic!("{pos} {vel} accepted"));
            assert_eq!((v.field, v.check), (field, check), "{v}");
            assert_eq!(m.take_wheels(), None, "a rejected estimate made a reading");
        }
        // A plausible one still reads: 0.01 turns in 1 ms at 10 turns/s.
        let mut m = bounded();
        m.on_can(0, &estimate(0, 0.0, 10.0));
        m.on_can(0, &estimate(1, 0.0, 10.0));
        m.on_can(MS, &estimate(0, 0.01, 10.0));
        assert_eq!(m.take_rejection(), None);
        assert!(m.take_wheels().is_some());
    }

    #[test]
    fn estimates_an_adapter_hands_over_in_a_batch_are_bounded_by_the_period() {
        // Five frames 1 ms apart on the bus, stamped alike: each step is bounded by the
        // configured 1 ms, not by a zero interval, and the rate check stands aside.
        let mut m = bounded();
        m.on_can(0, &estimate(0, 0.0, 10.0));
        for k in 1..=5 {
            m.on_can(10 * MS, &estimate(0, 0.01 * k as f32, 10.0));
            assert_eq!(m.take_rejection(), None, "{k}");
        }
    }

    #[test]
    fn a_torque_report_beyond_twice_the_limit_is_not_taken() {
        let mut m = bounded();
        let report = |nm: f32| frame(0, cmd::GET_TORQUES_06, &two_f32(nm, nm));
        m.on_can(0, &report(f32::NAN));
        assert_eq!(m.take_rejection().map(|v| v.check), Some(Check::NotFinite));
        m.on_can(0, &report(2.5));
        assert_eq!(
            m.take_rejection().map(|v| (v.field, v.check)),
            Some((Field::OdriveTorque(0), Check::Range))
        );
        m.on_can(0, &report(0.5));
        assert_eq!(m.take_rejection(), None);
    }

    #[test]
    fn the_links_bad_sample_accounting_takes_the_drivers_rejections() {
        use crate::arming::DisarmReason;
        use crate::core::BridgeConfig;
        use crate::host::{Control, HostLink};
        let config = BridgeConfig::defaults(&twip_plant::PlantConfig::paper()).link;
        let mut link = HostLink::new(
            config,
            OdriveMotors::new(OdriveConfig::defaults(OdriveGeneration::Odrive06)).unwrap(),
            0,
        );
        for k in 0..11u64 {
            link.receive_can(k * MS, &estimate(0, f32::NAN, 0.0), |_| {});
        }
        assert_eq!(link.bad_samples().of(Field::OdrivePosition(0)), 11);
        let t = link.poll(11 * MS, &Control::idle(false), |_| {});
        assert_eq!(
            t,
            Some(crate::arming::Transition::Disarmed(DisarmReason::ImplausibleData))
        );
        assert!(
            link.cause()
                .is_some_and(|(_, d)| d.to_string().contains("ODrive pos_estimate[left] = NaN")),
            "{:?}",
            link.cause()
        );
    }

    #[test]
    fn the_watchdog_runs_in_idle_too_and_a_disarmed_host_feeds_it() {
        let config = EmulatedOdriveConfig::for_rig(OdriveGeneration::Odrive05, 0, 1.0, 50);
        let mut d = EmulatedOdrive::new(config);
        d.poll(50 * MS, ShaftTruth::default(), &mut |_| {});
        assert_eq!(d.axis_error(), 0);
        d.poll(51 * MS, ShaftTruth::default(), &mut |_| {});
        assert_eq!((d.axis_error(), d.axis_state()), (0x800, axis_state::IDLE));
        // Behind a live, disarmed host: no error for a second.
        let mut rig = two_axes(OdriveGeneration::Odrive05, |_| {});
        rig.run(1000, None);
        assert!(rig.drives.iter().all(|d| d.axis_error() == 0));
        assert!(rig.host.take_warnings().is_empty());
        assert!(rig.drives.iter().all(|d| d.shaft_torque_nm() == 0.0));
    }
}
