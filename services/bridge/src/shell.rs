//! The bridge's loop: set-up, one 250 µs tick, the wait between ticks (woken by the ports'
//! bytes and by the next command's acting instant), teardown.
//!
//! [`run_with`] opens the rig's ports and the device, then ticks [`Bridge::tick`] until a disarm
//! has had [`STOP_FLUSH_NS`] to reach the wire, then [`Bridge::finish`] stops the drives once
//! more, tells the peers the run is over and lingers. Each tick reads the device (and the CAN
//! bus), takes the controller's commands into the core's delay line, decides the forced
//! transitions (not armed in time, bus-off, a failed port), ticks the core and writes what it
//! produced.

use super::{CanLink, DriveMode, LOGGED_REJECTIONS, LOOP_NS, START_MARGIN_NS, STOP_FLUSH_NS, ShellMotors, exit_of};
use crate::can::TransportError;
use crate::serial;
use serialport::TTYPort;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use twip_bridge::arming::{DisarmReason, Transition};
use twip_bridge::cause::{Detail, IoOp, NotArmedWhy};
use twip_bridge::core::{BridgeCore, Inputs};
use twip_bridge::host::{LinkEvent, wire_time_ns};
use twip_common::exit::RigExit;
use twip_common::health::{Watchdog, all_finite};
use twip_common::operate::{REPLY_STREAM, RequestPort};
use twip_common::roles::Origin;
use twip_common::service::{EventLog, STATS_PERIOD_NS, linger};
use twip_common::timing::LoopStats;
use twip_common::transport::{Beacon, Notify, Peers, Pub, RigNode, Sub, notify, publish};
use twip_config::{Scenario, WakeName};
use twip_runtime::{PeriodicLoop, Tick, monotonic_now_ns};
use twip_shared_types::operate::{OperatorRequest, ReplyStatus, RequestKind};
use twip_shared_types::payload::{StageSet, operator_code};

/// The bridge's stages ([`StageSet::Bridge`]): the serial port (and CAN bus) read; the frames
/// decoded and estimated; each state published; commands and requests received; the torque
/// encoded and written; the timing booked; the rest idle. Decoding and publishing alternate per
/// frame: each is booked its total. The sleep between ticks is idle; the reads and the writes
/// of due commands done in it are booked to read and write.
use twip_shared_types::payload::stage::bridge as stage;
use twip_shared_types::payload::{
    EventKind, HEARTBEAT_PERIOD_NS, Phase, RigEvent, Role, STATE_FELL, STATE_FINISHED, STATE_ZERO_TORQUE, StateSample,
    TimingStats, TorqueSample,
};

/// Runs the bridge with `motors` (and the CAN link when the motors are CAN drives).
pub(crate) fn run_with<M: ShellMotors>(
    scenario: &Scenario,
    stop: &AtomicBool,
    motors: M,
    can: Option<CanLink>,
) -> anyhow::Result<RigExit> {
    let mut bridge = Bridge::open(scenario, motors, can)?;
    loop {
        let tick = bridge.wait_next();
        bridge.tick(&tick, stop);
        if bridge.outcome.is_some_and(|(_, at)| tick.woke_ns >= at + STOP_FLUSH_NS) {
            break;
        }
    }
    bridge.finish(stop)
}

/// With τ shorter than a tick, the bridge looks for the command of a sample it published this
/// often until [`COMMAND_LOOK_FOR_NS`] after it (the controller answers in tens of µs).
const COMMAND_LOOK_NS: u64 = 20_000;
/// How long after a sample the bridge looks for its command between ticks.
const COMMAND_LOOK_FOR_NS: u64 = 240_000;

/// Wake-ups on the ports' bytes between two ticks at most (a 64-byte sample frame at 921 600
/// baud takes 694 µs; a tick is 250 µs).
const MAX_READS_BETWEEN_TICKS: usize = 16;

/// The rig's side of the bridge: its iceoryx2 ports.
struct RigPorts {
    state: Pub<StateSample>,
    /// `controller.wake = "event"`: tells the controller of each state sample, as the
    /// simulated plant does.
    state_ready: Option<Notify>,
    events: EventLog,
    stats: Pub<TimingStats>,
    torque: Sub<TorqueSample>,
    beacon: Beacon,
    peers: Peers,
    /// Commands only from the controller that holds the role (`twip_common::roles`).
    torque_origin: Origin,
    /// Operators' stop and e-stop requests (`twip-rig stop`), and the replies.
    stops: RequestPort,
    /// Keeps the ports' node alive.
    _node: RigNode,
}

