//! The moteus codec: CAN ids, the multiplex subframes (write, read, reply, errors, NOP), the
//! registers the rig uses with their integer mappings, the modes and fault codes, and the two
//! frames the host sends (a torque command and a stop, each with the query). Sources in the module
//! docs of [`super`]; every layout and scale below is the reference's.

use crate::can::{CanFrame, fd_length};

/// The NOP subframe: the padding of a frame up to its CAN-FD length (`can.md`).
pub const NOP: u8 = 0x50;

/// A value's encoding in a subframe: the subframe type's bits 2..3.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Resolution {
    /// 1 byte, two's complement; the most negative value means NaN / unset.
    Int8 = 0,
    /// 2 bytes, little-endian.
    Int16 = 1,
    /// 4 bytes, little-endian.
    Int32 = 2,
    /// IEEE-754 f32, little-endian.
    Float = 3,
}

impl Resolution {
    /// Of a subframe type (bits 2..3).
    pub fn of_type(t: u8) -> Self {
        match (t >> 2) & 3 {
            0 => Self::Int8,
            1 => Self::Int16,
            2 => Self::Int32,
            _ => Self::Float,
        }
    }

    /// Bytes per value.
    pub fn size(self) -> usize {
        match self {
            Self::Int8 => 1,
            Self::Int16 => 2,
            Self::Int32 | Self::Float => 4,
        }
    }
}

/// How a register's value maps onto the integer resolutions (`registers.md` "Mappings"): the
/// value of one LSB at int8, int16, int32.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Mapping {
    /// The integer itself (mode, fault code).
    Int,
    /// Revolutions: 0.01, 0.0001, 0.00001.
    Position,
    /// Revolutions per second: 0.1, 0.00025, 0.00001.
    Velocity,
    /// N·m: 0.5, 0.01, 0.001.
    Torque,
    /// Unitless (pwm, kp and kd scales): 1/127, 1/32767, 1/2147483647.
    Scale,
    /// V: 0.5, 0.1, 0.001.
    Voltage,
    /// °C: 1, 0.1, 0.001.
    Temperature,
    /// s: 0.01, 0.001, 0.000001.
    Time,
    /// A: 1, 0.1, 0.001.
    Current,
}

impl Mapping {
    /// One LSB at `res` (1 for a float).
    pub fn lsb(self, res: Resolution) -> f64 {
        let [a, b, c] = match self {
            Self::Int => [1.0, 1.0, 1.0],
            Self::Position => [0.01, 0.0001, 0.00001],
            Self::Velocity => [0.1, 0.00025, 0.00001],
            Self::Torque => [0.5, 0.01, 0.001],
            Self::Scale => [1.0 / 127.0, 1.0 / 32767.0, 1.0 / 2147483647.0],
            Self::Voltage => [0.5, 0.1, 0.001],
            Self::Temperature => [1.0, 0.1, 0.001],
            Self::Time => [0.01, 0.001, 0.000001],
            Self::Current => [1.0, 0.1, 0.001],
        };
        match res {
            Resolution::Int8 => a,
            Resolution::Int16 => b,
            Resolution::Int32 => c,
            Resolution::Float => 1.0,
        }
    }
}

