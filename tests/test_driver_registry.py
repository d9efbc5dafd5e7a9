"""The driver registry: a kind written here, in the test, runs the demo without anything under
hil/ knowing it; third-party kinds load through the ``hil.drivers`` entry points; no module
under hil/ names a protocol."""

from __future__ import annotations

import json
import math
import random
import re
import struct
from collections.abc import Mapping, Sequence
from importlib.metadata import EntryPoint
from pathlib import Path
from typing import Any, ClassVar

import can
import pytest
import yaml
from conftest import IN_PROCESS_DEMO

from drivers import registry
from drivers.base import WheelFeedback, WheelMount
from hil import config
from hil.bridge.census import Census
from hil.bridge.replay import CommandGuard
from hil.cli import main
from hil.sessionlog.session import Frame

ROOT = Path(__file__).resolve().parent.parent

# "toy": a protocol invented for this test. Node n (1..31) uses four ids:
#   0x100 + n  command   host -> device: f32 value (motor N m or turns/s) + u8 mode (0 torque,
#                        1 velocity)
#   0x140 + n  arm       host -> device: u8 (0 idle, 1 closed loop) + u8 mode
#   0x180 + n  state     device -> host: u8 (0 idle, 1 closed loop, 2 error), cyclic
#   0x1C0 + n  feedback  device -> host: f32 turns, f32 turns/s, cyclic
CMD, ARM, STATE, FEEDBACK = 0x100, 0x140, 0x180, 0x1C0
STATES = {0: "IDLE", 1: "CLOSED_LOOP", 2: "ERROR"}
_CMD = struct.Struct("<fB")
_FB = struct.Struct("<ff")


def _msg(arb: int, data: bytes, now: float = 0.0) -> can.Message:
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False, timestamp=now)


class ToyHost:
    def __init__(self, node_id: int, mount: WheelMount, limits: registry.HostLimits) -> None:
        self.node_id, self.mount, self.limits = node_id, mount, limits
        self.feedback = WheelFeedback()
        self.mode: str | None = None
        self.state = 0

    rebooted = False

    def rx_filters(self) -> list[dict[str, int | bool]]:
        return [{"can_id": b + self.node_id, "can_mask": 0x7FF, "extended": False}
                for b in (STATE, FEEDBACK)]

    def handle(self, msg: can.Message) -> bool:
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return False
        n, fb = self.node_id, self.feedback
        if msg.arbitration_id == STATE + n and len(msg.data) == 1:
            self.state = msg.data[0]
            fb.heartbeat_stamp = msg.timestamp
            fb.state = STATES.get(self.state, "?")
            fb.armed = self.state == 1
            fb.errors = ["TOY_ERROR"] if self.state == 2 else []
            return True
        if msg.arbitration_id == FEEDBACK + n and len(msg.data) == 8:
            turns, turns_s = _FB.unpack(msg.data)
            fb.angle, fb.speed = self.mount.wheel_angle(turns), self.mount.wheel_speed(turns_s)
            fb.stamp = msg.timestamp
            return True
        return False

    def _command(self, motor: float) -> can.Message:
        return _msg(CMD + self.node_id, _CMD.pack(motor, 0 if self.mode == "torque" else 1))

    def arm_frames(self, mode: str) -> list[can.Message]:
        self.mode = mode
        return [self._command(0.0),
                _msg(ARM + self.node_id, bytes([1, 0 if mode == "torque" else 1]))]

    def is_armed(self) -> bool:
        return self.feedback.armed

    def fault(self) -> str | None:
        return f"node {self.node_id}: toy error" if self.state == 2 else None

    def command_frames(self, value: float) -> list[can.Message]:
        if not math.isfinite(value):
            value = 0.0
        if self.mode == "torque":
            motor, limit = self.mount.motor_torque(value), self.limits.torque_nm
        else:
            motor, limit = self.mount.motor_turns_per_s(value), self.limits.turns_per_s
        return [self._command(max(-limit, min(limit, motor)) + 0.0)]

    def disarm_frames(self) -> list[can.Message]:
        return [self._command(0.0), _msg(ARM + self.node_id, bytes([0, 0]))]


