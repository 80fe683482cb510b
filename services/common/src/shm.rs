//! Where a rig's iceoryx2 resources live, what they are called, and checks that nobody else owns
//! or can write them.
//!
//! What iceoryx2 0.10 does by itself, and why this module exists:
//! - Node ids come from a counter in one POSIX shared-memory file per prefix,
//!   `/dev/shm/<prefix><hash>_node.0_10_0.global_mgmt`. `GlobalManagementSegment::open_or_create`
//!   (iceoryx2 `src/node/global_management_segment.rs:54`) builds it with
//!   `.enable_global_access(true)`, so iceoryx2-cal's `posix_shared_memory::Builder::init_impl`
//!   (`src/dynamic_storage/posix_shared_memory.rs:377-383`) `fchmod`s it to
//!   `FINAL_PERMISSIONS_GLOBAL_ACCESS` (line 85: rw for owner, group and others, 0666; the umask
//!   does not apply), and `has_ownership(false)` keeps it forever. Anyone may write it, and a file
//!   of another user at that name (pre-created, or with a wrong version word) makes every node
//!   creation fail (`unique_system_id.rs:35` → `node/mod.rs:1601`,
//!   `UnableToGenerateUniqueNodeId`). No configuration key changes this; everything else iceoryx2
//!   puts in `/dev/shm` is 0600.
//! - Every missing directory of the root path is made with iceoryx2-cal
//!   `static_storage/file.rs:73` `DIR_PERMISSIONS` (0750; `Directory::create` applies it to each
//!   missing component), so a `/tmp/iceoryx2` made by root locks every other user out.
//!
//! So each user's rigs live in a private directory of their own, `<base>` (0700, checked to be
//! theirs and not a symlink): `<base>/<rig>/` keeps the rig's token, lock and lease files,
//! `<base>/i.<token>/` is iceoryx2's root path, and every file name starts with
//! `twip_u<uid>_<rig>.<token>_`. The random token means nobody can pre-create the names of a rig
//! not yet run; the node-id file is made here, before iceoryx2 looks for it, through the same
//! iceoryx2-cal builder with owner-only access. A foreign or writable file at one of the rig's
//! names is reported with path, owner and the command that clears it, and the rig moves to a
//! fresh token when none of its processes runs (each process holds a shared `flock` lease).

pub mod leftovers;

use anyhow::{Context, anyhow};
use iceoryx2::prelude::*;
use iceoryx2_cal::dynamic_storage::posix_shared_memory::{Configuration, Storage};
use iceoryx2_cal::dynamic_storage::{DynamicStorage, DynamicStorageBuilder, DynamicStorageCreateError};
use iceoryx2_cal::named_concept::{NamedConceptBuilder, NamedConceptConfiguration};
use std::fmt;
use std::fs::{DirBuilder, File, OpenOptions};
use std::io::{ErrorKind, Read, Write};
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The directory POSIX shared memory lives in.
pub const SHM_DIR: &str = "/dev/shm";

/// Characters in a token: 5 bits each.
const TOKEN_ALPHABET: &[u8; 32] = b"abcdefghijklmnopqrstuvwxyz234567";
/// Characters of a token (40 random bits).
pub const TOKEN_LEN: usize = 8;

/// The type name iceoryx2 0.10 hashes into the node-id file's name
/// (`core::any::type_name` of its `GlobalManagementSegment` state).
const NODE_COUNTER_TYPE_NAME: &str = "iceoryx2::node::global_management_segment::State";
/// The name iceoryx2 gives the node-id storage before prefix and suffix.
const NODE_COUNTER_NAME: &[u8] = b"node";

/// Leases on the rigs this process uses: shared locks held to the end of the process, so no other
/// process moves a running rig to a new token.
static LEASES: Mutex<Vec<File>> = Mutex::new(Vec::new());

/// A rig's iceoryx2 place: its private root path and its file prefix.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RigShm {
    /// iceoryx2's root path for this rig: `<base>/i.<token>` in the user's private directory.
    pub root: PathBuf,
    /// The prefix of every file iceoryx2 makes for this rig, in `/dev/shm` and under `root`.
    pub prefix: String,
}

/// A file or directory in a rig's way that another user owns or may write.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Problem {
    /// The path.
    pub path: PathBuf,
    /// Its owner's uid and its mode bits (type bits dropped), when it could be read.
    pub stat: Option<(u32, u32)>,
    /// What is wrong with it.
    pub what: String,
    /// The command that clears it.
    pub fix: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.path.display())?;
        if let Some((owner, mode)) = self.stat {
            write!(f, " (owner {}, mode {mode:04o})", owner_label(owner))?;
        }
        write!(f, " {}; clear it with `{}`", self.what, self.fix)
    }
}

/// The effective uid of this process.
#[allow(unsafe_code)]
pub fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// The prefix of a rig's files: user, rig name, token. The '.' cannot occur in a rig name, so no
/// rig's prefix starts with another's. Its length is `17 + digits(uid) + len(rig)`.
pub fn prefix(uid: u32, rig_name: &str, token: &str) -> String {
    format!("{}{token}_", rig_stem(uid, rig_name))
}

