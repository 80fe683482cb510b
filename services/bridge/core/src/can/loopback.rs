//! The CAN profile in one process on a simulated clock: the bridge with a CAN motor driver, the
//! adapter's line codec on the host's side (SLCAN, or fdcanusb for CAN-FD), and the
//! [`CanEmulator`] (IMU on the serial link, drives on the emulated bus behind that adapter), for
//! tests and the benchmark. The loop is
//! [`crate::loopback`]'s with this robot as its hardware: every 0.1 ms of simulated time the
//! robot advances, what it sent reaches the bridge, the controller runs on its grid, and the
//! bridge ticks.

use super::bus::{AdapterKind, CanEmulator, CanEmulatorConfig, CanFault};
use super::fdcanusb::{self, AdapterCounts, AdapterLine, LineDecoder};
use super::slcan::{self, AdapterHealth, MAX_LINE, Reply, SlcanDecoder};
use super::{CanFrame, EmulatedDrive};
use crate::arming::{DisarmReason, Transition};
use crate::core::{BridgeConfig, BridgeCore, Inputs};
use crate::emulator::Emulator;
use crate::loopback::{Hardware, LoopbackReport, T0_NS, run_loop, timing_of};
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
    /// The SLCAN adapter's counters as the host saw them.
    pub adapter: AdapterHealth,
    /// The fdcanusb's lines as the host counted them.
    pub fdcanusb: AdapterCounts,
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
    controller: impl FnMut(TimeNs, twip_shared_types::StateVector, TimeNs) -> Option<f64>,
    describe: impl Fn(&M) -> Option<String>,
) -> CanLoopbackReport {
    let mut robot = CanRobot::new(config, drives);
    let mut bridge = BridgeCore::new(config.bridge, motors, T0_NS);
    let timing = timing_of!(config);
    let (run, end) = run_loop(&timing, &config.faults, &mut robot, &mut bridge, controller);
    CanLoopbackReport {
        run,
        adapter: robot.health,
        fdcanusb: robot.fd_counts,
        frames_sent: robot.frames_sent,
        command_on_wire_ns: robot.command_on_wire_ns,
        bus_load: robot.robot.bus().counters().busy_ns as f64 / (end - T0_NS) as f64,
        final_health: Some(bridge.link().motors().health()),
        final_arm_state: Some(bridge.link().arm_state()),
        fault_text: describe(bridge.link().motors()),
    }
}

/// The CAN profile's hardware as the host reaches it: the robot, and the host's side of the
/// adapter (its line codec, its health, the commands' frames followed onto the wire).
struct CanRobot {
    robot: CanEmulator,
    decoder: SlcanDecoder,
    health: AdapterHealth,
    fd_decoder: LineDecoder,
    fd_counts: AdapterCounts,
    kind: AdapterKind,
    line: [u8; MAX_LINE],
    fd_line: [u8; fdcanusb::MAX_LINE],
    to_device: Vec<u8>,
    from_adapter: Vec<u8>,
    to_adapter: Vec<u8>,
    heard: Vec<CanFrame>,
    frames_sent: u64,
    last_acting: Option<TimeNs>,
    /// (acted at, host frames by then).
    acting_wire: Option<(TimeNs, u64)>,
    command_on_wire_ns: Vec<TimeNs>,
}

impl CanRobot {
    /// The robot of `config` with its adapter started as the shell does it.
    fn new(config: &CanLoopbackConfig, drives: Vec<Box<dyn EmulatedDrive + Send>>) -> Self {
        let mut robot = CanEmulator::new(config.robot, drives, T0_NS);
        let mut decoder = SlcanDecoder::new();
        let mut line = [0u8; MAX_LINE];
        let digit = config.robot.dialect.setup_digit(config.robot.bit_rate).unwrap_or(b'8') - b'0';
        let kind = config.robot.adapter;
        // An SLCAN adapter is set up and opened; an fdcanusb is open from power-up.
        let setup = [
            slcan::Command::Close,
            slcan::Command::Setup(digit),
            slcan::Command::Open,
        ];
        for c in setup.into_iter().filter(|_| kind == AdapterKind::Slcan) {
            let n = slcan::encode_command(c, &mut line);
            robot.receive_adapter(T0_NS, &line[..n]);
        }
        // The start-up's replies (a BEL to `C` on a closed channel is normal) are not the run's.
        robot.take_adapter(T0_NS + config.robot.usb_latency_ns * 2, |b| decoder.push(b, |_| {}));
        Self {
            robot,
            decoder,
            health: AdapterHealth::default(),
            fd_decoder: LineDecoder::new(),
            fd_counts: AdapterCounts::default(),
            kind,
            line,
            fd_line: [0; fdcanusb::MAX_LINE],
            to_device: Vec::with_capacity(1024),
            from_adapter: Vec::with_capacity(1024),
            to_adapter: Vec::with_capacity(1024),
            heard: Vec::with_capacity(64),
            frames_sent: 0,
            last_acting: None,
            acting_wire: None,
            command_on_wire_ns: Vec::new(),
        }
    }

