//! What the loop knows of the camera's motion (DESIGN.md, "What a run knows"): a short,
//! fixed-size history of the camera's pose measured by the robot (robot state), checked
//! with servod's own rules, and the same history dead-reckoned from the screws servod sent.
//! The pipeline asks it how far the camera moved between a frame's capture and now.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::core::hand_eye::HandEye;
use crate::core::Screw;
use crate::cycle::pose_history::PoseHistory;

/// The rigid body a robot state describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Body {
    /// The camera, placed by the driver with the hand-eye transform the state carries.
    Camera,
    /// The robot's flange, as measured.
    Flange,
}

/// One robot state as the loop sees it (copied off the bus, not yet checked).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotSample {
    /// The publisher's iceoryx2 id (the service allows one; servod checks on its own).
    pub publisher: u128,
    /// Sequence number.
    pub seq: u64,
    /// Time of the state, CLOCK_MONOTONIC ns.
    pub stamp_ns: u64,
    /// The body's position in the robot's world, metres.
    pub position: [f64; 3],
    /// The body's orientation, quaternion (x, y, z, w).
    pub orientation: [f64; 4],
    /// The body's twist, in its own frame, m/s and rad/s.
    pub twist: [f64; 6],
    /// Which body (`None`: unstated, or a value servod does not know).
    pub body: Option<Body>,
    /// With the camera body: the ᶠt_c (m) and ᶠR_c (quaternion x, y, z, w) the driver used.
    pub camera_in_flange: ([f64; 3], [f64; 4]),
}

impl RobotSample {
    /// A camera-body state of `pose` (camera → world) and body `twist`, from a driver that
    /// found the camera with no hand-eye transform of its own (it simulates or tracks the
    /// camera itself).
    pub fn camera(publisher: u128, seq: u64, stamp_ns: u64, pose: &Isometry3<f64>, twist: [f64; 6]) -> Self {
        let (t, q) = (pose.translation.vector, pose.rotation);
        Self {
            publisher,
            seq,
            stamp_ns,
            position: [t.x, t.y, t.z],
            orientation: [q.i, q.j, q.k, q.w],
            twist,
            body: Some(Body::Camera),
            camera_in_flange: ([0.0; 3], [0.0, 0.0, 0.0, 1.0]),
        }
    }
}

/// Why a robot state was not used. The discriminant is the counter slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[repr(u8)]
pub enum RobotReject {
    /// A position, orientation or twist value is NaN or infinite.
    #[error("non-finite value")]
    NonFinite = 0,
    /// The orientation is not a unit quaternion (|‖q‖ − 1| > 1e-6).
    #[error("orientation not a unit quaternion")]
    NotUnit = 1,
    /// seq or stamp did not increase.
    #[error("sequence number or stamp did not increase")]
    NotIncreasing = 2,
    /// Stamped later than now.
    #[error("stamp in the future")]
    FromTheFuture = 3,
    /// The pose moved further since the previous state than the robot can move.
    #[error("moved further than the speed bound allows")]
    Jump = 4,
    /// Sent by a publisher other than the one in use (while that one is alive).
    #[error("from a second publisher")]
    SecondPublisher = 5,
    /// The twist is beyond the speed bound.
    #[error("twist beyond the speed bound")]
    TooFast = 6,
    /// The state describes a body servod cannot place the camera from: unstated, the
    /// flange without servod's hand-eye, or the camera found with another hand-eye.
    #[error("describes another body, or the camera by another hand-eye, than servod's configuration")]
    WrongBody = 7,
}

impl RobotReject {
    /// Number of counter slots (the wire's names, one per slot).
    pub const COUNT: usize = ipc_types::robot_reject::NAMES.len();
}

// The wire has a slot for every reason, and the sources are the wire's, value for value.
const _: () = {
    assert!(
        RobotReject::COUNT <= ipc_types::robot_reject::COUNT
            && RobotReject::WrongBody as usize + 1 == RobotReject::COUNT
    );
    use ipc_types::compensation_source as w;
    assert!(MotionSource::Off as u8 == w::OFF && MotionSource::RobotState as u8 == w::ROBOT_STATE);
    assert!(MotionSource::Commands as u8 == w::COMMANDS && MotionSource::Unavailable as u8 == w::UNAVAILABLE);
};

/// Where the displacement since a frame's capture came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum MotionSource {
    /// No compensation configured, or the law has none (the 2D and 3D laws).
    #[default]
    Off = 0,
    /// The robot's measured camera pose.
    RobotState = 1,
    /// servod's own commanded screws (no fresh robot state).
    Commands = 2,
    /// Wanted but not possible this cycle (no history covers the frame's capture, or the
    /// propagation failed): the frame is used as taken.
    Unavailable = 3,
}

