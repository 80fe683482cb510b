//! What travels between ping and pong: the rig's own samples in their own layout (they are
//! `bytemuck::Pod`), and byte messages with a [`Header`] in front. Decoding checks the length and
//! the magic number; any other bit pattern is a valid sample, so bad data is an error, never a
//! panic.

use twip_shared_types::payload::{StateSample, TorqueSample};

/// A message that cannot be what the protocol says.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub(super) enum WireError {
    /// Not the expected length.
    #[error("a message of {got} bytes where {want} were expected")]
    Length {
        /// Bytes received.
        got: usize,
        /// Bytes expected.
        want: usize,
    },
    /// Shorter than a [`Header`].
    #[error("a message of {got} bytes is shorter than the {HEADER_LEN}-byte header")]
    Short {
        /// Bytes received.
        got: usize,
    },
    /// Not a message of this benchmark.
    #[error("bad magic number {0:#010x}")]
    Magic(u32),
}

/// The first word of every byte message: "TBTW" in little-endian bytes.
const MAGIC: u32 = 0x5754_4254;
/// [`Header::flags`] bit: the session is over.
const FLAG_STOP: u32 = 1;
/// The length of a [`Header`], bytes.
pub(super) const HEADER_LEN: usize = std::mem::size_of::<Header>();
/// [`StateSample::flags`] bit of this benchmark: the session is over.
pub(super) const STATE_STOP: u32 = 1 << 31;

/// The length of a [`StateSample`] on the wire: its in-memory size.
pub(super) const STATE_LEN: usize = std::mem::size_of::<StateSample>();
/// The length of a [`TorqueSample`] on the wire: its in-memory size.
pub(super) const TORQUE_LEN: usize = std::mem::size_of::<TorqueSample>();

/// The front of every byte message; ping fills the first four fields, pong the last two.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct Header {
    /// [`MAGIC`].
    magic: u32,
    /// `FLAG_*` bits.
    flags: u32,
    /// Exchange number, from 0.
    pub(super) seq: u64,
    /// When ping sent it (CLOCK_MONOTONIC, ns).
    pub(super) ping_sent_ns: u64,
    /// When pong received it.
    pub(super) pong_recv_ns: u64,
    /// When pong sent the echo.
    pub(super) pong_sent_ns: u64,
}

impl Header {
    /// Ping's header of exchange `seq`, sent at `ping_sent_ns`.
    pub(super) fn ping(seq: u64, ping_sent_ns: u64) -> Self {
        Self {
            magic: MAGIC,
            flags: 0,
            seq,
            ping_sent_ns,
            pong_recv_ns: 0,
            pong_sent_ns: 0,
        }
    }

    /// The header of the message that ends a session.
    pub(super) fn stop() -> Self {
        Self {
            flags: FLAG_STOP,
            ..Self::ping(u64::MAX, 0)
        }
    }

    /// Pong's echo of it: pong's receive and send stamps filled in.
    pub(super) fn echo(&self, pong_recv_ns: u64, pong_sent_ns: u64) -> Self {
        Self {
            pong_recv_ns,
            pong_sent_ns,
            ..*self
        }
    }

    /// True for the message that ends a session.
    pub(super) fn is_stop(&self) -> bool {
        self.flags & FLAG_STOP != 0
    }

    /// Writes it into the first [`HEADER_LEN`] bytes of `message`.
    pub(super) fn write_to(&self, message: &mut [u8]) -> Result<(), WireError> {
        let got = message.len();
        let front = message.get_mut(..HEADER_LEN).ok_or(WireError::Short { got })?;
        front.copy_from_slice(bytemuck::bytes_of(self));
        Ok(())
    }

    /// Reads the header at the front of `message`.
    pub(super) fn read_from(message: &[u8]) -> Result<Self, WireError> {
        let front = message
            .get(..HEADER_LEN)
            .ok_or(WireError::Short { got: message.len() })?;
        let header: Header = bytemuck::pod_read_unaligned(front);
        if header.magic != MAGIC {
            return Err(WireError::Magic(header.magic));
        }
        Ok(header)
    }
}

/// A sample read from exactly its own size of bytes.
pub(super) fn decode<T: bytemuck::Pod>(bytes: &[u8]) -> Result<T, WireError> {
    let want = std::mem::size_of::<T>();
    if bytes.len() != want {
        return Err(WireError::Length { got: bytes.len(), want });
    }
    Ok(bytemuck::pod_read_unaligned(bytes))
}

