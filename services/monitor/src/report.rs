//! `report.md` (the run beside the lockstep simulation of the same scenario, the timing tables,
//! each process's CPU, what the monitor received, the events), and the files written when the
//! run is over.

use anyhow::Context;
use std::fmt::Write as _;
use std::path::PathBuf;
use twip_config::{LawName, Scenario};
use twip_lockstep::sim::{self, SimSummary};
use twip_lockstep::summary::{CpuFigures, MotionTracker, RigSummary, SummaryParams, summarize};
use twip_lockstep::{live, report};
use twip_monitor::ingest::{MonitorOutcome, Recording, event_name};
use twip_monitor::live::us;
use twip_monitor::record::LATENCY_LABELS;
use twip_runtime::cpu::CpuSpan;
use twip_shared_types::ns_to_seconds;

/// Writes `summary.json`, `report.md` and `run.png` for a finished recording (`motion` its
/// online analysis); returns their paths. `monitor_cpu` is the monitor's own CPU use over the
/// run (None when the motion never started). Every file is attempted; the first failure is
/// returned after the others were written.
pub fn write_outputs(
    scenario: &Scenario,
    rec: &Recording,
    motion: &MotionTracker,
    outcome: MonitorOutcome,
    recording_error: Option<&str>,
    monitor_cpu: Option<CpuSpan>,
) -> anyhow::Result<Vec<PathBuf>> {
    let dir = &scenario.out_dir;
    let params = SummaryParams::from_scenario(scenario);
    let mut summary = summarize(rec, motion, &params, outcome);
    summary.recording_error = recording_error.map(str::to_owned);
    summary.cpu.monitor = monitor_cpu.as_ref().map(CpuFigures::of_span);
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
        let twin = lockstep_twin(scenario, summary.motion.duration_s);
        let lockstep = match scenario.law_name {
            // Its lockstep twin runs the client: `twip-rig sim`, which starts one.
            LawName::External => Err(
                "an external controller's lockstep twin runs its client: `twip-rig sim` with this configuration \
                 (the simulated clock waits for each command)"
                    .to_owned(),
            ),
            // The twin applies the run's live parameter changes at their instants.
            _ if !rec.param_changes.is_empty() => {
                live::run_with_changes(&twin, &timed_changes(rec)).map(|run| run.summary)
            }
            _ => sim::run_metrics(&twin).map_err(|e| e.to_string()),
        };
        let mut text = report_markdown(scenario, &summary, rec, motion, &lockstep);
        param_changes_section(&mut text, rec);
        if scenario.law_name != LawName::Paper {
            paper_law_section(&mut text, scenario, &twin, &lockstep);
        }
        let path = dir.join("report.md");
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
        Ok(path)
    })());

    keep((|| {
        let path = dir.join("run.png");
        twip_monitor::render_png(&path, &motion.panels(), 2, report::PANEL_PX)
            .with_context(|| format!("cannot render {}", path.display()))?;
        Ok(path)
    })());

    match first_error {
        Some(e) => Err(e),
        None => Ok(written),
    }
}

/// The run's live parameter changes as the lockstep twin applies them (a change answered as
/// pending, before the motion started, from the start).
pub fn timed_changes(rec: &Recording) -> Vec<live::TimedChange> {
    let start = rec.motion_start_ns.unwrap_or(0);
    rec.param_changes
        .iter()
        .filter_map(|c| {
            Some(live::TimedChange {
                at_ns: c.effective_ns.saturating_sub(start),
                key: c.key.text()?.to_owned(),
                value: c.new.text()?.to_owned(),
            })
        })
        .collect()
}

