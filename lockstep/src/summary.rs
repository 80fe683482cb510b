//! The summary of a real-time run (`summary.json`) and its plot (`run.png`), computed online
//! ([`MotionTracker`]) as the checked samples arrive, in memory that does not grow with the run:
//! pure.
//!
//! The motion part carries the keys of the lockstep simulation's summary ([`SimSummary`]), so the
//! two are compared key by key; it lives beside the lockstep code that defines them.

use crate::sim::{CHATTER_HALF_WINDOW_NS, Chatter, SimRow, SimSummary};
use serde::Serialize;
use std::collections::VecDeque;
use twip_config::Scenario;
use twip_controller::exp_poly::ExpPoly;
use twip_monitor::envelope::{Envelope, RUN_PLOT_BUCKETS};
use twip_monitor::ingest::{MonitorOutcome, Recording, since_s};
use twip_monitor::{Panel, Series};
use twip_runtime::cpu::{CpuSpan, CpuUsage};
use twip_shared_types::payload::{
    EventKind, LatencySummary, MAX_STAGES, Role, STATE_FELL, STATE_FINISHED, StageSet, StateSample, TimingStats,
    TorqueSample,
};
use twip_shared_types::{TimeNs, state as sx};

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
    /// Samples rejected as coming from a publisher other than the peer's.
    pub foreign_samples: u64,
    /// Controller: control periods without a fresh command (what the miss budget counts).
    pub periods_without_command: u64,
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
    /// Controller, `controller.law = "external"`: state sent → accepted command received.
    pub external_latency: LatencySummary,
    /// Controller, external law: commands passed on to the plant.
    pub external_accepted: u64,
    /// Controller, external law: commands rejected as late.
    pub external_late: u64,
    /// Controller, external law: commands rejected as invalid or from another process.
    pub external_rejected: u64,
    /// Controller, external law: periods in which no command passed.
    pub external_missed: u64,
    /// Each cycle's stages (wake-up to wake-up), in cycle order: `[{"stage": "wait", count,
    /// min_ns, …}, …]`; empty when the process sent none.
    pub stages: StageTimes,
}

/// A timing report's per-stage statistics, with their names ([`StageSet::names`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StageTimes {
    /// Whose stages (None: the report had none).
    pub set: Option<StageSet>,
    /// In [`StageSet::names`] order; the slots beyond the set's stages empty.
    pub stages: [LatencySummary; MAX_STAGES],
}

impl StageTimes {
    /// The stages of `st` (already checked by the monitor).
    pub fn of(st: &TimingStats) -> Self {
        Self {
            set: StageSet::from_code(st.stage_set),
            stages: st.stages,
        }
    }

    /// Each stage's name and statistics, in cycle order.
    pub fn rows(&self) -> impl Iterator<Item = (&'static str, &LatencySummary)> {
        self.set
            .map_or(&[][..], |s| s.names())
            .iter()
            .copied()
            .zip(self.stages.iter())
    }
}

impl Serialize for StageTimes {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        #[derive(Serialize)]
        struct Row<'a> {
            stage: &'a str,
            #[serde(flatten)]
            latency: &'a LatencySummary,
        }
        serializer.collect_seq(self.rows().map(|(stage, latency)| Row { stage, latency }))
    }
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
            foreign_samples: st.foreign_samples,
            periods_without_command: st.periods_without_command,
            wake_lateness: st.wake_lateness,
            period: st.period,
            compute: st.compute,
            sample_age: st.sample_age,
            sensor_to_actuation: st.sensor_to_actuation,
            achieved_delay: st.achieved_delay,
            external_latency: st.external_latency,
            external_accepted: st.external_accepted,
            external_late: st.external_late,
            external_rejected: st.external_rejected,
            external_missed: st.external_missed,
            stages: StageTimes::of(st),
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

/// One process's CPU use since the motion started, as `summary.json` gives it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CpuFigures {
    /// CPU time in user mode (all threads), s.
    pub user_s: f64,
    /// CPU time in the kernel on the process's behalf, s.
    pub system_s: f64,
    /// The wall time these cover, s.
    pub wall_s: f64,
    /// (user + system) / wall: the cores the process kept busy on average (null for no wall time).
    pub cpu_per_s: Option<f64>,
    /// Voluntary context switches (the process slept or blocked).
    pub voluntary_switches: u64,
    /// Involuntary context switches (the process was preempted).
    pub involuntary_switches: u64,
}

