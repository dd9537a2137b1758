"""The jerk-limited follower against finite differences of its own output, the way the
robot judges it: a = Δv/dt, j = Δa/dt, from rest."""

import math
import random

import numpy as np
import pytest

from servod_py.franka.follower import JerkLimitedFollower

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
