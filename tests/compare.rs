//! `twip-rig compare` end to end: its cells are `sim` runs, and the paper's claim shows in it
//! (under a long delay the predictor-based law stands where the textbook LQR falls).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn launch_toml() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("launch.toml")
}

fn run(args: &[&str]) -> Output {
    match Command::new(env!("CARGO_BIN_EXE_twip-rig")).args(args).output() {
        Ok(o) => o,
        Err(e) => panic!("cannot run twip-rig: {e}"),
    }
}

fn json(output: &Output) -> serde_json::Value {
    match serde_json::from_slice(&output.stdout) {
        Ok(v) => v,
        Err(e) => panic!("{e}: {}", String::from_utf8_lossy(&output.stderr)),
    }
}

#[test]
fn compare_runs_each_law_at_each_delay_as_sim_would() {
    let dir = match tempfile::tempdir() {
        Ok(d) => d,
        Err(e) => panic!("{e}"),
    };
    let config = launch_toml();
    let config = config.to_string_lossy();
    let out = dir.path().to_string_lossy().into_owned();
    let args = [
        "compare", "-c", &config, "--law", "paper", "--law", "lqr", "--delays", "0.01,0.2", "--out", &out, "--json",
    ];
    let output = run(&args);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let result = json(&output);
    let cell = |law: &str, delay: f64| -> serde_json::Value {
        let found = result["cells"]
            .as_array()
            .and_then(|cells| cells.iter().find(|c| c["law"] == law && c["delay_s"] == delay).cloned());
        match found {
            Some(c) => c["summary"].clone(),
            None => panic!("no cell {law} at {delay}: {result}"),
        }
    };
    assert_eq!(result["cells"].as_array().map(Vec::len), Some(4));
    // At the shipped 10 ms both stand; at 0.2 s (beyond the LQR's margin of about 0.15 s) the
    // LQR on the raw delayed state falls, the paper's law with its design at 0.2 s does not.
    assert_eq!(cell("paper", 0.01)["fell"], false);
    assert_eq!(cell("lqr", 0.01)["fell"], false);
    assert_eq!(cell("lqr", 0.2)["fell"], true, "{result}");
    assert_eq!(cell("paper", 0.2)["fell"], false, "{result}");
    // A cell is `sim` with the same keys set.
    let sim = run(&[
        "sim",
        "-c",
        &config,
        "--set",
        "controller.law=\"lqr\"",
        "--set",
        "plant.input_delay_s=0.01",
        "--set",
        "controller.design_delay_s=0.01",
        "--out",
        &format!("{out}/sim"),
        "--json",
    ]);
    assert!(sim.status.success(), "{}", String::from_utf8_lossy(&sim.stderr));
    assert_eq!(json(&sim), cell("lqr", 0.01));
    for file in ["compare.md", "compare.csv", "compare.png"] {
        let path = dir.path().join(file);
        assert!(path.metadata().is_ok_and(|m| m.len() > 0), "{}", path.display());
    }
    let table = std::fs::read_to_string(dir.path().join("compare.md")).unwrap_or_default();
    assert!(table.contains("| 0.2 | lqr |") && table.contains("at "), "{table}");
}

/// An external controller's cell is `sim` of it with the same keys: lockstep waits for every
/// command, so the run repeats bit for bit (examples/external_lqr, built by `cargo test`).
#[test]
fn compare_runs_an_external_controller_as_sim_would() {
    let dir = match tempfile::tempdir() {
        Ok(d) => d,
        Err(e) => panic!("{e}"),
    };
    let config = launch_toml();
    let config = config.to_string_lossy();
    let out = dir.path().to_string_lossy().into_owned();
    let exe = Path::new(env!("CARGO_BIN_EXE_twip-rig"));
    let client = exe.parent().map(|d| d.join("examples").join("external_lqr"));
    let Some(client) = client.filter(|c| c.exists()) else {
        panic!("examples/external_lqr is not built next to {}", exe.display());
    };
    let command = format!("controller.external.command=[\"{}\"]", client.display());
    let keys = [
        "--set",
        &command,
        "--set",
        "rig.duration_s=3",
        "--set",
        "rig.name=cmp_ext",
    ];
    let mut args = vec!["compare", "-c", &config, "--law", "external", "--law", "paper"];
    args.extend(["--delays", "0.01", "--out", &out, "--json"]);
    args.extend(keys);
    let output = run(&args);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let result = json(&output);
    let external = result["cells"]
        .as_array()
        .and_then(|cells| cells.iter().find(|c| c["law"] == "external").cloned());
    let Some(external) = external else {
        panic!("no external cell: {result}");
    };
    let sim_out = format!("{out}/sim");
    let mut sim_args = vec!["sim", "-c", &config, "--set", "controller.law=\"external\""];
    sim_args.extend([
        "--set",
        "plant.input_delay_s=0.01",
        "--set",
        "controller.design_delay_s=0.01",
    ]);
    sim_args.extend(["--out", &sim_out, "--json"]);
    sim_args.extend(keys);
    let sim = run(&sim_args);
    assert!(sim.status.success(), "{}", String::from_utf8_lossy(&sim.stderr));
    assert_eq!(json(&sim), external["summary"]);
    assert_eq!(external["summary"]["steps"], 3000);
    assert_eq!(external["summary"]["fell"], false);
}

#[test]
fn compare_refuses_an_external_law_without_a_command_and_bad_delays() {
    let config = launch_toml();
    let config = config.to_string_lossy();
    let output = run(&["compare", "-c", &config, "--law", "external"]);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("controller.external.command"), "{stderr}");
    let output = run(&["compare", "-c", &config, "--delays", "0.01,-1"]);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("--delays") && stderr.contains("\"-1\""), "{stderr}");
}
