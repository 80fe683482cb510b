//! What the monitor receives, checked: the [`Recording`] of a run and the [`Lifecycle`] that
//! decides when it is over.
//!
//! Everything received is checked before it is used: sequence gaps and reordering are counted
//! ([`SequenceTracker`]), samples with NaN or infinite values and undecodable codes are rejected
//! and counted; nothing received can make the monitor panic. Pure: times are passed in.
//!
//! The run ends (see [`Lifecycle`]) when the plant says so — a state sample flagged
//! [`STATE_FINISHED`] or [`STATE_FELL`], or a `Finished`, `Fell` or `Stopped` event — and the final
//! timing reports of controller and plant have arrived (or [`FINAL_STATS_WAIT_NS`] passed); when
//! the stop request is set (Ctrl-C); or when the plant falls silent for [`PLANT_SILENCE_NS`].

use serde::Serialize;
use std::collections::VecDeque;
use twip_shared_types::TimeNs;
use twip_shared_types::check::{SequenceTracker, all_finite};
use twip_shared_types::payload::{
    EventKind, Heartbeat, LatencySummary, Phase, RigEvent, Role, STATE_FELL, STATE_FINISHED, StageSet, StateSample,
    TimingStats, TorqueSample,
};

/// Once the plant was heard, this long without a state sample or plant heartbeat means it is lost, ns.
pub const PLANT_SILENCE_NS: u64 = 2_000_000_000;
/// After the run's end, how long the monitor waits for the final timing reports, ns.
pub const FINAL_STATS_WAIT_NS: u64 = 2_000_000_000;
/// After `stop` is set, how long the monitor keeps recording to catch the peers' final reports, ns.
pub const STOP_GRACE_NS: u64 = 300_000_000;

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
    /// A recording could not be written (disk full, ...): the rig was told to stop, the files
    /// were closed with what they hold.
    RecordingFailed,
}

impl MonitorOutcome {
    /// Lower-case name, as in `summary.json`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Completed => "completed",
            Self::Interrupted => "interrupted",
            Self::PlantLost => "plant_lost",
            Self::RecordingFailed => "recording_failed",
        }
    }
}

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

/// The newest accepted samples are kept this long (by their own time stamps), ns: the live
/// view's longest window and a margin. Older ones live only in the files.
pub const RECENT_SPAN_NS: TimeNs = 130_000_000_000;
/// At most this many state samples and as many commands are kept, whatever their rate.
pub const RECENT_MAX_SAMPLES: usize = 1 << 18;
/// The events listed in the summary: the first this many of the run (all are in the files).
pub const LISTED_EVENTS: usize = 10_000;

/// Live parameter changes kept in the recording for the report.
pub const LISTED_PARAM_CHANGES: usize = 256;
/// The newest events kept for the live view.
pub const RECENT_EVENTS: usize = 256;

/// Everything the monitor received, checked, in memory that does not grow with the run: the
/// counters, the newest samples (the live view's window), the first events (the summary's list)
/// and the newest events. Every sample is in the files; the summary and plot are built online.
#[derive(Clone, Debug, Default)]
pub struct Recording {
    /// The newest accepted state samples ([`RECENT_SPAN_NS`]), in sequence order.
    pub states: VecDeque<StateSample>,
    /// The newest accepted torque commands ([`RECENT_SPAN_NS`]), in sequence order.
    pub torques: VecDeque<TorqueSample>,
    /// The first [`LISTED_EVENTS`] accepted events of every service, in arrival order.
    pub events: Vec<RigEvent>,
    /// The newest [`RECENT_EVENTS`] accepted events, in arrival order.
    pub recent_events: VecDeque<RigEvent>,
    /// Accepted events beyond [`LISTED_EVENTS`] (in the files, not in the list).
    pub events_not_listed: u64,
    /// The first [`LISTED_PARAM_CHANGES`] live parameter changes, in arrival order (the rest are
    /// in `run.mcap` only).
    pub param_changes: Vec<twip_shared_types::operate::ParamChange>,
    /// Changes received with a key or value that is not text (rejected).
    pub param_changes_rejected: u64,
    /// The time of the plant's first `Fell` event, CLOCK_MONOTONIC ns.
    pub fell_event_ns: Option<TimeNs>,
    /// Samples rejected because their publisher does not hold the role that sends the stream.
    pub foreign_samples: u64,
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
    /// Per source role code: each service numbers its own events.
    event_seq: [SequenceTracker; 5],
    controller_stats_seq: SequenceTracker,
    plant_stats_seq: SequenceTracker,
}

