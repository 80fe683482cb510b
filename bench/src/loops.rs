//! Loop timing: how late a fixed-period loop wakes up, bare and doing the controller's cycle.
//!
//! Every configuration runs a [`PeriodicLoop`] (`clock_nanosleep(TIMER_ABSTIME)` on a drift-free
//! grid) in a thread of its own, set up with [`rt_setup::apply`] in that thread, which ends when
//! the configuration is done: its scheduling policy and pinning never leak into the next one.
//! Configurations run one after another, never concurrently.
//!
//! - **bare**: the loop doing no work, the kernel's own floor (what `cyclictest` shows). The
//!   baseline of every controller series of the same rate and conditions.
//! - **controller**: the loop doing what one cycle of the real controller process does
//!   (`services/controller`) without the transport: one [`Controller::step`] of the paper's
//!   design on the state of a recorded lockstep trajectory sampled at this deadline, then writing
//!   a [`TorqueSample`].
//!
//! Rates 1, 2, 5 and 10 kHz, each at `fifo` (SCHED_FIFO 80 pinned to CPU 1, memory locked,
//! `/dev/cpu_dma_latency` held at 0, like the rig's controller and like `cyclictest`) and at
//! `other` (SCHED_OTHER, not pinned, power management untouched). With load, the 1 kHz
//! configurations again under one busy SCHED_OTHER thread per CPU. `cyclictest`, when installed,
//! runs once at 1 kHz as an external reference, right after the bare 1 kHz `fifo` loop, which
//! gets a second row `loop/bare-vs-cyclictest/...` compared with it.
//!
//! Metrics per configuration, after a warm-up of [`WARMUP_CYCLES`] cycles:
//! - `wake-lateness`: wake-up minus deadline, corrected for coordinated omission at the loop
//!   period (a stall of n periods also records the n − 1 wake-ups it hid);
//! - `wake-lateness-raw`: the same, uncorrected: one value per wake-up, as `cyclictest` counts;
//! - `period`: time between consecutive wake-ups;
//! - `compute` (controller only): wake-up to the command written.
//!
//! Lengths: a full run measures max(10 000 cycles, 5 s) per configuration (10 s at 1 kHz, 5 s at
//! 2, 5 and 10 kHz) and `cyclictest` for 10 s: about 2.5 minutes with load, under 2 without. A
//! quick run measures 0.3 s per configuration at 1 and 10 kHz only, without load or `cyclictest`.
//!
//! Skipped periods and deadline misses (lateness + work > half the period) go into `conditions`
//! as `skipped=N misses=M`, beside what [`rt_setup::apply`] actually granted.

use super::{BenchOptions, Series};
use anyhow::Context;
use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use twip_config::Scenario;
use twip_controller::{Controller, Design, DesignParams, LawOptions, Measurement, StepStatus};
use twip_runtime::rt_setup::{self, RtOutcome, RtReport, RtRequest};
use twip_runtime::{LatencyStats, PeriodicLoop, Tick, monotonic_now_ns, online_cpus};
use twip_shared_types::payload::TorqueSample;

/// The `group` column of every series here.
const GROUP: &str = "loop";
/// Cycles run and discarded before measuring (caches, page faults, the load ramping up).
pub const WARMUP_CYCLES: u64 = 100;
/// Full run: at least this many measured cycles per configuration (10 s at 1 kHz)...
const FULL_MIN_CYCLES: u64 = 10_000;
/// ... and at least this long, s, so the fast loops also meet the machine's rare stalls.
const FULL_MIN_SECONDS: u64 = 5;
/// Quick run: this long per configuration, s.
const QUICK_SECONDS: f64 = 0.3;
/// Loop rates of a full run, Hz.
const FULL_RATES: [u32; 4] = [1000, 2000, 5000, 10_000];
/// Loop rates of a quick run, Hz.
const QUICK_RATES: [u32; 2] = [1000, 10_000];
/// The rate of the loaded configurations (and of `cyclictest`), Hz.
const LOAD_RATE_HZ: u32 = 1000;
/// SCHED_FIFO priority of the `fifo` configurations (the rig's controller runs at 80).
const FIFO_PRIORITY: u8 = 80;
/// The PM QoS wake-up latency the `fifo` configurations hold, µs (cyclictest's default).
const DMA_LATENCY_US: u32 = 0;
/// Time between making a loop and its first deadline, for the scheduling set-up, ns.
const SETUP_NS: u64 = 50_000_000;
/// `cyclictest -h`: the largest latency its histogram has a bin for, µs.
const CYCLICTEST_MAX_US: u64 = 20_000;

/// Runs the loop timing benchmarks.
///
/// Leaves the process holding `/dev/cpu_dma_latency` at 0 and its current memory locked (both are
/// process-wide and lasting): run this group before any other that measures at SCHED_OTHER
/// without them. Its own `other` configurations run first and say `dma held` in their conditions
/// if an earlier group left the request in force.
pub fn run(opts: &BenchOptions) -> anyhow::Result<Vec<Series>> {
    let cpus = online_cpus();
    let plan = plan(opts.quick, opts.with_load, cpus);
    let inputs = ControllerInputs::from_scenario(&Scenario::paper())?;
    execute(&plan, &inputs, cpus)
}

/// The loop: bare or doing the controller's cycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Variant {
    Bare,
    Controller,
}

impl Variant {
    fn label(self) -> &'static str {
        match self {
            Variant::Bare => "bare",
            Variant::Controller => "controller",
        }
    }
}

/// The scheduling asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Sched {
    /// SCHED_OTHER, not pinned, power management untouched.
    Other,
    /// SCHED_FIFO [`FIFO_PRIORITY`] pinned to `cpu`, memory locked, cpu_dma_latency held at 0.
    Fifo { cpu: usize },
}

