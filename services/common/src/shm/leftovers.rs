//! What this user's rigs leave on the machine, sorted into what is kept by design, what is stale
//! and what is in the way: `twip-rig doctor` reports it, `twip-rig clean` removes the stale part.
//!
//! A rig that ended cleanly keeps three things by design, and its next run reuses them: the
//! 16-byte node-id file in `/dev/shm` (iceoryx2 keeps it, see the parent module), its directory
//! `<base>/<rig>/` (token, set-up lock, lease, role claims) and its iceoryx2 root `<base>/i.<token>/`.
//! Stale is what no run will use again: the files of a rig's older tokens, the segments of
//! processes that did not end cleanly (then the whole token is reset), roots no rig's token names,
//! files under the names of older versions. A rig is live while one of its processes runs: its
//! lease, set-up lock or a role claim is held (the kernel drops them when the process dies), or a
//! live process maps or holds one of its files. Nothing of a live rig is ever touched.
//!
//! [`gather`] reads the machine, [`classify`] judges (pure), [`clean`] removes, holding the rig's
//! set-up lock and lease so that no process of it starts meanwhile.

use super::{SHM_DIR, euid, is_rig_name, is_token, open_private_file, read_token};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::fs::{File, OpenOptions, TryLockError};
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

/// iceoryx2's shared default root, where versions before the private directory kept rigs.
const LEGACY_ROOT: &str = "/tmp/iceoryx2";

/// The roles whose claims (`<rig>/roles/<role>.lock`, see `twip_common::roles`) a rig directory holds.
const ROLES: [&str; 4] = ["launcher", "plant", "controller", "monitor"];

/// What a rig file is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Class {
    /// Of a rig one of whose processes runs now: never touched.
    Live,
    /// Kept between runs by design and reused by the next: not a leftover.
    KeptByDesign,
    /// Left by processes that are gone; no run uses it again. `twip-rig clean` removes it.
    Stale,
    /// Writable by other users: they can corrupt the rig or deny its name.
    WritableByOthers,
    /// Owned by another user, at this user's names (or at a third user's): in the way.
    Foreign,
    /// Another user's, at that user's own names: theirs, in nobody else's way.
    OtherUsers,
}

/// One file or directory of a twip rig.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct RigFile {
    /// Its path.
    pub path: PathBuf,
    /// The owner's uid.
    pub uid: u32,
    /// The permission bits (`st_mode & 0o7777`).
    pub mode: u32,
    /// A directory (a rig's private directory or iceoryx2 root).
    pub dir: bool,
    /// The rig it belongs to, when its name says (this user's rigs and the old names).
    pub rig: Option<String>,
    /// Pids of live processes that map or hold it open (inside it, for a directory).
    pub users: Vec<u32>,
    /// What it is.
    pub class: Class,
}

/// A rig's private directory as found: the rig, where, its current token, whether a process of
/// it holds its lease, set-up lock or a role claim.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RigDir {
    /// The rig's name.
    pub rig: String,
    /// `<base>/<rig>`.
    pub dir: PathBuf,
    /// The token in it, if well formed.
    pub token: Option<String>,
    /// A process of the rig runs or is starting.
    pub in_use: bool,
}

/// A file or directory as read off the machine, before it is judged.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Seen {
    /// Its path.
    pub path: PathBuf,
    /// The owner's uid.
    pub uid: u32,
    /// The permission bits.
    pub mode: u32,
    /// A directory.
    pub dir: bool,
    /// Pids of live processes that use it.
    pub users: Vec<u32>,
}

/// The parts of a name in `/dev/shm` of the rigs of `twip_u<uid>_<rig>.<token>_<rest>`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ShmName<'a> {
    /// The uid the name is for.
    pub uid: u32,
    /// The rig.
    pub rig: &'a str,
    /// The token.
    pub token: &'a str,
    /// The part iceoryx2 named.
    pub rest: &'a str,
}

/// Splits a `/dev/shm` file name of the current naming; `None` for any other name.
pub fn parse_shm_name(name: &str) -> Option<ShmName<'_>> {
    let after = name.strip_prefix("twip_u")?;
    let (digits, after) = after.split_once('_')?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) || (digits.len() > 1 && digits.starts_with('0'))
    {
        return None;
    }
    let uid = digits.parse().ok()?;
    let (rig, after) = after.split_once('.')?;
    let token = after.get(..super::TOKEN_LEN)?;
    let rest = after.get(super::TOKEN_LEN..)?.strip_prefix('_')?;
    (is_rig_name(rig) && is_token(token)).then_some(ShmName { uid, rig, token, rest })
}

