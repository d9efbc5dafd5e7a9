"""Every fault kind injected by the plant on python-can's virtual bus, and the drive's reaction.

The plant runs in a thread (as in test_bridge_virtual.py) behind its fault wrapper; the drive
runs a short rest-to-rest plan (0.3 m in 2 s, 0.3 s settle). Timeouts are generous: this
machine is loaded, and a plant thread starved for a hundred ms is not a silent driver, so the
drive runs with a feedback timeout of 0.25 s (its hold lasts as long by default).
"""

from __future__ import annotations

import contextlib
import errno
import itertools
import json
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import can
import pytest
from conftest import IN_PROCESS_DEMO

from hil import config
from hil.bridge.bus import BusSpec, open_bus
from hil.bridge.drive import Drive, DriveFault, DriveOptions
from hil.bridge.plant import Plant
from hil.bridge.plant_loop import serve
from hil.cli import main
from hil.faults.cli import with_faults
from hil.faults.inject import FaultInjector
from hil.faults.spec import configured_nodes, parse
from hil.simulate import simulate

SHORT = ["plan.duration=2", "plan.end.x=0.3", "control.settle_time=0.3"]
SET_SHORT = [arg for s in SHORT for arg in ("--set", s)]
LENIENT = 0.25
_names = itertools.count()


@dataclass
class Result:
    drive: Drive
    plant: Plant
    injector: FaultInjector | None
    elapsed: float

    @property
    def summary(self) -> dict[str, Any]:
        return self.drive.summary()

    @property
    def events(self) -> list[str]:
        return [e["text"] for e in self.summary["reactions"]["events"]]

    @property
    def plant_events(self) -> list[str]:
        return [e.text for e in self.plant.events]

    def armed(self) -> list[bool]:
        return [ew.armed for ew in self.plant.wheels]

    def trips(self) -> list[int]:
        return [ew.watchdog_trips for ew in self.plant.wheels]

    def truth_vs_estimate(self) -> float:
        t, f = self.plant.summary()["truth"], self.summary["final"]
        return math.hypot(t["x"] - f["x"], t["y"] - f["y"])


def run_faulty(
    schedule: list[dict[str, Any]],
    overrides: list[str] | tuple[str, ...] = (),
    *,
    clock: str = "plan",
    seed: int = 1,
    wrap_drive_bus: Any = None,
    settle: float = 0.3,
    **options: Any,
) -> Result:
    cfg = config.load("rest", overrides=[*SHORT, *overrides])
    plan = parse({"seed": seed, "clock": clock, "schedule": schedule}, "test",
                 configured_nodes(cfg))
    spec = BusSpec("virtual", f"test-faults-{next(_names)}", 500000)
    plant = Plant.from_config(cfg)
    bus, injector = with_faults(plan, plant, open_bus(spec))
    stop = threading.Event()
    thread = threading.Thread(target=serve, args=(bus, plant, stop), daemon=True)
    thread.start()
    try:
        dbus = open_bus(spec)
        drive_bus = wrap_drive_bus(dbus) if wrap_drive_bus is not None else dbus
        try:
            options.setdefault("feedback_timeout", LENIENT)
            options.setdefault("wait_timeout", 2.0)
            drive = Drive(cfg, drive_bus, spec, DriveOptions.from_config(cfg, **options))
            t = time.monotonic()
            with contextlib.suppress(DriveFault):
                drive.session()
            elapsed = time.monotonic() - t
        finally:
            dbus.shutdown()
        time.sleep(settle)  # the plant sees the disarm (or its watchdog trips)
    finally:
        stop.set()
        thread.join(timeout=5)
        bus.shutdown()
    return Result(drive, plant, injector, elapsed)


def assert_stopped(r: Result, node: int | None, text: str) -> None:
    d = r.drive
    assert not d.completed and d.fault is not None, "the run should have been stopped"
    assert d.fault.node_id == node, d.fault
    assert text in str(d.fault), d.fault
    # Logged as an event too, and every driver ends disarmed.
    assert any(text in e for e in r.events) or (node is None and r.summary["reactions"]["bus_lost"])
    assert r.armed() == [False, False]


def assert_completed(r: Result) -> None:
    s = r.summary
    assert s["completed"] and s["fault"] is None, s["fault"]
    assert r.armed() == [False, False]
    assert r.injector is not None and r.injector.injected >= 1
    # The plant logs each fault as an event when it starts.
    assert any(e.startswith("fault 0: ") and " at plant time " in e for e in r.plant_events)


