//! The launcher's preflight: what a run needs of its folder, checked before any process starts.
//!
//! A run whose Foxglove control is `"token"` without a usable `TWIP_CONTROL_TOKEN` is refused
//! here too, with what the token needs.
//!
//! A run that cannot record is worse than no run: the services would move the pendulum (and,
//! on hardware, the motors) with nothing written. So before it spawns anything the launcher
//! calls [`preflight`]: `rig.out_dir` must be creatable and writable (a probe file is created
//! and removed), and its file system must have room for the recording of the configured
//! duration ([`recording_estimate`]). `twip-rig doctor` runs the same checks.
//!
//! The pieces are separate so they can be tested without a full disk: [`check_space`] is pure,
//! [`probe_writable`] and [`free_space`] do the I/O.

use std::fmt;
use std::path::{Path, PathBuf};
use twip_config::Scenario;
use twip_shared_types::TimeNs;

/// Bytes the monitor records per state sample: a `state.csv` row (182 B measured) and an MCAP
/// message on the state channel (409 B), rounded up by ~8 % for longer numbers.
pub const STATE_SAMPLE_BYTES: u64 = 640;
/// Bytes the monitor records per torque command: a `torque.csv` row (186 B) and an MCAP message
/// (431 B), rounded up by ~9 %.
pub const TORQUE_SAMPLE_BYTES: u64 = 672;
/// Bytes per second of everything else recorded: timing statistics from two services at 4 Hz
/// (`stats.csv` grew 3.8 kB/s, the MCAP about as much), events.
pub const OTHER_BYTES_PER_S: u64 = 16 * 1024;
/// Room kept for what does not scale with the duration: summary.json, report.md, run.png, the
/// MCAP summary and index, the samples before the motion starts (0.34 MB measured in all).
pub const RESERVE_BYTES: u64 = 8 * 1024 * 1024;

/// Why a run cannot start in its folder.
#[derive(Debug, PartialEq)]
pub enum PreflightError {
    /// The folder cannot be created, or a file cannot be written in it.
    NotWritable {
        /// The folder (or the probe file in it).
        path: PathBuf,
        /// The OS error.
        error: String,
    },
    /// The file system's free space could not be read.
    NoStatfs {
        /// The folder.
        path: PathBuf,
        /// The OS error.
        error: String,
    },
    /// Less room than the recording needs.
    NoSpace {
        /// The folder.
        path: PathBuf,
        /// The estimated recording size plus the reserve, bytes.
        needed: u64,
        /// Free bytes available to this user.
        available: u64,
        /// Length of the run the estimate is for, s.
        duration_s: f64,
    },
}

impl fmt::Display for PreflightError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NotWritable { path, error } => write!(
                f,
                "rig.out_dir: cannot write in {}: {error}; choose a writable folder (--set rig.out_dir=DIR)",
                path.display()
            ),
            Self::NoStatfs { path, error } => {
                write!(
                    f,
                    "rig.out_dir: cannot read the free space of {}: {error}",
                    path.display()
                )
            }
            Self::NoSpace {
                path,
                needed,
                available,
                duration_s,
            } => write!(
                f,
                "rig.out_dir: {} has {} free ({available} bytes) but a {duration_s} s run needs about {} \
                 ({needed} bytes); free space, choose another folder (--set rig.out_dir=DIR) or shorten \
                 rig.duration_s",
                path.display(),
                mib(*available),
                mib(*needed),
            ),
        }
    }
}

impl std::error::Error for PreflightError {}

fn mib(bytes: u64) -> String {
    format!("{:.1} MiB", bytes as f64 / (1024.0 * 1024.0))
}

/// Checks that `scenario`'s run folder is writable and has room for its recording; creates the
/// folder if needed. Call it before spawning any service.
pub fn preflight(scenario: &Scenario) -> anyhow::Result<()> {
    // Foxglove control by token needs the token before anything starts (never its value here).
    if scenario.monitor.foxglove.is_some() {
        crate::foxglove::Access::from_env(scenario.monitor.foxglove_control).map_err(|e| anyhow::anyhow!(e))?;
    }
    let dir = &scenario.out_dir;
    std::fs::create_dir_all(dir).map_err(|e| PreflightError::NotWritable {
        path: dir.clone(),
        error: e.to_string(),
    })?;
    probe_writable(dir)?;
    let available = free_space(dir)?;
    check_space(dir, recording_estimate(scenario), available, scenario.duration_ns)?;
    Ok(())
}

/// Bytes a run of `scenario` records, the reserve included: per second, one state row and
/// message per sensor period, one torque row and message per control period and
/// [`OTHER_BYTES_PER_S`]; then [`RESERVE_BYTES`].
///
/// Calibration (release build, shipped scenario, runs of 2 s and 8 s): the folder grew by
/// 1.20 MB per second of run with state and torque at 1 kHz, and by 0.89 MB/s with the state
/// at 500 Hz; the per-sample figures above come from the differences. The estimate for the
/// shipped scenario is 1.33 MB/s, 10 % above the measurement; 4.8 GB for an hour.
pub fn recording_estimate(scenario: &Scenario) -> u64 {
    let per_s = |period_ns: TimeNs| 1_000_000_000u64.div_ceil(period_ns.max(1));
    let bytes_per_s = STATE_SAMPLE_BYTES * per_s(scenario.realtime.sensor_period_ns)
        + TORQUE_SAMPLE_BYTES * per_s(scenario.period_ns)
        + OTHER_BYTES_PER_S;
    // Until stopped: room for the first minute (the monitor stops the rig before the disk fills).
    let seconds = if scenario.until_stopped() {
        60
    } else {
        scenario.duration_ns.div_ceil(1_000_000_000)
    };
    bytes_per_s.saturating_mul(seconds).saturating_add(RESERVE_BYTES)
}

