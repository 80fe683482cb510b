//! The bridge and the emulated device in one process on a simulated clock: the hardware path
//! (bytes, wire time, device clock, quantization, noise, watchdogs) run as fast as the CPU
//! allows and repeatably, for tests, the benchmark and the twin comparison.
//!
//! Every 0.1 ms of simulated time the device advances, its finished frames reach the bridge, the
//! controller runs on its own grid from the newest estimate, and the bridge ticks, its frames
//! reaching the device after their wire time. The controller is a closure, so this crate stays
//! free of the control law.

use crate::arming::{DisarmReason, Transition};
use crate::core::{BridgeConfig, BridgeCore, Inputs};
use crate::emulator::{Emulator, EmulatorConfig, Fault};
use crate::host::{LinkEvent, StateEstimate};
use crate::motors::{MotorDriver, SerialMotors};
use twip_shared_types::{StateVector, TimeNs};

/// The loop's tick, ns.
pub const TICK_NS: TimeNs = 100_000;
/// The host clock at the loop's start (away from 0), ns.
pub const T0_NS: TimeNs = 1_000_000_000;

/// One in-process run.
#[derive(Clone, Debug)]
pub struct LoopbackConfig {
    /// The bridge.
    pub bridge: BridgeConfig,
    /// The device.
    pub device: EmulatorConfig,
    /// The controller's period, ns.
    pub control_period_ns: TimeNs,
    /// The motion's length, ns.
    pub duration_ns: TimeNs,
    /// From arming to the motion start, ns.
    pub start_margin_ns: TimeNs,
    /// No command for this long after the start: the controller is silent, ns.
    pub controller_timeout_ns: TimeNs,
    /// Faults to inject, at these instants after the motion start.
    pub faults: Vec<(TimeNs, Fault)>,
    /// Give up if not armed by then (after the loop's start), ns.
    pub arm_timeout_ns: TimeNs,
}

/// What happened.
#[derive(Clone, Debug, Default)]
pub struct LoopbackReport {
    /// The motion start (host ns), if it armed.
    pub start_ns: Option<TimeNs>,
    /// Why and when (ns after the start) it disarmed.
    pub disarmed: Option<(DisarmReason, TimeNs)>,
    /// The device's true state, sampled every control period after the start: (t after start, X).
    pub truth: Vec<(TimeNs, StateVector)>,
    /// Largest |estimate − truth| per state component over the motion.
    pub max_estimate_error: StateVector,
    /// Largest |motor torque| the device applied, N·m.
    pub max_applied_nm: f64,
    /// The device was armed at some point.
    pub device_ever_armed: bool,
    /// The device's applied torques ended at zero, and when they reached it after the disarm
    /// (ns after the disarm).
    pub zero_torque_after_ns: Option<TimeNs>,
    /// Bad frames the bridge counted.
    pub bad_frames: u64,
    /// Bad frames the device counted.
    pub device_bad_frames: u64,
    /// Torque commands the device applied.
    pub device_commands: u64,
    /// The plant fell.
    pub fell: bool,
    /// Per state sample: host time it was published minus the instant it was measured, ns.
    pub sample_age_ns: Vec<TimeNs>,
}

impl LoopbackReport {
    /// max |φ| of the truth.
    pub fn max_abs_phi(&self) -> f64 {
        self.truth.iter().map(|(_, x)| x[0].abs()).fold(0.0, f64::max)
    }

    /// The final x of the truth.
    pub fn final_x(&self) -> f64 {
        self.truth.last().map_or(0.0, |(_, x)| x[2])
    }
}

/// Runs the loop; `controller(sampled_ns, state, now_ns)` returns the torque to command at
/// `now_ns`, or `None` to stay silent (a dead controller).
pub fn run(
    config: &LoopbackConfig,
    controller: impl FnMut(TimeNs, StateVector, TimeNs) -> Option<f64>,
) -> LoopbackReport {
    let mut device = SerialDevice {
        device: Emulator::new(config.device, T0_NS),
        to_device: Vec::with_capacity(1024),
    };
    let motors = SerialMotors::new(config.bridge.link.estimator.wheels);
    let mut bridge = BridgeCore::new(config.bridge, motors, T0_NS);
    let timing = timing_of!(config);
    let (mut report, _) = run_loop(&timing, &config.faults, &mut device, &mut bridge, controller);
    report.device_commands = device.device.counters().torque_applied;
    report
}

/// The serial profile's hardware: the device drives the motors, all on the serial link.
struct SerialDevice {
    device: Emulator,
    to_device: Vec<u8>,
}

impl Hardware<SerialMotors> for SerialDevice {
    type Fault = Fault;

    fn advance(&mut self, now_ns: TimeNs) {
        self.device.advance(now_ns);
    }