# -- frame faults ------------------------------------------------------------------------------


def test_feedback_lost_for_good_holds_then_stops_naming_the_node() -> None:
    r = run_faulty([{"kind": "frame_loss", "start": 0.5, "direction": "feedback", "nodes": [1]}])
    assert_stopped(r, 1, "node 1 (right wheel, odrive): no feedback for")
    react = r.summary["reactions"]
    # Held the last command for the cycles up to the timeout, then zero and disarm.
    assert react["held_cycles"] >= 40
    assert r.injector is not None and r.injector.counts["frame_loss.dropped"] > 0
    assert r.trips() == [0, 0]  # the drive's disarm reached both drivers
    assert any("fault 0: frame_loss" in e for e in r.plant_events)


@pytest.mark.slow
def test_frame_loss_in_bursts_is_ridden_out() -> None:
    r = run_faulty([{"kind": "frame_loss", "start": 0.2, "duration": 1.5, "rate": 0.2,
                     "burst": 3, "direction": "feedback"}])
    assert_completed(r)
    assert r.summary["reactions"]["held_cycles"] > 5
    assert r.injector is not None and r.injector.counts["frame_loss.dropped"] > 50
    assert r.summary["end_error_m"] < 0.02 and r.truth_vs_estimate() < 5e-3


@pytest.mark.slow
def test_delayed_and_jittered_feedback_out_of_order_is_dropped() -> None:
    r = run_faulty([{"kind": "delay", "start": 0.2, "duration": 1.5, "delay": 0.01,
                     "jitter": 0.012, "direction": "feedback", "stamp": "origin"}])
    assert_completed(r)
    # Jitter beyond the 5 ms period lets frames overtake; their bus stamps give them away.
    assert r.summary["frames"]["rejected"].get("out_of_order", 0) > 0
    assert r.summary["end_error_m"] < 0.02 and r.truth_vs_estimate() < 5e-3


def test_a_delay_beyond_the_timeout_stops() -> None:
    r = run_faulty([{"kind": "delay", "start": 0.3, "delay": 0.5, "direction": "feedback"}])
    assert_stopped(r, 1, "no feedback for")
    assert "no frame from any node" in str(r.drive.fault)


@pytest.mark.slow
def test_duplicated_frames_are_harmless() -> None:
    r = run_faulty([{"kind": "duplicate", "start": 0.0, "rate": 0.5}])
    assert_completed(r)
    assert r.injector is not None and r.injector.counts["duplicate.sent"] > 100
    assert sum(r.summary["frames"]["rejected"].values()) == 0
    assert r.summary["end_error_m"] < 0.02 and r.truth_vs_estimate() < 2e-3
    assert r.trips() == [0, 0]


@pytest.mark.slow
@pytest.mark.parametrize("stamp", ["origin", "arrival"])
def test_reordered_frames(stamp: str) -> None:
    r = run_faulty([{"kind": "reorder", "start": 0.1, "rate": 0.3, "stamp": stamp,
                     "direction": "feedback"}])
    assert_completed(r)
    assert r.injector is not None and r.injector.counts["reorder.held"] > 50
    rejected = r.summary["frames"]["rejected"].get("out_of_order", 0)
    if stamp == "origin":  # older estimates after newer ones: dropped, counted
        assert rejected > 20
        assert r.truth_vs_estimate() < 3e-3
    else:  # arrival stamps cannot tell (nor can a real bus): the estimate wobbles, no more
        assert rejected == 0
        assert r.truth_vs_estimate() < 1e-2
    assert r.summary["end_error_m"] < 0.02


def test_malformed_frames_are_dropped_and_counted(capsys) -> None:
    r = run_faulty([{"kind": "malformed", "start": 0.0, "rate": 400}], settle=0.1)
    assert_completed(r)
    s = r.summary
    rej = s["frames"]["rejected"]
    for reason in ("dlc", "nonfinite", "not_feedback", "rtr"):
        assert rej.get(reason, 0) > 10, rej
    assert s["frames"]["ignored"] > 20  # other node ids, spoofing 29-bit ids
    assert s["end_error_m"] < 0.02 and r.truth_vs_estimate() < 2e-3


# -- device faults -----------------------------------------------------------------------------


