//! The effective configuration a run records reads back as the same scenario.

use super::load;
use crate::provenance::{GIT_REVISION, Provenance, VERSION};
use std::collections::BTreeMap;
use std::path::Path;

const SHIPPED: &str = include_str!("../../../launch.toml");

#[test]
fn the_recorded_configuration_reads_back_as_the_same_scenario() {
    let cases: &[&[&str]] = &[
        &[],
        &[
            "plant.input_delay_s=0.025",
            "controller.q=[500, 10, 10, 10]",
            "rig.duration_s=3",
        ],
        &[
            "controller.law=pid",
            "controller.pid.pitch_kp=200",
            "plant.params.body_mass_kg=9.5",
        ],
        &[
            "plant.disturbance.torque_bias_nm=0.3",
            "plant.delay.jitter=\"uniform\"",
            "plant.delay.jitter_s=0.001",
        ],
        &["controller.delay=measured", "target.a=2.5"],
    ];
    for overrides in cases {
        let original = load(SHIPPED, overrides).unwrap();
        let recorded = Provenance::of(&original).unwrap();
        // Through both records a run keeps: config.toml and the MCAP metadata.
        let from_file = Provenance::from_config_file(&recorded.config_file_text());
        let from_mcap = Provenance::from_metadata(&recorded.metadata()).unwrap();
        assert_eq!(from_mcap, recorded);
        assert_eq!(
            (from_file.version.as_str(), from_file.git_revision.as_str()),
            (VERSION, GIT_REVISION)
        );
        assert_eq!(from_file.source, "test.toml");
        for p in [from_file, from_mcap] {
            let mut again = p.scenario(Path::new("run/config.toml"), &[]).unwrap();
            assert_eq!(again.source, Path::new("run/config.toml"));
            again.source = original.source.clone();
            assert_eq!(again, original, "{overrides:?}");
        }
    }
}

#[test]
fn overrides_apply_on_top_of_the_recorded_configuration() {
    let original = load(SHIPPED, &["plant.input_delay_s=0.02"]).unwrap();
    let p = Provenance::of(&original).unwrap();
    let changed = p
        .scenario(Path::new("r"), &["controller.g=[1, 2, 3, 4]".into()])
        .unwrap();
    assert_eq!(changed.plant.input_delay_ns, 20_000_000);
    assert_eq!(changed.design.g, [1.0, 2.0, 3.0, 4.0]);
    let bad = p
        .scenario(Path::new("r"), &["plant.input_delay_s=-1".into()])
        .unwrap_err();
    assert!(bad.to_string().contains("plant.input_delay_s"), "{bad}");
}

#[test]
fn a_metadata_record_without_the_configuration_is_none() {
    let entries = BTreeMap::from([("twip_rig_version".to_owned(), "0.1.0".to_owned())]);
    assert!(Provenance::from_metadata(&entries).is_none());
    let p = Provenance::from_config_file("[rig]\nduration_s = 2\n");
    assert_eq!(p.git_revision, "unknown");
}
