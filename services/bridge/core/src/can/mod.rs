//! CAN: the frame type, its wire time, and the seams the motor protocols plug into.
//!
//! The motor protocols (ODrive CANSimple in `odrive`, MIT mode in `mit`) are pure: a host
//! driver turns torques into frames and frames into wheel readings ([`MotorDriver`]'s
//! [`on_can`](crate::motors::MotorDriver::on_can) and
//! [`flush_can`](crate::motors::MotorDriver::flush_can)); an emulated drive
//! ([`EmulatedDrive`]) answers frames and applies torque to the emulator's plant. The transports
//! (SocketCAN, SLCAN adapters) and the emulated bus move [`CanFrame`]s and know nothing of the
//! protocols. Each protocol is a folder of its codec, its host driver (its state machine in
//! the shared skeleton, [`drive::CanDriver`]) and its emulated drive: a third one is a new
//! folder here.
//!
//! [`MotorDriver`]: crate::motors::MotorDriver

pub mod bus;
pub mod drive;
pub mod load;
pub mod loopback;
pub mod slcan;

pub use embedded_can::{ExtendedId, Frame, Id, StandardId};
use twip_shared_types::TimeNs;

pub mod fdcanusb;
pub mod mit;
pub mod moteus;
pub mod odrive;
pub mod probe;

/// The data lengths a CAN-FD frame can have (ISO 11898-1:2015, DLC 0..=15).
pub const FD_LENGTHS: [usize; 16] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64];

/// The shortest CAN-FD data length that holds `n` bytes; `None` above 64.
pub fn fd_length(n: usize) -> Option<usize> {
    FD_LENGTHS.iter().copied().find(|&l| l >= n)
}

/// One CAN frame, data or remote: classic (up to 8 data bytes, the ODrive and MIT drives), or
/// CAN-FD (up to 64, with or without bit-rate switching: moteus). A classic frame's fields and
/// behaviour are those of the classic type it was before FD came in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CanFrame {
    id: Id,
    remote: bool,
    fd: bool,
    brs: bool,
    dlc: u8,
    data: [u8; 64],
}

impl CanFrame {
    /// A data frame with an 11-bit identifier; `None` when `id > 0x7FF` or `data` is over 8 bytes.
    pub fn standard(id: u16, data: &[u8]) -> Option<Self> {
        Self::new(StandardId::new(id)?, data)
    }

    /// A remote (RTR) frame with an 11-bit identifier asking for `dlc` bytes.
    pub fn standard_remote(id: u16, dlc: u8) -> Option<Self> {
        Self::new_remote(StandardId::new(id)?, usize::from(dlc))
    }

    /// A CAN-FD data frame; `brs`: the data phase at the data bit rate. `None` when `data` is over
    /// 64 bytes or not one of [`FD_LENGTHS`] (pad it first: [`fd_length`]).
    pub fn fd(id: impl Into<Id>, data: &[u8], brs: bool) -> Option<Self> {
        if !FD_LENGTHS.contains(&data.len()) {
            return None;
        }
        Some(Self::data_frame(id.into(), data, true, brs))
    }

    /// A data frame of `data` (at most 64 bytes, checked by the callers).
    fn data_frame(id: Id, data: &[u8], fd: bool, brs: bool) -> Self {
        let mut bytes = [0u8; 64];
        bytes[..data.len()].copy_from_slice(data);
        Self {
            id,
            remote: false,
            fd,
            brs,
            dlc: data.len() as u8,
            data: bytes,
        }
    }

    /// A CAN-FD frame to `raw_id`: standard when it fits 11 bits, else extended (29 bits, as
    /// moteus and the fdcanusb choose); `None` above 29 bits or for a length [`Self::fd`] refuses.
    pub fn fd_auto(raw_id: u32, data: &[u8], brs: bool) -> Option<Self> {
        match u16::try_from(raw_id).ok().and_then(StandardId::new) {
            Some(s) => Self::fd(s, data, brs),
            None => Self::fd(ExtendedId::new(raw_id)?, data, brs),
        }
    }