def test_a_silent_node_stops_the_run() -> None:
    r = run_faulty([{"kind": "silent", "start": 0.5, "duration": 1.0, "node": 1}])
    assert_stopped(r, 1, "node 1 (right wheel, odrive): no feedback for")
    assert "no frame from any node" not in str(r.drive.fault)  # node 0 still talks
    assert r.elapsed < 0.5 + LENIENT + 1.5  # generous: a loaded machine
    assert r.trips() == [0, 0]


def test_one_drivers_error_stops_the_other() -> None:
    r = run_faulty([{"kind": "driver_error", "start": 0.5, "node": 0}])
    assert_stopped(r, 0, "node 0 (left wheel, odrive): left closed loop (state IDLE)")
    assert "DRV_FAULT" in str(r.drive.fault)
    right = r.plant.wheels[0]  # node 1: disarmed by the drive, not by its watchdog
    assert not right.armed and right.watchdog_trips == 0
    assert any("node 1 (right wheel, odrive): idle" in e for e in r.plant_events)


def test_a_persistent_driver_error_is_the_drivers() -> None:
    r = run_faulty([{"kind": "driver_error", "start": 0.3, "duration": 2.0, "node": 1,
                     "code": 0x2000}])  # MOTOR_OVER_TEMP
    assert_stopped(r, 1, "MOTOR_OVER_TEMP")


def test_a_rebooted_driver_is_not_rearmed_by_default() -> None:
    r = run_faulty([{"kind": "reboot", "start": 0.5, "node": 1}])
    assert_stopped(r, 1, "back in IDLE without an error (a reboot, or another node set it idle)"
                   ": not re-armed (bus.rearm_after_reboot is false)")
    assert any("powered on again" in e for e in r.plant_events)
    assert r.trips() == [0, 0]


@pytest.mark.slow
def test_a_rebooted_driver_is_rearmed_when_the_config_says_so() -> None:
    r = run_faulty([{"kind": "reboot", "start": 0.5, "node": 1}],
                   ["bus.rearm_after_reboot=true"])
    assert_completed(r)
    react = r.summary["reactions"]
    assert react["rearms"] == 1 and react["zero_cycles"] > 0
    assert any("re-arming (bus.rearm_after_reboot)" in e for e in r.events)
    assert any("re-armed after" in e for e in r.events)
    assert r.summary["end_error_m"] < 0.03


def test_a_reboot_that_takes_time_is_a_silent_node() -> None:
    r = run_faulty([{"kind": "reboot", "start": 0.4, "duration": 0.6, "node": 0}],
                   ["bus.rearm_after_reboot=true"])
    assert_stopped(r, 0, "no feedback for")


def test_plant_clock_faults_hit_the_presence_check() -> None:
    r = run_faulty([{"kind": "silent", "start": 0.0, "node": 0}], clock="plant",
                   wait_timeout=0.5)
    assert r.drive.fault is not None and r.drive.fault.node_id == 0
    assert "no heartbeat within 0.5 s" in str(r.drive.fault)
    assert r.drive.loop is None and r.armed() == [False, False]


# -- the bus -----------------------------------------------------------------------------------


def test_bus_off_reported_by_the_controller_stops_the_run() -> None:
    r = run_faulty([{"kind": "bus_off", "start": 0.5, "duration": 0.5}], settle=0.9)
    assert_stopped(r, None, "bus-off reported by the CAN controller")
    assert str(r.drive.fault).startswith(f"bus {r.drive.spec}: bus-off")
    assert r.summary["reactions"]["bus_off"] == 1
    # The disarm frames were lost with the bus: the drivers' watchdogs stopped them.
    assert r.trips() == [1, 1]


def test_a_bus_that_goes_quiet_stops_the_run_saying_so() -> None:
    r = run_faulty([{"kind": "bus_off", "start": 0.5, "duration": 0.6, "error_frames": False}],
                   settle=0.9)
    assert_stopped(r, 1, "no frame from any node for")
    assert r.injector is not None and r.injector.counts["bus_off.dropped"] > 50


class DyingBus(can.BusABC):
    """The drive's bus, gone after ``after`` sends (send) or receives (recv)."""

    def __init__(self, inner: can.BusABC, after: int, what: str) -> None:
        self.inner, self.after, self.what, self.n = inner, after, what, 0
        super().__init__(channel="dying")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.what == "send":
            self.n += 1
            if self.n > self.after:
                raise can.CanOperationError("Failed to transmit: Network is down",
                                            errno.ENETDOWN)
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.what == "recv":
            self.n += 1
            if self.n > self.after:
                raise can.CanOperationError("Error receiving: Network is down", errno.ENETDOWN)
        return self.inner.recv(timeout), True

    def shutdown(self) -> None:
        super().shutdown()


