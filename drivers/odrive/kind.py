"""``driver: odrive``: ODrive CAN Simple (firmware 0.6 and 0.5) as a registry kind."""

from __future__ import annotations

import math
import random
import struct
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import can

from .. import registry
from ..registry import DeviceSettings, DriverKind, Traffic, Wheel
from . import (
    AXIS_ERRORS_05,
    CMD_GET_ENCODER_ESTIMATES,
    CMD_GET_TORQUES,
    CMD_HEARTBEAT,
    CMD_MASK,
    CMD_SET_INPUT_POS,
    CMD_SET_INPUT_TORQUE,
    CMD_SET_INPUT_VEL,
    FIRMWARES,
    NODE_ID_MAX,
    NODE_MASK,
    ODRIVE_ERRORS,
    CodecError,
    OdriveDevice,
    OdriveHost,
    arbitration_id,
    axis_state_name,
    decode_heartbeat,
    decode_heartbeat_v05,
    decode_set_input_torque,
    decode_set_input_vel,
    error_names,
    normalise_firmware,
    split_id,
)
from .protocol import COMMAND_NAMES_BY_FIRMWARE

_TURN = 2.0 * math.pi
_POS = struct.Struct("<fhh")  # Set_Input_Pos: position [turns], vel_ff, torque_ff (scaled)
_UNUSED_CMD = 0x1F
# CAN Simple data lengths of the cyclic frames: Set_Input_Torque 8 bytes as the DBCs give it (one
# float32 and padding), Set_Input_Vel two float32;
# encoder estimates and torques two float32 each; heartbeat 8 bytes.
DLC = {"torque": 8, "velocity": 8, "encoder": 8, "torques": 8, "heartbeat": 8}


@dataclass
class _NodeSeen:
    node_id: int
    heartbeats: int = 0
    encoder: int = 0
    torques: int = 0
    other: Counter[int] = field(default_factory=Counter)
    last_heartbeat: bytes | None = None
    hb_05_votes: int = 0
    hb_06_votes: int = 0


class _Listener(registry.Listener):
    """ODrive nodes by their heartbeat (``node << 5 | 0x01``, 8 bytes). The firmware family
    from the heartbeat's layout (0.5 puts trajectory_done in bit 7 of byte 7 and error flags
    in bits 0-2; 0.6 trajectory_done in byte 6 and zero in byte 7) and from cyclic Get_Torques
    (0x1C, 8 bytes, unrequested), which only 0.6 sends."""

    def __init__(self, configured: Mapping[int, str]) -> None:
        self.configured = dict(configured)
        self.nodes: dict[int, _NodeSeen] = {}
        self.rtr_torques = False

    def add(self, msg: can.Message) -> bool:
        node_id, cmd = split_id(msg.arbitration_id)
        if msg.is_remote_frame:
            if cmd == CMD_GET_TORQUES:
                self.rtr_torques = True
            return False
        n = self.nodes.get(node_id)
        if n is None:
            n = self.nodes[node_id] = _NodeSeen(node_id)
        data = bytes(msg.data)
        if cmd == CMD_HEARTBEAT and len(data) == 8:
            n.heartbeats += 1
            n.last_heartbeat = data
            if data[7] & 0x80 or data[7] & 0x01:
                n.hb_05_votes += 1
            elif data[7] == 0 and data[6] == 0x01:
                n.hb_06_votes += 1
        elif cmd == CMD_GET_ENCODER_ESTIMATES and len(data) == 8:
            n.encoder += 1
        elif cmd == CMD_GET_TORQUES and len(data) == 8:
            n.torques += 1
        else:
            n.other[cmd] += 1
        return False

    def _firmware(self, n: _NodeSeen) -> tuple[str | None, str]:
        if n.hb_05_votes > n.hb_06_votes:
            return "0.5", "heartbeat layout (trajectory_done in byte 7)"
        if n.torques and not self.rtr_torques:
            return "0.6", "cyclic Get_Torques"
        if n.hb_06_votes:
            return "0.6", "heartbeat layout (trajectory_done in byte 6)"
        return None, "heartbeat layout ambiguous"

    def heard(self, duration: float, taken: set[int],
              ids: Counter[tuple[int, bool]]) -> list[registry.Heard]:
        out = []
        for node_id in sorted(self.nodes):
            n = self.nodes[node_id]
            if not n.heartbeats or (node_id << 5 | CMD_HEARTBEAT) in taken:
                continue  # (another protocol's node's frame at this ODrive's heartbeat id)
            firmware, why = self._firmware(n)
            hb = n.last_heartbeat
            assert hb is not None
            if firmware == "0.5":
                h5 = decode_heartbeat_v05(hb)
                state, err = h5.axis_state, h5.axis_error
                errors = error_names(err, AXIS_ERRORS_05)
                for flag, name in (
                    (h5.motor_error_flag, "MOTOR_ERROR"),
                    (h5.encoder_error_flag, "ENCODER_ERROR"),
                    (h5.controller_error_flag, "CONTROLLER_ERROR"),
                ):
                    if flag:
                        errors.append(name)
            else:
                h6 = decode_heartbeat(hb)
                state, err = h6.axis_state, h6.axis_error
                errors = error_names(err, ODRIVE_ERRORS)
            d = {
                "node_id": node_id,
                "protocol": "odrive",
                "configured_as": self.configured.get(node_id),
                "firmware_guess": firmware,
                "firmware_evidence": why,
                "axis_state": axis_state_name(state),
                "axis_error": err,
                "errors": errors,
                "heartbeat_hz": _rate(n.heartbeats, duration),
                "encoder_hz": _rate(n.encoder, duration),
                "torques_hz": _rate(n.torques, duration),
            }
            hz = d["heartbeat_hz"] or 0.0, d["encoder_hz"] or 0.0
            line = (
                f"node {node_id:2d}: ODrive fw {firmware or 'unknown'} ({why}), "
                f"{d['axis_state']}, {', '.join(errors) or 'no errors'}; heartbeat "
                f"{hz[0]:.0f} Hz, encoder {hz[1]:.0f} Hz"
            )
            out.append(registry.Heard(node_id, d, line, {node_id << 5 | c for c in range(32)}))
        return out

    def why_unknown(self, arbitration_id: int) -> str | None:
        node_id = arbitration_id >> 5
        if node_id in self.configured:
            return f"node {node_id} is configured but sends no heartbeat"
        return "no ODrive heartbeat from this node"


