//! The monitor process: records a real-time run, shows it live and reports on it.
//!
//! The monitor subscribes to all five services of the rig (`state`, `torque`, `stats`, `events`,
//! `heartbeat`), polls them every [`POLL_PERIOD_NS`] on an absolute grid and writes everything it
//! receives, as it arrives, into the run folder: one CSV per stream (`state.csv`, `torque.csv`,
//! `events.csv`, `stats.csv`) and `run.mcap` with one JSON channel per service. Both are flushed
//! at least every [`FLUSH_PERIOD_NS`] and closed properly on every exit path, so a crash loses at
//! most a second and the MCAP file is always finished.
//!
//! Everything received is checked before it is used: sequence gaps and reordering are counted
//! ([`SequenceTracker`]), samples with NaN or infinite values and undecodable codes are rejected
//! and counted; nothing received can make the monitor panic. The checked samples form a
//! [`Recording`]; when the run is over, [`summarize`] (a pure function) turns it into
//! `summary.json`, [`run_rows`] into the panels of `run.png`, and [`report_markdown`] into
//! `report.md`, which compares the run with the lockstep simulation of the same scenario.
//!
//! The run ends (see [`Lifecycle`]) when the plant says so — a state sample flagged
//! [`STATE_FINISHED`] or [`STATE_FELL`], or a `Finished`, `Fell` or `Stopped` event — and the final
//! timing reports of controller and plant have arrived (or [`FINAL_STATS_WAIT_NS`] passed); when
//! `stop` is set (Ctrl-C); or when the plant falls silent for [`PLANT_SILENCE_NS`].

use crate::config::Scenario;
use crate::report;
use crate::rig::health::{SequenceTracker, all_finite};
use crate::rig::transport::{self, Pub, RigNode, SUBSCRIBER_BUFFER, Sub};
use crate::sim::{self, CHATTER_HALF_WINDOW_NS, SimRow, SimSummary, chatter_index};
use anyhow::{Context, anyhow};
use serde::Serialize;
use std::fmt::Write as _;
use std::io::{IsTerminal, Write as _};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use twip_controller::exp_poly::ExpPoly;
use twip_monitor::{ChannelId, CsvWriter, JsonType, McapRecorder, json_schema_for};
use twip_runtime::clock::{monotonic_now_ns, sleep_until_ns};
use twip_shared_types::payload::{
    EventKind, HEARTBEAT_PERIOD_NS, Heartbeat, LatencySummary, Phase, PlantEvent, Role, STATE_FELL, STATE_FINISHED,
    STATE_ZERO_TORQUE, StateSample, TimingStats, TorqueSample,
};
use twip_shared_types::{TimeNs, ns_to_seconds, state as sx};

/// How often the monitor polls its subscribers, ns (an absolute grid).
pub const POLL_PERIOD_NS: u64 = 1_000_000;
/// The CSV files and the MCAP recording are flushed at least this often, ns.
pub const FLUSH_PERIOD_NS: u64 = 1_000_000_000;
/// Once the plant was heard, this long without a state sample or plant heartbeat means it is lost, ns.
pub const PLANT_SILENCE_NS: u64 = 2_000_000_000;
/// After the run's end, how long the monitor waits for the final timing reports, ns.
pub const FINAL_STATS_WAIT_NS: u64 = 2_000_000_000;
/// After `stop` is set, how long the monitor keeps recording to catch the peers' final reports, ns.
pub const STOP_GRACE_NS: u64 = 300_000_000;
/// Redraw period of the terminal dashboard, ns.
const DASHBOARD_PERIOD_NS: u64 = 200_000_000;
/// Period of the log line when stdout is not a terminal, ns.
const LOG_PERIOD_NS: u64 = 1_000_000_000;

/// How the monitor's run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MonitorOutcome {
    /// The plant finished the run (its duration is over, or the pendulum fell).
    Completed,
    /// The run was stopped early: `stop` was set here (Ctrl-C), or the plant reported `Stopped`.
    Interrupted,
    /// The plant fell silent (no state sample, no heartbeat) for [`PLANT_SILENCE_NS`].
    PlantLost,
}

