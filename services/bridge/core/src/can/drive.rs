//! The skeleton every CAN motor driver shares, written once: [`CanDriver`] runs one protocol's
//! state machine ([`Protocol`]) for two wheels and does the rest — the arming phases, the queue
//! of frames to send, the wheel readings handed to the estimator and their plausibility checks,
//! health, the fault latch and the stop of both drives, the lost-drive and arm timeouts, and the
//! zero-torque frames that keep disarmed drives fed. A motor protocol is its codec, its
//! [`Protocol`] and its [`EmulatedDrive`](super::EmulatedDrive); [`testing::Rig`] drives the
//! host driver against the emulated drives in the protocols' tests.

use super::{CanFrame, Frame};
use crate::cause::{Detail, DriveProtocol};
use crate::message::Message;
use crate::motors::{MotorDriver, MotorHealth, WheelReading};
use crate::plausibility::{self, Field, ReplyChecks, Violation, WheelTrack};
use std::fmt::Debug;
use twip_shared_types::TimeNs;

/// Where a driver is in arming.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Zero torque: every command goes out as zero.
    Disarmed,
    /// The arm request went out; waiting for both drives to be ready.
    Arming {
        /// When it was queued, ns.
        since_ns: TimeNs,
    },
    /// Both drives ready: commands apply.
    Armed,
}

/// Frames queued for the next flush, in order; a frame queued under the key of a queued one
/// takes its place (only the newest command of a kind matters).
#[derive(Clone, Debug)]
pub struct Outbox<K> {
    frames: Vec<(K, CanFrame)>,
}

impl<K: Copy + PartialEq> Outbox<K> {
    fn new() -> Self {
        Self {
            frames: Vec::with_capacity(24),
        }
    }

    /// Queues `frame` under `key`.
    pub fn queue(&mut self, key: K, frame: CanFrame) {
        if let Some(slot) = self.frames.iter_mut().find(|(k, _)| *k == key) {
            slot.1 = frame;
        } else {
            self.frames.push((key, frame));
        }
    }

    /// True when a queued frame's key satisfies `f`.
    pub fn any(&self, f: impl Fn(&K) -> bool) -> bool {
        self.frames.iter().any(|(k, _)| f(k))
    }
}

/// A protocol's fault, as the skeleton latches and reports it.
pub trait DriverFault: Copy + Debug {
    /// The wheel concerned: 0 left, 1 right.
    fn wheel(&self) -> usize;
    /// The kind, 1..=15 (the code's high nibble).
    fn kind(&self) -> u16;
    /// The drive's own error word; 0 for a fault the driver found itself.
    fn word(&self) -> u32;
    /// kind × 16 + wheel: what [`MotorHealth::Fault`] carries.
    fn code(&self) -> u16 {
        self.kind() * 16 + self.wheel() as u16
    }
}

/// What the skeleton takes from a protocol's configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settings {
    /// Commands are clamped to ±this, N·m at the motor shaft.
    pub torque_limit_nm: f64,
    /// A drive not heard (heartbeat, reply) for longer than this is lost, ns.
    pub silence_timeout_ns: TimeNs,
    /// Both drives must be ready within this long after the arm request, ns.
    pub arm_timeout_ns: TimeNs,
    /// While disarmed, a zero-torque frame per drive this often (its watchdog, its replies), ns.
    pub idle_period_ns: TimeNs,
}

/// One motor protocol's half of a [`CanDriver`]: its configuration, what it tracks per wheel,
/// and its state machine. The hooks that see frames get the whole driver: they read its
/// `phase`, queue into its `outbox`, and report through it — a drive heard (`heard`), ready
/// while arming (`set_ready`), a reading checked and taken (`check_sample`, then `accept` and
/// `read_wheel`, or `reject`), a fault (`trip`).
pub trait Protocol: Sized + Clone + Debug {
    /// The driver's configuration.
    type Config: Copy + Debug;
    /// Why the driver stopped.
    type Fault: DriverFault;
    /// The key under which a queued frame is replaced by a newer one.
    type Key: Copy + PartialEq + Debug;
    /// The protocol, as a disarm's detail names it.
    const PROTOCOL: DriveProtocol;

