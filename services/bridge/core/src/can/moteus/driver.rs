//! The moteus host driver: its configuration, its faults, and the state machine that the
//! [`CanDriver`] skeleton runs for two controllers ([`MoteusMotors`]).

use super::codec::*;
use crate::can::drive::{
    CanDriver, DriveSample, DriverFault, Outbox, Phase, Protocol, Settings, check_directions, check_distinct,
    check_nonzero, check_positive, side,
};
use crate::can::load::{bus_time_share, fd_frames_floor_ns};
use crate::can::{CanFrame, Frame};
use crate::cause::DriveProtocol;
use crate::plausibility::{self, Check, Field, Violation};
use std::f64::consts::TAU;
use twip_shared_types::TimeNs;

/// The highest input voltage a moteus reports that the rig believes, V (the n1 is rated to 54 V,
/// the r4 to 44 V; a reply beyond this is a bad frame, not a supply).
pub const MAX_PLAUSIBLE_VOLTAGE_V: f64 = 60.0;
/// The board temperatures the rig believes, °C.
pub const PLAUSIBLE_TEMPERATURE_C: (f64, f64) = (-40.0, 150.0);

/// The host driver's configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MoteusConfig {
    /// The controllers' ids (`id.id`), [left, right], 1..=127.
    pub ids: [u8; 2],
    /// The host's source id in the frames it sends (0..=127; the replies come to it).
    pub source_id: u8,
    /// +1 when the controller's positive direction drives the wheel forward, else −1.
    pub direction: [f64; 2],
    /// Output shaft turns per wheel turn (1 when the wheel sits on the output shaft).
    pub gear_ratio: f64,
    /// A controller silent for this long is lost, ns.
    pub reply_timeout_ns: TimeNs,
    /// Both controllers must report position mode within this long after the arm, ns.
    pub arm_timeout_ns: TimeNs,
    /// Commands are clamped to ±this, N·m at the output shaft.
    pub torque_limit_nm: f64,
    /// The watchdog written in every command (register 0x027): a controller not commanded for
    /// this long enters its position timeout mode, ns (1..=32767 ms).
    pub watchdog_ns: TimeNs,
    /// The command period, ns: one reply per command, so the replies are this far apart.
    pub reply_period_ns: TimeNs,
    /// A reported torque beyond this is implausible, N·m.
    pub max_reported_torque_nm: f64,
    /// The data-phase bit rate (the nominal one is the bus's), bit/s.
    pub data_bit_rate: u32,
}

impl MoteusConfig {
    /// Two controllers with ids 1 and 2, commanded every millisecond.
    pub fn defaults() -> Self {
        Self {
            ids: [1, 2],
            source_id: 0,
            direction: [1.0, -1.0],
            gear_ratio: 1.0,
            reply_timeout_ns: 20_000_000,
            arm_timeout_ns: 100_000_000,
            torque_limit_nm: 1.0,
            watchdog_ns: 50_000_000,
            reply_period_ns: 1_000_000,
            max_reported_torque_nm: 20.0,
            data_bit_rate: 5_000_000,
        }
    }

    /// The share of the bus two controllers take when commanded every `control_period_ns` on a
    /// bus of `nominal` bit/s (data phase at [`Self::data_bit_rate`]), 0..: per controller a
    /// command with its query and the reply, at their CAN-FD lengths with worst-case stuffing.
    pub fn bus_load(&self, control_period_ns: TimeNs, nominal: u32) -> f64 {
        let per_s = 2.0 * 1e9 / control_period_ns.max(1) as f64;
        let traffic = self.frames().map(|f| (per_s, f));
        bus_time_share(&traffic, nominal, self.data_bit_rate)
    }

    /// One controller's frames per period: the command (with its query) and the reply.
    pub fn frames(&self) -> [CanFrame; 2] {
        let (host, id) = (self.source_id, self.ids[0]);
        let command = torque_command(0.0, 0.05).frame(frame_id(host, id, true));
        let reply = status_reply(0, [0.0; 3], 0.0, 0.0, 0).frame(frame_id(id, host, false));
        [command, reply].map(|f| f.unwrap_or_else(|| unreachable!("7-bit ids, at most 64 bytes")))
    }

    /// One controller's frames per period on the wire, back to back, ns.
    pub fn frames_ns(&self, nominal: u32) -> TimeNs {
        fd_frames_floor_ns(nominal, self.data_bit_rate, &self.frames())
    }

