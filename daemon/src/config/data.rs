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

/// What [`set`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Written {
    /// The validated configuration's summary.
    pub summary: String,
    /// Only the key's value was replaced: the rest of the file, comments included, is as
    /// it was. `false` when the key was not written in the file (a default): the file was
    /// then written in full, as servod writes it, without comments.
    pub in_place: bool,
}

/// Where the value of `key` is written in RON `text`: from after `key:` (and its spaces) to
/// the end of the value (before the `,` or the closing bracket that ends it). Strings and
/// comments are skipped over, brackets matched.
fn value_span(text: &str, key: &str) -> Option<(usize, usize)> {
    let at = super::error::locate_offset(text, key)?;
    let last = key.rsplit('.').next()?;
    let colon = at + last.len() + text[at + last.len()..].find(':')?;
    let b = text.as_bytes();
    let mut i = colon + 1;
    while i < b.len() && b[i].is_ascii_whitespace() {
        i += 1;
    }
    let start = i;
    let (mut depth, mut end) = (0i32, None);
    while i < b.len() {
        match b[i] {
            b'"' => {
                i += 1;
                while i < b.len() && b[i] != b'"' {
                    i += if b[i] == b'\\' { 2 } else { 1 };
                }
            }
            b'/' if b.get(i + 1) == Some(&b'/') => {
                if depth == 0 {
                    end = Some(i);
                    break;
                }
                i += text[i..].find('\n').unwrap_or(text.len() - i);
                continue;
            }
            b'/' if b.get(i + 1) == Some(&b'*') => {
                i += 2 + text[i + 2..].find("*/")? + 1;
            }
            b'(' | b'[' | b'{' => depth += 1,
            b')' | b']' | b'}' if depth == 0 => {
                end = Some(i);
                break;
            }
            b')' | b']' | b'}' => depth -= 1,
            b',' if depth == 0 => {
                end = Some(i);
                break;
            }
            _ => {}
        }
        i += 1;
    }
    let end = end?;
    // The value without the spaces before a comment or the next line.
    let value_end = start + text[start..end].trim_end().len();
    (value_end > start).then_some((start, value_end))
}

/// `old` with the value of `key` replaced by the one `new` (servod's rendering of the whole
/// new file) writes: comments and layout elsewhere kept. `None` if either has no such key.
fn splice(old: &str, new: &str, key: &str) -> Option<String> {
    let (a, b) = value_span(old, key)?;
    let (c, d) = value_span(new, key)?;
    // servod's rendering is indented for its own place: the value goes in on one line (a
    // string that these replacements would change fails the read-back in `set`).
    let value = new[c..d]
        .lines()
        .map(str::trim)
        .collect::<Vec<_>>()
        .join(" ")
        .replace("( ", "(")
        .replace("[ ", "[")
        .replace(", )", ")")
        .replace(", ]", "]");
    Some(format!("{}{}{}", &old[..a], value, &old[b..]))
}

/// Sets `key` to the JSON `value` and writes the file back when the result validates; the
/// previous file is kept as `<file>.bak`. Where the file writes the key, only its value is
/// replaced and everything else, comments included, stays as it was; a key the file leaves
/// to its default is written by rewriting the file in full (see [`Written::in_place`]).
pub fn set(path: &Path, key: &str, value: &str) -> Result<Written, DataError> {
    let (_, mut data) = read(path)?;
    let original = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.to_path_buf(),
        source,
    })?;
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
    let full = file.to_ron();
    // The splice is kept only if it reads back as exactly the file asked for.
    let spliced = splice(&original, &full, key).filter(|t| ConfigFile::from_ron(t, path).is_ok_and(|f| f == file));
    let in_place = spliced.is_some();
    let text = spliced.unwrap_or(full);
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
    Ok(Written {
        summary: cfg.to_string(),
        in_place,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example(dir: &Path) -> PathBuf {
        let p = dir.join("servod.ron");
        std::fs::write(&p, crate::config::shipped::TEXT).unwrap();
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
    fn set_writes_the_very_double_it_is_given() {
        // A calibrated cy as Python's repr writes it: serde_json's default float parser
        // reads it one ulp off (236.2004646376681), its correctly rounded one exactly.
        let dir = tempfile::tempdir().unwrap();
        let p = example(dir.path());
        set(&p, "camera.cy", "236.20046463766806").unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        let file = ConfigFile::from_ron(&text, &p).unwrap();
        assert_eq!(file.camera.cy.to_bits(), 236.200_464_637_668_06_f64.to_bits());
        assert_eq!(get(&p, Some("camera.cy")).unwrap(), 236.200_464_637_668_06);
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

    /// `v` with every number as an f64 (the file's 251.0 and the caller's 251 are one value).
    fn as_floats(v: Value) -> Value {
        match v {
            Value::Number(n) => serde_json::json!(n.as_f64().unwrap()),
            Value::Array(a) => Value::Array(a.into_iter().map(as_floats).collect()),
            Value::Object(o) => Value::Object(o.into_iter().map(|(k, v)| (k, as_floats(v))).collect()),
            other => other,
        }
    }

    #[test]
    fn set_replaces_only_the_value_and_keeps_every_comment() {
        let dir = tempfile::tempdir().unwrap();
        let p = example(dir.path());
        let before = std::fs::read_to_string(&p).unwrap();
        let comments = |t: &str| -> Vec<String> {
            t.lines()
                .filter_map(|l| l.find("//").map(|i| l[i..].to_string()))
                .collect()
        };
        for (key, value) in [
            ("camera.fx", "812.5"),
            ("target.desired", "[[251, 170], [390, 171], [389, 310], [250, 309.5]]"),
            ("target.normal_star", "[0.0, 0.0, 1.0]"),
            (
                "law.gain",
                r#"{"Braking": {"at_goal": 3.0, "decel_linear": 1.5, "decel_angular": 5.0, "lag_s": 0.1}}"#,
            ),
            ("services.status", r#""cell-a/status""#),
            (
                "robot.camera_in_flange",
                r#"{"rotation": [0.0, 0.0, 0.1], "translation": [0.05, 0.0, 0.04]}"#,
            ),
        ] {
            let w = set(&p, key, value).unwrap();
            assert!(w.in_place, "{key} rewrote the whole file");
            let want: Value = serde_json::from_str(value).unwrap();
            assert_eq!(as_floats(get(&p, Some(key)).unwrap()), as_floats(want), "{key}");
        }
        let after = std::fs::read_to_string(&p).unwrap();
        assert_eq!(comments(&after), comments(&before), "every comment kept, in order");
        assert_eq!(after.lines().count(), before.lines().count(), "the layout kept");
        // Everything not set is as it was.
        assert_eq!(get(&p, Some("safety.max_linear")).unwrap(), 0.25);
        assert_eq!(get(&p, Some("run.rate_hz")).unwrap(), 1000.0);
    }

    #[test]
    fn a_key_the_file_leaves_to_its_default_is_written_in_full_and_says_so() {
        let dir = tempfile::tempdir().unwrap();
        let p = example(dir.path());
        // The shipped file does not write safety.stall_time_ms.
        assert!(!std::fs::read_to_string(&p).unwrap().contains("stall_time_ms"));
        let w = set(&p, "safety.stall_time_ms", "3000.0").unwrap();
        assert!(!w.in_place);
        assert_eq!(get(&p, Some("safety.stall_time_ms")).unwrap(), 3000.0);
    }
}
