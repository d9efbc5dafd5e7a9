"""The simulated plant as a frame machine (no bus, no clock); bus load; the probe's census."""

from __future__ import annotations

import math

import can
import pytest

from drivers.odrive import OdriveDevice, OdriveHost
from hil import config
from hil.bridge.census import Census, frame_bits
from hil.bridge.plant import Plant
from hil.bridge.wheels import configured_wheels, make_host
from hil.core.model import RobotParams
from hil.core.physics import SpeedLoop, Truth

PARAMS = RobotParams(20.0, 0.3, 0.05, 0.0825, 0.2)


class Rig:
    """A plant with the bridge's hosts wired straight to it, on a fake clock."""

    def __init__(self, case: str = "case2", overrides: list[str] | None = None) -> None:
        self.cfg = config.load(case, overrides=overrides or [])
        self.plant = Plant.from_config(self.cfg)
        self.hosts = [make_host(w, self.cfg) for w in configured_wheels(self.cfg)]
        self.now = 100.0

    def send(self, frames: list[can.Message]) -> None:
        for f in frames:
            self.receive(self.plant.handle(f, self.now))

    def receive(self, frames: list[can.Message]) -> None:
        for f in frames:
            f.timestamp = self.now
            for host in self.hosts:
                host.handle(f)

    def run(self, seconds: float, commands: tuple[float, float] | None = None) -> None:
        end = self.now + seconds
        while self.now < end - 1e-12:
            self.now += 0.001
            if commands is not None:
                for host, c in zip(self.hosts, commands):
                    self.send(host.command_frames(c))
            self.receive(self.plant.advance(self.now))

    def arm(self, mode: str) -> None:
        for host in self.hosts:
            self.send(host.arm_frames(mode))
        self.run(0.2, (0.0, 0.0))
        assert all(host.is_armed() for host in self.hosts)


def test_truth_is_held_at_the_case_start_until_the_controller_acts() -> None:
    rig = Rig("case2")
    start = rig.plant.truth.state
    assert start == pytest.approx((0.1, 0.1, 0.0, 0.1, 0.0))  # plan start + offset, v0
    rig.run(0.5)
    rig.arm("torque")  # armed, zero commands: still held
    assert rig.plant.held and rig.plant.truth.state == start
    # The encoders meanwhile report the start speed and still angles.
    fb = rig.hosts[0].feedback
    assert fb.speed == pytest.approx(0.1 / 0.0825, rel=1e-6) and fb.angle == 0.0
    rig.run(0.1, (0.5, 0.5))
    assert not rig.plant.held
    x, _, _, v, _ = rig.plant.truth.state
    assert x > 0.1 + 0.1 * 0.09 and v > 0.1  # moved on and sped up


def test_torque_mode_follows_the_model() -> None:
    rig = Rig("rest")
    rig.arm("torque")
    rig.run(1.0, (1.0, 1.0))  # 1 N m per wheel: v' = 2 / (m r)
    v = rig.plant.truth.state[3]
    assert v == pytest.approx(2.0 / (20.0 * 0.0825) * 1.0, rel=0.01)
    # The mirrored left wheel: the host's positive wheel torque is a negative motor torque.
    assert rig.plant.wheels[1].torque == pytest.approx(-1.0)


def test_velocity_mode_emulates_the_drivers_speed_loop() -> None:
    rig = Rig("rest")
    rig.arm("velocity")
    rig.run(1.5, (5.0, 3.0))
    right, left = rig.plant.truth.wheel_speeds()
    assert right == pytest.approx(5.0, rel=0.01) and left == pytest.approx(3.0, rel=0.01)
    # ... and the encoders say so, in wheel units, both sides.
    assert rig.hosts[0].feedback.speed == pytest.approx(5.0, rel=0.01)
    assert rig.hosts[1].feedback.speed == pytest.approx(3.0, rel=0.01)


