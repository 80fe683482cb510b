//! The monitor's live Foxglove server against hostile clients on 127.0.0.1 (issue 22 §2):
//! half requests and a trickler, a flood of small frames, many unsubscribes, slow consumers,
//! unfinished messages, too many clients and churn, foreign origins, repeated ids, commands and
//! plain HTTP. Each attack runs while a good client is subscribed: the test feeds it in step
//! (never more than [`WINDOW`] messages ahead of what it received, a wall deadline as the wedge
//! guard), so "not held up" is measured in messages, not in seconds. The last test runs the
//! real rig under attack and checks that the monitor ends on time with its summary and report.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

mod common;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tungstenite::Message;
use twip_monitor::record::{LiveSink, Recorder, Stream};
use twip_monitor_service::foxglove::{FoxgloveCounts, FoxgloveServer, Limits, OriginPolicy};

/// How far the feeder may run ahead of the good client, messages.
const WINDOW: u64 = 200;
/// The wedge guard of each attack: far beyond what a working server needs.
const GUARD: Duration = Duration::from_secs(30);

type Ws = tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>;

/// A server on a free port serving the recorder's channels, and the sink that feeds it.
struct Harness {
    server: FoxgloveServer,
    sink: LiveSink,
    _dir: tempfile::TempDir,
    fed: u64,
}

impl Harness {
    fn start() -> Self {
        Self::start_with(Limits::default())
    }

