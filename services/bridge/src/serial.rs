//! Opening the serial port of a device: raw 8N1, exclusive, non-blocking reads; waiting on
//! several descriptors at once; a warning when a USB-serial chip's latency timer would delay
//! every sample.

use anyhow::Context;
use serialport::TTYPort;
use std::io::{ErrorKind, Read, Write};
use std::path::Path;
use std::time::Duration;

/// Opens `port` at `baud`.
pub fn open(port: &Path, baud: u32) -> anyhow::Result<TTYPort> {
    let name = port.to_string_lossy().into_owned();
    // A pseudo-terminal (the emulator) stays open on its other side across runs, so an exclusive
    // TIOCEXCL would outlive this process and lock the next run out: share it.
    let is_pty = std::fs::canonicalize(port).is_ok_and(|p| p.starts_with("/dev/pts"));
    let tty = serialport::new(&name, baud)
        // Reads never wait: the bridge sleeps in [`wait_readable`] until bytes come, so a read
        // cannot hold back a command that falls due.
        .timeout(Duration::ZERO)
        .exclusive(!is_pty)
        .open_native()
        .with_context(|| {
            format!(
                "cannot open the serial port {name} (plant.hardware.port) at {baud} baud: is the device \
                 connected, and may this user open it (group dialout)?"
            )
        })?;
    // What the device sent before we listened is stale.
    let _ = serialport::SerialPort::clear(&tty, serialport::ClearBuffer::Input);
    warn_latency_timer(port);
    Ok(tty)
}

/// Warns when `port` is a USB-serial chip whose latency timer is above 1 ms.
pub fn warn_latency_timer(port: &Path) {
    let resolved = std::fs::canonicalize(port).unwrap_or_else(|_| port.to_owned());
    let Some(name) = resolved.file_name().and_then(|n| n.to_str()) else {
        return;
    };
    let timer = format!("/sys/bus/usb-serial/devices/{name}/latency_timer");
    if let Ok(text) = std::fs::read_to_string(&timer)
        && let Ok(ms) = text.trim().parse::<u32>()
        && ms > 1
    {
        tracing::warn!(
            "{name}: the USB-serial latency timer is {ms} ms, so samples arrive up to {ms} ms late; \
             set it to 1 ms: echo 1 | sudo tee {timer}"
        );
    }
}

/// Reads what is available into `buf` (nothing on a timeout); an error is a lost device.
pub fn read_some(port: &mut TTYPort, buf: &mut [u8]) -> std::io::Result<usize> {
    match port.read(buf) {
        Ok(n) => Ok(n),
        Err(e)
            if matches!(
                e.kind(),
                ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
            ) =>
        {
            Ok(0)
        }
        Err(e) => Err(e),
    }
}

/// Sleeps until one of `fds` is readable (or hung up) or `timeout_ns` passed, with the
/// nanosecond resolution of `ppoll` (`poll` rounds to milliseconds); each `revents` says which.
/// An interrupted wait returns early with none set.
#[allow(unsafe_code)]
pub fn wait_readable(fds: &mut [libc::pollfd], timeout_ns: u64) -> std::io::Result<()> {
    for fd in fds.iter_mut() {
        fd.events = libc::POLLIN;
        fd.revents = 0;
    }
    let timeout = libc::timespec {
        tv_sec: (timeout_ns / 1_000_000_000).min(i32::MAX as u64) as libc::time_t,
        tv_nsec: (timeout_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: `fds` is a valid, exclusively borrowed array of `fds.len()` pollfd structs and
    // `timeout` outlives the call; no signal mask is passed.
    let n = unsafe { libc::ppoll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, &timeout, std::ptr::null()) };
    if n < 0 {
        let e = std::io::Error::last_os_error();
        if e.kind() == ErrorKind::Interrupted {
            return Ok(());
        }
        return Err(e);
    }
    Ok(())
}

/// `fd` in a [`wait_readable`] set (a negative `fd` is not waited on).
pub fn pollfd(fd: std::os::fd::RawFd) -> libc::pollfd {
    libc::pollfd {
        fd,
        events: 0,
        revents: 0,
    }
}

/// Sleeps until `until_ns` (`CLOCK_MONOTONIC`) or until one of `fds` is readable; a failed wait
/// sleeps the whole time.
pub fn sleep_or_readable(fds: &mut [libc::pollfd], until_ns: u64) {
    let now = twip_runtime::monotonic_now_ns();
    if wait_readable(fds, until_ns.saturating_sub(now)).is_err() {
        twip_runtime::sleep_until_ns(until_ns);
    }
}

/// `fd` of a [`wait_readable`] set has bytes to read, or its peer hung up (the read says which).
pub fn is_readable(fd: &libc::pollfd) -> bool {
    fd.revents & (libc::POLLIN | libc::POLLHUP | libc::POLLERR) != 0
}

/// Writes all of `bytes`.
pub fn write_all(port: &mut TTYPort, bytes: &[u8]) -> std::io::Result<()> {
    if bytes.is_empty() {
        return Ok(());
    }
    port.write_all(bytes)
}
