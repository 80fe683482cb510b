//! The launcher's verdict on a run: which service failed, how, when, and what followed.
//!
//! Pure: [`judge`] takes what the launcher observed (each child's exit and stalls, the events
//! every service published, a Ctrl-C) and names the root cause as the earliest fault, so that a
//! fall caused by a frozen controller is blamed on the controller and not on the plant that
//! reported it. The result goes into `summary.json`, `report.md` and the launcher's last lines.
//!
//! A service that exits with [`STOPPED_EXIT_CODE`] was asked to stop (SIGINT or SIGTERM). Ctrl-C
//! in a terminal sends SIGINT to the whole foreground process group, so the children often exit
//! before the launcher's own handler has run: such an exit is the user's stop, whichever the
//! launcher sees first, not a failure (unless the fault schedule sent that signal).

use serde::Serialize;
use twip_common::exit::RigExit;
use twip_config::faults::FaultRow;
use twip_shared_types::payload::{EventKind, RigEvent, Role};
use twip_shared_types::{TimeNs, ns_to_seconds};

/// Stalls shorter than this stay in `events.csv` but out of the verdict's timeline, s.
const TIMELINE_STALL_S: f64 = 0.025;

/// How far apart a service's stall and the silence a peer saw may begin and still be one fault.
const STALL_MATCH_NS: TimeNs = 100_000_000;

/// The exit code of every service that stopped on request (SIGINT or SIGTERM).
pub const STOPPED_EXIT_CODE: i32 = RigExit::Stopped as i32;

/// The run's outcome: the launcher's verdict, and through [`LaunchOutcome::exit`] its exit code.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LaunchOutcome {
    /// Every service finished normally.
    Completed,
    /// The pendulum fell, with every service healthy.
    Fell,
    /// A service died, stalled, went silent or could not record.
    ServiceFailed,
    /// More control periods without a fresh command than `rig.max_deadline_miss_fraction`.
    DeadlineBudgetExceeded,
    /// A process that does not hold a role published on the rig's streams (rejected, never
    /// applied): the run was not under its own control alone.
    ForeignPublisher,
    /// Stopped by Ctrl-C / SIGTERM; the run folder is complete up to that point.
    Interrupted,
    /// An operator stopped the run (`twip-rig stop`); zero torque, the run folder is complete.
    OperatorStop,
    /// An operator's emergency stop (`twip-rig stop --estop`); zero torque at once.
    EmergencyStop,
}

impl LaunchOutcome {
    /// The launcher's exit code.
    pub fn exit(self) -> RigExit {
        match self {
            Self::Completed => RigExit::Finished,
            Self::Fell => RigExit::Fell,
            Self::ServiceFailed => RigExit::ServiceFailed,
            Self::DeadlineBudgetExceeded => RigExit::DeadlineBudgetExceeded,
            Self::ForeignPublisher => RigExit::ForeignPublisher,
            Self::Interrupted => RigExit::Stopped,
            Self::OperatorStop => RigExit::OperatorStop,
            Self::EmergencyStop => RigExit::EmergencyStop,
        }
    }

    /// Snake-case name, as in `summary.json`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Completed => "completed",
            Self::Fell => "fell",
            Self::ServiceFailed => "service_failed",
            Self::DeadlineBudgetExceeded => "deadline_budget_exceeded",
            Self::ForeignPublisher => "foreign_publisher",
            Self::Interrupted => "interrupted",
            Self::OperatorStop => "operator_stop",
            Self::EmergencyStop => "emergency_stop",
        }
    }
}

/// How a child process ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Exit {
    /// It exited with this code.
    Code(i32),
    /// A signal killed it.
    Signal(i32),
}

/// What the launcher saw of one service.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServiceObservation {
    /// The service.
    pub role: Role,
    /// How and when (launcher clock, CLOCK_MONOTONIC ns) it ended, if it did.
    pub exit: Option<(Exit, TimeNs)>,
    /// Its heartbeat stopped while it was alive: (last heartbeat, when the launcher noticed,
    /// the process state letter from `/proc/<pid>/stat` then, e.g. `T` for stopped).
    pub stall: Option<(TimeNs, TimeNs, Option<char>)>,
    /// The error a service reported about itself (the monitor's recording error).
    pub error: Option<String>,
}

impl ServiceObservation {
    /// A service seen running, nothing else yet.
    pub fn new(role: Role) -> Self {
        Self {
            role,
            exit: None,
            stall: None,
            error: None,
        }
    }

    /// When it exited with [`STOPPED_EXIT_CODE`]: it was asked to stop.
    pub fn stopped_on_request(&self) -> Option<TimeNs> {
        match self.exit {
            Some((Exit::Code(STOPPED_EXIT_CODE), t)) => Some(t),
            _ => None,
        }
    }

    /// Its exit code by name, when it exited with one a rig process returns.
    pub fn exit_code(&self) -> Option<RigExit> {
        match self.exit {
            Some((Exit::Code(c), _)) => RigExit::from_code(c),
            _ => None,
        }
    }

    /// True when its exit is a normal end (a fall is a result, a missed budget a verdict of
    /// its own, not a failure).
    pub fn exited_normally(&self) -> bool {
        self.exit.is_none()
            || matches!(
                (self.role, self.exit_code()),
                (_, Some(RigExit::Finished))
                    | (
                        Role::Plant,
                        Some(RigExit::Fell | RigExit::OperatorStop | RigExit::EmergencyStop)
                    )
                    | (Role::Controller, Some(RigExit::DeadlineBudgetExceeded))
            )
    }
}

/// Everything [`judge`] decides on.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Observations {
    /// Plant, controller and monitor.
    pub services: Vec<ServiceObservation>,
    /// The events of every service, as received (origin-checked).
    pub events: Vec<RigEvent>,
    /// When the user interrupted (Ctrl-C / SIGTERM to the launcher).
    pub interrupted_at_ns: Option<TimeNs>,
    /// The signals the fault schedule's `kill` faults sent: (service, signal, when). A service
    /// stopped by one of them failed by the schedule's design; it was not the user's stop.
    pub signalled: Vec<(Role, i32, TimeNs)>,
    /// The run did not end in time and was stopped.
    pub timed_out_at_ns: Option<TimeNs>,
    /// The scenario's fault schedule.
    pub faults: Vec<FaultRow>,
}

