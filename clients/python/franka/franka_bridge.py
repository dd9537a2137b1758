"""servod's Franka bridge: servod's VelocityCommands (the flange's twist, screw_frame 1) to
libfranka's Cartesian velocity interface, through pylibfranka, at the robot's 1 kHz.

Each control cycle: take the newest command off the bus without blocking, check it with
the bridge's own rules (nothing here comes from servod's safety code), turn the flange's
twist into O_dP_EE with the measured O_T_EE, and pass it through a jerk-limited follower so
that a step of the screw never reaches the robot as a step. Without a valid command the
follower brings the arm smoothly to rest and the motion is finished; a new valid command
starts a new one. The arm's state goes back on the bus as RobotState (the camera's pose,
for the simulated camera and for monitors).
"""

import ctypes
import math
import re
import sys
import time

import numpy as np

from servod_messages import RobotState, VelocityCommand

# Franka's Cartesian limits (libfranka's documentation, "Limits for Franka Research 3"):
# translation 3.0 m/s, 9 m/s², 4500 m/s³; rotation 2.5 rad/s, 17 rad/s², 8500 rad/s³.
FRANKA_LIMITS = {"v": 3.0, "a": 9.0, "j": 4500.0, "w": 2.5, "alpha": 17.0, "jerk_w": 8500.0}

REASONS = (
    "non_finite",
    "old_seq",
    "future_stamp",
    "expired",
    "validity_too_long",
    "over_limit",
    "wrong_frame",
)
SCREW_FRAME_CAMERA, SCREW_FRAME_FLANGE = 0, 1


def now_ns():
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def matrix_from_column_major(values):
    return np.array(values, dtype=np.float64).reshape(4, 4).T


def rigid_inverse(t):
    """The inverse of a rigid transform (no LAPACK call in the 1 kHz loop)."""
    out = np.eye(4)
    r = t[:3, :3].T
    out[:3, :3] = r
    out[:3, 3] = -r @ t[:3, 3]
    return out


def rotation_vector_matrix(r):
    r = np.asarray(r, dtype=np.float64)
    theta = float(np.linalg.norm(r))
    if theta < 1e-12:
        return np.eye(3)
    k = r / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * kx + (1.0 - math.cos(theta)) * kx @ kx


def transform(rotation_vector, translation):
    t = np.eye(4)
    t[:3, :3] = rotation_vector_matrix(rotation_vector)
    t[:3, 3] = translation
    return t