    fn device(&self) -> &Emulator {
        &self.device
    }

    fn device_mut(&mut self) -> &mut Emulator {
        &mut self.device
    }

    fn inject(&mut self, fault: Fault) {
        self.device.inject(fault);
    }

    fn tick(&mut self, now_ns: TimeNs, bridge: &mut BridgeCore<SerialMotors>, inputs: &Inputs) -> Option<Transition> {
        self.to_device.clear();
        let transition = bridge.tick(now_ns, inputs, |b| self.to_device.extend_from_slice(b));
        self.device.receive(now_ns, &self.to_device);
        transition
    }

    fn applied_nm(&self) -> [f64; 2] {
        self.device.applied_nm()
    }

    fn armed(&self) -> bool {
        self.device.is_armed()
    }
}

/// The timing of a run, the serial and the CAN loop's alike.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Timing {
    /// The controller's period, ns.
    pub(crate) control_period_ns: TimeNs,
    /// The motion's length, ns.
    pub(crate) duration_ns: TimeNs,
    /// From arming to the motion start, ns.
    pub(crate) start_margin_ns: TimeNs,
    /// No command for this long after the start: the controller is silent, ns.
    pub(crate) controller_timeout_ns: TimeNs,
    /// Give up if not armed by then (after the loop's start), ns.
    pub(crate) arm_timeout_ns: TimeNs,
}

/// The [`Timing`] of a run's configuration (the serial and the CAN one name its fields alike).
macro_rules! timing_of {
    ($config:expr) => {
        $crate::loopback::Timing {
            control_period_ns: $config.control_period_ns,
            duration_ns: $config.duration_ns,
            start_margin_ns: $config.start_margin_ns,
            controller_timeout_ns: $config.controller_timeout_ns,
            arm_timeout_ns: $config.arm_timeout_ns,
        }
    };
}
pub(crate) use timing_of;

/// The emulated hardware one loop drives: the serial device, or the CAN robot (the serial
/// device as IMU, the drives on an emulated bus behind an adapter).
pub(crate) trait Hardware<M: MotorDriver> {
    /// A fault it can be told to have.
    type Fault: Copy;
    /// The plant and the devices advance to `now_ns`.
    fn advance(&mut self, now_ns: TimeNs);
    /// The serial device.
    fn device(&self) -> &Emulator;
    /// The serial device, mutably.
    fn device_mut(&mut self) -> &mut Emulator;
    /// What reached the bridge by `now_ns` besides the serial bytes (CAN frames).
    fn deliver(&mut self, _now_ns: TimeNs, _bridge: &mut BridgeCore<M>) {}
    /// Injects `fault` now.
    fn inject(&mut self, fault: Self::Fault);
    /// One bridge tick through this hardware's transports; what it sends reaches the hardware.
    fn tick(&mut self, now_ns: TimeNs, bridge: &mut BridgeCore<M>, inputs: &Inputs) -> Option<Transition>;
    /// The motor torques applied now, N·m.
    fn applied_nm(&self) -> [f64; 2];
    /// The motors apply commands.
    fn armed(&self) -> bool;
}