/// The verdict's root cause.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Failure {
    /// The service at fault (`plant`, `controller`, `monitor`) or `rig` for a foreign publisher.
    pub service: &'static str,
    /// `died`, `stalled`, `silent`, `recording_failed`, `deadline_budget`, `foreign_publisher`,
    /// `timed_out`.
    pub how: &'static str,
    /// In words, with the exit status, signal, OS error or figures.
    pub detail: String,
    /// When, s since the motion started (null when it never started or is unknown).
    pub at_s: Option<f64>,
}

/// One thing that followed (or preceded) the failure.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Moment {
    /// s since the motion started.
    pub at_s: f64,
    /// The service that reported it.
    pub service: &'static str,
    /// What happened, e.g. `safe state: zero torque latched`.
    pub what: String,
}

/// The launcher's verdict, as written to `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Verdict {
    /// The run's outcome; the launcher's exit code.
    pub outcome: LaunchOutcome,
    /// The launcher's exit code.
    pub exit_code: u8,
    /// The root cause, when a service failed.
    pub failure: Option<Failure>,
    /// The safety-relevant events of the run, in time order.
    pub timeline: Vec<Moment>,
    /// Each fault of the schedule: injected, detected, safe state, outcome.
    pub faults: Vec<FaultReport>,
}

/// What became of one fault of the schedule.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FaultReport {
    /// Index in `[[faults]]`.
    pub index: usize,
    /// Its kind.
    pub kind: &'static str,
    /// When its injector announced it, s since the motion started.
    pub injected_at_s: Option<f64>,
    /// The first detection after it (a watchdog, a rejection, a stall or frozen-sensor report, a
    /// process exit), s.
    pub detected_at_s: Option<f64>,
    /// What detected it.
    pub detected_by: Option<String>,
    /// The first safe state after it (zero torque latched, commanding stopped, the run stopped), s.
    pub safe_state_at_s: Option<f64>,
    /// `absorbed` (nothing tripped), `detected`, `safe_state`, or the run's outcome when it ended it.
    pub outcome: String,
}

impl Verdict {
    /// One line for the terminal: the cause and what followed.
    pub fn sentence(&self) -> String {
        let mut text = match &self.failure {
            Some(f) => format!(
                "{}: the {} {}{}",
                self.outcome.name(),
                f.service,
                f.detail,
                f.at_s.map(|t| format!(" at t = {t:.3} s")).unwrap_or_default()
            ),
            None => self.outcome.name().to_string(),
        };
        for m in self.timeline.iter().filter(|m| is_consequence(&m.what)) {
            text.push_str(&format!("; {} at t = {:.3} s ({})", m.what, m.at_s, m.service));
        }
        text
    }
}

/// The timeline's entry for the stop request an interrupted run ended by.
const STOP_REQUESTED: &str = "stop requested (SIGINT or SIGTERM)";

fn is_consequence(what: &str) -> bool {
    what.starts_with("safe state")
        || what.starts_with("the pendulum fell")
        || what.starts_with("stopped")
        || what == STOP_REQUESTED
        || what.starts_with("dry run")
        || what.starts_with("no-drive")
}

fn signal_name(signal: i32) -> String {
    let name = match signal {
        1 => "SIGHUP",
        2 => "SIGINT",
        6 => "SIGABRT",
        9 => "SIGKILL",
        11 => "SIGSEGV",
        15 => "SIGTERM",
        _ => return format!("signal {signal}"),
    };
    format!("signal {signal} ({name})")
}

/// ` (name)` of an exit code a rig process returns, else nothing.
fn code_name(code: i32) -> String {
    RigExit::from_code(code).map_or(String::new(), |e| format!(" ({})", e.name()))
}

fn source_name(e: &RigEvent) -> &'static str {
    Role::from_code(e.source).map_or("unknown", Role::name)
}

/// The two words of the bridge's `DisarmCause` events (the detail of its disarm), if it sent
/// them.
fn disarm_cause(events: &[RigEvent]) -> Option<[u64; 2]> {
    let words: Vec<u64> = events
        .iter()
        .filter(|e| EventKind::from_code(e.kind) == Some(EventKind::DisarmCause) && e.source == Role::Plant as u32)
        .map(|e| e.value as u64)
        .collect();
    match words.as_slice() {
        [.., a, b] => Some([*a, *b]),
        _ => None,
    }
}

/// Judges a run from what the launcher observed.
pub fn judge(obs: &Observations) -> Verdict {
    let judge = Judge::new(obs);
    let stop_request = judge.stop_request();
    let failure = judge.failure(stop_request);
    let timeline = judge.timeline(failure.is_none(), stop_request);
    let fell = judge.event_time(EventKind::Fell).is_some()
        || judge
            .service(Role::Plant)
            .is_some_and(|s| s.exit_code() == Some(RigExit::Fell));
    let operator = judge.operator_stop();
    let outcome = match &failure {
        // An operator's stop ends the run by intent: what it cut short is no failure.
        _ if operator == Some(EventKind::EmergencyStop) => LaunchOutcome::EmergencyStop,
        Some(f) if f.how == "foreign_publisher" => LaunchOutcome::ForeignPublisher,
        Some(f) if f.how == "deadline_budget" => LaunchOutcome::DeadlineBudgetExceeded,
        Some(_) => LaunchOutcome::ServiceFailed,
        None if operator.is_some() => LaunchOutcome::OperatorStop,
        None if stop_request.is_some() => LaunchOutcome::Interrupted,
        None if fell => LaunchOutcome::Fell,
        None => LaunchOutcome::Completed,
    };
    let faults = report_faults(obs, &|t| judge.at(t))
        .into_iter()
        .map(|mut f| {
            if f.outcome == "safe_state" || (f.outcome == "detected" && outcome != LaunchOutcome::Completed) {
                f.outcome = format!("{} ({})", f.outcome, outcome.name());
            }
            f
        })
        .collect();
    Verdict {
        outcome,
        exit_code: outcome.exit().code(),
        failure,
        timeline,
        faults,
    }
}

/// The observations with the motion start they are timed against.
struct Judge<'a> {
    obs: &'a Observations,
    /// The plant's `MotionStarted` instant.
    start: Option<TimeNs>,
}

impl<'a> Judge<'a> {
    fn new(obs: &'a Observations) -> Self {
        let start = obs
            .events
            .iter()
            .find(|e| EventKind::from_code(e.kind) == Some(EventKind::MotionStarted) && e.source == Role::Plant as u32)
            .map(|e| e.t_ns);
        Self { obs, start }
    }

