"""A stand-in for pylibfranka for the bridge's unit tests: a robot whose end effector
integrates exactly the Cartesian velocity it is sent (O_dP_EE) at 1 kHz, and a scripted
mailbox. What the bridge does with the robot's own interface is tested against franka-sim
by the workspace's process tests; this is for the logic between."""

import math
import types

import numpy as np


class ControlException(RuntimeError):  # as pylibfranka's: its exceptions are RuntimeErrors
    pass


# The others pylibfranka 0.21 exports: RuntimeErrors too, except FrankaException, libfranka's
# base, which is an Exception only.
class CommandException(RuntimeError):
    pass


class NetworkException(RuntimeError):
    pass


class InvalidOperationException(RuntimeError):
    pass


class RealtimeException(RuntimeError):
    pass


class FrankaException(Exception):
    pass


# libfranka's, which pylibfranka does not export: they reach Python as FrankaException.
class IncompatibleVersionException(FrankaException):
    pass


class ModelException(FrankaException):
    pass


class ProtocolException(FrankaException):
    pass


#: Every libfranka exception the fake robot can raise, by libfranka's name.
LIBFRANKA_EXCEPTIONS = {
    e.__name__: e
    for e in (
        ControlException,
        CommandException,
        NetworkException,
        InvalidOperationException,
        RealtimeException,
        IncompatibleVersionException,
        ModelException,
        ProtocolException,
    )
}


class CartesianVelocities:
    def __init__(self, values):
        self.values = [float(x) for x in values]
        self.motion_finished = False


class JointPositions:
    def __init__(self, values):
        self.values = list(values)
        self.motion_finished = False


ControllerMode = types.SimpleNamespace(JointImpedance=0)


class _Period:
    def __init__(self, s):
        self.s = s

    def to_sec(self):
        return self.s


def _rotation(w, dt):
    theta = math.sqrt(sum(x * x for x in w)) * dt
    if theta < 1e-15:
        return np.eye(3)
    k = np.asarray(w) * dt / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * kx + (1.0 - math.cos(theta)) * kx @ kx


class FakeRobot:
    """The end effector at `o_t_ee` (4×4), on a flange offset by `f_t_ee`."""

    def __init__(self, o_t_ee=None, f_t_ee=None, on_cycle=None):
        self.o_t_ee = np.eye(4) if o_t_ee is None else np.array(o_t_ee, dtype=float)
        self.f_t_ee = np.eye(4) if f_t_ee is None else np.array(f_t_ee, dtype=float)
        self.sent = []  # every CartesianVelocities written
        self.on_cycle = on_cycle  # called with the cycle number before each read
        self.cycle = 0
        self.recoveries = 0
        self.poison = None  # a cycle from which the reported pose is NaN
        self.motion_starts = []  # the cycle at which each Cartesian motion started
        self.q = [0.0] * 7  # the joints: where the last JointPositions put them
        self.joint_sent = []  # every JointPositions written: (positions, motion_finished)

    def state(self):
        o = self.o_t_ee.copy()
        if self.poison is not None and self.cycle >= self.poison:
            o[:] = math.nan
        return types.SimpleNamespace(
            O_T_EE=list(o.T.reshape(16)),
            F_T_EE=list(self.f_t_ee.T.reshape(16)),
            q=list(self.q),
            control_command_success_rate=1.0,
        )

    def read_once(self):
        return self.state()

    def automatic_error_recovery(self):
        self.recoveries += 1

    def start_cartesian_velocity_control(self, _mode):
        self.motion_starts.append(self.cycle)
        return _Control(self)

    def start_joint_position_control(self, _mode):
        return _JointControl(self)


class _JointControl:
    """A joint position motion: the joints are where they were last sent."""

    def __init__(self, robot):
        self.robot = robot
        self.first = True

    def readOnce(self):  # noqa: N802
        r = self.robot
        if r.on_cycle is not None:
            r.on_cycle(r.cycle)
        period, self.first = (0.0 if self.first else 0.001), False  # libfranka's first period is 0
        return r.state(), _Period(period)

    def writeOnce(self, cmd):  # noqa: N802
        r = self.robot
        r.q = list(cmd.values)
        r.joint_sent.append((list(cmd.values), cmd.motion_finished))
        r.cycle += 1


class _Control:
    def __init__(self, robot):
        self.robot = robot

    def readOnce(self):  # noqa: N802 (pylibfranka's name)
        r = self.robot
        if r.on_cycle is not None:
            r.on_cycle(r.cycle)
        return r.state(), _Period(0.001)

    def writeOnce(self, cmd):  # noqa: N802
        r = self.robot
        r.sent.append(list(cmd.values))
        v, w = np.array(cmd.values[:3]), np.array(cmd.values[3:])
        r.o_t_ee[:3, 3] += v * 0.001
        r.o_t_ee[:3, :3] = _rotation(w, 0.001) @ r.o_t_ee[:3, :3]
        r.cycle += 1


pf = types.SimpleNamespace(
    ControlException=ControlException,
    CommandException=CommandException,
    NetworkException=NetworkException,
    InvalidOperationException=InvalidOperationException,
    RealtimeException=RealtimeException,
    FrankaException=FrankaException,
    RealtimeConfig=types.SimpleNamespace(kIgnore=0),
    CartesianVelocities=CartesianVelocities,
    JointPositions=JointPositions,
    ControllerMode=ControllerMode,
)


class ScriptedBus:
    """The control end of the mailbox, fed by the test."""

    def __init__(self):
        self.pending = []
        self.states = []
        self.health = []
        self.flange = []
        self.sim_states = []
        self.gone = False

    def commands(self):
        from servod_py.franka.mailbox import RelayGone

        if self.gone:
            raise RelayGone("test")
        out, self.pending = self.pending, []
        return out

    def put_state(self, msg):
        from servod_py.franka.mailbox import RelayGone

        if self.gone:
            raise RelayGone("test")
        self.states.append(msg)

    def put_health(self, msg):
        from servod_py.franka.mailbox import RelayGone

        if self.gone:
            raise RelayGone("test")
        self.health.append(msg)

    def put_flange(self, msg):
        self.flange.append(msg)

    def put_sim_state(self, msg):
        self.sim_states.append(msg)
