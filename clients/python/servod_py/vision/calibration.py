"""Camera calibration: the calibration boards (a ChArUco board, a chessboard, a symmetric
circle grid), their printable images and detection, and OpenCV's calibrateCamera (Zhang's
method with Brown–Conrady distortion) run on the views that pass, with the checks that
decide whether the result can be trusted.

A board is named on the command line by a spec:
  charuco:COLSxROWS:SQUARE_MM:MARKER_MM[:FAMILY]  squares across × down (family default aruco5x5_100)
  chess:COLSxROWS:SQUARE_MM                       inner corners across × down
  circles:COLSxROWS:SPACING_MM                    circle centres across × down (symmetric grid)
Board frame: x right, y down as printed, z into the board, metres; the origin is the
top-left outer corner of the chessboard (ChArUco, chess) or the first circle's centre.
"""

import math
from dataclasses import dataclass

import cv2
import numpy as np

from servod_py.vision.board import FAMILIES
from servod_py.vision.camera import CRITERIA, Camera, CameraError


class CalibrationError(Exception):
    """A calibration that cannot be run or trusted, with the reason: nothing is written."""


@dataclass
class View:
    """One image's detection: its board points in the image and on the board."""

    name: str
    image: np.ndarray  # (N, 2) px
    board: np.ndarray  # (N, 3) m
    ids: np.ndarray  # (N,) point ids on the board (to compare views)


