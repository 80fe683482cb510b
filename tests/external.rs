//! `controller.law = "external"` end to end, in the real-time rig and in lockstep: the Rust
//! example balances; a client that sends well-formed nonsense, goes silent, never starts, or a
//! local process that steals the session's token never gets a command to the plant.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code

mod common;

use common::{TestRig, turn, wait_with_limit};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use twip_client::{Client, EXTERNAL_LAST, ExternalState};

/// The example controllers are built next to the binary (`cargo test` builds examples).
fn example(name: &str) -> PathBuf {
    let bin = Path::new(env!("CARGO_BIN_EXE_twip-rig"));
    let path = bin.parent().unwrap().join("examples").join(name);
    assert!(
        path.exists(),
        "{} (built by cargo test with the examples)",
        path.display()
    );
    path
}

/// The external law with `command`; as the deadline budget, the share of late commands is not
/// what these tests check on a shared 2-core VM (`twip-rig bench` measures the latency).
fn external_sets(command: &str) -> Vec<String> {
    external_sets_with_timeout(command, 0.5)
}

/// [`external_sets`] with `controller.external.timeout_s = timeout_s`.
fn external_sets_with_timeout(command: &str, timeout_s: f64) -> Vec<String> {
    vec![
        "controller.law=\"external\"".to_string(),
        format!("controller.external.command={command}"),
        "controller.external.max_bad_fraction=1".to_string(),
        format!("controller.external.timeout_s={timeout_s}"),
    ]
}

fn refs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// The torque column of the run's `torque.csv`.
fn torques(rig: &TestRig) -> Vec<f64> {
    let text = std::fs::read_to_string(rig.out().join("torque.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "torque_nm").unwrap();
    lines
        .map(|l| l.split(',').nth(col).unwrap().parse::<f64>().unwrap())
        .collect()
}

/// Joins a rig started with `controller.external.command = []` from the `external.env` the
/// controller process writes into the run folder.
fn join_by_hand(rig: &TestRig, limit: Duration) -> Client {
    let path = rig.out().join("external.env");
    let deadline = Instant::now() + limit;
    let text = loop {
        if let Ok(text) = std::fs::read_to_string(&path)
            && text.lines().count() >= 3
        {
            break text;
        }
        assert!(Instant::now() < deadline, "no {} within {limit:?}", path.display());
        std::thread::sleep(Duration::from_millis(20));
    };
    let var = |key: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("export {key}=")))
            .unwrap()
            .to_string()
    };
    Client::connect_with_file(
        &var("TWIP_ICEORYX2_CONFIG"),
        &var("TWIP_RIG_NAME"),
        var("TWIP_EXTERNAL_TOKEN").parse().unwrap(),
    )
    .unwrap()
}

/// u = −K (X − X̄) with the error bounded as in examples/external_lqr.rs: K of the rig's
/// zero-delay design (the textbook LQR), so the pendulum stays up while the attack goes on.
fn lqr(s: &ExternalState) -> f64 {
    use std::sync::OnceLock;
    static K: OnceLock<[f64; 4]> = OnceLock::new();
    let k = K.get_or_init(|| {
        let params = twip_controller::DesignParams {
            delay_s: 0.0,
            ..twip_controller::DesignParams::paper()
        };
        let g = twip_controller::Design::new(params).unwrap().gain;
        [g[0], g[1], g[2], g[3]]
    });
    let mut e: [f64; 4] = std::array::from_fn(|i| s.state[i] - s.target[i]);
    e[2] = e[2].clamp(-1.0, 1.0);
    e[3] = e[3].clamp(-1.0, 1.0);
    (-(0..4).map(|i| k[i] * e[i]).sum::<f64>()).clamp(-s.torque_limit_nm, s.torque_limit_nm)
}

/// Answers every state until the last with `answer(client, state)`; returns the states seen.
fn serve(client: &mut Client, mut answer: impl FnMut(&Client, &ExternalState) -> bool) -> u64 {
    let mut seen = 0;
    while let Some(s) = client.next_state(Duration::from_secs(5)).unwrap() {
        if s.flags & EXTERNAL_LAST != 0 {
            break;
        }
        seen += 1;
        if !answer(client, &s) {
            break;
        }
    }
    seen
}

