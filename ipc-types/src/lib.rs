//! The messages servod exchanges over iceoryx2 shared memory, and the default service
//! names. Every type is `#[repr(C)]`, `Copy`, self-contained (no pointers) and carries an
//! explicit `#[type_name]`, so that a peer built elsewhere — another Rust crate, C, C++ or
//! Python through ctypes — can open the same service. No math, no I/O.
//!
//! Conventions: times are CLOCK_MONOTONIC nanoseconds; pixel coordinates are (u, v) with u
//! to the right and v down; the velocity screw is `[vx, vy, vz, wx, wy, wz]` in m/s and rad/s.
//! The byte layout of each type is written in its docs and checked by tests.
#![warn(missing_docs)]

use iceoryx2::prelude::ZeroCopySend;

/// Largest number of points in a [`FeatureFrame`].
pub const MAX_POINTS: usize = 64;

/// Default service names (DESIGN.md "Data flow").
pub mod services {
    /// Tracker → servod: [`FeatureFrame`](crate::FeatureFrame).
    pub const FRAMES: &str = "servo/frames";
    /// servod → robot driver: [`VelocityCommand`](crate::VelocityCommand).
    pub const COMMANDS: &str = "robot/command";
    /// servod → monitoring: [`Status`](crate::Status).
    pub const STATUS: &str = "servo/status";
    /// Robot driver → simulated camera: [`RobotState`](crate::RobotState).
    pub const ROBOT_STATE: &str = "robot/state";
    /// Robot driver → monitoring: [`DriverHealth`](crate::DriverHealth).
    pub const DRIVER_HEALTH: &str = "robot/health";
}

/// Tracked image points of one camera frame (tracker → servod). The points are
/// undistorted: the ideal pinhole image of the camera's intrinsics (a tracker whose camera
/// has lens distortion removes it before publishing).
///
/// Layout (size 1064, align 8): `seq` u64 @0, `capture_stamp_ns` u64 @8,
/// `publish_stamp_ns` u64 @16, `valid_mask` u64 @24, `point_count` u32 @32, `reserved` u32
/// @36, `points` [[f64; 2]; 64] @40 (point i at 40 + 16 i: u then v, pixels).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("servod::FeatureFrame")]
pub struct FeatureFrame {
    /// Sequence number, strictly increasing per tracker run.
    pub seq: u64,
    /// When the image was exposed, ns (CLOCK_MONOTONIC).
    pub capture_stamp_ns: u64,
    /// When the tracker published this frame, ns (CLOCK_MONOTONIC).
    pub publish_stamp_ns: u64,
    /// Bit i set ⇔ point i was seen. Point i matches desired point i of servod's config.
    pub valid_mask: u64,
    /// Number of points the tracker sends (must equal the configured number).
    pub point_count: u32,
    /// Zero.
    pub reserved: u32,
    /// Pixel coordinates (u, v); entries with a clear valid bit are ignored.
    pub points: [[f64; 2]; MAX_POINTS],
}

impl Default for FeatureFrame {
    fn default() -> Self {
        Self {
            seq: 0,
            capture_stamp_ns: 0,
            publish_stamp_ns: 0,
            valid_mask: 0,
            point_count: 0,
            reserved: 0,
            points: [[0.0; 2]; MAX_POINTS],
        }
    }
}

/// Frame in which a [`VelocityCommand`]'s screw is expressed.
pub mod screw_frame {
    /// The current camera frame (the paper's v, eq. 23).
    pub const CAMERA: u8 = 0;
    /// The flange's twist in the flange frame, Ad(ᶠT_c) of the camera's (servod's
    /// `robot.camera_in_flange`).
    pub const FLANGE: u8 = 1;
}

/// Status codes, as carried in [`VelocityCommand::status`] and counted in [`Status`].
pub mod status_code {
    /// Normal control.
    pub const OK: u8 = 0;
    /// ‖e‖ under the configured tolerance.
    pub const CONVERGED: u8 = 1;
    /// Scaled down by a velocity or acceleration limit.
    pub const SATURATED: u8 = 2;
    /// Watchdog: ramping down or holding zero.
    pub const STALE: u8 = 3;
    /// The newest frame was rejected.
    pub const INVALID_FRAME: u8 = 4;
    /// Homography or decomposition ill-conditioned.
    pub const DEGENERATE: u8 = 5;
    /// Shutdown: zero screw.
    pub const STOPPED: u8 = 6;
    /// Motion commanded for the stall time without the error decreasing: zero screw.
    pub const STALLED: u8 = 7;
    /// The error rose above its best for the divergence time: zero screw until servod is
    /// reloaded or restarted.
    pub const DIVERGED: u8 = 8;
    /// More than one driver subscribes to the command service (two arms would follow):
    /// zero screw until servod is reloaded or restarted with one driver left.
    pub const SECOND_DRIVER: u8 = 9;
    /// Number of codes.
    pub const COUNT: usize = 10;
    /// Names, by value (as in CSV files, logs and metrics).
    pub const NAMES: [&str; COUNT] = [
        "ok",
        "converged",
        "saturated",
        "stale",
        "invalid_frame",
        "degenerate",
        "stopped",
        "stalled",
        "diverged",
        "second_driver",
    ];
}

