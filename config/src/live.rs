//! Live parameters: the keys a running rig accepts changes of (`twip-rig param`, the monitor),
//! their values, and a change validated exactly as launch.toml is (the same `--set` path, the
//! same ranges, cross-key rules and messages), refused as a whole when invalid.

use crate::error::ConfigError;
use crate::scenario::Scenario;

/// The keys a running controller retunes without a restart: the weights and gains of the
/// design (solved again off the control thread), the switching law, the slew limit, the PID's
/// gains and the target.
pub const LIVE_KEYS: [&str; 19] = [
    "controller.q",
    "controller.r",
    "controller.g",
    "controller.mu",
    "controller.d",
    "controller.switching",
    "controller.switching_law",
    "controller.boundary_width",
    "controller.torque_slew_limit_nm_per_s",
    "controller.pid.pitch_kp",
    "controller.pid.pitch_ki",
    "controller.pid.pitch_kd",
    "controller.pid.position_kp",
    "controller.pid.position_ki",
    "controller.pid.position_kd",
    "controller.pid.derivative_filter_s",
    "controller.pid.max_pitch_rad",
    "target.a",
    "target.alpha",
];

/// Whether `key` is live.
pub fn is_live(key: &str) -> bool {
    LIVE_KEYS.contains(&key)
}

/// The live keys that change the design (B0, P_z, b_z, the switching gain): a change of one is
/// solved again; the others change only the law's options or the PID's gains.
pub const DESIGN_KEYS: [&str; 7] = [
    "controller.q",
    "controller.r",
    "controller.g",
    "controller.mu",
    "controller.d",
    "target.a",
    "target.alpha",
];

/// Whether a change of `key` needs a new design.
pub fn is_design_key(key: &str) -> bool {
    DESIGN_KEYS.contains(&key)
}

/// The value of `key` in `scenario`, as TOML text (`[500.0, 10.0, 10.0, 10.0]`).
pub fn value_of(scenario: &Scenario, key: &str) -> Option<String> {
    let table = toml::Table::try_from(&scenario.file).ok()?;
    let mut parts = key.split('.');
    let mut node = table.get(parts.next()?)?;
    for part in parts {
        node = node.as_table()?.get(part)?;
    }
    Some(node.to_string())
}

/// Every live key and its value.
pub fn values(scenario: &Scenario) -> Vec<(&'static str, String)> {
    LIVE_KEYS
        .iter()
        .filter_map(|k| value_of(scenario, k).map(|v| (*k, v)))
        .collect()
}

/// `scenario` with `key` = `value` (TOML, as `--set` takes it), validated as the launch file is;
/// a key that is not live is refused naming the live ones.
pub fn changed(scenario: &Scenario, key: &str, value: &str) -> Result<Scenario, ConfigError> {
    if !is_live(key) {
        return Err(ConfigError::Override {
            argument: format!("{key}={value}"),
            reason: format!(
                "`{key}` is not a live parameter (it needs a restart of the rig); live parameters: {}",
                LIVE_KEYS.join(", ")
            ),
        });
    }
    if scenario.measured_delay.is_some() && is_design_key(key) {
        return Err(ConfigError::Override {
            argument: format!("{key}={value}"),
            reason: format!(
                "with controller.delay = \"measured\" the design is re-solved from the launch file's weights and \
                 target at each re-design, which would undo a live `{key}`: restart the rig with it instead"
            ),
        });
    }
    scenario.with_overrides(&[format!("{key}={value}")])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_live_key_has_a_value_and_changes_are_validated_as_the_file_is() {
        let s = Scenario::paper();
        assert_eq!(values(&s).len(), LIVE_KEYS.len());
        assert_eq!(value_of(&s, "controller.switching").as_deref(), Some("true"));
        let q = changed(&s, "controller.q", "[800, 10, 10, 10]").unwrap();
        assert_eq!(q.design.q_diag, [800.0, 10.0, 10.0, 10.0]);
        assert_eq!(
            value_of(&q, "controller.q").as_deref(),
            Some("[800.0, 10.0, 10.0, 10.0]")
        );
        let off = changed(&s, "controller.switching", "false").unwrap();
        assert!(!off.law.switching);
        let negative = changed(&s, "controller.r", "-1").unwrap_err().to_string();
        assert!(negative.contains("controller.r"), "{negative}");
        let restart = changed(&s, "plant.input_delay_s", "0.02").unwrap_err().to_string();
        assert!(
            restart.contains("not a live parameter") && restart.contains("controller.q"),
            "{restart}"
        );
        let typo = changed(&s, "controller.qq", "1").unwrap_err().to_string();
        assert!(typo.contains("not a live parameter"), "{typo}");
        let wrong_type = changed(&s, "controller.switching", "\"yes\"").unwrap_err().to_string();
        assert!(wrong_type.contains("controller.switching"), "{wrong_type}");
        // A measured delay re-solves the design from the file's weights: a live q would not last.
        let measured = s.with_overrides(&["controller.delay=measured".into()]).unwrap();
        let undone = changed(&measured, "controller.q", "[800, 10, 10, 10]")
            .unwrap_err()
            .to_string();
        assert!(undone.contains("measured") && undone.contains("restart"), "{undone}");
        assert!(changed(&measured, "controller.switching", "false").is_ok());
    }
}
