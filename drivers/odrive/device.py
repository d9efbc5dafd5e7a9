"""One ODrive axis as the bus sees it, for the simulated plant (:class:`OdriveDevice`)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import can

if TYPE_CHECKING:
    from drivers.base import DriverDevice, DriverHost

from ..device import DeviceBase
from ..tables import code
from ..wire import RATE_EPS, CodecError, clamp
from . import protocol
from .host import OdriveHost
from .protocol import (
    axis_state_name,
    check_node_id,
    decode_set_axis_state,
    decode_set_controller_mode,
    decode_set_input_torque,
    decode_set_input_vel,
    encode_encoder_estimates,
    encode_get_error,
    encode_heartbeat,
    encode_heartbeat_v05,
    encode_torques,
    encode_u32_error,
    encode_u64_error,
    make_frame,
    normalise_firmware,
)

__all__ = [
    "DEFAULT_INJECTED_ERROR",
    "OdriveDevice",
]

# What the fault injector raises when no code is given.
DEFAULT_INJECTED_ERROR = {"0.6": code(protocol.ODRIVE_ERRORS, "DRV_FAULT"),
                          "0.5": code(protocol.AXIS_ERRORS_05, "MOTOR_FAILED")}


_GET_COMMANDS_06 = frozenset(
    {protocol.CMD_GET_ERROR, protocol.CMD_GET_ENCODER_ESTIMATES, protocol.CMD_GET_TORQUES}
)
_GET_COMMANDS_05 = frozenset(
    {protocol.CMD_GET_MOTOR_ERROR, protocol.CMD_GET_ENCODER_ERROR,
     protocol.CMD_GET_ENCODER_ESTIMATES}
)


class OdriveDevice(DeviceBase):
    """One ODrive axis as the bus sees it, for the simulated plant.

    Emulated: IDLE <-> CLOSED_LOOP_CONTROL (any other requested state returns to IDLE at
    once, as if calibrated), errors latched until Clear_Errors, Estop, controller modes,
    torque and velocity inputs, the watchdog, the cyclic heartbeat / encoder estimates /
    torques (0.6 only) and the answers to Get_ requests. Frames for other node ids and
    extended ids are ignored entirely.

    Limits, as in the firmware's controller: in velocity control the setpoint is clamped to
    ``vel_limit_turns_s``; in torque control the torque is first limited so as not to push past
    the velocity limit (``(±vel_limit - vel) * vel_gain``) and then clamped to
    ``torque_limit_nm``; in any closed-loop mode ``|vel| > vel_limit_tolerance * vel_limit``
    disarms with VELOCITY_LIMIT_VIOLATION (0.5: controller OVERSPEED). The defaults (no limit)
    differ from a fresh ODrive (vel_limit 2 turns/s): set them from the plant's config.

    Not emulated: input filters / ramps (every input mode acts as passthrough), voltage and
    position control (held as velocity 0), the torque feed-forward of Set_Input_Vel in
    :meth:`motor_command`, the encoder offset after a reboot (the encoder acts as absolute).
    """

    def __init__(
        self,
        node_id: int,
        firmware: str = "0.6",
        heartbeat_rate_ms: float = 100,
        encoder_rate_ms: float = 10,
        torques_rate_ms: float = 10,
        watchdog_timeout_s: float = 0.1,
        torque_limit_nm: float = math.inf,
        vel_limit_turns_s: float = math.inf,
        *,
        vel_gain: float = 0.167,
        vel_limit_tolerance: float = 1.2,
        enable_overspeed_error: bool = True,
    ) -> None:
        check_node_id(node_id)
        for name, value in (
            ("heartbeat_rate_ms", heartbeat_rate_ms),
            ("encoder_rate_ms", encoder_rate_ms),
            ("torques_rate_ms", torques_rate_ms),
            ("watchdog_timeout_s", watchdog_timeout_s),
        ):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be >= 0 (0 = off), got {value}")
        super().__init__(node_id, torque_limit_nm=torque_limit_nm,
                         vel_limit_turns_s=vel_limit_turns_s)
        self.firmware = normalise_firmware(firmware)
        self.heartbeat_rate_ms = heartbeat_rate_ms
        self.encoder_rate_ms = encoder_rate_ms
        # 0.5.x has no Get_Torques message, so nothing cyclic to send there.
        self.torques_rate_ms = torques_rate_ms if self.firmware == "0.6" else 0
        self.watchdog_timeout_s = watchdog_timeout_s
        self.vel_gain = vel_gain
        self.vel_limit_tolerance = vel_limit_tolerance
        self.enable_overspeed_error = enable_overspeed_error
        self._v06 = self.firmware == "0.6"
        self._base = node_id << 5
        self._power_on()

    def _power_on(self) -> None:
        self.axis_state = protocol.AXIS_STATE_IDLE
        self.control_mode = protocol.CONTROL_MODE_POSITION  # the firmware's default
        self.input_mode = protocol.INPUT_MODE_PASSTHROUGH
        self.input_torque = 0.0
        self.input_vel = 0.0
        self.input_torque_ff = 0.0
        self.procedure_result = protocol.PROCEDURE_RESULT_SUCCESS
        self.active_errors = 0  # 0.6 active_errors
        self.disarm_reason = 0  # 0.6 disarm_reason
        self.axis_error = 0  # 0.5 axis.error
        self.motor_error = 0  # 0.5 motor.error
        self.encoder_error = 0  # 0.5 encoder.error
        self.controller_error = 0  # 0.5 controller.error
        self._last_feed: float | None = None
        self._last_sent: dict[int, float] = {}  # cyclic command -> when it was last sent

    # -- fault injection -------------------------------------------------------------------

    def reboot(self) -> None:
        """Back to power-on: IDLE, no errors, default modes; cyclic messages resume."""
        self._power_on()
        self.silent = False

    def inject_error(self, code: int | None = None, *, persistent: bool = False) -> None:
        """Raise axis-level error bits (this firmware's numbering; default DRV_FAULT, 0.5
        MOTOR_FAILED); disarms if in closed loop. ``persistent`` changes nothing here: the
        bits stay latched until Clear_Errors anyway."""
        self._fault(code or DEFAULT_INJECTED_ERROR[self.firmware])

    def clear_fault(self) -> None:
        """The injected condition is gone: nothing to do, the firmware latches its errors
        until Clear_Errors."""

    def watchdog_expired(self) -> bool:
        """True while WATCHDOG_TIMER_EXPIRED is latched."""
        return bool(self.heartbeat_error & self._watchdog_bit())

    def _watchdog_bit(self) -> int:
        if self._v06:
            return protocol.ERROR_WATCHDOG_TIMER_EXPIRED
        return protocol.AXIS_ERROR_05_WATCHDOG_TIMER_EXPIRED

    def watchdog_text(self) -> str:
        return f"watchdog expired (nothing received for {self.watchdog_timeout_s:g} s): disarmed"

    def active(self) -> bool:
        """True in closed loop."""
        return self.axis_state == protocol.AXIS_STATE_CLOSED_LOOP_CONTROL

    def status(self) -> dict[str, Any]:
        return {"axis_state": axis_state_name(self.axis_state)}

    # -- state -----------------------------------------------------------------------------

    @property
    def heartbeat_error(self) -> int:
        """The Axis_Error field of the heartbeat."""
        if self._v06:
            return self.active_errors | self.disarm_reason
        return self.axis_error

    @property
    def error_code(self) -> int:
        """The error the axis reports: its heartbeat's Axis_Error."""
        return self.heartbeat_error

    def has_error(self) -> bool:
        if self._v06:
            return bool(self.active_errors | self.disarm_reason)
        return bool(self.axis_error | self.motor_error | self.encoder_error | self.controller_error)

    def _fault(self, bits: int, controller_bits: int = 0) -> None:
        if self._v06:
            self.active_errors |= bits
            if self.axis_state == protocol.AXIS_STATE_CLOSED_LOOP_CONTROL:
                self.disarm_reason |= bits
                self.procedure_result = protocol.PROCEDURE_RESULT_DISARMED
        else:
            self.axis_error |= bits
            self.controller_error |= controller_bits
        self.axis_state = protocol.AXIS_STATE_IDLE

    def _clear_errors(self) -> None:
        self.active_errors = self.disarm_reason = 0
        self.axis_error = self.motor_error = self.encoder_error = self.controller_error = 0
        if self.axis_state != protocol.AXIS_STATE_CLOSED_LOOP_CONTROL:
            self.procedure_result = protocol.PROCEDURE_RESULT_SUCCESS

    def _request_state(self, state: int, now: float) -> None:
        if state == protocol.AXIS_STATE_CLOSED_LOOP_CONTROL:
            if self.has_error():
                # Refused: the axis stays disarmed and the error stays visible; 0.6 also
                # reports the failed procedure.
                self.axis_state = protocol.AXIS_STATE_IDLE
                if self._v06:
                    self.procedure_result = protocol.PROCEDURE_RESULT_DISARMED
                return
            self.axis_state = protocol.AXIS_STATE_CLOSED_LOOP_CONTROL
            self.procedure_result = protocol.PROCEDURE_RESULT_BUSY  # as 0.6.11+ reports closed loop
            self._last_feed = now  # the firmware feeds the watchdog on entering closed loop
        else:
            self.axis_state = protocol.AXIS_STATE_IDLE
            self.procedure_result = protocol.PROCEDURE_RESULT_SUCCESS

    # -- bus -------------------------------------------------------------------------------

    def handle(self, msg: can.Message, now: float) -> list[can.Message]:
        if msg.is_error_frame or msg.is_extended_id:
            return []
        arb = msg.arbitration_id
        if (arb >> 5) != self.node_id:
            return []
        # Like the firmware, any frame that reaches the axis feeds the watchdog, requests too.
        self._last_feed = now
        cmd = arb & protocol.CMD_MASK
        data = msg.data
        # 0.5.x answers Get_Controller_Error whatever the frame (no RTR / DLC check there).
        answer_any = cmd == protocol.CMD_GET_CONTROLLER_ERROR and not self._v06
        if self._is_request(msg, cmd) or answer_any:
            reply = self._answer(cmd, now)
            return [reply] if reply is not None and not self.silent else []
        if msg.is_remote_frame:
            self.ignored["rtr"] += 1
            return []
        try:
            if cmd == protocol.CMD_SET_INPUT_TORQUE:
                torque = decode_set_input_torque(data)
                if math.isfinite(torque):
                    self.input_torque = torque
                else:
                    self.ignored["nonfinite"] += 1
            elif cmd == protocol.CMD_SET_INPUT_VEL:
                vel, ff = decode_set_input_vel(data)
                if math.isfinite(vel) and math.isfinite(ff):
                    self.input_vel, self.input_torque_ff = vel, ff
                else:
                    self.ignored["nonfinite"] += 1
            elif cmd == protocol.CMD_SET_AXIS_STATE:
                self._request_state(decode_set_axis_state(data), now)
            elif cmd == protocol.CMD_SET_CONTROLLER_MODE:
                self.control_mode, self.input_mode = decode_set_controller_mode(data)
            elif cmd == protocol.CMD_CLEAR_ERRORS:
                self._clear_errors()
            elif cmd == protocol.CMD_ESTOP:
                self._fault(protocol.ERROR_ESTOP_REQUESTED if self._v06
                            else protocol.AXIS_ERROR_05_ESTOP_REQUESTED)
            else:
                self.ignored["unhandled"] += 1
        except CodecError:
            self.ignored["dlc"] += 1
        return []

    def _is_request(self, msg: can.Message, cmd: int) -> bool:
        if self._v06:
            # "RTR=0 and an empty payload can also be used" (ODrive 0.6 CAN protocol).
            return cmd in _GET_COMMANDS_06 and (msg.is_remote_frame or len(msg.data) == 0)
        # 0.5.x: `if (msg.rtr || msg.len == 0)` for its Get_ commands.
        return cmd in _GET_COMMANDS_05 and (msg.is_remote_frame or msg.dlc == 0)

    def _answer(self, cmd: int, now: float) -> can.Message | None:
        n = self.node_id
        if cmd == protocol.CMD_GET_ENCODER_ESTIMATES:
            return make_frame(n, cmd, self._encoder_payload(), timestamp=now)
        if self._v06:
            if cmd == protocol.CMD_GET_ERROR:
                payload = encode_get_error(self.active_errors, self.disarm_reason)
                return make_frame(n, cmd, payload, timestamp=now)
            if cmd == protocol.CMD_GET_TORQUES:
                return make_frame(n, cmd, self._torques_payload(), timestamp=now)
            return None
        if cmd == protocol.CMD_GET_MOTOR_ERROR:
            return make_frame(n, cmd, encode_u64_error(self.motor_error), timestamp=now)
        if cmd == protocol.CMD_GET_ENCODER_ERROR:
            return make_frame(n, cmd, encode_u32_error(self.encoder_error), timestamp=now)
        if cmd == protocol.CMD_GET_CONTROLLER_ERROR:
            return make_frame(n, cmd, encode_u32_error(self.controller_error), timestamp=now)
        return None

    def _encoder_payload(self) -> bytes:
        return encode_encoder_estimates(self.turns, self.turns_per_s)

    def _torques_payload(self) -> bytes:
        # Torque_Target is the effective torque setpoint: the input in torque control, the
        # velocity loop's output in velocity control (here the torque the plant applies).
        kind, value = self.motor_command()
        target = value if kind == "torque" else self.torque_estimate if kind == "velocity" else 0.0
        return encode_torques(target, self.torque_estimate)

    def _heartbeat_payload(self) -> bytes:
        if self._v06:
            return encode_heartbeat(
                self.active_errors | self.disarm_reason, self.axis_state, self.procedure_result
            )
        return encode_heartbeat_v05(
            self.axis_error,
            self.axis_state,
            self.motor_error != 0,
            self.encoder_error != 0,
            self.controller_error != 0,
        )

    def tick(self, now: float) -> list[can.Message]:
        if self.axis_state == protocol.AXIS_STATE_CLOSED_LOOP_CONTROL:
            self._check_watchdog(now)
            self._check_overspeed()
        elif not self._v06:
            # 0.5 checks the watchdog in every state (main.cpp calls watchdog_check() each
            # loop): silence in IDLE latches WATCHDOG_TIMER_EXPIRED too, once fed at all.
            self._check_watchdog(now)
        out: list[can.Message] = []
        n = self.node_id
        # Rates as the firmware runs them: due when `now - last >= rate`, then last = now.
        for cmd, rate_ms, payload in (
            (protocol.CMD_HEARTBEAT, self.heartbeat_rate_ms, self._heartbeat_payload),
            (protocol.CMD_GET_ENCODER_ESTIMATES, self.encoder_rate_ms, self._encoder_payload),
            (protocol.CMD_GET_TORQUES, self.torques_rate_ms, self._torques_payload),
        ):
            period = rate_ms * 1e-3
            last = self._last_sent.get(cmd)
            if period > 0 and (last is None or now - last >= period - RATE_EPS):
                self._last_sent[cmd] = now
                out.append(make_frame(n, cmd, payload(), timestamp=now))
        # Timers advance while silent, so that un-silencing does not burst.
        return [] if self.silent else out

    def _check_watchdog(self, now: float) -> None:
        timeout = self.watchdog_timeout_s
        last = self._last_feed
        if timeout > 0 and last is not None and now - last > timeout:
            self._fault(self._watchdog_bit())

    def _check_overspeed(self) -> None:
        limit = self.vel_limit_turns_s
        if not (self.enable_overspeed_error and math.isfinite(limit)):
            return
        vel = self.turns_per_s
        if math.isfinite(vel) and abs(vel) <= self.vel_limit_tolerance * limit:
            return
        if self._v06:
            self._fault(protocol.ERROR_VELOCITY_LIMIT_VIOLATION)
        else:
            self._fault(protocol.AXIS_ERROR_05_CONTROLLER_FAILED,
                        protocol.CONTROLLER_ERROR_05_OVERSPEED)

    # -- physics interface -----------------------------------------------------------------

    def motor_command(self) -> tuple[str, float]:
        if self.axis_state != protocol.AXIS_STATE_CLOSED_LOOP_CONTROL:
            return ("idle", 0.0)
        mode = self.control_mode
        vel_limit = self.vel_limit_turns_s
        if mode == protocol.CONTROL_MODE_TORQUE:
            torque = self.input_torque
            vel = self.turns_per_s
            if math.isfinite(vel_limit) and math.isfinite(vel):
                # firmware limitVel(): torque mode may not drive past the velocity limit
                gain = self.vel_gain
                torque = clamp(torque, (-vel_limit - vel) * gain, (vel_limit - vel) * gain)
            limit = self.torque_limit_nm
            return ("torque", clamp(torque, -limit, limit))
        if mode == protocol.CONTROL_MODE_VELOCITY:
            return ("velocity", clamp(self.input_vel, -vel_limit, vel_limit))
        return ("velocity", 0.0)  # voltage / position control: not emulated, held still


if TYPE_CHECKING:
    # mypy proves the classes satisfy the protocols of drivers.base.
    def _conforms(host: OdriveHost, device: OdriveDevice) -> tuple[DriverHost, DriverDevice]:
        return host, device
