//! servo-demo as a multi-call launcher: it plays the cell's roles through `--role NAME
//! ARGS…`, servod's being servod's own command line. (Being integration tests, these also
//! make `cargo test` build the binary that other tests and install.sh use; servo-bench has
//! the same in its own crate.)

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use servod_testkit::text;

fn run(cmd: &mut Command) -> std::process::Output {
    servod_testkit::output_within(cmd, Duration::from_secs(60))
}

#[test]
fn the_launcher_plays_servod_with_servods_own_command_line() {
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/servod.ron");
    let exe = env!("CARGO_BIN_EXE_servo-demo");
    let o = run(Command::new(exe)
        .args(["--role", "servod", "check-config", "--config"])
        .arg(&config));
    assert!(o.status.success(), "{}", text(&o));
    // check-config's report of the shipped file: its services and its law.
    let t = text(&o);
    assert!(t.contains("servo/frames") && t.contains("TwoAndAHalfD"), "{t}");
    // A bad file is refused by servod's own validation, with its exit code.
    let o = run(Command::new(exe).args(["--role", "servod", "check-config", "--config", "/nonexistent.ron"]));
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
}

#[test]
fn the_mock_roles_and_unknown_roles() {
    let exe = env!("CARGO_BIN_EXE_servo-demo");
    for role in ["mock-robot", "mock-tracker"] {
        let o = run(Command::new(exe).args(["--role", role, "--help"]));
        assert!(o.status.success(), "{role}: {}", text(&o));
        assert!(
            text(&o).contains("Usage: ") && text(&o).contains(role),
            "{role}: {}",
            text(&o)
        );
    }
    let o = run(Command::new(exe).args(["--role", "robot-of-doom"]));
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("unknown role"), "{}", text(&o));
    let o = run(Command::new(exe).arg("--role"));
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn without_a_role_the_launcher_is_its_own_tool() {
    let o = run(Command::new(env!("CARGO_BIN_EXE_servo-demo")).arg("--help"));
    assert!(o.status.success() && text(&o).contains("servo-demo"), "{}", text(&o));
}