impl Sched {
    /// The CPU of the `fifo` configurations: 1 (the rig's controller CPU), or 0 on one CPU.
    fn fifo(cpus: usize) -> Self {
        Sched::Fifo {
            cpu: if cpus > 1 { 1 } else { 0 },
        }
    }

    fn request(self) -> RtRequest {
        match self {
            Sched::Other => RtRequest::NONE,
            Sched::Fifo { cpu } => RtRequest {
                fifo_priority: Some(FIFO_PRIORITY),
                cpu: Some(cpu),
                lock_memory: true,
                cpu_dma_latency_us: Some(DMA_LATENCY_US),
            },
        }
    }

    fn label(self) -> &'static str {
        match self {
            Sched::Other => "other",
            Sched::Fifo { .. } => "fifo",
        }
    }
}

/// One measured configuration.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct LoopConfig {
    variant: Variant,
    rate_hz: u32,
    sched: Sched,
    /// Under the CPU load generator.
    load: bool,
    /// Cycles measured after the warm-up.
    cycles: u64,
}

impl LoopConfig {
    fn period_ns(&self) -> u64 {
        1_000_000_000 / u64::from(self.rate_hz.max(1))
    }

    /// The configuration `cyclictest` repeats: the bare 1 kHz `fifo` loop without load.
    fn is_cyclictest_peer(&self) -> bool {
        self.variant == Variant::Bare
            && self.rate_hz == LOAD_RATE_HZ
            && matches!(self.sched, Sched::Fifo { .. })
            && !self.load
    }

    /// `loop/<bare|controller>/<metric>/<rate>Hz/<other|fifo>[/load]`.
    fn name(&self, metric: &str) -> String {
        format!(
            "{GROUP}/{}/{metric}/{}Hz/{}{}",
            self.variant.label(),
            self.rate_hz,
            self.sched.label(),
            if self.load { "/load" } else { "" }
        )
    }
}

/// A `cyclictest` run of the plan.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct CyclictestRun {
    cpu: usize,
    seconds: u64,
}

impl CyclictestRun {
    /// `cyclictest -p 80 -a CPU -t 1 -i 1000 -D S -q -m -h MAX`.
    fn args(&self) -> Vec<String> {
        let interval_us = 1_000_000 / u64::from(LOAD_RATE_HZ);
        [
            "-p".to_owned(),
            FIFO_PRIORITY.to_string(),
            "-a".to_owned(),
            self.cpu.to_string(),
            "-t".to_owned(),
            "1".to_owned(),
            "-i".to_owned(),
            interval_us.to_string(),
            "-D".to_owned(),
            self.seconds.to_string(),
            "-q".to_owned(),
            "-m".to_owned(),
            "-h".to_owned(),
            CYCLICTEST_MAX_US.to_string(),
        ]
        .into()
    }
}

/// What a run measures, in order.
#[derive(Clone, Debug, PartialEq, Eq)]
struct Plan {
    loops: Vec<LoopConfig>,
    /// Run right after the loop it is compared with ([`LoopConfig::is_cyclictest_peer`]).
    cyclictest: Option<CyclictestRun>,
}

/// The configurations of a quick or full run on `cpus` CPUs.
fn plan(quick: bool, with_load: bool, cpus: usize) -> Plan {
    let rates: &[u32] = if quick { &QUICK_RATES } else { &FULL_RATES };
    let cycles = |rate_hz: u32| {
        if quick {
            (QUICK_SECONDS * f64::from(rate_hz)).round() as u64
        } else {
            FULL_MIN_CYCLES.max(FULL_MIN_SECONDS * u64::from(rate_hz))
        }
    };
    let with_load = with_load && !quick;
    let fifo = Sched::fifo(cpus);
    let mut loops = Vec::new();
    // Order matters: the PM QoS request of /dev/cpu_dma_latency is process-wide and, once made,
    // held until the process exits (closing the file would end it, but `rt_setup` keeps it open).
    // So every `other` configuration, loaded or not, runs BEFORE the first `fifo` one, which
    // holds it; a test checks this order. (mlockall is process-wide and lasting too.)
    for sched in [Sched::Other, fifo] {
        for &rate_hz in rates {
            for variant in [Variant::Bare, Variant::Controller] {
                loops.push(LoopConfig {
                    variant,
                    rate_hz,
                    sched,
                    load: false,
                    cycles: cycles(rate_hz),
                });
            }
        }
        if with_load {
            for variant in [Variant::Bare, Variant::Controller] {
                loops.push(LoopConfig {
                    variant,
                    rate_hz: LOAD_RATE_HZ,
                    sched,
                    load: true,
                    cycles: cycles(LOAD_RATE_HZ),
                });
            }
        }
    }
    let cyclictest = (!quick).then(|| CyclictestRun {
        cpu: match fifo {
            Sched::Fifo { cpu } => cpu,
            Sched::Other => 0,
        },
        seconds: cycles(LOAD_RATE_HZ).div_ceil(u64::from(LOAD_RATE_HZ)),
    });
    Plan { loops, cyclictest }
}

/// What the controller loop steps: the paper's design and the states of a lockstep run.
struct ControllerInputs {
    design: Design,
    /// The law of the scenario; `period_ns` is set per loop rate.
    law: LawOptions,
    /// The measured state at each control step of the lockstep run.
    states: Vec<[f64; 4]>,
    /// Time between two of `states`, ns.
    state_step_ns: u64,
}

impl ControllerInputs {
    /// The paper's design and the trajectory of `scenario` in lockstep.
    fn from_scenario(scenario: &Scenario) -> anyhow::Result<Self> {
        let design = Design::new(DesignParams::paper()).context("the paper's controller design")?;
        let reference =
            twip_lockstep::sim::run(scenario).context("the lockstep trajectory the controller loop replays")?;
        let states: Vec<[f64; 4]> = reference.rows.iter().map(|r| r.state).collect();
        anyhow::ensure!(!states.is_empty(), "the lockstep run recorded no states");
        Ok(Self {
            design,
            law: scenario.law,
            states,
            state_step_ns: scenario.period_ns.max(1),
        })
    }

