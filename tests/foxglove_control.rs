//! Operating a running rig from Foxglove (issue 20 §1–3) with an independent WebSocket client
//! (tungstenite, not the server's codec): the Parameters capability (get, set, subscribe) changes
//! `q` and `switching`, recorded with requester Foxglove and the client's address and applied by
//! the twin; an e-stop and a stop through the services; hostile sets (wrong types, unknown keys,
//! NaN, null, a flood) refused with a status naming the key while the rig runs on; who may
//! change: loopback only, the token, control off; a stop is never refused.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

mod common;

use common::{TestRig, mcap_messages, text, turn, twip, wait_with_limit};
use serde_json::{Value, json};
use std::net::{SocketAddr, TcpStream};
use std::process::{Child, Command};
use std::time::{Duration, Instant};
use tungstenite::Message;

type Ws = tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>;

/// A free port on every interface.
fn free_port() -> u16 {
    std::net::TcpListener::bind("0.0.0.0:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Connects to `addr` at `path` (`/?token=…`) offering `subprotocol`, after the monitor serves.
fn connect(addr: SocketAddr, path: &str, subprotocol: &str) -> Ws {
    let deadline = Instant::now() + Duration::from_secs(30);
    while TcpStream::connect(addr).is_err() {
        assert!(Instant::now() < deadline, "the monitor never served on {addr}");
        std::thread::sleep(Duration::from_millis(20));
    }
    let url = format!("ws://{addr}{path}");
    let mut request = tungstenite::client::IntoClientRequest::into_client_request(url.as_str()).unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", subprotocol.parse().unwrap());
    let (mut ws, _) = tungstenite::connect(request).unwrap();
    if let tungstenite::stream::MaybeTlsStream::Plain(tcp) = ws.get_mut() {
        tcp.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    }
    ws
}

/// The client's own address (what the server sees as its peer).
fn local_addr(ws: &Ws) -> SocketAddr {
    match ws.get_ref() {
        tungstenite::stream::MaybeTlsStream::Plain(tcp) => tcp.local_addr().unwrap(),
        _ => unreachable!(),
    }
}

/// A text or binary message from the server.
enum In {
    Json(Value),
    Binary(Vec<u8>),
}

/// The next message matching `want` within 10 s; the text messages passed over are returned too.
fn until(ws: &mut Ws, mut want: impl FnMut(&In) -> bool) -> (In, Vec<Value>) {
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut passed = Vec::new();
    while Instant::now() < deadline {
        let m = match ws.read() {
            Ok(Message::Text(t)) => In::Json(serde_json::from_str(&t).unwrap()),
            Ok(Message::Binary(b)) => In::Binary(b),
            Ok(_) => continue,
            Err(tungstenite::Error::Io(e))
                if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) =>
            {
                continue;
            }
            Err(e) => panic!("the connection ended: {e}"),
        };
        if want(&m) {
            return (m, passed);
        }
        if let In::Json(v) = m {
            passed.push(v);
        }
    }
    panic!("no such message within 10 s; passed over: {passed:?}");
}

fn json_op(ws: &mut Ws, op: &str) -> Value {
    match until(ws, |m| matches!(m, In::Json(v) if v["op"] == op)).0 {
        In::Json(v) => v,
        In::Binary(_) => unreachable!(),
    }
}

/// The `parameterValues` answering `id`, and the statuses that came before it.
fn values_of(ws: &mut Ws, id: &str) -> (Value, Vec<Value>) {
    let (m, passed) = until(
        ws,
        |m| matches!(m, In::Json(v) if v["op"] == "parameterValues" && v["id"] == id),
    );
    let In::Json(v) = m else { unreachable!() };
    (v, passed.into_iter().filter(|v| v["op"] == "status").collect())
}

fn send(ws: &mut Ws, v: &Value) {
    ws.send(Message::Text(v.to_string())).unwrap();
}

fn set(ws: &mut Ws, name: &str, value: Value, id: &str) {
    send(
        ws,
        &json!({"op": "setParameters", "parameters": [{"name": name, "value": value}], "id": id}),
    );
}

/// The value of `name` in a `parameterValues`.
fn value_in(values: &Value, name: &str) -> Value {
    values["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == name)
        .map_or(Value::Null, |p| p["value"].clone())
}

/// Reads `serverInfo`, `advertise` and `advertiseServices`; the services' ids by name.
fn welcome(ws: &mut Ws) -> (Value, std::collections::HashMap<String, u32>) {
    let info = json_op(ws, "serverInfo");
    json_op(ws, "advertise");
    let services = json_op(ws, "advertiseServices");
    let ids = services["services"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (s["name"].as_str().unwrap().to_owned(), s["id"].as_u64().unwrap() as u32))
        .collect();
    (info, ids)
}

/// Calls service `id` with an empty JSON request; the response's JSON.
fn call(ws: &mut Ws, id: u32, call_id: u32) -> Value {
    let mut b = vec![2];
    for w in [id, call_id, 4] {
        b.extend_from_slice(&w.to_le_bytes());
    }
    b.extend_from_slice(b"json{}");
    ws.send(Message::Binary(b)).unwrap();
    let (m, _) = until(ws, |m| matches!(m, In::Binary(b) if b.first() == Some(&3)));
    let In::Binary(r) = m else { unreachable!() };
    assert_eq!(r[1..9], [id.to_le_bytes(), call_id.to_le_bytes()].concat());
    assert_eq!(&r[13..17], b"json");
    serde_json::from_slice(&r[17..]).unwrap()
}

/// This machine's address on its default route, if it has one that is not a loopback address
/// (no packet is sent).
fn outward_ip() -> Option<std::net::IpAddr> {
    let s = std::net::UdpSocket::bind("0.0.0.0:0").ok()?;
    s.connect("10.255.255.254:9").ok()?;
    let ip = s.local_addr().ok()?.ip();
    (!ip.is_loopback() && !ip.is_unspecified()).then_some(ip)
}

/// `twip-rig launch` of `rig` with `extra`, the token `token` in the environment (or none).
fn launch(rig: &TestRig, extra: &[&str], token: Option<&str>) -> Child {
    let mut c = Command::new(env!("CARGO_BIN_EXE_twip-rig"));
    c.arg("launch").arg(rig.config()).args(rig.sets(extra));
    match token {
        Some(t) => c.env("TWIP_CONTROL_TOKEN", t),
        None => c.env_remove("TWIP_CONTROL_TOKEN"),
    };
    c.spawn().unwrap()
}

#[test]
fn q_and_switching_change_from_foxglove_and_an_estop_from_foxglove_ends_the_run() {
    let _turn = turn();
    let rig = TestRig::new("fox_params");
    let port = free_port();
    let listen = format!("monitor.foxglove=\"0.0.0.0:{port}\"");
    let mut launcher = launch(
        &rig,
        &["rig.duration_s=30", &listen, "monitor.foxglove_control=loopback"],
        None,
    );
    let addr = SocketAddr::from(([127, 0, 0, 1], port));
    // The Foxglove SDK's subprotocol, and the older one for a second client.
    let mut a = connect(addr, "/", "foxglove.sdk.v1");
    let (info, services) = welcome(&mut a);
    for capability in ["parameters", "parametersSubscribe", "services"] {
        assert!(
            info["capabilities"].as_array().unwrap().contains(&json!(capability)),
            "{info}"
        );
    }
    let mut b = connect(addr, "/", "foxglove.websocket.v1");
    welcome(&mut b);
    rig.wait_for_motion(Duration::from_secs(30));

    send(
        &mut a,
        &json!({"op": "getParameters", "parameterNames": [], "id": "all"}),
    );
    let (all, _) = values_of(&mut a, "all");
    assert_eq!(value_in(&all, "controller.q"), json!([10000.0, 0.0, 5.0, 0.0]), "{all}");
    assert_eq!(value_in(&all, "controller.switching"), json!(true), "{all}");
    assert!(value_in(&all, "target.alpha").is_number(), "{all}");
    send(
        &mut b,
        &json!({"op": "subscribeParameterUpdates", "parameterNames": ["controller.q", "controller.switching"]}),
    );

    // Hostile sets: each refused with a status naming the key and what it takes; nothing changes.
    for (k, (message, says)) in [
        (json!({"op": "setParameters", "parameters": [{"name": "controller.switching", "value": "yes"}], "id": "h0"}), vec!["controller.switching", "boolean"]),
        (json!({"op": "setParameters", "parameters": [{"name": "controller.qq", "value": 1.0}], "id": "h1"}), vec!["controller.qq", "not a live parameter"]),
        (json!({"op": "setParameters", "parameters": [{"name": "controller.r", "value": null}], "id": "h2"}), vec!["controller.r", "unset"]),
        (json!({"op": "setParameters", "parameters": [{"name": "controller.q", "value": [1, "x", 1, 1]}], "id": "h3"}), vec!["controller.q", "finite numbers"]),
        (json!({"op": "setParameters", "parameters": [{"name": "controller.r", "value": 1.0}, {"name": "controller.g", "value": 1.0}], "id": "h4"}), vec!["one parameter per request"]),
        // Sent to the controller, refused there as launch.toml refuses it.
        (json!({"op": "setParameters", "parameters": [{"name": "controller.r", "value": -1.0}], "id": "h5"}), vec!["controller.r", "> 0"]),
    ]
    .into_iter()
    .enumerate()
    {
        send(&mut a, &message);
        let (values, statuses) = values_of(&mut a, &format!("h{k}"));
        let status = statuses.last().unwrap_or_else(|| panic!("no status for {message}"));
        assert_eq!(status["level"], 2, "{status}");
        for s in says {
            assert!(status["message"].as_str().unwrap().contains(s), "{message}: {status}");
        }
        if k == 0 {
            assert_eq!(value_in(&values, "controller.switching"), json!(true), "{values}");
        }
    }
    // NaN is not JSON: the message does not decode, and the status says why.
    a.send(Message::Text(
        r#"{"op":"setParameters","parameters":[{"name":"controller.r","value":NaN}],"id":"nan"}"#.into(),
    ))
    .unwrap();
    let status = json_op(&mut a, "status");
    assert!(
        status["message"].as_str().unwrap().contains("finite numbers"),
        "{status}"
    );

    // The changes: q, then switching, each answered with the value in force.
    set(&mut a, "controller.q", json!([800, 10, 10, 10]), "q");
    let (q, statuses) = values_of(&mut a, "q");
    assert!(statuses.is_empty(), "{statuses:?}");
    assert_eq!(value_in(&q, "controller.q"), json!([800.0, 10.0, 10.0, 10.0]), "{q}");
    std::thread::sleep(Duration::from_millis(300));
    set(&mut a, "controller.switching", json!(false), "sw");
    let (sw, statuses) = values_of(&mut a, "sw");
    assert!(statuses.is_empty(), "{statuses:?}");
    assert_eq!(value_in(&sw, "controller.switching"), json!(false));
    // The subscriber sees each recorded change, whoever made it: these two, then the CLI's.
    let update = |ws: &mut Ws, name: &str, want: Value| {
        until(
            ws,
            |m| matches!(m, In::Json(v) if v["op"] == "parameterValues" && v.get("id").is_none() && value_in(v, name) == want),
        );
    };
    update(&mut b, "controller.q", json!([800.0, 10.0, 10.0, 10.0]));
    update(&mut b, "controller.switching", json!(false));
    std::thread::sleep(Duration::from_millis(300));
    let cli = twip(&["param", "--rig", &rig.name, "set", "controller.switching=true"]);
    assert!(cli.status.success(), "{}", text(&cli));
    update(&mut b, "controller.switching", json!(true));

    // A client from another interface of this machine is not a loopback client: refused.
    match outward_ip() {
        Some(ip) => {
            let mut far = connect(SocketAddr::new(ip, port), "/", "foxglove.sdk.v1");
            set(&mut far, "controller.switching", json!(false), "far");
            let (_, statuses) = values_of(&mut far, "far");
            let said = statuses.last().map(|s| s["message"].to_string()).unwrap_or_default();
            assert!(
                said.contains("this machine only") && said.contains(&ip.to_string()),
                "{said}"
            );
        }
        None => println!("no non-loopback address on this machine: the remote-client check is skipped"),
    }

    // A flood of sets: one at a time and at most a few a second; the rest refused, each with a
    // status; the rig runs on.
    for k in 0..40 {
        set(&mut a, "controller.r", json!(-1.0), &format!("f{k}"));
    }
    // Each answered by its status, then its values (in the order the answers come).
    let (mut limited, mut by_controller) = (0, 0);
    let mut answered = std::collections::HashSet::new();
    let mut last_status = String::new();
    while answered.len() < 40 {
        let (m, _) = until(
            &mut a,
            |m| matches!(m, In::Json(v) if v["op"] == "status" || v["op"] == "parameterValues"),
        );
        let In::Json(v) = m else { unreachable!() };
        if v["op"] == "status" {
            last_status = v["message"].to_string();
            continue;
        }
        let id = v["id"].as_str().unwrap_or_default().to_owned();
        if last_status.contains("one change at a time") || last_status.contains("changes a second") {
            limited += 1;
        } else if last_status.contains("refused by the rig's controller") {
            by_controller += 1;
        } else {
            panic!("{id}: {last_status}");
        }
        assert!(answered.insert(id), "{v}");
        last_status.clear();
    }
    assert!(
        limited >= 30 && by_controller >= 1,
        "{limited} limited, {by_controller} sent"
    );
    send(
        &mut a,
        &json!({"op": "getParameters", "parameterNames": ["controller.r"], "id": "r"}),
    );
    let (r, _) = values_of(&mut a, "r");
    assert_eq!(value_in(&r, "controller.r"), value_in(&all, "controller.r"));

    // The e-stop button: the Call Service panel's call of /twip/estop.
    let response = call(&mut a, services["/twip/estop"], 77);
    assert_eq!(response["ok"], true, "{response}");
    let status = wait_with_limit(&mut launcher, Duration::from_secs(30));
    assert_eq!(status.code(), Some(38), "emergency_stop");

    let summary = rig.summary();
    let verdict = &summary["verdict"];
    assert_eq!(verdict["outcome"], "emergency_stop", "{verdict}");
    let timeline = verdict["timeline"].to_string();
    assert!(timeline.contains("EMERGENCY STOP by foxglove (pid"), "{timeline}");
    assert_eq!(rig.events("param_changed").len(), 3, "{}", summary["events"]);
    let client = format!("foxglove client {}", local_addr(&a));
    let changes = mcap_messages(&rig.out().join("run.mcap"), "/params");
    assert_eq!(changes.len(), 3, "{changes:?}");
    assert_eq!(
        (
            &changes[0]["key"],
            &changes[0]["new"],
            &changes[0]["requester"],
            &changes[0]["origin"]
        ),
        (
            &json!("controller.q"),
            &json!("[800.0, 10.0, 10.0, 10.0]"),
            &json!("foxglove"),
            &json!(client)
        )
    );
    assert_eq!(
        (
            &changes[1]["key"],
            &changes[1]["old"],
            &changes[1]["requester"],
            &changes[1]["origin"]
        ),
        (
            &json!("controller.switching"),
            &json!("true"),
            &json!("foxglove"),
            &json!(client)
        )
    );
    assert_eq!(changes[2]["requester"], "cli");
    let t0 = changes[0]["t_s"].as_f64().unwrap();
    let t1 = changes[1]["t_s"].as_f64().unwrap();
    assert!(0.0 < t0 && t0 + 0.25 < t1, "{t0} {t1}");
    let report = std::fs::read_to_string(rig.out().join("report.md")).unwrap();
    assert!(
        report.contains("| `controller.switching` | `true` | `false` | foxglove (pid ")
            && report.contains(&format!("{client}) |")),
        "{report}"
    );
    // The twin ran with the changes: the comparison has its lockstep column.
    assert!(
        report.contains("| φ_max [rad] |") && !report.contains("lockstep twin could not"),
        "{report}"
    );
}

#[test]
fn with_control_off_a_change_is_refused_and_a_stop_is_not() {
    let _turn = turn();
    let rig = TestRig::new("fox_off");
    let port = free_port();
    let listen = format!("monitor.foxglove=\"127.0.0.1:{port}\"");
    // monitor.foxglove_control is "off" unless set.
    let mut launcher = launch(&rig, &["rig.duration_s=30", &listen], None);
    let mut ws = connect(SocketAddr::from(([127, 0, 0, 1], port)), "/", "foxglove.sdk.v1");
    let (_, services) = welcome(&mut ws);
    rig.wait_for_motion(Duration::from_secs(30));
    set(&mut ws, "controller.switching", json!(false), "off");
    let (values, statuses) = values_of(&mut ws, "off");
    let said = statuses.last().map(|s| s["message"].to_string()).unwrap_or_default();
    assert!(said.contains("monitor.foxglove_control = \\\"off\\\""), "{said}");
    assert_eq!(value_in(&values, "controller.switching"), json!(true));
    let response = call(&mut ws, services["/twip/stop"], 1);
    assert_eq!(response["ok"], true, "{response}");
    assert_eq!(wait_with_limit(&mut launcher, Duration::from_secs(30)).code(), Some(37));
    let verdict = &rig.summary()["verdict"];
    assert_eq!(verdict["outcome"], "operator_stop", "{verdict}");
    assert!(
        verdict["timeline"].to_string().contains("stop requested by foxglove"),
        "{verdict}"
    );
    assert!(rig.events("param_changed").is_empty());
}

#[test]
fn with_a_token_only_its_holder_changes_and_the_token_is_written_nowhere() {
    let _turn = turn();
    let rig = TestRig::new("fox_token");
    let port = free_port();
    let listen = format!("monitor.foxglove=\"127.0.0.1:{port}\"");
    let sets = ["rig.duration_s=30", listen.as_str(), "monitor.foxglove_control=token"];
    // Without a token (or with a short one) the rig does not start, and says what is needed.
    for token in [None, Some("short")] {
        let mut c = Command::new(env!("CARGO_BIN_EXE_twip-rig"));
        c.arg("launch")
            .arg(rig.config())
            .args(rig.sets(&sets))
            .env_remove("TWIP_CONTROL_TOKEN");
        if let Some(t) = token {
            c.env("TWIP_CONTROL_TOKEN", t);
        }
        let out = c.output().unwrap();
        assert!(!out.status.success());
        let said = text(&out);
        assert!(said.contains("TWIP_CONTROL_TOKEN") && said.contains("16"), "{said}");
    }
    let token = "tok-3fQ9_zX1~pL7.mN2vB8sK4";
    let mut launcher = launch(&rig, &sets, Some(token));
    let addr = SocketAddr::from(([127, 0, 0, 1], port));
    let mut none = connect(addr, "/", "foxglove.sdk.v1");
    let mut wrong = connect(addr, "/?token=tok-3fQ9_zX1~pL7.mN2vB8sK5", "foxglove.sdk.v1");
    let mut holder = connect(addr, &format!("/?token={token}"), "foxglove.sdk.v1");
    let (_, services) = welcome(&mut none);
    rig.wait_for_motion(Duration::from_secs(30));
    for (ws, says) in [(&mut none, "connect with ws://"), (&mut wrong, "is wrong")] {
        set(ws, "controller.switching", json!(false), "t");
        let (values, statuses) = values_of(ws, "t");
        let said = statuses.last().map(|s| s["message"].to_string()).unwrap_or_default();
        assert!(
            said.contains("token") && said.contains(says) && !said.contains(token),
            "{said}"
        );
        assert_eq!(value_in(&values, "controller.switching"), json!(true));
    }
    set(&mut holder, "controller.switching", json!(false), "t");
    let (values, statuses) = values_of(&mut holder, "t");
    assert!(statuses.is_empty(), "{statuses:?}");
    assert_eq!(value_in(&values, "controller.switching"), json!(false));
    // The e-stop of a client without the token: never refused.
    let response = call(&mut none, services["/twip/estop"], 5);
    assert_eq!(response["ok"], true, "{response}");
    assert_eq!(wait_with_limit(&mut launcher, Duration::from_secs(30)).code(), Some(38));
    assert_eq!(rig.events("param_changed").len(), 1);
    // The token is in no file of the run (config.toml, the log, the MCAP, the report).
    for entry in std::fs::read_dir(rig.out()).unwrap() {
        let path = entry.unwrap().path();
        if path.is_file() {
            let bytes = std::fs::read(&path).unwrap();
            assert!(
                !bytes.windows(token.len()).any(|w| w == token.as_bytes()),
                "the token is in {}",
                path.display()
            );
        }
    }
}