class CalibrationBoard:
    def __init__(self, spec: str) -> None:
        self.spec = spec
        parts = spec.split(":")
        kind = parts[0]
        try:
            cols, rows = (int(v) for v in parts[1].lower().split("x"))
            size_mm = [float(v) for v in parts[2:4] if not v.isalpha()]
        except (IndexError, ValueError):
            raise CalibrationError(f"--board {spec!r}: expected {kind}:COLSxROWS:SIZE_MM…") from None
        if not (2 <= cols <= 64 and 2 <= rows <= 64) or not size_mm or not all(0 < v <= 1000 for v in size_mm):
            raise CalibrationError(f"--board {spec!r}: 2-64 across and down, sizes in (0, 1000] mm")
        self.kind, self.cols, self.rows = kind, cols, rows
        if kind == "charuco":
            if len(parts) not in (4, 5) or len(size_mm) != 2 or not size_mm[1] < size_mm[0]:
                raise CalibrationError(f"--board {spec!r}: charuco:COLSxROWS:SQUARE_MM:MARKER_MM[:FAMILY], marker < square")
            family = parts[4] if len(parts) == 5 else "aruco5x5_100"
            if family not in FAMILIES:
                raise CalibrationError(f"--board {spec!r}: unknown family {family!r}; known: {', '.join(sorted(FAMILIES))}")
            self.square, self.marker = size_mm[0] / 1000, size_mm[1] / 1000
            self.dictionary = cv2.aruco.getPredefinedDictionary(FAMILIES[family])
            if (cols * rows) // 2 > self.dictionary.bytesList.shape[0]:
                raise CalibrationError(f"--board {spec!r}: {family} has too few tags for {cols}×{rows} squares")
            self.charuco = cv2.aruco.CharucoBoard((cols, rows), self.square, self.marker, self.dictionary)
            self.detector = cv2.aruco.CharucoDetector(self.charuco)
            self.points = np.asarray(self.charuco.getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
        elif kind in ("chess", "circles"):
            if len(parts) != 3:
                raise CalibrationError(f"--board {spec!r}: {kind}:COLSxROWS:SIZE_MM")
            self.square = size_mm[0] / 1000
            off = self.square if kind == "chess" else 0.0  # inner corners start one square in
            self.points = np.array(
                [(off + c * self.square, off + r * self.square, 0.0) for r in range(rows) for c in range(cols)]
            )
        else:
            raise CalibrationError(f"--board {spec!r}: the kinds are charuco, chess and circles")

    @property
    def min_points(self) -> int:
        """Points a view must show to be used (a ChArUco board may be partly seen)."""
        return len(self.points) if self.kind != "charuco" else max(8, len(self.points) // 4)

    # --- printing and rendering ---------------------------------------------------

    def render(self, px_per_mm: float) -> tuple[np.ndarray, np.ndarray]:
        """The printable image (white margin of one square or spacing) and the 3×3 map from
        board metres to its pixels (the centre of the top-left pixel is (0, 0))."""
        s = px_per_mm * 1000.0
        sq = int(round(self.square * s))
        if abs(self.square * s - sq) > 1e-6 * sq or sq < 8:
            raise CalibrationError(
                f"{self.spec}: the square is {self.square * s:g} px at {px_per_mm} px/mm; it must be whole (≥ 8)"
            )
        margin = sq
        if self.kind == "charuco":
            w, h = self.cols * sq + 2 * margin, self.rows * sq + 2 * margin
            mk = int(round(self.marker * s))
            if abs(self.marker * s - mk) > 1e-6 * mk or (sq - mk) % 2:
                raise CalibrationError(f"{self.spec}: the marker must be whole pixels, centred, at {px_per_mm} px/mm")
            img = self.charuco.generateImage((w, h), marginSize=margin, borderBits=1)
            origin = margin
        elif self.kind == "chess":
            w, h = (self.cols + 1) * sq + 2 * margin, (self.rows + 1) * sq + 2 * margin
            img = np.full((h, w), 255, np.uint8)
            for r in range(self.rows + 1):
                for c in range(self.cols + 1):
                    if (r + c) % 2 == 0:
                        y, x = margin + r * sq, margin + c * sq
                        img[y : y + sq, x : x + sq] = 0
            origin = margin
        else:
            w, h = (self.cols + 1) * sq, (self.rows + 1) * sq
            img = np.full((h, w), 255, np.uint8)
            origin = sq
            # Circles of diameter 2/3 of the spacing, drawn at 16× (with 4 fractional bits)
            # and area-averaged; a pixel edge at e is at 16e in the big image, whose pixel
            # centres are at the half-integers of its edge coordinates.
            big = np.full((h * 16, w * 16), 255, np.uint8)
            for x, y, _ in self.points:
                centre = (round((16 * (origin + x * s) - 0.5) * 16), round((16 * (origin + y * s) - 0.5) * 16))
                cv2.circle(big, centre, round(sq * 16 / 3 * 16), 0, -1, lineType=cv2.LINE_8, shift=4)
            img = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)
        to_px = np.array([[s, 0, origin - 0.5], [0, s, origin - 0.5], [0, 0, 1.0]])
        return img, to_px

    # --- detection -------------------------------------------------------------

    def _refine_charuco(self, grey: np.ndarray, pts: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """ChArUco corners as detectBoard gives them are interpolated from the tags
        (~0.7 px off); each is refined on the image by cornerSubPix in a window as large as
        the white margin around the tags allows there, so that no tag edge enters it."""
        margin = (self.square - self.marker) / 2
        if len(ids) >= 4:
            h, _ = cv2.findHomography(self.points[ids, :2], pts)
        else:
            h = None
        out = np.empty_like(pts)
        for i, (p, b) in enumerate(zip(pts, self.points[ids, :2], strict=True)):
            scale = 1.0
            if h is not None:
                # The fewest pixels per metre in any direction there: the smallest singular
                # value of the homography's Jacobian at the board point.
                q = h @ np.array([b[0], b[1], 1.0])
                j = (h[:2, :2] * q[2] - np.outer(q[:2], h[2, :2])) / q[2] ** 2
                scale = float(np.linalg.svd(j, compute_uv=False)[-1])
            half = int(np.clip(0.8 * margin * scale, 2, 10))
            win = np.float32(p).reshape(1, 1, 2)
            out[i] = cv2.cornerSubPix(grey, win, (half, half), (-1, -1), _SUBPIX).reshape(2)
        return out

    def detect(self, grey: np.ndarray, name: str) -> View | str:
        """The view's points, or why the image cannot be used."""
        if self.kind == "charuco":
            corners, ids, _, _ = self.detector.detectBoard(grey)
            if ids is None or len(ids) == 0:
                return "no board found"
            ids = ids.ravel()
            pts = self._refine_charuco(grey, corners.reshape(-1, 2).astype(np.float64), ids)
        elif self.kind == "chess":
            ok, corners = cv2.findChessboardCornersSB(
                grey, (self.cols, self.rows), flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
            )
            if not ok:
                return "no board found"
            pts, ids = corners.reshape(-1, 2).astype(np.float64), np.arange(len(self.points))
        else:
            ok, centres = cv2.findCirclesGrid(grey, (self.cols, self.rows), flags=cv2.CALIB_CB_SYMMETRIC_GRID)
            if not ok:
                return "no board found"
            pts, ids = centres.reshape(-1, 2).astype(np.float64), np.arange(len(self.points))
        if len(ids) < self.min_points:
            return f"only {len(ids)} of the board's points seen (need {self.min_points})"
        return View(name, pts.astype(np.float64), self.points[ids], ids)


_SUBPIX = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)

# What the distortion model estimates (--distortion), as calibrateCamera's flags.
MODELS = {
    "k1k2p1p2k3": 0,
    "k1k2p1p2": cv2.CALIB_FIX_K3,
    "k1k2": cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST,
    "none": cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST,
}


@dataclass
class Limits:
    """When a calibration is refused."""

    min_views: int = 3  # distinct board poses
    min_coverage: float = 0.35  # of the image's 8×6 cells holding a board point
    max_rms_px: float = 1.0
    max_focal_sigma: float = 0.01  # σ(fx)/fx, OpenCV's estimate


def coverage(views: list[View], size: tuple[int, int]) -> float:
    """Fraction of the image's 8×6 cells in which some view has a board point."""
    w, h = size
    cells = set()
    for v in views:
        for x, y in v.image:
            cells.add((min(7, max(0, int(8 * x / w))), min(5, max(0, int(6 * y / h)))))
    return len(cells) / 48.0


def distinct_poses(views: list[View]) -> int:
    """Views that are not the same pose seen again: two views are one pose when their
    common points lie within 2 px of each other in the image."""
    kept: list[View] = []
    for v in views:
        same = False
        for k in kept:
            common, a, b = np.intersect1d(v.ids, k.ids, return_indices=True)
            if len(common) >= 4 and np.max(np.hypot(*(v.image[a] - k.image[b]).T)) < 2.0:
                same = True
                break
        if not same:
            kept.append(v)
    return len(kept)


def calibrate(
    views: list[View], rejected: list[tuple[str, str]], size: tuple[int, int], model: str, limits: Limits
) -> tuple[Camera, dict]:
    """The camera from the views (outlying views dropped and added to `rejected`), or a
    CalibrationError saying why the result cannot be trusted."""
    if model not in MODELS:
        raise CalibrationError(f"--distortion {model!r}: one of {', '.join(MODELS)}")
    poses = distinct_poses(views)
    if poses < limits.min_views:
        seen = f"{len(views)} views" if len(views) != poses else f"{poses} views"
        raise CalibrationError(
            f"the board is seen in {poses} distinct pose{'s' if poses != 1 else ''} ({seen} with the board); "
            f"need {limits.min_views}: move the board (or the camera) between views"
        )
    cov = coverage(views, size)
    if cov < limits.min_coverage:
        raise CalibrationError(
            f"the board points cover {100 * cov:.0f} % of the image (8×6 cells); need {100 * limits.min_coverage:.0f} %: "
            "show the board near the edges and corners too"
        )
    flags = MODELS[model]
    views = list(views)
    while True:
        rms, k, dist, rvecs, tvecs, std, _, per_view = cv2.calibrateCameraExtended(
            [v.board.astype(np.float32) for v in views],
            [v.image.astype(np.float32) for v in views],
            size,
            None,
            None,
            flags=flags,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12),
        )
        per_view = per_view.ravel()
        # A view far worse than the others is a mis-detection or a blurred image: dropped,
        # once at a time, and the calibration run again.
        worst = int(np.argmax(per_view))
        median = float(np.median(per_view))
        if len(views) > limits.min_views and per_view[worst] > max(3.0 * median, 0.3):
            rejected.append(
                (views[worst].name, f"reprojection RMS {per_view[worst]:.2f} px, {per_view[worst] / median:.1f}× the median")
            )
            views.pop(worst)
            continue
        break
    d = np.zeros(5)
    d[: min(5, dist.size)] = dist.ravel()[:5]
    if not (np.all(np.isfinite(k)) and np.all(np.isfinite(d))):
        raise CalibrationError("the calibration did not converge (non-finite result)")
    try:
        cam = Camera(fx=k[0, 0], fy=k[1, 1], cx=k[0, 2], cy=k[1, 2], width=size[0], height=size[1], distortion=d)
    except CameraError as e:
        raise CalibrationError(f"the calibration gave an unusable camera ({e})") from None
    std = std.ravel()
    sigma = {n: float(std[i]) for i, n in enumerate(("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"))}
    report = {
        "rms_px": float(rms),
        "views": [{"image": v.name, "rms_px": float(e), "points": len(v.ids)} for v, e in zip(views, per_view, strict=True)],
        "rejected": [{"image": n, "reason": r} for n, r in rejected],
        "sigma": sigma,
        "coverage": cov,
        "distinct_poses": distinct_poses(views),
        "undistortion_residual_px": cam.undistortion_residual(CRITERIA),
        "undistortion_residual_px_opencv_default": cam.undistortion_residual(None),
    }
    if rms > limits.max_rms_px:
        raise CalibrationError(f"reprojection RMS {rms:.3f} px is over {limits.max_rms_px} px: the result cannot be trusted")
    if sigma["fx"] > limits.max_focal_sigma * cam.fx or sigma["fy"] > limits.max_focal_sigma * cam.fy:
        raise CalibrationError(
            f"the focal length is uncertain (σ fx {sigma['fx']:.1f} px, σ fy {sigma['fy']:.1f} px, over "
            f"{100 * limits.max_focal_sigma:g} %): add views with the board tilted"
        )
    return cam, report


