//! The launcher: starts the plant, controller and monitor as child processes and supervises them.
//!
//! Each child is this same binary (`twip-rig plant|controller|monitor --config FILE --set ...`),
//! so every service can also be started by hand in its own terminal. Before it spawns anything the
//! launcher checks what the run needs (the run folder, free space, that no process holds a role
//! of the rig) and takes the rig's launcher role. It then watches the children three ways: their
//! exit statuses, their heartbeats (a live process whose heartbeat stops has stalled) and the
//! events every service publishes. When a service fails it gives the others [`FAULT_SETTLE`] to
//! reach their safe states, stops them, and writes its [`verdict`](crate::verdict) — which
//! service failed, how, when, and what followed — into `summary.json` and `report.md`.
//! Ctrl-C (or SIGTERM) is forwarded to the children as SIGINT, so they finish their records; if
//! the launcher itself dies, every child gets SIGTERM from the kernel
//! ([`supervision`](twip_common::supervision)).

pub mod verdict;

use crate::verdict::{Exit, Observations, ServiceObservation, Verdict, judge};
use anyhow::Context;
use serde::Serialize;
use std::io::IsTerminal;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use twip_common::roles::{RoleOrigins, held_roles};
use twip_common::supervision::LAUNCHER_PID_ENV;
use twip_common::transport::{Peers, RigNode, Sub, drain_with_origin};
use twip_config::faults::{FaultClock, FaultEdge, FaultKind};
use twip_config::{Scenario, WakeName};
use twip_runtime::monotonic_now_ns;
use twip_shared_types::payload::{EventKind, HEARTBEAT_PERIOD_NS, Phase, RigEvent, Role};

pub use crate::verdict::LaunchOutcome;

const ROLES: [Role; 3] = [Role::Plant, Role::Controller, Role::Monitor];
/// How long children get to finish after SIGINT before SIGKILL.
const GRACE: Duration = Duration::from_secs(5);
/// After a service failed, how long the others run on to detect it and reach their safe state.
const FAULT_SETTLE: Duration = Duration::from_millis(1500);
/// A running service whose heartbeat is silent this long while its process lives has stalled.
const STALL_AFTER_NS: u64 = 5 * HEARTBEAT_PERIOD_NS;
/// How often the launcher looks at its children.
const POLL: Duration = Duration::from_millis(10);

/// The child processes as written to `processes.json` in the run folder.
#[derive(Serialize)]
struct ProcessTable<'a> {
    launcher: u32,
    children: Vec<(&'a str, u32)>,
}

/// The children, stopped and reaped on every exit path (an early error included).
struct Children {
    list: Vec<(Role, Child, Option<ExitStatus>)>,
}

impl Children {
    /// Starts every service; with `log`, the plant's and the controller's stderr go into it (the
    /// monitor's terminal view owns the terminal; the monitor diverts its own lines itself).
    fn spawn(config_path: &Path, overrides: &[String], log: Option<&std::fs::File>) -> anyhow::Result<Self> {
        let exe = std::env::current_exe().context("cannot find the twip-rig executable")?;
        let mut children = Self { list: Vec::new() };
        for role in ROLES {
            let mut command = Command::new(&exe);
            command
                .arg(role.name())
                .arg("--config")
                .arg(config_path)
                .stdin(Stdio::null())
                .env(LAUNCHER_PID_ENV, std::process::id().to_string());
            for o in overrides {
                command.arg("--set").arg(o);
            }
            if let Some(file) = log
                && role != Role::Monitor
            {
                let clone = file.try_clone().context("cannot share the rig's log file")?;
                command.stderr(Stdio::from(clone));
            }
            let child = command
                .spawn()
                .with_context(|| format!("cannot start the {} process", role.name()))?;
            children.list.push((role, child, None));
        }
        Ok(children)
    }

    /// Collects the exits that happened; returns the roles that exited now.
    fn poll(&mut self) -> Vec<(Role, ExitStatus)> {
        let mut exited = Vec::new();
        for (role, child, status) in &mut self.list {
            if status.is_none()
                && let Ok(Some(s)) = child.try_wait()
            {
                *status = Some(s);
                exited.push((*role, s));
            }
        }
        exited
    }

