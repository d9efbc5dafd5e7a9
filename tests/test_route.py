"""Routes offline: joins, reversing, turns on the spot, refusals, and the example case's run."""

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from refusals import naming, refused
from test_cli_sim import hil

from hil import config
from hil.core.model import torques_for
from hil.core.route import (
    CRUISE_SHARE,
    Bounds,
    RouteError,
    join_steps,
    parse_waypoints,
    plan_route,
    waypoint_report,
)
from hil.simulate import simulate


def base(**overrides: Any) -> dict[str, Any]:
    cfg = config.load("rest")
    cfg.update(overrides)
    return cfg


def plan_of(route: list[dict[str, Any]], cfg: dict[str, Any] | None = None) -> Any:
    cfg = cfg if cfg is not None else base()
    return plan_route(parse_waypoints(route, "route"), Bounds.from_config(cfg))


def run(route: list[dict[str, Any]], **case: Any) -> Any:
    cfg = base(**case)
    cfg.pop("plan", None)
    cfg["route"] = route
    return simulate(cfg)


def test_a_passed_pose_joins_continuously_with_hand_derived_conditions() -> None:
    cfg = base()
    route = [{"x": 0.0, "y": 0.0, "phi": 0.0}, {"x": 1.0, "y": 0.0}, {"x": 2.0, "y": 1.0}]
    plan = plan_of(route, cfg)
    t_join = plan.waypoints[1][2]
    # By hand: the heading at the passed pose bisects the chords (0 and 45 degrees), the speed
    # is the cruise share of the top speed lowered by cos(half the corner), and the curvature
    # is that of the circle through the three poses, 2 sin(45 deg) / |P2 - P0|.
    top = cfg["limits"]["plan_fraction"] * cfg["limits"]["wheel_speed"] * 0.0825
    heading = math.pi / 8
    speed = CRUISE_SHARE * top * math.cos(math.pi / 8)
    kappa = 2 * math.sin(math.pi / 4) / math.hypot(2.0, 1.0)
    c, s = math.cos(heading), math.sin(heading)
    want = {
        "x": 1.0, "y": 0.0,
        "x1": speed * c, "y1": speed * s,
        "x2": -speed**2 * kappa * s, "y2": speed**2 * kappa * c,
        "x3": -(speed**3) * kappa**2 * c, "y3": -(speed**3) * kappa**2 * s,
    }
    eps = 1e-9
    before, after = plan.sample([t_join - eps]), plan.sample([t_join + eps])
    for name, value in want.items():
        assert getattr(before, name)[0] == pytest.approx(value, abs=1e-6), name
        assert getattr(after, name)[0] == pytest.approx(value, abs=1e-6), name


def test_torque_at_every_join_moves_no_more_than_the_limits_allow_in_one_period() -> None:
    cfg = base()
    plan = plan_of(config.load("route")["route"], cfg)
    bounds = Bounds.from_config(cfg)
    allowed = (1 - cfg["limits"]["plan_fraction"]) * cfg["limits"]["wheel_torque"]
    dt = cfg["control"]["period"]
    joins = join_steps(plan, bounds)
    assert len(joins) == len(plan.segments) - 1
    for j in joins:
        # Recomputed here from the body trajectory and the model, one period either side.
        b = plan.body(np.array([j["t"] - dt, j["t"], j["t"] + dt]), bounds.v_min)
        tr, tl = torques_for(bounds.params, b.v, b.w, b.eta, b.gamma2)
        steps = np.abs(np.diff(np.vstack([tr, tl]), axis=1))
        assert steps.max() <= allowed, j
        assert j["torque_step"] <= allowed


