//! Unit tests of analysis.rs.

use super::*;

const GAMMA_20: f64 = 0.364;

fn intrinsics(fx: f64, fy: f64, skew: f64, cx: f64, cy: f64) -> Intrinsics {
    Intrinsics { fx, fy, skew, cx, cy }
}

/// δA for the Examples' set-ups: α_u/α̂_u = ru, α_v/α̂_v = rv, φ̂ = π/2 and φ = π/2 − δφ
/// (so α_uv = α_u tan δφ), principal-point error ‖δp₀‖ = p0 along u, via real matrices.
fn example_delta_a(ru: f64, rv: f64, dphi_deg: f64, p0: f64) -> Matrix3<f64> {
    let est = intrinsics(800.0, 800.0, 0.0, 320.0, 240.0);
    let (au, av) = (800.0 * ru, 800.0 * rv);
    let truth = intrinsics(au, av, au * dphi_deg.to_radians().tan(), 320.0 + 800.0 * p0, 240.0);
    delta_a(&est, &truth)
}

#[test]
fn a_20_degree_vision_angle_gives_the_papers_interval() {
    // Paper, Example 1: γ̄ = 0.364 ⇒ 0.24 < d̂*/d* < 4.22.
    let (lo, hi) = d_star_ratio_interval(GAMMA_20);
    assert!((lo - 0.24).abs() < 0.005 && (hi - 4.22).abs() < 0.005, "{lo} {hi}");
    // The same through the tool's own path: a centred camera whose half-diagonal is
    // f·tan 20° (466 × 350 px at f = 800) has servod's vision tangent γ̄ ≈ 0.364.
    let k = intrinsics(800.0, 800.0, 0.0, 233.0, 175.0);
    let (lo, hi) = d_star_ratio_interval(vision_tangent(&k, (466, 350)));
    assert!((lo - 0.24).abs() < 0.005 && (hi - 4.22).abs() < 0.005, "{lo} {hi}");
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
    let k = intrinsics(800.0, 800.0, 0.0, 320.0, 240.0);
    assert!((vision_tangent(&k, (640, 480)) - 400.0 / 800.0).abs() < 1e-15);
}

#[test]
fn nu_interval_solves_the_inequality_it_describes() {
    for &(a, k, c) in &[
        (0.0, 1.3, 4.0),
        (0.3, 2.0, 3.0),
        (1.0, 0.5, 2.0),
        (1.7, 0.2, 5.0),
        (0.5, 50.0, 1.0),
    ] {
        let f = |nu: f64| k * (a * nu + (1.0 - nu).abs()).powi(2) - c * nu;
        match nu_interval(a, k, c) {
            Some((lo, hi)) => {
                assert!(f(lo).abs() < 1e-9 * (1.0 + k) || lo == 0.0, "{a} {k} {c}");
                if hi.is_finite() {
                    assert!(f(hi).abs() < 1e-9 * (1.0 + k * hi * hi), "{a} {k} {c}");
                }
                let mid = if hi.is_finite() { 0.5 * (lo + hi) } else { lo + 1.0 };
                assert!(f(mid) < 0.0);
                assert!(f(lo * 0.99) > 0.0);
            }
            None => {
                for i in 1..2000 {
                    assert!(f(i as f64 * 0.01) >= 0.0, "{a} {k} {c}");
                }
            }
        }
    }
}

#[test]
fn with_exact_intrinsics_theorem_2_and_corollary_1_reduce_to_eq_51() {
    let da = Matrix3::identity();
    let (lo, hi) = d_star_ratio_interval(GAMMA_20);
    let t2 = theorem_2(&da, GAMMA_20);
    let c1 = corollary_1(&da, GAMMA_20);
    assert_eq!((t2.sigma, t2.sigma1, t2.sigma2), (2.0, 2.0, 2.0));
    assert_eq!((c1.sigma_prime, c1.k2, c1.k2_printed), (1.0, 1.0, 2.0));
    for (a, b) in [t2.interval.unwrap(), c1.interval.unwrap()] {
        assert!((a - lo).abs() < 1e-12 && (b - hi).abs() < 1e-12, "{a} {b} vs {lo} {hi}");
    }
}

