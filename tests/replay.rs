//! `twip-rig replay` on a recording of the real-time rig: the run's own configuration reproduces
//! every command bit for bit; a change shows and `--max-diff` fails on it; `--resimulate` with
//! another τ is `sim` with it; a killed run, an older build's run and files that are not runs
//! are each told apart.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{TestRig, text, turn, twip, wait_with_limit};
use std::path::Path;
use std::process::Output;
use std::time::Duration;

fn json(o: &Output) -> serde_json::Value {
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        )
    })
}

/// `run.mcap` of `from` copied to `to` without its metadata records (what a build before the
/// run folder recorded its configuration wrote).
fn without_metadata(from: &Path, to: &Path) {
    let bytes = std::fs::read(from).unwrap();
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(to).unwrap())).unwrap();
    let mut ids = std::collections::HashMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let id = *ids.entry(m.channel.id).or_insert_with(|| {
            let schema = m.channel.schema.as_ref().unwrap();
            let schema_id = w.add_schema(&schema.name, &schema.encoding, &schema.data).unwrap();
            w.add_channel(
                schema_id,
                &m.channel.topic,
                &m.channel.message_encoding,
                &Default::default(),
            )
            .unwrap()
        });
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: m.sequence,
            log_time: m.log_time,
            publish_time: m.publish_time,
        };
        w.write_to_known_channel(&header, &m.data).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn a_recorded_rig_run_replays_exactly_and_its_changes_show() {
    let _turn = turn();
    let rig = TestRig::new("replay");
    let mut launcher = rig.spawn(&["rig.duration_s=2.5"]);
    assert!(wait_with_limit(&mut launcher, Duration::from_secs(60)).success());
    let run = rig.out();
    let run_s = run.to_string_lossy().into_owned();
    let recorded = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(recorded.contains(&format!("name = \"{}\"", rig.name)), "{recorded}");

    // The run's own configuration: every command again, bit for bit.
    let same = twip(&["replay", &run_s, "--json"]);
    assert!(same.status.success(), "{}", text(&same));
    let v = json(&same);
    assert_eq!(v["replay"]["first_divergence"], serde_json::Value::Null, "{v}");
    assert!(v["replay"]["compared"].as_u64().unwrap() > 2000, "{v}");
    assert_eq!(v["mode"], "open loop");
    assert!(v["source"]["warnings"].as_array().unwrap().is_empty(), "{v}");
    let plain = twip(&["replay", &run_s]);
    assert!(
        text(&plain).contains("open loop") && text(&plain).contains("bit for bit"),
        "{}",
        text(&plain)
    );
    assert!(run.join("replay/replay.png").is_file());

    // Another controller on the same states: the difference, and a CI threshold on it.
    let changed = twip(&["replay", &run_s, "--set", "controller.switching=false", "--json"]);
    assert!(changed.status.success(), "{}", text(&changed));
    let v = json(&changed);
    assert!(v["replay"]["rms_diff_nm"].as_f64().unwrap() > 1.0, "{v}");
    assert!(v["replay"]["first_divergence"]["t_s"].as_f64().unwrap() < 0.05, "{v}");
    let strict = twip(&[
        "replay",
        &run_s,
        "--set",
        "controller.switching=false",
        "--max-diff",
        "0.5",
    ]);
    assert_eq!(strict.status.code(), Some(1), "{}", text(&strict));
    assert!(text(&strict).contains("--max-diff 0.5"), "{}", text(&strict));

    // The counterfactual: the same run with τ = 20 ms is `sim` with τ = 20 ms.
    let resim = twip(&[
        "replay",
        &run_s,
        "--resimulate",
        "--set",
        "plant.input_delay_s=0.02",
        "--json",
    ]);
    assert!(resim.status.success(), "{}", text(&resim));
    let config = rig.config().to_string_lossy().into_owned();
    let out = run.join("sim").to_string_lossy().into_owned();
    let sim = twip(&[
        "sim",
        "-c",
        &config,
        "--set",
        "rig.duration_s=2.5",
        "--set",
        "plant.input_delay_s=0.02",
        "--out",
        &out,
        "--json",
    ]);
    assert!(sim.status.success(), "{}", text(&sim));
    assert_eq!(json(&resim)["resimulation"]["summary"], json(&sim));

    // A killed run: the file cut short is read up to there, with a warning.
    let cut = run.join("cut.mcap");
    let bytes = std::fs::read(run.join("run.mcap")).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let damaged = twip(&["replay", &cut.to_string_lossy(), "--json"]);
    assert!(damaged.status.success(), "{}", text(&damaged));
    let v = json(&damaged);
    let warnings = v["source"]["warnings"].to_string();
    assert!(warnings.contains("killed"), "{v}");
    assert_eq!(v["replay"]["first_divergence"], serde_json::Value::Null, "{v}");

    // An older build's run: no configuration recorded; refused without --config, replayed with it.
    let old = tempfile::tempdir().unwrap();
    without_metadata(&run.join("run.mcap"), &old.path().join("run.mcap"));
    let old_s = old.path().to_string_lossy().into_owned();
    let refused = twip(&["replay", &old_s]);
    assert!(!refused.status.success());
    assert!(
        text(&refused).contains("older build") && text(&refused).contains("--config"),
        "{}",
        text(&refused)
    );
    let given = twip(&["replay", &old_s, "--config", &config, "--json"]);
    assert!(given.status.success(), "{}", text(&given));
    let v = json(&given);
    assert!(v["source"]["warnings"].to_string().contains("older build"), "{v}");
    assert_eq!(v["replay"]["first_divergence"], serde_json::Value::Null, "{v}");

    // Not runs at all.
    let nothing = twip(&["replay", &old.path().join("none").to_string_lossy()]);
    assert!(
        !nothing.status.success() && text(&nothing).contains("no such run"),
        "{}",
        text(&nothing)
    );
    let junk = old.path().join("junk.mcap");
    std::fs::write(&junk, b"{\"not\": \"mcap\"}").unwrap();
    let junk_out = twip(&["replay", &junk.to_string_lossy()]);
    assert!(
        !junk_out.status.success() && text(&junk_out).contains("not a readable MCAP"),
        "{}",
        text(&junk_out)
    );
    let bad_key = twip(&["replay", &run_s, "--set", "controller.q=[1, 2]"]);
    assert!(
        !bad_key.status.success() && text(&bad_key).contains("controller.q"),
        "{}",
        text(&bad_key)
    );
}

