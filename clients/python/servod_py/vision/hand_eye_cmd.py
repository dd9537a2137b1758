"""`servod-vision hand-eye`: moves the arm through servod's Franka bridge to poses around
the target, takes a view at each, and solves for ᶠT_c (handeye.py); writes a hand-eye file
and, with --config, servod.ron's `robot.camera_in_flange` through servod.

The arm is driven as servod drives it: flange-frame twists on the command service, which
the bridge checks with its own gate and follows jerk-limited within Franka's limits; the
flange's pose comes from the bridge's flange service (`servod-franka bridge --flange`), the
robot's own measurement. Nothing here knows where the camera really is.
"""

import json
import math
import os
import sys
import time

import cv2
import numpy as np

from servod_py.messages import ROBOT_BODY_FLANGE, ROBOT_BODY_NAMES
from servod_py.vision import handeye
from servod_py.vision.board import Board
from servod_py.vision.camera import Camera
from servod_py.vision.detect import Detector
from servod_py.vision.errors import InputError
from servod_py.vision.servod_config import read_config, servod_config
from servod_py.vision.sim import quaternion_matrix
from servod_py.vision.sources import connect, open_source

# The moves between views: slow, well inside the bridge's limits (0.5 m/s, 1 rad/s).
MAX_V, MAX_W, GAIN = 0.08, 0.3, 2.0
REACHED_M, REACHED_RAD = 2e-4, math.radians(0.02)
COMMAND_VALID_NS = 60_000_000


class Arm:
    """The arm through the bridge: flange twists out, the flange's measured pose in."""

    def __init__(self, node, commands: str, flange: str) -> None:
        from servod_py.bus import latest_value_service
        from servod_py.messages import RobotState, VelocityCommand

        self.command_type = VelocityCommand
        try:
            self.commands = latest_value_service(node, commands, VelocityCommand).publisher_builder().create()
        except Exception as e:
            raise InputError(
                f"cannot publish on {commands!r} ({e}): is another program (servod) commanding the arm? Stop it first"
            ) from None
        flange_service = latest_value_service(node, flange, RobotState)
        allowed = flange_service.static_config.max_publishers
        if allowed != 1:
            raise InputError(
                f"the flange service {flange!r} admits {allowed} publishers: whose pose would it be? Use the bridge's own"
            )
        self.state = flange_service.subscriber_builder().buffer_size(1).create()
        self.seq = 0
        self.last: np.ndarray | None = None
        self.last_stamp_ns = 0
        self.sent_ns = 0  # the stamp of the last command sent
        self.publisher: int | None = None  # the flange service's publisher, once seen

    def flange(self, patience_s: float = 3.0, newer_than_ns: int = 0) -> np.ndarray:
        """ᵇT_f, the newest the bridge published, stamped after the last command sent (and
        after `newer_than_ns`): a pose from before it does not show what the command did."""
        from servod_py.franka.mailbox import publisher_id

        deadline = time.monotonic() + patience_s
        while True:
            s = self.state.receive()
            while s is not None:
                st = s.payload().contents
                if st.body != ROBOT_BODY_FLANGE:
                    what = ROBOT_BODY_NAMES.get(st.body, f"unknown ({st.body})")
                    raise InputError(
                        f"the state on the flange service describes the {what} body, not the flange: give "
                        "the bridge's --flange service (the flange as the robot measures it)"
                    )
                who = publisher_id(s)
                if self.publisher is None:
                    self.publisher = who
                elif who != self.publisher:
                    raise InputError(
                        "a second publisher on the flange service: the arm is driven from one bridge's poses only "
                        "(is another bridge, or another program, publishing there?)"
                    )
                if st.stamp_ns > self.last_stamp_ns:
                    self.last = handeye.pose(quaternion_matrix(*st.orientation), np.array(st.position[:]))
                    self.last_stamp_ns = st.stamp_ns
                s = self.state.receive()
            if self.last is not None and self.last_stamp_ns > max(self.sent_ns, newer_than_ns):
                return self.last
            if time.monotonic() > deadline:
                raise InputError(
                    "no fresh flange pose from the bridge (none stamped after the last command): is "
                    "`servod-franka bridge --flange NAME` running?"
                )
            time.sleep(0.005)

    def send(self, v, w) -> None:
        from servod_py.messages import now_ns

        c = self.command_type()
        n = now_ns()
        self.seq += 1
        c.seq, c.stamp_ns, c.valid_until_ns = self.seq, n, n + COMMAND_VALID_NS
        c.screw[:] = [float(x) for x in (*v, *w)]
        c.screw_frame = 1  # the flange's twist in the flange frame
        self.commands.loan_uninit().write_payload(c).send()
        self.sent_ns = n

    def move_to(self, target: np.ndarray, timeout_s: float = 30.0) -> np.ndarray:
        """Servoes the flange to `target` (ᵇT_f), then lets the bridge bring it to rest;
        the pose it rests at (measured)."""
        deadline = time.monotonic() + timeout_s
        progress = (time.monotonic(), math.inf)  # when the error last shrank, and to what
        while True:
            e = handeye.inverse(self.flange()) @ target
            e_t, e_r = e[:3, 3], cv2.Rodrigues(e[:3, :3])[0].ravel()
            if np.linalg.norm(e_t) < REACHED_M and np.linalg.norm(e_r) < REACHED_RAD:
                break
            # Progress is a tenth of what is left: near the pose an absolute step would ask
            # for more than the tolerance leaves (franka-sim below real time on a busy machine
            # takes seconds over the last tenth of a millimetre).
            size = float(np.linalg.norm(e_t) + 0.1 * np.linalg.norm(e_r))
            if size < 0.9 * progress[1]:
                progress = (time.monotonic(), size)
            elif time.monotonic() - progress[0] > 2.0:
                raise RuntimeError(
                    "the arm stopped following (the bridge refused, or the robot stopped it): see the bridge's log"
                )
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"the arm did not reach the pose within {timeout_s:g} s ({1e3 * np.linalg.norm(e_t):.2f} mm off)"
                )
            v, w = GAIN * e_t, GAIN * e_r
            v *= min(1.0, MAX_V / max(float(np.linalg.norm(v)), 1e-12))
            w *= min(1.0, MAX_W / max(float(np.linalg.norm(w)), 1e-12))
            self.send(v, w)
            time.sleep(0.01)
        return self.rest()

    def rest(self, still_m: float = 2e-5, for_s: float = 0.3) -> np.ndarray:
        """No more commands: the bridge ends the motion; waits until the flange has moved
        less than `still_m` for `for_s`."""
        t0, p0 = time.monotonic(), self.flange()[:3, 3].copy()
        while True:
            time.sleep(0.02)
            # Each look a new pose: a bridge that stopped publishing is not an arm at rest.
            p = self.flange(newer_than_ns=self.last_stamp_ns)[:3, 3]
            if np.linalg.norm(p - p0) > still_m:
                t0, p0 = time.monotonic(), p.copy()
            elif time.monotonic() - t0 >= for_s:
                return self.flange(newer_than_ns=self.last_stamp_ns).copy()