impl CpuFigures {
    /// The figures of a measured span.
    pub fn of_span(span: &CpuSpan) -> Self {
        let s = |ns: u64| ns as f64 / 1e9;
        Self {
            user_s: s(span.usage.user_ns),
            system_s: s(span.usage.system_ns),
            wall_s: s(span.wall_ns),
            cpu_per_s: span.cpu_per_s(),
            voluntary_switches: span.usage.voluntary_switches,
            involuntary_switches: span.usage.involuntary_switches,
        }
    }

    /// The figures a timing report carries (none when it covers no wall time: sent before the
    /// motion started).
    fn of_report(st: &TimingStats) -> Option<Self> {
        (st.cpu_wall_ns > 0).then(|| {
            Self::of_span(&CpuSpan {
                usage: CpuUsage {
                    user_ns: st.cpu_user_ns,
                    system_ns: st.cpu_system_ns,
                    voluntary_switches: st.voluntary_switches,
                    involuntary_switches: st.involuntary_switches,
                },
                wall_ns: st.cpu_wall_ns,
            })
        })
    }
}

/// `"cpu"` of `summary.json`: each process's CPU use since the motion started (null where unknown).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct CpuPerProcess {
    /// From the controller's final (or newest) timing report.
    pub controller: Option<CpuFigures>,
    /// From the plant's final (or newest) timing report.
    pub plant: Option<CpuFigures>,
    /// The monitor's own, from the motion start to the end of its recording.
    pub monitor: Option<CpuFigures>,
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
    /// The service that reported it.
    pub source: &'static str,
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
    /// Rejected because the publisher does not hold the role that sends the stream.
    pub foreign: u64,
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
    /// Each process's CPU time per second of run.
    pub cpu: CpuPerProcess,
    /// The events (the first `LISTED_EVENTS` of the run; all are in `events.csv`).
    pub events: Vec<EventRecord>,
    /// Events beyond the list (in `events.csv` and `run.mcap`).
    pub events_not_listed: u64,
    /// How the monitor's run ended.
    pub outcome: MonitorOutcome,
    /// What the monitor received.
    pub samples: SampleCounts,
    /// True when the run was stopped early.
    pub interrupted: bool,
    /// The plant's sensor-to-actuation p50/p99/max minus τ (null without a plant report).
    pub sensor_to_actuation_beyond_tau_ns: Option<BeyondTau>,
    /// Why the recording stopped early: the file and the OS error (null when it did not).
    pub recording_error: Option<String>,
}

/// Commands held until the state stream has caught up with them (at most this many).
const PENDING_COMMANDS: usize = 4096;
/// J so far is kept for this many of the newest motion states (a command takes the J of the
/// newest state not after its issue time).
const RECENT_COSTS: usize = 4096;

/// The motion analysis of a run, computed online as the samples arrive, in memory that does not
/// grow with the run: `sim`'s summary keys and the run plot's min/max envelopes.
///
/// The motion runs from `motion_start_ns` to the first state flagged fell or finished
/// (inclusive): J is eq. (21) by the trapezoid rule on those state samples with u the plant's
/// applied torque; the steps are the torque commands issued in that span (a command waits until
/// a state at or after its issue time arrived, so the span's end is known when it is counted).
#[derive(Clone, Debug)]
pub struct MotionTracker {
    p: SummaryParams,
    start_ns: Option<TimeNs>,
    /// The end flag's sample time, once it arrived.
    end_ns: Option<TimeNs>,
    newest_state_ns: Option<TimeNs>,
    /// Motion states seen.
    states: u64,
    phi_max_rad: f64,
    /// (t, x) of the first largest x.
    x_peak: Option<(f64, f64)>,
    last: Option<(f64, StateSample)>,
    cost_j: f64,
    previous: Option<(f64, f64)>,
    fell_state_s: Option<f64>,
    chatter_phi_dot: Chatter,
    chatter_x_dot: Chatter,
    /// (sampled_ns, J so far) of the newest motion states.
    costs: VecDeque<(TimeNs, f64)>,
    /// At most this many in `costs`.
    costs_kept: usize,
    costs_trimmed: bool,
    pending: VecDeque<TorqueSample>,
    steps: u64,
    saturated_steps: u64,
    u_max_abs_nm: f64,
    plot: RunPlot,
    /// Every row, when asked for (tests; bounded runs only).
    rows: Option<Vec<SimRow>>,
}

