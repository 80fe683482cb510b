//! The samples the rig's processes exchange over iceoryx2, and the names of their services.
//!
//! Every payload is `#[repr(C)]`, `Copy`, fixed-size, heap-free and, with the `ipc` feature,
//! iceoryx2's `ZeroCopySend` named by `#[type_name]`, so processes built from different crates
//! agree on it (the shells enable `ipc`; the pure cores build without iceoryx2). Times are CLOCK_MONOTONIC nanoseconds.
//! Enumerations travel as `u32` codes; a receiver decodes them with a fallible `from_code`, so a
//! corrupt or newer peer can never make it panic. [`StateSample`] and [`TorqueSample`] are also
//! plain old data (`bytemuck::Pod`: no padding, every bit pattern valid), so their bytes are
//! their layout wherever they travel outside iceoryx2 (the transport benchmark's sockets).

#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// The services of one rig, all under `twip/<rig name>/`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServiceNames {
    /// Plant → all: [`StateSample`] every sensor period.
    pub state: String,
    /// Controller → plant, monitor: [`TorqueSample`] every control period.
    pub torque: String,
    /// Controller and plant → monitor: [`TimingStats`] a few times a second and at the end.
    pub stats: String,
    /// Every service → all: [`RigEvent`] (start, fall, watchdog, faults, end).
    pub events: String,
    /// Every process → all: [`Heartbeat`] every [`HEARTBEAT_PERIOD_NS`].
    pub heartbeat: String,
    /// Plant → controller: an event after each state sample (`controller.wake = "event"`).
    pub state_ready: String,
}

impl ServiceNames {
    /// The service names of the rig called `rig_name`.
    pub fn for_rig(rig_name: &str) -> Self {
        let name = |s: &str| format!("twip/{rig_name}/{s}");
        Self {
            state: name("state"),
            torque: name("torque"),
            stats: name("stats"),
            events: name("events"),
            heartbeat: name("heartbeat"),
            state_ready: name("state-ready"),
        }
    }
}

/// A loop wake-up at least this late (and at least [`STALL_MIN_PERIODS`] periods) is reported
/// as an [`EventKind::Stalled`] event, ns.
pub const STALL_MIN_NS: u64 = 5_000_000;
/// See [`STALL_MIN_NS`].
pub const STALL_MIN_PERIODS: u64 = 5;

/// How often every process announces itself, ns.
pub const HEARTBEAT_PERIOD_NS: u64 = 100_000_000;

/// Flag in [`StateSample::flags`]: the pendulum has fallen; the plant no longer moves.
pub const STATE_FELL: u32 = 1;
/// Flag in [`StateSample::flags`]: the watchdog latched zero torque (controller lost).
pub const STATE_ZERO_TORQUE: u32 = 2;
/// Flag in [`StateSample::flags`]: the run's duration is over; this is the last sample.
pub const STATE_FINISHED: u32 = 4;

/// The plant's state, as sampled.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("twip::StateSample"))]
pub struct StateSample {
    /// Sequence number, from 0, +1 per sample.
    pub seq: u64,
    /// When the state was sampled (the plant's model time on CLOCK_MONOTONIC).
    pub sampled_ns: u64,
    /// When the sample was published.
    pub sent_ns: u64,
    /// The motion's t = 0; 0 while the plant is still waiting for its peers.
    pub motion_start_ns: u64,
    /// X = [φ, φ̇, x, ẋ].
    pub state: [f64; 4],
    /// The motor torque acting at `sampled_ns` (after the limit), N·m.
    pub applied_torque_nm: f64,
    /// The stamp (`TorqueSample::issued_ns`) of a command that started acting: each one in turn,
    /// oldest first (so two that start between samples are both reported), the last one again
    /// when none is new (the hardware bridge: the newest one); 0 while none has. With
    /// `acting_since_ns` it tells the controller the delay it really has.
    pub acting_issued_ns: u64,
    /// When that command started acting (its torque reached the motors: exact in the simulated
    /// plant, the frame's departure plus its wire time on hardware); 0 while none has.
    pub acting_since_ns: u64,
    /// `STATE_*` flags.
    pub flags: u32,
    /// Padding, zero.
    pub reserved: u32,
}

