//! One sensor period of the motion loop: faults, stop, commands in, the state sampled at the
//! wake-up and published, the model integrated ahead as far as no unsent command could act.

use crate::ports::Ports;
use crate::{safe_lookahead_ns, stop_outcome};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use twip_common::exit::RigExit;
use twip_common::health::{Watchdog, all_finite};
use twip_common::roles::OriginCheck;
use twip_common::service::{STATS_PERIOD_NS, is_stall};
use twip_common::supervision;
use twip_common::timing::LoopStats;
use twip_common::transport::{drain_with_origin, publish};
use twip_config::Scenario;
use twip_config::faults::{FaultClock, FaultSchedule, SensorFaults, command_stamp};
use twip_plant::Plant;
use twip_runtime::{LatencyStats, PeriodicLoop, Tick, monotonic_now_ns};
use twip_shared_types::operate::{OperatorRequest, ReplyStatus, RequestKind};
use twip_shared_types::payload::{
    EventKind, Phase, RigEvent, Role, STATE_FELL, STATE_FINISHED, STATE_ZERO_TORQUE, StageSet, operator_code,
};

/// The plant's stages ([`StageSet::Plant`]): the checks, requests and commands received; the
/// model integrated to the sample instant; the sample published; the model integrated ahead;
/// the timing booked (heartbeat, stats report); the rest is idle.
use twip_shared_types::payload::stage::plant as stage;

/// What the motion loop keeps, made before the memory is locked (so it is resident when the
/// loop first touches it) and long before the start instant: made at the start instant, it
/// made the first wake-up of every run about 1 ms late (the HDR histograms alone take that).
pub(crate) struct Records {
    stats: LoopStats,
    /// (stamp queued under, the command's own stamp, sampled_ns of the state it was computed
    /// from) of recent commands; a latency spike of the fault schedule queues a command later.
    origins: VecDeque<(u64, u64, u64)>,
    sensor_faults: SensorFaults,
}

impl Records {
    /// The plant's timing statistics, command history and sensor faults.
    pub(crate) fn new(scenario: &Scenario) -> Self {
        let mut stats = LoopStats::new(Role::Plant, scenario.realtime.sensor_period_ns)
            .with_stages(StageSet::Plant, scenario.realtime.trace_ns);
        // Both include a constant τ, which they never undercut: recorded above it, their
        // percentiles resolve what lies beyond τ to 0.1 % of that, not of τ (8 µs buckets at 10 ms).
        if scenario.plant.delay.is_constant() {
            let tau = scenario.plant.input_delay_ns;
            stats.achieved_delay = LatencyStats::above(tau);
            stats.sensor_to_actuation = LatencyStats::above(tau);
        }
        Self {
            stats,
            origins: VecDeque::with_capacity(256),
            sensor_faults: SensorFaults::new(),
        }
    }
}

/// The motion loop's state, from the start instant to the end of the run.
pub(crate) struct Motion<'a> {
    scenario: &'a Scenario,
    faults: &'a FaultSchedule,
    stop: &'a AtomicBool,
    loop_ns: u64,
    start_ns: u64,
    end_ns: u64,
    lookahead_ns: u64,
    pub(crate) plant: Plant,
    pub(crate) timer: PeriodicLoop,
    pub(crate) stats: LoopStats,
    origins: VecDeque<(u64, u64, u64)>,
    sensor_faults: SensorFaults,
    /// Fed with each accepted command's own stamp: torque stops timeout after the last stamp.
    watchdog: Watchdog,
    zero_torque_latched: bool,
    /// The run's outcome so far: a lost controller does not end the loop, a fall after it
    /// does not change it.
    outcome: RigExit,
    pub(crate) foreign_commands: bool,
    last_queued_ns: u64,
    fault_clock: FaultClock,
    next_stats_ns: u64,
}