@pytest.mark.parametrize(("what", "after"), [("send", 300), ("recv", 900), ("recv", 3)],
                         ids=["send", "recv", "recv-before-arming"])
def test_a_bus_that_disappears_stops_the_run(what: str, after: int) -> None:
    r = run_faulty([], wrap_drive_bus=lambda b: DyingBus(b, after, what), settle=0.4)
    assert_stopped(r, None, "Network is down")
    text = str(r.drive.fault)
    assert text.startswith(f"bus {r.drive.spec}: {'send' if what == 'send' else 'receive'} "
                           "failed")
    assert "stopped; the drivers' watchdogs stop them" in text


# -- physics faults ----------------------------------------------------------------------------


@pytest.mark.slow
def test_encoder_noise_and_quantisation_are_filtered_by_the_loop() -> None:
    r = run_faulty([{"kind": "encoder_noise", "start": 0.0, "angle_sigma": 0.002,
                     "speed_sigma": 0.05, "counts_per_rev": 4096}])
    assert_completed(r)
    assert r.summary["end_error_m"] < 0.02
    # The estimate lives on noisy angles: it drifts from the truth, by millimetres.
    assert r.truth_vs_estimate() < 1e-2


@pytest.mark.slow
def test_torque_saturation_and_motor_lag_degrade_tracking_only() -> None:
    r = run_faulty([{"kind": "torque_saturation", "start": 0.0, "limit": 0.3},
                    {"kind": "motor_lag", "start": 0.0, "time_constant": 0.02}])
    assert_completed(r)
    assert r.injector is not None
    assert r.injector.counts["torque_saturation.clipped_steps"] > 100
    assert r.summary["measures"]["run"]["norm"]["rmse"] < 0.05


MISMATCH = {"mass_scale": 2.0, "inertia_scale": 2.0, "cm_offset": 0.1}
# The same truth as plant.* keys, for the offline simulator (robot.yaml: 20 kg, 0.3 kg m^2).
MISMATCH_SET = ["plant.mass=40", "plant.inertia=0.6", "plant.cm_offset=0.1"]


@pytest.mark.slow
def test_model_mismatch_for_the_whole_run_tracks_as_the_offline_simulator() -> None:
    r = run_faulty([{"kind": "model_mismatch", "start": 0.0, **MISMATCH}])
    assert_completed(r)
    sim = simulate(config.load("rest", overrides=[*SHORT, *MISMATCH_SET]))
    for span in ("plan", "run"):
        assert r.summary["measures"][span]["norm"]["rmse"] == pytest.approx(
            sim.measures[span]["norm"]["rmse"], abs=3e-3)
    # ... which is far from the nominal robot's tracking: the fault did act.
    nominal = simulate(config.load("rest", overrides=SHORT)).measures["run"]["norm"]["rmse"]
    assert sim.measures["run"]["norm"]["rmse"] > 10 * nominal


@pytest.mark.slow
def test_a_payload_picked_up_and_put_down_mid_run() -> None:
    r = run_faulty([{"kind": "model_mismatch", "start": 0.5, "duration": 1.0, **MISMATCH}])
    assert_completed(r)
    assert r.injector is not None and r.injector.injected == 1
    assert r.plant.truth.params == Plant.from_config(config.load("rest")).truth.params
    assert any("model_mismatch ends" in t for t in r.plant_events)
    rmse = r.summary["measures"]["run"]["norm"]["rmse"]
    whole = simulate(config.load("rest", overrides=[*SHORT, *MISMATCH_SET])).measures
    nominal = simulate(config.load("rest", overrides=SHORT)).measures
    assert 5 * nominal["run"]["norm"]["rmse"] < rmse < whole["run"]["norm"]["rmse"]


# -- the command line --------------------------------------------------------------------------


