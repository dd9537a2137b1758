"""The camera file and the lens (camera.py, ron.py): the forward model against values
worked out by hand, the undistortion's residual with explicit criteria against OpenCV's
default, and tag corners found through a lens against the renderer's ground truth."""

import math

import cv2
import numpy as np
import pytest
from common import SHIPPED_BOARD

from servod_py import ron
from servod_py.vision.board import Board
from servod_py.vision.camera import Camera, CameraError
from servod_py.vision.detect import Detector
from servod_py.vision.sim import Renderer, apply_homography


def webcam(k1=-0.35, **kw) -> Camera:
    return Camera(fx=700.0, fy=690.0, cx=331.0, cy=243.0, width=640, height=480, distortion=[k1, 0.12, 1e-3, -8e-4, 0.0], **kw)


def test_the_forward_model_is_brown_conrady_as_written_out_by_hand():
    c = Camera(fx=800.0, fy=700.0, cx=320.0, cy=240.0, width=640, height=480, distortion=[-0.3, 0.1, 0.01, -0.02, 0.05])
    x, y = 0.1, -0.2
    r2 = x * x + y * y
    radial = 1 - 0.3 * r2 + 0.1 * r2**2 + 0.05 * r2**3
    xd = x * radial + 2 * 0.01 * x * y - 0.02 * (r2 + 2 * x * x)
    yd = y * radial + 0.01 * (r2 + 2 * y * y) + 2 * -0.02 * x * y
    got = c.distort(np.array([[320 + 800 * x, 240 + 700 * y]]))[0]
    assert got == pytest.approx([320 + 800 * xd, 240 + 700 * yd], abs=1e-9)


def test_undistortion_with_explicit_criteria_is_exact_where_opencvs_default_is_not():
    for k1 in (-0.35, -0.2, 0.1):
        c = webcam(k1)
        ours, default = c.undistortion_residual(), c.undistortion_residual(None)
        print(f"k1 {k1}: residual {ours:.2e} px with explicit criteria, {default:.3f} px with OpenCV's default")
        assert ours < 1e-5
    # At the strongest distortion OpenCV's five iterations leave a measurable error.
    assert webcam(-0.35).undistortion_residual(None) > 100 * webcam(-0.35).undistortion_residual()
    # Points not seen stay not seen.
    out = webcam().undistort(np.array([[np.nan, np.nan], [320.0, 240.0]]))
    assert np.all(np.isnan(out[0])) and np.all(np.isfinite(out[1]))


def test_a_camera_file_reads_back_as_written_and_bad_files_are_refused(tmp_path):
    c = webcam()
    c.report = {"rms_px": 0.05, "views": [{"image": "a.png", "rms_px": 0.04, "points": 48}]}
    p = tmp_path / "camera.ron"
    c.save(str(p), comment="a test")
    back = Camera.load(str(p))
    assert (back.fx, back.fy, back.cx, back.cy, back.size) == (c.fx, c.fy, c.cx, c.cy, c.size)
    assert np.array_equal(back.distortion, c.distortion) and back.report == c.report
    for text, reason in [
        ("(width: 640, height: 480, fx: 800.0, fy: 800.0, cx: 320.0)", "no cy"),
        ("(width: 640, height: 480, fx: -1.0, fy: 800.0, cx: 320.0, cy: 240.0)", "positive"),
        ("(width: 640, height: 480, fx: 8.0, fy: 8.0, cx: 700.0, cy: 240.0)", "outside the image"),
        ("(width: 640, height: 480, fx: 8.0, fy: 8.0, cx: 320.0, cy: 240.0, distortion: (k4: 0.1))", "unknown distortion"),
        ("(width: 640, height: 480, fx: 8.0, fy: 8.0, skew: 1.0, cx: 320.0, cy: 240.0, distortion: (k1: 0.1))", "skew"),
        ("(width: 640 height: 480)", "not RON"),
    ]:
        p.write_text(text)
        with pytest.raises(CameraError, match=reason):
            Camera.load(str(p))
    with pytest.raises(CameraError, match="calibrated at 640×480"):
        c.check_size(1280, 720, "the image")


def test_ron_reads_what_servods_files_write():
    v = ron.loads('// c\n(a: 1, b: [1.5, -2e-3], c: Some((x: "s\\"q")), d: None, e: true, f: (1, 2), g: Variant)')
    assert v == {"a": 1, "b": [1.5, -2e-3], "c": {"x": 's"q'}, "d": None, "e": True, "f": [1, 2], "g": "Variant"}
    assert ron.loads(ron.dumps(v)) == v
    for bad in ("(a: 1, a: 2)", "(a: 1", "[1, 2] 3", "(a: @)"):
        with pytest.raises(ron.RonError):
            ron.loads(bad)
    with pytest.raises(ValueError):
        ron.dumps(math.nan)