/// The registers the rig reads and writes (`registers.md`).
pub mod reg {
    /// 0x000 Mode (read/write; writing 0 stops and clears faults).
    pub const MODE: u16 = 0x000;
    /// 0x001 Position, revolutions of the output shaft.
    pub const POSITION: u16 = 0x001;
    /// 0x002 Velocity, Hz at the output shaft.
    pub const VELOCITY: u16 = 0x002;
    /// 0x003 Torque, N·m at the output shaft.
    pub const TORQUE: u16 = 0x003;
    /// 0x004 Measured Q phase current, A.
    pub const Q_CURRENT: u16 = 0x004;
    /// 0x00d Voltage (input), V.
    pub const VOLTAGE: u16 = 0x00d;
    /// 0x00e Temperature (board), °C.
    pub const TEMPERATURE: u16 = 0x00e;
    /// 0x00f Fault code.
    pub const FAULT: u16 = 0x00f;
    /// 0x020 Position command (NaN: the current position).
    pub const COMMAND_POSITION: u16 = 0x020;
    /// 0x021 Velocity command.
    pub const COMMAND_VELOCITY: u16 = 0x021;
    /// 0x022 Feedforward torque.
    pub const COMMAND_FF_TORQUE: u16 = 0x022;
    /// 0x023 Kp scale.
    pub const COMMAND_KP_SCALE: u16 = 0x023;
    /// 0x024 Kd scale.
    pub const COMMAND_KD_SCALE: u16 = 0x024;
    /// 0x025 Maximum torque.
    pub const COMMAND_MAX_TORQUE: u16 = 0x025;
    /// 0x026 Commanded stop position.
    pub const COMMAND_STOP_POSITION: u16 = 0x026;
    /// 0x027 Watchdog timeout, s (0: `servo.default_timeout_s`; NaN: none).
    pub const COMMAND_TIMEOUT: u16 = 0x027;
    /// 0x02b Ki ilimit scale.
    pub const COMMAND_ILIMIT_SCALE: u16 = 0x02b;
}

/// The mapping of register `r` (the registers the rig knows; any other as an integer).
pub fn mapping_of(r: u16) -> Mapping {
    match r {
        reg::POSITION | reg::COMMAND_POSITION | reg::COMMAND_STOP_POSITION => Mapping::Position,
        reg::VELOCITY | reg::COMMAND_VELOCITY => Mapping::Velocity,
        reg::TORQUE | reg::COMMAND_FF_TORQUE | reg::COMMAND_MAX_TORQUE => Mapping::Torque,
        reg::Q_CURRENT | 0x005 => Mapping::Current,
        reg::VOLTAGE => Mapping::Voltage,
        reg::TEMPERATURE | 0x00a => Mapping::Temperature,
        reg::COMMAND_KP_SCALE | reg::COMMAND_KD_SCALE | reg::COMMAND_ILIMIT_SCALE => Mapping::Scale,
        reg::COMMAND_TIMEOUT => Mapping::Time,
        _ => Mapping::Int,
    }
}

/// Appends `value` of `mapping` at `res` to `out` as the reference's client libraries do
/// (`moteus_multiplex.h` `Saturate`): a non-finite value is the most negative integer (NaN /
/// unset), others scaled by the LSB, truncated toward zero and saturated at ±max (the most
/// negative is reserved).
pub fn encode_value(mapping: Mapping, res: Resolution, value: f64, out: &mut [u8]) -> usize {
    fn sat(value: f64, lsb: f64, max: f64, min: i64) -> i64 {
        if !value.is_finite() {
            return min;
        }
        (value / lsb).clamp(-max, max) as i64
    }
    let lsb = mapping.lsb(res);
    match res {
        Resolution::Int8 => out[0] = sat(value, lsb, 127.0, -128) as i8 as u8,
        Resolution::Int16 => out[..2].copy_from_slice(&(sat(value, lsb, 32767.0, -32768) as i16).to_le_bytes()),
        Resolution::Int32 => {
            out[..4].copy_from_slice(&(sat(value, lsb, 2147483647.0, i64::from(i32::MIN)) as i32).to_le_bytes())
        }
        Resolution::Float => out[..4].copy_from_slice(&(value as f32).to_le_bytes()),
    }
    res.size()
}

/// The value of `mapping` at `res` in `bytes` (at least `res.size()` of them): the most negative
/// integer is NaN.
pub fn decode_value(mapping: Mapping, res: Resolution, bytes: &[u8]) -> Option<f64> {
    let b = bytes.get(..res.size())?;
    let lsb = mapping.lsb(res);
    let int = |v: i64, min: i64| if v == min { f64::NAN } else { v as f64 * lsb };
    Some(match res {
        Resolution::Int8 => int(i64::from(b[0] as i8), -128),
        Resolution::Int16 => int(i64::from(i16::from_le_bytes([b[0], b[1]])), -32768),
        Resolution::Int32 => int(
            i64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            i64::from(i32::MIN),
        ),
        Resolution::Float => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
    })
}