/// True for the part iceoryx2 names of a rig's node-id file (`<hash>_node.<version>.global_mgmt`).
pub fn is_node_id_file(rest: &str) -> bool {
    rest.ends_with(".global_mgmt") && rest.contains("_node.")
}

/// The rig of a name of the old naming (`twip_<rig>_…` in `/dev/shm`, `twip_<rig>` as a root).
fn legacy_rig(name: &str) -> Option<String> {
    let rest = name.strip_prefix("twip_")?;
    let rig = rest.split(['_', '.']).next()?;
    is_rig_name(rig).then(|| rig.to_owned())
}

/// Judges what was seen, for the user `uid`: `rigs` are the rig directories in its private
/// places. Returns the files and the rigs that are live. Pure: every input was read before.
pub fn classify(uid: u32, seen: &[Seen], rigs: &[RigDir]) -> (Vec<RigFile>, BTreeSet<String>) {
    let token_of = |rig: &str| rigs.iter().find(|r| r.rig == rig).and_then(|r| r.token.as_deref());
    // Rigs a process runs: a held lease, lock or claim, or a live user of any of their files.
    let mut live: BTreeSet<String> = rigs.iter().filter(|r| r.in_use).map(|r| r.rig.clone()).collect();
    let mut owners: Vec<(Option<String>, &Seen)> = Vec::new();
    for s in seen {
        let rig = owning_rig(uid, s, rigs);
        if !s.users.is_empty()
            && let Some(r) = &rig
        {
            live.insert(r.clone());
        }
        owners.push((rig, s));
    }
    // A rig whose current token has more than its node-id file in /dev/shm did not end cleanly:
    // that token is reset (its files, root and the token itself are stale).
    let unclean: BTreeSet<&str> = owners
        .iter()
        .filter_map(|(_, s)| {
            let name = s.path.file_name()?.to_str()?;
            let n = parse_shm_name(name)?;
            (s.path.starts_with(SHM_DIR)
                && n.uid == uid
                && s.uid == uid
                && token_of(n.rig) == Some(n.token)
                && !is_node_id_file(n.rest))
            .then_some(n.rig)
        })
        .collect();
    let files = owners
        .into_iter()
        .map(|(rig, s)| {
            let name = s
                .path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let class = if s.mode & 0o022 != 0 && !s.dir {
                Class::WritableByOthers
            } else if s.uid != uid {
                match parse_shm_name(&name) {
                    Some(n) if n.uid == s.uid => Class::OtherUsers,
                    Some(_) => Class::Foreign,
                    None if s.path.starts_with(SHM_DIR) || s.path.starts_with(LEGACY_ROOT) => Class::OtherUsers,
                    None => Class::Foreign,
                }
            } else if !s.users.is_empty() || rig.as_ref().is_some_and(|r| live.contains(r)) {
                Class::Live
            } else {
                own_class(uid, s, &name, rig.as_deref(), rigs, &unclean)
            };
            RigFile {
                path: s.path.clone(),
                uid: s.uid,
                mode: s.mode,
                dir: s.dir,
                rig,
                users: s.users.clone(),
                class,
            }
        })
        .collect();
    (files, live)
}

/// The rig of this user that `s` belongs to, if its name or place says.
fn owning_rig(uid: u32, s: &Seen, rigs: &[RigDir]) -> Option<String> {
    let name = s.path.file_name()?.to_str()?;
    if s.path.starts_with(SHM_DIR) {
        return match parse_shm_name(name) {
            Some(n) if n.uid == uid => Some(n.rig.to_owned()),
            Some(_) => None,
            None => legacy_rig(name),
        };
    }
    if s.path.starts_with(LEGACY_ROOT) {
        return legacy_rig(name);
    }
    // In a private place: `<base>/<rig>` or `<base>/i.<token>`, or a file inside one (the token).
    let entry = if rigs.iter().any(|r| s.path.parent() == Some(r.dir.as_path())) {
        s.path.parent()?
    } else {
        s.path.as_path()
    };
    let entry_name = entry.file_name()?.to_str()?;
    let base = entry.parent()?;
    match entry_name.strip_prefix("i.") {
        Some(token) => rigs
            .iter()
            .find(|r| r.dir.parent() == Some(base) && r.token.as_deref() == Some(token))
            .map(|r| r.rig.clone()),
        None => is_rig_name(entry_name).then(|| entry_name.to_owned()),
    }
}

