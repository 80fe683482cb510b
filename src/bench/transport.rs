//! The transport group of `bench`: iceoryx2 against Unix domain sockets and UDP, between two
//! processes, on one clock.
//!
//! This process is the *ping* side; it starts one *pong* peer (`twip-rig bench-peer ARGS`, see
//! [`peer_main`]) and keeps it for the whole group, so every transport and its baseline run on
//! the same process pair with the same core placement (ping on CPU 1 at SCHED_FIFO 80, pong on
//! CPU 0 at SCHED_FIFO 70, each falling back with a warning). For every payload, each transport
//! runs back-to-back ping-pong: ping stamps a message with CLOCK_MONOTONIC and sends it, pong
//! stamps its arrival and echoes it, ping stamps the echo's arrival. Both processes read the same
//! clock, so
//!
//! - **one-way** = pong's receive stamp − ping's send stamp (ping → pong, measured, not halved);
//! - **round-trip** = ping's receive stamp − ping's send stamp.
//!
//! Every series is split into rounds (5; 2 in quick mode) in which the transports take turns in
//! a rotated order, so that a drift of the machine is shared by a transport and its baseline; the
//! first 1 000 exchanges of every turn are discarded. Both sides ask for `/dev/cpu_dma_latency`
//! 0 µs, which keeps the CPUs out of deep idle and decides every blocking wake-up (about 6 µs with
//! it on the 2-CPU VM this was written on, 35 µs without); `conditions` say whether it was held.
//!
//! The transports:
//!
//! - `iceoryx2-poll`: publish–subscribe, both sides busy-poll `receive()`;
//! - `iceoryx2-event`: the same plus an event service per direction: the sender `notify()`s
//!   after `send()`, the receiver blocks in `Listener::timed_wait` (the wake-up path);
//! - `uds`: `AF_UNIX` `SOCK_DGRAM` sockets in the scratch folder, blocking `recv`;
//! - `udp`: `127.0.0.1`, blocking `recv`. A message above the 65 507-byte datagram limit (the
//!   64 KiB point) travels as datagrams of 32 KiB and is reassembled; its `conditions` say so.
//!
//! Payloads: the rig's own samples ([`StateSample`] ping → pong, [`TorqueSample`] back, typed
//! services for iceoryx2 and their 80 / 88 little-endian bytes for the sockets; series
//! `.../state-96B`), and byte messages of 64 B … 64 KiB (a `[u8]` slice service for iceoryx2,
//! each message copied into the loan as a socket copies it into the kernel; pong copies the
//! received bytes into its reply) with a 40-byte header in front (magic, flags, sequence number,
//! ping's send stamp, pong's receive and send stamps). The `uds` series is the baseline of every
//! (payload, metric). Series are named `transport/<transport>/<metric>/<payload>`.
//!
//! # The peer's protocol
//!
//! Arguments: `--run-id ID --scratch DIR [--cpu N|none] [--fifo P|none]`. The peer pins itself,
//! prints `hello <what it was granted>` on stdout, then reads one command per line on stdin:
//! `session <transport> <rig|bytes> [<ping's UDP port>]` (answered `ready [<own UDP port>]`, then
//! the exchange, then `done <messages echoed>` or `error <why>`) and `quit`. A session ends with
//! a stop message in-band, or after 5 s of silence; the peer exits on `quit`, at the end of its
//! input, and within 0.2 s of its parent's death (it then removes the group's iceoryx2 files and
//! sockets itself). Bad data from either side is an error, never a panic.

use super::{BenchOptions, Series};
use anyhow::{Context, anyhow, bail};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{
    Config, FileName, Node, NodeBuilder, NodeName, Path as IcePath, SemanticString, ServiceName, SignalHandlingMode,
    ZeroCopySend, ipc,
};
use iceoryx2::service::port_factory::{event as event_factory, publish_subscribe as pubsub_factory};
use std::fmt::Debug;
use std::io::{BufRead, BufReader, ErrorKind, Write};
use std::net::UdpSocket;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;
use twip_runtime::{LatencyStats, RtRequest, StatsSummary, monotonic_now_ns, rt_setup};
use twip_shared_types::payload::{StateSample, TorqueSample};

/// The ping side's CPU and SCHED_FIFO priority.
const PING_CPU: usize = 1;
const PING_FIFO: u8 = 80;
/// The pong side's CPU and SCHED_FIFO priority.
const PONG_CPU: usize = 0;
const PONG_FIFO: u8 = 70;

/// Exchanges run and discarded before every series.
const WARMUP: u64 = 1_000;
/// Exchanges recorded per transport for the rig payload (full run).
const RIG_COUNT: u64 = 100_000;
/// Exchanges recorded per transport and size of the payload-size curve (full run).
const CURVE_COUNT: u64 = 20_000;
/// Exchanges recorded per transport and size in quick mode.
const QUICK_COUNT: u64 = 2_000;
/// The payload-size curve of the full run, bytes.
const CURVE_SIZES: [usize; 6] = [64, 256, 1024, 4096, 16 * 1024, 64 * 1024];
/// The payload-size curve of quick mode, bytes.
const QUICK_SIZES: [usize; 2] = [64, 4096];
/// The largest byte message a session accepts.
const MAX_MESSAGE: usize = 1 << 20;

/// The largest UDP payload of one IPv4 datagram.
const UDP_MAX_DATAGRAM: usize = 65_507;
/// The fragment size of larger UDP messages.
const UDP_FRAGMENT: usize = 32 * 1024;

/// Silence after which either side gives up on a session, ns.
const RECEIVE_TIMEOUT_NS: u64 = 5_000_000_000;
/// How long blocking waits last at most before the deadline and the parent are checked again.
const WAIT_SLICE: Duration = Duration::from_millis(200);
/// How long the ping side waits for a line from the peer.
const CONTROL_TIMEOUT: Duration = Duration::from_secs(15);
/// How long the peer gets to exit after `quit`.
const EXIT_TIMEOUT: Duration = Duration::from_secs(5);

// ---------------------------------------------------------------------------------------------
// What is measured: transports, payloads, names.

/// One of the four transports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Transport {
    /// iceoryx2 publish–subscribe, busy-polled.
    IceoryxPoll,
    /// iceoryx2 publish–subscribe with an event service to wake the receiver.
    IceoryxEvent,
    /// Unix domain datagram sockets.
    Uds,
    /// UDP on the loopback interface.
    Udp,
}

impl Transport {
    /// Every transport, the baseline first.
    const ALL: [Transport; 4] = [
        Transport::Uds,
        Transport::Udp,
        Transport::IceoryxPoll,
        Transport::IceoryxEvent,
    ];
    /// The baseline of every (payload, metric).
    const BASELINE: Transport = Transport::Uds;

    fn name(self) -> &'static str {
        match self {
            Transport::IceoryxPoll => "iceoryx2-poll",
            Transport::IceoryxEvent => "iceoryx2-event",
            Transport::Uds => "uds",
            Transport::Udp => "udp",
        }
    }

    fn parse(text: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == text)
    }

    fn is_iceoryx2(self) -> bool {
        matches!(self, Transport::IceoryxPoll | Transport::IceoryxEvent)
    }

    /// How this transport carries `payload`, for `conditions`.
    fn describe(self, payload: Payload) -> String {
        let mut text = match self {
            Transport::IceoryxPoll => "busy-poll receive()".to_owned(),
            Transport::IceoryxEvent => "listener.timed_wait, then receive(); notify() after send()".to_owned(),
            Transport::Uds => "AF_UNIX SOCK_DGRAM, blocking recv".to_owned(),
            Transport::Udp => "127.0.0.1, blocking recv".to_owned(),
        };
        if self.is_iceoryx2() {
            text.push_str(match payload {
                Payload::Rig => ", typed service, send_copy",
                Payload::Bytes(_) => ", [u8] service, message copied into the loan",
            });
        }
        if self == Transport::Udp {
            for size in [payload.request_len(), payload.reply_len()] {
                if let Some(n) = udp_fragments(size) {
                    text.push_str(&format!(", {size} B sent as {n} datagrams of ≤ {UDP_FRAGMENT} B"));
                    break;
                }
            }
        }
        text.push_str(match payload {
            Payload::Rig => "; StateSample 96 B out, TorqueSample 88 B back",
            Payload::Bytes(_) => "; echoed",
        });
        text
    }
}

/// How many datagrams a UDP message of `len` bytes takes, when more than one.
fn udp_fragments(len: usize) -> Option<usize> {
    (len > UDP_MAX_DATAGRAM).then(|| len.div_ceil(UDP_FRAGMENT))
}

/// What travels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Payload {
    /// A [`StateSample`] out, a [`TorqueSample`] back.
    Rig,
    /// A message of this many bytes each way, [`Header`] first.
    Bytes(usize),
}

impl Payload {
    /// Bytes ping → pong (the `payload_bytes` of the series).
    fn request_len(self) -> usize {
        match self {
            Payload::Rig => STATE_LEN,
            Payload::Bytes(n) => n,
        }
    }

    /// Bytes pong → ping.
    fn reply_len(self) -> usize {
        match self {
            Payload::Rig => TORQUE_LEN,
            Payload::Bytes(n) => n,
        }
    }

    /// The last part of series names: `state-96B` or `<n>B`.
    fn label(self) -> String {
        match self {
            Payload::Rig => format!("state-{STATE_LEN}B"),
            Payload::Bytes(n) => format!("{n}B"),
        }
    }

    /// The peer command's word: `rig` or the byte count.
    fn token(self) -> String {
        match self {
            Payload::Rig => "rig".to_owned(),
            Payload::Bytes(n) => n.to_string(),
        }
    }

    fn parse_token(text: &str) -> anyhow::Result<Self> {
        if text == "rig" {
            return Ok(Payload::Rig);
        }
        let n: usize = text
            .parse()
            .map_err(|_| anyhow!("payload {text:?} is neither \"rig\" nor a byte count"))?;
        if !(HEADER_LEN..=MAX_MESSAGE).contains(&n) {
            bail!("payload of {n} bytes is outside {HEADER_LEN}..={MAX_MESSAGE}");
        }
        Ok(Payload::Bytes(n))
    }
}

/// The payloads of a run and the exchanges recorded for each.
fn plan(quick: bool) -> Vec<(Payload, u64)> {
    if quick {
        QUICK_SIZES.iter().map(|&n| (Payload::Bytes(n), QUICK_COUNT)).collect()
    } else {
        std::iter::once((Payload::Rig, RIG_COUNT))
            .chain(CURVE_SIZES.iter().map(|&n| (Payload::Bytes(n), CURVE_COUNT)))
            .collect()
    }
}

