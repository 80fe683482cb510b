//! `launch.toml`: the schema, `--set` overrides, and validation into the cores' parameter types.
//!
//! Reading happens in three steps: the file is parsed into a TOML table, each
//! `--set dotted.key=value` replaces one entry, and the table is deserialized into
//! [`LaunchFile`] (unknown keys and wrong types fail naming the key) and then validated into a
//! [`Scenario`] (out-of-range values fail naming the key and the allowed range). Every key has
//! a default, the paper's Sect. 4 scenario, so a file needs only what it changes.

pub mod faults;
pub mod hardware;

use crate::faults::{Fault, FaultKind, FaultSchedule};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use twip_controller::{
    BackAndForthTarget, Controller, Design, DesignParams, LawOptions, MeasuredDelayOptions, SwitchingLaw,
};
use twip_plant::{DelayVariation, Disturbance, Jitter, PlantConfig, PlantMode, Push};
use twip_runtime::rt_setup::RtRequest;
use twip_shared_types::payload::Role;
use twip_shared_types::{ModelParams, TimeNs, seconds_to_ns};

/// Why a configuration could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read configuration {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML.
    #[error("{path} is not valid TOML: {message}")]
    Syntax {
        /// The file.
        path: PathBuf,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A `--set` argument is malformed.
    #[error("--set {argument}: {reason}")]
    Override {
        /// The argument as given.
        argument: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A key is unknown or has the wrong type.
    #[error("{}: key `{key}`: {message}", origin(path, set.as_deref()))]
    Key {
        /// The file.
        path: PathBuf,
        /// The `--set` argument that gave the key, if one did (it is blamed instead of the file).
        set: Option<String>,
        /// The dotted key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// A value is outside its allowed range.
    #[error("{}: key `{key}` = {value} is out of range: {allowed}", origin(path, set.as_deref()))]
    Range {
        /// The file.
        path: PathBuf,
        /// The `--set` argument that gave the value, if one did (it is blamed instead of the file).
        set: Option<String>,
        /// The dotted key.
        key: String,
        /// The value as given.
        value: String,
        /// The allowed range, and the fix.
        allowed: String,
    },
    /// Two values are each in range but cannot run together (a watchdog that would fire in normal
    /// operation, a wait longer than the period it sits in).
    #[error(
        "{}: keys `{}` = {} and `{}` = {} are inconsistent: {reason}",
        origin(path, set.as_deref()), keys[0], values[0], keys[1], values[1]
    )]
    Inconsistent {
        /// The file.
        path: PathBuf,
        /// The `--set` arguments that gave either value, if any (they are blamed instead of the file).
        set: Option<String>,
        /// The two dotted keys.
        keys: Box<[String; 2]>,
        /// Their values as given.
        values: Box<[String; 2]>,
        /// Why they do not fit, and the fix.
        reason: String,
    },
}

/// Who is blamed for a value: the `--set` argument(s) that gave it, else the file.
fn origin(path: &Path, set: Option<&str>) -> String {
    match set {
        Some(arguments) => arguments.to_owned(),
        None => path.display().to_string(),
    }
}

/// iceoryx2 0.10's longest path, bytes (`iceoryx2-pal-configuration` `PATH_LENGTH`, also the
/// capacity of its `FileName`); a longer one makes `NamedConceptConfiguration::path_for` panic.
const ICEORYX2_PATH_MAX: usize = 255;
/// iceoryx2 0.10's longest node name (`iceoryx2::constants::MAX_NODE_NAME_LENGTH`); a longer one
/// is `NodeName::new`'s `ExceedsMaximumLength`.
const ICEORYX2_NODE_NAME_MAX: usize = 128;
/// The longest file name iceoryx2 appends to a rig's prefix: a zero-copy connection,
/// `<service hash: 40 hex>_<sender port id>_<receiver port id>.connection`, the port ids u128s in
/// decimal (up to 39 digits each; a process's first ids have ~30, later ones more).
const ICEORYX2_LONGEST_NAME_AFTER_PREFIX: usize = 40 + 1 + 39 + 1 + 39 + ".connection".len();
/// What the rig's naming (`rig::shm`) puts around the name in iceoryx2's longest path,
/// `<base>/i.<token>/twip_u<uid>_<name>.<token>_<file>`: `/i.` + 8 + `/` (12) and the prefix's
/// `twip_u` + `_` + `.` + 8 + `_` (17) besides the uid's digits.
const RIG_PATH_OVERHEAD: usize = 12 + 17;
/// The most digits a uid has.
const UID_DIGITS_MAX: usize = 10;
/// The longest private base directory the rig picks by itself: `$XDG_RUNTIME_DIR/twip-rig` at
/// `/run/user/<uid>` with a 10-digit uid (`/tmp/twip-rig-<uid>` is shorter). A longer fallback
/// base (`$HOME/.cache/twip-rig`) is checked when the rig starts.
const BASE_DIR_MAX: usize = "/run/user/4294967295/twip-rig".len();

/// The longest `rig.name`. iceoryx2 checks `root path + prefix + file name + suffix` against
/// [`ICEORYX2_PATH_MAX`]; the name occurs once, in the prefix, so
/// `BASE_DIR_MAX + RIG_PATH_OVERHEAD + UID_DIGITS_MAX + len + ICEORYX2_LONGEST_NAME_AFTER_PREFIX`
/// must fit: 255 − 29 − 29 − 10 − 131 = 56. The node name `twip-<name>-controller` (at most 128)
/// allows 112, so the path is the binding limit. Measured with the earlier naming (the name in
/// the root path too): 58 characters ran and 59 panicked in `path_for`.
pub const RIG_NAME_MAX_LEN: usize = {
    let by_path =
        ICEORYX2_PATH_MAX - BASE_DIR_MAX - RIG_PATH_OVERHEAD - UID_DIGITS_MAX - ICEORYX2_LONGEST_NAME_AFTER_PREFIX;
    let by_node_name = ICEORYX2_NODE_NAME_MAX - "twip-".len() - "-controller".len();
    if by_path < by_node_name { by_path } else { by_node_name }
};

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
    pub emulator: crate::hardware::EmulatorSection,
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
}

/// The monitor's validated options.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct MonitorConfig {
    /// Where the live Foxglove server listens (None: off).
    pub foxglove: Option<std::net::SocketAddr>,
    /// The extra web origins allowed (lower case, as a browser writes them).
    pub foxglove_origins: Vec<String>,
}

/// `text` as a browser writes an origin (`scheme://host[:port]`, http or https, lower case),
/// or None.
fn web_origin(text: &str) -> Option<String> {
    let origin = text.trim().to_ascii_lowercase();
    let rest = origin
        .strip_prefix("https://")
        .or_else(|| origin.strip_prefix("http://"))?;
    let (host, port) = match rest.rsplit_once(':') {
        Some((host, port)) if !port.contains(']') => (host, Some(port)),
        _ => (rest, None),
    };
    let host_ok = !host.is_empty()
        && host
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'-' | b'[' | b']' | b':'));
    let port_ok = port.is_none_or(|p| !p.is_empty() && p.len() <= 5 && p.bytes().all(|b| b.is_ascii_digit()));
    (host_ok && port_ok).then_some(origin)
}

/// One `[[faults]]` entry as written; validated into a [`Fault`].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultEntry {
    /// One of [`FaultKind::NAMES`].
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
        }
    }
}

/// `[controller.rt]`, `[plant.rt]`: scheduling of a real-time process.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtSection {
    /// SCHED_FIFO priority 1–99; 0 keeps the default scheduler.
    pub fifo_priority: u8,
    /// CPU to pin the process to; −1 lets the kernel choose.
    pub cpu: i64,
    /// Lock the process's current memory (mlockall MCL_CURRENT).
    pub lock_memory: bool,
    /// Hold /dev/cpu_dma_latency at this many µs while the process runs (as cyclictest does);
    /// −1 leaves CPU power management alone.
    pub cpu_dma_latency_us: i64,
}

impl Default for RtSection {
    fn default() -> Self {
        Self {
            fifo_priority: 0,
            cpu: -1,
            lock_memory: false,
            cpu_dma_latency_us: -1,
        }
    }
}

