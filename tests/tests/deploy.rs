//! The deployment files: systemd units verified by systemd-analyze, servod's exposure score,
//! the install script staged into a directory, and the shipped configuration files.

use std::path::{Path, PathBuf};
use std::process::Command;

fn deploy() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy")
}

/// A copy of a unit whose ExecStart points at the freshly built binary (verify checks that
/// the executable exists); nothing else changes.
fn staged_unit(dir: &Path, name: &str) -> PathBuf {
    let text = std::fs::read_to_string(deploy().join(name)).unwrap();
    let bin_dir = servod_cell::cell::binary("servod").parent().unwrap().to_path_buf();
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let text = text
        .replace("/usr/local/bin/", &format!("{}/", bin_dir.display()))
        .replace("/opt/servod/venv-franka/", &format!("{}/.venv-franka/", repo.display()))
        .replace("/opt/servod/venv/", &format!("{}/.venv/", repo.display()));
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn the_units_pass_systemd_analyze_verify() {
    let dir = tempfile::tempdir().unwrap();
    for unit in [
        "servod.service",
        "servod-exporter.service",
        "servod-vision.service",
        "servod-franka-bridge.service",
        "servod-cell.target",
        "mock-robot.service",
        "mock-tracker.service",
    ] {
        let p = staged_unit(dir.path(), unit);
        let o = servod_testkit::output_within(
            Command::new("systemd-analyze").arg("verify").arg(&p),
            std::time::Duration::from_secs(120),
        );
        let err = String::from_utf8_lossy(&o.stderr);
        let relevant: Vec<&str> = err.lines().filter(|l| l.contains(unit)).collect();
        assert!(o.status.success() && relevant.is_empty(), "{unit}: {err}");
    }
}

/// `systemd-analyze security`'s overall exposure of a shipped unit.
fn exposure(unit: &str) -> f64 {
    let dir = tempfile::tempdir().unwrap();
    let p = staged_unit(dir.path(), unit);
    let o = servod_testkit::output_within(
        Command::new("systemd-analyze")
            .args(["security", "--offline=yes"])
            .arg(&p),
        std::time::Duration::from_secs(120),
    );
    let text = String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
    let line = text
        .lines()
        .find(|l| l.contains("Overall exposure level"))
        .unwrap_or_else(|| panic!("{text}"));
    eprintln!("{unit}: {}", line.trim());
    line.split(':')
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

#[test]
fn every_unit_keeps_its_exposure_bound() {
    for (unit, bound) in [
        ("servod.service", 1.5),
        ("servod-exporter.service", 2.0),
        ("servod-vision.service", 3.0),
        ("servod-franka-bridge.service", 3.0),
    ] {
        let score = exposure(unit);
        assert!(score <= bound, "{unit}: exposure {score} > {bound}");
    }
}

/// install.sh staged into `root` (DESTDIR) from the binaries in `bin_dir`.
fn install_into(root: &Path, bin_dir: &Path) -> std::process::Output {
    servod_testkit::output_within(
        Command::new("bash")
            .arg(deploy().join("install.sh"))
            .env("DESTDIR", root)
            .env("BIN_DIR", bin_dir),
        // It builds the mark tracker's wheel (cargo, and pip fetching the pinned maturin).
        std::time::Duration::from_secs(300),
    )
}

#[test]
fn install_sh_stages_every_file() {
    let root = tempfile::tempdir().unwrap();
    let bin_dir = servod_cell::cell::binary("servod").parent().unwrap().to_path_buf();
    let missing: Vec<&str> = [
        "servod",
        "servoctl",
        "servod-exporter",
        "mock-robot",
        "mock-tracker",
        "servo-bench",
        "servo-demo",
    ]
    .into_iter()
    .filter(|b| !bin_dir.join(b).exists())
    .collect();
    assert!(missing.is_empty(), "binaries not built: {missing:?}");
    let o = install_into(root.path(), &bin_dir);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in [
        "usr/local/bin/servod",
        "usr/local/bin/servoctl",
        "etc/servod/servod.ron",
        "etc/servod/scenario.ron",
        "etc/iceoryx2/iceoryx2.toml",
        "etc/systemd/system/servod.service",
        "etc/systemd/system/mock-robot.service",
        "etc/systemd/system/servod-exporter.service",
        "etc/servod/exporter.ron",
        "usr/local/bin/servod-exporter",
        "usr/local/share/servod/prometheus/servod-alerts.yml",
        "usr/local/share/servod/grafana/servod-dashboard.json",
        "etc/systemd/system/servod-vision.service",
        "etc/systemd/system/servod-franka-bridge.service",
        "etc/systemd/system/servod-cell.target",
        "etc/servod/board.ron",
        "etc/servod/vision.env",
        "etc/servod/franka-bridge.env",
        "opt/servod/python/requirements.txt",
        "opt/servod/python/requirements-franka.txt",
        "opt/servod/python/pyproject.toml",
        "opt/servod/python/servod_py/vision/app.py",
        "opt/servod/python/servod_py/franka/bridge.py",
        "usr/local/sbin/servod-python-setup",
        "etc/tmpfiles.d/servod.conf",
        "etc/udev/rules.d/60-servod-cpu-dma-latency.rules",
    ] {
        assert!(root.path().join(f).exists(), "{f} not installed");
    }
    // The mark tracker's compiled part, as a wheel for servod-python-setup.
    let wheels: Vec<_> = std::fs::read_dir(root.path().join("opt/servod/python/wheels"))
        .expect("no wheels staged")
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().to_string()))
        .collect();
    assert!(
        wheels
            .iter()
            .any(|w| w.starts_with("servod_marks-") && w.ends_with(".whl")),
        "{wheels:?}"
    );
    // A second run keeps the integrator's configuration.
    std::fs::write(root.path().join("etc/servod/servod.ron"), "// mine").unwrap();
    let o = install_into(root.path(), &bin_dir);
    assert!(o.status.success());
    assert_eq!(
        std::fs::read_to_string(root.path().join("etc/servod/servod.ron")).unwrap(),
        "// mine"
    );
    assert!(root.path().join("etc/servod/servod.ron.example").exists());
}

