//! The monitor's live Foxglove server: the Foxglove WebSocket protocol (foxglove/ws-protocol,
//! subprotocol `foxglove.sdk.v1` as the Foxglove SDK speaks it, or the older
//! `foxglove.websocket.v1`) serving the run's channels with the topics, schema names and JSON
//! Schemas of `run.mcap` (`[monitor] foxglove = "host:port"`).
//!
//! The server side of the spec only: `serverInfo` and `advertise` on connect, `subscribe` and
//! `unsubscribe` from the client, each message a binary `messageData` frame (opcode 1, the
//! subscription id as u32 LE, the log time as u64 LE ns, the message's JSON). It runs on a
//! thread of its own; the monitor hands it each recorded message through a bounded queue and
//! never waits: a full queue, or a client whose socket buffer is full, drops the message for it,
//! and the drops are counted.

use anyhow::Context;
use serde::Deserialize;
use std::collections::HashMap;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::Duration;
use tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tungstenite::protocol::WebSocketConfig;
use tungstenite::{Message, WebSocket};
use twip_monitor::record::{ChannelInfo, LiveSink, Stream};
use twip_shared_types::TimeNs;

/// The subprotocols the server speaks, in order of preference.
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1", "foxglove.websocket.v1"];
/// Messages waiting for the server thread; beyond, new ones are dropped (and counted).
const QUEUE: usize = 8192;
/// A client's unsent bytes beyond this: its messages are dropped (and counted).
const CLIENT_BUFFER_BYTES: usize = 8 << 20;
/// How long the server waits for a message before it looks at its sockets again.
const POLL: Duration = Duration::from_millis(5);
/// A client has this long to finish its WebSocket handshake.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(2);

/// One recorded message on its way to the clients.
struct Outgoing {
    channel: u32,
    log_time_ns: TimeNs,
    json: Vec<u8>,
}

/// What the server did, for the monitor's log and summary.
#[derive(Debug, Default)]
pub struct FoxgloveCounts {
    /// Clients that completed the handshake.
    pub clients: AtomicU64,
    /// `messageData` frames queued to clients.
    pub sent: AtomicU64,
    /// Messages dropped: the queue was full, or a client's buffer was.
    pub dropped: AtomicU64,
}

/// The running server; stopped and joined on drop.
pub struct FoxgloveServer {
    addr: SocketAddr,
    queue: Option<SyncSender<Outgoing>>,
    counts: Arc<FoxgloveCounts>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

/// The channel id of a stream (ids are 1-based, in [`ChannelInfo`] order).
fn channel_id(stream: Stream) -> u32 {
    match stream {
        Stream::State => 1,
        Stream::Torque => 2,
        Stream::Stats => 3,
        Stream::Events => 4,
        Stream::Heartbeat => 5,
    }
}

impl FoxgloveServer {
    /// Listens on `addr` (port 0: any free port) and serves `channels`.
    pub fn start(addr: SocketAddr, channels: &[ChannelInfo]) -> anyhow::Result<Self> {
        let listener = TcpListener::bind(addr)
            .with_context(|| format!("cannot listen on {addr} for Foxglove (monitor.foxglove)"))?;
        listener.set_nonblocking(true)?;
        let addr = listener.local_addr()?;
        let (queue, rx) = std::sync::mpsc::sync_channel(QUEUE);
        let counts = Arc::new(FoxgloveCounts::default());
        let stop = Arc::new(AtomicBool::new(false));
        let advertise = advertise_json(channels);
        let server = Server {
            listener,
            rx,
            clients: Vec::new(),
            advertise,
            counts: Arc::clone(&counts),
        };
        let stop_flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("foxglove".into())
            .spawn(move || server.run(&stop_flag))
            .context("cannot start the Foxglove server thread")?;
        Ok(Self {
            addr,
            queue: Some(queue),
            counts,
            stop,
            thread: Some(thread),
        })
    }

    /// Where it listens.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// What it did so far.
    pub fn counts(&self) -> &FoxgloveCounts {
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
                    counts.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }))
    }
}

impl Drop for FoxgloveServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        self.queue = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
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

/// A `messageData` frame: opcode 1, subscription id (u32 LE), log time (u64 LE ns), payload.
fn message_data(subscription: u32, log_time_ns: TimeNs, payload: &[u8]) -> Vec<u8> {
    let mut frame = Vec::with_capacity(13 + payload.len());
    frame.push(1);
    frame.extend_from_slice(&subscription.to_le_bytes());
    frame.extend_from_slice(&log_time_ns.to_le_bytes());
    frame.extend_from_slice(payload);
    frame
}

/// What a client may send (other operations are ignored).
#[derive(Deserialize)]
#[serde(tag = "op", rename_all = "camelCase")]
enum ClientOp {
    Subscribe {
        subscriptions: Vec<Subscription>,
    },
    Unsubscribe {
        #[serde(rename = "subscriptionIds")]
        subscription_ids: Vec<u32>,
    },
}

#[derive(Deserialize)]
struct Subscription {
    id: u32,
    #[serde(rename = "channelId")]
    channel_id: u32,
}

struct Client {
    ws: WebSocket<TcpStream>,
    /// Subscription id by channel id.
    subscriptions: HashMap<u32, u32>,
}

struct Server {
    listener: TcpListener,
    rx: Receiver<Outgoing>,
    clients: Vec<Client>,
    advertise: String,
    counts: Arc<FoxgloveCounts>,
}

