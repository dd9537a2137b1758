"""RobotState says which body it describes: the sim camera renders from a camera's state
only, and hand-eye calibration drives the arm from the flange's state only."""

import types

import numpy as np
import pytest

from servod_py.messages import ROBOT_BODY_CAMERA, ROBOT_BODY_FLANGE, ROBOT_BODY_UNSTATED, RobotState
from servod_py.vision.errors import InputError


def state(body: int) -> RobotState:
    s = RobotState(seq=1, stamp_ns=1, body=body)
    s.orientation[:] = [0.0, 0.0, 0.0, 1.0]
    return s


class Subscriber:
    """An iceoryx2 subscriber that hands out the given states once each."""

    def __init__(self, states):
        self.states = list(states)

    def receive(self):
        if not self.states:
            return None
        st = self.states.pop(0)
        return types.SimpleNamespace(payload=lambda: types.SimpleNamespace(contents=st))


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
    return arm


@pytest.mark.parametrize("body", [ROBOT_BODY_UNSTATED, ROBOT_BODY_CAMERA])
def test_hand_eye_refuses_a_flange_service_whose_state_is_not_the_flanges(body):
    with pytest.raises(InputError, match="not the flange"):
        arm_on([state(body)]).flange(patience_s=0.1)


def test_hand_eye_takes_the_flanges_state():
    f = arm_on([state(ROBOT_BODY_FLANGE)]).flange(patience_s=0.1)
    assert np.allclose(f, np.eye(4))
