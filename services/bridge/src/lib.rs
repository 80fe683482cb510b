//! The bridge process: the plant role played by real motors (`plant.backend = "hardware"`).
//!
//! It talks to the rig exactly as `twip-rig plant` does (the same services and payloads: state
//! samples out, torque commands in, events, timing statistics, heartbeats) and to a
//! microcontroller over a serial port (docs/serial-protocol.md) through the pure
//! [`BridgeCore`]: each state sample is the estimate from the IMU and the encoders, stamped with
//! the instant it was measured on CLOCK_MONOTONIC; each torque command waits `plant.input_delay_s`
//! and gets the matched disturbances added before it goes out. The motion starts once the bridge
//! has armed (controller alive, pendulum held upright, `armed = true`). Every exit path disarms:
//! a [`DisarmReason`] becomes an event and a distinct exit code ([`exit_of`], [`RigExit`]).
//!
//! The CAN profile (`plant.hardware.profile = "can"`): the serial device is the IMU only; the
//! motors are CAN drives (ODrive CANSimple or MIT mode) behind a [`CanPort`] (SLCAN adapter or
//! SocketCAN). Each tick the frames heard go to the driver and the frames it wants sent go out;
//! the acting instant includes the command frames' wire time; bus-off, a motor error and a lost
//! node disarm (the driver's estop/idle or exit-motor-mode frames go out on every disarm path,
//! and once more before the process exits).

pub mod can;
pub mod emulate;
pub mod probe;
pub mod serial;

use crate::can::{CanPort, TransportError};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use twip_bridge::arming::{DisarmReason, Transition};
use twip_bridge::can::mit::MitMotors;
use twip_bridge::can::odrive::OdriveMotors;
use twip_bridge::can::{CanFrame, frame_time_ns};
use twip_bridge::cause::{Detail, IoOp, NotArmedWhy};
use twip_bridge::core::{BridgeCore, Inputs};
use twip_bridge::host::{LinkEvent, wire_time_ns};
use twip_bridge::motors::{MotorDriver, SerialMotors};
use twip_common::exit::RigExit;
use twip_common::health::{Watchdog, all_finite};
use twip_common::service::{EventLog, STATS_PERIOD_NS, linger};
use twip_common::timing::LoopStats;
use twip_common::transport::{Beacon, Peers, RigNode, publish};
use twip_config::Scenario;
use twip_config::hardware::CanMotors;
use twip_runtime::{PeriodicLoop, monotonic_now_ns, sleep_until_ns};
use twip_shared_types::payload::{
    EventKind, HEARTBEAT_PERIOD_NS, Phase, RigEvent, Role, STATE_FELL, STATE_FINISHED, STATE_ZERO_TORQUE, StateSample,
    TimingStats, TorqueSample,
};

/// The exit code of a disarm reason.
pub fn exit_of(reason: DisarmReason) -> RigExit {
    match reason {
        DisarmReason::Finished => RigExit::Finished,
        DisarmReason::FallAngle => RigExit::Fell,
        DisarmReason::ControllerSilence => RigExit::ServiceFailed,
        DisarmReason::DeviceFault => RigExit::DeviceFault,
        DisarmReason::DeviceSilence => RigExit::DeviceSilent,
        DisarmReason::BadFrameBurst => RigExit::BadFrames,
        DisarmReason::StaleSensor => RigExit::StaleSensor,
        DisarmReason::StopRequested => RigExit::Stopped,
        DisarmReason::LauncherLost => RigExit::LauncherLost,
        DisarmReason::Error => RigExit::BridgeError,
        DisarmReason::BusOff => RigExit::BusOff,
        DisarmReason::ImplausibleData => RigExit::ImplausibleData,
        DisarmReason::HelloMismatch => RigExit::HelloMismatch,
        DisarmReason::ProtocolVersion => RigExit::ProtocolVersion,
        DisarmReason::NoClockSync => RigExit::NoClockSync,
        DisarmReason::ProtocolViolation => RigExit::ProtocolViolation,
        DisarmReason::StaleLink => RigExit::StaleLink,
        DisarmReason::NotArmed => RigExit::NotArmed,
    }
}

/// Whether a hardware run drives the motors; its code is the `MotionStarted` event's value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DriveMode {
    /// The motors are driven.
    Drive = 0,
    /// A dry run: everything runs, the device is never armed, zero torque is sent.
    DryRun = 1,
    /// No-drive (`plant.hardware.armed = false`): no Arm, no torque command; the state only
    /// published.
    NoDrive = 2,
}

