"""drivers.odrive: wire layouts against frames written out by hand, host and device together.

Every expected frame below is spelled out from the protocol (id = node << 5 | cmd, little-endian
f32 / u32), never produced by the codec under test: e.g. 1.5 = 0x3FC00000 -> ``00 00 c0 3f``.
"""

from __future__ import annotations

import itertools
import math
import uuid
from collections.abc import Iterable

import can
import pytest
from frames import MIRRORED_GEARED, PLAIN, frame
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.base import DriverError, WheelMount
from drivers.odrive import (
    ERROR_WATCHDOG_TIMER_EXPIRED,
    ODRIVE_ERRORS,
    CodecError,
    Heartbeat,
    HeartbeatV05,
    OdriveDevice,
    OdriveHost,
    decode_heartbeat,
    error_names,
)


def wire(msgs: Iterable[can.Message]) -> list[tuple[int, str, bool]]:
    """(id, data hex, rtr) of each frame, after checking they are standard 11-bit frames."""
    out = []
    for m in msgs:
        assert not m.is_extended_id
        assert m.arbitration_id <= 0x7FF
        out.append((m.arbitration_id, bytes(m.data).hex(), m.is_remote_frame))
    return out


def to_device(dev: OdriveDevice, msgs: Iterable[can.Message], now: float) -> list[can.Message]:
    replies: list[can.Message] = []
    for m in msgs:
        replies.extend(dev.handle(m, now))
    return replies


def to_host(host: OdriveHost, msgs: Iterable[can.Message]) -> None:
    for m in msgs:
        host.handle(m)


# --- host frames, byte for byte ------------------------------------------------------------


def test_set_input_torque_node3_literal() -> None:
    host = OdriveHost(3, PLAIN)
    host.arm_frames("torque")
    (msg,) = host.command_frames(1.5)
    assert msg.arbitration_id == 0x06E
    assert bytes(msg.data) == b"\x00\x00\xc0\x3f\x00\x00\x00\x00"  # DLC 8, as the DBCs
    assert msg.dlc == 8
    assert not msg.is_remote_frame and not msg.is_extended_id


def test_set_input_vel_literal() -> None:
    host = OdriveHost(1, PLAIN)
    host.arm_frames("velocity")
    # 4 pi rad/s at the wheel, gear 1 -> 2 turns/s = 0x40000000, torque feed-forward 0.
    assert wire(host.command_frames(4 * math.pi)) == [(0x02D, "0000004000000000", False)]


def test_arm_frames_torque_firmware_06() -> None:
    host = OdriveHost(1, PLAIN)
    assert wire(host.arm_frames("torque")) == [
        (0x038, "00", False),  # Clear_Errors, identify = 0
        (0x02B, "0100000001000000", False),  # Set_Controller_Mode torque / passthrough
        (0x02E, "0000000000000000", False),  # Set_Input_Torque 0
        (0x027, "0800000000000000", False),  # Set_Axis_State CLOSED_LOOP_CONTROL
    ]


def test_arm_frames_velocity_firmware_05() -> None:
    host = OdriveHost(2, PLAIN, firmware="0.5")
    assert wire(host.arm_frames("velocity")) == [
        (0x058, "", False),  # 0.5 Clear_Errors has no payload
        (0x04B, "0200000001000000", False),  # velocity / passthrough
        (0x04D, "0000000000000000", False),  # Set_Input_Vel 0, 0
        (0x047, "0800000000000000", False),
    ]


def test_disarm_and_estop_frames() -> None:
    host = OdriveHost(1, PLAIN)
    # Before any mode is known both zero commands go out.
    assert wire(host.disarm_frames()) == [
        (0x02E, "0000000000000000", False),
        (0x02D, "0000000000000000", False),
        (0x027, "0100000000000000", False),
    ]
    host.arm_frames("torque")
    assert wire(host.disarm_frames()) == [(0x02E, "0000000000000000", False),
                                       (0x027, "0100000000000000", False)]
    (estop,) = host.estop_frames()
    assert (estop.arbitration_id, estop.dlc, estop.is_remote_frame) == (0x022, 0, False)