/// A torque command.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("twip::TorqueSample"))]
pub struct TorqueSample {
    /// Sequence number, from 0, +1 per command.
    pub seq: u64,
    /// The command's stamp: the plant applies it from `issued_ns + τ`.
    pub issued_ns: u64,
    /// When the controller's design expects it to act (`issued_ns` + the assumed delay).
    pub acts_at_ns: u64,
    /// When it was published.
    pub sent_ns: u64,
    /// The state sample it was computed from.
    pub state_seq: u64,
    /// That sample's `sampled_ns`.
    pub state_sampled_ns: u64,
    /// The command, N·m.
    pub torque_nm: f64,
    /// Its optimal part u0 (eq. 14), N·m.
    pub u0_nm: f64,
    /// Its switched part u1 (eq. 19), N·m.
    pub u1_nm: f64,
    /// The sliding functional s (eq. 17).
    pub s: f64,
    /// The controller core's step status (`StepStatus` as a code).
    pub status: u32,
    /// Padding, zero.
    pub reserved: u32,
}

/// A latency distribution, ns (count, min, percentiles, max, mean, standard deviation).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("twip::LatencySummary"))]
pub struct LatencySummary {
    /// Values recorded.
    pub count: u64,
    /// Smallest, ns.
    pub min_ns: u64,
    /// Median, ns.
    pub p50_ns: u64,
    /// 90th percentile, ns.
    pub p90_ns: u64,
    /// 99th percentile, ns.
    pub p99_ns: u64,
    /// 99.9th percentile, ns.
    pub p999_ns: u64,
    /// Largest, ns.
    pub max_ns: u64,
    /// Mean, ns.
    pub mean_ns: f64,
    /// Standard deviation, ns.
    pub stddev_ns: f64,
}

/// Which process sent a sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// The controller process.
    Controller = 1,
    /// The plant process.
    Plant = 2,
    /// The monitor process.
    Monitor = 3,
    /// The launcher.
    Launcher = 4,
}

impl Role {
    /// Decodes a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::Controller),
            2 => Some(Self::Plant),
            3 => Some(Self::Monitor),
            4 => Some(Self::Launcher),
            _ => None,
        }
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Controller => "controller",
            Self::Plant => "plant",
            Self::Monitor => "monitor",
            Self::Launcher => "launcher",
        }
    }
}

/// Timing statistics of one process's loop, cumulative since the motion started.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("twip::TimingStats"))]
pub struct TimingStats {
    /// Sequence number of this report.
    pub seq: u64,
    /// When it was sent.
    pub sent_ns: u64,
    /// [`Role`] code of the sender.
    pub role: u32,
    /// 1 for the final, complete report of the run.
    pub is_final: u32,
    /// Loop cycles run.
    pub cycles: u64,
    /// Cycles whose wake-up lateness plus compute time exceeded the budget.
    pub deadline_misses: u64,
    /// Periods skipped entirely because a wake-up came after the next deadline.
    pub skipped_cycles: u64,
    /// Received samples rejected (NaN or infinite values).
    pub rejected_samples: u64,
    /// Samples missing from the sequence (gaps).
    pub sequence_gaps: u64,
    /// Samples that arrived with an older sequence number than one already seen.
    pub reordered_samples: u64,
    /// Cycles without a fresh sample from the peer.
    pub stale_cycles: u64,
    /// Samples rejected because they came from a publisher other than the peer's.
    pub foreign_samples: u64,
    /// Control periods without a fresh command: late or skipped wake-ups and cycles that
    /// published nothing (controller only).
    pub periods_without_command: u64,
    /// Wake-up lateness against the absolute deadline.
    pub wake_lateness: LatencySummary,
    /// Time between consecutive wake-ups.
    pub period: LatencySummary,
    /// Work done per cycle (receive, step, publish).
    pub compute: LatencySummary,
    /// Controller: age of the state sample when used (now − sampled).
    pub sample_age: LatencySummary,
    /// Plant: from the state's sampling to the instant the torque computed from it acted.
    pub sensor_to_actuation: LatencySummary,
    /// Plant: from a command's stamp to the instant it acted (the injected τ as achieved).
    pub achieved_delay: LatencySummary,
    /// The process's CPU time in user mode since the motion started (all threads), ns.
    pub cpu_user_ns: u64,
    /// The process's CPU time in the kernel since the motion started, ns.
    pub cpu_system_ns: u64,
    /// The wall time the CPU figures cover, from the motion start to this report, ns.
    pub cpu_wall_ns: u64,
    /// Voluntary context switches since the motion started (the process slept or blocked).
    pub voluntary_switches: u64,
    /// Involuntary context switches since the motion started (the process was preempted).
    pub involuntary_switches: u64,
    /// Controller with an external law: from the state sent to the external controller to its
    /// accepted command received (its compute and the two hops).
    pub external_latency: LatencySummary,
    /// Controller with an external law: commands passed on to the plant.
    pub external_accepted: u64,
    /// Controller with an external law: commands rejected as late.
    pub external_late: u64,
    /// Controller with an external law: commands rejected as invalid (non-finite, beyond the
    /// limit, wrong echo or token, duplicate) or from another process.
    pub external_rejected: u64,
    /// Controller with an external law: periods in which no command passed (late, rejected or
    /// none).
    pub external_missed: u64,
    /// Which loop's stages [`Self::stages`] holds: a [`StageSet`] code (0: none).
    pub stage_set: u32,
    /// How many of [`Self::stages`] are in use ([`StageSet::names`]'s length; the rest empty).
    pub stage_count: u32,
    /// Each stage's duration per cycle, in [`StageSet::names`] order; one value per cycle in
    /// each, so the stages of a cycle add up to it (from one wake-up to the next).
    pub stages: [LatencySummary; MAX_STAGES],
}