/// What every prefix of this user's rig starts with, whatever its token.
fn rig_stem(uid: u32, rig_name: &str) -> String {
    format!("twip_u{uid}_{rig_name}.")
}

/// `N` bytes from /dev/urandom.
pub fn random_bytes<const N: usize>() -> anyhow::Result<[u8; N]> {
    let mut bytes = [0u8; N];
    File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .context("cannot read /dev/urandom")?;
    Ok(bytes)
}

/// A token from 5 random bytes.
pub fn token_from_bytes(bytes: [u8; 5]) -> String {
    let bits = bytes.iter().fold(0u64, |acc, &b| (acc << 8) | u64::from(b));
    (0..TOKEN_LEN)
        .map(|i| TOKEN_ALPHABET[((bits >> (35 - 5 * i)) & 31) as usize] as char)
        .collect()
}

/// True for a string [`token_from_bytes`] can make.
pub fn is_token(s: &str) -> bool {
    s.len() == TOKEN_LEN && s.bytes().all(|b| TOKEN_ALPHABET.contains(&b))
}

/// True for a name `rig.name` allows: it becomes a directory and a file-name part as is.
pub fn is_rig_name(rig_name: &str) -> bool {
    !rig_name.is_empty()
        && rig_name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// True when `file_name` (in `/dev/shm`) belongs to `rig_name` of `uid`, under any token.
pub fn is_rig_file(file_name: &str, uid: u32, rig_name: &str) -> bool {
    file_name
        .strip_prefix(&rig_stem(uid, rig_name))
        .and_then(|rest| rest.get(..TOKEN_LEN + 1))
        .is_some_and(|head| head.ends_with('_') && is_token(&head[..TOKEN_LEN]))
}

/// What is wrong with a directory that should be `uid`'s own, from its `lstat`; `None` if fine.
/// (One of `uid`'s own with looser modes is tightened to 0700 rather than refused.)
pub fn judge_dir(is_symlink: bool, is_dir: bool, owner: u32, uid: u32) -> Option<&'static str> {
    if is_symlink {
        Some("is a symbolic link, not a directory of this user")
    } else if !is_dir {
        Some("is not a directory")
    } else if owner != uid {
        Some("belongs to another user")
    } else {
        None
    }
}

/// What is wrong with a file at one of the rig's names, from its `lstat`; `None` if fine.
pub fn judge_file(is_file: bool, owner: u32, mode: u32, uid: u32) -> Option<&'static str> {
    if !is_file {
        Some("is not a regular file")
    } else if owner != uid {
        Some("belongs to another user")
    } else if mode & 0o022 != 0 {
        Some("may be written by other users")
    } else {
        None
    }
}

/// The command that removes `path`, owned by `owner`, for user `uid`: `sudo` when it is another
/// user's and `uid` is not root, `-r` for a directory.
pub fn fix_command(path: &Path, is_dir: bool, owner: u32, uid: u32) -> String {
    format!(
        "{}rm -{}f -- {}",
        if uid == 0 || owner == uid { "" } else { "sudo " },
        if is_dir { "r" } else { "" },
        path.display()
    )
}

/// The name of `uid` in an `/etc/passwd` text.
pub fn user_name_in(passwd: &str, uid: u32) -> Option<String> {
    passwd.lines().find_map(|line| {
        let mut fields = line.split(':');
        let name = fields.next()?;
        let id: u32 = fields.nth(1)?.parse().ok()?;
        (id == uid).then(|| name.to_owned())
    })
}

/// "name (uid N)" or "uid N".
fn owner_label(uid: u32) -> String {
    match std::fs::read_to_string("/etc/passwd")
        .ok()
        .and_then(|p| user_name_in(&p, uid))
    {
        Some(name) => format!("{name} (uid {uid})"),
        None => format!("uid {uid}"),
    }
}

/// The problem `what` with `path`, given its `lstat`.
fn problem_at(path: &Path, meta: &std::fs::Metadata, what: &str) -> Problem {
    Problem {
        path: path.to_owned(),
        stat: Some((meta.uid(), meta.mode() & 0o7777)),
        what: what.to_owned(),
        fix: fix_command(path, meta.is_dir(), meta.uid(), euid()),
    }
}

