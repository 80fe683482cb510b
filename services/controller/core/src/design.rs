//! The off-line design of Sect. 3: B0, Q̃, P_z, b_z and the switching gain.
//!
//! Everything here is computed once, before the loop starts; the per-step law in
//! [`crate::law`] only evaluates what this module precomputes.

use crate::exp_poly::ExpPoly;
use crate::linearization::LinearModel;
use crate::riccati::{self, CareError};
use crate::target::BackAndForthTarget;
use nalgebra::{DMatrix, Matrix4, RowVector4, Vector4};
use twip_shared_types::ModelParams;

/// What the design needs: the model it designs on, the assumed delay and the tuning of Sect. 4.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DesignParams {
    /// Physical parameters the linear model is built from.
    pub model: ModelParams,
    /// The input delay τ the design assumes, s (may differ from the plant's real delay).
    pub delay_s: f64,
    /// Diagonal of the state weight Q of eq. (7).
    pub q_diag: [f64; 4],
    /// Input weight R of eq. (7) (a scalar: one torque input).
    pub r: f64,
    /// The row G of the sliding functional, eq. (17).
    pub g: [f64; 4],
    /// μ > 0 of eq. (19): the reaching margin.
    pub mu: f64,
    /// D ≥ 0 of eqs. (8) and (19): the bound on ‖ω‖.
    pub d: f64,
    /// The tracking target X̄(t).
    pub target: BackAndForthTarget,
}

impl DesignParams {
    /// The tuning of the paper's Sect. 4.
    pub fn paper() -> Self {
        Self {
            model: ModelParams::paper(),
            delay_s: 0.01,
            q_diag: [10000.0, 0.0, 5.0, 0.0],
            r: 1.0,
            g: [0.0, 108.0 / 23.0, 0.0, 54.0 / 11.0],
            mu: 0.1,
            d: 1.0,
            target: BackAndForthTarget::paper(),
        }
    }
}

/// Why a design could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    /// The Riccati equation (15) with t_f = ∞ has no stabilizing solution or Q̃, R are invalid.
    #[error("Riccati equation (15): {0}")]
    Riccati(#[from] CareError),
    /// G B0 is zero: the switched control (19) is undefined.
    #[error(
        "G·B0 = {g_b0:e} is (numerically) zero, so the switched control of eq. (19) is undefined; \
         choose controller.g with a component along B0"
    )]
    SwitchingSurfaceSingular {
        /// The value of G B0.
        g_b0: f64,
    },
    /// A design input is not finite or outside its range.
    #[error("design parameter {name} = {value} is invalid: {allowed}")]
    InvalidParameter {
        /// Which parameter.
        name: &'static str,
        /// Its value.
        value: f64,
        /// The allowed range.
        allowed: &'static str,
    },
}

/// The complete controller design: every constant the law of eqs. (17)–(20) needs.
#[derive(Clone, Debug, PartialEq)]
pub struct Design {
    /// The inputs this design was made from.
    pub params: DesignParams,
    /// A and B of eq. (4).
    pub linear: LinearModel,
    /// e^(Aτ).
    pub exp_a_tau: Matrix4<f64>,
    /// e^(−Aτ).
    pub exp_neg_a_tau: Matrix4<f64>,
    /// B0 = e^(−Aτ) B (eq. 10).
    pub b0: Vector4<f64>,
    /// Q̃ = (e^(Aτ))ᵀ Q e^(Aτ) (eq. 12).
    pub q_tilde: Matrix4<f64>,
    /// P_z, the stabilizing solution of eq. (15) with t_f = ∞.
    pub pz: Matrix4<f64>,
    /// K = R⁻¹ B0ᵀ P_z: u0 = −K Z − R⁻¹ B0ᵀ b_z (eq. 14).
    pub gain: RowVector4<f64>,
    /// A − B0 R⁻¹ B0ᵀ P_z: the nominal closed loop of eq. (17).
    pub closed_loop: Matrix4<f64>,
    /// Eigenvalues (re, im) of the nominal closed loop.
    pub closed_loop_eigenvalues: Vec<(f64, f64)>,
    /// Relative residual of eq. (15) at P_z.
    pub riccati_residual: f64,
    /// σ(t) = A X̄ − dX̄/dt (eq. 6).
    pub sigma: ExpPoly,
    /// b_z(t), the solution of eq. (16) with b_z(∞) = 0.
    pub bz: ExpPoly,
    /// G B0 of eq. (19).
    pub g_b0: f64,
    /// ‖G e^(−Aτ)‖ (Euclidean) of eq. (19).
    pub g_exp_neg_a_tau_norm: f64,
    /// (G B0)⁻¹ (μ + D ‖G e^(−Aτ)‖) of eq. (19); u1 = −switching_gain · sgn(s).
    pub switching_gain: f64,
}