impl MonitorOutcome {
    /// Lower-case name, as in `summary.json`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Completed => "completed",
            Self::Interrupted => "interrupted",
            Self::PlantLost => "plant_lost",
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The process shell
// ---------------------------------------------------------------------------------------------

/// Runs the monitor of `scenario` until the run ends, `stop` is set or the plant is lost; then
/// writes `summary.json`, `report.md` and `run.png` beside the recordings in `scenario.out_dir`.
///
/// Errors: the iceoryx2 node or ports cannot be created, the run folder or a recording cannot be
/// written, or the plant never appeared within `rig.connect_timeout_s`. The recordings are closed
/// (CSV flushed, MCAP finished) on every path.
pub fn run(scenario: &Scenario, stop: &AtomicBool) -> anyhow::Result<MonitorOutcome> {
    let rig = &scenario.realtime.rig_name;
    let node = RigNode::create(rig, Role::Monitor)?;
    let ports = Ports::open(node)?;
    let dir = &scenario.out_dir;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create the run folder {}", dir.display()))?;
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
    let mut written = closed?;
    if outcome == MonitorOutcome::PlantLost {
        ports.node.cleanup_dead_nodes();
    }
    tracing::info!(
        "monitor: run {} ({} state samples)",
        outcome.name(),
        session.rec.state_counts.received
    );
    written.extend(write_outputs(scenario, &session.rec, outcome)?);
    for path in &written {
        tracing::info!("wrote {}", path.display());
    }
    Ok(outcome)
}

/// The monitor's iceoryx2 ports.
struct Ports {
    state: Sub<StateSample>,
    torque: Sub<TorqueSample>,
    stats: Sub<TimingStats>,
    events: Sub<PlantEvent>,
    heartbeat: Sub<Heartbeat>,
    heartbeat_pub: Pub<Heartbeat>,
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
}

impl Session<'_> {
    /// The poll loop: drains, records, shows, and decides when the run is over.
    fn record(&mut self, ports: &Ports, stop: &AtomicBool) -> anyhow::Result<MonitorOutcome> {
        let t0 = monotonic_now_ns();
        let mut next_poll = t0;
        let mut next_heartbeat = t0;
        let mut next_flush = t0 + FLUSH_PERIOD_NS;
        loop {
            self.drain(ports);
            if let Some(e) = self.error.take() {
                return Err(e);
            }
            let now = monotonic_now_ns();
            if now >= next_heartbeat {
                self.send_heartbeat(ports, self.phase, now);
                next_heartbeat = advance_grid(next_heartbeat, HEARTBEAT_PERIOD_NS, now);
            }
            if now >= next_flush {
                if let Some(r) = self.recorder.as_mut() {
                    r.flush()?;
                }
                next_flush = advance_grid(next_flush, FLUSH_PERIOD_NS, now);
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

    /// Drains every subscriber once, recording each sample with its receive time.
    fn drain(&mut self, ports: &Ports) {
        transport::drain(&ports.state, |s| {
            let now = monotonic_now_ns();
            let ingest = self.rec.on_state(&s);
            if ingest.accepted && s.motion_start_ns != 0 && self.phase == Phase::Ready {
                self.phase = Phase::Running;
            }
            let fields = state_fields(&s, now, ingest.accepted);
            self.note(ingest, now);
            self.write(Stream::State, s.seq, now, s.sent_ns, &fields);
        });
        transport::drain(&ports.torque, |t| {
            let now = monotonic_now_ns();
            let ingest = self.rec.on_torque(&t);
            let fields = torque_fields(&t, now, self.rec.motion_start_ns, ingest.accepted);
            self.note(ingest, now);
            self.write(Stream::Torque, t.seq, now, t.sent_ns, &fields);
        });
        transport::drain(&ports.events, |e| {
            let now = monotonic_now_ns();
            let ingest = self.rec.on_event(&e);
            if let Some(kind) = EventKind::from_code(e.kind) {
                tracing::info!("plant event: {} (value {})", event_name(kind), e.value);
            }
            let fields = event_fields(&e, now, self.rec.motion_start_ns, ingest.accepted);
            self.note(ingest, now);
            self.write(Stream::Events, e.seq, now, e.t_ns, &fields);
        });
        transport::drain(&ports.stats, |st| {
            let now = monotonic_now_ns();
            let ingest = self.rec.on_stats(&st);
            let fields = stats_fields(&st, now, self.rec.motion_start_ns, ingest.accepted);
            self.note(ingest, now);
            self.write(Stream::Stats, st.seq, now, st.sent_ns, &fields);
        });
        transport::drain(&ports.heartbeat, |h| {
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
            self.error = Some(e);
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

/// Writes `summary.json`, `report.md` and `run.png` for a finished recording; returns their paths.
/// Every file is attempted; the first failure is returned after the others were written.
fn write_outputs(scenario: &Scenario, rec: &Recording, outcome: MonitorOutcome) -> anyhow::Result<Vec<PathBuf>> {
    let dir = &scenario.out_dir;
    let params = SummaryParams::from_scenario(scenario);
    let summary = summarize(rec, &params, outcome);
    let mut written = Vec::new();
    let mut first_error: Option<anyhow::Error> = None;
    let mut keep = |r: anyhow::Result<PathBuf>| match r {
        Ok(p) => written.push(p),
        Err(e) => {
            tracing::error!("{e:#}");
            first_error.get_or_insert(e);
        }
    };

    keep((|| {
        let path = dir.join("summary.json");
        std::fs::write(&path, serde_json::to_string_pretty(&summary)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
        Ok(path)
    })());

    keep((|| {
        let lockstep = match sim::run(scenario) {
            Ok(run) => Ok(run.summary),
            Err(e) => Err(e.to_string()),
        };
        let path = dir.join("report.md");
        std::fs::write(&path, report_markdown(scenario, &summary, rec, &lockstep))
            .with_context(|| format!("cannot write {}", path.display()))?;
        Ok(path)
    })());

    keep((|| {
        let path = dir.join("run.png");
        let rows = run_rows(rec, &params);
        twip_monitor::render_png(&path, &report::run_panels(&rows), 2, report::PANEL_PX)
            .with_context(|| format!("cannot render {}", path.display()))?;
        Ok(path)
    })());

    match first_error {
        Some(e) => Err(e),
        None => Ok(written),
    }
}

// ---------------------------------------------------------------------------------------------
// When the run is over
// ---------------------------------------------------------------------------------------------

/// What [`Lifecycle::check`] decided.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Keep recording.
    Continue,
    /// The run is over.
    Done(MonitorOutcome),
    /// Nothing came from the plant within the connect timeout.
    PlantNeverAppeared,
}

/// Decides when the monitor's run is over, from what was heard when (times passed in, so it is
/// testable without a clock).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Lifecycle {
    connect_deadline_ns: TimeNs,
    plant_heard_ns: Option<TimeNs>,
    /// When the end was first triggered, how it ends, and until when finals are waited for.
    end: Option<(TimeNs, MonitorOutcome, TimeNs)>,
    stop_seen: bool,
    controller_final: bool,
    plant_final: bool,
}

impl Lifecycle {
    /// A monitor started at `started_ns` that waits `connect_timeout_ns` for the plant.
    pub fn new(started_ns: TimeNs, connect_timeout_ns: TimeNs) -> Self {
        Self {
            connect_deadline_ns: started_ns.saturating_add(connect_timeout_ns),
            plant_heard_ns: None,
            end: None,
            stop_seen: false,
            controller_final: false,
            plant_final: false,
        }
    }

    /// Something came from the plant at `now`.
    pub fn plant_heard(&mut self, now: TimeNs) {
        self.plant_heard_ns = Some(self.plant_heard_ns.map_or(now, |t| t.max(now)));
    }

    /// The plant said the run is over (first call wins): `Completed` for the end of the
    /// duration or a fall, `Interrupted` for a `Stopped` event.
    pub fn run_ended(&mut self, now: TimeNs, outcome: MonitorOutcome) {
        if self.end.is_none() {
            self.end = Some((now, outcome, now.saturating_add(FINAL_STATS_WAIT_NS)));
        }
    }

    /// The final timing report of `role` arrived.
    pub fn final_report(&mut self, role: Role) {
        match role {
            Role::Controller => self.controller_final = true,
            Role::Plant => self.plant_final = true,
            Role::Monitor | Role::Launcher => {}
        }
    }

    /// The decision at `now`, with `stop` the state of the stop request.
    pub fn check(&mut self, now: TimeNs, stop: bool) -> Verdict {
        if stop && !self.stop_seen {
            self.stop_seen = true;
            let grace = now.saturating_add(STOP_GRACE_NS);
            self.end = Some(match self.end {
                // Already over: keep its outcome, wait less for the finals.
                Some((at, outcome, until)) => (at, outcome, until.min(grace)),
                None => (now, MonitorOutcome::Interrupted, grace),
            });
        }
        if let Some((_, outcome, until)) = self.end {
            if (self.controller_final && self.plant_final) || now >= until {
                return Verdict::Done(outcome);
            }
            return Verdict::Continue;
        }
        match self.plant_heard_ns {
            None if now > self.connect_deadline_ns => Verdict::PlantNeverAppeared,
            Some(heard) if now.saturating_sub(heard) > PLANT_SILENCE_NS => Verdict::Done(MonitorOutcome::PlantLost),
            _ => Verdict::Continue,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The checked recording (pure)
// ---------------------------------------------------------------------------------------------

/// Counters of one received stream.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct StreamCounts {
    /// Samples received.
    pub received: u64,
    /// Rejected: non-finite values or undecodable codes.
    pub rejected: u64,
    /// Sequence numbers skipped.
    pub sequence_gaps: u64,
    /// Samples not newer than one already seen (not used in the analysis).
    pub reordered: u64,
}

/// The timing reports of one role.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RoleStats {
    /// The newest report received (final or not).
    pub latest: Option<TimingStats>,
    /// The final report (`is_final` set), if it arrived.
    pub final_report: Option<TimingStats>,
}

impl RoleStats {
    /// The final report, or the newest one when the final did not arrive.
    pub fn best(&self) -> Option<TimingStats> {
        self.final_report.or(self.latest)
    }
}

/// What one received sample meant.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Ingest {
    /// Kept for the analysis: finite, decodable and newer than every earlier one of its stream.
    pub accepted: bool,
    /// The sample ends the run, and how.
    pub ends_run: Option<MonitorOutcome>,
    /// It came from the plant (feeds the plant watchdog).
    pub from_plant: bool,
    /// It is the final timing report of this role.
    pub final_of: Option<Role>,
}

/// Everything the monitor received, checked: the input of [`summarize`] and [`run_rows`].
#[derive(Clone, Debug, Default)]
pub struct Recording {
    /// Accepted state samples, in sequence order.
    pub states: Vec<StateSample>,
    /// Accepted torque commands, in sequence order.
    pub torques: Vec<TorqueSample>,
    /// Accepted plant events, in sequence order.
    pub events: Vec<PlantEvent>,
    /// The motion's t = 0 (from the first state sample that has it, or the MotionStarted event).
    pub motion_start_ns: Option<TimeNs>,
    /// The controller's timing reports.
    pub controller_stats: RoleStats,
    /// The plant's timing reports.
    pub plant_stats: RoleStats,
    /// `state` stream counters.
    pub state_counts: StreamCounts,
    /// `torque` stream counters.
    pub torque_counts: StreamCounts,
    /// `stats` stream counters (sequence checked per sender).
    pub stats_counts: StreamCounts,
    /// `events` stream counters.
    pub event_counts: StreamCounts,
    /// `heartbeat` stream counters (no sequence check: several senders).
    pub heartbeat_counts: StreamCounts,
    state_seq: SequenceTracker,
    torque_seq: SequenceTracker,
    event_seq: SequenceTracker,
    controller_stats_seq: SequenceTracker,
    plant_stats_seq: SequenceTracker,
}

/// Feeds `seq` to `tracker`; mirrors its counters into `counts`; true when in order.
fn track(tracker: &mut SequenceTracker, counts: &mut StreamCounts, seq: u64) -> bool {
    let in_order = tracker.accept(seq);
    counts.sequence_gaps = tracker.gaps;
    counts.reordered = tracker.reordered;
    in_order
}

fn latency_finite(l: &LatencySummary) -> bool {
    l.mean_ns.is_finite() && l.stddev_ns.is_finite()
}

impl Recording {
    /// A state sample arrived.
    pub fn on_state(&mut self, s: &StateSample) -> Ingest {
        self.state_counts.received += 1;
        let in_order = track(&mut self.state_seq, &mut self.state_counts, s.seq);
        let finite = all_finite(&s.state) && s.applied_torque_nm.is_finite();
        if !finite {
            self.state_counts.rejected += 1;
        }
        let accepted = in_order && finite;
        let mut out = Ingest {
            accepted,
            from_plant: true,
            ..Ingest::default()
        };
        if accepted {
            if s.motion_start_ns != 0 && self.motion_start_ns.is_none() {
                self.motion_start_ns = Some(s.motion_start_ns);
            }
            if s.flags & (STATE_FELL | STATE_FINISHED) != 0 {
                out.ends_run = Some(MonitorOutcome::Completed);
            }
            self.states.push(*s);
        }
        out
    }

    /// A torque command arrived.
    pub fn on_torque(&mut self, t: &TorqueSample) -> Ingest {
        self.torque_counts.received += 1;
        let in_order = track(&mut self.torque_seq, &mut self.torque_counts, t.seq);
        let finite = all_finite(&[t.torque_nm, t.u0_nm, t.u1_nm, t.s]);
        if !finite {
            self.torque_counts.rejected += 1;
        }
        let accepted = in_order && finite;
        if accepted {
            self.torques.push(*t);
        }
        Ingest {
            accepted,
            ..Ingest::default()
        }
    }

    /// A plant event arrived. Its value may be non-finite (a rejected torque) and is kept.
    pub fn on_event(&mut self, e: &PlantEvent) -> Ingest {
        self.event_counts.received += 1;
        let in_order = track(&mut self.event_seq, &mut self.event_counts, e.seq);
        let Some(kind) = EventKind::from_code(e.kind) else {
            self.event_counts.rejected += 1;
            return Ingest {
                from_plant: true,
                ..Ingest::default()
            };
        };
        let mut out = Ingest {
            accepted: in_order,
            from_plant: true,
            ..Ingest::default()
        };
        if in_order {
            self.events.push(*e);
            match kind {
                EventKind::MotionStarted if self.motion_start_ns.is_none() && e.t_ns != 0 => {
                    self.motion_start_ns = Some(e.t_ns);
                }
                EventKind::Fell | EventKind::Finished => out.ends_run = Some(MonitorOutcome::Completed),
                EventKind::Stopped => out.ends_run = Some(MonitorOutcome::Interrupted),
                _ => {}
            }
        }
        out
    }

    /// A timing report arrived.
    pub fn on_stats(&mut self, st: &TimingStats) -> Ingest {
        self.stats_counts.received += 1;
        let role = Role::from_code(st.role);
        let finite = [
            &st.wake_lateness,
            &st.period,
            &st.compute,
            &st.sample_age,
            &st.sensor_to_actuation,
            &st.achieved_delay,
        ]
        .into_iter()
        .all(latency_finite);
        let (tracker, slot) = match role {
            Some(Role::Controller) if finite => (&mut self.controller_stats_seq, &mut self.controller_stats),
            Some(Role::Plant) if finite => (&mut self.plant_stats_seq, &mut self.plant_stats),
            _ => {
                self.stats_counts.rejected += 1;
                return Ingest::default();
            }
        };
        // Per-sender sequence numbers: mirror the sum of both trackers.
        let in_order = tracker.accept(st.seq);
        self.stats_counts.sequence_gaps = self.controller_stats_seq.gaps + self.plant_stats_seq.gaps;
        self.stats_counts.reordered = self.controller_stats_seq.reordered + self.plant_stats_seq.reordered;
        let is_final = st.is_final != 0;
        if in_order {
            slot.latest = Some(*st);
        }
        if is_final && slot.final_report.is_none() {
            slot.final_report = Some(*st);
        }
        Ingest {
            accepted: in_order,
            ends_run: None,
            from_plant: role == Some(Role::Plant),
            final_of: if is_final { role } else { None },
        }
    }

    /// A heartbeat arrived (the monitor's own ones too).
    pub fn on_heartbeat(&mut self, h: &Heartbeat) -> Ingest {
        self.heartbeat_counts.received += 1;
        match (Role::from_code(h.role), Phase::from_code(h.phase)) {
            (Some(role), Some(_)) => Ingest {
                accepted: true,
                from_plant: role == Role::Plant,
                ..Ingest::default()
            },
            _ => {
                self.heartbeat_counts.rejected += 1;
                Ingest::default()
            }
        }
    }

    /// All streams' counters summed.
    pub fn totals(&self) -> StreamCounts {
        let all = [
            self.state_counts,
            self.torque_counts,
            self.stats_counts,
            self.event_counts,
            self.heartbeat_counts,
        ];
        all.iter().fold(StreamCounts::default(), |a, c| StreamCounts {
            received: a.received + c.received,
            rejected: a.rejected + c.rejected,
            sequence_gaps: a.sequence_gaps + c.sequence_gaps,
            reordered: a.reordered + c.reordered,
        })
    }
}

// ---------------------------------------------------------------------------------------------
// Summary (pure)
// ---------------------------------------------------------------------------------------------

/// What [`summarize`] needs from the scenario.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SummaryParams {
    /// Diagonal of Q (eq. 21).
    pub q_diag: [f64; 4],
    /// R (eq. 21).
    pub r: f64,
    /// The target X̄(t), t in seconds since the motion start.
    pub target: ExpPoly,
    /// A command with |u| at or beyond this counts as saturated, N·m.
    pub torque_limit_nm: f64,
    /// The plant's state sample period, ns (sets the chattering window in samples).
    pub sensor_period_ns: TimeNs,
    /// The injected input delay τ, ns.
    pub input_delay_ns: TimeNs,
}

impl SummaryParams {
    /// The parameters of `scenario`.
    pub fn from_scenario(scenario: &Scenario) -> Self {
        Self {
            q_diag: scenario.design.q_diag,
            r: scenario.design.r,
            target: scenario.design.target.state(),
            torque_limit_nm: scenario.law.torque_limit_nm,
            sensor_period_ns: scenario.realtime.sensor_period_ns,
            input_delay_ns: scenario.plant.input_delay_ns,
        }
    }
}

/// One process's final timing report, as `summary.json` gives it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TimingReport {
    /// Who sent it.
    pub role: Role,
    /// False when the final report did not arrive and this is the newest one.
    pub is_final: bool,
    /// Report sequence number.
    pub seq: u64,
    /// When it was sent, CLOCK_MONOTONIC ns.
    pub sent_ns: u64,
    /// Loop cycles run.
    pub cycles: u64,
    /// Cycles beyond the lateness budget.
    pub deadline_misses: u64,
    /// Periods skipped.
    pub skipped_cycles: u64,
    /// Received samples rejected.
    pub rejected_samples: u64,
    /// Sequence gaps seen.
    pub sequence_gaps: u64,
    /// Reordered samples seen.
    pub reordered_samples: u64,
    /// Cycles without a fresh sample.
    pub stale_cycles: u64,
    /// Wake-up lateness.
    pub wake_lateness: LatencySummary,
    /// Period between wake-ups.
    pub period: LatencySummary,
    /// Work per cycle.
    pub compute: LatencySummary,
    /// Controller: age of the state sample used.
    pub sample_age: LatencySummary,
    /// Plant: sampling to actuation.
    pub sensor_to_actuation: LatencySummary,
    /// Plant: command stamp to actuation.
    pub achieved_delay: LatencySummary,
}

impl TimingReport {
    fn of(role: Role, st: &TimingStats) -> Self {
        Self {
            role,
            is_final: st.is_final != 0,
            seq: st.seq,
            sent_ns: st.sent_ns,
            cycles: st.cycles,
            deadline_misses: st.deadline_misses,
            skipped_cycles: st.skipped_cycles,
            rejected_samples: st.rejected_samples,
            sequence_gaps: st.sequence_gaps,
            reordered_samples: st.reordered_samples,
            stale_cycles: st.stale_cycles,
            wake_lateness: st.wake_lateness,
            period: st.period,
            compute: st.compute,
            sample_age: st.sample_age,
            sensor_to_actuation: st.sensor_to_actuation,
            achieved_delay: st.achieved_delay,
        }
    }
}

/// `"timing"` of `summary.json`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TimingPair {
    /// The controller's final report (null when none arrived).
    pub controller: Option<TimingReport>,
    /// The plant's final report (null when none arrived).
    pub plant: Option<TimingReport>,
}

/// One plant event in `summary.json`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct EventRecord {
    /// What happened (snake_case name).
    pub kind: EventKind,
    /// When, s since the motion start (null when the motion never started).
    pub t_s: Option<f64>,
    /// When, CLOCK_MONOTONIC ns.
    pub t_ns: u64,
    /// The event's value (null when non-finite).
    pub value: Option<f64>,
}

/// `"samples"` of `summary.json`: what the monitor received.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct SampleCounts {
    /// State samples received.
    pub state: u64,
    /// Torque commands received.
    pub torque: u64,
    /// Timing reports received.
    pub stats: u64,
    /// Plant events received.
    pub events: u64,
    /// Heartbeats received (the monitor's own included).
    pub heartbeat: u64,
    /// Rejected over all streams (non-finite values, undecodable codes).
    pub rejected: u64,
    /// Sequence gaps over the state, torque, events and stats streams.
    pub sequence_gaps: u64,
    /// Reordered samples over those streams.
    pub reordered: u64,
}

/// The plant's sensor-to-actuation latency beyond the injected delay τ, ns.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct BeyondTau {
    /// τ, ns.
    pub tau_ns: u64,
    /// Median minus τ (saturating at 0).
    pub p50_ns: u64,
    /// 99th percentile minus τ.
    pub p99_ns: u64,
    /// Largest minus τ.
    pub max_ns: u64,
}

