"""The bridge's two processes and the mailbox between them.

The relay process holds the iceoryx2 ports; the 1 kHz control process holds the robot.
They are apart because a port's connection update (a subscriber leaving, a publisher
killed) can take tens of milliseconds, and the robot aborts after 20 missed cycles.

The mailbox is a Unix SOCK_SEQPACKET socket pair: every message is copied into the kernel
by one send(2) and out by one recv(2), whole or not at all. That makes a torn message
impossible on any CPU, weakly ordered ones included: the kernel's socket buffer is the
synchronization (its lock and the system calls order the memory accesses), and Python
has no memory fences with which a shared-memory sequence lock could be made correct on
aarch64. Both ends are non-blocking: a full buffer drops the newest state (latest-value
semantics; the relay only forwards), an empty one reads as "nothing new". When either
process dies the other reads end-of-file: the control process then stops the arm.

Messages: one kind byte, then
  b"C" + publisher id (16 bytes, little endian) + VelocityCommand   relay → control
  b"S" + RobotState                                                  control → relay
  b"H" + DriverHealth                                                control → relay
  b"F" + RobotState (the flange's pose in the robot's base)          control → relay
  b"T" + RobotState (a simulated camera's true pose, for its renderer) control → relay
  b"R"                                                               relay ready
  b"E" + UTF-8 reason                                                relay cannot start
"""

import ctypes
import os
import socket
import sys
import time
from typing import Any

from servod_py.messages import DriverHealth, RobotState, VelocityCommand

KIND_COMMAND, KIND_STATE, KIND_HEALTH, KIND_READY, KIND_ERROR = b"C", b"S", b"H", b"R", b"E"
KIND_FLANGE, KIND_SIM_STATE = b"F", b"T"
ID_BYTES = 16
MAX_MESSAGE = 1 + ID_BYTES + 1024
COMMAND_MESSAGE = 1 + ID_BYTES + ctypes.sizeof(VelocityCommand)


class RelayGone(Exception):
    """The other end of the mailbox closed: its process died or exited."""


def pair() -> tuple[socket.socket, socket.socket]:
    """The two ends (control's, relay's)."""
    return socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)


class Mailbox:
    """One end of the mailbox, non-blocking."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        sock.setblocking(False)
        self.dropped = 0

    def send(self, kind: bytes, body: bytes = b"") -> bool:
        try:
            self.sock.send(kind + body)
            return True
        except BlockingIOError:
            self.dropped += 1
            return False
        except OSError as e:  # the peer closed
            raise RelayGone(str(e)) from None

    def receive(self) -> bytes | None:
        """The next whole message, or None when there is none now; RelayGone at the end."""
        try:
            data = self.sock.recv(MAX_MESSAGE)
        except BlockingIOError:
            return None
        except OSError as e:
            raise RelayGone(str(e)) from None
        if not data:
            raise RelayGone("end of file")
        return data

    # -- the control side ------------------------------------------------------------
    def commands(self) -> list[tuple[int, VelocityCommand]]:
        """Every command that arrived since the last call, oldest first: (publisher, cmd)."""
        out: list = []
        while True:
            try:
                m = self.receive()
            except RelayGone:
                if not out:
                    raise
                return out  # the end again at the next call
            if m is None:
                return out
            if m[:1] == KIND_COMMAND and len(m) == COMMAND_MESSAGE:
                publisher = int.from_bytes(m[1 : 1 + ID_BYTES], "little")
                out.append((publisher, VelocityCommand.from_buffer_copy(m, 1 + ID_BYTES)))

    def put_state(self, msg: RobotState) -> None:
        self.send(KIND_STATE, bytes(msg))

    def put_health(self, msg: DriverHealth) -> None:
        self.send(KIND_HEALTH, bytes(msg))

    def put_flange(self, msg: RobotState) -> None:
        self.send(KIND_FLANGE, bytes(msg))

    def put_sim_state(self, msg: RobotState) -> None:
        self.send(KIND_SIM_STATE, bytes(msg))

    def wait_ready(self, timeout_s: float) -> str | None:
        """None once the relay said it is ready, else why it is not."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                m = self.receive()
            except RelayGone:
                return "the relay exited before it was ready"
            if m is None:
                time.sleep(0.005)
            elif m[:1] == KIND_READY:
                return None
            elif m[:1] == KIND_ERROR:
                return m[1:].decode("utf-8", "replace")
        return f"the relay was not ready within {timeout_s} s"


def publisher_id(sample) -> int:
    """iceoryx2's id of the publisher that sent `sample`."""
    return int(sample.header.publisher_id.value)


def only_publisher(node: Any, name: str, payload: type) -> Any:
    """A publisher on `name` that is and stays the only one: refuses a service that admits
    more than one publisher, or one that has a publisher already (another bridge, or a
    program impersonating one: a reader could not tell whose sample it got)."""
    from servod_py.bus import latest_value_service

    service = latest_value_service(node, name, payload)
    allowed = service.static_config.max_publishers
    if allowed != 1:
        raise RuntimeError(
            f"service {name!r} admits {allowed} publishers; the bridge publishes only where it is the one publisher "
            "(another program created it: stop that program, or use other service names)"
        )
    try:
        return service.publisher_builder().create()
    except Exception as e:
        raise RuntimeError(
            f"service {name!r} has a publisher already ({e}): is another bridge running? Stop it, or use other service names"
        ) from None


