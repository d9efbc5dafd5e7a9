"""hil identify: the model from a log's wheel commands and wheel feedback (docs/identify.md).

Each log comes from a run against a plant whose truth differs from the controller's model; the
estimates are compared with that truth (which the identification never sees). Friction truth:
the plant's Coulomb level plus its rolling resistance c_rr (load_share m g / 2) r per wheel.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import IN_PROCESS_DEMO

from hil import config
from hil.core.identify import Unobservable, driver_limited, identify
from hil.simulate import simulate
from hil.yaml_edit import set_values

ROOT = Path(__file__).resolve().parent.parent
R, B = 0.0825, 0.2
TRUTH = {"mass": 24.0, "inertia": 0.4, "cm_offset": 0.03, "coulomb": 0.06, "viscous": 0.012}


def hil(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=600)


def truth_sets(truth: dict[str, float]) -> list[str]:
    return [f"plant.mass={truth['mass']}", f"plant.inertia={truth['inertia']}",
            f"plant.cm_offset={truth['cm_offset']}",
            f"plant.friction.coulomb={truth['coulomb']}",
            f"plant.friction.viscous={truth['viscous']}"]


def friction_truth(cfg: dict, mass: float) -> float:
    p = cfg["plant"]
    share = p["traction"]["load_share"] or 1.0
    return p["friction"]["coulomb"] + (p["rolling_resistance"] or 0.0) * 0.5 * share * mass \
        * 9.81 * cfg["plant"]["wheel_radius"]


def within(params: dict, truth: dict[str, float], friction: float) -> None:
    assert params["mass"] == pytest.approx(truth["mass"], rel=0.05)
    assert params["inertia"] == pytest.approx(truth["inertia"], rel=0.05)
    assert params["cm_offset"] == pytest.approx(truth["cm_offset"], abs=0.005)
    assert params["coulomb"] == pytest.approx(friction, rel=0.10)
    assert params["viscous"] == pytest.approx(truth["viscous"], rel=0.10)


# A run's options: the realistic robot, its plant set to TRUTH.
REAL_TRUTH = ["--config", "config/robot-real.yaml",
              *[a for s in truth_sets(TRUTH) for a in ("--set", s)]]


def identified_within_truth(log: Path) -> tuple[subprocess.CompletedProcess[str], dict, float]:
    """``hil identify LOG --json`` of a REAL_TRUTH run, its estimates checked against the truth;
    returns the process, its JSON and the friction truth."""
    out = hil("identify", str(log), "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    params = {k: v["value"] for k, v in data["params"].items()}
    cfg = config.load("identify", config.CONFIG_DIR / "robot-real.yaml", truth_sets(TRUTH))
    friction = friction_truth(cfg, TRUTH["mass"])
    within(params, TRUTH, friction)
    return out, data, friction


def feedback_arrays(result):  # type: ignore[no-untyped-def]
    fb = result.feedback if result.feedback is not None else result.state
    return ((fb[3] + B * fb[4]) / R, (fb[3] - B * fb[4]) / R, fb[0], fb[1], fb[2])


@pytest.mark.parametrize(
    "truth",
    [TRUTH, {"mass": 16.0, "inertia": 0.22, "cm_offset": 0.08, "coulomb": 0.04,
             "viscous": 0.008}],
)
def test_recovers_a_truth_the_model_does_not_know(truth: dict[str, float]) -> None:
    cfg = config.load("identify", config.CONFIG_DIR / "robot-real.yaml", truth_sets(truth))
    result = simulate(cfg)  # encoders: counts, the PLL's estimate, noise; odometry as feedback
    w_r, w_l, x, y, phi = feedback_arrays(result)
    ident = identify(result.t, result.command[0], result.command[1], w_r, w_l, x, y, phi, R, B)
    params = {k: e.value for k, e in ident.params.items()}
    within(params, truth, friction_truth(cfg, truth["mass"]))
    # The truth inside the 95 % intervals of mass and inertia; a fit that explains the run.
    for key in ("mass", "inertia"):
        e = ident.params[key]
        assert e.low < truth[key] < e.high
    assert ident.fit["r2"]["v"] > 0.8 and ident.fit["r2"]["w"] > 0.9


def test_driver_limited_is_the_torque_mode_velocity_limit_and_the_torque_limit() -> None:
    import numpy as np

    # speed limit 20 rad/s, gain 2 N m s/rad: headroom (20 - |w|) 2 in the direction of motion.
    tau = np.array([5.0, 7.0, -7.0, -7.0, 7.9, 8.0, 3.0, np.nan])
    w = np.array([17.0, 17.0, 17.0, -17.0, 0.0, 0.0, -25.0, 1.0])
    cut = driver_limited(tau, w, 20.0, 2.0, 8.0, margin=0.0)
    # 5 < 6 kept; 7 > 6 onward cut; braking kept; onward backwards cut; below the torque limit
    # kept; at it cut; braking past the limit kept; NaN is not a cut.
    assert cut.tolist() == [False, True, False, True, False, True, False, False]
    # The margin widens the band: 5.5 >= 0.9 * 6.
    assert driver_limited(np.array([5.5]), np.array([17.0]), 20.0, 2.0).tolist() == [True]


def test_cycles_a_driver_cut_are_left_out() -> None:
    """Commands the drivers did not apply (here: logged 1.6 times the torque at the fastest 3 %
    of the run, as when a driver holds a wheel below its speed limit) bias the fit; left out,
    the truth is found again."""
    import numpy as np

    cfg = config.load("identify", config.CONFIG_DIR / "robot-real.yaml", truth_sets(TRUTH))
    result = simulate(cfg)
    w_r, w_l, x, y, phi = feedback_arrays(result)
    fast = np.maximum(np.abs(w_r), np.abs(w_l))
    cut = fast >= np.quantile(fast, 0.97)
    tau_r, tau_l = result.command[0].copy(), result.command[1].copy()
    tau_r[cut] *= 1.6
    tau_l[cut] *= 1.6
    fc = friction_truth(cfg, TRUTH["mass"])
    biased = identify(result.t, tau_r, tau_l, w_r, w_l, x, y, phi, R, B)
    assert abs(biased.params["mass"].value / TRUTH["mass"] - 1) > 0.05
    ident = identify(result.t, tau_r, tau_l, w_r, w_l, x, y, phi, R, B, limited=cut)
    within({k: e.value for k, e in ident.params.items()}, TRUTH, fc)
    assert ident.fit["limited_cycles"] == int(cut.sum())


def test_a_straight_run_leaves_the_cm_offset_and_inertia_unobservable() -> None:
    cfg = config.load("rest", config.CONFIG_DIR / "robot-real.yaml",
                      ["plant.encoder.cpr=null", "plant.encoder.speed_noise=0"])
    result = simulate(cfg)
    w_r, w_l, x, y, phi = feedback_arrays(result)
    with pytest.raises(Unobservable, match=r"robot\.cm_offset is unobservable.*turning"):
        identify(result.t, result.command[0], result.command[1], w_r, w_l, x, y, phi, R, B,
                 window=8)


def test_a_log_that_barely_moves_is_refused() -> None:
    import numpy as np

    t = np.arange(200) * 0.005
    zero = np.zeros_like(t)
    with pytest.raises(Unobservable, match="usable blocks"):
        identify(t, zero, zero, zero, zero, zero, zero, zero, R, B)


def test_the_command_on_a_sim_log_and_its_refusals(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    done = hil("sim", "--case", "identify", *REAL_TRUTH, "--log", str(log))
    assert done.returncode == 0, done.stderr
    out, data, _ = identified_within_truth(log)
    assert data["robot"]["robot.mass"] == data["params"]["mass"]["value"]
    assert set(data["fit"]) >= {"blocks", "r2", "rms_residual", "delay_s", "limited_cycles"}
    assert "robot.mass" in out.stderr and "95 % interval" in out.stderr
    assert data["fit"]["limited_cycles"] == 0  # the drivers' speed limit is far above the run's

    # The drivers' settings come from the log's configuration: with a speed limit the run
    # reaches, the cycles near it are left out and said.
    near = tmp_path / "near.mcap"
    assert hil("sim", "--case", "identify", "--config", "config/robot-real.yaml", "--set",
               "plant.speed_limit=7", "--log", str(near)).returncode == 0
    out = hil("identify", str(near), "--json")
    assert out.returncode == 0, out.stderr
    limited = json.loads(out.stdout)["fit"]["limited_cycles"]
    assert limited > 0 and f"{limited} cycles the drivers may have limited left out" in out.stderr

    # A kinematic run's commands are wheel speeds: refused with one line.
    kin = tmp_path / "kin.mcap"
    assert hil("sim", "--case", "identify", "--model", "kinematic", "--log", str(kin)).returncode \
        == 0
    bad = hil("identify", str(kin))
    assert bad.returncode == 2 and "wheel speeds" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and "Traceback" not in bad.stderr
    # A straight run: which parameter and why.
    straight = tmp_path / "rest.mcap"
    assert hil("sim", "--case", "rest", "--log", str(straight)).returncode == 0
    bad = hil("identify", str(straight), "--window", "8")
    assert bad.returncode == 2 and "robot.cm_offset is unobservable" in bad.stderr
    missing = hil("identify", str(tmp_path / "none.mcap"))
    assert missing.returncode == 2 and "Traceback" not in missing.stderr


def test_write_updates_the_robot_file_in_place_with_a_diff(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    assert hil("sim", "--case", "identify", *REAL_TRUTH, "--log", str(log)).returncode == 0
    robot = tmp_path / "robot.yaml"
    shutil.copy(ROOT / "config" / "robot.yaml", robot)
    before = robot.read_text()
    done = hil("identify", str(log), "--write", str(robot), "--json")
    assert done.returncode == 0, done.stderr
    after = robot.read_text()
    # A unified diff on stderr, before the file changed; only the robot.* lines differ.
    assert f"--- {robot} (before)" in done.stderr and "-  mass: 20.0" in done.stderr
    changed = [(a, b) for a, b in zip(before.splitlines(), after.splitlines()) if a != b]
    assert len(before.splitlines()) == len(after.splitlines())
    assert {a.split(":")[0].strip() for a, _ in changed} == {"mass", "inertia", "cm_offset",
                                                             "coulomb", "viscous"}
    for a, b in changed:  # each comment kept as it was
        assert a.split("#", 1)[1] == b.split("#", 1)[1]
    cfg = config.load("case2", robot)
    estimates = json.loads(done.stdout)["robot"]
    assert cfg["robot"]["mass"] == pytest.approx(estimates["robot.mass"], rel=1e-5)
    assert cfg["robot"]["friction"]["coulomb"] == pytest.approx(
        estimates["robot.friction.coulomb"], rel=1e-5)
    assert cfg["plant"]["mass"] == 20.0  # the truth's keys untouched
    assert not list(tmp_path.glob(".robot.yaml.*"))  # no temporary file left behind

    # Refused, the file untouched: the log itself, a missing file, another geometry.
    same = hil("identify", str(log), "--write", str(log))
    assert same.returncode == 2 and "is the log being read" in same.stderr
    gone = hil("identify", str(log), "--write", str(tmp_path / "nope.yaml"))
    assert gone.returncode == 2 and "no such file" in gone.stderr
    other = tmp_path / "other.yaml"
    other.write_text(before.replace("wheel_radius: 0.0825  # r", "wheel_radius: 0.09    # r", 1))
    geom = hil("identify", str(log), "--write", str(other))
    assert geom.returncode == 2 and "robot.wheel_radius" in geom.stderr
    assert other.read_text() == before.replace("wheel_radius: 0.0825  # r",
                                               "wheel_radius: 0.09    # r", 1)


def test_yaml_edit_keeps_comments_and_adds_missing_keys() -> None:
    text = "robot:   # the model\n  mass: 20  # kg\n  inertia: 0.3\nplant:\n  mass: 20\n"
    out = set_values(text, {"robot.mass": 21.5, "robot.friction.coulomb": 0.1,
                            "robot.friction.viscous": 0.01})
    assert out == ("robot:   # the model\n  mass: 21.5  # kg\n  inertia: 0.3\n"
                   "  friction:\n    coulomb: 0.1\n    viscous: 0.01\nplant:\n  mass: 20\n")


@pytest.mark.slow
def test_demo_on_a_bus_identifies_and_restores_case_two(tmp_path: Path) -> None:
    """The acceptance run: the identification case driven in real time over the bus against a
    realistic plant (friction, encoder counts and noise) whose truth the model does not know,
    identified from the controller's log alone; case II with the identified model tracks
    within 10 % of the exact model."""
    log = tmp_path / "run.mcap"
    demo = hil("demo", "--case", "identify", *REAL_TRUTH, *IN_PROCESS_DEMO, "--log", str(log),
               "--json")
    assert demo.returncode == 0, demo.stderr
    _, data, fc = identified_within_truth(log)

    def case2(model: dict[str, float]) -> float:
        over = truth_sets(TRUTH) + [f"{k}={v}" for k, v in model.items()]
        return float(simulate(config.load("case2", config.CONFIG_DIR / "robot-real.yaml",
                                          over)).measures["plan"]["norm"]["rmse"])

    exact = case2({"robot.mass": TRUTH["mass"], "robot.inertia": TRUTH["inertia"],
                   "robot.cm_offset": TRUTH["cm_offset"], "robot.friction.coulomb": fc,
                   "robot.friction.viscous": TRUTH["viscous"]})
    assert case2(data["robot"]) <= 1.10 * exact