impl MotionTracker {
    /// An empty tracker for a run with `p`.
    pub fn new(p: SummaryParams) -> Self {
        let half_window = (CHATTER_HALF_WINDOW_NS / p.sensor_period_ns.max(1)).max(1) as usize;
        Self {
            p,
            start_ns: None,
            end_ns: None,
            newest_state_ns: None,
            states: 0,
            phi_max_rad: 0.0,
            x_peak: None,
            last: None,
            cost_j: 0.0,
            previous: None,
            fell_state_s: None,
            chatter_phi_dot: Chatter::new(half_window),
            chatter_x_dot: Chatter::new(half_window),
            costs: VecDeque::with_capacity(RECENT_COSTS),
            costs_kept: RECENT_COSTS,
            costs_trimmed: false,
            pending: VecDeque::with_capacity(PENDING_COMMANDS),
            steps: 0,
            saturated_steps: 0,
            u_max_abs_nm: 0.0,
            plot: RunPlot::new(),
            rows: None,
        }
    }

    /// Also keeps every plot row and every state's J (memory grows with the run: for tests and
    /// replays, where commands may come long after their states).
    pub fn keeping_rows(mut self) -> Self {
        self.rows = Some(Vec::new());
        self.costs_kept = usize::MAX;
        self
    }

    /// The tracker of a whole recording held in memory: its states, then its commands.
    pub fn replay(rec: &Recording, p: &SummaryParams) -> Self {
        let mut m = Self::new(*p).keeping_rows();
        for s in &rec.states {
            m.state(s, rec);
        }
        for t in &rec.torques {
            m.torque(t, rec);
        }
        m.finish(rec);
        m
    }

    /// An accepted state sample (already checked into `rec`).
    pub fn state(&mut self, s: &StateSample, rec: &Recording) {
        let Some(start) = rec.motion_start_ns else {
            return;
        };
        self.start_ns.get_or_insert(start);
        if self.end_ns.is_some() || s.sampled_ns < start {
            return;
        }
        let p = &self.p;
        let t = since_s(s.sampled_ns, start);
        let xbar = p.target.eval(t);
        let w = (0..4)
            .map(|i| p.q_diag[i] * (s.state[i] - xbar[i]).powi(2))
            .sum::<f64>()
            + p.r * s.applied_torque_nm.powi(2);
        if let Some((t0, w0)) = self.previous {
            // J = ½∫(YᵀQY + R u²)dt, trapezoid between consecutive samples.
            self.cost_j += 0.5 * (t - t0) * 0.5 * (w0 + w);
        }
        self.previous = Some((t, w));
        self.states += 1;
        self.phi_max_rad = self.phi_max_rad.max(s.state[sx::PHI].abs());
        if self.x_peak.is_none_or(|(_, x)| s.state[sx::X] > x) {
            self.x_peak = Some((t, s.state[sx::X]));
        }
        self.last = Some((t, *s));
        self.chatter_phi_dot.push(s.state[sx::PHI_DOT]);
        self.chatter_x_dot.push(s.state[sx::X_DOT]);
        if self.costs.len() >= self.costs_kept {
            self.costs.pop_front();
            self.costs_trimmed = true;
        }
        self.costs.push_back((s.sampled_ns, self.cost_j));
        if s.flags & STATE_FELL != 0 && self.fell_state_s.is_none() {
            self.fell_state_s = Some(t);
        }
        if s.flags & (STATE_FELL | STATE_FINISHED) != 0 {
            self.end_ns = Some(s.sampled_ns);
        }
        self.newest_state_ns = Some(s.sampled_ns);
        self.commit(rec, Commit::Wait);
    }

    /// An accepted torque command (already checked into `rec`).
    pub fn torque(&mut self, t: &TorqueSample, rec: &Recording) {
        if self.pending.len() == PENDING_COMMANDS {
            // The state stream stalled: count the oldest without waiting for its state.
            self.commit_front(rec, Commit::Now);
        }
        self.pending.push_back(*t);
        self.commit(rec, Commit::Wait);
    }

    /// The run is over: every command still held is counted or dropped. In a run stopped without
    /// an end flag, one computed from a state after the last recorded one (the monitor stopped
    /// recording a few periods before the controller stopped) is outside the recorded span the
    /// steps are counted over, as the lockstep twin's are.
    pub fn finish(&mut self, rec: &Recording) {
        self.commit(rec, Commit::Finish);
    }

