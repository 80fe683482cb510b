//! The monitor's memory and CPU over a long run: a synthetic feed of the rig's streams (state
//! and torque at 1 kHz, timing reports at 4 Hz from controller and plant, heartbeats at 10 Hz
//! from three processes) pushed as fast as it goes through the monitor's ingest and record path
//! ([`Intake`]: checks, CSV and MCAP files) and its online analysis ([`MotionTracker`]), then the
//! end of the run (summary, run plot). The process's resident memory (VmRSS, and the high-water
//! mark VmHWM, from `/proc/self/status`) is read at 10 %, 50 % and 100 % of the run time.
//!
//! The baseline, measured in the same process right after: the same samples kept in memory, as
//! the monitor did before it recorded by streaming.

use anyhow::Context;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;
use twip_config::Scenario;
use twip_lockstep::summary::{MotionTracker, SummaryParams, summarize};
use twip_monitor::ingest::{Lifecycle, MonitorOutcome};
use twip_monitor::intake::Intake;
use twip_monitor::record::Recorder;
use twip_runtime::cpu::CpuClock;
use twip_shared_types::payload::{
    Heartbeat, LatencySummary, Phase, Role, STATE_FINISHED, StateSample, TimingStats, TorqueSample,
};

/// The memory of the process at one point of the run, KiB.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct MemoryPoint {
    /// Share of the run fed so far, %.
    pub at_percent: u32,
    /// Run time fed so far, s.
    pub run_s: f64,
    /// Resident set size, KiB.
    pub vm_rss_kib: u64,
    /// Peak resident set size so far, KiB.
    pub vm_hwm_kib: u64,
}

/// What the monitor benchmark measured.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct MonitorBench {
    /// Run time fed, s.
    pub run_s: f64,
    /// State samples fed (as many torque commands).
    pub samples: u64,
    /// VmRSS before the feed, KiB.
    pub rss_before_kib: u64,
    /// Streaming (the monitor): memory at 10 %, 50 %, 100 % of the run.
    pub streaming: Vec<MemoryPoint>,
    /// VmHWM after the summary and the plot were made, KiB.
    pub streaming_hwm_after_report_kib: u64,
    /// Bytes the recording wrote (CSV and MCAP).
    pub recorded_bytes: u64,
    /// Wall time of the feed, s.
    pub wall_s: f64,
    /// CPU (user + system) of the feed per second of run: the share of one core the monitor's
    /// ingest and recording need at the rig's rates.
    pub cpu_per_s_of_run: f64,
    /// Baseline: the samples kept in memory, VmRSS at the same points.
    pub in_memory: Vec<MemoryPoint>,
}

