"""CiA 402 drive profile: controlword, statusword states, modes, objects, scaling, and the PDO
layouts the bridge maps."""

from __future__ import annotations

import math
from dataclasses import dataclass

from .. import tables
from ..canopen.objects import COMMUNICATION_OBJECT_NAMES, object_label, pdo_parameter
from ..canopen.pdo import PdoLayout
from ..canopen.sdo_client import SdoTransfer

# Controlword 0x6040 commands (bits 0-3 and 7).
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080  # acts on the rising edge of bit 7

# Statusword 0x6041 states, named as canopen's BaseNode402 names them.
NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
READY_TO_SWITCH_ON = "READY TO SWITCH ON"
SWITCHED_ON = "SWITCHED ON"
OPERATION_ENABLED = "OPERATION ENABLED"
QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
FAULT = "FAULT"
STATUSWORD_STATES: tuple[tuple[str, int, int], ...] = (
    (NOT_READY_TO_SWITCH_ON, 0x4F, 0x00),
    (SWITCH_ON_DISABLED, 0x4F, 0x40),
    (READY_TO_SWITCH_ON, 0x6F, 0x21),
    (SWITCHED_ON, 0x6F, 0x23),
    (OPERATION_ENABLED, 0x6F, 0x27),
    (QUICK_STOP_ACTIVE, 0x6F, 0x07),
    (FAULT_REACTION_ACTIVE, 0x4F, 0x0F),
    (FAULT, 0x4F, 0x08),
)
SW_VOLTAGE_ENABLED = 0x0010
SW_REMOTE = 0x0200
# The statusword bits of each state, as the emulated drive reports them (with SW_REMOTE).
STATUSWORD_BITS: dict[str, int] = {
    NOT_READY_TO_SWITCH_ON: 0x0000,
    SWITCH_ON_DISABLED: 0x0040,
    READY_TO_SWITCH_ON: 0x0021 | SW_VOLTAGE_ENABLED,
    SWITCHED_ON: 0x0023 | SW_VOLTAGE_ENABLED,
    OPERATION_ENABLED: 0x0027 | SW_VOLTAGE_ENABLED,
    QUICK_STOP_ACTIVE: 0x0007 | SW_VOLTAGE_ENABLED,
    FAULT_REACTION_ACTIVE: 0x000F | SW_VOLTAGE_ENABLED,
    FAULT: 0x0008,
}

# Device control: the state each controlword command leads to from each state (CiA 402's
# transition numbers); a pair that is missing changes nothing.
DEVICE_CONTROL: dict[tuple[str, str], str] = {
    (SWITCH_ON_DISABLED, "shutdown"): READY_TO_SWITCH_ON,  # 2
    (READY_TO_SWITCH_ON, "switch on"): SWITCHED_ON,  # 3
    (READY_TO_SWITCH_ON, "enable operation"): OPERATION_ENABLED,  # 3 + 4
    (READY_TO_SWITCH_ON, "disable voltage"): SWITCH_ON_DISABLED,  # 7
    (READY_TO_SWITCH_ON, "quick stop"): SWITCH_ON_DISABLED,  # 7
    (SWITCHED_ON, "enable operation"): OPERATION_ENABLED,  # 4
    (SWITCHED_ON, "shutdown"): READY_TO_SWITCH_ON,  # 6
    (SWITCHED_ON, "disable voltage"): SWITCH_ON_DISABLED,  # 10
    (SWITCHED_ON, "quick stop"): SWITCH_ON_DISABLED,  # 10
    (OPERATION_ENABLED, "switch on"): SWITCHED_ON,  # 5, disable operation
    (OPERATION_ENABLED, "shutdown"): READY_TO_SWITCH_ON,  # 8
    (OPERATION_ENABLED, "disable voltage"): SWITCH_ON_DISABLED,  # 9
    (OPERATION_ENABLED, "quick stop"): QUICK_STOP_ACTIVE,  # 11, then per 0x605A
    (QUICK_STOP_ACTIVE, "disable voltage"): SWITCH_ON_DISABLED,  # 12
    (QUICK_STOP_ACTIVE, "enable operation"): OPERATION_ENABLED,  # 16
}
# The controlword that takes each state one step towards OPERATION ENABLED (transitions 2, 3
# and 4 above); from the others, disable voltage leads back to SWITCH ON DISABLED.
ENABLE_PATH: dict[str, int] = {
    SWITCH_ON_DISABLED: CW_SHUTDOWN,
    READY_TO_SWITCH_ON: CW_SWITCH_ON,
    SWITCHED_ON: CW_ENABLE_OPERATION,
}


