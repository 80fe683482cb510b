//! The CANSimple codec: identifiers, command ids, the firmware generations' enums and error
//! tables, the frames the host sends and the messages a drive sends (sources in the module
//! docs of [`super`]).

use super::super::CanFrame;
use std::fmt;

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

/// A frame of `cmd` to or from `node`.
pub(super) fn frame(node: u8, cmd: u8, data: &[u8]) -> CanFrame {
    // Ids built by `can_id` are at most 0x7FF and payloads at most 8 bytes.
    CanFrame::standard(can_id(node, cmd), data).unwrap_or_else(|| unreachable!("11-bit id, ≤ 8 bytes"))
}

/// Two f32, little-endian.
pub(super) fn two_f32(a: f32, b: f32) -> [u8; 8] {
    let mut d = [0u8; 8];
    d[..4].copy_from_slice(&a.to_le_bytes());
    d[4..].copy_from_slice(&b.to_le_bytes());
    d
}

/// Two u32, little-endian.
pub(super) fn two_u32(a: u32, b: u32) -> [u8; 8] {
    let mut d = [0u8; 8];
    d[..4].copy_from_slice(&a.to_le_bytes());
    d[4..].copy_from_slice(&b.to_le_bytes());
    d
}

/// The f32 at byte `at`.
pub(super) fn f32_at(data: &[u8], at: usize) -> Option<f32> {
    Some(f32::from_le_bytes(data.get(at..at + 4)?.try_into().ok()?))
}

/// The u32 at byte `at`.
pub(super) fn u32_at(data: &[u8], at: usize) -> Option<u32> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::Frame;
    use crate::can::drive::testing::bytes;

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
}
