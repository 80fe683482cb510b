//! `controller.law = "lqr"` and `"pid"`: the effective design and options, `[controller.pid]`.

use super::{error_text, load};
use crate::Scenario;
use twip_controller::{ControlLaw, PidGains};

fn scenario(overrides: &[&str]) -> Scenario {
    match load("", overrides) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn lqr_designs_for_no_delay_on_the_raw_state_without_switching() {
    // Whatever the delay, predictor and switching keys say.
    let s = scenario(&[
        "controller.law=\"lqr\"",
        "controller.design_delay_s=0.02",
        "controller.predictor=true",
        "controller.switching=true",
    ]);
    assert_eq!(s.control_law, Some(ControlLaw::Lqr));
    assert_eq!(s.design.delay_s, 0.0);
    assert!(!s.law.predictor && !s.law.switching);
    // The weights and the target stay the configured ones.
    let paper = Scenario::paper();
    assert_eq!(s.design.q_diag, paper.design.q_diag);
    assert_eq!(s.design.r, paper.design.r);
    assert_eq!(s.design.target, paper.design.target);
    // The paper's law is left as configured.
    let p = scenario(&["controller.design_delay_s=0.02"]);
    assert_eq!(p.control_law, Some(ControlLaw::Paper));
    assert_eq!(p.design.delay_s, 0.02);
    assert!(p.law.predictor && p.law.switching);
}

#[test]
fn pid_takes_its_gains_from_the_pid_section() {
    let defaults = scenario(&["controller.law=\"pid\""]);
    assert_eq!(defaults.control_law, Some(ControlLaw::Pid(PidGains::baseline())));
    assert_eq!(defaults.design.delay_s, 0.0);
    assert!(!defaults.law.predictor && !defaults.law.switching);
    let s = scenario(&[
        "controller.law=\"pid\"",
        "controller.pid.pitch_kp=300",
        "controller.pid.pitch_ki=5",
        "controller.pid.pitch_kd=90",
        "controller.pid.position_kp=0.03",
        "controller.pid.position_ki=0.001",
        "controller.pid.position_kd=0.1",
        "controller.pid.derivative_filter_s=0.004",
        "controller.pid.max_pitch_rad=0.2",
    ]);
    let expected = PidGains {
        pitch_kp: 300.0,
        pitch_ki: 5.0,
        pitch_kd: 90.0,
        position_kp: 0.03,
        position_ki: 0.001,
        position_kd: 0.1,
        derivative_filter_s: 0.004,
        max_pitch_rad: 0.2,
    };
    assert_eq!(s.control_law, Some(ControlLaw::Pid(expected)));
}

#[test]
fn every_pid_key_is_range_checked_by_name_value_and_range() {
    for (set, words) in [
        (
            "controller.pid.pitch_kp=-1",
            ["controller.pid.pitch_kp", "-1", "[0, 1e6]"],
        ),
        (
            "controller.pid.pitch_ki=2e6",
            ["controller.pid.pitch_ki", "2000000", "[0, 1e6]"],
        ),
        (
            "controller.pid.pitch_kd=-0.5",
            ["controller.pid.pitch_kd", "-0.5", "[0, 1e6]"],
        ),
        (
            "controller.pid.position_kp=101",
            ["controller.pid.position_kp", "101", "[0, 100]"],
        ),
        (
            "controller.pid.position_ki=-1",
            ["controller.pid.position_ki", "-1", "[0, 100]"],
        ),
        (
            "controller.pid.position_kd=nan",
            ["controller.pid.position_kd", "NaN", "[0, 100]"],
        ),
        (
            "controller.pid.derivative_filter_s=2",
            ["controller.pid.derivative_filter_s", "2", "[0, 1]"],
        ),
        (
            "controller.pid.max_pitch_rad=0",
            ["controller.pid.max_pitch_rad", "0", "(0, 1.5]"],
        ),
    ] {
        let message = error_text("", &[set]);
        for word in words {
            assert!(message.contains(word), "{set}: {message}");
        }
        assert!(message.starts_with(&format!("--set {set}")), "{set}: {message}");
    }
    let message = error_text("[controller.pid]\npitch_gain = 1\n", &[]);
    assert!(message.contains("pitch_gain"), "{message}");
}

#[test]
fn a_measured_delay_needs_the_papers_law() {
    for law in ["lqr", "pid"] {
        let message = error_text(
            "[controller]\ndelay = \"measured\"\n",
            &[&format!("controller.law=\"{law}\"")],
        );
        for word in ["controller.delay", "controller.law", law, "\"design\""] {
            assert!(message.contains(word), "{law}: {message}");
        }
    }
    let paper = load("[controller]\ndelay = \"measured\"\n", &[]);
    assert!(paper.is_ok_and(|s| s.measured_delay.is_some()));
}

/// `[controller.external]`: every key checked by name, value and range, with its argv and the
/// timing rule it must keep; the validated values in the scenario.
#[test]
fn every_external_key_is_checked_by_name_value_and_range() {
    let external = "controller.law=\"external\"";
    for (set, words) in [
        (
            "controller.external.reply_timeout_s=0",
            ["controller.external.reply_timeout_s", "0", "(0, 1]"],
        ),
        (
            "controller.external.timeout_s=-1",
            ["controller.external.timeout_s", "-1", "(0, 10]"],
        ),
        (
            "controller.external.lockstep_timeout_s=inf",
            ["controller.external.lockstep_timeout_s", "inf", "(0, 600]"],
        ),
        (
            "controller.external.max_bad_fraction=1.5",
            ["controller.external.max_bad_fraction", "1.5", "[0, 1]"],
        ),
        (
            "controller.external.command=[\"python3\", \"\"]",
            ["controller.external.command[1]", "\"\"", "argv"],
        ),
    ] {
        let message = error_text("", &[external, set]);
        for word in words {
            assert!(message.contains(word), "{set}: {message}");
        }
    }
    // The reply must come within the period, after the wait for the sample.
    let message = error_text("", &[external, "controller.external.reply_timeout_s=0.0008"]);
    for word in [
        "controller.external.reply_timeout_s",
        "controller.period_s",
        "sample_wait_s",
    ] {
        assert!(message.contains(word), "{message}");
    }
    let message = error_text("[controller]\ndelay = \"measured\"\n", &[external]);
    assert!(
        message.contains("controller.delay") && message.contains("external"),
        "{message}"
    );
    let s = scenario(&[external, "controller.external.command=[\"python3\", \"ctl.py\"]"]);
    let config = s.external.unwrap_or_else(|| panic!("an external law has its config"));
    assert_eq!(config.command, ["python3", "ctl.py"]);
    assert_eq!(config.reply_timeout_ns, 500_000);
    assert_eq!(config.describe(), "python3 ctl.py");
    assert!(scenario(&[]).external.is_none());
}