/// `summary.json` of a real-time run: the lockstep summary's keys, then the rig's own.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RigSummary {
    /// The keys of `sim`'s summary, computed from the recorded samples.
    #[serde(flatten)]
    pub motion: SimSummary,
    /// The motion's t = 0, CLOCK_MONOTONIC ns (null when it never started).
    pub motion_start_ns: Option<TimeNs>,
    /// Final timing reports of controller and plant.
    pub timing: TimingPair,
    /// The plant's events.
    pub events: Vec<EventRecord>,
    /// How the monitor's run ended.
    pub outcome: MonitorOutcome,
    /// What the monitor received.
    pub samples: SampleCounts,
    /// True when the run was stopped early.
    pub interrupted: bool,
    /// The plant's sensor-to-actuation p50/p99/max minus τ (null without a plant report).
    pub sensor_to_actuation_beyond_tau_ns: Option<BeyondTau>,
}

/// The part of a recording the motion analysis uses.
struct Motion<'a> {
    start_ns: TimeNs,
    /// Accepted states from the start to the first one flagged fell/finished (inclusive).
    states: &'a [StateSample],
    /// J so far at each of `states`.
    cost: Vec<f64>,
    /// Accepted torques issued from the start up to the end sample's instant.
    torques: Vec<&'a TorqueSample>,
}

/// Seconds from `start_ns` to `t_ns` (negative before it).
fn since_s(t_ns: TimeNs, start_ns: TimeNs) -> f64 {
    (i128::from(t_ns) - i128::from(start_ns)) as f64 / 1e9
}

fn motion<'a>(rec: &'a Recording, p: &SummaryParams) -> Option<Motion<'a>> {
    let start_ns = rec.motion_start_ns?;
    let first = rec
        .states
        .iter()
        .position(|s| s.sampled_ns >= start_ns)
        .unwrap_or(rec.states.len());
    let rest = &rec.states[first..];
    let (states, end_ns) = match rest.iter().position(|s| s.flags & (STATE_FELL | STATE_FINISHED) != 0) {
        Some(i) => (&rest[..=i], Some(rest[i].sampled_ns)),
        None => (rest, None),
    };
    let mut cost = Vec::with_capacity(states.len());
    let mut acc = 0.0;
    let mut previous: Option<(f64, f64)> = None;
    for s in states {
        let t = since_s(s.sampled_ns, start_ns);
        let xbar = p.target.eval(t);
        let w = (0..4)
            .map(|i| p.q_diag[i] * (s.state[i] - xbar[i]).powi(2))
            .sum::<f64>()
            + p.r * s.applied_torque_nm.powi(2);
        if let Some((t0, w0)) = previous {
            // J = ½∫(YᵀQY + R u²)dt, trapezoid between consecutive samples.
            acc += 0.5 * (t - t0) * 0.5 * (w0 + w);
        }
        cost.push(acc);
        previous = Some((t, w));
    }
    let torques = rec
        .torques
        .iter()
        .filter(|t| t.issued_ns >= start_ns && end_ns.is_none_or(|e| t.issued_ns <= e))
        .collect();
    Some(Motion {
        start_ns,
        states,
        cost,
        torques,
    })
}

/// The summary of a recording: the motion (`sim`'s keys) from the accepted samples, the timing
/// reports, the events and the counters.
///
/// The motion runs from `motion_start_ns` to the first state flagged fell or finished (inclusive):
/// J is eq. (21) by the trapezoid rule on those state samples with u the plant's applied torque;
/// `steps` counts the torque commands issued in that span, `saturated_steps` those with
/// |u| ≥ the torque limit; `rejected_measurements` is the controller's count of rejected state
/// samples (the monitor's own count when no controller report arrived).
pub fn summarize(rec: &Recording, p: &SummaryParams, outcome: MonitorOutcome) -> RigSummary {
    let m = motion(rec, p);
    let states: &[StateSample] = m.as_ref().map_or(&[], |m| m.states);
    let start_ns = m.as_ref().map_or(0, |m| m.start_ns);
    let t_of = |s: &StateSample| since_s(s.sampled_ns, start_ns);

    let phi_max_rad = states.iter().map(|s| s.state[sx::PHI].abs()).fold(0.0, f64::max);
    let (t_x_peak_s, x_peak_m) = states
        .iter()
        .map(|s| (t_of(s), s.state[sx::X]))
        .fold(None, |best: Option<(f64, f64)>, p| match best {
            Some(b) if b.1 >= p.1 => Some(b),
            _ => Some(p),
        })
        .unwrap_or((0.0, 0.0));
    let last = states.last();
    let fell_event = rec
        .events
        .iter()
        .find(|e| EventKind::from_code(e.kind) == Some(EventKind::Fell));
    let fell_state = states.iter().find(|s| s.flags & STATE_FELL != 0);
    let fell_at_s = match (fell_event, fell_state, rec.motion_start_ns) {
        (Some(e), _, Some(start)) => Some(since_s(e.t_ns, start)),
        (_, Some(s), _) => Some(t_of(s)),
        _ => None,
    };
    let torques: &[&TorqueSample] = m.as_ref().map_or(&[], |m| &m.torques);
    let half_window = (CHATTER_HALF_WINDOW_NS / p.sensor_period_ns.max(1)).max(1) as usize;
    let series = |i: usize| states.iter().map(|s| s.state[i]).collect::<Vec<_>>();
    let controller = rec.controller_stats.best();
    let plant = rec.plant_stats.best();
    let motion = SimSummary {
        phi_max_rad,
        x_peak_m,
        t_x_peak_s,
        x_final_m: last.map_or(0.0, |s| s.state[sx::X]),
        cost_j: m.as_ref().and_then(|m| m.cost.last().copied()).unwrap_or(0.0),
        fell: fell_event.is_some() || fell_state.is_some(),
        fell_at_s,
        duration_s: last.map_or(0.0, t_of),
        steps: torques.len() as u64,
        plant_steps: plant.map_or(0, |st| st.cycles),
        saturated_steps: torques
            .iter()
            .filter(|t| t.torque_nm.abs() >= p.torque_limit_nm)
            .count() as u64,
        u_max_abs_nm: torques.iter().map(|t| t.torque_nm.abs()).fold(0.0, f64::max),
        chatter_phi_dot_rad_s: chatter_index(&series(sx::PHI_DOT), half_window),
        chatter_x_dot_m_s: chatter_index(&series(sx::X_DOT), half_window),
        rejected_measurements: controller.map_or(rec.state_counts.rejected, |st| st.rejected_samples),
    };
    let events = rec
        .events
        .iter()
        .filter_map(|e| {
            EventKind::from_code(e.kind).map(|kind| EventRecord {
                kind,
                t_s: rec.motion_start_ns.map(|s| since_s(e.t_ns, s)),
                t_ns: e.t_ns,
                value: e.value.is_finite().then_some(e.value),
            })
        })
        .collect();
    let totals = rec.totals();
    let beyond = plant.map(|st| {
        let l = st.sensor_to_actuation;
        let tau = p.input_delay_ns;
        BeyondTau {
            tau_ns: tau,
            p50_ns: l.p50_ns.saturating_sub(tau),
            p99_ns: l.p99_ns.saturating_sub(tau),
            max_ns: l.max_ns.saturating_sub(tau),
        }
    });
    RigSummary {
        motion,
        motion_start_ns: rec.motion_start_ns,
        timing: TimingPair {
            controller: controller.map(|st| TimingReport::of(Role::Controller, &st)),
            plant: plant.map(|st| TimingReport::of(Role::Plant, &st)),
        },
        events,
        outcome,
        samples: SampleCounts {
            state: rec.state_counts.received,
            torque: rec.torque_counts.received,
            stats: rec.stats_counts.received,
            events: rec.event_counts.received,
            heartbeat: rec.heartbeat_counts.received,
            rejected: totals.rejected,
            sequence_gaps: totals.sequence_gaps,
            reordered: totals.reordered,
        },
        interrupted: outcome == MonitorOutcome::Interrupted,
        sensor_to_actuation_beyond_tau_ns: beyond,
    }
}

