//! The plant process: the TWIP model advanced in real time, with the injected delay and disturbances.
//!
//! The model's time is the wall clock. The loop wakes every sensor period on absolute deadlines
//! (a late wake-up catches up, never drifts). At each wake-up it takes the torque commands that
//! arrived and queues them in the core's delay line under their own stamps (a command stamped t
//! acts exactly from t + τ: the RK4 step containing that instant is split), integrates up to the
//! wake-up instant itself and publishes the state sampled there, so the plant's own wake-up
//! lateness is never part of a sample's age. Then it integrates ahead, but only as far as no
//! command still unsent could act: τ − [`IN_FLIGHT_GUARD_NS`] past the wake-up for a constant τ,
//! not at all for a varying one. Every command that reaches the plant within that guard of its
//! stamp therefore acts exactly τ after it, for every τ ≥ 0, τ = 0 included; one in flight
//! longer acts late, and the achieved-delay statistics show by how much.
//!
//! Safety: torque commands are accepted only from the controller that holds the rig's
//! controller role ([`Origin`]); anything else is rejected, counted and reported. A watchdog
//! latches zero torque at the first integrator step `plant.controller_timeout_s` after the last
//! command's own stamp (a real motor must not keep its last command), and so do a recording
//! failure of the monitor and the loss of the launcher.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use twip_common::exit::RigExit;
use twip_common::health::{Watchdog, all_finite};
use twip_common::roles::{Origin, OriginCheck};
use twip_common::service::{EventLog, STATS_PERIOD_NS, is_stall, linger};
use twip_common::supervision;
use twip_common::timing::LoopStats;
use twip_common::transport::{Beacon, Peers, RigNode, connect_now, drain, drain_with_origin, notify, publish};
use twip_config::Scenario;
use twip_config::WakeName;
use twip_config::faults::{FaultClock, SensorFaults, command_stamp};
use twip_plant::Plant;
use twip_runtime::{PeriodicLoop, monotonic_now_ns, sleep_until_ns};
use twip_shared_types::payload::{
    EventKind, Phase, RigEvent, Role, STATE_FELL, STATE_FINISHED, STATE_ZERO_TORQUE, StateSample, TimingStats,
    TorqueSample,
};

/// Delay between the moment every peer is ready and the motion start, so all of them see the
/// start instant before it comes.
const START_MARGIN_NS: u64 = 50_000_000;