    /// Checks the values; the error names the field, the value and the allowed range.
    pub fn validate(&self) -> Result<(), String> {
        check_distinct("ids", self.ids, "ids")?;
        for (k, &id) in self.ids.iter().enumerate() {
            if !(1..=127).contains(&id) {
                return Err(format!("ids[{k}] = {id}: allowed 1..=127"));
            }
            if id == self.source_id {
                return Err(format!("ids[{k}] = {id}: must differ from source_id"));
            }
        }
        if self.source_id > 127 {
            return Err(format!("source_id = {}: allowed 0..=127", self.source_id));
        }
        check_directions(&self.direction)?;
        check_positive("gear_ratio", self.gear_ratio)?;
        check_positive("torque_limit_nm", self.torque_limit_nm)?;
        check_positive("max_reported_torque_nm", self.max_reported_torque_nm)?;
        let ms = self.watchdog_ns / 1_000_000;
        if !(1..=32_767).contains(&ms) {
            return Err(format!("watchdog_ns = {}: allowed 1..=32767 ms", self.watchdog_ns));
        }
        if self.data_bit_rate == 0 {
            return Err("data_bit_rate = 0: allowed > 0".into());
        }
        check_nonzero(&[
            ("reply_timeout_ns", self.reply_timeout_ns),
            ("arm_timeout_ns", self.arm_timeout_ns),
            ("reply_period_ns", self.reply_period_ns),
        ])
    }
}

/// Why the moteus driver stopped; its [`code`](DriverFault::code) is what `MotorHealth::Fault`
/// carries.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MoteusFault {
    /// The controller reports mode 1 (fault) with this fault code.
    Fault {
        /// 0 left, 1 right.
        wheel: usize,
        /// Register 0x00f.
        code: u8,
    },
    /// No reply for longer than the timeout.
    Lost {
        /// 0 left, 1 right.
        wheel: usize,
        /// Silent this long, ns.
        silent_ns: TimeNs,
    },
    /// Not in position mode within the arm timeout.
    ArmTimeout {
        /// 0 left, 1 right.
        wheel: usize,
        /// The mode it last reported.
        mode: u8,
    },
    /// The controller reports the position timeout mode (11): its watchdog expired.
    Timeout {
        /// 0 left, 1 right.
        wheel: usize,
    },
    /// Armed, the controller reports a mode other than position (stopped from elsewhere, say).
    ModeLeft {
        /// 0 left, 1 right.
        wheel: usize,
        /// The mode.
        mode: u8,
    },
}

impl DriverFault for MoteusFault {
    fn wheel(&self) -> usize {
        match *self {
            Self::Fault { wheel, .. }
            | Self::Lost { wheel, .. }
            | Self::ArmTimeout { wheel, .. }
            | Self::Timeout { wheel }
            | Self::ModeLeft { wheel, .. } => wheel,
        }
    }

    /// 1 fault, 2 lost, 3 arm timeout, 4 watchdog timeout, 5 mode left.
    fn kind(&self) -> u16 {
        match self {
            Self::Fault { .. } => 1,
            Self::Lost { .. } => 2,
            Self::ArmTimeout { .. } => 3,
            Self::Timeout { .. } => 4,
            Self::ModeLeft { .. } => 5,
        }
    }

    /// The fault code, the mode for a mode left or an arm timeout, 11 for a watchdog timeout.
    fn word(&self) -> u32 {
        match *self {
            Self::Fault { code, .. } => u32::from(code),
            Self::ArmTimeout { mode, .. } | Self::ModeLeft { mode, .. } => u32::from(mode),
            Self::Timeout { .. } => u32::from(mode::TIMEOUT),
            Self::Lost { .. } => 0,
        }
    }
}

/// Frame kinds in the outbox (a newer frame of the same controller and kind replaces an older).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// The period's frame: a torque command, or a stop while disarmed (each with the query).
    Command,
    /// A stop queued by the arm, a disarm or a fault (it goes before the period's frame).
    Stop,
}

type Key = (usize, Kind);

/// What the driver knows of one controller beyond the skeleton's bookkeeping.
#[derive(Clone, Copy, Debug, Default)]
struct View {
    mode: Option<u8>,
    torque_nm: f64,
    voltage_v: Option<f64>,
}