/// Appends `x` to `window` and drops what is older than [`RECENT_SPAN_NS`] before it (by `t_ns`)
/// or beyond [`RECENT_MAX_SAMPLES`].
fn push_recent<T>(window: &mut VecDeque<T>, x: T, t_ns: impl Fn(&T) -> TimeNs) {
    let newest = t_ns(&x);
    window.push_back(x);
    while window.len() > RECENT_MAX_SAMPLES
        || window
            .front()
            .is_some_and(|f| newest.saturating_sub(t_ns(f)) > RECENT_SPAN_NS)
    {
        window.pop_front();
    }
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

/// Checks a timing report's stages as another process's values: a known stage set with its
/// number of stages (or none at all), every stage's mean and deviation finite and
/// non-negative, its percentiles in order within min..=max, all stages counting the same
/// cycles and no more than the report's; the unused slots empty. The error names the field.
pub fn check_stages(st: &TimingStats) -> Result<(), String> {
    let used = match StageSet::from_code(st.stage_set) {
        None if st.stage_set != 0 => {
            return Err(format!("stage_set = {} is not a known stage set (0..=3)", st.stage_set));
        }
        None => 0,
        Some(set) => set.names().len(),
    };
    if st.stage_count as usize != used {
        return Err(format!(
            "stage_count = {} but stage set {} has {used} stages",
            st.stage_count, st.stage_set
        ));
    }
    let count = st.stages.first().map_or(0, |l| l.count);
    for (i, l) in st.stages.iter().enumerate() {
        let field = format!("stages[{i}]");
        if i >= used {
            if *l != LatencySummary::default() {
                return Err(format!("{field} is beyond the {used} stages of the set but not empty"));
            }
            continue;
        }
        for (name, v) in [("mean_ns", l.mean_ns), ("stddev_ns", l.stddev_ns)] {
            if !v.is_finite() || v < 0.0 {
                return Err(format!("{field}.{name} = {v}: expected a finite value >= 0"));
            }
        }
        if l.count != count {
            return Err(format!(
                "{field}.count = {} but stages[0].count = {count}: every stage counts every cycle",
                l.count
            ));
        }
        let order = [l.min_ns, l.p50_ns, l.p90_ns, l.p99_ns, l.p999_ns, l.max_ns];
        if l.count > 0 && order.windows(2).any(|w| w[0] > w[1]) {
            return Err(format!(
                "{field}: min, p50, p90, p99, p99.9, max are not in order: {order:?}"
            ));
        }
    }
    if count > st.cycles {
        return Err(format!("stages count {count} cycles, the report {}", st.cycles));
    }
    Ok(())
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
            push_recent(&mut self.states, *s, |x| x.sampled_ns);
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
            push_recent(&mut self.torques, *t, |x| x.issued_ns);
        }
        Ingest {
            accepted,
            ..Ingest::default()
        }
    }

    /// A live parameter change from the controller: kept when its texts decode.
    pub fn on_param_change(&mut self, c: &twip_shared_types::operate::ParamChange) -> bool {
        let decodes = c.key.text().is_some() && c.old.text().is_some() && c.new.text().is_some();
        if !decodes {
            self.param_changes_rejected += 1;
        } else if self.param_changes.len() < LISTED_PARAM_CHANGES {
            self.param_changes.push(*c);
        }
        decodes
    }

    /// A plant event arrived. Its value may be non-finite (a rejected torque) and is kept.
    pub fn on_event(&mut self, e: &RigEvent) -> Ingest {
        self.event_counts.received += 1;
        let from_plant = e.source == Role::Plant as u32;
        let (Some(kind), Some(source)) = (EventKind::from_code(e.kind), Role::from_code(e.source)) else {
            self.event_counts.rejected += 1;
            return Ingest {
                from_plant,
                ..Ingest::default()
            };
        };
        let in_order = self.event_seq[source as usize].accept(e.seq);
        self.event_counts.sequence_gaps = self.event_seq.iter().map(|t| t.gaps).sum();
        self.event_counts.reordered = self.event_seq.iter().map(|t| t.reordered).sum();
        let mut out = Ingest {
            accepted: in_order,
            from_plant,
            ..Ingest::default()
        };
        if in_order {
            if self.events.len() < LISTED_EVENTS {
                self.events.push(*e);
            } else {
                self.events_not_listed += 1;
            }
            if self.recent_events.len() == RECENT_EVENTS {
                self.recent_events.pop_front();
            }
            self.recent_events.push_back(*e);
            if !from_plant {
                return out; // only the plant's events start and end the motion
            }
            match kind {
                EventKind::MotionStarted if self.motion_start_ns.is_none() && e.t_ns != 0 => {
                    self.motion_start_ns = Some(e.t_ns);
                }
                EventKind::Fell => {
                    self.fell_event_ns.get_or_insert(e.t_ns);
                    out.ends_run = Some(MonitorOutcome::Completed);
                }
                EventKind::Finished => out.ends_run = Some(MonitorOutcome::Completed),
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
            &st.external_latency,
        ]
        .into_iter()
        .all(latency_finite);
        let finite = finite && check_stages(st).is_ok();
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

    /// Events accepted so far (listed or not).
    pub fn events_accepted(&self) -> u64 {
        self.events.len() as u64 + self.events_not_listed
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

/// Seconds from `start_ns` to `t_ns` (negative before it).
pub fn since_s(t_ns: TimeNs, start_ns: TimeNs) -> f64 {
    (i128::from(t_ns) - i128::from(start_ns)) as f64 / 1e9
}

/// Lower-case name of an event kind (as in `summary.json`).
pub fn event_name(kind: EventKind) -> &'static str {
    kind.name()
}

/// Lower-case name of a heartbeat phase.
pub fn phase_name(phase: Phase) -> &'static str {
    match phase {
        Phase::Ready => "ready",
        Phase::Running => "running",
        Phase::Finished => "finished",
        Phase::Faulted => "faulted",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_recording_keeps_only_the_newest_window_and_the_first_events() {
        use crate::fixtures::{MS, state, torque};
        let mut rec = Recording::default();
        // 200 s at 1 kHz: only the newest RECENT_SPAN_NS stay in memory.
        let n = 200_000_u64;
        for k in 0..n {
            assert!(rec.on_state(&state(k, k * MS, [0.0; 4], 0.0, 0)).accepted);
            assert!(rec.on_torque(&torque(k, k, k * MS, 1.0)).accepted);
        }
        let kept = (RECENT_SPAN_NS / MS + 1) as usize;
        assert_eq!(rec.states.len(), kept);
        assert_eq!(rec.torques.len(), kept);
        assert_eq!(rec.states.front().map(|s| s.seq), Some(n - kept as u64));
        assert_eq!(rec.states.back().map(|s| s.seq), Some(n - 1));
        assert_eq!(rec.state_counts.received, n);
        for k in 0..(LISTED_EVENTS as u64 + 500) {
            let e = RigEvent {
                seq: k,
                t_ns: k,
                kind: EventKind::SampleRejected as u32,
                source: Role::Plant as u32,
                value: 0.0,
            };
            assert!(rec.on_event(&e).accepted);
        }
        assert_eq!(rec.events.len(), LISTED_EVENTS);
        assert_eq!(rec.events_not_listed, 500);
        assert_eq!(rec.events_accepted(), LISTED_EVENTS as u64 + 500);
        assert_eq!(rec.recent_events.len(), RECENT_EVENTS);
        assert_eq!(
            rec.recent_events.back().map(|e| e.seq),
            Some(LISTED_EVENTS as u64 + 499)
        );
    }

    #[test]
    fn hostile_stage_statistics_are_refused_and_honest_ones_kept() {
        use crate::fixtures::{stats, stats_with_stages};
        let good = stats_with_stages(Role::Controller, 0, false);
        assert_eq!(check_stages(&good), Ok(()));
        assert_eq!(
            check_stages(&stats(Role::Plant, 0, false)),
            Ok(()),
            "a report without stages"
        );
        type Spoil = fn(&mut TimingStats);
        let cases: [(&str, Spoil, &str); 8] = [
            (
                "NaN mean",
                |s| s.stages[1].mean_ns = f64::NAN,
                "stages[1].mean_ns = NaN",
            ),
            (
                "negative deviation",
                |s| s.stages[2].stddev_ns = -1.0,
                "stages[2].stddev_ns = -1",
            ),
            (
                "infinite mean",
                |s| s.stages[0].mean_ns = f64::INFINITY,
                "stages[0].mean_ns = inf",
            ),
            ("count mismatch", |s| s.stages[3].count += 1, "stages[3].count"),
            (
                "more than the cycles",
                |s| {
                    for l in &mut s.stages[..5] {
                        l.count = 2_000;
                    }
                },
                "the report 1000",
            ),
            ("percentiles out of order", |s| s.stages[1].p99_ns = 1, "not in order"),
            ("unknown set", |s| s.stage_set = 9, "stage_set = 9"),
            ("slot beyond the set", |s| s.stages[6].count = 1, "stages[6]"),
        ];
        for (what, spoil, words) in cases {
            let mut bad = good;
            spoil(&mut bad);
            let e = check_stages(&bad).expect_err(what);
            assert!(e.contains(words), "{what}: {e:?} lacks {words:?}");
            let mut rec = Recording::default();
            assert!(!rec.on_stats(&bad).accepted, "{what}");
            assert_eq!(
                (rec.stats_counts.rejected, rec.controller_stats.latest),
                (1, None),
                "{what}"
            );
        }
        let mut rec = Recording::default();
        assert!(rec.on_stats(&good).accepted);
        assert_eq!(rec.controller_stats.latest.map(|s| s.stages[1]), Some(good.stages[1]));
    }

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
}
