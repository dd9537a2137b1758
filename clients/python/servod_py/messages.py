"""ctypes mirrors of servod's shared-memory messages (ipc-types/src/lib.rs).

Each class has the same fields, order, sizes and alignment as the Rust `#[repr(C)]` type,
and `type_name()` returns the Rust `#[type_name]`, so iceoryx2 lets the two sides connect.
"""

import ctypes
import time

MAX_POINTS = 64


def now_ns() -> int:
    """The clock of every stamp on the wire: CLOCK_MONOTONIC, ns."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


class FeatureFrame(ctypes.Structure):
    """Tracked image points of one camera frame (tracker -> servod); 1064 bytes. The points
    are undistorted: the ideal pinhole image of the camera's intrinsics."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("capture_stamp_ns", ctypes.c_uint64),
        ("publish_stamp_ns", ctypes.c_uint64),
        ("valid_mask", ctypes.c_uint64),
        ("point_count", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("points", (ctypes.c_double * 2) * MAX_POINTS),
    ]

    @staticmethod
    def type_name() -> str:
        return "servod::FeatureFrame"


class VelocityCommand(ctypes.Structure):
    """A velocity command (servod -> robot driver); 96 bytes."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("frame_seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("valid_until_ns", ctypes.c_uint64),
        ("screw", ctypes.c_double * 6),
        ("error_norm", ctypes.c_double),
        ("status", ctypes.c_uint8),
        ("screw_frame", ctypes.c_uint8),
        ("reserved", ctypes.c_uint8 * 6),
    ]

    @staticmethod
    def type_name() -> str:
        return "servod::VelocityCommand"


class RobotState(ctypes.Structure):
    """A body's pose and body twist (robot driver -> servod, trackers, monitors); 192 bytes.

    `body` says which body (ROBOT_BODY_*): the camera, whose pose was found from the
    flange's with the hand-eye transform ᶠT_c carried in `camera_in_flange_*`, or the
    flange as measured (then the hand-eye fields are the identity). A receiver refuses a
    state whose body is not the one it needs, UNSTATED (0) included."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("position", ctypes.c_double * 3),
        ("orientation", ctypes.c_double * 4),
        ("twist", ctypes.c_double * 6),
        ("last_command_seq", ctypes.c_uint64),
        ("camera_in_flange_translation", ctypes.c_double * 3),
        ("camera_in_flange_rotation", ctypes.c_double * 4),  # quaternion x, y, z, w of ᶠR_c
        ("body", ctypes.c_uint8),
        ("reserved", ctypes.c_uint8 * 7),
    ]

    @staticmethod
    def type_name() -> str:
        return "servod::RobotState"


class DriverHealth(ctypes.Structure):
    """A robot driver's own counters and the limits it admits commands within; 176 bytes."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("pid", ctypes.c_uint64),
        ("cycles", ctypes.c_uint64),
        ("late_cycles", ctypes.c_uint64),
        ("missed_periods", ctypes.c_uint64),
        ("commands_accepted", ctypes.c_uint64),
        ("commands_refused", ctypes.c_uint64),
        ("reflexes", ctypes.c_uint64),
        ("recoveries", ctypes.c_uint64),
        ("faults", ctypes.c_uint64),
        ("motions", ctypes.c_uint64),
        ("state", ctypes.c_uint8),
        ("limits_frame", ctypes.c_uint8),
        ("reserved", ctypes.c_uint8 * 6),
        ("limit_point", ctypes.c_double * 3),
        ("max_linear", ctypes.c_double),
        ("max_angular", ctypes.c_double),
        ("max_linear_accel", ctypes.c_double),
        ("max_angular_accel", ctypes.c_double),
        ("max_validity_ns", ctypes.c_uint64),
        ("max_age_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "servod::DriverHealth"


#: RobotState.body values (ipc_types::robot_body).
ROBOT_BODY_UNSTATED, ROBOT_BODY_CAMERA, ROBOT_BODY_FLANGE = 0, 1, 2
ROBOT_BODY_NAMES = {ROBOT_BODY_UNSTATED: "unstated", ROBOT_BODY_CAMERA: "camera", ROBOT_BODY_FLANGE: "flange"}

#: DriverHealth.state values (ipc_types::driver_state).
DRIVER_IDLE, DRIVER_MOVING, DRIVER_WAITING_FOR_OPERATOR, DRIVER_FAULT = 0, 1, 2, 3

#: DriverHealth.limits_frame values (ipc_types::limits_frame).
LIMITS_NONE, LIMITS_CAMERA, LIMITS_FLANGE = 0, 1, 2

#: VelocityCommand.status names, by value (ipc_types::status_code::NAMES).
STATUS_NAMES = [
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
]

MIRRORS: list = [FeatureFrame, VelocityCommand, RobotState, DriverHealth]


def layout() -> dict[str, list[tuple[str, int, int]]]:
    """{type name: [(field, offset, size), ...]} — compared with the Rust layout by a test."""
    return {t.type_name(): [(f[0], getattr(t, f[0]).offset, getattr(t, f[0]).size) for f in t._fields_] for t in MIRRORS}


if __name__ == "__main__":
    import json

    print(json.dumps(layout()))

assert ctypes.sizeof(FeatureFrame) == 1064 and ctypes.alignment(FeatureFrame) == 8
assert ctypes.sizeof(VelocityCommand) == 96 and ctypes.alignment(VelocityCommand) == 8
assert ctypes.sizeof(RobotState) == 192 and ctypes.alignment(RobotState) == 8
assert ctypes.sizeof(DriverHealth) == 176 and ctypes.alignment(DriverHealth) == 8
