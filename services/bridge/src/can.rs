//! The CAN transports of the bridge: SocketCAN (`socketcan:can0`) and SLCAN adapters on a serial
//! port (`slcan:/dev/ttyACM0`); for CAN-FD the fdcanusb and SocketCAN with FD frames
//! ([`crate::can_fd`]); all behind the `embedded-can` non-blocking trait
//! ([`embedded_can::nb::Can`]) with the bridge's [`CanFrame`], plus what the shell needs beyond
//! it ([`CanPort`]: bus-off, a name for the logs).
//!
//! The protocols know nothing of the transport and the transports nothing of the protocols.
//! SLCAN's line codec is the pure `twip_bridge::can::slcan`; here are only the port and the
//! adapter's start-up (`C`, `Sn`, `O`). SocketCAN needs a kernel with AF_CAN; when it has none
//! (socket() fails with EAFNOSUPPORT, as on this machine's kernel) the error says which
//! modules are missing and suggests an SLCAN adapter.

use crate::serial;
use anyhow::Context;
use embedded_can::Frame as _;
use serialport::TTYPort;
use std::collections::VecDeque;
use std::path::Path;
use twip_bridge::can::slcan::{self, AdapterHealth, Command, Dialect, MAX_LINE, Reply, SlcanDecoder};
use twip_bridge::can::{CanFrame, ExtendedId, Id, StandardId};
use twip_runtime::{monotonic_now_ns, sleep_until_ns};

pub use twip_config::hardware::CanInterface;

/// Why a transport failed.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The controller left the bus.
    #[error("the CAN controller is bus-off")]
    BusOff,
    /// The port or socket failed.
    #[error("CAN I/O: {0}")]
    Io(#[from] std::io::Error),
    /// A SocketCAN error frame other than bus-off (counted, not fatal).
    #[error("CAN error frame: {0}")]
    ErrorFrame(String),
}

impl embedded_can::Error for TransportError {
    fn kind(&self) -> embedded_can::ErrorKind {
        match self {
            Self::BusOff => embedded_can::ErrorKind::Overrun, // no bus-off kind in embedded-can 0.4
            _ => embedded_can::ErrorKind::Other,
        }
    }
}

/// A CAN transport: the `embedded-can` non-blocking trait plus bus-off and a name.
pub trait CanPort: embedded_can::nb::Can<Frame = CanFrame, Error = TransportError> {
    /// The controller left the bus (nothing reaches the drives).
    fn is_bus_off(&self) -> bool;
    /// What it is, for the logs.
    fn describe(&self) -> String;
    /// The descriptor that becomes readable when frames come (the bridge sleeps on it).
    fn fd(&self) -> std::os::fd::RawFd;
}

/// Opens `interface` at `bit_rate` (SLCAN: sets the adapter's rate in `dialect`; SocketCAN: the
/// interface's rate is the system's, set with `ip link`); `fd_data_rate`: CAN-FD frames with
/// their data phase at that rate (SocketCAN opens an FD socket; the fdcanusb always speaks FD).
pub fn open(
    interface: &CanInterface,
    bit_rate: u32,
    dialect: Dialect,
    baud: u32,
    fd_data_rate: Option<u32>,
) -> anyhow::Result<Box<dyn CanPort>> {
    use crate::can_fd::{FdcanusbPort, SocketCanFdPort};
    match (interface, fd_data_rate) {
        (CanInterface::Slcan(path), _) => Ok(Box::new(SlcanPort::open(path, bit_rate, dialect, baud)?)),
        (CanInterface::SocketCan(name), None) => Ok(Box::new(SocketCanPort::open(name, bit_rate)?)),
        (CanInterface::SocketCan(name), Some(d)) => Ok(Box::new(SocketCanFdPort::open(name, bit_rate, d)?)),
        (CanInterface::Fdcanusb(path), _) => Ok(Box::new(FdcanusbPort::open(path)?)),
    }
}

// ===== SLCAN =====

