//! The emulated ODrive axis: what its firmware does on CANSimple, for the emulated bus.

use super::codec::*;
use crate::can::{CanFrame, DriveFault, EmulatedDrive, Frame, ShaftTruth};
use std::f64::consts::TAU;
use twip_shared_types::TimeNs;

/// The emulated drive's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmulatedOdriveConfig {
    /// Firmware generation.
    pub generation: OdriveGeneration,
    /// CAN node id.
    pub node_id: u8,
    /// Heartbeat period, ns (0.5.6 default 100 ms).
    pub heartbeat_period_ns: TimeNs,
    /// Encoder-estimate period, ns (0.5.6 default 10 ms; 0 = off).
    pub encoder_period_ns: TimeNs,
    /// The device watchdog's timeout, ns; `None` = disabled (the firmware's default).
    pub watchdog_timeout_ns: Option<TimeNs>,
    /// The torque limit, N·m (`controller.config.torque_lim`/the current limit).
    pub torque_limit_nm: f64,
    /// 0.5's velocity limit in torque mode: (vel_limit turns/s, vel_gain N·m/(turn/s)); `None`
    /// when `enable_torque_mode_vel_limit = False`. 0.5.6 defaults: (2.0, 1/6).
    pub torque_mode_vel_limit: Option<(f64, f64)>,
    /// The motor's torque constant, N·m/A (for Get_Iq).
    pub torque_constant_nm_per_a: f64,
    /// The DC bus voltage, V.
    pub bus_voltage_v: f64,
}

impl EmulatedOdriveConfig {
    /// A drive set up for a 1 kHz host: encoder estimates every 1 ms, heartbeat every 20 ms,
    /// the watchdog on at `watchdog_ms`, no velocity limit in torque mode.
    pub fn for_rig(generation: OdriveGeneration, node_id: u8, torque_limit_nm: f64, watchdog_ms: u16) -> Self {
        Self {
            generation,
            node_id,
            heartbeat_period_ns: 20_000_000,
            encoder_period_ns: 1_000_000,
            watchdog_timeout_ns: Some(u64::from(watchdog_ms) * 1_000_000),
            torque_limit_nm,
            torque_mode_vel_limit: None,
            torque_constant_nm_per_a: 0.05,
            bus_voltage_v: 24.0,
        }
    }
}

/// One ODrive axis as its firmware behaves on CANSimple: the axis state machine (IDLE ↔
/// CLOSED_LOOP_CONTROL), latched errors until Clear_Errors, closed loop refused while errors
/// are present (0.5.6 axis.cpp: `check_for_errors` drops the loop straight back to IDLE), torque
/// applied only in closed loop with TORQUE_CONTROL, the torque limit, 0.5's velocity limit in
/// torque mode if configured, the watchdog (fed by every frame to the node; on expiry
/// WATCHDOG_TIMER_EXPIRED and IDLE), cyclic heartbeat and encoder estimates, and the RTR Get_*
/// requests answered.
#[derive(Clone, Debug)]
pub struct EmulatedOdrive {
    config: EmulatedOdriveConfig,
    state: u8,
    /// 0.5: axis.error; 0.6: active errors.
    axis_error: u32,
    motor_error_05: u64,
    controller_error_05: u32,
    disarm_reason_06: u32,
    procedure_result_06: u8,
    control_mode: u32,
    input_mode: u32,
    input_torque_nm: f64,
    vel_limit_turn_s: f64,
    fed_ns: TimeNs,
    now_ns: TimeNs,
    next_heartbeat_ns: TimeNs,
    next_encoder_ns: TimeNs,
    replies: Vec<CanFrame>,
    shaft: ShaftTruth,
    lost: bool,
    motor_fault: bool,
}