/// moteus's half of [`MoteusMotors`].
#[derive(Clone, Debug)]
pub struct Moteus {
    config: MoteusConfig,
    views: [View; 2],
}

/// Two moteus controllers (one per wheel): the [`MotorDriver`](crate::motors::MotorDriver) of the
/// CAN profile.
///
/// Every period each controller gets one CAN-FD frame with the query: armed, a pure torque
/// command in position mode ([`torque_command`]: position NaN, kp = kd = ilimit scale = 0, the
/// feed-forward torque, the watchdog); otherwise a stop (mode 0). Arm: a stop (clears the faults),
/// then commands; armed once both report position mode (10) without a fault. Every fault — mode 1
/// with a fault code, the position timeout mode (11), any other mode while armed, a lost
/// controller, an arm timeout — stops both and latches until
/// [`clear_fault`](CanDriver::clear_fault).
pub type MoteusMotors = CanDriver<Moteus>;

impl Moteus {
    fn frame(&self, wheel: usize, w: &Writer) -> CanFrame {
        w.frame(frame_id(self.config.source_id, self.config.ids[wheel], true))
            .unwrap_or_else(|| unreachable!("a 29-bit id, at most 64 bytes"))
    }

    fn stop(&self, wheel: usize) -> CanFrame {
        self.frame(wheel, &stop_command())
    }
}

impl Protocol for Moteus {
    type Config = MoteusConfig;
    type Fault = MoteusFault;
    type Key = Key;
    const PROTOCOL: DriveProtocol = DriveProtocol::Moteus;

    fn new(config: MoteusConfig) -> Result<Self, String> {
        config.validate()?;
        Ok(Self {
            config,
            views: [View::default(); 2],
        })
    }

    fn config(&self) -> &MoteusConfig {
        &self.config
    }

    fn settings(&self) -> Settings {
        let c = &self.config;
        Settings {
            torque_limit_nm: c.torque_limit_nm,
            silence_timeout_ns: c.reply_timeout_ns,
            arm_timeout_ns: c.arm_timeout_ns,
            idle_period_ns: c.reply_timeout_ns / 4,
        }
    }

    fn arm_warnings(&self, watchdog_ms: u16) -> Vec<String> {
        let ms = self.config.watchdog_ns / 1_000_000;
        vec![format!(
            "moteus: every command sets its watchdog (register 0x027) to {ms} ms, whatever servo.default_timeout_s \
             says; the rig's {watchdog_ms} ms serial watchdog does not apply to it. Set servo.timeout_mode = 0 \
             (stopped) or 15 (brake) on both controllers: the default 12 holds zero velocity, which fights a \
             balancing robot's fall"
        )]
    }

    fn who(&self, wheel: usize) -> String {
        format!("{} moteus (id {})", side(wheel), self.config.ids[wheel])
    }

    fn describe(&self, fault: &MoteusFault) -> String {
        match *fault {
            MoteusFault::Fault { code, .. } => format!("fault {code} ({})", fault_name(code)),
            MoteusFault::Lost { silent_ns, .. } => format!(
                "no reply for {:.0} ms (timeout {:.0} ms)",
                silent_ns as f64 * 1e-6,
                self.config.reply_timeout_ns as f64 * 1e-6
            ),
            MoteusFault::ArmTimeout { mode, .. } => format!(
                "not in position mode within {:.0} ms (mode {mode}: {})",
                self.config.arm_timeout_ns as f64 * 1e-6,
                mode_name(mode)
            ),
            MoteusFault::Timeout { .. } => format!(
                "in position timeout mode (11): commands stopped for its {} ms watchdog",
                self.config.watchdog_ns / 1_000_000
            ),
            MoteusFault::ModeLeft { mode, .. } => {
                format!("left position mode while armed (mode {mode}: {})", mode_name(mode))
            }
        }
    }

    fn lost(&self, wheel: usize, silent_ns: TimeNs) -> MoteusFault {
        MoteusFault::Lost { wheel, silent_ns }
    }

    fn arm_timeout(&self, wheel: usize) -> MoteusFault {
        MoteusFault::ArmTimeout {
            wheel,
            mode: self.views[wheel].mode.unwrap_or(mode::STOPPED),
        }
    }

