"""``driver: cia402``: CANopen CiA 402 drives (cyclic synchronous torque / velocity) as a
registry kind."""

from __future__ import annotations

import math
import random
import struct
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

import can

from .. import registry
from ..registry import DeviceSettings, DriverKind, Traffic, Wheel
from . import (
    CANOPEN_BUS_IDS,
    CANOPEN_NODE_CODES,
    COB_EMCY,
    COB_HEARTBEAT,
    COB_RPDO,
    COB_SDO_REQUEST,
    COB_TPDO,
    NMT_BOOTUP,
    NMT_STATE_NAMES,
    NODE_ID_MAX,
    NODE_ID_MIN,
    OD_TARGET_TORQUE,
    OD_TARGET_VELOCITY,
    RPDO1_TORQUE,
    RPDO1_VELOCITY,
    SDO_CCS_DOWNLOAD,
    TPDO1_STATUS_POSITION,
    TPDO2_VELOCITY_TORQUE,
    Cia402Device,
    Cia402Host,
    Cia402Scaling,
    Emcy,
    canopen_ids,
    decode_emcy,
    decode_sdo,
    sync_frame,
)

_TURN = 2.0 * math.pi
_I16 = struct.Struct("<h")
_I32 = struct.Struct("<i")
EMCY_KEPT = 5
# The producer heartbeat time the bridge writes to the drive (0x1017) when the robot file
# leaves wheels.<side>.heartbeat_ms out [ms].
DEFAULT_HEARTBEAT_MS = 100


@dataclass(frozen=True)
class Cia402Params:
    scaling: Cia402Scaling
    heartbeat_ms: int


@dataclass
class _NodeSeen:
    node_id: int
    heartbeats: int = 0  # boot-up messages included
    bootups: int = 0
    state: int | None = None


@dataclass
class _EmcySeen:
    """8-byte frames at 0x081..0x0FF, read as EMCY: they are, if that node is a CANopen one."""

    count: int = 0
    recent: list[Emcy] = field(default_factory=list)


class _Listener(registry.Listener):
    """CANopen nodes by their heartbeat (``0x700 + node``, 1 byte: an NMT state, or 0x00 for
    the boot-up message); their EMCY (``0x080 + node``, 8 bytes) decoded."""

    def __init__(self, configured: Mapping[int, str]) -> None:
        self.configured = dict(configured)
        self.nodes: dict[int, _NodeSeen] = {}
        self.emcy: dict[int, _EmcySeen] = {}

    def add(self, msg: can.Message) -> bool:
        if msg.is_remote_frame:
            return False
        arb, data = msg.arbitration_id, bytes(msg.data)
        if (COB_HEARTBEAT < arb <= COB_HEARTBEAT + NODE_ID_MAX and len(data) == 1
                and data[0] & 0x7F in NMT_STATE_NAMES):
            node = arb - COB_HEARTBEAT
            c = self.nodes.get(node)
            if c is None:
                c = self.nodes[node] = _NodeSeen(node)
            c.heartbeats += 1
            c.state = data[0] & 0x7F
            if c.state == NMT_BOOTUP:
                c.bootups += 1
            return True  # nothing else looks like this
        if COB_EMCY < arb <= COB_EMCY + NODE_ID_MAX and len(data) == 8:
            e = self.emcy.get(arb - COB_EMCY)
            if e is None:
                e = self.emcy[arb - COB_EMCY] = _EmcySeen()
            e.count += 1
            e.recent = [*e.recent[-(EMCY_KEPT - 1):], decode_emcy(data)]
        return False  # an EMCY candidate may still be another protocol's frame

    def bus_ids(self) -> set[int]:
        return set(CANOPEN_BUS_IDS) if self.nodes or self.configured else set()

    def heard(self, duration: float, taken: set[int],
              ids: Counter[tuple[int, bool]]) -> list[registry.Heard]:
        out = []
        for node_id in sorted(self.nodes):
            c = self.nodes[node_id]
            e = self.emcy.get(node_id, _EmcySeen())
            last = e.recent[-1] if e.recent else None
            pdos = sum(ids[(code + node_id, False)] for code in COB_TPDO)
            state = c.state if c.state is not None else NMT_BOOTUP
            d = {
                "node_id": node_id,
                "protocol": "canopen",
                "configured_as": self.configured.get(node_id),
                # A boot-up message ends in pre-operational.
                "nmt_state": "PRE-OPERATIONAL (boot-up)"
                if state == NMT_BOOTUP
                else NMT_STATE_NAMES[state],
                "bootups": c.bootups,
                "emcy_count": e.count,
                "emcy": [x.text() for x in e.recent],
                # An EMCY with code 0 is the drive's "error reset or no error".
                "errors": [last.text()] if last is not None and last.code else [],
                "heartbeat_hz": c.heartbeats / duration if duration > 0 else None,
                "tpdo_hz": pdos / duration if duration > 0 else None,
            }
            errors = ", ".join(x.text() for x in e.recent[-1:] if x.code) or "no EMCY error"
            seen = f", {e.count} EMCY" if e.count else ""
            boots = f", {c.bootups} boot-up" if c.bootups else ""
            line = (f"node {node_id:2d}: CANopen, NMT {d['nmt_state']}, {errors}{seen}{boots}; "
                    f"heartbeat {d['heartbeat_hz'] or 0.0:.0f} Hz, "
                    f"TPDO {d['tpdo_hz'] or 0.0:.0f} Hz")
            owned = {code + node_id for code in CANOPEN_NODE_CODES}
            out.append(registry.Heard(node_id, d, line, owned))
        return out


