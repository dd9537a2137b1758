//! The deployed cell is the tested cell. The files `deploy/install.sh` installs (servod.ron,
//! board.ron, franka-bridge.env, vision.env) and the units' ExecStart lines run against
//! franka-sim and servod-vision's sim camera, after the steps an operator takes on a new
//! cell (docs/calibration.md): the camera's intrinsics written into servod.ron through servod
//! (what `calibrate --config` does), the goal taught, and the hand-eye transform found by
//! `servod-vision hand-eye` through the running bridge and written into servod.ron. What is
//! substituted: the robot's address (franka-sim on 127.0.0.1); the camera source (the sim
//! source, whose world the bridge's simulator-only flags describe: where the camera truly
//! sits on the flange, and the board); the bus's names (so tests run in parallel) and the
//! paths (this build, the repository's venvs, a staged /etc/servod). The truth: the mount
//! the simulator was given, and the camera's true pose.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use ipc_types::{driver_limits, status_code};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use servod::config::ConfigFile;
use servod_cell::cell::binary;
use servod_cell::franka::{realtime_allowed, BridgeSummary, FollowerLimits, FrankaSetup, FrankaSim, HandEye};
use servod_cell::monitor::Monitor;
use servod_cell::overshoot::Overshoot;
use servod_cell::{robot_clock, vision};
use servod_testkit::output_within;
use servod_tests::installed::{env_file, exec_start, parse_unit, service_value, spawn_line, staged_etc};

