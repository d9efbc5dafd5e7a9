"""A SIGINT/SIGTERM while ``hil`` is still starting ends it with one line and 130/143.

The signal is sent by the process itself at a chosen import (a hook on ``sys.meta_path``), so
the moment is exact whatever the machine's load: while the command line itself loads
(``argparse``, imported by ``hil.cli`` after its handlers) and while ``main`` loads the
commands (``numpy``). Before ``hil.cli`` runs at all (the interpreter and its ``site`` still
starting, some 30 ms, more on a loaded machine) a signal meets Python's own defaults.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Runs ``python -m hil.cli ARGS`` with SIG sent to itself when MODULE is first imported.
CHILD = """
import os, runpy, signal, sys
module, signum = sys.argv[1], int(sys.argv[2])

class SignalAtImport:
    def find_spec(self, name, path=None, target=None):
        if name == module:
            sys.meta_path.remove(self)
            os.kill(os.getpid(), signum)
        return None

assert module not in sys.modules
sys.meta_path.insert(0, SignalAtImport())
sys.argv = ["hil", *sys.argv[3:]]
runpy.run_module("hil.cli", run_name="__main__", alter_sys=True)
"""

COMMANDS = {
    "sim": ["sim", "--case", "case1"],
    "demo": ["demo", "--case", "case1", "--bus", "virtual:startup-signal"],
    "plant": ["plant", "--bus", "virtual:startup-signal"],
    "drive": ["drive", "--bus", "virtual:startup-signal"],
}


def assert_one_line(status: int, err: str, sig: signal.Signals) -> None:
    assert status == 128 + sig, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f"interrupted ({sig.name})" in lines[0], err


@pytest.mark.parametrize("command", sorted(COMMANDS))
@pytest.mark.parametrize("module", ["argparse", "numpy"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_hil_loads_ends_in_one_line(command: str, module: str,
                                                   sig: signal.Signals) -> None:
    proc = subprocess.run([sys.executable, "-c", CHILD, module,
                           str(int(sig)), *COMMANDS[command]],
                          capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert_one_line(proc.returncode, proc.stderr, sig)
