//! The TWIP's equations of motion: the nonlinear eq. (2), or its linearization eq. (4).

use twip_shared_types::{ModelParams, StateVector};

/// Which equations the plant integrates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlantMode {
    /// Eq. (2): the full mass matrix with cos φ, gravity with sin φ, the centripetal φ̇² sin φ.
    Nonlinear,
    /// Eq. (4): eq. (2) linearized about φ = 0 (sin φ → φ, cos φ → 1, φ̇² sin φ → 0).
    Linear,
}

/// The TWIP model: parameters, the equations to use and derived constants.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dynamics {
    mode: PlantMode,
    /// M l² + I_B.
    m11: f64,
    /// M l (times cos φ in the mass matrix).
    m12: f64,
    /// M_w + M + I_w / r².
    m22: f64,
    /// m11 · m22, the upright determinant of the mass matrix.
    m11_m22: f64,
    /// M g l.
    gravity_torque_nm: f64,
    /// 1 / r.
    inv_radius: f64,
}

/// [`Dynamics`]'s derived constants (see its fields).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Constants {
    pub m11: f64,
    pub m12: f64,
    pub m22: f64,
    pub m11_m22: f64,
    pub gravity_torque_nm: f64,
    pub inv_radius: f64,
}

impl Dynamics {
    /// The model of `params` integrated in `mode`.
    pub fn new(params: &ModelParams, mode: PlantMode) -> Self {
        let (m11, m12, m22) = params.mass_matrix_upright();
        Self {
            mode,
            m11,
            m12,
            m22,
            m11_m22: m11 * m22,
            gravity_torque_nm: params.body_mass_kg * params.gravity_m_s2 * params.com_height_m,
            inv_radius: 1.0 / params.wheel_radius_m,
        }
    }

    /// The mode this model integrates.
    pub fn mode(&self) -> PlantMode {
        self.mode
    }

    /// The derived constants, for the specialized RK4 step.
    pub(crate) fn constants(&self) -> Constants {
        Constants {
            m11: self.m11,
            m12: self.m12,
            m22: self.m22,
            m11_m22: self.m11_m22,
            gravity_torque_nm: self.gravity_torque_nm,
            inv_radius: self.inv_radius,
        }
    }

    /// Ẋ for state X = [φ, φ̇, x, ẋ] under the motor torque T and an external pitch torque on
    /// the body (a push, positive towards +φ), both N·m.
    ///
    /// Eq. (2) as M(φ) [φ̈, ẍ]ᵀ = [M g l sin φ − T + T_ext, T / r + M l φ̇² sin φ]ᵀ with
    /// M(φ) = [[M l² + I_B, M l cos φ], [M l cos φ, M_w + M + I_w / r²]], solved exactly.
    pub fn derivative(&self, x: &StateVector, torque_nm: f64, body_torque_nm: f64) -> StateVector {
        self.derivative_with_trig(x, self.trig(x[0]), torque_nm, body_torque_nm)
    }

    /// (sin φ, cos φ) as this mode's equations use them: exact for eq. (2), (φ, 1) for eq. (4).
    pub fn trig(&self, phi: f64) -> (f64, f64) {
        match self.mode {
            PlantMode::Nonlinear => phi.sin_cos(),
            PlantMode::Linear => (phi, 1.0),
        }
    }

    /// [`Self::trig`] at `phi` from the known `(sin, cos)` of a nearby angle `anchor`, by angle
    /// addition with d = φ − anchor: sin φ = sin a cos d + cos a sin d (and cos likewise), where
    /// sin d = d − d³/6 + d⁵/120 and cos d = 1 − d²/2 + d⁴/24 are exact to double precision for
    /// |d| ≤ 1e-3 (the next terms are below 2e-21). An RK4 stage moves φ by h/2 · φ̇, about
    /// 1e-5 rad here, so this replaces a library sin_cos by a few multiplications; farther angles
    /// fall back to the library. Agrees with [`Self::trig`] to a few units in the last place.
    pub fn trig_near(&self, phi: f64, anchor: f64, anchor_trig: (f64, f64)) -> (f64, f64) {
        let d = phi - anchor;
        match self.mode {
            PlantMode::Nonlinear if d.abs() <= NEAR_ANGLE_RAD => {
                let d2 = d * d;
                let sin_d = d - d * d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0));
                let cos_d = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0));
                let (sin_a, cos_a) = anchor_trig;
                (sin_a * cos_d + cos_a * sin_d, cos_a * cos_d - sin_a * sin_d)
            }
            _ => self.trig(phi),
        }
    }

    /// [`Self::derivative`] with (sin φ, cos φ) given (from [`Self::trig`] or [`Self::trig_near`]).
    pub fn derivative_with_trig(
        &self,
        x: &StateVector,
        (sin_phi, cos_phi): (f64, f64),
        torque_nm: f64,
        body_torque_nm: f64,
    ) -> StateVector {
        let [_, phi_dot, _, x_dot] = *x;
        let centripetal = match self.mode {
            PlantMode::Nonlinear => self.m12 * phi_dot * phi_dot * sin_phi,
            PlantMode::Linear => 0.0,
        };
        let coupling = self.m12 * cos_phi;
        let rhs_phi = self.gravity_torque_nm * sin_phi - torque_nm + body_torque_nm;
        let rhs_x = torque_nm * self.inv_radius + centripetal;
        let det = self.m11_m22 - coupling * coupling;
        let phi_ddot = (self.m22 * rhs_phi - coupling * rhs_x) / det;
        let x_ddot = (self.m11 * rhs_x - coupling * rhs_phi) / det;
        [phi_dot, phi_ddot, x_dot, x_ddot]
    }
}

