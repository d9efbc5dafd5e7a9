"""The bridge with CiA 402 wheels: drive and plant on python-can's in-process virtual bus (the
plant in a thread), and as two OS processes on SocketCAN vcan0 (``@pytest.mark.vcan``).

Run the vcan tests on a kernel without CAN with (one line)
    tools/vcan-vm .venv/bin/python -m pytest -q -p no:cacheprovider -m vcan
        tests/test_bridge_cia402.py

Tolerances as in tests/test_bridge_virtual.py (ODrive): against the offline ``hil sim`` of the
same case, the estimated path stays within 3 mm RMS and the paper's measures within 3 mm; the
CiA 402 wire adds quantisation (torque in per-mille of the rated 5 N m, 4096 increments per
turn), which costs well under a millimetre. Per cycle the bridge sends two RPDOs and one SYNC
and receives two TPDOs per drive (ODrive: two commands out; encoder estimates, torques in).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import numpy as np
import pytest
from conftest import RunningPlant
from processes import BusListener, drive_and_plant_results, hil, sets, terminated_json
from virtual_drive import assert_completed_at_rest, assert_tracks_offline, drive_once, make_drive

from drivers.cia402 import (
    EMCY_SYNC_TIMEOUT,
    NMT_PRE_OPERATIONAL_STATE,
    OPERATION_ENABLED,
    QUICK_STOP_ACTIVE,
    SWITCH_ON_DISABLED,
    Cia402Device,
    Cia402Host,
    decode_emcy,
    nmt_frame,
    sync_frame,
)
from hil import config
from hil.bridge.bus import open_bus
from hil.bridge.census import Census
from hil.bridge.drive import Drive, DriveFault
from hil.bridge.plant import Plant
from hil.bridge.wheels import configured_wheels, make_host
from hil.cli import main
from hil.core.setup import build_plan
from hil.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
CIA402 = str(ROOT / "config" / "robot-cia402.yaml")
MIXED = str(ROOT / "config" / "robot-mixed.yaml")
SHORT = ["control.settle_time=0.5"]
_names = itertools.count()


@pytest.fixture
def start_plant(plant_thread) -> Callable[..., RunningPlant]:
    def start(robot: str, case: str = "rest", overrides: list[str] | None = None) -> RunningPlant:
        return plant_thread(config.load(case, robot, overrides or []),
                            f"test-cia402-{next(_names)}")

    return start


def cia402_devices(plant: Plant) -> list[Cia402Device]:
    return [ew.device for ew in plant.wheels if isinstance(ew.device, Cia402Device)]


@pytest.mark.slow
def test_case_ii_over_cia402_tracks_as_over_odrive(start_plant) -> None:
    plant = start_plant(CIA402, "case2", SHORT)
    drive = drive_once(plant.spec, "case2", SHORT, CIA402)
    truth = plant.plant.summary()["truth"]
    s = assert_completed_at_rest(drive, truth)
    # Odometry against the truth: 4096 increments per turn are 0.13 mm of wheel travel.
    assert np.hypot(s["final"]["x"] - truth["x"], s["final"]["y"] - truth["y"]) < 1e-3

    # The same tracking as the offline run (and so as over ODrive, tests/test_bridge_virtual).
    assert_tracks_offline(drive, simulate(config.load("case2", CIA402, SHORT)))
    # About 35 cycles of bring-up (one SDO each, then the 402 state machine).
    assert 25 <= s["arm_cycles"] <= 80 and s["arm_time_s"] < 1.0
    cycles = s["loop"]["cycles"]
    assert cycles == s["samples"] + s["arm_cycles"]
    fr = s["frames"]
    assert fr["ignored"] == 0 and fr["send_failed"] == 0 and sum(fr["rejected"].values()) == 0
    # Per cycle: RPDO1 x 2 + SYNC out (plus the bring-up's SDOs), TPDO1 + TPDO2 x 2 in (plus
    # heartbeats and SDO answers).
    assert 3.0 <= fr["sent"] / cycles < 3.2, fr
    assert 3.9 < fr["received"] / cycles < 4.3, fr
    assert [d["fault"] for d in s["drivers"]] == [None, None]  # a disarm is no fault
    # Disarmed at the end (quick stop, disable voltage, pre-operational), not by a SYNC loss.
    time.sleep(0.25)
    ps = plant.plant.summary()
    assert ps["watchdog_trips"] == 0
    for d in ps["drivers"]:
        assert d["state"] == "idle" and d["error"] == 0, d
        assert d["drive_state"] == SWITCH_ON_DISABLED and d["nmt_state"] == "PRE-OPERATIONAL"


@pytest.mark.slow
def test_mixed_robot_completes_the_rest_case(start_plant) -> None:
    # The kinematic controller: the CiA 402 drive in cyclic synchronous velocity (the case II
    # test above has it in torque), the ODrive in velocity control.
    kinematic = [*SHORT, "control.model=kinematic"]
    plant = start_plant(MIXED, "rest", kinematic)
    drive = drive_once(plant.spec, "rest", kinematic, MIXED)
    s = drive.summary()
    assert s["completed"] and s["fault"] is None, s["fault"]
    assert [(d["driver"], d["node_id"]) for d in s["drivers"]] == [("cia402", 2), ("odrive", 1)]
    truth = plant.plant.summary()["truth"]
    assert math.hypot(truth["x"] - 2.0, truth["y"]) < 0.02 and s["end_error_m"] < 0.02
    # The two wheels are sampled at different instants (on SYNC, in the ODrive's 5 ms cycle)
    # and the estimate turns by their difference times the wheel speed. The drive aligns the
    # angles in time by their receive stamps; what is left (a stamp is not the sample time,
    # by up to a physics step and a starved plant thread) is a few mm here (4 mm unaligned).
    assert math.hypot(s["final"]["x"] - truth["x"], s["final"]["y"] - truth["y"]) < 5e-3
    assert s["mode"] == "velocity"
    sim = simulate(config.load("rest", MIXED, kinematic))
    assert s["measures"]["run"]["norm"]["rmse"] == pytest.approx(
        sim.measures["run"]["norm"]["rmse"], abs=3e-3
    )
    fr = s["frames"]
    assert fr["ignored"] == 0 and fr["send_failed"] == 0
    time.sleep(0.25)
    ps = plant.plant.summary()
    assert ps["watchdog_trips"] == 0
    assert [d["state"] for d in ps["drivers"]] == ["idle", "idle"]


def test_drive_in_fault_refuses_to_enable_naming_the_node(start_plant, capsys) -> None:
    plant = start_plant(CIA402, "rest")
    left = cia402_devices(plant.plant)[1]
    assert left.node_id == 1
    left.inject_fault(0x3210, persistent=True)  # DC link over-voltage, before arming
    status = main(["drive", "--bus", str(plant.spec), "--config", CIA402, "--case", "rest",
                   "--json"])
    captured = capsys.readouterr()
    assert status == 3
    faults = [line for line in captured.err.splitlines() if "fault" in line]
    assert len(faults) == 1, captured.err
    line = faults[0]
    assert line.startswith("hil drive: fault: node 1 (left wheel, cia402): "), line
    assert "FAULT" in line and "0x3210 DC link over-voltage" in line, line
    out = json.loads(captured.out)
    assert out["status"] == 3 and not out["completed"] and "node 1" in out["fault"]
    # The robot never moved (the healthy drive was enabled at zero torque at most), and both
    # were sent back to pre-operational.
    time.sleep(0.15)
    assert plant.plant.held
    assert not any("node 1 (left wheel, cia402): closed loop" in e.text
                   for e in plant.plant.events)
    for d in cia402_devices(plant.plant):
        assert d.nmt_state == NMT_PRE_OPERATIONAL_STATE and d.motor_command() == ("idle", 0.0)


def test_absent_node_is_named_by_its_heartbeat_id(start_plant) -> None:
    plant = start_plant(CIA402, "rest", ["wheels.right.node_id=5"])  # node 2 is not there
    drive = drive_once(plant.spec, "rest", [], CIA402, wait_timeout=0.4)
    assert drive.fault is not None and drive.fault.node_id == 2
    assert str(drive.fault) == (
        f"node 2 (right wheel, cia402): no heartbeat (id 0x702) within 0.4 s: is it powered, "
        f"wired on {plant.spec}, configured with node id 2 and a producer heartbeat time "
        "(0x1017, docs/bringup.md)?"
    )
    assert drive.loop is None and not drive.armed_any  # nothing was sent to node 1
    assert all(d.nmt_state == NMT_PRE_OPERATIONAL_STATE and d.state == SWITCH_ON_DISABLED
               for d in cia402_devices(plant.plant))


def test_sync_loss_quick_stops_the_emulated_drives(start_plant) -> None:
    plant = start_plant(CIA402, "case2")
    sniffer = open_bus(plant.spec)
    bus = open_bus(plant.spec)
    try:
        drive = make_drive(plant.spec, "case2", [], bus, CIA402)
        t = threading.Thread(target=_session, args=(drive,))
        t.start()
        devices = cia402_devices(plant.plant)
        deadline = time.monotonic() + 10.0
        while not all(d.state == OPERATION_ENABLED for d in devices):
            assert time.monotonic() < deadline, "never armed"
            time.sleep(0.01)
        time.sleep(0.5)  # let it drive a little
        while sniffer.recv(0.0) is not None:
            pass
        # The cable to the bridge is cut: nothing it sends arrives any more, SYNC included.
        bus.send = lambda *_args, **_kw: None  # type: ignore[method-assign]
        cut = time.monotonic()
        emcys: dict[int, bytes] = {}
        while len(emcys) < 2 and time.monotonic() - cut < 3.0:
            msg = sniffer.recv(0.05)
            if msg is not None and msg.arbitration_id in (0x081, 0x082):
                emcys.setdefault(msg.arbitration_id, bytes(msg.data))
        elapsed = time.monotonic() - cut
        t.join(timeout=10)
    finally:
        sniffer.shutdown()
        bus.shutdown()
    # EMCY 0x8100 (communication: SYNC timeout, error register 0x11) from both, one SYNC
    # timeout (plant.watchdog_timeout, 0.1 s) after the last SYNC, with slack for this machine.
    assert set(emcys) == {0x081, 0x082}
    for data in emcys.values():
        assert data.hex() == "0081110000000000"
        assert decode_emcy(data).code == EMCY_SYNC_TIMEOUT
    assert elapsed < 0.1 + 0.5
    for d in devices:
        assert d.state == QUICK_STOP_ACTIVE and d.motor_command() == ("torque", 0.0)
    ps = plant.plant.summary()
    assert ps["watchdog_trips"] == 2
    assert sum("SYNC timeout" in e.text for e in plant.plant.events) == 2
    # The bridge saw the drives stop (EMCY, then no TPDOs): it ended naming a node.
    assert drive.fault is not None and not drive.completed
    text = str(drive.fault)
    assert text.startswith(("node 1 (left wheel, cia402)", "node 2 (right wheel, cia402)"))
    assert "SYNC timeout" in text or "no feedback" in text, text


def _session(drive: Drive) -> None:
    with contextlib.suppress(DriveFault):
        drive.session()


def test_colliding_ids_are_refused_exit_2_one_line(capsys) -> None:
    # ODrive node 4 uses ids 0x080-0x09F: SYNC, and the EMCY of CANopen nodes 1-31.
    status = main(["drive", "--config", MIXED, "--set", "wheels.left.node_id=4", "--bus",
                   "virtual:never-opened"])
    err = capsys.readouterr().err.splitlines()
    assert status == 2
    assert err == [
        f"hil drive: error: {MIXED}: wheels: left wheel (odrive node 4) and right wheel (cia402 "
        "node 2) both use CAN id 0x080 (ODrive node 4 command 0x00 = CANopen SYNC) and 1 more: "
        "choose node ids that do not overlap (docs/bringup.md, mixing protocols on one bus)"
    ]
    # ODrive node 0 collides with NMT (0x000); the mixed robot's node 1 collides with nothing.
    with pytest.raises(config.ConfigError, match=r"CAN id 0x000 \(ODrive node 0 command 0x00 = "
                                                 r"CANopen NMT\)"):
        config.load("rest", MIXED, ["wheels.left.node_id=0"])
    cfg = config.load("rest", MIXED)
    assert [w.driver for w in configured_wheels(cfg)] == ["cia402", "odrive"]


def test_probe_reports_canopen_nodes(start_plant, capsys) -> None:
    plant = start_plant(MIXED, "rest")
    right = cia402_devices(plant.plant)[0]
    threading.Timer(0.2, lambda: right.inject_fault(0x4310)).start()
    status = main(["probe", "--bus", str(plant.spec), "--config", MIXED, "--duration", "0.6",
                   "--json"])
    captured = capsys.readouterr()
    rep = json.loads(captured.out)
    assert status == 0
    nodes = {(d["protocol"], d["node_id"]): d for d in rep["drivers"]}
    assert set(nodes) == {("odrive", 1), ("canopen", 2)}
    c = nodes[("canopen", 2)]
    assert c["configured_as"] == "right wheel (cia402)"
    assert c["nmt_state"] == "PRE-OPERATIONAL"
    assert c["errors"] == ["EMCY 0x4310 excess temperature drive (error register 0x09)"]
    assert 5 <= c["heartbeat_hz"] <= 15  # the drive's stored 100 ms producer time
    assert rep["missing"] == [] and rep["unexpected_ids"] == []
    assert "node  2: CANopen, NMT PRE-OPERATIONAL, EMCY 0x4310" in captured.err


def test_census_tells_canopen_frames_from_odrive_ones() -> None:
    """An EMCY of CANopen node 1 (0x081, 8 bytes) has the id and length of ODrive node 4's
    heartbeat, an SDO answer of node 1 (0x581) those of ODrive node 44's: once node 1's
    heartbeat was heard, they are node 1's."""
    cfg = config.load("rest", CIA402)
    left = make_host(configured_wheels(cfg)[1], cfg)
    assert isinstance(left, Cia402Host)
    dev = Cia402Device(1, increments_per_rev=4096, rated_torque_mnm=5000, heartbeat_ms=100)
    census = Census({"cia402": {1: "left wheel", 2: "right wheel"}})
    frames = dev.tick(0.0)  # the boot-up message
    dev.inject_fault(0x2310)
    frames += dev.tick(0.01)  # its EMCY
    frames += dev.handle(left.arm_frames("torque")[1], 0.02)  # an SDO answer (0x581)
    frames += [sync_frame(), nmt_frame(0x01, 1)]
    for k in range(1, 6):
        frames += dev.tick(0.1 * k)
    for f in frames:
        census.add(f)
    rep = census.report(0.5, 500000)
    assert [d["protocol"] for d in rep["drivers"]] == ["canopen"]
    d = rep["drivers"][0]
    assert d["node_id"] == 1 and d["bootups"] == 1 and d["emcy_count"] == 1
    assert d["errors"] == ["EMCY 0x2310 current, device output side (error register 0x03)"]
    assert rep["unexpected_ids"] == []
    assert rep["missing"] == [{"node_id": 2, "configured_as": "right wheel"}]


