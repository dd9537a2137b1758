"""The bridge's control logic on a stand-in robot (fake_franka.py) that integrates what it
is sent: a refused command, a dead relay or a non-finite pose stops the arm through the
follower; a reflex waits for the operator; the bounds hold on what is sent."""

import math
import time
import types

import numpy as np
import pytest
from fake_franka import LIBFRANKA_EXCEPTIONS, ControlException, FakeRobot, ScriptedBus, pf

from servod_py.franka.bridge import EXIT_FAULT, EXIT_RELAY_GONE, Bridge, now_ns
from servod_py.franka.follower import JerkLimitedFollower, WallClockPeriod
from servod_py.messages import DRIVER_FAULT, DRIVER_WAITING_FOR_OPERATOR, VelocityCommand

LIMITS = dict(max_linear=0.5, max_angular=1.0, linear_accel=0.5, linear_jerk=5.0, angular_accel=1.0, angular_jerk=10.0)


def args(**kw):
    a: dict = dict(
        camera_in_flange=None,
        simulated_camera_in_flange=None,
        simulated_camera_state=None,
        flange=None,
        max_validity_ms=200.0,
        max_command_age_ms=100.0,
        log="unused",
        log_s=30.0,
        idle_s=0.05,
        state_rate_hz=250.0,
        recover=False,
        auto_recover=[],
        recover_budget=3,
        recover_window_s=60.0,
        follow_wall_clock=False,
        **LIMITS,
    )
    a.update(kw)
    return types.SimpleNamespace(**a)


class Sender:
    """servod, as the bridge's mailbox delivers it: one command per robot cycle."""

    def __init__(self, bus, publisher=7):
        self.bus, self.publisher, self.seq = bus, publisher, 0

    def send(self, screw, frame=1):
        c = VelocityCommand()
        n = now_ns()
        self.seq += 1
        c.seq, c.stamp_ns, c.valid_until_ns = self.seq, n, n + 50_000_000
        c.screw[:] = list(screw)
        c.screw_frame = frame
        self.bus.pending.append((self.publisher, c))


def one_motion(sender, robot, first, frame=1, **kw):
    """A bridge on `robot` that holds `first` (sent by `sender` before the motion starts),
    through one motion; returns the bridge."""
    b = Bridge(args(**kw), robot, pf, sender.bus)
    sender.send(first, frame=frame)
    b.take_commands(now_ns())
    b.lever = robot.f_t_ee[:3, 3].copy()
    b.servo()
    return b


def sent(robot):
    return np.array(robot.sent)


def time_to_rest_bound(v, a_lim, j_lim):
    """From speed v with the acceleration anywhere in its bound: unwind it (a/j, gaining at
    most a²/2j), reach −a (a/j), brake, unwind (a/j)."""
    return 2 * a_lim / j_lim + (v + a_lim**2 / (2 * j_lim)) / a_lim + a_lim / j_lim


def test_a_nan_after_a_moving_command_zeroes_the_target_at_once_and_the_arm_rests_within_the_bound():
    bus = ScriptedBus()
    s = Sender(bus)
    nan_at = 1500

    def script(cycle):
        if cycle < nan_at:
            s.send((0.0, 0.3, 0.0, 0.0, 0.0, 0.5))
        elif cycle == nan_at:
            s.send((math.nan, 0.0, 0.0, 0.0, 0.0, 0.0))

    robot = FakeRobot(on_cycle=script)
    b = one_motion(s, robot, (0.0, 0.3, 0.0, 0.0, 0.0, 0.5))
    log = b.log.rows[: b.log.n]
    assert np.abs(log[nan_at - 1, 3:9]).max() > 0.1, "it was moving"
    assert np.all(log[nan_at:, 3:9] == 0.0), "the target is zero from the cycle the NaN arrived"
    out = sent(robot)
    v0 = np.linalg.norm(out[nan_at - 1, :3])
    w0 = np.linalg.norm(out[nan_at - 1, 3:])
    speed = np.linalg.norm(out, axis=1)
    rest = nan_at + int(np.nonzero(speed[nan_at:] < 1e-6)[0][0])
    bound = max(time_to_rest_bound(v0, 0.5, 5.0), time_to_rest_bound(w0, 1.0, 10.0))
    assert (rest - nan_at) * 1e-3 <= bound, ((rest - nan_at) * 1e-3, bound)
    assert b.gate.refused["non_finite"] == 1
    assert np.all(np.isfinite(out))


def test_a_robot_behind_real_time_shows_in_the_summary_as_its_clock_against_the_bridges():
    bus = ScriptedBus()
    s = Sender(bus)

    def script(cycle):
        time.sleep(0.002)  # each 1 ms period of the robot's takes at least 2 ms
        if cycle < 200:
            s.send((0.05, 0.0, 0.0, 0.0, 0.0, 0.0))

    robot = FakeRobot(on_cycle=script)
    b = one_motion(s, robot, (0.05, 0.0, 0.0, 0.0, 0.0, 0.0))
    summary = b.summary()
    # The robot's clock is its periods: one per cycle of the motion.
    assert summary["motion_robot_s"] == pytest.approx(robot.cycle * 1e-3, abs=1.5e-3)
    assert summary["motion_wall_s"] >= 2.0 * summary["motion_robot_s"] - 2e-3, summary