/// A velocity command (servod → robot driver).
///
/// Layout (size 96, align 8): `seq` u64 @0, `frame_seq` u64 @8, `stamp_ns` u64 @16,
/// `valid_until_ns` u64 @24, `screw` [f64; 6] @32, `error_norm` f64 @80, `status` u8 @88,
/// `screw_frame` u8 @89, `reserved` [u8; 6] @90.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("servod::VelocityCommand")]
pub struct VelocityCommand {
    /// Command sequence number (one per loop cycle).
    pub seq: u64,
    /// seq of the newest frame servod had seen.
    pub frame_seq: u64,
    /// When the command was sent, ns (CLOCK_MONOTONIC).
    pub stamp_ns: u64,
    /// The driver must stop on its own if no newer command arrives by this time, ns.
    pub valid_until_ns: u64,
    /// `[vx, vy, vz, wx, wy, wz]`, m/s and rad/s, in the frame given by `screw_frame`. Always finite.
    pub screw: [f64; 6],
    /// ‖e‖ of the last valid frame (NaN before the first).
    pub error_norm: f64,
    /// One of [`status_code`].
    pub status: u8,
    /// One of [`screw_frame`].
    pub screw_frame: u8,
    /// Zero.
    pub reserved: [u8; 6],
}

/// Values of [`RobotState::body`]: which rigid body a robot state describes.
pub mod robot_body {
    /// Not said (a zeroed message): receivers refuse it.
    pub const UNSTATED: u8 = 0;
    /// The camera, found from the flange with the hand-eye transform the state carries.
    pub const CAMERA: u8 = 1;
    /// The robot's flange, as the robot measures it (no hand-eye transform applied).
    pub const FLANGE: u8 = 2;
    /// Names, by value.
    pub const NAMES: [&str; 3] = ["unstated", "camera", "flange"];
}

/// Pose and twist of a body on the robot (the camera or the flange, as `body` says),
/// published by a robot driver.
///
/// Layout (size 192, align 8): `seq` u64 @0, `stamp_ns` u64 @8, `position` [f64; 3] @16,
/// `orientation` [f64; 4] @40 (quaternion x, y, z, w), `twist` [f64; 6] @72,
/// `last_command_seq` u64 @120, `camera_in_flange_translation` [f64; 3] @128,
/// `camera_in_flange_rotation` [f64; 4] @152 (quaternion x, y, z, w), `body` u8 @184,
/// `reserved` [u8; 7] @185.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("servod::RobotState")]
pub struct RobotState {
    /// Sequence number.
    pub seq: u64,
    /// Time of the state, ns (CLOCK_MONOTONIC).
    pub stamp_ns: u64,
    /// The body's position in the world, metres.
    pub position: [f64; 3],
    /// The body's orientation in the world, unit quaternion (x, y, z, w).
    pub orientation: [f64; 4],
    /// The body's twist being executed, in its own frame, m/s and rad/s.
    pub twist: [f64; 6],
    /// seq of the command being executed (0 if none).
    pub last_command_seq: u64,
    /// With `body` camera: the camera's origin in the flange frame (ᶠt_c) the driver used,
    /// metres; zero otherwise.
    pub camera_in_flange_translation: [f64; 3],
    /// With `body` camera: ᶠR_c the driver used, quaternion (x, y, z, w); (0, 0, 0, 1)
    /// otherwise.
    pub camera_in_flange_rotation: [f64; 4],
    /// One of [`robot_body`].
    pub body: u8,
    /// Zero.
    pub reserved: [u8; 7],
}

