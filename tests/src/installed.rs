//! The installed cell run as systemd runs it: deploy/'s units read as systemd reads them,
//! their environment files expanded, their command lines mapped to this build (the build's
//! binaries, the repository's venvs, a staged /etc/servod), and started with the unit's
//! environment.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use ipc_types::Status;
use servod_cell::cell::{binary, Services};
use servod_ipc::ports;
use servod_testkit::Guard;

/// The repository's deploy/ directory: the files install.sh installs, byte for byte.
pub fn deploy() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy")
}

/// The repository's root.
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A unit file as key → values, per section (repeated keys keep every value).
pub type Unit = BTreeMap<String, BTreeMap<String, Vec<String>>>;

/// deploy/`name` read as systemd reads a unit: sections, keys, every value of a repeated key.
pub fn parse_unit(name: &str) -> Unit {
    let text = std::fs::read_to_string(deploy().join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    let mut unit = Unit::new();
    let mut section = String::new();
    for line in text.lines().map(str::trim) {
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        if let Some(s) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            section = s.to_string();
            continue;
        }
        let (k, v) = line.split_once('=').unwrap_or_else(|| panic!("{name}: {line}"));
        unit.entry(section.clone())
            .or_default()
            .entry(k.to_string())
            .or_default()
            .push(v.to_string());
    }
    unit
}

/// The last value of `key` in `[Service]` (a repeated key: the last one wins).
pub fn service_value(u: &Unit, key: &str) -> Option<String> {
    u.get("Service")
        .and_then(|s| s.get(key))
        .and_then(|v| v.last().cloned())
}

/// An environment file's assignments.
pub fn env_file(path: &Path) -> BTreeMap<String, String> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .filter_map(|l| l.split_once('=').map(|(k, v)| (k.to_string(), v.to_string())))
        .collect()
}

/// The unit's ExecStart as systemd would run it: `${VAR}` one word, `$VAR` split on spaces,
/// from `env`; then each path mapped by `map` (the build's binaries, the repository's venvs,
/// the staged /etc/servod).
pub fn exec_start(unit: &str, env: &BTreeMap<String, String>, etc: &Path) -> Vec<String> {
    command_line(unit, "ExecStart", env, etc)
}

/// A path of the installed cell mapped to this build and to the staged `etc`.
pub fn map_path(word: &str, etc: &Path) -> String {
    let bin = binary("servod").parent().unwrap().display().to_string();
    word.replace("/usr/local/bin/", &format!("{bin}/"))
        .replace(
            "/opt/servod/venv-franka/",
            &format!("{}/.venv-franka/", repo().display()),
        )
        .replace("/opt/servod/venv/", &format!("{}/.venv/", repo().display()))
        .replace("/etc/servod/", &format!("{}/", etc.display()))
        .replace("/run/servod/", &format!("{}/", etc.display()))
}

/// The unit's command line under `key` (ExecStart, ExecStartPre), expanded and mapped.
pub fn command_line(unit: &str, key: &str, env: &BTreeMap<String, String>, etc: &Path) -> Vec<String> {
    let u = parse_unit(unit);
    let line = service_value(&u, key).unwrap_or_else(|| panic!("{unit} has no {key}"));
    let map = |w: &str| map_path(w, etc);
    let mut out = Vec::new();
    for word in line.split_whitespace() {
        if let Some(var) = word.strip_prefix("${").and_then(|w| w.strip_suffix('}')) {
            out.push(map(env.get(var).map_or("", String::as_str)));
        } else if let Some(var) = word.strip_prefix('$') {
            out.extend(env.get(var).map_or("", String::as_str).split_whitespace().map(map));
        } else {
            out.push(map(word));
        }
    }
    out
}

/// /etc/servod as the cell installs it, with every service under `prefix` (so tests run in
/// parallel): the shipped files, the service names rewritten.
pub fn staged_etc(dir: &Path, prefix: &str) -> (PathBuf, Services) {
    let etc = dir.join("etc");
    std::fs::create_dir_all(&etc).unwrap();
    let services = Services::under(prefix);
    for f in [
        "servod.ron",
        "exporter.ron",
        "board.ron",
        "vision.env",
        "franka-bridge.env",
    ] {
        let text = std::fs::read_to_string(deploy().join(f))
            .unwrap()
            .replace("\"servo/frames\"", &format!("{:?}", services.frames))
            .replace("\"robot/command\"", &format!("{:?}", services.commands))
            .replace("\"servo/status\"", &format!("{:?}", services.status))
            .replace("\"robot/state\"", &format!("{:?}", services.state))
            .replace("\"robot/health\"", &format!("{:?}", services.health));
        for shipped in ["\"servo/", "\"robot/"] {
            assert!(!text.contains(shipped), "{f}: a shipped service name is left: {text}");
        }
        std::fs::write(etc.join(f), text).unwrap();
    }
    (etc, services)
}

/// Runs a command line with the unit's Environment= (and `extra`), output to `log`.
pub fn spawn_line(line: &[String], unit: &str, extra: &[(&str, String)], log: &Path) -> Guard {
    let u = parse_unit(unit);
    let mut c = Command::new(&line[0]);
    c.args(&line[1..]);
    for assignment in u
        .get("Service")
        .and_then(|s| s.get("Environment"))
        .into_iter()
        .flatten()
    {
        for kv in assignment.split_whitespace() {
            if let Some((k, v)) = kv.split_once('=') {
                c.env(k, v);
            }
        }
    }
    c.env("SERVOD_BIN", binary("servod"));
    for (k, v) in extra {
        c.env(k, v);
    }
    Guard::spawn(c.stdout(Stdio::null()).stderr(std::fs::File::create(log).unwrap()))
}

/// Replaces the first `from` in the file by `to`; `from` must be there.
pub fn replace_in(path: &Path, from: &str, to: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.contains(from), "{} has no {from:?}", path.display());
    std::fs::write(path, text.replacen(from, to, 1)).unwrap();
}

/// The newest Status on `service` within `limit`.
pub fn status_within(service: &str, limit: Duration, pred: impl Fn(&Status) -> bool) -> Option<Status> {
    let node = ports::node("units-test").unwrap();
    let sub = ports::latest_subscriber(
        &ports::latest_value_service::<Status>(&node, service, Duration::from_secs(5)).unwrap(),
    )
    .unwrap();
    let t0 = Instant::now();
    let mut last = None;
    while t0.elapsed() < limit {
        while let Ok(Some(s)) = sub.receive() {
            last = Some(*s);
        }
        if last.as_ref().is_some_and(&pred) {
            return last;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}
