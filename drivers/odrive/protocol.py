"""ODrive CAN Simple on the wire: ids, message layouts, enums and error tables, the codec.

The enumerations and error names are data (``enums.yaml`` beside this module); the tables and
the named codes the code uses are derived from it here."""

from __future__ import annotations

import math
from struct import Struct
from typing import NamedTuple

import can

from ..tables import code, load
from ..wire import CodecError, Layout

__all__ = [
    "AXIS_ERRORS_05",
    "AXIS_ERROR_05_CONTROLLER_FAILED",
    "AXIS_ERROR_05_ESTOP_REQUESTED",
    "AXIS_ERROR_05_INVALID_STATE",
    "AXIS_ERROR_05_WATCHDOG_TIMER_EXPIRED",
    "AXIS_STATE_CLOSED_LOOP_CONTROL",
    "AXIS_STATE_IDLE",
    "AXIS_STATE_NAMES",
    "AXIS_STATE_UNDEFINED",
    "CMD_CLEAR_ERRORS",
    "CMD_ESTOP",
    "CMD_GET_CONTROLLER_ERROR",
    "CMD_GET_ENCODER_ERROR",
    "CMD_GET_ENCODER_ESTIMATES",
    "CMD_GET_ERROR",
    "CMD_GET_MOTOR_ERROR",
    "CMD_GET_TORQUES",
    "CMD_HEARTBEAT",
    "CMD_MASK",
    "CMD_SET_AXIS_STATE",
    "CMD_SET_CONTROLLER_MODE",
    "CMD_SET_INPUT_POS",
    "CMD_SET_INPUT_TORQUE",
    "CMD_SET_INPUT_VEL",
    "COMMAND_NAMES",
    "COMMAND_NAMES_BY_FIRMWARE",
    "CONTROLLER_ERRORS_05",
    "CONTROLLER_ERROR_05_OVERSPEED",
    "CONTROL_MODE_POSITION",
    "CONTROL_MODE_TORQUE",
    "CONTROL_MODE_VELOCITY",
    "CONTROL_MODE_VOLTAGE",
    "ERROR_ESTOP_REQUESTED",
    "ERROR_INITIALIZING",
    "ERROR_VELOCITY_LIMIT_VIOLATION",
    "ERROR_WATCHDOG_TIMER_EXPIRED",
    "F32",
    "F32X2",
    "FIRMWARES",
    "INPUT_MODE_PASSTHROUGH",
    "NODE_ID_MAX",
    "NODE_MASK",
    "ODRIVE_ERRORS",
    "PROCEDURE_RESULT_BUSY",
    "PROCEDURE_RESULT_DISARMED",
    "PROCEDURE_RESULT_NAMES",
    "PROCEDURE_RESULT_SUCCESS",
    "CodecError",
    "Heartbeat",
    "HeartbeatV05",
    "arbitration_id",
    "axis_state_name",
    "check_node_id",
    "decode_encoder_estimates",
    "decode_get_error",
    "decode_heartbeat",
    "decode_heartbeat_v05",
    "decode_set_axis_state",
    "decode_set_controller_mode",
    "decode_set_input_torque",
    "decode_set_input_vel",
    "decode_torques",
    "decode_u32_error",
    "decode_u64_error",
    "encode_clear_errors",
    "encode_encoder_estimates",
    "encode_get_error",
    "encode_heartbeat",
    "encode_heartbeat_v05",
    "encode_set_axis_state",
    "encode_set_controller_mode",
    "encode_set_input_torque",
    "encode_set_input_vel",
    "encode_torques",
    "encode_u32_error",
    "encode_u64_error",
    "error_names",
    "f32",
    "make_frame",
    "make_request",
    "normalise_firmware",
    "split_id",
]

FIRMWARES = ("0.6", "0.5")

_ENUMS = load("drivers.odrive", "enums.yaml")

# CAN Simple's message names by command and firmware family (what a report prints).
COMMAND_NAMES_BY_FIRMWARE = {family: _ENUMS[f"command_{family}"] for family in FIRMWARES}
_COMMANDS_06, _COMMANDS_05 = COMMAND_NAMES_BY_FIRMWARE["0.6"], COMMAND_NAMES_BY_FIRMWARE["0.5"]
COMMAND_NAMES = {cmd: name for cmd, name in _COMMANDS_06.items() if _COMMANDS_05[cmd] == name}

