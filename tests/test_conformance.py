"""The eight conformance findings against the protocols' own references: frames written out by
hand from the CAN Simple DBCs, ODrive firmware, CiA 301 and CANopenNode, never produced by the
codec under test."""

from __future__ import annotations

from pathlib import Path

import can
import pytest
import yaml
from frames import frame

from drivers.base import WheelMount
from drivers.cia402 import Cia402Device
from drivers.odrive import (
    AXIS_ERRORS_05,
    CONTROLLER_ERRORS_05,
    ODRIVE_ERRORS,
    PROCEDURE_RESULT_NAMES,
    OdriveDevice,
    OdriveHost,
    error_names,
)
from hil import config

CONFIG = Path(__file__).resolve().parent.parent / "config"


def wire(msgs: list[can.Message]) -> list[tuple[int, str]]:
    return [(m.arbitration_id, bytes(m.data).hex(" ")) for m in msgs]


# -- 1. CiA 402 SYNC timeout: 1.5 x 0x1006, as CANopenNode's CO_SYNC.c ------------------------


def _operational_drive(**kw: object) -> tuple[Cia402Device, list[can.Message]]:
    d = Cia402Device(1, **kw)  # type: ignore[arg-type]
    out = d.tick(0.0)  # boot-up
    # SDO expedited download 0x1006:00 = 5000 us (u32): 23 06 10 00 88 13 00 00
    out += d.handle(frame(0x601, "23 06 10 00 88 13 00 00"), 0.0)
    assert wire(out)[-1] == (0x581, "60 06 10 00 00 00 00 00")
    out += d.handle(frame(0x000, "01 01"), 0.0)  # NMT start node 1
    out += d.handle(frame(0x080), 0.0)  # SYNC
    return d, out


def _emcys(d: Cia402Device, t: float) -> list[tuple[int, str]]:
    return [f for f in wire(d.tick(t)) if f[0] == 0x081]


def test_sync_timeout_is_one_and_a_half_cycle_periods() -> None:
    d, _ = _operational_drive()
    assert _emcys(d, 0.0074) == []  # 1.48 periods after the SYNC: still on time
    # 1.52 periods: EMCY 0x8100 (communication), error register 0x11 (generic + communication)
    assert _emcys(d, 0.0076) == [(0x081, "00 81 11 00 00 00 00 00")]


def test_sync_timeout_factor_is_a_device_parameter() -> None:
    d, _ = _operational_drive(sync_timeout_factor=3.0)
    assert _emcys(d, 0.0149) == []
    assert _emcys(d, 0.0151) == [(0x081, "00 81 11 00 00 00 00 00")]
    with pytest.raises(ValueError, match="sync_timeout_factor"):
        Cia402Device(1, sync_timeout_factor=0.5)


# -- 2. ODrive 0.5 checks its watchdog in every state -----------------------------------------


def test_odrive_05_latches_the_watchdog_in_idle() -> None:
    dev = OdriveDevice(3, "0.5", heartbeat_rate_ms=100, encoder_rate_ms=0, watchdog_timeout_s=0.1)
    dev.handle(frame(3 << 5 | 0x18), 0.0)  # Clear_Errors (0.5: no payload) feeds the watchdog
    hb = [f for f in wire(dev.tick(0.05)) if f[0] == 0x061]
    assert hb == [(0x061, "00 00 00 00 01 00 00 80")]  # IDLE, no error, trajectory done
    dev.tick(0.15)  # 0.15 s of silence > 0.1 s
    hb = [f for f in wire(dev.tick(0.26)) if f[0] == 0x061]
    # Axis_Error 0x800 WATCHDOG_TIMER_EXPIRED, still IDLE
    assert hb == [(0x061, "00 08 00 00 01 00 00 80")]
    assert dev.watchdog_expired()


def test_odrive_06_does_not_time_out_in_idle() -> None:
    dev = OdriveDevice(3, "0.6", heartbeat_rate_ms=100, encoder_rate_ms=0, torques_rate_ms=0,
                       watchdog_timeout_s=0.1)
    dev.handle(frame(3 << 5 | 0x18, "00"), 0.0)
    dev.tick(0.15)
    hb = [f for f in wire(dev.tick(0.26)) if f[0] == 0x061]
    assert hb == [(0x061, "00 00 00 00 01 00 01 00")]


