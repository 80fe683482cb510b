//! The monitor's live Foxglove server: the Foxglove WebSocket protocol (foxglove/ws-protocol,
//! subprotocol `foxglove.sdk.v1` as the Foxglove SDK speaks it, or the older
//! `foxglove.websocket.v1` of PlotJuggler and older apps) serving the run's channels with the
//! topics, schema names and JSON Schemas of `run.mcap` (`[monitor] foxglove = "host:port"`).
//!
//! `serverInfo` and `advertise` on connect, `subscribe` and `unsubscribe` from the client, each
//! recorded message a binary `messageData` frame ([`protocol`]). The handshake ([`http`]) and
//! the framing ([`ws`]) are our own pure codecs, so that every limit is the server's to enforce
//! and to count.
//!
//! Started with a control link ([`FoxgloveServer::start_operable`], the rig's own monitor), it
//! also offers the capabilities `parameters` and `parametersSubscribe` (the live keys as
//! `twip-rig param` names them, `controller.q`, with their values in force: [`params`]) and
//! `services` (`/twip/estop` and `/twip/stop`, JSON, for Foxglove's Call Service panel). A
//! `setParameters` is one parameter request to the controller's worker on the client's behalf
//! (requester Foxglove, origin `foxglove client <address>`), sent through the link and never
//! waited for: the client gets `parameterValues` of the value in force when the reply comes (or
//! [`SET_DEADLINE`] passes), with a `status` carrying the refusal when refused. Who may change
//! parameters is decided at the handshake ([`control`]: `monitor.foxglove_control`); every client
//! may read them and subscribe to their updates (a `parameterValues` for each recorded `/params`
//! change, whoever made it), and every client may stop or e-stop the rig: a stop is never refused.
//! A client makes at most [`SETS_PER_S`] changes a second and one at a time.
//!
//! One thread, all sockets non-blocking, every client served in turn with bounded work per turn:
//! no client can delay another by more than a turn's work, or the monitor at all. The monitor
//! hands each message over through a bounded queue and never waits ([`FoxgloveServer::sink`]);
//! [`FoxgloveServer::stop`] waits a bounded time and then leaves the thread behind. The limits
//! ([`Limits`]) hold for the whole server: clients, handshakes in progress, each with a total
//! deadline, a client's bytes and messages per second, the longest message, a message's total
//! deadline, the bytes buffered for each client and for all, and how long a client may accept
//! nothing before it is closed. A client gets at most one subscription per advertised channel.

pub mod control;
mod http;
mod operate;
mod params;
mod protocol;
mod ws;

pub use control::{Access, TOKEN_ENV};
pub use http::{DEFAULT_ORIGINS, OriginPolicy, SUBPROTOCOLS};
pub use operate::{ControlLink, ControlSetup};

use anyhow::Context;
use control::Right;
use http::Handshake;
use operate::{Operate, param_recorded};
use protocol::{ClientOp, Status, Subscriptions};
use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use twip_monitor::record::{ChannelInfo, LiveSink, Stream};
use twip_shared_types::TimeNs;
use ws::{Decoder, Incoming, Kind};

/// Messages waiting for the server thread; beyond, new ones are dropped (and counted).
const QUEUE: usize = 8192;
/// The server thread's pause when a turn made no progress; messages wait at most this long.
const TICK: Duration = Duration::from_millis(2);
/// Connections accepted per turn.
const ACCEPT_PER_TURN: usize = 16;
/// Bytes read from one client in one turn.
const READ_PER_TURN: usize = 16 << 10;
/// Messages and control frames taken from one client in one turn.
const MESSAGES_PER_TURN: usize = 64;
/// How long [`FoxgloveServer`]'s drop waits for the thread.
const DROP_DEADLINE: Duration = Duration::from_secs(1);
/// How long a closing client has to take its close frame.
const CLOSE_GRACE: Duration = Duration::from_secs(1);
/// The server logs at most this many lines about connections each [`LOG_WINDOW`].
const LOG_BURST: u32 = 20;
/// See [`LOG_BURST`].
const LOG_WINDOW: Duration = Duration::from_secs(10);
/// Parameter changes a client may ask for per second (and this many at once after a pause).
pub const SETS_PER_S: usize = 5;
/// Parameter changes waiting for the controller's answer, all clients.
const MAX_IN_FLIGHT: usize = 8;
/// A change the controller has not answered within this is answered to the client as unknown.
pub const SET_DEADLINE: Duration = Duration::from_secs(2);
/// Requests and replies the control link holds each way.
const LINK_DEPTH: usize = 16;
/// The services (id, name, type, what it does).
const SERVICES: [(u32, &str, &str, &str); 2] = [
    (
        1,
        "/twip/estop",
        "twip.EmergencyStop",
        "Emergency stop: zero torque at once (a hardware bridge disarms), the run ends as emergency_stop. Never refused.",
    ),
    (
        2,
        "/twip/stop",
        "twip.Stop",
        "Stop: the run ends now with zero torque (its resting end), as `twip-rig stop` does. Never refused.",
    ),
];

/// The server's lines about connections, at most [`LOG_BURST`] each [`LOG_WINDOW`] (the rest
/// counted in one line): hostile clients cannot fill the run's log or its disk.
struct Log {
    since: Instant,
    lines: u32,
    held_back: u64,
}

impl Log {
    fn new() -> Self {
        Self {
            since: Instant::now(),
            lines: 0,
            held_back: 0,
        }
    }

    fn line(&mut self, warn: bool, text: std::fmt::Arguments<'_>) {
        let now = Instant::now();
        if now.duration_since(self.since) >= LOG_WINDOW {
            self.flush();
            self.since = now;
            self.lines = 0;
        }
        if self.lines >= LOG_BURST {
            self.held_back += 1;
        } else if warn {
            self.lines += 1;
            tracing::warn!("foxglove: {text}");
        } else {
            self.lines += 1;
            tracing::info!("foxglove: {text}");
        }
    }

    fn flush(&mut self) {
        if self.held_back > 0 {
            tracing::warn!(
                "foxglove: {} more lines about connections not logged ({LOG_BURST} each {LOG_WINDOW:?} at the most)",
                self.held_back
            );
            self.held_back = 0;
        }
    }
}

