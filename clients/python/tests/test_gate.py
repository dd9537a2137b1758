"""The bridge's gate: every refusal, and the limits judged on the twist actually sent
(hand-eye and lever arm included), against finite differences of a rigid motion."""

import math
import random

import numpy as np
import pytest

from servod_py.franka.gate import SCREW_FRAME_CAMERA, SCREW_FRAME_FLANGE, Gate, bounded_point, end_effector_twist
from servod_py.messages import VelocityCommand
from servod_py.rigid import rotation_vector_matrix, transform

NOW = 50_000_000_000
MS = 1_000_000


def command(seq=1, screw=(0.0, 0.0, 0.1, 0.0, 0.0, 0.0), stamp=NOW, valid_ms=50, frame=SCREW_FRAME_FLANGE):
    c = VelocityCommand()
    c.seq, c.stamp_ns, c.valid_until_ns = seq, stamp, stamp + valid_ms * MS
    c.screw[:] = list(screw)
    c.screw_frame = frame
    return c


def gate(hand_eye=None):
    return Gate(max_linear=0.5, max_angular=1.0, max_validity_ns=200 * MS, max_age_ns=100 * MS, hand_eye=hand_eye)


LEVER = np.zeros(3)


def refusal(g, c, publisher=1, now=NOW, lever=LEVER):
    before = dict(g.refused)
    assert g.check(c, publisher, now, lever) is None
    changed = [r for r in g.refused if g.refused[r] != before[r]]
    assert len(changed) == 1
    return changed[0]


def test_every_refusal_has_its_reason():
    g = gate()
    assert g.check(command(seq=5), 1, NOW, LEVER) is not None
    assert refusal(g, command(seq=6, screw=(math.nan, 0, 0, 0, 0, 0))) == "non_finite"
    assert refusal(g, command(seq=6, screw=(0, 0, 0, 0, math.inf, 0))) == "non_finite"
    assert refusal(g, command(seq=5)) == "old_seq"
    assert refusal(g, command(seq=6, stamp=NOW + 5 * MS)) == "future_stamp"
    assert refusal(g, command(seq=6, stamp=NOW - 60 * MS, valid_ms=50)) == "expired"
    assert refusal(g, command(seq=6, stamp=NOW, valid_ms=500)) == "validity_too_long"
    assert refusal(g, command(seq=6, frame=7)) == "wrong_frame"
    assert refusal(g, command(seq=6, frame=SCREW_FRAME_CAMERA)) == "wrong_frame"  # no hand-eye given
    assert refusal(g, command(seq=6, screw=(0, 0, 0.6, 0, 0, 0))) == "over_limit"
    assert refusal(g, command(seq=6, screw=(0, 0, 0, 0, 0, 1.1))) == "over_limit"
    assert g.accepted == 1


def test_a_command_stamped_ten_seconds_ago_is_refused_even_if_valid_until_is_ahead():
    g = gate()
    c = command(stamp=NOW - 10_000 * MS)
    c.valid_until_ns = NOW + 100 * MS
    assert refusal(g, c) == "too_old"


def test_valid_until_equal_to_now_is_still_valid_and_one_ns_later_is_not():
    g = gate()
    c = command(stamp=NOW - 50 * MS, valid_ms=50)
    verdict = g.check(c, 1, NOW, LEVER)
    assert verdict is not None and g.still_valid(verdict, NOW)
    assert not g.still_valid(verdict, NOW + 1)


def test_a_new_publisher_may_start_again_from_seq_1_and_the_old_one_is_never_obeyed_again():
    g = gate()
    assert g.check(command(seq=2**64 - 1), 111, NOW, LEVER) is not None  # a stranger's seq = u64::MAX
    assert refusal(g, command(seq=1), publisher=111) == "old_seq"
    assert g.check(command(seq=1), 222, NOW, LEVER) is not None  # a restarted servod
    assert g.check(command(seq=2), 222, NOW, LEVER) is not None
    assert refusal(g, command(seq=2**64 - 1), publisher=111) == "retired_publisher"
    assert g.check(command(seq=3), 222, NOW, LEVER) is not None


def test_a_camera_screw_within_its_own_norm_is_refused_when_the_flange_moves_faster():
    # ᶠT_c a pure 0.2 m translation along x; the camera screw (0, 0.5, 0, 0, 0, −1) has
    # |v| = 0.5 m/s, but the flange moves at v + t × ω = (0, 0.7, 0).
    hand_eye = transform((0, 0, 0), (0.2, 0, 0))
    g = gate(hand_eye)
    assert refusal(g, command(screw=(0, 0.5, 0, 0, 0, -1.0), frame=SCREW_FRAME_CAMERA)) == "over_limit"
    v, w = end_effector_twist((0, 0.5, 0, 0, 0, -1.0), SCREW_FRAME_CAMERA, hand_eye, LEVER)
    assert np.allclose(v, (0, 0.7, 0)) and np.allclose(w, (0, 0, -1))