/// The rows of `run.png`: one per torque command of the motion, at its issue time, with the state
/// it was computed from (looked up by `state_seq`; NaN when that sample was not received), the
/// target x̄, u0, u1, u, s and J so far (at the newest state sample not after the command).
pub fn run_rows(rec: &Recording, p: &SummaryParams) -> Vec<SimRow> {
    let Some(m) = motion(rec, p) else {
        return Vec::new();
    };
    m.torques
        .iter()
        .map(|t| {
            let t_s = since_s(t.issued_ns, m.start_ns);
            let state = rec
                .states
                .binary_search_by_key(&t.state_seq, |s| s.seq)
                .map_or([f64::NAN; 4], |i| rec.states[i].state);
            let upto = m.states.partition_point(|s| s.sampled_ns <= t.issued_ns);
            SimRow {
                t_s,
                state,
                x_target_m: p.target.eval(t_s)[sx::X],
                u0: t.u0_nm,
                u1: t.u1_nm,
                u: t.torque_nm,
                s: t.s,
                cost_j: if upto == 0 { 0.0 } else { m.cost[upto - 1] },
            }
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Recording files: CSV and MCAP from one field list per stream
// ---------------------------------------------------------------------------------------------

/// One field value of a recorded sample.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Val {
    /// An integer (ns, counters, codes): a JSON integer, a CSV number.
    U(u64),
    /// A real number: a JSON number (null when non-finite), a CSV number.
    F(f64),
    /// A name: in the MCAP message only (CSV files hold numbers).
    S(&'static str),
}

impl Val {
    fn json_type(self) -> JsonType {
        match self {
            Val::U(_) => JsonType::Integer,
            Val::F(_) => JsonType::Number,
            Val::S(_) => JsonType::String,
        }
    }

    fn csv(self) -> Option<f64> {
        match self {
            Val::U(u) => Some(u as f64),
            Val::F(f) => Some(f),
            Val::S(_) => None,
        }
    }
}

type Fields<const N: usize> = [(&'static str, Val); N];

fn t_since(t_ns: TimeNs, start: Option<TimeNs>) -> Val {
    Val::F(start.map_or(f64::NAN, |s| since_s(t_ns, s)))
}

fn state_fields(s: &StateSample, recv_ns: TimeNs, accepted: bool) -> Fields<16> {
    let start = (s.motion_start_ns != 0).then_some(s.motion_start_ns);
    [
        ("recv_ns", Val::U(recv_ns)),
        ("t_s", t_since(s.sampled_ns, start)),
        ("seq", Val::U(s.seq)),
        ("sampled_ns", Val::U(s.sampled_ns)),
        ("sent_ns", Val::U(s.sent_ns)),
        ("motion_start_ns", Val::U(s.motion_start_ns)),
        ("phi_rad", Val::F(s.state[sx::PHI])),
        ("phi_dot_rad_s", Val::F(s.state[sx::PHI_DOT])),
        ("x_m", Val::F(s.state[sx::X])),
        ("x_dot_m_s", Val::F(s.state[sx::X_DOT])),
        ("applied_torque_nm", Val::F(s.applied_torque_nm)),
        ("flags", Val::U(u64::from(s.flags))),
        ("fell", Val::U(u64::from(s.flags & STATE_FELL != 0))),
        ("zero_torque", Val::U(u64::from(s.flags & STATE_ZERO_TORQUE != 0))),
        ("recv_age_ns", Val::U(recv_ns.saturating_sub(s.sampled_ns))),
        ("accepted", Val::U(u64::from(accepted))),
    ]
}

fn torque_fields(t: &TorqueSample, recv_ns: TimeNs, start: Option<TimeNs>, accepted: bool) -> Fields<16> {
    [
        ("recv_ns", Val::U(recv_ns)),
        ("t_s", t_since(t.issued_ns, start)),
        ("seq", Val::U(t.seq)),
        ("issued_ns", Val::U(t.issued_ns)),
        ("acts_at_ns", Val::U(t.acts_at_ns)),
        ("sent_ns", Val::U(t.sent_ns)),
        ("state_seq", Val::U(t.state_seq)),
        ("state_sampled_ns", Val::U(t.state_sampled_ns)),
        ("torque_nm", Val::F(t.torque_nm)),
        ("u0_nm", Val::F(t.u0_nm)),
        ("u1_nm", Val::F(t.u1_nm)),
        ("s", Val::F(t.s)),
        ("status", Val::U(u64::from(t.status))),
        (
            "state_age_at_issue_ns",
            Val::U(t.issued_ns.saturating_sub(t.state_sampled_ns)),
        ),
        ("recv_age_ns", Val::U(recv_ns.saturating_sub(t.state_sampled_ns))),
        ("accepted", Val::U(u64::from(accepted))),
    ]
}

fn event_fields(e: &PlantEvent, recv_ns: TimeNs, start: Option<TimeNs>, accepted: bool) -> Fields<8> {
    [
        ("recv_ns", Val::U(recv_ns)),
        ("t_s", t_since(e.t_ns, start)),
        ("seq", Val::U(e.seq)),
        ("t_ns", Val::U(e.t_ns)),
        ("kind", Val::U(u64::from(e.kind))),
        (
            "kind_name",
            Val::S(EventKind::from_code(e.kind).map_or("unknown", event_name)),
        ),
        ("value", Val::F(e.value)),
        ("accepted", Val::U(u64::from(accepted))),
    ]
}

fn heartbeat_fields(h: &Heartbeat, recv_ns: TimeNs, accepted: bool) -> Fields<10> {
    [
        ("recv_ns", Val::U(recv_ns)),
        ("seq", Val::U(h.seq)),
        ("sent_ns", Val::U(h.sent_ns)),
        ("role", Val::U(u64::from(h.role))),
        (
            "role_name",
            Val::S(Role::from_code(h.role).map_or("unknown", Role::name)),
        ),
        ("pid", Val::U(u64::from(h.pid))),
        ("phase", Val::U(u64::from(h.phase))),
        (
            "phase_name",
            Val::S(Phase::from_code(h.phase).map_or("unknown", phase_name)),
        ),
        ("recv_age_ns", Val::U(recv_ns.saturating_sub(h.sent_ns))),
        ("accepted", Val::U(u64::from(accepted))),
    ]
}

macro_rules! latency_names {
    ($p:literal) => {
        [
            concat!($p, "_count"),
            concat!($p, "_min_ns"),
            concat!($p, "_p50_ns"),
            concat!($p, "_p90_ns"),
            concat!($p, "_p99_ns"),
            concat!($p, "_p999_ns"),
            concat!($p, "_max_ns"),
            concat!($p, "_mean_ns"),
            concat!($p, "_stddev_ns"),
        ]
    };
}

/// Column names of the six latency summaries in `stats.csv`, in [`LATENCY_LABELS`] order.
const LATENCY_COLUMNS: [[&str; 9]; 6] = [
    latency_names!("wake_lateness"),
    latency_names!("period"),
    latency_names!("compute"),
    latency_names!("sample_age"),
    latency_names!("sensor_to_actuation"),
    latency_names!("achieved_delay"),
];

/// The six latency summaries of a report, in [`LATENCY_COLUMNS`] order.
fn latencies(st: &TimingStats) -> [&LatencySummary; 6] {
    [
        &st.wake_lateness,
        &st.period,
        &st.compute,
        &st.sample_age,
        &st.sensor_to_actuation,
        &st.achieved_delay,
    ]
}

/// Human names of the six latency summaries.
const LATENCY_LABELS: [&str; 6] = [
    "wake-up lateness",
    "period",
    "compute",
    "sample age",
    "sensor-to-actuation",
    "achieved delay",
];

fn stats_fields(st: &TimingStats, recv_ns: TimeNs, start: Option<TimeNs>, accepted: bool) -> Vec<(&'static str, Val)> {
    let mut f = vec![
        ("recv_ns", Val::U(recv_ns)),
        ("t_s", t_since(st.sent_ns, start)),
        ("seq", Val::U(st.seq)),
        ("sent_ns", Val::U(st.sent_ns)),
        ("role", Val::U(u64::from(st.role))),
        (
            "role_name",
            Val::S(Role::from_code(st.role).map_or("unknown", Role::name)),
        ),
        ("is_final", Val::U(u64::from(st.is_final))),
        ("cycles", Val::U(st.cycles)),
        ("deadline_misses", Val::U(st.deadline_misses)),
        ("skipped_cycles", Val::U(st.skipped_cycles)),
        ("rejected_samples", Val::U(st.rejected_samples)),
        ("sequence_gaps", Val::U(st.sequence_gaps)),
        ("reordered_samples", Val::U(st.reordered_samples)),
        ("stale_cycles", Val::U(st.stale_cycles)),
        ("accepted", Val::U(u64::from(accepted))),
    ];
    for (names, l) in LATENCY_COLUMNS.iter().zip(latencies(st)) {
        let values = [
            Val::U(l.count),
            Val::U(l.min_ns),
            Val::U(l.p50_ns),
            Val::U(l.p90_ns),
            Val::U(l.p99_ns),
            Val::U(l.p999_ns),
            Val::U(l.max_ns),
            Val::F(l.mean_ns),
            Val::F(l.stddev_ns),
        ];
        f.extend(names.iter().copied().zip(values));
    }
    f
}

/// Writes `fields` as one flat JSON object into `buf` (cleared first).
fn json_object(buf: &mut Vec<u8>, fields: &[(&'static str, Val)]) {
    buf.clear();
    buf.push(b'{');
    for (i, (name, v)) in fields.iter().enumerate() {
        if i > 0 {
            buf.push(b',');
        }
        // Field names are plain identifiers (a test checks it): no escaping needed.
        buf.push(b'"');
        buf.extend_from_slice(name.as_bytes());
        buf.extend_from_slice(b"\":");
        // Writing into a Vec cannot fail.
        let _ = match *v {
            Val::U(u) => write!(buf, "{u}"),
            Val::F(f) if f.is_finite() => serde_json::to_writer(&mut *buf, &f).map_err(std::io::Error::other),
            Val::F(_) => buf.write_all(b"null"),
            Val::S(s) => serde_json::to_writer(&mut *buf, s).map_err(std::io::Error::other),
        };
    }
    buf.push(b'}');
}

/// The recorded streams.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Stream {
    State,
    Torque,
    Stats,
    Events,
    Heartbeat,
}

/// One stream's files: its CSV (if any) and MCAP channel.
struct Channel {
    csv: Option<CsvWriter>,
    id: ChannelId,
    row: Vec<f64>,
    json: Vec<u8>,
}

impl Channel {
    fn open(
        mcap: &mut McapRecorder,
        csv_path: Option<PathBuf>,
        topic: &str,
        schema_name: &str,
        example: &[(&'static str, Val)],
    ) -> anyhow::Result<Self> {
        let typed: Vec<(&str, JsonType)> = example.iter().map(|(n, v)| (*n, v.json_type())).collect();
        let id = mcap.add_json_channel(topic, schema_name, &json_schema_for(schema_name, &typed))?;
        let csv = match csv_path {
            Some(path) => {
                let columns: Vec<&str> = example
                    .iter()
                    .filter(|(_, v)| v.csv().is_some())
                    .map(|(n, _)| *n)
                    .collect();
                Some(CsvWriter::create(&path, &columns)?)
            }
            None => None,
        };
        Ok(Self {
            csv,
            id,
            row: Vec::with_capacity(example.len()),
            json: Vec::with_capacity(512),
        })
    }
}

/// The run's recording files: four CSVs and `run.mcap`.
struct Recorder {
    mcap: McapRecorder,
    state: Channel,
    torque: Channel,
    stats: Channel,
    events: Channel,
    heartbeat: Channel,
}

impl Recorder {
    fn create(dir: &Path) -> anyhow::Result<Self> {
        let mut mcap = McapRecorder::create(&dir.join("run.mcap"))?;
        let state = Channel::open(
            &mut mcap,
            Some(dir.join("state.csv")),
            "/state",
            "twip.StateSample",
            &state_fields(&StateSample::default(), 0, true),
        )?;
        let torque = Channel::open(
            &mut mcap,
            Some(dir.join("torque.csv")),
            "/torque",
            "twip.TorqueSample",
            &torque_fields(&TorqueSample::default(), 0, None, true),
        )?;
        let stats = Channel::open(
            &mut mcap,
            Some(dir.join("stats.csv")),
            "/stats",
            "twip.TimingStats",
            &stats_fields(&TimingStats::default(), 0, None, true),
        )?;
        let events = Channel::open(
            &mut mcap,
            Some(dir.join("events.csv")),
            "/events",
            "twip.PlantEvent",
            &event_fields(&PlantEvent::default(), 0, None, true),
        )?;
        let heartbeat = Channel::open(
            &mut mcap,
            None,
            "/heartbeat",
            "twip.Heartbeat",
            &heartbeat_fields(&Heartbeat::default(), 0, true),
        )?;
        Ok(Self {
            mcap,
            state,
            torque,
            stats,
            events,
            heartbeat,
        })
    }

    fn channel(&mut self, stream: Stream) -> (&mut McapRecorder, &mut Channel) {
        let ch = match stream {
            Stream::State => &mut self.state,
            Stream::Torque => &mut self.torque,
            Stream::Stats => &mut self.stats,
            Stream::Events => &mut self.events,
            Stream::Heartbeat => &mut self.heartbeat,
        };
        (&mut self.mcap, ch)
    }

    /// Records one sample: a CSV row and an MCAP message (log time = receive time).
    fn write(
        &mut self,
        stream: Stream,
        seq: u64,
        recv_ns: TimeNs,
        publish_ns: TimeNs,
        fields: &[(&'static str, Val)],
    ) -> anyhow::Result<()> {
        let (mcap, ch) = self.channel(stream);
        if let Some(csv) = ch.csv.as_mut() {
            ch.row.clear();
            ch.row.extend(fields.iter().filter_map(|(_, v)| v.csv()));
            csv.write_row(&ch.row)?;
        }
        json_object(&mut ch.json, fields);
        // MCAP sequence numbers are 32-bit: the low half of the sample's.
        mcap.write_json(ch.id, seq as u32, recv_ns, publish_ns, &ch.json)?;
        Ok(())
    }

    fn flush(&mut self) -> anyhow::Result<()> {
        for ch in [&mut self.state, &mut self.torque, &mut self.stats, &mut self.events] {
            if let Some(csv) = ch.csv.as_mut() {
                csv.flush()?;
            }
        }
        self.mcap.flush()?;
        Ok(())
    }

    /// Closes every file (all are attempted); returns their paths, or the first failure.
    fn finish(self) -> anyhow::Result<Vec<PathBuf>> {
        let mut paths = Vec::new();
        let mut first_error: Option<anyhow::Error> = None;
        for ch in [self.state, self.torque, self.events, self.stats, self.heartbeat] {
            if let Some(csv) = ch.csv {
                match csv.finish() {
                    Ok(p) => paths.push(p),
                    Err(e) => {
                        first_error.get_or_insert(e.into());
                    }
                }
            }
        }
        match self.mcap.finish() {
            Ok(p) => paths.push(p),
            Err(e) => {
                first_error.get_or_insert(e.into());
            }
        }
        match first_error {
            Some(e) => Err(e),
            None => Ok(paths),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// report.md
// ---------------------------------------------------------------------------------------------

/// Lower-case name of an event kind (as in `summary.json`).
pub fn event_name(kind: EventKind) -> &'static str {
    match kind {
        EventKind::MotionStarted => "motion_started",
        EventKind::Fell => "fell",
        EventKind::ControllerLost => "controller_lost",
        EventKind::SampleRejected => "sample_rejected",
        EventKind::Finished => "finished",
        EventKind::Stopped => "stopped",
        EventKind::Disarmed => "disarmed",
    }
}

fn phase_name(phase: Phase) -> &'static str {
    match phase {
        Phase::Ready => "ready",
        Phase::Running => "running",
        Phase::Finished => "finished",
        Phase::Faulted => "faulted",
    }
}

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

fn us_f(ns: f64) -> String {
    if ns.is_finite() {
        format!("{:.1}", ns / 1e3)
    } else {
        "—".into()
    }
}

/// `(rig − lockstep) / |lockstep|` as a percentage, or "—" when undefined.
fn relative(rig: f64, lockstep: f64) -> String {
    if lockstep != 0.0 && rig.is_finite() && lockstep.is_finite() {
        format!("{:+.2} %", 100.0 * (rig - lockstep) / lockstep.abs())
    } else if rig == lockstep {
        "0".into()
    } else {
        "—".into()
    }
}

/// The text of `report.md`: the run beside the lockstep simulation of the same scenario, the
/// timing of controller and plant, what the monitor received, and the events.
pub fn report_markdown(
    scenario: &Scenario,
    summary: &RigSummary,
    rec: &Recording,
    lockstep: &Result<SimSummary, String>,
) -> String {
    let mut o = String::new();
    let m = &summary.motion;
    let rt = &scenario.realtime;
    let _ = writeln!(o, "# Real-time rig run `{}`\n", rt.rig_name);
    let _ = writeln!(
        o,
        "Outcome: **{}**. Motion recorded for {:.3} s of the {:.3} s configured{}; τ injected = {} ms, \
         controller period {} ms, state sample period {} ms. Configuration: `{}`.\n",
        summary.outcome.name(),
        m.duration_s,
        ns_to_seconds(scenario.duration_ns),
        match m.fell_at_s {
            Some(t) => format!(", **the pendulum fell at t = {t:.3} s**"),
            None if m.fell => ", **the pendulum fell**".into(),
            None => String::new(),
        },
        ns_to_seconds(scenario.plant.input_delay_ns) * 1e3,
        ns_to_seconds(scenario.period_ns) * 1e3,
        ns_to_seconds(rt.sensor_period_ns) * 1e3,
        scenario.source.display(),
    );

    let _ = writeln!(o, "## Motion: rig vs lockstep simulation\n");
    match lockstep {
        Ok(l) => {
            let _ = writeln!(o, "| quantity | rig | lockstep | relative difference |");
            let _ = writeln!(o, "|---|---:|---:|---:|");
            let rows: [(&str, f64, f64, usize); 6] = [
                ("φ_max [rad]", m.phi_max_rad, l.phi_max_rad, 5),
                ("travel x_peak [m]", m.x_peak_m, l.x_peak_m, 4),
                ("t of the peak [s]", m.t_x_peak_s, l.t_x_peak_s, 3),
                ("final x [m]", m.x_final_m, l.x_final_m, 4),
                ("J (eq. 21)", m.cost_j, l.cost_j, 3),
                (
                    "chattering of φ̇ [rad/s]",
                    m.chatter_phi_dot_rad_s,
                    l.chatter_phi_dot_rad_s,
                    5,
                ),
            ];
            for (name, rig, lock, digits) in rows {
                let _ = writeln!(
                    o,
                    "| {name} | {rig:.digits$} | {lock:.digits$} | {} |",
                    relative(rig, lock)
                );
            }
            let fell = |f: bool, at: Option<f64>| match (f, at) {
                (true, Some(t)) => format!("yes, t = {t:.3} s"),
                (true, None) => "yes".into(),
                _ => "no".into(),
            };
            let _ = writeln!(
                o,
                "| fell | {} | {} | |",
                fell(m.fell, m.fell_at_s),
                fell(l.fell, l.fell_at_s)
            );
            let _ = writeln!(
                o,
                "| control steps | {} | {} | |\n| saturated steps | {} | {} | |",
                m.steps, l.steps, m.saturated_steps, l.saturated_steps
            );
            let _ = writeln!(
                o,
                "\nThe lockstep run steps the same controller and plant cores in turn on one simulated clock, so it \
                 has no latency beyond τ; its J is integrated at the plant step (trapezoid on YᵀQY, exact on R u²). \
                 The rig's values come from the {} state samples recorded from the motion start to the last sample \
                 (J: trapezoid rule on those samples with the plant's applied torque; chattering: RMS of φ̇ minus its \
                 centred ±25 ms moving average).\n",
                motion(rec, &SummaryParams::from_scenario(scenario)).map_or(0, |m| m.states.len())
            );
        }
        Err(e) => {
            let _ = writeln!(o, "The lockstep simulation of this scenario failed: {e}\n");
        }
    }

    let _ = writeln!(o, "## Timing\n");
    let _ = writeln!(
        o,
        "Measured by each process on CLOCK_MONOTONIC (shared by all processes of the machine) and recorded in HDR \
         histograms (3 significant digits, exact min, max, mean and standard deviation) since the motion started; \
         the figures are those of the final report each process sent (or its newest one, where the final did not \
         arrive). All latencies in µs. Wake-up lateness is measured against the absolute deadline of each cycle; \
         sensor-to-actuation runs from a state's sampling to the instant the torque computed from it acted in the \
         plant, which includes the injected τ.\n"
    );
    for (title, report) in [
        ("Controller", &summary.timing.controller),
        ("Plant", &summary.timing.plant),
    ] {
        let Some(t) = report else {
            let _ = writeln!(o, "### {title}\n\nNo timing report arrived.\n");
            continue;
        };
        let _ = writeln!(
            o,
            "### {title} ({} report #{}, {} cycles)\n",
            if t.is_final { "final" } else { "newest, not final," },
            t.seq,
            t.cycles
        );
        let _ = writeln!(
            o,
            "| latency [µs] | count | min | p50 | p90 | p99 | p99.9 | max | mean | stddev |"
        );
        let _ = writeln!(o, "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
        let all = [
            &t.wake_lateness,
            &t.period,
            &t.compute,
            &t.sample_age,
            &t.sensor_to_actuation,
            &t.achieved_delay,
        ];
        for (label, l) in LATENCY_LABELS.iter().zip(all) {
            if l.count == 0 {
                let _ = writeln!(o, "| {label} | 0 | — | — | — | — | — | — | — | — |");
            } else {
                let _ = writeln!(
                    o,
                    "| {label} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                    l.count,
                    us(l.min_ns),
                    us(l.p50_ns),
                    us(l.p90_ns),
                    us(l.p99_ns),
                    us(l.p999_ns),
                    us(l.max_ns),
                    us_f(l.mean_ns),
                    us_f(l.stddev_ns)
                );
            }
        }
        let _ = writeln!(
            o,
            "\nDeadline misses {}, skipped cycles {}, rejected samples {}, sequence gaps {}, reordered samples {}, \
             stale cycles {}.\n",
            t.deadline_misses,
            t.skipped_cycles,
            t.rejected_samples,
            t.sequence_gaps,
            t.reordered_samples,
            t.stale_cycles
        );
    }
    if let Some(b) = &summary.sensor_to_actuation_beyond_tau_ns {
        let _ = writeln!(
            o,
            "Sensor-to-actuation beyond τ = {} µs: p50 {} µs, p99 {} µs, max {} µs.\n",
            us(b.tau_ns),
            us(b.p50_ns),
            us(b.p99_ns),
            us(b.max_ns)
        );
    }

    let _ = writeln!(o, "## What the monitor received\n");
    let _ = writeln!(o, "| stream | received | rejected | sequence gaps | reordered |");
    let _ = writeln!(o, "|---|---:|---:|---:|---:|");
    for (name, c) in [
        ("state", rec.state_counts),
        ("torque", rec.torque_counts),
        ("stats", rec.stats_counts),
        ("events", rec.event_counts),
        ("heartbeat", rec.heartbeat_counts),
    ] {
        let _ = writeln!(
            o,
            "| {name} | {} | {} | {} | {} |",
            c.received, c.rejected, c.sequence_gaps, c.reordered
        );
    }
    let _ = writeln!(
        o,
        "\nRejected: NaN or infinite values, or codes that do not decode; reordered samples are recorded but not \
         analysed. Everything received is in the CSV files and `run.mcap` (log time = receive time).\n"
    );

    let _ = writeln!(o, "## Events\n");
    if summary.events.is_empty() {
        let _ = writeln!(o, "None.");
    } else {
        let _ = writeln!(o, "| t [s] | event | value |");
        let _ = writeln!(o, "|---:|---|---:|");
        for e in &summary.events {
            let _ = writeln!(
                o,
                "| {} | {} | {} |",
                e.t_s.map_or("—".into(), |t| format!("{t:.3}")),
                event_name(e.kind),
                e.value.map_or("—".into(), |v| format!("{v}"))
            );
        }
    }
    o
}

// ---------------------------------------------------------------------------------------------
// Live view
// ---------------------------------------------------------------------------------------------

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

fn latency_p(l: Option<&LatencySummary>) -> (String, String) {
    match l {
        Some(l) if l.count > 0 => (us(l.p50_ns), us(l.p99_ns)),
        _ => ("—".into(), "—".into()),
    }
}

/// `v` with a sign, `width` wide and `precision` decimals; "—" when there is no value.
fn signed(v: Option<f64>, width: usize, precision: usize) -> String {
    match v {
        Some(v) if v.is_finite() => format!("{v:+width$.precision$}"),
        _ => format!("{:>width$}", "—"),
    }
}

/// What the live view shows, gathered once per redraw.
struct Snapshot {
    t: Option<f64>,
    x: Option<[f64; 4]>,
    torque: Option<TorqueSample>,
    controller: Option<TimingStats>,
    plant: Option<TimingStats>,
    state_age_ns: Option<u64>,
}

impl Snapshot {
    fn of(rec: &Recording, now: TimeNs) -> Self {
        let last = rec.states.last();
        Self {
            t: last
                .zip(rec.motion_start_ns)
                .map(|(s, start)| since_s(s.sampled_ns, start)),
            x: last.map(|s| s.state),
            torque: rec.torques.last().copied(),
            controller: rec.controller_stats.latest,
            plant: rec.plant_stats.latest,
            state_age_ns: last.map(|s| now.saturating_sub(s.sampled_ns)),
        }
    }

    fn x(&self, i: usize) -> Option<f64> {
        self.x.map(|x| x[i])
    }

    fn u(&self) -> Option<f64> {
        self.torque.map(|t| t.torque_nm)
    }
}

fn misses(st: Option<TimingStats>) -> String {
    st.map_or("—".into(), |s| s.deadline_misses.to_string())
}

/// Terminal width the dashboard keeps to, so that no line wraps (which would break the redraw).
const DASHBOARD_COLUMNS: usize = 79;

/// The dashboard's lines, each at most [`DASHBOARD_COLUMNS`] characters.
fn dashboard(rec: &Recording, rig_name: &str, duration_s: f64, phase: Phase, now: TimeNs) -> Vec<String> {
    let snap = Snapshot::of(rec, now);
    let mut lines = Vec::with_capacity(8);
    let t = match snap.t {
        Some(t) => format!("t = {t:7.3} s of {duration_s:.1} s"),
        None => "waiting for the motion".into(),
    };
    lines.push(format!("twip-rig monitor · {rig_name:?} · {} · {t}", phase_name(phase)));
    lines.push(format!(
        "  φ {} rad  φ̇ {} rad/s  x {} m  ẋ {} m/s",
        signed(snap.x(sx::PHI), 8, 5),
        signed(snap.x(sx::PHI_DOT), 8, 4),
        signed(snap.x(sx::X), 8, 4),
        signed(snap.x(sx::X_DOT), 7, 4)
    ));
    let t = snap.torque;
    lines.push(format!(
        "  u {} N·m  u0 {}  u1 {}  s {}",
        signed(snap.u(), 8, 3),
        signed(t.map(|t| t.u0_nm), 8, 3),
        signed(t.map(|t| t.u1_nm), 8, 3),
        signed(t.map(|t| t.s), 9, 5)
    ));
    let (c, p) = (snap.controller, snap.plant);
    let (c50, c99) = latency_p(c.as_ref().map(|c| &c.wake_lateness));
    let (p50, p99) = latency_p(p.as_ref().map(|p| &p.wake_lateness));
    lines.push(format!(
        "  wake-up lateness p50/p99 µs: controller {c50}/{c99}  plant {p50}/{p99}"
    ));
    let (a50, a99) = latency_p(c.as_ref().map(|c| &c.sample_age));
    let (s50, s99) = latency_p(p.as_ref().map(|p| &p.sensor_to_actuation));
    lines.push(format!(
        "  p50/p99 µs: sample age {a50}/{a99}  sensor→actuation {s50}/{s99}"
    ));
    lines.push(format!(
        "  misses: controller {}  plant {}   newest state {} µs old",
        misses(c),
        misses(p),
        snap.state_age_ns.map_or("—".into(), us)
    ));
    let totals = rec.totals();
    lines.push(format!(
        "  received: state {} torque {} stats {}  rejected {} gaps {} reordered {}",
        rec.state_counts.received,
        rec.torque_counts.received,
        rec.stats_counts.received,
        totals.rejected,
        totals.sequence_gaps,
        totals.reordered
    ));
    let recent: Vec<String> = rec.events[rec.events.len().saturating_sub(3)..]
        .iter()
        .filter_map(|e| {
            let kind = EventKind::from_code(e.kind)?;
            Some(match rec.motion_start_ns {
                Some(start) => format!("{} {:.3} s", event_name(kind), since_s(e.t_ns, start)),
                None => event_name(kind).to_owned(),
            })
        })
        .collect();
    lines.push(format!(
        "  events ({}): {}",
        rec.events.len(),
        if recent.is_empty() {
            "none".into()
        } else {
            recent.join(", ")
        }
    ));
    for l in &mut lines {
        if let Some((cut, _)) = l.char_indices().nth(DASHBOARD_COLUMNS) {
            l.truncate(cut);
        }
    }
    lines
}

/// The once-a-second log line when stdout is not a terminal.
fn log_line(rec: &Recording, phase: Phase, now: TimeNs) -> String {
    let snap = Snapshot::of(rec, now);
    let (c50, c99) = latency_p(snap.controller.as_ref().map(|c| &c.wake_lateness));
    let (p50, p99) = latency_p(snap.plant.as_ref().map(|p| &p.wake_lateness));
    let totals = rec.totals();
    format!(
        "monitor {}: t {} s, φ {} rad, x {} m, u {} N·m; wake-up lateness p50/p99: controller {c50}/{c99} µs, \
         plant {p50}/{p99} µs; misses {}/{}; received {} state, {} torque, {} rejected, {} gaps; {} events",
        phase_name(phase),
        snap.t.map_or("—".into(), |t| format!("{t:.1}")),
        signed(snap.x(sx::PHI), 0, 4),
        signed(snap.x(sx::X), 0, 3),
        signed(snap.u(), 0, 2),
        misses(snap.controller),
        misses(snap.plant),
        rec.state_counts.received,
        rec.torque_counts.received,
        totals.rejected,
        totals.sequence_gaps,
        rec.events.len()
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector4;

    const START: u64 = 1_000_000_000_000;
    const MS: u64 = 1_000_000;

    fn state(seq: u64, t_ns: u64, x: [f64; 4], u: f64, flags: u32) -> StateSample {
        StateSample {
            seq,
            sampled_ns: START + t_ns,
            sent_ns: START + t_ns + 10_000,
            motion_start_ns: START,
            state: x,
            applied_torque_nm: u,
            flags,
            reserved: 0,
        }
    }

    fn torque(seq: u64, state_seq: u64, t_ns: u64, u: f64) -> TorqueSample {
        TorqueSample {
            seq,
            issued_ns: START + t_ns + 50_000,
            acts_at_ns: START + t_ns + 10 * MS,
            sent_ns: START + t_ns + 60_000,
            state_seq,
            state_sampled_ns: START + t_ns,
            torque_nm: u,
            u0_nm: 0.75 * u,
            u1_nm: 0.25 * u,
            s: 0.125,
            status: 0,
            reserved: 0,
        }
    }

    fn params(target: ExpPoly) -> SummaryParams {
        SummaryParams {
            q_diag: [2.0, 0.5, 3.0, 0.25],
            r: 0.1,
            target,
            torque_limit_nm: 50.0,
            sensor_period_ns: MS,
            input_delay_ns: 10 * MS,
        }
    }

    /// X̄(t) = c for all t (rate 0, only the constant coefficient).
    fn constant_target(c: [f64; 4]) -> ExpPoly {
        let mut p = ExpPoly::zero(0.0);
        p.coeffs[0] = Vector4::from(c);
        p
    }

    fn stats(role: Role, seq: u64, is_final: bool) -> TimingStats {
        let l = LatencySummary {
            count: 1000,
            min_ns: 1_000,
            p50_ns: 10_000_500,
            p90_ns: 10_020_000,
            p99_ns: 10_050_000,
            p999_ns: 10_080_000,
            max_ns: 10_200_000,
            mean_ns: 10_003_000.0,
            stddev_ns: 4_000.0,
        };
        TimingStats {
            seq,
            sent_ns: START + seq * 250 * MS,
            role: role as u32,
            is_final: u32::from(is_final),
            cycles: 1000 + seq,
            deadline_misses: 2,
            rejected_samples: 3,
            sensor_to_actuation: l,
            wake_lateness: LatencySummary {
                p50_ns: 8_000,
                p99_ns: 30_000,
                ..l
            },
            ..TimingStats::default()
        }
    }

    #[test]
    fn constant_state_and_torque_give_the_closed_form_cost() {
        let x = [0.02, -0.1, 1.5, 0.3];
        let c = [0.01, 0.0, 1.0, -0.2];
        let u = 4.0;
        let p = params(constant_target(c));
        let mut rec = Recording::default();
        for k in 0..=2000 {
            let flags = if k == 2000 { STATE_FINISHED } else { 0 };
            assert!(rec.on_state(&state(k, k * MS, x, u, flags)).accepted);
        }
        let s = summarize(&rec, &p, MonitorOutcome::Completed);
        let quad: f64 = (0..4).map(|i| p.q_diag[i] * (x[i] - c[i]).powi(2)).sum();
        let expected = 0.5 * (quad + p.r * u * u) * 2.0;
        assert!(
            (s.motion.cost_j - expected).abs() <= 1e-9 * expected,
            "{} vs {expected}",
            s.motion.cost_j
        );
        assert!((s.motion.duration_s - 2.0).abs() < 1e-12);
        assert_eq!(s.motion.phi_max_rad, 0.02);
        assert_eq!(s.motion.x_final_m, 1.5);
        assert!(!s.motion.fell);
        assert!(s.motion.chatter_phi_dot_rad_s < 1e-12);
        assert_eq!(s.samples.state, 2001);
        assert_eq!(s.outcome, MonitorOutcome::Completed);

        // Without torque it is ½·YᵀQY·duration; the target matters (Y = X − X̄).
        let mut rec0 = Recording::default();
        for k in 0..=1000 {
            rec0.on_state(&state(k, k * MS, x, 0.0, 0));
        }
        let j0 = summarize(&rec0, &p, MonitorOutcome::Completed).motion.cost_j;
        assert!((j0 - 0.5 * quad).abs() <= 1e-9 * quad, "{j0}");
        let j_zero_target = summarize(&rec0, &params(ExpPoly::zero(1.0)), MonitorOutcome::Completed)
            .motion
            .cost_j;
        let quad_x: f64 = (0..4).map(|i| p.q_diag[i] * x[i].powi(2)).sum();
        assert!((j_zero_target - 0.5 * quad_x).abs() <= 1e-9 * quad_x);
    }

    #[test]
    fn samples_before_the_start_and_after_the_end_flag_are_left_out() {
        let p = params(ExpPoly::zero(1.0));
        let mut rec = Recording::default();
        // Before the motion: the plant waits (motion_start_ns = 0), with a large x.
        for k in 0..5 {
            let mut s = state(k, 0, [0.0, 0.0, 99.0, 0.0], 0.0, 0);
            s.sampled_ns = START - (5 - k) * MS;
            s.motion_start_ns = 0;
            rec.on_state(&s);
        }
        assert_eq!(rec.motion_start_ns, None);
        for k in 0..=100 {
            let flags = if k == 100 { STATE_FINISHED } else { 0 };
            rec.on_state(&state(5 + k, k * MS, [0.0, 0.0, 0.01 * k as f64, 0.0], 0.0, flags));
        }
        // Something after the end flag, which is not the motion.
        rec.on_state(&state(106, 101 * MS, [0.4, 0.0, 50.0, 0.0], 0.0, 0));
        assert_eq!(rec.motion_start_ns, Some(START));
        let s = summarize(&rec, &p, MonitorOutcome::Completed);
        assert!((s.motion.x_peak_m - 1.0).abs() < 1e-12);
        assert!((s.motion.t_x_peak_s - 0.1).abs() < 1e-12);
        assert_eq!(s.motion.phi_max_rad, 0.0);
        assert!((s.motion.duration_s - 0.1).abs() < 1e-12);
    }

    #[test]
    fn a_fall_flag_sets_fell_and_fell_at() {
        let p = params(ExpPoly::zero(1.0));
        let mut rec = Recording::default();
        for k in 0..50 {
            let phi = 0.01 * k as f64;
            let flags = if k == 40 { STATE_FELL } else { 0 };
            let ingest = rec.on_state(&state(k, k * MS, [phi, 0.0, 0.0, 0.0], 0.0, flags));
            assert_eq!(ingest.ends_run.is_some(), k == 40);
        }
        let s = summarize(&rec, &p, MonitorOutcome::Completed);
        assert!(s.motion.fell);
        assert_eq!(s.motion.fell_at_s, Some(0.04));
        assert!(
            (s.motion.phi_max_rad - 0.40).abs() < 1e-12,
            "the motion ends at the fall"
        );

        // A Fell event's own time wins over the flagged sample's.
        let e = PlantEvent {
            seq: 0,
            t_ns: START + 39_500_000,
            kind: EventKind::Fell as u32,
            reserved: 0,
            value: 0.395,
        };
        assert_eq!(rec.on_event(&e).ends_run, Some(MonitorOutcome::Completed));
        let s = summarize(&rec, &p, MonitorOutcome::Completed);
        assert_eq!(s.motion.fell_at_s, Some(0.0395));
        assert_eq!(s.events.len(), 1);
        assert_eq!(s.events[0].kind, EventKind::Fell);
        assert_eq!(s.events[0].value, Some(0.395));

        let mut quiet = Recording::default();
        quiet.on_state(&state(0, 0, [0.0; 4], 0.0, 0));
        assert!(!summarize(&quiet, &p, MonitorOutcome::Interrupted).motion.fell);
    }

    #[test]
    fn non_finite_samples_are_rejected_and_counted() {
        let p = params(ExpPoly::zero(1.0));
        let mut rec = Recording::default();
        rec.on_state(&state(0, 0, [0.01, 0.0, 0.0, 0.0], 0.0, 0));
        assert!(!rec.on_state(&state(1, MS, [f64::NAN, 0.0, 0.0, 0.0], 0.0, 0)).accepted);
        assert!(
            !rec.on_state(&state(2, 2 * MS, [0.0; 4], f64::INFINITY, STATE_FINISHED))
                .accepted
        );
        rec.on_state(&state(3, 3 * MS, [0.02, 0.0, 0.0, 0.0], 0.0, 0));
        assert!(rec.on_torque(&torque(0, 0, 0, 1.0)).accepted);
        assert!(!rec.on_torque(&torque(1, 1, MS, f64::NEG_INFINITY)).accepted);
        let mut bad_s = torque(2, 3, 3 * MS, 1.0);
        bad_s.s = f64::NAN;
        assert!(!rec.on_torque(&bad_s).accepted);
        let mut bad_stats = stats(Role::Plant, 0, false);
        bad_stats.compute.mean_ns = f64::NAN;
        assert!(!rec.on_stats(&bad_stats).accepted);
        let mut unknown_role = stats(Role::Plant, 1, true);
        unknown_role.role = 77;
        assert!(!rec.on_stats(&unknown_role).accepted);
        let bad_event = PlantEvent {
            seq: 0,
            t_ns: START,
            kind: 99,
            reserved: 0,
            value: 0.0,
        };
        assert!(!rec.on_event(&bad_event).accepted);

        assert_eq!(rec.states.len(), 2);
        assert_eq!(rec.torques.len(), 1);
        assert_eq!(rec.plant_stats, RoleStats::default());
        let s = summarize(&rec, &p, MonitorOutcome::Interrupted);
        assert_eq!(s.samples.rejected, 2 + 2 + 2 + 1);
        assert_eq!(s.samples.state, 4);
        assert_eq!(s.samples.torque, 3);
        assert_eq!(s.motion.phi_max_rad, 0.02);
        assert!(s.motion.cost_j.is_finite());
        // No controller report: the monitor's own count of rejected state samples.
        assert_eq!(s.motion.rejected_measurements, 2);
        assert!(s.interrupted);
        assert!(s.timing.plant.is_none());
    }

    #[test]
    fn gaps_and_reordering_are_counted_and_reordered_samples_not_analysed() {
        let p = params(ExpPoly::zero(1.0));
        let mut rec = Recording::default();
        let seqs = [0_u64, 1, 2, 5, 4, 6, 6, 9];
        let mut accepted = Vec::new();
        for &q in &seqs {
            if rec
                .on_state(&state(q, q * MS, [0.001 * q as f64, 0.0, 0.0, 0.0], 0.0, 0))
                .accepted
            {
                accepted.push(q);
            }
        }
        assert_eq!(accepted, [0, 1, 2, 5, 6, 9]);
        assert_eq!(rec.state_counts.sequence_gaps, 2 + 2);
        assert_eq!(rec.state_counts.reordered, 2);
        for &q in &[0_u64, 2, 1, 3] {
            rec.on_torque(&torque(q, q, q * MS, 1.0));
        }
        assert_eq!((rec.torque_counts.sequence_gaps, rec.torque_counts.reordered), (1, 1));
        // Stats: sequence numbers per sender, so both starting at 0 is no reordering.
        assert!(rec.on_stats(&stats(Role::Controller, 0, false)).accepted);
        assert!(rec.on_stats(&stats(Role::Plant, 0, false)).accepted);
        assert!(rec.on_stats(&stats(Role::Plant, 2, false)).accepted);
        let s = summarize(&rec, &p, MonitorOutcome::Completed);
        assert_eq!(s.samples.sequence_gaps, 4 + 1 + 1);
        assert_eq!(s.samples.reordered, 2 + 1);
        assert_eq!(s.samples.rejected, 0);
    }

    #[test]
    fn steps_saturation_timing_and_beyond_tau() {
        let p = params(ExpPoly::zero(1.0));
        let mut rec = Recording::default();
        for k in 0..=10 {
            let flags = if k == 10 { STATE_FINISHED } else { 0 };
            rec.on_state(&state(k, k * MS, [0.0; 4], 0.0, flags));
        }
        // A command before the motion (BeforeStart) and after the end are not steps.
        let mut early = torque(0, 0, 0, 0.0);
        early.issued_ns = START - MS;
        rec.on_torque(&early);
        for k in 0..10 {
            let u = if k % 3 == 0 { -50.0 } else { 10.0 };
            rec.on_torque(&torque(k + 1, k, k * MS, u));
        }
        rec.on_torque(&torque(11, 10, 20 * MS, 50.0));
        let c = rec.on_stats(&stats(Role::Controller, 3, true));
        assert_eq!(c.final_of, Some(Role::Controller));
        assert!(!c.from_plant);
        rec.on_stats(&stats(Role::Plant, 4, false));
        let s = summarize(&rec, &p, MonitorOutcome::Completed);
        assert_eq!(s.motion.steps, 10);
        assert_eq!(s.motion.saturated_steps, 4);
        assert_eq!(s.motion.u_max_abs_nm, 50.0);
        assert_eq!(s.motion.plant_steps, 1004);
        assert_eq!(s.motion.rejected_measurements, 3);
        let ctrl = s.timing.controller.as_ref().map(|t| (t.is_final, t.seq));
        assert_eq!(ctrl, Some((true, 3)));
        assert_eq!(s.timing.plant.map(|t| t.is_final), Some(false));
        assert_eq!(
            s.sensor_to_actuation_beyond_tau_ns,
            Some(BeyondTau {
                tau_ns: 10 * MS,
                p50_ns: 500,
                p99_ns: 50_000,
                max_ns: 200_000
            })
        );
        // A later non-final report does not replace the final one.
        rec.on_stats(&stats(Role::Controller, 5, false));
        assert_eq!(rec.controller_stats.best().map(|s| s.seq), Some(3));
    }

    #[test]
    fn rows_take_the_state_the_command_was_computed_from() {
        let p = params(BackAndForthTarget::paper().state());
        let mut rec = Recording::default();
        for k in [0_u64, 1, 2, 4] {
            rec.on_state(&state(k, k * MS, [0.0, 0.0, k as f64, 0.0], 2.0, 0));
        }
        for (seq, from) in [(0_u64, 0_u64), (1, 0), (2, 2), (3, 3), (4, 4)] {
            rec.on_torque(&torque(seq, from, seq * MS, 1.0));
        }
        let rows = run_rows(&rec, &p);
        assert_eq!(rows.len(), 5);
        assert_eq!(rows[1].state[2], 0.0);
        assert_eq!(rows[2].state[2], 2.0);
        assert!(rows[3].state[2].is_nan(), "state 3 never arrived");
        assert_eq!(rows[4].state[2], 4.0);
        assert!((rows[2].t_s - 0.00205).abs() < 1e-12);
        assert!((rows[2].x_target_m - BackAndForthTarget::paper().position_m(rows[2].t_s)).abs() < 1e-12);
        assert_eq!((rows[2].u, rows[2].u0, rows[2].u1, rows[2].s), (1.0, 0.75, 0.25, 0.125));
        assert_eq!(rows[0].cost_j, 0.0);
        assert!(rows[4].cost_j > rows[1].cost_j);
        let total = summarize(&rec, &p, MonitorOutcome::Completed).motion.cost_j;
        assert_eq!(rows[4].cost_j, total);
    }

    use twip_controller::BackAndForthTarget;

    #[test]
    fn lifecycle_decides_the_end() {
        let t0 = 5_000;
        let s = 1_000_000_000;
        // The plant never appears.
        let mut l = Lifecycle::new(t0, 10 * s);
        assert_eq!(l.check(t0 + 10 * s, false), Verdict::Continue);
        assert_eq!(l.check(t0 + 10 * s + 1, false), Verdict::PlantNeverAppeared);

        // The plant appears, then falls silent.
        let mut l = Lifecycle::new(t0, 10 * s);
        l.plant_heard(t0 + s);
        assert_eq!(l.check(t0 + 3 * s, false), Verdict::Continue);
        assert_eq!(l.check(t0 + 3 * s + 1, false), Verdict::Done(MonitorOutcome::PlantLost));

        // The run finishes; it waits for both finals, or 2 s.
        let mut l = Lifecycle::new(t0, 10 * s);
        l.plant_heard(t0 + s);
        l.run_ended(t0 + 2 * s, MonitorOutcome::Completed);
        l.run_ended(t0 + 2 * s, MonitorOutcome::Interrupted);
        l.final_report(Role::Plant);
        assert_eq!(l.check(t0 + 2 * s + 1, false), Verdict::Continue);
        let mut waiting = l;
        l.final_report(Role::Controller);
        assert_eq!(l.check(t0 + 2 * s + 2, false), Verdict::Done(MonitorOutcome::Completed));
        // Without the controller's final: done after 2 s, silence of the plant notwithstanding.
        assert_eq!(waiting.check(t0 + 4 * s - 1, false), Verdict::Continue);
        assert_eq!(
            waiting.check(t0 + 4 * s, false),
            Verdict::Done(MonitorOutcome::Completed)
        );

        // Ctrl-C: interrupted, after a short grace for the finals.
        let mut l = Lifecycle::new(t0, 10 * s);
        l.plant_heard(t0 + s);
        assert_eq!(l.check(t0 + 2 * s, true), Verdict::Continue);
        l.run_ended(t0 + 2 * s + 1, MonitorOutcome::Interrupted);
        assert_eq!(
            l.check(t0 + 2 * s + STOP_GRACE_NS, true),
            Verdict::Done(MonitorOutcome::Interrupted)
        );

        // Ctrl-C after the natural end: still completed, with a shorter wait.
        let mut l = Lifecycle::new(t0, 10 * s);
        l.run_ended(t0 + s, MonitorOutcome::Completed);
        assert_eq!(l.check(t0 + s + 10, true), Verdict::Continue);
        assert_eq!(
            l.check(t0 + s + 10 + STOP_GRACE_NS, true),
            Verdict::Done(MonitorOutcome::Completed)
        );
    }

    #[test]
    fn events_end_the_run_and_set_the_start() {
        let mut rec = Recording::default();
        let ev = |seq, kind: EventKind, t| PlantEvent {
            seq,
            t_ns: t,
            kind: kind as u32,
            reserved: 0,
            value: f64::NAN,
        };
        assert_eq!(rec.on_event(&ev(0, EventKind::MotionStarted, START)).ends_run, None);
        assert_eq!(rec.motion_start_ns, Some(START));
        assert_eq!(
            rec.on_event(&ev(1, EventKind::SampleRejected, START + MS)).ends_run,
            None
        );
        assert_eq!(
            rec.on_event(&ev(2, EventKind::Stopped, START + 2 * MS)).ends_run,
            Some(MonitorOutcome::Interrupted)
        );
        let s = summarize(&rec, &params(ExpPoly::zero(1.0)), MonitorOutcome::Interrupted);
        assert_eq!(s.events.len(), 3);
        assert_eq!(s.events[1].value, None, "a NaN value is kept as null");
        assert_eq!(s.events[2].t_s, Some(0.002));
    }

    #[test]
    fn summary_json_has_the_sim_keys_and_the_rig_keys() {
        let mut rec = Recording::default();
        rec.on_state(&state(0, 0, [0.0; 4], 0.0, 0));
        rec.on_stats(&stats(Role::Plant, 0, true));
        let s = summarize(&rec, &params(ExpPoly::zero(1.0)), MonitorOutcome::PlantLost);
        let v = match serde_json::to_value(&s) {
            Ok(v) => v,
            Err(e) => panic!("{e}"),
        };
        for key in [
            "phi_max_rad",
            "x_peak_m",
            "t_x_peak_s",
            "x_final_m",
            "cost_j",
            "fell",
            "fell_at_s",
            "duration_s",
            "steps",
            "plant_steps",
            "saturated_steps",
            "u_max_abs_nm",
            "chatter_phi_dot_rad_s",
            "chatter_x_dot_m_s",
            "rejected_measurements",
            "timing",
            "events",
            "outcome",
            "samples",
            "interrupted",
            "sensor_to_actuation_beyond_tau_ns",
        ] {
            assert!(v.get(key).is_some(), "missing {key}: {v}");
        }
        assert_eq!(v["outcome"], "plant_lost");
        assert_eq!(v["interrupted"], false);
        assert_eq!(v["timing"]["plant"]["role"], "plant");
        assert_eq!(v["timing"]["plant"]["sensor_to_actuation"]["p99_ns"], 10_050_000);
        assert!(v["timing"]["controller"].is_null());
        for key in [
            "state",
            "torque",
            "stats",
            "events",
            "rejected",
            "sequence_gaps",
            "reordered",
        ] {
            assert!(v["samples"].get(key).is_some(), "samples.{key}");
        }
    }

    #[test]
    fn csv_columns_and_json_match_the_schemas() {
        let checks: Vec<Vec<(&'static str, Val)>> = vec![
            state_fields(
                &state(3, MS, [0.1, f64::NAN, 0.3, 0.4], 1.0, STATE_FELL),
                START + 2 * MS,
                false,
            )
            .to_vec(),
            torque_fields(&torque(1, 1, MS, 2.0), START + 2 * MS, Some(START), true).to_vec(),
            stats_fields(&stats(Role::Controller, 1, true), START, None, true),
            event_fields(&PlantEvent::default(), START, Some(START), false).to_vec(),
            heartbeat_fields(&Heartbeat::default(), START, false).to_vec(),
        ];
        for fields in &checks {
            let names: Vec<&str> = fields.iter().map(|(n, _)| *n).collect();
            let mut unique = names.clone();
            unique.sort_unstable();
            unique.dedup();
            assert_eq!(unique.len(), names.len(), "duplicate names in {names:?}");
            assert!(
                names
                    .iter()
                    .all(|n| n.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'))
            );
            let mut buf = Vec::new();
            json_object(&mut buf, fields);
            let v: serde_json::Value = match serde_json::from_slice(&buf) {
                Ok(v) => v,
                Err(e) => panic!("{e}: {}", String::from_utf8_lossy(&buf)),
            };
            let object = v.as_object().map(|o| o.len());
            assert_eq!(object, Some(names.len()));
            for (name, val) in fields {
                match *val {
                    Val::U(u) => assert_eq!(v[*name].as_u64(), Some(u), "{name}"),
                    Val::F(f) if f.is_finite() => assert_eq!(v[*name].as_f64(), Some(f), "{name}"),
                    Val::F(_) => assert!(v[*name].is_null(), "{name}"),
                    Val::S(s) => assert_eq!(v[*name].as_str(), Some(s), "{name}"),
                }
            }
        }
        // 15 scalars and 6 latency summaries of 9 values, one of them (role_name) not in the CSV.
        assert_eq!(checks[2].len(), 15 + 54);
        assert_eq!(checks[2].iter().filter(|(_, v)| v.csv().is_some()).count(), 14 + 54);
        let s = &checks[0];
        assert!(s.contains(&("recv_age_ns", Val::U(MS))));
        assert!(s.contains(&("fell", Val::U(1))));
        assert!(s.contains(&("t_s", Val::F(0.001))));
    }

    #[test]
    fn recordings_read_back_and_the_mcap_file_is_finished() {
        let dir = match tempfile::tempdir() {
            Ok(d) => d,
            Err(e) => panic!("{e}"),
        };
        let mut r = match Recorder::create(dir.path()) {
            Ok(r) => r,
            Err(e) => panic!("{e:#}"),
        };
        let mut writes = || -> anyhow::Result<()> {
            for k in 0..20 {
                let s = state(k, k * MS, [0.001 * k as f64, 0.0, 0.0, 0.0], 1.0, 0);
                r.write(
                    Stream::State,
                    k,
                    s.sampled_ns + 100,
                    s.sent_ns,
                    &state_fields(&s, s.sampled_ns + 100, true),
                )?;
            }
            let st = stats(Role::Plant, 0, true);
            r.write(
                Stream::Stats,
                0,
                START,
                st.sent_ns,
                &stats_fields(&st, START, Some(START), true),
            )?;
            r.flush()?;
            Ok(())
        };
        if let Err(e) = writes() {
            panic!("{e:#}");
        }
        let files = match r.finish() {
            Ok(f) => f,
            Err(e) => panic!("{e:#}"),
        };
        assert_eq!(files.len(), 5);
        let (columns, rows) = match twip_monitor::read_csv(&dir.path().join("state.csv")) {
            Ok(x) => x,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(columns[0], "recv_ns");
        assert_eq!(rows.len(), 20);
        let phi = columns.iter().position(|c| c == "phi_rad").unwrap_or(usize::MAX);
        assert_eq!(rows[7][phi], 0.007);
        let (stats_columns, stats_rows) = match twip_monitor::read_csv(&dir.path().join("stats.csv")) {
            Ok(x) => x,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(stats_rows.len(), 1);
        let p99 = stats_columns
            .iter()
            .position(|c| c == "sensor_to_actuation_p99_ns")
            .unwrap_or(usize::MAX);
        assert_eq!(stats_rows[0][p99], 10_050_000.0);
        let bytes = std::fs::read(dir.path().join("run.mcap")).unwrap_or_default();
        // A finished MCAP file ends with the magic bytes after its footer.
        assert!(bytes.ends_with(b"\x89MCAP0\r\n"), "{} bytes", bytes.len());
    }

    #[test]
    fn report_names_the_measurement_and_the_comparison() {
        let scenario = Scenario::paper();
        let p = SummaryParams::from_scenario(&scenario);
        let mut rec = Recording::default();
        for k in 0..=100 {
            rec.on_state(&state(k, k * MS, [0.001, 0.0, 0.01 * k as f64, 0.0], 1.0, 0));
        }
        rec.on_stats(&stats(Role::Controller, 0, true));
        let s = summarize(&rec, &p, MonitorOutcome::Completed);
        let lockstep = SimSummary {
            x_peak_m: 2.0,
            ..s.motion.clone()
        };
        let text = report_markdown(&scenario, &s, &rec, &Ok(lockstep));
        for needle in [
            "CLOCK_MONOTONIC",
            "HDR",
            "| travel x_peak [m] | 1.0000 | 2.0000 | -50.00 % |",
            "| sensor-to-actuation | 1000 | 1.0 | 10000.5 |",
            "### Plant\n\nNo timing report arrived.",
            "| state | 101 | 0 | 0 | 0 |",
        ] {
            assert!(text.contains(needle), "{needle:?} not in:\n{text}");
        }
        let failed = report_markdown(&scenario, &s, &rec, &Err("no design".into()));
        assert!(failed.contains("failed: no design"));
    }

    #[test]
    fn dashboard_lines_fit_the_terminal_and_show_no_nan() {
        let empty = Recording::default();
        let mut busy = Recording::default();
        for k in 0..3 {
            busy.on_state(&state(k, k * MS, [-0.123456, -12.3456, -1234.5678, -99.9999], -50.0, 0));
            busy.on_torque(&torque(k, k, k * MS, -50.0));
        }
        let mut st = stats(Role::Plant, 0, false);
        st.wake_lateness.p99_ns = 123_456_789_000;
        busy.on_stats(&st);
        busy.on_stats(&stats(Role::Controller, 0, false));
        for (seq, kind) in [
            EventKind::MotionStarted,
            EventKind::ControllerLost,
            EventKind::SampleRejected,
            EventKind::Fell,
        ]
        .into_iter()
        .enumerate()
        {
            busy.on_event(&PlantEvent {
                seq: seq as u64,
                t_ns: START + 1234 * MS,
                kind: kind as u32,
                reserved: 0,
                value: f64::NAN,
            });
        }
        for rec in [&empty, &busy] {
            let lines = dashboard(rec, "a-rather-long-rig-name", 3600.0, Phase::Running, START + 5 * MS);
            assert_eq!(lines.len(), 8);
            for l in &lines {
                assert!(l.chars().count() <= DASHBOARD_COLUMNS, "{l:?}");
                assert!(!l.contains("NaN"), "{l:?}");
            }
            assert!(!log_line(rec, Phase::Running, START).contains("NaN"));
        }
        let lines = dashboard(&busy, "twip", 25.0, Phase::Running, START + 5 * MS);
        assert!(lines[1].contains("-1234.5678"), "{}", lines[1]);
        assert!(lines[7].starts_with("  events (4): controller_lost"), "{}", lines[7]);
    }

    #[test]
    fn grid_skips_missed_points() {
        assert_eq!(advance_grid(100, 10, 105), 110);
        assert_eq!(advance_grid(100, 10, 110), 120);
        assert_eq!(advance_grid(100, 10, 137), 140);
    }
}
