"""A jerk-limited follower of a target velocity (a 3-vector), with a hard velocity bound.

The robot is sent v_k once per 1 ms period; the robot's own checks difference it:
a_k = (v_k − v_{k−1}) / dt and j_k = (a_k − a_{k−1}) / dt. This follower bounds exactly those
discrete quantities by norm: ‖v_k‖ ≤ V, ‖a_k‖ ≤ A, ‖j_k‖ ≤ J, on every step, including the
transients of a target that jumps, reverses or is cut while the follower accelerates.

Why the velocity bound holds: the follower never takes a step after which it could not
bring its acceleration back to zero (at the jerk limit, along the acceleration's own
direction) without leaving the ball ‖v‖ ≤ V. Call the velocity where that fastest unwind
ends v_stop(v, a) = v + D(‖a‖)·â. The invariant is ‖v_stop‖ ≤ V. The unwind moves v along
a straight segment from v to v_stop, so the whole unwind stays in the (convex) ball, and one
unwinding step leaves v_stop unchanged. So: each step tries the step that steers towards the
target; if that step would break the invariant, it takes the unwinding step instead, which
keeps it. Starting from rest (v_stop = 0) the invariant holds for ever.
"""

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

#: A 3-vector of plain floats.
Vec3 = tuple[float, float, float]

#: The robot's control period, s. The follower always steps by it: a period the robot
#: missed is stepped through, so the bounds hold for every period it extrapolated too.
PERIOD_S = 0.001


def unwind_gain(a_norm: float, jerk: float, dt: float) -> float:
    """How much the velocity still grows, along â, while an acceleration of norm `a_norm`
    is brought to zero at the jerk limit in steps of `dt`: dt · Σ_{i≥1} max(a − i·J·dt, 0)."""
    h = jerk * dt
    n = math.floor(a_norm / h)
    return dt * (n * a_norm - h * n * (n + 1) / 2.0)


def _norm(x) -> float:
    return math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])


def _scaled(x: Vec3, k: float) -> Vec3:
    return (x[0] * k, x[1] * k, x[2] * k)


class JerkLimitedFollower:
    """Follows a target velocity with ‖v‖ ≤ `max_velocity`, ‖a‖ ≤ `accel`, ‖j‖ ≤ `jerk`.

    Plain floats, not numpy: a 3-vector's numpy call costs about a microsecond, and this
    runs twice in every 1 ms cycle of the robot.
    """

    def __init__(self, max_velocity: float, accel: float, jerk: float, dt: float = PERIOD_S) -> None:
        for name, x in (("max_velocity", max_velocity), ("accel", accel), ("jerk", jerk), ("dt", dt)):
            if not (math.isfinite(x) and x > 0.0):
                raise ValueError(f"{name} must be positive and finite, got {x!r}")
        self.max_velocity, self.accel, self.jerk, self.dt = max_velocity, accel, jerk, dt
        self.v = (0.0, 0.0, 0.0)
        self.a = (0.0, 0.0, 0.0)
        #: Targets refused for holding a non-finite number (the follower then aims at rest).
        self.non_finite_targets = 0

    def stop_speed(self, v: Vec3, a: Vec3) -> float:
        """‖v_stop‖: the speed at which the velocity ends if the acceleration is unwound at once."""
        s = _norm(a)
        if s == 0.0:
            return _norm(v)
        k = unwind_gain(s, self.jerk, self.dt) / s
        return _norm((v[0] + a[0] * k, v[1] + a[1] * k, v[2] + a[2] * k))

    def step(self, target: "Sequence[float] | np.ndarray") -> Vec3:
        """One period towards `target` (3 numbers); returns the velocity to send (a tuple)."""
        tx, ty, tz = (float(target[0]), float(target[1]), float(target[2]))
        if not (math.isfinite(tx) and math.isfinite(ty) and math.isfinite(tz)):
            self.non_finite_targets += 1
            tx = ty = tz = 0.0
        t = math.sqrt(tx * tx + ty * ty + tz * tz)
        if t > self.max_velocity:
            k = self.max_velocity / t
            tx, ty, tz = tx * k, ty * k, tz * k
        v, a, dt, h = self.v, self.a, self.dt, self.jerk * self.dt
        # The acceleration that closes the gap as fast as the limits allow while it can still
        # be unwound before overshooting the target: a²/(2J) ≈ the remaining gap.
        ex, ey, ez = tx - v[0], ty - v[1], tz - v[2]
        e = math.sqrt(ex * ex + ey * ey + ez * ez)
        if e < 1e-12:
            wanted = (0.0, 0.0, 0.0)
        else:
            wanted = _scaled((ex, ey, ez), min(math.sqrt(2.0 * self.jerk * e), self.accel, e / dt) / e)
        # The step towards it: a jerk-limited change of a, a within its bound.
        delta = (wanted[0] - a[0], wanted[1] - a[1], wanted[2] - a[2])
        d = _norm(delta)
        if d > h:
            delta = _scaled(delta, h / d)
        na = (a[0] + delta[0], a[1] + delta[1], a[2] + delta[2])
        n = _norm(na)
        if n > self.accel:
            na = _scaled(na, self.accel / n)
        nv = (v[0] + na[0] * dt, v[1] + na[1] * dt, v[2] + na[2] * dt)
        if self.stop_speed(nv, na) > self.max_velocity:
            # The unwinding step: keeps v_stop where it is (see the module's docstring).
            s = _norm(a)
            na = _scaled(a, max(s - h, 0.0) / s) if s > 0.0 else (0.0, 0.0, 0.0)
            nv = (v[0] + na[0] * dt, v[1] + na[1] * dt, v[2] + na[2] * dt)
        self.a, self.v = na, nv
        return nv

    def at_rest(self) -> bool:
        return _norm(self.v) < 1e-6 and _norm(self.a) < 1e-4

    def stop_time_bound(self) -> float:
        """An upper bound on the time to rest from the current state with a zero target:
        unwind a (‖a‖/J), reach −A (A/J), brake the speed then gained, unwind again (A/J)."""
        a = _norm(self.a)
        v = _norm(self.v) + unwind_gain(a, self.jerk, self.dt)
        return a / self.jerk + 2.0 * self.accel / self.jerk + v / self.accel + 2.0 * self.dt


