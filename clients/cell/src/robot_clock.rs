//! A Franka cell judged on the robot's clock: franka-sim runs at a half or a quarter of real
//! time on a contended machine, and a wall-clock budget there judges the host instead of
//! the cell.

use std::time::{Duration, Instant};

use servod_sim::scenario::Scenario;

use crate::monitor::Monitor;
use crate::overshoot::Overshoot;

/// Robot seconds per RobotState of the Franka bridge (one state every 4 cycles of 1 ms).
pub const FRANKA_S_PER_STATE: f64 = 0.004;

/// franka-sim's seconds since its start, by the bridge's RobotState seq.
pub fn robot_s(m: &Monitor) -> f64 {
    m.last_state.map_or(0.0, |s| s.seq as f64 * FRANKA_S_PER_STATE)
}

/// Robot seconds until every point stayed within `tol_px` of its goal (where it truly is,
/// by the camera's measured pose) for 1 robot second, or None within `robot_budget_s` of
/// franka-sim's time; `overshoot` watches every sample. Ten times the budget in wall time
/// ends a run whose robot stands still.
pub fn settle(
    m: &mut Monitor,
    scenario: &Scenario,
    tol_px: f64,
    robot_budget_s: f64,
    overshoot: &mut Overshoot,
) -> Option<f64> {
    m.poll();
    let goal = scenario.desired_pixels();
    let (start, wall) = (robot_s(m), Instant::now());
    let mut since: Option<f64> = None;
    while robot_s(m) - start < robot_budget_s && wall.elapsed() < Duration::from_secs_f64(10.0 * robot_budget_s) {
        m.poll();
        let now = robot_s(m);
        if let Some(p) = m.true_pixels(scenario) {
            let d: Vec<_> = (0..goal.len).map(|i| p.xy[i] - goal.xy[i]).collect();
            overshoot.observe(&d);
        }
        match m.pixel_error(scenario) {
            Some(e) if e < tol_px => {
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