def _positive_number(v: Any) -> str | None:
    return None if v > 0 else f"must be > 0, got {v}"


def _heartbeat_range(v: Any) -> str | None:
    return None if 1 <= v <= 0xFFFF else f"must be 1..65535 [ms], got {v}"


class Cia402Kind(DriverKind):
    name = "cia402"
    protocol = "CANopen"
    node_ids = (NODE_ID_MIN, NODE_ID_MAX)
    census_order = 100  # heartbeats are certain: before ODrive's overlapping ids
    fields: ClassVar[Mapping[str, registry.WheelField]] = {
        "increments_per_rev": registry.WheelField(
            "float", "CiA 402: 0x6064 position increments per motor turn", _positive_number),
        "velocity_units_per_rev_s": registry.WheelField(
            "float", "CiA 402: 0x606C/0x60FF units per motor turn/s (60 = rpm)",
            _positive_number),
        "rated_torque_mnm": registry.WheelField(
            "float", "CiA 402: 0x6076 motor rated torque [mN m]", _positive_number),
        "heartbeat_ms": registry.WheelField(
            "int", "CiA 402: producer heartbeat time the bridge writes to 0x1017 [ms] "
            f"(default {DEFAULT_HEARTBEAT_MS})", _heartbeat_range),
    }
    _required = ("increments_per_rev", "velocity_units_per_rev_s", "rated_torque_mnm")

    def __init__(self) -> None:
        self._sync = [sync_frame()]  # the same frame every cycle: built once, off the loop

    def parse(self, wheel: Mapping[str, Any], base_dir: str | None = None) -> Cia402Params:
        super().parse(wheel, base_dir)
        for key in self._required:
            if wheel.get(key) is None:
                raise registry.WheelConfigError(key, f"required for a cia402 wheel "
                                                f"({self.fields[key].doc})")
        hb = wheel.get("heartbeat_ms")
        return Cia402Params(
            Cia402Scaling(wheel["increments_per_rev"], wheel["velocity_units_per_rev_s"],
                          wheel["rated_torque_mnm"]),
            DEFAULT_HEARTBEAT_MS if hb is None else int(hb),
        )

    def make_host(self, wheel: Wheel, limits: registry.HostLimits) -> Cia402Host:
        """``answer_timeout``: each SDO of the bring-up may take it (at least 50 ms), the
        heartbeat twice it (at least three producer times); the 402 phase of the bring-up
        half of ``arm_timeout``, at least 0.5 s."""
        p: Cia402Params = wheel.params
        s, late = p.scaling, limits.answer_timeout
        return Cia402Host(
            wheel.node_id,
            wheel.mount,
            **asdict(s),  # the scaling's numbers, named as both ends take them
            control_period=limits.control_period,
            heartbeat_ms=p.heartbeat_ms,
            heartbeat_timeout=max(3e-3 * p.heartbeat_ms, 2.0 * late),
            torque_limit=limits.torque_nm,
            vel_limit=limits.turns_per_s,
            sdo_timeout=max(0.05, late),
            enable_timeout=max(0.5, 0.5 * limits.arm_timeout),
        )

    def make_device(self, wheel: Wheel, settings: DeviceSettings) -> Cia402Device:
        """``plant.watchdog_timeout`` is the drive's SYNC timeout (quick stop and EMCY 0x8100
        when SYNC stops), ``plant.heartbeat_rate_ms`` its stored producer heartbeat time (so
        that a bridge started after the drive hears it; the bridge writes 0x1017 anew)."""
        s: Cia402Scaling = wheel.params.scaling
        return Cia402Device(
            wheel.node_id,
            **asdict(s),
            torque_limit_nm=settings.torque_limit_nm,
            vel_limit_turns_s=settings.vel_limit_turns_s,
            sync_timeout_s=settings.watchdog_timeout_s,
            heartbeat_ms=round(settings.heartbeat_rate_ms),
        )

    def can_ids(self, wheel: Wheel, bus_wide: bool = True) -> dict[int, str]:
        return canopen_ids(wheel.node_id, bus_wide)

    def rx_filters(self, wheels: Sequence[Wheel]) -> list[dict[str, int | bool]]:
        """Every function code of the node (the low 7 bits of the id are the node id) and the
        bus-wide NMT and SYNC."""
        out: list[dict[str, int | bool]] = [
            {"can_id": w.node_id, "can_mask": 0x07F, "extended": False} for w in wheels]
        if wheels:
            out += [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in CANOPEN_BUS_IDS]
        return out

    def cycle_frames(self, wheels: Sequence[Wheel]) -> list[can.Message]:
        """SYNC, once per control cycle for the whole bus (the bus has one SYNC producer)."""
        return self._sync if wheels else []

    def streams(self, wheel: Wheel, settings: DeviceSettings, mode: str) -> list[Traffic]:
        """RPDO1 every cycle; TPDO1 and TPDO2 on every SYNC; the heartbeat the bridge sets."""
        node, per_cycle = f"node {wheel.node_id}", 1 / settings.control_period
        rpdo = RPDO1_TORQUE if mode == "torque" else RPDO1_VELOCITY
        hb = wheel.params.heartbeat_ms
        return [
            Traffic(f"{node} RPDO1 ({mode})", "to drivers", rpdo.size, per_cycle),
            Traffic(f"{node} TPDO1 (statusword, position)", "from drivers",
                    TPDO1_STATUS_POSITION.size, per_cycle),
            Traffic(f"{node} TPDO2 (velocity, torque)", "from drivers",
                    TPDO2_VELOCITY_TORQUE.size, per_cycle),
            Traffic(f"{node} heartbeat", "from drivers", 1, 1000.0 / hb),
        ]

    def bus_streams(self, wheels: Sequence[Wheel], period: float) -> list[Traffic]:
        return [Traffic("SYNC", "sync", len(m.data), 1 / period) for m in self.cycle_frames(wheels)]

    def decode_command(self, wheels: Sequence[Wheel], arbitration_id: int,
                       data: bytes) -> registry.Command | None:
        """RPDO1 (controlword + target torque per mille, 4 bytes, or + target velocity, 6
        bytes, as the bridge maps it) and expedited SDO downloads of 0x6071 / 0x60FF, of the
        configured nodes (whose units are known)."""
        node = arbitration_id & 0x7F
        wheel = next((w for w in wheels if w.node_id == node), None)
        if wheel is None:
            return None
        s: Cia402Scaling = wheel.params.scaling
        if arbitration_id == COB_RPDO[0] + node:
            if len(data) == RPDO1_TORQUE.size:
                return registry.Command(node, "torque", s.torque_nm(RPDO1_TORQUE.unpack(data)[1]),
                                        "cia402 rpdo1", resolution=s.torque_nm(1))
            if len(data) == RPDO1_VELOCITY.size:
                return registry.Command(node, "velocity",
                                        s.turns_per_s(RPDO1_VELOCITY.unpack(data)[1]) * _TURN,
                                        "cia402 rpdo1", resolution=s.turns_per_s(1) * _TURN)
            raise registry.CommandFrameError(f"RPDO1 of node {node}: {len(data)} bytes",
                                             "cia402 rpdo1")
        if arbitration_id != COB_SDO_REQUEST + node:
            return None
        try:
            sdo = decode_sdo(data)
        except ValueError as e:
            raise registry.CommandFrameError(str(e), "cia402 sdo target") from None
        if sdo.command != SDO_CCS_DOWNLOAD or sdo.index not in (OD_TARGET_TORQUE,
                                                                 OD_TARGET_VELOCITY):
            return None
        if sdo.index == OD_TARGET_TORQUE:
            if len(sdo.data) != _I16.size:
                raise registry.CommandFrameError(
                    f"0x6071 download of node {node}: {len(sdo.data)} bytes", "cia402 sdo target")
            return registry.Command(node, "torque", s.torque_nm(_I16.unpack(sdo.data)[0]),
                                    "cia402 sdo target")
        if len(sdo.data) != _I32.size:
            raise registry.CommandFrameError(
                f"0x60FF download of node {node}: {len(sdo.data)} bytes", "cia402 sdo target")
        return registry.Command(node, "velocity", s.turns_per_s(_I32.unpack(sdo.data)[0]) * _TURN,
                                "cia402 sdo target")

    def listener(self, configured: Mapping[int, str],
                 wheels: Sequence[Wheel] = ()) -> _Listener:
        return _Listener(configured)

    def malformed(self, wheel: Wheel, what: str, stranger: int,
                  rng: random.Random) -> tuple[int, bytes, bool, bool]:
        """TPDO2 (velocity, torque) of the node, broken; TPDO4 (not mapped) as the unknown."""
        node = wheel.node_id
        tpdo2 = COB_TPDO[1] + node
        cases = {
            "dlc": (tpdo2, bytes(3), False, False),
            "nonfinite": (tpdo2, bytes(2), False, False),  # integers only: a short frame
            "unknown_cmd": (COB_TPDO[3] + node, bytes(8), False, False),
            "other_node": (COB_TPDO[1] + stranger, bytes(6), False, False),
            "extended": (tpdo2 | (0x1F << 11), bytes(6), True, False),
            "rtr": (tpdo2, b"", False, True),
        }
        return cases[what]

    def absent_text(self, wheel: Wheel, timeout: float, where: str) -> str:
        return (f"{wheel.label}: no heartbeat (id 0x{COB_HEARTBEAT + wheel.node_id:03X}) "
                f"within {timeout:g} s: is it powered, wired{where}, configured with node id "
                f"{wheel.node_id} and a producer heartbeat time (0x1017, docs/bringup.md)?")


KIND = Cia402Kind()
