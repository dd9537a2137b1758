"""servod's Franka bridge: servod's VelocityCommands to libfranka's Cartesian velocity
interface (O_dP_EE, the end effector's twist in the base frame), through pylibfranka, at
the robot's 1 kHz.

Each control cycle: take every command that arrived, judge each with the bridge's own gate
(gate.py: limits on the end effector's twist after every conversion), rotate the one in
force into the base frame with the measured pose, and pass it through the jerk-limited
follower (follower.py), whose output never leaves the configured limits. A refused or
expired command, a dead relay, or a non-finite measured pose means a zero target: the
follower brings the arm to rest and the motion is finished (after a refusal nothing more is
obeyed in that motion: a new one starts from a command accepted at rest). The arm's state goes back on the
bus as RobotState: the camera's pose by the hand-eye transform the bridge was given, else
the flange's, each saying which body it describes.
"""

import math
import os
import re
import signal
import sys
import time
from typing import Any

import numpy as np

from servod_py.franka.follower import PERIOD_S, JerkLimitedFollower, WallClockPeriod
from servod_py.franka.gate import SCREW_FRAME_CAMERA, SCREW_FRAME_FLANGE, Gate, Verdict, bounded_point, cross
from servod_py.franka.mailbox import RelayGone
from servod_py.franka.timing import CycleLog, Timing
from servod_py.messages import (
    DRIVER_FAULT,
    DRIVER_IDLE,
    DRIVER_MOVING,
    DRIVER_WAITING_FOR_OPERATOR,
    LIMITS_CAMERA,
    LIMITS_FLANGE,
    LIMITS_NONE,
    ROBOT_BODY_CAMERA,
    ROBOT_BODY_FLANGE,
    DriverHealth,
    RobotState,
    now_ns,
)
from servod_py.rigid import matrix_from_column_major, quaternion_xyzw, rigid_inverse, transform

#: How often the bridge's counters go on the bus, ns (DriverHealth, for monitoring).
HEALTH_EVERY_NS = 100_000_000

# Franka's Cartesian limits (libfranka's documentation, "Limits for Franka Research 3"):
# translation 3.0 m/s, 9 m/s², 4500 m/s³; rotation 2.5 rad/s, 17 rad/s², 8500 rad/s³.
FRANKA_LIMITS = {"v": 3.0, "a": 9.0, "j": 4500.0, "w": 2.5, "alpha": 17.0, "jerk_w": 8500.0}

#: Errors the bridge recovers from by itself when asked to (--recover): the link, not the
#: arm's surroundings. Anything else (a reflex, a limit) waits for the operator.
RECOVERABLE_BY_DEFAULT = ("communication_constraints_violation",)

#: libfranka's error names (franka::Errors, as its messages print them).
LIBFRANKA_ERRORS = (
    "joint_position_limits_violation",
    "cartesian_position_limits_violation",
    "self_collision_avoidance_violation",
    "joint_velocity_violation",
    "cartesian_velocity_violation",
    "force_control_safety_violation",
    "joint_reflex",
    "cartesian_reflex",
    "max_goal_pose_deviation_violation",
    "max_path_pose_deviation_violation",
    "cartesian_velocity_profile_safety_violation",
    "joint_position_motion_generator_start_pose_invalid",
    "joint_motion_generator_position_limits_violation",
    "joint_motion_generator_velocity_limits_violation",
    "joint_motion_generator_velocity_discontinuity",
    "joint_motion_generator_acceleration_discontinuity",
    "cartesian_position_motion_generator_start_pose_invalid",
    "cartesian_motion_generator_elbow_limit_violation",
    "cartesian_motion_generator_velocity_limits_violation",
    "cartesian_motion_generator_velocity_discontinuity",
    "cartesian_motion_generator_acceleration_discontinuity",
    "cartesian_motion_generator_elbow_sign_inconsistent",
    "cartesian_motion_generator_start_elbow_invalid",
    "cartesian_motion_generator_joint_position_limits_violation",
    "cartesian_motion_generator_joint_velocity_limits_violation",
    "cartesian_motion_generator_joint_velocity_discontinuity",
    "cartesian_motion_generator_joint_acceleration_discontinuity",
    "cartesian_position_motion_generator_invalid_frame",
    "force_controller_desired_force_tolerance_violation",
    "controller_torque_discontinuity",
    "start_elbow_sign_inconsistent",
    "communication_constraints_violation",
    "power_limit_violation",
    "joint_p2p_insufficient_torque_for_planning",
    "tau_j_range_violation",
    "instability_detected",
    "joint_move_in_wrong_direction",
    "cartesian_spline_motion_generator_violation",
    "joint_via_motion_generator_planning_joint_limit_violation",
    "gravity_vector_initialization_timeout",
    "gravity_vector_invalid_reading",
)