# -- 3. Set_Input_Torque and Set_Axis_State: DLC 8 as both DBCs say ----------------------------


def test_torque_and_axis_state_frames_are_8_bytes() -> None:
    host = OdriveHost(1, WheelMount(1, 1.0), "0.6")
    arm = wire(host.arm_frames("torque"))
    assert arm == [
        (0x038, "00"),  # Clear_Errors, identify 0
        (0x02B, "01 00 00 00 01 00 00 00"),  # Set_Controller_Mode: TORQUE_CONTROL, PASSTHROUGH
        (0x02E, "00 00 00 00 00 00 00 00"),  # Set_Input_Torque 0.0
        (0x027, "08 00 00 00 00 00 00 00"),  # Set_Axis_State CLOSED_LOOP_CONTROL
    ]
    assert wire(host.command_frames(1.5)) == [(0x02E, "00 00 c0 3f 00 00 00 00")]  # 1.5 f32
    assert wire(host.disarm_frames())[-1] == (0x027, "01 00 00 00 00 00 00 00")  # IDLE


@pytest.mark.parametrize("payload", ["00 00 c0 3f", "00 00 c0 3f 00 00 00 00"])
def test_the_emulator_takes_4_or_8_bytes(payload: str) -> None:
    dev = OdriveDevice(1, "0.6")
    dev.handle(frame(0x02E, payload), 0.0)
    assert dev.input_torque == 1.5
    axis = payload.replace("00 00 c0 3f", "08 00 00 00")
    dev.handle(frame(0x02B, "01 00 00 00 01 00 00 00"), 0.0)
    dev.handle(frame(0x027, axis), 0.0)
    assert dev.motor_command() == ("torque", 1.5)


# -- 4. ODrive 0.6 answers a Get_ sent as a data frame with DLC 0 ------------------------------


def test_odrive_06_answers_an_empty_data_frame_request() -> None:
    dev = OdriveDevice(1, "0.6")
    dev.set_motor_state(2.0, -0.5, 0.0)
    # Get_Encoder_Estimates (0x29), RTR=0 and no payload: Pos 2.0, Vel -0.5 (f32 LE)
    assert wire(dev.handle(frame(0x029), 0.0)) == [(0x029, "00 00 00 40 00 00 00 bf")]
    assert wire(dev.handle(frame(0x029, rtr=True, dlc=8), 0.0)) == [
        (0x029, "00 00 00 40 00 00 00 bf")]


# -- 5. Get_Torques Torque_Target in velocity control is the effective setpoint ----------------


def test_torque_target_in_velocity_mode_is_the_setpoint() -> None:
    dev = OdriveDevice(1, "0.6")
    for f in (frame(0x02B, "02 00 00 00 01 00 00 00"),  # VELOCITY_CONTROL, PASSTHROUGH
              frame(0x02D, "00 00 80 3f 00 00 00 00"),  # Set_Input_Vel 1.0 turn/s
              frame(0x027, "08 00 00 00")):
        dev.handle(f, 0.0)
    dev.set_motor_state(0.0, 0.9, 0.75)  # the speed loop produces 0.75 N m
    # Torque_Target 0.75, Torque_Estimate 0.75
    assert wire(dev.handle(frame(0x03C, rtr=True, dlc=8), 0.0)) == [
        (0x03C, "00 00 40 3f 00 00 40 3f")]
    dev.handle(frame(0x027, "01 00 00 00"), 0.0)  # IDLE: no setpoint
    assert wire(dev.handle(frame(0x03C, rtr=True, dlc=8), 0.0)) == [
        (0x03C, "00 00 00 00 00 00 40 3f")]


# -- 6. The SDO server: segmented transfers, store and restore, the error history, objects -----


