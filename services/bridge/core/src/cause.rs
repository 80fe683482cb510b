//! Why the bridge stopped, in detail: the fault bit, the field and its value, the Hello field
//! and both sides, the protocol versions. The bridge sends it to the launcher as two
//! `EventKind::DisarmCause` events just before its `Disarmed` event; [`Detail::to_words`] and
//! [`Detail::from_words`] are that encoding, [`describe`] the sentence the verdict names.
//!
//! Each word is an integer below 2⁵² (exact in the event's f64 value): bit 51 the word's index,
//! bits 46–50 the detail's tag, 39–45 and 32–38 two small codes, 0–31 a payload (a count, a
//! code, or an f32's bits).

use crate::arming::DisarmReason;
use crate::message::{
    CAP_ACCEL, CAP_ENCODER_VELOCITY, CAP_ENCODERS, CAP_FAULT_INJECTION, CAP_FUSED_PITCH, CAP_GYRO, CAP_WATCHDOG,
    FAULT_NAMES, FAULTS_LATCHED,
};
use crate::plausibility::{Check, Field, Violation, fmt_num};

/// A Hello field checked against the configuration.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HelloField {
    /// `capabilities` (device's bits, the configuration's needs).
    Capabilities = 1,
    /// `max_torque_nm` (f32 bits, the configured per-motor limit's f32 bits).
    MaxTorque = 2,
    /// `encoder_counts_per_rev` (device's, `plant.hardware.counts_per_rev`).
    CountsPerRev = 3,
    /// `max_watchdog_ms` (device's, `plant.hardware.watchdog_ms`).
    MaxWatchdog = 4,
    /// `imu_rate_hz` (device's, the stale timeout in ms).
    ImuRate = 5,
    /// `wheel_rate_hz` (device's, the stale timeout in ms).
    WheelRate = 6,
}

impl HelloField {
    const ALL: [Self; 6] = [
        Self::Capabilities,
        Self::MaxTorque,
        Self::CountsPerRev,
        Self::MaxWatchdog,
        Self::ImuRate,
        Self::WheelRate,
    ];
}

/// Why the run could not arm in time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NotArmedWhy {
    /// No Hello from the device.
    NoHello = 1,
    /// The controller (and the monitor) never connected.
    NoPeers = 2,
    /// The pendulum was not held upright for the hold time.
    NotUpright = 3,
}

/// A message the device stopped sending while armed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stream {
    /// Status (10 Hz).
    Status = 1,
    /// Pong (one per Ping, 20 Hz).
    Pong = 2,
    /// ImuSample.
    Imu = 3,
    /// WheelSample (or the drives' readings).
    Wheels = 4,
}

impl Stream {
    fn name(self) -> &'static str {
        match self {
            Self::Status => "Status",
            Self::Pong => "Pong",
            Self::Imu => "ImuSample",
            Self::Wheels => "wheel reading",
        }
    }
}

/// What the bridge was doing when its port failed, for [`Detail::Io`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IoOp {
    /// Reading the device's serial port.
    ReadSerial = 1,
    /// Writing it.
    WriteSerial = 2,
    /// Reading the CAN bus.
    ReadCan = 3,
    /// Writing it.
    WriteCan = 4,
}

impl IoOp {
    const ALL: [Self; 4] = [Self::ReadSerial, Self::WriteSerial, Self::ReadCan, Self::WriteCan];

    fn name(self) -> &'static str {
        match self {
            Self::ReadSerial => "reading the serial port",
            Self::WriteSerial => "writing the serial port",
            Self::ReadCan => "reading the CAN bus",
            Self::WriteCan => "writing the CAN bus",
        }
    }
}

/// The I/O error kinds [`Detail::Io`] names when the error has no OS number (index 0: none).
const IO_KINDS: [std::io::ErrorKind; 9] = [
    std::io::ErrorKind::Other,
    std::io::ErrorKind::NotFound,
    std::io::ErrorKind::PermissionDenied,
    std::io::ErrorKind::ConnectionReset,
    std::io::ErrorKind::NotConnected,
    std::io::ErrorKind::BrokenPipe,
    std::io::ErrorKind::TimedOut,
    std::io::ErrorKind::UnexpectedEof,
    std::io::ErrorKind::Interrupted,
];

