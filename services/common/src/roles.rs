//! One owner per role: each role of a rig is held by exactly one process, and every sample a
//! process accepts comes from the publisher of the role's holder.
//!
//! A process takes its role with [`RoleClaim::take`]: an exclusive `flock` on
//! `<rig's private dir>/roles/<role>.lock`. The kernel drops the lock when the process dies, even
//! by SIGKILL, so a claim never goes stale, and a second process asking for a held role is
//! refused at start with the holder's pid. Once its ports exist, the holder writes their iceoryx2
//! publisher ids into the file ([`RoleClaim::announce`]).
//!
//! A receiver checks each sample's publisher id (from iceoryx2's sample header) against the
//! claim of the role that must send it ([`Origin`]). It arms with the first id the claim names
//! and never changes: a sample from any other publisher (a process that bypassed the claim, or a
//! restarted peer it did not arm with) is rejected and counted, never used.

use crate::transport::{Sub, private_dir};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use twip_shared_types::payload::Role;

/// Why a role could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum ClaimError {
    /// Another live process holds the role.
    #[error(
        "rig {rig:?}: the {role} role is held by {holder}; stop that process, or give this rig another rig.name \
         (claim file {path})",
        role = role.name(),
        holder = describe_holder(*pid),
        path = path.display()
    )]
    Held {
        /// The rig.
        rig: String,
        /// The role.
        role: Role,
        /// The holder's pid, when its claim file names one.
        pid: Option<u32>,
        /// The claim file.
        path: PathBuf,
    },
    /// The claim file could not be created or locked.
    #[error("rig {rig:?}: cannot take the {role} role: {path}: {source}", role = role.name(), path = path.display())]
    Io {
        /// The rig.
        rig: String,
        /// The role.
        role: Role,
        /// The claim file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

fn describe_holder(pid: Option<u32>) -> String {
    match pid {
        Some(pid) => match std::fs::read(format!("/proc/{pid}/cmdline")) {
            Ok(cmdline) => {
                let words: Vec<String> = cmdline
                    .split(|&b| b == 0)
                    .filter(|w| !w.is_empty())
                    .take(3)
                    .map(|w| String::from_utf8_lossy(w).into_owned())
                    .collect();
                format!("pid {pid} ({})", words.join(" "))
            }
            Err(_) => format!("pid {pid}"),
        },
        None => "another process".into(),
    }
}

/// What a claim file says: who holds the role and the ids of its publishers.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ClaimRecord {
    /// The holder's process id.
    pub pid: u32,
    /// The role's name.
    pub role: String,
    /// Stream name (`state`, `torque`, ...) → iceoryx2 publisher id, decimal.
    pub publishers: BTreeMap<String, String>,
}

impl ClaimRecord {
    /// The publisher id the holder announced for `stream`.
    pub fn publisher(&self, stream: &str) -> Option<u128> {
        self.publishers.get(stream).and_then(|s| s.parse().ok())
    }
}

/// A held role; dropping it (or the process dying) releases it.
#[derive(Debug)]
pub struct RoleClaim {
    file: File,
    record: ClaimRecord,
}

/// The claim file of `role` in the rig `rig_name` (its directory made when `create`).
pub fn claim_path(rig_name: &str, role: Role, create: bool) -> Option<PathBuf> {
    Some(
        private_dir(rig_name, create)?
            .join("roles")
            .join(format!("{}.lock", role.name())),
    )
}