/// `report.md`'s section of the run's live parameter changes (none: no section).
fn param_changes_section(o: &mut String, rec: &Recording) {
    if rec.param_changes.is_empty() && rec.param_changes_rejected == 0 {
        return;
    }
    let start = rec.motion_start_ns.unwrap_or(0);
    let _ = writeln!(o, "\n## Live parameter changes\n");
    let _ = writeln!(
        o,
        "Each changed by an operator while the rig ran (`twip-rig param set`, Foxglove's Parameters panel), validated as launch.toml is and in \
         effect from a control period boundary; the lockstep twin above applies the same changes at the same \
         instants.\n"
    );
    let _ = writeln!(
        o,
        "| # | in effect at t [s] | key | old | new | by |\n|---:|---:|---|---|---|---|"
    );
    for c in &rec.param_changes {
        let text = |t: Option<&str>| t.unwrap_or("?").replace('|', "\\|");
        let requester = twip_shared_types::operate::Requester::from_code(c.requester);
        let who = requester.map_or("unknown", |r| r.name());
        // A Foxglove change names its client (the pid is the monitor's).
        let client = match requester {
            Some(twip_shared_types::operate::Requester::Foxglove) => format!(", {}", text(c.origin.text())),
            _ => String::new(),
        };
        let at = if c.effective_ns == 0 {
            "pending".to_owned()
        } else {
            format!("{:.4}", ns_to_seconds(c.effective_ns.saturating_sub(start)))
        };
        let _ = writeln!(
            o,
            "| {} | {at} | `{}` | `{}` | `{}` | {who} (pid {}{client}) |",
            c.seq,
            text(c.key.text()),
            text(c.old.text()),
            text(c.new.text()),
            c.requester_pid
        );
    }
    if rec.param_changes_rejected > 0 {
        let _ = writeln!(
            o,
            "\n{} changes arrived with a key or value that is not text: rejected.",
            rec.param_changes_rejected
        );
    }
}

/// The lockstep run the rig is compared with: the same scenario over the span the rig's motion
/// was recorded (`recorded_s`, rounded up to a control period) when that is shorter than the
/// configured run (stopped early, fell, a fault) or the rig ran until stopped
/// (`rig.duration_s = 0`); over the configured run otherwise. Both columns of the comparison
/// then cover one span: a twin of the full run beside a run stopped at 21 s of 25 compared
/// final x and J of different spans.
pub fn lockstep_twin(scenario: &Scenario, recorded_s: f64) -> Scenario {
    let mut twin = scenario.clone();
    let period = scenario.period_ns.max(1);
    let recorded_ns = twip_shared_types::seconds_to_ns(recorded_s.max(0.0)).div_ceil(period) * period;
    if scenario.until_stopped() || recorded_ns < scenario.duration_ns {
        twin.duration_ns = recorded_ns;
    }
    twin
}

/// The sentence of `report.md` that says which span the rig and its twin cover, and why.
fn span_note(scenario: &Scenario, summary: &RigSummary) -> String {
    let m = &summary.motion;
    let twin_s = ns_to_seconds(lockstep_twin(scenario, m.duration_s).duration_ns);
    if scenario.until_stopped() {
        return format!(
            "The rig ran until stopped: the lockstep twin runs the same scenario for the {twin_s:.3} s the rig's \
             motion was recorded (rounded up to a control period)."
        );
    }
    let configured_s = ns_to_seconds(scenario.duration_ns);
    if twin_s >= configured_s {
        return format!("The rig and the lockstep twin both cover the {configured_s:.3} s configured.");
    }
    let why = match summary.outcome {
        _ if m.fell => "the pendulum fell",
        MonitorOutcome::Interrupted => "the run was interrupted",
        MonitorOutcome::PlantLost => "the plant fell silent",
        MonitorOutcome::RecordingFailed => "the recording failed",
        MonitorOutcome::Completed => "the plant ended the run",
    };
    format!(
        "The rig's motion was recorded for {:.3} s, stopped before the {configured_s:.3} s configured ({why}): the \
         lockstep twin runs the same scenario over the same {twin_s:.3} s (the recorded span rounded up to a control \
         period), so both columns cover one span.",
        m.duration_s
    )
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
    motion: &MotionTracker,
    lockstep: &Result<SimSummary, String>,
) -> String {
    let mut o = String::new();
    let m = &summary.motion;
    let rt = &scenario.realtime;
    let _ = writeln!(o, "# Real-time rig run `{}`\n", rt.rig_name);
    let _ = writeln!(
        o,
        "Outcome: **{}**. Motion recorded for {:.3} s {}{}; τ injected = {} ms, \
         controller period {} ms, state sample period {} ms. Configuration: `{}`.\n",
        summary.outcome.name(),
        m.duration_s,
        if scenario.duration_ns == 0 {
            "(rig.duration_s = 0: until stopped)".to_owned()
        } else {
            format!("of the {:.3} s configured", ns_to_seconds(scenario.duration_ns))
        },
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

    motion_section(&mut o, scenario, summary, motion, lockstep);
    timing_section(&mut o, summary);
    cpu_table(&mut o, summary);
    received_section(&mut o, rec);
    events_section(&mut o, summary);
    o
}

/// "Motion": the rig's figures beside the lockstep twin's.
fn motion_section(
    o: &mut String,
    scenario: &Scenario,
    summary: &RigSummary,
    motion: &MotionTracker,
    lockstep: &Result<SimSummary, String>,
) {
    let m = &summary.motion;
    let _ = writeln!(o, "## Motion: rig vs lockstep simulation\n");
    let _ = writeln!(o, "{}\n", span_note(scenario, summary));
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
                motion.motion_states()
            );
        }
        Err(e) => {
            let _ = writeln!(o, "The lockstep simulation of this scenario failed: {e}\n");
        }
    }
}

