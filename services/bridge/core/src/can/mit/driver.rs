//! The MIT-mode host driver: its configuration, its faults, and the state machine that the
//! [`CanDriver`] skeleton runs for two motors ([`MitMotors`]).

use super::codec::*;
use crate::can::drive::{
    CanDriver, DriveSample, DriverFault, Outbox, Phase, Protocol, Settings, check_directions, check_distinct,
    check_nonzero, check_positive, side,
};
use crate::can::{CanFrame, Frame};
use crate::cause::DriveProtocol;
use crate::plausibility::{self, Field, Violation};
use twip_shared_types::TimeNs;

/// The host driver's configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MitConfig {
    /// Motor CAN ids, [left, right].
    pub motor_ids: [u8; 2],
    /// The id the motors reply to (the firmware's CAN_MASTER, 0 by default).
    pub master_id: u16,
    /// +1 when the motor's positive direction drives the wheel forward, else −1.
    pub direction: [f64; 2],
    /// Each motor's value ranges.
    pub ranges: [MitRanges; 2],
    /// Motor output turns per wheel turn (1 when the wheel sits on the output shaft).
    pub gear_ratio: f64,
    /// A motor silent for this long is lost, ns.
    pub reply_timeout_ns: TimeNs,
    /// Both motors must reply within this long after the enter frames, ns.
    pub arm_timeout_ns: TimeNs,
    /// Commands are clamped to ±this (and to the model's torque range), N·m.
    pub torque_limit_nm: f64,
    /// A motor armed and commanded at least 20 % of the limit that reports under a quarter of the
    /// command for this long is not applying torque: a fault, ns.
    pub no_torque_timeout_ns: TimeNs,
    /// The command period, ns: a motor replies once per command, so its replies are this far
    /// apart (the plausibility checks' elapsed time when an adapter's batches bunch them).
    pub reply_period_ns: TimeNs,
}

impl MitConfig {
    /// Two motors of one model with ids 1 and 2.
    pub fn defaults(ranges: MitRanges) -> Self {
        Self {
            motor_ids: [1, 2],
            master_id: 0,
            direction: [1.0, -1.0],
            ranges: [ranges; 2],
            gear_ratio: 1.0,
            reply_timeout_ns: 20_000_000,
            arm_timeout_ns: 100_000_000,
            torque_limit_nm: 1.0,
            no_torque_timeout_ns: 100_000_000,
            reply_period_ns: 1_000_000,
        }
    }

    /// The bus load of two motors commanded every `control_period_ns`, bit/s (worst-case
    /// stuffing): a command and a reply of `reply_bytes` (7 bgkatz, 8 CubeMars) per motor.
    pub fn bus_load_bits_per_s(&self, control_period_ns: TimeNs, reply_bytes: usize) -> f64 {
        use crate::can::frame_bits;
        let command = CanFrame::standard(1, &[0; 8]).map_or(0, |f| frame_bits(&f));
        let reply = CanFrame::standard(0, &[0; 8][..reply_bytes.min(8)]).map_or(0, |f| frame_bits(&f));
        2.0 * f64::from(command + reply) * 1e9 / control_period_ns.max(1) as f64
    }

    /// Checks the values; the error names the field, the value and the allowed range.
    pub fn validate(&self) -> Result<(), String> {
        check_distinct("motor_ids", self.motor_ids, "ids")?;
        if self.master_id > 0x7FF {
            return Err(format!("master_id = {}: allowed 0..=2047", self.master_id));
        }
        for (k, &id) in self.motor_ids.iter().enumerate() {
            if u16::from(id) == self.master_id {
                return Err(format!("motor_ids[{k}] = {id}: must differ from master_id"));
            }
        }
        check_directions(&self.direction)?;
        for (k, r) in self.ranges.iter().enumerate() {
            r.validate().map_err(|e| format!("ranges[{k}]: {e}"))?;
        }
        check_positive("gear_ratio", self.gear_ratio)?;
        check_positive("torque_limit_nm", self.torque_limit_nm)?;
        check_nonzero(&[
            ("reply_timeout_ns", self.reply_timeout_ns),
            ("arm_timeout_ns", self.arm_timeout_ns),
            ("no_torque_timeout_ns", self.no_torque_timeout_ns),
        ])
    }
}

