//! Where a process's log lines go: stderr, or a file while the terminal view is up.
//!
//! The rig's processes share one terminal; the monitor's ratatui view owns it while it is shown,
//! and any line written to stderr then lands in the middle of the view. While the view is up, the
//! launcher, the plant and the controller (their stderr opened on the file by the launcher) and
//! the monitor itself ([`divert`]) write into `<out_dir>/rig.log`, without ANSI colour codes;
//! [`restore`] goes back to stderr.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The log file of a run with the terminal view up.
pub const LOG_FILE: &str = "rig.log";

static DIVERTED: Mutex<Option<File>> = Mutex::new(None);

/// The path of the run's log file in `out_dir`.
pub fn log_path(out_dir: &Path) -> PathBuf {
    out_dir.join(LOG_FILE)
}

/// Opens `out_dir`/[`LOG_FILE`] for appending (created owner-only if missing).
pub fn open_log(out_dir: &Path) -> std::io::Result<File> {
    use std::os::unix::fs::OpenOptionsExt;
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .mode(0o600)
        .open(log_path(out_dir))
}

/// From now on this process's log lines go to `file`.
pub fn divert(file: File) {
    if let Ok(mut d) = DIVERTED.lock() {
        *d = Some(file);
    }
}

/// This process's log lines go to stderr again.
pub fn restore() {
    if let Ok(mut d) = DIVERTED.lock() {
        *d = None;
    }
}

/// The tracing writer: stderr, or the diverted file (colour codes stripped).
pub struct LogWriter;

impl Write for LogWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if let Ok(mut d) = DIVERTED.lock()
            && let Some(file) = d.as_mut()
        {
            file.write_all(&strip_ansi(buf))?;
            return Ok(buf.len());
        }
        std::io::stderr().write(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        if let Ok(mut d) = DIVERTED.lock()
            && let Some(file) = d.as_mut()
        {
            return file.flush();
        }
        std::io::stderr().flush()
    }
}

/// For `tracing_subscriber::fmt().with_writer(logs::writer)`.
pub fn writer() -> LogWriter {
    LogWriter
}

/// `bytes` without ANSI CSI escape sequences (ESC `[` parameters, final byte 0x40–0x7E).
pub fn strip_ansi(bytes: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == 0x1b && bytes.get(i + 1) == Some(&b'[') {
            i += 2;
            while i < bytes.len() && !(0x40..=0x7e).contains(&bytes[i]) {
                i += 1;
            }
            i += 1;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_codes_are_stripped_and_text_kept() {
        let coloured = b"\x1b[2m2026-12-18T10:00:00Z\x1b[0m \x1b[32m INFO\x1b[0m plant: \xcf\x86 = 0.1";
        assert_eq!(
            String::from_utf8_lossy(&strip_ansi(coloured)),
            "2026-12-18T10:00:00Z  INFO plant: φ = 0.1"
        );
        assert_eq!(strip_ansi(b"plain"), b"plain");
        assert_eq!(strip_ansi(b"cut \x1b[3"), b"cut ");
    }

    #[test]
    fn diverted_lines_go_to_the_file_and_back() {
        let dir = match tempfile::tempdir() {
            Ok(d) => d,
            Err(e) => panic!("{e}"),
        };
        let file = match open_log(dir.path()) {
            Ok(f) => f,
            Err(e) => panic!("{e}"),
        };
        divert(file);
        let _ = LogWriter.write(b"\x1b[31mERROR\x1b[0m into the file\n");
        restore();
        let _ = LogWriter.write(b"");
        let text = std::fs::read_to_string(log_path(dir.path())).unwrap_or_default();
        assert_eq!(text, "ERROR into the file\n");
    }
}
