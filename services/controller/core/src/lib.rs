//! The controller of Zhou & Wang as a pure, I/O-free core.
//!
//! Robust motion control of a two-wheeled inverted pendulum with an input delay: an optimal
//! tracking controller (eqs. 14–16) plus an integral sliding mode switching law (eqs. 17–19),
//! both acting on the predictor state of Theorem 1.
//!
//! - [`linearization`]: A and B of eq. (4) from the physical parameters.
//! - [`riccati`]: a continuous-time algebraic Riccati solver (eq. 15 with t_f = ∞).
//! - [`design`]: everything computed once: B0, Q̃, P_z, b_z, the switching gain.
//! - [`predictor`]: the predictor buffer and the exact ZOH prediction of Theorem 1.
//! - [`delay_estimator`]: the measured input delay, a windowed median of the plant's reports.
//! - [`external`]: the checks on an external controller's commands before the plant sees them.
//! - [`printed`]: the numbers the paper prints, to check against.
//! - [`law`]: [`Controller::step`], the one step function the lockstep simulation and the
//!   real-time controller process share; [`ControlLaw`], the built-in laws (the paper's, the
//!   textbook LQR baseline, the cascaded PID).
//! - [`pid`]: the cascaded PID baseline (pitch inner loop, position outer loop).
//!
//! This crate never does I/O, never reads configuration files and never imports a transport.
//!
//! ```
//! use twip_controller::{Controller, Design, DesignParams, LawOptions, Measurement, SwitchingLaw};
//! let design = Design::new(DesignParams::paper()).expect("the paper's design exists");
//! let options = LawOptions {
//!     switching: true,
//!     switching_law: SwitchingLaw::Sign,
//!     torque_slew_limit_nm_per_s: 0.0,
//!     predictor: true,
//!     torque_limit_nm: 100.0,
//!     period_ns: 1_000_000,
//!     max_measurement_age_ns: 0,
//! };
//! let mut controller = Controller::new(design, options, 0);
//! let out = controller.step(&Measurement { sampled_ns: 0, state: [0.0; 4] }, 0);
//! assert!(out.torque_nm.is_finite());
//! ```

pub mod delay_estimator;
pub mod design;
pub mod exp_poly;
pub mod external;
pub mod law;
pub mod linearization;
pub mod pid;
pub mod predictor;
pub mod printed;
pub mod riccati;
pub mod target;

pub use delay_estimator::DelayEstimator;
pub use design::{Design, DesignError, DesignParams};
pub use law::{
    ControlLaw, ControlOutput, Controller, LawOptions, MeasuredDelayOptions, Measurement, StepStatus, SwitchingLaw,
};
pub use linearization::LinearModel;
pub use pid::PidGains;
pub use target::BackAndForthTarget;
