//! The stop paths: from an operator's stop or emergency stop request to the instant the plant
//! (or the hardware bridge) latched zero torque, per path, beside one iceoryx2 hop.
//!
//! A stop ends the run, so every stop is a rig of its own: `twip-rig launch` (long enough never
//! to finish by itself), the motion started, then one request sent the way `twip-rig stop
//! [--estop]` sends it (`twip_common::operate::ask_timed`, the CLI's own path). The figure is
//! the reply's `effective_ns` (the plant's or the bridge's cycle instant at which it latched
//! zero torque; the bridge's disarm) minus the request's `sent_ns`, both `CLOCK_MONOTONIC` on
//! this machine. The terminal view's `E` sends the same request on the same service from the
//! monitor's process, so its row is the same request with the TUI as requester, from this one.
//! Each run must end with its own exit code (37 operator stop, 38 emergency stop); one that does
//! not is reported and left out.
//!
//! The bridge's rows run against `twip-rig emulate` on a pseudo-terminal (the serial profile).

use super::{BenchOptions, Series};
use anyhow::Context;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use twip_common::exit::RigExit;
use twip_common::operate::ask_timed;
use twip_config::Scenario;
use twip_shared_types::operate::{FixedText, OperatorRequest, OperatorServices, ReplyStatus, RequestKind, Requester};
use twip_shared_types::payload::Role;

/// Where the stop goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Target {
    /// The simulated plant.
    Plant,
    /// The hardware bridge against the emulator.
    Bridge,
}

/// One path: its name, target, request and requester.
struct StopPath {
    name: &'static str,
    target: Target,
    kind: RequestKind,
    requester: Requester,
}

const PATHS: [StopPath; 5] = [
    StopPath {
        name: "plant/cli-stop",
        target: Target::Plant,
        kind: RequestKind::Stop,
        requester: Requester::Cli,
    },
    StopPath {
        name: "plant/cli-estop",
        target: Target::Plant,
        kind: RequestKind::EmergencyStop,
        requester: Requester::Cli,
    },
    StopPath {
        name: "plant/tui-estop",
        target: Target::Plant,
        kind: RequestKind::EmergencyStop,
        requester: Requester::Tui,
    },
    StopPath {
        name: "bridge/cli-stop",
        target: Target::Bridge,
        kind: RequestKind::Stop,
        requester: Requester::Cli,
    },
    StopPath {
        name: "bridge/cli-estop",
        target: Target::Bridge,
        kind: RequestKind::EmergencyStop,
        requester: Requester::Cli,
    },
];

/// How long a rig may take to start its motion.
const MOTION_LIMIT: Duration = Duration::from_secs(40);
/// How long a stopped rig may take to end.
const END_LIMIT: Duration = Duration::from_secs(30);
/// A latched stop later than this after its request is not plausible (a clock or reply fault).
const PLAUSIBLE_NS: u64 = 1_000_000_000;

