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
pub mod rk4;

pub use delay_line::{DelayLine, DelayVariation, Jitter, SplitMix64};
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
    /// Injected input delay τ (the mean, when `delay` varies it), ns.
    pub input_delay_ns: TimeNs,
    /// Per-command jitter and slow drift of τ; the default keeps τ constant.
    pub delay: DelayVariation,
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
            delay: DelayVariation {
                jitter: Jitter::None,
                jitter_ns: 0.0,
                seed: 0,
                drift_s_per_s: 0.0,
            },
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
    /// The stamp of the command acting at the end of the step (None before the first).
    pub acting_issued_ns: Option<TimeNs>,
    /// Since when that command acts: its stamp + τ, or later if it arrived late.
    pub acting_since_ns: Option<TimeNs>,
}

/// The plant: state, clock, delay line and disturbances.
#[derive(Clone, Debug)]
pub struct Plant {
    config: PlantConfig,
    dynamics: Dynamics,
    delay_line: DelayLine,
    state: StateVector,
    time_ns: TimeNs,
    /// The end of the grid step the clock is in: `start_ns` plus a whole number of steps.
    grid_end_ns: TimeNs,
    start_ns: TimeNs,
    fall: Option<Fall>,
    /// sin and cos of 2πΩ·h/2 and 2πΩ·h: the RK4 stages' disturbance phase steps.
    half_step_rotation: (f64, f64),
    full_step_rotation: (f64, f64),
    /// sin and cos of j · 2πΩh for j < [`PHASE_BLOCK`]: a whole step's phase from its block's.
    block_rotations: [(f64, f64); PHASE_BLOCK],
    /// Where the next whole step's phase comes from.
    phase_anchor: Option<PhaseAnchor>,
    /// An angle and its library (sin, cos): a step starting within the reach of
    /// [`Dynamics::trig_near`] of it
    /// takes its own by angle addition instead of a library call.
    trig_anchor: (f64, (f64, f64)),
    /// ω(t)'s factors for [`rk4::step_nonlinear`].
    wave_factors: rk4::WaveFactors,
    /// The angle the last nonlinear step ended at and its (sin, cos), from that step: the
    /// next step's start when the state still has that angle.
    start_trig: Option<rk4::AngleTrig>,
}

/// The disturbance phase of a block of whole steps.
#[derive(Clone, Copy, Debug)]
struct PhaseAnchor {
    /// The start (ns since the motion start) of the step expected next.
    next_ns: TimeNs,
    /// Its place in the block.
    index: usize,
    /// sin and cos of the block's first phase.
    trig: (f64, f64),
}

/// Whole steps whose disturbance phase comes from one library sin_cos: each step's phase is its
/// block's first one rotated by j steps (one rounding, no accumulation), so ω(t) costs one
/// sin_cos per 16 steps instead of one per step.
const PHASE_BLOCK: usize = 16;

impl Plant {
    /// A plant at `config.initial_state` whose clock and motion start at `start_ns`.
    pub fn new(config: PlantConfig, start_ns: TimeNs) -> Self {
        let headroom_ns = config.delay.jitter_headroom_ns().min(1e10) as TimeNs;
        let pending = ((config.input_delay_ns + headroom_ns) / config.step_ns.max(1)) as usize + 16;
        let phase_step = std::f64::consts::TAU * config.disturbance.omega_hz * ns_to_seconds(config.step_ns);
        Self {
            half_step_rotation: (0.5 * phase_step).sin_cos(),
            full_step_rotation: phase_step.sin_cos(),
            block_rotations: std::array::from_fn(|j| (j as f64 * phase_step).sin_cos()),
            phase_anchor: None,
            trig_anchor: {
                let phi = config.initial_state[0];
                (phi, Dynamics::new(&config.params, config.mode).trig(phi))
            },
            dynamics: Dynamics::new(&config.params, config.mode),
            wave_factors: rk4::WaveFactors::of(&config.disturbance),
            start_trig: None,
            delay_line: DelayLine::varying(config.input_delay_ns, config.delay, start_ns, pending),
            state: config.initial_state,
            time_ns: start_ns,
            grid_end_ns: start_ns + config.step_ns.max(1),
            start_ns,
            fall: None,
            config,
        }
    }