def _sdo(d: Cia402Device, hexdata: str, t: float = 0.0) -> str:
    replies = [m for m in d.handle(frame(0x601, hexdata), t) if m.arbitration_id == 0x581]
    assert len(replies) == 1
    return bytes(replies[0].data).hex(" ")


def test_segmented_download() -> None:
    d = Cia402Device(1)
    d.tick(0.0)
    # initiate download 0x1017:00, size indicated (2 bytes), not expedited
    assert _sdo(d, "21 17 10 00 02 00 00 00") == "60 17 10 00 00 00 00 00"
    # last segment, toggle 0, 5 bytes unused (n = 5): 1000 = 0x03E8
    assert _sdo(d, "0b e8 03 00 00 00 00 00") == "20 00 00 00 00 00 00 00"
    assert d.read(0x1017) == 1000
    # two segments of a 2-byte value, the second with toggle 1; a wrong toggle aborts
    assert _sdo(d, "21 17 10 00 02 00 00 00") == "60 17 10 00 00 00 00 00"
    assert _sdo(d, "0c 64 00 00 00 00 00 00") == "20 00 00 00 00 00 00 00"  # 1 byte, more
    assert _sdo(d, "1d 00 00 00 00 00 00 00") == "30 00 00 00 00 00 00 00"  # 1 byte, toggle 1
    assert d.read(0x1017) == 100
    assert _sdo(d, "21 17 10 00 02 00 00 00") == "60 17 10 00 00 00 00 00"
    assert _sdo(d, "1b e8 03 00 00 00 00 00") == "80 17 10 00 00 00 03 05"  # toggle not altered
    # a size that does not match the object
    assert _sdo(d, "21 17 10 00 04 00 00 00") == "60 17 10 00 00 00 00 00"
    assert _sdo(d, "07 e8 03 00 00 00 00 00") == "80 17 10 00 10 00 07 06"


def test_segmented_upload_of_a_string() -> None:
    d = Cia402Device(1)
    d.tick(0.0)
    name = b"hil CiA 402 wheel drive"  # 0x1008, 23 bytes
    assert _sdo(d, "40 08 10 00 00 00 00 00") == "41 08 10 00 17 00 00 00"
    got, toggle = b"", 0
    for _ in range(4):
        reply = bytes.fromhex(_sdo(d, f"{0x60 | toggle:02x} 00 00 00 00 00 00 00"))
        assert reply[0] & 0x10 == toggle
        got += reply[1: 8 - ((reply[0] >> 1) & 7)]
        toggle ^= 0x10
        if reply[0] & 1:
            break
    assert got == name


def test_store_and_restore_parameters() -> None:
    d = Cia402Device(1)
    d.tick(0.0)
    assert _sdo(d, "2b 5a 60 00 05 00 00 00") == "60 5a 60 00 00 00 00 00"  # 0x605A = 5
    d.handle(frame(0x000, "81 01"), 0.0)  # NMT reset node: not stored, back to 6
    d.tick(0.01)
    assert d.read(0x605A) == 6
    assert _sdo(d, "2b 5a 60 00 05 00 00 00") == "60 5a 60 00 00 00 00 00"
    assert _sdo(d, "23 10 10 01 73 61 76 65") == "60 10 10 01 00 00 00 00"  # 0x1010:01 "save"
    d.handle(frame(0x000, "81 01"), 0.0)
    d.tick(0.02)
    assert d.read(0x605A) == 5
    # without the signature: abort 0x08000020
    assert _sdo(d, "23 10 10 01 00 00 00 00") == "80 10 10 01 20 00 00 08"
    assert _sdo(d, "23 11 10 01 6c 6f 61 64") == "60 11 10 01 00 00 00 00"  # 0x1011:01 "load"
    assert d.read(0x605A) == 5  # restored only at the next reset
    d.handle(frame(0x000, "81 01"), 0.0)
    d.tick(0.03)
    assert d.read(0x605A) == 6


