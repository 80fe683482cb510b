//! The lockstep simulation and what is built on it.
//!
//! [`sim`] steps the controller and plant cores in turn on one simulated clock: the same step
//! functions as the real-time processes, but nothing waits, so a run is fast and repeats bit for
//! bit. [`sweep`] runs many of them over a grid of keys or bisects a margin; [`summary`] computes
//! a run's summary online (the rig's monitor uses it on live samples too); [`report`] writes the
//! files a lockstep run leaves; [`replay`] feeds a recorded run through the controller again and
//! re-simulates it with changes.

pub mod live;
pub mod replay;
pub mod report;
pub mod sim;
pub mod summary;
pub mod sweep;
