"""Drive and plant on python-can's in-process virtual bus, the plant in a thread.

Real time: each closed-loop run lasts as long as its plan (about 9 to 11 s here, the settle time
cut to 0.5 s). Tolerances against the offline ``hil sim`` of the same case: the bus adds up to
one encoder period of feedback age (predicted away by the odometry), the drivers apply each
command when its frame arrives (the two wheels not always in the same physics step), and this
machine's scheduling stalls; so the estimated path stays within 3 mm RMS of the offline one
(a few mm at worst where the plan is fastest) and the paper's measures within 3 mm of it.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable

import numpy as np
import pytest
from conftest import RunningPlant
from virtual_drive import LENIENT, assert_completed_at_rest, assert_tracks_offline, drive_once

from drivers.base import WheelMount
from drivers.odrive import OdriveHost
from hil import config
from hil.bridge.bus import open_bus
from hil.bridge.drive import Drive, DriveOptions
from hil.cli import main
from hil.simulate import simulate

SHORT = ["control.settle_time=0.5"]
_names = itertools.count()


@pytest.fixture
def start_plant(plant_thread) -> Callable[..., RunningPlant]:
    def start(case: str = "rest", overrides: list[str] | None = None) -> RunningPlant:
        return plant_thread(config.load(case, overrides=overrides or []),
                            f"test-bridge-{next(_names)}")

    return start


@pytest.mark.slow
@pytest.mark.parametrize("case", ["case2", "rest"])
def test_drive_and_plant_complete_the_case(start_plant, case: str) -> None:
    plant = start_plant(case, SHORT)
    drive = drive_once(plant.spec, case, SHORT)
    truth = plant.plant.summary()["truth"]
    s = assert_completed_at_rest(drive, truth)  # 0.5 s into the rest hold
    # The odometry agrees with the truth (same wheels, no slip): micrometres.
    assert np.hypot(s["final"]["x"] - truth["x"], s["final"]["y"] - truth["y"]) < 1e-4

    assert_tracks_offline(drive, simulate(config.load(case, overrides=SHORT)))
    fr = s["frames"]
    assert fr["sent"] > 2 * s["samples"] and fr["received"] > 2 * s["samples"]
    assert fr["ignored"] == 0 and fr["send_failed"] == 0
    # Disarmed at the end, not tripped.
    time.sleep(0.25)
    ps = plant.plant.summary()
    assert ps["watchdog_trips"] == 0
    let_go = ps["truth_at_release"]  # the truth when the last driver went idle
    assert let_go is not None
    assert np.hypot(s["final"]["x"] - let_go["x"], s["final"]["y"] - let_go["y"]) < 1e-4
    assert [d["state"] for d in ps["drivers"]] == ["idle", "idle"]
    assert s["loop"]["cycles"] == s["samples"] + s["arm_cycles"]


def test_arming_fails_cleanly_when_a_node_is_absent(start_plant) -> None:
    plant = start_plant("rest", ["wheels.right.node_id=5"])  # node 1 is not on this bus
    t = time.monotonic()
    drive = drive_once(plant.spec, "rest", [], wait_timeout=0.4)
    assert time.monotonic() - t < 2.0
    assert drive.fault is not None and drive.fault.node_id == 1
    assert str(drive.fault).startswith("node 1 (right wheel, odrive): no heartbeat within 0.4 s")
    assert drive.loop is None
    # Nothing was armed: the present node never entered closed loop.
    time.sleep(0.05)
    assert not any("closed loop" in e.text for e in plant.plant.events)


def test_arming_refused_names_the_node(start_plant) -> None:
    plant = start_plant("rest")
    # Node 0 latches an error it will not clear: its arming is refused.
    dev = plant.plant.wheels[1].device
    dev._clear_errors = lambda: None  # type: ignore[method-assign]
    dev.inject_error(0x20)  # DRV_FAULT
    drive = drive_once(plant.spec, "rest", [])
    assert drive.fault is not None and drive.fault.node_id == 0
    assert "node 0 (left wheel, odrive): refused to arm" in str(drive.fault)
    assert "DRV_FAULT" in str(drive.fault)


def test_plant_watchdog_disarms_when_the_drive_stops_sending(start_plant) -> None:
    plant = start_plant("rest")
    bus = open_bus(plant.spec)
    hosts = [OdriveHost(1, WheelMount(1)), OdriveHost(0, WheelMount(-1))]
    try:

        def pump(seconds: float, feed: bool) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                if feed:
                    for host in hosts:
                        for f in host.command_frames(0.5):
                            bus.send(f)
                msg = bus.recv(timeout=0.005)
                while msg is not None:
                    for host in hosts:
                        host.handle(msg)
                    msg = bus.recv(timeout=0.0)

        for host in hosts:
            for f in host.arm_frames("torque"):
                bus.send(f)
        pump(0.3, feed=True)
        assert all(host.is_armed() for host in hosts)
        stopped = time.monotonic()
        # Silence: within the watchdog timeout (0.1 s) plus a heartbeat period (0.1 s) both
        # drivers report IDLE with the watchdog error.
        while time.monotonic() - stopped < 1.0 and any(
            "WATCHDOG_TIMER_EXPIRED" not in host.feedback.errors for host in hosts
        ):
            pump(0.01, feed=False)
        elapsed = time.monotonic() - stopped
    finally:
        bus.shutdown()
    for host in hosts:
        assert host.feedback.state == "IDLE" and not host.is_armed()
        assert "WATCHDOG_TIMER_EXPIRED" in host.feedback.errors
    assert elapsed < 0.35
    assert plant.plant.summary()["watchdog_trips"] == 2
    assert any("watchdog expired" in e.text for e in plant.plant.events)


def test_drive_stops_and_names_the_node_when_the_plant_falls_silent(start_plant) -> None:
    plant = start_plant("case2")
    result: list[Drive] = []
    t = threading.Thread(target=lambda: result.append(drive_once(plant.spec, "case2", [])))
    t.start()
    time.sleep(1.5)
    silenced = time.monotonic()
    plant.plant.wheels[0].device.silent = True  # the right driver stops transmitting
    t.join(timeout=10)
    ended = time.monotonic()
    drive = result[0]
    assert drive.fault is not None and drive.fault.node_id == 1
    assert "node 1 (right wheel, odrive): no feedback for" in str(drive.fault)
    assert not drive.completed
    # A few cycles past the timeout, with slack for this machine.
    assert ended - silenced < LENIENT + 0.5
    # The drive's disarm reached the other driver: idle, not tripped by its watchdog.
    time.sleep(0.15)
    left = plant.plant.wheels[1]
    assert not left.armed and left.watchdog_trips == 0


def test_drive_interrupted_disarms(start_plant) -> None:
    plant = start_plant("rest")
    cfg = config.load("rest")
    bus = open_bus(plant.spec)
    stop = threading.Event()
    options = DriveOptions.from_config(cfg, feedback_timeout=LENIENT)
    drive = Drive(cfg, bus, plant.spec, options, stop=stop)
    threading.Timer(1.0, stop.set).start()
    try:
        drive.session()
    finally:
        bus.shutdown()
    assert drive.interrupted and not drive.completed and drive.fault is None
    time.sleep(0.15)
    assert [ew.armed for ew in plant.plant.wheels] == [False, False]
    assert plant.plant.summary()["watchdog_trips"] == 0


def test_cli_drive_absent_node_exit_3_one_line(start_plant, capsys) -> None:
    plant = start_plant("rest", ["wheels.left.node_id=7"])
    status = main(["drive", "--bus", str(plant.spec), "--case", "rest", "--wait", "0.3", "--json"])
    assert status == 3
    err = [line for line in capsys.readouterr().err.splitlines() if "fault" in line]
    assert err == [
        "hil drive: fault: node 0 (left wheel, odrive): no heartbeat within 0.3 s: is it "
        f"powered, wired on {plant.spec} and configured with node id 0?"
    ]


def test_probe_reports_the_drivers(start_plant, capsys) -> None:
    plant = start_plant("rest", ["wheels.left.firmware='0.5'"])
    import json

    status = main(["probe", "--bus", str(plant.spec), "--duration", "0.5", "--json"])
    rep = json.loads(capsys.readouterr().out)
    assert status == 0
    nodes = {d["node_id"]: d for d in rep["drivers"]}
    assert set(nodes) == {0, 1}
    assert nodes[0]["firmware_guess"] == "0.5" and nodes[1]["firmware_guess"] == "0.6"
    assert nodes[1]["axis_state"] == "IDLE" and nodes[1]["errors"] == []
    assert nodes[1]["configured_as"] == "right wheel (odrive)"
    assert 100 <= nodes[1]["encoder_hz"] <= 250  # 5 ms cyclic
    assert rep["missing"] == [] and rep["unexpected_ids"] == []
    assert 0.05 < rep["load"]["fraction"] < 0.5
    assert rep["load"]["fraction"] < rep["load"]["fraction_worst"]
