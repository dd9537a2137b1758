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
    ///
    /// With a lag τ (an arm that reaches a new acceleration only through its jerk limit,
    /// a/j later), the curve keeps in reserve the distance the camera covers before it
    /// brakes: s τ + s²/(2a) = x − k, so s = a(√(τ² + 2(x − k)/a) − τ), meeting the line
    /// λ_goal·x with the same slope at x_c = a(1 − τλ_goal)/λ_goal², which fixes
    /// k = a(1 − τλ_goal)²/(2λ_goal²) (τ = 0 gives the curve above). Needs τλ_goal < 1.
    Braking {
        /// λ_goal, the gain near the goal.
        at_goal: f64,
        /// a_v, m/s².
        decel_linear: f64,
        /// a_ω, rad/s².
        decel_angular: f64,
        /// τ, s.
        lag_s: f64,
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
                lag_s: tau,
            } => {
                let q = 1.0 - tau * at_goal;
                let braking = |a: f64, x: f64| {
                    let x_c = a * q / (at_goal * at_goal);
                    match x > x_c {
                        true => a * ((tau * tau + 2.0 * (x - 0.5 * q * x_c) / a).sqrt() - tau) / x,
                        false => at_goal,
                    }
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
            lag_s: 0.0,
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

    /// With a lag τ, a camera that keeps its speed for τ before it brakes at a still stops
    /// short of the goal from anywhere on the curve, by k = a(1 − τλ_goal)²/(2λ_goal²); the
    /// curve without the lag reserve, followed so, overshoots; and the curve meets the line
    /// λ_goal·x with the same slope.
    #[test]
    fn with_a_lag_the_braking_curve_keeps_the_distance_covered_before_braking() {
        let (at_goal, a, tau) = (4.0, 0.7, 0.1);
        let gain = |lag_s: f64| Gain::Braking {
            at_goal,
            decel_linear: 10.0,
            decel_angular: a,
            lag_s,
        };
        let speed = |g: &Gain, x: f64| g.value(0.0, &Screw::new(0.0, 0.0, 0.0, x, 0.0, 0.0)) * x;
        // The stop, integrated: the speed kept for τ, then falling at a.
        let stop = |s: f64| {
            let (mut covered, mut v, dt) = (s * tau, s, 1e-6);
            while v > 0.0 {
                covered += v * dt;
                v -= a * dt;
            }
            covered
        };
        let k = a * (1.0 - tau * at_goal).powi(2) / (2.0 * at_goal * at_goal);
        for x in [0.2, 0.5, 1.2] {
            let left = x - stop(speed(&gain(tau), x));
            assert!((left - k).abs() < 1e-4, "from {x} rad: {left} left, k = {k}");
            assert!(x - stop(speed(&gain(0.0), x)) < 0.0, "from {x} rad without the reserve");
        }
        let x_c = a * (1.0 - tau * at_goal) / (at_goal * at_goal);
        let (below, above) = (
            speed(&gain(tau), x_c * (1.0 - 1e-6)),
            speed(&gain(tau), x_c * (1.0 + 1e-6)),
        );
        let line = at_goal * x_c;
        assert!((above - line).abs() < 1e-5 * line && (below - line).abs() < 1e-5 * line);
        let slope = (speed(&gain(tau), x_c * 1.001) - above) / (x_c * 0.001 - x_c * 1e-6);
        assert!((slope - at_goal).abs() < 1e-2, "slope {slope} at the junction");
    }
}
