//! The host's side of the link to one device: bytes in, state estimates and events out; torque in,
//! bytes out; every safety rule on the way.
//!
//! [`HostLink::receive`] decodes what arrived, checks every value for plausibility
//! ([`crate::plausibility`]: a failing one is a bad sample, counted and never used) and updates
//! the estimator, the clock mapping and the drives' status; [`HostLink::poll`], called every
//! control period, checks every disarm condition (the Hello against the configuration, bursts of
//! bad samples, a device that stopped answering), steps the arming state machine, and hands the
//! frames to send (hello requests, pings, heartbeats, arm/disarm, torque) to the caller. Every
//! disarm keeps its cause ([`HostLink::cause`]) for the verdict. No I/O, no clock: the shell
//! passes `now_ns` (CLOCK_MONOTONIC) and does the reading and writing.

use crate::arming::{ArmConfig, ArmState, Arming, DisarmReason, Transition};
use crate::can::CanFrame;
use crate::cause::{Detail, Stream};
use crate::clock::ClockSync;
use crate::estimator::{Estimator, EstimatorConfig};
use crate::message::{
    FrameError, Hello, MAX_WIRE_FRAME, Message, PROTOCOL_VERSION, Status, device_state, encode_frame,
};
use crate::motors::{MotorDriver, MotorHealth};
use crate::plausibility::{
    BadSamples, DeviceChecks, HelloNeeds, Limits, Mapped, PONG_FIT_SLACK_NS, PingLog, Violation, check_hello,
    check_pong,
};
use crate::stream::{Decoded, FrameDecoder, StreamCounters};
use crate::torque::{MotorTorques, TorqueMap, TorqueMapConfig};
use twip_shared_types::{StateVector, TimeNs};

/// Pings per second: 20.
pub const PING_PERIOD_NS: TimeNs = 50_000_000;
/// Heartbeats per second: 10.
pub const HEARTBEAT_PERIOD_NS: TimeNs = 100_000_000;
/// Hello requests are repeated this often until a Hello arrives.
pub const HELLO_RETRY_NS: TimeNs = 200_000_000;
/// After a disarm, zero torque and a disarm are sent this many polls in a row.
pub const STOP_CYCLES: u32 = 5;
/// No usable Pong this long after the Hello (20 Pings): [`DisarmReason::NoClockSync`].
pub const NO_SYNC_AFTER_NS: TimeNs = 1_000_000_000;
/// No Status this long while armed (the device sends one at 10 Hz): [`DisarmReason::StaleLink`].
pub const STATUS_TIMEOUT_NS: TimeNs = 350_000_000;
/// No usable Pong this long while armed (a Ping every 50 ms): [`DisarmReason::StaleLink`].
pub const PONG_TIMEOUT_NS: TimeNs = 250_000_000;

/// The link's configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkConfig {
    /// Estimation.
    pub estimator: EstimatorConfig,
    /// Torque mapping.
    pub torque: TorqueMapConfig,
    /// Arming rules.
    pub arming: ArmConfig,
    /// The device watchdog requested on arming, ms.
    pub watchdog_ms: u16,
    /// No valid frame for this long while armed: [`DisarmReason::DeviceSilence`], ns.
    pub device_timeout_ns: TimeNs,
    /// No IMU or no wheel reading for this long while armed: [`DisarmReason::StaleSensor`], ns.
    pub stale_timeout_ns: TimeNs,
    /// More bad frames than this within [`Self::bad_frame_window_ns`] while armed:
    /// [`DisarmReason::BadFrameBurst`].
    pub max_bad_frames: u32,
    /// The bad-frame window, ns.
    pub bad_frame_window_ns: TimeNs,
    /// The device must report armed within this long after the arm request, ns.
    pub arm_ack_timeout_ns: TimeNs,
    /// The link's baud rate (8N1), for the wire times of the clock sync.
    pub baud: u32,
    /// The bounds of the device's values.
    pub limits: Limits,
    /// More bad samples than this within [`Self::bad_frame_window_ns`]:
    /// [`DisarmReason::ImplausibleData`].
    pub max_bad_samples: u32,
}

/// What a received chunk produced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LinkEvent {
    /// The device introduced itself.
    Hello(Hello),
    /// A new state estimate.
    State(StateEstimate),
    /// The device's status.
    Status(Status),
    /// A bad frame (counted, not applied).
    BadFrame(FrameError),
    /// A value failed its plausibility check: a bad sample (counted, not used).
    Rejected(Violation),
}

/// One state estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateEstimate {
    /// When it was measured, host ns (the IMU sample's device time mapped; arrival time before
    /// the clock is synced).
    pub measured_ns: TimeNs,
    /// X = [φ, φ̇, x, ẋ].
    pub state: StateVector,
    /// False while the clock mapping has no point yet.
    pub clock_synced: bool,
}

/// What the shell tells the link each period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Control {
    /// The controller is alive (heartbeat before the start, commands after).
    pub controller_alive: bool,
    /// The total wheel torque u to act now (the delayed command plus disturbances), N·m.
    pub torque_nm: f64,
    /// A stop was requested (Ctrl-C, SIGTERM).
    pub stop: bool,
    /// The launcher is alive.
    pub launcher_alive: bool,
    /// The run's duration is over.
    pub finished: bool,
    /// The shell hit an error: disarm.
    pub error: bool,
    /// Send a torque command this poll (a new command acts, or the keep-alive is due).
    pub command_due: bool,
}

impl Control {
    /// Nothing wrong, no torque.
    pub fn idle(controller_alive: bool) -> Self {
        Self {
            controller_alive,
            torque_nm: 0.0,
            stop: false,
            launcher_alive: true,
            finished: false,
            error: false,
            command_due: true,
        }
    }
}

/// The wire time of `bytes` bytes at `baud` (8N1: 10 bits a byte), ns.
pub fn wire_time_ns(bytes: usize, baud: u32) -> TimeNs {
    (bytes as u64 * 10 * 1_000_000_000).div_ceil(u64::from(baud.max(1)))
}