# --- two processes on vcan0 ------------------------------------------------------------------

BUS = "socketcan:vcan0"
START_S = 120.0  # a process's start-up in the VM (imports numpy, python-can, ...)
# Generous for the VM (Python ~16x slower, three processes on two emulated CPUs), as in
# tests/test_bridge_vcan.py: the drives' SYNC timeout 1-2 s, the drive's feedback timeout
# 0.5-1 s (also its SDO answer timeout), arming 10 s.
VM_SHORT = [
    "plant.watchdog_timeout=2.0", "bus.feedback_timeout=1.0", "bus.arm_timeout=10",
    "control.settle_time=1.5", "plan.duration=3", "plan.end.x=0.5",
]
VM_KILL = ["plant.watchdog_timeout=1.0", "bus.feedback_timeout=0.5", "bus.arm_timeout=10"]


class Listener(BusListener):
    """Watches the CiA 402 drives on vcan0 without sending anything: heartbeats, the
    statusword in TPDO1, EMCYs."""

    def __init__(self, channel: str, nodes: tuple[int, ...] = (1, 2)) -> None:
        super().__init__(channel)
        self.nodes = nodes
        self.heartbeat: dict[int, int] = {}
        self.statusword: dict[int, int] = {}
        self.emcy: dict[int, list[int]] = {n: [] for n in nodes}

    def feed(self, msg: can.Message) -> None:
        arb, data = msg.arbitration_id, bytes(msg.data)
        node = arb & 0x7F
        if node not in self.nodes or msg.is_extended_id:
            return
        if arb - node == 0x700 and len(data) == 1:
            self.heartbeat[node] = data[0]
        elif arb - node == 0x180 and len(data) == 6:
            self.statusword[node] = int.from_bytes(data[:2], "little")
        elif arb - node == 0x080 and len(data) == 8:
            self.emcy[node].append(decode_emcy(data).code)

    def heard(self) -> bool:
        return all(n in self.heartbeat for n in self.nodes)

    def enabled(self) -> bool:  # TPDO1 says OPERATION ENABLED
        return all(self.statusword.get(n, 0) & 0x6F == 0x27 for n in self.nodes)

    def sync_timeouts(self) -> bool:
        return all(EMCY_SYNC_TIMEOUT in self.emcy[n] for n in self.nodes)


