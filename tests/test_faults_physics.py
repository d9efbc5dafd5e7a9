"""Physics faults without a bus: the injector changes what the plant's truth integrates."""

from __future__ import annotations

import pytest

from hil import config
from hil.bridge.plant import Plant
from hil.faults.inject import FaultInjector
from hil.faults.spec import configured_nodes, parse


def plant_with(schedule: list[dict[str, object]]) -> tuple[Plant, FaultInjector]:
    cfg = config.load("rest")
    plant = Plant.from_config(cfg)
    plan = parse({"clock": "plant", "schedule": schedule}, "test", configured_nodes(cfg))
    return plant, FaultInjector(plan, plant)


def speed_after_one_step(plant: Plant, torque: float) -> float:
    """Forward speed after one step from rest with equal wheel torques."""
    plant.truth.state = (0.0, 0.0, 0.0, 0.0, 0.0)
    plant.truth.step(torque, torque)
    return plant.truth.state[3]


def test_model_mismatch_changes_the_truth_for_its_window_only() -> None:
    plant, inj = plant_with([
        {"kind": "model_mismatch", "start": 0.5, "duration": 1.0, "mass_scale": 2.0,
         "inertia_scale": 3.0, "cm_offset": 0.08},
    ])
    base = plant.truth.params
    r, step, tau = base.wheel_radius, plant.truth.physics_step, 0.4
    inj.update(10.0)  # the plant clock's origin
    assert plant.truth.params is base
    # From rest with equal torques w stays 0, so m v' = 2 tau / r exactly: v(h) = 2 tau h / (r m).
    assert speed_after_one_step(plant, tau) == pytest.approx(2 * tau * step / (r * base.mass))
    inj.update(10.6)
    p = plant.truth.params
    assert (p.mass, p.inertia, p.cm_offset) == pytest.approx(
        (2.0 * base.mass, 3.0 * base.inertia, 0.08))
    assert (p.wheel_radius, p.half_track) == (base.wheel_radius, base.half_track)
    assert speed_after_one_step(plant, tau) == pytest.approx(2 * tau * step / (r * 2.0 * base.mass))
    inj.update(11.6)
    assert plant.truth.params == base
    texts = [e.text for e in plant.events]
    assert any("fault 0: model_mismatch (mass_scale 2, inertia_scale 3, cm_offset 0.08)" in t
               for t in texts), texts
    assert any("fault 0: model_mismatch ends" in t for t in texts)


def test_overlapping_mismatches_compose_in_schedule_order() -> None:
    plant, inj = plant_with([
        {"kind": "model_mismatch", "start": 0.0, "duration": 2.0, "mass_scale": 2.0,
         "cm_offset": 0.1},
        {"kind": "model_mismatch", "start": 1.0, "duration": 2.0, "mass_scale": 1.5,
         "cm_offset": -0.02},
    ])
    base = plant.truth.params
    inj.update(0.0)
    assert plant.truth.params.mass == pytest.approx(2.0 * base.mass)
    inj.update(1.5)
    assert plant.truth.params.mass == pytest.approx(3.0 * base.mass)
    assert plant.truth.params.cm_offset == pytest.approx(-0.02)
    inj.update(2.5)  # the first ended: the second alone
    assert plant.truth.params.mass == pytest.approx(1.5 * base.mass)
    assert plant.truth.params.inertia == pytest.approx(base.inertia)
    inj.update(3.5)
    assert plant.truth.params == base


def test_mismatch_and_torque_faults_together() -> None:
    plant, inj = plant_with([
        {"kind": "model_mismatch", "start": 0.0, "mass_scale": 2.0},
        {"kind": "torque_saturation", "start": 0.0, "limit": 0.1},
    ])
    base = plant.truth.params
    inj.update(0.0)
    inj.update(0.1)
    step = plant.truth.physics_step
    # 0.4 N m asked, 0.1 delivered, on twice the mass.
    v = speed_after_one_step(plant, 0.4)
    assert v == pytest.approx(2 * 0.1 * step / (base.wheel_radius * 2.0 * base.mass))