#: What marks an error as the arm's safety judgement (a collision, a force or torque, a
#: limit, a reflex, a deviation, an instability): only the operator recovers from those.
SAFETY_MARKERS = (
    "collision",
    "reflex",
    "force",
    "torque",
    "tau_j",
    "limit",
    "power",
    "velocity_violation",
    "deviation",
    "safety",
    "instability",
)


def may_recover_automatically(name: str) -> bool:
    """A libfranka error that is not a safety reflex: the only kind --auto-recover takes."""
    return name in LIBFRANKA_ERRORS and not any(m in name for m in SAFETY_MARKERS)


def auto_recover_refusal(names) -> str | None:
    """Why --auto-recover may not take `names`, or None."""
    for n in names:
        if n not in LIBFRANKA_ERRORS:
            return f"--auto-recover {n}: not a libfranka error name"
        if not may_recover_automatically(n):
            return f"--auto-recover {n}: a safety reflex or limit; only the operator may recover from it (SIGUSR1)"
    return None


class RecoveryBudget:
    """At most `count` automatic recoveries within any `window_s` of the robot's clock (the
    bridge's t_robot: the robot's periods in motion, which stands still between motions, so
    the window is at least as long in real time)."""

    def __init__(self, count: int, window_s: float) -> None:
        self.count, self.window_s = count, window_s
        self.spent: list[float] = []

    def allows(self, t_robot: float) -> bool:
        self.spent = [t for t in self.spent if t > t_robot - self.window_s]
        return len(self.spent) < self.count

    def spend(self, t_robot: float) -> None:
        self.spent.append(t_robot)

    def clear(self) -> None:
        self.spent = []


#: The start move's (--start-q) speed parameter, rad/s: no joint moves faster.
START_SPEED = 0.4


def start_move_limits(speed: float = START_SPEED) -> tuple[float, float, float]:
    """(velocity, acceleration, jerk) no joint of a start move exceeds, rad/s, rad/s², rad/s³.
    The quintic over Δ in T = max(1 s, 1.875 Δ / speed) peaks at 1.875 Δ/T, 5.7735 Δ/T² and
    60 Δ/T³; the last two are largest where T = 1 s and Δ = speed / 1.875. Braking on a stop
    keeps within the same three, so it takes at most 3A/J + V/A + A/2J (0.66 s at 0.4 rad/s)."""
    return speed, 5.7735 * speed / 1.875, 60.0 * speed / 1.875


#: Exit codes beyond 0 (done), 1 (the robot aborted a motion), 2 (bad input, no robot).
EXIT_FAULT, EXIT_RELAY_GONE = 3, 4


#: libfranka's exception types besides ControlException (franka/exception.h). pylibfranka
#: 0.21 exports some by name; the others reach Python as its FrankaException (the base,
#: which is not a RuntimeError). Each is a fault: latched, the bridge exits EXIT_FAULT.
FRANKA_FAULT_EXCEPTIONS = (
    "CommandException",
    "NetworkException",
    "InvalidOperationException",
    "RealtimeException",
    "IncompatibleVersionException",
    "ModelException",
    "ProtocolException",
    "FrankaException",
)


def franka_fault_types(pf) -> tuple[type[BaseException], ...]:
    """The libfranka exception classes `pf` exports, ControlException excepted."""
    found = (getattr(pf, name, None) for name in FRANKA_FAULT_EXCEPTIONS)
    return tuple(t for t in found if isinstance(t, type) and issubclass(t, BaseException))