/// Why the MIT driver stopped; its [`code`](DriverFault::code) is what `MotorHealth::Fault`
/// carries.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MitFault {
    /// A reply carried an error code (CubeMars).
    MotorError {
        /// 0 left, 1 right.
        wheel: usize,
        /// The code.
        code: u8,
    },
    /// No reply for longer than the timeout.
    Lost {
        /// 0 left, 1 right.
        wheel: usize,
        /// Silent this long, ns.
        silent_ns: TimeNs,
    },
    /// No reply after the enter frames within the arm timeout.
    ArmTimeout {
        /// 0 left, 1 right.
        wheel: usize,
    },
    /// Armed and commanded, but the reported torque stays far below the command (out of motor
    /// mode, or a firmware fault the reply does not report).
    NoTorque {
        /// 0 left, 1 right.
        wheel: usize,
        /// The command, N·m.
        commanded_nm: f64,
        /// The reported torque, N·m.
        reported_nm: f64,
    },
}

impl DriverFault for MitFault {
    fn wheel(&self) -> usize {
        match *self {
            Self::MotorError { wheel, .. }
            | Self::Lost { wheel, .. }
            | Self::ArmTimeout { wheel }
            | Self::NoTorque { wheel, .. } => wheel,
        }
    }

    /// 1 motor error, 2 lost, 3 arm timeout, 4 no torque.
    fn kind(&self) -> u16 {
        match self {
            Self::MotorError { .. } => 1,
            Self::Lost { .. } => 2,
            Self::ArmTimeout { .. } => 3,
            Self::NoTorque { .. } => 4,
        }
    }

    /// The motor's error code; 0 for the faults the driver found itself.
    fn word(&self) -> u32 {
        match *self {
            Self::MotorError { code, .. } => u32::from(code),
            _ => 0,
        }
    }
}

/// What the driver knows of one motor beyond the skeleton's bookkeeping.
#[derive(Clone, Copy, Debug, Default)]
struct MotorView {
    /// The last accepted raw position, to unwrap the next from.
    last_p_raw: Option<u16>,
    /// The unwrapped position, rad at the motor.
    position_rad: f64,
    /// The reported torque, N·m, wheel direction.
    torque_nm: f64,
    weak_since_ns: Option<TimeNs>,
}

/// Frame kinds in the outbox (a newer frame of the same motor and kind replaces an older one).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// A command (torque).
    Command,
    /// A special frame (enter, exit).
    Special,
}

/// The queue key of an MIT frame: its motor (wheel) and kind.
type Key = (usize, Kind);

/// MIT mode's half of [`MitMotors`]: the configuration and what the driver tracks per motor.
#[derive(Clone, Debug)]
pub struct Mit {
    config: MitConfig,
    motors: [MotorView; 2],
}

/// Two MIT-mode motors (one per wheel): the [`MotorDriver`](crate::motors::MotorDriver) of the
/// CAN profile.
///
/// Arm: enter motor mode on both; armed once both replied after it. Each command is a torque-only
/// frame (kp = kd = 0, the torque clamped to the limit and the model's range) per motor, which
/// also feeds the firmware's 25 ms timeout. While disarmed, a zero-torque frame per motor each
/// flush keeps the replies (the wheel angles) coming; the firmware ignores commands outside motor
/// mode. Disarm: zero torque, exit motor mode. Every fault (an error code, a lost motor, an arm
/// timeout, a motor not applying torque) sends zero torque and exit to both and latches until
/// [`clear_fault`](CanDriver::clear_fault).
pub type MitMotors = CanDriver<Mit>;

impl Mit {
    fn frame(&self, wheel: usize, data: &[u8; 8]) -> CanFrame {
        CanFrame::standard(u16::from(self.config.motor_ids[wheel]), data).unwrap_or_else(|| unreachable!("8-bit id"))
    }