/// The host's link to one device.
#[derive(Clone, Debug)]
pub struct HostLink<M> {
    config: LinkConfig,
    decoder: FrameDecoder,
    estimator: Estimator,
    clock: ClockSync,
    arming: Arming,
    torque: TorqueMap,
    motors: M,
    hello: Option<Hello>,
    tx_seq: u8,
    imu_us: Option<u64>,
    last_rx_ns: TimeNs,
    last_imu_ns: TimeNs,
    last_wheel_ns: TimeNs,
    bad_window_start_ns: TimeNs,
    bad_in_window: u32,
    next_ping_ns: TimeNs,
    next_heartbeat_ns: TimeNs,
    next_hello_ns: TimeNs,
    arm_requested_ns: Option<TimeNs>,
    device_acked: bool,
    stop_cycles_left: u32,
    last_command: MotorTorques,
    started_ns: TimeNs,
    frames_sent: u64,
    checks: DeviceChecks,
    bad: BadSamples,
    pings: PingLog,
    hello_ns: Option<TimeNs>,
    hello_refusal: Option<(DisarmReason, Detail)>,
    violation: Option<(DisarmReason, Detail)>,
    cause: Option<(DisarmReason, Detail)>,
    pongs_heard: u32,
    pong_rejection: Option<Violation>,
    last_status_ns: TimeNs,
    unanswered_since_ns: Option<TimeNs>,
    imu_rejected: bool,
    last_receive_ns: TimeNs,
    host_gap_ns: TimeNs,
}

impl<M: MotorDriver> HostLink<M> {
    /// A link created at `now_ns`, nothing heard yet.
    pub fn new(config: LinkConfig, mut motors: M, now_ns: TimeNs) -> Self {
        let ping_wire = wire_time_ns(14, config.baud);
        let pong_wire = wire_time_ns(22, config.baud);
        motors.set_wheel_limits(config.limits.wheels);
        Self {
            checks: DeviceChecks::new(config.limits, &config.estimator.wheels),
            bad: BadSamples::new(config.max_bad_samples, config.bad_frame_window_ns),
            pings: PingLog::default(),
            hello_ns: None,
            hello_refusal: None,
            violation: None,
            cause: None,
            pongs_heard: 0,
            pong_rejection: None,
            last_status_ns: now_ns,
            unanswered_since_ns: None,
            imu_rejected: false,
            last_receive_ns: now_ns,
            host_gap_ns: 0,
            decoder: FrameDecoder::new(),
            estimator: Estimator::new(config.estimator),
            clock: ClockSync::new(ping_wire, pong_wire),
            arming: Arming::new(config.arming),
            torque: TorqueMap::new(config.torque),
            motors,
            hello: None,
            tx_seq: 0,
            imu_us: None,
            last_rx_ns: now_ns,
            last_imu_ns: now_ns,
            last_wheel_ns: now_ns,
            bad_window_start_ns: now_ns,
            bad_in_window: 0,
            next_ping_ns: now_ns,
            next_heartbeat_ns: now_ns,
            next_hello_ns: now_ns,
            arm_requested_ns: None,
            device_acked: false,
            stop_cycles_left: 0,
            last_command: MotorTorques {
                nm: [0.0; 2],
                clamped: false,
                slewed: false,
            },
            started_ns: now_ns,
            frames_sent: 0,
            config,
        }
    }

    /// The device's Hello, once received.
    pub fn hello(&self) -> Option<Hello> {
        self.hello
    }

    /// The stream counters (good, bad, unknown frames, gaps).
    pub fn counters(&self) -> StreamCounters {
        self.decoder.counters()
    }

    /// Frames sent.
    pub fn frames_sent(&self) -> u64 {
        self.frames_sent
    }

    /// The arming state.
    pub fn arm_state(&self) -> ArmState {
        self.arming.state()
    }

    /// The arming rules.
    pub fn arm_config(&self) -> &ArmConfig {
        self.arming.config()
    }

    /// The clock mapping.
    pub fn clock(&self) -> &ClockSync {
        &self.clock
    }

    /// The motors.
    pub fn motors(&self) -> &M {
        &self.motors
    }

    /// The motors, mutably (the shell's last stop on exit).
    pub fn motors_mut(&mut self) -> &mut M {
        &mut self.motors
    }

    /// The newest estimate, without stamp.
    pub fn state(&self) -> Option<StateVector> {
        self.estimator.state()
    }

    /// Estimator rejections (non-finite or out-of-order samples that passed the plausibility
    /// checks: none, unless those checks miss something).
    pub fn rejected_samples(&self) -> u64 {
        self.estimator.rejected()
    }

    /// The bad samples: values that failed their plausibility check, per field.
    pub fn bad_samples(&self) -> &BadSamples {
        &self.bad
    }

    /// Why the link disarmed (or refused to arm), with the detail the verdict names.
    pub fn cause(&self) -> Option<(DisarmReason, Detail)> {
        self.cause
    }

    /// Why the device's Hello is refused, if it is (another protocol version, or a field that
    /// does not fit the configuration).
    pub fn hello_refusal(&self) -> Option<(DisarmReason, Detail)> {
        self.hello_refusal
    }

    /// What this configuration needs of the device's Hello.
    pub fn hello_needs(&self) -> HelloNeeds {
        let c = &self.config;
        HelloNeeds::new(
            self.motors.device_drives(),
            c.torque.limit_nm[0].max(c.torque.limit_nm[1]),
            c.estimator.wheels.counts_per_rev,
            c.watchdog_ms,
            c.estimator.use_fused_pitch,
            c.stale_timeout_ns,
        )
    }

    /// The last motor torques commanded (zero in dry run and when disarmed).
    pub fn last_command(&self) -> MotorTorques {
        self.last_command
    }

    /// The total wheel torque of the last motor command (after clamp and slew; zero in dry run
    /// and when disarmed), N·m.
    pub fn commanded_total_nm(&self) -> f64 {
        self.torque.total_nm(self.last_command.nm)
    }

    /// The total wheel torque the drives report applying (from their 10 Hz status), N·m.
    pub fn applied_total_nm(&self) -> f64 {
        self.torque.total_nm(self.motors.applied_nm())
    }

    /// Makes the current position x = 0 (at the motion start).
    pub fn set_origin(&mut self) {
        self.estimator.set_origin();
    }

    /// Trips the arming for `reason` (an error path of the shell); the next polls send the stop.
    pub fn trip(&mut self, now_ns: TimeNs, reason: DisarmReason) -> Option<Transition> {
        self.trip_with(now_ns, reason, Detail::None)
    }

    /// [`Self::trip`] with the detail the verdict names.
    pub fn trip_with(&mut self, now_ns: TimeNs, reason: DisarmReason, detail: Detail) -> Option<Transition> {
        let t = self.arming.trip(now_ns, reason);
        if t.is_some() {
            self.stop_cycles_left = STOP_CYCLES;
            self.cause = Some((reason, detail));
        }
        t
    }