    fn start_with(limits: Limits) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let channels = Recorder::create(dir.path()).unwrap().channels();
        let any_port = SocketAddr::from(([127, 0, 0, 1], 0));
        let server = FoxgloveServer::start_with(any_port, &channels, limits, OriginPolicy::default()).unwrap();
        let sink = server.sink().unwrap();
        Self {
            server,
            sink,
            _dir: dir,
            fed: 0,
        }
    }

    fn addr(&self) -> SocketAddr {
        self.server.addr()
    }

    fn counts(&self) -> &FoxgloveCounts {
        self.server.counts()
    }

    /// Feeds `n` state messages of about `pad` bytes each, never more than [`WINDOW`] ahead of
    /// `good`, and waits until it has them all. Err: the good client fell behind for [`GUARD`].
    fn feed_in_step(&mut self, good: &GoodClient, n: u64, pad: usize) -> Result<(), String> {
        let start = Instant::now();
        let padding = "x".repeat(pad);
        let end = self.fed + n;
        while self.fed < end {
            while self.fed >= good.received() + WINDOW {
                if start.elapsed() > GUARD {
                    return Err(self.behind(good, start));
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            let json = format!(r#"{{"seq":{},"pad":"{padding}"}}"#, self.fed);
            (self.sink)(Stream::State, self.fed, json.as_bytes());
            self.fed += 1;
            // Two of the rig's messages a millisecond, about.
            if self.fed.is_multiple_of(2) {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        while good.received() < end {
            if start.elapsed() > GUARD {
                return Err(self.behind(good, start));
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        good.check()
    }

    fn behind(&self, good: &GoodClient, start: Instant) -> String {
        format!(
            "the good client fell behind: it received {} of {} messages fed in {:.1} s ({:?})",
            good.received(),
            self.fed,
            start.elapsed().as_secs_f64(),
            good.check()
        )
    }
}

/// Connects as Foxglove does: the SDK's subprotocol, `origin` if any.
fn connect(addr: SocketAddr, origin: Option<&str>) -> Result<Ws, tungstenite::Error> {
    let mut request =
        tungstenite::client::IntoClientRequest::into_client_request(format!("ws://{addr}/").as_str()).unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    if let Some(o) = origin {
        request.headers_mut().insert("Origin", o.parse().unwrap());
    }
    tungstenite::connect(request).map(|(ws, _)| ws)
}

fn read_json(ws: &mut Ws) -> serde_json::Value {
    loop {
        match ws.read().unwrap() {
            Message::Text(t) => return serde_json::from_str(&t).unwrap(),
            Message::Ping(_) | Message::Pong(_) => {}
            other => panic!("expected a text message, got {other:?}"),
        }
    }
}

/// Connects, reads `serverInfo` and `advertise`, and returns the channel id of each topic.
fn open(addr: SocketAddr) -> (Ws, std::collections::HashMap<String, u64>) {
    let mut ws = connect(addr, None).unwrap();
    assert_eq!(read_json(&mut ws)["op"], "serverInfo");
    let advertise = read_json(&mut ws);
    assert_eq!(advertise["op"], "advertise");
    let ids = advertise["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c["topic"].as_str().unwrap().to_owned(), c["id"].as_u64().unwrap()))
        .collect();
    (ws, ids)
}

fn subscribe(ws: &mut Ws, pairs: &[(u64, u64)]) {
    let list: Vec<_> = pairs
        .iter()
        .map(|(id, channel)| serde_json::json!({"id": id, "channelId": channel}))
        .collect();
    let m = serde_json::json!({"op": "subscribe", "subscriptions": list});
    ws.send(Message::Text(m.to_string())).unwrap();
}

/// The next `status` message, within `limit`; None if none came.
fn next_status(ws: &mut Ws, limit: Duration) -> Option<serde_json::Value> {
    set_timeout(ws, Some(Duration::from_millis(200)));
    let deadline = Instant::now() + limit;
    while Instant::now() < deadline {
        match ws.read() {
            Ok(Message::Text(t)) => {
                let v: serde_json::Value = serde_json::from_str(&t).unwrap();
                if v["op"] == "status" {
                    return Some(v);
                }
            }
            Ok(_) => {}
            Err(tungstenite::Error::Io(e))
                if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
            Err(_) => return None,
        }
    }
    None
}

fn set_timeout(ws: &mut Ws, t: Option<Duration>) {
    if let tungstenite::stream::MaybeTlsStream::Plain(tcp) = ws.get_mut() {
        tcp.set_read_timeout(t).unwrap();
    }
}

/// A well-behaved client subscribed to `/state` (id 1) on a thread of its own, checking that
/// the messages come in order; [`received`](Self::received) is the next one it expects.
struct GoodClient {
    received: Arc<AtomicU64>,
    error: Arc<Mutex<Option<String>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl GoodClient {
    fn connect(addr: SocketAddr) -> Self {
        let (mut ws, ids) = open(addr);
        subscribe(&mut ws, &[(1, ids["/state"])]);
        set_timeout(&mut ws, Some(Duration::from_millis(100)));
        let received = Arc::new(AtomicU64::new(0));
        let error = Arc::new(Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let (r, e, s) = (Arc::clone(&received), Arc::clone(&error), Arc::clone(&stop));
        let thread = std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                match ws.read() {
                    Ok(Message::Binary(frame)) => {
                        let v: serde_json::Value = serde_json::from_slice(&frame[13..]).unwrap();
                        // The first message is the first fed after the subscription took
                        // effect; from it on, every one in order.
                        let want = r.load(Ordering::Relaxed);
                        let seq = v["seq"].as_u64().unwrap_or(u64::MAX);
                        let in_order = seq == want || (want == 0 && seq != u64::MAX);
                        if frame[0] != 1 || frame[1..5] != 1u32.to_le_bytes() || !in_order {
                            *e.lock().unwrap() = Some(format!("message {want}: got {v} (header {:?})", &frame[..5]));
                            return;
                        }
                        r.store(seq + 1, Ordering::Relaxed);
                    }
                    Ok(_) => {}
                    Err(tungstenite::Error::Io(err))
                        if matches!(
                            err.kind(),
                            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                        ) => {}
                    Err(err) => {
                        *e.lock().unwrap() = Some(format!("the good client's connection failed: {err}"));
                        return;
                    }
                }
            }
        });
        Self {
            received,
            error,
            stop,
            thread: Some(thread),
        }
    }

    fn received(&self) -> u64 {
        self.received.load(Ordering::Relaxed)
    }

    fn check(&self) -> Result<(), String> {
        self.error.lock().unwrap().clone().map_or(Ok(()), Err)
    }
}

impl Drop for GoodClient {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A masked client frame (RFC 6455 §5.2), by tungstenite's encoder.
fn frame(fin: bool, opcode: u8, payload: &[u8]) -> Vec<u8> {
    use tungstenite::protocol::frame::{Frame, FrameHeader};
    let header = FrameHeader {
        is_final: fin,
        opcode: opcode.into(),
        ..FrameHeader::default()
    };
    let mut frame = Frame::from_payload(header, payload.to_vec());
    frame.header_mut().mask = Some([0x5a, 0xa5, 0x3c, 0xc3]);
    let mut out = Vec::new();
    frame.format(&mut out).unwrap();
    out
}

/// A raw WebSocket handshake request with the SDK's subprotocol and `extra` header lines.
fn upgrade_request(extra: &str) -> String {
    format!(
        "GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
         Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n{extra}\r\n"
    )
}

/// The status line of the server's answer to `request` on a fresh connection ("" if none).
fn status_line(addr: SocketAddr, request: &[u8]) -> String {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    s.write_all(request).unwrap();
    let mut buf = vec![0u8; 4096];
    let n = s.read(&mut buf).unwrap_or(0);
    String::from_utf8_lossy(&buf[..n])
        .lines()
        .next()
        .unwrap_or("")
        .to_owned()
}

/// A raw client past its handshake (the server's answer read and checked).
fn raw_client(addr: SocketAddr) -> Option<TcpStream> {
    let mut s = TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    s.write_all(upgrade_request("").as_bytes()).ok()?;
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        if s.read(&mut byte).ok()? == 0 {
            return None;
        }
        head.push(byte[0]);
    }
    head.starts_with(b"HTTP/1.1 101").then_some(s)
}

/// Runs `attack` on threads until the returned flag is set; each loop of an attack checks it.
fn attack(
    threads: usize,
    f: impl Fn(usize, &AtomicBool) + Send + Sync + 'static,
) -> (Arc<AtomicBool>, Vec<std::thread::JoinHandle<()>>) {
    let stop = Arc::new(AtomicBool::new(false));
    let f = Arc::new(f);
    let handles = (0..threads)
        .map(|i| {
            let (stop, f) = (Arc::clone(&stop), Arc::clone(&f));
            std::thread::spawn(move || f(i, &stop))
        })
        .collect();
    (stop, handles)
}

fn end(attack: (Arc<AtomicBool>, Vec<std::thread::JoinHandle<()>>)) {
    attack.0.store(true, Ordering::Relaxed);
    for h in attack.1 {
        let _ = h.join();
    }
}

/// 50 connections that send half a request and wait, and one that trickles a header line every
/// 1.5 s; each reconnects when closed, until the attack ends.
fn slowloris(addr: SocketAddr) -> (Arc<AtomicBool>, Vec<std::thread::JoinHandle<()>>) {
    attack(51, move |i, stop| {
        while !stop.load(Ordering::Relaxed) {
            let Ok(mut s) = TcpStream::connect(addr) else {
                std::thread::sleep(Duration::from_millis(50));
                continue;
            };
            let _ = s.write_all(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n");
            let _ = s.set_read_timeout(Some(Duration::from_millis(100)));
            let mut last = Instant::now();
            while !stop.load(Ordering::Relaxed) {
                let mut b = [0u8; 256];
                match s.read(&mut b) {
                    Ok(_) => break, // closed or answered: reconnect
                    Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
                    Err(_) => break,
                }
                if i == 50 && last.elapsed() >= Duration::from_millis(1500) {
                    last = Instant::now();
                    if s.write_all(b"X-Trickle: a\r\n").is_err() {
                        break;
                    }
                }
            }
        }
    })
}

/// The CPU time of this process's thread named `name`, in clock ticks.
fn thread_cpu_ticks(name: &str) -> Option<u64> {
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let path = task.ok()?.path();
        if std::fs::read_to_string(path.join("comm")).ok()?.trim() == name {
            let stat = std::fs::read_to_string(path.join("stat")).ok()?;
            let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
            return Some(fields.get(11)?.parse::<u64>().ok()? + fields.get(12)?.parse::<u64>().ok()?);
        }
    }
    None
}

#[test]
fn half_requests_and_a_trickler_do_not_hold_up_a_subscribed_client() {
    let mut h = Harness::start();
    let addr = h.addr();
    let good = GoodClient::connect(addr);
    let slowloris = slowloris(addr);
    std::thread::sleep(Duration::from_millis(300));
    let result = h.feed_in_step(&good, 6000, 0);
    end(slowloris);
    result.unwrap();
    let c = h.counts();
    assert!(
        FoxgloveCounts::get(&c.refused) >= 50,
        "the half requests were closed at their deadline"
    );
    assert_eq!(FoxgloveCounts::get(&c.dropped), 0);
}

#[test]
fn a_flood_of_small_frames_does_not_hold_up_another_client() {
    let mut h = Harness::start();
    let addr = h.addr();
    let good = GoodClient::connect(addr);
    let flooded = Arc::new(AtomicU64::new(0));
    let count = Arc::clone(&flooded);
    // 8-byte frames (a masked text frame of two bytes), 8 192 to a write.
    let flood = attack(1, move |_, stop| {
        let Some(mut s) = raw_client(addr) else { return };
        let _ = s.set_write_timeout(Some(Duration::from_millis(100)));
        let burst: Vec<u8> = (0..8192).flat_map(|_| frame(true, 1, b"{}")).collect();
        let mut at = 0;
        while !stop.load(Ordering::Relaxed) {
            // Whole frames only: a partial write goes on where it stopped.
            if let Ok(n) = s.write(&burst[at..]) {
                count.fetch_add(((at + n) / 8 - at / 8) as u64, Ordering::Relaxed);
                at = (at + n) % burst.len();
            }
        }
    });
    std::thread::sleep(Duration::from_millis(300));
    let (cpu0, t0) = (thread_cpu_ticks("foxglove"), Instant::now());
    let result = h.feed_in_step(&good, 6000, 0);
    let (cpu1, wall) = (thread_cpu_ticks("foxglove"), t0.elapsed());
    end(flood);
    if let (Some(a), Some(b)) = (cpu0, cpu1) {
        let ticks = 100.0; // USER_HZ on Linux
        println!(
            "server thread CPU under the flood: {:.0} % of a core over {:.1} s ({} frames sent by the flooder)",
            100.0 * (b - a) as f64 / ticks / wall.as_secs_f64(),
            wall.as_secs_f64(),
            flooded.load(Ordering::Relaxed)
        );
    }
    result.unwrap();
}

#[test]
fn many_subscribes_and_unsubscribes_cost_each_one_lookup() {
    let mut h = Harness::start();
    let addr = h.addr();
    let good = GoodClient::connect(addr);
    let statuses = Arc::new(AtomicU64::new(0));
    let seen = Arc::clone(&statuses);
    // 600 000 subscriptions to channels never advertised, then 600 000 unsubscribes, in
    // messages of about 60 KiB.
    let churn = attack(1, move |_, stop| {
        let (mut ws, _) = open(addr);
        const N: u64 = 600_000;
        let mut id = 0;
        while id < N && !stop.load(Ordering::Relaxed) {
            let pairs: Vec<(u64, u64)> = (id..(id + 1800).min(N)).map(|k| (k, 1000 + k)).collect();
            id += pairs.len() as u64;
            subscribe(&mut ws, &pairs);
        }
        let mut id = 0;
        while id < N && !stop.load(Ordering::Relaxed) {
            let ids: Vec<u64> = (id..(id + 8000).min(N)).collect();
            id += ids.len() as u64;
            let m = serde_json::json!({"op": "unsubscribe", "subscriptionIds": ids});
            if ws.send(Message::Text(m.to_string())).is_err() {
                return;
            }
        }
        if next_status(&mut ws, Duration::from_secs(10)).is_some_and(|s| s["level"] == 2) {
            seen.fetch_add(1, Ordering::Relaxed);
        }
    });
    std::thread::sleep(Duration::from_millis(300));
    let result = h.feed_in_step(&good, 12_000, 0);
    end(churn);
    result.unwrap();
    assert_eq!(
        statuses.load(Ordering::Relaxed),
        1,
        "subscriptions to unknown channels answered with an error"
    );
    // The good client's one subscription and none of the 600 000.
    assert!(FoxgloveCounts::get(&h.counts().peak_subscriptions) <= 1);
}

#[test]
fn slow_consumers_and_too_many_clients_stay_within_the_server_limits() {
    let limits = Limits::default();
    let mut h = Harness::start();
    let addr = h.addr();
    let good = GoodClient::connect(addr);
    // 63 clients that subscribe everything and never read, on small socket buffers.
    let mut slow = Vec::new();
    let mut refused = 0;
    for _ in 0..63 {
        match connect(addr, None) {
            Ok(mut ws) => {
                subscribe(&mut ws, &[(1, 1), (2, 2), (3, 3), (4, 4), (5, 5)]);
                slow.push(ws);
            }
            Err(tungstenite::Error::Http(response)) => {
                assert_eq!(response.status(), 503);
                refused += 1;
            }
            Err(e) => panic!("{e}"),
        }
    }
    assert_eq!(slow.len(), limits.max_clients - 1, "the good client holds one place");
    assert_eq!(refused, 63 - slow.len());
    // Messages of 1 KiB: the slow consumers' shares fill up within the run.
    h.feed_in_step(&good, 20_000, 1000).unwrap();
    let c = h.counts();
    let peak = FoxgloveCounts::get(&c.peak_out_bytes) as usize;
    println!(
        "slow consumers: peak buffered {peak} bytes, dropped {}",
        FoxgloveCounts::get(&c.dropped)
    );
    assert!(peak <= limits.server_out_bytes, "{peak} buffered");
    assert!(
        FoxgloveCounts::get(&c.dropped) > 0,
        "the slow consumers' messages were dropped"
    );
    drop(slow);
}

#[test]
fn unfinished_fragmented_messages_are_closed_at_the_message_limit() {
    let limits = Limits::default();
    let mut h = Harness::start();
    let addr = h.addr();
    let good = GoodClient::connect(addr);
    // 4 clients each starting a 60 MiB message in 1 MiB fragments and never finishing it.
    let closed = Arc::new(AtomicU64::new(0));
    let seen = Arc::clone(&closed);
    let fragments = attack(4, move |_, stop| {
        let Some(mut s) = raw_client(addr) else { return };
        let chunk = vec![b'a'; 1 << 20];
        let _ = s.set_write_timeout(Some(Duration::from_secs(2)));
        for k in 0..60 {
            if stop.load(Ordering::Relaxed) || s.write_all(&frame(false, if k == 0 { 1 } else { 0 }, &chunk)).is_err() {
                break;
            }
        }
        // The server's answer: a close frame with 1009 (message too big).
        let _ = s.set_read_timeout(Some(Duration::from_secs(10)));
        let mut got = Vec::new();
        let mut b = [0u8; 4096];
        while let Ok(n) = s.read(&mut b) {
            if n == 0 {
                break;
            }
            got.extend_from_slice(&b[..n]);
        }
        let close = got.windows(4).any(|w| w[0] == 0x88 && w[2..4] == 1009u16.to_be_bytes());
        if close {
            seen.fetch_add(1, Ordering::Relaxed);
        }
    });
    std::thread::sleep(Duration::from_millis(300));
    let result = h.feed_in_step(&good, 6000, 0);
    end(fragments);
    result.unwrap();
    assert_eq!(closed.load(Ordering::Relaxed), 4, "each was closed with 1009");
    let peak = FoxgloveCounts::get(&h.counts().peak_in_bytes) as usize;
    println!("unfinished messages: peak held from clients {peak} bytes");
    assert!(peak <= limits.max_in_bytes(), "{peak} held");
}

#[test]
fn a_message_trickled_a_byte_a_second_is_closed_at_its_deadline() {
    let h = Harness::start();
    let mut s = raw_client(h.addr()).unwrap();
    // A 100-byte text frame, one byte a second: never complete within the server's deadline.
    let whole = frame(true, 1, &[b' '; 100]);
    s.set_read_timeout(Some(Duration::from_millis(900))).unwrap();
    let start = Instant::now();
    let mut got = Vec::new();
    for b in &whole {
        if s.write_all(std::slice::from_ref(b)).is_err() {
            break;
        }
        let mut buf = [0u8; 4096];
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => got.extend_from_slice(&buf[..n]),
            Err(_) => {}
        }
        if got.windows(4).any(|w| w[0] == 0x88 && w[2..4] == 1008u16.to_be_bytes()) || start.elapsed() > GUARD {
            break;
        }
    }
    assert!(
        got.windows(4).any(|w| w[0] == 0x88 && w[2..4] == 1008u16.to_be_bytes()),
        "no close 1008 (policy) before the frame was complete"
    );
}

#[test]
fn many_clients_and_churn_do_not_hold_up_a_subscribed_client() {
    let mut h = Harness::start();
    let addr = h.addr();
    let good = GoodClient::connect(addr);
    let answers = Arc::new(Mutex::new(std::collections::BTreeMap::<String, u64>::new()));
    let tally = Arc::clone(&answers);
    // 200 clients at once (each held until all were answered), then connect–handshake–close
    // cycles on 8 threads.
    let at_once_done = Arc::new(AtomicBool::new(false));
    let done = Arc::clone(&at_once_done);
    let churn = attack(8, move |i, stop| {
        if i == 0 {
            let mut held: Vec<TcpStream> = (0..200).filter_map(|_| TcpStream::connect(addr).ok()).collect();
            for s in &mut held {
                let _ = s.write_all(upgrade_request("").as_bytes());
            }
            for s in &mut held {
                let _ = s.set_read_timeout(Some(Duration::from_secs(5)));
                let mut b = [0u8; 64];
                let n = s.read(&mut b).unwrap_or(0);
                let line = String::from_utf8_lossy(&b[..n])
                    .split("\r\n")
                    .next()
                    .unwrap_or("")
                    .to_owned();
                *tally.lock().unwrap().entry(line).or_default() += 1;
            }
            drop(held);
            done.store(true, Ordering::Relaxed);
        }
        while !done.load(Ordering::Relaxed) && !stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(5));
        }
        for _ in 0..200 {
            if stop.load(Ordering::Relaxed) {
                return;
            }
            if let Ok(ws) = connect(addr, None) {
                drop(ws);
            }
        }
    });
    let result = h.feed_in_step(&good, 6000, 0);
    end(churn);
    result.unwrap();
    let answers = answers.lock().unwrap().clone();
    println!("200 clients at once: {answers:?}");
    // The good client holds one of the 32 places; the others are refused with 503, or closed
    // in their handshake when more than 64 wait at once.
    assert_eq!(
        answers.get("HTTP/1.1 101 Switching Protocols"),
        Some(&31),
        "{answers:?}"
    );
    let busy = answers.get("HTTP/1.1 503 Service Unavailable").copied().unwrap_or(0);
    assert_eq!(busy + answers.get("").copied().unwrap_or(0), 169, "{answers:?}");
    assert!(busy > 0, "{answers:?}");
}

#[test]
fn a_consumer_that_cannot_keep_up_is_closed() {
    let limits = Limits {
        send_stall: Duration::from_millis(500),
        ..Limits::default()
    };
    let mut h = Harness::start_with(limits);
    let good = GoodClient::connect(h.addr());
    let (mut slow, ids) = open(h.addr());
    subscribe(&mut slow, &[(1, ids["/state"])]);
    // Messages of 1 KiB until the slow consumer's share has been half full for 500 ms.
    let mut rounds = 0;
    while FoxgloveCounts::get(&h.counts().closed) == 0 {
        h.feed_in_step(&good, 1000, 1000).unwrap();
        rounds += 1;
        assert!(rounds < 100, "the slow consumer was never closed");
    }
    assert_eq!(FoxgloveCounts::get(&h.counts().clients_now), 1, "the good client stays");
    drop(slow);
}

#[test]
fn an_idle_client_gives_its_place_to_a_newcomer_when_the_server_is_full() {
    let limits = Limits {
        max_clients: 2,
        idle_yield: Duration::from_millis(300),
        ..Limits::default()
    };
    let h = Harness::start_with(limits);
    let _good = GoodClient::connect(h.addr());
    let (mut idle, _) = open(h.addr());
    std::thread::sleep(Duration::from_millis(400));
    // Full, and the idle client has held nothing for longer than 300 ms: it yields.
    let newcomer = connect(h.addr(), None).expect("the idle client's place");
    set_timeout(&mut idle, Some(Duration::from_secs(5)));
    let end = loop {
        match idle.read() {
            Ok(Message::Close(frame)) => break frame.map(|f| u16::from(f.code)),
            Ok(_) => {}
            Err(e) => panic!("the idle client was not closed with a close frame: {e}"),
        }
    };
    assert_eq!(end, Some(1008));
    // Full again, and the newcomer has been idle for less than 300 ms: the next one waits.
    match connect(h.addr(), None) {
        Err(tungstenite::Error::Http(response)) => assert_eq!(response.status(), 503),
        other => panic!("expected 503, got {:?}", other.map(|_| ())),
    }
    drop(newcomer);
}

#[test]
fn web_pages_of_other_origins_are_refused() {
    let h = Harness::start();
    let addr = h.addr();
    for (origin, want) in [
        (None, "101"),
        (Some("https://app.foxglove.dev"), "101"),
        (Some("http://localhost:8080"), "101"),
        (Some("http://127.0.0.1:3000"), "101"),
        (Some("https://evil.example"), "403"),
        (Some("http://localhost.evil.example"), "403"),
        (Some("null"), "403"),
    ] {
        let extra = origin.map(|o| format!("Origin: {o}\r\n")).unwrap_or_default();
        let line = status_line(addr, upgrade_request(&extra).as_bytes());
        assert!(
            line.starts_with(&format!("HTTP/1.1 {want}")),
            "Origin {origin:?}: {line:?}"
        );
    }
}

#[test]
fn a_plain_http_request_is_answered_400() {
    let h = Harness::start();
    let line = status_line(h.addr(), b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n");
    assert_eq!(line, "HTTP/1.1 400 Bad Request");
}

#[test]
fn a_repeated_subscription_id_is_refused_with_a_status() {
    let mut h = Harness::start();
    let (mut ws, ids) = open(h.addr());
    subscribe(&mut ws, &[(1, ids["/state"])]);
    subscribe(&mut ws, &[(1, ids["/torque"])]);
    let status = next_status(&mut ws, Duration::from_secs(5)).expect("a status for the repeated id");
    assert_eq!(status["level"], 2, "{status}");
    assert!(
        status["message"].as_str().unwrap().contains("subscription id 1"),
        "{status}"
    );
    // Only the first subscription holds: torque goes to nobody, state to id 1.
    (h.sink)(Stream::Torque, 1, br#"{"seq":0}"#);
    (h.sink)(Stream::State, 2, br#"{"seq":0}"#);
    set_timeout(&mut ws, Some(Duration::from_secs(5)));
    match ws.read().unwrap() {
        Message::Binary(frame) => {
            assert_eq!(frame[1..5], 1u32.to_le_bytes());
            assert_eq!(
                frame[5..13],
                2u64.to_le_bytes(),
                "the state message, not the torque one"
            );
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn commands_from_a_client_are_refused() {
    let h = Harness::start();
    let (mut ws, _) = open(h.addr());
    let commands = [
        Message::Text(
            r#"{"op":"advertise","channels":[{"id":1,"topic":"/torque","encoding":"json","schemaName":"x"}]}"#.into(),
        ),
        Message::Binary(vec![1, 1, 0, 0, 0, b'{', b'}']),
        Message::Text(r#"{"op":"setParameters","parameters":[{"name":"controller.k","value":1}]}"#.into()),
        Message::Binary(vec![2, 1, 0, 0, 0, 1, 0, 0, 0, 4, 0, 0, 0, b'j', b's', b'o', b'n']),
    ];
    for command in commands {
        let what = format!("{command:?}");
        ws.send(command).unwrap();
        let status = next_status(&mut ws, Duration::from_secs(5)).unwrap_or_else(|| panic!("no status for {what}"));
        assert_eq!(status["level"], 2, "{what}: {status}");
        assert!(
            status["message"].as_str().unwrap().contains("refused"),
            "{what}: {status}"
        );
    }
}

/// The rig under attack: a good client subscribed from the start, 50 half requests and a
/// trickler from the motion's start to the end; the launcher must end the run on its own, the
/// monitor write its summary and report, and the good client receive the run's samples.
#[test]
fn a_rig_under_attack_ends_on_time_with_its_summary_and_report() {
    let _turn = common::turn();
    let rig = common::TestRig::new("foxglove_attack");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let addr = SocketAddr::from(([127, 0, 0, 1], port));
    let address = format!("monitor.foxglove=\"127.0.0.1:{port}\"");
    let mut child = rig.spawn(&["rig.duration_s=5", &address]);
    // The monitor serves before the plant starts the motion.
    let deadline = Instant::now() + Duration::from_secs(30);
    let (mut ws, ids) = loop {
        if TcpStream::connect(addr).is_ok() {
            break open(addr);
        }
        assert!(Instant::now() < deadline, "the monitor never served");
        std::thread::sleep(Duration::from_millis(20));
    };
    subscribe(&mut ws, &[(9, ids["/state"])]);
    let slowloris = slowloris(addr);
    // The good client reads until the server closes at the end of the run.
    set_timeout(&mut ws, Some(Duration::from_secs(20)));
    let mut seqs = Vec::new();
    loop {
        match ws.read() {
            Ok(Message::Binary(frame)) => {
                let v: serde_json::Value = serde_json::from_slice(&frame[13..]).unwrap();
                seqs.push(v["seq"].as_u64().unwrap());
            }
            Ok(Message::Close(_)) | Err(_) => break,
            Ok(_) => {}
        }
    }
    let status = common::wait_with_limit(&mut child, Duration::from_secs(60));
    end(slowloris);
    assert_eq!(status.code(), Some(0), "the run ended on its own");
    // The monitor's own summary and report, not the launcher's stand-ins.
    let summary = rig.summary();
    assert_eq!(summary["monitor_outcome"], "completed", "{summary}");
    assert!(summary.get("note").is_none(), "{summary}");
    let report = std::fs::read_to_string(rig.out().join("report.md")).unwrap();
    assert!(report.starts_with("# Real-time rig run"), "{report}");
    // The recorded state samples from the first the client got on: the client has 90 % at least.
    let (columns, rows) = twip_monitor::read_csv(&rig.out().join("state.csv")).unwrap();
    let seq = columns.iter().position(|c| c == "seq").unwrap();
    let first = *seqs.first().expect("the good client got no sample");
    let recorded = rows.iter().filter(|r| r[seq] as u64 >= first).count();
    println!(
        "the good client under attack: {} of {recorded} state samples",
        seqs.len()
    );
    assert!(seqs.len() * 10 >= recorded * 9, "{} of {recorded}", seqs.len());
}

/// This process's resident memory, KiB.
fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        })
        .unwrap_or(0)
}

/// Not a check: prints how much this process (server and attackers) grows under the issue's
/// memory attacks. `cargo test --test foxglove memory -- --ignored --nocapture`.
#[test]
#[ignore]
fn memory_under_the_memory_attacks() {
    let mut h = Harness::start();
    let addr = h.addr();
    let good = GoodClient::connect(addr);
    h.feed_in_step(&good, 100, 0).unwrap();

    // 1 000 000 subscriptions to channels never advertised, then a real one as a marker: when
    // its first message comes, the server has read everything before it.
    let before = rss_kib();
    let (mut ws, ids) = open(addr);
    let n = 1_000_000u64;
    let mut id = 0;
    while id < n {
        let pairs: Vec<(u64, u64)> = (id..(id + 1800).min(n)).map(|k| (k, 1000 + k)).collect();
        id += pairs.len() as u64;
        subscribe(&mut ws, &pairs);
    }
    subscribe(&mut ws, &[(n + 1, ids["/state"])]);
    set_timeout(&mut ws, Some(Duration::from_millis(50)));
    let deadline = Instant::now() + Duration::from_secs(120);
    'marker: while Instant::now() < deadline {
        h.feed_in_step(&good, 2, 0).unwrap();
        loop {
            match ws.read() {
                Ok(Message::Binary(_)) => break 'marker,
                Ok(_) => {}
                Err(_) => break,
            }
        }
    }
    println!(
        "1 000 000 subscriptions to unknown channels: +{} MiB",
        rss_kib().saturating_sub(before) / 1024
    );
    drop(ws);

    // 64 slow consumers of every channel, 20 000 messages of 1 KiB.
    let before = rss_kib();
    let slow: Vec<Ws> = (0..64)
        .filter_map(|_| connect(addr, None).ok())
        .map(|mut ws| {
            subscribe(&mut ws, &[(1, 1), (2, 2), (3, 3), (4, 4), (5, 5)]);
            ws
        })
        .collect();
    h.feed_in_step(&good, 20_000, 1000).unwrap();
    println!(
        "{} slow consumers: +{} MiB",
        slow.len(),
        rss_kib().saturating_sub(before) / 1024
    );
    drop(slow);

    // 4 unfinished messages of 60 MiB in 1 MiB fragments.
    let before = rss_kib();
    let writers: Vec<_> = (0..4)
        .map(|_| {
            std::thread::spawn(move || {
                let mut s = raw_client(addr)?;
                let chunk = vec![b'a'; 1 << 20];
                s.set_write_timeout(Some(Duration::from_secs(2))).ok()?;
                for k in 0..60 {
                    s.write_all(&frame(false, if k == 0 { 1 } else { 0 }, &chunk)).ok()?;
                }
                Some(s)
            })
        })
        .collect();
    let held: Vec<_> = writers.into_iter().filter_map(|w| w.join().ok().flatten()).collect();
    h.feed_in_step(&good, 100, 0).unwrap();
    println!(
        "4 unfinished 60 MiB messages ({} written whole): +{} MiB",
        held.len(),
        rss_kib().saturating_sub(before) / 1024
    );
}
