//! The bridge's one step function, shared by the real-time process and the in-process loop.
//!
//! [`BridgeCore`] puts the rig's own injections on top of the hardware: a controller command
//! stamped t is held in the plant's [`DelayLine`] and reaches the motors at t + τ
//! (`plant.input_delay_s`), plus the matched disturbances (the torque bias and the paper's ω(t)
//! projected on B, [`crate::matched`]). A torque frame goes out when a new command starts to act,
//! and at least every `keepalive_ns` while armed, which feeds the device watchdog.

use crate::arming::Transition;
use crate::can::CanFrame;
use crate::host::{Control, HostLink, LinkConfig, LinkEvent};
use crate::matched::matched_torque_nm;
use crate::motors::MotorDriver;
use twip_plant::{DelayLine, Disturbance};
use twip_shared_types::{ModelParams, TimeNs, ns_to_seconds};

/// What the bridge injects and how often it commands.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BridgeConfig {
    /// The link to the device.
    pub link: LinkConfig,
    /// The model, for the matched projection of ω(t).
    pub params: ModelParams,
    /// The disturbances to inject as torque.
    pub disturbance: Disturbance,
    /// τ injected on top of the hardware's latency, ns.
    pub input_delay_ns: TimeNs,
    /// A torque frame at least this often while armed, ns (the control period).
    pub keepalive_ns: TimeNs,
}

/// The shell's view of the world each tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Inputs {
    /// The controller is alive (heartbeat before the start, commands after).
    pub controller_alive: bool,
    /// A stop was requested.
    pub stop: bool,
    /// The launcher is alive.
    pub launcher_alive: bool,
    /// The run's duration is over.
    pub finished: bool,
    /// The shell hit an error.
    pub error: bool,
}

impl Inputs {
    /// All well.
    pub fn nominal(controller_alive: bool) -> Self {
        Self {
            controller_alive,
            stop: false,
            launcher_alive: true,
            finished: false,
            error: false,
        }
    }
}

/// The bridge: a [`HostLink`] with the injected delay and disturbances.
#[derive(Clone, Debug)]
pub struct BridgeCore<M> {
    config: BridgeConfig,
    link: HostLink<M>,
    delay: DelayLine,
    motion_start_ns: Option<TimeNs>,
    last_sent_issued: Option<TimeNs>,
    last_sent_ns: TimeNs,
    last_total_nm: f64,
}

impl<M: MotorDriver> BridgeCore<M> {
    /// A bridge created at `now_ns`.
    pub fn new(config: BridgeConfig, motors: M, now_ns: TimeNs) -> Self {
        Self {
            link: HostLink::new(config.link, motors, now_ns),
            delay: DelayLine::new(config.input_delay_ns, 64),
            motion_start_ns: None,
            last_sent_issued: None,
            last_sent_ns: 0,
            last_total_nm: 0.0,
            config,
        }
    }

    /// The link.
    pub fn link(&self) -> &HostLink<M> {
        &self.link
    }

    /// The link, mutably (to trip it from an error path).
    pub fn link_mut(&mut self) -> &mut HostLink<M> {
        &mut self.link
    }

    /// The motion's t = 0, once set.
    pub fn motion_start_ns(&self) -> Option<TimeNs> {
        self.motion_start_ns
    }

    /// The total wheel torque commanded at the last tick (delayed command plus disturbances,
    /// before the motor mapping), N·m.
    pub fn last_total_nm(&self) -> f64 {
        self.last_total_nm
    }

    /// Sets the motion start (after arming) and makes the position there x = 0.
    pub fn start_motion(&mut self, start_ns: TimeNs) {
        self.motion_start_ns = Some(start_ns);
        self.link.set_origin();
    }

    /// Queues a controller command stamped `issued_ns`; false if rejected (non-finite, before
    /// the motion start, or older than the last).
    pub fn command(&mut self, issued_ns: TimeNs, torque_nm: f64) -> bool {
        if !torque_nm.is_finite() || self.motion_start_ns.is_none_or(|s| issued_ns < s) {
            return false;
        }
        self.delay.push(issued_ns, torque_nm)
    }

    /// The stamp of the command acting since the last tick.
    pub fn acting_issued_ns(&self) -> Option<TimeNs> {
        self.delay.acting_issued_ns()
    }

    /// When the next queued command starts to act.
    pub fn next_acting_ns(&self) -> Option<TimeNs> {
        self.delay.next_acting_ns()
    }

