//! The safety stage between the law and the robot (DESIGN.md, cycle step 4):
//! direction-preserving saturation, acceleration limit, watchdog ramp, non-finite guard.

use crate::core::Screw;

/// Limits and timeouts, in SI units and nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyLimits {
    /// No valid frame for this long ⇒ stale, ns.
    pub frame_timeout_ns: u64,
    /// Duration of the ramp to zero after a timeout, ns.
    pub stop_time_ns: u64,
    /// Per-axis bound on |vx|, |vy|, |vz|, m/s.
    pub max_linear: f64,
    /// Per-axis bound on |wx|, |wy|, |wz|, rad/s.
    pub max_angular: f64,
    /// Optional bound on ‖(vx, vy, vz)‖, m/s.
    pub max_linear_norm: Option<f64>,
    /// Optional bound on ‖(wx, wy, wz)‖, rad/s.
    pub max_angular_norm: Option<f64>,
    /// Optional per-axis bound on the linear acceleration, m/s².
    pub max_linear_accel: Option<f64>,
    /// Optional per-axis bound on the angular acceleration, rad/s².
    pub max_angular_accel: Option<f64>,
    /// Optional bound on the linear acceleration's norm, m/s² (an arm's Cartesian limits are
    /// norms: Franka's, the bridge's follower).
    pub max_linear_accel_norm: Option<f64>,
    /// Optional bound on the angular acceleration's norm, rad/s².
    pub max_angular_accel_norm: Option<f64>,
    /// Motion commanded this long without ‖e‖ falling by 1 % ⇒ `stalled`, ns (None: off).
    pub stall_time_ns: Option<u64>,
    /// ‖e‖ above its best by this share for this long (ns) while motion is commanded ⇒
    /// `diverged` (None: off).
    pub divergence: Option<(f64, u64)>,
}

/// Largest k ∈ (0, 1] with |k·xᵢ| ≤ bound for the three components `x` of `v` from `start`.
#[inline]
fn axis_scale(v: &Screw, start: usize, bound: f64, k: f64) -> f64 {
    (start..start + 3).fold(k, |k, i| if v[i].abs() * k > bound { bound / v[i].abs() } else { k })
}

#[inline]
fn norm_scale(v: &Screw, start: usize, bound: Option<f64>, k: f64) -> f64 {
    match bound {
        Some(b) => {
            let n = v.fixed_rows::<3>(start).norm();
            if n * k > b {
                b / n
            } else {
                k
            }
        }
        None => k,
    }
}

/// Scales the whole screw by one factor so that every per-axis and norm bound holds: the
/// direction of the 6-vector is kept. Returns the screw and whether it was scaled. A screw
/// with a non-finite component has no direction to keep: it becomes zero (and counts as
/// scaled), because `NaN > bound` is false and would otherwise pass every bound.
pub fn saturate(v: &Screw, lim: &SafetyLimits) -> (Screw, bool) {
    if !v.iter().all(|x| x.is_finite()) {
        return (Screw::zeros(), true);
    }
    let mut k = axis_scale(v, 0, lim.max_linear, 1.0);
    k = axis_scale(v, 3, lim.max_angular, k);
    k = norm_scale(v, 0, lim.max_linear_norm, k);
    k = norm_scale(v, 3, lim.max_angular_norm, k);
    if k < 1.0 {
        (v * k, true)
    } else {
        (*v, false)
    }
}

/// Limits the change from `previous` over `dt_s` seconds: the change vector is scaled by one
/// factor so that each axis and each norm respects its acceleration bound (the direction of
/// the change is kept). Returns the screw and whether it was limited.
pub fn limit_acceleration(v: &Screw, previous: &Screw, dt_s: f64, lim: &SafetyLimits) -> (Screw, bool) {
    // Non-finite input is a caller's bug; it must still never reach the robot.
    if !(v.iter().chain(previous.iter()).all(|x| x.is_finite()) && dt_s.is_finite()) {
        return (Screw::zeros(), true);
    }
    let bounds = [
        lim.max_linear_accel,
        lim.max_angular_accel,
        lim.max_linear_accel_norm,
        lim.max_angular_accel_norm,
    ];
    if bounds.iter().all(Option::is_none) {
        return (*v, false);
    }
    let dv = v - previous;
    let mut k = 1.0;
    if let Some(a) = lim.max_linear_accel {
        k = axis_scale(&dv, 0, a * dt_s, k);
    }
    if let Some(a) = lim.max_angular_accel {
        k = axis_scale(&dv, 3, a * dt_s, k);
    }
    k = norm_scale(&dv, 0, lim.max_linear_accel_norm.map(|a| a * dt_s), k);
    k = norm_scale(&dv, 3, lim.max_angular_accel_norm.map(|a| a * dt_s), k);
    if k < 1.0 {
        (previous + dv * k, true)
    } else {
        (*v, false)
    }
}

