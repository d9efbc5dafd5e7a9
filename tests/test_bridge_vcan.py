"""``hil plant`` and ``hil drive`` as two OS processes on SocketCAN vcan0.

Run on a kernel without CAN with (one line)
    tools/vcan-vm .venv/bin/python -m pytest -q -p no:cacheprovider -m vcan
        tests/test_bridge_vcan.py
Python in that VM is ~16x slower than on the host: a process needs seconds to start, so each
test first waits for the plant's heartbeats on the bus (listening, as ``hil probe`` does), and
the time bounds are generous. They prove function, not timing.
"""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import time
from collections.abc import Iterator

import can
import pytest
from processes import BusListener, drive_and_plant_results, hil, sets, terminated_json

from drivers.base import WheelMount
from drivers.odrive import OdriveHost
from hil import config
from hil.core.setup import build_plan

pytestmark = pytest.mark.vcan

BUS = "socketcan:vcan0"
START_S = 120.0  # a process's start-up in the VM (imports numpy, python-can, ...)
# Generous for the VM, where three Python processes share two emulated CPUs on a host that
# may be busy itself: the drivers' watchdog 1 s (not 0.1 s), the drive's feedback timeout
# 0.5 s (not 25 ms).
WATCHDOG_S = 1.0
FEEDBACK_S = 0.5
LENIENT = [f"plant.watchdog_timeout={WATCHDOG_S}", f"bus.feedback_timeout={FEEDBACK_S}"]
# Case II runs 12 s in real time, long enough to meet a stall of a busy host's VM: twice the
# kill tests' slack.
SHORT = ["plant.watchdog_timeout=2.0", "bus.feedback_timeout=1.0", "control.settle_time=0.5"]


class Listener(BusListener):
    """Decodes the drivers' frames on vcan0 without sending anything."""

    def __init__(self, channel: str) -> None:
        super().__init__(channel)
        self.hosts = {1: OdriveHost(1, WheelMount(1)), 0: OdriveHost(0, WheelMount(-1))}

    def feed(self, msg: can.Message) -> None:
        for host in self.hosts.values():
            host.handle(msg)

    def heard(self) -> bool:
        return all(host.feedback.heartbeat_stamp is not None for host in self.hosts.values())

    def armed(self) -> bool:
        return all(host.is_armed() for host in self.hosts.values())

    def tripped(self) -> bool:
        return all(
            host.feedback.state == "IDLE" and "WATCHDOG_TIMER_EXPIRED" in host.feedback.errors
            for host in self.hosts.values()
        )


@pytest.fixture
def rig(vcan_channel: str) -> Iterator[tuple[Listener, list[subprocess.Popen[str]]]]:
    with Listener(vcan_channel) as listener:
        yield listener, listener.procs


def start_plant(  # type: ignore[no-untyped-def]
    rig, case: str, overrides: list[str], fifo: int | None = None
) -> subprocess.Popen[str]:
    _, procs = rig
    plant = hil(
        "plant", "--bus", BUS, "--case", case, *sets(overrides), "--json", "--quiet", fifo=fifo
    )
    procs.append(plant)
    return plant


def test_plant_and_drive_processes_complete_case_ii(rig) -> None:
    listener, procs = rig
    # The emulated CPUs are slow: the real-time priorities a robot's computer would use keep
    # the two processes' cycles on time against everything else in the guest.
    plant = start_plant(rig, "case2", SHORT, fifo=40)
    listener.until(listener.heard, START_S, plant)
    drive = hil(
        "drive", "--bus", BUS, "--case", "case2", *sets(SHORT), "--wait", "60", "--json", fifo=50
    )
    procs.append(drive)
    d, p = drive_and_plant_results(drive, plant, START_S + 60)
    truth = p["truth"]
    plan = build_plan(config.load("case2"))
    rest = plan.sample(plan.t_end)  # (1.5, 0.5) and the stop's run-out straight ahead
    assert math.hypot(truth["x"] - rest.x[0], truth["y"] - rest.y[0]) < 0.02
    # The drive's last estimate against the truth when the drivers went idle (the disarmed
    # robot may roll on until the plant stops).
    let_go = p["truth_at_release"]
    assert abs(let_go["x"] - d["final"]["x"]) < 1e-3 and abs(let_go["y"] - d["final"]["y"]) < 1e-3
    assert p["watchdog_trips"] == 0 and p["frames_in"] == d["frames"]["sent"]
    assert d["frames"]["received"] > 2 * d["samples"] and d["frames"]["ignored"] == 0
    assert d["loop"]["cycles"] == d["samples"] + d["arm_cycles"]
    assert d["samples"] > 1000


def test_kill_9_of_the_drive_trips_the_plants_watchdogs(rig) -> None:
    listener, procs = rig
    plant = start_plant(rig, "case2", LENIENT)
    listener.until(listener.heard, START_S, plant)
    drive = hil("drive", "--bus", BUS, "--case", "case2", *sets(LENIENT), "--wait", "60")
    procs.append(drive)
    listener.until(listener.armed, START_S, drive)
    killed = listener.kill_9(drive, after=0.5)  # let it drive a little
    # The watchdog, then the next heartbeat (0.1 s period) reports IDLE + WATCHDOG.
    listener.until(listener.tripped, 10.0)
    assert time.monotonic() - killed < WATCHDOG_S + 0.1 + 1.0
    assert terminated_json(plant)["watchdog_trips"] == 2


def test_kill_9_of_the_plant_stops_the_drive_naming_the_node(rig) -> None:
    listener, procs = rig
    plant = start_plant(rig, "case2", LENIENT)
    listener.until(listener.heard, START_S, plant)
    drive = hil("drive", "--bus", BUS, "--case", "case2", *sets(LENIENT), "--wait", "60", "--json")
    procs.append(drive)
    listener.until(listener.armed, START_S, drive)
    plant.send_signal(signal.SIGKILL)
    plant.wait(timeout=30)
    out, err = drive.communicate(timeout=60)
    assert drive.returncode == 3, err
    m = re.search(
        r"fault: node (\d) \((right|left) wheel, odrive\): no feedback for ([0-9.]+) s", err
    )
    assert m is not None, err
    # Detected a few cycles after the timeout, whatever the VM's pace.
    assert float(m.group(3)) < FEEDBACK_S + 0.3
    d = json.loads(out)
    assert d["status"] == 3 and not d["completed"] and f"node {m.group(1)}" in d["fault"]


def test_arming_fails_cleanly_when_a_node_is_absent(rig) -> None:
    listener, procs = rig
    # The plant emulates node 5 where the drive expects node 1.
    start_plant(rig, "rest", ["wheels.right.node_id=5"])
    listener.hosts[1] = OdriveHost(5, WheelMount(1))
    listener.until(listener.heard, START_S)
    drive = hil("drive", "--bus", BUS, "--case", "rest", "--wait", "2")
    procs.append(drive)
    while drive.poll() is None:
        listener.listen(0.1)
    _, err = drive.communicate(timeout=30)
    assert drive.returncode == 3
    assert "fault: node 1 (right wheel, odrive): no heartbeat within 2 s" in err
    # Nothing was armed: node 0 stayed idle all along.
    assert listener.hosts[0].feedback.state == "IDLE"
