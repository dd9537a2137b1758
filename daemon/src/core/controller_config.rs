//! What the control step needs from the configuration: the law, the camera, the goal, the
//! estimators' tuning.

use nalgebra::Vector3;

use super::camera::Intrinsics;
use super::control_law::Interaction;
use super::gain::Gain;
use super::homography::HomographyOptions;
use super::points::PointSet;
use super::visibility_gain::Visibility;

/// Which law turns the measurements into a screw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Law {
    /// 2½D visual servoing, eq. (23) / (52).
    TwoAndAHalfD,
    /// 2D (image-based) servoing, Section III.
    ImageBased(Interaction),
    /// 3D (position-based) servoing on the homography's R and t/d*.
    PositionBased,
}

/// Everything the step needs from the configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig {
    /// Â.
    pub camera: Intrinsics,
    /// Desired image points p*, pixels.
    pub desired_px: PointSet,
    /// Index of the reference point (on π).
    pub reference_point: usize,
    /// d̂*, metres.
    pub d_hat_star: f64,
    /// Optional prior on n* (unit, desired frame).
    pub normal_star_prior: Option<Vector3<f64>>,
    /// Planar target without a prior (or with a refuted one): learn n* over the run
    /// (normal_learner.rs) and constrain the fit with it once it is known.
    pub learn_normal_star: bool,
    /// λ schedule.
    pub gain: Gain,
    /// D of eq. (53), or `None` for D = I.
    pub visibility: Option<Visibility>,
    /// Homography estimator tuning.
    pub homography: HomographyOptions,
    /// Non-planar target: the three desired points defining the virtual plane π.
    pub plane_points: Option<[usize; 3]>,
    /// Non-planar target: the noise floor, px. The structure is learned from frames whose
    /// all-points homography leaves more than this RMS, and refuted when it leaves more on
    /// later frames; before anything is learned and below this, one homography for all
    /// points is used.
    pub min_parallax_px: f64,
    /// The law.
    pub law: Law,
}