CMD_HEARTBEAT = code(_COMMANDS_06, "Heartbeat")
CMD_ESTOP = code(_COMMANDS_06, "Estop")
CMD_GET_ERROR = code(_COMMANDS_06, "Get_Error")  # 0.5: Get_Motor_Error (same id)
CMD_GET_MOTOR_ERROR = code(_COMMANDS_05, "Get_Motor_Error")
CMD_GET_ENCODER_ERROR = code(_COMMANDS_05, "Get_Encoder_Error")  # 0.5 only
CMD_SET_AXIS_STATE = code(_COMMANDS_06, "Set_Axis_State")
CMD_GET_ENCODER_ESTIMATES = code(_COMMANDS_06, "Get_Encoder_Estimates")
CMD_SET_CONTROLLER_MODE = code(_COMMANDS_06, "Set_Controller_Mode")
CMD_SET_INPUT_POS = code(_COMMANDS_06, "Set_Input_Pos")
CMD_SET_INPUT_VEL = code(_COMMANDS_06, "Set_Input_Vel")
CMD_SET_INPUT_TORQUE = code(_COMMANDS_06, "Set_Input_Torque")
CMD_CLEAR_ERRORS = code(_COMMANDS_06, "Clear_Errors")
CMD_GET_TORQUES = code(_COMMANDS_06, "Get_Torques")  # 0.6 only (0.5: Get_ADC_Voltage)
CMD_GET_CONTROLLER_ERROR = code(_COMMANDS_05, "Get_Controller_Error")  # 0.5 only (0.6: Get_Powers)

AXIS_STATE_NAMES = _ENUMS["axis_state"]
PROCEDURE_RESULT_NAMES = _ENUMS["procedure_result"]
# 0.6.x ODriveError (heartbeat Axis_Error, Get_Error active_errors / disarm_reason).
ODRIVE_ERRORS = _ENUMS["odrive_error"]
# 0.5.x Axis.Error (as of 0.5.6) and Controller.Error.
AXIS_ERRORS_05 = _ENUMS["axis_error_0.5"]
CONTROLLER_ERRORS_05 = _ENUMS["controller_error_0.5"]

NODE_ID_MAX = 0x3F
CMD_MASK = 0x1F
NODE_MASK = 0x7E0

CONTROL_MODE_VOLTAGE = 0
CONTROL_MODE_TORQUE = 1
CONTROL_MODE_VELOCITY = 2
CONTROL_MODE_POSITION = 3
INPUT_MODE_PASSTHROUGH = 1

# The states, results and error bits the host and the emulator use by name.
AXIS_STATE_UNDEFINED = code(AXIS_STATE_NAMES, "UNDEFINED")
AXIS_STATE_IDLE = code(AXIS_STATE_NAMES, "IDLE")
AXIS_STATE_CLOSED_LOOP_CONTROL = code(AXIS_STATE_NAMES, "CLOSED_LOOP_CONTROL")
PROCEDURE_RESULT_SUCCESS = code(PROCEDURE_RESULT_NAMES, "SUCCESS")
PROCEDURE_RESULT_BUSY = code(PROCEDURE_RESULT_NAMES, "BUSY")
PROCEDURE_RESULT_DISARMED = code(PROCEDURE_RESULT_NAMES, "DISARMED")
ERROR_INITIALIZING = code(ODRIVE_ERRORS, "INITIALIZING")
ERROR_WATCHDOG_TIMER_EXPIRED = code(ODRIVE_ERRORS, "WATCHDOG_TIMER_EXPIRED")
ERROR_ESTOP_REQUESTED = code(ODRIVE_ERRORS, "ESTOP_REQUESTED")
ERROR_VELOCITY_LIMIT_VIOLATION = code(ODRIVE_ERRORS, "VELOCITY_LIMIT_VIOLATION")
AXIS_ERROR_05_INVALID_STATE = code(AXIS_ERRORS_05, "INVALID_STATE")
AXIS_ERROR_05_CONTROLLER_FAILED = code(AXIS_ERRORS_05, "CONTROLLER_FAILED")
AXIS_ERROR_05_WATCHDOG_TIMER_EXPIRED = code(AXIS_ERRORS_05, "WATCHDOG_TIMER_EXPIRED")
AXIS_ERROR_05_ESTOP_REQUESTED = code(AXIS_ERRORS_05, "ESTOP_REQUESTED")
CONTROLLER_ERROR_05_OVERSPEED = code(CONTROLLER_ERRORS_05, "OVERSPEED")


