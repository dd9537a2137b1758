//! The rotation feature θu (paper Section IV-B, eqs. 10–12, 24).

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// θu of a rotation matrix, robust near θ = 0 (no acos) and θ = π (Shepperd's quaternion
/// extraction, done by nalgebra, keeps the axis well defined there). θ ∈ [0, π].
pub fn theta_u(r: &Matrix3<f64>) -> Vector3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    let (w, v) = (q.w, q.imag());
    // Choose the hemisphere w ≥ 0 so that θ ≤ π.
    let (w, v) = if w < 0.0 { (-w, -v) } else { (w, v) };
    let s = v.norm();
    if s < 1e-300 {
        return Vector3::zeros();
    }
    let theta = 2.0 * s.atan2(w);
    v * (theta / s)
}

fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-8 {
        1.0 - x * x / 6.0
    } else {
        x.sin() / x
    }
}

/// L_ω(u, θ) of eqs. (11)/(16), d(θu)/dt = L_ω ω, for servod's θu: that of Rᵀ (the
/// rotation from the current to the desired frame, task_function.rs). For it the [u]× term
/// is +θ/2; eq. (16) as printed has −θ/2, the rate of the inverse rotation's θu (a test
/// below differentiates a true motion). The law does not depend on the sign (L_ω u = u),
/// Q(e) under calibration errors does (û ≠ u).
pub fn l_omega(u: &Vector3<f64>, theta: f64) -> Matrix3<f64> {
    let s = u.cross_matrix();
    Matrix3::identity() + s * (theta / 2.0) + s * s * (1.0 - sinc(theta) / sinc(theta / 2.0).powi(2))
}

/// L_ω⁻¹(u, θ), the matrix of eq. (24), for the same θu as [`l_omega`].
pub fn l_omega_inverse(u: &Vector3<f64>, theta: f64) -> Matrix3<f64> {
    let s = u.cross_matrix();
    Matrix3::identity() - s * (theta / 2.0 * sinc(theta / 2.0).powi(2)) + s * s * (1.0 - sinc(theta))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(tu: Vector3<f64>) {
        let r = Rotation3::from_scaled_axis(tu).into_inner();
        let got = theta_u(&r);
        assert!((got - tu).norm() < 1e-12 * (1.0 + tu.norm()), "{tu:?} -> {got:?}");
    }

    #[test]
    fn theta_u_inverts_the_exponential_map() {
        check(Vector3::new(0.3, -0.4, 1.2));
        check(Vector3::new(1e-9, 2e-9, -1e-9));
        check(Vector3::new(0.0, 0.0, 0.0));
        let axis = Vector3::new(1.0, 2.0, -2.0).normalize();
        check(axis * (std::f64::consts::PI - 1e-7));
    }

    #[test]
    fn l_omega_is_the_rate_of_the_theta_u_of_r_transposed_under_a_true_rotation() {
        // x = R x* + t: a camera turning at ω (its own frame) has Ṙ = −[ω]× R.
        let dt = 1e-6;
        for (tu, w) in [
            (Vector3::new(0.3, -0.5, 0.9), Vector3::new(0.2, 0.1, -0.3)),
            (Vector3::new(-1.2, 0.4, 0.2), Vector3::new(-0.1, 0.4, 0.05)),
            (Vector3::new(0.05, 0.02, -0.01), Vector3::new(0.3, -0.2, 0.1)),
        ] {
            let r = Rotation3::from_scaled_axis(-tu).into_inner(); // θu(Rᵀ) = tu
            let step = |h: f64| Rotation3::from_scaled_axis(-w * h).into_inner() * r;
            let rate = (theta_u(&step(dt).transpose()) - theta_u(&step(-dt).transpose())) / (2.0 * dt);
            let want = l_omega(&tu.normalize(), tu.norm()) * w;
            assert!((rate - want).norm() < 1e-7, "{rate:?} vs {want:?}");
        }
    }

    #[test]
    fn l_omega_inverse_inverts_l_omega() {
        let u = Vector3::new(0.3, -0.4, 0.8).normalize();
        for theta in [0.0, 1e-9, 0.5, 2.0, 3.1] {
            let p = l_omega(&u, theta) * l_omega_inverse(&u, theta);
            assert!((p - Matrix3::identity()).norm() < 1e-12, "θ = {theta}");
        }
    }
}