def view_poses(board: CalibrationBoard, camera: Camera, count: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Homographies (board metres → ideal image pixels) of `count` views a careful user
    would take: the board tilted 10-45° every way, filling half the image or more, placed
    all over it, corners included, in view through the lens (a ChArUco board partly)."""
    k = camera.k
    lo, hi = board.points.min(axis=0), board.points.max(axis=0)
    centre, extent = (lo + hi) / 2, float(np.max(hi - lo))
    out: list[np.ndarray] = []
    while len(out) < count:
        axis = rng.uniform(0, 2 * math.pi)
        tilt = math.radians(rng.uniform(10, 45))
        r = cv2.Rodrigues(np.array([math.cos(axis), math.sin(axis), 0.0]) * tilt)[0]
        r = r @ cv2.Rodrigues(np.array([0.0, 0.0, math.radians(rng.uniform(-20, 20))]))[0]
        z = extent * camera.fx / (rng.uniform(0.45, 0.8) * camera.width)
        target = np.array([rng.uniform(0.05, 0.95) * camera.width, rng.uniform(0.05, 0.95) * camera.height, 1.0])
        p = z * np.linalg.solve(k, target)
        t = p - r @ centre
        h = k @ np.column_stack([r[:, 0], r[:, 1], t])
        q = np.column_stack([board.points[:, :2], np.ones(len(board.points))]) @ h.T
        if np.any(q[:, 2] <= 0):
            continue
        seen = camera.distort(q[:, :2] / q[:, 2:3])
        inside = np.all(seen > 6, axis=1) & (seen[:, 0] < camera.width - 7) & (seen[:, 1] < camera.height - 7)
        # A ChArUco board may run off the image (its corners are identified one by one),
        # which is how views reach the image's corners, where the lens bends most.
        if inside.all() or (board.kind == "charuco" and inside.mean() >= 0.5):
            out.append(h)
    return out
