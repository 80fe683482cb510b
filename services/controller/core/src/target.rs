//! The trajectory tracking target X̄(t) of Sect. 4: the back-and-forth motion.

use crate::exp_poly::ExpPoly;
use nalgebra::{Matrix4, Vector4};
use twip_shared_types::state;

/// The back-and-forth target φ̄ = 0, x̄(t) = (a t − t²) e^(−αt) (Sect. 4).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BackAndForthTarget {
    /// a, m/s: initial slope of x̄ (the paper uses 20).
    pub a: f64,
    /// α, 1/s: decay rate bringing the TWIP back to the start (the paper uses 0.5).
    pub alpha: f64,
}

impl BackAndForthTarget {
    /// The paper's target: a = 20, α = 0.5.
    pub fn paper() -> Self {
        Self { a: 20.0, alpha: 0.5 }
    }

    /// X̄(t) = [0, 0, x̄, dx̄/dt]ᵀ as an exponential polynomial.
    pub fn state(&self) -> ExpPoly {
        let mut position = ExpPoly::zero(self.alpha);
        position.coeffs[1][state::X] = self.a;
        position.coeffs[2][state::X] = -1.0;
        let mut x_to_x_dot = Matrix4::zeros();
        x_to_x_dot[(state::X_DOT, state::X)] = 1.0;
        position.plus(&position.derivative().mapped(&x_to_x_dot))
    }

    /// σ(t) = A X̄(t) − dX̄/dt (eq. 6), the forcing term of the tracking-error system.
    pub fn sigma(&self, a: &Matrix4<f64>) -> ExpPoly {
        let target = self.state();
        target
            .mapped(a)
            .plus(&target.derivative().mapped(&Matrix4::from_diagonal_element(-1.0)))
    }

    /// x̄(t), m.
    pub fn position_m(&self, t_s: f64) -> f64 {
        (self.a * t_s - t_s * t_s) * (-self.alpha * t_s).exp()
    }

    /// The instant x̄ peaks and its peak value, (s, m): the positive root of α t² − (2 + αa) t + a.
    pub fn peak(&self) -> (f64, f64) {
        let (a, al) = (self.a, self.alpha);
        let b = 2.0 + al * a;
        let t = (b - (b * b - 4.0 * al * a).sqrt()) / (2.0 * al);
        (t, self.position_m(t))
    }

    /// Convenience: X̄ evaluated at `t_s`.
    pub fn state_at(&self, t_s: f64) -> Vector4<f64> {
        self.state().eval(t_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linearization::LinearModel;
    use twip_shared_types::ModelParams;

    #[test]
    fn target_state_matches_the_printed_formula() {
        // X̄ = [0, 0, (at − t²)e^(−αt), (a − 2t)e^(−αt) − α(at − t²)e^(−αt)]ᵀ (Sect. 4).
        let tg = BackAndForthTarget::paper();
        for &t in &[0.0_f64, 0.5, 1.8, 7.0, 20.0] {
            let e = (-0.5 * t).exp();
            let expected = [
                0.0,
                0.0,
                (20.0 * t - t * t) * e,
                (20.0 - 2.0 * t) * e - 0.5 * (20.0 * t - t * t) * e,
            ];
            let got = tg.state_at(t);
            for i in 0..4 {
                assert!((got[i] - expected[i]).abs() < 1e-12, "t={t} i={i}");
            }
        }
    }

    #[test]
    fn sigma_is_minus_target_acceleration_in_the_last_component() {
        // Reading note: σ(t) = [0, 0, 0, −d²x̄/dt²]ᵀ for this target.
        let tg = BackAndForthTarget::paper();
        let a = LinearModel::from_params(&ModelParams::paper()).a;
        let sigma = tg.sigma(&a);
        for &t in &[0.0, 1.0, 4.0] {
            let h = 1e-4;
            let acc = (tg.position_m(t + h) - 2.0 * tg.position_m(t) + tg.position_m(t - h)) / (h * h);
            let s = sigma.eval(t);
            assert!(s[0].abs() < 1e-12 && s[1].abs() < 1e-12 && s[2].abs() < 1e-12);
            assert!((s[3] + acc).abs() < 1e-5, "t={t}: {} vs {}", s[3], -acc);
        }
    }

    #[test]
    fn peak_is_about_13_3_m_near_1_8_s() {
        // Reading note: the target peaks at about 13.3 m at t ≈ 1.8 s.
        let (t, x) = BackAndForthTarget::paper().peak();
        assert!((t - 1.8).abs() < 0.05, "{t}");
        assert!((x - 13.3).abs() < 0.05, "{x}");
    }
}
