//! Why a configuration was refused, and where in the file.

use std::fmt;
use std::path::PathBuf;

/// A refused configuration.
#[derive(Debug)]
pub enum ConfigError {
    /// The file could not be read.
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// RON syntax or shape error.
    Parse {
        /// File.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        col: usize,
        /// What the parser said.
        message: String,
    },
    /// A value outside its domain.
    Invalid {
        /// File.
        path: PathBuf,
        /// Where the key is written, when it could be found.
        position: Option<(usize, usize)>,
        /// Dotted key (`safety.max_linear`).
        key: String,
        /// The value as read.
        value: String,
        /// Why it is refused.
        reason: String,
    },
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::Io { path, source } => write!(f, "{}: {source}", path.display()),
            ConfigError::Parse {
                path,
                line,
                col,
                message,
            } => write!(f, "{}:{line}:{col}: {message}", path.display()),
            ConfigError::Invalid {
                path,
                position,
                key,
                value,
                reason,
            } => {
                match position {
                    Some((l, c)) => write!(f, "{}:{l}:{c}: ", path.display())?,
                    None => write!(f, "{}: ", path.display())?,
                }
                write!(f, "`{key}` = {value}: {reason}")
            }
        }
    }
}

impl std::error::Error for ConfigError {}

/// Position (1-based line, column) of a dotted key in RON text, found by searching each
/// segment `name:` after the previous one. Best effort, for error messages only.
pub(super) fn locate(text: &str, key: &str) -> Option<(usize, usize)> {
    let from = locate_offset(text, key)?;
    let line = text[..from].matches('\n').count() + 1;
    let col = from - text[..from].rfind('\n').map_or(0, |i| i + 1) + 1;
    Some((line, col))
}

/// Byte offset of the last segment of a dotted key (`name` of `name:`), searched as
/// [`locate`] does.
pub(super) fn locate_offset(text: &str, key: &str) -> Option<usize> {
    let mut from = 0;
    for seg in key.split('.') {
        let seg = seg.split('[').next().unwrap_or(seg);
        let mut hit = None;
        let mut search = from;
        while let Some(i) = text[search..].find(seg) {
            let at = search + i;
            let before_ok =
                at == 0 || !text.as_bytes()[at - 1].is_ascii_alphanumeric() && text.as_bytes()[at - 1] != b'_';
            let rest = text[at + seg.len()..].trim_start();
            if before_ok && rest.starts_with(':') {
                hit = Some(at);
                break;
            }
            search = at + seg.len();
        }
        from = hit?;
    }
    Some(from)
}
