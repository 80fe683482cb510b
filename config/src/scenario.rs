//! [`Scenario`]: a validated configuration in the cores' own types, what every service and the
//! lockstep simulation run from. Reading one is `load.rs`'s; checking, `validate`'s.

use crate::faults::FaultSchedule;
use crate::hardware::{Hardware, PlantBackend};
use crate::schema::{ControlPolicyName, FoxgloveControlName, LaunchFile, LawName, TriggerName, WakeName};
use serde::Serialize;
use std::path::PathBuf;
use twip_controller::{ControlLaw, Controller, Design, DesignParams, LawOptions, MeasuredDelayOptions};
use twip_plant::PlantConfig;
use twip_runtime::rt_setup::RtRequest;
use twip_shared_types::TimeNs;

/// A validated configuration, in the cores' own types.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// Where it came from (for messages).
    pub source: PathBuf,
    /// The file as read, overrides applied.
    pub file: LaunchFile,
    /// The controller's design inputs.
    pub design: DesignParams,
    /// Which control law runs (`controller.law`).
    pub law_name: LawName,
    /// The built-in law of `controller.law` (`None` for `"external"`). [`Scenario::design`] and
    /// [`Scenario::law`] are already its effective ones (the baselines' τ = 0, no predictor, no
    /// switching); [`Scenario::controller`] adds the PID.
    pub control_law: Option<ControlLaw>,
    /// The control law's run-time options.
    pub law: LawOptions,
    /// `controller.law = "external"`: the user's controller process (`None` otherwise).
    pub external: Option<ExternalConfig>,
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
    pub hardware: Hardware,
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
    /// What paces the controller's step: its deadlines, or each state sample.
    pub trigger: TriggerName,
    /// How long processes wait for their peers, ns.
    pub connect_timeout_ns: TimeNs,
    /// A larger fraction of missed cycles fails the run.
    pub max_deadline_miss_fraction: f64,
    /// `rig.trace_s`: how long each process traces its cycles' stages from its first one, ns.
    pub trace_ns: TimeNs,
    /// Start the motion only with the monitor connected.
    pub wait_for_monitor: bool,
    /// The controller's scheduling.
    pub controller_rt: RtRequest,
    /// The plant's scheduling.
    pub plant_rt: RtRequest,
}

/// `[controller.external]`, validated (`controller.law = "external"`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ExternalConfig {
    /// The program and its arguments; empty: started by hand.
    pub command: Vec<String>,
    /// How long after the state is sent a command may arrive, ns.
    pub reply_timeout_ns: TimeNs,
    /// No accepted command for this long: the external controller is silent, ns.
    pub timeout_ns: TimeNs,
    /// Lockstep: the wait for each command, ns.
    pub lockstep_timeout_ns: TimeNs,
    /// A larger fraction of periods with a late or rejected command fails the run.
    pub max_bad_fraction: f64,
}

impl ExternalConfig {
    /// The command as one line for messages (`"python3 my_ctrl.py"`), or `"(started by hand)"`.
    pub fn describe(&self) -> String {
        if self.command.is_empty() {
            "(started by hand)".into()
        } else {
            self.command.join(" ")
        }
    }
}

/// The monitor's validated options.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct MonitorConfig {
    /// Where the live Foxglove server listens (None: off).
    pub foxglove: Option<std::net::SocketAddr>,
    /// The extra web origins allowed (lower case, as a browser writes them).
    pub foxglove_origins: Vec<String>,
    /// Whether live parameter changes are accepted (`monitor.control`).
    pub control: ControlPolicyName,
    /// Who may change live parameters from Foxglove (`monitor.foxglove_control`).
    pub foxglove_control: FoxgloveControlName,
}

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
            PlantBackend::Simulation => self.realtime.wake_lead_ns,
            PlantBackend::Hardware => 0,
        }
    }

    /// The controller's nominal cycle, ns: `controller.period_s` on its own deadlines; the
    /// sample period (`plant.sensor_period_s`: the simulated plant's, or the device's rate)
    /// when each state sample paces the step (`controller.trigger = "sample"`).
    pub fn controller_cycle_ns(&self) -> TimeNs {
        match self.realtime.trigger {
            TriggerName::Clock => self.period_ns,
            TriggerName::Sample => self.realtime.sensor_period_ns,
        }
    }

    /// The controller of this scenario for `design`, its target time 0 at `start_ns`: the law
    /// of `controller.law`, with the measured delay when `controller.delay = "measured"`. The
    /// lockstep simulation and the controller process build theirs here.
    pub fn controller(&self, design: Design, start_ns: TimeNs) -> Controller {
        let controller = match self.control_law {
            Some(law) => law.controller(design, self.law, start_ns),
            None => Controller::new(design, self.law, start_ns),
        };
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
}