/// The most stages a loop's cycle is split into ([`TimingStats::stages`]).
pub const MAX_STAGES: usize = 8;

/// The stages of each loop's cycle, in the order a cycle runs them; the last one is the idle
/// time (asleep or waiting) until the next cycle's wake-up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StageSet {
    /// The controller: wait for the sample, compute, publish the torque, book the timing, idle.
    Controller = 1,
    /// The simulated plant: receive commands and requests, integrate to the sample instant,
    /// publish the sample, integrate ahead, book, idle.
    Plant = 2,
    /// The hardware bridge: read and decode, estimate, publish, receive commands, encode and
    /// write, book, idle.
    Bridge = 3,
}

impl StageSet {
    /// Decodes a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::Controller),
            2 => Some(Self::Plant),
            3 => Some(Self::Bridge),
            _ => None,
        }
    }

    /// The process's name in traces and reports.
    pub fn process(self) -> &'static str {
        match self {
            Self::Controller => "controller",
            Self::Plant => "plant",
            Self::Bridge => "bridge",
        }
    }

    /// The stages' names, in cycle order (at most [`MAX_STAGES`], the last `"idle"`); the
    /// loops mark them by the indices of [`stage`].
    pub fn names(self) -> &'static [&'static str] {
        match self {
            Self::Controller => &["wait", "compute", "publish", "book", "idle"],
            Self::Plant => &["receive", "integrate", "publish", "lookahead", "book", "idle"],
            Self::Bridge => &["read", "estimate", "publish", "receive", "write", "book", "idle"],
        }
    }
}

/// Each loop's stage indices into [`StageSet::names`], the one table the loops mark by (a test
/// checks each index names its stage).
pub mod stage {
    /// [`super::StageSet::Controller`].
    pub mod controller {
        /// Waiting for the state sample.
        pub const WAIT: usize = 0;
        /// The control law.
        pub const COMPUTE: usize = 1;
        /// Publishing the torque.
        pub const PUBLISH: usize = 2;
        /// Booking the timing, the heartbeat, the report.
        pub const BOOK: usize = 3;
    }

    /// [`super::StageSet::Plant`].
    pub mod plant {
        /// Taking commands and requests.
        pub const RECEIVE: usize = 0;
        /// Integrating to the sample instant.
        pub const INTEGRATE: usize = 1;
        /// Publishing the sample.
        pub const PUBLISH: usize = 2;
        /// Integrating ahead.
        pub const LOOKAHEAD: usize = 3;
        /// Booking the timing.
        pub const BOOK: usize = 4;
    }