    /// The recorded state `since_start_ns` after the motion start (the trajectory repeats).
    fn state_at(&self, since_start_ns: u64) -> [f64; 4] {
        let index = (since_start_ns / self.state_step_ns) as usize % self.states.len();
        self.states[index]
    }
}

/// Everything one configuration recorded.
#[derive(Clone, Debug)]
struct LoopRecord {
    /// Wake-up lateness, coordinated-omission corrected at the period.
    lateness: LatencyStats,
    /// Wake-up lateness, one value per wake-up.
    lateness_raw: LatencyStats,
    /// Time between consecutive wake-ups.
    period: LatencyStats,
    /// Wake-up to the end of the cycle's work.
    compute: LatencyStats,
    /// Whole periods skipped.
    skipped: u64,
    /// Cycles with lateness + work above half the period.
    misses: u64,
}

impl LoopRecord {
    fn new() -> Self {
        Self {
            lateness: LatencyStats::new(),
            lateness_raw: LatencyStats::new(),
            period: LatencyStats::new(),
            compute: LatencyStats::new(),
            skipped: 0,
            misses: 0,
        }
    }
}

/// A configuration's record and what it ran under.
struct Measured {
    record: LoopRecord,
    /// What was granted, e.g. `fifo80 cpu1 mlock dma0 load`.
    granted: String,
}

/// Measures every configuration of `plan` in turn; `cyclictest` (if planned and installed) right
/// after the bare 1 kHz `fifo` loop it is compared with, so both see the machine in one state.
fn execute(plan: &Plan, inputs: &ControllerInputs, cpus: usize) -> anyhow::Result<Vec<Series>> {
    let mut series = Vec::new();
    for config in &plan.loops {
        let measured =
            run_config(config, inputs, cpus).with_context(|| format!("loop benchmark {}", config.name("*")))?;
        let lateness = measured.record.lateness.summary();
        tracing::info!(
            "{}: wake-up lateness p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs ({}, skipped={} misses={})",
            config.name("*"),
            lateness.p50_ns as f64 / 1e3,
            lateness.p99_ns as f64 / 1e3,
            lateness.max_ns as f64 / 1e3,
            measured.granted,
            measured.record.skipped,
            measured.record.misses
        );
        let mine = loop_series(config, &measured);
        let cyclictest = plan.cyclictest.filter(|_| config.is_cyclictest_peer()).and_then(|run| {
            let Some(exe) = find_on_path("cyclictest") else {
                tracing::warn!("cyclictest is not on PATH (Debian: rt-tests); skipping the cyclictest comparison");
                return None;
            };
            run_cyclictest(&exe, &run)
                .inspect_err(|e| tracing::warn!("cyclictest failed, skipping the cyclictest comparison: {e:#}"))
                .ok()
        });
        let comparison = cyclictest.and_then(|reference| {
            let raw = mine.iter().find(|s| s.metric == "wake-lateness-raw")?;
            Some([compared_with_cyclictest(raw, &reference), reference])
        });
        series.extend(mine);
        if let Some([comparison, reference]) = comparison {
            series.push(reference);
            series.push(comparison);
        }
    }
    Ok(with_baselines(series))
}

/// The series of one configuration, without baselines.
fn loop_series(config: &LoopConfig, measured: &Measured) -> Vec<Series> {
    let record = &measured.record;
    let counts = format!("skipped={} misses={}", record.skipped, record.misses);
    let one = |metric: &str, stats: &LatencyStats, note: &str| {
        let mut s = Series::from_summary(config.name(metric), GROUP, metric, &stats.summary());
        s.rate_hz = f64::from(config.rate_hz);
        s.conditions = [measured.granted.as_str(), note, counts.as_str()]
            .into_iter()
            .filter(|part| !part.is_empty())
            .collect::<Vec<_>>()
            .join(" ");
        s
    };
    let mut series = vec![
        one("wake-lateness", &record.lateness, "co-corrected"),
        one("wake-lateness-raw", &record.lateness_raw, "uncorrected"),
        one("period", &record.period, ""),
    ];
    if config.variant == Variant::Controller {
        series.push(one("compute", &record.compute, ""));
    }
    series
}

/// Each `loop/controller/...` series compared with the `loop/bare/...` series of the same
/// metric, rate and conditions (when there is one: `compute` has none).
fn with_baselines(series: Vec<Series>) -> Vec<Series> {
    let controller_prefix = format!("{GROUP}/{}/", Variant::Controller.label());
    let bare_prefix = format!("{GROUP}/{}/", Variant::Bare.label());
    let baselines: Vec<Series> = series
        .iter()
        .filter(|s| s.name.starts_with(&bare_prefix))
        .cloned()
        .collect();
    series
        .into_iter()
        .map(|s| {
            let Some(rest) = s.name.strip_prefix(&controller_prefix) else {
                return s;
            };
            let bare_name = format!("{bare_prefix}{rest}");
            match baselines.iter().find(|b| b.name == bare_name) {
                Some(bare) => s.against(bare),
                None => s,
            }
        })
        .collect()
}

