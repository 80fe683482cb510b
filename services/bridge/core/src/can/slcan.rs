//! SLCAN (the Lawicel ASCII protocol of CANable, USBtin and similar serial CAN adapters): the
//! line codec of both ends, pure.
//!
//! Lines end with CR. The host sends `S0`..`S8` (bit rate), `O` (open), `C` (close), `F` (status
//! flags) and frames: `tIIIL…` (11-bit data), `TIIIIIIIIL…` (29-bit data), `rIIIL` / `RIIIIIIIIL`
//! (remote). The adapter answers CR (OK) or BEL (error), a sent frame with `z`/`Z` (Lawicel,
//! USBtin), or nothing at all (the stock CANable firmware): [`SlcanDecoder`] accepts both. A
//! received frame may carry a 4-hex-digit timestamp (ms, when the adapter has `Z1`).
//! [Lawicel CAN232 manual; Linux drivers/net/can/slcan/slcan-core.c; normaldotcom/canable-fw
//! src/slcan.c]
//!
//! [`SlcanAdapter`] is the adapter's end, for the emulator: it parses host lines and writes
//! frame lines and replies in the selected [`ReplyStyle`].

use super::{CanFrame, ExtendedId, Frame, Id, StandardId};

/// Longest line: `T` + 8 id + 1 dlc + 16 data + 4 timestamp + CR.
pub const MAX_LINE: usize = 31;

/// The bit rates of the `S` command. `S7` is where the dialects differ.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dialect {
    /// Lawicel CAN232/CANUSB and the Linux slcan driver: `S7` = 800 kbit/s.
    Lawicel,
    /// CANable (slcan firmware) and candleLight-derived adapters: `S7` = 750 kbit/s.
    Canable,
}

impl Dialect {
    /// The bit rates of `S0`..`S8` in this dialect, bit/s.
    pub fn bit_rates(self) -> [u32; 9] {
        let s7 = match self {
            Self::Lawicel => 800_000,
            Self::Canable => 750_000,
        };
        [
            10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, s7, 1_000_000,
        ]
    }

    /// The `S` digit for `bit_rate`, if the dialect has it.
    pub fn setup_digit(self, bit_rate: u32) -> Option<u8> {
        self.bit_rates()
            .iter()
            .position(|&r| r == bit_rate)
            .map(|k| b'0' + k as u8)
    }
}

/// Host → adapter commands (frames have their own encoder, [`encode_frame`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    /// `Sn`: the bit rate (digit 0..8).
    Setup(u8),
    /// `O`: open the channel.
    Open,
    /// `C`: close it.
    Close,
    /// `F`: read the status flags.
    Status,
}

/// Writes `command` with its CR into `out`; returns the length.
pub fn encode_command(command: Command, out: &mut [u8; MAX_LINE]) -> usize {
    let line: &[u8] = match command {
        Command::Setup(d) => {
            out[0] = b'S';
            out[1] = b'0' + d.min(8);
            out[2] = b'\r';
            return 3;
        }
        Command::Open => b"O\r",
        Command::Close => b"C\r",
        Command::Status => b"F\r",
    };
    out[..line.len()].copy_from_slice(line);
    line.len()
}

const HEX: &[u8; 16] = b"0123456789ABCDEF";

fn put_hex(out: &mut [u8], value: u32, digits: usize) {
    for (k, slot) in out[..digits].iter_mut().enumerate() {
        *slot = HEX[((value >> (4 * (digits - 1 - k))) & 0xF) as usize];
    }
}

/// Writes `frame` as an SLCAN line with its CR, optionally with a timestamp (ms, modulo 60 000
/// as the adapters count); returns the length.
pub fn encode_frame(frame: &CanFrame, timestamp_ms: Option<u16>, out: &mut [u8; MAX_LINE]) -> usize {
    // Lawicel SLCAN has no CAN-FD frames: nothing to write (the configuration refuses an FD
    // protocol on an SLCAN adapter).
    if frame.is_fd() {
        return 0;
    }
    let (tag, id_digits) = match (frame.is_extended(), frame.is_remote_frame()) {
        (false, false) => (b't', 3),
        (true, false) => (b'T', 8),
        (false, true) => (b'r', 3),
        (true, true) => (b'R', 8),
    };
    out[0] = tag;
    put_hex(&mut out[1..], frame.raw_id(), id_digits);
    let mut n = 1 + id_digits;
    out[n] = b'0' + frame.dlc() as u8;
    n += 1;
    for &b in frame.data() {
        put_hex(&mut out[n..], u32::from(b), 2);
        n += 2;
    }
    if let Some(t) = timestamp_ms {
        put_hex(&mut out[n..], u32::from(t), 4);
        n += 4;
    }
    out[n] = b'\r';
    n + 1
}

