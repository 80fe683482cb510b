//! A monitor on another host: two iceoryx2 domains on one machine joined by `twip-rig tunnel`
//! over Zenoh on 127.0.0.1 (`cargo test --features remote --test remote`).
//!
//! Domain A is the robot: the rig as `twip-rig launch` runs it, plus `twip-rig tunnel --listen`.
//! Domain B is the laptop: its own private directory (`XDG_RUNTIME_DIR`), hence its own token,
//! iceoryx2 prefix, root path and role claims, with `twip-rig tunnel --connect --remote` and
//! `twip-rig monitor --remote`. Both hosts share CLOCK_MONOTONIC here, so the latency the tunnel
//! adds is B's receive time minus A's, sample by sample.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code

mod common;

use common::{TestRig, signal, turn, wait_with_limit};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use twip_shared_types::payload::{STATE_FELL, STATE_FINISHED};

/// One row of a monitor's state.csv.
#[derive(Clone, Copy, Debug)]
struct Row {
    recv_ns: u64,
    sent_ns: u64,
    motion_start_ns: u64,
    flags: u64,
}

/// The rows of a monitor's state.csv by sequence number.
fn state_rows(csv: &Path) -> BTreeMap<u64, Row> {
    let text = std::fs::read_to_string(csv).unwrap_or_else(|e| panic!("{}: {e}", csv.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("no column {name}"))
    };
    let (recv, seq, sent, start, flags) = (
        col("recv_ns"),
        col("seq"),
        col("sent_ns"),
        col("motion_start_ns"),
        col("flags"),
    );
    lines
        .map(|line| {
            let f: Vec<&str> = line.split(',').collect();
            let n = |i: usize| f[i].parse::<u64>().unwrap();
            let row = Row {
                recv_ns: n(recv),
                sent_ns: n(sent),
                motion_start_ns: n(start),
                flags: n(flags),
            };
            (n(seq), row)
        })
        .collect()
}

