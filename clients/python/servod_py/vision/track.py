"""Tracking the board's tags from frame to frame: detect once, then follow.

Once a tag is acquired, each frame predicts its corners from the last two frames (constant
velocity in the image), refines its four edges in windows around the prediction (the same
edge fit as detection, detect.refine_many, on a smoothed window of the image around the
tags only) and re-reads its identity from its cells through the homography of the refined
corners (the tag's bits against the dictionary's). A tag whose edges are not found, whose
corners move further from the prediction than the edge windows reach, or whose bits do not
match is not seen in that frame: never a guessed point.

The full detector runs to acquire the tags at the start, to re-acquire a lost one (every
`retry_every` frames while a tag stays hidden: by default every frame, so that a tag is
back in the first frame it shows again; a larger value saves CPU while a tag is covered),
and every `verify_every` frames whatever happens.
"""

from dataclasses import dataclass, field

import cv2
import numpy as np

from servod_py.vision.board import Board
from servod_py.vision.detect import Detector, fit_board, inside_image, refine_many

UNIT = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]], dtype=np.float32)


@dataclass
class Counts:
    frames: int = 0
    detections: int = 0  # frames that ran the full detector
    lost: int = 0  # tags dropped by tracking (edges, jump or identity)
    identity_failures: int = 0
    board_fit_refused: int = 0  # frames whose corners one homography did not explain
    per_frame_ms: list = field(default_factory=list)


