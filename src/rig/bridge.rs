//! The bridge process: the plant role played by real motors (`plant.backend = "hardware"`).
//!
//! It talks to the rig exactly as `twip-rig plant` does (the same services and payloads: state
//! samples out, torque commands in, events, timing statistics, heartbeats) and to a
//! microcontroller over a serial port (docs/serial-protocol.md) through the pure
//! [`BridgeCore`]: each state sample is the estimate from the IMU and the encoders, stamped with
//! the instant it was measured on CLOCK_MONOTONIC; each torque command waits `plant.input_delay_s`
//! and gets the matched disturbances added before it goes out. The motion starts once the bridge
//! has armed (controller alive, pendulum held upright, `armed = true`). Every exit path disarms:
//! a [`DisarmReason`] becomes an event and a distinct exit code ([`BridgeOutcome`]).

use crate::config::Scenario;
use crate::hw::serial;
use crate::rig::health::{Watchdog, all_finite};
use crate::rig::plant::EventLog;
use crate::rig::plant::linger;
use crate::rig::timing::LoopStats;
use crate::rig::transport::{Beacon, Peers, RigNode, publish};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use twip_bridge::arming::{DisarmReason, Transition};
use twip_bridge::core::{BridgeCore, Inputs};
use twip_bridge::host::{LinkEvent, wire_time_ns};
use twip_bridge::motors::SerialMotors;
use twip_runtime::{PeriodicLoop, monotonic_now_ns, sleep_until_ns};
use twip_shared_types::payload::{
    EventKind, HEARTBEAT_PERIOD_NS, Phase, PlantEvent, Role, STATE_FELL, STATE_FINISHED, STATE_ZERO_TORQUE,
    StateSample, TimingStats, TorqueSample,
};

/// How a bridge run ended; also its process exit code (the simulated plant's codes where they
/// mean the same).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BridgeOutcome {
    /// The run's duration passed.
    Finished = 0,
    /// |φ| passed the fall angle.
    Fell = 2,
    /// The controller went silent.
    ControllerLost = 3,
    /// The device reported a fault or refused to arm.
    DeviceFault = 20,
    /// The device went silent (link lost).
    DeviceSilent = 21,
    /// Too many bad frames.
    BadFrames = 22,
    /// A sensor stream stopped.
    StaleSensor = 23,
    /// The launcher went away.
    LauncherLost = 24,
    /// An error of the bridge (I/O, protocol).
    Error = 25,
    /// Stopped on request.
    Stopped = 130,
}

impl BridgeOutcome {
    /// The outcome of a disarm reason.
    pub fn of(reason: DisarmReason) -> Self {
        match reason {
            DisarmReason::Finished => Self::Finished,
            DisarmReason::FallAngle => Self::Fell,
            DisarmReason::ControllerSilence => Self::ControllerLost,
            DisarmReason::DeviceFault => Self::DeviceFault,
            DisarmReason::DeviceSilence => Self::DeviceSilent,
            DisarmReason::BadFrameBurst => Self::BadFrames,
            DisarmReason::StaleSensor => Self::StaleSensor,
            DisarmReason::StopRequested => Self::Stopped,
            DisarmReason::LauncherLost => Self::LauncherLost,
            DisarmReason::Error => Self::Error,
        }
    }
}

/// The loop period: reads the port and ticks the core 4 000 times a second.
const LOOP_NS: u64 = 250_000;
/// From arming to the motion start, so every peer sees the start instant before it comes.
const START_MARGIN_NS: u64 = 50_000_000;
/// After the disarm, keep ticking this long so the stop frames go out.
const STOP_FLUSH_NS: u64 = 20_000_000;
/// How often timing statistics are published.
const STATS_PERIOD_NS: u64 = 250_000_000;