class ToyDevice:
    firmware = "toy"

    def __init__(self, node_id: int, settings: registry.DeviceSettings) -> None:
        self.node_id, self.s = node_id, settings
        self.silent = False
        self.turns = self.turns_per_s = 0.0
        self.reboot()

    def reboot(self) -> None:
        self.state, self.mode, self.value, self.error_code = 0, 0, 0.0, 0
        self.silent = False
        self._fed: float | None = None
        self._last = {STATE: -math.inf, FEEDBACK: -math.inf}

    def has_error(self) -> bool:
        return self.error_code != 0

    def inject_error(self, code: int | None = None, *, persistent: bool = False) -> None:
        self.error_code, self.state = code or 1, 2

    def clear_fault(self) -> None:
        pass

    def watchdog_expired(self) -> bool:
        return self.error_code == 0xDD

    def watchdog_text(self) -> str:
        return "toy watchdog"

    def active(self) -> bool:
        return self.state == 1

    def status(self) -> dict[str, Any]:
        return {"toy_state": STATES[self.state]}

    def handle(self, msg: can.Message, now: float) -> list[can.Message]:
        n, data = self.node_id, bytes(msg.data)
        if msg.arbitration_id == CMD + n and len(data) == _CMD.size:
            self.value, self.mode = _CMD.unpack(data)
            self._fed = now
        elif msg.arbitration_id == ARM + n and len(data) == 2:
            if data[0] == 0:
                self.state = 0 if self.state != 2 else 2
            elif self.state == 0:
                self.state, self.mode, self._fed = 1, data[1], now
        return []

    def tick(self, now: float) -> list[can.Message]:
        s = self.s
        if (self.state == 1 and s.watchdog_timeout_s > 0 and self._fed is not None
                and now - self._fed > s.watchdog_timeout_s):
            self.state, self.error_code = 2, 0xDD
        out = []
        for base, rate, payload in (
            (STATE, s.heartbeat_rate_ms, bytes([self.state])),
            (FEEDBACK, s.encoder_rate_ms, _FB.pack(self.turns, self.turns_per_s)),
        ):
            if rate > 0 and now - self._last[base] >= rate * 1e-3 - 1e-9:
                self._last[base] = now
                out.append(_msg(base + self.node_id, payload, now))
        return [] if self.silent else out

    def motor_command(self) -> tuple[str, float]:
        if self.state != 1:
            return ("idle", 0.0)
        if self.mode == 0:
            return ("torque", max(-self.s.torque_limit_nm, min(self.s.torque_limit_nm,
                                                               self.value)))
        return ("velocity", max(-self.s.vel_limit_turns_s, min(self.s.vel_limit_turns_s,
                                                                self.value)))

    def set_motor_state(self, turns: float, turns_per_s: float, torque: float) -> None:
        self.turns, self.turns_per_s = turns, turns_per_s


class _ToyListener(registry.Listener):
    def __init__(self, configured: Mapping[int, str]) -> None:
        self.configured = dict(configured)
        self.states: dict[int, int] = {}

    def add(self, msg: can.Message) -> bool:
        if STATE < msg.arbitration_id < STATE + 32 and len(msg.data) == 1:
            self.states[msg.arbitration_id - STATE] = msg.data[0]
            return True
        return False

    def heard(self, duration: float, taken: set[int], ids: Any) -> list[registry.Heard]:
        return [registry.Heard(n, {"node_id": n, "protocol": "toy",
                          "configured_as": self.configured.get(n), "state": STATES[s]},
                      f"node {n:2d}: toy, {STATES[s]}", {b + n for b in (CMD, ARM, STATE,
                                                                         FEEDBACK)})
                for n, s in sorted(self.states.items())]


class ToyKind(registry.DriverKind):
    name = "toy"
    protocol = "Toy"
    node_ids = (1, 31)
    fields: ClassVar[Mapping[str, registry.WheelField]] = {
        "toy_gain": registry.WheelField("float", "toy: a key of this kind only")}

    def parse(self, wheel: Mapping[str, Any], base_dir: str | None = None) -> Any:
        super().parse(wheel, base_dir)
        if wheel.get("toy_gain") is None:
            raise registry.WheelConfigError("toy_gain", "required for a toy wheel")
        return wheel["toy_gain"]

    def make_host(self, wheel: registry.Wheel, limits: registry.HostLimits) -> ToyHost:
        return ToyHost(wheel.node_id, wheel.mount, limits)

    def make_device(self, wheel: registry.Wheel, settings: registry.DeviceSettings) -> ToyDevice:
        return ToyDevice(wheel.node_id, settings)

    def can_ids(self, wheel: registry.Wheel, bus_wide: bool = True) -> dict[int, str]:
        n = wheel.node_id
        return {b + n: f"toy {what} of node {n}"
                for b, what in ((CMD, "command"), (ARM, "arm"), (STATE, "state"),
                                (FEEDBACK, "feedback"))}

    def decode_command(self, wheels: Sequence[registry.Wheel], arbitration_id: int,
                       data: bytes) -> registry.Command | None:
        if not CMD < arbitration_id < CMD + 32:
            return None
        if len(data) != _CMD.size:
            raise registry.CommandFrameError("toy command length", "toy command")
        value, mode = _CMD.unpack(data)
        if mode == 0:
            return registry.Command(arbitration_id - CMD, "torque", value, "toy command")
        return registry.Command(arbitration_id - CMD, "velocity", value * 2 * math.pi,
                                "toy command")

    def listener(self, configured: Mapping[int, str],
                 wheels: Sequence[registry.Wheel] = ()) -> registry.Listener:
        return _ToyListener(configured)

    def malformed(self, wheel: registry.Wheel, what: str, stranger: int,
                  rng: random.Random) -> tuple[int, bytes, bool, bool]:
        return (FEEDBACK + wheel.node_id, bytes(3), False, False)


