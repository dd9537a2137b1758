"""The relay process as the bridge starts it: each state kind goes out on its own service."""

import os
import subprocess
import sys
import time

import pytest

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


def service_admitting(node, name, publishers):
    import iceoryx2 as iox2

    return (
        node.service_builder(iox2.ServiceName.new(name))
        .publish_subscribe(RobotState)
        .subscriber_max_buffer_size(1)
        .history_size(0)
        .enable_safe_overflow(True)
        .max_publishers(publishers)
        .create()
    )


@pytest.mark.parametrize("which", ["state", "health", "flange", "sim"])
def test_the_relay_refuses_a_service_it_publishes_on_that_admits_two_publishers(which):
    from servod_py.bus import ipc_node
    from servod_py.messages import DriverHealth

    prefix = f"pytest-relay/{os.getpid()}/two-{which}"
    node = ipc_node()
    if which == "health":
        import iceoryx2 as iox2

        service = (
            node.service_builder(iox2.ServiceName.new(f"{prefix}/{which}"))
            .publish_subscribe(DriverHealth)
            .subscriber_max_buffer_size(1)
            .history_size(0)
            .enable_safe_overflow(True)
            .max_publishers(2)
            .create()
        )
    else:
        service = service_admitting(node, f"{prefix}/{which}", 2)
    proc, box = start_relay(prefix, *RELAY_EXTRA[which](prefix))
    try:
        why = box.wait_ready(10.0)
        assert why is not None and f"{prefix}/{which}" in why and "admits 2 publishers" in why, why
    finally:
        box.sock.close()
        assert proc.wait(5.0) == 2
    del service


@pytest.mark.parametrize("which", ["state", "flange", "sim"])
def test_the_relay_refuses_a_service_that_has_a_publisher_already(which):
    from servod_py.bus import ipc_node, latest_value_service

    prefix = f"pytest-relay/{os.getpid()}/taken-{which}"
    node = ipc_node()
    other = latest_value_service(node, f"{prefix}/{which}", RobotState).publisher_builder().create()
    proc, box = start_relay(prefix, *RELAY_EXTRA[which](prefix))
    try:
        why = box.wait_ready(10.0)
        assert why is not None and "has a publisher already" in why, why
    finally:
        box.sock.close()
        assert proc.wait(5.0) == 2
    del other


RELAY_EXTRA = {
    "state": lambda prefix: [],
    "health": lambda prefix: ["--health", f"{prefix}/health"],
    "flange": lambda prefix: ["--flange", f"{prefix}/flange"],
    "sim": lambda prefix: ["--sim-state", f"{prefix}/sim"],
}


def test_the_relay_refuses_to_follow_commands_another_driver_follows():
    """One arm per servod: a relay started beside another driver's subscriber exits 2 with
    the reason, and leaves no subscriber of its own behind (servod would stop for it)."""
    from servod_py.bus import ipc_node, latest_value_service
    from servod_py.messages import VelocityCommand

    prefix = f"pytest-relay/{os.getpid()}/second-driver"
    node = ipc_node()
    service = latest_value_service(node, f"{prefix}/command", VelocityCommand)
    other = service.subscriber_builder().buffer_size(1).create()
    proc, box = start_relay(prefix)
    try:
        why = box.wait_ready(10.0)
        assert why is not None and "another subscriber" in why and f"{prefix}/command" in why, why
    finally:
        box.sock.close()
        assert proc.wait(5.0) == 2
    assert service.dynamic_config.number_of_subscribers == 1
    del other
