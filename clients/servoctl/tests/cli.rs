//! servoctl as a user runs it.

use std::process::Command;
use std::time::Duration;

use ipc_types::FeatureFrame;
use servod_ipc::ports;
use servod_testkit::{output_within, Guard};

/// Runs a client to completion, killed (and the test failed) past a minute.
fn run(cmd: &mut Command) -> std::process::Output {
    output_within(cmd, Duration::from_secs(60))
}

#[test]
fn servoctl_says_clearly_when_no_servod_answers() {
    let svc = format!("servoctl-test/{}/status", std::process::id());
    let o = run(Command::new(env!("CARGO_BIN_EXE_servoctl")).args(["status", "--service", &svc, "--timeout-s", "0.3"]));
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("is servod"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn servoctl_teach_writes_the_current_frame_into_the_configuration() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("servod.ron");
    std::fs::write(&cfg, servod::config::shipped::TEXT).unwrap();
    let svc = format!("servoctl-test/{}/frames", std::process::id());
    let node = ports::node("teach-test").unwrap();
    let publisher =
        ports::publisher(&ports::latest_value_service::<FeatureFrame>(&node, &svc, Duration::from_secs(3)).unwrap())
            .unwrap();
    let mut f = FeatureFrame {
        seq: 9,
        point_count: 4,
        valid_mask: 0b1111,
        ..FeatureFrame::default()
    };
    let pts = [[101.5, 102.25], [300.0, 99.0], [310.0, 290.0], [95.0, 305.5]];
    f.points[..4].copy_from_slice(&pts);
    let mut child = Guard::spawn(Command::new(env!("CARGO_BIN_EXE_servoctl")).args([
        "teach",
        "--config",
        cfg.to_str().unwrap(),
        "--frames",
        &svc,
    ]));
    // Keep publishing until servoctl has its frame (30 s at most; the guard kills it otherwise).
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    let status = loop {
        publisher.send_copy(f).unwrap();
        if let Some(s) = child.child().try_wait().unwrap() {
            break s;
        }
        assert!(std::time::Instant::now() < deadline, "servoctl teach did not finish");
        std::thread::sleep(Duration::from_millis(10));
    };
    assert!(status.success());
    let text = std::fs::read_to_string(&cfg).unwrap();
    let parsed = servod::config::parse(&text, &cfg).unwrap();
    for (i, p) in pts.iter().enumerate() {
        assert_eq!(
            [
                parsed.controller.desired_px.xy[i].x,
                parsed.controller.desired_px.xy[i].y
            ],
            *p
        );
    }
    assert!(dir.path().join("servod.ron.bak").exists());
    assert!(text.contains("reference_point: 0"), "the rest of the file is kept");
    // Only the list was replaced: the shipped file's comments are all there.
    let comments = |t: &str| t.lines().filter(|l| l.contains("//")).count();
    assert_eq!(comments(&text), comments(servod::config::shipped::TEXT));
}