def test_request_frames_are_rtr() -> None:
    assert OdriveHost(1, PLAIN).request_frames() == []
    polled = OdriveHost(1, PLAIN, encoder_cyclic=False, torques_cyclic=False)
    assert wire(polled.request_frames()) == [(0x029, "", True), (0x03C, "", True)]
    assert [m.dlc for m in polled.request_frames()] == [8, 8]
    # 0.5.x has no torque message: only the encoder is polled.
    old = OdriveHost(1, PLAIN, firmware="0.5", encoder_cyclic=False, torques_cyclic=False)
    assert wire(old.request_frames()) == [(0x029, "", True)]
    assert wire(OdriveHost(1, PLAIN).error_request_frames()) == [(0x023, "", True)]
    assert wire(old.error_request_frames()) == [(0x023, "", True), (0x03D, "", True)]


def test_rx_filters() -> None:
    assert OdriveHost(5, PLAIN).rx_filters() == [
        {"can_id": 0x0A0, "can_mask": 0x7E0, "extended": False}
    ]


def test_mount_direction_and_gear_on_commands() -> None:
    host = OdriveHost(1, MIRRORED_GEARED)
    host.arm_frames("torque")
    # 3 N m at the wheel through 2:1, mirrored -> -1.5 N m at the motor = 0xBFC00000.
    assert wire(host.command_frames(3.0)) == [(0x02E, "0000c0bf00000000", False)]
    host.arm_frames("velocity")
    # 1 wheel turn/s -> 2 motor turns/s, mirrored -> -2.0 = 0xC0000000.
    assert wire(host.command_frames(2 * math.pi)) == [(0x02D, "000000c000000000", False)]


def test_mount_direction_and_gear_on_feedback() -> None:
    host = OdriveHost(1, MIRRORED_GEARED)
    # pos 0.25 rev = 0x3E800000, vel -1.0 rev/s = 0xBF800000
    assert host.handle(frame(0x029, "0000803e000080bf", stamp=12.5))
    assert host.feedback.angle == pytest.approx(-math.pi / 4)  # -0.25 * 2 pi / 2
    assert host.feedback.speed == pytest.approx(math.pi)  # -(-1.0) * 2 pi / 2
    assert host.feedback.stamp == 12.5
    # torque target 0.5 = 0x3F000000, estimate 0.75 = 0x3F400000 -> wheel -(0.75 * 2)
    assert host.handle(frame(0x03C, "0000003f0000403f"))
    assert host.feedback.torque == pytest.approx(-1.5)
    assert host.torque_target == 0.5


def test_command_limits_clamp() -> None:
    host = OdriveHost(1, PLAIN, torque_limit=1.0, vel_limit=3.0)
    host.arm_frames("torque")
    assert wire(host.command_frames(10.0)) == [(0x02E, "0000803f00000000", False)]  # 1.0
    assert wire(host.command_frames(-10.0)) == [(0x02E, "000080bf00000000", False)]  # -1.0
    host.arm_frames("velocity")
    assert wire(host.command_frames(100.0)) == [(0x02D, "0000404000000000", False)]  # 3.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_command_is_zero(bad: float) -> None:
    host = OdriveHost(1, MIRRORED_GEARED, torque_limit=5.0)
    host.arm_frames("torque")
    assert wire(host.command_frames(bad)) == [(0x02E, "0000000000000000", False)]
    host.arm_frames("velocity")
    assert wire(host.command_frames(bad)) == [(0x02D, "0000000000000000", False)]


def test_out_of_range_commands_never_raise() -> None:
    host = OdriveHost(1, WheelMount(gear_ratio=1e-10))
    host.arm_frames("torque")
    # 1e300 / 1e-10 overflows to inf at the motor: sent as zero, not as garbage.
    assert wire(host.command_frames(1e300)) == [(0x02E, "0000000000000000", False)]
    # Finite but beyond f32: saturates to f32 max 0x7F7FFFFF.
    plain = OdriveHost(1, PLAIN)
    plain.arm_frames("torque")
    assert wire(plain.command_frames(1e39)) == [(0x02E, "ffff7f7f00000000", False)]


def test_command_before_arm_and_bad_mode() -> None:
    host = OdriveHost(1, PLAIN)
    with pytest.raises(DriverError):
        host.command_frames(1.0)
    with pytest.raises(ValueError):
        host.arm_frames("position")
    with pytest.raises(ValueError):
        OdriveHost(64, PLAIN)
    with pytest.raises(ValueError):
        OdriveHost(1, PLAIN, firmware="0.4")


# --- heartbeat and error decoding ----------------------------------------------------------