class WallClockPeriod:
    """The follower's step, in seconds, when it keeps the bridge's clock instead of the
    robot's periods (`--follow-wall-clock`, simulators only).

    franka-sim integrates its physics in real time, but its 1 kHz state stream runs only as
    often as it gets a core (0.6–0.84 of 1 kHz on a loaded 2-core machine), each state
    reporting one 1 ms period. A follower that steps 1 ms per period then changes speed at
    that fraction of its limits per second of real time, while the arm moves at what it is
    sent in real time: the arm brakes later than the law that drives it counts on. Stepping
    by the real time per period instead keeps the follower's limits per second of real time,
    as on a real robot, whose periods are its clock.

    The period starts at the first gap per period and is then smoothed (each cycle moves it
    `WEIGHT` of the way to the last gap per period, a gap counting as `MAX_S` at most), held
    within [`PERIOD_S`, `MAX_S`]; one lasts the bridge's life (the stream's rate is the
    host's, not a motion's), and at the first gap the follower is at rest. So
    what the robot differences per period changes smoothly: its acceleration is at most
    `MAX_S / PERIOD_S` times the follower's (2 rad/s² and 1 m/s² with the defaults, against
    Franka's 17 and 9), and the step moves by at most 1 % of a period a cycle, so the
    velocity bound, which the follower keeps for its current step, is not left by more than
    a millionth of it. (Catching up with whole extra steps instead made the robot's joint
    jerk jump, and franka-sim stopped the arm with cartesian_motion_generator_joint_
    acceleration_discontinuity.)"""

    WEIGHT = 0.01
    MAX_S = 2.0 * PERIOD_S

    def __init__(self) -> None:
        self.last_s: float | None = None
        self.smoothed_s: float | None = None

    def update(self, now_s: float, robot_periods: int) -> float:
        """The step for the cycle whose state arrived at `now_s` (the bridge's clock, s), the
        robot having reported `robot_periods` periods since the last one."""
        if self.last_s is not None:
            gap = min((now_s - self.last_s) / max(robot_periods, 1), self.MAX_S)
            self.smoothed_s = gap if self.smoothed_s is None else self.smoothed_s + self.WEIGHT * (gap - self.smoothed_s)
        self.last_s = now_s
        return PERIOD_S if self.smoothed_s is None else min(max(self.smoothed_s, PERIOD_S), self.MAX_S)
