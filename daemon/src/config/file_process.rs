//! The configuration file's sections around the law, as written: the safety limits,
//! the loop's run settings, the services, and what servod knows of the robot.
#![allow(missing_docs)] // the fields are the file's keys, documented in DESIGN.md and deploy/servod.ron

use serde::{Deserialize, Serialize};

/// What servod knows of the arm that carries the camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    /// ᶠT_c, the camera's pose in the flange frame (hand-eye calibration). When set, every
    /// command carries the flange's twist in the flange frame (`screw_frame` 1).
    #[serde(default)]
    pub camera_in_flange: Option<HandEyeSection>,
    /// How a frame's age is compensated (DESIGN.md, "What a run knows").
    #[serde(default)]
    pub compensation: Compensation,
    /// A robot state older than this is not fresh (the commanded screws stand in), ms.
    #[serde(default = "default_state_timeout")]
    pub state_timeout_ms: f64,
    /// A new frame's weight in the task state fused with the earlier frames brought to its
    /// capture by the robot's measured motion (core/fusion.rs), in (0, 1]; 1: each frame
    /// steers alone.
    #[serde(default = "default_frame_weight")]
    pub frame_weight: f64,
}

fn default_state_timeout() -> f64 {
    20.0
}

fn default_frame_weight() -> f64 {
    DEFAULT_FRAME_WEIGHT
}

/// See [`RobotSection::frame_weight`]. Off by default: the fusion's prediction is only as
/// good as the calibration (intrinsics, hand-eye transform), and with the demo's coarse one
/// it slowed the final approach from 3.3 s to 48 s; 0.2 in a calibrated cell (docs/tuning.md).
pub const DEFAULT_FRAME_WEIGHT: f64 = 1.0;

impl Default for RobotSection {
    fn default() -> Self {
        Self {
            camera_in_flange: None,
            compensation: Compensation::default(),
            state_timeout_ms: default_state_timeout(),
            frame_weight: default_frame_weight(),
        }
    }
}

/// How the loop brings a frame from its capture to now.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Compensation {
    /// With the camera's motion measured by the robot (robot state) while it is fresh, with
    /// servod's own commanded screws otherwise.
    #[default]
    Auto,
    /// With the commanded screws only (a robot that publishes no state).
    Commands,
    /// Not at all: the frame steers as if taken now.
    Off,
}

/// A rigid transform as OpenCV's `calibrateHandEye` + `Rodrigues` give it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandEyeSection {
    /// Rotation vector θu, radians (ᶠR_c).
    pub rotation: (f64, f64, f64),
    /// The camera's origin in the flange frame, metres (ᶠt_c).
    pub translation: (f64, f64, f64),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetySection {
    pub frame_timeout_ms: f64,
    pub stop_time_ms: f64,
    pub max_linear: f64,
    pub max_angular: f64,
    #[serde(default)]
    pub max_linear_norm: Option<f64>,
    #[serde(default)]
    pub max_angular_norm: Option<f64>,
    #[serde(default)]
    pub max_linear_accel: Option<f64>,
    #[serde(default)]
    pub max_angular_accel: Option<f64>,
    #[serde(default)]
    pub max_linear_accel_norm: Option<f64>,
    #[serde(default)]
    pub max_angular_accel_norm: Option<f64>,
    #[serde(default = "default_stall")]
    pub stall_time_ms: Option<f64>,
    #[serde(default = "default_divergence")]
    pub divergence: Option<DivergenceSection>,
}

/// The divergence watchdog: ‖e‖ above `rise` × its best (plus its best) for `time_ms` while
/// motion is commanded stops the loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DivergenceSection {
    /// The share of its best ‖e‖ may rise by, e.g. 0.5: half again.
    pub rise: f64,
    /// For this long, ms.
    pub time_ms: f64,
}

/// A quarter above its best (and a quarter of the first ‖e‖) for 200 ms: a converging 2½D
/// loop's ‖e‖ falls (ė = −λe, eq. 22, makes each component decay), so a rise this large and
/// this long is a loop going the wrong way.
fn default_divergence() -> Option<DivergenceSection> {
    Some(DivergenceSection {
        rise: 0.25,
        time_ms: 200.0,
    })
}