/// An SLCAN adapter on a serial port (a PTY too).
pub struct SlcanPort {
    tty: TTYPort,
    name: String,
    decoder: SlcanDecoder,
    rx: VecDeque<CanFrame>,
    health: AdapterHealth,
    buf: [u8; 1024],
}

impl SlcanPort {
    /// Opens the adapter at `path`, closes its channel, sets `bit_rate` and opens it again. An
    /// adapter that refuses a command (BEL) is an error; one that says nothing (CANable) is fine.
    pub fn open(path: &Path, bit_rate: u32, dialect: Dialect, baud: u32) -> anyhow::Result<Self> {
        let digit = dialect.setup_digit(bit_rate).with_context(|| {
            format!(
                "plant.hardware.can.bit_rate = {bit_rate}: an SLCAN adapter ({dialect:?} dialect) takes {}",
                dialect.bit_rates().map(|r| r.to_string()).join(", ")
            )
        })?;
        let tty = serial::open(path, baud).with_context(|| {
            format!(
                "the SLCAN adapter (plant.hardware.can.interface = slcan:{})",
                path.display()
            )
        })?;
        let mut port = Self {
            tty,
            name: format!("slcan:{}", path.display()),
            decoder: SlcanDecoder::new(),
            rx: VecDeque::with_capacity(256),
            health: AdapterHealth::default(),
            buf: [0; 1024],
        };
        // Close first (an adapter left open by a previous run refuses `S`), then set the rate
        // and open; each answered by CR, BEL or nothing.
        port.command(Command::Close)?;
        port.settle(20_000_000)?;
        port.health = AdapterHealth::default();
        port.command(Command::Setup(digit - b'0'))?;
        if port.settle(50_000_000)? {
            anyhow::bail!(
                "{}: the adapter refused S{} (bit rate {bit_rate}): check plant.hardware.can.dialect ({dialect:?})",
                port.name,
                digit - b'0'
            );
        }
        port.command(Command::Open)?;
        if port.settle(50_000_000)? {
            anyhow::bail!("{}: the adapter refused to open its channel (O)", port.name);
        }
        port.rx.clear();
        port.health = AdapterHealth::default();
        Ok(port)
    }

    fn command(&mut self, command: Command) -> std::io::Result<()> {
        let mut line = [0u8; MAX_LINE];
        let n = slcan::encode_command(command, &mut line);
        serial::write_all(&mut self.tty, &line[..n])
    }

    /// Reads replies for `ns`; true if the adapter refused (BEL).
    fn settle(&mut self, ns: u64) -> std::io::Result<bool> {
        let end = monotonic_now_ns() + ns;
        let mut refused = false;
        while monotonic_now_ns() < end {
            let n = serial::read_some(&mut self.tty, &mut self.buf)?;
            self.decoder.push(&self.buf[..n], |r| refused |= r == Reply::Error);
            sleep_until_ns(monotonic_now_ns() + 1_000_000);
        }
        Ok(refused)
    }

    /// The adapter's counters.
    pub fn health(&self) -> AdapterHealth {
        self.health
    }

    fn pump(&mut self) -> std::io::Result<()> {
        let n = serial::read_some(&mut self.tty, &mut self.buf)?;
        let (rx, health) = (&mut self.rx, &mut self.health);
        self.decoder.push(&self.buf[..n], |r| {
            health.note(&r);
            if let Reply::Frame(f, _) = r {
                rx.push_back(f);
            }
        });
        Ok(())
    }
}

impl embedded_can::nb::Can for SlcanPort {
    type Frame = CanFrame;
    type Error = TransportError;

    fn transmit(&mut self, frame: &CanFrame) -> nb::Result<Option<CanFrame>, TransportError> {
        if self.health.bus_off() {
            return Err(nb::Error::Other(TransportError::BusOff));
        }
        let mut line = [0u8; MAX_LINE];
        let n = slcan::encode_frame(frame, None, &mut line);
        serial::write_all(&mut self.tty, &line[..n]).map_err(|e| nb::Error::Other(e.into()))?;
        Ok(None)
    }

