//! What the Franka bridge reports when it exits (its `--stats` JSON): motions, commands
//! obeyed and refused, the robot's errors, and how fast franka-sim kept time.

use std::path::Path;

/// libfranka's errors that the bridge takes for the link's (bridge.py, RECOVERABLE_BY_DEFAULT).
pub const LINK_ERRORS: [&str; 1] = ["communication_constraints_violation"];

/// The bridge's summary (the JSON it writes at exit), as loosely typed numbers.
#[derive(Debug, Clone, Default, serde::Deserialize)]
pub struct BridgeSummary {
    /// Cartesian motions started.
    pub motions: u64,
    /// Commands obeyed.
    pub accepted: u64,
    /// Commands refused, per reason.
    pub refused: std::collections::BTreeMap<String, u64>,
    /// Errors the robot reported (reflexes, communication), per name.
    pub franka_errors: std::collections::BTreeMap<String, u64>,
    /// Error recoveries run.
    pub recoveries: u64,
    /// Errors the operator acknowledged (SIGUSR1) before a recovery.
    #[serde(default)]
    pub acknowledged: u64,
    /// Faults of the bridge's own (a dead relay, a non-finite pose), per kind.
    #[serde(default)]
    pub faults: std::collections::BTreeMap<String, u64>,
    /// Control cycles run.
    pub cycles: u64,
    /// Cycles after which the robot's clock had moved on by more than one period.
    pub late_cycles: u64,
    /// Periods the robot had to extrapolate.
    pub missed_periods: u64,
    /// The bridge's own work per cycle, µs.
    pub callback_us_p50: f64,
    /// The same, 99th percentile.
    pub callback_us_p99: f64,
    /// The same, maximum.
    pub callback_us_max: f64,
    /// The largest translational speed sent to the robot, m/s.
    pub max_linear_sent: f64,
    /// The largest rotational speed sent, rad/s.
    pub max_angular_sent: f64,
    /// How long the Cartesian motions ran by the robot's clock (its periods), s.
    #[serde(default)]
    pub motion_robot_s: f64,
    /// The same by the bridge's clock, s.
    #[serde(default)]
    pub motion_wall_s: f64,
}

impl BridgeSummary {
    /// Reads a stats file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(serde_json::from_str(&text)?)
    }

    /// The robot's seconds per second of the bridge's during the motions: 1 for a real arm,
    /// less for a simulator that cannot keep up with its 1 kHz on a loaded host (None
    /// before a second of motion).
    pub fn realtime_factor(&self) -> Option<f64> {
        (self.motion_wall_s >= 1.0).then(|| self.motion_robot_s / self.motion_wall_s)
    }

    /// Errors the robot reported.
    pub fn error_count(&self) -> u64 {
        self.franka_errors.values().sum()
    }

    /// Errors of the link: the bridge's answers missed 20 of the robot's 1 kHz cycles in a
    /// row. That says how the host schedules the bridge (an RT kernel and a core of its own
    /// in a real cell, docs/franka.md), not what the bridge sent; the bridge recovers from
    /// them by itself (bridge.py, RECOVERABLE_BY_DEFAULT).
    pub fn link_error_count(&self) -> u64 {
        LINK_ERRORS.iter().filter_map(|n| self.franka_errors.get(*n)).sum()
    }

    /// Errors of the arm's own judgement: reflexes and limit violations (every error but
    /// the link's).
    pub fn reflex_count(&self) -> u64 {
        self.error_count() - self.link_error_count()
    }

    /// No reflex, and every error of the link recovered from: what a cell run must show.
    pub fn no_reflex(&self) -> Result<(), String> {
        if self.reflex_count() > 0 || self.recoveries < self.link_error_count() {
            return Err(format!(
                "Franka errors {:?}, {} recoveries",
                self.franka_errors, self.recoveries
            ));
        }
        if self.link_error_count() > 0 {
            eprintln!(
                "the link: {} communication_constraints_violation, recovered (min success rate over 100 cycles below 1; {} late cycles)",
                self.link_error_count(),
                self.late_cycles
            );
        }
        Ok(())
    }
}