def test_watchdog_trip_is_counted_and_the_robot_coasts() -> None:
    rig = Rig("rest")
    rig.arm("torque")
    rig.run(0.3, (1.0, 1.0))
    rig.run(0.15)  # nothing sent any more: the last torque acts until the watchdog (0.1 s)
    v = rig.plant.truth.state[3]
    rig.run(0.3)
    s = rig.plant.summary()
    assert s["watchdog_trips"] == 2
    assert [d["state"] for d in s["drivers"]] == ["idle", "idle"]
    assert all("WATCHDOG_TIMER_EXPIRED" in host.feedback.errors for host in rig.hosts)
    assert rig.plant.truth.state[3] == pytest.approx(v, rel=1e-3)  # no torque: it rolls on


def test_nothing_non_finite_moves_the_robot() -> None:
    rig = Rig("rest")
    rig.arm("torque")
    rig.run(0.05, (math.nan, math.inf))  # the hosts encode zero
    assert rig.plant.held
    t = Truth(PARAMS, (0.0, 0.0, 0.0, 0.0, 0.0), 0.001)
    t.step(math.nan, -math.inf)
    assert t.state == (0.0, 0.0, 0.0, 0.0, 0.0)
    loop = SpeedLoop(1.0, 10.0, 2.0)
    assert loop.torque(math.nan, 0.0, 0.001) == 0.0
    assert loop.torque(1e9, 0.0, 0.001) == 2.0  # limited
    assert abs(loop.integral) <= 2.0


def test_frame_bits() -> None:
    std8 = can.Message(arbitration_id=0x29, data=bytes(8), is_extended_id=False)
    assert frame_bits(std8) == (111, 135)  # 47 + 64, and 24 stuff bits at most
    rtr = can.Message(arbitration_id=0x29, is_remote_frame=True, dlc=8, is_extended_id=False)
    assert frame_bits(rtr)[0] == 47
    ext = can.Message(arbitration_id=0x1234567, data=bytes(4), is_extended_id=True)
    assert frame_bits(ext)[0] == 67 + 32


def test_census_guesses_firmware_from_the_heartbeat() -> None:
    census = Census({"odrive": {3: "right wheel", 9: "left wheel"}})
    for node, fw in ((3, "0.6"), (4, "0.5")):
        dev = OdriveDevice(node, fw, torques_rate_ms=0)
        for i in range(5):
            for f in dev.tick(i * 0.1):
                census.add(f)
    census.add(can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False))
    rep = census.report(0.5, 500000)
    nodes = {d["node_id"]: d for d in rep["drivers"]}
    assert nodes[3]["firmware_guess"] == "0.6" and nodes[4]["firmware_guess"] == "0.5"
    assert nodes[3]["configured_as"] == "right wheel" and nodes[4]["configured_as"] is None
    assert nodes[3]["axis_state"] == "IDLE" and nodes[3]["heartbeat_hz"] == pytest.approx(10)
    assert rep["missing"] == [{"node_id": 9, "configured_as": "left wheel"}]
    whys = {u["id"]: u["why"] for u in rep["unexpected_ids"]}
    assert "not in the configuration" in whys["0x081"]  # node 4's heartbeat
    assert whys["0x7FF"] == "no ODrive heartbeat from this node"


def test_census_reads_errors_with_the_guessed_firmware() -> None:
    dev = OdriveDevice(1, "0.6")
    host = OdriveHost(1, config_mount())
    for f in host.arm_frames("torque"):
        dev.handle(f, 0.0)
    census = Census({"odrive": {1: "right wheel"}})
    for f in dev.tick(0.5):  # the watchdog (0.1 s) has expired by then
        census.add(f)
    d = census.report(1.0, 500000)["drivers"][0]
    assert d["axis_state"] == "IDLE" and d["errors"] == ["WATCHDOG_TIMER_EXPIRED"]


def config_mount():  # type: ignore[no-untyped-def]
    from drivers.base import WheelMount

    return WheelMount(1, 1.0)
