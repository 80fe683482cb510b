//! The socket transports' two ends: Unix domain and UDP datagram sockets, a UDP message above
//! the datagram limit in fragments.

use super::peer::Watch;
use super::sides::{PingSide, PongSide};
use super::wire::{
    Header, STATE_LEN, STATE_STOP, TORQUE_LEN, Times, WireError, decode, filler, ping_state, pong_torque,
};
use super::{Payload, RECEIVE_TIMEOUT_NS, UDP_FRAGMENT, UDP_MAX_DATAGRAM, WAIT_SLICE, sanitize};
use anyhow::{Context, bail};
use std::io::ErrorKind;
use std::net::UdpSocket;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::time::Duration;
use twip_runtime::monotonic_now_ns;
use twip_shared_types::payload::{StateSample, TorqueSample};

/// The socket path of one side (`ping`, `pong`) of a UDS session.
pub(super) fn socket_path(scratch: &Path, run_id: &str, payload: Payload, side: &str) -> PathBuf {
    scratch.join(format!("{}-{}-{side}.sock", sanitize(run_id), payload.label()))
}

/// A connected datagram socket.
pub(super) enum Socket {
    Unix(UnixDatagram),
    Udp(UdpSocket),
}

impl Socket {
    fn send(&self, bytes: &[u8]) -> std::io::Result<usize> {
        match self {
            Socket::Unix(s) => s.send(bytes),
            Socket::Udp(s) => s.send(bytes),
        }
    }

    fn recv(&self, buf: &mut [u8]) -> std::io::Result<usize> {
        match self {
            Socket::Unix(s) => s.recv(buf),
            Socket::Udp(s) => s.recv(buf),
        }
    }

    fn set_read_timeout(&self, timeout: Duration) -> std::io::Result<()> {
        match self {
            Socket::Unix(s) => s.set_read_timeout(Some(timeout)),
            Socket::Udp(s) => s.set_read_timeout(Some(timeout)),
        }
    }
}

/// One side of a socket session: the socket, its receive buffer, and a message to send.
pub(super) struct SocketLink {
    pub(super) socket: Socket,
    /// UDP: messages above the datagram limit go in fragments.
    pub(super) fragmented: bool,
    /// Receive buffer, a little longer than any message, so that a longer one shows.
    pub(super) buf: Vec<u8>,
    /// The outgoing byte message (byte payloads).
    pub(super) out: Vec<u8>,
    pub(super) payload: Payload,
}

impl SocketLink {
    pub(super) fn new(socket: Socket, payload: Payload) -> anyhow::Result<Self> {
        socket
            .set_read_timeout(WAIT_SLICE)
            .context("cannot set the socket's receive timeout")?;
        let fragmented = matches!(socket, Socket::Udp(_));
        let longest = payload.request_len().max(payload.reply_len());
        Ok(Self {
            socket,
            fragmented,
            buf: vec![0; longest + 64],
            out: filler(payload.request_len()),
            payload,
        })
    }

    fn send_message(&self, bytes: &[u8]) -> anyhow::Result<()> {
        let send = |chunk: &[u8]| -> anyhow::Result<()> {
            let n = self.socket.send(chunk).context("send failed")?;
            if n != chunk.len() {
                bail!("sent {n} of {} bytes", chunk.len());
            }
            Ok(())
        };
        if self.fragmented && bytes.len() > UDP_MAX_DATAGRAM {
            bytes.chunks(UDP_FRAGMENT).try_for_each(send)
        } else {
            send(bytes)
        }
    }

