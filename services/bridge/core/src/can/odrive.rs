//! ODrive CANSimple: the protocol of ODrive v3 firmware 0.5.x and of ODrive Pro/S1/Micro firmware
//! 0.6.x, a host driver for two wheels ([`OdriveMotors`]) and an emulated drive
//! ([`EmulatedOdrive`]).
//!
//! Sources (cited below by short name):
//! - `can_simple 0.5.6`: odriverobotics/ODrive tag fw-v0.5.6, Firmware/communication/can/
//!   can_simple.{hpp,cpp} (command ids, payloads, heartbeat layout, the watchdog fed by every frame).
//! - `enums 0.5.6`: same tag, tools/odrive/enums.py (generated from Firmware/odrive-interface.yaml).
//! - `controller 0.5.6`: same tag, Firmware/MotorControl/controller.{hpp,cpp} (the velocity limit
//!   in torque mode, its defaults).
//! - `axis 0.5.6`: same tag, Firmware/MotorControl/axis.{hpp,cpp} (state machine, watchdog,
//!   CAN message rate defaults).
//! - `arduino 0.6`: odriverobotics/ODriveArduino src/can_simple_messages.hpp and src/ODriveEnums.h
//!   (the 0.6 messages and enums).
//!
//! One node is one axis: the 11-bit identifier is `node_id << 5 | cmd_id`, payloads are
//! little-endian, floats IEEE-754 f32; positions in turns, velocities in turns/s, torques in N·m.
//! CANSimple carries no timestamps: a reading is stamped with the instant it was heard.
//!
//! The device watchdog (`axis.config.enable_watchdog`, `axis.config.watchdog_timeout`) cannot be
//! read or written over CANSimple: 0.5.6 has no message for it (can_simple.hpp's command list),
//! and 0.6 reaches configuration only through the endpoint-access messages whose endpoint ids
//! are specific to each firmware build (its flat_endpoints.json). So the driver cannot check it:
//! it warns at every arm with the settings to make, and relies on the command stream feeding it
//! (0.5.6: every frame addressed to the axis feeds it, can_simple.cpp `do_command`).

use super::{CanFrame, DriveFault, EmulatedDrive, Frame, ShaftTruth};
use crate::cause::{Detail, DriveProtocol};
use crate::message::Message;
use crate::motors::{MotorDriver, MotorHealth, WheelReading};
use crate::plausibility::{self, Field, ReplyChecks, Violation, WheelTrack, finite_within};
use std::f64::consts::TAU;
use std::fmt;
use twip_shared_types::TimeNs;

/// CANSimple command ids (the low 5 bits of the identifier).
pub mod cmd {
    /// 0.6: Get_Version (RTR). 0.5: the CANopen NMT id (unused).
    pub const GET_VERSION: u8 = 0x00;
    /// Heartbeat, drive → host, cyclic.
    pub const HEARTBEAT: u8 = 0x01;
    /// Estop: no payload; latches ESTOP_REQUESTED and disarms.
    pub const ESTOP: u8 = 0x02;
    /// 0.5: Get_Motor_Error (u64). 0.6: Get_Error (u32 active errors, u32 disarm reason).
    pub const GET_ERROR: u8 = 0x03;
    /// 0.5 only: Get_Encoder_Error (u32). (0.6: RxSdo.)
    pub const GET_ENCODER_ERROR_05: u8 = 0x04;
    /// 0.5 only: Get_Sensorless_Error (u32). (0.6: TxSdo.)
    pub const GET_SENSORLESS_ERROR_05: u8 = 0x05;
    /// Set_Axis_State (u32).
    pub const SET_AXIS_STATE: u8 = 0x07;
    /// Get_Encoder_Estimates: f32 position (turns), f32 velocity (turns/s); cyclic.
    pub const GET_ENCODER_ESTIMATES: u8 = 0x09;
    /// Set_Controller_Mode: u32 control mode, u32 input mode.
    pub const SET_CONTROLLER_MODE: u8 = 0x0B;
    /// Set_Input_Torque: f32 N·m.
    pub const SET_INPUT_TORQUE: u8 = 0x0E;
    /// Set_Limits: f32 velocity limit (turns/s), f32 current limit (A).
    pub const SET_LIMITS: u8 = 0x0F;
    /// Get_Iq: f32 Iq setpoint, f32 Iq measured (A).
    pub const GET_IQ: u8 = 0x14;
    /// Reboot.
    pub const REBOOT: u8 = 0x16;
    /// Get_Bus_Voltage_Current: f32 V, f32 A.
    pub const GET_BUS_VOLTAGE_CURRENT: u8 = 0x17;
    /// Clear_Errors (0.6: u8 identify flag; 0.5: no payload).
    pub const CLEAR_ERRORS: u8 = 0x18;
    /// 0.5: Get_ADC_Voltage. 0.6: Get_Torques (f32 target, f32 estimate, N·m).
    pub const GET_TORQUES_06: u8 = 0x1C;
    /// 0.5: Get_Controller_Error (u32). 0.6: Get_Powers.
    pub const GET_CONTROLLER_ERROR_05: u8 = 0x1D;
}

/// Axis states (`enums 0.5.6` and `arduino 0.6` agree).
pub mod axis_state {
    /// Idle: PWM off.
    pub const IDLE: u8 = 1;
    /// Closed-loop control.
    pub const CLOSED_LOOP_CONTROL: u8 = 8;
}

/// Control mode TORQUE_CONTROL (both generations).
pub const CONTROL_MODE_TORQUE: u32 = 1;
/// Input mode PASSTHROUGH (both generations).
pub const INPUT_MODE_PASSTHROUGH: u32 = 1;

/// The 11-bit identifier of `cmd` for `node` (6-bit node id).
pub fn can_id(node: u8, cmd: u8) -> u16 {
    (u16::from(node & 0x3F) << 5) | u16::from(cmd & 0x1F)
}

/// (node, command) of a CANSimple identifier.
pub fn split_id(id: u16) -> (u8, u8) {
    (((id >> 5) & 0x3F) as u8, (id & 0x1F) as u8)
}

/// The firmware generation: several messages differ, so it is configured, never guessed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OdriveGeneration {
    /// ODrive v3.x, firmware 0.5.x.
    Odrive05,
    /// ODrive Pro / S1 / Micro, firmware 0.6.x.
    Odrive06,
}

impl OdriveGeneration {
    /// The configuration name: `"odrive-0.5"` or `"odrive-0.6"`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Odrive05 => "odrive-0.5",
            Self::Odrive06 => "odrive-0.6",
        }
    }

    /// Parses a configuration name.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "odrive-0.5" => Some(Self::Odrive05),
            "odrive-0.6" => Some(Self::Odrive06),
            _ => None,
        }
    }

    /// The drive setting of the encoder-estimate period, ms.
    pub fn encoder_rate_setting(self) -> &'static str {
        match self {
            Self::Odrive05 => "axis.config.can.encoder_rate_ms",
            Self::Odrive06 => "axis.config.can.encoder_msg_rate_ms",
        }
    }

    /// The drive setting of the heartbeat period, ms.
    pub fn heartbeat_rate_setting(self) -> &'static str {
        match self {
            Self::Odrive05 => "axis.config.can.heartbeat_rate_ms",
            Self::Odrive06 => "axis.config.can.heartbeat_msg_rate_ms",
        }
    }

    /// The axis error table the heartbeat's first word is decoded with.
    pub fn axis_error_table(self) -> &'static [(u64, &'static str)] {
        match self {
            Self::Odrive05 => AXIS_ERRORS_05,
            Self::Odrive06 => ODRIVE_ERRORS_06,
        }
    }

    /// WATCHDOG_TIMER_EXPIRED in the heartbeat's error word.
    pub fn watchdog_error(self) -> u32 {
        match self {
            Self::Odrive05 => 0x0000_0800,
            Self::Odrive06 => 0x0100_0000,
        }
    }

    /// ESTOP_REQUESTED in the heartbeat's error word.
    pub fn estop_error(self) -> u32 {
        match self {
            Self::Odrive05 => 0x0000_4000,
            Self::Odrive06 => 0x0200_0000,
        }
    }
}

impl fmt::Display for OdriveGeneration {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// (bit, name) pairs of a firmware error enum.
pub type FlagTable = &'static [(u64, &'static str)];

/// 0.5.x `ODrive.Axis.Error` (`enums 0.5.6`, l.97-110).
pub const AXIS_ERRORS_05: &[(u64, &str)] = &[
    (0x0000_0001, "INVALID_STATE"),
    (0x0000_0040, "MOTOR_FAILED"),
    (0x0000_0080, "SENSORLESS_ESTIMATOR_FAILED"),
    (0x0000_0100, "ENCODER_FAILED"),
    (0x0000_0200, "CONTROLLER_FAILED"),
    (0x0000_0800, "WATCHDOG_TIMER_EXPIRED"),
    (0x0000_1000, "MIN_ENDSTOP_PRESSED"),
    (0x0000_2000, "MAX_ENDSTOP_PRESSED"),
    (0x0000_4000, "ESTOP_REQUESTED"),
    (0x0002_0000, "HOMING_WITHOUT_ENDSTOP"),
    (0x0004_0000, "OVER_TEMP"),
    (0x0008_0000, "UNKNOWN_POSITION"),
];

