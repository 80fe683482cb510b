//! The emulated CAN bus and the robot of the CAN profile behind an SLCAN adapter.
//!
//! [`EmulatedBus`]: the drives ([`EmulatedDrive`], one per wheel) and the adapter share one
//! bus. Each frame occupies the bus for its worst-case wire time at the bit rate
//! ([`frame_time_ns`]); when the bus falls idle the pending frame with the lowest identifier wins
//! the arbitration (ISO 11898-1), and at its end every other node sees it. Faults on request: a
//! drive's own ([`DriveFault`]), and bus-off of the adapter's controller (it refuses frames
//! from the host and passes none to it).
//!
//! [`CanEmulator`]: the whole robot of the CAN profile — the serial device as IMU only
//! ([`Emulator`] with `imu_only`), the bus with its drives, and the host's adapter (SLCAN, or an
//! fdcanusb for CAN-FD: [`AdapterKind`]) — driven by one plant: every plant step the bus runs to the step's instant, the drives' shaft torques
//! drive the plant, and the plant's wheels are the drives' shaft truth.

use super::fdcanusb::{self, HostLine, LineDecoder};
use super::slcan::{self, Dialect, HostRequest, ReplyStyle, STATUS_BUS_ERROR, SlcanAdapter, encode_frame};
use super::{CanFrame, DriveFault, EmulatedDrive, Frame, ShaftTruth, frame_time_fd_ns};
use crate::emulator::{Emulator, EmulatorConfig};
use std::collections::VecDeque;
use twip_shared_types::TimeNs;

/// Who put a frame on the bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Node {
    /// The host, through the adapter.
    Host,
    /// Drive `k` (wheel order).
    Drive(usize),
}

#[derive(Clone, Copy, Debug)]
struct Pending {
    ready_ns: TimeNs,
    seq: u64,
    from: Node,
    frame: CanFrame,
}

/// Counters of the bus.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BusCounters {
    /// Frames the host put on the bus.
    pub from_host: u64,
    /// Frames the drives put on the bus.
    pub from_drives: u64,
    /// Frames refused to the host (adapter bus-off).
    pub refused: u64,
    /// Bus time taken by frames, ns.
    pub busy_ns: u64,
}

/// One CAN bus with the drives on it and the host's adapter.
pub struct EmulatedBus {
    bit_rate: u32,
    data_rate: u32,
    drives: Vec<Box<dyn EmulatedDrive + Send>>,
    pending: Vec<Pending>,
    in_flight: Option<(TimeNs, Pending)>,
    busy_until_ns: TimeNs,
    to_host: VecDeque<(TimeNs, CanFrame)>,
    seq: u64,
    bus_off: bool,
    counters: BusCounters,
    emitted: Vec<CanFrame>,
    host_delivered: u64,
    last_host_end_ns: TimeNs,
    wire_log: Option<Vec<(TimeNs, u32)>>,
}

impl std::fmt::Debug for EmulatedBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EmulatedBus")
            .field("bit_rate", &self.bit_rate)
            .field("drives", &self.drives.len())
            .field("bus_off", &self.bus_off)
            .field("counters", &self.counters)
            .finish()
    }
}

impl EmulatedBus {
    /// A bus at `bit_rate` bit/s with `drives` on it (index = wheel: left, right); a CAN-FD
    /// frame's data phase at the same rate until [`Self::set_data_rate`].
    pub fn new(bit_rate: u32, drives: Vec<Box<dyn EmulatedDrive + Send>>) -> Self {
        Self {
            bit_rate: bit_rate.max(1),
            data_rate: bit_rate.max(1),
            drives,
            pending: Vec::with_capacity(64),
            in_flight: None,
            busy_until_ns: 0,
            to_host: VecDeque::with_capacity(64),
            seq: 0,
            bus_off: false,
            counters: BusCounters::default(),
            emitted: Vec::with_capacity(16),
            host_delivered: 0,
            last_host_end_ns: 0,
            wire_log: None,
        }
    }

    /// The bit rate, bit/s.
    pub fn bit_rate(&self) -> u32 {
        self.bit_rate
    }

