"""Session logs of bus runs, and ``hil replay``.

``hil demo --log`` on the in-process virtual bus (plant in a thread, the generous timeouts of
tests/test_bridge_virtual.py: the feedback timeout the demo uses in process and a plant
watchdog of 0.3 s, because this machine is loaded) writes the controller's and the plant's logs;
mcap's own seeking reader reads both, every message validates against its channel's JSON schema,
the frames logged are the frames the run counted, and ``hil report`` measures the run against the
estimate and against the truth. ``hil replay`` puts the logged frames back: the same ids and data
in the same order, then the final stop, with inter-frame gaps within 2 ms at p99 of the original
ones on the host (10 ms where SCHED_FIFO is not permitted). Replay refuses bad files and bad
command frames. A ``hil plant --log`` process killed with SIGKILL leaves a file that report reads
and repair makes whole, having lost under a second.
"""

from __future__ import annotations

import io
import itertools
import json
import math
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from conftest import IN_PROCESS_DEMO
from mcap.reader import make_reader
from mcap_checks import damaged, validate_all
from processes import kill_9_after

from hil import config
from hil.cli import main
from hil.config import public
from hil.sessionlog import SessionLog, load
from hil.sessionlog.analysis import summarize

CASE = ["--case", "rest", "--set", "control.settle_time=0.5", "--set", "plant.watchdog_timeout=0.3"]
_names = itertools.count()


def _channel() -> str:
    return f"test-logs-{os.getpid()}-{next(_names)}"


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict[str, Any]]:
    """One ``hil demo --log PREFIX --json`` run: the two logs and the demo's JSON."""
    prefix = tmp_path_factory.mktemp("demo") / "run"
    out = io.StringIO()
    sys_stdout = sys.stdout
    sys.stdout = out
    try:
        status = main(["demo", *CASE, *IN_PROCESS_DEMO, "--bus", f"virtual:{_channel()}",
                       "--log", str(prefix), "--json"])
    finally:
        sys.stdout = sys_stdout
    result = json.loads(out.getvalue())
    assert status == 0, result.get("fault")
    return prefix.with_suffix(".mcap"), Path(f"{prefix}.plant.mcap"), result


@pytest.mark.slow
def test_demo_log_writes_both_files_valid_against_their_schemas(demo) -> None:
    drive_path, plant_path, result = demo
    assert result["demo"]["logs"] == {"drive": str(drive_path), "plant": str(plant_path)}
    drive = validate_all(drive_path)
    plant = validate_all(plant_path)
    assert set(drive) == {"/can/rx", "/can/tx", "/reference", "/state/estimate", "/command",
                          "/loop", "/events", "/tf", "/scene"}
    assert set(plant) == {"/can/rx", "/can/tx", "/plant/truth", "/tf", "/events"}
    # Every frame the drive counted is in its log, in its direction, and the plant's mirror.
    fr = result["frames"]
    assert drive["/can/tx"] == fr["sent"] and drive["/can/rx"] == fr["received"]
    assert plant["/can/rx"] == result["plant"]["frames_in"]
    assert plant["/can/tx"] == result["plant"]["frames_out"]
    # One reference, state and command per plan cycle; one timing record per loop cycle.
    assert drive["/reference"] == drive["/state/estimate"] == drive["/command"] == result["samples"]
    assert drive["/loop"] == result["loop"]["cycles"]
    assert drive["/scene"] == 1

    s = load(drive_path)
    assert {"config", "versions", "session", "clock", "run", "results"} <= set(s.metadata)
    assert s.metadata["run"]["command"] == "hil demo"
    assert s.metadata["results"]["status"] == 0
    texts = [e.text for e in s.events]
    assert any(t.startswith("arming") for t in texts) and any("armed in" in t for t in texts)
    assert any(t.startswith("disarmed") for t in texts)
    assert any(t.startswith("run complete") for t in texts)
    # Run time t0 is the first plan cycle: the arming before it is negative run time.
    assert s.loop["t"][0] < 0.0 <= s.state["t"][0] < 1e-9
    assert np.all(np.diff(s.state["t"]) > 0)
    # Commands in motor units through the gear and the mirrored left mount.
    cfg = config.load("rest")
    g, d = cfg["wheels"]["left"]["gear_ratio"], cfg["wheels"]["left"]["direction"]
    np.testing.assert_allclose(s.command["motor_left"], d * s.command["left"] / g)
    assert s.command_unit == "N m" and s.motor_unit == "N m"
    # Frames carry the bus's wall-clock timestamps, around the run's wall time.
    epoch = s.epoch_ns
    assert epoch is not None
    stamps = np.array([f.timestamp for f in s.frames])
    assert abs(stamps.min() - epoch * 1e-9) < 5.0 and abs(stamps.max() - epoch * 1e-9) < 30.0


