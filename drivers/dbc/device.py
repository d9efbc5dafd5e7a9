"""A driver described by a DBC file and a mapping, as the bus sees it, for the simulated plant
(:class:`DbcDevice`)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import can

from ..device import DeviceBase
from ..wire import RATE_EPS, clamp
from .host import DbcCodec
from .mapping import DbcMapping, Step

if TYPE_CHECKING:
    from ..base import DriverDevice, DriverHost
    from .host import DbcHost


class DbcDevice(DeviceBase):
    """Idle until the last message of the mapping's ``arm`` sequence comes (refused while an
    error is latched), idle again on the last of ``disarm``; a step marked ``clears`` clears
    the error. Command messages set the torque or velocity the motor gets (clamped to the
    plant's limits); a step whose signal has per-mode values sets the mode. Cyclic: the state
    message at ``heartbeat_rate_ms``, position and velocity at ``encoder_rate_ms``, torque at
    ``torques_rate_ms``. The watchdog: armed and nothing received for ``watchdog_timeout_s``
    latches ``state.watchdog_error``."""

    firmware = "dbc"

    def __init__(self, mapping: DbcMapping, node_id: int, *, heartbeat_rate_ms: float,
                 encoder_rate_ms: float, torques_rate_ms: float, watchdog_timeout_s: float,
                 torque_limit_nm: float = math.inf, vel_limit_turns_s: float = math.inf) -> None:
        super().__init__(node_id, torque_limit_nm=torque_limit_nm,
                         vel_limit_turns_s=vel_limit_turns_s)
        self.m = mapping
        self.codec = DbcCodec(mapping, node_id)
        self.heartbeat_rate_ms = heartbeat_rate_ms
        self.encoder_rate_ms = encoder_rate_ms
        self.torques_rate_ms = torques_rate_ms if "torque" in mapping.feedback else 0.0
        self.watchdog_timeout_s = watchdog_timeout_s
        self._arm, self._disarm = mapping.arm[-1], mapping.disarm[-1]
        self._commands = {sm.message: (mode, sm) for mode, sm in mapping.command.items()}
        self._persistent: int | None = None
        self._power_on()

    def _power_on(self) -> None:
        self.armed = False
        self.mode = next(iter(self.m.command))
        self.value = 0.0
        self.error = self._persistent or 0
        self._fed: float | None = None
        self._last: dict[str, float | None] = {"state": None, "encoder": None, "torque": None}

    # -- faults ----------------------------------------------------------------------------

    @property
    def error_code(self) -> int:
        return self.error

    def has_error(self) -> bool:
        return self.error != 0

    def inject_error(self, code: int | None = None, *, persistent: bool = False) -> None:
        self.error = code or self.m.state.fault_error
        if persistent:
            self._persistent = self.error
        self.armed = False

    def clear_fault(self) -> None:
        self._persistent = None

    def reboot(self) -> None:
        self._power_on()
        self.silent = False

    def watchdog_expired(self) -> bool:
        return self.error == self.m.state.watchdog_error

    def watchdog_text(self) -> str:
        return f"watchdog expired (nothing received for {self.watchdog_timeout_s:g} s): idle"

    def active(self) -> bool:
        return self.armed

    def status(self) -> dict[str, Any]:
        return {"dbc_state": "armed" if self.armed else "idle"}

    # -- bus -------------------------------------------------------------------------------

    def _matches(self, step: Step, name: str, values: dict[str, Any]) -> bool:
        if step.message != name:
            return False
        for signal, want in step.signals.items():
            if isinstance(want, dict):
                continue  # per-mode values: any of them
            if float(values[signal]) != float(want):
                return False
        return True

    def handle(self, msg: can.Message, now: float) -> list[can.Message]:
        if msg.is_error_frame or msg.is_extended_id:
            return []
        if self.codec.message_at(msg.arbitration_id) is None:
            return []
        self._fed = now  # any frame of this node feeds the watchdog
        found = self.codec.decode(msg)
        if found is None:
            self.ignored["rtr" if msg.is_remote_frame else "dlc"] += 1
            return []
        name, values = found
        command = self._commands.get(name)
        if command is not None:
            mode, sm = command
            value = float(values[sm.signal]) / sm.per_unit
            if math.isfinite(value):
                self.value = value
                self.mode = mode
            else:
                self.ignored["nonfinite"] += 1
            return []
        for step in (*self.m.arm, *self.m.disarm):
            if step.message != name:
                continue
            for signal, want in step.signals.items():
                if isinstance(want, dict):  # a mode selector
                    for mode, v in want.items():
                        if float(values[signal]) == float(v):
                            self.mode = mode
            if step.clears and self._matches(step, name, values) and self._persistent is None:
                self.error = 0
        if self._matches(self._arm, name, values):
            self.armed = self.error == 0
            self._fed = now
        elif self._matches(self._disarm, name, values):
            self.armed = False
        return []

    def _state_frame(self, now: float) -> can.Message:
        st = self.m.state
        values: dict[str, float] = dict(st.device.get("armed" if self.armed else "idle", {}))
        values[st.signal] = st.armed if self.armed else st.idle
        if st.error is not None:
            values[st.error] = self.error
        return self.codec.frame(st.message, values, now)

    def _feedback_frames(self, now: float, which: tuple[str, ...]) -> list[can.Message]:
        fb = self.m.feedback
        per: dict[str, dict[str, float]] = {}
        if "encoder" in which:
            pos, vel = fb["position"], fb["velocity"]
            per.setdefault(pos.message, {})[pos.signal] = self.turns * pos.per_unit
            per.setdefault(vel.message, {})[vel.signal] = self.turns_per_s * vel.per_unit
        tq = fb.get("torque")
        if "torque" in which and tq is not None:
            kind, value = self.motor_command()
            # The setpoint the driver applies: the command in torque mode, what the speed loop
            # asks for (the torque it produces here) in velocity mode.
            target = value if kind == "torque" else self.torque_estimate if kind != "idle" else 0.0
            values = per.setdefault(tq.message, {})
            values[tq.signal] = self.torque_estimate * tq.per_unit
            if tq.target is not None:
                values[tq.target] = target * tq.per_unit
        return [self.codec.frame(name, values, now) for name, values in per.items()]

    def _due(self, key: str, rate_ms: float, now: float) -> bool:
        last = self._last[key]
        if rate_ms > 0 and (last is None or now - last >= rate_ms * 1e-3 - RATE_EPS):
            self._last[key] = now
            return True
        return False

    def tick(self, now: float) -> list[can.Message]:
        timeout = self.watchdog_timeout_s
        if self.armed and timeout > 0 and self._fed is not None and now - self._fed > timeout:
            self.armed = False
            self.error = self.m.state.watchdog_error
        out: list[can.Message] = []
        if self._due("state", self.heartbeat_rate_ms, now):
            out.append(self._state_frame(now))
        which = tuple(k for k, rate in (("encoder", self.encoder_rate_ms),
                                        ("torque", self.torques_rate_ms))
                      if self._due(k, rate, now))
        if which:
            out += self._feedback_frames(now, which)
        return [] if self.silent else out

    # -- physics interface -----------------------------------------------------------------

    def motor_command(self) -> tuple[str, float]:
        if not self.armed:
            return ("idle", 0.0)
        if self.mode == "torque":
            lim = self.torque_limit_nm
            return ("torque", clamp(self.value, -lim, lim))
        lim = self.vel_limit_turns_s
        return ("velocity", clamp(self.value, -lim, lim))


if TYPE_CHECKING:
    # mypy proves the classes satisfy the protocols of drivers.base.
    def _conforms(host: DbcHost, device: DbcDevice) -> tuple[DriverHost, DriverDevice]:
        return host, device
