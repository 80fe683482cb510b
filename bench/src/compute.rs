//! What the cores cost, beside their budgets, measured in one run.
//!
//! Three figures: one controller step (the predictor over τ, the law of eq. 20), one plant RK4
//! step of eq. (2), and the whole configured scenario in lockstep. Each is reported with the
//! clock-read overhead measured in the same run and as a share of its budget: the control
//! period, the plant step, real time, and the 25 ms target for the 25 s scenario; the plant step
//! and the scenario beside the plain computation they are tested against, in the same run.
//!
//! Then the controller step against its horizon: τ = 10 ms, 100 ms and 1 s at periods of 1 ms and
//! 0.1 ms (10 to 10 000 buffered commands), with command stamps on the control grid (lockstep)
//! and jittered off it (the real rig), each step timed on its own beside the same step with the
//! predictor off, and the prediction alone beside the per-interval recursion it replaced, on the
//! same buffer, measured in the same run.

use serde::Serialize;
use std::fmt::Write as _;
use std::hint::black_box;
use std::time::Instant;
use twip_config::Scenario;
use twip_controller::predictor::IssuedCommand;
use twip_controller::{Controller, Design, LawOptions, Measurement};
use twip_plant::Plant;
use twip_shared_types::ns_to_seconds;

/// Distribution of one timed operation, ns.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Timing {
    /// What was timed.
    pub name: String,
    /// Operations timed.
    pub count: u64,
    /// Mean over all operations (batch total / count), ns.
    pub mean_ns: f64,
    /// Fastest batch mean, ns.
    pub min_ns: f64,
    /// Median of per-batch means, ns.
    pub p50_ns: f64,
    /// 90th percentile of per-batch means, ns.
    pub p90_ns: f64,
    /// 99th percentile of per-batch means, ns.
    pub p99_ns: f64,
    /// 99.9th percentile of per-batch means, ns.
    pub p999_ns: f64,
    /// Standard deviation of the batch means, ns.
    pub stddev_ns: f64,
    /// Slowest batch mean, ns.
    pub max_ns: f64,
    /// The budget this operation has, ns.
    pub budget_ns: f64,
    /// mean / budget.
    pub share_of_budget: f64,
}

/// Everything `bench` measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BenchResults {
    /// Cost of one `Instant::now()` pair, ns: the floor under every per-batch figure.
    pub clock_overhead_ns: f64,
    /// One controller step.
    pub controller_step: Timing,
    /// One plant RK4 step.
    pub plant_step: Timing,
    /// The whole scenario in lockstep (one "operation" = one run).
    pub scenario: Timing,
    /// The baseline: the same run by the plain computation ([`twip_lockstep::sim::run_plain`]).
    pub scenario_plain: Timing,
    /// The baseline: one plant step by the plain RK4 ([`Plant::advance_plain`]).
    pub plant_step_plain: Timing,
    /// The controller step against the prediction horizon.
    pub horizon: Vec<HorizonCase>,
    /// Simulated seconds per wall-clock second in lockstep.
    pub real_time_factor: f64,
    /// The scenario's simulated length, s.
    pub scenario_duration_s: f64,
}

