//! The summary of a real-time run (`summary.json`) and the rows of its plot (`run.png`), from the
//! checked [`Recording`]: pure functions.
//!
//! The motion part carries the keys of the lockstep simulation's summary ([`SimSummary`]), so the
//! two are compared key by key; it lives beside the lockstep code that defines them.

use crate::config::Scenario;
use crate::sim::{CHATTER_HALF_WINDOW_NS, SimRow, SimSummary, chatter_index};
use serde::Serialize;
use twip_controller::exp_poly::ExpPoly;
use twip_monitor::ingest::{MonitorOutcome, Recording, since_s};
use twip_runtime::cpu::{CpuSpan, CpuUsage};
use twip_shared_types::payload::{
    EventKind, LatencySummary, Role, STATE_FELL, STATE_FINISHED, StateSample, TimingStats, TorqueSample,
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
    /// Why the recording stopped early: the file and the OS error (null when it did not).
    pub recording_error: Option<String>,
}

/// The part of a recording the motion analysis uses.
pub(crate) struct Motion<'a> {
    start_ns: TimeNs,
    /// Accepted states from the start to the first one flagged fell/finished (inclusive).
    pub(crate) states: &'a [StateSample],
    /// J so far at each of `states`.
    cost: Vec<f64>,
    /// Accepted torques issued from the start up to the end sample's instant.
    torques: Vec<&'a TorqueSample>,
}

pub(crate) fn motion<'a>(rec: &'a Recording, p: &SummaryParams) -> Option<Motion<'a>> {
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
        motion,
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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::Vector4;
    use twip_monitor::fixtures::{MS, START, state, stats, torque};
    use twip_monitor::ingest::RoleStats;
    use twip_shared_types::payload::PlantEvent;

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
            source: Role::Plant as u32,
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
            source: Role::Plant as u32,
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
    fn events_end_the_run_and_set_the_start() {
        let mut rec = Recording::default();
        let ev = |seq, kind: EventKind, t| PlantEvent {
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