/// Every path's request → zero torque figures against `hop` (one iceoryx2 hop of this run),
/// which leads the rows. `quick`: 2 stops per path (a smoke run), else 20.
pub fn run(scenario: &Scenario, opts: &BenchOptions, hop: &Series) -> anyhow::Result<Vec<Series>> {
    let stops = if opts.quick { 2 } else { 20 };
    let mut rows = vec![hop.clone()];
    for (p, path) in PATHS.iter().enumerate() {
        let mut latencies = Vec::with_capacity(stops);
        let mut before = Vec::new();
        let mut failed = Vec::new();
        for k in 0..stops {
            match one_stop(scenario, opts, path, p * 100 + k) {
                Ok(Latch::After(ns)) => latencies.push(ns),
                Ok(Latch::Before(ns)) => before.push(ns),
                Err(e) => {
                    tracing::warn!("bench: stop {k} of {}: {e:#}", path.name);
                    failed.push(format!("{e:#}"));
                }
            }
        }
        if latencies.is_empty() {
            if !before.is_empty() {
                tracing::warn!(
                    "bench: every reply of {} was stamped before its request: no row",
                    path.name
                );
            }
            tracing::warn!("bench: no stop of {} succeeded; its row is missing", path.name);
            continue;
        }
        let summary = super::bridge::summary(&mut latencies);
        let mut row = Series::from_summary(
            format!("operate/{}/request-to-zero-torque", path.name),
            "operate",
            "request → zero torque latched",
            &summary,
        )
        .against(hop);
        row.transport = "iceoryx2-poll".into();
        row.payload_bytes = std::mem::size_of::<OperatorRequest>() as u64;
        row.rate_hz = 1e9 / scenario.period_ns as f64;
        row.conditions = format!(
            "{} rigs, one {} each ({} as requester{}), sent once the motion ran, at any phase of the {} 1 kHz \
             period; {} failed; {}",
            latencies.len(),
            if path.kind == RequestKind::EmergencyStop {
                "e-stop"
            } else {
                "stop"
            },
            path.requester.name(),
            if path.requester == Requester::Tui {
                ": the request the monitor's E key publishes"
            } else {
                ""
            },
            match path.target {
                Target::Plant => "plant's",
                Target::Bridge => "bridge's (serial emulator)",
            },
            failed.len(),
            match before.iter().max() {
                None => "every reply stamped after its request".to_string(),
                Some(max) => format!(
                    "{} more replies stamped before their request (by up to {:.1} µs: the latching cycle's \
                     wake-up, before its poll; left out)",
                    before.len(),
                    *max as f64 / 1e3
                ),
            }
        );
        rows.push(row);
    }
    Ok(rows)
}

/// One rig started, stopped by `path` once its motion runs, and waited for; the request →
/// zero torque time, ns.
fn one_stop(scenario: &Scenario, opts: &BenchOptions, path: &StopPath, k: usize) -> anyhow::Result<Latch> {
    let rig_name = format!("{}_op{k}", opts.run_id);
    let out = opts.scratch.join(format!("operate-{k}"));
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out)?;
    let link = opts.scratch.join(format!("operate-tty-{k}"));
    let mut sets = vec![
        format!("rig.name={rig_name}"),
        format!("rig.out_dir=\"{}\"", out.display()),
        "rig.duration_s=60".to_string(),
        "rig.max_deadline_miss_fraction=1".to_string(),
    ];
    let mut emulator = match path.target {
        Target::Plant => None,
        Target::Bridge => {
            sets.extend(super::bridge::patient_hardware(&link));
            Some(
                twip_bridge_service::emulate::spawn(&opts.exe, &scenario.source, &[], &link)
                    .context("the bridge's stop paths need twip-rig emulate")?,
            )
        }
    };
    let log = std::fs::File::create(out.join("bench-launch.log"))?;
    let mut command = Command::new(&opts.exe);
    command
        .arg("launch")
        .arg(&scenario.source)
        .stdin(Stdio::null())
        .stdout(Stdio::from(log.try_clone()?))
        .stderr(Stdio::from(log));
    for s in &sets {
        command.arg("--set").arg(s);
    }
    let mut launcher = command.spawn().context("cannot run the rig for the stop benchmark")?;
    let result = stop_when_moving(&rig_name, &out, path, &mut launcher);
    // Whatever happened: the rig ends, its files go.
    let ended = wait_limited(&mut launcher, END_LIMIT);
    if let Some(e) = emulator.as_mut() {
        let _ = e.kill();
        let _ = e.wait();
    }
    twip_common::transport::remove_rig_files(&rig_name);
    let latency = result?;
    let expected = match path.kind {
        RequestKind::EmergencyStop => RigExit::EmergencyStop,
        _ => RigExit::OperatorStop,
    };
    match ended {
        Some(code) if code == i32::from(expected.code()) => Ok(latency),
        Some(code) => anyhow::bail!(
            "the rig ended with exit code {code}, not {} ({}); see {}",
            expected.code(),
            expected.name(),
            out.join("bench-launch.log").display()
        ),
        None => anyhow::bail!("the rig did not end within {END_LIMIT:?} of the stop; it was killed"),
    }
}