    /// A plant whose motion started at `motion_start_ns` (ω(t)'s phase, a push's window and the
    /// step grid count from it), resumed at `at_ns` in `state` with an empty delay line: the
    /// restart of a recorded run at one of its samples (system identification's shooting
    /// segments). Commands acting from `at_ns` on are queued as usual, older ones included.
    pub fn resume(config: PlantConfig, motion_start_ns: TimeNs, at_ns: TimeNs, state: StateVector) -> Self {
        let mut plant = Self::new(
            PlantConfig {
                initial_state: state,
                ..config
            },
            motion_start_ns,
        );
        let step_ns = config.step_ns.max(1);
        let at_ns = at_ns.max(motion_start_ns);
        plant.time_ns = at_ns;
        plant.grid_end_ns = motion_start_ns + ((at_ns - motion_start_ns) / step_ns + 1) * step_ns;
        plant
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

    /// Queues a motor command issued at `issued_ns`; it acts from `issued_ns + τ`, τ drawn per
    /// command when `config.delay` varies it (in issue order, never before its stamp).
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

    /// The oldest not yet drained (issued at, acting since) of the commands that started
    /// acting: each command once, for recording achieved delays (see [`DelayLine::pop_started`]).
    pub fn pop_started(&mut self) -> Option<(TimeNs, TimeNs)> {
        self.delay_line.pop_started()
    }

    /// The motor torque acting from the plant clock on, after the limit (without the bias),
    /// under the commands queued so far: what a state sample taken now reports as applied.
    pub fn motor_torque_nm(&self) -> f64 {
        let limit = self.config.torque_limit_nm;
        self.delay_line.torque_at(self.time_ns).clamp(-limit, limit)
    }

    /// The injected input delay τ (its mean τ0 when it varies), ns.
    pub fn input_delay_ns(&self) -> TimeNs {
        self.delay_line.delay_ns()
    }

    /// Advances the plant by one step of `step_ns` (RK4), the torque held between changes.
    ///
    /// A command whose acting instant falls inside the step splits it: the model integrates up
    /// to that instant with the old torque and on with the new one, so a command stamped off the
    /// step grid (the real-time rig) acts exactly τ after its stamp. After a fall the plant no
    /// longer moves.
    pub fn advance(&mut self) -> StepReport {
        self.advance_with(self.next_grid_ns(), Self::integrate)
    }

    /// [`Self::advance`], but the step ends at `limit_ns` when that comes before the step's end
    /// on the grid: the real-time plant samples its state at the instant it wakes, off the grid,
    /// and the next step resumes the grid. On the grid, `advance_until(time_ns() + step_ns)` is
    /// [`Self::advance`] bit for bit.
    pub fn advance_until(&mut self, limit_ns: TimeNs) -> StepReport {
        let t1 = self.next_grid_ns().min(limit_ns.max(self.time_ns));
        self.advance_with(t1, Self::integrate)
    }

    /// `steps` of [`Self::advance`], bit for bit, calling `each` after every step with the state,
    /// the clock and the motor torque that acted over the step ([`StepReport::motor_torque_nm`]).
    ///
    /// The lockstep loop's form of [`Self::advance`]: a run of whole grid steps in which no
    /// command starts acting looks the torque, its limit and the bias up once, not per step.
    pub fn advance_steps(&mut self, steps: u64, mut each: impl FnMut(&StateVector, TimeNs, f64)) {
        let step_ns = self.config.step_ns.max(1);
        let mut left = steps;
        while left > 0 {
            let t0 = self.time_ns;
            let on_grid = self.fall.is_none() && self.grid_end_ns - t0 == step_ns;
            // The torque from t0 on (starting the commands due at t0, as advance does first).
            let delayed = self.delay_line.acting_at(t0);
            let quiet_until = self.delay_line.next_acting_ns().unwrap_or(TimeNs::MAX);
            if !on_grid || quiet_until < self.grid_end_ns {
                let report = self.advance();
                each(&self.state, self.time_ns, report.motor_torque_nm);
                left -= 1;
                continue;
            }
            // Steps [t0 + k·step, t0 + (k + 1)·step] for k < run all end by `quiet_until`.
            let run = left.min((quiet_until - t0) / step_ns);
            let limit = self.config.torque_limit_nm;
            let motor = delayed.clamp(-limit, limit);
            let total = motor + self.config.disturbance.torque_bias_nm;
            for _ in 0..run {
                let t = self.time_ns;
                self.integrate(t, step_ns, total);
                left -= 1;
                let t1 = t + step_ns;
                self.time_ns = t1;
                self.grid_end_ns = t1 + step_ns;
                let phi = self.state[0];
                if phi.is_nan() || phi.abs() > self.config.fall_angle_rad {
                    self.fall = Some(Fall {
                        at_ns: t1,
                        phi_rad: phi,
                    });
                    each(&self.state, t1, motor);
                    break;
                }
                each(&self.state, t1, motor);
            }
        }
    }

    /// [`Self::advance`] by the plain RK4 step ([`rk4::plain_step`]: library sin and cos at every
    /// stage): the straightforward computation the fast step is tested and benchmarked against.
    pub fn advance_plain(&mut self) -> StepReport {
        self.advance_with(self.next_grid_ns(), Self::integrate_plain)
    }

    /// The end of the grid step (`step_ns` from the start) that contains the plant clock.
    fn next_grid_ns(&self) -> TimeNs {
        self.grid_end_ns
    }

    fn advance_with(&mut self, t1: TimeNs, integrate: impl Fn(&mut Self, TimeNs, TimeNs, f64)) -> StepReport {
        let t0 = self.time_ns;
        let limit = self.config.torque_limit_nm;
        let bias = self.config.disturbance.torque_bias_nm;
        let mut delayed = self.delay_line.acting_at(t0);
        let motor = delayed.clamp(-limit, limit);
        let mut report = StepReport {
            motor_torque_nm: motor,
            clamped: motor != delayed,
            total_torque_nm: motor + bias,
            acting_issued_ns: self.delay_line.acting_issued_ns(),
            acting_since_ns: self.delay_line.acting_since_ns(),
        };
        if self.fall.is_none() {
            let mut t = t0;
            loop {
                let until = self.delay_line.next_acting_ns().filter(|&a| a < t1).unwrap_or(t1);
                integrate(self, t, until - t, delayed.clamp(-limit, limit) + bias);
                t = until;
                if t >= t1 {
                    break;
                }
                delayed = self.delay_line.acting_at(t);
                report.acting_issued_ns = self.delay_line.acting_issued_ns();
                report.acting_since_ns = self.delay_line.acting_since_ns();
            }
            let phi = self.state[0];
            if phi.is_nan() || phi.abs() > self.config.fall_angle_rad {
                self.fall = Some(Fall {
                    at_ns: t1,
                    phi_rad: phi,
                });
            }
        }
        self.time_ns = t1;
        if t1 == self.grid_end_ns {
            self.grid_end_ns += self.config.step_ns.max(1);
        }
        report
    }

    /// sin and cos of 2πΩt for a whole step starting `since_start` ns after the start: its
    /// block's first phase (one library sin_cos per block) rotated by the step's place in it.
    /// Consecutive steps advance a counter, so the usual path does no division.
    fn whole_step_phase(&mut self, since_start: TimeNs) -> (f64, f64) {
        let step_ns = self.config.step_ns;
        let anchor = match self.phase_anchor {
            Some(a) if a.next_ns == since_start && a.index < PHASE_BLOCK => a,
            _ => {
                let index = ((since_start / step_ns) % PHASE_BLOCK as TimeNs) as usize;
                let block_start = since_start - index as TimeNs * step_ns;
                let omega = self.config.disturbance.omega_hz;
                PhaseAnchor {
                    next_ns: since_start,
                    index,
                    trig: (std::f64::consts::TAU * omega * ns_to_seconds(block_start)).sin_cos(),
                }
            }
        };
        self.phase_anchor = Some(PhaseAnchor {
            next_ns: since_start + step_ns,
            index: anchor.index + 1,
            ..anchor
        });
        let ((sa, ca), (sj, cj)) = (anchor.trig, self.block_rotations[anchor.index]);
        (sa * cj + ca * sj, ca * cj - sa * sj)
    }

    /// One RK4 step of `length_ns` from `t_ns` under the total torque `torque_nm`.
    fn integrate(&mut self, t_ns: TimeNs, length_ns: TimeNs, torque_nm: f64) {
        if length_ns == 0 {
            return;
        }
        let disturbance = self.config.disturbance;
        let since_start = t_ns.saturating_sub(self.start_ns);
        let body = disturbance.body_torque_nm(since_start);
        let h = ns_to_seconds(length_ns);
        let t = ns_to_seconds(since_start);
        // sin(2πΩt) at the stage times t, t + h/2, t + h; for a whole step on the grid by angle
        // addition from its block's phase, for a split step directly.
        let step_ns = self.config.step_ns;
        let (wave, wave_half, wave_full) = if disturbance.omega_is_zero() {
            (0.0, 0.0, 0.0)
        } else if length_ns == step_ns {
            let (s, c) = self.whole_step_phase(since_start);
            let ((sh, ch), (sf, cf)) = (self.half_step_rotation, self.full_step_rotation);
            (s, s * ch + c * sh, s * cf + c * sf)
        } else {
            (
                disturbance.wave(t),
                disturbance.wave(t + 0.5 * h),
                disturbance.wave(t + h),
            )
        };
        let x = self.state;
        if self.dynamics.mode() == PlantMode::Nonlinear {
            let trig = match self.start_trig {
                Some((phi, trig)) if phi.to_bits() == x[0].to_bits() => trig,
                _ => self.anchored_trig(x[0]),
            };
            let phi_linear = x[0] + h * x[1];
            let linear = (phi_linear, self.anchored_trig(phi_linear));
            let inputs = rk4::WaveStepInputs {
                torque_nm,
                body_torque_nm: body,
                waves: [wave, wave_half, wave_full],
            };
            let (state, next) = rk4::step_nonlinear(&self.dynamics, &self.wave_factors, &x, h, trig, linear, &inputs);
            self.state = state;
            self.start_trig = next;
            return;
        }
        let inputs = rk4::StepInputs {
            torque_nm,
            body_torque_nm: body,
            start: disturbance.coefficients(wave),
            middle: disturbance.coefficients(wave_half),
            end: disturbance.coefficients(wave_full),
        };
        let trig = self.anchored_trig(x[0]);
        self.state = rk4::step(&self.dynamics, &x, h, trig, &inputs);
    }

    /// (sin φ, cos φ) for a step's start: by angle addition from the anchor when near it,
    /// else from the library (which becomes the anchor).
    fn anchored_trig(&mut self, phi: f64) -> (f64, f64) {
        let (anchor, anchor_trig) = self.trig_anchor;
        if (phi - anchor).abs() <= dynamics::NEAR_ANGLE_RAD {
            self.dynamics.trig_near(phi, anchor, anchor_trig)
        } else {
            let trig = self.dynamics.trig(phi);
            self.trig_anchor = (phi, trig);
            trig
        }
    }

    /// One plain RK4 step of `length_ns` from `t_ns` ([`rk4::plain_step`]).
    fn integrate_plain(&mut self, t_ns: TimeNs, length_ns: TimeNs, torque_nm: f64) {
        if length_ns == 0 {
            return;
        }
        let since_start = t_ns.saturating_sub(self.start_ns);
        let disturbance = self.config.disturbance;
        self.state = rk4::plain_step(
            &self.dynamics,
            &disturbance,
            &self.state,
            ns_to_seconds(since_start),
            ns_to_seconds(length_ns),
            torque_nm,
            disturbance.body_torque_nm(since_start),
        );
    }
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
    fn a_resumed_plant_continues_the_run() {
        // A run from 0 with commands every ms; the same run resumed at 50 ms (on the grid) and
        // at 50.03 ms (off it) from the state there, the commands replayed, ends in the same state.
        let config = PlantConfig {
            initial_state: [0.02, 0.0, 0.0, 0.0],
            ..PlantConfig::paper()
        };
        let torque = |k: u64| 3.0 * (k as f64 * 0.37).sin();
        let run_to = |plant: &mut Plant, t_ns: TimeNs, first_command: u64| {
            let mut k = first_command;
            while plant.time_ns() < t_ns {
                while k * 1_000_000 <= plant.time_ns() {
                    plant.command(k * 1_000_000, torque(k));
                    k += 1;
                }
                plant.advance_until(t_ns.min(k * 1_000_000));
            }
        };
        let mut whole = Plant::new(config, 7_000);
        for at_ns in [50_007_000, 50_037_000] {
            let mut first = Plant::new(config, 7_000);
            run_to(&mut first, at_ns, 0);
            let mut resumed = Plant::resume(config, 7_000, at_ns, first.state());
            // The commands still acting or pending at the resume instant (τ = 10 ms).
            for k in 39..=50 {
                resumed.command(k * 1_000_000, torque(k));
            }
            run_to(&mut resumed, 120_007_000, 51);
            run_to(&mut whole, 120_007_000, 0);
            for i in 0..4 {
                let (a, b) = (resumed.state()[i], whole.state()[i]);
                assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()), "{at_ns}: {i}: {a} vs {b}");
            }
            assert_ne!(whole.state(), config.initial_state);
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
    fn a_command_off_the_step_grid_splits_the_step() {
        // Linear mode from rest, torque u from t_a = 10.03 ms (mid-step): afterwards the state is
        // the linear response over exactly 10.07 ms − 10.03 ms = 40 µs, to RK4 accuracy.
        let mut plant = Plant::new(
            PlantConfig {
                mode: PlantMode::Linear,
                ..quiet()
            },
            0,
        );
        assert!(plant.command(30_000, 2.0));
        let mut report = None;
        while plant.time_ns() < 10_100_000 {
            report = Some(plant.advance());
        }
        let report = report.unwrap();
        assert_eq!(report.acting_issued_ns, Some(30_000));
        assert_eq!(report.acting_since_ns, Some(10_030_000));
        // φ̇ = B2 u t for small t (the A φ term is second order): B2 = −23/108.
        let t = 70e-6;
        let expected = -23.0 / 108.0 * 2.0 * t;
        assert!(
            (plant.state()[1] - expected).abs() < 1e-7 * expected.abs(),
            "{}",
            plant.state()[1]
        );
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

    /// A plant under a 1 kHz feedback u = −k φ̇ (commands on the step grid every 10 steps) and
    /// `delay`: its final state and each command's achieved delay (acting − issued) in order.
    fn jittered_run(delay: DelayVariation) -> (StateVector, Vec<(TimeNs, TimeNs)>) {
        let mut plant = Plant::new(
            PlantConfig {
                delay,
                initial_state: [0.001, 0.0, 0.0, 0.0],
                fall_angle_rad: 10.0,
                ..quiet()
            },
            0,
        );
        let mut achieved = Vec::new();
        // 2000 commands over 2 s, then 20 ms more so the last ones act too.
        for k in 0..20_200 {
            if k % 10 == 0 && k < 20_000 {
                assert!(plant.command(plant.time_ns(), -0.5 * plant.state()[1]));
            }
            let r = plant.advance();
            achieved.extend(std::iter::from_fn(|| plant.pop_started()));
            // The step's report names the newest of them.
            if let Some(&(issued, since)) = achieved.last() {
                assert_eq!((r.acting_issued_ns, r.acting_since_ns), (Some(issued), Some(since)));
            }
        }
        (plant.state(), achieved)
    }

    #[test]
    fn a_jittered_run_repeats_bit_for_bit_and_reports_the_injected_delays() {
        let delay = DelayVariation {
            jitter: Jitter::Normal,
            jitter_ns: 100_000.0,
            seed: 11,
            drift_s_per_s: 0.0,
        };
        let (a, achieved) = jittered_run(delay);
        let (b, again) = jittered_run(delay);
        assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits));
        assert_eq!(achieved, again);
        // Every command acts (2000 of them), in order, none before its stamp; the mean of the
        // 2000 achieved delays is within 4 σ/√2000 ≈ 9 µs of τ0 and they do vary.
        assert_eq!(achieved.len(), 2_000);
        assert!(achieved.windows(2).all(|w| w[1].0 > w[0].0 && w[1].1 > w[0].1));
        assert!(achieved.iter().all(|&(i, a)| a >= i));
        let delays: Vec<f64> = achieved.iter().map(|&(i, a)| (a - i) as f64).collect();
        let mean = delays.iter().sum::<f64>() / delays.len() as f64;
        assert!((mean - 1e7).abs() < 4.0 * 1e5 / 2_000f64.sqrt(), "mean {mean}");
        assert!(delays.iter().any(|&d| d != 1e7));
        // Another seed moves the plant differently; the constant default does not jitter.
        let (c, _) = jittered_run(DelayVariation { seed: 12, ..delay });
        assert_ne!(a.map(f64::to_bits), c.map(f64::to_bits));
        let (_, constant) = jittered_run(DelayVariation::default());
        assert!(constant.iter().all(|&(i, a)| a - i == 10_000_000));
    }

