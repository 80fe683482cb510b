//! A byte-stream decoder: splits the input at 0x00 delimiters, decodes each frame, counts the bad
//! ones and resynchronizes at the next delimiter. No allocation: one fixed buffer.

use crate::message::{FrameError, MAX_WIRE_FRAME, Message, decode_frame};

/// What the decoder has seen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StreamCounters {
    /// Frames decoded and delivered.
    pub frames: u64,
    /// Bad frames: COBS, length, CRC or short body (never delivered).
    pub bad_frames: u64,
    /// Of those, CRC mismatches.
    pub crc_errors: u64,
    /// Frames longer than the largest frame before a delimiter.
    pub overlong: u64,
    /// Well-formed frames of an unknown type (ignored, not bad).
    pub unknown_type: u64,
    /// Frames missing by the sender's `seq` counter.
    pub seq_gaps: u64,
    /// Bytes received.
    pub bytes: u64,
}

/// One decoded item.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Decoded {
    /// A good frame.
    Frame(Message),
    /// A bad frame (already counted).
    Bad(FrameError),
}

/// Incremental frame decoder.
#[derive(Clone, Debug)]
pub struct FrameDecoder {
    buf: [u8; MAX_WIRE_FRAME],
    len: usize,
    overflowed: bool,
    last_seq: Option<u8>,
    counters: StreamCounters,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameDecoder {
    /// An empty decoder.
    pub fn new() -> Self {
        Self {
            buf: [0; MAX_WIRE_FRAME],
            len: 0,
            overflowed: false,
            last_seq: None,
            counters: StreamCounters::default(),
        }
    }

    /// The counters so far.
    pub fn counters(&self) -> StreamCounters {
        self.counters
    }

    /// Feeds `bytes`; calls `each` for every frame completed, good or bad, in order.
    pub fn push(&mut self, bytes: &[u8], mut each: impl FnMut(Decoded)) {
        self.counters.bytes += bytes.len() as u64;
        for &b in bytes {
            if b != 0 {
                if self.len < self.buf.len() {
                    self.buf[self.len] = b;
                    self.len += 1;
                } else {
                    self.overflowed = true;
                }
                continue;
            }
            // A delimiter: the frame so far is complete.
            let (len, overflowed) = (self.len, self.overflowed);
            self.len = 0;
            self.overflowed = false;
            if overflowed {
                self.counters.overlong += 1;
                self.counters.bad_frames += 1;
                each(Decoded::Bad(FrameError::Length(MAX_WIRE_FRAME + 1)));
                continue;
            }
            if len == 0 {
                continue; // an empty frame flushes, it is not an error
            }
            match decode_frame(&self.buf[..len]) {
                Ok((seq, message)) => {
                    if let Some(last) = self.last_seq {
                        self.counters.seq_gaps += u64::from(seq.wrapping_sub(last).wrapping_sub(1));
                    }
                    self.last_seq = Some(seq);
                    self.counters.frames += 1;
                    each(Decoded::Frame(message));
                }
                Err(FrameError::UnknownType(_)) => self.counters.unknown_type += 1,
                Err(e) => {
                    if matches!(e, FrameError::Crc { .. }) {
                        self.counters.crc_errors += 1;
                    }
                    self.counters.bad_frames += 1;
                    each(Decoded::Bad(e));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::encode_frame;

    fn wire(seq: u8, m: &Message) -> Vec<u8> {
        let mut out = [0u8; MAX_WIRE_FRAME];
        let n = encode_frame(seq, m, &mut out);
        out[..n].to_vec()
    }

    fn collect(d: &mut FrameDecoder, bytes: &[u8]) -> Vec<Message> {
        let mut got = Vec::new();
        d.push(bytes, |x| {
            if let Decoded::Frame(m) = x {
                got.push(m);
            }
        });
        got
    }

    #[test]
    fn frames_split_across_reads_and_noise_resyncs() {
        let a = Message::Heartbeat { uptime_ms: 1 };
        let b = Message::Torque { torque_nm: [1.0, 2.0] };
        let mut stream = vec![0x13, 0x37, 0x99, 0x00]; // garbage up to a delimiter: one bad frame
        stream.extend(wire(0, &a));
        stream.extend(wire(1, &b));
        let mut d = FrameDecoder::new();
        let mut got = Vec::new();
        for chunk in stream.chunks(3) {
            got.extend(collect(&mut d, chunk));
        }
        assert_eq!(got, vec![a, b]);
        let c = d.counters();
        assert_eq!((c.frames, c.bad_frames, c.seq_gaps), (2, 1, 0));
    }

    #[test]
    fn a_corrupted_byte_is_counted_and_the_next_frame_decodes() {
        let a = Message::Heartbeat { uptime_ms: 1 };
        let b = Message::Heartbeat { uptime_ms: 2 };
        let mut first = wire(0, &a);
        first[3] ^= 0x10;
        let mut stream = first;
        stream.extend(wire(2, &b));
        let mut d = FrameDecoder::new();
        assert_eq!(collect(&mut d, &stream), vec![b]);
        assert_eq!(d.counters().bad_frames, 1);
        assert_eq!(d.counters().crc_errors, 1);
    }

    #[test]
    fn overlong_input_is_one_bad_frame_and_sequence_gaps_count() {
        let mut stream = vec![0x55; 500];
        stream.push(0);
        stream.extend(wire(10, &Message::Heartbeat { uptime_ms: 1 }));
        stream.extend(wire(13, &Message::Heartbeat { uptime_ms: 2 }));
        let mut d = FrameDecoder::new();
        assert_eq!(collect(&mut d, &stream).len(), 2);
        let c = d.counters();
        assert_eq!((c.overlong, c.bad_frames, c.seq_gaps), (1, 1, 2));
    }

    #[test]
    fn random_bytes_never_panic_and_rarely_pass() {
        let mut x: u64 = 99;
        let mut d = FrameDecoder::new();
        let mut accepted = 0;
        for _ in 0..200_000 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let b = (x >> 40) as u8;
            // Delimiters about every 20 bytes.
            let b = if b < 12 { 0 } else { b };
            d.push(&[b], |r| {
                if matches!(r, Decoded::Frame(_)) {
                    accepted += 1;
                }
            });
        }
        assert!(accepted <= 2, "{accepted}");
        assert!(d.counters().bad_frames > 5000);
    }
}
