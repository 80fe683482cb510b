//! The live view's log line, when the output is not a terminal: the newest values, the loops'
//! lateness, the counters, as a pure function of the [`Recording`] (the terminal view is
//! [`crate::tui`]).

use crate::ingest::{Recording, phase_name, since_s};
use twip_shared_types::payload::{LatencySummary, Phase, TimingStats, TorqueSample};
use twip_shared_types::state as sx;

/// `ns` in µs with one decimal.
pub fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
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
}

impl Snapshot {
    fn of(rec: &Recording) -> Self {
        let last = rec.states.back();
        Self {
            t: last
                .zip(rec.motion_start_ns)
                .map(|(s, start)| since_s(s.sampled_ns, start)),
            x: last.map(|s| s.state),
            torque: rec.torques.back().copied(),
            controller: rec.controller_stats.latest,
            plant: rec.plant_stats.latest,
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

/// The once-a-second log line when stdout is not a terminal.
pub fn log_line(rec: &Recording, phase: Phase) -> String {
    let snap = Snapshot::of(rec);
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
        rec.events_accepted()
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{MS, START, state, stats, torque};
    use twip_shared_types::payload::{EventKind, RigEvent, Role};

    #[test]
    fn the_log_line_shows_the_newest_values_and_no_nan() {
        let empty = Recording::default();
        let mut busy = Recording::default();
        for k in 0..3 {
            busy.on_state(&state(k, k * MS, [-0.123456, -12.3456, -1234.5678, -99.9999], -50.0, 0));
            busy.on_torque(&torque(k, k, k * MS, -50.0));
        }
        busy.on_stats(&stats(Role::Plant, 0, false));
        busy.on_event(&RigEvent {
            seq: 0,
            t_ns: START,
            kind: EventKind::MotionStarted as u32,
            source: Role::Plant as u32,
            value: f64::NAN,
        });
        assert!(!log_line(&empty, Phase::Running).contains("NaN"));
        let line = log_line(&busy, Phase::Running);
        assert!(!line.contains("NaN"), "{line}");
        for needle in [
            "running",
            "φ -0.1235 rad",
            "x -1234.568 m",
            "u -50.00 N·m",
            "plant 8.0/30.0 µs",
            "3 state",
            "1 events",
        ] {
            assert!(line.contains(needle), "{needle:?} not in {line}");
        }
    }
}
