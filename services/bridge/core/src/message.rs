//! The protocol's messages and their byte layouts (docs/serial-protocol.md, section 4), and
//! whole frames: `COBS(type | seq | body | crc16 LE) 0x00`.
//!
//! Decoding never panics: every read is bounds-checked, a short body is an error, a longer one
//! is accepted (a newer minor version appends fields), an unknown type is its own error.

use crate::cobs;
use crate::crc::crc16;

/// The protocol version of docs/serial-protocol.md.
pub const PROTOCOL_VERSION: u16 = 1;
/// Largest decoded frame (type, seq, body, CRC), bytes.
pub const MAX_FRAME: usize = 64;
/// Largest frame on the wire: COBS-encoded plus the delimiter, bytes.
pub const MAX_WIRE_FRAME: usize = cobs::max_encoded_len(MAX_FRAME) + 1;

/// Hello capability: gyro rates.
pub const CAP_GYRO: u16 = 1 << 0;
/// Hello capability: accelerometer.
pub const CAP_ACCEL: u16 = 1 << 1;
/// Hello capability: the device sends a fused pitch.
pub const CAP_FUSED_PITCH: u16 = 1 << 2;
/// Hello capability: wheel encoders.
pub const CAP_ENCODERS: u16 = 1 << 3;
/// Hello capability: the device sends encoder velocities.
pub const CAP_ENCODER_VELOCITY: u16 = 1 << 4;
/// Hello capability: a device watchdog on torque commands.
pub const CAP_WATCHDOG: u16 = 1 << 5;
/// Hello capability: fault injection (the emulator).
pub const CAP_FAULT_INJECTION: u16 = 1 << 6;

/// Status fault bit (latched): no torque command for the watchdog time while armed.
pub const FAULT_WATCHDOG: u16 = 1 << 0;
/// Status fault bit (latched): no valid frame from the host for 500 ms while armed.
pub const FAULT_HOST_SILENT: u16 = 1 << 1;
/// Status fault bit (latched): a motor driver fault.
pub const FAULT_DRIVER: u16 = 1 << 2;
/// Status fault bit (latched): the IMU stopped answering.
pub const FAULT_IMU: u16 = 1 << 3;
/// Status fault bit (latched): an encoder error.
pub const FAULT_ENCODER: u16 = 1 << 4;
/// Status fault bit: the last torque command was clamped.
pub const FAULT_TORQUE_CLAMPED: u16 = 1 << 5;
/// Status fault bit: a torque command arrived while disarmed.
pub const FAULT_TORQUE_REFUSED: u16 = 1 << 6;
/// Status fault bit: the last arm request was refused.
pub const FAULT_ARM_REFUSED: u16 = 1 << 7;
/// The latched fault bits: any of them means the device has stopped the motors.
pub const FAULTS_LATCHED: u16 = FAULT_WATCHDOG | FAULT_HOST_SILENT | FAULT_DRIVER | FAULT_IMU | FAULT_ENCODER;

/// Names of the fault bits, bit 0 first.
pub const FAULT_NAMES: [&str; 8] = [
    "watchdog",
    "host_silent",
    "driver",
    "imu",
    "encoder",
    "torque_clamped",
    "torque_refused",
    "arm_refused",
];

/// 0x01, device → host: who the device is and what it sends.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hello {
    /// The device's protocol version.
    pub protocol_version: u16,
    /// `CAP_*` bits.
    pub capabilities: u16,
    /// IMU sample rate, Hz.
    pub imu_rate_hz: u16,
    /// Wheel sample rate, Hz.
    pub wheel_rate_hz: u16,
    /// Encoder counts per motor-shaft revolution.
    pub encoder_counts_per_rev: u32,
    /// Largest motor torque the device accepts, N·m.
    pub max_torque_nm: f32,
    /// Serial number or 0.
    pub device_id: u32,
    /// Firmware version.
    pub firmware_version: u16,
    /// Longest watchdog the device supports, ms.
    pub max_watchdog_ms: u16,
}

