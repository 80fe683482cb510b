//! The live view's text: a dashboard of the newest values (on a terminal) and a log line (when
//! the output is not one), both pure functions of the [`Recording`].

use crate::ingest::{Recording, event_name, phase_name, since_s};
use twip_shared_types::payload::{EventKind, LatencySummary, Phase, TimingStats, TorqueSample};
use twip_shared_types::{TimeNs, state as sx};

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
pub const DASHBOARD_COLUMNS: usize = 79;

/// The dashboard's lines, each at most [`DASHBOARD_COLUMNS`] characters.
pub fn dashboard(rec: &Recording, rig_name: &str, duration_s: f64, phase: Phase, now: TimeNs) -> Vec<String> {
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
pub fn log_line(rec: &Recording, phase: Phase, now: TimeNs) -> String {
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
    use crate::fixtures::{MS, START, state, stats, torque};
    use twip_shared_types::payload::{PlantEvent, Role};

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
                source: Role::Plant as u32,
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
}
