//! `twip-rig sweep`: its points are `sim` runs, `--find-max` brackets the margin, and a bad
//! `--param` is named in the error.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use twip_config::Scenario;
use twip_lockstep::sim;
use twip_lockstep::sweep::{self, Axis};

fn launch_toml() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("launch.toml")
}

/// The shipped launch file with `sets` applied, as `twip-rig sim --set …` loads it.
fn load(sets: &[&str]) -> Scenario {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    match Scenario::load(&launch_toml(), &sets) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    }
}

fn run(args: &[&str]) -> Output {
    match Command::new(env!("CARGO_BIN_EXE_twip-rig")).args(args).output() {
        Ok(o) => o,
        Err(e) => panic!("cannot run twip-rig: {e}"),
    }
}

fn temp_dir() -> tempfile::TempDir {
    match tempfile::tempdir() {
        Ok(d) => d,
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn every_sweep_point_equals_a_single_sim_run_bit_for_bit() {
    // 2-D, with a --set and a two-key axis: each point against `sim --set` of the same values.
    let base_sets = ["rig.duration_s=2", "plant.disturbance.torque_bias_nm=0.5"];
    let base = load(&base_sets);
    let axes = [
        Axis::parse("plant.input_delay_s,controller.design_delay_s=0.005:0.015:0.005"),
        Axis::parse("plant.params.body_mass_kg=8:9:1"),
    ]
    .map(|a| a.unwrap_or_else(|e| panic!("{e}")));
    let result = match sweep::run_grid(&base, &axes, 2, &mut |_, _| {}) {
        Ok(r) => r,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(result.points.len(), 6);
    for point in &result.points {
        let (tau, mass) = (point.values[0], point.values[1]);
        let single = load(&[
            base_sets[0],
            base_sets[1],
            &format!("plant.input_delay_s={tau}"),
            &format!("controller.design_delay_s={tau}"),
            &format!("plant.params.body_mass_kg={mass}"),
        ]);
        let sim = match sim::run(&single) {
            Ok(r) => r.summary,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(point.summary, sim, "τ = {tau}, M = {mass}");
    }
    // The points differ from each other: the overrides reached the runs.
    assert_ne!(result.points[0].summary.cost_j, result.points[5].summary.cost_j);
}

#[test]
fn find_max_brackets_the_delay_margin_within_its_tolerance() {
    // Without the predictor the loop loses stability at a few tens of ms of delay; 3 s show it.
    let sets = ["rig.duration_s=3", "controller.predictor=false"];
    let base = load(&sets);
    let tol = 0.002;
    let margin = match sweep::find_max(&base, "plant.input_delay_s", 0.0, 0.2, tol, 2, &mut |_, _| {}) {
        Ok(m) => m,
        Err(e) => panic!("{e}"),
    };
    assert!(margin.falls_at - margin.margin <= tol, "{margin:?}");
    assert!(margin.margin > 0.0 && margin.falls_at < 0.2, "{margin:?}");
    // Independently: sim at the margin stands, at margin + tol it falls.
    let at = |tau: f64| match sim::run(&load(&[sets[0], sets[1], &format!("plant.input_delay_s={tau}")])) {
        Ok(r) => r.summary.fell,
        Err(e) => panic!("{e}"),
    };
    assert!(!at(margin.margin), "stands at the margin {}", margin.margin);
    assert!(at(margin.margin + tol), "falls at margin + tol {}", margin.margin + tol);
}

#[test]
fn find_max_checks_its_brackets() {
    let base = load(&["rig.duration_s=1"]);
    // At 0.1 s (10 ms delay) nothing falls in 1 s: no margin below --hi.
    match sweep::find_max(&base, "plant.input_delay_s", 0.0, 0.01, 0.001, 2, &mut |_, _| {}) {
        Ok(m) => panic!("expected a bracket error, got {m:?}"),
        Err(e) => assert!(e.to_string().contains("does not fall at --hi"), "{e}"),
    }
}

#[test]
fn a_bad_param_is_named_in_the_error() {
    let dir = temp_dir();
    let out = dir.path().to_string_lossy().into_owned();
    let config = launch_toml().to_string_lossy().into_owned();
    // (argument, words the message must contain)
    let cases: [(&str, &[&str]); 4] = [
        (
            "plant.no_such_key=0:1:0.5",
            &["--param plant.no_such_key=0:1:0.5", "no_such_key"],
        ),
        (
            "plant.input_delay_s=0:2:1",
            &["--param plant.input_delay_s=0:2:1", "input_delay_s", "[0, 1]"],
        ),
        (
            "plant.input_delay_s=0:0.1",
            &["--param plant.input_delay_s=0:0.1", "LO:HI:STEP"],
        ),
        ("plant.mode=0:1:1", &["--param plant.mode=0:1:1", "plant.mode"]),
    ];
    for (param, words) in cases {
        let output = run(&["sweep", "--config", &config, "--param", param, "--out", &out]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(1), "{param}: {stderr}");
        for w in words {
            assert!(stderr.contains(w), "{param}: {stderr:?} lacks {w:?}");
        }
    }
}

#[test]
fn a_1d_sweep_writes_its_csv_table_and_figure() {
    let dir = temp_dir();
    let out = dir.path().to_string_lossy().into_owned();
    let config = launch_toml().to_string_lossy().into_owned();
    let output = run(&[
        "sweep",
        "--config",
        &config,
        "--set",
        "rig.duration_s=0.5",
        "--param",
        "plant.input_delay_s=0:0.02:0.01",
        "--json",
        "--out",
        &out,
    ]);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let json: serde_json::Value = match serde_json::from_slice(&output.stdout) {
        Ok(v) => v,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(json["axes"][0], "plant.input_delay_s");
    assert_eq!(json["points"].as_array().map(Vec::len), Some(3));
    assert_eq!(json["points"][2]["values"][0], 0.02);
    let (columns, rows) = match twip_monitor::read_csv(&dir.path().join("sweep.csv")) {
        Ok(c) => c,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(columns[0], "plant.input_delay_s");
    assert!(columns.iter().any(|c| c == "fell"));
    assert_eq!(rows.len(), 3);
    assert_eq!(rows[1][0], 0.01);
    // serde_json reads floats to within an ulp; the CSV reads back bit-exact.
    let phi_max = json["points"][1]["summary"]["phi_max_rad"].as_f64().unwrap_or(f64::NAN);
    assert!(
        (rows[1][1] - phi_max).abs() <= 1e-15 * phi_max,
        "{} vs {phi_max}",
        rows[1][1]
    );
    assert!(dir.path().join("sweep.png").exists());
    let table = std::fs::read_to_string(dir.path().join("sweep.md")).unwrap_or_default();
    assert_eq!(table.lines().count(), 5, "{table}");
}