impl RtSection {
    fn settings(&self) -> RtRequest {
        RtRequest {
            fifo_priority: (self.fifo_priority > 0).then_some(self.fifo_priority),
            cpu: usize::try_from(self.cpu).ok(),
            lock_memory: self.lock_memory,
            cpu_dma_latency_us: u32::try_from(self.cpu_dma_latency_us).ok(),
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

/// `[controller]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerSection {
    /// Control period, s.
    pub period_s: f64,
    /// The input delay the design assumes, s.
    pub design_delay_s: f64,
    /// Which delay the predictor bridges: the design's, or the one measured from the plant's
    /// reports of when commands acted (the design then follows it).
    pub delay: DelaySourceName,
    /// `delay = "measured"`: re-solve the design when the estimate is farther than this from
    /// the delay of the design in use, s.
    pub redesign_tolerance_s: f64,
    /// `delay = "measured"`: observations in the estimator's window (a median).
    pub delay_window: usize,
    /// `delay = "measured"`: the largest delay the predictor bridges (sizes its buffer), s.
    pub max_delay_s: f64,
    /// Add the switched control u1 (ISMC); false is pure optimal tracking.
    pub switching: bool,
    /// Use the predictor state; false feeds back the raw delayed state.
    pub predictor: bool,
    /// How u1 switches: the paper's sign law or a boundary layer.
    pub switching_law: SwitchingLawName,
    /// Half-width of the boundary layer in units of s (`switching_law = "saturation"`).
    pub boundary_width: f64,
    /// Largest change of the command per second, N·m/s; 0 = no limit.
    pub torque_slew_limit_nm_per_s: f64,
    /// Diagonal of Q.
    pub q: [f64; 4],
    /// R.
    pub r: f64,
    /// G of the sliding functional.
    pub g: [f64; 4],
    /// μ of eq. (19).
    pub mu: f64,
    /// D of eq. (19).
    pub d: f64,
    /// Real-time rig: no state sample for this long means the plant is lost, s.
    pub plant_timeout_s: f64,
    /// Real-time rig: wake-up lateness plus compute time beyond this is a deadline miss, s.
    pub lateness_budget_s: f64,
    /// Real-time rig: how long a cycle waits for the state sampled at its deadline, s.
    pub sample_wait_s: f64,
    /// Real-time rig: how a cycle waits for that state: busy polling, or asleep until the
    /// plant's notification (`sample_wait_s` stays the fallback timeout).
    pub wake: WakeName,
    /// Real-time rig: how long before each sample instant a cycle wakes to wait for it, s: the
    /// controller's own wake-up lateness then stays out of the sample's age. The simulated
    /// plant's only: a hardware bridge's samples come at the device's phase.
    pub wake_lead_s: f64,
    /// `[controller.rt]`.
    pub rt: RtSection,
}

impl Default for ControllerSection {
    fn default() -> Self {
        let p = DesignParams::paper();
        Self {
            period_s: 0.001,
            design_delay_s: p.delay_s,
            delay: DelaySourceName::Design,
            redesign_tolerance_s: 0.001,
            delay_window: 101,
            max_delay_s: 1.0,
            switching: true,
            predictor: true,
            switching_law: SwitchingLawName::Sign,
            boundary_width: 0.005,
            torque_slew_limit_nm_per_s: 0.0,
            q: p.q_diag,
            r: p.r,
            g: p.g,
            mu: p.mu,
            d: p.d,
            plant_timeout_s: 0.05,
            lateness_budget_s: 0.0005,
            sample_wait_s: 0.0003,
            wake: WakeName::Poll,
            wake_lead_s: 0.0001,
            rt: RtSection {
                fifo_priority: 80,
                cpu: 1,
                lock_memory: true,
                cpu_dma_latency_us: 0,
            },
        }
    }
}

/// `[plant]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantSection {
    /// "nonlinear" (eq. 2) or "linear" (eq. 4).
    pub mode: PlantModeName,
    /// RK4 step, s.
    pub step_s: f64,
    /// Injected input delay τ, s.
    pub input_delay_s: f64,
    /// |φ| beyond this is a fall, rad.
    pub fall_angle_rad: f64,
    /// Motor torque limit, N·m.
    pub torque_limit_nm: f64,
    /// X(0) = [φ, φ̇, x, ẋ].
    pub initial_state: [f64; 4],
    /// Overrides of `[model]` for the plant only (model mismatch).
    pub params: ParamsOverride,
    /// `[plant.disturbance]`.
    pub disturbance: DisturbanceSection,
    /// `[plant.delay]`: jitter and drift of the input delay around `input_delay_s`.
    pub delay: DelaySection,
    /// Real-time rig: the plant publishes its state this often, s (a whole number of steps).
    pub sensor_period_s: f64,
    /// Real-time rig: no torque command for this long latches zero torque, s.
    pub controller_timeout_s: f64,
    /// `[plant.rt]`.
    pub rt: RtSection,
    /// "simulation" (the model) or "hardware" (the bridge to real motors).
    pub backend: crate::hardware::PlantBackend,
    /// `[plant.hardware]`: the bridge to a microcontroller on a serial port.
    pub hardware: crate::hardware::HardwareSection,
}

impl Default for PlantSection {
    fn default() -> Self {
        let p = PlantConfig::paper();
        Self {
            mode: PlantModeName::Nonlinear,
            step_s: 1e-4,
            input_delay_s: 0.01,
            fall_angle_rad: p.fall_angle_rad,
            torque_limit_nm: p.torque_limit_nm,
            initial_state: p.initial_state,
            params: ParamsOverride::default(),
            disturbance: DisturbanceSection::default(),
            delay: DelaySection::default(),
            sensor_period_s: 0.001,
            controller_timeout_s: 0.05,
            rt: RtSection {
                fifo_priority: 70,
                cpu: 0,
                lock_memory: true,
                cpu_dma_latency_us: 0,
            },
            backend: crate::hardware::PlantBackend::Simulation,
            hardware: crate::hardware::HardwareSection::default(),
        }
    }
}

/// How the controller waits for the state of its deadline (`controller.wake`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WakeName {
    /// Busy-poll the state subscriber for up to `sample_wait_s` (lowest latency, a core busy).
    #[default]
    Poll,
    /// Sleep on an iceoryx2 event the plant notifies after each state sample, for up to
    /// `sample_wait_s` (a wake-up's latency more, the core free).
    Event,
}

/// The switching law of u1, as written in the file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SwitchingLawName {
    /// u1 = −ρ sgn(s), eq. (19).
    #[default]
    Sign,
    /// u1 = −ρ sat(s / boundary_width).
    Saturation,
}

/// `controller.delay`, as written in the file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DelaySourceName {
    /// The predictor bridges `design_delay_s` (the paper's controller).
    #[default]
    Design,
    /// The predictor bridges the delay estimated online; the design is re-solved as it moves.
    Measured,
}

/// The plant's equations, as written in the file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlantModeName {
    /// Eq. (2).
    #[default]
    Nonlinear,
    /// Eq. (4).
    Linear,
}

/// `[plant.params]`: any Table 1 parameter the plant has differently from `[model]`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ParamsOverride {
    /// M, kg.
    pub body_mass_kg: Option<f64>,
    /// M_w, kg.
    pub wheel_mass_kg: Option<f64>,
    /// l, m.
    pub com_height_m: Option<f64>,
    /// r, m.
    pub wheel_radius_m: Option<f64>,
    /// g, m/s².
    pub gravity_m_s2: Option<f64>,
    /// I_B, kg m².
    pub body_inertia_kg_m2: Option<f64>,
    /// I_w, kg m².
    pub wheel_inertia_kg_m2: Option<f64>,
}

impl ParamsOverride {
    fn apply(&self, base: &ModelParams) -> ModelParams {
        ModelParams {
            body_mass_kg: self.body_mass_kg.unwrap_or(base.body_mass_kg),
            wheel_mass_kg: self.wheel_mass_kg.unwrap_or(base.wheel_mass_kg),
            com_height_m: self.com_height_m.unwrap_or(base.com_height_m),
            wheel_radius_m: self.wheel_radius_m.unwrap_or(base.wheel_radius_m),
            gravity_m_s2: self.gravity_m_s2.unwrap_or(base.gravity_m_s2),
            body_inertia_kg_m2: self.body_inertia_kg_m2.unwrap_or(base.body_inertia_kg_m2),
            wheel_inertia_kg_m2: self.wheel_inertia_kg_m2.unwrap_or(base.wheel_inertia_kg_m2),
        }
    }
}

/// `[plant.disturbance]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DisturbanceSection {
    /// [f₁, f₂, f₃] of ω(t).
    pub f: [f64; 3],
    /// Ω, Hz.
    pub omega_hz: f64,
    /// Constant motor torque offset, N·m.
    pub torque_bias_nm: f64,
    /// Push torque on the body, N·m (0: no push).
    pub push_nm: f64,
    /// When the push starts, s after the motion start.
    pub push_at_s: f64,
    /// How long it lasts, s.
    pub push_for_s: f64,
}

impl Default for DisturbanceSection {
    fn default() -> Self {
        let d = Disturbance::paper();
        Self {
            f: d.f,
            omega_hz: d.omega_hz,
            torque_bias_nm: d.torque_bias_nm,
            push_nm: 0.0,
            push_at_s: 5.0,
            push_for_s: 0.1,
        }
    }
}

/// The distribution of the per-command delay jitter, as written in the file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum JitterName {
    /// A constant delay (the paper's).
    #[default]
    None,
    /// τ + U[−w/2, w/2], w = `jitter_s`.
    Uniform,
    /// τ + N(0, σ²), σ = `jitter_s`.
    Normal,
    /// τ + Exp(μ) − μ, μ = `jitter_s`: a tail of late commands.
    Exponential,
}

