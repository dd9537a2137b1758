//! The gain λ of eqs. (22)/(52): constant, adaptive as in the paper's Section VI-B.3
//! ("λ is automatically increased when the error decreases"), or braking: as fast as the
//! camera may go and still stop at the goal within a deceleration bound.

use super::Screw;

/// Gain schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Gain {
    /// λ constant.
    Constant(f64),
    /// λ(x) = (λ₀ − λ∞)·exp(−λ'₀·x / (λ₀ − λ∞)) + λ∞, with x = ‖e‖₂ of eq. (19)
    /// (the form of ViSP's vpAdaptiveGain): λ(0) = λ₀, λ(∞) = λ∞, slope −λ'₀ at 0.
    Adaptive {
        /// λ₀ = λ(0).
        at_zero: f64,
        /// λ∞.
        at_infinity: f64,
        /// λ'₀, the magnitude of the slope at 0.
        slope_at_zero: f64,
    },
    /// λ = min(λ_v, λ_ω), λ = s(x)/x for x = ‖u_v‖ and ‖u_ω‖, u the law's screw for λ = 1.
    /// With ė = −λe, u is the camera's whole remaining motion (∫λu dt = u whatever the
    /// schedule), so s(x) is the commanded speed at x still to go:
    /// s = λ_goal·x below x_c = a/λ_goal², where the exponential end decelerates by
    /// λ_goal²·x ≤ a, and s = √(2ax − (a/λ_goal)²) above, the braking curve of the constant
    /// deceleration a that meets that line with the same slope. Far from the goal the screw
    /// is large and the velocity limits (safety.rs) cut it, so the camera moves at those
    /// limits; then it decelerates at most at a_v and a_ω, and lands without overshoot.
    Braking {
        /// λ_goal, the gain near the goal.
        at_goal: f64,
        /// a_v, m/s².
        decel_linear: f64,
        /// a_ω, rad/s².
        decel_angular: f64,
    },
}

impl Gain {
    /// λ for the error norm `x = ‖e‖₂` and the law's screw `unit` for λ = 1.
    #[inline]
    pub fn value(&self, x: f64, unit: &Screw) -> f64 {
        match *self {
            Gain::Constant(l) => l,
            Gain::Braking {
                at_goal,
                decel_linear,
                decel_angular,
            } => {
                let braking = |a: f64, x: f64| match x > a / (at_goal * at_goal) {
                    true => (2.0 * a * x - (a / at_goal).powi(2)).sqrt() / x,
                    false => at_goal,
                };
                at_goal
                    .min(braking(decel_linear, unit.fixed_rows::<3>(0).norm()))
                    .min(braking(decel_angular, unit.fixed_rows::<3>(3).norm()))
            }
            Gain::Adaptive {
                at_zero,
                at_infinity,
                slope_at_zero,
            } => {
                let span = at_zero - at_infinity;
                if span.abs() < 1e-300 {
                    return at_zero;
                }
                span * (-slope_at_zero * x / span).exp() + at_infinity
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adaptive_gain_hits_its_three_defining_values() {
        let g = Gain::Adaptive {
            at_zero: 4.0,
            at_infinity: 0.4,
            slope_at_zero: 30.0,
        };
        let u = Screw::zeros();
        assert!((g.value(0.0, &u) - 4.0).abs() < 1e-15);
        assert!((g.value(1e6, &u) - 0.4).abs() < 1e-15);
        let h = 1e-7;
        let slope = (g.value(h, &u) - g.value(0.0, &u)) / h;
        assert!((slope + 30.0).abs() < 1e-3, "{slope}");
    }

    /// Integrates ė = −λe (u = −e: the remaining motion) with the braking λ and a speed
    /// limit: the speed is at the limit while far, then falls at the deceleration bound,
    /// and the remaining distance never changes sign (no overshoot).
    #[test]
    fn the_braking_gain_moves_at_the_limit_then_decelerates_at_its_bound_to_the_goal() {
        let g = Gain::Braking {
            at_goal: 10.0,
            decel_linear: 2.0,
            decel_angular: 6.0,
        };
        let (v_max, dt) = (0.25, 1e-5);
        let mut x = 0.5f64; // metres to go, along one axis
        let (mut previous_speed, mut t, mut worst_decel, mut at_limit) = (v_max, 0.0, 0.0f64, 0.0);
        while x > 1e-6 && t < 10.0 {
            let u = Screw::new(x, 0.0, 0.0, 0.0, 0.0, 0.0);
            let speed = (g.value(0.0, &u) * x).min(v_max);
            if speed >= v_max {
                at_limit += dt;
            } else {
                worst_decel = worst_decel.max((previous_speed - speed) / dt);
            }
            previous_speed = speed;
            x -= speed * dt;
            t += dt;
            assert!(x > 0.0, "overshoot at t = {t}");
        }
        // At the limit until s(x) = 0.25: x = (0.25² + 0.2²)/4 = 0.0256 m, 1.897 s; braking
        // to 0.2 m/s in 0.025 s; then e^(−10 t) from 0.02 m to 1 µm, 0.99 s.
        assert!((at_limit - 1.897).abs() < 0.01, "{at_limit} s at the limit");
        assert!(worst_decel < 2.0 * 1.001, "deceleration {worst_decel}");
        assert!((t - (1.897 + 0.025 + 0.99)).abs() < 0.02, "{t} s");
    }
}