/// Values of [`DriverHealth::state`].
pub mod driver_state {
    /// Connected, no motion running.
    pub const IDLE: u8 = 0;
    /// Following servod's commands.
    pub const MOVING: u8 = 1;
    /// After an error it may not recover from by itself: holding still until the operator
    /// acknowledges.
    pub const WAITING_FOR_OPERATOR: u8 = 2;
    /// Stopped by a fault (the arm brought to rest); the driver is about to exit.
    pub const FAULT: u8 = 3;
    /// Names, by value.
    pub const NAMES: [&str; 4] = ["idle", "moving", "waiting_for_operator", "fault"];
}

/// The frame a driver's published limits ([`DriverHealth::limits_frame`]) bound.
pub mod limits_frame {
    /// The driver publishes no limits.
    pub const NONE: u8 = 0;
    /// They bound camera-frame screws (`screw_frame` 0).
    pub const CAMERA: u8 = 1;
    /// They bound flange-frame twists (`screw_frame` 1).
    pub const FLANGE: u8 = 2;
    /// Names, by value.
    pub const NAMES: [&str; 3] = ["none", "camera", "flange"];
}

/// A robot driver's own counters (robot driver → monitoring), published about ten times a
/// second off its control cycle, and the limits it admits commands within (servod keeps
/// its commands inside them). The driver checks commands on its own: the counters are what
/// it refused and what the robot reported, not servod's view.
///
/// The limits, when `limits_frame` is not [`limits_frame::NONE`]: a command in that frame
/// with twist (v, ω) is admitted when ‖v + ω × `limit_point`‖ ≤ `max_linear` and
/// ‖ω‖ ≤ `max_angular` (the speed of the point the driver bounds, e.g. Franka's end
/// effector on the flange), its `valid_until` lies at most `max_validity_ns` ahead and it is
/// at most `max_age_ns` old. The driver follows the admitted twist within `max_linear_accel`
/// and `max_angular_accel` (norms of the same point's acceleration; 0: not bounded).
///
/// Layout (size 176, align 8): `seq` u64 @0, `stamp_ns` u64 @8, `pid` u64 @16, `cycles`
/// u64 @24, `late_cycles` u64 @32, `missed_periods` u64 @40, `commands_accepted` u64 @48,
/// `commands_refused` u64 @56, `reflexes` u64 @64, `recoveries` u64 @72, `faults` u64 @80,
/// `motions` u64 @88, `state` u8 @96, `limits_frame` u8 @97, `reserved` [u8; 6] @98,
/// `limit_point` [f64; 3] @104, `max_linear` f64 @128, `max_angular` f64 @136,
/// `max_linear_accel` f64 @144, `max_angular_accel` f64 @152, `max_validity_ns` u64 @160,
/// `max_age_ns` u64 @168.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("servod::DriverHealth")]
pub struct DriverHealth {
    /// Sequence number.
    pub seq: u64,
    /// When published, ns (CLOCK_MONOTONIC).
    pub stamp_ns: u64,
    /// Process id of the driver.
    pub pid: u64,
    /// Control cycles run since start.
    pub cycles: u64,
    /// Cycles the robot saw late (its time advanced by more than one period).
    pub late_cycles: u64,
    /// Periods the robot had to fill in by itself.
    pub missed_periods: u64,
    /// Commands the driver's own checks accepted.
    pub commands_accepted: u64,
    /// Commands the driver's own checks refused.
    pub commands_refused: u64,
    /// Motions the robot aborted with a reflex or a limit error.
    pub reflexes: u64,
    /// Error recoveries done.
    pub recoveries: u64,
    /// Faults that stopped the arm (a dead relay, a non-finite measured pose…).
    pub faults: u64,
    /// Velocity motions started.
    pub motions: u64,
    /// One of [`driver_state`].
    pub state: u8,
    /// One of [`limits_frame`]: the frame the limits below bound, or none published.
    pub limits_frame: u8,
    /// Zero.
    pub reserved: [u8; 6],
    /// The point whose speed `max_linear` bounds, in `limits_frame`, m.
    pub limit_point: [f64; 3],
    /// Bound on ‖v + ω × limit_point‖, m/s.
    pub max_linear: f64,
    /// Bound on ‖ω‖, rad/s.
    pub max_angular: f64,
    /// Bound on the norm of that point's acceleration while following, m/s² (0: none).
    pub max_linear_accel: f64,
    /// Bound on ‖dω/dt‖ while following, rad/s² (0: none).
    pub max_angular_accel: f64,
    /// Longest `valid_until − now` admitted, ns.
    pub max_validity_ns: u64,
    /// Oldest command admitted, ns.
    pub max_age_ns: u64,
}

mod status;
pub use status::*;

#[cfg(test)]
#[path = "layout_tests.rs"]
mod tests;