impl RoleClaim {
    /// Takes `role` in the rig `rig_name`, or says who holds it.
    pub fn take(rig_name: &str, role: Role) -> Result<Self, ClaimError> {
        let path = claim_path(rig_name, role, true).ok_or_else(|| ClaimError::Io {
            rig: rig_name.to_owned(),
            role,
            path: PathBuf::from("<no private directory>"),
            source: std::io::Error::other("this user has no private directory for rigs (see the warnings above)"),
        })?;
        let io = |source| ClaimError::Io {
            rig: rig_name.to_owned(),
            role,
            path: path.clone(),
            source,
        };
        if let Some(dir) = path.parent() {
            std::fs::DirBuilder::new()
                .recursive(true)
                .mode(0o700)
                .create(dir)
                .map_err(io)?;
        }
        let mut file = crate::shm::open_private_file(&path).map_err(io)?;
        // A reader's brief shared lock (see `holder`) must not pass for a holder: retry briefly.
        let mut attempts = 0;
        loop {
            match file.try_lock() {
                Ok(()) => break,
                Err(TryLockError::WouldBlock) if attempts < 20 => {
                    attempts += 1;
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
                Err(TryLockError::WouldBlock) => {
                    return Err(ClaimError::Held {
                        rig: rig_name.to_owned(),
                        role,
                        pid: read_record(&mut file).map(|r| r.pid),
                        path,
                    });
                }
                Err(TryLockError::Error(e)) => return Err(io(e)),
            }
        }
        let mut claim = Self {
            file,
            record: ClaimRecord {
                pid: std::process::id(),
                role: role.name().to_owned(),
                publishers: BTreeMap::new(),
            },
        };
        claim.write().map_err(io)?;
        Ok(claim)
    }

    /// Announces the holder's publishers (stream name, iceoryx2 publisher id): receivers accept
    /// each stream only from its publisher. Call it once, after creating the ports and before the
    /// first send, so that no reader ever sees a sample before the id that vouches for it.
    pub fn announce(&mut self, publishers: &[(&str, u128)]) -> std::io::Result<()> {
        for (stream, id) in publishers {
            self.record.publishers.insert((*stream).to_owned(), id.to_string());
        }
        self.write()
    }

    fn write(&mut self) -> std::io::Result<()> {
        let text = serde_json::to_string(&self.record).map_err(std::io::Error::other)? + "\n";
        self.file.set_len(0)?;
        self.file.rewind()?;
        self.file.write_all(text.as_bytes())?;
        self.file.flush()
    }
}

fn read_record(file: &mut File) -> Option<ClaimRecord> {
    let mut text = String::new();
    file.rewind().ok()?;
    file.read_to_string(&mut text).ok()?;
    serde_json::from_str(&text).ok()
}

/// The record of the live process holding `role` in `rig_name`; `None` when nobody holds it.
pub fn holder(rig_name: &str, role: Role) -> Option<ClaimRecord> {
    holder_at(&claim_path(rig_name, role, false)?)
}

fn holder_at(path: &Path) -> Option<ClaimRecord> {
    let mut file = OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
        .ok()?;
    match file.try_lock_shared() {
        // Nobody holds it: a file left by a process that has exited.
        Ok(()) => {
            let _ = file.unlock();
            None
        }
        Err(TryLockError::WouldBlock) => read_record(&mut file),
        Err(TryLockError::Error(_)) => None,
    }
}

/// The roles of a rig that a live process holds now, with their records.
pub fn held_roles(rig_name: &str) -> Vec<(Role, ClaimRecord)> {
    [Role::Launcher, Role::Plant, Role::Controller, Role::Monitor]
        .into_iter()
        .filter_map(|role| holder(rig_name, role).map(|r| (role, r)))
        .collect()
}

/// Accepts the samples of one stream only from the publisher the role's holder announced.
#[derive(Debug)]
pub struct Origin {
    rig_name: String,
    role: Role,
    stream: &'static str,
    armed: Option<u128>,
    /// The last publisher id found not to be the holder's (looked up once, not per sample).
    last_foreign: Option<u128>,
    /// Samples rejected because they came from another publisher.
    pub foreign: u64,
    /// Distinct foreign publishers seen (counted when a new one shows up).
    pub foreign_publishers: u64,
    next_arm_ns: u64,
    arm_retry_ns: u64,
}

/// How soon a receiver not yet armed looks at the holder's claim again, ns (doubling to 1 s).
pub const ARM_RETRY_NS: u64 = 20_000_000;

/// What [`Origin::check`] decided about one sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OriginCheck {
    /// From the publisher the receiver armed with.
    Accepted,
    /// From another publisher; `first` when this publisher was not seen before.
    Foreign {
        /// The first sample of a publisher not seen before.
        first: bool,
    },
}

