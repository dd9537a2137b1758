"""servod-vision hand-eye on recorded views, as a user re-runs it: views rendered through a
distorting camera mounted on the flange where the test says (the truth), at flange poses
the test chose; the transform found against that mount, and the pose sets that cannot
determine it refused with nothing written."""

import json
import math
import shutil
import subprocess

import cv2
import numpy as np
from common import SHIPPED_BOARD, SHIPPED_CONFIG, servod_bin, vision

from servod_py import ron
from servod_py.vision.board import Board
from servod_py.vision.camera import Camera
from servod_py.vision.handeye import inverse, plan, pose
from servod_py.vision.sim import Renderer

# The true mount ᶠT_c: 6 cm beside and 4 cm ahead of the flange, turned 3°.
TRUE_X = pose(cv2.Rodrigues(np.array([0.01, 0.05, -0.02]))[0], [0.06, 0.002, 0.04])
CAMERA = Camera(fx=812.0, fy=795.0, cx=331.0, cy=247.0, width=640, height=480, distortion=[-0.2, 0.05, 0.0005, -0.0004, 0.0])
# The flange looking down, 0.6 m above the board, which lies on the table facing it.
START = pose(cv2.Rodrigues(np.array([math.pi, 0.0, 0.0]))[0], [0.45, 0.05, 0.65])
BOARD_IN_BASE = START @ TRUE_X @ pose(np.eye(3), [0.0, 0.0, 0.6])


def record(tmp_path, flange_poses) -> tuple:
    """A hand-eye record (views.json and images) of the board seen at these flange poses."""
    d = tmp_path / "record"
    d.mkdir()
    board = Board.load(str(SHIPPED_BOARD))
    img, to_px = board.render(8.0)
    renderer = Renderer(img, to_px, CAMERA.size, lens=CAMERA)
    rows = []
    rng = np.random.default_rng(5)
    for i, f in enumerate(flange_poses):
        t = inverse(f @ TRUE_X) @ BOARD_IN_BASE  # board → camera
        h = CAMERA.k @ np.column_stack([t[:3, 0], t[:3, 1], t[:3, 3]])
        cv2.imwrite(str(d / f"v{i}.png"), renderer.render(h, blur_px=0.5, noise_grey=1.0, rng=rng))
        rows.append({"image": f"v{i}.png", "flange_in_base": f.tolist()})
    (d / "views.json").write_text(json.dumps({"views": rows}))
    cam = tmp_path / "camera.ron"
    CAMERA.save(str(cam))
    return d, cam


def hand_eye(tmp_path, d, cam, *extra):
    out = tmp_path / "hand-eye.ron"
    r = vision("hand-eye", "--target", str(SHIPPED_BOARD), "--camera", str(cam), "--recorded", str(d), "--out", str(out), *extra)
    return r, out


def test_recorded_views_give_back_the_mount_and_servod_ron_gets_it_with_its_comments(tmp_path):
    d, cam = record(tmp_path, [START] + [START @ m for m in plan(12, 0.3)])
    cfg = tmp_path / "servod.ron"
    shutil.copy(SHIPPED_CONFIG, cfg)
    original = cfg.read_text()
    r, out = hand_eye(tmp_path, d, cam, "--config", str(cfg))
    assert r.returncode == 0, r.stderr
    print(r.stdout)
    found = ron.loads(out.read_text())
    x = pose(cv2.Rodrigues(np.array(found["rotation"], dtype=np.float64))[0], found["translation"])
    err = inverse(x) @ TRUE_X
    mm, deg = 1e3 * np.linalg.norm(err[:3, 3]), math.degrees(np.linalg.norm(cv2.Rodrigues(err[:3, :3])[0]))
    print(f"{found['method']}: {mm:.3f} mm, {deg:.4f}° from the true mount")
    assert mm <= 1.0 and deg <= 0.2
    assert set(found["methods"]) | set(found["failed"]) == {"tsai", "park", "horaud", "andreff", "daniilidis"}
    # servod.ron: the transform, read back through servod; every comment kept.
    get = [servod_bin(), "config", "get", "--config", str(cfg), "robot.camera_in_flange"]
    got = json.loads(subprocess.run(get, capture_output=True, text=True, check=True).stdout)
    assert np.allclose(got["translation"], found["translation"]) and np.allclose(got["rotation"], found["rotation"])
    comments = [line.strip() for line in original.splitlines() if line.strip().startswith("//")]
    assert all(c in cfg.read_text() for c in comments)


def roll(a, shift=(0.0, 0.0, 0.0)):
    return pose(cv2.Rodrigues(np.array([0.0, 0.0, a]))[0], shift)


def test_pose_sets_that_cannot_determine_the_mount_are_refused_and_nothing_is_written(tmp_path):
    cfg = tmp_path / "servod.ron"
    shutil.copy(SHIPPED_CONFIG, cfg)
    original = cfg.read_text()
    cases = {
        # Turns about the view axis only: X's translation along it is unobservable.
        "one axis": ([START @ roll(a, (0.01 * a, 0.0, 0.0)) for a in (0.0, 0.2, -0.25, 0.35, -0.1)], "nearly one axis"),
        # Translations only: no rotation to solve for.
        "translations": ([START @ pose(np.eye(3), [0.02 * i, 0.01 * (i % 2), 0.0]) for i in range(5)], "turned less than"),
        "two poses": ([START, START @ plan(4, 0.3)[0]], "at least 3"),
    }
    for name, (poses, reason) in cases.items():
        sub = tmp_path / name.replace(" ", "-")
        sub.mkdir()
        d, cam = record(sub, poses)
        r, out = hand_eye(sub, d, cam, "--config", str(cfg))
        assert r.returncode == 2 and reason in r.stderr, (name, r.stderr)
        assert not out.exists() and cfg.read_text() == original, name