    /// A CAN-FD frame.
    pub fn is_fd(&self) -> bool {
        self.fd
    }

    /// A CAN-FD frame whose data phase switches to the data bit rate.
    pub fn is_brs(&self) -> bool {
        self.fd && self.brs
    }

    /// The identifier's raw value (11 or 29 bits).
    pub fn raw_id(&self) -> u32 {
        match self.id {
            Id::Standard(s) => u32::from(s.as_raw()),
            Id::Extended(e) => e.as_raw(),
        }
    }
}

impl Frame for CanFrame {
    fn new(id: impl Into<Id>, data: &[u8]) -> Option<Self> {
        if data.len() > 8 {
            return None;
        }
        Some(Self::data_frame(id.into(), data, false, false))
    }

    fn new_remote(id: impl Into<Id>, dlc: usize) -> Option<Self> {
        (dlc <= 8).then(|| Self {
            id: id.into(),
            remote: true,
            fd: false,
            brs: false,
            dlc: dlc as u8,
            data: [0; 64],
        })
    }

    fn is_extended(&self) -> bool {
        matches!(self.id, Id::Extended(_))
    }

    fn is_remote_frame(&self) -> bool {
        self.remote
    }

    fn id(&self) -> Id {
        self.id
    }

    /// The data length in bytes (a CAN-FD frame's 12..=64 included).
    fn dlc(&self) -> usize {
        usize::from(self.dlc)
    }

    fn data(&self) -> &[u8] {
        if self.remote {
            &[]
        } else {
            &self.data[..usize::from(self.dlc)]
        }
    }
}

/// Bits of `frame` on the wire, worst-case bit stuffing included, plus the 3-bit interframe
/// space: 8-byte standard data frame = 135 bits (ISO 11898-1 frame layout; stuffing applies to
/// the 34 + 8·n bits from SOF to the CRC, one stuff bit per 4 in the worst case). A CAN-FD
/// frame's bits are [`fd_frame_bits`]'s two phases added (all at one rate).
pub fn frame_bits(frame: &CanFrame) -> u32 {
    if frame.is_fd() {
        let (a, d) = fd_frame_bits(frame);
        return a + d;
    }
    let payload_bits = 8 * frame.data().len() as u32;
    // SOF..CRC (stuffable) for standard: 1 + 11 + 1 RTR + 1 IDE + 1 r0 + 4 DLC + data + 15 CRC.
    // Extended adds SRR, IDE and 18 identifier bits, and r1.
    let stuffable = if frame.is_extended() { 54 } else { 34 } + payload_bits;
    let stuff = (stuffable - 1) / 4;
    // CRC delimiter, ACK slot and delimiter, 7-bit EOF, 3-bit intermission.
    stuffable + stuff + 1 + 2 + 7 + 3
}

/// A CAN-FD frame's bits in its two phases, worst-case stuffing included: (at the nominal rate,
/// at the data rate). ISO 11898-1:2015 layout. Arbitration phase: SOF, the identifier, RRS, IDE,
/// FDF, res, BRS = 17 bits standard (36 extended: SRR, IDE and 18 more identifier bits), one
/// stuff bit per 4 after the first, then ACK slot and delimiter, 7-bit EOF and 3-bit
/// intermission (12). Data phase: ESI, the 4-bit DLC and the data (5 + 8n, one stuff bit per 4),
/// the 4-bit stuff count and the CRC (17 bits up to 16 data bytes, 21 beyond) with their fixed
/// stuff bits (one before each 4 bits: 6 or 7), and the CRC delimiter.
pub fn fd_frame_bits(frame: &CanFrame) -> (u32, u32) {
    let n = frame.data().len() as u32;
    let head = if frame.is_extended() { 36 } else { 17 };
    let arbitration = head + (head - 1) / 4 + 12;
    let dynamic = 5 + 8 * n;
    let (crc, fixed) = if n <= 16 { (17, 6) } else { (21, 7) };
    let data = dynamic + dynamic.div_ceil(4) + 4 + crc + fixed + 1;
    (arbitration, data)
}