def controlword_command(controlword: int) -> str:
    """The command a controlword gives (bits 0-3; fault reset, bit 7's rising edge, apart):
    ``disable voltage``, ``quick stop``, ``shutdown``, ``switch on`` or ``enable operation``."""
    if not controlword & 0x02:
        return "disable voltage"
    if controlword & 0x06 == 0x02:
        return "quick stop"
    if controlword & 0x07 == 0x06:
        return "shutdown"
    return "enable operation" if controlword & 0x08 else "switch on"


MODE_NONE = 0
MODE_CSV = 9  # cyclic synchronous velocity
MODE_CST = 10  # cyclic synchronous torque
MODE_NAMES: dict[int, str] = {
    0: "NO MODE",
    1: "PROFILED POSITION",
    3: "PROFILED VELOCITY",
    4: "PROFILED TORQUE",
    6: "HOMING",
    7: "INTERPOLATED POSITION",
    8: "CYCLIC SYNCHRONOUS POSITION",
    MODE_CSV: "CYCLIC SYNCHRONOUS VELOCITY",
    MODE_CST: "CYCLIC SYNCHRONOUS TORQUE",
}
MODE_SUPPORT_BITS: dict[int, int] = {1: 0x01, 3: 0x04, 4: 0x08, 6: 0x20, 7: 0x40, 8: 0x80,
                                     MODE_CSV: 0x100, MODE_CST: 0x200}
OD_ERROR_CODE = 0x603F
OD_CONTROLWORD = 0x6040
OD_STATUSWORD = 0x6041
OD_QUICK_STOP_OPTION = 0x605A
OD_MODES = 0x6060
OD_MODES_DISPLAY = 0x6061
OD_POSITION_ACTUAL = 0x6064
OD_VELOCITY_ACTUAL = 0x606C
OD_TARGET_TORQUE = 0x6071
OD_MAX_TORQUE = 0x6072
OD_RATED_TORQUE = 0x6076
OD_TORQUE_ACTUAL = 0x6077
OD_INTERPOLATION_PERIOD = 0x60C2
OD_TARGET_VELOCITY = 0x60FF
OD_SUPPORTED_MODES = 0x6502

# What error messages call the objects: CiA 301's and this profile's.
OBJECT_NAMES: dict[int, str] = {**COMMUNICATION_OBJECT_NAMES,
                                **tables.load("drivers.cia402", "profile.yaml")["object_name"]}


def object_name(index: int, subindex: int) -> str:
    """``0x1600:01 (RPDO1 mapping)``: how error messages name an object."""
    name = OBJECT_NAMES.get(index)
    if name is None and (pdo := pdo_parameter(index)) is not None:
        name = str(pdo)
    label = object_label(index, subindex)
    return f"{label} ({name})" if name else label


def statusword_state(statusword: int) -> str:
    """The 402 state a statusword reports (``UNKNOWN`` when no pattern matches)."""
    for name, mask, value in STATUSWORD_STATES:
        if statusword & mask == value:
            return name
    return "UNKNOWN"


def interpolation_period(seconds: float) -> tuple[int, int]:
    """0x60C2 (sub1 value, sub2 index) for a period: ``5 ms -> (5, -3)``, ``2.5 ms -> (25, -4)``.

    Milliseconds first: many drives accept only index -3.
    """
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"interpolation period must be positive, got {seconds}")
    for index in (-3, -4, -5, -6, -2, -1, 0):
        value = seconds / 10.0**index
        rounded = round(value)
        if 1 <= rounded <= 255 and abs(value - rounded) <= 1e-6 * value:
            return rounded, index
    raise ValueError(f"{seconds} s is not expressible as 0x60C2 (1..255 x 10^-6..10^0 s)")


def interpolation_period_writes(seconds: float) -> tuple[SdoTransfer, SdoTransfer]:
    """The SDO writes that set 0x60C2 to a period: sub 1 the value (UNSIGNED8), sub 2 the
    power of ten (INTEGER8)."""
    value, index = interpolation_period(seconds)
    return (SdoTransfer(OD_INTERPOLATION_PERIOD, 1, "B", value),
            SdoTransfer(OD_INTERPOLATION_PERIOD, 2, "b", index))