def test_heartbeat_06_hand_written() -> None:
    host = OdriveHost(1, PLAIN)
    # axis_error 0x01000000, state 1 IDLE, procedure_result 3 DISARMED, trajectory_done 1
    assert host.handle(frame(0x021, "0000000101030100", stamp=3.0))
    assert host.heartbeat == Heartbeat(0x01000000, 1, 3, True)
    fb = host.feedback
    assert (fb.state, fb.armed, fb.heartbeat_stamp) == ("IDLE", False, 3.0)
    assert fb.errors == ["WATCHDOG_TIMER_EXPIRED"]
    assert host.fault() == "node 1: axis error 0x01000000 WATCHDOG_TIMER_EXPIRED"
    # CLOSED_LOOP_CONTROL, no error -> armed
    assert host.handle(frame(0x021, "0000000008010100"))
    assert host.is_armed() and host.fault() is None and host.feedback.errors == []
    # closed loop but ESTOP_REQUESTED | DC_BUS_UNDER_VOLTAGE -> not armed
    assert host.handle(frame(0x021, "0002000208000000"))
    assert not host.is_armed()
    assert host.fault() == ("node 1: axis error 0x02000200 DC_BUS_UNDER_VOLTAGE|ESTOP_REQUESTED")


def test_heartbeat_05_hand_written() -> None:
    host = OdriveHost(0, PLAIN, firmware="0.5")
    # axis_error 0x800 (0.5 WATCHDOG_TIMER_EXPIRED), IDLE, no motor/encoder flag,
    # byte 7 = 0x81: controller error flag (bit 0) and trajectory done (bit 7)
    assert host.handle(frame(0x001, "0008000001000081"))
    assert host.heartbeat == HeartbeatV05(0x800, 1, False, False, True, True)
    assert host.feedback.errors == ["WATCHDOG_TIMER_EXPIRED", "CONTROLLER_ERROR"]
    assert host.fault() == "node 0: axis error 0x00000800 WATCHDOG_TIMER_EXPIRED; controller error"
    assert host.handle(frame(0x001, "0000000008000080"))
    assert host.is_armed() and host.fault() is None
    # The same bytes mean something else on 0.6: the firmware setting matters.
    assert decode_heartbeat(bytes.fromhex("0008000001000081")).axis_error == 0x800
    assert error_names(0x800, ODRIVE_ERRORS) == ["DC_BUS_OVER_REGEN_CURRENT"]


def test_get_error_06_and_clearing() -> None:
    host = OdriveHost(1, PLAIN)
    # active_errors 0x02000000 ESTOP_REQUESTED, disarm_reason 0x01000000 WATCHDOG_TIMER_EXPIRED
    assert host.handle(frame(0x023, "0000000200000001"))
    assert (host.active_errors, host.disarm_reason) == (0x02000000, 0x01000000)
    assert host.fault() == (
        "node 1: active errors 0x02000000 ESTOP_REQUESTED; "
        "disarm reason 0x01000000 WATCHDOG_TIMER_EXPIRED"
    )
    assert host.handle(frame(0x021, "0000000001000100"))  # clean heartbeat forgets them
    assert host.fault() is None


def test_get_motor_error_05() -> None:
    host = OdriveHost(1, PLAIN, firmware="0.5")
    assert host.handle(frame(0x023, "0100000000000000"))
    assert host.motor_error == 1
    assert host.fault() == "node 1: motor error 0x1"


def test_error_names() -> None:
    assert error_names(0, ODRIVE_ERRORS) == []
    assert error_names(0x03000000, ODRIVE_ERRORS) == ["WATCHDOG_TIMER_EXPIRED", "ESTOP_REQUESTED"]
    assert error_names(0x80, ODRIVE_ERRORS) == ["UNKNOWN_0x00000080"]
    with pytest.raises(CodecError):
        decode_heartbeat(b"\x00" * 7)


# --- malformed frames ----------------------------------------------------------------------

MALFORMED = [
    ("error_frame", can.Message(is_error_frame=True, is_extended_id=False)),
    ("extended_id", frame(0x029, "0000803e000080bf", ext=True)),
    ("other_node", frame(0x049, "0000803e000080bf")),
    ("rtr", frame(0x029, rtr=True, dlc=8)),
    ("dlc", frame(0x029, "0000803e")),
    ("dlc", frame(0x021, "00000000080101")),
    ("nonfinite", frame(0x029, "0000c07f00000000")),  # pos NaN
    ("nonfinite", frame(0x029, "000000000000807f")),  # vel +inf
    ("nonfinite", frame(0x03C, "000000000000c07f")),  # torque estimate NaN
    ("not_feedback", frame(0x02B, "0100000001000000")),  # a Set_Controller_Mode seen on the bus
]