/// 0x10, device → host: one IMU reading.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuSample {
    /// Device clock at sampling, µs (wrapping).
    pub t_us: u32,
    /// Angular rates in the IMU's axes, rad/s.
    pub gyro_rad_s: [f32; 3],
    /// Specific force in the IMU's axes, m/s².
    pub accel_m_s2: [f32; 3],
    /// The device's fused pitch, rad, or NaN.
    pub fused_pitch_rad: f32,
}

/// 0x11, device → host: both encoders.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelSample {
    /// Device clock at latching, µs (wrapping).
    pub t_us: u32,
    /// Motor-shaft counts since boot, left and right (wrapping).
    pub counts: [i32; 2],
    /// The device's velocity estimates, counts/s, or NaN.
    pub counts_per_s: [f32; 2],
}

/// 0x30, device → host: the device's state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Status {
    /// Device clock, µs.
    pub t_us: u32,
    /// 0 disarmed, 1 armed, 2 fault.
    pub state: u8,
    /// `FAULT_*` bits.
    pub faults: u16,
    /// Bad frames the device received (wrapping).
    pub rx_bad_frames: u16,
    /// Motor torque applied now, N·m.
    pub applied_torque_nm: [f32; 2],
}

/// Device states in [`Status::state`].
pub mod device_state {
    /// Disarmed: zero torque.
    pub const DISARMED: u8 = 0;
    /// Armed: torque commands apply.
    pub const ARMED: u8 = 1;
    /// Disarmed with a latched fault.
    pub const FAULT: u8 = 2;
}

/// One message of the protocol.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Message {
    /// 0x01.
    Hello(Hello),
    /// 0x02, host → device: asks for a Hello; the host's protocol version.
    HelloRequest {
        /// The host's version.
        protocol_version: u16,
    },
    /// 0x10.
    Imu(ImuSample),
    /// 0x11.
    Wheel(WheelSample),
    /// 0x20, host → device: motor torques, N·m.
    Torque {
        /// Left, right.
        torque_nm: [f32; 2],
    },
    /// 0x21, host → device: arm (with the watchdog to use) or disarm.
    Arm {
        /// True to arm.
        arm: bool,
        /// Command timeout while armed, ms.
        watchdog_ms: u16,
    },
    /// 0x30.
    Status(Status),
    /// 0x40, host → device.
    Ping {
        /// Echoed opaque value (the host's send instant, ns).
        host_t0: u64,
    },
    /// 0x41, device → host.
    Pong {
        /// The ping's value.
        host_t0: u64,
        /// Device clock when the ping was received, µs.
        device_rx_us: u32,
        /// Device clock when the pong was sent, µs.
        device_tx_us: u32,
    },
    /// 0x50, both ways.
    Heartbeat {
        /// The sender's uptime, ms.
        uptime_ms: u32,
    },
}

/// Why a frame was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameError {
    /// COBS decoding failed.
    Cobs(cobs::CobsError),
    /// Fewer than 4 bytes (type, seq, CRC) or more than [`MAX_FRAME`].
    Length(usize),
    /// The CRC does not match.
    Crc {
        /// As received.
        received: u16,
        /// As computed.
        computed: u16,
    },
    /// The body is shorter than the type's layout.
    ShortBody {
        /// The message type.
        kind: u8,
        /// Bytes received.
        len: usize,
    },
    /// A type this version does not know (not a bad frame: counted apart).
    UnknownType(u8),
}

impl Message {
    /// The type byte.
    pub fn kind(&self) -> u8 {
        match self {
            Self::Hello(_) => 0x01,
            Self::HelloRequest { .. } => 0x02,
            Self::Imu(_) => 0x10,
            Self::Wheel(_) => 0x11,
            Self::Torque { .. } => 0x20,
            Self::Arm { .. } => 0x21,
            Self::Status(_) => 0x30,
            Self::Ping { .. } => 0x40,
            Self::Pong { .. } => 0x41,
            Self::Heartbeat { .. } => 0x50,
        }
    }

