"""The quintic planner meets its terminal conditions, and the stop after tf comes to rest."""

import math

import numpy as np
import pytest

from hil import config
from hil.core.planner import Pose, plan_point_to_point, quintic, stop_duration
from hil.core.setup import build_plan


def flat_conditions_by_hand(p: dict) -> tuple[float, ...]:
    """(x, x', x'', y, y', y'') from SPEC section 2, written out directly."""
    c, s = math.cos(p["phi"]), math.sin(p["phi"])
    return (
        p["x"],
        p["v"] * c,
        p["eta"] * c - p["v"] * p["w"] * s,
        p["y"],
        p["v"] * s,
        p["eta"] * s + p["v"] * p["w"] * c,
    )


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_quintics_meet_six_terminal_conditions(case: str) -> None:
    cfg = config.load(case)
    plan = build_plan(cfg)
    ends = plan.sample([plan.t0, plan.tf - 1e-12])
    for i, pose in enumerate((cfg["plan"]["start"], cfg["plan"]["end"])):
        want = flat_conditions_by_hand(pose)
        got = (ends.x[i], ends.x1[i], ends.x2[i], ends.y[i], ends.y1[i], ends.y2[i])
        np.testing.assert_allclose(got, want, atol=1e-9)


def test_quintic_coefficients_against_a_hand_solved_case() -> None:
    # Rest to rest over [0, 1] from 0 to 1: the classic 10 t^3 - 15 t^4 + 6 t^5.
    np.testing.assert_allclose(quintic(0, 0, 0, 1, 0, 0, 1.0), [0, 0, 0, 10, -15, 6], atol=1e-12)


def test_stop_segment_is_smooth_and_ends_at_rest() -> None:
    cfg = config.load("case2")
    plan = build_plan(cfg)
    decel = cfg["limits"]["stop_decel"]
    assert plan.t_end == pytest.approx(plan.tf + stop_duration(0.1, decel))
    eps = 1e-9
    before, after = plan.sample([plan.tf - eps]), plan.sample([plan.tf + eps])
    for name in ("x", "x1", "x2", "y", "y1", "y2"):
        assert getattr(before, name)[0] == pytest.approx(getattr(after, name)[0], abs=1e-6)
    t = np.linspace(plan.tf, plan.t_end + 1.0, 2000)
    f = plan.sample(t)
    speed = np.hypot(f.x1, f.y1)
    assert np.all(np.diff(speed) <= 1e-12), "the stop must decelerate monotonically"
    assert speed[-1] == 0.0
    accel = np.hypot(f.x2, f.y2)
    assert accel.max() <= decel * (1 + 1e-6)
    # It stops straight ahead (the end heading is 0) by v T / 2.
    assert f.y[-1] == pytest.approx(0.5)
    assert f.x[-1] == pytest.approx(1.5 + 0.1 * stop_duration(0.1, decel) / 2)


@pytest.mark.parametrize("v, decel", [(0.1, 0.5), (0.8, 0.25), (-0.3, 1.0)])
def test_stop_duration_against_the_hand_derivation(v: float, decel: float) -> None:
    # From speed v to rest over T with no acceleration at either end, the rest point v T / 2
    # ahead: x(s) = v T (s - s^3 + s^4 / 2) in s = t / T (x(1) = v T / 2, x'(1) = x''(1) = 0).
    # Its acceleration is -6 v s (1 - s) / T, largest at s = 1/2: 1.5 |v| / T.
    T = stop_duration(v, decel)
    assert pytest.approx(1.5 * abs(v) / decel) == T
    np.testing.assert_allclose(quintic(0.0, v, 0.0, v * T / 2, 0.0, 0.0, T),
                               [0.0, v, 0.0, -v / T**2, v / (2 * T**3), 0.0], atol=1e-12)
    # The plans' stop after tf reaches exactly limits.stop_decel at its middle, no more.
    plan = plan_point_to_point(Pose(0, 0, 0, abs(v)), Pose(1.0, 0, 0, abs(v)), 0.0, 4.0,
                               stop_decel=decel)
    middle = plan.sample([plan.tf + T / 2])
    assert math.hypot(middle.x2[0], middle.y2[0]) == pytest.approx(decel, rel=1e-9)
    accel = plan.sample(np.linspace(plan.tf, plan.t_end, 1001))
    assert np.hypot(accel.x2, accel.y2).max() <= decel * (1 + 1e-9)


def test_plan_ending_at_rest_has_no_stop_segment() -> None:
    plan = plan_point_to_point(Pose(0, 0, 0), Pose(2, 0, 0), 0.0, 8.0, stop_decel=0.25)
    assert plan.t_end == plan.tf