/// The arbitration id of a frame from `source` to `destination` (7 bits each): source in the high
/// byte, destination in the low; bit 15 asks the destination to reply (`can.md` "CAN ID").
pub fn frame_id(source: u8, destination: u8, reply: bool) -> u32 {
    (if reply { 0x8000 } else { 0 }) | u32::from(source & 0x7F) << 8 | u32::from(destination & 0x7F)
}

/// An id's (source, destination, reply requested); `None` for ids above 16 bits (a CAN prefix,
/// which the rig does not configure).
pub fn split_id(id: u32) -> Option<(u8, u8, bool)> {
    (id <= 0xFFFF).then_some((((id >> 8) & 0x7F) as u8, (id & 0x7F) as u8, id & 0x8000 != 0))
}

/// Builds one frame's subframes (at most 64 bytes).
#[derive(Clone, Copy, Debug)]
pub struct Writer {
    buf: [u8; 64],
    len: usize,
}

impl Default for Writer {
    fn default() -> Self {
        Self::new()
    }
}

impl Writer {
    /// An empty frame.
    pub fn new() -> Self {
        Self { buf: [NOP; 64], len: 0 }
    }

    fn push(&mut self, bytes: &[u8]) -> Option<()> {
        let end = self.len + bytes.len();
        self.buf.get_mut(self.len..end)?.copy_from_slice(bytes);
        self.len = end;
        Some(())
    }

    fn varuint(&mut self, mut v: u32) -> Option<()> {
        loop {
            let byte = (v & 0x7F) as u8;
            v >>= 7;
            self.push(&[byte | if v != 0 { 0x80 } else { 0 }])?;
            if v == 0 {
                return Some(());
            }
        }
    }

    /// A subframe of `base` (0x00 write, 0x10 read, 0x20 reply) at `res` for `count` registers
    /// from `start`: a count of 1..=3 goes in the type's 2 LSBs, others in a varuint.
    fn header(&mut self, base: u8, res: Resolution, start: u16, count: usize) -> Option<()> {
        let t = base | (res as u8) << 2;
        if (1..=3).contains(&count) {
            self.push(&[t | count as u8])?;
        } else {
            self.push(&[t])?;
            self.varuint(count as u32)?;
        }
        self.varuint(u32::from(start))
    }

    /// Writes `values` to the registers from `start` at `res` (each register's own mapping);
    /// `None` when the frame would pass 64 bytes.
    pub fn write(&mut self, res: Resolution, start: u16, values: &[f64]) -> Option<&mut Self> {
        self.values(0x00, res, start, values)
    }

    /// A reply subframe (what a drive sends): `values` of the registers from `start`.
    pub fn reply(&mut self, res: Resolution, start: u16, values: &[f64]) -> Option<&mut Self> {
        self.values(0x20, res, start, values)
    }

    fn values(&mut self, base: u8, res: Resolution, start: u16, values: &[f64]) -> Option<&mut Self> {
        self.header(base, res, start, values.len())?;
        for (k, &v) in values.iter().enumerate() {
            let mut b = [0u8; 4];
            let n = encode_value(mapping_of(start + k as u16), res, v, &mut b);
            self.push(&b[..n])?;
        }
        Some(self)
    }

    /// Asks for `count` registers from `start` at `res`.
    pub fn read(&mut self, res: Resolution, start: u16, count: usize) -> Option<&mut Self> {
        self.header(0x10, res, start, count)?;
        Some(self)
    }

    /// The subframes so far, unpadded.
    pub fn bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }

    /// The CAN-FD frame to `id`, padded with NOPs to its length, with bit-rate switching.
    pub fn frame(&self, id: u32) -> Option<CanFrame> {
        let n = fd_length(self.len)?;
        CanFrame::fd_auto(id, &self.buf[..n], true)
    }
}

