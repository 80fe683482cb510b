//! The monitor process: records a real-time run, shows it live and reports on it.
//!
//! The monitor subscribes to all five services of the rig (`state`, `torque`, `stats`, `events`,
//! `heartbeat`), polls them every [`POLL_PERIOD_NS`] on an absolute grid, checks each sample into
//! the run's [`Recording`] and writes it, as it arrives, into the run folder
//! ([`Recorder`]: CSV per stream and `run.mcap`). The files are flushed at least every
//! [`FLUSH_PERIOD_NS`] and closed on every exit path, so a crash loses at most a second and the
//! MCAP file is always finished. When the [`Lifecycle`] says the run is over, [`report`] writes
//! `summary.json` ([`summary`]), `report.md` and `run.png`.
//!
//! Samples are accepted only from the holders of the roles that send them (the rest are counted
//! as foreign and not recorded). A recording that cannot be written (disk full) stops the rig at
//! once: the monitor publishes a `RecordingFailed` event (the plant latches zero torque and ends
//! the run), frees its [`Reserve`] so the files can still be closed, and writes a summary that
//! names the error and the file.
//!
//! The pure parts are in `twip-monitor` (`ingest`, `record`, `live`); this file is the shell:
//! ports, the poll loop, the live view's output.

mod report;
pub mod summary;

use crate::config::Scenario;
use crate::rig::plant::EventLog;
use crate::rig::roles::{Origin, OriginCheck, RoleOrigins};
use crate::rig::transport::{self, Pub, RigNode, SUBSCRIBER_BUFFER, Sub, drain_with_origin};
use anyhow::{Context, anyhow};
use std::fmt::Write as _;
use std::io::{IsTerminal, Write as _};
use std::sync::atomic::{AtomicBool, Ordering};
use twip_monitor::ingest::{Ingest, Lifecycle, Recording, Verdict, event_name};
use twip_monitor::live::{dashboard, log_line};
use twip_monitor::record::{
    Recorder, Stream, Val, event_fields, heartbeat_fields, state_fields, stats_fields, torque_fields,
};
use twip_runtime::clock::{monotonic_now_ns, sleep_until_ns};
use twip_shared_types::payload::{
    EventKind, HEARTBEAT_PERIOD_NS, Heartbeat, Phase, PlantEvent, Role, StateSample, TimingStats, TorqueSample,
};
use twip_shared_types::{TimeNs, ns_to_seconds};

pub use twip_monitor::ingest::MonitorOutcome;

/// How often the monitor polls its subscribers, ns (an absolute grid).
pub const POLL_PERIOD_NS: u64 = 1_000_000;
/// The CSV files and the MCAP recording are flushed at least this often, ns.
pub const FLUSH_PERIOD_NS: u64 = 1_000_000_000;
/// Redraw period of the terminal dashboard, ns.
const DASHBOARD_PERIOD_NS: u64 = 200_000_000;
/// Period of the log line when stdout is not a terminal, ns.
const LOG_PERIOD_NS: u64 = 1_000_000_000;