#: Of those, the ones that say the robot cannot be reached (or understood) any more.
LINK_LOST_EXCEPTIONS = ("NetworkException", "ProtocolException", "IncompatibleVersionException")


def link_lost_types(pf) -> tuple[type[BaseException], ...]:
    """The libfranka exception classes `pf` exports that mean the link is lost."""
    found = (getattr(pf, name, None) for name in LINK_LOST_EXCEPTIONS)
    return tuple(t for t in found if isinstance(t, type) and issubclass(t, BaseException))


def franka_error_names(exc) -> list:
    """The reflex / error names in a libfranka ControlException's message, as libfranka's
    Errors prints them: ["name", "name"] (some names hold digits: joint_p2p_...)."""
    found = re.findall(r'"([A-Za-z0-9_]+)"', str(exc))
    return found or ["unknown:" + str(exc)[:80]]


def body_state(
    seq: int,
    stamp_ns: int,
    o_t_f: np.ndarray,
    o_t_ee: np.ndarray,
    twist_base,
    f_t_c: np.ndarray | None = None,
    world_from_base: np.ndarray | None = None,
) -> RobotState:
    """A RobotState of the camera at ᶠT_c = `f_t_c` on the flange (body CAMERA, carrying
    that ᶠT_c), or with `f_t_c` None of the flange itself (body FLANGE, identity hand-eye):
    its pose in the world (the base unless `world_from_base`) and its body twist, from the
    end effector's twist in the base frame."""
    pose = o_t_f if f_t_c is None else o_t_f @ f_t_c
    v_ee, w = np.asarray(twist_base[:3]), np.asarray(twist_base[3:])
    v = v_ee + cross(w, pose[:3, 3] - o_t_ee[:3, 3])
    r = pose[:3, :3].T
    world = pose if world_from_base is None else world_from_base @ pose
    msg = RobotState()
    msg.seq, msg.stamp_ns = seq, stamp_ns
    msg.position[:] = [float(x) for x in world[:3, 3]]
    msg.orientation[:] = [float(x) for x in quaternion_xyzw(world[:3, :3])]
    msg.twist[:] = [float(x) for x in (*(r @ v), *(r @ w))]
    if f_t_c is None:
        msg.body = ROBOT_BODY_FLANGE
        msg.camera_in_flange_translation[:] = [0.0, 0.0, 0.0]
        msg.camera_in_flange_rotation[:] = [0.0, 0.0, 0.0, 1.0]
    else:
        msg.body = ROBOT_BODY_CAMERA
        msg.camera_in_flange_translation[:] = [float(x) for x in f_t_c[:3, 3]]
        msg.camera_in_flange_rotation[:] = [float(x) for x in quaternion_xyzw(f_t_c[:3, :3])]
    return msg


def flange_state(seq: int, stamp_ns: int, o_t_f: np.ndarray, o_t_ee: np.ndarray, twist_base) -> RobotState:
    """The flange's pose in the robot's base (as the robot measures it: no hand-eye
    transform in it) and its body twist, for hand-eye calibration; body FLANGE."""
    return body_state(seq, stamp_ns, o_t_f, o_t_ee, twist_base)