    /// CAN-FD frames with bit-rate switching send their data phase at `rate` bit/s.
    pub fn set_data_rate(&mut self, rate: u32) {
        self.data_rate = rate.max(1);
    }

    /// The counters.
    pub fn counters(&self) -> BusCounters {
        self.counters
    }

    /// The adapter's controller is off the bus.
    pub fn is_bus_off(&self) -> bool {
        self.bus_off
    }

    /// Sends the adapter's controller bus-off (`true`) or back on the bus.
    pub fn set_bus_off(&mut self, off: bool) {
        self.bus_off = off;
        if off {
            self.pending.retain(|p| p.from != Node::Host);
            self.to_host.clear();
        }
    }

    /// Injects `fault` into drive `k`.
    pub fn inject(&mut self, k: usize, fault: DriveFault) {
        if let Some(d) = self.drives.get_mut(k) {
            d.inject(fault);
        }
    }

    /// The host's frame, handed to the adapter at `now_ns`: false if refused (bus-off).
    pub fn transmit(&mut self, now_ns: TimeNs, frame: CanFrame) -> bool {
        if self.bus_off {
            self.counters.refused += 1;
            return false;
        }
        self.queue(now_ns, Node::Host, frame);
        self.counters.from_host += 1;
        true
    }

    fn queue(&mut self, ready_ns: TimeNs, from: Node, frame: CanFrame) {
        self.seq += 1;
        self.pending.push(Pending {
            ready_ns,
            seq: self.seq,
            from,
            frame,
        });
    }

    /// The drives' shaft torques now, N·m (wheel order).
    pub fn shaft_torques_nm(&self) -> Vec<f64> {
        self.drives.iter().map(|d| d.shaft_torque_nm()).collect()
    }

    /// Runs the bus to `now_ns`: frames finished by then are seen by every other node, the
    /// drives poll (their cyclic messages queue at `now_ns`), and the arbitration starts the
    /// next frames. `shafts[k]` is drive k's shaft.
    pub fn advance(&mut self, now_ns: TimeNs, shafts: &[ShaftTruth]) {
        // Frames that end by now are seen first; none starts at `now_ns` before the drives
        // had their say (their frames due now compete too).
        self.run_wire(now_ns, false);
        let mut emitted = std::mem::take(&mut self.emitted);
        for (k, drive) in self.drives.iter_mut().enumerate() {
            emitted.clear();
            drive.poll(now_ns, shafts.get(k).copied().unwrap_or_default(), &mut |f| {
                emitted.push(f)
            });
            for &f in &emitted {
                self.seq += 1;
                self.pending.push(Pending {
                    ready_ns: now_ns,
                    seq: self.seq,
                    from: Node::Drive(k),
                    frame: f,
                });
                self.counters.from_drives += 1;
            }
        }
        self.emitted = emitted;
        self.run_wire(now_ns, true);
    }

    /// Delivers frames that end by `now_ns` and starts those due before it (`at_now`: at it too).
    fn run_wire(&mut self, now_ns: TimeNs, at_now: bool) {
        loop {
            if let Some((end, p)) = self.in_flight {
                if end > now_ns {
                    return;
                }
                self.in_flight = None;
                self.deliver(end, &p);
            }
            let Some(earliest) = self.pending.iter().map(|p| p.ready_ns).min() else {
                return;
            };
            let start = earliest.max(self.busy_until_ns);
            if start > now_ns || (start == now_ns && !at_now) {
                return;
            }
            // Each node transmits its frames in order (a FIFO, as SLCAN adapters and SocketCAN
            // queues do); the heads of the nodes' queues waiting at `start` arbitrate, and the
            // lowest identifier wins (a standard id beats an extended one of the same base, a
            // data frame a remote one, as on the wire).
            let heads = (0..self.pending.len()).filter(|&k| {
                let p = &self.pending[k];
                p.ready_ns <= start && !self.pending.iter().any(|q| q.from == p.from && q.seq < p.seq)
            });
            let Some(k) = heads.min_by_key(|&k| {
                let p = &self.pending[k];
                (arbitration_key(&p.frame), p.seq)
            }) else {
                return;
            };
            let p = self.pending.swap_remove(k);
            let wire = frame_time_fd_ns(&p.frame, self.bit_rate, self.data_rate);
            self.busy_until_ns = start + wire;
            self.counters.busy_ns += wire;
            self.in_flight = Some((start + wire, p));
        }
    }

