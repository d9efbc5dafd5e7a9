"""Wire helpers both protocols here use (once, not a copy each): the codec error, length
checks, fixed payload layouts, positive-or-none parameters, timer slack, clamping, a
standard-id frame."""

from __future__ import annotations

import math
from struct import Struct
from typing import Any

import can

from .base import WheelMount


class CodecError(ValueError):
    """A payload has the wrong length for its message."""


def expect(data: bytes | bytearray, size: int, what: str) -> None:
    if len(data) != size:
        raise CodecError(f"{what}: expected {size} bytes, got {len(data)}")


class Layout:
    """One message's payload: a little-endian :mod:`struct` format, zero padded to ``size``
    bytes (default: the format's own). Decoding refuses any other length with a
    :class:`CodecError` naming the message ``what``; with ``at_least``, any frame at least as
    long as the format is read (for firmwares that read only the first bytes)."""

    def __init__(self, fmt: str, what: str, size: int | None = None, *,
                 at_least: bool = False) -> None:
        self.struct = Struct(fmt)
        self.size = self.struct.size if size is None else size
        self.what = what
        self.at_least = at_least
        self._padding = bytes(self.size - self.struct.size)

    def pack(self, *values: Any) -> bytes:
        return self.struct.pack(*values) + self._padding

    def unpack(self, data: bytes | bytearray) -> Any:
        """The format's fields, as a tuple (floats as found, NaN included)."""
        if self.at_least:
            if len(data) < self.struct.size:
                raise CodecError(f"{self.what}: expected {self.struct.size} bytes, got {len(data)}")
        else:
            expect(data, self.size, self.what)
        return self.struct.unpack_from(data)


def positive_or_none(value: float | None, what: str) -> float | None:
    if value is None:
        return None
    if not (value > 0):  # also refuses NaN
        raise ValueError(f"{what} must be positive, got {value}")
    return float(value)


RATE_EPS = 1e-9  # so that a 10 ms rate ticked every 5 ms is not lost to float rounding


def clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def motor_setpoint(mount: WheelMount, mode: str, value: float, torque_limit: float | None,
                   vel_limit: float | None) -> float:
    """A wheel command (N m or rad/s; non-finite: 0) on the motor side (N m or turns/s),
    clamped to the host's limit; an overflow through the gear gives 0."""
    if not math.isfinite(value):
        value = 0.0
    if mode == "torque":
        motor, limit = mount.motor_torque(value), torque_limit
    else:
        motor, limit = mount.motor_turns_per_s(value), vel_limit
    if not math.isfinite(motor):  # overflow through the gear: as good as garbage
        return 0.0
    if limit is not None:
        motor = limit if motor > limit else -limit if motor < -limit else motor
    return motor + 0.0  # a mirrored mount makes -0.0 of zero; put plain zero bytes on the wire


def frame(arb: int, data: bytes, timestamp: float = 0.0) -> can.Message:
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False, timestamp=timestamp)
