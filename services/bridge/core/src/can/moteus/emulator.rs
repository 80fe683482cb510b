//! The emulated moteus controller: what its firmware does with each frame, for the emulated bus.

use super::codec::*;
use crate::can::{CanFrame, DriveFault, EmulatedDrive, Frame, ShaftTruth};
use std::f64::consts::TAU;
use twip_shared_types::TimeNs;

/// The emulated controller's settings (its configuration registers).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmulatedMoteusConfig {
    /// `id.id`.
    pub id: u8,
    /// `servo.default_timeout_s`, ns (`None`: nan, no timeout): the watchdog of a command whose
    /// register 0x027 is 0 or absent.
    pub default_timeout_ns: Option<TimeNs>,
    /// `servo.timeout_mode`: 0 stopped (no torque), 12 zero velocity or 10 hold (damping, up to
    /// `timeout_max_torque_nm`), 15 brake (no torque here).
    pub timeout_mode: u8,
    /// `servo.timeout_max_torque_Nm`.
    pub timeout_max_torque_nm: f64,
    /// The largest torque the controller applies (`servo.max_current_A` × the torque constant),
    /// N·m.
    pub max_torque_nm: f64,
    /// The position loop's kp, N·m/rev (scaled by the command's kp scale).
    pub kp_nm_per_rev: f64,
    /// The position loop's kd, N·m·s/rev (scaled by the command's kd scale).
    pub kd_nm_s_per_rev: f64,
    /// `servo.fault_temperature`, °C.
    pub fault_temperature_c: f64,
    /// The input voltage, V.
    pub voltage_v: f64,
}

impl EmulatedMoteusConfig {
    /// Controller `id` with the timeout stopping it, a 24 V supply, 30 °C.
    pub fn new(id: u8) -> Self {
        Self {
            id,
            default_timeout_ns: Some(100_000_000),
            timeout_mode: 0,
            timeout_max_torque_nm: 5.0,
            max_torque_nm: 20.0,
            kp_nm_per_rev: 4.0,
            kd_nm_s_per_rev: 0.1,
            fault_temperature_c: 75.0,
            voltage_v: 24.0,
        }
    }
}

/// The position-mode command registers (0x020..0x02b), reset by each write of the mode.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Command {
    position_rev: f64,
    velocity_hz: f64,
    ff_torque_nm: f64,
    kp_scale: f64,
    kd_scale: f64,
    max_torque_nm: f64,
    timeout_s: f64,
}

impl Default for Command {
    /// `registers.md`'s "if unspecified" values.
    fn default() -> Self {
        Self {
            position_rev: 0.0,
            velocity_hz: 0.0,
            ff_torque_nm: 0.0,
            kp_scale: 1.0,
            kd_scale: 1.0,
            max_torque_nm: f64::NAN,
            timeout_s: 0.0,
        }
    }
}

/// One moteus as its firmware behaves toward the rig: the multiplex subframes written and read in
/// order, the mode first; stop (0) clears a fault whose cause is gone; position mode (10) from
/// stopped, refused in fault and latched timeout; the watchdog of each command (register 0x027,
/// 0: `servo.default_timeout_s`, NaN: none) entering the position timeout mode (11), latched until
/// a stop; over-temperature and motor-driver faults (mode 1 with the code); a reply when the id
/// asks for one, to the asker's source id, of the registers read.
#[derive(Clone, Debug)]
pub struct EmulatedMoteus {
    config: EmulatedMoteusConfig,
    mode: u8,
    fault: u8,
    command: Command,
    watchdog_ns: Option<TimeNs>,
    last_command_ns: TimeNs,
    shaft: ShaftTruth,
    temperature_c: f64,
    replies: Vec<CanFrame>,
    lost: bool,
    refuse_position: bool,
}

impl EmulatedMoteus {
    /// A controller at rest (stopped).
    pub fn new(config: EmulatedMoteusConfig) -> Self {
        Self {
            config,
            mode: mode::STOPPED,
            fault: 0,
            command: Command::default(),
            watchdog_ns: None,
            last_command_ns: 0,
            shaft: ShaftTruth::default(),
            temperature_c: 30.0,
            replies: Vec::with_capacity(4),
            lost: false,
            refuse_position: false,
        }
    }

    /// The mode (register 0x000).
    pub fn mode(&self) -> u8 {
        self.mode
    }

    /// The command's kp and kd scales.
    pub fn scales(&self) -> (f64, f64) {
        (self.command.kp_scale, self.command.kd_scale)
    }

    /// The board heats to `c` °C (over `servo.fault_temperature`: a fault at the next poll).
    pub fn set_temperature_c(&mut self, c: f64) {
        self.temperature_c = c;
    }

    /// Enters the position timeout mode now, as if the watchdog had fired.
    pub fn force_timeout(&mut self) {
        if self.mode == mode::POSITION {
            self.mode = mode::TIMEOUT;
        }
    }

