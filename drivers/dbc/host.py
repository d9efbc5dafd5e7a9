"""The bridge's end of a driver described by a DBC file and a mapping (:class:`DbcHost`)."""

from __future__ import annotations

import math
from typing import Any

import can

from ..base import WheelMount
from ..host import HostBase
from .mapping import MODES, DbcMapping, SignalMap, Step

_F32_MAX = 3.4028234663852886e38


class DbcCodec:
    """The mapping's messages of one node: ids, encoding (missing signals 0) and decoding."""

    def __init__(self, mapping: DbcMapping, node_id: int) -> None:
        self.m, self.node_id = mapping, node_id
        self._by_id: dict[int, Any] = {}
        for msg in mapping.db.messages:
            self._by_id[int(msg.frame_id) + (node_id << mapping.shift)] = msg
        self._names = {msg.name: msg for msg in mapping.db.messages}

    def can_id(self, name: str) -> int:
        return int(self._names[name].frame_id) + (self.node_id << self.m.shift)

    def ids(self) -> dict[int, str]:
        return {i: msg.name for i, msg in self._by_id.items()}

    def message_at(self, arbitration_id: int) -> Any:
        return self._by_id.get(arbitration_id)

    def frame(self, name: str, values: dict[str, float], timestamp: float = 0.0) -> can.Message:
        msg = self._names[name]
        full: dict[str, float] = {s.name: 0 for s in msg.signals}
        full.update(values)
        data = msg.encode(full, scaling=True, padding=False, strict=False)
        return can.Message(arbitration_id=self.can_id(name), data=data, is_extended_id=False,
                           timestamp=timestamp)

    def decode(self, msg: can.Message) -> tuple[str, dict[str, Any]] | None:
        """(message name, raw signal values) of a standard data frame of this node."""
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return None
        m = self._by_id.get(msg.arbitration_id)
        if m is None or len(msg.data) != m.length:
            return None
        return m.name, m.decode(bytes(msg.data), decode_choices=False, scaling=True)

    def step_frame(self, step: Step, mode: str | None,
                   zero: list[can.Message]) -> list[can.Message]:
        if step.message is None:
            return zero
        return [self.frame(step.message, step.values(mode))]


class DbcHost(HostBase):
    """A :class:`~drivers.base.DriverHost` from a DBC: arms and disarms by the mapping's
    sequences, commands through its command signals (clamped to the motor-side limits), reads
    position, velocity, torque and the state message into :attr:`feedback`."""

    def __init__(self, mapping: DbcMapping, node_id: int, mount: WheelMount, *,
                 torque_limit: float | None, vel_limit: float | None) -> None:
        super().__init__(node_id, mount, torque_limit=torque_limit, vel_limit=vel_limit)
        self.m = mapping
        self.codec = DbcCodec(mapping, node_id)
        self.state_value: int | None = None
        self.error_code = 0
        self.torque_target = math.nan
        self._state_id = self.codec.can_id(mapping.state.message)
        self._choices = {}
        sig = next(s for s in mapping.message(mapping.state.message).signals
                   if s.name == mapping.state.signal)
        if sig.choices:
            self._choices = {int(k): str(v) for k, v in sig.choices.items()}

    rebooted = False  # a DBC mapping has no boot-up message

    def rx_filters(self) -> list[dict[str, int | bool]]:
        return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in self.codec.ids()]

    def _decode(self, msg: can.Message) -> bool:
        if self.codec.message_at(msg.arbitration_id) is None:
            return self._reject("other_node")
        if msg.is_remote_frame:
            return self._reject("rtr")
        found = self.codec.decode(msg)
        if found is None:
            return self._reject("dlc")
        name, values = found
        used = False
        fb, m = self.feedback, self.m
        if name == m.state.message:
            self._apply_state(values, msg.timestamp)
            used = True
        pos, vel = m.feedback["position"], m.feedback["velocity"]
        if name in (pos.message, vel.message):
            angle, speed = fb.angle, fb.speed
            if name == pos.message:
                angle = self.mount.wheel_angle(float(values[pos.signal]) / pos.per_unit)
            if name == vel.message:
                speed = self.mount.wheel_speed(float(values[vel.signal]) / vel.per_unit)
            if not self._accept(angle=angle, speed=speed):
                return False
            if name == pos.message:
                fb.stamp = msg.timestamp
            used = True
        tq = m.feedback.get("torque")
        if tq is not None and name == tq.message:
            torque = self.mount.wheel_torque(float(values[tq.signal]) / tq.per_unit)
            if not self._accept(torque=torque):
                return False
            if tq.target is not None:
                self.torque_target = float(values[tq.target]) / tq.per_unit
            used = True
        return used or self._reject("not_feedback")

    def _apply_state(self, values: dict[str, Any], stamp: float) -> None:
        st, fb = self.m.state, self.feedback
        self.state_value = int(values[st.signal])
        self.error_code = int(values[st.error]) if st.error is not None else 0
        fb.heartbeat_stamp = stamp
        fb.state = self._state_name(self.state_value)
        fb.armed = self.state_value == st.armed and self.error_code == 0
        fb.errors = [f"{st.error} 0x{self.error_code:X}"] if self.error_code else []

    def _state_name(self, value: int) -> str:
        st = self.m.state
        if value in self._choices:
            return self._choices[value]
        return "IDLE" if value == st.idle else "ARMED" if value == st.armed else str(value)

    def fault(self) -> str | None:
        if not self.error_code:
            return None
        return f"node {self.node_id}: {self.m.state.error} 0x{self.error_code:08X}"

    # -- sending ---------------------------------------------------------------------------

    def _command(self, mode: str, motor: float) -> can.Message:
        sm: SignalMap = self.m.command[mode]
        return self.codec.frame(sm.message, {sm.signal: motor * sm.per_unit})

    def _zeros(self, modes: tuple[str, ...]) -> list[can.Message]:
        return [self._command(mode, 0.0) for mode in modes if mode in self.m.command]

    def arm_frames(self, mode: str) -> list[can.Message]:
        if mode not in self.m.command:
            raise ValueError(f"node {self.node_id}: the mapping has no {mode} command "
                             f"(mapping.command: {', '.join(self.m.command)})")
        self.mode = mode
        zero = self._zeros((mode,))
        return [f for step in self.m.arm for f in self.codec.step_frame(step, mode, zero)]

    def command_frames(self, value: float) -> list[can.Message]:
        mode, motor = self._setpoint(value)
        return [self._command(mode, max(-_F32_MAX, min(_F32_MAX, motor)))]

    def disarm_frames(self) -> list[can.Message]:
        """The zero command (of both modes when none was chosen), then the disarm sequence."""
        zero = self._zeros((self.mode,) if self.mode else MODES)
        out: list[can.Message] = []
        for step in self.m.disarm:
            out += self.codec.step_frame(step, self.mode, zero)
        return out