/// Times the cores on `scenario`; `quick` runs a few repetitions only.
pub fn run(scenario: &Scenario, quick: bool) -> anyhow::Result<BenchResults> {
    let (batches, batch) = if quick { (20, 200) } else { (400, 1000) };
    let scenario_runs = if quick { 2 } else { 15 };
    let clock_overhead_ns = clock_overhead();

    // Realistic inputs: the states of one lockstep run of the scenario.
    let reference = twip_lockstep::sim::run(scenario)?;
    let states: Vec<[f64; 4]> = reference.rows.iter().map(|r| r.state).collect();
    let design = Design::new(scenario.design)?;
    let period = scenario.period_ns;
    let mut controller = Controller::new(design, scenario.law, 0);
    let mut k = 0u64;
    let controller_means = time_batches(batches, batch, || {
        let now = k * period;
        let state = states[(k as usize) % states.len()];
        black_box(controller.step(&Measurement { sampled_ns: now, state }, now));
        k += 1;
    });

    let mut plant = Plant::new(scenario.plant, 0);
    let mut issued = 0u64;
    let plant_means = time_batches(batches, batch, || {
        if plant.time_ns() >= issued * period {
            plant.command(issued * period, 0.5);
            issued += 1;
        }
        black_box(plant.advance());
        if plant.fall().is_some() {
            plant = Plant::new(scenario.plant, 0);
            issued = 0;
        }
    });

    let mut plant = Plant::new(scenario.plant, 0);
    let mut issued = 0u64;
    let plant_plain_means = time_batches(batches, batch, || {
        if plant.time_ns() >= issued * period {
            plant.command(issued * period, 0.5);
            issued += 1;
        }
        black_box(plant.advance_plain());
        if plant.fall().is_some() {
            plant = Plant::new(scenario.plant, 0);
            issued = 0;
        }
    });

    // The fast run and its plain baseline alternate, so both see the same machine.
    let timed = |op: &dyn Fn(&Scenario) -> Result<twip_lockstep::sim::SimRun, twip_controller::DesignError>| {
        let started = Instant::now();
        let _ = black_box(op(black_box(scenario)));
        started.elapsed().as_nanos() as f64
    };
    timed(&twip_lockstep::sim::run); // warm-up, discarded
    let (mut scenario_means, mut scenario_plain_means) = (Vec::new(), Vec::new());
    for _ in 0..scenario_runs {
        scenario_means.push(timed(&twip_lockstep::sim::run));
        scenario_plain_means.push(timed(&twip_lockstep::sim::run_plain));
    }
    let mut horizon = Vec::new();
    for delay_s in HORIZON_DELAYS_S {
        for period_ns in HORIZON_PERIODS_NS {
            for jittered in [false, true] {
                horizon.push(horizon_case(scenario, &states, delay_s, period_ns, jittered, quick)?);
            }
        }
    }
    let scenario_duration_s = ns_to_seconds(scenario.duration_ns);
    // The target: 25 ms for the paper's 25 s scenario (issue 12), in proportion for others.
    let scenario_budget_ns = 25e6 * scenario_duration_s / 25.0;
    let scenario_timing = summarize("lockstep scenario", &scenario_means, 1, scenario_budget_ns);
    Ok(BenchResults {
        clock_overhead_ns,
        controller_step: summarize("controller step", &controller_means, batch, period as f64),
        plant_step: summarize("plant RK4 step", &plant_means, batch, scenario.plant.step_ns as f64),
        real_time_factor: scenario_duration_s / (scenario_timing.p50_ns * 1e-9),
        scenario: scenario_timing,
        scenario_plain: summarize("lockstep plain", &scenario_plain_means, 1, scenario_budget_ns),
        plant_step_plain: summarize(
            "plant plain RK4 step",
            &plant_plain_means,
            batch,
            scenario.plant.step_ns as f64,
        ),
        scenario_duration_s,
        horizon,
    })
}

/// The delays of the horizon cases, s.
const HORIZON_DELAYS_S: [f64; 3] = [0.01, 0.1, 1.0];
/// The control periods of the horizon cases, ns.
const HORIZON_PERIODS_NS: [u64; 2] = [1_000_000, 100_000];

/// One controller step at one horizon, each step timed on its own.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HorizonCase {
    /// Design and predictor delay τ, s.
    pub delay_s: f64,
    /// Control period, ns.
    pub period_ns: u64,
    /// Command stamps off the grid (the rig: issued at the deadline plus a wake-up jitter).
    pub jittered: bool,
    /// The step with the predictor.
    pub step: Timing,
    /// The baseline: the same step with the predictor off.
    pub predictor_off: Timing,
    /// The prediction alone (and the command's record), as the step does it.
    pub predict: Timing,
    /// The baseline: the same by one interval map per buffered command.
    pub predict_per_interval: Timing,
}

impl HorizonCase {
    fn tag(&self) -> String {
        format!(
            "tau{}ms/{}us/{}",
            self.delay_s * 1e3,
            self.period_ns / 1_000,
            if self.jittered { "jitter" } else { "grid" }
        )
    }
}