    /// Writes the body into `out`; returns its length.
    fn write_body(&self, out: &mut [u8; MAX_FRAME]) -> usize {
        let mut w = Writer { buf: out, at: 0 };
        match *self {
            Self::Hello(h) => {
                w.u16(h.protocol_version);
                w.u16(h.capabilities);
                w.u16(h.imu_rate_hz);
                w.u16(h.wheel_rate_hz);
                w.u32(h.encoder_counts_per_rev);
                w.f32(h.max_torque_nm);
                w.u32(h.device_id);
                w.u16(h.firmware_version);
                w.u16(h.max_watchdog_ms);
            }
            Self::HelloRequest { protocol_version } => w.u16(protocol_version),
            Self::Imu(s) => {
                w.u32(s.t_us);
                s.gyro_rad_s.iter().for_each(|&v| w.f32(v));
                s.accel_m_s2.iter().for_each(|&v| w.f32(v));
                w.f32(s.fused_pitch_rad);
            }
            Self::Wheel(s) => {
                w.u32(s.t_us);
                s.counts.iter().for_each(|&v| w.u32(v as u32));
                s.counts_per_s.iter().for_each(|&v| w.f32(v));
            }
            Self::Torque { torque_nm } => torque_nm.iter().for_each(|&v| w.f32(v)),
            Self::Arm { arm, watchdog_ms } => {
                w.u8(u8::from(arm));
                w.u8(0);
                w.u16(watchdog_ms);
            }
            Self::Status(s) => {
                w.u32(s.t_us);
                w.u8(s.state);
                w.u8(0);
                w.u16(s.faults);
                w.u16(s.rx_bad_frames);
                w.u16(0);
                s.applied_torque_nm.iter().for_each(|&v| w.f32(v));
            }
            Self::Ping { host_t0 } => w.u64(host_t0),
            Self::Pong {
                host_t0,
                device_rx_us,
                device_tx_us,
            } => {
                w.u64(host_t0);
                w.u32(device_rx_us);
                w.u32(device_tx_us);
            }
            Self::Heartbeat { uptime_ms } => w.u32(uptime_ms),
        }
        w.at
    }

    /// Decodes a body of type `kind`.
    pub fn decode_body(kind: u8, body: &[u8]) -> Result<Self, FrameError> {
        let need = match kind {
            0x01 => 24,
            0x02 => 2,
            0x10 => 32,
            0x11 => 20,
            0x20 => 8,
            0x21 => 4,
            0x30 => 20,
            0x40 => 8,
            0x41 => 16,
            0x50 => 4,
            other => return Err(FrameError::UnknownType(other)),
        };
        if body.len() < need {
            return Err(FrameError::ShortBody { kind, len: body.len() });
        }
        let r = Reader(body);
        Ok(match kind {
            0x01 => Self::Hello(Hello {
                protocol_version: r.u16(0),
                capabilities: r.u16(2),
                imu_rate_hz: r.u16(4),
                wheel_rate_hz: r.u16(6),
                encoder_counts_per_rev: r.u32(8),
                max_torque_nm: r.f32(12),
                device_id: r.u32(16),
                firmware_version: r.u16(20),
                max_watchdog_ms: r.u16(22),
            }),
            0x02 => Self::HelloRequest {
                protocol_version: r.u16(0),
            },
            0x10 => Self::Imu(ImuSample {
                t_us: r.u32(0),
                gyro_rad_s: [r.f32(4), r.f32(8), r.f32(12)],
                accel_m_s2: [r.f32(16), r.f32(20), r.f32(24)],
                fused_pitch_rad: r.f32(28),
            }),
            0x11 => Self::Wheel(WheelSample {
                t_us: r.u32(0),
                counts: [r.u32(4) as i32, r.u32(8) as i32],
                counts_per_s: [r.f32(12), r.f32(16)],
            }),
            0x20 => Self::Torque {
                torque_nm: [r.f32(0), r.f32(4)],
            },
            0x21 => Self::Arm {
                arm: r.u8(0) != 0,
                watchdog_ms: r.u16(2),
            },
            0x30 => Self::Status(Status {
                t_us: r.u32(0),
                state: r.u8(4),
                faults: r.u16(6),
                rx_bad_frames: r.u16(8),
                applied_torque_nm: [r.f32(12), r.f32(16)],
            }),
            0x40 => Self::Ping { host_t0: r.u64(0) },
            0x41 => Self::Pong {
                host_t0: r.u64(0),
                device_rx_us: r.u32(8),
                device_tx_us: r.u32(12),
            },
            _ => Self::Heartbeat { uptime_ms: r.u32(0) },
        })
    }
}

