//! The fit on a noisy recording (the bridge's estimate of the state).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

mod common;

use common::*;
use twip_identify::{Options, ParamKey, identify};

#[test]
fn recovers_the_plant_and_the_delay_from_noisy_states() {
    let nominal = nominal(6.0, &[]);
    let truth = [
        ("plant.params.com_height_m", 1.15),
        ("plant.params.body_inertia_kg_m2", 15.0),
        ("plant.params.wheel_inertia_kg_m2", 0.1),
        ("plant.input_delay_s", 0.022),
        ("plant.disturbance.torque_bias_nm", 0.15),
    ];
    let mut trace = recorded(&nominal, &sets(&truth));
    // An estimate's noise: 0.2 mrad, 5 mrad/s, 0.1 mm, 2 mm/s (white, per sample).
    add_noise(&mut trace, [2e-4, 5e-3, 1e-4, 2e-3], 7);
    let fit = identify(&trace, &nominal, &Options::default()).unwrap();
    println!("{}", fit.report());
    for (key, value) in truth {
        let key: ParamKey = key.parse().unwrap();
        let e = fit.estimate(key).unwrap_or_else(|| panic!("{key} fitted"));
        match key {
            ParamKey::InputDelay => assert!((e.value - value).abs() < 0.5e-3, "τ {e:?}"),
            ParamKey::TorqueBias => assert!((e.value - value).abs() < 0.03, "bias {e:?}"),
            _ => assert!(rel(e.value, value) < 0.05, "{key}: {e:?}"),
        }
        // The standard error is honest: the truth within four of them.
        assert!((e.value - value).abs() < 4.0 * e.std_error, "{key}: {e:?} vs {value}");
    }
}