/// Waits for the motion (the first event in `events.csv`), then sends the stop; its latency.
fn stop_when_moving(
    rig_name: &str,
    out: &std::path::Path,
    path: &StopPath,
    launcher: &mut std::process::Child,
) -> anyhow::Result<Latch> {
    let events = out.join("events.csv");
    let deadline = Instant::now() + MOTION_LIMIT;
    while !std::fs::read_to_string(&events).is_ok_and(|t| t.lines().count() > 1) {
        if let Ok(Some(status)) = launcher.try_wait() {
            anyhow::bail!("the rig ended before its motion started ({status})");
        }
        anyhow::ensure!(
            Instant::now() < deadline,
            "the motion did not start within {MOTION_LIMIT:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // Some motion first, so the loops are in their steady state.
    std::thread::sleep(Duration::from_millis(300));
    let request = OperatorRequest {
        kind: path.kind as u32,
        requester: path.requester as u32,
        origin: FixedText::new(&format!("bench pid {}", std::process::id())),
        ..OperatorRequest::default()
    };
    let service = OperatorServices::for_rig(rig_name).stop_request;
    let (reply, sent_ns) = ask_timed(rig_name, &service, Role::Plant, request, Duration::from_secs(3))?;
    anyhow::ensure!(
        ReplyStatus::from_code(reply.status) == Some(ReplyStatus::Done),
        "the stop was not done: status {} ({})",
        reply.status,
        reply.text.text().unwrap_or("?")
    );
    latency_of(sent_ns, reply.effective_ns)
}

/// How the reply's instant lies against the request's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Latch {
    /// This long after the request, ns.
    After(u64),
    /// Stamped this long before the request, ns: the plant and the bridge stamp the wake-up of
    /// the cycle that latched, so a request that arrived while that cycle ran (before its poll)
    /// is stamped before it was sent; the latch itself followed the request within that cycle.
    Before(u64),
}

/// The request → latch time, checked: within [`PLAUSIBLE_NS`] of the request either way, and
/// the reply carries an instant.
fn latency_of(sent_ns: u64, effective_ns: u64) -> anyhow::Result<Latch> {
    let implausible = || {
        anyhow::anyhow!(
            "implausible reply: effective_ns {effective_ns} against the request's sent_ns {sent_ns} (allowed: \
             within {PLAUSIBLE_NS} ns of it)"
        )
    };
    if effective_ns == 0 {
        return Err(implausible());
    }
    match effective_ns.checked_sub(sent_ns) {
        Some(ns) if ns <= PLAUSIBLE_NS => Ok(Latch::After(ns)),
        Some(_) => Err(implausible()),
        None => match sent_ns - effective_ns {
            ns if ns <= PLAUSIBLE_NS => Ok(Latch::Before(ns)),
            _ => Err(implausible()),
        },
    }
}

/// Waits up to `limit` for `child`; its exit code, or `None` (then it is killed).
fn wait_limited(child: &mut std::process::Child, limit: Duration) -> Option<i32> {
    let deadline = Instant::now() + limit;
    loop {
        match child.try_wait() {
            Ok(Some(status)) => return status.code(),
            Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
            _ => {
                let _ = child.kill();
                let _ = child.wait();
                return None;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_latch_before_its_request_or_a_second_late_is_refused() {
        assert_eq!(latency_of(1_000, 251_000).ok(), Some(Latch::After(250_000)));
        assert_eq!(latency_of(1_000, 999).ok(), Some(Latch::Before(1)));
        assert!(latency_of(0, PLAUSIBLE_NS + 1).is_err());
        assert!(latency_of(PLAUSIBLE_NS + 2, 1).is_err());
        assert!(latency_of(5, 0).is_err(), "a reply without an instant");
    }

    #[test]
    fn every_path_has_its_own_name() {
        let mut names: Vec<&str> = PATHS.iter().map(|p| p.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), PATHS.len());
    }
}
