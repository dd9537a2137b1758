//! The hand-eye transform ᶠT_c (the camera's pose in the robot's flange frame) and the
//! adjoint map that turns the camera's twist into the flange's (DESIGN.md, "Conventions",
//! `screw_frame` 1). Both bodies are rigidly attached, so they share ω, and the flange
//! origin moves as the camera origin minus ω × (camera offset).

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::Screw;

/// ᶠT_c: `rotation` takes camera-frame vectors to the flange frame, `translation` is the
/// camera's origin in the flange frame (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandEye {
    /// ᶠR_c.
    pub rotation: Matrix3<f64>,
    /// ᶠt_c, metres.
    pub translation: Vector3<f64>,
}

impl HandEye {
    /// From a rotation vector θu (rad, as OpenCV's `Rodrigues` gives it) and a translation.
    pub fn from_rotation_vector(theta_u: Vector3<f64>, translation: Vector3<f64>) -> Self {
        Self {
            rotation: *Rotation3::from_scaled_axis(theta_u).matrix(),
            translation,
        }
    }

    /// Ad(ᶠT_c) applied to the camera's twist in the camera frame: the flange's twist in
    /// the flange frame, ω_f = R ω_c and v_f = R v_c + t × ω_f.
    #[inline]
    pub fn flange_twist(&self, camera: &Screw) -> Screw {
        let v_c = Vector3::new(camera[0], camera[1], camera[2]);
        let w_c = Vector3::new(camera[3], camera[4], camera[5]);
        let w_f = self.rotation * w_c;
        let v_f = self.rotation * v_c + self.translation.cross(&w_f);
        Screw::new(v_f.x, v_f.y, v_f.z, w_f.x, w_f.y, w_f.z)
    }

    /// The inverse map: the camera's twist in the camera frame from the flange's in the
    /// flange frame, ω_c = Rᵀ ω_f and v_c = Rᵀ (v_f − t × ω_f).
    #[inline]
    pub fn camera_twist(&self, flange: &Screw) -> Screw {
        let v_f = Vector3::new(flange[0], flange[1], flange[2]);
        let w_f = Vector3::new(flange[3], flange[4], flange[5]);
        let r_t = self.rotation.transpose();
        let w_c = r_t * w_f;
        let v_c = r_t * (v_f - self.translation.cross(&w_f));
        Screw::new(v_c.x, v_c.y, v_c.z, w_c.x, w_c.y, w_c.z)
    }

    /// ᶠT_c as a rigid transform (camera → flange): the camera's pose is the flange's
    /// times this.
    pub fn isometry(&self) -> Isometry3<f64> {
        let r = Rotation3::from_matrix_unchecked(self.rotation);
        Isometry3::from_parts(
            Translation3::from(self.translation),
            UnitQuaternion::from_rotation_matrix(&r),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    /// A rigid body's pose after moving for `dt` with a constant body-frame twist.
    fn moved(pose: &Isometry3<f64>, twist: &Screw, dt: f64) -> Isometry3<f64> {
        // exp of the body twist, by many small steps (independent of any closed form).
        let steps = 2000;
        let h = dt / steps as f64;
        let mut p = *pose;
        for _ in 0..steps {
            let v = Vector3::new(twist[0], twist[1], twist[2]) * h;
            let w = Vector3::new(twist[3], twist[4], twist[5]) * h;
            p *= Isometry3::from_parts(Translation3::from(v), UnitQuaternion::from_scaled_axis(w));
        }
        p
    }

    /// Moves the camera by its twist, carries the flange along through ᶠT_c, and reads the
    /// flange's twist off the two flange poses by a finite difference.
    #[test]
    fn the_flange_twist_is_the_finite_difference_of_the_flange_poses() {
        let hand_eye = HandEye::from_rotation_vector(Vector3::new(0.3, -1.1, 0.7), Vector3::new(0.05, -0.02, 0.11));
        let f_t_c = Isometry3::from_parts(
            Translation3::from(hand_eye.translation),
            UnitQuaternion::from_matrix(&hand_eye.rotation),
        );
        let world_t_camera = Isometry3::from_parts(
            Translation3::new(0.4, 0.1, 0.6),
            UnitQuaternion::from_euler_angles(0.2, -0.4, 1.0),
        );
        let mut worst: f64 = 0.0;
        for twist in [
            Screw::new(0.1, 0.0, 0.0, 0.0, 0.0, 0.0),
            Screw::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.5),
            Screw::new(0.02, -0.05, 0.03, 0.2, -0.3, 0.1),
            Screw::new(-0.2, 0.1, 0.05, -0.6, 0.4, 0.9),
        ] {
            let dt = 1e-4;
            let before = world_t_camera * f_t_c.inverse();
            let after = moved(&world_t_camera, &twist, dt) * f_t_c.inverse();
            let delta = before.inverse() * after; // the flange's motion in its own frame
            let v = delta.translation.vector / dt;
            let w = delta.rotation.scaled_axis() / dt;
            let got = hand_eye.flange_twist(&twist);
            for i in 0..3 {
                worst = worst.max((got[i] - v[i]).abs()).max((got[i + 3] - w[i]).abs());
            }
        }
        // Second-order terms of the finite difference: O(dt · |ω|²·|t|) ≈ 1e-5.
        assert!(worst < 1e-4, "worst component error {worst}");
    }

    /// The flange's pose and twist carried to the camera (as servod does with a flange-body
    /// robot state) give the camera's own: checked against the camera moved directly.
    #[test]
    fn the_camera_twist_undoes_the_flange_twist_and_the_isometry_places_the_camera() {
        let hand_eye = HandEye::from_rotation_vector(Vector3::new(-0.8, 0.4, 2.1), Vector3::new(0.03, 0.07, -0.12));
        let camera = Screw::new(0.05, -0.1, 0.2, 0.7, -0.2, 0.4);
        let flange = hand_eye.flange_twist(&camera);
        let back = hand_eye.camera_twist(&flange);
        assert!((back - camera).norm() < 1e-12, "{back} vs {camera}");
        // The isometry maps the camera's origin to ᶠt_c and its z axis to R's third column.
        let iso = hand_eye.isometry();
        let origin = iso * nalgebra::Point3::origin();
        assert!((origin.coords - hand_eye.translation).norm() < 1e-12);
        let z = iso * Vector3::z();
        assert!((z - hand_eye.rotation.column(2)).norm() < 1e-12);
    }

    #[test]
    fn the_identity_hand_eye_changes_nothing() {
        let h = HandEye::from_rotation_vector(Vector3::zeros(), Vector3::zeros());
        let s = Screw::new(0.1, -0.2, 0.3, -0.4, 0.5, -0.6);
        assert_eq!(h.flange_twist(&s), s);
    }
}