/// Times `Controller::step` at `delay_s` and `period_ns`, after a warm-up that fills the buffer.
///
/// The measurement is stamped on the grid (kT, as the plant samples); the step runs at kT, or
/// with `jittered` at kT plus 5–45 % of a period, as a woken real-time loop would.
fn horizon_case(
    scenario: &Scenario,
    states: &[[f64; 4]],
    delay_s: f64,
    period_ns: u64,
    jittered: bool,
    quick: bool,
) -> anyhow::Result<HorizonCase> {
    let mut params = scenario.design;
    params.delay_s = delay_s;
    let design = Design::new(params)?;
    let window = twip_shared_types::seconds_to_ns(delay_s) / period_ns;
    let warm_up = window + 200;
    let (steps, limit_s) = if quick { (2_000, 0.3) } else { (20_000, 3.0) };
    let stamps = |k: u64| {
        let sampled_ns = k * period_ns;
        let jitter = if jittered {
            ((0.05 + 0.4 * unit_hash(k)) * period_ns as f64) as u64
        } else {
            0
        };
        (sampled_ns, sampled_ns + jitter)
    };
    // Times `op(k)` for k from the warm-up on, each call on its own, for `steps` or `limit_s`.
    let time = |op: &mut dyn FnMut(u64)| {
        let started = Instant::now();
        let mut times = Vec::with_capacity(steps);
        for k in warm_up..warm_up + steps as u64 {
            let t = Instant::now();
            op(k);
            times.push(t.elapsed().as_nanos() as f64);
            if times.len() >= 200 && started.elapsed().as_secs_f64() > limit_s {
                break;
            }
        }
        times
    };
    let warmed = |predictor: bool| {
        let law = LawOptions {
            predictor,
            period_ns,
            ..scenario.law
        };
        let mut controller = Controller::new(design.clone(), law, 0);
        for k in 0..warm_up {
            let (sampled_ns, now) = stamps(k);
            let state = states[(k as usize) % states.len()];
            controller.step(&Measurement { sampled_ns, state }, now);
        }
        controller
    };
    let step_times = |mut controller: Controller| {
        time(&mut |k| {
            let (sampled_ns, now) = stamps(k);
            let state = states[(k as usize) % states.len()];
            black_box(controller.step(&Measurement { sampled_ns, state }, now));
        })
    };
    let on = warmed(true);
    let predictor = on.predictor().clone();
    let with = step_times(on);
    let without = step_times(warmed(false));
    // The predictor alone, chunked and per interval, on the same buffer and the same stream.
    let delay_ns = twip_shared_types::seconds_to_ns(delay_s);
    let predict_times = |per_interval: bool| {
        let mut p = predictor.clone();
        time(&mut |k| {
            let (sampled_ns, now) = stamps(k);
            let x = nalgebra::Vector4::from(states[(k as usize) % states.len()]);
            let prediction = if per_interval {
                p.predict_per_interval(&x, sampled_ns, now + delay_ns)
            } else {
                p.predict(&x, sampled_ns, now + delay_ns)
            };
            black_box(prediction);
            let torque_nm = if unit_hash(k ^ 1) < 0.5 { 7.0 } else { -7.0 };
            p.record(IssuedCommand {
                issued_ns: now,
                torque_nm,
            });
        })
    };
    let chunked = predict_times(false);
    let per_interval = predict_times(true);
    let budget = period_ns as f64;
    Ok(HorizonCase {
        delay_s,
        period_ns,
        jittered,
        step: summarize("controller step", &with, 1, budget),
        predictor_off: summarize("controller step, predictor off", &without, 1, budget),
        predict: summarize("prediction + record", &chunked, 1, budget),
        predict_per_interval: summarize("prediction per interval + record", &per_interval, 1, budget),
    })
}