fn hex_value(digits: &[u8]) -> Option<u32> {
    digits.iter().try_fold(0u32, |acc, &c| {
        let v = (c as char).to_digit(16)?;
        Some(acc << 4 | v)
    })
}

/// Parses a frame line without its CR (`t…`, `T…`, `r…`, `R…`, with or without timestamp).
pub fn parse_frame(line: &[u8]) -> Option<(CanFrame, Option<u16>)> {
    let (&tag, rest) = line.split_first()?;
    let (extended, remote) = match tag {
        b't' => (false, false),
        b'T' => (true, false),
        b'r' => (false, true),
        b'R' => (true, true),
        _ => return None,
    };
    let id_digits = if extended { 8 } else { 3 };
    let id = hex_value(rest.get(..id_digits)?)?;
    let dlc = match *rest.get(id_digits)? {
        c @ b'0'..=b'8' => c - b'0',
        _ => return None,
    };
    let body = &rest[id_digits + 1..];
    let data_digits = if remote { 0 } else { 2 * usize::from(dlc) };
    let timestamp = match body.len().checked_sub(data_digits)? {
        0 => None,
        4 => Some(hex_value(&body[data_digits..])? as u16),
        _ => return None,
    };
    let id: Id = if extended {
        ExtendedId::new(id)?.into()
    } else {
        StandardId::new(u16::try_from(id).ok()?)?.into()
    };
    let frame = if remote {
        CanFrame::new_remote(id, usize::from(dlc))?
    } else {
        let mut data = [0u8; 8];
        for (k, byte) in data[..usize::from(dlc)].iter_mut().enumerate() {
            *byte = hex_value(&body[2 * k..2 * k + 2])? as u8;
        }
        CanFrame::new(id, &data[..usize::from(dlc)])?
    };
    Some((frame, timestamp))
}

/// What the adapter sent the host, one line at a time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reply {
    /// A frame heard on the bus, with the adapter's timestamp if it sends one.
    Frame(CanFrame, Option<u16>),
    /// CR alone: the last command was accepted.
    Ok,
    /// BEL: the last command (or frame) was refused.
    Error,
    /// `z` / `Z`: a standard / extended frame was queued for the bus (Lawicel style).
    Sent {
        /// `Z` (extended).
        extended: bool,
    },
    /// `Fxx`: the status flags (bit 2 error warning, bit 5 error passive, bit 7 bus error).
    Status(u8),
    /// A line we do not use (`V…` version, `N…` serial number).
    Other,
    /// A line that is none of the above (noise, a cut line).
    Bad,
}

/// The status flag bits of `F` that mean the controller has left the bus or is about to
/// (Lawicel: bit 5 error passive, bit 7 bus error).
pub const STATUS_BUS_ERROR: u8 = 0x80;
/// Error passive.
pub const STATUS_ERROR_PASSIVE: u8 = 0x20;

/// Splits the adapter's bytes into [`Reply`]s.
#[derive(Clone, Debug, Default)]
pub struct SlcanDecoder {
    line: [u8; MAX_LINE],
    len: usize,
    overflow: bool,
}

impl SlcanDecoder {
    /// An empty decoder.
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds `bytes`; calls `each` for every complete reply.
    pub fn push(&mut self, bytes: &[u8], mut each: impl FnMut(Reply)) {
        for &b in bytes {
            match b {
                b'\r' | b'\n' => {
                    if b == b'\n' && self.len == 0 {
                        continue; // a CR LF pair: the LF is not an empty line
                    }
                    let reply = if self.overflow {
                        Reply::Bad
                    } else {
                        classify(&self.line[..self.len])
                    };
                    self.len = 0;
                    self.overflow = false;
                    each(reply);
                }
                0x07 => {
                    // BEL ends whatever came before it: a refused command has no CR.
                    self.len = 0;
                    self.overflow = false;
                    each(Reply::Error);
                }
                _ => {
                    if self.len < MAX_LINE {
                        self.line[self.len] = b;
                        self.len += 1;
                    } else {
                        self.overflow = true;
                    }
                }
            }
        }
    }
}