impl<'a> Motion<'a> {
    /// The loop of a motion starting at `start_ns` (its first deadline), with `records` made
    /// before the memory was locked.
    pub(crate) fn new(
        scenario: &'a Scenario,
        stop: &'a AtomicBool,
        start_ns: u64,
        records: Records,
    ) -> anyhow::Result<Self> {
        let rt = &scenario.realtime;
        let plant = Plant::new(scenario.plant, start_ns);
        let end_ns = scenario.run_end_ns(start_ns);
        let lookahead_ns = safe_lookahead_ns(&scenario.plant);
        let timer = PeriodicLoop::new(rt.sensor_period_ns, start_ns)?;
        Ok(Self {
            scenario,
            faults: &scenario.faults,
            stop,
            loop_ns: rt.sensor_period_ns,
            start_ns,
            end_ns,
            lookahead_ns,
            plant,
            timer,
            stats: records.stats,
            origins: records.origins,
            sensor_faults: records.sensor_faults,
            watchdog: Watchdog::new(rt.controller_timeout_ns, start_ns),
            zero_torque_latched: false,
            outcome: RigExit::Finished,
            foreign_commands: false,
            last_queued_ns: 0,
            fault_clock: FaultClock::default(),
            next_stats_ns: start_ns + STATS_PERIOD_NS,
        })
    }

    /// One sensor period woken at `tick`; the run's outcome when it was the last.
    pub(crate) fn cycle(&mut self, ports: &mut Ports, tick: Tick) -> Option<RigExit> {
        let now = tick.woke_ns;
        self.stats.woke(&tick);
        if is_stall(tick.lateness_ns, self.loop_ns) {
            ports
                .events
                .send(now, EventKind::Stalled, tick.lateness_ns as f64 / 1e9);
        }
        let since_start = now.saturating_sub(self.start_ns);
        let events = &ports.events;
        self.fault_clock.update(self.faults, Role::Plant, since_start, |edge| {
            events.fault(now, edge.event())
        });
        if self.stop.load(Ordering::Relaxed) {
            self.plant.zero_torque();
            self.outcome = stop_outcome();
            ports.events.send(now, supervision::stop_event(), 0.0);
            return Some(self.outcome);
        }
        if let Some(outcome) = self.operator_stop(ports, now) {
            return Some(outcome);
        }
        if let Some(code) = recording_failure(ports, now) {
            self.plant.zero_torque();
            tracing::error!("plant: the monitor cannot record (OS error {code}): zero torque, the run stops");
            ports.events.send(now, EventKind::Stopped, code);
            self.outcome = RigExit::RecordingFailed;
            ports.states.send(now, self.plant.state(), 0.0, STATE_FINISHED);
            return Some(self.outcome);
        }
        self.take_commands(ports, now, since_start);
        let finished = self.sample_and_integrate(ports, &tick);
        let done = monotonic_now_ns();
        self.stats.mark(stage::LOOKAHEAD, done);
        self.stats.done(&tick, done, self.loop_ns);
        ports.beacon.poll(done, Phase::Running);
        if done >= self.next_stats_ns {
            publish(&ports.stats_pub, self.stats.report(done, false));
            self.next_stats_ns = done + STATS_PERIOD_NS;
        }
        self.stats.mark(stage::BOOK, monotonic_now_ns());
        finished.then_some(self.outcome)
    }

    /// An operator's stop or emergency stop (`twip-rig stop [--estop]`), if one came: zero torque
    /// latched at once, the last sample says the run is over, the requester is answered; the run's
    /// outcome. An e-stop among the requests wins; anything else is answered as invalid.
    fn operator_stop(&mut self, ports: &mut Ports, now: u64) -> Option<RigExit> {
        let (kind, request) = ports.stops.poll_stop(STOPS_ONLY)?;
        self.plant.zero_torque();
        self.zero_torque_latched = true;
        let when = format!("at t = {:.3} s", now.saturating_sub(self.start_ns) as f64 / 1e9);
        self.outcome = answer_stop(ports, kind, &request, now, self.plant.state(), &when);
        Some(self.outcome)
    }

