//! End to end: sensor-to-actuation latency in the full three-process rig, beyond the injected τ.
//!
//! Runs `twip-rig launch` on the configured scenario (its own rig name, a short duration) and
//! reads the timing the processes measured themselves from the monitor's `summary.json`, and
//! each process's CPU time per second of run (its `cpu` object) against one core kept busy.

use super::{BenchOptions, Series};
use anyhow::Context;
use std::process::{Command, Stdio};
use twip_config::Scenario;
use twip_shared_types::payload::LatencySummary;

/// Runs the rig twice, the controller busy-polling for its state and then asleep on the plant's
/// event (`controller.wake`), and returns both runs' series, the event run's against the poll
/// run's: the wake-up's latency cost beside the CPU time it saves.
///
/// A third run polls without waking early (`controller.wake_lead_s = 0`): the poll run's sample
/// age against it shows what the lead takes out (the controller's own wake-up lateness).
///
/// A fourth runs `examples/external_lqr` as an external controller (`controller.law =
/// "external"`), when it is built: its sensor-to-actuation against the poll run's is the hop
/// an external controller adds (state → client → checked command), with the client's latency
/// on its own.
///
/// A fifth traces every cycle's stages (`rig.trace_s`): `trace-on-…` against `trace-off-…` (the
/// poll run's) is what the trace costs.
pub fn run(scenario: &Scenario, opts: &BenchOptions) -> anyhow::Result<Vec<Series>> {
    let mut rows = run_variant(scenario, opts, "", &["controller.wake=poll".to_string()])?;
    let no_lead = run_variant(
        scenario,
        opts,
        NO_LEAD_VARIANT,
        &[
            "controller.wake=poll".to_string(),
            "controller.wake_lead_s=0".to_string(),
        ],
    )?;
    for row in rows.iter_mut().filter(|r| r.name.contains("controller-sample-age")) {
        let name = row
            .name
            .replacen("end-to-end/", &format!("end-to-end/{NO_LEAD_VARIANT}"), 1);
        if let Some(baseline) = no_lead
            .iter()
            .find(|b| b.name == name && b.p50_ns > 0.0 && b.p99_ns > 0.0)
        {
            *row = row.clone().against(baseline);
        }
    }
    rows.extend(no_lead);
    let event = run_variant(scenario, opts, EVENT_VARIANT, &["controller.wake=event".to_string()])?;
    for row in event {
        let poll_name = row.name.replacen(EVENT_VARIANT, "", 1);
        // A ratio needs a baseline above zero (the achieved delay beyond τ is 0 in both).
        let row = match rows
            .iter()
            .find(|r| r.name == poll_name && r.p50_ns > 0.0 && r.p99_ns > 0.0)
        {
            Some(poll) => row.clone().against(poll),
            None => row,
        };
        rows.push(row);
    }
    rows.extend(traced(scenario, opts, &rows)?);
    rows.extend(external(scenario, opts, &rows)?);
    Ok(rows)
}

/// The prefixes of the stage-trace pair.
const TRACE_OFF: &str = "trace-off-";
const TRACE_ON: &str = "trace-on-";

/// The poll run again with every cycle's stages traced (`rig.trace_s` as long as the run, at
/// most 60 s): its series against the poll run's (trace off, renamed `trace-off-…`): what
/// recording the trace costs the loops' timing.
fn traced(scenario: &Scenario, opts: &BenchOptions, rows: &[Series]) -> anyhow::Result<Vec<Series>> {
    let trace_s = if opts.quick { 2.0 } else { 20.0_f64 }.min(60.0);
    let on = run_variant(
        scenario,
        opts,
        TRACE_ON,
        &["controller.wake=poll".to_string(), format!("rig.trace_s={trace_s}")],
    )?;
    let mut pair = Vec::new();
    for row in on {
        let off_name = row.name.replacen(TRACE_ON, "", 1);
        let Some(off) = rows
            .iter()
            .find(|r| r.name == off_name && r.p50_ns > 0.0 && r.p99_ns > 0.0)
        else {
            continue;
        };
        let mut off = off.clone();
        off.name = row.name.replacen(TRACE_ON, TRACE_OFF, 1);
        pair.push(row.against(&off));
        pair.push(off);
    }
    Ok(pair)
}