def take_view(source, det: Detector, n_points: int):
    """(grey image, undistorted points) of a fresh frame, or (image, None) if not every
    point is seen."""
    source.grab()  # a frame from before the arm came to rest may be in flight
    _, img = source.grab()
    if img is None:
        raise InputError("the source gave no image")
    pts, mask = det.detect(img)
    return img, (pts if mask == (1 << n_points) - 1 else None)


def run_live(args, board: Board, camera: Camera, source, arm: Arm) -> tuple[list, list, list]:
    """Views at the planned poses: (flange poses, views, rejected) and the record."""
    det = Detector(board, camera=camera)
    obj = board.corners()
    n = 4 * len(board.tags)
    start = arm.rest()
    img, pts = take_view(source, det, n)
    if pts is None:
        raise InputError("the target is not wholly in view at the start pose: move the arm so that the camera sees it")
    # Turn about a point halfway to the target (its distance from the first view): the
    # target stays in view while the flange moves half as far as an orbit of the target.
    pivot = 0.5 * float(handeye.board_in_camera(pts, obj, camera.k)[2, 3])
    flange, views, rejected, record = [start], [(pts, obj)], [], [(start, img)]
    moves = handeye.plan(args.poses - 1, pivot, args.tilt_deg, args.roll_deg)
    try:
        for i, m in enumerate(moves):
            at = arm.move_to(start @ m)
            img, pts = take_view(source, det, n)
            record.append((at, img))
            if pts is None:
                rejected.append((f"pose {i + 2}", "the target is not wholly in view"))
                continue
            flange.append(at)
            views.append((pts, obj))
            print(f"servod-vision: hand-eye view {len(views)}/{args.poses}", file=sys.stderr, flush=True)
    finally:
        arm.move_to(start)  # back where the arm was (a failed move raised already)
    if args.record:
        save_record(args.record, record)
    return flange, views, rejected