    /// Counts a bad sample and tells `each`.
    fn reject(&mut self, now_ns: TimeNs, v: Violation, each: &mut impl FnMut(LinkEvent)) {
        self.bad.note(now_ns, v);
        each(LinkEvent::Rejected(v));
    }

    /// Decodes `bytes` received at `now_ns`; calls `each` for what they produced.
    pub fn receive(&mut self, now_ns: TimeNs, bytes: &[u8], mut each: impl FnMut(LinkEvent)) {
        self.host_gap_ns = now_ns.saturating_sub(self.last_receive_ns);
        self.last_receive_ns = now_ns;
        // Decode in chunks of 16 bytes (at most 8 frames: the shortest takes 2 bytes), so that
        // each frame's handling can borrow `self` without allocating.
        for chunk in bytes.chunks(16) {
            let mut frames: [Option<Decoded>; 8] = [None; 8];
            let mut n = 0;
            self.decoder.push(chunk, |d| {
                if let Some(slot) = frames.get_mut(n) {
                    *slot = Some(d);
                    n += 1;
                }
            });
            for d in frames.into_iter().flatten() {
                self.handle(now_ns, d, &mut each);
            }
        }
    }

    fn handle(&mut self, now_ns: TimeNs, decoded: Decoded, each: &mut impl FnMut(LinkEvent)) {
        let message = match decoded {
            Decoded::Frame(m) => m,
            Decoded::Bad(e) => {
                if now_ns.saturating_sub(self.bad_window_start_ns) > self.config.bad_frame_window_ns {
                    self.bad_window_start_ns = now_ns;
                    self.bad_in_window = 0;
                }
                self.bad_in_window += 1;
                each(LinkEvent::BadFrame(e));
                return;
            }
        };
        self.last_rx_ns = now_ns;
        match message {
            Message::Hello(h) => {
                self.hello = Some(h);
                self.hello_ns.get_or_insert(now_ns);
                self.checks.hello(&h);
                self.hello_refusal = check_hello(&h, &self.hello_needs()).err();
                each(LinkEvent::Hello(h));
            }
            // Nothing of a device is used before its Hello is known and fits (its rates bound
            // the stamps): such samples are dropped, not counted.
            Message::Imu(_) | Message::Wheel(_) if !self.device_known() => {}
            Message::Imu(s) => {
                let mapped = self
                    .clock
                    .to_host_f64(self.clock.peek(s.t_us) as f64)
                    .map(|host_ns| Mapped {
                        host_ns,
                        uncertainty_ns: self.clock.uncertainty_ns(),
                        host_gap_ns: self.host_gap_ns as f64,
                    });
                if let Err(v) = self.checks.imu(now_ns, &s, mapped) {
                    // The wheel sample of this instant publishes nothing either.
                    self.imu_rejected = true;
                    self.reject(now_ns, v, each);
                    return;
                }
                self.imu_rejected = false;
                let t_us = self.clock.extend(s.t_us);
                if self.estimator.imu(t_us, &s) {
                    self.last_imu_ns = now_ns;
                    self.imu_us = Some(t_us);
                    if !self.motors.wheels_follow_imu() {
                        self.emit_state(now_ns, each);
                    }
                }
            }
            Message::Pong {
                host_t0,
                device_rx_us,
                device_tx_us,
            } => {
                self.pongs_heard = self.pongs_heard.saturating_add(1);
                let sent = self.pings.answer(host_t0);
                let fit = self
                    .clock
                    .fit_error(host_t0, now_ns, device_rx_us, device_tx_us, PONG_FIT_SLACK_NS);
                match check_pong(sent, host_t0, now_ns, device_rx_us, device_tx_us, fit) {
                    Ok(()) => {
                        self.clock.pong(host_t0, now_ns, device_rx_us, device_tx_us);
                        self.unanswered_since_ns = None;
                    }
                    Err(v) => {
                        self.pong_rejection = Some(v);
                        self.reject(now_ns, v, each);
                    }
                }
            }
            Message::Wheel(w) => {
                let publish = !std::mem::take(&mut self.imu_rejected);
                if let Err(v) = self.checks.wheel(now_ns, &w) {
                    self.reject(now_ns, v, each);
                    return;
                }
                self.motors.on_serial(now_ns, &message);
                self.take_wheels(now_ns, publish, each);
            }
            Message::Status(s) => {
                if let Err(v) = self.checks.status(&s) {
                    self.reject(now_ns, v, each);
                    return;
                }
                if s.state == device_state::ARMED && self.arm_requested_ns.is_none() {
                    self.violation
                        .get_or_insert((DisarmReason::ProtocolViolation, Detail::ArmedBeforeArm));
                    return;
                }
                self.last_status_ns = now_ns;
                self.motors.on_serial(now_ns, &message);
                each(LinkEvent::Status(s));
                if s.state == device_state::ARMED {
                    self.device_acked = true;
                }
            }
            _ => {}
        }
    }

    /// True once the device's Hello arrived and fits the configuration.
    fn device_known(&self) -> bool {
        self.hello.is_some() && self.hello_refusal.is_none()
    }

    /// The motors' newest wheel reading to the estimator; the state once the wheels carry it.
    fn take_wheels(&mut self, now_ns: TimeNs, publish: bool, each: &mut impl FnMut(LinkEvent)) {
        if let Some(r) = self.motors.take_wheels()
            && self.estimator.wheel_angles(r.t_us, r.angle_rad, r.rate_rad_s)
        {
            self.last_wheel_ns = now_ns;
            if publish && self.motors.wheels_follow_imu() {
                self.emit_state(now_ns, each);
            }
        }
    }

    fn emit_state(&mut self, now_ns: TimeNs, each: &mut impl FnMut(LinkEvent)) {
        let (Some(state), Some(t_us)) = (self.estimator.state(), self.imu_us) else {
            return;
        };
        let mapped = self.clock.to_host_ns(t_us);
        each(LinkEvent::State(StateEstimate {
            measured_ns: mapped.unwrap_or(now_ns).min(now_ns),
            state,
            clock_synced: mapped.is_some(),
        }));
    }