@pytest.mark.parametrize(("reason", "msg"), MALFORMED)
def test_malformed_frames_are_rejected(reason: str, msg: can.Message) -> None:
    host = OdriveHost(1, PLAIN)
    assert host.handle(frame(0x029, "0000803e000080bf", stamp=1.0))
    before = (host.feedback.angle, host.feedback.speed, host.feedback.stamp)
    assert host.handle(msg) is False
    assert host.rejected[reason] == 1
    assert sum(host.rejected.values()) == 1
    assert (host.feedback.angle, host.feedback.speed, host.feedback.stamp) == before
    assert math.isnan(host.feedback.torque)


def test_torques_frame_is_not_feedback_on_05() -> None:
    host = OdriveHost(1, PLAIN, firmware="0.5")  # 0x1C is Get_ADC_Voltage on 0.5.x
    assert host.handle(frame(0x03C, "0000003f0000403f")) is False
    assert host.rejected["not_feedback"] == 1
    assert math.isnan(host.feedback.torque)


@settings(max_examples=400, deadline=None)
@given(
    cmd=st.integers(0, 31),
    payload=st.binary(min_size=8, max_size=8),
    firmware=st.sampled_from(["0.6", "0.5"]),
    direction=st.sampled_from([-1, 1]),
    gear=st.floats(min_value=1e-3, max_value=1e3),
)
def test_any_8_bytes_never_raise_nor_poison_feedback(
    cmd: int, payload: bytes, firmware: str, direction: int, gear: float
) -> None:
    host = OdriveHost(1, WheelMount(direction, gear), firmware=firmware)
    host.handle(frame(0x03C, "0000003f0000403f"))  # seeds a finite torque on 0.6
    msg = can.Message(arbitration_id=(1 << 5) | cmd, data=payload, is_extended_id=False)
    assert host.handle(msg) in (True, False)
    fb = host.feedback
    assert math.isfinite(fb.angle) and math.isfinite(fb.speed)
    if firmware == "0.6":
        assert math.isfinite(fb.torque)
    else:
        assert math.isnan(fb.torque)  # never set on 0.5: no torque message exists
    fault = host.fault()
    assert fault is None or fault.startswith("node 1: ")


@settings(max_examples=200, deadline=None)
@given(
    arb=st.integers(0, 0x7FF),
    payload=st.binary(max_size=8),
    rtr=st.booleans(),
    ext=st.booleans(),
)
def test_any_frame_shape_never_raises(arb: int, payload: bytes, rtr: bool, ext: bool) -> None:
    host = OdriveHost(1, PLAIN)
    dev = OdriveDevice(1)
    msg = can.Message(
        arbitration_id=arb,
        data=b"" if rtr else payload,
        is_remote_frame=rtr,
        is_extended_id=ext,
        dlc=len(payload),
    )
    host.handle(msg)
    dev.handle(msg, 0.0)
    assert math.isfinite(host.feedback.angle) and math.isfinite(host.feedback.speed)


# --- host and device together, no bus ------------------------------------------------------


def armed_pair(
    mode: str = "torque", mount: WheelMount = PLAIN, **device_kw: float
) -> tuple[OdriveHost, OdriveDevice]:
    host = OdriveHost(1, mount)
    dev = OdriveDevice(1, **device_kw)
    assert to_device(dev, host.arm_frames(mode), 0.0) == []
    to_host(host, dev.tick(0.0))
    return host, dev


def test_host_arms_device_and_reads_it_back() -> None:
    host, dev = armed_pair("torque", MIRRORED_GEARED)
    assert dev.axis_state == 8 and dev.control_mode == 1 and dev.input_mode == 1
    assert host.is_armed() and host.feedback.state == "CLOSED_LOOP_CONTROL"
    to_device(dev, host.command_frames(2.0), 0.005)
    assert dev.motor_command() == ("torque", -1.0)  # 2 N m wheel, 2:1, mirrored
    dev.set_motor_state(1.0, 0.5, 0.25)
    to_host(host, dev.tick(0.010))
    assert host.feedback.angle == pytest.approx(-math.pi)
    assert host.feedback.speed == pytest.approx(-0.5 * math.pi)
    assert host.feedback.torque == pytest.approx(-0.5)
    assert host.feedback.stamp == 0.010
    to_device(dev, host.disarm_frames(), 0.015)
    assert dev.motor_command() == ("idle", 0.0)


