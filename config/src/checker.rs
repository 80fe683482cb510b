//! [`Checker`]: the range and consistency checks every validator uses; each error names the key,
//! the value, the allowed range and whoever gave the value (the file or a `--set`).

use crate::error::ConfigError;
use crate::overrides::{SetKey, blame};
use std::path::Path;

/// Range checks that name the key and whoever gave the value (the file or a `--set`).
pub(crate) struct Checker<'a> {
    path: &'a Path,
    set: &'a [SetKey],
}

impl<'a> Checker<'a> {
    /// Checks of values read from `path`, `set` the keys given by `--set`.
    pub(crate) fn new(path: &'a Path, set: &'a [SetKey]) -> Self {
        Self { path, set }
    }

    /// `key` = `value` is not allowed: `allowed` says what is.
    pub(crate) fn error(&self, key: &str, value: &str, allowed: &str) -> ConfigError {
        self.error_with(key, &[], value, allowed)
    }

    /// [`Self::error`] for a bound that comes from the keys `also` (blamed too when given by
    /// `--set`).
    pub(crate) fn error_with(&self, key: &str, also: &[&str], value: &str, allowed: &str) -> ConfigError {
        let mut keys = vec![key];
        keys.extend_from_slice(also);
        ConfigError::Range {
            path: self.path.to_owned(),
            set: blame(self.set, &keys),
            key: key.to_owned(),
            value: value.to_owned(),
            allowed: allowed.to_owned(),
        }
    }

    /// `a` and `b` cannot run together, because `reason`.
    pub(crate) fn inconsistent(&self, a: (&str, f64), b: (&str, f64), reason: &str) -> ConfigError {
        self.inconsistent_with(a, b, &[], reason)
    }

    /// `a` and `b` (and, less, the keys `also`, blamed too when given by `--set`) cannot run
    /// together, because `reason`.
    pub(crate) fn inconsistent_with(&self, a: (&str, f64), b: (&str, f64), also: &[&str], reason: &str) -> ConfigError {
        let mut keys = vec![a.0, b.0];
        keys.extend_from_slice(also);
        ConfigError::Inconsistent {
            path: self.path.to_owned(),
            set: blame(self.set, &keys),
            keys: Box::new([a.0.to_owned(), b.0.to_owned()]),
            values: Box::new([a.1.to_string(), b.1.to_string()]),
            reason: reason.to_owned(),
        }
    }

    /// `value` within `allowed` (a whole-number key: the message is `allowed` as is).
    pub(crate) fn within<T>(
        &self,
        key: &str,
        value: T,
        allowed: std::ops::RangeInclusive<T>,
        says: &str,
    ) -> Result<(), ConfigError>
    where
        T: PartialOrd + std::fmt::Display,
    {
        if allowed.contains(&value) {
            Ok(())
        } else {
            Err(self.error(key, &value.to_string(), says))
        }
    }

    /// `value` is +1 or −1 (a direction).
    pub(crate) fn sign(&self, key: &str, value: f64) -> Result<(), ConfigError> {
        if value == 1.0 || value == -1.0 {
            Ok(())
        } else {
            Err(self.error(key, &value.to_string(), "+1 or -1"))
        }
    }

    /// A driver's own validation message (`"node_ids[1] = 64: allowed 0..=63"`) as an error on
    /// the key under `section` it names.
    pub(crate) fn driver_error(&self, section: &str, why: &str) -> ConfigError {
        let (field, rest) = why.split_once(" = ").unwrap_or(("", why));
        let field = field.split('[').next().unwrap_or(field);
        let key = match field {
            "node_ids" | "motor_ids" | "ids" => format!("{section}.node_ids"),
            "" => section.to_owned(),
            f => format!("{section}.{f}"),
        };
        let (value, allowed) = rest.split_once(": ").unwrap_or((rest, ""));
        self.error(&key, value, allowed)
    }

    /// `value` is a finite number.
    pub(crate) fn finite(&self, key: &str, value: f64) -> Result<(), ConfigError> {
        if value.is_finite() {
            Ok(())
        } else {
            Err(self.error(key, &value.to_string(), "must be a finite number"))
        }
    }

    /// `value` is a finite number > 0.
    pub(crate) fn positive(&self, key: &str, value: f64) -> Result<(), ConfigError> {
        if value.is_finite() && value > 0.0 {
            Ok(())
        } else {
            Err(self.error(key, &value.to_string(), "must be a finite number > 0"))
        }
    }

    /// `value` in `span`; `allowed` says so.
    pub(crate) fn range(&self, key: &str, value: f64, span: Span, allowed: &str) -> Result<(), ConfigError> {
        let above = if span.open_low {
            value > span.low
        } else {
            value >= span.low
        };
        if value.is_finite() && above && value <= span.high {
            Ok(())
        } else {
            Err(self.error(key, &value.to_string(), &format!("allowed {allowed}")))
        }
    }

    /// [`Self::range`] for each row `(key, value, span, allowed)`, in order.
    pub(crate) fn ranges(&self, rows: &[(&str, f64, Span, &str)]) -> Result<(), ConfigError> {
        rows.iter()
            .try_for_each(|&(key, value, span, allowed)| self.range(key, value, span, allowed))
    }
}

/// The numbers a key allows: `[low, high]`, or `(low, high]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Span {
    low: f64,
    open_low: bool,
    high: f64,
}

/// `[low, high]`.
pub(crate) const fn closed(low: f64, high: f64) -> Span {
    Span {
        low,
        open_low: false,
        high,
    }
}

/// `(low, high]`.
pub(crate) const fn left_open(low: f64, high: f64) -> Span {
    Span {
        low,
        open_low: true,
        high,
    }
}