@pytest.fixture
def rig(vcan_channel: str) -> Iterator[tuple[Listener, list[subprocess.Popen[str]]]]:
    with Listener(vcan_channel) as listener:
        yield listener, listener.procs


@pytest.mark.vcan
def test_vcan_cia402_plant_and_drive_processes_complete_a_case(rig) -> None:
    listener, procs = rig
    case = ["--config", CIA402, "--case", "rest", *sets(VM_SHORT)]
    # The emulated CPUs are slow: the real-time priorities a robot's computer would use keep
    # the two processes' cycles on time against everything else in the guest.
    plant = hil("plant", "--bus", BUS, *case, "--json", "--quiet", fifo=40)
    procs.append(plant)
    listener.until(listener.heard, START_S, plant)
    drive = hil("drive", "--bus", BUS, *case, "--wait", "60", "--json", fifo=50)
    procs.append(drive)
    d, p = drive_and_plant_results(drive, plant, START_S + 60)
    plan = build_plan(config.load("rest", CIA402, VM_SHORT))
    rest = plan.sample(plan.t_end)
    truth = p["truth"]
    assert math.hypot(truth["x"] - rest.x[0], truth["y"] - rest.y[0]) < 0.02
    # The estimate is the drive's last, against the truth when the drivers went idle: the
    # disarmed robot then rolls on (no torque, no friction) at what speed the rest hold left it
    # (in the VM, where the loop misses cycles, up to a few cm/s) until the plant stops.
    let_go = p["truth_at_release"]
    assert math.hypot(let_go["x"] - d["final"]["x"], let_go["y"] - d["final"]["y"]) < 0.01, (
        let_go, d["final"])
    # Every frame the drive sent (NMT, SDO, RPDO, SYNC) reached the plant through its kernel
    # filters; no SYNC timeout; disarmed to pre-operational at the end.
    assert p["watchdog_trips"] == 0 and p["frames_in"] == d["frames"]["sent"]
    assert d["frames"]["ignored"] == 0
    assert d["loop"]["cycles"] == d["samples"] + d["arm_cycles"]
    for dev in p["drivers"]:
        assert dev["drive_state"] == SWITCH_ON_DISABLED and dev["nmt_state"] == "PRE-OPERATIONAL"


@pytest.mark.vcan
def test_vcan_kill_9_of_the_drive_quick_stops_the_drives(rig) -> None:
    listener, procs = rig
    case = ["--config", CIA402, "--case", "case2", *sets(VM_KILL)]
    plant = hil("plant", "--bus", BUS, *case, "--json", "--quiet")
    procs.append(plant)
    listener.until(listener.heard, START_S, plant)
    drive = hil("drive", "--bus", BUS, *case, "--wait", "60")
    procs.append(drive)
    listener.until(listener.enabled, START_S, drive)
    killed = listener.kill_9(drive, after=0.5)  # let it drive a little
    # No disarm: only the drives' SYNC timeout (1 s here) stops them, with EMCY 0x8100.
    listener.until(listener.sync_timeouts, 10.0)
    assert time.monotonic() - killed < 1.0 + 1.5
    p = terminated_json(plant)
    assert p["watchdog_trips"] == 2
    assert [dev["drive_state"] for dev in p["drivers"]] == [QUICK_STOP_ACTIVE] * 2