/// The server's limits; [`Limits::default`] is what the monitor uses.
#[derive(Debug, Clone)]
pub struct Limits {
    /// Clients connected at once; one more is answered 503.
    pub max_clients: usize,
    /// Handshakes in progress at once; one more closes the oldest.
    pub max_pending: usize,
    /// A connection's whole handshake (request and response) must end within this.
    pub handshake_deadline: Duration,
    /// A frame or message begun must be complete within this.
    pub message_deadline: Duration,
    /// A client whose buffer stays at least half its share for this long is closed: it cannot
    /// keep up with the stream (or takes nothing).
    pub send_stall: Duration,
    /// When the server is full, a client that has held no subscription for this long gives its
    /// place to a newcomer.
    pub idle_yield: Duration,
    /// The longest message a client may send, all fragments together.
    pub max_message: usize,
    /// Bytes buffered for one client; beyond, its messages are dropped (and counted).
    pub client_out_bytes: usize,
    /// Bytes buffered for all clients together; each client's share is this over the clients.
    pub server_out_bytes: usize,
    /// Bytes per second a client may send (the burst is a turn's read).
    pub client_bytes_per_s: usize,
    /// Messages and control frames per second a client may send.
    pub client_messages_per_s: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_clients: 32,
            max_pending: 64,
            handshake_deadline: Duration::from_secs(2),
            message_deadline: Duration::from_secs(5),
            send_stall: Duration::from_secs(10),
            idle_yield: Duration::from_secs(10),
            max_message: 64 << 10,
            client_out_bytes: 1 << 20,
            server_out_bytes: 8 << 20,
            client_bytes_per_s: 4 << 20,
            client_messages_per_s: 1000,
        }
    }
}

impl Limits {
    /// The most bytes the server can hold from clients: each pending handshake's request head
    /// and each client's one frame, one message and one read.
    pub fn max_in_bytes(&self) -> usize {
        self.max_pending * http::MAX_REQUEST_BYTES + self.max_clients * (ws::MAX_HEADER + 2 * self.max_message)
    }
}

/// One recorded message on its way to the clients.
struct Outgoing {
    channel: u32,
    log_time_ns: TimeNs,
    json: Vec<u8>,
}

/// What the server did and holds, kept by the server thread (read at any time).
#[derive(Debug, Default)]
pub struct FoxgloveCounts {
    /// Clients that completed the handshake.
    pub clients: AtomicU64,
    /// `messageData` frames queued to clients.
    pub sent: AtomicU64,
    /// Messages dropped: the queue was full, or a client's share of the buffer was.
    pub dropped: AtomicU64,
    /// Connections refused (bad request, origin, full) or closed in their handshake (deadline,
    /// evicted).
    pub refused: AtomicU64,
    /// Clients closed by the server: a protocol violation, a deadline, a stalled socket.
    pub closed: AtomicU64,
    /// `status` messages sent for refused client messages.
    pub statuses: AtomicU64,
    /// Parameter changes sent to the controller on a client's behalf.
    pub changes_sent: AtomicU64,
    /// Stops and e-stops asked for by clients.
    pub stops: AtomicU64,
    /// Clients connected now.
    pub clients_now: AtomicU64,
    /// Handshakes in progress now.
    pub pending_now: AtomicU64,
    /// Subscriptions held now, all clients.
    pub subscriptions_now: AtomicU64,
    /// Bytes buffered for clients now, all clients.
    pub out_bytes_now: AtomicU64,
    /// Bytes held from clients now (request heads, frames, unfinished messages).
    pub in_bytes_now: AtomicU64,
    /// The most subscriptions ever held at once.
    pub peak_subscriptions: AtomicU64,
    /// The most bytes ever buffered for clients at once.
    pub peak_out_bytes: AtomicU64,
    /// The most bytes ever held from clients at once.
    pub peak_in_bytes: AtomicU64,
}

impl FoxgloveCounts {
    fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }

    fn level(now: &AtomicU64, peak: Option<&AtomicU64>, value: usize) {
        now.store(value as u64, Ordering::Relaxed);
        if let Some(peak) = peak {
            peak.fetch_max(value as u64, Ordering::Relaxed);
        }
    }

    /// A counter's value.
    pub fn get(counter: &AtomicU64) -> u64 {
        counter.load(Ordering::Relaxed)
    }
}

/// How [`FoxgloveServer::stop`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stopped {
    /// The thread closed its clients and ended.
    Ended,
    /// The thread did not end in time and was left behind (it ends with the process).
    Detached,
}

/// The running server; stopped with a bounded wait on drop.
pub struct FoxgloveServer {
    addr: SocketAddr,
    queue: Option<SyncSender<Outgoing>>,
    counts: Arc<FoxgloveCounts>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    ended: Receiver<()>,
}

/// The channel id of a stream (ids are 1-based, in [`ChannelInfo`] order).
fn channel_id(stream: Stream) -> u32 {
    match stream {
        Stream::State => 1,
        Stream::Torque => 2,
        Stream::Stats => 3,
        Stream::Events => 4,
        Stream::Heartbeat => 5,
        Stream::Params => 6,
    }
}

impl FoxgloveServer {
    /// Listens on `addr` (port 0: any free port) and serves `channels` with the default limits
    /// and origins.
    pub fn start(addr: SocketAddr, channels: &[ChannelInfo]) -> anyhow::Result<Self> {
        Self::start_with(addr, channels, Limits::default(), OriginPolicy::default())
    }

    /// Listens on `addr` and serves `channels` within `limits` to clients of `origins`,
    /// view-only.
    pub fn start_with(
        addr: SocketAddr,
        channels: &[ChannelInfo],
        limits: Limits,
        origins: OriginPolicy,
    ) -> anyhow::Result<Self> {
        Self::start_inner(addr, channels, limits, origins, None).map(|(server, _)| server)
    }

    /// Like [`start_with`](Self::start_with), with the parameters and the stop services of
    /// `control`; the monitor pumps the returned link every poll.
    pub fn start_operable(
        addr: SocketAddr,
        channels: &[ChannelInfo],
        limits: Limits,
        origins: OriginPolicy,
        control: ControlSetup,
    ) -> anyhow::Result<(Self, ControlLink)> {
        let (server, link) = Self::start_inner(addr, channels, limits, origins, Some(control))?;
        let link = link.context("the control link was not made")?;
        Ok((server, link))
    }