    /// The host's frames that have ended on the wire.
    pub fn host_frames_delivered(&self) -> u64 {
        self.host_delivered
    }

    /// When the host's newest frame ended on the wire, ns.
    pub fn last_host_frame_end_ns(&self) -> TimeNs {
        self.last_host_end_ns
    }

    /// Keeps a log of every frame's end on the wire and identifier from now on (tests, traces).
    pub fn record_wire(&mut self) {
        self.wire_log = Some(Vec::new());
    }

    /// The frames on the wire since [`Self::record_wire`]: (end, id).
    pub fn wire_log(&self) -> &[(TimeNs, u32)] {
        self.wire_log.as_deref().unwrap_or(&[])
    }

    fn deliver(&mut self, at_ns: TimeNs, p: &Pending) {
        if let Some(log) = self.wire_log.as_mut() {
            log.push((at_ns, p.frame.raw_id()));
        }
        if p.from == Node::Host {
            self.host_delivered += 1;
            self.last_host_end_ns = at_ns;
        }
        for (k, d) in self.drives.iter_mut().enumerate() {
            if p.from != Node::Drive(k) {
                d.on_frame(at_ns, &p.frame);
            }
        }
        if p.from != Node::Host && !self.bus_off {
            self.to_host.push_back((at_ns, p.frame));
        }
    }

    /// The frames the adapter heard, with the instant each ended on the wire.
    pub fn take_heard(&mut self, mut each: impl FnMut(TimeNs, CanFrame)) {
        while let Some((t, f)) = self.to_host.pop_front() {
            each(t, f);
        }
    }
}

/// The 29-bit arbitration field of a frame as it competes on the wire: a standard id sits in
/// the top 11 bits; the RTR (or SRR) bit is recessive, so a data frame beats a remote frame of
/// the same id.
fn arbitration_key(frame: &CanFrame) -> (u32, bool, bool) {
    if frame.is_extended() {
        (frame.raw_id() >> 18, true, frame.is_remote_frame())
    } else {
        (frame.raw_id(), false, frame.is_remote_frame())
    }
}

/// The robot of the CAN profile: IMU on the serial link, drives on the bus, one plant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CanEmulatorConfig {
    /// The serial device (set to IMU only here) and the plant.
    pub device: EmulatorConfig,
    /// The bus's bit rate, bit/s.
    pub bit_rate: u32,
    /// How the adapter answers.
    pub reply_style: ReplyStyle,
    /// Its `S` digits' meaning.
    pub dialect: Dialect,
    /// USB latency between the adapter and the host, each way, ns (0: the frames' own wire
    /// time only).
    pub usb_latency_ns: TimeNs,
    /// Which adapter the host talks to.
    pub adapter: AdapterKind,
    /// The CAN-FD data phase's bit rate, bit/s (classic frames ignore it).
    pub data_bit_rate: u32,
}

/// The host's adapter on the emulated bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdapterKind {
    /// A Lawicel SLCAN adapter (classic CAN): `reply_style` and `dialect` apply.
    Slcan,
    /// An mjbots fdcanusb (CAN-FD, its text lines; always open at the bus's rates): `OK` to each
    /// line, `ERR` to a frame it cannot send, `rcv` for each frame heard.
    Fdcanusb,
}

/// The longest line either adapter writes.
const LINE: usize = fdcanusb::MAX_LINE;

/// A fault of the CAN robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CanFault {
    /// Drive `k` gets `fault`.
    Drive(usize, DriveFault),
    /// The adapter's controller goes bus-off.
    BusOff,
    /// It is back on the bus.
    BusOn,
}