/// Runs one configuration in a thread of its own (and, with load, the load threads beside it).
fn run_config(config: &LoopConfig, inputs: &ControllerInputs, cpus: usize) -> anyhow::Result<Measured> {
    let stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let mut spinners = Vec::new();
        let mut load_error = None;
        if config.load {
            for cpu in 0..cpus {
                let stop = &stop;
                match std::thread::Builder::new()
                    .name(format!("bench-load-{cpu}"))
                    .spawn_scoped(scope, move || spin(cpu, stop))
                {
                    Ok(handle) => spinners.push(handle),
                    Err(e) => {
                        load_error = Some(e);
                        break;
                    }
                }
            }
        }
        let measured = match load_error {
            Some(e) => Err(anyhow::Error::new(e).context("starting the CPU load generator")),
            None => std::thread::Builder::new()
                .name("bench-loop".to_owned())
                .spawn_scoped(scope, || measure(config, inputs))
                .context("starting the measuring thread")
                .and_then(|handle| {
                    handle
                        .join()
                        .map_err(|_| anyhow::anyhow!("the measuring thread panicked"))?
                }),
        };
        // Always stopped, whatever happened above: the scope joins the spinners.
        stop.store(true, Ordering::Relaxed);
        let spinner_panicked = spinners.into_iter().any(|handle| handle.join().is_err());
        anyhow::ensure!(!spinner_panicked, "a CPU load thread panicked");
        measured
    })
}

/// A load thread: pinned to `cpu` at SCHED_OTHER, spinning on arithmetic until `stop`.
fn spin(cpu: usize, stop: &AtomicBool) {
    let report = rt_setup::apply(&RtRequest {
        cpu: Some(cpu),
        ..RtRequest::NONE
    });
    if report.thread_policy != "SCHED_OTHER" {
        tracing::warn!(
            "CPU load thread {cpu} runs at {} (inherited), not SCHED_OTHER",
            report.thread_policy
        );
    }
    let mut x = cpu as u64 + 1;
    while !stop.load(Ordering::Relaxed) {
        for _ in 0..4096 {
            x = x
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            x ^= x >> 29;
        }
        x = black_box(x);
    }
}

/// The body of the measuring thread: set up as configured, run the loop, report.
fn measure(config: &LoopConfig, inputs: &ControllerInputs) -> anyhow::Result<Measured> {
    let period_ns = config.period_ns();
    // Everything the loop touches is allocated before mlockall(MCL_CURRENT), as in the rig.
    let mut record = LoopRecord::new();
    let start_ns = monotonic_now_ns() + SETUP_NS;
    let mut controller = match config.variant {
        Variant::Bare => None,
        Variant::Controller => Some(Controller::new(
            inputs.design.clone(),
            LawOptions {
                period_ns,
                ..inputs.law
            },
            start_ns,
        )),
    };
    let mut command = TorqueSample::default();
    let report = rt_setup::apply(&config.sched.request());
    let granted = granted_conditions(&report, cpu_dma_latency_held(), config.load);
    let mut timer = PeriodicLoop::new(period_ns, start_ns)?;
    match controller.as_mut() {
        None => drive(&mut timer, WARMUP_CYCLES, config.cycles, &mut record, |_| {}),
        Some(controller) => drive(&mut timer, WARMUP_CYCLES, config.cycles, &mut record, |tick| {
            controller_cycle(controller, inputs, start_ns, tick, &mut command);
        }),
    }
    black_box(&command);
    Ok(Measured { record, granted })
}

/// Runs `warmup + cycles` wake-ups of `timer`, doing `work` after each, recording the last
/// `cycles` into `record`.
fn drive(timer: &mut PeriodicLoop, warmup: u64, cycles: u64, record: &mut LoopRecord, mut work: impl FnMut(&Tick)) {
    let period_ns = timer.period_ns();
    let budget_ns = period_ns / 2;
    let mut last_woke_ns: Option<u64> = None;
    let mut seen = 0u64;
    let mut measured = 0u64;
    while measured < cycles {
        let tick = timer.wait_next();
        work(&tick);
        let done_ns = monotonic_now_ns();
        if seen >= warmup {
            record
                .lateness
                .record_with_expected_interval(tick.lateness_ns, period_ns);
            record.lateness_raw.record(tick.lateness_ns);
            if let Some(last) = last_woke_ns {
                record.period.record(tick.woke_ns.saturating_sub(last));
            }
            let work_ns = done_ns.saturating_sub(tick.woke_ns);
            record.compute.record(work_ns);
            record.skipped += tick.skipped;
            if tick.lateness_ns + work_ns > budget_ns {
                record.misses += 1;
            }
            measured += 1;
        }
        seen += 1;
        last_woke_ns = Some(tick.woke_ns);
    }
}

/// One cycle of the real controller without the transport: the state sampled at this deadline,
/// one step, the command written (where the rig publishes it).
fn controller_cycle(
    controller: &mut Controller,
    inputs: &ControllerInputs,
    start_ns: u64,
    tick: &Tick,
    command: &mut TorqueSample,
) {
    let state = inputs.state_at(tick.deadline_ns.saturating_sub(start_ns));
    let now = monotonic_now_ns();
    let out = controller.step(
        &Measurement {
            sampled_ns: tick.deadline_ns,
            state,
        },
        now,
    );
    *command = TorqueSample {
        seq: tick.index,
        issued_ns: out.issued_ns,
        acts_at_ns: out.acts_at_ns,
        sent_ns: monotonic_now_ns(),
        state_seq: tick.index,
        state_sampled_ns: tick.deadline_ns,
        torque_nm: out.torque_nm,
        u0_nm: out.u0,
        u1_nm: out.u1,
        s: out.s,
        status: match out.status {
            StepStatus::Ok => 0,
            StepStatus::BeforeStart => 1,
            StepStatus::NonFiniteMeasurement => 2,
            StepStatus::MeasurementTooOld => 3,
        },
        reserved: 0,
    };
    black_box(&*command);
}