/// The class of one of the user's own files of a rig no process runs.
fn own_class(uid: u32, s: &Seen, name: &str, rig: Option<&str>, rigs: &[RigDir], unclean: &BTreeSet<&str>) -> Class {
    let Some(rig) = rig else {
        return Class::Stale; // a root no rig's token names, or a file at another user's names
    };
    let current = rigs.iter().find(|r| r.rig == rig).and_then(|r| r.token.as_deref());
    let reset = unclean.contains(rig);
    if s.path.starts_with(SHM_DIR) {
        return match parse_shm_name(name) {
            Some(n) if n.uid == uid && Some(n.token) == current && is_node_id_file(n.rest) && !reset => {
                Class::KeptByDesign
            }
            _ => Class::Stale,
        };
    }
    if s.path.starts_with(LEGACY_ROOT) {
        return Class::Stale;
    }
    // The private place: the rig's directory is kept; its token and root go with an unclean end.
    let is_root = name.starts_with("i.");
    let is_token_file = name == "token";
    match (is_root || is_token_file, reset) {
        (true, true) => Class::Stale,
        _ => Class::KeptByDesign,
    }
}

/// The private places this user's rigs may live in (every candidate [`super::base_dir`] picks
/// from) that exist and are the user's own, private directories.
pub fn bases(uid: u32) -> Vec<PathBuf> {
    let mut candidates = Vec::new();
    if let Some(xdg) = std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from)
        && xdg.is_absolute()
    {
        candidates.push(xdg.join("twip-rig"));
    }
    candidates.push(PathBuf::from(format!("/tmp/twip-rig-{uid}")));
    if let Some(home) = std::env::var_os("HOME").map(PathBuf::from)
        && home.is_absolute()
    {
        candidates.push(home.join(".cache").join("twip-rig"));
    }
    let mut out: Vec<PathBuf> = Vec::new();
    for c in candidates {
        let private = std::fs::symlink_metadata(&c)
            .is_ok_and(|m| m.is_dir() && !m.file_type().is_symlink() && m.uid() == uid && m.mode() & 0o077 == 0);
        if private && !out.contains(&c) {
            out.push(c);
        }
    }
    out
}

/// Opens `path` for a lock test without creating it or following a symlink.
fn open_existing(path: &Path) -> Option<File> {
    OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
        .ok()
}

/// True when another process holds `file`'s lock in a way `try` cannot get around.
fn held(file: &File, exclusive: bool) -> bool {
    let tried = if exclusive {
        file.try_lock()
    } else {
        file.try_lock_shared()
    };
    match tried {
        Ok(()) => {
            let _ = file.unlock();
            false
        }
        Err(TryLockError::WouldBlock) => true,
        Err(TryLockError::Error(_)) => false,
    }
}

/// True when a process of the rig in `dir` runs or is starting: its lease (held shared by each
/// of its processes), its set-up lock or one of its role claims is held.
fn dir_in_use(dir: &Path) -> bool {
    let lease = open_existing(&dir.join("lease")).is_some_and(|f| held(&f, true));
    let lock = open_existing(&dir.join("lock")).is_some_and(|f| held(&f, true));
    let claims = std::fs::read_dir(dir.join("roles")).is_ok_and(|entries| {
        entries
            .flatten()
            .filter_map(|e| open_existing(&e.path()))
            .any(|f| held(&f, false))
    });
    lease || lock || claims
}

/// The rig directories in `bases`.
fn rig_dirs(bases: &[PathBuf]) -> Vec<RigDir> {
    let mut rigs = Vec::new();
    for base in bases {
        let Ok(entries) = std::fs::read_dir(base) else { continue };
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if !is_rig_name(&name) || !entry.file_type().is_ok_and(|t| t.is_dir()) {
                continue;
            }
            let dir = entry.path();
            rigs.push(RigDir {
                rig: name,
                token: read_token(&dir),
                in_use: dir_in_use(&dir),
                dir,
            });
        }
    }
    rigs.sort_by(|a, b| a.dir.cmp(&b.dir));
    rigs
}