/// Ok when `available` bytes hold `needed`; else [`PreflightError::NoSpace`] for `dir`.
pub fn check_space(dir: &Path, needed: u64, available: u64, duration_ns: TimeNs) -> Result<(), PreflightError> {
    if available >= needed {
        Ok(())
    } else {
        Err(PreflightError::NoSpace {
            path: dir.to_owned(),
            needed,
            available,
            duration_s: duration_ns as f64 / 1e9,
        })
    }
}

/// Creates, writes and removes a probe file in the existing folder `dir`.
pub fn probe_writable(dir: &Path) -> Result<(), PreflightError> {
    use std::io::Write;
    let probe = dir.join(format!(".twip-preflight-{}", std::process::id()));
    let not_writable = |e: std::io::Error| PreflightError::NotWritable {
        path: probe.clone(),
        error: e.to_string(),
    };
    let written = std::fs::File::create_new(&probe).and_then(|mut f| f.write_all(b"twip").and_then(|()| f.sync_all()));
    let removed = std::fs::remove_file(&probe);
    written.map_err(not_writable)?;
    removed.map_err(not_writable)
}

/// Free bytes of the file system holding `dir`, as available to this user (statvfs f_bavail).
pub fn free_space(dir: &Path) -> Result<u64, PreflightError> {
    statvfs_available(dir).map_err(|e| PreflightError::NoStatfs {
        path: dir.to_owned(),
        error: e.to_string(),
    })
}

#[allow(unsafe_code)]
fn statvfs_available(dir: &Path) -> std::io::Result<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c_path = std::ffi::CString::new(dir.as_os_str().as_bytes())
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidInput, "the path contains a NUL byte"))?;
    // SAFETY: statvfs is a plain struct of integers, valid when zeroed.
    let mut buf: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c_path` is a NUL-terminated string and `buf` a writable statvfs, both alive for the call.
    let rc = unsafe { libc::statvfs(c_path.as_ptr(), &mut buf) };
    if rc != 0 {
        return Err(std::io::Error::last_os_error());
    }
    #[allow(clippy::useless_conversion)] // the field types differ between targets
    let (blocks, size) = (u64::from(buf.f_bavail), u64::from(buf.f_frsize));
    Ok(blocks.saturating_mul(size))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(overrides: &[&str]) -> Scenario {
        let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        match Scenario::paper().with_overrides(&overrides) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn the_estimate_scales_with_duration_and_rates() {
        let one = recording_estimate(&scenario(&["rig.duration_s=1"]));
        // 1 kHz state and torque for one second, by hand: 1000 × (640 + 672) + 16384, plus the reserve.
        assert_eq!(one, 1000 * (640 + 672) + 16384 + 8 * 1024 * 1024);
        // Not less than the 1.20 MB/s measured (see `recording_estimate`).
        assert!(one - RESERVE_BYTES >= 1_200_931);
        let hour = recording_estimate(&scenario(&["rig.duration_s=3600"]));
        assert_eq!(hour - RESERVE_BYTES, 3600 * (one - RESERVE_BYTES));
        let slow = recording_estimate(&scenario(&["rig.duration_s=1", "plant.sensor_period_s=0.002"]));
        assert_eq!(one - slow, 500 * 640);
    }

    #[test]
    fn too_little_space_names_the_folder_and_both_numbers() {
        let dir = Path::new("/data/runs/x");
        assert_eq!(check_space(dir, 100, 100, 1_000_000_000), Ok(()));
        let e = match check_space(dir, 5_000_000, 2_097_152, 25_000_000_000) {
            Ok(()) => panic!("2 MiB cannot hold 5 MB"),
            Err(e) => e,
        };
        let text = e.to_string();
        for word in [
            "rig.out_dir",
            "/data/runs/x",
            "5000000 bytes",
            "2097152 bytes",
            "2.0 MiB",
            "25 s",
        ] {
            assert!(text.contains(word), "{text:?} lacks {word:?}");
        }
    }

    #[test]
    fn a_folder_root_cannot_create_fails_with_the_os_error() {
        // Even root cannot create a folder in /proc.
        let s = scenario(&["rig.out_dir=/proc/twip-preflight-test/run"]);
        let text = match preflight(&s) {
            Ok(()) => panic!("/proc is not writable"),
            Err(e) => e.to_string(),
        };
        assert!(text.contains("/proc/twip-preflight-test/run"), "{text}");
        assert!(text.contains("rig.out_dir"), "{text}");
        assert!(text.contains("os error"), "{text}");
    }

    #[test]
    fn a_writable_folder_passes_and_keeps_no_probe() {
        let dir = match tempfile::tempdir() {
            Ok(d) => d,
            Err(e) => panic!("{e}"),
        };
        let out = dir.path().join("run");
        let s = scenario(&[&format!("rig.out_dir={}", out.display()), "rig.duration_s=1"]);
        if let Err(e) = preflight(&s) {
            panic!("{e}");
        }
        let left: Vec<_> = match std::fs::read_dir(&out) {
            Ok(entries) => entries.flatten().map(|e| e.file_name()).collect(),
            Err(e) => panic!("{e}"),
        };
        assert!(left.is_empty(), "{left:?}");
        assert!(free_space(&out).is_ok_and(|b| b > 0));
    }
}