/// What `report` says was granted, e.g. `fifo80 cpu1 mlock dma0`, `other (fifo80 refused) cpu1`,
/// `other dma held` (a cpu_dma_latency request made earlier in this process is still held).
fn granted_conditions(report: &RtReport, dma_latency_held: bool, load: bool) -> String {
    let request = &report.request;
    let mut parts = Vec::new();
    let priority = request.fifo_priority.unwrap_or_default();
    parts.push(match &report.fifo {
        RtOutcome::Granted => format!("fifo{priority}"),
        RtOutcome::Refused { .. } => format!("other (fifo{priority} refused)"),
        RtOutcome::NotRequested if report.thread_policy == "SCHED_OTHER" => "other".to_owned(),
        RtOutcome::NotRequested => format!("other asked, {} inherited", report.thread_policy),
    });
    let cpu = request.cpu.unwrap_or_default();
    match &report.affinity {
        RtOutcome::Granted => parts.push(format!("cpu{cpu}")),
        RtOutcome::Refused { .. } => parts.push(format!("(cpu{cpu} refused)")),
        RtOutcome::NotRequested => {}
    }
    match &report.memory_lock {
        RtOutcome::Granted => parts.push("mlock".to_owned()),
        RtOutcome::Refused { .. } => parts.push("(mlock refused)".to_owned()),
        RtOutcome::NotRequested => {}
    }
    let us = request.cpu_dma_latency_us.unwrap_or_default();
    match &report.cpu_dma_latency {
        RtOutcome::Granted => parts.push(format!("dma{us}")),
        RtOutcome::Refused { .. } => parts.push(format!("(dma{us} refused)")),
        RtOutcome::NotRequested if dma_latency_held => parts.push("dma held".to_owned()),
        RtOutcome::NotRequested => {}
    }
    if load {
        parts.push("load".to_owned());
    }
    parts.join(" ")
}

/// True if this process holds `/dev/cpu_dma_latency` open (a PM QoS request in force).
fn cpu_dma_latency_held() -> bool {
    let Ok(fds) = std::fs::read_dir("/proc/self/fd") else {
        return false;
    };
    fds.flatten()
        .any(|fd| std::fs::read_link(fd.path()).is_ok_and(|target| target == Path::new("/dev/cpu_dma_latency")))
}

/// The first executable called `program` in a directory of `PATH`.
fn find_on_path(program: &str) -> Option<PathBuf> {
    use std::os::unix::fs::PermissionsExt;
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|dir| dir.join(program))
        .find(|candidate| {
            candidate
                .metadata()
                .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
        })
}

/// Runs `cyclictest` as planned and reads its histogram into a series.
fn run_cyclictest(exe: &Path, run: &CyclictestRun) -> anyhow::Result<Series> {
    let args = run.args();
    tracing::info!("running {} {} ({} s)", exe.display(), args.join(" "), run.seconds);
    let output = std::process::Command::new(exe)
        .args(&args)
        .output()
        .with_context(|| format!("starting {}", exe.display()))?;
    anyhow::ensure!(
        output.status.success(),
        "{} {} exited with {}: {}",
        exe.display(),
        args.join(" "),
        output.status,
        String::from_utf8_lossy(&output.stderr).trim()
    );
    let histogram = parse_cyclictest(&String::from_utf8_lossy(&output.stdout))?;
    Ok(cyclictest_series(&histogram, run))
}

/// What `cyclictest -q -h MAX` prints: a histogram of 1 µs bins and a summary.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
struct CyclictestHistogram {
    /// `(µs, count)` of every bin line, all threads' columns summed.
    bins: Vec<(u64, u64)>,
    /// `# Total:`: samples inside the histogram.
    total: Option<u64>,
    /// `# Max Latencies:`, µs (the largest over the threads).
    max_us: Option<u64>,
    /// `# Histogram Overflows:`: samples above the last bin (summed over the threads).
    overflows: u64,
    /// `# /dev/cpu_dma_latency set to Nus`.
    dma_latency_us: Option<u64>,
}

/// Parses the output of `cyclictest -q -h MAX`: bin lines `000042 000017` (µs, then one count
/// per thread), `#` summary lines; anything else is ignored.
fn parse_cyclictest(text: &str) -> anyhow::Result<CyclictestHistogram> {
    let numbers = |s: &str| -> Vec<u64> { s.split_whitespace().map_while(|w| w.parse().ok()).collect() };
    let mut histogram = CyclictestHistogram::default();
    let mut seen_header = false;
    for line in text.lines().map(str::trim) {
        if let Some(comment) = line.strip_prefix('#') {
            let comment = comment.trim();
            if comment == "Histogram" {
                seen_header = true;
            } else if let Some(rest) = comment.strip_prefix("Total:") {
                histogram.total = numbers(rest).into_iter().reduce(u64::saturating_add);
            } else if let Some(rest) = comment.strip_prefix("Max Latencies:") {
                histogram.max_us = numbers(rest).into_iter().max();
            } else if let Some(rest) = comment.strip_prefix("Histogram Overflows:") {
                histogram.overflows = numbers(rest).into_iter().fold(0, u64::saturating_add);
            } else if let Some(rest) = comment.strip_prefix("/dev/cpu_dma_latency set to ") {
                histogram.dma_latency_us = rest.trim_end_matches("us").trim().parse().ok();
            }
            continue;
        }
        if !seen_header {
            continue;
        }
        let values = numbers(line);
        if let [bin_us, counts @ ..] = values.as_slice()
            && !counts.is_empty()
        {
            histogram
                .bins
                .push((*bin_us, counts.iter().fold(0, |a, &c| a.saturating_add(c))));
        }
    }
    anyhow::ensure!(
        seen_header,
        "no histogram in the cyclictest output (was it run with -h?)"
    );
    let in_bins = histogram.bins.iter().fold(0u64, |a, &(_, c)| a.saturating_add(c));
    if let Some(total) = histogram.total {
        anyhow::ensure!(
            total == in_bins,
            "the cyclictest histogram holds {in_bins} samples but its total says {total}"
        );
    }
    anyhow::ensure!(in_bins + histogram.overflows > 0, "the cyclictest histogram is empty");
    Ok(histogram)
}

