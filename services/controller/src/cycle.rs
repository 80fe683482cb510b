//! One control period: the sample of this deadline waited for, the checks on it, one
//! [`Controller::step`], the torque published and the period's timing booked.

use crate::external::{ExternalLaw, Reply, StateIn};
use crate::operate::LiveParams;
use crate::pacing;
use crate::ports::Ports;
use crate::redesign::Redesigner;
use crate::{FROZEN_SENSOR_SAMPLES, stop_outcome};
use std::sync::atomic::{AtomicBool, Ordering};
use twip_common::exit::RigExit;
use twip_common::health::{Watchdog, all_finite};
use twip_common::service::{STATS_PERIOD_NS, is_stall};
use twip_common::supervision;
use twip_common::timing::LoopStats;
use twip_common::transport::publish;
use twip_config::faults::{FaultClock, FaultSchedule, controller_faults};
use twip_config::{RealTime, Scenario, TriggerName};
use twip_controller::{Controller, Design, Measurement, StepStatus};
use twip_runtime::{PeriodicLoop, Tick, monotonic_now_ns, sleep_until_ns};
use twip_shared_types::payload::{EventKind, Phase, Role, STATE_FINISHED, StateSample, TorqueSample};

/// The controller's stages ([`twip_shared_types::payload::StageSet::Controller`]): the wait for
/// the cycle's sample (with `trigger = "sample"` the wait is before the wake-up, in the idle
/// stage), the checks and the step (with an external law: the exchange with it), the torque
/// published, the timing booked (heartbeat, stats report); the rest is idle.
pub(crate) use twip_shared_types::payload::stage::controller as stage;

/// The control loop's state, from the start instant to the end of the run.
pub(crate) struct Control<'a> {
    scenario: &'a Scenario,
    rt: &'a RealTime,
    faults: &'a FaultSchedule,
    stop: &'a AtomicBool,
    /// The nominal cycle: the control period, or the sample period when samples pace the step.
    period: u64,
    start_ns: u64,
    /// `controller.trigger`: the deadlines of `timer`, or each state sample, pace the step.
    trigger: TriggerName,
    /// `trigger = "sample"`: what the wait for the cycle's sample brought in, for the cycle.
    paced: Inbox,
    /// `trigger = "sample"`: the samples published before the start were dropped.
    paced_started: bool,
    /// `trigger = "sample"`: without a sample by then the cycle runs on the newest (stale) one.
    paced_due_ns: u64,
    /// Each cycle wakes this long before its sample instant (the plant's, on the same grid)
    /// and waits for the sample there, so only the transport and the wait separate the two.
    lead: u64,
    pub(crate) controller: Controller,
    pub(crate) redesigner: Option<Redesigner>,
    pub(crate) timer: PeriodicLoop,
    pub(crate) stats: LoopStats,
    watchdog: Watchdog,
    newest: Option<StateSample>,
    seq: u64,
    next_stats_ns: u64,
    pub(crate) foreign_samples: bool,
    budget_reported: bool,
    fault_clock: FaultClock,
    frozen: FrozenSensorCheck,
    /// In a burst of rejected samples (one event per burst).
    rejecting: bool,
    /// `controller.law = "external"`: the user's controller, behind this process's checks.
    pub(crate) external: Option<ExternalLaw>,
    /// Live parameters (`twip-rig param`) of a built-in law.
    live: Option<LiveParams>,
    /// When the external controller's last command passed (the motion start before the first).
    last_external_ns: u64,
    /// States sent to the external controller since its last command passed.
    external_misses_in_row: u64,
}

/// What one wait for the sample brought in.
#[derive(Default)]
struct Inbox {
    /// A new state sample was accepted.
    fresh: bool,
    /// A foreign publisher was seen for the first time.
    foreign_first: bool,
    /// A non-finite value of a rejected sample.
    rejected: Option<f64>,
    /// New state samples accepted (the newest is used, the others were superseded).
    accepted: u64,
}

