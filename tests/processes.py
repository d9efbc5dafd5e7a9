"""What the process tests share: hil as a child process, a SIGKILL at a known wall time, the
``--json`` of a drive and its plant; on vcan0, a listener that only receives (the frames it
decodes are up to each test's subclass) and ends the processes a test started."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import pytest

if TYPE_CHECKING:
    from typing import Self  # Python 3.11; only read by type checkers here

ROOT = Path(__file__).resolve().parents[1]


def hil(*args: str, fifo: int | None = None) -> subprocess.Popen[str]:
    """A hil process; ``fifo`` runs it at that SCHED_FIFO priority (root in the VM)."""
    prefix = ["chrt", "-f", str(fifo)] if fifo is not None and shutil.which("chrt") else []
    return subprocess.Popen(
        [*prefix, sys.executable, "-m", "hil.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )


def kill_9_after(proc: subprocess.Popen[str], seconds: float, reap_timeout: float = 30) -> float:
    """SIGKILL ``proc`` ``seconds`` from now, checked to be what ended it; its wall time."""
    time.sleep(seconds)
    kill_time = time.time()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=reap_timeout)
    assert proc.returncode == -signal.SIGKILL
    return kill_time


def sets(overrides: list[str]) -> list[str]:
    return [a for o in overrides for a in ("--set", o)]


class BusListener:
    """Receives on a SocketCAN channel and hands every frame to :meth:`feed`; sends nothing.

    As a context manager it also ends the processes a test puts in :attr:`procs`: at the end
    each one still running is killed, all are reaped and the bus is shut down."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="socketcan", channel=channel)
        self.procs: list[subprocess.Popen[str]] = []

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
            p.communicate(timeout=30)
        self.bus.shutdown()

    def feed(self, msg: can.Message) -> None:
        raise NotImplementedError

    def until(
        self,
        what: Callable[[], bool],
        timeout: float,
        alive: subprocess.Popen[str] | None = None,
    ) -> float:
        """Seconds until ``what()`` held; fails the test after ``timeout``, or as soon as the
        process ``alive`` has ended (with its stderr)."""
        start = time.monotonic()
        while not what():
            left = timeout - (time.monotonic() - start)
            if alive is not None and alive.poll() is not None:
                pytest.fail(f"ended with {alive.returncode}: {alive.communicate()[1]}")
            assert left > 0, f"timed out waiting for {what.__name__}"
            msg = self.bus.recv(timeout=min(left, 0.05))
            if msg is not None:
                self.feed(msg)
        return time.monotonic() - start

    def kill_9(self, proc: subprocess.Popen[str], after: float) -> float:
        """Listens ``after`` seconds (``proc`` at work), then SIGKILLs ``proc``; the monotonic
        time it had ended by."""
        self.listen(after)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        return time.monotonic()

    def listen(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            msg = self.bus.recv(timeout=min(left, 0.05))
            if msg is not None:
                self.feed(msg)


def drive_and_plant_results(drive: subprocess.Popen[str], plant: subprocess.Popen[str],
                            timeout: float) -> tuple[dict[str, Any], dict[str, Any]]:
    """The ``--json`` of a drive that ends by itself within ``timeout``, then of its plant
    ended by SIGTERM; both must exit 0 and the drive must have completed without a fault
    within 2 cm of its end."""
    out, err = drive.communicate(timeout=timeout)
    assert drive.returncode == 0, err
    d = json.loads(out)
    assert d["completed"] and d["fault"] is None
    assert d["end_error_m"] < 0.02
    return d, terminated_json(plant, status=0)


def terminated_json(plant: subprocess.Popen[str], status: int | None = None) -> dict[str, Any]:
    """The ``--json`` of a plant ended by SIGTERM (its exit status checked when given)."""
    plant.send_signal(signal.SIGTERM)
    out, err = plant.communicate(timeout=60)
    if status is not None:
        assert plant.returncode == status, err
    return json.loads(out)