def test_reversed_straight_line_tracks_as_well_as_the_mirrored_forward_one() -> None:
    offset = {"x": 0.0, "y": 0.02, "phi": 0.0}
    forward = run([{"x": 0, "y": 0, "phi": 0.0}, {"x": 1.0, "y": 0}], initial_offset=offset)
    backward = run([{"x": 0, "y": 0, "phi": math.pi}, {"x": 1.0, "y": 0, "reverse": True}],
                   initial_offset=offset)
    # The backward run really drives backwards, facing -x the whole way.
    assert backward.state[3].min() < -0.2 and backward.state[3].max() < 0.01
    turn_b = np.abs(backward.state[2] - math.pi).max()
    assert turn_b < 0.5 and turn_b <= 1.2 * np.abs(forward.state[2]).max() + 0.01
    for r in (forward, backward):
        assert r.state[0, -1] == pytest.approx(1.0, abs=0.01)
    f, b = forward.measures["run"]["norm"], backward.measures["run"]["norm"]
    assert b["rmse"] <= 1.2 * f["rmse"] + 1e-3
    assert b["epae"] <= 1.2 * f["epae"] + 1e-3


def test_reverse_is_the_mirror_image_with_a_centred_mass() -> None:
    # With the CM on the axle the backward dynamics are the forward ones mirrored: same errors.
    case = {"initial_offset": {"x": 0.0, "y": 0.02, "phi": 0.0}}
    cfg_f = base(**case)
    cfg_b = base(**case)
    for cfg in (cfg_f, cfg_b):
        cfg["robot"]["cm_offset"] = cfg["plant"]["cm_offset"] = 0.0
        cfg.pop("plan")
    cfg_f["route"] = [{"x": 0, "y": 0, "phi": 0.0}, {"x": 1.0, "y": 0}]
    cfg_b["route"] = [{"x": 0, "y": 0, "phi": math.pi}, {"x": 1.0, "y": 0, "reverse": True}]
    f, b = simulate(cfg_f), simulate(cfg_b)
    assert f.t.size == b.t.size
    np.testing.assert_allclose(b.state[0], f.state[0], atol=2e-4)
    np.testing.assert_allclose(b.state[1], f.state[1], atol=2e-4)