@pytest.mark.parametrize("follow_wall_clock", [False, True])
def test_behind_real_time_the_follower_keeps_its_limits_per_second_of_real_time_with_follow_wall_clock(
    follow_wall_clock,
):
    # A robot whose 1 ms periods each take 1.5 ms or more (franka-sim's stream behind its
    # physics), sent 0.5 rad/s about z from rest: how long, by the bridge's clock, until the
    # arm is sent 0.3 rad/s, against the follower's own 1 kHz steps to get there.
    bus = ScriptedBus()
    s = Sender(bus)
    screw = (0.0, 0.0, 0.0, 0.0, 0.0, 0.5)

    def script(cycle):
        time.sleep(0.0015)
        if cycle < 400:
            s.send(screw)

    robot = FakeRobot(on_cycle=script)
    b = one_motion(s, robot, screw, follow_wall_clock=follow_wall_clock)
    log = b.log.rows[: b.log.n]
    w = np.abs(log[:, 14])
    reached = int(np.nonzero(w >= 0.3)[0][0])
    wall_s = log[reached, 22] - log[0, 22]
    f = JerkLimitedFollower(LIMITS["max_angular"], LIMITS["angular_accel"], LIMITS["angular_jerk"])
    ideal_s = next(k + 1 for k in range(10_000) if abs(f.step((0.0, 0.0, 0.5))[2]) >= 0.3) * 1e-3
    if follow_wall_clock:
        assert wall_s <= 1.15 * ideal_s + 0.005, (wall_s, ideal_s)
    else:
        assert wall_s >= 1.4 * ideal_s, (wall_s, ideal_s)
    # What the robot differences per period: the acceleration at most MAX_S / 1 ms times the
    # follower's, and no jump in it beyond the follower's jerk at that step.
    dw = np.diff(sent(robot)[:, 5])
    top = WallClockPeriod.MAX_S
    assert np.abs(dw).max() <= LIMITS["angular_accel"] * top * (1 + 1e-9), np.abs(dw).max()
    assert np.abs(np.diff(dw)).max() <= LIMITS["angular_jerk"] * top * top * (1 + 1e-6), np.abs(np.diff(dw)).max()


def test_a_refused_command_stops_the_arm_instead_of_leaving_the_previous_one_in_force():
    for bad in [(0.0, 0.0, 2.0, 0, 0, 0), (0.0, 0.0, 0.2, 0, 0, 0, "frame 9")]:
        bus = ScriptedBus()
        s = Sender(bus)

        def script(cycle, bad=bad, s=s):
            if cycle < 800:
                s.send((0.0, 0.0, 0.2, 0.0, 0.0, 0.0))
            elif cycle == 800:
                s.send(bad[:6], frame=9 if len(bad) > 6 else 1)

        robot = FakeRobot(on_cycle=script)
        b = one_motion(s, robot, (0.0, 0.0, 0.2, 0.0, 0.0, 0.0))
        log = b.log.rows[: b.log.n]
        assert np.all(log[800:, 3:9] == 0.0)
        assert sum(b.gate.refused.values()) == 1


def test_what_is_sent_never_exceeds_the_limits_with_a_hand_eye_and_an_end_effector_lever():
    # A new screw every 300 polls of the robot (in motion or between motions); a refused
    # one ends the motion, and the next valid one starts another: every motion counts.
    rng = np.random.default_rng(3)
    bus = ScriptedBus()
    s = Sender(bus)
    screws = []
    ticks = [0]

    def script(_cycle=None):
        if ticks[0] % 300 == 0:
            screws.append(np.concatenate([rng.uniform(-0.35, 0.35, 3), rng.uniform(-0.7, 0.7, 3)]))
        s.send(screws[-1], frame=0)
        ticks[0] += 1
        if ticks[0] >= 6000:
            b.running = False

    f_t_ee = np.eye(4)
    f_t_ee[:3, 3] = (0.0, 0.0, 0.1)
    robot = FakeRobot(f_t_ee=f_t_ee, on_cycle=script)

    def read_once():
        script()
        return robot.state()

    robot.read_once = read_once  # type: ignore[method-assign]
    b = Bridge(args(camera_in_flange=[0.2, -0.1, 0.3, 0.2, 0.0, 0.0], idle_s=5.0), robot, pf, bus)
    b.lever = f_t_ee[:3, 3].copy()
    b.run()
    out = sent(robot)
    assert b.gate.accepted > 2000 and b.gate.refused["over_limit"] > 300, b.gate
    assert len(robot.motion_starts) >= 2 and b.ended_by_refusal >= 1, (robot.motion_starts, b.ended_by_refusal)
    v = np.vstack([np.zeros((2, 6)), out])
    acc = np.diff(v, axis=0) / 1e-3
    jerk = np.diff(acc, axis=0) / 1e-3
    for cols, (vl, al, jl) in (((0, 3), (0.5, 0.5, 5.0)), ((3, 6), (1.0, 1.0, 10.0))):
        i, j = cols
        assert np.linalg.norm(v[:, i:j], axis=1).max() <= vl * 1.001
        assert np.linalg.norm(acc[:, i:j], axis=1).max() <= al * 1.001
        assert np.linalg.norm(jerk[:, i:j], axis=1).max() <= jl * 1.001
    assert np.linalg.norm(out[:, :3], axis=1).max() > 0.3, "it did move near the limit"