/// `[plant.delay]`: τ_k = input_delay_s + drift_s_per_s · t + jitter_k, clamped ≥ 0, commands
/// acting in the order issued. Spikes are `latency_spike` faults of the fault schedule.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DelaySection {
    /// "none", "uniform", "normal" or "exponential".
    pub jitter: JitterName,
    /// The jitter's width (uniform), std (normal) or mean (exponential), s.
    pub jitter_s: f64,
    /// The jitter generator's seed.
    pub seed: u64,
    /// Slow drift of τ, s of delay per s of run.
    pub drift_s_per_s: f64,
}

/// A validated configuration, in the cores' own types.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// Where it came from (for messages).
    pub source: PathBuf,
    /// The file as read, overrides applied.
    pub file: LaunchFile,
    /// The controller's design inputs.
    pub design: DesignParams,
    /// The controller's run-time options.
    pub law: LawOptions,
    /// `controller.delay = "measured"`: the estimator and re-design settings (`None`: the
    /// design's delay, the paper's controller).
    pub measured_delay: Option<MeasuredDelayOptions>,
    /// The plant.
    pub plant: PlantConfig,
    /// Length of the run, ns; 0: until stopped ([`Scenario::until_stopped`]).
    pub duration_ns: TimeNs,
    /// Control period, ns.
    pub period_ns: TimeNs,
    /// Where outputs go.
    pub out_dir: PathBuf,
    /// The real-time rig's timing and scheduling.
    pub realtime: RealTime,
    /// The fault schedule.
    pub faults: FaultSchedule,
    /// The hardware bridge and its emulator (`plant.backend`, `[plant.hardware]`, `[emulator]`).
    pub hardware: crate::hardware::Hardware,
    /// The monitor's live outputs (`[monitor]`).
    pub monitor: MonitorConfig,
}

/// What the real-time processes need beyond the cores' parameters.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RealTime {
    /// The rig's name (prefixes its iceoryx2 resources and services).
    pub rig_name: String,
    /// State sample period, ns.
    pub sensor_period_ns: TimeNs,
    /// Plant watchdog on torque commands, ns.
    pub controller_timeout_ns: TimeNs,
    /// Controller watchdog on state samples, ns.
    pub plant_timeout_ns: TimeNs,
    /// Lateness + compute beyond this is a deadline miss, ns.
    pub lateness_budget_ns: TimeNs,
    /// How long a controller cycle waits for the state of its deadline, ns.
    pub sample_wait_ns: TimeNs,
    /// How the controller waits for it.
    pub wake: WakeName,
    /// How long before the sample instant a controller cycle wakes, ns.
    pub wake_lead_ns: TimeNs,
    /// How long processes wait for their peers, ns.
    pub connect_timeout_ns: TimeNs,
    /// A larger fraction of missed cycles fails the run.
    pub max_deadline_miss_fraction: f64,
    /// Start the motion only with the monitor connected.
    pub wait_for_monitor: bool,
    /// The controller's scheduling.
    pub controller_rt: RtRequest,
    /// The plant's scheduling.
    pub plant_rt: RtRequest,
}

/// The longest bounded run, s (24 h: the monitor's memory does not grow with the run).
pub const MAX_DURATION_S: f64 = 86_400.0;

impl Scenario {
    /// The run goes on until it is stopped (`rig.duration_s = 0`): the real-time rig only, the
    /// lockstep simulation needs a length.
    pub fn until_stopped(&self) -> bool {
        self.duration_ns == 0
    }

    /// How long before each sample instant a controller cycle wakes, ns: `controller.wake_lead_s`
    /// with the simulated plant, whose samples are on the controller's grid; 0 with a hardware
    /// bridge, whose samples come at the device's phase (waking early would only spin longer).
    pub fn controller_wake_lead_ns(&self) -> TimeNs {
        match self.hardware.backend {
            crate::hardware::PlantBackend::Simulation => self.realtime.wake_lead_ns,
            crate::hardware::PlantBackend::Hardware => 0,
        }
    }

    /// The controller of this scenario for `design`, its target time 0 at `start_ns`: with the
    /// measured delay when `controller.delay = "measured"`. The lockstep simulation and the
    /// controller process build theirs here.
    pub fn controller(&self, design: Design, start_ns: TimeNs) -> Controller {
        let controller = Controller::new(design, self.law, start_ns);
        match self.measured_delay {
            Some(options) => controller.with_measured_delay(options),
            None => controller,
        }
    }

    /// The instant a run whose motion starts at `start_ns` is over (never when until stopped).
    pub fn run_end_ns(&self, start_ns: TimeNs) -> TimeNs {
        if self.until_stopped() {
            TimeNs::MAX
        } else {
            start_ns.saturating_add(self.duration_ns)
        }
    }

