"""Whether memory grows over a soak, judged from one sample per run (RSS or the traced total).

A leak grows with every run. A process also grows once in a while for good and then stays: the
interpreter's table of interned strings doubles under churn, the allocator keeps a new arena.
A least-squares slope cannot tell the two apart (one 1 MB step reads as a steady trend), so the
runs after a warm-up are cut into quarters, and memory is *growing* when the median of every
quarter is above the median of the quarter before by more than a tolerance: a steady leak rises
in each quarter, a one-off step in one. The smallest steady leak a soak can see is then
``4 * tolerance / measured runs`` per run.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

QUARTERS = 4
MIN_RUNS = 2 * QUARTERS  # fewer measured runs than this: not judged


@dataclass(frozen=True)
class Growth:
    """The verdict on one series of per-run samples (all in the samples' unit)."""

    warmup_runs: int
    measured_runs: int
    tolerance: float
    quarter_medians: tuple[float, ...]
    rises: tuple[float, ...]  # quarter median minus the previous quarter's
    slope_per_run: float | None  # least squares over the measured runs, for reference
    largest_step: float  # the largest rise from one run to the next (measured runs)
    largest_step_after_run: int | None  # index of the run before that step
    growing: bool | None  # None: too few runs to judge

    @property
    def smallest_visible_leak_per_run(self) -> float | None:
        """A steady leak of at least this much per run is reported as growing."""
        if self.measured_runs < MIN_RUNS:
            return None
        # Quarter medians lie a quarter of the runs apart: a leak L rises L * runs / 4 in each.
        return QUARTERS * self.tolerance / self.measured_runs

    def as_dict(self) -> dict[str, object]:
        return {
            "growing": self.growing,
            "warmup_runs": self.warmup_runs,
            "measured_runs": self.measured_runs,
            "tolerance": self.tolerance,
            "quarter_medians": list(self.quarter_medians),
            "rises": list(self.rises),
            "slope_per_run": self.slope_per_run,
            "largest_step": self.largest_step,
            "largest_step_after_run": self.largest_step_after_run,
            "smallest_visible_leak_per_run": self.smallest_visible_leak_per_run,
        }


def assess(samples: Sequence[float], tolerance: float, warmup: float = 0.1) -> Growth:
    """Judge ``samples`` (one per run, in run order); the first ``warmup`` fraction is skipped."""
    if tolerance < 0 or not 0.0 <= warmup < 1.0:
        raise ValueError("tolerance must be >= 0 and warmup in [0, 1)")
    y = np.asarray(samples, dtype=float)
    if not np.all(np.isfinite(y)):
        raise ValueError("memory samples must be finite")
    skip = min(len(y), max(1, int(len(y) * warmup))) if len(y) else 0
    m = y[skip:]
    n = len(m)
    step, after = 0.0, None
    if n >= 2:
        d = np.diff(m)
        i = int(np.argmax(d))
        step, after = float(d[i]), skip + i
    slope = float(np.polyfit(np.arange(n, dtype=float), m, 1)[0]) if n >= 3 else None
    if n < MIN_RUNS:
        return Growth(skip, n, tolerance, (), (), slope, step, after, None)
    medians = tuple(float(np.median(q)) for q in np.array_split(m, QUARTERS))
    rises = tuple(b - a for a, b in itertools.pairwise(medians))
    return Growth(skip, n, tolerance, medians, rises, slope, step, after,
                  all(r > tolerance for r in rises))
