//! `twip-rig bench`: latency and cost of the rig's parts, each beside a baseline measured in the
//! same run.
//!
//! Groups: [`compute`] (controller step, plant step, lockstep scenario), [`transport`] (iceoryx2
//! against Unix domain sockets and UDP between two processes), [`loops`] (the fixed-period loop
//! against a bare absolute-deadline sleep), end to end (sensor-to-actuation in the full rig), and
//! [`bridge`] (the hardware bridge per sample against its link's wire time), and [`monitor`] (the
//! monitor's resident memory over a long run against keeping every sample, and its CPU per
//! second of run), [`identify`] (fitting a recorded run against one lockstep run of it), and
//! [`operate`] (a stop request to zero torque, per path, against one iceoryx2 hop).
//! Every result is a [`Series`]: one row of the CSV, one object of the JSON.

pub mod bridge;
pub mod compute;
pub mod end_to_end;
pub mod identify;
pub mod loops;
pub mod monitor;
pub mod operate;
pub mod transport;

use anyhow::Context;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use twip_config::Scenario;
use twip_monitor::{Panel, render_png};

/// One measured distribution, with its baseline. Times in ns. This is the stable CSV schema:
/// the columns are the fields in this order.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Series {
    /// Unique name, `group/transport-or-variant/metric/size-or-rate`.
    pub name: String,
    /// `compute`, `transport`, `loop` or `end-to-end`.
    pub group: String,
    /// `iceoryx2-poll`, `iceoryx2-event`, `uds`, `udp`, or empty.
    pub transport: String,
    /// Payload size, bytes (0 when it does not apply).
    pub payload_bytes: u64,
    /// Loop or message rate, Hz (0 when it does not apply).
    pub rate_hz: f64,
    /// Conditions: scheduling, pinning, load (e.g. `fifo80 cpu1`, `other`, `fifo80 cpu1 load`).
    pub conditions: String,
    /// What is measured: `one-way`, `round-trip`, `wake-lateness`, `step`, ...
    pub metric: String,
    /// Values recorded (after the warm-up was discarded).
    pub count: u64,
    /// Smallest.
    pub min_ns: f64,
    /// Median.
    pub p50_ns: f64,
    /// 90th percentile.
    pub p90_ns: f64,
    /// 99th percentile.
    pub p99_ns: f64,
    /// 99.9th percentile.
    pub p999_ns: f64,
    /// Largest.
    pub max_ns: f64,
    /// Mean.
    pub mean_ns: f64,
    /// Standard deviation.
    pub stddev_ns: f64,
    /// `name` of the baseline series this one is compared with (empty for a baseline).
    pub baseline: String,
    /// p50 / baseline's p50 (NaN without a baseline).
    pub ratio_p50: f64,
    /// p99 / baseline's p99 (NaN without a baseline).
    pub ratio_p99: f64,
}

impl Series {
    /// A series from an HDR summary, without a baseline yet.
    pub fn from_summary(
        name: impl Into<String>,
        group: &str,
        metric: &str,
        s: &twip_shared_types::payload::LatencySummary,
    ) -> Self {
        Self {
            name: name.into(),
            group: group.into(),
            transport: String::new(),
            payload_bytes: 0,
            rate_hz: 0.0,
            conditions: String::new(),
            metric: metric.into(),
            count: s.count,
            min_ns: s.min_ns as f64,
            p50_ns: s.p50_ns as f64,
            p90_ns: s.p90_ns as f64,
            p99_ns: s.p99_ns as f64,
            p999_ns: s.p999_ns as f64,
            max_ns: s.max_ns as f64,
            mean_ns: s.mean_ns,
            stddev_ns: s.stddev_ns,
            baseline: String::new(),
            ratio_p50: f64::NAN,
            ratio_p99: f64::NAN,
        }
    }

