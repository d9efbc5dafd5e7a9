"""What is on a bus, from listening alone (``hil probe``).

Pure: :class:`Census` is fed received frames and a duration, and reports. Every driver kind
(:mod:`drivers.registry`) contributes a listener that recognises its nodes (by their heartbeat,
its firmware from what they send) and decodes their state and errors; a frame that can only be
one kind's is given to no other. Kinds whose recognition is certain go first, and an id a node
they heard accounts for is that node's, not another protocol's. Ids no heard node accounts for
are reported as unexpected, with the likeliest reason.

Bus load counts each frame's bits without stuffing (standard data frame 47 + 8 DLC bits with
the interframe space, extended 67 + 8 DLC, remote frames carry no data) and, as an upper bound,
with the most stuff bits the frame could need.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any

import can

from drivers import registry
from drivers.registry import DriverKind, Heard, Wheel

from ..core.busload import bus_bits


def frame_bits(msg: can.Message) -> tuple[int, int]:
    """(nominal, worst case with stuff bits) bit times of a classic CAN frame on the bus."""
    dlc = 0 if msg.is_remote_frame else min(len(msg.data), 8)
    ext = msg.is_extended_id
    return bus_bits(dlc, ext, stuffed=False), bus_bits(dlc, ext)


class Census:
    def __init__(self, configured: Mapping[str, Mapping[int, str]] | None = None,
                 wheels: Sequence[Wheel] = ()) -> None:
        """``wheels``: the configured wheels, parsed. ``configured``: driver kind -> node id
        -> what the configuration calls it (e.g.
        ``{"kind": {1: "right wheel"}}``). Every registered kind listens, configured or not."""
        self.configured = {k: dict(v) for k, v in (configured or {}).items()}
        kinds = sorted(registry.kinds(), key=lambda k: k.census_order)
        self.listeners = [(k, k.listener(self.configured.get(k.name, {}),
                                         [w for w in wheels if w.driver == k.name]))
                          for k in kinds]
        self.frames = 0
        self.error_frames = 0
        self.bits = 0
        self.bits_worst = 0
        self.ids: Counter[tuple[int, bool]] = Counter()  # (arbitration id, extended)

    def add(self, msg: can.Message) -> None:
        self.frames += 1
        if msg.is_error_frame:
            self.error_frames += 1
            return
        nominal, worst = frame_bits(msg)
        self.bits += nominal
        self.bits_worst += worst
        self.ids[(msg.arbitration_id, msg.is_extended_id)] += 1
        if msg.is_extended_id:
            return
        for _kind, listener in self.listeners:
            if listener.add(msg):
                return

    def report(self, duration: float, bitrate: int) -> dict[str, Any]:
        drivers: list[dict[str, Any]] = []
        owner: dict[int, tuple[DriverKind, Heard]] = {}  # id -> the heard node that owns it
        heard_by_kind: dict[str, set[int]] = {}
        expected: set[int] = set()  # bus-wide ids of the kinds present or configured
        for kind, listener in self.listeners:
            heard = listener.heard(duration, set(owner), self.ids)
            heard_by_kind[kind.name] = {node.node_id for node in heard}
            expected |= listener.bus_ids()
            for node in heard:
                configured_as = node.report.get("configured_as")
                if configured_as:
                    node.line += f"; configured as {configured_as}"
                drivers.append({**node.report, "summary": node.line})
                for i in node.owned:
                    owner.setdefault(i, (kind, node))
        unexpected = []
        for (arb, ext), count in sorted(self.ids.items()):
            if ext:
                unexpected.append({"id": f"0x{arb:08X}", "count": count, "why": "extended id"})
                continue
            found = owner.get(arb)
            if found is not None:
                kind, node = found
                if node.report.get("configured_as"):
                    continue
                why = f"{kind.protocol} node {node.node_id} not in the configuration"
            elif arb in expected:
                continue
            else:
                why = next((w for _k, ls in self.listeners
                            if (w := ls.why_unknown(arb)) is not None),
                           "no known driver's node at this id")
            unexpected.append({"id": f"0x{arb:03X}", "count": count, "why": why})
        missing = [
            {"node_id": i, "configured_as": name}
            for kind, _ in self.listeners
            for i, name in sorted(self.configured.get(kind.name, {}).items())
            if i not in heard_by_kind.get(kind.name, set())
        ]
        bps = self.bits / duration if duration > 0 else 0.0
        worst = self.bits_worst / duration if duration > 0 else 0.0
        return {
            "duration_s": duration,
            "frames": self.frames,
            "error_frames": self.error_frames,
            "drivers": drivers,
            "unexpected_ids": unexpected,
            "missing": missing,
            "load": {
                "bitrate": bitrate,
                "bits_per_s": bps,
                "bits_per_s_worst": worst,
                "fraction": bps / bitrate,
                "fraction_worst": worst / bitrate,
            },
        }