# The host's mappings: RPDO1 carries the command, TPDO1 and TPDO2 the feedback.
RPDO1_TORQUE = PdoLayout(((OD_CONTROLWORD, 0, "H"), (OD_TARGET_TORQUE, 0, "h")))
RPDO1_VELOCITY = PdoLayout(((OD_CONTROLWORD, 0, "H"), (OD_TARGET_VELOCITY, 0, "i")))
TPDO1_STATUS_POSITION = PdoLayout(((OD_STATUSWORD, 0, "H"), (OD_POSITION_ACTUAL, 0, "i")))
TPDO2_VELOCITY_TORQUE = PdoLayout(((OD_VELOCITY_ACTUAL, 0, "i"), (OD_TORQUE_ACTUAL, 0, "h")))


@dataclass(frozen=True)
class Cia402Scaling:
    """Drive units <-> motor units, shared by host and device so they cannot drift apart.

    ``increments_per_rev``: 0x6064 position increments per motor turn (encoder counts, e.g.
    4096). ``velocity_units_per_rev_s``: 0x606C / 0x60FF units per motor turn/s (60 when the
    drive's velocity unit is rpm, the usual default; ``increments_per_rev`` for inc/s).
    ``rated_torque_mnm``: 0x6076 motor rated torque [mN m]; 0x6071 / 0x6077 are per-mille of it.
    """

    increments_per_rev: float
    velocity_units_per_rev_s: float = 60.0
    rated_torque_mnm: float = 1000.0

    def __post_init__(self) -> None:
        for name in ("increments_per_rev", "velocity_units_per_rev_s", "rated_torque_mnm"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")

    def turns(self, increments: float) -> float:
        return increments / self.increments_per_rev

    def increments(self, turns: float) -> float:
        return turns * self.increments_per_rev

    def turns_per_s(self, velocity_units: float) -> float:
        return velocity_units / self.velocity_units_per_rev_s

    def velocity_units(self, turns_per_s: float) -> float:
        return turns_per_s * self.velocity_units_per_rev_s

    def torque_nm(self, permille: float) -> float:
        return permille * self.rated_torque_mnm * 1e-6

    def permille(self, torque_nm: float) -> float:
        return torque_nm * 1e6 / self.rated_torque_mnm


__all__ = ["CW_DISABLE_VOLTAGE", "CW_ENABLE_OPERATION", "CW_FAULT_RESET", "CW_QUICK_STOP",
           "CW_SHUTDOWN", "CW_SWITCH_ON", "DEVICE_CONTROL", "ENABLE_PATH", "FAULT",
           "FAULT_REACTION_ACTIVE", "MODE_CST", "MODE_CSV", "MODE_NAMES", "MODE_NONE",
           "MODE_SUPPORT_BITS", "NOT_READY_TO_SWITCH_ON", "OBJECT_NAMES", "OD_CONTROLWORD",
           "OD_ERROR_CODE", "OD_INTERPOLATION_PERIOD", "OD_MAX_TORQUE", "OD_MODES",
           "OD_MODES_DISPLAY", "OD_POSITION_ACTUAL", "OD_QUICK_STOP_OPTION", "OD_RATED_TORQUE",
           "OD_STATUSWORD", "OD_SUPPORTED_MODES", "OD_TARGET_TORQUE", "OD_TARGET_VELOCITY",
           "OD_TORQUE_ACTUAL", "OD_VELOCITY_ACTUAL", "OPERATION_ENABLED", "QUICK_STOP_ACTIVE",
           "READY_TO_SWITCH_ON", "RPDO1_TORQUE", "RPDO1_VELOCITY", "STATUSWORD_BITS",
           "STATUSWORD_STATES", "SWITCHED_ON", "SWITCH_ON_DISABLED", "SW_REMOTE",
           "SW_VOLTAGE_ENABLED", "TPDO1_STATUS_POSITION", "TPDO2_VELOCITY_TORQUE", "Cia402Scaling",
           "controlword_command", "interpolation_period", "interpolation_period_writes",
           "object_name", "statusword_state"]
