//! `[controller]` and the `[*.rt]` scheduling sections.

use serde::{Deserialize, Serialize};
use twip_controller::{DesignParams, PidGains};

/// `[controller]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerSection {
    /// Which control law runs: the paper's, a built-in baseline, or the user's own process.
    pub law: LawName,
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
    /// Real-time rig: what paces the control step: the controller's own absolute deadlines
    /// (`"clock"`), or each state sample as it arrives (`"sample"`, woken as `wake` says).
    pub trigger: TriggerName,
    /// `[controller.rt]`.
    pub rt: RtSection,
    /// `[controller.external]`: the user's controller process (`law = "external"`).
    pub external: ExternalSection,
    /// `[controller.pid]`: the cascaded PID's gains and limits (`law = "pid"`).
    pub pid: PidSection,
}

impl Default for ControllerSection {
    fn default() -> Self {
        let p = DesignParams::paper();
        Self {
            law: LawName::Paper,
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
            trigger: TriggerName::Clock,
            rt: RtSection {
                fifo_priority: 80,
                cpu: 1,
                lock_memory: true,
                cpu_dma_latency_us: 0,
            },
            external: ExternalSection::default(),
            pid: PidSection::default(),
        }
    }
}

/// `controller.law`, as written in the file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LawName {
    /// The paper's controller: optimal tracking plus ISMC on the predictor state (Theorem 1).
    #[default]
    Paper,
    /// The textbook baseline: infinite-horizon LQR on (A, B) with the same Q and R, tracking
    /// X̄, on the raw delayed state (no predictor, no switching, no delay in the design).
    Lqr,
    /// A cascaded PID: pitch inner loop, position outer loop (`[controller.pid]`).
    Pid,
    /// The user's own process over iceoryx2 (`[controller.external]`, docs/external-controller.md).
    External,
}

impl LawName {
    /// The name as written in the file.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Lqr => "lqr",
            Self::Pid => "pid",
            Self::External => "external",
        }
    }
}

/// `[controller.external]`: the user's controller process.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExternalSection {
    /// The program and its arguments (no shell), spawned and supervised by the launcher and by
    /// `twip-rig sim`; `[]`: started by hand (the launcher prints its environment and waits for
    /// it for `rig.connect_timeout_s`).
    pub command: Vec<String>,
    /// Real-time rig: how long after the state is sent a command may arrive, s; a later one is
    /// rejected as late. At most the period less `sample_wait_s`.
    pub reply_timeout_s: f64,
    /// Real-time rig: no accepted command for this long is a silent external controller: zero
    /// torque, the run ends, s.
    pub timeout_s: f64,
    /// Lockstep: how long the simulated clock waits for each command before the client counts
    /// as silent, s (the first also waits `rig.connect_timeout_s` for the client to start).
    pub lockstep_timeout_s: f64,
    /// A larger fraction of the run's control periods with a late or rejected command fails
    /// the run.
    pub max_bad_fraction: f64,
}

impl Default for ExternalSection {
    fn default() -> Self {
        Self {
            command: Vec::new(),
            reply_timeout_s: 0.0005,
            timeout_s: 0.05,
            lockstep_timeout_s: 1.0,
            max_bad_fraction: 0.01,
        }
    }
}

/// `[controller.pid]`: the cascaded PID (`law = "pid"`, `twip_controller::pid`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PidSection {
    /// Inner loop, proportional: N·m per rad of φ − φ_ref.
    pub pitch_kp: f64,
    /// Inner loop, integral: N·m per rad·s.
    pub pitch_ki: f64,
    /// Inner loop, derivative on the measured φ: N·m per rad/s.
    pub pitch_kd: f64,
    /// Outer loop, proportional: rad of lean per m of x̄ − x.
    pub position_kp: f64,
    /// Outer loop, integral: rad per m·s.
    pub position_ki: f64,
    /// Outer loop, derivative on the measured x: rad per m/s.
    pub position_kd: f64,
    /// Time constant of both derivatives' first-order filter, s.
    pub derivative_filter_s: f64,
    /// Largest lean angle the outer loop asks for, rad.
    pub max_pitch_rad: f64,
}

impl Default for PidSection {
    fn default() -> Self {
        Self::from(PidGains::baseline())
    }
}

impl From<PidGains> for PidSection {
    fn from(g: PidGains) -> Self {
        Self {
            pitch_kp: g.pitch_kp,
            pitch_ki: g.pitch_ki,
            pitch_kd: g.pitch_kd,
            position_kp: g.position_kp,
            position_ki: g.position_ki,
            position_kd: g.position_kd,
            derivative_filter_s: g.derivative_filter_s,
            max_pitch_rad: g.max_pitch_rad,
        }
    }
}

impl PidSection {
    /// The gains, in the core's type.
    pub fn gains(&self) -> PidGains {
        PidGains {
            pitch_kp: self.pitch_kp,
            pitch_ki: self.pitch_ki,
            pitch_kd: self.pitch_kd,
            position_kp: self.position_kp,
            position_ki: self.position_ki,
            position_kd: self.position_kd,
            derivative_filter_s: self.derivative_filter_s,
            max_pitch_rad: self.max_pitch_rad,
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

/// What paces the controller's step (`controller.trigger`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TriggerName {
    /// A `period_s` loop on absolute deadlines; each cycle waits for the state sampled at its
    /// deadline (`wake`, `wake_lead_s`, `sample_wait_s`).
    #[default]
    Clock,
    /// One step per state sample, as soon as it arrives (the plant's or the device's rate,
    /// `plant.sensor_period_s` nominal), woken by the plant's event (`wake = "event"`) or by
    /// busy polling (`wake = "poll"`).
    Sample,
}

impl TriggerName {
    /// The name as written in the file.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Clock => "clock",
            Self::Sample => "sample",
        }
    }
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