#[test]
fn the_shipped_configurations_load() {
    let d = deploy();
    servod::config::load(&d.join("servod.ron")).unwrap();
    let s = servod_sim::scenario::Scenario::load(&d.join("scenario.ron")).unwrap();
    s.servod_config(servod::config::ServicesSection::under("a")).unwrap();
    use iceoryx2::prelude::SemanticString;
    let path = iceoryx2::prelude::FilePath::new(d.join("iceoryx2.toml").to_str().unwrap().as_bytes()).unwrap();
    iceoryx2::config::Config::from_file(&path).expect("iceoryx2 0.10 accepts deploy/iceoryx2.toml");
}

#[test]
fn the_report_interval_bound_keeps_watchdog_pings_well_inside_watchdog_sec() {
    let unit = std::fs::read_to_string(deploy().join("servod.service")).unwrap();
    let sec: f64 = unit
        .lines()
        .find_map(|l| l.strip_prefix("WatchdogSec="))
        .and_then(|v| v.trim().trim_end_matches('s').parse().ok())
        .expect("WatchdogSec=Ns in servod.service");
    // The largest report interval check-config accepts still gives four pings per WatchdogSec.
    assert!(
        servod::config::MAX_REPORT_INTERVAL_MS * 4.0 <= sec * 1000.0,
        "WatchdogSec={sec}s"
    );
}

#[test]
fn the_bus_lives_in_a_directory_only_the_cell_user_may_enter() {
    use iceoryx2::prelude::SemanticString;
    let d = deploy();
    let path = iceoryx2::prelude::FilePath::new(d.join("iceoryx2.toml").to_str().unwrap().as_bytes()).unwrap();
    let cfg = iceoryx2::config::Config::from_file(&path).unwrap();
    let root = cfg.global.root_path().to_string();
    assert!(root.starts_with("/run/servod/"), "root-path {root}");
    assert_ne!(
        cfg.global.prefix.to_string(),
        "iox2_",
        "the default prefix shares /dev/shm names with any user"
    );
    let tmpfiles = std::fs::read_to_string(d.join("servod-tmpfiles.conf")).unwrap();
    for dir in ["/run/servod ", "/run/servod/iceoryx2 "] {
        let line = tmpfiles
            .lines()
            .find(|l| l.starts_with(&format!("d {dir}")))
            .unwrap_or_else(|| panic!("no tmpfiles line for {dir}"));
        assert!(line.contains(" 0700 servod servod"), "{line}");
    }
    let unit = std::fs::read_to_string(d.join("servod.service")).unwrap();
    assert!(unit.contains("ReadWritePaths=/dev/shm /run/servod"));
}

