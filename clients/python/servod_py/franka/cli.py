"""servod-franka: the Franka side of a servod cell.

  servod-franka sim    [--port 1337]          franka-sim (MuJoCo) on 127.0.0.1 only
  servod-franka model  OUT.xml                the simplified FR3 model the sim uses
  servod-franka bridge [--robot 127.0.0.1] …  servod's commands → the robot (bridge.py)

Exit codes: 0 done, 1 the robot aborted a motion (and --recover did not recover it), 2 bad
input, no robot or a bus it may not use, 3 a fault (the robot reported a non-finite pose,
libfranka raised anything but a ControlException, or the bridge itself failed), 4 the relay
(the bridge's bus process) died. On 3 and 4 the arm was brought to rest first. A fault is
latched: it wants the operator, not a restart (the unit's RestartPreventExitStatus).
"""

import argparse
import json
import math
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


def floats(n, name):
    def parse(text):
        try:
            values = [float(x) for x in text.replace(",", " ").split()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: not numbers: {text!r}") from None
        if len(values) != n or not all(math.isfinite(v) and abs(v) < 1e6 for v in values):
            raise argparse.ArgumentTypeError(f"{name}: needs {n} finite numbers, got {text!r}")
        return values

    return parse


#: servod's own bounds on a hand-eye transform (daemon config: |t| ≤ 2 m, θ ≤ π).
MAX_HAND_EYE_M = 2.0
#: The end effector's offset from the flange that the bridge accepts, m.
MAX_END_EFFECTOR_M = 0.5


def pose(name, max_translation_m):
    """'rx ry rz tx ty tz': a rotation vector (rad, angle ≤ π) and a translation (m) whose
    length is at most `max_translation_m`."""
    six = floats(6, name)

    def parse(text):
        values = six(text)
        angle = math.sqrt(sum(x * x for x in values[:3]))
        length = math.sqrt(sum(x * x for x in values[3:]))
        if angle > math.pi + 1e-9:
            raise argparse.ArgumentTypeError(f"{name}: rotation angle {angle:.3f} rad is beyond π")
        if length > max_translation_m:
            raise argparse.ArgumentTypeError(
                f"{name}: translation {length:g} m is longer than {max_translation_m:g} m (metres, not millimetres?)"
            )
        return values

    return parse


def is_loopback(address: str) -> bool:
    """127.0.0.0/8, ::1 or localhost, as written (a name is not resolved: only `localhost`
    counts, whatever the resolver would say)."""
    import ipaddress

    text = address.strip()
    if text.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(text.strip("[]")).is_loopback
    except ValueError:
        return False


#: Options that describe a simulated cell: never given to a real robot.
SIMULATOR_ONLY = ("follow_wall_clock", "simulated_camera_in_flange", "simulated_camera_state", "anchor")


def model_path():
    """$FR3_MJCF, else the simplified model generated next to the environment."""
    if os.environ.get("FR3_MJCF"):
        return Path(os.environ["FR3_MJCF"])
    from servod_py.franka import fr3_mjcf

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
    import subprocess

    import pylibfranka as pf

    from servod_py.franka.mailbox import Mailbox, pair

    mine, theirs = pair()
    relay = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "servod_py.franka.cli",
            "relay",
            "--fd",
            str(theirs.fileno()),
            "--commands",
            args.commands,
            "--state",
            args.state,
            *(["--health", args.health] if args.health else []),
            *(["--flange", args.flange] if args.flange else []),
            *(["--sim-state", args.simulated_camera_state] if args.simulated_camera_state else []),
        ],
        pass_fds=[theirs.fileno()],
    )
    theirs.close()
    bus = Mailbox(mine)
    try:
        why = bus.wait_ready(10.0)
        if why is not None:
            print(f"franka bridge: cannot start: {why}", file=sys.stderr, flush=True)
            return 2
        # No collector pauses in the 1 kHz loop: what it allocates has no reference cycles.
        gc.collect()
        gc.freeze()
        gc.disable()
        return drive(args, pf, bus)
    finally:
        mine.close()  # the relay reads end-of-file and exits
        try:
            relay.wait(2.0)
        except subprocess.TimeoutExpired:
            relay.kill()
            relay.wait()


def lock_memory() -> bool:
    """mlockall(MCL_CURRENT | MCL_FUTURE): no page fault stalls the 1 kHz cycle. A refusal
    is a warning: the bridge still runs, as servod does."""
    import ctypes
    import ctypes.util

    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.mlockall(1 | 2) == 0:
        return True
    err = ctypes.get_errno()
    print(f"franka bridge: warning: mlockall refused ({os.strerror(err)}); memory not locked", file=sys.stderr, flush=True)
    return False


