//! End to end: sensor-to-actuation latency in the full three-process rig, beyond the injected τ.
//!
//! Runs `twip-rig launch` on the configured scenario (its own rig name, a short duration) and
//! reads the timing the processes measured themselves from the monitor's `summary.json`.

use super::{BenchOptions, Series};
use crate::config::Scenario;
use anyhow::Context;
use std::process::{Command, Stdio};
use twip_shared_types::payload::LatencySummary;

/// Runs the rig once and returns its end-to-end series.
pub fn run(scenario: &Scenario, opts: &BenchOptions) -> anyhow::Result<Vec<Series>> {
    run_variant(scenario, opts, "", &[])
}

/// Runs the rig once with `extra` overrides; `variant` (e.g. `hardware-`) prefixes the series'
/// names and the rig's scratch folder.
pub fn run_variant(
    scenario: &Scenario,
    opts: &BenchOptions,
    variant: &str,
    extra: &[String],
) -> anyhow::Result<Vec<Series>> {
    let out = opts.scratch.join(format!("{variant}end-to-end"));
    let duration_s = if opts.quick { 2.0 } else { 20.0 };
    let rig_name = format!("{}_{}e2e", opts.run_id, variant.replace('-', "_"));
    let mut sets = vec![
        format!("rig.name={rig_name}"),
        format!("rig.out_dir=\"{}\"", out.display()),
        format!("rig.duration_s={duration_s}"),
        "rig.max_deadline_miss_fraction=1".to_string(),
    ];
    sets.extend_from_slice(extra);
    let mut command = Command::new(&opts.exe);
    // The rig's own report goes to stderr: stdout carries the bench's table or JSON.
    command
        .arg("launch")
        .arg(&scenario.source)
        .stdout(Stdio::from(std::io::stderr()));
    for s in &sets {
        command.arg("--set").arg(s);
    }
    let status = command
        .status()
        .context("cannot run the rig for the end-to-end benchmark")?;
    crate::rig::transport::remove_rig_files(&rig_name);
    if !status.success() {
        anyhow::bail!("the rig run for the end-to-end benchmark failed ({status})");
    }
    let text = std::fs::read_to_string(out.join("summary.json")).context("the rig left no summary.json")?;
    let summary: serde_json::Value = serde_json::from_str(&text)?;
    let latency = |role: &str, key: &str| -> anyhow::Result<LatencySummary> {
        let value = summary
            .pointer(&format!("/timing/{role}/{key}"))
            .with_context(|| format!("summary.json has no timing.{role}.{key}"))?;
        Ok(serde_json::from_value(value.clone())?)
    };
    let tau = scenario.plant.input_delay_ns;
    let rate = 1e9 / scenario.period_ns as f64;
    let conditions = format!(
        "full rig, {duration_s} s, τ = {} ms, rig.out_dir {}",
        tau / 1_000_000,
        out.display()
    );
    let series = |name: &str, metric: &str, s: &LatencySummary| {
        let mut row = Series::from_summary(
            format!("end-to-end/{variant}{name}/{}Hz", rate.round()),
            "end-to-end",
            metric,
            s,
        );
        row.transport = "iceoryx2-poll".into();
        row.rate_hz = rate;
        row.conditions = conditions.clone();
        row
    };
    Ok(vec![
        series(
            "sensor-to-actuation-beyond-tau",
            "sensor-to-actuation - tau",
            &minus(&latency("plant", "sensor_to_actuation")?, tau),
        ),
        series(
            "achieved-delay-beyond-tau",
            "achieved delay - tau",
            &minus(&latency("plant", "achieved_delay")?, tau),
        ),
        series(
            "controller-sample-age",
            "sample age",
            &latency("controller", "sample_age")?,
        ),
        series(
            "controller-wake-lateness",
            "wake-lateness",
            &latency("controller", "wake_lateness")?,
        ),
        series(
            "plant-wake-lateness",
            "wake-lateness",
            &latency("plant", "wake_lateness")?,
        ),
    ])
}

/// A distribution shifted down by `offset_ns` (saturating at 0).
fn minus(s: &LatencySummary, offset_ns: u64) -> LatencySummary {
    LatencySummary {
        count: s.count,
        min_ns: s.min_ns.saturating_sub(offset_ns),
        p50_ns: s.p50_ns.saturating_sub(offset_ns),
        p90_ns: s.p90_ns.saturating_sub(offset_ns),
        p99_ns: s.p99_ns.saturating_sub(offset_ns),
        p999_ns: s.p999_ns.saturating_sub(offset_ns),
        max_ns: s.max_ns.saturating_sub(offset_ns),
        mean_ns: (s.mean_ns - offset_ns as f64).max(0.0),
        stddev_ns: s.stddev_ns,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shifting_keeps_the_order_and_saturates() {
        let s = LatencySummary {
            count: 3,
            min_ns: 10_000_010,
            p50_ns: 10_000_020,
            p90_ns: 10_000_030,
            p99_ns: 10_000_040,
            p999_ns: 10_000_050,
            max_ns: 10_000_060,
            mean_ns: 10_000_025.0,
            stddev_ns: 7.0,
        };
        let d = minus(&s, 10_000_000);
        assert_eq!((d.min_ns, d.p50_ns, d.max_ns), (10, 20, 60));
        assert_eq!(d.mean_ns, 25.0);
        assert_eq!(minus(&s, u64::MAX).max_ns, 0);
    }
}