/// Every path under one of `roots` that a live process maps or holds open, with the pids; and
/// how many processes could not be inspected (another user's, as non-root).
pub fn path_users(roots: &[PathBuf]) -> (BTreeMap<PathBuf, Vec<u32>>, usize) {
    let mut users: BTreeMap<PathBuf, Vec<u32>> = BTreeMap::new();
    let mut unreadable = 0;
    let Ok(procs) = std::fs::read_dir("/proc") else {
        return (users, 1);
    };
    let relevant = |p: &Path| roots.iter().any(|r| p.starts_with(r));
    for entry in procs.flatten() {
        let Some(pid) = entry.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        let mut seen: Vec<PathBuf> = Vec::new();
        // A process that ended meanwhile is no user; one that cannot be read is unknown.
        let mut denied = false;
        match std::fs::read_to_string(entry.path().join("maps")) {
            Ok(maps) => seen.extend(
                maps.lines()
                    .filter_map(|l| l.split_whitespace().nth(5))
                    .map(PathBuf::from)
                    .filter(|p| relevant(p)),
            ),
            Err(e) => denied |= e.kind() == std::io::ErrorKind::PermissionDenied,
        }
        match std::fs::read_dir(entry.path().join("fd")) {
            Ok(fds) => seen.extend(
                fds.flatten()
                    .filter_map(|fd| std::fs::read_link(fd.path()).ok())
                    .filter(|p| relevant(p)),
            ),
            Err(e) => denied |= e.kind() == std::io::ErrorKind::PermissionDenied,
        }
        unreadable += usize::from(denied);
        for path in seen {
            let pids = users.entry(path).or_default();
            if !pids.contains(&pid) {
                pids.push(pid);
            }
        }
    }
    (users, unreadable)
}

/// What [`gather`] found: every twip rig file, judged, and how many processes could not be
/// inspected (a file without users may still be used by one of them).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Inventory {
    /// Sorted by path.
    pub files: Vec<RigFile>,
    /// This user's rigs a process of which runs now.
    pub live_rigs: BTreeSet<String>,
    /// Processes whose maps or file descriptors could not be read.
    pub unreadable_processes: usize,
}

impl Inventory {
    /// The files of `class`.
    pub fn of(&self, class: Class) -> impl Iterator<Item = &RigFile> {
        self.files.iter().filter(move |f| f.class == class)
    }

    /// The rigs that have files of `class`, in name order.
    pub fn rigs(&self, class: Class) -> BTreeSet<&str> {
        self.of(class).filter_map(|f| f.rig.as_deref()).collect()
    }
}

/// Reads every twip rig file of the machine (`/dev/shm`, iceoryx2's old shared root, this user's
/// private places) and judges it for this user. Touches nothing: locks are only tried.
pub fn gather() -> Inventory {
    let uid = euid();
    let bases = bases(uid);
    let rigs = rig_dirs(&bases);
    let mut roots: Vec<PathBuf> = vec![PathBuf::from(SHM_DIR), PathBuf::from(LEGACY_ROOT)];
    roots.extend(bases.iter().cloned());
    let (users, unreadable_processes) = path_users(&roots);
    let users_of = |path: &Path, dir: bool| -> Vec<u32> {
        let mut pids: Vec<u32> = if dir {
            users
                .iter()
                .filter(|(p, _)| p.starts_with(path))
                .flat_map(|(_, pids)| pids.iter().copied())
                .collect()
        } else {
            users.get(path).cloned().unwrap_or_default()
        };
        pids.sort_unstable();
        pids.dedup();
        pids
    };
    let mut seen = Vec::new();
    let mut look = |path: PathBuf| {
        if let Ok(meta) = std::fs::symlink_metadata(&path) {
            seen.push(Seen {
                users: users_of(&path, meta.is_dir()),
                uid: meta.uid(),
                mode: meta.mode() & 0o7777,
                dir: meta.is_dir(),
                path,
            });
        }
    };
    for dir in [SHM_DIR, LEGACY_ROOT] {
        let Ok(entries) = std::fs::read_dir(dir) else { continue };
        for entry in entries.flatten() {
            if entry.file_name().to_string_lossy().starts_with("twip") {
                look(entry.path());
            }
        }
    }
    for base in &bases {
        let Ok(entries) = std::fs::read_dir(base) else { continue };
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let root = name.strip_prefix("i.").is_some_and(is_token);
            if root || is_rig_name(&name) {
                look(entry.path());
            }
            if is_rig_name(&name) && entry.path().join("token").exists() {
                look(entry.path().join("token"));
            }
        }
    }
    let (mut files, live_rigs) = classify(uid, &seen, &rigs);
    files.sort_by(|a, b| a.path.cmp(&b.path));
    Inventory {
        files,
        live_rigs,
        unreadable_processes,
    }
}

