"""Ctrl-C on a moving robot: real processes, real signals, the plant on a virtual bus.

The first SIGINT (or SIGTERM) while driving is a controlled stop: a stop from the current
reference within ``limits.stop_decel``, tracked until the robot is at rest, then the drivers
are disarmed; exit 130 (143 for SIGTERM). A second SIGINT disarms at once. A signal before the
loop starts ends the process with one line and the same status, never a traceback.

``hil demo`` runs its plant in a thread; ``hil drive`` runs beside one through
``tests/drive_beside_plant.py`` (the drive's own command line, in a process of its own).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hil import config
from hil.bridge.cycle import STOP_SETTLE_MIN_S
from hil.sessionlog import LogReader

ROOT = Path(__file__).resolve().parents[1]
# The plant thread shares this (busy, two-CPU) machine with the loop: the timeout a user of the
# in-process demo on a loaded machine would choose, given explicitly.
SETS = ["--set", "bus.feedback_timeout=0.25", "--set", "control.settle_time=0.5"]
MOVING_AFTER_S = 3.0  # into case1's parallel parking: about 0.14 m/s
_names = itertools.count()


class Run:
    """A hil process whose stderr is read as it comes (to know when its loop runs)."""

    def __init__(self, argv: list[str], marker: str) -> None:
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, cwd=ROOT)
        self.lines: list[str] = []
        self.out: list[str] = []
        self.marked = threading.Event()
        self._marker = marker
        self._readers = [threading.Thread(target=self._read_err, daemon=True),
                         threading.Thread(target=self._read_out, daemon=True)]
        for reader in self._readers:
            reader.start()

    def _read_err(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line)
            if self._marker in line:
                self.marked.set()

    def _read_out(self) -> None:
        assert self.proc.stdout is not None
        self.out.append(self.proc.stdout.read())

    def signal_when_moving(self, *signals: signal.Signals, gap: float = 0.1) -> None:
        assert self.marked.wait(60.0), "".join(self.lines)
        time.sleep(MOVING_AFTER_S)
        for i, sig in enumerate(signals):
            if i:
                time.sleep(gap)
            self.proc.send_signal(sig)

    def interrupted(self, *signals: signal.Signals, gap: float = 0.1) -> tuple[int, str, str]:
        """:meth:`signal_when_moving`, then :meth:`finish`."""
        self.signal_when_moving(*signals, gap=gap)
        return self.finish()

    def finish(self, timeout: float = 60.0) -> tuple[int, str, str]:
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            pytest.fail("did not end: " + "".join(self.lines))
        for reader in self._readers:
            reader.join(timeout=5.0)
        return self.proc.returncode, "".join(self.out), "".join(self.lines)


def demo(tmp_path: Path, *extra: str) -> Run:
    channel = f"stop-{os.getpid()}-{next(_names)}"
    argv = [sys.executable, "-m", "hil.cli", "demo", "--case", "case1", "--bus",
            f"virtual:{channel}", *SETS, "--json", "--log", str(tmp_path / "run.mcap"), *extra]
    return Run(argv, "demo: plant in a thread")


def drive(tmp_path: Path) -> Run:
    channel = f"stop-{os.getpid()}-{next(_names)}"
    argv = [sys.executable, str(ROOT / "tests" / "drive_beside_plant.py"),
            str(tmp_path / "plant.json"), channel, "case1", *SETS, "--json"]
    return Run(argv, "5 ms loop")


def events(path: Path) -> list[str]:
    return [obj["message"] for topic, _, obj in LogReader(path).messages() if topic == "/events"]


def references(path: Path) -> list[dict[str, float]]:
    return [obj for topic, _, obj in LogReader(path).messages() if topic == "/reference"]


def assert_at_rest_when_disarmed(truth: dict[str, float]) -> None:
    """The stop's own criterion (2 mm/s, 0.01 rad/s, on the estimate) with the odometry's
    small difference from the truth."""
    assert abs(truth["v"]) < 3e-3 and abs(truth["w"]) < 1.5e-2, truth


@pytest.mark.slow
def test_sigint_on_a_moving_demo_stops_it_at_rest_then_disarms(tmp_path: Path) -> None:
    status, out, err = demo(tmp_path).interrupted(signal.SIGINT)
    assert status == 130, err
    assert "Traceback" not in err
    assert "stop (SIGINT): from" in err and "interrupted (SIGINT: controlled stop, at rest" in err
    result = json.loads(out)
    stop = result["stop"]
    assert stop["why"] == "SIGINT" and stop["outcome"] == "at rest"
    assert stop["from_speed_mps"] > 0.05  # it was moving
    assert stop["took_s"] <= stop["stop_duration_s"] + STOP_SETTLE_MIN_S + 0.1
    # The truth is at rest at the moment the drivers went idle (the plant saw the disarm).
    released = result["plant"]["truth_at_release"]
    assert released is not None
    assert_at_rest_when_disarmed(released)
    assert result["plant"]["watchdog_trips"] == 0
    # The log: the stop's events before the disarm, its reference within the deceleration limit.
    log = tmp_path / "run.mcap"
    texts = events(log)
    i_stop = next(i for i, t in enumerate(texts) if t.startswith("stop (SIGINT) at t ="))
    i_rest = next(i for i, t in enumerate(texts) if t.startswith("stop: at rest"))
    i_disarm = next(i for i, t in enumerate(texts) if t.startswith("disarmed:"))
    assert i_stop < i_rest < i_disarm
    decel = config.load("case1")["limits"]["stop_decel"]
    stopping = [r for r in references(log) if r["t"] >= stop["t_s"] - 1e-9]
    acc = [math.hypot(r["x2"], r["y2"]) for r in stopping]
    assert len(stopping) > 10 and max(acc) <= max(decel, acc[0]) * (1 + 1e-6)
    last = stopping[-1]
    assert math.hypot(last["x1"], last["y1"]) < 1e-9  # the reference at rest, the robot too


@pytest.mark.slow
def test_a_second_sigint_disarms_at_once(tmp_path: Path) -> None:
    status, out, err = demo(tmp_path).interrupted(signal.SIGINT, signal.SIGINT, gap=0.1)
    assert status == 130 and "Traceback" not in err
    result = json.loads(out)
    assert result["stop"]["outcome"] == "disarmed at once"
    assert "second signal: disarming at once" in err
    assert result["stop"]["took_s"] < result["stop"]["stop_duration_s"]
    # Disarmed in the middle of the stop: the robot still rolled when the drivers let go.
    released = result["plant"]["truth_at_release"]
    assert released is not None and abs(released["v"]) > 0.02


@pytest.mark.slow
def test_sigterm_is_the_same_stop_with_status_143(tmp_path: Path) -> None:
    status, out, err = demo(tmp_path).interrupted(signal.SIGTERM)
    assert status == 143, err
    result = json.loads(out)
    assert result["stop"]["why"] == "SIGTERM" and result["stop"]["outcome"] == "at rest"
    assert_at_rest_when_disarmed(result["plant"]["truth_at_release"])


@pytest.mark.slow
def test_hil_drive_stops_the_same_way(tmp_path: Path) -> None:
    status, out, err = drive(tmp_path).interrupted(signal.SIGINT)
    assert status == 130, err
    assert "hil drive: interrupted (SIGINT: controlled stop, at rest" in err
    assert json.loads(out)["stop"]["outcome"] == "at rest"
    plant = json.loads((tmp_path / "plant.json").read_text())
    assert_at_rest_when_disarmed(plant["truth_at_release"])


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("delay", [0.3, 0.6])
def test_a_signal_before_the_loop_ends_cleanly(tmp_path: Path, sig: signal.Signals,
                                              delay: float) -> None:
    channel = f"early-{os.getpid()}-{next(_names)}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "demo", "--case", "case1", "--bus",
         f"virtual:{channel}", *SETS], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, cwd=ROOT)
    time.sleep(delay)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    # Before the loop the interruption is the last line; once it runs, the summary follows it.
    assert any(f"interrupted ({sig.name}" in line for line in err.splitlines()), err