impl DriveMode {
    /// The mode of `arming`.
    pub fn of(arming: &twip_bridge::arming::ArmConfig) -> Self {
        if !arming.enabled {
            Self::NoDrive
        } else if arming.dry_run {
            Self::DryRun
        } else {
            Self::Drive
        }
    }
}

/// Bad samples logged one by one, at most; the rest are counted (the last log line).
const LOGGED_REJECTIONS: u32 = 10;

/// The loop period: reads the port and ticks the core 4 000 times a second.
const LOOP_NS: u64 = 250_000;
/// From arming to the motion start, so every peer sees the start instant before it comes.
const START_MARGIN_NS: u64 = 50_000_000;
/// After the disarm, keep ticking this long so the stop frames go out.
const STOP_FLUSH_NS: u64 = 20_000_000;

/// What the shell needs of a motor driver beyond [`MotorDriver`]: its fault in words and its
/// warnings (a drive's settings that do not fit the rig).
pub trait ShellMotors: MotorDriver {
    /// The latched fault, named ("left ODrive (node 0): MOTOR_ERROR …").
    fn describe_fault(&self) -> Option<String> {
        None
    }
    /// Warnings since the last call.
    fn take_warnings(&mut self) -> Vec<String> {
        Vec::new()
    }
}

impl ShellMotors for SerialMotors {}

impl ShellMotors for OdriveMotors {
    fn describe_fault(&self) -> Option<String> {
        OdriveMotors::describe_fault(self)
    }
    fn take_warnings(&mut self) -> Vec<String> {
        OdriveMotors::take_warnings(self)
    }
}

impl ShellMotors for MitMotors {
    fn describe_fault(&self) -> Option<String> {
        MitMotors::describe_fault(self)
    }
}

/// The CAN side of a bridge run: the transport and the wire time of one period's command.
struct CanLink {
    port: Box<dyn CanPort>,
    command_wire_ns: u64,
    frames: Vec<CanFrame>,
    dropped: u64,
    sent: u64,
    heard: u64,
    bus_off: bool,
}

impl CanLink {
    /// Sends the queued frames; a full queue drops (counted), bus-off is remembered.
    fn flush(&mut self) -> Result<(), TransportError> {
        for f in self.frames.drain(..) {
            match self.port.transmit(&f) {
                Ok(_) => self.sent += 1,
                Err(nb::Error::WouldBlock) => self.dropped += 1,
                Err(nb::Error::Other(TransportError::BusOff)) => self.bus_off = true,
                Err(nb::Error::Other(e)) => return Err(e),
            }
        }
        self.bus_off |= self.port.is_bus_off();
        Ok(())
    }
}

/// Runs the bridge until the end of the run, a disarm, or `stop`: the serial profile, or the
/// CAN profile with the configured protocol's driver.
pub fn run(scenario: &Scenario, stop: &AtomicBool) -> anyhow::Result<RigExit> {
    let hw = &scenario.hardware;
    let Some(can) = &hw.can else {
        return run_with(scenario, stop, SerialMotors::new(hw.bridge.link.estimator.wheels), None);
    };
    let port = crate::can::open(&can.interface, can.bit_rate, can.dialect, can.slcan_baud)?;
    tracing::info!(
        "bridge: motors on {} at {} bit/s, configured bus load {:.1} %",
        can.interface,
        can.bit_rate,
        can.bus_load * 100.0
    );
    // One period's command: a torque frame per wheel, back to back.
    let command_frame = match can.motors {
        CanMotors::Odrive(..) => CanFrame::standard(0, &[0; 4]),
        CanMotors::Mit(..) => CanFrame::standard(0, &[0; 8]),
    };
    let command_wire_ns = command_frame.map_or(0, |f| 2 * frame_time_ns(&f, can.bit_rate));
    let link = CanLink {
        port,
        command_wire_ns,
        frames: Vec::with_capacity(32),
        dropped: 0,
        sent: 0,
        heard: 0,
        bus_off: false,
    };
    match can.motors {
        CanMotors::Odrive(c, _) => {
            let motors = OdriveMotors::new(c).map_err(|e| anyhow::anyhow!("plant.hardware.can: {e}"))?;
            run_with(scenario, stop, motors, Some(link))
        }
        CanMotors::Mit(c, _) => {
            let motors = MitMotors::new(c).map_err(|e| anyhow::anyhow!("plant.hardware.can: {e}"))?;
            run_with(scenario, stop, motors, Some(link))
        }
    }
}