    /// The first disarm condition that holds now, if any, with its detail.
    fn fault(&self, now_ns: TimeNs, control: &Control) -> Option<(DisarmReason, Detail)> {
        let c = &self.config;
        let plain = |r| Some((r, Detail::None));
        if control.error {
            return plain(DisarmReason::Error);
        }
        if control.stop {
            return plain(DisarmReason::StopRequested);
        }
        if !control.launcher_alive {
            return plain(DisarmReason::LauncherLost);
        }
        if control.finished {
            return plain(DisarmReason::Finished);
        }
        // Before arming too: a refused Hello, a protocol violation, implausible data, no clock.
        if let Some(refusal) = self.hello_refusal {
            return Some(refusal);
        }
        if let Some(violation) = self.violation {
            return Some(violation);
        }
        if let Some((violation, count)) = self.bad.burst(now_ns) {
            return Some((DisarmReason::ImplausibleData, Detail::Implausible { violation, count }));
        }
        if let Some(hello_ns) = self.hello_ns
            && !self.clock.is_synced()
            && now_ns.saturating_sub(hello_ns) > NO_SYNC_AFTER_NS
        {
            let detail = Detail::NoClockSync {
                pongs: self.pongs_heard,
                last: self.pong_rejection,
            };
            return Some((DisarmReason::NoClockSync, detail));
        }
        let ArmState::Armed { since_ns: armed_ns } = self.arming.state() else {
            return None;
        };
        if !control.controller_alive {
            return plain(DisarmReason::ControllerSilence);
        }
        if now_ns.saturating_sub(self.last_rx_ns) > c.device_timeout_ns {
            return plain(DisarmReason::DeviceSilence);
        }
        let silent = |since: TimeNs| (now_ns.saturating_sub(since) / 1_000_000) as u32;
        // A stale sensor while other frames still flow (else it is the device's silence, above).
        let flowing = now_ns.saturating_sub(self.last_rx_ns) <= c.stale_timeout_ns / 4;
        for (stream, last) in [(Stream::Imu, self.last_imu_ns), (Stream::Wheels, self.last_wheel_ns)] {
            if flowing && now_ns.saturating_sub(last) > c.stale_timeout_ns {
                let ms = silent(last);
                return Some((DisarmReason::StaleSensor, Detail::Silent { stream, ms }));
            }
        }
        if self.bad_in_window > c.max_bad_frames
            && now_ns.saturating_sub(self.bad_window_start_ns) <= c.bad_frame_window_ns
        {
            return plain(DisarmReason::BadFrameBurst);
        }
        // The samples flow but the device stopped answering: no Pong since a Ping went out, no
        // Status (each measured from the arming at the earliest: an old silence does not count
        // twice; a host that sent no Ping waits for no Pong).
        for (stream, last, timeout) in [
            (Stream::Pong, self.unanswered_since_ns, PONG_TIMEOUT_NS),
            (Stream::Status, Some(self.last_status_ns), STATUS_TIMEOUT_NS),
        ] {
            if let Some(last) = last.map(|t| t.max(armed_ns))
                && now_ns.saturating_sub(last) > timeout
            {
                let ms = silent(last);
                return Some((DisarmReason::StaleLink, Detail::Silent { stream, ms }));
            }
        }
        if self.arming.arms_device() {
            match self.motors.health() {
                MotorHealth::Fault(_) | MotorHealth::ArmRefused => {
                    return Some((DisarmReason::DeviceFault, self.motors.fault_detail()));
                }
                // Armed, acknowledged, and now disarmed: the device stopped on its own.
                MotorHealth::Disarmed if self.device_acked => {
                    return Some((DisarmReason::DeviceFault, Detail::DeviceDisarmed));
                }
                _ => {}
            }
            if let Some(t) = self.arm_requested_ns
                && !self.device_acked
                && now_ns.saturating_sub(t) > c.arm_ack_timeout_ns
            {
                let timeout_ms = (c.arm_ack_timeout_ns / 1_000_000) as u32;
                return Some((DisarmReason::DeviceFault, Detail::ArmNotConfirmed { timeout_ms }));
            }
        }
        None
    }

    /// A CAN frame heard at `now_ns` (the CAN profile): to the motor driver, and its wheel
    /// reading to the estimator; `each` gets the state if the wheels carry it.
    pub fn receive_can(&mut self, now_ns: TimeNs, frame: &CanFrame, mut each: impl FnMut(LinkEvent)) {
        self.motors.on_can(now_ns, frame);
        // The driver checked the reply; what it rejected is a bad sample like the serial ones.
        if let Some(v) = self.motors.take_rejection() {
            self.reject(now_ns, v, &mut each);
        }
        self.take_wheels(now_ns, true, &mut each);
    }

    /// One control period at `now_ns`: safety checks, arming, and the frames to send, each
    /// handed to `send` as complete wire bytes. Returns the arming transition, if any.
    pub fn poll(&mut self, now_ns: TimeNs, control: &Control, send: impl FnMut(&[u8])) -> Option<Transition> {
        self.poll_can(now_ns, control, send, |_| {})
    }

