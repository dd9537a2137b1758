"""Measurements on rendered images whose truth is the homography that drew them.

`servod-vision bench`: per-frame time of tracking against detection, on one rendered
sequence (the renderer's own time left out: every frame is drawn before the clock runs).

Timed on the same frames: servod-vision's tracker (the frames it tracked, and separately
the frames where it ran the full detector), servod-vision's detection (cv2.aruco and the
edge fit), cv2.aruco's detectMarkers alone, and AprilTag 3 through pupil-apriltags when it
is installed (requirements-test.txt), single-threaded.

`servod-vision accuracy`: every corner's error on boards warped by known homographies,
servod-vision's edge fit beside cv2.aruco's own refinement, under blur, noise, steep tilts
and point sampling.
"""

import json
import math
import time

import cv2
import numpy as np

from servod_py.vision.board import Board
from servod_py.vision.detect import Detector
from servod_py.vision.sim import Renderer, apply_homography, intrinsics, plane_homography
from servod_py.vision.track import TagTracker


def smooth_path(k: np.ndarray, n: int, fps: float = 25.0, jump_at: int | None = None) -> list[np.ndarray]:
    """Homographies of a camera moving smoothly 0.45-0.65 m in front of the board (turning
    up to 17° and rolling), `n` frames at `fps`; from frame `jump_at` on, 6 cm to the side
    (a jump no tracker can follow)."""
    out = []
    for i in range(n):
        t = i / fps
        r = cv2.Rodrigues(np.array([0.3 * np.sin(0.7 * t), 0.25 * np.cos(0.5 * t), 0.4 * t]))[0]
        offset = np.array([0.04 * np.sin(t), 0.03 * np.cos(1.3 * t), -0.55 - 0.1 * np.sin(0.4 * t)])
        if jump_at is not None and i >= jump_at:
            offset[0] += 0.06
        out.append(plane_homography(k, r, r @ offset, np.eye(4)))
    return out


def stats(ms: list[float]) -> dict:
    a = np.array(ms)
    return {"frames": len(a), "ms_p50": float(np.median(a)), "ms_p99": float(np.percentile(a, 99)), "ms_max": float(a.max())}


def timed(fn, frames) -> tuple[list[float], list]:
    ms, out = [], []
    for f in frames:
        t = time.perf_counter()
        out.append(fn(f))
        ms.append(1e3 * (time.perf_counter() - t))
    return ms, out


def run(board: Board, n: int, blur: float, noise: float) -> dict:
    cv2.setNumThreads(1)  # one core, as in the cell (servod has the other)
    k = intrinsics(800.0, 800.0, 0.0, 320.0, 240.0)
    img, to_px = board.render(8.0)
    renderer = Renderer(img, to_px, (640, 480))
    rng = np.random.default_rng(1)
    hs = smooth_path(k, n)
    frames = [renderer.render(h, blur_px=blur, noise_grey=noise, rng=rng) for h in hs]
    report: dict = {"frames": n, "size": "640x480", "tags": len(board.tags), "blur_px": blur, "noise_grey": noise}

    tracker = TagTracker(board)
    ms, out = timed(tracker.track, frames)
    tracked = [m for m, (_, _, detected) in zip(ms, out, strict=True) if not detected]
    detected = [m for m, (_, _, d) in zip(ms, out, strict=True) if d]
    err = []
    for (pts, _, _), h in zip(out, hs, strict=True):
        seen = ~np.isnan(pts[:, 0])
        err += list(np.hypot(*(pts[seen] - apply_homography(h, board.corners())[seen]).T))
    report["tracking"] = {**stats(tracked), "rms_px": float(np.sqrt(np.mean(np.square(err)))), "max_px": float(max(err))}
    report["tracker_full_detections"] = stats(detected)
    det = Detector(board)
    report["servod_vision_detect"] = stats(timed(det.detect, frames)[0])
    report["cv2_aruco_detect_markers"] = stats(timed(det.aruco.detectMarkers, frames)[0])
    try:
        import pupil_apriltags
    except ImportError:
        report["apriltag3"] = "pupil-apriltags is not installed"
    else:
        if board.family in ("tag36h11", "tag25h9", "tag16h5"):
            for decimate in (1.0, 2.0):
                a = pupil_apriltags.Detector(families=board.family, nthreads=1, quad_decimate=decimate, refine_edges=True)
                report[f"apriltag3_decimate_{decimate:g}"] = stats(timed(a.detect, frames)[0])
    return report