fn classify(line: &[u8]) -> Reply {
    match line.first() {
        None => Reply::Ok,
        Some(b't' | b'T' | b'r' | b'R') => parse_frame(line).map_or(Reply::Bad, |(f, t)| Reply::Frame(f, t)),
        Some(b'z') if line.len() == 1 => Reply::Sent { extended: false },
        Some(b'Z') if line.len() == 1 => Reply::Sent { extended: true },
        Some(b'F') if line.len() == 3 => hex_value(&line[1..]).map_or(Reply::Bad, |v| Reply::Status(v as u8)),
        Some(b'V' | b'v' | b'N') => Reply::Other,
        Some(_) => Reply::Bad,
    }
}

/// The host's view of an adapter's health from its replies: consecutive refusals of frames and
/// the status flags. An adapter whose controller went bus-off refuses every frame (Lawicel:
/// BEL) or reports a bus error in `F`; a silent adapter (CANable) shows it only by the frames
/// that stop coming, which the drivers' heartbeat timeouts catch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AdapterHealth {
    consecutive_errors: u32,
    /// Frames acknowledged (`z`/`Z`).
    pub acked: u64,
    /// Refusals (BEL).
    pub errors: u64,
    /// Frames received.
    pub frames: u64,
    /// Lines that did not parse.
    pub bad_lines: u64,
    /// The newest status flags.
    pub status: Option<u8>,
}

/// This many refusals in a row with nothing heard in between: the adapter is off the bus.
pub const BUS_OFF_AFTER_ERRORS: u32 = 3;

impl AdapterHealth {
    /// Counts `reply`.
    pub fn note(&mut self, reply: &Reply) {
        match reply {
            Reply::Frame(..) => {
                self.frames += 1;
                self.consecutive_errors = 0;
            }
            Reply::Sent { .. } => {
                self.acked += 1;
                self.consecutive_errors = 0;
            }
            Reply::Error => {
                self.errors += 1;
                self.consecutive_errors += 1;
            }
            Reply::Status(s) => self.status = Some(*s),
            Reply::Bad => self.bad_lines += 1,
            Reply::Ok | Reply::Other => {}
        }
    }

    /// The adapter is off the bus: refusals in a row, or a bus error in its status flags.
    pub fn bus_off(&self) -> bool {
        self.consecutive_errors >= BUS_OFF_AFTER_ERRORS || self.status.is_some_and(|s| s & STATUS_BUS_ERROR != 0)
    }
}

/// How an emulated adapter answers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReplyStyle {
    /// Lawicel: CR or BEL to every command, `z`/`Z` after each frame sent.
    Lawicel,
    /// The stock CANable firmware: no acknowledgement at all.
    Silent,
}

/// What a host line asked the adapter to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HostRequest {
    /// Put this frame on the bus.
    Transmit(CanFrame),
    /// Set the bit rate (the `S` digit).
    Setup(u8),
    /// Open the channel.
    Open,
    /// Close it.
    Close,
    /// Report the status flags.
    Status,
    /// Anything else (refused).
    Unknown,
}

/// The adapter's end of SLCAN: host lines in, requests out; frames and replies to the host as
/// lines in the adapter's [`ReplyStyle`].
#[derive(Clone, Debug)]
pub struct SlcanAdapter {
    style: ReplyStyle,
    line: [u8; MAX_LINE],
    len: usize,
    overflow: bool,
}

impl SlcanAdapter {
    /// An adapter answering in `style`.
    pub fn new(style: ReplyStyle) -> Self {
        Self {
            style,
            line: [0; MAX_LINE],
            len: 0,
            overflow: false,
        }
    }

    /// Its reply style.
    pub fn style(&self) -> ReplyStyle {
        self.style
    }

    /// Feeds host bytes; calls `each` for every complete line.
    pub fn push(&mut self, bytes: &[u8], mut each: impl FnMut(HostRequest)) {
        for &b in bytes {
            if b == b'\r' {
                let request = if self.overflow {
                    HostRequest::Unknown
                } else {
                    parse_request(&self.line[..self.len])
                };
                let empty = self.len == 0 && !self.overflow;
                self.len = 0;
                self.overflow = false;
                if !empty {
                    each(request);
                }
            } else if b == b'\n' {
                continue;
            } else if self.len < MAX_LINE {
                self.line[self.len] = b;
                self.len += 1;
            } else {
                self.overflow = true;
            }
        }
    }

