//! Matched disturbances as motor torque, to inject on real motors.
//!
//! On hardware the bridge cannot add the paper's state-rate disturbance ω(t) to Ẋ; it can add a
//! torque. The torque d whose effect B d is closest to ω (least squares) is
//! d = Bᵀω / BᵀB, with B = M⁻¹ [−1, 1/r]ᵀ the input column of eq. (4) (M the upright mass matrix
//! of eq. 2). It reproduces ω exactly when ω lies along B (a matched disturbance) and its matched
//! part otherwise.

use twip_plant::Disturbance;
use twip_shared_types::{ModelParams, StateVector};

/// The input column's non-zero entries (B₂, B₄) of eq. (4).
pub fn input_column(params: &ModelParams) -> (f64, f64) {
    let (m11, m12, m22) = params.mass_matrix_upright();
    let det = m11 * m22 - m12 * m12;
    let inv_r = 1.0 / params.wheel_radius_m;
    ((-m22 - m12 * inv_r) / det, (m12 + m11 * inv_r) / det)
}

/// The disturbance torque to add at `t_s` after the motion start in state `x`: the torque bias
/// plus ω(t) projected on B.
pub fn matched_torque_nm(params: &ModelParams, disturbance: &Disturbance, t_s: f64, x: &StateVector) -> f64 {
    let (b2, b4) = input_column(params);
    let w = disturbance.state_rate(t_s, x);
    disturbance.torque_bias_nm + (b2 * w[1] + b4 * w[3]) / (b2 * b2 + b4 * b4)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_papers_input_column() {
        // Sect. 4: B = [0, −23/108, 0, 11/27]ᵀ.
        let (b2, b4) = input_column(&ModelParams::paper());
        assert!((b2 + 23.0 / 108.0).abs() < 1e-15);
        assert!((b4 - 11.0 / 27.0).abs() < 1e-15);
    }

    #[test]
    fn the_papers_omega_projected_by_hand() {
        // f = [1, 0, 0], φ = 0.1, φ̇ = 0, at sin(2πΩt) = 1: ω₂ = φ² = 0.01, ω₄ = 2.3 φ² = 0.023.
        let p = ModelParams::paper();
        let d = Disturbance {
            f: [1.0, 0.0, 0.0],
            omega_hz: 1.0,
            torque_bias_nm: 0.5,
            push: None,
        };
        let x = [0.1, 0.0, 0.0, 0.0];
        let t = 0.25; // sin(2π · 0.25) = 1: c₁ = 1
        let (w2, w4) = (0.01, 0.023);
        let (b2, b4) = (-23.0 / 108.0, 11.0 / 27.0);
        let expected = 0.5 + (b2 * w2 + b4 * w4) / (b2 * b2 + b4 * b4);
        assert!((matched_torque_nm(&p, &d, t, &x) - expected).abs() < 1e-12);
        // With no disturbance it is just the bias.
        assert_eq!(matched_torque_nm(&p, &Disturbance::none(), t, &x), 0.0);
    }
}
