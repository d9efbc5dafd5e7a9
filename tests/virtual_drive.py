"""The bridge in this process on python-can's virtual bus, against a plant thread (conftest's
``plant_thread``): a drive built and run once, and the checks its runs over ODrive and CiA 402
share."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from hil import config
from hil.bridge.bus import BusSpec, open_bus
from hil.bridge.drive import Drive, DriveFault, DriveOptions

# The plant thread shares this (busy, two-CPU) machine with the loop: a thread starved for
# a hundred ms is not a silent driver.
LENIENT = 0.25


def make_drive(spec: BusSpec, case: str, overrides: list[str], bus: can.BusABC,
               robot: str | Path | None = None, **options: float) -> Drive:
    """A drive of ``case`` on ``bus`` with the drive options of its configuration and
    ``options`` (the feedback timeout LENIENT unless given)."""
    cfg = config.load(case, robot, overrides)
    options.setdefault("feedback_timeout", LENIENT)
    return Drive(cfg, bus, spec, DriveOptions.from_config(cfg, **options))


def drive_once(spec: BusSpec, case: str, overrides: list[str], robot: str | Path | None = None,
               **options: float) -> Drive:
    """:func:`make_drive` run to its end on a bus of its own (a fault ends it too)."""
    bus = open_bus(spec)
    try:
        drive = make_drive(spec, case, overrides, bus, robot, **options)
        with contextlib.suppress(DriveFault):
            drive.session()
    finally:
        bus.shutdown()
    return drive


def assert_completed_at_rest(drive: Drive, truth: dict[str, float]) -> dict[str, Any]:
    """The run completed without a fault, the plant's ``truth`` at rest within 2 cm of where
    the reference ended; returns the drive's summary."""
    s = drive.summary()
    assert s["completed"] and s["fault"] is None, s["fault"]
    end = drive.ref[0][-1], drive.ref[4][-1]
    assert np.hypot(truth["x"] - end[0], truth["y"] - end[1]) < 0.02
    assert s["end_error_m"] < 0.02
    assert abs(truth["v"]) < 5e-3 and abs(truth["w"]) < 5e-3
    return s


def assert_tracks_offline(drive: Drive, sim: Any) -> None:
    """The estimated path within 3 mm RMS of the offline run ``sim`` (hil.simulate's result of
    the same configuration), and the paper's measures within 3 mm of its."""
    s = drive.summary()
    k = drive.record.indices()
    dev = np.hypot(
        drive.record.column("x") - sim.state[0, k], drive.record.column("y") - sim.state[1, k]
    )
    assert np.sqrt(np.mean(dev**2)) < 3e-3, f"max {dev.max()}"
    for span in ("plan", "run"):
        for out in ("x", "y", "norm"):
            assert s["measures"][span][out]["rmse"] == pytest.approx(
                sim.measures[span][out]["rmse"], abs=3e-3
            )