/// Runs the monitor of `scenario` until the run ends, `stop` is set or the plant is lost; then
/// writes `summary.json`, `report.md` and `run.png` beside the recordings in `scenario.out_dir`.
///
/// Errors: the iceoryx2 node or ports cannot be created, the run folder or a recording cannot be
/// written, or the plant never appeared within `rig.connect_timeout_s`. The recordings are closed
/// (CSV flushed, MCAP finished) on every path.
pub fn run(scenario: &Scenario, stop: &AtomicBool) -> anyhow::Result<MonitorOutcome> {
    let rig = &scenario.realtime.rig_name;
    let node = RigNode::create(rig, Role::Monitor)?;
    let mut ports = Ports::open(node)?;
    let announced = [
        ("heartbeat", ports.heartbeat_pub.id().value()),
        ("events", ports.events_pub.publisher_id()),
    ];
    ports.node.announce(&announced)?;
    let dir = &scenario.out_dir;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create the run folder {}", dir.display()))?;
    let reserve = Reserve::create(dir)?;
    let recorder = Recorder::create(dir)?;
    let started_ns = monotonic_now_ns();
    let mut session = Session {
        scenario,
        recorder: Some(recorder),
        rec: Recording::default(),
        life: Lifecycle::new(started_ns, scenario.realtime.connect_timeout_ns),
        live: LiveView::new(std::io::stdout().is_terminal()),
        heartbeat_seq: 0,
        phase: Phase::Ready,
        error: None,
        origins: Origins::new(rig),
        reserve: Some(reserve),
        recording_error: None,
    };
    tracing::info!(
        "monitor of rig {rig:?} recording into {} (waiting up to {:.1} s for the plant)",
        dir.display(),
        ns_to_seconds(scenario.realtime.connect_timeout_ns)
    );
    let result = session.record(&ports, stop);
    session.final_frame();

    // Close the recordings on every path before anything else can fail.
    let phase = if result.is_ok() {
        Phase::Finished
    } else {
        Phase::Faulted
    };
    session.send_heartbeat(&ports, phase, monotonic_now_ns());
    let closed = match session.recorder.take() {
        Some(r) => r.finish(),
        None => Ok(Vec::new()),
    };
    let outcome = match result {
        Ok(outcome) => outcome,
        Err(e) => {
            if let Err(close) = closed {
                tracing::error!("{close:#}");
            }
            return Err(e);
        }
    };
    let mut written = match closed {
        Ok(paths) => paths,
        Err(e) if outcome == MonitorOutcome::RecordingFailed => {
            tracing::error!("closing the recordings after the failure: {e:#}");
            Vec::new()
        }
        Err(e) => return Err(e.into()),
    };
    if outcome == MonitorOutcome::PlantLost {
        ports.node.cleanup_dead_nodes();
    }
    tracing::info!(
        "monitor: run {} ({} state samples)",
        outcome.name(),
        session.rec.state_counts.received
    );
    session.rec.foreign_samples = session.origins.foreign();
    written.extend(report::write_outputs(
        scenario,
        &session.rec,
        outcome,
        session.recording_error.as_deref(),
    )?);
    for path in &written {
        tracing::info!("wrote {}", path.display());
    }
    Ok(outcome)
}

/// Disk space held back for the end of a run: freed when a recording fails, so that the MCAP
/// index, `summary.json` and `report.md` can still be written on a full disk.
struct Reserve {
    path: std::path::PathBuf,
}

/// The size of the [`Reserve`]: the summary, the report and the MCAP index with room to spare.
const RESERVE_BYTES: usize = 4 << 20;
/// Below this much free space the monitor stops the rig (a recording failure) while its files
/// can still be closed: about two seconds of recording at 1 kHz.
const LOW_SPACE_BYTES: u64 = 3 << 20;
/// How often the free space is checked, ns.
const SPACE_CHECK_PERIOD_NS: u64 = 50_000_000;

impl Reserve {
    fn create(dir: &std::path::Path) -> anyhow::Result<Self> {
        let path = dir.join(".twip-reserve");
        std::fs::write(&path, vec![0u8; RESERVE_BYTES])
            .with_context(|| format!("cannot set aside {} MiB in {}", RESERVE_BYTES >> 20, path.display()))?;
        Ok(Self { path })
    }
}

impl Drop for Reserve {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Who may send what: each stream is accepted only from its role's holder.
struct Origins {
    state: Origin,
    torque: Origin,
    stats: RoleOrigins,
    events: RoleOrigins,
    heartbeat: RoleOrigins,
}

impl Origins {
    fn new(rig: &str) -> Self {
        Self {
            state: Origin::new(rig, Role::Plant, "state"),
            torque: Origin::new(rig, Role::Controller, "torque"),
            stats: RoleOrigins::new(rig, "stats"),
            events: RoleOrigins::new(rig, "events"),
            heartbeat: RoleOrigins::new(rig, "heartbeat"),
        }
    }

