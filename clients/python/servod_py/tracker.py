#!/usr/bin/env python3
"""A Python tracker for servod, on the official iceoryx2 Python package.

It simulates a camera looking at a planar square target: it renders the four corners,
publishes them as `FeatureFrame`s on servod's frame service, reads servod's
`VelocityCommand`s and moves its camera accordingly (the screw integrated in the camera
frame), so servod's commands answer its frames. `--write-config` writes a servod
configuration whose desired image is this script's desired view.
"""

import argparse
import json
import math
import time

from servod_py.bus import frame_notifier, ipc_node, latest_value_service
from servod_py.messages import STATUS_NAMES, FeatureFrame, VelocityCommand, now_ns
from servod_py.rigid import rotation_vector_matrix

FX, FY, CX, CY = 800.0, 800.0, 320.0, 240.0
TARGET = [(-0.1, -0.1, 0.0), (0.1, -0.1, 0.0), (0.1, 0.1, 0.0), (-0.1, 0.1, 0.0)]


def mat_mul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def rodrigues(w):
    """exp([w]x) for a rotation vector w, as nested lists."""
    return rotation_vector_matrix(w).tolist()


class Camera:
    """Pose camera -> world: rotation r (columns = camera axes) and centre p."""

    def __init__(self, r, p):
        self.r, self.p = r, list(p)

    def project(self, x):
        d = [x[i] - self.p[i] for i in range(3)]
        c = [sum(self.r[k][i] * d[k] for k in range(3)) for i in range(3)]  # R^T d
        if c[2] <= 1e-9:
            return None
        return (FX * c[0] / c[2] + CX, FY * c[1] / c[2] + CY)

    def move(self, screw, dt):
        """Body-frame screw [v, w] held for dt (first-order on the translation)."""
        v, w = screw[:3], screw[3:]
        world_v = [sum(self.r[i][k] * v[k] for k in range(3)) for i in range(3)]
        self.p = [self.p[i] + world_v[i] * dt for i in range(3)]
        self.r = mat_mul(self.r, rodrigues([x * dt for x in w]))


def facing(distance, roll_deg=0.0, offset=(0.0, 0.0)):
    """A camera `distance` in front of the target (on -z), optical axis +z, rolled."""
    r = rodrigues([0.0, 0.0, math.radians(roll_deg)])
    return Camera(r, (offset[0], offset[1], -distance))


def write_config(path, frames, commands, status):
    desired = facing(0.5)
    pts = ", ".join(f"({u!r}, {v!r})" for u, v in (desired.project(x) for x in TARGET))
    text = f"""// written by servod_tracker.py
(
    camera: (fx: {FX}, fy: {FY}, skew: 0.0, cx: {CX}, cy: {CY}, width: 640, height: 480),
    target: (desired: [{pts}], reference_point: 0, plane_points: None, d_star: 0.5, normal_star: None),
    law: (gain: Constant(1.0), visibility: None, converged_tolerance: 1e-3),
    safety: (frame_timeout_ms: 200.0, stop_time_ms: 200.0, max_linear: 0.25, max_angular: 0.8,
             max_linear_accel: None, max_angular_accel: None),
    run: (rate_hz: 500.0, cpu: None, fifo_priority: None, lock_memory: false),
    services: (frames: "{frames}", commands: "{commands}", status: "{status}"),
)
"""
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)


def service(node, name, payload):
    return latest_value_service(node, name, payload)


def pixel_error(cam):
    desired = facing(0.5)
    return max(math.dist(cam.project(x), desired.project(x)) for x in TARGET)


def run(args):
    node = ipc_node()
    frames = service(node, args.frames, FeatureFrame).publisher_builder().create()
    arrived = frame_notifier(node, args.frames)
    commands = service(node, args.commands, VelocityCommand).subscriber_builder().buffer_size(1).create()
    cam = facing(0.65, roll_deg=20.0, offset=(0.03, -0.02))
    initial = pixel_error(cam)
    seq = received = 0
    last_cmd_seq = 0
    statuses: dict = {}
    period = 1.0 / args.rate
    t0 = last = time.monotonic()
    screw = [0.0] * 6
    while time.monotonic() - t0 < args.duration:
        # Newest command; the camera executes it until the next one.
        while True:
            sample = commands.receive()
            if sample is None:
                break
            c = sample.payload().contents
            if c.seq <= last_cmd_seq:
                raise SystemExit(f"command seq went from {last_cmd_seq} to {c.seq}")
            last_cmd_seq = c.seq
            screw = [float(x) for x in c.screw]
            if not all(math.isfinite(x) for x in screw):
                raise SystemExit("non-finite command")
            received += 1
            name = STATUS_NAMES[c.status] if c.status < len(STATUS_NAMES) else str(c.status)
            statuses[name] = statuses.get(name, 0) + 1
        now = time.monotonic()
        cam.move(screw, now - last)
        last = now
        seq += 1
        f = FeatureFrame(seq=seq, point_count=len(TARGET), valid_mask=(1 << len(TARGET)) - 1)
        for i, x in enumerate(TARGET):
            f.points[i][0], f.points[i][1] = cam.project(x)
        f.capture_stamp_ns = f.publish_stamp_ns = now_ns()
        sample = frames.loan_uninit()
        sample = sample.write_payload(f)
        sample.send()
        arrived.notify()
        time.sleep(max(0.0, period - (time.monotonic() - now)))
    summary = {
        "frames_published": seq,
        "commands_received": received,
        "statuses": statuses,
        "initial_error_px": initial,
        "final_error_px": pixel_error(cam),
    }
    print(json.dumps(summary))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", default="servo/frames")
    p.add_argument("--commands", default="robot/command")
    p.add_argument("--status", default="servo/status")
    p.add_argument("--rate", type=float, default=100.0, help="frame rate, Hz")
    p.add_argument("--duration", type=float, default=10.0, help="seconds")
    p.add_argument("--write-config", metavar="PATH", help="write a servod config for this scene and exit")
    args = p.parse_args()
    if args.write_config:
        write_config(args.write_config, args.frames, args.commands, args.status)
        return
    run(args)


if __name__ == "__main__":
    main()