/// 10 s: in a converging run ‖e‖ falls by 1 % far sooner (with λ = 0.1 in 0.1 s; see
/// docs/safety.md, for the measured longest plateau).
fn default_stall() -> Option<f64> {
    Some(10_000.0)
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    #[serde(default)]
    pub cpu: Option<usize>,
    #[serde(default)]
    pub fifo_priority: Option<i32>,
    #[serde(default = "default_lock_memory")]
    pub lock_memory: bool,
    #[serde(default = "default_validity")]
    pub command_validity_ms: f64,
    #[serde(default = "default_report")]
    pub report_interval_ms: f64,
    #[serde(default)]
    pub trigger: Trigger,
    /// With `trigger: Frame`: busy-wait this long (µs) on each side of the next frame's
    /// expected arrival instead of sleeping, for the shortest answer; 0 turns it off.
    #[serde(default)]
    pub spin_us: f64,
    /// Notify the event `<services.commands>/sent` after each command, for a robot driver
    /// that waits on it instead of polling (one system call per command).
    #[serde(default)]
    pub notify_commands: bool,
    /// Hold a PM QoS request on `/dev/cpu_dma_latency` for servod's life: no CPU idle
    /// state whose exit takes longer than this (µs) is entered (0: the CPUs poll instead of
    /// halting, as cyclictest asks by default). None leaves the system's setting.
    #[serde(default)]
    pub cpu_dma_latency_us: Option<u32>,
}

/// What starts a control cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Trigger {
    /// Every period, on absolute deadlines; a frame waits for the next tick (up to a period).
    #[default]
    Timer,
    /// As soon as a tracker announces a frame (the event `<frames>/arrived`), and still
    /// every period for the watchdog and the held screw.
    Frame,
}

fn default_validity() -> f64 {
    50.0
}
fn default_report() -> f64 {
    100.0
}

fn default_rate() -> f64 {
    1000.0
}
fn default_lock_memory() -> bool {
    true
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            rate_hz: default_rate(),
            cpu: None,
            fifo_priority: None,
            lock_memory: true,
            command_validity_ms: default_validity(),
            report_interval_ms: default_report(),
            trigger: Trigger::Timer,
            spin_us: 0.0,
            notify_commands: false,
            cpu_dma_latency_us: None,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServicesSection {
    #[serde(default = "default_frames")]
    pub frames: String,
    #[serde(default = "default_commands")]
    pub commands: String,
    #[serde(default = "default_status")]
    pub status: String,
    #[serde(default = "default_robot_state")]
    pub robot_state: String,
    #[serde(default = "default_driver_health")]
    pub driver_health: String,
}

fn default_frames() -> String {
    "servo/frames".into()
}
fn default_commands() -> String {
    "robot/command".into()
}
fn default_status() -> String {
    "servo/status".into()
}
fn default_robot_state() -> String {
    "robot/state".into()
}
fn default_driver_health() -> String {
    "robot/health".into()
}

impl ServicesSection {
    /// The names under `prefix`: `<prefix>/frames`, `/command`, `/status`, `/robot-state`,
    /// `/health`.
    pub fn under(prefix: &str) -> Self {
        Self {
            frames: format!("{prefix}/frames"),
            commands: format!("{prefix}/command"),
            status: format!("{prefix}/status"),
            robot_state: format!("{prefix}/robot-state"),
            driver_health: format!("{prefix}/health"),
        }
    }
}

impl Default for ServicesSection {
    fn default() -> Self {
        Self {
            frames: default_frames(),
            commands: default_commands(),
            status: default_status(),
            robot_state: default_robot_state(),
            driver_health: default_driver_health(),
        }
    }
}

impl SafetySection {
    /// The watchdog times and per-axis limits, with no norm or acceleration limit and the
    /// default stall check.
    pub fn new(frame_timeout_ms: f64, stop_time_ms: f64, max_linear: f64, max_angular: f64) -> Self {
        Self {
            frame_timeout_ms,
            stop_time_ms,
            max_linear,
            max_angular,
            max_linear_norm: None,
            max_angular_norm: None,
            max_linear_accel: None,
            max_angular_accel: None,
            max_linear_accel_norm: None,
            max_angular_accel_norm: None,
            stall_time_ms: default_stall(),
            divergence: default_divergence(),
        }
    }
}
