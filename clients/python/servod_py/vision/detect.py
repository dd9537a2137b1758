"""Tag corners at sub-pixel accuracy: OpenCV's ArUco detector finds and identifies the
tags, then each tag's four outer edges are located at sub-pixel positions along their
normals (the maximum of the intensity gradient), a straight line is fitted to each edge,
and the corners are the intersections of adjacent lines.

Why not cv2.aruco's own refinement: on warped, blurred boards it is off by about 0.4 px RMS
with an inward bias (corner-based refinements look at a few pixels around a corner whose
neighbourhood perspective and blur distort); an edge is hundreds of pixels of evidence, and
a blurred step edge's gradient peaks on the edge whatever the (symmetric) blur.

The board is printed flat, so every corner it shows is one homography's image of its place
on the board. With two tags or more, the corners are replaced by those of the homography
fitted to them all (least squares): each edge's error is its own (the phase of its pixel
staircase, the noise along it), and one plane's fit averages them. On rendered boards this
halves the error at 60° of tilt and divides it by three on point-sampled images. A board
that the fit does not explain (bent, or a tag wrongly placed in the board file: corners
off by more than BOARD_FIT_MAX_PX) keeps each tag's own corners, and is counted.
"""

import cv2
import numpy as np

from servod_py.vision.board import Board


class Detector:
    """Detects the board's tags in grey images; points in the board file's order."""

    def __init__(self, board: Board, refine_edges: bool = True, camera=None, board_fit: bool = True) -> None:
        self.board = board
        self.refine_edges = refine_edges
        self.board_fit = board_fit and refine_edges
        #: Frames whose corners one homography did not explain (each tag's own kept).
        self.board_fit_refused = 0
        # With a camera file that has distortion, the points are the ideal pinhole image's.
        self.lens = camera if camera is not None and camera.has_distortion else None
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self.aruco = cv2.aruco.ArucoDetector(board.dictionary, params)
        self.index = {tid: k for k, (tid, _, _, _) in enumerate(board.tags)}

    def detect(self, grey: np.ndarray) -> tuple[np.ndarray, int]:
        """(points (4n, 2) float64 with NaN for corners not seen, mask of seen points)."""
        if grey.ndim == 3:
            grey = cv2.cvtColor(grey, cv2.COLOR_BGR2GRAY)
        n = len(self.board.tags)
        pts = np.full((4 * n, 2), np.nan)
        mask = 0
        corners, ids, _ = self.aruco.detectMarkers(grey)
        if ids is None:
            return pts, mask
        found = [
            (self.index[int(t)], c.reshape(4, 2).astype(np.float64))
            for c, t in zip(corners, ids.ravel(), strict=True)
            if int(t) in self.index
        ]
        if not found:
            return pts, mask  # only tags of the family that are not on this board
        slots = [k for k, _ in found]
        quads = np.array([q for _, q in found])
        if self.refine_edges:
            smooth = cv2.GaussianBlur(grey.astype(np.float32), (0, 0), 0.6)
            # Twice: the second pass samples windows centred on the first pass's edges.
            corners, ok = refine_many(smooth, quads, self.board.cells, self.lens)
            seen = corners if self.lens is None else self.lens.distort(corners.reshape(-1, 2)).reshape(corners.shape)
            again, ok2 = refine_many(smooth, np.where(ok[:, None, None], seen, quads), self.board.cells, self.lens)
            corners, ok = again, ok & ok2  # a tag whose edge could not be located is not seen
        else:
            corners = quads if self.lens is None else self.lens.undistort(quads.reshape(-1, 2)).reshape(quads.shape)
            ok = np.ones(len(quads), bool)
        ok &= inside_image(
            corners if self.lens is None else self.lens.distort(corners.reshape(-1, 2)).reshape(corners.shape), grey.shape
        )
        for k, q, good in zip(slots, corners, ok, strict=True):
            if good:
                pts[4 * k : 4 * k + 4] = q
                mask |= 0xF << (4 * k)
        if self.board_fit:
            pts, fitted = fit_board(self.board, pts, mask)
            self.board_fit_refused += fitted is False
        return pts, mask


