"""A camera looking at the board: the board image warped by the plane's homography, which
is exact for a plane (image = K (R + t nᵀ/d) applied to the board), rendered at 4× and
area-averaged down so that edges are integrated over each pixel as a sensor does, then
blur, exposure and noise. Ground truth for the corners comes from the same homography.
With a lens (a camera file's distortion), each pixel samples the board where its
undistorted ray meets it, and the truth is the ideal corners moved by the lens's forward
model.
"""

import math
from collections.abc import Sequence

import cv2
import numpy as np

SUPERSAMPLE = 4


def intrinsics(fx: float, fy: float, skew: float, cx: float, cy: float) -> np.ndarray:
    """Â of eq. 3 (OpenCV's K) from its five entries."""
    return np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def quaternion_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """The rotation matrix of the quaternion (x, y, z, w), normalised first."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def plane_homography(k: np.ndarray, r_wc: np.ndarray, p_wc: np.ndarray, board_to_world: np.ndarray) -> np.ndarray:
    """Board metres (x, y, 1) → image pixels, for a camera with pose (r_wc, p_wc)
    (camera → world) and the board's pose in the world (4×4, board → world)."""
    r_wb, p_wb = board_to_world[:3, :3], board_to_world[:3, 3]
    r = r_wc.T @ r_wb  # board → camera
    t = r_wc.T @ (p_wb - p_wc)
    return k @ np.column_stack([r[:, 0], r[:, 1], t])


