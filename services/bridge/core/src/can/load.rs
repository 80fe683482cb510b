//! Bus load: the share of the bus's bit time the configured traffic takes, computed once at
//! start from the bit rate and each protocol's own message rates and worst-case frame lengths
//! ([`frame_bits`]; the drivers' `bus_load_bits_per_s`). A CAN bus near saturation delays the
//! low-priority frames without bound (arbitration by id), so a configuration above
//! [`MAX_SAFE_LOAD`] is refused.

use super::{CanFrame, frame_time_fd_ns, frame_time_ns};

/// The highest load accepted: 70 % (a common design rule for CAN; it leaves room for the
/// retransmissions after error frames and for the jitter of the cyclic senders).
pub const MAX_SAFE_LOAD: f64 = 0.70;

/// The load of `bits_per_s` on a bus at `bit_rate` bit/s, 0..(1 and beyond).
pub fn bus_load(bits_per_s: f64, bit_rate: u32) -> f64 {
    bits_per_s / f64::from(bit_rate.max(1))
}

/// The bus's own floor for one control period: the wire time of the frames a period needs,
/// sent back to back, ns.
pub fn frames_floor_ns(bit_rate: u32, frames: &[CanFrame]) -> u64 {
    frames.iter().map(|f| frame_time_ns(f, bit_rate)).sum()
}

/// The share of the bus's time a CAN-FD traffic takes, 0..(1 and beyond): each (frames per
/// second, frame) at its wire time, the arbitration phase at `nominal` bit/s and a switching
/// frame's data phase at `data_rate` ([`frame_time_fd_ns`]). A bit count cannot say it: the two
/// phases' bits cost different times. Classic frames count at `nominal`.
pub fn bus_time_share(traffic: &[(f64, CanFrame)], nominal: u32, data_rate: u32) -> f64 {
    traffic
        .iter()
        .map(|(per_s, f)| per_s * frame_time_fd_ns(f, nominal, data_rate) as f64 * 1e-9)
        .sum()
}

/// [`frames_floor_ns`] on a CAN-FD bus: the data phases at `data_rate`.
pub fn fd_frames_floor_ns(nominal: u32, data_rate: u32, frames: &[CanFrame]) -> u64 {
    frames.iter().map(|f| frame_time_fd_ns(f, nominal, data_rate)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::frame_bits;

    #[test]
    fn two_odrives_at_1_khz_load_a_1_mbit_bus_to_about_half() {
        // By hand from the ISO 11898-1 layout with worst-case stuffing: 4 data bytes = 34 + 32
        // stuffable bits, 16 stuff bits, 13 fixed: 95 bits; 8 bytes: 135 bits. Per axis a
        // Set_Input_Torque and an encoder estimate every ms, a heartbeat every 100 ms; two
        // axes: 2 × (95 + 135) × 1000 + 2 × 135 × 10 = 462 700 bit/s. The note's "about 50 %"
        // at 1 Mbit/s; 93 % at 500 kbit/s: refused.
        let torque = CanFrame::standard(0x00E, &[0; 4]).unwrap();
        let estimates = CanFrame::standard(0x009, &[0; 8]).unwrap();
        let heartbeat = CanFrame::standard(0x001, &[0; 8]).unwrap();
        let bits = 2.0
            * (1000.0 * f64::from(frame_bits(&torque) + frame_bits(&estimates))
                + 10.0 * f64::from(frame_bits(&heartbeat)));
        assert_eq!(bits, 462_700.0);
        assert!((bus_load(bits, 1_000_000) - 0.4627).abs() < 1e-12);
        assert!(bus_load(bits, 500_000) > MAX_SAFE_LOAD);
        assert_eq!(frames_floor_ns(1_000_000, &[torque, estimates]), 95_000 + 135_000);
        // The same traffic as a time share: the same load.
        let t = [(2000.0, torque), (2000.0, estimates), (20.0, heartbeat)];
        assert!((bus_time_share(&t, 1_000_000, 5_000_000) - 0.4627).abs() < 1e-12);
    }

    #[test]
    fn can_fd_traffic_counts_each_phase_at_its_rate() {
        // By hand (ISO 11898-1:2015, worst-case stuffing; see `fd_frame_bits`): a 64-byte
        // standard frame with BRS is 33 bits at the nominal rate and 680 at the data rate. At
        // 1 Mbit/s / 5 Mbit/s: 33 + 136 = 169 µs; four per ms take 67.6 % of the bus (accepted),
        // five 84.5 % (refused). Without BRS, one takes 713 µs: 71.3 % at 1 kHz, refused.
        let f = CanFrame::fd_auto(0x100, &[0; 64], true).unwrap();
        let slow = CanFrame::fd_auto(0x100, &[0; 64], false).unwrap();
        let four = bus_time_share(&[(4000.0, f)], 1_000_000, 5_000_000);
        assert!((four - 0.676).abs() < 1e-12 && four <= MAX_SAFE_LOAD);
        assert!(bus_time_share(&[(5000.0, f)], 1_000_000, 5_000_000) > MAX_SAFE_LOAD);
        assert!((bus_time_share(&[(1000.0, slow)], 1_000_000, 5_000_000) - 0.713).abs() < 1e-12);
        assert_eq!(fd_frames_floor_ns(1_000_000, 5_000_000, &[f, slow]), 169_000 + 713_000);
    }
}
