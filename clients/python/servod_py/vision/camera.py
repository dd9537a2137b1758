"""The camera file: intrinsics Â (eq. 3, OpenCV's K), the lens's Brown–Conrady distortion
(k1, k2, p1, p2, k3: OpenCV's five-coefficient model), the image size and what the
calibration that wrote it measured. servod-vision undistorts every feature with it, so that
what reaches servod is the ideal pinhole image of the same intrinsics (DESIGN.md).

The forward model (`distort`) is written out here from the model's definition; the inverse
(`undistort`) is OpenCV's undistortPointsIter with explicit termination criteria: its
default of five iterations leaves pixels of error at strong distortion
(`undistortion_residual` measures both).
"""

import math
import os
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from servod_py import ron

DISTORTION = ("k1", "k2", "p1", "p2", "k3")

# Undistortion: until the point re-distorts to within 1e-6 px of where it was seen, or 100
# iterations (the fixed point converges linearly; 20-40 iterations at k1 = -0.35).
CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-6)


class CameraError(Exception):
    """A camera file that cannot be used, with the reason."""


@dataclass
class Camera:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    skew: float = 0.0
    distortion: Any = field(default_factory=lambda: np.zeros(5))  # array-like, kept as a (5,) float array
    path: str = "camera"
    # What the calibration measured (reprojection RMS, views, …), kept as written.
    report: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.distortion = np.asarray(self.distortion, dtype=np.float64).reshape(5)
        nums = [self.fx, self.fy, self.cx, self.cy, self.skew, *self.distortion]
        if not all(math.isfinite(v) for v in nums):
            raise CameraError(f"{self.path}: a non-finite intrinsic or distortion coefficient")
        if not (self.fx > 0 and self.fy > 0):
            raise CameraError(f"{self.path}: fx and fy must be positive")
        if not (isinstance(self.width, int) and isinstance(self.height, int) and self.width > 0 and self.height > 0):
            raise CameraError(f"{self.path}: width and height must be positive whole pixels")
        if not (0 <= self.cx < self.width and 0 <= self.cy < self.height):
            raise CameraError(f"{self.path}: the principal point ({self.cx}, {self.cy}) is outside the image")
        if self.skew != 0.0 and self.has_distortion:
            # OpenCV's undistortion reads fx, fy, cx, cy only: a skewed K would be undone wrong.
            raise CameraError(f"{self.path}: skew must be 0 with lens distortion (OpenCV's model has none)")

    @property
    def k(self) -> np.ndarray:
        """Â (eq. 3)."""
        return np.array([[self.fx, self.skew, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.distortion != 0.0))

    @property
    def size(self) -> tuple[int, int]:
        return self.width, self.height

    def servod_section(self) -> dict:
        """servod.ron's `camera:` section (its JSON shape for `servod config set camera`)."""
        return {
            "fx": self.fx,
            "fy": self.fy,
            "skew": self.skew,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
        }

    # --- the file ---------------------------------------------------------------

    @staticmethod
    def load(path: str) -> "Camera":
        data = ron.load_file(path, CameraError)
        if not isinstance(data, dict):
            raise CameraError(f"{path}: expected a camera file (fx: …, fy: …, …)")
        try:
            d = data.get("distortion") or {}
            unknown = set(d) - set(DISTORTION)
            if unknown:
                raise CameraError(f"{path}: unknown distortion coefficients {sorted(unknown)} (model: {', '.join(DISTORTION)})")
            return Camera(
                fx=float(data["fx"]),
                fy=float(data["fy"]),
                cx=float(data["cx"]),
                cy=float(data["cy"]),
                skew=float(data.get("skew", 0.0)),
                width=int(data["width"]),
                height=int(data["height"]),
                distortion=np.array([float(d.get(k, 0.0)) for k in DISTORTION]),
                path=path,
                report={k: v for k, v in data.items() if k not in _OWN},
            )
        except KeyError as e:
            raise CameraError(f"{path}: no {e.args[0]} field") from None
        except (TypeError, ValueError) as e:
            raise CameraError(f"{path}: {e}") from None

    def text(self, comment: str = "") -> str:
        body = {
            "width": self.width,
            "height": self.height,
            "fx": float(self.fx),
            "fy": float(self.fy),
            "skew": float(self.skew),
            "cx": float(self.cx),
            "cy": float(self.cy),
            "distortion": {k: float(v) for k, v in zip(DISTORTION, self.distortion, strict=True)},
            **self.report,
        }
        head = "".join(f"// {line}\n" for line in comment.splitlines())
        return head + ron.dumps(body) + "\n"

    def save(self, path: str, comment: str = "") -> None:
        with open(path + ".new", "w", encoding="utf-8") as f:
            f.write(self.text(comment))
        os.replace(path + ".new", path)

    def check_size(self, width: int, height: int, what: str) -> None:
        if (width, height) != self.size:
            raise CameraError(f"{what} is {width}×{height} px but {self.path} was calibrated at {self.width}×{self.height} px")

    # --- the lens ---------------------------------------------------------------

    def distort(self, ideal: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of the ideal pinhole image → where the lens puts them."""
        p = np.asarray(ideal, dtype=np.float64).reshape(-1, 2)
        y = (p[:, 1] - self.cy) / self.fy
        x = (p[:, 0] - self.cx - self.skew * y) / self.fx
        k1, k2, p1, p2, k3 = self.distortion
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.column_stack([self.fx * xd + self.skew * yd + self.cx, self.fy * yd + self.cy])

    def undistort(self, seen: np.ndarray, criteria=CRITERIA) -> np.ndarray:
        """Pixels (N, 2) as the lens shows them → the ideal pinhole image's (P = K). NaNs
        (points not seen) stay NaN."""
        p = np.asarray(seen, dtype=np.float64).reshape(-1, 2)
        if not self.has_distortion or len(p) == 0:
            return p.copy()
        out = np.full_like(p, np.nan)
        ok = np.all(np.isfinite(p), axis=1)
        if ok.any():
            src = p[ok].reshape(-1, 1, 2)
            k = self.k
            out[ok] = cv2.undistortPointsIter(src, k, self.distortion, None, k, criteria).reshape(-1, 2)
        return out

    def lens_difference(self, other: "Camera") -> float:
        """How far apart the two lenses put the same rays, in this camera's pixels: the
        largest difference over this image of the distortion functions (normalised
        coordinates, scaled by fx), the intrinsics' own differences left out."""
        ideal = self.undistort(self.image_grid())
        y = (ideal[:, 1] - self.cy) / self.fy
        x = (ideal[:, 0] - self.cx - self.skew * y) / self.fx
        normalised = np.column_stack([x, y])

        def lens(c: "Camera") -> np.ndarray:
            unit = Camera(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=1, height=1, distortion=c.distortion)
            return unit.distort(normalised)

        return float(np.max(np.hypot(*((lens(self) - lens(other)) * [self.fx, self.fy]).T)))

    def image_grid(self, step: float = 8.0) -> np.ndarray:
        """Pixels over the whole image, `step` apart, the borders included."""
        xs = np.append(np.arange(0.0, self.width - 1, step), self.width - 1.0)
        ys = np.append(np.arange(0.0, self.height - 1, step), self.height - 1.0)
        return np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)

    def undistortion_residual(self, criteria=CRITERIA) -> float:
        """The largest distance, over the image, between a pixel and where its undistorted
        point re-distorts to (the forward model above): the undistortion's own error."""
        grid = self.image_grid()
        if criteria is None:
            u = cv2.undistortPoints(grid.reshape(-1, 1, 2), self.k, self.distortion, None, self.k).reshape(-1, 2)
        else:
            u = self.undistort(grid, criteria)
        return float(np.max(np.hypot(*(self.distort(u) - grid).T)))


_OWN = {"width", "height", "fx", "fy", "skew", "cx", "cy", "distortion"}