class TagTracker:
    def __init__(self, board: Board, camera=None, verify_every: int = 100, retry_every: int = 1) -> None:
        self.board = board
        self.detector = Detector(board, camera=camera)
        self.lens = self.detector.lens
        self.verify_every, self.retry_every = verify_every, retry_every
        n = len(board.tags)
        # Per tag: its last two image quads (as the camera shows them), or None.
        self.history: list[list[np.ndarray]] = [[] for _ in range(n)]
        self.since_detection = 10**9
        self.counts = Counts()
        cells = board.cells
        inner = board.dictionary.markerSize
        self.bits = [
            cv2.aruco.Dictionary.getBitsFromByteList(board.dictionary.bytesList[tid : tid + 1], inner).astype(bool)
            for tid, _, _, _ in board.tags
        ]
        # Sample points in the tag's unit square: every cell's centre, and a ring of the
        # white quiet zone half a cell outside (the reference for the threshold).
        c = (np.arange(cells) + 0.5) / cells
        self.cell_points = np.stack(np.meshgrid(c, c), axis=-1).reshape(-1, 2)
        o = -0.5 / cells
        ring = [(x, o) for x in c] + [(x, 1 - o) for x in c] + [(o, y) for y in c] + [(1 - o, y) for y in c]
        self.ring_points = np.array(ring)

    # --- identity ---------------------------------------------------------------

    def identity_holds(self, grey: np.ndarray, k: int, quad: np.ndarray) -> bool:
        """Whether the image inside `quad` (as the camera shows it) reads as tag k's bits."""
        h = cv2.getPerspectiveTransform(UNIT, quad.astype(np.float32))
        pts = cv2.perspectiveTransform(np.concatenate([self.cell_points, self.ring_points])[None].astype(np.float32), h)[0]
        values = cv2.remap(grey, pts[:, :1], pts[:, 1:], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).ravel()
        cells = self.board.cells
        grid = values[: cells * cells].reshape(cells, cells).astype(np.float64)
        white = float(np.median(values[cells * cells :]))
        border = np.concatenate([grid[0], grid[-1], grid[1:-1, 0], grid[1:-1, -1]])
        black = float(np.median(border))
        if white - black < 20.0:
            return False
        inner = grid[1:-1, 1:-1] > 0.5 * (white + black)
        return int(np.count_nonzero(inner != self.bits[k])) <= 2 and int(np.count_nonzero(border > 0.5 * (white + black))) <= 2

    # --- one frame --------------------------------------------------------------

    def predicted(self) -> dict[int, np.ndarray]:
        out = {}
        for k, h in enumerate(self.history):
            if len(h) == 2:
                out[k] = 2.0 * h[1] - h[0]  # constant velocity
            elif len(h) == 1:
                out[k] = h[0]
        return out

    def follow(self, grey: np.ndarray, guess: dict[int, np.ndarray]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """{tag: (corners (ideal image), quad as seen)} of the tags found at their guesses."""
        if not guess:
            return {}
        keys = list(guess)
        quads = np.array([guess[k] for k in keys])
        x0, y0 = np.maximum(np.floor(quads.reshape(-1, 2).min(axis=0)) - 12, 0).astype(int)
        x1, y1 = np.minimum(np.ceil(quads.reshape(-1, 2).max(axis=0)) + 12, [grey.shape[1] - 1, grey.shape[0] - 1]).astype(int)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return {}
        window = cv2.GaussianBlur(grey[y0 : y1 + 1, x0 : x1 + 1].astype(np.float32), (0, 0), 0.6)
        shift = np.array([x0, y0], dtype=np.float64)
        real = self.lens
        lens = _Shifted(real, shift) if real is not None else None

        def as_seen(c: np.ndarray) -> np.ndarray:
            # refine_many's corners: window coordinates, or the ideal image's with a lens.
            return c + shift if real is None else real.distort(c.reshape(-1, 2)).reshape(c.shape)

        corners, ok = refine_many(window, quads - shift, self.board.cells, lens)
        seen = as_seen(corners)
        # Far from the prediction: the windows were off-centre; once more around the result.
        far = ok & (np.hypot(*(seen - quads).transpose(2, 0, 1)).max(axis=1) > 0.5)
        if far.any():
            again, ok2 = refine_many(window, seen[far] - shift, self.board.cells, lens)
            corners[far] = again
            ok[far] &= ok2
            seen[far] = as_seen(again)
        if real is None:
            corners = corners + shift
        ok &= inside_image(seen, grey.shape)
        out = {}
        for i, k in enumerate(keys):
            if not ok[i]:
                continue
            if not self.identity_holds(grey, k, seen[i]):
                self.counts.identity_failures += 1
                continue
            out[k] = (corners[i], seen[i])
        return out

    def track(self, grey: np.ndarray) -> tuple[np.ndarray, int, bool]:
        """(points (4n, 2) with NaN where not seen, mask, whether the full detector ran)."""
        if grey.ndim == 3:
            grey = cv2.cvtColor(grey, cv2.COLOR_BGR2GRAY)
        n = len(self.board.tags)
        self.counts.frames += 1
        self.since_detection += 1
        guess = self.predicted()
        found = self.follow(grey, guess)
        self.counts.lost += len(guess) - len(found)
        missing = len(found) < n
        detect = self.since_detection >= self.verify_every or (
            missing and (len(guess) > len(found) or self.since_detection >= self.retry_every)
        )
        if detect:
            self.since_detection = 0
            self.counts.detections += 1
            pts, mask = self.detector.detect(grey)
            for k in range(n):
                if (mask >> (4 * k)) & 0xF == 0xF:
                    c = pts[4 * k : 4 * k + 4]
                    s = c if self.lens is None else self.lens.distort(c)
                    if k in found and np.hypot(*(found[k][1] - s).T).max() < 1.0:
                        continue  # the track and the detection agree: keep the track's history
                    found[k] = (c, s)
                    self.history[k] = []  # a new track (or a corrected one) starts here
        pts = np.full((4 * n, 2), np.nan)
        mask = 0
        for k in range(n):
            if k in found:
                pts[4 * k : 4 * k + 4] = found[k][0]
                mask |= 0xF << (4 * k)
                self.history[k] = (self.history[k] + [found[k][1]])[-2:]
            else:
                self.history[k] = []
        if self.detector.board_fit:
            pts, fitted = fit_board(self.board, pts, mask)
            self.counts.board_fit_refused += fitted is False
        return pts, mask, detect


class _Shifted:
    """A lens seen through a window of the image: points given in window coordinates."""

    def __init__(self, lens, shift: np.ndarray) -> None:
        self.lens, self.shift = lens, shift

    def undistort(self, p: np.ndarray) -> np.ndarray:
        return self.lens.undistort(p + self.shift)

    def distort(self, p: np.ndarray) -> np.ndarray:
        return self.lens.distort(p) - self.shift
