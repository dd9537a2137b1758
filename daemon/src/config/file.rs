//! The configuration file as written (DESIGN.md, "Configuration"): serde types that refuse
//! unknown keys, close to the file, with the file's defaults. Every place that makes a
//! configuration builds one of these and serialises it ([`ConfigFile::to_ron`]), so a
//! change of the format cannot leave a text template silently behind; validation into
//! typed units is [`super::parse`]'s job.
#![allow(missing_docs)] // the fields are the file's keys, documented in DESIGN.md and deploy/servod.ron

use serde::{Deserialize, Serialize};

use crate::core::homography::HomographyOptions;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    /// The cell's name in monitoring (the `cell` label of servod-exporter's metrics).
    #[serde(default = "default_cell")]
    pub cell: String,
    pub camera: CameraSection,
    pub target: TargetSection,
    pub law: LawSection,
    pub safety: SafetySection,
    #[serde(default)]
    pub run: RunSection,
    #[serde(default)]
    pub services: ServicesSection,
    #[serde(default)]
    pub robot: RobotSection,
}

fn default_cell() -> String {
    "servod".into()
}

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
}

fn default_state_timeout() -> f64 {
    20.0
}

impl Default for RobotSection {
    fn default() -> Self {
        Self {
            camera_in_flange: None,
            compensation: Compensation::default(),
            state_timeout_ms: default_state_timeout(),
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

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSection {
    pub fx: f64,
    pub fy: f64,
    #[serde(default)]
    pub skew: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSection {
    pub desired: Vec<(f64, f64)>,
    pub reference_point: usize,
    #[serde(default)]
    pub plane_points: Option<Vec<usize>>,
    pub d_star: f64,
    #[serde(default)]
    pub normal_star: Option<(f64, f64, f64)>,
    #[serde(default = "default_true")]
    pub learn_normal_star: bool,
}

fn default_true() -> bool {
    true
}

/// Gain schedule as written in the file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum GainSection {
    /// λ constant.
    Constant(f64),
    /// Adaptive λ (see [`Gain::Adaptive`]).
    Adaptive {
        /// λ(0).
        at_zero: f64,
        /// λ(∞).
        at_infinity: f64,
        /// −dλ/dx at 0.
        slope_at_zero: f64,
    },
    /// Braking λ (see [`Gain::Braking`]).
    Braking {
        /// λ near the goal, 1/s.
        at_goal: f64,
        /// Deceleration bound of the translation, m/s².
        decel_linear: f64,
        /// Deceleration bound of the rotation, rad/s².
        decel_angular: f64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisibilitySection {
    #[serde(default)]
    pub u_bounds: Option<(f64, f64)>,
    #[serde(default)]
    pub v_bounds: Option<(f64, f64)>,
    #[serde(default)]
    pub depth_bounds: Option<(f64, f64)>,
    #[serde(default = "one")]
    pub m: f64,
    #[serde(default = "two")]
    pub n: f64,
    #[serde(default)]
    pub switch_reference: bool,
}

impl Default for VisibilitySection {
    /// D with the image's bounds, no depth bounds, m = 1, n = 2, no reference switch.
    fn default() -> Self {
        Self {
            u_bounds: None,
            v_bounds: None,
            depth_bounds: None,
            m: one(),
            n: two(),
            switch_reference: false,
        }
    }
}

fn one() -> f64 {
    1.0
}

/// n of eq. (54) by default: with n = 1 the gains fall so early that D stalls the servo
/// (docs/paper.md).
fn two() -> f64 {
    2.0
}

/// Which law the daemon runs (an extension of DESIGN.md's `law` section).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Scheme {
    /// 2½D visual servoing (the product).
    #[default]
    TwoAndAHalfD,
    /// 2D servoing with L(s*, Z*).
    ImageBasedDesired,
    /// 2D servoing with L(s, Ẑ).
    ImageBasedCurrent,
    /// 3D servoing on the homography's R, t/d*.
    PositionBased,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HomographySection {
    #[serde(default = "default_refine")]
    pub refine_iterations: u32,
    #[serde(default = "default_outlier")]
    pub outlier_threshold_px: f64,
    #[serde(default = "default_max_outliers")]
    pub max_outliers: usize,
    #[serde(default = "default_parallax")]
    pub min_parallax_px: f64,
}

fn default_parallax() -> f64 {
    0.5
}

fn default_refine() -> u32 {
    HomographyOptions::default().refine_iterations
}
fn default_outlier() -> f64 {
    HomographyOptions::default().outlier_threshold_px
}
fn default_max_outliers() -> usize {
    HomographyOptions::default().max_outliers
}

impl Default for HomographySection {
    fn default() -> Self {
        Self {
            refine_iterations: default_refine(),
            outlier_threshold_px: default_outlier(),
            max_outliers: default_max_outliers(),
            min_parallax_px: default_parallax(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LawSection {
    pub gain: GainSection,
    #[serde(default)]
    pub visibility: Option<VisibilitySection>,
    #[serde(default = "default_tolerance")]
    pub converged_tolerance: f64,
    #[serde(default)]
    pub scheme: Scheme,
    #[serde(default)]
    pub homography: HomographySection,
}

fn default_tolerance() -> f64 {
    1e-4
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
    #[serde(default = "default_stall")]
    pub stall_time_ms: Option<f64>,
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
    #[serde(default = "yes")]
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
fn yes() -> bool {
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

impl ServicesSection {
    /// The four names under `prefix`: `<prefix>/frames`, `/command`, `/status`, `/robot-state`.
    pub fn under(prefix: &str) -> Self {
        Self {
            frames: format!("{prefix}/frames"),
            commands: format!("{prefix}/command"),
            status: format!("{prefix}/status"),
            robot_state: format!("{prefix}/robot-state"),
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
        }
    }
}

impl CameraSection {
    /// The intrinsics Â (eq. 3) of this section.
    pub fn intrinsics(&self) -> crate::core::Intrinsics {
        crate::core::Intrinsics {
            fx: self.fx,
            fy: self.fy,
            skew: self.skew,
            cx: self.cx,
            cy: self.cy,
        }
    }
}

impl LawSection {
    /// `gain` with the file's defaults for everything else (no D, the 2½D scheme).
    pub fn with_gain(gain: GainSection) -> Self {
        Self {
            gain,
            visibility: None,
            converged_tolerance: default_tolerance(),
            scheme: Scheme::default(),
            homography: HomographySection::default(),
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
            stall_time_ms: default_stall(),
        }
    }
}

impl ConfigFile {
    /// Reads RON text (shape only: no value is validated here); `path` names it in errors.
    pub fn from_ron(text: &str, path: &std::path::Path) -> Result<Self, super::ConfigError> {
        ron::from_str(text).map_err(|e| super::ConfigError::Parse {
            path: path.to_path_buf(),
            line: e.span.start.line,
            col: e.span.start.col,
            message: e.code.to_string(),
        })
    }

    /// The file as RON text (every key written out).
    pub fn to_ron(&self) -> String {
        ron::ser::to_string_pretty(self, ron::ser::PrettyConfig::default()).expect("a ConfigFile always serialises")
    }

    /// Validates the configuration (through its RON text, so errors carry positions in it).
    pub fn validate(&self) -> Result<super::Config, super::ConfigError> {
        super::parse(&self.to_ron(), std::path::Path::new("<generated>"))
    }
}