    fn foreign(&self) -> u64 {
        self.state.foreign
            + self.torque.foreign
            + self.stats.foreign()
            + self.events.foreign()
            + self.heartbeat.foreign()
    }
}

/// The monitor's iceoryx2 ports.
struct Ports {
    state: Sub<StateSample>,
    torque: Sub<TorqueSample>,
    stats: Sub<TimingStats>,
    events: Sub<PlantEvent>,
    heartbeat: Sub<Heartbeat>,
    heartbeat_pub: Pub<Heartbeat>,
    events_pub: EventLog,
    /// Last, so that the ports are dropped before the node.
    node: RigNode,
}

impl Ports {
    fn open(node: RigNode) -> anyhow::Result<Self> {
        let n = node.names.clone();
        Ok(Self {
            state: node.subscriber(&n.state, SUBSCRIBER_BUFFER)?,
            torque: node.subscriber(&n.torque, SUBSCRIBER_BUFFER)?,
            stats: node.subscriber(&n.stats, SUBSCRIBER_BUFFER)?,
            events: node.subscriber(&n.events, SUBSCRIBER_BUFFER)?,
            heartbeat: node.subscriber(&n.heartbeat, SUBSCRIBER_BUFFER)?,
            heartbeat_pub: node.publisher(&n.heartbeat)?,
            events_pub: EventLog::new(node.publisher(&n.events)?, Role::Monitor),
            node,
        })
    }
}

/// The state of one monitor run.
struct Session<'a> {
    scenario: &'a Scenario,
    /// `Some` until the run is over.
    recorder: Option<Recorder>,
    rec: Recording,
    life: Lifecycle,
    live: LiveView,
    heartbeat_seq: u64,
    phase: Phase,
    /// The first recording error; it ends the loop.
    error: Option<anyhow::Error>,
    origins: Origins,
    /// Released when a recording fails.
    reserve: Option<Reserve>,
    /// The recording failure, in words (file and OS error), for the summary.
    recording_error: Option<String>,
}

