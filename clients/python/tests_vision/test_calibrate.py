"""servod-vision calibrate as a user runs it: boards rendered through cameras whose
intrinsics and lens the test chose (the truth), a real camera's images from ViSP's data
set checked on a view the calibration did not see, and the refusals."""

import json
import shutil
import subprocess

import cv2
import numpy as np
import pytest
from common import SHIPPED_BOARD, SHIPPED_CONFIG, VISP, servod_bin, vision

from servod_py.vision.camera import Camera

CHARUCO = "charuco:12x9:20:10"

# Three cameras across what the tool must handle: f 600-900 px, the principal point off
# the centre, barrel to pincushion distortion with k2, p1, p2 all non-zero.
CAMERAS = {
    "wide barrel": (620.0, 612.0, 334.5, 231.0, [-0.35, 0.15, 0.0015, -0.001, 0.0]),
    "webcam": (812.5, 806.25, 331.7, 236.4, [-0.12, 0.06, -0.0008, 0.0012, 0.0]),
    "pincushion": (890.0, 884.0, 305.2, 251.8, [0.1, -0.05, 0.001, 0.0007, 0.0]),
}


def true_camera(tmp_path, name) -> str:
    fx, fy, cx, cy, d = CAMERAS[name]
    path = tmp_path / "truth.ron"
    Camera(fx=fx, fy=fy, cx=cx, cy=cy, width=640, height=480, distortion=d).save(str(path), comment=name)
    return str(path)


def render_views(tmp_path, board, truth, count):
    """`servod-vision views` of `board` through the camera file `truth`: their directory."""
    views = tmp_path / "views"
    r = vision("views", "--board", board, "--camera", truth, "--count", str(count), "--out", str(views))
    assert r.returncode == 0, r.stderr
    return views


def calibrated(tmp_path, board, truth, count, *extra) -> tuple[Camera, Camera]:
    views = render_views(tmp_path, board, truth, count)
    out = tmp_path / "camera.ron"
    r = vision("calibrate", "--board", board, "--images", str(views), "--out", str(out), *extra)
    assert r.returncode == 0, r.stderr
    print(r.stdout)
    return Camera.load(truth), Camera.load(str(out))


def errors(t: Camera, e: Camera) -> dict:
    return {
        "fx %": 100 * abs(e.fx / t.fx - 1),
        "fy %": 100 * abs(e.fy / t.fy - 1),
        "cx px": abs(e.cx - t.cx),
        "cy px": abs(e.cy - t.cy),
        "lens px": t.lens_difference(e),
        "rms px": e.report["rms_px"],
    }


@pytest.mark.parametrize("name", CAMERAS)
def test_charuco_views_give_back_the_camera_that_rendered_them(tmp_path, name):
    truth, est = calibrated(tmp_path, CHARUCO, true_camera(tmp_path, name), 30)
    err = errors(truth, est)
    print(name, {k: round(v, 4) for k, v in err.items()})
    assert err["fx %"] <= 0.2 and err["fy %"] <= 0.2, err
    assert err["cx px"] <= 0.5 and err["cy px"] <= 0.5, err
    assert err["lens px"] <= 0.1, err
    assert err["rms px"] <= 0.1, err
    # The report: every view accounted for, the undistortion exact where OpenCV's default is not.
    assert len(est.report["views"]) + len(est.report["rejected"]) == 30
    assert est.report["undistortion_residual_px"] < 1e-5


@pytest.mark.parametrize("board", ["chess:9x6:25", "circles:7x6:30"])
def test_a_chessboard_and_a_circle_grid_calibrate_too(tmp_path, board):
    truth, est = calibrated(tmp_path, board, true_camera(tmp_path, "webcam"), 20)
    err = errors(truth, est)
    print(board, {k: round(v, 4) for k, v in err.items()})
    # A whole board must be in view, so the image's corners are reached less well than
    # with a ChArUco board: the same focal bound, twice the principal point's.
    assert err["fx %"] <= 0.2 and err["fy %"] <= 0.2, err
    assert err["cx px"] <= 1.0 and err["cy px"] <= 1.0, err
    assert err["lens px"] <= 0.2 and err["rms px"] <= 0.1, err


GRID36 = [VISP / f"calibration/grid36-0{i}.pgm" for i in range(1, 5)]
# ViSP's grid2d: 6×6 dots 30 mm apart (1350 xfig units at 450 per cm); the spacing only
# scales the board's poses, not the intrinsics.
CIRCLES36 = "circles:6x6:30"


def test_a_real_cameras_circle_grid_calibrates_and_predicts_a_view_it_did_not_see(tmp_path):
    assert all(p.exists() for p in GRID36), "Debian's visp-images-data is not installed"
    images = tmp_path / "all"
    images.mkdir()
    for p in GRID36:
        shutil.copy(p, images)
    r = vision("calibrate", "--board", CIRCLES36, "--images", str(images), "--out", str(tmp_path / "grid36.ron"))
    assert r.returncode == 0, r.stderr
    print(r.stdout)
    cam = Camera.load(str(tmp_path / "grid36.ron"))
    assert cam.report["rms_px"] < 0.5 and len(cam.report["views"]) == 4
    # Leave one out: calibrated on three images, the fourth's dots found by OpenCV here are
    # predicted by the board's pose (solvePnP) through the calibrated camera.
    obj = np.array([(30e-3 * c, 30e-3 * r, 0.0) for r in range(6) for c in range(6)])
    for held in GRID36:
        three = tmp_path / f"without-{held.stem}"
        three.mkdir()
        for p in GRID36:
            if p != held:
                shutil.copy(p, three)
        out = tmp_path / f"without-{held.stem}.ron"
        r = vision("calibrate", "--board", CIRCLES36, "--images", str(three), "--out", str(out))
        assert r.returncode == 0, r.stderr
        c = Camera.load(str(out))
        grey = cv2.imread(str(held), cv2.IMREAD_GRAYSCALE)
        ok, centres = cv2.findCirclesGrid(grey, (6, 6), flags=cv2.CALIB_CB_SYMMETRIC_GRID)
        assert ok
        seen = centres.reshape(-1, 2).astype(np.float64)
        ok, rvec, tvec = cv2.solvePnP(obj, seen, c.k, c.distortion)
        assert ok
        predicted = cv2.projectPoints(obj, rvec, tvec, c.k, c.distortion)[0].reshape(-1, 2)
        rms = float(np.sqrt(np.mean(np.sum((predicted - seen) ** 2, axis=1))))
        print(f"{held.name} held out: fx {c.fx:.1f} fy {c.fy:.1f}, its dots predicted to {rms:.3f} px RMS")
        assert rms < 1.0


