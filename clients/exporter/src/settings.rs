//! The exporter's configuration file (RON) and the instances it names. Each instance is a
//! servod configuration: the exporter reads its `cell` name and its service names from
//! there, so the labels and the services are those servod itself uses.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

/// Port of servod-exporter when none is configured.
pub const DEFAULT_PORT: u16 = 9753;

/// The file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    /// Address to serve `/metrics` on. Loopback unless the operator says otherwise.
    #[serde(default = "default_listen")]
    listen: String,
    /// A Status older than this is not fresh, ms.
    #[serde(default = "default_stale")]
    stale_after_ms: f64,
    /// The servod instances to watch.
    instances: Vec<InstanceEntry>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct InstanceEntry {
    /// That servod's configuration file.
    servod_config: PathBuf,
    /// The robot driver's health service of the same cell, if its driver publishes one.
    #[serde(default)]
    driver_health: Option<String>,
}

fn default_listen() -> String {
    format!("127.0.0.1:{DEFAULT_PORT}")
}

fn default_stale() -> f64 {
    1000.0
}

/// One watched servod, resolved from its configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Instance {
    /// `cell` of servod's configuration: the `cell` label.
    pub cell: String,
    /// servod's Status service: the `service` label of servod's metrics.
    pub status_service: String,
    /// The driver's health service: the `service` label of the driver's metrics.
    pub driver_health: Option<String>,
    /// The configuration file it came from.
    pub servod_config: PathBuf,
}

/// What the exporter runs with.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Where `/metrics` is served.
    pub listen: SocketAddr,
    /// A Status (or driver health) older than this is not fresh.
    pub stale_after: Duration,
    /// The instances, in the order of the file.
    pub instances: Vec<Instance>,
}

/// A refused exporter configuration.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    /// Unreadable file.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// RON syntax or shape, with the position.
    #[error("{path}:{line}:{col}: {message}")]
    Parse {
        /// File.
        path: String,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        col: usize,
        /// The parser's words.
        message: String,
    },
    /// A value outside its domain.
    #[error("{path}: `{key}`: {reason}")]
    Invalid {
        /// File.
        path: String,
        /// The key.
        key: String,
        /// Why.
        reason: String,
    },
    /// A servod configuration named by an instance was refused by servod's own checks.
    #[error("instance {index} (servod_config {config}): {source}")]
    Servod {
        /// 0-based index in `instances`.
        index: usize,
        /// The file.
        config: String,
        /// servod's message (with its own file:line:column).
        source: Box<servod::config::ConfigError>,
    },
}

/// Reads and checks the exporter's configuration; relative paths in it are taken from the
/// file's directory.
pub fn load(path: &Path) -> Result<Settings, SettingsError> {
    let text = std::fs::read_to_string(path).map_err(|source| SettingsError::Io {
        path: path.display().to_string(),
        source,
    })?;
    parse(&text, path)
}

/// Parses exporter configuration text; `path` names it in errors and anchors relative paths.
pub fn parse(text: &str, path: &Path) -> Result<Settings, SettingsError> {
    let shown = path.display().to_string();
    let file: File = ron::from_str(text).map_err(|e| SettingsError::Parse {
        path: shown.clone(),
        line: e.span.start.line,
        col: e.span.start.col,
        message: e.code.to_string(),
    })?;
    let invalid = |key: &str, reason: String| SettingsError::Invalid {
        path: shown.clone(),
        key: key.into(),
        reason,
    };
    let listen: SocketAddr = file
        .listen
        .parse()
        .map_err(|e| invalid("listen", format!("{:?} is not an address:port ({e})", file.listen)))?;
    if !(file.stale_after_ms >= 100.0 && file.stale_after_ms <= 60_000.0) {
        return Err(invalid(
            "stale_after_ms",
            format!("{} must be within [100, 60000] ms", file.stale_after_ms),
        ));
    }
    let base = path.parent().unwrap_or(Path::new("."));
    let entries: Vec<(PathBuf, Option<String>)> = file
        .instances
        .into_iter()
        .map(|e| (base.join(e.servod_config), e.driver_health))
        .collect();
    let instances = resolve(&entries).map_err(|e| match e {
        ResolveError::Invalid { key, reason } => invalid(&key, reason),
        ResolveError::Servod(s) => s,
    })?;
    Ok(Settings {
        listen,
        stale_after: Duration::from_secs_f64(file.stale_after_ms / 1e3),
        instances,
    })
}

/// Settings from the command line alone: `servod_configs` (each optionally with a driver
/// health service), served on `listen`.
pub fn from_arguments(
    listen: SocketAddr,
    stale_after: Duration,
    servod_configs: &[(PathBuf, Option<String>)],
) -> Result<Settings, SettingsError> {
    let instances = resolve(servod_configs).map_err(|e| match e {
        ResolveError::Invalid { key, reason } => SettingsError::Invalid {
            path: "<command line>".into(),
            key,
            reason,
        },
        ResolveError::Servod(s) => s,
    })?;
    Ok(Settings {
        listen,
        stale_after,
        instances,
    })
}

enum ResolveError {
    Invalid { key: String, reason: String },
    Servod(SettingsError),
}

