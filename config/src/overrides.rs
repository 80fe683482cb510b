//! `--set dotted.key=value`: applying overrides to the parsed table, and remembering which
//! argument gave which key so that errors blame it instead of the file.

use crate::error::ConfigError;

/// A key given on the command line: the dotted key and the whole `--set` argument.
pub(crate) struct SetKey {
    key: String,
    argument: String,
}

/// The `--set` arguments that gave any of `keys` (a key inside a section or array that an
/// argument replaced counts too), as `--set a=1 --set b=2`; `None` when all came from the file.
pub(crate) fn blame(set: &[SetKey], keys: &[&str]) -> Option<String> {
    let covers = |given: &str, key: &str| {
        key == given
            || key.strip_prefix(given).is_some_and(|rest| rest.starts_with(['.', '[']))
            || given.strip_prefix(key).is_some_and(|rest| rest.starts_with('.'))
    };
    let mut arguments: Vec<String> = Vec::new();
    for key in keys {
        // The last argument for a key is the one in effect.
        if let Some(s) = set.iter().rev().find(|s| covers(&s.key, key)) {
            let argument = format!("--set {}", s.argument);
            if !arguments.contains(&argument) {
                arguments.push(argument);
            }
        }
    }
    (!arguments.is_empty()).then(|| arguments.join(" "))
}

/// Applies every `dotted.key=value` of `overrides` to `table`, in order; returns the keys they set.
pub(crate) fn apply_overrides(table: &mut toml::Table, overrides: &[String]) -> Result<Vec<SetKey>, ConfigError> {
    overrides
        .iter()
        .map(|argument| {
            Ok(SetKey {
                key: apply_override(table, argument)?,
                argument: argument.clone(),
            })
        })
        .collect()
}

/// Applies one `dotted.key=value` to `table` and returns the key. The value is read as a TOML
/// value (`0.015`, `false`, `[1, 0, 1]`, `"linear"`); a bare word is taken as a string.
fn apply_override(table: &mut toml::Table, argument: &str) -> Result<String, ConfigError> {
    let bad = |reason: &str| ConfigError::Override {
        argument: argument.to_owned(),
        reason: reason.to_owned(),
    };
    let (key, raw) = argument
        .split_once('=')
        .ok_or_else(|| bad("expected dotted.key=value, e.g. plant.input_delay_s=0.015"))?;
    let key = key.trim();
    let raw = raw.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(bad("the key is empty or has an empty part"));
    }
    let value = match format!("v = {raw}").parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").ok_or_else(|| bad("no value"))?,
        Err(_) if !raw.is_empty() => toml::Value::String(raw.to_owned()),
        Err(_) => return Err(bad("the value is empty")),
    };
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().ok_or_else(|| bad("no key"))?;
    let mut node = table;
    for (depth, part) in parts.iter().enumerate() {
        let entry = node
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = match entry {
            toml::Value::Table(t) => t,
            _ => {
                return Err(bad(&format!(
                    "`{}` is a value, not a section",
                    parts[..=depth].join(".")
                )));
            }
        };
    }
    node.insert(last.to_owned(), value);
    Ok(key.to_owned())
}

/// A TOML fragment (e.g. what `twip-rig identify --out` writes) as `--set` arguments, one per
/// value it holds (`plant.params.body_mass_kg=8.4`); arrays of tables go whole. `path` names the
/// fragment in messages.
pub fn fragment_overrides(text: &str, path: &std::path::Path) -> Result<Vec<String>, ConfigError> {
    let table: toml::Table = text.parse().map_err(|e: toml::de::Error| ConfigError::Syntax {
        path: path.to_owned(),
        message: e.to_string().trim_end().to_owned(),
    })?;
    let mut out = Vec::new();
    flatten(&table, "", &mut out);
    Ok(out)
}

fn flatten(table: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    for (key, value) in table {
        let dotted = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        match value {
            toml::Value::Table(t) => flatten(t, &dotted, out),
            v => out.push(format!("{dotted}={v}")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fragment_becomes_one_set_per_value() {
        let text = "[plant.params]\nbody_mass_kg = 8.5\n\n[plant]\ninput_delay_s = 0.012\n\n[plant.disturbance]\n\
                    torque_bias_nm = -0.25\n\n[[faults]]\nkind = \"push\"\nat_s = 1.0\n";
        let mut sets = fragment_overrides(text, std::path::Path::new("fit.toml")).unwrap();
        sets.sort();
        assert_eq!(
            sets,
            [
                "faults=[{ at_s = 1.0, kind = \"push\" }]",
                "plant.disturbance.torque_bias_nm=-0.25",
                "plant.input_delay_s=0.012",
                "plant.params.body_mass_kg=8.5",
            ]
        );
        let mut table = toml::Table::new();
        apply_overrides(&mut table, &sets).unwrap();
        assert_eq!(table["plant"]["params"]["body_mass_kg"].as_float(), Some(8.5));
        let bad = fragment_overrides("[plant\n", std::path::Path::new("fit.toml")).unwrap_err();
        assert!(bad.to_string().contains("fit.toml"), "{bad}");
    }
}
