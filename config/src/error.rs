//! [`ConfigError`]: why a configuration could not be used, blaming the file or the `--set`
//! argument that gave the value.

use std::path::{Path, PathBuf};

/// Why a configuration could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read configuration {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML.
    #[error("{path} is not valid TOML: {message}")]
    Syntax {
        /// The file.
        path: PathBuf,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A `--set` argument is malformed.
    #[error("--set {argument}: {reason}")]
    Override {
        /// The argument as given.
        argument: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A key is unknown or has the wrong type.
    #[error("{}: key `{key}`: {message}", origin(path, set.as_deref()))]
    Key {
        /// The file.
        path: PathBuf,
        /// The `--set` argument that gave the key, if one did (it is blamed instead of the file).
        set: Option<String>,
        /// The dotted key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// A value is outside its allowed range.
    #[error("{}: key `{key}` = {value} is out of range: {allowed}", origin(path, set.as_deref()))]
    Range {
        /// The file.
        path: PathBuf,
        /// The `--set` argument that gave the value, if one did (it is blamed instead of the file).
        set: Option<String>,
        /// The dotted key.
        key: String,
        /// The value as given.
        value: String,
        /// The allowed range, and the fix.
        allowed: String,
    },
    /// Two values are each in range but cannot run together (a watchdog that would fire in normal
    /// operation, a wait longer than the period it sits in).
    #[error(
        "{}: keys `{}` = {} and `{}` = {} are inconsistent: {reason}",
        origin(path, set.as_deref()), keys[0], values[0], keys[1], values[1]
    )]
    Inconsistent {
        /// The file.
        path: PathBuf,
        /// The `--set` arguments that gave either value, if any (they are blamed instead of the file).
        set: Option<String>,
        /// The two dotted keys.
        keys: Box<[String; 2]>,
        /// Their values as given.
        values: Box<[String; 2]>,
        /// Why they do not fit, and the fix.
        reason: String,
    },
}

/// Who is blamed for a value: the `--set` argument(s) that gave it, else the file.
fn origin(path: &Path, set: Option<&str>) -> String {
    match set {
        Some(arguments) => arguments.to_owned(),
        None => path.display().to_string(),
    }
}
