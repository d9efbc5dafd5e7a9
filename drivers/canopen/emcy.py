"""CiA 301 emergency messages: error codes, the error register, the EMCY frame."""

from __future__ import annotations

from struct import Struct
from typing import NamedTuple

import can

from .. import tables
from ..wire import expect, frame
from .ids import COB_EMCY

# EMCY error codes (CiA 301 classes and the codes drives commonly send).
EMCY_SYNC_TIMEOUT = 0x8100  # "communication", as CANopenNode reports a SYNC timeout
EMCY_OVERSPEED = 0x8400
EMCY_CODES = tables.load("drivers.canopen", "emcy.yaml")["emcy_code"]

# Error register 0x1001 bits.
ERR_GENERIC = 0x01
ERR_CURRENT = 0x02
ERR_VOLTAGE = 0x04
ERR_TEMPERATURE = 0x08
ERR_COMMUNICATION = 0x10
ERR_PROFILE = 0x20
ERR_MANUFACTURER = 0x80


def emcy_text(code: int) -> str:
    """The meaning of an EMCY error code: the code's own, else its class's (``0x23xx``)."""
    if code in EMCY_CODES:
        return EMCY_CODES[code]
    for mask in (0xFFF0, 0xFF00, 0xF000):
        if code & mask in EMCY_CODES and code & mask:
            return EMCY_CODES[code & mask]
    return "unknown error code"


def error_register_for(code: int) -> int:
    """The error register bits a drive sets along with EMCY ``code`` (0 for a reset)."""
    if code == 0:
        return 0
    bits = ERR_GENERIC
    top = code >> 12
    if top == 0x2:
        bits |= ERR_CURRENT
    elif top == 0x3:
        bits |= ERR_VOLTAGE
    elif top == 0x4:
        bits |= ERR_TEMPERATURE
    elif code >> 8 in (0x81, 0x82):  # communication and protocol (PDO, SYNC) errors
        bits |= ERR_COMMUNICATION
    elif top == 0x8:
        bits |= ERR_PROFILE
    elif top == 0xF:
        bits |= ERR_MANUFACTURER
    return bits


EMCY_LAYOUT = Struct("<HB5s")


class Emcy(NamedTuple):
    code: int
    register: int
    manufacturer: bytes

    def text(self) -> str:
        return (f"EMCY 0x{self.code:04X} {emcy_text(self.code)} "
                f"(error register 0x{self.register:02X})")


def encode_emcy(code: int, register: int, manufacturer: bytes = b"") -> bytes:
    if len(manufacturer) > 5:
        raise ValueError("EMCY manufacturer-specific field is 5 bytes at most")
    return EMCY_LAYOUT.pack(code, register, manufacturer.ljust(5, b"\x00"))


def decode_emcy(data: bytes | bytearray) -> Emcy:
    expect(data, 8, "EMCY")
    code, register, manufacturer = EMCY_LAYOUT.unpack(data)
    return Emcy(code, register, manufacturer)


def emcy_frame(node_id: int, code: int, register: int, manufacturer: bytes = b"",
               timestamp: float = 0.0) -> can.Message:
    return frame(COB_EMCY + node_id, encode_emcy(code, register, manufacturer), timestamp)


__all__ = ["EMCY_CODES", "EMCY_LAYOUT", "EMCY_OVERSPEED", "EMCY_SYNC_TIMEOUT", "ERR_COMMUNICATION",
           "ERR_CURRENT", "ERR_GENERIC", "ERR_MANUFACTURER", "ERR_PROFILE", "ERR_TEMPERATURE",
           "ERR_VOLTAGE", "Emcy", "decode_emcy", "emcy_frame", "emcy_text", "encode_emcy",
           "error_register_for"]