    /// Receives one message of `expected` bytes into `buf`, by `deadline_ns`.
    fn recv_message(&mut self, expected: usize, deadline_ns: u64, watch: Watch) -> anyhow::Result<usize> {
        let mut got = 0;
        loop {
            let space = self.buf.get_mut(got..).unwrap_or_default();
            if space.is_empty() {
                bail!("a message longer than {expected} bytes");
            }
            match self.socket.recv(space) {
                Ok(n) => {
                    got += n;
                    let complete = !self.fragmented || expected <= UDP_MAX_DATAGRAM || got >= expected;
                    if complete || n == 0 {
                        break;
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                    ) =>
                {
                    if monotonic_now_ns() >= deadline_ns {
                        bail!("nothing received for {} s", RECEIVE_TIMEOUT_NS / 1_000_000_000);
                    }
                    watch.check()?;
                }
                Err(e) => return Err(e).context("receive failed"),
            }
        }
        if got != expected {
            return Err(WireError::Length { got, want: expected }.into());
        }
        Ok(got)
    }
}

impl PingSide for SocketLink {
    fn exchange(&mut self, seq: u64) -> anyhow::Result<Times> {
        let ping_sent_ns = monotonic_now_ns();
        let deadline = ping_sent_ns + RECEIVE_TIMEOUT_NS;
        match self.payload {
            Payload::Rig => {
                self.send_message(bytemuck::bytes_of(&ping_state(seq, ping_sent_ns, false)))?;
                loop {
                    let n = self.recv_message(TORQUE_LEN, deadline, Watch::NONE)?;
                    let ping_recv_ns = monotonic_now_ns();
                    let torque = decode::<TorqueSample>(self.buf.get(..n).unwrap_or_default())?;
                    if let Some(times) = Times::of_torque(seq, ping_sent_ns, &torque, ping_recv_ns) {
                        return Ok(times);
                    }
                }
            }
            Payload::Bytes(size) => {
                Header::ping(seq, ping_sent_ns).write_to(&mut self.out)?;
                self.send_message(&self.out)?;
                loop {
                    let n = self.recv_message(size, deadline, Watch::NONE)?;
                    let ping_recv_ns = monotonic_now_ns();
                    let echo = Header::read_from(self.buf.get(..n).unwrap_or_default())?;
                    if let Some(times) = Times::of_echo(seq, ping_sent_ns, &echo, ping_recv_ns) {
                        return Ok(times);
                    }
                }
            }
        }
    }

    fn stop(&mut self) -> anyhow::Result<()> {
        match self.payload {
            Payload::Rig => self.send_message(bytemuck::bytes_of(&ping_state(u64::MAX, monotonic_now_ns(), true))),
            Payload::Bytes(_) => {
                Header::stop().write_to(&mut self.out)?;
                self.send_message(&self.out)
            }
        }
    }
}

impl PongSide for SocketLink {
    fn echo(&mut self, watch: Watch) -> anyhow::Result<bool> {
        let deadline = monotonic_now_ns() + RECEIVE_TIMEOUT_NS;
        match self.payload {
            Payload::Rig => {
                let n = self.recv_message(STATE_LEN, deadline, watch)?;
                let recv_ns = monotonic_now_ns();
                let state = decode::<StateSample>(self.buf.get(..n).unwrap_or_default())?;
                if state.flags & STATE_STOP != 0 {
                    return Ok(false);
                }
                let torque = pong_torque(&state, recv_ns, monotonic_now_ns());
                self.send_message(bytemuck::bytes_of(&torque))?;
            }
            Payload::Bytes(size) => {
                let n = self.recv_message(size, deadline, watch)?;
                let recv_ns = monotonic_now_ns();
                let message = self.buf.get_mut(..n).unwrap_or_default();
                let header = Header::read_from(message)?;
                if header.is_stop() {
                    return Ok(false);
                }
                let echo = header.echo(recv_ns, monotonic_now_ns());
                echo.write_to(message)?;
                self.send_message(self.buf.get(..n).unwrap_or_default())?;
            }
        }
        Ok(true)
    }
}

/// Removes a file when dropped (socket paths).
pub(super) struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Binds a Unix datagram socket at `path`, replacing a stale socket file.
pub(super) fn bind_unix(path: &Path) -> anyhow::Result<(UnixDatagram, RemoveOnDrop)> {
    let _ = std::fs::remove_file(path);
    let socket =
        UnixDatagram::bind(path).with_context(|| format!("cannot bind a Unix socket at {}", path.display()))?;
    Ok((socket, RemoveOnDrop(path.to_owned())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn socket_paths_are_per_run_side_and_payload() {
        let scratch = Path::new("/work/out/bench/scratch");
        let ping = socket_path(scratch, "bench4242", Payload::Bytes(65536), "ping");
        assert_eq!(ping, scratch.join("bench4242-65536B-ping.sock"));
        assert_ne!(ping, socket_path(scratch, "bench4242", Payload::Bytes(65536), "pong"));
        assert_ne!(ping, socket_path(scratch, "bench4242", Payload::Rig, "ping"));
        // Within sun_path (108 bytes with the NUL) for a scratch folder of ordinary length.
        assert!(ping.as_os_str().len() < 108);
    }
}
