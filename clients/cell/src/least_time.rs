//! The least time a cell can take: servod's velocity and acceleration limits applied to a
//! camera displacement, rest to rest (what servo-demo reports the convergence against).

/// Rest to rest along a straight line of length `d` at most speed `v` and acceleration `a`
/// (None: unlimited): accelerate, cruise, brake (or accelerate and brake when `d` is too short
/// to reach `v`), s.
pub fn rest_to_rest_time(d: f64, v: f64, a: Option<f64>) -> f64 {
    match a {
        None => d / v,
        Some(a) if d * a >= v * v => d / v + v / a,
        Some(a) => 2.0 * (d / a).sqrt(),
    }
}

/// The least time servod's limits allow for a displacement of the camera (its own initial
/// frame), translation and rotation each taken alone along a straight line: the per-axis
/// limits scaled to the line's direction (servod keeps the direction when it saturates), and
/// the norm limits, of speed and of acceleration. The cell cannot converge faster than the larger of the two.
pub fn fastest_move(d: &nalgebra::Isometry3<f64>, safety: &servod::config::SafetySection) -> (f64, f64) {
    let along = |x: nalgebra::Vector3<f64>, speed: (f64, Option<f64>), accel: (Option<f64>, Option<f64>)| -> f64 {
        let len = x.norm();
        if len == 0.0 {
            return 0.0;
        }
        let widest = x.iter().fold(0.0f64, |m, c| m.max(c.abs())) / len;
        // The tighter of the per-axis bound (on the widest component) and the norm bound.
        let bound = |per_axis: Option<f64>, norm: Option<f64>| match (per_axis.map(|a| a / widest), norm) {
            (Some(a), Some(n)) => Some(a.min(n)),
            (a, n) => a.or(n),
        };
        let v = bound(Some(speed.0), speed.1).expect("a per-axis speed bound is always set");
        rest_to_rest_time(len, v, bound(accel.0, accel.1))
    };
    (
        along(
            d.translation.vector,
            (safety.max_linear, safety.max_linear_norm),
            (safety.max_linear_accel, safety.max_linear_accel_norm),
        ),
        along(
            d.rotation.scaled_axis(),
            (safety.max_angular, safety.max_angular_norm),
            (safety.max_angular_accel, safety.max_angular_accel_norm),
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The closed form against a direct simulation: full acceleration while the remaining
    /// distance exceeds the braking distance, then full braking.
    #[test]
    fn the_rest_to_rest_time_is_that_of_a_simulated_bang_coast_bang_move() {
        for (d, v, a) in [(0.9, 0.25, 2.0), (0.01, 0.25, 2.0), (1.2, 0.8, 6.0), (0.05, 0.8, 0.5)] {
            let dt = 1e-6;
            let (mut x, mut s, mut t) = (0.0f64, 0.0f64, 0.0f64);
            while x < d {
                let braking = s * s / (2.0 * a);
                s = if d - x <= braking {
                    (s - a * dt).max(1e-9)
                } else {
                    (s + a * dt).min(v)
                };
                x += s * dt;
                t += dt;
            }
            let closed = rest_to_rest_time(d, v, Some(a));
            assert!(
                (t - closed).abs() < 1e-3,
                "{d} {v} {a}: simulated {t}, closed form {closed}"
            );
        }
        assert_eq!(rest_to_rest_time(1.0, 0.5, None), 2.0);
    }
}
