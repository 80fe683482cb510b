//! The real-time rig end to end: the launcher, three processes, iceoryx2, real time.
//!
//! Each test runs the real binary with its own rig name (so its iceoryx2 prefix, root path and
//! service names are its own) and run folder, under a time limit, and removes its shared-memory
//! files afterwards. The tests take the rig in turn: they share two cores.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

mod common;

use common::{TestRig, signal, turn, wait_with_limit};
use std::path::Path;
use std::time::Duration;

fn lockstep(overrides: &[&str]) -> twip_lockstep::sim::SimSummary {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("launch.toml");
    let sets: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let scenario = twip_config::Scenario::load(&path, &sets).unwrap();
    twip_lockstep::sim::run(&scenario).unwrap().summary
}

/// Reads an MCAP file with the `mcap` crate's reader (independent of how twip-monitor writes it)
/// and summarises it as `{"channels": {TOPIC: {"schema", "encoding", "count", "first_log_time",
/// "last_log_time"}}, "messages": TOTAL}`, the shape `.ci/mcap_check.py` prints. Fails the test
/// when the file lacks its end magic, footer or summary, a chunk CRC is wrong, a topic is on two
/// channels, a message is not a JSON object, or the summary's statistics disagree with the messages.
fn mcap_check(path: &Path) -> serde_json::Value {
    use mcap::read::{MessageStream, Options, Summary};
    use std::collections::BTreeMap;
    let bytes = std::fs::read(path).unwrap();
    let footer = mcap::read::footer(&bytes);
    assert!(footer.is_ok(), "{}: no footer or end magic: {footer:?}", path.display());
    let summary = Summary::read(&bytes)
        .unwrap_or_else(|e| panic!("{}: bad summary: {e}", path.display()))
        .unwrap_or_else(|| panic!("{}: the file has no summary section", path.display()));

    let mut channels = serde_json::Map::new();
    let mut ids: Vec<_> = summary.channels.keys().copied().collect();
    ids.sort_unstable();
    for id in &ids {
        let c = &summary.channels[id];
        let entry = serde_json::json!({
            "schema": c.schema.as_ref().map(|s| s.name.clone()),
            "encoding": c.message_encoding,
            "count": 0,
            "first_log_time": null,
            "last_log_time": null,
        });
        assert!(
            channels.insert(c.topic.clone(), entry).is_none(),
            "topic {} is on more than one channel",
            c.topic
        );
    }
    let mut total = 0u64;
    let mut counts: BTreeMap<u16, u64> = BTreeMap::new();
    let stream = MessageStream::new_with_options(&bytes, Options::ValidateChunkCrcs.into()).unwrap();
    for message in stream {
        let m = message.unwrap_or_else(|e| panic!("{}: cannot read a message: {e}", path.display()));
        assert!(
            summary.channels.contains_key(&m.channel.id),
            "message on channel {}, which the summary does not list",
            m.channel.id
        );
        let body: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        assert!(body.is_object(), "{}: a message is not a JSON object", m.channel.topic);
        let e = &mut channels[&m.channel.topic];
        e["count"] = (e["count"].as_u64().unwrap() + 1).into();
        let first = e["first_log_time"].as_u64().map_or(m.log_time, |t| t.min(m.log_time));
        let last = e["last_log_time"].as_u64().map_or(m.log_time, |t| t.max(m.log_time));
        e["first_log_time"] = first.into();
        e["last_log_time"] = last.into();
        *counts.entry(m.channel.id).or_default() += 1;
        total += 1;
    }
    if let Some(stats) = &summary.stats {
        assert_eq!(stats.message_count, total, "statistics vs messages read");
        let listed: BTreeMap<u16, u64> = stats
            .channel_message_counts
            .iter()
            .filter(|(_, n)| **n > 0)
            .map(|(k, n)| (*k, *n))
            .collect();
        assert_eq!(listed, counts, "per-channel statistics vs messages read");
    }
    serde_json::json!({ "channels": channels, "messages": total })
}