impl Design {
    /// Makes the design of Sect. 3 for `params`.
    pub fn new(params: DesignParams) -> Result<Self, DesignError> {
        check_params(&params)?;
        let linear = LinearModel::from_params(&params.model);
        let a = linear.a;
        let tau = params.delay_s;
        let exp_a_tau = (a * tau).exp();
        let exp_neg_a_tau = (a * -tau).exp();
        let b0 = exp_neg_a_tau * linear.b;
        let q = Matrix4::from_diagonal(&Vector4::from(params.q_diag));
        let q_tilde = exp_a_tau.transpose() * q * exp_a_tau;
        let q_tilde = (q_tilde + q_tilde.transpose()) * 0.5;

        let care = riccati::solve_care(
            &DMatrix::from_column_slice(4, 4, a.as_slice()),
            &DMatrix::from_column_slice(4, 1, b0.as_slice()),
            &DMatrix::from_column_slice(4, 4, q_tilde.as_slice()),
            &DMatrix::from_element(1, 1, params.r),
        )?;
        let pz = Matrix4::from_column_slice(care.p.as_slice());
        let gain = b0.transpose() * pz / params.r;
        let closed_loop = a - b0 * gain;

        let sigma = params.target.sigma(&a);
        let bz = solve_feedforward(&closed_loop, &(pz * exp_neg_a_tau), &sigma.shifted(tau));

        let g = RowVector4::from(params.g);
        let g_b0 = (g * b0)[0];
        if g_b0.is_nan() || g_b0.abs() <= 1e-12 {
            return Err(DesignError::SwitchingSurfaceSingular { g_b0 });
        }
        let g_exp_neg_a_tau_norm = (g * exp_neg_a_tau).norm();
        let switching_gain = (params.mu + params.d * g_exp_neg_a_tau_norm) / g_b0;

        Ok(Self {
            params,
            linear,
            exp_a_tau,
            exp_neg_a_tau,
            b0,
            q_tilde,
            pz,
            gain,
            closed_loop,
            closed_loop_eigenvalues: care.closed_loop_eigenvalues,
            riccati_residual: care.residual,
            sigma,
            bz,
            g_b0,
            g_exp_neg_a_tau_norm,
            switching_gain,
        })
    }

    /// b_z coefficients as printed in Sect. 4: one row per component, [t², t, 1].
    pub fn bz_coeffs_printed_order(&self) -> [[f64; 3]; 4] {
        let [c0, c1, c2] = self.bz.coeffs;
        std::array::from_fn(|i| [c2[i], c1[i], c0[i]])
    }
}

/// Solves eq. (16) with t_f = ∞: ḃ = −A_clᵀ b − F σ(t + τ), b(∞) = 0, where F = P_z e^(−Aτ).
///
/// For a forcing e^(−αt)(f₀ + f₁t + f₂t²) the decaying solution is e^(−αt)(c₀ + c₁t + c₂t²) with
/// (A_clᵀ − αI)c₂ = −f₂, (A_clᵀ − αI)c₁ = −f₁ − 2c₂, (A_clᵀ − αI)c₀ = −f₀ − c₁: matching powers
/// of t. A_cl is Hurwitz and α > 0, so A_clᵀ − αI is invertible; the homogeneous part must vanish
/// for b(∞) = 0.
fn solve_feedforward(closed_loop: &Matrix4<f64>, forcing_map: &Matrix4<f64>, shifted_sigma: &ExpPoly) -> ExpPoly {
    let f = shifted_sigma.mapped(forcing_map);
    let alpha = f.rate;
    let lhs = closed_loop.transpose() - Matrix4::from_diagonal_element(alpha);
    let lu = lhs.lu();
    let solve = |rhs: Vector4<f64>| lu.solve(&rhs).unwrap_or_else(Vector4::zeros);
    let [f0, f1, f2] = f.coeffs;
    let c2 = solve(-f2);
    let c1 = solve(-f1 - c2 * 2.0);
    let c0 = solve(-f0 - c1);
    ExpPoly {
        rate: alpha,
        coeffs: [c0, c1, c2],
    }
}

