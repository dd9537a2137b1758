"""The relay process as the bridge starts it: each state kind goes out on its own service."""

import os
import subprocess
import sys
import time

from servod_py.franka.mailbox import KIND_FLANGE, KIND_SIM_STATE, KIND_STATE, Mailbox, pair
from servod_py.messages import ROBOT_BODY_CAMERA, ROBOT_BODY_FLANGE, RobotState


def start_relay(prefix, *extra):
    mine, theirs = pair()
    argv = [sys.executable, "-m", "servod_py.franka.cli", "relay", "--fd", str(theirs.fileno())]
    argv += ["--commands", f"{prefix}/command", "--state", f"{prefix}/state", *extra]
    proc = subprocess.Popen(argv, pass_fds=[theirs.fileno()], stderr=subprocess.PIPE, text=True)
    theirs.close()
    return proc, Mailbox(mine)


def receive(sub, patience_s=5.0):
    deadline = time.monotonic() + patience_s
    while time.monotonic() < deadline:
        s = sub.receive()
        if s is not None:
            return RobotState.from_buffer_copy(bytes(s.payload().contents))
        time.sleep(0.005)
    return None


def test_the_simulated_cameras_state_goes_out_on_its_own_service_and_not_on_the_state_service():
    from servod_py.bus import ipc_node, latest_value_service

    prefix = f"pytest-relay/{os.getpid()}/sim"
    node = ipc_node()
    subs = {
        k: latest_value_service(node, f"{prefix}/{k}", RobotState).subscriber_builder().buffer_size(1).create()
        for k in ("state", "flange", "sim")
    }
    proc, box = start_relay(prefix, "--flange", f"{prefix}/flange", "--sim-state", f"{prefix}/sim")
    try:
        assert box.wait_ready(10.0) is None
        for kind, seq, body in ((KIND_STATE, 1, ROBOT_BODY_CAMERA), (KIND_FLANGE, 2, ROBOT_BODY_FLANGE)):
            box.send(kind, bytes(RobotState(seq=seq, body=body)))
        box.send(KIND_SIM_STATE, bytes(RobotState(seq=3, body=ROBOT_BODY_CAMERA)))
        got = {k: receive(s) for k, s in subs.items()}
        assert {k: (m.seq, m.body) for k, m in got.items() if m is not None} == {
            "state": (1, ROBOT_BODY_CAMERA),
            "flange": (2, ROBOT_BODY_FLANGE),
            "sim": (3, ROBOT_BODY_CAMERA),
        }
        assert all(s.receive() is None for s in subs.values()), "one each"
    finally:
        box.sock.close()
        proc.wait(5.0)