/// The code of an I/O error's kind for [`Detail::Io`] (0 for a kind it does not list).
pub fn io_kind_code(kind: std::io::ErrorKind) -> u8 {
    IO_KINDS
        .iter()
        .skip(1)
        .position(|k| *k == kind)
        .map_or(0, |i| i as u8 + 1)
}

/// A CAN motor protocol, for [`Detail::Drive`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DriveProtocol {
    /// ODrive CANSimple.
    Odrive = 1,
    /// MIT mode.
    Mit = 2,
    /// moteus (register protocol over CAN-FD).
    Moteus = 3,
}

/// The detail of a disarm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Detail {
    /// Nothing more to say (the reason says it all).
    None,
    /// More bad samples than allowed in the window; the window's first.
    Implausible {
        /// The first rejection of the burst.
        violation: Violation,
        /// Rejections in the window.
        count: u32,
    },
    /// A Hello field does not fit the configuration.
    Hello {
        /// Which.
        field: HelloField,
        /// The device's value (an f32's bits for the torque).
        device: u32,
        /// The configuration's.
        configured: u32,
    },
    /// The protocol versions differ.
    Version {
        /// The device's.
        device: u16,
        /// This host's.
        host: u16,
    },
    /// The device latched these fault bits (or reported FAULT).
    Faults {
        /// Its `faults` bits.
        bits: u16,
    },
    /// The device refused to arm.
    ArmRefused {
        /// Its `faults` bits then.
        bits: u16,
    },
    /// Armed and confirmed, the device reported disarmed with no fault.
    DeviceDisarmed,
    /// The device did not confirm the arm in time.
    ArmNotConfirmed {
        /// `arm_ack_timeout_s`, ms.
        timeout_ms: u32,
    },
    /// A CAN drive's fault.
    Drive {
        /// The protocol.
        protocol: DriveProtocol,
        /// The driver's fault code (kind × 16 + wheel).
        code: u16,
        /// The drive's error word (ODrive axis error, MIT error code), 0 when none.
        word: u32,
    },
    /// No usable Pong within 1 s of the Hello.
    NoClockSync {
        /// Pongs that arrived (all discarded).
        pongs: u32,
        /// Why the last one was discarded.
        last: Option<Violation>,
    },
    /// A Status claimed ARMED before any Arm was sent.
    ArmedBeforeArm,
    /// A message stopped while armed.
    Silent {
        /// Which.
        stream: Stream,
        /// For how long, ms.
        ms: u32,
    },
    /// Not armed within `rig.connect_timeout_s`.
    NotArmed {
        /// Why.
        why: NotArmedWhy,
    },
    /// A port failed (the device gone, the cable pulled).
    Io {
        /// Doing what.
        op: IoOp,
        /// The OS error number, 0 when there is none.
        errno: u32,
        /// The error's kind ([`io_kind_code`]) when there is no OS error number, else 0.
        kind: u8,
    },
}

const TAG_SHIFT: u32 = 46;
const A_SHIFT: u32 = 39;
const B_SHIFT: u32 = 32;

fn word(index: u64, tag: u64, a: u64, b: u64, payload: u32) -> u64 {
    (index << 51) | ((tag & 0x1F) << TAG_SHIFT) | ((a & 0x7F) << A_SHIFT) | ((b & 0x7F) << B_SHIFT) | u64::from(payload)
}

fn parts(w: u64) -> (u64, u64, u8, u8, u32) {
    (
        w >> 51,
        (w >> TAG_SHIFT) & 0x1F,
        ((w >> A_SHIFT) & 0x7F) as u8,
        ((w >> B_SHIFT) & 0x7F) as u8,
        w as u32,
    )
}

