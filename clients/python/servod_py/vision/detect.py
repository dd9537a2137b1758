"""Tag corners at sub-pixel accuracy: OpenCV's ArUco detector finds and identifies the
tags, then each tag's four outer edges are located at sub-pixel positions along their
normals (the maximum of the intensity gradient), a straight line is fitted to each edge,
and the corners are the intersections of adjacent lines.

Why not cv2.aruco's own refinement: on warped, blurred boards it is off by about 0.4 px RMS
with an inward bias (corner-based refinements look at a few pixels around a corner whose
neighbourhood perspective and blur distort); an edge is hundreds of pixels of evidence, and
a blurred step edge's gradient peaks on the edge whatever the (symmetric) blur.
"""

import cv2
import numpy as np

from servod_py.vision.board import Board


class Detector:
    """Detects the board's tags in grey images; points in the board file's order."""

    def __init__(self, board: Board, refine_edges: bool = True, camera=None) -> None:
        self.board = board
        self.refine_edges = refine_edges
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
        smooth = cv2.GaussianBlur(grey.astype(np.float32), (0, 0), 0.6) if self.refine_edges else None
        for c, tid in zip(corners, ids.ravel(), strict=False):
            k = self.index.get(int(tid))
            if k is None:
                continue  # a tag of the family that is not on this board
            quad = c.reshape(4, 2).astype(np.float64)
            if self.refine_edges:
                # Twice: the second pass samples windows centred on the first pass's edges.
                corners = refine(smooth, quad, self.board.cells, self.lens)
                if corners is not None:
                    seen = corners if self.lens is None else self.lens.distort(corners)
                    corners = refine(smooth, seen, self.board.cells, self.lens)
                if corners is None:
                    continue  # an edge could not be located: report the tag as not seen
            else:
                corners = quad if self.lens is None else self.lens.undistort(quad)
            pts[4 * k : 4 * k + 4] = corners
            mask |= 0xF << (4 * k)
        return pts, mask


def _edge_points(img, a, b, cell_px):
    """Sub-pixel points of the straight edge from a to b (outer border of a tag)."""
    d = b - a
    length = float(np.hypot(*d))
    t = d / length
    nrm = np.array([-t[1], t[0]])
    m = int(np.clip(length / 3, 8, 60))
    s = np.linspace(0.12, 0.88, m)
    reach = float(np.clip(0.45 * cell_px, 1.5, 4.0))
    step = 0.1
    o = np.arange(-reach, reach + step / 2, step)
    base = a[None, :] + s[:, None] * d[None, :]
    grid = base[:, None, :] + o[None, :, None] * nrm[None, None, :]
    map_x = grid[..., 0].astype(np.float32)
    map_y = grid[..., 1].astype(np.float32)
    prof = cv2.remap(img, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    # The edge is where the profile crosses half-way between its two plateaus: exact for a
    # symmetric blur when the window is centred on the edge (refine() re-centres it).
    lo, hi = prof[:, :3].mean(axis=1), prof[:, -3:].mean(axis=1)
    mid = 0.5 * (lo + hi)
    above = prof > mid[:, None]
    flips = above[:, 1:] != above[:, :-1]
    centre = len(o) // 2
    dist = np.where(flips, np.abs(np.arange(flips.shape[1]) - centre), 10**9)
    k = np.argmin(dist, axis=1)
    rows = np.arange(m)
    p0, p1 = prof[rows, k], prof[rows, k + 1]
    frac = np.where(np.abs(p1 - p0) > 1e-9, (mid - p0) / np.where(np.abs(p1 - p0) > 1e-9, p1 - p0, 1.0), 0.5)
    off = o[k] + np.clip(frac, 0.0, 1.0) * step
    keep = flips[rows, k] & (np.abs(hi - lo) > 20.0)
    return base[keep] + off[keep, None] * nrm[None, :]


def _fit_line(p):
    """Total least squares line through p: (point, unit direction); one pass of outlier rejection."""
    for _ in range(2):
        c = p.mean(axis=0)
        _, _, vt = np.linalg.svd(p - c)
        u = vt[0]
        r = np.abs((p - c) @ np.array([-u[1], u[0]]))
        lim = max(3.0 * np.median(r), 0.05)
        if np.all(r <= lim):
            break
        p = p[r <= lim]
    return c, u


def _intersect(l1, l2):
    (p, u), (q, v) = l1, l2
    a = np.array([u, -v]).T
    if abs(np.linalg.det(a)) < 1e-9:
        return None
    s, _ = np.linalg.solve(a, q - p)
    return p + s * u


def refine(img, quad, cells, lens=None):
    """The four corners of a tag from lines fitted to its outer edges, or None. With a
    lens (a Camera with distortion), the edges are curved in the image but straight in the
    ideal pinhole image: their points are undistorted before the lines are fitted, and the
    corners returned are the ideal image's."""
    side = np.mean([np.hypot(*(quad[(j + 1) % 4] - quad[j])) for j in range(4)])
    cell_px = side / cells
    lines = []
    for j in range(4):
        pts = _edge_points(img, quad[j], quad[(j + 1) % 4], cell_px)
        if len(pts) < 5:
            return None
        lines.append(_fit_line(pts if lens is None else lens.undistort(pts)))
    out = np.empty((4, 2))
    for j in range(4):
        out[j] = c = _intersect(lines[j - 1], lines[j])  # edges meeting at corner j
        if c is None:
            return None
    seen = out if lens is None else lens.distort(out)
    if np.any(np.hypot(*(seen - quad).T) > max(2.0, 0.5 * cell_px)):
        return None
    return out