class Bridge:
    def __init__(self, args, robot, pf, bus):
        self.args, self.robot, self.pf, self.bus = args, robot, pf, bus
        # ᶠT_c as calibrated: converts camera-frame screws.
        self.hand_eye = transform(args.camera_in_flange[:3], args.camera_in_flange[3:]) if args.camera_in_flange else None
        # ᶠT_c of a simulated camera's true mount: only for the simulated camera's own
        # service and the anchor, never for --state (servod sees what a real robot gives).
        sim = getattr(args, "simulated_camera_in_flange", None)
        self.sim_hand_eye = transform(sim[:3], sim[3:]) if sim else None
        # The follower's step by the bridge's clock (a simulator's stream behind real time).
        self.pace = WallClockPeriod() if args.follow_wall_clock else None
        self.gate = Gate(
            max_linear=args.max_linear,
            max_angular=args.max_angular,
            max_validity_ns=int(args.max_validity_ms * 1e6),
            max_age_ns=int(args.max_command_age_ms * 1e6),
            hand_eye=self.hand_eye,
        )
        self.timing = Timing()
        self.log = CycleLog(int(args.log_s * 1000)) if args.log else None
        self.errors: dict = {}
        self.recoveries = 0
        self.automatic_recoveries = 0
        self.budget_spent = 0  # errors left to the operator because the budget was spent
        self.budget = RecoveryBudget(getattr(args, "recover_budget", 3), getattr(args, "recover_window_s", 60.0))
        self.acknowledged = 0
        self.motions = 0
        self.ended_by_refusal = 0  # motions a refused command ended
        self.start_move_stopped = False  # a stop asked for during the start move braked it
        self.world_from_base = np.eye(4)
        self.lever = np.zeros(3)  # F_T_EE's translation, m (the end effector on the flange)
        self.lever_measured = False  # limits go out only once the lever is known
        self.commanded_frame = SCREW_FRAME_FLANGE  # the newest command's frame: the limits are told in it
        self.held: Verdict | None = None
        self.state_seq = 0
        self.max_speed = [0.0, 0.0]  # the largest |v|, |ω| ever sent to the robot
        self.fault: str | None = None
        self.faults: dict = {}
        self.running = True
        self.ack = False  # the operator's acknowledgement (SIGUSR1)
        self.t_robot = 0.0
        self.aborted = 0  # motions the robot aborted (a reflex, a limit, the link)
        self.reflexes = 0  # of them, those not by the link alone: what DriverHealth counts
        self.health_seq = 0
        self.health_due_ns = 0
        self.new_followers()

    def new_followers(self) -> None:
        a = self.args
        self.linear = JerkLimitedFollower(a.max_linear, a.linear_accel, a.linear_jerk)
        self.angular = JerkLimitedFollower(a.max_angular, a.angular_accel, a.angular_jerk)

    def set_fault(self, what: str) -> None:
        self.faults[what] = self.faults.get(what, 0) + 1
        if self.fault is None:
            self.fault = what
            print(f"franka bridge: fault: {what}; stopping the arm", file=sys.stderr, flush=True)

    # -- the bus ---------------------------------------------------------------------
    def take_commands(self, now: int) -> None:
        """Judges every command that arrived; a refused one leaves no command in force."""
        arrived = []
        if self.fault != "relay_gone":
            try:
                arrived = self.bus.commands()
            except RelayGone:
                self.set_fault("relay_gone")
        # Judged by the clock read after they were taken: one published while this cycle was
        # delayed after `now` was read is not from the future (a busy host delays a cycle by
        # milliseconds, and a refusal ends the motion).
        if arrived:
            now = max(now, now_ns())
        for publisher, c in arrived:
            if c.screw_frame in (SCREW_FRAME_FLANGE, SCREW_FRAME_CAMERA):
                self.commanded_frame = c.screw_frame
            self.held = self.gate.check(c, publisher, now, self.lever)
        if self.held is not None and not self.gate.still_valid(self.held, now):
            self.held = None

    def publish_state(self, state, o_t_ee: np.ndarray, twist_base) -> None:
        """RobotState on --state: the camera by the hand-eye transform the bridge was given
        (body CAMERA), else the flange (body FLANGE); the flange service and the simulated
        camera's true state beside it when asked for."""
        if self.fault == "relay_gone":
            return
        f_t_ee = matrix_from_column_major(state.F_T_EE)
        o_t_f = o_t_ee @ rigid_inverse(f_t_ee)
        self.state_seq += 1
        seq, stamp = self.state_seq, now_ns()
        msg = body_state(seq, stamp, o_t_f, o_t_ee, twist_base, self.hand_eye, self.world_from_base)
        msg.last_command_seq = self.held.seq if self.held else 0
        try:
            self.bus.put_state(msg)
            if getattr(self.args, "flange", None):
                self.bus.put_flange(flange_state(seq, stamp, o_t_f, o_t_ee, twist_base))
            if getattr(self.args, "simulated_camera_state", None) and self.sim_hand_eye is not None:
                truth = body_state(seq, stamp, o_t_f, o_t_ee, twist_base, self.sim_hand_eye, self.world_from_base)
                truth.last_command_seq = msg.last_command_seq
                self.bus.put_sim_state(truth)
        except RelayGone:
            self.set_fault("relay_gone")

    def publish_health(self, now: int, state: int, at_once: bool = False) -> None:
        """The bridge's own counters, at most every HEALTH_EVERY_NS unless `at_once`."""
        if (now < self.health_due_ns and not at_once) or self.fault == "relay_gone":
            return
        self.health_due_ns = now + HEALTH_EVERY_NS
        h = DriverHealth()
        self.health_seq += 1
        h.seq, h.stamp_ns, h.pid = self.health_seq, now, os.getpid()
        h.cycles, h.late_cycles, h.missed_periods = self.timing.cycles, self.timing.late, self.timing.missed
        h.commands_accepted = self.gate.accepted
        h.commands_refused = sum(self.gate.refused.values())
        h.reflexes, h.recoveries = self.reflexes, self.recoveries
        h.faults, h.motions = sum(self.faults.values()), self.motions
        h.state = DRIVER_FAULT if self.fault is not None else state
        self.put_limits(h)
        try:
            self.bus.put_health(h)
        except RelayGone:
            self.set_fault("relay_gone")

    def put_limits(self, h: DriverHealth) -> None:
        """The gate's and the follower's limits, for servod to keep its commands inside: in
        the frame servod commands in (a camera frame only where the gate has a hand-eye),
        the end effector's speed and acceleration norms, the validity and age caps."""
        if not self.lever_measured:
            h.limits_frame = LIMITS_NONE
            return
        camera = self.commanded_frame == SCREW_FRAME_CAMERA and self.hand_eye is not None
        h.limits_frame = LIMITS_CAMERA if camera else LIMITS_FLANGE
        point = bounded_point(SCREW_FRAME_CAMERA if camera else SCREW_FRAME_FLANGE, self.hand_eye, self.lever)
        h.limit_point[0], h.limit_point[1], h.limit_point[2] = (float(x) for x in point)
        h.max_linear, h.max_angular = self.gate.max_linear, self.gate.max_angular
        h.max_linear_accel, h.max_angular_accel = self.args.linear_accel, self.args.angular_accel
        h.max_validity_ns, h.max_age_ns = self.gate.max_validity_ns, self.gate.max_age_ns

    def measured(self, state: Any) -> tuple[np.ndarray, np.ndarray] | None:
        """(O_T_EE, F_T_EE), or None (and a fault) when the robot reported a non-finite pose."""
        o_t_ee = matrix_from_column_major(state.O_T_EE)
        f_t_ee = matrix_from_column_major(state.F_T_EE)
        if not (math.isfinite(sum(state.O_T_EE)) and math.isfinite(sum(state.F_T_EE))):
            self.set_fault("non_finite_state")
            return None
        self.lever = f_t_ee[:3, 3].copy()
        self.lever_measured = True
        return o_t_ee, f_t_ee

    # -- motions ---------------------------------------------------------------------
    def move_to_joints(self, q_goal, speed: float = START_SPEED):
        """A quintic joint move (zero velocity and acceleration at both ends). A stop asked
        for on the way (SIGTERM) brakes every joint to rest within the move's own limits
        (start_move_limits) and ends the move there."""
        pf = self.pf
        q0 = np.array(self.robot.read_once().q)
        q1 = np.array(q_goal, dtype=np.float64)
        duration = max(1.0, 1.875 * float(np.max(np.abs(q1 - q0))) / speed)
        v_max, a_max, j_max = start_move_limits(speed)
        ctl = self.robot.start_joint_position_control(pf.ControllerMode.JointImpedance)
        t = 0.0
        sent = [q0.copy(), q0.copy(), q0.copy()]  # the last three positions commanded
        brakes: list[JerkLimitedFollower] | None = None
        while True:
            state, period = ctl.readOnce()
            if brakes is None and not self.running:
                brakes = self.start_move_brakes(sent, v_max, a_max, j_max)
                print("franka bridge: stop asked for during the start move: braking", file=sys.stderr, flush=True)
            if brakes is None:
                t += period.to_sec()
                tau = min(t / duration, 1.0)
                s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)
                q = q0 + s * (q1 - q0)
                done = tau >= 1.0
            else:
                # Each period the robot reports is stepped through, as in servo().
                q = sent[-1].copy()
                for _ in range(max(1, int(round(period.to_sec() / PERIOD_S)))):
                    v = np.array([f.step((0.0, 0.0, 0.0))[0] for f in brakes])
                    q = q + v * PERIOD_S
                done = all(f.at_rest() for f in brakes)
                self.start_move_stopped = True
            sent = [sent[1], sent[2], q]
            cmd = pf.JointPositions([float(x) for x in q])
            if done:
                cmd.motion_finished = True
            ctl.writeOnce(cmd)
            if done:
                return state

    @staticmethod
    def start_move_brakes(sent, v_max: float, a_max: float, j_max: float) -> list[JerkLimitedFollower]:
        """One follower per joint, started at the joint's velocity and acceleration as the
        robot differences the positions sent (so no step in either at the switch)."""
        v1 = (sent[1] - sent[0]) / PERIOD_S
        v2 = (sent[2] - sent[1]) / PERIOD_S
        a2 = (v2 - v1) / PERIOD_S
        brakes = []
        for v, a in zip(v2, a2, strict=True):
            f = JerkLimitedFollower(v_max, a_max, j_max)
            f.v, f.a = (float(v), 0.0, 0.0), (float(a), 0.0, 0.0)
            brakes.append(f)
        return brakes

    def anchor(self, camera_in_world: np.ndarray) -> None:
        """Defines the world frame so that the camera is at `camera_in_world` now."""
        state = self.robot.read_once()
        o_t_f = matrix_from_column_major(state.O_T_EE) @ rigid_inverse(matrix_from_column_major(state.F_T_EE))
        # The camera the world is drawn around: the simulated one where there is one.
        f_t_c = self.sim_hand_eye if self.sim_hand_eye is not None else self.hand_eye
        camera = o_t_f if f_t_c is None else o_t_f @ f_t_c
        self.world_from_base = camera_in_world @ rigid_inverse(camera)

    def target(self, o_t_ee: np.ndarray, f_t_ee: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The end effector's twist in the base frame for the command in force."""
        r_of = (o_t_ee @ rigid_inverse(f_t_ee))[:3, :3]
        assert self.held is not None, "called with a command in force only"
        return r_of @ self.held.v, r_of @ self.held.w

    def servo(self) -> None:
        """One Cartesian velocity motion: until no valid command came for `idle_s`, a
        command was refused, a stop or a fault, and the arm is at rest; then
        `motion_finished`. A refusal ends the motion: what comes after it, valid or not, is
        judged but not obeyed, and only a command accepted once the arm is at rest and the
        motion finished (in idle()) starts the next one."""
        pf, a = self.pf, self.args
        ctl = self.robot.start_cartesian_velocity_control(pf.ControllerMode.JointImpedance)
        self.motions += 1
        # A change of state goes on the bus at once, not at the next tenth of a second.
        self.publish_health(now_ns(), DRIVER_MOVING, at_once=True)
        self.new_followers()
        last_valid = time.monotonic()
        robot_start, wall_start = self.t_robot, time.monotonic()
        publish_every = max(1, int(round(1000.0 / a.state_rate_hz)))
        cycle = 0
        zero = np.zeros(3)
        refusals_at_start = self.gate.refusals
        refused = False  # a command was refused in this motion: it is ending
        while True:
            state, period = ctl.readOnce()
            t0 = time.perf_counter()
            periods = max(1, int(round(period.to_sec() / PERIOD_S))) if cycle > 0 else 1
            if periods > 1:
                self.timing.late += 1
                self.timing.missed += periods - 1
            self.t_robot += periods * PERIOD_S
            self.timing.motion_clock(self.motions, self.t_robot - robot_start, time.monotonic() - wall_start)
            if cycle >= 100:  # libfranka's rate is over the last 100 cycles
                self.timing.success_rate(state.control_command_success_rate)
            now = now_ns()
            pose = self.measured(state)
            self.take_commands(now)
            if not refused and self.gate.refusals != refusals_at_start:
                refused = True
                self.ended_by_refusal += 1
                print(f"franka bridge: a command refused: motion {self.motions} ends", file=sys.stderr, flush=True)
            if refused:
                self.held = None  # nothing after a refusal is obeyed in this motion
            target_v, target_w = zero, zero
            if self.held is not None and pose is not None and self.running and self.fault is None:
                last_valid = time.monotonic()
                target_v, target_w = self.target(*pose)
            if self.pace is not None:
                self.linear.dt = self.angular.dt = self.pace.update(t0, periods)
            for _ in range(periods):
                out_v = self.linear.step(target_v)
                out_w = self.angular.step(target_w)
            out = [float(x) for x in (*out_v, *out_w)]
            self.max_speed[0] = max(self.max_speed[0], math.hypot(*out_v))
            self.max_speed[1] = max(self.max_speed[1], math.hypot(*out_w))
            cmd = pf.CartesianVelocities(out)
            stopping = refused or time.monotonic() - last_valid > a.idle_s or not self.running or self.fault is not None
            finishing = stopping and self.linear.at_rest() and self.angular.at_rest()
            if finishing:
                cmd = pf.CartesianVelocities([0.0] * 6)
                cmd.motion_finished = True
            ctl.writeOnce(cmd)
            o_t_ee = pose[0] if pose is not None else matrix_from_column_major(state.O_T_EE)
            if self.log is not None:
                target = [*target_v, *target_w]
                self.log.add(
                    self.t_robot, self.held.seq if self.held else 0, sum(self.gate.refused.values()), target, out, o_t_ee, now
                )
            if cycle % publish_every == 0 and pose is not None:
                self.publish_state(state, o_t_ee, out)
            self.publish_health(now, DRIVER_MOVING)
            self.timing.record((time.perf_counter() - t0) * 1e6)
            cycle += 1
            if finishing:
                print(f"franka bridge: motion {self.motions} finished at rest", file=sys.stderr, flush=True)
                return

    def idle(self) -> bool:
        """Between motions: publish the state and wait for a valid command."""
        while self.running and self.fault is None:
            state = self.robot.read_once()
            now = now_ns()
            pose = self.measured(state)
            self.take_commands(now)
            if pose is not None:
                self.publish_state(state, pose[0], [0.0] * 6)
                if self.held is not None:
                    return True
            self.publish_health(now, DRIVER_IDLE)
            time.sleep(0.002)
        return False

    def wait_for_operator(self, names) -> bool:
        """After an error the bridge may not recover from by itself: hold still, obey
        nothing, until the operator acknowledges (SIGUSR1). False if stopped instead."""
        print(
            f"franka bridge: {', '.join(names)}: waiting for the operator's acknowledgement "
            f"before recovering (kill -USR1 {os.getpid()})",
            file=sys.stderr,
            flush=True,
        )
        self.ack = False
        while self.running and not self.ack:
            try:
                state = self.robot.read_once()
                pose = self.measured(state)
                if pose is not None:
                    self.publish_state(state, pose[0], [0.0] * 6)
            except link_lost_types(self.pf) as e:
                # The link lost while waiting: a fault, latched, not an acknowledgement later
                # recovering a robot nobody can reach.
                self.franka_fault(e)
                return False
            except RuntimeError:  # pylibfranka's others: the robot is there, the wait goes on
                pass
            self.publish_health(now_ns(), DRIVER_WAITING_FOR_OPERATOR)
            try:
                self.bus.commands()  # commands from before the acknowledgement are dropped
            except RelayGone:
                self.set_fault("relay_gone")
            self.held = None
            if self.fault is not None:
                return False
            time.sleep(0.01)
        if not self.ack:
            return False
        self.acknowledged += 1
        print("franka bridge: acknowledged by the operator", file=sys.stderr, flush=True)
        return True

    def recover(self, names) -> bool:
        """Error recovery after an aborted motion, by the rules of --recover and
        --auto-recover; False when the bridge is to exit instead."""
        if not self.args.recover:
            return False
        # The command line refuses safety reflexes in --auto-recover; checked again here.
        allowed = {n for n in (*RECOVERABLE_BY_DEFAULT, *(self.args.auto_recover or [])) if may_recover_automatically(n)}
        automatic = all(n in allowed for n in names)
        if automatic and not self.budget.allows(self.t_robot):
            self.budget_spent += 1
            print(
                f"franka bridge: {self.budget.count} automatic recoveries within {self.budget.window_s:g} s of the "
                "robot's time already: this one is the operator's",
                file=sys.stderr,
                flush=True,
            )
            automatic = False
        if automatic:
            self.budget.spend(self.t_robot)
        elif self.wait_for_operator(names):
            self.budget.clear()  # the operator has looked: the budget starts again
        else:
            return False
        try:
            self.robot.automatic_error_recovery()
        except RuntimeError as e:  # pylibfranka's exceptions are RuntimeErrors
            print(f"franka bridge: error recovery failed: {e}", file=sys.stderr, flush=True)
            return False
        self.recoveries += 1
        self.automatic_recoveries += automatic
        self.held = None
        print("franka bridge: error recovery done", file=sys.stderr, flush=True)
        return True

    def franka_fault(self, e: BaseException) -> None:
        """A libfranka exception other than a ControlException (the link lost, a command
        refused, a protocol error...; cli.drive catches them): the robot has stopped the
        motion itself, its control loop having ended with the exception. A fault: counted,
        on the bus, and the bridge exits EXIT_FAULT, not by a traceback."""
        name = type(e).__name__
        self.errors[name] = self.errors.get(name, 0) + 1
        self.set_fault("libfranka_" + name)
        print(f"franka bridge: libfranka {name}: {e}", file=sys.stderr, flush=True)
        self.held = None
        self.publish_health(now_ns(), DRIVER_FAULT, at_once=True)

    def run(self) -> int:
        while self.running:
            if not self.idle():
                break
            names = None
            try:
                self.servo()
            except self.pf.ControlException as e:
                names = franka_error_names(e)
                self.aborted += 1
                if not all(n in RECOVERABLE_BY_DEFAULT for n in names):
                    self.reflexes += 1
                self.publish_health(now_ns(), DRIVER_IDLE, at_once=True)
                for n in names:
                    self.errors[n] = self.errors.get(n, 0) + 1
                print(f"franka bridge: motion aborted by the robot: {', '.join(names)}", file=sys.stderr, flush=True)
                self.held = None
            # Recovered outside the handler: its traceback holds servo()'s frame and with it
            # the motion's control object, whose lock would make every read while waiting fail.
            if names is not None and not self.recover(names):
                return 1 if self.fault is None else self.exit_code()
            if self.fault is not None:
                break
        return self.exit_code()

    def exit_code(self) -> int:
        if self.fault == "relay_gone":
            return EXIT_RELAY_GONE
        return EXIT_FAULT if self.fault is not None else 0

    def summary(self) -> dict:
        return {
            "motions": self.motions,
            "accepted": self.gate.accepted,
            "refused": self.gate.refused,
            "franka_errors": self.errors,
            "recoveries": self.recoveries,
            "start_move_stopped": self.start_move_stopped,
            "motions_ended_by_refusal": self.ended_by_refusal,
            "automatic_recoveries": self.automatic_recoveries,
            "recover_budget_spent": self.budget_spent,
            "acknowledged": self.acknowledged,
            "faults": self.faults,
            "max_linear_sent": self.max_speed[0],
            "max_angular_sent": self.max_speed[1],
            "non_finite_targets": self.linear.non_finite_targets + self.angular.non_finite_targets,
            **self.timing.summary(),
        }


def install_acknowledgement(bridge: Bridge) -> None:
    """SIGUSR1: the operator acknowledges an error (see Bridge.wait_for_operator)."""

    def ack(_sig, _frame):
        bridge.ack = True

    signal.signal(signal.SIGUSR1, ack)