impl EmulatedOdrive {
    /// A drive powered up IDLE with no error at time 0.
    pub fn new(config: EmulatedOdriveConfig) -> Self {
        Self {
            state: axis_state::IDLE,
            axis_error: 0,
            motor_error_05: 0,
            controller_error_05: 0,
            disarm_reason_06: 0,
            procedure_result_06: 0,
            control_mode: 3,
            input_mode: 1,
            input_torque_nm: 0.0,
            vel_limit_turn_s: config.torque_mode_vel_limit.map_or(f64::INFINITY, |v| v.0),
            fed_ns: 0,
            now_ns: 0,
            next_heartbeat_ns: 0,
            next_encoder_ns: 0,
            replies: Vec::with_capacity(8),
            shaft: ShaftTruth::default(),
            lost: false,
            motor_fault: false,
            config,
        }
    }

    /// The axis state.
    pub fn axis_state(&self) -> u8 {
        self.state
    }

    /// The heartbeat's error word.
    pub fn axis_error(&self) -> u32 {
        self.axis_error | self.disarm_reason_06
    }

    /// Latches `error` (the generation's error word) and drops to IDLE.
    fn fail(&mut self, error: u32) {
        self.axis_error |= error;
        if self.config.generation == OdriveGeneration::Odrive06 {
            self.disarm_reason_06 |= error;
        }
        self.state = axis_state::IDLE;
    }

    fn motor_failure(&mut self) {
        match self.config.generation {
            OdriveGeneration::Odrive05 => {
                // MOTOR_FAILED on the axis, CURRENT_LIMIT_VIOLATION in the motor.
                self.motor_error_05 |= 0x1000;
                self.fail(0x40);
            }
            OdriveGeneration::Odrive06 => self.fail(0x1000),
        }
    }

    fn heartbeat(&self) -> CanFrame {
        let detail = match self.config.generation {
            OdriveGeneration::Odrive05 => HeartbeatDetail::V05 {
                motor_error: self.motor_error_05 != 0,
                encoder_error: false,
                controller_error: self.controller_error_05 != 0,
                trajectory_done: true,
            },
            OdriveGeneration::Odrive06 => HeartbeatDetail::V06 {
                procedure_result: self.procedure_result_06,
                trajectory_done: true,
            },
        };
        let hb = Heartbeat {
            axis_error: self.axis_error(),
            axis_state: self.state,
            detail,
        };
        frame(self.config.node_id, cmd::HEARTBEAT, &hb.encode())
    }

    fn encoder_estimates(&self) -> CanFrame {
        let pos = (self.shaft.angle_rad / TAU) as f32;
        let vel = (self.shaft.rate_rad_s / TAU) as f32;
        frame(self.config.node_id, cmd::GET_ENCODER_ESTIMATES, &two_f32(pos, vel))
    }

    fn torque_setpoint_nm(&self) -> f64 {
        if self.state != axis_state::CLOSED_LOOP_CONTROL || self.control_mode != CONTROL_MODE_TORQUE {
            return 0.0;
        }
        let mut t = self.input_torque_nm;
        if let Some((_, gain)) = self.config.torque_mode_vel_limit {
            // controller.cpp limitVel: clamp to [(−vl − v)·g, (vl − v)·g].
            let v = self.shaft.rate_rad_s / TAU;
            let vl = self.vel_limit_turn_s;
            t = t.clamp((-vl - v) * gain, (vl - v) * gain);
        }
        let lim = self.config.torque_limit_nm;
        t.clamp(-lim, lim)
    }