    fn start_inner(
        addr: SocketAddr,
        channels: &[ChannelInfo],
        limits: Limits,
        origins: OriginPolicy,
        control: Option<ControlSetup>,
    ) -> anyhow::Result<(Self, Option<ControlLink>)> {
        let listener = TcpListener::bind(addr)
            .with_context(|| format!("cannot listen on {addr} for Foxglove (monitor.foxglove)"))?;
        listener.set_nonblocking(true)?;
        let addr = listener.local_addr()?;
        let (queue, rx) = std::sync::mpsc::sync_channel(QUEUE);
        let (ended_tx, ended) = std::sync::mpsc::sync_channel(1);
        let counts = Arc::new(FoxgloveCounts::default());
        let stop = Arc::new(AtomicBool::new(false));
        let mut welcome = Vec::new();
        let operable = control.is_some();
        for text in [server_info_json(operable), advertise_json(channels)] {
            ws::encode(Kind::Text, text.as_bytes(), &mut welcome);
        }
        if operable {
            ws::encode(
                Kind::Text,
                protocol::advertise_services(&SERVICES).as_bytes(),
                &mut welcome,
            );
        }
        let (operate, link) = match control {
            None => (None, None),
            Some(setup) => {
                let (operate, link) = operate::link(setup);
                (Some(operate), Some(link))
            }
        };
        let server = Server {
            listener,
            rx,
            limits,
            origins,
            welcome,
            advertised: channels.iter().map(|c| channel_id(c.stream)).collect(),
            pending: VecDeque::new(),
            clients: Vec::new(),
            first: 0,
            counts: Arc::clone(&counts),
            log: Log::new(),
            operate,
            next_client: 0,
        };
        let stop_flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("foxglove".into())
            .spawn(move || {
                server.run(&stop_flag);
                let _ = ended_tx.send(());
            })
            .context("cannot start the Foxglove server thread")?;
        Ok((
            Self {
                addr,
                queue: Some(queue),
                counts,
                stop,
                thread: Some(thread),
                ended,
            },
            link,
        ))
    }

    /// Where it listens.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// What it did so far and holds now.
    pub fn counts(&self) -> &FoxgloveCounts {
        &self.counts
    }

    /// The counts, to read after [`stop`](Self::stop).
    pub fn counts_arc(&self) -> &Arc<FoxgloveCounts> {
        &self.counts
    }

    /// The sink the recorder hands every message to: a copy into the queue, never a wait.
    pub fn sink(&self) -> Option<LiveSink> {
        let queue = self.queue.clone()?;
        let counts = Arc::clone(&self.counts);
        Some(Box::new(move |stream, log_time_ns, json| {
            let message = Outgoing {
                channel: channel_id(stream),
                log_time_ns,
                json: json.to_vec(),
            };
            match queue.try_send(message) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                    FoxgloveCounts::add(&counts.dropped, 1);
                }
            }
        }))
    }

    /// Asks the thread to close its clients and end, and waits at most `within` for it; a
    /// thread still running then is left behind, never joined.
    pub fn stop(mut self, within: Duration) -> Stopped {
        self.shutdown(within)
    }

    fn shutdown(&mut self, within: Duration) -> Stopped {
        self.stop.store(true, Ordering::Relaxed);
        self.queue = None;
        let Some(thread) = self.thread.take() else {
            return Stopped::Ended;
        };
        match self.ended.recv_timeout(within) {
            Ok(()) | Err(RecvTimeoutError::Disconnected) => {
                let _ = thread.join();
                Stopped::Ended
            }
            Err(RecvTimeoutError::Timeout) => {
                tracing::warn!("foxglove: the server thread did not end within {within:?}; left behind");
                Stopped::Detached
            }
        }
    }
}

impl Drop for FoxgloveServer {
    fn drop(&mut self) {
        self.shutdown(DROP_DEADLINE);
    }
}

/// The `serverInfo` message: no capabilities (view-only), or, when `operable`, parameters
/// (read by all, changed by the clients the policy allows) and services in JSON.
fn server_info_json(operable: bool) -> String {
    let (capabilities, encodings): (&[&str], &[&str]) = match operable {
        true => (&["parameters", "parametersSubscribe", "services"], &["json"]),
        false => (&[], &[]),
    };
    serde_json::json!({
        "op": "serverInfo",
        "name": "twip-rig monitor",
        "capabilities": capabilities,
        "supportedEncodings": encodings,
        "metadata": {},
        "sessionId": format!("{}", std::process::id()),
    })
    .to_string()
}

/// The `advertise` message of `channels`.
fn advertise_json(channels: &[ChannelInfo]) -> String {
    let list: Vec<serde_json::Value> = channels
        .iter()
        .map(|c| {
            serde_json::json!({
                "id": channel_id(c.stream),
                "topic": c.topic,
                "encoding": "json",
                "schemaName": c.schema_name,
                "schema": c.schema,
                "schemaEncoding": "jsonschema",
            })
        })
        .collect();
    serde_json::json!({ "op": "advertise", "channels": list }).to_string()
}

/// Bytes waiting for a socket: `data[sent..]`.
#[derive(Default)]
struct OutBuf {
    data: Vec<u8>,
    sent: usize,
}

impl OutBuf {
    fn len(&self) -> usize {
        self.data.len() - self.sent
    }

