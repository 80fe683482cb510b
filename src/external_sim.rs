//! `twip-rig sim` with `controller.law = "external"`: the user's controller in lockstep.
//!
//! The simulated clock hands the client each state and waits for its command (at most
//! `controller.external.lockstep_timeout_s` of real time per step), so the evaluation is
//! deterministic and as fast as the client answers. The client runs in a rig of its own name
//! (`<rig.name>-sim<pid>`), so a real-time rig of the same name is never disturbed.

use std::collections::VecDeque;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};
use twip_common::exit::RigExit;
use twip_common::transport::{RigNode, remove_rig_files};
use twip_config::Scenario;
use twip_controller::{ControlOutput, DesignParams, Measurement, StepStatus};
use twip_controller_service::external::{ExternalLaw, Reply, StateIn};
use twip_lockstep::sim::{self, LockstepLaw, SimRun};
use twip_shared_types::{TimeNs, ns_to_seconds};

/// The external controller as a [`LockstepLaw`].
struct LockstepExternal {
    law: ExternalLaw,
    wait: Duration,
    timeout_ns: TimeNs,
    delay_ns: TimeNs,
    /// Commands issued and not yet acting, oldest first: (stamp, torque).
    in_flight: VecDeque<(TimeNs, f64)>,
    /// The newest command acting: (stamp, since, torque).
    acting: (TimeNs, TimeNs, f64),
    /// The torque of the last accepted command (held when a step gets none).
    held_nm: f64,
    last_accepted_ns: TimeNs,
    missed: u64,
    steps: u64,
    /// A step got no answer at all within the real-time bound.
    silent: bool,
    /// Why the law halted: the outcome and the message.
    halted: Option<(RigExit, String)>,
}

impl LockstepLaw for LockstepExternal {
    fn step(&mut self, measurement: &Measurement, now_ns: TimeNs) -> ControlOutput {
        let input = StateIn {
            sampled_ns: measurement.sampled_ns,
            state: measurement.state,
            applied_torque_nm: self.acting.2,
            acting: (self.acting.0, self.acting.1),
        };
        let until = Instant::now() + self.wait;
        let reply = self
            .law
            .exchange(&input, now_ns, now_ns, || now_ns, || Instant::now() >= until, true);
        self.steps += 1;
        let torque_nm = match reply {
            Reply::Accepted { torque_nm, .. } => {
                self.last_accepted_ns = now_ns;
                torque_nm
            }
            Reply::Rejected => {
                self.missed += 1;
                self.held_nm
            }
            Reply::Missed => {
                self.missed += 1;
                self.silent = true;
                self.held_nm
            }
        };
        // No answer within the real-time bound, or none accepted for timeout_s of simulated
        // time: the client is silent (or gone).
        let starved = now_ns.saturating_sub(self.last_accepted_ns) > self.timeout_ns;
        if self.silent || starved || self.law.client_exited().is_some() {
            let name = self.law.describe();
            self.halted = Some(match self.law.client_exited() {
                Some(status) => (
                    RigExit::ExternalFailed,
                    format!("the external controller `{name}` exited ({status})"),
                ),
                None if self.silent => (
                    RigExit::ExternalSilent,
                    format!(
                        "the external controller `{name}` is silent at t = {:.3} s: no answer within \
                         controller.external.lockstep_timeout_s = {:.1} s",
                        ns_to_seconds(now_ns),
                        self.wait.as_secs_f64()
                    ),
                ),
                None => (
                    RigExit::ExternalRejected,
                    format!(
                        "the external controller `{name}` sent no acceptable command for \
                         controller.external.timeout_s = {:.3} s up to t = {:.3} s (rejected: {})",
                        ns_to_seconds(self.timeout_ns),
                        ns_to_seconds(now_ns),
                        self.law.check.rejected.describe()
                    ),
                ),
            });
        }
        self.held_nm = torque_nm;
        self.in_flight.push_back((now_ns, torque_nm));
        ControlOutput {
            issued_ns: now_ns,
            acts_at_ns: now_ns + self.delay_ns,
            u0: torque_nm,
            u1: 0.0,
            torque_nm,
            saturated: false,
            slew_limited: false,
            s: 0.0,
            error_used: [0.0; 4],
            horizon_ns: 0,
            status: StepStatus::Ok,
        }
    }

    fn observe_acting(&mut self, issued_ns: TimeNs, acting_ns: TimeNs) {
        while let Some(&(stamp, torque)) = self.in_flight.front() {
            if stamp > issued_ns {
                break;
            }
            self.in_flight.pop_front();
            if stamp == issued_ns {
                self.acting = (issued_ns, acting_ns, torque);
            }
        }
    }

    fn at_cycle_boundary(&mut self, _: &DesignParams) {}

    fn halted(&self) -> bool {
        self.halted.is_some()
    }
}

/// Runs `scenario` in lockstep with its external controller; the run and the outcome the
/// external controller's part gives it (`None`: it did its part). A client that cannot start,
/// exits or never connects is no run: [`RigExit::ExternalFailed`], the message logged.
pub fn run(scenario: &Scenario) -> anyhow::Result<(Option<SimRun>, Option<RigExit>)> {
    let Some(config) = scenario.external.as_ref() else {
        anyhow::bail!("controller.law is not \"external\"");
    };
    let rig_name = sim_rig_name(&scenario.realtime.rig_name);
    let result = (|| {
        let node = RigNode::observer(&rig_name, "sim")?;
        let started = ExternalLaw::start(&node, scenario, config).map_err(|e| format!("{e:#}"));
        let law = match started.and_then(|mut law| {
            law.wait_connected(scenario.realtime.connect_timeout_ns, &AtomicBool::new(false))
                .map(|()| law)
        }) {
            Ok(law) => law,
            Err(message) => {
                tracing::error!("sim: {message}");
                return Ok((None, Some(RigExit::ExternalFailed)));
            }
        };
        let mut external = LockstepExternal {
            law,
            wait: Duration::from_nanos(config.lockstep_timeout_ns),
            timeout_ns: config.timeout_ns,
            delay_ns: twip_shared_types::seconds_to_ns(scenario.file.controller.design_delay_s),
            in_flight: VecDeque::new(),
            acting: (0, 0, 0.0),
            held_nm: 0.0,
            last_accepted_ns: 0,
            missed: 0,
            steps: 0,
            silent: false,
            halted: None,
        };
        let run = sim::run_with(scenario, &mut external)?;
        external.law.finish();
        let outcome = match &external.halted {
            Some((outcome, why)) => {
                tracing::error!("sim: {why}");
                Some(*outcome)
            }
            None => external.law.verdict(external.missed, external.steps),
        };
        drop(external);
        drop(node);
        Ok((Some(run), outcome))
    })();
    remove_rig_files(&rig_name);
    result
}

/// The lockstep run's own rig name: `<rig>-sim<pid>`, shortened to fit the name limit and its
/// event listeners' socket paths here.
fn sim_rig_name(rig: &str) -> String {
    let suffix = format!("-sim{}", std::process::id());
    let limit = twip_config::RIG_NAME_MAX_LEN.min(twip_common::shm::max_event_rig_name_len());
    let keep = limit.saturating_sub(suffix.len());
    format!("{}{suffix}", &rig[..rig.len().min(keep)])
}
