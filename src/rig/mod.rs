//! The real-time rig: the plant, controller and monitor processes and the launcher.
//!
//! Each process is a thin shell around a pure core: it sets up scheduling and its iceoryx2 ports
//! ([`transport`]), runs a fixed-period loop on absolute deadlines, checks what its peers send
//! ([`health`]) and reports timing statistics. The control law and the plant model are the same
//! step functions the lockstep simulation runs.

pub mod bridge;
pub mod controller;
pub mod health;
pub mod launch;
pub mod monitor;
pub mod plant;
pub mod preflight;
pub mod redesign;
pub mod roles;
pub mod shm;
pub mod supervision;
pub mod timing;
pub mod transport;
#[cfg(feature = "remote")]
pub mod tunnel;
pub mod verdict;
