//! Types every twip-rig process agrees on: the TWIP's physical parameters (the paper's Table 1),
//! the layout of its state vector, the clock the rig stamps samples with, and the iceoryx2
//! payloads and service names ([`payload`]), and the checks on what arrives from another process
//! ([`check`]).
//!
//! This crate has no logic beyond plain accessors and those checks, so the controller, the plant and the monitor
//! can all depend on it without depending on each other.
//!
//! ```
//! use twip_shared_types::{ModelParams, STATE_DIM, state};
//! let p = ModelParams::paper();
//! assert_eq!(p.body_mass_kg, 8.0);
//! assert_eq!(STATE_DIM, 4);
//! assert_eq!(state::PHI, 0);
//! ```

use serde::{Deserialize, Serialize};

pub mod check;
pub mod external;
pub mod operate;
pub mod payload;

/// Number of state variables: X = [φ, φ̇, x, ẋ] (Sect. 2, after eq. 3).
pub const STATE_DIM: usize = 4;

/// Indices into the state vector X = [φ, φ̇, x, ẋ]ᵀ.
pub mod state {
    /// Tilt angle of the pendulum φ, rad.
    pub const PHI: usize = 0;
    /// Tilt rate φ̇, rad/s.
    pub const PHI_DOT: usize = 1;
    /// Displacement x, m.
    pub const X: usize = 2;
    /// Velocity ẋ, m/s.
    pub const X_DOT: usize = 3;
    /// Names with units, in state order, for tables and plots.
    pub const NAMES: [&str; 4] = ["phi_rad", "phi_dot_rad_s", "x_m", "x_dot_m_s"];
}

/// A state vector X = [φ, φ̇, x, ẋ]ᵀ in SI units.
pub type StateVector = [f64; STATE_DIM];

/// Nanoseconds on CLOCK_MONOTONIC (real-time rig) or on the simulated clock (lockstep).
///
/// Integer time keeps every interval exact, so a lockstep run is bit-for-bit repeatable and the
/// real-time processes and the simulation compute the same prediction horizons.
pub type TimeNs = u64;

/// Nanoseconds per second.
pub const NS_PER_S: u64 = 1_000_000_000;

/// Converts seconds to whole nanoseconds, rounding to the nearest.
pub fn seconds_to_ns(seconds: f64) -> TimeNs {
    (seconds * NS_PER_S as f64).round().max(0.0) as TimeNs
}

/// Converts nanoseconds to seconds.
pub fn ns_to_seconds(ns: TimeNs) -> f64 {
    ns as f64 / NS_PER_S as f64
}

/// Physical parameters of the TWIP (the paper's Table 1), SI units.
///
/// Missing fields deserialize to the paper's values (Sect. 4).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelParams {
    /// M: mass of the intermediate body (rod and chassis), kg.
    pub body_mass_kg: f64,
    /// M_w: mass of the wheels and motors together, kg.
    pub wheel_mass_kg: f64,
    /// l: distance from the wheel axis O to the body's centre of gravity, m.
    pub com_height_m: f64,
    /// r: wheel radius, m.
    pub wheel_radius_m: f64,
    /// g: gravitational acceleration, m/s².
    pub gravity_m_s2: f64,
    /// I_B: moment of inertia of the body about the wheel axis, kg m².
    pub body_inertia_kg_m2: f64,
    /// I_w: moment of inertia of the wheels about their axis, kg m².
    pub wheel_inertia_kg_m2: f64,
}

impl ModelParams {
    /// The parameters of the paper's Sect. 4.
    pub fn paper() -> Self {
        Self {
            body_mass_kg: 8.0,
            wheel_mass_kg: 4.0,
            com_height_m: 1.0,
            wheel_radius_m: 0.25,
            gravity_m_s2: 10.0,
            body_inertia_kg_m2: 12.0,
            wheel_inertia_kg_m2: 0.125,
        }
    }

    /// The parameters by name, in declaration order, for validation and reports.
    pub fn named(&self) -> [(&'static str, f64); 7] {
        [
            ("body_mass_kg", self.body_mass_kg),
            ("wheel_mass_kg", self.wheel_mass_kg),
            ("com_height_m", self.com_height_m),
            ("wheel_radius_m", self.wheel_radius_m),
            ("gravity_m_s2", self.gravity_m_s2),
            ("body_inertia_kg_m2", self.body_inertia_kg_m2),
            ("wheel_inertia_kg_m2", self.wheel_inertia_kg_m2),
        ]
    }

    /// The constant entries of the mass matrix of eq. (2) at φ = 0:
    /// `[[M l² + I_B, M l], [M l, M_w + M + I_w / r²]]`, returned as (m11, m12, m22).
    ///
    /// The off-diagonal entry carries cos φ in the full model.
    pub fn mass_matrix_upright(&self) -> (f64, f64, f64) {
        let m = self.body_mass_kg;
        let l = self.com_height_m;
        let r = self.wheel_radius_m;
        (
            m * l * l + self.body_inertia_kg_m2,
            m * l,
            self.wheel_mass_kg + m + self.wheel_inertia_kg_m2 / (r * r),
        )
    }
}

impl Default for ModelParams {
    fn default() -> Self {
        Self::paper()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nanosecond_conversions_round_trip() {
        assert_eq!(seconds_to_ns(0.01), 10_000_000);
        assert_eq!(seconds_to_ns(0.0001), 100_000);
        assert_eq!(ns_to_seconds(1_500_000_000), 1.5);
    }

    #[test]
    fn upright_mass_matrix_of_the_paper() {
        // [[8·1 + 12, 8], [8, 4 + 8 + 0.125/0.0625]] = [[20, 8], [8, 14]]
        assert_eq!(ModelParams::paper().mass_matrix_upright(), (20.0, 8.0, 14.0));
    }
}