/// Makes sure `path` is a directory of `uid` that only `uid` can enter: creates it 0700 when
/// `create` (a missing one is fine when not), tightens one of `uid`'s with looser modes, and
/// refuses a symlink or another user's. Returns whether it exists.
fn private_dir(path: &Path, uid: u32, create: bool) -> Result<bool, Problem> {
    if create {
        match DirBuilder::new().mode(0o700).create(path) {
            Ok(()) => {}
            Err(e) if e.kind() == ErrorKind::AlreadyExists => {}
            Err(e) => {
                return Err(Problem {
                    path: path.to_owned(),
                    stat: None,
                    what: format!("cannot be created: {e}"),
                    fix: format!("check the parent directory of {}", path.display()),
                });
            }
        }
    }
    let meta = match std::fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == ErrorKind::NotFound && !create => return Ok(false),
        Err(e) => {
            return Err(Problem {
                path: path.to_owned(),
                stat: None,
                what: format!("cannot be read: {e}"),
                fix: format!("check the parent directory of {}", path.display()),
            });
        }
    };
    let mode = meta.mode() & 0o7777;
    if let Some(what) = judge_dir(meta.file_type().is_symlink(), meta.is_dir(), meta.uid(), uid) {
        return Err(problem_at(path, &meta, what));
    }
    if mode & 0o077 != 0 {
        // Ours but open to others (made by hand or under another umask): close it.
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o700)).map_err(|_| {
            problem_at(
                path,
                &meta,
                "is this user's but open to others and cannot be made private",
            )
        })?;
    }
    Ok(true)
}

/// True when `dir` (from the environment) is `uid`'s directory that no other user may write
/// (`strict`: nor enter).
fn is_private_parent(dir: &Path, uid: u32, strict: bool) -> bool {
    dir.is_absolute()
        && std::fs::symlink_metadata(dir)
            .is_ok_and(|m| m.is_dir() && m.uid() == uid && m.mode() & if strict { 0o077 } else { 0o022 } == 0)
}

/// The user's private directory for rigs: `$XDG_RUNTIME_DIR/twip-rig` when that is the user's own
/// 0700 directory, else `/tmp/twip-rig-<uid>`, else (when that is another user's or a symlink:
/// reported) `$HOME/.cache/twip-rig`. Every process of a user picks the same one.
fn base_dir(uid: u32, create: bool) -> anyhow::Result<PathBuf> {
    if let Some(xdg) = std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from)
        && is_private_parent(&xdg, uid, true)
    {
        let dir = xdg.join("twip-rig");
        match private_dir(&dir, uid, create) {
            Ok(_) => return Ok(dir),
            Err(p) => tracing::warn!("{p}"),
        }
    }
    let tmp = PathBuf::from(format!("/tmp/twip-rig-{uid}"));
    let tmp_problem = match private_dir(&tmp, uid, create) {
        Ok(_) => return Ok(tmp),
        Err(p) => p,
    };
    if let Some(home) = std::env::var_os("HOME").map(PathBuf::from)
        && is_private_parent(&home, uid, false)
    {
        let cache = home.join(".cache");
        if create {
            let _ = DirBuilder::new().mode(0o700).create(&cache);
        }
        if is_private_parent(&cache, uid, false) || !create {
            let dir = cache.join("twip-rig");
            if private_dir(&dir, uid, create).is_ok() {
                tracing::warn!("{tmp_problem}; using {} instead", dir.display());
                return Ok(dir);
            }
        }
    }
    Err(anyhow!(
        "no private directory for iceoryx2: {tmp_problem}; $XDG_RUNTIME_DIR and $HOME/.cache are not this user's either"
    ))
}

/// The longest path iceoryx2 0.10 builds for a rig (its file names must fit in 255 bytes even in
/// `/dev/shm`): a connection segment, `<root>/<prefix><40-char service hash>_<id>_<id>.connection`
/// with 128-bit ids of up to 39 digits. Its length is `len(base) + 12 + len(prefix) + 131`.
pub fn longest_iceoryx2_path(base: &Path, uid: u32, rig_name: &str) -> usize {
    longest_path_len(base.as_os_str().len(), uid.to_string().len(), rig_name.len())
}

/// [`longest_iceoryx2_path`] from the lengths of its parts (const, for [`RIG_NAME_MAX_LEN`]).
const fn longest_path_len(base_len: usize, uid_digits: usize, rig_name_len: usize) -> usize {
    const SERVICE_HASH: usize = 40;
    const ID_DIGITS: usize = 39;
    let root = base_len + "/i.".len() + TOKEN_LEN + "/".len();
    root + prefix_len(uid_digits, rig_name_len) + SERVICE_HASH + 2 * (1 + ID_DIGITS) + ".connection".len()
}

/// The length of [`prefix`]: `twip_u<uid>_<rig>.<token>_`.
const fn prefix_len(uid_digits: usize, rig_name_len: usize) -> usize {
    "twip_u".len() + uid_digits + "_".len() + rig_name_len + ".".len() + TOKEN_LEN + "_".len()
}

/// The longest rig name whose iceoryx2 paths fit (255 bytes) for this user, where its rigs live
/// now: `95 - len(base) - digits(uid)`; 0 when no private directory is usable.
pub fn max_rig_name_len() -> usize {
    let uid = euid();
    base_dir(uid, false).map_or(0, |base| {
        ICEORYX2_PATH_MAX.saturating_sub(longest_iceoryx2_path(&base, uid, ""))
    })
}

/// The longest Unix socket path (`sun_path`; iceoryx2-bb-posix `UNIX_DOMAIN_SOCKET_PATH_LENGTH`).
/// An iceoryx2 0.10 event listener is a Unix datagram socket at `<root>/<prefix><id>.event`.
pub const UNIX_SOCKET_PATH_MAX: usize = 108;

