//! The RON configuration (DESIGN.md "Configuration"): parsed into raw serde structs that
//! refuse unknown keys, then validated into [`Config`] with typed units. Errors name the
//! file, the line and column, the key, the value and the reason.

use std::fmt;
use std::path::Path;

use crate::core::hand_eye::HandEye;
use crate::core::step::ControllerConfig;
use crate::cycle::safety::SafetyLimits;

mod checker;
pub mod data;
mod error;
mod file;
mod file_process;
mod validate;
mod validate_law;

pub use error::ConfigError;
pub use file::*;
pub use file_process::*;
pub use validate::MAX_REPORT_INTERVAL_MS;

// ---------------------------------------------------------------- validated

/// Real-time settings of the loop.
#[derive(Debug, Clone, PartialEq)]
pub struct RunConfig {
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// Loop period, ns.
    pub period_ns: u64,
    /// Core to pin the loop to.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority (1–99).
    pub fifo_priority: Option<i32>,
    /// mlockall before the loop.
    pub lock_memory: bool,
    /// Each command's `valid_until` is its send time plus this, ns.
    pub command_validity_ns: u64,
    /// How often the loop hands its histograms to the reporter, ns.
    pub report_interval_ns: u64,
    /// What starts a cycle.
    pub trigger: Trigger,
    /// Half-width of the busy-wait around the next expected frame, ns (0: off).
    pub spin_ns: u64,
    /// Notify `<commands>/sent` after each command.
    pub notify_commands: bool,
    /// PM QoS limit on CPU idle-state exit latency held while servod runs, µs.
    pub cpu_dma_latency_us: Option<u32>,
}

/// iceoryx2 service names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Services {
    /// Frames in.
    pub frames: String,
    /// Commands out.
    pub commands: String,
    /// Status out.
    pub status: String,
    /// Robot state in (the camera's measured pose).
    pub robot_state: String,
    /// The robot driver's health in (the limits it admits commands within).
    pub driver_health: String,
}

/// Frame-age compensation, validated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CompensationConfig {
    /// The mode as configured.
    pub mode: file_process::Compensation,
    /// The rules robot states are checked against.
    pub rules: crate::cycle::motion::MotionRules,
    /// A new frame's weight in the fused task state (`robot.frame_weight`); 1: no fusion.
    pub frame_weight: f64,
}

/// A validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// The cell's name in monitoring.
    pub cell: String,
    /// Image width and height, pixels.
    pub image_size: (u32, u32),
    /// What the control core needs.
    pub controller: ControllerConfig,
    /// The scheme as configured.
    pub scheme: Scheme,
    /// ‖e‖ below which the status is `converged`.
    pub converged_tolerance: f64,
    /// Watchdog and limits.
    pub safety: SafetyLimits,
    /// Loop settings.
    pub run: RunConfig,
    /// Service names.
    pub services: Services,
    /// ᶠT_c when configured: commands then carry the flange's twist (`screw_frame` 1).
    pub hand_eye: Option<HandEye>,
    /// Frame-age compensation.
    pub compensation: CompensationConfig,
    /// FNV-1a hash of the file's bytes, reported in Status.
    pub hash: u64,
}

/// Parses and validates RON text; `path` is used in messages.
pub fn parse(text: &str, path: &Path) -> Result<Config, ConfigError> {
    let raw = ConfigFile::from_ron(text, path)?;
    validate::validate(&raw, text, path)
}

/// Reads and validates a configuration file.
pub fn load(path: &Path) -> Result<Config, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text, path)
}

impl Config {
    /// The first setting that differs between this (running) configuration and `new` but
    /// cannot change while servod runs, by its key; `None` when `new` only changes what a
    /// reload applies (gains, visibility, limits, timeouts, compensation, tolerance).
    pub fn fixed_setting_changed(&self, new: &Config) -> Option<&'static str> {
        let (c, n) = (&self.controller, &new.controller);
        let mut live = *c;
        (live.gain, live.visibility) = (n.gain, n.visibility);
        let target = c.desired_px != n.desired_px
            || c.reference_point != n.reference_point
            || c.d_hat_star != n.d_hat_star
            || c.normal_star_prior != n.normal_star_prior
            || c.learn_normal_star != n.learn_normal_star
            || c.plane_points != n.plane_points;
        [
            (self.run != new.run, "run"),
            (self.services != new.services, "services"),
            (self.hand_eye != new.hand_eye, "robot.camera_in_flange"),
            (self.cell != new.cell, "cell"),
            (c.camera != n.camera || self.image_size != new.image_size, "camera"),
            (target, "target"),
            (live != *n, "law"),
        ]
        .into_iter()
        .find_map(|(changed, key)| changed.then_some(key))
    }
}

impl fmt::Display for Config {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let c = &self.controller;
        writeln!(
            f,
            "camera: fx={} fy={} skew={} cx={} cy={} size={}x{}",
            c.camera.fx, c.camera.fy, c.camera.skew, c.camera.cx, c.camera.cy, self.image_size.0, self.image_size.1
        )?;
        writeln!(
            f,
            "target: {} desired points, reference point {}, d*={} m, n* prior {:?}, n* learned: {}",
            c.desired_px.len,
            c.reference_point,
            c.d_hat_star,
            c.normal_star_prior.map(|v| (v.x, v.y, v.z)),
            c.learn_normal_star
        )?;
        writeln!(
            f,
            "law: {:?}, gain {:?}, visibility {:?}, converged below {}",
            self.scheme, c.gain, c.visibility, self.converged_tolerance
        )?;
        writeln!(f, "homography: {:?}", c.homography)?;
        writeln!(f, "safety: {:?}", self.safety)?;
        writeln!(f, "run: {:?}", self.run)?;
        writeln!(
            f,
            "services: frames={:?} commands={:?} status={:?} robot_state={:?} driver_health={:?}",
            self.services.frames,
            self.services.commands,
            self.services.status,
            self.services.robot_state,
            self.services.driver_health
        )?;
        writeln!(
            f,
            "compensation: {:?}, robot state fresh for {} ms",
            self.compensation.mode,
            self.compensation.rules.state_timeout_ns as f64 / 1e6
        )?;
        match &self.hand_eye {
            None => writeln!(f, "commands: the camera's twist (screw_frame 0)")?,
            Some(h) => writeln!(
                f,
                "commands: the flange's twist (screw_frame 1), camera in flange at t={:?} m",
                (h.translation.x, h.translation.y, h.translation.z)
            )?,
        }
        write!(f, "hash: {:016x}", self.hash)
    }
}

/// The shipped configuration, `deploy/servod.ron`: what tests start from and change.
pub mod shipped {
    use super::ConfigFile;

    /// Its text, comments and all.
    pub const TEXT: &str = include_str!("../../../deploy/servod.ron");

    /// Its typed form.
    pub fn file() -> ConfigFile {
        ConfigFile::from_ron(TEXT, std::path::Path::new("servod.ron")).expect("deploy/servod.ron parses")
    }
}

#[cfg(test)]
#[path = "config_tests.rs"]
mod tests;
