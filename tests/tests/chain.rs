//! The whole chain as separate processes over real shared memory: servod, mock-robot and
//! mock-tracker, watched through their services. Every wait has a deadline; the margins
//! are generous because these are 2-core VMs with a stock kernel.

use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use servod_cell::cell::{Cell, Role};
use servod_cell::monitor::Monitor;
use servod_sim::scenario::Scenario;
use servod_tests::mock_robot_refusals as refused;

static N: AtomicU32 = AtomicU32::new(0);

fn cell(dir: &std::path::Path) -> (Scenario, Cell, Monitor) {
    cell_for(dir, Scenario::default_demo())
}

fn cell_for(dir: &std::path::Path, scenario: Scenario) -> (Scenario, Cell, Monitor) {
    let prefix = format!("chain-test/{}/{}", std::process::id(), N.fetch_add(1, Ordering::SeqCst));
    let cell = Cell::new(&scenario, dir, &prefix).unwrap();
    let monitor = Monitor::new(&cell.services, scenario.target.len()).unwrap();
    (scenario, cell, monitor)
}

fn start_all(cell: &mut Cell) {
    cell.start(Role::Robot).unwrap();
    cell.start(Role::Tracker).unwrap();
    cell.start(Role::Servod).unwrap();
}

/// Waits until `pred` holds, polling the monitor; returns how long it took.
fn until(m: &mut Monitor, limit: Duration, pred: impl FnMut(&Monitor) -> bool) -> Option<Duration> {
    m.wait_until(limit, pred)
}

/// Converged: every point within `tol` px of its desired position for a full second.
fn converge(m: &mut Monitor, s: &Scenario, tol: f64, limit: Duration) -> Option<Duration> {
    let mut since: Option<Instant> = None;
    until(m, limit, |m| match m.pixel_error(s) {
        Some(e) if e < tol => since.get_or_insert_with(Instant::now).elapsed() >= Duration::from_secs(1),
        _ => {
            since = None;
            false
        }
    })
}

#[test]
fn the_chain_converges_from_the_default_scenario_to_within_half_a_pixel() {
    let dir = tempfile::tempdir().unwrap();
    let (s, mut cell, mut m) = cell(dir.path());
    start_all(&mut cell);
    let t = converge(&mut m, &s, 0.5, Duration::from_secs(90))
        .unwrap_or_else(|| panic!("no convergence; servod log:\n{}", cell.log(Role::Servod, 1)));
    eprintln!("converged to 0.5 px in {t:?}");
    let st = m.last_status.unwrap();
    assert_eq!(st.rt_heap_allocations, 0);
    // mock-robot's state brought each frame to now, and none of its states was refused.
    assert_eq!(st.compensation_source, ipc_types::compensation_source::ROBOT_STATE);
    assert!(st.robot_states_used > 1000, "{}", st.robot_states_used);
    assert_eq!(st.robot_rejects, [0; ipc_types::robot_reject::COUNT]);
    let exits = cell.stop_all();
    assert!(exits.iter().all(|e| e.is_some_and(|e| e.success())), "{exits:?}");
}

/// An arm slower than servod's own limits (0.05 m/s and 0.15 rad/s as norms against 0.25
/// and 0.8 per axis; 0.5 m/s² and 1.5 rad/s²): it publishes them, servod keeps every command
/// inside them, so not one is refused as over the limit, the arm never stops and starts, and
/// the cell converges. Without servod keeping to them every saturated command is refused.
#[test]
fn servod_keeps_within_the_limits_a_slower_arm_publishes_and_none_of_its_commands_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (s, mut cell, mut m) = cell(dir.path());
    cell.extra[Role::Robot as usize].extend(
        [
            "--max-linear",
            "0.05",
            "--max-angular",
            "0.15",
            "--max-accel-linear",
            "0.5",
            "--max-accel-angular",
            "1.5",
        ]
        .map(String::from),
    );
    start_all(&mut cell);
    converge(&mut m, &s, 0.5, Duration::from_secs(120))
        .unwrap_or_else(|| panic!("no convergence; servod log:\n{}", cell.log(Role::Servod, 1)));
    let st = m.last_status.unwrap();
    assert_eq!(st.driver_limits, ipc_types::driver_limits::APPLIED);
    assert!(st.driver_limited > 100, "{}", st.driver_limited);
    cell.stop_all();
    let log = cell.log(Role::Robot, 1);
    assert_eq!(refused(&log, "over_limit"), 0, "{log}");
    assert_eq!(refused(&log, "valid_until_too_far_ahead"), 0, "{log}");
}