/// The serial IMU device, the bus with the drives, and the SLCAN adapter, on one plant.
#[derive(Debug)]
pub struct CanEmulator {
    config: CanEmulatorConfig,
    serial: Emulator,
    bus: EmulatedBus,
    adapter: SlcanAdapter,
    fd_lines: LineDecoder,
    open: bool,
    setup_digit: Option<u8>,
    to_host: VecDeque<(TimeNs, usize, [u8; LINE])>,
    replies: Vec<(HostRequest, bool)>,
}

impl CanEmulator {
    /// The robot powered on at `now_ns` with `drives` (left, right) on its bus.
    pub fn new(config: CanEmulatorConfig, drives: Vec<Box<dyn EmulatedDrive + Send>>, now_ns: TimeNs) -> Self {
        let device = EmulatorConfig {
            imu_only: true,
            ..config.device
        };
        let mut bus = EmulatedBus::new(config.bit_rate, drives);
        bus.busy_until_ns = now_ns;
        if config.adapter == AdapterKind::Fdcanusb {
            bus.set_data_rate(config.data_bit_rate);
        }
        Self {
            serial: Emulator::new(device, now_ns),
            bus,
            adapter: SlcanAdapter::new(config.reply_style),
            fd_lines: LineDecoder::new(),
            // An fdcanusb is on the bus from power-up.
            open: config.adapter == AdapterKind::Fdcanusb,
            setup_digit: None,
            to_host: VecDeque::with_capacity(256),
            replies: Vec::with_capacity(16),
            config,
        }
    }

    /// The serial device (IMU) and the plant.
    pub fn serial(&self) -> &Emulator {
        &self.serial
    }

    /// The serial device, mutably (its bytes in and out, its own faults).
    pub fn serial_mut(&mut self) -> &mut Emulator {
        &mut self.serial
    }

    /// The bus.
    pub fn bus(&self) -> &EmulatedBus {
        &self.bus
    }

    /// The adapter's channel is open.
    pub fn is_open(&self) -> bool {
        self.open
    }

    /// Injects `fault` now.
    pub fn inject(&mut self, fault: CanFault) {
        match fault {
            CanFault::Drive(k, f) => self.bus.inject(k, f),
            CanFault::BusOff => self.bus.set_bus_off(true),
            CanFault::BusOn => self.bus.set_bus_off(false),
        }
    }

    /// The drives' shaft torques now (left, right), N·m.
    pub fn applied_nm(&self) -> [f64; 2] {
        let t = self.bus.shaft_torques_nm();
        [t.first().copied().unwrap_or(0.0), t.get(1).copied().unwrap_or(0.0)]
    }

    /// The adapter's bytes from the host (SLCAN or fdcanusb lines), written at `now_ns`.
    pub fn receive_adapter(&mut self, now_ns: TimeNs, bytes: &[u8]) {
        match self.config.adapter {
            AdapterKind::Slcan => self.receive_slcan(now_ns, bytes),
            AdapterKind::Fdcanusb => self.receive_fdcanusb(now_ns, bytes),
        }
    }

    /// fdcanusb lines: each `can send` onto the bus (`OK`, or `ERR` when bus-off), any other
    /// command `OK`, a malformed send `ERR`.
    fn receive_fdcanusb(&mut self, now_ns: TimeNs, bytes: &[u8]) {
        let at = now_ns + self.config.usb_latency_ns;
        let back = at + self.config.usb_latency_ns;
        let (bus, to_host) = (&mut self.bus, &mut self.to_host);
        self.fd_lines.push(bytes, |line| {
            let reply: &[u8] = match fdcanusb::parse_host_line(line) {
                HostLine::Send(f) if bus.transmit(at, f) => b"OK\r\n",
                HostLine::Send(_) => b"ERR bus off\r\n",
                HostLine::Other => b"OK\r\n",
                HostLine::Bad => b"ERR parse\r\n",
            };
            let mut l = [0u8; LINE];
            l[..reply.len()].copy_from_slice(reply);
            to_host.push_back((back, reply.len(), l));
        });
    }