/// Runs the plant process until the end of the run, a fall, a lost controller or `stop`.
pub fn run(scenario: &Scenario, stop: &AtomicBool) -> anyhow::Result<RigExit> {
    let rt = &scenario.realtime;
    let mut node = RigNode::create(&rt.rig_name, Role::Plant)?;
    let state_pub = node.publisher::<StateSample>(&node.names.state)?;
    let event_pub = node.publisher::<RigEvent>(&node.names.events)?;
    let stats_pub = node.publisher::<TimingStats>(&node.names.stats)?;
    let torque_sub = node.subscriber::<TorqueSample>(&node.names.torque, 64)?;
    let event_sub = node.subscriber::<RigEvent>(&node.names.events, 64)?;
    let mut beacon = Beacon::new(&node, Role::Plant)?;
    let mut peers = Peers::new(&node)?;
    // controller.wake = "event": the controller sleeps until told a state sample is out.
    let state_ready = match rt.wake {
        WakeName::Event => Some(node.notifier(&node.names.state_ready)?),
        WakeName::Poll => None,
    };
    let mut states = StateOut::new(state_pub, state_ready);
    node.announce(&[
        ("state", states.publisher.id().value()),
        ("events", event_pub.id().value()),
        ("stats", stats_pub.id().value()),
        ("heartbeat", beacon.publisher_id()),
    ])?;
    let mut torque_origin = Origin::new(&rt.rig_name, Role::Controller, "torque");
    let mut monitor_events = Origin::new(&rt.rig_name, Role::Monitor, "events");
    // What the motion loop keeps, made before the memory is locked (so it is resident when the
    // loop first touches it) and long before the start instant: made at the start instant, it
    // made the first wake-up of every run about 1 ms late (the HDR histograms alone take that).
    let loop_ns = rt.sensor_period_ns;
    let tau = scenario.plant.input_delay_ns;
    let mut stats = LoopStats::new(Role::Plant, loop_ns);
    // Both include a constant τ, which they never undercut: recorded above it, their percentiles
    // resolve what lies beyond τ to 0.1 % of that, not of τ (8 µs buckets at 10 ms).
    if scenario.plant.delay.is_constant() {
        stats.achieved_delay = twip_runtime::LatencyStats::above(tau);
        stats.sensor_to_actuation = twip_runtime::LatencyStats::above(tau);
    }
    // (stamp queued under, the command's own stamp, sampled_ns of the state it was computed
    // from) of recent commands; a latency spike of the fault schedule queues a command later.
    let mut origins: VecDeque<(u64, u64, u64)> = VecDeque::with_capacity(256);
    let mut sensor_faults = SensorFaults::new();
    let report = twip_runtime::rt_setup::apply(&rt.plant_rt);
    tracing::info!("plant scheduling: {report}");

    let events = EventLog::new(event_pub, Role::Plant);
    let initial = scenario.plant.initial_state;

    // Arming: publish the resting state until the controller (and the monitor) are up.
    let armed_at = monotonic_now_ns();
    let start_ns = loop {
        let now = monotonic_now_ns();
        if stop.load(Ordering::Relaxed) {
            return Ok(stop_outcome());
        }
        beacon.poll(now, Phase::Ready);
        peers.update(now);
        drain(&event_sub, |_| {});
        drain(&torque_sub, |_| {}); // commands before the start are meaningless
        states.send(now, initial, 0.0, 0);
        let fresh = 3 * twip_shared_types::payload::HEARTBEAT_PERIOD_NS;
        let controller = peers.is_up(Role::Controller, now, fresh);
        let monitor = !rt.wait_for_monitor || peers.is_up(Role::Monitor, now, fresh);
        if controller && monitor {
            break now + START_MARGIN_NS;
        }
        if now - armed_at > rt.connect_timeout_ns {
            anyhow::bail!(
                "no {} connected within rig.connect_timeout_s = {} s",
                if controller { "monitor" } else { "controller" },
                rt.connect_timeout_ns as f64 / 1e9
            );
        }
        sleep_until_ns(now + scenario.realtime.sensor_period_ns);
    };
    tracing::info!(
        "plant: all peers ready; the motion starts in {} ms",
        START_MARGIN_NS / 1_000_000
    );
    // The motion's set-up, before the start instant: its first deadline is that instant. Every
    // port connected and every peer's claim read now, or the first event (the motion start), the
    // first report and the first command would each cost the loop a few hundred µs then.
    events.connect();
    connect_now(&stats_pub);
    torque_origin.arm();
    monitor_events.arm();
    let mut plant = Plant::new(scenario.plant, start_ns);
    let end_ns = scenario.run_end_ns(start_ns);
    let lookahead_ns = safe_lookahead_ns(&scenario.plant);
    let mut timer = PeriodicLoop::new(loop_ns, start_ns)?;
    // Fed with each accepted command's own stamp: torque stops timeout after the last stamp.
    let mut watchdog = Watchdog::new(rt.controller_timeout_ns, start_ns);
    let mut zero_torque_latched = false;
    let mut outcome = RigExit::Finished;
    let mut foreign_commands = false;
    let mut last_queued_ns = 0;
    let faults = &scenario.faults;
    let mut fault_clock = FaultClock::default();
    let mut next_stats_ns = start_ns + STATS_PERIOD_NS;
    // Keep announcing the resting state, now with the start instant, until it comes.
    states.motion_start_ns = start_ns;
    loop {
        let now = monotonic_now_ns();
        if now >= start_ns {
            break;
        }
        states.send(now, initial, 0.0, 0);
        beacon.poll(now, Phase::Ready);
        sleep_until_ns((now + rt.sensor_period_ns).min(start_ns));
    }
    events.send(start_ns, EventKind::MotionStarted, 0.0);

    loop {
        let tick = timer.wait_next();
        let now = tick.woke_ns;
        stats.woke(&tick);
        if is_stall(tick.lateness_ns, loop_ns) {
            events.send(now, EventKind::Stalled, tick.lateness_ns as f64 / 1e9);
        }
        let since_start = now.saturating_sub(start_ns);
        fault_clock.update(faults, Role::Plant, since_start, |edge| events.fault(now, edge.event()));
        if stop.load(Ordering::Relaxed) {
            plant.zero_torque();
            outcome = stop_outcome();
            events.send(now, supervision::stop_event(), 0.0);
            break;
        }
        // A recorder that cannot record stops the run: nothing unrecorded happens on a rig.
        let mut recording_failed = None;
        monitor_events.arm_pending(now);
        drain_with_origin(&event_sub, |e: RigEvent, publisher| {
            if e.source == Role::Monitor as u32
                && EventKind::from_code(e.kind) == Some(EventKind::RecordingFailed)
                && monitor_events.check(publisher) == OriginCheck::Accepted
            {
                recording_failed = Some(e.value);
            }
        });
        if let Some(code) = recording_failed {
            plant.zero_torque();
            tracing::error!("plant: the monitor cannot record (OS error {code}): zero torque, the run stops");
            events.send(now, EventKind::Stopped, code);
            outcome = RigExit::RecordingFailed;
            states.send(now, plant.state(), 0.0, STATE_FINISHED);
            break;
        }
        // Commands that arrived, under their own stamps, from the armed controller only.
        let mut rejected = None;
        let mut foreign_first = false;
        let latest_valid_stamp = now + loop_ns;
        torque_origin.drain(
            &torque_sub,
            |cmd| {
                if !all_finite(&[cmd.torque_nm]) || cmd.issued_ns == 0 || cmd.issued_ns > latest_valid_stamp {
                    stats.rejected_samples += 1;
                    rejected = Some(cmd.torque_nm);
                    return;
                }
                if !stats.sequence.accept(cmd.seq) {
                    return;
                }
                // A command the fault schedule drops never arrived: it feeds no watchdog.
                let Some(queued_ns) = command_stamp(faults, since_start, cmd.issued_ns, last_queued_ns) else {
                    return;
                };
                watchdog.feed(cmd.issued_ns);
                if zero_torque_latched {
                    return;
                }
                if plant.command(queued_ns, cmd.torque_nm) {
                    last_queued_ns = queued_ns;
                }
                if origins.len() == origins.capacity() {
                    origins.pop_front();
                }
                origins.push_back((queued_ns, cmd.issued_ns, cmd.state_sampled_ns));
            },
            |_, first| {
                stats.foreign_samples += 1;
                foreign_first |= first;
            },
        );
        if let Some(value) = rejected {
            events.send(now, EventKind::SampleRejected, value);
        }
        if foreign_first {
            foreign_commands = true;
            events.send(now, EventKind::ForeignSample, stats.foreign_samples as f64);
        }

        // The state is sampled now, at the wake-up: integrated up to this instant (with every
        // command that acts before it already queued, so exact for any τ ≥ 0), published, and
        // then integrated ahead only as far as no command still unsent could act.
        let next_deadline = tick.deadline_ns + (tick.skipped + 1) * loop_ns;
        let sample_ns = monotonic_now_ns().min(end_ns).max(plant.time_ns());
        let horizon_ns = (sample_ns + lookahead_ns).min(next_deadline).min(end_ns);
        let mut finished = false;
        let mut published = false;
        loop {
            // At every step's start and at the sample instant: the torque must not outlast the
            // last command's stamp by more than the timeout.
            let model_ns = plant.time_ns();
            if !zero_torque_latched && watchdog.expired(model_ns) {
                zero_torque_latched = true;
                plant.zero_torque();
                let age = watchdog.silence_ns(model_ns) as f64 / 1e9;
                tracing::error!("plant: no torque command stamped within {age:.4} s: zero torque latched");
                events.send(model_ns, EventKind::ControllerLost, age);
                outcome = RigExit::ServiceFailed;
            }
            let target = if published { horizon_ns } else { sample_ns };
            if model_ns >= target {
                if published {
                    break;
                }
                published = true;
                let ended = sample_ns >= end_ns;
                let mut flags = if zero_torque_latched { STATE_ZERO_TORQUE } else { 0 };
                if ended {
                    flags |= STATE_FINISHED;
                }
                // The sensor faults of the schedule act on what is published; the last sample
                // of the run is always sent, so the peers learn the end.
                let state = plant.state();
                let sensed = sensor_faults.apply(faults, sample_ns.saturating_sub(start_ns), state);
                if let Some(sensed) = sensed.or(ended.then_some(state)) {
                    states.send(sample_ns, sensed, plant.motor_torque_nm(), flags);
                }
                if ended {
                    events.send(sample_ns, EventKind::Finished, scenario.duration_ns as f64 / 1e9);
                    finished = true;
                    break;
                }
                continue;
            }
            plant.advance_until(target);
            // Every command that started acting in this step, even one a jittered successor
            // overtook within it: the achieved delays show what was injected.
            while let Some((queued, since)) = plant.pop_started() {
                if let Some(&(_, issued, origin)) = origins.iter().rev().find(|(q, _, _)| *q == queued) {
                    stats.achieved_delay.record(since.saturating_sub(issued));
                    stats.sensor_to_actuation.record(since.saturating_sub(origin));
                    states.started(issued, since);
                }
            }
            if let Some(fall) = plant.fall() {
                let mut flags = STATE_FELL | STATE_FINISHED;
                if zero_torque_latched {
                    flags |= STATE_ZERO_TORQUE;
                }
                states.send(fall.at_ns, plant.state(), plant.motor_torque_nm(), flags);
                tracing::warn!("plant: the pendulum fell (φ = {:.3} rad)", fall.phi_rad);
                events.send(fall.at_ns, EventKind::Fell, fall.phi_rad);
                if outcome == RigExit::Finished {
                    outcome = RigExit::Fell;
                }
                finished = true;
                break;
            }
        }
        let done = monotonic_now_ns();
        stats.done(&tick, done, loop_ns);
        beacon.poll(done, Phase::Running);
        if done >= next_stats_ns {
            publish(&stats_pub, stats.report(done, false));
            next_stats_ns = done + STATS_PERIOD_NS;
        }
        if finished {
            break;
        }
    }
    if foreign_commands && outcome == RigExit::Finished {
        tracing::error!(
            "plant: {} torque commands came from a publisher other than the armed controller (all rejected)",
            stats.foreign_samples
        );
        outcome = RigExit::ForeignPublisher;
    }

    let now = monotonic_now_ns();
    publish(&stats_pub, stats.report(now, true));
    let phase = if outcome == RigExit::Finished {
        Phase::Finished
    } else {
        Phase::Faulted
    };
    beacon.send(now, phase);
    let a = stats.achieved_delay.summary();
    tracing::info!(
        "plant: {} steps; injected τ = {} µs achieved p50 {} µs, p99 {} µs; wake-up lateness p50 {} µs, p99 {} µs",
        stats.cycles,
        tau / 1000,
        a.p50_ns / 1000,
        a.p99_ns / 1000,
        stats.wake_lateness.summary().p50_ns / 1000,
        stats.wake_lateness.summary().p99_ns / 1000
    );
    linger(&mut beacon, phase, stop);
    Ok(outcome)
}

