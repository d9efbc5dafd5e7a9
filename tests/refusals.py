"""The shape every refusal of bad input has: the real CLI as a child process, exit status 2,
exactly one line on stderr naming the problem, and every input file byte for byte as it was."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_hil(*args: str, cwd: Path | None = None, env: dict[str, str] | None = None,
            timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True,
                          text=True, cwd=cwd or ROOT, timeout=timeout,
                          env={**os.environ, **(env or {})})


def snapshot(paths: list[Path]) -> dict[Path, bytes | str | None]:
    """The bytes of each file (the link's target for a symlink, which is also recorded)."""
    out: dict[Path, bytes | str | None] = {}
    for p in paths:
        if p.is_symlink():
            out[Path(str(p) + "@")] = os.readlink(p)
        out[p] = p.read_bytes() if p.exists() else None
    return out


def refused(args: list[str], inputs: list[Path], pattern: str, *, cwd: Path | None = None,
            env: dict[str, str] | None = None) -> str:
    """Run ``hil ARGS``; assert it refused with one stderr line matching ``pattern`` (a regular
    expression) and left every file in ``inputs`` unchanged. Returns the line."""
    before = snapshot(inputs)
    proc = run_hil(*args, cwd=cwd, env=env)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert len(lines) == 1, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    assert re.search(pattern, lines[0]), lines[0]
    assert snapshot(inputs) == before, "an input file was changed"
    return lines[0]


def naming(*words: str) -> str:
    """A pattern for :func:`refused`: a line that holds every one of ``words``, in any order."""
    return "".join(f"(?=.*{re.escape(w)})" for w in words)