/// Rounds each series is split into, the transports taking turns.
fn rounds(quick: bool) -> u64 {
    if quick { 2 } else { 5 }
}

/// `count` in `rounds` shares as equal as can be, together `count`.
fn split(count: u64, rounds: u64) -> Vec<u64> {
    let rounds = rounds.max(1);
    (0..rounds)
        .map(|r| count / rounds + u64::from(r < count % rounds))
        .filter(|&n| n > 0)
        .collect()
}

/// The two metrics of every (transport, payload).
const METRICS: [&str; 2] = ["one-way", "round-trip"];

/// `transport/<transport>/<metric>/<label>`.
fn series_name(transport: Transport, metric: &str, payload: Payload) -> String {
    format!("transport/{}/{metric}/{}", transport.name(), payload.label())
}

/// `run_id` with everything but ASCII letters, digits, `-` and `_` replaced by `_`.
fn sanitize(run_id: &str) -> String {
    run_id
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// The iceoryx2 prefix of this group's resources: `/dev/shm/<prefix>*`.
fn ice_prefix(run_id: &str) -> String {
    format!("{}_transport_", sanitize(run_id))
}

/// The iceoryx2 root path of this group.
fn ice_root(run_id: &str) -> String {
    format!("/tmp/iceoryx2/{}_transport/", sanitize(run_id))
}

/// The iceoryx2 service of one direction (`ping`, `pong`, `ping-wake`, `pong-wake`) of a session.
fn service_name(run_id: &str, transport: Transport, payload: Payload, direction: &str) -> String {
    format!(
        "twip-bench/{}/{}/{}/{direction}",
        sanitize(run_id),
        transport.name(),
        payload.label()
    )
}

/// The socket path of one side (`ping`, `pong`) of a UDS session.
fn socket_path(scratch: &Path, run_id: &str, payload: Payload, side: &str) -> PathBuf {
    scratch.join(format!("{}-{}-{side}.sock", sanitize(run_id), payload.label()))
}

// ---------------------------------------------------------------------------------------------
// The bytes on the wire.

/// A message that cannot be what the protocol says.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
enum WireError {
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
/// [`Header`] flag: the session is over.
const FLAG_STOP: u32 = 1;
/// The length of a [`Header`], bytes.
const HEADER_LEN: usize = 5 * 8;
/// [`StateSample::flags`] bit of this benchmark: the session is over.
const STATE_STOP: u32 = 1 << 31;

/// The length of a [`StateSample`] on the wire (its in-memory size).
const STATE_LEN: usize = std::mem::size_of::<StateSample>();
/// The length of a [`TorqueSample`] on the wire (its in-memory size).
const TORQUE_LEN: usize = std::mem::size_of::<TorqueSample>();
const _: () = assert!(STATE_LEN == 12 * 8 && TORQUE_LEN == 11 * 8);

/// The front of every byte message; ping fills the first three fields, pong the last two.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Header {
    /// The stop message.
    stop: bool,
    /// Exchange number, from 0.
    seq: u64,
    /// When ping sent it (CLOCK_MONOTONIC, ns).
    ping_sent_ns: u64,
    /// When pong received it.
    pong_recv_ns: u64,
    /// When pong sent the echo.
    pong_sent_ns: u64,
}

/// Writes `words` little-endian into `out` (which is `8 × words.len()` long).
fn put_words(words: &[u64], out: &mut [u8]) {
    for (chunk, word) in out.chunks_exact_mut(8).zip(words) {
        chunk.copy_from_slice(&word.to_le_bytes());
    }
}

/// Reads exactly `N` little-endian words.
fn get_words<const N: usize>(bytes: &[u8]) -> Result<[u64; N], WireError> {
    if bytes.len() != N * 8 {
        return Err(WireError::Length {
            got: bytes.len(),
            want: N * 8,
        });
    }
    let mut words = [0u64; N];
    for (word, chunk) in words.iter_mut().zip(bytes.chunks_exact(8)) {
        let mut le = [0u8; 8];
        le.copy_from_slice(chunk);
        *word = u64::from_le_bytes(le);
    }
    Ok(words)
}

/// Two u32 in one word, the first in the low half (their repr(C) order on little-endian).
fn pair(low: u32, high: u32) -> u64 {
    u64::from(low) | (u64::from(high) << 32)
}

fn unpair(word: u64) -> (u32, u32) {
    ((word & 0xffff_ffff) as u32, (word >> 32) as u32)
}

/// Writes `header` into the first [`HEADER_LEN`] bytes of `message`.
fn encode_header(header: &Header, message: &mut [u8]) -> Result<(), WireError> {
    let got = message.len();
    let front = message.get_mut(..HEADER_LEN).ok_or(WireError::Short { got })?;
    let flags = if header.stop { FLAG_STOP } else { 0 };
    let words = [
        pair(MAGIC, flags),
        header.seq,
        header.ping_sent_ns,
        header.pong_recv_ns,
        header.pong_sent_ns,
    ];
    put_words(&words, front);
    Ok(())
}

/// Reads the [`Header`] at the front of `message`.
fn decode_header(message: &[u8]) -> Result<Header, WireError> {
    let front = message
        .get(..HEADER_LEN)
        .ok_or(WireError::Short { got: message.len() })?;
    let [first, seq, ping_sent_ns, pong_recv_ns, pong_sent_ns] = get_words::<5>(front)?;
    let (magic, flags) = unpair(first);
    if magic != MAGIC {
        return Err(WireError::Magic(magic));
    }
    Ok(Header {
        stop: flags & FLAG_STOP != 0,
        seq,
        ping_sent_ns,
        pong_recv_ns,
        pong_sent_ns,
    })
}

/// A [`StateSample`] as its 96 little-endian bytes, in field order.
fn encode_state(s: &StateSample) -> [u8; STATE_LEN] {
    let words = [
        s.seq,
        s.sampled_ns,
        s.sent_ns,
        s.motion_start_ns,
        s.state[0].to_bits(),
        s.state[1].to_bits(),
        s.state[2].to_bits(),
        s.state[3].to_bits(),
        s.applied_torque_nm.to_bits(),
        s.acting_issued_ns,
        s.acting_since_ns,
        pair(s.flags, s.reserved),
    ];
    let mut out = [0u8; STATE_LEN];
    put_words(&words, &mut out);
    out
}

fn decode_state(bytes: &[u8]) -> Result<StateSample, WireError> {
    let [
        seq,
        sampled_ns,
        sent_ns,
        motion_start_ns,
        x0,
        x1,
        x2,
        x3,
        torque,
        acting_issued_ns,
        acting_since_ns,
        tail,
    ] = get_words::<12>(bytes)?;
    let (flags, reserved) = unpair(tail);
    Ok(StateSample {
        seq,
        sampled_ns,
        sent_ns,
        motion_start_ns,
        state: [x0, x1, x2, x3].map(f64::from_bits),
        applied_torque_nm: f64::from_bits(torque),
        acting_issued_ns,
        acting_since_ns,
        flags,
        reserved,
    })
}

/// A [`TorqueSample`] as its 88 little-endian bytes, in field order.
fn encode_torque(t: &TorqueSample) -> [u8; TORQUE_LEN] {
    let words = [
        t.seq,
        t.issued_ns,
        t.acts_at_ns,
        t.sent_ns,
        t.state_seq,
        t.state_sampled_ns,
        t.torque_nm.to_bits(),
        t.u0_nm.to_bits(),
        t.u1_nm.to_bits(),
        t.s.to_bits(),
        pair(t.status, t.reserved),
    ];
    let mut out = [0u8; TORQUE_LEN];
    put_words(&words, &mut out);
    out
}

fn decode_torque(bytes: &[u8]) -> Result<TorqueSample, WireError> {
    let [
        seq,
        issued_ns,
        acts_at_ns,
        sent_ns,
        state_seq,
        state_sampled_ns,
        torque,
        u0,
        u1,
        s,
        tail,
    ] = get_words::<11>(bytes)?;
    let (status, reserved) = unpair(tail);
    Ok(TorqueSample {
        seq,
        issued_ns,
        acts_at_ns,
        sent_ns,
        state_seq,
        state_sampled_ns,
        torque_nm: f64::from_bits(torque),
        u0_nm: f64::from_bits(u0),
        u1_nm: f64::from_bits(u1),
        s: f64::from_bits(s),
        status,
        reserved,
    })
}

/// The state sample ping sends as exchange `seq` at `now_ns`.
fn ping_state(seq: u64, now_ns: u64, stop: bool) -> StateSample {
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
fn pong_torque(state: &StateSample, recv_ns: u64, sent_ns: u64) -> TorqueSample {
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
struct Times {
    /// Ping sent the message.
    ping_sent_ns: u64,
    /// Pong received it (its stamp, carried back in the echo).
    pong_recv_ns: u64,
    /// Ping received the echo.
    ping_recv_ns: u64,
}

impl Times {
    /// (one-way, round-trip), or an error when the stamps are out of order (bad peer data: the
    /// clock is shared).
    fn latencies(self) -> anyhow::Result<(u64, u64)> {
        if self.ping_sent_ns <= self.pong_recv_ns && self.pong_recv_ns <= self.ping_recv_ns {
            Ok((
                self.pong_recv_ns - self.ping_sent_ns,
                self.ping_recv_ns - self.ping_sent_ns,
            ))
        } else {
            bail!(
                "stamps out of order: sent {} ns, echoed {} ns, back {} ns",
                self.ping_sent_ns,
                self.pong_recv_ns,
                self.ping_recv_ns
            )
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The peer's command line and its line protocol.

/// The peer's arguments: `--run-id ID --scratch DIR [--cpu N|none] [--fifo P|none]`.
#[derive(Clone, Debug, PartialEq, Eq)]
struct PeerArgs {
    /// [`BenchOptions::run_id`].
    run_id: String,
    /// [`BenchOptions::scratch`].
    scratch: PathBuf,
    /// The CPU to pin to.
    cpu: Option<usize>,
    /// The SCHED_FIFO priority to run at (only when pinned).
    fifo: Option<u8>,
}

impl PeerArgs {
    fn to_args(&self) -> anyhow::Result<Vec<String>> {
        let scratch = self
            .scratch
            .to_str()
            .ok_or_else(|| anyhow!("the scratch folder {} is not UTF-8", self.scratch.display()))?;
        let or_none = |v: Option<String>| v.unwrap_or_else(|| "none".to_owned());
        Ok(vec![
            "--run-id".into(),
            self.run_id.clone(),
            "--scratch".into(),
            scratch.into(),
            "--cpu".into(),
            or_none(self.cpu.map(|c| c.to_string())),
            "--fifo".into(),
            or_none(self.fifo.map(|p| p.to_string())),
        ])
    }

    fn parse(args: &[String]) -> anyhow::Result<Self> {
        fn optional<T: std::str::FromStr>(flag: &str, value: &str) -> anyhow::Result<Option<T>> {
            if value == "none" {
                Ok(None)
            } else {
                value
                    .parse()
                    .map(Some)
                    .map_err(|_| anyhow!("{flag} {value:?} is neither a number in range nor \"none\""))
            }
        }
        let (mut run_id, mut scratch, mut cpu, mut fifo) = (None, None, None, None);
        let mut it = args.iter();
        while let Some(flag) = it.next() {
            let value = it.next().ok_or_else(|| anyhow!("{flag} needs a value"))?;
            match flag.as_str() {
                "--run-id" => run_id = Some(value.clone()),
                "--scratch" => scratch = Some(PathBuf::from(value)),
                "--cpu" => cpu = optional::<usize>(flag, value)?,
                "--fifo" => fifo = optional::<u8>(flag, value)?,
                other => bail!("unknown bench-peer argument {other:?}"),
            }
        }
        let run_id = run_id.ok_or_else(|| anyhow!("bench-peer needs --run-id"))?;
        if run_id.is_empty() {
            bail!("--run-id is empty");
        }
        let scratch = scratch.ok_or_else(|| anyhow!("bench-peer needs --scratch"))?;
        Ok(Self {
            run_id,
            scratch,
            cpu,
            fifo,
        })
    }
}

/// One session of the peer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Session {
    transport: Transport,
    payload: Payload,
    /// UDP: the port ping listens on.
    ping_port: Option<u16>,
}

/// A line from ping to the peer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PeerCommand {
    /// `session <transport> <payload> [<port>]`.
    Session(Session),
    /// `quit`.
    Quit,
}

impl PeerCommand {
    fn line(&self) -> String {
        match self {
            PeerCommand::Quit => "quit".to_owned(),
            PeerCommand::Session(s) => {
                let mut line = format!("session {} {}", s.transport.name(), s.payload.token());
                if let Some(port) = s.ping_port {
                    line.push_str(&format!(" {port}"));
                }
                line
            }
        }
    }

    fn parse(line: &str) -> anyhow::Result<Self> {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["quit"] => Ok(PeerCommand::Quit),
            ["session", transport, payload, rest @ ..] => {
                let transport =
                    Transport::parse(transport).ok_or_else(|| anyhow!("unknown transport {transport:?}"))?;
                let payload = Payload::parse_token(payload)?;
                let ping_port = match (transport, rest) {
                    (Transport::Udp, [port]) => Some(
                        port.parse()
                            .map_err(|_| anyhow!("UDP port {port:?} is not a port number"))?,
                    ),
                    (Transport::Udp, _) => bail!("a udp session needs exactly one port: {line:?}"),
                    (_, []) => None,
                    (_, _) => bail!("trailing words in {line:?}"),
                };
                Ok(PeerCommand::Session(Session {
                    transport,
                    payload,
                    ping_port,
                }))
            }
            _ => bail!("unknown command {line:?}"),
        }
    }
}

/// A line from the peer to ping.
#[derive(Clone, Debug, PartialEq, Eq)]
enum PeerReply {
    /// `hello <conditions>`: started, with its scheduling.
    Hello(String),
    /// `ready [<port>]`: the session's endpoint is up (UDP: on this port).
    Ready(Option<u16>),
    /// `done <n>`: the session ended after echoing n messages.
    Done(u64),
    /// `error <why>`.
    Error(String),
}

impl PeerReply {
    fn line(&self) -> String {
        let one_line = |s: &str| s.replace(['\n', '\r'], " ");
        match self {
            PeerReply::Hello(label) => format!("hello {}", one_line(label)),
            PeerReply::Ready(None) => "ready".to_owned(),
            PeerReply::Ready(Some(port)) => format!("ready {port}"),
            PeerReply::Done(n) => format!("done {n}"),
            PeerReply::Error(why) => format!("error {}", one_line(why)),
        }
    }

    fn parse(line: &str) -> anyhow::Result<Self> {
        let (word, rest) = line.trim_end().split_once(' ').unwrap_or((line.trim_end(), ""));
        match word {
            "hello" => Ok(PeerReply::Hello(rest.to_owned())),
            "ready" if rest.is_empty() => Ok(PeerReply::Ready(None)),
            "ready" => Ok(PeerReply::Ready(Some(
                rest.parse().map_err(|_| anyhow!("bad port in {line:?}"))?,
            ))),
            "done" => Ok(PeerReply::Done(
                rest.parse().map_err(|_| anyhow!("bad count in {line:?}"))?,
            )),
            "error" => Ok(PeerReply::Error(rest.to_owned())),
            _ => bail!("not a peer reply: {line:?}"),
        }
    }
}

/// `fifo80 cpu1`, `other cpu1`, `other`: what a side was granted.
fn rt_label(fifo: Option<u8>, cpu: Option<usize>) -> String {
    let policy = fifo.map_or_else(|| "other".to_owned(), |p| format!("fifo{p}"));
    match cpu {
        Some(cpu) => format!("{policy} cpu{cpu}"),
        None => policy,
    }
}

/// Pins the calling thread to `cpu` (and asks for `/dev/cpu_dma_latency` 0), then, only if that
/// was granted, raises it to SCHED_FIFO `fifo`: a busy-polling real-time thread that may share a
/// CPU with its peer could starve it. Returns the [`rt_label`] of what was granted, and whether
/// the PM QoS request is held (system-wide: it keeps every CPU out of deep idle states, which
/// decides the cost of every blocking wake-up: about 6 µs with it on this VM, 35 µs without).
fn apply_rt(cpu: Option<usize>, fifo: Option<u8>) -> (String, bool) {
    let pinning = rt_setup::apply(&RtRequest {
        fifo_priority: None,
        cpu,
        lock_memory: false,
        cpu_dma_latency_us: Some(0),
    });
    let pinned = cpu.filter(|_| pinning.affinity.is_granted());
    let fifo = match (fifo, pinned) {
        (Some(priority), Some(_)) => rt_setup::apply(&RtRequest {
            fifo_priority: Some(priority),
            ..RtRequest::NONE
        })
        .fifo
        .is_granted()
        .then_some(priority),
        (Some(_), None) => {
            tracing::warn!(
                "not pinned to a CPU, so staying at SCHED_OTHER (a busy-polling SCHED_FIFO thread could starve its peer)"
            );
            None
        }
        (None, _) => None,
    };
    (rt_label(fifo, pinned), pinning.cpu_dma_latency.is_granted())
}

/// The conditions every series of a run shares.
fn shared_conditions(ping: &str, pong: &str, pm_qos: bool, rounds: u64) -> String {
    let pm_qos = if pm_qos {
        "cpu_dma_latency 0 µs held"
    } else {
        "cpu_dma_latency not held (deep idle allowed)"
    };
    format!("{ping}↔{pong}; {pm_qos}; {rounds} interleaved rounds")
}

/// The peer's parent, checked while waiting: the peer exits soon after the benchmark dies.
#[derive(Clone, Copy, Debug)]
struct Watch {
    parent: Option<u32>,
}

impl Watch {
    const NONE: Watch = Watch { parent: None };

    fn check(self) -> anyhow::Result<()> {
        match self.parent {
            Some(parent) if std::os::unix::process::parent_id() != parent => {
                bail!("the benchmark process (pid {parent}) is gone")
            }
            _ => Ok(()),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Sockets.

/// A connected datagram socket.
enum Socket {
    Unix(UnixDatagram),
    Udp(UdpSocket),
}

impl Socket {
    fn send(&self, bytes: &[u8]) -> std::io::Result<usize> {
        match self {
            Socket::Unix(s) => s.send(bytes),
            Socket::Udp(s) => s.send(bytes),
        }
    }

    fn recv(&self, buf: &mut [u8]) -> std::io::Result<usize> {
        match self {
            Socket::Unix(s) => s.recv(buf),
            Socket::Udp(s) => s.recv(buf),
        }
    }

    fn set_read_timeout(&self, timeout: Duration) -> std::io::Result<()> {
        match self {
            Socket::Unix(s) => s.set_read_timeout(Some(timeout)),
            Socket::Udp(s) => s.set_read_timeout(Some(timeout)),
        }
    }
}

/// One side of a socket session: the socket, its receive buffer, and a message to send.
struct SocketLink {
    socket: Socket,
    /// UDP: messages above the datagram limit go in fragments.
    fragmented: bool,
    /// Receive buffer, a little longer than any message, so that a longer one shows.
    buf: Vec<u8>,
    /// The outgoing byte message (byte payloads).
    out: Vec<u8>,
    payload: Payload,
}

impl SocketLink {
    fn new(socket: Socket, payload: Payload) -> anyhow::Result<Self> {
        socket
            .set_read_timeout(WAIT_SLICE)
            .context("cannot set the socket's receive timeout")?;
        let fragmented = matches!(socket, Socket::Udp(_));
        let longest = payload.request_len().max(payload.reply_len());
        Ok(Self {
            socket,
            fragmented,
            buf: vec![0; longest + 64],
            out: filler(payload.request_len()),
            payload,
        })
    }

    fn send_message(&self, bytes: &[u8]) -> anyhow::Result<()> {
        let send = |chunk: &[u8]| -> anyhow::Result<()> {
            let n = self.socket.send(chunk).context("send failed")?;
            if n != chunk.len() {
                bail!("sent {n} of {} bytes", chunk.len());
            }
            Ok(())
        };
        if self.fragmented && bytes.len() > UDP_MAX_DATAGRAM {
            bytes.chunks(UDP_FRAGMENT).try_for_each(send)
        } else {
            send(bytes)
        }
    }

    /// Receives one message of `expected` bytes into `buf`, by `deadline_ns`.
    fn recv_message(&mut self, expected: usize, deadline_ns: u64, watch: Watch) -> anyhow::Result<usize> {
        let mut got = 0;
        loop {
            let space = self.buf.get_mut(got..).unwrap_or_default();
            if space.is_empty() {
                bail!("a message longer than {expected} bytes");
            }
            match self.socket.recv(space) {
                Ok(n) => {
                    got += n;
                    let complete = !self.fragmented || expected <= UDP_MAX_DATAGRAM || got >= expected;
                    if complete || n == 0 {
                        break;
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                    ) =>
                {
                    if monotonic_now_ns() >= deadline_ns {
                        bail!("nothing received for {} s", RECEIVE_TIMEOUT_NS / 1_000_000_000);
                    }
                    watch.check()?;
                }
                Err(e) => return Err(e).context("receive failed"),
            }
        }
        if got != expected {
            return Err(WireError::Length { got, want: expected }.into());
        }
        Ok(got)
    }
}

/// A byte message of `len` bytes: a pattern after room for the header.
fn filler(len: usize) -> Vec<u8> {
    (0..len).map(|i| (i % 251) as u8).collect()
}

// ---------------------------------------------------------------------------------------------
// iceoryx2.

/// The iceoryx2 configuration of this group: its own prefix and root path.
fn ice_config(run_id: &str) -> anyhow::Result<Config> {
    let mut config = Config::default();
    let prefix = ice_prefix(run_id);
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|e| anyhow!("run id {run_id:?} gives no valid prefix: {e:?}"))?;
    let root = ice_root(run_id);
    let root = IcePath::new(root.as_bytes()).map_err(|e| anyhow!("run id {run_id:?} gives no valid root: {e:?}"))?;
    config.global.set_root_path(&root);
    Ok(config)
}

/// One side's iceoryx2 node.
struct Ice {
    node: Node<ipc::Service>,
    run_id: String,
}

impl Ice {
    fn create(run_id: &str, side: &str) -> anyhow::Result<Self> {
        let config = ice_config(run_id)?;
        let name = format!("twip-bench-{}-{side}", sanitize(run_id));
        let name = NodeName::new(&name).map_err(|e| anyhow!("node name {name:?}: {e:?}"))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| anyhow!("cannot create the iceoryx2 node of the {side} side: {e:?}"))?;
        Ok(Self {
            node,
            run_id: run_id.to_owned(),
        })
    }

    fn name(&self, session: &Session, direction: &str) -> anyhow::Result<ServiceName> {
        let name = service_name(&self.run_id, session.transport, session.payload, direction);
        ServiceName::new(&name).map_err(|e| anyhow!("service name {name:?}: {e:?}"))
    }

    /// A typed publish–subscribe service; both sides ask for the same QoS.
    fn typed<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        session: &Session,
        direction: &str,
    ) -> anyhow::Result<pubsub_factory::PortFactory<ipc::Service, T, ()>> {
        let name = self.name(session, direction)?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<T>()
            .max_publishers(1)
            .max_subscribers(1)
            .max_nodes(2)
            .history_size(0)
            .subscriber_max_buffer_size(4)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| anyhow!("cannot open or create service {name:?}: {e:?}"))
    }

    /// A `[u8]` publish–subscribe service; both sides ask for the same QoS.
    fn bytes(
        &self,
        session: &Session,
        direction: &str,
    ) -> anyhow::Result<pubsub_factory::PortFactory<ipc::Service, [u8], ()>> {
        let name = self.name(session, direction)?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .max_publishers(1)
            .max_subscribers(1)
            .max_nodes(2)
            .history_size(0)
            .subscriber_max_buffer_size(4)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| anyhow!("cannot open or create service {name:?}: {e:?}"))
    }

    fn event(&self, session: &Session, direction: &str) -> anyhow::Result<event_factory::PortFactory<ipc::Service>> {
        let name = self.name(session, direction)?;
        self.node
            .service_builder(&name)
            .event()
            .max_notifiers(1)
            .max_listeners(1)
            .max_nodes(2)
            .open_or_create()
            .map_err(|e| anyhow!("cannot open or create event service {name:?}: {e:?}"))
    }

    /// How the receiver of `session` waits: busy polling, or a listener on `wait_on` with a
    /// notifier on `notify_on`.
    fn wake(&self, session: &Session, notify_on: &str, wait_on: &str) -> anyhow::Result<Wake> {
        if session.transport == Transport::IceoryxPoll {
            return Ok(Wake::Poll);
        }
        let notifier = self
            .event(session, notify_on)?
            .notifier_builder()
            .create()
            .map_err(|e| anyhow!("cannot create a notifier: {e:?}"))?;
        let listener = self
            .event(session, wait_on)?
            .listener_builder()
            .create()
            .map_err(|e| anyhow!("cannot create a listener: {e:?}"))?;
        Ok(Wake::Event(Box::new(EventPorts { notifier, listener })))
    }
}

/// How an iceoryx2 receiver learns that a sample is there.
enum Wake {
    /// Busy-polling `receive()`.
    Poll,
    /// Blocking on the peer's notification (boxed: the ports are large).
    Event(Box<EventPorts>),
}

/// The event ports of one side: it notifies on one service and listens on the other.
struct EventPorts {
    notifier: Notifier<ipc::Service>,
    listener: Listener<ipc::Service>,
}

impl Wake {
    /// Tells the peer that a sample was sent.
    fn notify(&self) -> anyhow::Result<()> {
        if let Wake::Event(ports) = self {
            ports.notifier.notify().map_err(|e| anyhow!("notify failed: {e:?}"))?;
        }
        Ok(())
    }

    /// Calls `attempt` until it gives something, waiting between calls, until `deadline_ns`.
    fn wait_for<R>(
        &self,
        deadline_ns: u64,
        watch: Watch,
        mut attempt: impl FnMut() -> anyhow::Result<Option<R>>,
    ) -> anyhow::Result<R> {
        let expired = || anyhow!("nothing received for {} s", RECEIVE_TIMEOUT_NS / 1_000_000_000);
        match self {
            Wake::Poll => {
                let mut spins: u32 = 0;
                loop {
                    if let Some(r) = attempt()? {
                        return Ok(r);
                    }
                    spins = spins.wrapping_add(1);
                    if spins.is_multiple_of(4096) {
                        if monotonic_now_ns() >= deadline_ns {
                            return Err(expired());
                        }
                        watch.check()?;
                    }
                    std::hint::spin_loop();
                }
            }
            Wake::Event(ports) => loop {
                if let Some(r) = attempt()? {
                    return Ok(r);
                }
                let now = monotonic_now_ns();
                if now >= deadline_ns {
                    return Err(expired());
                }
                watch.check()?;
                let slice = Duration::from_nanos(deadline_ns - now).min(WAIT_SLICE);
                match ports.listener.timed_wait(|_| {}, slice) {
                    Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                    Err(e) => bail!("listener wait failed: {e:?}"),
                }
            },
        }
    }
}

type BytesPub = Publisher<ipc::Service, [u8], ()>;
type BytesSub = Subscriber<ipc::Service, [u8], ()>;

/// Sends `message` as one `[u8]` sample of its length.
fn publish_bytes(publisher: &BytesPub, message: &[u8]) -> anyhow::Result<()> {
    let sample = publisher
        .loan_slice_uninit(message.len())
        .map_err(|e| anyhow!("loan failed: {e:?}"))?
        .write_from_slice(message);
    sample.send().map_err(|e| anyhow!("send failed: {e:?}"))?;
    Ok(())
}

fn receive_err(e: impl Debug) -> anyhow::Error {
    anyhow!("receive failed: {e:?}")
}

// ---------------------------------------------------------------------------------------------
// The ping side.

/// Ping's end of a session.
trait PingSide {
    /// Sends exchange `seq` and waits for its echo.
    fn exchange(&mut self, seq: u64) -> anyhow::Result<Times>;
    /// Sends the stop message.
    fn stop(&mut self) -> anyhow::Result<()>;
}

impl PingSide for SocketLink {
    fn exchange(&mut self, seq: u64) -> anyhow::Result<Times> {
        let ping_sent_ns = monotonic_now_ns();
        let deadline = ping_sent_ns + RECEIVE_TIMEOUT_NS;
        match self.payload {
            Payload::Rig => {
                self.send_message(&encode_state(&ping_state(seq, ping_sent_ns, false)))?;
                loop {
                    let n = self.recv_message(TORQUE_LEN, deadline, Watch::NONE)?;
                    let ping_recv_ns = monotonic_now_ns();
                    let torque = decode_torque(self.buf.get(..n).unwrap_or_default())?;
                    if torque.state_seq == seq && torque.state_sampled_ns == ping_sent_ns {
                        return Ok(Times {
                            ping_sent_ns,
                            pong_recv_ns: torque.issued_ns,
                            ping_recv_ns,
                        });
                    }
                }
            }
            Payload::Bytes(size) => {
                let header = Header {
                    seq,
                    ping_sent_ns,
                    ..Header::default()
                };
                encode_header(&header, &mut self.out)?;
                self.send_message(&self.out)?;
                loop {
                    let n = self.recv_message(size, deadline, Watch::NONE)?;
                    let ping_recv_ns = monotonic_now_ns();
                    let echo = decode_header(self.buf.get(..n).unwrap_or_default())?;
                    if echo.seq == seq && echo.ping_sent_ns == ping_sent_ns {
                        return Ok(Times {
                            ping_sent_ns,
                            pong_recv_ns: echo.pong_recv_ns,
                            ping_recv_ns,
                        });
                    }
                }
            }
        }
    }

    fn stop(&mut self) -> anyhow::Result<()> {
        match self.payload {
            Payload::Rig => self.send_message(&encode_state(&ping_state(u64::MAX, monotonic_now_ns(), true))),
            Payload::Bytes(_) => {
                let header = Header {
                    stop: true,
                    seq: u64::MAX,
                    ..Header::default()
                };
                encode_header(&header, &mut self.out)?;
                self.send_message(&self.out)
            }
        }
    }
}

/// Ping over iceoryx2 with the rig's samples.
struct IceRigPing {
    publisher: Publisher<ipc::Service, StateSample, ()>,
    subscriber: Subscriber<ipc::Service, TorqueSample, ()>,
    wake: Wake,
}

impl PingSide for IceRigPing {
    fn exchange(&mut self, seq: u64) -> anyhow::Result<Times> {
        let ping_sent_ns = monotonic_now_ns();
        self.publisher
            .send_copy(ping_state(seq, ping_sent_ns, false))
            .map_err(|e| anyhow!("send failed: {e:?}"))?;
        self.wake.notify()?;
        let deadline = ping_sent_ns + RECEIVE_TIMEOUT_NS;
        loop {
            let torque = self.wake.wait_for(deadline, Watch::NONE, || {
                self.subscriber.receive().map(|s| s.map(|s| *s)).map_err(receive_err)
            })?;
            let ping_recv_ns = monotonic_now_ns();
            if torque.state_seq == seq && torque.state_sampled_ns == ping_sent_ns {
                return Ok(Times {
                    ping_sent_ns,
                    pong_recv_ns: torque.issued_ns,
                    ping_recv_ns,
                });
            }
        }
    }

    fn stop(&mut self) -> anyhow::Result<()> {
        self.publisher
            .send_copy(ping_state(u64::MAX, monotonic_now_ns(), true))
            .map_err(|e| anyhow!("send failed: {e:?}"))?;
        self.wake.notify()
    }
}

/// Ping over iceoryx2 with byte messages.
struct IceBytesPing {
    publisher: BytesPub,
    subscriber: BytesSub,
    wake: Wake,
    out: Vec<u8>,
}

impl PingSide for IceBytesPing {
    fn exchange(&mut self, seq: u64) -> anyhow::Result<Times> {
        let ping_sent_ns = monotonic_now_ns();
        let header = Header {
            seq,
            ping_sent_ns,
            ..Header::default()
        };
        encode_header(&header, &mut self.out)?;
        publish_bytes(&self.publisher, &self.out)?;
        self.wake.notify()?;
        let deadline = ping_sent_ns + RECEIVE_TIMEOUT_NS;
        loop {
            let sample = self
                .wake
                .wait_for(deadline, Watch::NONE, || self.subscriber.receive().map_err(receive_err))?;
            let ping_recv_ns = monotonic_now_ns();
            let message = sample.payload();
            if message.len() != self.out.len() {
                return Err(WireError::Length {
                    got: message.len(),
                    want: self.out.len(),
                }
                .into());
            }
            let echo = decode_header(message)?;
            if echo.seq == seq && echo.ping_sent_ns == ping_sent_ns {
                return Ok(Times {
                    ping_sent_ns,
                    pong_recv_ns: echo.pong_recv_ns,
                    ping_recv_ns,
                });
            }
        }
    }

    fn stop(&mut self) -> anyhow::Result<()> {
        let header = Header {
            stop: true,
            seq: u64::MAX,
            ..Header::default()
        };
        encode_header(&header, &mut self.out)?;
        publish_bytes(&self.publisher, &self.out)?;
        self.wake.notify()
    }
}

/// The peer process, killed and reaped when dropped unless it has exited.
struct Peer {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: mpsc::Receiver<String>,
    reader: Option<JoinHandle<()>>,
}

impl Peer {
    fn spawn(exe: &Path, args: &PeerArgs) -> anyhow::Result<Self> {
        let mut child = Command::new(exe)
            .arg("bench-peer")
            .args(args.to_args()?)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("cannot start the benchmark peer {} bench-peer", exe.display()))?;
        let (stdin, stdout) = (child.stdin.take(), child.stdout.take());
        let (tx, lines) = mpsc::channel();
        let reader = stdout.map(|stdout| {
            std::thread::Builder::new()
                .name("bench-peer-stdout".into())
                .spawn(move || {
                    for line in BufReader::new(stdout).lines() {
                        let Ok(line) = line else { break };
                        if tx.send(line).is_err() {
                            break;
                        }
                    }
                })
        });
        let mut peer = Self {
            child,
            stdin,
            lines,
            reader: None,
        };
        match reader {
            Some(Ok(handle)) => peer.reader = Some(handle),
            Some(Err(e)) => return Err(e).context("cannot start the thread reading the peer"),
            None => bail!("the peer's stdout is not piped"),
        }
        if peer.stdin.is_none() {
            bail!("the peer's stdin is not piped");
        }
        Ok(peer)
    }

    fn send(&mut self, command: &PeerCommand) -> anyhow::Result<()> {
        let stdin = self
            .stdin
            .as_mut()
            .ok_or_else(|| anyhow!("the peer's stdin is closed"))?;
        writeln!(stdin, "{}", command.line())
            .and_then(|()| stdin.flush())
            .context("cannot write to the benchmark peer")
    }

    /// The next reply, skipping lines that are not replies.
    fn reply(&mut self, timeout: Duration) -> anyhow::Result<PeerReply> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => match PeerReply::parse(&line) {
                    Ok(reply) => return Ok(reply),
                    Err(e) => tracing::warn!("benchmark peer: {e}"),
                },
                Err(mpsc::RecvTimeoutError::Timeout) => bail!("the benchmark peer did not answer within {timeout:?}"),
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    let status = self
                        .child
                        .wait()
                        .map(|s| s.to_string())
                        .unwrap_or_else(|e| e.to_string());
                    bail!("the benchmark peer exited ({status})")
                }
            }
        }
    }

    /// Expects `ready` (with a port for UDP).
    fn ready(&mut self) -> anyhow::Result<Option<u16>> {
        match self.reply(CONTROL_TIMEOUT)? {
            PeerReply::Ready(port) => Ok(port),
            PeerReply::Error(why) => bail!("the benchmark peer failed: {why}"),
            other => bail!("the benchmark peer said {:?} instead of ready", other.line()),
        }
    }

    /// Asks the peer to quit and reaps it (killing it if it does not exit in time).
    fn finish(mut self) -> anyhow::Result<()> {
        self.send(&PeerCommand::Quit)?;
        self.stdin = None;
        let deadline = std::time::Instant::now() + EXIT_TIMEOUT;
        loop {
            if let Some(status) = self.child.try_wait().context("cannot reap the benchmark peer")? {
                if !status.success() {
                    bail!("the benchmark peer exited with {status}");
                }
                return Ok(());
            }
            if std::time::Instant::now() >= deadline {
                bail!("the benchmark peer did not exit within {EXIT_TIMEOUT:?} of quit; killed");
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        self.stdin = None;
        if !matches!(self.child.try_wait(), Ok(Some(_))) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        if let Some(reader) = self.reader.take() {
            let _ = reader.join();
        }
    }
}

/// Removes a file when dropped (socket paths).
struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Binds a Unix datagram socket at `path`, replacing a stale socket file.
fn bind_unix(path: &Path) -> anyhow::Result<(UnixDatagram, RemoveOnDrop)> {
    let _ = std::fs::remove_file(path);
    let socket =
        UnixDatagram::bind(path).with_context(|| format!("cannot bind a Unix socket at {}", path.display()))?;
    Ok((socket, RemoveOnDrop(path.to_owned())))
}

/// Runs one session on ping's side: opens it, `WARMUP + count` exchanges, stops it.
fn measure(
    peer: &mut Peer,
    ice: &Ice,
    opts: &BenchOptions,
    session: Session,
    count: u64,
    pace_ns: u64,
) -> anyhow::Result<(LatencyStats, LatencyStats)> {
    let mut _socket_file = None;
    let mut side: Box<dyn PingSide> = match (session.transport, session.payload) {
        (Transport::Uds, payload) => {
            let (socket, file) = bind_unix(&socket_path(&opts.scratch, &opts.run_id, payload, "ping"))?;
            _socket_file = Some(file);
            peer.send(&PeerCommand::Session(session))?;
            peer.ready()?;
            let pong = socket_path(&opts.scratch, &opts.run_id, payload, "pong");
            socket
                .connect(&pong)
                .with_context(|| format!("cannot connect to {}", pong.display()))?;
            Box::new(SocketLink::new(Socket::Unix(socket), payload)?)
        }
        (Transport::Udp, payload) => {
            let socket = UdpSocket::bind("127.0.0.1:0").context("cannot bind a UDP socket on 127.0.0.1")?;
            let port = socket.local_addr().context("UDP socket without an address")?.port();
            peer.send(&PeerCommand::Session(Session {
                ping_port: Some(port),
                ..session
            }))?;
            let pong_port = peer.ready()?.ok_or_else(|| anyhow!("the peer gave no UDP port"))?;
            socket
                .connect(("127.0.0.1", pong_port))
                .with_context(|| format!("cannot connect to 127.0.0.1:{pong_port}"))?;
            Box::new(SocketLink::new(Socket::Udp(socket), payload)?)
        }
        (_, Payload::Rig) => {
            let side = IceRigPing {
                publisher: ice
                    .typed::<StateSample>(&session, "ping")?
                    .publisher_builder()
                    .create()
                    .map_err(|e| anyhow!("cannot create a publisher: {e:?}"))?,
                subscriber: ice
                    .typed::<TorqueSample>(&session, "pong")?
                    .subscriber_builder()
                    .create()
                    .map_err(|e| anyhow!("cannot create a subscriber: {e:?}"))?,
                wake: ice.wake(&session, "ping-wake", "pong-wake")?,
            };
            peer.send(&PeerCommand::Session(session))?;
            peer.ready()?;
            Box::new(side)
        }
        (_, Payload::Bytes(size)) => {
            let side = IceBytesPing {
                publisher: ice
                    .bytes(&session, "ping")?
                    .publisher_builder()
                    .initial_max_slice_len(size)
                    .create()
                    .map_err(|e| anyhow!("cannot create a publisher: {e:?}"))?,
                subscriber: ice
                    .bytes(&session, "pong")?
                    .subscriber_builder()
                    .create()
                    .map_err(|e| anyhow!("cannot create a subscriber: {e:?}"))?,
                wake: ice.wake(&session, "ping-wake", "pong-wake")?,
                out: filler(size),
            };
            peer.send(&PeerCommand::Session(session))?;
            peer.ready()?;
            Box::new(side)
        }
    };
    let mut one_way = LatencyStats::new();
    let mut round_trip = LatencyStats::new();
    let paced_from = monotonic_now_ns();
    for seq in 0..WARMUP + count {
        if pace_ns > 0 {
            twip_runtime::sleep_until_ns(paced_from + (seq + 1) * pace_ns);
        }
        let (ow, rt) = side.exchange(seq)?.latencies()?;
        if seq >= WARMUP {
            one_way.record(ow);
            round_trip.record(rt);
        }
    }
    side.stop()?;
    match peer.reply(CONTROL_TIMEOUT)? {
        PeerReply::Done(n) if n == WARMUP + count => {}
        PeerReply::Done(n) => tracing::warn!("the benchmark peer echoed {n} messages, not {}", WARMUP + count),
        PeerReply::Error(why) => tracing::warn!("the benchmark peer ended the session with an error: {why}"),
        other => bail!("the benchmark peer said {:?} instead of done", other.line()),
    }
    Ok((one_way, round_trip))
}

/// The series of one payload: every transport's two metrics, each against the baseline's.
fn assemble(conditions: &str, payload: Payload, measured: &[(Transport, StatsSummary, StatsSummary)]) -> Vec<Series> {
    let make = |transport: Transport, metric: &str, summary: &StatsSummary| {
        let mut s = Series::from_summary(series_name(transport, metric, payload), "transport", metric, summary);
        s.transport = transport.name().to_owned();
        s.payload_bytes = payload.request_len() as u64;
        s.rate_hz = 0.0;
        s.conditions = format!("{conditions}; {}", transport.describe(payload));
        s
    };
    let mut out = Vec::new();
    for (m, metric) in METRICS.iter().enumerate() {
        let pick = |(_, ow, rt): &(Transport, StatsSummary, StatsSummary)| if m == 0 { *ow } else { *rt };
        let baseline = measured
            .iter()
            .find(|(t, _, _)| *t == Transport::BASELINE)
            .map(|entry| make(Transport::BASELINE, metric, &pick(entry)));
        for entry in measured {
            let series = make(entry.0, metric, &pick(entry));
            out.push(match &baseline {
                Some(b) if entry.0 != Transport::BASELINE => series.against(b),
                _ => series,
            });
        }
    }
    out
}

/// Ping's thread: pins itself, drives the peer through every session, returns the series.
fn ping_main(opts: &BenchOptions, mut peer: Peer, plan: &[(Payload, u64)]) -> anyhow::Result<Vec<Series>> {
    let (ping_label, pm_qos) = apply_rt(Some(PING_CPU), Some(PING_FIFO));
    let pong_label = match peer.reply(CONTROL_TIMEOUT)? {
        PeerReply::Hello(label) => label,
        other => bail!("the benchmark peer said {:?} instead of hello", other.line()),
    };
    let rounds = rounds(opts.quick);
    let conditions = shared_conditions(&ping_label, &pong_label, pm_qos, rounds);
    let ice = Ice::create(&opts.run_id, "ping")?;
    let mut series = Vec::new();
    for &(payload, count) in plan {
        let mut stats = Transport::ALL.map(|t| (t, LatencyStats::new(), LatencyStats::new()));
        // The transports take turns, each round in a rotated order, so that a drift of the
        // machine (frequency, host scheduling) is shared by a transport and its baseline.
        for (round, share) in split(count, rounds).into_iter().enumerate() {
            for k in 0..stats.len() {
                let (transport, one_way, round_trip) = &mut stats[(round + k) % Transport::ALL.len()];
                let session = Session {
                    transport: *transport,
                    payload,
                    ping_port: None,
                };
                let (ow, rt) = measure(&mut peer, &ice, opts, session, share, 0)
                    .with_context(|| format!("transport benchmark {} with {}", transport.name(), payload.label()))?;
                one_way.merge(&ow);
                round_trip.merge(&rt);
            }
        }
        let measured: Vec<_> = stats
            .iter()
            .map(|(t, ow, rt)| (*t, ow.summary(), rt.summary()))
            .collect();
        series.extend(assemble(&conditions, payload, &measured));
    }
    series.extend(paced_event_series(&mut peer, &ice, opts, &conditions, &series)?);
    peer.finish()?;
    drop(ice);
    Ok(series)
}

/// The rig's sample over iceoryx2 with an event wake-up, one exchange per millisecond as the
/// rig sends them, against the same exchanges back to back: what a wake-up costs a receiver
/// asleep for most of a millisecond (on a VM, its halted vCPU is woken through the host). The
/// rig's event-woken controller sleeps only `controller.wake_lead_s` before each sample, which
/// keeps it nearer the back-to-back figure.
fn paced_event_series(
    peer: &mut Peer,
    ice: &Ice,
    opts: &BenchOptions,
    conditions: &str,
    back_to_back: &[Series],
) -> anyhow::Result<Vec<Series>> {
    let count = if opts.quick { 200 } else { 5_000 };
    let session = Session {
        transport: Transport::IceoryxEvent,
        payload: Payload::Rig,
        ping_port: None,
    };
    let (one_way, _) = measure(peer, ice, opts, session, count, PACED_PERIOD_NS)
        .context("transport benchmark iceoryx2-event paced at 1 kHz")?;
    let mut s = Series::from_summary(
        series_name(Transport::IceoryxEvent, PACED_METRIC, Payload::Rig),
        "transport",
        PACED_METRIC,
        &one_way.summary(),
    );
    s.transport = Transport::IceoryxEvent.name().to_owned();
    s.payload_bytes = Payload::Rig.request_len() as u64;
    s.rate_hz = 1e9 / PACED_PERIOD_NS as f64;
    s.conditions = format!(
        "{conditions}; {}; one exchange per {} ms",
        Transport::IceoryxEvent.describe(Payload::Rig),
        PACED_PERIOD_NS / 1_000_000
    );
    let unpaced = series_name(Transport::IceoryxEvent, "one-way", Payload::Rig);
    Ok(vec![match back_to_back.iter().find(|b| b.name == unpaced) {
        Some(b) => s.against(b),
        None => s,
    }])
}

/// The pace of [`paced_event_series`]: the rig's 1 kHz.
const PACED_PERIOD_NS: u64 = 1_000_000;
/// Its metric in the series name: `transport/iceoryx2-event/one-way-1kHz/state-96B`.
pub const PACED_METRIC: &str = "one-way-1kHz";

/// Removes what this group left: iceoryx2's shared memory and root path, the socket files.
fn cleanup(run_id: &str, scratch: &Path) {
    let prefix = ice_prefix(run_id);
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for entry in entries.flatten() {
            if entry.file_name().to_string_lossy().starts_with(&prefix) {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
    let _ = std::fs::remove_dir_all(ice_root(run_id));
    let sockets = format!("{}-", sanitize(run_id));
    if let Ok(entries) = std::fs::read_dir(scratch) {
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with(&sockets) && name.ends_with(".sock") {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
}

/// Runs the transport benchmarks: for every payload (the rig's state/torque samples, then 64 B …
/// 64 KiB; 64 B and 4 KiB in quick mode), the one-way and round-trip latency of iceoryx2 (busy
/// polling and event wake-up), UDP and Unix domain sockets (the baseline) between this process
/// and a `bench-peer`.
pub fn run(opts: &BenchOptions) -> anyhow::Result<Vec<Series>> {
    std::fs::create_dir_all(&opts.scratch).with_context(|| format!("cannot create {}", opts.scratch.display()))?;
    let plan = plan(opts.quick);
    let peer_args = PeerArgs {
        run_id: opts.run_id.clone(),
        scratch: opts.scratch.clone(),
        cpu: Some(PONG_CPU),
        fifo: Some(PONG_FIFO),
    };
    // Started before ping raises its own scheduling, so that the peer inherits none of it.
    let peer = Peer::spawn(&opts.exe, &peer_args)?;
    let thread_opts = opts.clone();
    // A thread of its own: its pinning and priority end with it.
    let result = std::thread::Builder::new()
        .name("bench-transport".into())
        .spawn(move || ping_main(&thread_opts, peer, &plan))
        .context("cannot start the transport benchmark thread")
        .and_then(|handle| {
            handle
                .join()
                .unwrap_or_else(|_| Err(anyhow!("the transport benchmark thread panicked")))
        });
    cleanup(&opts.run_id, &opts.scratch);
    result
}

// ---------------------------------------------------------------------------------------------
// The pong side.

/// Pong's end of a session.
trait PongSide {
    /// Waits for one message and echoes it; false for the stop message.
    fn echo(&mut self, watch: Watch) -> anyhow::Result<bool>;
}

impl PongSide for SocketLink {
    fn echo(&mut self, watch: Watch) -> anyhow::Result<bool> {
        let deadline = monotonic_now_ns() + RECEIVE_TIMEOUT_NS;
        match self.payload {
            Payload::Rig => {
                let n = self.recv_message(STATE_LEN, deadline, watch)?;
                let recv_ns = monotonic_now_ns();
                let state = decode_state(self.buf.get(..n).unwrap_or_default())?;
                if state.flags & STATE_STOP != 0 {
                    return Ok(false);
                }
                let torque = pong_torque(&state, recv_ns, monotonic_now_ns());
                self.send_message(&encode_torque(&torque))?;
            }
            Payload::Bytes(size) => {
                let n = self.recv_message(size, deadline, watch)?;
                let recv_ns = monotonic_now_ns();
                let message = self.buf.get_mut(..n).unwrap_or_default();
                let header = decode_header(message)?;
                if header.stop {
                    return Ok(false);
                }
                let echo = Header {
                    pong_recv_ns: recv_ns,
                    pong_sent_ns: monotonic_now_ns(),
                    ..header
                };
                encode_header(&echo, message)?;
                self.send_message(self.buf.get(..n).unwrap_or_default())?;
            }
        }
        Ok(true)
    }
}

/// Pong over iceoryx2 with the rig's samples.
struct IceRigPong {
    subscriber: Subscriber<ipc::Service, StateSample, ()>,
    publisher: Publisher<ipc::Service, TorqueSample, ()>,
    wake: Wake,
}

impl PongSide for IceRigPong {
    fn echo(&mut self, watch: Watch) -> anyhow::Result<bool> {
        let deadline = monotonic_now_ns() + RECEIVE_TIMEOUT_NS;
        let state = self.wake.wait_for(deadline, watch, || {
            self.subscriber.receive().map(|s| s.map(|s| *s)).map_err(receive_err)
        })?;
        let recv_ns = monotonic_now_ns();
        if state.flags & STATE_STOP != 0 {
            return Ok(false);
        }
        let torque = pong_torque(&state, recv_ns, monotonic_now_ns());
        self.publisher
            .send_copy(torque)
            .map_err(|e| anyhow!("send failed: {e:?}"))?;
        self.wake.notify()?;
        Ok(true)
    }
}

/// Pong over iceoryx2 with byte messages.
struct IceBytesPong {
    subscriber: BytesSub,
    publisher: BytesPub,
    wake: Wake,
    size: usize,
}

impl PongSide for IceBytesPong {
    fn echo(&mut self, watch: Watch) -> anyhow::Result<bool> {
        let deadline = monotonic_now_ns() + RECEIVE_TIMEOUT_NS;
        let sample = self
            .wake
            .wait_for(deadline, watch, || self.subscriber.receive().map_err(receive_err))?;
        let recv_ns = monotonic_now_ns();
        let message = sample.payload();
        if message.len() != self.size {
            return Err(WireError::Length {
                got: message.len(),
                want: self.size,
            }
            .into());
        }
        let header = decode_header(message)?;
        if header.stop {
            return Ok(false);
        }
        let echo = Header {
            pong_recv_ns: recv_ns,
            pong_sent_ns: monotonic_now_ns(),
            ..header
        };
        let mut reply = self
            .publisher
            .loan_slice_uninit(message.len())
            .map_err(|e| anyhow!("loan failed: {e:?}"))?
            .write_from_slice(message);
        encode_header(&echo, reply.payload_mut())?;
        drop(sample);
        reply.send().map_err(|e| anyhow!("send failed: {e:?}"))?;
        self.wake.notify()?;
        Ok(true)
    }
}

fn write_reply(out: &mut impl Write, reply: &PeerReply) -> anyhow::Result<()> {
    writeln!(out, "{}", reply.line())
        .and_then(|()| out.flush())
        .context("cannot write to the benchmark")
}

/// Runs one session on pong's side; returns the messages echoed.
fn pong_session(
    args: &PeerArgs,
    session: Session,
    ice: &mut Option<Ice>,
    watch: Watch,
    out: &mut impl Write,
) -> anyhow::Result<u64> {
    let mut _socket_file = None;
    let mut side: Box<dyn PongSide> = match (session.transport, session.payload) {
        (Transport::Uds, payload) => {
            let (socket, file) = bind_unix(&socket_path(&args.scratch, &args.run_id, payload, "pong"))?;
            _socket_file = Some(file);
            let ping = socket_path(&args.scratch, &args.run_id, payload, "ping");
            socket
                .connect(&ping)
                .with_context(|| format!("cannot connect to {}", ping.display()))?;
            let side = SocketLink::new(Socket::Unix(socket), payload)?;
            write_reply(out, &PeerReply::Ready(None))?;
            Box::new(side)
        }
        (Transport::Udp, payload) => {
            let ping_port = session
                .ping_port
                .ok_or_else(|| anyhow!("a udp session without ping's port"))?;
            let socket = UdpSocket::bind("127.0.0.1:0").context("cannot bind a UDP socket on 127.0.0.1")?;
            let port = socket.local_addr().context("UDP socket without an address")?.port();
            socket
                .connect(("127.0.0.1", ping_port))
                .with_context(|| format!("cannot connect to 127.0.0.1:{ping_port}"))?;
            let side = SocketLink::new(Socket::Udp(socket), payload)?;
            write_reply(out, &PeerReply::Ready(Some(port)))?;
            Box::new(side)
        }
        (_, payload) => {
            if ice.is_none() {
                *ice = Some(Ice::create(&args.run_id, "pong")?);
            }
            let ice = ice.as_ref().ok_or_else(|| anyhow!("no iceoryx2 node"))?;
            let side: Box<dyn PongSide> = match payload {
                Payload::Rig => Box::new(IceRigPong {
                    subscriber: ice
                        .typed::<StateSample>(&session, "ping")?
                        .subscriber_builder()
                        .create()
                        .map_err(|e| anyhow!("cannot create a subscriber: {e:?}"))?,
                    publisher: ice
                        .typed::<TorqueSample>(&session, "pong")?
                        .publisher_builder()
                        .create()
                        .map_err(|e| anyhow!("cannot create a publisher: {e:?}"))?,
                    wake: ice.wake(&session, "pong-wake", "ping-wake")?,
                }),
                Payload::Bytes(size) => Box::new(IceBytesPong {
                    subscriber: ice
                        .bytes(&session, "ping")?
                        .subscriber_builder()
                        .create()
                        .map_err(|e| anyhow!("cannot create a subscriber: {e:?}"))?,
                    publisher: ice
                        .bytes(&session, "pong")?
                        .publisher_builder()
                        .initial_max_slice_len(size)
                        .create()
                        .map_err(|e| anyhow!("cannot create a publisher: {e:?}"))?,
                    wake: ice.wake(&session, "pong-wake", "ping-wake")?,
                    size,
                }),
            };
            write_reply(out, &PeerReply::Ready(None))?;
            side
        }
    };
    let mut echoed = 0;
    while side.echo(watch)? {
        echoed += 1;
    }
    Ok(echoed)
}

/// The peer process of the transport benchmarks (`twip-rig bench-peer ARGS`): pins itself, says
/// `hello`, then echoes one session per command until `quit`, the end of its input, or its
/// parent's death. See the [module documentation](self) for the protocol.
pub fn peer_main(args: &[String]) -> anyhow::Result<()> {
    let args = PeerArgs::parse(args)?;
    let watch = Watch {
        parent: Some(std::os::unix::process::parent_id()),
    };
    let mut ice = None;
    let outcome = serve(&args, watch, &mut ice);
    drop(ice);
    if !matches!(outcome, Ok(true)) {
        // Not told to quit: the benchmark is gone or failed; it may not be there to clean up.
        cleanup(&args.run_id, &args.scratch);
    }
    outcome.map(|_| ())
}

/// The peer's command loop; true when it was told to quit, false at the end of its input.
fn serve(args: &PeerArgs, watch: Watch, ice: &mut Option<Ice>) -> anyhow::Result<bool> {
    let (label, _) = apply_rt(args.cpu, args.fifo);
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    write_reply(&mut out, &PeerReply::Hello(label))?;
    for line in std::io::stdin().lock().lines() {
        let line = line.context("cannot read the benchmark's commands")?;
        let reply = match PeerCommand::parse(&line) {
            Ok(PeerCommand::Quit) => return Ok(true),
            Ok(PeerCommand::Session(session)) => match pong_session(args, session, ice, watch, &mut out) {
                Ok(echoed) => PeerReply::Done(echoed),
                Err(e) => PeerReply::Error(format!("{e:#}")),
            },
            Err(e) => PeerReply::Error(format!("{e:#}")),
        };
        write_reply(&mut out, &reply)?;
        watch.check()?;
    }
    Ok(false)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn strings(words: &[&str]) -> Vec<String> {
        words.iter().map(|w| (*w).to_owned()).collect()
    }

    fn summary(p50: u64) -> StatsSummary {
        StatsSummary {
            count: 10,
            min_ns: p50 / 2,
            p50_ns: p50,
            p90_ns: p50 + 1,
            p99_ns: p50 * 2,
            p999_ns: p50 * 3,
            max_ns: p50 * 4,
            mean_ns: p50 as f64,
            stddev_ns: 1.0,
        }
    }

    #[test]
    fn headers_round_trip_at_the_front_of_a_message() {
        let mut message = filler(64);
        let header = Header {
            stop: false,
            seq: 7,
            ping_sent_ns: 1_000_000_123,
            pong_recv_ns: 1_000_004_000,
            pong_sent_ns: u64::MAX - 1,
        };
        encode_header(&header, &mut message).unwrap();
        assert_eq!(decode_header(&message).unwrap(), header);
        // Only the header was written: the filler after it is intact.
        assert_eq!(&message[HEADER_LEN..], &filler(64)[HEADER_LEN..]);
        // Little-endian words in field order: magic, flags, seq, ...
        assert_eq!(&message[..4], b"TBTW");
        assert_eq!(u64::from_le_bytes(message[8..16].try_into().unwrap()), 7);
        assert_eq!(u64::from_le_bytes(message[16..24].try_into().unwrap()), 1_000_000_123);

        let stop = Header { stop: true, ..header };
        encode_header(&stop, &mut message).unwrap();
        assert!(decode_header(&message).unwrap().stop);
        assert_eq!(u32::from_le_bytes(message[4..8].try_into().unwrap()), FLAG_STOP);
    }

    #[test]
    fn bad_messages_are_errors_not_panics() {
        assert_eq!(decode_header(&[0; 39]), Err(WireError::Short { got: 39 }));
        assert_eq!(decode_header(&[]), Err(WireError::Short { got: 0 }));
        assert_eq!(decode_header(&[0; 64]), Err(WireError::Magic(0)));
        assert_eq!(
            encode_header(&Header::default(), &mut [0; 16]),
            Err(WireError::Short { got: 16 })
        );
        assert_eq!(
            decode_state(&[0; STATE_LEN - 1]),
            Err(WireError::Length { got: 95, want: 96 })
        );
        assert_eq!(
            decode_state(&[0; STATE_LEN + 8]),
            Err(WireError::Length { got: 104, want: 96 })
        );
        assert_eq!(
            decode_torque(&[0; STATE_LEN]),
            Err(WireError::Length { got: 96, want: 88 })
        );
        // Garbage of the right length decodes to some sample: no panic, and NaN is not special.
        assert!(decode_state(&[0xff; STATE_LEN]).unwrap().state[0].is_nan());
    }

    #[test]
    fn the_rig_samples_round_trip_in_their_own_sizes() {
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
        let bytes = encode_state(&state);
        assert_eq!(decode_state(&bytes).unwrap(), state);
        // Field order as in the struct: seq first, flags then reserved last.
        assert_eq!(u64::from_le_bytes(bytes[0..8].try_into().unwrap()), 42);
        assert_eq!(f64::from_le_bytes(bytes[32..40].try_into().unwrap()), 0.1);
        assert_eq!(u64::from_le_bytes(bytes[72..80].try_into().unwrap()), 14);
        assert_eq!(u64::from_le_bytes(bytes[80..88].try_into().unwrap()), 15);
        assert_eq!(u32::from_le_bytes(bytes[88..92].try_into().unwrap()), STATE_STOP | 4);
        assert_eq!(u32::from_le_bytes(bytes[92..96].try_into().unwrap()), 9);

        let torque = pong_torque(&state, 100, 101);
        let bytes = encode_torque(&torque);
        assert_eq!(decode_torque(&bytes).unwrap(), torque);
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

    #[test]
    fn peer_arguments_round_trip() {
        let args = PeerArgs {
            run_id: "bench123".into(),
            scratch: PathBuf::from("/tmp/x y/scratch"),
            cpu: Some(0),
            fifo: Some(70),
        };
        let words = args.to_args().unwrap();
        assert_eq!(
            words,
            strings(&[
                "--run-id",
                "bench123",
                "--scratch",
                "/tmp/x y/scratch",
                "--cpu",
                "0",
                "--fifo",
                "70"
            ])
        );
        assert_eq!(PeerArgs::parse(&words).unwrap(), args);
        let none = PeerArgs {
            cpu: None,
            fifo: None,
            ..args.clone()
        };
        assert_eq!(PeerArgs::parse(&none.to_args().unwrap()).unwrap(), none);
        // Order does not matter; cpu and fifo may be left out.
        let parsed = PeerArgs::parse(&strings(&["--scratch", "/s", "--run-id", "r"])).unwrap();
        assert_eq!((parsed.run_id.as_str(), parsed.cpu, parsed.fifo), ("r", None, None));
    }

    #[test]
    fn bad_peer_arguments_are_refused() {
        for bad in [
            &["--run-id", "r"][..],
            &["--scratch", "/s"],
            &["--run-id", "", "--scratch", "/s"],
            &["--run-id", "r", "--scratch"],
            &["--run-id", "r", "--scratch", "/s", "--cpu", "one"],
            &["--run-id", "r", "--scratch", "/s", "--fifo", "300"],
            &["--run-id", "r", "--scratch", "/s", "--color", "red"],
            &["r", "/s"],
        ] {
            assert!(PeerArgs::parse(&strings(bad)).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn peer_commands_round_trip() {
        let mut commands = vec![PeerCommand::Quit];
        for transport in Transport::ALL {
            for payload in [Payload::Rig, Payload::Bytes(64), Payload::Bytes(65536)] {
                let ping_port = (transport == Transport::Udp).then_some(40_123);
                commands.push(PeerCommand::Session(Session {
                    transport,
                    payload,
                    ping_port,
                }));
            }
        }
        for command in commands {
            assert_eq!(
                PeerCommand::parse(&command.line()).unwrap(),
                command,
                "{}",
                command.line()
            );
        }
        assert_eq!(
            PeerCommand::parse("session udp rig 9").unwrap(),
            PeerCommand::Session(Session {
                transport: Transport::Udp,
                payload: Payload::Rig,
                ping_port: Some(9)
            })
        );
    }

    #[test]
    fn bad_peer_commands_are_refused() {
        for bad in [
            "",
            "stop",
            "quit now",
            "session",
            "session uds",
            "session tcp 64",
            "session uds 8",
            "session uds 2000000",
            "session uds -5",
            "session uds sixty",
            "session udp 64",
            "session udp 64 70000",
            "session udp 64 1 2",
            "session uds 64 9000",
            "session iceoryx2-poll rig extra",
        ] {
            assert!(PeerCommand::parse(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn peer_replies_round_trip_on_one_line() {
        for reply in [
            PeerReply::Hello("fifo70 cpu0".into()),
            PeerReply::Hello("other".into()),
            PeerReply::Ready(None),
            PeerReply::Ready(Some(5555)),
            PeerReply::Done(21_000),
            PeerReply::Error("nothing received for 5 s".into()),
        ] {
            assert_eq!(PeerReply::parse(&reply.line()).unwrap(), reply);
        }
        let multi = PeerReply::Error("a\nb".into());
        assert!(!multi.line().contains('\n'));
        assert_eq!(PeerReply::parse(&multi.line()).unwrap(), PeerReply::Error("a b".into()));
        for bad in ["", "hi", "ready port", "done", "done -1", "ready 99999"] {
            assert!(PeerReply::parse(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn rt_labels_say_what_was_granted() {
        assert_eq!(rt_label(Some(80), Some(1)), "fifo80 cpu1");
        assert_eq!(rt_label(None, Some(0)), "other cpu0");
        assert_eq!(rt_label(None, None), "other");
        assert_eq!(
            shared_conditions("fifo80 cpu1", "fifo70 cpu0", true, 5),
            "fifo80 cpu1↔fifo70 cpu0; cpu_dma_latency 0 µs held; 5 interleaved rounds"
        );
        assert!(shared_conditions("other", "other", false, 2).starts_with("other↔other; cpu_dma_latency not held"));
    }

    #[test]
    fn plans_have_the_configured_sizes_and_counts() {
        assert_eq!(
            plan(true),
            vec![(Payload::Bytes(64), QUICK_COUNT), (Payload::Bytes(4096), QUICK_COUNT)]
        );
        let full = plan(false);
        assert_eq!(full[0], (Payload::Rig, RIG_COUNT));
        let sizes: Vec<usize> = full[1..].iter().map(|(p, _)| p.request_len()).collect();
        assert_eq!(sizes, [64, 256, 1024, 4096, 16384, 65536]);
        assert!(full[1..].iter().all(|&(_, n)| n == CURVE_COUNT));
        // Every size fits the header and the peer accepts it.
        for (payload, _) in full {
            assert_eq!(Payload::parse_token(&payload.token()).unwrap(), payload);
        }
    }

    #[test]
    fn counts_are_split_into_rounds_that_add_up() {
        assert_eq!(split(100_000, 5), [20_000; 5]);
        assert_eq!(split(2_000, 2), [1_000, 1_000]);
        assert_eq!(split(7, 3), [3, 2, 2]);
        assert_eq!(split(2, 5), [1, 1]);
        assert_eq!(split(0, 5), Vec::<u64>::new());
        assert_eq!(split(9, 0), [9]);
        for quick in [true, false] {
            for (_, count) in plan(quick) {
                assert_eq!(split(count, rounds(quick)).iter().sum::<u64>(), count);
            }
        }
    }

    #[test]
    fn names_follow_the_scheme_and_are_unique() {
        assert_eq!(
            series_name(Transport::IceoryxPoll, "one-way", Payload::Bytes(4096)),
            "transport/iceoryx2-poll/one-way/4096B"
        );
        assert_eq!(
            series_name(Transport::Uds, "round-trip", Payload::Rig),
            "transport/uds/round-trip/state-96B"
        );
        let mut names = Vec::new();
        for (payload, _) in plan(false) {
            for transport in Transport::ALL {
                for metric in METRICS {
                    names.push(series_name(transport, metric, payload));
                }
            }
        }
        let n = names.len();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), n);
        assert_eq!(n, 7 * 4 * 2);
    }

    #[test]
    fn iceoryx2_names_are_valid_and_scoped_by_the_run() {
        assert_eq!(sanitize("bench 1/2.x"), "bench_1_2_x");
        for run_id in ["bench12345", "odd id/with.dots"] {
            assert!(ice_config(run_id).is_ok(), "{run_id}");
            let prefix = ice_prefix(run_id);
            assert!(FileName::new(prefix.as_bytes()).is_ok());
            assert!(ice_root(run_id).starts_with("/tmp/iceoryx2/"));
            for transport in [Transport::IceoryxPoll, Transport::IceoryxEvent] {
                for direction in ["ping", "pong", "ping-wake", "pong-wake"] {
                    let name = service_name(run_id, transport, Payload::Bytes(65536), direction);
                    assert!(ServiceName::new(&name).is_ok(), "{name}");
                    assert!(name.contains(&sanitize(run_id)));
                }
            }
        }
        assert_ne!(ice_prefix("bench1"), ice_prefix("bench2"));
        // Every service of a run is distinct.
        let a = service_name("r", Transport::IceoryxPoll, Payload::Rig, "ping");
        assert_ne!(a, service_name("r", Transport::IceoryxEvent, Payload::Rig, "ping"));
        assert_ne!(a, service_name("r", Transport::IceoryxPoll, Payload::Bytes(80), "ping"));
        assert_ne!(a, service_name("r", Transport::IceoryxPoll, Payload::Rig, "pong"));
    }

    #[test]
    fn socket_paths_are_per_run_side_and_payload() {
        let scratch = Path::new("/work/out/bench/scratch");
        let ping = socket_path(scratch, "bench4242", Payload::Bytes(65536), "ping");
        assert_eq!(ping, scratch.join("bench4242-65536B-ping.sock"));
        assert_ne!(ping, socket_path(scratch, "bench4242", Payload::Bytes(65536), "pong"));
        assert_ne!(ping, socket_path(scratch, "bench4242", Payload::Rig, "ping"));
        // Within sun_path (108 bytes with the NUL) for a scratch folder of ordinary length.
        assert!(ping.as_os_str().len() < 108);
    }

    #[test]
    fn only_udp_at_64_kib_is_fragmented_and_says_so() {
        assert_eq!(udp_fragments(65_507), None);
        assert_eq!(udp_fragments(65_536), Some(2));
        assert_eq!(udp_fragments(100_000), Some(4));
        let big = Transport::Udp.describe(Payload::Bytes(65536));
        assert!(big.contains("65536 B sent as 2 datagrams"), "{big}");
        assert!(!Transport::Udp.describe(Payload::Bytes(16384)).contains("datagrams"));
        assert!(!Transport::Uds.describe(Payload::Bytes(65536)).contains("datagrams"));
        assert!(
            Transport::IceoryxEvent
                .describe(Payload::Rig)
                .contains("TorqueSample 88 B")
        );
    }

    #[test]
    fn series_are_measured_against_uds() {
        let measured: Vec<_> = Transport::ALL
            .iter()
            .enumerate()
            .map(|(i, &t)| (t, summary(1_000 * (i as u64 + 1)), summary(3_000 * (i as u64 + 1))))
            .collect();
        let series = assemble("fifo80 cpu1↔fifo70 cpu0", Payload::Bytes(64), &measured);
        assert_eq!(series.len(), 8);
        for s in &series {
            assert_eq!(s.group, "transport");
            assert_eq!(s.payload_bytes, 64);
            assert_eq!(s.rate_hz, 0.0);
            assert!(
                s.conditions.starts_with("fifo80 cpu1↔fifo70 cpu0; "),
                "{}",
                s.conditions
            );
            assert_eq!(s.name, format!("transport/{}/{}/64B", s.transport, s.metric));
            if s.transport == "uds" {
                assert!(s.baseline.is_empty());
                assert!(s.ratio_p50.is_nan());
            } else {
                assert_eq!(s.baseline, format!("transport/uds/{}/64B", s.metric));
            }
        }
        let udp_one_way = series.iter().find(|s| s.name == "transport/udp/one-way/64B").unwrap();
        assert_eq!((udp_one_way.p50_ns, udp_one_way.ratio_p50), (2_000.0, 2.0));
        let event_rt = series
            .iter()
            .find(|s| s.name == "transport/iceoryx2-event/round-trip/64B")
            .unwrap();
        assert_eq!(
            (event_rt.p50_ns, event_rt.ratio_p50, event_rt.ratio_p99),
            (12_000.0, 4.0, 4.0)
        );
    }

    #[test]
    fn a_watch_without_parent_never_fires_and_a_wrong_parent_does() {
        assert!(Watch::NONE.check().is_ok());
        let me = Watch {
            parent: Some(std::os::unix::process::parent_id()),
        };
        assert!(me.check().is_ok());
        let other = Watch {
            parent: Some(std::os::unix::process::parent_id().wrapping_add(1)),
        };
        assert!(other.check().is_err());
    }
}