@pytest.mark.slow
def test_report_measures_against_estimate_and_truth(demo) -> None:
    drive_path, plant_path, result = demo
    rep = summarize(load(drive_path), load(plant_path))
    est, truth = rep["measures"]["estimate"], rep["measures"]["truth"]
    for m in (est, truth):
        assert m is not None and {"plan", "run"} <= set(m)
        assert m["run"]["norm"]["rmse"] < 0.02
    # The estimate's measures are the drive's own (the same samples, the same reference).
    for out in ("x", "y", "norm"):
        assert est["plan"][out]["rmse"] == pytest.approx(
            result["measures"]["plan"][out]["rmse"], abs=1e-9)
    # The truth on the drive's clock: the odometry follows it (no slip) to well under a mm.
    assert abs(truth["run"]["norm"]["rmse"] - est["run"]["norm"]["rmse"]) < 2e-3
    assert rep["loop"]["cycles"] == result["loop"]["cycles"]
    assert rep["frames"]["by_direction"]["tx"]["count"] == result["frames"]["sent"]
    assert 0.0 < rep["frames"]["bus_load"]["load"] < 0.5
    assert rep["truth_events"]["count"] >= 3  # serving, two drivers in closed loop, stopped
    assert any("closed loop" in e["text"] for e in rep["truth_events"]["events"])

    # The command line says the same.
    out = io.StringIO()
    sys_stdout, sys.stdout = sys.stdout, out
    try:
        assert main(["report", str(drive_path), str(plant_path), "--json"]) == 0
    finally:
        sys.stdout = sys_stdout
    cli = json.loads(out.getvalue())
    assert cli["measures"]["truth"]["run"]["norm"]["rmse"] == pytest.approx(
        truth["run"]["norm"]["rmse"])


def _listen(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel)


def _drain(bus: can.BusABC) -> list[can.Message]:
    got = []
    msg = bus.recv(timeout=0.0)
    while msg is not None:
        got.append(msg)
        msg = bus.recv(timeout=0.0)
    return got


def _replay(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, dict[str, Any], str]:
    capsys.readouterr()
    status = main(["replay", *args, "--json"])
    out = capsys.readouterr()
    return status, json.loads(out.out) if out.out.strip() else {}, out.err


STOP_IDS = [0x02E, 0x02D, 0x027, 0x00E, 0x00D, 0x007]  # ODrive disarm: nodes 1 then 0


class _MonotonicTime:
    """``time`` for python-can's virtual bus, whose send stamps frames with time.time(): a wall
    clock being slewed (an NTP daemon corrects tens of ms at up to 8 %) would move the stamps
    of the replay under test, whose deadlines are on CLOCK_MONOTONIC."""

    def __getattr__(self, name: str) -> Any:
        return getattr(time, name)

    @staticmethod
    def time() -> float:
        return time.monotonic()