    fn commit(&mut self, rec: &Recording, how: Commit) {
        while !self.pending.is_empty() {
            if !self.commit_front(rec, how) {
                break;
            }
        }
    }

    /// Counts or drops the oldest held command; false when it has to wait for the state stream.
    fn commit_front(&mut self, rec: &Recording, how: Commit) -> bool {
        let Some(t) = self.pending.front().copied() else {
            return false;
        };
        let Some(start) = self.start_ns.or(rec.motion_start_ns) else {
            if how != Commit::Wait {
                self.pending.pop_front();
            }
            return how != Commit::Wait;
        };
        let counts = match self.end_ns {
            _ if t.issued_ns < start => false,
            Some(end) => t.issued_ns <= end,
            None if self.newest_state_ns.is_some_and(|n| n >= t.issued_ns) => true,
            None => match how {
                Commit::Wait => return false,
                Commit::Now => true,
                Commit::Finish => self.newest_state_ns.is_some_and(|n| t.state_sampled_ns <= n),
            },
        };
        self.pending.pop_front();
        if counts {
            self.count(&t, start, rec);
        }
        true
    }

    /// A command of the motion: a step, and a row of the plot.
    fn count(&mut self, t: &TorqueSample, start: TimeNs, rec: &Recording) {
        self.steps += 1;
        if t.torque_nm.abs() >= self.p.torque_limit_nm {
            self.saturated_steps += 1;
        }
        self.u_max_abs_nm = self.u_max_abs_nm.max(t.torque_nm.abs());
        let t_s = since_s(t.issued_ns, start);
        let state = rec
            .states
            .binary_search_by_key(&t.state_seq, |s| s.seq)
            .map_or([f64::NAN; 4], |i| rec.states[i].state);
        let upto = self.costs.partition_point(|(at, _)| *at <= t.issued_ns);
        let cost_j = match upto {
            0 if self.costs_trimmed => self.costs.front().map_or(0.0, |c| c.1),
            0 => 0.0,
            n => self.costs[n - 1].1,
        };
        let row = SimRow {
            t_s,
            state,
            x_target_m: self.p.target.eval(t_s)[sx::X],
            u0: t.u0_nm,
            u1: t.u1_nm,
            u: t.torque_nm,
            s: t.s,
            cost_j,
        };
        self.plot.push(&row);
        if let Some(rows) = self.rows.as_mut() {
            rows.push(row);
        }
    }

    /// Motion states analysed so far.
    pub fn motion_states(&self) -> u64 {
        self.states
    }

    /// The plot rows, when kept ([`Self::keeping_rows`]).
    pub fn rows(&self) -> Option<&[SimRow]> {
        self.rows.as_deref()
    }

    /// The run plot's panels.
    pub fn panels(&self) -> Vec<Panel> {
        self.plot.panels()
    }

    /// `sim`'s summary keys of the motion so far.
    pub fn motion_summary(&self, rec: &Recording) -> SimSummary {
        let fell_at_s = match (rec.fell_event_ns, rec.motion_start_ns) {
            (Some(e), Some(start)) => Some(since_s(e, start)),
            _ => self.fell_state_s,
        };
        let (t_x_peak_s, x_peak_m) = self.x_peak.unwrap_or((0.0, 0.0));
        let controller = rec.controller_stats.best();
        SimSummary {
            phi_max_rad: self.phi_max_rad,
            x_peak_m,
            t_x_peak_s,
            x_final_m: self.last.map_or(0.0, |(_, s)| s.state[sx::X]),
            cost_j: if self.states > 0 { self.cost_j } else { 0.0 },
            fell: rec.fell_event_ns.is_some() || self.fell_state_s.is_some(),
            fell_at_s,
            duration_s: self.last.map_or(0.0, |(t, _)| t),
            steps: self.steps,
            plant_steps: rec.plant_stats.best().map_or(0, |st| st.cycles),
            saturated_steps: self.saturated_steps,
            u_max_abs_nm: self.u_max_abs_nm,
            chatter_phi_dot_rad_s: self.chatter_phi_dot.index(),
            chatter_x_dot_m_s: self.chatter_x_dot.index(),
            rejected_measurements: controller.map_or(rec.state_counts.rejected, |st| st.rejected_samples),
        }
    }
}

