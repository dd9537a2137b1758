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

#[cfg(test)]
mod tests {
    use super::*;

    /// The task state of a reference point at `p` (camera frame, m) seen with d* = `d_star`.
    fn task_at(p: nalgebra::Vector3<f64>, d_star: f64) -> TaskState {
        TaskState {
            e: nalgebra::Vector6::zeros(),
            m: nalgebra::Vector2::new(p.x / p.z, p.y / p.z),
            r: 1.0,
            rho1: p.z / d_star,
            rho2: 1.0,
            normal: nalgebra::Vector3::z(),
        }
    }

    #[test]
    fn the_depth_scale_is_the_d_star_that_the_points_motion_shows() {
        let d_star = 0.63;
        let mut depth = DepthScale::default();
        assert_eq!(depth.d_star(0.5), None, "no motion seen yet");
        let mut p = nalgebra::Vector3::new(0.05, -0.02, 0.7);
        for k in 0..5 {
            // The camera moves by `motion` (its later pose in the earlier frame).
            let motion = nalgebra::Isometry3::new(
                nalgebra::Vector3::new(0.004 * k as f64, -0.003, 0.006),
                nalgebra::Vector3::new(0.01, -0.02 * k as f64, 0.015),
            );
            let later = motion.inverse_transform_point(&p.into()).coords;
            depth.observe(&task_at(p, d_star), &task_at(later, d_star), &motion, 1e-3);
            p = later;
        }
        let (d, relative) = depth.scale(0.5);
        assert!((d - d_star).abs() < 1e-12, "{d}");
        assert!((0.05..0.5).contains(&relative), "{relative}");
        // A scale beyond a factor of two of d̂* is not believed.
        assert_eq!(depth.d_star(0.3), None);
        // Motion below a millimetre says nothing.
        let mut still = DepthScale::default();
        let tiny = nalgebra::Isometry3::translation(2e-4, 0.0, 0.0);
        let later = tiny.inverse_transform_point(&p.into()).coords;
        still.observe(&task_at(p, d_star), &task_at(later, d_star), &tiny, 1e-3);
        assert_eq!(still.d_star(0.5), None);
    }
}