@pytest.mark.slow
def test_replay_reproduces_the_frames_and_their_timing(demo, capsys, monkeypatch) -> None:
    import can.interfaces.virtual

    drive_path, _, _ = demo
    logged = sorted((f for f in load(drive_path).frames if f.direction == "tx"),
                    key=lambda f: f.timestamp)
    monkeypatch.setattr(can.interfaces.virtual, "time", _MonotonicTime())
    channel = _channel()
    listener = _listen(channel)
    try:
        status, rep, err = _replay(capsys, str(drive_path), "--bus", f"virtual:{channel}",
                                   "--rt-priority", "10")
        got = _drain(listener)
    finally:
        listener.shutdown()
    assert status == 0, err
    n = len(logged)
    assert rep["sent"] == n and rep["checks"]["refused"]["nonfinite"] == 0
    assert [(m.arbitration_id, bytes(m.data)) for m in got[:n]] == [
        (f.arbitration_id, f.data) for f in logged]
    assert [m.arbitration_id for m in got[n:]] == STOP_IDS  # the final stop
    # Timing: the gaps between frames as logged and as replayed (the virtual bus stamps each
    # frame with the time of its send, here on the monotonic clock).
    error = np.abs(np.diff([m.timestamp for m in got[:n]]) - np.diff([f.timestamp
                                                                       for f in logged]))
    p99 = float(np.percentile(error, 99))
    tolerance = 2e-3 if not rep["realtime_warnings"] else 10e-3
    print(f"replay gap error p50 {np.median(error) * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us, max "
          f"{error.max() * 1e6:.0f} us; lateness {rep['timing']}")
    assert p99 < tolerance
    span = (got[n - 1].timestamp - got[0].timestamp) - (logged[-1].timestamp - logged[0].timestamp)
    assert abs(span) < tolerance  # absolute deadlines: no drift over the run


def test_replay_at_double_speed_and_dry_run(tmp_path: Path, capsys) -> None:
    path = tmp_path / "cmds.mcap"
    _frames_log(path, [(0.01 * k, 0x02E, struct.pack("<f", 0.1)) for k in range(50)])
    channel = _channel()
    listener = _listen(channel)
    try:
        status, rep, _ = _replay(capsys, str(path), "--bus", f"virtual:{channel}", "--dry-run")
        assert status == 0 and rep["dry_run"] and rep["replayable"] == 50
        assert _drain(listener) == []  # nothing sent, not even a stop
        t = time.monotonic()
        status, rep, _ = _replay(capsys, str(path), "--bus", f"virtual:{channel}",
                                 "--speed", "2")
        elapsed = time.monotonic() - t
        got = _drain(listener)
    finally:
        listener.shutdown()
    assert status == 0 and rep["sent"] == 50
    assert len(got) == 50 + len(STOP_IDS)
    span = got[49].timestamp - got[0].timestamp
    assert span == pytest.approx(0.49 / 2, abs=0.03) and elapsed < 2.0


def _frames_log(path: Path, frames: list[tuple[float, int, bytes]],
                case: str = "rest", robot: str | None = None) -> None:
    """A log of sent frames (t [s after now], id, data) with a configuration."""
    cfg = public(config.load(case, robot))
    now = time.time()
    with SessionLog(path, {"config": cfg}, threaded=False) as log:
        for t, aid, data in frames:
            log.log_frame(can.Message(arbitration_id=aid, data=data, is_extended_id=False),
                          "tx", now + t)


def test_replay_drops_and_counts_bad_command_frames(tmp_path: Path, capsys) -> None:
    """ODrive node 1 (the right wheel, torque limit 6 N m): NaN, inf, beyond the limit, a short
    payload, a non-finite velocity; node 9 is no configured wheel, its NaN is refused too."""
    f32 = struct.Struct("<f").pack
    good = [(0.0, 0x02E, f32(1.0)), (0.002, 0x00E, f32(-5.9)), (0.004, 0x02D, bytes(8))]
    bad = [
        (0.001, 0x02E, f32(math.nan)),
        (0.003, 0x02E, f32(math.inf)),
        (0.005, 0x00E, f32(-6.5)),
        (0.006, 0x02E, b"\x00\x00"),
        (0.007, 0x02D, struct.pack("<ff", math.nan, 0.0)),
        (0.008, 0x12E, f32(math.nan)),  # node 9
    ]
    path = tmp_path / "bad.mcap"
    _frames_log(path, good + bad)
    channel = _channel()
    listener = _listen(channel)
    try:
        status, rep, err = _replay(capsys, str(path), "--bus", f"virtual:{channel}")
        got = _drain(listener)
    finally:
        listener.shutdown()
    assert status == 0, err
    assert rep["checks"]["refused"] == {"nonfinite": 4, "over_limit": 1, "length": 1,
                                        "error_frame": 0}
    assert rep["sent"] == 3 and "6 refused" in err
    assert [(m.arbitration_id, bytes(m.data)) for m in got[:3]] == [(a, d) for _, a, d in good]
    for m in got:
        if m.arbitration_id & 0x1F == 0x0E:
            assert math.isfinite(struct.unpack_from("<f", m.data)[0])
    assert [m.arbitration_id for m in got[3:]] == STOP_IDS