/// The histogram as a series: each 1 µs bin's samples at its midpoint (cyclictest truncates to
/// whole µs), the overflows at the reported maximum.
fn cyclictest_series(histogram: &CyclictestHistogram, run: &CyclictestRun) -> Series {
    const US: u64 = 1000;
    let mut stats = LatencyStats::new();
    for &(bin_us, count) in &histogram.bins {
        for _ in 0..count {
            stats.record(bin_us * US + US / 2);
        }
    }
    let last_bin_us = histogram
        .bins
        .iter()
        .map(|&(b, _)| b)
        .max()
        .unwrap_or(CYCLICTEST_MAX_US);
    let overflow_us = histogram.max_us.unwrap_or(last_bin_us + 1).max(last_bin_us + 1);
    for _ in 0..histogram.overflows {
        stats.record(overflow_us * US + US / 2);
    }
    let mut series = Series::from_summary(
        format!("{GROUP}/cyclictest/wake-lateness/{LOAD_RATE_HZ}Hz"),
        GROUP,
        "wake-lateness",
        &stats.summary(),
    );
    series.rate_hz = f64::from(LOAD_RATE_HZ);
    let dma = histogram
        .dma_latency_us
        .map_or_else(String::new, |us| format!(" dma{us}"));
    series.conditions = format!(
        "fifo{FIFO_PRIORITY} cpu{} mlock{dma}, cyclictest: uncorrected, 1 µs resolution (bin midpoints), \
         overflows={} above {CYCLICTEST_MAX_US} µs recorded at its max",
        run.cpu, histogram.overflows
    );
    series
}

