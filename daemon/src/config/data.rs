//! The configuration as data for other programs (`servod config get|set`): a tracker that
//! needs the target's point count and the frames service, or a calibration tool that
//! writes the camera, reads and writes servod.ron through servod's own types, never as
//! text. Values are JSON (the file's serde shape: sections as objects, tuples as arrays,
//! enums as `{"Variant": …}`), keys dotted paths of the file's fields.

use std::path::{Path, PathBuf};

use serde_json::Value;

use super::{ConfigError, ConfigFile};

/// Why a get or set failed.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The file cannot be read, does not parse, or does not validate.
    #[error("{0}")]
    Config(#[from] ConfigError),
    /// No such key.
    #[error("{path}: no key `{key}` (keys are dotted field names, e.g. target.desired)")]
    NoKey {
        /// File.
        path: PathBuf,
        /// Key.
        key: String,
    },
    /// The value is not JSON, or not of the key's type.
    #[error("{path}: `{key}` = {value}: {reason}")]
    BadValue {
        /// File.
        path: PathBuf,
        /// Key.
        key: String,
        /// The value given.
        value: String,
        /// Why.
        reason: String,
    },
    /// The file could not be written.
    #[error("{path}: {source}")]
    Write {
        /// File.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Reads and validates `path`: the file as data (the file's own values, every key written
/// out with its default where the file leaves it out).
fn read(path: &Path) -> Result<(ConfigFile, Value), DataError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let file = ConfigFile::from_ron(&text, path)?;
    super::parse(&text, path)?;
    let value = serde_json::to_value(&file).expect("a ConfigFile always serialises");
    Ok((file, value))
}

fn walk<'a>(v: &'a mut Value, key: &str) -> Option<&'a mut Value> {
    key.split('.').try_fold(v, |v, k| v.as_object_mut()?.get_mut(k))
}

/// The value at `key` (the whole file when `None`), as JSON.
pub fn get(path: &Path, key: Option<&str>) -> Result<Value, DataError> {
    let (_, mut value) = read(path)?;
    match key {
        None => Ok(value),
        Some(k) => walk(&mut value, k).map(|v| v.take()).ok_or_else(|| DataError::NoKey {
            path: path.to_path_buf(),
            key: k.to_string(),
        }),
    }
}

/// Sets `key` to the JSON `value` and writes the file back when the result validates; the
/// previous file is kept as `<file>.bak`. The file is written as servod writes it (every
/// key, no comments). Returns the validated configuration's summary.
pub fn set(path: &Path, key: &str, value: &str) -> Result<String, DataError> {
    let (_, mut data) = read(path)?;
    let bad = |reason: String| DataError::BadValue {
        path: path.to_path_buf(),
        key: key.to_string(),
        value: value.to_string(),
        reason,
    };
    let new: Value = serde_json::from_str(value).map_err(|e| bad(format!("not JSON ({e})")))?;
    let slot = walk(&mut data, key).ok_or_else(|| DataError::NoKey {
        path: path.to_path_buf(),
        key: key.to_string(),
    })?;
    *slot = new;
    let file: ConfigFile = serde_json::from_value(data).map_err(|e| bad(format!("not of the key's type ({e})")))?;
    let text = file.to_ron();
    let cfg = super::parse(&text, path).map_err(|e| bad(e.to_string()))?;
    let write = |p: &Path, t: &str| {
        std::fs::write(p, t).map_err(|source| DataError::Write {
            path: p.to_path_buf(),
            source,
        })
    };
    let backup = PathBuf::from(format!("{}.bak", path.display()));
    std::fs::copy(path, &backup).map_err(|source| DataError::Write {
        path: backup.clone(),
        source,
    })?;
    // Written next to the file, then renamed over it: a reader never sees half a file.
    let staged = PathBuf::from(format!("{}.new", path.display()));
    write(&staged, &text)?;
    std::fs::rename(&staged, path).map_err(|source| DataError::Write {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(cfg.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example(dir: &Path) -> PathBuf {
        let p = dir.join("servod.ron");
        let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/servod.ron");
        std::fs::copy(shipped, &p).unwrap();
        p
    }

    #[test]
    fn get_reads_keys_and_sections_as_json() {
        let dir = tempfile::tempdir().unwrap();
        let p = example(dir.path());
        let desired = get(&p, Some("target.desired")).unwrap();
        assert_eq!(desired.as_array().unwrap().len(), 4);
        assert_eq!(desired[1], serde_json::json!([390.0, 170.0]));
        assert_eq!(get(&p, Some("services.frames")).unwrap(), "servo/frames");
        assert_eq!(get(&p, Some("camera")).unwrap()["fx"], 800.0);
        assert!(matches!(get(&p, Some("camera.focal")), Err(DataError::NoKey { .. })));
    }

    #[test]
    fn set_writes_a_valid_value_keeps_a_backup_and_refuses_a_bad_one_leaving_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = example(dir.path());
        let before = std::fs::read_to_string(&p).unwrap();
        set(&p, "camera.fx", "812.5").unwrap();
        assert_eq!(get(&p, Some("camera.fx")).unwrap(), 812.5);
        assert_eq!(
            std::fs::read_to_string(dir.path().join("servod.ron.bak")).unwrap(),
            before
        );
        // The rest is as it was.
        assert_eq!(
            get(&p, Some("target.desired")).unwrap()[1],
            serde_json::json!([390.0, 170.0])
        );
        let now = std::fs::read_to_string(&p).unwrap();
        for (key, value) in [
            ("camera.fx", "-1"),                         // fails validation
            ("camera.fx", "\"wide\""),                   // wrong type
            ("camera.fx", "8 12"),                       // not JSON
            ("target.desired", "[[1, 2], [3, 4], [5]]"), // a point of one number
        ] {
            assert!(
                matches!(set(&p, key, value), Err(DataError::BadValue { .. })),
                "{key} = {value}"
            );
            assert_eq!(
                std::fs::read_to_string(&p).unwrap(),
                now,
                "{key} = {value} changed the file"
            );
        }
        assert!(matches!(set(&p, "camera.focal", "1"), Err(DataError::NoKey { .. })));
    }
}
