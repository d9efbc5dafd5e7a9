"""What every emulated driver here shares (:class:`DeviceBase`): the node, the motor-side limits
it enforces, fault injection's silence, the count of frames it ignored and the motor state the
plant's physics sets. A kind's device subclasses it and supplies its protocol."""

from __future__ import annotations

import math
from collections import Counter


class DeviceBase:
    """The plant's end of one driver, less its protocol.

    ``torque_limit_nm`` and ``vel_limit_turns_s`` are the driver's own limits, motor side
    (inf: none). ``silent`` (fault injection): transmit nothing, still listen.
    """

    def __init__(self, node_id: int, *, torque_limit_nm: float = math.inf,
                 vel_limit_turns_s: float = math.inf) -> None:
        for name, value in (("torque_limit_nm", torque_limit_nm),
                            ("vel_limit_turns_s", vel_limit_turns_s)):
            if not (value > 0):
                raise ValueError(f"{name} must be positive (inf = none), got {value}")
        self.node_id = node_id
        self.torque_limit_nm = torque_limit_nm
        self.vel_limit_turns_s = vel_limit_turns_s
        self.silent = False
        self.ignored: Counter[str] = Counter()
        # What the physics says (set_motor_state); survives reboots.
        self.turns = 0.0
        self.turns_per_s = 0.0
        self.torque_estimate = 0.0

    def set_motor_state(self, turns: float, turns_per_s: float, torque: float) -> None:
        self.turns = turns
        self.turns_per_s = turns_per_s
        self.torque_estimate = torque
