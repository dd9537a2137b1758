//! The wire layout of every message: sizes, alignments and field offsets, pinned.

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
    assert_eq!((size_of::<RobotState>(), align_of::<RobotState>()), (192, 8));
    assert_eq!(offset_of!(RobotState, position), 16);
    assert_eq!(offset_of!(RobotState, orientation), 40);
    assert_eq!(offset_of!(RobotState, twist), 72);
    assert_eq!(offset_of!(RobotState, last_command_seq), 120);
    assert_eq!(offset_of!(RobotState, camera_in_flange_translation), 128);
    assert_eq!(offset_of!(RobotState, camera_in_flange_rotation), 152);
    assert_eq!(offset_of!(RobotState, body), 184);
    assert_eq!(offset_of!(RobotState, reserved), 185);
}

#[test]
fn status_layout_is_as_documented() {
    assert_eq!((size_of::<Status>(), align_of::<Status>()), (1688, 8));
    assert_eq!(offset_of!(Status, command_subscribers), 72);
    assert_eq!(offset_of!(Status, loop_rate_hz), 80);
    assert_eq!(offset_of!(Status, error_norm), 88);
    assert_eq!(offset_of!(Status, status_counts), 96);
    assert_eq!(offset_of!(Status, reason_counts), 176);
    assert_eq!(offset_of!(Status, percentiles_ns), 312);
    assert_eq!(offset_of!(Status, histogram_counts), 552);
    assert_eq!(offset_of!(Status, last_screw), 592);
    assert_eq!(offset_of!(Status, last_status), 640);
    assert_eq!(offset_of!(Status, rt_flags), 641);
    assert_eq!(offset_of!(Status, reference_point), 642);
    assert_eq!(offset_of!(Status, frame_publishers), 643);
    assert_eq!(offset_of!(Status, command_publishers), 644);
    assert_eq!(offset_of!(Status, normal_star_source), 645);
    assert_eq!(offset_of!(Status, compensation_source), 646);
    assert_eq!(offset_of!(Status, last_robot_reject), 647);
    assert_eq!(offset_of!(Status, uptime_ns), 648);
    assert_eq!(offset_of!(Status, reloads), 656);
    assert_eq!(offset_of!(Status, reloads_refused), 664);
    assert_eq!(offset_of!(Status, interval_cycles), 672);
    assert_eq!(offset_of!(Status, interval_overruns), 680);
    assert_eq!(offset_of!(Status, pid), 688);
    assert_eq!(offset_of!(Status, rt_heap_allocations), 696);
    assert_eq!(offset_of!(Status, rt_pool_allocations), 704);
    assert_eq!(offset_of!(Status, compensated_age_ns), 712);
    assert_eq!(offset_of!(Status, robot_states_used), 720);
    assert_eq!(offset_of!(Status, robot_rejects), 728);
    assert_eq!(offset_of!(Status, normal_star_sigma_rad), 792);
    assert_eq!(offset_of!(Status, bucket_counts), 800);
    assert_eq!(offset_of!(Status, histogram_sums_ns), 1600);
    assert_eq!(offset_of!(Status, frames_fused), 1640);
    assert_eq!(offset_of!(Status, frame_weight), 1648);
    assert_eq!(offset_of!(Status, d_star_m), 1656);
    assert_eq!(offset_of!(Status, d_star_relative), 1664);
    assert_eq!(offset_of!(Status, driver_limited), 1672);
    assert_eq!(offset_of!(Status, driver_limits), 1680);
    assert_eq!(offset_of!(Status, reserved), 1681);
}

#[test]
fn driver_health_layout_is_as_documented() {
    assert_eq!((size_of::<DriverHealth>(), align_of::<DriverHealth>()), (176, 8));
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
    assert_eq!(offset_of!(DriverHealth, limits_frame), 97);
    assert_eq!(offset_of!(DriverHealth, reserved), 98);
    assert_eq!(offset_of!(DriverHealth, limit_point), 104);
    assert_eq!(offset_of!(DriverHealth, max_linear), 128);
    assert_eq!(offset_of!(DriverHealth, max_angular), 136);
    assert_eq!(offset_of!(DriverHealth, max_linear_accel), 144);
    assert_eq!(offset_of!(DriverHealth, max_angular_accel), 152);
    assert_eq!(offset_of!(DriverHealth, max_validity_ns), 160);
    assert_eq!(offset_of!(DriverHealth, max_age_ns), 168);
}

#[test]
fn bucket_bounds_increase() {
    assert!(histogram::BUCKET_BOUNDS_NS.windows(2).all(|w| w[0] < w[1]));
}