#[test]
fn the_rig_holds_the_pendulum_up_agrees_with_lockstep_and_records_everything() {
    let _turn = turn();
    let rig = TestRig::new("nominal");
    let mut child = rig.spawn(&["rig.duration_s=4"]);
    let status = wait_with_limit(&mut child, Duration::from_secs(60));
    assert_eq!(status.code(), Some(0));

    let s = rig.summary();
    let reference = lockstep(&["rig.duration_s=4"]);
    assert_eq!(s["fell"], false);
    let phi = s["phi_max_rad"].as_f64().unwrap();
    let x_end = s["x_final_m"].as_f64().unwrap();
    let x_peak = s["x_peak_m"].as_f64().unwrap();
    assert!(
        (phi - reference.phi_max_rad).abs() < 0.05 * reference.phi_max_rad,
        "φ_max {phi} vs lockstep {}",
        reference.phi_max_rad
    );
    assert!(
        (x_peak - reference.x_peak_m).abs() < 0.05 * reference.x_peak_m,
        "x_peak {x_peak} vs {}",
        reference.x_peak_m
    );
    assert!(
        (x_end - reference.x_final_m).abs() < 0.05 * reference.x_final_m.abs(),
        "x(4 s) {x_end} vs {}",
        reference.x_final_m
    );

    // Timing statistics: present, ordered, counted right.
    for role in ["controller", "plant"] {
        let lateness = &s["timing"][role]["wake_lateness"];
        let (p50, p99, max) = (
            lateness["p50_ns"].as_u64().unwrap(),
            lateness["p99_ns"].as_u64().unwrap(),
            lateness["max_ns"].as_u64().unwrap(),
        );
        assert!(p50 <= p99 && p99 <= max, "{role}: {lateness}");
        assert!(lateness["count"].as_u64().unwrap() > 0);
    }
    // Every deadline of the 4 s is either run or counted as skipped (a stall of the VM).
    let controller = &s["timing"]["controller"];
    let cycles = controller["cycles"].as_u64().unwrap() + controller["skipped_cycles"].as_u64().unwrap();
    assert!(
        (3_990..=4_010).contains(&cycles),
        "controller cycles + skipped {cycles} for 4 s at 1 kHz"
    );
    let age = &s["timing"]["controller"]["sample_age"];
    assert!(age["p50_ns"].as_u64().unwrap() < 1_000_000, "{age}");
    let delay = &s["timing"]["plant"]["achieved_delay"];
    let tau = 10_000_000u64;
    assert!(
        delay["min_ns"].as_u64().unwrap() >= tau,
        "a command never acts before τ: {delay}"
    );
    assert!(delay["p50_ns"].as_u64().unwrap() < tau + 100_000, "{delay}");

    // CPU per second of run: each process used some CPU, at most two cores (this VM's), over the
    // 4 s of motion (the monitor: until its recording ended), and the ratio is (user + system) / wall.
    for (role, max_wall_s) in [("controller", 4.5), ("plant", 4.5), ("monitor", 10.0)] {
        let cpu = &s["cpu"][role];
        let f = |k: &str| cpu[k].as_f64().unwrap_or_else(|| panic!("no cpu.{role}.{k}: {cpu}"));
        let per_s = f("cpu_per_s");
        assert!(per_s > 0.0 && per_s <= 2.0, "{role}: {cpu}");
        assert!((3.9..=max_wall_s).contains(&f("wall_s")), "{role}: {cpu}");
        let ratio = (f("user_s") + f("system_s")) / f("wall_s");
        assert!((ratio - per_s).abs() < 1e-9, "{role}: {cpu}");
        assert!(cpu["voluntary_switches"].as_u64().is_some(), "{role}: {cpu}");
        assert!(cpu["involuntary_switches"].as_u64().is_some(), "{role}: {cpu}");
    }

    // Files, and the MCAP file in an independent reader with the expected channels and counts.
    for f in [
        "summary.json",
        "state.csv",
        "torque.csv",
        "events.csv",
        "stats.csv",
        "run.mcap",
        "run.png",
        "report.md",
    ] {
        assert!(rig.out().join(f).is_file(), "missing {f}");
    }
    let mcap = mcap_check(&rig.out().join("run.mcap"));
    let states = mcap["channels"]["/state"]["count"].as_u64().unwrap();
    let torques = mcap["channels"]["/torque"]["count"].as_u64().unwrap();
    assert!(states >= 3_900, "{mcap}");
    // One command per cycle that ran (a stall of the VM skips cycles; they are counted above).
    let ran = controller["cycles"].as_u64().unwrap();
    assert!(
        torques <= ran && torques + 50 >= ran,
        "{torques} commands for {ran} cycles: {mcap}"
    );
    assert_eq!(s["samples"]["torque"].as_u64(), Some(torques));
    assert!(
        mcap["channels"]["/events"]["count"].as_u64().unwrap() >= 2,
        "started and finished: {mcap}"
    );
}