/// Everything one bridge run holds between ticks.
struct Bridge<'a, M: ShellMotors> {
    scenario: &'a Scenario,
    ports: RigPorts,
    tty: TTYPort,
    can: Option<CanLink>,
    core: BridgeCore<M>,
    timer: PeriodicLoop,
    stats: LoopStats,
    watchdog: Watchdog,
    /// The launcher, to notice when it goes away.
    parent: u32,
    created: u64,
    samples: u64,
    rejections_logged: u32,
    /// (stamp, origin sample instant) of the commands that went into the delay line.
    origins: VecDeque<(u64, u64)>,
    /// (stamp, acting instant) of the newest command that went out, for the state samples.
    last_acting: Option<(u64, u64)>,
    next_stats_ns: u64,
    /// The disarm and when it happened.
    outcome: Option<(DisarmReason, u64)>,
    buf: [u8; 4096],
    out: Vec<u8>,
    /// The first error of a port, and what it was doing (for the disarm's detail).
    error: Option<anyhow::Error>,
    failed_io: Detail,
    /// The acting instant is when the command's last frame has crossed the wire.
    torque_wire_ns: u64,
    /// A transition of an early act, handled with the next tick's.
    pending: Option<Transition>,
    /// The operator's stop or e-stop the run ends by, if one did.
    operator: Option<(RequestKind, OperatorRequest)>,
    /// The last tick's inputs, for a command that falls due between ticks.
    inputs: Option<Inputs>,
    /// The acting instant last handled between ticks (each is handled once).
    acted_due_ns: Option<u64>,
    /// With τ shorter than a tick: when to look for the command of the sample last published,
    /// and until when (between ticks the controller's commands are otherwise taken at the tick).
    command_look: Option<(u64, u64)>,
}

impl<'a, M: ShellMotors> Bridge<'a, M> {
    /// Opens the rig's ports, applies the real-time set-up, opens the device.
    fn open(scenario: &'a Scenario, motors: M, can: Option<CanLink>) -> anyhow::Result<Self> {
        let hw = &scenario.hardware;
        let rt = &scenario.realtime;
        let mut node = RigNode::create(&rt.rig_name, Role::Plant)?;
        let state = node.publisher::<StateSample>(&node.names.state)?;
        let events = EventLog::new(node.publisher::<RigEvent>(&node.names.events)?, Role::Plant);
        let stats = node.publisher::<TimingStats>(&node.names.stats)?;
        let torque = node.subscriber::<TorqueSample>(&node.names.torque, 64)?;
        let beacon = Beacon::new(&node, Role::Plant)?;
        let peers = Peers::new(&node)?;
        let stops = RequestPort::open_stops(&node, Role::Plant)?;
        let state_ready = match rt.wake {
            WakeName::Event => Some(node.notifier(&node.names.state_ready)?),
            WakeName::Poll => None,
        };
        node.announce(&[
            ("state", state.id().value()),
            ("events", events.publisher_id()),
            ("stats", stats.id().value()),
            ("heartbeat", beacon.publisher_id()),
            (REPLY_STREAM, stops.reply_publisher_id()),
        ])?;
        let ports = RigPorts {
            state,
            state_ready,
            events,
            stats,
            torque,
            beacon,
            peers,
            torque_origin: Origin::new(&rt.rig_name, Role::Controller, "torque"),
            stops,
            _node: node,
        };
        let report = twip_runtime::rt_setup::apply(&rt.plant_rt);
        tracing::info!("bridge scheduling: {report}");
        let tty = serial::open(&hw.port, hw.bridge.link.baud)?;
        let link = &hw.bridge.link;
        tracing::info!(
            "bridge: {} at {} baud; τ = {} ms injected; arming {}{}",
            hw.port.display(),
            link.baud,
            hw.bridge.input_delay_ns as f64 / 1e6,
            if link.arming.enabled {
                "enabled"
            } else {
                "disabled: NO-DRIVE run (plant.hardware.armed = false): the state is published, no Arm and no \
                 torque is sent"
            },
            if link.arming.dry_run {
                ", DRY RUN: zero torque"
            } else {
                ""
            }
        );
        let created = monotonic_now_ns();
        let torque_wire_ns = can.as_ref().map_or(wire_time_ns(14, link.baud), |c| c.command_wire_ns);
        Ok(Self {
            scenario,
            ports,
            tty,
            can,
            core: BridgeCore::new(hw.bridge, motors, created),
            timer: PeriodicLoop::new(LOOP_NS, created)?,
            stats: LoopStats::new(Role::Plant, LOOP_NS).with_stages(StageSet::Bridge, rt.trace_ns),
            watchdog: Watchdog::new(rt.controller_timeout_ns, created),
            parent: std::os::unix::process::parent_id(),
            created,
            samples: 0,
            rejections_logged: 0,
            origins: VecDeque::with_capacity(256),
            last_acting: None,
            next_stats_ns: created + STATS_PERIOD_NS,
            outcome: None,
            buf: [0u8; 4096],
            out: Vec::with_capacity(512),
            error: None,
            failed_io: Detail::None,
            torque_wire_ns,
            pending: None,
            operator: None,
            inputs: None,
            acted_due_ns: None,
            command_look: None,
        })
    }