/// Each servod configuration read through servod's own loader; one label set per instance.
fn resolve(entries: &[(PathBuf, Option<String>)]) -> Result<Vec<Instance>, ResolveError> {
    if entries.is_empty() {
        return Err(ResolveError::Invalid {
            key: "instances".into(),
            reason: "no servod instance to watch".into(),
        });
    }
    let mut out: Vec<Instance> = Vec::with_capacity(entries.len());
    for (index, (config, driver_health)) in entries.iter().enumerate() {
        let cfg = servod::config::load(config).map_err(|source| {
            ResolveError::Servod(SettingsError::Servod {
                index,
                config: config.display().to_string(),
                source: Box::new(source),
            })
        })?;
        if let Some(h) = driver_health {
            if h.is_empty() || h.len() > 200 {
                return Err(ResolveError::Invalid {
                    key: format!("instances[{index}].driver_health"),
                    reason: "must be a non-empty service name of at most 200 bytes".into(),
                });
            }
        }
        if let Some(other) = out
            .iter()
            .find(|o| o.cell == cfg.cell || o.status_service == cfg.services.status)
        {
            return Err(ResolveError::Invalid {
                key: format!("instances[{index}]"),
                reason: format!(
                    "{} has cell {:?} and status service {:?}, and {} already has cell {:?} / status {:?}: \
                     every instance needs its own cell name and its own services",
                    config.display(),
                    cfg.cell,
                    cfg.services.status,
                    other.servod_config.display(),
                    other.cell,
                    other.status_service
                ),
            });
        }
        out.push(Instance {
            cell: cfg.cell,
            status_service: cfg.services.status,
            driver_health: driver_health.clone(),
            servod_config: config.clone(),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn servod_config(dir: &Path, name: &str, cell: &str, prefix: &str) -> PathBuf {
        let text = servod::config::shipped::TEXT
            .replace("cell: \"servod\"", &format!("cell: {cell:?}"))
            .replace("\"servo/frames\"", &format!("\"{prefix}/frames\""))
            .replace("\"robot/command\"", &format!("\"{prefix}/command\""))
            .replace("\"servo/status\"", &format!("\"{prefix}/status\""))
            .replace("\"robot/state\"", &format!("\"{prefix}/state\""));
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn instances_take_their_labels_and_services_from_servods_configuration() {
        let dir = tempfile::tempdir().unwrap();
        servod_config(dir.path(), "a.ron", "press-1", "a");
        servod_config(dir.path(), "b.ron", "press-2", "b");
        let text =
            r#"(instances: [(servod_config: "a.ron", driver_health: Some("a/health")), (servod_config: "b.ron")])"#;
        let s = parse(text, &dir.path().join("exporter.ron")).unwrap();
        assert_eq!(s.listen, format!("127.0.0.1:{DEFAULT_PORT}").parse().unwrap());
        assert_eq!(s.stale_after, Duration::from_secs(1));
        let got: Vec<_> = s
            .instances
            .iter()
            .map(|i| (i.cell.as_str(), i.status_service.as_str(), i.driver_health.as_deref()))
            .collect();
        assert_eq!(
            got,
            [("press-1", "a/status", Some("a/health")), ("press-2", "b/status", None)]
        );
    }

    #[test]
    fn a_malformed_file_is_refused_at_its_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let text = "(\n  listen: \"127.0.0.1:9753\",\n  instancez: [],\n)";
        let e = parse(text, &dir.path().join("exporter.ron")).unwrap_err().to_string();
        assert!(e.contains("exporter.ron:3:"), "{e}");
        assert!(e.contains("instancez"), "{e}");
    }

    #[test]
    fn bad_values_are_refused_with_their_key() {
        let dir = tempfile::tempdir().unwrap();
        servod_config(dir.path(), "a.ron", "press-1", "a");
        servod_config(dir.path(), "b.ron", "press-1", "b");
        let at = dir.path().join("exporter.ron");
        let cases = [
            (
                r#"(listen: "localhost", instances: [(servod_config: "a.ron")])"#,
                "`listen`",
            ),
            (
                r#"(stale_after_ms: 0.0, instances: [(servod_config: "a.ron")])"#,
                "`stale_after_ms`",
            ),
            (r#"(instances: [])"#, "`instances`"),
            (
                r#"(instances: [(servod_config: "a.ron"), (servod_config: "b.ron")])"#,
                "own cell name",
            ),
            (r#"(instances: [(servod_config: "missing.ron")])"#, "missing.ron"),
        ];
        for (text, needle) in cases {
            let e = parse(text, &at).unwrap_err().to_string();
            assert!(e.contains(needle), "{text}: {e}");
        }
    }

    #[test]
    fn a_servod_configuration_servod_refuses_is_refused_with_servods_position() {
        let dir = tempfile::tempdir().unwrap();
        let p = servod_config(dir.path(), "a.ron", "bad name!", "a");
        let e = from_arguments("127.0.0.1:1".parse().unwrap(), Duration::from_secs(1), &[(p, None)])
            .unwrap_err()
            .to_string();
        assert!(e.contains("a.ron:4:") && e.contains("`cell`"), "{e}");
    }
}