    /// Reads `path`, applies `overrides` (`dotted.key=value`) and validates.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::from_toml(&text, path, overrides)
    }

    /// Parses `text` (named `path` in messages), applies `overrides` and validates.
    pub fn from_toml(text: &str, path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| ConfigError::Syntax {
            path: path.to_owned(),
            message: e.to_string().trim_end().to_owned(),
        })?;
        let set = apply_overrides(&mut table, overrides)?;
        Self::deserialize_and_validate(table, path, &set)
    }

    /// Deserializes `table` (named `path` in messages; `set` lists the keys given by `--set`) and
    /// validates it.
    fn deserialize_and_validate(table: toml::Table, path: &Path, set: &[SetKey]) -> Result<Self, ConfigError> {
        let file: LaunchFile = serde_path_to_error::deserialize(table).map_err(|e| {
            let key = e.path().to_string();
            ConfigError::Key {
                path: path.to_owned(),
                set: blame(set, &[key.as_str()]),
                key,
                message: one_line(&e.inner().to_string()),
            }
        })?;
        Self::validate(file, path, set)
    }

    /// The paper's scenario with every default (what the shipped `launch.toml` holds).
    pub fn paper() -> Self {
        match Self::validate(LaunchFile::default(), Path::new("<defaults>"), &[]) {
            Ok(s) => s,
            // The defaults are the paper's values; a test checks that they validate.
            Err(e) => unreachable!("default configuration is invalid: {e}"),
        }
    }

    fn validate(file: LaunchFile, path: &Path, set: &[SetKey]) -> Result<Self, ConfigError> {
        let check = Checker { path, set };
        let rig = &file.rig;
        check.range(
            "rig.duration_s",
            rig.duration_s,
            0.0,
            true,
            MAX_DURATION_S,
            "0 (until stopped, real-time rig only) or (0, 86400] seconds",
        )?;
        if rig.name.is_empty()
            || !rig
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(check.error(
                "rig.name",
                &format!("{:?}", rig.name),
                "a non-empty name of letters, digits, '_' and '-'",
            ));
        }
        if rig.name.len() > RIG_NAME_MAX_LEN {
            return Err(check.error(
                "rig.name",
                &format!("{:?} ({} characters)", rig.name, rig.name.len()),
                &format!(
                    "at most {RIG_NAME_MAX_LEN} characters: the name is part of every iceoryx2 file name of the \
                     rig, and iceoryx2 refuses paths over {ICEORYX2_PATH_MAX} bytes"
                ),
            ));
        }
        for (name, value) in file.model.named() {
            check.positive(&format!("model.{name}"), value)?;
        }
        let plant_params = file.plant.params.apply(&file.model);
        for (name, value) in plant_params.named() {
            check.positive(&format!("plant.params.{name}"), value)?;
        }
        check.finite("target.a", file.target.a)?;
        check.range(
            "target.alpha",
            file.target.alpha,
            0.0,
            false,
            100.0,
            "(0, 100] per second",
        )?;

        let c = &file.controller;
        check.range(
            "controller.period_s",
            c.period_s,
            1e-5,
            true,
            0.1,
            "[0.00001, 0.1] seconds",
        )?;
        check.range(
            "controller.design_delay_s",
            c.design_delay_s,
            0.0,
            true,
            1.0,
            "[0, 1] seconds",
        )?;
        for (i, &q) in c.q.iter().enumerate() {
            check.range(&format!("controller.q[{i}]"), q, 0.0, true, 1e12, "[0, 1e12]")?;
        }
        check.positive("controller.r", c.r)?;
        for (i, &g) in c.g.iter().enumerate() {
            check.finite(&format!("controller.g[{i}]"), g)?;
        }
        check.positive("controller.mu", c.mu)?;
        check.range("controller.d", c.d, 0.0, true, 1e9, "[0, 1e9]")?;
        check.range(
            "controller.redesign_tolerance_s",
            c.redesign_tolerance_s,
            0.0,
            false,
            1.0,
            "(0, 1] seconds",
        )?;
        check.range(
            "controller.delay_window",
            c.delay_window as f64,
            1.0,
            true,
            10_000.0,
            "1..=10000 observations",
        )?;
        check.range(
            "controller.max_delay_s",
            c.max_delay_s,
            0.0,
            true,
            1.0,
            "[0, 1] seconds",
        )?;
        if c.delay == DelaySourceName::Measured && c.max_delay_s < c.design_delay_s {
            return Err(check.inconsistent(
                ("controller.max_delay_s", c.max_delay_s),
                ("controller.design_delay_s", c.design_delay_s),
                "the predictor buffer must cover the design's delay: make controller.max_delay_s at least \
                 controller.design_delay_s",
            ));
        }
        check.range(
            "controller.boundary_width",
            c.boundary_width,
            0.0,
            true,
            1e6,
            "[0, 1e6]",
        )?;
        if c.switching_law == SwitchingLawName::Saturation {
            check.positive("controller.boundary_width", c.boundary_width)?;
        }
        check.range(
            "controller.torque_slew_limit_nm_per_s",
            c.torque_slew_limit_nm_per_s,
            0.0,
            true,
            1e9,
            "[0, 1e9] N·m/s (0 = no limit)",
        )?;

        let p = &file.plant;
        check.range("plant.step_s", p.step_s, 1e-6, true, 0.01, "[0.000001, 0.01] seconds")?;
        let step_ns = seconds_to_ns(p.step_s);
        let period_ns = check.whole_steps(("controller.period_s", c.period_s), ("plant.step_s", p.step_s))?;
        check.range("plant.input_delay_s", p.input_delay_s, 0.0, true, 1.0, "[0, 1] seconds")?;
        check.range(
            "plant.delay.jitter_s",
            p.delay.jitter_s,
            0.0,
            true,
            1.0,
            "[0, 1] seconds",
        )?;
        check.range(
            "plant.delay.drift_s_per_s",
            p.delay.drift_s_per_s,
            -0.1,
            true,
            0.1,
            "[-0.1, 0.1] s per s",
        )?;
        if p.backend != crate::hardware::PlantBackend::Simulation
            && (p.delay.jitter != JitterName::None || p.delay.drift_s_per_s != 0.0)
        {
            return Err(check.error(
                "plant.delay",
                &format!("{:?}", p.delay.jitter).to_lowercase(),
                "a varying delay applies to the simulated plant only (plant.backend = \"simulation\")",
            ));
        }
        check.range(
            "plant.fall_angle_rad",
            p.fall_angle_rad,
            0.0,
            false,
            std::f64::consts::FRAC_PI_2,
            "(0, π/2] rad: beyond horizontal the body is down",
        )?;
        check.positive("plant.torque_limit_nm", p.torque_limit_nm)?;
        for (i, &x) in p.initial_state.iter().enumerate() {
            check.finite(&format!("plant.initial_state[{i}]"), x)?;
        }
        if p.initial_state[0].abs() >= p.fall_angle_rad {
            return Err(check.error(
                "plant.initial_state[0]",
                &p.initial_state[0].to_string(),
                &format!("|φ(0)| must be below plant.fall_angle_rad = {}", p.fall_angle_rad),
            ));
        }
        let d = &p.disturbance;
        for (i, &f) in d.f.iter().enumerate() {
            check.finite(&format!("plant.disturbance.f[{i}]"), f)?;
        }
        check.range("plant.disturbance.omega_hz", d.omega_hz, 0.0, true, 1e6, "[0, 1e6] Hz")?;
        check.finite("plant.disturbance.torque_bias_nm", d.torque_bias_nm)?;
        check.finite("plant.disturbance.push_nm", d.push_nm)?;
        check.range(
            "plant.disturbance.push_at_s",
            d.push_at_s,
            0.0,
            true,
            3600.0,
            "[0, 3600] seconds",
        )?;
        check.range(
            "plant.disturbance.push_for_s",
            d.push_for_s,
            0.0,
            true,
            3600.0,
            "[0, 3600] seconds",
        )?;

        check.range(
            "rig.max_deadline_miss_fraction",
            rig.max_deadline_miss_fraction,
            0.0,
            true,
            1.0,
            "[0, 1]",
        )?;
        check.range(
            "rig.connect_timeout_s",
            rig.connect_timeout_s,
            0.0,
            false,
            600.0,
            "(0, 600] seconds",
        )?;
        check.range(
            "plant.sensor_period_s",
            p.sensor_period_s,
            1e-6,
            true,
            1.0,
            "[0.000001, 1] seconds",
        )?;
        let sensor_period_ns =
            check.whole_steps(("plant.sensor_period_s", p.sensor_period_s), ("plant.step_s", p.step_s))?;
        check.range(
            "plant.controller_timeout_s",
            p.controller_timeout_s,
            0.0,
            false,
            10.0,
            "(0, 10] seconds",
        )?;
        check.range(
            "controller.plant_timeout_s",
            c.plant_timeout_s,
            0.0,
            false,
            10.0,
            "(0, 10] seconds",
        )?;
        check.range(
            "controller.lateness_budget_s",
            c.lateness_budget_s,
            0.0,
            false,
            1.0,
            "(0, 1] seconds",
        )?;
        check.range(
            "controller.sample_wait_s",
            c.sample_wait_s,
            0.0,
            true,
            1.0,
            "[0, 1] seconds",
        )?;
        check.range(
            "controller.wake_lead_s",
            c.wake_lead_s,
            0.0,
            true,
            1.0,
            "[0, 1] seconds",
        )?;
        check_watchdogs(&check, c, p, period_ns, sensor_period_ns)?;
        for (key, rt) in [("controller.rt", &c.rt), ("plant.rt", &p.rt)] {
            if rt.fifo_priority > 99 {
                return Err(check.error(
                    &format!("{key}.fifo_priority"),
                    &rt.fifo_priority.to_string(),
                    "0 (off) or 1..=99",
                ));
            }
            if rt.cpu < -1 {
                return Err(check.error(
                    &format!("{key}.cpu"),
                    &rt.cpu.to_string(),
                    "-1 (any) or a CPU index >= 0",
                ));
            }
        }
        let realtime = RealTime {
            rig_name: rig.name.clone(),
            sensor_period_ns,
            controller_timeout_ns: seconds_to_ns(p.controller_timeout_s),
            plant_timeout_ns: seconds_to_ns(c.plant_timeout_s),
            lateness_budget_ns: seconds_to_ns(c.lateness_budget_s),
            sample_wait_ns: seconds_to_ns(c.sample_wait_s),
            wake: c.wake,
            wake_lead_ns: seconds_to_ns(c.wake_lead_s),
            connect_timeout_ns: seconds_to_ns(rig.connect_timeout_s),
            max_deadline_miss_fraction: rig.max_deadline_miss_fraction,
            wait_for_monitor: rig.wait_for_monitor,
            controller_rt: c.rt.settings(),
            plant_rt: p.rt.settings(),
        };
        let design = DesignParams {
            model: file.model,
            delay_s: c.design_delay_s,
            q_diag: c.q,
            r: c.r,
            g: c.g,
            mu: c.mu,
            d: c.d,
            target: BackAndForthTarget {
                a: file.target.a,
                alpha: file.target.alpha,
            },
        };
        let law = LawOptions {
            switching: c.switching,
            switching_law: match c.switching_law {
                SwitchingLawName::Sign => SwitchingLaw::Sign,
                SwitchingLawName::Saturation => SwitchingLaw::Saturation {
                    width: c.boundary_width,
                },
            },
            torque_slew_limit_nm_per_s: c.torque_slew_limit_nm_per_s,
            predictor: c.predictor,
            torque_limit_nm: p.torque_limit_nm,
            period_ns,
            max_measurement_age_ns: seconds_to_ns(c.plant_timeout_s).max(period_ns) + sensor_period_ns,
        };
        let measured_delay = (c.delay == DelaySourceName::Measured).then(|| MeasuredDelayOptions {
            window: c.delay_window,
            redesign_tolerance_s: c.redesign_tolerance_s,
            max_delay_ns: seconds_to_ns(c.max_delay_s),
        });
        let push = (d.push_nm != 0.0 && d.push_for_s > 0.0).then(|| Push {
            torque_nm: d.push_nm,
            start_ns: seconds_to_ns(d.push_at_s),
            duration_ns: seconds_to_ns(d.push_for_s),
        });
        let plant = PlantConfig {
            params: plant_params,
            mode: match p.mode {
                PlantModeName::Nonlinear => PlantMode::Nonlinear,
                PlantModeName::Linear => PlantMode::Linear,
            },
            step_ns,
            input_delay_ns: seconds_to_ns(p.input_delay_s),
            delay: DelayVariation {
                jitter: match p.delay.jitter {
                    JitterName::None => Jitter::None,
                    JitterName::Uniform => Jitter::Uniform,
                    JitterName::Normal => Jitter::Normal,
                    JitterName::Exponential => Jitter::Exponential,
                },
                jitter_ns: p.delay.jitter_s * 1e9,
                seed: p.delay.seed,
                drift_s_per_s: p.delay.drift_s_per_s,
            },
            torque_limit_nm: p.torque_limit_nm,
            fall_angle_rad: p.fall_angle_rad,
            disturbance: Disturbance {
                f: d.f,
                omega_hz: d.omega_hz,
                torque_bias_nm: d.torque_bias_nm,
                push,
            },
            initial_state: p.initial_state,
        };
        // Until stopped: a fault may come at any time of the longest run.
        let fault_horizon_s = if rig.duration_s == 0.0 {
            MAX_DURATION_S
        } else {
            rig.duration_s
        };
        let faults = validate_faults(&file.faults, fault_horizon_s, &check)?;
        let hardware = crate::hardware::validate(p.backend, &p.hardware, &file.emulator, &plant, period_ns, path)?;
        let foxglove = &file.monitor.foxglove;
        let monitor = MonitorConfig {
            foxglove: match foxglove.trim() {
                "" => None,
                text => Some(text.parse().map_err(|_| {
                    check.error(
                        "monitor.foxglove",
                        &format!("{foxglove:?}"),
                        "an IP address and port such as \"127.0.0.1:8765\", or \"\" for off",
                    )
                })?),
            },
            foxglove_origins: file
                .monitor
                .foxglove_origins
                .iter()
                .map(|o| {
                    web_origin(o).ok_or_else(|| {
                        check.error(
                            "monitor.foxglove_origins",
                            &format!("{o:?}"),
                            "origins as a browser sends them: \"https://host\" or \"http://host:port\" (no path)",
                        )
                    })
                })
                .collect::<Result<_, _>>()?,
        };
        Ok(Self {
            source: path.to_owned(),
            hardware,
            monitor,
            duration_ns: seconds_to_ns(rig.duration_s),
            out_dir: rig.out_dir.clone(),
            period_ns,
            design,
            law,
            measured_delay,
            plant,
            realtime,
            faults,
            file,
        })
    }

    /// The same scenario with `overrides` applied on top (used to derive comparison runs).
    pub fn with_overrides(&self, overrides: &[String]) -> Result<Self, ConfigError> {
        let mut table = toml::Table::try_from(&self.file).map_err(|e| ConfigError::Override {
            argument: overrides.join(" "),
            reason: e.to_string(),
        })?;
        let set = apply_overrides(&mut table, overrides)?;
        Self::deserialize_and_validate(table, &self.source, &set)
    }
}

