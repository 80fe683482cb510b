//! What a run records about itself so that it can be read back and replayed: the effective
//! configuration (every key, after `--set`) and the build that ran it. The run folder keeps it as
//! `config.toml`, `run.mcap` as a metadata record named `twip.run`.

use crate::error::ConfigError;
use crate::scenario::Scenario;
use std::collections::BTreeMap;
use std::path::Path;

/// This build's version (the workspace's).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
/// The git commit this build came from (`unknown` outside a checkout).
pub const GIT_REVISION: &str = env!("TWIP_GIT_REVISION");
/// The run folder's copy of the effective configuration.
pub const CONFIG_FILE: &str = "config.toml";
/// The name of the MCAP metadata record with the same.
pub const METADATA_NAME: &str = "twip.run";

/// The effective configuration of a run and the build that ran it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Provenance {
    /// `twip-rig` version.
    pub version: String,
    /// Git commit of the build.
    pub git_revision: String,
    /// The launch file the configuration was read from.
    pub source: String,
    /// Every key of the configuration, overrides applied, as TOML.
    pub config_toml: String,
}

impl Provenance {
    /// The provenance of a run of `scenario` by this build.
    pub fn of(scenario: &Scenario) -> Result<Self, ConfigError> {
        let config_toml = toml::to_string(&scenario.file).map_err(|e| ConfigError::Override {
            argument: "(the effective configuration)".into(),
            reason: format!("cannot write it as TOML: {e}"),
        })?;
        Ok(Self {
            version: VERSION.into(),
            git_revision: GIT_REVISION.into(),
            source: scenario.source.display().to_string(),
            config_toml,
        })
    }

    /// Whether this build is the one that recorded it (same version and commit).
    pub fn same_build(&self) -> bool {
        self.version == VERSION && self.git_revision == GIT_REVISION && GIT_REVISION != "unknown"
    }

    /// `config.toml`: a header naming the build and the source, then the configuration.
    pub fn config_file_text(&self) -> String {
        format!(
            "# The effective configuration of this run (every key, overrides applied).\n\
             # twip-rig-version = \"{}\"\n# git-revision = \"{}\"\n# source = \"{}\"\n\n{}",
            self.version, self.git_revision, self.source, self.config_toml
        )
    }

    /// Reads `config.toml` back (the header's fields are `unknown` when missing).
    pub fn from_config_file(text: &str) -> Self {
        let header = |key: &str| {
            text.lines()
                .take_while(|l| l.starts_with('#') || l.trim().is_empty())
                .find_map(|l| l.strip_prefix(&format!("# {key} = ")))
                .map_or("unknown".to_owned(), |v| v.trim().trim_matches('"').to_owned())
        };
        Self {
            version: header("twip-rig-version"),
            git_revision: header("git-revision"),
            source: header("source"),
            config_toml: text.to_owned(),
        }
    }

    /// The MCAP metadata record's entries.
    pub fn metadata(&self) -> BTreeMap<String, String> {
        BTreeMap::from([
            ("twip_rig_version".to_owned(), self.version.clone()),
            ("git_revision".to_owned(), self.git_revision.clone()),
            ("source".to_owned(), self.source.clone()),
            ("config_toml".to_owned(), self.config_toml.clone()),
        ])
    }

    /// From the MCAP metadata record; `None` when it lacks the configuration.
    pub fn from_metadata(entries: &BTreeMap<String, String>) -> Option<Self> {
        let get = |k: &str| entries.get(k).cloned().unwrap_or_else(|| "unknown".to_owned());
        Some(Self {
            version: get("twip_rig_version"),
            git_revision: get("git_revision"),
            source: get("source"),
            config_toml: entries.get("config_toml")?.clone(),
        })
    }

    /// The scenario it describes (named `path` in messages), with `overrides` on top.
    pub fn scenario(&self, path: &Path, overrides: &[String]) -> Result<Scenario, ConfigError> {
        Scenario::from_toml(&self.config_toml, path, overrides)
    }
}
