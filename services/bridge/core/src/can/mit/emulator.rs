//! The emulated MIT-mode motor: what its firmware does with each frame, for the emulated bus.

use super::codec::*;
use crate::can::{CanFrame, DriveFault, EmulatedDrive, Frame, ShaftTruth};
use twip_shared_types::TimeNs;

/// The emulated motor's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmulatedMitConfig {
    /// Which firmware (the reply's tail).
    pub firmware: MitFirmware,
    /// Its CAN id.
    pub motor_id: u8,
    /// The id it replies to.
    pub master_id: u16,
    /// Its value ranges.
    pub ranges: MitRanges,
    /// Without a command for this long in motor mode, all commands are zeroed, ns.
    pub command_timeout_ns: TimeNs,
    /// Bus voltage (bgkatz reply), V.
    pub bus_voltage_v: f32,
    /// Temperature byte (CubeMars reply).
    pub temperature: u8,
}

impl EmulatedMitConfig {
    /// A motor of `ranges` on `firmware` with the reference firmware's 25 ms timeout.
    pub fn new(firmware: MitFirmware, motor_id: u8, ranges: MitRanges) -> Self {
        Self {
            firmware,
            motor_id,
            master_id: 0,
            ranges,
            command_timeout_ns: FIRMWARE_COMMAND_TIMEOUT_NS,
            bus_voltage_v: 24.0,
            temperature: 30,
        }
    }
}

/// One MIT-mode motor as the firmware behaves: one reply per frame received (packed before the
/// frame is handled), enter/exit motor mode and set-zero, the commands applied only in motor mode
/// as `kp·(p_des − p) + kd·(v_des − v) + t_ff` clamped to the torque range, all commands zeroed
/// after the command timeout, and the fixed-point packing exactly as the firmware does it.
#[derive(Clone, Debug)]
pub struct EmulatedMit {
    config: EmulatedMitConfig,
    motor_mode: bool,
    command: MitCommand,
    last_command_ns: TimeNs,
    zero_offset_rad: f64,
    shaft: ShaftTruth,
    replies: Vec<CanFrame>,
    lost: bool,
    error: u8,
}

impl EmulatedMit {
    /// A motor at rest (out of motor mode).
    pub fn new(config: EmulatedMitConfig) -> Self {
        Self {
            config,
            motor_mode: false,
            command: MitCommand::default(),
            last_command_ns: 0,
            zero_offset_rad: 0.0,
            shaft: ShaftTruth::default(),
            replies: Vec::with_capacity(4),
            lost: false,
            error: 0,
        }
    }

    /// True in motor mode.
    pub fn in_motor_mode(&self) -> bool {
        self.motor_mode
    }

    /// The command in force.
    pub fn command(&self) -> MitCommand {
        self.command
    }

    fn position(&self) -> f64 {
        self.shaft.angle_rad - self.zero_offset_rad
    }

    fn reply(&self) -> CanFrame {
        let c = &self.config;
        let tail = match c.firmware {
            MitFirmware::Bgkatz => [float_to_uint(c.bus_voltage_v, 0.0, 40.0, 8) as u8, 0],
            MitFirmware::CubeMars => [c.temperature, self.error],
        };
        let (data, n) = pack_reply(
            c.firmware,
            &c.ranges,
            c.motor_id,
            [
                self.position() as f32,
                self.shaft.rate_rad_s as f32,
                self.shaft_torque_nm() as f32,
            ],
            tail,
        );
        CanFrame::standard(c.master_id, &data[..n]).unwrap_or_else(|| unreachable!("id ≤ 0x7FF, ≤ 8 bytes"))
    }
}

impl EmulatedDrive for EmulatedMit {
    fn on_frame(&mut self, now_ns: TimeNs, frame: &CanFrame) {
        if self.lost
            || frame.is_extended()
            || frame.is_remote_frame()
            || frame.raw_id() != u32::from(self.config.motor_id)
            || frame.data().len() != 8
        {
            return;
        }
        // stm32f4xx_it.c: the reply is packed from the state before the frame is handled.
        let reply = self.reply();
        self.replies.push(reply);
        let mut data = [0u8; 8];
        data.copy_from_slice(frame.data());
        match data {
            ENTER_MOTOR_MODE => {
                if self.error == 0 {
                    self.motor_mode = true;
                    self.last_command_ns = now_ns;
                }
            }
            EXIT_MOTOR_MODE => {
                // fsm.c fsm_exit_state(MOTOR_MODE): zero_commands.
                self.motor_mode = false;
                self.command = MitCommand::default();
            }
            SET_ZERO => {
                if !self.motor_mode {
                    self.zero_offset_rad = self.shaft.angle_rad;
                }
            }
            _ => {
                self.command = MitCommand::unpack(&data, &self.config.ranges);
                self.last_command_ns = now_ns;
            }
        }
    }

    fn poll(&mut self, now_ns: TimeNs, shaft: ShaftTruth, out: &mut dyn FnMut(CanFrame)) {
        self.shaft = shaft;
        if self.motor_mode && now_ns.saturating_sub(self.last_command_ns) > self.config.command_timeout_ns {
            // fsm.c MOTOR_MODE: CAN timeout → zero_commands (exact zeros, not the packed ones).
            self.command = MitCommand::default();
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
        if !self.motor_mode || self.error != 0 {
            return 0.0;
        }
        let c = self.command;
        let t = f64::from(c.kp) * (f64::from(c.p_des) - self.position())
            + f64::from(c.kd) * (f64::from(c.v_des) - self.shaft.rate_rad_s)
            + f64::from(c.t_ff);
        t.clamp(f64::from(self.config.ranges.t_min), f64::from(self.config.ranges.t_max))
    }

    fn inject(&mut self, fault: DriveFault) {
        match fault {
            DriveFault::MotorError => {
                // CubeMars reports over current (code 2); the reference firmware has no error field
                // and simply leaves motor mode.
                if self.config.firmware == MitFirmware::CubeMars {
                    self.error = 2;
                }
                self.motor_mode = false;
                self.command = MitCommand::default();
            }
            DriveFault::Lost => self.lost = true,
            // fsm.c MOTOR_MODE: the CAN timeout zeroes the commands.
            DriveFault::Timeout => self.command = MitCommand::default(),
            DriveFault::Restore => {
                self.lost = false;
                self.error = 0;
            }
        }
    }
}