    /// [`super::StageSet::Bridge`].
    pub mod bridge {
        /// Reading and decoding the ports.
        pub const READ: usize = 0;
        /// The state estimate.
        pub const ESTIMATE: usize = 1;
        /// Publishing the sample.
        pub const PUBLISH: usize = 2;
        /// Taking commands and requests.
        pub const RECEIVE: usize = 3;
        /// Encoding and writing the frames.
        pub const WRITE: usize = 4;
        /// Booking the timing.
        pub const BOOK: usize = 5;
        /// Asleep on the ports until the next tick.
        pub const IDLE: usize = 6;
    }
}

/// What happened in the rig. Each event names the service that reports it ([`RigEvent::source`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// Plant: the motion started (`value`: 0; the hardware bridge: 1 a dry run, 2 a no-drive run,
    /// in both the device never armed).
    MotionStarted = 1,
    /// Plant: the pendulum fell (`value`: φ, rad).
    Fell = 2,
    /// Plant: no torque command within the watchdog timeout of the last command's stamp: zero
    /// torque latched from this instant, the safe state (`value`: the last stamp's age, s).
    ControllerLost = 3,
    /// A received sample was rejected as non-finite or out of order in time (`value`: the
    /// offending value).
    SampleRejected = 4,
    /// Plant: the run's duration is over (`value`: duration, s).
    Finished = 5,
    /// The service stopped on request (Ctrl-C, SIGTERM) (`value`: 0).
    Stopped = 6,
    /// A sample came from a publisher that is not the holder of the role that sends the stream;
    /// it was rejected (`value`: foreign samples so far).
    ForeignSample = 7,
    /// The launcher that started this service is gone; the service went to its safe state
    /// (`value`: 0).
    LauncherLost = 8,
    /// Controller: no state sample for `controller.plant_timeout_s`; commanding stopped
    /// (`value`: the silence, s).
    PlantLost = 9,
    /// Monitor: a recording could not be written; the rig stops (`value`: the OS error code).
    RecordingFailed = 10,
    /// A fault of the scenario's schedule began (`value`: its index in `[[faults]]`).
    FaultInjected = 11,
    /// A fault of the schedule ended (`value`: its index).
    FaultCleared = 12,
    /// Controller: more control periods without a fresh command than the budget allows
    /// (`value`: the fraction so far).
    DeadlineBudgetExceeded = 13,
    /// Controller: the same state arrived for `frozen_sensor_samples` samples in a row while
    /// commands changed: the sensor is frozen (`value`: samples in a row).
    FrozenSensor = 14,
    /// Controller or plant: a wake-up came this late, its loop stalled (`value`: lateness, s).
    Stalled = 15,
    /// The hardware bridge disarmed the motors (`value`: the `twip_bridge` `DisarmReason` code:
    /// 4 device fault, 5 device silence, 6 bad-frame burst, 7 stale sensor, 9 launcher lost,
    /// 10 error, 11 bus-off, 12–18 implausible data, Hello mismatch, protocol version, no clock
    /// sync, protocol violation, stale link, not armed; the other reasons also send their own
    /// event: fell, controller lost, stopped, finished).
    Disarmed = 16,
    /// The hardware bridge: the detail of the `Disarmed` event that follows, in two events
    /// (`value`: one word of `twip_bridge::cause::Detail::to_words`, an integer below 2⁵²).
    DisarmCause = 17,
    /// Controller: the external controller failed (`value`: the exit code that follows: 34 it
    /// could not start, exited or never connected; 35 silent; 36 too many late or rejected
    /// commands).
    ExternalFault = 18,
    /// Plant or bridge: an operator asked the run to end (`twip-rig stop`, the terminal view,
    /// Foxglove); zero torque, the run ends (`value`: [`operator_code`] of who asked).
    StopRequested = 19,
    /// Plant or bridge: an operator's emergency stop: zero torque at once (the bridge disarms),
    /// the run ends (`value`: [`operator_code`] of who asked).
    EmergencyStop = 20,
    /// Controller: a live parameter changed from this instant, a period boundary (`value`: the
    /// change's `ParamChange::seq`; the change itself is on `twip/<rig>/params`).
    ParamChanged = 21,
}