    /// One tick of the loop.
    fn tick(&mut self, tick: &Tick, stop: &AtomicBool) {
        let now = tick.woke_ns;
        self.stats.woke(tick);
        let start = self.core.motion_start_ns();
        self.read_device(now, start);
        self.stats.mark(stage::ESTIMATE, monotonic_now_ns());
        self.read_can(now);
        self.stats.mark(stage::READ, monotonic_now_ns());
        self.ports.peers.update(now);
        let _ = self.take_commands(now, start);
        let (inputs, controller_alive) = self.inputs(now, start, stop);
        let not_armed = self
            .operator_stop(now)
            .or_else(|| self.not_armed(now, start, controller_alive));
        // Bus-off: nothing reaches the drives (their own watchdogs stop them); disarm.
        let bus_off = self
            .can
            .as_ref()
            .is_some_and(|c| c.bus_off)
            .then(|| self.core.link_mut().trip(now, DisarmReason::BusOff))
            .flatten();
        self.out.clear();
        // A port that failed disarms with what it was doing as the detail.
        let failed_io = self.failed_io;
        let failed = self
            .error
            .is_some()
            .then(|| self.core.link_mut().trip_with(now, DisarmReason::Error, failed_io))
            .flatten();
        self.stats.mark(stage::RECEIVE, monotonic_now_ns());
        let transition = self.tick_core(now, &inputs);
        self.write_device();
        self.record_acting(now + self.torque_wire_ns);
        self.stats.mark(stage::WRITE, monotonic_now_ns());
        let transition = bus_off.or(not_armed).or(failed).or(self.pending.take()).or(transition);
        match transition {
            Some(Transition::Armed) => self.on_armed(now),
            Some(Transition::Disarmed(reason)) => self.on_disarmed(now, reason),
            None => {}
        }
        self.inputs = Some(inputs);
        let done = monotonic_now_ns();
        self.stats.mark(stage::WRITE, done);
        self.stats.done(tick, done, LOOP_NS);
        let phase = if start.is_some() { Phase::Running } else { Phase::Ready };
        self.ports.beacon.poll(done, phase);
        if done >= self.next_stats_ns {
            publish(&self.ports.stats, self.stats.report(done, false));
            self.next_stats_ns = done + STATS_PERIOD_NS;
        }
        self.stats.mark(stage::BOOK, monotonic_now_ns());
    }

