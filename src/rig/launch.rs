//! The launcher: starts the plant, controller and monitor as child processes and supervises them.
//!
//! Each child is this same binary (`twip-rig plant|controller|monitor --config FILE --set ...`),
//! so every service can also be started by hand in its own terminal. The launcher waits for
//! the children; when one dies, it reports which and how, stops the others, and exits non-zero.
//! Ctrl-C (or SIGTERM) is forwarded to the children as SIGINT, so they finish their records.

use crate::config::Scenario;
use anyhow::Context;
use serde::Serialize;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The launcher's exit codes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LaunchOutcome {
    /// Every service finished normally.
    Completed = 0,
    /// The pendulum fell.
    Fell = 2,
    /// A service died or lost a peer.
    ServiceFailed = 3,
    /// The controller exceeded its deadline-miss budget.
    DeadlineBudgetExceeded = 4,
    /// Stopped by Ctrl-C / SIGTERM; the run folder is complete up to that point.
    Interrupted = 130,
}

const ROLES: [&str; 3] = ["plant", "controller", "monitor"];
/// How long children get to finish after SIGINT before SIGKILL.
const GRACE: Duration = Duration::from_secs(5);
/// After a service died, how long the others run on to detect it and reach their safe state.
const FAULT_SETTLE: Duration = Duration::from_millis(1500);

/// The child processes as written to `processes.json` in the run folder.
#[derive(Serialize)]
struct ProcessTable<'a> {
    launcher: u32,
    children: Vec<(&'a str, u32)>,
}

/// Launches the rig of `config_path` (with `overrides`), supervises it, returns the outcome.
pub fn launch(config_path: &Path, overrides: &[String], stop: &AtomicBool) -> anyhow::Result<LaunchOutcome> {
    let scenario = Scenario::load(config_path, overrides)?;
    std::fs::create_dir_all(&scenario.out_dir)
        .with_context(|| format!("cannot create the run folder {}", scenario.out_dir.display()))?;
    // A summary left by an earlier run in the same folder must not pass for this run's.
    let _ = std::fs::remove_file(scenario.out_dir.join("summary.json"));
    let exe = std::env::current_exe().context("cannot find the twip-rig executable")?;
    let mut children: Vec<(&str, Child)> = Vec::new();
    for role in ROLES {
        let mut command = Command::new(&exe);
        command.arg(role).arg("--config").arg(config_path).stdin(Stdio::null());
        for o in overrides {
            command.arg("--set").arg(o);
        }
        match command.spawn() {
            Ok(child) => children.push((role, child)),
            Err(e) => {
                stop_all(&mut children);
                return Err(e).with_context(|| format!("cannot start the {role} process"));
            }
        }
    }
    let table = ProcessTable {
        launcher: std::process::id(),
        children: children.iter().map(|(r, c)| (*r, c.id())).collect(),
    };
    let table_path = scenario.out_dir.join("processes.json");
    std::fs::write(&table_path, serde_json::to_string_pretty(&table)? + "\n")
        .with_context(|| format!("cannot write {}", table_path.display()))?;
    tracing::info!(
        "launched rig {:?}: {}; recording to {}",
        scenario.realtime.rig_name,
        table
            .children
            .iter()
            .map(|(r, p)| format!("{r} (pid {p})"))
            .collect::<Vec<_>>()
            .join(", "),
        scenario.out_dir.display()
    );

    // Generous: connecting, the run, and finishing the records.
    let deadline = Instant::now()
        + Duration::from_nanos(scenario.realtime.connect_timeout_ns + scenario.duration_ns)
        + Duration::from_secs(30);
    let mut statuses: Vec<Option<ExitStatus>> = vec![None; children.len()];
    let mut failure: Option<String> = None;
    let mut interrupted = false;
    let mut failed_at: Option<Instant> = None;
    loop {
        for (i, (role, child)) in children.iter_mut().enumerate() {
            if statuses[i].is_none()
                && let Ok(Some(status)) = child.try_wait()
            {
                statuses[i] = Some(status);
                if !status_is_expected(role, status) && failure.is_none() {
                    failure = Some(format!("the {role} process {}", describe(status)));
                }
            }
        }
        if statuses.iter().all(Option::is_some) {
            break;
        }
        if let Some(f) = &failure {
            // Let the others notice the fault and go to their safe states on their own first.
            let since = *failed_at.get_or_insert_with(|| {
                tracing::error!(
                    "{f}; the others get {} s to react before they are stopped",
                    FAULT_SETTLE.as_secs_f64()
                );
                Instant::now()
            });
            if since.elapsed() >= FAULT_SETTLE {
                interrupt_all(&children, &statuses);
                wait_all(&mut children, &mut statuses);
                break;
            }
        }
        if stop.load(Ordering::Relaxed) {
            interrupted = true;
            tracing::warn!("interrupted: stopping the services");
            interrupt_all(&children, &statuses);
            wait_all(&mut children, &mut statuses);
            break;
        }
        if Instant::now() > deadline {
            failure = Some("the run did not end in time".into());
            interrupt_all(&children, &statuses);
            wait_all(&mut children, &mut statuses);
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }

    let code = |role: &str| {
        ROLES
            .iter()
            .position(|r| *r == role)
            .and_then(|i| statuses[i])
            .and_then(|s| s.code())
    };
    for (i, role) in ROLES.iter().enumerate() {
        if let Some(status) = statuses[i] {
            tracing::info!("{role} {}", describe(status));
        }
    }
    print_summary(&scenario.out_dir);
    if interrupted {
        return Ok(LaunchOutcome::Interrupted);
    }
    if let Some(f) = failure {
        tracing::error!("{f}");
        return Ok(LaunchOutcome::ServiceFailed);
    }
    Ok(match (code("plant"), code("controller")) {
        (Some(2), _) => LaunchOutcome::Fell,
        (Some(0), Some(4)) => LaunchOutcome::DeadlineBudgetExceeded,
        (Some(0), Some(0)) => LaunchOutcome::Completed,
        _ => LaunchOutcome::ServiceFailed,
    })
}

/// Exit statuses that are a normal end of a service (a fall is a result, not a failure).
fn status_is_expected(role: &str, status: ExitStatus) -> bool {
    matches!(
        (role, status.code()),
        ("plant", Some(0 | 2)) | ("controller", Some(0 | 4)) | ("monitor", Some(0))
    )
}

fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(0), _) => "exited normally".into(),
        (Some(c), _) => format!("exited with code {c}"),
        (None, Some(s)) => format!("was killed by signal {s}{}", if s == 9 { " (SIGKILL)" } else { "" }),
        _ => "ended".into(),
    }
}

