//! The Franka cell the workspace tests run: franka-sim on 127.0.0.1, the bridge at its start
//! pose, servod and servod-vision; judged on franka-sim's clock. libfranka always connects
//! to port 1337, so a test binary's Franka tests take turns ([`ONE_AT_A_TIME`]), and cargo
//! runs test binaries one after another.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use ipc_types::VelocityCommand;
use nalgebra::{UnitQuaternion, Vector3};
use servod_cell::cell::{Cell, Role};
use servod_cell::franka::{BridgeSummary, FrankaSetup, FrankaSim};
use servod_cell::monitor::Monitor;
use servod_cell::overshoot::Overshoot;
use servod_cell::robot_clock;
use servod_cell::vision;
use servod_sim::scenario::Scenario;

/// Held by each Franka test for its whole run.
pub static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// Every point within this of its desired position for a second (as for the other cells).
pub const TOLERANCE_PX: f64 = 0.5;

pub struct Run {
    pub cell: Cell,
    pub monitor: Monitor,
    pub scenario: Scenario,
    _sim: FrankaSim,
}

/// The demo's cell (the demo's displacement, coarse calibration) with the bridge at its start
/// pose; servod and the tracker are started by the caller when `servo` is false.
pub fn franka_cell(dir: &std::path::Path, name: &str, servo: bool) -> Run {
    bridge_cell(dir, name, servo, &[], true)
}

/// The same, with `bridge_extra` appended to the bridge's arguments (a repeated option
/// overrides the setup's), the follower on the bridge's clock or on the robot's periods.
pub fn bridge_cell(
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

pub fn until(m: &mut Monitor, limit: Duration, pred: impl FnMut(&Monitor) -> bool) -> bool {
    m.wait_until(limit, pred).is_some()
}

/// Robot seconds until the cell settled within the tolerance, on franka-sim's clock.
pub fn converge(run: &mut Run, robot_budget_s: f64) -> Option<f64> {
    let mut overshoot = Overshoot::new(run.scenario.target.len());
    robot_clock::settle(
        &mut run.monitor,
        &run.scenario,
        TOLERANCE_PX,
        robot_budget_s,
        &mut overshoot,
    )
}

/// The camera's measured position now, in the scenario's world.
pub fn position(m: &mut Monitor) -> Vector3<f64> {
    m.poll();
    m.camera_pose().expect("robot state").translation.vector
}

/// Seconds from now until the measured camera came to rest ([`Monitor::time_to_rest`]).
pub fn time_to_rest(m: &mut Monitor, limit: Duration) -> Option<f64> {
    m.time_to_rest(Instant::now(), limit)
}

/// Sends for `robot_ms` of franka-sim's time (the bridge publishes a RobotState every 4
/// robot cycles), 10 s of wall time at most.
pub fn send_for_robot_ms(
    sender: &mut crate::Sender<'_>,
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

pub fn bridge_summary(run: &mut Run) -> BridgeSummary {
    run.cell.signal(Role::Robot, libc::SIGTERM);
    BridgeSummary::load(&run.cell.bridge_stats(1)).unwrap_or_else(|e| panic!("{e}\n{}", run.cell.log(Role::Robot, 1)))
}

/// The bridge's per-cycle log (`--log`): one row a control cycle.
pub struct CycleLog {
    /// One row a cycle, the columns below.
    pub rows: Vec<Vec<f64>>,
}

impl CycleLog {
    /// Columns: the robot's time, s; commands refused so far; the target twist (6); the
    /// twist sent (6); the end effector's position (3) and quaternion (4); the wall clock, s.
    pub const T: usize = 0;
    pub const REFUSED: usize = 2;
    pub const TARGET: usize = 3;
    pub const SENT: usize = 9;
    pub const EE_POSITION: usize = 15;
    pub const EE_QUATERNION: usize = 18;
    pub const WALL: usize = 22;

    pub fn load(path: &std::path::Path) -> Self {
        let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let mut lines = text.lines();
        assert!(lines.next().unwrap().starts_with("t_s,seq,refused,target_vx"));
        let rows = lines
            .map(|l| l.split(',').map(|x| x.parse::<f64>().unwrap()).collect::<Vec<_>>())
            .collect::<Vec<_>>();
        assert!(rows.iter().all(|r| r.len() == 23));
        Self { rows }
    }

    pub fn norm(r: &[f64], at: usize) -> f64 {
        (r[at] * r[at] + r[at + 1] * r[at + 1] + r[at + 2] * r[at + 2]).sqrt()
    }

    pub fn quaternion(r: &[f64]) -> UnitQuaternion<f64> {
        let q = &r[Self::EE_QUATERNION..Self::EE_QUATERNION + 4];
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]))
    }

    /// The largest (speed, angular speed) of the measured end effector by finite differences
    /// of its poses over windows of at least `window_s` of the bridge's clock (the
    /// simulator's physics paces itself to that clock, not to the periods it reports).
    pub fn measured_speeds(&self, window_s: f64) -> (f64, f64) {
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
    pub fn sent_extremes(&self) -> [f64; 4] {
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
pub fn follower_stop_bound(v: f64, a: f64, j: f64) -> f64 {
    3.0 * a / j + (v + a * a / (2.0 * j)) / a
}