/// A flange-commanded arm (mock-robot `--flange-frame`, as the Franka bridge without a
/// hand-eye of its own): servod, given the camera's true mount as its hand-eye, sends
/// flange twists and carries the arm's flange states to the camera; the simulated camera
/// renders from the camera's true state. It converges with none of servod's commands refused
/// and none of the arm's states refused, within the limits the arm publishes for its
/// flange. The same arm refuses every command of a servod without a hand-eye (camera-frame
/// screws) and never moves.
#[test]
fn a_flange_commanded_arm_is_driven_through_servods_hand_eye_and_refuses_camera_screws() {
    let dir = tempfile::tempdir().unwrap();
    let s = Scenario::default_demo();
    let prefix = format!("chain-test/{}/{}", std::process::id(), N.fetch_add(1, Ordering::SeqCst));
    let mut cell = Cell::new(&s, dir.path(), &prefix).unwrap();
    cell.services.camera = format!("{prefix}/camera");
    let mut m = Monitor::new(&cell.services, s.target.len()).unwrap();
    let x = s.hand_eye_error.isometry();
    let (r, t) = (x.rotation.scaled_axis(), x.translation.vector);
    let mut file = s
        .servod_config_file(cell.services.section(), Scenario::demo_law())
        .unwrap();
    let calibrated = servod::config::HandEyeSection {
        rotation: (r.x, r.y, r.z),
        translation: (t.x, t.y, t.z),
    };
    file.robot.camera_in_flange = Some(calibrated);
    std::fs::write(&cell.config, file.to_ron()).unwrap();
    cell.extra[Role::Robot as usize] = vec![
        "--flange-frame".into(),
        "--camera-state".into(),
        cell.services.camera.clone(),
    ];
    start_all(&mut cell);
    converge(&mut m, &s, 0.5, Duration::from_secs(90))
        .unwrap_or_else(|| panic!("no convergence; servod log:\n{}", cell.log(Role::Servod, 1)));
    let st = m.last_status.unwrap();
    assert_eq!(st.robot_rejects, [0; ipc_types::robot_reject::COUNT]);
    assert!(st.robot_states_used > 1000, "{}", st.robot_states_used);
    assert_eq!(st.driver_limits, ipc_types::driver_limits::APPLIED);
    cell.stop_all();
    let log = cell.log(Role::Robot, 1);
    assert_eq!(refused(&log, "wrong_screw_frame"), 0, "{log}");
    assert_eq!(refused(&log, "over_limit"), 0, "{log}");

    // servod without a hand-eye sends camera-frame screws: each refused, the arm still.
    file.robot.camera_in_flange = None;
    std::fs::write(&cell.config, file.to_ron()).unwrap();
    start_all(&mut cell); // the arm back at the initial pose, far from the goal
    until(&mut m, Duration::from_secs(30), |m| {
        m.last_status
            .is_some_and(|now| now.pid != st.pid && now.cycles > 2000 && now.command_subscribers == 1)
    })
    .expect("servod commands the arm");
    let still = m.last_state.expect("the arm's camera state");
    std::thread::sleep(Duration::from_millis(500));
    m.poll();
    assert_eq!(m.last_state.unwrap().position, still.position, "the arm moved");
    cell.stop_all();
    let log = cell.log(Role::Robot, 2);
    assert!(refused(&log, "wrong_screw_frame") > 100, "{log}");
}

