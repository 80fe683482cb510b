//! `launch.toml`: the schema, `--set` overrides, and validation into the cores' parameter types.
//!
//! Reading happens in three steps: the file is parsed into a TOML table, each
//! `--set dotted.key=value` replaces one entry, and the table is deserialized into
//! [`LaunchFile`] (unknown keys and wrong types fail naming the key) and then validated into a
//! [`Scenario`] (out-of-range values fail naming the key and the allowed range). Every key has
//! a default, the paper's Sect. 4 scenario, so a file needs only what it changes.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use twip_controller::{BackAndForthTarget, DesignParams, LawOptions};
use twip_plant::{Disturbance, PlantConfig, PlantMode, Push};
use twip_runtime::rt_setup::RtRequest;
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
    #[error("{path}: key `{key}`: {message}")]
    Key {
        /// The file.
        path: PathBuf,
        /// The dotted key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// A value is outside its allowed range.
    #[error("{path}: key `{key}` = {value} is out of range: {allowed}")]
    Range {
        /// The file.
        path: PathBuf,
        /// The dotted key.
        key: String,
        /// The value as given.
        value: String,
        /// The allowed range, and the fix.
        allowed: String,
    },
}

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
    /// `[emulator]`: the emulated microcontroller of the hardware bridge.
    pub emulator: crate::hw::config::EmulatorSection,
}

/// `[rig]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RigSection {
    /// Name of the rig: prefixes its shared-memory services.
    pub name: String,
    /// Length of the run, s.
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
    /// Add the switched control u1 (ISMC); false is pure optimal tracking.
    pub switching: bool,
    /// Use the predictor state; false feeds back the raw delayed state.
    pub predictor: bool,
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
    /// `[controller.rt]`.
    pub rt: RtSection,
}

impl Default for ControllerSection {
    fn default() -> Self {
        let p = DesignParams::paper();
        Self {
            period_s: 0.001,
            design_delay_s: p.delay_s,
            switching: true,
            predictor: true,
            q: p.q_diag,
            r: p.r,
            g: p.g,
            mu: p.mu,
            d: p.d,
            plant_timeout_s: 0.05,
            lateness_budget_s: 0.0005,
            sample_wait_s: 0.0003,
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
    /// Real-time rig: the plant publishes its state this often, s (a whole number of steps).
    pub sensor_period_s: f64,
    /// Real-time rig: no torque command for this long latches zero torque, s.
    pub controller_timeout_s: f64,
    /// `[plant.rt]`.
    pub rt: RtSection,
    /// "simulation" (the model) or "hardware" (the bridge to real motors).
    pub backend: crate::hw::config::PlantBackend,
    /// `[plant.hardware]`: the bridge to a microcontroller on a serial port.
    pub hardware: crate::hw::config::HardwareSection,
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
            sensor_period_s: 0.001,
            controller_timeout_s: 0.05,
            rt: RtSection {
                fifo_priority: 70,
                cpu: 0,
                lock_memory: true,
                cpu_dma_latency_us: 0,
            },
            backend: crate::hw::config::PlantBackend::Simulation,
            hardware: crate::hw::config::HardwareSection::default(),
        }
    }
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
    /// The plant.
    pub plant: PlantConfig,
    /// Length of the run, ns.
    pub duration_ns: TimeNs,
    /// Control period, ns.
    pub period_ns: TimeNs,
    /// Where outputs go.
    pub out_dir: PathBuf,
    /// The real-time rig's timing and scheduling.
    pub realtime: RealTime,
    /// The hardware bridge and its emulator (`plant.backend`, `[plant.hardware]`, `[emulator]`).
    pub hardware: crate::hw::config::Hardware,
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

impl Scenario {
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
        for argument in overrides {
            apply_override(&mut table, argument)?;
        }
        let file: LaunchFile = serde_path_to_error::deserialize(table).map_err(|e| ConfigError::Key {
            path: path.to_owned(),
            key: e.path().to_string(),
            message: one_line(&e.inner().to_string()),
        })?;
        Self::validate(file, path)
    }

    /// The paper's scenario with every default (what the shipped `launch.toml` holds).
    pub fn paper() -> Self {
        match Self::validate(LaunchFile::default(), Path::new("<defaults>")) {
            Ok(s) => s,
            // The defaults are the paper's values; a test checks that they validate.
            Err(e) => unreachable!("default configuration is invalid: {e}"),
        }
    }