def test_a_dead_relay_stops_the_arm_and_the_bridge_exits_non_zero():
    bus = ScriptedBus()
    s = Sender(bus)

    def script(cycle):
        if cycle < 1000:
            s.send((0.2, 0.0, 0.0, 0.0, 0.0, 0.0))
        elif cycle == 1000:
            bus.gone = True

    robot = FakeRobot(on_cycle=script)
    b = Bridge(args(), robot, pf, bus)
    s.send((0.2, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert b.run() == EXIT_RELAY_GONE
    out = sent(robot)
    assert np.linalg.norm(out[999, :3]) > 0.15 and np.allclose(out[-1], 0.0)
    assert b.faults == {"relay_gone": 1}


def test_a_non_finite_measured_pose_stops_the_arm_and_is_reported_as_a_fault():
    bus = ScriptedBus()
    s = Sender(bus)
    robot = FakeRobot(on_cycle=lambda cycle: s.send((0.2, 0.0, 0.0, 0.0, 0.0, 0.3)))
    robot.poison = 700
    b = Bridge(args(), robot, pf, bus)
    s.send((0.2, 0.0, 0.0, 0.0, 0.0, 0.3))
    assert b.run() == EXIT_FAULT
    out = sent(robot)
    assert np.all(np.isfinite(out)) and np.allclose(out[-1], 0.0)
    assert np.linalg.norm(out[699, :3]) > 0.1
    assert b.faults.get("non_finite_state", 0) >= 1


class AbortingRobot(FakeRobot):
    """Aborts the first motion with `error` after 300 cycles."""

    def __init__(self, error, **kw):
        super().__init__(**kw)
        self.error, self.motions = error, 0

    def start_cartesian_velocity_control(self, mode):
        self.motions += 1
        ctl = super().start_cartesian_velocity_control(mode)
        if self.motions == 1:
            write = ctl.writeOnce

            def aborting(cmd):
                if self.cycle == 300:
                    raise ControlException(f'libfranka: Move command aborted: motion aborted by reflex! ["{self.error}"]')
                write(cmd)

            ctl.writeOnce = aborting
        return ctl


@pytest.mark.parametrize(
    "error, auto, waits",
    [
        ("joint_velocity_violation", [], True),
        ("cartesian_reflex", [], True),
        ("communication_constraints_violation", [], False),
        (
            "cartesian_motion_generator_joint_acceleration_discontinuity",
            ["cartesian_motion_generator_joint_acceleration_discontinuity"],
            False,
        ),
        # A safety reflex given to --auto-recover past the command line still waits.
        ("cartesian_reflex", ["cartesian_reflex"], True),
        ("joint_velocity_violation", ["joint_velocity_violation"], True),
    ],
)
def test_after_a_reflex_no_motion_follows_until_the_operator_acknowledges(error, auto, waits):
    bus = ScriptedBus()
    s = Sender(bus)
    polls = []

    def script(cycle):
        s.send((0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
        if robot.motions == 2 and cycle > 1000:
            b.running = False  # the second motion ran: the test is over

    robot = AbortingRobot(error, on_cycle=script)
    b = Bridge(args(recover=True, auto_recover=auto), robot, pf, bus)

    def read_once():
        polls.append(robot.motions)
        s.send((0.1, 0.0, 0.0, 0.0, 0.0, 0.0))  # servod keeps sending
        if len(polls) == 50:
            b.ack = True  # the operator, at last
        return robot.state()

    robot.read_once = read_once  # type: ignore[method-assign]
    s.send((0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
    b.run()
    assert b.errors == {error: 1}
    # The abort is on the bus at once, with the motions and the state: counted as one reflex,
    # unless the link alone aborted it (the host's scheduling, not the arm's judgement).
    reflexes = 0 if error == "communication_constraints_violation" else 1
    h = bus.health
    assert h and h[-1].reflexes == reflexes and h[-1].motions == 2 and h[-1].recoveries == 1
    assert all(a.seq < b.seq for a, b in zip(h, h[1:], strict=False))
    assert [x.reflexes for x in h].count(0) >= 1, "published before the reflex too"
    if waits:
        assert DRIVER_WAITING_FOR_OPERATOR in [x.state for x in h]
        # 50 polls of the robot while waiting, all without a new motion; then the second one.
        assert polls[1:50] == [1] * 49 and robot.motions == 2 and b.acknowledged == 1
    else:
        assert robot.motions == 2 and b.acknowledged == 0 and polls.count(1) <= 2
    assert robot.recoveries == 1


def test_without_recover_a_reflex_ends_the_bridge():
    bus = ScriptedBus()
    s = Sender(bus)
    robot = AbortingRobot("joint_velocity_violation", on_cycle=lambda cycle: s.send((0.1, 0, 0, 0, 0, 0)))
    b = Bridge(args(), robot, pf, bus)
    s.send((0.1, 0, 0, 0, 0, 0))
    assert b.run() == 1 and robot.recoveries == 0


def test_a_recovery_the_robot_refuses_ends_the_bridge_instead_of_crashing_it():
    bus = ScriptedBus()
    s = Sender(bus)
    robot = AbortingRobot("communication_constraints_violation", on_cycle=lambda cycle: s.send((0.1, 0, 0, 0, 0, 0)))

    def refuse():
        raise RuntimeError("libfranka: automatic error recovery failed")  # as pylibfranka raises

    robot.automatic_error_recovery = refuse  # type: ignore[method-assign]
    b = Bridge(args(recover=True), robot, pf, bus)
    s.send((0.1, 0, 0, 0, 0, 0))
    assert b.run() == 1 and b.recoveries == 0


def test_the_flange_pose_published_for_hand_eye_is_the_robots_own_without_the_hand_eye_transform():
    from servod_py.franka.bridge import matrix_from_column_major, quaternion_xyzw

    bus = ScriptedBus()
    f_t_ee = np.eye(4)
    f_t_ee[:3, 3] = [0.0, 0.0, 0.1]
    robot = FakeRobot(f_t_ee=f_t_ee)
    # The camera on the flange is 5 cm beside it: RobotState shows the camera, the flange
    # service the flange, which is the end effector's pose with its lever taken off.
    b = one_motion(Sender(bus), robot, [0.05, 0, 0, 0, 0, 0.2], camera_in_flange=[0, 0, 0, 0.05, 0, 0], flange="robot/flange")
    assert bus.flange and len(bus.flange) == len(bus.states)
    state = robot.state()
    o_t_f = matrix_from_column_major(state.O_T_EE) @ np.linalg.inv(f_t_ee)
    last = bus.flange[-1]
    assert np.allclose(last.position[:], o_t_f[:3, 3], atol=2e-3)  # the arm moved on by at most a cycle
    q = np.array(quaternion_xyzw(o_t_f[:3, :3]))
    assert abs(abs(float(np.dot(q, last.orientation[:]))) - 1.0) < 1e-5
    cam = np.array(bus.states[-1].position[:])
    assert 0.04 < np.linalg.norm(cam - np.array(last.position[:])) < 0.06, "the camera is 5 cm from the flange"
    assert b.fault is None


# -- which body RobotState describes ------------------------------------------------------
def rotation_by_series(rv) -> np.ndarray:
    """exp([rv]×) summed as a power series: independent of the bridge's Rodrigues formula."""
    k = np.array([[0.0, -rv[2], rv[1]], [rv[2], 0.0, -rv[0]], [-rv[1], rv[0], 0.0]])
    out, term = np.eye(3), np.eye(3)
    for n in range(1, 40):
        term = term @ k / n
        out = out + term
    return out


def quaternion_of(rv) -> np.ndarray:
    """(x, y, z, w) of the rotation vector `rv`, from its axis and half angle."""
    theta = float(np.linalg.norm(rv))
    return np.array([*(np.sin(theta / 2) * np.asarray(rv) / theta), np.cos(theta / 2)])


def same_rotation(q, r) -> bool:
    """Quaternion `q` (x, y, z, w) is the rotation matrix `r` (either sign)."""
    x, y, z, w = q
    m = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    return bool(np.allclose(m, r, atol=1e-9))


def posed(rv, t) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rotation_by_series(rv)
    m[:3, 3] = t
    return m


CALIBRATED = [0.1, -0.2, 0.3, 0.04, -0.02, 0.06]
TRUE_MOUNT = [0.12, -0.17, 0.33, 0.05, -0.01, 0.058]  # the simulated camera: 1 cm, a few degrees off


def robot_off_origin():
    """A robot whose end effector is turned and away from the base, 0.1 m off the flange."""
    return FakeRobot(o_t_ee=posed([0.4, 0.9, -0.3], [0.4, -0.1, 0.5]), f_t_ee=posed([0.0, 0.0, -0.785], [0.0, 0.0, 0.1]))


def published_after_one_step(b, robot, twist):
    """What the bridge publishes for the robot's pose now with the end effector moving at
    `twist` (base frame), and the robot's flange pose before and after one period of it."""
    o_t_f0 = robot.o_t_ee @ np.linalg.inv(robot.f_t_ee)
    b.publish_state(robot.state(), robot.o_t_ee.copy(), twist)
    robot.start_cartesian_velocity_control(0).writeOnce(pf.CartesianVelocities(twist))
    return o_t_f0, robot.o_t_ee @ np.linalg.inv(robot.f_t_ee)


def check_state(msg, pose_before, pose_after, body):
    """`msg` holds `pose_before` (4×4) and the body twist that takes it to `pose_after` in 1 ms."""
    assert msg.body == body
    assert np.allclose(msg.position[:], pose_before[:3, 3], atol=1e-12)
    assert same_rotation(msg.orientation[:], pose_before[:3, :3])
    r = pose_before[:3, :3]
    v_body = r.T @ (pose_after[:3, 3] - pose_before[:3, 3]) / 1e-3  # the body's origin, seen from the body
    assert np.allclose(msg.twist[:3], v_body, atol=2e-4), (msg.twist[:3], v_body)


def test_with_a_hand_eye_the_state_is_the_camera_by_that_transform_and_carries_it():
    from servod_py.messages import ROBOT_BODY_CAMERA

    bus = ScriptedBus()
    robot = robot_off_origin()
    b = Bridge(args(camera_in_flange=CALIBRATED, simulated_camera_in_flange=TRUE_MOUNT), robot, pf, bus)
    twist = [0.05, -0.02, 0.03, 0.2, -0.1, 0.3]
    f0, f1 = published_after_one_step(b, robot, twist)
    mount = posed(CALIBRATED[:3], CALIBRATED[3:])
    (msg,) = bus.states
    check_state(msg, f0 @ mount, f1 @ mount, ROBOT_BODY_CAMERA)
    assert np.allclose(msg.twist[3:], (f0 @ mount)[:3, :3].T @ twist[3:], atol=1e-12)
    assert np.allclose(msg.camera_in_flange_translation[:], CALIBRATED[3:], atol=1e-12)
    q = np.array(msg.camera_in_flange_rotation[:])
    assert np.allclose(q * np.sign(q[3]), quaternion_of(CALIBRATED[:3]), atol=1e-12)
    assert bus.sim_states == [], "the simulated camera's truth goes on its own service only when asked"


def test_without_a_hand_eye_the_state_is_the_flange_with_an_identity_hand_eye_even_in_a_simulated_cell():
    from servod_py.messages import ROBOT_BODY_FLANGE

    bus = ScriptedBus()
    robot = robot_off_origin()
    b = Bridge(args(simulated_camera_in_flange=TRUE_MOUNT), robot, pf, bus)
    twist = [0.05, -0.02, 0.03, 0.2, -0.1, 0.3]
    f0, f1 = published_after_one_step(b, robot, twist)
    (msg,) = bus.states
    check_state(msg, f0, f1, ROBOT_BODY_FLANGE)
    assert list(msg.camera_in_flange_translation) == [0.0, 0.0, 0.0]
    assert list(msg.camera_in_flange_rotation) == [0.0, 0.0, 0.0, 1.0]


def test_the_simulated_cameras_true_state_goes_only_on_its_own_service():
    from servod_py.messages import ROBOT_BODY_CAMERA

    bus = ScriptedBus()
    robot = robot_off_origin()
    a = args(camera_in_flange=CALIBRATED, simulated_camera_in_flange=TRUE_MOUNT, simulated_camera_state="sim/camera")
    b = Bridge(a, robot, pf, bus)
    twist = [0.0, 0.04, -0.03, -0.2, 0.25, 0.1]
    f0, f1 = published_after_one_step(b, robot, twist)
    truth = posed(TRUE_MOUNT[:3], TRUE_MOUNT[3:])
    (sim,) = bus.sim_states
    check_state(sim, f0 @ truth, f1 @ truth, ROBOT_BODY_CAMERA)
    assert np.allclose(sim.camera_in_flange_translation[:], TRUE_MOUNT[3:], atol=1e-12)
    (msg,) = bus.states
    calibrated = f0 @ posed(CALIBRATED[:3], CALIBRATED[3:])
    assert np.allclose(msg.position[:], calibrated[:3, 3], atol=1e-12), "servod sees the calibrated camera"
    assert np.linalg.norm(np.array(msg.position[:]) - np.array(sim.position[:])) > 5e-3
    assert sim.seq == msg.seq and sim.stamp_ns == msg.stamp_ns


def test_the_flange_service_says_its_body_is_the_flange():
    from servod_py.messages import ROBOT_BODY_FLANGE

    bus = ScriptedBus()
    robot = robot_off_origin()
    b = Bridge(args(camera_in_flange=CALIBRATED, flange="robot/flange"), robot, pf, bus)
    f0, f1 = published_after_one_step(b, robot, [0.02, 0.0, -0.03, 0.1, 0.2, -0.3])
    (msg,) = bus.flange
    check_state(msg, f0, f1, ROBOT_BODY_FLANGE)
    assert list(msg.camera_in_flange_rotation) == [0.0, 0.0, 0.0, 1.0]


# -- libfranka's exceptions: one path, latched ---------------------------------------------
@pytest.fixture
def signals_kept():
    import signal

    kept = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT, signal.SIGUSR1)}
    yield
    for s, h in kept.items():
        signal.signal(s, h)


def drive_args(tmp_path, **kw):
    a: dict = dict(
        robot="127.0.0.1",
        lock_memory=False,
        connect_timeout_s=1.0,
        end_effector=None,
        start_q=None,
        anchor=None,
        stats=str(tmp_path / "stats.json"),
        log=None,
    )
    a.update(kw)
    return args(**a)


def drive_on(robot, a, bus):
    """cli.drive, as the bridge's process runs it, on the fake robot."""
    from servod_py.franka import cli

    fake = types.SimpleNamespace(**vars(pf), Robot=lambda address, config: robot)
    return cli.drive(a, fake, bus)


class RaisingRobot(FakeRobot):
    """Raises `error` from the control loop's read at cycle `at` (or from read_once, between
    motions, when `at` is None: the link lost while idle)."""

    def __init__(self, error, at=300, **kw):
        super().__init__(**kw)
        self.error, self.at = error, at
        self.reads = 0

    def read_once(self):
        self.reads += 1
        if self.at is None and self.reads > 30:
            raise self.error("libfranka: UDP receive: Timeout")
        return super().read_once()

    def start_cartesian_velocity_control(self, mode):
        ctl = super().start_cartesian_velocity_control(mode)
        read = ctl.readOnce

        def raising():
            if self.at is not None and self.cycle == self.at:
                raise self.error(f"libfranka: {self.error.__name__} raised by the fake robot")
            return read()

        ctl.readOnce = raising
        return ctl


def test_the_link_lost_while_waiting_for_the_operator_is_a_latched_fault(tmp_path, signals_kept):
    import json
    import os
    import signal

    bus = ScriptedBus()
    s = Sender(bus)
    robot = AbortingRobot("cartesian_reflex", on_cycle=lambda cycle: s.send((0.1, 0.0, 0.0, 0.0, 0.0, 0.0)))
    polls = []

    def read_once():
        s.send((0.1, 0.0, 0.0, 0.0, 0.0, 0.0))  # servod keeps sending
        if robot.motions == 1:  # the reflex is in: the bridge waits for the operator
            polls.append(1)
            if len(polls) == 200:  # a bridge that waits on: stopped, as systemd would
                os.kill(os.getpid(), signal.SIGTERM)
            if len(polls) > 20:
                raise LIBFRANKA_EXCEPTIONS["NetworkException"]("libfranka: UDP receive: Timeout")
        return robot.state()

    robot.read_once = read_once  # type: ignore[method-assign]
    s.send((0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert drive_on(robot, drive_args(tmp_path, recover=True), bus) == EXIT_FAULT
    summary = json.loads((tmp_path / "stats.json").read_text())
    assert summary["faults"] == {"libfranka_NetworkException": 1}, summary
    assert robot.motions == 1 and robot.recoveries == 0, "no recovery and no motion after it"
    assert len(polls) == 21, "the first failed read ends the wait"
    assert bus.health[-1].state == DRIVER_FAULT


@pytest.mark.parametrize("name", [n for n in LIBFRANKA_EXCEPTIONS if n != "ControlException"])
@pytest.mark.parametrize("where", ["moving", "idle"])
def test_every_libfranka_exception_is_a_latched_fault_with_the_summary_written(tmp_path, signals_kept, name, where):
    import json

    bus = ScriptedBus()
    s = Sender(bus)
    robot = RaisingRobot(LIBFRANKA_EXCEPTIONS[name], at=300 if where == "moving" else None)
    robot.on_cycle = lambda cycle: s.send((0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
    if where == "moving":
        s.send((0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
    a = drive_args(tmp_path, recover=True)
    assert drive_on(robot, a, bus) == EXIT_FAULT
    summary = json.loads((tmp_path / "stats.json").read_text())
    assert summary["faults"] == {f"libfranka_{name}": 1}, summary
    assert summary["motions"] == (1 if where == "moving" else 0)
    assert bus.health[-1].state == DRIVER_FAULT
    assert robot.cycle == (300 if where == "moving" else 0), "no motion after the fault"


def test_a_control_exception_keeps_its_own_exit_code_through_drive(tmp_path, signals_kept):
    import json

    bus = ScriptedBus()
    s = Sender(bus)
    robot = AbortingRobot("cartesian_reflex", on_cycle=lambda cycle: s.send((0.1, 0, 0, 0, 0, 0)))
    s.send((0.1, 0, 0, 0, 0, 0))
    assert drive_on(robot, drive_args(tmp_path), bus) == 1
    assert json.loads((tmp_path / "stats.json").read_text())["franka_errors"] == {"cartesian_reflex": 1}


def test_the_bridges_own_failure_before_the_motions_is_a_fault_with_the_summary(tmp_path, signals_kept):
    import json

    bus = ScriptedBus()
    robot = FakeRobot()

    def broken(_cmd):
        raise ValueError("not the robot's: the bridge's")

    robot.set_EE = broken  # type: ignore[attr-defined]
    assert drive_on(robot, drive_args(tmp_path, end_effector=[0.0] * 6), bus) == EXIT_FAULT
    assert json.loads((tmp_path / "stats.json").read_text())["faults"] == {"internal_error:ValueError": 1}


@pytest.mark.parametrize(
    "message, names",
    [
        # libfranka's ControlException text: Errors printed as ["name", ...], then the rate.
        (
            'libfranka: Move command aborted: motion aborted by reflex! ["cartesian_reflex"]\ncontrol_command_success_rate: 0.98',
            ["cartesian_reflex"],
        ),
        (
            "libfranka: Move command aborted: motion aborted by reflex! "
            '["joint_velocity_violation", "cartesian_motion_generator_joint_acceleration_discontinuity"]\n'
            "control_command_success_rate: 1",
            ["joint_velocity_violation", "cartesian_motion_generator_joint_acceleration_discontinuity"],
        ),
        (
            'libfranka: Move command aborted: motion aborted by reflex! ["joint_p2p_insufficient_torque_for_planning", '
            '"power_limit_violation"]',
            ["joint_p2p_insufficient_torque_for_planning", "power_limit_violation"],
        ),
    ],
)
def test_the_error_names_are_read_from_libfrankas_own_message_text(message, names):
    from servod_py.franka.bridge import franka_error_names

    assert franka_error_names(ControlException(message)) == names


# -- automatic recovery is bounded -------------------------------------------------------------
class AlwaysAbortingRobot(FakeRobot):
    """Every motion is aborted by the link after `after` of its own cycles."""

    def __init__(self, after=300, **kw):
        super().__init__(**kw)
        self.after, self.motions = after, 0

    def start_cartesian_velocity_control(self, mode):
        self.motions += 1
        ctl = super().start_cartesian_velocity_control(mode)
        write, start = ctl.writeOnce, self.cycle

        def aborting(cmd):
            if self.cycle - start == self.after:
                raise ControlException(
                    'libfranka: Move command aborted: motion aborted by reflex! ["communication_constraints_violation"]'
                )
            write(cmd)

        ctl.writeOnce = aborting
        return ctl


@pytest.mark.parametrize("window_s, waits_at", [(60.0, 4), (1.0, 4), (0.25, None)])
def test_automatic_recoveries_beyond_the_budget_in_the_robots_time_wait_for_the_operator(window_s, waits_at):
    # Every motion lasts 0.3 s of the robot's periods, then the link aborts it. Three
    # automatic recoveries are allowed per window: with a window of 60 s or 1 s the fourth
    # abort (at 1.2 s) waits for the operator; with 0.25 s each earlier one has left it.
    bus = ScriptedBus()
    s = Sender(bus)
    robot = AlwaysAbortingRobot(on_cycle=lambda cycle: s.send((0.1, 0.0, 0.0, 0.0, 0.0, 0.0)))
    b = Bridge(args(recover=True, recover_budget=3, recover_window_s=window_s), robot, pf, bus)
    waiting_at = []

    def read_once():
        s.send((0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
        if bus.health and bus.health[-1].state == DRIVER_WAITING_FOR_OPERATOR and not b.ack:
            waiting_at.append(robot.motions)
            if len(waiting_at) == 30:
                b.ack = True
        if robot.motions >= 6:
            b.running = False
        return robot.state()

    robot.read_once = read_once  # type: ignore[method-assign]
    s.send((0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
    b.run()
    # Six motions, each aborted and recovered from.
    assert b.errors == {"communication_constraints_violation": 6}
    if waits_at is None:
        assert waiting_at == [] and b.acknowledged == 0 and b.budget_spent == 0
        assert b.automatic_recoveries == 6
    else:
        # 30 polls while waiting, all after the 4th motion; none after the acknowledgement
        # (which starts the budget again: the 5th and 6th are automatic).
        assert waiting_at == [waits_at] * 30 and b.acknowledged == 1 and b.budget_spent == 1
        assert b.automatic_recoveries == 5
    assert robot.recoveries == 6 and b.recoveries == 6


def test_a_budget_of_none_leaves_every_recovery_to_the_operator():
    bus = ScriptedBus()
    s = Sender(bus)
    robot = AlwaysAbortingRobot(on_cycle=lambda cycle: s.send((0.1, 0.0, 0.0, 0.0, 0.0, 0.0)))
    b = Bridge(args(recover=True, recover_budget=0), robot, pf, bus)

    def read_once():
        s.send((0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
        if (bus.health and bus.health[-1].state == DRIVER_WAITING_FOR_OPERATOR) or robot.motions >= 3:
            b.running = False  # waiting after the first abort: enough (or not waiting: the test fails)
        return robot.state()

    robot.read_once = read_once  # type: ignore[method-assign]
    s.send((0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
    b.run()
    assert robot.motions == 1 and robot.recoveries == 0 and b.budget_spent == 1


# -- SIGTERM brakes every motion -------------------------------------------------------------
def differences(x, dt=1e-3):
    """Velocity, acceleration and jerk as the robot differences positions x (rows: periods)."""
    v = np.diff(x, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    return v, a, np.diff(a, axis=0) / dt


@pytest.mark.parametrize("stop_at", [150, 500, 1200, 2200])
def test_a_stop_during_the_start_move_brakes_every_joint_to_rest_within_the_moves_limits(stop_at):
    from servod_py.franka.bridge import start_move_limits

    goal = [1.0, -0.6, 0.3, -1.2, 0.05, 0.8, -0.4]  # 1.2 rad at most: 5.6 s at 0.4 rad/s
    bus = ScriptedBus()
    b = Bridge(args(), FakeRobot(), pf, bus)
    robot = b.robot

    def script(cycle):
        if cycle == stop_at:
            b.running = False  # SIGTERM's handler

    robot.on_cycle = script
    b.move_to_joints(goal)
    q = np.array([p for p, _ in robot.joint_sent])
    finished = [f for _, f in robot.joint_sent]
    assert finished[-1] and not any(finished[:-1]), "one motion, finished once"
    v_max, a_max, j_max = start_move_limits()
    # At rest within the move's braking time, well short of the goal (5.6 s).
    brake_s = 3 * a_max / j_max + v_max / a_max + a_max / (2 * j_max)
    assert len(q) - stop_at <= brake_s / 1e-3 + 5, (len(q) - stop_at, brake_s)
    assert np.abs(q[-1] - q[-2]).max() < 1e-9, "at rest at the end"
    assert np.linalg.norm(q[-1] - goal) > 0.1
    # Every joint, every period, the move and its braking: within the move's own limits.
    v, a, j = differences(np.vstack([q[:1], q[:1], q[:1], q]))
    assert np.abs(v).max() <= v_max * (1 + 1e-6), np.abs(v).max()
    assert np.abs(a).max() <= a_max * (1 + 1e-6), np.abs(a).max()
    assert np.abs(j).max() <= j_max * (1 + 1e-6), np.abs(j).max()
    assert b.summary()["start_move_stopped"]
    assert b.run() == 0 and robot.sent == [], "the bridge then exits without a motion"


def test_the_start_move_without_a_stop_ends_at_its_goal():
    goal = [0.2, -0.1, 0.0, 0.0, 0.0, 0.1, 0.0]
    b = Bridge(args(), FakeRobot(), pf, ScriptedBus())
    b.move_to_joints(goal)
    assert np.allclose(b.robot.joint_sent[-1][0], goal) and not b.summary()["start_move_stopped"]


@pytest.mark.parametrize("stop_at", [300, 900, 2000])
def test_a_stop_during_a_servo_motion_brakes_to_rest_within_the_followers_limits(stop_at):
    bus = ScriptedBus()
    s = Sender(bus)
    screw = (0.3, -0.2, 0.1, 0.4, 0.0, -0.6)

    def script(cycle):
        s.send(screw)  # servod goes on commanding: the stop is the bridge's own
        if cycle == stop_at:
            b.running = False
        if cycle == stop_at + 10_000:
            bus.gone = True  # a bridge that ignored the stop: end the test (and fail it)

    robot = FakeRobot(on_cycle=script)
    b = Bridge(args(idle_s=100.0), robot, pf, bus)
    s.send(screw)
    b.take_commands(now_ns())
    b.servo()
    out = sent(robot)
    assert b.fault is None
    v0, w0 = np.linalg.norm(out[stop_at - 1, :3]), np.linalg.norm(out[stop_at - 1, 3:])
    bound = max(time_to_rest_bound(v0, 0.5, 5.0), time_to_rest_bound(w0, 1.0, 10.0))
    assert (len(out) - stop_at) * 1e-3 <= bound + 2e-3, ((len(out) - stop_at) * 1e-3, bound)
    assert np.allclose(out[-1], 0.0)
    v = np.vstack([np.zeros((2, 6)), out])
    acc = np.diff(v, axis=0) / 1e-3
    jerk = np.diff(acc, axis=0) / 1e-3
    for (i, k), (vl, al, jl) in (((0, 3), (0.5, 0.5, 5.0)), ((3, 6), (1.0, 1.0, 10.0))):
        assert np.linalg.norm(v[:, i:k], axis=1).max() <= vl * 1.001
        assert np.linalg.norm(acc[:, i:k], axis=1).max() <= al * 1.001
        assert np.linalg.norm(jerk[:, i:k], axis=1).max() <= jl * 1.001


# -- a refusal ends the motion ----------------------------------------------------------------
def test_valid_and_refused_commands_alternating_bring_the_arm_to_rest_and_end_the_motion():
    # servod sends 0.2 m/s for 500 cycles, then alternates it with an over-limit command
    # (refused) every cycle, between motions too. The first refusal ends the motion: the
    # arm brakes to rest and the motion finishes although every other command is valid;
    # each later motion starts from a valid command at rest and ends at the next refusal,
    # so the arm never gets going again. (Were a refusal only a zero target for its cycle,
    # the valid half would keep it moving at about half the speed, in one motion.)
    bus = ScriptedBus()
    s = Sender(bus)
    good, bad = (0.2, 0.0, 0.0, 0.0, 0.0, 0.0), (2.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    ticks = [0]

    def tick(_cycle=None):
        ticks[0] += 1
        s.send(bad if ticks[0] > 500 and ticks[0] % 2 else good)
        if ticks[0] == 3000:
            b.running = False

    robot = FakeRobot(on_cycle=tick)
    b = Bridge(args(idle_s=100.0), robot, pf, bus)

    def read_once():
        tick()
        return robot.state()

    robot.read_once = read_once  # type: ignore[method-assign]
    s.send(good)
    assert b.run() == 0
    speed = np.linalg.norm(sent(robot)[:, :3], axis=1)
    starts = robot.motion_starts
    assert len(starts) >= 3, starts
    first_end = starts[1]  # the cycle after the first motion's last
    assert speed[499] > 0.15, "it was moving"
    assert first_end - 500 <= time_to_rest_bound(speed[499], 0.5, 5.0) / 1e-3 + 2, first_end
    assert speed[first_end - 1] == 0.0, "the motion finished at rest"
    assert speed[first_end:].max() < 0.01, "never going again"
    assert b.ended_by_refusal == len(starts) and b.summary()["motions_ended_by_refusal"] == len(starts)
    assert b.gate.refused["over_limit"] >= 1000, b.gate.refused


def test_a_refusal_while_servod_keeps_sending_valid_commands_ends_the_motion_and_a_new_one_follows():
    # One refused command in a stream of valid ones: the motion ends at rest, then a new
    # one starts from the next valid command accepted at rest, and moves again.
    bus = ScriptedBus()
    s = Sender(bus)
    good, ticks = (0.2, 0.0, 0.0, 0.0, 0.0, 0.0), [0]

    def tick(_cycle=None):
        ticks[0] += 1
        s.send((0.0, 0.0, 0.0, 9.0, 0.0, 0.0) if ticks[0] == 800 else good)
        if robot.cycle >= 3000:
            b.running = False

    robot = FakeRobot(on_cycle=tick)
    b = Bridge(args(idle_s=100.0), robot, pf, bus)

    def read_once():
        tick()
        return robot.state()

    robot.read_once = read_once  # type: ignore[method-assign]
    s.send(good)
    b.run()
    speed = np.linalg.norm(sent(robot)[:, :3], axis=1)
    starts = robot.motion_starts
    assert len(starts) == 2 and speed[starts[1] - 1] == 0.0, starts
    assert starts[1] - 800 <= time_to_rest_bound(0.2, 0.5, 5.0) / 1e-3 + 2
    assert speed[starts[1] :].max() > 0.15, "moving again in the new motion"
    assert b.ended_by_refusal == 1 and b.gate.refused["over_limit"] == 1


def test_the_health_tells_servod_the_limits_in_the_frame_it_commands_in():
    """DriverHealth carries the gate's and the follower's limits once the lever is known: at
    the end effector's point in the flange frame, or in the camera frame where servod sends
    camera screws and the bridge has the hand-eye to judge them."""
    from servod_py.messages import LIMITS_CAMERA, LIMITS_FLANGE, LIMITS_NONE

    bus = ScriptedBus()
    s = Sender(bus)
    f_t_ee = np.eye(4)
    f_t_ee[:3, 3] = (0.0, 0.0, 0.1034)
    robot = FakeRobot(f_t_ee=f_t_ee)
    b = Bridge(args(camera_in_flange=[0.0, 0.0, np.pi / 2, 0.05, 0.0, 0.0]), robot, pf, bus)
    b.publish_health(now_ns(), 0, at_once=True)
    assert bus.health[-1].limits_frame == LIMITS_NONE, "no limits before the lever is measured"
    b.measured(robot.state())
    b.publish_health(now_ns(), 0, at_once=True)
    h = bus.health[-1]
    assert h.limits_frame == LIMITS_FLANGE
    assert list(h.limit_point) == [0.0, 0.0, 0.1034]
    assert (h.max_linear, h.max_angular, h.max_linear_accel, h.max_angular_accel) == (0.5, 1.0, 0.5, 1.0)
    assert (h.max_validity_ns, h.max_age_ns) == (200_000_000, 100_000_000)
    # Camera screws: the camera sits 5 cm along the flange's x, turned 90° about z, so the
    # end effector (0, 0, 0.1034) on the flange is at (0, 0.05, 0.1034) from the camera
    # in the camera's own axes (x_c = y_f, y_c = −x_f).
    s.send((0.0,) * 6, frame=0)
    b.take_commands(now_ns())
    b.publish_health(now_ns(), 0, at_once=True)
    h = bus.health[-1]
    assert h.limits_frame == LIMITS_CAMERA
    assert np.allclose(list(h.limit_point), [0.0, 0.05, 0.1034], atol=1e-12), list(h.limit_point)


def test_a_command_sent_while_the_cycle_was_delayed_is_not_from_the_future():
    """A cycle that read its clock, then was held up 5 ms (a busy host), takes a command
    servod stamped meanwhile: judged by the clock after taking it, it is obeyed, not refused
    as from the future (which would end the motion); one really from the future still is."""
    bus = ScriptedBus()
    s = Sender(bus)
    b = Bridge(args(), FakeRobot(), pf, bus)
    cycle_began = now_ns() - 5_000_000
    s.send((0.01, 0.0, 0.0, 0.0, 0.0, 0.0))
    b.take_commands(cycle_began)
    assert b.held is not None and b.gate.refused["future_stamp"] == 0, b.gate.refused
    s.send((0.01, 0.0, 0.0, 0.0, 0.0, 0.0))
    bus.pending[-1][1].stamp_ns = now_ns() + 50_000_000
    b.take_commands(now_ns())
    assert b.held is None and b.gate.refused["future_stamp"] == 1, b.gate.refused