def quaternion_xyzw(r):
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method)."""
    tr = np.trace(r)
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        return ((r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s)
    i = int(np.argmax(np.diag(r)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k]) * 2.0
    q = [0.0, 0.0, 0.0, (r[k, j] - r[j, k]) / s]
    q[i] = 0.25 * s
    q[j] = (r[j, i] + r[i, j]) / s
    q[k] = (r[k, i] + r[i, k]) / s
    return tuple(q)


class Slot:
    """One message in shared memory between two processes, behind a sequence lock: the
    writer makes the counter odd, writes, makes it even; a reader retries until it copied
    under one even value. Neither side ever waits for the other."""

    HEADER = 8

    def __init__(self, buf, offset, kind):
        self.buf, self.offset, self.kind = buf, offset, kind
        self.size = ctypes.sizeof(kind)
        self.counter = ctypes.c_uint64.from_buffer(buf, offset)
        self.last_read = 0

    @staticmethod
    def span(kind):
        return Slot.HEADER + ctypes.sizeof(kind)

    def write(self, msg):
        self.counter.value += 1
        start = self.offset + self.HEADER
        self.buf[start : start + self.size] = bytes(msg)
        self.counter.value += 1

    def read_new(self):
        """The message if it changed since the last read, else None."""
        for _ in range(100):
            before = self.counter.value
            if before == self.last_read:
                return None
            if before & 1:
                continue
            start = self.offset + self.HEADER
            data = bytes(self.buf[start : start + self.size])
            if self.counter.value == before:
                self.last_read = before
                return self.kind.from_buffer_copy(data)
        return None


class Mailbox:
    """The bridge's two slots in one shared-memory block: the newest command (relay →
    control process) and the newest state (control process → relay)."""

    def __init__(self, shm):
        self.shm = shm
        self.command = Slot(shm.buf, 0, VelocityCommand)
        self.state = Slot(shm.buf, Slot.span(VelocityCommand), RobotState)

    @staticmethod
    def size():
        return Slot.span(VelocityCommand) + Slot.span(RobotState)

    def take_command(self):
        return self.command.read_new()

    def release(self):
        """Drops the views into the block so that it can be closed."""
        self.command.counter = self.state.counter = None

    def put_state(self, msg):
        self.state.write(msg)


def relay(shm_name, commands, state, parent_pid):
    """The bridge's bus process: iceoryx2 ↔ the mailbox. Kept out of the 1 kHz control
    process because a port's connection update (a subscriber leaving, a publisher killed)
    can take tens of milliseconds, and the robot aborts after 20 missed cycles. Its own
    stalls only delay commands, which then expire by their valid_until."""
    import os
    from multiprocessing import shared_memory

    import iceoryx2 as iox2

    from servod_bus import latest_value_service

    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    shm = shared_memory.SharedMemory(name=shm_name)
    box = Mailbox(shm)
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    sub = latest_value_service(node, commands, VelocityCommand).subscriber_builder().buffer_size(1).create()
    pub = latest_value_service(node, state, RobotState).publisher_builder().create()
    while os.getppid() == parent_pid:
        sample = sub.receive()
        newest = None
        while sample is not None:
            newest = VelocityCommand.from_buffer_copy(sample.payload().contents)
            sample = sub.receive()
        if newest is not None:
            box.command.write(newest)
        st = box.state.read_new()
        if st is not None:
            pub.loan_uninit().write_payload(st).send()
        time.sleep(0.0005)


class Gate:
    """The bridge's own checks of a VelocityCommand; counts every refusal by reason."""

    def __init__(self, max_linear, max_angular, max_validity_ns, max_future_ns=1_000_000, hand_eye=None):
        self.max_linear, self.max_angular = max_linear, max_angular
        self.max_validity_ns, self.max_future_ns = max_validity_ns, max_future_ns
        self.hand_eye = hand_eye  # ᶠT_c, only to accept camera-frame screws
        self.last_seq = 0
        self.refused = {r: 0 for r in REASONS}
        self.accepted = 0

    def check(self, c, now, in_force):
        """The flange twist in the flange frame (6 floats) if `c` may be obeyed, else None.
        `in_force`: whether an earlier command still holds; only then must seq increase (a
        restarted servod counts from 1 again, and an old command is refused by its
        valid_until anyway)."""
        screw = [c.screw[i] for i in range(6)]
        reason = None
        if not all(math.isfinite(x) for x in screw):
            reason = "non_finite"
        elif in_force and c.seq <= self.last_seq:
            reason = "old_seq"
        elif c.stamp_ns > now + self.max_future_ns:
            reason = "future_stamp"
        elif c.valid_until_ns <= now:
            reason = "expired"
        elif c.valid_until_ns - now > self.max_validity_ns:
            reason = "validity_too_long"
        elif c.screw_frame not in (SCREW_FRAME_FLANGE, SCREW_FRAME_CAMERA) or (
            c.screw_frame == SCREW_FRAME_CAMERA and self.hand_eye is None
        ):
            reason = "wrong_frame"
        elif math.hypot(*screw[:3]) > self.max_linear or math.hypot(*screw[3:]) > self.max_angular:
            reason = "over_limit"
        if reason is not None:
            self.refused[reason] += 1
            return None
        self.last_seq = c.seq
        self.accepted += 1
        if c.screw_frame == SCREW_FRAME_CAMERA:
            r, t = self.hand_eye[:3, :3], self.hand_eye[:3, 3]
            w = r @ np.array(screw[3:])
            v = r @ np.array(screw[:3]) + np.cross(t, w)
            return [*v, *w]
        return screw


class JerkLimitedFollower:
    """Follows a target velocity (a 3-vector) with bounded acceleration and jerk.

    The acceleration is steered towards the value that would still let it fall to zero
    (at the jerk limit) exactly when the velocity reaches the target, a·|a|/(2J) = error;
    its change per cycle is at most J·dt, so the commanded velocity is C² up to the jerk.
    """

    def __init__(self, accel, jerk):
        self.accel, self.jerk = accel, jerk
        self.v = np.zeros(3)
        self.a = np.zeros(3)

    def step(self, target, dt):
        error = np.asarray(target) - self.v
        e = float(np.linalg.norm(error))
        if e < 1e-12:
            wanted = np.zeros(3)
        else:
            # The largest acceleration that can still be taken back to zero before
            # overshooting, along the error's direction; the last cycle's term keeps it from
            # chattering around the target.
            speed = min(math.sqrt(2.0 * self.jerk * e), self.accel, e / dt)
            wanted = error / e * speed
        delta = wanted - self.a
        d = float(np.linalg.norm(delta))
        limit = self.jerk * dt
        if d > limit:
            delta *= limit / d
        self.a = self.a + delta
        self.v = self.v + self.a * dt
        return self.v

    def at_rest(self):
        return float(np.linalg.norm(self.v)) < 1e-6 and float(np.linalg.norm(self.a)) < 1e-4


