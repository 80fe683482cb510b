//! "MIT mode": the CAN protocol of the mini-cheetah motor controller firmware, spoken by CubeMars
//! AK actuators and many clones; a host driver for two wheels ([`MitMotors`]) and an emulated
//! motor ([`EmulatedMit`]).
//!
//! Sources (cited below by short name):
//! - `bgkatz`: bgkatz/motorcontrol (the reference firmware), Core/Src/can.c (`pack_reply`,
//!   `unpack_cmd`), Core/Src/math_ops.c (`float_to_uint`, `uint_to_float`), Core/Src/
//!   stm32f4xx_it.c (`CAN1_RX0_IRQHandler`: one reply per frame received, packed before the
//!   frame is handled; the special frames), Core/Src/fsm.c (the command timeout), Core/Src/main.c
//!   (defaults: CAN_TIMEOUT 1000 loop cycles, P ±12.5, V ±65, KP 0..500, KD 0..5, I_MAX 40),
//!   Core/Inc/hw_config.h (DT = 25 µs: 1000 cycles = 25 ms).
//! - `tmotor`: neurobionics/TMotorCANControl src/TMotorCANControl/mit_can.py (the CubeMars AK
//!   ranges per model from the CubeMars datasheets, the error codes of the 8-byte reply, and the
//!   note that the motor's position wraps at the ends of its range).
//!
//! A command is 8 bytes to the motor's id: position 16 bit, velocity 12, kp 12, kd 12, feed-
//! forward torque 12, MSB first; each value maps linearly on its range:
//! `u = (int)((x − min)·(2^bits − 1)/(max − min))` (truncated, in f32, no clamp in the firmware:
//! the host clamps). The reply goes to the master id: motor id, position 16, velocity 12,
//! torque 12, then (bgkatz) the bus voltage on 8 bits over 0..40 V, or (CubeMars) temperature and
//! an error code. The position wraps (its 16 bits are the low bits of a larger integer), so the
//! host unwraps it from reply to reply.

use super::{CanFrame, DriveFault, EmulatedDrive, Frame, ShaftTruth};
use crate::cause::{Detail, DriveProtocol};
use crate::message::Message;
use crate::motors::{MotorDriver, MotorHealth, WheelReading};
use crate::plausibility::{self, Field, ReplyChecks, Violation, WheelTrack};
use twip_shared_types::TimeNs;

/// Enter motor mode: seven 0xFF then 0xFC (`bgkatz` stm32f4xx_it.c l.231).
pub const ENTER_MOTOR_MODE: [u8; 8] = [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFC];
/// Exit motor mode: seven 0xFF then 0xFD (l.234).
pub const EXIT_MOTOR_MODE: [u8; 8] = [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFD];
/// Set the current position as zero: seven 0xFF then 0xFE (l.237).
pub const SET_ZERO: [u8; 8] = [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFE];

/// The reference firmware's command timeout: 1000 cycles of 25 µs (`bgkatz` main.c, fsm.c).
pub const FIRMWARE_COMMAND_TIMEOUT_NS: TimeNs = 25_000_000;

/// The value ranges of one motor model (its firmware's P/V/T/KP/KD min and max).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MitRanges {
    /// Position, rad.
    pub p_min: f32,
    /// Position, rad.
    pub p_max: f32,
    /// Velocity, rad/s.
    pub v_min: f32,
    /// Velocity, rad/s.
    pub v_max: f32,
    /// Torque, N·m (commands and replies).
    pub t_min: f32,
    /// Torque, N·m.
    pub t_max: f32,
    /// Position gain, N·m/rad.
    pub kp_min: f32,
    /// Position gain, N·m/rad.
    pub kp_max: f32,
    /// Velocity gain, N·m·s/rad.
    pub kd_min: f32,
    /// Velocity gain, N·m·s/rad.
    pub kd_max: f32,
}

impl MitRanges {
    const fn ak(v: f32, t: f32) -> Self {
        Self {
            p_min: -12.5,
            p_max: 12.5,
            v_min: -v,
            v_max: v,
            t_min: -t,
            t_max: t,
            kp_min: 0.0,
            kp_max: 500.0,
            kd_min: 0.0,
            kd_max: 5.0,
        }
    }

    /// CubeMars AK80-9 (`tmotor`: P ±12.5, V ±50, T ±18).
    pub const AK80_9: Self = Self::ak(50.0, 18.0);
    /// CubeMars AK80-6 (`tmotor`: V ±76, T ±12).
    pub const AK80_6: Self = Self::ak(76.0, 12.0);
    /// CubeMars AK10-9 (`tmotor`: V ±50, T ±65).
    pub const AK10_9: Self = Self::ak(50.0, 65.0);
    /// CubeMars AK60-6 (`tmotor`: V ±50, T ±15).
    pub const AK60_6: Self = Self::ak(50.0, 15.0);
    /// CubeMars AK70-10 (`tmotor`: V ±50, T ±25).
    pub const AK70_10: Self = Self::ak(50.0, 25.0);
    /// CubeMars AK80-64 (`tmotor`: V ±8, T ±144).
    pub const AK80_64: Self = Self::ak(8.0, 144.0);
    /// The reference firmware's defaults (`bgkatz` main.c: P ±12.5, V ±65, KP 0..500, KD 0..5,
    /// T ±I_MAX·KT·GR = ±40 with I_MAX 40 A, KT 1, GR 1).
    pub const BGKATZ_DEFAULT: Self = Self {
        v_min: -65.0,
        v_max: 65.0,
        t_min: -40.0,
        t_max: 40.0,
        ..Self::ak(65.0, 40.0)
    };

    /// The presets by configuration name.
    pub const PRESETS: [(&'static str, Self); 7] = [
        ("AK80-9", Self::AK80_9),
        ("AK80-6", Self::AK80_6),
        ("AK10-9", Self::AK10_9),
        ("AK60-6", Self::AK60_6),
        ("AK70-10", Self::AK70_10),
        ("AK80-64", Self::AK80_64),
        ("bgkatz-default", Self::BGKATZ_DEFAULT),
    ];

    /// A preset by name (case-insensitive), e.g. `"AK80-9"`.
    pub fn preset(name: &str) -> Option<Self> {
        Self::PRESETS
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .map(|&(_, r)| r)
    }

    /// Checks that every range is finite and non-empty; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        for (name, lo, hi) in [
            ("p", self.p_min, self.p_max),
            ("v", self.v_min, self.v_max),
            ("t", self.t_min, self.t_max),
            ("kp", self.kp_min, self.kp_max),
            ("kd", self.kd_min, self.kd_max),
        ] {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(format!(
                    "{name}_min = {lo}, {name}_max = {hi}: allowed finite with min < max"
                ));
            }
        }
        if !(self.t_min < 0.0 && self.t_max > 0.0) {
            return Err(format!(
                "t_min = {}, t_max = {}: the torque range must contain zero",
                self.t_min, self.t_max
            ));
        }
        Ok(())
    }
}

/// `float_to_uint` exactly as the firmware computes it (`bgkatz` math_ops.c l.44-49): f32,
/// truncation toward zero, no clamp.
pub fn float_to_uint(x: f32, x_min: f32, x_max: f32, bits: u32) -> i32 {
    let span = x_max - x_min;
    ((x - x_min) * (((1u32 << bits) - 1) as f32) / span) as i32
}