#[test]
fn a_delay_shorter_than_the_sensor_period_acts_exactly_and_agrees_with_lockstep() {
    // τ = 0 and τ = 0.4 ms (under the 1 ms sensor period, so a command acts within the period
    // it was computed in): the plant integrates only up to its wake-up, so every command acts
    // exactly τ after its stamp (a command still in flight at a plant wake-up is the only
    // exception: at most 1 % of them on a machine that stalls), and the motion is lockstep's.
    let _turn = turn();
    for (label, tau_ns) in [("tau0", 0u64), ("tau400us", 400_000)] {
        let tau_s = format!("{}", tau_ns as f64 / 1e9);
        let sets = [
            "rig.duration_s=3".to_string(),
            format!("plant.input_delay_s={tau_s}"),
            format!("controller.design_delay_s={tau_s}"),
        ];
        let rig = TestRig::new(label);
        let set_refs: Vec<&str> = sets.iter().map(String::as_str).collect();
        let mut child = rig.spawn(&set_refs);
        let status = wait_with_limit(&mut child, Duration::from_secs(60));
        assert_eq!(status.code(), Some(0), "{label}");
        let s = rig.summary();
        let delay = &s["timing"]["plant"]["achieved_delay"];
        let count = delay["count"].as_u64().unwrap();
        assert!(count > 2_900, "{label}: every command acted: {delay}");
        assert_eq!(delay["min_ns"].as_u64(), Some(tau_ns), "{label}: {delay}");
        assert_eq!(delay["p50_ns"].as_u64(), Some(tau_ns), "{label}: {delay}");
        assert_eq!(delay["p99_ns"].as_u64(), Some(tau_ns), "{label}: {delay}");
        // The recorded state samples report the commands that started acting (what a measured
        // delay learns from), each τ after its stamp.
        let (columns, rows) = twip_monitor::read_csv(&rig.out().join("state.csv")).unwrap();
        let col = |name: &str| columns.iter().position(|c| c == name).unwrap();
        let (issued, since) = (col("acting_issued_ns"), col("acting_since_ns"));
        let reported: Vec<f64> = rows
            .iter()
            .filter(|r| r[issued] > 0.0)
            .map(|r| r[since] - r[issued])
            .collect();
        assert!(reported.len() > 2_900, "{label}: {} reports", reported.len());
        let exact = reported.iter().filter(|&&d| d == tau_ns as f64).count();
        assert!(
            exact * 100 >= reported.len() * 99,
            "{label}: {exact} of {} exact",
            reported.len()
        );
        let reference = lockstep(&set_refs);
        let phi = s["phi_max_rad"].as_f64().unwrap();
        let x_end = s["x_final_m"].as_f64().unwrap();
        assert!(
            (phi - reference.phi_max_rad).abs() < 0.05 * reference.phi_max_rad,
            "{label}: φ_max {phi} vs lockstep {}",
            reference.phi_max_rad
        );
        assert!(
            (x_end - reference.x_final_m).abs() < 0.05 * reference.x_final_m.abs(),
            "{label}: x(3 s) {x_end} vs lockstep {}",
            reference.x_final_m
        );
    }
}

#[test]
fn ctrl_c_leaves_a_complete_run_folder() {
    let _turn = turn();
    let rig = TestRig::new("sigint");
    let mut child = rig.spawn(&["rig.duration_s=30"]);
    std::thread::sleep(Duration::from_secs(3));
    signal(child.id(), "INT");
    let status = wait_with_limit(&mut child, Duration::from_secs(30));
    assert_eq!(status.code(), Some(130));
    let s = rig.summary();
    assert_eq!(s["interrupted"], true);
    assert!(s["samples"]["state"].as_u64().unwrap() > 500, "{}", s["samples"]);
    let mcap = mcap_check(&rig.out().join("run.mcap"));
    assert!(mcap["channels"]["/state"]["count"].as_u64().unwrap() > 500);
    let csv = std::fs::read_to_string(rig.out().join("state.csv")).unwrap();
    assert!(csv.lines().count() > 500);
}

#[test]
fn a_killed_controller_makes_the_plant_zero_its_torque_and_the_launcher_report_it() {
    let _turn = turn();
    let rig = TestRig::new("killctl");
    let mut child = rig.spawn(&["rig.duration_s=20", "plant.controller_timeout_s=0.1"]);
    std::thread::sleep(Duration::from_secs(3));
    signal(rig.pid_of("controller"), "KILL");
    let status = wait_with_limit(&mut child, Duration::from_secs(40));
    assert_eq!(status.code(), Some(3), "the launcher reports a dead service");

    let s = rig.summary();
    let events = s["events"].as_array().unwrap();
    let lost = events.iter().find(|e| e["kind"] == "controller_lost");
    let lost_at = lost
        .and_then(|e| e["t_s"].as_f64())
        .unwrap_or_else(|| panic!("no controller_lost event: {events:?}"));
    // The last torque command and the watchdog: zero torque within 0.1 s (+ one step) of it.
    let (cols, rows) = twip_monitor::read_csv(&rig.out().join("state.csv")).unwrap();
    let t = cols.iter().position(|c| c == "t_s").unwrap();
    let u = cols.iter().position(|c| c == "applied_torque_nm").unwrap();
    let (_, torque_rows) = twip_monitor::read_csv(&rig.out().join("torque.csv")).unwrap();
    let last_command_s = torque_rows.iter().map(|r| r[1]).fold(f64::NEG_INFINITY, f64::max);
    assert!(
        lost_at - last_command_s < 0.1 + 0.02,
        "watchdog fired at {lost_at}, last command {last_command_s}"
    );
    let after: Vec<&Vec<f64>> = rows.iter().filter(|r| r[t] > lost_at + 0.001).collect();
    assert!(!after.is_empty(), "state samples after the loss");
    assert!(after.iter().all(|r| r[u] == 0.0), "torque not zero after the watchdog");
}

