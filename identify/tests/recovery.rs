//! The fit recovers a known mismatch injected into the rig's own lockstep runs.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

mod common;

use common::*;
use twip_identify::{Options, ParamKey, identify};

#[test]
fn recovers_the_excited_keys_and_the_delay_without_noise() {
    let nominal = nominal(4.0, &[]);
    // The truth: l, I_B, I_w off by +20 %, −25 %, +35 %, τ = 17.3 ms, a bias of 0.2 N·m.
    let truth = [
        ("plant.params.com_height_m", 1.2),
        ("plant.params.body_inertia_kg_m2", 9.0),
        ("plant.params.wheel_inertia_kg_m2", 0.16875),
        ("plant.input_delay_s", 0.0173),
        ("plant.disturbance.torque_bias_nm", 0.2),
    ];
    let trace = recorded(&nominal, &sets(&truth));
    let fit = identify(&trace, &nominal, &Options::default()).unwrap();
    println!("{}", fit.report());
    println!("{}", fit.toml_block());
    for (key, value) in truth {
        let key: ParamKey = key.parse().unwrap();
        let got = fit.value(key);
        match key {
            ParamKey::InputDelay => assert!((got - value).abs() < 0.5e-3, "τ {got} vs {value}"),
            ParamKey::TorqueBias => assert!((got - value).abs() < 0.01, "bias {got} vs {value}"),
            _ => assert!(rel(got, value) < 0.03, "{key}: {got} vs {value}"),
        }
        assert!(fit.estimate(key).is_some(), "{key} fitted");
    }
    // M and M_w are not separable from l, I_B, I_w: held at the run's values, with a warning.
    for key in [ParamKey::BodyMass, ParamKey::WheelMass] {
        let held = fit.held.iter().find(|h| h.key == key).expect("held");
        assert!(held.why.contains("not separable"), "{}", held.why);
    }
    let v = fit.validation.as_ref().expect("validated");
    for i in 0..4 {
        assert!(v.rms_after[i] < 0.1 * v.rms_before[i], "channel {i}: {v:?}");
    }
    assert!(fit.report().contains("Validation"));
    // The plot of recording, run's plant and fitted plant.
    let dir = std::env::temp_dir().join(format!("twip-identify-plot-{}", std::process::id()));
    let paths = fit.write_plots(&dir).unwrap();
    assert_eq!(paths.len(), 1);
    let bytes = std::fs::read(&paths[0]).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_unperturbed_run_gives_back_the_run_values_without_warnings() {
    let nominal = nominal(3.0, &[]);
    let trace = recorded(&nominal, &[]);
    let fit = identify(&trace, &nominal, &Options::default()).unwrap();
    assert!(fit.warnings.is_empty(), "{:?}", fit.warnings);
    for e in &fit.estimates {
        assert!(
            (e.value - e.run_value).abs() <= 1e-9 * (1.0 + e.run_value.abs()),
            "{e:?}"
        );
    }
}

#[test]
fn the_keys_to_fit_can_be_chosen_a_mass_among_them() {
    // M +20 % and τ = 14 ms; asked for τ and M only, M is the one that moves.
    let nominal = nominal(3.0, &[]);
    let trace = recorded(
        &nominal,
        &sets(&[("plant.params.body_mass_kg", 9.6), ("plant.input_delay_s", 0.014)]),
    );
    let options = Options {
        params: vec![ParamKey::InputDelay, ParamKey::BodyMass],
        validate: false,
        ..Options::default()
    };
    let fit = identify(&trace, &nominal, &options).unwrap();
    assert_eq!(
        fit.estimates.iter().map(|e| e.key).collect::<Vec<_>>(),
        [ParamKey::InputDelay, ParamKey::BodyMass]
    );
    assert!(rel(fit.value(ParamKey::BodyMass), 9.6) < 1e-6, "{}", fit.report());
    assert!((fit.value(ParamKey::InputDelay) - 0.014).abs() < 1e-7);
    // The bias was not asked for: the block names only what was fitted.
    assert!(!fit.toml_block().contains("torque_bias_nm ="));
}

#[test]
fn a_push_the_scenario_knows_is_replayed_at_its_time() {
    // A 30 N·m push at 1.5 s for 0.1 s, in the run's configuration; the truth off by 25 % in l.
    let nominal = nominal(
        3.0,
        &["plant.disturbance.push_nm=30.0", "plant.disturbance.push_at_s=1.5"],
    );
    let trace = recorded(
        &nominal,
        &sets(&[("plant.params.com_height_m", 1.25), ("plant.input_delay_s", 0.009)]),
    );
    let options = Options {
        validate: false,
        ..Options::default()
    };
    let fit = identify(&trace, &nominal, &options).unwrap();
    assert!(rel(fit.value(ParamKey::ComHeight), 1.25) < 1e-6, "{}", fit.report());
    assert!((fit.value(ParamKey::InputDelay) - 0.009).abs() < 1e-7);
}