    /// [`Self::poll`] with the motor driver's CAN frames handed to `send_can`, in order, after
    /// the serial bytes (the CAN profile).
    pub fn poll_can(
        &mut self,
        now_ns: TimeNs,
        control: &Control,
        mut send: impl FnMut(&[u8]),
        mut send_can: impl FnMut(&CanFrame),
    ) -> Option<Transition> {
        if self.motors.health() == MotorHealth::Armed {
            // The drives confirm arming themselves (a serial device through its Status).
            self.device_acked = true;
        }
        let mut link_messages: [Option<Message>; 3] = [None; 3];
        if self.hello.is_none() && now_ns >= self.next_hello_ns {
            link_messages[0] = Some(Message::HelloRequest {
                protocol_version: PROTOCOL_VERSION,
            });
            self.next_hello_ns = now_ns + HELLO_RETRY_NS;
        }
        if now_ns >= self.next_ping_ns {
            link_messages[1] = Some(Message::Ping { host_t0: now_ns });
            self.pings.sent(now_ns);
            self.unanswered_since_ns.get_or_insert(now_ns);
            self.next_ping_ns = now_ns + PING_PERIOD_NS;
        }
        if now_ns >= self.next_heartbeat_ns {
            let uptime_ms = (now_ns.saturating_sub(self.started_ns) / 1_000_000) as u32;
            link_messages[2] = Some(Message::Heartbeat { uptime_ms });
            self.next_heartbeat_ns = now_ns + HEARTBEAT_PERIOD_NS;
        }

        let mut transition = None;
        if !self.arming.is_disarmed() {
            if let Some((reason, detail)) = self.fault(now_ns, control) {
                transition = self.trip_with(now_ns, reason, detail);
            } else {
                let fresh = now_ns.saturating_sub(self.last_imu_ns) <= self.config.stale_timeout_ns
                    && now_ns.saturating_sub(self.last_wheel_ns) <= self.config.stale_timeout_ns;
                let healthy = !self.arming.arms_device()
                    || matches!(self.motors.health(), MotorHealth::Disarmed | MotorHealth::Unknown);
                let ready = control.controller_alive
                    && self.hello.is_some_and(|h| h.protocol_version == PROTOCOL_VERSION)
                    && self.hello_refusal.is_none()
                    && self.clock.is_synced()
                    && fresh
                    && healthy;
                let phi = self.estimator.state().map(|x| x[0]);
                transition = self.arming.update(now_ns, ready, phi);
                match transition {
                    Some(Transition::Armed) => {
                        self.torque.reset(now_ns);
                        if self.arming.arms_device() {
                            self.motors.arm(now_ns, self.config.watchdog_ms);
                            self.arm_requested_ns = Some(now_ns);
                        }
                    }
                    Some(Transition::Disarmed(reason)) => {
                        self.stop_cycles_left = STOP_CYCLES;
                        self.cause = Some((reason, Detail::None));
                    }
                    None => {}
                }
            }
        }

        // No-drive (armed = false) sends no torque command at all; a dry run sends zeros.
        let commands = self.arming.config().enabled;
        if self.arming.is_armed() && (control.command_due || transition == Some(Transition::Armed)) {
            let mapped = self.torque.map(now_ns, control.torque_nm);
            self.last_command = if self.arming.drives_motors() {
                mapped
            } else {
                MotorTorques { nm: [0.0; 2], ..mapped }
            };
            if commands {
                self.motors.command(now_ns, self.last_command.nm);
            }
        } else if self.stop_cycles_left > 0 {
            // Upkie's convention: several stop cycles, torque zero, then disarm.
            self.stop_cycles_left -= 1;
            self.last_command.nm = [0.0; 2];
            if commands {
                self.motors.command(now_ns, [0.0; 2]);
            }
            self.motors.disarm(now_ns);
        }
        let mut out = Outgoing {
            seq: &mut self.tx_seq,
            sent: &mut self.frames_sent,
            send: &mut send,
        };
        for m in link_messages.iter().flatten() {
            out.send(m);
        }
        self.motors.flush_serial(&mut |m| out.send(m));
        self.motors.flush_can(now_ns, &mut |f| send_can(f));
        transition
    }
}

/// Encodes and hands out frames with the link's sequence counter.
struct Outgoing<'a, F: FnMut(&[u8])> {
    seq: &'a mut u8,
    sent: &'a mut u64,
    send: &'a mut F,
}