/// The checks and bounds a robot state must meet.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionRules {
    /// A robot state older than this is not fresh: the commanded screws stand in, ns.
    pub state_timeout_ns: u64,
    /// Clock skew tolerated for stamps ahead of now, ns.
    pub future_tolerance_ns: u64,
    /// The fastest the camera can move, m/s and rad/s (norms): faster twists or jumps
    /// between states are refused.
    pub max_speed: (f64, f64),
}

/// Counters of the robot states seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MotionCounters {
    /// Robot states accepted into the history.
    pub states_used: u64,
    /// Refusals per [`RobotReject`].
    pub rejected: [u64; RobotReject::COUNT],
    /// The last refusal (none yet: `None`).
    pub last_reject: Option<RobotReject>,
}

/// The camera's motion as measured and as commanded.
#[derive(Debug, Clone)]
pub struct CameraMotion {
    rules: MotionRules,
    /// servod's ᶠT_c (with its quaternion, for comparing a camera-body state's).
    hand_eye: Option<(HandEye, Isometry3<f64>)>,
    measured: PoseHistory,
    /// The latest accepted state's twist (for the few ms between it and now).
    measured_twist: Screw,
    owner: Option<u128>,
    last_seq: u64,
    commanded: PoseHistory,
    /// The last command: when it was sent, the dead-reckoned pose then, its screw.
    reckoned: Option<(u64, Isometry3<f64>, Screw)>,
    counters: MotionCounters,
}

/// The first-order pose change of a body twist over `dt` seconds (exact enough over one
/// cycle: the error is O(dt²) of a millisecond's motion).
fn step(twist: &Screw, dt: f64) -> Isometry3<f64> {
    Isometry3::new(
        Vector3::new(twist[0], twist[1], twist[2]) * dt,
        Vector3::new(twist[3], twist[4], twist[5]) * dt,
    )
}

fn too_fast(linear: f64, angular: f64, max: (f64, f64)) -> bool {
    !(linear <= max.0 && angular <= max.1)
}

impl CameraMotion {
    /// Nothing known yet. `hand_eye` is servod's own ᶠT_c: a flange-body state is carried
    /// to the camera by it, and a camera-body state must have been found with it.
    pub fn new(rules: MotionRules, hand_eye: Option<HandEye>) -> Self {
        Self {
            rules,
            hand_eye: hand_eye.map(|h| (h, h.isometry())),
            measured: PoseHistory::default(),
            measured_twist: Screw::zeros(),
            owner: None,
            last_seq: 0,
            commanded: PoseHistory::default(),
            reckoned: None,
            counters: MotionCounters::default(),
        }
    }

    /// New bounds and timeout (a reload); the histories are kept.
    pub fn set_rules(&mut self, rules: MotionRules) {
        self.rules = rules;
    }

    /// Counters since start.
    pub fn counters(&self) -> &MotionCounters {
        &self.counters
    }

    /// Checks a robot state and, if it passes, adds it to the measured history.
    pub fn observe(&mut self, now_ns: u64, s: &RobotSample) -> Result<(), RobotReject> {
        let r = self.check(now_ns, s);
        match r {
            Ok((pose, twist)) => {
                self.measured.push(s.stamp_ns, pose);
                self.measured_twist = twist;
                self.last_seq = s.seq;
                self.counters.states_used += 1;
            }
            Err(e) => {
                self.counters.rejected[e as usize] += 1;
                self.counters.last_reject = Some(e);
            }
        }
        r.map(|_| ())
    }

    fn check(&mut self, now_ns: u64, s: &RobotSample) -> Result<(Isometry3<f64>, Screw), RobotReject> {
        let newest = self.measured.newest();
        let owner_alive = newest.is_some_and(|(t, _)| now_ns.saturating_sub(t) <= self.rules.state_timeout_ns);
        if self.owner.is_some_and(|o| o != s.publisher) {
            if owner_alive {
                return Err(RobotReject::SecondPublisher);
            }
            // The old publisher fell silent (a restarted driver): the new one takes over,
            // and nothing measured by the old one is compared with it.
            self.measured.clear();
            self.last_seq = 0;
        }
        let (h_t, h_q) = &s.camera_in_flange;
        let values = s
            .position
            .iter()
            .chain(&s.orientation)
            .chain(&s.twist)
            .chain(h_t)
            .chain(h_q);
        if !values.clone().all(|v| v.is_finite()) {
            return Err(RobotReject::NonFinite);
        }
        let [x, y, z, w] = s.orientation;
        let q = Quaternion::new(w, x, y, z);
        if (q.norm() - 1.0).abs() > 1e-6 {
            return Err(RobotReject::NotUnit);
        }
        if s.stamp_ns > now_ns.saturating_add(self.rules.future_tolerance_ns) {
            return Err(RobotReject::FromTheFuture);
        }
        let fresh_owner = self.owner != Some(s.publisher) || self.measured.newest().is_none();
        if !fresh_owner && (s.seq <= self.last_seq || newest.is_some_and(|(t, _)| s.stamp_ns <= t)) {
            return Err(RobotReject::NotIncreasing);
        }
        let measured = Isometry3::from_parts(
            Translation3::new(s.position[0], s.position[1], s.position[2]),
            UnitQuaternion::new_unchecked(q),
        );
        let (pose, twist) = self.camera_of(s, measured).ok_or(RobotReject::WrongBody)?;
        let max = self.rules.max_speed;
        if too_fast(twist.fixed_rows::<3>(0).norm(), twist.fixed_rows::<3>(3).norm(), max) {
            return Err(RobotReject::TooFast);
        }
        if let Some((t, before)) = self.measured.newest().filter(|_| !fresh_owner) {
            let dt = (s.stamp_ns - t) as f64 * 1e-9;
            let d = before.inverse() * pose;
            // Twice the bound plus a millimetre and a milliradian: sampling jitter and
            // rounding never look like a jump.
            let (lin, ang) = (d.translation.vector.norm(), d.rotation.angle());
            if lin > 2.0 * max.0 * dt + 1e-3 || ang > 2.0 * max.1 * dt + 1e-3 {
                // The states before the jump no longer describe this pose's motion.
                self.measured.clear();
                return Err(RobotReject::Jump);
            }
        }
        self.owner = Some(s.publisher);
        Ok((pose, twist))
    }