/// One item of a frame's subframes, as [`parse`] hands them over.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Item {
    /// A register written (host → drive).
    Write {
        /// The register.
        reg: u16,
        /// Its resolution.
        res: Resolution,
        /// The value in the register's unit (NaN for the reserved integer).
        value: f64,
    },
    /// A register asked for (host → drive).
    Read {
        /// The register.
        reg: u16,
        /// The resolution asked.
        res: Resolution,
    },
    /// A register's value (drive → host).
    Reply {
        /// The register.
        reg: u16,
        /// Its resolution.
        res: Resolution,
        /// The value in the register's unit.
        value: f64,
    },
    /// A write (`read` false) or read error on a register.
    Error {
        /// A read error.
        read: bool,
        /// The register.
        reg: u16,
        /// The error number.
        code: u32,
    },
}

/// Why a frame's subframes could not be read to their end.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Malformed {
    /// It ends inside a subframe, at this byte.
    Truncated(usize),
    /// A subframe type the protocol does not have, at this byte.
    UnknownType(usize),
    /// A varuint longer than 5 bytes or beyond 32 bits, or a register beyond 16 bits.
    BadVaruint(usize),
}

struct Reader<'a> {
    data: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn byte(&mut self) -> Result<u8, Malformed> {
        let b = *self.data.get(self.at).ok_or(Malformed::Truncated(self.at))?;
        self.at += 1;
        Ok(b)
    }

    fn varuint(&mut self) -> Result<u32, Malformed> {
        let start = self.at;
        let mut v: u64 = 0;
        for k in 0..5 {
            let b = self.byte()?;
            v |= u64::from(b & 0x7F) << (7 * k);
            if b & 0x80 == 0 {
                return u32::try_from(v).map_err(|_| Malformed::BadVaruint(start));
            }
        }
        Err(Malformed::BadVaruint(start))
    }

    fn register(&mut self) -> Result<u16, Malformed> {
        let start = self.at;
        u16::try_from(self.varuint()?).map_err(|_| Malformed::BadVaruint(start))
    }

    /// A subframe's count (in the type's 2 LSBs, else a varuint) and start register.
    fn count_start(&mut self, t: u8) -> Result<(u32, u16), Malformed> {
        let count = if t & 3 != 0 { u32::from(t & 3) } else { self.varuint()? };
        Ok((count, self.register()?))
    }
}

/// Reads `data`'s subframes in order, each item to `each`; NOPs (the padding) are skipped. An
/// error stops at the first bad subframe (the items before it were handed over). Never panics.
pub fn parse(data: &[u8], mut each: impl FnMut(Item)) -> Result<(), Malformed> {
    let mut r = Reader { data, at: 0 };
    while r.at < data.len() {
        let at = r.at;
        let t = r.byte()?;
        match t {
            NOP => {}
            0x00..=0x0F | 0x20..=0x2F => {
                let res = Resolution::of_type(t);
                let (count, start) = r.count_start(t)?;
                for k in 0..count {
                    let from = r.at;
                    let reg = start
                        .checked_add(k as u16)
                        .filter(|_| k <= 0xFFFF)
                        .ok_or(Malformed::BadVaruint(at))?;
                    let value = data
                        .get(from..)
                        .and_then(|b| decode_value(mapping_of(reg), res, b))
                        .ok_or(Malformed::Truncated(from))?;
                    r.at += res.size();
                    each(if t < 0x20 {
                        Item::Write { reg, res, value }
                    } else {
                        Item::Reply { reg, res, value }
                    });
                }
            }
            0x10..=0x1F => {
                let res = Resolution::of_type(t);
                let (count, start) = r.count_start(t)?;
                for k in 0..count.min(0x1_0000) {
                    let reg = start.checked_add(k as u16).ok_or(Malformed::BadVaruint(at))?;
                    each(Item::Read { reg, res });
                }
            }
            0x30 | 0x31 => {
                let reg = r.register()?;
                let code = r.varuint()?;
                each(Item::Error {
                    read: t == 0x31,
                    reg,
                    code,
                });
            }
            _ => return Err(Malformed::UnknownType(at)),
        }
    }
    Ok(())
}

