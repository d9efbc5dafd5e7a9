"""python-can and the kernel's SocketCAN on a real kernel's vcan0, the bus vcan-vm provides:
frames, timestamps, CAN FD and the kernel's receive filters, with nothing of hil in between.

They need vcan0 (the ``vcan`` marker, see the top-level conftest.py); on a kernel without CAN
    tools/vcan-vm .venv/bin/python -m pytest -q -p no:cacheprovider -m vcan tools/vcanvm/tests
"""

from __future__ import annotations

import itertools
import socket
import struct
import time
from collections.abc import Callable, Iterator
from typing import Any

import can
import pytest

RECV_TIMEOUT = 10.0  # seconds; generous: Python in the VM is ~16x slower than on the host

BusFactory = Callable[..., can.BusABC]


@pytest.fixture
def open_bus(vcan_channel: str) -> Iterator[BusFactory]:
    """Open python-can socketcan buses on vcan0; all are shut down after the test."""
    buses: list[can.BusABC] = []

    def factory(**kwargs: Any) -> can.BusABC:
        bus = can.Bus(interface="socketcan", channel=vcan_channel, **kwargs)
        buses.append(bus)
        return bus

    yield factory
    for bus in buses:
        bus.shutdown()


def classic_frames() -> list[can.Message]:
    """Standard and extended ids, data and remote frames, every DLC 0..8, the id extremes."""
    frames: list[can.Message] = []
    for dlc in range(9):
        data = bytes((0x11 * dlc + i) & 0xFF for i in range(dlc))
        frames.append(can.Message(arbitration_id=0x100 + dlc, is_extended_id=False, data=data))
        frames.append(
            can.Message(arbitration_id=0x1ABC_0000 + dlc, is_extended_id=True, data=data[::-1])
        )
        frames.append(
            can.Message(
                arbitration_id=0x200 + dlc, is_extended_id=False, is_remote_frame=True, dlc=dlc
            )
        )
        frames.append(
            can.Message(
                arbitration_id=0x0BAD_0000 + dlc, is_extended_id=True, is_remote_frame=True, dlc=dlc
            )
        )
    frames += [
        can.Message(arbitration_id=0x000, is_extended_id=False, data=b"\x00"),
        can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"\xff" * 8),
        can.Message(arbitration_id=0x0000_0000, is_extended_id=True, data=b"\x5a"),
        can.Message(arbitration_id=0x1FFF_FFFF, is_extended_id=True, data=b"\xa5" * 8),
    ]
    return frames


def key(msg: can.Message) -> tuple[int, bool, bool, int, bytes]:
    data = b"" if msg.is_remote_frame else bytes(msg.data)
    return (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.dlc, data)


def receive(bus: can.BusABC, count: int, ours: set[tuple[int, bool]]) -> list[can.Message]:
    """`count` frames with ids in `ours` (frames of other users of the bus are passed over)."""
    got: list[can.Message] = []
    while len(got) < count:
        msg = bus.recv(timeout=RECV_TIMEOUT)
        assert msg is not None, f"timed out after {len(got)} of {count} frames"
        if (msg.arbitration_id, msg.is_extended_id) in ours:
            got.append(msg)
    return got


@pytest.mark.vcan
def test_classic_frames_arrive_intact_with_kernel_timestamps(open_bus: BusFactory) -> None:
    tx, rx = open_bus(), open_bus()
    frames = classic_frames()
    ours = {(f.arbitration_id, f.is_extended_id) for f in frames}
    t_before = time.time()
    for frame in frames:
        tx.send(frame, timeout=1.0)
    got = receive(rx, len(frames), ours)
    t_after = time.time()

    assert [key(m) for m in got] == [key(f) for f in frames]
    for msg in got:
        assert not msg.is_error_frame and not msg.is_fd
        assert msg.channel == "vcan0"
    stamps = [m.timestamp for m in got]
    assert all(b >= a for a, b in itertools.pairwise(stamps)), stamps
    assert stamps[-1] > stamps[0]
    # SO_TIMESTAMPNS stamps are the kernel's CLOCK_REALTIME at reception
    assert t_before - 1.0 <= stamps[0] and stamps[-1] <= t_after + 1.0


@pytest.mark.vcan
def test_own_sender_does_not_hear_itself_unless_asked(open_bus: BusFactory) -> None:
    quiet, loud, rx = open_bus(), open_bus(receive_own_messages=True), open_bus()
    quiet.send(can.Message(arbitration_id=0x321, is_extended_id=False, data=b"q"))
    loud.send(can.Message(arbitration_id=0x322, is_extended_id=False, data=b"l"))
    ours = {(0x321, False), (0x322, False)}
    assert [bytes(m.data) for m in receive(rx, 2, ours)] == [b"q", b"l"]
    assert [bytes(m.data) for m in receive(loud, 2, ours)] == [b"q", b"l"]
    assert [bytes(m.data) for m in receive(quiet, 1, ours)] == [b"l"]