/// Sends SIGINT to every child still running.
fn interrupt_all(children: &[(&str, Child)], statuses: &[Option<ExitStatus>]) {
    for ((_, child), status) in children.iter().zip(statuses) {
        if status.is_none() {
            send_sigint(child.id());
        }
    }
}

/// Waits up to [`GRACE`] for every child, then kills what is left.
fn wait_all(children: &mut [(&str, Child)], statuses: &mut [Option<ExitStatus>]) {
    let until = Instant::now() + GRACE;
    while Instant::now() < until && statuses.iter().any(Option::is_none) {
        for (i, (_, child)) in children.iter_mut().enumerate() {
            if statuses[i].is_none()
                && let Ok(Some(s)) = child.try_wait()
            {
                statuses[i] = Some(s);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    for (i, (role, child)) in children.iter_mut().enumerate() {
        if statuses[i].is_none() {
            tracing::warn!(
                "the {role} process did not stop within {} s: killing it",
                GRACE.as_secs()
            );
            let _ = child.kill();
            statuses[i] = child.wait().ok();
        }
    }
}

fn stop_all(children: &mut [(&str, Child)]) {
    for (_, child) in children.iter_mut() {
        let _ = child.kill();
        let _ = child.wait();
    }
}

#[allow(unsafe_code)]
fn send_sigint(pid: u32) {
    let Ok(pid) = libc::pid_t::try_from(pid) else { return };
    // SAFETY: kill(2) with a child's pid (not yet reaped, so not reused) and a valid signal
    // number has no memory-safety preconditions.
    unsafe {
        libc::kill(pid, libc::SIGINT);
    }
}

/// Prints the key lines of the monitor's summary, if it wrote one.
fn print_summary(out_dir: &Path) {
    let path = out_dir.join("summary.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        tracing::warn!("no summary at {}", path.display());
        return;
    };
    let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) else {
        return;
    };
    let num = |k: &str| v.get(k).and_then(serde_json::Value::as_f64).unwrap_or(f64::NAN);
    println!("real-time run: {}", out_dir.display());
    println!("  max |φ|          {:.4} rad", num("phi_max_rad"));
    println!("  travel (max x)   {:.3} m", num("x_peak_m"));
    println!("  final x          {:.4} m", num("x_final_m"));
    println!(
        "  fell             {}",
        v.get("fell").and_then(serde_json::Value::as_bool).unwrap_or(false)
    );
    if let Some(c) = v.pointer("/timing/controller/wake_lateness") {
        let us = |k: &str| c.get(k).and_then(serde_json::Value::as_f64).unwrap_or(f64::NAN) / 1000.0;
        println!(
            "  controller wake-up lateness p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs",
            us("p50_ns"),
            us("p99_ns"),
            us("max_ns")
        );
    }
    println!("  summary          {}", path.display());
}