    /// Writes what the socket takes now: Ok(bytes written), or the socket failed.
    fn write_to(&mut self, stream: &mut TcpStream) -> std::io::Result<usize> {
        let mut written = 0;
        while self.sent < self.data.len() {
            match stream.write(&self.data[self.sent..]) {
                Ok(0) => return Err(ErrorKind::WriteZero.into()),
                Ok(n) => {
                    self.sent += n;
                    written += n;
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
        if self.sent == self.data.len() {
            self.data.clear();
            self.sent = 0;
        } else if self.sent > self.data.len() / 2 {
            self.data.drain(..self.sent);
            self.sent = 0;
        }
        Ok(written)
    }
}

/// A token bucket: `rate` per second, at most `burst` saved.
struct Bucket {
    tokens: f64,
    burst: f64,
    rate: f64,
    last: Instant,
}

impl Bucket {
    fn new(rate: usize, burst: usize, now: Instant) -> Self {
        Self {
            tokens: burst as f64,
            burst: burst as f64,
            rate: rate as f64,
            last: now,
        }
    }

    fn available(&mut self, now: Instant) -> usize {
        let dt = now.saturating_duration_since(self.last).as_secs_f64();
        self.last = now;
        self.tokens = (self.tokens + dt * self.rate).min(self.burst);
        self.tokens as usize
    }

    fn take(&mut self, n: usize) {
        self.tokens -= n as f64;
    }
}

/// A connection in its handshake.
struct Pending {
    stream: TcpStream,
    peer: SocketAddr,
    received: Vec<u8>,
    deadline: Instant,
    /// The refusal being written; the connection closes after it.
    refusal: Option<OutBuf>,
}

/// A connected client.
struct Client {
    /// Its number, unique in this server's life (indices move).
    key: u64,
    stream: TcpStream,
    peer: SocketAddr,
    /// Whether it may change parameters, decided at its handshake.
    right: Right,
    /// The parameters whose updates it subscribed to.
    param_subs: Vec<String>,
    /// Its parameter changes (one token each).
    sets: Bucket,
    decoder: Decoder,
    subscriptions: Subscriptions,
    out: OutBuf,
    bytes: Bucket,
    messages: Bucket,
    /// Since when a frame or message has been waiting for its remaining bytes.
    partial_since: Option<Instant>,
    /// Since when its buffer has been at least half its share.
    stalled_since: Option<Instant>,
    /// Since when it has held no subscription, of a channel or a parameter (None while it holds
    /// one).
    idle_since: Option<Instant>,
    /// Set when its close frame is queued: it is dropped once that is written or by then.
    closing: Option<Instant>,
}

impl Client {
    /// Queues `frame_len` bytes written by `write` if they fit in `share`; false if dropped.
    fn queue(&mut self, share: usize, frame_len: usize, write: impl FnOnce(&mut Vec<u8>)) -> bool {
        if self.closing.is_some() || self.out.len() + frame_len > share {
            return false;
        }
        write(&mut self.out.data);
        true
    }

    fn queue_text(&mut self, share: usize, text: &str) -> bool {
        self.queue(share, ws::encoded_len(text.len()), |out| {
            ws::encode(Kind::Text, text.as_bytes(), out)
        })
    }

    /// Queues a close frame (past every limit: it is small and the last) and stops reading.
    fn close(&mut self, code: u16, reason: &str, now: Instant) {
        if self.closing.is_none() {
            ws::close_frame(code, reason, &mut self.out.data);
            self.closing = Some(now + CLOSE_GRACE);
        }
    }
}

struct Server {
    listener: TcpListener,
    rx: Receiver<Outgoing>,
    limits: Limits,
    origins: OriginPolicy,
    /// `serverInfo` and `advertise`, framed: the first bytes every client gets.
    welcome: Vec<u8>,
    advertised: Vec<u32>,
    pending: VecDeque<Pending>,
    clients: Vec<Client>,
    /// The client served first in the next turn (round robin).
    first: usize,
    counts: Arc<FoxgloveCounts>,
    log: Log,
    /// The control link (None: view-only).
    operate: Option<Operate>,
    /// The next client's [`Client::key`].
    next_client: u64,
}

impl Server {
    fn run(mut self, stop: &AtomicBool) {
        while !stop.load(Ordering::Relaxed) {
            let now = Instant::now();
            let mut progress = self.accept(now);
            progress |= self.handshakes(now);
            if !self.forward() {
                break;
            }
            progress |= self.serve(now);
            progress |= self.answer_changes(now);
            self.publish_levels();
            if !progress {
                std::thread::sleep(TICK);
            }
        }
        let now = Instant::now();
        for c in &mut self.clients {
            c.close(1001, "the run ended", now);
            let _ = c.out.write_to(&mut c.stream);
        }
        self.clients.clear();
        self.pending.clear();
        self.publish_levels();
        self.log.flush();
    }

    /// Each client's share of the server's buffer.
    fn share(&self) -> usize {
        let n = self.clients.len().max(1);
        self.limits.client_out_bytes.min(self.limits.server_out_bytes / n)
    }

    fn out_bytes(&self) -> usize {
        self.clients.iter().map(|c| c.out.len()).sum()
    }

    fn accept(&mut self, now: Instant) -> bool {
        let mut accepted = false;
        for _ in 0..ACCEPT_PER_TURN {
            let Ok((stream, peer)) = self.listener.accept() else {
                break;
            };
            accepted = true;
            if stream.set_nonblocking(true).is_err() {
                continue;
            }
            let _ = stream.set_nodelay(true);
            if self.pending.len() >= self.limits.max_pending
                && let Some(mut oldest) = self.pending.pop_front()
            {
                let busy = http::Refusal::busy(&format!("{} handshakes in progress", self.limits.max_pending));
                self.log.line(
                    true,
                    format_args!("{} closed in its handshake: {}", oldest.peer, busy.reason),
                );
                FoxgloveCounts::add(&self.counts.refused, 1);
                // Best effort, never a wait: what it sent is read first so that the close is
                // not a reset that loses the answer.
                let _ = oldest.stream.read(&mut [0u8; http::MAX_REQUEST_BYTES]);
                let _ = oldest.stream.write(&http::refusal(&busy));
                let _ = oldest.stream.shutdown(Shutdown::Write);
            }
            self.pending.push_back(Pending {
                stream,
                peer,
                received: Vec::new(),
                deadline: now + self.limits.handshake_deadline,
                refusal: None,
            });
        }
        accepted
    }

    /// Reads request heads, admits the accepted ones as clients and answers the others.
    fn handshakes(&mut self, now: Instant) -> bool {
        let mut progress = false;
        let mut still = VecDeque::with_capacity(self.pending.len());
        while let Some(mut p) = self.pending.pop_front() {
            if now >= p.deadline {
                let deadline = self.limits.handshake_deadline;
                self.log.line(
                    true,
                    format_args!("{} closed: no handshake within {deadline:?}", p.peer),
                );
                FoxgloveCounts::add(&self.counts.refused, 1);
                continue;
            }
            if p.refusal.is_none() {
                let mut buf = [0u8; 2048];
                let room = http::MAX_REQUEST_BYTES
                    .saturating_sub(p.received.len())
                    .clamp(1, buf.len());
                match p.stream.read(&mut buf[..room]) {
                    Ok(0) => continue, // gone
                    Ok(n) => {
                        progress = true;
                        p.received.extend_from_slice(&buf[..n]);
                        match self.decide(&p, now) {
                            Ok(None) => {}
                            Ok(Some(accepted)) => {
                                self.admit(p, &accepted, now);
                                continue;
                            }
                            Err(refusal) => p.refusal = Some(refusal),
                        }
                    }
                    Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => {}
                    Err(_) => continue,
                }
            }
            if let Some(reply) = &mut p.refusal {
                match reply.write_to(&mut p.stream) {
                    Ok(n) => progress |= n > 0,
                    Err(_) => continue,
                }
                if reply.len() == 0 {
                    let _ = p.stream.shutdown(Shutdown::Write);
                    continue;
                }
            }
            still.push_back(p);
        }
        self.pending = still;
        progress
    }

    /// Decides on a pending connection's request head: Ok(None) until it is complete, the
    /// accepted handshake, or the refusal to write.
    fn decide(&mut self, p: &Pending, now: Instant) -> Result<Option<http::Accepted>, OutBuf> {
        let refusal = match http::decide(&p.received, &self.origins) {
            Handshake::Incomplete => return Ok(None),
            Handshake::Accept(_) if self.clients.len() >= self.limits.max_clients && !self.yield_idle(now) => {
                http::Refusal::busy(&format!("{} clients", self.limits.max_clients))
            }
            Handshake::Accept(a) => return Ok(Some(a)),
            Handshake::Refuse(r) => r,
        };
        self.log.line(
            true,
            format_args!("{} refused ({}): {}", p.peer, refusal.status, refusal.reason),
        );
        FoxgloveCounts::add(&self.counts.refused, 1);
        Err(OutBuf {
            data: http::refusal(&refusal),
            sent: 0,
        })
    }

    /// Frees the place of the client idle longest, if one has held no subscription for
    /// `idle_yield`: it is dropped (after a best-effort close frame). False if none may yield.
    fn yield_idle(&mut self, now: Instant) -> bool {
        let oldest = self
            .clients
            .iter()
            .enumerate()
            .filter(|(_, c)| c.closing.is_none())
            .filter_map(|(i, c)| c.idle_since.map(|t| (i, t)))
            .filter(|(_, t)| now.duration_since(*t) >= self.limits.idle_yield)
            .min_by_key(|(_, t)| *t);
        let Some((i, _)) = oldest else {
            return false;
        };
        let mut c = self.clients.swap_remove(i);
        let idle = self.limits.idle_yield;
        self.log.line(
            true,
            format_args!(
                "client {} closed: the server is full and it held no subscription for {idle:?}",
                c.peer
            ),
        );
        FoxgloveCounts::add(&self.counts.closed, 1);
        ws::close_frame(
            1008,
            "the server is full and this client subscribed to nothing",
            &mut c.out.data,
        );
        let _ = c.out.write_to(&mut c.stream);
        self.first = 0;
        true
    }

    /// A client from an accepted handshake: its buffer starts with the 101 response, then
    /// `serverInfo` and `advertise`.
    fn admit(&mut self, p: Pending, accepted: &http::Accepted, now: Instant) {
        let mut decoder = Decoder::new(self.limits.max_message);
        // The client's first frames may have come with its request.
        decoder.push(p.received.get(accepted.head_len..).unwrap_or(&[]));
        let burst = READ_PER_TURN.min(self.limits.client_bytes_per_s.max(1));
        let message_burst = MESSAGES_PER_TURN.min(self.limits.client_messages_per_s.max(1));
        let mut out = http::switching(accepted);
        out.extend_from_slice(&self.welcome);
        let right = match &self.operate {
            Some(o) => o.access.right_of(p.peer, accepted.token.as_ref()),
            None => Right::Refused("this server is view-only".into()),
        };
        self.next_client += 1;
        let client = Client {
            key: self.next_client,
            stream: p.stream,
            peer: p.peer,
            right,
            param_subs: Vec::new(),
            sets: Bucket::new(SETS_PER_S, SETS_PER_S, now),
            decoder,
            subscriptions: Subscriptions::default(),
            out: OutBuf { data: out, sent: 0 },
            bytes: Bucket::new(self.limits.client_bytes_per_s, burst, now),
            messages: Bucket::new(self.limits.client_messages_per_s, message_burst, now),
            partial_since: None,
            stalled_since: None,
            idle_since: Some(now),
            closing: None,
        };
        self.log.line(false, format_args!("client {} connected", client.peer));
        FoxgloveCounts::add(&self.counts.clients, 1);
        self.clients.push(client);
    }

    /// Queues every waiting message to its subscribers; false once the monitor is gone.
    fn forward(&mut self) -> bool {
        let share = self.share();
        let room = self.limits.server_out_bytes;
        let mut total = self.out_bytes();
        for _ in 0..QUEUE {
            let m = match self.rx.try_recv() {
                Ok(m) => m,
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => return false,
            };
            if m.channel == channel_id(Stream::Params)
                && let Some(o) = self.operate.as_mut()
            {
                param_recorded(o, &mut self.clients, &m.json, share);
            }
            let payload = protocol::MESSAGE_DATA_HEADER + m.json.len();
            let frame = ws::encoded_len(payload);
            let (mut sent, mut dropped) = (0, 0);
            for c in &mut self.clients {
                let Some(subscription) = c.subscriptions.id_of(m.channel) else {
                    continue;
                };
                let queued = total + frame <= room
                    && c.queue(share, frame, |out| {
                        ws::encode_header(Kind::Binary, payload, out);
                        protocol::message_data(subscription, m.log_time_ns, &m.json, out);
                    });
                if queued {
                    total += frame;
                    sent += 1;
                } else {
                    dropped += 1;
                }
            }
            FoxgloveCounts::add(&self.counts.sent, sent);
            FoxgloveCounts::add(&self.counts.dropped, dropped);
        }
        true
    }

    /// One turn of every client, starting with a different one each turn.
    fn serve(&mut self, now: Instant) -> bool {
        let mut progress = false;
        let n = self.clients.len();
        let share = self.share();
        let mut gone = vec![false; n];
        for k in 0..n {
            let i = (self.first + k) % n;
            match self.serve_one(i, share, now) {
                Ok(p) => progress |= p,
                Err(why) => {
                    let c = &self.clients[i];
                    if !why.is_empty() {
                        self.log.line(true, format_args!("client {} closed: {why}", c.peer));
                        FoxgloveCounts::add(&self.counts.closed, 1);
                    } else {
                        self.log.line(false, format_args!("client {} left", c.peer));
                    }
                    gone[i] = true;
                }
            }
        }
        if gone.iter().any(|g| *g) {
            let mut i = 0;
            self.clients.retain(|_| {
                i += 1;
                !gone[i - 1]
            });
        }
        self.first = if self.clients.is_empty() {
            0
        } else {
            (self.first + 1) % self.clients.len()
        };
        progress
    }

    /// Writes, reads and handles a bounded amount for client `i`; Err: drop it (why, empty when
    /// it left by itself).
    fn serve_one(&mut self, i: usize, share: usize, now: Instant) -> Result<bool, String> {
        let limits = &self.limits;
        let c = &mut self.clients[i];
        let mut progress = false;
        if c.out.len() > 0 {
            match c.out.write_to(&mut c.stream) {
                Ok(n) => progress |= n > 0,
                Err(_) => return Err(String::new()),
            }
        }
        if c.out.len() < share / 2 {
            c.stalled_since = None;
        } else if now.duration_since(*c.stalled_since.get_or_insert(now)) >= limits.send_stall && c.closing.is_none() {
            return Err(format!(
                "too slow: its buffer stayed at least half its share of {share} bytes for {:?}",
                limits.send_stall
            ));
        }
        if let Some(by) = c.closing {
            return if c.out.len() == 0 || now >= by {
                Err(String::new())
            } else {
                Ok(progress)
            };
        }
        // Read what the client's byte budget, message budget and decoder take this turn.
        let budget = c.bytes.available(now).min(c.decoder.space()).min(READ_PER_TURN);
        let messages = c.messages.available(now).min(MESSAGES_PER_TURN);
        if budget > 0 && messages > 0 {
            let mut buf = [0u8; READ_PER_TURN];
            match c.stream.read(&mut buf[..budget]) {
                Ok(0) => return Err(String::new()),
                Ok(n) => {
                    c.bytes.take(n);
                    c.decoder.push(&buf[..n]);
                    progress = true;
                }
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => {}
                Err(_) => return Err(String::new()),
            }
        }
        let mut handled = 0;
        while handled < messages {
            match c.decoder.next() {
                Ok(Some(m)) => {
                    handled += 1;
                    c.partial_since = None;
                    let turn = Turn {
                        advertised: &self.advertised,
                        share,
                        now,
                        log: &mut self.log,
                        counts: &self.counts,
                    };
                    let statuses = handle(c, m, turn, self.operate.as_mut());
                    FoxgloveCounts::add(&self.counts.statuses, statuses);
                }
                Ok(None) => {
                    if c.decoder.in_progress() {
                        let since = *c.partial_since.get_or_insert(now);
                        if now.duration_since(since) >= limits.message_deadline {
                            c.close(1008, "a message not completed in time", now);
                            FoxgloveCounts::add(&self.counts.closed, 1);
                            let deadline = limits.message_deadline;
                            self.log.line(
                                true,
                                format_args!("client {} closed: a message not completed within {deadline:?}", c.peer),
                            );
                        }
                    } else {
                        c.partial_since = None;
                    }
                    break;
                }
                Err(v) => {
                    self.log.line(
                        true,
                        format_args!("client {} closed ({}): {}", c.peer, v.code, v.reason),
                    );
                    FoxgloveCounts::add(&self.counts.closed, 1);
                    c.close(v.code, v.reason, now);
                    break;
                }
            }
        }
        c.messages.take(handled);
        if c.subscriptions.count() > 0 || !c.param_subs.is_empty() {
            c.idle_since = None;
        } else {
            c.idle_since.get_or_insert(now);
        }
        Ok(progress)
    }

    fn publish_levels(&self) {
        let counts = &self.counts;
        let subscriptions: usize = self.clients.iter().map(|c| c.subscriptions.count()).sum();
        let held: usize = self.clients.iter().map(|c| c.decoder.buffered()).sum::<usize>()
            + self.pending.iter().map(|p| p.received.len()).sum::<usize>();
        FoxgloveCounts::level(&counts.clients_now, None, self.clients.len());
        FoxgloveCounts::level(&counts.pending_now, None, self.pending.len());
        FoxgloveCounts::level(
            &counts.subscriptions_now,
            Some(&counts.peak_subscriptions),
            subscriptions,
        );
        FoxgloveCounts::level(&counts.out_bytes_now, Some(&counts.peak_out_bytes), self.out_bytes());
        FoxgloveCounts::level(&counts.in_bytes_now, Some(&counts.peak_in_bytes), held);
    }
}

/// What handling one client's message may use of the server.
struct Turn<'a> {
    advertised: &'a [u32],
    share: usize,
    now: Instant,
    log: &'a mut Log,
    counts: &'a FoxgloveCounts,
}

/// Handles one message or control frame of client `c`; returns the status messages sent.
fn handle(c: &mut Client, m: Incoming, turn: Turn<'_>, operate: Option<&mut Operate>) -> u64 {
    let Turn {
        advertised,
        share,
        now,
        log,
        counts,
    } = turn;
    let statuses: Vec<Status> = match m {
        Incoming::Text(text) => match (protocol::decode(&text), operate) {
            (Ok(op @ (ClientOp::Subscribe(_) | ClientOp::Unsubscribe(_))), _) => {
                c.subscriptions.apply(op, |id| advertised.contains(&id))
            }
            (
                Ok(
                    op @ (ClientOp::GetParameters(..)
                    | ClientOp::SetParameters(..)
                    | ClientOp::SubscribeParameters(_)
                    | ClientOp::UnsubscribeParameters(_)),
                ),
                Some(o),
            ) => o.parameters(c, op, share, now, log, counts),
            (Ok(op), _) => {
                let s = c.subscriptions.apply(op, |id| advertised.contains(&id));
                let why = s.first().map_or("", |s| &s.message);
                log.line(true, format_args!("client {}: {why}", c.peer));
                s
            }
            (Err(e), _) => vec![protocol::refused(&format!("a text message that does not decode ({e})"))],
        },
        Incoming::Binary(b) => match (b.first(), operate) {
            (Some(2), Some(o)) => o.service_call(c, &b, share, log, counts),
            (first, _) => {
                let what = match first {
                    Some(1) => "a client publish (binary opcode 1)".to_owned(),
                    Some(2) => "a service call (binary opcode 2)".to_owned(),
                    Some(op) => format!("a binary message of opcode {op}"),
                    None => "an empty binary message".to_owned(),
                };
                log.line(true, format_args!("client {}: {what} refused", c.peer));
                vec![protocol::refused(&what)]
            }
        },
        Incoming::Ping(payload) => {
            c.queue(share, ws::encoded_len(payload.len()), |out| {
                ws::encode(Kind::Pong, &payload, out)
            });
            Vec::new()
        }
        Incoming::Pong => Vec::new(),
        Incoming::Close(_) => {
            c.close(1000, "", now);
            Vec::new()
        }
    };
    let mut sent = 0;
    for s in statuses {
        sent += u64::from(c.queue_text(share, &s.to_json()));
    }
    sent
}

#[cfg(test)]
mod tests {
    use super::*;
    use tungstenite::{Message, WebSocket};
    use twip_monitor::fixtures::{MS, state};
    use twip_monitor::ingest::Lifecycle;
    use twip_monitor::intake::Intake;
    use twip_monitor::record::Recorder;
    use twip_shared_types::operate::{FixedText, OperatorReply, OperatorRequest, ReplyStatus, RequestKind, Requester};

    fn text(ws: &mut WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>) -> serde_json::Value {
        match ws.read() {
            Ok(Message::Text(t)) => serde_json::from_str(&t).unwrap_or_default(),
            other => panic!("expected a text message, got {other:?}"),
        }
    }
    type Ws = WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>;

    fn connect(addr: SocketAddr, path: &str) -> Ws {
        let url = format!("ws://{addr}{path}");
        let mut request =
            tungstenite::client::IntoClientRequest::into_client_request(url.as_str()).unwrap_or_else(|e| panic!("{e}"));
        request.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            "foxglove.sdk.v1".parse().unwrap_or_else(|_| panic!()),
        );
        let (mut ws, _) = tungstenite::connect(request).unwrap_or_else(|e| panic!("{e}"));
        if let tungstenite::stream::MaybeTlsStream::Plain(tcp) = ws.get_mut() {
            tcp.set_read_timeout(Some(Duration::from_secs(5)))
                .unwrap_or_else(|e| panic!("{e}"));
        }
        ws
    }

    /// A server with a control link to a fake rig, whose controller answers each change with
    /// `status` after the link was pumped.
    fn operable(access: Access) -> (FoxgloveServer, ControlLink) {
        let setup = ControlSetup {
            access,
            values: vec![("controller.r", "1.0".into()), ("controller.switching", "true".into())],
        };
        let any_port = SocketAddr::from(([127, 0, 0, 1], 0));
        FoxgloveServer::start_operable(any_port, &[], Limits::default(), OriginPolicy::default(), setup)
            .unwrap_or_else(|e| panic!("{e:#}"))
    }

    /// Answers every request waiting on `link` with `status` and `text`; the requests.
    fn answer(link: &ControlLink, status: ReplyStatus, text: &str) -> Vec<OperatorRequest> {
        let mut asked = Vec::new();
        link.take_requests(|r| asked.push(r));
        for r in &asked {
            link.reply(OperatorReply {
                id: r.id,
                status: status as u32,
                text: FixedText::new(text),
                ..OperatorReply::default()
            });
        }
        asked
    }

    /// Text messages until `want` matches one (within the read timeout); the others are returned.
    fn until(ws: &mut Ws, want: impl Fn(&serde_json::Value) -> bool) -> (serde_json::Value, Vec<serde_json::Value>) {
        let mut passed = Vec::new();
        loop {
            let v = text(ws);
            if want(&v) {
                return (v, passed);
            }
            passed.push(v);
        }
    }

    #[test]
    fn a_flood_of_sets_is_one_at_a_time_and_each_refusal_answered() {
        let (server, link) = operable(Access::Loopback);
        let mut ws = connect(server.addr(), "/");
        let info = text(&mut ws);
        assert_eq!(
            info["capabilities"],
            serde_json::json!(["parameters", "parametersSubscribe", "services"])
        );
        for k in 0..40 {
            let m = serde_json::json!({"op": "setParameters", "parameters": [{"name": "controller.r", "value": 2.0}], "id": format!("f{k}")});
            if let Err(e) = ws.send(Message::Text(m.to_string())) {
                panic!("{e}");
            }
        }
        // The refusals of f1.. come at once; f0 waits for the controller.
        let (last, _) = until(&mut ws, |v| v["id"] == "f39");
        assert_eq!(last["op"], "parameterValues");
        let sent = loop {
            let asked = answer(&link, ReplyStatus::Done, "ok");
            if !asked.is_empty() {
                break asked;
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        assert_eq!(sent.len(), 1, "one change at a time");
        assert_eq!(
            (sent[0].key.text(), sent[0].value.text()),
            (Some("controller.r"), Some("2.0"))
        );
        assert_eq!(sent[0].requester, Requester::Foxglove as u32);
        assert_eq!(
            sent[0]
                .origin
                .text()
                .map(|o| o.starts_with("foxglove client 127.0.0.1:")),
            Some(true)
        );
        let (f0, statuses) = until(&mut ws, |v| v["id"] == "f0");
        assert!(statuses.is_empty(), "{statuses:?}");
        assert_eq!(f0["parameters"][0]["value"], 2.0);
        assert_eq!(FoxgloveCounts::get(&server.counts().changes_sent), 1);
    }

    #[test]
    fn the_estop_service_is_never_refused_and_an_estop_is_never_replaced_by_a_stop() {
        let (server, link) = operable(Access::Off);
        let mut ws = connect(server.addr(), "/");
        let services = until(&mut ws, |v| v["op"] == "advertiseServices").0;
        assert_eq!(services["services"][0]["name"], "/twip/estop");
        let call = |ws: &mut Ws, service: u32| {
            let mut b = vec![2];
            for w in [service, 9, 4] {
                b.extend_from_slice(&w.to_le_bytes());
            }
            b.extend_from_slice(b"json{}");
            if let Err(e) = ws.send(Message::Binary(b)) {
                panic!("{e}");
            }
            match ws.read() {
                Ok(Message::Binary(r)) => r,
                other => panic!("{other:?}"),
            }
        };
        let r = call(&mut ws, 1);
        assert_eq!((r[0], &r[13..17]), (3, &b"json"[..]));
        let r = call(&mut ws, 2);
        assert_eq!(r[0], 3);
        let stop = link.take_stop().unwrap_or_else(|| panic!("no stop"));
        assert_eq!(
            stop.kind,
            RequestKind::EmergencyStop as u32,
            "the stop after it did not replace it"
        );
        assert_eq!(stop.requester, Requester::Foxglove as u32);
        assert!(link.take_stop().is_none());
        let _ = call(&mut ws, 2);
        assert_eq!(link.take_stop().map(|s| s.kind), Some(RequestKind::Stop as u32));
        // An unknown service: a serviceCallFailure, nothing asked.
        let mut b = vec![2];
        for w in [7u32, 1, 0] {
            b.extend_from_slice(&w.to_le_bytes());
        }
        if let Err(e) = ws.send(Message::Binary(b)) {
            panic!("{e}");
        }
        assert_eq!(text(&mut ws)["op"], "serviceCallFailure");
        assert!(link.take_stop().is_none());
    }

    #[test]
    fn the_shipped_layout_plots_only_recorded_fields() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/foxglove-layout.json");
        let layout: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap_or_default()).unwrap_or_default();
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let channels = Recorder::create(dir.path())
            .unwrap_or_else(|e| panic!("{e}"))
            .channels();
        let mut plotted = 0;
        for (id, config) in layout["configById"].as_object().cloned().unwrap_or_default() {
            for p in config["paths"].as_array().cloned().unwrap_or_default() {
                let value = p["value"].as_str().unwrap_or("");
                // "/topic{filter}.field" or "/topic.field"
                let (topic, field) = match value.split_once('{') {
                    Some((topic, rest)) => (topic, rest.rsplit_once("}.").map_or("", |(_, f)| f)),
                    None => value.split_once('.').unwrap_or((value, "")),
                };
                let channel = channels.iter().find(|c| c.topic == topic);
                let schema: serde_json::Value = channel
                    .and_then(|c| serde_json::from_str(&c.schema).ok())
                    .unwrap_or_default();
                assert!(
                    schema["properties"].get(field).is_some(),
                    "{id}: {value} is not a recorded field"
                );
                plotted += 1;
            }
        }
        // φ, x, φ̇, ẋ, u with u0 and u1, s (the run plot of report.md) and two timing lines.
        assert_eq!(plotted, 4 + 3 + 1 + 2);
    }

    #[test]
    fn a_client_subscribes_to_the_state_channel_and_receives_the_recorded_samples() {
        let dir = match tempfile::tempdir() {
            Ok(d) => d,
            Err(e) => panic!("{e}"),
        };
        let recorder = match Recorder::create(dir.path()) {
            Ok(r) => r,
            Err(e) => panic!("{e}"),
        };
        let mut intake = Intake::new(recorder, Lifecycle::new(0, u64::MAX / 4));
        let any_port = SocketAddr::from(([127, 0, 0, 1], 0));
        let server = match FoxgloveServer::start(any_port, &intake.channels()) {
            Ok(s) => s,
            Err(e) => panic!("{e:#}"),
        };
        if let Some(sink) = server.sink() {
            intake.set_live(sink);
        }

        // A client as Foxglove connects: offering the SDK's subprotocol.
        let url = format!("ws://{}/", server.addr());
        let mut request = match tungstenite::client::IntoClientRequest::into_client_request(url.as_str()) {
            Ok(r) => r,
            Err(e) => panic!("{e}"),
        };
        request.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            "foxglove.sdk.v1".parse().unwrap_or_else(|_| panic!()),
        );
        let (mut ws, response) = match tungstenite::connect(request) {
            Ok(c) => c,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(
            response
                .headers()
                .get("Sec-WebSocket-Protocol")
                .and_then(|v| v.to_str().ok()),
            Some("foxglove.sdk.v1")
        );
        let info = text(&mut ws);
        assert_eq!(info["op"], "serverInfo");
        let advertise = text(&mut ws);
        assert_eq!(advertise["op"], "advertise");
        let channels = advertise["channels"].as_array().cloned().unwrap_or_default();
        let topics: Vec<&str> = channels.iter().filter_map(|c| c["topic"].as_str()).collect();
        assert_eq!(
            topics,
            ["/state", "/torque", "/stats", "/events", "/heartbeat", "/params"]
        );
        let state_channel = channels
            .iter()
            .find(|c| c["topic"] == "/state")
            .cloned()
            .unwrap_or_default();
        assert_eq!(state_channel["schemaName"], "twip.StateSample");
        assert_eq!(state_channel["encoding"], "json");
        assert_eq!(state_channel["schemaEncoding"], "jsonschema");
        // The schema is the MCAP file's: a JSON Schema naming the state's fields.
        let schema: serde_json::Value =
            serde_json::from_str(state_channel["schema"].as_str().unwrap_or("")).unwrap_or_default();
        assert!(schema["properties"].get("phi_rad").is_some(), "{schema}");
        let subscribe = serde_json::json!({
            "op": "subscribe",
            "subscriptions": [{ "id": 7, "channelId": state_channel["id"] }],
        });
        if let Err(e) = ws.send(Message::Text(subscribe.to_string())) {
            panic!("{e}");
        }
        // The server reads the subscription within a poll; until then samples go to nobody.
        std::thread::sleep(Duration::from_millis(200));

        let phi = |k: u64| 0.001 * k as f64 - 0.01;
        for k in 0..50 {
            let s = state(k, k * MS, [phi(k), 0.5, 0.25 * k as f64, -1.0], 0.125, 0);
            intake.state(&s, s.sampled_ns + 1_000);
        }
        if let tungstenite::stream::MaybeTlsStream::Plain(tcp) = ws.get_mut()
            && let Err(e) = tcp.set_read_timeout(Some(Duration::from_secs(5)))
        {
            panic!("{e}");
        }
        for k in 0..50_u64 {
            let frame = match ws.read() {
                Ok(Message::Binary(b)) => b,
                other => panic!("sample {k}: expected messageData, got {other:?}"),
            };
            assert_eq!(frame[0], 1, "opcode messageData");
            assert_eq!(frame[1..5], 7_u32.to_le_bytes(), "the client's subscription id");
            let sampled = twip_monitor::fixtures::START + k * MS;
            assert_eq!(frame[5..13], (sampled + 1_000).to_le_bytes(), "log time = receive time");
            let v: serde_json::Value = serde_json::from_slice(&frame[13..]).unwrap_or_default();
            assert_eq!(v["seq"].as_u64(), Some(k));
            // serde_json's default reader may round the last bit of what it reads.
            let near = |name: &str, want: f64| {
                let got = v[name].as_f64().unwrap_or(f64::NAN);
                assert!(
                    (got - want).abs() <= 2.0 * f64::EPSILON * want.abs(),
                    "{name}: {got} vs {want}"
                );
            };
            near("phi_rad", phi(k));
            near("x_m", 0.25 * k as f64);
            near("applied_torque_nm", 0.125);
        }
        assert_eq!(server.counts().dropped.load(Ordering::Relaxed), 0);
        assert_eq!(server.counts().sent.load(Ordering::Relaxed), 50);
        assert_eq!(server.counts().clients.load(Ordering::Relaxed), 1);
        drop(server);

        // Without a known subprotocol the handshake is refused.
        let again = FoxgloveServer::start(any_port, &[]).unwrap_or_else(|e| panic!("{e:#}"));
        let refused = tungstenite::connect(format!("ws://{}/", again.addr()));
        assert!(refused.is_err());
    }
}