class Timing:
    """Durations of the bridge's own work per cycle and the cycles the robot saw late."""

    def __init__(self):
        self.durations_us = []
        self.cycles = 0
        self.late = 0  # robot time advanced by more than one period between two reads
        self.missed = 0  # periods the robot had to extrapolate
        self.min_success_rate = 1.0

    def summary(self):
        d = np.array(self.durations_us) if self.durations_us else np.zeros(1)
        return {
            "cycles": self.cycles,
            "late_cycles": self.late,
            "missed_periods": self.missed,
            "callback_us_p50": float(np.percentile(d, 50)),
            "callback_us_p99": float(np.percentile(d, 99)),
            "callback_us_max": float(d.max()),
            "min_command_success_rate": self.min_success_rate,
        }


def franka_error_names(exc):
    """The reflex / error names in a libfranka ControlException's message."""
    found = re.findall(r'"([a-z_]+)"', str(exc))
    return found or ["unknown:" + str(exc)[:80]]


class Bridge:
    def __init__(self, args, robot, pf, bus):
        self.args, self.robot, self.pf, self.bus = args, robot, pf, bus
        self.hand_eye = transform(args.camera_in_flange[:3], args.camera_in_flange[3:]) if args.camera_in_flange else None
        self.gate = Gate(
            args.max_linear,
            args.max_angular,
            int(args.max_validity_ms * 1e6),
            hand_eye=self.hand_eye,
        )
        self.linear = JerkLimitedFollower(args.linear_accel, args.linear_jerk)
        self.angular = JerkLimitedFollower(args.angular_accel, args.angular_jerk)
        self.timing = Timing()
        self.errors = {}
        self.recoveries = 0
        self.motions = 0
        self.world_from_base = np.eye(4)
        self.held = None  # (flange twist, valid_until_ns, seq)
        self.state_seq = 0
        self.max_speed = [0.0, 0.0]  # the largest |v|, |ω| ever sent to the robot
        self.running = True

    # -- the bus ---------------------------------------------------------------------
    def take_command(self, now):
        newest = self.bus.take_command()
        if newest is not None:
            twist = self.gate.check(newest, now, self.valid_command(now))
            if twist is not None:
                self.held = (twist, newest.valid_until_ns, newest.seq)

    def valid_command(self, now):
        return self.held is not None and self.held[1] > now

    def publish_state(self, state, twist_base):
        o_t_ee = matrix_from_column_major(state.O_T_EE)
        f_t_ee = matrix_from_column_major(state.F_T_EE)
        o_t_f = o_t_ee @ rigid_inverse(f_t_ee)
        camera = o_t_f @ (self.hand_eye if self.hand_eye is not None else np.eye(4))
        world = self.world_from_base @ camera
        v_ee, w = np.asarray(twist_base[:3]), np.asarray(twist_base[3:])
        v_cam = v_ee + np.cross(w, camera[:3, 3] - o_t_ee[:3, 3])
        r = camera[:3, :3].T
        body = [*(r @ v_cam), *(r @ w)]
        msg = RobotState()
        self.state_seq += 1
        msg.seq = self.state_seq
        msg.stamp_ns = now_ns()
        msg.position[:] = [float(x) for x in world[:3, 3]]
        msg.orientation[:] = [float(x) for x in quaternion_xyzw(world[:3, :3])]
        msg.twist[:] = [float(x) for x in body]
        msg.last_command_seq = self.held[2] if self.held else 0
        self.bus.put_state(msg)

    # -- motions ---------------------------------------------------------------------
    def move_to_joints(self, q_goal, speed=0.4):
        """A quintic joint move (zero velocity and acceleration at both ends)."""
        pf = self.pf
        q0 = np.array(self.robot.read_once().q)
        q1 = np.array(q_goal, dtype=np.float64)
        duration = max(1.0, 1.875 * float(np.max(np.abs(q1 - q0))) / speed)
        ctl = self.robot.start_joint_position_control(pf.ControllerMode.JointImpedance)
        t = 0.0
        while True:
            state, period = ctl.readOnce()
            t += period.to_sec()
            tau = min(t / duration, 1.0)
            s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)
            cmd = pf.JointPositions([float(x) for x in q0 + s * (q1 - q0)])
            if tau >= 1.0:
                cmd.motion_finished = True
            ctl.writeOnce(cmd)
            if tau >= 1.0:
                return state

    def anchor(self, camera_in_world):
        """Defines the world frame so that the camera is at `camera_in_world` now."""
        state = self.robot.read_once()
        o_t_f = matrix_from_column_major(state.O_T_EE) @ rigid_inverse(matrix_from_column_major(state.F_T_EE))
        camera = o_t_f @ (self.hand_eye if self.hand_eye is not None else np.eye(4))
        self.world_from_base = camera_in_world @ rigid_inverse(camera)

    def servo(self):
        """One Cartesian velocity motion: until no valid command came for `idle_s` and the
        arm is at rest, then `motion_finished`."""
        pf, a = self.pf, self.args
        ctl = self.robot.start_cartesian_velocity_control(pf.ControllerMode.JointImpedance)
        self.motions += 1
        self.linear = JerkLimitedFollower(a.linear_accel, a.linear_jerk)
        self.angular = JerkLimitedFollower(a.angular_accel, a.angular_jerk)
        last_valid = time.monotonic()
        finishing = False
        publish_every = max(1, int(round(1000.0 / a.state_rate_hz)))
        cycle = 0
        while True:
            state, period = ctl.readOnce()
            t0 = time.perf_counter()
            dt_robot = period.to_sec()
            if cycle > 0 and dt_robot > 0.0015:
                self.timing.late += 1
                self.timing.missed += int(round(dt_robot * 1000.0)) - 1
            self.timing.min_success_rate = min(self.timing.min_success_rate, state.control_command_success_rate or 1.0)
            now = now_ns()
            self.take_command(now)
            o_t_ee = matrix_from_column_major(state.O_T_EE)
            if self.valid_command(now) and self.running and not finishing:
                last_valid = time.monotonic()
                twist = self.held[0]
                o_t_f = o_t_ee @ rigid_inverse(matrix_from_column_major(state.F_T_EE))
                w = o_t_f[:3, :3] @ np.array(twist[3:])
                v_f = o_t_f[:3, :3] @ np.array(twist[:3])
                # O_dP_EE is the EE point's velocity: the flange's plus ω × (EE − flange).
                v = v_f + np.cross(w, o_t_ee[:3, 3] - o_t_f[:3, 3])
                target_v, target_w = v, w
            else:
                target_v, target_w = np.zeros(3), np.zeros(3)
            dt = 0.001 * max(1, int(round(dt_robot * 1000.0))) if cycle > 0 else 0.001
            out_v = self.linear.step(target_v, dt)
            out_w = self.angular.step(target_w, dt)
            out = [float(x) for x in (*out_v, *out_w)]
            self.max_speed[0] = max(self.max_speed[0], float(np.linalg.norm(out_v)))
            self.max_speed[1] = max(self.max_speed[1], float(np.linalg.norm(out_w)))
            cmd = pf.CartesianVelocities(out)
            idle = time.monotonic() - last_valid > a.idle_s or not self.running
            if idle and self.linear.at_rest() and self.angular.at_rest():
                cmd = pf.CartesianVelocities([0.0] * 6)
                cmd.motion_finished = True
                finishing = True
            ctl.writeOnce(cmd)
            if cycle % publish_every == 0:
                self.publish_state(state, out)
            self.timing.durations_us.append((time.perf_counter() - t0) * 1e6)
            self.timing.cycles += 1
            cycle += 1
            if finishing:
                print(f"franka bridge: motion {self.motions} finished at rest", file=sys.stderr, flush=True)
                return

    def idle(self):
        """Between motions: publish the state and wait for a valid command."""
        while self.running:
            state = self.robot.read_once()
            now = now_ns()
            self.take_command(now)
            self.publish_state(state, [0.0] * 6)
            if self.valid_command(now):
                return True
            time.sleep(0.002)
        return False

    def run(self):
        while self.running:
            if not self.idle():
                break
            try:
                self.servo()
            except self.pf.ControlException as e:
                names = franka_error_names(e)
                for n in names:
                    self.errors[n] = self.errors.get(n, 0) + 1
                print(f"franka bridge: motion aborted by the robot: {', '.join(names)}", file=sys.stderr, flush=True)
                self.held = None
                if not self.args.recover:
                    return 1
                self.robot.automatic_error_recovery()
                self.recoveries += 1
                print("franka bridge: automatic error recovery done", file=sys.stderr, flush=True)
        return 0

    def summary(self):
        return {
            "motions": self.motions,
            "accepted": self.gate.accepted,
            "refused": self.gate.refused,
            "franka_errors": self.errors,
            "recoveries": self.recoveries,
            "max_linear_sent": self.max_speed[0],
            "max_angular_sent": self.max_speed[1],
            **self.timing.summary(),
        }
