//! The conversions between wire messages and the pipeline's types: plain copies, run in
//! every cycle.

use ipc_types::{limits_frame, robot_body, screw_frame, DriverHealth, FeatureFrame, RobotState, VelocityCommand};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector2};

use crate::core::hand_eye::HandEye;
use crate::core::{PointSet, MAX_POINTS};
use crate::cycle::driver_limits::{LimitsFrame, Published};
use crate::cycle::frame::Frame;
use crate::cycle::motion::{Body, RobotSample};
use crate::cycle::pipeline::Command;

// The core's point capacity is the wire's: a frame fits a PointSet and back.
const _: () = assert!(MAX_POINTS == ipc_types::MAX_POINTS);

/// Copies a wire frame into the pipeline's frame. Never fails: validation happens later.
#[inline]
pub fn frame_from_wire(w: &FeatureFrame, out: &mut Frame) {
    out.seq = w.seq;
    out.stamp_ns = w.capture_stamp_ns;
    out.count = w.point_count as usize;
    let len = out.count.min(MAX_POINTS);
    let points: &mut PointSet = &mut out.points;
    points.len = len;
    points.valid = w.valid_mask;
    for i in 0..len {
        points.xy[i] = Vector2::new(w.points[i][0], w.points[i][1]);
    }
}

/// Copies a robot state from `publisher` (its iceoryx2 id). Never fails: the pipeline
/// checks it.
#[inline]
pub fn robot_from_wire(w: &RobotState, publisher: u128) -> RobotSample {
    RobotSample {
        publisher,
        seq: w.seq,
        stamp_ns: w.stamp_ns,
        position: w.position,
        orientation: w.orientation,
        twist: w.twist,
        body: match w.body {
            robot_body::CAMERA => Some(Body::Camera),
            robot_body::FLANGE => Some(Body::Flange),
            _ => None,
        },
        camera_in_flange: (w.camera_in_flange_translation, w.camera_in_flange_rotation),
    }
}

/// Copies the limits a driver's health message carries. Never fails: the pipeline judges them.
#[inline]
pub fn driver_limits_from_wire(w: &DriverHealth) -> Published {
    Published {
        frame: match w.limits_frame {
            limits_frame::NONE => None,
            limits_frame::CAMERA => Some(Ok(LimitsFrame::Camera)),
            limits_frame::FLANGE => Some(Ok(LimitsFrame::Flange)),
            other => Some(Err(other)),
        },
        point: w.limit_point,
        max_linear: w.max_linear,
        max_angular: w.max_angular,
        max_linear_accel: w.max_linear_accel,
        max_angular_accel: w.max_angular_accel,
        max_validity_ns: w.max_validity_ns,
    }
}

/// The camera pose (camera → world) a robot state carries, for the clients that watch or
/// play the robot (the daemon keeps the state's arrays: its checks run on them first).
pub fn camera_pose_from_wire(w: &RobotState) -> Isometry3<f64> {
    let [x, y, z, qw] = w.orientation;
    let q = UnitQuaternion::from_quaternion(Quaternion::new(qw, x, y, z));
    Isometry3::from_parts(Translation3::new(w.position[0], w.position[1], w.position[2]), q)
}

/// The wire form of `points` as frame `seq` (stamps left for the publisher to set):
/// `count` is the target's point count, the points beyond `points.len` stay zero.
pub fn frame_to_wire(seq: u64, count: usize, points: &PointSet) -> FeatureFrame {
    let mut w = FeatureFrame {
        seq,
        point_count: count as u32,
        valid_mask: points.valid,
        ..FeatureFrame::default()
    };
    for (out, p) in w.points.iter_mut().zip(&points.xy[..points.len]) {
        *out = [p.x, p.y];
    }
    w
}

/// The wire form of a command: the camera's screw, or with a hand-eye transform the
/// flange's (`screw_frame` 1). Limits and the NaN guard were applied to the camera's screw;
/// the adjoint of a finite screw by a validated transform is finite.
#[inline]
pub fn command_to_wire(
    c: &Command,
    hand_eye: Option<&HandEye>,
    seq: u64,
    stamp_ns: u64,
    valid_until_ns: u64,
) -> VelocityCommand {
    let (twist, frame) = match hand_eye {
        None => (c.screw, screw_frame::CAMERA),
        Some(h) => (h.flange_twist(&c.screw), screw_frame::FLANGE),
    };
    let mut screw = [0.0; 6];
    screw.copy_from_slice(twist.as_slice());
    VelocityCommand {
        seq,
        frame_seq: c.frame_seq,
        stamp_ns,
        valid_until_ns,
        screw,
        error_norm: c.e_norm,
        status: c.status as u8,
        screw_frame: frame,
        reserved: [0; 6],
    }
}
