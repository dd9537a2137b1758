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
    /// Number of codes.
    pub const COUNT: usize = 8;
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

/// Pose and twist of the camera, published by a (simulated) robot driver.
///
/// Layout (size 128, align 8): `seq` u64 @0, `stamp_ns` u64 @8, `position` [f64; 3] @16,
/// `orientation` [f64; 4] @40 (quaternion x, y, z, w), `twist` [f64; 6] @72,
/// `last_command_seq` u64 @120.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("servod::RobotState")]
pub struct RobotState {
    /// Sequence number.
    pub seq: u64,
    /// Time of the state, ns (CLOCK_MONOTONIC).
    pub stamp_ns: u64,
    /// Camera position in the world, metres.
    pub position: [f64; 3],
    /// Camera orientation in the world, unit quaternion (x, y, z, w).
    pub orientation: [f64; 4],
    /// Camera twist being executed, body frame, m/s and rad/s.
    pub twist: [f64; 6],
    /// seq of the command being executed (0 if none).
    pub last_command_seq: u64,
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

/// A robot driver's own counters (robot driver → monitoring), published about once a
/// second off its control cycle. The driver checks commands on its own: these count what
/// it refused and what the robot reported, not servod's view.
///
/// Layout (size 104, align 8): `seq` u64 @0, `stamp_ns` u64 @8, `pid` u64 @16, `cycles`
/// u64 @24, `late_cycles` u64 @32, `missed_periods` u64 @40, `commands_accepted` u64 @48,
/// `commands_refused` u64 @56, `reflexes` u64 @64, `recoveries` u64 @72, `faults` u64 @80,
/// `motions` u64 @88, `state` u8 @96, `reserved` [u8; 7] @97.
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
    /// Zero.
    pub reserved: [u8; 7],
}

/// Values of [`Status::compensation_source`]: how a frame was brought to now.
pub mod compensation_source {
    /// Not compensated (configured off, or a law without a task state).
    pub const OFF: u8 = 0;
    /// With the camera's motion measured by the robot.
    pub const ROBOT_STATE: u8 = 1;
    /// With servod's own commanded screws (no fresh robot state).
    pub const COMMANDS: u8 = 2;
    /// Wanted, but no history covered the frame's capture: used as taken.
    pub const UNAVAILABLE: u8 = 3;
    /// Names, by value.
    pub const NAMES: [&str; 4] = ["off", "robot state", "commands", "unavailable"];
}

/// Slots of [`Status::robot_rejects`]: why servod refused a robot state.
pub mod robot_reject {
    /// Slots (one spare).
    pub const COUNT: usize = 8;
    /// Names of the slots in use.
    pub const NAMES: [&str; 7] = [
        "non_finite",
        "not_unit",
        "not_increasing",
        "from_the_future",
        "jump",
        "second_publisher",
        "too_fast",
    ];
}

/// Indices of the histograms summarized in [`Status::percentiles_ns`].
pub mod histogram {
    /// Wake-up latency: actual wake time − deadline.
    pub const WAKEUP_LATENCY: usize = 0;
    /// Compute time of one cycle (receive → send).
    pub const COMPUTE: usize = 1;
    /// Frame age at send: capture stamp → command sent.
    pub const FRAME_AGE: usize = 2;
    /// Tracker publish stamp → command sent.
    pub const PUBLISH_TO_SEND: usize = 3;
    /// Period between successive wake-ups.
    pub const PERIOD: usize = 4;
    /// Number of histograms.
    pub const COUNT: usize = 5;
    /// Percentiles reported, in order (the last is the maximum).
    pub const PERCENTILES: [f64; 6] = [50.0, 90.0, 99.0, 99.9, 99.99, 100.0];
    /// Number of fixed buckets in [`Status::bucket_counts`](crate::Status::bucket_counts).
    pub const BUCKETS: usize = 20;
    /// Upper bounds of the fixed buckets, ns: fine where wake-ups live (µs), and around the
    /// frame ages a camera gives (tens of ms), so that a p99 against 100 ms is well resolved.
    pub const BUCKET_BOUNDS_NS: [u64; BUCKETS] = [
        5_000,
        10_000,
        20_000,
        50_000,
        100_000,
        200_000,
        500_000,
        1_000_000,
        2_000_000,
        5_000_000,
        10_000_000,
        20_000_000,
        40_000_000,
        60_000_000,
        80_000_000,
        100_000_000,
        120_000_000,
        150_000_000,
        200_000_000,
        500_000_000,
    ];
    /// Names, by index (as in servod's HDR interval log and in metrics).
    pub const NAMES: [&str; COUNT] = ["wakeup", "compute", "frame_age", "publish_to_send", "period"];
}