    fn torque(&self, wheel: usize, nm: f64) -> (f64, Key, CanFrame) {
        let d = self.config.direction[wheel];
        let w = torque_command(nm * d, self.config.watchdog_ns as f64 * 1e-9);
        (nm, (wheel, Kind::Command), self.frame(wheel, &w))
    }

    /// A stop with the query: position mode with zero torque would keep the controller engaged.
    fn idle(&self, wheel: usize) -> (Key, CanFrame) {
        ((wheel, Kind::Command), self.stop(wheel))
    }

    fn feeds(&self, wheel: usize, key: &Key) -> bool {
        key.0 == wheel
    }

    fn disarm_frames(&self, wheel: usize, out: &mut Outbox<Key>) {
        out.queue((wheel, Kind::Stop), self.stop(wheel));
    }

    fn on_arm(driver: &mut MoteusMotors, _now_ns: TimeNs) {
        for k in 0..2 {
            let stop = driver.proto.stop(k);
            driver.outbox.queue((k, Kind::Stop), stop);
        }
    }

    fn on_frame(driver: &mut MoteusMotors, now_ns: TimeNs, frame: &CanFrame) {
        let c = driver.proto.config;
        if frame.is_remote_frame() {
            return;
        }
        let Some((source, destination, _)) = split_id(frame.raw_id()) else {
            return;
        };
        if destination != c.source_id {
            return;
        }
        let Some(wheel) = c.ids.iter().position(|&id| id == source) else {
            return;
        };
        driver.on_reply(now_ns, wheel, frame.data());
    }

    /// The torques the controllers report.
    fn applied_nm(driver: &MoteusMotors) -> [f64; 2] {
        [driver.proto.views[0].torque_nm, driver.proto.views[1].torque_nm]
    }
}

/// A reply's values the driver uses, each checked.
#[derive(Clone, Copy, Debug)]
struct Checked {
    mode: u8,
    fault: u8,
    torque_nm: f64,
    voltage_v: f64,
    reading: plausibility::WheelReading,
}

impl MoteusMotors {
    /// The reply's registers, checked: the subframes read to the end, every queried register
    /// there, mode and fault small integers and the mode one of the protocol's, voltage and
    /// temperature within what a board reports, the torque finite and bounded, and the position
    /// and velocity through the wheels' checks (finite, a rate a wheel can have, a position that
    /// moved no more than that since the last reply, a velocity that agrees with the positions).
    fn check_reply(&self, now_ns: TimeNs, wheel: usize, data: &[u8]) -> Result<Checked, Violation> {
        let w = wheel as u8;
        let c = &self.proto.config;
        let bad = |check, value: f64| Violation::new(Field::MoteusReply(w), check, value, 0.0);
        let s = Status::decode(data).map_err(|m| {
            let at = match m {
                Malformed::Truncated(a) | Malformed::UnknownType(a) | Malformed::BadVaruint(a) => a,
            };
            bad(Check::UnknownCode, at as f64)
        })?;
        let need = |v: Option<f64>, r: u16| v.ok_or_else(|| bad(Check::NotFinite, f64::from(r)));
        let mode = s
            .mode_u8()
            .filter(|m| *m <= 15)
            .ok_or_else(|| bad(Check::UnknownCode, s.mode.unwrap_or(f64::NAN)))?;
        let fault = s
            .fault_u8()
            .ok_or_else(|| bad(Check::UnknownCode, s.fault.unwrap_or(f64::NAN)))?;
        let voltage_v = need(s.voltage, reg::VOLTAGE)?;
        if !(voltage_v.is_finite() && (0.0..=MAX_PLAUSIBLE_VOLTAGE_V).contains(&voltage_v)) {
            return Err(Violation::new(
                Field::MoteusVoltage(w),
                Check::Range,
                voltage_v,
                MAX_PLAUSIBLE_VOLTAGE_V,
            ));
        }
        let t = need(s.temperature, reg::TEMPERATURE)?;
        let (t_lo, t_hi) = PLAUSIBLE_TEMPERATURE_C;
        if !(t.is_finite() && (t_lo..=t_hi).contains(&t)) {
            return Err(Violation::new(Field::MoteusTemperature(w), Check::Range, t, t_hi));
        }
        let torque = need(s.torque, reg::TORQUE)?;
        if !(torque.is_finite() && torque.abs() <= c.max_reported_torque_nm) {
            return Err(Violation::new(
                Field::MoteusTorque(w),
                Check::Range,
                torque,
                c.max_reported_torque_nm,
            ));
        }
        let angle = need(s.position, reg::POSITION)?;
        let sample = DriveSample {
            angle,
            rate: need(s.velocity, reg::VELOCITY)?,
            period_ns: c.reply_period_ns,
            unit_per_rad: c.gear_ratio / TAU,
            // An f32 position: its spacing where it is, at least the int32 mapping's LSB.
            quantum: (angle.abs() * f64::from(f32::EPSILON)).max(1e-5),
            fields: (Field::MoteusPosition(w), Field::MoteusVelocity(w)),
        };
        let reading = self.check_sample(now_ns, wheel, &sample)?;
        Ok(Checked {
            mode,
            fault,
            torque_nm: torque,
            voltage_v,
            reading,
        })
    }