/// Time `frame` occupies the bus at `bit_rate` bit/s, ns (a CAN-FD frame all at that rate).
pub fn frame_time_ns(frame: &CanFrame, bit_rate: u32) -> TimeNs {
    frame_time_fd_ns(frame, bit_rate, bit_rate)
}

/// Time `frame` occupies the bus, ns: a classic frame at `nominal` bit/s; a CAN-FD frame's
/// arbitration phase at `nominal`, its data phase at `data_rate` when it switches (BRS), else
/// at `nominal` too.
pub fn frame_time_fd_ns(frame: &CanFrame, nominal: u32, data_rate: u32) -> TimeNs {
    let ns = |bits: u32, rate: u32| u64::from(bits) * 1_000_000_000 / u64::from(rate.max(1));
    if !frame.is_fd() {
        return ns(frame_bits(frame), nominal);
    }
    let (a, d) = fd_frame_bits(frame);
    if frame.is_brs() {
        // Each phase rounded down on its own, as the classic time is.
        ns(a, nominal) + ns(d, data_rate)
    } else {
        ns(a + d, nominal)
    }
}

/// The wheel as the emulated plant has it, at the drive's shaft side of the gear.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ShaftTruth {
    /// Motor shaft angle, rad (wheel angle relative to the body times the gear ratio and the
    /// mounting direction).
    pub angle_rad: f64,
    /// Motor shaft rate, rad/s.
    pub rate_rad_s: f64,
}

/// A fault an emulated drive can be told to have.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DriveFault {
    /// A motor error (over-current, say): torque off, reported in the drive's own way, latched
    /// until cleared.
    MotorError,
    /// The node falls silent and ignores every frame (a cut wire, a brown-out).
    Lost,
    /// The drive's command watchdog fires now, as if the host's commands had stopped reaching
    /// it (moteus: the latched position timeout mode; ODrive: WATCHDOG_TIMER_EXPIRED; MIT: the
    /// firmware's timeout zeroes the command).
    Timeout,
    /// The fault's cause is gone (a latched error still needs the host to clear it).
    Restore,
}

/// One emulated drive on the emulator's bus (one wheel): it answers frames the way the real
/// firmware does, and tells the emulator which shaft torque it applies.
pub trait EmulatedDrive {
    /// A frame seen on the bus at `now_ns` (every node sees every frame, its own excepted).
    fn on_frame(&mut self, now_ns: TimeNs, frame: &CanFrame);
    /// Lets time pass to `now_ns` (watchdogs, cyclic messages); frames to send go to `out`.
    fn poll(&mut self, now_ns: TimeNs, shaft: ShaftTruth, out: &mut dyn FnMut(CanFrame));
    /// The torque applied at the motor shaft now, N·m (zero unless armed and commanded).
    fn shaft_torque_nm(&self) -> f64;
    /// Injects a fault now.
    fn inject(&mut self, fault: DriveFault);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worst_case_frame_lengths_match_the_textbook_formula() {
        // 8n + 47 + ⌊(34 + 8n − 1)/4⌋ for standard, 8n + 67 + ⌊(54 + 8n − 1)/4⌋ for extended
        // (Davis et al., "Controller Area Network schedulability analysis", 2007, eq. 1 + IFS).
        for n in 0..=8usize {
            let data = [0u8; 8];
            let s = CanFrame::standard(0x123, &data[..n]).unwrap();
            let e = CanFrame::new(ExtendedId::new(0x1234_5678).unwrap(), &data[..n]).unwrap();
            let n = n as u32;
            assert_eq!(frame_bits(&s), 8 * n + 47 + (34 + 8 * n - 1) / 4);
            assert_eq!(frame_bits(&e), 8 * n + 67 + (54 + 8 * n - 1) / 4);
        }
        let full = CanFrame::standard(0x00E, &[0; 8]).unwrap();
        assert_eq!(frame_bits(&full), 135);
        assert_eq!(frame_time_ns(&full, 1_000_000), 135_000);
    }