impl Detail {
    /// The two words of the `DisarmCause` events.
    pub fn to_words(&self) -> [u64; 2] {
        let two = |tag, a0, b0, p0, a1, b1, p1| [word(0, tag, a0, b0, p0), word(1, tag, a1, b1, p1)];
        match *self {
            Self::None => two(0, 0, 0, 0, 0, 0, 0),
            Self::Implausible { violation: v, count } => two(
                1,
                u64::from(v.field.code()),
                v.check as u64,
                (v.value as f32).to_bits(),
                u64::from(count.min(127)),
                0,
                (v.limit as f32).to_bits(),
            ),
            Self::Hello {
                field,
                device,
                configured,
            } => two(2, field as u64, 0, device, 0, 0, configured),
            Self::Version { device, host } => two(3, 0, 0, u32::from(device), 0, 0, u32::from(host)),
            Self::Faults { bits } => two(4, 0, 0, u32::from(bits), 0, 0, 0),
            Self::ArmRefused { bits } => two(5, 0, 0, u32::from(bits), 0, 0, 0),
            Self::DeviceDisarmed => two(6, 0, 0, 0, 0, 0, 0),
            Self::ArmNotConfirmed { timeout_ms } => two(7, 0, 0, timeout_ms, 0, 0, 0),
            Self::Drive { protocol, code, word } => two(8, protocol as u64, 0, u32::from(code), 0, 0, word),
            Self::NoClockSync { pongs, last } => match last {
                Some(v) => two(
                    9,
                    u64::from(v.field.code()),
                    v.check as u64,
                    pongs,
                    0,
                    0,
                    (v.value as f32).to_bits(),
                ),
                None => two(9, 0, 0, pongs, 0, 0, 0),
            },
            Self::ArmedBeforeArm => two(10, 0, 0, 0, 0, 0, 0),
            Self::Silent { stream, ms } => two(11, stream as u64, 0, ms, 0, 0, 0),
            Self::NotArmed { why } => two(12, why as u64, 0, 0, 0, 0, 0),
            Self::Io { op, errno, kind } => two(13, op as u64, u64::from(kind), errno, 0, 0, 0),
        }
    }

    /// Decodes the two words (in either order); `None` if they do not belong together.
    pub fn from_words(words: [u64; 2]) -> Option<Self> {
        let (mut w0, mut w1) = (parts(words[0]), parts(words[1]));
        if w0.0 == 1 {
            std::mem::swap(&mut w0, &mut w1);
        }
        let ((i0, tag, a, b, p0), (i1, tag1, a1, _, p1)) = (w0, w1);
        if i0 != 0 || i1 != 1 || tag != tag1 {
            return None;
        }
        let f32_of = |p: u32| f64::from(f32::from_bits(p));
        Some(match tag {
            0 => Self::None,
            1 => Self::Implausible {
                violation: Violation::new(Field::from_code(a)?, Check::from_code(b)?, f32_of(p0), f32_of(p1)),
                count: u32::from(a1),
            },
            2 => Self::Hello {
                field: HelloField::ALL.into_iter().find(|f| *f as u8 == a)?,
                device: p0,
                configured: p1,
            },
            3 => Self::Version {
                device: p0 as u16,
                host: p1 as u16,
            },
            4 => Self::Faults { bits: p0 as u16 },
            5 => Self::ArmRefused { bits: p0 as u16 },
            6 => Self::DeviceDisarmed,
            7 => Self::ArmNotConfirmed { timeout_ms: p0 },
            8 => Self::Drive {
                protocol: [DriveProtocol::Odrive, DriveProtocol::Mit, DriveProtocol::Moteus]
                    .into_iter()
                    .find(|p| *p as u8 == a)?,
                code: p0 as u16,
                word: p1,
            },
            9 => Self::NoClockSync {
                pongs: p0,
                last: match (Field::from_code(a), Check::from_code(b)) {
                    (Some(f), Some(c)) => Some(Violation::new(f, c, f32_of(p1), 0.0)),
                    _ => None,
                },
            },
            10 => Self::ArmedBeforeArm,
            11 => Self::Silent {
                stream: [Stream::Status, Stream::Pong, Stream::Imu, Stream::Wheels]
                    .into_iter()
                    .find(|s| *s as u8 == a)?,
                ms: p0,
            },
            12 => Self::NotArmed {
                why: [NotArmedWhy::NoHello, NotArmedWhy::NoPeers, NotArmedWhy::NotUpright]
                    .into_iter()
                    .find(|w| *w as u8 == a)?,
            },
            13 => Self::Io {
                op: IoOp::ALL.into_iter().find(|o| *o as u8 == a)?,
                errno: p0,
                kind: b,
            },
            _ => return None,
        })
    }
}

/// "driver, watchdog" (bit 8 and up: "bit 9").
pub fn fault_names(bits: u16) -> String {
    let names: Vec<String> = (0..16)
        .filter(|b| bits & (1 << b) != 0)
        .map(|b| FAULT_NAMES.get(b).map_or(format!("bit {b}"), |n| n.to_string()))
        .collect();
    if names.is_empty() {
        "none".into()
    } else {
        names.join(", ")
    }
}

