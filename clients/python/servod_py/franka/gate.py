"""The bridge's own admission rules for servod's VelocityCommands (nothing here comes from
servod's safety code: a robot-side client checks on its own).

A command is judged on the twist the robot would actually be sent for it: the end
effector's twist after the hand-eye conversion (camera-frame screws) and the lever arm from
flange to end effector. That twist is computed here in the flange frame; the bridge only
rotates it into the base frame, which changes no norm, so the limits checked here are the
limits of what is sent.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from servod_py.messages import VelocityCommand

SCREW_FRAME_CAMERA, SCREW_FRAME_FLANGE = 0, 1

REASONS = (
    "non_finite",
    "old_seq",
    "retired_publisher",
    "future_stamp",
    "expired",
    "too_old",
    "validity_too_long",
    "wrong_frame",
    "over_limit",
)

#: How many earlier publishers the gate remembers as retired (a new servod retires the
#: one before it); the oldest is forgotten first.
RETIRED_MEMORY = 64


def cross(a, b) -> np.ndarray:
    """a × b of two 3-vectors (numpy's cross costs ~20 µs a call, this one ~1 µs)."""
    return np.array((a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]))


def end_effector_twist(
    screw: Sequence[float], screw_frame: int, hand_eye: np.ndarray | None, lever: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The end effector's twist (v, ω), in the flange frame, for a command's screw.

    `hand_eye`: ᶠT_c (4×4), needed for a camera-frame screw. `lever`: the end effector's
    origin in the flange frame, m (F_T_EE's translation). Camera-frame screw: ω_f = R ω_c,
    v_f = R v_c + t × ω_f (the adjoint of ᶠT_c); then the end effector's point moves at
    v_f + ω_f × lever.
    """
    v = np.asarray(screw[:3], dtype=np.float64)
    w = np.asarray(screw[3:], dtype=np.float64)
    if screw_frame == SCREW_FRAME_CAMERA:
        assert hand_eye is not None, "a camera-frame screw needs the hand-eye transform"
        r, t = hand_eye[:3, :3], hand_eye[:3, 3]
        w = r @ w
        v = r @ v + cross(t, w)
    return v + cross(w, lever), w


def bounded_point(screw_frame: int, hand_eye: np.ndarray | None, lever: np.ndarray) -> np.ndarray:
    """The point, in the command's own frame, whose speed the gate bounds: with it a twist
    (v, ω) in that frame moves the end effector at ‖v + ω × point‖ (what DriverHealth tells
    servod). Flange frame: the lever. Camera frame: ᶜR_f (lever − t), since the end
    effector moves at R v_c + (R ω_c) × (lever − t), whose norm is that of
    v_c + ω_c × Rᵀ(lever − t)."""
    if screw_frame == SCREW_FRAME_CAMERA and hand_eye is not None:
        r, t = hand_eye[:3, :3], hand_eye[:3, 3]
        return r.T @ (np.asarray(lever, dtype=np.float64) - t)
    return np.asarray(lever, dtype=np.float64).copy()


@dataclass
class Verdict:
    """A command admitted: the end effector's twist in the flange frame."""

    v: np.ndarray
    w: np.ndarray
    seq: int
    valid_until_ns: int
    stamp_ns: int


@dataclass
class Gate:
    """Judges each command once; counts every refusal by reason.

    Bus ownership: commands come from one publisher at a time (iceoryx2's publisher id).
    Within one publisher seq must increase. A command from a new publisher is a new servod
    (which counts from 1 again): it is judged without the old seq, and the publisher before
    it is retired, never obeyed again.
    """

    max_linear: float
    max_angular: float
    max_validity_ns: int
    max_age_ns: int
    max_future_ns: int = 1_000_000
    hand_eye: np.ndarray | None = None  # ᶠT_c, only to accept camera-frame screws
    publisher: int | None = None
    last_seq: int = 0
    retired: list = field(default_factory=list)
    refused: dict = field(default_factory=lambda: {r: 0 for r in REASONS})
    accepted: int = 0
    refusals: int = 0  # every refusal, whatever its reason

    def reason(self, c: VelocityCommand, publisher: int, now: int, lever: np.ndarray) -> tuple[str | None, "Verdict | None"]:
        """(None, Verdict) if `c` may be obeyed, else (reason, None)."""
        screw = [float(c.screw[i]) for i in range(6)]
        if not all(math.isfinite(x) for x in screw):
            return "non_finite", None
        if publisher in self.retired:
            return "retired_publisher", None
        if publisher == self.publisher and c.seq <= self.last_seq:
            return "old_seq", None
        if c.stamp_ns > now + self.max_future_ns:
            return "future_stamp", None
        if now > c.valid_until_ns:
            return "expired", None
        if now - c.stamp_ns > self.max_age_ns:
            return "too_old", None
        if c.valid_until_ns - now > self.max_validity_ns:
            return "validity_too_long", None
        if c.screw_frame not in (SCREW_FRAME_FLANGE, SCREW_FRAME_CAMERA) or (
            c.screw_frame == SCREW_FRAME_CAMERA and self.hand_eye is None
        ):
            return "wrong_frame", None
        v, w = end_effector_twist(screw, c.screw_frame, self.hand_eye, lever)
        if not (math.hypot(*v) <= self.max_linear and math.hypot(*w) <= self.max_angular):
            return "over_limit", None
        return None, Verdict(v, w, c.seq, c.valid_until_ns, c.stamp_ns)

    def check(self, c, publisher: int, now: int, lever: np.ndarray) -> Verdict | None:
        """The verdict for `c`, counted; None when refused."""
        why, verdict = self.reason(c, publisher, now, lever)
        if why is not None:
            self.refused[why] += 1
            self.refusals += 1
            return None
        if publisher != self.publisher:
            if self.publisher is not None:
                self.retired.append(self.publisher)
                del self.retired[:-RETIRED_MEMORY]
            self.publisher = publisher
        self.last_seq = c.seq
        self.accepted += 1
        return verdict

    def still_valid(self, v: Verdict, now: int) -> bool:
        """Expiry and age, judged every cycle for the command in force."""
        return now <= v.valid_until_ns and now - v.stamp_ns <= self.max_age_ns