    /// Sleeps until the loop's next deadline, and meanwhile reads the device and the drives
    /// as their bytes come (a sample is published at once) and sends a delayed command at its
    /// own instant: neither waits for the loop's phase (τ is the injected delay, not τ plus up
    /// to a period).
    fn wait_next(&mut self) -> Tick {
        // A device that never stops sending (a flood of well-formed nonsense) gets this many
        // reads until the tick, then waits for it: the loop's CPU stays bounded.
        let mut reads = 0;
        loop {
            let deadline = self.timer.next_deadline_ns();
            let now = monotonic_now_ns();
            if now >= deadline {
                break;
            }
            let due = self
                .core
                .next_acting_ns()
                .filter(|&d| self.outcome.is_none() && self.inputs.is_some() && self.acted_due_ns != Some(d));
            if let (Some(due), Some(inputs)) = (due, self.inputs)
                && due <= now
            {
                self.act_between_ticks(due, now, &inputs);
                continue;
            }
            if let Some((at, until)) = self.command_look
                && at <= now
            {
                let start = self.core.motion_start_ns();
                let taken = self.take_commands(now, start);
                self.stats.mark(stage::RECEIVE, monotonic_now_ns());
                self.command_look =
                    (taken == 0 && at + COMMAND_LOOK_NS <= until).then_some((at + COMMAND_LOOK_NS, until));
                continue;
            }
            let look = self.command_look.map(|(at, _)| at);
            let wake = [Some(deadline), due, look]
                .into_iter()
                .flatten()
                .min()
                .unwrap_or(deadline);
            // A port that failed is not waited on (it would stay readable: hung up).
            let mut fds = [serial::pollfd(-1); 2];
            if self.error.is_none() && reads < MAX_READS_BETWEEN_TICKS {
                fds[0].fd = std::os::fd::AsRawFd::as_raw_fd(&self.tty);
                if let Some(c) = &self.can {
                    fds[1].fd = c.port.fd();
                }
            }
            serial::sleep_or_readable(&mut fds, wake);
            let now = monotonic_now_ns();
            self.stats.mark(stage::IDLE, now);
            reads += usize::from(serial::is_readable(&fds[0]) || serial::is_readable(&fds[1]));
            if serial::is_readable(&fds[0]) {
                self.read_device(now, self.core.motion_start_ns());
            }
            if serial::is_readable(&fds[1]) {
                self.read_can(now);
                self.stats.mark(stage::READ, monotonic_now_ns());
            }
        }
        self.timer.wait_next()
    }

    /// The command acting from `due` goes out now (`now_ns`), with the last tick's `inputs`; a
    /// transition (a disarm) is handled with the next tick's.
    fn act_between_ticks(&mut self, due: u64, now_ns: u64, inputs: &Inputs) {
        self.acted_due_ns = Some(due);
        self.out.clear();
        let transition = self.tick_core(now_ns, inputs);
        self.pending = self.pending.take().or(transition);
        self.write_device();
        self.record_acting(now_ns + self.torque_wire_ns);
        self.stats.mark(stage::WRITE, monotonic_now_ns());
    }

    /// Bytes from the device: state estimates, published at once.
    fn read_device(&mut self, now: u64, start: Option<u64>) {
        let port = &self.scenario.hardware.port;
        let n = match serial::read_some(&mut self.tty, &mut self.buf) {
            Ok(n) => {
                self.stats.mark(stage::READ, monotonic_now_ns());
                n
            }
            Err(e) => {
                if self.error.is_none() {
                    self.failed_io = io_detail(IoOp::ReadSerial, Some(&e));
                    self.error = Some(anyhow::Error::new(e).context(format!(
                        "reading the serial port {}: the device is gone",
                        port.display()
                    )));
                }
                return;
            }
        };
        let flags = if self.outcome.is_some() { STATE_ZERO_TORQUE } else { 0 };
        let applied = self.core.link().commanded_total_nm();
        let (acting_issued_ns, acting_since_ns) = self.last_acting.unwrap_or((0, 0));
        let control_hz = 1e9 / self.scenario.period_ns.max(1) as f64;
        let short_delay = self.scenario.hardware.bridge.input_delay_ns < LOOP_NS;
        let Self {
            core,
            ports,
            samples,
            rejections_logged,
            buf,
            stats,
            command_look,
            ..
        } = self;
        core.receive(now, &buf[..n], |e| match e {
            LinkEvent::State(s) => {
                let sent_ns = monotonic_now_ns();
                stats.mark(stage::ESTIMATE, sent_ns);
                publish(
                    &ports.state,
                    StateSample {
                        seq: *samples,
                        sampled_ns: s.measured_ns,
                        sent_ns,
                        motion_start_ns: start.unwrap_or(0),
                        state: s.state,
                        applied_torque_nm: applied,
                        acting_issued_ns,
                        acting_since_ns,
                        flags,
                        reserved: 0,
                    },
                );
                if let Some(notifier) = &ports.state_ready {
                    notify(notifier);
                }
                stats.mark(stage::PUBLISH, monotonic_now_ns());
                *samples += 1;
                if short_delay {
                    *command_look = Some((sent_ns + COMMAND_LOOK_NS, sent_ns + COMMAND_LOOK_FOR_NS));
                }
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
                if f64::from(h.imu_rate_hz) < control_hz {
                    tracing::warn!(
                        "bridge: the device samples its IMU at {} Hz, slower than the control rate ({control_hz:.0} \
                         Hz): the controller sees a new state only every few periods",
                        h.imu_rate_hz
                    );
                }
            }
            LinkEvent::BadFrame(e) => tracing::debug!("bridge: bad frame {e:?}"),
            LinkEvent::Rejected(v) => {
                if *rejections_logged < LOGGED_REJECTIONS {
                    *rejections_logged += 1;
                    tracing::warn!("bridge: bad sample, not used: {v}");
                }
            }
            LinkEvent::Status(_) => {}
        });
    }