/// "gyro, accelerometer": the capability bits by name.
pub fn capability_names(bits: u16) -> String {
    let table = [
        (CAP_GYRO, "gyro"),
        (CAP_ACCEL, "accelerometer"),
        (CAP_FUSED_PITCH, "fused pitch"),
        (CAP_ENCODERS, "encoders"),
        (CAP_ENCODER_VELOCITY, "encoder velocity"),
        (CAP_WATCHDOG, "watchdog"),
        (CAP_FAULT_INJECTION, "fault injection"),
    ];
    let names: Vec<&str> = table.iter().filter(|(b, _)| bits & b != 0).map(|(_, n)| *n).collect();
    if names.is_empty() {
        "none".into()
    } else {
        names.join(", ")
    }
}

impl std::fmt::Display for Detail {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Self::None => Ok(()),
            Self::Implausible { violation, count } => write!(
                f,
                "implausible device data: {violation} ({count} bad samples within 0.1 s; none was used)"
            ),
            Self::Hello {
                field,
                device,
                configured,
            } => match field {
                HelloField::Capabilities => write!(
                    f,
                    "the Hello's capabilities = {device:#06x} ({}) lack {} (this configuration needs {})",
                    capability_names(device as u16),
                    capability_names(configured as u16 & !(device as u16)),
                    capability_names(configured as u16)
                ),
                HelloField::MaxTorque => write!(
                    f,
                    "the Hello's max_torque_nm = {} N·m: the device must accept the configured \
                     plant.hardware.torque_limit_nm = {} N·m per motor",
                    fmt_num(f64::from(f32::from_bits(device))),
                    fmt_num(f64::from(f32::from_bits(configured)))
                ),
                HelloField::CountsPerRev => write!(
                    f,
                    "the Hello's encoder_counts_per_rev = {device}, configured plant.hardware.counts_per_rev = \
                     {configured}"
                ),
                HelloField::MaxWatchdog => write!(
                    f,
                    "the Hello's max_watchdog_ms = {device} is below the configured plant.hardware.watchdog_ms = \
                     {configured}"
                ),
                HelloField::ImuRate | HelloField::WheelRate => write!(
                    f,
                    "the Hello's {} = {device}: allowed above 1000 / plant.hardware.stale_timeout_s ({configured} ms) \
                     and at most 10000 Hz",
                    if field == HelloField::ImuRate {
                        "imu_rate_hz"
                    } else {
                        "wheel_rate_hz"
                    }
                ),
            },
            Self::Version { device, host } => write!(
                f,
                "the device speaks protocol version {device}, this host protocol version {host} (docs/serial-protocol.md §9)"
            ),
            Self::Faults { bits } => {
                let latched = bits & FAULTS_LATCHED;
                if latched == 0 && bits & 0xFF00 == 0 {
                    write!(f, "the device reported state FAULT (faults {})", fault_names(bits))
                } else {
                    write!(
                        f,
                        "the device latched the fault {}",
                        fault_names(bits & (FAULTS_LATCHED | 0xFF00))
                    )
                }
            }
            Self::ArmRefused { bits } => write!(f, "the device refused to arm (faults {})", fault_names(bits)),
            Self::DeviceDisarmed => write!(f, "the device disarmed on its own (no fault reported)"),
            Self::ArmNotConfirmed { timeout_ms } => write!(
                f,
                "the device did not confirm the arm within plant.hardware.arm_ack_timeout_s = {timeout_ms} ms"
            ),
            Self::Drive { protocol, code, word } => write!(f, "{}", drive_fault_text(protocol, code, word)),
            Self::NoClockSync { pongs, last } => match last {
                Some(v) if pongs > 0 => write!(
                    f,
                    "no clock sync: {pongs} Pongs in the second after the Hello, none usable; the last: {}",
                    Violation { limit: 0.0, ..v }.to_string_short()
                ),
                _ => write!(
                    f,
                    "no clock sync: the device answered no Ping in the second after its Hello"
                ),
            },
            Self::ArmedBeforeArm => write!(
                f,
                "a Status claimed ARMED before any Arm was sent (a protocol violation)"
            ),
            Self::Silent { stream, ms } => write!(
                f,
                "no {} for {ms} ms while armed ({})",
                stream.name(),
                match stream {
                    Stream::Status => "the device sends one at 10 Hz",
                    Stream::Pong => "one answers each Ping, 20 Hz",
                    _ => "a sensor stream",
                }
            ),
            Self::NotArmed { why } => write!(
                f,
                "not armed within rig.connect_timeout_s: {}",
                match why {
                    NotArmedWhy::NoHello => "no Hello from the device (check the port, the baud rate, the firmware)",
                    NotArmedWhy::NoPeers => "the controller (and the monitor) did not connect",
                    NotArmedWhy::NotUpright => {
                        "the pendulum was not held upright within plant.hardware.arm_angle_rad for plant.hardware.arm_hold_s"
                    }
                }
            ),
            Self::Io { op, errno, kind } => match (errno, IO_KINDS.get(usize::from(kind))) {
                (0, Some(&k)) if kind > 0 => write!(f, "{} failed: {}", op.name(), std::io::Error::from(k)),
                (0, _) => write!(f, "{} failed", op.name()),
                (e, _) => write!(
                    f,
                    "{} failed: {}",
                    op.name(),
                    std::io::Error::from_raw_os_error(e as i32)
                ),
            },
        }
    }
}