    fn receive(&mut self) -> nb::Result<CanFrame, TransportError> {
        if self.rx.is_empty() {
            self.pump().map_err(|e| nb::Error::Other(e.into()))?;
        }
        if let Some(f) = self.rx.pop_front() {
            return Ok(f);
        }
        if self.health.bus_off() {
            return Err(nb::Error::Other(TransportError::BusOff));
        }
        Err(nb::Error::WouldBlock)
    }
}

impl CanPort for SlcanPort {
    fn is_bus_off(&self) -> bool {
        self.health.bus_off()
    }

    fn fd(&self) -> std::os::fd::RawFd {
        std::os::fd::AsRawFd::as_raw_fd(&self.tty)
    }

    fn describe(&self) -> String {
        let h = self.health;
        format!(
            "{}: {} frames heard, {} acknowledged, {} refused, {} bad lines",
            self.name, h.frames, h.acked, h.errors, h.bad_lines
        )
    }
}

impl Drop for SlcanPort {
    fn drop(&mut self) {
        // Close the channel: the adapter stops passing frames (and acknowledging the bus).
        let _ = self.command(Command::Close);
    }
}

// ===== SocketCAN =====

/// `CAN_ERR_BUSOFF` of linux/can/error.h: the error class bit of a bus-off error frame.
pub const CAN_ERR_BUSOFF: u32 = 0x0000_0040;

/// A Linux CAN socket bound to one interface.
pub struct SocketCanPort {
    socket: socketcan::CanSocket,
    state: SocketState,
}

/// What a classic and an FD socket keep the same way: the name, bus-off, the error frames.
pub(crate) struct SocketState {
    pub(crate) name: String,
    pub(crate) bus_off: bool,
    pub(crate) error_frames: u64,
}

impl SocketState {
    /// A socket named `name`, on the bus.
    pub(crate) fn new(name: String) -> Self {
        Self {
            name,
            bus_off: false,
            error_frames: 0,
        }
    }

    /// Writes `frame` with `write` (`None`: a frame the socket cannot carry, skipped).
    pub(crate) fn transmit(
        &self,
        write: impl FnOnce() -> Option<std::io::Result<()>>,
    ) -> nb::Result<Option<CanFrame>, TransportError> {
        use socketcan::ShouldRetry;
        if self.bus_off {
            return Err(nb::Error::Other(TransportError::BusOff));
        }
        match write() {
            None | Some(Ok(())) => Ok(None),
            Some(Err(e)) if e.should_retry() => Err(nb::Error::WouldBlock),
            Some(Err(e)) => Err(nb::Error::Other(e.into())),
        }
    }

    /// The next frame `read` gives: error frames counted (bus-off remembered), nothing to read
    /// `WouldBlock`.
    pub(crate) fn receive(
        &mut self,
        mut read: impl FnMut() -> std::io::Result<Received>,
    ) -> nb::Result<CanFrame, TransportError> {
        use socketcan::ShouldRetry;
        loop {
            match read() {
                Ok(Received::Frame(f)) => return Ok(f),
                Ok(Received::BusOff) => {
                    self.bus_off = true;
                    return Err(nb::Error::Other(TransportError::BusOff));
                }
                Ok(Received::Error(why)) => {
                    self.error_frames += 1;
                    if self.error_frames.is_power_of_two() {
                        tracing::warn!("{}: error frame #{}: {why}", self.name, self.error_frames);
                    }
                }
                Err(e) if e.should_retry() => return Err(nb::Error::WouldBlock),
                Err(e) => return Err(nb::Error::Other(e.into())),
            }
        }
    }

    /// For the logs.
    pub(crate) fn describe(&self) -> String {
        format!("{}: {} error frames", self.name, self.error_frames)
    }
}