#: The most a corner may lie off the board's fitted homography, px: beyond it the board is
#: not flat as its file says, and each tag keeps its own corners.
BOARD_FIT_MAX_PX = 1.0


def fit_board(board: Board, pts: np.ndarray, mask: int) -> tuple[np.ndarray, bool | None]:
    """The seen corners (4n, 2) replaced by the least-squares homography's images of their
    board positions: (points, True) when it explains every corner within BOARD_FIT_MAX_PX,
    (points unchanged, False) when not, (unchanged, None) with fewer than two tags seen."""
    seen = np.array([bool(mask >> i & 1) for i in range(len(pts))])
    if seen.sum() < 8:
        return pts, None
    plane = board.corners()
    h, _ = cv2.findHomography(plane[seen], pts[seen], 0)
    if h is None:
        return pts, False
    q = plane @ h[:, :2].T + h[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        fitted = q[:, :2] / q[:, 2:3]
    off = np.hypot(*(fitted[seen] - pts[seen]).T)
    if not (np.all(np.isfinite(fitted[seen])) and off.max() <= BOARD_FIT_MAX_PX):
        return pts, False
    out = pts.copy()
    out[seen] = fitted[seen]
    return out, True


# Points sampled along each edge, and across it (the profile) per point.
SAMPLES, ACROSS = 32, 41


def _edge_points(img: np.ndarray, quads: np.ndarray, cells: int) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel points of every outer edge of every tag (edge j from corner j to j + 1):
    (points (n, 4, SAMPLES, 2), found (n, 4, SAMPLES)). All profiles are sampled by one
    remap: the per-edge work is numpy over whole arrays."""
    a = quads
    d = np.roll(quads, -1, axis=1) - a
    length = np.maximum(np.hypot(d[..., 0], d[..., 1]), 1e-9)
    t = d / length[..., None]
    nrm = np.stack([-t[..., 1], t[..., 0]], axis=-1)
    cell_px = length.mean(axis=1) / cells
    reach = np.clip(0.45 * cell_px, 1.5, 4.0)
    o = np.linspace(-1.0, 1.0, ACROSS)[None, :] * reach[:, None]  # (n, ACROSS) px
    step = 2.0 * reach / (ACROSS - 1)
    s = np.linspace(0.12, 0.88, SAMPLES)
    base = a[:, :, None, :] + s[None, None, :, None] * d[:, :, None, :]  # (n, 4, S, 2)
    grid = base[:, :, :, None, :] + o[:, None, None, :, None] * nrm[:, :, None, None, :]
    flat = grid.reshape(-1, ACROSS, 2).astype(np.float32)
    prof = cv2.remap(img, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    prof = prof.astype(np.float64).reshape(grid.shape[:-1])
    # The edge is where the profile crosses half-way between its two plateaus: exact for a
    # symmetric blur when the window is centred on the edge (a second pass re-centres it).
    lo, hi = prof[..., :3].mean(axis=-1), prof[..., -3:].mean(axis=-1)
    mid = 0.5 * (lo + hi)
    above = prof > mid[..., None]
    flips = above[..., 1:] != above[..., :-1]
    dist = np.where(flips, np.abs(np.arange(ACROSS - 1) - ACROSS // 2), 10**9)
    k = np.argmin(dist, axis=-1)[..., None]
    p0 = np.take_along_axis(prof, k, axis=-1)[..., 0]
    p1 = np.take_along_axis(prof, k + 1, axis=-1)[..., 0]
    jump = p1 - p0
    steep = np.abs(jump) > 1e-9
    frac = np.clip(np.where(steep, (mid - p0) / np.where(steep, jump, 1.0), 0.5), 0.0, 1.0)
    off = np.take_along_axis(np.broadcast_to(o[:, None, None, :], prof.shape), k, axis=-1)[..., 0]
    off = off + frac * step[:, None, None]
    found = np.take_along_axis(flips, k, axis=-1)[..., 0] & (np.abs(hi - lo) > 20.0)
    # A profile that leaves the image sees the border's replicated pixels, not the edge.
    h, w = img.shape[:2]
    inside = (grid[..., 0] >= 0) & (grid[..., 0] <= w - 1) & (grid[..., 1] >= 0) & (grid[..., 1] <= h - 1)
    found &= inside.all(axis=-1)
    return base + off[..., None] * nrm[:, :, None, :], found


def _fit_lines(p: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Total-least-squares lines through the points p (..., m, 2) where w (..., m) holds,
    with one pass of outlier rejection: (point on the line, unit direction, points used)."""
    w = w.copy()
    for _ in range(2):
        n = w.sum(axis=-1)
        wf = w.astype(np.float64)
        c = (p * wf[..., None]).sum(axis=-2) / np.maximum(n, 1)[..., None]
        q = p - c[..., None, :]
        sxx = (wf * q[..., 0] ** 2).sum(axis=-1)
        syy = (wf * q[..., 1] ** 2).sum(axis=-1)
        sxy = (wf * q[..., 0] * q[..., 1]).sum(axis=-1)
        theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
        u = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
        r = np.abs(q[..., 1] * u[..., None, 0] - q[..., 0] * u[..., None, 1])
        # The median residual of the points in use (the lower middle one; none: no limit).
        ranked = np.sort(np.where(w, r, np.inf), axis=-1)
        median = np.take_along_axis(ranked, np.maximum((n - 1) // 2, 0)[..., None], axis=-1)[..., 0]
        bound = np.maximum(3.0 * median, 0.05)
        w &= r <= bound[..., None]
    return c, u, n


def _intersect(c1: np.ndarray, u1: np.ndarray, c2: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """Where the lines c1 + s u1 and c2 + t u2 meet (..., 2); NaN where they are parallel."""
    det = u1[..., 0] * u2[..., 1] - u1[..., 1] * u2[..., 0]
    q = c2 - c1
    s = (q[..., 0] * u2[..., 1] - q[..., 1] * u2[..., 0]) / np.where(np.abs(det) < 1e-9, np.nan, det)
    return c1 + s[..., None] * u1


def refine_many(img: np.ndarray, quads: np.ndarray, cells: int, lens=None) -> tuple[np.ndarray, np.ndarray]:
    """The corners of tags (n, 4, 2) from lines fitted to their outer edges: (corners,
    which tags were found). With a lens (a Camera with distortion), the edges are curved in
    the image but straight in the ideal pinhole image: their points are undistorted before
    the lines are fitted, and the corners returned are the ideal image's."""
    quads = np.asarray(quads, dtype=np.float64).reshape(-1, 4, 2)
    pts, found = _edge_points(img, quads, cells)
    if lens is not None:
        pts = lens.undistort(pts.reshape(-1, 2)).reshape(pts.shape)
    c, u, used = _fit_lines(pts, found)
    # Corner j is where edge j - 1 (into it) meets edge j (out of it).
    out = _intersect(np.roll(c, 1, axis=1), np.roll(u, 1, axis=1), c, u)
    seen = out if lens is None else lens.distort(out.reshape(-1, 2)).reshape(out.shape)
    side = np.hypot(*(np.roll(quads, -1, axis=1) - quads).transpose(2, 0, 1)).mean(axis=1)
    moved = np.hypot(*(seen - quads).transpose(2, 0, 1))
    with np.errstate(invalid="ignore"):
        near = (moved <= np.maximum(2.0, 0.5 * side / cells)[:, None]).all(axis=1)
    ok = (used >= 5).all(axis=1) & np.isfinite(out).all(axis=(1, 2)) & near
    return out, ok


def inside_image(quads: np.ndarray, shape) -> np.ndarray:
    """Which tags (n, 4, 2), as the camera shows them, have every corner in the image: a
    corner outside it is an extrapolation, not a measurement."""
    h, w = shape[:2]
    x, y = quads[..., 0], quads[..., 1]
    return ((x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)).all(axis=-1)


def refine(img, quad, cells, lens=None):
    """One tag's corners (refine_many), or None."""
    out, ok = refine_many(img, quad, cells, lens)
    return out[0] if ok[0] else None