/// Number of frame-rejection and step-failure reasons counted in [`Status::reason_counts`].
pub const REASON_COUNT: usize = 16;

/// The slots of [`Status::reason_counts`].
pub mod reason {
    /// Names, by slot.
    pub const NAMES: [&str; crate::REASON_COUNT] = [
        "wrong_point_count",
        "non_finite",
        "out_of_range",
        "too_few_points",
        "reference_point_missing",
        "seq_not_increasing",
        "from_the_future",
        "too_old",
        "frozen",
        "stalled",
        "structure_refuted",
        "homography_degenerate",
        "decomposition_singular",
        "no_admissible_decomposition",
        "behind_plane",
        "non_finite_output",
    ];
}

/// The values of [`Status::normal_star_source`].
pub mod normal_star_source {
    /// No n* constrains the fit (none configured, or a non-planar target).
    pub const NONE: u8 = 0;
    /// The configured `target.normal_star` constrains every frame's fit.
    pub const PRIOR: u8 = 1;
    /// The configured n* stopped fitting and was refuted: the fit is unconstrained.
    pub const PRIOR_REFUTED: u8 = 2;
    /// n* is being learned from the frames; not yet known well enough to constrain the fit.
    pub const LEARNING: u8 = 3;
    /// The n* learned over the run constrains every frame's fit.
    pub const LEARNED: u8 = 4;
    /// Learned n* refuted again and again: no longer learned; the fit is unconstrained.
    pub const LEARNED_REFUTED: u8 = 5;
    /// Names, by value.
    pub const NAMES: [&str; 6] = [
        "none",
        "prior",
        "prior refuted",
        "learning",
        "learned",
        "learned refuted",
    ];
}

/// The bits of [`Status::rt_flags`].
pub mod rt_flags {
    /// The loop thread runs under SCHED_FIFO.
    pub const FIFO: u8 = 1 << 0;
    /// mlockall succeeded.
    pub const MEMORY_LOCKED: u8 = 1 << 1;
    /// The loop thread is pinned to its configured core.
    pub const PINNED: u8 = 1 << 2;
    /// The loop thread's allocations are being counted (servod's allocator is installed).
    pub const ALLOCATIONS_COUNTED: u8 = 1 << 3;
    /// A PM QoS request limits the CPUs' idle-state exit latency (`run.cpu_dma_latency_us`).
    pub const IDLE_LIMITED: u8 = 1 << 4;
}