/// Fraction of the ramp-start screw still commanded `since_timeout_ns` after the timeout:
/// linear from 1 to 0 over the stop time, then 0.
#[inline]
pub fn ramp_factor(since_timeout_ns: u64, stop_time_ns: u64) -> f64 {
    if since_timeout_ns >= stop_time_ns {
        0.0
    } else {
        1.0 - since_timeout_ns as f64 / stop_time_ns as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> SafetyLimits {
        SafetyLimits {
            frame_timeout_ns: 100_000_000,
            stop_time_ns: 200_000_000,
            max_linear: 0.25,
            max_angular: 0.8,
            max_linear_norm: None,
            max_angular_norm: None,
            max_linear_accel: Some(1.0),
            max_angular_accel: Some(2.0),
            max_linear_accel_norm: None,
            max_angular_accel_norm: None,
            stall_time_ns: None,
            divergence: None,
        }
    }

    #[test]
    fn saturation_keeps_the_direction_and_meets_every_bound() {
        let v = Screw::new(0.5, -0.1, 0.05, 0.2, 1.6, -0.4);
        let (s, hit) = saturate(&v, &limits());
        assert!(hit);
        // one common factor: parallel to v
        let k = s[0] / v[0];
        assert!((s - v * k).norm() < 1e-15);
        // the tightest bound is met with equality (wy: 1.6 → 0.8 ⇒ k = 0.5)
        assert!((k - 0.5).abs() < 1e-15);
        assert!(s.fixed_rows::<3>(0).amax() <= 0.25 && s.fixed_rows::<3>(3).amax() <= 0.8 + 1e-15);
    }

    #[test]
    fn saturation_leaves_a_small_screw_alone() {
        let v = Screw::new(0.1, 0.0, 0.0, 0.0, 0.3, 0.0);
        assert_eq!(saturate(&v, &limits()), (v, false));
    }

    #[test]
    fn norm_bound_applies_on_top_of_axis_bounds() {
        let mut l = limits();
        l.max_linear_norm = Some(0.1);
        let v = Screw::new(0.2, 0.2, 0.0, 0.0, 0.0, 0.0);
        let (s, hit) = saturate(&v, &l);
        assert!(hit);
        assert!((s.fixed_rows::<3>(0).norm() - 0.1).abs() < 1e-15);
    }

    #[test]
    fn acceleration_limit_bounds_each_axis_change() {
        let l = limits();
        let prev = Screw::zeros();
        let target = Screw::new(0.2, 0.0, 0.0, 0.0, 0.0, 0.5);
        let (s, hit) = limit_acceleration(&target, &prev, 0.001, &l);
        assert!(hit);
        // linear: 1 m/s² · 1 ms = 0.001 ⇒ factor 0.005; angular would allow 0.002/0.5 = 0.004
        assert!((s[5] - 0.002).abs() < 1e-15, "{s:?}");
        assert!((s[0] - 0.2 * 0.004).abs() < 1e-15);
        // reaching the target takes target/limit: after enough steps it is reached exactly
        let mut v = prev;
        for _ in 0..1000 {
            v = limit_acceleration(&target, &v, 0.001, &l).0;
        }
        assert!((v - target).norm() < 1e-12);
    }

    #[test]
    fn the_acceleration_norm_bound_holds_where_every_axis_is_within_its_own() {
        let mut l = limits();
        l.max_angular_accel_norm = Some(1.0);
        // 2 rad/s² per axis allows ‖Δω‖ = 2√3 · dt along (1, 1, 1); the norm bound, 1 · dt.
        let target = Screw::new(0.0, 0.0, 0.0, 0.5, 0.5, 0.5);
        let (s, hit) = limit_acceleration(&target, &Screw::zeros(), 0.001, &l);
        assert!(hit);
        let dw = s.fixed_rows::<3>(3);
        assert!((dw.norm() - 0.001).abs() < 1e-15, "{s:?}");
        assert!((dw.normalize() - target.fixed_rows::<3>(3).normalize()).norm() < 1e-12);
        // The linear norm bound acts alone too (no per-axis bound on it).
        l.max_linear_accel = None;
        l.max_linear_accel_norm = Some(0.5);
        let target = Screw::new(0.3, -0.4, 0.0, 0.0, 0.0, 0.0);
        let (s, _) = limit_acceleration(&target, &Screw::zeros(), 0.01, &l);
        assert!((s.fixed_rows::<3>(0).norm() - 0.005).abs() < 1e-15, "{s:?}");
    }

    #[test]
    fn a_non_finite_screw_saturates_to_zero() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for axis in 0..6 {
                let mut v = Screw::new(0.01, 0.0, 0.0, 0.0, 0.02, 0.0);
                v[axis] = bad;
                assert_eq!(saturate(&v, &limits()), (Screw::zeros(), true), "axis {axis} = {bad}");
                let (a, _) = limit_acceleration(&v, &Screw::zeros(), 0.001, &limits());
                assert_eq!(a, Screw::zeros());
            }
        }
    }

    #[test]
    fn ramp_is_linear_then_zero() {
        assert_eq!(ramp_factor(0, 200), 1.0);
        assert_eq!(ramp_factor(50, 200), 0.75);
        assert_eq!(ramp_factor(200, 200), 0.0);
        assert_eq!(ramp_factor(10_000, 200), 0.0);
    }
}