def error_names(bits: int, table: dict[int, str]) -> list[str]:
    """Names of the set bits, lowest first; bits missing from ``table`` as ``UNKNOWN_0x...``."""
    names: list[str] = []
    bit = 1
    while bits >= bit:
        if bits & bit:
            names.append(table.get(bit, f"UNKNOWN_0x{bit:08X}"))
        bit <<= 1
    return names


def axis_state_name(state: int) -> str:
    return AXIS_STATE_NAMES.get(state, f"UNKNOWN_STATE_{state}")


def normalise_firmware(firmware: str) -> str:
    """``"0.6"``, ``"0.6.10"`` -> ``"0.6"``; ``"0.5.6"`` -> ``"0.5"``; anything else is refused."""
    for family in FIRMWARES:
        if firmware == family or firmware.startswith(family + "."):
            return family
    raise ValueError(f"unsupported ODrive firmware {firmware!r}; expected one of {FIRMWARES}")


def check_node_id(node_id: int) -> None:
    if not (isinstance(node_id, int) and 0 <= node_id <= NODE_ID_MAX):
        raise ValueError(f"ODrive node id must be 0..{NODE_ID_MAX}, got {node_id!r}")


F32 = Struct("<f")
F32X2 = Struct("<ff")

_F32_MAX = 3.4028234663852886e38


def f32(x: float) -> float:
    # struct refuses finite doubles beyond the f32 range; saturate them (NaN and inf pass as is).
    if math.isfinite(x) and abs(x) > _F32_MAX:
        return math.copysign(_F32_MAX, x)
    return x


def arbitration_id(node_id: int, cmd: int) -> int:
    return (node_id << 5) | cmd


def split_id(arbitration: int) -> tuple[int, int]:
    """(node_id, cmd_id) of an 11-bit CAN Simple id."""
    return (arbitration >> 5) & NODE_ID_MAX, arbitration & CMD_MASK


class Heartbeat(NamedTuple):
    """0x01 as sent by firmware 0.6.x."""

    axis_error: int
    axis_state: int
    procedure_result: int
    trajectory_done: bool


class HeartbeatV05(NamedTuple):
    """0x01 as sent by firmware 0.5.x."""

    axis_error: int
    axis_state: int
    motor_error_flag: bool
    encoder_error_flag: bool
    controller_error_flag: bool
    trajectory_done: bool


# Every message's payload: 8 bytes (zero padded), except where the firmware reads only the
# first bytes of any frame at least that long (``at_least``).
_HEARTBEAT_06 = Layout("<IBBBx", "heartbeat")  # axis_error, state, procedure_result, flags
_HEARTBEAT_05 = Layout("<IBBBB", "heartbeat")  # axis_error, state, motor, encoder, controller
_ENCODER_ESTIMATES = Layout("<ff", "encoder estimates")
_TORQUES = Layout("<ff", "torques")
_GET_ERROR = Layout("<II", "get error")
_MOTOR_ERROR_05 = Layout("<Q", "motor error")
_ERROR_05 = Layout("<I", "error", 8)
_SET_AXIS_STATE = Layout("<I", "set axis state", 8, at_least=True)
_SET_CONTROLLER_MODE = Layout("<II", "set controller mode")
_SET_INPUT_VEL = Layout("<ff", "set input vel")
_SET_INPUT_TORQUE = Layout("<f", "set input torque", 8, at_least=True)
_CLEAR_ERRORS_06 = Layout("<B", "clear errors")


def encode_heartbeat(
    axis_error: int, axis_state: int, procedure_result: int = 0, trajectory_done: bool = True
) -> bytes:
    return _HEARTBEAT_06.pack(axis_error, axis_state, procedure_result,
                              1 if trajectory_done else 0)


def decode_heartbeat(data: bytes | bytearray) -> Heartbeat:
    error, state, result, flags = _HEARTBEAT_06.unpack(data)
    return Heartbeat(error, state, result, bool(flags & 0x01))


def encode_heartbeat_v05(
    axis_error: int,
    axis_state: int,
    motor_error_flag: bool = False,
    encoder_error_flag: bool = False,
    controller_error_flag: bool = False,
    trajectory_done: bool = True,
) -> bytes:
    controller = (1 if controller_error_flag else 0) | (0x80 if trajectory_done else 0)
    return _HEARTBEAT_05.pack(
        axis_error, axis_state, int(motor_error_flag), int(encoder_error_flag), controller
    )


def decode_heartbeat_v05(data: bytes | bytearray) -> HeartbeatV05:
    error, state, motor, encoder, controller = _HEARTBEAT_05.unpack(data)
    return HeartbeatV05(
        error,
        state,
        bool(motor & 1),
        bool(encoder & 1),
        bool(controller & 1),
        bool(controller & 0x80),
    )