/// A number in [0, 1) from `k` (splitmix64): a repeatable jitter.
fn unit_hash(k: u64) -> f64 {
    let mut z = k.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// Mean ns per operation of each of `batches` batches of `batch` calls.
fn time_batches(batches: usize, batch: usize, mut op: impl FnMut()) -> Vec<f64> {
    for _ in 0..batch.min(100) {
        op(); // warm-up, discarded
    }
    (0..batches)
        .map(|_| {
            let start = Instant::now();
            for _ in 0..batch {
                op();
            }
            start.elapsed().as_nanos() as f64 / batch as f64
        })
        .collect()
}

fn clock_overhead() -> f64 {
    let n = 10_000;
    let start = Instant::now();
    for _ in 0..n {
        black_box(Instant::now());
    }
    start.elapsed().as_nanos() as f64 / n as f64
}

fn summarize(name: &str, means: &[f64], batch: usize, budget_ns: f64) -> Timing {
    let mut sorted = means.to_vec();
    sorted.sort_by(f64::total_cmp);
    let pick = |q: f64| sorted[((sorted.len() - 1) as f64 * q).round() as usize];
    let mean = means.iter().sum::<f64>() / means.len() as f64;
    let variance = means.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / means.len() as f64;
    Timing {
        name: name.into(),
        count: (means.len() * batch) as u64,
        mean_ns: mean,
        min_ns: pick(0.0),
        p50_ns: pick(0.5),
        p90_ns: pick(0.9),
        p99_ns: pick(0.99),
        p999_ns: pick(0.999),
        stddev_ns: variance.sqrt(),
        max_ns: pick(1.0),
        budget_ns,
        share_of_budget: mean / budget_ns,
    }
}

impl BenchResults {
    /// The figures as rows of the bench's common schema (group `compute`). There is no baseline
    /// series: each states its budget and share of it in `conditions`.
    pub fn series(&self) -> Vec<super::Series> {
        let row = |t: &Timing, metric: &str, what: &str| super::Series {
            name: format!("compute/{what}/{metric}"),
            group: "compute".into(),
            transport: String::new(),
            payload_bytes: 0,
            rate_hz: 0.0,
            conditions: format!(
                "batch means; budget {} ns, share {:.4} %; clock read {:.1} ns",
                t.budget_ns,
                100.0 * t.share_of_budget,
                self.clock_overhead_ns
            ),
            metric: metric.into(),
            count: t.count,
            min_ns: t.min_ns,
            p50_ns: t.p50_ns,
            p90_ns: t.p90_ns,
            p99_ns: t.p99_ns,
            p999_ns: t.p999_ns,
            max_ns: t.max_ns,
            mean_ns: t.mean_ns,
            stddev_ns: t.stddev_ns,
            baseline: String::new(),
            ratio_p50: f64::NAN,
            ratio_p99: f64::NAN,
        };
        let plant_plain = row(&self.plant_step_plain, "step", "plant-rk4-plain");
        let scenario_plain = row(&self.scenario_plain, "run", "lockstep-scenario-plain");
        let mut rows = vec![
            row(&self.controller_step, "step", "controller"),
            plant_plain.clone(),
            row(&self.plant_step, "step", "plant-rk4").against(&plant_plain),
            scenario_plain.clone(),
            row(&self.scenario, "run", "lockstep-scenario").against(&scenario_plain),
        ];
        for case in &self.horizon {
            let conditions = |t: &Timing| {
                format!(
                    "per step; τ = {} s, period {} µs, stamps {}; p99 = {:.2} % of the period; clock read {:.1} ns",
                    case.delay_s,
                    case.period_ns as f64 / 1e3,
                    if case.jittered {
                        "jittered off the grid"
                    } else {
                        "on the grid"
                    },
                    100.0 * t.p99_ns / t.budget_ns,
                    self.clock_overhead_ns
                )
            };
            // Each measurement after its baseline, both under the case's conditions.
            let mut pair = |baseline: (&Timing, &str), measured: (&Timing, &str), metric: &str| {
                let mut base = row(baseline.0, metric, &format!("{}/{}", baseline.1, case.tag()));
                base.conditions = conditions(baseline.0);
                let mut with = row(measured.0, metric, &format!("{}/{}", measured.1, case.tag())).against(&base);
                with.conditions = conditions(measured.0);
                rows.push(base);
                rows.push(with);
            };
            pair(
                (&case.predictor_off, "controller-predictor-off"),
                (&case.step, "controller"),
                "step",
            );
            pair(
                (&case.predict_per_interval, "predictor-per-interval"),
                (&case.predict, "predictor"),
                "predict",
            );
        }
        rows
    }
}

/// A human table of the results.
pub fn table(r: &BenchResults) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "clock read overhead: {:.1} ns (per-step figures below are batch means, so it is amortized)",
        r.clock_overhead_ns
    );
    let _ = writeln!(
        out,
        "{:<20} {:>10} {:>12} {:>12} {:>12} {:>12} {:>14} {:>10}",
        "operation", "count", "mean", "p50", "p99", "max", "budget", "share"
    );
    for t in [
        &r.controller_step,
        &r.plant_step,
        &r.plant_step_plain,
        &r.scenario,
        &r.scenario_plain,
    ] {
        let _ = writeln!(
            out,
            "{:<20} {:>10} {:>12} {:>12} {:>12} {:>12} {:>14} {:>9.4}%",
            t.name,
            t.count,
            human_ns(t.mean_ns),
            human_ns(t.p50_ns),
            human_ns(t.p99_ns),
            human_ns(t.max_ns),
            human_ns(t.budget_ns),
            100.0 * t.share_of_budget
        );
    }
    let _ = writeln!(
        out,
        "budgets: controller = one control period, plant = one RK4 step of simulated time, scenario = 25 ms per 25 s simulated; \"plain\" = the reference computation (library trig at every RK4 stage)"
    );
    let _ = writeln!(
        out,
        "lockstep runs {:.0}× faster than real time ({} s simulated)",
        r.real_time_factor, r.scenario_duration_s
    );
    out
}

fn human_ns(ns: f64) -> String {
    if ns >= 1e6 {
        format!("{:.2} ms", ns / 1e6)
    } else if ns >= 1e3 {
        format!("{:.2} µs", ns / 1e3)
    } else {
        format!("{ns:.1} ns")
    }
}