/// `uint_to_float` as the firmware computes it (math_ops.c l.52-57).
pub fn uint_to_float(x: i32, x_min: f32, x_max: f32, bits: u32) -> f32 {
    let span = x_max - x_min;
    (x as f32) * span / (((1u32 << bits) - 1) as f32) + x_min
}

/// One MIT command.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MitCommand {
    /// Position setpoint, rad.
    pub p_des: f32,
    /// Velocity setpoint, rad/s.
    pub v_des: f32,
    /// Position gain.
    pub kp: f32,
    /// Velocity gain.
    pub kd: f32,
    /// Feed-forward torque, N·m.
    pub t_ff: f32,
}

impl MitCommand {
    /// Torque only: kp = kd = 0.
    pub fn torque(t_ff: f32) -> Self {
        Self {
            t_ff,
            ..Self::default()
        }
    }

    /// The 8 bytes, each value clamped to its range first (the firmware does not clamp).
    pub fn pack(&self, r: &MitRanges) -> [u8; 8] {
        let q = |x: f32, lo: f32, hi: f32, bits| float_to_uint(x.clamp(lo, hi), lo, hi, bits) as u32;
        let p = q(self.p_des, r.p_min, r.p_max, 16);
        let v = q(self.v_des, r.v_min, r.v_max, 12);
        let kp = q(self.kp, r.kp_min, r.kp_max, 12);
        let kd = q(self.kd, r.kd_min, r.kd_max, 12);
        let t = q(self.t_ff, r.t_min, r.t_max, 12);
        [
            (p >> 8) as u8,
            p as u8,
            (v >> 4) as u8,
            (((v & 0xF) << 4) | (kp >> 8)) as u8,
            kp as u8,
            (kd >> 4) as u8,
            (((kd & 0xF) << 4) | (t >> 8)) as u8,
            t as u8,
        ]
    }

    /// The firmware's `unpack_cmd` (`bgkatz` can.c l.185-195).
    pub fn unpack(data: &[u8; 8], r: &MitRanges) -> Self {
        let d = data.map(i32::from);
        let p = (d[0] << 8) | d[1];
        let v = (d[2] << 4) | (d[3] >> 4);
        let kp = ((d[3] & 0xF) << 8) | d[4];
        let kd = (d[5] << 4) | (d[6] >> 4);
        let t = ((d[6] & 0xF) << 8) | d[7];
        Self {
            p_des: uint_to_float(p, r.p_min, r.p_max, 16),
            v_des: uint_to_float(v, r.v_min, r.v_max, 12),
            kp: uint_to_float(kp, r.kp_min, r.kp_max, 12),
            kd: uint_to_float(kd, r.kd_min, r.kd_max, 12),
            t_ff: uint_to_float(t, r.t_min, r.t_max, 12),
        }
    }
}

/// What a reply carries after its first 6 bytes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MitReplyExtra {
    /// 6 bytes: nothing more.
    None,
    /// 7 bytes (`bgkatz`): the bus voltage, V (8 bits over 0..40 V).
    BusVoltage(f32),
    /// 8 bytes (CubeMars): temperature byte (°C as sent) and error code (0 = none).
    TemperatureError {
        /// Temperature byte.
        temperature: u8,
        /// Error code ([`cubemars_error_name`]).
        error: u8,
    },
}

/// A decoded reply.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MitReply {
    /// The motor's id (byte 0).
    pub motor_id: u8,
    /// The raw 16-bit position (wraps).
    pub p_raw: u16,
    /// Position, rad (within the range; see `p_raw` for unwrapping).
    pub position: f32,
    /// Velocity, rad/s.
    pub velocity: f32,
    /// Torque, N·m.
    pub torque: f32,
    /// The rest.
    pub extra: MitReplyExtra,
}

impl MitReply {
    /// Decodes a reply of 6, 7 or 8 bytes.
    pub fn decode(data: &[u8], r: &MitRanges) -> Option<Self> {
        if !(6..=8).contains(&data.len()) {
            return None;
        }
        let mut d = [0i32; 8];
        for (x, &b) in d.iter_mut().zip(data) {
            *x = i32::from(b);
        }
        let p = (d[1] << 8) | d[2];
        let v = (d[3] << 4) | (d[4] >> 4);
        let t = ((d[4] & 0xF) << 8) | d[5];
        let extra = match data.len() {
            7 => MitReplyExtra::BusVoltage(uint_to_float(d[6], 0.0, 40.0, 8)),
            8 => MitReplyExtra::TemperatureError {
                temperature: data[6],
                error: data[7],
            },
            _ => MitReplyExtra::None,
        };
        Some(Self {
            motor_id: data[0],
            p_raw: p as u16,
            position: uint_to_float(p, r.p_min, r.p_max, 16),
            velocity: uint_to_float(v, r.v_min, r.v_max, 12),
            torque: uint_to_float(t, r.t_min, r.t_max, 12),
            extra,
        })
    }

    /// The error code, if the reply carries one.
    pub fn error(&self) -> u8 {
        match self.extra {
            MitReplyExtra::TemperatureError { error, .. } => error,
            _ => 0,
        }
    }
}

/// Packs a reply the way the firmware does (`bgkatz` can.c `pack_reply`, l.155-166: no clamp,
/// the integers' low bits kept), with the CubeMars 8-byte tail or the bgkatz 7-byte one.
/// Returns the bytes and their count (7 or 8).
pub fn pack_reply(
    firmware: MitFirmware,
    r: &MitRanges,
    motor_id: u8,
    pvt: [f32; 3],
    tail: [u8; 2],
) -> ([u8; 8], usize) {
    let p = float_to_uint(pvt[0], r.p_min, r.p_max, 16);
    let v = float_to_uint(pvt[1], r.v_min, r.v_max, 12);
    let t = float_to_uint(pvt[2], r.t_min, r.t_max, 12);
    let out = [
        motor_id,
        (p >> 8) as u8,
        (p & 0xFF) as u8,
        (v >> 4) as u8,
        (((v & 0xF) << 4).wrapping_add(t >> 8)) as u8,
        (t & 0xFF) as u8,
        tail[0],
        tail[1],
    ];
    match firmware {
        MitFirmware::Bgkatz => (out, 7),
        MitFirmware::CubeMars => (out, 8),
    }
}

/// The CubeMars error codes of the reply's last byte (`tmotor` `ERROR_CODES`).
pub fn cubemars_error_name(code: u8) -> &'static str {
    match code {
        0 => "no error",
        1 => "over temperature",
        2 => "over current",
        3 => "over voltage",
        4 => "under voltage",
        5 => "encoder fault",
        6 => "phase current unbalance",
        _ => "unknown error code",
    }
}

/// Which firmware an emulated motor runs (they differ in the reply's tail).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MitFirmware {
    /// The reference firmware: 7-byte reply ending with the bus voltage.
    Bgkatz,
    /// CubeMars AK: 8-byte reply ending with temperature and error code.
    CubeMars,
}