/// 0.5.x `ODrive.Motor.Error` (u64; `enums 0.5.6`, l.112-140).
pub const MOTOR_ERRORS_05: &[(u64, &str)] = &[
    (0x0000_0001, "PHASE_RESISTANCE_OUT_OF_RANGE"),
    (0x0000_0002, "PHASE_INDUCTANCE_OUT_OF_RANGE"),
    (0x0000_0008, "DRV_FAULT"),
    (0x0000_0010, "CONTROL_DEADLINE_MISSED"),
    (0x0000_0080, "MODULATION_MAGNITUDE"),
    (0x0000_0400, "CURRENT_SENSE_SATURATION"),
    (0x0000_1000, "CURRENT_LIMIT_VIOLATION"),
    (0x0001_0000, "MODULATION_IS_NAN"),
    (0x0002_0000, "MOTOR_THERMISTOR_OVER_TEMP"),
    (0x0004_0000, "FET_THERMISTOR_OVER_TEMP"),
    (0x0008_0000, "TIMER_UPDATE_MISSED"),
    (0x0010_0000, "CURRENT_MEASUREMENT_UNAVAILABLE"),
    (0x0020_0000, "CONTROLLER_FAILED"),
    (0x0040_0000, "I_BUS_OUT_OF_RANGE"),
    (0x0080_0000, "BRAKE_RESISTOR_DISARMED"),
    (0x0100_0000, "SYSTEM_LEVEL"),
    (0x0200_0000, "BAD_TIMING"),
    (0x0400_0000, "UNKNOWN_PHASE_ESTIMATE"),
    (0x0800_0000, "UNKNOWN_PHASE_VEL"),
    (0x1000_0000, "UNKNOWN_TORQUE"),
    (0x2000_0000, "UNKNOWN_CURRENT_COMMAND"),
    (0x4000_0000, "UNKNOWN_CURRENT_MEASUREMENT"),
    (0x8000_0000, "UNKNOWN_VBUS_VOLTAGE"),
    (0x1_0000_0000, "UNKNOWN_VOLTAGE_COMMAND"),
    (0x2_0000_0000, "UNKNOWN_GAINS"),
    (0x4_0000_0000, "CONTROLLER_INITIALIZING"),
    (0x8_0000_0000, "UNBALANCED_PHASES"),
];

/// 0.5.x `ODrive.Encoder.Error` (`enums 0.5.6`, l.153-164).
pub const ENCODER_ERRORS_05: &[(u64, &str)] = &[
    (0x001, "UNSTABLE_GAIN"),
    (0x002, "CPR_POLEPAIRS_MISMATCH"),
    (0x004, "NO_RESPONSE"),
    (0x008, "UNSUPPORTED_ENCODER_MODE"),
    (0x010, "ILLEGAL_HALL_STATE"),
    (0x020, "INDEX_NOT_FOUND_YET"),
    (0x040, "ABS_SPI_TIMEOUT"),
    (0x080, "ABS_SPI_COM_FAIL"),
    (0x100, "ABS_SPI_NOT_READY"),
    (0x200, "HALL_NOT_CALIBRATED_YET"),
];

/// 0.5.x `ODrive.Controller.Error` (`enums 0.5.6`, l.142-151).
pub const CONTROLLER_ERRORS_05: &[(u64, &str)] = &[
    (0x01, "OVERSPEED"),
    (0x02, "INVALID_INPUT_MODE"),
    (0x04, "UNSTABLE_GAIN"),
    (0x08, "INVALID_MIRROR_AXIS"),
    (0x10, "INVALID_LOAD_ENCODER"),
    (0x20, "INVALID_ESTIMATE"),
    (0x40, "INVALID_CIRCULAR_RANGE"),
    (0x80, "SPINOUT_DETECTED"),
];

/// 0.5.x `ODrive.SensorlessEstimator.Error` (`enums 0.5.6`, l.166-169).
pub const SENSORLESS_ERRORS_05: &[(u64, &str)] = &[(0x1, "UNSTABLE_GAIN"), (0x2, "UNKNOWN_CURRENT_MEASUREMENT")];

/// 0.6.x `ODrive.Error` (the heartbeat's error word, active errors and disarm reason;
/// `arduino 0.6` ODriveEnums.h l.90-114).
pub const ODRIVE_ERRORS_06: &[(u64, &str)] = &[
    (0x0000_0001, "INITIALIZING"),
    (0x0000_0002, "SYSTEM_LEVEL"),
    (0x0000_0004, "TIMING_ERROR"),
    (0x0000_0008, "MISSING_ESTIMATE"),
    (0x0000_0010, "BAD_CONFIG"),
    (0x0000_0020, "DRV_FAULT"),
    (0x0000_0040, "MISSING_INPUT"),
    (0x0000_0100, "DC_BUS_OVER_VOLTAGE"),
    (0x0000_0200, "DC_BUS_UNDER_VOLTAGE"),
    (0x0000_0400, "DC_BUS_OVER_CURRENT"),
    (0x0000_0800, "DC_BUS_OVER_REGEN_CURRENT"),
    (0x0000_1000, "CURRENT_LIMIT_VIOLATION"),
    (0x0000_2000, "MOTOR_OVER_TEMP"),
    (0x0000_4000, "INVERTER_OVER_TEMP"),
    (0x0000_8000, "VELOCITY_LIMIT_VIOLATION"),
    (0x0001_0000, "POSITION_LIMIT_VIOLATION"),
    (0x0100_0000, "WATCHDOG_TIMER_EXPIRED"),
    (0x0200_0000, "ESTOP_REQUESTED"),
    (0x0400_0000, "SPINOUT_DETECTED"),
    (0x0800_0000, "BRAKE_RESISTOR_DISARMED"),
    (0x1000_0000, "THERMISTOR_DISCONNECTED"),
    (0x4000_0000, "CALIBRATION_ERROR"),
];

/// 0.6.x `ODrive.ProcedureResult` (`arduino 0.6` ODriveEnums.h l.117-134).
pub const PROCEDURE_RESULTS_06: &[&str] = &[
    "SUCCESS",
    "BUSY",
    "CANCELLED",
    "DISARMED",
    "NO_RESPONSE",
    "POLE_PAIR_CPR_MISMATCH",
    "PHASE_RESISTANCE_OUT_OF_RANGE",
    "PHASE_INDUCTANCE_OUT_OF_RANGE",
    "UNBALANCED_PHASES",
    "INVALID_MOTOR_TYPE",
    "ILLEGAL_HALL_STATE",
    "TIMEOUT",
    "HOMING_WITHOUT_ENDSTOP",
    "INVALID_STATE",
    "NOT_CALIBRATED",
    "NOT_CONVERGING",
];

/// The name of an axis state (`enums 0.5.6` l.35-48; 0.6 adds 14-16).
pub fn axis_state_name(state: u8) -> &'static str {
    match state {
        0 => "UNDEFINED",
        1 => "IDLE",
        2 => "STARTUP_SEQUENCE",
        3 => "FULL_CALIBRATION_SEQUENCE",
        4 => "MOTOR_CALIBRATION",
        6 => "ENCODER_INDEX_SEARCH",
        7 => "ENCODER_OFFSET_CALIBRATION",
        8 => "CLOSED_LOOP_CONTROL",
        9 => "LOCKIN_SPIN",
        10 => "ENCODER_DIR_FIND",
        11 => "HOMING",
        12 => "ENCODER_HALL_POLARITY_CALIBRATION",
        13 => "ENCODER_HALL_PHASE_CALIBRATION",
        14 => "ANTICOGGING_CALIBRATION",
        15 => "HARMONIC_CALIBRATION",
        16 => "HARMONIC_CALIBRATION_COMMUTATION",
        _ => "UNKNOWN_STATE",
    }
}

/// A bit set shown by name: `MOTOR_FAILED|ENCODER_FAILED`, unknown bits in hex, `NONE` for 0.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FlagNames {
    /// The bits.
    pub bits: u64,
    /// (bit, name) pairs.
    pub table: &'static [(u64, &'static str)],
}

impl FlagNames {
    /// `bits` named through `table`.
    pub fn new(bits: u64, table: &'static [(u64, &'static str)]) -> Self {
        Self { bits, table }
    }
}

impl fmt::Display for FlagNames {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.bits == 0 {
            return f.write_str("NONE");
        }
        let mut rest = self.bits;
        let mut first = true;
        for &(bit, name) in self.table {
            if self.bits & bit != 0 {
                if !first {
                    f.write_str("|")?;
                }
                f.write_str(name)?;
                first = false;
                rest &= !bit;
            }
        }
        if rest != 0 {
            if !first {
                f.write_str("|")?;
            }
            write!(f, "0x{rest:X}")?;
        }
        Ok(())
    }
}

/// What a heartbeat says besides the error word and the state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HeartbeatDetail {
    /// 0.5.x: byte 5 motor error flag, byte 6 encoder error flag, byte 7 bit 0 controller error
    /// flag and bit 7 trajectory done (`can_simple 0.5.6` `send_heartbeat`, l.441-467).
    V05 {
        /// The motor has an error (ask Get_Motor_Error).
        motor_error: bool,
        /// The encoder has an error (ask Get_Encoder_Error).
        encoder_error: bool,
        /// The controller has an error (ask Get_Controller_Error).
        controller_error: bool,
        /// The trajectory is done.
        trajectory_done: bool,
    },
    /// 0.6.x: byte 5 procedure result, byte 6 bit 0 trajectory done (`arduino 0.6`
    /// `Heartbeat_msg_t`).
    V06 {
        /// The last procedure's result (`PROCEDURE_RESULTS_06`).
        procedure_result: u8,
        /// The trajectory is done.
        trajectory_done: bool,
    },
}

/// A decoded heartbeat.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Heartbeat {
    /// 0.5: `axis.error`; 0.6: the axis' active errors and disarm reason, OR-ed.
    pub axis_error: u32,
    /// The current axis state.
    pub axis_state: u8,
    /// The generation-specific bytes.
    pub detail: HeartbeatDetail,
}

impl Heartbeat {
    /// Decodes a heartbeat's 8 bytes for `generation`.
    pub fn decode(generation: OdriveGeneration, data: &[u8]) -> Option<Self> {
        if data.len() < 7 {
            return None;
        }
        let axis_error = u32::from_le_bytes([data[0], data[1], data[2], data[3]]);
        let detail = match generation {
            OdriveGeneration::Odrive05 => {
                let flags = data.get(7).copied().unwrap_or(0);
                HeartbeatDetail::V05 {
                    motor_error: data[5] & 1 != 0,
                    encoder_error: data[6] & 1 != 0,
                    controller_error: flags & 1 != 0,
                    trajectory_done: flags & 0x80 != 0,
                }
            }
            OdriveGeneration::Odrive06 => HeartbeatDetail::V06 {
                procedure_result: data[5],
                trajectory_done: data[6] & 1 != 0,
            },
        };
        Some(Self {
            axis_error,
            axis_state: data[4],
            detail,
        })
    }

