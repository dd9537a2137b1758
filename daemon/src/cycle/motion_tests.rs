//! The robot's motion, tested: the measured displacement against the true one, states
//! refused each for its reason (another body or hand-eye included), flange states carried
//! to the camera, publishers taking over, and the fall-back to the commands.

use super::*;

const MS: u64 = 1_000_000;
const T0: u64 = 1_000 * MS;

fn rules() -> MotionRules {
    MotionRules {
        state_timeout_ns: 20 * MS,
        future_tolerance_ns: MS,
        max_speed: (1.0, 2.0),
    }
}

/// The camera moving along its optical axis z at 0.1 m/s while turning about it at
/// 0.2 rad/s (a constant body twist).
fn pose_at(t_ns: u64) -> Isometry3<f64> {
    let t = (t_ns as f64 - T0 as f64) * 1e-9;
    Isometry3::new(Vector3::new(0.0, 0.0, 0.5 + 0.1 * t), Vector3::new(0.0, 0.0, 0.2 * t))
}

fn sample(seq: u64, stamp_ns: u64) -> RobotSample {
    let p = pose_at(stamp_ns);
    let (t, q) = (p.translation.vector, p.rotation);
    RobotSample {
        publisher: 1,
        seq,
        stamp_ns,
        position: [t.x, t.y, t.z],
        orientation: [q.i, q.j, q.k, q.w],
        twist: [0.0, 0.0, 0.1, 0.0, 0.0, 0.2],
        body: Some(Body::Camera),
        camera_in_flange: ([0.0; 3], [0.0, 0.0, 0.0, 1.0]),
    }
}

/// A history of 50 states, one per ms up to T0 + 49 ms.
fn filled() -> CameraMotion {
    let mut m = CameraMotion::new(rules(), None);
    for k in 0..50 {
        m.observe(T0 + k * MS, &sample(k + 1, T0 + k * MS)).unwrap();
    }
    m
}

fn rejects(m: &mut CameraMotion, s: &RobotSample) -> RobotReject {
    m.observe(T0 + 50 * MS, s).unwrap_err()
}

#[test]
fn the_measured_displacement_is_the_true_one_between_and_after_the_states() {
    let m = filled();
    // From a capture between two states (interpolated) to a now 3 ms after the newest.
    let (from, now) = (T0 + 20 * MS + 400_000, T0 + 52 * MS);
    let (d, source) = m.displacement(from, now).unwrap();
    assert_eq!(source, MotionSource::RobotState);
    let want = pose_at(from).inverse() * pose_at(now);
    let err = (d.to_homogeneous() - want.to_homogeneous()).norm();
    assert!(err < 1e-8, "{err:e}: {d} vs {want}"); // nm and nrad
}

#[test]
fn bad_states_are_refused_each_for_its_reason_and_change_nothing() {
    let mut m = filled();
    let next = |f: &dyn Fn(&mut RobotSample)| {
        let mut s = sample(51, T0 + 50 * MS);
        f(&mut s);
        s
    };
    assert_eq!(
        rejects(&mut m, &next(&|s| s.position[1] = f64::NAN)),
        RobotReject::NonFinite
    );
    assert_eq!(
        rejects(&mut m, &next(&|s| s.twist[4] = f64::INFINITY)),
        RobotReject::NonFinite
    );
    assert_eq!(
        rejects(&mut m, &next(&|s| s.orientation[3] *= 1.01)),
        RobotReject::NotUnit
    );
    assert_eq!(rejects(&mut m, &next(&|s| s.seq = 49)), RobotReject::NotIncreasing);
    assert_eq!(
        rejects(&mut m, &next(&|s| s.stamp_ns = T0 + 49 * MS)),
        RobotReject::NotIncreasing
    );
    assert_eq!(
        rejects(&mut m, &next(&|s| s.stamp_ns = T0 + 52 * MS)),
        RobotReject::FromTheFuture
    );
    assert_eq!(
        rejects(&mut m, &next(&|s| s.publisher = 2)),
        RobotReject::SecondPublisher
    );
    assert_eq!(rejects(&mut m, &next(&|s| s.twist[0] = 1.5)), RobotReject::TooFast);
    assert_eq!(m.counters().states_used, 50);
    assert_eq!(m.counters().rejected.iter().sum::<u64>(), 8);
    assert_eq!(m.counters().last_reject, Some(RobotReject::TooFast));
    // None of them entered the history: the displacement is still the true one.
    let (d, _) = m.displacement(T0 + 10 * MS, T0 + 50 * MS).unwrap();
    let want = pose_at(T0 + 10 * MS).inverse() * pose_at(T0 + 50 * MS);
    assert!((d.to_homogeneous() - want.to_homogeneous()).norm() < 1e-9);
}