    /// The state for `config`; `Err` names what is wrong with the configuration.
    fn new(config: Self::Config) -> Result<Self, String>;
    /// The configuration.
    fn config(&self) -> &Self::Config;
    /// What the skeleton takes from it.
    fn settings(&self) -> Settings;
    /// Warnings from the start (settings that do not fit the rig).
    fn start_warnings(&self) -> Vec<String> {
        Vec::new()
    }
    /// Warnings at the first arm (settings the driver cannot check), for a `watchdog_ms` arm.
    fn arm_warnings(&self, watchdog_ms: u16) -> Vec<String>;
    /// The drive of `wheel` in words: "left ODrive (node 0)".
    fn who(&self, wheel: usize) -> String;
    /// `fault` in words (the skeleton puts [`who`](Self::who) in front).
    fn describe(&self, fault: &Self::Fault) -> String;
    /// The fault of the drive of `wheel`, silent for `silent_ns`.
    fn lost(&self, wheel: usize, silent_ns: TimeNs) -> Self::Fault;
    /// The fault of the drive of `wheel`, not ready within the arm timeout.
    fn arm_timeout(&self, wheel: usize) -> Self::Fault;
    /// The frame commanding `nm` (N·m at the shaft, wheel direction, within the limit) to
    /// `wheel`, its key, and the torque it commands (N·m, wheel direction, after the drive's
    /// own range).
    fn torque(&self, wheel: usize, nm: f64) -> (f64, Self::Key, CanFrame);
    /// The frame that keeps the drive of `wheel` fed while the driver is disarmed or tripped, and
    /// its key: by default the zero-torque command; a protocol whose zero torque keeps the drive
    /// engaged (moteus: position mode) sends its stop instead.
    fn idle(&self, wheel: usize) -> (Self::Key, CanFrame) {
        let (_, key, frame) = self.torque(wheel, 0.0);
        (key, frame)
    }
    /// True when a frame queued under `key` already keeps the drive of `wheel` fed.
    fn feeds(&self, wheel: usize, key: &Self::Key) -> bool;
    /// Queues the disarm of `wheel`'s drive (zero torque, idle).
    fn disarm_frames(&self, wheel: usize, out: &mut Outbox<Self::Key>);
    /// Queues the stop of `wheel`'s drive after a fault (by default its disarm).
    fn stop_frames(&self, wheel: usize, out: &mut Outbox<Self::Key>) {
        self.disarm_frames(wheel, out);
    }
    /// Queues the arm request and resets the protocol's arming state (the skeleton has set
    /// [`Phase::Arming`] and zeroed the commands).
    fn on_arm(driver: &mut CanDriver<Self>, now_ns: TimeNs);
    /// A frame heard on the bus at `now_ns` (every frame: the protocol picks its own).
    fn on_frame(driver: &mut CanDriver<Self>, now_ns: TimeNs, frame: &CanFrame);
    /// Time passes to `now_ns`, after the timeouts and before the send (periodic requests).
    fn poll(_driver: &mut CanDriver<Self>, _now_ns: TimeNs) {}
    /// The torques the drives apply while armed, N·m at the shafts (by default the commands).
    fn applied_nm(driver: &CanDriver<Self>) -> [f64; 2] {
        driver.commanded_nm
    }
}

/// A drive's reading of one wheel in the drive's own units, to check.
#[derive(Clone, Copy, Debug)]
pub struct DriveSample {
    /// The angle (unwrapped).
    pub angle: f64,
    /// The rate.
    pub rate: f64,
    /// The drive's message period, ns: the bounds' elapsed time at least (arrival stamps bunch).
    pub period_ns: TimeNs,
    /// Units per wheel radian.
    pub unit_per_rad: f64,
    /// The angle's resolution, in its unit.
    pub quantum: f64,
    /// The angle's and the rate's names.
    pub fields: (Field, Field),
}

