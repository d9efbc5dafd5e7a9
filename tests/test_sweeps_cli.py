"""hil sweep at scale as a user runs it: real processes, rows streamed to files, signals, Monte
Carlo statistics checked against the rows themselves, a Dask LocalCluster."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

FAST = ["--set", "plant.integrator=euler", "--set", "plant.substeps=1"]


def hil(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def one_line_error(proc: subprocess.CompletedProcess[str], *words: str) -> str:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for word in words:
        assert word in lines[0], lines[0]
    assert "Traceback" not in proc.stderr
    return lines[0]


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_out_streams_the_same_rows_as_json_in_jsonl_and_csv(tmp_path: Path) -> None:
    args = ["sweep", "--vary", "robot.mass,robot.inertia", "--scale", "0.5:1.5:7", *FAST]
    whole = hil(*args, "--json", "--quiet")
    assert whole.returncode == 0, whole.stderr
    rows = json.loads(whole.stdout)["rows"]
    lines = tmp_path / "rows.jsonl"
    table = tmp_path / "rows.csv"
    for out in (lines, table):
        proc = hil(*args, "--out", str(out), "--json", "--quiet")
        assert proc.returncode == 0, proc.stderr
        assert json.loads(proc.stdout)["out"] == {"path": str(out), "rows": 7,
                                                  "format": out.suffix[1:]}
    streamed = read_jsonl(lines)
    assert [r["index"] for r in streamed] == list(range(7))
    assert streamed == rows
    with table.open() as f:
        records = list(csv.DictReader(f))
    assert [float(r["value"]) for r in records] == [r["value"] for r in rows]
    for rec, row in zip(records, rows):
        assert float(rec["robot.mass"]) == pytest.approx(row["set"]["robot.mass"], rel=1e-15)
        assert float(rec["plan.norm.epae"]) == row["measures"]["plan"]["norm"]["epae"]
        assert float(rec["peak_command"]) == row["peak_command"]
        assert rec["at_rest"] == str(row["at_rest"])
    # Nothing but the two files was left behind (no .partial).
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rows.csv", "rows.jsonl"]


def test_out_never_replaces_a_file_without_force_nor_an_input(tmp_path: Path) -> None:
    out = tmp_path / "rows.jsonl"
    out.write_text("precious\n")
    args = ["sweep", "--vary", "robot.mass", "--values", "10:30:3", *FAST]
    one_line_error(hil(*args, "--out", str(out)), str(out), "--force")
    assert out.read_text() == "precious\n"
    robot = tmp_path / "robot.jsonl"
    robot.write_bytes(Path("config/robot.yaml").read_bytes())
    one_line_error(hil(*args, "--config", str(robot), "--out", str(robot), "--force"),
                   "input")
    assert robot.read_bytes() == Path("config/robot.yaml").read_bytes()
    one_line_error(hil(*args, "--out", str(tmp_path / "rows.txt")), "extension")
    one_line_error(hil(*args, "--out", str(tmp_path / "missing" / "rows.jsonl")), "folder")
    proc = hil(*args, "--out", str(out), "--force", "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert len(read_jsonl(out)) == 3


@pytest.mark.parametrize(("sig", "status"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_keeps_the_rows_written_and_says_how_many(tmp_path: Path, sig: int,
                                                           status: int) -> None:
    out = tmp_path / "rows.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "sweep", "--vary", "robot.mass", "--values",
         "10:30:2000000", *FAST, "--out", str(out), "--max-time", "100000"],
        stderr=subprocess.PIPE, text=True)
    partial = tmp_path / ".rows.jsonl.partial"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:  # until the first big chunk is on disk
        if partial.exists() and partial.stat().st_size > 10_000_000:
            break
        time.sleep(0.2)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == status, err
    last = err.strip().splitlines()[-1]
    assert "interrupted" in last and signal.Signals(sig).name in last, err
    kept = read_jsonl(out)  # every line a whole row
    assert f"{len(kept):,} of 2,000,000 rows written to {out}" in last
    assert len(kept) > 4096
    assert [r["index"] for r in kept] == list(range(len(kept)))
    assert not partial.exists()


def test_a_sweep_too_long_is_refused_with_its_estimate() -> None:
    line = one_line_error(hil("sweep", "--vary", "robot.mass", "--values", "10:20:100000000"),
                          "100,000,000 variants", "estimated", "--max-time")
    assert "ns per variant-step" in line


@pytest.mark.slow
def test_a_sweep_too_long_for_the_cluster_is_refused_with_its_estimate(tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    out = tmp_path / "rows.jsonl"
    line = one_line_error(hil("sweep", "--vary", "robot.mass", "--values", "10:20:100000000",
                              "--dask", "local", "--workers", "2", "--out", str(out),
                              timeout=600),
                          "100,000,000 variants", "estimated", "--max-time")
    assert "ns per variant-step" in line
    assert not out.exists()


def test_quiet_json_prints_no_table(tmp_path: Path) -> None:
    proc = hil("sweep", "--vary", "robot.mass", "--values", "10:30:50", *FAST, "--quiet",
               "--json")
    assert proc.returncode == 0, proc.stderr
    assert len(json.loads(proc.stdout)["rows"]) == 50
    assert "RMSE" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) <= 1


def test_table_columns_never_run_together() -> None:
    proc = hil("sweep", "--vary", "limits.wheel_torque", "--values", "1000:9000:3", *FAST)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    head = next(i for i, line in enumerate(lines) if "RMSE x" in line)
    assert lines[head + 1].split()[0] == "1000"
    for line in lines[head + 1: head + 4]:
        # value, RMSE x, y, norm, EPAE x, y, norm, peak cmd, at rest: nine cells, apart
        assert len(line.split()) == 9, line


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--vary", "robot.nope", "--values", "1:2:3"], ["--vary robot.nope", "unknown"]),
        (["--vary", "robot.mass", "--scale", "-1:1:3"], ["--scale=-1:1:3"]),
        (["--vary", "robot.mass", "--values", "-1:1:3"], ["--values=-1:1:3"]),
        (["--sample", "robot.mass=gauss(1,2)"], ["normal(MEAN,SD)"]),
        (["--sample", "robot.mass=uniform(3,1)"], ["HI > LO"]),
        (["--sample", "plant.integrator=normal(1,1)"], ["vary inside a batch"]),
        (["--sample", "robot.mass=normal(20,30)", "--samples", "500"], ["robot.mass", "draw"]),
        (["--sample", "robot.mass=normal(20,1)", "--within", "plan.norm.bad=1"],
         ["unknown measure"]),
        (["--sample", "robot.mass=normal(20,1)", "--within", "plan.norm.epae=-1"], [">= 0"]),
        (["--vary", "robot.mass", "--values", "10:20:3", "--workers", "0"], ["--workers 0"]),
        (["--vary", "robot.mass", "--values", "10:20:3", "--plot", "x.gif"], ["extension"]),
    ],
)
def test_bad_sweep_arguments_are_one_line(args: list[str], words: list[str]) -> None:
    line = one_line_error(hil("sweep", *args), *words)
    assert "--set" not in line


def test_monte_carlo_percentiles_and_fractions_match_its_rows(tmp_path: Path) -> None:
    out = tmp_path / "mc.jsonl"
    png = tmp_path / "mc.png"
    args = ["sweep", "--sample", "robot.mass=normal(20,2)", "--sample",
            "robot.inertia=uniform(0.2,0.4)", "--sample", "robot.cm_offset=lognormal(-3,0.2)",
            "--samples", "3000", "--seed", "7", "--within", "plan.norm.epae=0.01",
            "--within", "run.norm.rmse=0.06", *FAST]
    proc = hil(*args, "--out", str(out), "--json", "--plot", str(png))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)["summary"]
    rows = read_jsonl(out)
    assert len(rows) == 3000
    mass = np.array([r["set"]["robot.mass"] for r in rows])
    inertia = np.array([r["set"]["robot.inertia"] for r in rows])
    offset = np.array([r["set"]["robot.cm_offset"] for r in rows])
    # The draws follow their distributions (bounds of 5 standard errors).
    assert abs(mass.mean() - 20) < 5 * 2 / math.sqrt(3000)
    assert abs(mass.std() - 2) < 0.15
    assert inertia.min() >= 0.2 and inertia.max() < 0.4
    assert abs(np.log(offset).mean() + 3) < 5 * 0.2 / math.sqrt(3000)
    for key in ("plan.norm.epae", "plan.x.rmse", "run.norm.mae"):
        span, o, m = key.split(".")
        col = np.array([r["measures"][span][o][m] for r in rows])
        got = summary["measures"][key]
        want = np.percentile(col, [5, 50, 95])
        assert [got["p5"], got["p50"], got["p95"]] == pytest.approx(list(want), rel=1e-12)
        assert got["max"] == col.max()
    epae = np.array([r["measures"]["plan"]["norm"]["epae"] for r in rows])
    rmse = np.array([r["measures"]["run"]["norm"]["rmse"] for r in rows])
    assert summary["within"]["plan.norm.epae"]["fraction"] == np.mean(epae <= 0.01)
    assert summary["within"]["run.norm.rmse"]["count"] == int(np.sum(rmse <= 0.06))
    assert "plan.norm.epae <= 0.01" in proc.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The same seed draws the same variants; another seed others.
    again = hil(*args, "--json", "--quiet")
    assert [r["set"] for r in json.loads(again.stdout)["rows"]] == [r["set"] for r in rows]
    other = hil(*args[:-len(FAST)], "--seed", "8", *FAST, "--json", "--quiet")
    assert json.loads(other.stdout)["rows"][0]["set"] != rows[0]["set"]


def test_the_sweep_plot_marks_the_nominal_value(tmp_path: Path) -> None:
    png = tmp_path / "s.png"
    proc = hil("sweep", "--vary", "robot.mass", "--values", "10:30:5", *FAST, "--plot",
               str(png), "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    one_line_error(hil("sweep", "--vary", "robot.mass", "--values", "10:30:5", *FAST, "--plot",
                       str(png)), "--force")


@pytest.mark.slow
def test_dask_local_cluster_gives_the_local_rows(tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    args = ["sweep", "--vary", "robot.mass", "--values", "10:30:9000", *FAST, "--quiet"]
    local, remote = tmp_path / "local.jsonl", tmp_path / "dask.jsonl"
    assert hil(*args, "--out", str(local)).returncode == 0
    proc = hil(*args, "--out", str(remote), "--dask", "local", "--workers", "2", timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert remote.read_bytes() == local.read_bytes()


@pytest.mark.slow
def test_ctrl_c_cancels_the_clusters_work(tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    out = tmp_path / "rows.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "sweep", "--vary", "robot.mass", "--values",
         "10:30:3000000", *FAST, "--out", str(out), "--dask", "local", "--workers", "2"],
        stderr=subprocess.PIPE, text=True)
    partial = tmp_path / ".rows.jsonl.partial"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not (partial.exists() and
                                               partial.stat().st_size > 1_000_000):
        time.sleep(0.2)
    t = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert time.monotonic() - t < 60  # the cluster's chunks were cancelled, not finished
    kept = read_jsonl(out)
    assert f"{len(kept):,} of 3,000,000 rows written" in err.strip().splitlines()[-1]
    assert [r["index"] for r in kept] == list(range(len(kept)))


def test_chunks_draw_the_same_variants_however_the_sweep_is_cut() -> None:
    from hil import config
    from hil.core.sampling import parse_dist
    from hil.sweep_run import Sweep, run_chunk

    base = config.load("case2", overrides=["plant.integrator=euler", "plant.substeps=1"])
    sweep = Sweep(base, ["robot.mass", "plant.half_track"], "sample", 9000,
                  dists=(parse_dist("normal(20,1)"), parse_dist("uniform(0.18,0.22)")), seed=5)
    whole = sweep.set_values((0, 0, 9000))
    parts = np.vstack([sweep.set_values((0, a, b)) for a, b in ((0, 4096), (4096, 8192),
                                                               (8192, 9000))])
    np.testing.assert_array_equal(whole, parts)
    rows = np.vstack([run_chunk(sweep, (0, a, b), "auto") for a, b in ((0, 4096), (4096, 9000))])
    np.testing.assert_array_equal(rows, run_chunk(sweep, (0, 0, 9000), "auto"))


def test_binned_percentiles_are_within_their_stated_precision(monkeypatch: pytest.MonkeyPatch
                                                              ) -> None:
    from hil.core import summary as summary_module

    monkeypatch.setattr(summary_module, "EXACT_LIMIT", 10)
    rng = np.random.default_rng(1)
    values = rng.lognormal(-4, 1.0, (50_000, 2))
    s = summary_module.Summary(["a", "b"], {"a": 0.02}, 50_000)
    assert not s.exact
    for start in range(0, 50_000, 7_000):
        s.add(values[start:start + 7_000])
    out = s.result()
    for j, name in enumerate(("a", "b")):
        want = np.percentile(values[:, j], [5, 50, 95])
        got = [out["measures"][name][q] for q in ("p5", "p50", "p95")]
        assert got == pytest.approx(list(want), rel=2e-4)
        assert out["measures"][name]["max"] == values[:, j].max()
    assert out["within"]["a"]["count"] == int(np.sum(values[:, 0] <= 0.02))
    assert os.environ.get("HIL_NO_KERNEL") is None


def test_what_a_long_sweep_keeps_does_not_hold_its_chunks() -> None:
    """The evenly spaced rows kept for the table and plot are copies: a view would keep each
    chunk's whole result array alive, and memory would grow with N."""
    from hil import config
    from hil.commands.sweep import Gather
    from hil.core.summary import Summary
    from hil.sweep_run import Sweep, run_chunk

    base = config.load("case2", overrides=["plant.integrator=euler", "plant.substeps=1"])
    sweep = Sweep(base, ["robot.mass"], "values", 1_000_000, lo=10.0, hi=30.0)
    gather = Gather(sweep, False, Summary([], {}, sweep.n), None)
    cid = (0, 0, 4096)
    cols = run_chunk(sweep, cid, "auto")
    gather(cid, cols)
    assert len(gather.rows) == 9  # every 500th of the 4,096: the series of 2,000 over 10^6
    assert not any(np.shares_memory(row[3], cols) for row in gather.rows)