/// The state sample ping sends as exchange `seq` at `now_ns`.
pub(super) fn ping_state(seq: u64, now_ns: u64, stop: bool) -> StateSample {
    // A plausible state that changes with every sample, as the plant's does.
    let phase = (seq % 1000) as f64 * 1e-3;
    StateSample {
        seq,
        sampled_ns: now_ns,
        sent_ns: now_ns,
        motion_start_ns: 0,
        state: [0.05 * phase, -0.1 * phase, 0.2, 0.01],
        applied_torque_nm: 0.0,
        acting_issued_ns: 0,
        acting_since_ns: 0,
        flags: if stop { STATE_STOP } else { 0 },
        reserved: 0,
    }
}

/// Pong's answer to `state`: a torque computed from it, stamped with pong's receive and send times.
pub(super) fn pong_torque(state: &StateSample, recv_ns: u64, sent_ns: u64) -> TorqueSample {
    let [phi, phi_dot, x, x_dot] = state.state;
    let torque = -(12.0 * phi + 1.5 * phi_dot + 0.3 * x + 0.6 * x_dot);
    TorqueSample {
        seq: state.seq,
        issued_ns: recv_ns,
        acts_at_ns: recv_ns,
        sent_ns,
        state_seq: state.seq,
        state_sampled_ns: state.sent_ns,
        torque_nm: torque,
        u0_nm: torque,
        u1_nm: 0.0,
        s: 0.0,
        status: 0,
        reserved: 0,
    }
}

/// The three stamps of one exchange, all CLOCK_MONOTONIC ns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Times {
    /// Ping sent the message.
    pub(super) ping_sent_ns: u64,
    /// Pong received it (its stamp, carried back in the echo).
    pub(super) pong_recv_ns: u64,
    /// Ping received the echo.
    pub(super) ping_recv_ns: u64,
}

impl Times {
    /// The stamps of exchange `seq`, sent at `ping_sent_ns`, if `echo` answers it.
    pub(super) fn of_echo(seq: u64, ping_sent_ns: u64, echo: &Header, ping_recv_ns: u64) -> Option<Self> {
        (echo.seq == seq && echo.ping_sent_ns == ping_sent_ns).then_some(Self {
            ping_sent_ns,
            pong_recv_ns: echo.pong_recv_ns,
            ping_recv_ns,
        })
    }

    /// The stamps of exchange `seq`, sent at `ping_sent_ns`, if `torque` answers it.
    pub(super) fn of_torque(seq: u64, ping_sent_ns: u64, torque: &TorqueSample, ping_recv_ns: u64) -> Option<Self> {
        (torque.state_seq == seq && torque.state_sampled_ns == ping_sent_ns).then_some(Self {
            ping_sent_ns,
            pong_recv_ns: torque.issued_ns,
            ping_recv_ns,
        })
    }

    /// (one-way, round-trip), or an error when the stamps are out of order (bad peer data: the
    /// clock is shared).
    pub(super) fn latencies(self) -> anyhow::Result<(u64, u64)> {
        if self.ping_sent_ns <= self.pong_recv_ns && self.pong_recv_ns <= self.ping_recv_ns {
            Ok((
                self.pong_recv_ns - self.ping_sent_ns,
                self.ping_recv_ns - self.ping_sent_ns,
            ))
        } else {
            anyhow::bail!(
                "stamps out of order: sent {} ns, echoed {} ns, back {} ns",
                self.ping_sent_ns,
                self.pong_recv_ns,
                self.ping_recv_ns
            )
        }
    }
}

