//! What rigs leave behind, on the real binary: `twip-rig doctor` tells what a rig keeps by design
//! from what is stale, and `twip-rig clean` removes a dead rig's files and never a live rig's.
//!
//! Each test scopes `clean` to its own rigs (`--rig`): other rigs of this user, of other tests or
//! sessions, are not these tests' to remove. Every rig is removed afterwards (TestRig).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

mod common;

use common::{TestRig, signal_group, turn, wait_with_limit};
use std::path::PathBuf;
use std::process::{Command, Output};
use std::time::Duration;
use twip_common::shm;

/// This user's `/dev/shm` files of the rig `name`, any token.
fn shm_files(name: &str) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(shm::SHM_DIR)
        .unwrap()
        .flatten()
        .filter(|e| shm::is_rig_file(&e.file_name().to_string_lossy(), shm::euid(), name))
        .map(|e| e.path())
        .collect();
    files.sort();
    files
}

fn twip(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_twip-rig"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn doctor_reports_what_a_rig_keeps_by_design_apart_from_what_is_stale() {
    let _turn = turn();
    let rig = TestRig::new("kept");
    let mut child = rig.spawn(&["rig.duration_s=1"]);
    assert_eq!(wait_with_limit(&mut child, Duration::from_secs(60)).code(), Some(0));
    let left = shm_files(&rig.name);
    assert_eq!(left.len(), 1, "a clean run keeps its node-id file only: {left:?}");

    let config = rig.config().to_str().unwrap();
    let out = twip(&[
        "doctor",
        "--json",
        "--config",
        config,
        "--set",
        &format!("rig.name={}", rig.name),
    ]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let files = v["rig_files"]
        .as_array()
        .unwrap_or_else(|| panic!("no rig_files in {v}"));
    let of_rig: Vec<&serde_json::Value> = files.iter().filter(|f| f["rig"] == rig.name.as_str()).collect();
    let node_id = of_rig
        .iter()
        .find(|f| f["path"] == left[0].to_str().unwrap())
        .unwrap_or_else(|| panic!("{} not listed: {of_rig:?}", left[0].display()));
    assert_eq!(node_id["class"], "kept_by_design", "{node_id}");
    // Its directory and iceoryx2 root too; nothing of it stale, and no warning about it.
    assert!(of_rig.len() >= 3, "{of_rig:?}");
    assert!(of_rig.iter().all(|f| f["class"] == "kept_by_design"), "{of_rig:?}");
    let checks = v["checks"].as_array().unwrap();
    let kept = checks.iter().find(|c| c["name"] == "rig_resources.kept").unwrap();
    assert_eq!(kept["level"], "ok", "{kept}");
    for c in checks.iter().filter(|c| c["level"] != "ok") {
        let text = c.to_string();
        assert!(
            !text.contains(&rig.name),
            "{} warns about a rig that ended cleanly: {text}",
            c["name"]
        );
    }
}

#[test]
fn clean_removes_a_dead_rigs_files_and_leaves_a_live_rigs_alone() {
    let _turn = turn();
    // A rig killed outright (every process SIGKILLed: nothing ends cleanly), and a file of an
    // older token of it.
    let dead = TestRig::new("dead");
    let mut child = dead.spawn_in_own_group(&["rig.duration_s=30"]);
    dead.wait_for_motion(Duration::from_secs(30));
    signal_group(child.id(), "KILL");
    wait_with_limit(&mut child, Duration::from_secs(10));
    std::thread::sleep(Duration::from_millis(300)); // the children die with the group
    let older = PathBuf::from(format!(
        "{}/twip_u{}_{}.aaaaaaaa_x.data",
        shm::SHM_DIR,
        shm::euid(),
        dead.name
    ));
    std::fs::write(&older, b"left over").unwrap();
    let dead_files = shm_files(&dead.name);
    assert!(dead_files.len() > 2, "{dead_files:?}");

    // A rig that runs meanwhile.
    let live = TestRig::new("live");
    let mut running = live.spawn(&["rig.duration_s=6"]);
    live.wait_for_motion(Duration::from_secs(30));
    let live_files = shm_files(&live.name);
    assert!(live_files.len() > 2, "{live_files:?}");

    let out = twip(&["clean", "--rig", &dead.name, "--rig", &live.name]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert!(
        text.contains(&format!("removed {} of rig {:?}", dead_files.len() + 2, dead.name)),
        "its /dev/shm files, its token and its root:\n{text}"
    );
    assert!(text.contains(&format!("left alone, running: {}", live.name)), "{text}");
    assert!(shm_files(&dead.name).is_empty(), "{:?}", shm_files(&dead.name));
    // The live rig's files are all there and it runs to its end undisturbed.
    for f in &live_files {
        assert!(f.exists(), "{} of the live rig was removed:\n{text}", f.display());
    }
    assert_eq!(wait_with_limit(&mut running, Duration::from_secs(60)).code(), Some(0));
    assert_eq!(live.summary()["outcome"], "completed");

    // The dead rig starts afresh, then `--all` takes what it keeps by design as well.
    let mut again = dead.spawn(&["rig.duration_s=1"]);
    assert_eq!(wait_with_limit(&mut again, Duration::from_secs(60)).code(), Some(0));
    assert_eq!(shm_files(&dead.name).len(), 1);
    let out = twip(&["clean", "--rig", &dead.name]);
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("kept by design"),
        "{out:?}"
    );
    assert_eq!(shm_files(&dead.name).len(), 1, "kept without --all");
    let out = twip(&["clean", "--all", "--rig", &dead.name]);
    assert!(out.status.success(), "{out:?}");
    assert!(shm_files(&dead.name).is_empty());
    let private = twip_common::transport::private_dir(&dead.name, false).unwrap();
    assert!(!private.exists(), "{} is left", private.display());
}