    /// The 8 bytes a drive sends.
    pub fn encode(&self) -> [u8; 8] {
        let mut d = [0u8; 8];
        d[..4].copy_from_slice(&self.axis_error.to_le_bytes());
        d[4] = self.axis_state;
        match self.detail {
            HeartbeatDetail::V05 {
                motor_error,
                encoder_error,
                controller_error,
                trajectory_done,
            } => {
                d[5] = u8::from(motor_error);
                d[6] = u8::from(encoder_error);
                d[7] = u8::from(controller_error) | (u8::from(trajectory_done) << 7);
            }
            HeartbeatDetail::V06 {
                procedure_result,
                trajectory_done,
            } => {
                d[5] = procedure_result;
                d[6] = u8::from(trajectory_done);
            }
        }
        d
    }
}

fn frame(node: u8, cmd: u8, data: &[u8]) -> CanFrame {
    // Ids built by `can_id` are at most 0x7FF and payloads at most 8 bytes.
    CanFrame::standard(can_id(node, cmd), data).unwrap_or_else(|| unreachable!("11-bit id, ≤ 8 bytes"))
}

fn two_f32(a: f32, b: f32) -> [u8; 8] {
    let mut d = [0u8; 8];
    d[..4].copy_from_slice(&a.to_le_bytes());
    d[4..].copy_from_slice(&b.to_le_bytes());
    d
}

fn two_u32(a: u32, b: u32) -> [u8; 8] {
    let mut d = [0u8; 8];
    d[..4].copy_from_slice(&a.to_le_bytes());
    d[4..].copy_from_slice(&b.to_le_bytes());
    d
}

fn f32_at(data: &[u8], at: usize) -> Option<f32> {
    Some(f32::from_le_bytes(data.get(at..at + 4)?.try_into().ok()?))
}

fn u32_at(data: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(data.get(at..at + 4)?.try_into().ok()?))
}

/// Frames the host sends.
pub mod frames {
    use super::*;

    /// Set_Input_Torque of `nm` to `node`.
    pub fn set_input_torque(node: u8, nm: f32) -> CanFrame {
        frame(node, cmd::SET_INPUT_TORQUE, &nm.to_le_bytes())
    }

    /// Set_Axis_State `state` (u32, 4 bytes as in the firmware's DBC).
    pub fn set_axis_state(node: u8, state: u8) -> CanFrame {
        frame(node, cmd::SET_AXIS_STATE, &u32::from(state).to_le_bytes())
    }

    /// Set_Controller_Mode (control mode, input mode).
    pub fn set_controller_mode(node: u8, control_mode: u32, input_mode: u32) -> CanFrame {
        frame(node, cmd::SET_CONTROLLER_MODE, &two_u32(control_mode, input_mode))
    }

    /// Set_Limits (velocity limit turns/s, current limit A).
    pub fn set_limits(node: u8, vel_limit_turn_s: f32, current_limit_a: f32) -> CanFrame {
        frame(node, cmd::SET_LIMITS, &two_f32(vel_limit_turn_s, current_limit_a))
    }

    /// Clear_Errors: no payload on 0.5, one byte (identify = 0) on 0.6.
    pub fn clear_errors(generation: OdriveGeneration, node: u8) -> CanFrame {
        match generation {
            OdriveGeneration::Odrive05 => frame(node, cmd::CLEAR_ERRORS, &[]),
            OdriveGeneration::Odrive06 => frame(node, cmd::CLEAR_ERRORS, &[0]),
        }
    }

    /// Estop (no payload).
    pub fn estop(node: u8) -> CanFrame {
        frame(node, cmd::ESTOP, &[])
    }

    /// A Get_* request: `cmd` with the RTR bit, 8 bytes asked.
    pub fn request(node: u8, cmd: u8) -> CanFrame {
        CanFrame::standard_remote(can_id(node, cmd), 8).unwrap_or_else(|| unreachable!("11-bit id"))
    }
}

/// A message a drive sends, decoded for one generation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DriveMessage {
    /// Heartbeat.
    Heartbeat(Heartbeat),
    /// Encoder estimates: turns, turns/s.
    EncoderEstimates {
        /// Position, turns.
        pos_turns: f32,
        /// Velocity, turns/s.
        vel_turns_s: f32,
    },
    /// 0.5 Get_Motor_Error reply.
    MotorError05(u64),
    /// 0.5 Get_Encoder_Error reply.
    EncoderError05(u32),
    /// 0.5 Get_Sensorless_Error reply.
    SensorlessError05(u32),
    /// 0.5 Get_Controller_Error reply.
    ControllerError05(u32),
    /// 0.6 Get_Error reply.
    Error06 {
        /// Active errors.
        active_errors: u32,
        /// Why the axis last disarmed.
        disarm_reason: u32,
    },
    /// Get_Iq reply, A.
    Iq {
        /// Setpoint.
        setpoint_a: f32,
        /// Measured.
        measured_a: f32,
    },
    /// 0.6 Get_Torques reply, N·m.
    Torques06 {
        /// Target.
        target_nm: f32,
        /// Estimate.
        estimate_nm: f32,
    },
    /// Get_Bus_Voltage_Current reply.
    BusVoltageCurrent {
        /// V.
        volts: f32,
        /// A.
        amps: f32,
    },
}