/// A byte message of `len` bytes: a pattern after room for the header.
pub(super) fn filler(len: usize) -> Vec<u8> {
    (0..len).map(|i| (i % 251) as u8).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn headers_round_trip_at_the_front_of_a_message() {
        let mut message = filler(64);
        let header = Header::ping(7, 1_000_000_123).echo(1_000_004_000, u64::MAX - 1);
        header.write_to(&mut message).unwrap();
        assert_eq!(Header::read_from(&message).unwrap(), header);
        // Only the header was written: the filler after it is intact.
        assert_eq!(HEADER_LEN, 40);
        assert_eq!(&message[HEADER_LEN..], &filler(64)[HEADER_LEN..]);
        // Little-endian words in field order: magic, flags, seq, ...
        assert_eq!(&message[..4], b"TBTW");
        assert_eq!(u64::from_le_bytes(message[8..16].try_into().unwrap()), 7);
        assert_eq!(u64::from_le_bytes(message[16..24].try_into().unwrap()), 1_000_000_123);
        assert!(!Header::read_from(&message).unwrap().is_stop());

        Header::stop().write_to(&mut message).unwrap();
        assert!(Header::read_from(&message).unwrap().is_stop());
        assert_eq!(u32::from_le_bytes(message[4..8].try_into().unwrap()), FLAG_STOP);
    }

    #[test]
    fn bad_messages_are_errors_not_panics() {
        assert_eq!(Header::read_from(&[0; 39]), Err(WireError::Short { got: 39 }));
        assert_eq!(Header::read_from(&[]), Err(WireError::Short { got: 0 }));
        assert_eq!(Header::read_from(&[0; 64]), Err(WireError::Magic(0)));
        assert_eq!(
            Header::ping(0, 0).write_to(&mut [0; 16]),
            Err(WireError::Short { got: 16 })
        );
        assert_eq!(
            decode::<StateSample>(&[0; STATE_LEN - 1]),
            Err(WireError::Length { got: 95, want: 96 })
        );
        assert_eq!(
            decode::<StateSample>(&[0; STATE_LEN + 8]),
            Err(WireError::Length { got: 104, want: 96 })
        );
        assert_eq!(
            decode::<TorqueSample>(&[0; STATE_LEN]),
            Err(WireError::Length { got: 96, want: 88 })
        );
        // Garbage of the right length decodes to some sample: no panic, and NaN is not special.
        assert!(decode::<StateSample>(&[0xff; STATE_LEN]).unwrap().state[0].is_nan());
    }

    /// The samples' bytes are their `#[repr(C)]` layout: fields in declaration order, no
    /// padding, little-endian on this machine (offsets written out by hand from payload.rs).
    #[test]
    fn the_rig_samples_travel_in_their_own_layout() {
        assert_eq!((STATE_LEN, TORQUE_LEN), (96, 88));
        let state = StateSample {
            seq: 42,
            sampled_ns: 11,
            sent_ns: 12,
            motion_start_ns: 13,
            state: [0.1, -0.2, 3.5e-9, -1e300],
            applied_torque_nm: -0.75,
            acting_issued_ns: 14,
            acting_since_ns: 15,
            flags: STATE_STOP | 4,
            reserved: 9,
        };
        let bytes = bytemuck::bytes_of(&state);
        assert_eq!(decode::<StateSample>(bytes).unwrap(), state);
        assert_eq!(u64::from_le_bytes(bytes[0..8].try_into().unwrap()), 42);
        assert_eq!(f64::from_le_bytes(bytes[32..40].try_into().unwrap()), 0.1);
        assert_eq!(f64::from_le_bytes(bytes[64..72].try_into().unwrap()), -0.75);
        assert_eq!(u64::from_le_bytes(bytes[72..80].try_into().unwrap()), 14);
        assert_eq!(u64::from_le_bytes(bytes[80..88].try_into().unwrap()), 15);
        assert_eq!(u32::from_le_bytes(bytes[88..92].try_into().unwrap()), STATE_STOP | 4);
        assert_eq!(u32::from_le_bytes(bytes[92..96].try_into().unwrap()), 9);

        let torque = pong_torque(&state, 100, 101);
        let bytes = bytemuck::bytes_of(&torque);
        assert_eq!(decode::<TorqueSample>(bytes).unwrap(), torque);
        assert_eq!(u64::from_le_bytes(bytes[8..16].try_into().unwrap()), 100, "issued_ns");
        assert_eq!(u64::from_le_bytes(bytes[32..40].try_into().unwrap()), 42, "state_seq");
        assert_eq!(u32::from_le_bytes(bytes[80..84].try_into().unwrap()), 0, "status");
    }

    #[test]
    fn pong_answers_a_state_with_its_own_stamps() {
        let state = ping_state(5, 1_000, false);
        assert_eq!((state.seq, state.sent_ns, state.flags & STATE_STOP), (5, 1_000, 0));
        assert_ne!(ping_state(5, 1_000, true).flags & STATE_STOP, 0);
        let torque = pong_torque(&state, 1_700, 1_750);
        assert_eq!(torque.state_seq, 5);
        assert_eq!(torque.state_sampled_ns, 1_000, "ping's send stamp comes back");
        assert_eq!((torque.issued_ns, torque.sent_ns), (1_700, 1_750));
        assert!(torque.torque_nm.is_finite());
        // The answer depends on the state.
        assert_ne!(
            pong_torque(&ping_state(500, 0, false), 0, 0).torque_nm,
            pong_torque(&ping_state(5, 0, false), 0, 0).torque_nm
        );
    }

    #[test]
    fn one_way_and_round_trip_come_from_the_stamps() {
        let times = Times {
            ping_sent_ns: 1_000,
            pong_recv_ns: 1_800,
            ping_recv_ns: 2_500,
        };
        assert_eq!(times.latencies().unwrap(), (800, 1_500));
        let same = Times {
            ping_sent_ns: 5,
            pong_recv_ns: 5,
            ping_recv_ns: 5,
        };
        assert_eq!(same.latencies().unwrap(), (0, 0));
        for (sent, echoed, back) in [(2_000, 1_000, 3_000), (1_000, 3_000, 2_000), (0, u64::MAX, 5)] {
            let t = Times {
                ping_sent_ns: sent,
                pong_recv_ns: echoed,
                ping_recv_ns: back,
            };
            assert!(t.latencies().is_err(), "{t:?}");
        }
    }
}
