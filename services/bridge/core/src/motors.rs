//! The motor interface of the bridge, and its serial implementation.
//!
//! [`HostLink`](crate::host::HostLink) talks to the motors only through [`MotorDriver`]: arm with
//! a command timeout, command two motor torques, disarm, and read back the wheels' angles and
//! the drives' health. [`SerialMotors`] is the all-serial profile (docs/serial-protocol.md: the
//! microcontroller drives the motors and reads the encoders); a CAN driver (ODrive CANSimple,
//! MIT mode) implements the same trait and does its own bus I/O through its shell, so a new
//! motor protocol is a new module under [`crate::can`], not a change elsewhere.

use crate::can::CanFrame;
use crate::cause::Detail;
use crate::estimator::WheelGeometry;
use crate::message::{FAULT_ARM_REFUSED, FAULTS_LATCHED, Message, Status, device_state};
use crate::plausibility::{ReplyChecks, Violation, WheelLimits};
use twip_shared_types::TimeNs;

/// The wheels' angles relative to the body, as the motors measured them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelReading {
    /// When they were measured, µs on the motors' clock (the device's for the serial profile).
    pub t_us: u64,
    /// Left, right, rad, forward positive.
    pub angle_rad: [f64; 2],
    /// Their rates if measured, rad/s.
    pub rate_rad_s: [Option<f64>; 2],
}

/// What the drives say about themselves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MotorHealth {
    /// Nothing heard yet.
    Unknown,
    /// Disarmed, no fault: zero torque.
    Disarmed,
    /// Armed: commands apply.
    Armed,
    /// A latched fault (`FAULT_*` bits for the serial profile, the driver's code otherwise).
    Fault(u16),
    /// The drives refused to arm.
    ArmRefused,
}

/// The motor side of the bridge.
pub trait MotorDriver {
    /// True when a wheel reading follows each IMU sample of the same instant (the serial
    /// profile): the bridge then publishes its state on the wheel reading, else on the IMU.
    fn wheels_follow_imu(&self) -> bool;
    /// Takes a message that arrived on the serial link (a CAN driver ignores them).
    fn on_serial(&mut self, now_ns: TimeNs, message: &Message);
    /// Arms the drives; each must stop on its own after `watchdog_ms` without a command.
    fn arm(&mut self, now_ns: TimeNs, watchdog_ms: u16);
    /// Disarms the drives (zero torque, idle).
    fn disarm(&mut self, now_ns: TimeNs);
    /// Commands the motor torques (left, right), N·m at the motor shafts.
    fn command(&mut self, now_ns: TimeNs, torque_nm: [f64; 2]);
    /// Hands over the serial messages the driver wants sent (none for a CAN driver).
    fn flush_serial(&mut self, send: &mut dyn FnMut(&Message));
    /// Takes a frame heard on the CAN bus at `now_ns` (the serial profile has no bus).
    fn on_can(&mut self, _now_ns: TimeNs, _frame: &CanFrame) {}
    /// Lets time pass to `now_ns` and hands over the frames the driver wants sent, in order
    /// (requests, cyclic commands, stop frames).
    fn flush_can(&mut self, _now_ns: TimeNs, _send: &mut dyn FnMut(&CanFrame)) {}
    /// The newest wheel reading, once.
    fn take_wheels(&mut self) -> Option<WheelReading>;
    /// The drives' health.
    fn health(&self) -> MotorHealth;
    /// The torques the drives report applying, N·m at the shafts.
    fn applied_nm(&self) -> [f64; 2];
    /// True when the serial device drives the motors and reads the encoders (the serial
    /// profile): its Hello must announce encoders and a watchdog, its torque range and counts
    /// must fit the configuration.
    fn device_drives(&self) -> bool {
        false
    }
    /// The driver's own checks of the drives' replies (a CAN driver's), if it has any.
    fn reply_checks(&mut self) -> Option<&mut ReplyChecks> {
        None
    }
    /// The wheels' physical bounds, for the driver's own checks of the drives' replies.
    fn set_wheel_limits(&mut self, limits: WheelLimits) {
        if let Some(c) = self.reply_checks() {
            c.limits = limits;
        }
    }
    /// A reply value the driver rejected since the last call (a bad sample: counted, never used).
    fn take_rejection(&mut self) -> Option<Violation> {
        self.reply_checks().and_then(ReplyChecks::take)
    }
    /// The latched fault (or refused arm) as the detail of a device-fault disarm.
    fn fault_detail(&self) -> Detail {
        Detail::None
    }
}