def drive(args, pf, bus):
    import traceback

    import numpy as np

    from servod_py.franka.bridge import EXIT_FAULT, Bridge, franka_fault_types, install_acknowledgement, transform

    if args.lock_memory and lock_memory():
        print("franka bridge: memory locked", file=sys.stderr, flush=True)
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
    install_acknowledgement(bridge)
    code = 0
    try:
        if args.end_effector:
            ne_t_ee = transform(args.end_effector[:3], args.end_effector[3:])
            robot.set_EE([float(x) for x in ne_t_ee.T.reshape(16)])
        for _ in range(20):  # the first states may predate the change
            f_t_ee = np.array(robot.read_once().F_T_EE).reshape(4, 4).T
        print(f"franka bridge: end effector {f_t_ee[:3, 3].round(4).tolist()} m from the flange", file=sys.stderr, flush=True)
        if args.start_q:
            bridge.move_to_joints(args.start_q)
        if args.anchor:
            bridge.anchor(np.array(args.anchor).reshape(4, 4))
        print("franka bridge: ready", flush=True)
        code = bridge.run()
    except pf.ControlException as e:
        print(f"franka bridge: the robot refused: {e}", file=sys.stderr, flush=True)
        code = 1
    except franka_fault_types(pf) as e:  # the link, a command, the protocol: a fault, latched
        bridge.franka_fault(e)
        code = EXIT_FAULT
    except Exception as e:  # the bridge's own failure: latched like a fault, with the summary
        traceback.print_exc()
        bridge.set_fault("internal_error:" + type(e).__name__)
        code = EXIT_FAULT
    line = json.dumps(bridge.summary(), sort_keys=True)
    print(f"franka bridge: summary {line}", file=sys.stderr, flush=True)
    if args.stats:
        Path(args.stats).write_text(line + "\n")
    if bridge.log is not None:
        bridge.log.write(args.log)
    return code


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line, every setting of the bridge checked: a bad one exits 2 with the
    reason (argparse), before anything connects to a robot."""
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
    b.add_argument(
        "--health", default=None, help="publish the bridge's counters (DriverHealth) on this service, ten times a second"
    )
    b.add_argument(
        "--flange",
        default=None,
        help="also publish the flange's pose in the robot's base (a RobotState) on this service, for hand-eye calibration",
    )
    b.add_argument(
        "--camera-in-flange",
        type=pose("--camera-in-flange", MAX_HAND_EYE_M),
        default=None,
        metavar="'RX RY RZ TX TY TZ'",
        help="the hand-eye calibration ᶠT_c: rotation vector in rad (angle ≤ π), translation in "
        f"metres (≤ {MAX_HAND_EYE_M:g} m); converts camera-frame screws, and RobotState on --state "
        "then carries the camera's pose found with it (body camera, with this ᶠT_c), else the "
        "flange's (body flange)",
    )
    b.add_argument(
        "--simulated-camera-in-flange",
        type=pose("--simulated-camera-in-flange", MAX_HAND_EYE_M),
        default=None,
        metavar="'RX RY RZ TX TY TZ'",
        help="simulated cells: where the rendered camera truly sits (rad, m); its state goes on "
        "--simulated-camera-state only (and --anchor places it), never on --state; commands are "
        "still converted with --camera-in-flange",
    )
    b.add_argument(
        "--simulated-camera-state",
        default=None,
        metavar="SERVICE",
        help="with --simulated-camera-in-flange: also publish the simulated camera's true state "
        "(a RobotState, body camera) on this service, for the simulated camera's renderer",
    )
    b.add_argument(
        "--follow-wall-clock",
        action="store_true",
        help="simulators only: step the follower by the real time per robot period (smoothed, "
        "1-2 ms) instead of 1 ms (franka-sim's physics keeps real time while its 1 kHz stream may "
        "not); never on a real robot, whose periods are its clock",
    )
    b.add_argument(
        "--end-effector",
        type=pose("--end-effector", MAX_END_EFFECTOR_M),
        default=None,
        metavar="'RX RY RZ TX TY TZ'",
        help="NE_T_EE set on the robot at start (rad, m); the limits hold at this point",
    )
    b.add_argument("--start-q", type=floats(7, "--start-q"), default=None, help="move to these joint angles (rad) first")
    b.add_argument(
        "--anchor",
        type=floats(16, "--anchor"),
        default=None,
        help="row-major 4×4: the camera's pose in the world at the start (simulated cells)",
    )
    b.add_argument(
        "--max-linear",
        type=float,
        default=0.5,
        help="the end effector's speed limit, m/s: commands above it are refused, nothing sent exceeds it",
    )
    b.add_argument("--max-angular", type=float, default=1.0, help="the same for the rotation, rad/s")
    b.add_argument(
        "--max-validity-ms", type=float, default=200.0, help="refuse commands valid for longer than this ahead, ms (at most 1000)"
    )
    b.add_argument(
        "--max-command-age-ms",
        type=float,
        default=100.0,
        help="refuse, and stop obeying, commands stamped longer ago than this, ms (at most 1000)",
    )
    b.add_argument("--linear-accel", type=float, default=0.5, help="m/s²")
    b.add_argument("--linear-jerk", type=float, default=5.0, help="m/s³")
    b.add_argument("--angular-accel", type=float, default=1.0, help="rad/s²")
    b.add_argument("--angular-jerk", type=float, default=10.0, help="rad/s³")
    b.add_argument("--idle-s", type=float, default=0.2, help="no valid command this long: stop the motion")
    b.add_argument("--state-rate-hz", type=float, default=250.0)
    b.add_argument(
        "--recover",
        action="store_true",
        help="after an aborted motion: recover by itself from communication errors; after any other "
        "error (a reflex, a limit) wait for the operator's acknowledgement (SIGUSR1)",
    )
    b.add_argument(
        "--auto-recover",
        action="append",
        default=[],
        metavar="ERROR",
        help="with --recover: also recover from this libfranka error without the operator (repeatable); "
        "safety reflexes and limits (collisions, forces, torques, limits, reflexes) are refused",
    )
    b.add_argument(
        "--recover-budget",
        type=int,
        default=3,
        metavar="N",
        help="with --recover: at most N automatic recoveries within --recover-window-s of the robot's time; "
        "past that the operator acknowledges (SIGUSR1), which starts the budget again (0: none automatic)",
    )
    b.add_argument(
        "--recover-window-s",
        type=float,
        default=60.0,
        metavar="S",
        help="the budget's window, seconds of the robot's own clock (its control periods in motion)",
    )
    b.add_argument("--stats", default=None, help="write the summary (JSON) here at exit")
    b.add_argument(
        "--lock-memory",
        action="store_true",
        help="mlockall the bridge's memory (needs CAP_IPC_LOCK or a large enough RLIMIT_MEMLOCK; a warning if refused)",
    )
    b.add_argument("--log", default=None, help="write every control cycle (CSV) here at exit")
    b.add_argument("--log-s", type=float, default=120.0, help="cycles kept in --log, seconds of the first motions")
    b.add_argument("--connect-timeout-s", type=float, default=20.0)
    relay = sub.add_parser("relay", help="the bridge's bus process (started by the bridge)")
    relay.add_argument("--fd", type=int, required=True)
    relay.add_argument("--commands", required=True)
    relay.add_argument("--state", required=True)
    relay.add_argument("--health", default=None)
    relay.add_argument("--flange", default=None)
    relay.add_argument("--sim-state", default=None)
    args = parser.parse_args(argv)
    if args.what != "bridge":
        return args
    if args.max_validity_ms > 1000.0 or args.max_command_age_ms > 1000.0:
        parser.error("--max-validity-ms and --max-command-age-ms must be at most 1000 (servod's own validity cap)")
    if args.simulated_camera_state and not args.simulated_camera_in_flange:
        parser.error("--simulated-camera-state needs --simulated-camera-in-flange (the simulated camera's mount)")
    from servod_py.franka.bridge import auto_recover_refusal

    refusal = auto_recover_refusal(args.auto_recover)
    if refusal is not None:
        parser.error(refusal)
    if not 0 <= args.recover_budget <= 1000:
        parser.error("--recover-budget must be in [0, 1000]")
    if not (math.isfinite(args.recover_window_s) and 0.0 < args.recover_window_s <= 86400.0):
        parser.error("--recover-window-s must be in (0, 86400]")
    given = ["--" + name.replace("_", "-") for name in SIMULATOR_ONLY if getattr(args, name)]
    if given and not is_loopback(args.robot):
        parser.error(
            f"{', '.join(given)}: for simulators only, and --robot {args.robot} is not a loopback address "
            "(127.0.0.0/8, ::1, localhost): a real robot is never driven with them"
        )
    if args.log_s > 3600.0:
        parser.error("--log-s must be at most 3600")
    bounded = (
        args.max_linear,
        args.max_angular,
        args.linear_accel,
        args.linear_jerk,
        args.angular_accel,
        args.angular_jerk,
        args.max_validity_ms,
        args.max_command_age_ms,
        args.idle_s,
        args.state_rate_hz,
        args.log_s,
    )
    if not all(0.0 < x < 1e5 for x in bounded):
        parser.error("limits, times and rates must be positive and finite")
    from servod_py.franka.bridge import FRANKA_LIMITS

    if (
        args.linear_accel > FRANKA_LIMITS["a"]
        or args.angular_accel > FRANKA_LIMITS["alpha"]
        or args.linear_jerk > FRANKA_LIMITS["j"]
        or args.angular_jerk > FRANKA_LIMITS["jerk_w"]
        or args.max_linear > FRANKA_LIMITS["v"]
        or args.max_angular > FRANKA_LIMITS["w"]
    ):
        parser.error("a limit above Franka's own Cartesian limits (docs/franka.md)")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    if args.what == "model":
        from servod_py.franka import fr3_mjcf

        return fr3_mjcf.main([str(args.out)])
    if args.what == "sim":
        return run_sim(args)
    if args.what == "relay":
        from servod_py.franka.mailbox import relay as run_relay

        return run_relay(args.fd, args.commands, args.state, args.health, args.flange, args.sim_state)
    return run_bridge(args)


if __name__ == "__main__":
    sys.exit(main())