def test_velocity_mode_round_trip() -> None:
    host, dev = armed_pair("velocity")
    to_device(dev, host.command_frames(2 * math.pi), 0.005)
    assert dev.control_mode == 2
    assert dev.motor_command() == ("velocity", 1.0)


def test_device_heartbeat_bytes_06() -> None:
    dev = OdriveDevice(1)
    hb = dev.tick(0.0)[0]
    assert wire([hb]) == [(0x021, "0000000001000100", False)]  # no error, IDLE, SUCCESS, done
    assert hb.timestamp == 0.0


def test_device_heartbeat_bytes_05() -> None:
    dev = OdriveDevice(2, firmware="0.5")
    assert wire(dev.tick(0.0)[:1]) == [(0x041, "0000000001000080", False)]
    dev.handle(frame(0x042), 0.01)  # Estop
    assert wire(dev.tick(0.1)[:1]) == [(0x041, "0040000001000080", False)]  # 0x4000


def test_watchdog_expiry_disarms_and_host_names_it() -> None:
    host, dev = armed_pair("torque")
    to_device(dev, host.command_frames(0.3), 0.05)  # last feed at 0.05
    seen: list[can.Message] = []
    for k in range(2, 30):  # 0.010 ... 0.145: within 0.1 s of the last feed
        seen += dev.tick(k * 0.005)
    assert dev.axis_state == 8
    for k in range(30, 60):  # 0.150 ... 0.295
        seen += dev.tick(k * 0.005)
    assert dev.axis_state == 1
    assert dev.motor_command() == ("idle", 0.0)
    assert dev.heartbeat_error == ERROR_WATCHDOG_TIMER_EXPIRED
    to_host(host, seen)
    assert not host.is_armed()
    assert host.fault() == "node 1: axis error 0x01000000 WATCHDOG_TIMER_EXPIRED"
    # The device's own heartbeats, byte for byte: at 0.1 s CLOSED_LOOP_CONTROL, BUSY, done;
    # at 0.2 s error 0x01000000, IDLE, DISARMED, done.
    heartbeats = [w for w in wire(seen) if w[0] == 0x021]
    assert heartbeats == [
        (0x021, "0000000008010100", False),
        (0x021, "0000000101030100", False),
    ]
    # Get_Error answers with both words.
    (reply,) = dev.handle(frame(0x023, rtr=True, dlc=8), 0.31)
    assert wire([reply]) == [(0x023, "0000000100000001", False)]
    # arm_frames clears and re-arms.
    to_device(dev, host.arm_frames("torque"), 0.32)
    assert dev.axis_state == 8 and dev.heartbeat_error == 0


def test_watchdog_fed_by_commands_and_idle_exempt() -> None:
    host, dev = armed_pair("torque")
    for k in range(1, 400):  # two seconds of 5 ms commands
        t = k * 0.005
        to_device(dev, host.command_frames(0.1), t)
        dev.tick(t)
    assert dev.axis_state == 8
    to_device(dev, host.disarm_frames(), 2.0)
    dev.tick(100.0)  # idle: the watchdog is not armed
    assert dev.heartbeat_error == 0
    off = OdriveDevice(1, watchdog_timeout_s=0)
    to_device(off, host.arm_frames("torque"), 0.0)
    off.tick(100.0)
    assert off.axis_state == 8


def test_estop() -> None:
    host, dev = armed_pair("torque")
    to_device(dev, host.estop_frames(), 0.01)
    assert dev.axis_state == 1
    to_host(host, dev.tick(0.2))
    assert host.fault() == "node 1: axis error 0x02000000 ESTOP_REQUESTED"
    assert not host.is_armed()


