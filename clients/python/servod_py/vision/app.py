#!/usr/bin/env python3
"""servod-vision: camera images -> detected fiducial corners -> servod's FeatureFrames.

  board    render the printable board of a target file
  detect   every image of a directory -> servod's replay CSV
  run      live: publish FeatureFrames from a camera, a video, images or the simulated cell
  teach    detect in the current image and write the desired points into servod.ron
  calibrate  intrinsics and lens distortion from views of a calibration board -> a camera file
             (and servod.ron's camera section, through servod)
  hand-eye the camera's pose on the flange: the arm moved through servod's Franka bridge to
           poses around the target, a view at each (or a recorded set) -> a hand-eye file
           (and servod.ron's robot.camera_in_flange, through servod)
  views    render views of a calibration board through a known camera (to test calibrate)
  accuracy detection error against the ground truth of warped boards (a report, JSON)
  bench    per-frame time of tracking and of detection (cv2.aruco, AprilTag 3) on one sequence

With --camera FILE (a camera file that calibrate wrote), every point is undistorted before
it is published or written: servod gets the ideal pinhole image of the file's intrinsics.

Exit codes: 0 success, 2 bad input (the message says what), 1 a run that ended in error.
"""

import argparse
import csv
import json
import math
import os
import queue
import signal
import sys
import threading
import time

import cv2
import numpy as np

from servod_py.bus import frame_notifier, latest_value_service
from servod_py.messages import now_ns
from servod_py.vision import bench, calibrate_cmd, hand_eye_cmd
from servod_py.vision.board import Board, BoardError
from servod_py.vision.calibration import CalibrationBoard, CalibrationError, Limits
from servod_py.vision.camera import Camera, CameraError
from servod_py.vision.detect import BOARD_FIT_MAX_PX, Detector
from servod_py.vision.errors import InputError
from servod_py.vision.handeye import HandEyeError
from servod_py.vision.marks import MarkTarget, MarkTracker
from servod_py.vision.servod_config import check_count, read_config, servod_config
from servod_py.vision.sources import SIM_LATENCY_MS, connect, list_images, open_source, read_grey
from servod_py.vision.track import TagTracker


def load_camera(args):
    """The camera file of --camera, or None; named on stderr (the tracker's log)."""
    if not getattr(args, "camera", None):
        return None
    cam = Camera.load(args.camera)
    lens = "undistorting (k1 k2 p1 p2 k3 = " + " ".join(f"{v:g}" for v in cam.distortion) + ")"
    print(
        f"servod-vision: camera file {os.path.abspath(args.camera)} ({cam.width}×{cam.height}, "
        f"fx {cam.fx:.2f} fy {cam.fy:.2f}), {lens if cam.has_distortion else 'no distortion'}",
        file=sys.stderr,
        flush=True,
    )
    return cam


def check_image(camera, img, what):
    if camera is not None:
        camera.check_size(img.shape[1], img.shape[0], what)


def load_target(path):
    """A fiducial board (tags) or a mark target, by what the file holds."""
    return MarkTarget.load(path) if MarkTarget.is_marks_file(path) else Board.load(path)


def tracker_for(target, camera):
    return MarkTracker(target, camera=camera) if isinstance(target, MarkTarget) else TagTracker(target, camera=camera)


# --- subcommands -------------------------------------------------------------------


def cmd_board(args):
    if (args.target is None) == (args.calibration is None):
        raise InputError("board: give --target FILE (a fiducial target) or --calibration SPEC (a calibration board)")
    if args.calibration:
        img, _ = CalibrationBoard(args.calibration).render(args.px_per_mm)
        what = "one square's side"
    else:
        target = load_target(args.target)
        img, _ = target.render(args.px_per_mm)
        what = "one mark's diameter" if isinstance(target, MarkTarget) else "one tag's side"
    if not cv2.imwrite(args.out, img):
        raise InputError(f"{args.out}: cannot write")
    print(
        f"{args.out}: {img.shape[1]}×{img.shape[0]} px at {args.px_per_mm} px/mm "
        f"({img.shape[1] / args.px_per_mm:.1f} × {img.shape[0] / args.px_per_mm:.1f} mm); print at 100 % and check {what}"
    )


