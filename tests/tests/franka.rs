//! The Franka cell, for real: franka-sim (libfranka's network protocol, MuJoCo physics) on
//! 127.0.0.1, servod's Franka bridge through pylibfranka, servod, and servod-vision rendering
//! the board from the simulated FR3's flange camera — separate processes over iceoryx2 and
//! TCP/UDP. The arm's motion is judged on the poses the robot measures (O_T_EE through the
//! bridge's RobotState), its errors on what the robot itself reported to the bridge.
//!
//! libfranka always connects to port 1337, so these tests take turns.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use ipc_types::{screw_frame, VelocityCommand};
use nalgebra::Vector3;
use servod_clients::cell::{Cell, Monitor, Role};
use servod_clients::franka::{BridgeSummary, FrankaSetup, FrankaSim};
use servod_clients::vision;
use servod_ipc::ports;
use servod_sim::scenario::Scenario;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// Every point within this of its desired position for a second (as for the other cells).
const TOLERANCE_PX: f64 = 0.5;

struct Run {
    cell: Cell,
    monitor: Monitor,
    scenario: Scenario,
    _sim: FrankaSim,
}

/// The demo's cell (the demo's displacement, coarse calibration) with the bridge at its start
/// pose; servod and the tracker are started by the caller when `servo` is false.
fn franka_cell(dir: &std::path::Path, name: &str, servo: bool) -> Run {
    let board = vision::Board::load(&vision::shipped_board_file()).unwrap();
    let scenario = vision::scenario(&board);
    let prefix = format!("franka-test/{}/{name}", std::process::id());
    let mut cell = Cell::new(&scenario, dir, &prefix).unwrap();
    cell.use_vision(&vision::shipped_board_file(), 0.5, 1.0).unwrap();
    cell.use_franka(&FrankaSetup::for_scenario(&scenario)).unwrap();
    let mut monitor = Monitor::new(&cell.services, scenario.target.len()).unwrap();
    let sim = FrankaSim::start(dir, Duration::from_secs(60)).unwrap();
    cell.start(Role::Robot).unwrap();
    let want = scenario.initial.pose();
    let at_start = until(&mut monitor, Duration::from_secs(60), |m| {
        m.camera_pose()
            .is_some_and(|p| (want.inverse() * p).translation.vector.norm() < 2e-3)
    });
    assert!(
        at_start,
        "the bridge never reached its start pose:\n{}",
        cell.log(Role::Robot, 1)
    );
    if servo {
        cell.start(Role::Tracker).unwrap();
        cell.start(Role::Servod).unwrap();
    }
    Run {
        cell,
        monitor,
        scenario,
        _sim: sim,
    }
}

fn until(m: &mut Monitor, limit: Duration, pred: impl FnMut(&Monitor) -> bool) -> bool {
    m.wait_until(limit, pred).is_some()
}