/// A watchdog must outlast this many periods of the stream it watches (plus its own check
/// interval), so that one or two late or lost samples are jitter, not a lost peer.
pub const WATCHDOG_MIN_PERIODS: u64 = 3;

/// The real-time timing keys against each other: each watchdog against the stream it watches
/// and the loop that checks it, the controller's sample wait and deadline budget against its
/// period. All are in range on their own; together they would fail a healthy run.
fn check_watchdogs(
    check: &Checker<'_>,
    c: &ControllerSection,
    p: &PlantSection,
    period_ns: TimeNs,
    sensor_period_ns: TimeNs,
) -> Result<(), ConfigError> {
    let s = |ns: TimeNs| ns as f64 / 1e9;
    let period = ("controller.period_s", c.period_s);
    let sensor_period = ("plant.sensor_period_s", p.sensor_period_s);
    // The plant hears a command every control period and looks at its watchdog once per sensor
    // period; the larger term is named beside the timeout.
    let need_ns = WATCHDOG_MIN_PERIODS * period_ns + sensor_period_ns;
    if seconds_to_ns(p.controller_timeout_s) < need_ns {
        let (partner, other) = if sensor_period_ns > WATCHDOG_MIN_PERIODS * period_ns {
            (sensor_period, period)
        } else {
            (period, sensor_period)
        };
        return Err(check.inconsistent_with(
            ("plant.controller_timeout_s", p.controller_timeout_s),
            partner,
            &[other.0],
            &format!(
                "the plant's command watchdog must outlast {WATCHDOG_MIN_PERIODS} control periods plus one \
                 plant.sensor_period_s (its check interval), {} s, or it latches zero torque in a healthy run; \
                 raise plant.controller_timeout_s or shorten {}",
                s(need_ns),
                partner.0
            ),
        ));
    }
    // The controller hears a state every sensor period and looks once per control period.
    let need_ns = WATCHDOG_MIN_PERIODS * sensor_period_ns + period_ns;
    if seconds_to_ns(c.plant_timeout_s) < need_ns {
        let (partner, other) = if period_ns > WATCHDOG_MIN_PERIODS * sensor_period_ns {
            (period, sensor_period)
        } else {
            (sensor_period, period)
        };
        return Err(check.inconsistent_with(
            ("controller.plant_timeout_s", c.plant_timeout_s),
            partner,
            &[other.0],
            &format!(
                "the controller's state watchdog must outlast {WATCHDOG_MIN_PERIODS} sensor periods plus one \
                 controller.period_s (its check interval), {} s, or it declares the plant lost in a healthy \
                 run; raise controller.plant_timeout_s or shorten {}",
                s(need_ns),
                partner.0
            ),
        ));
    }
    let sample_wait_ns = seconds_to_ns(c.sample_wait_s);
    let budget_ns = seconds_to_ns(c.lateness_budget_s);
    if sample_wait_ns >= period_ns {
        return Err(check.inconsistent(
            ("controller.sample_wait_s", c.sample_wait_s),
            ("controller.period_s", c.period_s),
            "a cycle's wait for its state must end within its period: make controller.sample_wait_s \
             shorter than controller.period_s",
        ));
    }
    if sample_wait_ns + seconds_to_ns(c.wake_lead_s) >= period_ns {
        return Err(check.inconsistent_with(
            ("controller.wake_lead_s", c.wake_lead_s),
            ("controller.sample_wait_s", c.sample_wait_s),
            &["controller.period_s"],
            "a cycle wakes controller.wake_lead_s before its sample and waits up to controller.sample_wait_s \
             after it, which must end within controller.period_s: shorten one of them",
        ));
    }
    if budget_ns > period_ns {
        return Err(check.inconsistent(
            ("controller.lateness_budget_s", c.lateness_budget_s),
            ("controller.period_s", c.period_s),
            "a cycle later than its period overran the next one yet would not count as a deadline miss: \
             make controller.lateness_budget_s at most controller.period_s",
        ));
    }
    if sample_wait_ns >= budget_ns {
        return Err(check.inconsistent(
            ("controller.sample_wait_s", c.sample_wait_s),
            ("controller.lateness_budget_s", c.lateness_budget_s),
            "the budget counts the wait for the state, so every cycle that waits its full \
             controller.sample_wait_s would be a deadline miss: make it shorter than \
             controller.lateness_budget_s",
        ));
    }
    if sample_wait_ns + seconds_to_ns(c.wake_lead_s) >= budget_ns {
        return Err(check.inconsistent_with(
            ("controller.wake_lead_s", c.wake_lead_s),
            ("controller.lateness_budget_s", c.lateness_budget_s),
            &["controller.sample_wait_s"],
            "the budget counts a cycle from its wake-up, controller.wake_lead_s before its sample, so one \
             that waits its full controller.sample_wait_s would be a deadline miss: make the two together \
             shorter than controller.lateness_budget_s",
        ));
    }
    Ok(())
}

/// A deserializer message on one line (toml appends the key on a second line; ours names it).
fn one_line(message: &str) -> String {
    message.lines().next().unwrap_or_default().trim().to_owned()
}

/// A key given on the command line: the dotted key and the whole `--set` argument.
struct SetKey {
    key: String,
    argument: String,
}

/// The `--set` arguments that gave any of `keys` (a key inside a section or array that an
/// argument replaced counts too), as `--set a=1 --set b=2`; `None` when all came from the file.
fn blame(set: &[SetKey], keys: &[&str]) -> Option<String> {
    let covers = |given: &str, key: &str| {
        key == given
            || key.strip_prefix(given).is_some_and(|rest| rest.starts_with(['.', '[']))
            || given.strip_prefix(key).is_some_and(|rest| rest.starts_with('.'))
    };
    let mut arguments: Vec<String> = Vec::new();
    for key in keys {
        // The last argument for a key is the one in effect.
        if let Some(s) = set.iter().rev().find(|s| covers(&s.key, key)) {
            let argument = format!("--set {}", s.argument);
            if !arguments.contains(&argument) {
                arguments.push(argument);
            }
        }
    }
    (!arguments.is_empty()).then(|| arguments.join(" "))
}

