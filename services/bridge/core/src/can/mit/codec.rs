//! The MIT-mode codec: the special frames, the motor models' value ranges, the firmware's
//! fixed-point packing of commands and replies, and the CubeMars error codes (sources in the
//! module docs of [`super`]).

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
