//! `[model]`, `[target]` and `[controller]`: the design's inputs and the control law's options.

use super::cross_keys::Grid;
use crate::checker::{Checker, closed, left_open};
use crate::error::ConfigError;
use crate::scenario::ExternalConfig;
use crate::schema::{
    ControllerSection, DelaySourceName, LaunchFile, LawName, PlantSection, SwitchingLawName, TriggerName,
};
use twip_controller::{BackAndForthTarget, ControlLaw, DesignParams, LawOptions, MeasuredDelayOptions, SwitchingLaw};
use twip_shared_types::seconds_to_ns;

/// The `[model]`, `[target]` and `[controller]` keys, each on its own.
pub(super) fn check(check: &Checker<'_>, file: &LaunchFile) -> Result<(), ConfigError> {
    for (name, value) in file.model.named() {
        check.positive(&format!("model.{name}"), value)?;
    }
    check.finite("target.a", file.target.a)?;
    let c = &file.controller;
    for (i, &q) in c.q.iter().enumerate() {
        check.range(&format!("controller.q[{i}]"), q, closed(0.0, 1e12), "[0, 1e12]")?;
    }
    check.positive("controller.r", c.r)?;
    for (i, &g) in c.g.iter().enumerate() {
        check.finite(&format!("controller.g[{i}]"), g)?;
    }
    check.positive("controller.mu", c.mu)?;
    #[rustfmt::skip]
    let ranges = [
        ("target.alpha", file.target.alpha, left_open(0.0, 100.0), "(0, 100] per second"),
        ("controller.period_s", c.period_s, closed(1e-5, 0.1), "[0.00001, 0.1] seconds"),
        ("controller.design_delay_s", c.design_delay_s, closed(0.0, 1.0), "[0, 1] seconds"),
        ("controller.d", c.d, closed(0.0, 1e9), "[0, 1e9]"),
        ("controller.redesign_tolerance_s", c.redesign_tolerance_s, left_open(0.0, 1.0), "(0, 1] seconds"),
        ("controller.delay_window", c.delay_window as f64, closed(1.0, 10_000.0), "1..=10000 observations"),
        ("controller.max_delay_s", c.max_delay_s, closed(0.0, 1.0), "[0, 1] seconds"),
        ("controller.boundary_width", c.boundary_width, closed(0.0, 1e6), "[0, 1e6]"),
        ("controller.torque_slew_limit_nm_per_s", c.torque_slew_limit_nm_per_s, closed(0.0, 1e9), "[0, 1e9] N·m/s (0 = no limit)"),
        // The real-time rig's.
        ("controller.plant_timeout_s", c.plant_timeout_s, left_open(0.0, 10.0), "(0, 10] seconds"),
        ("controller.lateness_budget_s", c.lateness_budget_s, left_open(0.0, 1.0), "(0, 1] seconds"),
        ("controller.sample_wait_s", c.sample_wait_s, closed(0.0, 1.0), "[0, 1] seconds"),
        ("controller.wake_lead_s", c.wake_lead_s, closed(0.0, 1.0), "[0, 1] seconds"),
    ];
    check.ranges(&ranges)?;
    pid(check, c)?;
    if matches!(c.law, LawName::Lqr | LawName::Pid) && c.delay == DelaySourceName::Measured {
        return Err(check.error_with(
            "controller.delay",
            &["controller.law"],
            "\"measured\"",
            &format!(
                "\"design\" with controller.law = \"{}\" (a baseline without delay compensation has no \
                 predictor to follow a measured delay)",
                c.law.as_str()
            ),
        ));
    }
    Ok(())
}

/// `[controller.pid]` on its own (checked whichever law runs, so a later switch to it works).
fn pid(check: &Checker<'_>, c: &ControllerSection) -> Result<(), ConfigError> {
    let p = &c.pid;
    #[rustfmt::skip]
    let ranges = [
        ("controller.pid.pitch_kp", p.pitch_kp, closed(0.0, 1e6), "[0, 1e6] N·m/rad"),
        ("controller.pid.pitch_ki", p.pitch_ki, closed(0.0, 1e6), "[0, 1e6] N·m/(rad·s)"),
        ("controller.pid.pitch_kd", p.pitch_kd, closed(0.0, 1e6), "[0, 1e6] N·m·s/rad"),
        ("controller.pid.position_kp", p.position_kp, closed(0.0, 100.0), "[0, 100] rad/m"),
        ("controller.pid.position_ki", p.position_ki, closed(0.0, 100.0), "[0, 100] rad/(m·s)"),
        ("controller.pid.position_kd", p.position_kd, closed(0.0, 100.0), "[0, 100] rad·s/m"),
        ("controller.pid.derivative_filter_s", p.derivative_filter_s, closed(0.0, 1.0), "[0, 1] seconds"),
        ("controller.pid.max_pitch_rad", p.max_pitch_rad, left_open(0.0, 1.5), "(0, 1.5] rad"),
    ];
    check.ranges(&ranges)
}

