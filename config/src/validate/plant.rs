//! `[plant]` and its subsections: the simulated TWIP, into the plant core's [`PlantConfig`].

use crate::checker::Checker;
use crate::error::ConfigError;
use crate::schema::{JitterName, LaunchFile, PlantModeName, PlantSection};
use twip_plant::{DelayVariation, Disturbance, Jitter, PlantConfig, PlantMode, Push};
use twip_shared_types::{ModelParams, TimeNs, seconds_to_ns};

/// The `[plant]` keys, each on its own (`[plant.params]` over `[model]`).
pub(super) fn check(check: &Checker<'_>, file: &LaunchFile) -> Result<(), ConfigError> {
    for (name, value) in file.plant.params.apply(&file.model).named() {
        check.positive(&format!("plant.params.{name}"), value)?;
    }
    let p = &file.plant;
    check.range("plant.step_s", p.step_s, 1e-6, true, 0.01, "[0.000001, 0.01] seconds")?;
    check.range("plant.input_delay_s", p.input_delay_s, 0.0, true, 1.0, "[0, 1] seconds")?;
    check.range(
        "plant.delay.jitter_s",
        p.delay.jitter_s,
        0.0,
        true,
        1.0,
        "[0, 1] seconds",
    )?;
    check.range(
        "plant.delay.drift_s_per_s",
        p.delay.drift_s_per_s,
        -0.1,
        true,
        0.1,
        "[-0.1, 0.1] s per s",
    )?;
    check.range(
        "plant.fall_angle_rad",
        p.fall_angle_rad,
        0.0,
        false,
        std::f64::consts::FRAC_PI_2,
        "(0, π/2] rad: beyond horizontal the body is down",
    )?;
    check.positive("plant.torque_limit_nm", p.torque_limit_nm)?;
    for (i, &x) in p.initial_state.iter().enumerate() {
        check.finite(&format!("plant.initial_state[{i}]"), x)?;
    }
    check_disturbance(check, p)?;
    check.range(
        "plant.sensor_period_s",
        p.sensor_period_s,
        1e-6,
        true,
        1.0,
        "[0.000001, 1] seconds",
    )?;
    check.range(
        "plant.controller_timeout_s",
        p.controller_timeout_s,
        0.0,
        false,
        10.0,
        "(0, 10] seconds",
    )
}

/// `[plant.disturbance]`.
fn check_disturbance(check: &Checker<'_>, p: &PlantSection) -> Result<(), ConfigError> {
    let d = &p.disturbance;
    for (i, &f) in d.f.iter().enumerate() {
        check.finite(&format!("plant.disturbance.f[{i}]"), f)?;
    }
    check.range("plant.disturbance.omega_hz", d.omega_hz, 0.0, true, 1e6, "[0, 1e6] Hz")?;
    check.finite("plant.disturbance.torque_bias_nm", d.torque_bias_nm)?;
    check.finite("plant.disturbance.push_nm", d.push_nm)?;
    check.range(
        "plant.disturbance.push_at_s",
        d.push_at_s,
        0.0,
        true,
        3600.0,
        "[0, 3600] seconds",
    )?;
    check.range(
        "plant.disturbance.push_for_s",
        d.push_for_s,
        0.0,
        true,
        3600.0,
        "[0, 3600] seconds",
    )
}

/// The plant core's configuration, from keys already checked; `step_ns` is `plant.step_s`.
pub(super) fn config(p: &PlantSection, model: &ModelParams, step_ns: TimeNs) -> PlantConfig {
    let d = &p.disturbance;
    let push = (d.push_nm != 0.0 && d.push_for_s > 0.0).then(|| Push {
        torque_nm: d.push_nm,
        start_ns: seconds_to_ns(d.push_at_s),
        duration_ns: seconds_to_ns(d.push_for_s),
    });
    PlantConfig {
        params: p.params.apply(model),
        mode: match p.mode {
            PlantModeName::Nonlinear => PlantMode::Nonlinear,
            PlantModeName::Linear => PlantMode::Linear,
        },
        step_ns,
        input_delay_ns: seconds_to_ns(p.input_delay_s),
        delay: DelayVariation {
            jitter: match p.delay.jitter {
                JitterName::None => Jitter::None,
                JitterName::Uniform => Jitter::Uniform,
                JitterName::Normal => Jitter::Normal,
                JitterName::Exponential => Jitter::Exponential,
            },
            jitter_ns: p.delay.jitter_s * 1e9,
            seed: p.delay.seed,
            drift_s_per_s: p.delay.drift_s_per_s,
        },
        torque_limit_nm: p.torque_limit_nm,
        fall_angle_rad: p.fall_angle_rad,
        disturbance: Disturbance {
            f: d.f,
            omega_hz: d.omega_hz,
            torque_bias_nm: d.torque_bias_nm,
            push,
        },
        initial_state: p.initial_state,
    }
}
