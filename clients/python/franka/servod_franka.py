"""servod-franka: the Franka side of a servod cell.

  servod-franka sim    [--port 1337]          franka-sim (MuJoCo) on 127.0.0.1 only
  servod-franka model  OUT.xml                the simplified FR3 model the sim uses
  servod-franka bridge [--robot 127.0.0.1] …  servod's commands → the robot (franka_bridge.py)

Exit codes: 0 done, 1 the robot aborted a motion (and --recover was not given), 2 bad input
or no robot.
"""

import argparse
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

# One BLAS thread: OpenBLAS's worker threads spin and stall the 1 kHz loop for tens of
# milliseconds on a loaded 2-core machine (seen: 20-40 ms in a 4x4 inverse).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # servod_messages, servod_bus


def floats(n, name):
    def parse(text):
        try:
            values = [float(x) for x in text.replace(",", " ").split()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: not numbers: {text!r}") from None
        if len(values) != n or not all(abs(v) < 1e6 for v in values):
            raise argparse.ArgumentTypeError(f"{name}: needs {n} finite numbers, got {text!r}")
        return values

    return parse


def model_path():
    """$FR3_MJCF, else the simplified model generated next to the environment."""
    if os.environ.get("FR3_MJCF"):
        return Path(os.environ["FR3_MJCF"])
    import fr3_mjcf

    out = Path(tempfile.gettempdir()) / f"servod-fr3-{os.getuid()}.xml"
    out.write_text(fr3_mjcf.build(fr3_mjcf.packaged_urdf()) + "\n")
    return out


def run_sim(args):
    import logging

    logging.basicConfig(level=logging.WARNING, format="franka-sim: %(levelname)s %(name)s: %(message)s")
    os.environ["FR3_MJCF"] = str(model_path())
    from franka_sim import FrankaSimServer

    server = FrankaSimServer(
        host="127.0.0.1",  # its default is every interface
        port=args.port,
        enable_gripper=False,
        physics="mujoco",
        enforce_comm_constraints=True,
        enforce_motion_limits=True,
    )

    def stop(_sig, _frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    print(f"franka-sim: FR3 model {os.environ['FR3_MJCF']}, serving on 127.0.0.1:{args.port}", flush=True)
    try:
        server.start()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0


def run_bridge(args):
    import gc
    import multiprocessing as mp
    from multiprocessing import shared_memory

    import pylibfranka as pf

    from franka_bridge import Mailbox, relay

    shm = shared_memory.SharedMemory(create=True, size=Mailbox.size())
    bus = ctx_process = None
    try:
        bus = Mailbox(shm)
        ctx_process = mp.get_context("spawn").Process(
            target=relay, args=(shm.name, args.commands, args.state, os.getpid()), daemon=True
        )
        ctx_process.start()
        # No collector pauses in the 1 kHz loop: what it allocates has no reference cycles.
        gc.collect()
        gc.freeze()
        gc.disable()
        return drive(args, pf, bus)
    finally:
        if ctx_process is not None:
            ctx_process.terminate()
            ctx_process.join(2.0)
        if bus is not None:
            bus.release()
        shm.close()
        shm.unlink()


def drive(args, pf, bus):
    import numpy as np

    from franka_bridge import Bridge

    deadline = time.monotonic() + args.connect_timeout_s
    while True:
        try:
            robot = pf.Robot(args.robot, pf.RealtimeConfig.kIgnore)
            break
        except Exception as e:  # the simulator may still be starting
            if time.monotonic() > deadline:
                print(f"franka bridge: cannot reach the robot at {args.robot}: {e}", file=sys.stderr)
                return 2
            time.sleep(0.2)
    bridge = Bridge(args, robot, pf, bus)

    def stop(_sig, _frame):
        bridge.running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    code = 0
    try:
        if args.start_q:
            bridge.move_to_joints(args.start_q)
        if args.anchor:
            bridge.anchor(np.array(args.anchor).reshape(4, 4))
        print("franka bridge: ready", flush=True)
        code = bridge.run()
    except pf.ControlException as e:
        print(f"franka bridge: the robot refused: {e}", file=sys.stderr, flush=True)
        code = 1
    line = json.dumps(bridge.summary(), sort_keys=True)
    print(f"franka bridge: summary {line}", file=sys.stderr, flush=True)
    if args.stats:
        Path(args.stats).write_text(line + "\n")
    return code


def main(argv=None):
    parser = argparse.ArgumentParser(prog="servod-franka", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    sim = sub.add_parser("sim", help="franka-sim on 127.0.0.1")
    sim.add_argument("--port", type=int, default=1337, help="libfranka always connects to 1337")
    model = sub.add_parser("model", help="write the simplified FR3 MJCF")
    model.add_argument("out", type=Path)
    b = sub.add_parser("bridge", help="servod's commands to a Franka robot")
    b.add_argument("--robot", default="127.0.0.1", help="the robot's (or franka-sim's) address")
    b.add_argument("--commands", default="robot/command")
    b.add_argument("--state", default="robot/state")
    b.add_argument("--camera-in-flange", type=floats(6, "--camera-in-flange"), default=None,
                   help="'rx ry rz tx ty tz': the camera's true pose in the flange frame (rad, m); "
                        "RobotState then carries the camera's pose, else the flange's")
    b.add_argument("--start-q", type=floats(7, "--start-q"), default=None,
                   help="move to these joint angles (rad) first")
    b.add_argument("--anchor", type=floats(16, "--anchor"), default=None,
                   help="row-major 4×4: the camera's pose in the world at the start (simulated cells)")
    b.add_argument("--max-linear", type=float, default=0.5, help="refuse commands faster than this, m/s")
    b.add_argument("--max-angular", type=float, default=1.0, help="refuse commands faster than this, rad/s")
    b.add_argument("--max-validity-ms", type=float, default=200.0,
                   help="refuse commands valid for longer than this ahead")
    b.add_argument("--linear-accel", type=float, default=0.5, help="m/s²")
    b.add_argument("--linear-jerk", type=float, default=5.0, help="m/s³")
    b.add_argument("--angular-accel", type=float, default=1.0, help="rad/s²")
    b.add_argument("--angular-jerk", type=float, default=10.0, help="rad/s³")
    b.add_argument("--idle-s", type=float, default=0.2, help="no valid command this long: stop the motion")
    b.add_argument("--state-rate-hz", type=float, default=250.0)
    b.add_argument("--recover", action="store_true", help="automatic error recovery after a reflex")
    b.add_argument("--stats", default=None, help="write the summary (JSON) here at exit")
    b.add_argument("--connect-timeout-s", type=float, default=20.0)
    args = parser.parse_args(argv)
    if args.what == "model":
        import fr3_mjcf

        return fr3_mjcf.main([str(args.out)])
    if args.what == "sim":
        return run_sim(args)
    lim = (args.max_linear, args.max_angular, args.linear_accel, args.linear_jerk, args.angular_accel,
           args.angular_jerk, args.max_validity_ms, args.idle_s, args.state_rate_hz)
    if not all(0.0 < x < 1e5 for x in lim):
        parser.error("limits, times and rates must be positive and finite")
    from franka_bridge import FRANKA_LIMITS

    if args.linear_accel > FRANKA_LIMITS["a"] or args.angular_accel > FRANKA_LIMITS["alpha"] \
            or args.linear_jerk > FRANKA_LIMITS["j"] or args.angular_jerk > FRANKA_LIMITS["jerk_w"] \
            or args.max_linear > FRANKA_LIMITS["v"] or args.max_angular > FRANKA_LIMITS["w"]:
        parser.error("a limit above Franka's own Cartesian limits (README, \"Franka\")")
    return run_bridge(args)


if __name__ == "__main__":
    sys.exit(main())