/// Largest angle step [`Dynamics::trig_near`] bridges by its series, rad.
pub(crate) const NEAR_ANGLE_RAD: f64 = 1e-3;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_mode_reproduces_the_printed_a_and_b() {
        // Sect. 4: A21 = 140/27, A41 = −80/27, B = [0, −23/108, 0, 11/27]ᵀ, from eq. (3) by hand.
        let d = Dynamics::new(&ModelParams::paper(), PlantMode::Linear);
        let free = d.derivative(&[1.0, 0.0, 0.0, 0.0], 0.0, 0.0);
        assert!((free[1] - 140.0 / 27.0).abs() < 1e-13);
        assert!((free[3] + 80.0 / 27.0).abs() < 1e-13);
        let forced = d.derivative(&[0.0; 4], 1.0, 0.0);
        assert!((forced[1] + 23.0 / 108.0).abs() < 1e-15);
        assert!((forced[3] - 11.0 / 27.0).abs() < 1e-15);
    }

    #[test]
    fn nonlinear_mode_satisfies_eq_2() {
        // Put the accelerations back into both rows of eq. (2) at a large angle.
        let p = ModelParams::paper();
        let d = Dynamics::new(&p, PlantMode::Nonlinear);
        let (phi, phi_dot, torque) = (0.7_f64, -1.3_f64, 4.5_f64);
        let dx = d.derivative(&[phi, phi_dot, 2.0, 0.3], torque, 0.0);
        let (m, l, r, g) = (p.body_mass_kg, p.com_height_m, p.wheel_radius_m, p.gravity_m_s2);
        let (ib, iw, mw) = (p.body_inertia_kg_m2, p.wheel_inertia_kg_m2, p.wheel_mass_kg);
        let row1 = (m * l * l + ib) * dx[1] + m * l * phi.cos() * dx[3] - m * g * l * phi.sin();
        let row2 = m * l * dx[1] * phi.cos() + (mw + m + iw / (r * r)) * dx[3] - m * l * phi_dot * phi_dot * phi.sin();
        assert!((row1 + torque).abs() < 1e-12, "{row1}");
        assert!((row2 - torque / r).abs() < 1e-12, "{row2}");
        assert_eq!(dx[0], phi_dot);
        assert_eq!(dx[2], 0.3);
    }

    #[test]
    fn trig_near_agrees_with_the_library_to_a_few_ulps() {
        let d = Dynamics::new(&ModelParams::paper(), PlantMode::Nonlinear);
        for k in -40..=40 {
            let anchor = f64::from(k) * 0.0393;
            let trig = anchor.sin_cos();
            for step in [0.0, 1e-9, -3.7e-6, 5e-5, -2.2e-4, 9.9e-4, 5e-3] {
                let phi = anchor + step;
                let (s, c) = d.trig_near(phi, anchor, trig);
                let (es, ec) = phi.sin_cos();
                assert!((s - es).abs() <= 4.0 * f64::EPSILON, "sin at {phi}: {s} vs {es}");
                assert!((c - ec).abs() <= 4.0 * f64::EPSILON, "cos at {phi}: {c} vs {ec}");
            }
        }
        // The linear model keeps sin φ → φ, cos φ → 1 wherever the anchor is.
        let linear = Dynamics::new(&ModelParams::paper(), PlantMode::Linear);
        assert_eq!(linear.trig_near(0.2, 0.1999, (0.0, 0.0)), (0.2, 1.0));
    }

    #[test]
    fn the_modes_agree_near_upright() {
        let p = ModelParams::paper();
        let (nl, li) = (
            Dynamics::new(&p, PlantMode::Nonlinear),
            Dynamics::new(&p, PlantMode::Linear),
        );
        let x = [1e-4, 1e-4, 0.0, 0.0];
        let (a, b) = (nl.derivative(&x, 0.3, 0.0), li.derivative(&x, 0.3, 0.0));
        for i in 0..4 {
            assert!((a[i] - b[i]).abs() < 1e-7);
        }
    }
}
