//! Bus load: the share of the bus's bit time the configured cyclic messages take, from their
//! rates and their worst-case lengths ([`frame_bits`]), computed once at start. A CAN bus near
//! saturation delays the low-priority frames without bound (arbitration by id), so a
//! configuration above [`MAX_SAFE_LOAD`] is refused.

use super::{CanFrame, ExtendedId, Frame, StandardId, frame_bits};

/// The highest load accepted: 70 % (a common design rule for CAN; it leaves room for the
/// retransmissions of error frames and for the jitter of the cyclic senders).
pub const MAX_SAFE_LOAD: f64 = 0.70;

/// One cyclic message on the bus.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CyclicMessage {
    /// What it is (for the report): "Set_Input_Torque node 0".
    pub name: &'static str,
    /// Frames per second.
    pub per_s: f64,
    /// Its data length, bytes (0..=8).
    pub data_bytes: usize,
    /// 29-bit identifier.
    pub extended: bool,
}

impl CyclicMessage {
    /// Bits per second this message takes (worst-case stuffing).
    pub fn bits_per_s(&self) -> f64 {
        let data = [0u8; 8];
        let data = &data[..self.data_bytes.min(8)];
        let frame = if self.extended {
            CanFrame::new(ExtendedId::MAX, data)
        } else {
            CanFrame::new(StandardId::MAX, data)
        };
        self.per_s * frame.map_or(0.0, |f| f64::from(frame_bits(&f)))
    }
}

/// The load of `messages` on a bus at `bit_rate` bit/s, 0..(1 and beyond).
pub fn bus_load(bit_rate: u32, messages: &[CyclicMessage]) -> f64 {
    messages.iter().map(CyclicMessage::bits_per_s).sum::<f64>() / f64::from(bit_rate.max(1))
}

/// The bus's own floor for one control period: the wire time of the frames a period needs,
/// sent back to back, ns.
pub fn frames_floor_ns(bit_rate: u32, frames: &[CanFrame]) -> u64 {
    frames.iter().map(|f| super::frame_time_ns(f, bit_rate)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_odrives_at_1_khz_load_a_1_mbit_bus_to_about_half() {
        // Per axis: Set_Input_Torque (4 bytes, 87 + … bits) and encoder estimates (8 bytes, 135
        // bits) every ms, heartbeat (8 bytes) every 100 ms. By hand from ISO 11898 frame layout
        // with worst-case stuffing: 4 bytes = 34 + 32 = 66 stuffable bits, 16 stuff bits, 13
        // fixed: 95 bits; 8 bytes: 135 bits. Two axes: 2 × (95 + 135) × 1000 + 2 × 135 × 10
        // = 462 700 bit/s.
        let torque = CanFrame::standard(0x00E, &[0; 4]).unwrap();
        let estimates = CanFrame::standard(0x009, &[0; 8]).unwrap();
        let heartbeat = CanFrame::standard(0x001, &[0; 8]).unwrap();
        let mut m = Vec::new();
        for _ in 0..2 {
            m.push(CyclicMessage {
                name: "torque",
                per_s: 1000.0,
                frame: torque,
            });
            m.push(CyclicMessage {
                name: "estimates",
                per_s: 1000.0,
                frame: estimates,
            });
            m.push(CyclicMessage {
                name: "heartbeat",
                per_s: 10.0,
                frame: heartbeat,
            });
        }
        let load = bus_load(1_000_000, &m);
        assert!((load - 0.4627).abs() < 1e-9, "{load}");
        // The note's "about 50 %" at 1 Mbit/s; at 500 kbit/s, 93 %: refused.
        assert!(bus_load(500_000, &m) > MAX_SAFE_LOAD);
        assert_eq!(frames_floor_ns(1_000_000, &[torque, estimates]), 95_000 + 135_000);
    }
}
