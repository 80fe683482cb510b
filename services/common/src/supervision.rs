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

/// True when this process was started by a launcher that died: it is no longer the parent, or
/// it is exiting. The kernel sends the death signal when the launcher's thread that spawned this
/// process exits; while the launcher's other threads are still exiting, the parent is the same
/// process, already a zombie.
pub fn launcher_lost() -> bool {
    launcher_pid().is_some_and(|pid| parent_pid() != pid || !alive(pid))
}

/// True while `pid` exists and is neither a zombie nor dead (`/proc/<pid>/stat`).
fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|stat| {
            // The command name is in parentheses and may contain spaces: the state follows the last ')'.
            let state = stat.rsplit_once(')')?.1.trim_start().chars().next()?;
            Some(!matches!(state, 'Z' | 'X' | 'x'))
        })
        .unwrap_or(false)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_zombie_or_gone_process_is_not_alive() {
        assert!(alive(std::process::id()));
        let Ok(mut child) = std::process::Command::new("true").spawn() else {
            panic!("cannot run true");
        };
        let pid = child.id();
        // Not reaped yet: a zombie once it exited.
        let mut zombie = false;
        for _ in 0..500 {
            if !alive(pid) {
                zombie = true;
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
        let _ = child.wait();
        assert!(zombie, "an exited, unreaped child is no live launcher");
        assert!(!alive(pid), "a reaped one neither");
        assert!(!alive(u32::MAX));
    }
}