/// An identifier as the bridge's (embedded-can's, through socketcan's re-export).
pub(crate) fn bridge_id(id: Id) -> Id {
    match id {
        Id::Standard(s) => StandardId::new(s.as_raw()).map_or(Id::Standard(StandardId::ZERO), Id::Standard),
        Id::Extended(e) => ExtendedId::new(e.as_raw()).map_or(Id::Standard(StandardId::ZERO), Id::Extended),
    }
}

/// The message for a kernel without CAN sockets.
pub fn no_af_can_message(interface: &str) -> String {
    format!(
        "socketcan:{interface}: this kernel has no CAN sockets (socket(AF_CAN) fails with EAFNOSUPPORT): \
         load the modules can and can_raw and your adapter's driver (e.g. `sudo modprobe can can_raw gs_usb` \
         for a candleLight, peak_usb for PEAK, mcp251x for an MCP2515 HAT), or use an SLCAN adapter \
         (CANable, USBtin) on its serial port: plant.hardware.can.interface = \"slcan:/dev/ttyACM0\""
    )
}

impl SocketCanPort {
    /// Opens a raw CAN socket on `interface`, non-blocking, with error frames.
    pub fn open(interface: &str, bit_rate: u32) -> anyhow::Result<Self> {
        use socketcan::{Socket, SocketOptions};
        let socket = socketcan::CanSocket::open(interface).map_err(|e| match e.raw_os_error() {
            Some(libc::EAFNOSUPPORT) => anyhow::anyhow!(no_af_can_message(interface)),
            Some(libc::ENODEV) => anyhow::anyhow!(
                "socketcan:{interface}: no such interface: bring it up with \
                 `sudo ip link set {interface} up type can bitrate {bit_rate} restart-ms 100`"
            ),
            _ => anyhow::Error::new(e).context(format!("cannot open socketcan:{interface}")),
        })?;
        socket
            .set_nonblocking(true)
            .with_context(|| format!("socketcan:{interface}: non-blocking mode"))?;
        socket
            .set_error_filter_accept_all()
            .with_context(|| format!("socketcan:{interface}: error frames"))?;
        tracing::info!(
            "socketcan:{interface}: the bit rate is the interface's (plant.hardware.can.bit_rate = {bit_rate} assumed: \
             `ip -details link show {interface}` shows it)"
        );
        Ok(Self {
            socket,
            state: SocketState::new(format!("socketcan:{interface}")),
        })
    }
}

/// The bridge's frame as a SocketCAN frame.
pub fn to_socketcan(frame: &CanFrame) -> Option<socketcan::CanFrame> {
    if frame.is_remote_frame() {
        socketcan::CanFrame::new_remote(frame.id(), frame.dlc())
    } else {
        socketcan::CanFrame::new(frame.id(), frame.data())
    }
}

/// What a SocketCAN frame is to the bridge: a frame, or an error report (bus-off or not).
#[derive(Clone, Debug, PartialEq)]
pub enum Received {
    /// A data or remote frame.
    Frame(CanFrame),
    /// An error frame reporting bus-off.
    BusOff,
    /// Another error frame (its causes).
    Error(String),
}

/// Converts a received SocketCAN frame.
pub fn from_socketcan(frame: &socketcan::CanFrame) -> Received {
    use socketcan::EmbeddedFrame;
    match frame {
        socketcan::CanFrame::Error(e) => {
            let error = e.into_error();
            if error.is_bus_off() {
                Received::BusOff
            } else {
                Received::Error(error.to_string())
            }
        }
        f => {
            let id = bridge_id(f.id());
            let frame = if f.is_remote_frame() {
                CanFrame::new_remote(id, f.dlc())
            } else {
                CanFrame::new(id, f.data())
            };
            frame.map_or_else(
                || Received::Error("a frame of more than 8 bytes".into()),
                Received::Frame,
            )
        }
    }
}

impl embedded_can::nb::Can for SocketCanPort {
    type Frame = CanFrame;
    type Error = TransportError;

    fn transmit(&mut self, frame: &CanFrame) -> nb::Result<Option<CanFrame>, TransportError> {
        use socketcan::Socket;
        let socket = &self.socket;
        self.state
            .transmit(|| to_socketcan(frame).map(|f| socket.write_frame(&f)))
    }