/// The moteus modes (register 0x000).
pub mod mode {
    /// Stopped: writeable, clears faults.
    pub const STOPPED: u8 = 0;
    /// Fault (the fault code says which).
    pub const FAULT: u8 = 1;
    /// Position mode (the rig's torque commands run in it).
    pub const POSITION: u8 = 10;
    /// Position timeout: commands stopped coming; latched until a stop.
    pub const TIMEOUT: u8 = 11;
}

/// A mode's name (`registers.md` 0x000).
pub fn mode_name(m: u8) -> &'static str {
    match m {
        0 => "stopped",
        1 => "fault",
        2..=4 => "preparing to operate",
        5 => "pwm",
        6 => "voltage",
        7 => "voltage FOC",
        8 => "voltage DQ",
        9 => "current",
        10 => "position",
        11 => "timeout",
        12 => "zero velocity",
        13 => "stay within",
        14 => "measure inductance",
        15 => "brake",
        _ => "unknown mode",
    }
}

/// The fault codes the emulator raises (`registers.md` 0x00f).
pub mod fault {
    /// Motor driver fault (most often undervoltage).
    pub const MOTOR_DRIVER: u8 = 33;
    /// Over temperature.
    pub const OVER_TEMPERATURE: u8 = 38;
}

/// A fault code's name (`registers.md` 0x00f); codes 96..=103 are limits, not faults.
pub fn fault_name(code: u8) -> &'static str {
    match code {
        0 => "no fault",
        32 => "calibration fault",
        33 => "motor driver fault",
        34 => "over voltage",
        35 => "encoder fault",
        36 => "motor not configured",
        37 => "pwm cycle overrun",
        38 => "over temperature",
        39 => "outside limit",
        40 => "under voltage",
        41 => "config changed",
        42 => "theta invalid",
        43 => "position invalid",
        44 => "driver enable fault",
        45 => "stop position deprecated",
        46 => "timing violation",
        47 => "bemf feedforward no accel",
        48 => "invalid limits",
        49 => "position control error",
        50 => "velocity control error",
        96 => "limited by servo.max_velocity",
        97 => "limited by servo.max_power_W",
        98 => "limited by the maximum system voltage",
        99 => "limited by servo.max_current_A",
        100 => "limited by servo.fault_temperature",
        101 => "limited by servo.motor_fault_temperature",
        102 => "limited by the commanded maximum torque",
        103 => "limited by servopos.position_min/max",
        _ => "unknown fault code",
    }
}

/// The query every host frame carries, as the reference's clients default to (`moteus.py`
/// `QueryResolution`): mode int8, position, velocity and torque float, voltage, temperature and
/// fault int8.
pub fn query(w: &mut Writer) -> Option<&mut Writer> {
    w.read(Resolution::Int8, reg::MODE, 1)?
        .read(Resolution::Float, reg::POSITION, 3)?
        .read(Resolution::Int8, reg::VOLTAGE, 3)
}

/// A stop (mode 0: the drive disengages and clears its fault) with the query.
pub fn stop_command() -> Writer {
    let mut w = Writer::new();
    w.write(Resolution::Int8, reg::MODE, &[f64::from(mode::STOPPED)])
        .and_then(query)
        .unwrap_or_else(|| unreachable!("9 bytes"));
    w
}