impl Origin {
    /// Expects `stream` of the rig `rig_name` from the holder of `role`.
    pub fn new(rig_name: &str, role: Role, stream: &'static str) -> Self {
        Self {
            rig_name: rig_name.to_owned(),
            role,
            stream,
            armed: None,
            last_foreign: None,
            foreign: 0,
            foreign_publishers: 0,
            next_arm_ns: 0,
            arm_retry_ns: ARM_RETRY_NS / 2,
        }
    }

    /// True once the holder's publisher is known.
    pub fn is_armed(&self) -> bool {
        self.armed.is_some()
    }

    /// Arms now if the holder has announced its publisher, trying at most every
    /// [`ARM_RETRY_NS`]: a receiver arms while the holder lives, so that the holder's last
    /// samples still count after it exited (its claim is gone then).
    pub fn arm_pending(&mut self, now_ns: u64) {
        if self.armed.is_none() && now_ns >= self.next_arm_ns {
            // Back off to a second for a role that does not send this stream at all.
            self.arm_retry_ns = (self.arm_retry_ns * 2).clamp(ARM_RETRY_NS, 1_000_000_000);
            self.next_arm_ns = now_ns + self.arm_retry_ns;
            self.arm();
        }
    }

    /// Arms now if the holder has announced its publisher; true when armed.
    pub fn arm(&mut self) -> bool {
        if self.armed.is_none() {
            self.armed = holder(&self.rig_name, self.role).and_then(|r| r.publisher(self.stream));
        }
        self.armed.is_some()
    }

    /// Decides on a sample from `publisher`.
    pub fn check(&mut self, publisher: u128) -> OriginCheck {
        if self.armed == Some(publisher) {
            return OriginCheck::Accepted;
        }
        if self.armed.is_none() && self.last_foreign != Some(publisher) && self.arm() && self.armed == Some(publisher) {
            return OriginCheck::Accepted;
        }
        self.foreign += 1;
        let first = self.last_foreign != Some(publisher);
        if first {
            self.foreign_publishers += 1;
            self.last_foreign = Some(publisher);
            tracing::error!(
                "rig {:?}: rejected a {} sample from publisher {publisher:#x}, which is not the {}'s{}",
                self.rig_name,
                self.stream,
                self.role.name(),
                match self.armed {
                    Some(armed) => format!(" (armed with {armed:#x})"),
                    None => " (the role has not announced one)".into(),
                }
            );
        }
        OriginCheck::Foreign { first }
    }

    /// Drains `subscriber`: `each` gets every sample from the armed publisher, `foreign` every
    /// other (with `first` for a new publisher). Returns how many samples were read.
    pub fn drain<T: iceoryx2::prelude::ZeroCopySend + Debug + Copy + 'static>(
        &mut self,
        subscriber: &Sub<T>,
        mut each: impl FnMut(T),
        mut foreign: impl FnMut(T, bool),
    ) -> usize {
        crate::transport::drain_with_origin(subscriber, |value, publisher| match self.check(publisher) {
            OriginCheck::Accepted => each(value),
            OriginCheck::Foreign { first } => foreign(value, first),
        })
    }
}

/// One [`Origin`] per role for a stream that several roles send (heartbeats, events, stats):
/// a sample counts only when it comes from the holder of the role it names.
#[derive(Debug)]
pub struct RoleOrigins {
    origins: [Origin; 4],
    /// Samples that named no known role.
    pub unknown_role: u64,
}

