//! The CAN profile in one process on a simulated clock: the bridge with a CAN motor driver, the
//! SLCAN line codec on the host's side, and the [`CanEmulator`] (IMU on the serial link, drives
//! on the emulated bus behind an SLCAN adapter), for tests and the benchmark. Like
//! [`crate::loopback`], every 0.1 ms of simulated time the robot advances, what it sent reaches
//! the bridge, the controller runs on its grid, and the bridge ticks.

use super::bus::{CanEmulator, CanEmulatorConfig, CanFault};
use super::slcan::{self, AdapterHealth, MAX_LINE, Reply, SlcanDecoder};
use super::{CanFrame, EmulatedDrive};
use crate::arming::{DisarmReason, Transition};
use crate::core::{BridgeConfig, BridgeCore, Inputs};
use crate::host::{LinkEvent, StateEstimate};
use crate::loopback::{LoopbackReport, T0_NS, TICK_NS};
use crate::motors::MotorDriver;
use twip_shared_types::TimeNs;

/// One in-process run of the CAN profile.
#[derive(Clone, Debug)]
pub struct CanLoopbackConfig {
    /// The bridge.
    pub bridge: BridgeConfig,
    /// The robot.
    pub robot: CanEmulatorConfig,
    /// The controller's period, ns.
    pub control_period_ns: TimeNs,
    /// The motion's length, ns.
    pub duration_ns: TimeNs,
    /// From arming to the motion start, ns.
    pub start_margin_ns: TimeNs,
    /// No command for this long after the start: the controller is silent, ns.
    pub controller_timeout_ns: TimeNs,
    /// Faults to inject, at these instants after the motion start.
    pub faults: Vec<(TimeNs, CanFault)>,
    /// Give up if not armed by then (after the loop's start), ns.
    pub arm_timeout_ns: TimeNs,
}

/// What the CAN run adds to the serial run's report.
#[derive(Clone, Debug, Default)]
pub struct CanLoopbackReport {
    /// The common part (truth, disarm, zero torque at the drives).
    pub run: LoopbackReport,
    /// The adapter's counters as the host saw them.
    pub adapter: AdapterHealth,
    /// CAN frames the host sent.
    pub frames_sent: u64,
    /// Per acting command: its instant of acting (when its frames were handed to the adapter)
    /// to the end of the last of its frames on the wire, ns.
    pub command_on_wire_ns: Vec<TimeNs>,
    /// Bus time used per second of run, 0..1.
    pub bus_load: f64,
    /// The drives' health at the end, as the driver saw it.
    pub final_health: Option<crate::motors::MotorHealth>,
    /// The arming state at the end.
    pub final_arm_state: Option<crate::arming::ArmState>,
    /// What the driver said about the fault, if `describe` was given one to ask.
    pub fault_text: Option<String>,
}

/// Runs the loop with `motors` (the host driver) and `drives` (the emulated ones, left and
/// right); `controller(sampled_ns, state, now_ns)` returns the torque, or `None` (silent).
pub fn run<M: MotorDriver>(
    config: &CanLoopbackConfig,
    motors: M,
    drives: Vec<Box<dyn EmulatedDrive + Send>>,
    controller: impl FnMut(TimeNs, twip_shared_types::StateVector, TimeNs) -> Option<f64>,
) -> CanLoopbackReport {
    run_described(config, motors, drives, controller, |_| None)
}