    fn torque_frame(&self, wheel: usize, nm: f64) -> CanFrame {
        self.frame(wheel, &MitCommand::torque(nm as f32).pack(&self.config.ranges[wheel]))
    }
}

impl Protocol for Mit {
    type Config = MitConfig;
    type Fault = MitFault;
    type Key = Key;
    const PROTOCOL: DriveProtocol = DriveProtocol::Mit;

    fn new(config: MitConfig) -> Result<Self, String> {
        config.validate()?;
        Ok(Self {
            config,
            motors: [MotorView::default(); 2],
        })
    }

    fn config(&self) -> &MitConfig {
        &self.config
    }

    fn settings(&self) -> Settings {
        let c = &self.config;
        Settings {
            torque_limit_nm: c.torque_limit_nm,
            silence_timeout_ns: c.reply_timeout_ns,
            arm_timeout_ns: c.arm_timeout_ns,
            // A quarter of the reply timeout: the replies keep coming, the bus stays quiet.
            idle_period_ns: c.reply_timeout_ns / 4,
        }
    }

    fn arm_warnings(&self, watchdog_ms: u16) -> Vec<String> {
        vec![format!(
            "MIT motors: the command timeout is the firmware's own (CAN_TIMEOUT: 25 ms in the reference \
             firmware, set from the motor's serial setup menu), not settable over CAN; the requested watchdog \
             of {watchdog_ms} ms does not change it"
        )]
    }

    fn who(&self, wheel: usize) -> String {
        format!("{} MIT motor (id {})", side(wheel), self.config.motor_ids[wheel])
    }

    /// "error code 2 (over current)".
    fn describe(&self, fault: &MitFault) -> String {
        match *fault {
            MitFault::MotorError { code, .. } => format!("error code {code} ({})", cubemars_error_name(code)),
            MitFault::Lost { silent_ns, .. } => format!(
                "no reply for {:.0} ms (timeout {:.0} ms)",
                silent_ns as f64 * 1e-6,
                self.config.reply_timeout_ns as f64 * 1e-6
            ),
            MitFault::ArmTimeout { .. } => format!(
                "no reply to enter-motor-mode within {:.0} ms",
                self.config.arm_timeout_ns as f64 * 1e-6
            ),
            MitFault::NoTorque {
                commanded_nm,
                reported_nm,
                ..
            } => format!(
                "reports {reported_nm:.3} N·m for a command of {commanded_nm:.3} N·m: out of motor mode or an \
                 unreported fault"
            ),
        }
    }

    fn lost(&self, wheel: usize, silent_ns: TimeNs) -> MitFault {
        MitFault::Lost { wheel, silent_ns }
    }

    fn arm_timeout(&self, wheel: usize) -> MitFault {
        MitFault::ArmTimeout { wheel }
    }

    /// Torque only (kp = kd = 0), within the model's range too.
    fn torque(&self, wheel: usize, nm: f64) -> (f64, Key, CanFrame) {
        let r = self.config.ranges[wheel];
        let d = self.config.direction[wheel];
        let motor_nm = (nm * d).clamp(f64::from(r.t_min), f64::from(r.t_max));
        (motor_nm * d, (wheel, Kind::Command), self.torque_frame(wheel, motor_nm))
    }

    /// Any frame to the motor brings a reply.
    fn feeds(&self, wheel: usize, key: &Key) -> bool {
        key.0 == wheel
    }

    /// Zero torque, exit motor mode.
    fn disarm_frames(&self, wheel: usize, out: &mut Outbox<Key>) {
        out.queue((wheel, Kind::Command), self.torque_frame(wheel, 0.0));
        out.queue((wheel, Kind::Special), self.frame(wheel, &EXIT_MOTOR_MODE));
    }

    fn on_arm(driver: &mut MitMotors, _now_ns: TimeNs) {
        for k in 0..2 {
            driver.proto.motors[k].weak_since_ns = None;
            let enter = driver.proto.frame(k, &ENTER_MOTOR_MODE);
            driver.outbox.queue((k, Kind::Special), enter);
        }
    }

