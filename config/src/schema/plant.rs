//! `[plant]`, `[plant.params]`, `[plant.disturbance]` and `[plant.delay]`.

use super::controller::RtSection;
use super::hardware::{HardwareSection, PlantBackend};
use serde::{Deserialize, Serialize};
use twip_plant::{Disturbance, PlantConfig};
use twip_shared_types::ModelParams;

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
    pub backend: PlantBackend,
    /// `[plant.hardware]`: the bridge to a microcontroller on a serial port.
    pub hardware: HardwareSection,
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
            backend: PlantBackend::Simulation,
            hardware: HardwareSection::default(),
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
    pub(crate) fn apply(&self, base: &ModelParams) -> ModelParams {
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
