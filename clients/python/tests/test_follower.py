"""The jerk-limited follower against finite differences of its own output, the way the
robot judges it: a = Δv/dt, j = Δa/dt, from rest."""

import math
import random

import numpy as np
import pytest

from servod_py.franka.follower import JerkLimitedFollower, WallClockPeriod

DT = 0.001
TOL = 1e-3  # the bounds hold to 0.1 %


def run(follower, targets):
    return np.array([follower.step(t) for t in targets])


def differences(v):
    """Velocity, acceleration and jerk norms per period, the robot's way (from rest)."""
    v = np.vstack([np.zeros((2, 3)), v])
    a = np.diff(v, axis=0) / DT
    j = np.diff(a, axis=0) / DT
    return np.linalg.norm(v, axis=1), np.linalg.norm(a, axis=1), np.linalg.norm(j, axis=1)


def random_direction(rng):
    d = np.array([rng.gauss(0, 1) for _ in range(3)])
    return d / np.linalg.norm(d)


def random_targets(rng, vmax, n):
    """Steps, reversals and cuts at random moments (so also while accelerating), some
    beyond the limit, some at it, some zero."""
    out: list = []
    t = np.zeros(3)
    while len(out) < n:
        kind = rng.random()
        if kind < 0.3:
            t = random_direction(rng) * vmax * rng.uniform(0.2, 1.5)
        elif kind < 0.5:
            t = -t
        elif kind < 0.65:
            t = np.zeros(3)
        elif kind < 0.8:
            t = t * rng.uniform(0.0, 0.5)  # a cut
        else:
            t = random_direction(rng) * vmax  # at the limit
        out.extend([t] * rng.randint(1, 120))
    return out[:n]


def test_ten_thousand_random_target_sequences_never_exceed_velocity_acceleration_or_jerk():
    rng = random.Random(28)
    worst = [0.0, 0.0, 0.0]
    for _ in range(10_000):
        vmax, accel = rng.uniform(0.05, 1.0), rng.uniform(0.2, 5.0)
        jerk = accel * rng.uniform(2.0, 50.0)
        f = JerkLimitedFollower(vmax, accel, jerk)
        v, a, j = differences(run(f, random_targets(rng, vmax, 150)))
        worst = [max(worst[0], v.max() / vmax), max(worst[1], a.max() / accel), max(worst[2], j.max() / jerk)]
    assert worst[0] <= 1 + TOL and worst[1] <= 1 + TOL and worst[2] <= 1 + TOL, worst


def test_a_step_to_the_limit_does_not_overshoot_it_with_a_slow_jerk():
    # 2 m/s² at 5 m/s³: braking the acceleration takes 0.4 s and gains a²/2j = 0.4 m/s, which a
    # follower that brakes only when it reaches the target overshoots by (0.61 against 0.5).
    f = JerkLimitedFollower(0.5, 2.0, 5.0)
    v, a, j = differences(run(f, [(0.5, 0.0, 0.0)] * 3000))
    assert v.max() <= 0.5 * (1 + TOL), v.max()
    assert a.max() <= 2.0 * (1 + TOL) and j.max() <= 5.0 * (1 + TOL)
    assert abs(f.v[0] - 0.5) < 1e-6, "it must still reach the target"


@pytest.mark.parametrize("target", [(0.3, -0.2, 0.1), (0.0, 0.0, -0.45)])
def test_it_reaches_a_constant_target_and_settles_with_zero_acceleration(target):
    f = JerkLimitedFollower(0.5, 1.0, 10.0)
    run(f, [target] * 3000)
    assert np.allclose(f.v, target, atol=1e-9) and np.linalg.norm(f.a) < 1e-9


def test_a_reversal_at_full_speed_stays_inside_the_bounds():
    f = JerkLimitedFollower(0.5, 0.5, 5.0)
    out = run(f, [(0.5, 0, 0)] * 2000 + [(-0.5, 0, 0)] * 4000)
    v, a, j = differences(out)
    assert v.max() <= 0.5 * (1 + TOL) and a.max() <= 0.5 * (1 + TOL) and j.max() <= 5.0 * (1 + TOL)
    assert abs(out[-1][0] + 0.5) < 1e-6


def test_a_non_finite_target_is_taken_as_rest_and_counted():
    f = JerkLimitedFollower(0.5, 0.5, 5.0)
    run(f, [(0.4, 0, 0)] * 1500)
    out = run(f, [(math.nan, 0, 0)] * 3000 + [(0, math.inf, 0)])
    assert np.all(np.isfinite(out))
    assert f.at_rest()
    assert f.non_finite_targets == 3001


def test_the_stop_time_bound_holds_from_random_moving_states():
    rng = random.Random(7)
    for _ in range(300):
        f = JerkLimitedFollower(0.5, 0.5, 5.0)
        run(f, random_targets(rng, 0.5, rng.randint(50, 1500)))
        bound = f.stop_time_bound()
        steps = 0
        while not f.at_rest():
            f.step((0.0, 0.0, 0.0))
            steps += 1
        assert steps * DT <= bound, (steps * DT, bound)


def test_limits_must_be_positive_and_finite():
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            JerkLimitedFollower(bad, 1.0, 1.0)


def smoothed(arrivals_s, periods=None):
    """The follower's steps WallClockPeriod gives for states arriving at `arrivals_s` (each
    reporting one period unless `periods` says otherwise)."""
    clock = WallClockPeriod()
    periods = periods or [1] * len(arrivals_s)
    return np.array([clock.update(t, p) for t, p in zip(arrivals_s, periods, strict=True)])


def test_a_stream_behind_real_time_steps_the_follower_by_the_real_time_per_period():
    # States every 1.4 ms, each one robot period: after half a second the follower steps
    # 1.4 ms a period, so its limits hold per second of real time.
    steps = smoothed([k * 0.0014 for k in range(1000)])
    assert steps[1:] == pytest.approx(0.0014, rel=1e-6)
    # Then 1.8 ms: at most 1 % of a period a cycle towards it.
    steps = smoothed([k * 0.0014 for k in range(100)] + [0.1386 + k * 0.0018 for k in range(1, 1000)])
    assert np.all(np.abs(np.diff(steps[1:])) <= 0.01 * DT + 1e-15)
    assert steps[-1] == pytest.approx(0.0018, rel=1e-3)


def test_a_stream_at_real_time_with_jitter_keeps_the_robots_period():
    rng = random.Random(3)
    steps = smoothed([k * 0.001 + rng.uniform(-2e-4, 2e-4) for k in range(5000)])
    # The first gap, jittered, sets the start (the follower is then at rest); a few hundred
    # cycles later the step is the robot's period to 1 %.
    assert steps.min() >= DT and steps[500:].max() <= 1.01 * DT, (steps.min(), steps[500:].max())


def test_a_stall_counts_as_two_periods_at_most_and_moves_the_step_by_a_hundredth_of_one():
    arrivals = [k * 0.001 for k in range(10)] + [0.009 + 0.050 + k * 0.001 for k in range(1, 10)]
    steps = smoothed(arrivals)
    assert steps[10] - steps[9] == pytest.approx(0.01 * (WallClockPeriod.MAX_S - DT), abs=1e-12)
    assert steps.max() <= WallClockPeriod.MAX_S


def test_periods_the_robot_reports_missed_share_the_gap():
    # A gap of 5 ms with 5 periods reported missed: 1 ms per period, the robot's own.
    assert smoothed([0.0, 0.001, 0.006], periods=[1, 1, 5]) == pytest.approx([DT] * 3)