impl<F: FnMut(&[u8])> Outgoing<'_, F> {
    fn send(&mut self, m: &Message) {
        let mut buf = [0u8; MAX_WIRE_FRAME];
        let n = encode_frame(*self.seq, m, &mut buf);
        *self.seq = self.seq.wrapping_add(1);
        *self.sent += 1;
        (self.send)(&buf[..n]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cause::HelloField;
    use crate::core::BridgeConfig;
    use crate::message::{CAP_ACCEL, CAP_GYRO, FAULT_DRIVER, Hello, ImuSample, WheelSample};
    use crate::motors::SerialMotors;
    use crate::plausibility::{Check, Field};
    use crate::stream::FrameDecoder;

    const MS: u64 = 1_000_000;
    /// The device clock: host µs plus this (it booted earlier).
    const OFFSET_US: u32 = 7_000_000;
    /// The host clock at the fed device's step 0 (CLOCK_MONOTONIC is never 0), ns.
    const T0_NS: u64 = 1_000 * MS;

    #[test]
    fn wire_times_at_921600_baud() {
        // 8N1: 10 bits a byte; 14 bytes = 140 bits / 921 600 bit/s = 151.9 µs.
        assert_eq!(wire_time_ns(14, 921_600), 151_910);
        assert_eq!(wire_time_ns(64, 115_200), 5_555_556);
    }

    /// A device fed by hand, one step per ms: its Hello at 0, then per step an upright IMU and
    /// wheel sample, a Status every 100 ms (ARMED once the link armed it), and a Pong to each
    /// Ping of the step before. `tamper(ms, message)` changes or drops (false) each message.
    struct Fed {
        link: HostLink<SerialMotors>,
        hello: Hello,
        ms: u32,
        pings: Vec<(u64, u32)>,
        device_armed: bool,
        transitions: Vec<(u32, Transition)>,
        rejected: Vec<Violation>,
        states: Vec<(u32, StateVector)>,
        torques: Vec<[f32; 2]>,
        arms: Vec<bool>,
        seq: u8,
        decoder: FrameDecoder,
        confirm: bool,
        /// The host reads nothing (and polls not) over these ms: a stall of the bridge.
        stall: std::ops::Range<u32>,
        held: Vec<u8>,
    }

    /// The emulated device's Hello (the configuration's defaults fit it).
    fn hello() -> Hello {
        crate::emulator::Emulator::new(
            crate::emulator::EmulatorConfig::new(twip_plant::PlantConfig::paper()),
            0,
        )
        .hello()
    }

    impl Fed {
        fn new(hello: Hello) -> Self {
            Self::with(BridgeConfig::defaults(&twip_plant::PlantConfig::paper()).link, hello)
        }

        fn with(config: LinkConfig, hello: Hello) -> Self {
            Self {
                link: HostLink::new(config, SerialMotors::new(config.estimator.wheels), T0_NS),
                hello,
                ms: 0,
                pings: Vec::new(),
                device_armed: false,
                transitions: Vec::new(),
                rejected: Vec::new(),
                states: Vec::new(),
                torques: Vec::new(),
                arms: Vec::new(),
                seq: 0,
                decoder: FrameDecoder::new(),
                confirm: true,
                stall: 0..0,
                held: Vec::new(),
            }
        }

        fn device_us(&self, host_ns: u64) -> u32 {
            OFFSET_US.wrapping_add((host_ns / 1000) as u32)
        }

        fn run(&mut self, until_ms: u32, mut tamper: impl FnMut(u32, &mut Message) -> bool) {
            while self.ms < until_ms {
                self.step(&mut tamper);
            }
        }

        fn step(&mut self, tamper: &mut impl FnMut(u32, &mut Message) -> bool) {
            let now = T0_NS + u64::from(self.ms) * MS;
            let t_us = self.device_us(now);
            let mut messages = Vec::new();
            if self.ms == 0 {
                messages.push(Message::Hello(self.hello));
            }
            messages.push(Message::Imu(ImuSample {
                t_us,
                gyro_rad_s: [0.0; 3],
                accel_m_s2: [0.0, 0.0, 9.81],
                fused_pitch_rad: f32::NAN,
            }));
            messages.push(Message::Wheel(WheelSample {
                t_us,
                counts: [100, -100],
                counts_per_s: [0.0, 0.0],
            }));
            if self.ms % 100 == 50 {
                messages.push(Message::Status(Status {
                    t_us,
                    state: if self.device_armed && self.confirm {
                        device_state::ARMED
                    } else {
                        device_state::DISARMED
                    },
                    faults: 0,
                    rx_bad_frames: 0,
                    applied_torque_nm: [0.0; 2],
                }));
            }
            for (host_t0, rx) in std::mem::take(&mut self.pings) {
                messages.push(Message::Pong {
                    host_t0,
                    device_rx_us: rx,
                    device_tx_us: rx.wrapping_add(10),
                });
            }
            let mut bytes = std::mem::take(&mut self.held);
            for mut m in messages {
                if tamper(self.ms, &mut m) {
                    let mut frame = [0u8; MAX_WIRE_FRAME];
                    let n = encode_frame(self.seq, &m, &mut frame);
                    self.seq = self.seq.wrapping_add(1);
                    bytes.extend_from_slice(&frame[..n]);
                }
            }
            if self.stall.contains(&self.ms) {
                self.held = bytes;
                self.ms += 1;
                return;
            }
            let (rejected, states, ms) = (&mut self.rejected, &mut self.states, self.ms);
            self.link.receive(now, &bytes, |e| match e {
                LinkEvent::Rejected(v) => rejected.push(v),
                LinkEvent::State(s) => states.push((ms, s.state)),
                _ => {}
            });
            let mut out = Vec::new();
            if let Some(t) = self.link.poll(now, &Control::idle(true), |b| out.extend_from_slice(b)) {
                self.transitions.push((self.ms, t));
            }
            let mut heard = Vec::new();
            self.decoder.push(&out, |d| {
                if let Decoded::Frame(m) = d {
                    heard.push(m);
                }
            });
            for m in heard {
                match m {
                    Message::Ping { host_t0 } => self.pings.push((host_t0, self.device_us(now + 200_000))),
                    Message::Torque { torque_nm } => self.torques.push(torque_nm),
                    Message::Arm { arm, .. } => {
                        self.arms.push(arm);
                        self.device_armed = arm;
                    }
                    _ => {}
                }
            }
            self.ms += 1;
        }

        fn armed_at(&self) -> Option<u32> {
            self.transitions
                .iter()
                .find(|(_, t)| *t == Transition::Armed)
                .map(|(ms, _)| *ms)
        }

        fn disarmed(&self) -> Option<(u32, DisarmReason)> {
            self.transitions.iter().find_map(|(ms, t)| match t {
                Transition::Disarmed(r) => Some((*ms, *r)),
                _ => None,
            })
        }

        fn detail(&self) -> Detail {
            self.link.cause().map_or(Detail::None, |c| c.1)
        }
    }

    /// Every message as sent.
    fn untouched(_: u32, _: &mut Message) -> bool {
        true
    }

    #[test]
    fn a_healthy_device_arms_and_the_run_goes_on() {
        let mut f = Fed::new(hello());
        f.run(2000, untouched);
        assert!(f.armed_at().is_some_and(|t| t < 700), "{:?}", f.transitions);
        assert_eq!(f.disarmed(), None);
        assert!(f.rejected.is_empty(), "{:?}", f.rejected);
        assert!(f.arms.contains(&true));
        assert!(f.link.clock().is_synced());
    }

    #[test]
    fn another_protocol_version_is_refused_at_once_naming_both() {
        let mut f = Fed::new(Hello {
            protocol_version: PROTOCOL_VERSION + 1,
            ..hello()
        });
        f.run(50, untouched);
        assert_eq!(f.disarmed(), Some((0, DisarmReason::ProtocolVersion)));
        assert_eq!(f.detail(), Detail::Version { device: 2, host: 1 });
        assert!(!f.arms.contains(&true));
    }

    #[test]
    fn a_hello_that_does_not_fit_the_configuration_refuses_to_arm() {
        let nan = Hello {
            max_torque_nm: f32::NAN,
            ..hello()
        };
        // 50 N·m per motor configured: a device that accepts 1 N·m would clamp what we command.
        let low = Hello {
            max_torque_nm: 1.0,
            ..hello()
        };
        let caps = Hello {
            capabilities: 0,
            ..hello()
        };
        let cpr = Hello {
            encoder_counts_per_rev: 4096,
            ..hello()
        };
        let watchdog = Hello {
            max_watchdog_ms: 20,
            ..hello()
        };
        let rate = Hello {
            imu_rate_hz: 0,
            ..hello()
        };
        let fast = Hello {
            wheel_rate_hz: 20_000,
            ..hello()
        };
        for (h, field) in [
            (nan, HelloField::MaxTorque),
            (low, HelloField::MaxTorque),
            (caps, HelloField::Capabilities),
            (cpr, HelloField::CountsPerRev),
            (watchdog, HelloField::MaxWatchdog),
            (rate, HelloField::ImuRate),
            (fast, HelloField::WheelRate),
        ] {
            let mut f = Fed::new(h);
            f.run(50, untouched);
            assert_eq!(f.disarmed(), Some((0, DisarmReason::HelloMismatch)), "{h:?}");
            assert!(
                matches!(f.detail(), Detail::Hello { field: x, .. } if x == field),
                "{:?}",
                f.detail()
            );
            assert!(f.arms.iter().all(|a| !a), "{h:?}");
        }
        let Detail::Hello { device, configured, .. } = ({
            let mut f = Fed::new(cpr);
            f.run(1, untouched);
            f.detail()
        }) else {
            panic!("no Hello detail")
        };
        assert_eq!((device, configured), (4096, 16_384));
    }

    #[test]
    fn the_can_profiles_imu_device_needs_no_encoders_watchdog_or_torque() {
        struct ImuOnly(SerialMotors);
        impl MotorDriver for ImuOnly {
            fn wheels_follow_imu(&self) -> bool {
                false
            }
            fn on_serial(&mut self, _: TimeNs, _: &Message) {}
            fn arm(&mut self, _: TimeNs, _: u16) {}
            fn disarm(&mut self, _: TimeNs) {}
            fn command(&mut self, _: TimeNs, _: [f64; 2]) {}
            fn flush_serial(&mut self, _: &mut dyn FnMut(&Message)) {}
            fn take_wheels(&mut self) -> Option<crate::motors::WheelReading> {
                None
            }
            fn health(&self) -> MotorHealth {
                self.0.health()
            }
            fn applied_nm(&self) -> [f64; 2] {
                [0.0; 2]
            }
        }
        let config = BridgeConfig::defaults(&twip_plant::PlantConfig::paper()).link;
        let mut link = HostLink::new(config, ImuOnly(SerialMotors::new(config.estimator.wheels)), 0);
        let h = Hello {
            capabilities: CAP_GYRO | CAP_ACCEL,
            wheel_rate_hz: 0,
            max_torque_nm: 0.0,
            max_watchdog_ms: 0,
            ..hello()
        };
        let mut frame = [0u8; MAX_WIRE_FRAME];
        let n = encode_frame(0, &Message::Hello(h), &mut frame);
        link.receive(0, &frame[..n], |_| {});
        assert_eq!(link.hello_refusal(), None);
    }

    #[test]
    fn a_device_that_never_confirms_arming_is_a_fault() {
        let mut f = Fed::new(hello());
        f.confirm = false;
        f.run(2000, untouched);
        let armed = f.armed_at().unwrap_or(0);
        let (at, reason) = f.disarmed().unwrap_or((0, DisarmReason::Finished));
        assert_eq!(reason, DisarmReason::DeviceFault);
        assert!((100..=102).contains(&(at - armed)), "{armed} {at}");
        assert_eq!(f.detail(), Detail::ArmNotConfirmed { timeout_ms: 100 });
    }

    #[test]
    fn an_imu_that_stops_while_the_wheels_go_on_is_a_stale_sensor() {
        let mut f = Fed::new(hello());
        f.run(2000, |ms, m| !(ms >= 1200 && matches!(m, Message::Imu(_))));
        assert!(f.armed_at().is_some_and(|t| t < 1200));
        // The last IMU sample came at 1199 ms; 20 ms later, plus the first ms over.
        assert_eq!(f.disarmed(), Some((1199 + 21, DisarmReason::StaleSensor)));
        assert!(
            matches!(
                f.detail(),
                Detail::Silent {
                    stream: Stream::Imu,
                    ms: 21
                }
            ),
            "{:?}",
            f.detail()
        );
    }

    /// The tamper from 1 s on (armed by then).
    fn from_1s(mut change: impl FnMut(&mut Message)) -> impl FnMut(u32, &mut Message) -> bool {
        move |ms, m| {
            if ms >= 1000 {
                change(m);
            }
            true
        }
    }

    /// Runs a tampered device; asserts the burst disarms within the 11 bad samples it takes and
    /// that no state built from a rejected value was published.
    fn implausible(change: impl FnMut(&mut Message), field: Field, check: Check) -> Fed {
        let mut f = Fed::new(hello());
        f.run(1200, from_1s(change));
        assert!(f.armed_at().is_some_and(|t| t < 1000));
        let (at, reason) = f.disarmed().unwrap_or((0, DisarmReason::Finished));
        assert_eq!(reason, DisarmReason::ImplausibleData, "{:?}", f.transitions);
        assert!((1010..=1011).contains(&at), "{at}");
        let Detail::Implausible { violation, count } = f.detail() else {
            panic!("{:?}", f.detail());
        };
        assert_eq!((violation.field, violation.check), (field, check));
        assert!(count > 10);
        for (_, s) in &f.states {
            assert!(s.iter().all(|v| v.is_finite() && v.abs() < 1e-3), "{s:?}");
        }
        // Not one state after the tampering: the wheel samples of those instants publish nothing.
        assert!(
            f.states.iter().all(|(ms, _)| *ms < 1000),
            "a state built on a rejected sample"
        );
        f
    }

    #[test]
    fn an_infinite_acceleration_is_a_bad_sample_and_a_burst_of_them_disarms() {
        implausible(
            |m| {
                if let Message::Imu(s) = m {
                    s.accel_m_s2[0] = f32::INFINITY;
                }
            },
            Field::Accel(0),
            Check::NotFinite,
        );
    }

    #[test]
    fn counts_that_jump_by_two_to_the_31_are_bad_samples() {
        implausible(
            |m| {
                if let Message::Wheel(w) = m {
                    w.counts[0] = w.counts[0].wrapping_add(i32::MIN);
                }
            },
            Field::Counts(0),
            Check::Jump,
        );
    }

    #[test]
    fn an_impossible_encoder_rate_is_a_bad_sample() {
        implausible(
            |m| {
                if let Message::Wheel(w) = m {
                    w.counts_per_s[0] = 1e30;
                }
            },
            Field::CountsPerS(0),
            Check::Range,
        );
    }

    #[test]
    fn imu_stamps_that_run_ahead_of_the_host_are_bad_samples() {
        implausible(
            |m| {
                if let Message::Imu(s) = m {
                    s.t_us = s.t_us.wrapping_add(5_000_000);
                }
            },
            Field::ImuTime,
            Check::AheadOfHost,
        );
    }

    #[test]
    fn a_few_bad_samples_are_counted_and_the_run_goes_on() {
        let mut f = Fed::new(hello());
        f.run(2000, |ms, m| {
            if ms % 50 == 0
                && let Message::Imu(s) = m
            {
                s.gyro_rad_s[1] = f32::NAN;
            }
            true
        });
        assert_eq!(f.disarmed(), None);
        assert_eq!(f.link.bad_samples().of(Field::Gyro(1)), 40);
        assert_eq!(f.link.rejected_samples(), 0, "none reached the estimator");
    }

    #[test]
    fn a_pong_with_a_ten_second_turnaround_is_discarded_not_fitted() {
        let mut f = Fed::new(hello());
        f.run(1000, untouched);
        let before = f.link.clock().to_host_ns(u64::from(OFFSET_US) + (1 << 32) + 1_000_000);
        // A Ping goes out every 50 ms; its Pong comes a step later.
        f.run(1100, |ms, m| {
            if ms == 1051
                && let Message::Pong {
                    device_rx_us,
                    device_tx_us,
                    ..
                } = m
            {
                *device_tx_us = device_rx_us.wrapping_add(10_000_000);
            }
            true
        });
        assert_eq!(f.disarmed(), None);
        assert_eq!(f.link.bad_samples().of(Field::PongTurnaround), 1);
        let after = f.link.clock().to_host_ns(u64::from(OFFSET_US) + (1 << 32) + 1_000_000);
        assert!(f.link.clock().points() > 5);
        let (b, a) = (before.unwrap_or(0) as f64, after.unwrap_or(0) as f64);
        assert!((a - b).abs() < 1e5, "the fit moved by {} ns", a - b);
    }

    #[test]
    fn pongs_echoing_what_was_never_sent_leave_the_clock_unsynced_and_refuse() {
        let mut f = Fed::new(hello());
        f.run(1100, |_, m| {
            if let Message::Pong { host_t0, .. } = m {
                *host_t0 = 0;
            }
            true
        });
        assert!(!f.link.clock().is_synced());
        assert_eq!(f.armed_at(), None);
        // 1 s after the Hello (at 0), not at the connect timeout.
        assert_eq!(f.disarmed(), Some((1001, DisarmReason::NoClockSync)));
        let Detail::NoClockSync { pongs, last: Some(v) } = f.detail() else {
            panic!("{:?}", f.detail());
        };
        assert!(pongs >= 19, "{pongs}");
        assert_eq!((v.field, v.check, v.value), (Field::PongHostT0, Check::NotSent, 0.0));
    }

    #[test]
    fn a_device_that_never_answers_ping_refuses_with_no_clock_sync() {
        let mut f = Fed::new(hello());
        f.run(1100, |_, m| !matches!(m, Message::Pong { .. }));
        assert_eq!(f.disarmed(), Some((1001, DisarmReason::NoClockSync)));
        assert_eq!(f.detail(), Detail::NoClockSync { pongs: 0, last: None });
    }

    #[test]
    fn a_status_claiming_armed_before_any_arm_is_a_protocol_violation() {
        let mut f = Fed::new(hello());
        f.run(200, |_, m| {
            if let Message::Status(s) = m {
                s.state = device_state::ARMED;
            }
            true
        });
        assert_eq!(f.disarmed(), Some((50, DisarmReason::ProtocolViolation)));
        assert_eq!(f.detail(), Detail::ArmedBeforeArm);
        assert!(!f.arms.contains(&true));
    }

    #[test]
    fn status_and_pong_that_stop_while_armed_are_a_stale_link() {
        let mut f = Fed::new(hello());
        f.run(2000, |ms, m| {
            !(ms >= 1000 && matches!(m, Message::Status(_) | Message::Pong { .. }))
        });
        let (at, reason) = f.disarmed().unwrap_or((0, DisarmReason::Finished));
        assert_eq!(reason, DisarmReason::StaleLink);
        // The last Pong answered the Ping before 1000 ms: 250 ms on.
        assert!((1200..=1260).contains(&at), "{at}");
        assert!(
            matches!(
                f.detail(),
                Detail::Silent {
                    stream: Stream::Pong,
                    ..
                }
            ),
            "{:?}",
            f.detail()
        );
    }

    #[test]
    fn a_stall_of_the_host_is_not_the_devices_fault() {
        // The bridge reads nothing for 300 ms, then everything queued at once: old samples, but
        // explained by the host's own gap; no Ping went out, so no Pong is missing.
        let mut f = Fed::new(hello());
        f.stall = 1000..1300;
        f.run(2000, untouched);
        assert!(f.rejected.is_empty(), "{:?}", &f.rejected[..f.rejected.len().min(3)]);
        assert_eq!(f.disarmed(), None, "{:?}", f.detail());
    }

    #[test]
    fn a_driver_fault_is_named_by_its_bit() {
        let mut f = Fed::new(hello());
        f.run(1500, |ms, m| {
            if ms >= 1000
                && let Message::Status(s) = m
            {
                s.state = device_state::FAULT;
                s.faults = FAULT_DRIVER;
            }
            true
        });
        assert_eq!(f.disarmed().map(|d| d.1), Some(DisarmReason::DeviceFault));
        assert_eq!(f.detail(), Detail::Faults { bits: FAULT_DRIVER });
    }

    #[test]
    fn a_refused_arm_is_a_device_fault_naming_the_faults() {
        let mut f = Fed::new(hello());
        f.confirm = false;
        f.run(1500, |ms, m| {
            if ms >= 500
                && let Message::Status(s) = m
            {
                s.faults = crate::message::FAULT_ARM_REFUSED;
            }
            true
        });
        assert_eq!(f.disarmed().map(|d| d.1), Some(DisarmReason::DeviceFault));
        assert_eq!(
            f.detail(),
            Detail::ArmRefused {
                bits: crate::message::FAULT_ARM_REFUSED
            }
        );
    }

    #[test]
    fn a_status_with_an_unknown_state_or_torque_beyond_the_device_range_is_not_applied() {
        let mut f = Fed::new(hello());
        f.run(1500, |ms, m| {
            if ms >= 1000
                && let Message::Status(s) = m
            {
                s.applied_torque_nm = [f32::INFINITY, 0.0];
            }
            true
        });
        assert_eq!(f.link.bad_samples().of(Field::StatusTorque(0)), 5);
        // No usable Status for 350 ms while armed: the link is stale.
        assert_eq!(f.disarmed().map(|d| d.1), Some(DisarmReason::StaleLink));
    }

    #[test]
    fn no_drive_publishes_the_state_and_never_arms_or_commands_the_device() {
        let mut config = BridgeConfig::defaults(&twip_plant::PlantConfig::paper()).link;
        config.arming.enabled = false;
        let mut f = Fed::with(config, hello());
        f.run(2000, untouched);
        // No hold: armed (as if) once the clock synced.
        assert!(f.armed_at().is_some_and(|t| t < 100), "{:?}", f.transitions);
        assert!(f.states.len() > 1900);
        assert!(f.torques.is_empty() && !f.arms.contains(&true));
    }

    #[test]
    fn a_dry_run_holds_then_commands_zero_and_never_arms_the_device() {
        let mut config = BridgeConfig::defaults(&twip_plant::PlantConfig::paper()).link;
        config.arming.dry_run = true;
        let mut f = Fed::with(config, hello());
        f.run(2000, untouched);
        assert!(f.armed_at().is_some_and(|t| t >= 500));
        assert!(f.torques.len() > 1000 && f.torques.iter().all(|t| *t == [0.0, 0.0]));
        assert!(!f.arms.contains(&true));
    }
}