def cmd_detect(args):
    board = load_target(args.target)
    paths = list_images(args.images)
    camera = load_camera(args)
    if isinstance(board, MarkTarget) and args.no_track:
        raise InputError("--no-track: marks are found by tracking from their seeds")
    tracker = None if args.no_track else tracker_for(board, camera)
    det = None if isinstance(board, MarkTarget) else Detector(board, camera=camera)
    if not (math.isfinite(args.fps) and args.fps > 0):
        raise InputError("--fps must be positive")
    rows, times = [], []
    for k, p in enumerate(paths):
        img = read_grey(p)
        check_image(camera, img, p)
        t = time.perf_counter()
        if tracker is not None:
            pts = tracker.track(img)[0]
        elif det is not None:
            pts = det.detect(img)[0]
        times.append(1e3 * (time.perf_counter() - t))
        stamp = 1_000_000_000 + round(k * 1e9 / args.fps)
        rows.append([str(k + 1), str(stamp)] + ["nan" if math.isnan(v) else repr(float(v)) for v in pts.ravel()])
    header = ["seq", "stamp_ns"] + [f"{c}{i}" for i in range(board.point_count) for c in "uv"]
    with open(args.frames_out, "w", encoding="utf-8", newline="") as f:
        out = csv.writer(f, lineterminator="\n")
        out.writerow(header)
        out.writerows(rows)
    seen = sum(1 for r in rows if "nan" not in r)
    print(f"{args.frames_out}: {len(rows)} frames, {seen} with every point seen")
    if tracker is None:
        how = "detected in every frame"
    elif isinstance(tracker, MarkTracker):
        how = f"marks tracked, {tracker.losses} losses"
        if tracker.correct_perspective and tracker.geometry_disagreed:
            print(
                f"{tracker.geometry_disagreed} frames left uncorrected for perspective: the marks' image areas "
                f"disagree with {board.path}'s radii and spacing"
            )
    else:
        how = f"tracked, {tracker.counts.detections} full detections"
    refused = tracker.counts.board_fit_refused if isinstance(tracker, TagTracker) else getattr(det, "board_fit_refused", 0)
    if refused:
        print(
            f"{refused} frames kept each tag's own corners: one homography of {board.path}'s layout "
            f"does not explain them within {BOARD_FIT_MAX_PX} px (a bent board, or a layout that is not the printed one)"
        )
    print(f"per frame ({how}): {np.median(times):.2f} ms p50, {np.percentile(times, 99):.2f} ms p99, {max(times):.2f} ms max")


def latency_ms(args, source) -> float:
    """The capture -> publication latency to model: --latency-ms, else the sim's, else none."""
    if args.latency_ms is not None:
        if not (math.isfinite(args.latency_ms) and 0.0 <= args.latency_ms <= 1000.0):
            raise InputError("--latency-ms must be in [0, 1000]")
        return float(args.latency_ms)
    return float(getattr(source, "latency_ms", 0.0))


class Publication:
    """Publishes each frame `latency_ns` after its capture, as a camera delivers it: a
    thread holds the frames while the next ones are grabbed and detected, so the latency
    does not lower the rate. With no latency, frames go out at once."""

    def __init__(self, publisher, arrived, latency_ns: int) -> None:
        self.publisher, self.arrived, self.latency_ns = publisher, arrived, latency_ns
        #: Per frame sent, capture -> publication, ms (the source's and the modelled latency in).
        self.capture_to_publish_ms: list[float] = []
        self.queue: queue.Queue = queue.Queue()
        self.thread = None
        if latency_ns > 0:
            self.thread = threading.Thread(target=self._hold_and_send, name="publication", daemon=True)
            self.thread.start()

    def submit(self, f) -> None:
        if self.thread is None:
            self._send(f)
        else:
            self.queue.put(f)

    def close(self) -> None:
        """Sends what is held (each at its time), then stops."""
        if self.thread is not None:
            self.queue.put(None)
            self.thread.join()

    def _hold_and_send(self) -> None:
        # Frames come in capture order and the latency is one constant: first in, first due.
        while (f := self.queue.get()) is not None:
            due = f.capture_stamp_ns + self.latency_ns
            while (wait := due - now_ns()) > 0:
                time.sleep(wait * 1e-9)
            self._send(f)

    def _send(self, f) -> None:
        f.publish_stamp_ns = now_ns()
        self.publisher.loan_uninit().write_payload(f).send()
        self.arrived.notify()
        self.capture_to_publish_ms.append((f.publish_stamp_ns - f.capture_stamp_ns) * 1e-6)


