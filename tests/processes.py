"""What the process tests share: hil as a child process, a SIGKILL at a known wall time, and
(on vcan0) a listener that only receives (the frames it decodes are up to each test's
subclass)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest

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
    """Receives on a SocketCAN channel and hands every frame to :meth:`feed`; sends nothing."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="socketcan", channel=channel)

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

    def listen(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            msg = self.bus.recv(timeout=min(left, 0.05))
            if msg is not None:
                self.feed(msg)
