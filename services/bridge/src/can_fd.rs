//! The CAN-FD transports of the bridge (moteus): an mjbots fdcanusb on its USB serial port
//! (`fdcanusb:/dev/ttyACM0`, the pure line codec `twip_bridge::can::fdcanusb`), and SocketCAN
//! with FD frames (`socketcan:can0` for an FD protocol), both behind the same [`CanPort`] as the
//! classic transports.
//!
//! The fdcanusb needs no start-up: it is on the bus at its own configured rates (1 Mbit/s
//! nominal, 5 Mbit/s data by default; `conf set can.*` on the adapter changes them). It answers
//! each `can send` with `OK`, or `ERR` when it cannot send (bus-off, a full queue): the bridge
//! takes an `ERR` for the adapter refusing frames, as an SLCAN adapter's bus-off.

use crate::can::{CanPort, SocketState, TransportError, bridge_id, no_af_can_message};
use crate::serial;
use anyhow::Context;
use serialport::TTYPort;
use std::collections::VecDeque;
use std::path::Path;
use twip_bridge::can::CanFrame;
use twip_bridge::can::fdcanusb::{self, AdapterCounts, AdapterLine, LineDecoder};

/// An fdcanusb on a serial port (a PTY too).
pub struct FdcanusbPort {
    tty: TTYPort,
    name: String,
    decoder: LineDecoder,
    rx: VecDeque<CanFrame>,
    counts: AdapterCounts,
    buf: [u8; 4096],
    line: [u8; fdcanusb::MAX_LINE],
}

impl FdcanusbPort {
    /// Opens the fdcanusb at `path` (USB CDC: the baud is ignored).
    pub fn open(path: &Path) -> anyhow::Result<Self> {
        let tty = serial::open(path, 115_200).with_context(|| {
            format!(
                "the fdcanusb (plant.hardware.can.interface = fdcanusb:{})",
                path.display()
            )
        })?;
        Ok(Self {
            tty,
            name: format!("fdcanusb:{}", path.display()),
            decoder: LineDecoder::new(),
            rx: VecDeque::with_capacity(256),
            counts: AdapterCounts::default(),
            buf: [0; 4096],
            line: [0; fdcanusb::MAX_LINE],
        })
    }

    fn pump(&mut self) -> std::io::Result<()> {
        let n = serial::read_some(&mut self.tty, &mut self.buf)?;
        let (rx, counts) = (&mut self.rx, &mut self.counts);
        self.decoder.push(&self.buf[..n], |line| {
            let l = fdcanusb::parse_adapter_line(line);
            counts.note(&l);
            if let AdapterLine::Rcv(f) = l {
                rx.push_back(f);
            }
        });
        Ok(())
    }

    fn refused(&self) -> bool {
        self.counts.err > 0
    }
}

impl embedded_can::nb::Can for FdcanusbPort {
    type Frame = CanFrame;
    type Error = TransportError;

    fn transmit(&mut self, frame: &CanFrame) -> nb::Result<Option<CanFrame>, TransportError> {
        if self.refused() {
            return Err(nb::Error::Other(TransportError::BusOff));
        }
        let n = fdcanusb::encode_send(frame, &mut self.line);
        serial::write_all(&mut self.tty, &self.line[..n]).map_err(|e| nb::Error::Other(e.into()))?;
        Ok(None)
    }

    fn receive(&mut self) -> nb::Result<CanFrame, TransportError> {
        if self.rx.is_empty() {
            self.pump().map_err(|e| nb::Error::Other(e.into()))?;
        }
        if let Some(f) = self.rx.pop_front() {
            return Ok(f);
        }
        if self.refused() {
            return Err(nb::Error::Other(TransportError::BusOff));
        }
        Err(nb::Error::WouldBlock)
    }
}

impl CanPort for FdcanusbPort {
    fn is_bus_off(&self) -> bool {
        self.refused()
    }

    fn fd(&self) -> std::os::fd::RawFd {
        std::os::fd::AsRawFd::as_raw_fd(&self.tty)
    }

    fn describe(&self) -> String {
        let c = self.counts;
        format!(
            "{}: {} frames heard, {} OK, {} ERR, {} other lines, {} too long",
            self.name, c.frames, c.ok, c.err, c.other, self.decoder.too_long
        )
    }
}

/// A Linux CAN socket with FD frames on one interface.
pub struct SocketCanFdPort {
    socket: socketcan::CanFdSocket,
    state: SocketState,
}

/// What an FD interface needs beyond a classic one, for the messages.
fn fd_setup(interface: &str, bit_rate: u32, data_bit_rate: u32) -> String {
    format!(
        "`sudo ip link set {interface} up type can bitrate {bit_rate} dbitrate {data_bit_rate} fd on restart-ms 100` \
         (an adapter with CAN-FD: a PEAK PCAN-USB FD, a candleLight FD, an MCP2518FD HAT)"
    )
}