#[test]
fn the_rust_example_balances_in_lockstep_and_in_the_real_time_rig() {
    let _turn = turn();
    let command = format!("[\"{}\"]", example("external_lqr").display());
    let rig = TestRig::new("ext_ok");
    let sim = Command::new(env!("CARGO_BIN_EXE_twip-rig"))
        .arg("sim")
        .arg("--config")
        .arg(rig.config())
        .args(rig.sets(&refs(&external_sets(&command))))
        .args(["--set", "rig.duration_s=5", "--json"])
        .output()
        .unwrap();
    assert!(sim.status.success(), "{}", String::from_utf8_lossy(&sim.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&sim.stdout).unwrap();
    assert_eq!(summary["fell"], false);
    assert_eq!(summary["steps"], 5000, "every step got its command");
    assert!(summary["phi_max_rad"].as_f64().unwrap() < 0.2);

    let mut child = rig.spawn(&refs(
        &[external_sets(&command), vec!["rig.duration_s=3".into()]].concat(),
    ));
    // The rig's live parameters are the built-in laws': an external law's rig says so, at once.
    rig.wait_for_motion(Duration::from_secs(30));
    for args in [&["get"][..], &["set", "controller.q=[1,1,1,1]"]] {
        let asked = common::twip(&[&["param", "--rig", &rig.name][..], args].concat());
        let said = common::text(&asked);
        assert_eq!(asked.status.code(), Some(1), "{said}");
        assert!(said.contains("controller.law = \"external\""), "{said}");
    }
    let status = wait_with_limit(&mut child, Duration::from_secs(60));
    assert!(status.success(), "{status}");
    let timing = &rig.summary()["timing"]["controller"];
    let latency = &timing["external_latency"];
    assert!(latency["count"].as_u64().unwrap() > 2500, "{latency}");
    assert!(latency["p50_ns"].as_u64().unwrap() < 500_000, "{latency}");
    assert_eq!(
        timing["external_rejected"], 0,
        "late ones aside, every command was valid"
    );
    let report = std::fs::read_to_string(rig.out().join("report.md")).unwrap();
    assert!(report.contains("| external controller |"), "{report}");
}

#[test]
fn well_formed_nonsense_never_reaches_the_plant() {
    let _turn = turn();
    let rig = TestRig::new("ext_hostile");
    let sets = [external_sets("[]"), vec!["rig.duration_s=2".into()]].concat();
    let mut child = rig.spawn(&refs(&sets));
    let mut client = join_by_hand(&rig, Duration::from_secs(20));
    // Before every good answer, each way an attacker gets a command wrong, each with a torque
    // the good law never gives (the paper's limit is 100 N·m).
    let marks = [61.0, 62.0, 63.0, 64.0, 65.0, 66.0];
    let mut states = 0;
    serve(&mut client, |c, s| {
        states += 1;
        // The client's own send sets the token; the wrong echoes and values go through it.
        let bad = [
            (s.seq + 1, s.issued_ns, marks[0]),
            (s.seq.wrapping_sub(1), s.issued_ns, marks[1]),
            (s.seq, s.issued_ns + 1, marks[2]),
            (s.seq, s.issued_ns, f64::NAN),
            (s.seq, s.issued_ns, f64::INFINITY),
            (s.seq, s.issued_ns, s.torque_limit_nm + marks[3]),
        ];
        for (seq, issued, torque) in bad {
            let forged = ExternalState {
                seq,
                issued_ns: issued,
                ..*s
            };
            c.reply(&forged, torque, 0).unwrap();
        }
        c.reply(s, lqr(s), 0).unwrap();
        // A duplicate of the good answer with another torque.
        c.reply(s, marks[4], 0).unwrap();
        true
    });
    let status = wait_with_limit(&mut child, Duration::from_secs(60));
    assert!(status.success(), "{status}");
    let applied = torques(&rig);
    assert!(applied.len() > 1000, "{} commands", applied.len());
    assert!(applied.iter().all(|u| u.is_finite() && u.abs() <= 100.0));
    for mark in marks {
        assert!(
            !applied.contains(&mark),
            "a rejected command's torque {mark} reached the plant"
        );
    }
    let timing = &rig.summary()["timing"]["controller"];
    let rejected = timing["external_rejected"].as_u64().unwrap();
    let accepted = timing["external_accepted"].as_u64().unwrap();
    assert!(accepted > 1000, "{timing}");
    // Seven bad commands per answered state (six forged, one duplicate), some judged late.
    let late = timing["external_late"].as_u64().unwrap();
    assert!(
        rejected + late >= 6 * accepted,
        "rejected {rejected} + late {late} for {accepted} accepted"
    );
    assert!(states > 1000);
}

#[test]
fn a_client_that_goes_silent_is_a_verdict_naming_it() {
    let _turn = turn();
    let rig = TestRig::new("ext_silent");
    // Silent for 0.1 s is the client's fault; the plant's watchdog (0.5 s here) is not reached.
    let sets = [external_sets_with_timeout("[]", 0.1), vec!["rig.duration_s=5".into()]].concat();
    let mut child = rig.spawn(&refs(&sets));
    let mut client = join_by_hand(&rig, Duration::from_secs(20));
    let mut answered = 0;
    serve(&mut client, |c, s| {
        c.reply(s, lqr(s), 0).unwrap();
        answered += 1;
        answered < 500
    });
    let status = wait_with_limit(&mut child, Duration::from_secs(60));
    assert_eq!(status.code(), Some(3), "service_failed");
    let verdict = &rig.summary()["verdict"];
    assert_eq!(verdict["failure"]["service"], "external controller", "{verdict}");
    assert_eq!(verdict["failure"]["how"], "external_silent", "{verdict}");
    // Zero torque at the end: the relay's safe state.
    assert_eq!(torques(&rig).last().copied(), Some(0.0));
}

#[test]
fn a_command_that_cannot_start_or_exits_at_once_is_named() {
    let _turn = turn();
    for (tag, command, says) in [
        (
            "ext_missing",
            "[\"/nonexistent/controller\"]",
            "cannot start the external controller `/nonexistent/controller`",
        ),
        ("ext_false", "[\"false\"]", "the external controller `false` exited"),
    ] {
        let rig = TestRig::new(tag);
        let out = Command::new(env!("CARGO_BIN_EXE_twip-rig"))
            .arg("launch")
            .arg(rig.config())
            .args(rig.sets(&refs(&external_sets(command))))
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(3), "{stderr}");
        assert!(stderr.contains(says), "{stderr}");
        assert_eq!(rig.summary()["verdict"]["failure"]["how"], "external_failed");
        let sim = Command::new(env!("CARGO_BIN_EXE_twip-rig"))
            .arg("sim")
            .arg("--config")
            .arg(rig.config())
            .args(rig.sets(&refs(&external_sets(command))))
            .output()
            .unwrap();
        assert_eq!(sim.status.code(), Some(34), "external_failed");
        assert!(String::from_utf8_lossy(&sim.stderr).contains(says));
    }
}