/// `servod config <action> --config <config> <args…>`, which must succeed; its stdout.
fn servod_config(action: &str, config: &Path, args: &[&str]) -> String {
    let out = output_within(
        Command::new(binary("servod"))
            .args(["config", action, "--config"])
            .arg(config)
            .args(args),
        Duration::from_secs(30),
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// servod.ron's `robot.camera_in_flange`, read through servod.
fn camera_in_flange(config: &Path) -> Option<Isometry3<f64>> {
    let v: serde_json::Value =
        serde_json::from_str(&servod_config("get", config, &["robot.camera_in_flange"])).unwrap();
    if v.is_null() {
        return None;
    }
    let f = |k: &str, i: usize| v[k][i].as_f64().unwrap_or_else(|| panic!("{k}[{i}] in {v}"));
    Some(Isometry3::from_parts(
        Translation3::new(f("translation", 0), f("translation", 1), f("translation", 2)),
        UnitQuaternion::from_scaled_axis(Vector3::new(f("rotation", 0), f("rotation", 1), f("rotation", 2))),
    ))
}

/// The bridge's follower as the shipped franka-bridge.env sets it: its speed limits, the
/// bridge's defaults for the rest.
fn shipped_follower() -> FollowerLimits {
    let env = env_file(&servod_tests::installed::deploy().join("franka-bridge.env"));
    let args: Vec<&str> = env["FRANKA_BRIDGE_ARGS"].split_whitespace().collect();
    let value = |flag: &str| {
        let i = args
            .iter()
            .position(|a| *a == flag)
            .unwrap_or_else(|| panic!("{flag} in {args:?}"));
        args[i + 1].parse::<f64>().unwrap()
    };
    FollowerLimits {
        linear: value("--max-linear"),
        angular: value("--max-angular"),
        ..FollowerLimits::BRIDGE_DEFAULTS
    }
}

/// The shipped law is the one the Franka cell's tests derive for the shipped bridge and a
/// calibrated cell (braking within the follower's accelerations, its lag allowed for), and
/// the shipped limits are the bridge's: what the deployed cell runs is what they tested.
#[test]
fn the_shipped_law_and_limits_are_the_calibrated_franka_cells() {
    let path = servod_tests::installed::deploy().join("servod.ron");
    let shipped = ConfigFile::from_ron(&std::fs::read_to_string(&path).unwrap(), &path).unwrap();
    let board = vision::Board::load(&vision::shipped_board_file()).unwrap();
    let tested = FrankaSetup {
        follower: shipped_follower(),
        ..FrankaSetup::calibrated(&vision::scenario(&board))
    };
    assert_eq!(tested.hand_eye, HandEye::Calibrated);
    assert_eq!(shipped.law.gain, tested.law().gain, "the shipped law");
    let (s, f) = (&shipped.safety, &tested.follower);
    assert_eq!(
        [
            s.max_linear_norm,
            s.max_angular_norm,
            s.max_linear_accel_norm,
            s.max_angular_accel_norm
        ],
        [
            Some(f.linear),
            Some(f.angular),
            Some(f.linear_accel),
            Some(f.angular_accel)
        ],
        "servod's norms are the bridge's"
    );
}

#[test]
fn the_installed_cell_calibrated_as_the_docs_say_converges_with_no_refusal_and_no_reflex() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = format!("deployed-cell/{}", std::process::id());
    let (etc, mut services) = staged_etc(dir.path(), &prefix);
    services.camera = format!("{prefix}/simulated_camera");
    let config = etc.join("servod.ron");
    let board_file = etc.join("board.ron");
    let board = vision::Board::load(&board_file).unwrap();
    let scenario = vision::scenario(&board);
    // The simulated world: the camera's true mount, the start pose, the board.
    let world = FrankaSetup::calibrated(&scenario);
    assert_eq!(
        camera_in_flange(&config),
        None,
        "the shipped servod.ron has no hand-eye"
    );

    // The operator's steps. The intrinsics (`calibrate --config`; its accuracy is
    // test_calibrate.py's), and the goal (`teach` at the desired pose: the board's corners
    // as the camera sees them there, noise-free).
    servod_config(
        "set",
        &config,
        &["--", "camera", &serde_json::to_string(&scenario.camera).unwrap()],
    );
    let goal = scenario.desired_pixels();
    let desired: Vec<[f64; 2]> = (0..goal.len).map(|i| [goal.xy[i].x, goal.xy[i].y]).collect();
    servod_config(
        "set",
        &config,
        &["--", "target.desired", &serde_json::to_string(&desired).unwrap()],
    );
    let camera_file = dir.path().join("camera.ron");
    std::fs::write(&camera_file, vision::camera_file(&scenario)).unwrap();
    let sim_file = dir.path().join("vision-sim.json");
    std::fs::write(
        &sim_file,
        vision::sim_description(&scenario, &vision::BOARD_TO_WORLD, 0.5, 1.0),
    )
    .unwrap();

    // The bridge's unit, the robot at franka-sim's address, the world's simulator-only flags
    // added, the unit's SCHED_FIFO 80 where allowed.
    let _sim = FrankaSim::start(dir.path(), Duration::from_secs(60)).unwrap();
    let mut env = env_file(&etc.join("franka-bridge.env"));
    env.insert("FRANKA_ROBOT".into(), "127.0.0.1".into());
    let mut bridge_line = exec_start("servod-franka-bridge.service", &env, &etc);
    rename_services(&mut bridge_line, &services);
    let world_args = world.bridge_args();
    for flag in ["--simulated-camera-in-flange", "--start-q", "--anchor"] {
        let i = world_args.iter().position(|a| a == flag).unwrap();
        bridge_line.extend([flag.to_string(), world_args[i + 1].clone()]);
    }
    bridge_line.extend(["--simulated-camera-state".to_string(), services.camera.clone()]);
    bridge_line.push("--follow-wall-clock".to_string());
    if realtime_allowed() {
        bridge_line.splice(0..0, ["chrt", "-f", "80"].map(String::from));
    }
    let bridge_log = dir.path().join("bridge.log");
    let mut bridge = spawn_line(&bridge_line, "servod-franka-bridge.service", &[], &bridge_log);
    let mut monitor = Monitor::new(&services, scenario.target.len()).unwrap();
    let start = scenario.initial.pose();
    assert!(
        monitor
            .wait_until(Duration::from_secs(60), |m| m.camera_pose().is_some_and(|p| (start
                .inverse()
                * p)
                .translation
                .vector
                .norm()
                < 2e-3))
            .is_some(),
        "the bridge never reached its start pose ({bridge_line:?}):\n{}",
        std::fs::read_to_string(&bridge_log).unwrap()
    );

    // The hand-eye step, as docs/calibration.md runs it, through the running bridge.
    let out_file = dir.path().join("hand-eye.ron");
    let mut c = Command::new(vision::servod_vision());
    c.env("SERVOD_PYTHON", servod_tests::python())
        .env("SERVOD_BIN", binary("servod"))
        .args(["hand-eye", "--target"])
        .arg(&board_file)
        .arg("--camera")
        .arg(&camera_file)
        .args(["--source", "sim", "--sim"])
        .arg(&sim_file)
        .args(["--state", &services.camera, "--commands", &services.commands])
        .args(["--flange", &services.flange, "--poses", "13", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(&out_file);
    let t0 = Instant::now();
    let out = output_within(&mut c, Duration::from_secs(300));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "hand-eye failed:\n{stdout}\n{}\nbridge:\n{}",
        String::from_utf8_lossy(&out.stderr),
        std::fs::read_to_string(&bridge_log).unwrap()
    );
    let got = camera_in_flange(&config).expect("hand-eye wrote robot.camera_in_flange");
    let err = got.inverse() * world.true_hand_eye;
    let (mm, deg) = (1e3 * err.translation.vector.norm(), err.rotation.angle().to_degrees());
    eprintln!(
        "{stdout}hand-eye from 13 poses in {:.0} s: {mm:.3} mm, {deg:.4}° from the true mount",
        t0.elapsed().as_secs_f64()
    );
    assert!(mm <= 1.0 && deg <= 0.2, "{mm} mm, {deg}°");

    // The arm is back at the start pose, far from the goal.
    monitor.poll();
    let before = monitor.pixel_error(&scenario).expect("the camera's pose");
    assert!(before > 20.0, "the goal is {before} px away at the start");
    // servod's unit (its check first, as ExecStartPre), then the tracker's at the unit's
    // Nice=, with the sim camera as its source.
    let check = servod_tests::installed::command_line("servod.service", "ExecStartPre", &BTreeMap::new(), &etc);
    let checked = output_within(Command::new(&check[0]).args(&check[1..]), Duration::from_secs(30));
    assert!(checked.status.success(), "{}", String::from_utf8_lossy(&checked.stderr));
    let servod_line = exec_start("servod.service", &BTreeMap::new(), &etc);
    let _servod = spawn_line(&servod_line, "servod.service", &[], &dir.path().join("servod.log"));
    let mut env = env_file(&etc.join("vision.env"));
    env.insert("SERVOD_VISION_SOURCE".into(), "sim".into());
    let args = format!(
        "{} --sim {} --state {}",
        env["SERVOD_VISION_ARGS"],
        sim_file.display(),
        services.camera
    );
    env.insert("SERVOD_VISION_ARGS".into(), args);
    let mut vision_line = exec_start("servod-vision.service", &env, &etc);
    let nice = service_value(&parse_unit("servod-vision.service"), "Nice").expect("the unit's Nice=");
    vision_line.splice(0..0, ["nice".to_string(), "-n".to_string(), nice]);
    let _tracker = spawn_line(
        &vision_line,
        "servod-vision.service",
        &[],
        &dir.path().join("vision.log"),
    );

    let mut overshoot = Overshoot::new(scenario.target.len());
    let settled = robot_clock::settle(&mut monitor, &scenario, 0.5, 120.0, &mut overshoot);
    let status = monitor.last_status;
    bridge.signal(libc::SIGTERM);
    let _ = bridge.wait_within(Duration::from_secs(15));
    let logs = || {
        format!(
            "servod:\n{}\nvision:\n{}\nbridge:\n{}",
            std::fs::read_to_string(dir.path().join("servod.log")).unwrap_or_default(),
            std::fs::read_to_string(dir.path().join("vision.log")).unwrap_or_default(),
            std::fs::read_to_string(&bridge_log).unwrap_or_default()
        )
    };
    assert!(settled.is_some(), "no convergence in 120 robot-s:\n{}", logs());
    let summary = BridgeSummary::load(&etc.join("franka-bridge-stats.json")).unwrap();
    summary.no_reflex().unwrap();
    assert!(
        summary.refused.values().all(|&n| n == 0),
        "the bridge refused commands: {:?}",
        summary.refused
    );
    let st = status.expect("servod's Status");
    assert_eq!(st.robot_rejects, [0; 8], "servod refused robot states");
    assert!(st.robot_states_used > 0, "servod used no robot state");
    assert_eq!(
        st.driver_limits,
        driver_limits::APPLIED,
        "servod keeps to the bridge's limits"
    );
    for code in [status_code::DIVERGED, status_code::SECOND_DRIVER] {
        assert_eq!(
            st.status_counts[code as usize],
            0,
            "status {code}: counts {:?}, reasons {:?}\n{}",
            st.status_counts,
            st.reason_counts,
            logs()
        );
    }
    eprintln!(
        "the installed cell converged from {before:.0} px in {:.1} robot-s after servod started, {:.2} px past a goal at most, no refusal, no reflex",
        settled.unwrap(),
        overshoot.worst_px
    );
}

/// The unit's service names, as staged for this test.
fn rename_services(line: &mut [String], services: &servod_cell::cell::Services) {
    for (flag, name) in [
        ("--commands", &services.commands),
        ("--state", &services.state),
        ("--health", &services.health),
        ("--flange", &services.flange),
    ] {
        let i = line
            .iter()
            .position(|w| w == flag)
            .unwrap_or_else(|| panic!("{flag} in {line:?}"));
        line[i + 1] = name.clone();
    }
}
