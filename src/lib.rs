//! twip-rig: a hardware-in-the-loop rig for the robust delayed TWIP controller of Zhou & Wang.
//!
//! This crate is the glue behind the `twip-rig` binary: it reads `launch.toml`
//! ([`config`]), runs the controller and plant cores in lockstep ([`sim`]), reproduces the
//! paper's Sect. 4 ([`paper`]), times the cores ([`bench`]), sweeps keys over grids ([`sweep`]) and writes the files a run leaves
//! behind ([`report`]). The control law, plant model and predictor live in the
//! `twip-controller` and `twip-plant` crates, which do no I/O.
//!
//! ```
//! use twip_rig::{config::Scenario, sim};
//! let scenario = Scenario::paper()
//!     .with_overrides(&["rig.duration_s=0.5".to_string()])
//!     .expect("a valid override");
//! let run = sim::run(&scenario).expect("the paper's design exists");
//! assert!(!run.summary.fell);
//! assert_eq!(run.summary.steps, 500);
//! ```

pub mod bench;
pub mod config;
pub mod doctor;
pub mod faults;
pub mod hw;
pub mod logs;
pub mod paper;
pub mod report;
pub mod rig;
pub mod sim;
pub mod sweep;
