//! `controller.law = "external"`: the user's controller process in the loop, behind the checks of
//! this process, which keeps the controller role.
//!
//! [`ExternalLaw`] starts the client (or waits for one started by hand), hands it one
//! [`ExternalState`] per step and passes on only a command that [`CommandCheck`] accepts. The
//! real-time loop ([`crate::cycle`]) waits for the reply until the state's deadline; the lockstep
//! simulation (`twip-rig sim`) waits for it on the simulated clock, bounded in real time.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use twip_common::exit::RigExit;
use twip_common::external::{ExternalPorts, ExternalProcess, Session};
use twip_common::transport::RigNode;
use twip_config::{ExternalConfig, Scenario};
use twip_controller::BackAndForthTarget;
use twip_controller::external::{CommandCheck, Rejection};
use twip_runtime::monotonic_now_ns;
use twip_shared_types::external::{EXTERNAL_ABI_VERSION, EXTERNAL_LAST, ExternalState};
use twip_shared_types::{TimeNs, ns_to_seconds, seconds_to_ns};

/// Longest single sleep while waiting for a reply, ns: a client that does not notify is seen
/// this late at worst.
const REPLY_POLL_NS: u64 = 50_000;

/// What one state sample brings to the external controller.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StateIn {
    /// When it was sampled, ns.
    pub sampled_ns: TimeNs,
    /// X.
    pub state: [f64; 4],
    /// The torque acting at `sampled_ns`, N·m.
    pub applied_torque_nm: f64,
    /// The newest command that started acting, and when (0, 0 while none has).
    pub acting: (TimeNs, TimeNs),
}

/// How one exchange went.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Reply {
    /// A command passed the checks: its torque and when it came (on the clock of the exchange).
    Accepted {
        /// N·m.
        torque_nm: f64,
        /// When it was received.
        received_ns: TimeNs,
    },
    /// None passed before the deadline.
    Missed,
    /// Lockstep: the first answer to the state was rejected (counted); no other is waited for.
    Rejected,
}

/// The external controller: its process, its ports, and the check of its commands.
pub struct ExternalLaw {
    ports: ExternalPorts,
    process: Option<ExternalProcess>,
    session: Session,
    /// The checks and their counts.
    pub check: CommandCheck,
    config: ExternalConfig,
    seq: u64,
    target: BackAndForthTarget,
    torque_limit_nm: f64,
    period_ns: TimeNs,
    design_delay_ns: TimeNs,
    motion_start_ns: TimeNs,
    /// Commands from a process other than the client (rejected, never used).
    pub foreign: u64,
    /// A foreign publisher showed up for the first time since the last look.
    pub foreign_first: bool,
}

impl ExternalLaw {
    /// Opens the external services on `node`, makes the session and starts the client (or, with
    /// an empty command, writes its environment for a start by hand).
    pub fn start(node: &RigNode, scenario: &Scenario, config: &ExternalConfig) -> anyhow::Result<Self> {
        let session = Session::create(node.rig_name())?;
        let mut ports = ExternalPorts::open(node, None)?;
        let process = if config.command.is_empty() {
            let env_path = scenario.out_dir.join("external.env");
            if let Err(e) =
                std::fs::create_dir_all(&scenario.out_dir).and_then(|()| std::fs::write(&env_path, session.env_lines()))
            {
                tracing::warn!("cannot write {}: {e}", env_path.display());
            }
            tracing::warn!(
                "controller.law = \"external\" with no command: start your controller with this environment \
                 (also in {}):\n{}",
                env_path.display(),
                session.env_lines()
            );
            None
        } else {
            let process = ExternalProcess::spawn(&config.command, &session)?;
            ports.set_client_pid(process.pid());
            Some(process)
        };
        Ok(Self {
            ports,
            process,
            check: CommandCheck::new(session.token),
            session,
            config: config.clone(),
            seq: 0,
            target: scenario.design.target,
            torque_limit_nm: scenario.law.torque_limit_nm,
            period_ns: scenario.period_ns,
            design_delay_ns: seconds_to_ns(scenario.file.controller.design_delay_s),
            motion_start_ns: 0,
            foreign: 0,
            foreign_first: false,
        })
    }

    /// The command as one line, for messages.
    pub fn describe(&self) -> String {
        self.config.describe()
    }

    /// The session's rig name.
    pub fn rig_name(&self) -> &str {
        &self.session.rig_name
    }

