//! The echoing side, `twip-rig bench-peer`: one session per command, each message answered at
//! once with its receive and send stamps.

use super::ice::{Ice, IceBytesPong, IceRigPong};
use super::peer::{PeerArgs, PeerCommand, PeerReply, Session, Watch, apply_rt, write_reply};
use super::sides::PongSide;
use super::sockets::{Socket, SocketLink, bind_unix, socket_path};
use super::{Payload, Transport, cleanup};
use anyhow::{Context, anyhow};
use std::io::{BufRead, Write};
use std::net::UdpSocket;
use twip_shared_types::payload::{StateSample, TorqueSample};

/// Runs one session on pong's side; returns the messages echoed.
pub(super) fn pong_session(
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
                *ice = Some(Ice::create(&args.scratch, &args.run_id, "pong")?);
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
pub(super) fn serve(args: &PeerArgs, watch: Watch, ice: &mut Option<Ice>) -> anyhow::Result<bool> {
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