/// The value of a [`EventKind::StopRequested`] or [`EventKind::EmergencyStop`] event: who asked,
/// as `requester_pid × 16 + Requester` code (exact in an f64 for any pid below 2⁴⁸).
pub fn operator_code(requester: u32, requester_pid: u32) -> f64 {
    f64::from(requester_pid) * 16.0 + f64::from(requester & 15)
}

/// [`operator_code`] decoded: (requester code, pid); `None` for a value no rig sends.
pub fn operator_of(value: f64) -> Option<(u32, u32)> {
    if !(value.is_finite() && value >= 0.0 && value.fract() == 0.0 && value < 16.0 * f64::from(u32::MAX)) {
        return None;
    }
    let v = value as u64;
    Some(((v % 16) as u32, u32::try_from(v / 16).ok()?))
}

impl EventKind {
    /// Every kind, in code order.
    pub const ALL: [EventKind; 21] = [
        Self::MotionStarted,
        Self::Fell,
        Self::ControllerLost,
        Self::SampleRejected,
        Self::Finished,
        Self::Stopped,
        Self::ForeignSample,
        Self::LauncherLost,
        Self::PlantLost,
        Self::RecordingFailed,
        Self::FaultInjected,
        Self::FaultCleared,
        Self::DeadlineBudgetExceeded,
        Self::FrozenSensor,
        Self::Stalled,
        Self::Disarmed,
        Self::DisarmCause,
        Self::ExternalFault,
        Self::StopRequested,
        Self::EmergencyStop,
        Self::ParamChanged,
    ];

    /// Decodes a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|k| *k as u32 == code)
    }

    /// Snake-case name, as in `events.csv` and `summary.json`.
    pub fn name(self) -> &'static str {
        match self {
            Self::MotionStarted => "motion_started",
            Self::Fell => "fell",
            Self::ControllerLost => "controller_lost",
            Self::SampleRejected => "sample_rejected",
            Self::Finished => "finished",
            Self::Stopped => "stopped",
            Self::ForeignSample => "foreign_sample",
            Self::LauncherLost => "launcher_lost",
            Self::PlantLost => "plant_lost",
            Self::RecordingFailed => "recording_failed",
            Self::FaultInjected => "fault_injected",
            Self::FaultCleared => "fault_cleared",
            Self::DeadlineBudgetExceeded => "deadline_budget_exceeded",
            Self::FrozenSensor => "frozen_sensor",
            Self::Stalled => "stalled",
            Self::Disarmed => "disarmed",
            Self::DisarmCause => "disarm_cause",
            Self::ExternalFault => "external_fault",
            Self::StopRequested => "stop_requested",
            Self::EmergencyStop => "emergency_stop",
            Self::ParamChanged => "param_changed",
        }
    }
}

/// An event of one of the rig's services.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("twip::RigEvent"))]
pub struct RigEvent {
    /// Sequence number, per source.
    pub seq: u64,
    /// When it happened.
    pub t_ns: u64,
    /// [`EventKind`] code.
    pub kind: u32,
    /// [`Role`] code of the service that reports it.
    pub source: u32,
    /// The event's value (see [`EventKind`]).
    pub value: f64,
}

/// Lifecycle of a process, as its heartbeat says.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Connected, waiting for the motion to start.
    Ready = 1,
    /// The motion runs.
    Running = 2,
    /// Done; about to exit.
    Finished = 3,
    /// Stopped by a fault.
    Faulted = 4,
}

impl Phase {
    /// Decodes a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::Ready),
            2 => Some(Self::Running),
            3 => Some(Self::Finished),
            4 => Some(Self::Faulted),
            _ => None,
        }
    }
}