def test_closed_loop_refused_while_error_active() -> None:
    dev = OdriveDevice(1)
    dev.inject_error(0x00000200)  # DC_BUS_UNDER_VOLTAGE
    closed_loop = frame(0x027, "08000000")
    dev.handle(closed_loop, 0.0)
    assert dev.axis_state == 1
    assert wire(dev.tick(0.0)[:1]) == [(0x021, "0002000001030100", False)]  # DISARMED
    dev.handle(frame(0x038, "00"), 0.01)  # Clear_Errors
    dev.handle(closed_loop, 0.02)
    assert dev.axis_state == 8

    old = OdriveDevice(1, firmware="0.5")
    old.inject_error(0x800)
    old.handle(closed_loop, 0.0)
    assert old.axis_state == 1
    old.handle(frame(0x038), 0.01)  # 0.5 Clear_Errors, no payload
    old.handle(closed_loop, 0.02)
    assert old.axis_state == 8


def test_requests_rtr_only_on_06_and_dlc0_on_05() -> None:
    new = OdriveDevice(1, encoder_rate_ms=0)
    new.set_motor_state(0.25, -1.0, 0.0)
    assert wire(new.handle(frame(0x029), 0.0)) == [  # DLC 0 data frame: a request too
        (0x029, "0000803e000080bf", False)
    ]
    assert new.handle(frame(0x029, "0000000000000000"), 0.0) == []
    assert wire(new.handle(frame(0x029, rtr=True, dlc=8), 0.0)) == [
        (0x029, "0000803e000080bf", False)
    ]

    old = OdriveDevice(1, firmware="0.5", encoder_rate_ms=0)
    old.set_motor_state(0.25, -1.0, 0.0)
    assert old.handle(frame(0x029, "0000000000000000"), 0.0) == []  # DLC 8 data: ignored
    expected = [(0x029, "0000803e000080bf", False)]
    assert wire(old.handle(frame(0x029, rtr=True, dlc=8), 0.0)) == expected
    assert wire(old.handle(frame(0x029), 0.0)) == expected  # DLC 0 counts as a request
    assert wire(old.tick(0.0)) == [(0x021, "0000000001000080", False)]  # heartbeat only
    # A polling host on 0.5 gets its feedback that way.
    host = OdriveHost(1, PLAIN, firmware="0.5", encoder_cyclic=False)
    to_host(host, to_device(old, host.request_frames(), 0.1))
    assert host.feedback.angle == pytest.approx(0.5 * math.pi)


def test_other_node_ids_are_ignored() -> None:
    dev = OdriveDevice(1)
    stranger = OdriveHost(2, PLAIN)
    assert to_device(dev, stranger.arm_frames("torque"), 0.0) == []
    assert dev.axis_state == 1
    assert dev.handle(frame(0x029, rtr=True, dlc=8), 0.0) != []
    assert dev.handle(frame(0x049, rtr=True, dlc=8), 0.0) == []
    assert dev.handle(frame(0x029, rtr=True, dlc=8, ext=True), 0.0) == []
    # Frames for node 2 do not feed node 1's watchdog.
    host = OdriveHost(1, PLAIN)
    to_device(dev, host.arm_frames("torque"), 0.0)
    stranger.arm_frames("torque")
    for k in range(1, 60):
        to_device(dev, stranger.command_frames(0.1), k * 0.005)
        dev.tick(k * 0.005)
    assert dev.axis_state == 1
    assert dev.heartbeat_error == ERROR_WATCHDOG_TIMER_EXPIRED


def test_device_limits() -> None:
    _, dev = armed_pair("torque", torque_limit_nm=2.0)
    dev.handle(frame(0x02E, "0000a040"), 0.001)  # 5.0 N m
    assert dev.motor_command() == ("torque", 2.0)
    _, dev = armed_pair("velocity", vel_limit_turns_s=3.0)
    dev.handle(frame(0x02D, "0000204100000000"), 0.001)  # 10.0 turns/s
    assert dev.motor_command() == ("velocity", 3.0)
    # Torque mode near the velocity limit: (2.0 - 1.5) * 0.5 = 0.25 N m at most.
    _, dev = armed_pair("torque", vel_limit_turns_s=2.0, vel_gain=0.5)
    dev.set_motor_state(0.0, 1.5, 0.0)
    dev.handle(frame(0x02E, "0000803f"), 0.001)  # 1.0 N m
    assert dev.motor_command() == ("torque", 0.25)
    # Past vel_limit * 1.2 = 2.4 turns/s the axis trips VELOCITY_LIMIT_VIOLATION.
    dev.set_motor_state(0.0, 2.5, 0.0)
    dev.tick(0.002)
    assert dev.axis_state == 1
    assert dev.heartbeat_error == 0x00008000