/// The `q`-quantile of sorted `values` (nearest rank).
fn quantile(sorted: &[i64], q: f64) -> i64 {
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

/// A free TCP port on 127.0.0.1 (bound once, then released for Zenoh).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// `twip-rig <args>` of `rig`'s launch file and overrides, in the domain whose private directory
/// is `home` (`None`: the test's own, domain A).
fn twip(rig: &TestRig, home: Option<&Path>, args: &[&str], extra_sets: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_twip-rig"));
    cmd.args(args)
        .arg("--config")
        .arg(rig.config())
        .args(rig.sets(extra_sets));
    if let Some(home) = home {
        cmd.env("XDG_RUNTIME_DIR", home);
    }
    cmd
}

/// Waits until the remote tunnel's plant claim in domain B names all five of its publishers.
fn wait_for_remote_bridges(home: &Path, rig: &str, tunnel: &mut Child, limit: Duration) {
    let claim = home.join("twip-rig").join(rig).join("roles").join("plant.lock");
    let deadline = Instant::now() + limit;
    while Instant::now() < deadline {
        assert!(tunnel.try_wait().unwrap().is_none(), "the remote tunnel exited early");
        if let Ok(text) = std::fs::read_to_string(&claim)
            && let Ok(record) = serde_json::from_str::<serde_json::Value>(&text)
            && record["publishers"].as_object().is_some_and(|p| p.len() == 5)
        {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!(
        "the remote tunnel did not bridge the rig's five services within {limit:?}: {} holds {:?}",
        claim.display(),
        std::fs::read_to_string(&claim)
    );
}

/// A child killed and reaped when the test ends, also when it fails.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// Stops a process started here with SIGINT and waits for it.
fn stop(child: &mut Child, what: &str) {
    signal(child.id(), "INT");
    let status = wait_with_limit(child, Duration::from_secs(10));
    assert!(status.success(), "{what} ended with {status}");
}

#[test]
fn a_monitor_on_another_host_receives_every_state_sample_of_the_run() {
    let _turn = turn();
    let rig = TestRig::new("remote");
    // Domain B's private directory: 0700 (else twip-rig does not take it), short (iceoryx2's
    // paths are limited).
    let home = tempfile::Builder::new().prefix("tw").tempdir_in("/tmp").unwrap();
    std::fs::set_permissions(home.path(), std::os::unix::fs::PermissionsExt::from_mode(0o700)).unwrap();
    let remote_out: PathBuf = home.path().join("run");
    let remote_out_set = format!("rig.out_dir=\"{}\"", remote_out.display());
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());

    let mut tunnel_a = Reaped(
        twip(&rig, None, &["tunnel", "--listen", &endpoint], &[])
            .spawn()
            .unwrap(),
    );
    let remote_tunnel = ["tunnel", "--connect", &endpoint, "--remote"];
    let mut tunnel_b = Reaped(twip(&rig, Some(home.path()), &remote_tunnel, &[]).spawn().unwrap());
    wait_for_remote_bridges(home.path(), &rig.name, &mut tunnel_b.0, Duration::from_secs(20));

    // In domain B the tunnel holds the rig's roles: an ordinary monitor is refused its role there.
    let refused = twip(&rig, Some(home.path()), &["monitor"], &[&remote_out_set])
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success(), "a second monitor role in domain B");
    assert!(stderr.contains("monitor role"), "{stderr}");

    let mut remote_monitor = Reaped(
        twip(&rig, Some(home.path()), &["monitor", "--remote"], &[&remote_out_set])
            .spawn()
            .unwrap(),
    );
    // Let Zenoh's routes settle before the rig starts.
    std::thread::sleep(Duration::from_millis(500));
    let mut launch = rig.spawn(&["rig.duration_s=2"]);
    let status = wait_with_limit(&mut launch, Duration::from_secs(60));
    assert_eq!(status.code(), Some(0), "the rig's run in domain A");
    let remote_status = wait_with_limit(&mut remote_monitor.0, Duration::from_secs(30));
    assert_eq!(
        remote_status.code(),
        Some(0),
        "the remote monitor ends with the run it watched"
    );
    stop(&mut tunnel_b.0, "the remote tunnel");
    stop(&mut tunnel_a.0, "the rig's tunnel");

    let at_rig = state_rows(&rig.out().join("state.csv"));
    let at_remote = state_rows(&remote_out.join("state.csv"));
    // The run: every state sample from the first that names the motion start to the one that
    // ends the run, as the rig's own monitor saw them (what a monitor drains after that varies).
    let end = |rows: &BTreeMap<u64, Row>| {
        rows.iter()
            .find(|(_, r)| r.flags & u64::from(STATE_FELL | STATE_FINISHED) != 0)
            .map(|(seq, _)| *seq)
            .expect("a sample ends the run")
    };
    let in_run = |rows: &BTreeMap<u64, Row>| -> Vec<u64> {
        let last = end(rows);
        rows.iter()
            .filter(|(seq, r)| r.motion_start_ns != 0 && **seq <= last)
            .map(|(seq, _)| *seq)
            .collect()
    };
    let run = in_run(&at_rig);
    assert!(run.len() > 1500, "a 2 s run at 1 kHz: {} samples", run.len());
    let (first, last) = (run[0], *run.last().unwrap());
    assert_eq!(
        run.len() as u64,
        last - first + 1,
        "the rig's own monitor missed samples"
    );
    let remote_run = in_run(&at_remote);
    let missing: Vec<u64> = run.iter().filter(|s| !at_remote.contains_key(s)).copied().collect();
    assert!(
        missing.is_empty(),
        "{} of {} samples of the run never reached the remote monitor (first missing: {:?})",
        missing.len(),
        run.len(),
        &missing[..missing.len().min(10)]
    );
    assert_eq!(remote_run, run, "the remote monitor saw exactly the run's samples");

    let summary_rig = rig.summary();
    let summary_remote: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(remote_out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(
        summary_remote["samples"]["foreign"], 0,
        "every sample came through the tunnel's claims"
    );
    assert_eq!(summary_remote["samples"]["sequence_gaps"], 0);
    assert_eq!(summary_rig["samples"]["foreign"], 0, "nothing came back into the rig");
    assert_eq!(
        summary_remote["fell"], summary_rig["fell"],
        "both monitors judge the same run"
    );

    // The latency the tunnel adds: B's receive time minus A's, per sample (both monitors poll
    // every 1 ms, so each figure carries up to 1 ms of polling on either side).
    let mut added: Vec<i64> = run
        .iter()
        .map(|s| at_remote[s].recv_ns as i64 - at_rig[s].recv_ns as i64)
        .collect();
    let mut local: Vec<i64> = run
        .iter()
        .map(|s| at_rig[s].recv_ns as i64 - at_rig[s].sent_ns as i64)
        .collect();
    let mut remote: Vec<i64> = run
        .iter()
        .map(|s| at_remote[s].recv_ns as i64 - at_remote[s].sent_ns as i64)
        .collect();
    for v in [&mut added, &mut local, &mut remote] {
        v.sort_unstable();
    }
    let us = |ns: i64| ns as f64 / 1000.0;
    println!(
        "remote monitor: {} of {} state samples of the run received (sent by the plant: seq {first}..={last})",
        remote_run.len(),
        run.len()
    );
    println!(
        "added latency (remote recv - local recv): p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
        us(quantile(&added, 0.5)),
        us(quantile(&added, 0.99)),
        us(*added.last().unwrap())
    );
    println!(
        "send to receive: local monitor p50 {:.0} µs / p99 {:.0} µs; remote monitor p50 {:.0} µs / p99 {:.0} µs",
        us(quantile(&local, 0.5)),
        us(quantile(&local, 0.99)),
        us(quantile(&remote, 0.5)),
        us(quantile(&remote, 0.99))
    );
}
