//! Shared memory another user cannot break (issue 7, section 2), on the real binary.
//!
//! Each test runs short rigs with its own names and cleans up after itself. As root (CI) the
//! other user is real: `setpriv` to uid 65534 (`nobody`) or 65533 (no name) writes and
//! pre-creates files at the rig's names, or runs a rig of its own after root ran one. Not as root,
//! the same paths are driven by this user's own loose-mode file, and the modes are checked.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};
use twip_common::shm;

static ONE_RIG_AT_A_TIME: Mutex<()> = Mutex::new(());

const NOBODY: u32 = 65534;
/// A uid with no passwd entry: a second stranger whose private directory root can spoil.
const STRANGER: u32 = 65533;

fn unique(tag: &str) -> String {
    format!("s{}_{tag}", std::process::id())
}

fn is_root() -> bool {
    shm::euid() == 0
}

/// The binary and launch.toml where any user may run them (the target directory may be private).
struct Exe {
    dir: tempfile::TempDir,
}

impl Exe {
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
        let exe = dir.path().join("twip-rig");
        std::fs::copy(env!("CARGO_BIN_EXE_twip-rig"), &exe).unwrap();
        std::fs::set_permissions(&exe, std::fs::Permissions::from_mode(0o755)).unwrap();
        let config = dir.path().join("launch.toml");
        std::fs::copy(Path::new(env!("CARGO_MANIFEST_DIR")).join("launch.toml"), &config).unwrap();
        std::fs::set_permissions(&config, std::fs::Permissions::from_mode(0o644)).unwrap();
        Self { dir }
    }

    /// A folder `uid` may write, for its run.
    fn out_dir(&self, uid: u32) -> PathBuf {
        let out = self.dir.path().join(format!("out{uid}"));
        if !out.exists() {
            std::fs::create_dir(&out).unwrap();
            std::os::unix::fs::chown(&out, Some(uid), Some(uid)).unwrap();
        }
        out
    }

    /// Runs a one-second rig `name` as `uid` (this process's user when `None`) under a time
    /// limit, with `home` as `$HOME`; returns its status and stderr.
    fn run(&self, name: &str, uid: Option<u32>, home: &Path) -> (ExitStatus, String) {
        let out = self.out_dir(uid.unwrap_or_else(shm::euid)).join(name);
        let log = self.dir.path().join(format!("{name}.log"));
        let mut command = match uid {
            Some(uid) => {
                let mut c = Command::new("setpriv");
                c.arg(format!("--reuid={uid}"))
                    .arg(format!("--regid={uid}"))
                    .arg("--clear-groups")
                    .arg(self.dir.path().join("twip-rig"));
                c
            }
            None => Command::new(self.dir.path().join("twip-rig")),
        };
        command
            .current_dir(self.dir.path())
            .env("HOME", home)
            .arg("launch")
            .arg(self.dir.path().join("launch.toml"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap());
        for set in [
            format!("rig.name={name}"),
            format!("rig.out_dir=\"{}\"", out.display()),
            "rig.duration_s=1".to_string(),
            "rig.max_deadline_miss_fraction=1".to_string(),
            "plant.controller_timeout_s=0.5".to_string(),
            "controller.plant_timeout_s=0.5".to_string(),
        ] {
            command.arg("--set").arg(set);
        }
        let mut child = command.spawn().unwrap();
        let deadline = Instant::now() + Duration::from_secs(90);
        let status = loop {
            if let Some(status) = child.try_wait().unwrap() {
                break status;
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                let _ = child.wait();
                panic!("the rig {name} did not end within 90 s");
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        (status, std::fs::read_to_string(&log).unwrap())
    }
}

/// Runs `script` with `sh -c` as `uid`; true when it succeeded.
fn sh_as(uid: u32, script: &str) -> bool {
    Command::new("setpriv")
        .arg(format!("--reuid={uid}"))
        .arg(format!("--regid={uid}"))
        .arg("--clear-groups")
        .args(["sh", "-c", script])
        .stderr(Stdio::null())
        .status()
        .unwrap()
        .success()
}

/// The `/dev/shm` files of `uid`'s rig `name`, any token.
fn shm_files(uid: u32, name: &str) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(shm::SHM_DIR)
        .unwrap()
        .flatten()
        .filter(|e| shm::is_rig_file(&e.file_name().to_string_lossy(), uid, name))
        .map(|e| e.path())
        .collect();
    files.sort();
    files
}

/// The node-id file among `files`.
fn node_id_file(files: &[PathBuf]) -> PathBuf {
    files
        .iter()
        .find(|f| f.to_string_lossy().ends_with(".global_mgmt"))
        .cloned()
        .unwrap_or_else(|| panic!("no node-id file among {files:?}"))
}

/// Asserts `path` and everything under it belong to `uid` and no other user may write them;
/// directories at `path` itself only `uid` may enter. (Entries that vanish meanwhile, of rigs
/// of other tests, are skipped.)
fn assert_private_tree(path: &Path, uid: u32) {
    let meta = std::fs::symlink_metadata(path).unwrap();
    assert!(meta.is_dir() && !meta.file_type().is_symlink(), "{}", path.display());
    assert_eq!(meta.uid(), uid, "{} owner", path.display());
    assert_eq!(
        meta.mode() & 0o077,
        0,
        "{} mode {:o}",
        path.display(),
        meta.mode() & 0o7777
    );
    let mut stack = vec![path.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        for entry in entries.flatten() {
            let Ok(meta) = std::fs::symlink_metadata(entry.path()) else {
                continue;
            };
            assert_eq!(meta.uid(), uid, "{} owner", entry.path().display());
            assert_eq!(
                meta.mode() & 0o022,
                0,
                "{} mode {:o}",
                entry.path().display(),
                meta.mode() & 0o7777
            );
            if meta.is_dir() {
                stack.push(entry.path());
            }
        }
    }
}

/// Asserts `files` belong to `uid` and no other user may read or write them.
fn assert_private_files(files: &[PathBuf], uid: u32) {
    assert!(!files.is_empty());
    let mut seen = 0;
    for file in files {
        // A rig that runs may drop a segment between the listing and the look.
        let Ok(meta) = std::fs::symlink_metadata(file) else {
            continue;
        };
        seen += 1;
        assert!(meta.is_file(), "{}", file.display());
        assert_eq!(meta.uid(), uid, "{} owner", file.display());
        assert_eq!(
            meta.mode() & 0o077,
            0,
            "{} mode {:o}",
            file.display(),
            meta.mode() & 0o7777
        );
    }
    assert!(seen > 0, "all of {files:?} vanished");
}

/// A launched rig that is killed and cleaned up if the test fails before it ends.
struct Running {
    child: std::process::Child,
    name: String,
}

impl Drop for Running {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        twip_common::transport::remove_rig_files(&self.name);
    }
}