/// The `[plant]` block's value of `key` in `identified.toml`.
fn identified(path: &Path, section: &str, key: &str) -> f64 {
    let table: toml::Table = std::fs::read_to_string(path).unwrap().parse().unwrap();
    let mut node = &table["plant"];
    if !section.is_empty() {
        node = &node[section];
    }
    node[key].as_float().unwrap()
}

#[test]
fn identify_recovers_a_real_time_runs_plant_and_delay_and_resimulates_with_it() {
    let _turn = turn();
    let rig = TestRig::new("identify");
    // The robot differs from the controller's model: l +20 %, I_B +25 %, τ 14 ms (the design
    // knows the delay, not the plant).
    let mut launcher = rig.spawn(&[
        "rig.duration_s=4",
        "plant.params.com_height_m=1.2",
        "plant.params.body_inertia_kg_m2=15",
        "plant.input_delay_s=0.014",
        "controller.design_delay_s=0.014",
    ]);
    assert!(wait_with_limit(&mut launcher, Duration::from_secs(60)).success());
    let run = rig.out();
    let run_s = run.to_string_lossy().into_owned();
    // From the controller's model (the default start): the truth is what the data says.
    let fit = twip(&["identify", &run_s]);
    assert!(fit.status.success(), "{}", text(&fit));
    let block = run.join("identified.toml");
    let close = |got: f64, truth: f64, tol: f64| {
        assert!(
            (got - truth).abs() <= tol * truth.abs(),
            "{got} vs {truth}: {}",
            text(&fit)
        )
    };
    close(identified(&block, "params", "com_height_m"), 1.2, 0.02);
    close(identified(&block, "params", "body_inertia_kg_m2"), 15.0, 0.02);
    assert!(
        (identified(&block, "", "input_delay_s") - 0.014).abs() <= 0.0005,
        "{}",
        text(&fit)
    );
    assert!(
        text(&fit).contains("not separable"),
        "the masses are held with a reason: {}",
        text(&fit)
    );
    assert!(run.join("identify/identify-validation.png").is_file());
    // The fitted plant re-simulates the run closer than the controller's model does.
    let resim = |with: &[&str]| {
        let mut args = vec!["replay", run_s.as_str(), "--resimulate", "--json"];
        args.extend_from_slice(with);
        let o = twip(&args);
        assert!(o.status.success(), "{}", text(&o));
        json(&o)["resimulation"]["rms_diff"][0].as_f64().unwrap()
    };
    let block_s = block.to_string_lossy().into_owned();
    let fitted = resim(&["--with", &block_s]);
    let model = resim(&[
        "--set",
        "plant.params.com_height_m=1.0",
        "--set",
        "plant.params.body_inertia_kg_m2=12",
        "--set",
        "plant.input_delay_s=0.01",
    ]);
    assert!(fitted * 10.0 < model, "RMS φ fitted {fitted} vs model {model}");
    // An unknown key is refused, named.
    let unsupported = twip(&["identify", &run_s, "--params", "bogus_key"]);
    assert!(
        !unsupported.status.success() && text(&unsupported).contains("bogus_key"),
        "{}",
        text(&unsupported)
    );
}
