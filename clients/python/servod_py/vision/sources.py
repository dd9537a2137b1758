"""servod-vision's image sources: image files, cameras and videos (OpenCV's VideoCapture),
and the simulated cell's camera, which renders the board from the robot's camera pose."""

import json
import math
import os
import sys
import time

import cv2
import numpy as np

from servod_py.bus import ipc_node, latest_value_service
from servod_py.messages import now_ns
from servod_py.vision.camera import Camera, CameraError
from servod_py.vision.errors import InputError
from servod_py.vision.marks import MarkTarget
from servod_py.vision.sim import PlatesRenderer, Renderer, apply_homography, intrinsics, plane_homography, quaternion_matrix

IMAGE_EXT = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


# The sim source's capture -> publication latency unless its description says otherwise:
# what a 25-30 fps camera gives (40-80 ms).
SIM_LATENCY_MS = 60.0


def read_grey(path):
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError(f"{path}: not a readable image")
    return img


def list_images(d):
    if not os.path.isdir(d):
        raise InputError(f"{d}: not a directory")
    names = sorted(n for n in os.listdir(d) if n.lower().endswith(IMAGE_EXT))
    if not names:
        raise InputError(f"{d}: no images ({', '.join(IMAGE_EXT)})")
    return [os.path.join(d, n) for n in names]


class ImageSource:
    def __init__(self, d, loop=True):
        self.paths, self.i, self.loop = list_images(d), 0, loop

    def grab(self):
        if self.i >= len(self.paths):
            if not self.loop:
                return None, None
            self.i = 0
        stamp = now_ns()
        img = read_grey(self.paths[self.i])
        self.i += 1
        return stamp, img


class CaptureSource:
    def __init__(self, spec, what):
        self.cap = cv2.VideoCapture(spec, cv2.CAP_V4L2) if what == "v4l2" else cv2.VideoCapture(spec)
        if not self.cap.isOpened():
            raise InputError(f"cannot open {what} source {spec!r}")

    def grab(self):
        # The stamp is taken at grab, before decoding (DESIGN.md: a tracker stamps at capture).
        if not self.cap.grab():
            return None, None
        stamp = now_ns()
        ok, img = self.cap.retrieve()
        if not ok:
            return None, None
        return stamp, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img


