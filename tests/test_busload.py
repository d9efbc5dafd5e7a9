"""The bus load a configuration needs, checked before arming (hil.core.busload,
hil.bridge.traffic): frame lengths written by hand from ISO 11898-1's frame layout, loads summed
by hand from the robot files' rates, data lengths against the codecs' own frames."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from drivers.base import WheelMount
from drivers.cia402 import (
    RPDO1_TORQUE,
    RPDO1_VELOCITY,
    TPDO1_STATUS_POSITION,
    TPDO2_VELOCITY_TORQUE,
    sync_frame,
)
from drivers.odrive import OdriveHost
from drivers.odrive.kind import DLC as ODRIVE_DLC
from hil import config
from hil.bridge.census import frame_bits as census_bits
from hil.bridge.traffic import configured_load
from hil.core.busload import WARN_LOAD, Stream, bus_bits, bus_load, frame_bits

ROOT = Path(__file__).resolve().parents[1]
CONFIG = config.CONFIG_DIR


# -- frame lengths -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("dlc", "extended", "bits"),
    [
        # 2.0A: SOF 1, id 11, RTR 1, IDE 1, r0 1, DLC 4, data 8n, CRC 15, CRC delimiter 1, ACK 2,
        # EOF 7 = 44 + 8n; worst-case stuff bits floor((34 + 8n - 1) / 4) over SOF..CRC.
        (0, False, 44 + 8),  # floor(33 / 4) = 8
        (1, False, 52 + 10),  # floor(41 / 4) = 10
        (4, False, 76 + 16),  # floor(65 / 4) = 16
        (6, False, 92 + 20),  # floor(81 / 4) = 20
        (8, False, 108 + 24),  # floor(97 / 4) = 24
        # 2.0B: + SRR 1, IDE 1, 18 more id bits, r1 1 (20 bits): 64 + 8n; g = 54.
        (0, True, 64 + 13),  # floor(53 / 4) = 13
        (8, True, 128 + 29),  # floor(117 / 4) = 29
    ],
)
def test_worst_case_frame_bits_by_hand(dlc: int, extended: bool, bits: int) -> None:
    assert frame_bits(dlc, extended) == bits
    # On the bus a frame takes 3 more bit times (the intermission): 135 and 160 at 8 bytes.
    assert bus_bits(dlc, extended) == bits + 3


def test_unstuffed_lengths_and_the_census_agree() -> None:
    assert frame_bits(8, stuffed=False) == 108 and bus_bits(8, stuffed=False) == 111
    assert bus_bits(8, True, stuffed=False) == 131
    import can

    msg = can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False)
    assert census_bits(msg) == (111, 135)
    with pytest.raises(ValueError):
        frame_bits(9)


def test_load_sums_streams() -> None:
    load = bus_load([Stream("a", "to drivers", 8, 1000.0), Stream("s", "sync", 0, 1000.0)],
                    250_000, 0.001)
    assert load.bits_per_s == 1000 * 135 + 1000 * 55
    assert load.load == pytest.approx(190_000 / 250_000)
    assert load.frames_per_cycle() == pytest.approx(2.0)
    assert load.frames_per_cycle("sync") == pytest.approx(1.0)
    assert load.cycle_bits == pytest.approx(190.0)


# -- the configuration's traffic -----------------------------------------------------------------


def test_data_lengths_are_the_codecs() -> None:
    host = OdriveHost(1, WheelMount(1, 1.0))
    host.arm_frames("torque")
    assert len(host.command_frames(0.5)[0].data) == ODRIVE_DLC["torque"]
    host.arm_frames("velocity")
    assert len(host.command_frames(0.5)[0].data) == ODRIVE_DLC["velocity"]
    assert len(sync_frame().data) == 0  # no counter (0x1019 left at 0)
    # CiA 402 layouts: controlword + torque (2 + 2), + velocity (2 + 4); statusword + position,
    # velocity + torque (2 + 4, 4 + 2).
    assert (RPDO1_TORQUE.size, RPDO1_VELOCITY.size) == (4, 6)
    assert (TPDO1_STATUS_POSITION.size, TPDO2_VELOCITY_TORQUE.size) == (6, 6)


def test_odrive_robot_at_5_ms_by_hand() -> None:
    cfg = config.load("case2", CONFIG / "robot.yaml")
    load = configured_load(cfg, 500_000)
    # Per wheel: Set_Input_Torque (8 bytes as the DBCs, 135 bit times) every 5 ms; encoder every
    # 5 ms, torques every 10 ms, heartbeat every 100 ms (8 bytes, 135 each).
    per_wheel = 200 * 135 + 200 * 135 + 100 * 135 + 10 * 135
    assert load.bits_per_s == pytest.approx(2 * per_wheel)
    assert load.load == pytest.approx(2 * per_wheel / 500_000)  # 27.5 %
    assert load.frames_per_cycle("to drivers") == pytest.approx(2.0)
    assert load.frames_per_cycle("from drivers") == pytest.approx(2 * (1 + 0.5 + 0.05))
    assert load.frames_per_cycle("sync") == 0


def test_cia402_robot_at_5_ms_by_hand() -> None:
    cfg = config.load("case2", CONFIG / "robot-cia402.yaml")
    load = configured_load(cfg, 500_000)
    # Per drive: RPDO1 (4 bytes, 95) every cycle, TPDO1 and TPDO2 (6 bytes, 115 each) on every
    # SYNC, heartbeat (1 byte, 65) every 100 ms; one SYNC (0 bytes, 55) per cycle.
    per_drive = 200 * 95 + 2 * 200 * 115 + 10 * 65
    assert load.bits_per_s == pytest.approx(2 * per_drive + 200 * 55)  # 142,300 bit/s
    assert load.frames_per_cycle("sync") == pytest.approx(1.0)


def test_kinematic_mode_sends_the_longer_velocity_frame() -> None:
    cfg = config.load("case2", CONFIG / "robot.yaml", ["control.model=kinematic"])
    streams = {s.what: s for s in configured_load(cfg, 500_000).streams}
    assert streams["node 1 Set_Input_Vel"].dlc == 8


# -- before arming: printed, warned, refused ----------------------------------------------------


def _drive(*sets: str) -> subprocess.CompletedProcess[str]:
    args = [sys.executable, "-m", "hil.cli", "drive", "--bus", "virtual:busload-test",
            "--wait", "0.1"]
    for s in sets:
        args += ["--set", s]
    return subprocess.run(args, capture_output=True, text=True, cwd=ROOT, timeout=60)


def test_a_bus_that_cannot_carry_it_is_refused_in_one_line() -> None:
    # 1 ms with the encoder estimates every 5 ms: per wheel 1000 * 135 + 200 * 135 + 100 * 135
    # + 10 * 135 = 176,850 bit/s; both: 353.7 kbit/s, 283 % of 125 kbit/s.
    proc = _drive("control.period=0.001", "plant.encoder_rate_ms=5", "bus.bitrate=125000")
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("hil drive: error: bus.bitrate 125000"), lines
    assert "283%" in lines[0] and "353.7 of 125 kbit/s" in lines[0]
    assert proc.stdout == ""


def test_the_load_is_printed_and_a_high_one_warned() -> None:
    proc = _drive()
    assert "bus load: " in proc.stderr and "27.5% of 500 kbit/s" in proc.stderr
    assert "warning: the worst-case bus load" not in proc.stderr
    # Encoder estimates every 2 ms at 1 kHz: 2 * (135,000 + 67,500 + 13,500 + 1,350) bit/s =
    # 86.9 % of 500 kbit/s: runs (no drivers here: exit 3), with the warning.
    proc = _drive("control.period=0.001", "plant.encoder_rate_ms=2")
    assert proc.returncode == 3, proc.stderr
    assert "86.9% of 500 kbit/s" in proc.stderr
    assert f"is above {WARN_LOAD:.0%}" in proc.stderr


def test_1_khz_with_feedback_every_cycle_needs_a_faster_bus() -> None:
    # robot.yaml's encoder estimates follow the period: at 1 ms, per wheel 1000 * 135 (command)
    # + 1000 * 135 (estimates) + 100 * 135 + 10 * 135 = 284,850 bit/s; both 569.7 kbit/s:
    # 114 % of 500 kbit/s (refused), 57.0 % of 1 Mbit/s.
    proc = _drive("control.period=0.001")
    assert proc.returncode == 2 and "114%" in proc.stderr and "569.7 of 500 kbit/s" in proc.stderr
    proc = _drive("control.period=0.001", "bus.bitrate=1000000")
    assert proc.returncode == 3 and "57.0% of 1000 kbit/s" in proc.stderr, proc.stderr


# -- the emulated drivers' cyclic rates follow the configuration -------------------------------


def _cyclic_frames(overrides: list[str], seconds: float = 1.0) -> dict[int, int]:
    """Frames per arbitration id an idle plant sends over ``seconds`` of its own clock."""
    from collections import Counter

    from hil.bridge.plant import Plant

    cfg = config.load("case2", CONFIG / "robot.yaml", overrides)
    plant = Plant.from_config(cfg)
    steps = round(seconds / plant.physics_step)
    seen: Counter[int] = Counter()
    for k in range(steps):
        seen.update(m.arbitration_id for m in plant.advance(100.0 + k * plant.physics_step))
    return dict(seen)


@pytest.mark.parametrize(("period", "encoder", "per_s"), [
    (0.005, "null", 200), (0.002, "null", 500), (0.001, "null", 1000), (0.001, "2", 500),
])
def test_encoder_estimates_follow_the_control_period(period: float, encoder: str,
                                                     per_s: int) -> None:
    # ODrive CAN Simple: encoder estimates are command 0x09 of node 1 (right): id 1 << 5 | 0x09.
    frames = _cyclic_frames([f"control.period={period}", f"plant.encoder_rate_ms={encoder}"])
    assert abs(frames[1 << 5 | 0x09] - per_s) <= 1
    assert abs(frames[0 << 5 | 0x09] - per_s) <= 1
    assert abs(frames[1 << 5 | 0x1C] - 100) <= 1  # torques: robot.yaml's 10 ms at any period
