//! servod's Status message and its vocabulary: the names and values of its enum-like
//! fields, counter slots and histograms, which servoctl and the exporter read as servod
//! writes them.

use iceoryx2::prelude::ZeroCopySend;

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
    /// Slots.
    pub const COUNT: usize = 8;
    /// Names of the slots in use.
    pub const NAMES: [&str; 8] = [
        "non_finite",
        "not_unit",
        "not_increasing",
        "from_the_future",
        "jump",
        "second_publisher",
        "too_fast",
        "wrong_body",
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
pub const REASON_COUNT: usize = 17;

/// The slots of [`Status::reason_counts`].
pub mod reason {
    // Slots 0–7 are the frame checks (the daemon's `FrameReject`, value for value).
    /// The points were bit-identical for longer than the frame timeout.
    pub const FROZEN: usize = 8;
    /// Motion commanded for the stall time without ‖e‖ decreasing.
    pub const STALLED: usize = 9;
    /// A non-planar target's learned structure was dropped (the frame is used).
    pub const STRUCTURE_REFUTED: usize = 10;
    /// Too few points in general position for a homography.
    pub const HOMOGRAPHY_DEGENERATE: usize = 11;
    /// The homography's decomposition was singular.
    pub const DECOMPOSITION_SINGULAR: usize = 12;
    /// No decomposition passed the visibility and n* tests.
    pub const NO_ADMISSIBLE_DECOMPOSITION: usize = 13;
    /// The reference point is behind the plane (the task function is undefined).
    pub const BEHIND_PLANE: usize = 14;
    /// The law gave a non-finite screw.
    pub const NON_FINITE_OUTPUT: usize = 15;
    /// ‖e‖ rose above its best by the divergence share for the divergence time.
    pub const DIVERGED: usize = 16;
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
        "diverged",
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

/// Whether servod keeps its commands within limits its robot driver publishes
/// ([`Status::driver_limits`]; `crate::DriverHealth`).
pub mod driver_limits {
    /// No DriverHealth received yet.
    pub const UNKNOWN: u8 = 0;
    /// The driver publishes no limits: servod's own apply alone.
    pub const NONE_PUBLISHED: u8 = 1;
    /// servod keeps every command within the driver's limits as well as its own.
    pub const APPLIED: u8 = 2;
    /// The driver's limits bound a frame servod does not command in: not applied.
    pub const OTHER_FRAME: u8 = 3;
    /// The driver published limits servod cannot use (non-finite, not positive): not applied.
    pub const INVALID: u8 = 4;
    /// Names, by value.
    pub const NAMES: [&str; 5] = ["unknown", "none_published", "applied", "other_frame", "invalid"];
}

/// Periodic state of servod (servod → monitoring), published off the real-time path.
///
/// Layout (size 1688, align 8): `seq` u64 @0, `stamp_ns` u64 @8, `config_hash` u64 @16,
/// `cycles` u64 @24, `overruns` u64 @32, `missed_slots` u64 @40, `frames_seen` u64 @48,
/// `frames_used` u64 @56, `seq_gaps` u64 @64, `command_subscribers` u64 @72,
/// `loop_rate_hz` f64 @80, `error_norm` f64 @88, `status_counts` [u64; 10] @96,
/// `reason_counts` [u64; 17] @176, `percentiles_ns` [[u64; 6]; 5] @312,
/// `histogram_counts` [u64; 5] @552, `last_screw` [f64; 6] @592, `last_status` u8 @640,
/// `rt_flags` u8 @641, `reference_point` u8 @642, `frame_publishers` u8 @643, `command_publishers` u8 @644, `normal_star_source` u8 @645, `compensation_source` u8 @646, `last_robot_reject` u8 @647, `uptime_ns` u64 @648, `reloads` u64 @656,
/// `reloads_refused` u64 @664, `interval_cycles` u64 @672, `interval_overruns` u64 @680,
/// `pid` u64 @688, `rt_heap_allocations` u64 @696, `rt_pool_allocations` u64 @704,
/// `compensated_age_ns` u64 @712, `robot_states_used` u64 @720, `robot_rejects` [u64; 8] @728,
/// `normal_star_sigma_rad` f64 @792, `bucket_counts` [[u64; 20]; 5] @800,
/// `histogram_sums_ns` [u64; 5] @1600, `frames_fused` u64 @1640, `frame_weight` f64 @1648,
/// `d_star_m` f64 @1656, `d_star_relative` f64 @1664, `driver_limited` u64 @1672,
/// `driver_limits` u8 @1680, `reserved` [u8; 7] @1681.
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
    /// Commands sent per [`status_code`].
    pub status_counts: [u64; crate::status_code::COUNT],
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
    /// Frames fused with the earlier ones brought to their capture by the robot's measured
    /// motion (`robot.frame_weight` < 1), since start.
    pub frames_fused: u64,
    /// The last frame's share of the task state it steered with (1: it steered alone).
    pub frame_weight: f64,
    /// d* in metres as the frames' motion and the robot's showed it (0 until they have).
    pub d_star_m: f64,
    /// That d*'s relative 1-σ uncertainty (0.5 until shown).
    pub d_star_relative: f64,
    /// Commands servod scaled down further to keep them within the driver's limits.
    pub driver_limited: u64,
    /// Whether the driver's limits apply: one of [`driver_limits`].
    pub driver_limits: u8,
    /// Zero.
    pub reserved: [u8; 7],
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
            status_counts: [0; crate::status_code::COUNT],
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
            frames_fused: 0,
            frame_weight: 1.0,
            d_star_m: 0.0,
            d_star_relative: 0.5,
            driver_limited: 0,
            driver_limits: driver_limits::UNKNOWN,
            reserved: [0; 7],
        }
    }
}