impl RoleOrigins {
    /// Expects `stream` of the rig `rig_name` from each role's holder.
    pub fn new(rig_name: &str, stream: &'static str) -> Self {
        let origin = |role| Origin::new(rig_name, role, stream);
        Self {
            origins: [
                origin(Role::Controller),
                origin(Role::Plant),
                origin(Role::Monitor),
                origin(Role::Launcher),
            ],
            unknown_role: 0,
        }
    }

    /// Decides on a sample from `publisher` that says it comes from the role coded `role_code`.
    pub fn check(&mut self, role_code: u32, publisher: u128) -> OriginCheck {
        match Role::from_code(role_code) {
            Some(role) => self.origins[role as usize - 1].check(publisher),
            None => {
                self.unknown_role += 1;
                OriginCheck::Foreign { first: false }
            }
        }
    }

    /// Arms `role`'s origin now if its holder has announced the stream; true when armed.
    pub fn arm(&mut self, role: Role) -> bool {
        self.origins[role as usize - 1].arm()
    }

    /// Arms every role's origin whose holder has announced (see [`Origin::arm_pending`]).
    pub fn arm_pending(&mut self, now_ns: u64) {
        for o in &mut self.origins {
            o.arm_pending(now_ns);
        }
    }

    /// Samples rejected as foreign, over all roles.
    pub fn foreign(&self) -> u64 {
        self.unknown_role + self.origins.iter().map(|o| o.foreign).sum::<u64>()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    fn rig(tag: &str) -> String {
        format!("roles{}_{tag}", std::process::id())
    }

    #[test]
    fn a_held_role_is_refused_with_the_holders_pid_and_freed_on_drop() {
        let name = rig("held");
        let first = RoleClaim::take(&name, Role::Controller).unwrap();
        // flock locks belong to the open file description: a second open in this process
        // conflicts like another process would.
        let err = RoleClaim::take(&name, Role::Controller).unwrap_err();
        match &err {
            ClaimError::Held { pid, role, .. } => {
                assert_eq!(*pid, Some(std::process::id()));
                assert_eq!(*role, Role::Controller);
            }
            other => panic!("expected Held, got {other:?}"),
        }
        let message = err.to_string();
        assert!(message.contains(&name) && message.contains("controller role") && message.contains("pid"));
        // Other roles are free.
        let plant = RoleClaim::take(&name, Role::Plant).unwrap();
        drop(first);
        let again = RoleClaim::take(&name, Role::Controller).unwrap();
        drop((again, plant));
        crate::transport::remove_rig_files(&name);
    }

    #[test]
    fn the_holder_is_known_only_while_it_holds_and_origin_arms_on_its_id() {
        let name = rig("origin");
        assert!(holder(&name, Role::Plant).is_none());
        let mut claim = RoleClaim::take(&name, Role::Plant).unwrap();
        let mut origin = Origin::new(&name, Role::Plant, "state");
        assert!(!origin.arm(), "nothing announced yet");
        assert_eq!(origin.check(7), OriginCheck::Foreign { first: true });
        claim.announce(&[("state", 42), ("events", 44)]).unwrap();
        assert_eq!(holder(&name, Role::Plant).unwrap().publisher("state"), Some(42));
        assert_eq!(origin.check(42), OriginCheck::Accepted);
        assert_eq!(origin.check(7), OriginCheck::Foreign { first: false });
        assert_eq!(
            origin.check(44),
            OriginCheck::Foreign { first: true },
            "another stream's id"
        );
        assert_eq!(origin.check(42), OriginCheck::Accepted);
        assert_eq!((origin.foreign, origin.foreign_publishers), (3, 2));
        drop(claim);
        assert!(holder(&name, Role::Plant).is_none(), "a released claim names nobody");
        // A new holder with another id is not accepted by a receiver armed with the old one.
        let mut second = RoleClaim::take(&name, Role::Plant).unwrap();
        second.announce(&[("state", 43)]).unwrap();
        assert_eq!(origin.check(43), OriginCheck::Foreign { first: true });
        crate::transport::remove_rig_files(&name);
    }
}
