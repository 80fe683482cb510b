//! The measuring side: one session after another on the peer, each transport's turn in every
//! round, the stamps of every exchange into histograms.

use super::ice::{Ice, IceBytesPing, IceRigPing};
use super::peer::{CONTROL_TIMEOUT, Peer, PeerCommand, PeerReply, Session, apply_rt, shared_conditions};
use super::sides::PingSide;
use super::sockets::{Socket, SocketLink, bind_unix, socket_path};
use super::wire::filler;
use super::{BenchOptions, Series};
use super::{
    PACED_METRIC, PACED_PERIOD_NS, PING_CPU, PING_FIFO, Payload, Transport, assemble, rounds, series_name, split,
};
use anyhow::{Context, anyhow, bail};
use std::net::UdpSocket;
use twip_runtime::{LatencyStats, monotonic_now_ns};
use twip_shared_types::payload::{StateSample, TorqueSample};

/// Exchanges run and discarded before every series.
pub(super) const WARMUP: u64 = 1_000;

/// Runs one session on ping's side: opens it, `WARMUP + count` exchanges, stops it.
pub(super) fn measure(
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

/// Ping's thread: pins itself, drives the peer through every session, returns the series.
pub(super) fn ping_main(opts: &BenchOptions, mut peer: Peer, plan: &[(Payload, u64)]) -> anyhow::Result<Vec<Series>> {
    let (ping_label, pm_qos) = apply_rt(Some(PING_CPU), Some(PING_FIFO));
    let pong_label = match peer.reply(CONTROL_TIMEOUT)? {
        PeerReply::Hello(label) => label,
        other => bail!("the benchmark peer said {:?} instead of hello", other.line()),
    };
    let rounds = rounds(opts.quick);
    let conditions = shared_conditions(&ping_label, &pong_label, pm_qos, rounds);
    let ice = Ice::create(&opts.scratch, &opts.run_id, "ping")?;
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
pub(super) fn paced_event_series(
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