/// [`run`], with `describe` asked for the driver's fault text at the end.
pub fn run_described<M: MotorDriver>(
    config: &CanLoopbackConfig,
    motors: M,
    drives: Vec<Box<dyn EmulatedDrive + Send>>,
    mut controller: impl FnMut(TimeNs, twip_shared_types::StateVector, TimeNs) -> Option<f64>,
    describe: impl Fn(&M) -> Option<String>,
) -> CanLoopbackReport {
    let mut out = CanLoopbackReport::default();
    let report = &mut out.run;
    let mut robot = CanEmulator::new(config.robot, drives, T0_NS);
    let mut bridge = BridgeCore::new(config.bridge, motors, T0_NS);
    let mut decoder = SlcanDecoder::new();
    let mut health = AdapterHealth::default();
    // The adapter's start-up, as the shell does it.
    let mut line = [0u8; MAX_LINE];
    let digit = config.robot.dialect.setup_digit(config.robot.bit_rate).unwrap_or(b'8') - b'0';
    for c in [
        slcan::Command::Close,
        slcan::Command::Setup(digit),
        slcan::Command::Open,
    ] {
        let n = slcan::encode_command(c, &mut line);
        robot.receive_slcan(T0_NS, &line[..n]);
    }
    // The start-up's replies (a BEL to `C` on a closed channel is normal) are not the run's.
    robot.take_slcan(T0_NS + config.robot.usb_latency_ns * 2, |b| decoder.push(b, |_| {}));
    let mut newest: Option<StateEstimate> = None;
    let mut last_command_ns: Option<TimeNs> = None;
    let mut faults = config.faults.clone();
    faults.sort_by_key(|f| f.0);
    let mut faults = faults.into_iter().peekable();
    let mut now = T0_NS;
    let mut end_at: Option<TimeNs> = None;
    let mut disarmed_at: Option<TimeNs> = None;
    let mut from_device: Vec<u8> = Vec::with_capacity(1024);
    let mut to_device: Vec<u8> = Vec::with_capacity(1024);
    let mut from_adapter: Vec<u8> = Vec::with_capacity(1024);
    let mut to_adapter: Vec<u8> = Vec::with_capacity(1024);
    let mut heard: Vec<CanFrame> = Vec::with_capacity(64);
    let mut last_acting = None;
    let mut acting_wire: Option<(TimeNs, u64)> = None; // (acted at, host frames by then)
    loop {
        now += TICK_NS;
        robot.advance(now);
        from_device.clear();
        robot
            .serial_mut()
            .take_output(now, |b| from_device.extend_from_slice(b));
        bridge.receive(now, &from_device, |e| {
            if let LinkEvent::State(s) = e {
                report.sample_age_ns.push(now - s.measured_ns);
                newest = Some(s);
            }
        });
        from_adapter.clear();
        robot.take_slcan(now, |b| from_adapter.extend_from_slice(b));
        heard.clear();
        decoder.push(&from_adapter, |r| {
            health.note(&r);
            if let Reply::Frame(f, _) = r {
                heard.push(f);
            }
        });
        for f in &heard {
            bridge.receive_can(now, f, |_| {});
        }
        let start = bridge.motion_start_ns();
        if let (Some(start), Some(s)) = (start, newest)
            && now >= start
        {
            let truth = robot.serial().state();
            for ((worst, est), real) in report.max_estimate_error.iter_mut().zip(s.state).zip(truth) {
                *worst = worst.max((est - real).abs());
            }
        }
        if let (Some(start), Some(s)) = (start, newest)
            && now >= start
            && (now - start).is_multiple_of(config.control_period_ns)
        {
            report.truth.push((now - start, robot.serial().state()));
            if let Some(u) = controller(s.measured_ns, s.state, now) {
                bridge.command(now, u);
                last_command_ns = Some(now);
            }
        }
        while let Some(&(at, fault)) = faults.peek() {
            match start {
                Some(s) if now >= s + at => {
                    robot.inject(fault);
                    faults.next();
                }
                _ => break,
            }
        }
        let controller_alive = match (start, last_command_ns) {
            (None, _) => true,
            (Some(s), None) => now < s + config.controller_timeout_ns,
            (Some(_), Some(t)) => now - t <= config.controller_timeout_ns,
        };
        let inputs = Inputs {
            finished: start.is_some_and(|s| now >= s + config.duration_ns),
            ..Inputs::nominal(controller_alive)
        };
        // The adapter refusing frames (bus-off) is a fault of its own: disarm.
        let mut transition = None;
        if health.bus_off() {
            transition = bridge.link_mut().trip(now, DisarmReason::BusOff);
        }
        to_device.clear();
        to_adapter.clear();
        let mut frames = 0u64;
        let t = bridge.tick_can(
            now,
            &inputs,
            |b| to_device.extend_from_slice(b),
            |f| {
                let n = slcan::encode_frame(f, None, &mut line);
                to_adapter.extend_from_slice(&line[..n]);
                frames += 1;
            },
        );
        transition = transition.or(t);
        out.frames_sent += frames;
        robot.serial_mut().receive(now, &to_device);
        robot.receive_slcan(now, &to_adapter);
        // A new command acting: follow its frames to the end of the last one on the wire.
        let issued = bridge.acting_issued_ns();
        if issued.is_some() && issued != last_acting && frames > 0 {
            last_acting = issued;
            acting_wire = Some((now, robot.bus().counters().from_host));
        }
        if let Some((acted, sent)) = acting_wire
            && robot.bus().host_frames_delivered() >= sent
        {
            out.command_on_wire_ns
                .push(robot.bus().last_host_frame_end_ns().saturating_sub(acted));
            acting_wire = None;
        }
        match transition {
            Some(Transition::Armed) => {
                let s = now + config.start_margin_ns;
                bridge.start_motion(s);
                report.start_ns = Some(s);
            }
            Some(Transition::Disarmed(reason)) => {
                report.disarmed = Some((reason, now.saturating_sub(start.unwrap_or(now))));
                disarmed_at = Some(now);
                end_at = Some(now + 50_000_000);
            }
            None => {}
        }
        let applied = robot.applied_nm();
        report.max_applied_nm = report.max_applied_nm.max(applied[0].abs()).max(applied[1].abs());
        report.device_ever_armed |= applied != [0.0; 2];
        if let Some(at) = disarmed_at
            && report.zero_torque_after_ns.is_none()
            && applied == [0.0; 2]
        {
            report.zero_torque_after_ns = Some(now - at);
        }
        if end_at.is_some_and(|e| now >= e) || (start.is_none() && now - T0_NS > config.arm_timeout_ns) {
            break;
        }
    }
    report.bad_frames = bridge.link().counters().bad_frames;
    report.device_bad_frames = robot.serial().counters().rx_bad_frames;
    report.fell = robot.serial().plant().fall().is_some();
    out.adapter = health;
    out.final_health = Some(bridge.link().motors().health());
    out.final_arm_state = Some(bridge.link().arm_state());
    out.fault_text = describe(bridge.link().motors());
    out.bus_load = robot.bus().counters().busy_ns as f64 / (now - T0_NS) as f64;
    out
}