#[test]
fn a_jump_clears_the_history_so_older_frames_fall_back_to_the_commands() {
    let mut m = filled();
    let mut s = sample(51, T0 + 50 * MS);
    s.position[2] += 0.05; // 5 cm in 1 ms
    assert_eq!(rejects(&mut m, &s), RobotReject::Jump);
    // No command was dead-reckoned either: nothing covers the capture.
    assert_eq!(m.displacement(T0 + 10 * MS, T0 + 50 * MS), None);
    m.commanded(T0 + 5 * MS, &Screw::zeros());
    let (_, source) = m.displacement(T0 + 10 * MS, T0 + 50 * MS).unwrap();
    assert_eq!(source, MotionSource::Commands);
}

#[test]
fn a_new_publisher_takes_over_only_once_the_old_one_is_silent() {
    let mut m = filled();
    let mut s = sample(1, T0 + 60 * MS);
    s.publisher = 9;
    assert_eq!(m.observe(T0 + 60 * MS, &s), Err(RobotReject::SecondPublisher));
    // 21 ms after the old one's last state, the new one (seq starting again) is used,
    // and the old one's history is not mixed with it.
    s.stamp_ns = T0 + 70 * MS;
    m.observe(T0 + 70 * MS, &s).unwrap();
    assert_eq!(m.displacement(T0 + 60 * MS, T0 + 70 * MS), None);
    let mut old = sample(51, T0 + 71 * MS);
    old.publisher = 1;
    assert_eq!(m.observe(T0 + 71 * MS, &old), Err(RobotReject::SecondPublisher));
}

#[test]
fn stale_or_too_short_a_measured_history_leaves_the_commands_or_nothing() {
    let mut m = filled();
    // The newest state is 30 ms old: not fresh, and no commands were recorded.
    assert_eq!(m.displacement(T0 + 40 * MS, T0 + 79 * MS), None);
    // A capture before the oldest state: the measured history does not reach back.
    assert_eq!(m.displacement(T0 - MS, T0 + 49 * MS), None);
    // Commands at 0.2 m/s along z from T0 + 40 ms stand in for the stale measurement.
    let v = Screw::new(0.0, 0.0, 0.2, 0.0, 0.0, 0.0);
    for k in 40..=79 {
        m.commanded(T0 + k * MS, &v);
    }
    let (d, source) = m.displacement(T0 + 40 * MS, T0 + 80 * MS).unwrap();
    assert_eq!(source, MotionSource::Commands);
    assert!((d.translation.vector - Vector3::new(0.0, 0.0, 0.008)).norm() < 1e-12);
}

/// A hand-eye transform with a real rotation and offset (a camera 11 cm off the flange).
fn hand_eye() -> HandEye {
    HandEye::from_rotation_vector(Vector3::new(0.2, -0.3, 1.4), Vector3::new(0.04, -0.02, 0.11))
}