    fn all_exited(&self) -> bool {
        self.list.iter().all(|(_, _, s)| s.is_some())
    }

    fn pid(&self, role: Role) -> Option<u32> {
        self.list.iter().find(|(r, _, _)| *r == role).map(|(_, c, _)| c.id())
    }

    fn running(&self, role: Role) -> bool {
        self.list.iter().any(|(r, _, s)| *r == role && s.is_none())
    }

    /// Sends `signal` to `role` if it still runs.
    fn signal(&self, role: Role, signal: libc::c_int) {
        if self.running(role)
            && let Some(pid) = self.pid(role)
        {
            send_signal(pid, signal);
        }
    }

    /// SIGINT to every child still running, then up to [`GRACE`] for them to finish (the monitor
    /// `report_time` more, for its report), then SIGKILL.
    fn stop(&mut self, report_time: Duration, on_exit: &mut impl FnMut(Role, ExitStatus)) {
        for role in ROLES {
            self.signal(role, libc::SIGINT);
        }
        let begun = Instant::now();
        let grace = |role: Role| match role {
            Role::Monitor => GRACE + report_time,
            _ => GRACE,
        };
        loop {
            for (role, status) in self.poll() {
                on_exit(role, status);
            }
            if self.all_exited() {
                return;
            }
            for (role, child, status) in &mut self.list {
                if status.is_none() && begun.elapsed() >= grace(*role) {
                    tracing::warn!(
                        "the {} process did not stop within {:.1} s: killing it",
                        role.name(),
                        grace(*role).as_secs_f64()
                    );
                    let _ = child.kill();
                    // Reaped elsewhere if the wait fails: it is gone, by our SIGKILL.
                    let killed = child
                        .wait()
                        .unwrap_or_else(|_| std::os::unix::process::ExitStatusExt::from_raw(libc::SIGKILL));
                    *status = Some(killed);
                    on_exit(*role, killed);
                }
            }
            std::thread::sleep(POLL);
        }
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        if !self.all_exited() {
            self.stop(Duration::ZERO, &mut |_, _| {});
        }
    }
}

/// The emulator process: stopped (SIGINT, then SIGKILL) when the launcher is done.
struct Emulator(Child);