/// A shell glob that names `files` (of one directory), as short as says what they are:
/// `<dir>/<common prefix>*` when they share more than the `twip_` every rig file starts with.
pub fn pattern(files: &[&RigFile]) -> String {
    let Some(first) = files.first() else {
        return String::new();
    };
    if files.len() == 1 {
        return first.path.display().to_string();
    }
    let dir = first.path.parent().unwrap_or(Path::new("/"));
    let names: Vec<String> = files
        .iter()
        .filter_map(|f| f.path.file_name().map(|n| n.to_string_lossy().into_owned()))
        .collect();
    let mut common = names[0].clone();
    for n in &names[1..] {
        let shared = common
            .char_indices()
            .zip(n.chars())
            .take_while(|((_, a), b)| a == b)
            .last()
            .map_or(0, |((i, a), _)| i + a.len_utf8());
        common.truncate(shared);
    }
    if files.iter().all(|f| f.path.parent() == Some(dir)) && common.len() > "twip_".len() {
        format!("{}*", dir.join(common).display())
    } else if files.len() <= 3 {
        files
            .iter()
            .map(|f| f.path.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    } else {
        format!("{} paths in {}", files.len(), dir.display())
    }
}

/// One glob per directory and rig for `files`, at most `most` of them, then how many more.
pub fn summary(files: &[&RigFile], most: usize) -> String {
    let mut groups: BTreeMap<(PathBuf, Option<&str>), Vec<&RigFile>> = BTreeMap::new();
    for f in files {
        let dir = f.path.parent().map(Path::to_path_buf).unwrap_or_default();
        groups.entry((dir, f.rig.as_deref())).or_default().push(f);
    }
    let mut parts: Vec<String> = groups.values().take(most).map(|g| pattern(g)).collect();
    if groups.len() > most {
        parts.push(format!("and {} more", groups.len() - most));
    }
    parts.join(", ")
}

/// What [`clean`] did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Cleaned {
    /// What was removed, per rig (`None`: of no rig of this user's).
    pub removed: BTreeMap<Option<String>, Vec<RigFile>>,
    /// Rigs left alone: a process of theirs runs (or started meanwhile).
    pub running: BTreeSet<String>,
    /// Rigs whose files are kept by design (`--all` removes those).
    pub kept: BTreeSet<String>,
    /// What could not be removed, and why.
    pub failed: Vec<(PathBuf, String)>,
}

impl Cleaned {
    /// How many paths were removed.
    pub fn count(&self) -> usize {
        self.removed.values().map(Vec::len).sum()
    }

    /// The report `twip-rig clean` prints: a line per rig removed from (a glob per place), then
    /// what was left and why.
    pub fn text(&self) -> String {
        let mut out = String::new();
        for (rig, files) in &self.removed {
            let what = match rig {
                Some(rig) => format!("rig {rig:?}"),
                None => "no rig of this user's".to_owned(),
            };
            let refs: Vec<&RigFile> = files.iter().collect();
            out += &format!("removed {} of {what}: {}\n", files.len(), summary(&refs, usize::MAX));
        }
        if !self.running.is_empty() {
            out += &format!(
                "left alone, running: {}\n",
                self.running.iter().map(String::as_str).collect::<Vec<_>>().join(", ")
            );
        }
        if !self.kept.is_empty() {
            out += &format!(
                "kept by design: the node-id file, directory and iceoryx2 root of {} rig(s) not running (twip-rig \
                 clean --all removes them)\n",
                self.kept.len()
            );
        }
        for (p, e) in &self.failed {
            out += &format!("could not remove {}: {e}\n", p.display());
        }
        out += &format!("{} path(s) removed, {} failure(s)\n", self.count(), self.failed.len());
        out
    }
}

/// Holds a rig's set-up lock and lease exclusively, so that none of its processes starts while
/// its files are removed (one that tries waits for the lock), and with `claims` every role claim
/// too (one that tries is refused), for when the directory that holds them goes. `None` when a
/// process of the rig runs or is starting.
struct Quiet {
    _held: Vec<File>,
}

impl Quiet {
    fn take(dir: &Path, claims: bool) -> Option<Self> {
        let take = |path: PathBuf, create: bool| -> Result<Option<File>, ()> {
            if !create && std::fs::symlink_metadata(&path).is_err() {
                return Ok(None);
            }
            let file = open_private_file(&path).map_err(|_| ())?;
            match file.try_lock() {
                Ok(()) => Ok(Some(file)),
                Err(_) => Err(()),
            }
        };
        let mut held = vec![
            take(dir.join("lock"), false).ok()?,
            take(dir.join("lease"), false).ok()?,
        ];
        let roles = dir.join("roles");
        if claims {
            // Every claim there is and can be, so that no process takes one in a directory that goes.
            std::fs::DirBuilder::new().mode(0o700).create(&roles).ok();
            let mut every: BTreeSet<PathBuf> = ROLES.iter().map(|r| roles.join(format!("{r}.lock"))).collect();
            if let Ok(entries) = std::fs::read_dir(&roles) {
                every.extend(entries.flatten().map(|e| e.path()));
            }
            for path in every {
                held.push(take(path, true).ok()?);
            }
        } else if std::fs::read_dir(&roles).is_ok_and(|entries| {
            entries
                .flatten()
                .filter_map(|e| open_existing(&e.path()))
                .any(|f| self::held(&f, false))
        }) {
            return None;
        }
        Some(Self {
            _held: held.into_iter().flatten().collect(),
        })
    }
}