    /// Stays stopped when told to enter position mode (an uncalibrated motor, say).
    pub fn refuse_position(&mut self, refuse: bool) {
        self.refuse_position = refuse;
    }

    fn over_temperature(&self) -> bool {
        self.temperature_c >= self.config.fault_temperature_c
    }

    fn position_rev(&self) -> f64 {
        self.shaft.angle_rad / TAU
    }

    fn velocity_hz(&self) -> f64 {
        self.shaft.rate_rad_s / TAU
    }

    fn write_mode(&mut self, now_ns: TimeNs, m: f64) {
        self.command = Command::default();
        if m == f64::from(mode::STOPPED) {
            if self.over_temperature() {
                (self.mode, self.fault) = (mode::FAULT, fault::OVER_TEMPERATURE);
            } else {
                (self.mode, self.fault) = (mode::STOPPED, 0);
            }
        } else if m == f64::from(mode::POSITION)
            && self.mode != mode::FAULT
            && self.mode != mode::TIMEOUT
            && !self.refuse_position
        {
            self.mode = mode::POSITION;
            self.last_command_ns = now_ns;
        }
    }

    fn write(&mut self, now_ns: TimeNs, r: u16, value: f64) {
        let c = &mut self.command;
        match r {
            reg::MODE => self.write_mode(now_ns, value),
            reg::COMMAND_POSITION => c.position_rev = value,
            reg::COMMAND_VELOCITY => c.velocity_hz = if value.is_nan() { 0.0 } else { value },
            reg::COMMAND_FF_TORQUE => c.ff_torque_nm = value,
            reg::COMMAND_KP_SCALE => c.kp_scale = value,
            reg::COMMAND_KD_SCALE => c.kd_scale = value,
            reg::COMMAND_MAX_TORQUE => c.max_torque_nm = value,
            reg::COMMAND_TIMEOUT => c.timeout_s = value,
            _ => {}
        }
    }

    /// The value of register `r` now.
    fn read(&self, r: u16) -> f64 {
        match r {
            reg::MODE => f64::from(self.mode),
            reg::POSITION => self.position_rev(),
            reg::VELOCITY => self.velocity_hz(),
            reg::TORQUE => self.shaft_torque_nm(),
            reg::VOLTAGE => self.config.voltage_v,
            reg::TEMPERATURE => self.temperature_c,
            reg::FAULT => f64::from(self.fault),
            _ => 0.0,
        }
    }

    /// The reply to the reads `reads` (in order): runs of consecutive registers at one resolution
    /// in one subframe each, as the firmware packs them.
    fn reply(&self, to: u8, reads: &[(u16, Resolution)]) -> Option<CanFrame> {
        let mut w = Writer::new();
        let mut k = 0;
        while k < reads.len() {
            let (start, res) = reads[k];
            let mut n = 1;
            while reads
                .get(k + n)
                .is_some_and(|&(r, s)| s == res && u32::from(r) == u32::from(start) + n as u32)
            {
                n += 1;
            }
            let mut values = [0.0; 16];
            let n = n.min(values.len());
            for (i, v) in values[..n].iter_mut().enumerate() {
                *v = self.read(start + i as u16);
            }
            w.reply(res, start, &values[..n])?;
            k += n;
        }
        w.frame(frame_id(self.config.id, to, false))
    }
}

impl EmulatedDrive for EmulatedMoteus {
    fn on_frame(&mut self, now_ns: TimeNs, frame: &CanFrame) {
        if self.lost || frame.is_remote_frame() {
            return;
        }
        let Some((source, destination, wants_reply)) = split_id(frame.raw_id()) else {
            return;
        };
        if destination != self.config.id {
            return;
        }
        let mut writes = [(0u16, 0.0f64); 32];
        let mut reads = [(0u16, Resolution::Int8); 32];
        let (mut nw, mut nr) = (0, 0);
        // The firmware acts on the subframes up to a bad one.
        let _ = parse(frame.data(), |item| match item {
            Item::Write { reg, value, .. } if nw < writes.len() => {
                writes[nw] = (reg, value);
                nw += 1;
            }
            Item::Read { reg, res } if nr < reads.len() => {
                reads[nr] = (reg, res);
                nr += 1;
            }
            _ => {}
        });
        for &(r, v) in &writes[..nw] {
            self.write(now_ns, r, v);
        }
        if self.mode == mode::POSITION && nw > 0 {
            self.last_command_ns = now_ns;
            let t = self.command.timeout_s;
            self.watchdog_ns = if t.is_nan() {
                None
            } else if t <= 0.0 {
                self.config.default_timeout_ns
            } else {
                Some((t * 1e9) as TimeNs)
            };
        }
        if wants_reply
            && nr > 0
            && let Some(f) = self.reply(source, &reads[..nr])
        {
            self.replies.push(f);
        }
    }