/// The bare 1 kHz fifo loop's raw lateness, renamed `loop/bare-vs-cyclictest/...` and compared
/// with `cyclictest`'s (both uncorrected: one value per wake-up).
fn compared_with_cyclictest(bare: &Series, cyclictest: &Series) -> Series {
    let mut row = bare.clone();
    row.name = bare.name.replacen(
        &format!("{GROUP}/{}/", Variant::Bare.label()),
        &format!("{GROUP}/bare-vs-cyclictest/"),
        1,
    );
    row.against(cyclictest)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    /// Captured from `cyclictest -p 80 -a 1 -t 1 -i 1000 -D 2 -q -m -h 200` on the 2-core VM
    /// (bins 000000..000017 and most zero rows cut).
    const CYCLICTEST_SAMPLE: &str = "\
# /dev/cpu_dma_latency set to 0us
# Histogram
000017 000000
000018 000001
000019 000001
000020 000005
000021 000007
000030 000069
000050 000052
000051 001836
000152 000000
000153 000010
000154 000000
000199 000000
# Total: 000001981
# Min Latencies: 00018
# Avg Latencies: 00050
# Max Latencies: 07114
# Histogram Overflows: 00007
# Histogram Overflow at cycle number:
# Thread 0: 00464 00861 00887 01654 01802 01825 01895
";

    fn full_run() -> CyclictestRun {
        CyclictestRun { cpu: 1, seconds: 10 }
    }

    #[test]
    fn the_cyclictest_histogram_is_parsed() {
        let h = parse_cyclictest(CYCLICTEST_SAMPLE).unwrap();
        assert_eq!(h.total, Some(1981));
        assert_eq!(h.max_us, Some(7114));
        assert_eq!(h.overflows, 7);
        assert_eq!(h.dma_latency_us, Some(0));
        assert_eq!(h.bins.len(), 12);
        assert_eq!(h.bins[0], (17, 0));
        assert_eq!(h.bins[7], (51, 1836));
        assert_eq!(h.bins.iter().map(|b| b.1).sum::<u64>(), 1981);
    }

    #[test]
    fn the_cyclictest_series_holds_every_sample_at_bin_midpoints() {
        let s = cyclictest_series(&parse_cyclictest(CYCLICTEST_SAMPLE).unwrap(), &full_run());
        assert_eq!(s.name, "loop/cyclictest/wake-lateness/1000Hz");
        assert_eq!(s.count, 1981 + 7);
        assert_eq!(s.min_ns, 18_500.0);
        // The overflows sit at the reported maximum.
        assert_eq!(s.max_ns, 7_114_500.0);
        // 1836 of 1988 samples are in the 51 µs bin: the median is there (HDR: within 0.1 %).
        assert!((s.p50_ns - 51_500.0).abs() <= 52.0, "{}", s.p50_ns);
        assert!(s.min_ns <= s.p50_ns && s.p50_ns <= s.p99_ns && s.p99_ns <= s.max_ns);
        assert!(s.conditions.contains("uncorrected") && s.conditions.contains("overflows=7"));
        assert!(
            s.conditions.starts_with("fifo80 cpu1 mlock dma0, cyclictest"),
            "{}",
            s.conditions
        );
        assert_eq!(s.rate_hz, 1000.0);
        assert!(s.baseline.is_empty() && s.ratio_p50.is_nan());
    }

    #[test]
    fn malformed_cyclictest_output_is_an_error() {
        assert!(parse_cyclictest("").is_err());
        assert!(parse_cyclictest("T: 0 ( 1234) P:80 I:1000 C:   1000 Min:  18 Act: 40 Avg: 50 Max: 90\n").is_err());
        let wrong_total = CYCLICTEST_SAMPLE.replace("# Total: 000001981", "# Total: 000001980");
        let e = parse_cyclictest(&wrong_total).unwrap_err().to_string();
        assert!(e.contains("1981") && e.contains("1980"), "{e}");
        assert!(parse_cyclictest("# Histogram\n000000 000000\n# Total: 000000000\n").is_err());
    }

    #[test]
    fn cyclictest_is_asked_for_the_documented_command() {
        assert_eq!(
            full_run().args().join(" "),
            "-p 80 -a 1 -t 1 -i 1000 -D 10 -q -m -h 20000"
        );
        assert_eq!(plan(false, false, 2).cyclictest, Some(full_run()));
        let peers: Vec<_> = plan(false, true, 2)
            .loops
            .into_iter()
            .filter(LoopConfig::is_cyclictest_peer)
            .collect();
        assert_eq!(peers.len(), 1);
        assert_eq!(
            peers[0].name("wake-lateness-raw"),
            "loop/bare/wake-lateness-raw/1000Hz/fifo"
        );
        assert_eq!(plan(true, true, 2).cyclictest, None);
    }

    #[test]
    fn every_other_configuration_runs_before_any_that_holds_cpu_dma_latency() {
        for (quick, load, cpus) in [(true, false, 2), (false, false, 2), (false, true, 2), (false, true, 1)] {
            let p = plan(quick, load, cpus);
            let first_dma = p
                .loops
                .iter()
                .position(|c| c.sched.request().cpu_dma_latency_us.is_some())
                .unwrap();
            assert!(p.loops[..first_dma].iter().all(|c| c.sched == Sched::Other));
            assert!(p.loops[first_dma..].iter().all(|c| c.sched != Sched::Other));
            assert_eq!(first_dma * 2, p.loops.len());
        }
    }

    #[test]
    fn quick_and_full_plans_have_the_documented_rates_and_lengths() {
        let quick = plan(true, true, 2);
        assert_eq!(quick.loops.len(), 8);
        assert!(quick.loops.iter().all(|c| !c.load));
        let rates: HashSet<u32> = quick.loops.iter().map(|c| c.rate_hz).collect();
        assert_eq!(rates, HashSet::from([1000, 10_000]));
        for c in &quick.loops {
            // 0.3 s each.
            assert_eq!(c.cycles * c.period_ns(), 300_000_000);
        }

        let full = plan(false, true, 2);
        assert_eq!(full.loops.len(), 20);
        let loaded: Vec<_> = full.loops.iter().filter(|c| c.load).collect();
        assert_eq!(loaded.len(), 4);
        assert!(loaded.iter().all(|c| c.rate_hz == 1000 && c.cycles == 10_000));
        let seconds: u64 = full.loops.iter().map(|c| c.cycles * c.period_ns()).sum::<u64>() / 1_000_000_000;
        // 2 × 2 × (10 + 5 + 5 + 5) s + 4 × 10 s loaded (+ 10 s cyclictest): 2–3 minutes in all.
        assert_eq!(seconds, 140);
        assert_eq!(plan(false, false, 2).loops.len(), 16);
        assert!(
            full.loops
                .iter()
                .filter(|c| c.sched != Sched::Other)
                .all(|c| c.sched == Sched::Fifo { cpu: 1 })
        );
        assert!(
            plan(false, false, 1)
                .loops
                .iter()
                .all(|c| c.sched != Sched::Fifo { cpu: 1 })
        );
    }

    fn fake_measured(config: &LoopConfig, granted: &str) -> Measured {
        let mut record = LoopRecord::new();
        let scale = u64::from(config.rate_hz) + if config.variant == Variant::Controller { 500 } else { 0 };
        for i in 1..=100u64 {
            record.lateness.record(i * scale);
            record.lateness_raw.record(i * scale);
            record.period.record(config.period_ns() + i);
            record.compute.record(i * 10);
        }
        record.skipped = 2;
        record.misses = 3;
        Measured {
            record,
            granted: granted.to_owned(),
        }
    }

    fn series_of(plan: &Plan) -> Vec<Series> {
        with_baselines(
            plan.loops
                .iter()
                .flat_map(|c| loop_series(c, &fake_measured(c, "fifo80 cpu1 mlock dma0")))
                .collect(),
        )
    }

    #[test]
    fn quick_mode_names_the_documented_series() {
        let names: Vec<String> = series_of(&plan(true, false, 2)).into_iter().map(|s| s.name).collect();
        let mut expected = Vec::new();
        for sched in ["other", "fifo"] {
            for rate in [1000, 10_000] {
                for metric in ["wake-lateness", "wake-lateness-raw", "period"] {
                    expected.push(format!("loop/bare/{metric}/{rate}Hz/{sched}"));
                }
                for metric in ["wake-lateness", "wake-lateness-raw", "period", "compute"] {
                    expected.push(format!("loop/controller/{metric}/{rate}Hz/{sched}"));
                }
            }
        }
        assert_eq!(names, expected);
    }

    #[test]
    fn names_are_unique_and_controller_series_have_bare_baselines() {
        let series = series_of(&plan(false, true, 2));
        assert_eq!(series.len(), 20 / 2 * (3 + 4));
        let names: HashSet<&str> = series.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names.len(), series.len(), "names are unique");
        assert!(names.contains("loop/controller/wake-lateness/1000Hz/fifo/load"));
        for s in &series {
            assert_eq!(s.group, "loop");
            assert!(s.name.starts_with("loop/bare/") || s.name.starts_with("loop/controller/"));
            assert_eq!(s.name.split('/').nth(2), Some(s.metric.as_str()));
            assert!(s.name.contains(&format!("/{}Hz/", s.rate_hz)));
            assert!(s.conditions.ends_with("skipped=2 misses=3"), "{}", s.conditions);
            assert_eq!(s.conditions.contains("co-corrected"), s.metric == "wake-lateness");
            assert_eq!(s.conditions.contains("uncorrected"), s.metric == "wake-lateness-raw");
            if s.name.starts_with("loop/bare/") || s.metric == "compute" {
                assert!(s.baseline.is_empty(), "{} has no baseline", s.name);
                assert!(s.ratio_p50.is_nan() && s.ratio_p99.is_nan());
                continue;
            }
            let baseline = series.iter().find(|b| b.name == s.baseline).unwrap();
            assert_eq!(baseline.name, s.name.replace("loop/controller/", "loop/bare/"));
            assert_eq!((baseline.rate_hz, &baseline.metric), (s.rate_hz, &s.metric));
            assert!(s.ratio_p50.is_finite() && s.ratio_p99.is_finite());
            // The fake controller lateness is larger than the bare one at every rate.
            if s.metric != "period" {
                assert!(s.ratio_p50 > 1.0 && s.ratio_p99 > 1.0, "{}: {}", s.name, s.ratio_p50);
            }
        }
    }

    #[test]
    fn the_cyclictest_comparison_row_names_its_baseline() {
        let series = series_of(&plan(false, false, 2));
        let bare = series
            .iter()
            .find(|s| s.name == "loop/bare/wake-lateness-raw/1000Hz/fifo")
            .unwrap();
        let reference = cyclictest_series(&parse_cyclictest(CYCLICTEST_SAMPLE).unwrap(), &full_run());
        let row = compared_with_cyclictest(bare, &reference);
        assert_eq!(row.name, "loop/bare-vs-cyclictest/wake-lateness-raw/1000Hz/fifo");
        assert_eq!(row.baseline, "loop/cyclictest/wake-lateness/1000Hz");
        assert_eq!(row.ratio_p50, bare.p50_ns / reference.p50_ns);
        assert_eq!(row.count, bare.count);
        assert!(!series.iter().any(|s| s.name == row.name));
    }

    fn report(fifo: RtOutcome, affinity: RtOutcome, memory_lock: RtOutcome, dma: RtOutcome, policy: &str) -> RtReport {
        RtReport {
            request: Sched::Fifo { cpu: 1 }.request(),
            fifo,
            affinity,
            memory_lock,
            cpu_dma_latency: dma,
            thread_policy: policy.to_owned(),
        }
    }

    #[test]
    fn conditions_say_what_was_granted() {
        use RtOutcome::{Granted, NotRequested};
        let refused = || RtOutcome::Refused {
            error: "EPERM: Operation not permitted".to_owned(),
        };
        let all = report(Granted, Granted, Granted, Granted, "SCHED_FIFO priority 80");
        assert_eq!(granted_conditions(&all, true, false), "fifo80 cpu1 mlock dma0");
        assert_eq!(granted_conditions(&all, true, true), "fifo80 cpu1 mlock dma0 load");
        let unprivileged = report(refused(), Granted, refused(), refused(), "SCHED_OTHER");
        assert_eq!(
            granted_conditions(&unprivileged, false, false),
            "other (fifo80 refused) cpu1 (mlock refused) (dma0 refused)"
        );
        let mut other = report(NotRequested, NotRequested, NotRequested, NotRequested, "SCHED_OTHER");
        other.request = RtRequest::NONE;
        assert_eq!(granted_conditions(&other, false, false), "other");
        assert_eq!(granted_conditions(&other, true, true), "other dma held load");
        other.thread_policy = "SCHED_FIFO priority 80".to_owned();
        assert_eq!(
            granted_conditions(&other, false, false),
            "other asked, SCHED_FIFO priority 80 inherited"
        );
    }

    #[test]
    fn a_short_real_run_has_the_structure_of_a_full_one() {
        let scenario = Scenario::paper()
            .with_overrides(&["rig.duration_s=0.5".to_owned()])
            .unwrap();
        let inputs = ControllerInputs::from_scenario(&scenario).unwrap();
        let config = |variant| LoopConfig {
            variant,
            rate_hz: 1000,
            sched: Sched::Other,
            load: false,
            cycles: 50,
        };
        let plan = Plan {
            loops: vec![config(Variant::Bare), config(Variant::Controller)],
            cyclictest: None,
        };
        let series = execute(&plan, &inputs, online_cpus()).unwrap();
        let names: Vec<&str> = series.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "loop/bare/wake-lateness/1000Hz/other",
                "loop/bare/wake-lateness-raw/1000Hz/other",
                "loop/bare/period/1000Hz/other",
                "loop/controller/wake-lateness/1000Hz/other",
                "loop/controller/wake-lateness-raw/1000Hz/other",
                "loop/controller/period/1000Hz/other",
                "loop/controller/compute/1000Hz/other",
            ]
        );
        for s in &series {
            // One value per measured wake-up (the warm-up discarded); more with the
            // coordinated-omission correction only if a stall hid wake-ups.
            if s.metric == "wake-lateness" {
                assert!(s.count >= 50, "{}: {}", s.name, s.count);
            } else {
                assert_eq!(s.count, 50, "{}", s.name);
            }
            assert!(s.min_ns <= s.p50_ns && s.p50_ns <= s.p90_ns, "{s:?}");
            assert!(
                s.p90_ns <= s.p99_ns && s.p99_ns <= s.p999_ns && s.p999_ns <= s.max_ns,
                "{s:?}"
            );
            assert!(s.mean_ns >= s.min_ns && s.mean_ns <= s.max_ns, "{s:?}");
            assert!(s.conditions.starts_with("other"), "{}", s.conditions);
            assert!(s.conditions.contains(" skipped="), "{}", s.conditions);
            if s.metric == "period" {
                assert!(s.min_ns > 0.0);
            }
            if s.name.starts_with("loop/controller/") && s.metric != "compute" {
                assert_eq!(s.baseline, s.name.replace("loop/controller/", "loop/bare/"));
                assert!(s.ratio_p50.is_finite() && s.ratio_p99.is_finite(), "{s:?}");
            } else {
                assert!(s.baseline.is_empty());
            }
        }
    }

    #[test]
    fn the_trajectory_repeats_and_starts_at_the_motion_start() {
        let scenario = Scenario::paper()
            .with_overrides(&["rig.duration_s=0.1".to_owned()])
            .unwrap();
        let inputs = ControllerInputs::from_scenario(&scenario).unwrap();
        let n = inputs.states.len() as u64;
        assert!(n > 1);
        assert_eq!(inputs.state_at(0), inputs.states[0]);
        assert_eq!(inputs.state_at(inputs.state_step_ns + 1), inputs.states[1]);
        assert_eq!(inputs.state_at(n * inputs.state_step_ns), inputs.states[0]);
    }
}
