"""`servod-vision calibrate` and `views` (calibration.py does the work)."""

import json
import os
import time

import cv2
import numpy as np

from servod_py.vision.calibration import CalibrationBoard, CalibrationError, Limits, calibrate, view_poses
from servod_py.vision.camera import Camera
from servod_py.vision.errors import InputError
from servod_py.vision.servod_config import read_config, servod_config
from servod_py.vision.sim import Renderer
from servod_py.vision.sources import connect, list_images, open_source, read_grey


def cmd_views(args):
    """Views of a calibration board through a known camera (lens included): test input for
    calibrate, whose answer is then compared with the camera file used here."""
    board = CalibrationBoard(args.board)
    camera = Camera.load(args.camera)
    if not 1 <= args.count <= 500:
        raise InputError("--count must be in [1, 500]")
    img, to_px = board.render(args.px_per_mm)
    try:
        renderer = Renderer(img, to_px, camera.size, background=args.background, lens=camera)
    except ValueError as e:
        raise InputError(f"{args.camera}: {e}") from None
    rng = np.random.default_rng(args.seed)
    os.makedirs(args.out, exist_ok=True)
    for i, h in enumerate(view_poses(board, camera, args.count, rng)):
        frame = renderer.render(h, blur_px=args.blur, noise_grey=args.noise, rng=rng)
        path = os.path.join(args.out, f"view-{i + 1:03d}.png")
        if not cv2.imwrite(path, frame):
            raise InputError(f"{path}: cannot write")
    print(f"{args.out}: {args.count} views of {args.board} through {args.camera}")


def calibration_images(args, board):
    """(name, grey image) of every view: a directory's images, or frames grabbed live."""
    if args.images:
        return [(os.path.basename(p), read_grey(p)) for p in list_images(args.images)]
    node = connect()[1] if args.source.startswith("sim") else None
    source = open_source(args.source, board, args, node)
    out = []
    for i in range(args.views):
        _, img = source.grab()
        if img is None:
            break
        out.append((f"frame-{i + 1:03d}", img))
        time.sleep(args.interval)
    return out


def cmd_calibrate(args):
    if (args.images is None) == (args.source is None):
        raise InputError("calibrate: give --images DIR or --source SRC")
    board = CalibrationBoard(args.board)
    if args.config:
        read_config(args.config)  # a valid configuration, before any work
    images = calibration_images(args, board)
    if not images:
        raise InputError("no images")
    sizes = {(img.shape[1], img.shape[0]) for _, img in images}
    if len(sizes) != 1:
        raise InputError(f"the images are not all one size ({', '.join(f'{w}×{h}' for w, h in sorted(sizes))})")
    size = sizes.pop()
    if args.config:
        c = json.loads(servod_config("get", "--config", args.config, "camera"))
        if (c["width"], c["height"]) != size:
            raise InputError(
                f"{args.config}: its camera is {c['width']}×{c['height']} px but the images are {size[0]}×{size[1]} px"
            )
    views, rejected = [], []
    for name, img in images:
        v = board.detect(img, name)
        if isinstance(v, str):
            rejected.append((name, v))
        else:
            views.append(v)
    if not views:
        raise CalibrationError(f"no image shows the board {args.board} ({len(images)} images: {rejected[0][1]})")
    limits = Limits(min_views=args.min_views, min_coverage=args.min_coverage, max_rms_px=args.max_rms)
    cam, report = calibrate(views, rejected, size, args.distortion, limits)
    cam.path, cam.report = args.out, {"board": args.board, "model": args.distortion, **report}
    source = os.path.abspath(args.images) if args.images else args.source
    cam.save(args.out, comment=f"servod-vision calibrate, {time.strftime('%Y-%m-%d %H:%M:%S')}: {source}")
    print(
        f"{args.out}: fx {cam.fx:.3f} fy {cam.fy:.3f} cx {cam.cx:.3f} cy {cam.cy:.3f} px, "
        f"k1 k2 p1 p2 k3 = {' '.join(f'{v:.5g}' for v in cam.distortion)}; reprojection RMS {report['rms_px']:.4f} px "
        f"over {len(report['views'])} views ({len(report['rejected'])} rejected), coverage {100 * report['coverage']:.0f} %"
    )
    for r in report["rejected"]:
        print(f"  rejected {r['image']}: {r['reason']}")
    if args.config:
        servod_config("set", "--config", args.config, "--", "camera", json.dumps(cam.servod_section()))
        print(f"{args.config}: camera section written (previous file kept as {args.config}.bak)")
