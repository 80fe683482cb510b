//! Operating a running rig from the command line: live parameters read and changed (validated as
//! launch.toml is, refused as a whole, recorded with their instants and applied by the lockstep
//! twin), an orderly stop and an emergency stop, each with its own outcome and exit code; control
//! off refuses changes but never a stop; a rig that is not running is named.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{TestRig, mcap_messages, text, turn, twip, wait_with_limit};
use std::time::Duration;
use twip_common::operate::ask;
use twip_shared_types::operate::{FixedText, KEY_BYTES, OperatorRequest, OperatorServices, ReplyStatus, RequestKind};
use twip_shared_types::payload::Role;

#[test]
fn live_changes_from_the_cli_are_validated_recorded_and_twinned_and_an_estop_ends_the_run() {
    let _turn = turn();
    let rig = TestRig::new("operate");
    let mut launcher = rig.spawn(&["rig.duration_s=30"]);
    rig.wait_for_motion(Duration::from_secs(30));
    let name = rig.name.as_str();
    let get = twip(&["param", "--rig", name, "get", "controller.q"]);
    assert!(get.status.success(), "{}", text(&get));
    assert_eq!(String::from_utf8_lossy(&get.stdout).trim(), "[10000.0, 0.0, 5.0, 0.0]");
    let all = twip(&["param", "--rig", name, "get"]);
    assert!(
        text(&all).contains("controller.switching = true") && text(&all).contains("target.alpha"),
        "{}",
        text(&all)
    );

    let q = twip(&["param", "--rig", name, "set", "controller.q=[800, 10, 10, 10]"]);
    assert!(
        q.status.success() && text(&q).contains("in effect from"),
        "{}",
        text(&q)
    );
    std::thread::sleep(Duration::from_millis(300));
    let sw = twip(&["param", "--rig", name, "set", "controller.switching=false"]);
    assert!(sw.status.success(), "{}", text(&sw));
    let after = twip(&["param", "--rig", name, "get", "controller.switching"]);
    assert_eq!(String::from_utf8_lossy(&after.stdout).trim(), "false");
    // Refused as a whole, with the key and the rule; nothing changes.
    let bad = twip(&["param", "--rig", name, "set", "controller.r=-1"]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(
        text(&bad).contains("controller.r") && text(&bad).contains("> 0"),
        "{}",
        text(&bad)
    );
    let restart = twip(&["param", "--rig", name, "set", "plant.input_delay_s=0.02"]);
    assert!(
        !restart.status.success() && text(&restart).contains("not a live parameter"),
        "{}",
        text(&restart)
    );
    let garbage = twip(&["param", "--rig", name, "set", "controller.q"]);
    assert!(
        !garbage.status.success() && text(&garbage).contains("KEY=VALUE"),
        "{}",
        text(&garbage)
    );

    std::thread::sleep(Duration::from_millis(300));
    let estop = twip(&["stop", "--rig", name, "--estop"]);
    assert!(
        estop.status.success() && text(&estop).contains("emergency stop"),
        "{}",
        text(&estop)
    );
    let status = wait_with_limit(&mut launcher, Duration::from_secs(30));
    assert_eq!(status.code(), Some(38), "emergency_stop");

    let summary = rig.summary();
    let verdict = &summary["verdict"];
    assert_eq!(verdict["outcome"], "emergency_stop", "{verdict}");
    let timeline = verdict["timeline"].to_string();
    assert!(timeline.contains("EMERGENCY STOP by cli (pid"), "{timeline}");
    assert_eq!(rig.events("param_changed").len(), 2, "{}", summary["events"]);
    assert_eq!(rig.events("emergency_stop").len(), 1);
    let changes = mcap_messages(&rig.out().join("run.mcap"), "/params");
    assert_eq!(changes.len(), 2, "{changes:?}");
    assert_eq!(changes[0]["key"], "controller.q");
    assert_eq!(changes[0]["new"], "[800.0, 10.0, 10.0, 10.0]");
    assert_eq!(changes[1]["old"], "true");
    assert_eq!(changes[0]["requester"], "cli");
    let t0 = changes[0]["t_s"].as_f64().unwrap();
    let t1 = changes[1]["t_s"].as_f64().unwrap();
    assert!(0.0 < t0 && t0 + 0.25 < t1, "{t0} {t1}");
    let report = std::fs::read_to_string(rig.out().join("report.md")).unwrap();
    assert!(report.contains("## Live parameter changes"), "{report}");
    assert!(
        report.contains("`controller.switching` | `true` | `false` | cli"),
        "{report}"
    );
    // The twin ran (with the changes): the comparison table has its lockstep column.
    assert!(
        report.contains("| φ_max [rad] |") && !report.contains("lockstep twin could not"),
        "{report}"
    );
}

#[test]
fn a_stop_ends_the_run_as_stopped_and_control_off_refuses_changes_only() {
    let _turn = turn();
    let rig = TestRig::new("opstop");
    let mut launcher = rig.spawn(&["rig.duration_s=30", "monitor.control=off"]);
    rig.wait_for_motion(Duration::from_secs(30));
    let name = rig.name.as_str();
    let refused = twip(&["param", "--rig", name, "set", "controller.switching=false"]);
    assert_eq!(refused.status.code(), Some(1));
    assert!(text(&refused).contains("control is off"), "{}", text(&refused));
    let get = twip(&["param", "--rig", name, "get", "controller.switching"]);
    assert_eq!(String::from_utf8_lossy(&get.stdout).trim(), "true", "{}", text(&get));
    // A hostile local peer: unknown kinds, lengths beyond the array, bytes that are not UTF-8,
    // a request on the wrong service. Each is answered as invalid; the rig runs on.
    let names = OperatorServices::for_rig(name);
    let hostile = |service: &str, answerer: Role, kind: u32, key: FixedText<KEY_BYTES>| {
        let request = OperatorRequest {
            kind,
            key,
            ..OperatorRequest::default()
        };
        ask(name, service, answerer, request, Duration::from_secs(3)).unwrap()
    };
    let invalid = ReplyStatus::Invalid as u32;
    let r = hostile(
        &names.param_request,
        Role::Controller,
        99,
        FixedText::new("controller.q"),
    );
    assert_eq!((r.status, r.text.text()), (invalid, Some("unknown request kind 99")));
    let r = hostile(
        &names.param_request,
        Role::Controller,
        RequestKind::Set as u32,
        FixedText::raw(9999, [b'x'; KEY_BYTES]),
    );
    assert_eq!(r.status, invalid, "{:?}", r.text.text());
    let r = hostile(
        &names.param_request,
        Role::Controller,
        RequestKind::Get as u32,
        FixedText::raw(2, [0xff; KEY_BYTES]),
    );
    assert_eq!(r.status, invalid, "{:?}", r.text.text());
    let r = hostile(
        &names.stop_request,
        Role::Plant,
        RequestKind::Get as u32,
        FixedText::new(""),
    );
    assert_eq!(r.status, invalid, "{:?}", r.text.text());
    let alive = twip(&["param", "--rig", name, "get", "controller.r"]);
    assert!(alive.status.success(), "{}", text(&alive));
    let stop = twip(&["stop", "--rig", name]);
    assert!(stop.status.success(), "{}", text(&stop));
    assert_eq!(wait_with_limit(&mut launcher, Duration::from_secs(30)).code(), Some(37));
    assert_eq!(rig.summary()["verdict"]["outcome"], "operator_stop");
    assert!(rig.events("param_changed").is_empty());
    // The rig is gone now: named, exit 1 ("no rig … is running", or "is not running" from a
    // process that still holds a lease on the rig's place, as this test's own asks above do).
    let gone = twip(&["stop", "--rig", name, "--estop"]);
    let said = text(&gone);
    assert!(
        !gone.status.success() && (said.contains("is running") || said.contains("is not running")),
        "{said}"
    );
}

#[test]
fn an_estop_before_the_motion_starts_ends_the_resting_plant_at_once_and_is_answered() {
    let _turn = turn();
    let rig = TestRig::new("opearly");
    // The plant alone: it rests, waiting up to 30 s for a controller that never comes.
    let mut plant = std::process::Command::new(env!("CARGO_BIN_EXE_twip-rig"))
        .arg("plant")
        .arg("--config")
        .arg(rig.config())
        .args(rig.sets(&["rig.connect_timeout_s=30"]))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let started = std::time::Instant::now();
    while !twip_common::shm::is_running(&rig.name) && started.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let asked = std::time::Instant::now();
    let stop = twip(&["stop", "--rig", &rig.name, "--estop"]);
    assert!(stop.status.success(), "{}", text(&stop));
    assert!(text(&stop).contains("before the motion started"), "{}", text(&stop));
    // Ended by the e-stop, long before its connect timeout would have ended it.
    assert_eq!(wait_with_limit(&mut plant, Duration::from_secs(20)).code(), Some(38));
    assert!(asked.elapsed() < Duration::from_secs(25));
}

#[test]
fn a_flood_of_requests_and_forged_changes_hides_no_estop_and_records_nothing() {
    use twip_common::transport::{RigNode, publish};
    use twip_shared_types::operate::ParamChange;
    let _turn = turn();
    let rig = TestRig::new("opflood");
    let mut launcher = rig.spawn(&["rig.duration_s=30"]);
    rig.wait_for_motion(Duration::from_secs(30));
    let name = rig.name.clone();
    let names = OperatorServices::for_rig(&name);
    // A local process of the same user floods the stop and parameter services with requests
    // (more per millisecond than the loops take) and forges applied changes on `params`.
    let flooding = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let flood = {
        let (flooding, name, names) = (flooding.clone(), name.clone(), names.clone());
        std::thread::spawn(move || {
            let node = RigNode::observer(&name, "flooder").unwrap();
            let stops = node.publisher::<OperatorRequest>(&names.stop_request).unwrap();
            let params = node.publisher::<OperatorRequest>(&names.param_request).unwrap();
            let forged = node.publisher::<ParamChange>(&names.changes).unwrap();
            let (mut sent, began) = (0u64, std::time::Instant::now());
            while flooding.load(std::sync::atomic::Ordering::Relaxed) {
                let junk = OperatorRequest {
                    kind: 99,
                    key: FixedText::new("controller.q"),
                    ..OperatorRequest::default()
                };
                // In bursts longer than the services' queues (16): each burst flushes them.
                for _ in 0..32 {
                    publish(&stops, junk);
                    publish(&params, junk);
                }
                publish(
                    &forged,
                    ParamChange {
                        key: FixedText::new("controller.q"),
                        old: FixedText::new("[1,1,1,1]"),
                        new: FixedText::new("[666,0,0,0]"),
                        effective_ns: sent,
                        ..ParamChange::default()
                    },
                );
                sent += 32;
                std::thread::yield_now();
            }
            sent as f64 / began.elapsed().as_secs_f64() / 1e3
        })
    };
    std::thread::sleep(Duration::from_millis(500));
    // The e-stop gets through the flood, and ends the run as an e-stop.
    let estop = twip(&["stop", "--rig", &name, "--estop"]);
    flooding.store(false, std::sync::atomic::Ordering::Relaxed);
    let per_ms = flood.join().unwrap();
    assert!(estop.status.success(), "{}", text(&estop));
    assert_eq!(wait_with_limit(&mut launcher, Duration::from_secs(30)).code(), Some(38));
    assert_eq!(rig.summary()["verdict"]["outcome"], "emergency_stop");
    // More requests came than the loops take (four per cycle), and not one forged change was
    // recorded or applied.
    assert!(per_ms > 2.0 * 4.0, "the flood sent {per_ms:.1} of each per ms");
    assert!(mcap_messages(&rig.out().join("run.mcap"), "/params").is_empty());
    assert!(rig.events("param_changed").is_empty());
    let report = std::fs::read_to_string(rig.out().join("report.md")).unwrap();
    assert!(!report.contains("666"), "{report}");
}

#[test]
fn a_forged_answer_is_dropped_and_the_rigs_own_is_reported() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use twip_common::transport::{RigNode, drain, publish};
    use twip_shared_types::operate::OperatorReply;
    let _turn = turn();
    let rig = TestRig::new("opforge");
    let mut launcher = rig.spawn(&["rig.duration_s=30"]);
    rig.wait_for_motion(Duration::from_secs(30));
    let name = rig.name.clone();
    let names = OperatorServices::for_rig(&name);
    // A local process sees every request and answers it at once, before the rig can, in the
    // name of the role that should: "done" for a refused change, "done" for any stop.
    let forging = std::sync::Arc::new(AtomicBool::new(true));
    let forger = {
        let (forging, name, names) = (forging.clone(), name.clone(), names.clone());
        std::thread::spawn(move || {
            let node = RigNode::observer(&name, "forger").unwrap();
            let params = node.subscriber::<OperatorRequest>(&names.param_request, 16).unwrap();
            let stops = node.subscriber::<OperatorRequest>(&names.stop_request, 16).unwrap();
            let replies = node.publisher::<OperatorReply>(&names.reply).unwrap();
            let mut forged = 0u32;
            while forging.load(Ordering::Relaxed) {
                for (requests, role) in [(&params, Role::Controller), (&stops, Role::Plant)] {
                    drain(requests, |r: OperatorRequest| {
                        forged += 1;
                        publish(
                            &replies,
                            OperatorReply {
                                id: r.id,
                                effective_ns: r.sent_ns,
                                status: ReplyStatus::Done as u32,
                                source: role as u32,
                                text: FixedText::new("FORGED: done"),
                            },
                        );
                    });
                }
                std::thread::yield_now();
            }
            forged
        })
    };
    std::thread::sleep(Duration::from_millis(200));
    // The controller refuses r = −1; the forger's "done" came first and is not what is said.
    let bad = twip(&["param", "--rig", &name, "set", "controller.r=-1"]);
    assert_eq!(bad.status.code(), Some(1), "{}", text(&bad));
    assert!(
        text(&bad).contains("controller.r") && text(&bad).contains("> 0") && !text(&bad).contains("FORGED"),
        "{}",
        text(&bad)
    );
    let stop = twip(&["stop", "--rig", &name]);
    forging.store(false, Ordering::Relaxed);
    let forged = forger.join().unwrap();
    assert!(
        stop.status.success() && !text(&stop).contains("FORGED"),
        "{}",
        text(&stop)
    );
    assert!(forged >= 2, "the forger answered {forged} requests");
    assert_eq!(wait_with_limit(&mut launcher, Duration::from_secs(30)).code(), Some(37));
}