def cmd_run(args):
    from servod_py.messages import FeatureFrame

    board = load_target(args.target)
    count, frames_service = read_config(args.config)
    check_count(board, count, args.config)
    camera = load_camera(args)
    _, node = connect()
    source = open_source(args.source, board, args, node)
    tracker = tracker_for(board, camera)
    n = board.point_count
    publisher = latest_value_service(node, frames_service, FeatureFrame).publisher_builder().create()
    arrived = frame_notifier(node, frames_service)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    period = 1.0 / args.fps if args.fps else 0.0
    publication = Publication(publisher, arrived, round(1e6 * latency_ms(args, source)))
    seq, t0, last_print = 0, time.monotonic(), time.monotonic()
    det_ms, tags_seen, frames_since = [], 0, 0
    # Per frame: capture -> image in hand (a sim source's rendering), and image in hand ->
    # handed to the bus (tracking and packing: what servod-vision adds to a camera's latency).
    source_ms, processing_ms = [], []
    try:
        while not stop and (args.duration is None or time.monotonic() - t0 < args.duration):
            started = time.monotonic()
            stamp, img = source.grab()
            if img is None:
                break
            in_hand = now_ns()
            source_ms.append((in_hand - stamp) * 1e-6)
            check_image(camera, img, f"the image from {args.source}")
            t = time.perf_counter()
            pts, mask, _ = tracker.track(img)
            det_ms.append((time.perf_counter() - t) * 1e3)
            seq += 1
            f = FeatureFrame(seq=seq, point_count=n, valid_mask=mask)
            f.capture_stamp_ns = stamp
            for i in range(n):
                if (mask >> i) & 1:  # a corner not seen stays (0, 0) with its bit clear: never a guess
                    f.points[i][0], f.points[i][1] = float(pts[i, 0]), float(pts[i, 1])
            publication.submit(f)
            processing_ms.append((now_ns() - in_hand) * 1e-6)
            tags_seen += bin(mask).count("1")
            frames_since += 1
            if time.monotonic() - last_print >= 1.0 and not args.quiet:
                dt = time.monotonic() - last_print
                seen = f"{tags_seen / max(frames_since, 1):.1f}/{n} points"
                extra = (
                    f"{tracker.losses} losses"
                    if isinstance(tracker, MarkTracker)
                    else f"{tracker.counts.detections} full detections"
                )
                print(
                    f"servod-vision: {frames_since / dt:5.1f} fps, {seen}, "
                    f"tracking {np.median(det_ms[-frames_since:]):.1f} ms, {extra}",
                    file=sys.stderr,
                    flush=True,
                )
                last_print, tags_seen, frames_since = time.monotonic(), 0, 0
            if period:
                time.sleep(max(0.0, period - (time.monotonic() - started)))
    finally:
        publication.close()
    if det_ms:
        summary: dict[str, float | int] = {"frames": seq, "latency_ms": publication.latency_ns * 1e-6}
        for name, v in (
            ("detection_ms", det_ms),
            ("source_ms", source_ms),
            ("processing_ms", processing_ms),
            ("capture_to_publish_ms", publication.capture_to_publish_ms),
        ):
            if v:
                summary[f"{name}_p50"] = float(np.median(v))
                summary[f"{name}_p99"] = float(np.percentile(v, 99))
        print(json.dumps(summary), flush=True)