    /// The camera's pose and twist from a state of `measured` pose, or `None` if servod's
    /// configuration cannot place the camera from it (DESIGN.md, "Conventions": one
    /// hand-eye, servod's, decides where the camera is).
    fn camera_of(&self, s: &RobotSample, measured: Isometry3<f64>) -> Option<(Isometry3<f64>, Screw)> {
        let twist = Screw::from_column_slice(&s.twist);
        match (s.body, &self.hand_eye) {
            (Some(Body::Flange), Some((h, f_t_c))) => Some((measured * f_t_c, h.camera_twist(&twist))),
            (Some(Body::Camera), None) => Some((measured, twist)),
            (Some(Body::Camera), Some((_, f_t_c))) => {
                // Found with servod's transform, up to the rounding of its wire form.
                let ([x, y, z], [qx, qy, qz, qw]) = s.camera_in_flange;
                let q = Quaternion::new(qw, qx, qy, qz);
                let same_t = (Vector3::new(x, y, z) - f_t_c.translation.vector).norm() <= 1e-6;
                let same_r = (q.norm() - 1.0).abs() <= 1e-6
                    && UnitQuaternion::new_unchecked(q).angle_to(&f_t_c.rotation) <= 1e-6;
                (same_t && same_r).then_some((measured, twist))
            }
            _ => None,
        }
    }

    /// Dead-reckons the screw sent at `now_ns` (camera frame), executed until the next one.
    pub fn commanded(&mut self, now_ns: u64, sent: &Screw) {
        let pose = match self.reckoned {
            Some((t, _, _)) if now_ns <= t => return,
            Some((t, p, held)) => p * step(&held, (now_ns - t) as f64 * 1e-9),
            None => Isometry3::identity(),
        };
        self.commanded.push(now_ns, pose);
        self.reckoned = Some((now_ns, pose, *sent));
    }

    /// Forgets the dead-reckoned history (the commands no longer say where the camera is:
    /// servod was stopped, or the pipeline reset).
    pub fn forget_commands(&mut self) {
        self.commanded.clear();
        self.reckoned = None;
    }

    /// The camera's displacement from `from_ns` (a frame's capture) to `now_ns` (now, or a
    /// later capture): the later camera's pose in the earlier one's frame. Measured when a
    /// robot state fresh at `now_ns` exists and the history reaches back to `from_ns`; else
    /// dead-reckoned from the commands; else `None`.
    pub fn displacement(&self, from_ns: u64, now_ns: u64) -> Option<(Isometry3<f64>, MotionSource)> {
        let measured = self
            .measured
            .newest()
            .filter(|(t, _)| now_ns.saturating_sub(*t) <= self.rules.state_timeout_ns)
            .and_then(|(t, newest)| {
                // Between states: interpolated; after the newest: moved on by its twist.
                let at = |when: u64| match when <= t {
                    true => self.measured.at(when),
                    false => Some(newest * step(&self.measured_twist, (when - t) as f64 * 1e-9)),
                };
                Some((at(from_ns)?.inverse() * at(now_ns)?, MotionSource::RobotState))
            });
        measured.or_else(|| {
            let (t, pose, held) = self.reckoned?;
            let at = |when: u64| match when <= t {
                true => self.commanded.at(when),
                false => Some(pose * step(&held, (when - t) as f64 * 1e-9)),
            };
            Some((at(from_ns)?.inverse() * at(now_ns)?, MotionSource::Commands))
        })
    }
}

#[cfg(test)]
mod tests {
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
}