def write_noise_images(d, n=6, size=(640, 480)):
    d.mkdir()
    rng = np.random.default_rng(1)
    for i in range(n):
        cv2.imwrite(str(d / f"x{i}.png"), rng.integers(0, 255, (size[1], size[0]), dtype=np.uint8))


def test_images_without_a_board_or_of_one_pose_are_refused_and_nothing_is_written(tmp_path):
    write_noise_images(tmp_path / "noise")
    out = tmp_path / "camera.ron"
    r = vision("calibrate", "--board", CHARUCO, "--images", str(tmp_path / "noise"), "--out", str(out))
    assert r.returncode == 2 and "no image shows the board" in r.stderr, r.stderr
    assert not out.exists()
    # One view copied six times: one pose, whatever the number of files.
    views = render_views(tmp_path, CHARUCO, true_camera(tmp_path, "webcam"), 1)
    for i in range(5):
        shutil.copy(views / "view-001.png", views / f"copy-{i}.png")
    r = vision("calibrate", "--board", CHARUCO, "--images", str(views), "--out", str(out))
    assert r.returncode == 2 and "1 distinct pose" in r.stderr, r.stderr
    assert not out.exists()
    for spec in ("charuco:12x9:20", "chess:1x6:25", "hexagons:5x5:10", "charuco:12x9:20:25"):
        r = vision("calibrate", "--board", spec, "--images", str(views), "--out", str(out))
        assert r.returncode == 2 and "--board" in r.stderr, (spec, r.stderr)


def servod_config(path, key) -> dict:
    r = subprocess.run([servod_bin(), "config", "get", "--config", str(path), key], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_the_camera_goes_into_servod_ron_through_servod_keeping_the_comments_and_a_wrong_size_is_refused(tmp_path):
    cfg = tmp_path / "servod.ron"
    shutil.copy(SHIPPED_CONFIG, cfg)
    original = cfg.read_text()
    comments = [line.strip() for line in original.splitlines() if line.strip().startswith("//")]
    views = render_views(tmp_path, CHARUCO, true_camera(tmp_path, "webcam"), 18)
    out = tmp_path / "camera.ron"
    r = vision("calibrate", "--board", CHARUCO, "--images", str(views), "--out", str(out), "--config", str(cfg))
    assert r.returncode == 0, r.stderr
    cam, written = Camera.load(str(out)), servod_config(cfg, "camera")
    assert written == cam.servod_section()
    assert abs(written["fx"] - 812.5) < 1.0, "the shipped file's fx (800) was not replaced by the calibrated one"
    text = cfg.read_text()
    assert all(c in text for c in comments), "a comment of servod.ron was lost"
    assert (tmp_path / "servod.ron.bak").read_text() == original
    # A camera section of another size: refused before anything is computed or written.
    cfg.write_text(original.replace("width: 640, height: 480", "width: 1280, height: 720"))
    before = cfg.read_text()
    out.unlink()
    r = vision("calibrate", "--board", CHARUCO, "--images", str(views), "--out", str(out), "--config", str(cfg))
    assert r.returncode == 2 and "1280×720" in r.stderr, r.stderr
    assert cfg.read_text() == before and not out.exists()


def test_a_camera_file_that_disagrees_with_the_images_size_is_refused(tmp_path):
    write_noise_images(tmp_path / "imgs", n=2, size=(320, 240))
    cam = tmp_path / "camera.ron"
    Camera(fx=800.0, fy=800.0, cx=320.0, cy=240.0, width=640, height=480, distortion=[-0.2, 0, 0, 0, 0]).save(str(cam))
    frames = tmp_path / "frames.csv"
    r = vision(
        "detect",
        "--target",
        str(SHIPPED_BOARD),
        "--images",
        str(tmp_path / "imgs"),
        "--frames-out",
        str(frames),
        "--camera",
        str(cam),
    )
    assert r.returncode == 2 and "calibrated at 640×480" in r.stderr and "320×240" in r.stderr, r.stderr
    assert not frames.exists()


def test_views_grabbed_live_from_a_source_calibrate_as_a_directory_does(tmp_path):
    truth = true_camera(tmp_path, "webcam")
    views = render_views(tmp_path, CHARUCO, truth, 20)
    out = tmp_path / "live.ron"
    r = vision(
        "calibrate", "--board", CHARUCO, "--source", f"images:{views}", "--views", "20", "--interval", "0", "--out", str(out)
    )
    assert r.returncode == 0, r.stderr
    live, t = Camera.load(str(out)), Camera.load(truth)
    assert [v["image"] for v in live.report["views"]][:2] == ["frame-001", "frame-002"]
    err = errors(t, live)
    assert err["fx %"] <= 0.2 and err["cx px"] <= 0.5 and err["cy px"] <= 0.5 and err["lens px"] <= 0.15, err