class SimSource:
    """Renders the board from the simulated robot's camera pose (RobotState)."""

    def __init__(self, board, sim_file, state_service, node, occlusions):
        from servod_py.messages import RobotState

        try:
            spec = json.load(open(sim_file, encoding="utf-8"))
            c = spec["camera"]
            self.k = intrinsics(c["fx"], c["fy"], c.get("skew", 0.0), c["cx"], c["cy"])
            self.size = (int(c["width"]), int(c["height"]))
            self.board_to_world = np.array(spec["board_to_world"], dtype=np.float64).reshape(4, 4)
            self.blur, self.noise = float(spec.get("blur_px", 0.0)), float(spec.get("noise_grey", 0.0))
            # The simulated lens (Brown–Conrady k1, k2, p1, p2, k3), none if absent.
            d = np.array([float(v) for v in spec.get("distortion", [0.0] * 5)])
            if len(d) != 5:
                raise ValueError("distortion must be [k1, k2, p1, p2, k3]")
            self.lens = Camera(
                fx=c["fx"],
                fy=c["fy"],
                cx=c["cx"],
                cy=c["cy"],
                skew=c.get("skew", 0.0),
                width=self.size[0],
                height=self.size[1],
                distortion=d,
            )
            # A real camera's capture -> publication latency (exposure, transfer, driver).
            self.latency_ms = float(spec.get("latency_ms", SIM_LATENCY_MS))
            if not (math.isfinite(self.latency_ms) and 0.0 <= self.latency_ms <= 1000.0):
                raise ValueError(f"latency_ms {self.latency_ms} is not in [0, 1000]")
        except (OSError, ValueError, KeyError, TypeError, CameraError) as e:
            raise InputError(f"{sim_file}: not a servod-vision sim description ({e})") from None
        # Marks on several planes are transparent plates at their heights (through a pinhole
        # only); anything else is one board.
        self.plates: PlatesRenderer | None = None
        self.renderer: Renderer | None = None
        if isinstance(board, MarkTarget) and len(board.planes()) > 1:
            if self.lens.has_distortion:
                raise InputError(f"{sim_file}: marks on several planes are rendered through a pinhole only (no distortion)")
            plates = board.plates(8.0)
            self.plate_to_world = [self.board_to_world @ _raised(z) for z, _, _ in plates]
            self.plates = PlatesRenderer([(img, to_px) for _, img, to_px in plates], self.size)
        else:
            img, to_px = board.render(8.0)
            try:
                self.renderer = Renderer(img, to_px, self.size, lens=self.lens)
            except ValueError as e:
                raise InputError(f"{sim_file}: {e}") from None
        self.board = board
        self.rng = np.random.default_rng(7)
        self.state = latest_value_service(node, state_service, RobotState).subscriber_builder().buffer_size(1).create()
        self.state_service = state_service
        self.pose = None
        self.occlusions = occlusions
        self.t0 = time.monotonic()
        # Occlusions may also be added while running: the description's "occlude_at" list of
        # [tag id, start (CLOCK_MONOTONIC s), duration s], re-read when the file changes.
        self.sim_file = sim_file
        self.sim_mtime = os.stat(sim_file).st_mtime_ns
        self.occlude_at = self.read_occlude_at(spec)

    @staticmethod
    def read_occlude_at(spec) -> list:
        try:
            return [(int(t), float(a), float(d)) for t, a, d in spec.get("occlude_at", [])]
        except (TypeError, ValueError):
            print("servod-vision: ignoring a malformed occlude_at in the sim description", file=sys.stderr, flush=True)
            return []

    def hidden_now(self) -> list:
        """Tag ids hidden now, by the command line's occlusions and the description's."""
        try:
            mtime = os.stat(self.sim_file).st_mtime_ns
            if mtime != self.sim_mtime:
                self.sim_mtime = mtime
                self.occlude_at = self.read_occlude_at(json.load(open(self.sim_file, encoding="utf-8")))
        except (OSError, ValueError):
            pass  # a description being rewritten: keep the last one
        t, now = time.monotonic() - self.t0, time.monotonic()
        hidden = [tag for tag, start, dur in self.occlusions if start <= t < start + dur]
        return hidden + [tag for tag, at, dur in self.occlude_at if at <= now < at + dur]

    def grab(self):
        deadline = time.monotonic() + 2.0
        while True:
            s = self.state.receive()
            while s is not None:
                st = s.payload().contents
                check_camera_state(st, self.state_service)
                self.pose = (quaternion_matrix(*st.orientation), np.array(st.position[:]))
                s = self.state.receive()
            if self.pose is not None:
                break
            if time.monotonic() > deadline:
                raise InputError("no RobotState from the robot: is the robot (mock-robot) running?")
            time.sleep(0.005)
        stamp = now_ns()
        if self.plates is not None:
            r_wc, p_wc = self.pose
            hs = [plane_homography(self.k, r_wc, p_wc, m) for m in self.plate_to_world]
            return stamp, self.plates.render(hs, blur_px=self.blur, noise_grey=self.noise, rng=self.rng)
        assert self.renderer is not None
        h = plane_homography(self.k, self.pose[0], self.pose[1], self.board_to_world)
        occluders = []
        for tag_id in self.hidden_now():
            k = [i for i, (tid, _, _, _) in enumerate(self.board.tags) if tid == tag_id]
            if k:
                # The tag's quadrilateral grown by 20 % about its centre (a hand over it).
                q = self.board.corners()[4 * k[0] : 4 * k[0] + 4]
                c = q.mean(axis=0)
                occluders.append(apply_homography(h, c + 1.2 * (q - c)))
        img = self.renderer.render(h, blur_px=self.blur, noise_grey=self.noise, occluders=occluders, rng=self.rng)
        return stamp, img


def check_camera_state(st, service: str) -> None:
    """The sim source renders from a camera's pose: a RobotState of any other body (the
    flange, or one that does not say) would put the camera where it is not."""
    from servod_py.messages import ROBOT_BODY_CAMERA, ROBOT_BODY_NAMES

    if st.body != ROBOT_BODY_CAMERA:
        what = ROBOT_BODY_NAMES.get(st.body, f"unknown ({st.body})")
        raise InputError(
            f"the RobotState on {service!r} describes the {what} body, not the camera: the sim source needs the "
            "simulated camera's state (servod-franka bridge --simulated-camera-state SERVICE, or mock-robot's --state)"
        )


def _raised(z: float) -> np.ndarray:
    """The target frame moved by z along its own normal (4×4): a plate's frame."""
    m = np.eye(4)
    m[2, 3] = z
    return m


def parse_occlusions(items):
    out = []
    for it in items or []:
        try:
            tag, start, dur = it.split(":")
            out.append((int(tag), float(start), float(dur)))
        except ValueError:
            raise InputError(f"--occlude {it!r}: expected TAG_ID:START_S:DURATION_S") from None
    return out


def open_source(spec, board, args, node=None):
    kind, _, rest = spec.partition(":")
    if kind == "v4l2":
        try:
            return CaptureSource(int(rest), "v4l2")
        except ValueError:
            raise InputError(f"--source {spec!r}: v4l2:N with a device number") from None
    if kind == "video":
        if not os.path.isfile(rest):
            raise InputError(f"{rest}: no such video file")
        return CaptureSource(rest, "video")
    if kind == "images":
        return ImageSource(rest)
    if kind == "sim":
        if not args.sim:
            raise InputError("--source sim needs --sim FILE.json (written by servo-demo --tracker vision)")
        return SimSource(board, args.sim, args.state, node, parse_occlusions(args.occlude))
    raise InputError(f"--source {spec!r}: expected v4l2:N, video:FILE, images:DIR or sim")


def connect():
    import iceoryx2 as iox2

    return iox2, ipc_node()