/// The one loop of both profiles: every tick `hardware` advances, what it sent reaches
/// `bridge`, `controller` runs on its grid from the motion start, `faults` (after the start)
/// are injected and the bridge ticks. Until 50 ms after the disarm, or the arm timeout. The
/// report and the loop's last instant.
pub(crate) fn run_loop<M: MotorDriver, H: Hardware<M>>(
    timing: &Timing,
    faults: &[(TimeNs, H::Fault)],
    hardware: &mut H,
    bridge: &mut BridgeCore<M>,
    mut controller: impl FnMut(TimeNs, StateVector, TimeNs) -> Option<f64>,
) -> (LoopbackReport, TimeNs) {
    let mut report = LoopbackReport::default();
    let mut newest: Option<StateEstimate> = None;
    let mut last_command_ns: Option<TimeNs> = None;
    let mut faults = faults.to_vec();
    faults.sort_by_key(|f| f.0);
    let mut faults = faults.into_iter().peekable();
    let mut now = T0_NS;
    let mut end_at: Option<TimeNs> = None;
    let mut disarmed_at: Option<TimeNs> = None;
    let mut from_device: Vec<u8> = Vec::with_capacity(1024);
    loop {
        now += TICK_NS;
        hardware.advance(now);
        from_device.clear();
        hardware
            .device_mut()
            .take_output(now, |b| from_device.extend_from_slice(b));
        bridge.receive(now, &from_device, |e| {
            if let LinkEvent::State(s) = e {
                report.sample_age_ns.push(now - s.measured_ns);
                newest = Some(s);
            }
        });
        hardware.deliver(now, bridge);
        let start = bridge.motion_start_ns();
        if let (Some(start), Some(s)) = (start, newest)
            && now >= start
        {
            let truth = hardware.device().state();
            for ((worst, est), real) in report.max_estimate_error.iter_mut().zip(s.state).zip(truth) {
                *worst = worst.max((est - real).abs());
            }
            // The controller, on its grid from the start.
            if (now - start).is_multiple_of(timing.control_period_ns) {
                report.truth.push((now - start, truth));
                if let Some(u) = controller(s.measured_ns, s.state, now) {
                    bridge.command(now, u);
                    last_command_ns = Some(now);
                }
            }
        }
        while let Some(&(at, fault)) = faults.peek() {
            match start {
                Some(s) if now >= s + at => {
                    hardware.inject(fault);
                    faults.next();
                }
                _ => break,
            }
        }
        let controller_alive = match (start, last_command_ns) {
            (None, _) => true,
            (Some(s), None) => now < s + timing.controller_timeout_ns,
            (Some(_), Some(t)) => now - t <= timing.controller_timeout_ns,
        };
        let inputs = Inputs {
            finished: start.is_some_and(|s| now >= s + timing.duration_ns),
            ..Inputs::nominal(controller_alive)
        };
        match hardware.tick(now, bridge, &inputs) {
            Some(Transition::Armed) => {
                let s = now + timing.start_margin_ns;
                bridge.start_motion(s);
                report.start_ns = Some(s);
            }
            Some(Transition::Disarmed(reason)) => {
                // Before the motion start (a fault while arming) this is 0.
                report.disarmed = Some((reason, now.saturating_sub(start.unwrap_or(now))));
                disarmed_at = Some(now);
                end_at = Some(now + 50_000_000);
            }
            None => {}
        }
        let applied = hardware.applied_nm();
        report.max_applied_nm = report.max_applied_nm.max(applied[0].abs()).max(applied[1].abs());
        report.device_ever_armed |= hardware.armed();
        if let Some(at) = disarmed_at
            && report.zero_torque_after_ns.is_none()
            && applied == [0.0; 2]
        {
            report.zero_torque_after_ns = Some(now - at);
        }
        if end_at.is_some_and(|e| now >= e) || (start.is_none() && now - T0_NS > timing.arm_timeout_ns) {
            break;
        }
    }
    report.bad_frames = bridge.link().counters().bad_frames;
    report.device_bad_frames = hardware.device().counters().rx_bad_frames;
    report.fell = hardware.device().plant().fall().is_some();
    (report, now)
}

#[cfg(test)]
mod tests {
    use super::*;
    use twip_plant::{Disturbance, PlantConfig};

    const MS: u64 = 1_000_000;

    fn config(duration_ns: TimeNs) -> LoopbackConfig {
        let plant = PlantConfig {
            disturbance: Disturbance::none(),
            ..PlantConfig::paper()
        };
        LoopbackConfig {
            bridge: BridgeConfig::defaults(&plant),
            device: EmulatorConfig::new(plant),
            control_period_ns: MS,
            duration_ns,
            start_margin_ns: 50 * MS,
            controller_timeout_ns: 50 * MS,
            faults: Vec::new(),
            arm_timeout_ns: 5_000 * MS,
        }
    }

    /// A plain state feedback that holds the paper's TWIP upright over these short runs (B₂ < 0:
    /// a positive torque tilts φ back), so the fault tests need no controller design.
    fn pd(_: TimeNs, x: StateVector, _: TimeNs) -> Option<f64> {
        Some(200.0 * x[0] + 60.0 * x[1] + 2.0 * x[2] + 4.0 * x[3])
    }

    #[test]
    fn it_arms_after_the_hold_and_finishes_cleanly() {
        let r = run(&config(300 * MS), pd);
        let start = r.start_ns.unwrap();
        // Armed after the 0.5 s hold, give or take the clock sync and a tick.
        assert!(
            start - T0_NS >= 550 * MS && start - T0_NS < 800 * MS,
            "{}",
            start - T0_NS
        );
        assert_eq!(r.disarmed.map(|d| d.0), Some(DisarmReason::Finished));
        assert!(r.device_ever_armed);
        assert!(r.zero_torque_after_ns.is_some());
        assert_eq!(r.bad_frames, 0);
        assert!(!r.fell);
        // The estimate tracks the truth: φ to noise and bias level, x to an encoder count.
        assert!(r.max_estimate_error[0] < 2e-3, "{:?}", r.max_estimate_error);
        // The state is stamped with the instant it was measured: its age is the wire time of an
        // IMU and a wheel frame (~0.7 ms) plus a tick, never negative, never tens of ms.
        let mean_age = r.sample_age_ns.iter().sum::<u64>() as f64 / r.sample_age_ns.len() as f64;
        assert!((300_000.0..1_500_000.0).contains(&mean_age), "{mean_age}");
    }

