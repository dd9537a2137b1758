//! The metric families servod-exporter serves from servod's Status and the driver's
//! DriverHealth: each one's name, help text, and the field it reads.

use ipc_types::{histogram, rt_flags, DriverHealth, Status};

/// A servod counter: name (without `_total`), help, and how to read it.
pub(crate) type CounterField = (&'static str, &'static str, fn(&Status) -> u64);

pub(crate) const SERVOD_COUNTERS: [CounterField; 12] = [
    ("servod_cycles", "Loop cycles since servod started.", |s| s.cycles),
    ("servod_overruns", "Cycles that woke more than one period late.", |s| {
        s.overruns
    }),
    ("servod_missed_slots", "Loop slots skipped because of overruns.", |s| {
        s.missed_slots
    }),
    ("servod_frames_seen", "Tracker frames received.", |s| s.frames_seen),
    ("servod_frames_used", "Frames that produced a fresh screw.", |s| {
        s.frames_used
    }),
    (
        "servod_frames_fused",
        "Frames fused with the earlier ones brought to their capture by the robot's motion.",
        |s| s.frames_fused,
    ),
    ("servod_seq_gaps", "Tracker sequence numbers never seen.", |s| {
        s.seq_gaps
    }),
    ("servod_reloads", "Accepted SIGHUP reloads.", |s| s.reloads),
    ("servod_reloads_refused", "Refused SIGHUP reloads.", |s| {
        s.reloads_refused
    }),
    (
        "servod_robot_states_used",
        "Robot states taken in for frame-age compensation.",
        |s| s.robot_states_used,
    ),
    (
        "servod_driver_limited",
        "Commands servod scaled down further to keep within the robot driver's published limits.",
        |s| s.driver_limited,
    ),
    (
        "servod_rt_heap_allocations",
        "Heap allocations made by the loop thread (should stay 0).",
        |s| s.rt_heap_allocations,
    ),
];

pub(crate) type GaugeField = (&'static str, &'static str, fn(&Status) -> f64);

pub(crate) const SERVOD_GAUGES: [GaugeField; 12] = [
    (
        "servod_status_code",
        "Status code of servod's last command (0 ok, 1 converged, 2 saturated, 3 stale, 4 invalid_frame, \
         5 degenerate, 6 stopped, 7 stalled, 8 diverged, 9 second_driver).",
        |s| f64::from(s.last_status),
    ),
    (
        "servod_loop_rate_hz",
        "Measured loop rate over servod's last report interval, Hz.",
        |s| s.loop_rate_hz,
    ),
    ("servod_error_norm", "‖e‖ of the last valid frame.", |s| {
        s.error_norm
    }),
    ("servod_uptime_seconds", "Time since servod's loop started, s.", |s| {
        s.uptime_ns as f64 / 1e9
    }),
    (
        "servod_command_subscribers",
        "Subscribers of the command service.",
        |s| s.command_subscribers as f64,
    ),
    ("servod_frame_publishers", "Publishers on the frame service.", |s| {
        s.frame_publishers as f64
    }),
    ("servod_command_publishers", "Publishers on the command service.", |s| {
        s.command_publishers as f64
    }),
    (
        "servod_normal_star_sigma_radians",
        "1-sigma angular uncertainty of the n* in use, rad (0 configured, +Inf unknown).",
        |s| s.normal_star_sigma_rad,
    ),
    (
        "servod_frame_weight",
        "The last frame's share of the task state it steered with (1: alone).",
        |s| s.frame_weight,
    ),
    (
        "servod_d_star_meters",
        "d* as the frames' and the robot's motion showed it, m (0 until shown).",
        |s| s.d_star_m,
    ),
    (
        "servod_driver_limits",
        "Whether the robot driver's published limits bound servod's commands (0 unknown, 1 none published, \
         2 applied, 3 other frame, 4 invalid).",
        |s| f64::from(s.driver_limits),
    ),
    (
        "servod_compensated_age_seconds",
        "Frame age the last command's compensation covered, s.",
        |s| s.compensated_age_ns as f64 / 1e9,
    ),
];

pub(crate) type DriverField = (&'static str, &'static str, fn(&DriverHealth) -> u64);

pub(crate) const DRIVER_COUNTERS: [DriverField; 9] = [
    ("servod_driver_cycles", "Robot driver control cycles.", |d| d.cycles),
    ("servod_driver_late_cycles", "Cycles the robot saw late.", |d| {
        d.late_cycles
    }),
    (
        "servod_driver_missed_periods",
        "Periods the robot filled in by itself.",
        |d| d.missed_periods,
    ),
    (
        "servod_driver_commands_accepted",
        "Commands the driver's own checks accepted.",
        |d| d.commands_accepted,
    ),
    (
        "servod_driver_commands_refused",
        "Commands the driver's own checks refused.",
        |d| d.commands_refused,
    ),
    (
        "servod_driver_reflexes",
        "Motions the robot aborted with a reflex or limit error.",
        |d| d.reflexes,
    ),
    ("servod_driver_recoveries", "Error recoveries.", |d| d.recoveries),
    ("servod_driver_faults", "Faults that stopped the arm.", |d| d.faults),
    ("servod_driver_motions", "Velocity motions started.", |d| d.motions),
];

/// The histograms exported, by their index in [`histogram`].
pub(crate) const HISTOGRAMS: [(usize, &str, &str); 5] = [
    (
        histogram::WAKEUP_LATENCY,
        "servod_wakeup_latency_seconds",
        "Loop wake-up latency (actual wake time - deadline), s.",
    ),
    (
        histogram::COMPUTE,
        "servod_compute_seconds",
        "Compute time of one cycle (receive to send), s.",
    ),
    (
        histogram::FRAME_AGE,
        "servod_frame_age_seconds",
        "Frame age at send (capture stamp to command sent), s.",
    ),
    (
        histogram::PUBLISH_TO_SEND,
        "servod_publish_to_send_seconds",
        "Tracker publish stamp to command sent, s.",
    ),
    (
        histogram::PERIOD,
        "servod_period_seconds",
        "Period between successive wake-ups, s.",
    ),
];

pub(crate) const RT_FLAGS: [(u8, &str); 5] = [
    (rt_flags::FIFO, "fifo"),
    (rt_flags::MEMORY_LOCKED, "memory_locked"),
    (rt_flags::PINNED, "pinned"),
    (rt_flags::ALLOCATIONS_COUNTED, "allocations_counted"),
    (rt_flags::IDLE_LIMITED, "idle_limited"),
];