def sole_subscriber(node: Any, service: Any, name: str, patience_s: float = 2.0) -> Any:
    """The one subscriber of `name`: refused beside another, whose driver would move a second
    arm by the same commands (servod stops when it sees two). Checked before joining, so that
    servod never sees two, and after, for two drivers starting at once. A killed driver's
    place is freed by dead-node cleanup, tried for `patience_s`."""

    def refused() -> RuntimeError:
        return RuntimeError(
            f"service {name!r} has another subscriber: another driver follows these commands, and two arms "
            "would move (stop it first; a killed one is cleaned up once it is reaped)"
        )

    deadline = time.monotonic() + patience_s
    while service.dynamic_config.number_of_subscribers > 0:
        if time.monotonic() > deadline:
            raise refused()
        node.try_cleanup_dead_nodes()
        time.sleep(0.02)
    sub = service.subscriber_builder().buffer_size(1).create()
    if service.dynamic_config.number_of_subscribers > 1:
        raise refused()
    return sub


def open_relay_ports(
    node: Any,
    commands: str,
    state: str,
    health: str | None = None,
    flange: str | None = None,
    sim_state: str | None = None,
) -> tuple[Any, Any, Any, Any, Any]:
    """The relay's subscriber and publishers (health, flange and sim_state None without a
    service name); refuses a command service that admits more than one publisher (opening
    only checks that it admits at least one), and every service it publishes on unless it
    is that service's one publisher."""
    from servod_py.bus import latest_value_service

    command_service = latest_value_service(node, commands, VelocityCommand)
    allowed = command_service.static_config.max_publishers
    if allowed != 1:
        raise RuntimeError(
            f"service {commands!r} admits {allowed} publishers; servod's command service admits exactly one "
            "(another program created it: stop that program, or use other service names)"
        )
    sub = sole_subscriber(node, command_service, commands)
    pub = only_publisher(node, state, RobotState)
    health_pub = only_publisher(node, health, DriverHealth) if health else None
    flange_pub = only_publisher(node, flange, RobotState) if flange else None
    sim_pub = only_publisher(node, sim_state, RobotState) if sim_state else None
    return sub, pub, health_pub, flange_pub, sim_pub


def relay(
    fd: int, commands: str, state: str, health: str | None = None, flange: str | None = None, sim_state: str | None = None
) -> int:
    """The relay process: iceoryx2 ↔ the mailbox, until the control process goes away."""
    from servod_py.bus import ipc_node

    box = Mailbox(socket.socket(fileno=fd))
    try:
        node = ipc_node()
        sub, pub, health_pub, flange_pub, sim_pub = open_relay_ports(node, commands, state, health, flange, sim_state)
    except Exception as e:
        box.send(KIND_ERROR, str(e).encode())
        print(f"franka relay: {e}", file=sys.stderr, flush=True)
        return 2
    box.send(KIND_READY)
    try:
        while True:
            sample = sub.receive()
            while sample is not None:
                body = publisher_id(sample).to_bytes(ID_BYTES, "little") + bytes(
                    VelocityCommand.from_buffer_copy(sample.payload().contents)
                )
                box.send(KIND_COMMAND, body)
                sample = sub.receive()
            newest, newest_health, newest_flange, newest_sim = None, None, None, None
            m = box.receive()
            while m is not None:
                if m[:1] == KIND_STATE:
                    newest = m
                elif m[:1] == KIND_HEALTH:
                    newest_health = m
                elif m[:1] == KIND_FLANGE:
                    newest_flange = m
                elif m[:1] == KIND_SIM_STATE:
                    newest_sim = m
                m = box.receive()
            if newest is not None:
                pub.loan_uninit().write_payload(RobotState.from_buffer_copy(newest, 1)).send()
            if newest_health is not None and health_pub is not None:
                health_pub.loan_uninit().write_payload(DriverHealth.from_buffer_copy(newest_health, 1)).send()
            if newest_flange is not None and flange_pub is not None:
                flange_pub.loan_uninit().write_payload(RobotState.from_buffer_copy(newest_flange, 1)).send()
            if newest_sim is not None and sim_pub is not None:
                sim_pub.loan_uninit().write_payload(RobotState.from_buffer_copy(newest_sim, 1)).send()
            time.sleep(0.0005)
    except RelayGone:
        return 0


def main(argv=None) -> int:
    """`franka relay --fd N --commands NAME --state NAME [--health NAME] [--flange NAME]
    [--sim-state NAME]`, started by the bridge."""
    import argparse

    p = argparse.ArgumentParser(prog="servod-franka relay")
    p.add_argument("--fd", type=int, required=True)
    p.add_argument("--commands", required=True)
    p.add_argument("--state", required=True)
    p.add_argument("--health")
    p.add_argument("--flange")
    p.add_argument("--sim-state")
    a = p.parse_args(argv)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    return relay(a.fd, a.commands, a.state, a.health, a.flange, a.sim_state)