    /// SLCAN bytes from the host, written at `now_ns`.
    fn receive_slcan(&mut self, now_ns: TimeNs, bytes: &[u8]) {
        let at = now_ns + self.config.usb_latency_ns;
        let mut replies = std::mem::take(&mut self.replies);
        replies.clear();
        self.adapter.push(bytes, |r| replies.push((r, false)));
        for (request, accepted) in replies.iter_mut() {
            *accepted = match *request {
                HostRequest::Setup(d) if !self.open => {
                    self.setup_digit = Some(d);
                    true
                }
                HostRequest::Open if !self.open => {
                    self.open = true;
                    // A bit rate other than the bus's: error frames until the controller
                    // gives up, as on a real bus.
                    if self
                        .setup_digit
                        .is_some_and(|d| self.config.dialect.setup_digit(self.bus.bit_rate()) != Some(b'0' + d))
                    {
                        self.bus.set_bus_off(true);
                    }
                    true
                }
                HostRequest::Close if self.open => {
                    self.open = false;
                    true
                }
                HostRequest::Status => true,
                HostRequest::Transmit(f) if self.open => self.bus.transmit(at, f),
                _ => false,
            };
            let flags = if self.bus.is_bus_off() { STATUS_BUS_ERROR } else { 0 };
            let mut line = [0u8; slcan::MAX_LINE];
            let n = self.adapter.reply(request, *accepted, flags, &mut line);
            if n > 0 {
                let mut l = [0u8; LINE];
                l[..n].copy_from_slice(&line[..n]);
                self.to_host.push_back((at + self.config.usb_latency_ns, n, l));
            }
        }
        self.replies = replies;
    }

    /// Runs the robot to `now_ns`: per plant step the bus to the step's instant, the drives'
    /// torques into the plant, the plant's wheels to the drives.
    pub fn advance(&mut self, now_ns: TimeNs) {
        let step = self.serial.plant().config().step_ns.max(1);
        loop {
            let t = self.serial.plant().time_ns();
            if t + step > now_ns {
                break;
            }
            let shafts = self.serial.shaft_truth();
            self.bus.advance(t, &shafts);
            self.serial.set_motor_torques_nm(self.applied_nm());
            self.serial.advance(t + step);
            let latency = self.config.usb_latency_ns;
            let (open, kind) = (self.open, self.config.adapter);
            let to_host = &mut self.to_host;
            self.bus.take_heard(|at, f| {
                if open {
                    let mut line = [0u8; LINE];
                    let n = match kind {
                        AdapterKind::Slcan => {
                            let mut l = [0u8; slcan::MAX_LINE];
                            let n = encode_frame(&f, None, &mut l);
                            line[..n].copy_from_slice(&l[..n]);
                            n
                        }
                        AdapterKind::Fdcanusb => fdcanusb::encode_rcv(&f, &mut line),
                    };
                    to_host.push_back((at + latency, n, line));
                }
            });
        }
    }

    /// When the next adapter line for the host is due, if one is queued.
    pub fn next_adapter_ns(&self) -> Option<TimeNs> {
        self.to_host.iter().map(|l| l.0).min()
    }