/// The host driver's configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MitConfig {
    /// Motor CAN ids, [left, right].
    pub motor_ids: [u8; 2],
    /// The id the motors reply to (the firmware's CAN_MASTER, 0 by default).
    pub master_id: u16,
    /// +1 when the motor's positive direction drives the wheel forward, else −1.
    pub direction: [f64; 2],
    /// Each motor's value ranges.
    pub ranges: [MitRanges; 2],
    /// Motor output turns per wheel turn (1 when the wheel sits on the output shaft).
    pub gear_ratio: f64,
    /// A motor silent for this long is lost, ns.
    pub reply_timeout_ns: TimeNs,
    /// Both motors must reply within this long after the enter frames, ns.
    pub arm_timeout_ns: TimeNs,
    /// Commands are clamped to ±this (and to the model's torque range), N·m.
    pub torque_limit_nm: f64,
    /// A motor armed and commanded at least 20 % of the limit that reports under a quarter of the
    /// command for this long is not applying torque: a fault, ns.
    pub no_torque_timeout_ns: TimeNs,
    /// The command period, ns: a motor replies once per command, so its replies are this far
    /// apart (the plausibility checks' elapsed time when an adapter's batches bunch them).
    pub reply_period_ns: TimeNs,
}

impl MitConfig {
    /// Two motors of one model with ids 1 and 2.
    pub fn defaults(ranges: MitRanges) -> Self {
        Self {
            motor_ids: [1, 2],
            master_id: 0,
            direction: [1.0, -1.0],
            ranges: [ranges; 2],
            gear_ratio: 1.0,
            reply_timeout_ns: 20_000_000,
            arm_timeout_ns: 100_000_000,
            torque_limit_nm: 1.0,
            no_torque_timeout_ns: 100_000_000,
            reply_period_ns: 1_000_000,
        }
    }

    /// The bus load of two motors commanded every `control_period_ns`, bit/s (worst-case
    /// stuffing): a command and a reply of `reply_bytes` (7 bgkatz, 8 CubeMars) per motor.
    pub fn bus_load_bits_per_s(&self, control_period_ns: TimeNs, reply_bytes: usize) -> f64 {
        use super::frame_bits;
        let command = CanFrame::standard(1, &[0; 8]).map_or(0, |f| frame_bits(&f));
        let reply = CanFrame::standard(0, &[0; 8][..reply_bytes.min(8)]).map_or(0, |f| frame_bits(&f));
        2.0 * f64::from(command + reply) * 1e9 / control_period_ns.max(1) as f64
    }

    /// Checks the values; the error names the field, the value and the allowed range.
    pub fn validate(&self) -> Result<(), String> {
        if self.motor_ids[0] == self.motor_ids[1] {
            return Err(format!(
                "motor_ids = {:?}: the two wheels need distinct ids",
                self.motor_ids
            ));
        }
        if self.master_id > 0x7FF {
            return Err(format!("master_id = {}: allowed 0..=2047", self.master_id));
        }
        for (k, &id) in self.motor_ids.iter().enumerate() {
            if u16::from(id) == self.master_id {
                return Err(format!("motor_ids[{k}] = {id}: must differ from master_id"));
            }
        }
        for (k, &d) in self.direction.iter().enumerate() {
            if d != 1.0 && d != -1.0 {
                return Err(format!("direction[{k}] = {d}: allowed 1 or -1"));
            }
        }
        for (k, r) in self.ranges.iter().enumerate() {
            r.validate().map_err(|e| format!("ranges[{k}]: {e}"))?;
        }
        if !(self.gear_ratio.is_finite() && self.gear_ratio > 0.0) {
            return Err(format!("gear_ratio = {}: allowed > 0", self.gear_ratio));
        }
        if !(self.torque_limit_nm.is_finite() && self.torque_limit_nm > 0.0) {
            return Err(format!("torque_limit_nm = {}: allowed > 0", self.torque_limit_nm));
        }
        for (name, v) in [
            ("reply_timeout_ns", self.reply_timeout_ns),
            ("arm_timeout_ns", self.arm_timeout_ns),
            ("no_torque_timeout_ns", self.no_torque_timeout_ns),
        ] {
            if v == 0 {
                return Err(format!("{name} = 0: allowed > 0"));
            }
        }
        Ok(())
    }
}

/// Why the MIT driver stopped; [`code`](Self::code) is what `MotorHealth::Fault` carries.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MitFault {
    /// A reply carried an error code (CubeMars).
    MotorError {
        /// 0 left, 1 right.
        wheel: usize,
        /// The code.
        code: u8,
    },
    /// No reply for longer than the timeout.
    Lost {
        /// 0 left, 1 right.
        wheel: usize,
        /// Silent this long, ns.
        silent_ns: TimeNs,
    },
    /// No reply after the enter frames within the arm timeout.
    ArmTimeout {
        /// 0 left, 1 right.
        wheel: usize,
    },
    /// Armed and commanded, but the reported torque stays far below the command (out of motor
    /// mode, or a firmware fault the reply does not report).
    NoTorque {
        /// 0 left, 1 right.
        wheel: usize,
        /// The command, N·m.
        commanded_nm: f64,
        /// The reported torque, N·m.
        reported_nm: f64,
    },
}

impl MitFault {
    /// kind × 16 + wheel (0x1_ motor error, 0x2_ lost, 0x3_ arm timeout, 0x4_ no torque).
    pub fn code(&self) -> u16 {
        let (kind, wheel) = match *self {
            Self::MotorError { wheel, .. } => (1, wheel),
            Self::Lost { wheel, .. } => (2, wheel),
            Self::ArmTimeout { wheel } => (3, wheel),
            Self::NoTorque { wheel, .. } => (4, wheel),
        };
        kind * 16 + wheel as u16
    }

    /// The motor's error code, 0 for the faults the driver found itself.
    pub fn word(&self) -> u32 {
        match *self {
            Self::MotorError { code, .. } => u32::from(code),
            _ => 0,
        }
    }

    /// The wheel concerned.
    pub fn wheel(&self) -> usize {
        match *self {
            Self::MotorError { wheel, .. }
            | Self::Lost { wheel, .. }
            | Self::ArmTimeout { wheel }
            | Self::NoTorque { wheel, .. } => wheel,
        }
    }
}

#[derive(Clone, Copy, Debug, Default)]
struct MotorView {
    heard_ns: TimeNs,
    heard: bool,
    replied_since_arm: bool,
    last_p_raw: Option<u16>,
    position_rad: f64,
    velocity_rad_s: f64,
    torque_nm: f64,
    fresh: bool,
    weak_since_ns: Option<TimeNs>,
    track: WheelTrack,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Disarmed,
    Arming { since_ns: TimeNs },
    Armed,
}

/// Frame kinds in the outbox (a newer frame of the same motor and kind replaces an older one).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Command,
    Special,
}

/// Two MIT-mode motors (one per wheel): the [`MotorDriver`] of the CAN profile.
///
/// Arm: enter motor mode on both; armed once both replied after it. Each command is a torque-only
/// frame (kp = kd = 0, the torque clamped to the limit and the model's range) per motor, which
/// also feeds the firmware's 25 ms timeout. While disarmed, a zero-torque frame per motor each
/// flush keeps the replies (the wheel angles) coming; the firmware ignores commands outside motor
/// mode. Disarm: zero torque, exit motor mode. Every fault (an error code, a lost motor, an arm
/// timeout, a motor not applying torque) sends zero torque and exit to both and latches until
/// [`clear_fault`](Self::clear_fault).
#[derive(Clone, Debug)]
pub struct MitMotors {
    config: MitConfig,
    motors: [MotorView; 2],
    phase: Phase,
    fault: Option<MitFault>,
    outbox: Vec<(usize, Kind, CanFrame)>,
    pending: Option<WheelReading>,
    last_taken_us: Option<u64>,
    commanded_nm: [f64; 2],
    warnings: Vec<String>,
    warned_arm: bool,
    next_idle_poll_ns: TimeNs,
    checks: ReplyChecks,
}

