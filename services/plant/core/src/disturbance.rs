//! Disturbances the plant injects, composable: the paper's ω(t), a motor torque bias, a push.

use twip_shared_types::{StateVector, TimeNs};

/// An external pitch torque on the body during a time window.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Push {
    /// Torque on the body about the wheel axis, N·m (positive towards +φ).
    pub torque_nm: f64,
    /// Start, ns after the motion start.
    pub start_ns: TimeNs,
    /// Duration, ns.
    pub duration_ns: TimeNs,
}

/// The disturbances acting on the plant; all parts add up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Disturbance {
    /// f₁, f₂, f₃: amplitudes of c_i = f_i sin(2πΩt) in the paper's ω(t) (Sect. 4).
    pub f: [f64; 3],
    /// Ω, Hz.
    pub omega_hz: f64,
    /// A constant offset added to the motor torque, N·m (a matched disturbance).
    pub torque_bias_nm: f64,
    /// An optional push on the body (an unmatched disturbance).
    pub push: Option<Push>,
}

impl Disturbance {
    /// No disturbance at all.
    pub fn none() -> Self {
        Self {
            f: [0.0; 3],
            omega_hz: 0.0,
            torque_bias_nm: 0.0,
            push: None,
        }
    }

    /// The paper's ω(t) with f_i = 1 and Ω = 200 Hz (Sect. 4; see the reading notes).
    pub fn paper() -> Self {
        Self {
            f: [1.0; 3],
            omega_hz: 200.0,
            ..Self::none()
        }
    }

    /// True when ω(t) is identically zero.
    pub fn omega_is_zero(&self) -> bool {
        self.f == [0.0; 3]
    }

    /// sin(2πΩt), the common factor of c₁, c₂, c₃.
    pub fn wave(&self, t_s: f64) -> f64 {
        (std::f64::consts::TAU * self.omega_hz * t_s).sin()
    }

    /// ω(t) = [0, ω₂, 0, ω₄]ᵀ of Sect. 4, added to Ẋ:
    /// ω₂ = c₁φ² + c₂φ̇² + c₃φφ̇, ω₄ = 2.3c₁φ² + 1.3c₂φ̇² + 1.7c₃φφ̇, c_i = f_i sin(2πΩt).
    pub fn state_rate(&self, t_s: f64, x: &StateVector) -> StateVector {
        self.state_rate_with_wave(self.wave(t_s), x)
    }

    /// [`Self::state_rate`] with sin(2πΩt) given, for integrators that evaluate it cheaply.
    pub fn state_rate_with_wave(&self, wave: f64, x: &StateVector) -> StateVector {
        if self.omega_is_zero() {
            return [0.0; 4];
        }
        self.state_rate_with_coefficients(&self.coefficients(wave), x)
    }

    /// The coefficients of ω₂ and ω₄ at one instant: [c₁, c₂, c₃, 2.3c₁, 1.3c₂, 1.7c₃] for
    /// sin(2πΩt) = `wave`; RK4 stages at one instant share them.
    pub fn coefficients(&self, wave: f64) -> [f64; 6] {
        let [c1, c2, c3] = self.f.map(|f| f * wave);
        [c1, c2, c3, 2.3 * c1, 1.3 * c2, 1.7 * c3]
    }

    /// ω(t) from [`Self::coefficients`] (all zero when ω is off).
    pub fn state_rate_with_coefficients(&self, c: &[f64; 6], x: &StateVector) -> StateVector {
        let [phi, phi_dot, _, _] = *x;
        let (p2, d2, pd) = (phi * phi, phi_dot * phi_dot, phi * phi_dot);
        [
            0.0,
            c[0] * p2 + c[1] * d2 + c[2] * pd,
            0.0,
            c[3] * p2 + c[4] * d2 + c[5] * pd,
        ]
    }

    /// The push torque on the body at `since_start_ns`, N·m.
    pub fn body_torque_nm(&self, since_start_ns: TimeNs) -> f64 {
        match self.push {
            Some(p) if since_start_ns >= p.start_ns && since_start_ns - p.start_ns < p.duration_ns => p.torque_nm,
            _ => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn omega_follows_the_printed_formula() {
        let d = Disturbance::paper();
        let t = 0.00125; // sin(2π · 200 · 0.00125) = sin(π/2) = 1
        let w = d.state_rate(t, &[0.1, 0.2, 5.0, 1.0]);
        let (p2, d2, pd) = (0.01, 0.04, 0.02);
        assert!((w[1] - (p2 + d2 + pd)).abs() < 1e-15);
        assert!((w[3] - (2.3 * p2 + 1.3 * d2 + 1.7 * pd)).abs() < 1e-15);
        assert_eq!((w[0], w[2]), (0.0, 0.0));
    }

    #[test]
    fn push_acts_only_in_its_window() {
        let d = Disturbance {
            push: Some(Push {
                torque_nm: 50.0,
                start_ns: 1_000,
                duration_ns: 500,
            }),
            ..Disturbance::none()
        };
        assert_eq!(d.body_torque_nm(999), 0.0);
        assert_eq!(d.body_torque_nm(1_000), 50.0);
        assert_eq!(d.body_torque_nm(1_499), 50.0);
        assert_eq!(d.body_torque_nm(1_500), 0.0);
    }
}
