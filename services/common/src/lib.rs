//! What every service process of a rig shares.
//!
//! The processes of one rig (plant or bridge, controller, monitor, launcher) find each other
//! through one iceoryx2 node each ([`transport`]: a per-rig prefix and root path, identical QoS,
//! heartbeats, dead-node cleanup) in a private place of the user's ([`shm`]); each role has one
//! owner ([`roles`]); a service that outlives its launcher stops ([`supervision`]); what peers
//! send is checked ([`health`]); loops report their timing ([`timing`]); logs go to stderr or
//! the run's `rig.log` ([`logs`]); a controller of the user's own joins through [`external`].

pub mod exit;
pub mod external;
pub mod health;
pub mod logs;
pub mod operate;
pub mod roles;
pub mod service;
pub mod shm;
pub mod supervision;
pub mod timing;
pub mod trace;
pub mod transport;