/// VmRSS and VmHWM of this process, KiB (0 when `/proc` does not tell).
pub fn memory_kib() -> (u64, u64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|rest| rest.trim().trim_end_matches("kB").trim().parse().ok())
            .unwrap_or(0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

const MS: u64 = 1_000_000;
/// The feed's monotonic clock starts here (any non-zero instant).
const T0: u64 = 1_000_000_000_000;

fn state_at(k: u64, end: u64) -> StateSample {
    let t = k as f64 * 1e-3;
    StateSample {
        seq: k,
        sampled_ns: T0 + k * MS,
        sent_ns: T0 + k * MS + 20_000,
        motion_start_ns: T0,
        // A slow back-and-forth with 250 Hz chattering on the rates.
        state: [
            0.02 * (0.5 * t).sin(),
            0.01 * (0.5 * t).cos() + if k % 4 < 2 { 1e-3 } else { -1e-3 },
            0.5 * (0.1 * t).sin(),
            0.05 * (0.1 * t).cos(),
        ],
        applied_torque_nm: 0.3 * (0.5 * t).sin(),
        flags: if k == end { STATE_FINISHED } else { 0 },
        reserved: 0,
        // The command issued 10 ms earlier acts now (a 10 ms input delay).
        acting_issued_ns: (T0 + k * MS).saturating_sub(10 * MS),
        acting_since_ns: T0 + k * MS,
    }
}

fn torque_at(k: u64) -> TorqueSample {
    let t = k as f64 * 1e-3;
    let u = 0.3 * (0.5 * t).sin() + if k.is_multiple_of(2) { 0.05 } else { -0.05 };
    TorqueSample {
        seq: k,
        issued_ns: T0 + k * MS + 50_000,
        acts_at_ns: T0 + k * MS + 10 * MS,
        sent_ns: T0 + k * MS + 60_000,
        state_seq: k,
        state_sampled_ns: T0 + k * MS,
        torque_nm: u,
        u0_nm: 0.3 * (0.5 * t).sin(),
        u1_nm: u - 0.3 * (0.5 * t).sin(),
        s: 1e-3 * (50.0 * t).sin(),
        status: 0,
        reserved: 0,
    }
}

fn stats_at(role: Role, seq: u64, sent_ns: u64) -> TimingStats {
    let l = LatencySummary {
        count: seq * 250,
        min_ns: 2_000,
        p50_ns: 8_000,
        p90_ns: 15_000,
        p99_ns: 30_000,
        p999_ns: 60_000,
        max_ns: 120_000,
        mean_ns: 9_000.0,
        stddev_ns: 4_000.0,
    };
    TimingStats {
        seq,
        sent_ns,
        role: role as u32,
        cycles: seq * 250,
        wake_lateness: l,
        period: l,
        compute: l,
        sample_age: l,
        sensor_to_actuation: l,
        achieved_delay: l,
        ..TimingStats::default()
    }
}

/// Feeds `run_s` seconds of the rig's streams through the monitor's ingest, recording and online
/// analysis into `scratch` (removed after), then the same samples kept in memory.
pub fn run(scenario: &Scenario, scratch: &Path, run_s: u64) -> anyhow::Result<MonitorBench> {
    let dir = scratch.join("monitor-bench");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let n = run_s * 1000;
    let marks = [n / 10, n / 2, n];
    let mut out = MonitorBench {
        run_s: run_s as f64,
        samples: n + 1,
        rss_before_kib: memory_kib().0,
        ..MonitorBench::default()
    };
    let params = SummaryParams::from_scenario(scenario);
    {
        let recorder = Recorder::create(&dir)?;
        let mut intake = Intake::new(recorder, Lifecycle::new(T0, u64::MAX / 4));
        let mut motion = MotionTracker::new(params);
        let cpu = CpuClock::start();
        let (mut stats_seq, mut beat_seq) = (0_u64, 0_u64);
        for k in 0..=n {
            let now = T0 + k * MS + 100_000;
            let s = state_at(k, n);
            if intake.state(&s, now).accepted {
                motion.state(&s, &intake.rec);
            }
            let t = torque_at(k);
            if intake.torque(&t, now + 10_000).accepted {
                motion.torque(&t, &intake.rec);
            }
            if k.is_multiple_of(250) {
                intake.stats(&stats_at(Role::Controller, stats_seq, now), now);
                intake.stats(&stats_at(Role::Plant, stats_seq, now), now);
                stats_seq += 1;
            }
            if k.is_multiple_of(100) {
                for role in [Role::Plant, Role::Controller, Role::Monitor] {
                    let beat = Heartbeat {
                        seq: beat_seq,
                        sent_ns: now,
                        role: role as u32,
                        pid: 1,
                        phase: Phase::Running as u32,
                        reserved: 0,
                    };
                    intake.heartbeat(&beat, now);
                }
                beat_seq += 1;
            }
            if k.is_multiple_of(1000) {
                intake.flush()?;
            }
            if let Some(i) = marks.iter().position(|&m| m == k) {
                let (rss, hwm) = memory_kib();
                out.streaming.push(MemoryPoint {
                    at_percent: [10, 50, 100][i],
                    run_s: k as f64 / 1e3,
                    vm_rss_kib: rss,
                    vm_hwm_kib: hwm,
                });
            }
        }
        if let Some(e) = intake.take_error() {
            return Err(e.into());
        }
        let span = cpu.elapsed();
        out.wall_s = span.wall_ns as f64 / 1e9;
        out.cpu_per_s_of_run = span.usage.total_ns() as f64 / 1e9 / run_s.max(1) as f64;
        let files = intake.finish()?;
        out.recorded_bytes = files
            .iter()
            .filter_map(|p| std::fs::metadata(p).ok())
            .map(|m| m.len())
            .sum();
        motion.finish(&intake.rec);
        let summary = summarize(&intake.rec, &motion, &params, MonitorOutcome::Completed);
        std::fs::write(dir.join("summary.json"), serde_json::to_string_pretty(&summary)?)?;
        twip_monitor::render_png(
            &dir.join("run.png"),
            &motion.panels(),
            2,
            twip_lockstep::report::PANEL_PX,
        )?;
        out.streaming_hwm_after_report_kib = memory_kib().1;
    }
    let _ = std::fs::remove_dir_all(&dir);

    // The baseline: every sample kept, as the monitor did before.
    let mut states: Vec<StateSample> = Vec::new();
    let mut torques: Vec<TorqueSample> = Vec::new();
    for k in 0..=n {
        states.push(state_at(k, n));
        torques.push(torque_at(k));
        if let Some(i) = marks.iter().position(|&m| m == k) {
            let (rss, hwm) = memory_kib();
            out.in_memory.push(MemoryPoint {
                at_percent: [10, 50, 100][i],
                run_s: k as f64 / 1e3,
                vm_rss_kib: rss,
                vm_hwm_kib: hwm,
            });
        }
    }
    std::hint::black_box((&states, &torques));
    Ok(out)
}

/// The figures as text: memory at each point, above the process's memory before the feed.
pub fn text(b: &MonitorBench) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "monitor over a {:.0} s run ({} state samples and as many commands at 1 kHz, fed as fast as it goes):",
        b.run_s, b.samples
    );
    let _ = writeln!(
        o,
        "  {:<34} {:>10} {:>10} {:>10}",
        "VmRSS above the start [MiB] at", "10 %", "50 %", "100 %"
    );
    let row = |name: &str, points: &[MemoryPoint]| {
        let cells: Vec<String> = points
            .iter()
            .map(|p| {
                format!(
                    "{:>10.1}",
                    p.vm_rss_kib.saturating_sub(b.rss_before_kib) as f64 / 1024.0
                )
            })
            .collect();
        format!("  {name:<34} {}\n", cells.join(" "))
    };
    o.push_str(&row("streaming (the monitor)", &b.streaming));
    o.push_str(&row("baseline: every sample in memory", &b.in_memory));
    let growth = |points: &[MemoryPoint]| match (points.get(1), points.get(2)) {
        (Some(half), Some(full)) => {
            let (h, f) = (
                half.vm_rss_kib.saturating_sub(b.rss_before_kib) as f64,
                full.vm_rss_kib.saturating_sub(b.rss_before_kib) as f64,
            );
            format!("{:.2}", f / h.max(1.0))
        }
        _ => "-".into(),
    };
    let _ = writeln!(
        o,
        "  growth from 50 % to 100 % of the run: streaming ×{}, baseline ×{}; peak after summary and plot {:.1} MiB \
         above the start",
        growth(&b.streaming),
        growth(&b.in_memory),
        b.streaming_hwm_after_report_kib.saturating_sub(b.rss_before_kib) as f64 / 1024.0
    );
    let _ = writeln!(
        o,
        "  recorded {:.1} MB in {:.2} s of wall time; CPU {:.4} s per s of run ({:.2} % of one core at the rig's rates)",
        b.recorded_bytes as f64 / 1e6,
        b.wall_s,
        b.cpu_per_s_of_run,
        100.0 * b.cpu_per_s_of_run
    );
    o
}