    #[test]
    fn a_dropped_link_disarms_within_50_ms() {
        let mut c = config(2_000 * MS);
        c.faults = vec![(200 * MS, Fault::LinkDrop)];
        let r = run(&c, pd);
        let (reason, at) = r.disarmed.unwrap();
        assert_eq!(reason, DisarmReason::DeviceSilence);
        assert!((200 * MS + 1..=250 * MS).contains(&at), "{at}");
        // The device itself stops on its watchdog: its commands stopped with the link.
        assert!(
            r.zero_torque_after_ns.is_some_and(|z| z <= 50 * MS),
            "{:?}",
            r.zero_torque_after_ns
        );
    }

    #[test]
    fn corrupted_bytes_are_counted_and_not_applied() {
        let mut c = config(400 * MS);
        c.faults = vec![(100 * MS, Fault::Corrupt { frames: 5 })];
        let r = run(&c, pd);
        // Five frames each way were broken: both ends count them, the run goes on (below the
        // burst limit) and finishes.
        assert_eq!(r.bad_frames, 5);
        assert_eq!(r.device_bad_frames, 5);
        assert_eq!(r.disarmed.map(|d| d.0), Some(DisarmReason::Finished));
    }

    #[test]
    fn a_burst_of_bad_frames_disarms() {
        let mut c = config(1_000 * MS);
        c.faults = vec![(100 * MS, Fault::Corrupt { frames: 40 })];
        let r = run(&c, pd);
        assert_eq!(r.disarmed.map(|d| d.0), Some(DisarmReason::BadFrameBurst));
    }

    #[test]
    fn a_device_fault_disarms() {
        let mut c = config(1_000 * MS);
        c.faults = vec![(100 * MS, Fault::Driver)];
        let r = run(&c, pd);
        let (reason, at) = r.disarmed.unwrap();
        assert_eq!(reason, DisarmReason::DeviceFault);
        assert!((100 * MS..110 * MS).contains(&at), "{at}");
    }

    #[test]
    fn a_dead_controller_means_zero_torque_at_the_device_within_the_timeout() {
        let mut calls = 0;
        let r = run(&config(2_000 * MS), |s, x, n| {
            calls += 1;
            if calls > 200 { None } else { pd(s, x, n) }
        });
        let (reason, at) = r.disarmed.unwrap();
        assert_eq!(reason, DisarmReason::ControllerSilence);
        // Silent after its 200th command (~199 ms); the timeout is 50 ms.
        assert!((245 * MS + 1..=255 * MS).contains(&at), "{at}");
        assert!(
            r.zero_torque_after_ns.is_some_and(|z| z <= 5 * MS),
            "{:?}",
            r.zero_torque_after_ns
        );
    }

    #[test]
    fn a_dry_run_moves_nothing() {
        let mut c = config(300 * MS);
        c.bridge.link.arming.dry_run = true;
        let r = run(&c, |_, _, _| Some(5.0));
        assert!(r.start_ns.is_some());
        assert!(!r.device_ever_armed);
        assert_eq!(r.max_applied_nm, 0.0);
        assert_eq!(r.device_commands, 0);
        assert!(r.truth.iter().all(|(_, x)| x.iter().all(|v| v.abs() < 1e-9)));
    }

    #[test]
    fn a_device_whose_watchdog_is_too_short_is_refused_by_its_hello() {
        // The device accepts watchdogs up to 20 ms; the bridge asks for 50 ms: refused before
        // an Arm is sent, naming both.
        let mut c = config(1_000 * MS);
        c.device.max_watchdog_ms = 20;
        let r = run(&c, pd);
        let (reason, at) = r.disarmed.unwrap();
        assert_eq!(reason, DisarmReason::HelloMismatch);
        assert!(!r.device_ever_armed);
        assert_eq!(at, 0); // before the motion started
        assert!(r.zero_torque_after_ns.is_some());
    }

    #[test]
    fn not_configured_to_arm_it_runs_the_motion_and_never_arms_the_device() {
        let mut c = config(300 * MS);
        c.bridge.link.arming.enabled = false;
        c.arm_timeout_ns = 1_500 * MS;
        let r = run(&c, |_, _, _| Some(5.0));
        assert_eq!(r.disarmed.map(|d| d.0), Some(DisarmReason::Finished));
        assert!(r.start_ns.is_some() && !r.device_ever_armed);
        assert_eq!((r.device_commands, r.max_applied_nm), (0, 0.0));
    }
}