/// Encodes `message` with frame counter `seq` as a complete wire frame (COBS, delimiter) into
/// `out`; returns its length.
pub fn encode_frame(seq: u8, message: &Message, out: &mut [u8; MAX_WIRE_FRAME]) -> usize {
    let mut raw = [0u8; MAX_FRAME];
    let mut body = [0u8; MAX_FRAME];
    let n = message.write_body(&mut body);
    raw[0] = message.kind();
    raw[1] = seq;
    raw[2..2 + n].copy_from_slice(&body[..n]);
    let crc = crc16(&raw[..2 + n]);
    raw[2 + n..4 + n].copy_from_slice(&crc.to_le_bytes());
    // The buffer is sized for the largest frame, so encoding cannot run out of room.
    let len = cobs::encode(&raw[..4 + n], &mut out[..MAX_WIRE_FRAME - 1]).unwrap_or(0);
    out[len] = 0;
    len + 1
}

/// Decodes one frame's COBS data (without its delimiter) into `(seq, message)`.
pub fn decode_frame(encoded: &[u8]) -> Result<(u8, Message), FrameError> {
    let mut raw = [0u8; MAX_FRAME];
    let n = cobs::decode(encoded, &mut raw).map_err(|e| match e {
        cobs::CobsError::TooLong => FrameError::Length(cobs::max_encoded_len(encoded.len())),
        other => FrameError::Cobs(other),
    })?;
    if n < 4 {
        return Err(FrameError::Length(n));
    }
    let computed = crc16(&raw[..n - 2]);
    let received = u16::from_le_bytes([raw[n - 2], raw[n - 1]]);
    if computed != received {
        return Err(FrameError::Crc { received, computed });
    }
    Message::decode_body(raw[0], &raw[2..n - 2]).map(|m| (raw[1], m))
}

/// Little-endian writer into a fixed buffer (bodies are at most 24 bytes, far inside it).
struct Writer<'a> {
    buf: &'a mut [u8; MAX_FRAME],
    at: usize,
}