impl Violation {
    /// The violation without its bound, for where the bound is not carried.
    fn to_string_short(self) -> String {
        match self.check {
            Check::NotSent | Check::NotFinite | Check::UnknownCode | Check::Negative => self.to_string(),
            _ => format!("{} = {} ({:?})", self.field.name(), fmt_num(self.value), self.check),
        }
    }
}

/// The verdict's words for a disarm: the reason's name and, if the words decode, the detail
/// ("implausible_data: implausible device data: counts[left] jumped by …").
pub fn describe(reason_code: u32, words: Option<[u64; 2]>) -> String {
    let name = DisarmReason::from_code(reason_code).map_or_else(
        || format!("unknown reason code {reason_code}"),
        |r| r.name().to_string(),
    );
    match words.and_then(Detail::from_words) {
        Some(Detail::None) | None => name,
        Some(d) => format!("{name}: {d}"),
    }
}

/// A CAN drive's fault in words: "the right moteus: fault 33 (motor driver fault)".
fn drive_fault_text(protocol: DriveProtocol, code: u16, word: u32) -> String {
    let kind = code >> 4;
    let wheel = if code & 0xF == 0 { "left" } else { "right" };
    let what = match (protocol, kind) {
        (DriveProtocol::Odrive, 1) => format!("axis error {word:#x}"),
        (DriveProtocol::Odrive, 2) => "left closed-loop control".into(),
        (DriveProtocol::Odrive, 3) | (DriveProtocol::Mit, 2) => "lost (no message within its timeout)".into(),
        (DriveProtocol::Odrive, 4) | (DriveProtocol::Mit, 3) => "did not confirm the arm".into(),
        (DriveProtocol::Mit, 1) => format!(
            "error code {word} ({})",
            crate::can::mit::cubemars_error_name(word as u8)
        ),
        (DriveProtocol::Mit, 4) => "applied no torque".into(),
        (DriveProtocol::Moteus, 1) => {
            format!("fault {word} ({})", crate::can::moteus::fault_name(word.min(255) as u8))
        }
        (DriveProtocol::Moteus, 2) => "lost (no reply within its timeout)".into(),
        (DriveProtocol::Moteus, 3) => "did not enter position mode".into(),
        (DriveProtocol::Moteus, 4) => "its watchdog expired (position timeout mode)".into(),
        (DriveProtocol::Moteus, 5) => format!(
            "left position mode (mode {word}: {})",
            crate::can::moteus::mode_name(word.min(255) as u8)
        ),
        _ => format!("fault code {code:#x}"),
    };
    let name = match protocol {
        DriveProtocol::Odrive => "ODrive",
        DriveProtocol::Mit => "MIT motor",
        DriveProtocol::Moteus => "moteus",
    };
    format!("the {wheel} {name}: {what}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all_kinds() -> Vec<Detail> {
        vec![
            Detail::None,
            Detail::Implausible {
                violation: Violation::new(Field::Counts(0), Check::Jump, -2_147_483_648.0, 4173.0),
                count: 11,
            },
            Detail::Hello {
                field: HelloField::MaxTorque,
                device: f32::NAN.to_bits(),
                configured: 1.0f32.to_bits(),
            },
            Detail::Version { device: 2, host: 1 },
            Detail::Faults { bits: 0x0004 },
            Detail::ArmRefused { bits: 0x0080 },
            Detail::DeviceDisarmed,
            Detail::ArmNotConfirmed { timeout_ms: 100 },
            Detail::Drive {
                protocol: DriveProtocol::Odrive,
                code: 0x11,
                word: 0x40,
            },
            Detail::NoClockSync {
                pongs: 20,
                last: Some(Violation::new(Field::PongHostT0, Check::NotSent, 0.0, 0.0)),
            },
            Detail::NoClockSync { pongs: 0, last: None },
            Detail::ArmedBeforeArm,
            Detail::Silent {
                stream: Stream::Pong,
                ms: 260,
            },
            Detail::NotArmed {
                why: NotArmedWhy::NotUpright,
            },
            Detail::Io {
                op: IoOp::ReadSerial,
                errno: 5,
                kind: 0,
            },
            Detail::Io {
                op: IoOp::WriteSerial,
                errno: 0,
                kind: io_kind_code(std::io::ErrorKind::BrokenPipe),
            },
        ]
    }

    #[test]
    fn every_detail_survives_the_event_encoding_exactly() {
        for d in all_kinds() {
            let w = d.to_words();
            for x in w {
                assert!(x < 1 << 52, "{d:?}: {x:#x} is not exact in an f64");
                assert_eq!(x as f64 as u64, x);
            }
            let back = Detail::from_words(w);
            // NaN ≠ NaN: compare the words of the decoded detail.
            assert_eq!(back.map(|b| b.to_words()), Some(w), "{d:?}");
            assert_eq!(Detail::from_words([w[1], w[0]]).map(|b| b.to_words()), Some(w));
        }
        // Words of two different details do not pair.
        let a = Detail::ArmedBeforeArm.to_words();
        let b = Detail::DeviceDisarmed.to_words();
        assert_eq!(Detail::from_words([a[0], b[1]]), None);
    }

    #[test]
    fn the_verdict_names_the_field_the_value_and_both_sides() {
        let d = |r: DisarmReason, d: Detail| describe(r as u32, Some(d.to_words()));
        let all = all_kinds();
        let text = d(DisarmReason::ImplausibleData, all[1]);
        assert!(
            text.starts_with("implausible_data: implausible device data: counts[left] jumped by -2147483648"),
            "{text}"
        );
        let text = d(DisarmReason::HelloMismatch, all[2]);
        assert!(
            text.contains("max_torque_nm = NaN N·m") && text.contains("torque_limit_nm = 1 N·m"),
            "{text}"
        );
        let text = d(DisarmReason::ProtocolVersion, all[3]);
        assert!(
            text.contains("protocol version 2") && text.contains("protocol version 1"),
            "{text}"
        );
        assert!(d(DisarmReason::DeviceFault, all[4]).ends_with("latched the fault driver"));
        assert!(d(DisarmReason::NoClockSync, all[9]).contains("host_t0 = 0 was never sent"));
        assert!(d(DisarmReason::NoClockSync, all[10]).contains("no Ping"));
        let caps = Detail::Hello {
            field: HelloField::Capabilities,
            device: 0,
            configured: u32::from(CAP_GYRO | CAP_ACCEL | CAP_ENCODERS | CAP_WATCHDOG),
        };
        let text = d(DisarmReason::HelloMismatch, caps);
        assert!(text.contains("lack gyro, accelerometer, encoders, watchdog"), "{text}");
        let text = d(DisarmReason::Error, all[14]);
        assert!(
            text.starts_with("error: reading the serial port failed: Input/output error"),
            "{text}"
        );
        assert_eq!(
            d(DisarmReason::Error, all[15]),
            "error: writing the serial port failed: broken pipe"
        );
        // Without a detail, the reason's name; an unknown code says so.
        assert_eq!(describe(DisarmReason::BusOff as u32, None), "bus_off");
        assert_eq!(describe(99, None), "unknown reason code 99");
    }

    #[test]
    fn unknown_fault_bits_are_named_by_number() {
        assert_eq!(fault_names(0x0204), "driver, bit 9");
        assert_eq!(
            Detail::Faults { bits: 0x0200 }.to_string(),
            "the device latched the fault bit 9"
        );
    }
}