/// The flange's state when the camera is at `pose_at(stamp)`: its pose, and its body twist
/// by a finite difference of the flange's poses (independent of the adjoint servod uses).
fn flange_sample(seq: u64, stamp_ns: u64, h: &HandEye) -> RobotSample {
    let f_t_c = Isometry3::from_parts(
        Translation3::from(h.translation),
        UnitQuaternion::from_matrix(&h.rotation),
    );
    let flange = |t: u64| pose_at(t) * f_t_c.inverse();
    let (p, dt) = (flange(stamp_ns), 1_000u64);
    let d = p.inverse() * flange(stamp_ns + dt);
    let (v, w) = (d.translation.vector / 1e-6, d.rotation.scaled_axis() / 1e-6);
    let (t, q) = (p.translation.vector, p.rotation);
    RobotSample {
        publisher: 1,
        seq,
        stamp_ns,
        position: [t.x, t.y, t.z],
        orientation: [q.i, q.j, q.k, q.w],
        twist: [v.x, v.y, v.z, w.x, w.y, w.z],
        body: Some(Body::Flange),
        camera_in_flange: ([0.0; 3], [0.0, 0.0, 0.0, 1.0]),
    }
}

#[test]
fn flange_states_are_carried_to_the_camera_by_servods_hand_eye() {
    let h = hand_eye();
    let mut m = CameraMotion::new(rules(), Some(h));
    for k in 0..50 {
        m.observe(T0 + k * MS, &flange_sample(k + 1, T0 + k * MS, &h)).unwrap();
    }
    // Between the states and 3 ms past the newest (moved on by the carried twist).
    let (from, now) = (T0 + 20 * MS + 400_000, T0 + 52 * MS);
    let (d, source) = m.displacement(from, now).unwrap();
    assert_eq!(source, MotionSource::RobotState);
    let want = pose_at(from).inverse() * pose_at(now);
    let err = (d.to_homogeneous() - want.to_homogeneous()).norm();
    // The finite-difference twist's error over 3 ms stays far below a micrometre.
    assert!(err < 1e-7, "{err:e}: {d} vs {want}");
}

#[test]
fn a_state_of_another_body_or_another_hand_eye_is_refused() {
    let h = hand_eye();
    let with = |body, camera_in_flange| RobotSample {
        body,
        camera_in_flange,
        ..sample(1, T0)
    };
    let q = UnitQuaternion::from_matrix(&h.rotation);
    let servods = (
        [h.translation.x, h.translation.y, h.translation.z],
        [q.i, q.j, q.k, q.w],
    );
    let refused = |m: &mut CameraMotion, s: &RobotSample| m.observe(T0, s) == Err(RobotReject::WrongBody);
    // servod without a hand-eye cannot place the camera from a flange.
    let mut bare = CameraMotion::new(rules(), None);
    assert!(refused(&mut bare, &with(Some(Body::Flange), servods)));
    assert!(refused(&mut bare, &with(None, servods)));
    // With one, a camera found by another transform (a millimetre off, or a degree).
    let mut m = CameraMotion::new(rules(), Some(h));
    let mut off = servods;
    off.0[2] += 1e-3;
    assert!(refused(&mut m, &with(Some(Body::Camera), off)));
    let turned = q * UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 1f64.to_radians(), 0.0));
    assert!(refused(
        &mut m,
        &with(
            Some(Body::Camera),
            (servods.0, [turned.i, turned.j, turned.k, turned.w])
        )
    ));
    assert!(refused(
        &mut m,
        &with(Some(Body::Camera), ([0.0; 3], [0.0, 0.0, 0.0, 1.0]))
    ));
    assert!(refused(&mut m, &with(None, servods)));
    assert_eq!(m.counters().rejected[RobotReject::WrongBody as usize], 4);
    assert_eq!(m.counters().states_used, 0);
    // Found with servod's own transform: used.
    m.observe(T0, &with(Some(Body::Camera), servods)).unwrap();
    assert_eq!(m.counters().states_used, 1);
    // And without a hand-eye of servod's, the driver's own camera is taken as it is.
    bare.observe(T0, &with(Some(Body::Camera), servods)).unwrap();
}
