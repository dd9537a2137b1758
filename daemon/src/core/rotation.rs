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
}
