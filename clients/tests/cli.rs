//! The client binaries as a user runs them.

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
fn mock_tracker_refuses_a_zero_frame_rate() {
    let o = run(Command::new(env!("CARGO_BIN_EXE_mock-tracker")).args(["--rate", "0", "--frames", "x/y"]));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("frame rate"));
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
    std::fs::write(&cfg, include_str!("../../deploy/servod.ron")).unwrap();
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
}

#[test]
fn servo_sim_run_writes_the_papers_plots_and_study_writes_its_table() {
    let dir = tempfile::tempdir().unwrap();
    let sim = env!("CARGO_BIN_EXE_servo-sim");
    let o = run(Command::new(sim)
        .args([
            "run",
            "--scenario",
            "section-vii",
            "--visibility",
            "--adaptive",
            "--out",
        ])
        .arg(dir.path()));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("2½D, λ adaptive, D on section-vii"), "{text}");
    for f in ["image", "e", "screw", "gains"] {
        let svg = std::fs::read_to_string(dir.path().join(format!("2.5d-adaptive-d-{f}.svg"))).unwrap();
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>\n"), "{f}");
    }
    let trace = std::fs::read_to_string(dir.path().join("2.5d-adaptive-d-trace.csv")).unwrap();
    assert!(trace.lines().count() > 10 && trace.starts_with("iteration,t,e0"));
    // Exit status: 0 when the run converged, 1 when it did not (2D with L(s*,Z*) on Table I).
    let o = run(Command::new(sim)
        .args(["run", "--law", "2d-desired", "--out"])
        .arg(dir.path()));
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stdout).contains("left the image"));

    let o = run(Command::new(sim)
        .args(["study", "--case", "table-i-coarse:coarse", "--variants", "2", "--out"])
        .arg(dir.path()));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(dir.path().join("study.md")).unwrap();
    assert_eq!(md.lines().count(), 2 + 12, "{md}");
    let csv = std::fs::read_to_string(dir.path().join("study.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 12);

    let runs = std::fs::read_to_string(dir.path().join("runs.csv")).unwrap();
    assert_eq!(runs.lines().count(), 1 + 12 * 2, "{runs}");

    let figs = dir.path().join("figures");
    let o = run(Command::new(sim).args(["figures", "--out"]).arg(&figs));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for d in [
        "fig11b-2d",
        "fig12-coarse",
        "fig13-bad",
        "fig17-section-vii-d",
        "fig17-variant-d",
    ] {
        assert!(figs.join(d).read_dir().unwrap().count() >= 4, "{d}");
    }
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("fig11b-2d") && text.contains("left the image"), "{text}");

    // Bad input: a precise error, no panic.
    let o = run(Command::new(sim).args(["study", "--case", "table-i-coarse:awful"]));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("calibration is exact, coarse, bad or section-vii"));
    let o = run(Command::new(sim).args(["run", "--scenario", "/nonexistent.ron"]));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent.ron"));
    let o = run(Command::new(sim).args(["run", "--law", "3d", "--visibility"]));
    assert!(String::from_utf8_lossy(&o.stderr).contains("2½D law only"));
}