@pytest.fixture
def toy():
    kind = registry.register(ToyKind())
    yield kind
    registry.unregister("toy")


def _robot_file(tmp_path: Path, drop: Sequence[str] = (), **wheel: Any) -> Path:
    data = yaml.safe_load((config.CONFIG_DIR / "robot.yaml").read_text())
    for side, node in (("left", 1), ("right", 2)):
        w = {"driver": "toy", "node_id": node, "direction": 1 if side == "right" else -1,
             "gear_ratio": 1.0, "toy_gain": 1.5, **wheel}
        data["wheels"][side] = {k: v for k, v in w.items() if k not in drop}
    path = tmp_path / "robot-toy.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_a_kind_registered_by_a_test_drives_the_demo(toy, tmp_path, capsys) -> None:
    robot = _robot_file(tmp_path)
    status = main(["demo", "--config", str(robot), "--bus", "virtual:toy-demo", "--case",
                   "case2", "--set", "control.settle_time=0.5",
                   # the toy's watchdog is fed by commands only: room for a loaded machine
                   "--set", "plant.watchdog_timeout=0.5", *IN_PROCESS_DEMO, "--json"])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    out = json.loads(captured.out)
    assert out["completed"] and out["end_error_m"] < 0.01, out["end_error_m"]
    assert out["plant"]["watchdog_trips"] == 0
    assert [d["toy_state"] for d in out["plant"]["drivers"]] == ["IDLE", "IDLE"]


def test_a_kind_validates_its_own_keys(toy, tmp_path) -> None:
    robot = _robot_file(tmp_path, toy_gain=None)
    with pytest.raises(config.ConfigError, match=r"wheels\.left\.toy_gain: required for a toy"):
        config.load("rest", robot)
    robot = _robot_file(tmp_path, node_id=40)
    with pytest.raises(config.ConfigError, match=r"wheels\.left\.node_id: Toy node ids are "
                       r"1\.\.31, got 40"):
        config.load("rest", robot)
    robot = _robot_file(tmp_path, toy_gain="high")
    with pytest.raises(config.ConfigError, match=r"wheels\.left\.toy_gain: must be a number"):
        config.load("rest", robot)


def test_the_replay_guard_and_the_probe_use_the_kind(toy, tmp_path) -> None:
    cfg = config.load("rest", _robot_file(tmp_path))
    guard = CommandGuard(cfg)
    over = Frame(0.0, CMD + 1, "tx", _CMD.pack(100.0, 0))
    nan = Frame(0.0, CMD + 2, "tx", _CMD.pack(math.nan, 1))
    fine = Frame(0.0, CMD + 2, "tx", _CMD.pack(1.0, 0))
    short = Frame(0.0, CMD + 2, "tx", bytes(3))
    assert [guard.check(f) for f in (over, nan, fine, short)] == [
        "over_limit", "nonfinite", None, "length"]
    assert guard.summary()["checked"] == {"toy command": 4}

    census = Census({"toy": {1: "left wheel", 5: "spare"}})
    census.add(_msg(STATE + 1, b"\x01"))
    census.add(_msg(0x7AB, b""))
    rep = census.report(1.0, 500000)
    assert [d["summary"] for d in rep["drivers"]] == [
        "node  1: toy, CLOSED_LOOP; configured as left wheel"]
    assert rep["missing"] == [{"node_id": 5, "configured_as": "spare"}]
    assert [u["id"] for u in rep["unexpected_ids"]] == ["0x7AB"]


def test_an_unknown_kind_is_refused_with_the_known_ones(tmp_path) -> None:
    robot = _robot_file(tmp_path, drop=("toy_gain",))
    with pytest.raises(config.ConfigError, match=r"wheels\.left\.driver: must be one of odrive, "
                       r"cia402.*got 'toy'"):
        config.load("rest", robot)


def test_third_party_kinds_load_through_entry_points(monkeypatch, tmp_path) -> None:
    ep = EntryPoint(name="toy", value=f"{__name__}:ToyKind", group=registry.ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry, "entry_points",
                        lambda group: [ep] if group == registry.ENTRY_POINT_GROUP else [])
    monkeypatch.setattr(registry, "_loaded_entry_points", False)
    try:
        assert "toy" in registry.names()
        assert isinstance(registry.get("toy"), ToyKind)
        cfg = config.load("rest", _robot_file(tmp_path))
        assert cfg["wheels"]["left"]["toy_gain"] == 1.5
    finally:
        registry.unregister("toy")


def test_no_module_under_hil_names_a_protocol() -> None:
    words = re.compile(r"odrive|cia.?402|canopen|\b(sdo|[rt]pdo\d?|nmt|emcy)\b", re.I)
    found = [f"{p.relative_to(ROOT)}:{i}: {line.strip()}"
             for p in sorted((ROOT / "hil").rglob("*.py"))
             for i, line in enumerate(p.read_text().splitlines(), 1) if words.search(line)]
    assert found == []