def test_tag_corners_through_a_lens_match_the_ground_truth_only_when_the_edges_are_undistorted_first():
    board = Board.load(str(SHIPPED_BOARD))
    img, to_px = board.render(8.0)
    cam = webcam(-0.3)
    renderer = Renderer(img, to_px, cam.size, lens=cam)
    rng = np.random.default_rng(3)
    aware, after = [], []
    views = 0
    while views < 12:
        r = cv2.Rodrigues(rng.uniform(-0.4, 0.4, 3))[0]
        p = r @ np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), -rng.uniform(0.28, 0.45)])
        h = cam.k @ np.column_stack([r.T[:, 0], r.T[:, 1], -r.T @ p])
        truth = apply_homography(h, board.corners())  # the ideal image's corners
        seen = cam.distort(truth)
        if not (np.all(seen > 10) and np.all(seen[:, 0] < 630) and np.all(seen[:, 1] < 470)):
            continue
        views += 1
        frame = renderer.render(h, blur_px=0.5, noise_grey=1.0, rng=rng)
        pts, mask = Detector(board, camera=cam).detect(frame)
        assert mask == 0xFFFF
        aware += list(np.hypot(*(pts - truth).T))
        raw, _ = Detector(board).detect(frame)
        after += list(np.hypot(*(cam.undistort(raw) - truth).T))
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    print(f"through k1 = -0.3: {rms(aware):.3f} px RMS undistorting the edges, {rms(after):.3f} px undistorting the corners")
    assert rms(aware) <= 0.1 and max(aware) <= 0.3
    assert rms(after) > 2 * rms(aware)


@pytest.mark.parametrize("k1", [0.0, -0.3, 0.1])
def test_the_renderer_draws_the_boards_box_only_and_the_image_is_the_whole_frames(k1):
    # The renderer warps (or, through a lens, remaps) only the supersampled pixels that can
    # show the board; every pixel maps on its own, so the image must be the one the whole
    # frame's warp or remap gives, pixel for pixel, wherever the board is (in view, partly
    # out of it, close, far, tilted).
    from servod_py.vision.sim import intrinsics, plane_homography

    board = Board.load(str(SHIPPED_BOARD))
    img, to_px = board.render(8.0)
    lens = Camera(fx=812.0, fy=795.0, cx=331.0, cy=247.0, skew=0.0, width=640, height=480, distortion=np.array([k1, 0, 0, 0, 0]))
    r = Renderer(img, to_px, (640, 480), lens=lens)
    k = intrinsics(812.0, 795.0, 0.0, 331.0, 247.0)
    f = r.supersample
    boxed = 0
    views = [(0.6, (0.0, 0.0, 0.0)), (0.6, (0.05, -0.05, 0.4)), (0.45, (0.3, -0.2, 2.0)), (0.9, (0.2, 0.1, -1.0))]
    for dist, rv in [*views, (0.25, (0.0, 0.0, 0.3))]:
        rot = np.diag([-1.0, -1.0, 1.0]) @ cv2.Rodrigues(np.array(rv))[0]
        h = plane_homography(k, rot, np.array([0.02, 0.01, -dist]), np.eye(4))
        if k1 == 0.0:
            s = np.array([[f, 0, 0.5 * f - 0.5], [0, f, 0.5 * f - 0.5], [0, 0, 1.0]])
            h_big = s @ h @ np.linalg.inv(to_px)
            big = cv2.warpPerspective(img, h_big, (640 * f, 480 * f), flags=cv2.INTER_LINEAR, borderValue=r.background)
        else:
            to_board = cv2.perspectiveTransform(r.ideal_grid, to_px @ np.linalg.inv(h))
            big = cv2.remap(img, to_board, None, cv2.INTER_LINEAR, borderValue=r.background)
            boxed += r._lens_box(h) != (0, 0, 640 * f, 480 * f)
        whole = np.clip(np.rint(cv2.resize(big, (640, 480), interpolation=cv2.INTER_AREA).astype(np.float32)), 0, 255)
        assert np.array_equal(r.render(h), whole.astype(np.uint8)), (dist, rv)
    assert k1 == 0.0 or boxed >= 1, boxed  # the box itself was taken, not only the fallback