def test_replay_checks_cia402_targets(tmp_path: Path, capsys) -> None:
    """CiA 402 node 2 (rated 5 N m; limit 6 N m = 1200 per mille): RPDO1 beyond the limit and of
    the wrong length are refused; the final stop is the 402 disarm."""
    robot = str(Path(config.__file__).resolve().parents[1] / "config" / "robot-cia402.yaml")
    rpdo = struct.Struct("<Hh").pack
    path = tmp_path / "cia.mcap"
    _frames_log(path, [(0.000, 0x202, rpdo(0x0F, 1000)), (0.001, 0x202, rpdo(0x0F, 1300)),
                       (0.002, 0x202, b"\x0f\x00\x01"), (0.003, 0x080, b"")], robot=robot)
    status, rep, _ = _replay(capsys, str(path), "--dry-run")
    assert status == 0
    assert rep["checks"]["refused"]["over_limit"] == 1 and rep["checks"]["refused"]["length"] == 1
    assert rep["replayable"] == 2 and rep["checks"]["checked"]["cia402 rpdo1"] == 3
    assert {d["driver"] for d in rep["drivers"]} == {"cia402"}


def _good_log(tmp_path: Path) -> bytes:
    path = tmp_path / "good.mcap"
    with SessionLog(path, {"config": public(config.load("rest"))}, threaded=False,
                    chunk_size=8 * 1024) as log:
        for k in range(2000):
            log.log_frame(can.Message(timestamp=1.7e9 + k * 0.005, arbitration_id=0x2E,
                                      data=struct.pack("<f", 0.5), is_extended_id=False), "tx")
    return path.read_bytes()


@pytest.mark.parametrize("kind", ["text", "empty", "truncated", "corrupt", "missing",
                                  "header only", "directory"])
def test_replay_refuses_bad_files_in_one_line(tmp_path: Path, capsys, kind: str) -> None:
    data = _good_log(tmp_path)
    path = tmp_path / f"{kind}.mcap"
    if kind == "text":
        path.write_text("not an mcap file\n")
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncated":
        path.write_bytes(data[: len(data) * 2 // 3])
    elif kind == "corrupt":
        path.write_bytes(damaged(data, data.index(b"zstd") + 100))
    elif kind == "header only":
        path.write_bytes(data[:100])
    elif kind == "directory":
        path.mkdir()
    channel = _channel()
    listener = _listen(channel)
    try:
        capsys.readouterr()
        status = main(["replay", str(path), "--bus", f"virtual:{channel}"])
        err = capsys.readouterr().err
        got = _drain(listener)
    finally:
        listener.shutdown()
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hil replay: error: ") and str(path) in lines[0]
    assert got == []  # nothing reached the bus
    if kind == "truncated":
        assert "hil repair" in lines[0]


@pytest.mark.vcan
def test_replay_onto_vcan0_is_received_in_order(tmp_path: Path, capsys, vcan_channel) -> None:
    """A logged tx stream (100 ODrive torque commands, 5 ms apart) replayed onto vcan0 and read
    by a python-can socketcan listener: every frame in order, then the final stop. Timing in
    the VM (Python ~16x slower, millisecond scheduling noise): the replay's span within 50 ms
    of the logged 0.495 s."""
    frames = [(0.005 * k, 0x02E if k % 2 else 0x00E, struct.pack("<f", 0.01 * k))
              for k in range(100)]
    path = tmp_path / "tx.mcap"
    _frames_log(path, frames)
    listener = can.Bus(interface="socketcan", channel=vcan_channel)
    got: list[can.Message] = []
    done = threading.Event()

    def receive() -> None:
        while not done.is_set() or len(got) < len(frames) + len(STOP_IDS):
            msg = listener.recv(timeout=0.5)
            if msg is None:
                if done.is_set():
                    return
                continue
            got.append(msg)

    thread = threading.Thread(target=receive, daemon=True)
    thread.start()
    try:
        status, rep, err = _replay(capsys, str(path), "--bus", f"socketcan:{vcan_channel}")
    finally:
        done.set()
        thread.join(timeout=10)
        listener.shutdown()
    assert status == 0, err
    assert [(m.arbitration_id, bytes(m.data)) for m in got[:100]] == [(a, d) for _, a, d in
                                                                     frames]
    assert [m.arbitration_id for m in got[100:]] == STOP_IDS
    span = got[99].timestamp - got[0].timestamp
    print(f"vcan replay span {span:.4f} s (logged 0.495 s), lateness {rep['timing']}")
    assert abs(span - 0.495) < 0.05


@pytest.fixture(scope="module")
def killed_plant(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, float]]:
    """A ``hil plant --log`` process (a real subprocess) killed with SIGKILL while serving."""
    path = tmp_path_factory.mktemp("killed-plant") / "plant.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "plant", "--bus", f"virtual:{_channel()}", "--case",
         "rest", "--quiet", "--log", str(path)],
        stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    line = proc.stderr.readline()  # printed just before it starts serving
    assert line.startswith("plant on "), line
    yield path, kill_9_after(proc, 3.0)