impl SocketCanFdPort {
    /// Opens a raw CAN socket with FD frames on `interface`, non-blocking, with error frames.
    pub fn open(interface: &str, bit_rate: u32, data_bit_rate: u32) -> anyhow::Result<Self> {
        use socketcan::{Socket, SocketOptions};
        let socket = socketcan::CanFdSocket::open(interface).map_err(|e| match e.raw_os_error() {
            Some(libc::EAFNOSUPPORT) => anyhow::anyhow!(
                "{} CAN-FD (plant.hardware.can.protocol = \"moteus\") needs those and an FD interface: {}; or an \
                 fdcanusb: plant.hardware.can.interface = \"fdcanusb:/dev/ttyACM0\"",
                no_af_can_message(interface),
                fd_setup(interface, bit_rate, data_bit_rate)
            ),
            Some(libc::ENODEV) => anyhow::anyhow!(
                "socketcan:{interface}: no such interface: bring it up with {}",
                fd_setup(interface, bit_rate, data_bit_rate)
            ),
            Some(libc::EINVAL | libc::ENOPROTOOPT) => anyhow::anyhow!(
                "socketcan:{interface}: the interface refuses CAN-FD frames: {}",
                fd_setup(interface, bit_rate, data_bit_rate)
            ),
            _ => anyhow::Error::new(e).context(format!("cannot open socketcan:{interface} for CAN-FD")),
        })?;
        socket
            .set_nonblocking(true)
            .with_context(|| format!("socketcan:{interface}: non-blocking mode"))?;
        socket
            .set_error_filter_accept_all()
            .with_context(|| format!("socketcan:{interface}: error frames"))?;
        Ok(Self {
            socket,
            state: SocketState::new(format!("socketcan:{interface} (CAN-FD)")),
        })
    }
}

/// The bridge's frame as a SocketCAN frame of either kind.
pub fn to_socketcan_any(frame: &CanFrame) -> Option<socketcan::CanAnyFrame> {
    if !frame.is_fd() {
        return crate::can::to_socketcan(frame).map(Into::into);
    }
    use socketcan::EmbeddedFrame;
    let mut f = socketcan::CanFdFrame::new(frame.id(), frame.data())?;
    f.set_brs(frame.is_brs());
    Some(socketcan::CanAnyFrame::Fd(f))
}

/// A received SocketCAN frame of either kind to the bridge.
pub fn from_socketcan_any(frame: &socketcan::CanAnyFrame) -> crate::can::Received {
    use crate::can::{Received, from_socketcan};
    use socketcan::EmbeddedFrame;
    match frame {
        socketcan::CanAnyFrame::Fd(f) => CanFrame::fd(bridge_id(f.id()), f.data(), f.is_brs()).map_or_else(
            || Received::Error("a CAN-FD frame of a length CAN-FD does not have".into()),
            Received::Frame,
        ),
        socketcan::CanAnyFrame::Normal(f) => from_socketcan(&socketcan::CanFrame::Data(*f)),
        socketcan::CanAnyFrame::Remote(f) => from_socketcan(&socketcan::CanFrame::Remote(*f)),
        socketcan::CanAnyFrame::Error(f) => from_socketcan(&socketcan::CanFrame::Error(*f)),
    }
}

impl embedded_can::nb::Can for SocketCanFdPort {
    type Frame = CanFrame;
    type Error = TransportError;

    fn transmit(&mut self, frame: &CanFrame) -> nb::Result<Option<CanFrame>, TransportError> {
        use socketcan::Socket;
        let socket = &self.socket;
        self.state
            .transmit(|| to_socketcan_any(frame).map(|f| socket.write_frame(&f)))
    }

    fn receive(&mut self) -> nb::Result<CanFrame, TransportError> {
        use socketcan::Socket;
        let socket = &self.socket;
        self.state
            .receive(|| socket.read_frame().map(|f| from_socketcan_any(&f)))
    }
}

impl CanPort for SocketCanFdPort {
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
    fn fd_frames_cross_to_socketcan_and_back() {
        let fd = CanFrame::fd_auto(0x8001, &[0x50; 32], true).unwrap();
        let slow = CanFrame::fd_auto(0x100, &[1; 12], false).unwrap();
        let classic = CanFrame::standard(0x00E, &[1, 2]).unwrap();
        for f in [fd, slow, classic] {
            let s = to_socketcan_any(&f).unwrap();
            assert_eq!(from_socketcan_any(&s), crate::can::Received::Frame(f));
        }
    }

    #[test]
    fn a_kernel_without_can_fd_says_what_is_missing() {
        match SocketCanFdPort::open("can0", 1_000_000, 5_000_000) {
            Err(e) => {
                let text = format!("{e:#}");
                if text.contains("no CAN sockets") {
                    assert!(text.contains("can_raw") && text.contains("fd on"), "{text}");
                    assert!(
                        text.contains("dbitrate 5000000") && text.contains("fdcanusb:"),
                        "{text}"
                    );
                }
            }
            Ok(p) => assert!(!p.is_bus_off()),
        }
    }
}