    /// Sets the baseline and the ratios against it.
    pub fn against(mut self, baseline: &Series) -> Self {
        self.baseline = baseline.name.clone();
        self.ratio_p50 = self.p50_ns / baseline.p50_ns;
        self.ratio_p99 = self.p99_ns / baseline.p99_ns;
        self
    }
}

/// What every group needs to run.
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// Seconds instead of minutes: fewer samples, fewer sizes and rates.
    pub quick: bool,
    /// This executable (for the peer processes: `twip-rig bench-peer ...`).
    pub exe: PathBuf,
    /// A prefix unique to this run, for iceoryx2 resources and socket paths.
    pub run_id: String,
    /// Scratch folder for sockets and temporary files.
    pub scratch: PathBuf,
    /// Start a CPU load generator for the loaded loop series.
    pub with_load: bool,
}

/// The groups `bench` can run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Group {
    /// Controller step, plant step, lockstep scenario.
    Compute,
    /// iceoryx2 against UDS and UDP between two processes.
    Transport,
    /// The fixed-period loop against a bare sleep loop.
    Loop,
    /// Sensor-to-actuation in the full rig.
    EndToEnd,
    /// The hardware bridge's cost per sample beside its link's wire time.
    Bridge,
    /// The monitor's memory over a long run and its CPU per second of run.
    Monitor,
    /// Fitting a recorded run (`twip-rig identify`) against one lockstep run of it.
    Identify,
    /// A stop or e-stop request to zero torque in the plant and the bridge, per path.
    Operate,
}

/// What a bench run produced.
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    /// The machine, as `uname -srm` and the CPU count tell it.
    pub machine: String,
    /// Quick mode or the full run.
    pub quick: bool,
    /// Every series measured.
    pub series: Vec<Series>,
    /// The monitor's memory and CPU over a long run (null when not run).
    pub monitor: Option<monitor::MonitorBench>,
}

/// Runs `groups` (all when empty) and returns every series.
pub fn run(scenario: &Scenario, opts: &BenchOptions, groups: &[Group]) -> anyhow::Result<BenchReport> {
    let wanted = |g: Group| groups.is_empty() || groups.contains(&g);
    std::fs::create_dir_all(&opts.scratch).with_context(|| format!("cannot create {}", opts.scratch.display()))?;
    let mut series = Vec::new();
    if wanted(Group::Compute) {
        tracing::info!("bench: compute");
        series.extend(compute::run(scenario, opts.quick)?.series());
    }
    // Loops first: their SCHED_OTHER series must run before anything holds /dev/cpu_dma_latency,
    // a process-wide request kept until exit (the transport group asks for it too).
    if wanted(Group::Loop) {
        tracing::info!("bench: loop timing");
        series.extend(loops::run(opts)?);
    }
    if wanted(Group::Transport) {
        tracing::info!("bench: transport");
        series.extend(transport::run(opts)?);
    }
    if wanted(Group::Bridge) {
        tracing::info!("bench: hardware bridge");
        series.extend(bridge::run(scenario, opts)?);
    }
    if wanted(Group::EndToEnd) {
        tracing::info!("bench: end to end (the full rig)");
        let mut e2e = end_to_end::run(scenario, opts)?;
        // Both runs' sensor-to-actuation beyond τ against its floor (the event run's cost over
        // the poll run's shows in the sample-age rows): one transport hop of the rig's state
        // sample plus the wake-up it causes (iceoryx2 with an event, one way, back to back: the
        // lowest such figure; the same at 1 kHz, `one-way-1kHz`, wakes from a longer sleep and is
        // slower), else one bare SCHED_FIFO wake-up at 1 kHz.
        let floor = [
            "transport/iceoryx2-event/one-way/state-96B",
            "loop/bare/wake-lateness/1000Hz/fifo",
        ]
        .iter()
        .find_map(|name| series.iter().find(|s| s.name == *name))
        .cloned();
        if let Some(floor) = floor {
            // The trace pair keeps its own baseline (trace on against off).
            for s in e2e
                .iter_mut()
                .filter(|s| s.name.contains("sensor-to-actuation") && !s.name.contains("/trace-"))
            {
                *s = s.clone().against(&floor);
            }
        }
        series.extend(e2e);
    }
    if wanted(Group::Operate) {
        tracing::info!("bench: the stop paths");
        let hop = match one_hop(&series) {
            Some(hop) => hop,
            None => {
                // Not measured in this run yet: the quick transport group, for its hop only.
                let quick = BenchOptions {
                    quick: true,
                    ..opts.clone()
                };
                let measured = transport::run(&quick)?;
                one_hop(&measured).context("the transport group measured no iceoryx2 one-way hop")?
            }
        };
        series.extend(operate::run(scenario, opts, &hop)?);
    }
    if wanted(Group::Identify) {
        tracing::info!("bench: identify");
        series.extend(identify::run(scenario, opts.quick)?);
    }
    let monitor = match wanted(Group::Monitor) {
        true => {
            tracing::info!("bench: the monitor over a long run");
            Some(monitor::run(
                scenario,
                &opts.scratch,
                if opts.quick { 120 } else { 600 },
            )?)
        }
        false => None,
    };
    Ok(BenchReport {
        machine: machine_description(),
        quick: opts.quick,
        series,
        monitor,
    })
}

