//! The `twip-rig` binary end to end: its JSON, its files, its errors and exit codes.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_twip-rig"))
}

fn launch_toml() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("launch.toml")
}

fn run(args: &[&str]) -> Output {
    match bin().args(args).output() {
        Ok(o) => o,
        Err(e) => panic!("cannot run twip-rig: {e}"),
    }
}

fn stdout_json(output: &Output) -> serde_json::Value {
    let text = String::from_utf8_lossy(&output.stdout);
    match serde_json::from_str(&text) {
        Ok(v) => v,
        Err(e) => panic!(
            "not JSON ({e}): {text}\nstderr: {}",
            String::from_utf8_lossy(&output.stderr)
        ),
    }
}

fn temp_dir() -> tempfile::TempDir {
    match tempfile::tempdir() {
        Ok(d) => d,
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn design_json_has_the_documented_keys_and_the_printed_numbers() {
    let cfg = launch_toml();
    let out = run(&["design", "--json", "--config", cfg.to_str().unwrap_or_default()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v = stdout_json(&out);
    for key in [
        "a",
        "b",
        "b0",
        "pz",
        "k",
        "bz_coeffs",
        "switching_gain",
        "riccati_residual",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    // Spot checks against the paper: P_z[0][0] = 4810.8, B0[1] = −0.2130, A[1][0] = 140/27.
    assert!((v["pz"][0][0].as_f64().unwrap_or(0.0) - 4810.8).abs() < 0.5);
    assert!((v["b0"][1].as_f64().unwrap_or(0.0) + 0.2130).abs() < 5e-5);
    assert!((v["a"][1][0].as_f64().unwrap_or(0.0) - 140.0 / 27.0).abs() < 1e-12);
    assert_eq!(v["bz_coeffs"].as_array().map(Vec::len), Some(4));
    assert!(v["riccati_residual"].as_f64().unwrap_or(1.0) < 1e-10);
}

#[test]
fn sim_writes_csv_plot_and_summary_and_prints_json() {
    let dir = temp_dir();
    let cfg = launch_toml();
    let out = run(&[
        "sim",
        "--json",
        "--config",
        cfg.to_str().unwrap_or_default(),
        "--out",
        dir.path().to_str().unwrap_or_default(),
        "--set",
        "rig.duration_s=2",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v = stdout_json(&out);
    for key in [
        "phi_max_rad",
        "x_peak_m",
        "t_x_peak_s",
        "x_final_m",
        "cost_j",
        "fell",
        "duration_s",
        "steps",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    assert_eq!(v["steps"].as_u64(), Some(2000));
    assert_eq!(v["fell"].as_bool(), Some(false));
    let csv = match std::fs::read_to_string(dir.path().join("sim.csv")) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("t_s,phi_rad,phi_dot_rad_s,x_m,x_dot_m_s,x_target_m,u0_nm,u1_nm,u_nm,s,cost_j")
    );
    assert_eq!(lines.count(), 2001, "one row per control step and one at the end");
    let png = std::fs::read(dir.path().join("sim.png")).unwrap_or_default();
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).unwrap_or_default())
            .unwrap_or_default();
    assert_eq!(summary, v, "summary.json is what --json printed");
}

#[test]
fn paper_reproduces_every_row() {
    let dir = temp_dir();
    let cfg = launch_toml();
    let out = run(&[
        "paper",
        "--config",
        cfg.to_str().unwrap_or_default(),
        "--out",
        dir.path().to_str().unwrap_or_default(),
    ]);
    let table = std::fs::read_to_string(dir.path().join("paper.md")).unwrap_or_default();
    assert!(
        out.status.success(),
        "{table}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!table.contains("FAIL"), "{table}");
    assert!(table.contains(" 0 failed"), "{table}");
    for fig in [
        "fig2_tilt_angle",
        "fig3_displacement",
        "fig4_tilt_rate",
        "fig5_velocity",
        "fig6_delay_0015",
        "fig7_cost",
    ] {
        assert!(dir.path().join(format!("{fig}.png")).is_file(), "missing {fig}");
    }
}

#[test]
fn a_fall_exits_with_code_2() {
    let dir = temp_dir();
    let cfg = launch_toml();
    let out = run(&[
        "sim",
        "--config",
        cfg.to_str().unwrap_or_default(),
        "--out",
        dir.path().to_str().unwrap_or_default(),
        "--set",
        "plant.disturbance.push_nm=500",
        "--set",
        "plant.disturbance.push_at_s=0.5",
        "--set",
        "plant.disturbance.push_for_s=0.2",
        "--set",
        "controller.switching=false",
        "--set",
        "rig.duration_s=3",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stdout).contains("yes, at"));
    assert!(dir.path().join("sim.csv").is_file(), "what was recorded is kept");
}

#[test]
fn bad_input_fails_with_a_message_that_names_it() {
    let dir = temp_dir();
    let bad = dir.path().join("bad.toml");
    let cfg = launch_toml();
    let cfg = cfg.to_str().unwrap_or_default();
    let write = |text: &str| {
        if let Err(e) = std::fs::write(&bad, text) {
            panic!("{e}");
        }
    };
    let bad_path = bad.to_str().unwrap_or_default().to_string();
    let cases: Vec<(Option<&str>, Vec<&str>, Vec<&str>)> = vec![
        (
            Some("[plant]\nstep_z = 1\n"),
            vec!["sim", "--config", &bad_path],
            vec!["bad.toml", "plant", "step_z"],
        ),
        (
            Some("[controller]\nmu = -1\n"),
            vec!["design", "--config", &bad_path],
            vec!["controller.mu", "> 0"],
        ),
        (
            None,
            vec!["design", "--config", cfg, "--set", "plant.input_delay_s=5"],
            vec!["plant.input_delay_s", "[0, 1]"],
        ),
        (
            None,
            vec!["design", "--config", cfg, "--set", "nonsense"],
            vec!["--set nonsense", "dotted.key=value"],
        ),
        (
            None,
            vec!["design", "--config", "/nonexistent/launch.toml"],
            vec!["/nonexistent/launch.toml", "cannot read"],
        ),
    ];
    for (file, args, words) in cases {
        if let Some(text) = file {
            write(text);
        }
        let out = run(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {stderr}");
        for w in words {
            assert!(stderr.contains(w), "{args:?}: {stderr:?} lacks {w:?}");
        }
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
}

#[test]
fn bench_quick_writes_every_group_with_sane_values() {
    let dir = temp_dir();
    let cfg = launch_toml();
    let out = run(&[
        "bench",
        "--quick",
        "--json",
        "--config",
        cfg.to_str().unwrap_or_default(),
        "--out",
        dir.path().to_str().unwrap_or_default(),
        "--set",
        "rig.duration_s=1",
        "--set",
        &format!("rig.name=clibench{}", std::process::id()),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v = stdout_json(&out);
    let series = v["series"].as_array().cloned().unwrap_or_default();
    let f = |s: &serde_json::Value, k: &str| s[k].as_f64().unwrap_or(f64::NAN);
    for group in ["compute", "transport", "loop", "end-to-end"] {
        assert!(series.iter().any(|s| s["group"] == group), "no {group} series");
    }
    for s in &series {
        let p = [
            f(s, "min_ns"),
            f(s, "p50_ns"),
            f(s, "p90_ns"),
            f(s, "p99_ns"),
            f(s, "p999_ns"),
            f(s, "max_ns"),
        ];
        assert!(p.windows(2).all(|w| w[0] <= w[1]), "percentiles out of order: {s}");
        assert!(s["count"].as_u64().unwrap_or(0) > 0, "{s}");
        if !s["baseline"].as_str().unwrap_or_default().is_empty() {
            assert!(f(s, "ratio_p50").is_finite() && f(s, "ratio_p50") >= 0.0, "{s}");
            assert!(
                series.iter().any(|b| b["name"] == s["baseline"]),
                "baseline of {} missing",
                s["name"]
            );
        }
    }
    // Round trip ≥ one way, for every transport and size measured both ways.
    for rt in series.iter().filter(|s| s["metric"] == "round-trip") {
        let one_way = series.iter().find(|s| {
            s["metric"] == "one-way" && s["transport"] == rt["transport"] && s["payload_bytes"] == rt["payload_bytes"]
        });
        if let Some(ow) = one_way {
            assert!(f(rt, "p50_ns") >= f(ow, "p50_ns"), "{} < {}", rt["name"], ow["name"]);
        }
    }
    // The CSV: the documented header and one row per series.
    let csv = std::fs::read_to_string(dir.path().join("bench.csv")).unwrap_or_default();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some(twip_bench::CSV_HEADER));
    assert_eq!(lines.count(), series.len());
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("bench.json")).unwrap_or_default())
            .unwrap_or_default();
    assert_eq!(json["series"].as_array().map(Vec::len), Some(series.len()));
}

#[test]
fn configurations_that_cannot_run_are_refused_before_anything_starts() {
    let dir = temp_dir();
    let cfg = launch_toml();
    let cfg = cfg.to_str().unwrap_or_default();
    let out_dir = format!("rig.out_dir={}", dir.path().join("run").display());
    // One more than the iceoryx2 paths allow (59 used to panic in every child).
    let long_name = format!("rig.name={}", "n".repeat(twip_config::RIG_NAME_MAX_LEN + 1));
    let long_name_set = format!("--set {long_name}");
    let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (
            vec![&long_name],
            vec![&long_name_set, "key `rig.name`", "at most 56 characters"],
        ),
        (
            vec!["controller.period_s=0.1"],
            vec![
                "--set controller.period_s=0.1",
                "`plant.controller_timeout_s` = 0.05",
                "`controller.period_s` = 0.1",
                "inconsistent",
            ],
        ),
        (
            vec!["plant.sensor_period_s=0.1", "plant.controller_timeout_s=1"],
            vec![
                "--set plant.sensor_period_s=0.1",
                "`controller.plant_timeout_s` = 0.05",
                "`plant.sensor_period_s` = 0.1",
                "inconsistent",
            ],
        ),
        (
            vec!["controller.period_s=0.2"],
            vec!["--set controller.period_s=0.2: key `controller.period_s` = 0.2 is out of range"],
        ),
    ];
    for (overrides, words) in cases {
        let mut args = vec![
            "launch",
            "--config",
            cfg,
            "--set",
            &out_dir,
            "--set",
            "rig.duration_s=1",
        ];
        for o in &overrides {
            args.extend(["--set", o]);
        }
        let out = run(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{overrides:?}: {stderr}");
        for w in words {
            assert!(stderr.contains(w), "{overrides:?}: {stderr:?} lacks {w:?}");
        }
        assert!(!stderr.contains("panicked"), "{stderr}");
        // Refused before the launcher spawned anything: no run folder.
        assert!(!dir.path().join("run").exists(), "{overrides:?}");
    }
}

fn doctor(args: &[&str]) -> (Output, serde_json::Value) {
    let cfg = launch_toml();
    let mut all = vec!["doctor", "--json", "--config", cfg.to_str().unwrap_or_default()];
    all.extend_from_slice(args);
    let out = run(&all);
    let v = stdout_json(&out);
    (out, v)
}

#[test]
fn doctor_json_lists_every_check_and_exits_non_zero_only_on_errors() {
    let dir = temp_dir();
    let out_dir = format!("rig.out_dir={}", dir.path().join("run").display());
    let (out, v) = doctor(&["--set", &out_dir]);
    let checks = v["checks"].as_array().cloned().unwrap_or_default();
    let names: Vec<&str> = checks.iter().filter_map(|c| c["name"].as_str()).collect();
    for name in [
        "config",
        "privileges",
        "sched_fifo",
        "memlock",
        "preemption",
        "cpu_governor",
        "cpu_dma_latency",
        "isolated_cpus",
        "out_dir",
    ] {
        assert!(names.contains(&name), "no {name} in {names:?}");
    }
    assert!(names.iter().any(|n| n.starts_with("rig_resources")), "{names:?}");
    let mut errors = 0;
    for c in &checks {
        let level = c["level"].as_str().unwrap_or_default();
        assert!(["ok", "warning", "error"].contains(&level), "{c}");
        assert!(!c["detail"].as_str().unwrap_or_default().is_empty(), "{c}");
        // Every finding says what to do.
        if level != "ok" {
            assert!(!c["fix"].as_str().unwrap_or_default().is_empty(), "{c}");
        }
        errors += usize::from(level == "error");
    }
    assert_eq!(v["errors"].as_u64(), Some(errors as u64));
    let out_dir_check = checks.iter().find(|c| c["name"] == "out_dir");
    assert_eq!(out_dir_check.map(|c| c["level"].clone()), Some("ok".into()), "{v}");
    assert_eq!(out.status.code(), Some(if errors > 0 { 1 } else { 0 }), "{v}");
    // The probe left nothing behind and created nothing.
    assert!(!dir.path().join("run").exists());
}

#[test]
fn doctor_reports_an_out_dir_root_cannot_write_as_an_error() {
    // Even root cannot create files under /proc.
    let (out, v) = doctor(&["--set", "rig.out_dir=/proc/twip-doctor-test/run"]);
    assert_eq!(out.status.code(), Some(1), "{v}");
    let check = v["checks"]
        .as_array()
        .and_then(|cs| cs.iter().find(|c| c["name"] == "out_dir").cloned())
        .unwrap_or_default();
    assert_eq!(check["level"], "error", "{check}");
    assert!(
        check["detail"].as_str().unwrap_or_default().contains("/proc"),
        "{check}"
    );
    assert!(
        check["fix"].as_str().unwrap_or_default().contains("rig.out_dir"),
        "{check}"
    );
    // A launch file that does not load is an error too, and the machine is still checked.
    let (out, v) = doctor(&["--set", "controller.period_s=0.1"]);
    assert_eq!(out.status.code(), Some(1), "{v}");
    assert_eq!(v["checks"][0]["name"], "config");
    assert_eq!(v["checks"][0]["level"], "error");
    assert!(
        v["checks"][0]["detail"]
            .as_str()
            .unwrap_or_default()
            .contains("controller.period_s"),
        "{v}"
    );
    assert!(v["checks"].as_array().map_or(0, Vec::len) > 5);
}

#[test]
fn launch_refuses_an_out_dir_it_cannot_write_before_it_spawns_anything() {
    // /proc/self exists as a folder, yet nobody (root included) can create a file in it: before
    // the preflight the launcher started the services and then failed on processes.json.
    let rig = format!("preflight{}", std::process::id());
    let out = run(&[
        "launch",
        "--config",
        launch_toml().to_str().unwrap_or_default(),
        "--set",
        &format!("rig.name={rig}"),
        "--set",
        "rig.out_dir=/proc/self",
        "--set",
        "rig.duration_s=1",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("rig.out_dir") && stderr.contains("/proc/self"),
        "{stderr}"
    );
    assert!(stderr.contains("os error"), "{stderr}");
    assert!(!stderr.contains("launched rig"), "a service was started: {stderr}");
    // No service ran: no shared-memory file of the rig exists.
    let left: Vec<String> = std::fs::read_dir("/dev/shm")
        .map(|entries| {
            entries
                .flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.contains(&rig))
                .collect()
        })
        .unwrap_or_default();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn the_lockstep_commands_refuse_a_run_until_stopped() {
    // rig.duration_s = 0 runs the real-time rig until Ctrl-C; sim, paper and sweep have no
    // stop to wait for and would report an empty run (paper: failed rows for a reason not named).
    let dir = temp_dir();
    let cfg = launch_toml();
    let cfg = cfg.to_str().unwrap_or_default();
    let out = dir.path().to_str().unwrap_or_default();
    for command in [
        vec!["sim", "--config", cfg, "--out", out],
        vec!["paper", "--config", cfg, "--out", out],
        vec![
            "sweep",
            "--config",
            cfg,
            "--find-max",
            "plant.input_delay_s",
            "--lo",
            "0",
            "--hi",
            "0.1",
        ],
    ] {
        let mut args = command.clone();
        args.extend(["--set", "rig.duration_s=0"]);
        let result = run(&args);
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert!(!result.status.success(), "{command:?} ran: {stderr}");
        for word in ["rig.duration_s = 0", "until stopped", command[0], "(0, 86400] seconds"] {
            assert!(stderr.contains(word), "{command:?}: {stderr:?} lacks {word:?}");
        }
    }
}