/// How long a command may be in flight (stamped by the controller, not yet drained here) and
/// still act exactly τ after its stamp: the plant integrates ahead of its wake-up by at most
/// τ minus this. One that takes longer acts late, and the achieved delays show by how much.
pub const IN_FLIGHT_GUARD_NS: u64 = 200_000;

/// How far past its wake-up the plant may integrate, ns: τ − [`IN_FLIGHT_GUARD_NS`] for a
/// constant τ (a command still unsent is stamped after the wake-up, so it acts after that);
/// zero when τ varies, since a draw may be any delay ≥ 0.
pub fn safe_lookahead_ns(plant: &twip_plant::PlantConfig) -> u64 {
    if plant.delay.is_constant() {
        plant.input_delay_ns.saturating_sub(IN_FLIGHT_GUARD_NS)
    } else {
        0
    }
}

/// The state samples going out: numbered, each carrying a command that started acting (the
/// oldest not yet reported: the controller measures its delay from them, every command in
/// turn, so jitter does not bias the estimate), an event-woken controller told of each.
struct StateOut {
    publisher: twip_common::transport::Pub<StateSample>,
    ready: Option<iceoryx2::port::notifier::Notifier<iceoryx2::service::ipc::Service>>,
    seq: u64,
    motion_start_ns: u64,
    /// (own stamp, acting since) of the commands that started acting, not yet reported.
    started: VecDeque<(u64, u64)>,
    last_reported: (u64, u64),
}

