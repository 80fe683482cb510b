//! The host's side of the link to one device: bytes in, state estimates and events out; torque in,
//! bytes out; every safety rule on the way.
//!
//! [`HostLink::receive`] decodes what arrived and updates the estimator, the clock mapping and
//! the drives' status; [`HostLink::poll`], called every control period, checks every disarm
//! condition, steps the arming state machine, and hands the frames to send (hello requests,
//! pings, heartbeats, arm/disarm, torque) to the caller. No I/O, no clock: the shell passes
//! `now_ns` (CLOCK_MONOTONIC) and does the reading and writing.

use crate::arming::{ArmConfig, ArmState, Arming, DisarmReason, Transition};
use crate::can::CanFrame;
use crate::clock::ClockSync;
use crate::estimator::{Estimator, EstimatorConfig};
use crate::message::{FrameError, Hello, MAX_WIRE_FRAME, Message, PROTOCOL_VERSION, Status, encode_frame};
use crate::motors::{MotorDriver, MotorHealth};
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
}

impl<M: MotorDriver> HostLink<M> {
    /// A link created at `now_ns`, nothing heard yet.
    pub fn new(config: LinkConfig, motors: M, now_ns: TimeNs) -> Self {
        let ping_wire = wire_time_ns(14, config.baud);
        let pong_wire = wire_time_ns(22, config.baud);
        Self {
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

    /// Estimator rejections (non-finite or out-of-order samples).
    pub fn rejected_samples(&self) -> u64 {
        self.estimator.rejected()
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
        let t = self.arming.trip(now_ns, reason);
        if t.is_some() {
            self.stop_cycles_left = STOP_CYCLES;
        }
        t
    }

    /// Decodes `bytes` received at `now_ns`; calls `each` for what they produced.
    pub fn receive(&mut self, now_ns: TimeNs, bytes: &[u8], mut each: impl FnMut(LinkEvent)) {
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
                each(LinkEvent::Hello(h));
            }
            Message::Imu(s) => {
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
            } => self.clock.pong(host_t0, now_ns, device_rx_us, device_tx_us),
            Message::Wheel(_) | Message::Status(_) => {
                self.motors.on_serial(now_ns, &message);
                if let Message::Status(s) = message {
                    each(LinkEvent::Status(s));
                    if s.state == crate::message::device_state::ARMED {
                        self.device_acked = true;
                    }
                }
                if let Some(r) = self.motors.take_wheels()
                    && self.estimator.wheel_angles(r.t_us, r.angle_rad, r.rate_rad_s)
                {
                    self.last_wheel_ns = now_ns;
                    if self.motors.wheels_follow_imu() {
                        self.emit_state(now_ns, each);
                    }
                }
            }
            _ => {}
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

    /// The first disarm condition that holds now, if any.
    fn fault(&self, now_ns: TimeNs, control: &Control) -> Option<DisarmReason> {
        let c = &self.config;
        if control.error {
            return Some(DisarmReason::Error);
        }
        if control.stop {
            return Some(DisarmReason::StopRequested);
        }
        if !control.launcher_alive {
            return Some(DisarmReason::LauncherLost);
        }
        if control.finished {
            return Some(DisarmReason::Finished);
        }
        if !self.arming.is_armed() {
            return None;
        }
        if !control.controller_alive {
            return Some(DisarmReason::ControllerSilence);
        }
        if now_ns.saturating_sub(self.last_rx_ns) > c.device_timeout_ns {
            return Some(DisarmReason::DeviceSilence);
        }
        // A stale sensor while other frames still flow (else it is the device's silence, above).
        let flowing = now_ns.saturating_sub(self.last_rx_ns) <= c.stale_timeout_ns / 4;
        if flowing
            && (now_ns.saturating_sub(self.last_imu_ns) > c.stale_timeout_ns
                || now_ns.saturating_sub(self.last_wheel_ns) > c.stale_timeout_ns)
        {
            return Some(DisarmReason::StaleSensor);
        }
        if self.bad_in_window > c.max_bad_frames
            && now_ns.saturating_sub(self.bad_window_start_ns) <= c.bad_frame_window_ns
        {
            return Some(DisarmReason::BadFrameBurst);
        }
        if !self.arming.config().dry_run {
            match self.motors.health() {
                MotorHealth::Fault(_) | MotorHealth::ArmRefused => return Some(DisarmReason::DeviceFault),
                // Armed, acknowledged, and now disarmed: the device stopped on its own.
                MotorHealth::Disarmed if self.device_acked => return Some(DisarmReason::DeviceFault),
                _ => {}
            }
            if let Some(t) = self.arm_requested_ns
                && !self.device_acked
                && now_ns.saturating_sub(t) > c.arm_ack_timeout_ns
            {
                return Some(DisarmReason::DeviceFault);
            }
        }
        None
    }

    /// A CAN frame heard at `now_ns` (the CAN profile): to the motor driver, and its wheel
    /// reading to the estimator; `each` gets the state if the wheels carry it.
    pub fn receive_can(&mut self, now_ns: TimeNs, frame: &CanFrame, mut each: impl FnMut(LinkEvent)) {
        self.motors.on_can(now_ns, frame);
        if let Some(r) = self.motors.take_wheels()
            && self.estimator.wheel_angles(r.t_us, r.angle_rad, r.rate_rad_s)
        {
            self.last_wheel_ns = now_ns;
            if self.motors.wheels_follow_imu() {
                self.emit_state(now_ns, &mut each);
            }
        }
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
            self.next_ping_ns = now_ns + PING_PERIOD_NS;
        }
        if now_ns >= self.next_heartbeat_ns {
            let uptime_ms = (now_ns.saturating_sub(self.started_ns) / 1_000_000) as u32;
            link_messages[2] = Some(Message::Heartbeat { uptime_ms });
            self.next_heartbeat_ns = now_ns + HEARTBEAT_PERIOD_NS;
        }

        let mut transition = None;
        if !self.arming.is_disarmed() {
            if let Some(reason) = self.fault(now_ns, control) {
                transition = self.arming.trip(now_ns, reason);
                self.stop_cycles_left = STOP_CYCLES;
            } else {
                let fresh = now_ns.saturating_sub(self.last_imu_ns) <= self.config.stale_timeout_ns
                    && now_ns.saturating_sub(self.last_wheel_ns) <= self.config.stale_timeout_ns;
                let healthy = self.arming.config().dry_run
                    || matches!(self.motors.health(), MotorHealth::Disarmed | MotorHealth::Unknown);
                let ready = control.controller_alive
                    && self.hello.is_some_and(|h| h.protocol_version == PROTOCOL_VERSION)
                    && self.clock.is_synced()
                    && fresh
                    && healthy;
                let phi = self.estimator.state().map(|x| x[0]);
                transition = self.arming.update(now_ns, ready, phi);
                match transition {
                    Some(Transition::Armed) => {
                        self.torque.reset(now_ns);
                        if !self.arming.config().dry_run {
                            self.motors.arm(now_ns, self.config.watchdog_ms);
                            self.arm_requested_ns = Some(now_ns);
                        }
                    }
                    Some(Transition::Disarmed(_)) => self.stop_cycles_left = STOP_CYCLES,
                    None => {}
                }
            }
        }

        if self.arming.is_armed() && (control.command_due || transition == Some(Transition::Armed)) {
            let mapped = self.torque.map(now_ns, control.torque_nm);
            self.last_command = if self.arming.drives_motors() {
                mapped
            } else {
                MotorTorques { nm: [0.0; 2], ..mapped }
            };
            self.motors.command(now_ns, self.last_command.nm);
        } else if self.stop_cycles_left > 0 {
            // Upkie's convention: several stop cycles, torque zero, then disarm.
            self.stop_cycles_left -= 1;
            self.last_command.nm = [0.0; 2];
            self.motors.command(now_ns, [0.0; 2]);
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
    use crate::core::BridgeConfig;
    use crate::message::{Hello, ImuSample, WheelSample};
    use crate::motors::SerialMotors;

    const MS: u64 = 1_000_000;

    #[test]
    fn wire_times_at_921600_baud() {
        // 8N1: 10 bits a byte; 14 bytes = 140 bits / 921 600 bit/s = 151.9 µs.
        assert_eq!(wire_time_ns(14, 921_600), 151_910);
        assert_eq!(wire_time_ns(64, 115_200), 5_555_556);
    }

    /// A link fed by hand for 2 s: a Hello of `version`, pongs, upright samples every ms (IMU
    /// samples only before `imu_until_ms`), and, if `confirm`, a status that confirms arming.
    fn fed_link(version: u16, imu_until_ms: u32, confirm: bool) -> (HostLink<SerialMotors>, Vec<Option<Transition>>) {
        let config = BridgeConfig::defaults(&twip_plant::PlantConfig::paper()).link;
        let mut link = HostLink::new(config, SerialMotors::new(config.estimator.wheels), 0);
        let mut frame = [0u8; MAX_WIRE_FRAME];
        let mut wire = |seq: u8, m: Message| {
            let n = encode_frame(seq, &m, &mut frame);
            frame[..n].to_vec()
        };
        let hello = Message::Hello(Hello {
            protocol_version: version,
            capabilities: 0,
            imu_rate_hz: 1000,
            wheel_rate_hz: 1000,
            encoder_counts_per_rev: 16_384,
            max_torque_nm: 1.0,
            device_id: 0,
            firmware_version: 0,
            max_watchdog_ms: 500,
        });
        link.receive(0, &wire(0, hello), |_| {});
        let mut transitions = Vec::new();
        for k in 1..2000u32 {
            let now = u64::from(k) * MS;
            let t_us = k * 1000;
            let mut bytes = Vec::new();
            if k < imu_until_ms {
                bytes.extend(wire(
                    1,
                    Message::Imu(ImuSample {
                        t_us,
                        gyro_rad_s: [0.0; 3],
                        accel_m_s2: [0.0, 0.0, 9.81],
                        fused_pitch_rad: f32::NAN,
                    }),
                ));
            }
            if confirm && k % 10 == 0 && matches!(link.arm_state(), ArmState::Armed { .. }) {
                bytes.extend(wire(
                    4,
                    Message::Status(Status {
                        t_us,
                        state: crate::message::device_state::ARMED,
                        faults: 0,
                        rx_bad_frames: 0,
                        applied_torque_nm: [0.0; 2],
                    }),
                ));
            }
            bytes.extend(wire(
                2,
                Message::Wheel(WheelSample {
                    t_us,
                    counts: [0, 0],
                    counts_per_s: [0.0, 0.0],
                }),
            ));
            if k % 50 == 0 {
                bytes.extend(wire(
                    3,
                    Message::Pong {
                        host_t0: now - 200_000,
                        device_rx_us: t_us - 100,
                        device_tx_us: t_us - 90,
                    },
                ));
            }
            link.receive(now, &bytes, |_| {});
            transitions.push(link.poll(now, &Control::idle(true), |_| {}));
        }
        (link, transitions)
    }

    #[test]
    fn arms_against_a_device_of_our_version_only() {
        let (_, t) = fed_link(PROTOCOL_VERSION, u32::MAX, true);
        assert!(t.contains(&Some(Transition::Armed)));
        assert!(!t.iter().any(|x| matches!(x, Some(Transition::Disarmed(_)))));
        let (link, t) = fed_link(PROTOCOL_VERSION + 1, u32::MAX, true);
        assert!(t.iter().all(Option::is_none), "{:?}", link.arm_state());
    }

    #[test]
    fn a_device_that_never_confirms_arming_is_a_fault() {
        // The hand-fed device never sends a Status: 100 ms after the arm request, a fault.
        let (link, t) = fed_link(PROTOCOL_VERSION, u32::MAX, false);
        let armed = t.iter().position(|x| *x == Some(Transition::Armed)).unwrap();
        let disarmed = t
            .iter()
            .position(|x| *x == Some(Transition::Disarmed(DisarmReason::DeviceFault)))
            .unwrap();
        assert!((100..=102).contains(&(disarmed - armed)), "{armed} {disarmed}");
        assert!(matches!(link.arm_state(), ArmState::Disarmed { .. }));
    }

    #[test]
    fn an_imu_that_stops_while_the_wheels_go_on_is_a_stale_sensor() {
        let (link, t) = fed_link(PROTOCOL_VERSION, 1200, true);
        let armed = t.iter().position(|x| *x == Some(Transition::Armed)).unwrap();
        assert!(armed < 1200);
        let stale = t
            .iter()
            .position(|x| *x == Some(Transition::Disarmed(DisarmReason::StaleSensor)))
            .unwrap();
        // The last IMU sample came at 1199 ms (index 1198); 20 ms later, plus the first ms over.
        assert_eq!(stale, 1198 + 21, "{:?}", link.arm_state());
    }
}