/// Validates `[[faults]]` into the schedule; errors name `faults[i].key`.
fn validate_faults(entries: &[FaultEntry], duration_s: f64, check: &Checker<'_>) -> Result<FaultSchedule, ConfigError> {
    let mut faults = Vec::with_capacity(entries.len());
    for (i, e) in entries.iter().enumerate() {
        let key = |k: &str| format!("faults[{i}].{k}");
        check.range(
            &key("at_s"),
            e.at_s,
            0.0,
            true,
            duration_s,
            &format!("[0, {duration_s}] s (rig.duration_s)"),
        )?;
        check.range(&key("for_s"), e.for_s, 0.0, true, 3600.0, "[0, 3600] s")?;
        let required = |name: &str, present: bool| {
            if present {
                Ok(())
            } else {
                Err(check.error(&key(name), "missing", &format!("required by kind = {:?}", e.kind)))
            }
        };
        let needs_duration = || {
            if e.for_s > 0.0 {
                Ok(())
            } else {
                Err(check.error(
                    &key("for_s"),
                    &e.for_s.to_string(),
                    &format!("> 0 for kind = {:?}", e.kind),
                ))
            }
        };
        let kind = match e.kind.as_str() {
            "drop_state" => FaultKind::DropState,
            "drop_commands" => FaultKind::DropCommands,
            "latency_spike" => {
                required("extra_s", e.extra_s.is_some())?;
                let extra = e.extra_s.unwrap_or_default();
                check.range(&key("extra_s"), extra, 0.0, false, 1.0, "(0, 1] s")?;
                FaultKind::LatencySpike {
                    extra_ns: seconds_to_ns(extra),
                }
            }
            "frozen_sensor" => FaultKind::FrozenSensor,
            "sensor_bias" => {
                required("bias", e.bias.is_some())?;
                let bias = e.bias.unwrap_or_default();
                for (j, b) in bias.iter().enumerate() {
                    check.finite(&format!("faults[{i}].bias[{j}]"), *b)?;
                }
                FaultKind::SensorBias(bias)
            }
            "sensor_noise" => {
                required("std", e.std.is_some())?;
                let std = e.std.unwrap_or_default();
                for (j, s) in std.iter().enumerate() {
                    check.range(&format!("faults[{i}].std[{j}]"), *s, 0.0, true, 1e3, "[0, 1000]")?;
                }
                FaultKind::SensorNoise {
                    std,
                    seed: e.seed.unwrap_or(1),
                }
            }
            "non_finite_state" => FaultKind::NonFiniteState,
            "non_finite_torque" => FaultKind::NonFiniteTorque,
            "controller_stall" => FaultKind::ControllerStall,
            "kill" => {
                required("service", e.service.is_some())?;
                let name = e.service.as_deref().unwrap_or_default();
                let service = match name {
                    "plant" => Role::Plant,
                    "controller" => Role::Controller,
                    "monitor" => Role::Monitor,
                    other => {
                        return Err(check.error(
                            &key("service"),
                            &format!("{other:?}"),
                            "one of \"plant\", \"controller\", \"monitor\"",
                        ));
                    }
                };
                let signal = match e.signal.as_deref().unwrap_or("KILL") {
                    "KILL" => libc::SIGKILL,
                    "TERM" => libc::SIGTERM,
                    "INT" => libc::SIGINT,
                    "STOP" => libc::SIGSTOP,
                    other => {
                        return Err(check.error(
                            &key("signal"),
                            &format!("{other:?}"),
                            "one of \"KILL\", \"TERM\", \"INT\", \"STOP\"",
                        ));
                    }
                };
                FaultKind::Kill { service, signal }
            }
            other => {
                return Err(check.error(
                    &key("kind"),
                    &format!("{other:?}"),
                    &format!("one of {}", FaultKind::NAMES),
                ));
            }
        };
        if !matches!(kind, FaultKind::Kill { .. }) {
            needs_duration()?;
        }
        faults.push(Fault {
            at_ns: seconds_to_ns(e.at_s),
            for_ns: seconds_to_ns(e.for_s),
            kind,
        });
    }
    Ok(FaultSchedule { faults })
}

/// Range checks that name the key and whoever gave the value (the file or a `--set`).
struct Checker<'a> {
    path: &'a Path,
    set: &'a [SetKey],
}

impl Checker<'_> {
    fn error(&self, key: &str, value: &str, allowed: &str) -> ConfigError {
        ConfigError::Range {
            path: self.path.to_owned(),
            set: blame(self.set, &[key]),
            key: key.to_owned(),
            value: value.to_owned(),
            allowed: allowed.to_owned(),
        }
    }

    /// `a` and `b` cannot run together, because `reason`.
    fn inconsistent(&self, a: (&str, f64), b: (&str, f64), reason: &str) -> ConfigError {
        self.inconsistent_with(a, b, &[], reason)
    }

    /// `a` and `b` (and, less, the keys `also`, blamed too when given by `--set`) cannot run
    /// together, because `reason`.
    fn inconsistent_with(&self, a: (&str, f64), b: (&str, f64), also: &[&str], reason: &str) -> ConfigError {
        let mut keys = vec![a.0, b.0];
        keys.extend_from_slice(also);
        ConfigError::Inconsistent {
            path: self.path.to_owned(),
            set: blame(self.set, &keys),
            keys: Box::new([a.0.to_owned(), b.0.to_owned()]),
            values: Box::new([a.1.to_string(), b.1.to_string()]),
            reason: reason.to_owned(),
        }
    }

    /// The `interval` in ns when it is a whole number of plant `step`s (both `(key, seconds)`,
    /// the step already checked > 0); else an error naming both keys.
    fn whole_steps(&self, interval: (&str, f64), step: (&str, f64)) -> Result<TimeNs, ConfigError> {
        let interval_ns = seconds_to_ns(interval.1);
        let step_ns = seconds_to_ns(step.1);
        if step_ns > 0 && interval_ns.is_multiple_of(step_ns) {
            Ok(interval_ns)
        } else {
            Err(self.inconsistent(
                interval,
                step,
                &format!(
                    "{} must be divided by {} into whole steps (the plant integrates on that grid)",
                    interval.0, step.0
                ),
            ))
        }
    }

    fn finite(&self, key: &str, value: f64) -> Result<(), ConfigError> {
        if value.is_finite() {
            Ok(())
        } else {
            Err(self.error(key, &value.to_string(), "must be a finite number"))
        }
    }

    fn positive(&self, key: &str, value: f64) -> Result<(), ConfigError> {
        if value.is_finite() && value > 0.0 {
            Ok(())
        } else {
            Err(self.error(key, &value.to_string(), "must be a finite number > 0"))
        }
    }

    fn range(
        &self,
        key: &str,
        value: f64,
        low: f64,
        low_inclusive: bool,
        high: f64,
        allowed: &str,
    ) -> Result<(), ConfigError> {
        let above = if low_inclusive { value >= low } else { value > low };
        if value.is_finite() && above && value <= high {
            Ok(())
        } else {
            Err(self.error(key, &value.to_string(), &format!("allowed {allowed}")))
        }
    }
}

/// Applies every `dotted.key=value` of `overrides` to `table`, in order; returns the keys they set.
fn apply_overrides(table: &mut toml::Table, overrides: &[String]) -> Result<Vec<SetKey>, ConfigError> {
    overrides
        .iter()
        .map(|argument| {
            Ok(SetKey {
                key: apply_override(table, argument)?,
                argument: argument.clone(),
            })
        })
        .collect()
}

