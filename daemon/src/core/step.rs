//! One control step from pixels to screw (DESIGN.md "One cycle", step 3), for the 2½D law
//! and for the 2D and 3D laws that share its inputs.

use nalgebra::{Matrix3, Vector3};

use super::control_law::{image_based, position_based, two_and_a_half_d};
pub use super::controller_config::{ControllerConfig, Law};
use super::decomposition::{candidates, select, DecompositionError, Selected};
use super::gain::Gain;
use super::homography::{estimate, HomographyError, HomographyFit};
use super::normal_learner::NormalLearner;
use super::normal_prior::NormalConstraint;
pub use super::normal_prior::{NormalPrior, PRIOR_DRIFT, RELEARN_AT_MOST};
use super::points::{PointSet, PointsError, MAX_POINTS};
use super::task_function::{task_state, TaskError, TaskState};
use super::virtual_plane::{estimate_plane, PlaneError, PlaneFit, Structure};
use super::visibility_gain::{Visibility, VisibilityFactors};
use super::Screw;

mod normal;
mod steady;
use steady::Steady;
pub use steady::{FULL_FIT_EVERY, STEADY_SETTLED, STEADY_SIGMAS};

/// Why a frame gave no command. Each variant is a distinct, countable reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum StepError {
    /// The current points cannot be used (non-finite, out of range, too few, no
    /// reference point).
    #[error("{0}")]
    Points(#[from] PointsError),
    /// Homography estimation failed.
    #[error("homography: {0}")]
    Homography(#[from] HomographyError),
    /// The virtual plane's homography (non-planar target) could not be estimated.
    #[error("virtual plane: {0}")]
    Plane(#[from] PlaneError),
    /// Decomposition failed.
    #[error("decomposition: {0}")]
    Decomposition(#[from] DecompositionError),
    /// The reconstruction puts the camera or the reference point behind π.
    #[error("task function: {0}")]
    Task(#[from] TaskError),
    /// The law produced a non-finite screw.
    #[error("the law produced a non-finite screw")]
    NonFiniteOutput,
}

/// The result of one step and the quantities behind it (for status, logs and tests).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    /// The unsaturated screw −λ L̂⁻¹ D e.
    pub screw: Screw,
    /// Task function e (eq. 19).
    pub task: TaskState,
    /// ‖e‖₂.
    pub e_norm: f64,
    /// λ used.
    pub lambda: f64,
    /// f_u, f_v, f_w of D (all 1 when D = I).
    pub factors: VisibilityFactors,
    /// Homography fit figures.
    pub fit: HomographyFit,
    /// The selected decomposition.
    pub selected: Selected,
    /// For a non-planar target: how the virtual plane's homography was obtained.
    pub plane: Option<PlaneFit>,
    /// The reference point used.
    pub reference_point: usize,
}

/// The control core with its only state: the previous n* (for continuity of the choice).
#[derive(Debug, Clone)]
pub struct Controller {
    cfg: ControllerConfig,
    desired_norm: PointSet,
    /// Scratch space for the current points in normalized coordinates.
    current_norm: PointSet,
    previous_n_star: Option<Vector3<f64>>,
    /// Non-planar target: the parallax structure learned so far.
    structure: Structure,
    /// The reference point in use (the configured one unless D's switch moved it).
    reference: usize,
    /// Evidence against the prior n* (a CUSUM of the fit's excess cost), see [`NormalPrior`].
    prior: NormalPrior,
    /// A planar target's n* learned over the run.
    learner: NormalLearner,
    /// Consecutive steps with D's f_u·f_v below [`SWITCH_BELOW`].
    damped_steps: u32,
    /// The last frame's fit with n* fixed (configured or learned), which the next frame's
    /// starts from.
    steady: Option<Steady>,
    /// Steady frames over the run (see [`FULL_FIT_EVERY`]).
    steady_frames: u64,
}

/// One frame's homography and the solution chosen from it.
struct Fitted {
    fit: HomographyFit,
    plane: Option<PlaneFit>,
    /// The points the solution was judged on.
    visibility_mask: u64,
    selected: Selected,
    /// The homography the task function is taken from (with n* fixed when it holds).
    h: Matrix3<f64>,
    /// The decomposition's homography (the unconstrained fit's).
    h_free: Matrix3<f64>,
}

/// D's reference switch: f_u·f_v below this for [`SWITCH_AFTER`] steps (1 s of a 25 Hz
/// camera) makes the point nearest the border the reference point, whose image the
/// translation then drives straight to its desired position, away from the border.
pub const SWITCH_BELOW: f64 = 0.05;
/// See [`SWITCH_BELOW`].
pub const SWITCH_AFTER: u32 = 25;

impl Controller {
    /// Prepares the constant parts (the desired points normalized once, eq. 4).
    pub fn new(cfg: ControllerConfig) -> Self {
        let mut desired_norm = PointSet::default();
        cfg.camera.normalize_set(&cfg.desired_px, &mut desired_norm);
        Self {
            desired_norm,
            current_norm: PointSet::default(),
            previous_n_star: None,
            structure: Structure::UNKNOWN,
            reference: cfg.reference_point,
            damped_steps: 0,
            prior: NormalPrior::default(),
            learner: NormalLearner::default(),
            steady: None,
            steady_frames: 0,
            cfg,
        }
    }

    /// The configuration in use.
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// Non-planar target: the structure learned so far.
    pub fn structure(&self) -> &Structure {
        &self.structure
    }

    /// The reference point in use: the configured one unless D's switch moved it.
    pub fn reference_point(&self) -> usize {
        self.reference
    }

    /// Replaces gains and limits that may change at run time (reload), keeping the geometry.
    pub fn set_gain(&mut self, gain: Gain, visibility: Option<Visibility>) {
        self.cfg.gain = gain;
        self.cfg.visibility = visibility;
    }

    /// Forgets the history (the previous n*).
    pub fn reset(&mut self) {
        self.previous_n_star = None;
        self.structure = Structure::UNKNOWN;
        self.reference = self.cfg.reference_point;
        self.damped_steps = 0;
        self.prior = NormalPrior::default();
        self.learner = NormalLearner::default();
        self.steady = None;
    }

    /// Where the n* that constrains the planar homography comes from, and the evidence
    /// against it.
    pub fn normal_prior(&self) -> NormalPrior {
        self.prior
    }

    /// Frames fitted from the last one's solution with n* fixed, without the full fit (see
    /// [`FULL_FIT_EVERY`]).
    pub fn steady_frames(&self) -> u64 {
        self.steady_frames
    }

    /// The n* learned so far (desired frame), whether or not it constrains the fit yet.
    pub fn learned_normal_star(&self) -> Option<Vector3<f64>> {
        self.learner.estimate()
    }

    /// The 2½D law (eq. 23 with D of eq. 52) on a task state other than a frame's own: the
    /// frame's, brought to now (propagation.rs), with the frame's D. `None` for the 2D and
    /// 3D laws, whose inputs are not a task state, or for a non-finite result.
    pub fn law_at(&self, task: &TaskState, factors: &VisibilityFactors) -> Option<Screw> {
        if self.cfg.law != Law::TwoAndAHalfD {
            return None;
        }
        let d = factors.diagonal();
        let unit = two_and_a_half_d(&task.e, task.m, task.rho1, self.cfg.d_hat_star, 1.0, &d);
        let screw = unit * self.cfg.gain.value(task.e.norm(), &unit);
        screw.iter().all(|v| v.is_finite()).then_some(screw)
    }

    /// One step from the current pixel points.
    pub fn step(&mut self, current_px: &PointSet) -> Result<StepOutput, StepError> {
        let k = self.reference;
        current_px.check(k)?;
        self.cfg.camera.normalize_set(current_px, &mut self.current_norm);
        let mut normal = self.normal_constraint();
        normal.learn_now = normal.learning && self.learner.takes_frame();
        let fitted = match self.steady_fit(current_px, &normal) {
            Some(f) => f,
            None => self.full_fit(current_px, &normal)?,
        };
        self.report_normal(&normal);
        let Fitted {
            fit,
            plane,
            visibility_mask,
            selected,
            h,
            h_free,
        } = fitted;
        // Eqs. (7)–(9), (14), (19).
        let m_ref = self.reference_image(&h, plane.is_some(), k)?;
        let task = task_state(&selected, m_ref, self.desired_norm.xy[k])?;
        self.previous_n_star = Some(selected.solution.n_star);
        let e_norm = task.e.norm();
        let factors = match &self.cfg.visibility {
            Some(v) => v.factors(current_px, task.rho1 * self.cfg.d_hat_star),
            None => VisibilityFactors::ONE,
        };
        self.watch_reference(&factors, current_px, visibility_mask);
        // Every law is linear in λ: its screw for λ = 1 (the camera's remaining motion), then
        // λ, which the braking schedule takes from that.
        let unit = self.unit_screw(&task, &factors, &selected, &h_free, plane.is_some())?;
        let lambda = self.cfg.gain.value(e_norm, &unit);
        let screw = unit * lambda;
        if !screw.iter().all(|v| v.is_finite()) {
            return Err(StepError::NonFiniteOutput);
        }
        Ok(StepOutput {
            screw,
            task,
            e_norm,
            lambda,
            factors,
            fit,
            selected,
            plane,
            reference_point: k,
        })
    }

    /// The frame's homography, its decomposition (eq. 6) and solution choice over the
    /// homography's inliers; with n* fixed where it holds.
    fn full_fit(&mut self, current_px: &PointSet, normal: &NormalConstraint) -> Result<Fitted, StepError> {
        let (fit, plane, visibility_mask) = self.homography(current_px)?;
        let h = self.cfg.camera.inverse_matrix() * fit.g * self.cfg.camera.matrix();
        let cands = candidates(&h)?;
        // A non-planar target's learned π tells the two solutions apart; else that n*.
        let prior = plane
            .filter(|p| !p.low_parallax)
            .and_then(|_| self.structure.normal_star())
            .or(normal.fixed);
        let mut selected = select(
            &cands,
            &self.desired_norm,
            &self.current_norm,
            visibility_mask,
            prior,
            self.previous_n_star,
        )?;
        self.prior.in_use = false;
        let mut h = cands.h;
        if let (None, false) = (self.cfg.plane_points, selected.pure_rotation) {
            if let Some(constrained) = self.fit_with_normal(current_px, &fit, normal, &mut selected) {
                h = constrained;
            }
        }
        self.steady = (self.prior.in_use && normal.fixed.is_some()).then_some(Steady {
            r: selected.solution.r,
            t_over_d: selected.solution.t_over_d,
            before: self.steady.map(|s| (s.r, s.t_over_d)),
            inliers: fit.inliers,
            valid: current_px.valid,
            since_full: 0,
        });
        Ok(Fitted {
            fit,
            plane,
            visibility_mask,
            selected,
            h,
            h_free: cands.h,
        })
    }

    /// G (eq. 5 numerator) from pixels: of the target's plane, or of the virtual plane
    /// through three points (Section IV-A). Returns the fit, the virtual plane's details,
    /// and the points the solution choice judges visibility on.
    fn homography(&mut self, current_px: &PointSet) -> Result<(HomographyFit, Option<PlaneFit>, u64), StepError> {
        let cfg = &self.cfg;
        let Some(pp) = cfg.plane_points else {
            let fit = estimate(&cfg.desired_px, current_px, &cfg.homography)?;
            return Ok((fit, None, fit.inliers));
        };
        let p = estimate_plane(
            &cfg.desired_px,
            current_px,
            pp,
            &cfg.camera,
            cfg.min_parallax_px,
            &cfg.homography,
            &mut self.structure,
        )?;
        let fit = HomographyFit {
            g: p.g,
            rms_px: p.residual_px,
            conditioning: f64::NAN,
            inliers: current_px.valid,
            iterations: 0,
        };
        Ok((fit, Some(p), pp.iter().fold(0u64, |m, &i| m | 1 << i)))
    }

    /// The reference point's current image m (normalized).
    ///
    /// Planar target: taken from the fitted homography, H m*: every point lies on π, so this
    /// is its least-squares position, consistent with the R, t/d*, n* the screw is formed
    /// from. (The measured point, as ViSP's computeDisplacement path takes it, gives the same
    /// screw noise within 1 %: tests/tests/screw_formulas.rs; so do ρ₂ = (H m*)_z and eq. 9's
    /// r n*ᵀm*/nᵀm, which are equal for a Euclidean H and m = H m*.) A virtual plane's
    /// homography may be the all-points fit (nothing learned yet), which does not map the
    /// reference point exactly, so there the measurement is used.
    fn reference_image(
        &self,
        h: &nalgebra::Matrix3<f64>,
        virtual_plane: bool,
        k: usize,
    ) -> Result<nalgebra::Vector2<f64>, StepError> {
        if virtual_plane {
            return Ok(self.current_norm.xy[k]);
        }
        let m_fit = h * self.desired_norm.homogeneous(k); // sign fixed by det H > 0
        if !(m_fit.z > 0.0) {
            return Err(StepError::Task(TaskError::BehindPlane));
        }
        Ok(nalgebra::Vector2::new(m_fit.x / m_fit.z, m_fit.y / m_fit.z))
    }

    /// D's reference switch: after [`SWITCH_AFTER`] damped steps the point nearest the border
    /// becomes the reference point, from the next frame on.
    fn watch_reference(&mut self, factors: &VisibilityFactors, current_px: &PointSet, visibility_mask: u64) {
        let Some(v) = self.cfg.visibility.as_ref().filter(|v| v.switch_reference) else {
            return;
        };
        self.damped_steps = if factors.f_u * factors.f_v < SWITCH_BELOW {
            self.damped_steps + 1
        } else {
            0
        };
        if self.damped_steps >= SWITCH_AFTER {
            // Candidates: points of π (any inlier of a planar target, the three plane
            // points of a non-planar one).
            let candidates = match self.cfg.plane_points {
                Some(pp) => pp.iter().fold(0u64, |m, &i| m | 1 << i),
                None => visibility_mask,
            };
            if let Some(c) = v.critical_point(current_px, candidates) {
                self.reference = c;
            }
            self.damped_steps = 0;
        }
    }

    /// The configured law's screw for λ = 1.
    fn unit_screw(
        &self,
        task: &TaskState,
        factors: &VisibilityFactors,
        selected: &Selected,
        h: &nalgebra::Matrix3<f64>,
        virtual_plane: bool,
    ) -> Result<Screw, StepError> {
        let cfg = &self.cfg;
        Ok(match cfg.law {
            Law::TwoAndAHalfD => two_and_a_half_d(&task.e, task.m, task.rho1, cfg.d_hat_star, 1.0, &factors.diagonal()),
            Law::PositionBased => {
                position_based(&selected.solution.r, &selected.solution.t_over_d, cfg.d_hat_star, 1.0)
            }
            Law::ImageBased(interaction) => {
                let s = &selected.solution;
                let normal = s.r * s.n_star;
                let current = &self.current_norm;
                let mut depth = [0.0; MAX_POINTS];
                for i in current.valid_indices() {
                    depth[i] = match self.structure.beta(i).filter(|_| virtual_plane) {
                        // Off π (non-planar target, β learned): Z*ᵢ = d̂*/(n*ᵀm*ᵢ + βᵢ) from the
                        // definition of β, and Zᵢ/Z*ᵢ = (H m*ᵢ + βᵢ t/d*)_z from m ∝ H m* + β t/d*.
                        Some(beta) => {
                            let ms = self.desired_norm.homogeneous(i);
                            let z_star = cfg.d_hat_star / (s.n_star.dot(&ms) + beta);
                            z_star * (h * ms + s.t_over_d * beta).z
                        }
                        // Ẑᵢ = ρ₁ᵢ d̂* with ρ₁ᵢ = r / nᵀmᵢ (eq. 8 applied to point i).
                        None => selected.r / normal.dot(&current.homogeneous(i)) * cfg.d_hat_star,
                    };
                }
                image_based(current, &self.desired_norm, interaction, &depth, cfg.d_hat_star, 1.0)
                    .ok_or(StepError::NonFiniteOutput)?
            }
        })
    }
}