/// Two drives (one per wheel) on the CAN bus behind protocol `P`: the [`MotorDriver`] of the
/// CAN profile. Every fault latches, stops both drives ([`Protocol::stop_frames`]) and holds
/// until [`clear_fault`](Self::clear_fault).
#[derive(Clone, Debug)]
pub struct CanDriver<P: Protocol> {
    /// The protocol's half.
    pub(crate) proto: P,
    settings: Settings,
    phase: Phase,
    fault: Option<P::Fault>,
    /// The frames to send at the next flush.
    pub(crate) outbox: Outbox<P::Key>,
    heard_ns: [Option<TimeNs>; 2],
    ready: [bool; 2],
    tracks: [WheelTrack; 2],
    checks: ReplyChecks,
    angle_rad: [f64; 2],
    rate_rad_s: [Option<f64>; 2],
    fresh: [bool; 2],
    pending: Option<WheelReading>,
    last_taken_us: Option<u64>,
    commanded_nm: [f64; 2],
    previous_nm: [f64; 2],
    warnings: Vec<String>,
    warned_arm: bool,
    next_idle_ns: TimeNs,
}

impl<P: Protocol> CanDriver<P> {
    /// A driver for `config`, checked first.
    pub fn new(config: P::Config) -> Result<Self, String> {
        let proto = P::new(config)?;
        Ok(Self {
            settings: proto.settings(),
            warnings: proto.start_warnings(),
            proto,
            phase: Phase::Disarmed,
            fault: None,
            outbox: Outbox::new(),
            heard_ns: [None; 2],
            ready: [false; 2],
            tracks: [WheelTrack::default(); 2],
            checks: ReplyChecks::default(),
            angle_rad: [0.0; 2],
            rate_rad_s: [None; 2],
            fresh: [false; 2],
            pending: None,
            last_taken_us: None,
            commanded_nm: [0.0; 2],
            previous_nm: [0.0; 2],
            warned_arm: false,
            next_idle_ns: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &P::Config {
        self.proto.config()
    }

    /// The latched fault, if any.
    pub fn fault(&self) -> Option<P::Fault> {
        self.fault
    }

    /// Forgets a latched fault (the next arm clears the drives' own errors, where they latch).
    pub fn clear_fault(&mut self) {
        self.fault = None;
    }

    /// Warnings for the log since the last call (settings to fix, errors seen while disarmed).
    pub fn take_warnings(&mut self) -> Vec<String> {
        std::mem::take(&mut self.warnings)
    }

    /// The latched fault in words, the drive first: "left ODrive (node 0): …".
    pub fn describe_fault(&self) -> Option<String> {
        let f = self.fault?;
        Some(format!("{}: {}", self.proto.who(f.wheel()), self.proto.describe(&f)))
    }

    /// Where arming is.
    pub(crate) fn phase(&self) -> Phase {
        self.phase
    }

    /// The last commands, N·m at the shafts, wheel direction (zero when disarmed).
    pub(crate) fn commanded_nm(&self) -> [f64; 2] {
        self.commanded_nm
    }

    /// The commands before the last.
    pub(crate) fn previous_nm(&self) -> [f64; 2] {
        self.previous_nm
    }

    /// Adds a warning for the log.
    pub(crate) fn warn(&mut self, text: String) {
        self.warnings.push(text);
    }

    /// Latches `fault` (the first one stays) and queues the stop of both drives: pending
    /// commands go, pending requests (error details) stay ahead of it.
    pub(crate) fn trip(&mut self, fault: P::Fault) {
        if self.fault.is_some() {
            return;
        }
        self.fault = Some(fault);
        self.phase = Phase::Disarmed;
        self.commanded_nm = [0.0; 2];
        self.outbox.frames.retain(|(_, f)| f.is_remote_frame());
        for k in 0..2 {
            self.proto.stop_frames(k, &mut self.outbox);
        }
    }

    /// The drive of `wheel` was heard (its liveness message) at `now_ns`.
    pub(crate) fn heard(&mut self, wheel: usize, now_ns: TimeNs) {
        self.heard_ns[wheel] = Some(now_ns);
    }

    /// While arming, whether the drive of `wheel` is ready now; armed once both are.
    pub(crate) fn set_ready(&mut self, wheel: usize, ready: bool) {
        if let Phase::Arming { .. } = self.phase {
            self.ready[wheel] = ready;
            if self.ready == [true; 2] {
                self.phase = Phase::Armed;
            }
        }
    }

    /// Checks `s` of `wheel` heard at `now_ns`: finite, a rate a wheel can have, an angle that
    /// moved no more than that rate allows since the last accepted one, and a rate that agrees
    /// with the angles when the arrival spacing is near the drive's period (an adapter's batches
    /// bunch them). Bounded on arrival stamps, no shorter than the period.
    pub(crate) fn check_sample(
        &self,
        now_ns: TimeNs,
        wheel: usize,
        s: &DriveSample,
    ) -> Result<plausibility::WheelReading, Violation> {
        let period_s = s.period_ns as f64 * 1e-9;
        let t_s = now_ns as f64 * 1e-9;
        let track = &self.tracks[wheel];
        let spacing = track.last_t_s().map(|t| t_s - t);
        let reading = plausibility::WheelReading {
            t_s,
            angle: s.angle,
            rate: Some(s.rate),
            min_dt_s: period_s,
            unit_per_rad: s.unit_per_rad,
            quantum: s.quantum,
            rate_consistency: spacing.is_some_and(|d| d >= 0.5 * period_s && d <= 2.0 * period_s),
        };
        track.check(&reading, s.fields, &self.checks.limits)?;
        Ok(reading)
    }

    /// Takes `reading` of `wheel` as the reference of the next checks.
    pub(crate) fn accept(&mut self, wheel: usize, reading: &plausibility::WheelReading) {
        self.tracks[wheel].accept(reading);
    }

    /// Keeps `v` for the link: a bad sample, counted and never used.
    pub(crate) fn reject(&mut self, v: Violation) {
        self.checks.reject(v);
    }

    /// `wheel` reads `angle_rad` and `rate_rad_s` (at the wheel, forward positive) at `now_ns`.
    /// Once both wheels were read, every reading makes one of both, the newest of each stamped
    /// now (two readings of one instant would be one too many for the estimator).
    pub(crate) fn read_wheel(&mut self, now_ns: TimeNs, wheel: usize, angle_rad: f64, rate_rad_s: Option<f64>) {
        self.angle_rad[wheel] = angle_rad;
        self.rate_rad_s[wheel] = rate_rad_s;
        self.fresh[wheel] = angle_rad.is_finite();
        let t_us = now_ns / 1000;
        if self.fresh == [true; 2] && self.last_taken_us != Some(t_us) {
            self.pending = Some(WheelReading {
                t_us,
                angle_rad: self.angle_rad,
                rate_rad_s: self.rate_rad_s,
            });
        }
    }

    /// A lost drive, then an arm timeout: tripped.
    fn check_timeouts(&mut self, now_ns: TimeNs) {
        let s = self.settings;
        if self.fault.is_none() {
            for k in 0..2 {
                let Some(heard) = self.heard_ns[k] else { continue };
                let silent = now_ns.saturating_sub(heard);
                if silent > s.silence_timeout_ns {
                    let f = self.proto.lost(k, silent);
                    self.trip(f);
                    break;
                }
            }
        }
        if let Phase::Arming { since_ns } = self.phase
            && now_ns.saturating_sub(since_ns) > s.arm_timeout_ns
        {
            let wheel = self.ready.iter().position(|r| !r).unwrap_or(0);
            let f = self.proto.arm_timeout(wheel);
            self.trip(f);
        }
    }
}

/// The side of `wheel` in words.
pub(crate) fn side(wheel: usize) -> &'static str {
    if wheel == 0 { "left" } else { "right" }
}

/// `Err` unless the wheels' `ids` (the field `name`) differ.
pub(crate) fn check_distinct<T: PartialEq + Debug>(name: &str, ids: [T; 2], what: &str) -> Result<(), String> {
    if ids[0] == ids[1] {
        return Err(format!("{name} = {ids:?}: the two wheels need distinct {what}"));
    }
    Ok(())
}

/// `Err` unless each mounting direction is ±1.
pub(crate) fn check_directions(direction: &[f64; 2]) -> Result<(), String> {
    for (k, &d) in direction.iter().enumerate() {
        if d != 1.0 && d != -1.0 {
            return Err(format!("direction[{k}] = {d}: allowed 1 or -1"));
        }
    }
    Ok(())
}

/// `Err` unless `value` (the field `name`) is finite and positive.
pub(crate) fn check_positive(name: &str, value: f64) -> Result<(), String> {
    if !(value.is_finite() && value > 0.0) {
        return Err(format!("{name} = {value}: allowed > 0"));
    }
    Ok(())
}

/// `Err` unless every (name, duration) is non-zero.
pub(crate) fn check_nonzero(durations: &[(&str, TimeNs)]) -> Result<(), String> {
    match durations.iter().find(|(_, v)| *v == 0) {
        Some((name, _)) => Err(format!("{name} = 0: allowed > 0")),
        None => Ok(()),
    }
}

impl<P: Protocol> MotorDriver for CanDriver<P> {
    fn wheels_follow_imu(&self) -> bool {
        false
    }

    fn on_serial(&mut self, _now_ns: TimeNs, _message: &Message) {}

    fn arm(&mut self, now_ns: TimeNs, watchdog_ms: u16) {
        if self.fault.is_some() {
            return;
        }
        if !self.warned_arm {
            self.warned_arm = true;
            let w = self.proto.arm_warnings(watchdog_ms);
            self.warnings.extend(w);
        }
        self.phase = Phase::Arming { since_ns: now_ns };
        self.commanded_nm = [0.0; 2];
        self.ready = [false; 2];
        P::on_arm(self, now_ns);
    }

    fn disarm(&mut self, _now_ns: TimeNs) {
        self.phase = Phase::Disarmed;
        self.commanded_nm = [0.0; 2];
        for k in 0..2 {
            self.proto.disarm_frames(k, &mut self.outbox);
        }
    }

    fn command(&mut self, _now_ns: TimeNs, torque_nm: [f64; 2]) {
        let live = self.fault.is_none() && self.phase != Phase::Disarmed;
        let limit = self.settings.torque_limit_nm;
        for (k, &want) in torque_nm.iter().enumerate() {
            let t = if live && want.is_finite() {
                want.clamp(-limit, limit)
            } else {
                0.0
            };
            let (commanded, key, frame) = if live {
                self.proto.torque(k, t)
            } else {
                let (key, frame) = self.proto.idle(k);
                (0.0, key, frame)
            };
            self.previous_nm[k] = self.commanded_nm[k];
            self.commanded_nm[k] = commanded;
            self.outbox.queue(key, frame);
        }
    }

    fn flush_serial(&mut self, _send: &mut dyn FnMut(&Message)) {}

    fn on_can(&mut self, now_ns: TimeNs, frame: &CanFrame) {
        P::on_frame(self, now_ns, frame);
    }

    fn flush_can(&mut self, now_ns: TimeNs, send: &mut dyn FnMut(&CanFrame)) {
        self.check_timeouts(now_ns);
        P::poll(self, now_ns);
        // Disarmed, a zero torque per drive keeps it fed (its watchdog, its replies); once per
        // idle period (the shell may flush far more often: it would flood the bus).
        if self.phase == Phase::Disarmed && now_ns >= self.next_idle_ns {
            self.next_idle_ns = now_ns + self.settings.idle_period_ns;
            for k in 0..2 {
                if !self.outbox.any(|key| self.proto.feeds(k, key)) {
                    let (key, f) = self.proto.idle(k);
                    self.outbox.queue(key, f);
                }
            }
        }
        for (_, f) in self.outbox.frames.drain(..) {
            send(&f);
        }
    }

    /// The newest reading (call it after handing over all the frames heard at one instant).
    fn take_wheels(&mut self) -> Option<WheelReading> {
        let r = self.pending.take();
        if let Some(r) = r {
            self.last_taken_us = Some(r.t_us);
        }
        r
    }

    fn health(&self) -> MotorHealth {
        if let Some(f) = self.fault {
            return MotorHealth::Fault(f.code());
        }
        if self.heard_ns.iter().any(Option::is_none) {
            return MotorHealth::Unknown;
        }
        match self.phase {
            Phase::Armed => MotorHealth::Armed,
            _ => MotorHealth::Disarmed,
        }
    }

    /// What [`Protocol::applied_nm`] says while armed, zero otherwise.
    fn applied_nm(&self) -> [f64; 2] {
        if self.phase != Phase::Armed {
            return [0.0; 2];
        }
        P::applied_nm(self)
    }

    fn reply_checks(&mut self) -> Option<&mut ReplyChecks> {
        Some(&mut self.checks)
    }

    fn fault_detail(&self) -> Detail {
        self.fault.map_or(Detail::None, |f| Detail::Drive {
            protocol: P::PROTOCOL,
            code: f.code(),
            word: f.word(),
        })
    }
}

/// The harness of the protocols' tests: a host driver and its two emulated drives on one bus.
#[cfg(test)]
pub(crate) mod testing {
    use super::super::{CanFrame, EmulatedDrive, Frame, ShaftTruth};
    use crate::motors::MotorDriver;
    use twip_shared_types::TimeNs;

    /// One millisecond, ns.
    pub(crate) const MS: TimeNs = 1_000_000;

    /// The bytes of a hex string ("01000a"), for golden frames.
    pub(crate) fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap_or_else(|e| panic!("{s}: {e}")))
            .collect()
    }