    fn poll(&mut self, now_ns: TimeNs, shaft: ShaftTruth, out: &mut dyn FnMut(CanFrame)) {
        self.shaft = shaft;
        if self.over_temperature() && self.mode != mode::FAULT {
            (self.mode, self.fault) = (mode::FAULT, fault::OVER_TEMPERATURE);
        }
        if self.mode == mode::POSITION
            && let Some(w) = self.watchdog_ns
            && now_ns.saturating_sub(self.last_command_ns) > w
        {
            self.mode = mode::TIMEOUT;
        }
        if self.lost {
            self.replies.clear();
            return;
        }
        for f in self.replies.drain(..) {
            out(f);
        }
    }

    fn shaft_torque_nm(&self) -> f64 {
        let c = &self.config;
        match self.mode {
            mode::POSITION => {
                let cmd = &self.command;
                // Position NaN: "use the current position" (no position error).
                let p_err = if cmd.position_rev.is_nan() {
                    0.0
                } else {
                    cmd.position_rev - self.position_rev()
                };
                let t = c.kp_nm_per_rev * cmd.kp_scale * p_err
                    + c.kd_nm_s_per_rev
                        * cmd.kd_scale.min(cmd.kp_scale.max(0.0))
                        * (cmd.velocity_hz - self.velocity_hz())
                    + cmd.ff_torque_nm;
                let limit = if cmd.max_torque_nm.is_nan() {
                    c.max_torque_nm
                } else {
                    cmd.max_torque_nm.min(c.max_torque_nm)
                };
                if t.is_finite() { t.clamp(-limit, limit) } else { 0.0 }
            }
            mode::TIMEOUT if matches!(c.timeout_mode, 10 | 12) => {
                (-c.kd_nm_s_per_rev * self.velocity_hz()).clamp(-c.timeout_max_torque_nm, c.timeout_max_torque_nm)
            }
            _ => 0.0,
        }
    }

    fn inject(&mut self, fault: DriveFault) {
        match fault {
            DriveFault::MotorError => (self.mode, self.fault) = (mode::FAULT, fault::MOTOR_DRIVER),
            DriveFault::Lost => self.lost = true,
            DriveFault::Timeout => self.force_timeout(),
            DriveFault::Restore => self.lost = false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::drive::testing::hex;

    #[test]
    fn answers_the_reference_example_in_its_layout() {
        // can.md's command to device 1 (position mode, a query of 4 int16 from 0x000 and 3 int8
        // from 0x00d): the reply comes from 1 to 0 as "2404000a… 230d…".
        let mut m = EmulatedMoteus::new(EmulatedMoteusConfig::new(1));
        m.on_frame(
            0,
            &CanFrame::fd_auto(0x8001, &hex("01000a07206000200150ff140400130d"), true).unwrap(),
        );
        let mut out = Vec::new();
        m.poll(
            0,
            ShaftTruth {
                angle_rad: 0.008 * TAU,
                rate_rad_s: 0.064 * TAU,
            },
            &mut |f| out.push(f),
        );
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].raw_id(), 0x100);
        let d = out[0].data();
        // Mode 10; position 0.008 rev = 80 LSB ≈ 0x0050 (79 when the product rounds down).
        assert_eq!(&d[..5], &hex("2404000a00")[..]);
        assert_eq!(&d[11..14], &hex("230d30")[..], "24 V = 0x30 × 0.5 V");
        // The command's torque −1.76 N·m plus kp·(0.0096 − 0.008) + kd·(0.072 − 0.064), kp and
        // kd scales unspecified (1).
        let expect = -1.76 + 4.0 * (0.0096 - 0.008) + 0.1 * (0.072 - 0.064);
        assert!((m.shaft_torque_nm() - expect).abs() < 2e-4, "{}", m.shaft_torque_nm());
        // No reply without bit 15.
        m.on_frame(0, &CanFrame::fd_auto(0x0001, &hex("11001f01130d"), true).unwrap());
        m.poll(0, ShaftTruth::default(), &mut |f| out.push(f));
        assert_eq!(out.len(), 1);
    }

    #[test]
    fn never_panics_on_any_bytes() {
        let mut m = EmulatedMoteus::new(EmulatedMoteusConfig::new(1));
        let mut x: u32 = 12345;
        for _ in 0..5000 {
            let mut b = [0u8; 64];
            for v in &mut b {
                x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
                *v = (x >> 16) as u8;
            }
            let n = crate::can::FD_LENGTHS[(x >> 8) as usize % 16];
            m.on_frame(0, &CanFrame::fd_auto(0x8001, &b[..n], true).unwrap());
            m.poll(0, ShaftTruth::default(), &mut |_| {});
            let _ = m.shaft_torque_nm();
        }
    }
}