def apply_homography(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """The points (N, 2) mapped by the homography h."""
    q = np.column_stack([pts, np.ones(len(pts))]) @ h.T
    return q[:, :2] / q[:, 2:3]


class Renderer:
    """Renders the board (its image at `px_per_mm` with the map `to_px`) into a camera."""

    def __init__(self, board_img: np.ndarray, to_px: np.ndarray, size: tuple[int, int], background: int = 110, lens=None) -> None:
        self.board_img, self.to_px, self.size = board_img, to_px, size
        self.background = background
        # 1: point sampling (each pixel the board at its centre, as a sensor without an
        # optical low-pass filter aliases); SUPERSAMPLE: area integration.
        self.supersample = SUPERSAMPLE
        self.lens = lens if lens is not None and lens.has_distortion else None
        if self.lens is not None:
            self._lens_map(self.lens)

    def _lens_map(self, lens) -> None:
        """Through a lens, each supersampled pixel shows the board where the ray of its
        undistorted point meets it: the ideal (pinhole) image coordinates of every
        supersampled pixel, computed once; each frame maps them onto the board by the
        frame's homography and samples the board image there."""
        w, hgt = self.size
        f = self.supersample
        # The ideal points of the pixel centres (with a pixel of margin), undistorted exactly
        # (see Camera.undistort), then interpolated to the supersampled grid: the lens's
        # field is smooth at this scale.
        xs, ys = np.meshgrid(np.arange(-1.0, w + 1), np.arange(-1.0, hgt + 1))
        seen = np.column_stack([xs.ravel(), ys.ravel()])
        ideal = lens.undistort(seen)
        if not np.all(np.isfinite(ideal)) or np.max(np.hypot(*(lens.distort(ideal) - seen).T)) > 1e-3:
            raise ValueError("the lens's distortion cannot be undone over the image (too strong)")
        ideal = ideal.reshape(hgt + 2, w + 2, 2).astype(np.float32)
        self.ideal_grid = cv2.resize(ideal, ((w + 2) * f, (hgt + 2) * f), interpolation=cv2.INTER_LINEAR)[f:-f, f:-f]
        # The ideal points the grid covers: where the lens's map was checked.
        self.ideal_span = (self.ideal_grid.reshape(-1, 2).min(axis=0), self.ideal_grid.reshape(-1, 2).max(axis=0))

    def _lens_box(self, h_board_to_img: np.ndarray) -> tuple[int, int, int, int]:
        """The supersampled pixels that can show the board through the lens: its outline
        (grown by a board pixel, 64 points an edge) through `h_board_to_img` and the lens,
        with two pixels of margin; the whole frame when part of the outline falls outside
        the ideal points the grid covers (where the lens's map was not checked)."""
        w, hgt = self.size
        f = self.supersample
        whole = (0, 0, w * f, hgt * f)
        ph, pw = self.board_img.shape[:2]
        t = np.linspace(0.0, 1.0, 64)
        x0, y0, x1, y1 = -1.5, -1.5, pw + 0.5, ph + 0.5
        outline = np.concatenate(
            [
                np.column_stack([x0 + t * (x1 - x0), np.full_like(t, y0)]),
                np.column_stack([np.full_like(t, x1), y0 + t * (y1 - y0)]),
                np.column_stack([x1 - t * (x1 - x0), np.full_like(t, y1)]),
                np.column_stack([np.full_like(t, x0), y1 - t * (y1 - y0)]),
            ]
        )
        q = np.column_stack([outline, np.ones(len(outline))]) @ (h_board_to_img @ np.linalg.inv(self.to_px)).T
        if np.any(q[:, 2] <= 0):
            return whole
        ideal = q[:, :2] / q[:, 2:3]
        lo, hi = self.ideal_span
        if np.any(ideal < lo) or np.any(ideal > hi):
            return whole
        assert self.lens is not None
        big = f * (self.lens.distort(ideal) + 0.5) - 0.5
        bx0, by0 = np.maximum(np.floor(big.min(axis=0)).astype(int) - 2, 0)
        bx1, by1 = np.minimum(np.ceil(big.max(axis=0)).astype(int) + 3, [w * f, hgt * f])
        return int(bx0), int(by0), int(bx1), int(by1)

    def render(
        self,
        h_board_to_img: np.ndarray,
        blur_px: float = 0.0,
        noise_grey: float = 0.0,
        gain: float = 1.0,
        offset: float = 0.0,
        occluders: Sequence[np.ndarray] = (),
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        w, hgt = self.size
        f = self.supersample
        # Low-res coordinate u ↔ high-res pixel f(u + 0.5) − 0.5 (the centres of an f×f block
        # average to the low-res pixel's centre under INTER_AREA).
        if self.lens is None:
            s = np.array([[f, 0, 0.5 * f - 0.5], [0, f, 0.5 * f - 0.5], [0, 0, 1.0]])
            h = s @ h_board_to_img @ np.linalg.inv(self.to_px)
            box = bounding_box(h, self.board_img.shape, (w * f, hgt * f))
            if box is None:  # partly behind the camera: the whole frame through h
                box = (0, 0, w * f, hgt * f)
            # Only the board's bounding box is warped (most of the cost), the rest is ground:
            # each pixel maps on its own, so the image is the full-frame warp's.
            x0, y0, x1, y1 = box
            big = np.full((hgt * f, w * f), self.background, np.uint8)
            if x1 > x0 and y1 > y0:
                big[y0:y1, x0:x1] = cv2.warpPerspective(
                    self.board_img,
                    np.array([[1.0, 0, -x0], [0, 1.0, -y0], [0, 0, 1]]) @ h,
                    (x1 - x0, y1 - y0),
                    flags=cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT,
                    borderValue=self.background,
                )
        else:
            # The board's box only, as for a pinhole: each pixel maps on its own.
            x0, y0, x1, y1 = self._lens_box(h_board_to_img)
            big = np.full((hgt * f, w * f), self.background, np.uint8)
            if x1 > x0 and y1 > y0:
                grid = np.ascontiguousarray(self.ideal_grid[y0:y1, x0:x1])
                to_board = cv2.perspectiveTransform(grid, self.to_px @ np.linalg.inv(h_board_to_img))
                big[y0:y1, x0:x1] = cv2.remap(self.board_img, to_board, None, cv2.INTER_LINEAR, borderValue=self.background)
        img = cv2.resize(big, (w, hgt), interpolation=cv2.INTER_AREA).astype(np.float32)
        for poly in occluders:  # ideal image polygons (n, 2), painted a flat grey where the lens shows them
            poly = np.asarray(poly, dtype=np.float64)
            if self.lens is not None:
                poly = self.lens.distort(poly)
            cv2.fillConvexPoly(img, np.round(poly).astype(np.int32), 150.0)
        return finish(img, blur_px, noise_grey, gain, offset, rng)


def bounding_box(h: np.ndarray, shape: tuple[int, ...], size: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1): the pixels of an image of `size` (w, h) that the source image of
    `shape` covers through the homography `h`, a pixel of margin kept, clipped to the image;
    None when part of the source is behind the camera."""
    ph, pw = shape[:2]
    corners = np.array([[-0.5, -0.5, 1], [pw - 0.5, -0.5, 1], [pw - 0.5, ph - 0.5, 1], [-0.5, ph - 0.5, 1]]) @ h.T
    if np.any(corners[:, 2] <= 0):
        return None
    xy = corners[:, :2] / corners[:, 2:3]
    x0, y0 = np.maximum(np.floor(xy.min(axis=0)).astype(int) - 1, 0)
    x1, y1 = np.minimum(np.ceil(xy.max(axis=0)).astype(int) + 2, size)
    return int(x0), int(y0), int(x1), int(y1)


def finish(img: np.ndarray, blur_px: float, noise_grey: float, gain: float, offset: float, rng) -> np.ndarray:
    """The sensor after the optics: blur, exposure (gain, offset), noise, 8-bit rounding."""
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    img = img.astype(np.float32) * np.float32(gain) + np.float32(offset)
    if noise_grey > 0:
        # OpenCV's generator, seeded from `rng` (the same noise for the same rng): a fifth of
        # the time of NumPy's at 640×480, where the noise was a quarter of a sim frame's cost.
        rng = rng or np.random.default_rng()
        noise = np.empty(img.shape, np.float32)
        cv2.setRNGSeed(int(rng.integers(1 << 31)))
        cv2.randn(noise, 0.0, float(noise_grey))
        img += noise
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


class PlatesRenderer:
    """White shapes on several transparent plates (each plate an image of how much of each
    pixel its shapes cover, 0–255, with its map `to_px` from the plate's metres to its
    pixels) rendered into one pinhole camera over a uniform background: marks on three
    planes that stand clear of each other, so that no plate's ground hides another's marks.
    Each plate is warped only over its own bounding box in the 4× image, which keeps three
    small plates cheaper than one full-frame board."""

    def __init__(self, plates: Sequence[tuple[np.ndarray, np.ndarray]], size: tuple[int, int], background: int = 110) -> None:
        self.plates, self.size, self.background = list(plates), size, background
        self.supersample = SUPERSAMPLE

    def render(
        self,
        homographies: Sequence[np.ndarray],
        blur_px: float = 0.0,
        noise_grey: float = 0.0,
        gain: float = 1.0,
        offset: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """`homographies[k]`: plate k's metres → image pixels. A plate partly behind the
        camera is not drawn."""
        w, hgt = self.size
        f = self.supersample
        s = np.array([[f, 0, 0.5 * f - 0.5], [0, f, 0.5 * f - 0.5], [0, 0, 1.0]])
        big = np.full((hgt * f, w * f), self.background, np.uint8)
        for (img, to_px), hk in zip(self.plates, homographies, strict=True):
            h = s @ hk @ np.linalg.inv(to_px)
            box = bounding_box(h, img.shape, (w * f, hgt * f))
            if box is None or box[2] <= box[0] or box[3] <= box[1]:
                continue
            x0, y0, x1, y1 = box
            t = np.array([[1.0, 0, -x0], [0, 1.0, -y0], [0, 0, 1]]) @ h
            cover = cv2.warpPerspective(img, t, (int(x1 - x0), int(y1 - y0)), flags=cv2.INTER_LINEAR, borderValue=0)
            alpha = cover.astype(np.float32) / 255.0
            roi = big[y0:y1, x0:x1]
            roi[:] = np.rint(roi + (255.0 - roi) * alpha).astype(np.uint8)
        img = cv2.resize(big, (w, hgt), interpolation=cv2.INTER_AREA).astype(np.float32)
        return finish(img, blur_px, noise_grey, gain, offset, rng)