def main(args) -> None:
    print(json.dumps(run(Board.load(args.target), args.frames, args.blur, args.noise), indent=1))


def accuracy(args) -> None:
    """Boards warped by known homographies; every corner's error against the truth."""
    board = Board.load(args.target)
    img, to_px = board.render(8.0)
    w, h = 640, 480
    renderer = Renderer(img, to_px, (w, h))
    k = intrinsics(800.0, 800.0, 0.0, 320.0, 240.0)
    rng = np.random.default_rng(args.seed)
    ours, cv = Detector(board), Detector(board, refine_edges=False)
    # name: blur σ px, noise σ grey, the largest tilt (°), supersampling (1: point-sampled)
    conditions = {
        "sharp": (0.0, 0.0, 50, 4),
        "blur 0.5 px": (0.5, 0.0, 50, 4),
        "blur 1 px": (1.0, 0.0, 50, 4),
        "noise 2 grey": (0.0, 2.0, 50, 4),
        "blur 1 px + noise 2": (1.0, 2.0, 50, 4),
        "tilt 60 + blur 1.5 px + noise 3": (1.5, 3.0, 60, 4),
        "point-sampled": (0.0, 0.0, 50, 1),
        "point-sampled + noise 2": (0.0, 2.0, 50, 1),
    }
    report = {}
    per = max(1, args.images // len(conditions))
    for name, (blur, noise, max_tilt, supersample) in conditions.items():
        renderer.supersample = supersample
        e_ours: list = []
        e_cv: list = []
        wrong, missed, made = 0, 0, 0
        ms: dict = {id(ours): [], id(cv): []}
        while made < per:
            tilt, az, roll = math.radians(rng.uniform(0, max_tilt)), rng.uniform(0, 2 * math.pi), rng.uniform(-math.pi, math.pi)
            r_bc = (
                cv2.Rodrigues(np.array([math.cos(az), math.sin(az), 0.0]) * tilt)[0]
                @ cv2.Rodrigues(np.array([0.0, 0.0, roll]))[0]
            )
            p = r_bc @ np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), -rng.uniform(0.45, 0.9)])
            hom = plane_homography(k, r_bc, p, np.eye(4))
            truth = apply_homography(hom, board.corners())
            if not (np.all(truth > 8) and np.all(truth[:, 0] < w - 8) and np.all(truth[:, 1] < h - 8)):
                continue
            made += 1
            frame = renderer.render(hom, blur_px=blur, noise_grey=noise, rng=rng)
            for det, errs in ((ours, e_ours), (cv, e_cv)):
                t = time.perf_counter()
                pts, mask = det.detect(frame)
                ms[id(det)].append((time.perf_counter() - t) * 1e3)
                seen = [(mask >> i) & 1 for i in range(len(truth))]
                if det is ours:
                    missed += len(truth) - sum(seen)
                for i, s in enumerate(seen):
                    if s:
                        d = np.hypot(*(truth - pts[i]).T)
                        errs.append(float(d[i]))
                        if det is ours and int(np.argmin(d)) != i:
                            wrong += 1

        def stat(e, t):
            return {
                "rms_px": float(np.sqrt(np.mean(np.square(e)))),
                "max_px": float(np.max(e)),
                "corners": len(e),
                "detect_ms_p50": float(np.median(t)),
                "detect_ms_p99": float(np.percentile(t, 99)),
            }

        report[name] = {
            "images": made,
            "servod_vision": stat(e_ours, ms[id(ours)]),
            "cv2_aruco_subpix": stat(e_cv, ms[id(cv)]),
            "wrong_order": wrong,
            "missed_corners": missed,
        }
    print(json.dumps(report, indent=1))