#[test]
fn a_killed_plant_is_reported_and_the_next_launch_starts_cleanly() {
    let _turn = turn();
    let rig = TestRig::new("killplant");
    let mut child = rig.spawn(&["rig.duration_s=20"]);
    std::thread::sleep(Duration::from_secs(3));
    signal(rig.pid_of("plant"), "KILL");
    let status = wait_with_limit(&mut child, Duration::from_secs(40));
    assert_eq!(status.code(), Some(3));

    // Same rig name: the dead plant's iceoryx2 resources must not get in the way.
    let mut again = rig.spawn(&["rig.duration_s=2"]);
    let status = wait_with_limit(&mut again, Duration::from_secs(60));
    assert_eq!(status.code(), Some(0));
    assert_eq!(rig.summary()["fell"], false);
}

/// Reads the next text message of a Foxglove client as JSON.
fn foxglove_text(
    ws: &mut tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<std::net::TcpStream>>,
) -> serde_json::Value {
    match ws.read().unwrap() {
        tungstenite::Message::Text(t) => serde_json::from_str(&t).unwrap(),
        other => panic!("expected a text message, got {other:?}"),
    }
}

#[test]
fn an_until_stopped_run_serves_foxglove_live_and_ends_on_ctrl_c() {
    let _turn = turn();
    let rig = TestRig::new("foxglove");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let address = format!("monitor.foxglove=\"127.0.0.1:{port}\"");
    let mut child = rig.spawn(&["rig.duration_s=0", &address]);
    rig.wait_for_motion(Duration::from_secs(30));

    let mut request =
        tungstenite::client::IntoClientRequest::into_client_request(format!("ws://127.0.0.1:{port}/")).unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut ws, _) = tungstenite::connect(request).unwrap();
    assert_eq!(foxglove_text(&mut ws)["op"], "serverInfo");
    let advertise = foxglove_text(&mut ws);
    let state = advertise["channels"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["topic"] == "/state")
        .cloned()
        .unwrap();
    let subscribe = serde_json::json!({"op": "subscribe", "subscriptions": [{"id": 3, "channelId": state["id"]}]});
    ws.send(tungstenite::Message::Text(subscribe.to_string())).unwrap();
    // 500 live samples: (seq, φ, x) as the client received them.
    let mut received = Vec::new();
    while received.len() < 500 {
        if let tungstenite::Message::Binary(frame) = ws.read().unwrap() {
            assert_eq!(frame[0], 1);
            assert_eq!(frame[1..5], 3_u32.to_le_bytes());
            let v: serde_json::Value = serde_json::from_slice(&frame[13..]).unwrap();
            received.push((
                v["seq"].as_u64().unwrap(),
                v["phi_rad"].as_f64().unwrap(),
                v["x_m"].as_f64().unwrap(),
            ));
        }
    }
    drop(ws);
    // Until stopped: still running well past the shipped 25 s would take too long to wait for;
    // it runs on until Ctrl-C, which ends it as interrupted.
    signal(child.id(), "INT");
    let status = wait_with_limit(&mut child, Duration::from_secs(30));
    assert_eq!(status.code(), Some(130));
    assert_eq!(rig.summary()["interrupted"], true);
    let report = std::fs::read_to_string(rig.out().join("report.md")).unwrap();
    assert!(report.contains("until stopped"), "{report}");

    // Every live sample is the recorded one, in order, none missing between the first and last.
    let (columns, rows) = twip_monitor::read_csv(&rig.out().join("state.csv")).unwrap();
    let col = |name: &str| columns.iter().position(|c| c == name).unwrap();
    let (seq, phi, x) = (col("seq"), col("phi_rad"), col("x_m"));
    let by_seq: std::collections::HashMap<u64, &Vec<f64>> = rows.iter().map(|r| (r[seq] as u64, r)).collect();
    for w in received.windows(2) {
        assert_eq!(w[1].0, w[0].0 + 1, "consecutive live samples");
    }
    for (s, p, xm) in &received {
        let row = by_seq[s];
        // serde_json's default reader may round the last bit.
        assert!(
            (row[phi] - p).abs() <= 2.0 * f64::EPSILON * p.abs().max(1e-300),
            "seq {s}: φ {p} vs {}",
            row[phi]
        );
        assert!(
            (row[x] - xm).abs() <= 2.0 * f64::EPSILON * xm.abs().max(1e-300),
            "seq {s}: x {xm} vs {}",
            row[x]
        );
    }
}