/// One iceoryx2 hop between two processes, busy-polled as the plant polls its stop service:
/// the rig's state sample (the full transport group) or 64 bytes (the quick one).
fn one_hop(series: &[Series]) -> Option<Series> {
    [
        "transport/iceoryx2-poll/one-way/state-96B",
        "transport/iceoryx2-poll/one-way/64B",
    ]
    .iter()
    .find_map(|name| series.iter().find(|s| s.name == *name))
    .cloned()
}

fn machine_description() -> String {
    let uname = std::process::Command::new("uname")
        .arg("-srm")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
        .unwrap_or_default();
    format!("{uname}, {} CPUs", twip_runtime::online_cpus())
}

/// The CSV header: the [`Series`] fields in order.
pub const CSV_HEADER: &str = "name,group,transport,payload_bytes,rate_hz,conditions,metric,count,min_ns,p50_ns,p90_ns,p99_ns,p999_ns,max_ns,mean_ns,stddev_ns,baseline,ratio_p50,ratio_p99";

/// Writes `bench.csv`, `bench.json` and the plots into `dir`; returns the files.
pub fn write_outputs(report: &BenchReport, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let csv_path = dir.join("bench.csv");
    let mut csv = String::from(CSV_HEADER);
    csv.push('\n');
    for s in &report.series {
        let text = |t: &str| format!("\"{}\"", t.replace('"', "\"\""));
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            text(&s.name),
            text(&s.group),
            text(&s.transport),
            s.payload_bytes,
            s.rate_hz,
            text(&s.conditions),
            text(&s.metric),
            s.count,
            s.min_ns,
            s.p50_ns,
            s.p90_ns,
            s.p99_ns,
            s.p999_ns,
            s.max_ns,
            s.mean_ns,
            s.stddev_ns,
            text(&s.baseline),
            s.ratio_p50,
            s.ratio_p99
        );
    }
    std::fs::write(&csv_path, csv).with_context(|| format!("cannot write {}", csv_path.display()))?;
    let json_path = dir.join("bench.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(report)? + "\n")
        .with_context(|| format!("cannot write {}", json_path.display()))?;
    let mut files = vec![csv_path, json_path];
    files.extend(write_plots(&report.series, dir)?);
    Ok(files)
}

