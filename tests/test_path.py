"""--path FILE.csv: a path planner's output smoothed, timed within the limits and driven."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from refusals import naming, refused
from test_cli_sim import hil

from hil import config
from hil.core.route import PATH_TOLERANCE, PathPoint, path_waypoints
from hil.core.setup import build_plan
from hil.pathfile import read_path, use_path


def write(tmp_path: Path, text: str, name: str = "path.csv") -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def arc_csv(n: int = 60, noise: float = 0.0, seed: int = 1, radius: float = 1.0) -> str:
    """A quarter circle sampled like a grid planner's output, with jitter."""
    rng = np.random.default_rng(seed)
    rows = ["x,y"]
    for k in range(n + 1):
        a = 0.5 * math.pi * k / n
        jx, jy = rng.uniform(-noise, noise, 2) if 0 < k < n else (0.0, 0.0)
        x, y = radius * math.sin(a), radius * (1 - math.cos(a))
        rows.append(f"{x + jx:.5f},{y + jy:.5f}")
    return "\n".join(rows) + "\n"


def test_a_path_is_driven_through_its_points(tmp_path: Path) -> None:
    path = write(tmp_path, arc_csv(noise=0.002, radius=2.0))
    proc = hil("sim", "--path", path, "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    wps = out["route"]["waypoints"]
    assert 2 < len(wps) < 61  # simplified, not one segment per grid point
    assert all(w["miss_m"] < 0.03 for w in wps)
    f = out["final"]
    assert math.hypot(f["x"] - 2.0, f["y"] - 2.0) < 0.02
    assert abs(f["v"]) < 5e-3 and out["feasibility"]["ok"]
    # It starts where the path does, facing along it (no offset from the default case).
    assert wps[0]["miss_m"] == 0.0
    assert out["parameters"]["route"][0]["phi"] == pytest.approx(0.0, abs=0.05)


def test_the_smoothed_path_stays_near_every_given_point(tmp_path: Path) -> None:
    cfg = config.load("rest")
    use_path(write(tmp_path, arc_csv(noise=0.003)), cfg)
    plan = build_plan(cfg)
    t = np.linspace(plan.t0, plan.t_end, 20000)
    f = plan.sample(t)
    # Every point of the file lies within the simplification tolerance (plus the jitter's
    # own size and the curve's sag between knots) of the driven reference.
    for p in read_path(write(tmp_path, arc_csv(noise=0.003), "again.csv")):
        assert np.hypot(f.x - p.x, f.y - p.y).min() < PATH_TOLERANCE + 0.01
    # Smooth: the reference's speed and acceleration have no jump between samples.
    speed = np.hypot(f.x1, f.y1)
    assert np.abs(np.diff(speed)).max() < 1e-3


def test_times_in_the_file_are_kept(tmp_path: Path) -> None:
    path = write(tmp_path, "x,y,t\n0,0,0\n1,0,8\n2,0.5,14\n")
    out = json.loads(hil("sim", "--path", path, "--json").stdout)
    times = [w["t_plan_s"] for w in out["route"]["waypoints"]]
    assert times == pytest.approx([0.0, 8.0, 14.0])


def test_a_file_without_a_header_is_x_y_t_in_order(tmp_path: Path) -> None:
    points = read_path(write(tmp_path, "0,0\n0.5,0.1\n1,0\n"))
    assert [(p.x, p.y, p.t) for p in points] == [(0, 0, None), (0.5, 0.1, None), (1, 0, None)]


def test_a_sharp_corner_becomes_a_stop() -> None:
    poses, _ = path_waypoints([PathPoint(0, 0, None, "a"), PathPoint(1, 0, None, "b"),
                               PathPoint(1, 1, None, "c")])
    assert [p.stop for p in poses] == [False, True, False]


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("x,y\n0,0\n1,abc\n", ["row 2", "line 3", "y must be a number", "'abc'"]),
        ("x,y\n0,0\n1,0,3\n", ["row 2", "3 values"]),
        ("a,b\n0,0\n1,1\n", ["line 1", "no column 'x'"]),
        ("x,y\n0,0\n", ["at least two points"]),
        ("x,y,t\n0,0,0\n1,0,2\n2,0,1\n", ["row 3", "does not increase"]),
        ("x,y\n0,0\n1,nan\n", ["row 2", "finite"]),
        ("x,y,t\n0,0,0\n1,0,0.2\n", ["row 2", "too early"]),
        ("", ["empty"]),
    ],
)
def test_a_malformed_path_is_refused_in_one_line_naming_file_and_row(
    tmp_path: Path, text: str, words: list[str]
) -> None:
    path = write(tmp_path, text)
    refused(["sim", "--path", path], [Path(path)], naming(path, *words))


def test_demo_drives_a_path_from_a_file(tmp_path: Path) -> None:
    path = write(tmp_path, "x,y\n0,0\n0.4,0.0\n0.8,0.1\n1.1,0.3\n")
    proc = hil("demo", "--path", path, "--bus", "virtual:path-demo", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["completed"] and out["parameters"]["route"][0]["x"] == 0.0
    assert all(w["miss_m"] < 0.03 for w in out["route"]["waypoints"])
    t = out["plant"]["truth"]
    assert math.hypot(t["x"] - 1.1, t["y"] - 0.3) < 0.03