    /// s since the motion started (negative before it).
    fn at(&self, t: TimeNs) -> Option<f64> {
        self.start
            .map(|s| ns_to_seconds(t.saturating_sub(s)) * if t >= s { 1.0 } else { -1.0 })
    }

    /// An operator's stop or e-stop the plant (or bridge) acted on, if one did (e-stop first).
    fn operator_stop(&self) -> Option<EventKind> {
        [EventKind::EmergencyStop, EventKind::StopRequested]
            .into_iter()
            .find(|k| self.event_time(*k).is_some_and(|(_, e)| e.source == Role::Plant as u32))
    }

    /// The first event of a kind.
    fn event_time(&self, kind: EventKind) -> Option<(TimeNs, &'a RigEvent)> {
        self.obs
            .events
            .iter()
            .filter(|e| EventKind::from_code(e.kind) == Some(kind))
            .map(|e| (e.t_ns, e))
            .min_by_key(|(t, _)| *t)
    }

    fn service(&self, role: Role) -> Option<&'a ServiceObservation> {
        self.obs.services.iter().find(|s| s.role == role)
    }

    /// The fault schedule's signal that stopped `s` by `t`, if one did.
    fn schedule_signal(&self, s: &ServiceObservation, t: TimeNs) -> Option<i32> {
        self.obs
            .signalled
            .iter()
            .find(|(r, _, at)| *r == s.role && *at <= t)
            .map(|(_, signal, _)| *signal)
    }

    /// A stop on request that the fault schedule's signal did not cause: the user's (or the
    /// launcher's own stop of the rest after a failure, which the failure precedes anyway).
    fn user_stop(&self, s: &ServiceObservation) -> Option<TimeNs> {
        s.stopped_on_request().filter(|&t| self.schedule_signal(s, t).is_none())
    }

    /// When a service stopped on request: its own `stopped` event, else its exit.
    fn stopped_at(&self, role: Role) -> Option<TimeNs> {
        let s = self.service(role)?;
        let exit = self.user_stop(s)?;
        let event = self
            .obs
            .events
            .iter()
            .filter(|e| EventKind::from_code(e.kind) == Some(EventKind::Stopped) && e.source == role as u32)
            .map(|e| e.t_ns)
            .min();
        Some(event.map_or(exit, |t| t.min(exit)))
    }

    /// The stop request the run ended by: whoever acted on it first, the launcher or a service.
    fn stop_request(&self) -> Option<(TimeNs, &'static str)> {
        self.obs
            .interrupted_at_ns
            .map(|t| (t, "launcher"))
            .into_iter()
            .chain(
                self.obs
                    .services
                    .iter()
                    .filter_map(|s| self.stopped_at(s.role).map(|t| (t, s.role.name()))),
            )
            .min_by_key(|(t, _)| *t)
    }

    /// Candidates for the root cause from what each process did: (when it began, failure).
    fn service_candidates(&self, candidates: &mut Vec<(TimeNs, Failure)>) {
        for s in &self.obs.services {
            if let Some(error) = &s.error {
                let t = s.exit.map_or(0, |(_, t)| t);
                candidates.push((
                    self.event_time(EventKind::RecordingFailed).map_or(t, |(t, _)| t),
                    Failure {
                        service: s.role.name(),
                        how: "recording_failed",
                        detail: format!("could not record: {error}"),
                        at_s: None,
                    },
                ));
                continue;
            }
            if let Some((began, noticed, state)) = s.stall
                && s.exit.is_none_or(|(_, t)| t > noticed)
            {
                let how = match state {
                    Some('T') | Some('t') => "was stopped (SIGSTOP or a debugger) and stalled".to_string(),
                    Some(c) => format!("stalled (heartbeat silent, process state {c})"),
                    None => "stalled (heartbeat silent)".to_string(),
                };
                candidates.push((
                    began,
                    Failure {
                        service: s.role.name(),
                        how: "stalled",
                        detail: how,
                        at_s: None,
                    },
                ));
            }
            if !s.exited_normally()
                && self.user_stop(s).is_none()
                && let Some((exit, t)) = s.exit
            {
                let detail = match (exit, self.schedule_signal(s, t)) {
                    (Exit::Signal(sig), _) => format!("process was killed by {}", signal_name(sig)),
                    (Exit::Code(c), Some(sig)) => {
                        format!(
                            "process stopped (exit code {c}) on the fault schedule's {}",
                            signal_name(sig)
                        )
                    }
                    (Exit::Code(c), None) => format!("process exited with code {c}{}", code_name(c)),
                };
                candidates.push((
                    t,
                    Failure {
                        service: s.role.name(),
                        how: "died",
                        detail,
                        at_s: None,
                    },
                ));
            }
        }
    }

    /// Candidates for the root cause from the events the services reported.
    fn event_candidates(&self, candidates: &mut Vec<(TimeNs, Failure)>) {
        // Silence seen by a peer: the fault began at the last sign of life the event names.
        if let Some((t, e)) = self.event_time(EventKind::ControllerLost) {
            let began = t.saturating_sub((e.value.max(0.0) * 1e9) as u64);
            candidates.push((
                began,
                Failure {
                    service: "controller",
                    how: "silent",
                    detail: format!(
                        "got no command through to the plant for {:.1} ms (plant.controller_timeout_s)",
                        1e3 * e.value.max(0.0)
                    ),
                    at_s: None,
                },
            ));
        }
        if let Some((t, e)) = self.event_time(EventKind::PlantLost) {
            let began = t.saturating_sub((e.value.max(0.0) * 1e9) as u64);
            candidates.push((
                began,
                Failure {
                    service: "plant",
                    how: "silent",
                    detail: format!(
                        "got no state through to the controller for {:.1} ms (controller.plant_timeout_s)",
                        1e3 * e.value.max(0.0)
                    ),
                    at_s: None,
                },
            ));
        }
        if let Some((t, e)) = self.event_time(EventKind::Disarmed) {
            candidates.push((
                t,
                Failure {
                    service: "plant",
                    how: "disarmed",
                    detail: format!(
                        "bridge disarmed the motors: {}",
                        twip_bridge::cause::describe(e.value as u32, disarm_cause(&self.obs.events))
                    ),
                    at_s: None,
                },
            ));
        }
        if let Some((t, e)) = self.event_time(EventKind::ExternalFault) {
            let code = RigExit::from_code(e.value as i32);
            let detail = match code {
                Some(RigExit::ExternalFailed) => {
                    "could not start, exited, or never connected (controller.external.command; the controller's \
                     log line says which)"
                }
                Some(RigExit::ExternalSilent) => {
                    "went silent: no accepted command for controller.external.timeout_s; zero torque, the run ended"
                }
                Some(RigExit::ExternalRejected) => {
                    "sent too many late or rejected commands (over controller.external.max_bad_fraction of the periods)"
                }
                _ => "failed",
            };
            candidates.push((
                t,
                Failure {
                    service: "external controller",
                    how: code.map_or("external_fault", RigExit::name),
                    detail: detail.into(),
                    at_s: None,
                },
            ));
        }
        if let Some((t, _)) = self.event_time(EventKind::FrozenSensor) {
            candidates.push((
                t,
                Failure {
                    service: "plant",
                    how: "frozen_sensor",
                    detail:
                        "sent the same state sample after sample (a frozen sensor); the controller stopped commanding"
                            .into(),
                    at_s: None,
                },
            ));
        }
        if let Some((t, e)) = self.event_time(EventKind::ForeignSample) {
            candidates.push((
                t,
                Failure {
                    service: "rig",
                    how: "foreign_publisher",
                    detail: format!(
                        "received samples from a process that holds no role (seen by the {}; rejected, never applied)",
                        source_name(e)
                    ),
                    at_s: None,
                },
            ));
        }
        if let Some((t, e)) = self.event_time(EventKind::DeadlineBudgetExceeded) {
            candidates.push((
                t,
                Failure {
                    service: "controller",
                    how: "deadline_budget",
                    detail: format!(
                        "left {:.2} % of the run's control periods without a fresh command (over \
                     rig.max_deadline_miss_fraction)",
                        100.0 * e.value
                    ),
                    at_s: None,
                },
            ));
        }
        if let Some(t) = self.obs.timed_out_at_ns {
            candidates.push((
                t,
                Failure {
                    service: "rig",
                    how: "timed_out",
                    detail: "did not end in time and was stopped".into(),
                    at_s: None,
                },
            ));
        }
    }

    /// The root cause: the earliest candidate before the stop request, a symptom replaced by
    /// its cause.
    fn failure(&self, stop_request: Option<(TimeNs, &'static str)>) -> Option<Failure> {
        let mut candidates: Vec<(TimeNs, Failure)> = Vec::new();
        self.service_candidates(&mut candidates);
        self.event_candidates(&mut candidates);
        // A fault that began after the stop request is a consequence of the stop, and so is the
        // silence of a service that stopped on request, which begins with its stop.
        if let Some((stop, _)) = stop_request {
            candidates.retain(|(t, _)| *t < stop);
        }
        candidates.retain(|(t, f)| {
            f.how != "silent"
                || self
                    .obs
                    .services
                    .iter()
                    .filter(|s| s.role.name() == f.service)
                    .filter_map(|s| self.stopped_at(s.role))
                    .all(|stopped| t.saturating_add(STALL_MATCH_NS) < stopped)
        });
        // Prefer the earliest; a budget overrun only when nothing else failed (it is a degraded run,
        // not a broken one); at equal times a death or stall over its symptom (silence).
        candidates.sort_by_key(|(t, f)| (f.how == "deadline_budget", *t, f.how == "silent"));
        // A silence a peer saw is a symptom: a death or stall of the silent service, or a fault
        // a service reported (a frozen sensor the controller stopped commanding on), that begins
        // with it is the cause. Another service's death or stall is not: it followed the silence
        // (a controller that stopped on losing the plant sends no more heartbeats either).
        if let Some(first) = candidates.first()
            && first.1.how == "silent"
            && let Some(i) = candidates.iter().position(|(t, f)| {
                (f.service == first.1.service || !matches!(f.how, "stalled" | "died"))
                    && f.how != "silent"
                    && f.how != "deadline_budget"
                    && t.abs_diff(first.0) <= STALL_MATCH_NS
            })
        {
            let cause = candidates.remove(i);
            candidates.insert(0, cause);
        }
        candidates.into_iter().next().map(|(mut t, mut f)| {
            // A silence that a stall of the same service explains is that stall.
            if f.how == "silent"
                && let Some(stall) = self.obs.events.iter().find(|e| {
                    let began = e.t_ns.saturating_sub((e.value.max(0.0) * 1e9) as u64);
                    EventKind::from_code(e.kind) == Some(EventKind::Stalled)
                        && source_name(e) == f.service
                        && began <= t + STALL_MATCH_NS
                        && e.t_ns + STALL_MATCH_NS >= t
                })
            {
                t = t.min(stall.t_ns.saturating_sub((stall.value.max(0.0) * 1e9) as u64));
                f.how = "stalled";
                f.detail = format!(
                    "stalled for {:.1} ms (its loop woke that late), so it {}",
                    1e3 * stall.value,
                    f.detail
                );
            }
            f.at_s = self.at(t);
            f
        })
    }

    /// The safety-relevant moments of the run, in time order.
    fn timeline(&self, no_failure: bool, stop_request: Option<(TimeNs, &'static str)>) -> Vec<Moment> {
        let mut timeline: Vec<Moment> = self
            .obs
            .events
            .iter()
            .filter_map(|e| {
                let kind = EventKind::from_code(e.kind)?;
                let what = match kind {
                    // A hardware run that drove nothing says so.
                    EventKind::MotionStarted if e.source == Role::Plant as u32 && e.value == 1.0 => {
                        "dry run: the device was never armed, zero torque sent".to_string()
                    }
                    EventKind::MotionStarted if e.source == Role::Plant as u32 && e.value == 2.0 => {
                        "no-drive run (plant.hardware.armed = false): the device was never armed, no torque sent"
                            .to_string()
                    }
                    EventKind::ControllerLost => "safe state: zero torque latched".to_string(),
                    EventKind::PlantLost => "stopped commanding (plant silent)".to_string(),
                    EventKind::Fell => format!("the pendulum fell (φ = {:.3} rad)", e.value),
                    EventKind::LauncherLost => "safe state: launcher lost".to_string(),
                    EventKind::RecordingFailed => format!("recording failed (OS error {})", e.value),
                    EventKind::ForeignSample => format!("rejected foreign samples ({} so far)", e.value),
                    EventKind::DeadlineBudgetExceeded => "control-period budget exceeded".to_string(),
                    EventKind::FrozenSensor => format!("frozen sensor detected ({} equal samples)", e.value),
                    EventKind::FaultInjected => format!("fault {} injected", e.value),
                    EventKind::FaultCleared => format!("fault {} cleared", e.value),
                    EventKind::Stalled if e.value >= TIMELINE_STALL_S => {
                        format!("loop stalled {:.1} ms", 1e3 * e.value)
                    }
                    EventKind::Stopped if e.source == Role::Plant as u32 => {
                        "stopped: zero torque, the run ends".to_string()
                    }
                    EventKind::StopRequested => format!(
                        "stop requested by {}: zero torque, the run ends",
                        operator_name(e.value)
                    ),
                    EventKind::EmergencyStop => {
                        format!(
                            "EMERGENCY STOP by {}: zero torque at once, the run ends",
                            operator_name(e.value)
                        )
                    }
                    EventKind::ParamChanged => format!("live parameter change #{} in effect", e.value),
                    _ => return None,
                };
                Some(Moment {
                    at_s: self.at(e.t_ns)?,
                    service: source_name(e),
                    what,
                })
            })
            .collect();
        for s in &self.obs.services {
            if let Some((exit, t)) = s.exit
                && !s.exited_normally()
                && self.user_stop(s).is_none()
                && let Some(at_s) = self.at(t)
            {
                let what = match exit {
                    Exit::Signal(sig) => format!("process killed by {}", signal_name(sig)),
                    Exit::Code(c) => format!("process exited with code {c}"),
                };
                timeline.push(Moment {
                    at_s,
                    service: s.role.name(),
                    what,
                });
            }
        }
        if no_failure
            && let Some((t, by)) = stop_request
            && let Some(at_s) = self.at(t)
        {
            // First among equals: what it caused happened at the same instant.
            timeline.insert(
                0,
                Moment {
                    at_s,
                    service: by,
                    what: STOP_REQUESTED.to_string(),
                },
            );
        }
        timeline.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));

        timeline
    }
}

