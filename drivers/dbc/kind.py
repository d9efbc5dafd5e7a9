"""``driver: dbc``: any simple CAN motor driver, its wire format read from a DBC file through
cantools and a mapping in the robot file (:mod:`drivers.dbc.mapping`)."""

from __future__ import annotations

import math
import random
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import can

from .. import registry
from ..registry import DeviceSettings, DriverKind, Traffic, Wheel
from .device import DbcDevice
from .host import DbcCodec, DbcHost
from .mapping import DbcMapping, check_command_range, load_mapping

_TURN = 2.0 * math.pi


class _Listener(registry.Listener):
    """The configured DBC nodes, by their state message."""

    def __init__(self, configured: Mapping[int, str], wheels: Sequence[Wheel]) -> None:
        self.configured = dict(configured)
        self.codecs = {w.node_id: DbcCodec(w.params, w.node_id) for w in wheels}
        self._state_ids = {c.can_id(c.m.state.message): n for n, c in self.codecs.items()}
        self.seen: dict[int, tuple[int, int]] = {}  # node -> (count, last state value)

    def add(self, msg: can.Message) -> bool:
        node = self._state_ids.get(msg.arbitration_id)
        if node is None or msg.is_remote_frame:
            return False
        found = self.codecs[node].decode(msg)
        if found is None:
            return False
        st = self.codecs[node].m.state
        count, _ = self.seen.get(node, (0, 0))
        self.seen[node] = (count + 1, int(found[1][st.signal]))
        return True

    def heard(self, duration: float, taken: set[int],
              ids: Counter[tuple[int, bool]]) -> list[registry.Heard]:
        out = []
        for node, (count, state) in sorted(self.seen.items()):
            codec = self.codecs[node]
            hz = count / duration if duration > 0 else 0.0
            d = {"node_id": node, "protocol": "dbc", "configured_as": self.configured.get(node),
                 "dbc": codec.m.path.name, "state": state, "heartbeat_hz": hz}
            line = f"node {node:2d}: DBC {codec.m.path.name}, state {state}; heartbeat {hz:.0f} Hz"
            out.append(registry.Heard(node, d, line, set(codec.ids())))
        return out