impl StateOut {
    fn new(
        publisher: twip_common::transport::Pub<StateSample>,
        ready: Option<iceoryx2::port::notifier::Notifier<iceoryx2::service::ipc::Service>>,
    ) -> Self {
        Self {
            publisher,
            ready,
            seq: 0,
            motion_start_ns: 0,
            started: VecDeque::with_capacity(64),
            last_reported: (0, 0),
        }
    }

    /// Notes a command (its own stamp) that started acting at `since_ns`.
    fn started(&mut self, issued_ns: u64, since_ns: u64) {
        if self.started.len() == self.started.capacity() {
            self.started.pop_front();
        }
        self.started.push_back((issued_ns, since_ns));
    }

    /// Publishes the state sampled at `sampled_ns` under the motor torque `torque_nm`.
    fn send(&mut self, sampled_ns: u64, state: [f64; 4], torque_nm: f64, flags: u32) {
        self.last_reported = self.started.pop_front().unwrap_or(self.last_reported);
        let (acting_issued_ns, acting_since_ns) = self.last_reported;
        self.seq += 1;
        publish(
            &self.publisher,
            StateSample {
                seq: self.seq - 1,
                sampled_ns,
                sent_ns: monotonic_now_ns(),
                motion_start_ns: self.motion_start_ns,
                state,
                applied_torque_nm: torque_nm,
                acting_issued_ns,
                acting_since_ns,
                flags,
                reserved: 0,
            },
        );
        if let Some(notifier) = &self.ready {
            notify(notifier);
        }
    }
}

/// Why a stop was requested: the launcher died, or Ctrl-C / SIGTERM.
fn stop_outcome() -> RigExit {
    if supervision::launcher_lost() {
        RigExit::LauncherLost
    } else {
        RigExit::Stopped
    }
}