    fn on_reply(&mut self, now_ns: TimeNs, wheel: usize, data: &[u8]) {
        let checked = self.check_reply(now_ns, wheel, data);
        self.heard(wheel, now_ns);
        let r = match checked {
            Ok(r) => r,
            Err(v) => {
                self.reject(v);
                return;
            }
        };
        self.accept(wheel, &r.reading);
        let c = self.proto.config;
        let view = &mut self.proto.views[wheel];
        view.mode = Some(r.mode);
        view.torque_nm = r.torque_nm * c.direction[wheel];
        view.voltage_v = Some(r.voltage_v);
        self.judge_mode(wheel, r.mode, r.fault);
        let scale = TAU * c.direction[wheel] / c.gear_ratio;
        let (angle, rate) = (r.reading.angle * scale, r.reading.rate.unwrap_or(0.0) * scale);
        self.read_wheel(now_ns, wheel, angle, Some(rate));
    }

    /// A fault at any time; a watchdog timeout unless disarmed (a stop is on its way); ready in
    /// position mode while arming; any mode but position while armed.
    fn judge_mode(&mut self, wheel: usize, m: u8, fault: u8) {
        let phase = self.phase();
        if m == mode::FAULT {
            self.trip(MoteusFault::Fault { wheel, code: fault });
        } else if m == mode::TIMEOUT && phase != Phase::Disarmed {
            self.trip(MoteusFault::Timeout { wheel });
        } else if let Phase::Arming { .. } = phase {
            self.set_ready(wheel, m == mode::POSITION);
        } else if phase == Phase::Armed && m != mode::POSITION {
            self.trip(MoteusFault::ModeLeft { wheel, mode: m });
        }
    }

    /// The voltages the controllers last reported, V.
    pub fn voltages_v(&self) -> [Option<f64>; 2] {
        [self.proto.views[0].voltage_v, self.proto.views[1].voltage_v]
    }
}

#[cfg(test)]
mod tests {
    use super::super::emulator::{EmulatedMoteus, EmulatedMoteusConfig};
    use super::*;
    use crate::can::drive::testing::{MS, Rig};
    use crate::can::{DriveFault, EmulatedDrive, ShaftTruth};
    use crate::motors::{MotorDriver, MotorHealth};
    use crate::plausibility::WheelLimits;

    fn two() -> Rig<MoteusMotors, EmulatedMoteus> {
        let config = MoteusConfig::defaults();
        let drives = [0, 1].map(|k| EmulatedMoteus::new(EmulatedMoteusConfig::new(config.ids[k])));
        Rig::new(MoteusMotors::new(config).unwrap(), drives)
    }

    fn arm(rig: &mut Rig<MoteusMotors, EmulatedMoteus>) {
        rig.run(5, None);
        assert_eq!(rig.host.health(), MotorHealth::Disarmed);
        rig.host.arm(rig.now, 50);
        assert!(rig.run_until(20, Some([0.0; 2]), |h| h.health() == MotorHealth::Armed));
        assert!(rig.drives.iter().all(|d| d.mode() == mode::POSITION));
    }

    /// The last frame to controller `id` from `from` on decodes as a stop.
    fn stopped_since(rig: &Rig<MoteusMotors, EmulatedMoteus>, from: usize) {
        for id in [1u8, 2] {
            let last = rig.sent[from..]
                .iter()
                .rfind(|f| f.raw_id() == frame_id(0, id, true))
                .expect("a frame");
            assert_eq!(last.data()[..9], stop_command().bytes()[..], "controller {id}");
        }
        assert!(
            rig.drives
                .iter()
                .all(|d| d.shaft_torque_nm() == 0.0 && d.mode() == mode::STOPPED)
        );
    }

