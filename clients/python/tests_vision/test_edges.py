"""The corner refinement of servod-vision (detect.py): lines fitted to a tag's outer edges,
corners at their intersections. The truth is the quadrilateral the test draws."""

import cv2
import numpy as np
import pytest

from servod_py.vision.detect import _fit_lines, _intersect, refine

SUPER = 16  # supersampling of the drawing: the image is its area average


def draw(quad: np.ndarray, size=(240, 240), dark=40, light=210, blur=0.0) -> np.ndarray:
    """A dark quadrilateral on a light ground, its corners at `quad` (px, sub-pixel), as a
    camera integrates it over each pixel."""
    w, h = size
    big = np.full((h * SUPER, w * SUPER), light, np.uint8)
    # OpenCV puts pixel centres at integers: low-res pixel x averages supersampled pixels
    # SUPER·x … SUPER·x + SUPER − 1, so x maps to SUPER·x + (SUPER − 1)/2. fillPoly takes 4
    # fractional bits.
    pts = np.round((quad * SUPER + (SUPER - 1) / 2) * 16).astype(np.int32)
    cv2.fillPoly(big, [pts], dark, lineType=cv2.LINE_8, shift=4)
    img = cv2.resize(big, size, interpolation=cv2.INTER_AREA)
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    return img


def tilted_square(centre, side, angle_deg, skew=0.0) -> np.ndarray:
    a = np.deg2rad(angle_deg)
    r = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    unit = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5 + skew, 0.5], [-0.5, 0.5]])
    return np.asarray(centre) + (unit * side) @ r.T


@pytest.mark.parametrize("angle, blur", [(0.0, 0.0), (17.3, 0.0), (-31.0, 0.7), (44.0, 1.0)])
def test_refined_corners_are_within_the_claimed_accuracy_of_the_drawn_ones(angle, blur):
    truth = tilted_square((120.37, 118.81), 96.0, angle, skew=0.08)
    img = draw(truth, blur=blur)
    # The detector's coarse corners: up to 1.5 px off.
    rng = np.random.default_rng(int(abs(angle) * 10))
    coarse = truth + rng.uniform(-1.5, 1.5, truth.shape)
    out = refine(img, coarse, cells=8)
    assert out is not None
    err = np.hypot(*(out - truth).T)
    # docs/vision.md claims a max of 0.19 px on sharp renders (0.02 px RMS); a sharp edge
    # along the pixel grid is the hardest case for the half-way crossing.
    assert err.max() < 0.2, f"corner errors {err}"
    # The coarse corners were far worse: the test sees the refinement.
    assert np.hypot(*(coarse - truth).T).max() > 0.3


def test_an_image_without_edges_gives_no_corners_rather_than_a_guess():
    flat = np.full((240, 240), 128, np.uint8)
    assert refine(flat, tilted_square((120, 120), 96, 10), cells=8) is None


def test_a_line_fit_rejects_an_outlier_and_parallel_lines_do_not_meet():
    t = np.linspace(0, 50, 40)
    p = np.stack([10 + t, 5 + 0.5 * t], axis=1)
    p[7] += [0.0, 8.0]  # one point far off the line
    c, u, used = _fit_lines(p, np.ones(len(p), bool))
    assert used == 39
    assert abs(abs(u @ np.array([2.0, 1.0]) / np.sqrt(5.0)) - 1.0) < 1e-12
    d = c - np.array([10.0, 5.0])  # on the line through (10, 5) along (2, 1)
    assert abs(2.0 * d[1] - d[0]) < 1e-9
    assert np.all(np.isnan(_intersect(c, u, c + [0.0, 3.0], u)))
    # Two lines that do meet: y = 0 and x = 4.
    x = _intersect(np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([4.0, 7.0]), np.array([0.0, 1.0]))
    assert np.allclose(x, [4.0, 0.0])