impl Writer<'_> {
    fn bytes<const N: usize>(&mut self, b: [u8; N]) {
        if let Some(dst) = self.buf.get_mut(self.at..self.at + N) {
            dst.copy_from_slice(&b);
            self.at += N;
        }
    }
    fn u8(&mut self, v: u8) {
        self.bytes([v]);
    }
    fn u16(&mut self, v: u16) {
        self.bytes(v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.bytes(v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.bytes(v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.bytes(v.to_le_bytes());
    }
}

/// Little-endian reader; the caller checked the length, a short read yields zeros.
struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn bytes<const N: usize>(&self, at: usize) -> [u8; N] {
        let mut b = [0u8; N];
        if let Some(src) = self.0.get(at..at + N) {
            b.copy_from_slice(src);
        }
        b
    }
    fn u8(&self, at: usize) -> u8 {
        self.bytes::<1>(at)[0]
    }
    fn u16(&self, at: usize) -> u16 {
        u16::from_le_bytes(self.bytes(at))
    }
    fn u32(&self, at: usize) -> u32 {
        u32::from_le_bytes(self.bytes(at))
    }
    fn u64(&self, at: usize) -> u64 {
        u64::from_le_bytes(self.bytes(at))
    }
    fn f32(&self, at: usize) -> f32 {
        f32::from_le_bytes(self.bytes(at))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Decodes one wire frame (delimiter included).
    fn decode_wire(wire: &[u8]) -> Result<(u8, Message), FrameError> {
        assert_eq!(wire.last(), Some(&0));
        decode_frame(&wire[..wire.len() - 1])
    }

    /// The golden frames of docs/serial-protocol.md section 7, written from the spec (CRCs by
    /// the spec's C function), not produced by this encoder.
    #[test]
    fn golden_frames_decode_as_specified() {
        let cases: Vec<(&[u8], u8, Message)> = vec![
            (
                &[0x02, 0x50, 0x02, 0x07, 0x01, 0x01, 0x03, 0xA9, 0x2F, 0x00],
                0,
                Message::Heartbeat { uptime_ms: 7 },
            ),
            (
                &[0x04, 0x21, 0x05, 0x01, 0x02, 0x32, 0x03, 0xAC, 0x48, 0x00],
                5,
                Message::Arm {
                    arm: true,
                    watchdog_ms: 50,
                },
            ),
            (
                &[
                    0x03, 0x20, 0x01, 0x01, 0x03, 0x80, 0x3F, 0x01, 0x01, 0x04, 0xBF, 0x14, 0xD8, 0x00,
                ],
                1,
                Message::Torque { torque_nm: [1.0, -0.5] },
            ),
            (
                &[0x02, 0x02, 0x02, 0x01, 0x03, 0x99, 0x5A, 0x00],
                0,
                Message::HelloRequest { protocol_version: 1 },
            ),
            (
                &[
                    0x0D, 0x40, 0x03, 0x08, 0x07, 0x06, 0x05, 0x04, 0x03, 0x02, 0x01, 0xAD, 0xF2, 0x00,
                ],
                3,
                Message::Ping {
                    host_t0: 0x0102_0304_0506_0708,
                },
            ),
            (
                &[
                    0x0D, 0x41, 0x09, 0x08, 0x07, 0x06, 0x05, 0x04, 0x03, 0x02, 0x01, 0xE8, 0x03, 0x01, 0x03, 0xF2,
                    0x03, 0x01, 0x03, 0xDF, 0x26, 0x00,
                ],
                9,
                Message::Pong {
                    host_t0: 0x0102_0304_0506_0708,
                    device_rx_us: 1000,
                    device_tx_us: 1010,
                },
            ),
            (
                &[
                    0x06, 0x30, 0x07, 0x40, 0xE2, 0x01, 0x02, 0x01, 0x02, 0x20, 0x02, 0x03, 0x01, 0x01, 0x01, 0x01,
                    0x03, 0x80, 0x3E, 0x01, 0x05, 0x80, 0xBE, 0x04, 0xE9, 0x00,
                ],
                7,
                Message::Status(Status {
                    t_us: 123_456,
                    state: device_state::ARMED,
                    faults: FAULT_TORQUE_CLAMPED,
                    rx_bad_frames: 3,
                    applied_torque_nm: [0.25, -0.25],
                }),
            ),
        ];
        for (wire, seq, message) in cases {
            assert_eq!(decode_wire(wire), Ok((seq, message)), "{wire:02X?}");
            // And the encoder writes the same bytes.
            let mut out = [0u8; MAX_WIRE_FRAME];
            let n = encode_frame(seq, &message, &mut out);
            assert_eq!(&out[..n], wire, "{message:?}");
        }
    }

    #[test]
    fn golden_wheel_sample_with_a_nan_velocity() {
        let wire = [
            0x05, 0x11, 0x2B, 0xE8, 0x03, 0x01, 0x07, 0xFE, 0xFF, 0xFF, 0xFF, 0x2C, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01,
            0x01, 0x01, 0x05, 0xC0, 0x7F, 0xA8, 0x7F, 0x00,
        ];
        let Ok((0x2B, Message::Wheel(w))) = decode_wire(&wire) else {
            panic!("{:?}", decode_wire(&wire));
        };
        assert_eq!((w.t_us, w.counts), (1000, [-2, 300]));
        assert_eq!(w.counts_per_s[0], 0.0);
        assert!(w.counts_per_s[1].is_nan());
    }

    fn all_messages() -> Vec<Message> {
        vec![
            Message::Hello(Hello {
                protocol_version: 1,
                capabilities: 0x3F,
                imu_rate_hz: 1000,
                wheel_rate_hz: 500,
                encoder_counts_per_rev: 4096,
                max_torque_nm: 2.5,
                device_id: 0xC0FFEE,
                firmware_version: 3,
                max_watchdog_ms: 200,
            }),
            Message::HelloRequest { protocol_version: 1 },
            Message::Imu(ImuSample {
                t_us: u32::MAX,
                gyro_rad_s: [0.1, -0.2, 0.3],
                accel_m_s2: [0.0, 0.0, 9.81],
                fused_pitch_rad: -0.01,
            }),
            Message::Wheel(WheelSample {
                t_us: 5,
                counts: [i32::MIN, i32::MAX],
                counts_per_s: [1e5, -3.0],
            }),
            Message::Torque { torque_nm: [0.0, -0.0] },
            Message::Arm {
                arm: false,
                watchdog_ms: 0,
            },
            Message::Status(Status {
                t_us: 0,
                state: device_state::FAULT,
                faults: FAULT_WATCHDOG | FAULT_DRIVER,
                rx_bad_frames: u16::MAX,
                applied_torque_nm: [0.0, 0.0],
            }),
            Message::Ping { host_t0: u64::MAX },
            Message::Pong {
                host_t0: 0,
                device_rx_us: 1,
                device_tx_us: 2,
            },
            Message::Heartbeat { uptime_ms: 0 },
        ]
    }

    #[test]
    fn every_message_round_trips_for_every_seq() {
        for message in all_messages() {
            for seq in [0u8, 1, 0xFE, 0xFF] {
                let mut out = [0u8; MAX_WIRE_FRAME];
                let n = encode_frame(seq, &message, &mut out);
                assert!(n <= MAX_WIRE_FRAME);
                assert!(!out[..n - 1].contains(&0));
                assert_eq!(decode_frame(&out[..n - 1]), Ok((seq, message)));
            }
        }
    }

    #[test]
    fn errors_are_named() {
        // A CRC flipped.
        let mut wire = [0x02, 0x50, 0x02, 0x07, 0x01, 0x01, 0x03, 0xA9, 0x2E];
        assert!(matches!(
            decode_frame(&wire),
            Err(FrameError::Crc { received: 0x2EA9, .. })
        ));
        // A body byte flipped.
        wire[8] = 0x2F;
        wire[3] = 0x08;
        assert!(matches!(decode_frame(&wire), Err(FrameError::Crc { .. })));
        // Too short.
        assert_eq!(decode_frame(&[0x03, 0x50, 0x01]), Err(FrameError::Length(2)));
        // An unknown type with a valid CRC: type 0x77, seq 0, CRC of [77 00].
        let crc = crc16(&[0x77, 0x00]).to_le_bytes();
        let mut enc = [0u8; 8];
        let n = cobs::encode(&[0x77, 0x00, crc[0], crc[1]], &mut enc).unwrap();
        assert_eq!(decode_frame(&enc[..n]), Err(FrameError::UnknownType(0x77)));
        // A known type with a short body: a heartbeat with 2 bytes.
        let raw = [0x50, 0x00, 0x07, 0x00];
        let crc = crc16(&raw).to_le_bytes();
        let n = cobs::encode(&[raw[0], raw[1], raw[2], raw[3], crc[0], crc[1]], &mut enc).unwrap();
        assert_eq!(
            decode_frame(&enc[..n]),
            Err(FrameError::ShortBody { kind: 0x50, len: 2 })
        );
    }

    #[test]
    fn a_longer_body_is_accepted_for_forward_compatibility() {
        let raw = [0x50, 0x04, 0x07, 0x00, 0x00, 0x00, 0xAA, 0xBB];
        let crc = crc16(&raw).to_le_bytes();
        let mut full = raw.to_vec();
        full.extend_from_slice(&crc);
        let mut enc = [0u8; 16];
        let n = cobs::encode(&full, &mut enc).unwrap();
        assert_eq!(decode_frame(&enc[..n]), Ok((4, Message::Heartbeat { uptime_ms: 7 })));
    }

    #[test]
    fn random_bytes_never_panic() {
        let mut x: u64 = 12345;
        let mut accepted = 0;
        for len in 0..20_000usize {
            let n = len % 80;
            let bytes: Vec<u8> = (0..n)
                .map(|_| {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    (x >> 33) as u8
                })
                .collect();
            if decode_frame(&bytes).is_ok() {
                accepted += 1;
            }
        }
        // A random 16-bit CRC matches about once in 65 536 tries, and COBS must also decode.
        assert!(accepted < 5, "{accepted}");
    }
}
