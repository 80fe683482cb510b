//! [`Trace`]: what a recorded run gives the fit: the states as sampled and the controller's
//! commands with their stamps, nothing of what the plant reported about their acting.

use crate::IdentifyError;
use twip_lockstep::sim::SimRun;
use twip_shared_types::{TimeNs, seconds_to_ns};

/// One recorded state sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TracedState {
    /// When it was sampled, ns (the rig's clock).
    pub sampled_ns: TimeNs,
    /// X = [φ, φ̇, x, ẋ] as recorded (the bridge's estimate on hardware).
    pub state: [f64; 4],
}

/// One command of the controller.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TracedCommand {
    /// The controller's stamp: when it computed the command, ns.
    pub issued_ns: TimeNs,
    /// The commanded motor torque, N·m.
    pub torque_nm: f64,
}

/// A recorded run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trace {
    /// The motion start (time 0 of ω(t), of a push and of the target), ns.
    pub motion_start_ns: TimeNs,
    /// The state samples, in time order.
    pub states: Vec<TracedState>,
    /// The commands, in stamp order.
    pub commands: Vec<TracedCommand>,
}

impl Trace {
    /// The trace a lockstep run leaves (its motion starts at 0): a state per control step and
    /// at the end, a command per control step stamped at the step's instant.
    pub fn from_run(run: &SimRun) -> Self {
        let states: Vec<TracedState> = run
            .rows
            .iter()
            .map(|r| TracedState {
                sampled_ns: seconds_to_ns(r.t_s),
                state: r.state,
            })
            .collect();
        let steps = run.rows.len().saturating_sub(1);
        let commands = run.rows[..steps]
            .iter()
            .map(|r| TracedCommand {
                issued_ns: seconds_to_ns(r.t_s),
                torque_nm: r.u,
            })
            .collect();
        Self {
            motion_start_ns: 0,
            states,
            commands,
        }
    }

    /// The samples from the motion start on.
    pub fn moving_states(&self) -> &[TracedState] {
        let first = self.states.partition_point(|s| s.sampled_ns < self.motion_start_ns);
        &self.states[first..]
    }

    /// The span of the samples from the motion start on, s.
    pub fn span_s(&self) -> f64 {
        match self.moving_states() {
            [first, .., last] => (last.sampled_ns - first.sampled_ns) as f64 * 1e-9,
            _ => 0.0,
        }
    }

    /// Checks order and finiteness; the errors name the first bad sample or command.
    pub fn check(&self) -> Result<(), IdentifyError> {
        if self.moving_states().is_empty() {
            return Err(IdentifyError::NoStates);
        }
        if self.commands.is_empty() {
            return Err(IdentifyError::NoCommands);
        }
        for (i, w) in self.states.windows(2).enumerate() {
            if w[1].sampled_ns <= w[0].sampled_ns {
                return Err(IdentifyError::Unordered {
                    what: "state sample",
                    index: i + 1,
                });
            }
        }
        for (i, w) in self.commands.windows(2).enumerate() {
            if w[1].issued_ns < w[0].issued_ns {
                return Err(IdentifyError::Unordered {
                    what: "command",
                    index: i + 1,
                });
            }
        }
        if let Some(i) = self.states.iter().position(|s| s.state.iter().any(|v| !v.is_finite())) {
            return Err(IdentifyError::NonFinite {
                what: "state sample",
                index: i,
            });
        }
        if let Some(i) = self.commands.iter().position(|c| !c.torque_nm.is_finite()) {
            return Err(IdentifyError::NonFinite {
                what: "command",
                index: i,
            });
        }
        Ok(())
    }
}