def _per_s(rate_ms: float) -> float:
    return 1000.0 / rate_ms if rate_ms > 0 else 0.0


def _rate(count: int, duration: float) -> float | None:
    return count / duration if duration > 0 else None


class OdriveKind(DriverKind):
    name = "odrive"
    protocol = "ODrive"
    node_ids = (0, NODE_ID_MAX)
    census_order = 200  # after kinds whose frames are certain (CANopen heartbeats)

    def parse(self, wheel: Mapping[str, Any], base_dir: str | None = None) -> Any:
        fw = wheel.get("firmware")
        if not isinstance(fw, str) or not any(fw == f or fw.startswith(f + ".")
                                              for f in FIRMWARES):
            raise registry.WheelConfigError("firmware", f"ODrive firmware must be 0.6 or 0.5 (e.g. "
                                            f"\"0.6.10\"), got {fw!r}")
        if normalise_firmware(fw) == "0.6" and wheel["node_id"] == NODE_ID_MAX:
            raise registry.WheelConfigError("node_id", f"ODrive 0.6 node id {NODE_ID_MAX} means "
                                            "\"unaddressed\" (not yet given an id): use "
                                            f"0..{NODE_ID_MAX - 1}")
        return super().parse(wheel, base_dir)

    def make_host(self, wheel: Wheel, limits: registry.HostLimits) -> OdriveHost:
        return OdriveHost(wheel.node_id, wheel.mount, wheel.firmware,
                          torque_limit=limits.torque_nm, vel_limit=limits.turns_per_s)

    def make_device(self, wheel: Wheel, settings: DeviceSettings) -> OdriveDevice:
        s = settings
        return OdriveDevice(
            wheel.node_id,
            wheel.firmware,
            heartbeat_rate_ms=s.heartbeat_rate_ms,
            encoder_rate_ms=s.encoder_rate_ms,
            torques_rate_ms=s.torques_rate_ms,
            watchdog_timeout_s=s.watchdog_timeout_s,
            torque_limit_nm=s.torque_limit_nm,
            vel_limit_turns_s=s.vel_limit_turns_s,
            # The same gain as the emulated speed loop: torque mode's limitVel() uses it too.
            vel_gain=s.vel_gain,
        )

    def can_ids(self, wheel: Wheel, bus_wide: bool = True) -> dict[int, str]:
        """``node_id << 5 | command``, all 32 commands."""
        n = wheel.node_id
        return {n << 5 | cmd: f"ODrive node {n} command 0x{cmd:02X}" for cmd in range(32)}

    def frame_name(self, wheel: Wheel, can_id: int) -> str | None:
        if can_id >> 5 != wheel.node_id:
            return None
        family = "0.5" if wheel.firmware.startswith("0.5") else "0.6"
        cmd = can_id & CMD_MASK
        name = COMMAND_NAMES_BY_FIRMWARE[family].get(cmd, f"command 0x{cmd:02X}")
        return f"ODrive node {wheel.node_id} {name}"

    def rx_filters(self, wheels: Sequence[Wheel]) -> list[dict[str, int | bool]]:
        return [{"can_id": w.node_id << 5, "can_mask": NODE_MASK, "extended": False}
                for w in wheels]

    def streams(self, wheel: Wheel, settings: DeviceSettings, mode: str) -> list[Traffic]:
        """The command every cycle; encoder estimates, torques (0.6) and heartbeat at their
        configured rates."""
        node, s = f"node {wheel.node_id}", settings
        name = "Torque" if mode == "torque" else "Vel"
        out = [
            Traffic(f"{node} Set_Input_{name}", "to drivers", DLC[mode], 1 / s.control_period),
            Traffic(f"{node} encoder estimates", "from drivers", DLC["encoder"],
                    _per_s(s.encoder_rate_ms)),
            Traffic(f"{node} heartbeat", "from drivers", DLC["heartbeat"],
                    _per_s(s.heartbeat_rate_ms)),
        ]
        if normalise_firmware(wheel.firmware) == "0.6":
            out.append(Traffic(f"{node} torques", "from drivers", DLC["torques"],
                               _per_s(s.torques_rate_ms)))
        return [t for t in out if t.per_s > 0]

    def decode_command(self, wheels: Sequence[Wheel], arbitration_id: int,
                       data: bytes) -> registry.Command | None:
        """Set_Input_Torque (0x0E), Set_Input_Vel (0x0D, with its torque feed-forward) and
        Set_Input_Pos (0x0C, feed-forwards as the firmware scales them), of any node."""
        node, cmd = arbitration_id >> 5, arbitration_id & CMD_MASK
        try:
            if cmd == CMD_SET_INPUT_TORQUE:
                return registry.Command(node, "torque", decode_set_input_torque(data),
                                        "odrive torque")
            if cmd == CMD_SET_INPUT_VEL:
                vel, ff = decode_set_input_vel(data)
                return registry.Command(node, "velocity", vel * _TURN, "odrive velocity",
                                        (("torque", ff),))
        except CodecError as e:
            label = "odrive torque" if cmd == CMD_SET_INPUT_TORQUE else "odrive velocity"
            raise registry.CommandFrameError(str(e), label) from None
        if cmd == CMD_SET_INPUT_POS:
            if len(data) != _POS.size:
                raise registry.CommandFrameError(f"Set_Input_Pos: {len(data)} bytes, expected 8",
                                                 "odrive position")
            pos, _vel_ff, _torque_ff = _POS.unpack(data)
            # The feed-forwards are scaled integers (always finite), their scale a setting.
            return registry.Command(node, "position", pos * _TURN, "odrive position")
        return None

    def listener(self, configured: Mapping[int, str],
                 wheels: Sequence[Wheel] = ()) -> _Listener:
        return _Listener(configured)

    def malformed(self, wheel: Wheel, what: str, stranger: int,
                  rng: random.Random) -> tuple[int, bytes, bool, bool]:
        """Encoder estimates of ``node`` with a wrong DLC, NaN/inf, an unused command id, from
        another node, with an extended id, or as a request."""
        node = wheel.node_id
        enc = arbitration_id(node, CMD_GET_ENCODER_ESTIMATES)
        nan, inf = math.nan, math.inf
        nonfinite = struct.pack("<ff", rng.choice((nan, inf, -inf)), rng.choice((0.0, nan, -inf)))
        cases = {
            "dlc": (enc, bytes(4), False, False),
            "nonfinite": (enc, nonfinite, False, False),
            "unknown_cmd": (arbitration_id(node, _UNUSED_CMD), bytes(8), False, False),
            "other_node": (arbitration_id(stranger, CMD_GET_ENCODER_ESTIMATES), bytes(8),
                           False, False),
            "extended": (enc | (0x1F << 11), nonfinite[:4] + bytes(4), True, False),
            "rtr": (enc, b"", False, True),
        }
        return cases[what]


KIND = OdriveKind()
