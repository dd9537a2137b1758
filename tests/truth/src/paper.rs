//! The paper's formulas written out for the tests, from the paper and nothing of servod's:
//! the task function of eq. (19), the interaction matrix of eq. (21) from eqs. (11), (16)
//! and (18), and the law of eq. (23) by numerical inversion. θu comes from nalgebra's
//! axis-angle, not servod's quaternion route. A bug in servod's versions therefore cannot
//! cancel out in a test that compares against these.

use nalgebra::{Matrix3, Matrix6, Rotation3, Vector2, Vector3, Vector6};

use crate::Scene;

fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-8 {
        1.0
    } else {
        x.sin() / x
    }
}

/// θu of a rotation matrix (axis times angle, θ ∈ [0, π]), through nalgebra.
pub fn theta_u(r: &Matrix3<f64>) -> Vector3<f64> {
    Rotation3::from_matrix_unchecked(*r).scaled_axis()
}

/// L_vω of eq. (18) at the normalized point m = (x, y).
pub fn l_v_omega(m: Vector2<f64>) -> Matrix3<f64> {
    let (x, y) = (m.x, m.y);
    Matrix3::new(x * y, -(1.0 + x * x), y, 1.0 + y * y, -x * y, -x, -y, x, 0.0)
}

/// L_ω of eq. (16) for the θu the tests (and servod) use, that of Rᵀ (current → desired
/// frame): I + (θ/2)[u]× + (1 − sinc θ / sinc²(θ/2)) [u]²×. Eq. (16) as printed has −(θ/2)[u]×,
/// which is the rate of the inverse rotation's θu; for Rᵀ the [u]× term changes sign, as the
/// finite-difference test below shows (it fails with the printed sign). The law's screw does
/// not depend on that sign (L_ω u = u for either, so L_ω⁻¹ θu = θu).
pub fn l_omega(u: &Vector3<f64>, theta: f64) -> Matrix3<f64> {
    let ux = u.cross_matrix();
    Matrix3::identity() + ux * (theta / 2.0) + ux * ux * (1.0 - sinc(theta) / sinc(theta / 2.0).powi(2))
}

/// e of eq. (19) at the scene's true state, for reference point `i`: (x − x*, y − y*,
/// log(Z/Z*), θu), θu of the rotation from the current to the desired frame (Rᵀ for the
/// scene's x = R x* + t).
pub fn task(s: &Scene, i: usize) -> Vector6<f64> {
    let (z, zs) = s.depths(i);
    let (m, ms) = (s.m(i), s.m_star(i));
    let tu = theta_u(&s.r.transpose());
    Vector6::new(m.x - ms.x, m.y - ms.y, (z / zs).ln(), tu.x, tu.y, tu.z)
}

/// L of eq. (21) at the true state with d* replaced by `d_hat` (eq. 22: ρ₁ is measured, d*
/// guessed): ė = L v for the camera's twist v when `d_hat` = d*.
pub fn interaction(s: &Scene, i: usize, d_hat: f64) -> Matrix6<f64> {
    let (z, _) = s.depths(i);
    let rho1 = z / s.d_star;
    let m = s.m(i);
    let e = task(s, i);
    let tu = Vector3::new(e[3], e[4], e[5]);
    let th = tu.norm();
    let u = if th > 0.0 { tu / th } else { Vector3::z() };
    let l_v = Matrix3::new(-1.0, 0.0, m.x, 0.0, -1.0, m.y, 0.0, 0.0, -1.0) / rho1;
    let mut l = Matrix6::zeros();
    l.fixed_view_mut::<3, 3>(0, 0).copy_from(&(l_v / d_hat));
    l.fixed_view_mut::<3, 3>(0, 3).copy_from(&l_v_omega(m));
    l.fixed_view_mut::<3, 3>(3, 3).copy_from(&l_omega(&u, th));
    l
}

/// The screw of eq. (23), v = −λ L̂⁻¹ e, at the scene's true state (reference point 0).
pub fn eq23(s: &Scene, d_hat: f64, lambda: f64) -> Vector6<f64> {
    -lambda
        * interaction(s, 0, d_hat)
            .try_inverse()
            .expect("L is regular in front of the plane")
        * task(s, 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The formulas against finite differences of a true motion: ė = L v (d̂* = d*).
    #[test]
    fn l_predicts_the_task_rate_of_a_true_motion() {
        for seed in 0..50 {
            let s = crate::random_scene(seed, 4);
            let v = Vector6::new(0.03, -0.02, 0.05, 0.2, -0.1, 0.15);
            let dt = 1e-6;
            // Move the current camera by the body twist v for dt.
            let twist = nalgebra::Isometry3::new(v.fixed_rows::<3>(0).into_owned() * dt, v.fixed_rows::<3>(3) * dt);
            let mut moved = s.clone();
            moved.current_pose = s.current_pose * twist;
            let rel = moved.current_pose.inverse() * moved.desired_pose;
            moved.r = rel.rotation.to_rotation_matrix().into_inner();
            let rate = (task(&moved, 0) - task(&s, 0)) / dt;
            let want = interaction(&s, 0, s.d_star) * v;
            assert!(
                (rate - want).norm() < 1e-4 * want.norm().max(1.0),
                "seed {seed}: {rate:?} vs {want:?}"
            );
        }
    }
}