class DbcKind(DriverKind):
    name = "dbc"
    protocol = "DBC"
    census_order = 150  # configured nodes only: before the protocols that guess
    fields: ClassVar[Mapping[str, registry.WheelField]] = {
        "dbc": registry.WheelField("str", "dbc: the DBC file describing the driver (relative "
                                   "to the robot file)"),
        "mapping": registry.WheelField("mapping", "dbc: which messages and signals are what "
                                       "(drivers/dbc/mapping.py)"),
    }

    def parse(self, wheel: Mapping[str, Any], base_dir: str | None = None) -> DbcMapping:
        m = load_mapping(wheel.get("dbc"), wheel.get("mapping"), base_dir)
        top = m.max_node()
        if not 0 <= wheel["node_id"] <= top:
            raise registry.WheelConfigError(
                "node_id", f"{m.path.name} with node_id_shift {m.shift}: node ids are 0..{top} "
                f"(11-bit ids), got {wheel['node_id']}")
        return m

    def check(self, wheel: Wheel, limits: registry.HostLimits) -> None:
        check_command_range(wheel.params, limits.torque_nm, limits.turns_per_s)

    def make_host(self, wheel: Wheel, limits: registry.HostLimits) -> DbcHost:
        return DbcHost(wheel.params, wheel.node_id, wheel.mount, torque_limit=limits.torque_nm,
                       vel_limit=limits.turns_per_s)

    def make_device(self, wheel: Wheel, settings: DeviceSettings) -> DbcDevice:
        s = settings
        return DbcDevice(wheel.params, wheel.node_id, heartbeat_rate_ms=s.heartbeat_rate_ms,
                         encoder_rate_ms=s.encoder_rate_ms, torques_rate_ms=s.torques_rate_ms,
                         watchdog_timeout_s=s.watchdog_timeout_s,
                         torque_limit_nm=s.torque_limit_nm,
                         vel_limit_turns_s=s.vel_limit_turns_s)

    def can_ids(self, wheel: Wheel, bus_wide: bool = True) -> dict[int, str]:
        codec = DbcCodec(wheel.params, wheel.node_id)
        return {i: f"{name} of node {wheel.node_id} ({wheel.params.path.name})"
                for i, name in codec.ids().items()}

    def decode_command(self, wheels: Sequence[Wheel], arbitration_id: int,
                       data: bytes) -> registry.Command | None:
        for w in wheels:
            codec = DbcCodec(w.params, w.node_id)
            msg = codec.message_at(arbitration_id)
            if msg is None:
                continue
            for mode, sm in w.params.command.items():
                if sm.message != msg.name:
                    continue
                if len(data) != msg.length:
                    from ..registry import CommandFrameError

                    raise CommandFrameError(f"{msg.name}: {len(data)} bytes", f"dbc {mode}")
                value = float(msg.decode(data, decode_choices=False)[sm.signal]) / sm.per_unit
                what = "torque" if mode == "torque" else "velocity"
                si = value if mode == "torque" else value * _TURN
                return registry.Command(w.node_id, what, si, f"dbc {mode}")
        return None

    def streams(self, wheel: Wheel, settings: DeviceSettings, mode: str) -> list[Traffic]:
        m: DbcMapping = wheel.params
        node = f"node {wheel.node_id}"

        def length(name: str) -> int:
            return int(m.message(name).length)

        def per_s(rate_ms: float) -> float:
            return 1000.0 / rate_ms if rate_ms > 0 else 0.0

        out = []
        if mode in m.command:
            sm = m.command[mode]
            out.append(Traffic(f"{node} {sm.message}", "to drivers", length(sm.message),
                               1 / settings.control_period))
        for name in dict.fromkeys((m.feedback["position"].message,
                                   m.feedback["velocity"].message)):
            out.append(Traffic(f"{node} {name}", "from drivers", length(name),
                               per_s(settings.encoder_rate_ms)))
        tq = m.feedback.get("torque")
        if tq is not None:
            out.append(Traffic(f"{node} {tq.message}", "from drivers", length(tq.message),
                               per_s(settings.torques_rate_ms)))
        out.append(Traffic(f"{node} {m.state.message}", "from drivers", length(m.state.message),
                           per_s(settings.heartbeat_rate_ms)))
        return [t for t in out if t.per_s > 0]

    def listener(self, configured: Mapping[int, str],
                 wheels: Sequence[Wheel] = ()) -> _Listener:
        return _Listener(configured, wheels)

    def malformed(self, wheel: Wheel, what: str, stranger: int,
                  rng: random.Random) -> tuple[int, bytes, bool, bool]:
        """The position feedback message of the node: short, NaN where its signal is a float
        (else short too), at an id no message has, from another node, extended, a request."""
        m: DbcMapping = wheel.params
        codec = DbcCodec(m, wheel.node_id)
        pos = m.feedback["position"]
        good = codec.frame(pos.message, {})
        arb, data = good.arbitration_id, bytes(good.data)
        signal = next(s for s in m.message(pos.message).signals if s.name == pos.signal)
        nonfinite = (codec.frame(pos.message, {pos.signal: math.nan}).data
                     if signal.is_float else data[:-1])
        used = set(codec.ids())
        unknown = next(i for i in range(0x7FF, -1, -1) if i not in used)
        other = DbcCodec(m, stranger).can_id(pos.message) & 0x7FF
        cases = {
            "dlc": (arb, data[:-1] if data else b"\x00", False, False),
            "nonfinite": (arb, bytes(nonfinite), False, False),
            "unknown_cmd": (unknown, bytes(8), False, False),
            "other_node": (other, data, False, False),
            "extended": (arb | (0x1F << 11), data, True, False),
            "rtr": (arb, b"", False, True),
        }
        return cases[what]


KIND = DbcKind()
