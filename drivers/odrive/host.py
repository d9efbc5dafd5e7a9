"""The bridge's end of one ODrive axis (:class:`OdriveHost`)."""

from __future__ import annotations

import math

import can

from ..base import WheelMount
from ..host import MODES, HostBase
from . import protocol
from .protocol import (
    Heartbeat,
    HeartbeatV05,
    axis_state_name,
    check_node_id,
    decode_encoder_estimates,
    decode_get_error,
    decode_heartbeat,
    decode_heartbeat_v05,
    decode_torques,
    decode_u32_error,
    decode_u64_error,
    encode_clear_errors,
    encode_set_axis_state,
    encode_set_controller_mode,
    encode_set_input_torque,
    encode_set_input_vel,
    error_names,
    make_frame,
    make_request,
    normalise_firmware,
)

__all__ = [
    "MODES",
    "REORDER_WINDOW_S",
    "OdriveHost",
]

REORDER_WINDOW_S = 1.0  # feedback older than the newest by less than this: out of order


class OdriveHost(HostBase):
    """The bridge's end of one ODrive axis.

    Feedback lands in :attr:`feedback` in wheel units. ``torque_limit`` [N m] and ``vel_limit``
    [turns/s] are *motor-side* clamps applied to every command (None: no clamp beyond f32).

    Polling: a stock ODrive sends the heartbeat, encoder estimates and (0.6.x) torques
    cyclically. Configure ``encoder_cyclic=False`` / ``torques_cyclic=False`` when the
    ODrive's ``encoder_msg_rate_ms`` / ``torques_msg_rate_ms`` (0.5.x: ``encoder_rate_ms``)
    is 0; :meth:`request_frames` then returns the RTR requests to send each cycle. Firmware
    0.5.x has no torque message at all, so ``feedback.torque`` stays NaN there.

    ``rejected`` counts refused frames by reason: ``error_frame``, ``extended_id``,
    ``other_node``, ``rtr``, ``dlc``, ``nonfinite``, ``not_feedback``, ``out_of_order``.

    Out of order: an encoder estimate or heartbeat whose bus timestamp is older than the newest
    one accepted (by less than :data:`REORDER_WINDOW_S`; a larger step back is a clock that was
    set back, and is followed) is dropped: an older estimate must not overwrite a newer one.
    """

    def __init__(
        self,
        node_id: int,
        mount: WheelMount,
        firmware: str = "0.6",
        *,
        torque_limit: float | None = None,
        vel_limit: float | None = None,
        encoder_cyclic: bool = True,
        torques_cyclic: bool = True,
    ) -> None:
        check_node_id(node_id)
        firmware = normalise_firmware(firmware)
        super().__init__(node_id, mount, torque_limit=torque_limit, vel_limit=vel_limit)
        self.firmware = firmware
        self.encoder_cyclic = encoder_cyclic
        self.torques_cyclic = torques_cyclic
        self.heartbeat: Heartbeat | HeartbeatV05 | None = None
        self.torque_target = math.nan  # motor N m, from Get_Torques
        # Error detail from explicit requests; cleared by an error-free heartbeat.
        self.active_errors = 0  # 0.6 Get_Error
        self.disarm_reason = 0  # 0.6 Get_Error
        self.motor_error = 0  # 0.5 Get_Motor_Error
        self.controller_error = 0  # 0.5 Get_Controller_Error
        self._v06 = self.firmware == "0.6"
        self._table = protocol.ODRIVE_ERRORS if self._v06 else protocol.AXIS_ERRORS_05

    # -- receiving -------------------------------------------------------------------------

    def rx_filters(self) -> list[dict[str, int | bool]]:
        return [{"can_id": self.node_id << 5, "can_mask": protocol.NODE_MASK, "extended": False}]

    def _decode(self, msg: can.Message) -> bool:
        arb = msg.arbitration_id
        if (arb >> 5) != self.node_id:
            return self._reject("other_node")
        if msg.is_remote_frame:
            return self._reject("rtr")  # a request (ours echoed, or another master's)
        data = msg.data
        if len(data) != 8:  # every feedback message is 8 bytes on both firmwares
            return self._reject("dlc")
        cmd = arb & protocol.CMD_MASK
        if cmd == protocol.CMD_GET_ENCODER_ESTIMATES:
            last = self.feedback.stamp
            if last is not None and 0.0 < last - msg.timestamp < REORDER_WINDOW_S:
                return self._reject("out_of_order")
            pos, vel = decode_encoder_estimates(data)
            if not self._accept(angle=self.mount.wheel_angle(pos),
                                speed=self.mount.wheel_speed(vel)):
                return False
            self.feedback.stamp = msg.timestamp
            return True
        if cmd == protocol.CMD_HEARTBEAT:
            last = self.feedback.heartbeat_stamp
            if last is not None and 0.0 < last - msg.timestamp < REORDER_WINDOW_S:
                return self._reject("out_of_order")
            self._apply_heartbeat(
                decode_heartbeat(data) if self._v06 else decode_heartbeat_v05(data),
                msg.timestamp,
            )
            return True
        if self._v06:
            if cmd == protocol.CMD_GET_TORQUES:
                target, estimate = decode_torques(data)
                if not math.isfinite(target):
                    return self._reject("nonfinite")
                if not self._accept(torque=self.mount.wheel_torque(estimate)):
                    return False
                self.torque_target = target
                return True
            if cmd == protocol.CMD_GET_ERROR:
                self.active_errors, self.disarm_reason = decode_get_error(data)
                self.feedback.errors = self._error_list()
                return True
        else:
            if cmd == protocol.CMD_GET_MOTOR_ERROR:
                self.motor_error = decode_u64_error(data)
                self.feedback.errors = self._error_list()
                return True
            if cmd == protocol.CMD_GET_CONTROLLER_ERROR:
                self.controller_error = decode_u32_error(data)
                self.feedback.errors = self._error_list()
                return True
        return self._reject("not_feedback")

    def _apply_heartbeat(self, hb: Heartbeat | HeartbeatV05, stamp: float) -> None:
        self.heartbeat = hb
        fb = self.feedback
        fb.heartbeat_stamp = stamp
        fb.state = axis_state_name(hb.axis_state)
        fb.armed = hb.axis_state == protocol.AXIS_STATE_CLOSED_LOOP_CONTROL and hb.axis_error == 0
        clean = hb.axis_error == 0
        if isinstance(hb, HeartbeatV05):
            clean = clean and not (
                hb.motor_error_flag or hb.encoder_error_flag or hb.controller_error_flag
            )
        if clean:  # the axis says all is well: forget error detail fetched earlier
            self.active_errors = self.disarm_reason = 0
            self.motor_error = self.controller_error = 0
        fb.errors = self._error_list() if not clean else []

    def _error_list(self) -> list[str]:
        hb = self.heartbeat
        axis_error = hb.axis_error if hb is not None else 0
        names = error_names(axis_error | self.active_errors | self.disarm_reason, self._table)
        if isinstance(hb, HeartbeatV05):
            if hb.motor_error_flag or self.motor_error:
                names.append("MOTOR_ERROR")
            if hb.encoder_error_flag:
                names.append("ENCODER_ERROR")
            if self.controller_error:
                names.extend(error_names(self.controller_error, protocol.CONTROLLER_ERRORS_05))
            elif hb.controller_error_flag:
                names.append("CONTROLLER_ERROR")
        return names

    @property
    def rebooted(self) -> bool:
        """An ODrive sends no boot-up message: a reboot shows only as IDLE without an error."""
        return False

    def fault(self) -> str | None:
        hb = self.heartbeat
        axis_error = hb.axis_error if hb is not None else 0
        parts: list[str] = []
        if axis_error:
            parts.append(f"axis error 0x{axis_error:08X} {'|'.join(self._names(axis_error))}")
        if self._v06:
            for label, bits in (
                ("active errors", self.active_errors),
                ("disarm reason", self.disarm_reason),
            ):
                if bits & ~axis_error:
                    parts.append(f"{label} 0x{bits:08X} {'|'.join(self._names(bits))}")
        else:  # 0.5: the heartbeat only flags sub-component errors; detail comes on request
            flags = hb if isinstance(hb, HeartbeatV05) else None
            if self.motor_error:
                parts.append(f"motor error 0x{self.motor_error:X}")
            elif flags and flags.motor_error_flag:
                parts.append("motor error")
            if flags and flags.encoder_error_flag:
                parts.append("encoder error")
            if self.controller_error:
                names = "|".join(error_names(self.controller_error, protocol.CONTROLLER_ERRORS_05))
                parts.append(f"controller error 0x{self.controller_error:08X} {names}")
            elif flags and flags.controller_error_flag:
                parts.append("controller error")
        if not parts:
            return None
        return f"node {self.node_id}: " + "; ".join(parts)

    def _names(self, bits: int) -> list[str]:
        return error_names(bits, self._table)

    # -- sending ---------------------------------------------------------------------------

    def _zero_command(self, mode: str) -> can.Message:
        if mode == "torque":
            return self._frame(protocol.CMD_SET_INPUT_TORQUE, encode_set_input_torque(0.0))
        return self._frame(protocol.CMD_SET_INPUT_VEL, encode_set_input_vel(0.0, 0.0))

    def _frame(self, cmd: int, data: bytes = b"") -> can.Message:
        return make_frame(self.node_id, cmd, data)

    def arm_frames(self, mode: str) -> list[can.Message]:
        """Clear_Errors, Set_Controller_Mode(mode, passthrough), a zero command, closed loop.

        The zero command comes before arming because the firmware keeps the last input across
        IDLE -> CLOSED_LOOP_CONTROL: a stale setpoint would otherwise act at once.
        """
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.mode = mode
        control = {"torque": protocol.CONTROL_MODE_TORQUE,
                   "velocity": protocol.CONTROL_MODE_VELOCITY}[mode]
        return [
            self._frame(protocol.CMD_CLEAR_ERRORS, encode_clear_errors(self.firmware)),
            self._frame(protocol.CMD_SET_CONTROLLER_MODE,
                        encode_set_controller_mode(control, protocol.INPUT_MODE_PASSTHROUGH)),
            self._zero_command(mode),
            self._frame(protocol.CMD_SET_AXIS_STATE,
                        encode_set_axis_state(protocol.AXIS_STATE_CLOSED_LOOP_CONTROL)),
        ]

    def command_frames(self, value: float) -> list[can.Message]:
        mode, motor = self._setpoint(value)
        if mode == "torque":
            return [self._frame(protocol.CMD_SET_INPUT_TORQUE, encode_set_input_torque(motor))]
        return [self._frame(protocol.CMD_SET_INPUT_VEL, encode_set_input_vel(motor, 0.0))]

    def disarm_frames(self) -> list[can.Message]:
        """Zero command (both kinds when no mode was chosen yet), then Set_Axis_State IDLE."""
        zeros = [self._zero_command(m) for m in ((self.mode,) if self.mode else MODES)]
        idle = self._frame(protocol.CMD_SET_AXIS_STATE,
                           encode_set_axis_state(protocol.AXIS_STATE_IDLE))
        return [*zeros, idle]

    def estop_frames(self) -> list[can.Message]:
        """Estop: the ODrive disarms and latches ESTOP_REQUESTED until Clear_Errors."""
        return [self._frame(protocol.CMD_ESTOP)]

    def request_frames(self) -> list[can.Message]:
        """RTR requests for the feedback this ODrive is not configured to send cyclically."""
        out: list[can.Message] = []
        if not self.encoder_cyclic:
            out.append(make_request(self.node_id, protocol.CMD_GET_ENCODER_ESTIMATES))
        if self._v06 and not self.torques_cyclic:
            out.append(make_request(self.node_id, protocol.CMD_GET_TORQUES))
        return out

    def error_request_frames(self) -> list[can.Message]:
        """RTR requests for error detail: Get_Error (0.6) or motor + controller error (0.5)."""
        if self._v06:
            return [make_request(self.node_id, protocol.CMD_GET_ERROR)]
        return [
            make_request(self.node_id, protocol.CMD_GET_MOTOR_ERROR),
            make_request(self.node_id, protocol.CMD_GET_CONTROLLER_ERROR),
        ]
