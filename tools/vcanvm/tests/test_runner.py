"""tools/vcan-vm itself, run on the host as a user runs it: usage, options, and (slow: it boots
the VM here, where the kernel has no CAN) a command's output, status and timeout."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

VCAN_VM = Path(__file__).resolve().parents[2] / "vcan-vm"


def run_vcan_vm(*args: str, timeout: float = 600, **where: Any) -> subprocess.CompletedProcess[str]:
    """``tools/vcan-vm ARGS``, output captured; ``where``: subprocess.run's ``cwd`` and ``env``."""
    return subprocess.run([str(VCAN_VM), *args], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL, **where)


def test_vcan_vm_without_command_prints_usage_and_exits_2() -> None:
    r = run_vcan_vm(timeout=30)
    assert r.returncode == 2
    assert r.stderr.startswith("usage: vcan-vm ")
    assert r.stdout == ""


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--timeout", "soon", "true"], "--timeout wants a positive number"),
        (["--timeout=-3", "true"], "--timeout wants a positive number"),
        (["--frobnicate", "true"], "unknown option --frobnicate"),
    ],
)
def test_vcan_vm_rejects_bad_options(args: list[str], message: str) -> None:
    r = run_vcan_vm(*args, timeout=30)
    assert r.returncode == 2
    assert message in r.stderr


def test_vcan_vm_help() -> None:
    r = run_vcan_vm("--help", timeout=30)
    assert r.returncode == 0
    assert "usage: vcan-vm" in r.stdout and "--timeout" in r.stdout


@pytest.mark.slow
def test_vcan_vm_runs_command_with_vcan0_and_passes_exit_status(tmp_path: Path) -> None:
    """Boots the VM here (this kernel has no CAN); runs directly where the host has vcan0."""
    script = (
        "test -e /sys/class/net/vcan0 || exit 99; "
        'echo "cwd=$PWD probe=$HIL_PROBE"; echo "to stderr" >&2; exit 7'
    )
    env = dict(os.environ, HIL_PROBE="a b'c")
    r = run_vcan_vm("--", "sh", "-c", script, cwd=tmp_path, env=env)
    assert r.returncode == 7, r.stderr
    assert r.stdout == f"cwd={tmp_path} probe=a b'c\n"
    assert "to stderr" in r.stderr.splitlines()


@pytest.mark.slow
def test_vcan_vm_timeout_kills_a_hanging_command() -> None:
    t0 = time.monotonic()
    r = run_vcan_vm("--timeout", "4", "sleep", "600")
    assert r.returncode == 124, r.stderr
    assert "timed out after 4 s" in r.stderr
    assert time.monotonic() - t0 < 300  # build (cold cache) excluded from the 4 s, not from this
