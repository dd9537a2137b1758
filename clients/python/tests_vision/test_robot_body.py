"""RobotState says which body it describes: the sim camera renders from a camera's state
only, and hand-eye calibration drives the arm from the flange's state only."""

import types

import numpy as np
import pytest

from servod_py.messages import ROBOT_BODY_CAMERA, ROBOT_BODY_FLANGE, ROBOT_BODY_UNSTATED, RobotState
from servod_py.vision.errors import InputError


def state(body: int = ROBOT_BODY_FLANGE, stamp_ns: int = 1, x: float = 0.0) -> RobotState:
    s = RobotState(seq=1, stamp_ns=stamp_ns, body=body)
    s.position[:] = [x, 0.0, 0.0]
    s.orientation[:] = [0.0, 0.0, 0.0, 1.0]
    return s


class Subscriber:
    """An iceoryx2 subscriber that hands out the given states once each, each from
    publisher 5 unless given as (state, publisher)."""

    def __init__(self, states):
        self.states = list(states)

    def receive(self):
        if not self.states:
            return None
        st, who = (self.states.pop(0), 5)
        if isinstance(st, tuple):
            st, who = st
        header = types.SimpleNamespace(publisher_id=types.SimpleNamespace(value=who))
        return types.SimpleNamespace(payload=lambda: types.SimpleNamespace(contents=st), header=header)


@pytest.mark.parametrize("body", [ROBOT_BODY_UNSTATED, ROBOT_BODY_FLANGE, 7])
def test_the_sim_source_refuses_a_state_that_is_not_the_cameras(body):
    from servod_py.vision.sources import check_camera_state

    with pytest.raises(InputError, match="not the camera"):
        check_camera_state(state(body), "robot/state")
    check_camera_state(state(ROBOT_BODY_CAMERA), "robot/state")


def arm_on(states):
    from servod_py.vision.hand_eye_cmd import Arm

    arm = Arm.__new__(Arm)
    arm.state, arm.seq, arm.last = Subscriber(states), 0, None
    arm.last_stamp_ns = arm.sent_ns = 0
    arm.publisher = None
    return arm


@pytest.mark.parametrize("body", [ROBOT_BODY_UNSTATED, ROBOT_BODY_CAMERA])
def test_hand_eye_refuses_a_flange_service_whose_state_is_not_the_flanges(body):
    with pytest.raises(InputError, match="not the flange"):
        arm_on([state(body)]).flange(patience_s=0.1)


def test_hand_eye_takes_the_flanges_state():
    f = arm_on([state(ROBOT_BODY_FLANGE)]).flange(patience_s=0.1)
    assert np.allclose(f, np.eye(4))


def test_hand_eye_drives_from_a_flange_pose_stamped_after_its_last_command_only():
    arm = arm_on([state(stamp_ns=100, x=0.1)])
    arm.sent_ns = 150  # a command went out after that pose
    with pytest.raises(InputError, match="no fresh flange pose"):
        arm.flange(patience_s=0.05)
    arm.state.states.append(state(stamp_ns=120, x=0.2))  # late, but still older than the command
    with pytest.raises(InputError, match="no fresh flange pose"):
        arm.flange(patience_s=0.05)
    arm.state.states.append(state(stamp_ns=160, x=0.3))
    assert arm.flange(patience_s=0.05)[0, 3] == 0.3


def test_hand_eye_refuses_a_second_publisher_on_the_flange_service():
    arm = arm_on([state(stamp_ns=10)])
    arm.flange(patience_s=0.05)
    arm.state.states.append((state(stamp_ns=20, x=0.5), 6))
    with pytest.raises(InputError, match="second publisher"):
        arm.flange(patience_s=0.05)


def test_hand_eye_does_not_take_a_bridge_that_stopped_publishing_for_an_arm_at_rest():
    arm = arm_on([state(stamp_ns=10), state(stamp_ns=20)])
    with pytest.raises(InputError, match="no fresh flange pose"):
        arm.rest(for_s=0.1)
