//! Hand-eye calibration in the Franka cell: `servod-vision hand-eye` moves the simulated FR3
//! (franka-sim) through servod's Franka bridge to poses around the board, views it at each
//! with servod-vision's sim camera (mounted on the flange where the setup says, which the
//! tool does not know), solves for ᶠT_c and writes it into servod.ron through servod. The
//! truth is the setup's mount; then the cell converges with the calibrated transform.

use std::process::Command;
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use servod_cell::cell::{binary, Cell, Role};
use servod_cell::franka::{BridgeSummary, FrankaSetup, FrankaSim, CALIBRATED_AT_GOAL};
use servod_cell::monitor::Monitor;
use servod_cell::overshoot::Overshoot;
use servod_cell::vision;
use servod_testkit::output_within;

/// servod.ron's `robot.camera_in_flange`, read through servod.
fn camera_in_flange(config: &std::path::Path) -> Isometry3<f64> {
    let out = output_within(
        Command::new(binary("servod"))
            .args(["config", "get", "--config"])
            .arg(config)
            .arg("robot.camera_in_flange"),
        Duration::from_secs(30),
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let f = |k: &str, i: usize| v[k][i].as_f64().unwrap_or_else(|| panic!("{k}[{i}] in {v}"));
    Isometry3::from_parts(
        Translation3::new(f("translation", 0), f("translation", 1), f("translation", 2)),
        UnitQuaternion::from_scaled_axis(Vector3::new(f("rotation", 0), f("rotation", 1), f("rotation", 2))),
    )
}

#[test]
fn hand_eye_in_franka_sim_recovers_the_mount_within_a_millimetre_and_the_cell_then_converges() {
    let dir = tempfile::tempdir().unwrap();
    let board = vision::Board::load(&vision::shipped_board_file()).unwrap();
    let scenario = vision::scenario(&board);
    let prefix = format!("hand-eye-test/{}", std::process::id());
    let mut cell = Cell::new(&scenario, dir.path(), &prefix).unwrap();
    cell.use_vision(&vision::shipped_board_file(), 0.5, 1.0).unwrap();
    // servod starts with the demo's coarse mount, and the follower and law of a calibrated
    // cell: the tool calibrates the mount, and servod then steers at the calibrated gain.
    let setup = FrankaSetup {
        assumed_hand_eye: FrankaSetup::for_scenario(&scenario).assumed_hand_eye,
        ..FrankaSetup::calibrated(&scenario)
    };
    cell.use_franka(&setup).unwrap();
    let truth = setup.true_hand_eye;
    let before = camera_in_flange(&cell.config);
    assert!(
        (before.translation.vector - truth.translation.vector).norm() > 5e-3,
        "servod starts with a wrong hand-eye transform (the setup's 1 cm, 3° error)"
    );
    let mut monitor = Monitor::new(&cell.services, scenario.target.len()).unwrap();
    let _sim = FrankaSim::start(dir.path(), Duration::from_secs(60)).unwrap();
    cell.start(Role::Robot).unwrap();
    let want = scenario.initial.pose();
    assert!(
        monitor
            .wait_until(Duration::from_secs(60), |m| m.camera_pose().is_some_and(|p| (want
                .inverse()
                * p)
                .translation
                .vector
                .norm()
                < 2e-3))
            .is_some(),
        "the bridge never reached its start pose:\n{}",
        cell.log(Role::Robot, 1)
    );

    // The camera file of the sim camera (as after calibrate); the tool drives the bridge.
    let camera = dir.path().join("camera.ron");
    std::fs::write(&camera, vision::camera_file(&scenario)).unwrap();
    let out_file = dir.path().join("hand-eye.ron");
    let record = dir.path().join("hand-eye-views");
    let s = &cell.services;
    let mut c = Command::new(vision::servod_vision());
    c.env("SERVOD_PYTHON", servod_tests::python())
        .env("SERVOD_BIN", binary("servod"))
        .args(["hand-eye", "--target"])
        .arg(vision::shipped_board_file())
        .arg("--camera")
        .arg(&camera)
        .args(["--source", "sim", "--sim"])
        .arg(dir.path().join("vision-sim.json"))
        .args([
            // The sim source renders the true camera, which the bridge publishes on its own.
            "--state",
            &s.camera,
            "--commands",
            &s.commands,
            "--flange",
            &s.flange,
            "--poses",
            "13",
        ])
        .arg("--config")
        .arg(&cell.config)
        .arg("--out")
        .arg(&out_file)
        .arg("--record")
        .arg(&record);
    let t0 = Instant::now();
    let out = output_within(&mut c, Duration::from_secs(300));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "hand-eye failed:\n{stdout}\n{}\nbridge:\n{}",
        String::from_utf8_lossy(&out.stderr),
        cell.log(Role::Robot, 1)
    );
    let got = camera_in_flange(&cell.config);
    let err = got.inverse() * truth;
    let (mm, deg) = (1e3 * err.translation.vector.norm(), err.rotation.angle().to_degrees());
    eprintln!(
        "{stdout}hand-eye from 13 poses in {:.0} s: {mm:.3} mm, {deg:.4}° from the true mount",
        t0.elapsed().as_secs_f64()
    );
    assert!(mm <= 1.0 && deg <= 0.2, "{mm} mm, {deg}°");
    assert!(std::fs::read_to_string(&out_file).unwrap().contains("method:"));
    assert!(record.join("views.json").exists());

    // The cell with the calibrated transform: converges, and the robot reports no error. How
    // far a point went past its goal is reported (the demo's measure).
    cell.start(Role::Tracker).unwrap();
    cell.start(Role::Servod).unwrap();
    let mut overshoot = Overshoot::new(scenario.target.len());
    let settled = monitor.settle_watching(&scenario, 0.5, Duration::from_secs(60), &mut overshoot);
    cell.signal(Role::Robot, libc::SIGTERM);
    let summary = BridgeSummary::load(&cell.bridge_stats(1)).unwrap();
    assert!(
        settled.is_some(),
        "no convergence with the calibrated hand-eye:\n{}",
        cell.log(Role::Servod, 1)
    );
    summary.no_reflex().unwrap();
    eprintln!(
        "then converged in {:.1} s after servod started (λ_goal {CALIBRATED_AT_GOAL}), {:.2} px past a goal at most, no reflex",
        settled.unwrap(),
        overshoot.worst_px
    );
}