    fn on_frame(driver: &mut MitMotors, now_ns: TimeNs, frame: &CanFrame) {
        let c = driver.proto.config;
        if frame.is_extended() || frame.is_remote_frame() || frame.raw_id() != u32::from(c.master_id) {
            return;
        }
        let data = frame.data();
        let Some(wheel) = data.first().and_then(|id| c.motor_ids.iter().position(|m| m == id)) else {
            return;
        };
        if let Some(reply) = MitReply::decode(data, &c.ranges[wheel]) {
            driver.on_reply(now_ns, wheel, &reply);
        }
    }

    /// The torques the motors report (their replies).
    fn applied_nm(driver: &MitMotors) -> [f64; 2] {
        [driver.proto.motors[0].torque_nm, driver.proto.motors[1].torque_nm]
    }
}

impl MitMotors {
    /// The reply's position unwrapped from the last accepted one, checked: the 16 bits are the
    /// low bits of (p − p_min)·65535/span, so a step of up to half the range either way is
    /// read as motion (a wrap); the check then bounds it by what the wheel's rate allows since
    /// the last reply, and the reported velocity by the rate and by the positions' own rate
    /// (when the replies' arrival spacing is near the command period). A firmware that
    /// saturates the position at the range's edge instead of wrapping fails that check once the
    /// wheel passes the edge: its position no longer measures the wheel.
    fn check_reply(
        &self,
        now_ns: TimeNs,
        wheel: usize,
        reply: &MitReply,
    ) -> Result<plausibility::WheelReading, Violation> {
        let c = &self.proto.config;
        let r = c.ranges[wheel];
        let m = &self.proto.motors[wheel];
        let step_rad = f64::from(r.p_max - r.p_min) / 65535.0;
        let angle = match m.last_p_raw {
            Some(last) => m.position_rad + f64::from(reply.p_raw.wrapping_sub(last) as i16) * step_rad,
            None => f64::from(reply.position),
        };
        let w = wheel as u8;
        let sample = DriveSample {
            angle,
            rate: f64::from(reply.velocity),
            period_ns: c.reply_period_ns,
            unit_per_rad: c.gear_ratio,
            quantum: step_rad,
            fields: (Field::MitPosition(w), Field::MitVelocity(w)),
        };
        self.check_sample(now_ns, wheel, &sample)
    }

    fn on_reply(&mut self, now_ns: TimeNs, wheel: usize, reply: &MitReply) {
        let checked = self.check_reply(now_ns, wheel, reply);
        self.heard(wheel, now_ns);
        let code = reply.error();
        let reading = match checked {
            Ok(r) => r,
            Err(v) => {
                // A bad sample: the motor keeps its last good reading (an error code still trips).
                self.reject(v);
                if code != 0 {
                    self.trip(MitFault::MotorError { wheel, code });
                }
                return;
            }
        };
        self.accept(wheel, &reading);
        let c = self.proto.config;
        let m = &mut self.proto.motors[wheel];
        m.position_rad = reading.angle;
        m.last_p_raw = Some(reply.p_raw);
        m.torque_nm = f64::from(reply.torque) * c.direction[wheel];
        self.set_ready(wheel, true);
        if code != 0 {
            self.trip(MitFault::MotorError { wheel, code });
        }
        if self.phase() == Phase::Armed {
            self.check_torque(now_ns, wheel);
        }
        let scale = c.direction[wheel] / c.gear_ratio;
        let rate = f64::from(reply.velocity) * scale;
        self.read_wheel(now_ns, wheel, reading.angle * scale, Some(rate));
    }

