//! The configuration file as written (DESIGN.md, "Configuration"): serde types that refuse
//! unknown keys, close to the file, with the file's defaults. Every place that makes a
//! configuration builds one of these and serialises it ([`ConfigFile::to_ron`]), so a
//! change of the format cannot leave a text template silently behind; validation into
//! typed units is [`super::parse`]'s job.
#![allow(missing_docs)] // the fields are the file's keys, documented in DESIGN.md and deploy/servod.ron

use serde::{Deserialize, Serialize};

use super::file_process::{RobotSection, RunSection, SafetySection, ServicesSection};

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
        /// The lag the braking curve keeps a reserve for, s (0 if absent): how long the arm
        /// takes to reach a new acceleration (its acceleration over its jerk limit).
        #[serde(default)]
        lag_s: f64,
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
    #[serde(default = "default_visibility_m")]
    pub m: f64,
    #[serde(default = "default_visibility_n")]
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
            m: default_visibility_m(),
            n: default_visibility_n(),
            switch_reference: false,
        }
    }
}

/// m of eq. (54) by default.
fn default_visibility_m() -> f64 {
    1.0
}

/// n of eq. (54) by default: with n = 1 the gains fall so early that D stalls the servo
/// (docs/paper.md).
fn default_visibility_n() -> f64 {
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