/// How [`MotionTracker::commit`] treats a command whose span is not known yet.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Commit {
    /// Wait for a state at or after its issue time.
    Wait,
    /// Count it now (the state stream stalled).
    Now,
    /// The run is over: computed from a state after the last one recorded, it is outside the span.
    Finish,
}

/// The run plot's series (`report::run_panels`' six panels) as min/max envelopes.
#[derive(Clone, Debug)]
struct RunPlot {
    /// φ, x, x̄, φ̇, ẋ, u, u0, s.
    series: [Envelope; 8],
}

impl RunPlot {
    fn new() -> Self {
        Self {
            series: std::array::from_fn(|_| Envelope::new(RUN_PLOT_BUCKETS, 1e-3)),
        }
    }

    fn push(&mut self, r: &SimRow) {
        let values = [
            r.state[sx::PHI],
            r.state[sx::X],
            r.x_target_m,
            r.state[sx::PHI_DOT],
            r.state[sx::X_DOT],
            r.u,
            r.u0,
            r.s,
        ];
        for (e, v) in self.series.iter_mut().zip(values) {
            e.push(r.t_s, v);
        }
    }

    fn panels(&self) -> Vec<Panel> {
        let s = |i: usize, label: &str| Series::new(label, self.series[i].points());
        let t = "t [s]";
        vec![
            Panel::new("Tilt angle φ", t, "φ [rad]").with_series(s(0, "φ")),
            Panel::new("Displacement x and target", t, "x [m]")
                .with_series(s(1, "x"))
                .with_series(s(2, "target")),
            Panel::new("Tilt rate dφ/dt", t, "dφ/dt [rad/s]").with_series(s(3, "dφ/dt")),
            Panel::new("Velocity dx/dt", t, "dx/dt [m/s]").with_series(s(4, "dx/dt")),
            Panel::new("Torque command", t, "u [N·m]")
                .with_series(s(5, "u = u0 + u1"))
                .with_series(s(6, "u0 (optimal)")),
            Panel::new("Sliding functional s (eq. 17)", t, "s").with_series(s(7, "s")),
        ]
    }
}