/// Seconds until every point stayed within the tolerance for 1 s, or None.
fn converge(run: &mut Run, limit: Duration) -> Option<f64> {
    let t0 = Instant::now();
    let mut since = None;
    while t0.elapsed() < limit {
        run.monitor.poll();
        match run.monitor.pixel_error(&run.scenario) {
            Some(e) if e < TOLERANCE_PX => {
                let s = *since.get_or_insert(Instant::now());
                if s.elapsed() >= Duration::from_secs(1) {
                    return Some(s.duration_since(t0).as_secs_f64());
                }
            }
            _ => since = None,
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    None
}

/// The camera's measured position now, in the scenario's world.
fn position(m: &mut Monitor) -> Vector3<f64> {
    m.poll();
    m.camera_pose().expect("robot state").translation.vector
}

/// Seconds from now until the measured camera came to rest: the start of the first 100 ms
/// over which it moved less than 0.1 mm (1 mm/s), sampled every 10 ms.
fn time_to_rest(m: &mut Monitor, limit: Duration) -> Option<f64> {
    let t0 = Instant::now();
    let mut track: Vec<(f64, Vector3<f64>)> = Vec::new();
    while t0.elapsed() < limit {
        track.push((t0.elapsed().as_secs_f64(), position(m)));
        let now = track.last().unwrap().0;
        // The window: from the last sample at least 100 ms old to now.
        if let Some(i) = track.iter().rposition(|(t, _)| *t <= now - 0.1) {
            let (ts, ps) = track[i];
            if track[i..].iter().all(|(_, p)| (p - ps).norm() < 1e-4) {
                return Some(ts);
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    None
}

fn bridge_summary(run: &mut Run) -> BridgeSummary {
    run.cell.signal(Role::Robot, libc::SIGTERM);
    BridgeSummary::load(&run.cell.bridge_stats(1)).unwrap_or_else(|e| panic!("{e}\n{}", run.cell.log(Role::Robot, 1)))
}

#[test]
fn the_cell_converges_from_30_cm_and_40_degrees_three_runs_of_three() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // The displacement, from the scenario's own poses.
    let board = vision::Board::load(&vision::shipped_board_file()).unwrap();
    let s = vision::scenario(&board);
    let d = s.initial.pose().inverse() * s.desired.pose();
    let (metres, degrees) = (d.translation.vector.norm(), d.rotation.angle().to_degrees());
    assert!(metres >= 0.30 && degrees >= 40.0, "{metres} m, {degrees}°");
    assert!(
        s.servod_camera != s.camera && s.d_star_guess != 0.6,
        "the calibration is not coarse"
    );
    for run_no in 1..=3 {
        let dir = tempfile::tempdir().unwrap();
        let mut run = franka_cell(dir.path(), &format!("converge-{run_no}"), true);
        let t = converge(&mut run, Duration::from_secs(60));
        let summary = bridge_summary(&mut run);
        let logs = format!("{}\n{}", run.cell.log(Role::Robot, 1), run.cell.log(Role::Servod, 1));
        assert!(t.is_some(), "run {run_no} did not converge\n{logs}");
        assert_eq!(
            summary.error_count(),
            0,
            "run {run_no}: Franka errors {:?}",
            summary.franka_errors
        );
        eprintln!(
            "run {run_no}: converged at {:.1} s; bridge {} cycles, own work p50 {:.0} µs p99 {:.0} µs max {:.0} µs, {} late",
            t.unwrap(),
            summary.cycles,
            summary.callback_us_p50,
            summary.callback_us_p99,
            summary.callback_us_max,
            summary.late_cycles
        );
    }
}

#[test]
fn killing_servod_or_the_tracker_stops_the_arm_smoothly_and_a_restart_converges() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let mut run = franka_cell(dir.path(), "kill", true);
    // The bridge's stop from speed v with its follower still accelerating at up to a: bring
    // the acceleration to zero (a / j, gaining a² / 2j of speed), ramp to −a (a / j), brake,
    // ramp back (a / j): at most 2a/j + (v + a²/2j) / a. Its defaults: a = 0.5 m/s²,
    // j = 5 m/s³; 1 rad/s², 10 rad/s³ for the rotation (the same a/j of 0.1 s).
    let stop_bound = |v: f64, w: f64| 0.2 + (v / 0.5 + 0.05).max(w / 1.0 + 0.05);
    for (role, before_robot_sees_it) in [(Role::Servod, 0.05), (Role::Tracker, 0.15 + 0.2)] {
        // Mid-motion: wait until the bridge drives the camera at 50 mm/s or more.
        assert!(
            until(&mut run.monitor, Duration::from_secs(30), |m| m.speed() > 0.05),
            "{role:?}: the arm never moved"
        );
        // What the bridge is sending (its RobotState carries its own output).
        let t = run.monitor.last_state.unwrap().twist;
        let (v, w) = (
            (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt(),
            (t[3] * t[3] + t[4] * t[4] + t[5] * t[5]).sqrt(),
        );
        run.cell.signal(role, libc::SIGKILL);
        let rest = time_to_rest(&mut run.monitor, Duration::from_secs(10));
        // + 0.3 s: the 100 ms rest window and franka-sim's joint servo settling after the
        // last command.
        let bound = before_robot_sees_it + stop_bound(v, w) + 0.3;
        assert!(
            rest.is_some_and(|t| t <= bound),
            "{role:?} killed at {v:.3} m/s: at rest after {rest:?} s, bound {bound:.2} s"
        );
        eprintln!(
            "{role:?} killed at {v:.3} m/s, {w:.3} rad/s: the arm was at rest {:.2} s later (bound {bound:.2} s)",
            rest.unwrap()
        );
        if role == Role::Servod {
            // The bridge ends its motion by itself once no valid command came for its idle
            // time and its follower is at rest; a servod restarted before that would only
            // continue the motion (the arm measured at rest can precede the follower's own
            // rest by a few tens of ms).
            let t0 = std::time::Instant::now();
            while !run.cell.log(Role::Robot, 1).contains("motion 1 finished") && t0.elapsed() < Duration::from_secs(5) {
                std::thread::sleep(Duration::from_millis(10));
            }
            assert!(
                run.cell.log(Role::Robot, 1).contains("motion 1 finished"),
                "the bridge did not end its motion without servod\n{}",
                run.cell.log(Role::Robot, 1)
            );
        }
        run.cell.start(role).unwrap();
        if role == Role::Servod {
            // Enough progress to know the cell works again; the full convergence follows
            // after the tracker's turn.
            assert!(
                until(&mut run.monitor, Duration::from_secs(30), |m| m.speed() > 0.02),
                "no motion after servod's restart"
            );
        }
    }
    let t = converge(&mut run, Duration::from_secs(60));
    let summary = bridge_summary(&mut run);
    assert!(
        t.is_some(),
        "no convergence after the restarts\n{}",
        run.cell.log(Role::Robot, 1)
    );
    assert_eq!(summary.error_count(), 0, "Franka errors {:?}", summary.franka_errors);
    assert!(summary.motions >= 2, "the bridge never ended a motion: {summary:?}");
}

fn command(seq: u64, stamp_ns: u64, valid_until_ns: u64, screw: [f64; 6]) -> VelocityCommand {
    servod_tests::forged_command(seq, stamp_ns, valid_until_ns, screw, screw_frame::FLANGE)
}

#[test]
fn the_bridge_obeys_no_bad_command_and_follows_a_step_within_frankas_limits() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let mut run = franka_cell(dir.path(), "bad", false);
    let node = ports::node("franka-test-sender").unwrap();
    let svc =
        ports::latest_value_service::<VelocityCommand>(&node, &run.cell.services.commands, Duration::from_secs(3))
            .unwrap();
    let tx = ports::publisher(&svc).unwrap();
    let mut sender = servod_tests::Sender::new(&tx);
    let mut send_for = |ms: u64, make: &dyn Fn(u64, u64) -> VelocityCommand| sender.send_for(ms, make);
    let step = [0.0, 0.0, 0.2, 0.0, 0.0, 0.0];
    let start = position(&mut run.monitor);
    send_for(400, &|s, now| {
        command(s, now, now + 50_000_000, [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0])
    });
    send_for(400, &|s, now| {
        command(s, now, now + 50_000_000, [0.0, 0.0, 0.0, f64::INFINITY, 0.0, 0.0])
    });
    send_for(400, &|s, now| command(s, now - 20_000_000, now - 10_000_000, step)); // stale
    send_for(400, &|s, now| {
        command(s, now, now + 50_000_000, [0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    }); // above 0.5 m/s
    send_for(400, &|s, now| {
        command(s, now, now + 50_000_000, [0.0, 0.0, 0.0, 0.0, 0.0, 3.0])
    }); // above 1 rad/s
    send_for(400, &|s, now| command(s, now, now + 3_600_000_000_000, step)); // valid for an hour
    send_for(400, &|s, now| {
        command(s, now + 1_000_000_000, now + 1_050_000_000, step)
    }); // stamped 1 s ahead
    let after = position(&mut run.monitor);
    assert!(
        (after - start).norm() < 1e-4,
        "the arm moved {:.2} mm on refused commands",
        (after - start).norm() * 1e3
    );
    // A step from rest to 0.2 m/s, honest otherwise: obeyed through the follower, no reflex.
    send_for(1500, &|s, now| command(s, now, now + 50_000_000, step));
    let moved = (position(&mut run.monitor) - after).norm();
    assert!(moved > 0.1, "an honest step moved the arm only {:.1} mm", moved * 1e3);
    assert!(
        time_to_rest(&mut run.monitor, Duration::from_secs(5)).is_some(),
        "no stop after the sender went quiet"
    );
    let summary = bridge_summary(&mut run);
    assert_eq!(summary.error_count(), 0, "Franka errors {:?}", summary.franka_errors);
    for (reason, at_least) in [
        ("non_finite", 300),
        ("expired", 150),
        ("over_limit", 300),
        ("validity_too_long", 150),
        ("future_stamp", 150),
    ] {
        let n = summary.refused.get(reason).copied().unwrap_or(0);
        assert!(n >= at_least, "{reason}: {n} refusals {summary:?}");
    }
    // The follower's discrete steps overshoot a step's target by 0.13 % (measured).
    assert!(summary.max_linear_sent <= 0.2 * 1.005, "{summary:?}");
    assert!(summary.accepted > 300, "{summary:?}");
}
