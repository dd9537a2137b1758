//! A step's n*: which one is held fixed in a planar fit (configured until refuted, else
//! learned once known well enough), the fit with it fixed that judges it (fixed_normal.rs,
//! normal_prior.rs), and the learner fed from each frame (normal_learner.rs).

use super::Controller;
use crate::core::decomposition::{Selected, Solution};
use crate::core::fixed_normal::{FixedNormal, CONVERGED_STEP, FIXED_NORMAL_ITERATIONS};
use crate::core::homography::HomographyFit;
use crate::core::normal_learner::{NormalLearner, USE_BELOW_RAD};
use crate::core::normal_prior::{NormalConstraint, RELEARN_AT_MOST};
use crate::core::points::PointSet;

impl Controller {
    /// The n* held fixed in a planar fit: the configured one until refuted, else the learned
    /// one once it is known well enough.
    pub(super) fn normal_constraint(&self) -> NormalConstraint {
        let cfg = &self.cfg;
        let configured = cfg.normal_star_prior.filter(|_| !self.prior.refuted);
        let learning = cfg.plane_points.is_none()
            && configured.is_none()
            && cfg.learn_normal_star
            && self.prior.relearned < RELEARN_AT_MOST;
        let variance = self.prior.noise_variance();
        let sigma = variance.map_or(f64::INFINITY, |v| self.learner.sigma_rad(v));
        let learned = self.learner.estimate().filter(|_| learning && sigma < USE_BELOW_RAD);
        NormalConstraint {
            configured,
            learning,
            learn_now: false,
            learned,
            fixed: configured.or(learned),
            variance,
        }
    }

    /// A planar target's n* is a constant of the run: given it, fit R and t/d* only
    /// (fixed_normal.rs), seeded from the decomposition the prior selected, and judge the
    /// n* by that fit; then let the learner learn from the frame. Returns the constrained
    /// homography, with `selected` updated, when the n* holds.
    pub(super) fn fit_with_normal(
        &mut self,
        current_px: &PointSet,
        fit: &HomographyFit,
        normal: &NormalConstraint,
        selected: &mut Selected,
    ) -> Option<nalgebra::Matrix3<f64>> {
        self.prior.observe_noise(fit.rms_px, fit.inliers.count_ones());
        let problem = |n_star| FixedNormal {
            camera: &self.cfg.camera,
            desired: &self.desired_norm,
            current_px,
            mask: fit.inliers,
            n_star,
        };
        let seed = selected.solution;
        let mut constrained = None;
        let mut fitted = None;
        if let Some(n_star) = normal.fixed {
            // A learned n* in use: what the frame says of it from the fit's own first pass.
            let learn_here = normal.learn_now && normal.learned.is_some();
            let tangent = if learn_here { self.learner.tangent() } else { None };
            let (s_r, s_t) = (&seed.r, &seed.t_over_d);
            let informed =
                problem(n_star).fit_informed(s_r, s_t, FIXED_NORMAL_ITERATIONS, CONVERGED_STEP, tangent.as_ref());
            if let Some((f, information)) = informed {
                fitted = Some((n_star, f, information));
                if !self.prior.judge(f.cost_px2, fit.rms_px, fit.inliers.count_ones()) {
                    let h = f.h(&n_star);
                    selected.solution = Solution {
                        r: f.r,
                        t_over_d: f.t_over_d,
                        n_star,
                    };
                    selected.r = h.determinant(); // eq. (7): d/d* = det(R + t n*ᵀ)
                    self.prior.in_use = true;
                    constrained = Some(h);
                } else if normal.learned.is_some() {
                    // The learned n* stopped fitting: forget it and learn again.
                    self.learner = NormalLearner::default();
                    (self.prior.evidence, fitted) = (0.0, None);
                    self.prior.relearned += 1;
                } else {
                    self.prior.refuted = true;
                }
            }
        }
        if normal.learn_now {
            self.learner.start_at(&seed.n_star, &seed.t_over_d);
            if let Some(n_star) = self.learner.estimate() {
                // The fit at the learner's estimate: the one above when that is in use.
                let (first, information) = match fitted.filter(|(n, _, _)| *n == n_star) {
                    Some((_, f, information)) => (Some(f), information),
                    None => (None, None),
                };
                self.learner
                    .learn(&problem(n_star), &seed.r, &seed.t_over_d, first, information);
            }
        }
        constrained
    }

    /// Where n* comes from and how well it is known, for Status.
    pub(super) fn report_normal(&mut self, normal: &NormalConstraint) {
        self.prior.learning = normal.learning;
        self.prior.learned_frames = self.learner.frames;
        self.prior.sigma_rad = match (normal.configured, normal.learning) {
            (Some(_), _) => 0.0,
            (None, true) => normal.variance.map_or(f64::INFINITY, |v| self.learner.sigma_rad(v)),
            (None, false) => f64::INFINITY,
        };
    }
}