/// The prefix of the external controller's run.
const EXTERNAL_VARIANT: &str = "external-";

/// The external-controller run against the poll run's `rows` (none when the example is not
/// built: the bench says how to build it).
fn external(scenario: &Scenario, opts: &BenchOptions, rows: &[Series]) -> anyhow::Result<Vec<Series>> {
    let client = opts
        .exe
        .parent()
        .map(|dir| dir.join("examples").join("external_lqr"))
        .filter(|p| p.exists());
    let Some(client) = client else {
        tracing::warn!(
            "bench: no examples/external_lqr next to {}: the external controller's hop is not measured \
             (cargo build --release --example external_lqr)",
            opts.exe.display()
        );
        return Ok(Vec::new());
    };
    let sets = [
        "controller.wake=poll".to_string(),
        "controller.law=\"external\"".to_string(),
        format!("controller.external.command=[\"{}\"]", client.display()),
        // Stalls of a shared machine are not what this run measures.
        "controller.external.max_bad_fraction=1".to_string(),
        "controller.external.timeout_s=0.5".to_string(),
    ];
    let mut external = run_variant(scenario, opts, EXTERNAL_VARIANT, &sets)?;
    for row in external.iter_mut() {
        let poll_name = row.name.replacen(EXTERNAL_VARIANT, "", 1);
        if let Some(poll) = rows
            .iter()
            .find(|r| r.name == poll_name && r.p50_ns > 0.0 && r.p99_ns > 0.0)
        {
            *row = row.clone().against(poll);
        }
    }
    // The client's latency: its wake-up, compute and the two hops.
    let out = opts.scratch.join(format!("{EXTERNAL_VARIANT}end-to-end"));
    let text = std::fs::read_to_string(out.join("summary.json")).context("the external run left no summary.json")?;
    let summary: serde_json::Value = serde_json::from_str(&text)?;
    let latency: LatencySummary = serde_json::from_value(
        summary
            .pointer("/timing/controller/external_latency")
            .cloned()
            .context("summary.json has no timing.controller.external_latency")?,
    )?;
    let rate = 1e9 / scenario.period_ns as f64;
    let mut row = Series::from_summary(
        format!("end-to-end/{EXTERNAL_VARIANT}client-latency/{}Hz", rate.round()),
        "end-to-end",
        "state sent -> command received",
        &latency,
    );
    row.transport = "iceoryx2-event".into();
    row.rate_hz = rate;
    // Absolute: the built-in law has no such hop (its step is inside the controller's cycle);
    // the hop's cost against the built-in path is the sensor-to-actuation row's ratio above.
    row.conditions = "full rig, examples/external_lqr as controller.law = \"external\": its wake-up, its \
                      compute and both transfers"
        .into();
    external.push(row);
    Ok(external)
}

/// The prefix of the event-wake run's series.
const EVENT_VARIANT: &str = "wake-event-";
/// The prefix of the run polling without a wake lead.
const NO_LEAD_VARIANT: &str = "no-lead-";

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
    // Short: with `controller.wake = "event"` the rig's name is part of a listener's socket path.
    let short: String = variant
        .split_terminator('-')
        .map(|word| format!("{}_", word.get(..3).unwrap_or(word)))
        .collect();
    let rig_name = format!("{}_{short}e2e", opts.run_id);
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
    twip_common::transport::remove_rig_files(&rig_name);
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
    let transport = if extra.iter().any(|s| s == "controller.wake=event") {
        "iceoryx2-event"
    } else {
        "iceoryx2-poll"
    };
    let rate = 1e9 / scenario.period_ns as f64;
    // The lead this run's controller used: its overrides (and its backend) decide it.
    let wake_lead_ns = scenario
        .with_overrides(extra)
        .map_or(scenario.controller_wake_lead_ns(), |s| s.controller_wake_lead_ns());
    let conditions = format!(
        "full rig, {duration_s} s, τ = {} ms, controller.wake_lead_s = {} µs, rig.out_dir {}",
        tau / 1_000_000,
        wake_lead_ns / 1_000,
        out.display()
    );
    let series = |name: &str, metric: &str, s: &LatencySummary| {
        let mut row = Series::from_summary(
            format!("end-to-end/{variant}{name}/{}Hz", rate.round()),
            "end-to-end",
            metric,
            s,
        );
        row.transport = transport.into();
        row.rate_hz = rate;
        row.conditions = conditions.clone();
        row
    };
    let mut rows = vec![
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
    ];
    rows.extend(cpu_series(&summary, variant, &conditions));
    Ok(rows)
}

