//! servod-exporter as a user runs it: bad input gets a clear message and exit code 2; a
//! servod that is not there yet is waited for, and said so.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use servod_testkit::Guard;

const EXE: &str = env!("CARGO_BIN_EXE_servod-exporter");

fn deploy() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../deploy")
}

fn exporter(args: &[&str]) -> Output {
    servod_testkit::output_within(Command::new(EXE).args(args), Duration::from_secs(30))
}

/// deploy/servod.ron with its services under `prefix`, written into `dir`.
fn servod_config(dir: &Path, prefix: &str) -> PathBuf {
    let text = std::fs::read_to_string(deploy().join("servod.ron"))
        .unwrap()
        .replace("\"servo/", &format!("\"{prefix}/servo/"))
        .replace("\"robot/", &format!("\"{prefix}/robot/"));
    let p = dir.join("servod.ron");
    std::fs::write(&p, text).unwrap();
    p
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn the_shipped_configuration_checks() {
    let o = exporter(&["--config", deploy().join("exporter.ron").to_str().unwrap(), "--check"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("1 instance(s), serving on 127.0.0.1:9753"));
}

#[test]
fn a_malformed_configuration_is_refused_at_its_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("exporter.ron");
    std::fs::write(
        &p,
        "(\n    listen: \"127.0.0.1:9753\",\n    instances: [(servod_config: 7)],\n)\n",
    )
    .unwrap();
    let o = exporter(&["--config", p.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("exporter.ron:3:"), "{}", stderr(&o));
}

#[test]
fn a_port_in_use_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = servod_config(dir.path(), &format!("exporter-cli/{}/port", std::process::id()));
    let taken = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let o = exporter(&["--servod-config", cfg.to_str().unwrap(), "--listen", &addr]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("the address is in use"), "{}", stderr(&o));
}

#[test]
fn a_status_service_not_there_yet_is_waited_for_and_said_so() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = servod_config(dir.path(), &format!("exporter-cli/{}/absent", std::process::id()));
    let port = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let log = dir.path().join("exporter.log");
    let mut g = Guard::spawn(
        Command::new(EXE)
            .args(["--servod-config", cfg.to_str().unwrap(), "--listen"])
            .arg(format!("127.0.0.1:{port}"))
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap()),
    );
    let t0 = Instant::now();
    let said = loop {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        if text.contains("waiting for the status service") || t0.elapsed() > Duration::from_secs(10) {
            break text;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(said.contains("it does not exist yet"), "{said}");
    // Still running, and it stops cleanly on SIGTERM.
    g.signal(libc::SIGTERM);
    let st = g.wait_within(Duration::from_secs(10));
    assert!(st.success(), "{st:?}");
}

#[test]
fn nothing_to_watch_is_refused() {
    let o = exporter(&[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("nothing to watch"), "{}", stderr(&o));
}
