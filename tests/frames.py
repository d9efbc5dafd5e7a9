"""What the codec tests share: frames written out by hand, and the wheel mounts they decode with.

Expected frames are spelled out from the protocols' references as hex text, never produced by
the codec under test."""

from __future__ import annotations

import can

from drivers.base import WheelMount

PLAIN = WheelMount()
MIRRORED_GEARED = WheelMount(direction=-1, gear_ratio=2.0)


def frame(arb: int, hexdata: str = "", *, rtr: bool = False, ext: bool = False,
          stamp: float = 0.0, dlc: int | None = None) -> can.Message:
    """The frame with id ``arb`` and data ``hexdata`` (``"0105"``); ``dlc`` defaults to the data's
    length (a remote frame gives the length it asks for)."""
    data = bytes.fromhex(hexdata)
    return can.Message(arbitration_id=arb, data=data, is_extended_id=ext, is_remote_frame=rtr,
                       timestamp=stamp, dlc=len(data) if dlc is None else dlc)
