//! The checks every section's validation shares: a refused value becomes a
//! [`ConfigError::Invalid`] with its key, value, position in the file and reason.

use std::fmt;
use std::path::Path;

use super::error::locate;
use super::ConfigError;

/// Refusals of one file: each names the key, the value, its line and column, and why.
pub(super) struct Checker<'a> {
    path: &'a Path,
    text: &'a str,
}

impl<'a> Checker<'a> {
    pub(super) fn new(path: &'a Path, text: &'a str) -> Self {
        Self { path, text }
    }

    pub(super) fn fail(&self, key: &str, value: impl fmt::Debug, reason: &str) -> ConfigError {
        ConfigError::Invalid {
            path: self.path.to_path_buf(),
            position: locate(self.text, key),
            key: key.to_string(),
            value: format!("{value:?}"),
            reason: reason.to_string(),
        }
    }

    pub(super) fn positive(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.fail(key, v, "must be finite and > 0"))
        }
    }

    pub(super) fn finite(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.fail(key, v, "must be finite"))
        }
    }

    /// `v` in `(0, max]`; `why` says where the bound comes from.
    pub(super) fn up_to(&self, key: &str, v: f64, max: f64, unit: &str, why: &str) -> Result<f64, ConfigError> {
        if v > 0.0 && v <= max {
            Ok(v)
        } else {
            Err(self.fail(key, v, &format!("must be in (0, {max}] {unit} ({why})")))
        }
    }

    pub(super) fn interval(&self, key: &str, (a, b): (f64, f64)) -> Result<(f64, f64), ConfigError> {
        if a.is_finite() && b.is_finite() && a < b {
            Ok((a, b))
        } else {
            Err(self.fail(key, (a, b), "must be a finite interval (min, max) with min < max"))
        }
    }
}

/// Largest gain λ, 1/s: a time constant of 10 ms, shorter than any camera period.
pub(super) const MAX_GAIN: f64 = 100.0;
pub(super) const GAIN_WHY: &str = "a time constant of 10 ms at the most, shorter than any camera period";
