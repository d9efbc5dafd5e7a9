"""``hil sim``: one case in closed loop, offline."""

from __future__ import annotations

import argparse
from typing import Any

from ..config import public
from ..core.feasibility import Feasibility, check, fit_duration
from ..core.params import body_params, control_period
from ..core.planner import Plan
from ..core.setup import build_plan
from ..errors import UsageError
from ..outputs import add_overwrite_argument, check_outputs, replacing
from ..simulate import simulate
from .common import (
    add_config_arguments,
    chosen_parameters,
    emit_json,
    info,
    load_config,
    measures_table,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument("--plot", metavar="FILE.png", help="draw the run against its plan")
    p.add_argument(
        "--log",
        metavar="FILE.mcap",
        help="write the run as a session log (reference, state, commands, scene, events)",
    )
    p.add_argument(
        "--fit",
        action="store_true",
        help="stretch the manoeuvre time until the plan fits the limits",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="run a plan even if it exceeds the limits (commands will saturate); also "
        "replaces existing --plot and --log files",
    )
    add_overwrite_argument(p)


def plan_feasibility(cfg: dict[str, Any], plan: Plan) -> Feasibility:
    lim = cfg["limits"]
    return check(
        plan,
        body_params(cfg["robot"]),
        lim["wheel_torque"],
        lim["wheel_speed"],
        lim["plan_fraction"],
        cfg["control"]["v_min"],
        control_period(cfg),
    )


def ensure_feasible(cfg: dict[str, Any], fit: bool, force: bool) -> Feasibility:
    """Refuse (or with ``fit`` stretch) a plan the motors cannot follow. Mutates cfg on fit.
    A route is planned within the limits (or refused, naming the pose) by hil.core.route."""
    if cfg.get("route") is not None:
        from ..core.route import RouteError

        try:
            return plan_feasibility(cfg, build_plan(cfg))
        except RouteError as e:
            raise UsageError(f"{cfg.get('_sources', {}).get('case', 'case')}: route: {e}") from None
    feas = plan_feasibility(cfg, build_plan(cfg))
    if feas.ok or force:
        return feas

    def build(duration: float) -> Plan:
        return build_plan({**cfg, "plan": {**cfg["plan"], "duration": duration}})

    fitted = fit_duration(build, lambda p: plan_feasibility(cfg, p), cfg["plan"]["duration"])
    if fit and fitted is not None:
        info(
            f"plan stretched from {cfg['plan']['duration']:g} s to {fitted:.3g} s to fit the limits"
        )
        cfg["plan"]["duration"] = fitted
        return plan_feasibility(cfg, build_plan(cfg))
    hint = (
        f"rerun with --fit to stretch the manoeuvre to {fitted:.3g} s"
        if fitted is not None
        else "no manoeuvre time up to 20x fits: raise the limits"
    )
    raise UsageError(f"{feas.worst().describe()}; {hint}, or --force to run it anyway")


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args)
    files = {"--plot": args.plot, "--log": args.log}
    check_outputs(args, cfg, files, ["plot", "log"])
    if args.plot:
        from ..plots import check_format

        check_format(args.plot)
    feas = ensure_feasible(cfg, args.fit, args.force)
    result = simulate(cfg)
    summary = result.summary()
    info(f"{cfg['name']}: {cfg['description']}")
    info(chosen_parameters(cfg))
    info(measures_table(summary["measures"]))
    f = summary["final"]
    info(
        f"end at t = {summary['t_run_end']:.2f} s: x = {f['x']:.4f} m, y = {f['y']:.4f} m, "
        f"v = {f['v']:.2e} m/s, w = {f['w']:.2e} rad/s "
        f"({'at rest' if summary['at_rest'] else 'moving'}); peak command "
        f"{summary['peak_command']:.3g}, saturated "
        f"{100 * summary['saturated_fraction']:.1f} % of samples"
    )
    if args.plot:
        from ..plots import plot_run

        with replacing(args.plot) as tmp:
            plot_run(result, tmp, title=f"{cfg['name']} ({cfg['control']['model']} controller)")
        info(f"plot written to {args.plot}")
    if args.log:
        from ..sessionlog.offline import write_sim_log

        with replacing(args.log) as tmp:
            write_sim_log(tmp, public(cfg), result, {"measures": summary["measures"]})
        info(f"log written to {args.log}")
    if args.json:
        emit_json({"parameters": public(cfg), "feasibility": feas.as_dict(), **summary})
    return 0