/// The built-in law `controller.law` names (`None` for `"external"`, the user's process).
pub(super) fn control_law(c: &ControllerSection) -> Option<ControlLaw> {
    match c.law {
        LawName::Paper => Some(ControlLaw::Paper),
        LawName::Lqr => Some(ControlLaw::Lqr),
        LawName::Pid => Some(ControlLaw::Pid(c.pid.gains())),
        LawName::External => None,
    }
}

/// The design's inputs, as the law runs them (the baselines' without delay).
pub(super) fn design(file: &LaunchFile) -> DesignParams {
    let c = &file.controller;
    let params = DesignParams {
        model: file.model,
        delay_s: c.design_delay_s,
        q_diag: c.q,
        r: c.r,
        g: c.g,
        mu: c.mu,
        d: c.d,
        target: BackAndForthTarget {
            a: file.target.a,
            alpha: file.target.alpha,
        },
    };
    control_law(c).map_or(params, |law| law.design_params(params))
}

/// The control law's run-time options, as the law runs them (the baselines' without predictor
/// and switching).
pub(super) fn law(c: &ControllerSection, p: &PlantSection, grid: &Grid) -> LawOptions {
    let options = LawOptions {
        switching: c.switching,
        switching_law: match c.switching_law {
            SwitchingLawName::Sign => SwitchingLaw::Sign,
            SwitchingLawName::Saturation => SwitchingLaw::Saturation {
                width: c.boundary_width,
            },
        },
        torque_slew_limit_nm_per_s: c.torque_slew_limit_nm_per_s,
        predictor: c.predictor,
        torque_limit_nm: p.torque_limit_nm,
        // Paced by the samples, the step runs at their rate: the predictor's buffer holds a
        // command per sample period when that is the shorter.
        period_ns: match c.trigger {
            TriggerName::Clock => grid.period_ns,
            TriggerName::Sample => grid.period_ns.min(grid.sensor_period_ns),
        },
        max_measurement_age_ns: seconds_to_ns(c.plant_timeout_s).max(grid.period_ns) + grid.sensor_period_ns,
    };
    control_law(c).map_or(options, |law| law.options(options))
}

/// `controller.delay = "measured"`: the estimator's and re-design's settings.
pub(super) fn measured_delay(c: &ControllerSection) -> Option<MeasuredDelayOptions> {
    (c.delay == DelaySourceName::Measured).then(|| MeasuredDelayOptions {
        window: c.delay_window,
        redesign_tolerance_s: c.redesign_tolerance_s,
        max_delay_ns: seconds_to_ns(c.max_delay_s),
    })
}

/// `[controller.external]` on its own, and `law = "external"` against the keys it needs.
pub(super) fn external(check: &Checker<'_>, c: &ControllerSection) -> Result<Option<ExternalConfig>, ConfigError> {
    let e = &c.external;
    #[rustfmt::skip]
    let ranges = [
        ("controller.external.reply_timeout_s", e.reply_timeout_s, left_open(0.0, 1.0), "(0, 1] seconds"),
        ("controller.external.timeout_s", e.timeout_s, left_open(0.0, 10.0), "(0, 10] seconds"),
        ("controller.external.lockstep_timeout_s", e.lockstep_timeout_s, left_open(0.0, 600.0), "(0, 600] seconds"),
        ("controller.external.max_bad_fraction", e.max_bad_fraction, closed(0.0, 1.0), "[0, 1]"),
    ];
    check.ranges(&ranges)?;
    if let Some((i, arg)) = e
        .command
        .iter()
        .enumerate()
        .find(|(_, a)| a.is_empty() || a.contains('\0'))
    {
        return Err(check.error(
            &format!("controller.external.command[{i}]"),
            &format!("{arg:?}"),
            "a non-empty argument without NUL bytes (argv, no shell)",
        ));
    }
    if c.law != LawName::External {
        return Ok(None);
    }
    if e.reply_timeout_s + c.sample_wait_s >= c.period_s {
        return Err(check.inconsistent_with(
            ("controller.external.reply_timeout_s", e.reply_timeout_s),
            ("controller.period_s", c.period_s),
            &["controller.sample_wait_s"],
            "the reply must come within the period, after the wait for the sample: \
             reply_timeout_s + sample_wait_s < period_s",
        ));
    }
    if c.delay == DelaySourceName::Measured {
        return Err(check.error_with(
            "controller.delay",
            &["controller.law"],
            "\"measured\"",
            "\"design\" with controller.law = \"external\" (the predictor is the external controller's own)",
        ));
    }
    Ok(Some(ExternalConfig {
        command: e.command.clone(),
        reply_timeout_ns: seconds_to_ns(e.reply_timeout_s),
        timeout_ns: seconds_to_ns(e.timeout_s),
        lockstep_timeout_ns: seconds_to_ns(e.lockstep_timeout_s),
        max_bad_fraction: e.max_bad_fraction,
    }))
}