/// Pure torque through position mode as the reference recommends it (`control-modes.md` "Torque
/// Control"): position NaN (where the shaft is), velocity 0, kp, kd and ilimit scales 0, the
/// feed-forward torque `nm` at the output shaft (f32: the int16 mapping's 0.01 N·m is too coarse
/// for a balancer), and the watchdog `timeout_s` (register 0x027, int16 ms; 0 uses
/// `servo.default_timeout_s`); then the query. 32 bytes, a CAN-FD length: no padding.
pub fn torque_command(nm: f64, timeout_s: f64) -> Writer {
    let mut w = Writer::new();
    w.write(Resolution::Int8, reg::MODE, &[f64::from(mode::POSITION)])
        .and_then(|w| w.write(Resolution::Int16, reg::COMMAND_POSITION, &[f64::NAN, 0.0]))
        .and_then(|w| w.write(Resolution::Float, reg::COMMAND_FF_TORQUE, &[nm]))
        .and_then(|w| w.write(Resolution::Int8, reg::COMMAND_KP_SCALE, &[0.0, 0.0]))
        .and_then(|w| w.write(Resolution::Int16, reg::COMMAND_TIMEOUT, &[timeout_s]))
        .and_then(|w| w.write(Resolution::Int8, reg::COMMAND_ILIMIT_SCALE, &[0.0]))
        .and_then(query)
        .unwrap_or_else(|| unreachable!("32 bytes"));
    w
}

/// The reply a controller sends to [`query`]: mode (int8), position, velocity and torque (float),
/// voltage, temperature and fault (int8). 22 bytes, sent as 24.
pub fn status_reply(mode: u8, pvt: [f64; 3], voltage_v: f64, temperature_c: f64, fault: u8) -> Writer {
    let mut w = Writer::new();
    w.reply(Resolution::Int8, reg::MODE, &[f64::from(mode)])
        .and_then(|w| w.reply(Resolution::Float, reg::POSITION, &pvt))
        .and_then(|w| {
            w.reply(
                Resolution::Int8,
                reg::VOLTAGE,
                &[voltage_v, temperature_c, f64::from(fault)],
            )
        })
        .unwrap_or_else(|| unreachable!("22 bytes"));
    w
}

/// What a drive's reply says, register by register (`None`: not in the frame).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Status {
    /// Mode (0x000).
    pub mode: Option<f64>,
    /// Position, revolutions (0x001).
    pub position: Option<f64>,
    /// Velocity, Hz (0x002).
    pub velocity: Option<f64>,
    /// Torque, N·m (0x003).
    pub torque: Option<f64>,
    /// Voltage, V (0x00d).
    pub voltage: Option<f64>,
    /// Temperature, °C (0x00e).
    pub temperature: Option<f64>,
    /// Fault code (0x00f).
    pub fault: Option<f64>,
    /// The first error subframe: (read, register, code).
    pub error: Option<(bool, u16, u32)>,
}

impl Status {
    /// The reply subframes of `data`; `Err` when they cannot be read to the end.
    pub fn decode(data: &[u8]) -> Result<Self, Malformed> {
        let mut s = Self::default();
        parse(data, |item| match item {
            Item::Reply { reg, value, .. } => {
                let slot = match reg {
                    reg::MODE => &mut s.mode,
                    reg::POSITION => &mut s.position,
                    reg::VELOCITY => &mut s.velocity,
                    reg::TORQUE => &mut s.torque,
                    reg::VOLTAGE => &mut s.voltage,
                    reg::TEMPERATURE => &mut s.temperature,
                    reg::FAULT => &mut s.fault,
                    _ => return,
                };
                *slot = Some(value);
            }
            Item::Error { read, reg, code } => {
                s.error.get_or_insert((read, reg, code));
            }
            _ => {}
        })?;
        Ok(s)
    }

    /// The mode as an integer, when it is one of 0..=255.
    pub fn mode_u8(&self) -> Option<u8> {
        small_int(self.mode)
    }

    /// The fault code as an integer, when it is one of 0..=255.
    pub fn fault_u8(&self) -> Option<u8> {
        small_int(self.fault)
    }
}

