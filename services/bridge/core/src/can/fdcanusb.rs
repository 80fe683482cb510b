//! The fdcanusb line protocol (mjbots' USB CDC-ACM to CAN-FD adapter), both ends: the host sends
//! `can send <id> <hex> [flags]`, the adapter answers `OK` (or `ERR …`) to each line and passes on
//! every frame it hears as `rcv <id> <hex> [flags]`. Flags: `E`/`e` extended or standard id
//! (without it, an id above 0x7FF is extended), `B`/`b` bit-rate switch on or off, `F`/`f` CAN-FD
//! or classic; others (timestamps, filters) ignored. Hex in either case; lines end with LF (CR
//! LF from the adapter).
//!
//! Sources: mjbots/moteus `docs/protocol/can.md` ("can send 8001 …", "rcv 100 …"),
//! `lib/rust/moteus-protocol/src/fdcanusb.rs` (the flags, the NOP padding, `rcv 0100  e B F`
//! with an empty data field).

use super::{CanFrame, ExtendedId, FD_LENGTHS, Frame, Id, StandardId};

/// The longest line either end writes or reads: `can send ` (9) + 8 id digits + a space + 128
/// data digits + a space + a few flags + CR LF, with room for a timestamp.
pub const MAX_LINE: usize = 192;

/// One line from the host, decoded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum HostLine {
    /// `can send`.
    Send(CanFrame),
    /// Another command (`conf`, `can std`, …): the adapter answers it OK.
    Other,
    /// A `can send` that does not parse: the adapter answers ERR.
    Bad,
}

/// One line from the adapter, decoded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AdapterLine {
    /// `OK`.
    Ok,
    /// `ERR …`.
    Err,
    /// A frame heard.
    Rcv(CanFrame),
    /// Anything else (a malformed `rcv`, noise).
    Other,
}

const HEX: &[u8; 16] = b"0123456789abcdef";

fn push(out: &mut [u8], n: &mut usize, bytes: &[u8]) {
    for &b in bytes {
        if let Some(slot) = out.get_mut(*n) {
            *slot = b;
            *n += 1;
        }
    }
}

/// `id` in at least 4 hex digits (the reference's clients).
fn push_id(out: &mut [u8], n: &mut usize, id: u32) {
    let mut digits = 4;
    while digits < 8 && id >> (4 * digits) != 0 {
        digits += 1;
    }
    for i in (0..digits).rev() {
        push(out, n, &[HEX[((id >> (4 * i)) & 0xF) as usize]]);
    }
}

fn push_data_flags(out: &mut [u8], n: &mut usize, frame: &CanFrame) {
    push(out, n, b" ");
    for &b in frame.data() {
        push(out, n, &[HEX[usize::from(b >> 4)], HEX[usize::from(b & 0xF)]]);
    }
    push(out, n, b" ");
    push(out, n, if frame.is_extended() { b"E" } else { b"e" });
    push(out, n, if frame.is_brs() { b"B" } else { b"b" });
    push(out, n, if frame.is_fd() { b"F" } else { b"f" });
}

/// The host's `can send` line for `frame` into `out` (at least [`MAX_LINE`] bytes), its length.
pub fn encode_send(frame: &CanFrame, out: &mut [u8]) -> usize {
    let mut n = 0;
    push(out, &mut n, b"can send ");
    push_id(out, &mut n, frame.raw_id());
    push_data_flags(out, &mut n, frame);
    push(out, &mut n, b"\n");
    n
}

/// The adapter's `rcv` line for `frame`, its length.
pub fn encode_rcv(frame: &CanFrame, out: &mut [u8]) -> usize {
    let mut n = 0;
    push(out, &mut n, b"rcv ");
    push_id(out, &mut n, frame.raw_id());
    push_data_flags(out, &mut n, frame);
    push(out, &mut n, b"\r\n");
    n
}

fn hex_digit(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
}

