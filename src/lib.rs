//! twip-rig: a hardware-in-the-loop rig for the robust delayed TWIP controller of Zhou & Wang.
//!
//! This crate is the command line: `src/main.rs` parses it (`src/cli.rs`) and dispatches to the
//! crates that do the work (ARCHITECTURE.md has the map). What lives here is what only the
//! command line uses: [`paper`] (the paper's Sect. 4 reproduced: `twip-rig paper`),
//! [`compare`] (`twip-rig compare`: the laws side by side over the input delay),
//! [`external_sim`] (an external controller in lockstep: `sim`, `compare`), [`operate`] (`twip-rig param`,
//! `twip-rig stop`: a running rig operated by its name), [`identify`] (`twip-rig identify`: the
//! plant and its delay fitted from a recorded run), [`replay`]
//! (`twip-rig replay`: a recorded run through the controller again, or re-simulated) and [`doctor`]
//! (`twip-rig doctor`: the machine's readiness and the rig's leftovers).
//!
//! ```
//! use twip_config::Scenario;
//! use twip_lockstep::sim;
//! let scenario = Scenario::paper()
//!     .with_overrides(&["rig.duration_s=0.5".to_string()])
//!     .expect("a valid override");
//! let run = sim::run(&scenario).expect("the paper's design exists");
//! assert!(!run.summary.fell);
//! assert_eq!(run.summary.steps, 500);
//! ```

pub mod compare;
pub mod doctor;
pub mod external_sim;
pub mod identify;
pub mod operate;
pub mod paper;
pub mod replay;