def test_cli_demo_with_a_silent_node_exit_3_naming_it(tmp_path, capsys) -> None:
    path = tmp_path / "silent.yaml"
    path.write_text("faults:\n  schedule:\n    - {kind: silent, start: 0.4, node: 0}\n")
    status = main(["demo", "--bus", "virtual:faults-demo", "--case", "rest", *SET_SHORT,
                   "--faults", str(path), "--json"])
    captured = capsys.readouterr()
    assert status == 3
    lines = [x for x in captured.err.splitlines() if x.startswith("hil demo: fault:")]
    assert len(lines) == 1 and lines[0].startswith(
        "hil demo: fault: node 0 (left wheel, odrive): no feedback for"), captured.err
    out = json.loads(captured.out)
    assert out["status"] == 3 and out["plant"]["faults"]["injected"] == 1
    assert out["reactions"]["held_cycles"] > 0
    assert any(e["level"] == "error" for e in out["reactions"]["events"])


@pytest.mark.slow
def test_cli_demo_json_reports_rejected_frames(tmp_path, capsys) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("faults:\n  seed: 4\n  schedule:\n    - {kind: malformed, start: 0, "
                    "rate: 300, types: [dlc, nonfinite, extended]}\n")
    status = main(["demo", "--bus", "virtual:faults-demo-2", "--case", "rest", *SET_SHORT,
                   *IN_PROCESS_DEMO, "--faults", str(path), "--json"])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    out = json.loads(captured.out)
    assert out["frames"]["rejected"]["dlc"] > 0 and out["frames"]["rejected"]["nonfinite"] > 0
    assert out["frames"]["ignored"] > 0  # the spoofing 29-bit ids
    assert "rejected frames: " in captured.err


@pytest.mark.parametrize("command", ["drive", "demo", "plant"])
def test_an_interface_that_does_not_exist_is_one_line_exit_2(command: str, capsys) -> None:
    status = main([command, "--bus", "socketcan:nosuch0", "--case", "rest"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert len(err) == 1 and err[0].startswith(
        f"hil {command}: error: cannot open CAN bus socketcan:nosuch0: "), err


# -- receive filters ---------------------------------------------------------------------------


@pytest.mark.parametrize("robot", ["config/robot.yaml", "config/robot-cia402.yaml",
                                   "config/robot-mixed.yaml"])
def test_receive_filters_let_only_the_configured_nodes_through(robot: str, monkeypatch) -> None:
    """What the kernel gets on socketcan (run_session sets the drive's filters on the bus), and
    what python-can's own matching of the same filters lets through."""
    import hil.commands.drive as drive_cmd

    cfg = config.load("rest", robot)
    buses: list[can.BusABC] = []
    calls: list[Any] = []

    def fake_open(spec: BusSpec, filters: Any = None) -> can.BusABC:
        bus = open_bus(BusSpec("virtual", f"filters-{next(_names)}", 500000))
        monkeypatch.setattr(bus, "set_filters", lambda f=None: calls.append(f))
        buses.append(bus)
        return bus

    monkeypatch.setattr(drive_cmd, "open_bus", fake_open)
    spec = BusSpec("socketcan", "can0", 500000)
    options = DriveOptions.from_config(cfg, wait_timeout=0.05)
    drive, status = drive_cmd.run_session(cfg, spec, options, threading.Event())
    assert status == 3  # nobody answers: absent, as expected
    assert calls == [drive.filters]
    # The same filters, matched by python-can on a virtual bus: only the nodes' own ids pass.
    name = f"filters-{next(_names)}"
    rx = can.Bus(interface="virtual", channel=name, can_filters=drive.filters)
    tx = can.Bus(interface="virtual", channel=name)
    try:
        ids = {w.node_id for w in drive.wheels}
        sent = []
        for arb in range(0x800):
            for ext in (False, True):
                tx.send(can.Message(arbitration_id=arb, is_extended_id=ext, data=bytes(8)))
                sent.append((arb, ext))
        got = []
        while (m := rx.recv(timeout=0.2)) is not None:
            got.append((m.arbitration_id, m.is_extended_id))
        assert got and not any(ext for _, ext in got)
        for arb, _ in got:
            host = next(candidate for candidate in drive.hosts if any(
                (arb & int(f["can_mask"])) == (int(f["can_id"]) & int(f["can_mask"]))
                for f in candidate.rx_filters()))
            assert host.node_id in ids
        # Every frame the hosts decode is among those let through.
        for host in drive.hosts:
            for f in host.rx_filters():
                assert (int(f["can_id"]), False) in got
    finally:
        rx.shutdown()
        tx.shutdown()