/// The summary of a run: the motion (`sim`'s keys, from `motion`), the timing reports, the
/// events and the counters of `rec`.
///
/// `rejected_measurements` is the controller's count of rejected state samples (the monitor's
/// own count when no controller report arrived).
pub fn summarize(rec: &Recording, motion: &MotionTracker, p: &SummaryParams, outcome: MonitorOutcome) -> RigSummary {
    let controller = rec.controller_stats.best();
    let plant = rec.plant_stats.best();
    let events = rec
        .events
        .iter()
        .filter_map(|e| {
            EventKind::from_code(e.kind).map(|kind| EventRecord {
                kind,
                t_s: rec.motion_start_ns.map(|s| since_s(e.t_ns, s)),
                t_ns: e.t_ns,
                value: e.value.is_finite().then_some(e.value),
                source: Role::from_code(e.source).map_or("unknown", Role::name),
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
        motion: motion.motion_summary(rec),
        motion_start_ns: rec.motion_start_ns,
        timing: TimingPair {
            controller: controller.map(|st| TimingReport::of(Role::Controller, &st)),
            plant: plant.map(|st| TimingReport::of(Role::Plant, &st)),
        },
        cpu: CpuPerProcess {
            controller: controller.as_ref().and_then(CpuFigures::of_report),
            plant: plant.as_ref().and_then(CpuFigures::of_report),
            monitor: None,
        },
        events,
        events_not_listed: rec.events_not_listed,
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
            foreign: rec.foreign_samples,
        },
        interrupted: outcome == MonitorOutcome::Interrupted,
        sensor_to_actuation_beyond_tau_ns: beyond,
        recording_error: None,
    }
}

/// The rows of `run.png`: one per torque command of the motion, at its issue time, with the state
/// it was computed from (looked up by `state_seq`; NaN when that sample was not received), the
#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::Vector4;
    use twip_monitor::fixtures::{MS, START, state, stats, torque};
    use twip_monitor::ingest::RoleStats;
    use twip_shared_types::payload::RigEvent;

    /// The summary of a recording held whole in memory.
    pub(crate) fn summarized(rec: &Recording, p: &SummaryParams, outcome: MonitorOutcome) -> RigSummary {
        summarize(rec, &MotionTracker::replay(rec, p), p, outcome)
    }

    pub(crate) fn params(target: ExpPoly) -> SummaryParams {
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
        let s = summarized(&rec, &p, MonitorOutcome::Completed);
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
        let j0 = summarized(&rec0, &p, MonitorOutcome::Completed).motion.cost_j;
        assert!((j0 - 0.5 * quad).abs() <= 1e-9 * quad, "{j0}");
        let j_zero_target = summarized(&rec0, &params(ExpPoly::zero(1.0)), MonitorOutcome::Completed)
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
        let s = summarized(&rec, &p, MonitorOutcome::Completed);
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
        let s = summarized(&rec, &p, MonitorOutcome::Completed);
        assert!(s.motion.fell);
        assert_eq!(s.motion.fell_at_s, Some(0.04));
        assert!(
            (s.motion.phi_max_rad - 0.40).abs() < 1e-12,
            "the motion ends at the fall"
        );

        // A Fell event's own time wins over the flagged sample's.
        let e = RigEvent {
            seq: 0,
            t_ns: START + 39_500_000,
            kind: EventKind::Fell as u32,
            source: Role::Plant as u32,
            value: 0.395,
        };
        assert_eq!(rec.on_event(&e).ends_run, Some(MonitorOutcome::Completed));
        let s = summarized(&rec, &p, MonitorOutcome::Completed);
        assert_eq!(s.motion.fell_at_s, Some(0.0395));
        assert_eq!(s.events.len(), 1);
        assert_eq!(s.events[0].kind, EventKind::Fell);
        assert_eq!(s.events[0].value, Some(0.395));

        let mut quiet = Recording::default();
        quiet.on_state(&state(0, 0, [0.0; 4], 0.0, 0));
        assert!(!summarized(&quiet, &p, MonitorOutcome::Interrupted).motion.fell);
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
        let bad_event = RigEvent {
            seq: 0,
            t_ns: START,
            kind: 99,
            source: Role::Plant as u32,
            value: 0.0,
        };
        assert!(!rec.on_event(&bad_event).accepted);

        assert_eq!(rec.states.len(), 2);
        assert_eq!(rec.torques.len(), 1);
        assert_eq!(rec.plant_stats, RoleStats::default());
        let s = summarized(&rec, &p, MonitorOutcome::Interrupted);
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
        let s = summarized(&rec, &p, MonitorOutcome::Completed);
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
        // Stopped without an end flag: commands issued after the last state are outside the span.
        let mut stopped = Recording::default();
        for k in 0..=10 {
            stopped.on_state(&state(k, k * MS, [0.0; 4], 0.0, 0));
        }
        for k in 0..=12 {
            stopped.on_torque(&torque(k, k.min(10), k * MS, 1.0));
        }
        assert_eq!(summarized(&stopped, &p, MonitorOutcome::Interrupted).motion.steps, 11);
        let c = rec.on_stats(&stats(Role::Controller, 3, true));
        assert_eq!(c.final_of, Some(Role::Controller));
        assert!(!c.from_plant);
        rec.on_stats(&stats(Role::Plant, 4, false));
        let s = summarized(&rec, &p, MonitorOutcome::Completed);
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
        // A report sent before the motion started covers no wall time: no CPU figures.
        let mut early = stats(Role::Controller, 0, false);
        early.cpu_wall_ns = 0;
        assert_eq!(CpuFigures::of_report(&early), None);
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
        let tracker = MotionTracker::replay(&rec, &p);
        let rows = tracker.rows().unwrap_or_default();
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
        let total = summarized(&rec, &p, MonitorOutcome::Completed).motion.cost_j;
        assert_eq!(rows[4].cost_j, total);
    }

    use twip_controller::BackAndForthTarget;

    #[test]
    fn the_online_analysis_does_not_depend_on_arrival_order_and_matches_the_batch_formulas() {
        // 20 s at 1 kHz of a chattering motion, received as the rig delivers it (each command
        // right after its state), against the same samples replayed stream by stream.
        let p = params(BackAndForthTarget::paper().state());
        let mut rec = Recording::default();
        let mut live = MotionTracker::new(p).keeping_rows();
        let n = 20_000_u64;
        let phi_dot = |k: u64| 0.3 * (k as f64 * 1e-3).sin() + if k % 4 < 2 { 0.05 } else { -0.05 };
        for k in 0..=n {
            let flags = if k == n { STATE_FINISHED } else { 0 };
            let x = [0.01 * (k as f64 * 1e-3).cos(), phi_dot(k), 1e-4 * k as f64, 0.1];
            let s = state(k, k * MS, x, 2.0, flags);
            assert!(rec.on_state(&s).accepted);
            live.state(&s, &rec);
            let t = torque(k, k, k * MS, if k.is_multiple_of(7) { 50.0 } else { 1.0 });
            assert!(rec.on_torque(&t).accepted);
            live.torque(&t, &rec);
        }
        // A command after the end flag is not a step.
        let late = torque(n + 1, n, (n + 1) * MS, 1.0);
        rec.on_torque(&late);
        live.torque(&late, &rec);
        live.finish(&rec);
        let replayed = MotionTracker::replay(&rec, &p);
        let a = live.motion_summary(&rec);
        let b = replayed.motion_summary(&rec);
        assert_eq!(a, b);
        let (ra, rb) = (live.rows().unwrap_or_default(), replayed.rows().unwrap_or_default());
        assert_eq!(ra.len(), rb.len());
        if let Some(i) = (0..ra.len()).find(|&i| ra[i] != rb[i]) {
            panic!("row {i}: {:?} vs {:?}", ra[i], rb[i]);
        }
        // Command k is issued 50 µs after state k: the one after the end flag (k = n) is no step.
        assert_eq!(a.steps, n);
        assert_eq!(a.saturated_steps, n / 7 + 1);
        // The chattering index against the batch formula on the whole φ̇ series.
        let series: Vec<f64> = (0..=n).map(phi_dot).collect();
        assert_eq!(a.chatter_phi_dot_rad_s, crate::sim::chatter_index(&series, 25));
        assert!((a.x_peak_m - 1e-4 * n as f64).abs() < 1e-12);
        assert!((a.duration_s - 20.0).abs() < 1e-12);
        // The plot: six panels, their series bounded by the envelope's buckets.
        let panels = live.panels();
        assert_eq!(panels.len(), 6);
        assert!(
            panels
                .iter()
                .flat_map(|p| &p.series)
                .all(|s| !s.points.is_empty() && s.points.len() <= 2 * RUN_PLOT_BUCKETS)
        );
    }

    #[test]
    fn events_end_the_run_and_set_the_start() {
        let mut rec = Recording::default();
        let ev = |seq, kind: EventKind, t| RigEvent {
            seq,
            t_ns: t,
            kind: kind as u32,
            source: Role::Plant as u32,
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
        let s = summarized(&rec, &params(ExpPoly::zero(1.0)), MonitorOutcome::Interrupted);
        assert_eq!(s.events.len(), 3);
        assert_eq!(s.events[1].value, None, "a NaN value is kept as null");
        assert_eq!(s.events[2].t_s, Some(0.002));
    }

    #[test]
    fn summary_json_has_the_sim_keys_and_the_rig_keys() {
        let mut rec = Recording::default();
        rec.on_state(&state(0, 0, [0.0; 4], 0.0, 0));
        rec.on_stats(&stats(Role::Plant, 0, true));
        let s = summarized(&rec, &params(ExpPoly::zero(1.0)), MonitorOutcome::PlantLost);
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
            "cpu",
        ] {
            assert!(v.get(key).is_some(), "missing {key}: {v}");
        }
        assert_eq!(v["outcome"], "plant_lost");
        assert_eq!(v["interrupted"], false);
        assert_eq!(v["timing"]["plant"]["role"], "plant");
        assert_eq!(v["timing"]["plant"]["sensor_to_actuation"]["p99_ns"], 10_050_000);
        assert!(v["timing"]["controller"].is_null());
        // CPU: (0.3 + 0.1) s over 2 s of the fixture's report; nothing from the others.
        let cpu = &v["cpu"]["plant"];
        assert_eq!(
            (cpu["user_s"].as_f64(), cpu["system_s"].as_f64()),
            (Some(0.3), Some(0.1))
        );
        assert_eq!(
            (cpu["wall_s"].as_f64(), cpu["cpu_per_s"].as_f64()),
            (Some(2.0), Some(0.2))
        );
        assert_eq!(
            (cpu["voluntary_switches"].as_u64(), cpu["involuntary_switches"].as_u64()),
            (Some(1500), Some(7))
        );
        assert!(v["cpu"]["controller"].is_null() && v["cpu"]["monitor"].is_null());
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
}
