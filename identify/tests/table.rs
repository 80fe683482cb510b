//! The acceptance table of docs/identification.md: several known mismatches, the truth against
//! the fit. `cargo test -p twip-identify --test table -- --nocapture` prints it as markdown.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

mod common;

use common::*;
use twip_identify::{Options, ParamKey, identify};
use twip_shared_types::ModelParams;

struct Case {
    name: &'static str,
    truth: Vec<(&'static str, f64)>,
    noise: Option<[f64; 4]>,
}

#[test]
fn acceptance_table() {
    let nominal = nominal(5.0, &[]);
    let cases = [
        Case {
            name: "l +10 %, I_B −10 %, I_w +10 %, τ 5 ms",
            truth: vec![
                ("plant.params.com_height_m", 1.1),
                ("plant.params.body_inertia_kg_m2", 10.8),
                ("plant.params.wheel_inertia_kg_m2", 0.1375),
                ("plant.input_delay_s", 0.005),
            ],
            noise: None,
        },
        Case {
            name: "l +20 %, I_B +30 %, I_w −20 %, τ 12 ms, bias 0.1",
            truth: vec![
                ("plant.params.com_height_m", 1.2),
                ("plant.params.body_inertia_kg_m2", 15.6),
                ("plant.params.wheel_inertia_kg_m2", 0.1),
                ("plant.input_delay_s", 0.012),
                ("plant.disturbance.torque_bias_nm", 0.1),
            ],
            noise: None,
        },
        Case {
            name: "l −15 %, I_B +40 %, I_w +40 %, τ 20 ms, bias −0.2",
            truth: vec![
                ("plant.params.com_height_m", 0.85),
                ("plant.params.body_inertia_kg_m2", 16.8),
                ("plant.params.wheel_inertia_kg_m2", 0.175),
                ("plant.input_delay_s", 0.020),
                ("plant.disturbance.torque_bias_nm", -0.2),
            ],
            noise: None,
        },
        Case {
            name: "l +30 %, I_B −30 %, I_w −40 %, τ 30 ms",
            truth: vec![
                ("plant.params.com_height_m", 1.3),
                ("plant.params.body_inertia_kg_m2", 8.4),
                ("plant.params.wheel_inertia_kg_m2", 0.075),
                ("plant.input_delay_s", 0.030),
            ],
            noise: None,
        },
        Case {
            name: "M +25 %, M_w −20 % (held keys), τ 8 ms",
            truth: vec![
                ("plant.params.body_mass_kg", 10.0),
                ("plant.params.wheel_mass_kg", 3.2),
                ("plant.input_delay_s", 0.008),
            ],
            noise: None,
        },
        Case {
            name: "l +20 %, I_B +30 %, I_w −20 %, τ 12 ms, bias 0.1, noisy states",
            truth: vec![
                ("plant.params.com_height_m", 1.2),
                ("plant.params.body_inertia_kg_m2", 15.6),
                ("plant.params.wheel_inertia_kg_m2", 0.1),
                ("plant.input_delay_s", 0.012),
                ("plant.disturbance.torque_bias_nm", 0.1),
            ],
            noise: Some([2e-4, 5e-3, 1e-4, 2e-3]),
        },
    ];
    let mut table = String::from(
        "| case | τ true → fitted (ms) | τ error (µs) | l (m) | I_B (kg m²) | I_w (kg m²) | bias (N·m) | worst combination error |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for case in &cases {
        let mut trace = recorded(&nominal, &sets(&case.truth));
        if let Some(noise) = case.noise {
            add_noise(&mut trace, noise, 11);
        }
        let options = Options {
            validate: false,
            ..Options::default()
        };
        let fit = identify(&trace, &nominal, &options).unwrap();
        let truth = |key: ParamKey| {
            case.truth
                .iter()
                .find(|(k, _)| *k == key.key())
                .map_or(key.get(&fit.run), |&(_, v)| v)
        };
        let cell = |key: ParamKey| {
            let (t, f) = (truth(key), fit.value(key));
            match key {
                ParamKey::TorqueBias => format!("{t} → {f:.4}"),
                _ if fit.estimate(key).is_some() => format!("{t} → {f:.4} ({:+.2} %)", 100.0 * (f / t - 1.0)),
                _ => format!("{t} (held)"),
            }
        };
        // The combinations eq. (2) sees, from the injected truth (shared-types' own formula).
        let mut params = ModelParams::paper();
        for key in [
            ParamKey::BodyMass,
            ParamKey::WheelMass,
            ParamKey::ComHeight,
            ParamKey::BodyInertia,
            ParamKey::WheelInertia,
        ] {
            let mut values = fit.run;
            values.params = params;
            key.set(&mut values, truth(key));
            params = values.params;
        }
        let t = params.mass_matrix_upright();
        let f = fit.fitted.params.mass_matrix_upright();
        let worst = [rel(f.0, t.0), rel(f.1, t.1), rel(f.2, t.2)]
            .into_iter()
            .fold(0.0, f64::max);
        let tau_err_us = (fit.value(ParamKey::InputDelay) - truth(ParamKey::InputDelay)) * 1e6;
        table.push_str(&format!(
            "| {} | {} → {:.3} | {:+.1} | {} | {} | {} | {} | {:.3} % |\n",
            case.name,
            truth(ParamKey::InputDelay) * 1e3,
            fit.value(ParamKey::InputDelay) * 1e3,
            tau_err_us,
            cell(ParamKey::ComHeight),
            cell(ParamKey::BodyInertia),
            cell(ParamKey::WheelInertia),
            cell(ParamKey::TorqueBias),
            100.0 * worst
        ));
        assert!(tau_err_us.abs() < 500.0, "{}: τ off by {tau_err_us} µs", case.name);
        assert!(
            worst < 0.03,
            "{}: a combination off by {:.2} %",
            case.name,
            100.0 * worst
        );
        assert!(
            (fit.value(ParamKey::TorqueBias) - truth(ParamKey::TorqueBias)).abs() < 0.02,
            "{}",
            case.name
        );
    }
    println!("{table}");
}