#[test]
fn nothing_a_rig_creates_is_open_to_other_users() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let exe = Exe::new();
    let name = unique("modes");
    let me = shm::euid();
    // A longer run, inspected while it runs.
    let out = exe.out_dir(me).join(&name);
    let child = Command::new(exe.dir.path().join("twip-rig"))
        .arg("launch")
        .arg(exe.dir.path().join("launch.toml"))
        .args(["--set", &format!("rig.name={name}")])
        .args(["--set", &format!("rig.out_dir=\"{}\"", out.display())])
        .args(["--set", "rig.duration_s=3", "--set", "rig.max_deadline_miss_fraction=1"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut rig = Running {
        child,
        name: name.clone(),
    };
    let child = &mut rig.child;
    // Wait until the rig's ports are connected (connection segments in /dev/shm), then look.
    let deadline = Instant::now() + Duration::from_secs(60);
    while !shm_files(me, &name)
        .iter()
        .any(|f| f.to_string_lossy().ends_with(".connection"))
    {
        assert!(Instant::now() < deadline, "the rig made no shared memory within 60 s");
        assert!(
            child.try_wait().unwrap().is_none(),
            "the rig ended before it made its services"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let place = shm::current(&name).expect("the rig has a place");
    let during = shm_files(me, &name);
    assert!(during.len() > 3, "{during:?}");
    assert_private_files(&during, me);
    assert!(during.iter().all(|f| f.to_string_lossy().contains(&place.prefix)));
    assert_private_tree(place.root.parent().unwrap(), me);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        assert!(
            Instant::now() < deadline + Duration::from_secs(30),
            "the rig did not end"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "{status}");
    // What stays after the run: the node-id file, owner-only (iceoryx2 alone makes it 0666).
    let after = shm_files(me, &name);
    assert_private_files(&after, me);
    let node_id = std::fs::metadata(node_id_file(&after)).unwrap();
    assert_eq!(node_id.mode() & 0o777, 0o600);
    assert_private_tree(place.root.parent().unwrap(), me);
    // Nothing under the old names or iceoryx2's shared default root.
    assert!(!Path::new(&format!("/tmp/iceoryx2/twip_{name}")).exists());
    assert!(!place.root.starts_with("/tmp/iceoryx2"), "{}", place.root.display());
    drop(rig); // removes the rig's files
    assert!(shm_files(me, &name).is_empty());
    assert!(!place.root.exists());
}

#[test]
fn a_file_planted_at_a_rig_name_does_not_deny_the_name() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let exe = Exe::new();
    let name = unique("planted");
    let me = shm::euid();
    let home = std::env::var_os("HOME")
        .map(PathBuf::from)
        .unwrap_or_else(|| "/".into());
    let (status, log) = exe.run(&name, None, &home);
    assert!(status.success(), "{status}\n{log}");
    let first = shm::current(&name).unwrap();
    let node_id = node_id_file(&shm_files(me, &name));
    let node_id_str = node_id.display().to_string();

    // The attacker as a real other user: cannot write into the file the run left.
    if is_root() {
        assert!(!sh_as(NOBODY, &format!("printf XXXXXXXXXXXXXXXX > {node_id_str}")));
        assert!(!sh_as(NOBODY, &format!("printf X >> {node_id_str}")));
        let (status, log) = exe.run(&name, None, &home);
        assert!(status.success(), "{status}\n{log}");
        assert_eq!(
            shm::current(&name).unwrap(),
            first,
            "nothing was in the way: the token stays"
        );
    }

    // /dev/shm emptied (a reboot, a cleaner) while the token stayed: the attacker, who saw the
    // names, plants junk at the node-id file's exact name; iceoryx2 alone would then fail with
    // UnableToGenerateUniqueNodeId. Not as root the planted file is this user's, but 0666.
    for f in shm_files(me, &name) {
        std::fs::remove_file(f).unwrap();
    }
    let plant_it = format!("umask 0; printf XXXXXXXXXXXXXXXX > {node_id_str}");
    if is_root() {
        assert!(sh_as(NOBODY, &plant_it));
    } else {
        assert!(Command::new("sh").args(["-c", &plant_it]).status().unwrap().success());
    }
    let (status, log) = exe.run(&name, None, &home);
    assert!(
        status.success(),
        "the planted file denied the rig name: {status}\n{log}"
    );
    // Reported with its path, its owner and the command that clears it.
    let report = log
        .lines()
        .find(|l| l.contains(&node_id_str) && l.contains("clear it with"))
        .unwrap_or_else(|| panic!("no report of {node_id_str} in\n{log}"));
    assert!(report.contains(&format!("rm -f -- {node_id_str}")), "{report}");
    if is_root() {
        assert!(report.contains("owner nobody (uid 65534)"), "{report}");
    } else {
        assert!(report.contains("mode 0666"), "{report}");
    }
    // The rig moved to fresh names and made its node-id file owner-only.
    let second = shm::current(&name).unwrap();
    assert_ne!(second.prefix, first.prefix);
    assert_ne!(second.root, first.root);
    assert!(!first.root.exists(), "the old names' root path is gone");
    let files = shm_files(me, &name);
    let fresh: Vec<PathBuf> = files
        .iter()
        .filter(|f| f.to_string_lossy().contains(&second.prefix))
        .cloned()
        .collect();
    assert_private_files(&fresh, me);
    // The run after that is quiet.
    let (status, log) = exe.run(&name, None, &home);
    assert!(status.success(), "{status}\n{log}");
    assert!(!log.contains("clear it with") && !log.contains("moved from"), "{log}");
    assert_eq!(shm::current(&name).unwrap(), second);

    twip_common::transport::remove_rig_files(&name);
    if is_root() {
        // Root's cleanup also takes the planted file away.
        assert!(shm_files(me, &name).is_empty());
    } else {
        let _ = std::fs::remove_file(&node_id);
    }
}

#[test]
fn another_user_runs_a_rig_after_root_did() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    if !is_root() {
        // Without another user: this user's rigs live in a directory only it may enter, never
        // in iceoryx2's shared default (/tmp/iceoryx2, 0750 for whoever made it first).
        let name = unique("notroot");
        let config = twip_common::transport::rig_config(&name).unwrap();
        let root = PathBuf::from(config.global.root_path().to_string());
        assert!(!root.starts_with("/tmp/iceoryx2"), "{}", root.display());
        assert_private_tree(root.parent().unwrap(), shm::euid());
        twip_common::transport::remove_rig_files(&name);
        return;
    }
    let exe = Exe::new();
    let theirs = unique("nobody");
    let home = std::env::var_os("HOME")
        .map(PathBuf::from)
        .unwrap_or_else(|| "/".into());
    let (status, log) = exe.run(&unique("root"), None, &home);
    assert!(status.success(), "{status}\n{log}");
    twip_common::transport::remove_rig_files(&unique("root"));
    // A stale /tmp/iceoryx2 of root's (what root's runs used to leave) is no obstacle either.
    let legacy = Path::new("/tmp/iceoryx2");
    let made_legacy = !legacy.exists();
    if made_legacy {
        std::fs::create_dir(legacy).unwrap();
        std::fs::set_permissions(legacy, std::fs::Permissions::from_mode(0o750)).unwrap();
    }
    let (status, log) = exe.run(&theirs, Some(NOBODY), Path::new("/nonexistent"));
    if made_legacy {
        let _ = std::fs::remove_dir(legacy);
    }
    assert!(
        status.success(),
        "nobody could not run a rig after root: {status}\n{log}"
    );
    let base = PathBuf::from(format!("/tmp/twip-rig-{NOBODY}"));
    assert_private_tree(&base, NOBODY);
    assert_private_files(&shm_files(NOBODY, &theirs), NOBODY);
    // Clean up as root what nobody left.
    for f in shm_files(NOBODY, &theirs) {
        std::fs::remove_file(f).unwrap();
    }
    let token = std::fs::read_to_string(base.join(&theirs).join("token")).unwrap();
    std::fs::remove_dir_all(base.join(format!("i.{}", token.trim()))).unwrap();
    std::fs::remove_dir_all(base.join(&theirs)).unwrap();
}

#[test]
fn a_private_directory_taken_by_another_user_is_reported_and_avoided() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    if !is_root() {
        // Without another user: a directory of this user's that others may enter is closed.
        let name = unique("loose");
        let config = twip_common::transport::rig_config(&name).unwrap();
        let root = PathBuf::from(config.global.root_path().to_string());
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o777)).unwrap();
        twip_common::transport::rig_config(&name).unwrap();
        assert_eq!(std::fs::metadata(&root).unwrap().mode() & 0o777, 0o700);
        twip_common::transport::remove_rig_files(&name);
        return;
    }
    // Root plays the attacker: it takes the stranger's /tmp/twip-rig-<uid> first.
    let taken = PathBuf::from(format!("/tmp/twip-rig-{STRANGER}"));
    let _ = std::fs::remove_dir_all(&taken);
    std::fs::create_dir(&taken).unwrap();
    std::fs::set_permissions(&taken, std::fs::Permissions::from_mode(0o777)).unwrap();
    let exe = Exe::new();
    let home = exe.out_dir(STRANGER).join("home");
    std::fs::create_dir(&home).unwrap();
    std::os::unix::fs::chown(&home, Some(STRANGER), Some(STRANGER)).unwrap();
    let name = unique("stranger");
    let (status, log) = exe.run(&name, Some(STRANGER), &home);
    let _ = std::fs::remove_dir_all(&taken);
    assert!(status.success(), "{status}\n{log}");
    let report = log
        .lines()
        .find(|l| l.contains(&taken.display().to_string()) && l.contains("clear it with"))
        .unwrap_or_else(|| panic!("no report of {} in\n{log}", taken.display()));
    assert!(report.contains("owner root (uid 0)"), "{report}");
    assert!(
        report.contains(&format!("sudo rm -rf -- {}", taken.display())),
        "{report}"
    );
    // It ran in its own directory under $HOME instead, private.
    let fallback = home.join(".cache/twip-rig");
    assert!(fallback.join(&name).is_dir(), "{log}");
    assert_private_tree(&fallback, STRANGER);
    assert_private_files(&shm_files(STRANGER, &name), STRANGER);
    for f in shm_files(STRANGER, &name) {
        std::fs::remove_file(f).unwrap();
    }
}
