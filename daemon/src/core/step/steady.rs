//! A step's steady path: with an n* in use and the same points as the last full fit, the
//! frame is fitted with n* fixed from the last frames' (R, t/d*) alone, without the 8-dof
//! fit and its decomposition; the full fit runs again every [`FULL_FIT_EVERY`] frames.

use nalgebra::{Matrix3, Vector3};

use super::{Controller, Fitted};
use crate::core::decomposition::{Choice, Selected, Solution};
use crate::core::fixed_normal::{FixedNormal, FIXED_NORMAL_ITERATIONS};
use crate::core::homography::HomographyFit;
use crate::core::normal_learner::tangent_basis;
use crate::core::normal_prior::{NormalConstraint, PRIOR_DRIFT};
use crate::core::points::PointSet;

/// With an n* in use (configured, or learned and known within
/// [`USE_BELOW_RAD`](crate::core::normal_learner::USE_BELOW_RAD)), a frame
/// with the same points as the last full fit's is fitted with n* fixed from the last frames'
/// (R, t/d*) alone, without the 8-dof fit and its decomposition (a steady frame); every this
/// many frames the full fit runs again: the 8-dof fit that finds outliers, pools the
/// tracker's noise and judges n*. While evidence against n* stands, a steady frame judges it
/// by the score test and hands the frames that add to the evidence to the full fit
/// (normal_prior.rs).
pub const FULL_FIT_EVERY: u32 = 16;

/// A steady frame is accepted when the fit's cost (px²) is within the χ²(2N − 6) mean at the
/// pooled noise plus this many of its standard deviations; else the full fit runs on the
/// frame (an outlier, a target moved, an n* that stops fitting: the evidence is the full
/// fit's to judge).
pub const STEADY_SIGMAS: f64 = 2.0;

/// A steady frame's fit starts from the last frame's solution moved on by the last frame's
/// motion, and takes its second Gauss–Newton step only when the first moved it by more than
/// this (radians and units of t/d*: the motion changed). At 0.5 px the noise alone moves it
/// by 1e-2 to 5e-2 (8 points; t/d* along the depth is the least observed): at 5e-3 nearly
/// every steady frame took two steps (153 062 of 156 187 in the bench's frames), at 5e-2 one
/// in 25, and the steady frames stayed as accurate (×1.003 of the full fit's screw error
/// against ×0.997, tests/tests/fixed_normal.rs). Exact data moving smoothly: the moved-on
/// start is within about 1e-4, and one step lands on the fit.
pub const STEADY_SETTLED: f64 = 5e-2;

/// An n* in use (configured or learned): the last frame's (R, t/d*) and the one's before, and
/// the points of the last full fit.
#[derive(Debug, Clone, Copy)]
pub(super) struct Steady {
    pub(super) r: Matrix3<f64>,
    pub(super) t_over_d: Vector3<f64>,
    pub(super) before: Option<(Matrix3<f64>, Vector3<f64>)>,
    /// The last full fit's inliers, and the points valid in its frame.
    pub(super) inliers: u64,
    pub(super) valid: u64,
    /// Frames fitted from the last one's (R, t/d*) since the last full fit.
    pub(super) since_full: u32,
}

impl Controller {
    /// A steady frame (see [`FULL_FIT_EVERY`]): the fit with the n* in use fixed (a learned
    /// one goes on learning from it), from the last frame's (R, t/d*), over the last full
    /// fit's inliers. None when the frame needs the full fit.
    pub(super) fn steady_fit(&mut self, current_px: &PointSet, normal: &NormalConstraint) -> Option<Fitted> {
        let n_star = normal.fixed?;
        let last = self
            .steady
            .filter(|s| self.prior.in_use && s.since_full + 1 < FULL_FIT_EVERY && s.valid == current_px.valid)?;
        let variance = self.prior.noise_variance()?;
        let problem = FixedNormal {
            camera: &self.cfg.camera,
            desired: &self.desired_norm,
            current_px,
            mask: last.inliers,
            n_star,
        };
        // From the last two frames' solutions moved on by their motion (the camera moves
        // smoothly from frame to frame): R_last R_beforeᵀ R_last, brought back onto the
        // rotations by one Newton step of the polar decomposition, M (3I − MᵀM) / 2. Without it
        // the product doubles its factors' rounding off the rotations at each frame (1e-15 to
        // 1e-3 in a 30 s run), and the fit with n* fixed then fits a sheared R.
        let (r0, t0) = match last.before {
            Some((r, t)) => {
                let m = last.r * r.transpose() * last.r;
                (
                    m * (Matrix3::identity() * 1.5 - m.transpose() * m * 0.5),
                    2.0 * last.t_over_d - t,
                )
            }
            None => (last.r, last.t_over_d),
        };
        // While one frame's allowance of evidence against n* stands (normal_prior.rs), every
        // frame is judged: a steady one by the score test, from what it says of n* (in any
        // coordinates of n*). One that would also teach a learned n* is fitted in full: the
        // learned-normal study's 1 px ring lost 1 % of its accuracy with such frames steady.
        let judging = self.prior.evidence >= PRIOR_DRIFT;
        if judging && normal.learn_now {
            return None;
        }
        // A learned n* in use goes on learning from the frames, from the fit's first pass.
        let learning = if normal.learn_now { self.learner.tangent() } else { None };
        let tangent = learning.or_else(|| judging.then(|| tangent_basis(&n_star)));
        let (f, informed) =
            problem.fit_informed(&r0, &t0, FIXED_NORMAL_ITERATIONS, STEADY_SETTLED, tangent.as_ref())?;
        let n = (last.inliers & current_px.valid & self.desired_norm.valid).count_ones() as f64;
        let dof = 2.0 * n - 6.0;
        if !(f.cost_px2 <= variance * (dof + STEADY_SIGMAS * (2.0 * dof).sqrt())) {
            return None;
        }
        if judging && !self.prior.weigh_steady(informed.as_ref()?) {
            return None;
        }
        if learning.is_some() {
            self.learner.learn(&problem, &f.r, &f.t_over_d, Some(f), informed);
        }
        let h = f.h(&n_star);
        self.steady = Some(Steady {
            r: f.r,
            t_over_d: f.t_over_d,
            before: Some((last.r, last.t_over_d)),
            since_full: last.since_full + 1,
            ..last
        });
        self.steady_frames += 1;
        let camera = &self.cfg.camera;
        Some(Fitted {
            fit: HomographyFit {
                g: camera.matrix() * h * camera.inverse_matrix(), // at H's own scale
                rms_px: (f.cost_px2 / n).sqrt(),
                conditioning: f64::NAN,
                inliers: last.inliers,
                iterations: f.iterations,
            },
            plane: None,
            visibility_mask: last.inliers,
            selected: Selected {
                solution: Solution {
                    r: f.r,
                    t_over_d: f.t_over_d,
                    n_star,
                },
                r: h.determinant(), // eq. (7)
                admissible: 1,
                choice: Choice::Prior,
                pure_rotation: false,
            },
            h,
            h_free: h,
        })
    }
}