impl<'a> Control<'a> {
    /// The loop of a motion starting at `start_ns`, with `stats` made before the memory was
    /// locked and the redesign worker started before the scheduling.
    pub(crate) fn new(
        scenario: &'a Scenario,
        stop: &'a AtomicBool,
        design: Design,
        start_ns: u64,
        stats: LoopStats,
        redesigner: Option<Redesigner>,
        external: Option<ExternalLaw>,
    ) -> anyhow::Result<Self> {
        let rt = &scenario.realtime;
        let period = scenario.controller_cycle_ns();
        let controller = scenario.controller(design, start_ns);
        let lead = scenario.controller_wake_lead_ns();
        let timer = PeriodicLoop::new(period, start_ns.saturating_sub(lead))?;
        Ok(Self {
            scenario,
            rt,
            faults: &scenario.faults,
            stop,
            period,
            start_ns,
            trigger: rt.trigger,
            paced: Inbox::default(),
            paced_started: false,
            paced_due_ns: 0,
            lead,
            controller,
            redesigner,
            timer,
            stats,
            watchdog: Watchdog::new(rt.plant_timeout_ns, start_ns),
            newest: None,
            seq: 0,
            next_stats_ns: start_ns + STATS_PERIOD_NS,
            foreign_samples: false,
            budget_reported: false,
            fault_clock: FaultClock::default(),
            frozen: FrozenSensorCheck::default(),
            rejecting: false,
            external,
            live: None,
            last_external_ns: start_ns,
            external_misses_in_row: 0,
        })
    }

    /// The same loop taking live parameter changes from `live` (`twip-rig param`).
    pub(crate) fn with_live_params(mut self, live: Option<LiveParams>) -> Self {
        self.live = live;
        self
    }

    /// One control period woken at `tick`; the run's outcome when it was the last.
    pub(crate) fn cycle(&mut self, ports: &mut Ports<impl Fn(u64) -> bool>, tick: Tick) -> Option<RigExit> {
        self.stats.woke(&tick);
        // Periods a late wake-up skipped got no command.
        self.stats.periods_without_command += tick.skipped;
        if is_stall(tick.lateness_ns, self.period) {
            ports
                .events
                .send(tick.woke_ns, EventKind::Stalled, tick.lateness_ns as f64 / 1e9);
        }
        let since_start = tick.woke_ns.saturating_sub(self.start_ns);
        let events = &ports.events;
        self.fault_clock
            .update(self.faults, Role::Controller, since_start, |edge| {
                events.fault(tick.woke_ns, edge.event())
            });
        let (stall_until, nan_torque) = controller_faults(self.faults, since_start);
        if let Some(until) = stall_until {
            // The schedule's controller stall: the loop blocks, as a real stall would.
            sleep_until_ns(self.start_ns + until);
            // Booked as the compute it stands for.
            self.stats.mark(stage::COMPUTE, monotonic_now_ns());
            return None;
        }
        if self.stop.load(Ordering::Relaxed) {
            let outcome = stop_outcome();
            ports.events.send(tick.woke_ns, supervision::stop_event(), 0.0);
            return Some(outcome);
        }
        let inbox = match self.trigger {
            TriggerName::Clock => self.wait_for_sample(ports, &tick),
            TriggerName::Sample => std::mem::take(&mut self.paced),
        };
        let now = monotonic_now_ns();
        self.stats.mark(stage::WAIT, now);
        if let Some(outcome) = self.check_inbox(ports, &inbox, now) {
            return Some(outcome);
        }
        let Some(sample) = self.newest else {
            self.stats.periods_without_command += 1;
            return None;
        };
        if sample.flags & STATE_FINISHED != 0 {
            return Some(RigExit::Finished);
        }
        if inbox.fresh && self.frozen.note(&sample.state) {
            tracing::error!(
                "controller: the same state for {FROZEN_SENSOR_SAMPLES} samples in a row: the sensor is frozen; \
                 commanding stops"
            );
            ports
                .events
                .send(now, EventKind::FrozenSensor, FROZEN_SENSOR_SAMPLES as f64);
            return Some(RigExit::SensorFrozen);
        }
        if self.external.is_some() {
            let (outcome, done) = self.relay(ports, &sample, now, nan_torque);
            self.stats.mark(stage::COMPUTE, monotonic_now_ns());
            self.book(ports, &tick, &sample, now, done);
            return outcome;
        }
        self.command(ports, &sample, now, nan_torque);
        self.book(ports, &tick, &sample, now, monotonic_now_ns());
        None
    }