def test_the_lever_arm_to_the_end_effector_counts_too():
    g = gate()
    # ω = 1 rad/s about x with the end effector 0.1 m down z: 0.1 m/s more along −y.
    lever = np.array([0.0, 0.0, 0.1])
    assert refusal(g, command(screw=(0, -0.45, 0, 0.9, 0, 0)), lever=lever) == "over_limit"
    assert g.check(command(seq=2, screw=(0, 0.45, 0, 0.9, 0, 0)), 1, NOW, lever) is not None


def skew(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def end_effector_path(camera_screw, hand_eye, lever, dt):
    """The end effector's pose in the (initial) flange frame after the camera moved by its
    body twist for ±dt: T_c(dt) = X · exp(ξ dt), flange = T_c(dt) · X⁻¹, end effector =
    flange · lever. The exponential to first order: central differences cancel the rest."""
    out = []
    for s in (-dt, dt):
        step = np.eye(4)
        step[:3, :3] = rotation_vector_matrix(np.asarray(camera_screw[3:]) * s)
        step[:3, 3] = np.asarray(camera_screw[:3]) * s
        flange = hand_eye @ step @ np.linalg.inv(hand_eye)
        out.append((flange[:3, :3], flange[:3, :3] @ lever + flange[:3, 3]))
    return out


def test_the_converted_twist_is_the_end_effectors_motion_by_finite_differences():
    rng = random.Random(1)
    for _ in range(200):
        hand_eye = transform([rng.uniform(-1, 1) for _ in range(3)], [rng.uniform(-0.2, 0.2) for _ in range(3)])
        lever = np.array([rng.uniform(-0.1, 0.1) for _ in range(3)])
        screw = [rng.uniform(-0.3, 0.3) for _ in range(3)] + [rng.uniform(-1, 1) for _ in range(3)]
        dt = 1e-6
        (r0, p0), (r1, p1) = end_effector_path(screw, hand_eye, lever, dt)
        v_truth = (p1 - p0) / (2 * dt)
        w_truth = np.array([(r1 - r0)[2, 1], (r1 - r0)[0, 2], (r1 - r0)[1, 0]]) / (2 * dt)
        v, w = end_effector_twist(screw, SCREW_FRAME_CAMERA, hand_eye, lever)
        assert np.allclose(v, v_truth, atol=1e-7) and np.allclose(w, w_truth, atol=1e-7)


@pytest.mark.parametrize("frame", [SCREW_FRAME_FLANGE, SCREW_FRAME_CAMERA])
def test_an_accepted_command_never_converts_to_more_than_the_limits(frame):
    rng = random.Random(frame)
    hand_eye = transform((0.3, -0.2, 0.5), (0.2, 0.0, 0.0))
    lever = np.array([0.0, 0.0, 0.1])
    g = gate(hand_eye)
    for seq in range(1, 5000):
        screw = [rng.uniform(-0.6, 0.6) for _ in range(3)] + [rng.uniform(-1.2, 1.2) for _ in range(3)]
        verdict = g.check(command(seq=seq, screw=screw, frame=frame), 1, NOW, lever)
        if verdict is not None:
            assert np.linalg.norm(verdict.v) <= 0.5 and np.linalg.norm(verdict.w) <= 1.0
    assert g.accepted > 50 and g.refused["over_limit"] > 50


@pytest.mark.parametrize("frame", [SCREW_FRAME_CAMERA, SCREW_FRAME_FLANGE])
def test_the_published_point_gives_the_speed_the_gate_judges(frame):
    """servod bounds ‖v + ω × point‖ in the frame it commands in: that must be the end
    effector's speed the gate refuses on, for any twist."""
    rng = random.Random(7)
    hand_eye = transform([0.3, -1.2, 2.0], [0.05, -0.02, 0.11])
    lever = np.array([0.01, 0.02, 0.1034])
    p = bounded_point(frame, hand_eye, lever)
    for _ in range(200):
        screw = [rng.uniform(-1, 1) for _ in range(6)]
        v, w = np.array(screw[:3]), np.array(screw[3:])
        ee_v, ee_w = end_effector_twist(screw, frame, hand_eye, lever)
        assert math.isclose(np.linalg.norm(v + np.cross(w, p)), np.linalg.norm(ee_v), rel_tol=1e-12)
        assert math.isclose(np.linalg.norm(w), np.linalg.norm(ee_w), rel_tol=1e-12)