def test_sigkill_of_a_logging_plant_leaves_a_readable_repairable_file(
        killed_plant: tuple[Path, float], tmp_path: Path, capsys) -> None:
    path, kill_time = killed_plant
    capsys.readouterr()
    assert main(["report", str(path), "--json"]) == 0
    out = capsys.readouterr()
    assert "truncated" in out.err
    rep = json.loads(out.out)
    assert rep["log"]["complete"] is False and rep["log"]["truncated"] is True
    assert rep["topics"]["/plant/truth"] > 200 and rep["frames"]["total"] > 500

    s = load(path)
    epoch = s.epoch_ns
    assert epoch is not None and "clock" in s.metadata
    last_truth = epoch * 1e-9 + float(s.truth["t"][-1])
    last_frame = max(f.timestamp for f in s.frames)
    loss_truth, loss_frames = kill_time - last_truth, kill_time - last_frame
    print(f"hil plant --log, SIGKILL: lost the last {loss_truth:.3f} s of truth, "
          f"{loss_frames:.3f} s of frames")
    assert 0.0 <= loss_truth < 1.0 and 0.0 <= loss_frames < 1.0

    out_path = tmp_path / "repaired.mcap"
    assert main(["repair", str(path), str(out_path)]) == 0
    repaired = load(out_path)
    assert repaired.status.complete and repaired.topics == s.topics
    with open(out_path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == sum(s.topics.values())



def test_drive_log_of_a_session_that_never_armed(tmp_path: Path, capsys) -> None:
    """No driver on the bus: exit 3, and a complete log that says why, its clock at the end."""
    path = tmp_path / "absent.mcap"
    capsys.readouterr()
    status = main(["drive", "--bus", f"virtual:{_channel()}", "--case", "rest", "--wait", "0.3",
                   "--log", str(path)])
    assert status == 3
    s = load(path)
    assert s.status.complete and "clock" in s.metadata
    assert s.metadata["results"]["status"] == 3
    faults = [e for e in s.events if e.level >= 4]
    assert len(faults) == 1 and "no heartbeat within 0.3 s" in faults[0].text
    assert -0.05 < faults[0].t <= 1e-6  # run time t0 is the session's end
    assert s.topics.get("/can/tx", 0) == 0 and "/scene" in s.topics  # nothing was sent


def test_replay_interrupted_sends_the_final_stop(tmp_path: Path) -> None:
    """SIGINT to a real ``hil replay`` process: exit 130 after the final stop."""
    path = tmp_path / "long.mcap"
    _frames_log(path, [(0.005 * k, 0x02E, struct.pack("<f", 0.2)) for k in range(2000)])
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "replay", str(path), "--bus",
         f"virtual:{_channel()}", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    assert proc.stderr is not None
    for line in proc.stderr:
        if line.startswith("replaying"):
            break
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    rep = json.loads(out)
    assert rep["interrupted"] and 0 < rep["sent"] < 2000
    assert rep["final_stop"] == {"frames": len(STOP_IDS), "sent": len(STOP_IDS)}