#[test]
fn a_local_process_with_the_stolen_token_is_a_foreign_publisher() {
    let _turn = turn();
    let rig = TestRig::new("ext_foreign");
    let command = format!("[\"{}\"]", example("external_lqr").display());
    let mut child = rig.spawn(&refs(
        &[external_sets(&command), vec!["rig.duration_s=3".into()]].concat(),
    ));
    // The client's environment, read as any process of the same user can.
    let controller = rig.pid_of("controller");
    let deadline = Instant::now() + Duration::from_secs(20);
    let environ = loop {
        let client = std::fs::read_to_string(format!("/proc/{controller}/task/{controller}/children"))
            .ok()
            .and_then(|c| c.split_whitespace().next().map(str::to_owned));
        // Once the child has exec'd the client, its environment holds the session.
        if let Some(pid) = client
            && let Ok(bytes) = std::fs::read(format!("/proc/{pid}/environ"))
            && String::from_utf8_lossy(&bytes).contains("TWIP_EXTERNAL_TOKEN=")
        {
            break String::from_utf8_lossy(&bytes).into_owned();
        }
        assert!(Instant::now() < deadline, "no client process under the controller");
        std::thread::sleep(Duration::from_millis(20));
    };
    let var = |key: &str| {
        environ
            .split('\0')
            .find_map(|kv| kv.strip_prefix(&format!("{key}=")))
            .unwrap()
            .to_string()
    };
    let mut thief = Client::connect_with_file(
        &var("TWIP_ICEORYX2_CONFIG"),
        &var("TWIP_RIG_NAME"),
        var("TWIP_EXTERNAL_TOKEN").parse().unwrap(),
    )
    .unwrap();
    serve(&mut thief, |c, s| {
        c.reply(s, 67.0, 0).unwrap();
        true
    });
    let status = wait_with_limit(&mut child, Duration::from_secs(60));
    assert_eq!(status.code(), Some(5), "foreign_publisher");
    assert!(!torques(&rig).contains(&67.0), "the thief's torque reached the plant");
    assert!(
        rig.summary()["timing"]["controller"]["external_rejected"]
            .as_u64()
            .unwrap()
            > 100
    );
}