/// One cell of a lockstep summary, formatted.
type Cell = fn(&SimSummary) -> String;

/// "Beside the paper's law": a run of another law (`controller.law`) beside the paper's on the
/// same scenario over the same span, in lockstep (the twin's figures repeated for reference).
fn paper_law_section(o: &mut String, scenario: &Scenario, twin: &Scenario, lockstep: &Result<SimSummary, String>) {
    let law = scenario.law_name.as_str();
    let _ = writeln!(
        o,
        "## Beside the paper's law
"
    );
    let paper = twin
        .with_overrides(&["controller.law=\"paper\"".to_string()])
        .map_err(|e| e.to_string())
        .and_then(|s| sim::run_metrics(&s).map_err(|e| e.to_string()));
    let paper = match paper {
        Ok(p) => p,
        Err(e) => {
            let _ = writeln!(o, "The paper's law on this scenario could not be run: {e}\n");
            return;
        }
    };
    let twin_of = |f: Cell| lockstep.as_ref().map_or("—".to_owned(), f);
    let _ = writeln!(
        o,
        "The same scenario and span in lockstep with `controller.law = \"paper\"` (Theorem 1: the predictor and \
         the integral sliding mode), beside this run's law `{law}`.\n"
    );
    let _ = writeln!(o, "| quantity | `{law}`, lockstep | paper's law, lockstep |");
    let _ = writeln!(o, "|---|---:|---:|");
    let rows: [(&str, Cell); 5] = [
        ("φ_max [rad]", |s| format!("{:.5}", s.phi_max_rad)),
        ("travel x_peak [m]", |s| format!("{:.4}", s.x_peak_m)),
        ("J (eq. 21)", |s| format!("{:.3}", s.cost_j)),
        ("chattering of φ̇ [rad/s]", |s| {
            format!("{:.5}", s.chatter_phi_dot_rad_s)
        }),
        ("fell", |s| match s.fell_at_s {
            Some(t) => format!("yes, t = {t:.3} s"),
            None => "no".into(),
        }),
    ];
    for (name, f) in rows {
        let _ = writeln!(o, "| {name} | {} | {} |", twin_of(f), f(&paper));
    }
    o.push('\n');
}

/// A process's cycle split into its stages: p50, p99, max, mean, and the mean's share of the
/// cycle (the stages add up to the cycle, wake-up to wake-up; the last one is idle time).
fn stage_table(o: &mut String, stages: &twip_lockstep::summary::StageTimes) {
    let Some(set) = stages.set else {
        return;
    };
    let cycle: f64 = stages.rows().map(|(_, l)| l.mean_ns).sum();
    let _ = writeln!(
        o,
        "Stages of a {} cycle (from one wake-up to the next; the stages add up to it):\n",
        set.process()
    );
    let _ = writeln!(
        o,
        "| stage | count | p50 [µs] | p99 [µs] | max [µs] | mean [µs] | share of the cycle |"
    );
    let _ = writeln!(o, "|---|---:|---:|---:|---:|---:|---:|");
    for (name, l) in stages.rows() {
        let share = if cycle > 0.0 {
            format!("{:.1} %", 100.0 * l.mean_ns / cycle)
        } else {
            "—".into()
        };
        let _ = writeln!(
            o,
            "| {name} | {} | {} | {} | {} | {} | {share} |",
            l.count,
            us(l.p50_ns),
            us(l.p99_ns),
            us(l.max_ns),
            us_f(l.mean_ns)
        );
    }
    o.push('\n');
}