/// Injected, detected and safe-state instants of each scheduled fault, from the events.
fn report_faults(obs: &Observations, at: &impl Fn(TimeNs) -> Option<f64>) -> Vec<FaultReport> {
    const SAFE_STATES: [EventKind; 3] = [EventKind::ControllerLost, EventKind::PlantLost, EventKind::LauncherLost];
    /// After a fault ends, how long a detection or safe state still counts as its consequence.
    const AFTERMATH_NS: TimeNs = 1_000_000_000;
    obs.faults
        .iter()
        .map(|row| {
            // What detects each kind, and which service reports it.
            let detections: &[(EventKind, Role)] = match row.kind {
                "drop_state" => &[(EventKind::PlantLost, Role::Controller)],
                "drop_commands" | "latency_spike" => &[(EventKind::ControllerLost, Role::Plant)],
                "frozen_sensor" => &[(EventKind::FrozenSensor, Role::Controller)],
                "non_finite_state" => &[(EventKind::SampleRejected, Role::Controller)],
                "non_finite_torque" => &[(EventKind::SampleRejected, Role::Plant)],
                "controller_stall" => &[
                    (EventKind::Stalled, Role::Controller),
                    (EventKind::ControllerLost, Role::Plant),
                ],
                _ => &[],
            };
            let injected = obs
                .events
                .iter()
                .filter(|e| {
                    EventKind::from_code(e.kind) == Some(EventKind::FaultInjected) && e.value as usize == row.index
                })
                .map(|e| e.t_ns)
                .min();
            let cleared = obs
                .events
                .iter()
                .filter(|e| {
                    EventKind::from_code(e.kind) == Some(EventKind::FaultCleared) && e.value as usize == row.index
                })
                .map(|e| e.t_ns)
                .min();
            let window = injected.map(|t0| (t0, cleared.unwrap_or(TimeNs::MAX).saturating_add(AFTERMATH_NS)));
            let within = |e: &RigEvent| window.is_some_and(|(a, b)| e.t_ns >= a && e.t_ns <= b);
            let mut detected = obs
                .events
                .iter()
                .filter(|e| {
                    within(e)
                        && detections
                            .iter()
                            .any(|(k, r)| EventKind::from_code(e.kind) == Some(*k) && e.source == *r as u32)
                })
                .min_by_key(|e| e.t_ns)
                .map(|e| {
                    let kind = EventKind::from_code(e.kind).map_or("event", EventKind::name);
                    (e.t_ns, format!("{} ({})", kind, source_name(e)))
                });
            // A killed process is detected by its exit.
            if row.kind == "kill"
                && let Some(t0) = injected
                && let Some((t, role)) = obs
                    .services
                    .iter()
                    .filter_map(|s| s.exit.map(|(_, t)| (t, s.role)))
                    .filter(|(t, _)| *t >= t0)
                    .min_by_key(|(t, _)| *t)
                && detected.as_ref().is_none_or(|(d, _)| t < *d)
            {
                detected = Some((t, format!("exit of the {} (launcher)", role.name())));
            }
            let safe = obs
                .events
                .iter()
                .filter(|e| {
                    within(e)
                        && EventKind::from_code(e.kind).is_some_and(|k| {
                            SAFE_STATES.contains(&k) || (k == EventKind::Stopped && e.source == Role::Plant as u32)
                        })
                })
                .map(|e| e.t_ns)
                .min();
            let outcome = match (&detected, safe) {
                (_, Some(_)) => "safe_state",
                (Some(_), None) => "detected",
                (None, None) if injected.is_some() => "absorbed",
                (None, None) => "not injected",
            };
            FaultReport {
                index: row.index,
                kind: row.kind,
                injected_at_s: injected.and_then(at),
                detected_at_s: detected.as_ref().and_then(|(t, _)| at(*t)),
                detected_by: detected.map(|(_, by)| by),
                safe_state_at_s: safe.and_then(at),
                outcome: outcome.to_string(),
            }
        })
        .collect()
}