    #[test]
    fn frames_keep_their_fields() {
        let f = CanFrame::standard(0x7FF, &[1, 2, 3]).unwrap();
        assert_eq!(
            (f.raw_id(), f.dlc(), f.data(), f.is_remote_frame()),
            (0x7FF, 3, &[1u8, 2, 3][..], false)
        );
        assert!(CanFrame::standard(0x800, &[]).is_none());
        assert!(CanFrame::standard(1, &[0; 9]).is_none());
        let r = CanFrame::standard_remote(0x009, 8).unwrap();
        assert_eq!((r.dlc(), r.data().len(), r.is_remote_frame()), (8, 0, true));
        assert!(!f.is_fd() && !r.is_fd() && !f.is_brs());
    }

    #[test]
    fn fd_frames_take_only_the_fd_lengths() {
        let f = CanFrame::fd_auto(0x8001, &[7; 12], true).unwrap();
        assert!(f.is_fd() && f.is_brs() && f.is_extended());
        assert_eq!((f.raw_id(), f.dlc(), f.data()), (0x8001, 12, &[7u8; 12][..]));
        assert!(!CanFrame::fd_auto(0x100, &[0; 3], false).unwrap().is_extended());
        assert!(CanFrame::fd_auto(0x100, &[0; 9], true).is_none());
        assert!(CanFrame::fd_auto(0x100, &[0; 65], true).is_none());
        assert!(CanFrame::fd_auto(0x2000_0000, &[], true).is_none());
        assert_eq!(
            [0, 8, 9, 13, 33, 49, 64, 65].map(fd_length),
            [Some(0), Some(8), Some(12), Some(16), Some(48), Some(64), Some(64), None]
        );
        // An FD frame is never equal to the classic frame of the same bytes.
        assert_ne!(CanFrame::fd_auto(1, &[1], false), CanFrame::standard(1, &[1]));
    }

    #[test]
    fn fd_frame_lengths_by_hand_from_the_iso_layout() {
        // Standard id, 64 bytes: arbitration 17 + ⌊16/4⌋ = 21, + 12 = 33 bits; data phase
        // 5 + 512 = 517, + ⌈517/4⌉ = 130 stuff bits, + 4 stuff count + 21 CRC + 7 fixed stuff
        // + 1 delimiter = 680. At 1 Mbit/s and 5 Mbit/s: 33 µs + 136 µs = 169 µs.
        let f = CanFrame::fd_auto(0x100, &[0; 64], true).unwrap();
        assert_eq!(fd_frame_bits(&f), (33, 680));
        assert_eq!(frame_time_fd_ns(&f, 1_000_000, 5_000_000), 33_000 + 136_000);
        // Without BRS all 713 bits at the nominal rate.
        let slow = CanFrame::fd_auto(0x100, &[0; 64], false).unwrap();
        assert_eq!(frame_time_fd_ns(&slow, 1_000_000, 5_000_000), 713_000);
        // Extended id (0x8001, a moteus command), 16 bytes: 36 + 8 + 12 = 56; data 5 + 128 =
        // 133, + 34, + 4 + 17 + 6 + 1 = 195: 56 µs + 39 µs.
        let e = CanFrame::fd_auto(0x8001, &[0; 16], true).unwrap();
        assert_eq!(fd_frame_bits(&e), (56, 195));
        assert_eq!(frame_time_fd_ns(&e, 1_000_000, 5_000_000), 56_000 + 39_000);
        // A classic frame: the classic time whatever the data rate.
        let c = CanFrame::standard(0x00E, &[0; 8]).unwrap();
        assert_eq!(frame_time_fd_ns(&c, 1_000_000, 5_000_000), 135_000);
    }
}
