//! The live parameters as Foxglove's Parameters capability shows them, pure: each live key
//! (`controller.q`, as `twip-rig param` and launch.toml name it) with its value in force, in
//! Foxglove's JSON (spec: `parameterValues`; numbers as doubles, `type` `float64` or
//! `float64_array`, booleans as bool, names of laws as strings), and a client's new value
//! checked against the key's type and turned into the TOML text a parameter request carries.
//!
//! The ranges and cross-key rules are not checked here: the controller's worker validates a
//! change exactly as launch.toml is and answers with the refusal's text.

use serde_json::{Value as Json, json};
use twip_shared_types::operate::VALUE_BYTES;

/// The live parameters and their values in force, in `LIVE_KEYS` order.
#[derive(Debug, Clone, Default)]
pub struct ParamTable {
    entries: Vec<(String, toml::Value)>,
}

/// `text` (a TOML value: `[1.0, 2.0]`, `true`, `"sign"`) as a value; None if it is not one.
fn parse_toml(text: &str) -> Option<toml::Value> {
    let table: toml::Table = toml::from_str(&format!("v = {text}")).ok()?;
    table.get("v").cloned()
}

/// The parameter `name` of `value` in Foxglove's JSON.
fn to_json(name: &str, value: &toml::Value) -> Json {
    let number = |v: &toml::Value| match v {
        toml::Value::Float(f) => Some(*f),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    };
    match value {
        toml::Value::Boolean(b) => json!({ "name": name, "value": b }),
        toml::Value::String(s) => json!({ "name": name, "value": s }),
        toml::Value::Float(_) | toml::Value::Integer(_) => {
            json!({ "name": name, "value": number(value), "type": "float64" })
        }
        toml::Value::Array(items) if items.iter().all(|v| number(v).is_some()) => {
            let list: Vec<Option<f64>> = items.iter().map(number).collect();
            json!({ "name": name, "value": list, "type": "float64_array" })
        }
        other => json!({ "name": name, "value": other.to_string() }),
    }
}

/// A finite JSON number as TOML (a float: `800.0`, `1e-5`).
fn toml_number(v: &Json) -> Option<String> {
    v.as_f64().filter(|f| f.is_finite()).map(|f| format!("{f:?}"))
}

impl ParamTable {
    /// The table of `values` (key, TOML text); a value that is not TOML is left out.
    pub fn new(values: &[(&str, String)]) -> Self {
        Self {
            entries: values
                .iter()
                .filter_map(|(k, v)| parse_toml(v).map(|v| ((*k).to_owned(), v)))
                .collect(),
        }
    }

    fn get(&self, name: &str) -> Option<&toml::Value> {
        self.entries.iter().find(|(k, _)| k == name).map(|(_, v)| v)
    }

    /// The parameters named (all when `names` is empty) in Foxglove's JSON; names that are not
    /// live parameters of this rig are left out (spec: `getParameters`).
    pub fn values(&self, names: &[String]) -> Vec<Json> {
        self.entries
            .iter()
            .filter(|(k, _)| names.is_empty() || names.contains(k))
            .map(|(k, v)| to_json(k, v))
            .collect()
    }

    /// Whether `name` is a parameter of this table.
    pub fn has(&self, name: &str) -> bool {
        self.get(name).is_some()
    }

    /// Records that `key` is now `text` (TOML; a recorded change); true when that is a known key
    /// and a valid value.
    pub fn set(&mut self, key: &str, text: &str) -> bool {
        match (self.entries.iter_mut().find(|(k, _)| k == key), parse_toml(text)) {
            (Some((_, slot)), Some(v)) => {
                *slot = v;
                true
            }
            _ => false,
        }
    }