    #[test]
    fn arms_commands_pure_torque_and_reads_the_wheels() {
        let mut rig = two();
        assert_eq!(rig.host.health(), MotorHealth::Unknown);
        // Disarmed: stops with the query keep the replies coming; nothing applied.
        rig.run(5, None);
        assert!(rig.host.take_wheels().is_some());
        let first = rig.sent[0];
        assert_eq!((first.raw_id(), first.is_fd(), first.is_brs()), (0x8001, true, true));
        assert_eq!(first.data()[..9], stop_command().bytes()[..]);
        arm(&mut rig);
        assert!(rig.host.take_warnings()[0].contains("register 0x027"));
        rig.run(3, Some([0.5, 0.5]));
        // Left +0.5 N·m, right mounted reversed: −0.5 at its shaft; kp = kd = 0.
        assert_eq!(rig.drives[0].shaft_torque_nm(), 0.5);
        assert_eq!(rig.drives[1].shaft_torque_nm(), -0.5);
        assert_eq!(rig.drives[0].scales(), (0.0, 0.0));
        assert_eq!(rig.host.applied_nm(), [0.5, 0.5]);
        // The wheel at 3 rad turning at 10 rad/s: the host reads it at the wheel, forward.
        rig.host.take_wheels();
        for k in 0..20 {
            let a = 3.0 + 0.01 * f64::from(k);
            rig.shaft = [
                ShaftTruth {
                    angle_rad: a,
                    rate_rad_s: 10.0,
                },
                ShaftTruth {
                    angle_rad: -a,
                    rate_rad_s: -10.0,
                },
            ];
            rig.step(Some([0.0; 2]));
        }
        let w = rig.host.take_wheels().unwrap();
        for k in 0..2 {
            assert!((w.angle_rad[k] - 3.18).abs() < 1e-5, "{w:?}");
            assert!((w.rate_rad_s[k].unwrap() - 10.0).abs() < 1e-5, "{w:?}");
        }
        assert_eq!(rig.host.voltages_v(), [Some(24.0), Some(24.0)]);
        // Disarm: a stop to each.
        let before = rig.sent.len();
        rig.host.disarm(rig.now);
        rig.step(None);
        stopped_since(&rig, before);
        assert_eq!(rig.host.health(), MotorHealth::Disarmed);
    }

    #[test]
    fn a_motor_fault_is_named_and_stops_both() {
        let mut rig = two();
        arm(&mut rig);
        rig.run(5, Some([0.5, 0.5]));
        let before = rig.sent.len();
        rig.drives[1].inject(DriveFault::MotorError);
        rig.run(3, Some([0.5, 0.5]));
        assert_eq!(rig.host.health(), MotorHealth::Fault(0x11));
        assert_eq!(
            rig.host.describe_fault().unwrap(),
            "right moteus (id 2): fault 33 (motor driver fault)"
        );
        let d = rig.host.fault_detail().to_string();
        assert!(d.contains("the right moteus: fault 33 (motor driver fault)"), "{d}");
        stopped_since(&rig, before);
    }

    #[test]
    fn over_temperature_is_a_fault_that_a_stop_does_not_clear() {
        let mut rig = two();
        arm(&mut rig);
        rig.drives[0].set_temperature_c(95.0);
        rig.run(3, Some([0.5, 0.5]));
        assert_eq!(rig.host.health(), MotorHealth::Fault(0x10));
        assert!(
            rig.host
                .describe_fault()
                .unwrap()
                .ends_with("fault 38 (over temperature)")
        );
        rig.run(3, None);
        assert_eq!(rig.drives[0].mode(), mode::FAULT);
        // Cooled and cleared, the next arm works.
        rig.drives[0].set_temperature_c(40.0);
        rig.host.clear_fault();
        arm(&mut rig);
    }

