//! No service outlives its launcher.
//!
//! The launcher passes its pid to each child in [`LAUNCHER_PID_ENV`]. A child asks the kernel
//! to send it SIGTERM when the launcher dies (`PR_SET_PDEATHSIG`), which the Ctrl-C handler turns
//! into a clean stop: the plant latches zero torque, the controller stops commanding, the
//! monitor closes its files. The launcher may have died before the request took effect, so the
//! child checks its parent once right after, and [`launcher_lost`] tells a stopping service why
//! it stops.

use std::sync::OnceLock;

/// The environment variable that carries the launcher's pid to its children.
pub const LAUNCHER_PID_ENV: &str = "TWIP_LAUNCHER_PID";

static LAUNCHER_PID: OnceLock<Option<u32>> = OnceLock::new();

/// The launcher's pid, when this process was started by one.
pub fn launcher_pid() -> Option<u32> {
    *LAUNCHER_PID.get_or_init(|| std::env::var(LAUNCHER_PID_ENV).ok().and_then(|v| v.parse().ok()))
}

/// Arranges for SIGTERM when the launcher dies. Errors when the launcher is already gone.
pub fn watch_launcher() -> anyhow::Result<()> {
    let Some(pid) = launcher_pid() else {
        return Ok(()); // started by hand: nobody to watch
    };
    set_parent_death_signal();
    if launcher_lost() {
        anyhow::bail!("the launcher (pid {pid}) exited before this service started");
    }
    Ok(())
}

/// True when this process was started by a launcher that is no longer its parent (it died).
pub fn launcher_lost() -> bool {
    launcher_pid().is_some_and(|pid| parent_pid() != pid)
}

/// The event a stopping service reports: its launcher is gone, or it was asked to stop.
pub fn stop_event() -> twip_shared_types::payload::EventKind {
    if launcher_lost() {
        twip_shared_types::payload::EventKind::LauncherLost
    } else {
        twip_shared_types::payload::EventKind::Stopped
    }
}

#[allow(unsafe_code)]
fn parent_pid() -> u32 {
    // SAFETY: getppid(2) has no preconditions and cannot fail.
    let pid = unsafe { libc::getppid() };
    u32::try_from(pid).unwrap_or(0)
}

#[allow(unsafe_code)]
fn set_parent_death_signal() {
    // SAFETY: prctl(PR_SET_PDEATHSIG, sig) takes a signal number and changes only this
    // process's own attribute; it has no memory-safety preconditions.
    let rc = unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong, 0, 0, 0) };
    if rc != 0 {
        tracing::warn!(
            "cannot ask for SIGTERM on the launcher's death: {}",
            std::io::Error::last_os_error()
        );
    }
}