/// The paper's non-planar target through the whole chain: twelve marks on three planes,
/// the Table I displacement, coarse calibration, 0.2 px tracker noise.
#[test]
fn the_chain_converges_on_the_twelve_mark_non_planar_target() {
    let dir = tempfile::tempdir().unwrap();
    let (s, mut cell, mut m) = cell_for(dir.path(), Scenario::twelve_marks_table_i());
    assert!(s.plane_points.is_some() && s.noise_px > 0.0);
    start_all(&mut cell);
    let t = converge(&mut m, &s, 0.5, Duration::from_secs(90))
        .unwrap_or_else(|| panic!("no convergence; servod log:\n{}", cell.log(Role::Servod, 1)));
    eprintln!("twelve marks: converged to 0.5 px in {t:?}");
    assert_eq!(m.last_status.unwrap().rt_heap_allocations, 0);
    let exits = cell.stop_all();
    assert!(exits.iter().all(|e| e.is_some_and(|e| e.success())), "{exits:?}");
}

#[test]
fn killing_the_tracker_brings_the_robot_to_rest_and_a_restart_resumes_and_converges() {
    let dir = tempfile::tempdir().unwrap();
    let (s, mut cell, mut m) = cell(dir.path());
    start_all(&mut cell);
    until(&mut m, Duration::from_secs(30), |m| {
        m.speed() > 0.01 && m.last_status.is_some()
    })
    .expect("moving");
    cell.signal(Role::Tracker, libc::SIGKILL);
    let rest = until(&mut m, Duration::from_secs(5), |m| m.speed() == 0.0).expect("the robot comes to rest");
    eprintln!("robot at rest {rest:?} after the tracker died (frame timeout 150 ms + stop time 200 ms)");
    // The claim: zero at frame timeout (150 ms) + stop time (200 ms) after the last frame,
    // which is before the kill; the servod ramp (≤ 1.25 m/s², 4 rad/s²) stays inside its
    // acceleration limits, so nothing slows it. Stated margin: 100 ms for the robot's and
    // this monitor's cycles and scheduling on a loaded 2-core VM.
    assert!(rest <= Duration::from_millis(150 + 200 + 100), "{rest:?}");
    assert_eq!(
        m.last_status.map(|s| s.last_status),
        Some(ipc_types::status_code::STALE)
    );
    cell.start(Role::Tracker).unwrap();
    converge(&mut m, &s, 0.5, Duration::from_secs(90)).expect("converges after the tracker's restart");
}

#[test]
fn killing_servod_stops_the_robot_on_its_own_and_a_restarted_servod_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let (s, mut cell, mut m) = cell(dir.path());
    start_all(&mut cell);
    until(&mut m, Duration::from_secs(30), |m| m.speed() > 0.01).expect("moving");
    cell.signal(Role::Servod, libc::SIGKILL);
    let rest = until(&mut m, Duration::from_secs(5), |m| m.speed() == 0.0).expect("the robot stops by itself");
    // The claim: the robot brakes once the last command's valid_until (50 ms) has passed,
    // from at most servod's limits (0.25 m/s, 0.8 rad/s per axis) at its own deceleration
    // (1 m/s², 3 rad/s²): max(250, 267) ms. Stated margin: 100 ms, as above.
    eprintln!("robot at rest {rest:?} after servod died");
    assert!(rest <= Duration::from_millis(50 + 267 + 100), "{rest:?}");
    cell.start(Role::Servod).unwrap();
    converge(&mut m, &s, 0.5, Duration::from_secs(90))
        .unwrap_or_else(|| panic!("no convergence after restart:\n{}", cell.log(Role::Servod, 2)));
}

#[test]
fn with_the_robot_gone_servod_keeps_running_and_reports_that_nobody_listens() {
    let dir = tempfile::tempdir().unwrap();
    let (_s, mut cell, mut m) = cell(dir.path());
    start_all(&mut cell);
    until(&mut m, Duration::from_secs(30), |m| {
        m.last_status.is_some_and(|s| s.command_subscribers >= 1)
    })
    .expect("robot connected");
    cell.signal(Role::Robot, libc::SIGTERM);
    let before = m.last_status.unwrap().cycles;
    until(&mut m, Duration::from_secs(10), |m| {
        m.last_status
            .is_some_and(|s| s.command_subscribers == 0 && s.cycles > before + 500)
    })
    .expect("servod reports zero command subscribers and keeps cycling");
    assert!(cell.is_running(Role::Servod));
}

