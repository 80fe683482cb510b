//! Recordings the fit must refuse, each with a message naming why; and the block it prints
//! reads back as a valid configuration.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

mod common;

use common::*;
use std::path::Path;
use twip_config::Scenario;
use twip_identify::{IdentifyError, Options, ParamKey, Trace, TracedCommand, TracedState, identify};

#[test]
fn a_too_short_recording_is_refused_naming_its_span_and_the_need() {
    let nominal = nominal(0.6, &[]);
    let trace = recorded(&nominal, &sets(&[("plant.input_delay_s", 0.015)]));
    let err = identify(&trace, &nominal, &Options::default()).unwrap_err();
    assert!(matches!(err, IdentifyError::TooShort { .. }), "{err}");
    let text = err.to_string();
    assert!(
        text.contains("too short") && text.contains("0.600 s") && text.contains("1.000 s"),
        "{text}"
    );
}

#[test]
fn a_recording_without_excitation_is_refused_saying_what_would_help() {
    // At rest, zero commands throughout: nothing shows the plant or the delay.
    let trace = Trace {
        motion_start_ns: 0,
        states: (0..3000)
            .map(|k| TracedState {
                sampled_ns: k * 1_000_000,
                state: [0.0; 4],
            })
            .collect(),
        commands: (0..3000)
            .map(|k| TracedCommand {
                issued_ns: k * 1_000_000,
                torque_nm: 0.0,
            })
            .collect(),
    };
    let err = identify(&trace, &nominal(3.0, &[]), &Options::default()).unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, IdentifyError::Unexcited(_)), "{text}");
    assert!(text.contains("never change") && text.contains("push"), "{text}");
}

#[test]
fn a_recording_without_commands_or_with_bad_values_is_refused() {
    let nominal = nominal(3.0, &[]);
    let mut trace = recorded(&nominal, &[]);
    trace.states[10].state[1] = f64::NAN;
    let err = identify(&trace, &nominal, &Options::default()).unwrap_err();
    assert!(err.to_string().contains("state sample 10"), "{err}");
    trace.commands.clear();
    let err = identify(&trace, &nominal, &Options::default()).unwrap_err();
    assert!(matches!(err, IdentifyError::NoCommands), "{err}");
}

#[test]
fn the_toml_block_reads_back_as_a_valid_configuration() {
    let nominal = nominal(3.0, &[]);
    let truth = [
        ("plant.params.com_height_m", 0.9),
        ("plant.params.body_inertia_kg_m2", 14.0),
        ("plant.input_delay_s", 0.012),
        ("plant.disturbance.torque_bias_nm", -0.1),
    ];
    let trace = recorded(&nominal, &sets(&truth));
    let options = Options {
        validate: false,
        ..Options::default()
    };
    let fit = identify(&trace, &nominal, &options).unwrap();
    println!("{}", fit.report());
    let block = fit.toml_block();
    // On its own: a launch file of these keys, every other key at its default.
    let alone = Scenario::from_toml(&block, Path::new("identified.toml"), &[]).expect(&block);
    // Merged over the shipped launch.toml's tables.
    let mut launch: toml::Table = LAUNCH_TOML.parse().unwrap();
    let fitted: toml::Table = block.parse().unwrap();
    merge(&mut launch, fitted);
    let merged = Scenario::from_toml(&toml::to_string(&launch).unwrap(), Path::new("launch.toml"), &[]).unwrap();
    for s in [&alone.plant, &merged.plant] {
        assert!(rel(s.params.com_height_m, fit.value(ParamKey::ComHeight)) < 1e-6);
        assert!(rel(s.params.body_inertia_kg_m2, fit.value(ParamKey::BodyInertia)) < 1e-6);
        assert!(rel(s.input_delay_ns as f64 * 1e-9, fit.value(ParamKey::InputDelay)) < 1e-6);
        assert!((s.disturbance.torque_bias_nm - fit.value(ParamKey::TorqueBias)).abs() < 1e-6);
    }
    // And through --set, as the CLI would pass them.
    let set = fit.scenario(&nominal).unwrap();
    assert!(rel(set.plant.params.com_height_m, 0.9) < 0.03);
}

/// `from`'s keys over `into`'s, table by table.
fn merge(into: &mut toml::Table, from: toml::Table) {
    for (key, value) in from {
        match (into.get_mut(&key), value) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            (_, v) => {
                into.insert(key, v);
            }
        }
    }
}