    /// A new command acting: follow its frames to the end of the last one on the wire.
    fn follow_acting(&mut self, issued: Option<TimeNs>, now_ns: TimeNs, frames: u64) {
        let bus = self.robot.bus();
        if issued.is_some() && issued != self.last_acting && frames > 0 {
            self.last_acting = issued;
            self.acting_wire = Some((now_ns, bus.counters().from_host));
        }
        if let Some((acted, sent)) = self.acting_wire
            && bus.host_frames_delivered() >= sent
        {
            self.command_on_wire_ns
                .push(bus.last_host_frame_end_ns().saturating_sub(acted));
            self.acting_wire = None;
        }
    }
}

impl<M: MotorDriver> Hardware<M> for CanRobot {
    type Fault = CanFault;

    fn advance(&mut self, now_ns: TimeNs) {
        self.robot.advance(now_ns);
    }

    fn device(&self) -> &Emulator {
        self.robot.serial()
    }

    fn device_mut(&mut self) -> &mut Emulator {
        self.robot.serial_mut()
    }

    /// The frames the adapter passed on.
    fn deliver(&mut self, now_ns: TimeNs, bridge: &mut BridgeCore<M>) {
        self.from_adapter.clear();
        self.robot
            .take_adapter(now_ns, |b| self.from_adapter.extend_from_slice(b));
        self.heard.clear();
        let (health, heard) = (&mut self.health, &mut self.heard);
        match self.kind {
            AdapterKind::Slcan => self.decoder.push(&self.from_adapter, |r| {
                health.note(&r);
                if let Reply::Frame(f, _) = r {
                    heard.push(f);
                }
            }),
            AdapterKind::Fdcanusb => {
                let counts = &mut self.fd_counts;
                self.fd_decoder.push(&self.from_adapter, |line| {
                    let l = fdcanusb::parse_adapter_line(line);
                    counts.note(&l);
                    if let AdapterLine::Rcv(f) = l {
                        heard.push(f);
                    }
                });
            }
        }
        for f in &self.heard {
            bridge.receive_can(now_ns, f, |_| {});
        }
    }

    fn inject(&mut self, fault: CanFault) {
        self.robot.inject(fault);
    }

    /// The adapter refusing frames (bus-off; an fdcanusb's `ERR`) is a fault of its own: disarm.
    fn tick(&mut self, now_ns: TimeNs, bridge: &mut BridgeCore<M>, inputs: &Inputs) -> Option<Transition> {
        let mut transition = None;
        if self.health.bus_off() || self.fd_counts.err > 0 {
            transition = bridge.link_mut().trip(now_ns, DisarmReason::BusOff);
        }
        self.to_device.clear();
        self.to_adapter.clear();
        let mut frames = 0u64;
        let (line, fd_line, kind) = (&mut self.line, &mut self.fd_line, self.kind);
        let (to_device, to_adapter) = (&mut self.to_device, &mut self.to_adapter);
        let t = bridge.tick_can(
            now_ns,
            inputs,
            |b| to_device.extend_from_slice(b),
            |f| {
                match kind {
                    AdapterKind::Slcan => {
                        let n = slcan::encode_frame(f, None, line);
                        to_adapter.extend_from_slice(&line[..n]);
                    }
                    AdapterKind::Fdcanusb => {
                        let n = fdcanusb::encode_send(f, fd_line);
                        to_adapter.extend_from_slice(&fd_line[..n]);
                    }
                }
                frames += 1;
            },
        );
        self.frames_sent += frames;
        self.robot.serial_mut().receive(now_ns, &self.to_device);
        self.robot.receive_adapter(now_ns, &self.to_adapter);
        self.follow_acting(bridge.acting_issued_ns(), now_ns, frames);
        transition.or(t)
    }

    fn applied_nm(&self) -> [f64; 2] {
        self.robot.applied_nm()
    }

    /// Torque at a drive.
    fn armed(&self) -> bool {
        self.robot.applied_nm() != [0.0; 2]
    }
}