/// The all-serial profile: the microcontroller of docs/serial-protocol.md drives the motors.
#[derive(Clone, Debug)]
pub struct SerialMotors {
    geometry: WheelGeometry,
    counts: [i64; 2],
    last_raw: Option<[i32; 2]>,
    pending: Option<WheelReading>,
    outbox: [Option<Message>; 4],
    status: Option<Status>,
    clock: crate::clock::DeviceClock,
}

impl SerialMotors {
    /// Motors behind the serial device, with their gears and encoders.
    pub fn new(geometry: WheelGeometry) -> Self {
        Self {
            geometry,
            counts: [0; 2],
            last_raw: None,
            pending: None,
            outbox: [None; 4],
            status: None,
            clock: crate::clock::DeviceClock::default(),
        }
    }

    /// The newest status.
    pub fn status(&self) -> Option<Status> {
        self.status
    }

    fn queue(&mut self, message: Message) {
        // Replace a queued message of the same type (only the newest torque matters), else take
        // a free slot; a full outbox drops the oldest.
        if let Some(slot) = self
            .outbox
            .iter_mut()
            .find(|m| m.is_some_and(|m| m.kind() == message.kind()))
        {
            *slot = Some(message);
        } else if let Some(slot) = self.outbox.iter_mut().find(|m| m.is_none()) {
            *slot = Some(message);
        } else {
            self.outbox.rotate_left(1);
            self.outbox[3] = Some(message);
        }
    }
}

impl MotorDriver for SerialMotors {
    fn wheels_follow_imu(&self) -> bool {
        true
    }

    fn on_serial(&mut self, _now_ns: TimeNs, message: &Message) {
        match *message {
            Message::Wheel(w) => {
                let t_us = self.clock.extend(w.t_us);
                match self.last_raw {
                    Some(last) => {
                        for ((count, &now), &before) in self.counts.iter_mut().zip(&w.counts).zip(&last) {
                            *count += i64::from(now.wrapping_sub(before));
                        }
                    }
                    None => self.counts = w.counts.map(i64::from),
                }
                self.last_raw = Some(w.counts);
                let g = &self.geometry;
                self.pending = Some(WheelReading {
                    t_us,
                    angle_rad: [0, 1].map(|k| self.counts[k] as f64 * g.rad_per_count(k)),
                    rate_rad_s: [0, 1].map(|k| {
                        let v = f64::from(w.counts_per_s[k]);
                        v.is_finite().then(|| v * g.rad_per_count(k))
                    }),
                });
            }
            Message::Status(s) => self.status = Some(s),
            _ => {}
        }
    }

    fn arm(&mut self, _now_ns: TimeNs, watchdog_ms: u16) {
        self.queue(Message::Arm { arm: true, watchdog_ms });
    }

    fn disarm(&mut self, _now_ns: TimeNs) {
        self.queue(Message::Arm {
            arm: false,
            watchdog_ms: 0,
        });
    }

    fn command(&mut self, _now_ns: TimeNs, torque_nm: [f64; 2]) {
        self.queue(Message::Torque {
            torque_nm: torque_nm.map(|v| v as f32),
        });
    }

    fn flush_serial(&mut self, send: &mut dyn FnMut(&Message)) {
        for slot in &mut self.outbox {
            if let Some(m) = slot.take() {
                send(&m);
            }
        }
    }

    fn take_wheels(&mut self) -> Option<WheelReading> {
        self.pending.take()
    }

