"""The board's corners through one homography (detect.fit_board), judged against the truth
of rendered views: the homography each board was warped by."""

import math

import cv2
import numpy as np
import pytest
from common import SHIPPED_BOARD

from servod_py.vision.board import Board
from servod_py.vision.detect import BOARD_FIT_MAX_PX, Detector, fit_board
from servod_py.vision.sim import Renderer, apply_homography, intrinsics, plane_homography

K = intrinsics(800.0, 800.0, 0.0, 320.0, 240.0)


@pytest.fixture(scope="module")
def board():
    return Board.load(str(SHIPPED_BOARD))


def errors(board, blur, noise, max_tilt_deg, supersample, views=40, seed=11, fit=True):
    """Every seen corner's distance to the truth over `views` random views of the board."""
    img, to_px = board.render(8.0)
    renderer = Renderer(img, to_px, (640, 480))
    renderer.supersample = supersample
    rng = np.random.default_rng(seed)
    detector = Detector(board, board_fit=fit)
    out: list[float] = []
    made = 0
    while made < views:
        tilt, az = math.radians(rng.uniform(0, max_tilt_deg)), rng.uniform(0, 2 * math.pi)
        r = cv2.Rodrigues(np.array([math.cos(az), math.sin(az), 0.0]) * tilt)[0]
        r = r @ cv2.Rodrigues(np.array([0.0, 0.0, rng.uniform(-math.pi, math.pi)]))[0]
        h = plane_homography(
            K, r, r @ np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), -rng.uniform(0.45, 0.9)]), np.eye(4)
        )
        truth = apply_homography(h, board.corners())
        if not (np.all(truth > 8) and np.all(truth[:, 0] < 632) and np.all(truth[:, 1] < 472)):
            continue
        made += 1
        pts, mask = detector.detect(renderer.render(h, blur_px=blur, noise_grey=noise, rng=rng))
        seen = [i for i in range(len(truth)) if mask >> i & 1]
        out += np.hypot(*(pts[seen] - truth[seen]).T).tolist()
    assert len(out) >= 0.95 * views * len(board.corners()), "corners missed"
    return np.array(out)


@pytest.mark.parametrize(
    "name, blur, noise, max_tilt, supersample, rms_bound, max_bound",
    [
        # Rendered with area integration (4× and averaged down, as a camera integrates light).
        ("tilt 60°, blur 1.5 px, noise 3", 1.5, 3.0, 60, 4, 0.05, 0.3),
        # Point-sampled: the aliasing of a sensor without an optical low-pass filter.
        ("point-sampled", 0.0, 0.0, 50, 1, 0.1, 0.5),
        ("point-sampled, noise 2", 0.0, 2.0, 50, 1, 0.1, 0.5),
    ],
)
def test_corners_are_within_the_bounds_on_hard_renders(board, name, blur, noise, max_tilt, supersample, rms_bound, max_bound):
    e = errors(board, blur, noise, max_tilt, supersample)
    rms, worst = float(np.sqrt(np.mean(e**2))), float(e.max())
    raw = errors(board, blur, noise, max_tilt, supersample, fit=False)
    print(
        f"{name}: {rms:.4f} px RMS, {worst:.3f} px max over {len(e)} corners "
        f"(each tag's own corners: {np.sqrt(np.mean(raw**2)):.4f} px RMS, {raw.max():.3f} px max)"
    )
    assert rms <= rms_bound and worst <= max_bound


def test_a_board_one_homography_does_not_explain_keeps_each_tags_corners(board):
    h = plane_homography(K, np.eye(3), np.array([0.0, 0.0, -0.6]), np.eye(4))
    pts = apply_homography(h, board.corners())
    mask = (1 << len(pts)) - 1
    fitted, ok = fit_board(board, pts, mask)
    assert ok is True and np.abs(fitted - pts).max() < 1e-4  # exact corners stay where they are
    bent = pts.copy()
    bent[4:8] += 3.0 * BOARD_FIT_MAX_PX  # one tag off the board's plane by more than the bound
    kept, ok = fit_board(board, bent, mask)
    assert ok is False and np.array_equal(kept, bent)
    one_tag, ok = fit_board(board, pts, 0xF)
    assert ok is None and np.array_equal(one_tag, pts)