    /// Armed and commanded at least 20 % of the limit, a motor reporting under a quarter of the
    /// command for longer than the timeout is not applying torque.
    fn check_torque(&mut self, now_ns: TimeNs, wheel: usize) {
        let c = self.proto.config;
        let commanded = self.commanded_nm()[wheel];
        let m = &mut self.proto.motors[wheel];
        let weak =
            commanded.abs() >= 0.2 * c.torque_limit_nm && m.torque_nm * commanded.signum() < 0.25 * commanded.abs();
        if !weak {
            m.weak_since_ns = None;
        } else if let Some(since) = m.weak_since_ns {
            if now_ns.saturating_sub(since) > c.no_torque_timeout_ns {
                let reported_nm = m.torque_nm;
                self.trip(MitFault::NoTorque {
                    wheel,
                    commanded_nm: commanded,
                    reported_nm,
                });
            }
        } else {
            m.weak_since_ns = Some(now_ns);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::emulator::{EmulatedMit, EmulatedMitConfig};
    use super::*;
    use crate::can::drive::testing::{MS, Rig};
    use crate::can::{DriveFault, EmulatedDrive, ShaftTruth};
    use crate::motors::{MotorDriver, MotorHealth};
    use crate::plausibility::WheelLimits;

    const AK: MitRanges = MitRanges::AK80_9;

    /// Two emulated motors of `firmware` and the host driver on one bus.
    fn two_motors(firmware: MitFirmware) -> Rig<MitMotors, EmulatedMit> {
        let config = MitConfig::defaults(AK);
        let motors = [0, 1].map(|k| EmulatedMit::new(EmulatedMitConfig::new(firmware, config.motor_ids[k], AK)));
        Rig::new(MitMotors::new(config).unwrap(), motors)
    }

    /// Arms after 5 ms disarmed: armed 3 ms later, both motors in motor mode.
    fn arm(rig: &mut Rig<MitMotors, EmulatedMit>) {
        rig.run(5, None);
        assert_eq!(rig.host.health(), MotorHealth::Disarmed);
        rig.host.arm(rig.now, 50);
        rig.run(3, Some([0.0; 2]));
        assert_eq!(rig.host.health(), MotorHealth::Armed);
        assert!(rig.drives.iter().all(EmulatedMit::in_motor_mode));
    }

    #[test]
    fn arms_commands_torque_only_and_unwraps_the_position() {
        let mut rig = two_motors(MitFirmware::CubeMars);
        assert_eq!(rig.host.health(), MotorHealth::Unknown);
        // Disarmed: zero-torque frames keep the replies (and wheel readings) coming, unapplied.
        rig.run(5, None);
        assert!(rig.host.take_wheels().is_some());
        assert!(rig.drives.iter().all(|m| m.shaft_torque_nm() == 0.0));
        arm(&mut rig);
        assert!(rig.host.take_warnings()[0].contains("CAN_TIMEOUT"));
        rig.run(3, Some([1.0, 1.0]));
        let step = 36.0 / 4095.0;
        // Left +1 N·m, right mounted reversed: −1 N·m at its shaft; quantized down by < 1 step.
        assert!((rig.drives[0].shaft_torque_nm() - 1.0).abs() < step);
        assert!((rig.drives[1].shaft_torque_nm() + 1.0).abs() < step);
        let c = rig.drives[0].command();
        assert_eq!((c.kp, c.kd), (0.0, 0.0));
        // The wheel turns past the ±12.5 rad range: the host's angle stays continuous.
        rig.host.take_wheels();
        for k in 0..400 {
            let a = 0.05 * f64::from(k);
            rig.shaft = [
                ShaftTruth {
                    angle_rad: a,
                    rate_rad_s: 50.0,
                },
                ShaftTruth {
                    angle_rad: -a,
                    rate_rad_s: -50.0,
                },
            ];
            rig.step(Some([0.0; 2]));
        }
        let w = rig.host.take_wheels().unwrap();
        let expect = 0.05 * 398.0; // the replies report the previous step's shaft
        for k in 0..2 {
            assert!((w.angle_rad[k] - expect).abs() < 25.0 / 65535.0 * 2.0, "{w:?}");
        }
        // Disarm: zero torque then exit motor mode.
        rig.host.disarm(rig.now);
        let before = rig.sent.len();
        rig.step(None);
        let to_left: Vec<[u8; 8]> = rig.sent[before..]
            .iter()
            .filter(|f| f.raw_id() == 1)
            .map(|f| f.data().try_into().unwrap())
            .collect();
        assert_eq!(to_left, vec![MitCommand::torque(0.0).pack(&AK), EXIT_MOTOR_MODE]);
        assert!(
            rig.drives
                .iter()
                .all(|m| !m.in_motor_mode() && m.shaft_torque_nm() == 0.0)
        );
    }

    #[test]
    fn the_firmware_timeout_zeroes_torque_after_25_ms() {
        let mut rig = two_motors(MitFirmware::Bgkatz);
        arm(&mut rig);
        rig.run(2, Some([0.5, 0.5]));
        rig.host_alive = false;
        rig.run(24, None);
        assert!(rig.drives[0].shaft_torque_nm() > 0.49);
        rig.run(2, None);
        assert_eq!(
            rig.drives[0].shaft_torque_nm(),
            0.0,
            "exact zero, not the packed −0.0044"
        );
        assert!(rig.drives[0].in_motor_mode());
    }

    fn assert_stopped(rig: &Rig<MitMotors, EmulatedMit>, from: usize) {
        for id in [1u32, 2] {
            let to: Vec<&[u8]> = rig.sent[from..]
                .iter()
                .filter(|f| f.raw_id() == id)
                .map(|f| f.data())
                .collect();
            let at = to.iter().position(|d| *d == EXIT_MOTOR_MODE).expect("an exit frame");
            assert_eq!(to[at - 1], MitCommand::torque(0.0).pack(&AK));
        }
        assert!(rig.drives.iter().all(|m| m.shaft_torque_nm() == 0.0));
    }

    #[test]
    fn a_reported_error_is_a_named_fault() {
        let mut rig = two_motors(MitFirmware::CubeMars);
        arm(&mut rig);
        rig.run(5, Some([0.5, 0.5]));
        let before = rig.sent.len();
        rig.drives[1].inject(DriveFault::MotorError);
        rig.run(3, Some([0.5, 0.5]));
        assert_eq!(rig.host.health(), MotorHealth::Fault(0x11));
        assert_eq!(
            rig.host.describe_fault().unwrap(),
            "right MIT motor (id 2): error code 2 (over current)"
        );
        assert_stopped(&rig, before);
    }

    #[test]
    fn a_silent_motor_is_lost() {
        let mut rig = two_motors(MitFirmware::CubeMars);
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
                .starts_with("left MIT motor (id 1): no reply for 21 ms")
        );
        // The lost motor, cut off, zeroes its own torque 25 ms after its last command.
        rig.run(10, None);
        assert_stopped(&rig, before);
    }

    #[test]
    fn a_motor_that_stops_applying_torque_is_a_fault() {
        // The reference firmware has no error field: a motor that left motor mode shows only in
        // the torque it reports.
        let mut rig = two_motors(MitFirmware::Bgkatz);
        arm(&mut rig);
        rig.run(5, Some([0.5, 0.5]));
        rig.drives[0].inject(DriveFault::MotorError);
        rig.run(100, Some([0.5, 0.5]));
        assert_eq!(rig.host.health(), MotorHealth::Armed);
        rig.run(3, Some([0.5, 0.5]));
        assert_eq!(rig.host.health(), MotorHealth::Fault(0x40));
        let text = rig.host.describe_fault().unwrap();
        assert!(text.contains("reports -0.004 N·m for a command of 0.500 N·m"), "{text}");
    }

    #[test]
    fn bus_load_from_the_frame_lengths() {
        // 8n + 47 + ⌊(34 + 8n − 1)/4⌋: 8 bytes 135 bits, 7 bytes 125 bits. At 1 kHz, two motors:
        // 2·1000·(135 + 135) = 540 000 bit/s (CubeMars), 2·1000·(135 + 125) = 520 000 (bgkatz).
        let c = MitConfig::defaults(AK);
        assert_eq!(c.bus_load_bits_per_s(MS, 8), 540_000.0);
        assert_eq!(c.bus_load_bits_per_s(MS, 7), 520_000.0);
    }

    #[test]
    fn presets_and_bad_configurations() {
        assert_eq!(MitRanges::preset("ak80-9"), Some(MitRanges::AK80_9));
        assert_eq!(MitRanges::preset("AK80-64").map(|r| r.t_max), Some(144.0));
        assert!(MitRanges::preset("AK99-1").is_none());
        for (_, r) in MitRanges::PRESETS {
            r.validate().unwrap();
        }
        let mut c = MitConfig::defaults(AK);
        c.motor_ids = [0, 2];
        assert!(
            MitMotors::new(c)
                .unwrap_err()
                .contains("motor_ids[0] = 0: must differ from master_id")
        );
        let mut c = MitConfig::defaults(AK);
        c.ranges[1].t_min = 5.0;
        assert!(MitMotors::new(c).unwrap_err().starts_with("ranges[1]: t_min = 5"));
    }

    /// A CubeMars reply of motor `id` at position `p` rad, velocity `v` rad/s, error `error`.
    fn reply(id: u8, p: f32, v: f32, error: u8) -> CanFrame {
        let (data, n) = pack_reply(MitFirmware::CubeMars, &AK, id, [p, v, 0.0], [30, error]);
        CanFrame::standard(0, &data[..n]).unwrap()
    }

    fn bounded() -> MitMotors {
        let mut m = MitMotors::new(MitConfig::defaults(AK)).unwrap();
        m.set_wheel_limits(WheelLimits {
            rate_rad_s: 40.0,
            accel_rad_s2: 400.0,
        });
        m
    }

    #[test]
    fn a_reply_whose_position_jumps_or_whose_rate_disagrees_is_rejected() {
        use crate::plausibility::Check;
        // 5 rad in 1 ms (within half the ±12.5 rad range, so not a wrap): no wheel does that.
        let mut m = bounded();
        m.on_can(0, &reply(1, 0.0, 0.0, 0));
        m.on_can(0, &reply(2, 0.0, 0.0, 0));
        assert!(m.take_wheels().is_some());
        m.on_can(MS, &reply(1, 5.0, 0.0, 0));
        let v = m.take_rejection().unwrap_or_else(|| panic!("accepted"));
        assert_eq!((v.field, v.check), (Field::MitPosition(0), Check::Jump));
        assert_eq!(m.take_wheels(), None);
        // 30 rad/s (possible) while the position stands still.
        m.on_can(MS, &reply(1, 0.0, 30.0, 0));
        let v = m.take_rejection().unwrap_or_else(|| panic!("accepted"));
        assert_eq!((v.field, v.check), (Field::MitVelocity(0), Check::RateMismatch));
        // The last good position stays the reference: a small step from it passes.
        m.on_can(MS, &reply(1, 0.01, 10.0, 0));
        assert_eq!(m.take_rejection(), None);
    }

    #[test]
    fn a_position_that_wraps_at_the_range_edge_is_motion_not_a_jump() {
        // 12.49 rad, then 0.02 rad further: the 16 bits wrap to the range's start.
        let mut m = bounded();
        m.on_can(0, &reply(1, 12.49, 20.0, 0));
        m.on_can(0, &reply(2, 0.0, 0.0, 0));
        m.on_can(MS, &reply(1, 12.51, 20.0, 0));
        assert_eq!(m.take_rejection(), None);
        let r = m.take_wheels().unwrap_or_else(|| panic!("no reading"));
        // Direction −1 on the right only; the left reads +12.51 rad.
        assert!((r.angle_rad[0] - 12.51).abs() < 1e-3, "{:?}", r.angle_rad);
    }

    #[test]
    fn an_unknown_error_code_is_a_fault_named_by_number() {
        let mut m = bounded();
        m.on_can(0, &reply(1, 0.0, 0.0, 9));
        assert_eq!(
            m.health(),
            MotorHealth::Fault(MitFault::MotorError { wheel: 0, code: 9 }.code())
        );
        let d = m.fault_detail().to_string();
        assert!(d.contains("error code 9 (unknown error code)"), "{d}");
    }
}