    fn health(&self) -> MotorHealth {
        match self.status {
            None => MotorHealth::Unknown,
            // A bit this version does not know is a fault too (docs/serial-protocol.md §6.1).
            Some(s) if s.faults & (FAULTS_LATCHED | 0xFF00) != 0 => MotorHealth::Fault(s.faults),
            Some(s) if s.faults & FAULT_ARM_REFUSED != 0 => MotorHealth::ArmRefused,
            Some(s) if s.state == device_state::ARMED => MotorHealth::Armed,
            Some(s) if s.state == device_state::FAULT => MotorHealth::Fault(s.faults),
            Some(_) => MotorHealth::Disarmed,
        }
    }

    fn applied_nm(&self) -> [f64; 2] {
        self.status.map_or([0.0; 2], |s| s.applied_torque_nm.map(f64::from))
    }

    fn device_drives(&self) -> bool {
        true
    }

    fn fault_detail(&self) -> Detail {
        match (self.health(), self.status) {
            (MotorHealth::Fault(bits), _) => Detail::Faults { bits },
            (MotorHealth::ArmRefused, Some(s)) => Detail::ArmRefused { bits: s.faults },
            _ => Detail::None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::WheelSample;

    #[test]
    fn counts_become_signed_wheel_angles_across_the_i32_wrap() {
        let mut m = SerialMotors::new(WheelGeometry {
            wheel_radius_m: 0.25,
            gear_ratio: 10.0,
            counts_per_rev: 4000,
            direction: [1.0, -1.0],
        });
        let start = i32::MAX - 10;
        let wheel = |t_us, counts, v: f32| {
            Message::Wheel(WheelSample {
                t_us,
                counts,
                counts_per_s: [v, f32::NAN],
            })
        };
        m.on_serial(0, &wheel(0, [start, -start], 0.0));
        let first = m.take_wheels().unwrap();
        assert_eq!(m.take_wheels(), None);
        // One wheel turn = 40 000 counts; the right wheel counts down.
        m.on_serial(
            0,
            &wheel(
                1000,
                [start.wrapping_add(40_000), (-start).wrapping_sub(40_000)],
                4000.0,
            ),
        );
        let r = m.take_wheels().unwrap();
        let turn = std::f64::consts::TAU;
        for k in 0..2 {
            assert!((r.angle_rad[k] - first.angle_rad[k] - turn).abs() < 1e-9, "{k}: {r:?}");
        }
        assert_eq!(r.t_us - first.t_us, 1000);
        // 4000 counts/s = 0.1 turn/s; a NaN velocity is "none".
        assert!((r.rate_rad_s[0].unwrap() - 0.1 * turn).abs() < 1e-12);
        assert_eq!(r.rate_rad_s[1], None);
    }

    #[test]
    fn only_the_newest_torque_is_sent_and_health_follows_status() {
        let mut m = SerialMotors::new(WheelGeometry {
            wheel_radius_m: 0.25,
            gear_ratio: 1.0,
            counts_per_rev: 1,
            direction: [1.0, 1.0],
        });
        m.arm(0, 50);
        m.command(0, [1.0, 1.0]);
        m.command(0, [2.0, 2.0]);
        let mut sent = Vec::new();
        m.flush_serial(&mut |x| sent.push(*x));
        assert_eq!(
            sent,
            vec![
                Message::Arm {
                    arm: true,
                    watchdog_ms: 50
                },
                Message::Torque { torque_nm: [2.0, 2.0] }
            ]
        );
        assert_eq!(m.health(), MotorHealth::Unknown);
        let status = |state, faults| {
            Message::Status(Status {
                t_us: 0,
                state,
                faults,
                rx_bad_frames: 0,
                applied_torque_nm: [0.5, 0.5],
            })
        };
        m.on_serial(0, &status(device_state::ARMED, crate::message::FAULT_TORQUE_CLAMPED));
        assert_eq!(m.health(), MotorHealth::Armed);
        m.on_serial(0, &status(device_state::FAULT, crate::message::FAULT_WATCHDOG));
        assert_eq!(m.health(), MotorHealth::Fault(crate::message::FAULT_WATCHDOG));
        m.on_serial(0, &status(device_state::DISARMED, FAULT_ARM_REFUSED));
        assert_eq!(m.health(), MotorHealth::ArmRefused);
    }
}