    #[test]
    fn a_lost_controller_is_a_named_fault() {
        let mut rig = two();
        arm(&mut rig);
        let before = rig.sent.len();
        rig.drives[0].inject(DriveFault::Lost);
        rig.run(20, Some([0.5, 0.5]));
        assert_eq!(rig.host.health(), MotorHealth::Armed);
        rig.run(2, Some([0.5, 0.5]));
        assert_eq!(rig.host.health(), MotorHealth::Fault(0x20));
        assert!(
            rig.host
                .describe_fault()
                .unwrap()
                .starts_with("left moteus (id 1): no reply for 21 ms")
        );
        // The healthy one is stopped; the lost one times out on its own watchdog (50 ms).
        rig.run(60, None);
        assert_eq!(rig.drives[1].mode(), mode::STOPPED);
        assert_eq!(rig.drives[0].mode(), mode::TIMEOUT);
        assert_eq!(rig.drives[0].shaft_torque_nm(), 0.0);
        assert!(
            rig.sent[before..]
                .iter()
                .any(|f| f.data()[..9] == stop_command().bytes()[..])
        );
    }

    #[test]
    fn the_watchdog_latches_timeout_mode_and_the_host_names_it() {
        let mut rig = two();
        arm(&mut rig);
        rig.run(2, Some([0.5, 0.5]));
        // The host falls silent for longer than the 50 ms watchdog: the controllers latch the
        // position timeout mode with zero torque (servo.timeout_mode = 0).
        rig.host_alive = false;
        rig.run(49, None);
        assert_eq!(rig.drives[0].shaft_torque_nm(), 0.5);
        rig.run(2, None);
        assert!(
            rig.drives
                .iter()
                .all(|d| d.mode() == mode::TIMEOUT && d.shaft_torque_nm() == 0.0)
        );
        // Back, the host first finds its own silence (both lost), then clears and arms: the arm's
        // stop takes the controllers out of the latched timeout mode.
        rig.host_alive = true;
        rig.step(None);
        assert_eq!(rig.host.health(), MotorHealth::Fault(0x20));
        rig.host.clear_fault();
        rig.run(3, None);
        rig.host.arm(rig.now, 50);
        assert!(rig.run_until(20, Some([0.0; 2]), |h| h.health() == MotorHealth::Armed));
        // A controller that stops answering commands mid-run (its watchdog fires while the host
        // still commands): the host names the timeout.
        let mut rig = two();
        arm(&mut rig);
        rig.drives[1].force_timeout();
        rig.run(2, Some([0.5, 0.5]));
        assert_eq!(rig.host.health(), MotorHealth::Fault(0x41));
        assert!(
            rig.host
                .describe_fault()
                .unwrap()
                .contains("position timeout mode (11)")
        );
    }

    #[test]
    fn a_controller_that_never_reaches_position_mode_is_an_arm_timeout() {
        let mut rig = two();
        rig.run(5, None);
        rig.drives[0].refuse_position(true);
        rig.host.arm(rig.now, 50);
        rig.run(110, Some([0.0; 2]));
        assert_eq!(rig.host.health(), MotorHealth::Fault(0x30));
        assert!(
            rig.host
                .describe_fault()
                .unwrap()
                .contains("not in position mode within 100 ms (mode 0: stopped)")
        );
    }

    fn bounded() -> MoteusMotors {
        let mut m = MoteusMotors::new(MoteusConfig::defaults()).unwrap();
        m.set_wheel_limits(WheelLimits {
            rate_rad_s: 40.0,
            accel_rad_s2: 400.0,
        });
        m
    }

    fn reply(id: u8, mode: u8, pvt: [f64; 3], v: f64, t: f64, fault: u8) -> CanFrame {
        status_reply(mode, pvt, v, t, fault)
            .frame(frame_id(id, 0, false))
            .unwrap()
    }

