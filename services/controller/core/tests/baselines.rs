//! The built-in baselines against computations of their own: the LQR gain against Kleinman's
//! Newton iteration on the CARE (not the crate's Riccati solver), the PID's closed loop on the
//! linear model against its placed poles.

use nalgebra::{Matrix4, RowVector4, SMatrix, SVector, Vector4};
mod common;

use common::options;
use twip_controller::{ControlLaw, Design, DesignParams, LinearModel, Measurement, PidGains};

/// P of the Lyapunov equation Fᵀ P + P F + W = 0, by the Kronecker form (16 unknowns).
fn lyapunov(f: &Matrix4<f64>, w: &Matrix4<f64>) -> Matrix4<f64> {
    let mut big = SMatrix::<f64, 16, 16>::zeros();
    let eye = Matrix4::<f64>::identity();
    // vec(Fᵀ P + P F) = (I ⊗ Fᵀ + Fᵀ ⊗ I) vec(P), column-major vec.
    for i in 0..4 {
        for j in 0..4 {
            for k in 0..4 {
                for l in 0..4 {
                    big[(i + 4 * j, k + 4 * l)] = eye[(j, l)] * f[(k, i)] + f[(l, j)] * eye[(i, k)];
                }
            }
        }
    }
    let rhs = SVector::<f64, 16>::from_iterator(w.iter().map(|v| -v));
    let p = match big.lu().solve(&rhs) {
        Some(p) => p,
        None => panic!("singular Lyapunov operator"),
    };
    let p = Matrix4::from_iterator(p.iter().copied());
    (p + p.transpose()) * 0.5
}

/// The stabilizing CARE gain by Kleinman's iteration from a stabilizing `k0` (u = −K X).
fn kleinman(a: &Matrix4<f64>, b: &Vector4<f64>, q: &Matrix4<f64>, r: f64, k0: RowVector4<f64>) -> RowVector4<f64> {
    let mut k = k0;
    for _ in 0..60 {
        let f = a - b * k;
        let p = lyapunov(&f, &(q + k.transpose() * k * r));
        k = b.transpose() * p / r;
    }
    k
}

fn max_real_eigenvalue(m: &Matrix4<f64>) -> f64 {
    m.complex_eigenvalues()
        .iter()
        .map(|e| e.re)
        .fold(f64::NEG_INFINITY, f64::max)
}

#[test]
fn lqr_gain_is_the_textbook_care_gain_on_a_and_b() {
    let params = ControlLaw::Lqr.design_params(DesignParams::paper());
    assert_eq!(params.delay_s, 0.0);
    let design = match Design::new(params) {
        Ok(d) => d,
        Err(e) => panic!("{e}"),
    };
    let lin = LinearModel::from_params(&params.model);
    let q = Matrix4::from_diagonal(&Vector4::from(params.q_diag));
    // A stabilizing start: the pole placement of docs/pid-tuning.md (u = −K X).
    let k0 = -RowVector4::new(241.686, 88.2196, 6.075, 23.2875);
    assert!(max_real_eigenvalue(&(lin.a - lin.b * k0)) < 0.0);
    let k = kleinman(&lin.a, &lin.b, &q, params.r, k0);
    for i in 0..4 {
        assert!(
            (design.gain[i] - k[i]).abs() <= 1e-7 * k.norm(),
            "K[{i}]: {} vs Kleinman's {}",
            design.gain[i],
            k[i]
        );
    }
    // B0 = B (no delay in the design) and the Riccati residual of the design's P at (A, B, Q, R).
    assert_eq!(design.b0, lin.b);
    let p = design.pz;
    let residual = lin.a.transpose() * p + p * lin.a - p * lin.b * lin.b.transpose() * p / params.r + q;
    assert!(
        residual.norm() <= 1e-8 * (q.norm() + p.norm()),
        "residual {}",
        residual.norm()
    );
    assert!(max_real_eigenvalue(&(lin.a - lin.b * design.gain)) < 0.0);
}

#[test]
fn lqr_steps_the_raw_state_with_the_tracking_feedforward_and_no_switching() {
    let law = ControlLaw::Lqr;
    let params = law.design_params(DesignParams::paper());
    let design = match Design::new(params) {
        Ok(d) => d,
        Err(e) => panic!("{e}"),
    };
    let options = law.options(options());
    assert!(!options.predictor && !options.switching);
    let mut c = law.controller(design.clone(), options, 0);
    let state = [0.02, -0.1, 0.3, 1.0];
    let t_ns = 1_000_000;
    let out = c.step(
        &Measurement {
            sampled_ns: t_ns,
            state,
        },
        t_ns,
    );
    let xbar = params.target.state_at(1e-3);
    let y = Vector4::from(state) - xbar;
    let expected = -(design.gain * y)[0] - lin_feedforward(&design, 1e-3);
    assert!(
        (out.u0 - expected).abs() <= 1e-9 * expected.abs().max(1.0),
        "{} vs {expected}",
        out.u0
    );
    assert_eq!(out.u1, 0.0);
    assert_eq!(out.horizon_ns, 0);
    assert_eq!(out.acts_at_ns, t_ns, "no delay assumed");
}

/// R⁻¹ Bᵀ b_z(t), the tracking feed-forward of eq. (14) at τ = 0.
fn lin_feedforward(design: &Design, t_s: f64) -> f64 {
    design.b0.dot(&design.bz.eval(t_s)) / design.params.r
}

#[test]
fn the_default_pid_closes_a_stable_loop_on_the_linear_model() {
    // The PD parts (the filter is fast): the cascade is the state feedback
    // u = [k_p,φ, k_d,φ, k_p,φ k_p,x, k_p,φ k_d,x] X, whose poles were placed at ω = 6 rad/s,
    // ζ = 0.7 and ω = 0.5 rad/s, ζ = 0.9 (docs/pid-tuning.md).
    let g = PidGains::baseline();
    let lin = LinearModel::from_params(&DesignParams::paper().model);
    let k = RowVector4::new(
        g.pitch_kp,
        g.pitch_kd,
        g.pitch_kp * g.position_kp,
        g.pitch_kp * g.position_kd,
    );
    let closed = lin.a + lin.b * k;
    let mut eig: Vec<(f64, f64)> = closed
        .complex_eigenvalues()
        .iter()
        .map(|e| (e.re, e.im.abs()))
        .collect();
    eig.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Each placed pair: −ζω ± jω√(1 − ζ²), to the rounding of the shipped gains.
    for (placed, (w, zeta)) in [(eig[0], (6.0_f64, 0.7_f64)), (eig[3], (0.5, 0.9))] {
        let (re, im) = (-zeta * w, w * (1.0 - zeta * zeta).sqrt());
        assert!(
            (placed.0 - re).abs() < 0.02 * w && (placed.1 - im).abs() < 0.03 * w,
            "{placed:?} vs ({re}, {im}); all {eig:?}"
        );
    }
    assert!(eig.iter().all(|e| e.0 < 0.0), "{eig:?}");
}
