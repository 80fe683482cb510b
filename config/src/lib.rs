//! `launch.toml`: the schema, `--set` overrides, and validation into the cores' parameter types.
//!
//! Reading happens in three steps: the file is parsed into a TOML table, each
//! `--set dotted.key=value` replaces one entry, and the table is deserialized into
//! [`LaunchFile`] (unknown keys and wrong types fail naming the key) and then validated into a
//! [`Scenario`] (out-of-range values fail naming the key and the allowed range). Every key has
//! a default, the paper's Sect. 4 scenario, so a file needs only what it changes.
//!
//! Where things are: `schema` (what a user writes), `overrides` (`--set`), `load` (the three
//! steps), `validate` (one module per section, the rules between keys in `validate/cross_keys`),
//! `checker` (the errors every validator raises), `scenario` and `hardware` (the validated
//! types), `faults` (the fault schedule the services run), `provenance` (the effective configuration
//! and the build a run records, to be read back by replay).

mod checker;
mod error;
pub mod faults;
pub mod hardware;
pub mod live;
mod load;
mod overrides;
pub mod provenance;
mod scenario;
mod schema;
mod validate;

pub use error::ConfigError;
pub use overrides::fragment_overrides;
pub use scenario::{ExternalConfig, MonitorConfig, RealTime, Scenario};
pub use schema::{
    ControlPolicyName, ControllerSection, DelaySection, DelaySourceName, DisturbanceSection, ExternalSection,
    FaultEntry, FoxgloveControlName, JitterName, LaunchFile, LawName, MonitorSection, ParamsOverride, PidSection,
    PlantModeName, PlantSection, RigSection, RtSection, SwitchingLawName, TargetKind, TargetSection, TriggerName,
    WakeName,
};
/// The longest `rig.name`: see [`twip_common::shm::RIG_NAME_MAX_LEN`].
pub use twip_common::shm::RIG_NAME_MAX_LEN;
pub use validate::{MAX_DURATION_S, WATCHDOG_MIN_PERIODS};

#[cfg(test)]
mod tests;