/// Removes this user's stale rig files (with `all`, also what rigs not running keep by design),
/// of the rigs in `only` when it is not empty. Never a file of a live rig, nor another user's.
pub fn clean(all: bool, only: &[String]) -> Cleaned {
    let inventory = gather();
    let uid = euid();
    let rigs = rig_dirs(&bases(uid));
    let wanted = |rig: &Option<String>| only.is_empty() || rig.as_ref().is_some_and(|r| only.contains(r));
    let mut out = Cleaned::default();
    let mut by_rig: BTreeMap<Option<String>, Vec<&RigFile>> = BTreeMap::new();
    for f in &inventory.files {
        if f.uid != uid || !wanted(&f.rig) {
            continue;
        }
        let live = !f.users.is_empty() || f.rig.as_ref().is_some_and(|r| inventory.live_rigs.contains(r));
        match f.class {
            _ if live => {
                if let Some(r) = &f.rig {
                    out.running.insert(r.clone());
                }
            }
            Class::KeptByDesign if !all => {
                if let Some(r) = &f.rig {
                    out.kept.insert(r.clone());
                }
            }
            // The user's own file that others may write, of a rig not running: as stale.
            Class::Stale | Class::KeptByDesign | Class::WritableByOthers => {
                by_rig.entry(f.rig.clone()).or_default().push(f);
            }
            Class::Live | Class::Foreign | Class::OtherUsers => {}
        }
    }
    for (rig, files) in by_rig {
        if rig.as_ref().is_some_and(|r| out.running.contains(r)) {
            continue;
        }
        // No process of the rig may start while its files go: its lock and lease held, in every
        // private place it has a directory in.
        let dirs: Vec<&RigDir> = rigs.iter().filter(|d| Some(&d.rig) == rig.as_ref()).collect();
        let removes_dir = files.iter().any(|f| dirs.iter().any(|d| d.dir == f.path));
        let quiet: Option<Vec<Quiet>> = dirs.iter().map(|d| Quiet::take(&d.dir, removes_dir)).collect();
        let Some(_quiet) = quiet else {
            if let Some(r) = rig {
                out.running.insert(r);
            }
            continue;
        };
        let mut removed = Vec::new();
        // Files first, the directory that holds the lock last: a process that waited for the
        // lock then finds no directory and makes a new one.
        let (dirs_last, files_first): (Vec<&&RigFile>, Vec<&&RigFile>) = files
            .iter()
            .partition(|f| f.dir && dirs.iter().any(|d| d.dir == f.path));
        for f in files_first.into_iter().chain(dirs_last) {
            let result = if f.dir {
                std::fs::remove_dir_all(&f.path)
            } else {
                std::fs::remove_file(&f.path)
            };
            match result {
                Ok(()) => removed.push((*f).clone()),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => out.failed.push((f.path.clone(), e.to_string())),
            }
        }
        if !removed.is_empty() {
            out.removed.insert(rig, removed);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const ME: u32 = 1000;
    const NODE_ID: &str = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5_node.0_10_0.global_mgmt";

    fn seen(path: &str, uid: u32, mode: u32) -> Seen {
        Seen {
            path: PathBuf::from(path),
            uid,
            mode,
            dir: !path.starts_with("/dev/shm") && !path.ends_with("/token"),
            users: Vec::new(),
        }
    }

    fn rig(name: &str, token: &str, in_use: bool) -> RigDir {
        RigDir {
            rig: name.to_owned(),
            dir: PathBuf::from(format!("/tmp/twip-rig-{ME}/{name}")),
            token: Some(token.to_owned()),
            in_use,
        }
    }

    fn class_of(files: &[RigFile], path: &str) -> Class {
        match files.iter().find(|f| f.path == Path::new(path)) {
            Some(f) => f.class,
            None => panic!("{path} not classified: {files:?}"),
        }
    }

    #[test]
    fn shm_names_split_into_user_rig_token_and_rest() {
        let name = format!("twip_u1000_lab-2.abcdefgh_{NODE_ID}");
        let n = parse_shm_name(&name);
        assert_eq!(
            n,
            Some(ShmName {
                uid: 1000,
                rig: "lab-2",
                token: "abcdefgh",
                rest: NODE_ID
            })
        );
        assert!(n.is_some_and(|n| is_node_id_file(n.rest)));
        assert!(!is_node_id_file(
            "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5_7_9.connection"
        ));
        for bad in [
            "twip_lab_1.data",
            "twip_u_lab.abcdefgh_x",
            "twip_u01_lab.abcdefgh_x",
            "twip_u1000_lab.abcdefg_x",
            "twip_u1000_lab.abcdefgh",
            "twip_u1000_l b.abcdefgh_x",
            "twip_u99999999999_lab.abcdefgh_x",
        ] {
            assert_eq!(parse_shm_name(bad), None, "{bad}");
        }
    }

    proptest::proptest! {
        /// Every name a rig's prefix starts splits back into its user, rig and token, and
        /// `is_rig_file` says the same of it.
        #[test]
        fn every_rig_file_name_splits_back_into_its_parts(
            uid in proptest::num::u32::ANY,
            rig in "[A-Za-z0-9_-]{1,40}",
            token_bytes in proptest::array::uniform5(proptest::num::u8::ANY),
            rest in "[ -~]{0,80}",
        ) {
            let token = super::super::token_from_bytes(token_bytes);
            let name = format!("{}{rest}", super::super::prefix(uid, &rig, &token));
            let parsed = parse_shm_name(&name);
            proptest::prop_assert_eq!(parsed, Some(ShmName { uid, rig: &rig, token: &token, rest: &rest }));
            proptest::prop_assert!(super::super::is_rig_file(&name, uid, &rig));
        }
    }

    #[test]
    fn a_clean_rigs_node_id_directory_and_root_are_kept_by_design_not_stale() {
        let base = format!("/tmp/twip-rig-{ME}");
        let (files, _) = classify(
            ME,
            &[
                seen(&format!("/dev/shm/twip_u{ME}_lab.abcdefgh_{NODE_ID}"), ME, 0o600),
                seen(&format!("{base}/lab"), ME, 0o700),
                seen(&format!("{base}/lab/token"), ME, 0o600),
                seen(&format!("{base}/i.abcdefgh"), ME, 0o700),
                // An older token of the same rig, and a root no rig names.
                seen(&format!("/dev/shm/twip_u{ME}_lab.zzzzzzzz_{NODE_ID}"), ME, 0o600),
                seen(&format!("{base}/i.qqqqqqqq"), ME, 0o700),
                // A rig that has no directory any more (its token is lost).
                seen(&format!("/dev/shm/twip_u{ME}_gone.abcdefgh_{NODE_ID}"), ME, 0o600),
                // The old naming.
                seen("/dev/shm/twip_lab_9204dd18_1.data", ME, 0o600),
            ],
            &[rig("lab", "abcdefgh", false)],
        );
        for kept in [
            format!("/dev/shm/twip_u{ME}_lab.abcdefgh_{NODE_ID}"),
            format!("{base}/lab"),
            format!("{base}/lab/token"),
            format!("{base}/i.abcdefgh"),
        ] {
            assert_eq!(class_of(&files, &kept), Class::KeptByDesign, "{kept}");
        }
        for stale in [
            format!("/dev/shm/twip_u{ME}_lab.zzzzzzzz_{NODE_ID}"),
            format!("{base}/i.qqqqqqqq"),
            format!("/dev/shm/twip_u{ME}_gone.abcdefgh_{NODE_ID}"),
            "/dev/shm/twip_lab_9204dd18_1.data".to_owned(),
        ] {
            assert_eq!(class_of(&files, &stale), Class::Stale, "{stale}");
        }
    }

    #[test]
    fn a_rig_that_did_not_end_cleanly_has_its_token_reset_and_a_live_one_is_left_alone() {
        let base = format!("/tmp/twip-rig-{ME}");
        let segment =
            format!("/dev/shm/twip_u{ME}_lab.abcdefgh_9204dd183d1c4d8e1ff592a30766ffa6765aa8b5_1_2.connection");
        let mut used = seen(&format!("/dev/shm/twip_u{ME}_run.bbbbbbbb_x.data"), ME, 0o600);
        used.users = vec![4242];
        let all = [
            seen(&format!("/dev/shm/twip_u{ME}_lab.abcdefgh_{NODE_ID}"), ME, 0o600),
            seen(&segment, ME, 0o600),
            seen(&format!("{base}/lab"), ME, 0o700),
            seen(&format!("{base}/lab/token"), ME, 0o600),
            seen(&format!("{base}/i.abcdefgh"), ME, 0o700),
            // A rig whose lease is held, and one whose file a live process maps.
            seen(&format!("/dev/shm/twip_u{ME}_held.cccccccc_{NODE_ID}"), ME, 0o600),
            seen(&format!("{base}/i.cccccccc"), ME, 0o700),
            used,
            seen(&format!("/dev/shm/twip_u{ME}_run.bbbbbbbb_{NODE_ID}"), ME, 0o600),
        ];
        let (files, live) = classify(
            ME,
            &all,
            &[rig("lab", "abcdefgh", false), rig("held", "cccccccc", true)],
        );
        assert_eq!(live, BTreeSet::from(["held".to_owned(), "run".to_owned()]));
        for stale in [
            format!("/dev/shm/twip_u{ME}_lab.abcdefgh_{NODE_ID}"),
            segment,
            format!("{base}/lab/token"),
            format!("{base}/i.abcdefgh"),
        ] {
            assert_eq!(class_of(&files, &stale), Class::Stale, "{stale}");
        }
        assert_eq!(class_of(&files, &format!("{base}/lab")), Class::KeptByDesign);
        for live in [
            format!("/dev/shm/twip_u{ME}_held.cccccccc_{NODE_ID}"),
            format!("{base}/i.cccccccc"),
            format!("/dev/shm/twip_u{ME}_run.bbbbbbbb_x.data"),
            format!("/dev/shm/twip_u{ME}_run.bbbbbbbb_{NODE_ID}"),
        ] {
            assert_eq!(class_of(&files, &live), Class::Live, "{live}");
        }
    }

    #[test]
    fn other_users_files_are_theirs_unless_they_sit_at_someone_elses_names_or_are_open() {
        let (files, _) = classify(
            ME,
            &[
                seen(&format!("/dev/shm/twip_u65534_lab.abcdefgh_{NODE_ID}"), 65534, 0o600),
                seen(&format!("/dev/shm/twip_u{ME}_lab.abcdefgh_{NODE_ID}"), 65534, 0o600),
                seen("/dev/shm/twip_lab_9204dd18_1.data", 0, 0o600),
                seen(&format!("/dev/shm/twip_u{ME}_lab.abcdefgh_{NODE_ID}x"), ME, 0o666),
            ],
            &[],
        );
        assert_eq!(
            class_of(&files, &format!("/dev/shm/twip_u65534_lab.abcdefgh_{NODE_ID}")),
            Class::OtherUsers
        );
        assert_eq!(
            class_of(&files, &format!("/dev/shm/twip_u{ME}_lab.abcdefgh_{NODE_ID}")),
            Class::Foreign
        );
        assert_eq!(class_of(&files, "/dev/shm/twip_lab_9204dd18_1.data"), Class::OtherUsers);
        assert_eq!(
            class_of(&files, &format!("/dev/shm/twip_u{ME}_lab.abcdefgh_{NODE_ID}x")),
            Class::WritableByOthers
        );
    }

    #[test]
    fn many_files_are_summarised_by_a_glob_per_rig() {
        let file = |path: &str, rig: &str| RigFile {
            path: PathBuf::from(path),
            uid: ME,
            mode: 0o600,
            dir: false,
            rig: Some(rig.to_owned()),
            users: Vec::new(),
            class: Class::Stale,
        };
        let files: Vec<RigFile> = (0..5)
            .map(|i| file(&format!("/dev/shm/twip_u{ME}_t1_a.abcdefgh_{i}.data"), "t1_a"))
            .chain((0..3).map(|i| file(&format!("/dev/shm/twip_u{ME}_t1_b.bbbbbbbb_{i}.data"), "t1_b")))
            .chain([file(&format!("/dev/shm/twip_u{ME}_t2.cccccccc_{NODE_ID}"), "t2")])
            .collect();
        let refs: Vec<&RigFile> = files.iter().collect();
        assert_eq!(
            summary(&refs, 2),
            format!("/dev/shm/twip_u{ME}_t1_a.abcdefgh_*, /dev/shm/twip_u{ME}_t1_b.bbbbbbbb_*, and 1 more")
        );
        assert_eq!(
            summary(&refs[8..], 3),
            format!("/dev/shm/twip_u{ME}_t2.cccccccc_{NODE_ID}")
        );
    }
}