/// Each process's CPU time per second of run (ns per s, from `summary.json`'s `cpu`) against
/// the baseline of one core busy throughout (1e9 ns per s): the ratio is the cores it used.
/// A process without figures (its report covered no wall time) is left out, with a warning.
fn cpu_series(summary: &serde_json::Value, variant: &str, conditions: &str) -> Vec<Series> {
    let metric = "cpu time per s of run";
    let constant = |name: String, value_ns: f64| {
        let v = value_ns.round() as u64;
        let s = LatencySummary {
            count: 1,
            min_ns: v,
            p50_ns: v,
            p90_ns: v,
            p99_ns: v,
            p999_ns: v,
            max_ns: v,
            mean_ns: value_ns,
            stddev_ns: 0.0,
        };
        Series::from_summary(name, "end-to-end", metric, &s)
    };
    let wall_s = summary.pointer("/cpu/plant/wall_s").and_then(serde_json::Value::as_f64);
    let mut core = constant(format!("end-to-end/{variant}cpu/one-core"), 1e9);
    core.conditions = format!(
        "one core busy for the whole run{}; {conditions}",
        wall_s.map_or(String::new(), |w| format!(" of {w:.3} s"))
    );
    let mut rows = Vec::new();
    for role in ["controller", "plant", "monitor"] {
        let field = |key: &str| {
            summary
                .pointer(&format!("/cpu/{role}/{key}"))
                .and_then(serde_json::Value::as_f64)
        };
        let Some(per_s) = field("cpu_per_s") else {
            tracing::warn!("bench: summary.json has no cpu.{role}.cpu_per_s; no CPU series for the {role}");
            continue;
        };
        let num = |key: &str| field(key).unwrap_or(f64::NAN);
        let mut row = constant(format!("end-to-end/{variant}cpu/{role}"), per_s * 1e9).against(&core);
        row.conditions = format!(
            "user {:.3} s + system {:.3} s over {:.3} s of wall time; {} voluntary, {} involuntary context switches",
            num("user_s"),
            num("system_s"),
            num("wall_s"),
            num("voluntary_switches"),
            num("involuntary_switches")
        );
        rows.push(row);
    }
    rows.insert(0, core);
    rows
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
    fn cpu_series_are_ratios_to_one_core() {
        let summary = serde_json::json!({"cpu": {
            "controller": {"user_s": 1.5, "system_s": 0.5, "wall_s": 10.0, "cpu_per_s": 0.2,
                           "voluntary_switches": 9000, "involuntary_switches": 12},
            "plant": {"user_s": 0.25, "system_s": 0.25, "wall_s": 10.0, "cpu_per_s": 0.05,
                      "voluntary_switches": 10000, "involuntary_switches": 3},
            "monitor": null
        }});
        let rows = cpu_series(&summary, "", "full rig");
        let names: Vec<&str> = rows.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "end-to-end/cpu/one-core",
                "end-to-end/cpu/controller",
                "end-to-end/cpu/plant"
            ]
        );
        assert_eq!(rows[0].p50_ns, 1e9);
        assert!((rows[1].ratio_p50 - 0.2).abs() < 1e-9, "{:?}", rows[1]);
        assert!((rows[2].ratio_p99 - 0.05).abs() < 1e-9, "{:?}", rows[2]);
        assert_eq!(rows[1].baseline, rows[0].name);
        assert!(
            rows[1]
                .conditions
                .contains("user 1.500 s + system 0.500 s over 10.000 s")
        );
    }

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
