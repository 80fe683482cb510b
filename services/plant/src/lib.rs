//! The TWIP plant as a pure, I/O-free core.
//!
//! [`Plant::advance`] integrates the nonlinear eq. (2) (or the linear eq. 4) by one fixed RK4
//! step with the torque held over the step; commands pass through a [`DelayLine`] that injects
//! the input delay τ; a [`Disturbance`] adds the paper's ω(t), a torque bias or a push. The
//! lockstep simulation and the real-time plant process both drive this same struct.
//!
//! ```
//! use twip_plant::{Plant, PlantConfig};
//! let mut plant = Plant::new(PlantConfig::paper(), 0);
//! plant.command(0, 1.0);
//! for _ in 0..100 {
//!     plant.advance();
//! }
//! assert_eq!(plant.time_ns(), 10_000_000);
//! // The command acted from τ = 10 ms on, so nothing moved yet.
//! assert_eq!(plant.state(), [0.0; 4]);
//! ```

pub mod delay_line;
pub mod disturbance;
pub mod dynamics;

pub use delay_line::DelayLine;
pub use disturbance::{Disturbance, Push};
pub use dynamics::{Dynamics, PlantMode};

use twip_shared_types::{ModelParams, StateVector, TimeNs, ns_to_seconds};

/// Everything that defines a plant run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantConfig {
    /// The plant's own physical parameters (may differ from the controller's model).
    pub params: ModelParams,
    /// Nonlinear eq. (2) or linear eq. (4).
    pub mode: PlantMode,
    /// RK4 step, ns.
    pub step_ns: TimeNs,
    /// Injected input delay τ, ns.
    pub input_delay_ns: TimeNs,
    /// Symmetric limit on the motor command, N·m.
    pub torque_limit_nm: f64,
    /// |φ| beyond this ends the run as fallen, rad.
    pub fall_angle_rad: f64,
    /// Injected disturbances.
    pub disturbance: Disturbance,
    /// X(0).
    pub initial_state: StateVector,
}

impl PlantConfig {
    /// The paper's Sect. 4 plant: nonlinear, τ = 10 ms, ω(t) with f_i = 1 at 200 Hz, at rest.
    pub fn paper() -> Self {
        Self {
            params: ModelParams::paper(),
            mode: PlantMode::Nonlinear,
            step_ns: 100_000,
            input_delay_ns: 10_000_000,
            torque_limit_nm: 100.0,
            fall_angle_rad: 0.5,
            disturbance: Disturbance::paper(),
            initial_state: [0.0; 4],
        }
    }
}

/// When and how the pendulum fell.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fall {
    /// Time of the fall, ns.
    pub at_ns: TimeNs,
    /// The tilt angle that crossed the limit, rad.
    pub phi_rad: f64,
}

/// What one integrator step applied.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepReport {
    /// The motor torque acting over the step after the limit (without the bias), N·m.
    pub motor_torque_nm: f64,
    /// True when the limit clamped the delayed command.
    pub clamped: bool,
    /// The total torque between body and wheels, bias included, N·m.
    pub total_torque_nm: f64,
}

/// The plant: state, clock, delay line and disturbances.
#[derive(Clone, Debug)]
pub struct Plant {
    config: PlantConfig,
    dynamics: Dynamics,
    delay_line: DelayLine,
    state: StateVector,
    time_ns: TimeNs,
    start_ns: TimeNs,
    fall: Option<Fall>,
    /// sin and cos of 2πΩ·h/2 and 2πΩ·h: the RK4 stages' disturbance phase steps.
    half_step_rotation: (f64, f64),
    full_step_rotation: (f64, f64),
}

