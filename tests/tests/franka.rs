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
use nalgebra::{UnitQuaternion, Vector3};
use servod_cell::cell::{Cell, Role};
use servod_cell::franka::{BridgeSummary, FrankaSetup, FrankaSim};
use servod_cell::monitor::Monitor;
use servod_cell::vision;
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
    bridge_cell(dir, name, servo, &[], true)
}

/// The same, with `bridge_extra` appended to the bridge's arguments (a repeated option
/// overrides the setup's), the follower on the bridge's clock or on the robot's periods.
fn bridge_cell(
    dir: &std::path::Path,
    name: &str,
    servo: bool,
    bridge_extra: &[String],
    follow_wall_clock: bool,
) -> Run {
    let board = vision::Board::load(&vision::shipped_board_file()).unwrap();
    let scenario = vision::scenario(&board);
    let prefix = format!("franka-test/{}/{name}", std::process::id());
    let mut cell = Cell::new(&scenario, dir, &prefix).unwrap();
    cell.use_vision(&vision::shipped_board_file(), 0.5, 1.0).unwrap();
    cell.use_franka(&FrankaSetup {
        follow_wall_clock,
        ..FrankaSetup::for_scenario(&scenario)
    })
    .unwrap();
    cell.extra[Role::Robot as usize] = bridge_extra.to_vec();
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
        "the bridge never reached its start pose:\n{}\nfranka-sim's aborts: {:?}",
        cell.log(Role::Robot, 1),
        sim.aborts()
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

/// franka-sim's seconds since its start, by the bridge's RobotState seq (one state every 4
/// robot cycles of 1 ms).
fn robot_s(m: &Monitor) -> f64 {
    m.last_state.map_or(0.0, |s| s.seq as f64 * 0.004)
}

/// Robot seconds until every point stayed within the tolerance for 1 robot second, or None
/// within `robot_budget_s` of franka-sim's time. Judged on the robot's clock: franka-sim
/// runs at a half or a quarter of real time on a contended machine, and a wall-clock budget
/// there judges the host instead of the cell. Ten times the budget in wall time ends a run
/// whose robot stands still.
fn converge(run: &mut Run, robot_budget_s: f64) -> Option<f64> {
    let m = &mut run.monitor;
    m.poll();
    let (start, wall) = (robot_s(m), Instant::now());
    let mut since: Option<f64> = None;
    while robot_s(m) - start < robot_budget_s && wall.elapsed() < Duration::from_secs_f64(10.0 * robot_budget_s) {
        m.poll();
        let now = robot_s(m);
        match m.pixel_error(&run.scenario) {
            Some(e) if e < TOLERANCE_PX => {
                let s = *since.get_or_insert(now);
                if now - s >= 1.0 {
                    return Some(s - start);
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

/// Seconds from now until the measured camera came to rest ([`Monitor::time_to_rest`]).
fn time_to_rest(m: &mut Monitor, limit: Duration) -> Option<f64> {
    m.time_to_rest(Instant::now(), limit)
}

/// Sends for `robot_ms` of franka-sim's time (the bridge publishes a RobotState every 4
/// robot cycles), 10 s of wall time at most.
fn send_for_robot_ms(
    sender: &mut servod_tests::Sender<'_>,
    monitor: &mut Monitor,
    robot_ms: u64,
    make: &dyn Fn(u64, u64) -> VelocityCommand,
) {
    monitor.poll();
    let seq0 = monitor.last_state.map_or(0, |s| s.seq);
    sender.send_until(10_000, make, || {
        monitor.poll();
        monitor.last_state.map_or(0, |s| s.seq) >= seq0 + robot_ms / 4
    });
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
        // The claim is convergence, not its time (the demo measures that): franka-sim runs
        // at a quarter of real time on a contended 2-core machine.
        let t = converge(&mut run, 120.0);
        let status = run.monitor.last_status;
        let summary = bridge_summary(&mut run);
        let logs = format!("{}\n{}", run.cell.log(Role::Robot, 1), run.cell.log(Role::Servod, 1));
        assert!(t.is_some(), "run {run_no} did not converge\n{logs}");
        if let Err(e) = summary.no_reflex() {
            panic!("run {run_no}: {e}");
        }
        // servod kept its flange twists within the limits the bridge published (the end
        // effector's speed, 10 cm off the flange): the bridge refused none of them.
        assert_eq!(
            status.map(|s| s.driver_limits),
            Some(ipc_types::driver_limits::APPLIED),
            "run {run_no}: {status:?}"
        );
        for reason in ["over_limit", "validity_too_long"] {
            assert_eq!(
                summary.refused.get(reason).copied().unwrap_or(0),
                0,
                "run {run_no}: {summary:?}"
            );
        }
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
        // franka-sim runs slower than real time when the machine is busy, and the bridge's
        // stop takes robot cycles: the bound is in robot time, turned into wall time by
        // franka-sim's pace over the stop itself (robot states: one every 4 robot cycles,
        // the bridge's motion lasting past the rest).
        let (seq0, kill) = (run.monitor.last_state.map_or(0, |s| s.seq), Instant::now());
        run.cell.signal(role, libc::SIGKILL);
        let rest = time_to_rest(&mut run.monitor, Duration::from_secs(10));
        let robot_s = run.monitor.last_state.map_or(0, |s| s.seq).saturating_sub(seq0) as f64 * 0.004;
        let rtf = (robot_s / kill.elapsed().as_secs_f64()).clamp(0.05, 2.0);
        // + 0.3 s: the 100 ms rest window and franka-sim's joint servo settling after the
        // last command.
        let bound = (before_robot_sees_it + stop_bound(v, w) + 0.3) / rtf.min(1.0);
        eprintln!("{role:?}: franka-sim at {rtf:.2}× real time over the stop");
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
    let t = converge(&mut run, 120.0);
    let summary = bridge_summary(&mut run);
    assert!(
        t.is_some(),
        "no convergence after the restarts\n{}",
        run.cell.log(Role::Robot, 1)
    );
    summary.no_reflex().unwrap();
    assert!(summary.motions >= 2, "the bridge never ended a motion: {summary:?}");
}

fn command(seq: u64, stamp_ns: u64, valid_until_ns: u64, screw: [f64; 6]) -> VelocityCommand {
    servod_tests::forged_command(seq, stamp_ns, valid_until_ns, screw, screw_frame::FLANGE)
}

/// The cell's command service, opened by the test (as servod would send on it), with the
/// node that holds it.
fn command_service(
    run: &Run,
) -> (
    iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
    ports::Service<VelocityCommand>,
) {
    let node = ports::node("franka-test-sender").unwrap();
    let svc =
        ports::latest_value_service::<VelocityCommand>(&node, &run.cell.services.commands, Duration::from_secs(3))
            .unwrap();
    (node, svc)
}

#[test]
fn the_bridge_obeys_no_bad_command_and_follows_a_step_within_frankas_limits() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let mut run = franka_cell(dir.path(), "bad", false);
    let (_node, svc) = command_service(&run);
    let tx = ports::publisher(&svc).unwrap();
    let mut sender = servod_tests::Sender::new(&tx);
    let step = [0.0, 0.0, 0.2, 0.0, 0.0, 0.0];
    let start = position(&mut run.monitor);
    // 600 ms of robot time of each kind, 2 ms apart: the Python bridge judges the newest
    // sample of each of its cycles. Robot time, because franka-sim runs slower than real time
    // on a busy machine: the bridge's RobotState comes every 4 robot cycles, 150 of them.
    let bad: [&dyn Fn(u64, u64) -> VelocityCommand; 7] = [
        &|s, now| command(s, now, now + 50_000_000, [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]),
        &|s, now| command(s, now, now + 50_000_000, [0.0, 0.0, 0.0, f64::INFINITY, 0.0, 0.0]),
        &|s, now| command(s, now - 20_000_000, now - 10_000_000, step), // stale
        &|s, now| command(s, now, now + 50_000_000, [0.0, 0.0, 2.0, 0.0, 0.0, 0.0]), // above 0.5 m/s
        &|s, now| command(s, now, now + 50_000_000, [0.0, 0.0, 0.0, 0.0, 0.0, 3.0]), // above 1 rad/s
        &|s, now| command(s, now, now + 3_600_000_000_000, step),       // valid for an hour
        &|s, now| command(s, now + 1_000_000_000, now + 1_050_000_000, step), // stamped 1 s ahead
    ];
    for make in bad {
        run.monitor.poll();
        let seq0 = run.monitor.last_state.map_or(0, |s| s.seq);
        let monitor = &mut run.monitor;
        sender.send_until(10_000, make, || {
            monitor.poll();
            monitor.last_state.map_or(0, |s| s.seq) >= seq0 + 150
        });
    }
    let after = position(&mut run.monitor);
    assert!(
        (after - start).norm() < 1e-4,
        "the arm moved {:.2} mm on refused commands",
        (after - start).norm() * 1e3
    );
    // A step from rest to 0.2 m/s, honest otherwise: obeyed through the follower, no reflex.
    // Sent until the arm has gone 15 cm (0.95 s at full speed; franka-sim runs slower than
    // real time when the machine is busy), 6 s at most.
    sender.send_until(6000, &|s, now| command(s, now, now + 50_000_000, step), || {
        (position(&mut run.monitor) - after).norm() > 0.15
    });
    let moved = (position(&mut run.monitor) - after).norm();
    assert!(moved > 0.1, "an honest step moved the arm only {:.1} mm", moved * 1e3);
    assert!(
        time_to_rest(&mut run.monitor, Duration::from_secs(5)).is_some(),
        "no stop after the sender went quiet"
    );
    let summary = bridge_summary(&mut run);
    summary.no_reflex().unwrap();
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

/// The bridge's per-cycle log (`--log`): one row a control cycle.
struct CycleLog {
    rows: Vec<Vec<f64>>,
}

impl CycleLog {
    const T: usize = 0;
    const REFUSED: usize = 2;
    const TARGET: usize = 3;
    const SENT: usize = 9;
    const EE_POSITION: usize = 15;
    const EE_QUATERNION: usize = 18;
    const WALL: usize = 22;

    fn load(path: &std::path::Path) -> Self {
        let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let mut lines = text.lines();
        assert!(lines.next().unwrap().starts_with("t_s,seq,refused,target_vx"));
        let rows = lines
            .map(|l| l.split(',').map(|x| x.parse::<f64>().unwrap()).collect::<Vec<_>>())
            .collect::<Vec<_>>();
        assert!(rows.iter().all(|r| r.len() == 23));
        Self { rows }
    }

    fn norm(r: &[f64], at: usize) -> f64 {
        (r[at] * r[at] + r[at + 1] * r[at + 1] + r[at + 2] * r[at + 2]).sqrt()
    }

    fn quaternion(r: &[f64]) -> UnitQuaternion<f64> {
        let q = &r[Self::EE_QUATERNION..Self::EE_QUATERNION + 4];
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]))
    }

    /// The largest (speed, angular speed) of the measured end effector by finite differences
    /// of its poses over windows of at least `window_s` of the bridge's clock (the
    /// simulator's physics paces itself to that clock, not to the periods it reports).
    fn measured_speeds(&self, window_s: f64) -> (f64, f64) {
        let (mut v, mut w) = (0.0f64, 0.0f64);
        let mut j = 0;
        for (i, a) in self.rows.iter().enumerate() {
            j = j.max(i);
            while j < self.rows.len() && self.rows[j][Self::WALL] - a[Self::WALL] < window_s {
                j += 1;
            }
            let Some(b) = self.rows.get(j) else { break };
            let dt = b[Self::WALL] - a[Self::WALL];
            if dt > 2.0 * window_s {
                continue; // between two motions
            }
            let d = Vector3::new(
                b[Self::EE_POSITION] - a[Self::EE_POSITION],
                b[Self::EE_POSITION + 1] - a[Self::EE_POSITION + 1],
                b[Self::EE_POSITION + 2] - a[Self::EE_POSITION + 2],
            );
            v = v.max(d.norm() / dt);
            w = w.max(Self::quaternion(a).angle_to(&Self::quaternion(b)) / dt);
        }
        (v, w)
    }

    /// The largest |v|, |ω| sent, and the largest |Δv|/Δt, |Δω|/Δt between two cycles, Δt the
    /// robot's time between them (a period it missed makes it 2 ms or more), as the robot
    /// differences what it receives.
    fn sent_extremes(&self) -> [f64; 4] {
        let mut out = [0.0f64; 4];
        let zero = vec![0.0; 23];
        let mut previous = &zero;
        for r in &self.rows {
            out[0] = out[0].max(Self::norm(r, Self::SENT));
            out[1] = out[1].max(Self::norm(r, Self::SENT + 3));
            let dt = if previous[Self::T] > 0.0 {
                r[Self::T] - previous[Self::T]
            } else {
                1e-3
            };
            let dv: Vec<f64> = (0..6).map(|i| r[Self::SENT + i] - previous[Self::SENT + i]).collect();
            out[2] = out[2].max(Self::norm(&dv, 0) / dt);
            out[3] = out[3].max(Self::norm(&dv, 3) / dt);
            previous = r;
        }
        out
    }
}

/// The bridge's stop bound from speed v (its follower: acceleration a, jerk j), s: unwind the
/// acceleration (a/j, gaining at most a²/2j), reach −a (a/j), brake, unwind (a/j).
fn follower_stop_bound(v: f64, a: f64, j: f64) -> f64 {
    3.0 * a / j + (v + a * a / (2.0 * j)) / a
}

fn camera_command(seq: u64, stamp_ns: u64, valid_until_ns: u64, screw: [f64; 6]) -> VelocityCommand {
    servod_tests::forged_command(seq, stamp_ns, valid_until_ns, screw, screw_frame::CAMERA)
}

#[test]
fn what_the_bridge_sends_never_exceeds_its_limits_with_a_20_cm_hand_eye_and_a_10_cm_end_effector() {
    use rand::{Rng, SeedableRng};
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("bridge-cycles.csv");
    let (max_v, max_w) = (0.15, 0.4);
    let extra: Vec<String> = [
        "--camera-in-flange",
        "0.3 -0.2 0.4 0.2 0.0 0.0", // 0.2 m and 31° from the flange: commands convert with it
        "--end-effector",
        "0.0 0.0 0.6 0.0 0.0 0.1", // the end effector 0.1 m beyond the flange, turned 34°
        "--max-linear",
        "0.15",
        "--max-angular",
        "0.4",
        "--log",
        log.to_str().unwrap(),
    ]
    .map(String::from)
    .to_vec();
    // The follower on the robot's periods, as on a real robot: what is sent is judged per
    // period below.
    let mut run = bridge_cell(dir.path(), "limits", false, &extra, false);
    assert!(run
        .cell
        .log(Role::Robot, 1)
        .contains("end effector [0.0, 0.0, 0.1] m from the flange"));
    let (_node, svc) = command_service(&run);
    let ms = 1_000_000;
    {
        // A stranger takes the publisher place first and sends seq = u64::MAX.
        let stranger = ports::publisher(&svc).unwrap();
        let now = servod_ipc::clock::now_ns();
        stranger
            .send_copy(camera_command(u64::MAX, now, now + 50 * ms, [0.0; 6]))
            .unwrap();
        std::thread::sleep(Duration::from_millis(100));
    }
    // Then a (restarted) servod, from seq 1: random camera screws, some of which the lever
    // arms take beyond the limits; alternating signs keep the arm near its start.
    let tx = ports::publisher(&svc).unwrap();
    let mut sender = servod_tests::Sender::new(&tx);
    let mut rng = rand::rngs::StdRng::seed_from_u64(28);
    for k in 0..16 {
        let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
        let mut screw = [0.0; 6];
        for (i, x) in screw.iter_mut().enumerate() {
            *x = sign * rng.random_range(-1.0..1.0) * if i < 3 { 0.1 } else { 0.3 };
        }
        if k == 0 {
            screw = [0.02, 0.0, 0.0, 0.0, 0.0, 0.05]; // honest, to see who is obeyed
        }
        // 450 ms of robot time a screw: from rest the follower (0.5 m/s², 5 m/s³) passes
        // 0.09 m/s after 0.28 s, so a bridge whose cycles a busy machine delays still nears
        // the limit; robot time, because franka-sim runs slower than real time then.
        send_for_robot_ms(&mut sender, &mut run.monitor, 450, &|s, now| {
            camera_command(s, now, now + 50 * ms, screw)
        });
        if k == 0 {
            run.monitor.poll();
            let obeyed = run.monitor.last_state.unwrap().last_command_seq;
            assert!(
                obeyed > 0 && obeyed < 1000,
                "the restarted sender is locked out: obeyed seq {obeyed}"
            );
        }
    }
    // A moving command, then NaN: the target must be zero from that cycle on.
    send_for_robot_ms(&mut sender, &mut run.monitor, 600, &|s, now| {
        camera_command(s, now, now + 50 * ms, [0.0, 0.05, 0.0, 0.0, 0.0, 0.25])
    });
    send_for_robot_ms(&mut sender, &mut run.monitor, 300, &|s, now| {
        camera_command(s, now, now + 50 * ms, [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0])
    });
    std::thread::sleep(Duration::from_millis(1500));
    let summary = bridge_summary(&mut run);
    let cycles = CycleLog::load(&log);
    let robot_log = run.cell.log(Role::Robot, 1);
    if let Err(e) = summary.no_reflex() {
        panic!("{e}\n{robot_log}");
    }
    let over = summary.refused.get("over_limit").copied().unwrap_or(0);
    assert!(summary.accepted > 1000 && over > 100, "{summary:?}");
    // What was sent, at 1 kHz, by the bridge's own log.
    let [v, w, a, alpha] = cycles.sent_extremes();
    eprintln!("sent: |v| ≤ {v:.4} m/s, |ω| ≤ {w:.4} rad/s, |a| ≤ {a:.3} m/s², |α| ≤ {alpha:.3} rad/s²");
    assert!(v <= max_v * 1.001 && w <= max_w * 1.001, "{v} m/s, {w} rad/s");
    assert!(v > 0.6 * max_v, "the screws never came near the limit: {v}");
    assert!(a <= 0.5 * 1.001 && alpha <= 1.0 * 1.001, "{a} m/s², {alpha} rad/s²");
    // Independently: the end effector's measured poses, differenced over 50 ms of the
    // bridge's clock. franka-sim's joint servo follows with a small lag and overshoot of
    // its own, and its physics runs apart from the cycle it reports, hence the 5 %.
    let (mv, mw) = cycles.measured_speeds(0.05);
    eprintln!("measured end effector: |v| ≤ {mv:.4} m/s, |ω| ≤ {mw:.4} rad/s");
    assert!(
        mv <= max_v * 1.05 && mw <= max_w * 1.05,
        "measured {mv} m/s, {mw} rad/s"
    );
    assert!(mv > 0.5 * max_v, "the measured path barely moved: {mv}");
    // The NaN: the last cycle with a target is followed by the refusal's cycle, target zero.
    let rows = &cycles.rows;
    let last_moving = rows
        .iter()
        .rposition(|r| (0..6).any(|i| r[CycleLog::TARGET + i] != 0.0))
        .unwrap();
    let nan_row = &rows[last_moving + 1];
    assert!(
        nan_row[CycleLog::REFUSED] > rows[last_moving][CycleLog::REFUSED],
        "the target fell to zero without a refusal (by expiry?)"
    );
    let v0 = CycleLog::norm(&rows[last_moving], CycleLog::SENT);
    let w0 = CycleLog::norm(&rows[last_moving], CycleLog::SENT + 3);
    let bound = follower_stop_bound(v0, 0.5, 5.0).max(follower_stop_bound(w0, 1.0, 10.0));
    let at_rest = rows[last_moving..]
        .iter()
        .position(|r| CycleLog::norm(r, CycleLog::SENT) < 1e-9 && CycleLog::norm(r, CycleLog::SENT + 3) < 1e-9)
        .expect("never at rest after the NaN");
    eprintln!(
        "NaN at {v0:.3} m/s, {w0:.3} rad/s: sent zero after {} ms (bound {:.0} ms)",
        at_rest,
        bound * 1e3
    );
    assert!(at_rest as f64 * 1e-3 <= bound, "{at_rest} ms, bound {bound} s");
}

/// The relay process (the bridge's iceoryx2 side) of the bridge with process id `bridge`.
fn relay_of(bridge: u32) -> Option<i32> {
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let stat = std::fs::read_to_string(e.path().join("stat")).unwrap_or_default();
        let ppid = stat
            .rsplit(')')
            .next()
            .and_then(|r| r.split_whitespace().nth(1))
            .and_then(|p| p.parse::<u32>().ok());
        let cmdline = std::fs::read_to_string(e.path().join("cmdline")).unwrap_or_default();
        if ppid == Some(bridge) && cmdline.contains("relay") {
            return Some(pid);
        }
    }
    None
}

#[test]
fn killing_the_bridges_relay_mid_motion_rests_the_arm_and_the_bridge_exits_non_zero_saying_so() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("bridge-cycles.csv");
    let extra = vec!["--log".to_string(), log.display().to_string()];
    let mut run = bridge_cell(dir.path(), "relay", false, &extra, false); // its stop, counted in periods
    let relay = relay_of(run.cell.pid(Role::Robot).unwrap()).expect("the bridge's relay process");
    let (_node, svc) = command_service(&run);
    let tx = ports::publisher(&svc).unwrap();
    let t0 = Instant::now();
    let mut seq = 0;
    let mut killed = false;
    // servod keeps sending throughout: only the relay's death can stop the arm. The relay
    // dies once the arm is at the commanded speed (its state says so: franka-sim may run
    // slower than real time), 10 s at most, and servod goes on for 1.8 s after.
    let mut killed_at: Option<Instant> = None;
    while killed_at.is_none_or(|k| k.elapsed() < Duration::from_millis(1800)) && t0.elapsed() < Duration::from_secs(12)
    {
        seq += 1;
        let now = servod_ipc::clock::now_ns();
        tx.send_copy(command(seq, now, now + 50_000_000, [0.0, 0.15, 0.0, 0.0, 0.0, 0.0]))
            .unwrap();
        run.monitor.poll();
        if !killed && (run.monitor.speed() > 0.145 || t0.elapsed() > Duration::from_secs(10)) {
            // SAFETY: kill(2) on the relay's pid.
            unsafe { libc::kill(relay, libc::SIGKILL) };
            killed = true;
            killed_at = Some(Instant::now());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    while run.cell.is_running(Role::Robot) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = run.cell.signal(Role::Robot, libc::SIGTERM).expect("an exit status");
    let robot_log = run.cell.log(Role::Robot, 1);
    assert_eq!(status.code(), Some(4), "{status:?}\n{robot_log}");
    assert!(robot_log.contains("fault: relay_gone; stopping the arm"), "{robot_log}");
    let cycles = CycleLog::load(&log);
    let rows = &cycles.rows;
    let fastest = rows
        .iter()
        .map(|r| CycleLog::norm(r, CycleLog::SENT))
        .fold(0.0, f64::max);
    assert!(fastest > 0.14, "the arm was not moving when the relay died: {fastest}");
    // From the last cycle with a target: zero sent within the follower's stop bound, and the
    // measured end effector still after it.
    let last_moving = rows
        .iter()
        .rposition(|r| (0..6).any(|i| r[CycleLog::TARGET + i] != 0.0))
        .unwrap();
    let v0 = CycleLog::norm(&rows[last_moving], CycleLog::SENT);
    let rest = rows[last_moving..]
        .iter()
        .position(|r| CycleLog::norm(r, CycleLog::SENT) < 1e-9)
        .expect("never at rest");
    let bound = follower_stop_bound(v0, 0.5, 5.0);
    assert!(rest as f64 * 1e-3 <= bound, "{rest} ms, bound {bound} s");
    let last = rows.last().unwrap();
    let settled = &rows[(last_moving + rest).min(rows.len() - 1)];
    let drift = (0..3)
        .map(|i| (last[CycleLog::EE_POSITION + i] - settled[CycleLog::EE_POSITION + i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(
        drift < 2e-3,
        "the end effector moved {drift} m after the bridge sent zero"
    );
    eprintln!(
        "relay killed at {v0:.3} m/s: zero sent after {rest} ms (bound {:.0} ms)",
        bound * 1e3
    );
}

#[test]
fn after_a_reflex_the_bridge_obeys_nothing_until_the_operator_acknowledges() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    // The cell runs the bridge with --recover.
    let mut run = bridge_cell(dir.path(), "reflex", false, &[], true);
    let (_node, svc) = command_service(&run);
    let tx = ports::publisher(&svc).unwrap();
    let mut sender = servod_tests::Sender::new(&tx);
    let ms = 1_000_000;
    // Turning the flange about its own axis at 1 rad/s drives joint 7 into its limit: the
    // robot's safety controller aborts the motion (a reflex; franka-sim's contacts are off,
    // so this is the reflex it can give).
    let waiting = "waiting for the operator's acknowledgement";
    let t0 = Instant::now();
    while !run.cell.log(Role::Robot, 1).contains(waiting) && t0.elapsed() < Duration::from_secs(15) {
        sender.send_for(100, &|s, now| {
            command(s, now, now + 50 * ms, [0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
        });
    }
    assert!(
        run.cell.log(Role::Robot, 1).contains(waiting),
        "{}",
        run.cell.log(Role::Robot, 1)
    );
    // The bridge's counters reach monitoring through its relay: the reflex, the waiting.
    let health = run.cell.services.health.clone();
    let (_exporter, metrics) = servod_tests::prometheus::exporter(dir.path(), &[(&run.cell.config, Some(&health))]);
    let labels = format!("cell=\"servod\",service=\"{health}\"");
    let scrape = |series: &str| {
        let t0 = Instant::now();
        loop {
            let text = servod_tests::prometheus::http_get(metrics, "/metrics")
                .map(|(_, t)| t)
                .unwrap_or_default();
            let v = servod_tests::prometheus::sample_value(&text, series);
            if v.is_some() || t0.elapsed() > Duration::from_secs(5) {
                return v;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    assert_eq!(scrape(&format!("servod_driver_reflexes_total{{{labels}}}")), Some(1.0));
    assert_eq!(
        scrape(&format!(
            "servod_driver_state{{{labels},state=\"waiting_for_operator\"}}"
        )),
        Some(1.0)
    );
    std::thread::sleep(Duration::from_millis(300));
    let rotation = |m: &mut Monitor| {
        m.poll();
        m.camera_pose().expect("robot state").rotation
    };
    let before = rotation(&mut run.monitor);
    // Honest commands away from the limit: nothing moves before the acknowledgement.
    sender.send_for(2000, &|s, now| {
        command(s, now, now + 50 * ms, [0.0, 0.0, 0.0, 0.0, 0.0, -0.5])
    });
    let unacknowledged = before.angle_to(&rotation(&mut run.monitor));
    assert!(
        unacknowledged < 1e-3,
        "the arm turned {unacknowledged} rad before the acknowledgement"
    );
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(run.cell.pid(Role::Robot).unwrap() as i32, libc::SIGUSR1) };
    let t1 = Instant::now();
    while !run.cell.log(Role::Robot, 1).contains("error recovery done") && t1.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    // Until it has turned 0.3 rad (0.6 s at full speed; franka-sim runs slower than real
    // time when the machine is busy), 6 s at most.
    sender.send_until(
        6000,
        &|s, now| command(s, now, now + 50 * ms, [0.0, 0.0, 0.0, 0.0, 0.0, -0.5]),
        || before.angle_to(&rotation(&mut run.monitor)) > 0.3,
    );
    let acknowledged = before.angle_to(&rotation(&mut run.monitor));
    let summary = bridge_summary(&mut run);
    let log = run.cell.log(Role::Robot, 1);
    assert!(
        acknowledged > 0.2,
        "the arm turned only {acknowledged} rad after the acknowledgement\n{log}"
    );
    assert_eq!(summary.reflex_count(), 1, "{summary:?}");
    let links = summary.link_error_count();
    assert_eq!(
        (summary.recoveries, summary.acknowledged),
        (1 + links, 1),
        "{summary:?}"
    );
    eprintln!(
        "reflex {:?}: {unacknowledged:.5} rad before the acknowledgement, {acknowledged:.3} rad after",
        summary.franka_errors
    );
}

/// `servo-bench soak --cell franka-sim` for 60 s (the 600 s run is a benchmark, README): a
/// fault every 10–30 s through the real path, each survived on evidence from the processes
/// running after it, the cell converging again each time, no Franka error, and a loop
/// without heap allocations.
#[test]
fn the_real_cell_survives_a_60_s_soak_with_faults() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = tempfile::tempdir().unwrap();
    let o = servod_testkit::output_within(
        std::process::Command::new(servod_cell::cell::binary("servo-bench"))
            .args([
                "soak",
                "--cell",
                "franka-sim",
                "--duration",
                "60",
                "--seed",
                "3",
                "--out",
            ])
            .arg(out.path()),
        Duration::from_secs(600),
    );
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    eprintln!("{text}");
    assert!(o.status.success(), "{text}\n{}", String::from_utf8_lossy(&o.stderr));
    let result = text
        .lines()
        .find_map(|l| l.strip_prefix("SOAK-CELL-RESULT "))
        .expect("the soak's result line");
    let field = |k: &str| -> f64 {
        result
            .split_whitespace()
            .find_map(|kv| kv.strip_prefix(&format!("{k}=")))
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{k} in {result}"))
    };
    assert!(field("injected") >= 2.0, "{result}");
    assert_eq!(field("survived"), field("injected"), "{result}");
    assert_eq!(field("convergences"), field("injected") + 1.0, "{result}");
    assert_eq!(field("reflexes"), 0.0, "{result}");
    assert_eq!(field("heap_allocations"), 0.0, "{result}");
}
