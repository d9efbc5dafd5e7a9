"""``hil plant``: the simulated robot on a bus: every configured wheel driver, emulated, and the
robot's dynamics (the ``plant.*`` truth). Runs until SIGINT/SIGTERM (or ``--duration``)."""

from __future__ import annotations

import argparse
import threading

from ..bridge.bus import BUS_HELP, open_bus, resolve
from ..bridge.plant import Plant
from ..bridge.plant_loop import serve
from ..bridge.wheels import node_filters
from ..config import public
from ..core.params import control_period
from ..faults.cli import add_faults_argument, describe, fault_plan, with_faults
from ..live.cli import add_live_arguments, live_session
from ..live.server import PLANT_TOPICS
from ..rt.signals import stop_on_signals
from ..sessionlog.records import fanout
from .common import add_config_arguments, emit_json, info, load_config
from .logs import add_log_argument, check_logs, open_log, results


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument("--bus", help=BUS_HELP)
    p.add_argument(
        "--duration",
        type=float,
        metavar="SECONDS",
        help="stop after this long (default: run until SIGINT/SIGTERM)",
    )
    p.add_argument("--quiet", action="store_true", help="no driver events on stderr")
    add_log_argument(p, "the plant's truth, its frames and its events")
    p.add_argument("--force", action="store_true", help="replace an existing --log file")
    add_faults_argument(p)
    add_live_arguments(p)


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args)
    check_logs(args, cfg)
    spec = resolve(args.bus, cfg)
    plant = Plant.from_config(cfg)
    faults = fault_plan(args, cfg)
    wheels = [emulated.wheel for emulated in plant.wheels]
    log = None
    if args.log:
        log = open_log(args.log, cfg, "hil plant",
                       {"command": "hil plant", "case": cfg.get("name"), "bus": spec.as_dict()},
                       args)
    try:
        bus = open_bus(spec, node_filters(wheels, cfg))
    except BaseException:
        if log is not None:
            log.close()
        raise
    bus, injector = with_faults(faults, plant, bus)
    stop = threading.Event()
    x, y, phi, *_ = plant.truth.state
    info(
        f"plant on {spec}: {', '.join(w.label for w in wheels)}; robot at x = {x:.3f} m, "
        f"y = {y:.3f} m, phi = {phi:.3f} rad; step {plant.physics_step * 1000:g} ms "
        f"({cfg['plant']['integrator']}); stop with Ctrl-C"
    )
    if injector is not None:
        info(f"plant: {describe(faults)}")
    try:
        with stop_on_signals(stop), live_session(args, PLANT_TOPICS, "hil plant") as live:
            stats = serve(
                bus,
                plant,
                stop,
                duration=args.duration,
                on_event=None if args.quiet else (lambda text: info(f"plant: {text}")),
                log=fanout(log, live.sink("plant", trail="truth") if live else None),
                truth_period=control_period(cfg),
            )
            live_summary = live.summary() if live else None
    finally:
        bus.shutdown()
        if log is not None:
            log.log_metadata("results", results(plant.summary(), 0))
            log.close()
    summary = plant.summary()
    t = summary["truth"]
    info(
        f"plant stopped after {stats.elapsed_s:.2f} s: truth x = {t['x']:.4f} m, "
        f"y = {t['y']:.4f} m, phi = {t['phi']:.4f} rad, v = {t['v']:.2e} m/s; frames in "
        f"{summary['frames_in']}, out {summary['frames_out']}; watchdog trips "
        f"{summary['watchdog_trips']}"
    )
    if args.log:
        info(f"log written to {args.log}")
    if args.json:
        emit_json(
            {
                "parameters": public(cfg),
                "bus": spec.as_dict(),
                **summary,
                "serve": {
                    "elapsed_s": stats.elapsed_s,
                    "wakeups": stats.wakeups,
                    "send_failed": stats.send_failed,
                    "max_step_lag_s": stats.max_step_lag_s,
                },
                "events": [{"t": e.time, "text": e.text} for e in plant.events],
                "faults": injector.summary() if injector is not None else None,
                **({"live": live_summary} if live_summary else {}),
            }
        )
    return 0