    /// The answer to a Get_* request (the firmware answers at once, from its current state).
    fn answer(&self, cmd: u8) -> Option<CanFrame> {
        let g = self.config.generation;
        let node = self.config.node_id;
        let data = match (cmd, g) {
            (cmd::GET_ENCODER_ESTIMATES, _) => return Some(self.encoder_estimates()),
            (cmd::GET_ERROR, OdriveGeneration::Odrive05) => self.motor_error_05.to_le_bytes(),
            (cmd::GET_ERROR, OdriveGeneration::Odrive06) => two_u32(self.axis_error, self.disarm_reason_06),
            (cmd::GET_ENCODER_ERROR_05, OdriveGeneration::Odrive05) => two_u32(0, 0),
            (cmd::GET_SENSORLESS_ERROR_05, OdriveGeneration::Odrive05) => two_u32(0, 0),
            (cmd::GET_CONTROLLER_ERROR_05, OdriveGeneration::Odrive05) => two_u32(self.controller_error_05, 0),
            (cmd::GET_IQ, _) => {
                let iq = (self.torque_setpoint_nm() / self.config.torque_constant_nm_per_a) as f32;
                two_f32(iq, iq)
            }
            (cmd::GET_TORQUES_06, OdriveGeneration::Odrive06) => {
                let t = self.torque_setpoint_nm() as f32;
                two_f32(t, t)
            }
            (cmd::GET_BUS_VOLTAGE_CURRENT, _) => two_f32(self.config.bus_voltage_v as f32, 0.0),
            (cmd::GET_VERSION, OdriveGeneration::Odrive06) => [2, 4, 0, 0, 0, 6, 10, 0],
            _ => return None,
        };
        Some(frame(node, cmd, &data))
    }
}

impl EmulatedDrive for EmulatedOdrive {
    fn on_frame(&mut self, now_ns: TimeNs, f: &CanFrame) {
        if self.lost || f.is_extended() {
            return;
        }
        let (node, cmd) = split_id(f.raw_id() as u16);
        if node != self.config.node_id {
            return;
        }
        // can_simple.cpp do_command: every frame to the axis feeds the watchdog.
        self.fed_ns = now_ns;
        let g = self.config.generation;
        let data = f.data();
        if f.is_remote_frame() {
            if let Some(reply) = self.answer(cmd) {
                self.replies.push(reply);
            }
            return;
        }
        match cmd {
            cmd::ESTOP => self.fail(g.estop_error()),
            cmd::SET_AXIS_STATE => {
                let Some(requested) = u32_at(data, 0) else { return };
                match requested {
                    1 => self.state = axis_state::IDLE,
                    8 => {
                        if self.motor_fault && self.axis_error == 0 {
                            self.motor_failure();
                        }
                        if self.axis_error() == 0 {
                            self.state = axis_state::CLOSED_LOOP_CONTROL;
                            self.fed_ns = now_ns;
                            self.procedure_result_06 = 0;
                        } else if g == OdriveGeneration::Odrive06 {
                            self.procedure_result_06 = 3; // DISARMED
                        }
                    }
                    _ => {}
                }
            }
            cmd::SET_CONTROLLER_MODE => {
                if let (Some(c), Some(i)) = (u32_at(data, 0), u32_at(data, 4)) {
                    self.control_mode = c;
                    self.input_mode = i;
                }
            }
            cmd::SET_INPUT_TORQUE => {
                if let Some(t) = f32_at(data, 0) {
                    self.input_torque_nm = f64::from(t);
                }
            }
            cmd::SET_LIMITS => {
                if let Some(v) = f32_at(data, 0) {
                    self.vel_limit_turn_s = f64::from(v);
                }
            }
            cmd::CLEAR_ERRORS => {
                self.axis_error = 0;
                self.motor_error_05 = 0;
                self.controller_error_05 = 0;
                self.disarm_reason_06 = 0;
            }
            cmd::GET_CONTROLLER_ERROR_05 if g == OdriveGeneration::Odrive05 => {
                if let Some(reply) = self.answer(cmd) {
                    self.replies.push(reply);
                }
            }
            _ => {}
        }
    }

