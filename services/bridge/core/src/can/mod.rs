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

pub mod mit;
pub mod odrive;
pub mod probe;

/// One classic CAN frame (up to 8 data bytes), data or remote.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CanFrame {
    id: Id,
    remote: bool,
    dlc: u8,
    data: [u8; 8],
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
        let mut bytes = [0u8; 8];
        bytes[..data.len()].copy_from_slice(data);
        Some(Self {
            id: id.into(),
            remote: false,
            dlc: data.len() as u8,
            data: bytes,
        })
    }

    fn new_remote(id: impl Into<Id>, dlc: usize) -> Option<Self> {
        (dlc <= 8).then(|| Self {
            id: id.into(),
            remote: true,
            dlc: dlc as u8,
            data: [0; 8],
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
/// the 34 + 8·n bits from SOF to the CRC, one stuff bit per 4 in the worst case).
pub fn frame_bits(frame: &CanFrame) -> u32 {
    let payload_bits = 8 * frame.data().len() as u32;
    // SOF..CRC (stuffable) for standard: 1 + 11 + 1 RTR + 1 IDE + 1 r0 + 4 DLC + data + 15 CRC.
    // Extended adds SRR, IDE and 18 identifier bits, and r1.
    let stuffable = if frame.is_extended() { 54 } else { 34 } + payload_bits;
    let stuff = (stuffable - 1) / 4;
    // CRC delimiter, ACK slot and delimiter, 7-bit EOF, 3-bit intermission.
    stuffable + stuff + 1 + 2 + 7 + 3
}

/// Time `frame` occupies the bus at `bit_rate` bit/s, ns.
pub fn frame_time_ns(frame: &CanFrame, bit_rate: u32) -> TimeNs {
    u64::from(frame_bits(frame)) * 1_000_000_000 / u64::from(bit_rate.max(1))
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
    }
}