    /// A frame's identifier, kind and data, to compare.
    pub(crate) fn bytes(f: &CanFrame) -> (u32, bool, Vec<u8>) {
        (f.raw_id(), f.is_remote_frame(), f.data().to_vec())
    }

    /// A host driver and two emulated drives on one bus, stepped every millisecond.
    pub(crate) struct Rig<M, E> {
        pub(crate) host: M,
        pub(crate) drives: [E; 2],
        pub(crate) shaft: [ShaftTruth; 2],
        pub(crate) now: TimeNs,
        /// Every frame the host sent.
        pub(crate) sent: Vec<CanFrame>,
        /// False: the host neither sends nor hears (a dead process).
        pub(crate) host_alive: bool,
    }

    impl<M: MotorDriver, E: EmulatedDrive> Rig<M, E> {
        pub(crate) fn new(host: M, drives: [E; 2]) -> Self {
            Self {
                host,
                drives,
                shaft: [ShaftTruth::default(); 2],
                now: 0,
                sent: Vec::new(),
                host_alive: true,
            }
        }

        /// One millisecond: the host's frames reach the drives, the drives' reach the host.
        pub(crate) fn step(&mut self, torque: Option<[f64; 2]>) {
            self.now += MS;
            if self.host_alive {
                if let Some(t) = torque {
                    self.host.command(self.now, t);
                }
                let mut out = Vec::new();
                self.host.flush_can(self.now, &mut |f| out.push(*f));
                for f in &out {
                    for d in &mut self.drives {
                        d.on_frame(self.now, f);
                    }
                }
                self.sent.extend(out);
            }
            let mut heard = Vec::new();
            for (d, s) in self.drives.iter_mut().zip(self.shaft) {
                d.poll(self.now, s, &mut |f| heard.push(f));
            }
            if self.host_alive {
                for f in &heard {
                    self.host.on_can(self.now, f);
                }
            }
        }

        /// `ms` steps commanding `torque` each.
        pub(crate) fn run(&mut self, ms: u32, torque: Option<[f64; 2]>) {
            for _ in 0..ms {
                self.step(torque);
            }
        }

        /// Steps commanding `torque` until `done` holds, `ms` steps at most: whether it did.
        pub(crate) fn run_until(&mut self, ms: u32, torque: Option<[f64; 2]>, done: impl Fn(&M) -> bool) -> bool {
            for _ in 0..ms {
                self.step(torque);
                if done(&self.host) {
                    return true;
                }
            }
            false
        }
    }
}