    fn poll(&mut self, now_ns: TimeNs, shaft: ShaftTruth, out: &mut dyn FnMut(CanFrame)) {
        self.now_ns = now_ns;
        self.shaft = shaft;
        // 0.5.6 main.cpp l.410-420: the watchdog is checked every control cycle, in every state.
        if let Some(t) = self.config.watchdog_timeout_ns
            && now_ns.saturating_sub(self.fed_ns) > t
        {
            self.fail(self.config.generation.watchdog_error());
        }
        if self.state == axis_state::CLOSED_LOOP_CONTROL {
            if self.motor_fault {
                self.motor_failure();
            }
            if self.state == axis_state::CLOSED_LOOP_CONTROL
                && self.config.torque_mode_vel_limit.is_some()
                && self.control_mode == CONTROL_MODE_TORQUE
            {
                // controller.cpp: OVERSPEED above vel_limit_tolerance (1.2) × vel_limit.
                let v = (shaft.rate_rad_s / TAU).abs();
                if v > 1.2 * self.vel_limit_turn_s {
                    match self.config.generation {
                        OdriveGeneration::Odrive05 => {
                            self.controller_error_05 |= 0x01;
                            self.fail(0x200);
                        }
                        OdriveGeneration::Odrive06 => self.fail(0x8000),
                    }
                }
            }
        }
        if self.lost {
            // Powered but cut off the bus: the checks above still run, nothing is heard.
            self.replies.clear();
            return;
        }
        for f in self.replies.drain(..) {
            out(f);
        }
        if now_ns >= self.next_heartbeat_ns {
            out(self.heartbeat());
            self.next_heartbeat_ns = now_ns + self.config.heartbeat_period_ns.max(1);
        }
        if self.config.encoder_period_ns > 0 && now_ns >= self.next_encoder_ns {
            out(self.encoder_estimates());
            self.next_encoder_ns = now_ns + self.config.encoder_period_ns;
        }
    }

    fn shaft_torque_nm(&self) -> f64 {
        self.torque_setpoint_nm()
    }

    fn inject(&mut self, fault: DriveFault) {
        match fault {
            DriveFault::MotorError => {
                self.motor_fault = true;
                self.motor_failure();
            }
            DriveFault::Lost => self.lost = true,
            DriveFault::Timeout => self.fail(self.config.generation.watchdog_error()),
            DriveFault::Restore => {
                self.lost = false;
                self.motor_fault = false;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::drive::testing::{MS, bytes};

    #[test]
    fn the_emulated_drive_refuses_torque_outside_closed_loop_and_answers_requests() {
        let mut d = EmulatedOdrive::new(EmulatedOdriveConfig::for_rig(OdriveGeneration::Odrive05, 4, 2.0, 50));
        d.on_frame(0, &frames::set_input_torque(4, 1.0));
        assert_eq!(d.shaft_torque_nm(), 0.0);
        d.on_frame(0, &frames::set_controller_mode(4, 3, 1)); // position control
        d.on_frame(0, &frames::set_axis_state(4, 8));
        assert_eq!((d.axis_state(), d.shaft_torque_nm()), (8, 0.0));
        d.on_frame(0, &frames::set_controller_mode(4, 1, 1));
        assert_eq!(d.shaft_torque_nm(), 1.0);
        // Frames to another node are not for it.
        d.on_frame(0, &frames::set_input_torque(5, -1.0));
        assert_eq!(d.shaft_torque_nm(), 1.0);
        let mut out = Vec::new();
        let shaft = ShaftTruth {
            angle_rad: 3.0 * TAU,
            rate_rad_s: -TAU,
        };
        d.poll(0, shaft, &mut |_| {});
        d.on_frame(0, &frames::request(4, cmd::GET_ENCODER_ESTIMATES));
        d.poll(MS, shaft, &mut |f| out.push(f));
        assert_eq!(bytes(&out[0]), (0x089, false, two_f32(3.0, -1.0).to_vec()));
        // Estop latches ESTOP_REQUESTED and idles; Clear_Errors clears it.
        d.on_frame(MS, &frames::estop(4));
        assert_eq!((d.axis_state(), d.axis_error(), d.shaft_torque_nm()), (1, 0x4000, 0.0));
        d.on_frame(MS, &frames::set_axis_state(4, 8));
        assert_eq!(d.axis_state(), 1, "refused while the error is latched");
        d.on_frame(MS, &frames::clear_errors(OdriveGeneration::Odrive05, 4));
        d.on_frame(MS, &frames::set_axis_state(4, 8));
        assert_eq!(d.axis_state(), 8);
    }
}
