//! Frames fused across time through the camera's measured motion (DESIGN.md, "What a run
//! knows"): the target is static and the robot reports how the camera moved between two
//! captures, so the task state of the earlier frame, propagated to the later capture
//! (propagation.rs), predicts the later frame's task state up to the tracker's noise. A
//! weighted mean of prediction and measurement then averages the noise of many frames
//! without the lag a filter of the screw itself would add: nothing of the motion is
//! averaged away, only what the frames disagree on.
//!
//! With weight w for the new frame, white noise of variance σ² per frame leaves
//! w σ² / (2 − w) in the fused state (an exponential mean); w = 1 is the one-frame law.
//!
//! What is averaged is what the scene fixes, in the later frame: the reference point
//! P = ρ₁ (x, y, 1) (eq. 8, in units of d*), the rotation of eq. (19) (on the rotation group:
//! the prediction turned by w of its angle to the measurement), the plane's normal n and
//! r = d/d* (eq. 7), and Z*/d* through ρ₂/ρ₁ = d*/Z* (eqs. 8–9). e follows from them.

use nalgebra::{Rotation3, Vector2, Vector3, Vector6};

use super::rotation::theta_u;
use super::task_function::TaskState;

/// The weighted mean of a predicted and a measured task state of the same capture: weight
/// `w` in (0, 1] for the measurement. `None` if the mean is not a valid task state (a
/// point or the plane behind the camera, non-finite values).
pub fn fuse(predicted: &TaskState, measured: &TaskState, w: f64) -> Option<TaskState> {
    // A non-finite rotation vector would turn into the identity below, not into NaN.
    let finite = |t: &TaskState| {
        t.e.iter()
            .chain(t.m.iter())
            .chain(t.normal.iter())
            .all(|v| v.is_finite())
            && [t.r, t.rho1, t.rho2].iter().all(|v| v.is_finite())
    };
    if !(finite(predicted) && finite(measured) && w > 0.0 && w <= 1.0) {
        return None;
    }
    let mean = |a: f64, b: f64| (1.0 - w) * a + w * b;
    let point = |t: &TaskState| Vector3::new(t.m.x, t.m.y, 1.0) * t.rho1;
    let p = point(predicted) * (1.0 - w) + point(measured) * w;
    if !(p.z > 0.0) {
        return None;
    }
    let m = Vector2::new(p.x / p.z, p.y / p.z);
    let rho1 = p.z;
    let rho2 = rho1 * mean(predicted.rho2 / predicted.rho1, measured.rho2 / measured.rho1);
    // θu is of Rᵀ (F → F*, task_function.rs); the mean is taken on the rotations themselves.
    let rotation = |t: &TaskState| Rotation3::from_scaled_axis(Vector3::new(t.e[3], t.e[4], t.e[5]));
    let (a, b) = (rotation(predicted), rotation(measured));
    let toward = Rotation3::from_scaled_axis((a.inverse() * b).scaled_axis() * w);
    let tu = theta_u((a * toward).matrix());
    let normal = (predicted.normal * (1.0 - w) + measured.normal * w).try_normalize(1e-9)?;
    let r = mean(predicted.r, measured.r);
    // m* is the configuration's, the same in both.
    let m_star = measured.m - Vector2::new(measured.e[0], measured.e[1]);
    let e = Vector6::new(m.x - m_star.x, m.y - m_star.y, rho2.ln(), tu.x, tu.y, tu.z);
    let valid = e.iter().all(|v| v.is_finite()) && rho1 > 0.0 && rho2 > 0.0 && r > 0.0;
    valid.then_some(TaskState {
        e,
        m,
        r,
        rho1,
        rho2,
        normal,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    // The task state of a pose, from the definitions.
    use crate::core::propagation::tests::truth;
    use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};

    const D_STAR: f64 = 0.6;

    fn pose(t: (f64, f64, f64), r: (f64, f64, f64)) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(t.0, t.1, t.2),
            UnitQuaternion::from_scaled_axis(Vector3::new(r.0, r.1, r.2)),
        )
    }

    #[test]
    fn agreeing_states_fuse_to_the_same_state_at_any_weight() {
        let p_star = Point3::new(0.04, -0.02, D_STAR);
        let t = truth(&pose((0.05, -0.03, -0.2), (0.2, -0.3, 0.4)), &p_star, D_STAR);
        for w in [1e-3, 0.25, 0.5, 1.0] {
            let f = fuse(&t, &t, w).unwrap();
            assert!((f.e - t.e).norm() < 1e-14, "{w}: {:?} vs {:?}", f.e, t.e);
            assert!((f.m - t.m).norm() < 1e-15 && (f.rho2 - t.rho2).abs() < 1e-15);
            assert!((f.normal - t.normal).norm() < 1e-15 && (f.r - t.r).abs() < 1e-15);
        }
    }

    #[test]
    fn weight_one_is_the_measurement_and_the_rotation_moves_by_its_share_of_the_angle() {
        let p_star = Point3::new(0.0, 0.03, D_STAR);
        let a = truth(&pose((0.02, 0.0, -0.1), (0.0, 0.0, 0.3)), &p_star, D_STAR);
        let b = truth(&pose((0.03, -0.01, -0.12), (0.0, 0.0, 0.5)), &p_star, D_STAR);
        let one = fuse(&a, &b, 1.0).unwrap();
        assert!((one.e - b.e).norm() < 1e-14);
        // About one axis the rotations' mean is the mean of their angles.
        let quarter = fuse(&a, &b, 0.25).unwrap();
        assert!((quarter.e[5] - (0.3 + 0.25 * 0.2)).abs() < 1e-14, "{}", quarter.e[5]);
        assert!(quarter.e[3].abs() < 1e-15 && quarter.e[4].abs() < 1e-15);
    }

    #[test]
    fn the_mean_of_many_noisy_frames_of_one_pose_is_nearer_the_truth_than_a_frame() {
        // The exponential mean of independent noisy measurements of one state: its error
        // variance tends to w / (2 − w) of one frame's (here w = 0.2: 0.11, RMS 0.33).
        let p_star = Point3::new(0.03, 0.01, D_STAR);
        let camera = pose((0.01, 0.02, -0.05), (0.05, -0.08, 0.1));
        let want = truth(&camera, &p_star, D_STAR);
        let mut state: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut noise = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let (mut fused, mut one_sq, mut fused_sq, w) = (want, 0.0, 0.0, 0.2);
        for k in 0..4000 {
            let seen = pose(
                (0.01 + 0.004 * noise(), 0.02 + 0.004 * noise(), -0.05),
                (0.05, -0.08 + 0.01 * noise(), 0.1),
            );
            let measured = truth(&seen, &p_star, D_STAR);
            fused = fuse(&fused, &measured, w).unwrap();
            if k >= 100 {
                one_sq += (measured.e - want.e).norm_squared();
                fused_sq += (fused.e - want.e).norm_squared();
            }
        }
        let ratio = (fused_sq / one_sq).sqrt();
        assert!((0.28..0.38).contains(&ratio), "RMS ratio {ratio}");
    }

    #[test]
    fn a_mean_behind_the_camera_is_none() {
        let p_star = Point3::new(0.0, 0.0, D_STAR);
        let good = truth(&Isometry3::identity(), &p_star, D_STAR);
        let mut bad = good;
        bad.rho1 = -3.0;
        assert!(fuse(&good, &bad, 0.5).is_none());
        bad = good;
        bad.e[3] = f64::NAN;
        assert!(fuse(&good, &bad, 0.5).is_none());
    }
}