def test_error_history_keeps_every_emcy() -> None:
    d = Cia402Device(1)
    d.tick(0.0)
    d.inject_fault(0x2310)
    d.inject_fault(0x4310)
    assert _sdo(d, "40 03 10 00 00 00 00 00") == "4f 03 10 00 02 00 00 00"  # two errors
    assert _sdo(d, "40 03 10 01 00 00 00 00") == "43 03 10 01 10 43 00 00"  # newest first
    assert _sdo(d, "40 03 10 02 00 00 00 00") == "43 03 10 02 10 23 00 00"
    assert _sdo(d, "2f 03 10 00 01 00 00 00") == "80 03 10 00 30 00 09 06"  # only 0 allowed
    assert _sdo(d, "2f 03 10 00 00 00 00 00") == "60 03 10 00 00 00 00 00"
    assert _sdo(d, "40 03 10 00 00 00 00 00") == "4f 03 10 00 00 00 00 00"


@pytest.mark.parametrize(("index", "value"), [(0x6007, 1), (0x605A, 6), (0x605B, 0),
                                              (0x605C, 1), (0x605D, 1), (0x605E, 2)])
def test_option_code_objects_are_in_the_eds(index: int, value: int) -> None:
    d = Cia402Device(1)
    d.tick(0.0)
    lo, hi = index & 0xFF, index >> 8
    # upload answers INTEGER16 (2 bytes indicated: 0x4B)
    assert _sdo(d, f"40 {lo:02x} {hi:02x} 00 00 00 00 00") == (
        f"4b {lo:02x} {hi:02x} 00 {value:02x} 00 00 00")


# -- 7. The mixed-bus id check: TIME and LSS; ODrive 0.6 node 63 ------------------------------


def _robot(tmp_path: Path, base: str, **sides: dict[str, object]) -> Path:
    data = yaml.safe_load((CONFIG / base).read_text())
    for side, changes in sides.items():
        data["wheels"][side].update(changes)
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_an_odrive_on_canopens_time_id_is_refused(tmp_path: Path) -> None:
    path = _robot(tmp_path, "robot-mixed.yaml", left={"node_id": 8})  # 8 << 5 = 0x100
    with pytest.raises(config.ConfigError, match=r"CAN id 0x100 \(ODrive node 8 command 0x00 = "
                       r"CANopen TIME\)"):
        config.load("rest", path)


def test_an_odrive_on_the_lss_ids_is_refused(tmp_path: Path) -> None:
    path = _robot(tmp_path, "robot-mixed.yaml", left={"node_id": 63, "firmware": "0.5"})
    with pytest.raises(config.ConfigError, match=r"CAN id 0x7E4 \(ODrive node 63 command 0x04 "
                       r"= CANopen LSS response\)"):
        config.load("rest", path)


def test_odrive_06_node_63_is_unaddressed(tmp_path: Path) -> None:
    path = _robot(tmp_path, "robot.yaml", left={"node_id": 63})
    with pytest.raises(config.ConfigError, match=r"wheels\.left\.node_id: ODrive 0\.6 node id 63 "
                       r"means \"unaddressed\""):
        config.load("rest", path)
    config.load("rest", _robot(tmp_path, "robot.yaml", left={"node_id": 63, "firmware": "0.5"},
                               right={"firmware": "0.5"}))


# -- 8. Error names: 0.5 controller errors, 0.6 additions ---------------------------------------


def test_odrive_05_controller_error_names() -> None:
    assert error_names(0xFF, CONTROLLER_ERRORS_05) == [
        "OVERSPEED", "INVALID_INPUT_MODE", "UNSTABLE_GAIN", "INVALID_MIRROR_AXIS",
        "INVALID_LOAD_ENCODER", "INVALID_ESTIMATE", "INVALID_CIRCULAR_RANGE",
        "SPINOUT_DETECTED"]


def test_odrive_06_error_names() -> None:
    assert error_names(0x00020000, ODRIVE_ERRORS) == ["REQUESTED_CURRENT_TOO_HIGH"]
    assert PROCEDURE_RESULT_NAMES[16] == "REQUESTED_CURRENT_TOO_HIGH"
    assert error_names(0x00000800, AXIS_ERRORS_05) == ["WATCHDOG_TIMER_EXPIRED"]
