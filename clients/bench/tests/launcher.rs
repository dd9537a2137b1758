//! servo-bench as a multi-call launcher: it plays servod through `--role servod ARGS…` with
//! servod's own command line, and without a role it is servo-bench. (Being integration
//! tests, these also make `cargo test` build the binary that other tests and install.sh use.)

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use servod_testkit::text;

fn run(cmd: &mut Command) -> std::process::Output {
    servod_testkit::output_within(cmd, Duration::from_secs(60))
}

#[test]
fn the_launcher_plays_servod_with_servods_own_command_line() {
    let exe = env!("CARGO_BIN_EXE_servo-bench");
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/servod.ron");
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
fn without_a_role_the_launcher_is_servo_bench() {
    let o = run(Command::new(env!("CARGO_BIN_EXE_servo-bench")).arg("--help"));
    assert!(
        o.status.success() && text(&o).contains("latency") && text(&o).contains("soak"),
        "{}",
        text(&o)
    );
}