@pytest.mark.vcan
def test_can_fd_frames(open_bus: BusFactory) -> None:
    tx, rx = open_bus(fd=True), open_bus(fd=True)
    lengths = [0, 1, 7, 8, 12, 16, 20, 24, 32, 48, 64]
    frames = [
        can.Message(
            arbitration_id=0x1F0_0000 + n,
            is_extended_id=True,
            is_fd=True,
            bitrate_switch=n % 2 == 0,
            data=bytes((n + i) & 0xFF for i in range(n)),
        )
        for n in lengths
    ]
    for frame in frames:
        tx.send(frame, timeout=1.0)
    got = receive(rx, len(frames), {(f.arbitration_id, True) for f in frames})
    assert [(m.arbitration_id, m.is_fd, m.bitrate_switch, bytes(m.data)) for m in got] == [
        (f.arbitration_id, True, f.bitrate_switch, bytes(f.data)) for f in frames
    ]


# Kernel receive filters: a standard id exactly, and an extended id range (PGN-like).
FILTERS = [
    {"can_id": 0x123, "can_mask": 0x7FF, "extended": False},
    {"can_id": 0x18FF_0000, "can_mask": 0x1FFF_0000, "extended": True},
]
SENT = [  # (id, extended, remote, passes the filters)
    (0x123, False, False, True),
    (0x124, False, False, False),
    (0x123, True, False, False),  # same number, but an extended id: the std filter checks EFF
    (0x18FF_1234, True, False, True),
    (0x18FE_1234, True, False, False),
    (0x0FF_1234 & 0x7FF, False, False, False),
    (0x123, False, True, True),  # remote frames pass: the mask does not look at RTR
    (0x18FF_FFFF, True, True, True),
    (0x7FF, False, False, False),
]
SENTINEL = can.Message(arbitration_id=0x123, is_extended_id=False, data=b"end")

CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_SFF_MASK, CAN_EFF_MASK = (
    0x8000_0000,
    0x4000_0000,
    0x7FF,
    0x1FFF_FFFF,
)


def raw_filtered_socket(channel: str) -> socket.socket:
    """A bare SocketCAN raw socket with FILTERS set by setsockopt(CAN_RAW_FILTER)."""
    sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    packed = b""
    for f in FILTERS:
        can_id, mask = int(f["can_id"]), int(f["can_mask"])
        if f["extended"]:
            can_id, mask = can_id | CAN_EFF_FLAG, mask | CAN_EFF_FLAG
        else:
            mask |= CAN_EFF_FLAG
        packed += struct.pack("=II", can_id, mask)
    sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, packed)
    sock.settimeout(RECV_TIMEOUT)
    sock.bind((channel,))
    return sock


@pytest.mark.vcan
def test_kernel_receive_filters(open_bus: BusFactory, vcan_channel: str) -> None:
    tx = open_bus()
    rx = open_bus(can_filters=FILTERS)
    raw = raw_filtered_socket(vcan_channel)
    try:
        for arb_id, ext, rtr, _ in SENT:
            data = b"" if rtr else arb_id.to_bytes(4, "big")
            tx.send(
                can.Message(
                    arbitration_id=arb_id, is_extended_id=ext, is_remote_frame=rtr, dlc=4, data=data
                ),
                timeout=1.0,
            )
        tx.send(SENTINEL, timeout=1.0)
        expected = [(i, e, r) for i, e, r, passes in SENT if passes] + [(0x123, False, False)]

        # python-can, filters applied in the kernel by setsockopt
        got: list[tuple[int, bool, bool]] = []
        while True:
            msg = rx.recv(timeout=RECV_TIMEOUT)
            assert msg is not None, f"timed out; got {got}"
            got.append((msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame))
            if bytes(msg.data) == b"end":
                break
        assert got == expected

        # the same through a bare raw socket: nothing but the kernel filters in between
        raw_got: list[tuple[int, bool, bool]] = []
        while True:
            frame = raw.recv(16)
            can_id, dlc, data = struct.unpack("=IB3x8s", frame)
            ext = bool(can_id & CAN_EFF_FLAG)
            arb = can_id & (CAN_EFF_MASK if ext else CAN_SFF_MASK)
            raw_got.append((arb, ext, bool(can_id & CAN_RTR_FLAG)))
            if data[:dlc] == b"end":
                break
        assert raw_got == expected
    finally:
        raw.close()