    /// `controller.law = "external"`: the state to the external controller, its command (if one
    /// passes the checks by the reply deadline) to the plant. Returns the run's outcome when the
    /// client failed, and when this process's own work ended (the state sent: the lateness
    /// budget is the rig's, the client's time is its own statistic).
    fn relay(
        &mut self,
        ports: &Ports<impl Fn(u64) -> bool>,
        sample: &StateSample,
        now: u64,
        nan_torque: bool,
    ) -> (Option<RigExit>, u64) {
        let (Some(law), Some(config)) = (self.external.as_mut(), self.scenario.external.as_ref()) else {
            return (None, monotonic_now_ns());
        };
        if let Some(status) = law.client_exited() {
            tracing::error!(
                "controller: the external controller `{}` exited ({status}) at t = {:.3} s; commanding stops",
                law.describe(),
                (now.saturating_sub(self.start_ns)) as f64 / 1e9
            );
            ports
                .events
                .send(now, EventKind::ExternalFault, f64::from(RigExit::ExternalFailed.code()));
            return (Some(RigExit::ExternalFailed), monotonic_now_ns());
        }
        let input = StateIn {
            sampled_ns: sample.sampled_ns,
            state: sample.state,
            applied_torque_nm: sample.applied_torque_nm,
            acting: (sample.acting_issued_ns, sample.acting_since_ns),
        };
        let deadline = now + config.reply_timeout_ns;
        let sent_at = monotonic_now_ns();
        let until_deadline = || monotonic_now_ns() >= deadline;
        let reply = law.exchange(&input, now, deadline, monotonic_now_ns, until_deadline, false);
        if std::mem::take(&mut law.foreign_first) {
            self.foreign_samples = true;
            ports.events.send(now, EventKind::ForeignSample, law.foreign as f64);
        }
        let stats = &mut self.stats;
        match reply {
            Reply::Accepted { torque_nm, received_ns } => {
                stats.external_latency.record(received_ns.saturating_sub(sent_at));
                stats.external.accepted += 1;
                self.last_external_ns = received_ns;
                self.external_misses_in_row = 0;
                // Stamped when it passes, not when the state went out: the client's time is in
                // the delay the plant applies, as a real robot's computation would be.
                let acts_at_ns =
                    received_ns + twip_shared_types::seconds_to_ns(self.scenario.file.controller.design_delay_s);
                let command = TorqueSample {
                    seq: self.seq,
                    issued_ns: received_ns,
                    acts_at_ns,
                    sent_ns: monotonic_now_ns(),
                    state_seq: sample.seq,
                    state_sampled_ns: sample.sampled_ns,
                    torque_nm: if nan_torque { f64::NAN } else { torque_nm },
                    u0_nm: torque_nm,
                    u1_nm: 0.0,
                    s: 0.0,
                    status: status_code(StepStatus::Ok),
                    reserved: 0,
                };
                publish(&ports.torque_pub, command);
                self.seq += 1;
            }
            Reply::Missed | Reply::Rejected => {
                self.external_misses_in_row += 1;
                stats.external.missed += 1;
                stats.periods_without_command += 1;
            }
        }
        stats.external.late = law.check.rejected.late();
        stats.external.rejected = law.check.rejected.invalid() + law.foreign;
        let done = sent_at;
        let now = monotonic_now_ns();
        if law.silent(self.last_external_ns, now, self.external_misses_in_row) {
            tracing::error!(
                "controller: external controller `{}` silent at t = {:.3} s: no accepted command for {:.1} ms \
                 (controller.external.timeout_s); zero torque, the run ends",
                law.describe(),
                (self.last_external_ns.saturating_sub(self.start_ns)) as f64 / 1e9,
                (now - self.last_external_ns) as f64 / 1e6
            );
            self.send_zero_torque(ports, sample, now);
            // Stamped when the silence began, as a peer's silence is.
            let began = self.last_external_ns;
            let code = f64::from(RigExit::ExternalSilent.code());
            ports.events.send(began, EventKind::ExternalFault, code);
            return (Some(RigExit::ExternalSilent), done);
        }
        (None, done)
    }

