"""CiA 301 network management: NMT commands, node states, heartbeat and boot-up."""

from __future__ import annotations

from struct import Struct

import can

from .. import tables
from ..tables import code
from ..wire import expect, frame
from .ids import COB_HEARTBEAT, COB_NMT

_NMT = tables.load("drivers.canopen", "nmt.yaml")
# Node-control commands (byte 0 of an NMT frame) by name.
NMT_COMMAND_NAMES = _NMT["command"]
NMT_START = code(NMT_COMMAND_NAMES, "start remote node")
NMT_STOP = code(NMT_COMMAND_NAMES, "stop remote node")
NMT_PRE_OPERATIONAL = code(NMT_COMMAND_NAMES, "enter pre-operational")
NMT_RESET_NODE = code(NMT_COMMAND_NAMES, "reset node")
NMT_RESET_COMMUNICATION = code(NMT_COMMAND_NAMES, "reset communication")

# Heartbeat states (byte 0; bit 7 is the node-guarding toggle and is masked off) by name.
NMT_STATE_NAMES = _NMT["state"]
NMT_BOOTUP = code(NMT_STATE_NAMES, "INITIALISING")  # the boot-up message
NMT_STOPPED = code(NMT_STATE_NAMES, "STOPPED")
NMT_OPERATIONAL = code(NMT_STATE_NAMES, "OPERATIONAL")
NMT_PRE_OPERATIONAL_STATE = code(NMT_STATE_NAMES, "PRE-OPERATIONAL")
# The state a node enters on each node-control command but the resets (which boot it anew).
NMT_COMMAND_STATES: dict[int, int] = {
    NMT_START: NMT_OPERATIONAL,
    NMT_STOP: NMT_STOPPED,
    NMT_PRE_OPERATIONAL: NMT_PRE_OPERATIONAL_STATE,
}


NMT_LAYOUT = Struct("<BB")


def encode_nmt(command: int, node_id: int) -> bytes:
    """NMT node control: command specifier, node id (0 = all nodes)."""
    return NMT_LAYOUT.pack(command, node_id)


def decode_nmt(data: bytes | bytearray) -> tuple[int, int]:
    """(command specifier, node id) of an NMT node-control frame."""
    expect(data, 2, "NMT")
    return NMT_LAYOUT.unpack(data)


def encode_heartbeat(state: int) -> bytes:
    return bytes((state,))


def decode_heartbeat(data: bytes | bytearray) -> int:
    """The NMT state of a heartbeat (bit 7, the node-guarding toggle, masked off)."""
    expect(data, 1, "heartbeat")
    return data[0] & 0x7F


def nmt_frame(command: int, node_id: int) -> can.Message:
    return frame(COB_NMT, encode_nmt(command, node_id))


def heartbeat_frame(node_id: int, state: int, timestamp: float = 0.0) -> can.Message:
    return frame(COB_HEARTBEAT + node_id, encode_heartbeat(state), timestamp)


__all__ = ["NMT_BOOTUP", "NMT_COMMAND_NAMES", "NMT_COMMAND_STATES", "NMT_LAYOUT", "NMT_OPERATIONAL",
           "NMT_PRE_OPERATIONAL", "NMT_PRE_OPERATIONAL_STATE", "NMT_RESET_COMMUNICATION",
           "NMT_RESET_NODE", "NMT_START", "NMT_STATE_NAMES", "NMT_STOP", "NMT_STOPPED",
           "decode_heartbeat", "decode_nmt", "encode_heartbeat", "encode_nmt", "heartbeat_frame",
           "nmt_frame"]