/// Digits of an event listener's id: iceoryx2 0.10 makes it the u128 of (pid, seconds,
/// nanoseconds, counter), the process's count of ids so far in the top 32 bits, so it has at
/// most 32 digits while a process has made fewer than 2^8 ids (a rig process makes a few dozen).
/// Measured: 29–31 digits.
const LISTENER_ID_DIGITS: usize = 32;

/// The longest path of an event listener's socket of the rig `rig_name` with its directory in
/// `base`: `len(base) + 12 + len(prefix) + 32 + 6`.
pub fn longest_event_socket_path(base: &Path, uid: u32, rig_name: &str) -> usize {
    let root = base.as_os_str().len() + "/i.".len() + TOKEN_LEN + "/".len();
    root + prefix_len(uid.to_string().len(), rig_name.len()) + LISTENER_ID_DIGITS + ".event".len()
}

/// Why the rig `rig_name` cannot have event listeners here (`controller.wake = "event"`, an
/// external controller): its sockets' paths would not fit [`UNIX_SOCKET_PATH_MAX`]. `None` when
/// they fit, or when this user has no private directory ([`prepare`] reports that).
pub fn event_socket_problem(rig_name: &str) -> Option<String> {
    let uid = euid();
    let base = base_dir(uid, false).ok()?;
    event_socket_problem_in(&base, uid, rig_name)
}

/// The longest rig name whose event listeners' socket paths fit here ([`event_socket_problem`]);
/// [`RIG_NAME_MAX_LEN`] when this user has no private directory yet.
pub fn max_event_rig_name_len() -> usize {
    let uid = euid();
    base_dir(uid, false).map_or(RIG_NAME_MAX_LEN, |base| {
        UNIX_SOCKET_PATH_MAX.saturating_sub(longest_event_socket_path(&base, uid, ""))
    })
}

fn event_socket_problem_in(base: &Path, uid: u32, rig_name: &str) -> Option<String> {
    let longest = longest_event_socket_path(base, uid, rig_name);
    (longest > UNIX_SOCKET_PATH_MAX).then(|| {
        let fits = UNIX_SOCKET_PATH_MAX.saturating_sub(longest_event_socket_path(base, uid, ""));
        format!(
            "rig.name = {rig_name:?} ({} characters) is too long for iceoryx2 events in this user's rig directory {}: \
             an event listener is a Unix socket <root>/<prefix><id>.event, whose path would reach {longest} bytes \
             (at most {UNIX_SOCKET_PATH_MAX}); use a name of at most {fits} characters, or controller.wake = \"poll\" \
             (an external controller needs events)",
            rig_name.len(),
            base.display(),
        )
    })
}

/// The longest path iceoryx2 0.10 accepts (`iceoryx2_pal_configuration::PATH_LENGTH`, also the
/// capacity of its `FileName`); a longer one makes `NamedConceptConfiguration::path_for` panic.
pub const ICEORYX2_PATH_MAX: usize = 255;

/// The longest private directory the rig picks by itself: `$XDG_RUNTIME_DIR/twip-rig` at
/// `/run/user/<uid>` with a 10-digit uid (`/tmp/twip-rig-<uid>` is shorter). The fallback
/// `$HOME/.cache/twip-rig` may be longer: [`prepare`] checks the name against it.
pub const LONGEST_BASE_DIR: &str = "/run/user/4294967295/twip-rig";

/// The most digits a uid has (`u32::MAX`).
const UID_DIGITS_MAX: usize = 10;

/// The longest `rig.name` any user's rig fits in iceoryx2's paths, wherever the rig picks its
/// directory itself: 255 − (29 + 12 + 17 + 10 + 131) = 56 ([`longest_iceoryx2_path`] with
/// [`LONGEST_BASE_DIR`] and a 10-digit uid). The name occurs once, in the prefix. Measured with
/// the earlier naming (the name in the root path too, the first port ids of 30 digits): 58
/// characters ran and 59 panicked in `path_for`, as this count predicts.
pub const RIG_NAME_MAX_LEN: usize = ICEORYX2_PATH_MAX - longest_path_len(LONGEST_BASE_DIR.len(), UID_DIGITS_MAX, 0);

// Node names are `twip-<rig>-<role>` (`transport.rs`), "remote-monitor" the longest role part:
// they fit iceoryx2's 128 bytes for every name the path allows.
const _: () =
    assert!("twip-".len() + RIG_NAME_MAX_LEN + "-remote-monitor".len() <= iceoryx2::constants::MAX_NODE_NAME_LENGTH);

/// The rig's place as it stands (its token read, nothing created), or `None` if it has none yet.
pub fn current(rig_name: &str) -> Option<RigShm> {
    let uid = euid();
    let base = base_dir(uid, false).ok()?;
    let token = read_token(&base.join(rig_name))?;
    Some(place(&base, uid, rig_name, &token))
}

