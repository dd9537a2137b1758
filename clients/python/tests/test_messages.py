"""The ctypes mirrors' layout as ipc-types defines it (the Rust side compares field by
field in tests/tests/python_mirrors.rs; this pins the RobotState the bridge publishes)."""

import ctypes

from servod_py.messages import ROBOT_BODY_CAMERA, ROBOT_BODY_FLANGE, ROBOT_BODY_UNSTATED, RobotState, layout


def test_robot_state_is_192_bytes_with_the_body_and_its_hand_eye_after_the_old_fields():
    assert ctypes.sizeof(RobotState) == 192 and ctypes.alignment(RobotState) == 8
    assert [(name, offset, size) for name, offset, size in layout()["servod::RobotState"]] == [
        ("seq", 0, 8),
        ("stamp_ns", 8, 8),
        ("position", 16, 24),
        ("orientation", 40, 32),
        ("twist", 72, 48),
        ("last_command_seq", 120, 8),
        ("camera_in_flange_translation", 128, 24),
        ("camera_in_flange_rotation", 152, 32),
        ("body", 184, 1),
        ("reserved", 185, 7),
    ]
    assert (ROBOT_BODY_UNSTATED, ROBOT_BODY_CAMERA, ROBOT_BODY_FLANGE) == (0, 1, 2)
    assert RobotState().body == ROBOT_BODY_UNSTATED, "a state that does not say is refused, not taken for a camera"
