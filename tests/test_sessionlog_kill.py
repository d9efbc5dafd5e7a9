"""A logging process killed with SIGKILL: what is left is readable, loses at most about a
second, and ``hil repair`` makes it a valid MCAP file; repair never loses the original."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from processes import kill_9_after

from hil.sessionlog import LogFileError, load, repair

# Frames and states at the 5 ms loop's rate until killed, as a drive process logs them.
WRITER = r"""
import sys, time
import can
from hil.sessionlog import SessionLog

log = SessionLog(sys.argv[1], {"config": {"plan": {"t0": 0.0, "duration": 60.0}}})
rx = can.Message(arbitration_id=0x009, data=bytes(8), is_extended_id=False)
tx = can.Message(arbitration_id=0x00E, data=bytes(4), is_extended_id=False)
start = time.monotonic()
print("logging", flush=True)
k = 0
while True:
    t = time.monotonic() - start
    rx.timestamp = time.time()
    log.log_frame(rx, "rx")
    log.log_frame(tx, "tx")
    log.log_reference(t, [0.1 * t, 0.1, 0, 0, 0, 0, 0, 0])
    log.log_state(t, 0.1 * t, 0.0, 0.0, 0.1, 0.0)
    log.log_loop(t, 1e-5, 1e-4, False)
    k += 1
    time.sleep(max(0.0, start + 0.005 * k - time.monotonic()))
"""


@pytest.fixture(scope="module")
def killed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, float]:
    """A log whose writer was killed after ~3 s; the wall time of the kill."""
    path = tmp_path_factory.mktemp("killed") / "run.mcap"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "logging"
    return path, kill_9_after(proc, 3.0, reap_timeout=10)


def hil(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True,
                          text=True, timeout=120)


def test_killed_log_is_refused_by_the_seeking_reader_but_reported(
        killed: tuple[Path, float]) -> None:
    path, kill_time = killed
    with open(path, "rb") as f, pytest.raises(Exception):  # noqa: B017 (whatever mcap raises)
        make_reader(f).get_summary()
    proc = hil("report", str(path), "--json")
    assert proc.returncode == 0, proc.stderr
    assert "truncated" in proc.stderr and str(path) in proc.stderr
    rep = json.loads(proc.stdout)
    assert rep["log"]["complete"] is False and rep["log"]["truncated"] is True
    assert rep["loop"]["cycles"] > 300  # most of the ~600 cycles before the kill


def test_kill_loses_at_most_about_a_second(killed: tuple[Path, float]) -> None:
    path, kill_time = killed
    session = load(path)
    last_frame = max(f.timestamp for f in session.frames)
    epoch = session.epoch_ns
    assert epoch is not None
    last_state = epoch * 1e-9 + float(session.state["t"][-1])
    loss_frames, loss_states = kill_time - last_frame, kill_time - last_state
    print(f"lost before SIGKILL: frames {loss_frames:.3f} s, states {loss_states:.3f} s")
    # The writer flushes every 0.5 s: at most that plus one poll and the scheduling noise.
    assert 0 <= loss_frames < 1.0
    assert 0 <= loss_states < 1.0


def test_repair_makes_a_valid_file(killed: tuple[Path, float], tmp_path: Path) -> None:
    src, _ = killed
    before = load(src)
    original = src.read_bytes()
    out = tmp_path / "repaired.mcap"
    proc = hil("repair", str(src), str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    assert src.read_bytes() == original  # repair to OUT leaves IN alone
    res = json.loads(proc.stdout)
    assert res["rewritten"] is True and res["was_complete"] is False
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == sum(before.topics.values())
        assert len(summary.chunk_indexes) >= 1
        assert {m.name for m in reader.iter_metadata()} >= {"config", "versions", "session"}
        assert sum(1 for _ in reader.iter_messages()) == res["messages"]
    after = load(out)
    assert after.status.complete and after.topics == before.topics
    assert after.frames == before.frames

    # In place (the default): through a temp file and a rename, then nothing left to do.
    copy = tmp_path / "inplace.mcap"
    copy.write_bytes(original)
    assert hil("repair", str(copy)).returncode == 0
    assert load(copy).status.complete
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    again = hil("repair", str(copy))
    assert again.returncode == 0 and "already complete" in again.stderr


def test_repair_failure_keeps_the_original(killed: tuple[Path, float], tmp_path: Path,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    src, _ = killed
    copy = tmp_path / "run.mcap"
    copy.write_bytes(src.read_bytes())
    original = copy.read_bytes()

    def broken_check(tmp: str, out: str) -> None:
        raise LogFileError(f"{out}: simulated failure")

    # The package exports the function under the module's name: fetch the module itself.
    repair_module = importlib.import_module("hil.sessionlog.repair")
    monkeypatch.setattr(repair_module, "_check", broken_check)
    with pytest.raises(LogFileError):
        repair(copy)
    assert copy.read_bytes() == original
    assert [p.name for p in tmp_path.iterdir()] == ["run.mcap"]  # no temp file left

    proc = hil("repair", str(copy), str(tmp_path / "no" / "such" / "dir" / "out.mcap"))
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "out.mcap" in proc.stderr
    assert copy.read_bytes() == original
