//! The crate's behaviour from the outside: files and `--set`s in, scenarios or errors out.

mod hardware;
mod laws;
mod provenance;

use crate::{ConfigError, RIG_NAME_MAX_LEN, Scenario, TriggerName, WakeName};
use std::path::Path;
use twip_controller::{DesignParams, MeasuredDelayOptions, SwitchingLaw};
use twip_plant::{Jitter, PlantMode, Push};
use twip_shared_types::TimeNs;

fn load(text: &str, overrides: &[&str]) -> Result<Scenario, ConfigError> {
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scenario::from_toml(text, Path::new("test.toml"), &overrides)
}

/// Asserts that each `(file, overrides)` fails with a message that starts as given.
fn assert_blamed(cases: &[(&str, &[&str], &str)]) {
    for (text, overrides, start) in cases {
        let message = error_text(text, overrides);
        assert!(message.starts_with(start), "{text:?} {overrides:?}: {message}");
    }
}

fn error_text(text: &str, overrides: &[&str]) -> String {
    match load(text, overrides) {
        Ok(_) => panic!("expected an error for {text:?} {overrides:?}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn the_shipped_launch_toml_is_the_paper_scenario() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch.toml");
    let shipped = match Scenario::load(&path, &[]) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    let defaults = Scenario::paper();
    assert_eq!(shipped.design, defaults.design);
    assert_eq!(shipped.plant, defaults.plant);
    assert_eq!(shipped.law, defaults.law);
    assert_eq!(
        shipped.file.controller, defaults.file.controller,
        "every [controller] key at its default"
    );
    assert_eq!(shipped.measured_delay, None);
    assert_eq!(shipped.duration_ns, 25_000_000_000);
    assert_eq!(defaults.design, DesignParams::paper());
}

#[test]
fn empty_file_means_all_defaults() {
    let s = match load("", &[]) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(s.plant.input_delay_ns, 10_000_000);
    assert_eq!(s.period_ns, 1_000_000);
    assert!(s.plant.delay.is_constant());
}

#[test]
fn the_trigger_reaches_the_controller_and_sizes_the_predictor_for_the_sample_rate() {
    let clock = match load("", &[]) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(clock.realtime.trigger, TriggerName::Clock);
    let sample = match load(
        "[controller]\ntrigger = \"sample\"\n",
        &["plant.sensor_period_s=0.0005", "controller.wake=event"],
    ) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(sample.realtime.trigger, TriggerName::Sample);
    assert_eq!(sample.realtime.wake, WakeName::Event);
    // A step per sample: the predictor's buffer is sized for the faster sample rate.
    assert_eq!(sample.law.period_ns, 500_000);
    assert_eq!(sample.period_ns, 1_000_000);
    assert_eq!(clock.law.period_ns, 1_000_000);
}

#[test]
fn the_delay_section_reaches_the_plant() {
    let text = "[plant.delay]\njitter = \"exponential\"\njitter_s = 0.002\nseed = 9\n";
    let s = match load(text, &["plant.delay.drift_s_per_s=-0.0005"]) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    let d = s.plant.delay;
    assert_eq!(d.jitter, Jitter::Exponential);
    assert_eq!(d.jitter_ns, 2e6);
    assert_eq!((d.seed, d.drift_s_per_s), (9, -0.0005));
}

#[test]
fn overrides_replace_values_and_create_sections() {
    let s = match load(
        "[plant]\ninput_delay_s = 0.01\n",
        &[
            "plant.input_delay_s=0.015",
            "controller.switching=false",
            "plant.params.body_mass_kg=9",
            "plant.mode=linear",
        ],
    ) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(s.plant.input_delay_ns, 15_000_000);
    assert!(!s.law.switching);
    assert_eq!(s.plant.params.body_mass_kg, 9.0);
    assert_eq!(s.design.model.body_mass_kg, 8.0);
    assert_eq!(s.plant.mode, PlantMode::Linear);
    let smooth = match load(
        "",
        &[
            "controller.switching_law=saturation",
            "controller.boundary_width=0.002",
            "controller.torque_slew_limit_nm_per_s=3000",
        ],
    ) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(smooth.law.switching_law, SwitchingLaw::Saturation { width: 0.002 });
    assert_eq!(smooth.law.torque_slew_limit_nm_per_s, 3000.0);
    assert_eq!(
        load("", &[]).map(|s| s.law.switching_law).ok(),
        Some(SwitchingLaw::Sign)
    );
    // The paper's controller by default; "measured" with its settings.
    assert_eq!(load("", &[]).map(|s| s.measured_delay).ok(), Some(None));
    let measured = load(
        "",
        &[
            "controller.delay=\"measured\"",
            "controller.redesign_tolerance_s=0.002",
            "controller.delay_window=31",
            "controller.max_delay_s=0.3",
        ],
    );
    assert_eq!(
        measured.map(|s| s.measured_delay).ok(),
        Some(Some(MeasuredDelayOptions {
            window: 31,
            redesign_tolerance_s: 0.002,
            max_delay_ns: 300_000_000,
        }))
    );
}

#[test]
fn bad_configurations_name_the_problem() {
    // (file, overrides, words the message must contain)
    let cases: &[(&str, &[&str], &[&str])] = &[
        ("[plant]\nstep_z = 1\n", &[], &["plant", "unknown field `step_z`"]),
        ("[plant]\nstep_s = \"fast\"\n", &[], &["plant.step_s", "invalid type"]),
        ("[plant]\nstep_s = 0\n", &[], &["plant.step_s", "[0.000001, 0.01]"]),
        (
            "[controller]\nperiod_s = 0.001\n[plant]\nstep_s = 0.0003\n",
            &[],
            &["plant.step_s", "whole steps"],
        ),
        ("[controller]\nr = -1\n", &[], &["controller.r", "> 0"]),
        (
            "[controller]\nswitching_law = \"tanh\"\n",
            &[],
            &["controller.switching_law", "sign", "saturation"],
        ),
        (
            "[controller]\ndelay = \"guessed\"\n",
            &[],
            &["controller.delay", "design", "measured"],
        ),
        (
            "",
            &["controller.redesign_tolerance_s=0"],
            &["controller.redesign_tolerance_s", "(0, 1]"],
        ),
        (
            "",
            &["controller.delay_window=0"],
            &["controller.delay_window", "1..=10000"],
        ),
        ("", &["controller.max_delay_s=2"], &["controller.max_delay_s", "[0, 1]"]),
        (
            "[controller]\ndelay = \"measured\"\nmax_delay_s = 0.005\n",
            &[],
            &["controller.max_delay_s", "controller.design_delay_s", "buffer"],
        ),
        (
            "[controller]\nwake = \"sleep\"\n",
            &[],
            &["controller.wake", "poll", "event"],
        ),
        (
            "[controller]\ntrigger = \"interrupt\"\n",
            &[],
            &["controller.trigger", "interrupt", "clock", "sample"],
        ),
        (
            "",
            &["controller.trigger=\"deadline\""],
            &["controller.trigger", "deadline", "clock", "sample"],
        ),
        (
            "[controller]\nswitching_law = \"saturation\"\nboundary_width = 0\n",
            &[],
            &["controller.boundary_width", "> 0"],
        ),
        (
            "",
            &["controller.torque_slew_limit_nm_per_s=-5"],
            &["controller.torque_slew_limit_nm_per_s", "[0, 1e9]"],
        ),
        ("[controller]\nq = [1, 2]\n", &[], &["controller.q", "length 4"]),
        ("[model]\nbody_mass_kg = 0\n", &[], &["model.body_mass_kg"]),
        (
            "[plant]\nmode = \"quantum\"\n",
            &[],
            &["plant.mode", "nonlinear", "linear"],
        ),
        ("[target]\nalpha = 0\n", &[], &["target.alpha", "(0, 100]"]),
        (
            "[plant]\ninitial_state = [0.6, 0, 0, 0]\n",
            &[],
            &["plant.initial_state[0]", "fall_angle_rad"],
        ),
        ("[rig]\nduration_s = -1\n", &[], &["rig.duration_s"]),
        (
            "[plant.delay]\njitter = \"normal\"\njitter_s = -0.001\n",
            &[],
            &["plant.delay.jitter_s", "[0, 1]"],
        ),
        (
            "",
            &["plant.delay.drift_s_per_s=1"],
            &["plant.delay.drift_s_per_s", "[-0.1, 0.1]"],
        ),
        (
            "",
            &["plant.delay.jitter=gamma"],
            &["plant.delay.jitter", "exponential"],
        ),
        ("x = [", &[], &["test.toml", "not valid TOML"]),
        (
            "",
            &["plant.input_delay_s"],
            &["--set plant.input_delay_s", "dotted.key=value"],
        ),
        (
            "",
            &["plant.input_delay_s=2"],
            &["--set plant.input_delay_s=2: key `plant.input_delay_s` = 2", "[0, 1]"],
        ),
        (
            "[rig]\nduration_s = 3\n",
            &["rig.duration_s.x=2"],
            &["rig.duration_s", "not a section"],
        ),
        ("", &["rig.duration_s.x=2"], &["rig.duration_s", "invalid type"]),
        ("", &["plant.params.mass=2"], &["plant.params", "unknown field `mass`"]),
        (
            "[plant]\nsensor_period_s = 0.00015\n",
            &[],
            &["plant.sensor_period_s", "plant.step_s", "whole steps"],
        ),
        (
            "",
            &["controller.rt.fifo_priority=100"],
            &["controller.rt.fifo_priority", "1..=99"],
        ),
        ("", &["plant.rt.cpu=-2"], &["plant.rt.cpu", "-1 (any)"]),
        (
            "",
            &["controller.sample_wait_s=0.002"],
            &["controller.sample_wait_s", "period_s"],
        ),
        (
            "",
            &["rig.max_deadline_miss_fraction=2"],
            &["rig.max_deadline_miss_fraction", "[0, 1]"],
        ),
        ("", &["rig.trace_s=61"], &["rig.trace_s", "61", "(0, 60] seconds"]),
        ("", &["rig.trace_s=-1"], &["rig.trace_s", "-1"]),
        ("", &["rig.trace_s=nan"], &["rig.trace_s"]),
    ];
    for (text, overrides, words) in cases {
        let message = error_text(text, overrides);
        for w in *words {
            assert!(message.contains(w), "{text:?} {overrides:?}: {message:?} lacks {w:?}");
        }
    }
}

#[test]
fn rig_names_are_limited_by_the_iceoryx2_paths() {
    // By hand: 255 − 29 (base) − 29 (prefix and root parts) − 10 (uid) − 131 (file name).
    assert_eq!(RIG_NAME_MAX_LEN, 56);
    let longest = "n".repeat(RIG_NAME_MAX_LEN);
    assert!(load("", &[&format!("rig.name={longest}")]).is_ok());
    let too_long = format!("rig.name={longest}x");
    let message = error_text("", &[&too_long]);
    for w in [
        &format!("--set {too_long}"),
        "key `rig.name`",
        "(57 characters)",
        "at most 56",
    ] {
        assert!(message.contains(w), "{message:?} lacks {w:?}");
    }
    // From the file, the file is named.
    let message = error_text(&format!("[rig]\nname = \"{}\"\n", "n".repeat(112)), &[]);
    assert!(message.starts_with("test.toml: key `rig.name`"), "{message}");
}

#[test]
fn the_readme_states_the_rig_name_limit_the_validator_enforces() {
    let readme =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../README.md")).unwrap_or_default();
    let stated = readme
        .split_once("`rig.name`: at most ")
        .and_then(|(_, rest)| rest.split_once(" characters"))
        .and_then(|(n, _)| n.parse::<usize>().ok());
    assert_eq!(
        stated,
        Some(RIG_NAME_MAX_LEN),
        "README.md's sentence on rig.name's length"
    );
}

#[test]
fn out_of_range_values_from_set_blame_the_set() {
    // (file, overrides, how the message starts)
    let cases: &[(&str, &[&str], &str)] = &[
        (
            "[controller]\nperiod_s = 0.001\n",
            &["controller.period_s=0.2"],
            "--set controller.period_s=0.2: key `controller.period_s` = 0.2 is out of range",
        ),
        // The same value in the file names the file.
        (
            "[controller]\nperiod_s = 0.2\n",
            &["plant.step_s=0.0001"],
            "test.toml: key `controller.period_s`",
        ),
        // The last --set of a key is the one in effect; an element of an array given whole.
        (
            "",
            &["controller.r=1", "controller.r=-1"],
            "--set controller.r=-1: key `controller.r`",
        ),
        (
            "",
            &["controller.q=[1, -2, 3, 4]"],
            "--set controller.q=[1, -2, 3, 4]: key `controller.q[1]`",
        ),
        // Wrong types and unknown keys too, but an unknown key in the file is the file's.
        (
            "",
            &["plant.step_s=fast"],
            "--set plant.step_s=fast: key `plant.step_s`: invalid type",
        ),
        (
            "",
            &["plant.stepp_s=0.001"],
            "--set plant.stepp_s=0.001: key `plant.stepp_s`: unknown field",
        ),
        (
            "[plant]\nstep_z = 1\n",
            &["plant.step_s=0.0001"],
            "test.toml: key `plant.step_z`: unknown field `step_z`",
        ),
    ];
    assert_blamed(cases);
    // with_overrides blames its arguments as well.
    let message = match Scenario::paper().with_overrides(&["rig.duration_s=86401".to_owned()]) {
        Ok(_) => panic!("a day and a second is out of range"),
        Err(e) => e.to_string(),
    };
    assert!(
        message.starts_with("--set rig.duration_s=86401: key `rig.duration_s`"),
        "{message}"
    );
    // 0 is "until stopped": valid, and the run never ends on its own.
    match Scenario::paper().with_overrides(&["rig.duration_s=0".to_owned()]) {
        Ok(s) => {
            assert!(s.until_stopped());
            assert_eq!(s.run_end_ns(5), TimeNs::MAX);
        }
        Err(e) => panic!("{e}"),
    }
    assert_eq!(Scenario::paper().run_end_ns(5), 25_000_000_005);
}

#[test]
fn monitor_foxglove_is_an_address_or_off() {
    use std::net::SocketAddr;
    assert_eq!(Scenario::paper().monitor.foxglove, None);
    let on = Scenario::paper().with_overrides(&["monitor.foxglove=\"127.0.0.1:8765\"".to_owned()]);
    match on {
        Ok(s) => assert_eq!(s.monitor.foxglove, Some(SocketAddr::from(([127, 0, 0, 1], 8765)))),
        Err(e) => panic!("{e}"),
    }
    let message = match Scenario::paper().with_overrides(&["monitor.foxglove=\"localhost\"".to_owned()]) {
        Ok(_) => panic!("a host without a port is refused"),
        Err(e) => e.to_string(),
    };
    for needle in ["monitor.foxglove", "\"localhost\"", "127.0.0.1:8765"] {
        assert!(message.contains(needle), "{needle:?} not in {message}");
    }
}

#[test]
fn monitor_foxglove_origins_are_web_origins() {
    let set = |v: &str| Scenario::paper().with_overrides(&[format!("monitor.foxglove_origins={v}")]);
    match set(r#"["https://Lichtblick.example:8443", "http://[fd00::1]:80"]"#) {
        Ok(s) => assert_eq!(
            s.monitor.foxglove_origins,
            ["https://lichtblick.example:8443", "http://[fd00::1]:80"]
        ),
        Err(e) => panic!("{e}"),
    }
    for bad in [
        r#"["lichtblick.example"]"#,
        r#"["https://a.example/path"]"#,
        r#"["https://a:port"]"#,
    ] {
        let message = match set(bad) {
            Ok(_) => panic!("{bad} is not an origin"),
            Err(e) => e.to_string(),
        };
        assert!(message.contains("monitor.foxglove_origins"), "{message}");
    }
}

#[test]
fn timing_pairs_that_cannot_run_name_both_keys() {
    // (overrides, both keys, the --set arguments blamed, words of the reason)
    let cases: &[(&[&str], [&str; 2], &str, &str)] = &[
        // The issue's cases: a 100 ms period or sensor period with the shipped 50 ms watchdogs.
        (
            &["controller.period_s=0.1"],
            ["plant.controller_timeout_s", "controller.period_s"],
            "--set controller.period_s=0.1",
            "0.301 s",
        ),
        // The plant looks at its watchdog once per sensor period: 3 × 1 ms + 100 ms.
        (
            &["plant.sensor_period_s=0.1"],
            ["plant.controller_timeout_s", "plant.sensor_period_s"],
            "--set plant.sensor_period_s=0.1",
            "0.103 s",
        ),
        (
            &["plant.sensor_period_s=0.1", "plant.controller_timeout_s=1"],
            ["controller.plant_timeout_s", "plant.sensor_period_s"],
            "--set plant.sensor_period_s=0.1",
            "0.301 s",
        ),
        // At the edge: 3 × 15 ms + 1 ms = 46 ms fits 50 ms, 3 × 17 ms + 1 ms = 52 ms does not.
        (
            &["controller.period_s=0.017"],
            ["plant.controller_timeout_s", "controller.period_s"],
            "--set controller.period_s=0.017",
            "0.052 s",
        ),
        (
            &["controller.plant_timeout_s=0.0035"],
            ["controller.plant_timeout_s", "plant.sensor_period_s"],
            "--set controller.plant_timeout_s=0.0035",
            "0.004 s",
        ),
        (
            &["controller.sample_wait_s=0.002"],
            ["controller.sample_wait_s", "controller.period_s"],
            "--set controller.sample_wait_s=0.002",
            "within its period",
        ),
        (
            &["controller.lateness_budget_s=0.0015"],
            ["controller.lateness_budget_s", "controller.period_s"],
            "--set controller.lateness_budget_s=0.0015",
            "at most controller.period_s",
        ),
        (
            &["controller.sample_wait_s=0.0006"],
            ["controller.sample_wait_s", "controller.lateness_budget_s"],
            "--set controller.sample_wait_s=0.0006",
            "deadline miss",
        ),
        (
            &["controller.wake_lead_s=0.0008"],
            ["controller.wake_lead_s", "controller.sample_wait_s"],
            "--set controller.wake_lead_s=0.0008",
            "must end within controller.period_s",
        ),
        (
            &["controller.wake_lead_s=0.00025"],
            ["controller.wake_lead_s", "controller.lateness_budget_s"],
            "--set controller.wake_lead_s=0.00025",
            "would be a deadline miss",
        ),
        (
            &["controller.period_s=0.0015", "plant.step_s=0.001"],
            ["controller.period_s", "plant.step_s"],
            "--set controller.period_s=0.0015 --set plant.step_s=0.001",
            "whole steps",
        ),
    ];
    for (overrides, keys, blamed, reason) in cases {
        let message = error_text("", overrides);
        for w in [keys[0], keys[1], "inconsistent", reason] {
            assert!(message.contains(w), "{overrides:?}: {message:?} lacks {w:?}");
        }
        assert!(
            message.starts_with(&format!("{blamed}: keys")),
            "{overrides:?}: {message}"
        );
    }
    // From the file: the file is named.
    let message = error_text("[plant]\nsensor_period_s = 0.1\ncontroller_timeout_s = 1\n", &[]);
    assert!(
        message.starts_with("test.toml: keys `controller.plant_timeout_s` = 0.05"),
        "{message}"
    );
    // Consistent slow loops pass: watchdogs raised with the periods.
    let slow = load(
        "",
        &[
            "controller.period_s=0.1",
            "plant.controller_timeout_s=0.45",
            "plant.sensor_period_s=0.1",
            "controller.plant_timeout_s=0.5",
        ],
    );
    assert!(slow.is_ok(), "{:?}", slow.err().map(|e| e.to_string()));
    assert!(load("", &["controller.period_s=0.015"]).is_ok());
}

#[test]
fn push_is_configured_only_when_nonzero() {
    let quiet = match load("", &[]) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(quiet.plant.disturbance.push, None);
    let pushed = match load("", &["plant.disturbance.push_nm=40", "plant.disturbance.push_at_s=2"]) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(
        pushed.plant.disturbance.push,
        Some(Push {
            torque_nm: 40.0,
            start_ns: 2_000_000_000,
            duration_ns: 100_000_000
        })
    );
}
