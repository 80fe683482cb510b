//! Opening the serial port of a device: raw 8N1, exclusive, non-blocking reads with a short
//! timeout; a warning when a USB-serial chip's latency timer would delay every sample.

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
        .timeout(Duration::from_micros(200))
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

/// Writes all of `bytes`.
pub fn write_all(port: &mut TTYPort, bytes: &[u8]) -> std::io::Result<()> {
    if bytes.is_empty() {
        return Ok(());
    }
    port.write_all(bytes)
}