def cmd_teach(args):
    board = load_target(args.target)
    read_config(args.config)  # a valid configuration, before anything is grabbed
    node = None
    if args.source.startswith("sim"):
        _, node = connect()
    camera = load_camera(args)
    source = open_source(args.source, board, args, node)
    _, img = source.grab()
    if img is None:
        raise InputError(f"{args.source}: no image")
    check_image(camera, img, f"the image from {args.source}")
    n = board.point_count
    if isinstance(board, MarkTarget):
        # The marks at their seeds (picked in this view): the centroids, in the seeds' order.
        pts, mask, _ = MarkTracker(board, camera=camera).track(img)
        if mask != (1 << n) - 1:
            missing = [i for i in range(n) if not (mask >> i) & 1]
            raise InputError(f"marks {missing} are not found at their seeds: nothing written")
    else:
        pts, mask = Detector(board, camera=camera).detect(img)
        if mask != (1 << n) - 1:
            missing = [tid for k, (tid, _, _, _) in enumerate(board.tags) if (mask >> (4 * k)) & 0xF != 0xF]
            raise InputError(f"not every tag is seen (missing ids {missing}): nothing written")
    # servod validates the new goal and writes the file (the previous one kept as .bak).
    servod_config("set", "--config", args.config, "--", "target.desired", json.dumps(pts.tolist()))
    print(f"{args.config}: {n} desired points taught (previous file kept as {args.config}.bak)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="servod-vision", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("board", help="render the printable board")
    b.add_argument("--target", help="a fiducial target file")
    b.add_argument("--calibration", metavar="SPEC", help="a calibration board (charuco:…, chess:…, circles:…)")
    b.add_argument("--out", required=True)
    b.add_argument("--px-per-mm", type=float, default=10.0)
    d = sub.add_parser("detect", help="images -> servod replay CSV")
    d.add_argument("--target", required=True)
    d.add_argument("--images", required=True)
    d.add_argument("--frames-out", required=True)
    d.add_argument("--fps", type=float, default=25.0)
    d.add_argument("--camera", help="camera file: undistort the points")
    d.add_argument("--no-track", action="store_true", help="detect every image afresh instead of tracking through them")

    def sim_options(r):
        r.add_argument(
            "--sim", help="sim description (JSON: camera, distortion, board_to_world, blur_px, noise_grey, latency_ms)"
        )
        r.add_argument("--state", default="robot/state", help="RobotState service (sim source)")
        r.add_argument("--occlude", action="append", metavar="TAG:START_S:DURATION_S", help="sim: hide a tag")

    for name in ("run", "teach"):
        r = sub.add_parser(name, help="publish FeatureFrames" if name == "run" else "write the desired points")
        r.add_argument("--target", required=True)
        r.add_argument("--config", required=True)
        r.add_argument("--source", required=True, help="v4l2:N | video:FILE | images:DIR | sim")
        r.add_argument("--camera", help="camera file: undistort the points")
        sim_options(r)
        if name == "run":
            r.add_argument("--fps", type=float, default=25.0, help="frame rate cap (0: as fast as the source)")
            r.add_argument("--duration", type=float, help="stop after this many seconds")
            r.add_argument(
                "--latency-ms",
                type=float,
                help=f"hold each frame until this long after its capture before publishing (a camera's "
                f"latency; default: the sim description's latency_ms, {SIM_LATENCY_MS:g} if it has none; 0 for real sources)",
            )
            r.add_argument("--quiet", action="store_true")
    c = sub.add_parser("calibrate", help="camera intrinsics and distortion from board views -> a camera file")
    c.add_argument(
        "--board", required=True, metavar="SPEC", help="charuco:CxR:SQ_MM:MK_MM[:FAMILY] | chess:CxR:SQ_MM | circles:CxR:MM"
    )
    c.add_argument("--images", help="a directory of views")
    c.add_argument("--source", help="grab the views live: v4l2:N | video:FILE | sim")
    c.add_argument("--views", type=int, default=20, help="live: views to grab")
    c.add_argument("--interval", type=float, default=1.0, help="live: seconds between views (move the board)")
    c.add_argument("--out", required=True, help="the camera file to write (RON)")
    c.add_argument("--config", help="also write servod.ron's camera section (through servod)")
    c.add_argument("--distortion", default="k1k2p1p2", help="model: k1k2p1p2 (default) | k1k2p1p2k3 | k1k2 | none")
    c.add_argument("--min-views", type=int, default=Limits.min_views, help="distinct board poses needed")
    c.add_argument("--min-coverage", type=float, default=Limits.min_coverage, help="fraction of the image's 8×6 cells")
    c.add_argument("--max-rms", type=float, default=Limits.max_rms_px, help="refuse above this reprojection RMS, px")
    sim_options(c)
    e = sub.add_parser("hand-eye", help="the camera's pose on the flange (robot.camera_in_flange) through the Franka bridge")
    e.add_argument("--target", required=True, help="the target's board file (its corners' positions are known)")
    e.add_argument("--camera", required=True, help="the calibrated camera file")
    e.add_argument("--out", required=True, help="the hand-eye file to write (RON)")
    e.add_argument("--config", help="also write servod.ron's robot.camera_in_flange (through servod)")
    e.add_argument("--source", help="live: v4l2:N | sim (the arm is moved through the bridge)")
    e.add_argument("--recorded", metavar="DIR", help="solve from a recorded set (views.json and its images) instead")
    e.add_argument("--record", metavar="DIR", help="live: keep the views and flange poses here")
    e.add_argument("--commands", default="robot/command", help="the bridge's command service")
    e.add_argument("--flange", default="robot/flange", help="the bridge's flange service (servod-franka bridge --flange)")
    e.add_argument("--poses", type=int, default=13, help="views, the start pose included")
    e.add_argument("--tilt-deg", type=float, default=15.0, help="how far the flange turns about the target")
    e.add_argument("--roll-deg", type=float, default=20.0, help="how far it rolls about its view axis")
    e.add_argument("--max-rms", type=float, default=1.0, help="refuse a result predicting the views worse than this, px")
    sim_options(e)
    v = sub.add_parser("views", help="render calibration-board views through a known camera (PNG)")
    v.add_argument("--board", required=True, metavar="SPEC")
    v.add_argument("--camera", required=True, help="the true camera (a camera file, distortion included)")
    v.add_argument("--count", type=int, default=20)
    v.add_argument("--out", required=True, help="directory")
    v.add_argument("--seed", type=int, default=1)
    v.add_argument("--blur", type=float, default=0.5, help="Gaussian blur σ, px")
    v.add_argument("--noise", type=float, default=1.0, help="grey-level noise σ")
    v.add_argument("--background", type=int, default=110)
    v.add_argument("--px-per-mm", type=float, default=10.0, help="the board image rendered from")
    bb = sub.add_parser("bench", help="per-frame time: tracking, detection, cv2.aruco, AprilTag 3 (JSON)")
    bb.add_argument("--target", required=True)
    bb.add_argument("--frames", type=int, default=300)
    bb.add_argument("--blur", type=float, default=0.5)
    bb.add_argument("--noise", type=float, default=1.0)
    a = sub.add_parser("accuracy", help="detection error against warped boards' ground truth (JSON)")
    a.add_argument("--target", required=True)
    a.add_argument("--images", type=int, default=250)
    a.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    try:
        commands = {
            "board": cmd_board,
            "detect": cmd_detect,
            "run": cmd_run,
            "teach": cmd_teach,
            "calibrate": calibrate_cmd.cmd_calibrate,
            "views": calibrate_cmd.cmd_views,
            "accuracy": bench.accuracy,
            "bench": bench.main,
            "hand-eye": hand_eye_cmd.cmd_hand_eye,
        }
        commands[args.cmd](args)
    except (InputError, BoardError, CameraError, CalibrationError, HandEyeError) as e:
        print(f"servod-vision: {e}", file=sys.stderr)
        return 2
    except RuntimeError as e:  # a run that ended in error (the arm did not reach a pose)
        print(f"servod-vision: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