fn run_with<M: ShellMotors>(
    scenario: &Scenario,
    stop: &AtomicBool,
    motors: M,
    mut can: Option<CanLink>,
) -> anyhow::Result<RigExit> {
    let hw = &scenario.hardware;
    let rt = &scenario.realtime;
    let mut node = RigNode::create(&rt.rig_name, Role::Plant)?;
    let state_pub = node.publisher::<StateSample>(&node.names.state)?;
    let events = EventLog::new(node.publisher::<RigEvent>(&node.names.events)?, Role::Plant);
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
    let mut torque_origin = twip_common::roles::Origin::new(&rt.rig_name, Role::Controller, "torque");
    let report = twip_runtime::rt_setup::apply(&rt.plant_rt);
    tracing::info!("bridge scheduling: {report}");
    let mut tty = serial::open(&hw.port, hw.bridge.link.baud)?;
    let port = hw.port.display();
    let link = &hw.bridge.link;
    tracing::info!(
        "bridge: {port} at {} baud; τ = {} ms injected; arming {}{}",
        link.baud,
        hw.bridge.input_delay_ns as f64 / 1e6,
        if link.arming.enabled {
            "enabled"
        } else {
            "disabled: NO-DRIVE run (plant.hardware.armed = false): the state is published, no Arm and no torque \
             is sent"
        },
        if link.arming.dry_run {
            ", DRY RUN: zero torque"
        } else {
            ""
        }
    );
    let mut rejections_logged = 0u32;

    let parent = std::os::unix::process::parent_id();
    let created = monotonic_now_ns();
    let mut core = BridgeCore::new(hw.bridge, motors, created);
    let mut samples = 0u64;
    let mut timer = PeriodicLoop::new(LOOP_NS, created)?;
    let mut stats = LoopStats::new(Role::Plant, LOOP_NS);
    let mut watchdog = Watchdog::new(rt.controller_timeout_ns, created);
    let mut origins: VecDeque<(u64, u64)> = VecDeque::with_capacity(256);
    // (stamp, acting instant) of the newest command that went out, for the state samples.
    let mut last_acting: Option<(u64, u64)> = None;
    let mut next_stats_ns = created + STATS_PERIOD_NS;
    let mut outcome: Option<(DisarmReason, u64)> = None;
    let mut buf = [0u8; 4096];
    let mut out: Vec<u8> = Vec::with_capacity(512);
    let mut error: Option<anyhow::Error> = None;
    // What the first error was doing, for the disarm's detail.
    let mut failed_io = Detail::None;
    // The acting instant is when the command's last frame has crossed the wire.
    let torque_wire_ns = can.as_ref().map_or(wire_time_ns(14, link.baud), |c| c.command_wire_ns);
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
                let (acting_issued_ns, acting_since_ns) = last_acting.unwrap_or((0, 0));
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
                                acting_issued_ns,
                                acting_since_ns,
                                flags,
                                reserved: 0,
                            },
                        );
                        samples += 1;
                    }
                    LinkEvent::Hello(h) => {
                        tracing::info!(
                            "bridge: device {:#010x} firmware {} protocol {}, IMU {} Hz, wheels {} Hz, max torque {} N·m, \
                             watchdog up to {} ms, {} counts/rev, capabilities {}",
                            h.device_id,
                            h.firmware_version,
                            h.protocol_version,
                            h.imu_rate_hz,
                            h.wheel_rate_hz,
                            h.max_torque_nm,
                            h.max_watchdog_ms,
                            h.encoder_counts_per_rev,
                            twip_bridge::cause::capability_names(h.capabilities)
                        );
                        let control_hz = 1e9 / scenario.period_ns.max(1) as f64;
                        if f64::from(h.imu_rate_hz) < control_hz {
                            tracing::warn!(
                                "bridge: the device samples its IMU at {} Hz, slower than the control rate ({control_hz:.0} Hz): \
                                 the controller sees a new state only every few periods",
                                h.imu_rate_hz
                            );
                        }
                    }
                    LinkEvent::BadFrame(e) => tracing::debug!("bridge: bad frame {e:?}"),
                    LinkEvent::Rejected(v) => {
                        if rejections_logged < LOGGED_REJECTIONS {
                            rejections_logged += 1;
                            tracing::warn!("bridge: bad sample, not used: {v}");
                        }
                    }
                    LinkEvent::Status(_) => {}
                });
            }
            Err(e) if error.is_none() => {
                failed_io = io_detail(IoOp::ReadSerial, Some(&e));
                error =
                    Some(anyhow::Error::new(e).context(format!("reading the serial port {port}: the device is gone")))
            }
            Err(_) => {}
        }
        // Frames from the drives: wheel readings and the drives' health.
        if let Some(c) = can.as_mut() {
            loop {
                match c.port.receive() {
                    Ok(f) => {
                        c.heard += 1;
                        core.receive_can(now, &f, |_| {});
                    }
                    Err(nb::Error::WouldBlock) => break,
                    Err(nb::Error::Other(TransportError::BusOff)) => {
                        c.bus_off = true;
                        break;
                    }
                    Err(nb::Error::Other(e)) => {
                        if error.is_none() {
                            failed_io = can_detail(IoOp::ReadCan, &e);
                            error = Some(anyhow::Error::new(e).context("reading the CAN bus"));
                        }
                        break;
                    }
                }
            }
            for w in core.link_mut().motors_mut().take_warnings() {
                tracing::warn!("bridge: {w}");
            }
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
        let not_armed = (start.is_none() && now.saturating_sub(created) > rt.connect_timeout_ns && outcome.is_none())
            .then(|| {
                let why = if core.link().hello().is_none() {
                    NotArmedWhy::NoHello
                } else if !controller_alive {
                    NotArmedWhy::NoPeers
                } else {
                    NotArmedWhy::NotUpright
                };
                core.link_mut()
                    .trip_with(now, DisarmReason::NotArmed, Detail::NotArmed { why })
            })
            .flatten();
        // Bus-off: nothing reaches the drives (their own watchdogs stop them); disarm.
        let bus_off = can
            .as_ref()
            .is_some_and(|c| c.bus_off)
            .then(|| core.link_mut().trip(now, DisarmReason::BusOff))
            .flatten();
        out.clear();
        // A port that failed disarms with what it was doing as the detail.
        let failed = error
            .is_some()
            .then(|| core.link_mut().trip_with(now, DisarmReason::Error, failed_io))
            .flatten();
        let transition = tick_core(&mut core, now, &inputs, &mut out, &mut can, &mut error, &mut failed_io);
        if let Err(e) = serial::write_all(&mut tty, &out)
            && error.is_none()
        {
            failed_io = io_detail(IoOp::WriteSerial, Some(&e));
            error = Some(anyhow::Error::new(e).context(format!("writing the serial port {port}: the device is gone")));
        }
        record_acting(&core, now + torque_wire_ns, &mut last_acting, &origins, &mut stats);
        let transition = bus_off.or(not_armed).or(failed).or(pending.take()).or(transition);
        match transition {
            Some(Transition::Armed) => {
                let s = now + START_MARGIN_NS;
                core.start_motion(s);
                watchdog.feed(s);
                tracing::info!(
                    "bridge: {}; the motion starts in 50 ms",
                    match DriveMode::of(&link.arming) {
                        DriveMode::NoDrive => "no-drive run: the device is never armed, the state only published",
                        DriveMode::DryRun => "armed (dry run: the device is never armed, zero torque)",
                        DriveMode::Drive => "armed",
                    }
                );
                events.send(
                    s,
                    EventKind::MotionStarted,
                    f64::from(DriveMode::of(&link.arming) as u8),
                );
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
                    tracing::info!(
                        "bridge: the run is over; {}",
                        match DriveMode::of(&link.arming) {
                            DriveMode::NoDrive => "a no-drive run: the device was never armed, no torque was sent",
                            DriveMode::DryRun => "a dry run: the device was never armed, zero torque was sent",
                            DriveMode::Drive => "motors disarmed",
                        }
                    );
                } else {
                    let detail = core.link().cause().map(|(_, d)| d).unwrap_or(Detail::None);
                    let words = match (detail, core.link().motors().describe_fault()) {
                        (Detail::None, None) => String::new(),
                        (Detail::None, Some(d)) => format!(": {d}"),
                        (d, None) => format!(": {d}"),
                        (d, Some(f)) => format!(": {d} ({f})"),
                    };
                    tracing::error!("bridge: disarmed: {}{words}; zero torque sent", reason.name());
                    if kind == EventKind::Disarmed {
                        // The detail first: the launcher names it with the Disarmed event.
                        for w in detail.to_words() {
                            events.send(now, EventKind::DisarmCause, w as f64);
                        }
                    }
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
            pending = tick_core(&mut core, now, &inputs, &mut out, &mut can, &mut error, &mut failed_io);
            if let Err(e) = serial::write_all(&mut tty, &out)
                && error.is_none()
            {
                failed_io = io_detail(IoOp::WriteSerial, Some(&e));
                error =
                    Some(anyhow::Error::new(e).context(format!("writing the serial port {port}: the device is gone")));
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
    if let Some(c) = can.as_mut() {
        // A last stop (estop/idle or exit motor mode) whatever happened before.
        let motors = core.link_mut().motors_mut();
        motors.command(now, [0.0; 2]);
        motors.disarm(now);
        let frames = &mut c.frames;
        motors.flush_can(now, &mut |f| frames.push(*f));
        let _ = c.flush();
        tracing::info!(
            "bridge: CAN {} frames out ({} dropped on a full queue), {} in{}; {}",
            c.sent,
            c.dropped,
            c.heard,
            if c.bus_off { ", BUS-OFF" } else { "" },
            c.port.describe()
        );
    }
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
            acting_issued_ns: last_acting.map_or(0, |(issued, _)| issued),
            acting_since_ns: last_acting.map_or(0, |(_, since)| since),
            flags,
            reserved: 0,
        },
    );
    publish(&stats_pub, stats.report(now, true));
    let c = core.link().counters();
    tracing::info!(
        "bridge: {} frames in, {} bad, {} lost by sequence, {} unknown; {} frames out; {} bad samples ({}), {} rejected \
         by the estimator",
        c.frames,
        c.bad_frames,
        c.seq_gaps,
        c.unknown_type,
        core.link().frames_sent(),
        core.link().bad_samples().total(),
        core.link().bad_samples().summary(),
        core.link().rejected_samples()
    );
    let phase = if reason == DisarmReason::Finished {
        Phase::Finished
    } else {
        Phase::Faulted
    };
    beacon.send(now, phase);
    linger(&mut beacon, phase, stop);
    // An error of the run itself exits with its reason's documented code (25 for an error of
    // the bridge), the error in words in the log.
    if let Some(e) = error {
        tracing::error!(
            "bridge: {:#}",
            e.context(format!("bridge disarmed ({})", reason.name()))
        );
    }
    Ok(exit_of(reason))
}

/// The detail of a port's failure: what it was doing and the OS error number.
fn io_detail(op: IoOp, e: Option<&std::io::Error>) -> Detail {
    let errno = e.and_then(std::io::Error::raw_os_error).unwrap_or(0);
    Detail::Io {
        op,
        errno: u32::try_from(errno).unwrap_or(0),
        kind: e.map_or(0, |e| twip_bridge::cause::io_kind_code(e.kind())),
    }
}

/// [`io_detail`] of a CAN transport's error.
fn can_detail(op: IoOp, e: &TransportError) -> Detail {
    io_detail(
        op,
        match e {
            TransportError::Io(io) => Some(io),
            _ => None,
        },
    )
}

/// One tick of the core: serial bytes into `out`, CAN frames through the transport.
fn tick_core<M: ShellMotors>(
    core: &mut BridgeCore<M>,
    now: u64,
    inputs: &Inputs,
    out: &mut Vec<u8>,
    can: &mut Option<CanLink>,
    error: &mut Option<anyhow::Error>,
    failed_io: &mut Detail,
) -> Option<Transition> {
    let mut frames = can.as_mut().map(|c| std::mem::take(&mut c.frames));
    let transition = core.tick_can(
        now,
        inputs,
        |b| out.extend_from_slice(b),
        |f| {
            if let Some(v) = frames.as_mut() {
                v.push(*f);
            }
        },
    );
    if let (Some(c), Some(v)) = (can.as_mut(), frames) {
        c.frames = v;
        if let Err(e) = c.flush()
            && error.is_none()
        {
            *failed_io = can_detail(IoOp::WriteCan, &e);
            *error = Some(anyhow::Error::new(e).context("writing the CAN bus"));
        }
    }
    transition
}

/// Records the delays of a command that started to act, its frame through the wire at `sent_ns`,
/// and keeps it as the newest acting one (stamp, acting instant) the state samples report.
fn record_acting<M: MotorDriver>(
    core: &BridgeCore<M>,
    sent_ns: u64,
    last_acting: &mut Option<(u64, u64)>,
    origins: &VecDeque<(u64, u64)>,
    stats: &mut LoopStats,
) {
    if let Some(issued) = core.acting_issued_ns()
        && last_acting.is_none_or(|(last, _)| last != issued)
    {
        *last_acting = Some((issued, sent_ns));
        stats.achieved_delay.record(sent_ns.saturating_sub(issued));
        if let Some(&(_, origin)) = origins.iter().rev().find(|(i, _)| *i == issued) {
            stats.sensor_to_actuation.record(sent_ns.saturating_sub(origin));
        }
    }
}