fn small_int(v: Option<f64>) -> Option<u8> {
    v.filter(|x| x.fract() == 0.0 && (0.0..=255.0).contains(x))
        .map(|x| x as u8)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::Frame;
    use crate::can::drive::testing::hex;

    #[test]
    fn the_reference_example_command_encodes_byte_for_byte() {
        // can.md "Example": mode 10 (int8), position 96 LSB = 0.0096 rev, velocity 288 LSB =
        // 0.072 Hz, feed-forward torque −176 LSB = −1.76 N·m (int16), a read of 4 int16 from
        // 0x000 and of 3 int8 from 0x00d: "01000a07206000200150ff140400130d". The values are
        // given half an LSB beyond (truncated toward zero as the client libraries do), so that
        // no rounding of 0.0096 / 0.0001 decides the byte.
        let mut w = Writer::new();
        w.write(Resolution::Int8, reg::MODE, &[10.0])
            .unwrap()
            .write(Resolution::Int16, reg::COMMAND_POSITION, &[0.00965, 0.072125, -1.765])
            .unwrap()
            .read(Resolution::Int16, reg::MODE, 4)
            .unwrap()
            .read(Resolution::Int8, reg::VOLTAGE, 3)
            .unwrap();
        assert_eq!(w.bytes(), hex("01000a07206000200150ff140400130d"));
        // "can send 8001 …": from source 0 to device 1 with a reply asked for; a 16-byte frame.
        assert_eq!(frame_id(0, 1, true), 0x8001);
        let f = w.frame(0x8001).unwrap();
        assert!(f.is_fd() && f.is_brs() && f.is_extended() && f.data().len() == 16);
    }

    #[test]
    fn the_reference_example_reply_decodes_to_its_annotations() {
        // "rcv 100 2404000a005000000170ff230d181400": mode 10, position 80 LSB = 0.008 rev,
        // velocity 256 LSB = 0.064 Hz, torque −144 LSB = −1.44 N·m; voltage 0x18 × 0.5 V = 12 V,
        // temperature 20 °C, no fault. From device 1 to 0, no reply asked.
        let s = Status::decode(&hex("2404000a005000000170ff230d181400")).unwrap();
        assert_eq!((s.mode_u8(), s.fault_u8()), (Some(10), Some(0)));
        let close = |a: Option<f64>, b: f64| (a.unwrap() - b).abs() < 1e-12;
        assert!(close(s.position, 0.008) && close(s.velocity, 0.064) && close(s.torque, -1.44));
        assert!(close(s.voltage, 12.0) && close(s.temperature, 20.0));
        assert_eq!(split_id(0x100), Some((1, 0, false)));
        assert_eq!(split_id(0x8001), Some((0, 1, true)));
        assert_eq!(split_id(0x1_0000), None);
    }

    #[test]
    fn the_client_libraries_stop_and_query_frames() {
        // lib/cpp/mjbots/moteus/test/moteus_test.cc: a stop with the default query is
        // "01000011001f01130d"; the query alone (moteus_protocol_test.cc) "11001f01130d".
        assert_eq!(stop_command().bytes(), hex("01000011001f01130d"));
        let mut w = Writer::new();
        query(&mut w).unwrap();
        assert_eq!(w.bytes(), hex("11001f01130d"));
        // moteus_test.cc: position 1.0 and velocity 2.0 as floats: "01000a0e200000803f00000040…".
        let mut w = Writer::new();
        w.write(Resolution::Int8, reg::MODE, &[10.0])
            .unwrap()
            .write(Resolution::Float, reg::COMMAND_POSITION, &[1.0, 2.0])
            .unwrap();
        assert_eq!(w.bytes(), hex("01000a0e200000803f00000040"));
    }

    #[test]
    fn the_torque_command_by_hand() {
        // 01 00 0a          mode ← 10 (position)
        // 06 20 0080 0000   2 × int16 from 0x020: position NaN (0x8000), velocity 0
        // 0d 22 0000803f    1 float at 0x022: feed-forward torque 1.0 N·m
        // 02 23 00 00       2 × int8 from 0x023: kp scale 0, kd scale 0
        // 05 27 3200        1 int16 at 0x027: watchdog 50 × 1 ms
        // 01 2b 00          1 int8 at 0x02b: ilimit scale 0
        // 11 00 1f 01 13 0d the query: 32 bytes, a CAN-FD length (no NOP padding).
        let w = torque_command(1.0, 0.05);
        let expect =
            "01000a".to_owned() + "062000800000" + "0d220000803f" + "02230000" + "05273200" + "012b00" + "11001f01130d";
        assert_eq!(w.bytes(), hex(&expect));
        let f = w.frame(frame_id(0, 1, true)).unwrap();
        assert_eq!(f.data(), w.bytes());
        // The stop pads its 9 bytes to 12 with NOPs.
        let stop = stop_command().frame(0x8001).unwrap();
        assert_eq!(stop.data()[9..], [NOP; 3]);
    }

    #[test]
    fn the_status_reply_by_hand() {
        // 21 00 0a               1 int8 reply at 0x000: mode 10
        // 2f 01 0000803f 00000040 000080bf   3 floats from 0x001: 1.0 rev, 2.0 Hz, −1.0 N·m
        // 23 0d 30 19 00         3 int8 from 0x00d: 24 V (48 × 0.5), 25 °C, fault 0
        let w = status_reply(10, [1.0, 2.0, -1.0], 24.0, 25.0, 0);
        assert_eq!(w.bytes(), hex("21000a2f010000803f00000040000080bf230d301900"));
        let s = Status::decode(w.frame(0x100).unwrap().data()).unwrap();
        assert_eq!(
            (s.mode, s.position, s.torque, s.voltage),
            (Some(10.0), Some(1.0), Some(-1.0), Some(24.0))
        );
    }

    #[test]
    fn integers_truncate_saturate_and_reserve_the_most_negative() {
        let mut b = [0u8; 4];
        // 1.999 N·m at int8 (0.5 N·m): 3 LSB (truncated); 100 N·m saturates at 127, −100 at −127.
        encode_value(Mapping::Torque, Resolution::Int8, 1.999, &mut b);
        assert_eq!(b[0], 3);
        encode_value(Mapping::Torque, Resolution::Int8, -100.0, &mut b);
        assert_eq!(b[0] as i8, -127);
        encode_value(Mapping::Torque, Resolution::Int16, f64::INFINITY, &mut b);
        assert_eq!(&b[..2], &[0x00, 0x80]);
        assert!(
            decode_value(Mapping::Position, Resolution::Int32, &[0, 0, 0, 0x80])
                .unwrap()
                .is_nan()
        );
        assert_eq!(
            decode_value(Mapping::Voltage, Resolution::Int16, &[0xF0, 0x00]),
            Some(24.0)
        );
        assert_eq!(decode_value(Mapping::Voltage, Resolution::Int16, &[0xF0]), None);
    }

    #[test]
    fn counts_above_three_go_in_a_varuint_and_bad_frames_are_named() {
        let mut w = Writer::new();
        w.reply(Resolution::Int8, 0x100, &[1.0; 4]).unwrap();
        // 0x20 (count in a varuint), 4, register 0x100 as the varuint 80 02, four bytes.
        assert_eq!(w.bytes(), hex("2004800201010101"));
        let mut regs = Vec::new();
        parse(w.bytes(), |i| {
            if let Item::Reply { reg, .. } = i {
                regs.push(reg);
            }
        })
        .unwrap();
        assert_eq!(regs, vec![0x100, 0x101, 0x102, 0x103]);
        assert_eq!(Status::decode(&hex("2404000a00")), Err(Malformed::Truncated(5)));
        assert_eq!(Status::decode(&hex("40")), Err(Malformed::UnknownType(0)));
        assert_eq!(Status::decode(&hex("21ffffffffff01")), Err(Malformed::BadVaruint(1)));
        let e = Status::decode(&hex("31100250")).unwrap();
        assert_eq!(e.error, Some((true, 0x10, 2)));
        // 64 bytes at most.
        assert!(Writer::new().write(Resolution::Float, 0x20, &[0.0; 16]).is_none());
    }
}
