//! Each frame fused with the earlier ones brought to its capture by the robot's measured
//! motion (core/fusion.rs is the mean; this is when and with what weight), and d* in metres
//! as the frames' motion shows it ([`DepthScale`]), which scales that motion.

use crate::core::fusion::fuse;
use crate::core::propagation::propagate;
use crate::core::task_function::TaskState;
use crate::core::{Controller, Screw, StepOutput};
use crate::cycle::depth_scale::DepthScale;
use crate::cycle::motion::{CameraMotion, MotionSource};

/// What the fusion did with the last frame, and what it knows of d* (for Status).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusionState {
    /// The last frame's share of the task state it steered with (1: it steered alone).
    pub weight: f64,
    /// d* in metres as the frames' motion shows it (0 until it has).
    pub d_star_m: f64,
    /// That d*'s relative 1-σ uncertainty (0.5 until shown).
    pub d_star_relative: f64,
}

impl FusionState {
    /// Before any frame.
    pub const ALONE: Self = Self {
        weight: 1.0,
        d_star_m: 0.0,
        d_star_relative: 0.5,
    };
}

/// The fusion's memory between frames.
#[derive(Debug, Clone)]
pub struct FrameFusion {
    /// `robot.frame_weight`: a new frame's least share of the fused task state.
    frame_weight: f64,
    /// The fused task state of the last frame used, its capture stamp and reference point,
    /// and its error variance (units of d*²).
    fused: Option<(TaskState, u64, usize, f64)>,
    /// That frame's own task state.
    measured: Option<TaskState>,
    depth: DepthScale,
    state: FusionState,
}

impl FrameFusion {
    /// No frame yet; `frame_weight` 1 turns fusion off.
    pub fn new(frame_weight: f64) -> Self {
        Self {
            frame_weight,
            fused: None,
            measured: None,
            depth: DepthScale::default(),
            state: FusionState::ALONE,
        }
    }

    /// A reloaded `robot.frame_weight`; the next frame starts a new fusion.
    pub fn set_frame_weight(&mut self, frame_weight: f64) {
        self.frame_weight = frame_weight;
        self.fused = None;
    }

    /// The next frame starts a new fusion (a frozen or failed frame broke the chain).
    pub fn forget(&mut self) {
        self.fused = None;
        self.state.weight = 1.0;
    }

    /// The last frame's weight and d* as known.
    pub fn state(&self) -> FusionState {
        self.state
    }

    /// d* to scale a measured translation with, where the run has shown it.
    pub fn d_star(&self, d_hat_star: f64) -> f64 {
        match self.depth.scale(d_hat_star) {
            (d, r) if r < 0.5 => d,
            _ => d_hat_star,
        }
    }

    /// The frame's task state fused with the earlier frames' brought to its capture (`out`
    /// then carries the fused state) and the screw of the fused state. `None` (the frame
    /// steers alone, and starts the next fusion) when `enabled` is false or the frame weight
    /// is 1, for a first frame, after a gap longer than `timeout_ns` or a change of
    /// reference point, where no robot state measured the motion between the two captures
    /// (commanded screws are not evidence of where the camera went), and until the frames'
    /// motion has shown d*.
    pub fn fuse(
        &mut self,
        out: &mut StepOutput,
        stamp_ns: u64,
        controller: &Controller,
        motion: &CameraMotion,
        timeout_ns: u64,
        enabled: bool,
    ) -> Option<Screw> {
        self.state.weight = 1.0;
        let (earlier, earlier_measured) = (self.fused.take(), self.measured.replace(out.task));
        if self.frame_weight >= 1.0 || !enabled {
            return None;
        }
        // The frame's noise in P (units of d*): its transfer RMS through the focal length,
        // at the reference point's depth; 0.1 px at least (four points fit exactly).
        let fx = controller.config().camera.fx;
        let sigma2 = (out.fit.rms_px.max(0.1) / fx * out.task.rho1).powi(2);
        self.fused = Some((out.task, stamp_ns, out.reference_point, sigma2));
        let (task, t, k, variance) = earlier?;
        if k != out.reference_point || stamp_ns <= t || stamp_ns - t > timeout_ns {
            return None;
        }
        let (d, source) = motion.displacement(t, stamp_ns)?;
        if source != MotionSource::RobotState {
            return None;
        }
        if let Some(m) = earlier_measured {
            self.depth.observe(&m, &out.task, &d, sigma2.sqrt());
        }
        // A scalar Kalman filter on P: the prediction's variance grows by what the scale's
        // uncertainty makes of the translation, so a moving camera trusts the new frame and
        // one at rest averages, down to `robot.frame_weight`.
        let (d_star, relative) = self.depth.scale(controller.config().d_hat_star);
        if relative < 0.5 {
            (self.state.d_star_m, self.state.d_star_relative) = (d_star, relative);
        }
        let predicted = propagate(&task, &d, d_star).ok()?;
        let mut p = variance + (d.translation.vector.norm() / d_star * relative).powi(2);
        // A frame whose reference point's image disagrees with the prediction beyond the
        // variances (χ² of 2 dof at 99 %; the image, whose noise σ is) shows a model error
        // they do not hold (the intrinsics, the hand-eye transform, the robot's state): its
        // disagreement is taken for the prediction's error.
        let nu2 = (out.task.m - predicted.m).norm_squared() * out.task.rho1.powi(2);
        if nu2 > 9.21 * (p + sigma2) {
            p = p.max(nu2 / 2.0);
        }
        let w = (p / (p + sigma2)).max(self.frame_weight);
        let fused = fuse(&predicted, &out.task, w)?;
        let screw = controller.law_at(&fused, &out.factors)?;
        out.task = fused;
        out.e_norm = fused.e.norm();
        let variance = (1.0 - w).powi(2) * p + w * w * sigma2;
        self.fused = Some((fused, stamp_ns, out.reference_point, variance));
        self.state.weight = w;
        Some(screw)
    }
}
