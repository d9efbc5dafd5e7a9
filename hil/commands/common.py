"""Arguments and output shared by the sub-commands."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np

from .. import config
from ..core.params import control_period


def add_config_arguments(p: argparse.ArgumentParser, *, path: bool = True) -> None:
    """The case, the robot file and its overrides, the model, ``--json``; with ``path``,
    ``--path FILE.csv`` too (every command that runs a plan)."""
    p.add_argument(
        "--case",
        help="case by name (case1, case2, rest, route) or YAML file (default: case2; with "
        "--path: rest, the robot standing at the path's start)",
    )
    add_robot_arguments(p, "robot.mass=25")
    p.add_argument(
        "--model",
        choices=("dynamic", "kinematic"),
        help="controller model (same as --set control.model=...)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    if path:
        p.add_argument("--path", metavar="FILE.csv",
                       help="drive a path planner's output instead of the case's plan: columns "
                            "x, y and optionally t, smoothed and timed within the limits as a "
                            "route")


def add_robot_arguments(p: argparse.ArgumentParser, example: str) -> None:
    """``--config FILE`` and ``--set KEY=VALUE`` (``example``: an override for the help)."""
    p.add_argument(
        "--config", metavar="FILE", help="robot configuration YAML (default: config/robot.yaml)"
    )
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help=f"override a configuration value, e.g. --set {example} (repeatable)")


# Goals and no case: the route the drive stands on at the origin until the first goal.
STAND = [{"x": 0.0, "y": 0.0, "phi": 0.0}]

def load_config(args: argparse.Namespace) -> dict[str, Any]:
    overrides = list(args.overrides)
    if args.model:
        overrides.append(f"control.model={args.model}")
    path = getattr(args, "path", None)
    stand = args.case is None and not path and getattr(args, "goals", None)
    if args.case is None:
        args.case = "rest" if path or stand else "case2"
    cfg = config.load(args.case, args.config, overrides, getattr(args, "faults", None))
    if stand:  # goals and no case: stand at rest at the origin until the first goal
        cfg["route"] = [dict(p) for p in STAND]
        cfg.pop("plan", None)
    if path:
        from ..pathfile import use_path

        use_path(path, cfg)
        cfg["_sources"]["path"] = path
    return cfg


def chosen_parameters(cfg: Mapping[str, Any]) -> str:
    """The values the paper leaves open, for printing with every result."""
    r, c = cfg["robot"], cfg["control"]
    if cfg.get("route") is not None:
        span = f"route of {len(cfg['route'])} poses"
    elif cfg.get("plan") is not None:
        span = f"tf - t0 = {cfg['plan']['duration']} s"
    else:
        span = "no plan (goals while driving)"
    return (
        f"r = {r['wheel_radius']} m, b = {r['half_track']} m, d = {r['cm_offset']} m, "
        f"m0 = {r['mass']} kg, I0 = {r['inertia']} kg m^2, {span}, "
        f"period = {control_period(cfg) * 1000:g} ms, model = {c['model']}"
    )


def _plain(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def emit_json(obj: Mapping[str, Any]) -> None:
    json.dump(_plain(obj), sys.stdout, indent=2)
    sys.stdout.write("\n")


def info(text: str) -> None:
    print(text, file=sys.stderr)


def measures_table(m: Mapping[str, Any]) -> str:
    """RMSE, MAE and EPAE of x, y and the norm over [t0, tf] and the whole run; columns as wide
    as their widest number (a 12 km error does not run into the next column)."""
    from ..texttable import table

    rows = [[label if out == "x" else "", out,
             *(f"{m[span][out][k]:.5f}" for k in ("rmse", "mae", "epae"))]
            for span, label in (("plan", "[t0, tf]"), ("run", "whole run")) if span in m
            for out in ("x", "y", "norm")]
    return table(["", "", "RMSE [m]", "MAE [m]", "EPAE [m]"], rows)


class Progress:
    """A one-line progress bar on stderr, redrawn at most every percent."""

    def __init__(self, label: str, enabled: bool = True) -> None:
        # Redrawing with \r only makes sense on a terminal; logs and pipes get no bar.
        self.label, self.shown = label, -1
        self.enabled = enabled and sys.stderr.isatty()

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or total <= 0:
            return
        pct = int(100 * done / total)
        if pct == self.shown:
            return
        self.shown = pct
        bar = "#" * (pct // 4) + "." * (25 - pct // 4)
        end = "\n" if done >= total else ""
        print(f"\r{self.label} [{bar}] {pct:3d}%", end=end, file=sys.stderr, flush=True)


def feedback_latency_text(loop: Mapping[str, Any]) -> str:
    """The feedback-to-command latency of a run's loop figures, as one clause."""
    n = loop.get("feedback_latency_cycles") or 0
    if not n:
        return "feedback to command: not measured"
    return (f"feedback to command p50 {loop['feedback_latency_p50_s'] * 1e6:.0f} us, p99 "
            f"{loop['feedback_latency_p99_s'] * 1e6:.0f} us ({n} cycles)")
