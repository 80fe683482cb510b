//! Helpers of the tests that run the real-time rig: a rig of its own per test (name, folder,
//! cleanup), the launcher with overrides and an optional fault schedule, time limits.

#![allow(clippy::unwrap_used, clippy::expect_used, dead_code)] // test code; each test file uses a part

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The rig tests of one file take the rig in turn: they share two cores.
pub static ONE_RIG_AT_A_TIME: Mutex<()> = Mutex::new(());

/// Takes the rig for one test.
pub fn turn() -> std::sync::MutexGuard<'static, ()> {
    ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// A rig of one test: its name, folder, launch file, and cleanup.
pub struct TestRig {
    /// The rig's name (its iceoryx2 resources and services).
    pub name: String,
    dir: tempfile::TempDir,
    config: PathBuf,
}

impl TestRig {
    /// A rig on the shipped launch.toml.
    pub fn new(tag: &str) -> Self {
        Self::with_extra(tag, "")
    }

    /// A rig on the shipped launch.toml with `extra` TOML appended (e.g. `[[faults]]`).
    pub fn with_extra(tag: &str, extra: &str) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let shipped = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("launch.toml")).unwrap();
        let config = dir.path().join("launch.toml");
        std::fs::write(&config, format!("{shipped}\n{extra}\n")).unwrap();
        Self {
            name: format!("t{}_{tag}", std::process::id()),
            dir,
            config,
        }
    }

    /// The run folder.
    pub fn out(&self) -> PathBuf {
        self.dir.path().join("run")
    }

    /// The launch file.
    pub fn config(&self) -> &Path {
        &self.config
    }

    /// The overrides every test uses, plus `extra`, as `--set` arguments.
    pub fn sets(&self, extra: &[&str]) -> Vec<String> {
        let mut sets = vec![
            format!("rig.name={}", self.name),
            format!("rig.out_dir=\"{}\"", self.out().display()),
            // Timing on a shared 2-core VM is not what these tests check: no budget failures,
            // and watchdogs that only a dead process trips.
            "rig.max_deadline_miss_fraction=1".to_string(),
            "plant.controller_timeout_s=0.5".to_string(),
            "controller.plant_timeout_s=0.5".to_string(),
        ];
        sets.extend(extra.iter().map(|s| s.to_string()));
        let mut args = Vec::new();
        for s in sets {
            args.push("--set".into());
            args.push(s);
        }
        args
    }

    /// `twip-rig launch` of this rig.
    pub fn spawn(&self, extra: &[&str]) -> Child {
        Command::new(env!("CARGO_BIN_EXE_twip-rig"))
            .arg("launch")
            .arg(&self.config)
            .args(self.sets(extra))
            .spawn()
            .unwrap()
    }

    /// `twip-rig launch` of this rig in a process group of its own, as a terminal's shell starts a
    /// foreground job: its children join that group, so [`signal_group`] reaches all of them at
    /// once, as Ctrl-C does. The group's id is the launcher's pid.
    pub fn spawn_in_own_group(&self, extra: &[&str]) -> Child {
        use std::os::unix::process::CommandExt;
        Command::new(env!("CARGO_BIN_EXE_twip-rig"))
            .arg("launch")
            .arg(&self.config)
            .args(self.sets(extra))
            .process_group(0)
            .spawn()
            .unwrap()
    }

    /// `twip-rig <service>` of this rig, started by hand, its output captured.
    pub fn service(&self, service: &str, extra: &[&str]) -> std::process::Output {
        Command::new(env!("CARGO_BIN_EXE_twip-rig"))
            .arg(service)
            .arg("--config")
            .arg(&self.config)
            .args(self.sets(extra))
            .output()
            .unwrap()
    }

    /// The run's `summary.json`.
    pub fn summary(&self) -> serde_json::Value {
        let text = std::fs::read_to_string(self.out().join("summary.json")).unwrap();
        serde_json::from_str(&text).unwrap()
    }

    /// The pid of a child, from `processes.json` (waits for the file).
    pub fn pid_of(&self, role: &str) -> u32 {
        let path = self.out().join("processes.json");
        let deadline = Instant::now() + Duration::from_secs(10);
        while !path.exists() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let children = v["children"].as_array().unwrap();
        let entry = children.iter().find(|c| c[0] == role).unwrap();
        entry[1].as_u64().unwrap() as u32
    }

    /// Waits until the plant has started the motion (its state samples name a start).
    pub fn wait_for_motion(&self, limit: Duration) {
        let path = self.out().join("events.csv");
        let deadline = Instant::now() + limit;
        while Instant::now() < deadline {
            if std::fs::read_to_string(&path).is_ok_and(|t| t.lines().count() > 1) {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        panic!("the motion did not start within {limit:?}");
    }

    /// The events of `summary.json` of `kind`.
    pub fn events(&self, kind: &str) -> Vec<serde_json::Value> {
        self.summary()["events"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|e| e["kind"] == kind)
            .cloned()
            .collect()
    }
}

impl Drop for TestRig {
    fn drop(&mut self) {
        twip_common::transport::remove_rig_files(&self.name);
    }
}

/// Waits for `child` at most `limit`, killing it past that (a wedged rig fails fast).
pub fn wait_with_limit(child: &mut Child, limit: Duration) -> ExitStatus {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the rig did not end within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// `kill -SIG pid`.
pub fn signal(pid: u32, sig: &str) {
    let status = Command::new("kill")
        .arg(format!("-{sig}"))
        .arg(pid.to_string())
        .status()
        .unwrap();
    assert!(status.success(), "kill -{sig} {pid}");
}

/// `kill -SIG -- -pgid`: the signal to every process of the group, as a terminal sends Ctrl-C.
pub fn signal_group(pgid: u32, sig: &str) {
    let status = Command::new("kill")
        .arg(format!("-{sig}"))
        .arg("--")
        .arg(format!("-{pgid}"))
        .status()
        .unwrap();
    assert!(status.success(), "kill -{sig} -- -{pgid}");
}

/// True while `pid` exists and is not a zombie.
pub fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| {
            s.rsplit_once(')')
                .map(|(_, rest)| rest.trim_start().starts_with(['Z', 'X']))
        })
        .is_some_and(|zombie| !zombie)
}

/// The hardware paths' acceptance against lockstep of the same scenario: max |φ| within 10 %,
/// final x within 0.1 m.
pub fn assert_agrees_with_lockstep(label: &str, phi_max: f64, x_final: f64, lockstep: &twip_lockstep::sim::SimSummary) {
    assert!(
        (phi_max - lockstep.phi_max_rad).abs() <= 0.1 * lockstep.phi_max_rad,
        "{label}: max |φ| {phi_max} vs lockstep {}",
        lockstep.phi_max_rad
    );
    assert!(
        (x_final - lockstep.x_final_m).abs() <= 0.1,
        "{label}: final x {x_final} vs lockstep {}",
        lockstep.x_final_m
    );
}

/// `twip-rig ARGS`, its output captured.
pub fn twip(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_twip-rig"))
        .args(args)
        .output()
        .unwrap()
}

/// stdout and stderr of `o`, for messages.
pub fn text(o: &std::process::Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The messages of `topic` in the MCAP file at `path`, as JSON (read with the `mcap` crate,
/// independent of the rig's writer).
pub fn mcap_messages(path: &Path, topic: &str) -> Vec<serde_json::Value> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == topic)
        .map(|m| serde_json::from_slice(&m.data).unwrap())
        .collect()
}