    /// Frames from the drives: wheel readings and the drives' health.
    fn read_can(&mut self, now: u64) {
        let Some(c) = self.can.as_mut() else {
            return;
        };
        loop {
            match c.port.receive() {
                Ok(f) => {
                    c.heard += 1;
                    self.core.receive_can(now, &f, |_| {});
                }
                Err(nb::Error::WouldBlock) => break,
                Err(nb::Error::Other(TransportError::BusOff)) => {
                    c.bus_off = true;
                    break;
                }
                Err(nb::Error::Other(e)) => {
                    if self.error.is_none() {
                        self.failed_io = can_detail(IoOp::ReadCan, &e);
                        self.error = Some(anyhow::Error::new(e).context("reading the CAN bus"));
                    }
                    break;
                }
            }
        }
        for w in self.core.link_mut().motors_mut().take_warnings() {
            tracing::warn!("bridge: {w}");
        }
    }

    /// Commands, under their own stamps, into the delay line; rejected and foreign ones counted.
    /// Returns how many went into the delay line.
    fn take_commands(&mut self, now: u64, start: Option<u64>) -> usize {
        let mut taken = 0;
        let mut rejected = None;
        let mut foreign = false;
        let Self {
            ports,
            stats,
            watchdog,
            core,
            origins,
            ..
        } = self;
        ports.torque_origin.drain(
            &ports.torque,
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
                    taken += 1;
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
            ports.events.send(now, EventKind::SampleRejected, value);
        }
        if foreign {
            ports
                .events
                .send(now, EventKind::ForeignSample, stats.foreign_samples as f64);
        }
        taken
    }

    /// What the core decides on this tick, and whether the controller counts as alive.
    fn inputs(&self, now: u64, start: Option<u64>, stop: &AtomicBool) -> (Inputs, bool) {
        let rt = &self.scenario.realtime;
        let fresh = 3 * HEARTBEAT_PERIOD_NS;
        let peers = &self.ports.peers;
        let controller_alive = match start {
            None => {
                peers.is_up(Role::Controller, now, fresh)
                    && (!rt.wait_for_monitor || peers.is_up(Role::Monitor, now, fresh))
            }
            Some(s) if now < s => true,
            Some(_) => !self.watchdog.expired(now),
        };
        let inputs = Inputs {
            controller_alive,
            stop: stop.load(Ordering::Relaxed),
            launcher_alive: std::os::unix::process::parent_id() == self.parent,
            finished: start.is_some_and(|s| now >= self.scenario.run_end_ns(s)),
            error: self.error.is_some(),
        };
        (inputs, controller_alive)
    }

    /// Not armed within `rig.connect_timeout_s`: a disarm that says why.
    fn not_armed(&mut self, now: u64, start: Option<u64>, controller_alive: bool) -> Option<Transition> {
        let timed_out = now.saturating_sub(self.created) > self.scenario.realtime.connect_timeout_ns;
        if start.is_some() || !timed_out || self.outcome.is_some() {
            return None;
        }
        let why = if self.core.link().hello().is_none() {
            NotArmedWhy::NoHello
        } else if !controller_alive {
            NotArmedWhy::NoPeers
        } else {
            NotArmedWhy::NotUpright
        };
        self.core
            .link_mut()
            .trip_with(now, DisarmReason::NotArmed, Detail::NotArmed { why })
    }

    /// The motion starts [`START_MARGIN_NS`] after arming.
    fn on_armed(&mut self, now: u64) {
        let arming = &self.scenario.hardware.bridge.link.arming;
        let s = now + START_MARGIN_NS;
        self.core.start_motion(s);
        self.watchdog.feed(s);
        tracing::info!(
            "bridge: {}; the motion starts in 50 ms",
            match DriveMode::of(arming) {
                DriveMode::NoDrive => "no-drive run: the device is never armed, the state only published",
                DriveMode::DryRun => "armed (dry run: the device is never armed, zero torque)",
                DriveMode::Drive => "armed",
            }
        );
        self.ports
            .events
            .send(s, EventKind::MotionStarted, f64::from(DriveMode::of(arming) as u8));
    }