    /// Queues the commands that arrived, under their own stamps, from the armed controller
    /// only; rejected and foreign ones are counted and reported.
    fn take_commands(&mut self, ports: &mut Ports, now: u64, since_start: u64) {
        let mut rejected = None;
        let mut foreign_first = false;
        let latest_valid_stamp = now + self.loop_ns;
        ports.torque_origin.drain(
            &ports.torque_sub,
            |cmd| {
                if !all_finite(&[cmd.torque_nm]) || cmd.issued_ns == 0 || cmd.issued_ns > latest_valid_stamp {
                    self.stats.rejected_samples += 1;
                    rejected = Some(cmd.torque_nm);
                    return;
                }
                if !self.stats.sequence.accept(cmd.seq) {
                    return;
                }
                // A command the fault schedule drops never arrived: it feeds no watchdog.
                let Some(queued_ns) = command_stamp(self.faults, since_start, cmd.issued_ns, self.last_queued_ns)
                else {
                    return;
                };
                self.watchdog.feed(cmd.issued_ns);
                if self.zero_torque_latched {
                    return;
                }
                if self.plant.command(queued_ns, cmd.torque_nm) {
                    self.last_queued_ns = queued_ns;
                }
                if self.origins.len() == self.origins.capacity() {
                    self.origins.pop_front();
                }
                self.origins.push_back((queued_ns, cmd.issued_ns, cmd.state_sampled_ns));
            },
            |_, first| {
                self.stats.foreign_samples += 1;
                foreign_first |= first;
            },
        );
        if let Some(value) = rejected {
            ports.events.send(now, EventKind::SampleRejected, value);
        }
        if foreign_first {
            self.foreign_commands = true;
            ports
                .events
                .send(now, EventKind::ForeignSample, self.stats.foreign_samples as f64);
        }
    }

    /// The state is sampled now, at the wake-up: integrated up to this instant (with every
    /// command that acts before it already queued, so exact for any τ ≥ 0), published, and
    /// then integrated ahead only as far as no command still unsent could act. True at the end
    /// of the run or at a fall.
    fn sample_and_integrate(&mut self, ports: &mut Ports, tick: &Tick) -> bool {
        let next_deadline = tick.deadline_ns + (tick.skipped + 1) * self.loop_ns;
        let received_ns = monotonic_now_ns();
        self.stats.mark(stage::RECEIVE, received_ns);
        let sample_ns = received_ns.min(self.end_ns).max(self.plant.time_ns());
        let horizon_ns = (sample_ns + self.lookahead_ns).min(next_deadline).min(self.end_ns);
        let mut published = false;
        loop {
            let model_ns = self.plant.time_ns();
            self.watch(ports, model_ns);
            let target = if published { horizon_ns } else { sample_ns };
            if model_ns >= target {
                if published {
                    return false;
                }
                published = true;
                self.stats.mark(stage::INTEGRATE, monotonic_now_ns());
                let ended = self.publish_sample(ports, sample_ns);
                self.stats.mark(stage::PUBLISH, monotonic_now_ns());
                if ended {
                    return true;
                }
                continue;
            }
            self.plant.advance_until(target);
            self.note_started(ports);
            if self.fell(ports) {
                return true;
            }
        }
    }

    /// At every step's start and at the sample instant: the torque must not outlast the last
    /// command's stamp by more than the timeout.
    fn watch(&mut self, ports: &Ports, model_ns: u64) {
        if !self.zero_torque_latched && self.watchdog.expired(model_ns) {
            self.zero_torque_latched = true;
            self.plant.zero_torque();
            let age = self.watchdog.silence_ns(model_ns) as f64 / 1e9;
            tracing::error!("plant: no torque command stamped within {age:.4} s: zero torque latched");
            ports.events.send(model_ns, EventKind::ControllerLost, age);
            self.outcome = RigExit::ServiceFailed;
        }
    }

    /// Publishes the state sampled at `sample_ns`; true when it is the run's last. The sensor
    /// faults of the schedule act on what is published; the last sample of the run is always
    /// sent, so the peers learn the end.
    fn publish_sample(&mut self, ports: &mut Ports, sample_ns: u64) -> bool {
        let ended = sample_ns >= self.end_ns;
        let mut flags = if self.zero_torque_latched { STATE_ZERO_TORQUE } else { 0 };
        if ended {
            flags |= STATE_FINISHED;
        }
        let state = self.plant.state();
        let sensed = self
            .sensor_faults
            .apply(self.faults, sample_ns.saturating_sub(self.start_ns), state);
        if let Some(sensed) = sensed.or(ended.then_some(state)) {
            ports
                .states
                .send(sample_ns, sensed, self.plant.motor_torque_nm(), flags);
        }
        if ended {
            ports
                .events
                .send(sample_ns, EventKind::Finished, self.scenario.duration_ns as f64 / 1e9);
        }
        ended
    }

