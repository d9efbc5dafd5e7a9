"""A batch row equals the scalar run of the same variant."""

import copy

import numpy as np
import pytest
from variants import variants

from hil import config
from hil.simulate import simulate, simulate_batch, simulate_sweep


@pytest.mark.parametrize("model", ["dynamic", "kinematic"])
def test_batch_rows_equal_scalar_runs(model: str) -> None:
    base = config.load("case2", overrides=[f"control.model={model}"])
    changes = [
        {},
        {"robot.mass": 8.0, "robot.inertia": 0.12},
        {"robot.cm_offset": 0.12},
        {"plant.half_track": 0.21, "control.gains.k0": 2.0, "control.gains.k2": 4.0},
        {"limits.wheel_torque": 0.1, "initial_offset.phi": 0.2},
    ]
    cfgs = variants(base, changes)
    rows = simulate_batch(cfgs)
    for cfg, row in zip(cfgs, rows):
        scalar = simulate(cfg).summary()
        for span in ("plan", "run"):
            for out in ("x", "y", "norm"):
                for m in ("rmse", "mae", "epae"):
                    assert row["measures"][span][out][m] == pytest.approx(
                        scalar["measures"][span][out][m], rel=1e-9, abs=1e-12
                    ), (span, out, m)
        for k, v in scalar["final"].items():
            assert row["final"][k] == pytest.approx(float(v), rel=1e-9, abs=1e-12)
        assert row["peak_command"] == pytest.approx(scalar["peak_command"], rel=1e-9)


def test_a_batch_refuses_variants_that_differ_in_structure() -> None:
    a = config.load("case2")
    b = config.load("case2", overrides=["control.period=0.01"])
    with pytest.raises(ValueError, match="control.period"):
        simulate_batch([a, b])
    # A fixed key in a section that also holds batchable ones (plant.mass is batchable), in a
    # later variant: named with its index.
    c = config.load("case2", overrides=["plant.integrator=euler", "plant.mass=30"])
    with pytest.raises(ValueError, match=r"variant 2: plant.integrator differs from variant 0"):
        simulate_batch([a, config.load("case2", overrides=["plant.mass=30"]), c])
    with pytest.raises(ValueError, match=r"variant 1: plan.duration differs"):
        simulate_batch([a, config.load("case2", overrides=["plan.duration=12"])])


def test_the_mass_sweep_stays_stable_and_finite() -> None:
    base = config.load("case2")
    cfgs = []
    for scale in np.linspace(0.2, 2.0, 10):
        cfg = copy.deepcopy(base)
        cfg["robot"]["mass"] *= scale
        cfg["robot"]["inertia"] *= scale
        cfgs.append(cfg)
    rows = simulate_batch(cfgs)
    for row in rows:
        assert row["finite"]
        assert row["measures"]["plan"]["norm"]["epae"] < 0.06
        assert row["peak_command"] < base["limits"]["wheel_torque"]


def test_a_sweep_over_structural_keys_equals_scalar_runs() -> None:
    cfgs = [
        config.load("case2", overrides=o)
        for o in (["control.period=0.01"], [], ["control.period=0.01", "robot.mass=30"],
                  ["plan.duration=12"])
    ]
    rows = simulate_sweep(cfgs)
    for cfg, row in zip(cfgs, rows):
        want = simulate(cfg).summary()["measures"]["plan"]["norm"]
        assert row["measures"]["plan"]["norm"] == pytest.approx(want, rel=1e-9)