def test_heading_is_unwrapped_through_large_turns() -> None:
    # A U-turn: the heading goes from 0 to pi, where atan2 flips between +pi and -pi.
    plan = plan_point_to_point(Pose(0, 0, 0, 0.2), Pose(0.0, 0.4, np.pi, 0.2), 0.0, 8.0)
    t = np.linspace(0, 8, 4000)
    body = plan.body(t, v_min=1e-3)
    assert body.v.min() > 0.01
    assert np.max(np.abs(np.diff(body.phi))) < 0.05
    assert body.phi[-1] - body.phi[0] == pytest.approx(np.pi, abs=1e-6)


def _stop_checks(at, t: float, decel: float):
    from hil.core.planner import plan_stop

    plan = plan_stop(at, t, decel, math.atan2(at.y1, at.x1) if (at.x1 or at.y1) else 0.0)
    length = plan.t_end - t
    tau = np.linspace(t, plan.t_end, 2001)
    f = plan.sample(tau)
    # Starts on the given reference: value, F' and F'' of both outputs.
    for got, want in ((f.x[0], at.x), (f.x1[0], at.x1), (f.x2[0], at.x2),
                      (f.y[0], at.y), (f.y1[0], at.y1), (f.y2[0], at.y2)):
        assert got == pytest.approx(want, abs=1e-12)
    # Ends at rest (F', F'' zero) and holds there.
    after = plan.sample(np.array([plan.t_end, plan.t_end + 1.0]))
    for k in ("x1", "x2", "y1", "y2"):
        assert np.abs(getattr(after, k)).max() < 1e-12
    assert after.x[1] == pytest.approx(after.x[0]) and after.y[1] == pytest.approx(after.y[0])
    acc = np.hypot(f.x2, f.y2)
    return plan, length, acc


def test_a_stop_from_straight_motion_decelerates_within_the_limit() -> None:
    from hil.core.flatness import FlatState

    v, decel = 0.2, 0.25
    plan, length, acc = _stop_checks(FlatState(1.0, v, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0), 5.0, decel)
    # By hand: the speed 1 - 3 s^2 + 2 s^3 (s = tau / length, times v) meets v at the start, rest
    # at the end, zero F'' at both, and covers v length / 2; its deceleration 6 s (1 - s) v / length
    # peaks at mid-stop at 1.5 v / length. The shortest stop within 0.25 m/s^2: 1.2 s, to 1 %.
    assert acc.max() <= decel * (1 + 1e-6)
    assert length == pytest.approx(1.5 * v / decel, rel=0.011)
    # Straight ahead, by v length / 2 (the mean speed v / 2 for length).
    assert plan.end.x == pytest.approx(1.0 + v * length / 2) and plan.end.y == pytest.approx(2.0)
    assert plan.end.phi == pytest.approx(0.0)


def test_a_stop_while_turning_and_accelerating_stays_within_the_larger_bound() -> None:
    from hil.core.flatness import FlatState

    c, s = math.cos(0.7), math.sin(0.7)
    # Moving at 0.3 m/s at heading 0.7 while turning (0.2 m/s^2 sideways) and speeding up.
    at = FlatState(0.5, 0.3 * c, 0.1 * c - 0.2 * s, 0.0, -1.0, 0.3 * s, 0.1 * s + 0.2 * c, 0.0)
    plan, length, acc = _stop_checks(at, 2.0, 0.1)
    # |F''| at the request is sqrt(0.1^2 + 0.2^2) = 0.224 > 0.1: it cannot drop at once, so
    # that is the bound; the stop never accelerates more than that.
    a0 = math.hypot(0.1, 0.2)
    assert acc[0] == pytest.approx(a0) and acc.max() <= a0 * (1 + 1e-6)
    assert plan.start.v == pytest.approx(0.3) and plan.start.w == pytest.approx(0.2 / 0.3)


def test_a_stop_from_rest_is_short_and_stays_put() -> None:
    from hil.core.flatness import FlatState

    plan, length, acc = _stop_checks(FlatState(1.0, 0, 0, 0, 2.0, 0, 0, 0), 3.0, 0.25)
    assert length == pytest.approx(0.05) and acc.max() < 1e-12
    assert (plan.end.x, plan.end.y) == (pytest.approx(1.0), pytest.approx(2.0))


def test_a_stop_while_reversing_ends_facing_the_same_way() -> None:
    from hil.core.flatness import FlatState
    from hil.core.planner import plan_stop

    # Heading 0 (facing +x), backing up at 0.1 m/s: F' points along -x.
    at = FlatState(0.0, -0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    plan = plan_stop(at, 0.0, 0.25, 0.0)
    assert plan.start.v == pytest.approx(-0.1)
    assert plan.end.x < 0.0 and plan.end.phi == pytest.approx(0.0, abs=1e-9)