/// The place of `rig_name` under `token`: iceoryx2's root path is `<base>/i.<token>` (the rig's
/// name is in the prefix already; in the root path too it would halve the names iceoryx2 can fit
/// in its 255-byte paths). No rig name has a '.', so it is never a rig's own directory.
fn place(base: &Path, uid: u32, rig_name: &str, token: &str) -> RigShm {
    RigShm {
        root: base.join(format!("i.{token}")),
        prefix: prefix(uid, rig_name, token),
    }
}

/// The iceoryx2 configuration of a rig's place.
pub fn iceoryx2_config(rig: &RigShm) -> anyhow::Result<Config> {
    let mut config = Config::default();
    config.global.prefix = FileName::new(rig.prefix.as_bytes())
        .map_err(|e| anyhow!("the iceoryx2 prefix {:?} is not a valid file name: {e:?}", rig.prefix))?;
    let root = format!("{}/", rig.root.display());
    let root = iceoryx2::prelude::Path::new(root.as_bytes())
        .map_err(|e| anyhow!("the iceoryx2 root path {root:?} is not valid: {e:?}"))?;
    config.global.set_root_path(&root);
    Ok(config)
}

/// Makes the rig's place ready for this process and returns it with its iceoryx2 configuration:
/// the rig's directory `<base>/<rig>` (token, lock, lease), the token (new, read, or replaced when
/// a foreign or writable file holds one of its names and no process of the rig runs), the
/// private root path, the node-id file (owner-only). Holds a lease on the rig until the process
/// ends. Problems found are logged as warnings with path, owner and fix.
pub fn prepare(rig_name: &str) -> anyhow::Result<(RigShm, Config)> {
    if !is_rig_name(rig_name) {
        anyhow::bail!("rig name {rig_name:?}: only letters, digits, '_' and '-' make a file name of the rig");
    }
    let uid = euid();
    let base = base_dir(uid, true)?;
    let longest = longest_iceoryx2_path(&base, uid, rig_name);
    if longest > ICEORYX2_PATH_MAX {
        anyhow::bail!(
            "rig name {rig_name:?} is too long for this user's rig directory {}: iceoryx2's paths would reach {longest} \
             bytes (at most {ICEORYX2_PATH_MAX}); use a name of at most {} characters",
            base.display(),
            ICEORYX2_PATH_MAX.saturating_sub(longest_iceoryx2_path(&base, uid, ""))
        );
    }
    let dir = base.join(rig_name);
    let lock = lock_rig_dir(&dir, uid).map_err(|e| e.context(format!("rig {rig_name:?}")))?;
    let lease_path = dir.join("lease");
    let mut token = match read_token(&dir) {
        Some(t) => t,
        None => write_token(&dir)?,
    };
    let mut attempts = 0;
    let (rig, config) = loop {
        let rig = place(&base, uid, rig_name, &token);
        private_dir(&rig.root, uid, true).map_err(|p| anyhow!("rig {rig_name:?}: {p}"))?;
        let config = iceoryx2_config(&rig)?;
        create_node_counter(&config);
        let problems = scan_shm(&rig.prefix, uid);
        if problems.is_empty() {
            break (rig, config);
        }
        for p in &problems {
            tracing::warn!("rig {rig_name:?}: {p}");
        }
        let lease = private_file(&lease_path)?;
        attempts += 1;
        if attempts > 3 || lease.try_lock().is_err() {
            tracing::warn!(
                "rig {rig_name:?}: keeping the iceoryx2 prefix {} (a process of the rig is running); \
                 the rig may fail until the files above are removed",
                rig.prefix
            );
            break (rig, config);
        }
        // No process of the rig runs: move it, and drop what is ours under the old names.
        token = write_token(&dir)?;
        remove_own_files(&rig.prefix, uid);
        let _ = std::fs::remove_dir_all(&rig.root);
        tracing::warn!(
            "rig {rig_name:?}: moved from the iceoryx2 prefix {} to {}",
            rig.prefix,
            prefix(uid, rig_name, &token)
        );
    };
    let lease = private_file(&lease_path)?;
    lease
        .lock_shared()
        .with_context(|| format!("cannot lock {}", lease_path.display()))?;
    if let Ok(mut leases) = LEASES.lock() {
        leases.push(lease);
    }
    drop(lock);
    Ok((rig, config))
}

/// Whether a process of the rig `rig_name` of this user runs now: one holds the shared lease
/// every rig process takes. Creates nothing.
pub fn is_running(rig_name: &str) -> bool {
    let Some(dir) = rig_dir(rig_name, false) else {
        return false;
    };
    match File::open(dir.join("lease")) {
        // Free for an exclusive lock this instant: nobody holds the shared one.
        Ok(lease) => lease.try_lock().is_err(),
        Err(_) => false,
    }
}