/// "Timing": each process's latency table and counters, and sensor-to-actuation beyond τ.
fn timing_section(o: &mut String, summary: &RigSummary) {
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
            &t.external_latency,
        ];
        // The external controller's row only where one ran (`controller.law = "external"`).
        let external = t.external_latency.count > 0 || t.external_missed > 0;
        for (label, l) in LATENCY_LABELS.iter().zip(all) {
            if std::ptr::eq(l, &t.external_latency) && !external {
                continue;
            }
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
        stage_table(o, &t.stages);
        if external {
            let _ = writeln!(
                o,
                "External controller (`controller.law = \"external\"`; its row above runs from the state sent to its \
                 accepted command received): {} commands passed on, late commands: {} of {} periods, rejected {}, \
                 periods without a command {}.\n",
                t.external_accepted,
                t.external_late,
                t.cycles + t.skipped_cycles,
                t.external_rejected,
                t.external_missed
            );
        }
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
}

/// "What the monitor received": per stream, what arrived and what was rejected.
fn received_section(o: &mut String, rec: &Recording) {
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
}

/// "Events": every event of the run.
fn events_section(o: &mut String, summary: &RigSummary) {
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
}

/// The "CPU" section: each process's CPU time since the motion started, per second of run.
fn cpu_table(o: &mut String, summary: &RigSummary) {
    let _ = writeln!(o, "## CPU\n");
    let _ = writeln!(
        o,
        "Each process's CPU time (getrusage, all its threads) from the motion start to its final report (the \
         monitor: to the end of its recording). CPU per s = (user + system) / wall: 1.00 is one core kept busy \
         throughout.\n"
    );
    let _ = writeln!(
        o,
        "| process | user [s] | system [s] | wall [s] | CPU per s | voluntary switches | involuntary switches |"
    );
    let _ = writeln!(o, "|---|---:|---:|---:|---:|---:|---:|");
    let c = &summary.cpu;
    for (name, figures) in [
        ("controller", &c.controller),
        ("plant", &c.plant),
        ("monitor", &c.monitor),
    ] {
        match figures {
            Some(f) => {
                let _ = writeln!(
                    o,
                    "| {name} | {:.3} | {:.3} | {:.3} | {} | {} | {} |",
                    f.user_s,
                    f.system_s,
                    f.wall_s,
                    f.cpu_per_s.map_or("—".into(), |r| format!("{r:.3}")),
                    f.voluntary_switches,
                    f.involuntary_switches
                );
            }
            None => {
                let _ = writeln!(o, "| {name} | — | — | — | — | — | — |");
            }
        }
    }
    let _ = writeln!(o);
}

#[cfg(test)]
mod tests {
    use super::*;
    use twip_monitor::fixtures::{MS, state, stats};
    use twip_shared_types::payload::Role;

    /// A baseline law's report runs the paper's law on the same span: its J is the paper
    /// scenario's own lockstep J (an independent run of `sim::run_metrics`), not the baseline's.
    #[test]
    fn a_baseline_run_is_reported_beside_the_papers_law() {
        let sets = ["controller.law=\"lqr\"".to_string(), "rig.duration_s=1".to_string()];
        let scenario = Scenario::paper().with_overrides(&sets).unwrap();
        let lqr = sim::run_metrics(&scenario).unwrap();
        let paper = sim::run_metrics(&Scenario::paper().with_overrides(&sets[1..]).unwrap()).unwrap();
        assert_ne!(lqr.cost_j, paper.cost_j, "two laws, two runs");
        let mut text = String::new();
        paper_law_section(&mut text, &scenario, &scenario, &Ok(lqr.clone()));
        let row = format!("| J (eq. 21) | {:.3} | {:.3} |", lqr.cost_j, paper.cost_j);
        assert!(text.contains(&row), "{row:?} not in:\n{text}");
        assert!(text.contains("`lqr`, lockstep"));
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
        let tracker = MotionTracker::replay(&rec, &p);
        let s = summarize(&rec, &tracker, &p, MonitorOutcome::Completed);
        let lockstep = SimSummary {
            x_peak_m: 2.0,
            ..s.motion.clone()
        };
        let text = report_markdown(&scenario, &s, &rec, &tracker, &Ok(lockstep));
        for needle in [
            "CLOCK_MONOTONIC",
            "HDR",
            "| travel x_peak [m] | 1.0000 | 2.0000 | -50.00 % |",
            "| sensor-to-actuation | 1000 | 1.0 | 10000.5 |",
            "### Plant\n\nNo timing report arrived.",
            "| state | 101 | 0 | 0 | 0 |",
            "| controller | 0.300 | 0.100 | 2.000 | 0.200 | 1500 | 7 |",
            "| plant | — | — | — | — | — | — |",
        ] {
            assert!(text.contains(needle), "{needle:?} not in:\n{text}");
        }
        let failed = report_markdown(&scenario, &s, &rec, &tracker, &Err("no design".into()));
        assert!(failed.contains("failed: no design"));
        // 0.1 s recorded of the 25 s configured, completed by the plant: one span, said so.
        assert!(
            text.contains("recorded for 0.100 s, stopped before the 25.000 s configured (the plant ended the run)"),
            "{text}"
        );
        assert!(text.contains("over the same 0.100 s"), "{text}");
    }

