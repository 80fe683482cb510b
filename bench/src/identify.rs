//! The cost of `twip-rig identify`: fitting a recorded run of the scenario (25 s; 5 s with
//! `--quick`) against one lockstep run of the same scenario, both measured in this bench run.
//!
//! The recording is the scenario's own lockstep run with a known mismatch (l + 20 %, τ + 5 ms,
//! a 0.1 N·m bias); the fit starts from the scenario's plant, without its lockstep validation
//! (which adds two lockstep runs).

use crate::Series;
use anyhow::Context;
use std::time::Instant;
use twip_config::Scenario;
use twip_identify::{Options, Trace, identify};

/// One row of the common schema from wall times in ns.
fn series(name: &str, metric: &str, conditions: String, times_ns: &[f64]) -> Series {
    let mut sorted = times_ns.to_vec();
    sorted.sort_by(f64::total_cmp);
    let pick = |q: f64| sorted[((sorted.len() - 1) as f64 * q).round() as usize];
    let mean = sorted.iter().sum::<f64>() / sorted.len() as f64;
    let variance = sorted.iter().map(|t| (t - mean).powi(2)).sum::<f64>() / sorted.len() as f64;
    Series {
        name: name.into(),
        group: "identify".into(),
        transport: String::new(),
        payload_bytes: 0,
        rate_hz: 0.0,
        conditions,
        metric: metric.into(),
        count: sorted.len() as u64,
        min_ns: pick(0.0),
        p50_ns: pick(0.5),
        p90_ns: pick(0.9),
        p99_ns: pick(0.99),
        p999_ns: pick(0.999),
        max_ns: pick(1.0),
        mean_ns: mean,
        stddev_ns: variance.sqrt(),
        baseline: String::new(),
        ratio_p50: f64::NAN,
        ratio_p99: f64::NAN,
    }
}

/// The fit's wall time against one lockstep run's, as two series (the fit's ratio against the
/// run's).
pub fn run(scenario: &Scenario, quick: bool) -> anyhow::Result<Vec<Series>> {
    let duration_s = if quick { 5.0 } else { 25.0 };
    let nominal = scenario.with_overrides(&[format!("rig.duration_s={duration_s}")])?;
    let p = nominal.plant;
    let truth = nominal.with_overrides(&[
        format!("plant.params.com_height_m={}", 1.2 * p.params.com_height_m),
        format!("plant.input_delay_s={}", p.input_delay_ns as f64 * 1e-9 + 0.005),
        format!(
            "plant.disturbance.torque_bias_nm={}",
            p.disturbance.torque_bias_nm + 0.1
        ),
    ])?;
    let (runs, fits) = if quick { (3, 1) } else { (5, 3) };
    let mut run_ns = Vec::new();
    let mut recording = None;
    for _ in 0..runs {
        let t0 = Instant::now();
        let run = twip_lockstep::sim::run(&truth)?;
        run_ns.push(t0.elapsed().as_nanos() as f64);
        recording = Some(run);
    }
    let trace = Trace::from_run(&recording.context("no lockstep run")?);
    let options = Options {
        validate: false,
        ..Options::default()
    };
    let mut fit_ns = Vec::new();
    let mut iterations = 0;
    for _ in 0..fits {
        let t0 = Instant::now();
        let fit = identify(&trace, &nominal, &options)?;
        fit_ns.push(t0.elapsed().as_nanos() as f64);
        iterations = fit.iterations;
    }
    let size = format!("{duration_s:.0}s");
    let baseline = series(
        &format!("identify/lockstep-run/run/{size}"),
        "run",
        format!("one lockstep run of the scenario, {duration_s} s simulated"),
        &run_ns,
    );
    let fit = series(
        &format!("identify/fit/run/{size}"),
        "run",
        format!(
            "identify {duration_s} s of it ({iterations} LM iterations, segments of {} s, τ grid to {} s, no validation); {} threads",
            options.segment_s,
            options.max_delay_s,
            std::thread::available_parallelism().map_or(1, |n| n.get())
        ),
        &fit_ns,
    )
    .against(&baseline);
    Ok(vec![baseline, fit])
}
