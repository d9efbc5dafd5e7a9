"""CiA 301 SYNC: the bus master's cycle frame."""

from __future__ import annotations

import can

from ..wire import frame
from .ids import COB_SYNC


def sync_frame(counter: int | None = None, timestamp: float = 0.0) -> can.Message:
    """The SYNC object (id 0x080): no data, or the 1-byte counter when 0x1019 enables it.

    Only one node on a bus produces SYNC: the bridge, once per cycle, for every drive.
    """
    data = b"" if counter is None else bytes((counter & 0xFF,))
    return frame(COB_SYNC, data, timestamp)


__all__ = ["sync_frame"]
