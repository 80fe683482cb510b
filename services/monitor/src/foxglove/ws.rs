//! The WebSocket framing of RFC 6455 §5, server side, as a pure codec: a [`Decoder`] of the
//! client's bytes into messages with every limit checked before a byte is kept, and [`encode`]
//! of the server's unfragmented, unmasked frames.
//!
//! The decoder enforces what §5 requires of a client (masked frames, no RSV bits without an
//! extension, known opcodes, control frames final and at most 125 bytes, continuation only inside
//! a fragmented message, text in UTF-8 (§8.1), a close code of two bytes) and what this server
//! allows: a message (all its fragments) of at most `max_message` bytes, refused from the frame
//! header that announces more, so a client can make the server hold at most one message's bytes
//! plus one read. A violation names the close code of §7.4.1 to answer with.

/// Bytes of the longest frame header: 2, 8 of extended length, 4 of mask.
pub const MAX_HEADER: usize = 14;

/// Frame opcodes (§5.2).
mod op {
    pub const CONTINUATION: u8 = 0x0;
    pub const TEXT: u8 = 0x1;
    pub const BINARY: u8 = 0x2;
    pub const CLOSE: u8 = 0x8;
    pub const PING: u8 = 0x9;
    pub const PONG: u8 = 0xA;
}

/// One complete message or control frame from the client.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Incoming {
    /// A text message (valid UTF-8).
    Text(String),
    /// A binary message.
    Binary(Vec<u8>),
    /// A ping; the answer is a pong with the same payload (§5.5.3).
    Ping(Vec<u8>),
    /// A pong (ignored).
    Pong,
    /// A close frame with its status code, if it gave one.
    Close(Option<u16>),
}

/// A frame the client may not send: the connection is closed with `code` (§7.4.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Violation {
    /// 1002 protocol error, 1007 invalid UTF-8, 1009 message too big.
    pub code: u16,
    /// What was wrong, for the close frame and the log.
    pub reason: &'static str,
}

const fn violation(code: u16, reason: &'static str) -> Violation {
    Violation { code, reason }
}

/// The client's bytes, decoded frame by frame into messages.
#[derive(Debug)]
pub struct Decoder {
    /// Raw bytes received and not yet decoded: `raw[start..]`.
    raw: Vec<u8>,
    start: usize,
    /// The fragments so far of an unfinished text (`true`) or binary message.
    partial: Option<(bool, Vec<u8>)>,
    max_message: usize,
    /// Set once a violation or a close frame was decoded: nothing more is decoded.
    done: bool,
}

impl Decoder {
    /// A decoder that refuses messages longer than `max_message` bytes.
    pub fn new(max_message: usize) -> Self {
        Self {
            raw: Vec::new(),
            start: 0,
            partial: None,
            max_message,
            done: false,
        }
    }

    /// The most raw bytes it holds at once: one largest frame.
    pub fn raw_capacity(&self) -> usize {
        MAX_HEADER + self.max_message
    }

    /// How many more bytes [`push`](Self::push) takes now.
    pub fn space(&self) -> usize {
        self.raw_capacity().saturating_sub(self.raw.len() - self.start)
    }

    /// Appends received bytes; beyond [`space`](Self::space) they are not taken (the caller reads
    /// no more than that). Returns how many were taken.
    pub fn push(&mut self, bytes: &[u8]) -> usize {
        if self.start > 0 {
            self.raw.drain(..self.start);
            self.start = 0;
        }
        let n = bytes.len().min(self.space());
        self.raw.extend_from_slice(&bytes[..n]);
        n
    }

    /// Bytes held: undecoded input and the fragments of an unfinished message.
    pub fn buffered(&self) -> usize {
        self.raw.len() - self.start + self.partial.as_ref().map_or(0, |(_, p)| p.len())
    }

    /// True while a frame or a fragmented message has begun and not ended.
    pub fn in_progress(&self) -> bool {
        self.raw.len() > self.start || self.partial.is_some()
    }

