//! d* in metres as a run's frames and the robot's measured motion show it: the scale the
//! frame fusion's prediction needs (pipeline.rs, core/fusion.rs).

use crate::core::task_function::TaskState;

/// d* in metres, from pairs of frames and the robot's measured translation between their
/// captures: the reference point P = ρ₁ (x, y, 1) (units of d*, eq. 8) of the earlier frame
/// moves to R_mᵀ (P − t_m / d*) in the later one, so with a = R_mᵀ t_m (m) and
/// b = R_mᵀ P − P' (units of d*), b = a / d*: least squares over the run. d̂* (the
/// configuration's) can be tens of percent off, which is harmless to the law (eq. 22) but
/// not to a fusion whose prediction it scales.
#[derive(Debug, Clone, Copy, Default)]
pub struct DepthScale {
    aa: f64,
    ab: f64,
    /// The last frame's noise in P, units of d*.
    sigma: f64,
}

impl DepthScale {
    /// Translations below this between two captures carry no scale, m.
    const MIN_TRANSLATION_M: f64 = 1e-3;

    /// Takes in one pair of frames (their own task states) and the motion between their
    /// captures; `sigma` is the later frame's noise in P (units of d*).
    pub fn observe(&mut self, earlier: &TaskState, later: &TaskState, motion: &nalgebra::Isometry3<f64>, sigma: f64) {
        self.sigma = sigma;
        let t = motion.translation.vector;
        if t.norm() < Self::MIN_TRANSLATION_M {
            return;
        }
        let point = |s: &TaskState| nalgebra::Vector3::new(s.m.x, s.m.y, 1.0) * s.rho1;
        let r_inv = motion.rotation.inverse();
        let (a, b) = (r_inv * t, r_inv * point(earlier) - point(later));
        if a.iter().chain(b.iter()).all(|v| v.is_finite()) {
            self.aa += a.norm_squared();
            self.ab += a.dot(&b);
        }
    }

    /// d* (m) once some motion was seen, if within a factor of two of `d_hat_star` (a
    /// larger disagreement is a wrong hand-eye transform or robot state, not a scale).
    pub fn d_star(&self, d_hat_star: f64) -> Option<f64> {
        let d = self.aa / self.ab;
        (self.aa > 0.0 && d > 0.5 * d_hat_star && d < 2.0 * d_hat_star).then_some(d)
    }

    /// The scale to predict with and its relative uncertainty, for the last frame's noise:
    /// the estimate's own (σ d* / √Σ|a|²), never below 5 % (what a hand-eye
    /// transform 3° off does to a translation); d̂* at 50 % before the estimate.
    pub fn scale(&self, d_hat_star: f64) -> (f64, f64) {
        match self.d_star(d_hat_star) {
            Some(d) => (d, (self.sigma * d / self.aa.sqrt()).clamp(0.05, 0.5)),
            None => (d_hat_star, 0.5),
        }
    }
}