def save_record(d: str, record: list) -> None:
    os.makedirs(d, exist_ok=True)
    rows = []
    for i, (f, img) in enumerate(record):
        name = f"view-{i + 1:03d}.png"
        cv2.imwrite(os.path.join(d, name), img)
        rows.append({"image": name, "flange_in_base": f.tolist()})
    with open(os.path.join(d, "views.json"), "w", encoding="utf-8") as out:
        json.dump({"views": rows}, out, indent=1)


def load_record(d: str, board: Board, camera: Camera) -> tuple[list, list, list]:
    try:
        rows = json.load(open(os.path.join(d, "views.json"), encoding="utf-8"))["views"]
    except (OSError, ValueError, KeyError) as e:
        raise InputError(f"{d}: not a hand-eye record (views.json: {e})") from None
    det = Detector(board, camera=camera)
    n = 4 * len(board.tags)
    flange, views, rejected = [], [], []
    for r in rows:
        img = cv2.imread(os.path.join(d, str(r["image"])), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise InputError(f"{d}/{r['image']}: not a readable image")
        camera.check_size(img.shape[1], img.shape[0], f"{d}/{r['image']}")
        f = np.array(r["flange_in_base"], dtype=np.float64)
        if f.shape != (4, 4) or not np.all(np.isfinite(f)):
            raise InputError(f"{d}: {r['image']}: flange_in_base must be a finite 4×4 matrix")
        pts, mask = det.detect(img)
        if mask != (1 << n) - 1:
            rejected.append((str(r["image"]), "the target is not wholly in view"))
            continue
        flange.append(f)
        views.append((pts, board.corners()))
    return flange, views, rejected


def hand_eye_text(x: np.ndarray, report: dict, rejected: list, comment: str) -> str:
    from servod_py import ron

    rv = cv2.Rodrigues(x[:3, :3])[0].ravel()
    body = {
        # servod's robot.camera_in_flange: rotation vector (rad) and translation (m).
        "rotation": tuple(float(v) for v in rv),
        "translation": tuple(float(v) for v in x[:3, 3]),
        **report,
        "rejected": [{"view": v, "reason": why} for v, why in rejected],
    }
    return f"// {comment}\n" + ron.dumps(body) + "\n"


def cmd_hand_eye(args) -> None:
    board = Board.load(args.target)
    camera = Camera.load(args.camera)
    if args.config:
        read_config(args.config)  # a valid configuration, before the arm moves
    if not 4 <= args.poses <= 40:
        raise InputError("--poses must be in [4, 40]")
    if args.recorded:
        flange, views, rejected = load_record(args.recorded, board, camera)
        where = os.path.abspath(args.recorded)
    else:
        if not args.source:
            raise InputError("hand-eye: give --source SRC (live, with the bridge) or --recorded DIR")
        _, node = connect()
        source = open_source(args.source, board, args, node)
        arm = Arm(node, args.commands, args.flange)
        flange, views, rejected = run_live(args, board, camera, source, arm)
        where = f"{args.source}, {len(flange)} poses through the bridge"
    method, x, report = handeye.solve(flange, views, camera.k)
    best = report["methods"][method]
    if best["reprojection_rms_px"] > args.max_rms:
        raise handeye.HandEyeError(
            f"the best method ({method}) predicts the views to {best['reprojection_rms_px']:.2f} px RMS, over "
            f"{args.max_rms} px: the poses or the camera file cannot be trusted"
        )
    text = hand_eye_text(x, report, rejected, f"servod-vision hand-eye, {time.strftime('%Y-%m-%d %H:%M:%S')}: {where}")
    with open(args.out + ".new", "w", encoding="utf-8") as f:
        f.write(text)
    os.replace(args.out + ".new", args.out)
    rv = cv2.Rodrigues(x[:3, :3])[0].ravel()
    print(
        f"{args.out}: camera_in_flange rotation {np.round(rv, 5).tolist()} rad, translation "
        f"{np.round(x[:3, 3], 5).tolist()} m; {method} predicts {len(flange)} views to "
        f"{best['reprojection_rms_px']:.3f} px RMS (target spread {best['target_spread_mm']:.2f} mm, "
        f"{best['target_spread_deg']:.3f}°)"
    )
    for name, j in sorted(report["methods"].items(), key=lambda kv: kv[1]["reprojection_rms_px"]):
        print(f"  {name}: {j['reprojection_rms_px']:.3f} px, {j['target_spread_mm']:.2f} mm, {j['target_spread_deg']:.3f}°")
    if args.config:
        value = {"rotation": [float(v) for v in rv], "translation": [float(v) for v in x[:3, 3]]}
        servod_config("set", "--config", args.config, "--", "robot.camera_in_flange", json.dumps(value))
        print(f"{args.config}: robot.camera_in_flange written (previous file kept as {args.config}.bak)")