    /// An explicit zero command: the safe state on a failed external controller.
    fn send_zero_torque(&mut self, ports: &Ports<impl Fn(u64) -> bool>, sample: &StateSample, now: u64) {
        publish(
            &ports.torque_pub,
            TorqueSample {
                seq: self.seq,
                issued_ns: now,
                acts_at_ns: now,
                sent_ns: now,
                state_seq: sample.seq,
                state_sampled_ns: sample.sampled_ns,
                ..TorqueSample::default()
            },
        );
        self.seq += 1;
    }

    /// The next cycle's wake-up: the next deadline of the grid, or (`trigger = "sample"`) the
    /// next state sample's arrival.
    pub(crate) fn next_tick(&mut self, ports: &mut Ports<impl Fn(u64) -> bool>) -> Tick {
        match self.trigger {
            TriggerName::Clock => self.timer.wait_next(),
            TriggerName::Sample => self.wait_for_next_sample(ports),
        }
    }

    /// `trigger = "sample"`: waits (busy-polling or asleep on the plant's event) until a state
    /// sample arrives, a rejected or foreign one, or a stop is asked for. A sample later than
    /// [`pacing::next_due_ns`] gives a stale cycle on the newest one, as the clock's would: the
    /// plant is commanded on until the watchdog says it is lost.
    fn wait_for_next_sample(&mut self, ports: &mut Ports<impl Fn(u64) -> bool>) -> Tick {
        if !self.paced_started {
            // The first cycle as the clock's: at the start; what was published before is dropped.
            sleep_until_ns(self.start_ns.saturating_sub(self.lead));
            self.drain(ports, &mut Inbox::default());
            self.paced_started = true;
            self.paced_due_ns = pacing::next_due_ns(self.start_ns, self.period, true);
        }
        let mut inbox = Inbox::default();
        let now = loop {
            self.drain(ports, &mut inbox);
            let now = monotonic_now_ns();
            let news = inbox.fresh || inbox.rejected.is_some() || inbox.foreign_first;
            if news || now >= self.paced_due_ns || self.stop.load(Ordering::Relaxed) {
                break now;
            }
            if !(ports.state_ready)(self.paced_due_ns - now) {
                std::hint::spin_loop();
            }
        };
        let published = self.newest.filter(|_| inbox.fresh).map(|s| s.sent_ns);
        let tick = pacing::sample_tick(self.stats.cycles, published, now, inbox.accepted);
        self.paced_due_ns = pacing::next_due_ns(now, self.period, inbox.fresh);
        self.paced = inbox;
        tick
    }

    /// Takes the state samples that arrived into `inbox`: the armed plant's finite ones, in
    /// sequence, the newest kept; rejected and foreign ones counted.
    fn drain(&mut self, ports: &mut Ports<impl Fn(u64) -> bool>, inbox: &mut Inbox) {
        ports.state_origin.drain(
            &ports.state_sub,
            |s| {
                if !all_finite(&s.state) {
                    self.stats.rejected_samples += 1;
                    inbox.rejected = s.state.iter().copied().find(|v| !v.is_finite());
                    return;
                }
                if self.stats.sequence.accept(s.seq) {
                    self.newest = Some(s);
                    inbox.fresh = true;
                    inbox.accepted += 1;
                }
            },
            |_, first| {
                self.stats.foreign_samples += 1;
                inbox.foreign_first |= first;
            },
        );
    }