impl Plant {
    /// A plant at `config.initial_state` whose clock and motion start at `start_ns`.
    pub fn new(config: PlantConfig, start_ns: TimeNs) -> Self {
        let pending = (config.input_delay_ns / config.step_ns.max(1)) as usize + 16;
        let phase_step = std::f64::consts::TAU * config.disturbance.omega_hz * ns_to_seconds(config.step_ns);
        Self {
            half_step_rotation: (0.5 * phase_step).sin_cos(),
            full_step_rotation: phase_step.sin_cos(),
            dynamics: Dynamics::new(&config.params, config.mode),
            delay_line: DelayLine::new(config.input_delay_ns, pending),
            state: config.initial_state,
            time_ns: start_ns,
            start_ns,
            fall: None,
            config,
        }
    }

    /// The configuration this plant runs.
    pub fn config(&self) -> &PlantConfig {
        &self.config
    }

    /// The state X = [φ, φ̇, x, ẋ] now.
    pub fn state(&self) -> StateVector {
        self.state
    }

    /// The plant clock, ns.
    pub fn time_ns(&self) -> TimeNs {
        self.time_ns
    }

    /// The fall, once the pendulum has fallen.
    pub fn fall(&self) -> Option<Fall> {
        self.fall
    }

    /// Queues a motor command issued at `issued_ns`; it acts from `issued_ns + τ`.
    /// Returns false for a command older than the last one queued (dropped).
    pub fn command(&mut self, issued_ns: TimeNs, torque_nm: f64) -> bool {
        if !torque_nm.is_finite() {
            return false;
        }
        self.delay_line.push(issued_ns, torque_nm)
    }

    /// Drops all queued commands: zero motor torque from now on (a safe state).
    pub fn zero_torque(&mut self) {
        self.delay_line.clear();
    }

    /// Advances the plant by one RK4 step of `step_ns`, torque held over the step.
    ///
    /// After a fall the plant no longer moves.
    pub fn advance(&mut self) -> StepReport {
        let t0 = self.time_ns;
        let since_start = t0.saturating_sub(self.start_ns);
        let limit = self.config.torque_limit_nm;
        let delayed = self.delay_line.acting_at(t0);
        let motor = delayed.clamp(-limit, limit);
        let disturbance = &self.config.disturbance;
        let total = motor + disturbance.torque_bias_nm;
        let report = StepReport {
            motor_torque_nm: motor,
            clamped: motor != delayed,
            total_torque_nm: total,
        };
        self.time_ns = t0 + self.config.step_ns;
        if self.fall.is_some() {
            return report;
        }
        let body = disturbance.body_torque_nm(since_start);
        let h = ns_to_seconds(self.config.step_ns);
        // sin(2πΩt) at the stage times t, t + h/2, t + h by angle addition: one sin_cos a step.
        let (wave, wave_half, wave_full) = if disturbance.omega_is_zero() {
            (0.0, 0.0, 0.0)
        } else {
            let (s, c) = (std::f64::consts::TAU * disturbance.omega_hz * ns_to_seconds(since_start)).sin_cos();
            let ((sh, ch), (sf, cf)) = (self.half_step_rotation, self.full_step_rotation);
            (s, s * ch + c * sh, s * cf + c * sf)
        };
        let f = |x: &StateVector, wave: f64| {
            let dx = self.dynamics.derivative(x, total, body);
            let w = disturbance.state_rate_with_wave(wave, x);
            [dx[0] + w[0], dx[1] + w[1], dx[2] + w[2], dx[3] + w[3]]
        };
        let x = self.state;
        let k1 = f(&x, wave);
        let k2 = f(&axpy(&x, 0.5 * h, &k1), wave_half);
        let k3 = f(&axpy(&x, 0.5 * h, &k2), wave_half);
        let k4 = f(&axpy(&x, h, &k3), wave_full);
        self.state = std::array::from_fn(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]));
        let phi = self.state[0];
        if phi.is_nan() || phi.abs() > self.config.fall_angle_rad {
            self.fall = Some(Fall {
                at_ns: self.time_ns,
                phi_rad: phi,
            });
        }
        report
    }
}