    /// A disarm: its event (with the detail first, for the launcher) and its log line.
    fn on_disarmed(&mut self, now: u64, reason: DisarmReason) {
        let scenario = self.scenario;
        let phi = self.core.link().state().map_or(0.0, |x| x[0]);
        let (kind, value) = match reason {
            DisarmReason::Finished => (EventKind::Finished, scenario.duration_ns as f64 / 1e9),
            DisarmReason::FallAngle => (EventKind::Fell, phi),
            DisarmReason::ControllerSilence => (EventKind::ControllerLost, self.watchdog.silence_ns(now) as f64 / 1e9),
            DisarmReason::StopRequested => match self.operator {
                Some((RequestKind::EmergencyStop, r)) => {
                    (EventKind::EmergencyStop, operator_code(r.requester, r.requester_pid))
                }
                Some((_, r)) => (EventKind::StopRequested, operator_code(r.requester, r.requester_pid)),
                None => (EventKind::Stopped, 0.0),
            },
            _ => (EventKind::Disarmed, f64::from(reason as u32)),
        };
        if reason == DisarmReason::Finished {
            tracing::info!(
                "bridge: the run is over; {}",
                match DriveMode::of(&scenario.hardware.bridge.link.arming) {
                    DriveMode::NoDrive => "a no-drive run: the device was never armed, no torque was sent",
                    DriveMode::DryRun => "a dry run: the device was never armed, zero torque was sent",
                    DriveMode::Drive => "motors disarmed",
                }
            );
        } else {
            let detail = self.core.link().cause().map(|(_, d)| d).unwrap_or(Detail::None);
            let words = match (detail, self.core.link().motors().describe_fault()) {
                (Detail::None, None) => String::new(),
                (Detail::None, Some(d)) => format!(": {d}"),
                (d, None) => format!(": {d}"),
                (d, Some(f)) => format!(": {d} ({f})"),
            };
            tracing::error!("bridge: disarmed: {}{words}; zero torque sent", reason.name());
            if kind == EventKind::Disarmed {
                // The detail first: the launcher names it with the Disarmed event.
                for w in detail.to_words() {
                    self.ports.events.send(now, EventKind::DisarmCause, w as f64);
                }
            }
        }
        self.ports.events.send(now, kind, value);
        self.outcome = Some((reason, now));
    }

    /// One tick of the core: serial bytes into `out`, CAN frames through the transport.
    fn tick_core(&mut self, now: u64, inputs: &Inputs) -> Option<Transition> {
        let mut frames = self.can.as_mut().map(|c| std::mem::take(&mut c.frames));
        let out = &mut self.out;
        let transition = self.core.tick_can(
            now,
            inputs,
            |b| out.extend_from_slice(b),
            |f| {
                if let Some(v) = frames.as_mut() {
                    v.push(*f);
                }
            },
        );
        if let (Some(c), Some(v)) = (self.can.as_mut(), frames) {
            c.frames = v;
            if let Err(e) = c.flush()
                && self.error.is_none()
            {
                self.failed_io = can_detail(IoOp::WriteCan, &e);
                self.error = Some(anyhow::Error::new(e).context("writing the CAN bus"));
            }
        }
        transition
    }

    /// Writes what the core produced to the serial port; the first failure is kept.
    fn write_device(&mut self) {
        if let Err(e) = serial::write_all(&mut self.tty, &self.out)
            && self.error.is_none()
        {
            self.failed_io = io_detail(IoOp::WriteSerial, Some(&e));
            self.error = Some(anyhow::Error::new(e).context(format!(
                "writing the serial port {}: the device is gone",
                self.scenario.hardware.port.display()
            )));
        }
    }

    /// Records the delays of a command that started to act, its frame through the wire at
    /// `sent_ns`, and keeps it as the newest acting one the state samples report.
    fn record_acting(&mut self, sent_ns: u64) {
        if let Some(issued) = self.core.acting_issued_ns()
            && self.last_acting.is_none_or(|(last, _)| last != issued)
        {
            self.last_acting = Some((issued, sent_ns));
            self.stats.achieved_delay.record(sent_ns.saturating_sub(issued));
            if let Some(&(_, origin)) = self.origins.iter().rev().find(|(i, _)| *i == issued) {
                self.stats.sensor_to_actuation.record(sent_ns.saturating_sub(origin));
            }
        }
    }

