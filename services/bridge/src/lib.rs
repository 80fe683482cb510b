//! The bridge process: the plant role played by real motors (`plant.backend = "hardware"`).
//!
//! It talks to the rig exactly as `twip-rig plant` does (the same services and payloads: state
//! samples out, torque commands in, events, timing statistics, heartbeats) and to a
//! microcontroller over a serial port (docs/serial-protocol.md) through the pure
//! [`BridgeCore`]: each state sample is the estimate from the IMU and the encoders, stamped with
//! the instant it was measured on CLOCK_MONOTONIC; each torque command waits `plant.input_delay_s`
//! and gets the matched disturbances added before it goes out. The motion starts once the bridge
//! has armed (controller alive, pendulum held upright, `armed = true`). Every exit path disarms:
//! a [`DisarmReason`] becomes an event and a distinct exit code ([`exit_of`], [`RigExit`]).
//!
//! The CAN profile (`plant.hardware.profile = "can"`): the serial device is the IMU only; the
//! motors are CAN drives (ODrive CANSimple, MIT mode, or moteus over CAN-FD) behind a [`CanPort`]
//! (SLCAN adapter, fdcanusb or SocketCAN). Each tick the frames heard go to the driver and the frames it wants sent go out;
//! the acting instant includes the command frames' wire time; bus-off, a motor error and a lost
//! node disarm (the driver's estop/idle or exit-motor-mode frames go out on every disarm path,
//! and once more before the process exits).

pub mod can;
pub mod can_fd;
pub mod emulate;
pub mod probe;
pub mod serial;
mod shell;

use crate::can::{CanPort, TransportError};
use std::sync::atomic::AtomicBool;
use twip_bridge::arming::DisarmReason;
use twip_bridge::can::mit::MitMotors;
use twip_bridge::can::moteus::MoteusMotors;
use twip_bridge::can::odrive::OdriveMotors;
use twip_bridge::can::{CanFrame, frame_time_ns};
use twip_bridge::motors::{MotorDriver, SerialMotors};
use twip_common::exit::RigExit;
use twip_config::Scenario;
use twip_config::hardware::CanMotors;

/// The exit code of a disarm reason.
pub fn exit_of(reason: DisarmReason) -> RigExit {
    match reason {
        DisarmReason::Finished => RigExit::Finished,
        DisarmReason::FallAngle => RigExit::Fell,
        DisarmReason::ControllerSilence => RigExit::ServiceFailed,
        DisarmReason::DeviceFault => RigExit::DeviceFault,
        DisarmReason::DeviceSilence => RigExit::DeviceSilent,
        DisarmReason::BadFrameBurst => RigExit::BadFrames,
        DisarmReason::StaleSensor => RigExit::StaleSensor,
        DisarmReason::StopRequested => RigExit::Stopped,
        DisarmReason::LauncherLost => RigExit::LauncherLost,
        DisarmReason::Error => RigExit::BridgeError,
        DisarmReason::BusOff => RigExit::BusOff,
        DisarmReason::ImplausibleData => RigExit::ImplausibleData,
        DisarmReason::HelloMismatch => RigExit::HelloMismatch,
        DisarmReason::ProtocolVersion => RigExit::ProtocolVersion,
        DisarmReason::NoClockSync => RigExit::NoClockSync,
        DisarmReason::ProtocolViolation => RigExit::ProtocolViolation,
        DisarmReason::StaleLink => RigExit::StaleLink,
        DisarmReason::NotArmed => RigExit::NotArmed,
    }
}

/// Whether a hardware run drives the motors; its code is the `MotionStarted` event's value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DriveMode {
    /// The motors are driven.
    Drive = 0,
    /// A dry run: everything runs, the device is never armed, zero torque is sent.
    DryRun = 1,
    /// No-drive (`plant.hardware.armed = false`): no Arm, no torque command; the state only
    /// published.
    NoDrive = 2,
}

impl DriveMode {
    /// The mode of `arming`.
    pub fn of(arming: &twip_bridge::arming::ArmConfig) -> Self {
        if !arming.enabled {
            Self::NoDrive
        } else if arming.dry_run {
            Self::DryRun
        } else {
            Self::Drive
        }
    }
}

/// Bad samples logged one by one, at most; the rest are counted (the last log line).
const LOGGED_REJECTIONS: u32 = 10;

/// The loop period: ticks the core 4 000 times a second. Between ticks the bridge sleeps on its
/// ports: bytes are read as they come and a delayed command goes out at its own instant.
const LOOP_NS: u64 = 250_000;
/// From arming to the motion start, so every peer sees the start instant before it comes.
const START_MARGIN_NS: u64 = 50_000_000;
/// After the disarm, keep ticking this long so the stop frames go out.
const STOP_FLUSH_NS: u64 = 20_000_000;