/// Who asked, from an operator event's value (`twip_shared_types::payload::operator_code`).
fn operator_name(value: f64) -> String {
    match twip_shared_types::payload::operator_of(value) {
        Some((code, pid)) => {
            let who = twip_shared_types::operate::Requester::from_code(code).map_or("an operator", |r| r.name());
            format!("{who} (pid {pid})")
        }
        None => "an operator".to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const START: u64 = 1_000 * MS;

    fn event(source: Role, kind: EventKind, t_ns: u64, value: f64) -> RigEvent {
        RigEvent {
            seq: 0,
            t_ns,
            kind: kind as u32,
            source: source as u32,
            value,
        }
    }

    fn healthy() -> Observations {
        Observations {
            services: [Role::Plant, Role::Controller, Role::Monitor]
                .into_iter()
                .map(|r| ServiceObservation {
                    exit: Some((Exit::Code(0), START + 5_000 * MS)),
                    ..ServiceObservation::new(r)
                })
                .collect(),
            events: vec![event(Role::Plant, EventKind::MotionStarted, START, 0.0)],
            ..Observations::default()
        }
    }

    fn set_exit(obs: &mut Observations, role: Role, exit: Exit, t: u64) {
        if let Some(s) = obs.services.iter_mut().find(|s| s.role == role) {
            s.exit = Some((exit, t));
        }
    }

    #[test]
    fn a_bridge_disarm_is_reported_by_its_reasons_name() {
        let mut obs = healthy();
        let code = f64::from(twip_bridge::arming::DisarmReason::BusOff as u32);
        obs.events
            .push(event(Role::Plant, EventKind::Disarmed, START + 1_500 * MS, code));
        set_exit(&mut obs, Role::Plant, Exit::Code(26), START + 1_600 * MS);
        let f = judge(&obs).failure.unwrap_or_else(|| panic!("no failure"));
        assert_eq!((f.service, f.how), ("plant", "disarmed"));
        assert!(f.detail.ends_with("bus_off"), "{}", f.detail);
    }

    #[test]
    fn a_bridge_disarm_names_its_cause_from_the_detail_events() {
        use twip_bridge::arming::DisarmReason;
        use twip_bridge::cause::Detail;
        use twip_bridge::plausibility::{Check, Field, Violation};
        let mut obs = healthy();
        let detail = Detail::Implausible {
            violation: Violation::new(Field::Counts(0), Check::Jump, -2_147_483_648.0, 4173.0),
            count: 11,
        };
        for w in detail.to_words() {
            obs.events
                .push(event(Role::Plant, EventKind::DisarmCause, START + 300 * MS, w as f64));
        }
        let code = f64::from(DisarmReason::ImplausibleData as u32);
        obs.events
            .push(event(Role::Plant, EventKind::Disarmed, START + 300 * MS, code));
        set_exit(&mut obs, Role::Plant, Exit::Code(27), START + 400 * MS);
        let v = judge(&obs);
        assert_eq!(v.outcome, LaunchOutcome::ServiceFailed);
        let f = v.failure.unwrap_or_else(|| panic!("no failure"));
        assert_eq!((f.service, f.how), ("plant", "disarmed"));
        assert!(
            f.detail.starts_with("bridge disarmed the motors: implausible_data: implausible device data: counts[left] jumped by -2147483648 counts"),
            "{}",
            f.detail
        );
    }

    #[test]
    fn a_run_that_drove_nothing_says_so() {
        for (value, words) in [(1.0, "dry run"), (2.0, "no-drive run")] {
            let mut obs = healthy();
            obs.events[0].value = value;
            let v = judge(&obs);
            assert_eq!(v.outcome, LaunchOutcome::Completed);
            assert!(v.sentence().contains(words), "{}", v.sentence());
            assert!(v.timeline.iter().any(|m| m.what.starts_with(words)));
        }
        assert!(!judge(&healthy()).sentence().contains("run"));
    }

    #[test]
    fn a_clean_run_completes() {
        let v = judge(&healthy());
        assert_eq!(v.outcome, LaunchOutcome::Completed);
        assert_eq!(v.exit_code, 0);
        assert!(v.failure.is_none());
    }

    #[test]
    fn a_frozen_controller_is_blamed_not_the_plant_that_reported_it() {
        // SIGSTOP at 2.000 s: the plant latches zero torque 50 ms after the last stamp, the
        // pendulum falls, the plant exits 2 (fell); the launcher saw the heartbeat stop.
        let mut obs = healthy();
        obs.events
            .push(event(Role::Plant, EventKind::ControllerLost, START + 2_050 * MS, 0.050));
        obs.events
            .push(event(Role::Plant, EventKind::Fell, START + 2_900 * MS, 0.51));
        set_exit(&mut obs, Role::Plant, Exit::Code(2), START + 3_200 * MS);
        set_exit(&mut obs, Role::Controller, Exit::Signal(9), START + 4_800 * MS);
        if let Some(c) = obs.services.iter_mut().find(|s| s.role == Role::Controller) {
            c.stall = Some((START + 1_990 * MS, START + 2_300 * MS, Some('T')));
        }
        let v = judge(&obs);
        assert_eq!(v.outcome, LaunchOutcome::ServiceFailed);
        let f = v.failure.clone().unwrap_or_else(|| panic!("no failure"));
        assert_eq!((f.service, f.how), ("controller", "stalled"));
        assert!(f.detail.contains("SIGSTOP"), "{}", f.detail);
        assert!((f.at_s.unwrap_or(f64::NAN) - 1.990).abs() < 1e-9);
        let sentence = v.sentence();
        assert!(sentence.contains("zero torque latched at t = 2.050"), "{sentence}");
        assert!(sentence.contains("fell (φ = 0.510 rad) at t = 2.900"), "{sentence}");
    }

    #[test]
    fn a_short_freeze_the_controller_reported_itself_is_a_stall() {
        // Frozen 200 ms at 2.000 s (shorter than the launcher's heartbeat check): the plant
        // latches zero torque at 2.050 s; on waking, the controller reports a 200 ms stall.
        let mut obs = healthy();
        obs.events.push(event(
            Role::Plant,
            EventKind::ControllerLost,
            START + 2_050 * MS,
            0.0505,
        ));
        obs.events
            .push(event(Role::Controller, EventKind::Stalled, START + 2_200 * MS, 0.2));
        obs.events
            .push(event(Role::Plant, EventKind::Fell, START + 2_600 * MS, 0.5));
        set_exit(&mut obs, Role::Plant, Exit::Code(2), START + 2_900 * MS);
        let v = judge(&obs);
        assert_eq!(v.outcome, LaunchOutcome::ServiceFailed);
        let f = v.failure.clone().unwrap_or_else(|| panic!("no failure"));
        assert_eq!((f.service, f.how), ("controller", "stalled"), "{f:?}");
        assert!(f.detail.contains("200.0 ms"), "{}", f.detail);
        assert!((f.at_s.unwrap_or(f64::NAN) - 1.9995).abs() < 1e-6, "{f:?}");
    }

    #[test]
    fn a_silent_plant_is_not_blamed_on_the_controller_that_stopped_after_it() {
        // States dropped at 1.000 s: the controller reports the plant lost at 1.050 s and stops;
        // its heartbeat ends there too. That end is the silence's consequence, not its cause.
        let mut obs = healthy();
        obs.events
            .push(event(Role::Controller, EventKind::PlantLost, START + 1_050 * MS, 0.050));
        set_exit(&mut obs, Role::Controller, Exit::Code(3), START + 1_700 * MS);
        set_exit(&mut obs, Role::Plant, Exit::Code(3), START + 1_800 * MS);
        if let Some(c) = obs.services.iter_mut().find(|s| s.role == Role::Controller) {
            c.stall = Some((START + 1_050 * MS, START + 1_600 * MS, Some('S')));
        }
        let f = judge(&obs).failure.unwrap_or_else(|| panic!("no failure"));
        assert_eq!((f.service, f.how), ("plant", "silent"), "{f:?}");
        assert!((f.at_s.unwrap_or(f64::NAN) - 1.0).abs() < 1e-9, "{f:?}");
    }

    #[test]
    fn a_controller_silent_because_it_saw_a_frozen_sensor_blames_the_sensor() {
        // The controller stops commanding on a frozen sensor at 1.015 s; the plant's watchdog
        // dates the controller's silence from its last command, a little earlier.
        let mut obs = healthy();
        obs.events.push(event(
            Role::Controller,
            EventKind::FrozenSensor,
            START + 1_015 * MS,
            20.0,
        ));
        obs.events.push(event(
            Role::Plant,
            EventKind::ControllerLost,
            START + 1_065 * MS,
            0.0515,
        ));
        set_exit(&mut obs, Role::Controller, Exit::Code(3), START + 1_600 * MS);
        let f = judge(&obs).failure.unwrap_or_else(|| panic!("no failure"));
        assert_eq!((f.service, f.how), ("plant", "frozen_sensor"), "{f:?}");
    }

    #[test]
    fn a_budget_overrun_yields_to_a_later_service_failure() {
        let mut obs = healthy();
        obs.events.push(event(
            Role::Controller,
            EventKind::DeadlineBudgetExceeded,
            START + 800 * MS,
            0.011,
        ));
        obs.events
            .push(event(Role::Plant, EventKind::ControllerLost, START + 2_900 * MS, 0.05));
        let v = judge(&obs);
        assert_eq!(v.outcome, LaunchOutcome::ServiceFailed);
        assert_eq!(v.failure.map(|f| f.how), Some("silent"));
    }

    #[test]
    fn a_silent_controller_without_a_stall_is_silent_from_its_last_stamp() {
        let mut obs = healthy();
        obs.events
            .push(event(Role::Plant, EventKind::ControllerLost, START + 1_050 * MS, 0.050));
        set_exit(&mut obs, Role::Plant, Exit::Code(3), START + 5_000 * MS);
        let v = judge(&obs);
        let f = v.failure.unwrap_or_else(|| panic!("no failure"));
        assert_eq!((f.service, f.how), ("controller", "silent"));
        assert!((f.at_s.unwrap_or(f64::NAN) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn a_killed_plant_is_died_not_interrupted() {
        let mut obs = healthy();
        set_exit(&mut obs, Role::Plant, Exit::Signal(9), START + 1_500 * MS);
        obs.events
            .push(event(Role::Controller, EventKind::PlantLost, START + 1_560 * MS, 0.055));
        // The launcher stops the others afterwards: that is not a user interrupt.
        let v = judge(&obs);
        assert_eq!(v.outcome, LaunchOutcome::ServiceFailed);
        let f = v.failure.unwrap_or_else(|| panic!("no failure"));
        assert_eq!((f.service, f.how), ("plant", "died"));
        assert!(f.detail.contains("SIGKILL"));
    }

    #[test]
    fn foreign_samples_and_budget_get_their_own_codes() {
        let mut obs = healthy();
        obs.events
            .push(event(Role::Plant, EventKind::ForeignSample, START + 100 * MS, 1.0));
        assert_eq!(judge(&obs).outcome, LaunchOutcome::ForeignPublisher);
        let mut obs = healthy();
        obs.events.push(event(
            Role::Controller,
            EventKind::DeadlineBudgetExceeded,
            START + 900 * MS,
            0.032,
        ));
        set_exit(&mut obs, Role::Controller, Exit::Code(4), START + 5_000 * MS);
        let v = judge(&obs);
        assert_eq!(v.outcome, LaunchOutcome::DeadlineBudgetExceeded);
        assert!(
            v.failure
                .unwrap_or_else(|| panic!("no failure"))
                .detail
                .contains("3.20 %")
        );
    }

    #[test]
    fn a_fall_alone_is_a_fall_and_a_ctrl_c_alone_an_interrupt() {
        let mut obs = healthy();
        obs.events
            .push(event(Role::Plant, EventKind::Fell, START + 900 * MS, 0.6));
        set_exit(&mut obs, Role::Plant, Exit::Code(2), START + 1_000 * MS);
        assert_eq!(judge(&obs).outcome, LaunchOutcome::Fell);
        let mut obs = healthy();
        obs.interrupted_at_ns = Some(START + 700 * MS);
        set_exit(&mut obs, Role::Plant, Exit::Code(130), START + 710 * MS);
        set_exit(&mut obs, Role::Controller, Exit::Code(130), START + 710 * MS);
        set_exit(&mut obs, Role::Monitor, Exit::Code(130), START + 720 * MS);
        let v = judge(&obs);
        assert_eq!(v.outcome, LaunchOutcome::Interrupted);
        assert!(
            v.failure.is_none(),
            "exits after the user's stop are not failures: {v:?}"
        );
    }

    #[test]
    fn a_terminals_ctrl_c_is_an_interrupt_whichever_exit_the_launcher_sees_first() {
        // SIGINT to the whole process group at 0.700 s: the plant and the controller exit with
        // their stopped code before the launcher notes its own Ctrl-C (or without it at all).
        for launcher_saw in [Some(START + 720 * MS), Some(START + 2_000 * MS), None] {
            let mut obs = healthy();
            obs.events
                .push(event(Role::Plant, EventKind::Stopped, START + 701 * MS, 0.0));
            set_exit(&mut obs, Role::Plant, Exit::Code(130), START + 703 * MS);
            set_exit(&mut obs, Role::Controller, Exit::Code(130), START + 705 * MS);
            set_exit(&mut obs, Role::Monitor, Exit::Code(130), START + 950 * MS);
            obs.interrupted_at_ns = launcher_saw;
            let v = judge(&obs);
            assert_eq!(v.outcome, LaunchOutcome::Interrupted, "{launcher_saw:?}: {v:?}");
            assert_eq!(v.exit_code, 130);
            assert!(v.failure.is_none(), "{v:?}");
            let sentence = v.sentence();
            assert!(
                sentence.contains("stop requested (SIGINT or SIGTERM) at t = 0.70"),
                "{sentence}"
            );
        }
    }

    #[test]
    fn the_silence_of_a_service_stopped_on_request_is_not_a_failure() {
        // SIGINT to the plant alone at 2.000 s: it stops; the controller loses it 55 ms later
        // and exits 3 before the launcher has stopped it.
        let mut obs = healthy();
        obs.events
            .push(event(Role::Plant, EventKind::Stopped, START + 2_000 * MS, 0.0));
        set_exit(&mut obs, Role::Plant, Exit::Code(130), START + 2_002 * MS);
        obs.events
            .push(event(Role::Controller, EventKind::PlantLost, START + 2_054 * MS, 0.055));
        set_exit(&mut obs, Role::Controller, Exit::Code(3), START + 2_060 * MS);
        let v = judge(&obs);
        assert_eq!(v.outcome, LaunchOutcome::Interrupted, "{v:?}");
        // The same silence without the plant's stop is a failure.
        let mut obs = healthy();
        obs.events
            .push(event(Role::Controller, EventKind::PlantLost, START + 2_054 * MS, 0.055));
        assert_eq!(
            judge(&obs).failure.map(|f| (f.service, f.how)),
            Some(("plant", "silent"))
        );
    }

    #[test]
    fn a_stop_by_the_schedules_signal_or_after_a_failure_stays_a_failure() {
        // kill service = "plant", signal = "INT" at 1.000 s: the schedule stopped it.
        let mut obs = healthy();
        obs.signalled.push((Role::Plant, 2, START + 1_000 * MS));
        set_exit(&mut obs, Role::Plant, Exit::Code(130), START + 1_004 * MS);
        let v = judge(&obs);
        assert_eq!(v.outcome, LaunchOutcome::ServiceFailed);
        let f = v.failure.unwrap_or_else(|| panic!("no failure"));
        assert_eq!((f.service, f.how), ("plant", "died"));
        assert!(f.detail.contains("fault schedule's signal 2 (SIGINT)"), "{}", f.detail);
        // A killed controller; the launcher then stops the others (exit 130).
        let mut obs = healthy();
        set_exit(&mut obs, Role::Controller, Exit::Signal(9), START + 1_500 * MS);
        set_exit(&mut obs, Role::Plant, Exit::Code(130), START + 3_010 * MS);
        set_exit(&mut obs, Role::Monitor, Exit::Code(130), START + 3_200 * MS);
        let f = judge(&obs).failure.unwrap_or_else(|| panic!("no failure"));
        assert_eq!((f.service, f.how), ("controller", "died"));
    }

    proptest::proptest! {
        /// Ctrl-C to the process group at 1 s: each service stops on its own SIGINT (its
        /// `stopped` event, then its exit 130, in any order and at any delay), the launcher sees
        /// its own at any time or not at all, and a peer may report the silence of a service
        /// that stopped: always an interrupt, never a failure.
        #[test]
        fn a_group_ctrl_c_is_an_interrupt_in_any_order(
            exits in proptest::array::uniform3(0u64..2_000),
            acted in proptest::array::uniform2(0u64..5),
            launcher in proptest::option::of(0u64..3_000),
            silence_seen in proptest::option::of((0usize..2, 20u64..200)),
        ) {
            let sigint = START + 1_000 * MS;
            let mut obs = healthy();
            for (i, role) in [Role::Plant, Role::Controller, Role::Monitor].into_iter().enumerate() {
                if i < 2 {
                    obs.events.push(event(role, EventKind::Stopped, sigint + acted[i] * MS, 0.0));
                }
                set_exit(&mut obs, role, Exit::Code(130), sigint + (acted[i.min(1)] + exits[i]) * MS);
            }
            obs.interrupted_at_ns = launcher.map(|t| sigint + t * MS);
            if let Some((silent, after)) = silence_seen {
                // The plant (0) went silent for the controller, or the controller (1) for the plant.
                let (kind, by) = [(EventKind::PlantLost, Role::Controller), (EventKind::ControllerLost, Role::Plant)][silent];
                let began = sigint + acted[silent] * MS;
                obs.events.push(event(by, kind, began + after * MS, after as f64 / 1e3));
            }
            let v = judge(&obs);
            proptest::prop_assert_eq!(v.outcome, LaunchOutcome::Interrupted, "{:?}", v);
            proptest::prop_assert_eq!(v.exit_code, 130);
            proptest::prop_assert!(v.failure.is_none(), "{:?}", v);
        }
    }

    #[test]
    fn a_recording_failure_names_the_error() {
        let mut obs = healthy();
        obs.events
            .push(event(Role::Monitor, EventKind::RecordingFailed, START + 300 * MS, 28.0));
        if let Some(m) = obs.services.iter_mut().find(|s| s.role == Role::Monitor) {
            m.exit = Some((Exit::Code(6), START + 400 * MS));
            m.error = Some("state.csv: No space left on device (os error 28)".into());
        }
        let v = judge(&obs);
        let f = v.failure.unwrap_or_else(|| panic!("no failure"));
        assert_eq!((f.service, f.how), ("monitor", "recording_failed"));
        assert!(f.detail.contains("No space left"));
        assert!((f.at_s.unwrap_or(f64::NAN) - 0.3).abs() < 1e-9);
    }
}