fn axpy(x: &StateVector, h: f64, k: &StateVector) -> StateVector {
    std::array::from_fn(|i| x[i] + h * k[i])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quiet() -> PlantConfig {
        PlantConfig {
            disturbance: Disturbance::none(),
            ..PlantConfig::paper()
        }
    }

    #[test]
    fn rk4_matches_the_linear_solution() {
        // Linear mode, no torque: φ(t) = φ0 cosh(√a t), the closed form of φ̈ = (140/27) φ.
        let mut plant = Plant::new(
            PlantConfig {
                mode: PlantMode::Linear,
                initial_state: [0.01, 0.0, 0.0, 0.0],
                ..quiet()
            },
            0,
        );
        for _ in 0..5_000 {
            plant.advance();
        }
        let w = (140.0_f64 / 27.0).sqrt();
        let expected = 0.01 * (w * 0.5).cosh();
        assert!((plant.state()[0] - expected).abs() < 1e-12, "{}", plant.state()[0]);
        // x follows from ẍ = −(80/27) φ: x = −(80/27)/(140/27) · 0.01 (cosh − 1).
        let expected_x = -(80.0 / 140.0) * 0.01 * ((w * 0.5).cosh() - 1.0);
        assert!((plant.state()[2] - expected_x).abs() < 1e-12);
    }

    #[test]
    fn unforced_upright_pendulum_falls_and_is_reported() {
        let mut plant = Plant::new(
            PlantConfig {
                initial_state: [0.01, 0.0, 0.0, 0.0],
                ..quiet()
            },
            0,
        );
        for _ in 0..100_000 {
            plant.advance();
            if plant.fall().is_some() {
                break;
            }
        }
        let fall = plant.fall();
        assert!(
            fall.is_some_and(|f| f.phi_rad > 0.5 && f.at_ns < 3_000_000_000),
            "{fall:?}"
        );
    }

    #[test]
    fn commands_act_after_the_injected_delay_and_are_clamped() {
        let mut plant = Plant::new(
            PlantConfig {
                torque_limit_nm: 2.0,
                ..quiet()
            },
            0,
        );
        assert!(plant.command(0, 5.0));
        let mut first_acting = None;
        for k in 0..200 {
            let r = plant.advance();
            if r.motor_torque_nm != 0.0 && first_acting.is_none() {
                first_acting = Some(k);
                assert!(r.clamped);
                assert_eq!(r.motor_torque_nm, 2.0);
            }
        }
        assert_eq!(first_acting, Some(100)); // 10 ms / 0.1 ms
        assert!(!plant.command(0, f64::NAN));
    }

    #[test]
    fn energy_is_conserved_without_torque_in_the_nonlinear_model() {
        // Eq. (2) with T = 0 conserves T_w + T_B + P (Sect. 2); RK4 at 0.1 ms keeps it to ~1e-9.
        let p = ModelParams::paper();
        let energy = |x: &StateVector| {
            let (phi, pd, xd) = (x[0], x[1], x[3]);
            let (m, l, r) = (p.body_mass_kg, p.com_height_m, p.wheel_radius_m);
            let tw = 0.5 * p.wheel_inertia_kg_m2 * (xd / r).powi(2) + 0.5 * p.wheel_mass_kg * xd * xd;
            let tb = 0.5 * m * ((xd + l * pd * phi.cos()).powi(2) + (l * pd * phi.sin()).powi(2))
                + 0.5 * p.body_inertia_kg_m2 * pd * pd;
            tw + tb + m * p.gravity_m_s2 * l * phi.cos()
        };
        let mut plant = Plant::new(
            PlantConfig {
                initial_state: [0.02, 0.0, 0.0, 0.1],
                fall_angle_rad: 10.0,
                ..quiet()
            },
            0,
        );
        let e0 = energy(&plant.state());
        for _ in 0..30_000 {
            plant.advance();
        }
        assert!(plant.state()[0] > 1.0, "it should swing far: {}", plant.state()[0]);
        assert!(
            (energy(&plant.state()) - e0).abs() < 1e-7 * e0,
            "{} vs {e0}",
            energy(&plant.state())
        );
    }
}
