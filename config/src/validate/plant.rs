//! `[plant]` and its subsections: the simulated TWIP, into the plant core's [`PlantConfig`].

use crate::checker::{Checker, closed, left_open};
use crate::error::ConfigError;
use crate::schema::{JitterName, LaunchFile, PlantModeName, PlantSection};
use std::f64::consts::FRAC_PI_2;
use twip_plant::{DelayVariation, Disturbance, Jitter, PlantConfig, PlantMode, Push};
use twip_shared_types::{ModelParams, TimeNs, seconds_to_ns};

/// The `[plant]` keys, each on its own (`[plant.params]` over `[model]`).
pub(super) fn check(check: &Checker<'_>, file: &LaunchFile) -> Result<(), ConfigError> {
    for (name, value) in file.plant.params.apply(&file.model).named() {
        check.positive(&format!("plant.params.{name}"), value)?;
    }
    let p = &file.plant;
    let d = &p.disturbance;
    check.positive("plant.torque_limit_nm", p.torque_limit_nm)?;
    for (i, &x) in p.initial_state.iter().enumerate() {
        check.finite(&format!("plant.initial_state[{i}]"), x)?;
    }
    for (i, &f) in d.f.iter().enumerate() {
        check.finite(&format!("plant.disturbance.f[{i}]"), f)?;
    }
    check.finite("plant.disturbance.torque_bias_nm", d.torque_bias_nm)?;
    check.finite("plant.disturbance.push_nm", d.push_nm)?;
    #[rustfmt::skip]
    let ranges = [
        ("plant.step_s", p.step_s, closed(1e-6, 0.01), "[0.000001, 0.01] seconds"),
        ("plant.input_delay_s", p.input_delay_s, closed(0.0, 1.0), "[0, 1] seconds"),
        ("plant.delay.jitter_s", p.delay.jitter_s, closed(0.0, 1.0), "[0, 1] seconds"),
        ("plant.delay.drift_s_per_s", p.delay.drift_s_per_s, closed(-0.1, 0.1), "[-0.1, 0.1] s per s"),
        ("plant.fall_angle_rad", p.fall_angle_rad, left_open(0.0, FRAC_PI_2), "(0, π/2] rad: beyond horizontal the body is down"),
        ("plant.disturbance.omega_hz", d.omega_hz, closed(0.0, 1e6), "[0, 1e6] Hz"),
        ("plant.disturbance.push_at_s", d.push_at_s, closed(0.0, 3600.0), "[0, 3600] seconds"),
        ("plant.disturbance.push_for_s", d.push_for_s, closed(0.0, 3600.0), "[0, 3600] seconds"),
        // The real-time rig's.
        ("plant.sensor_period_s", p.sensor_period_s, closed(1e-6, 1.0), "[0.000001, 1] seconds"),
        ("plant.controller_timeout_s", p.controller_timeout_s, left_open(0.0, 10.0), "(0, 10] seconds"),
    ];
    check.ranges(&ranges)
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