    /// Decodes received bytes (see [`HostLink::receive`]).
    pub fn receive(&mut self, now_ns: TimeNs, bytes: &[u8], each: impl FnMut(LinkEvent)) {
        self.link.receive(now_ns, bytes, each);
    }

    /// A CAN frame heard at `now_ns` (see [`HostLink::receive_can`]).
    pub fn receive_can(&mut self, now_ns: TimeNs, frame: &CanFrame, each: impl FnMut(LinkEvent)) {
        self.link.receive_can(now_ns, frame, each);
    }

    /// One tick at `now_ns`: the acting command plus disturbances, the safety checks, arming,
    /// and the frames to send.
    pub fn tick(&mut self, now_ns: TimeNs, inputs: &Inputs, send: impl FnMut(&[u8])) -> Option<Transition> {
        self.tick_can(now_ns, inputs, send, |_| {})
    }

    /// [`Self::tick`] with the motor driver's CAN frames handed to `send_can` (the CAN profile).
    pub fn tick_can(
        &mut self,
        now_ns: TimeNs,
        inputs: &Inputs,
        send: impl FnMut(&[u8]),
        send_can: impl FnMut(&CanFrame),
    ) -> Option<Transition> {
        let acting = self.delay.acting_at(now_ns);
        let issued = self.delay.acting_issued_ns();
        let disturbance = match (self.motion_start_ns, self.link.state()) {
            (Some(start), Some(x)) if now_ns >= start => matched_torque_nm(
                &self.config.params,
                &self.config.disturbance,
                ns_to_seconds(now_ns - start),
                &x,
            ),
            _ => 0.0,
        };
        let total = acting + disturbance;
        let due = issued != self.last_sent_issued || now_ns >= self.last_sent_ns + self.config.keepalive_ns;
        let control = Control {
            controller_alive: inputs.controller_alive,
            torque_nm: total,
            stop: inputs.stop,
            launcher_alive: inputs.launcher_alive,
            finished: inputs.finished,
            error: inputs.error,
            command_due: due,
        };
        let transition = self.link.poll_can(now_ns, &control, send, send_can);
        if due {
            self.last_sent_issued = issued;
            self.last_sent_ns = now_ns;
            self.last_total_nm = total;
        }
        transition
    }
}

impl BridgeConfig {
    /// The defaults of `[plant.hardware]` for a rig whose plant is `plant`: direct drive, a
    /// 14-bit encoder, the IMU upright on y, a 50 ms device watchdog, 921 600 baud.
    pub fn defaults(plant: &twip_plant::PlantConfig) -> Self {
        use crate::arming::ArmConfig;
        use crate::estimator::{EstimatorConfig, ImuMounting, WheelGeometry};
        use crate::plausibility::{Limits, WheelLimits};
        use crate::torque::TorqueMapConfig;
        let per_motor = plant.torque_limit_nm / 2.0;
        let stale_timeout_ns = 20_000_000;
        Self {
            link: LinkConfig {
                estimator: EstimatorConfig {
                    imu: ImuMounting::default(),
                    wheels: WheelGeometry {
                        wheel_radius_m: plant.params.wheel_radius_m,
                        gear_ratio: 1.0,
                        counts_per_rev: 16_384,
                        direction: [1.0, 1.0],
                    },
                    filter_time_constant_s: 0.5,
                    use_fused_pitch: true,
                },
                torque: TorqueMapConfig {
                    gear_ratio: 1.0,
                    direction: [1.0, 1.0],
                    limit_nm: [per_motor; 2],
                    slew_nm_per_s: 10_000.0,
                },
                arming: ArmConfig {
                    enabled: true,
                    dry_run: false,
                    arm_angle_rad: 0.05,
                    arm_hold_ns: 500_000_000,
                    fall_angle_rad: plant.fall_angle_rad,
                },
                watchdog_ms: 50,
                device_timeout_ns: 20_000_000,
                stale_timeout_ns,
                max_bad_frames: 10,
                bad_frame_window_ns: 100_000_000,
                arm_ack_timeout_ns: 100_000_000,
                baud: 921_600,
                // Direct drive: the motor's torque limit is the wheel's.
                limits: Limits::new(WheelLimits::for_rig(&plant.params, per_motor, None), stale_timeout_ns),
                max_bad_samples: 10,
            },
            params: plant.params,
            disturbance: plant.disturbance,
            input_delay_ns: plant.input_delay_ns,
            keepalive_ns: 1_000_000,
        }
    }
}
