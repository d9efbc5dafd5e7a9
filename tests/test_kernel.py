"""The compiled kernel's rows equal the numpy batch's (the reference) to 1e-9."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from variants import variants

from hil import config
from hil.batch import COLUMNS, param_matrix
from hil.simulate import batch_columns, simulate, simulate_batch

pytest.importorskip("numba")

MEASURES = [c for c in COLUMNS if c != "finite"]


CHANGES = [
    {},
    {"robot.mass": 8.0, "robot.inertia": 0.12},  # the model wrong, the truth fixed
    {"robot.cm_offset": 0.12, "plant.cm_offset": -0.02},
    {"plant.half_track": 0.21, "plant.wheel_radius": 0.08, "control.gains.k0": 2.0,
     "control.gains.k2": 4.0},
    {"limits.wheel_torque": 0.1, "initial_offset.phi": 0.2},  # saturated the whole way
    {"limits.wheel_speed": 3.0, "initial_offset.x": 0.05, "initial_offset.y": -0.04},
    {"control.v_min": 0.2, "control.rest_damping": 1.0},  # its own hand-over to the rest law
    {"plant.mass": 35.0, "plant.inertia": 0.9},  # the truth heavier than the model
]


def _assert_rows_equal(kernel: np.ndarray, reference: np.ndarray) -> None:
    assert kernel.shape == reference.shape
    np.testing.assert_array_equal(kernel[:, COLUMNS.index("finite")],
                                  reference[:, COLUMNS.index("finite")])
    for j, name in enumerate(COLUMNS):
        np.testing.assert_allclose(kernel[:, j], reference[:, j], rtol=1e-9, atol=1e-12,
                                   err_msg=name)


@pytest.mark.parametrize("model", ["dynamic", "kinematic"])
@pytest.mark.parametrize(("integrator", "substeps"), [("euler", 1), ("rk4", 4), ("euler", 3)])
def test_kernel_rows_equal_the_numpy_batch(model: str, integrator: str, substeps: int) -> None:
    base = config.load("case2", overrides=[f"control.model={model}",
                                            f"plant.integrator={integrator}",
                                            f"plant.substeps={substeps}"])
    cfgs = variants(base, CHANGES)
    params = param_matrix(cfgs)
    _assert_rows_equal(batch_columns(base, params, "kernel"),
                       batch_columns(base, params, "numpy"))


@pytest.mark.parametrize("case", ["case1", "rest"])
def test_kernel_rows_equal_on_other_cases(case: str) -> None:
    base = config.load(case)
    params = param_matrix(variants(base, CHANGES))
    _assert_rows_equal(batch_columns(base, params, "kernel"),
                       batch_columns(base, params, "numpy"))


def test_kernel_rows_equal_scalar_runs() -> None:
    """Against the scalar run of each variant too, v_min differing between them (each variant
    hands over to the rest law at its own v_min, as its scalar run does)."""
    base = config.load("case2", overrides=["plant.integrator=euler", "plant.substeps=1"])
    cfgs = variants(base, [{}, {"control.v_min": 0.3}, {"control.v_min": 0.02,
                                                         "robot.mass": 30.0}])
    rows = simulate_batch(cfgs, engine="kernel")
    for cfg, row in zip(cfgs, rows):
        want = simulate(cfg).summary()
        for span in ("plan", "run"):
            for out in ("x", "y", "norm"):
                assert row["measures"][span][out] == pytest.approx(
                    want["measures"][span][out], rel=1e-9, abs=1e-12)
        assert row["peak_command"] == pytest.approx(want["peak_command"], rel=1e-9)
        assert row["final"] == pytest.approx({k: float(v) for k, v in want["final"].items()},
                                             rel=1e-9, abs=1e-12)


def test_a_variant_that_diverges_is_flagged_alike() -> None:
    """Gains far out of the stable region: non-finite or huge states, same flags and values."""
    base = config.load("case2", overrides=["control.model=kinematic"])
    cfgs = variants(base, [{}, {"control.gains.k0": 5e4, "control.gains.k1": 1e-3,
                                 "limits.wheel_speed": 1e4}])
    params = param_matrix(cfgs)
    kern, ref = batch_columns(base, params, "kernel"), batch_columns(base, params, "numpy")
    np.testing.assert_array_equal(np.isfinite(kern), np.isfinite(ref))
    ok = np.isfinite(ref)
    np.testing.assert_allclose(kern[ok], ref[ok], rtol=1e-9, atol=1e-12)


def test_blocks_of_any_size_give_the_same_rows() -> None:
    """Variants are run in lockstep blocks: a partial last block, and many blocks."""
    base = config.load("case2", overrides=["plant.integrator=euler", "plant.substeps=1"])
    params = np.repeat(param_matrix([base]), 131, axis=0)
    params[:, 0] *= np.linspace(0.5, 1.5, 131)
    whole = batch_columns(base, params, "kernel")
    parts = np.vstack([batch_columns(base, params[a:b], "kernel")
                       for a, b in ((0, 1), (1, 70), (70, 131))])
    np.testing.assert_array_equal(whole, parts)


def test_the_kernel_refuses_what_it_does_not_cover_and_auto_falls_back() -> None:
    from hil import kernel

    base = config.load("case2")
    assert kernel.not_covered(base) is None
    # A term of a newer plant model that the kernel does not integrate: refused when on.
    extended = copy.deepcopy(base)
    extended["plant"]["friction"] = {"viscous": 0.3}
    assert "plant.friction.viscous" in str(kernel.not_covered(extended))
    extended["plant"]["friction"] = {"viscous": 0.0}
    assert kernel.not_covered(extended) is None
    # The dynamic controller's friction feed-forward: the numpy batch runs it, the kernel not.
    fed = config.load("case2", overrides=["robot.friction.coulomb=0.05"])
    assert "robot.friction" in str(kernel.not_covered(fed))
    np.testing.assert_array_equal(batch_columns(fed, param_matrix([fed]), "auto"),
                                  batch_columns(fed, param_matrix([fed]), "numpy"))
    routed = config.load("route") if (config.CASES_DIR / "route.yaml").exists() else None
    if routed is not None:
        assert kernel.not_covered(routed) is not None
        with pytest.raises(ValueError, match="kernel cannot run"):
            batch_columns(routed, param_matrix([routed]), "kernel")
        auto = batch_columns(routed, param_matrix([routed]), "auto")
        np.testing.assert_array_equal(auto, batch_columns(routed, param_matrix([routed]),
                                                          "numpy"))