    /// The plant samples on the same grid: waits (busy-polling or asleep on the plant's event,
    /// bounded by `sample_wait_s` either way) for the sample of this deadline, so the command
    /// is computed from a state as fresh as the transport allows.
    fn wait_for_sample(&mut self, ports: &mut Ports<impl Fn(u64) -> bool>, tick: &Tick) -> Inbox {
        let mut inbox = Inbox::default();
        let sample_due_ns = tick.deadline_ns + self.lead;
        let wait_until = sample_due_ns + self.rt.sample_wait_ns;
        loop {
            self.drain(ports, &mut inbox);
            let current = self
                .newest
                .is_some_and(|s| s.sampled_ns >= sample_due_ns || s.flags & STATE_FINISHED != 0);
            let now = monotonic_now_ns();
            if current || now >= wait_until {
                return inbox;
            }
            if !(ports.state_ready)(wait_until - now) {
                std::hint::spin_loop();
            }
        }
    }

    /// Reports rejected (one event per burst) and foreign samples, feeds the watchdog; the
    /// outcome when the plant is lost.
    fn check_inbox(&mut self, ports: &Ports<impl Fn(u64) -> bool>, inbox: &Inbox, now: u64) -> Option<RigExit> {
        match inbox.rejected {
            Some(value) if !self.rejecting => ports.events.send(now, EventKind::SampleRejected, value),
            _ => {}
        }
        self.rejecting = inbox.rejected.is_some();
        if inbox.foreign_first {
            self.foreign_samples = true;
            ports
                .events
                .send(now, EventKind::ForeignSample, self.stats.foreign_samples as f64);
        }
        if inbox.fresh {
            self.watchdog.feed(now);
        } else {
            self.stats.stale_cycles += 1;
        }
        if self.watchdog.expired(now) {
            let silence = self.watchdog.silence_ns(now) as f64 / 1e9;
            tracing::error!("controller: no state sample for {silence:.3} s: the plant is lost; commanding stops");
            ports.events.send(now, EventKind::PlantLost, silence);
            return Some(RigExit::ServiceFailed);
        }
        None
    }

    /// The control law, one step (eqs. 14–19 on the predictor state of Theorem 1), and the
    /// torque published; `nan_torque`: the fault schedule's non-finite command.
    fn command(&mut self, ports: &Ports<impl Fn(u64) -> bool>, sample: &StateSample, now: u64, nan_torque: bool) {
        // When commands really acted (a measured delay learns from it), and a re-solved design
        // swapped in here, between two steps.
        if sample.acting_issued_ns != 0 {
            self.controller
                .observe_acting(sample.acting_issued_ns, sample.acting_since_ns);
        }
        if let Some(redesigner) = self.redesigner.as_mut() {
            redesigner.at_cycle_boundary(&mut self.controller);
        }
        if let Some(seq) = self
            .live
            .as_mut()
            .and_then(|l| l.at_cycle_boundary(&mut self.controller, now))
        {
            ports.events.send(now, EventKind::ParamChanged, seq as f64);
        }
        let out = self.controller.step(
            &Measurement {
                sampled_ns: sample.sampled_ns,
                state: sample.state,
            },
            now,
        );
        let sent_ns = monotonic_now_ns();
        self.stats.mark(stage::COMPUTE, sent_ns);
        let command = TorqueSample {
            seq: self.seq,
            issued_ns: out.issued_ns,
            acts_at_ns: out.acts_at_ns,
            sent_ns,
            state_seq: sample.seq,
            state_sampled_ns: sample.sampled_ns,
            torque_nm: if nan_torque { f64::NAN } else { out.torque_nm },
            u0_nm: out.u0,
            u1_nm: out.u1,
            s: out.s,
            status: status_code(out.status),
            reserved: 0,
        };
        publish(&ports.torque_pub, command);
        self.seq += 1;
    }

