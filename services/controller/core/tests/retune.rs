//! A live change of the tunables (`Controller::retune`): from the next step the law is the new
//! design's and options', computed here from the new design's own matrices; the state that
//! must carry over (the last command for the slew limit, the PID's integrals) does.

use nalgebra::Vector4;
mod common;

use common::options;
use twip_controller::{ControlLaw, Design, DesignParams, LawOptions, Measurement, PidGains};

fn design(params: DesignParams) -> Design {
    match Design::new(params) {
        Ok(d) => d,
        Err(e) => panic!("{e}"),
    }
}

fn at(k: u64, state: [f64; 4]) -> (Measurement, u64) {
    let t = k * 1_000_000;
    (Measurement { sampled_ns: t, state }, t)
}

#[test]
fn after_a_retune_the_lqr_steps_with_the_new_weights_gain_and_target() {
    let law = ControlLaw::Lqr;
    let before = law.design_params(DesignParams::paper());
    let mut c = law.controller(design(before), law.options(options()), 0);
    let state = [0.02, -0.1, 0.3, 1.0];
    for k in 1..=5 {
        let (m, t) = at(k, state);
        c.step(&m, t);
    }
    let mut after = before;
    after.q_diag = [800.0, 5.0, 40.0, 20.0];
    after.target.a *= 0.5;
    let new = design(after);
    let old = c.retune(Box::new(new.clone()), law.options(options()), None);
    assert_eq!(old.params, before);
    let (m, t) = at(6, state);
    let out = c.step(&m, t);
    let y = Vector4::from(state) - after.target.state_at(6e-3);
    let feedforward = new.b0.dot(&new.bz.eval(6e-3)) / new.params.r;
    let expected = -(new.gain * y)[0] - feedforward;
    assert!(
        (out.u0 - expected).abs() <= 1e-9 * expected.abs().max(1.0),
        "{} vs {expected}",
        out.u0
    );
    assert_ne!(new.gain, old.gain);
}

#[test]
fn switching_off_live_leaves_the_optimal_part_and_the_slew_limit_keeps_its_history() {
    let params = DesignParams::paper();
    let mut limited = options();
    limited.torque_slew_limit_nm_per_s = 2000.0; // 2 N·m per 1 ms step
    let mut c = ControlLaw::Paper.controller(design(params), limited, 0);
    let state = [0.05, 0.2, 0.0, 0.0];
    let mut last = 0.0;
    for k in 1..=20 {
        let (m, t) = at(k, state);
        last = c.step(&m, t).torque_nm;
    }
    let off = LawOptions {
        switching: false,
        ..limited
    };
    drop(c.retune(Box::new(design(params)), off, None));
    let (m, t) = at(21, state);
    let out = c.step(&m, t);
    assert_eq!(out.u1, 0.0);
    // The step from the last command before the change is still limited to 2 N·m.
    assert!(
        (out.torque_nm - last).abs() <= 2.0 + 1e-9,
        "{} after {last}",
        out.torque_nm
    );
    assert_eq!(out.s, 0.0, "the sliding manifold restarts at the change");
}

#[test]
fn new_pid_gains_keep_the_integrals() {
    let gains = PidGains::baseline();
    let law = ControlLaw::Pid(gains);
    let params = law.design_params(DesignParams::paper());
    let mut c = law.controller(design(params), law.options(options()), 0);
    for k in 1..=50 {
        let (m, t) = at(k, [0.01, 0.0, -0.2, 0.0]);
        c.step(&m, t);
    }
    let integrals = |c: &twip_controller::Controller| match c.pid() {
        Some(p) => (p.position_integral(), p.pitch_integral()),
        None => panic!("a PID law has a PID"),
    };
    let before = integrals(&c);
    assert!(before.0 != 0.0 && before.1 != 0.0);
    let retuned = PidGains {
        pitch_kp: gains.pitch_kp * 1.5,
        ..gains
    };
    drop(c.retune(Box::new(design(params)), law.options(options()), Some(retuned)));
    assert_eq!(integrals(&c), before);
    assert_eq!(c.pid().map(|p| p.gains().pitch_kp), Some(gains.pitch_kp * 1.5));
}