    #[test]
    fn the_report_has_a_stage_table_per_process() {
        let scenario = Scenario::paper();
        let p = SummaryParams::from_scenario(&scenario);
        let mut rec = Recording::default();
        rec.on_state(&state(0, 0, [0.001, 0.0, 0.0, 0.0], 1.0, 0));
        rec.on_stats(&twip_monitor::fixtures::stats_with_stages(Role::Controller, 0, true));
        rec.on_stats(&twip_monitor::fixtures::stats_with_stages(Role::Plant, 0, true));
        let tracker = MotionTracker::replay(&rec, &p);
        let s = summarize(&rec, &tracker, &p, MonitorOutcome::Completed);
        let text = report_markdown(&scenario, &s, &rec, &tracker, &Err("no design".into()));
        // The fixture: stage i at (i + 1)·10 µs, the idle stage the rest of 1 ms; 1000 cycles.
        for needle in [
            "Stages of a controller cycle",
            "| wait | 1000 | 10.0 | 12.0 | 14.0 | 10.0 | 1.0 % |",
            "| book | 1000 | 40.0 | 42.0 | 44.0 | 40.0 | 4.0 % |",
            "| idle | 1000 | 900.0 | 902.0 | 904.0 | 900.0 | 90.0 % |",
            "Stages of a plant cycle",
            "| lookahead | 1000 | 40.0 |",
            "| idle | 1000 | 850.0 |",
        ] {
            assert!(text.contains(needle), "{needle:?} not in:\n{text}");
        }
        let json = serde_json::to_value(&s).unwrap();
        let stages = &json["timing"]["controller"]["stages"];
        assert_eq!(stages[1]["stage"], "compute");
        assert_eq!(stages[1]["p50_ns"], 20_000);
        assert_eq!(stages[4]["count"], 1000);
        assert_eq!(json["timing"]["plant"]["stages"].as_array().map(Vec::len), Some(6));
    }

    #[test]
    fn the_twin_covers_the_span_the_rig_recorded() {
        let paper = Scenario::paper();
        assert_eq!(paper.duration_ns, 25_000_000_000);
        let twin_ns = |scenario: &Scenario, recorded_s: f64| lockstep_twin(scenario, recorded_s).duration_ns;
        // Stopped (or fallen) at 21 s of 25: the recorded span, rounded up to the 1 ms period.
        assert_eq!(twin_ns(&paper, 21.0), 21_000_000_000);
        assert_eq!(twin_ns(&paper, 20.9934), 20_994_000_000);
        // The whole run recorded: the configured run, never longer.
        assert_eq!(twin_ns(&paper, 25.0), 25_000_000_000);
        assert_eq!(twin_ns(&paper, 25.0004), 25_000_000_000);
        // Until stopped: as long as it ran; nothing recorded, nothing run.
        let mut until_stopped = paper.clone();
        until_stopped.duration_ns = 0;
        assert_eq!(twin_ns(&until_stopped, 12.3451), 12_346_000_000);
        assert_eq!(twin_ns(&until_stopped, 0.0), 0);
        assert_eq!(twin_ns(&paper, f64::NAN), 0, "a span that is no number runs nothing");
    }
}