/// `<id> <hex> [flags…]` into a frame; `None` when any part is malformed or the length is not a
/// CAN-FD one (or over 8 for a classic frame).
fn parse_frame<'a>(mut fields: impl Iterator<Item = &'a [u8]>) -> Option<CanFrame> {
    let id_text = fields.next()?;
    if id_text.is_empty() || id_text.len() > 8 {
        return None;
    }
    let id = id_text
        .iter()
        .try_fold(0u32, |v, &c| Some(v << 4 | u32::from(hex_digit(c)?)))?;
    let data_text = fields.next().unwrap_or(b"");
    if !data_text.len().is_multiple_of(2) || data_text.len() > 128 {
        return None;
    }
    let mut data = [0u8; 64];
    for (k, pair) in data_text.chunks_exact(2).enumerate() {
        data[k] = hex_digit(pair[0])? << 4 | hex_digit(pair[1])?;
    }
    let len = data_text.len() / 2;
    let (mut extended, mut brs, mut fd) = (None, false, len > 8);
    // Flags one to a field ("e B F") or together ("BF"); a field of other letters (a
    // timestamp) is not flags.
    for flag in fields.filter(|f| f.iter().all(|c| b"EeBbFf".contains(c))) {
        for c in flag {
            match c {
                b'E' => extended = Some(true),
                b'e' => extended = Some(false),
                b'B' => brs = true,
                b'b' => brs = false,
                b'F' => fd = true,
                _ => fd = false,
            }
        }
    }
    let id: Id = match extended.unwrap_or(id > 0x7FF) {
        true => ExtendedId::new(id)?.into(),
        false => StandardId::new(u16::try_from(id).ok()?)?.into(),
    };
    if fd {
        FD_LENGTHS.contains(&len).then_some(())?;
        CanFrame::fd(id, &data[..len], brs)
    } else {
        CanFrame::new(id, &data[..len])
    }
}

/// Splits on single spaces (an empty data field stays a field), after trimming the ends.
fn fields(line: &[u8]) -> impl Iterator<Item = &[u8]> {
    line.trim_ascii().split(|&b| b == b' ')
}

/// One host line (without its end).
pub fn parse_host_line(line: &[u8]) -> HostLine {
    let line = line.trim_ascii();
    match line.strip_prefix(b"can send") {
        Some(rest) if rest.is_empty() || rest[0] == b' ' => {
            parse_frame(fields(rest)).map_or(HostLine::Bad, HostLine::Send)
        }
        _ => HostLine::Other,
    }
}

/// One adapter line (without its end).
pub fn parse_adapter_line(line: &[u8]) -> AdapterLine {
    let line = line.trim_ascii();
    if line.starts_with(b"OK") {
        AdapterLine::Ok
    } else if line.starts_with(b"ERR") {
        AdapterLine::Err
    } else if let Some(rest) = line.strip_prefix(b"rcv ") {
        parse_frame(fields(rest)).map_or(AdapterLine::Other, AdapterLine::Rcv)
    } else {
        AdapterLine::Other
    }
}

/// Reassembles lines from a byte stream (CR or LF ends one); a line longer than [`MAX_LINE`] is
/// dropped whole and counted. Never panics.
#[derive(Clone, Debug)]
pub struct LineDecoder {
    buf: [u8; MAX_LINE],
    len: usize,
    overflow: bool,
    /// Lines dropped for their length.
    pub too_long: u64,
}

impl Default for LineDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl LineDecoder {
    /// An empty decoder.
    pub fn new() -> Self {
        Self {
            buf: [0; MAX_LINE],
            len: 0,
            overflow: false,
            too_long: 0,
        }
    }

    /// Feeds `bytes`; each complete, non-empty line goes to `each`.
    pub fn push(&mut self, bytes: &[u8], mut each: impl FnMut(&[u8])) {
        for &b in bytes {
            if b == b'\r' || b == b'\n' {
                if self.overflow {
                    self.too_long += 1;
                } else if self.len > 0 {
                    each(&self.buf[..self.len]);
                }
                self.len = 0;
                self.overflow = false;
            } else if self.len < MAX_LINE {
                self.buf[self.len] = b;
                self.len += 1;
            } else {
                self.overflow = true;
            }
        }
    }
}

/// The host's side of the adapter's health: lines counted by kind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AdapterCounts {
    /// `OK`s.
    pub ok: u64,
    /// `ERR`s.
    pub err: u64,
    /// Frames heard.
    pub frames: u64,
    /// Lines that were none of these.
    pub other: u64,
}

