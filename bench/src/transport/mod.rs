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
//!
//! The modules: [`wire`] (the bytes: the samples in their own layout, the byte messages'
//! header), [`peer`] (the peer's command line, its line protocol and its process), [`sides`]
//! (the two ends of a session), [`sockets`] and [`ice`] (each transport's two ends), [`ping`] (the measuring side) and [`pong`] (the
//! echoing side).

mod ice;
mod peer;
mod ping;
mod pong;
mod sides;
mod sockets;
mod wire;

pub use pong::peer_main;

use super::{BenchOptions, Series};
use anyhow::{Context, anyhow, bail};
use ice::ice_prefix;
use peer::{Peer, PeerArgs};
use ping::ping_main;
use std::path::Path;
use std::time::Duration;
use twip_runtime::StatsSummary;
use wire::{HEADER_LEN, STATE_LEN, TORQUE_LEN};

/// The ping side's CPU and SCHED_FIFO priority.
pub(super) const PING_CPU: usize = 1;

pub(super) const PING_FIFO: u8 = 80;

/// The pong side's CPU and SCHED_FIFO priority.
pub(super) const PONG_CPU: usize = 0;

pub(super) const PONG_FIFO: u8 = 70;

/// Exchanges recorded per transport for the rig payload (full run).
pub(super) const RIG_COUNT: u64 = 100_000;

/// Exchanges recorded per transport and size of the payload-size curve (full run).
pub(super) const CURVE_COUNT: u64 = 20_000;

/// Exchanges recorded per transport and size in quick mode.
pub(super) const QUICK_COUNT: u64 = 2_000;

/// The payload-size curve of the full run, bytes.
pub(super) const CURVE_SIZES: [usize; 6] = [64, 256, 1024, 4096, 16 * 1024, 64 * 1024];

/// The payload-size curve of quick mode, bytes.
pub(super) const QUICK_SIZES: [usize; 2] = [64, 4096];

/// The largest byte message a session accepts.
pub(super) const MAX_MESSAGE: usize = 1 << 20;

/// The largest UDP payload of one IPv4 datagram.
pub(super) const UDP_MAX_DATAGRAM: usize = 65_507;

/// The fragment size of larger UDP messages.
pub(super) const UDP_FRAGMENT: usize = 32 * 1024;

/// Silence after which either side gives up on a session, ns.
pub(super) const RECEIVE_TIMEOUT_NS: u64 = 5_000_000_000;

/// How long blocking waits last at most before the deadline and the parent are checked again.
pub(super) const WAIT_SLICE: Duration = Duration::from_millis(200);

/// One of the four transports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Transport {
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

    pub(super) fn name(self) -> &'static str {
        match self {
            Transport::IceoryxPoll => "iceoryx2-poll",
            Transport::IceoryxEvent => "iceoryx2-event",
            Transport::Uds => "uds",
            Transport::Udp => "udp",
        }
    }

    pub(super) fn parse(text: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == text)
    }

    pub(super) fn is_iceoryx2(self) -> bool {
        matches!(self, Transport::IceoryxPoll | Transport::IceoryxEvent)
    }

    /// How this transport carries `payload`, for `conditions`.
    pub(super) fn describe(self, payload: Payload) -> String {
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
pub(super) fn udp_fragments(len: usize) -> Option<usize> {
    (len > UDP_MAX_DATAGRAM).then(|| len.div_ceil(UDP_FRAGMENT))
}

/// What travels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Payload {
    /// A [`StateSample`] out, a [`TorqueSample`] back.
    Rig,
    /// A message of this many bytes each way, [`Header`] first.
    Bytes(usize),
}

impl Payload {
    /// Bytes ping → pong (the `payload_bytes` of the series).
    pub(super) fn request_len(self) -> usize {
        match self {
            Payload::Rig => STATE_LEN,
            Payload::Bytes(n) => n,
        }
    }

    /// Bytes pong → ping.
    pub(super) fn reply_len(self) -> usize {
        match self {
            Payload::Rig => TORQUE_LEN,
            Payload::Bytes(n) => n,
        }
    }

    /// The last part of series names: `state-96B` or `<n>B`.
    pub(super) fn label(self) -> String {
        match self {
            Payload::Rig => format!("state-{STATE_LEN}B"),
            Payload::Bytes(n) => format!("{n}B"),
        }
    }

    /// The peer command's word: `rig` or the byte count.
    pub(super) fn token(self) -> String {
        match self {
            Payload::Rig => "rig".to_owned(),
            Payload::Bytes(n) => n.to_string(),
        }
    }

    pub(super) fn parse_token(text: &str) -> anyhow::Result<Self> {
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
pub(super) fn plan(quick: bool) -> Vec<(Payload, u64)> {
    if quick {
        QUICK_SIZES.iter().map(|&n| (Payload::Bytes(n), QUICK_COUNT)).collect()
    } else {
        std::iter::once((Payload::Rig, RIG_COUNT))
            .chain(CURVE_SIZES.iter().map(|&n| (Payload::Bytes(n), CURVE_COUNT)))
            .collect()
    }
}

/// Rounds each series is split into, the transports taking turns.
pub(super) fn rounds(quick: bool) -> u64 {
    if quick { 2 } else { 5 }
}

/// `count` in `rounds` shares as equal as can be, together `count`.
pub(super) fn split(count: u64, rounds: u64) -> Vec<u64> {
    let rounds = rounds.max(1);
    (0..rounds)
        .map(|r| count / rounds + u64::from(r < count % rounds))
        .filter(|&n| n > 0)
        .collect()
}

/// The two metrics of every (transport, payload).
pub(super) const METRICS: [&str; 2] = ["one-way", "round-trip"];

/// `transport/<transport>/<metric>/<label>`.
pub(super) fn series_name(transport: Transport, metric: &str, payload: Payload) -> String {
    format!("transport/{}/{metric}/{}", transport.name(), payload.label())
}

/// `run_id` with everything but ASCII letters, digits, `-` and `_` replaced by `_`.
pub(super) fn sanitize(run_id: &str) -> String {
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

/// The series of one payload: every transport's two metrics, each against the baseline's.
pub(super) fn assemble(
    conditions: &str,
    payload: Payload,
    measured: &[(Transport, StatsSummary, StatsSummary)],
) -> Vec<Series> {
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

/// The pace of [`paced_event_series`]: the rig's 1 kHz.
pub(super) const PACED_PERIOD_NS: u64 = 1_000_000;

/// Its metric in the series name: `transport/iceoryx2-event/one-way-1kHz/state-96B`.
pub const PACED_METRIC: &str = "one-way-1kHz";

/// Removes what this group left: iceoryx2's shared memory and root path, the socket files.
pub(super) fn cleanup(run_id: &str, scratch: &Path) {
    let prefix = ice_prefix(run_id);
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for entry in entries.flatten() {
            if entry.file_name().to_string_lossy().starts_with(&prefix) {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
    let _ = std::fs::remove_dir_all(ice::ice_root(scratch, run_id));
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