    #[test]
    fn advance_steps_is_advance_bit_for_bit() {
        // Commands on and off the step grid (steps split, several start in one period), a push,
        // then a constant torque until the pendulum falls: the batched steps report what advance does.
        let config = PlantConfig {
            initial_state: [0.05, -0.2, 0.0, 0.1],
            disturbance: Disturbance {
                torque_bias_nm: 0.2,
                push: Some(Push {
                    torque_nm: 3.0,
                    start_ns: 40_000_000,
                    duration_ns: 10_000_000,
                }),
                ..Disturbance::paper()
            },
            ..PlantConfig::paper()
        };
        let (mut single, mut batched) = (Plant::new(config, 5), Plant::new(config, 5));
        let mut seen = Vec::new();
        for period in 0..1_000u64 {
            if period <= 100 {
                // Every other stamp on the grid (the command starts at a step's start).
                let stamp = single.time_ns() + (period % 2) * ((period * 37_123) % 150_000);
                let u = if period < 100 {
                    -40.0 * single.state()[0] - 5.0 * single.state()[1]
                } else {
                    20.0
                };
                assert_eq!(single.command(stamp, u), batched.command(stamp, u));
            }
            let mut expected = Vec::new();
            for _ in 0..10 {
                let r = single.advance();
                expected.push((
                    single.state().map(f64::to_bits),
                    single.time_ns(),
                    r.motor_torque_nm.to_bits(),
                ));
            }
            seen.clear();
            batched.advance_steps(10, |x, t, motor| seen.push((x.map(f64::to_bits), t, motor.to_bits())));
            assert_eq!(seen, expected, "period {period}");
            assert_eq!(single.fall(), batched.fall());
            while let Some(started) = single.pop_started() {
                assert_eq!(batched.pop_started(), Some(started));
            }
            assert_eq!(batched.pop_started(), None);
        }
        assert!(single.fall().is_some(), "the constant torque tips it over");
    }