@pytest.mark.parametrize("half", [math.pi, -math.pi])
def test_turn_on_the_spot_to_a_half_turn_and_back(half: float) -> None:
    cfg = base()
    r = run([{"x": 0, "y": 0, "phi": 0.0}, {"x": 0, "y": 0, "phi": half},
             {"x": 0, "y": 0, "phi": 0.0}])
    plan = r.setup.plan
    t_half, t_back = plan.waypoints[1][2], plan.waypoints[2][2]
    k_half = int(np.searchsorted(r.t, t_half))
    # It turns the way the sign says, reaches the half turn and comes back, on the spot.
    assert np.sign(r.state[4][: k_half // 2]).sum() * np.sign(half) > 0
    assert r.state[2][k_half] == pytest.approx(half, abs=0.02)
    assert r.state[2][-1] == pytest.approx(0.0, abs=0.01)
    assert np.hypot(r.state[0], r.state[1]).max() < 0.005
    assert t_back > t_half > 0
    # Within the limits: wheel speed b |w| / r and the torques of the turn.
    lim, rb = cfg["limits"], cfg["robot"]
    share = lim["plan_fraction"]
    body = plan.body(r.t, cfg["control"]["v_min"])
    assert (np.abs(body.w) * rb["half_track"] / rb["wheel_radius"]).max() <= (
        share * lim["wheel_speed"] * (1 + 1e-6))
    tr, tl = torques_for(r.setup.model_params, body.v, body.w, body.eta, body.gamma2)
    assert max(np.abs(tr).max(), np.abs(tl).max()) <= share * lim["wheel_torque"]
    # Tracked by the low-speed law: the heading never strays far from the reference's.
    assert np.abs(r.state[2] - body.phi).max() < 0.05


def test_the_example_route_case_passes_every_waypoint() -> None:
    cfg = config.load("route")
    route = cfg["route"]
    assert len(route) >= 6
    assert any(p["stop"] for p in route) and any(p["reverse"] for p in route)
    r = simulate(cfg)
    kinds = {s.turn is not None for s in r.setup.plan.segments}
    assert kinds == {True, False}, "the example has turns on the spot and segments"
    report = waypoint_report(r.setup.plan, r.t, r.state[0], r.state[1])
    assert len(report) == len(route)
    for w in report:
        assert w["miss_m"] < 0.03, w
    end = route[-1]
    assert math.hypot(r.state[0, -1] - end["x"], r.state[1, -1] - end["y"]) < 0.02


def test_sim_json_of_a_route_lists_its_waypoints(tmp_path: Path) -> None:
    png = tmp_path / "route.png"
    proc = hil("sim", "--case", "route", "--json", "--plot", str(png))
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    wps = out["route"]["waypoints"]
    assert len(wps) == len(out["parameters"]["route"])
    times = [w["t_s"] for w in wps]
    assert times == sorted(times) and times[0] == 0.0
    assert all(w["miss_m"] < 0.03 for w in wps)
    assert out["at_rest"] is True and out["feasibility"]["ok"] is True
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def write_case(tmp_path: Path, route: str) -> str:
    path = tmp_path / "case.yaml"
    path.write_text(f"name: t\ndescription: t\nroute:\n{route}\n"
                    "initial_offset: {x: 0.0, y: 0.0, phi: 0.0}\n")
    return str(path)


@pytest.mark.parametrize(
    ("route", "words"),
    [
        # forward into pose 1, backwards out of it, without a stop there: a cusp
        ("  - {x: 0, y: 0, phi: 0}\n  - {x: 1, y: 0}\n  - {x: 0.5, y: 0, reverse: true}",
         ["pose 1", "cusp", "stop"]),
        # 5 m/s through pose 1 is beyond the wheels at any duration
        ("  - {x: 0, y: 0, phi: 0}\n  - {x: 1, y: 0, v: 5.0}\n  - {x: 2, y: 0}",
         ["pose 1", "any duration"]),
        # arriving at pose 1 by t = 0.2 s is too early
        ("  - {x: 0, y: 0, phi: 0}\n  - {x: 1, y: 0, t: 0.2}",
         ["pose 1", "too early"]),
        ("  - {x: 0, y: 0, phi: 0}\n  - {x: 1, y: 0, colour: red}",
         ["pose 1", "colour"]),
        ("  - {x: 0, y: 0, phi: 0}\n  - {x: 1}", ["pose 1", "missing key y"]),
    ],
)
def test_a_bad_route_is_refused_in_one_line_naming_the_pose(
    tmp_path: Path, route: str, words: list[str]
) -> None:
    case = write_case(tmp_path, route)
    refused(["sim", "--case", case], [Path(case)], naming(case, *words))


def test_a_timed_pose_is_reached_at_its_time() -> None:
    plan = plan_of([{"x": 0, "y": 0, "phi": 0.0}, {"x": 1.0, "y": 0.0, "t": 6.0},
                    {"x": 1.0, "y": 1.0, "stop": True, "t": 12.0}])
    assert plan.waypoints[1][2] == pytest.approx(6.0)
    assert plan.waypoints[2][2] == pytest.approx(12.0)


def test_a_speed_bound_holds_along_its_segment() -> None:
    plan = plan_of([{"x": 0, "y": 0, "phi": 0.0}, {"x": 2.0, "y": 0.0, "speed": 0.25}])
    t = np.linspace(plan.t0, plan.t_end, 4000)
    f = plan.sample(t)
    assert np.hypot(f.x1, f.y1).max() <= 0.25 * (1 + 1e-6)
    assert np.hypot(f.x1, f.y1).max() > 0.24  # the shortest duration: the bound is used


def test_a_route_needs_its_last_pose_at_rest() -> None:
    with pytest.raises(RouteError, match="pose 1: a route ends at rest"):
        plan_of([{"x": 0, "y": 0, "phi": 0.0}, {"x": 1.0, "y": 0.0, "v": 0.2}])