    fn validate(file: LaunchFile, path: &Path) -> Result<Self, ConfigError> {
        let check = Checker { path };
        let rig = &file.rig;
        check.range(
            "rig.duration_s",
            rig.duration_s,
            0.0,
            false,
            3600.0,
            "(0, 3600] seconds",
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

        let p = &file.plant;
        check.range("plant.step_s", p.step_s, 1e-6, true, 0.01, "[0.000001, 0.01] seconds")?;
        let step_ns = seconds_to_ns(p.step_s);
        let period_ns = check.whole_steps(
            "plant.step_s",
            p.step_s,
            c.period_s,
            step_ns,
            &format!("must divide controller.period_s = {} s into whole steps", c.period_s),
        )?;
        check.range("plant.input_delay_s", p.input_delay_s, 0.0, true, 1.0, "[0, 1] seconds")?;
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
        let sensor_period_ns = check.whole_steps(
            "plant.sensor_period_s",
            p.sensor_period_s,
            p.sensor_period_s,
            step_ns,
            &format!("must be a whole number of plant.step_s = {} s", p.step_s),
        )?;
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
        if !(c.sample_wait_s.is_finite() && c.sample_wait_s >= 0.0 && c.sample_wait_s < c.period_s) {
            return Err(check.error(
                "controller.sample_wait_s",
                &c.sample_wait_s.to_string(),
                &format!("allowed [0, controller.period_s = {}) seconds", c.period_s),
            ));
        }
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
            predictor: c.predictor,
            torque_limit_nm: p.torque_limit_nm,
            period_ns,
            max_measurement_age_ns: seconds_to_ns(c.plant_timeout_s).max(period_ns) + sensor_period_ns,
        };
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
        let hardware = crate::hw::config::validate(p.backend, &p.hardware, &file.emulator, &plant, path)?;
        Ok(Self {
            source: path.to_owned(),
            hardware,
            duration_ns: seconds_to_ns(rig.duration_s),
            out_dir: rig.out_dir.clone(),
            period_ns,
            design,
            law,
            plant,
            realtime,
            file,
        })
    }

    /// The same scenario with `overrides` applied on top (used to derive comparison runs).
    pub fn with_overrides(&self, overrides: &[String]) -> Result<Self, ConfigError> {
        let mut table = toml::Table::try_from(&self.file).map_err(|e| ConfigError::Override {
            argument: overrides.join(" "),
            reason: e.to_string(),
        })?;
        for argument in overrides {
            apply_override(&mut table, argument)?;
        }
        let file: LaunchFile = serde_path_to_error::deserialize(table).map_err(|e| ConfigError::Key {
            path: self.source.clone(),
            key: e.path().to_string(),
            message: one_line(&e.inner().to_string()),
        })?;
        Self::validate(file, &self.source)
    }
}

/// A deserializer message on one line (toml appends the key on a second line; ours names it).
fn one_line(message: &str) -> String {
    message.lines().next().unwrap_or_default().trim().to_owned()
}

/// Range checks that name the file and key.
struct Checker<'a> {
    path: &'a Path,
}

impl Checker<'_> {
    fn error(&self, key: &str, value: &str, allowed: &str) -> ConfigError {
        ConfigError::Range {
            path: self.path.to_owned(),
            key: key.to_owned(),
            value: value.to_owned(),
            allowed: allowed.to_owned(),
        }
    }

    /// `interval_s` in ns when it is a whole number of `step_ns`; else an error on `key` = `value`.
    fn whole_steps(
        &self,
        key: &str,
        value: f64,
        interval_s: f64,
        step_ns: TimeNs,
        allowed: &str,
    ) -> Result<TimeNs, ConfigError> {
        let interval_ns = seconds_to_ns(interval_s);
        if interval_ns.is_multiple_of(step_ns) {
            Ok(interval_ns)
        } else {
            Err(self.error(key, &value.to_string(), allowed))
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

/// Applies one `dotted.key=value` to `table`. The value is read as a TOML value
/// (`0.015`, `false`, `[1, 0, 1]`, `"linear"`); a bare word is taken as a string.
fn apply_override(table: &mut toml::Table, argument: &str) -> Result<(), ConfigError> {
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
    Ok(())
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
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("launch.toml");
        let shipped = match Scenario::load(&path, &[]) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        };
        let defaults = Scenario::paper();
        assert_eq!(shipped.design, defaults.design);
        assert_eq!(shipped.plant, defaults.plant);
        assert_eq!(shipped.law, defaults.law);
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
            ("x = [", &[], &["test.toml", "not valid TOML"]),
            (
                "",
                &["plant.input_delay_s"],
                &["--set plant.input_delay_s", "dotted.key=value"],
            ),
            ("", &["plant.input_delay_s=2"], &["plant.input_delay_s", "[0, 1]"]),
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
                &["plant.sensor_period_s", "whole number"],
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