def test_device_ignores_non_finite_inputs() -> None:
    _, dev = armed_pair("torque")
    dev.handle(frame(0x02E, "0000803f"), 0.001)  # 1.0
    dev.handle(frame(0x02E, "0000c07f"), 0.002)  # NaN
    assert dev.motor_command() == ("torque", 1.0)
    assert dev.ignored["nonfinite"] == 1


def test_cyclic_rates() -> None:
    dev = OdriveDevice(1)
    counts: dict[int, int] = {}
    for k in range(200):  # one second ticked every 5 ms
        for m in dev.tick(k * 0.005):
            counts[m.arbitration_id] = counts.get(m.arbitration_id, 0) + 1
    assert counts == {0x021: 10, 0x029: 100, 0x03C: 100}
    quiet = OdriveDevice(1, heartbeat_rate_ms=0, encoder_rate_ms=0, torques_rate_ms=0)
    assert all(quiet.tick(k * 0.005) == [] for k in range(50))


def test_reboot_and_silent() -> None:
    host, dev = armed_pair("torque")
    dev.silent = True
    assert dev.tick(0.5) == []
    assert dev.handle(frame(0x029, rtr=True, dlc=8), 0.5) == []
    assert dev.axis_state == 1  # nothing fed it: the watchdog fired meanwhile
    dev.reboot()
    assert not dev.silent and not dev.has_error()
    assert wire(dev.tick(0.6)[:1]) == [(0x021, "0000000001000100", False)]
    to_device(dev, host.arm_frames("torque"), 0.7)
    assert dev.axis_state == 8


def test_device_rejects_bad_config() -> None:
    with pytest.raises(ValueError):
        OdriveDevice(1, heartbeat_rate_ms=-1)
    with pytest.raises(ValueError):
        OdriveDevice(1, torque_limit_nm=0.0)
    with pytest.raises(ValueError):
        OdriveDevice(99)


# --- over python-can's in-process virtual bus ----------------------------------------------


def test_virtual_bus_arms_device() -> None:
    channel = f"odrive-{uuid.uuid4().hex}"
    host = OdriveHost(1, MIRRORED_GEARED)
    dev = OdriveDevice(1)
    neighbour = OdriveDevice(2)  # same bus, other node: must not reach the host
    host_bus = can.Bus(interface="virtual", channel=channel, can_filters=host.rx_filters())
    dev_bus = can.Bus(interface="virtual", channel=channel)
    try:
        for m in host.arm_frames("torque"):
            host_bus.send(m)
        now = 0.0
        for _ in itertools.count():
            if host.is_armed() or now > 1.0:
                break
            while (rx := dev_bus.recv(timeout=0)) is not None:
                for reply in dev.handle(rx, now) + neighbour.handle(rx, now):
                    dev_bus.send(reply)
            for m in dev.tick(now) + neighbour.tick(now):
                dev_bus.send(m)
            while (rx := host_bus.recv(timeout=0)) is not None:
                assert host.handle(rx), rx
            now += 0.005
        assert host.is_armed()
        assert dev.axis_state == 8 and neighbour.axis_state == 1
        assert host.rejected["other_node"] == 0  # the kernel-style filter kept node 2 out
        assert host.feedback.stamp is not None
    finally:
        host_bus.shutdown()
        dev_bus.shutdown()


def test_overspeed_on_05_reports_controller_error() -> None:
    host = OdriveHost(1, PLAIN, firmware="0.5")
    dev = OdriveDevice(1, firmware="0.5", vel_limit_turns_s=2.0)
    to_device(dev, host.arm_frames("velocity"), 0.0)
    dev.set_motor_state(0.0, 2.5, 0.0)  # > 1.2 * 2.0 turns/s
    beats = [m for m in dev.tick(0.0) if m.arbitration_id == 0x021]
    # axis_error 0x200 CONTROLLER_FAILED, IDLE, controller flag + trajectory done = 0x81
    assert wire(beats) == [(0x021, "0002000001000081", False)]
    to_host(host, beats)
    # Get_Controller_Error: 0.5.x answers it whatever the frame; here the host's RTR.
    to_host(host, to_device(dev, host.error_request_frames(), 0.01))
    assert host.controller_error == 0x1
    assert host.fault() == (
        "node 1: axis error 0x00000200 CONTROLLER_FAILED; controller error 0x00000001 OVERSPEED"
    )
    assert "OVERSPEED" in host.feedback.errors