    fn receive(&mut self) -> nb::Result<CanFrame, TransportError> {
        use socketcan::Socket;
        let socket = &self.socket;
        self.state.receive(|| socket.read_frame().map(|f| from_socketcan(&f)))
    }
}

impl CanPort for SocketCanPort {
    fn is_bus_off(&self) -> bool {
        self.state.bus_off
    }

    fn fd(&self) -> std::os::fd::RawFd {
        std::os::fd::AsRawFd::as_raw_fd(&self.socket)
    }

    fn describe(&self) -> String {
        self.state.describe()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn interface_strings() {
        assert_eq!(
            CanInterface::parse("slcan:/dev/ttyACM0"),
            Ok(CanInterface::Slcan("/dev/ttyACM0".into()))
        );
        assert_eq!(
            CanInterface::parse("socketcan:can0"),
            Ok(CanInterface::SocketCan("can0".into()))
        );
        for bad in [
            "can0",
            "slcan:",
            "socketcan:",
            "pcan:usb1",
            "socketcan:a/b",
            "socketcan:0123456789abcdef",
        ] {
            assert!(CanInterface::parse(bad).is_err(), "{bad}");
        }
        assert_eq!(CanInterface::SocketCan("can1".into()).to_string(), "socketcan:can1");
        assert_eq!(
            CanInterface::parse("fdcanusb:/dev/ttyACM1"),
            Ok(CanInterface::Fdcanusb("/dev/ttyACM1".into()))
        );
        assert!(CanInterface::parse("fdcanusb:").is_err());
    }

    #[test]
    fn frames_cross_to_socketcan_and_back() {
        let data = CanFrame::standard(0x00E, &1.0f32.to_le_bytes()).unwrap();
        let remote = CanFrame::standard_remote(0x029, 8).unwrap();
        let ext = CanFrame::new(ExtendedId::new(0x1ABC_DEF0).unwrap(), &[1, 2, 3]).unwrap();
        for f in [data, remote, ext] {
            let s = to_socketcan(&f).unwrap();
            assert_eq!(from_socketcan(&s), Received::Frame(f));
        }
        // The kernel's id word: the EFF flag (bit 31) for a 29-bit id, RTR (bit 30) for remote
        // (linux/can.h).
        use socketcan::Frame as _;
        assert_eq!(to_socketcan(&data).unwrap().id_word(), 0x00E);
        assert_eq!(to_socketcan(&remote).unwrap().id_word(), 0x4000_0029);
        assert_eq!(to_socketcan(&ext).unwrap().id_word(), 0x9ABC_DEF0);
    }

    #[test]
    fn a_bus_off_error_frame_is_bus_off_and_others_are_errors() {
        let off = socketcan::CanErrorFrame::new_error(CAN_ERR_BUSOFF, &[]).unwrap();
        assert_eq!(from_socketcan(&socketcan::CanFrame::Error(off)), Received::BusOff);
        // CAN_ERR_ACK (0x20): no acknowledgement, not bus-off.
        let no_ack = socketcan::CanErrorFrame::new_error(0x20, &[]).unwrap();
        assert!(matches!(
            from_socketcan(&socketcan::CanFrame::Error(no_ack)),
            Received::Error(_)
        ));
    }

    #[test]
    fn a_kernel_without_can_says_so() {
        // This machine's kernel has no AF_CAN; where one has it, can0 may or may not exist.
        match SocketCanPort::open("can0", 1_000_000) {
            Err(e) => {
                let text = format!("{e:#}");
                assert!(
                    text.contains("no CAN sockets")
                        || text.contains("no such interface")
                        || text.contains("cannot open"),
                    "{text}"
                );
                if text.contains("no CAN sockets") {
                    assert!(text.contains("can_raw") && text.contains("slcan:"), "{text}");
                }
            }
            Ok(p) => assert!(!p.is_bus_off()),
        }
    }
}
