//! Live parameter changes in lockstep: a run's changes (`twip-rig param set`) applied to the
//! lockstep controller at the same instants, so the rig's twin (report.md) and a re-simulation
//! run the controller the rig ran.

use crate::sim::{self, LockstepLaw, SimRun};
use twip_config::{Scenario, live};
use twip_controller::{ControlLaw, ControlOutput, Controller, Design, DesignParams, LawOptions, Measurement, PidGains};
use twip_shared_types::TimeNs;

/// One change as a run recorded it: when it took effect (ns since the motion start), the key,
/// the new value (TOML).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TimedChange {
    /// When it took effect, ns since the motion start.
    pub at_ns: TimeNs,
    /// The dotted key.
    pub key: String,
    /// The value from then on, TOML.
    pub value: String,
}

/// A change ready to install at a step.
struct Ready {
    at_ns: TimeNs,
    /// `None`: the change keeps the design in use (as the rig's loop does).
    design: Option<Box<Design>>,
    options: LawOptions,
    pid_gains: Option<PidGains>,
}

/// The scenario's controller with its changes installed as the run installed them: before the
/// first step at or after each change's period boundary (the rig's loop installs a change at the
/// cycle after it is ready; its instant, the cycle's wake-up, lies in that period).
struct Retuned {
    controller: Controller,
    ready: Vec<Ready>,
    next: usize,
    period_ns: TimeNs,
}

impl LockstepLaw for Retuned {
    fn step(&mut self, measurement: &Measurement, now_ns: TimeNs) -> ControlOutput {
        while let Some(change) = self.ready.get_mut(self.next)
            && now_ns >= change.at_ns - change.at_ns % self.period_ns
        {
            match change.design.take() {
                Some(design) => drop(self.controller.retune(design, change.options, change.pid_gains)),
                None => self.controller.retune_law(change.options, change.pid_gains),
            }
            self.next += 1;
        }
        self.controller.step(measurement, now_ns)
    }

    fn observe_acting(&mut self, issued_ns: TimeNs, acting_ns: TimeNs) {
        self.controller.observe_acting(issued_ns, acting_ns);
    }

    fn at_cycle_boundary(&mut self, base: &DesignParams) {
        sim::redesign_in_lockstep(&mut self.controller, base);
    }
}

/// Runs `scenario` in lockstep with `changes` applied at their instants (each validated as the
/// rig validated it, on top of the ones before). An invalid change is an error naming it.
pub fn run_with_changes(scenario: &Scenario, changes: &[TimedChange]) -> Result<SimRun, String> {
    let mut current = scenario.clone();
    let mut ready = Vec::with_capacity(changes.len());
    for c in changes {
        current = live::changed(&current, &c.key, &c.value).map_err(|e| format!("change of {}: {e}", c.key))?;
        let design = match live::is_design_key(&c.key) {
            true => Some(Box::new(
                Design::new(current.design).map_err(|e| format!("change of {}: {e}", c.key))?,
            )),
            false => None,
        };
        ready.push(Ready {
            at_ns: c.at_ns,
            design,
            options: current.law,
            pid_gains: match current.control_law {
                Some(ControlLaw::Pid(g)) => Some(g),
                _ => None,
            },
        });
    }
    let design = Design::new(scenario.design).map_err(|e| e.to_string())?;
    let mut law = Retuned {
        controller: scenario.controller(design, 0),
        ready,
        next: 0,
        period_ns: scenario.period_ns.max(1),
    };
    sim::run_with(scenario, &mut law).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario() -> Scenario {
        Scenario::paper().with_overrides(&["rig.duration_s=1".into()]).unwrap()
    }

    #[test]
    fn no_change_is_the_plain_run_and_a_change_at_zero_is_the_changed_run() {
        let s = scenario();
        let plain = sim::run(&s).unwrap();
        assert_eq!(run_with_changes(&s, &[]).unwrap().summary, plain.summary);
        let change = TimedChange {
            at_ns: 0,
            key: "controller.switching".into(),
            value: "false".into(),
        };
        let off = s.with_overrides(&["controller.switching=false".into()]).unwrap();
        let live = run_with_changes(&s, &[change]).unwrap();
        // From the first step on the controller runs without u1, as a run configured so.
        let configured = sim::run(&off).unwrap();
        assert_eq!(
            live.rows.iter().map(|r| r.u1).collect::<Vec<_>>(),
            vec![0.0; live.rows.len()]
        );
        assert_eq!(live.rows[1].u0, configured.rows[1].u0);
    }

    #[test]
    fn a_change_acts_from_its_period_on_and_an_invalid_one_is_named() {
        let s = scenario();
        let plain = sim::run(&s).unwrap();
        let change = TimedChange {
            at_ns: 300_400_000, // in the period that starts at 300 ms
            key: "controller.q".into(),
            value: "[800, 10, 10, 10]".into(),
        };
        let live = run_with_changes(&s, &[change]).unwrap();
        assert_eq!(live.rows[299].u, plain.rows[299].u);
        assert_ne!(live.rows[300].u0, plain.rows[300].u0);
        let bad = TimedChange {
            at_ns: 0,
            key: "plant.input_delay_s".into(),
            value: "0.02".into(),
        };
        let e = run_with_changes(&s, &[bad]).unwrap_err();
        assert!(
            e.contains("plant.input_delay_s") && e.contains("not a live parameter"),
            "{e}"
        );
    }
}