    /// The next complete message or control frame, `None` until its bytes are all in.
    pub fn next(&mut self) -> Result<Option<Incoming>, Violation> {
        if self.done {
            return Ok(None);
        }
        let result = self.decode();
        if matches!(result, Err(_) | Ok(Some(Incoming::Close(_)))) {
            self.done = true;
        }
        result
    }

    fn decode(&mut self) -> Result<Option<Incoming>, Violation> {
        loop {
            let bytes = &self.raw[self.start..];
            let held = self.partial.as_ref().map_or(0, |(_, p)| p.len());
            let room = self.max_message.saturating_sub(held) as u64;
            let Some(header) = parse_header(bytes, room)? else {
                return Ok(None);
            };
            // The length is within max_message here (or ≤ 125 for a control frame).
            let len = header.len as usize;
            if bytes.len() < header.size + len {
                return Ok(None);
            }
            let mut payload = bytes[header.size..header.size + len].to_vec();
            for (i, b) in payload.iter_mut().enumerate() {
                *b ^= header.mask[i % 4];
            }
            self.start += header.size + len;
            if self.start == self.raw.len() {
                self.raw.clear();
                self.start = 0;
            }
            match header.opcode {
                op::PING => return Ok(Some(Incoming::Ping(payload))),
                op::PONG => return Ok(Some(Incoming::Pong)),
                op::CLOSE => return close(&payload).map(Some),
                op::TEXT | op::BINARY => {
                    if self.partial.is_some() {
                        return Err(violation(1002, "a new message inside a fragmented one"));
                    }
                    let text = header.opcode == op::TEXT;
                    if header.fin {
                        return message(text, payload).map(Some);
                    }
                    self.partial = Some((text, payload));
                }
                _ => {
                    // CONTINUATION (parse_header refused every other opcode).
                    let Some((text, mut so_far)) = self.partial.take() else {
                        return Err(violation(1002, "a continuation frame outside a fragmented message"));
                    };
                    so_far.extend_from_slice(&payload);
                    if header.fin {
                        return message(text, so_far).map(Some);
                    }
                    self.partial = Some((text, so_far));
                }
            }
        }
    }
}

fn message(text: bool, payload: Vec<u8>) -> Result<Incoming, Violation> {
    if text {
        String::from_utf8(payload)
            .map(Incoming::Text)
            .map_err(|_| violation(1007, "a text message that is not UTF-8"))
    } else {
        Ok(Incoming::Binary(payload))
    }
}

fn close(payload: &[u8]) -> Result<Incoming, Violation> {
    match payload {
        [] => Ok(Incoming::Close(None)),
        [_] => Err(violation(1002, "a close frame with a one-byte code")),
        [a, b, reason @ ..] => {
            if std::str::from_utf8(reason).is_err() {
                return Err(violation(1007, "a close reason that is not UTF-8"));
            }
            Ok(Incoming::Close(Some(u16::from_be_bytes([*a, *b]))))
        }
    }
}

struct Header {
    fin: bool,
    opcode: u8,
    mask: [u8; 4],
    len: u64,
    /// Bytes of the header.
    size: usize,
}