    /// A client's new `value` (with its `type`, if given) of `name`, as the TOML text of a
    /// parameter request; Err names the key, what was given and what it takes.
    pub fn request_text(&self, name: &str, value: &Json, kind: Option<&str>) -> Result<String, String> {
        let Some(current) = self.get(name) else {
            let names: Vec<&str> = self.entries.iter().map(|(k, _)| k.as_str()).collect();
            return Err(format!(
                "`{}` is not a live parameter of this rig; live parameters: {}",
                name.chars().take(80).collect::<String>(),
                names.join(", ")
            ));
        };
        let given = || {
            let text = value.to_string();
            match text.len() {
                0..=80 => text,
                _ => format!("{}…", text.chars().take(80).collect::<String>()),
            }
        };
        let wrong = |takes: &str| Err(format!("`{name}` = {}: {takes}; nothing changed", given()));
        let text = match (current, value) {
            (_, Json::Null) => {
                return wrong(
                    "a live parameter cannot be unset (null: no value, or a NaN or ∞ that JSON writes as null); it takes \
                     a finite value",
                );
            }
            (toml::Value::Boolean(_), Json::Bool(b)) if kind.is_none() => b.to_string(),
            (toml::Value::Boolean(_), _) => return wrong("takes a boolean (true or false)"),
            (toml::Value::String(_), Json::String(s)) if kind.is_none() => toml::Value::String(s.clone()).to_string(),
            (toml::Value::String(_), _) => return wrong("takes a string"),
            (toml::Value::Float(_) | toml::Value::Integer(_), Json::Number(_))
                if kind.is_none_or(|k| k == "float64") =>
            {
                match toml_number(value) {
                    Some(t) => t,
                    None => return wrong("takes a finite number"),
                }
            }
            (toml::Value::Float(_) | toml::Value::Integer(_), _) => return wrong("takes a number (type float64)"),
            (toml::Value::Array(_), Json::Array(items)) if kind.is_none_or(|k| k == "float64_array") => {
                let numbers: Option<Vec<String>> = items.iter().map(toml_number).collect();
                match numbers {
                    Some(n) => format!("[{}]", n.join(", ")),
                    None => return wrong("takes an array of finite numbers"),
                }
            }
            (toml::Value::Array(_), _) => return wrong("takes an array of numbers (type float64_array)"),
            _ => return wrong("cannot be changed from Foxglove (use `twip-rig param set`)"),
        };
        if text.len() > VALUE_BYTES {
            return wrong(&format!("a value of at most {VALUE_BYTES} bytes of TOML"));
        }
        Ok(text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn table() -> ParamTable {
        ParamTable::new(&[
            ("controller.q", "[10000.0, 0.0, 5.0, 0.0]".into()),
            ("controller.switching", "true".into()),
            ("controller.switching_law", "\"sign\"".into()),
            ("controller.r", "1.0".into()),
        ])
    }

    #[test]
    fn values_are_foxglove_json_of_the_toml_values() {
        let t = table();
        let all = t.values(&[]);
        assert_eq!(all.len(), 4);
        assert_eq!(
            all[0],
            json!({"name": "controller.q", "value": [10000.0, 0.0, 5.0, 0.0], "type": "float64_array"})
        );
        assert_eq!(all[1], json!({"name": "controller.switching", "value": true}));
        assert_eq!(all[2], json!({"name": "controller.switching_law", "value": "sign"}));
        assert_eq!(all[3], json!({"name": "controller.r", "value": 1.0, "type": "float64"}));
        let some = t.values(&["controller.r".into(), "nope".into()]);
        assert_eq!(some.len(), 1);
    }

    #[test]
    fn a_new_value_of_the_wrong_type_an_unknown_key_or_null_is_refused_naming_the_key() {
        let t = table();
        assert_eq!(
            t.request_text("controller.q", &json!([800, 10, 10, 10.5]), None)
                .as_deref(),
            Ok("[800.0, 10.0, 10.0, 10.5]")
        );
        assert_eq!(
            t.request_text("controller.switching", &json!(false), None).as_deref(),
            Ok("false")
        );
        let quoted = t
            .request_text("controller.switching_law", &json!("sat\"x"), None)
            .unwrap();
        assert_eq!(parse_toml(&quoted), Some(toml::Value::String("sat\"x".into())));
        assert_eq!(
            t.request_text("controller.r", &json!(2), Some("float64")).as_deref(),
            Ok("2.0")
        );
        for (name, value, kind, says) in [
            ("controller.switching", json!("yes"), None, "boolean"),
            ("controller.switching", json!(1), None, "boolean"),
            ("controller.q", json!(800), None, "array"),
            ("controller.q", json!([800, "x"]), None, "finite numbers"),
            ("controller.r", json!("1"), None, "number"),
            ("controller.r", json!(1), Some("byte_array"), "number"),
            ("controller.r", Json::Null, None, "unset"),
            ("controller.qq", json!(1), None, "not a live parameter"),
        ] {
            let e = t.request_text(name, &value, kind).unwrap_err();
            assert!(e.contains(name) && e.contains(says), "{name} {value}: {e}");
        }
        let long = json!("x".repeat(VALUE_BYTES));
        assert!(
            t.request_text("controller.switching_law", &long, None)
                .unwrap_err()
                .contains("at most")
        );
    }

    #[test]
    fn a_recorded_change_updates_the_value_in_force() {
        let mut t = table();
        assert!(t.set("controller.q", "[800.0, 10.0, 10.0, 10.0]"));
        assert_eq!(
            t.values(&["controller.q".into()])[0]["value"],
            json!([800.0, 10.0, 10.0, 10.0])
        );
        assert!(!t.set("controller.qq", "1.0"));
        assert!(!t.set("controller.r", "[not toml"));
        assert_eq!(t.values(&["controller.r".into()])[0]["value"], json!(1.0));
    }

    proptest! {
        /// Any JSON number or array of numbers a client sends becomes TOML that reads back as
        /// the same doubles, or is refused (a number serde cannot hold).
        #[test]
        fn numbers_round_trip_through_the_request_text(xs in proptest::collection::vec(any::<f64>().prop_filter("finite", |x| x.is_finite()), 1..6)) {
            let t = table();
            let text = t.request_text("controller.q", &json!(xs), None);
            prop_assert!(text.is_ok(), "{:?}", text);
            let back = parse_toml(&text.unwrap_or_default());
            let back: Vec<f64> = back.and_then(|v| v.as_array().cloned()).unwrap_or_default().iter().filter_map(toml::Value::as_float).collect();
            prop_assert_eq!(back, xs.clone());
            let one = t.request_text("controller.r", &json!(xs[0]), None).unwrap_or_default();
            prop_assert_eq!(parse_toml(&one).and_then(|v| v.as_float()), Some(xs[0]));
        }
    }
}
