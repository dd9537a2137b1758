"""The mailbox between the bridge's relay and its control process: a writer and a reader
process hammering it never see a torn command. The same checker run on a deliberately
broken mailbox (plain shared memory, no synchronization) finds torn ones, so the test can
fail."""

import ctypes
import multiprocessing as mp
import struct
from multiprocessing import shared_memory

from servod_py.franka.mailbox import ID_BYTES, KIND_COMMAND, Mailbox, RelayGone, pair
from servod_py.messages import VelocityCommand

ROUNDS = 10_000_000
SIZE = ctypes.sizeof(VelocityCommand)
# seq, frame_seq, stamp, valid_until, screw ×6, error_norm, status, frame, reserved.
LAYOUT = struct.Struct("<4Q7d2B6x")
assert LAYOUT.size == SIZE


def message(i: int) -> bytes:
    """Command i: every field a function of i, so a mix of two commands shows."""
    x = float(i)
    return LAYOUT.pack(i, i + 1, 3 * i, 3 * i + 7, x, -x, x + 0.5, x * 2, -x - 0.25, x + 3, -2 * x, i % 251, i % 2)


def consistent(c: VelocityCommand) -> bool:
    i = c.seq
    x = float(i)
    return (
        (c.frame_seq, c.stamp_ns, c.valid_until_ns) == (i + 1, 3 * i, 3 * i + 7)
        and list(c.screw) == [x, -x, x + 0.5, x * 2, -x - 0.25, x + 3]
        and c.error_norm == -2 * x
        and (c.status, c.screw_frame) == (i % 251, i % 2)
    )


# -- the real mailbox ---------------------------------------------------------------
def socket_writer(sock, rounds):
    box = Mailbox(sock)
    header = KIND_COMMAND + (42).to_bytes(ID_BYTES, "little")
    send = box.sock.send
    for i in range(1, rounds):
        try:
            send(header + message(i))
        except BlockingIOError:
            pass  # full: this one is dropped, as the relay drops when the control side lags
    sock.setblocking(True)
    send(header + message(rounds))  # the last one for certain: the reader knows it saw the end
    sock.close()


def test_ten_million_rounds_through_the_mailbox_never_tear_a_command():
    mine, theirs = pair()
    writer = mp.get_context("fork").Process(target=socket_writer, args=(theirs, ROUNDS))
    writer.start()
    theirs.close()
    box = Mailbox(mine)
    seen = torn = last = 0
    try:
        while True:
            for publisher, c in box.commands():
                seen += 1
                torn += not (consistent(c) and publisher == 42)
                assert c.seq > last
                last = c.seq
    except RelayGone:
        pass
    writer.join(60)
    assert writer.exitcode == 0
    assert torn == 0, f"{torn} torn of {seen}"
    assert seen > 100_000 and last == ROUNDS, (seen, last)


# -- a broken one, to show the checker can fail --------------------------------------
def unsynchronized_writer(name, rounds):
    shm = shared_memory.SharedMemory(name=name)
    for i in range(1, rounds + 1):
        shm.buf[8 : 8 + SIZE] = message(i)
    shm.buf[0] = 1
    shm.close()


def test_the_checker_finds_torn_commands_in_an_unsynchronized_mailbox():
    shm = shared_memory.SharedMemory(create=True, size=8 + SIZE)
    try:
        shm.buf[: 8 + SIZE] = bytes(8) + message(1)
        writer = mp.get_context("fork").Process(target=unsynchronized_writer, args=(shm.name, ROUNDS))
        writer.start()
        torn = reads = 0
        while shm.buf[0] == 0 and torn < 100:
            c = VelocityCommand.from_buffer_copy(bytes(shm.buf[8 : 8 + SIZE]))
            reads += 1
            torn += not consistent(c)
        writer.kill()
        writer.join()
        assert torn > 0, f"no torn read in {reads} reads: the checker cannot see tearing"
    finally:
        shm.close()
        shm.unlink()
