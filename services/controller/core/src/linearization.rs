//! Linearization of the TWIP about the upright equilibrium: A and B of eq. (4), from eq. (3).

use nalgebra::{Matrix4, Vector4};
use twip_shared_types::ModelParams;

/// The linear model Ẋ = A X + B u(t − τ) of eq. (4).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinearModel {
    /// State matrix A of eq. (4).
    pub a: Matrix4<f64>,
    /// Input vector B of eq. (4) (torque T in N·m).
    pub b: Vector4<f64>,
}

impl LinearModel {
    /// A and B from the physical parameters, by the closed forms of eq. (3).
    ///
    /// Δ = −M l² I_w − M l² M_w r² − I_B M r² − I_B I_w − M_w r² I_B is minus r² times the
    /// determinant of the upright mass matrix, so it is negative for any physical parameters.
    pub fn from_params(p: &ModelParams) -> Self {
        let (m, mw, l, r, g) = (
            p.body_mass_kg,
            p.wheel_mass_kg,
            p.com_height_m,
            p.wheel_radius_m,
            p.gravity_m_s2,
        );
        let (ib, iw) = (p.body_inertia_kg_m2, p.wheel_inertia_kg_m2);
        let delta = -m * l * l * iw - m * l * l * mw * r * r - ib * m * r * r - ib * iw - mw * r * r * ib;
        let wheel_term = m * r * r + iw + mw * r * r;
        let a21 = -m * l * g * wheel_term / delta;
        let a41 = m * m * l * l * r * r * g / delta;
        let b2 = (wheel_term + m * l * r) / delta;
        let b4 = -(m * l * r * r + m * r * l * l + ib * r) / delta;
        #[rustfmt::skip]
        let a = Matrix4::new(
            0.0, 1.0, 0.0, 0.0,
            a21, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
            a41, 0.0, 0.0, 0.0,
        );
        Self {
            a,
            b: Vector4::new(0.0, b2, 0.0, b4),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_parameters_give_the_printed_a_and_b() {
        // Sect. 4: A row 2 = 140/27, row 4 = −80/27; B = [0, −23/108, 0, 11/27]ᵀ.
        let lin = LinearModel::from_params(&ModelParams::paper());
        let close = |x: f64, y: f64| (x - y).abs() <= 1e-14 * y.abs().max(1.0);
        assert!(close(lin.a[(1, 0)], 140.0 / 27.0));
        assert!(close(lin.a[(3, 0)], -80.0 / 27.0));
        assert_eq!(lin.a[(0, 1)], 1.0);
        assert_eq!(lin.a[(2, 3)], 1.0);
        let nonzero_a = lin.a.iter().filter(|v| **v != 0.0).count();
        assert_eq!(nonzero_a, 4);
        assert!(close(lin.b[1], -23.0 / 108.0));
        assert!(close(lin.b[3], 11.0 / 27.0));
        assert_eq!(lin.b[0], 0.0);
        assert_eq!(lin.b[2], 0.0);
    }

    #[test]
    fn heavier_body_is_more_unstable() {
        let base = LinearModel::from_params(&ModelParams::paper());
        let heavy = LinearModel::from_params(&ModelParams {
            body_mass_kg: 16.0,
            ..ModelParams::paper()
        });
        assert!(heavy.a[(1, 0)] > base.a[(1, 0)]);
    }
}