impl Session<'_> {
    /// The poll loop: drains, records, shows, and decides when the run is over.
    fn record(&mut self, ports: &Ports, stop: &AtomicBool) -> anyhow::Result<MonitorOutcome> {
        let t0 = monotonic_now_ns();
        let mut next_poll = t0;
        let mut next_heartbeat = t0;
        let mut next_flush = t0 + FLUSH_PERIOD_NS;
        let mut next_space_check = t0;
        loop {
            self.drain(ports);
            let now = monotonic_now_ns();
            // Stop while the files can still be closed cleanly, before a write fails.
            if now >= next_space_check {
                next_space_check = now + SPACE_CHECK_PERIOD_NS;
                if let Ok(free) = crate::rig::preflight::free_space(&self.scenario.out_dir)
                    && free < LOW_SPACE_BYTES
                {
                    self.error.get_or_insert(anyhow!(
                        "the disk of {} is nearly full: {} bytes free (the monitor stops below {LOW_SPACE_BYTES}, \
                         keeping room to close its files)",
                        self.scenario.out_dir.display(),
                        free
                    ));
                }
            }
            if now >= next_flush {
                if let Some(r) = self.recorder.as_mut()
                    && let Err(e) = r.flush()
                {
                    self.error.get_or_insert(e.into());
                }
                next_flush = advance_grid(next_flush, FLUSH_PERIOD_NS, now);
            }
            if let Some(e) = self.error.take() {
                return Ok(self.recording_failed(ports, e, now));
            }
            if now >= next_heartbeat {
                self.send_heartbeat(ports, self.phase, now);
                next_heartbeat = advance_grid(next_heartbeat, HEARTBEAT_PERIOD_NS, now);
            }
            let (rec, phase) = (&self.rec, self.phase);
            let rig_name = &self.scenario.realtime.rig_name;
            let duration_s = ns_to_seconds(self.scenario.duration_ns);
            self.live.tick(
                now,
                || dashboard(rec, rig_name, duration_s, phase, now),
                || log_line(rec, phase, now),
            );
            match self.life.check(now, stop.load(Ordering::Relaxed)) {
                Verdict::Continue => {}
                Verdict::Done(outcome) => return Ok(outcome),
                Verdict::PlantNeverAppeared => {
                    return Err(anyhow!(
                        "the plant never appeared: nothing from the plant of rig {:?} (no state sample, heartbeat, \
                         event or timing report) within rig.connect_timeout_s = {} s; is the plant process running \
                         with the same rig.name?",
                        self.scenario.realtime.rig_name,
                        ns_to_seconds(self.scenario.realtime.connect_timeout_ns)
                    ));
                }
            }
            next_poll = advance_grid(next_poll, POLL_PERIOD_NS, monotonic_now_ns());
            sleep_until_ns(next_poll);
        }
    }

    /// A recording could not be written: tell the rig to stop (the plant latches zero torque),
    /// free the reserve so the files can be closed and the summary written.
    fn recording_failed(&mut self, ports: &Ports, error: anyhow::Error, now: TimeNs) -> MonitorOutcome {
        let os_error = error
            .chain()
            .find_map(|c| c.downcast_ref::<std::io::Error>())
            .and_then(std::io::Error::raw_os_error);
        ports
            .events_pub
            .send(now, EventKind::RecordingFailed, f64::from(os_error.unwrap_or(0)));
        self.reserve = None;
        let message = format!("{error}");
        tracing::error!("monitor: {message}; the rig stops");
        self.recording_error = Some(message);
        MonitorOutcome::RecordingFailed
    }

    /// Drains every subscriber once, recording each sample with its receive time; samples from a
    /// publisher that does not hold the sending role are counted and dropped.
    fn drain(&mut self, ports: &Ports) {
        drain_with_origin(&ports.state, |s: StateSample, publisher| {
            if self.origins.state.check(publisher) != OriginCheck::Accepted {
                return;
            }
            let now = monotonic_now_ns();
            let ingest = self.rec.on_state(&s);
            if ingest.accepted && s.motion_start_ns != 0 && self.phase == Phase::Ready {
                self.phase = Phase::Running;
            }
            let fields = state_fields(&s, now, ingest.accepted);
            self.note(ingest, now);
            self.write(Stream::State, s.seq, now, s.sent_ns, &fields);
        });
        drain_with_origin(&ports.torque, |t: TorqueSample, publisher| {
            if self.origins.torque.check(publisher) != OriginCheck::Accepted {
                return;
            }
            let now = monotonic_now_ns();
            let ingest = self.rec.on_torque(&t);
            let fields = torque_fields(&t, now, self.rec.motion_start_ns, ingest.accepted);
            self.note(ingest, now);
            self.write(Stream::Torque, t.seq, now, t.sent_ns, &fields);
        });
        drain_with_origin(&ports.events, |e: PlantEvent, publisher| {
            if self.origins.events.check(e.source, publisher) != OriginCheck::Accepted {
                return;
            }
            let now = monotonic_now_ns();
            let ingest = self.rec.on_event(&e);
            if let (Some(kind), Some(source)) = (EventKind::from_code(e.kind), Role::from_code(e.source)) {
                tracing::info!("{} event: {} (value {})", source.name(), event_name(kind), e.value);
            }
            let fields = event_fields(&e, now, self.rec.motion_start_ns, ingest.accepted);
            self.note(ingest, now);
            self.write(Stream::Events, e.seq, now, e.t_ns, &fields);
        });
        drain_with_origin(&ports.stats, |st: TimingStats, publisher| {
            if self.origins.stats.check(st.role, publisher) != OriginCheck::Accepted {
                return;
            }
            let now = monotonic_now_ns();
            let ingest = self.rec.on_stats(&st);
            let fields = stats_fields(&st, now, self.rec.motion_start_ns, ingest.accepted);
            self.note(ingest, now);
            self.write(Stream::Stats, st.seq, now, st.sent_ns, &fields);
        });
        drain_with_origin(&ports.heartbeat, |h: Heartbeat, publisher| {
            if self.origins.heartbeat.check(h.role, publisher) != OriginCheck::Accepted {
                return;
            }
            let now = monotonic_now_ns();
            let ingest = self.rec.on_heartbeat(&h);
            let fields = heartbeat_fields(&h, now, ingest.accepted);
            self.note(ingest, now);
            self.write(Stream::Heartbeat, h.seq, now, h.sent_ns, &fields);
        });
    }

    /// Feeds what a sample meant to the run's lifecycle.
    fn note(&mut self, ingest: Ingest, now: TimeNs) {
        if ingest.from_plant {
            self.life.plant_heard(now);
        }
        if let Some(outcome) = ingest.ends_run {
            self.life.run_ended(now, outcome);
        }
        if let Some(role) = ingest.final_of {
            self.life.final_report(role);
        }
    }

    fn write(&mut self, stream: Stream, seq: u64, recv_ns: TimeNs, publish_ns: TimeNs, fields: &[(&'static str, Val)]) {
        if self.error.is_some() {
            return;
        }
        if let Some(r) = self.recorder.as_mut()
            && let Err(e) = r.write(stream, seq, recv_ns, publish_ns, fields)
        {
            self.error = Some(e.into());
        }
    }

    /// Shows the state at the end once more (the dashboard's last frame, or a last log line).
    fn final_frame(&mut self) {
        let now = monotonic_now_ns();
        let (rec, phase) = (&self.rec, Phase::Finished);
        let rig_name = &self.scenario.realtime.rig_name;
        let duration_s = ns_to_seconds(self.scenario.duration_ns);
        self.live.next_ns = 0;
        self.live.tick(
            now,
            || dashboard(rec, rig_name, duration_s, phase, now),
            || log_line(rec, phase, now),
        );
    }

    fn send_heartbeat(&mut self, ports: &Ports, phase: Phase, now: TimeNs) {
        let beat = Heartbeat {
            seq: self.heartbeat_seq,
            sent_ns: now,
            role: Role::Monitor as u32,
            pid: std::process::id(),
            phase: phase as u32,
            reserved: 0,
        };
        self.heartbeat_seq += 1;
        transport::publish(&ports.heartbeat_pub, beat);
    }
}

/// The next point of the grid `previous + k·period` after `now` (missed points are skipped).
fn advance_grid(previous: TimeNs, period: TimeNs, now: TimeNs) -> TimeNs {
    let next = previous.saturating_add(period);
    if next > now {
        next
    } else {
        let missed = (now - next) / period + 1;
        next.saturating_add(missed.saturating_mul(period))
    }
}

/// The terminal dashboard, or a log line per second when stdout is not a terminal.
struct LiveView {
    tty: bool,
    next_ns: TimeNs,
    lines_drawn: usize,
}

impl LiveView {
    fn new(tty: bool) -> Self {
        Self {
            tty,
            next_ns: 0,
            lines_drawn: 0,
        }
    }

    /// Redraws the dashboard (terminal) or logs a line (otherwise) when it is time.
    fn tick(&mut self, now: TimeNs, dashboard: impl FnOnce() -> Vec<String>, log_line: impl FnOnce() -> String) {
        if now < self.next_ns {
            return;
        }
        let period = if self.tty { DASHBOARD_PERIOD_NS } else { LOG_PERIOD_NS };
        self.next_ns = now + period;
        if !self.tty {
            tracing::info!("{}", log_line());
            return;
        }
        let lines = dashboard();
        let mut out = String::new();
        if self.lines_drawn > 0 {
            // Back to the first line of the previous drawing.
            let _ = write!(out, "\x1b[{}F", self.lines_drawn);
        }
        for l in &lines {
            let _ = writeln!(out, "{l}\x1b[K");
        }
        self.lines_drawn = lines.len();
        let mut stdout = std::io::stdout().lock();
        let _ = stdout.write_all(out.as_bytes());
        let _ = stdout.flush();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_skips_missed_points() {
        assert_eq!(advance_grid(100, 10, 105), 110);
        assert_eq!(advance_grid(100, 10, 110), 120);
        assert_eq!(advance_grid(100, 10, 137), 140);
    }
}