/// What the shell needs of a motor driver beyond [`MotorDriver`]: its fault in words and its
/// warnings (a drive's settings that do not fit the rig).
pub trait ShellMotors: MotorDriver {
    /// The latched fault, named ("left ODrive (node 0): MOTOR_ERROR …").
    fn describe_fault(&self) -> Option<String> {
        None
    }
    /// Warnings since the last call.
    fn take_warnings(&mut self) -> Vec<String> {
        Vec::new()
    }
}

impl ShellMotors for SerialMotors {}

impl ShellMotors for OdriveMotors {
    fn describe_fault(&self) -> Option<String> {
        OdriveMotors::describe_fault(self)
    }
    fn take_warnings(&mut self) -> Vec<String> {
        OdriveMotors::take_warnings(self)
    }
}

impl ShellMotors for MitMotors {
    fn describe_fault(&self) -> Option<String> {
        MitMotors::describe_fault(self)
    }
}

impl ShellMotors for MoteusMotors {
    fn describe_fault(&self) -> Option<String> {
        MoteusMotors::describe_fault(self)
    }
    fn take_warnings(&mut self) -> Vec<String> {
        MoteusMotors::take_warnings(self)
    }
}

/// The CAN side of a bridge run: the transport and the wire time of one period's command.
struct CanLink {
    port: Box<dyn CanPort>,
    command_wire_ns: u64,
    frames: Vec<CanFrame>,
    dropped: u64,
    sent: u64,
    heard: u64,
    bus_off: bool,
}

impl CanLink {
    /// Sends the queued frames; a full queue drops (counted), bus-off is remembered.
    fn flush(&mut self) -> Result<(), TransportError> {
        for f in self.frames.drain(..) {
            match self.port.transmit(&f) {
                Ok(_) => self.sent += 1,
                Err(nb::Error::WouldBlock) => self.dropped += 1,
                Err(nb::Error::Other(TransportError::BusOff)) => self.bus_off = true,
                Err(nb::Error::Other(e)) => return Err(e),
            }
        }
        self.bus_off |= self.port.is_bus_off();
        Ok(())
    }
}

/// Runs the bridge until the end of the run, a disarm, or `stop`: the serial profile, or the
/// CAN profile with the configured protocol's driver.
pub fn run(scenario: &Scenario, stop: &AtomicBool) -> anyhow::Result<RigExit> {
    let hw = &scenario.hardware;
    let Some(can) = &hw.can else {
        return shell::run_with(scenario, stop, SerialMotors::new(hw.bridge.link.estimator.wheels), None);
    };
    let fd = can.motors.needs_fd().then_some(can.data_bit_rate);
    let port = crate::can::open(&can.interface, can.bit_rate, can.dialect, can.slcan_baud, fd)?;
    tracing::info!(
        "bridge: motors on {} at {} bit/s, configured bus load {:.1} %",
        can.interface,
        can.bit_rate,
        can.bus_load * 100.0
    );
    // One period's command: a torque frame per wheel, back to back.
    let command_wire_ns = match can.motors {
        CanMotors::Odrive(..) => CanFrame::standard(0, &[0; 4]).map_or(0, |f| 2 * frame_time_ns(&f, can.bit_rate)),
        CanMotors::Mit(..) => CanFrame::standard(0, &[0; 8]).map_or(0, |f| 2 * frame_time_ns(&f, can.bit_rate)),
        CanMotors::Moteus(c, _) => {
            let [command, _] = c.frames();
            2 * twip_bridge::can::frame_time_fd_ns(&command, can.bit_rate, can.data_bit_rate)
        }
    };
    let link = CanLink {
        port,
        command_wire_ns,
        frames: Vec::with_capacity(32),
        dropped: 0,
        sent: 0,
        heard: 0,
        bus_off: false,
    };
    match can.motors {
        CanMotors::Odrive(c, _) => {
            let motors = OdriveMotors::new(c).map_err(|e| anyhow::anyhow!("plant.hardware.can: {e}"))?;
            shell::run_with(scenario, stop, motors, Some(link))
        }
        CanMotors::Mit(c, _) => {
            let motors = MitMotors::new(c).map_err(|e| anyhow::anyhow!("plant.hardware.can: {e}"))?;
            shell::run_with(scenario, stop, motors, Some(link))
        }
        CanMotors::Moteus(c, _) => {
            let motors = MoteusMotors::new(c).map_err(|e| anyhow::anyhow!("plant.hardware.can: {e}"))?;
            shell::run_with(scenario, stop, motors, Some(link))
        }
    }
}
