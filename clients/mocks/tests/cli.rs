//! The mock binaries as a user runs them.

use std::process::Command;
use std::time::Duration;

use servod_testkit::output_within;

/// Runs a client to completion, killed (and the test failed) past a minute.
fn run(cmd: &mut Command) -> std::process::Output {
    output_within(cmd, Duration::from_secs(60))
}

#[test]
fn mock_tracker_refuses_a_zero_frame_rate() {
    let o = run(Command::new(env!("CARGO_BIN_EXE_mock-tracker")).args(["--rate", "0", "--frames", "x/y"]));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("frame rate"));
}