/// Periodic state of servod (servod → monitoring), published off the real-time path.
///
/// Layout (size 1616, align 8): `seq` u64 @0, `stamp_ns` u64 @8, `config_hash` u64 @16,
/// `cycles` u64 @24, `overruns` u64 @32, `missed_slots` u64 @40, `frames_seen` u64 @48,
/// `frames_used` u64 @56, `seq_gaps` u64 @64, `command_subscribers` u64 @72,
/// `loop_rate_hz` f64 @80, `error_norm` f64 @88, `status_counts` [u64; 8] @96,
/// `reason_counts` [u64; 16] @160, `percentiles_ns` [[u64; 6]; 5] @288,
/// `histogram_counts` [u64; 5] @528, `last_screw` [f64; 6] @568, `last_status` u8 @616,
/// `rt_flags` u8 @617, `reference_point` u8 @618, `frame_publishers` u8 @619, `command_publishers` u8 @620, `normal_star_source` u8 @621, `compensation_source` u8 @622, `last_robot_reject` u8 @623, `uptime_ns` u64 @624, `reloads` u64 @632,
/// `reloads_refused` u64 @640, `interval_cycles` u64 @648, `interval_overruns` u64 @656,
/// `pid` u64 @664, `rt_heap_allocations` u64 @672, `rt_pool_allocations` u64 @680,
/// `compensated_age_ns` u64 @688, `robot_states_used` u64 @696, `robot_rejects` [u64; 8] @704,
/// `normal_star_sigma_rad` f64 @768, `bucket_counts` [[u64; 20]; 5] @776,
/// `histogram_sums_ns` [u64; 5] @1576.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("servod::Status")]
pub struct Status {
    /// Status sequence number.
    pub seq: u64,
    /// When published, ns.
    pub stamp_ns: u64,
    /// FNV-1a hash of the configuration file in use.
    pub config_hash: u64,
    /// Loop cycles since start.
    pub cycles: u64,
    /// Cycles that woke more than one period late.
    pub overruns: u64,
    /// Slots skipped because of overruns.
    pub missed_slots: u64,
    /// Frames received.
    pub frames_seen: u64,
    /// Frames that produced a fresh screw.
    pub frames_used: u64,
    /// Tracker sequence numbers never seen.
    pub seq_gaps: u64,
    /// Subscribers currently connected to the command service (0: nobody listens).
    pub command_subscribers: u64,
    /// Measured loop rate over the last report interval, Hz.
    pub loop_rate_hz: f64,
    /// ‖e‖ of the last valid frame.
    pub error_norm: f64,
    /// Commands sent per [`status_code`] (8 slots, all used).
    pub status_counts: [u64; 8],
    /// Rejections per reason (servod's `status::Reason::index`).
    pub reason_counts: [u64; REASON_COUNT],
    /// For each [`histogram`], the [`histogram::PERCENTILES`], ns, since start.
    pub percentiles_ns: [[u64; 6]; histogram::COUNT],
    /// Samples in each histogram.
    pub histogram_counts: [u64; histogram::COUNT],
    /// The last screw sent.
    pub last_screw: [f64; 6],
    /// Status of the last command.
    pub last_status: u8,
    /// The [`rt_flags`] bits: SCHED_FIFO, memory locked, pinned, allocations counted, idle
    /// latency limited.
    pub rt_flags: u8,
    /// The reference point in use (the configured one unless D's reference switch moved it).
    pub reference_point: u8,
    /// Publishers on the frame service now (1 with a tracker; never more: the service
    /// allows one). Saturates at 255.
    pub frame_publishers: u8,
    /// Publishers on the command service now (servod itself: 1). Saturates at 255.
    pub command_publishers: u8,
    /// Where the n* that constrains a planar target's homography comes from: one of
    /// [`normal_star_source`].
    pub normal_star_source: u8,
    /// How the last command's frame was brought from its capture to now: one of
    /// [`compensation_source`].
    pub compensation_source: u8,
    /// The last reason a robot state was refused: 0 none yet, else 1 + its slot in
    /// [`robot_reject`].
    pub last_robot_reject: u8,
    /// Time since the loop started, ns.
    pub uptime_ns: u64,
    /// Accepted SIGHUP reloads.
    pub reloads: u64,
    /// Refused SIGHUP reloads.
    pub reloads_refused: u64,
    /// Cycles in the last report interval.
    pub interval_cycles: u64,
    /// Overruns in the last report interval.
    pub interval_overruns: u64,
    /// Process id of servod.
    pub pid: u64,
    /// Heap allocations made by the loop thread since the loop started (should stay 0).
    pub rt_heap_allocations: u64,
    /// Allocations of the loop thread served by servod's preallocated pool (iceoryx2's
    /// per-loan `Arc`).
    pub rt_pool_allocations: u64,
    /// The frame age the last command's compensation covered, ns (0 when none).
    pub compensated_age_ns: u64,
    /// Robot states accepted for the compensation.
    pub robot_states_used: u64,
    /// Robot states refused, per [`robot_reject`] slot.
    pub robot_rejects: [u64; robot_reject::COUNT],
    /// How well the n* in use is known: the learned n*'s 1-σ angular uncertainty, rad
    /// (0 for a configured n*, +∞ while nothing is known).
    pub normal_star_sigma_rad: f64,
    /// For each [`histogram`], the samples at or below each of
    /// [`histogram::BUCKET_BOUNDS_NS`] since start (cumulative, as Prometheus buckets are;
    /// the +∞ bucket is [`Status::histogram_counts`]).
    pub bucket_counts: [[u64; histogram::BUCKETS]; histogram::COUNT],
    /// For each [`histogram`], the sum of its samples since start, ns.
    pub histogram_sums_ns: [u64; histogram::COUNT],
}