/// Applies one `dotted.key=value` to `table` and returns the key. The value is read as a TOML
/// value (`0.015`, `false`, `[1, 0, 1]`, `"linear"`); a bare word is taken as a string.
fn apply_override(table: &mut toml::Table, argument: &str) -> Result<String, ConfigError> {
    let bad = |reason: &str| ConfigError::Override {
        argument: argument.to_owned(),
        reason: reason.to_owned(),
    };
    let (key, raw) = argument
        .split_once('=')
        .ok_or_else(|| bad("expected dotted.key=value, e.g. plant.input_delay_s=0.015"))?;
    let key = key.trim();
    let raw = raw.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(bad("the key is empty or has an empty part"));
    }
    let value = match format!("v = {raw}").parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").ok_or_else(|| bad("no value"))?,
        Err(_) if !raw.is_empty() => toml::Value::String(raw.to_owned()),
        Err(_) => return Err(bad("the value is empty")),
    };
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().ok_or_else(|| bad("no key"))?;
    let mut node = table;
    for (depth, part) in parts.iter().enumerate() {
        let entry = node
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = match entry {
            toml::Value::Table(t) => t,
            _ => {
                return Err(bad(&format!(
                    "`{}` is a value, not a section",
                    parts[..=depth].join(".")
                )));
            }
        };
    }
    node.insert(last.to_owned(), value);
    Ok(key.to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(text: &str, overrides: &[&str]) -> Result<Scenario, ConfigError> {
        let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        Scenario::from_toml(text, Path::new("test.toml"), &overrides)
    }

    fn error_text(text: &str, overrides: &[&str]) -> String {
        match load(text, overrides) {
            Ok(_) => panic!("expected an error for {text:?} {overrides:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn the_shipped_launch_toml_is_the_paper_scenario() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch.toml");
        let shipped = match Scenario::load(&path, &[]) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        };
        let defaults = Scenario::paper();
        assert_eq!(shipped.design, defaults.design);
        assert_eq!(shipped.plant, defaults.plant);
        assert_eq!(shipped.law, defaults.law);
        assert_eq!(
            shipped.file.controller, defaults.file.controller,
            "every [controller] key at its default"
        );
        assert_eq!(shipped.measured_delay, None);
        assert_eq!(shipped.duration_ns, 25_000_000_000);
        assert_eq!(defaults.design, DesignParams::paper());
    }

    #[test]
    fn empty_file_means_all_defaults() {
        let s = match load("", &[]) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(s.plant.input_delay_ns, 10_000_000);
        assert_eq!(s.period_ns, 1_000_000);
        assert!(s.plant.delay.is_constant());
    }

    #[test]
    fn the_delay_section_reaches_the_plant() {
        let text = "[plant.delay]\njitter = \"exponential\"\njitter_s = 0.002\nseed = 9\n";
        let s = match load(text, &["plant.delay.drift_s_per_s=-0.0005"]) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        };
        let d = s.plant.delay;
        assert_eq!(d.jitter, Jitter::Exponential);
        assert_eq!(d.jitter_ns, 2e6);
        assert_eq!((d.seed, d.drift_s_per_s), (9, -0.0005));
    }

    #[test]
    fn overrides_replace_values_and_create_sections() {
        let s = match load(
            "[plant]\ninput_delay_s = 0.01\n",
            &[
                "plant.input_delay_s=0.015",
                "controller.switching=false",
                "plant.params.body_mass_kg=9",
                "plant.mode=linear",
            ],
        ) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(s.plant.input_delay_ns, 15_000_000);
        assert!(!s.law.switching);
        assert_eq!(s.plant.params.body_mass_kg, 9.0);
        assert_eq!(s.design.model.body_mass_kg, 8.0);
        assert_eq!(s.plant.mode, PlantMode::Linear);
        let smooth = match load(
            "",
            &[
                "controller.switching_law=saturation",
                "controller.boundary_width=0.002",
                "controller.torque_slew_limit_nm_per_s=3000",
            ],
        ) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(smooth.law.switching_law, SwitchingLaw::Saturation { width: 0.002 });
        assert_eq!(smooth.law.torque_slew_limit_nm_per_s, 3000.0);
        assert_eq!(
            load("", &[]).map(|s| s.law.switching_law).ok(),
            Some(SwitchingLaw::Sign)
        );
        // The paper's controller by default; "measured" with its settings.
        assert_eq!(load("", &[]).map(|s| s.measured_delay).ok(), Some(None));
        let measured = load(
            "",
            &[
                "controller.delay=\"measured\"",
                "controller.redesign_tolerance_s=0.002",
                "controller.delay_window=31",
                "controller.max_delay_s=0.3",
            ],
        );
        assert_eq!(
            measured.map(|s| s.measured_delay).ok(),
            Some(Some(MeasuredDelayOptions {
                window: 31,
                redesign_tolerance_s: 0.002,
                max_delay_ns: 300_000_000,
            }))
        );
    }

    #[test]
    fn bad_configurations_name_the_problem() {
        // (file, overrides, words the message must contain)
        let cases: &[(&str, &[&str], &[&str])] = &[
            ("[plant]\nstep_z = 1\n", &[], &["plant", "unknown field `step_z`"]),
            ("[plant]\nstep_s = \"fast\"\n", &[], &["plant.step_s", "invalid type"]),
            ("[plant]\nstep_s = 0\n", &[], &["plant.step_s", "[0.000001, 0.01]"]),
            (
                "[controller]\nperiod_s = 0.001\n[plant]\nstep_s = 0.0003\n",
                &[],
                &["plant.step_s", "whole steps"],
            ),
            ("[controller]\nr = -1\n", &[], &["controller.r", "> 0"]),
            (
                "[controller]\nswitching_law = \"tanh\"\n",
                &[],
                &["controller.switching_law", "sign", "saturation"],
            ),
            (
                "[controller]\ndelay = \"guessed\"\n",
                &[],
                &["controller.delay", "design", "measured"],
            ),
            (
                "",
                &["controller.redesign_tolerance_s=0"],
                &["controller.redesign_tolerance_s", "(0, 1]"],
            ),
            (
                "",
                &["controller.delay_window=0"],
                &["controller.delay_window", "1..=10000"],
            ),
            ("", &["controller.max_delay_s=2"], &["controller.max_delay_s", "[0, 1]"]),
            (
                "[controller]\ndelay = \"measured\"\nmax_delay_s = 0.005\n",
                &[],
                &["controller.max_delay_s", "controller.design_delay_s", "buffer"],
            ),
            (
                "[controller]\nwake = \"sleep\"\n",
                &[],
                &["controller.wake", "poll", "event"],
            ),
            (
                "[controller]\nswitching_law = \"saturation\"\nboundary_width = 0\n",
                &[],
                &["controller.boundary_width", "> 0"],
            ),
            (
                "",
                &["controller.torque_slew_limit_nm_per_s=-5"],
                &["controller.torque_slew_limit_nm_per_s", "[0, 1e9]"],
            ),
            ("[controller]\nq = [1, 2]\n", &[], &["controller.q", "length 4"]),
            ("[model]\nbody_mass_kg = 0\n", &[], &["model.body_mass_kg"]),
            (
                "[plant]\nmode = \"quantum\"\n",
                &[],
                &["plant.mode", "nonlinear", "linear"],
            ),
            ("[target]\nalpha = 0\n", &[], &["target.alpha", "(0, 100]"]),
            (
                "[plant]\ninitial_state = [0.6, 0, 0, 0]\n",
                &[],
                &["plant.initial_state[0]", "fall_angle_rad"],
            ),
            ("[rig]\nduration_s = -1\n", &[], &["rig.duration_s"]),
            (
                "[plant.delay]\njitter = \"normal\"\njitter_s = -0.001\n",
                &[],
                &["plant.delay.jitter_s", "[0, 1]"],
            ),
            (
                "",
                &["plant.delay.drift_s_per_s=1"],
                &["plant.delay.drift_s_per_s", "[-0.1, 0.1]"],
            ),
            (
                "",
                &["plant.delay.jitter=gamma"],
                &["plant.delay.jitter", "exponential"],
            ),
            ("x = [", &[], &["test.toml", "not valid TOML"]),
            (
                "",
                &["plant.input_delay_s"],
                &["--set plant.input_delay_s", "dotted.key=value"],
            ),
            (
                "",
                &["plant.input_delay_s=2"],
                &["--set plant.input_delay_s=2: key `plant.input_delay_s` = 2", "[0, 1]"],
            ),
            (
                "[rig]\nduration_s = 3\n",
                &["rig.duration_s.x=2"],
                &["rig.duration_s", "not a section"],
            ),
            ("", &["rig.duration_s.x=2"], &["rig.duration_s", "invalid type"]),
            ("", &["plant.params.mass=2"], &["plant.params", "unknown field `mass`"]),
            (
                "[plant]\nsensor_period_s = 0.00015\n",
                &[],
                &["plant.sensor_period_s", "plant.step_s", "whole steps"],
            ),
            (
                "",
                &["controller.rt.fifo_priority=100"],
                &["controller.rt.fifo_priority", "1..=99"],
            ),
            ("", &["plant.rt.cpu=-2"], &["plant.rt.cpu", "-1 (any)"]),
            (
                "",
                &["controller.sample_wait_s=0.002"],
                &["controller.sample_wait_s", "period_s"],
            ),
            (
                "",
                &["rig.max_deadline_miss_fraction=2"],
                &["rig.max_deadline_miss_fraction", "[0, 1]"],
            ),
        ];
        for (text, overrides, words) in cases {
            let message = error_text(text, overrides);
            for w in *words {
                assert!(message.contains(w), "{text:?} {overrides:?}: {message:?} lacks {w:?}");
            }
        }
    }

    #[test]
    fn rig_names_are_limited_by_the_iceoryx2_paths() {
        // By hand: 255 − 29 (base) − 29 (prefix and root parts) − 10 (uid) − 131 (file name).
        assert_eq!(RIG_NAME_MAX_LEN, 56);
        let longest = "n".repeat(RIG_NAME_MAX_LEN);
        assert!(load("", &[&format!("rig.name={longest}")]).is_ok());
        let too_long = format!("rig.name={longest}x");
        let message = error_text("", &[&too_long]);
        for w in [
            &format!("--set {too_long}"),
            "key `rig.name`",
            "(57 characters)",
            "at most 56",
        ] {
            assert!(message.contains(w), "{message:?} lacks {w:?}");
        }
        // From the file, the file is named.
        let message = error_text(&format!("[rig]\nname = \"{}\"\n", "n".repeat(112)), &[]);
        assert!(message.starts_with("test.toml: key `rig.name`"), "{message}");
    }

    #[test]
    fn out_of_range_values_from_set_blame_the_set() {
        let message = error_text("[controller]\nperiod_s = 0.001\n", &["controller.period_s=0.2"]);
        assert!(
            message.starts_with("--set controller.period_s=0.2: key `controller.period_s` = 0.2 is out of range"),
            "{message}"
        );
        // The same value in the file names the file.
        let message = error_text("[controller]\nperiod_s = 0.2\n", &["plant.step_s=0.0001"]);
        assert!(message.starts_with("test.toml: key `controller.period_s`"), "{message}");
        // The last --set of a key is the one in effect; an element of an array given whole.
        let message = error_text("", &["controller.r=1", "controller.r=-1"]);
        assert!(
            message.starts_with("--set controller.r=-1: key `controller.r`"),
            "{message}"
        );
        let message = error_text("", &["controller.q=[1, -2, 3, 4]"]);
        assert!(
            message.starts_with("--set controller.q=[1, -2, 3, 4]: key `controller.q[1]`"),
            "{message}"
        );
        // Wrong types and unknown keys too, but an unknown key in the file is the file's.
        let message = error_text("", &["plant.step_s=fast"]);
        assert!(
            message.starts_with("--set plant.step_s=fast: key `plant.step_s`: invalid type"),
            "{message}"
        );
        let message = error_text("", &["plant.stepp_s=0.001"]);
        assert!(
            message.starts_with("--set plant.stepp_s=0.001: key `plant.stepp_s`: unknown field"),
            "{message}"
        );
        let message = error_text("[plant]\nstep_z = 1\n", &["plant.step_s=0.0001"]);
        assert!(
            message.starts_with("test.toml: key `plant.step_z`: unknown field `step_z`"),
            "{message}"
        );
        // with_overrides blames its arguments as well.
        let message = match Scenario::paper().with_overrides(&["rig.duration_s=86401".to_owned()]) {
            Ok(_) => panic!("a day and a second is out of range"),
            Err(e) => e.to_string(),
        };
        assert!(
            message.starts_with("--set rig.duration_s=86401: key `rig.duration_s`"),
            "{message}"
        );
        // 0 is "until stopped": valid, and the run never ends on its own.
        match Scenario::paper().with_overrides(&["rig.duration_s=0".to_owned()]) {
            Ok(s) => {
                assert!(s.until_stopped());
                assert_eq!(s.run_end_ns(5), TimeNs::MAX);
            }
            Err(e) => panic!("{e}"),
        }
        assert_eq!(Scenario::paper().run_end_ns(5), 25_000_000_005);
    }

    #[test]
    fn monitor_foxglove_is_an_address_or_off() {
        use std::net::SocketAddr;
        assert_eq!(Scenario::paper().monitor.foxglove, None);
        let on = Scenario::paper().with_overrides(&["monitor.foxglove=\"127.0.0.1:8765\"".to_owned()]);
        match on {
            Ok(s) => assert_eq!(s.monitor.foxglove, Some(SocketAddr::from(([127, 0, 0, 1], 8765)))),
            Err(e) => panic!("{e}"),
        }
        let message = match Scenario::paper().with_overrides(&["monitor.foxglove=\"localhost\"".to_owned()]) {
            Ok(_) => panic!("a host without a port is refused"),
            Err(e) => e.to_string(),
        };
        for needle in ["monitor.foxglove", "\"localhost\"", "127.0.0.1:8765"] {
            assert!(message.contains(needle), "{needle:?} not in {message}");
        }
    }

    #[test]
    fn monitor_foxglove_origins_are_web_origins() {
        let set = |v: &str| Scenario::paper().with_overrides(&[format!("monitor.foxglove_origins={v}")]);
        match set(r#"["https://Lichtblick.example:8443", "http://[fd00::1]:80"]"#) {
            Ok(s) => assert_eq!(
                s.monitor.foxglove_origins,
                ["https://lichtblick.example:8443", "http://[fd00::1]:80"]
            ),
            Err(e) => panic!("{e}"),
        }
        for bad in [
            r#"["lichtblick.example"]"#,
            r#"["https://a.example/path"]"#,
            r#"["https://a:port"]"#,
        ] {
            let message = match set(bad) {
                Ok(_) => panic!("{bad} is not an origin"),
                Err(e) => e.to_string(),
            };
            assert!(message.contains("monitor.foxglove_origins"), "{message}");
        }
    }

    #[test]
    fn timing_pairs_that_cannot_run_name_both_keys() {
        // (overrides, both keys, the --set arguments blamed, words of the reason)
        let cases: &[(&[&str], [&str; 2], &str, &str)] = &[
            // The issue's cases: a 100 ms period or sensor period with the shipped 50 ms watchdogs.
            (
                &["controller.period_s=0.1"],
                ["plant.controller_timeout_s", "controller.period_s"],
                "--set controller.period_s=0.1",
                "0.301 s",
            ),
            // The plant looks at its watchdog once per sensor period: 3 × 1 ms + 100 ms.
            (
                &["plant.sensor_period_s=0.1"],
                ["plant.controller_timeout_s", "plant.sensor_period_s"],
                "--set plant.sensor_period_s=0.1",
                "0.103 s",
            ),
            (
                &["plant.sensor_period_s=0.1", "plant.controller_timeout_s=1"],
                ["controller.plant_timeout_s", "plant.sensor_period_s"],
                "--set plant.sensor_period_s=0.1",
                "0.301 s",
            ),
            // At the edge: 3 × 15 ms + 1 ms = 46 ms fits 50 ms, 3 × 17 ms + 1 ms = 52 ms does not.
            (
                &["controller.period_s=0.017"],
                ["plant.controller_timeout_s", "controller.period_s"],
                "--set controller.period_s=0.017",
                "0.052 s",
            ),
            (
                &["controller.plant_timeout_s=0.0035"],
                ["controller.plant_timeout_s", "plant.sensor_period_s"],
                "--set controller.plant_timeout_s=0.0035",
                "0.004 s",
            ),
            (
                &["controller.sample_wait_s=0.002"],
                ["controller.sample_wait_s", "controller.period_s"],
                "--set controller.sample_wait_s=0.002",
                "within its period",
            ),
            (
                &["controller.lateness_budget_s=0.0015"],
                ["controller.lateness_budget_s", "controller.period_s"],
                "--set controller.lateness_budget_s=0.0015",
                "at most controller.period_s",
            ),
            (
                &["controller.sample_wait_s=0.0006"],
                ["controller.sample_wait_s", "controller.lateness_budget_s"],
                "--set controller.sample_wait_s=0.0006",
                "deadline miss",
            ),
            (
                &["controller.wake_lead_s=0.0008"],
                ["controller.wake_lead_s", "controller.sample_wait_s"],
                "--set controller.wake_lead_s=0.0008",
                "must end within controller.period_s",
            ),
            (
                &["controller.wake_lead_s=0.00025"],
                ["controller.wake_lead_s", "controller.lateness_budget_s"],
                "--set controller.wake_lead_s=0.00025",
                "would be a deadline miss",
            ),
            (
                &["controller.period_s=0.0015", "plant.step_s=0.001"],
                ["controller.period_s", "plant.step_s"],
                "--set controller.period_s=0.0015 --set plant.step_s=0.001",
                "whole steps",
            ),
        ];
        for (overrides, keys, blamed, reason) in cases {
            let message = error_text("", overrides);
            for w in [keys[0], keys[1], "inconsistent", reason] {
                assert!(message.contains(w), "{overrides:?}: {message:?} lacks {w:?}");
            }
            assert!(
                message.starts_with(&format!("{blamed}: keys")),
                "{overrides:?}: {message}"
            );
        }
        // From the file: the file is named.
        let message = error_text("[plant]\nsensor_period_s = 0.1\ncontroller_timeout_s = 1\n", &[]);
        assert!(
            message.starts_with("test.toml: keys `controller.plant_timeout_s` = 0.05"),
            "{message}"
        );
        // Consistent slow loops pass: watchdogs raised with the periods.
        let slow = load(
            "",
            &[
                "controller.period_s=0.1",
                "plant.controller_timeout_s=0.45",
                "plant.sensor_period_s=0.1",
                "controller.plant_timeout_s=0.5",
            ],
        );
        assert!(slow.is_ok(), "{:?}", slow.err().map(|e| e.to_string()));
        assert!(load("", &["controller.period_s=0.015"]).is_ok());
    }

    #[test]
    fn push_is_configured_only_when_nonzero() {
        let quiet = match load("", &[]) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(quiet.plant.disturbance.push, None);
        let pushed = match load("", &["plant.disturbance.push_nm=40", "plant.disturbance.push_at_s=2"]) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(
            pushed.plant.disturbance.push,
            Some(Push {
                torque_nm: 40.0,
                start_ns: 2_000_000_000,
                duration_ns: 100_000_000
            })
        );
    }
}