    #[test]
    fn a_step_ending_off_the_grid_is_a_split_and_the_grid_resumes() {
        // The paper's plant from a tilt under a torque acting from 0: stepping 35 µs + 65 µs
        // (a sample instant mid-step) lands where a whole step does, to RK4's local error, and
        // the following steps stay on the 100 µs grid.
        let config = PlantConfig {
            initial_state: [0.05, -0.2, 0.0, 0.1],
            input_delay_ns: 0,
            ..PlantConfig::paper()
        };
        let (mut whole, mut split) = (Plant::new(config, 7), Plant::new(config, 7));
        for plant in [&mut whole, &mut split] {
            assert!(plant.command(7, 1.5));
        }
        // On the grid, advance_until(next grid instant or later) is advance, bit for bit.
        whole.advance();
        split.advance_until(7 + 250_000);
        assert_eq!(whole.state().map(f64::to_bits), split.state().map(f64::to_bits));
        assert_eq!(split.time_ns(), 100_007);
        // A limit before the grid instant ends the step there; one at or before the clock
        // does not move it.
        split.advance_until(135_007);
        assert_eq!(split.time_ns(), 135_007);
        split.advance_until(100_000);
        assert_eq!(split.time_ns(), 135_007);
        split.advance();
        assert_eq!(split.time_ns(), 200_007);
        whole.advance();
        for _ in 0..10 {
            whole.advance();
            split.advance();
        }
        assert_eq!(split.time_ns(), whole.time_ns());
        // The split changes one step's truncation error only: RK4's local error over 100 µs of
        // ω(t) at 200 Hz (Ωh ≈ 0.13 rad) is of order 1e-13 of the state, far below 1e-11.
        for i in 0..4 {
            let (a, b) = (whole.state()[i], split.state()[i]);
            assert!((a - b).abs() <= 1e-11 * a.abs().max(1e-3), "component {i}: {a} vs {b}");
            assert_ne!(a, 0.0);
        }
    }
}