    /// The reply to `request`, given whether it was carried out, written to `out` (nothing in
    /// the silent style); returns the length.
    pub fn reply(&self, request: &HostRequest, accepted: bool, status_flags: u8, out: &mut [u8; MAX_LINE]) -> usize {
        if self.style == ReplyStyle::Silent {
            return 0;
        }
        if !accepted {
            out[0] = 0x07;
            return 1;
        }
        match request {
            HostRequest::Transmit(f) => {
                out[0] = if f.is_extended() { b'Z' } else { b'z' };
                out[1] = b'\r';
                2
            }
            HostRequest::Status => {
                out[0] = b'F';
                put_hex(&mut out[1..], u32::from(status_flags), 2);
                out[3] = b'\r';
                4
            }
            HostRequest::Unknown => {
                out[0] = 0x07;
                1
            }
            _ => {
                out[0] = b'\r';
                1
            }
        }
    }
}

fn parse_request(line: &[u8]) -> HostRequest {
    match line {
        [b'S', d @ b'0'..=b'8'] => HostRequest::Setup(d - b'0'),
        [b'O'] => HostRequest::Open,
        [b'C'] => HostRequest::Close,
        [b'F'] => HostRequest::Status,
        [b't' | b'T' | b'r' | b'R', ..] => match parse_frame(line) {
            Some((f, None)) => HostRequest::Transmit(f),
            _ => HostRequest::Unknown,
        },
        _ => HostRequest::Unknown,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(frame: &CanFrame, ts: Option<u16>) -> String {
        let mut out = [0u8; MAX_LINE];
        let n = encode_frame(frame, ts, &mut out);
        String::from_utf8(out[..n].to_vec()).unwrap()
    }

    #[test]
    fn golden_lines_from_the_layouts() {
        // ODrive CANSimple Set_Input_Torque (cmd 0x0E) to node 0: id 0 << 5 | 0x0E = 0x00E,
        // f32 1.0 little-endian = 00 00 80 3F (docs/can-protocol.rst); SLCAN `tIIILDD…\r`.
        let torque = CanFrame::standard(0x00E, &1.0f32.to_le_bytes()).unwrap();
        assert_eq!(line(&torque, None), "t00E40000803F\r");
        // Get_Encoder_Estimates (0x09) of node 1 as an RTR asking for 8 bytes: id 0x029.
        assert_eq!(line(&CanFrame::standard_remote(0x029, 8).unwrap(), None), "r0298\r");
        // An extended frame and an extended remote frame (Lawicel: 8 hex digits of id).
        let e = CanFrame::new(ExtendedId::new(0x1ABC_DEF0).unwrap(), &[0xDE, 0xAD]).unwrap();
        assert_eq!(line(&e, None), "T1ABCDEF02DEAD\r");
        let er = CanFrame::new_remote(ExtendedId::new(0x0000_0123).unwrap(), 0).unwrap();
        assert_eq!(line(&er, None), "R000001230\r");
        // MIT enter motor mode to motor 1: FF×7 FC (bgkatz/motorcontrol fsm.c).
        let enter = CanFrame::standard(0x001, &[0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFC]).unwrap();
        assert_eq!(line(&enter, None), "t0018FFFFFFFFFFFFFFFC\r");
        // With a timestamp of 0x1234 ms appended.
        assert_eq!(line(&torque, Some(0x1234)), "t00E40000803F1234\r");
        let mut out = [0u8; MAX_LINE];
        let n = encode_command(Command::Setup(8), &mut out);
        assert_eq!(&out[..n], b"S8\r");
        let n = encode_command(Command::Open, &mut out);
        assert_eq!(&out[..n], b"O\r");
        let n = encode_command(Command::Close, &mut out);
        assert_eq!(&out[..n], b"C\r");
    }

    #[test]
    fn s7_differs_between_dialects() {
        assert_eq!(Dialect::Lawicel.setup_digit(800_000), Some(b'7'));
        assert_eq!(Dialect::Canable.setup_digit(800_000), None);
        assert_eq!(Dialect::Canable.setup_digit(750_000), Some(b'7'));
        for d in [Dialect::Lawicel, Dialect::Canable] {
            assert_eq!(d.setup_digit(1_000_000), Some(b'8'));
            assert_eq!(d.setup_digit(500_000), Some(b'6'));
            assert_eq!(d.setup_digit(250_000), Some(b'5'));
            assert_eq!(d.setup_digit(10_000), Some(b'0'));
            assert_eq!(d.setup_digit(1), None);
        }
    }

    #[test]
    fn decodes_both_reply_styles_and_timestamps() {
        let mut d = SlcanDecoder::new();
        let mut got = Vec::new();
        // Lawicel: OK to S8 and O, `z` for a sent frame, a refused command, a frame with and one
        // without timestamp, the status flags, a version line.
        d.push(
            b"\r\rz\r\x07t0098000080BF0000A0401F40\rt00E40000803F\rF80\rV1013\r",
            |r| got.push(r),
        );
        let heard = CanFrame::standard(0x009, &[0x00, 0x00, 0x80, 0xBF, 0x00, 0x00, 0xA0, 0x40]).unwrap();
        let torque = CanFrame::standard(0x00E, &[0x00, 0x00, 0x80, 0x3F]).unwrap();
        assert_eq!(
            got,
            vec![
                Reply::Ok,
                Reply::Ok,
                Reply::Sent { extended: false },
                Reply::Error,
                Reply::Frame(heard, Some(0x1F40)),
                Reply::Frame(torque, None),
                Reply::Status(0x80),
                Reply::Other,
            ]
        );
        // The silent CANable: frames only; split across reads anywhere.
        got.clear();
        for chunk in b"t00E4000".chunks(3).chain([&b"0803F\rr0298\r"[..]]) {
            d.push(chunk, |r| got.push(r));
        }
        assert_eq!(
            got,
            vec![
                Reply::Frame(torque, None),
                Reply::Frame(CanFrame::standard_remote(0x029, 8).unwrap(), None)
            ]
        );
        // Bad lines: a wrong length, a non-hex digit, a DLC of 9, an 11-bit id over 0x7FF.
        got.clear();
        d.push(b"t00E40000803\rt00G0\rt0019\rt8000\r", |r| got.push(r));
        assert_eq!(got, vec![Reply::Bad; 4]);
    }

    #[test]
    fn health_sees_bus_off_by_refusals_or_flags() {
        let mut h = AdapterHealth::default();
        for r in [Reply::Error, Reply::Error] {
            h.note(&r);
        }
        assert!(!h.bus_off());
        h.note(&Reply::Sent { extended: false });
        h.note(&Reply::Error);
        h.note(&Reply::Error);
        assert!(!h.bus_off());
        h.note(&Reply::Error);
        assert!(h.bus_off());
        let mut h = AdapterHealth::default();
        h.note(&Reply::Status(STATUS_ERROR_PASSIVE));
        assert!(!h.bus_off());
        h.note(&Reply::Status(STATUS_BUS_ERROR));
        assert!(h.bus_off());
    }

    #[test]
    fn the_adapter_end_parses_host_lines_and_answers_in_its_style() {
        let mut a = SlcanAdapter::new(ReplyStyle::Lawicel);
        let mut got = Vec::new();
        a.push(b"S8\rO\rt00E40000803F\rr0298\rF\rX\r\r", |r| got.push(r));
        let torque = CanFrame::standard(0x00E, &1.0f32.to_le_bytes()).unwrap();
        assert_eq!(
            got,
            vec![
                HostRequest::Setup(8),
                HostRequest::Open,
                HostRequest::Transmit(torque),
                HostRequest::Transmit(CanFrame::standard_remote(0x029, 8).unwrap()),
                HostRequest::Status,
                HostRequest::Unknown,
            ]
        );
        let mut out = [0u8; MAX_LINE];
        let reply = |a: &SlcanAdapter, r, ok, out: &mut [u8; MAX_LINE]| {
            let n = a.reply(&r, ok, 0x80, out);
            out[..n].to_vec()
        };
        assert_eq!(reply(&a, got[0], true, &mut out), b"\r");
        assert_eq!(reply(&a, got[2], true, &mut out), b"z\r");
        assert_eq!(reply(&a, got[2], false, &mut out), b"\x07");
        assert_eq!(reply(&a, got[4], true, &mut out), b"F80\r");
        assert_eq!(reply(&a, got[5], true, &mut out), b"\x07");
        let silent = SlcanAdapter::new(ReplyStyle::Silent);
        assert!(reply(&silent, got[2], true, &mut out).is_empty());
        assert!(reply(&silent, got[2], false, &mut out).is_empty());
        // What the host decoder makes of the adapter's own lines: the round trip.
        let mut d = SlcanDecoder::new();
        let mut back = Vec::new();
        let n = encode_frame(&torque, None, &mut out);
        d.push(&out[..n], |r| back.push(r));
        assert_eq!(back, vec![Reply::Frame(torque, None)]);
    }
}