/// servod.ron's `run.cpu_dma_latency_us` needs the device inside the unit's private /dev,
/// allowed by its device policy, and writable for the servod group (the udev rule).
#[test]
fn the_unit_and_the_udev_rule_let_servod_hold_a_cpu_idle_latency_request() {
    let unit = std::fs::read_to_string(deploy().join("servod.service")).unwrap();
    let lines: Vec<&str> = unit.lines().map(str::trim).collect();
    for want in [
        "PrivateDevices=yes",
        "BindPaths=-/dev/cpu_dma_latency",
        "DeviceAllow=/dev/cpu_dma_latency rw",
        "Group=servod",
    ] {
        assert!(lines.contains(&want), "servod.service lacks {want}");
    }
    let rule = std::fs::read_to_string(deploy().join("60-servod-cpu-dma-latency.rules")).unwrap();
    let rule: Vec<&str> = rule
        .lines()
        .filter(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty())
        .collect();
    assert_eq!(rule.len(), 1, "{rule:?}");
    let keys: Vec<&str> = rule[0].split(',').map(str::trim).collect();
    for want in [r#"KERNEL=="cpu_dma_latency""#, r#"GROUP="servod""#, r#"MODE="0660""#] {
        assert!(keys.contains(&want), "the rule lacks {want}: {}", rule[0]);
    }
}

/// promtool's verdict on `args` (it must exit 0).
fn promtool(args: &[&str]) -> String {
    let dir = deploy().join("prometheus");
    let o = servod_testkit::output_within(
        Command::new("promtool").args(args).current_dir(&dir),
        std::time::Duration::from_secs(120),
    );
    let text = String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "promtool {args:?}:\n{text}");
    text
}

#[test]
fn the_prometheus_files_pass_promtool() {
    let rules = promtool(&["check", "rules", "servod-alerts.yml"]);
    assert!(rules.contains("SUCCESS: 5 rules found"), "{rules}");
    promtool(&["check", "config", "prometheus.yml"]);
    // The alerts' own unit tests: each fires when it should and not before.
    promtool(&["test", "rules", "servod-alerts.test.yml"]);
}

#[test]
fn servod_python_setup_makes_the_trackers_venv_from_the_staged_pinned_requirements() {
    let root = tempfile::tempdir().unwrap();
    let bin_dir = servod_cell::cell::binary("servod").parent().unwrap().to_path_buf();
    let o = install_into(root.path(), &bin_dir);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The staged requirements are the repository's pinned ones, byte for byte.
    let py = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../clients/python");
    for f in ["requirements.txt", "requirements-franka.txt"] {
        assert_eq!(
            std::fs::read(root.path().join("opt/servod/python").join(f)).unwrap(),
            std::fs::read(py.join(f)).unwrap(),
            "{f}"
        );
    }
    // The venv, made where the staged tree says (as root would, at /opt/servod).
    let opt = root.path().join("opt/servod");
    let o = servod_testkit::output_within(
        Command::new(root.path().join("usr/local/sbin/servod-python-setup"))
            .env("OPT", &opt)
            .env("WHICH", "vision"),
        std::time::Duration::from_secs(900),
    );
    assert!(
        o.status.success(),
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    // The unit's program runs from it, with its pinned packages (not the repository's).
    let vision = opt.join("venv/bin/servod-vision");
    let o = servod_testkit::output_within(Command::new(&vision).arg("--help"), std::time::Duration::from_secs(60));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = servod_testkit::output_within(
        Command::new(opt.join("venv/bin/python")).args([
            "-c",
            "import servod_py, servod_marks, numpy, cv2; print(servod_py.__file__, servod_marks.__file__, numpy.__version__, cv2.__version__)",
        ]),
        std::time::Duration::from_secs(60),
    );
    let said = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        said.matches(&opt.display().to_string()).count() == 2 && said.contains("2.2.6") && said.contains("4.12.0"),
        "{said}"
    );
    // A wrong choice is refused.
    let o = servod_testkit::output_within(
        Command::new(root.path().join("usr/local/sbin/servod-python-setup"))
            .env("OPT", &opt)
            .env("WHICH", "everything"),
        std::time::Duration::from_secs(60),
    );
    assert_eq!(o.status.code(), Some(2));
}