    /// After the disarm: a last stop to the drives, a last sample and report to the peers, the
    /// counters in the log, the final heartbeat; the exit code of the disarm's reason.
    fn finish(mut self, stop: &AtomicBool) -> anyhow::Result<RigExit> {
        let Some((reason, _)) = self.outcome else {
            anyhow::bail!("bridge loop ended without a disarm");
        };
        let now = monotonic_now_ns();
        if let Some(c) = self.can.as_mut() {
            // A last stop (estop/idle or exit motor mode) whatever happened before.
            let motors = self.core.link_mut().motors_mut();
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
        self.publish_last_sample(now, reason);
        publish(&self.ports.stats, self.stats.report(now, true));
        twip_common::trace::write_part_or_warn(&self.scenario.out_dir, &self.stats.stages);
        let link = self.core.link();
        let c = link.counters();
        tracing::info!(
            "bridge: {} frames in, {} bad, {} lost by sequence, {} unknown; {} frames out; {} bad samples ({}), {} \
             rejected by the estimator",
            c.frames,
            c.bad_frames,
            c.seq_gaps,
            c.unknown_type,
            link.frames_sent(),
            link.bad_samples().total(),
            link.bad_samples().summary(),
            link.rejected_samples()
        );
        let phase = if reason == DisarmReason::Finished {
            Phase::Finished
        } else {
            Phase::Faulted
        };
        self.ports.beacon.send(now, phase);
        linger(&mut self.ports.beacon, phase, stop);
        // An error of the run itself exits with its reason's documented code (bridge_error), the
        // error in words in the log.
        if let Some(e) = self.error {
            tracing::error!(
                "bridge: {:#}",
                e.context(format!("bridge disarmed ({})", reason.name()))
            );
        }
        Ok(match (reason, self.operator) {
            (DisarmReason::StopRequested, Some((RequestKind::EmergencyStop, _))) => RigExit::EmergencyStop,
            (DisarmReason::StopRequested, Some(_)) => RigExit::OperatorStop,
            _ => exit_of(reason),
        })
    }

    /// An operator's stop or emergency stop (`twip-rig stop [--estop]`), if one came: the
    /// disarm (zero torque, the drives stopped), the requester answered. An e-stop among the
    /// requests wins; anything else is answered as invalid.
    fn operator_stop(&mut self, now: u64) -> Option<Transition> {
        if self.outcome.is_some() {
            return None;
        }
        let stops = &self.ports.stops;
        let (kind, request) = stops.poll_stop("the bridge takes stop and e-stop requests only")?;
        self.operator = Some((kind, request));
        let transition = self.core.link_mut().trip(now, DisarmReason::StopRequested);
        let what = if kind == RequestKind::EmergencyStop {
            "emergency stop"
        } else {
            "stop"
        };
        tracing::warn!(
            "bridge: {what} requested by an operator (pid {}): disarmed",
            request.requester_pid
        );
        // The disarm's own instant: `now` is the tick's wake-up, which may precede the request.
        stops.reply(
            &request,
            ReplyStatus::Done,
            monotonic_now_ns().max(now),
            &format!("{what}: the bridge disarmed, zero torque, the run ends"),
        );
        transition
    }

    /// A last sample tells the controller and the monitor that the run is over.
    fn publish_last_sample(&self, now: u64, reason: DisarmReason) {
        let mut flags = STATE_FINISHED;
        if reason == DisarmReason::FallAngle {
            flags |= STATE_FELL;
        }
        if reason != DisarmReason::Finished {
            flags |= STATE_ZERO_TORQUE;
        }
        publish(
            &self.ports.state,
            StateSample {
                seq: self.samples,
                sampled_ns: now,
                sent_ns: now,
                motion_start_ns: self.core.motion_start_ns().unwrap_or(0),
                state: self.core.link().state().unwrap_or_default(),
                applied_torque_nm: 0.0,
                acting_issued_ns: self.last_acting.map_or(0, |(issued, _)| issued),
                acting_since_ns: self.last_acting.map_or(0, |(_, since)| since),
                flags,
                reserved: 0,
            },
        );
        if let Some(notifier) = &self.ports.state_ready {
            notify(notifier);
        }
    }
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