def encode_encoder_estimates(pos_turns: float, vel_turns_s: float) -> bytes:
    return _ENCODER_ESTIMATES.pack(f32(pos_turns), f32(vel_turns_s))


def decode_encoder_estimates(data: bytes | bytearray) -> tuple[float, float]:
    """(pos [rev], vel [rev/s]), possibly non-finite."""
    return _ENCODER_ESTIMATES.unpack(data)


def encode_torques(target_nm: float, estimate_nm: float) -> bytes:
    return _TORQUES.pack(f32(target_nm), f32(estimate_nm))


def decode_torques(data: bytes | bytearray) -> tuple[float, float]:
    """(torque target, torque estimate) [N m], possibly non-finite."""
    return _TORQUES.unpack(data)


def encode_get_error(active_errors: int, disarm_reason: int) -> bytes:
    return _GET_ERROR.pack(active_errors, disarm_reason)


def decode_get_error(data: bytes | bytearray) -> tuple[int, int]:
    """(active_errors, disarm_reason)."""
    return _GET_ERROR.unpack(data)


def encode_u64_error(bits: int) -> bytes:
    """0.5.x Get_Motor_Error: one u64 in 8 bytes."""
    return _MOTOR_ERROR_05.pack(bits)


def decode_u64_error(data: bytes | bytearray) -> int:
    return _MOTOR_ERROR_05.unpack(data)[0]


def encode_u32_error(bits: int) -> bytes:
    """0.5.x Get_Encoder_Error / Get_Controller_Error: u32 at byte 0 of an 8-byte frame."""
    return _ERROR_05.pack(bits)


def decode_u32_error(data: bytes | bytearray) -> int:
    return _ERROR_05.unpack(data)[0]


def encode_set_axis_state(state: int) -> bytes:
    """8 bytes, as both CAN Simple DBCs (0.5.6, 0.6.x) give it: the state, then zeros."""
    return _SET_AXIS_STATE.pack(state)


def decode_set_axis_state(data: bytes | bytearray) -> int:
    # Longer frames (e.g. DLC 8 from ODriveArduino) are fine: the firmware reads bytes 0-3.
    return _SET_AXIS_STATE.unpack(data)[0]


def encode_set_controller_mode(control_mode: int, input_mode: int) -> bytes:
    return _SET_CONTROLLER_MODE.pack(control_mode, input_mode)


def decode_set_controller_mode(data: bytes | bytearray) -> tuple[int, int]:
    """(control_mode, input_mode)."""
    return _SET_CONTROLLER_MODE.unpack(data)


def encode_set_input_vel(vel_turns_s: float, torque_ff_nm: float = 0.0) -> bytes:
    return _SET_INPUT_VEL.pack(f32(vel_turns_s), f32(torque_ff_nm))


def decode_set_input_vel(data: bytes | bytearray) -> tuple[float, float]:
    """(vel [rev/s], torque feed-forward [N m])."""
    return _SET_INPUT_VEL.unpack(data)


def encode_set_input_torque(torque_nm: float) -> bytes:
    """8 bytes, as both CAN Simple DBCs give it (the firmware reads bytes 0-3 of any length)."""
    return _SET_INPUT_TORQUE.pack(f32(torque_nm))


def decode_set_input_torque(data: bytes | bytearray) -> float:
    return _SET_INPUT_TORQUE.unpack(data)[0]


def encode_clear_errors(firmware: str = "0.6", identify: bool = False) -> bytes:
    """0.6: one ``identify`` byte (as ros_odrive sends it); 0.5: no payload."""
    if normalise_firmware(firmware) == "0.5":
        return b""
    return _CLEAR_ERRORS_06.pack(1 if identify else 0)


def make_frame(
    node_id: int, cmd: int, data: bytes | bytearray = b"", *, timestamp: float = 0.0
) -> can.Message:
    return can.Message(
        timestamp=timestamp,
        arbitration_id=(node_id << 5) | cmd,
        is_extended_id=False,
        data=data,
    )


def make_request(node_id: int, cmd: int, *, dlc: int = 8, timestamp: float = 0.0) -> can.Message:
    """An RTR request for a Get_ message; DLC = the answer's length, as CAN expects of RTRs."""
    return can.Message(
        timestamp=timestamp,
        arbitration_id=(node_id << 5) | cmd,
        is_extended_id=False,
        is_remote_frame=True,
        dlc=dlc,
    )