    #[test]
    fn every_value_of_a_reply_is_checked() {
        let mut m = bounded();
        m.on_can(0, &reply(1, 0, [0.0; 3], 24.0, 30.0, 0));
        m.on_can(0, &reply(2, 0, [0.0; 3], 24.0, 30.0, 0));
        assert!(m.take_wheels().is_some() && m.take_rejection().is_none());
        let cases: [(CanFrame, Field, Check); 6] = [
            (
                reply(1, 0, [0.5, 0.0, 0.0], 24.0, 30.0, 0),
                Field::MoteusPosition(0),
                Check::Jump,
            ),
            (
                reply(1, 0, [0.0, 10.0, 0.0], 24.0, 30.0, 0),
                Field::MoteusVelocity(0),
                Check::Range,
            ),
            (
                reply(1, 0, [0.0, 0.0, f64::NAN], 24.0, 30.0, 0),
                Field::MoteusTorque(0),
                Check::Range,
            ),
            (
                reply(1, 0, [0.0; 3], 63.5, 30.0, 0),
                Field::MoteusVoltage(0),
                Check::Range,
            ),
            (
                reply(1, 0, [0.0; 3], 24.0, -128.0, 0),
                Field::MoteusTemperature(0),
                Check::Range,
            ),
            (
                reply(1, 16, [0.0; 3], 24.0, 30.0, 0),
                Field::MoteusReply(0),
                Check::UnknownCode,
            ),
        ];
        for (f, field, check) in cases {
            m.on_can(MS, &f);
            let v = m.take_rejection().unwrap_or_else(|| panic!("accepted {field:?}"));
            assert_eq!((v.field, v.check), (field, check), "{v:?}");
            assert_eq!(m.take_wheels(), None);
        }
        // A reply without the position, and one cut short.
        let mut w = Writer::new();
        w.reply(Resolution::Int8, reg::MODE, &[0.0]).unwrap();
        m.on_can(MS, &w.frame(0x100).unwrap());
        assert_eq!(m.take_rejection().map(|v| v.field), Some(Field::MoteusReply(0)));
        m.on_can(MS, &CanFrame::fd_auto(0x100, &[0x2f, 0x01, 0, 0], true).unwrap());
        assert_eq!(
            m.take_rejection().map(|v| (v.field, v.check)),
            Some((Field::MoteusReply(0), Check::UnknownCode))
        );
        // A good one passes; a reply to another host or from an unknown id is not ours.
        m.on_can(MS, &reply(1, 0, [0.001, 0.0, 0.0], 24.0, 30.0, 0));
        assert!(m.take_rejection().is_none());
        m.on_can(
            2 * MS,
            &status_reply(1, [0.0; 3], 24.0, 30.0, 33)
                .frame(frame_id(1, 5, false))
                .unwrap(),
        );
        m.on_can(
            2 * MS,
            &status_reply(1, [0.0; 3], 24.0, 30.0, 33)
                .frame(frame_id(9, 0, false))
                .unwrap(),
        );
        assert_eq!(m.health(), MotorHealth::Disarmed);
    }

    #[test]
    fn bus_load_of_two_controllers_by_hand() {
        // Command: extended id, 28 bytes sent as 32: 56 arbitration bits; data phase 5 + 256 =
        // 261, + 66 stuff, + 4 + 21 + 7 + 1 = 360 bits → 56 µs + 72 µs at 1 M / 5 M. Reply:
        // standard id, 22 bytes as 24: 33 bits; 5 + 192 = 197, + 50, + 33 = 280 → 33 + 56 µs.
        // Two controllers at 1 kHz: 2 × 217 µs per ms = 43.4 %; at 500 k / 2 M: 2 × (112 + 180
        // + 66 + 140) = 996 µs per ms: refused.
        let c = MoteusConfig::defaults();
        assert_eq!(c.frames_ns(1_000_000), 56_000 + 72_000 + 33_000 + 56_000);
        assert!((c.bus_load(MS, 1_000_000) - 0.434).abs() < 1e-12);
        let slow = MoteusConfig {
            data_bit_rate: 2_000_000,
            ..c
        };
        assert!((slow.bus_load(MS, 500_000) - 0.996).abs() < 1e-12);
        assert!(slow.bus_load(MS, 500_000) > crate::can::load::MAX_SAFE_LOAD);
    }

    #[test]
    fn bad_configurations_are_named() {
        type Change = fn(&mut MoteusConfig);
        let cases: [(Change, &str); 4] = [
            (|c| c.ids = [1, 1], "ids = [1, 1]"),
            (|c| c.ids = [0, 2], "ids[0] = 0: allowed 1..=127"),
            (
                |c| c.watchdog_ns = 40_000_000_000,
                "watchdog_ns = 40000000000: allowed 1..=32767 ms",
            ),
            (|c| c.torque_limit_nm = 0.0, "torque_limit_nm = 0"),
        ];
        for (change, want) in cases {
            let mut c = MoteusConfig::defaults();
            change(&mut c);
            let e = MoteusMotors::new(c).unwrap_err();
            assert!(e.starts_with(want), "{e}");
        }
    }
}