    /// Books the period: the sample's age, its lateness against the budget, the miss budget,
    /// the heartbeat and the periodic report.
    fn book(
        &mut self,
        ports: &mut Ports<impl Fn(u64) -> bool>,
        tick: &Tick,
        sample: &StateSample,
        now: u64,
        done: u64,
    ) {
        let rt = self.rt;
        self.stats.mark(stage::PUBLISH, done);
        self.stats.sample_age.record(now.saturating_sub(sample.sampled_ns));
        if self.stats.done(tick, done, rt.lateness_budget_ns) {
            self.stats.periods_without_command += 1; // the command came too late for its period
        }
        let fraction = self.stats.periods_without_command as f64 / self.budget_periods(done).max(1) as f64;
        if !self.budget_reported && fraction > rt.max_deadline_miss_fraction {
            self.budget_reported = true;
            tracing::error!(
                "controller: {} control periods without a fresh command ({:.2} % of the run) exceed \
                 rig.max_deadline_miss_fraction = {}",
                self.stats.periods_without_command,
                100.0 * fraction,
                rt.max_deadline_miss_fraction
            );
            ports.events.send(done, EventKind::DeadlineBudgetExceeded, fraction);
        }
        ports.beacon.poll(done, Phase::Running);
        if done >= self.next_stats_ns {
            publish(&ports.stats_pub, self.stats.report(done, false));
            self.next_stats_ns = done + STATS_PERIOD_NS;
        }
        self.stats.mark(stage::BOOK, monotonic_now_ns());
    }

    /// The periods the miss budget is a fraction of: the whole run's; until stopped, those so
    /// far (at least a minute's, so that one early miss is not a blown budget).
    fn budget_periods(&self, now: u64) -> u64 {
        if self.scenario.until_stopped() {
            (now.saturating_sub(self.start_ns) / self.period).max(60_000_000_000 / self.period)
        } else {
            self.scenario.duration_ns / self.period
        }
    }
}

/// Counts fresh samples whose state repeats the previous one bit for bit while its velocities
/// are not zero: a moving pendulum cannot be in the same state twice, a resting one can.
#[derive(Default)]
struct FrozenSensorCheck {
    last: Option<[u64; 4]>,
    repeats: u64,
}

impl FrozenSensorCheck {
    /// Notes a fresh sample's state; true once it repeated [`FROZEN_SENSOR_SAMPLES`] times.
    fn note(&mut self, state: &[f64; 4]) -> bool {
        let bits = state.map(f64::to_bits);
        let moving = state[1] != 0.0 || state[3] != 0.0;
        if moving && self.last == Some(bits) {
            self.repeats += 1;
        } else {
            self.repeats = 0;
            self.last = Some(bits);
        }
        self.repeats >= FROZEN_SENSOR_SAMPLES
    }
}

/// The step status as a wire code.
fn status_code(status: StepStatus) -> u32 {
    match status {
        StepStatus::Ok => 0,
        StepStatus::BeforeStart => 1,
        StepStatus::NonFiniteMeasurement => 2,
        StepStatus::MeasurementTooOld => 3,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_moving_state_that_repeats_is_a_frozen_sensor() {
        let mut resting = FrozenSensorCheck::default();
        assert!(
            (0..100).all(|_| !resting.note(&[0.01, 0.0, 2.0, 0.0])),
            "at rest a state may repeat"
        );
        let mut frozen = FrozenSensorCheck::default();
        let moving = [0.01, 0.2, 2.0, -0.1];
        let fired: Vec<bool> = (0..=FROZEN_SENSOR_SAMPLES).map(|_| frozen.note(&moving)).collect();
        assert_eq!(fired.iter().position(|f| *f), Some(FROZEN_SENSOR_SAMPLES as usize));
        let mut live = FrozenSensorCheck::default();
        assert!((0..100).all(|i| !live.note(&[0.01, 0.2 + f64::from(i) * 1e-9, 2.0, -0.1])));
    }
}