impl Drop for Emulator {
    fn drop(&mut self) {
        send_signal(self.0.id(), libc::SIGINT);
        let until = Instant::now() + GRACE;
        while Instant::now() < until {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(POLL);
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The launcher's own view of the rig: every service's events and heartbeats.
struct Watch {
    events: Sub<RigEvent>,
    event_origins: RoleOrigins,
    /// Every role's last heartbeat (launcher clock) and phase, from the role's holder only.
    peers: Peers,
    /// Last, so that the ports are dropped before the node.
    _node: RigNode,
}

impl Watch {
    fn open(rig_name: &str) -> anyhow::Result<Self> {
        let node = RigNode::create(rig_name, Role::Launcher)?;
        Ok(Self {
            events: node.subscriber::<RigEvent>(&node.names.events, 256)?,
            event_origins: RoleOrigins::new(rig_name, "events"),
            peers: Peers::new(&node)?,
            _node: node,
        })
    }

    fn poll(&mut self, now: u64, events: &mut Vec<RigEvent>) {
        self.event_origins.arm_pending(now);
        let origins = &mut self.event_origins;
        drain_with_origin(&self.events, |e: RigEvent, publisher| {
            if origins.check(e.source, publisher) == twip_common::roles::OriginCheck::Accepted {
                events.push(e);
            }
        });
        self.peers.update(now);
    }

    /// The last heartbeat of `role` if it was running and has been silent for [`STALL_AFTER_NS`].
    fn stalled_since(&self, role: Role, now: u64) -> Option<u64> {
        match self.peers.last(role) {
            Some((t, Phase::Running)) if now.saturating_sub(t) > STALL_AFTER_NS => Some(t),
            _ => None,
        }
    }
}

/// Checks that the rig's roles are free before anything starts.
fn refuse_held_roles(rig_name: &str) -> anyhow::Result<()> {
    let held = held_roles(rig_name);
    if held.is_empty() {
        return Ok(());
    }
    let list: Vec<String> = held
        .iter()
        .map(|(role, record)| format!("the {} role by pid {}", role.name(), record.pid))
        .collect();
    anyhow::bail!(
        "rig {rig_name:?} is in use: {}; stop those processes, or give this run another rig.name",
        list.join(", ")
    )
}

/// Launches the rig of `config_path` (with `overrides`), supervises it, returns the outcome.
pub fn launch(config_path: &Path, overrides: &[String], stop: &AtomicBool) -> anyhow::Result<LaunchOutcome> {
    let scenario = Scenario::load(config_path, overrides)?;
    let rig = scenario.realtime.rig_name.clone();
    twip_monitor_service::preflight::preflight(&scenario)?;
    let uses_events = scenario.realtime.wake == WakeName::Event || scenario.external.is_some();
    if uses_events && let Some(problem) = twip_common::shm::event_socket_problem(&rig) {
        anyhow::bail!("{}: {problem}", config_path.display());
    }
    refuse_held_roles(&rig)?;
    let mut watch = Watch::open(&rig)?;
    // A summary left by an earlier run in the same folder must not pass for this run's.
    let _ = std::fs::remove_file(scenario.out_dir.join("summary.json"));
    // So are an earlier run's stage traces.
    let _ = std::fs::remove_file(scenario.out_dir.join(twip_common::trace::TRACE_FILE));
    for process in twip_common::trace::TRACE_PROCESSES {
        let _ = std::fs::remove_file(twip_common::trace::part_path(&scenario.out_dir, process));
    }
    // The emulated microcontroller of the hardware bridge, when asked for: up before the bridge.
    let _emulator = match scenario.hardware.emulator_enabled {
        true => {
            let exe = std::env::current_exe().context("cannot find the twip-rig executable")?;
            let child =
                twip_bridge_service::emulate::spawn(&exe, config_path, overrides, &scenario.hardware.emulator_link)?;
            Some(Emulator(child))
        }
        false => None,
    };
    // With a terminal the monitor shows its view there: every other process logs into rig.log.
    let log = match std::io::stdout().is_terminal() {
        true => Some(twip_common::logs::open_log(&scenario.out_dir).with_context(|| {
            format!(
                "cannot open {}",
                twip_common::logs::log_path(&scenario.out_dir).display()
            )
        })?),
        false => None,
    };
    let mut children = Children::spawn(config_path, overrides, log.as_ref())?;
    announce(&scenario, &children, log.as_ref())?;
    let mut obs = Observations {
        services: ROLES.iter().map(|r| ServiceObservation::new(*r)).collect(),
        faults: scenario.faults.rows(),
        ..Observations::default()
    };
    supervise(&scenario, &mut children, &mut watch, &mut obs, stop);
    if log.is_some() {
        twip_common::logs::restore();
        tracing::info!(
            "the services' log lines of this run: {}",
            twip_common::logs::log_path(&scenario.out_dir).display()
        );
    }
    watch.poll(monotonic_now_ns(), &mut obs.events);
    // A Ctrl-C that reached the launcher while it stopped the rest is the user's all the same.
    if stop.load(Ordering::Relaxed) && obs.interrupted_at_ns.is_none() && obs.timed_out_at_ns.is_none() {
        obs.interrupted_at_ns = Some(monotonic_now_ns());
    }
    if let Some(m) = obs.services.iter_mut().find(|s| s.role == Role::Monitor) {
        m.error = recording_error(&scenario.out_dir);
    }
    merge_trace(&scenario, motion_start(&obs.events));
    let verdict = judge(&obs);
    if let Err(e) = write_verdict(&scenario.out_dir, &verdict) {
        tracing::error!("cannot write the verdict into {}: {e:#}", scenario.out_dir.display());
    }
    print_summary(&scenario.out_dir);
    if verdict.failure.is_some() {
        tracing::error!("verdict: {}", verdict.sentence());
    } else {
        tracing::info!("verdict: {}", verdict.sentence());
    }
    Ok(verdict.outcome)
}

/// `rig.trace_s > 0`: the processes' stage traces merged into the run folder's `trace.json`,
/// times from the motion start; a missing part (a killed process writes none) or a damaged one
/// is named in the log and left out.
fn merge_trace(scenario: &Scenario, origin_ns: Option<u64>) {
    if scenario.realtime.trace_ns == 0 {
        return;
    }
    let plant = match scenario.hardware.backend {
        twip_config::hardware::PlantBackend::Hardware => "bridge",
        _ => "plant",
    };
    match twip_common::trace::merge_run(&scenario.out_dir, origin_ns, &["controller", plant]) {
        Ok(problems) => {
            for p in &problems {
                tracing::warn!("{p}");
            }
            tracing::info!(
                "stage trace: {} (open it in ui.perfetto.dev)",
                scenario.out_dir.join(twip_common::trace::TRACE_FILE).display()
            );
        }
        Err(e) => tracing::error!("no stage trace: {e:#}"),
    }
}

/// Writes `processes.json`, logs who runs where, and diverts the log to `rig.log` when the
/// monitor's view owns the terminal.
fn announce(scenario: &Scenario, children: &Children, log: Option<&std::fs::File>) -> anyhow::Result<()> {
    let table = ProcessTable {
        launcher: std::process::id(),
        children: ROLES
            .iter()
            .filter_map(|r| children.pid(*r).map(|p| (r.name(), p)))
            .collect(),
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
    if let Some(file) = log {
        tracing::info!(
            "the monitor's terminal view is up: the services' log lines go to {} until the run is over",
            twip_common::logs::log_path(&scenario.out_dir).display()
        );
        if let Ok(clone) = file.try_clone() {
            twip_common::logs::divert(clone);
        }
    }
    Ok(())
}

/// Records how a service exited.
fn note_exit(obs: &mut Observations, role: Role, status: ExitStatus) {
    let now = monotonic_now_ns();
    tracing::info!("{} {}", role.name(), describe(status));
    if let Some(s) = obs.services.iter_mut().find(|s| s.role == role) {
        s.exit = Some((exit_of(status), now));
    }
}

/// Watches the services until they have all exited, one failed (and the others had
/// [`FAULT_SETTLE`] to reach their safe states), the user interrupted, or the run overran.
fn supervise(
    scenario: &Scenario,
    children: &mut Children,
    watch: &mut Watch,
    obs: &mut Observations,
    stop: &AtomicBool,
) {
    // Generous: connecting, the run, and finishing the records.
    // Until stopped (rig.duration_s = 0): no deadline, only Ctrl-C or a fault ends the run.
    let deadline = (!scenario.until_stopped()).then(|| {
        Instant::now()
            + Duration::from_nanos(scenario.realtime.connect_timeout_ns + scenario.duration_ns)
            + Duration::from_secs(30)
    });
    let mut fault_clock = FaultClock::default();
    let mut failed_at: Option<Instant> = None;
    loop {
        let now = monotonic_now_ns();
        watch.poll(now, &mut obs.events);
        for (role, status) in children.poll() {
            note_exit(obs, role, status);
        }
        inject_kills(scenario, children, obs, &mut fault_clock, now);
        note_stalls(children, watch, obs, now);
        if children.all_exited() {
            break;
        }
        // A service that failed stops the rig; a budget overrun only fails the verdict.
        let verdict = judge(obs);
        let failing = verdict.failure.as_ref().is_some_and(|f| f.how != "deadline_budget");
        if failing {
            let since = *failed_at.get_or_insert_with(|| {
                tracing::error!(
                    "{}; the others get {} s to reach their safe states before they are stopped",
                    verdict.sentence(),
                    FAULT_SETTLE.as_secs_f64()
                );
                Instant::now()
            });
            if since.elapsed() >= FAULT_SETTLE {
                children.stop(report_time(&obs.events), &mut |role, status| {
                    note_exit(obs, role, status)
                });
                break;
            }
        }
        // Ctrl-C: to the launcher, or (a terminal's, to the whole process group) seen first as a
        // service that stopped on request. Either way the rest are stopped the same way.
        let interrupted = stop.load(Ordering::Relaxed);
        if interrupted || verdict.outcome == LaunchOutcome::Interrupted {
            if interrupted {
                obs.interrupted_at_ns = Some(monotonic_now_ns());
            }
            tracing::warn!("interrupted: stopping the services");
            children.stop(report_time(&obs.events), &mut |role, status| {
                note_exit(obs, role, status)
            });
            break;
        }
        if deadline.is_some_and(|d| Instant::now() > d) {
            obs.timed_out_at_ns = Some(monotonic_now_ns());
            children.stop(report_time(&obs.events), &mut |role, status| {
                note_exit(obs, role, status)
            });
            break;
        }
        std::thread::sleep(POLL);
    }
}

/// The schedule's kills, on the motion's clock.
fn inject_kills(
    scenario: &Scenario,
    children: &mut Children,
    obs: &mut Observations,
    fault_clock: &mut FaultClock,
    now: twip_shared_types::TimeNs,
) {
    let Some(start) = motion_start(&obs.events) else {
        return;
    };
    fault_clock.update(&scenario.faults, Role::Launcher, now.saturating_sub(start), |edge| {
        if let FaultEdge::Began(i) = edge
            && let Some(FaultKind::Kill { service, signal }) = scenario.faults.faults.get(i).map(|f| &f.kind)
        {
            tracing::warn!("fault {i}: sending signal {signal} to the {} process", service.name());
            children.signal(*service, *signal);
            obs.signalled.push((*service, *signal, now));
            obs.events.push(RigEvent {
                seq: i as u64,
                t_ns: now,
                kind: EventKind::FaultInjected as u32,
                source: Role::Launcher as u32,
                value: i as f64,
            });
        }
    });
}

/// A service whose heartbeat stopped while it is alive: logged once, with its process state.
fn note_stalls(children: &Children, watch: &Watch, obs: &mut Observations, now: twip_shared_types::TimeNs) {
    for s in &mut obs.services {
        if s.stall.is_none()
            && s.exit.is_none()
            && let Some(since) = watch.stalled_since(s.role, now)
        {
            let state = children.pid(s.role).and_then(process_state);
            tracing::error!(
                "the {} process (pid {}) has sent no heartbeat for {:.1} s{}",
                s.role.name(),
                children.pid(s.role).unwrap_or(0),
                (now - since) as f64 / 1e9,
                if matches!(state, Some('T' | 't')) {
                    " and is stopped"
                } else {
                    ""
                }
            );
            s.stall = Some((since, now, state));
        }
    }
}

/// How much longer than [`GRACE`] the monitor may take to finish after a stop: its report runs
/// the lockstep twin over the span it recorded, at well over 50 times real time.
fn report_time(events: &[RigEvent]) -> Duration {
    let recorded_ns = motion_start(events).map_or(0, |start| monotonic_now_ns().saturating_sub(start));
    Duration::from_nanos(recorded_ns / 50)
}

/// The motion's start, from the plant's MotionStarted event.
fn motion_start(events: &[RigEvent]) -> Option<u64> {
    events
        .iter()
        .find(|e| e.kind == EventKind::MotionStarted as u32 && e.source == Role::Plant as u32)
        .map(|e| e.t_ns)
}

/// The monitor's own account of a recording failure, from its summary.
fn recording_error(out_dir: &Path) -> Option<String> {
    let text = std::fs::read_to_string(out_dir.join("summary.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    v.get("recording_error").and_then(|e| e.as_str()).map(str::to_owned)
}

/// Puts the verdict into `summary.json` (creating a minimal one when the monitor wrote none)
/// and appends it to `report.md`.
fn write_verdict(out_dir: &Path, verdict: &Verdict) -> anyhow::Result<()> {
    let path = out_dir.join("summary.json");
    let mut summary = std::fs::read_to_string(&path)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .unwrap_or_else(|| serde_json::json!({ "note": "the monitor wrote no summary; this is the launcher's" }));
    if let Some(map) = summary.as_object_mut() {
        if let Some(monitor_outcome) = map.remove("outcome") {
            map.insert("monitor_outcome".into(), monitor_outcome);
        }
        map.insert("outcome".into(), serde_json::to_value(verdict.outcome)?);
        map.insert("verdict".into(), serde_json::to_value(verdict)?);
    }
    std::fs::write(&path, serde_json::to_string_pretty(&summary)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    let report = out_dir.join("report.md");
    let mut text = std::fs::read_to_string(&report).unwrap_or_else(|_| "# Real-time run\n".into());
    text.push_str(&verdict_markdown(verdict));
    std::fs::write(&report, text).with_context(|| format!("cannot write {}", report.display()))?;
    Ok(())
}

/// The verdict as a section of `report.md`.
pub fn verdict_markdown(verdict: &Verdict) -> String {
    let mut md = format!(
        "\n## Verdict\n\n**{}** (exit code {})",
        verdict.outcome.name(),
        verdict.exit_code
    );
    if let Some(f) = &verdict.failure {
        md.push_str(&format!(
            ": the {} {} ({}{}).",
            f.service,
            f.detail,
            f.how,
            f.at_s.map(|t| format!(", t = {t:.3} s")).unwrap_or_default()
        ));
    }
    md.push_str("\n\n");
    if !verdict.timeline.is_empty() {
        md.push_str("| t (s) | service | what |\n|---:|---|---|\n");
        for m in &verdict.timeline {
            md.push_str(&format!("| {:.3} | {} | {} |\n", m.at_s, m.service, m.what));
        }
    }
    if !verdict.faults.is_empty() {
        let t = |v: Option<f64>| v.map_or("—".to_string(), |t| format!("{t:.3}"));
        md.push_str("\n### Faults of the schedule\n\n| # | kind | injected at (s) | detected at (s) | by | safe state at (s) | outcome |\n|---:|---|---:|---:|---|---:|---|\n");
        for f in &verdict.faults {
            md.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} |\n",
                f.index,
                f.kind,
                t(f.injected_at_s),
                t(f.detected_at_s),
                f.detected_by.as_deref().unwrap_or("—"),
                t(f.safe_state_at_s),
                f.outcome
            ));
        }
    }
    md
}

fn exit_of(status: ExitStatus) -> Exit {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => Exit::Code(c),
        (None, Some(s)) => Exit::Signal(s),
        _ => Exit::Code(-1),
    }
}

fn describe(status: ExitStatus) -> String {
    match exit_of(status) {
        Exit::Code(0) => "exited normally".into(),
        Exit::Code(c) => format!("exited with code {c}"),
        Exit::Signal(s) => format!("was killed by signal {s}{}", if s == 9 { " (SIGKILL)" } else { "" }),
    }
}

/// The state letter of `/proc/<pid>/stat` (`R`, `S`, `T` stopped, `Z` zombie, ...).
fn process_state(pid: u32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name is in parentheses and may contain spaces: the state follows the last ')'.
    stat.rsplit_once(')')?.1.trim_start().chars().next()
}

#[allow(unsafe_code)]
fn send_signal(pid: u32, signal: libc::c_int) {
    let Ok(pid) = libc::pid_t::try_from(pid) else { return };
    // SAFETY: kill(2) with a child's pid (not yet reaped, so not reused) and a valid signal
    // number has no memory-safety preconditions.
    unsafe {
        libc::kill(pid, signal);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stopped_process_reads_as_t() {
        let Ok(mut child) = Command::new("sleep").arg("5").spawn() else {
            panic!("cannot run sleep");
        };
        let pid = child.id();
        let wait_for = |want: char| {
            let mut state = None;
            for _ in 0..200 {
                state = process_state(pid);
                if state == Some(want) {
                    break;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            state
        };
        let sleeping = wait_for('S');
        send_signal(pid, libc::SIGSTOP);
        let stopped = wait_for('T');
        let _ = child.kill();
        let _ = child.wait();
        assert_eq!((sleeping, stopped), (Some('S'), Some('T')));
        assert_eq!(process_state(u32::MAX), None);
    }
}