/// Percentile profiles per group, and the payload-size curve of the transports.
fn write_plots(series: &[Series], dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let profile = |s: &Series| {
        // x: the percentile as "nines" (0 = p50, 1 = p90, 2 = p99, 3 = p99.9), y: µs.
        twip_monitor::Series::new(
            s.name.clone(),
            [(0.0, s.p50_ns), (1.0, s.p90_ns), (2.0, s.p99_ns), (3.0, s.p999_ns)].map(|(x, y)| (x, y / 1e3)),
        )
    };
    let mut panels = Vec::new();
    for (group, title) in [
        ("transport", "Transport latency (rig payload and 64 B)"),
        ("loop", "Loop wake-up lateness"),
        ("end-to-end", "End to end"),
    ] {
        let mut panel = Panel::new(
            title,
            "percentile: 0 = p50, 1 = p90, 2 = p99, 3 = p99.9",
            "latency [µs]",
        );
        let mut any = false;
        for s in series.iter().filter(|s| s.group == group) {
            let keep = match group {
                "transport" => s.name.contains("/state-") || s.name.ends_with("/64B"),
                "loop" => s.metric == "wake-lateness",
                // CPU per second of run is not a latency.
                _ => !s.name.contains("/cpu/"),
            };
            if keep {
                panel = panel.with_series(profile(s));
                any = true;
            }
        }
        if any {
            panels.push(panel);
        }
    }
    if !panels.is_empty() {
        let path = dir.join("latency_percentiles.png");
        render_png(&path, &panels, 1, (1100, 520))?;
        files.push(path);
    }
    // Payload-size curve: p50 one-way against log2(bytes), one line per transport.
    let mut curve = Panel::new(
        "Zero-copy curve: one-way p50 by payload size",
        "log2(payload bytes)",
        "one-way p50 [µs]",
    );
    let mut transports: Vec<&str> = series
        .iter()
        .filter(|s| s.group == "transport" && s.metric == "one-way" && s.payload_bytes > 0)
        .filter(|s| !s.name.contains("/state-"))
        .map(|s| s.transport.as_str())
        .collect();
    transports.sort_unstable();
    transports.dedup();
    for t in &transports {
        let mut points: Vec<(f64, f64)> = series
            .iter()
            .filter(|s| s.group == "transport" && s.metric == "one-way" && s.transport == *t && s.payload_bytes > 0)
            .filter(|s| !s.name.contains("/state-"))
            .map(|s| ((s.payload_bytes as f64).log2(), s.p50_ns / 1e3))
            .collect();
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        if points.len() > 1 {
            curve = curve.with_series(twip_monitor::Series::new(*t, points));
        }
    }
    if !curve.series.is_empty() {
        let path = dir.join("payload_curve.png");
        render_png(&path, &[curve], 1, (1000, 520))?;
        files.push(path);
    }
    Ok(files)
}

/// A human table: one row per series, times in µs.
pub fn table(report: &BenchReport) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "machine: {}{}",
        report.machine,
        if report.quick { " (quick mode)" } else { "" }
    );
    let _ = writeln!(
        out,
        "{:<58} {:>8} {:>9} {:>9} {:>9} {:>9} {:>10}  {:>7} {:>7}  baseline / conditions",
        "series", "count", "p50 µs", "p90 µs", "p99 µs", "p99.9 µs", "max µs", "×p50", "×p99"
    );
    for s in &report.series {
        let ratio = |r: f64| if r.is_finite() { format!("{r:.2}") } else { "-".into() };
        let _ = writeln!(
            out,
            "{:<58} {:>8} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>10.2}  {:>7} {:>7}  {}{}",
            s.name,
            s.count,
            s.p50_ns / 1e3,
            s.p90_ns / 1e3,
            s.p99_ns / 1e3,
            s.p999_ns / 1e3,
            s.max_ns / 1e3,
            ratio(s.ratio_p50),
            ratio(s.ratio_p99),
            if s.baseline.is_empty() {
                String::new()
            } else {
                format!("vs {}; ", s.baseline)
            },
            s.conditions
        );
    }
    if let Some(m) = &report.monitor {
        out.push_str(&monitor::text(m));
    }
    out
}