#[test]
fn sigma_is_the_smallest_eigenvalue_of_the_symmetric_part_and_matches_eq_45() {
    // (40) ⇔ (45): with equal ratios, |δφ| < arctan 2 = 63.4° (the paper's 63°).
    for (dphi, expect) in [(63.0, true), (64.0, false)] {
        let da = example_delta_a(1.0, 1.0, dphi, 0.0);
        let d11 = da.fixed_view::<2, 2>(0, 0).into_owned();
        let lmin = (d11 + d11.transpose()).symmetric_eigenvalues().min();
        let c = corollary_1(&da, GAMMA_20);
        assert!((c.sigma - lmin).abs() < 1e-12);
        assert_eq!(c.sigma > 0.0, expect, "δφ = {dphi}");
    }
}

#[test]
fn example_2_fifty_percent_pixel_length_error_and_a_5_degree_cone() {
    // Paper: 0.45 < ν < 1.7 (read off Fig. 8). "50 % error on each pixel length" is read
    // as α̂ = 1.5 α; the other reading (α = 1.5 α̂) gives 0.65 < ν < 1.25.
    let (lo, hi) = corollary_1(&example_delta_a(1.0 / 1.5, 1.0 / 1.5, 5.0, 0.0875), GAMMA_20)
        .interval
        .unwrap();
    assert!((lo - 0.45).abs() < 0.02 && (hi - 1.7).abs() < 0.05, "{lo} {hi}");
}

#[test]
fn example_3_a_common_camera_with_its_aspect_ratio_inverted() {
    // α_u/α_v = 3/4 estimated as 4/3: α_u/α̂_u = 3/4, α_v/α̂_v = 4/3. Paper: 0.53 < ν < 1.51.
    let (lo, hi) = corollary_1(&example_delta_a(0.75, 4.0 / 3.0, 5.0, 0.0875), GAMMA_20)
        .interval
        .unwrap();
    assert!((lo - 0.53).abs() < 0.01 && (hi - 1.51).abs() < 0.01, "{lo} {hi}");
}

#[test]
fn theorem_2_is_less_restrictive_than_corollary_1() {
    // The paper: (40–42) are more restrictive than (35–38).
    for da in [
        example_delta_a(1.0 / 1.5, 1.0 / 1.5, 5.0, 0.0875),
        example_delta_a(0.75, 4.0 / 3.0, 5.0, 0.0875),
        example_delta_a(1.1, 0.9, 2.0, 0.03),
    ] {
        let (a, b) = corollary_1(&da, GAMMA_20).interval.unwrap();
        let (c, d) = theorem_2(&da, GAMMA_20).interval.unwrap();
        assert!(c <= a + 1e-12 && b <= d + 1e-12, "{a} {b} ⊄ {c} {d}");
    }
}

#[test]
fn q_is_the_identity_at_exact_calibration_and_distance() {
    let u = Vector3::new(1.0, 2.0, -0.5).normalize();
    let q = q_matrix(&Matrix3::identity(), Vector2::new(0.2, -0.1), &u, 1.3, 1.0);
    assert!((q - Matrix6::identity()).norm() < 1e-12, "{q}");
}

#[test]
fn the_numeric_interval_contains_the_sufficient_ones() {
    for da in [
        Matrix3::identity(),
        example_delta_a(1.0 / 1.5, 1.0 / 1.5, 5.0, 0.0875),
        example_delta_a(0.75, 4.0 / 3.0, 5.0, 0.0875),
    ] {
        let (a, b) = theorem_2(&da, GAMMA_20).interval.unwrap();
        let (lo, hi) = numeric_nu_interval(&da, GAMMA_20, 3000).unwrap();
        assert!(lo <= a && b <= hi, "numeric {lo} {hi} vs theorem 2 {a} {b}");
        // And it is not vacuous: far outside, Q + Qᵀ loses positivity somewhere.
        assert!(lo > 0.01 && hi < 100.0, "{lo} {hi}");
    }
}
