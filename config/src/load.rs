//! Reading a [`Scenario`]: parse the file, apply each `--set`, deserialize (unknown keys and wrong
//! types fail naming the key), validate.

use crate::error::ConfigError;
use crate::overrides::{SetKey, apply_overrides, blame};
use crate::scenario::Scenario;
use crate::schema::LaunchFile;
use crate::validate;
use std::path::Path;

impl Scenario {
    /// Reads `path`, applies `overrides` (`dotted.key=value`) and validates.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::from_toml(&text, path, overrides)
    }

    /// Parses `text` (named `path` in messages), applies `overrides` and validates.
    pub fn from_toml(text: &str, path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| ConfigError::Syntax {
            path: path.to_owned(),
            message: e.to_string().trim_end().to_owned(),
        })?;
        let set = apply_overrides(&mut table, overrides)?;
        Self::deserialize_and_validate(table, path, &set)
    }

    /// Deserializes `table` (named `path` in messages; `set` lists the keys given by `--set`) and
    /// validates it.
    fn deserialize_and_validate(table: toml::Table, path: &Path, set: &[SetKey]) -> Result<Self, ConfigError> {
        let file: LaunchFile = serde_path_to_error::deserialize(table).map_err(|e| {
            let key = e.path().to_string();
            ConfigError::Key {
                path: path.to_owned(),
                set: blame(set, &[key.as_str()]),
                key,
                message: one_line(&e.inner().to_string()),
            }
        })?;
        validate::scenario(file, path, set)
    }

    /// The paper's scenario with every default (what the shipped `launch.toml` holds).
    pub fn paper() -> Self {
        match validate::scenario(LaunchFile::default(), Path::new("<defaults>"), &[]) {
            Ok(s) => s,
            // The defaults are the paper's values; a test checks that they validate.
            Err(e) => unreachable!("default configuration is invalid: {e}"),
        }
    }

    /// The same scenario with `overrides` applied on top (used to derive comparison runs).
    pub fn with_overrides(&self, overrides: &[String]) -> Result<Self, ConfigError> {
        let mut table = toml::Table::try_from(&self.file).map_err(|e| ConfigError::Override {
            argument: overrides.join(" "),
            reason: e.to_string(),
        })?;
        let set = apply_overrides(&mut table, overrides)?;
        Self::deserialize_and_validate(table, &self.source, &set)
    }
}

/// A deserializer message on one line (toml appends the key on a second line; ours names it).
fn one_line(message: &str) -> String {
    message.lines().next().unwrap_or_default().trim().to_owned()
}