/// Makes the rig's directory `dir` and takes its set-up lock. `twip-rig clean --all` may remove
/// the directory while this process waits for the lock: then the lock is on a file no longer at
/// its path, and it is taken again in the directory made anew.
fn lock_rig_dir(dir: &Path, uid: u32) -> anyhow::Result<File> {
    for _ in 0..8 {
        private_dir(dir, uid, true).map_err(|p| anyhow!("{p}"))?;
        let path = dir.join("lock");
        let lock = private_file(&path)?;
        lock.lock().with_context(|| format!("cannot lock {}", path.display()))?;
        let locked = lock
            .metadata()
            .with_context(|| format!("cannot read {}", path.display()))?;
        if std::fs::symlink_metadata(&path).is_ok_and(|m| m.dev() == locked.dev() && m.ino() == locked.ino()) {
            return Ok(lock);
        }
    }
    anyhow::bail!(
        "{} keeps being removed while this process waits for it",
        dir.join("lock").display()
    )
}

/// The rig's directory in this user's private place (`<base>/<rig>`, 0700), made when `create`;
/// `None` when there is no private place (or, without `create`, no directory yet).
pub fn rig_dir(rig_name: &str, create: bool) -> Option<PathBuf> {
    if !is_rig_name(rig_name) {
        return None;
    }
    let uid = euid();
    let dir = base_dir(uid, create).ok()?.join(rig_name);
    if create {
        private_dir(&dir, uid, true).ok()?;
    }
    Some(dir)
}

/// Removes what iceoryx2 leaves of a rig once all its processes are gone: this user's
/// `/dev/shm/twip_u<uid>_<rig>.*` files (of every token), the rig's root path and its directory
/// with the token. A file another user owns that this process cannot remove is reported.
pub fn remove(rig_name: &str) {
    let uid = euid();
    if let Ok(entries) = std::fs::read_dir(SHM_DIR) {
        for entry in entries.flatten() {
            if is_rig_file(&entry.file_name().to_string_lossy(), uid, rig_name)
                && let Err(e) = std::fs::remove_file(entry.path())
                && e.kind() != ErrorKind::NotFound
                && let Ok(meta) = std::fs::symlink_metadata(entry.path())
            {
                tracing::warn!("{}", problem_at(&entry.path(), &meta, "cannot be removed"));
            }
        }
    }
    if let Ok(base) = base_dir(uid, false) {
        let dir = base.join(rig_name);
        if let Some(token) = read_token(&dir) {
            let _ = std::fs::remove_dir_all(place(&base, uid, rig_name, &token).root);
        }
        let _ = std::fs::remove_dir_all(dir);
    }
}

