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
#[path = "motion_tests.rs"]
mod tests;