    /// Records every command that started acting in the last step, even one a jittered
    /// successor overtook within it: the achieved delays show what was injected.
    fn note_started(&mut self, ports: &mut Ports) {
        while let Some((queued, since)) = self.plant.pop_started() {
            if let Some(&(_, issued, origin)) = self.origins.iter().rev().find(|(q, _, _)| *q == queued) {
                self.stats.achieved_delay.record(since.saturating_sub(issued));
                self.stats.sensor_to_actuation.record(since.saturating_sub(origin));
                ports.states.started(issued, since);
            }
        }
    }

    /// True when the pendulum fell in the last step: its state published, the fall reported.
    fn fell(&mut self, ports: &mut Ports) -> bool {
        let Some(fall) = self.plant.fall() else {
            return false;
        };
        let mut flags = STATE_FELL | STATE_FINISHED;
        if self.zero_torque_latched {
            flags |= STATE_ZERO_TORQUE;
        }
        ports
            .states
            .send(fall.at_ns, self.plant.state(), self.plant.motor_torque_nm(), flags);
        tracing::warn!("plant: the pendulum fell (φ = {:.3} rad)", fall.phi_rad);
        ports.events.send(fall.at_ns, EventKind::Fell, fall.phi_rad);
        if self.outcome == RigExit::Finished {
            self.outcome = RigExit::Fell;
        }
        true
    }
}

/// A recorder that cannot record stops the run (nothing unrecorded happens on a rig): the OS
/// error code of a recording failure the monitor role's holder reported.
fn recording_failure(ports: &mut Ports, now: u64) -> Option<f64> {
    let mut recording_failed = None;
    ports.monitor_events.arm_pending(now);
    let monitor_events = &mut ports.monitor_events;
    drain_with_origin(&ports.event_sub, |e: RigEvent, publisher| {
        if e.source == Role::Monitor as u32
            && EventKind::from_code(e.kind) == Some(EventKind::RecordingFailed)
            && monitor_events.check(publisher) == OriginCheck::Accepted
        {
            recording_failed = Some(e.value);
        }
    });
    recording_failed
}

/// What the plant answers a request on the stop service that is not a stop.
pub(crate) const STOPS_ONLY: &str = "the plant takes stop and e-stop requests only";

/// Ends the run on an operator's stop or e-stop (`kind`, from `request`) in the cycle of `now`,
/// `when` in words: the event naming who asked, a last sample of `state` under zero torque that
/// says the run is over, the requester's answer stamped with the latch's instant; the run's
/// outcome (operator_stop or emergency_stop).
pub(crate) fn answer_stop(
    ports: &mut Ports,
    kind: RequestKind,
    request: &OperatorRequest,
    now: u64,
    state: [f64; 4],
    when: &str,
) -> RigExit {
    let who = operator_code(request.requester, request.requester_pid);
    let (event, outcome, what) = match kind {
        RequestKind::EmergencyStop => (EventKind::EmergencyStop, RigExit::EmergencyStop, "emergency stop"),
        _ => (EventKind::StopRequested, RigExit::OperatorStop, "stop"),
    };
    // The latch's own instant: `now` is the cycle's wake-up, which may precede the request.
    let latched_ns = monotonic_now_ns().max(now);
    ports.events.send(latched_ns, event, who);
    ports.states.send(now, state, 0.0, STATE_FINISHED | STATE_ZERO_TORQUE);
    ports.stops.reply(
        request,
        ReplyStatus::Done,
        latched_ns,
        &format!("{what} {when}: zero torque from this instant, the run ends"),
    );
    tracing::warn!(
        "plant: {what} {when} requested by an operator (pid {}): zero torque, the run ends",
        request.requester_pid
    );
    outcome
}