impl Default for Status {
    fn default() -> Self {
        // All-zero is a valid Status.
        Self {
            seq: 0,
            stamp_ns: 0,
            config_hash: 0,
            cycles: 0,
            overruns: 0,
            missed_slots: 0,
            frames_seen: 0,
            frames_used: 0,
            seq_gaps: 0,
            command_subscribers: 0,
            loop_rate_hz: 0.0,
            error_norm: 0.0,
            status_counts: [0; 8],
            reason_counts: [0; REASON_COUNT],
            percentiles_ns: [[0; 6]; histogram::COUNT],
            histogram_counts: [0; histogram::COUNT],
            last_screw: [0.0; 6],
            last_status: 0,
            rt_flags: 0,
            reference_point: 0,
            frame_publishers: 0,
            command_publishers: 0,
            normal_star_source: 0,
            compensation_source: 0,
            last_robot_reject: 0,
            uptime_ns: 0,
            reloads: 0,
            reloads_refused: 0,
            interval_cycles: 0,
            interval_overruns: 0,
            pid: 0,
            rt_heap_allocations: 0,
            rt_pool_allocations: 0,
            compensated_age_ns: 0,
            robot_states_used: 0,
            robot_rejects: [0; robot_reject::COUNT],
            normal_star_sigma_rad: f64::INFINITY,
            bucket_counts: [[0; histogram::BUCKETS]; histogram::COUNT],
            histogram_sums_ns: [0; histogram::COUNT],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, offset_of, size_of};

    #[test]
    fn feature_frame_layout_is_as_documented() {
        assert_eq!((size_of::<FeatureFrame>(), align_of::<FeatureFrame>()), (1064, 8));
        assert_eq!(offset_of!(FeatureFrame, seq), 0);
        assert_eq!(offset_of!(FeatureFrame, capture_stamp_ns), 8);
        assert_eq!(offset_of!(FeatureFrame, publish_stamp_ns), 16);
        assert_eq!(offset_of!(FeatureFrame, valid_mask), 24);
        assert_eq!(offset_of!(FeatureFrame, point_count), 32);
        assert_eq!(offset_of!(FeatureFrame, reserved), 36);
        assert_eq!(offset_of!(FeatureFrame, points), 40);
    }

    #[test]
    fn velocity_command_layout_is_as_documented() {
        assert_eq!((size_of::<VelocityCommand>(), align_of::<VelocityCommand>()), (96, 8));
        assert_eq!(offset_of!(VelocityCommand, frame_seq), 8);
        assert_eq!(offset_of!(VelocityCommand, stamp_ns), 16);
        assert_eq!(offset_of!(VelocityCommand, valid_until_ns), 24);
        assert_eq!(offset_of!(VelocityCommand, screw), 32);
        assert_eq!(offset_of!(VelocityCommand, error_norm), 80);
        assert_eq!(offset_of!(VelocityCommand, status), 88);
        assert_eq!(offset_of!(VelocityCommand, screw_frame), 89);
        assert_eq!(offset_of!(VelocityCommand, reserved), 90);
    }

    #[test]
    fn robot_state_layout_is_as_documented() {
        assert_eq!((size_of::<RobotState>(), align_of::<RobotState>()), (128, 8));
        assert_eq!(offset_of!(RobotState, position), 16);
        assert_eq!(offset_of!(RobotState, orientation), 40);
        assert_eq!(offset_of!(RobotState, twist), 72);
        assert_eq!(offset_of!(RobotState, last_command_seq), 120);
    }

    #[test]
    fn status_layout_is_as_documented() {
        assert_eq!((size_of::<Status>(), align_of::<Status>()), (1616, 8));
        assert_eq!(offset_of!(Status, command_subscribers), 72);
        assert_eq!(offset_of!(Status, loop_rate_hz), 80);
        assert_eq!(offset_of!(Status, error_norm), 88);
        assert_eq!(offset_of!(Status, status_counts), 96);
        assert_eq!(offset_of!(Status, reason_counts), 160);
        assert_eq!(offset_of!(Status, percentiles_ns), 288);
        assert_eq!(offset_of!(Status, histogram_counts), 528);
        assert_eq!(offset_of!(Status, last_screw), 568);
        assert_eq!(offset_of!(Status, last_status), 616);
        assert_eq!(offset_of!(Status, rt_flags), 617);
        assert_eq!(offset_of!(Status, reference_point), 618);
        assert_eq!(offset_of!(Status, frame_publishers), 619);
        assert_eq!(offset_of!(Status, command_publishers), 620);
        assert_eq!(offset_of!(Status, normal_star_source), 621);
        assert_eq!(offset_of!(Status, compensation_source), 622);
        assert_eq!(offset_of!(Status, last_robot_reject), 623);
        assert_eq!(offset_of!(Status, uptime_ns), 624);
        assert_eq!(offset_of!(Status, reloads), 632);
        assert_eq!(offset_of!(Status, reloads_refused), 640);
        assert_eq!(offset_of!(Status, interval_cycles), 648);
        assert_eq!(offset_of!(Status, interval_overruns), 656);
        assert_eq!(offset_of!(Status, pid), 664);
        assert_eq!(offset_of!(Status, rt_heap_allocations), 672);
        assert_eq!(offset_of!(Status, rt_pool_allocations), 680);
        assert_eq!(offset_of!(Status, compensated_age_ns), 688);
        assert_eq!(offset_of!(Status, robot_states_used), 696);
        assert_eq!(offset_of!(Status, robot_rejects), 704);
        assert_eq!(offset_of!(Status, normal_star_sigma_rad), 768);
        assert_eq!(offset_of!(Status, bucket_counts), 776);
        assert_eq!(offset_of!(Status, histogram_sums_ns), 1576);
    }

    #[test]
    fn driver_health_layout_is_as_documented() {
        assert_eq!((size_of::<DriverHealth>(), align_of::<DriverHealth>()), (104, 8));
        assert_eq!(offset_of!(DriverHealth, pid), 16);
        assert_eq!(offset_of!(DriverHealth, cycles), 24);
        assert_eq!(offset_of!(DriverHealth, late_cycles), 32);
        assert_eq!(offset_of!(DriverHealth, missed_periods), 40);
        assert_eq!(offset_of!(DriverHealth, commands_accepted), 48);
        assert_eq!(offset_of!(DriverHealth, commands_refused), 56);
        assert_eq!(offset_of!(DriverHealth, reflexes), 64);
        assert_eq!(offset_of!(DriverHealth, recoveries), 72);
        assert_eq!(offset_of!(DriverHealth, faults), 80);
        assert_eq!(offset_of!(DriverHealth, motions), 88);
        assert_eq!(offset_of!(DriverHealth, state), 96);
        assert_eq!(offset_of!(DriverHealth, reserved), 97);
    }

    #[test]
    fn bucket_bounds_increase() {
        assert!(histogram::BUCKET_BOUNDS_NS.windows(2).all(|w| w[0] < w[1]));
    }
}