impl Server {
    fn run(mut self, stop: &AtomicBool) {
        while !stop.load(Ordering::Relaxed) {
            self.accept();
            match self.rx.recv_timeout(POLL) {
                Ok(first) => {
                    self.send(&first);
                    while let Ok(next) = self.rx.try_recv() {
                        self.send(&next);
                    }
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            self.serve_clients();
        }
        for c in &mut self.clients {
            let _ = c.ws.close(None);
            let _ = c.ws.flush();
        }
    }

    fn accept(&mut self) {
        while let Ok((stream, peer)) = self.listener.accept() {
            match self.handshake(stream) {
                Ok(client) => {
                    self.counts.clients.fetch_add(1, Ordering::Relaxed);
                    tracing::info!("foxglove: client {peer} connected");
                    self.clients.push(client);
                }
                Err(e) => tracing::warn!("foxglove: client {peer} refused: {e:#}"),
            }
        }
    }

    fn handshake(&self, stream: TcpStream) -> anyhow::Result<Client> {
        stream.set_nonblocking(false)?;
        stream.set_read_timeout(Some(HANDSHAKE_TIMEOUT))?;
        stream.set_write_timeout(Some(HANDSHAKE_TIMEOUT))?;
        let _ = stream.set_nodelay(true);
        let choose = |request: &Request, mut response: Response| -> Result<Response, ErrorResponse> {
            let offered: Vec<String> = request
                .headers()
                .get_all("Sec-WebSocket-Protocol")
                .iter()
                .filter_map(|v| v.to_str().ok())
                .flat_map(|v| v.split(',').map(|p| p.trim().to_owned()))
                .collect();
            match SUBPROTOCOLS.iter().find(|p| offered.iter().any(|o| o == *p)) {
                Some(p) => {
                    if let Ok(value) = p.parse() {
                        response.headers_mut().insert("Sec-WebSocket-Protocol", value);
                    }
                    Ok(response)
                }
                None => {
                    let mut refusal = ErrorResponse::new(Some(format!(
                        "offer one of the subprotocols {SUBPROTOCOLS:?} (Sec-WebSocket-Protocol)"
                    )));
                    *refusal.status_mut() = tungstenite::http::StatusCode::BAD_REQUEST;
                    Err(refusal)
                }
            }
        };
        let config = WebSocketConfig {
            max_write_buffer_size: CLIENT_BUFFER_BYTES,
            ..WebSocketConfig::default()
        };
        let mut ws = tungstenite::accept_hdr_with_config(stream, choose, Some(config))
            .map_err(|e| anyhow::anyhow!("WebSocket handshake: {e}"))?;
        let info = serde_json::json!({
            "op": "serverInfo",
            "name": "twip-rig monitor",
            "capabilities": [],
            "supportedEncodings": [],
            "metadata": {},
            "sessionId": format!("{}", std::process::id()),
        });
        ws.send(Message::Text(info.to_string()))?;
        ws.send(Message::Text(self.advertise.clone()))?;
        ws.get_mut().set_nonblocking(true)?;
        Ok(Client {
            ws,
            subscriptions: HashMap::new(),
        })
    }

    /// Queues `m` to every client subscribed to its channel.
    fn send(&mut self, m: &Outgoing) {
        for c in &mut self.clients {
            let Some(&subscription) = c.subscriptions.get(&m.channel) else {
                continue;
            };
            match c
                .ws
                .write(Message::Binary(message_data(subscription, m.log_time_ns, &m.json)))
            {
                Ok(()) => {
                    self.counts.sent.fetch_add(1, Ordering::Relaxed);
                }
                Err(tungstenite::Error::Io(e)) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    self.counts.sent.fetch_add(1, Ordering::Relaxed);
                }
                Err(_) => {
                    self.counts.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    /// Flushes each client and reads what it sent; drops the clients that are gone.
    fn serve_clients(&mut self) {
        self.clients.retain_mut(|c| {
            match c.ws.flush() {
                Ok(()) => {}
                Err(tungstenite::Error::Io(e)) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(_) => return false,
            }
            loop {
                match c.ws.read() {
                    Ok(Message::Text(text)) => match serde_json::from_str::<ClientOp>(&text) {
                        Ok(ClientOp::Subscribe { subscriptions }) => {
                            for s in subscriptions {
                                c.subscriptions.insert(s.channel_id, s.id);
                            }
                        }
                        Ok(ClientOp::Unsubscribe { subscription_ids }) => {
                            c.subscriptions.retain(|_, id| !subscription_ids.contains(id));
                        }
                        Err(_) => {} // an operation this server does not offer
                    },
                    Ok(Message::Close(_)) => return false,
                    Ok(_) => {}
                    Err(tungstenite::Error::Io(e)) if e.kind() == std::io::ErrorKind::WouldBlock => return true,
                    Err(_) => return false,
                }
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use twip_monitor::fixtures::{MS, state};
    use twip_monitor::ingest::Lifecycle;
    use twip_monitor::intake::Intake;
    use twip_monitor::record::Recorder;

    fn text(ws: &mut WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>) -> serde_json::Value {
        match ws.read() {
            Ok(Message::Text(t)) => serde_json::from_str(&t).unwrap_or_default(),
            other => panic!("expected a text message, got {other:?}"),
        }
    }

    #[test]
    fn the_shipped_layout_plots_only_recorded_fields() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/foxglove-layout.json");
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
        assert_eq!(topics, ["/state", "/torque", "/stats", "/events", "/heartbeat"]);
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