/// Removes this user's files in `/dev/shm` whose names start with `prefix`.
fn remove_own_files(prefix: &str, uid: u32) {
    if let Ok(entries) = std::fs::read_dir(SHM_DIR) {
        for entry in entries.flatten() {
            if entry.file_name().to_string_lossy().starts_with(prefix)
                && std::fs::symlink_metadata(entry.path()).is_ok_and(|m| m.uid() == uid)
            {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
}

/// Files in `/dev/shm` whose names start with `prefix` that another user owns or may write.
pub fn scan_shm(prefix: &str, uid: u32) -> Vec<Problem> {
    let Ok(entries) = std::fs::read_dir(SHM_DIR) else {
        return Vec::new();
    };
    let mut problems: Vec<Problem> = entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .filter_map(|e| {
            let meta = std::fs::symlink_metadata(e.path()).ok()?;
            judge_file(meta.file_type().is_file(), meta.uid(), meta.mode() & 0o7777, uid)
                .map(|what| problem_at(&e.path(), &meta, what))
        })
        .collect();
    problems.sort_by(|a, b| a.path.cmp(&b.path));
    problems
}

/// Every rig file in `/dev/shm` with this user's stem (`twip_u<uid>_`) that another user owns or
/// may write, for `twip-rig doctor`.
pub fn foreign_resources() -> Vec<Problem> {
    scan_shm(&format!("twip_u{}_", euid()), euid())
}

/// Opens (creating 0600) a file in the rig's private directory, never through a symlink.
fn private_file(path: &Path) -> anyhow::Result<File> {
    open_private_file(path).with_context(|| format!("cannot open {}", path.display()))
}

/// Opens `path` read-write, creating it owner-only (0600), never through a symlink.
pub fn open_private_file(path: &Path) -> std::io::Result<File> {
    OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .mode(0o600)
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
}

/// The token kept in the rig's directory `dir`, if any and well formed.
fn read_token(dir: &Path) -> Option<String> {
    let mut text = String::new();
    File::open(dir.join("token")).ok()?.read_to_string(&mut text).ok()?;
    let token = text.trim();
    is_token(token).then(|| token.to_owned())
}

/// Writes a new random token into the rig's directory `dir` (atomically: a reader sees the old or
/// the new one).
fn write_token(dir: &Path) -> anyhow::Result<String> {
    let token = token_from_bytes(random_bytes::<5>().context("for a rig token")?);
    let tmp = dir.join(format!("token.{}", std::process::id()));
    let _ = std::fs::remove_file(&tmp);
    let mut file = OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&tmp)
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    writeln!(file, "{token}").with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, dir.join("token")).with_context(|| format!("cannot write {}", dir.display()))?;
    Ok(token)
}

/// The layout of iceoryx2's node counter (`GlobalManagementSegment`'s `State`: one `AtomicU32`).
#[derive(Debug, Default, ZeroCopySend)]
#[repr(C)]
struct NodeCounter {
    node_counter: u32,
}

/// Creates the rig's node-id file the way iceoryx2 does but readable and writable by the owner
/// only (iceoryx2's own builder with `enable_global_access(false)`). One that exists is left as is
/// (the scan judges it); a failure is logged, and iceoryx2 then makes the file itself.
#[allow(unsafe_code)]
fn create_node_counter(config: &Config) {
    let mut suffix = config.global.node.global_mgmt_suffix;
    let version = iceoryx2_bb_elementary::package_version::PackageVersion::get();
    let tag = format!(".{}_{}_{}", version.major(), version.minor(), version.patch());
    if suffix.insert_bytes(0, tag.as_bytes()).is_err() {
        tracing::warn!("cannot name the iceoryx2 node-id file");
        return;
    }
    let mut storage_config = Configuration::<NodeCounter>::default()
        .prefix(&config.global.prefix)
        .suffix(&suffix)
        .path_hint(config.global.root_path());
    // SAFETY: `NodeCounter` has the layout of the state iceoryx2 keeps under this type name (one
    // 32-bit counter, `#[repr(C)]`); the name only enters the file name.
    unsafe { Storage::<NodeCounter>::__internal_set_type_name_in_config(&mut storage_config, NODE_COUNTER_TYPE_NAME) };
    let Ok(name) = FileName::new(NODE_COUNTER_NAME) else {
        return;
    };
    let created = <Storage<NodeCounter> as DynamicStorage<NodeCounter>>::Builder::new(&name)
        .config(&storage_config)
        .has_ownership(false)
        .enable_global_access(false)
        .initializer(|value, _| {
            value.write(NodeCounter::default());
            true
        })
        .create();
    match created {
        Ok(_) | Err(DynamicStorageCreateError::AlreadyExists) => {}
        Err(e) => tracing::warn!(
            "cannot create the iceoryx2 node-id file of {}: {e:?}",
            config.global.prefix
        ),
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn prefix_names_user_rig_and_token() {
        assert_eq!(prefix(1000, "bench_e2e", "abcd2345"), "twip_u1000_bench_e2e.abcd2345_");
        // The length the rig-name check budgets for: 17 + digits(uid) + len(rig).
        for (uid, rig) in [(0u32, "a"), (65534, "t123_x"), (u32::MAX, "some-rig")] {
            assert_eq!(
                prefix(uid, rig, "aaaaaaaa").len(),
                17 + uid.to_string().len() + rig.len()
            );
        }
    }

    #[test]
    fn the_longest_path_is_counted_like_iceoryx2_builds_it() {
        // Written out by hand: root, prefix, service hash, two u128::MAX ids, suffix.
        let id = u128::MAX.to_string();
        let path = format!(
            "/tmp/twip-rig-65534/i.abcdefgh/twip_u65534_rig-1.abcdefgh_{}_{id}_{id}.connection",
            "0".repeat(40)
        );
        let base = Path::new("/tmp/twip-rig-65534");
        assert_eq!(longest_iceoryx2_path(base, 65534, "rig-1"), path.len());
        // The rig-name budget for that user and base: 95 - 19 - 5.
        assert_eq!(ICEORYX2_PATH_MAX - longest_iceoryx2_path(base, 65534, ""), 71);
    }

    #[test]
    fn an_event_socket_path_fits_sun_path_for_names_up_to_the_limit_it_names() {
        // /tmp/twip-rig-0, uid 0: 27 (root) + 18 + n (prefix) + 32 (id) + 6 (".event") <= 108.
        let base = Path::new("/tmp/twip-rig-0");
        assert_eq!(longest_event_socket_path(base, 0, ""), 83);
        assert!(event_socket_problem_in(base, 0, &"n".repeat(25)).is_none());
        let problem = event_socket_problem_in(base, 0, &"n".repeat(26)).unwrap();
        assert!(problem.contains("at most 25 characters"), "{problem}");
        assert!(problem.contains("108"), "{problem}");
        // The longest base the rig picks leaves 2 characters: the message says so.
        let longest = event_socket_problem_in(Path::new(LONGEST_BASE_DIR), u32::MAX, "abc").unwrap();
        assert!(longest.contains("at most 2 characters"), "{longest}");
    }

    #[test]
    fn the_rig_name_limit_is_the_longest_base_and_uid() {
        assert_eq!(RIG_NAME_MAX_LEN, 56);
        let base = Path::new(LONGEST_BASE_DIR);
        let longest = "n".repeat(RIG_NAME_MAX_LEN);
        assert_eq!(longest_iceoryx2_path(base, u32::MAX, &longest), ICEORYX2_PATH_MAX);
        assert_eq!(
            prefix_len(u32::MAX.to_string().len(), 7),
            prefix(u32::MAX, "rig-one", "abcdefgh").len()
        );
        // The rig's own choices are no longer: /tmp/twip-rig-<uid> is shorter.
        assert!(format!("/tmp/twip-rig-{}", u32::MAX).len() <= LONGEST_BASE_DIR.len());
    }

    #[test]
    fn places_keep_the_rig_name_out_of_the_root_path() {
        let rig = place(Path::new("/tmp/twip-rig-0"), 0, "some_rig", "abcdefgh");
        assert_eq!(rig.root, Path::new("/tmp/twip-rig-0/i.abcdefgh"));
        assert_eq!(rig.prefix, "twip_u0_some_rig.abcdefgh_");
        assert!(!is_rig_name("i.abcdefgh"), "a root path is never a rig's directory");
    }

    #[test]
    fn tokens_use_all_forty_bits() {
        assert_eq!(token_from_bytes([0; 5]), "aaaaaaaa");
        assert_eq!(token_from_bytes([0xff; 5]), "77777777");
        // 0x0842108421 = 00001 00001 ... (eight 5-bit ones) in binary.
        assert_eq!(token_from_bytes([0x08, 0x42, 0x10, 0x84, 0x21]), "bbbbbbbb");
        assert!(is_token(&token_from_bytes([1, 2, 3, 4, 5])));
        for bad in ["", "aaaaaaa", "aaaaaaaaa", "AAAAAAAA", "aaaa_aaa", "aaaaaaa1"] {
            assert!(!is_token(bad), "{bad:?}");
        }
    }

    #[test]
    fn rig_files_are_told_apart_from_other_rigs_and_users() {
        let cases = [
            ("twip_u0_a.abcdefgh_xyz_node.0_10_0.global_mgmt", true),
            ("twip_u0_a.zzzzzzzz_anything", true),
            ("twip_u0_a_b.abcdefgh_x", false), // rig "a_b"
            ("twip_u0_a-b.abcdefgh_x", false), // rig "a-b"
            ("twip_u00_a.abcdefgh_x", false),  // another uid spelling
            ("twip_u10_a.abcdefgh_x", false),  // uid 10
            ("twip_u0_a.abcdefg_x", false),    // short token
            ("twip_u0_a.ABCDEFGH_x", false),   // not a token
            ("twip_a_x", false),               // the old naming
        ];
        for (name, expected) in cases {
            assert_eq!(is_rig_file(name, 0, "a"), expected, "{name}");
        }
    }

    #[test]
    fn rig_names_cannot_leave_their_directory() {
        for good in ["a", "t123_x-y", "RIG"] {
            assert!(is_rig_name(good), "{good:?}");
        }
        for bad in ["", ".", "..", "a/b", "a.b", "a b", "ä"] {
            assert!(!is_rig_name(bad), "{bad:?}");
        }
    }

    #[test]
    fn directories_must_be_ours_and_not_links() {
        let me = 1000;
        assert_eq!(judge_dir(false, true, me, me), None);
        assert!(judge_dir(true, false, me, me).is_some());
        assert!(judge_dir(false, false, me, me).is_some());
        assert!(judge_dir(false, true, 0, me).is_some());
        assert!(judge_dir(false, true, 65534, me).is_some());
    }

    #[test]
    fn files_must_be_ours_and_owner_writable_only() {
        let me = 0;
        assert_eq!(judge_file(true, me, 0o600, me), None);
        assert_eq!(judge_file(true, me, 0o644, me), None);
        assert_eq!(judge_file(true, me, 0o400, me), None);
        assert!(judge_file(true, me, 0o666, me).is_some()); // what iceoryx2 makes
        assert!(judge_file(true, me, 0o620, me).is_some());
        assert!(judge_file(true, 65534, 0o600, me).is_some());
        assert!(judge_file(false, me, 0o600, me).is_some());
    }

    #[test]
    fn fixes_name_the_path() {
        let p = Path::new("/dev/shm/twip_u0_a.abcdefgh_x");
        assert_eq!(
            fix_command(p, false, 65534, 0),
            "rm -f -- /dev/shm/twip_u0_a.abcdefgh_x"
        );
        assert_eq!(
            fix_command(p, false, 1000, 1000),
            "rm -f -- /dev/shm/twip_u0_a.abcdefgh_x"
        );
        let dir = Path::new("/tmp/twip-rig-5");
        assert_eq!(fix_command(dir, true, 0, 5), "sudo rm -rf -- /tmp/twip-rig-5");
    }

    #[test]
    fn user_names_come_from_passwd() {
        let passwd = "root:x:0:0:root:/root:/bin/bash\nnobody:x:65534:65534:nobody:/nonexistent:/usr/sbin/nologin\n";
        assert_eq!(user_name_in(passwd, 0).as_deref(), Some("root"));
        assert_eq!(user_name_in(passwd, 65534).as_deref(), Some("nobody"));
        assert_eq!(user_name_in(passwd, 1000), None);
        assert_eq!(user_name_in("garbage\n::\n", 0), None);
    }
}
