"""Variants of the loop compared in one run, in rounds so that the shared machine's noise falls
on all alike: a baseline and a variant alternate their order (B V, V B, ...) and the loop's
lateness is pooled per side (`tools/bench log`, `tools/bench goals`); the options of the
benchmarks that run the loop in rounds (also `tools/bench live`)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

import numpy as np

from hil.rt import LoopStats

BASELINE = "baseline"

# One run: (index of the run from 0, BASELINE or the variant's name) -> the loop's statistics
# and what else the run reports.
Run = Callable[[int, str], tuple[LoopStats, dict[str, Any]]]


def lateness_figures(lateness_ns: np.ndarray, misses: int) -> dict[str, Any]:
    """Cycles, misses and the lateness's p50, p99 and max [us] of a loop's cycles."""
    p50, p99 = np.percentile(lateness_ns, [50, 99])
    return {"cycles": int(lateness_ns.size), "misses": misses, "lateness_p50_us": p50 / 1e3,
            "lateness_p99_us": p99 / 1e3, "lateness_max_us": float(lateness_ns.max()) / 1e3}


def alternate(rounds: int, variant: str,
              run: Run) -> tuple[dict[str, dict[str, Any]], list[dict[str, Any]]]:
    """``run`` the baseline and ``variant`` once in each of ``rounds`` rounds, in alternating
    order. Returns the lateness figures of each side's cycles pooled, and per round each
    side's figures with what its run reported."""
    sides = (BASELINE, variant)
    lateness: dict[str, list[np.ndarray]] = {side: [] for side in sides}
    misses = dict.fromkeys(sides, 0)
    rows = []
    for i in range(rounds):
        row: dict[str, Any] = {}
        for side in sides if i % 2 == 0 else sides[::-1]:
            stats, info = run(2 * i + len(row), side)
            lateness[side].append(stats.lateness_ns())
            misses[side] += stats.misses
            row[side] = {**lateness_figures(stats.lateness_ns(), stats.misses), **info}
        rows.append(row)
    loop = {side: lateness_figures(np.concatenate(lateness[side]), misses[side])
            for side in sides}
    return loop, rows


def ratios_to_baseline(loop: dict[str, dict[str, Any]], variant: str) -> dict[str, float]:
    """The variant's lateness p50, p99 and max over the baseline's. Below a microsecond the
    spin absorbs everything: such figures count as one microsecond."""
    return {k: max(1.0, loop[variant][f"lateness_{k}_us"])
            / max(1.0, loop[BASELINE][f"lateness_{k}_us"]) for k in ("p50", "p99", "max")}


def add_round_options(parser: argparse.ArgumentParser, seconds: float, seconds_help: str,
                      rounds_help: str) -> None:
    """``--seconds`` (default ``seconds``), ``--rounds`` (default 3) and ``--period``."""
    parser.add_argument("--seconds", type=float, default=seconds,
                        help=f"{seconds_help} ({seconds:g})")
    parser.add_argument("--rounds", type=int, default=3, help=f"{rounds_help} (3)")
    parser.add_argument("--period", type=float, default=0.005, help="loop period [s] (0.005)")
