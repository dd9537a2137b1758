//! Stability analysis of the 2½D law (paper Section V), the part implemented so far:
//! Theorem 2 with exact intrinsics (Example 1), i.e. the interval of eq. (51) for d̂*/d*.
//! The conditions with calibration errors (Corollary 1, eqs. 40–49) and the numerical
//! check of Q(e) + Q(e)ᵀ are not implemented yet.

use crate::core::Intrinsics;

/// g²(γ̄) of eq. (39).
pub fn g_squared(gamma_bar: f64) -> f64 {
    let g2 = gamma_bar * gamma_bar;
    (2.0 + g2 + (g2 * (g2 + 4.0)).sqrt()) / 2.0 * (1.0 + g2)
}

/// The interval of eq. (51): with exact intrinsics, ‖e‖ decreases at every instant for any
/// initial pose if lo < d̂*/d* < hi.
pub fn d_star_ratio_interval(gamma_bar: f64) -> (f64, f64) {
    let g2 = g_squared(gamma_bar);
    let r = (g2 + 1.0).sqrt();
    (1.0 + 2.0 * (1.0 - r) / g2, 1.0 + 2.0 * (1.0 + r) / g2)
}

/// γ̄ = tan ψ of the camera: the largest ‖(x, y)‖ of a normalized image point, reached at
/// an image corner (through the configured Â).
pub fn vision_tangent(camera: &Intrinsics, size: (u32, u32)) -> f64 {
    let (w, h) = (size.0 as f64, size.1 as f64);
    [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
        .iter()
        .map(|&(u, v)| camera.normalize(nalgebra::Vector2::new(u, v)).norm())
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_20_degree_vision_angle_gives_the_papers_interval() {
        // Paper, Example 1: γ̄ = 0.364 ⇒ 0.24 < d̂*/d* < 4.22.
        let (lo, hi) = d_star_ratio_interval(0.364);
        assert!((lo - 0.24).abs() < 0.005 && (hi - 4.22).abs() < 0.005, "{lo} {hi}");
        assert_eq!(0.364f64, (20f64.to_radians().tan() * 1000.0).round() / 1000.0);
    }

    #[test]
    fn the_interval_shrinks_towards_one_as_the_field_of_view_widens() {
        let (a, b) = d_star_ratio_interval(0.1);
        let (c, d) = d_star_ratio_interval(1.0);
        assert!(a < c && c < 1.0 && 1.0 < d && d < b);
        // At the bounds, eq. (50) holds with equality: (1 − ν)² g² = 4ν.
        for gb in [0.1, 0.364, 1.0] {
            let g2 = g_squared(gb);
            let (lo, hi) = d_star_ratio_interval(gb);
            for nu in [lo, hi] {
                assert!(((1.0 - nu).powi(2) * g2 - 4.0 * nu).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn the_vision_tangent_of_a_centred_camera_is_its_half_diagonal_over_the_focal_length() {
        let k = Intrinsics {
            fx: 800.0,
            fy: 800.0,
            skew: 0.0,
            cx: 320.0,
            cy: 240.0,
        };
        assert!((vision_tangent(&k, (640, 480)) - 400.0 / 800.0).abs() < 1e-15);
    }
}