impl DriveMessage {
    /// Decodes a drive's data frame (`cmd`, `data`) for `generation`; `None` for host commands,
    /// remote frames and unknown ids.
    pub fn decode(generation: OdriveGeneration, cmd: u8, data: &[u8]) -> Option<Self> {
        use OdriveGeneration::*;
        if data.len() < 8 && cmd != cmd::HEARTBEAT {
            return None;
        }
        Some(match (cmd, generation) {
            (cmd::HEARTBEAT, g) => Self::Heartbeat(Heartbeat::decode(g, data)?),
            (cmd::GET_ENCODER_ESTIMATES, _) => Self::EncoderEstimates {
                pos_turns: f32_at(data, 0)?,
                vel_turns_s: f32_at(data, 4)?,
            },
            (cmd::GET_ERROR, Odrive05) => Self::MotorError05(u64::from_le_bytes(data[..8].try_into().ok()?)),
            (cmd::GET_ERROR, Odrive06) => Self::Error06 {
                active_errors: u32_at(data, 0)?,
                disarm_reason: u32_at(data, 4)?,
            },
            (cmd::GET_ENCODER_ERROR_05, Odrive05) => Self::EncoderError05(u32_at(data, 0)?),
            (cmd::GET_SENSORLESS_ERROR_05, Odrive05) => Self::SensorlessError05(u32_at(data, 0)?),
            (cmd::GET_CONTROLLER_ERROR_05, Odrive05) => Self::ControllerError05(u32_at(data, 0)?),
            (cmd::GET_IQ, _) => Self::Iq {
                setpoint_a: f32_at(data, 0)?,
                measured_a: f32_at(data, 4)?,
            },
            (cmd::GET_TORQUES_06, Odrive06) => Self::Torques06 {
                target_nm: f32_at(data, 0)?,
                estimate_nm: f32_at(data, 4)?,
            },
            (cmd::GET_BUS_VOLTAGE_CURRENT, _) => Self::BusVoltageCurrent {
                volts: f32_at(data, 0)?,
                amps: f32_at(data, 4)?,
            },
            _ => return None,
        })
    }
}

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
        use super::frame_bits;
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
        if self.node_ids[0] == self.node_ids[1] {
            return Err(format!(
                "node_ids = {:?}: the two wheels need distinct nodes",
                self.node_ids
            ));
        }
        for (k, &d) in self.direction.iter().enumerate() {
            if d != 1.0 && d != -1.0 {
                return Err(format!("direction[{k}] = {d}: allowed 1 or -1"));
            }
        }
        if !(self.gear_ratio.is_finite() && self.gear_ratio > 0.0) {
            return Err(format!("gear_ratio = {}: allowed > 0", self.gear_ratio));
        }
        if !(self.torque_limit_nm.is_finite() && self.torque_limit_nm > 0.0) {
            return Err(format!("torque_limit_nm = {}: allowed > 0", self.torque_limit_nm));
        }
        for (name, v) in [
            ("encoder_period_ns", self.encoder_period_ns),
            ("control_period_ns", self.control_period_ns),
            ("heartbeat_timeout_ns", self.heartbeat_timeout_ns),
            ("arm_timeout_ns", self.arm_timeout_ns),
        ] {
            if v == 0 {
                return Err(format!("{name} = 0: allowed > 0"));
            }
        }
        if let Some(kt) = self.torque_constant_nm_per_a
            && !(kt.is_finite() && kt > 0.0)
        {
            return Err(format!("torque_constant_nm_per_a = {kt}: allowed > 0"));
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

/// Why the ODrive driver stopped; [`code`](Self::code) is what `MotorHealth::Fault` carries.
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

impl OdriveFault {
    /// The fault's code: kind × 16 + wheel (0x1_ axis error, 0x2_ left closed loop, 0x3_ lost,
    /// 0x4_ arm timeout).
    pub fn code(&self) -> u16 {
        let (kind, wheel) = match *self {
            Self::AxisError { wheel, .. } => (1, wheel),
            Self::LeftClosedLoop { wheel, .. } => (2, wheel),
            Self::HeartbeatLost { wheel, .. } => (3, wheel),
            Self::ArmTimeout { wheel, .. } => (4, wheel),
        };
        kind * 16 + wheel as u16
    }

    /// The drive's error word: the axis error, 0 for the faults the driver found itself.
    pub fn word(&self) -> u32 {
        match *self {
            Self::AxisError { axis_error, .. } => axis_error,
            _ => 0,
        }
    }

    /// The wheel concerned.
    pub fn wheel(&self) -> usize {
        match *self {
            Self::AxisError { wheel, .. }
            | Self::LeftClosedLoop { wheel, .. }
            | Self::HeartbeatLost { wheel, .. }
            | Self::ArmTimeout { wheel, .. } => wheel,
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

#[derive(Clone, Copy, Debug, Default)]
struct AxisView {
    heartbeat: Option<Heartbeat>,
    heard_ns: TimeNs,
    heartbeat_after_arm: bool,
    detail: ErrorDetail,
    detail_asked: bool,
    encoder_ns: Option<TimeNs>,
    /// Encoder frames since `window_start_ns` (the rate is measured over a span of wall time).
    intervals: u32,
    window_start_ns: TimeNs,
    measured_period_ns: Option<TimeNs>,
    rate_checked: bool,
    angle_rad: f64,
    rate_rad_s: f64,
    fresh: bool,
    torque_report: Option<f64>,
    trap_strikes: u32,
    warned_error: u32,
    track: WheelTrack,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Disarmed,
    Arming { since_ns: TimeNs },
    Armed,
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

/// Two ODrive axes (one per wheel) over CANSimple: the [`MotorDriver`] of the CAN profile.
///
/// Arming: Clear_Errors, optional Set_Limits, Set_Controller_Mode(TORQUE_CONTROL, PASSTHROUGH),
/// Set_Axis_State(CLOSED_LOOP_CONTROL); armed once both heartbeats (heard after the request)
/// report closed loop and no error. Every command is a Set_Input_Torque per axis. Every fault
/// (an axis error, an axis leaving closed loop, a lost heartbeat, an arm timeout) sends Estop,
/// zero torque and IDLE to both axes and latches until [`clear_fault`](Self::clear_fault).
#[derive(Clone, Debug)]
pub struct OdriveMotors {
    config: OdriveConfig,
    axes: [AxisView; 2],
    phase: Phase,
    fault: Option<OdriveFault>,
    outbox: Vec<CanFrame>,
    pending: Option<WheelReading>,
    last_taken_us: Option<u64>,
    warnings: Vec<String>,
    commanded_nm: [f64; 2],
    previous_nm: [f64; 2],
    /// The commands (the one before and the last, drive side) when the setpoint was asked.
    checked_nm: [Option<(f64, f64)>; 2],
    next_trap_check_ns: TimeNs,
    warned_arm: bool,
    next_idle_feed_ns: TimeNs,
    checks: ReplyChecks,
}

impl OdriveMotors {
    /// A driver for `config` (checked with [`OdriveConfig::validate`]).
    pub fn new(config: OdriveConfig) -> Result<Self, String> {
        config.validate()?;
        let mut warnings = Vec::new();
        if config.encoder_period_ns > config.control_period_ns {
            warnings.push(format!(
                "ODrive encoder estimates are configured every {:.1} ms, slower than the control period \
                 ({:.1} ms): set {} = {} on both axes",
                config.encoder_period_ns as f64 * 1e-6,
                config.control_period_ns as f64 * 1e-6,
                config.generation.encoder_rate_setting(),
                (config.control_period_ns / 1_000_000).max(1)
            ));
        }
        Ok(Self {
            config,
            axes: [AxisView::default(); 2],
            phase: Phase::Disarmed,
            fault: None,
            outbox: Vec::with_capacity(24),
            pending: None,
            last_taken_us: None,
            warnings,
            commanded_nm: [0.0; 2],
            previous_nm: [0.0; 2],
            checked_nm: [None; 2],
            next_trap_check_ns: 0,
            next_idle_feed_ns: 0,
            warned_arm: false,
            checks: ReplyChecks::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &OdriveConfig {
        &self.config
    }

    /// The latched fault, if any.
    pub fn fault(&self) -> Option<OdriveFault> {
        self.fault
    }

    /// Forgets a latched fault (the next arm clears the drives' errors).
    pub fn clear_fault(&mut self) {
        self.fault = None;
    }

    /// The newest heartbeat of each wheel.
    pub fn heartbeats(&self) -> [Option<Heartbeat>; 2] {
        [self.axes[0].heartbeat, self.axes[1].heartbeat]
    }

    /// The measured encoder-estimate period of each wheel (the mean over the last window of at
    /// least 50 intervals and 200 ms), ns.
    pub fn measured_encoder_period_ns(&self) -> [Option<TimeNs>; 2] {
        [self.axes[0].measured_period_ns, self.axes[1].measured_period_ns]
    }

    /// Warnings for the log since the last call (settings to fix, errors seen while disarmed).
    pub fn take_warnings(&mut self) -> Vec<String> {
        std::mem::take(&mut self.warnings)
    }

    fn side(wheel: usize) -> &'static str {
        if wheel == 0 { "left" } else { "right" }
    }

    fn who(&self, wheel: usize) -> String {
        format!("{} ODrive (node {})", Self::side(wheel), self.config.node_ids[wheel])
    }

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

    /// The latched fault in words: "left ODrive (node 0): MOTOR_FAILED; MOTOR_ERROR:
    /// PHASE_RESISTANCE_OUT_OF_RANGE".
    pub fn describe_fault(&self) -> Option<String> {
        let f = self.fault?;
        let text = match f {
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
        };
        Some(format!("{}: {text}", self.who(f.wheel())))
    }

    /// Queues `frame`, replacing a queued frame of the same identifier and kind.
    fn queue(&mut self, frame: CanFrame) {
        if let Some(slot) = self
            .outbox
            .iter_mut()
            .find(|f| f.raw_id() == frame.raw_id() && f.is_remote_frame() == frame.is_remote_frame())
        {
            *slot = frame;
        } else {
            self.outbox.push(frame);
        }
    }

    /// Latches `fault` and queues the stop: Estop, zero torque, IDLE on both axes.
    fn trip(&mut self, fault: OdriveFault) {
        if self.fault.is_some() {
            return;
        }
        self.fault = Some(fault);
        self.phase = Phase::Disarmed;
        self.commanded_nm = [0.0; 2];
        // Pending commands go; pending requests (error details) stay ahead of the stop.
        self.outbox.retain(|f| f.is_remote_frame());
        for node in self.config.node_ids {
            self.queue(frames::estop(node));
            self.queue(frames::set_input_torque(node, 0.0));
            self.queue(frames::set_axis_state(node, axis_state::IDLE));
        }
    }

    fn ask_error_details(&mut self, wheel: usize, hb: &Heartbeat) {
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
                    self.queue(frames::request(node, cmd::GET_ERROR));
                }
                if encoder_error || hb.axis_error & 0x100 != 0 {
                    self.queue(frames::request(node, cmd::GET_ENCODER_ERROR_05));
                }
                if controller_error || hb.axis_error & 0x200 != 0 {
                    self.queue(frames::request(node, cmd::GET_CONTROLLER_ERROR_05));
                }
                if hb.axis_error & 0x80 != 0 {
                    self.queue(frames::request(node, cmd::GET_SENSORLESS_ERROR_05));
                }
            }
            _ => self.queue(frames::request(node, cmd::GET_ERROR)),
        }
    }

    fn on_heartbeat(&mut self, now_ns: TimeNs, wheel: usize, hb: Heartbeat) {
        let axis = &mut self.axes[wheel];
        axis.heartbeat = Some(hb);
        axis.heard_ns = now_ns;
        if hb.axis_error == 0 {
            axis.detail_asked = false;
            axis.detail = ErrorDetail::default();
            axis.warned_error = 0;
        } else if !axis.detail_asked {
            axis.detail_asked = true;
            // Before a trip's Estop, so that the answer shows the drive's own errors.
            self.ask_error_details(wheel, &hb);
        }
        self.heartbeat_phase(now_ns, wheel, hb);
    }

    fn heartbeat_phase(&mut self, now_ns: TimeNs, wheel: usize, hb: Heartbeat) {
        match self.phase {
            Phase::Arming { since_ns } => {
                if now_ns.saturating_sub(since_ns) < ARM_GRACE_NS {
                    return;
                }
                self.axes[wheel].heartbeat_after_arm = true;
                if hb.axis_error != 0 {
                    self.trip(OdriveFault::AxisError {
                        wheel,
                        axis_error: hb.axis_error,
                        state: hb.axis_state,
                    });
                } else if self.axes.iter().all(|a| {
                    a.heartbeat_after_arm
                        && a.heartbeat
                            .is_some_and(|h| h.axis_error == 0 && h.axis_state == axis_state::CLOSED_LOOP_CONTROL)
                }) {
                    self.phase = Phase::Armed;
                }
            }
            Phase::Armed => {
                if hb.axis_error != 0 {
                    self.trip(OdriveFault::AxisError {
                        wheel,
                        axis_error: hb.axis_error,
                        state: hb.axis_state,
                    });
                } else if hb.axis_state != axis_state::CLOSED_LOOP_CONTROL {
                    self.trip(OdriveFault::LeftClosedLoop {
                        wheel,
                        state: hb.axis_state,
                    });
                }
            }
            Phase::Disarmed => {}
        }
    }

    /// Checks an encoder estimate: finite, a rate a wheel can have, a position that moved no
    /// more than that rate allows since the last one, a rate that agrees with the positions
    /// (when the frames' arrival spacing is near the configured period: an adapter's batches
    /// bunch them). On arrival stamps, no shorter than the configured period.
    fn check_encoder(
        &self,
        now_ns: TimeNs,
        wheel: usize,
        pos_turns: f32,
        vel_turns_s: f32,
    ) -> Result<plausibility::WheelReading, Violation> {
        let c = &self.config;
        let period_s = c.encoder_period_ns as f64 * 1e-9;
        let t_s = now_ns as f64 * 1e-9;
        let track = &self.axes[wheel].track;
        let spacing = track.last_t_s().map(|t| t_s - t);
        let pos = f64::from(pos_turns);
        let reading = plausibility::WheelReading {
            t_s,
            angle: pos,
            rate: Some(f64::from(vel_turns_s)),
            min_dt_s: period_s,
            unit_per_rad: c.gear_ratio / TAU,
            // An f32's rounding at this position, and a thousandth of a turn.
            quantum: 1e-3 + pos.abs() * f64::from(f32::EPSILON),
            rate_consistency: spacing.is_some_and(|d| d >= 0.5 * period_s && d <= 2.0 * period_s),
        };
        let w = wheel as u8;
        track.check(
            &reading,
            (Field::OdrivePosition(w), Field::OdriveVelocity(w)),
            &self.checks.limits,
        )?;
        Ok(reading)
    }

    /// A torque setpoint a drive reports: finite and within twice the configured limit.
    fn check_torque_report(&self, wheel: usize, drive_nm: f64) -> Result<(), Violation> {
        finite_within(
            Field::OdriveTorque(wheel as u8),
            drive_nm,
            2.0 * self.config.torque_limit_nm,
        )
    }

    fn on_encoder(&mut self, now_ns: TimeNs, wheel: usize, pos_turns: f32, vel_turns_s: f32) {
        match self.check_encoder(now_ns, wheel, pos_turns, vel_turns_s) {
            Ok(r) => self.axes[wheel].track.accept(&r),
            Err(v) => {
                // A bad sample: the axis keeps its last good reading.
                self.checks.reject(v);
                return;
            }
        }
        let c = &self.config;
        let scale = c.direction[wheel] * TAU / c.gear_ratio;
        let (generation, control_ns, expected_ns) = (c.generation, c.control_period_ns, c.encoder_period_ns);
        let axis = &mut self.axes[wheel];
        if axis.encoder_ns.is_none() {
            axis.window_start_ns = now_ns;
        } else if axis.intervals == 0 && now_ns == axis.window_start_ns {
            // The rest of a batch stamped like the window's start: produced before it.
        } else {
            axis.intervals += 1;
            let span = now_ns.saturating_sub(axis.window_start_ns);
            if axis.intervals >= RATE_CHECK_SAMPLES && span >= RATE_WINDOW_NS {
                let mean = span / u64::from(axis.intervals);
                axis.measured_period_ns = Some(mean);
                axis.intervals = 0;
                axis.window_start_ns = now_ns;
                if !axis.rate_checked {
                    axis.rate_checked = true;
                    let slow = mean * 2 > control_ns * 3;
                    let off = mean * 2 > expected_ns * 3 || mean * 3 < expected_ns * 2;
                    if slow || off {
                        let who = format!("{} ODrive (node {})", Self::side(wheel), c.node_ids[wheel]);
                        self.warnings.push(format!(
                            "{who}: encoder estimates arrive every {:.2} ms (configured {:.2} ms, control period \
                             {:.2} ms): set {} = {} on the drive",
                            mean as f64 * 1e-6,
                            expected_ns as f64 * 1e-6,
                            control_ns as f64 * 1e-6,
                            generation.encoder_rate_setting(),
                            (control_ns / 1_000_000).max(1)
                        ));
                    }
                }
            }
        }
        let axis = &mut self.axes[wheel];
        axis.encoder_ns = Some(now_ns);
        axis.angle_rad = f64::from(pos_turns) * scale;
        axis.rate_rad_s = f64::from(vel_turns_s) * scale;
        axis.fresh = pos_turns.is_finite();
        // Every reading once both wheels were heard: the newest of each, stamped now (two
        // readings of one instant would be one too many for the estimator).
        let t_us = now_ns / 1000;
        if self.axes.iter().all(|a| a.fresh) && self.last_taken_us != Some(t_us) {
            self.pending = Some(WheelReading {
                t_us,
                angle_rad: [self.axes[0].angle_rad, self.axes[1].angle_rad],
                rate_rad_s: [0, 1].map(|k| {
                    let v = self.axes[k].rate_rad_s;
                    v.is_finite().then_some(v)
                }),
            });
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
        let c = self.config;
        self.axes[wheel].torque_report = Some(drive_nm * c.direction[wheel]);
        let Some((before, last)) = self.checked_nm[wheel].take() else {
            return;
        };
        let commanded = if before.abs() < last.abs() { before } else { last };
        if self.phase != Phase::Armed || before * last <= 0.0 || commanded.abs() < 0.1 * c.torque_limit_nm {
            return;
        }
        let axis = &mut self.axes[wheel];
        if drive_nm * commanded.signum() < 0.8 * commanded.abs() {
            axis.trap_strikes += 1;
            if axis.trap_strikes == 3 {
                let who = self.who(wheel);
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
                self.warnings.push(format!(
                    "{who}: the drive's torque setpoint is {drive_nm:.3} N·m for a command of {commanded:.3} N·m: \
                     {hint}"
                ));
            }
        } else {
            axis.trap_strikes = 0;
        }
    }

    fn torque_report(&mut self, wheel: usize, drive_nm: f64) {
        match self.check_torque_report(wheel, drive_nm) {
            Ok(()) => self.on_torque_report(wheel, drive_nm),
            Err(v) => self.checks.reject(v),
        }
    }

    fn arm_warnings(&mut self, watchdog_ms: u16) {
        if self.warned_arm {
            return;
        }
        self.warned_arm = true;
        let g = self.config.generation;
        self.warnings.push(format!(
            "ODrive ({g}): the device watchdog cannot be checked over CANSimple; make sure \
             axis.config.watchdog_timeout = {:.3} and axis.config.enable_watchdog = True are saved on both axes \
             (every frame to an axis feeds it)",
            f64::from(watchdog_ms) * 1e-3
        ));
        if g == OdriveGeneration::Odrive05 && self.config.limits.is_none() {
            self.warnings.push(
                "ODrive 0.5: controller.config.vel_limit (default 2 turn/s) also limits torque in torque mode \
                 (enable_torque_mode_vel_limit, default True) and trips OVERSPEED above vel_limit_tolerance × \
                 vel_limit: set limits in the configuration (sent as Set_Limits) or raise vel_limit on the drives"
                    .to_string(),
            );
        }
        if g == OdriveGeneration::Odrive05 && self.config.torque_constant_nm_per_a.is_none() {
            self.warnings.push(
                "ODrive 0.5: no torque_constant_nm_per_a configured: the drive's torque setpoint (Get_Iq) is not \
                 checked against the commands"
                    .to_string(),
            );
        }
    }
}

impl MotorDriver for OdriveMotors {
    fn wheels_follow_imu(&self) -> bool {
        false
    }

    fn on_serial(&mut self, _now_ns: TimeNs, _message: &Message) {}

    fn arm(&mut self, now_ns: TimeNs, watchdog_ms: u16) {
        if self.fault.is_some() {
            return;
        }
        self.arm_warnings(watchdog_ms);
        self.phase = Phase::Arming { since_ns: now_ns };
        self.commanded_nm = [0.0; 2];
        let g = self.config.generation;
        for k in 0..2 {
            self.axes[k].heartbeat_after_arm = false;
            self.axes[k].trap_strikes = 0;
            let node = self.config.node_ids[k];
            self.queue(frames::clear_errors(g, node));
            if let Some(l) = self.config.limits {
                self.queue(frames::set_limits(
                    node,
                    l.vel_limit_turn_s as f32,
                    l.current_limit_a as f32,
                ));
            }
            self.queue(frames::set_controller_mode(
                node,
                CONTROL_MODE_TORQUE,
                INPUT_MODE_PASSTHROUGH,
            ));
            self.queue(frames::set_input_torque(node, 0.0));
            self.queue(frames::set_axis_state(node, axis_state::CLOSED_LOOP_CONTROL));
        }
        self.next_trap_check_ns = now_ns + TRAP_CHECK_PERIOD_NS;
    }

    fn disarm(&mut self, _now_ns: TimeNs) {
        self.phase = Phase::Disarmed;
        self.commanded_nm = [0.0; 2];
        for node in self.config.node_ids {
            self.queue(frames::set_input_torque(node, 0.0));
            self.queue(frames::set_axis_state(node, axis_state::IDLE));
        }
    }

    fn command(&mut self, _now_ns: TimeNs, torque_nm: [f64; 2]) {
        let live = self.fault.is_none() && self.phase != Phase::Disarmed;
        let limit = self.config.torque_limit_nm;
        for (k, &want) in torque_nm.iter().enumerate() {
            let t = if live && want.is_finite() {
                want.clamp(-limit, limit)
            } else {
                0.0
            };
            self.previous_nm[k] = self.commanded_nm[k];
            self.commanded_nm[k] = t;
            // No negative zero on the wire.
            let drive_nm = if t == 0.0 {
                0.0
            } else {
                (t * self.config.direction[k]) as f32
            };
            self.queue(frames::set_input_torque(self.config.node_ids[k], drive_nm));
        }
    }

    fn flush_serial(&mut self, _send: &mut dyn FnMut(&Message)) {}

    fn on_can(&mut self, now_ns: TimeNs, frame: &CanFrame) {
        if frame.is_extended() || frame.is_remote_frame() {
            return;
        }
        let (node, cmd) = split_id(frame.raw_id() as u16);
        let Some(wheel) = self.config.node_ids.iter().position(|&n| n == node) else {
            return;
        };
        let g = self.config.generation;
        let Some(message) = DriveMessage::decode(g, cmd, frame.data()) else {
            return;
        };
        match message {
            DriveMessage::Heartbeat(hb) => {
                if hb.axis_error != 0 && self.phase == Phase::Disarmed && self.fault.is_none() {
                    let axis = &mut self.axes[wheel];
                    if axis.warned_error != hb.axis_error {
                        axis.warned_error = hb.axis_error;
                        let text = format!(
                            "{}: reports {} while disarmed (cleared at arm)",
                            self.who(wheel),
                            FlagNames::new(u64::from(hb.axis_error), g.axis_error_table())
                        );
                        self.warnings.push(text);
                    }
                }
                self.on_heartbeat(now_ns, wheel, hb);
            }
            DriveMessage::EncoderEstimates { pos_turns, vel_turns_s } => {
                self.on_encoder(now_ns, wheel, pos_turns, vel_turns_s)
            }
            DriveMessage::MotorError05(e) => self.axes[wheel].detail.motor_05 = Some(e),
            DriveMessage::EncoderError05(e) => self.axes[wheel].detail.encoder_05 = Some(e),
            DriveMessage::ControllerError05(e) => self.axes[wheel].detail.controller_05 = Some(e),
            DriveMessage::SensorlessError05(e) => self.axes[wheel].detail.sensorless_05 = Some(e),
            DriveMessage::Error06 {
                active_errors,
                disarm_reason,
            } => {
                let d = &mut self.axes[wheel].detail;
                d.active_06 = Some(active_errors);
                d.disarm_reason_06 = Some(disarm_reason);
            }
            DriveMessage::Iq { setpoint_a, .. } => {
                if let Some(kt) = self.config.torque_constant_nm_per_a {
                    self.torque_report(wheel, f64::from(setpoint_a) * kt);
                }
            }
            DriveMessage::Torques06 { target_nm, .. } => self.torque_report(wheel, f64::from(target_nm)),
            DriveMessage::BusVoltageCurrent { .. } => {}
        }
    }

    fn flush_can(&mut self, now_ns: TimeNs, send: &mut dyn FnMut(&CanFrame)) {
        if self.fault.is_none() {
            for k in 0..2 {
                let a = &self.axes[k];
                let silent = now_ns.saturating_sub(a.heard_ns);
                if a.heartbeat.is_some() && silent > self.config.heartbeat_timeout_ns {
                    self.trip(OdriveFault::HeartbeatLost {
                        wheel: k,
                        silent_ns: silent,
                    });
                    break;
                }
            }
        }
        if let Phase::Arming { since_ns } = self.phase
            && now_ns.saturating_sub(since_ns) > self.config.arm_timeout_ns
        {
            let wheel = self
                .axes
                .iter()
                .position(|a| {
                    !a.heartbeat_after_arm
                        || a.heartbeat
                            .is_none_or(|h| h.axis_state != axis_state::CLOSED_LOOP_CONTROL)
                })
                .unwrap_or(0);
            let state = self.axes[wheel].heartbeat.map_or(0, |h| h.axis_state);
            self.trip(OdriveFault::ArmTimeout { wheel, state });
        }
        if self.phase == Phase::Armed && now_ns >= self.next_trap_check_ns {
            self.next_trap_check_ns = now_ns + TRAP_CHECK_PERIOD_NS;
            let ask = match self.config.generation {
                OdriveGeneration::Odrive05 => self.config.torque_constant_nm_per_a.map(|_| cmd::GET_IQ),
                OdriveGeneration::Odrive06 => Some(cmd::GET_TORQUES_06),
            };
            if let Some(c) = ask {
                for k in 0..2 {
                    let d = self.config.direction[k];
                    self.checked_nm[k] = Some((self.previous_nm[k] * d, self.commanded_nm[k] * d));
                    self.queue(frames::request(self.config.node_ids[k], c));
                }
            }
        }
        // Disarmed, a zero torque per axis each flush feeds the drives' watchdogs, which 0.5.6
        // checks in IDLE too (main.cpp l.410-420): no WATCHDOG_TIMER_EXPIRED latched while idle.
        // Once per control period (the shell may flush far more often: it would flood the bus).
        if self.phase == Phase::Disarmed && now_ns >= self.next_idle_feed_ns {
            self.next_idle_feed_ns = now_ns + self.config.control_period_ns;
            for node in self.config.node_ids {
                let id = u32::from(can_id(node, cmd::SET_INPUT_TORQUE));
                if !self.outbox.iter().any(|f| f.raw_id() == id) {
                    self.queue(frames::set_input_torque(node, 0.0));
                }
            }
        }
        for f in self.outbox.drain(..) {
            send(&f);
        }
    }

    /// The newest reading (call it after handing over all the frames heard at one instant).
    fn take_wheels(&mut self) -> Option<WheelReading> {
        let r = self.pending.take();
        if let Some(r) = r {
            self.last_taken_us = Some(r.t_us);
        }
        r
    }

    fn health(&self) -> MotorHealth {
        if let Some(f) = self.fault {
            return MotorHealth::Fault(f.code());
        }
        if self.axes.iter().any(|a| a.heartbeat.is_none()) {
            return MotorHealth::Unknown;
        }
        match self.phase {
            Phase::Armed => MotorHealth::Armed,
            _ => MotorHealth::Disarmed,
        }
    }

    /// The drives' own torque setpoints when they report them (Get_Torques on 0.6, Get_Iq × the
    /// torque constant on 0.5), else the commanded torques while armed, zero otherwise.
    fn applied_nm(&self) -> [f64; 2] {
        if self.phase != Phase::Armed {
            return [0.0; 2];
        }
        [0, 1].map(|k| self.axes[k].torque_report.unwrap_or(self.commanded_nm[k]))
    }

    fn reply_checks(&mut self) -> Option<&mut ReplyChecks> {
        Some(&mut self.checks)
    }

    fn fault_detail(&self) -> Detail {
        self.fault.map_or(Detail::None, |f| Detail::Drive {
            protocol: DriveProtocol::Odrive,
            code: f.code(),
            word: f.word(),
        })
    }
}

/// The emulated drive's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmulatedOdriveConfig {
    /// Firmware generation.
    pub generation: OdriveGeneration,
    /// CAN node id.
    pub node_id: u8,
    /// Heartbeat period, ns (0.5.6 default 100 ms).
    pub heartbeat_period_ns: TimeNs,
    /// Encoder-estimate period, ns (0.5.6 default 10 ms; 0 = off).
    pub encoder_period_ns: TimeNs,
    /// The device watchdog's timeout, ns; `None` = disabled (the firmware's default).
    pub watchdog_timeout_ns: Option<TimeNs>,
    /// The torque limit, N·m (`controller.config.torque_lim`/the current limit).
    pub torque_limit_nm: f64,
    /// 0.5's velocity limit in torque mode: (vel_limit turns/s, vel_gain N·m/(turn/s)); `None`
    /// when `enable_torque_mode_vel_limit = False`. 0.5.6 defaults: (2.0, 1/6).
    pub torque_mode_vel_limit: Option<(f64, f64)>,
    /// The motor's torque constant, N·m/A (for Get_Iq).
    pub torque_constant_nm_per_a: f64,
    /// The DC bus voltage, V.
    pub bus_voltage_v: f64,
}

impl EmulatedOdriveConfig {
    /// A drive set up for a 1 kHz host: encoder estimates every 1 ms, heartbeat every 20 ms,
    /// the watchdog on at `watchdog_ms`, no velocity limit in torque mode.
    pub fn for_rig(generation: OdriveGeneration, node_id: u8, torque_limit_nm: f64, watchdog_ms: u16) -> Self {
        Self {
            generation,
            node_id,
            heartbeat_period_ns: 20_000_000,
            encoder_period_ns: 1_000_000,
            watchdog_timeout_ns: Some(u64::from(watchdog_ms) * 1_000_000),
            torque_limit_nm,
            torque_mode_vel_limit: None,
            torque_constant_nm_per_a: 0.05,
            bus_voltage_v: 24.0,
        }
    }
}

/// One ODrive axis as its firmware behaves on CANSimple: the axis state machine (IDLE ↔
/// CLOSED_LOOP_CONTROL), latched errors until Clear_Errors, closed loop refused while errors
/// are present (0.5.6 axis.cpp: `check_for_errors` drops the loop straight back to IDLE), torque
/// applied only in closed loop with TORQUE_CONTROL, the torque limit, 0.5's velocity limit in
/// torque mode if configured, the watchdog (fed by every frame to the node; on expiry
/// WATCHDOG_TIMER_EXPIRED and IDLE), cyclic heartbeat and encoder estimates, and the RTR Get_*
/// requests answered.
#[derive(Clone, Debug)]
pub struct EmulatedOdrive {
    config: EmulatedOdriveConfig,
    state: u8,
    /// 0.5: axis.error; 0.6: active errors.
    axis_error: u32,
    motor_error_05: u64,
    controller_error_05: u32,
    disarm_reason_06: u32,
    procedure_result_06: u8,
    control_mode: u32,
    input_mode: u32,
    input_torque_nm: f64,
    vel_limit_turn_s: f64,
    fed_ns: TimeNs,
    now_ns: TimeNs,
    next_heartbeat_ns: TimeNs,
    next_encoder_ns: TimeNs,
    replies: Vec<CanFrame>,
    shaft: ShaftTruth,
    lost: bool,
    motor_fault: bool,
}

impl EmulatedOdrive {
    /// A drive powered up IDLE with no error at time 0.
    pub fn new(config: EmulatedOdriveConfig) -> Self {
        Self {
            state: axis_state::IDLE,
            axis_error: 0,
            motor_error_05: 0,
            controller_error_05: 0,
            disarm_reason_06: 0,
            procedure_result_06: 0,
            control_mode: 3,
            input_mode: 1,
            input_torque_nm: 0.0,
            vel_limit_turn_s: config.torque_mode_vel_limit.map_or(f64::INFINITY, |v| v.0),
            fed_ns: 0,
            now_ns: 0,
            next_heartbeat_ns: 0,
            next_encoder_ns: 0,
            replies: Vec::with_capacity(8),
            shaft: ShaftTruth::default(),
            lost: false,
            motor_fault: false,
            config,
        }
    }

    /// The axis state.
    pub fn axis_state(&self) -> u8 {
        self.state
    }

    /// The heartbeat's error word.
    pub fn axis_error(&self) -> u32 {
        self.axis_error | self.disarm_reason_06
    }

    /// Latches `error` (the generation's error word) and drops to IDLE.
    fn fail(&mut self, error: u32) {
        self.axis_error |= error;
        if self.config.generation == OdriveGeneration::Odrive06 {
            self.disarm_reason_06 |= error;
        }
        self.state = axis_state::IDLE;
    }

    fn motor_failure(&mut self) {
        match self.config.generation {
            OdriveGeneration::Odrive05 => {
                // MOTOR_FAILED on the axis, CURRENT_LIMIT_VIOLATION in the motor.
                self.motor_error_05 |= 0x1000;
                self.fail(0x40);
            }
            OdriveGeneration::Odrive06 => self.fail(0x1000),
        }
    }

    fn heartbeat(&self) -> CanFrame {
        let detail = match self.config.generation {
            OdriveGeneration::Odrive05 => HeartbeatDetail::V05 {
                motor_error: self.motor_error_05 != 0,
                encoder_error: false,
                controller_error: self.controller_error_05 != 0,
                trajectory_done: true,
            },
            OdriveGeneration::Odrive06 => HeartbeatDetail::V06 {
                procedure_result: self.procedure_result_06,
                trajectory_done: true,
            },
        };
        let hb = Heartbeat {
            axis_error: self.axis_error(),
            axis_state: self.state,
            detail,
        };
        frame(self.config.node_id, cmd::HEARTBEAT, &hb.encode())
    }

    fn encoder_estimates(&self) -> CanFrame {
        let pos = (self.shaft.angle_rad / TAU) as f32;
        let vel = (self.shaft.rate_rad_s / TAU) as f32;
        frame(self.config.node_id, cmd::GET_ENCODER_ESTIMATES, &two_f32(pos, vel))
    }

    fn torque_setpoint_nm(&self) -> f64 {
        if self.state != axis_state::CLOSED_LOOP_CONTROL || self.control_mode != CONTROL_MODE_TORQUE {
            return 0.0;
        }
        let mut t = self.input_torque_nm;
        if let Some((_, gain)) = self.config.torque_mode_vel_limit {
            // controller.cpp limitVel: clamp to [(−vl − v)·g, (vl − v)·g].
            let v = self.shaft.rate_rad_s / TAU;
            let vl = self.vel_limit_turn_s;
            t = t.clamp((-vl - v) * gain, (vl - v) * gain);
        }
        let lim = self.config.torque_limit_nm;
        t.clamp(-lim, lim)
    }

    /// The answer to a Get_* request (the firmware answers at once, from its current state).
    fn answer(&self, cmd: u8) -> Option<CanFrame> {
        let g = self.config.generation;
        let node = self.config.node_id;
        let data = match (cmd, g) {
            (cmd::GET_ENCODER_ESTIMATES, _) => return Some(self.encoder_estimates()),
            (cmd::GET_ERROR, OdriveGeneration::Odrive05) => self.motor_error_05.to_le_bytes(),
            (cmd::GET_ERROR, OdriveGeneration::Odrive06) => two_u32(self.axis_error, self.disarm_reason_06),
            (cmd::GET_ENCODER_ERROR_05, OdriveGeneration::Odrive05) => two_u32(0, 0),
            (cmd::GET_SENSORLESS_ERROR_05, OdriveGeneration::Odrive05) => two_u32(0, 0),
            (cmd::GET_CONTROLLER_ERROR_05, OdriveGeneration::Odrive05) => two_u32(self.controller_error_05, 0),
            (cmd::GET_IQ, _) => {
                let iq = (self.torque_setpoint_nm() / self.config.torque_constant_nm_per_a) as f32;
                two_f32(iq, iq)
            }
            (cmd::GET_TORQUES_06, OdriveGeneration::Odrive06) => {
                let t = self.torque_setpoint_nm() as f32;
                two_f32(t, t)
            }
            (cmd::GET_BUS_VOLTAGE_CURRENT, _) => two_f32(self.config.bus_voltage_v as f32, 0.0),
            (cmd::GET_VERSION, OdriveGeneration::Odrive06) => [2, 4, 0, 0, 0, 6, 10, 0],
            _ => return None,
        };
        Some(frame(node, cmd, &data))
    }
}

impl EmulatedDrive for EmulatedOdrive {
    fn on_frame(&mut self, now_ns: TimeNs, f: &CanFrame) {
        if self.lost || f.is_extended() {
            return;
        }
        let (node, cmd) = split_id(f.raw_id() as u16);
        if node != self.config.node_id {
            return;
        }
        // can_simple.cpp do_command: every frame to the axis feeds the watchdog.
        self.fed_ns = now_ns;
        let g = self.config.generation;
        let data = f.data();
        if f.is_remote_frame() {
            if let Some(reply) = self.answer(cmd) {
                self.replies.push(reply);
            }
            return;
        }
        match cmd {
            cmd::ESTOP => self.fail(g.estop_error()),
            cmd::SET_AXIS_STATE => {
                let Some(requested) = u32_at(data, 0) else { return };
                match requested {
                    1 => self.state = axis_state::IDLE,
                    8 => {
                        if self.motor_fault && self.axis_error == 0 {
                            self.motor_failure();
                        }
                        if self.axis_error() == 0 {
                            self.state = axis_state::CLOSED_LOOP_CONTROL;
                            self.fed_ns = now_ns;
                            self.procedure_result_06 = 0;
                        } else if g == OdriveGeneration::Odrive06 {
                            self.procedure_result_06 = 3; // DISARMED
                        }
                    }
                    _ => {}
                }
            }
            cmd::SET_CONTROLLER_MODE => {
                if let (Some(c), Some(i)) = (u32_at(data, 0), u32_at(data, 4)) {
                    self.control_mode = c;
                    self.input_mode = i;
                }
            }
            cmd::SET_INPUT_TORQUE => {
                if let Some(t) = f32_at(data, 0) {
                    self.input_torque_nm = f64::from(t);
                }
            }
            cmd::SET_LIMITS => {
                if let Some(v) = f32_at(data, 0) {
                    self.vel_limit_turn_s = f64::from(v);
                }
            }
            cmd::CLEAR_ERRORS => {
                self.axis_error = 0;
                self.motor_error_05 = 0;
                self.controller_error_05 = 0;
                self.disarm_reason_06 = 0;
            }
            cmd::GET_CONTROLLER_ERROR_05 if g == OdriveGeneration::Odrive05 => {
                if let Some(reply) = self.answer(cmd) {
                    self.replies.push(reply);
                }
            }
            _ => {}
        }
    }

    fn poll(&mut self, now_ns: TimeNs, shaft: ShaftTruth, out: &mut dyn FnMut(CanFrame)) {
        self.now_ns = now_ns;
        self.shaft = shaft;
        // 0.5.6 main.cpp l.410-420: the watchdog is checked every control cycle, in every state.
        if let Some(t) = self.config.watchdog_timeout_ns
            && now_ns.saturating_sub(self.fed_ns) > t
        {
            self.fail(self.config.generation.watchdog_error());
        }
        if self.state == axis_state::CLOSED_LOOP_CONTROL {
            if self.motor_fault {
                self.motor_failure();
            }
            if self.state == axis_state::CLOSED_LOOP_CONTROL
                && self.config.torque_mode_vel_limit.is_some()
                && self.control_mode == CONTROL_MODE_TORQUE
            {
                // controller.cpp: OVERSPEED above vel_limit_tolerance (1.2) × vel_limit.
                let v = (shaft.rate_rad_s / TAU).abs();
                if v > 1.2 * self.vel_limit_turn_s {
                    match self.config.generation {
                        OdriveGeneration::Odrive05 => {
                            self.controller_error_05 |= 0x01;
                            self.fail(0x200);
                        }
                        OdriveGeneration::Odrive06 => self.fail(0x8000),
                    }
                }
            }
        }
        if self.lost {
            // Powered but cut off the bus: the checks above still run, nothing is heard.
            self.replies.clear();
            return;
        }
        for f in self.replies.drain(..) {
            out(f);
        }
        if now_ns >= self.next_heartbeat_ns {
            out(self.heartbeat());
            self.next_heartbeat_ns = now_ns + self.config.heartbeat_period_ns.max(1);
        }
        if self.config.encoder_period_ns > 0 && now_ns >= self.next_encoder_ns {
            out(self.encoder_estimates());
            self.next_encoder_ns = now_ns + self.config.encoder_period_ns;
        }
    }

    fn shaft_torque_nm(&self) -> f64 {
        self.torque_setpoint_nm()
    }

    fn inject(&mut self, fault: DriveFault) {
        match fault {
            DriveFault::MotorError => {
                self.motor_fault = true;
                self.motor_failure();
            }
            DriveFault::Lost => self.lost = true,
            DriveFault::Restore => {
                self.lost = false;
                self.motor_fault = false;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plausibility::{Check, WheelLimits};

    const MS: TimeNs = 1_000_000;

    fn bytes(f: &CanFrame) -> (u32, bool, Vec<u8>) {
        (f.raw_id(), f.is_remote_frame(), f.data().to_vec())
    }

    #[test]
    fn host_frames_match_the_documented_layouts() {
        // docs/can-protocol.rst (fw-v0.5.6): id = node_id << 5 | cmd_id; Set_Input_Torque (0x00E)
        // carries an f32 little-endian: 1.0 = 0x3F800000.
        assert_eq!(
            bytes(&frames::set_input_torque(0, 1.0)),
            (0x00E, false, vec![0x00, 0x00, 0x80, 0x3F])
        );
        // Set_Axis_State (0x007) of CLOSED_LOOP_CONTROL (8) to node 1: id 0x027.
        assert_eq!(
            bytes(&frames::set_axis_state(1, axis_state::CLOSED_LOOP_CONTROL)),
            (0x027, false, vec![8, 0, 0, 0])
        );
        // Set_Controller_Mode (0x00B): TORQUE_CONTROL = 1, PASSTHROUGH = 1, two u32.
        assert_eq!(
            bytes(&frames::set_controller_mode(0, 1, 1)),
            (0x00B, false, vec![1, 0, 0, 0, 1, 0, 0, 0])
        );
        // Clear_Errors (0x018): no payload on 0.5 (can_simple.cpp ignores it), one identify byte
        // on 0.6 (can_simple_messages.hpp Clear_Errors_msg_t, msg_length 1).
        assert_eq!(
            bytes(&frames::clear_errors(OdriveGeneration::Odrive05, 3)),
            (0x078, false, vec![])
        );
        assert_eq!(
            bytes(&frames::clear_errors(OdriveGeneration::Odrive06, 3)),
            (0x078, false, vec![0])
        );
        assert_eq!(bytes(&frames::estop(1)), (0x022, false, vec![]));
        // Set_Limits (0x00F): vel_limit 10 turn/s = 0x41200000, current 20 A = 0x41A00000.
        assert_eq!(
            bytes(&frames::set_limits(0, 10.0, 20.0)),
            (0x00F, false, vec![0, 0, 0x20, 0x41, 0, 0, 0xA0, 0x41])
        );
        let rtr = frames::request(2, cmd::GET_ENCODER_ESTIMATES);
        assert_eq!((rtr.raw_id(), rtr.is_remote_frame(), rtr.dlc()), (0x049, true, 8));
        assert_eq!(split_id(0x7FF), (63, 31));
    }

    #[test]
    fn one_heartbeat_two_generations() {
        // The same 8 bytes: error word 0x40, state 8, then 01 00 01.
        let data = [0x40, 0x00, 0x00, 0x00, 0x08, 0x01, 0x00, 0x01];
        let h5 = Heartbeat::decode(OdriveGeneration::Odrive05, &data).unwrap();
        let h6 = Heartbeat::decode(OdriveGeneration::Odrive06, &data).unwrap();
        assert_eq!((h5.axis_error, h5.axis_state), (0x40, 8));
        // 0.5 (can_simple.cpp send_heartbeat): byte 5 motor flag, 6 encoder flag, 7 controller
        // flag | trajectory done << 7.
        assert_eq!(
            h5.detail,
            HeartbeatDetail::V05 {
                motor_error: true,
                encoder_error: false,
                controller_error: true,
                trajectory_done: false
            }
        );
        // 0.6 (Heartbeat_msg_t): byte 5 procedure result (1 = BUSY), byte 6 bit 0 trajectory done.
        assert_eq!(
            h6.detail,
            HeartbeatDetail::V06 {
                procedure_result: 1,
                trajectory_done: false
            }
        );
        // 0x40 is AXIS_ERROR_MOTOR_FAILED on 0.5 and ODRIVE_ERROR_MISSING_INPUT on 0.6.
        let g5 = OdriveGeneration::Odrive05;
        let g6 = OdriveGeneration::Odrive06;
        assert_eq!(FlagNames::new(0x40, g5.axis_error_table()).to_string(), "MOTOR_FAILED");
        assert_eq!(FlagNames::new(0x40, g6.axis_error_table()).to_string(), "MISSING_INPUT");
        assert_eq!(h5.encode(), data);
        assert_eq!(h6.encode(), [0x40, 0, 0, 0, 8, 1, 0, 0]);
        assert_eq!(
            FlagNames::new(0x800 | 0x4000 | 0x10_0000, AXIS_ERRORS_05).to_string(),
            "WATCHDOG_TIMER_EXPIRED|ESTOP_REQUESTED|0x100000"
        );
        assert_eq!(FlagNames::new(0, AXIS_ERRORS_05).to_string(), "NONE");
    }

    #[test]
    fn command_0x03_is_get_motor_error_on_05_and_get_error_on_06() {
        let data = [0x00, 0x10, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00];
        // 0.5: one u64, 0x0000_0001_0000_1000 = UNKNOWN_VOLTAGE_COMMAND | CURRENT_LIMIT_VIOLATION.
        let m = DriveMessage::decode(OdriveGeneration::Odrive05, cmd::GET_ERROR, &data).unwrap();
        assert_eq!(m, DriveMessage::MotorError05(0x1_0000_1000));
        assert_eq!(
            FlagNames::new(0x1_0000_1000, MOTOR_ERRORS_05).to_string(),
            "CURRENT_LIMIT_VIOLATION|UNKNOWN_VOLTAGE_COMMAND"
        );
        // 0.6: active errors 0x1000 (CURRENT_LIMIT_VIOLATION), disarm reason 1 (INITIALIZING).
        let e = DriveMessage::decode(OdriveGeneration::Odrive06, cmd::GET_ERROR, &data).unwrap();
        assert_eq!(
            e,
            DriveMessage::Error06 {
                active_errors: 0x1000,
                disarm_reason: 1
            }
        );
        // 0x1C: Get_ADC_Voltage on 0.5 (not decoded), Get_Torques on 0.6.
        let t = two_f32(0.5, 0.25);
        assert_eq!(DriveMessage::decode(OdriveGeneration::Odrive05, 0x1C, &t), None);
        assert_eq!(
            DriveMessage::decode(OdriveGeneration::Odrive06, 0x1C, &t),
            Some(DriveMessage::Torques06 {
                target_nm: 0.5,
                estimate_nm: 0.25
            })
        );
    }

    /// Two emulated axes and the host driver on one bus, stepped every millisecond.
    struct Rig {
        host: OdriveMotors,
        drives: [EmulatedOdrive; 2],
        shaft: [ShaftTruth; 2],
        now: TimeNs,
        sent: Vec<CanFrame>,
        host_alive: bool,
    }

    impl Rig {
        fn new(generation: OdriveGeneration, tweak: impl Fn(&mut EmulatedOdriveConfig)) -> Self {
            let mut config = OdriveConfig::defaults(generation);
            config.gear_ratio = 2.0;
            config.torque_constant_nm_per_a = Some(0.05);
            let drives = [0, 1].map(|k| {
                let mut c = EmulatedOdriveConfig::for_rig(generation, config.node_ids[k], 2.0, 50);
                tweak(&mut c);
                EmulatedOdrive::new(c)
            });
            Self {
                host: OdriveMotors::new(config).unwrap(),
                drives,
                shaft: [ShaftTruth::default(); 2],
                now: 0,
                sent: Vec::new(),
                host_alive: true,
            }
        }

        /// One millisecond: the host's frames reach the drives, the drives' reach the host.
        fn step(&mut self, torque: Option<[f64; 2]>) {
            self.now += MS;
            if self.host_alive {
                if let Some(t) = torque {
                    self.host.command(self.now, t);
                }
                let mut out = Vec::new();
                self.host.flush_can(self.now, &mut |f| out.push(*f));
                for f in &out {
                    for d in &mut self.drives {
                        d.on_frame(self.now, f);
                    }
                }
                self.sent.extend(out);
            }
            let mut heard = Vec::new();
            for (d, s) in self.drives.iter_mut().zip(self.shaft) {
                d.poll(self.now, s, &mut |f| heard.push(f));
            }
            if self.host_alive {
                for f in &heard {
                    self.host.on_can(self.now, f);
                }
            }
        }

        fn run(&mut self, ms: u32, torque: Option<[f64; 2]>) {
            for _ in 0..ms {
                self.step(torque);
            }
        }

        fn take_warnings_now(&mut self) {
            self.host.take_warnings();
        }

        fn arm(&mut self) {
            self.run(150, None);
            assert_eq!(self.host.health(), MotorHealth::Disarmed);
            self.host.arm(self.now, 50);
            for _ in 0..200 {
                self.step(Some([0.0; 2]));
                if self.host.health() == MotorHealth::Armed {
                    return;
                }
            }
            panic!("not armed: {:?} {:?}", self.host.health(), self.host.describe_fault());
        }
    }

    #[test]
    fn arms_commands_and_reads_the_wheels() {
        for generation in [OdriveGeneration::Odrive05, OdriveGeneration::Odrive06] {
            let mut rig = Rig::new(generation, |_| {});
            assert_eq!(rig.host.health(), MotorHealth::Unknown);
            rig.arm();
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
        let mut rig = Rig::new(OdriveGeneration::Odrive05, |_| {});
        rig.arm();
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
        let mut rig = Rig::new(OdriveGeneration::Odrive06, |_| {});
        rig.arm();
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
        let mut rig = Rig::new(OdriveGeneration::Odrive05, |_| {});
        rig.arm();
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
        let mut rig = Rig::new(OdriveGeneration::Odrive06, |_| {});
        rig.arm();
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
        let mut rig = Rig::new(OdriveGeneration::Odrive05, |_| {});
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
        rig.arm();
    }

    #[test]
    fn a_slow_encoder_rate_is_measured_and_the_setting_named() {
        for (generation, setting) in [
            (OdriveGeneration::Odrive05, "axis.config.can.encoder_rate_ms = 1"),
            (OdriveGeneration::Odrive06, "axis.config.can.encoder_msg_rate_ms = 1"),
        ] {
            // The drives left at 0.5.6's default of 10 ms.
            let mut rig = Rig::new(generation, |c| c.encoder_period_ns = 10 * MS);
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
            let mut rig = Rig::new(generation, |_| {});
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
        let mut rig = Rig::new(OdriveGeneration::Odrive06, |_| {});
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
        let mut rig = Rig::new(OdriveGeneration::Odrive05, trap);
        rig.arm();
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

        let mut rig = Rig::new(OdriveGeneration::Odrive05, trap);
        let mut config = *rig.host.config();
        config.limits = Some(OdriveLimits {
            vel_limit_turn_s: f64::INFINITY,
            current_limit_a: 20.0,
        });
        rig.host = OdriveMotors::new(config).unwrap();
        rig.arm();
        rig.run(200, Some([0.9, 0.9]));
        assert!((rig.drives[0].shaft_torque_nm() - 0.9).abs() < 1e-6);
        assert!(!rig.host.take_warnings().iter().any(|w| w.contains("setpoint")));
    }

    #[test]
    fn a_fast_changing_command_is_no_torque_cut() {
        // No velocity limit: commands that flip sign every period draw no warning.
        let mut rig = Rig::new(OdriveGeneration::Odrive06, |_| {});
        rig.arm();
        rig.take_warnings_now();
        for k in 0..600 {
            let t = if k % 2 == 0 { 0.9 } else { -0.9 };
            rig.step(Some([t, 0.3 + 0.6 * f64::from(k % 7) / 6.0]));
        }
        let w = rig.host.take_warnings();
        assert!(w.is_empty(), "{w:?}");
    }

    #[test]
    fn the_emulated_drive_refuses_torque_outside_closed_loop_and_answers_requests() {
        let mut d = EmulatedOdrive::new(EmulatedOdriveConfig::for_rig(OdriveGeneration::Odrive05, 4, 2.0, 50));
        d.on_frame(0, &frames::set_input_torque(4, 1.0));
        assert_eq!(d.shaft_torque_nm(), 0.0);
        d.on_frame(0, &frames::set_controller_mode(4, 3, 1)); // position control
        d.on_frame(0, &frames::set_axis_state(4, 8));
        assert_eq!((d.axis_state(), d.shaft_torque_nm()), (8, 0.0));
        d.on_frame(0, &frames::set_controller_mode(4, 1, 1));
        assert_eq!(d.shaft_torque_nm(), 1.0);
        // Frames to another node are not for it.
        d.on_frame(0, &frames::set_input_torque(5, -1.0));
        assert_eq!(d.shaft_torque_nm(), 1.0);
        let mut out = Vec::new();
        let shaft = ShaftTruth {
            angle_rad: 3.0 * TAU,
            rate_rad_s: -TAU,
        };
        d.poll(0, shaft, &mut |_| {});
        d.on_frame(0, &frames::request(4, cmd::GET_ENCODER_ESTIMATES));
        d.poll(MS, shaft, &mut |f| out.push(f));
        assert_eq!(bytes(&out[0]), (0x089, false, two_f32(3.0, -1.0).to_vec()));
        // Estop latches ESTOP_REQUESTED and idles; Clear_Errors clears it.
        d.on_frame(MS, &frames::estop(4));
        assert_eq!((d.axis_state(), d.axis_error(), d.shaft_torque_nm()), (1, 0x4000, 0.0));
        d.on_frame(MS, &frames::set_axis_state(4, 8));
        assert_eq!(d.axis_state(), 1, "refused while the error is latched");
        d.on_frame(MS, &frames::clear_errors(OdriveGeneration::Odrive05, 4));
        d.on_frame(MS, &frames::set_axis_state(4, 8));
        assert_eq!(d.axis_state(), 8);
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
        let mut rig = Rig::new(OdriveGeneration::Odrive05, |_| {});
        rig.run(1000, None);
        assert!(rig.drives.iter().all(|d| d.axis_error() == 0));
        assert!(rig.host.take_warnings().is_empty());
        assert!(rig.drives.iter().all(|d| d.shaft_torque_nm() == 0.0));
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
}