/// The frame header at the start of `bytes` (§5.2), `None` until it is all in; a data frame
/// longer than `room` is refused as soon as its length is in.
fn parse_header(bytes: &[u8], room: u64) -> Result<Option<Header>, Violation> {
    let [b0, b1, ..] = *bytes else {
        return Ok(None);
    };
    let fin = b0 & 0x80 != 0;
    if b0 & 0x70 != 0 {
        return Err(violation(1002, "RSV bits set without an extension"));
    }
    let opcode = b0 & 0x0F;
    if !matches!(
        opcode,
        op::CONTINUATION | op::TEXT | op::BINARY | op::CLOSE | op::PING | op::PONG
    ) {
        return Err(violation(1002, "a reserved opcode"));
    }
    if b1 & 0x80 == 0 {
        return Err(violation(1002, "an unmasked client frame"));
    }
    let (len, at) = match b1 & 0x7F {
        126 => match bytes.get(2..4) {
            Some(&[a, b]) => (u64::from(u16::from_be_bytes([a, b])), 4),
            _ => return Ok(None),
        },
        127 => match bytes.get(2..10).and_then(|s| <[u8; 8]>::try_from(s).ok()) {
            Some(b) => (u64::from_be_bytes(b), 10),
            None => return Ok(None),
        },
        n => (u64::from(n), 2),
    };
    if opcode & 0x8 != 0 && (!fin || len > 125) {
        return Err(violation(1002, "a fragmented or long control frame"));
    }
    if opcode & 0x8 == 0 && len > room {
        return Err(violation(1009, "a message longer than the server takes"));
    }
    let Some(mask) = bytes.get(at..at + 4).and_then(|s| <[u8; 4]>::try_from(s).ok()) else {
        return Ok(None);
    };
    Ok(Some(Header {
        fin,
        opcode,
        mask,
        len,
        size: at + 4,
    }))
}

/// A server frame kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A text message.
    Text,
    /// A binary message.
    Binary,
    /// A close frame.
    Close,
    /// A pong.
    Pong,
}

/// Appends one final, unmasked server frame of `payload` to `out` (§5.2: a server never masks).
pub fn encode(kind: Kind, payload: &[u8], out: &mut Vec<u8>) {
    encode_header(kind, payload.len(), out);
    out.extend_from_slice(payload);
}

/// Appends the header of a final, unmasked server frame of a `len`-byte payload; the payload
/// follows.
pub fn encode_header(kind: Kind, len: usize, out: &mut Vec<u8>) {
    let opcode = match kind {
        Kind::Text => op::TEXT,
        Kind::Binary => op::BINARY,
        Kind::Close => op::CLOSE,
        Kind::Pong => op::PONG,
    };
    out.push(0x80 | opcode);
    match len {
        n @ 0..=125 => out.push(n as u8),
        n @ 126..=0xFFFF => {
            out.push(126);
            out.extend_from_slice(&(n as u16).to_be_bytes());
        }
        n => {
            out.push(127);
            out.extend_from_slice(&(n as u64).to_be_bytes());
        }
    }
}

/// The bytes [`encode`] writes for a payload of `len` bytes.
pub fn encoded_len(len: usize) -> usize {
    len + match len {
        0..=125 => 2,
        126..=0xFFFF => 4,
        _ => 10,
    }
}