    /// Waits up to `timeout_ns` for the client to connect; the error says what happened to it.
    pub fn wait_connected(&mut self, timeout_ns: TimeNs, stop: &AtomicBool) -> Result<(), String> {
        let begun = monotonic_now_ns();
        loop {
            if let Some(status) = self.process.as_mut().and_then(ExternalProcess::exited) {
                return Err(format!(
                    "the external controller `{}` exited ({status}) before it connected",
                    self.describe()
                ));
            }
            if self.ports.client_connected() {
                self.ports.connect();
                tracing::info!("external controller `{}` connected", self.describe());
                return Ok(());
            }
            if stop.load(Ordering::Relaxed) {
                return Err("stopped while waiting for the external controller".into());
            }
            if monotonic_now_ns() - begun > timeout_ns {
                let names = twip_shared_types::external::ExternalServices::for_rig(self.rig_name());
                return Err(format!(
                    "the external controller `{}` did not connect within {:.1} s (rig.connect_timeout_s): it must \
                     subscribe to {} and publish on {}",
                    self.describe(),
                    ns_to_seconds(timeout_ns),
                    names.state,
                    names.command,
                ));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// The motion's t = 0 (states carry it).
    pub fn set_motion_start(&mut self, start_ns: TimeNs) {
        self.motion_start_ns = start_ns;
    }

    /// How the client exited, if it has.
    pub fn client_exited(&mut self) -> Option<std::process::ExitStatus> {
        self.process.as_mut().and_then(ExternalProcess::exited)
    }

    /// One exchange: `input` goes out stamped `issued_ns`, due back by `deadline_ns` on the
    /// clock `now`; the wait for it ends at `now() >= wait_until_ns` (the deadline in a real-time
    /// run; a bound on real time in lockstep, where `now` is the simulated clock and stands still).
    /// With `first_answer_only` (lockstep) the exchange ends with the first answer to the state,
    /// accepted or not; in real time a valid answer may follow a rejected one until the deadline.
    pub fn exchange(
        &mut self,
        input: &StateIn,
        issued_ns: TimeNs,
        deadline_ns: TimeNs,
        now: impl Fn() -> TimeNs,
        wait_until: impl Fn() -> bool,
        first_answer_only: bool,
    ) -> Reply {
        // Answers to the previous state that came after its wait: judged against it (late).
        self.collect(&now, false);
        let t_s = ns_to_seconds(input.sampled_ns.saturating_sub(self.motion_start_ns));
        let target = self.target.state_at(t_s);
        let state = ExternalState {
            abi_version: EXTERNAL_ABI_VERSION,
            flags: 0,
            seq: self.seq,
            sampled_ns: input.sampled_ns,
            issued_ns,
            deadline_ns,
            motion_start_ns: self.motion_start_ns,
            state: input.state,
            target: [target[0], target[1], target[2], target[3]],
            applied_torque_nm: input.applied_torque_nm,
            acting_issued_ns: input.acting.0,
            acting_since_ns: input.acting.1,
            torque_limit_nm: self.torque_limit_nm,
            period_ns: self.period_ns,
            design_delay_ns: self.design_delay_ns,
        };
        self.seq += 1;
        self.check.sent(&state);
        self.ports.send(state);
        loop {
            if let Some(reply) = self.collect(&now, first_answer_only) {
                return reply;
            }
            if wait_until() {
                return Reply::Missed;
            }
            if !self.ports.wait(REPLY_POLL_NS) {
                std::hint::spin_loop();
            }
        }
    }

    /// Judges every command received; the first accepted one (or, with `first_answer_only`,
    /// the first answer to the newest state, rejected or not).
    fn collect(&mut self, now: &impl Fn() -> TimeNs, first_answer_only: bool) -> Option<Reply> {
        let mut reply = None;
        let newest = self.seq.wrapping_sub(1);
        let check = &mut self.check;
        let mut foreign_first = false;
        self.ports.drain(
            |command| {
                let received_ns = now();
                match check.judge(&command, received_ns) {
                    Ok(torque_nm) if reply.is_none() => {
                        reply = Some(Reply::Accepted { torque_nm, received_ns });
                    }
                    Ok(_) => {}
                    Err(why) => {
                        log_rejection(why, &command);
                        if first_answer_only && command.state_seq == newest && reply.is_none() {
                            reply = Some(Reply::Rejected);
                        }
                    }
                }
            },
            |first| foreign_first |= first,
        );
        self.foreign = self.ports.foreign();
        self.foreign_first |= foreign_first;
        reply
    }

    /// Sends the last state (flag [`EXTERNAL_LAST`]) and ends the client: a second to exit on
    /// its own, then SIGTERM.
    pub fn finish(&mut self) {
        self.ports.send(ExternalState {
            abi_version: EXTERNAL_ABI_VERSION,
            flags: EXTERNAL_LAST,
            seq: self.seq,
            ..ExternalState::default()
        });
        if let Some(process) = self.process.as_mut() {
            match process.finish(Duration::from_secs(1)) {
                Some(status) => tracing::info!("external controller `{}` {status}", process.command),
                None => tracing::warn!("external controller `{}` did not exit", process.command),
            }
        }
    }

    /// The verdict on the run's commands: [`RigExit::ExternalRejected`] when more of `periods`
    /// than `max_bad_fraction` got no command, with the counts logged.
    pub fn verdict(&self, missed: u64, periods: u64) -> Option<RigExit> {
        let allowed = self.config.max_bad_fraction * periods as f64;
        let counts = &self.check.rejected;
        let summary = format!(
            "external controller `{}`: {} commands accepted, late commands: {} of {periods}, rejected as invalid: \
             {}{}, from another process: {}",
            self.describe(),
            self.check.accepted,
            counts.late(),
            counts.invalid(),
            counts.describe_invalid(),
            self.foreign,
        );
        if missed as f64 > allowed {
            tracing::error!(
                "{summary}; {missed} periods without a command exceed controller.external.max_bad_fraction = {}",
                self.config.max_bad_fraction
            );
            return Some(RigExit::ExternalRejected);
        }
        tracing::info!("{summary}");
        None
    }

    /// No command passed for `controller.external.timeout_s` since `last_ns`, over at least as
    /// many states sent (`missed_in_row`) as the timeout has periods: a stall of the rig's own
    /// loop, which sent no state meanwhile, is not the client's silence.
    pub fn silent(&self, last_ns: TimeNs, now_ns: TimeNs, missed_in_row: u64) -> bool {
        now_ns.saturating_sub(last_ns) > self.config.timeout_ns
            && missed_in_row >= (self.config.timeout_ns / self.period_ns.max(1)).max(1)
    }
}

/// Logs a rejected command at debug level: the counts by reason reach the verdict.
fn log_rejection(why: Rejection, command: &twip_shared_types::external::ExternalCommand) {
    tracing::debug!("external command rejected ({}): {command:?}", why.name());
}