/// "I am alive": sent by every process every [`HEARTBEAT_PERIOD_NS`].
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("twip::Heartbeat"))]
pub struct Heartbeat {
    /// Sequence number.
    pub seq: u64,
    /// When it was sent.
    pub sent_ns: u64,
    /// [`Role`] code.
    pub role: u32,
    /// The sender's process id.
    pub pid: u32,
    /// [`Phase`] code.
    pub phase: u32,
    /// Padding, zero.
    pub reserved: u32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_stage_index_names_its_stage() {
        use stage::{bridge, controller, plant};
        let table: [(StageSet, &[(usize, &str)]); 3] = [
            (
                StageSet::Controller,
                &[
                    (controller::WAIT, "wait"),
                    (controller::COMPUTE, "compute"),
                    (controller::PUBLISH, "publish"),
                    (controller::BOOK, "book"),
                ],
            ),
            (
                StageSet::Plant,
                &[
                    (plant::RECEIVE, "receive"),
                    (plant::INTEGRATE, "integrate"),
                    (plant::PUBLISH, "publish"),
                    (plant::LOOKAHEAD, "lookahead"),
                    (plant::BOOK, "book"),
                ],
            ),
            (
                StageSet::Bridge,
                &[
                    (bridge::READ, "read"),
                    (bridge::ESTIMATE, "estimate"),
                    (bridge::PUBLISH, "publish"),
                    (bridge::RECEIVE, "receive"),
                    (bridge::WRITE, "write"),
                    (bridge::BOOK, "book"),
                    (bridge::IDLE, "idle"),
                ],
            ),
        ];
        for (set, stages) in table {
            for &(index, name) in stages {
                assert_eq!(set.names().get(index), Some(&name), "{set:?}");
            }
            assert!(set.names().len() <= MAX_STAGES && set.names().last() == Some(&"idle"));
        }
    }

    #[test]
    fn codes_round_trip_and_unknown_codes_are_none() {
        for role in [Role::Controller, Role::Plant, Role::Monitor, Role::Launcher] {
            assert_eq!(Role::from_code(role as u32), Some(role));
        }
        for (i, kind) in EventKind::ALL.into_iter().enumerate() {
            assert_eq!(kind as u32, i as u32 + 1, "codes are dense from 1");
            assert_eq!(EventKind::from_code(kind as u32), Some(kind));
        }
        let names: std::collections::BTreeSet<_> = EventKind::ALL.iter().map(|k| k.name()).collect();
        assert_eq!(names.len(), EventKind::ALL.len(), "names are distinct");
        for phase in [Phase::Ready, Phase::Running, Phase::Finished, Phase::Faulted] {
            assert_eq!(Phase::from_code(phase as u32), Some(phase));
        }
        assert_eq!(Role::from_code(0), None);
        assert_eq!(EventKind::from_code(99), None);
        assert_eq!(Phase::from_code(u32::MAX), None);
    }

    #[test]
    fn service_names_are_scoped_by_rig() {
        let a = ServiceNames::for_rig("a");
        let b = ServiceNames::for_rig("b");
        assert_eq!(a.state, "twip/a/state");
        assert_ne!(a.torque, b.torque);
    }

    #[test]
    fn payloads_have_no_implicit_padding() {
        // Sizes are the sums of the fields: nothing uninitialized crosses a process boundary.
        // seq, sampled, sent, start; X; torque; acting issued and since; flags, reserved.
        assert_eq!(std::mem::size_of::<StateSample>(), 4 * 8 + 4 * 8 + 8 + 2 * 8 + 8);
        assert_eq!(std::mem::size_of::<TorqueSample>(), 10 * 8 + 8);
        assert_eq!(std::mem::size_of::<LatencySummary>(), 9 * 8);
        assert_eq!(std::mem::size_of::<RigEvent>(), 8 + 8 + 8 + 8);
        assert_eq!(std::mem::size_of::<Heartbeat>(), 8 + 8 + 16);
        // seq, sent_ns; role, is_final; 9 counters; 7 latency summaries; 5 CPU figures and 4
        // external counters; stage set and count; the stages.
        assert_eq!(
            std::mem::size_of::<TimingStats>(),
            2 * 8
                + 2 * 4
                + 9 * 8
                + 7 * std::mem::size_of::<LatencySummary>()
                + 9 * 8
                + 2 * 4
                + MAX_STAGES * std::mem::size_of::<LatencySummary>()
        );
        for set in [StageSet::Controller, StageSet::Plant, StageSet::Bridge] {
            assert_eq!(StageSet::from_code(set as u32), Some(set));
            assert!(set.names().len() <= MAX_STAGES);
            assert_eq!(set.names().last(), Some(&"idle"));
        }
    }
}