    /// Hands every adapter line due by `now_ns` to `out`, in order.
    pub fn take_adapter(&mut self, now_ns: TimeNs, mut out: impl FnMut(&[u8])) {
        // Replies and frames are queued in order of their instants except across a latency
        // change, which there is none of: a FIFO in time order.
        while let Some(&(at, n, ref line)) = self.to_host.front() {
            if at > now_ns {
                break;
            }
            out(&line[..n]);
            self.to_host.pop_front();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A node that answers every frame addressed to it (id = its id) with one 8-byte frame on
    /// id + 0x100, and sends a cyclic 8-byte frame on id + 0x200 every `period_ns`: the shape of
    /// MIT's reply and of ODrive's cyclic messages, to check the bus's timing alone.
    struct Echo {
        id: u16,
        period_ns: TimeNs,
        next_ns: TimeNs,
        answers: u32,
        seen: Vec<(TimeNs, u32)>,
        lost: bool,
    }

    impl EmulatedDrive for Echo {
        fn on_frame(&mut self, now_ns: TimeNs, frame: &CanFrame) {
            self.seen.push((now_ns, frame.raw_id()));
            if frame.raw_id() == u32::from(self.id) && !self.lost {
                self.answers += 1;
            }
        }
        fn poll(&mut self, now_ns: TimeNs, _shaft: ShaftTruth, out: &mut dyn FnMut(CanFrame)) {
            if self.lost {
                return;
            }
            for _ in 0..std::mem::take(&mut self.answers) {
                out(CanFrame::standard(self.id + 0x100, &[0; 8]).unwrap());
            }
            if self.period_ns > 0 && now_ns >= self.next_ns {
                self.next_ns += self.period_ns;
                out(CanFrame::standard(self.id + 0x200, &[0; 8]).unwrap());
            }
        }
        fn shaft_torque_nm(&self) -> f64 {
            0.0
        }
        fn inject(&mut self, fault: DriveFault) {
            self.lost = fault == DriveFault::Lost;
        }
    }

    fn echo(id: u16, period_ns: TimeNs) -> Box<dyn EmulatedDrive + Send> {
        Box::new(Echo {
            id,
            period_ns,
            next_ns: 0,
            answers: 0,
            seen: Vec::new(),
            lost: false,
        })
    }

    #[test]
    fn frames_take_their_wire_time_and_the_lowest_id_wins() {
        let mut bus = EmulatedBus::new(1_000_000, vec![echo(1, 1_000_000), echo(2, 1_000_000)]);
        bus.record_wire();
        // At t = 0 the host queues 0x203 then 0x001 (8 bytes each: 135 µs at 1 Mbit/s) and the
        // drives their cyclic 0x201 and 0x202. The heads of the three queues arbitrate: 0x201,
        // then 0x202, then the host's 0x203; its 0x001, the lowest id of all, waits behind it
        // (a node sends in order). Node 1 answers 0x001 with 0x101 as soon as it has seen it.
        assert!(bus.transmit(0, CanFrame::standard(0x203, &[0; 8]).unwrap()));
        assert!(bus.transmit(0, CanFrame::standard(0x001, &[0; 8]).unwrap()));
        let mut heard = Vec::new();
        for t in (0..1_000_000).step_by(5_000) {
            bus.advance(t, &[]);
            bus.take_heard(|at, f| heard.push((at, f.raw_id())));
        }
        assert_eq!(
            bus.wire_log(),
            &[
                (135_000, 0x201),
                (270_000, 0x202),
                (405_000, 0x203),
                (540_000, 0x001),
                (675_000, 0x101)
            ]
        );
        // The host hears the drives' frames, not its own.
        assert_eq!(heard, vec![(135_000, 0x201), (270_000, 0x202), (675_000, 0x101)]);
        assert_eq!(bus.counters().busy_ns, 5 * 135_000);
        // A 4-byte frame takes 95 µs.
        let mut bus = EmulatedBus::new(1_000_000, vec![]);
        bus.record_wire();
        assert!(bus.transmit(0, CanFrame::standard(0x00E, &[0; 4]).unwrap()));
        bus.advance(0, &[]);
        bus.advance(95_000, &[]);
        assert_eq!(bus.wire_log(), &[(95_000, 0x00E)]);
    }

    #[test]
    fn a_bus_off_adapter_refuses_frames_and_hears_nothing() {
        let mut bus = EmulatedBus::new(500_000, vec![echo(1, 1_000_000)]);
        bus.set_bus_off(true);
        assert!(!bus.transmit(0, CanFrame::standard(0x001, &[]).unwrap()));
        let mut heard = 0;
        for t in (0..10_000_000).step_by(100_000) {
            bus.advance(t, &[]);
            bus.take_heard(|_, _| heard += 1);
        }
        assert_eq!((heard, bus.counters().refused), (0, 1));
        bus.set_bus_off(false);
        for t in (10_000_000..20_000_000).step_by(100_000) {
            bus.advance(t, &[]);
            bus.take_heard(|_, _| heard += 1);
        }
        // The cyclic 1 kHz message: 10 per 10 ms, the drive's own unaffected meanwhile.
        assert_eq!(heard, 10);
    }

    #[test]
    fn the_adapter_speaks_slcan_both_ways_with_the_replies_of_its_style() {
        for (style, expect_ack) in [(ReplyStyle::Lawicel, true), (ReplyStyle::Silent, false)] {
            let config = CanEmulatorConfig {
                device: EmulatorConfig::new(twip_plant::PlantConfig::paper()),
                bit_rate: 1_000_000,
                reply_style: style,
                dialect: Dialect::Canable,
                usb_latency_ns: 0,
                adapter: AdapterKind::Slcan,
                data_bit_rate: 1_000_000,
            };
            let mut robot = CanEmulator::new(config, vec![echo(1, 0), echo(2, 0)], 0);
            // A frame before `O` is refused.
            robot.receive_adapter(0, b"t0010\r");
            robot.receive_adapter(0, b"S8\rO\rt0010\r");
            robot.advance(1_000_000);
            let mut out = Vec::new();
            robot.take_adapter(1_000_000, |b| out.extend_from_slice(b));
            let text = String::from_utf8(out).unwrap();
            if expect_ack {
                assert_eq!(text, "\x07\r\rz\rt1018".to_owned() + "0000000000000000\r");
            } else {
                assert_eq!(text, "t10180000000000000000\r");
            }
            // Reading the status flags after bus-off.
            robot.inject(CanFault::BusOff);
            robot.receive_adapter(1_000_000, b"t0010\rF\r");
            let mut out = Vec::new();
            robot.take_adapter(1_000_000, |b| out.extend_from_slice(b));
            assert_eq!(out, if expect_ack { b"\x07F80\r".to_vec() } else { Vec::new() });
        }
    }

    #[test]
    fn an_fd_frame_takes_its_two_phases_and_the_fdcanusb_speaks_its_lines() {
        // 64 bytes, standard id, BRS at 1 M / 5 M: 33 + 680 bits = 33 µs + 136 µs.
        let mut bus = EmulatedBus::new(1_000_000, vec![]);
        bus.set_data_rate(5_000_000);
        bus.record_wire();
        assert!(bus.transmit(0, CanFrame::fd_auto(0x100, &[0; 64], true).unwrap()));
        bus.advance(0, &[]);
        bus.advance(169_000, &[]);
        assert_eq!(bus.wire_log(), &[(169_000, 0x100)]);
        let config = CanEmulatorConfig {
            device: EmulatorConfig::new(twip_plant::PlantConfig::paper()),
            bit_rate: 1_000_000,
            reply_style: ReplyStyle::Silent,
            dialect: Dialect::Lawicel,
            usb_latency_ns: 0,
            adapter: AdapterKind::Fdcanusb,
            data_bit_rate: 5_000_000,
        };
        let mut robot = CanEmulator::new(config, vec![echo(1, 0)], 0);
        assert!(robot.is_open());
        robot.receive_adapter(0, b"can send 0001 00 ebf\nconf get x\ncan send 0001 0\n");
        robot.advance(1_000_000);
        let mut out = Vec::new();
        robot.take_adapter(1_000_000, |b| out.extend_from_slice(b));
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "OK\r\nOK\r\nERR parse\r\nrcv 0101 0000000000000000 ebf\r\n"
        );
        robot.inject(CanFault::BusOff);
        robot.receive_adapter(1_000_000, b"can send 0001 00\n");
        let mut out = Vec::new();
        robot.take_adapter(1_000_000, |b| out.extend_from_slice(b));
        assert_eq!(out, b"ERR bus off\r\n");
    }

    #[test]
    fn a_wrong_bit_rate_puts_the_adapter_off_the_bus() {
        let config = CanEmulatorConfig {
            device: EmulatorConfig::new(twip_plant::PlantConfig::paper()),
            bit_rate: 1_000_000,
            reply_style: ReplyStyle::Lawicel,
            dialect: Dialect::Lawicel,
            usb_latency_ns: 0,
            adapter: AdapterKind::Slcan,
            data_bit_rate: 1_000_000,
        };
        let mut robot = CanEmulator::new(config, vec![echo(1, 0)], 0);
        robot.receive_adapter(0, b"S6\rO\r");
        assert!(robot.bus().is_bus_off());
    }
}