/// A restarted servod counts its seq from 1 again; mock-robot tells it apart by its iceoryx2
/// publisher id and obeys it at once, not only once the new seq passes the old one (which,
/// after 20 s at 1 kHz, would be another 20 s of standing still and then a jump).
#[test]
fn mock_robot_obeys_a_servod_restarted_after_20_s_within_a_second_and_never_jumps() {
    use servod::config::{GainSection, LawSection};
    let dir = tempfile::tempdir().unwrap();
    let (s, mut cell, mut m) = cell(dir.path());
    // A slow gain, so that servod still moves the arm when it is killed and after its restart.
    let sv = &cell.services;
    let file = s
        .servod_config_file(sv.section(), LawSection::with_gain(GainSection::Constant(0.05)))
        .unwrap();
    std::fs::write(&cell.config, file.to_ron()).unwrap();
    let log = dir.path().join("mock-robot.csv");
    cell.extra[Role::Robot as usize] = vec!["--log".into(), log.display().to_string()];
    start_all(&mut cell);
    std::thread::sleep(Duration::from_secs(20));
    m.poll();
    let old_seq = m.last_state.expect("robot state").last_command_seq;
    assert!(old_seq > 5_000, "servod ran for 20 s but the robot obeys seq {old_seq}");
    let old_pid = m.last_status.expect("servod's status").pid;
    cell.signal(Role::Servod, libc::SIGKILL);
    until(&mut m, Duration::from_secs(5), |m| m.speed() == 0.0).expect("the robot stops by itself");
    cell.start(Role::Servod).unwrap();
    // The clock starts once the new servod runs (its first Status): what is timed is
    // mock-robot's acceptance, not the process start-up, which two loaded cores can
    // stretch past a second.
    until(&mut m, Duration::from_secs(10), |m| {
        m.last_status.is_some_and(|s| s.pid != old_pid)
    })
    .expect("the restarted servod reports");
    let obeyed = until(&mut m, Duration::from_secs(10), |m| {
        m.last_state
            .is_some_and(|st| st.last_command_seq > 0 && st.last_command_seq < old_seq && m.speed() > 0.0)
    });
    eprintln!("the restarted servod was obeyed after {obeyed:?}");
    assert!(
        obeyed.is_some_and(|t| t <= Duration::from_secs(1)),
        "the restarted servod was obeyed after {obeyed:?} (old seq {old_seq})\n{}",
        cell.log(Role::Robot, 1)
    );
    std::thread::sleep(Duration::from_secs(2));
    cell.signal(Role::Robot, libc::SIGTERM);
    // The arm's own acceleration limits (mock-robot's defaults, 4 m/s², 12 rad/s² per axis)
    // hold on every cycle of the executed twist, before and after the restart.
    let text = std::fs::read_to_string(&log).unwrap();
    let rows: Vec<Vec<f64>> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    assert!(rows.len() > 20_000, "{} cycles logged", rows.len());
    let (mut worst_linear, mut worst_angular) = (0.0f64, 0.0f64);
    for pair in rows.windows(2) {
        for i in 0..6 {
            let jump = (pair[1][16 + i] - pair[0][16 + i]).abs();
            if i < 3 {
                worst_linear = worst_linear.max(jump);
            } else {
                worst_angular = worst_angular.max(jump);
            }
        }
    }
    // Per 1 ms cycle: 4 mm/s and 12 mrad/s.
    assert!(
        worst_linear <= 4.0e-3 * (1.0 + 1e-9),
        "a jump of {worst_linear} m/s in one cycle"
    );
    assert!(
        worst_angular <= 12.0e-3 * (1.0 + 1e-9),
        "a jump of {worst_angular} rad/s in one cycle"
    );
    let obeyed_rows = rows.iter().filter(|r| r[14] == 1.0 && r[15] < old_seq as f64).count();
    assert!(obeyed_rows > 1000, "{obeyed_rows} cycles obeyed the new servod");
}