/// A close frame with `code` and `reason` (cut to fit a control frame's 125 bytes).
pub fn close_frame(code: u16, reason: &str, out: &mut Vec<u8>) {
    let mut payload = code.to_be_bytes().to_vec();
    let mut end = reason.len().min(123);
    while !reason.is_char_boundary(end) {
        end -= 1;
    }
    payload.extend_from_slice(&reason.as_bytes()[..end]);
    encode(Kind::Close, &payload, out);
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A client frame masked with `mask`, by tungstenite's encoder (independent of ours).
    fn client_frame(fin: bool, opcode: u8, payload: &[u8], mask: [u8; 4]) -> Vec<u8> {
        use tungstenite::protocol::frame::{Frame, FrameHeader};
        let header = FrameHeader {
            is_final: fin,
            opcode: opcode.into(),
            ..FrameHeader::default()
        };
        let mut frame = Frame::from_payload(header, payload.to_vec());
        frame.header_mut().mask = Some(mask);
        let mut out = Vec::new();
        frame.format(&mut out).map(|()| out).unwrap_or_default()
    }

    fn decode_all(bytes: &[u8], max: usize) -> (Vec<Incoming>, Option<Violation>) {
        let mut d = Decoder::new(max);
        let mut out = Vec::new();
        let mut rest = bytes;
        loop {
            let n = d.push(rest);
            rest = &rest[n..];
            loop {
                match d.next() {
                    Ok(Some(m)) => out.push(m),
                    Ok(None) => break,
                    Err(v) => return (out, Some(v)),
                }
            }
            if rest.is_empty() || n == 0 {
                return (out, None);
            }
        }
    }

    #[test]
    fn the_rfc_examples_decode() {
        // §5.7: a single-frame masked text message "Hello".
        let hello = [0x81, 0x85, 0x37, 0xfa, 0x21, 0x3d, 0x7f, 0x9f, 0x4d, 0x51, 0x58];
        assert_eq!(decode_all(&hello, 64).0, [Incoming::Text("Hello".into())]);
        // §5.7: an unmasked frame from a client is refused.
        let unmasked = [0x81, 0x05, 0x48, 0x65, 0x6c, 0x6c, 0x6f];
        assert_eq!(decode_all(&unmasked, 64).1.map(|v| v.code), Some(1002));
        // §5.7: "Hel" + "lo" in two fragments, masked.
        let mut two = client_frame(false, 1, b"Hel", [1, 2, 3, 4]);
        two.extend(client_frame(true, 0, b"lo", [5, 6, 7, 8]));
        assert_eq!(decode_all(&two, 64).0, [Incoming::Text("Hello".into())]);
    }

    #[test]
    fn a_message_announced_too_long_is_refused_before_its_bytes() {
        let header = client_frame(false, 2, &[0; 40], [9; 4]);
        let mut d = Decoder::new(64);
        d.push(&header);
        assert_eq!(d.next(), Ok(None));
        // A continuation that would take the message past 64 bytes: refused from its header.
        let mut next = client_frame(true, 0, &[0; 30], [9; 4]);
        next.truncate(6);
        d.push(&next);
        assert_eq!(d.next().map_err(|v| v.code), Err(1009));
        let mut big = vec![0x82, 0x80 | 127];
        big.extend_from_slice(&(1u64 << 40).to_be_bytes());
        assert_eq!(decode_all(&big, 64).1.map(|v| v.code), Some(1009));
    }

    #[test]
    fn control_frames_interleave_with_fragments_and_must_be_short_and_final() {
        let mut bytes = client_frame(false, 1, b"a", [1; 4]);
        bytes.extend(client_frame(true, 9, b"p", [2; 4]));
        bytes.extend(client_frame(true, 0, b"b", [3; 4]));
        assert_eq!(
            decode_all(&bytes, 64).0,
            [Incoming::Ping(b"p".to_vec()), Incoming::Text("ab".into())]
        );
        assert_eq!(
            decode_all(&client_frame(false, 9, b"", [0; 4]), 64).1.map(|v| v.code),
            Some(1002)
        );
        assert_eq!(
            decode_all(&client_frame(true, 9, &[0; 126], [0; 4]), 1024)
                .1
                .map(|v| v.code),
            Some(1002)
        );
        assert_eq!(
            decode_all(&client_frame(true, 0, b"x", [0; 4]), 64).1.map(|v| v.code),
            Some(1002)
        );
        assert_eq!(
            decode_all(&client_frame(true, 1, &[0xff, 0xfe], [0; 4]), 64)
                .1
                .map(|v| v.code),
            Some(1007)
        );
        assert_eq!(
            decode_all(&client_frame(true, 3, b"", [0; 4]), 64).1.map(|v| v.code),
            Some(1002)
        );
    }

    #[test]
    fn encode_writes_the_three_length_forms() {
        for (len, header) in [(0, 2), (125, 2), (126, 4), (65_535, 4), (65_536, 10)] {
            let mut out = Vec::new();
            encode(Kind::Binary, &vec![7; len], &mut out);
            assert_eq!(out.len(), len + header);
            assert_eq!(encoded_len(len), len + header);
            assert_eq!(out[0], 0x82);
            assert_eq!(out[1] & 0x80, 0, "a server frame is not masked");
        }
        let mut close = Vec::new();
        close_frame(1009, &"é".repeat(100), &mut close);
        // 2 header bytes, the code, and 61 two-byte characters (122 of the 123 bytes left).
        assert_eq!(close.len(), 2 + 2 + 122);
        assert!(std::str::from_utf8(&close[4..]).is_ok());
    }

    /// A generated client message: its kind, payload and how it is split into fragments.
    fn arb_message() -> impl Strategy<Value = (u8, Vec<u8>, Vec<usize>, [u8; 4])> {
        (
            prop_oneof![Just(1u8), Just(2u8), Just(9u8), Just(10u8)],
            proptest::collection::vec(any::<u8>(), 0..300),
            proptest::collection::vec(0usize..300, 0..4),
            any::<[u8; 4]>(),
        )
    }

    proptest! {
        /// Any bytes, in any chunks: no panic, nothing held beyond one frame and one message,
        /// no message longer than the limit, nothing after a violation or a close.
        #[test]
        fn any_bytes_decode_without_panic_within_the_limits(
            bytes in proptest::collection::vec(any::<u8>(), 0..2048),
            chunk in 1usize..64,
            max in 0usize..512,
        ) {
            let mut d = Decoder::new(max);
            let mut ended = false;
            for piece in bytes.chunks(chunk) {
                let mut rest = piece;
                while !rest.is_empty() {
                    let n = d.push(rest);
                    rest = &rest[n..];
                    prop_assert!(d.buffered() <= MAX_HEADER + 2 * max);
                    loop {
                        match d.next() {
                            Ok(Some(m)) => {
                                prop_assert!(!ended, "a message after the end");
                                let len = match &m {
                                    Incoming::Text(t) => t.len(),
                                    Incoming::Binary(b) => b.len(),
                                    Incoming::Ping(p) => { prop_assert!(p.len() <= 125); 0 }
                                    Incoming::Pong => 0,
                                    Incoming::Close(_) => { ended = true; 0 }
                                };
                                prop_assert!(len <= max);
                            }
                            Ok(None) => break,
                            Err(v) => {
                                prop_assert!(matches!(v.code, 1002 | 1007 | 1009));
                                ended = true;
                                break;
                            }
                        }
                    }
                    if n == 0 { break; }
                }
            }
        }

        /// Well-formed masked messages, fragmented at random and delivered in random chunks,
        /// come out exactly as sent.
        #[test]
        fn well_formed_messages_round_trip(
            messages in proptest::collection::vec(arb_message(), 0..8),
            chunk in 1usize..200,
        ) {
            let mut bytes = Vec::new();
            let mut want = Vec::new();
            for (opcode, mut payload, cuts, mask) in messages {
                if opcode == 1 {
                    payload = String::from_utf8_lossy(&payload).into_owned().into_bytes();
                }
                if opcode >= 8 {
                    payload.truncate(125);
                    bytes.extend(client_frame(true, opcode, &payload, mask));
                    want.push(if opcode == 9 { Incoming::Ping(payload) } else { Incoming::Pong });
                    continue;
                }
                let mut cuts: Vec<usize> = cuts.into_iter().map(|c| c.min(payload.len())).collect();
                cuts.sort_unstable();
                let mut pieces = Vec::new();
                let mut at = 0;
                for c in cuts { pieces.push(&payload[at..c]); at = c; }
                pieces.push(&payload[at..]);
                let last = pieces.len() - 1;
                for (i, p) in pieces.iter().enumerate() {
                    let code = if i == 0 { opcode } else { 0 };
                    bytes.extend(client_frame(i == last, code, p, mask));
                }
                want.push(if opcode == 1 {
                    Incoming::Text(String::from_utf8_lossy(&payload).into_owned())
                } else {
                    Incoming::Binary(payload)
                });
            }
            let mut d = Decoder::new(1024);
            let mut got = Vec::new();
            for piece in bytes.chunks(chunk) {
                prop_assert_eq!(d.push(piece), piece.len());
                while let Some(m) = d.next().map_err(|v| TestCaseError::fail(v.reason))? {
                    got.push(m);
                }
            }
            prop_assert!(!d.in_progress());
            prop_assert_eq!(got, want);
        }
    }
}