impl MitMotors {
    /// A driver for `config` (checked with [`MitConfig::validate`]).
    pub fn new(config: MitConfig) -> Result<Self, String> {
        config.validate()?;
        Ok(Self {
            config,
            motors: [MotorView::default(); 2],
            phase: Phase::Disarmed,
            fault: None,
            outbox: Vec::with_capacity(8),
            pending: None,
            last_taken_us: None,
            commanded_nm: [0.0; 2],
            warnings: Vec::new(),
            warned_arm: false,
            next_idle_poll_ns: 0,
            checks: ReplyChecks::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &MitConfig {
        &self.config
    }

    /// The latched fault, if any.
    pub fn fault(&self) -> Option<MitFault> {
        self.fault
    }

    /// Forgets a latched fault.
    pub fn clear_fault(&mut self) {
        self.fault = None;
    }

    /// Warnings for the log since the last call.
    pub fn take_warnings(&mut self) -> Vec<String> {
        std::mem::take(&mut self.warnings)
    }

    /// The latched fault in words: "left MIT motor (id 1): error code 2 (over current)".
    pub fn describe_fault(&self) -> Option<String> {
        let f = self.fault?;
        let wheel = f.wheel();
        let who = format!(
            "{} MIT motor (id {})",
            if wheel == 0 { "left" } else { "right" },
            self.config.motor_ids[wheel]
        );
        let text = match f {
            MitFault::MotorError { code, .. } => format!("error code {code} ({})", cubemars_error_name(code)),
            MitFault::Lost { silent_ns, .. } => format!(
                "no reply for {:.0} ms (timeout {:.0} ms)",
                silent_ns as f64 * 1e-6,
                self.config.reply_timeout_ns as f64 * 1e-6
            ),
            MitFault::ArmTimeout { .. } => format!(
                "no reply to enter-motor-mode within {:.0} ms",
                self.config.arm_timeout_ns as f64 * 1e-6
            ),
            MitFault::NoTorque {
                commanded_nm,
                reported_nm,
                ..
            } => format!(
                "reports {reported_nm:.3} N·m for a command of {commanded_nm:.3} N·m: out of motor mode or an \
                 unreported fault"
            ),
        };
        Some(format!("{who}: {text}"))
    }

    fn frame(&self, wheel: usize, data: &[u8; 8]) -> CanFrame {
        CanFrame::standard(u16::from(self.config.motor_ids[wheel]), data).unwrap_or_else(|| unreachable!("8-bit id"))
    }

    fn queue(&mut self, wheel: usize, kind: Kind, data: [u8; 8]) {
        let f = self.frame(wheel, &data);
        if let Some(slot) = self.outbox.iter_mut().find(|(w, k, _)| *w == wheel && *k == kind) {
            slot.2 = f;
        } else {
            self.outbox.push((wheel, kind, f));
        }
    }

    fn torque_frame(&self, wheel: usize, nm: f64) -> [u8; 8] {
        MitCommand::torque(nm as f32).pack(&self.config.ranges[wheel])
    }

    fn trip(&mut self, fault: MitFault) {
        if self.fault.is_some() {
            return;
        }
        self.fault = Some(fault);
        self.phase = Phase::Disarmed;
        self.commanded_nm = [0.0; 2];
        self.outbox.clear();
        for k in 0..2 {
            let zero = self.torque_frame(k, 0.0);
            self.queue(k, Kind::Command, zero);
            self.queue(k, Kind::Special, EXIT_MOTOR_MODE);
        }
    }

    /// The reply's position unwrapped from the last accepted one, checked: the 16 bits are the
    /// low bits of (p − p_min)·65535/span, so a step of up to half the range either way is
    /// read as motion (a wrap); the check then bounds it by what the wheel's rate allows since
    /// the last reply, and the reported velocity by the rate and by the positions' own rate
    /// (when the replies' arrival spacing is near the command period). A firmware that
    /// saturates the position at the range's edge instead of wrapping fails that check once the
    /// wheel passes the edge: its position no longer measures the wheel.
    fn check_reply(
        &self,
        now_ns: TimeNs,
        wheel: usize,
        reply: &MitReply,
    ) -> Result<plausibility::WheelReading, Violation> {
        let c = &self.config;
        let r = c.ranges[wheel];
        let m = &self.motors[wheel];
        let step_rad = f64::from(r.p_max - r.p_min) / 65535.0;
        let angle = match m.last_p_raw {
            Some(last) => m.position_rad + f64::from(reply.p_raw.wrapping_sub(last) as i16) * step_rad,
            None => f64::from(reply.position),
        };
        let period_s = c.reply_period_ns as f64 * 1e-9;
        let t_s = now_ns as f64 * 1e-9;
        let spacing = m.track.last_t_s().map(|t| t_s - t);
        let reading = plausibility::WheelReading {
            t_s,
            angle,
            rate: Some(f64::from(reply.velocity)),
            min_dt_s: period_s,
            unit_per_rad: c.gear_ratio,
            quantum: step_rad,
            rate_consistency: spacing.is_some_and(|d| d >= 0.5 * period_s && d <= 2.0 * period_s),
        };
        let w = wheel as u8;
        m.track.check(
            &reading,
            (Field::MitPosition(w), Field::MitVelocity(w)),
            &self.checks.limits,
        )?;
        Ok(reading)
    }

    fn on_reply(&mut self, now_ns: TimeNs, wheel: usize, reply: &MitReply) {
        let checked = self.check_reply(now_ns, wheel, reply);
        let m = &mut self.motors[wheel];
        m.heard = true;
        m.heard_ns = now_ns;
        let reading = match checked {
            Ok(r) => r,
            Err(v) => {
                // A bad sample: the motor keeps its last good reading (an error code still trips).
                self.checks.reject(v);
                let code = reply.error();
                if code != 0 {
                    self.trip(MitFault::MotorError { wheel, code });
                }
                return;
            }
        };
        m.track.accept(&reading);
        m.position_rad = reading.angle;
        m.last_p_raw = Some(reply.p_raw);
        m.velocity_rad_s = f64::from(reply.velocity);
        m.torque_nm = f64::from(reply.torque) * self.config.direction[wheel];
        m.fresh = true;
        if let Phase::Arming { .. } = self.phase {
            m.replied_since_arm = true;
            if self.motors.iter().all(|m| m.replied_since_arm) {
                self.phase = Phase::Armed;
            }
        }
        let code = reply.error();
        if code != 0 {
            self.trip(MitFault::MotorError { wheel, code });
        }
        if self.phase == Phase::Armed {
            let c = self.config;
            let commanded = self.commanded_nm[wheel];
            let m = &mut self.motors[wheel];
            let weak =
                commanded.abs() >= 0.2 * c.torque_limit_nm && m.torque_nm * commanded.signum() < 0.25 * commanded.abs();
            if !weak {
                m.weak_since_ns = None;
            } else if let Some(since) = m.weak_since_ns {
                if now_ns.saturating_sub(since) > c.no_torque_timeout_ns {
                    let reported_nm = m.torque_nm;
                    self.trip(MitFault::NoTorque {
                        wheel,
                        commanded_nm: commanded,
                        reported_nm,
                    });
                }
            } else {
                m.weak_since_ns = Some(now_ns);
            }
        }
        // Every reading once both wheels were heard: the newest of each, stamped now (two
        // readings of one instant would be one too many for the estimator).
        let t_us = now_ns / 1000;
        if self.motors.iter().all(|a| a.fresh) && self.last_taken_us != Some(t_us) {
            self.pending = Some(WheelReading {
                t_us,
                angle_rad: [0, 1].map(|k| self.motors[k].position_rad * scale_of(&self.config, k)),
                rate_rad_s: [0, 1].map(|k| Some(self.motors[k].velocity_rad_s * scale_of(&self.config, k))),
            });
        }
    }
}

fn scale_of(c: &MitConfig, wheel: usize) -> f64 {
    c.direction[wheel] / c.gear_ratio
}

impl MotorDriver for MitMotors {
    fn wheels_follow_imu(&self) -> bool {
        false
    }

    fn on_serial(&mut self, _now_ns: TimeNs, _message: &Message) {}

    fn arm(&mut self, now_ns: TimeNs, watchdog_ms: u16) {
        if self.fault.is_some() {
            return;
        }
        if !self.warned_arm {
            self.warned_arm = true;
            self.warnings.push(format!(
                "MIT motors: the command timeout is the firmware's own (CAN_TIMEOUT: 25 ms in the reference \
                 firmware, set from the motor's serial setup menu), not settable over CAN; the requested watchdog \
                 of {watchdog_ms} ms does not change it"
            ));
        }
        self.phase = Phase::Arming { since_ns: now_ns };
        self.commanded_nm = [0.0; 2];
        for k in 0..2 {
            self.motors[k].replied_since_arm = false;
            self.motors[k].weak_since_ns = None;
            self.queue(k, Kind::Special, ENTER_MOTOR_MODE);
        }
    }

    fn disarm(&mut self, _now_ns: TimeNs) {
        self.phase = Phase::Disarmed;
        self.commanded_nm = [0.0; 2];
        for k in 0..2 {
            let zero = self.torque_frame(k, 0.0);
            self.queue(k, Kind::Command, zero);
            self.queue(k, Kind::Special, EXIT_MOTOR_MODE);
        }
    }

    fn command(&mut self, _now_ns: TimeNs, torque_nm: [f64; 2]) {
        let live = self.fault.is_none() && self.phase != Phase::Disarmed;
        for (k, &want) in torque_nm.iter().enumerate() {
            let r = self.config.ranges[k];
            let limit = self.config.torque_limit_nm;
            let t = if live && want.is_finite() {
                want.clamp(-limit, limit)
            } else {
                0.0
            };
            let motor_nm = (t * self.config.direction[k]).clamp(f64::from(r.t_min), f64::from(r.t_max));
            self.commanded_nm[k] = motor_nm * self.config.direction[k];
            let data = self.torque_frame(k, motor_nm);
            self.queue(k, Kind::Command, data);
        }
    }

    fn flush_serial(&mut self, _send: &mut dyn FnMut(&Message)) {}

    fn on_can(&mut self, now_ns: TimeNs, frame: &CanFrame) {
        if frame.is_extended() || frame.is_remote_frame() || frame.raw_id() != u32::from(self.config.master_id) {
            return;
        }
        let data = frame.data();
        let Some(wheel) = data
            .first()
            .and_then(|id| self.config.motor_ids.iter().position(|m| m == id))
        else {
            return;
        };
        if let Some(reply) = MitReply::decode(data, &self.config.ranges[wheel]) {
            self.on_reply(now_ns, wheel, &reply);
        }
    }

    fn flush_can(&mut self, now_ns: TimeNs, send: &mut dyn FnMut(&CanFrame)) {
        if self.fault.is_none() {
            for k in 0..2 {
                let m = &self.motors[k];
                let silent = now_ns.saturating_sub(m.heard_ns);
                if m.heard && silent > self.config.reply_timeout_ns {
                    self.trip(MitFault::Lost {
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
            let wheel = self.motors.iter().position(|m| !m.replied_since_arm).unwrap_or(0);
            self.trip(MitFault::ArmTimeout { wheel });
        }
        // Outside motor mode, a zero-torque frame per motor keeps the replies coming.
        // A quarter of the reply timeout apart (the shell may flush far more often: it would
        // flood the bus).
        if self.phase == Phase::Disarmed && now_ns >= self.next_idle_poll_ns {
            self.next_idle_poll_ns = now_ns + self.config.reply_timeout_ns / 4;
            for k in 0..2 {
                if !self.outbox.iter().any(|(w, _, _)| *w == k) {
                    let zero = self.torque_frame(k, 0.0);
                    self.queue(k, Kind::Command, zero);
                }
            }
        }
        for (_, _, f) in self.outbox.drain(..) {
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
        if self.motors.iter().any(|m| !m.heard) {
            return MotorHealth::Unknown;
        }
        match self.phase {
            Phase::Armed => MotorHealth::Armed,
            _ => MotorHealth::Disarmed,
        }
    }

    /// The torques the motors report (their replies), zero when not armed.
    fn applied_nm(&self) -> [f64; 2] {
        if self.phase != Phase::Armed {
            return [0.0; 2];
        }
        [self.motors[0].torque_nm, self.motors[1].torque_nm]
    }

    fn reply_checks(&mut self) -> Option<&mut ReplyChecks> {
        Some(&mut self.checks)
    }

    fn fault_detail(&self) -> Detail {
        self.fault.map_or(Detail::None, |f| Detail::Drive {
            protocol: DriveProtocol::Mit,
            code: f.code(),
            word: f.word(),
        })
    }
}

/// The emulated motor's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmulatedMitConfig {
    /// Which firmware (the reply's tail).
    pub firmware: MitFirmware,
    /// Its CAN id.
    pub motor_id: u8,
    /// The id it replies to.
    pub master_id: u16,
    /// Its value ranges.
    pub ranges: MitRanges,
    /// Without a command for this long in motor mode, all commands are zeroed, ns.
    pub command_timeout_ns: TimeNs,
    /// Bus voltage (bgkatz reply), V.
    pub bus_voltage_v: f32,
    /// Temperature byte (CubeMars reply).
    pub temperature: u8,
}

impl EmulatedMitConfig {
    /// A motor of `ranges` on `firmware` with the reference firmware's 25 ms timeout.
    pub fn new(firmware: MitFirmware, motor_id: u8, ranges: MitRanges) -> Self {
        Self {
            firmware,
            motor_id,
            master_id: 0,
            ranges,
            command_timeout_ns: FIRMWARE_COMMAND_TIMEOUT_NS,
            bus_voltage_v: 24.0,
            temperature: 30,
        }
    }
}

/// One MIT-mode motor as the firmware behaves: one reply per frame received (packed before the
/// frame is handled), enter/exit motor mode and set-zero, the commands applied only in motor mode
/// as `kp·(p_des − p) + kd·(v_des − v) + t_ff` clamped to the torque range, all commands zeroed
/// after the command timeout, and the fixed-point packing exactly as the firmware does it.
#[derive(Clone, Debug)]
pub struct EmulatedMit {
    config: EmulatedMitConfig,
    motor_mode: bool,
    command: MitCommand,
    last_command_ns: TimeNs,
    zero_offset_rad: f64,
    shaft: ShaftTruth,
    replies: Vec<CanFrame>,
    lost: bool,
    error: u8,
}

impl EmulatedMit {
    /// A motor at rest (out of motor mode).
    pub fn new(config: EmulatedMitConfig) -> Self {
        Self {
            config,
            motor_mode: false,
            command: MitCommand::default(),
            last_command_ns: 0,
            zero_offset_rad: 0.0,
            shaft: ShaftTruth::default(),
            replies: Vec::with_capacity(4),
            lost: false,
            error: 0,
        }
    }

    /// True in motor mode.
    pub fn in_motor_mode(&self) -> bool {
        self.motor_mode
    }

    /// The command in force.
    pub fn command(&self) -> MitCommand {
        self.command
    }

    fn position(&self) -> f64 {
        self.shaft.angle_rad - self.zero_offset_rad
    }

    fn reply(&self) -> CanFrame {
        let c = &self.config;
        let tail = match c.firmware {
            MitFirmware::Bgkatz => [float_to_uint(c.bus_voltage_v, 0.0, 40.0, 8) as u8, 0],
            MitFirmware::CubeMars => [c.temperature, self.error],
        };
        let (data, n) = pack_reply(
            c.firmware,
            &c.ranges,
            c.motor_id,
            [
                self.position() as f32,
                self.shaft.rate_rad_s as f32,
                self.shaft_torque_nm() as f32,
            ],
            tail,
        );
        CanFrame::standard(c.master_id, &data[..n]).unwrap_or_else(|| unreachable!("id ≤ 0x7FF, ≤ 8 bytes"))
    }
}

impl EmulatedDrive for EmulatedMit {
    fn on_frame(&mut self, now_ns: TimeNs, frame: &CanFrame) {
        if self.lost
            || frame.is_extended()
            || frame.is_remote_frame()
            || frame.raw_id() != u32::from(self.config.motor_id)
            || frame.data().len() != 8
        {
            return;
        }
        // stm32f4xx_it.c: the reply is packed from the state before the frame is handled.
        let reply = self.reply();
        self.replies.push(reply);
        let mut data = [0u8; 8];
        data.copy_from_slice(frame.data());
        match data {
            ENTER_MOTOR_MODE => {
                if self.error == 0 {
                    self.motor_mode = true;
                    self.last_command_ns = now_ns;
                }
            }
            EXIT_MOTOR_MODE => {
                // fsm.c fsm_exit_state(MOTOR_MODE): zero_commands.
                self.motor_mode = false;
                self.command = MitCommand::default();
            }
            SET_ZERO => {
                if !self.motor_mode {
                    self.zero_offset_rad = self.shaft.angle_rad;
                }
            }
            _ => {
                self.command = MitCommand::unpack(&data, &self.config.ranges);
                self.last_command_ns = now_ns;
            }
        }
    }

    fn poll(&mut self, now_ns: TimeNs, shaft: ShaftTruth, out: &mut dyn FnMut(CanFrame)) {
        self.shaft = shaft;
        if self.motor_mode && now_ns.saturating_sub(self.last_command_ns) > self.config.command_timeout_ns {
            // fsm.c MOTOR_MODE: CAN timeout → zero_commands (exact zeros, not the packed ones).
            self.command = MitCommand::default();
        }
        if self.lost {
            self.replies.clear();
            return;
        }
        for f in self.replies.drain(..) {
            out(f);
        }
    }

    fn shaft_torque_nm(&self) -> f64 {
        if !self.motor_mode || self.error != 0 {
            return 0.0;
        }
        let c = self.command;
        let t = f64::from(c.kp) * (f64::from(c.p_des) - self.position())
            + f64::from(c.kd) * (f64::from(c.v_des) - self.shaft.rate_rad_s)
            + f64::from(c.t_ff);
        t.clamp(f64::from(self.config.ranges.t_min), f64::from(self.config.ranges.t_max))
    }

    fn inject(&mut self, fault: DriveFault) {
        match fault {
            DriveFault::MotorError => {
                // CubeMars reports over current (code 2); the reference firmware has no error field
                // and simply leaves motor mode.
                if self.config.firmware == MitFirmware::CubeMars {
                    self.error = 2;
                }
                self.motor_mode = false;
                self.command = MitCommand::default();
            }
            DriveFault::Lost => self.lost = true,
            DriveFault::Restore => {
                self.lost = false;
                self.error = 0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plausibility::WheelLimits;

    const MS: TimeNs = 1_000_000;
    const AK: MitRanges = MitRanges::AK80_9;

    #[test]
    fn special_frames() {
        // bgkatz stm32f4xx_it.c l.231-237 and CubeMars AK manual: 0xFF×7 then FC / FD / FE.
        assert_eq!(ENTER_MOTOR_MODE, [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFC]);
        assert_eq!(EXIT_MOTOR_MODE[7], 0xFD);
        assert_eq!(SET_ZERO[7], 0xFE);
    }

    #[test]
    fn packing_at_both_ends_of_every_range() {
        // The minimum of every range is 0, the maximum 2^bits − 1: all bits clear / set.
        let low = MitCommand {
            p_des: -12.5,
            v_des: -50.0,
            kp: 0.0,
            kd: 0.0,
            t_ff: -18.0,
        };
        let high = MitCommand {
            p_des: 12.5,
            v_des: 50.0,
            kp: 500.0,
            kd: 5.0,
            t_ff: 18.0,
        };
        assert_eq!(low.pack(&AK), [0x00; 8]);
        assert_eq!(high.pack(&AK), [0xFF; 8]);
        // Beyond the ranges: clamped by the host (the firmware would overflow the fields).
        let beyond = MitCommand {
            p_des: 100.0,
            v_des: -100.0,
            kp: 1e6,
            kd: -1.0,
            t_ff: 40.0,
        };
        assert_eq!(beyond.pack(&AK), [0xFF, 0xFF, 0x00, 0x0F, 0xFF, 0x00, 0x0F, 0xFF]);
        // Unpacked by the firmware's formula, the ends come back exactly.
        assert_eq!(MitCommand::unpack(&[0xFF; 8], &AK), high);
        assert_eq!(MitCommand::unpack(&[0x00; 8], &AK), low);
    }

    #[test]
    fn zero_torque_is_not_representable() {
        // By hand: (0 + 18)·4095/36 = 2047.5, truncated to 2047 = 0x7FF; p: 12.5·65535/25 =
        // 32767.5 → 0x7FFF; v: 50·4095/100 = 2047.5 → 0x7FF; kp = kd = 0.
        let zero = MitCommand::torque(0.0).pack(&AK);
        assert_eq!(zero, [0x7F, 0xFF, 0x7F, 0xF0, 0x00, 0x00, 0x07, 0xFF]);
        // 2047·36/4095 − 18 = −0.0043956 N·m: the firmware applies a hair of negative torque.
        let back = MitCommand::unpack(&zero, &AK);
        assert!((back.t_ff - (2047.0 * 36.0 / 4095.0 - 18.0)).abs() < 1e-6);
        assert!((back.t_ff + 0.004_395_6).abs() < 1e-6, "{}", back.t_ff);
        // 1 N·m: 19·4095/36 = 2161.25 → 2161 = 0x871.
        let one = MitCommand::torque(1.0).pack(&AK);
        assert_eq!((one[6] & 0x0F, one[7]), (0x08, 0x71));
    }

    #[test]
    fn replies_decode_by_length() {
        // CubeMars 8 bytes: id 1, p 0x8000, v 0x800, t 0x800, 30 °C, error 0.
        let r = MitReply::decode(&[0x01, 0x80, 0x00, 0x80, 0x08, 0x00, 0x1E, 0x00], &AK).unwrap();
        assert_eq!((r.motor_id, r.p_raw), (1, 0x8000));
        // 32768·25/65535 − 12.5, 2048·100/4095 − 50, 2048·36/4095 − 18.
        assert!((r.position - 1.907_5e-4).abs() < 1e-6, "{}", r.position);
        assert!((r.velocity - 0.012_21).abs() < 1e-5, "{}", r.velocity);
        assert!((r.torque - 0.004_396).abs() < 1e-6, "{}", r.torque);
        assert_eq!(
            r.extra,
            MitReplyExtra::TemperatureError {
                temperature: 30,
                error: 0
            }
        );
        // bgkatz 7 bytes: the bus voltage over 0..40 V on 8 bits: 0x99 = 153 → 24.0 V.
        let r = MitReply::decode(&[0x02, 0, 0, 0, 0, 0, 0x99], &AK).unwrap();
        assert_eq!((r.position, r.velocity, r.torque), (-12.5, -50.0, -18.0));
        assert_eq!(r.extra, MitReplyExtra::BusVoltage(24.0));
        assert!(MitReply::decode(&[1, 2, 3, 4, 5], &AK).is_none());
        // The firmware's pack_reply keeps the integer's low bits: 13.5 rad is past P_MAX, it
        // wraps to (26·65535/25 = 68156.4 → 68156) mod 65536 = 2620 → −11.5005 rad.
        let (bytes, n) = pack_reply(MitFirmware::CubeMars, &AK, 1, [13.5, 0.0, 0.0], [30, 0]);
        let r = MitReply::decode(&bytes[..n], &AK).unwrap();
        assert_eq!(r.p_raw, 2620);
        assert!((r.position + 11.500_5).abs() < 1e-3, "{}", r.position);
    }

    /// Two emulated motors and the host on one bus, stepped every millisecond.
    struct Rig {
        host: MitMotors,
        motors: [EmulatedMit; 2],
        shaft: [ShaftTruth; 2],
        now: TimeNs,
        sent: Vec<CanFrame>,
        host_alive: bool,
    }

    impl Rig {
        fn new(firmware: MitFirmware) -> Self {
            let config = MitConfig::defaults(AK);
            Self {
                motors: [0, 1].map(|k| EmulatedMit::new(EmulatedMitConfig::new(firmware, config.motor_ids[k], AK))),
                host: MitMotors::new(config).unwrap(),
                shaft: [ShaftTruth::default(); 2],
                now: 0,
                sent: Vec::new(),
                host_alive: true,
            }
        }

        fn step(&mut self, torque: Option<[f64; 2]>) {
            self.now += MS;
            if self.host_alive {
                if let Some(t) = torque {
                    self.host.command(self.now, t);
                }
                let mut out = Vec::new();
                self.host.flush_can(self.now, &mut |f| out.push(*f));
                for f in &out {
                    for m in &mut self.motors {
                        m.on_frame(self.now, f);
                    }
                }
                self.sent.extend(out);
            }
            let mut heard = Vec::new();
            for (m, s) in self.motors.iter_mut().zip(self.shaft) {
                m.poll(self.now, s, &mut |f| heard.push(f));
            }
            for f in &heard {
                self.host.on_can(self.now, f);
            }
        }

        fn run(&mut self, ms: u32, torque: Option<[f64; 2]>) {
            for _ in 0..ms {
                self.step(torque);
            }
        }

        fn arm(&mut self) {
            self.run(5, None);
            assert_eq!(self.host.health(), MotorHealth::Disarmed);
            self.host.arm(self.now, 50);
            self.run(3, Some([0.0; 2]));
            assert_eq!(self.host.health(), MotorHealth::Armed);
            assert!(self.motors.iter().all(EmulatedMit::in_motor_mode));
        }
    }

    #[test]
    fn arms_commands_torque_only_and_unwraps_the_position() {
        let mut rig = Rig::new(MitFirmware::CubeMars);
        assert_eq!(rig.host.health(), MotorHealth::Unknown);
        // Disarmed: zero-torque frames keep the replies (and wheel readings) coming, unapplied.
        rig.run(5, None);
        assert!(rig.host.take_wheels().is_some());
        assert!(rig.motors.iter().all(|m| m.shaft_torque_nm() == 0.0));
        rig.arm();
        assert!(rig.host.take_warnings()[0].contains("CAN_TIMEOUT"));
        rig.run(3, Some([1.0, 1.0]));
        let step = 36.0 / 4095.0;
        // Left +1 N·m, right mounted reversed: −1 N·m at its shaft; quantized down by < 1 step.
        assert!((rig.motors[0].shaft_torque_nm() - 1.0).abs() < step);
        assert!((rig.motors[1].shaft_torque_nm() + 1.0).abs() < step);
        let c = rig.motors[0].command();
        assert_eq!((c.kp, c.kd), (0.0, 0.0));
        // The wheel turns past the ±12.5 rad range: the host's angle stays continuous.
        rig.host.take_wheels();
        for k in 0..400 {
            let a = 0.05 * f64::from(k);
            rig.shaft = [
                ShaftTruth {
                    angle_rad: a,
                    rate_rad_s: 50.0,
                },
                ShaftTruth {
                    angle_rad: -a,
                    rate_rad_s: -50.0,
                },
            ];
            rig.step(Some([0.0; 2]));
        }
        let w = rig.host.take_wheels().unwrap();
        let expect = 0.05 * 398.0; // the replies report the previous step's shaft
        for k in 0..2 {
            assert!((w.angle_rad[k] - expect).abs() < 25.0 / 65535.0 * 2.0, "{w:?}");
        }
        // Disarm: zero torque then exit motor mode.
        rig.host.disarm(rig.now);
        let before = rig.sent.len();
        rig.step(None);
        let to_left: Vec<[u8; 8]> = rig.sent[before..]
            .iter()
            .filter(|f| f.raw_id() == 1)
            .map(|f| f.data().try_into().unwrap())
            .collect();
        assert_eq!(to_left, vec![MitCommand::torque(0.0).pack(&AK), EXIT_MOTOR_MODE]);
        assert!(
            rig.motors
                .iter()
                .all(|m| !m.in_motor_mode() && m.shaft_torque_nm() == 0.0)
        );
    }

    #[test]
    fn the_firmware_timeout_zeroes_torque_after_25_ms() {
        let mut rig = Rig::new(MitFirmware::Bgkatz);
        rig.arm();
        rig.run(2, Some([0.5, 0.5]));
        rig.host_alive = false;
        rig.run(24, None);
        assert!(rig.motors[0].shaft_torque_nm() > 0.49);
        rig.run(2, None);
        assert_eq!(
            rig.motors[0].shaft_torque_nm(),
            0.0,
            "exact zero, not the packed −0.0044"
        );
        assert!(rig.motors[0].in_motor_mode());
    }

    fn assert_stopped(rig: &Rig, from: usize) {
        for id in [1u32, 2] {
            let to: Vec<&[u8]> = rig.sent[from..]
                .iter()
                .filter(|f| f.raw_id() == id)
                .map(|f| f.data())
                .collect();
            let at = to.iter().position(|d| *d == EXIT_MOTOR_MODE).expect("an exit frame");
            assert_eq!(to[at - 1], MitCommand::torque(0.0).pack(&AK));
        }
        assert!(rig.motors.iter().all(|m| m.shaft_torque_nm() == 0.0));
    }

    #[test]
    fn a_reported_error_is_a_named_fault() {
        let mut rig = Rig::new(MitFirmware::CubeMars);
        rig.arm();
        rig.run(5, Some([0.5, 0.5]));
        let before = rig.sent.len();
        rig.motors[1].inject(DriveFault::MotorError);
        rig.run(3, Some([0.5, 0.5]));
        assert_eq!(rig.host.health(), MotorHealth::Fault(0x11));
        assert_eq!(
            rig.host.describe_fault().unwrap(),
            "right MIT motor (id 2): error code 2 (over current)"
        );
        assert_stopped(&rig, before);
    }

    #[test]
    fn a_silent_motor_is_lost() {
        let mut rig = Rig::new(MitFirmware::CubeMars);
        rig.arm();
        let before = rig.sent.len();
        rig.motors[0].inject(DriveFault::Lost);
        rig.run(20, Some([0.5, 0.5]));
        assert_eq!(rig.host.health(), MotorHealth::Armed);
        rig.run(2, Some([0.5, 0.5]));
        assert_eq!(rig.host.health(), MotorHealth::Fault(0x20));
        assert!(
            rig.host
                .describe_fault()
                .unwrap()
                .starts_with("left MIT motor (id 1): no reply for 21 ms")
        );
        // The lost motor, cut off, zeroes its own torque 25 ms after its last command.
        rig.run(10, None);
        assert_stopped(&rig, before);
    }

    #[test]
    fn a_motor_that_stops_applying_torque_is_a_fault() {
        // The reference firmware has no error field: a motor that left motor mode shows only in
        // the torque it reports.
        let mut rig = Rig::new(MitFirmware::Bgkatz);
        rig.arm();
        rig.run(5, Some([0.5, 0.5]));
        rig.motors[0].inject(DriveFault::MotorError);
        rig.run(100, Some([0.5, 0.5]));
        assert_eq!(rig.host.health(), MotorHealth::Armed);
        rig.run(3, Some([0.5, 0.5]));
        assert_eq!(rig.host.health(), MotorHealth::Fault(0x40));
        let text = rig.host.describe_fault().unwrap();
        assert!(text.contains("reports -0.004 N·m for a command of 0.500 N·m"), "{text}");
    }

    #[test]
    fn bus_load_from_the_frame_lengths() {
        // 8n + 47 + ⌊(34 + 8n − 1)/4⌋: 8 bytes 135 bits, 7 bytes 125 bits. At 1 kHz, two motors:
        // 2·1000·(135 + 135) = 540 000 bit/s (CubeMars), 2·1000·(135 + 125) = 520 000 (bgkatz).
        let c = MitConfig::defaults(AK);
        assert_eq!(c.bus_load_bits_per_s(MS, 8), 540_000.0);
        assert_eq!(c.bus_load_bits_per_s(MS, 7), 520_000.0);
    }

    #[test]
    fn presets_and_bad_configurations() {
        assert_eq!(MitRanges::preset("ak80-9"), Some(MitRanges::AK80_9));
        assert_eq!(MitRanges::preset("AK80-64").map(|r| r.t_max), Some(144.0));
        assert!(MitRanges::preset("AK99-1").is_none());
        for (_, r) in MitRanges::PRESETS {
            r.validate().unwrap();
        }
        let mut c = MitConfig::defaults(AK);
        c.motor_ids = [0, 2];
        assert!(
            MitMotors::new(c)
                .unwrap_err()
                .contains("motor_ids[0] = 0: must differ from master_id")
        );
        let mut c = MitConfig::defaults(AK);
        c.ranges[1].t_min = 5.0;
        assert!(MitMotors::new(c).unwrap_err().starts_with("ranges[1]: t_min = 5"));
    }

    /// A CubeMars reply of motor `id` at position `p` rad, velocity `v` rad/s, error `error`.
    fn reply(id: u8, p: f32, v: f32, error: u8) -> CanFrame {
        let (data, n) = pack_reply(MitFirmware::CubeMars, &AK, id, [p, v, 0.0], [30, error]);
        CanFrame::standard(0, &data[..n]).unwrap()
    }

    fn bounded() -> MitMotors {
        let mut m = MitMotors::new(MitConfig::defaults(AK)).unwrap();
        m.set_wheel_limits(WheelLimits {
            rate_rad_s: 40.0,
            accel_rad_s2: 400.0,
        });
        m
    }

    #[test]
    fn a_reply_whose_position_jumps_or_whose_rate_disagrees_is_rejected() {
        use crate::plausibility::Check;
        // 5 rad in 1 ms (within half the ±12.5 rad range, so not a wrap): no wheel does that.
        let mut m = bounded();
        m.on_can(0, &reply(1, 0.0, 0.0, 0));
        m.on_can(0, &reply(2, 0.0, 0.0, 0));
        assert!(m.take_wheels().is_some());
        m.on_can(MS, &reply(1, 5.0, 0.0, 0));
        let v = m.take_rejection().unwrap_or_else(|| panic!("accepted"));
        assert_eq!((v.field, v.check), (Field::MitPosition(0), Check::Jump));
        assert_eq!(m.take_wheels(), None);
        // 30 rad/s (possible) while the position stands still.
        m.on_can(MS, &reply(1, 0.0, 30.0, 0));
        let v = m.take_rejection().unwrap_or_else(|| panic!("accepted"));
        assert_eq!((v.field, v.check), (Field::MitVelocity(0), Check::RateMismatch));
        // The last good position stays the reference: a small step from it passes.
        m.on_can(MS, &reply(1, 0.01, 10.0, 0));
        assert_eq!(m.take_rejection(), None);
    }

    #[test]
    fn a_position_that_wraps_at_the_range_edge_is_motion_not_a_jump() {
        // 12.49 rad, then 0.02 rad further: the 16 bits wrap to the range's start.
        let mut m = bounded();
        m.on_can(0, &reply(1, 12.49, 20.0, 0));
        m.on_can(0, &reply(2, 0.0, 0.0, 0));
        m.on_can(MS, &reply(1, 12.51, 20.0, 0));
        assert_eq!(m.take_rejection(), None);
        let r = m.take_wheels().unwrap_or_else(|| panic!("no reading"));
        // Direction −1 on the right only; the left reads +12.51 rad.
        assert!((r.angle_rad[0] - 12.51).abs() < 1e-3, "{:?}", r.angle_rad);
    }

    #[test]
    fn an_unknown_error_code_is_a_fault_named_by_number() {
        let mut m = bounded();
        m.on_can(0, &reply(1, 0.0, 0.0, 9));
        assert_eq!(
            m.health(),
            MotorHealth::Fault(MitFault::MotorError { wheel: 0, code: 9 }.code())
        );
        let d = m.fault_detail().to_string();
        assert!(d.contains("error code 9 (unknown error code)"), "{d}");
    }
}
