//! A frame's task state brought from its capture to now through the camera's displacement
//! in between (DESIGN.md, "What a run knows"): the frame is 20–80 ms old when it is used,
//! and the robot reports how the camera moved since.
//!
//! Exact rigid-motion propagation of the quantities of eqs. (7)–(9) and (19), not the
//! first-order ė = L v: the reference point is a 3-D point P = ρ₁ d* (x, y, 1) of the
//! capture frame (eq. 8), moved into the later frame; the rotation to F* is composed.
//! Only the translation's scale needs d*, for which d̂* stands in, as it does in L̂ (eq. 22):
//! the error this makes is the one the law already makes.

use nalgebra::{Isometry3, Rotation3, Vector2, Vector3, Vector6};

use super::rotation::theta_u;
use super::task_function::TaskState;

/// Why a task state cannot be propagated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PropagationError {
    /// The displacement is not finite, or the reference point or the plane ends up behind
    /// the camera.
    #[error("the reference point or the plane would be behind the camera after the displacement")]
    BehindCamera,
}

/// The task state after the camera moved by `motion`: the later camera's pose in the
/// earlier camera's frame (P_earlier = R_m P_later + t_m, metres).
///
/// With x = R x* + t (F* → F, as in decomposition.rs) and P_later = R_mᵀ (P_earlier − t_m):
/// R' = R_mᵀ R, so the feature θu of R'ᵀ (task_function.rs) is θu(Rᵀ R_m); the reference
/// point's depth ratios scale by Z'/Z; r = d/d* changes by −nᵀ t_m / d*.
pub fn propagate(task: &TaskState, motion: &Isometry3<f64>, d_hat_star: f64) -> Result<TaskState, PropagationError> {
    let r_m = motion.rotation.to_rotation_matrix();
    let t_m = motion.translation.vector / d_hat_star; // in units of d*
                                                      // The reference point, in units of d* (eq. 8: Z = ρ₁ d*).
    let p = Vector3::new(task.m.x, task.m.y, 1.0) * task.rho1;
    let p_later = r_m.inverse() * (p - t_m);
    if !(p_later.z > 0.0 && p_later.iter().all(|v| v.is_finite())) {
        return Err(PropagationError::BehindCamera);
    }
    let m = Vector2::new(p_later.x / p_later.z, p_later.y / p_later.z);
    let depth_ratio = p_later.z / p.z;
    let rho1 = task.rho1 * depth_ratio;
    let rho2 = task.rho2 * depth_ratio;
    // θu of the rotation F → F* (Rᵀ) after the motion: Rᵀ R_m.
    let rt = Rotation3::from_scaled_axis(Vector3::new(task.e[3], task.e[4], task.e[5]));
    let tu = theta_u((rt * r_m).matrix());
    // The plane nᵀP = d of the earlier frame is n'ᵀP' = d − nᵀt_m with n' = R_mᵀ n.
    let r = task.r - task.normal.dot(&t_m);
    let normal = r_m.inverse() * task.normal;
    let m_star = task.m - Vector2::new(task.e[0], task.e[1]);
    let e = Vector6::new(m.x - m_star.x, m.y - m_star.y, rho2.ln(), tu.x, tu.y, tu.z);
    if !(e.iter().all(|v| v.is_finite()) && rho1 > 0.0 && r > 0.0) {
        return Err(PropagationError::BehindCamera);
    }
    Ok(TaskState {
        e,
        m,
        r,
        rho1,
        rho2,
        normal,
    })
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use nalgebra::{Point3, Translation3, UnitQuaternion};

    /// The task state of the camera at `pose` (camera → F*, i.e. the camera's pose in the
    /// desired camera's frame) for the reference point `p_star` (in F*) on the plane z = d*
    /// of F*, straight from its definition.
    pub(in crate::core) fn truth(pose: &Isometry3<f64>, p_star: &Point3<f64>, d_star: f64) -> TaskState {
        let p = pose.inverse_transform_point(p_star);
        let m = Vector2::new(p.x / p.z, p.y / p.z);
        let m_star = Vector2::new(p_star.x / p_star.z, p_star.y / p_star.z);
        // x = R x* + t: R = (pose's rotation)ᵀ; θu of Rᵀ is the pose's own rotation.
        let tu = pose.rotation.scaled_axis();
        let d = d_star - pose.translation.vector.z; // the camera's distance to π
        let rho2 = p.z / p_star.z;
        TaskState {
            e: Vector6::new(m.x - m_star.x, m.y - m_star.y, rho2.ln(), tu.x, tu.y, tu.z),
            m,
            r: d / d_star,
            rho1: p.z / d_star,
            rho2,
            normal: pose.rotation.inverse() * Vector3::z(),
        }
    }

    #[test]
    fn propagation_equals_the_task_state_of_the_later_pose() {
        let d_star = 0.6;
        let p_star = Point3::new(0.05, -0.03, d_star);
        let before = Isometry3::from_parts(
            Translation3::new(0.04, -0.02, -0.15),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.2, -0.1, 0.5)),
        );
        // A few centimetres and degrees, as 80 ms of motion at the speed limits give.
        let motion = Isometry3::from_parts(
            Translation3::new(0.012, 0.007, -0.02),
            UnitQuaternion::from_scaled_axis(Vector3::new(-0.03, 0.05, 0.06)),
        );
        let after = before * motion;
        let got = propagate(&truth(&before, &p_star, d_star), &motion, d_star).unwrap();
        let want = truth(&after, &p_star, d_star);
        assert!((got.e - want.e).norm() < 1e-12, "{:?} vs {:?}", got.e, want.e);
        assert!((got.m - want.m).norm() < 1e-12);
        assert!((got.rho1 - want.rho1).abs() < 1e-12 && (got.rho2 - want.rho2).abs() < 1e-12);
        assert!((got.r - want.r).abs() < 1e-12 && (got.normal - want.normal).norm() < 1e-12);
    }

    #[test]
    fn no_motion_changes_nothing_and_a_wrong_d_star_scales_only_the_translation() {
        let d_star = 0.5;
        let p_star = Point3::new(0.0, 0.02, d_star);
        let before = Isometry3::translation(0.03, 0.0, -0.1);
        let task = truth(&before, &p_star, d_star);
        let same = propagate(&task, &Isometry3::identity(), d_star).unwrap();
        assert!((same.e - task.e).norm() < 1e-15);
        // A pure rotation does not depend on d̂* at all.
        let spin = Isometry3::rotation(Vector3::new(0.0, 0.04, 0.02));
        let a = propagate(&task, &spin, d_star).unwrap();
        let b = propagate(&task, &spin, 2.0 * d_star).unwrap();
        assert!((a.e - b.e).norm() < 1e-15);
    }

    #[test]
    fn a_point_pushed_behind_the_camera_is_an_error() {
        let d_star = 0.5;
        let task = truth(&Isometry3::identity(), &Point3::new(0.0, 0.0, d_star), d_star);
        assert_eq!(
            propagate(&task, &Isometry3::translation(0.0, 0.0, 0.6), d_star),
            Err(PropagationError::BehindCamera)
        );
        let nan = Isometry3::translation(f64::NAN, 0.0, 0.0);
        assert_eq!(propagate(&task, &nan, d_star), Err(PropagationError::BehindCamera));
    }
}