impl AdapterCounts {
    /// Counts `line`.
    pub fn note(&mut self, line: &AdapterLine) {
        match line {
            AdapterLine::Ok => self.ok += 1,
            AdapterLine::Err => self.err += 1,
            AdapterLine::Rcv(_) => self.frames += 1,
            AdapterLine::Other => self.other += 1,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::drive::testing::hex;

    #[test]
    fn the_reference_lines_parse() {
        // can.md: "can send 8001 01000a07206000200150ff140400130d" (no flags: FD by its length,
        // extended by its id) and the reply "rcv 100 2404000a005000000170ff230d181400".
        let HostLine::Send(f) = parse_host_line(b"can send 8001 01000a07206000200150ff140400130d") else {
            panic!("not a send");
        };
        assert_eq!((f.raw_id(), f.is_extended(), f.is_fd()), (0x8001, true, true));
        assert_eq!(f.data(), hex("01000a07206000200150ff140400130d"));
        let AdapterLine::Rcv(r) = parse_adapter_line(b"rcv 100 2404000a005000000170ff230d181400\r") else {
            panic!("not a frame");
        };
        assert_eq!((r.raw_id(), r.is_extended(), r.is_fd()), (0x100, false, true));
        assert_eq!(r.data(), hex("2404000a005000000170ff230d181400"));
        // moteus-protocol fdcanusb.rs: a reply with no data, "rcv 0100  e B F".
        let AdapterLine::Rcv(e) = parse_adapter_line(b"rcv 0100  e B F") else {
            panic!("not a frame");
        };
        assert_eq!((e.data().len(), e.is_brs(), e.is_fd()), (0, true, true));
        assert_eq!(parse_adapter_line(b"OK"), AdapterLine::Ok);
        assert_eq!(parse_adapter_line(b"ERR unknown command"), AdapterLine::Err);
    }

    #[test]
    fn lines_encode_as_the_adapter_reads_them() {
        // The reference client's send line "can send 8001 01000A BF" but with our flags spelled
        // out, lowercase hex, the id in 4 digits at least.
        let f = CanFrame::fd_auto(0x8001, &[0x01, 0x00, 0x0a], true).unwrap();
        let mut out = [0u8; MAX_LINE];
        let n = encode_send(&f, &mut out);
        assert_eq!(&out[..n], b"can send 8001 01000a EBF\n");
        let r = CanFrame::fd_auto(0x100, &hex("2404000a005000000170ff230d181400"), true).unwrap();
        let n = encode_rcv(&r, &mut out);
        assert_eq!(&out[..n], b"rcv 0100 2404000a005000000170ff230d181400 eBF\r\n");
        // Back through the parsers: the same frames.
        assert_eq!(parse_host_line(&out[..n - 2]), HostLine::Other);
        assert_eq!(parse_adapter_line(&out[..n]), AdapterLine::Rcv(r));
        let c = CanFrame::standard(0x123, &[1, 2]).unwrap();
        let n = encode_send(&c, &mut out);
        assert_eq!(&out[..n], b"can send 0123 0102 ebf\n");
        assert_eq!(parse_host_line(&out[..n]), HostLine::Send(c));
    }

    #[test]
    fn bad_lines_are_refused_and_long_ones_dropped() {
        for bad in [
            &b"can send"[..],
            b"can send 8001 0",
            b"can send 8001 zz",
            b"can send 123456789 00",
            b"can send 8001 000000000000000000 F",
            b"can send 7ff 000000000000000000 f",
            b"can send 20000000 00 E",
        ] {
            assert_eq!(parse_host_line(bad), HostLine::Bad, "{}", String::from_utf8_lossy(bad));
        }
        let mut d = LineDecoder::new();
        let mut lines = Vec::new();
        d.push(b"OK\r\n", |l| lines.push(l.to_vec()));
        d.push(&[b'x'; 300], |l| lines.push(l.to_vec()));
        d.push(b"\nrcv 0100 00\n", |l| lines.push(l.to_vec()));
        assert_eq!(lines, vec![b"OK".to_vec(), b"rcv 0100 00".to_vec()]);
        assert_eq!(d.too_long, 1);
    }
}