/// Runs the bridge until the end of the run, a disarm, or `stop`.
pub fn run(scenario: &Scenario, stop: &AtomicBool) -> anyhow::Result<BridgeOutcome> {
    let hw = &scenario.hardware;
    let rt = &scenario.realtime;
    let mut node = RigNode::create(&rt.rig_name, Role::Plant)?;
    let state_pub = node.publisher::<StateSample>(&node.names.state)?;
    let events = EventLog::new(node.publisher::<PlantEvent>(&node.names.events)?, Role::Plant);
    let stats_pub = node.publisher::<TimingStats>(&node.names.stats)?;
    let torque_sub = node.subscriber::<TorqueSample>(&node.names.torque, 64)?;
    let mut beacon = Beacon::new(&node, Role::Plant)?;
    let mut peers = Peers::new(&node)?;
    node.announce(&[
        ("state", state_pub.id().value()),
        ("events", events.publisher_id()),
        ("stats", stats_pub.id().value()),
        ("heartbeat", beacon.publisher_id()),
    ])?;
    // Commands only from the controller that holds the role (see `rig::roles`).
    let mut torque_origin = crate::rig::roles::Origin::new(&rt.rig_name, Role::Controller, "torque");
    let report = twip_runtime::rt_setup::apply(&rt.plant_rt);
    tracing::info!("bridge scheduling: {report}");
    let mut tty = serial::open(&hw.port, hw.bridge.link.baud)?;
    let link = &hw.bridge.link;
    tracing::info!(
        "bridge: {} at {} baud; τ = {} ms injected; arming {}{}",
        hw.port.display(),
        link.baud,
        hw.bridge.input_delay_ns as f64 / 1e6,
        if link.arming.enabled {
            "enabled"
        } else {
            "disabled (plant.hardware.armed = false)"
        },
        if link.arming.dry_run {
            ", DRY RUN: zero torque"
        } else {
            ""
        }
    );

    let parent = std::os::unix::process::parent_id();
    let created = monotonic_now_ns();
    let mut core = BridgeCore::new(hw.bridge, SerialMotors::new(link.estimator.wheels), created);
    let mut samples = 0u64;
    let mut timer = PeriodicLoop::new(LOOP_NS, created)?;
    let mut stats = LoopStats::new(Role::Plant, LOOP_NS);
    let mut watchdog = Watchdog::new(rt.controller_timeout_ns, created);
    let mut origins: VecDeque<(u64, u64)> = VecDeque::with_capacity(256);
    let mut last_acting: Option<u64> = None;
    let mut next_stats_ns = created + STATS_PERIOD_NS;
    let mut outcome: Option<(DisarmReason, u64)> = None;
    let mut buf = [0u8; 4096];
    let mut out: Vec<u8> = Vec::with_capacity(512);
    let mut error: Option<anyhow::Error> = None;
    let torque_wire_ns = wire_time_ns(14, link.baud);
    let mut pending: Option<Transition> = None;

    loop {
        let tick = timer.wait_next();
        let now = tick.woke_ns;
        stats.woke(&tick);
        let start = core.motion_start_ns();
        // Bytes from the device: state estimates, published at once.
        match serial::read_some(&mut tty, &mut buf) {
            Ok(n) => {
                let flags = if outcome.is_some() { STATE_ZERO_TORQUE } else { 0 };
                let applied = core.link().commanded_total_nm();
                core.receive(now, &buf[..n], |e| match e {
                    LinkEvent::State(s) => {
                        publish(
                            &state_pub,
                            StateSample {
                                seq: samples,
                                sampled_ns: s.measured_ns,
                                sent_ns: monotonic_now_ns(),
                                motion_start_ns: start.unwrap_or(0),
                                state: s.state,
                                applied_torque_nm: applied,
                                flags,
                                reserved: 0,
                            },
                        );
                        samples += 1;
                    }
                    LinkEvent::Hello(h) => tracing::info!(
                        "bridge: device {:#010x} firmware {} protocol {}, IMU {} Hz, wheels {} Hz",
                        h.device_id,
                        h.firmware_version,
                        h.protocol_version,
                        h.imu_rate_hz,
                        h.wheel_rate_hz
                    ),
                    LinkEvent::BadFrame(e) => tracing::debug!("bridge: bad frame {e:?}"),
                    LinkEvent::Status(_) => {}
                });
            }
            Err(e) if error.is_none() => error = Some(anyhow::Error::new(e).context("reading the serial port")),
            Err(_) => {}
        }
        peers.update(now);
        // Commands, under their own stamps, into the delay line.
        let mut rejected = None;
        let mut foreign = false;
        torque_origin.drain(
            &torque_sub,
            |cmd| {
                if start.is_none() {
                    return; // commands before the start are meaningless
                }
                if !all_finite(&[cmd.torque_nm]) || cmd.issued_ns == 0 {
                    stats.rejected_samples += 1;
                    rejected = Some(cmd.torque_nm);
                    return;
                }
                if !stats.sequence.accept(cmd.seq) {
                    return;
                }
                watchdog.feed(cmd.issued_ns);
                if core.command(cmd.issued_ns, cmd.torque_nm) {
                    if origins.len() == origins.capacity() {
                        origins.pop_front();
                    }
                    origins.push_back((cmd.issued_ns, cmd.state_sampled_ns));
                }
            },
            |_, first| {
                stats.foreign_samples += 1;
                foreign |= first;
            },
        );
        if let Some(value) = rejected {
            events.send(now, EventKind::SampleRejected, value);
        }
        if foreign {
            events.send(now, EventKind::ForeignSample, stats.foreign_samples as f64);
        }
        let fresh = 3 * HEARTBEAT_PERIOD_NS;
        let controller_alive = match start {
            None => {
                peers.is_up(Role::Controller, now, fresh)
                    && (!rt.wait_for_monitor || peers.is_up(Role::Monitor, now, fresh))
            }
            Some(s) if now < s => true,
            Some(_) => !watchdog.expired(now),
        };
        let inputs = Inputs {
            controller_alive,
            stop: stop.load(Ordering::Relaxed),
            launcher_alive: std::os::unix::process::parent_id() == parent,
            finished: start.is_some_and(|s| now >= scenario.run_end_ns(s)),
            error: error.is_some(),
        };
        if start.is_none() && now.saturating_sub(created) > rt.connect_timeout_ns && outcome.is_none() {
            let why = if core.link().hello().is_none() {
                "no Hello from the device"
            } else if !controller_alive {
                "no controller (and monitor) connected"
            } else {
                "the pendulum was not held upright for plant.hardware.arm_hold_s (or plant.hardware.armed = false)"
            };
            error.get_or_insert_with(|| anyhow::anyhow!("not armed within rig.connect_timeout_s: {why}"));
        }
        out.clear();
        let transition = core.tick(now, &inputs, |b| out.extend_from_slice(b));
        if let Err(e) = serial::write_all(&mut tty, &out)
            && error.is_none()
        {
            error = Some(anyhow::Error::new(e).context("writing the serial port"));
        }
        record_acting(&core, now + torque_wire_ns, &mut last_acting, &origins, &mut stats);
        let transition = pending.take().or(transition);
        match transition {
            Some(Transition::Armed) => {
                let s = now + START_MARGIN_NS;
                core.start_motion(s);
                watchdog.feed(s);
                tracing::info!(
                    "bridge: armed{}; the motion starts in 50 ms",
                    if link.arming.dry_run { " (dry run)" } else { "" }
                );
                events.send(s, EventKind::MotionStarted, 0.0);
            }
            Some(Transition::Disarmed(reason)) => {
                let phi = core.link().state().map_or(0.0, |x| x[0]);
                let (kind, value) = match reason {
                    DisarmReason::Finished => (EventKind::Finished, scenario.duration_ns as f64 / 1e9),
                    DisarmReason::FallAngle => (EventKind::Fell, phi),
                    DisarmReason::ControllerSilence => {
                        (EventKind::ControllerLost, watchdog.silence_ns(now) as f64 / 1e9)
                    }
                    DisarmReason::StopRequested => (EventKind::Stopped, 0.0),
                    _ => (EventKind::Disarmed, f64::from(reason as u32)),
                };
                if reason == DisarmReason::Finished {
                    tracing::info!("bridge: the run is over; motors disarmed");
                } else {
                    tracing::error!("bridge: disarmed: {}; zero torque sent", reason.name());
                }
                events.send(now, kind, value);
                outcome = Some((reason, now));
            }
            None => {}
        }
        // A command due to act before the next tick goes out at its own instant, not up to a
        // tick late: τ is the injected delay, not τ plus the loop's phase.
        if outcome.is_none()
            && let Some(acts_at) = core.next_acting_ns()
            && acts_at < tick.deadline_ns + LOOP_NS
        {
            sleep_until_ns(acts_at);
            let now = monotonic_now_ns();
            out.clear();
            // A transition here (a disarm) is handled with the next tick's.
            pending = core.tick(now, &inputs, |b| out.extend_from_slice(b));
            if let Err(e) = serial::write_all(&mut tty, &out)
                && error.is_none()
            {
                error = Some(anyhow::Error::new(e).context("writing the serial port"));
            }
            record_acting(&core, now + torque_wire_ns, &mut last_acting, &origins, &mut stats);
        }
        let done = monotonic_now_ns();
        stats.done(&tick, done, LOOP_NS);
        beacon.poll(done, if start.is_some() { Phase::Running } else { Phase::Ready });
        if done >= next_stats_ns {
            publish(&stats_pub, stats.report(done, false));
            next_stats_ns = done + STATS_PERIOD_NS;
        }
        if outcome.is_some_and(|(_, at)| now >= at + STOP_FLUSH_NS) {
            break;
        }
    }

    let Some((reason, _)) = outcome else {
        anyhow::bail!("bridge loop ended without a disarm");
    };
    let now = monotonic_now_ns();
    // A last sample tells the controller and the monitor that the run is over.
    let mut flags = STATE_FINISHED;
    if reason == DisarmReason::FallAngle {
        flags |= STATE_FELL;
    }
    if reason != DisarmReason::Finished {
        flags |= STATE_ZERO_TORQUE;
    }
    publish(
        &state_pub,
        StateSample {
            seq: samples,
            sampled_ns: now,
            sent_ns: now,
            motion_start_ns: core.motion_start_ns().unwrap_or(0),
            state: core.link().state().unwrap_or_default(),
            applied_torque_nm: 0.0,
            flags,
            reserved: 0,
        },
    );
    publish(&stats_pub, stats.report(now, true));
    let c = core.link().counters();
    tracing::info!(
        "bridge: {} frames in, {} bad, {} lost by sequence, {} unknown; {} frames out; {} samples rejected",
        c.frames,
        c.bad_frames,
        c.seq_gaps,
        c.unknown_type,
        core.link().frames_sent(),
        core.link().rejected_samples()
    );
    let phase = if reason == DisarmReason::Finished {
        Phase::Finished
    } else {
        Phase::Faulted
    };
    beacon.send(now, phase);
    linger(&mut beacon, phase, stop);
    if let Some(e) = error {
        return Err(e.context(format!("bridge disarmed ({})", reason.name())));
    }
    Ok(BridgeOutcome::of(reason))
}

/// Records the delays of a command that started to act, its frame through the wire at `sent_ns`.
fn record_acting(
    core: &BridgeCore<SerialMotors>,
    sent_ns: u64,
    last_acting: &mut Option<u64>,
    origins: &VecDeque<(u64, u64)>,
    stats: &mut LoopStats,
) {
    if let Some(issued) = core.acting_issued_ns()
        && Some(issued) != *last_acting
    {
        *last_acting = Some(issued);
        stats.achieved_delay.record(sent_ns.saturating_sub(issued));
        if let Some(&(_, origin)) = origins.iter().rev().find(|(i, _)| *i == issued) {
            stats.sensor_to_actuation.record(sent_ns.saturating_sub(origin));
        }
    }
}
