//! The schema of `launch.toml`: serde structs of what a user writes, with the paper's values as
//! defaults. Unknown keys and wrong types fail here; ranges are `validate`'s.

mod controller;
mod emulator;
mod hardware;
mod plant;

pub use controller::{
    ControllerSection, DelaySourceName, ExternalSection, LawName, PidSection, RtSection, SwitchingLawName, TriggerName,
    WakeName,
};
pub use emulator::{EmulatorSection, FaultName, MitFirmwareName, ReplyStyleName};
pub use hardware::{
    AxisName, CanSection, DialectName, HardwareProfile, HardwareSection, ImuSection, MitRangesSection, PlantBackend,
    ProtocolName,
};
pub use plant::{DelaySection, DisturbanceSection, JitterName, ParamsOverride, PlantModeName, PlantSection};

use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use twip_controller::BackAndForthTarget;
use twip_shared_types::ModelParams;

/// The whole launch file. Every section and key is optional; defaults are the paper's scenario.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LaunchFile {
    /// `[rig]`: the run itself.
    pub rig: RigSection,
    /// `[model]`: the Table 1 parameters the controller designs on.
    pub model: ModelParams,
    /// `[target]`: the tracking target.
    pub target: TargetSection,
    /// `[controller]`: the control law and its tuning.
    pub controller: ControllerSection,
    /// `[plant]`: the simulated TWIP.
    pub plant: PlantSection,
    /// `[[faults]]`: the fault schedule (none by default).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<FaultEntry>,
    /// `[emulator]`: the emulated microcontroller of the hardware bridge.
    pub emulator: EmulatorSection,
    /// `[monitor]`: the monitor's live outputs.
    pub monitor: MonitorSection,
}

/// `[monitor]`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MonitorSection {
    /// `host:port` the monitor serves the Foxglove WebSocket protocol on (e.g.
    /// `"127.0.0.1:8765"`); empty: off.
    pub foxglove: String,
    /// Web origins allowed to open the live stream besides `https://app.foxglove.dev` and pages
    /// on this machine (e.g. `["https://lichtblick.example:8443"]`); native apps send none.
    pub foxglove_origins: Vec<String>,
    /// Who may change live parameters of the running rig: `"loopback"` (this user's processes on
    /// this machine: `twip-rig param`, the terminal view) or `"off"`. An e-stop is never refused.
    pub control: ControlPolicyName,
    /// Who may change live parameters from Foxglove (the Foxglove server's Parameters
    /// capability): `"off"` (the default), `"loopback"` (clients on this machine) or `"token"`
    /// (clients that give the token of `TWIP_CONTROL_TOKEN` in the URL, `?token=…`). The token
    /// itself is never in a file. A stop or an e-stop from Foxglove is never refused.
    pub foxglove_control: FoxgloveControlName,
}

/// `monitor.foxglove_control`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FoxgloveControlName {
    /// No parameter changes from Foxglove (reads, stops and e-stops still work).
    #[default]
    Off,
    /// Changes from clients whose address is a loopback address.
    Loopback,
    /// Changes from clients that present the control token at the handshake.
    Token,
}

/// `monitor.control`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControlPolicyName {
    /// This user's processes on this machine (the rig's shared memory is private to the user).
    #[default]
    Loopback,
    /// No parameter changes (reads and stops still work).
    Off,
}

/// One `[[faults]]` entry as written; validated into a [`crate::faults::Fault`].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultEntry {
    /// One of [`crate::faults::FaultKind::NAMES`].
    pub kind: String,
    /// Start, s since the motion started.
    pub at_s: f64,
    /// Duration, s (0 for `kill`).
    #[serde(default)]
    pub for_s: f64,
    /// `latency_spike`: the extra delay, s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub extra_s: Option<f64>,
    /// `sensor_bias`: the offset on [φ, φ̇, x, ẋ].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bias: Option<[f64; 4]>,
    /// `sensor_noise`: the standard deviations on [φ, φ̇, x, ẋ].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub std: Option<[f64; 4]>,
    /// `sensor_noise`: the generator's seed (default 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// `kill`: "plant", "controller" or "monitor".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub service: Option<String>,
    /// `kill`: "KILL" (default), "TERM", "INT" or "STOP".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub signal: Option<String>,
}

/// `[rig]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RigSection {
    /// Name of the rig: prefixes its shared-memory services.
    pub name: String,
    /// Length of the run, s; 0: until stopped (Ctrl-C), real-time rig only.
    pub duration_s: f64,
    /// Folder the run writes its CSV, plots and summary to.
    pub out_dir: PathBuf,
    /// Real-time rig: the plant starts the motion only once the monitor is connected too.
    pub wait_for_monitor: bool,
    /// Real-time rig: how long the processes wait for each other before giving up, s.
    pub connect_timeout_s: f64,
    /// Real-time rig: a larger fraction of controller cycles missing their deadline fails the run.
    pub max_deadline_miss_fraction: f64,
    /// Real-time rig: the first this many seconds of every cycle's stages, of every process,
    /// go into the run folder's `trace.json` (Perfetto); 0: no trace.
    pub trace_s: f64,
}

impl Default for RigSection {
    fn default() -> Self {
        Self {
            name: "twip".into(),
            duration_s: 25.0,
            out_dir: PathBuf::from("runs/latest"),
            wait_for_monitor: true,
            connect_timeout_s: 10.0,
            max_deadline_miss_fraction: 0.01,
            trace_s: 0.0,
        }
    }
}

/// Kinds of tracking target.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TargetKind {
    /// x̄(t) = (a t − t²) e^(−αt), φ̄ = 0 (Sect. 4).
    #[default]
    BackAndForth,
}

/// `[target]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TargetSection {
    /// The target's shape.
    pub kind: TargetKind,
    /// a, m/s.
    pub a: f64,
    /// α, 1/s.
    pub alpha: f64,
}

impl Default for TargetSection {
    fn default() -> Self {
        let t = BackAndForthTarget::paper();
        Self {
            kind: TargetKind::BackAndForth,
            a: t.a,
            alpha: t.alpha,
        }
    }
}
