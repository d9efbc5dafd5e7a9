"""What every host here shares (:class:`HostBase`): the node, its mount, the motor-side clamps,
the feedback, the count of refused frames and the armed mode.

A kind's host subclasses it and supplies its protocol: :meth:`HostBase._decode` for the
standard frames it is handed, the receive filters, the arming and command frames.
"""

from __future__ import annotations

import math
from collections import Counter

import can

from .base import DriverError, WheelFeedback, WheelMount
from .wire import motor_setpoint, positive_or_none

MODES = ("torque", "velocity")


class HostBase:
    """The bridge's end of one driver, less its protocol.

    ``torque_limit`` [N m] and ``vel_limit`` [turns/s] are motor-side clamps on every command
    (None: none). ``rejected`` counts refused frames by reason; error frames and extended ids
    are refused here (``error_frame``, ``extended_id``) before the protocol sees them.
    """

    def __init__(self, node_id: int, mount: WheelMount, *, torque_limit: float | None,
                 vel_limit: float | None) -> None:
        self.node_id = node_id
        self.mount = mount
        self.torque_limit = positive_or_none(torque_limit, "torque_limit")
        self.vel_limit = positive_or_none(vel_limit, "vel_limit")
        self.feedback = WheelFeedback()
        self.mode: str | None = None
        self.rejected: Counter[str] = Counter()

    def handle(self, msg: can.Message) -> bool:
        if msg.is_error_frame:
            return self._reject("error_frame")
        if msg.is_extended_id:
            return self._reject("extended_id")
        return self._decode(msg)

    def _decode(self, msg: can.Message) -> bool:
        """:meth:`handle` for a standard data or remote frame."""
        raise NotImplementedError

    def _reject(self, reason: str) -> bool:
        self.rejected[reason] += 1
        return False

    def _accept(self, **wheel_values: float) -> bool:
        """Store decoded feedback (``angle``, ``speed``, ``torque``, wheel units) unless one is
        not finite: then nothing is stored and the frame is refused (``nonfinite``). Checked
        after conversion, as a huge finite value can still overflow through the gear."""
        if not all(math.isfinite(v) for v in wheel_values.values()):
            return self._reject("nonfinite")
        for name, value in wheel_values.items():
            setattr(self.feedback, name, value)
        return True

    def is_armed(self) -> bool:
        return self.feedback.armed

    def _setpoint(self, value: float) -> tuple[str, float]:
        """The mode :meth:`arm_frames` chose and one cycle's command in it on the motor side,
        clamped (:func:`drivers.wire.motor_setpoint`); a command before arming is an error."""
        mode = self.mode
        if mode is None:
            raise DriverError(f"node {self.node_id}: command before arm_frames() chose a mode")
        return mode, motor_setpoint(self.mount, mode, value, self.torque_limit, self.vel_limit)