fn check_params(p: &DesignParams) -> Result<(), DesignError> {
    let invalid = |name, value, allowed| Err(DesignError::InvalidParameter { name, value, allowed });
    for (name, value) in p.model.named() {
        if !(value.is_finite() && value > 0.0) {
            return invalid(name, value, "must be finite and > 0");
        }
    }
    if !(p.delay_s.is_finite() && p.delay_s >= 0.0) {
        return invalid("delay_s", p.delay_s, "must be finite and >= 0");
    }
    for value in p.q_diag {
        if !(value.is_finite() && value >= 0.0) {
            return invalid("q", value, "entries must be finite and >= 0");
        }
    }
    if !(p.r.is_finite() && p.r > 0.0) {
        return invalid("r", p.r, "must be finite and > 0");
    }
    if let Some(&value) = p.g.iter().find(|v| !v.is_finite()) {
        return invalid("g", value, "entries must be finite");
    }
    if !(p.mu.is_finite() && p.mu > 0.0) {
        return invalid("mu", p.mu, "must be finite and > 0");
    }
    if !(p.d.is_finite() && p.d >= 0.0) {
        return invalid("d", p.d, "must be finite and >= 0");
    }
    if !(p.target.alpha.is_finite() && p.target.alpha > 0.0) {
        return invalid("target.alpha", p.target.alpha, "must be finite and > 0");
    }
    if !p.target.a.is_finite() {
        return invalid("target.a", p.target.a, "must be finite");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::printed;

    fn paper() -> Design {
        match Design::new(DesignParams::paper()) {
            Ok(d) => d,
            Err(e) => panic!("paper design failed: {e}"),
        }
    }

    #[test]
    fn b0_matches_the_printed_value_to_4_decimals() {
        let b0 = paper().b0;
        for (i, printed) in printed::B0.iter().enumerate() {
            assert!((b0[i] - printed).abs() <= 0.5e-4, "B0[{i}] = {} vs {printed}", b0[i]);
        }
    }

    #[test]
    fn pz_matches_every_printed_entry_within_0_01_percent() {
        let d = paper();
        for (i, row) in printed::PZ.iter().enumerate() {
            for (j, &p) in row.iter().enumerate() {
                let rel = (d.pz[(i, j)] - p).abs() / p.abs();
                assert!(
                    rel < 1e-4,
                    "Pz[{i}][{j}] = {} vs printed {p} (rel {rel:e})",
                    d.pz[(i, j)]
                );
            }
        }
        assert!(d.riccati_residual < 1e-10, "residual {}", d.riccati_residual);
    }

    #[test]
    fn bz_coefficients_match_the_printed_ones_within_1_percent() {
        let got = paper().bz_coeffs_printed_order();
        for (i, row) in printed::BZ.iter().enumerate() {
            for (j, &p) in row.iter().enumerate() {
                let rel = (got[i][j] - p).abs() / p.abs();
                assert!(rel < 0.01, "bz[{i}][{j}] = {} vs printed {p} (rel {rel})", got[i][j]);
            }
        }
        assert_eq!(paper().bz.rate, 0.5);
    }

    #[test]
    fn bz_solves_eq_16() {
        // ḃ = −A_clᵀ b − P_z e^(−Aτ) σ(t + τ), checked by central differences at several t.
        let d = paper();
        let forcing = d.sigma.shifted(d.params.delay_s).mapped(&(d.pz * d.exp_neg_a_tau));
        for &t in &[0.0, 0.5, 2.0, 6.0, 15.0] {
            let h = 1e-5;
            let bdot = (d.bz.eval(t + h) - d.bz.eval(t - h)) / (2.0 * h);
            let rhs = -d.closed_loop.transpose() * d.bz.eval(t) - forcing.eval(t);
            assert!((bdot - rhs).norm() < 1e-5 * (1.0 + rhs.norm()), "t={t}");
        }
        assert!(d.bz.eval(60.0).norm() < 1e-6);
    }

    #[test]
    fn zero_delay_gives_b0_equal_to_b() {
        let d = Design::new(DesignParams {
            delay_s: 0.0,
            ..DesignParams::paper()
        });
        let d = match d {
            Ok(d) => d,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(d.b0, d.linear.b);
        assert_eq!(d.exp_a_tau, Matrix4::identity());
    }

    #[test]
    fn switching_gain_follows_eq_19() {
        let d = paper();
        let g = RowVector4::from(DesignParams::paper().g);
        // G B ≈ −1 + 2 = 1 for the printed G and B; B0 is close to B.
        assert!((d.g_b0 - 1.0).abs() < 0.01, "{}", d.g_b0);
        let expected = (0.1 + (g * d.exp_neg_a_tau).norm()) / (g * d.b0)[0];
        assert!((d.switching_gain - expected).abs() < 1e-12);
        assert!(d.closed_loop_eigenvalues.iter().all(|&(re, _)| re < 0.0));
    }

    #[test]
    fn invalid_inputs_are_rejected_by_name() {
        let bad_r = Design::new(DesignParams {
            r: 0.0,
            ..DesignParams::paper()
        });
        assert!(matches!(bad_r, Err(DesignError::InvalidParameter { name: "r", .. })));
        let bad_g = Design::new(DesignParams {
            g: [1.0, 0.0, 0.0, 0.0],
            ..DesignParams::paper()
        });
        // G = e₁ gives G B0 = B0[0] ≈ 0.002: defined, but G = e₃ − (B0₃/B0₁)e₁ would be singular.
        assert!(bad_g.is_ok());
        let b0 = paper().b0;
        let singular = Design::new(DesignParams {
            g: [1.0, 0.0, -b0[0] / b0[2], 0.0],
            ..DesignParams::paper()
        });
        assert!(
            matches!(singular, Err(DesignError::SwitchingSurfaceSingular { .. })),
            "{singular:?}"
        );
    }
}
