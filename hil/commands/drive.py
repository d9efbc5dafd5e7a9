"""``hil drive``: the real-time controller on a bus: arm the wheel drivers, run the case's plan on
the control period, bring the robot to rest, disarm.

Exit status: 0 the run completed; 2 bad input (arguments, configuration, a bus that cannot be
opened, a plan the limits refuse); 3 a driver ended the session (absent, refused to arm, fell
silent, left closed loop), named on stderr; 130 (SIGINT) or 143 (SIGTERM) stopped by a signal:
the first one while driving brings the robot to rest on a stop within ``limits.stop_decel``,
then disarms; a second SIGINT disarms at once.
"""

from __future__ import annotations

import argparse
import threading
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any, cast

from ..bridge.bus import BUS_HELP, BusSpec, open_bus, resolve
from ..bridge.drive import Drive, DriveFault, DriveOptions
from ..bridge.traffic import configured_load, refusal
from ..bridge.wheels import configured_wheels
from ..core.busload import MAX_LOAD, WARN_LOAD, BusLoad
from ..core.params import control_period
from ..live.cli import add_live_arguments, live_session
from ..live.server import DRIVE_TOPICS
from ..rt import RealtimeOptions
from ..rt.signals import Signals, stop_on_signals
from ..sessionlog.records import fanout
from .common import (
    add_config_arguments,
    chosen_parameters,
    emit_json,
    feedback_latency_text,
    info,
    load_config,
)
from .common import measures_table as table
from .goals import add_goal_arguments, check_goal_arguments, goal_session, on_drive_hooks
from .logs import add_log_argument, check_logs, open_log, results, writer_below_loop
from .sim import ensure_feasible

if TYPE_CHECKING:
    from ..sessionlog import SessionLog
    from ..sessionlog.records import RecordSink

EXIT_FAULT = 3
EXIT_INTERRUPTED = 130


def add_session_arguments(p: argparse.ArgumentParser) -> None:
    """What drive and demo share: configuration, bus, plan checks, real-time measures."""
    add_config_arguments(p)
    add_goal_arguments(p)
    p.add_argument("--bus", help=BUS_HELP)
    p.add_argument(
        "--fit", action="store_true", help="stretch the manoeuvre time until the plan fits"
    )
    p.add_argument("--force", action="store_true",
                   help="run a plan that exceeds the limits; also replaces an existing --log")
    p.add_argument(
        "--wait",
        type=float,
        metavar="SECONDS",
        help="how long to wait for the drivers' first heartbeats (default: bus.arm_timeout)",
    )
    rt = p.add_argument_group("real-time measures of the loop thread (each degrades to a warning)")
    rt.add_argument("--rt-priority", type=int, metavar="1..99", help="SCHED_FIFO priority")
    rt.add_argument("--cpu", metavar="LIST", help="pin the loop thread to CPUs, e.g. 1 or 2,3")
    rt.add_argument("--mlockall", action="store_true", help="lock the process's memory")
    rt.add_argument(
        "--gc",
        choices=("normal", "freeze", "disable"),
        default="freeze",
        help="garbage collector during the loop (default: freeze)",
    )


def realtime_options(args: argparse.Namespace) -> RealtimeOptions:
    cpus = None
    if args.cpu:
        try:
            cpus = [int(c) for c in args.cpu.split(",") if c.strip()]
        except ValueError:
            from ..errors import UsageError

            raise UsageError(f"--cpu {args.cpu}: expected CPU numbers, e.g. 1 or 2,3") from None
    try:
        return RealtimeOptions(
            sched_fifo_priority=args.rt_priority,
            cpu_affinity=cpus,
            mlockall=args.mlockall,
            gc=args.gc,
        )
    except ValueError as e:
        from ..errors import UsageError

        raise UsageError(str(e)) from None


def drive_options(cfg: Mapping[str, Any], args: argparse.Namespace, **kw: Any) -> DriveOptions:
    if args.wait is not None:
        kw.setdefault("wait_timeout", args.wait)
    return DriveOptions.from_config(cfg, realtime=realtime_options(args), **kw)


def run_session(
    cfg: Mapping[str, Any],
    spec: BusSpec,
    options: DriveOptions,
    stop: threading.Event,
    announce: Callable[[], None] | None = None,
    log: RecordSink | None = None,
    on_drive: Callable[[Drive], None] | None = None,
    signals: Signals | None = None,
    program: str = "hil drive",
) -> tuple[Drive, int]:
    """Open the bus, run the session, close the bus; the exit status the outcome deserves.
    ``announce`` prints the run's header once the bus is open (a bad bus stays one line).
    ``log``: where the drive's records go (not closed here). ``on_drive``: called with the
    drive before its session starts (the live view's control attaches there). ``signals``:
    the first SIGINT/SIGTERM is the controlled stop, and names the exit status (130, 143)."""
    configured_wheels(cfg)  # an unsupported driver is refused before the bus opens
    bus = open_bus(spec)
    if announce is not None:
        announce()
    try:
        drive = Drive(cfg, bus, spec, options, stop, info=lambda t: info(f"drive: {t}"), log=log,
                      request=signals.request if signals is not None else None,
                      reason=signals.describe if signals is not None else None)
        if on_drive is not None:
            on_drive(drive)
        # The kernel filters only now: they come from the hosts the Drive built.
        if spec.kernel_filters:
            bus.set_filters(cast(Any, drive.filters))
        try:
            drive.session()
        except DriveFault as e:
            info(f"{program}: fault: {e}")
            return drive, EXIT_FAULT
    finally:
        bus.shutdown()
    if drive.interrupted:
        info(f"{program}: interrupted ({drive.interruption()}); drivers disarmed")
        status = signals.exit_status if signals is not None else None
        return drive, status if status is not None else EXIT_INTERRUPTED
    return drive, 0


def check_bus_load(cfg: Mapping[str, Any], spec: BusSpec) -> BusLoad:
    """Before anything opens: the bus load the configuration needs; refused (exit 2) above
    what the bus can carry. :func:`header` prints it once the bus is open."""
    load = configured_load(cfg, spec.bitrate)
    if load.load > MAX_LOAD:
        raise refusal(load)
    return load


def header(cfg: Mapping[str, Any], spec: BusSpec, load: BusLoad | None = None) -> None:
    info(f"{cfg['name']}: {cfg['description']}")
    info(chosen_parameters(cfg))
    info(f"bus {spec}, {control_period(cfg) * 1000:g} ms loop")
    if load is not None:
        info(load.text())
        if load.load > WARN_LOAD:
            info(f"warning: the worst-case bus load {load.load:.0%} is above {WARN_LOAD:.0%}: "
                 "frames may be late by arbitration (docs/timing.md)")


def against(summary: Mapping[str, Any]) -> str:
    """What an end error is measured against (the reference at the run's last sample)."""
    ref = summary.get("end_reference")
    if not ref:
        return ""
    return (f"against the reference at t = {ref['t']:.2f} s (x = {ref['x']:.4f} m, "
            f"y = {ref['y']:.4f} m)")


def report(summary: Mapping[str, Any]) -> None:
    """The human summary of a drive on stderr."""
    if "measures" in summary and "plan" in summary["measures"]:
        info(table(summary["measures"]))
    elif "measures" in summary:
        run = summary["measures"]["run"]["norm"]
        info(f"whole run: RMSE {run['rmse']:.5f} m, MAE {run['mae']:.5f} m")
    if "final" in summary:
        f = summary["final"]
        info(
            f"estimated end at t = {summary['t_last']:.2f} s of {summary['t_run_end']:.2f} s: "
            f"x = {f['x']:.4f} m, y = {f['y']:.4f} m, v = {f['v']:.2e} m/s "
            f"({'at rest' if summary['at_rest'] else 'moving'}); end error "
            f"{100 * summary['end_error_m']:.2f} cm {against(summary)}"
        )
    loop = summary.get("loop")
    if loop and loop.get("cycles"):
        info(
            f"loop: {loop['cycles']} cycles of {loop['period_s'] * 1000:g} ms, lateness p50 "
            f"{loop['lateness_p50_s'] * 1e6:.0f} us, p99 {loop['lateness_p99_s'] * 1e6:.0f} us, "
            f"max {loop['lateness_max_s'] * 1e6:.0f} us; compute p99 "
            f"{loop['compute_p99_s'] * 1e6:.0f} us; misses {loop['misses']}; "
            + feedback_latency_text(loop)
        )
        for w in loop.get("warnings", []):
            info(f"loop: {w}")
    fr = summary["frames"]
    rejected = sum(fr["rejected"].values())
    info(
        f"frames: sent {fr['sent']}, received {fr['received']}, ignored {fr['ignored']}, "
        f"rejected {rejected}, send failed {fr['send_failed']}"
    )
    react = summary.get("reactions")
    if react:  # the reactions (hil.bridge.reactions): what the drive did about faults
        if rejected:
            info("rejected frames: " + ", ".join(f"{k} {v}" for k, v in fr["rejected"].items()))
        if react["held_cycles"] or react["zero_cycles"]:
            info(f"reactions: held the last command {react['held_cycles']} cycles, zero "
                 f"commands {react['zero_cycles']} cycles")
        for e in react["events"]:
            if e["level"] == "warning":  # errors: the fault line says it already
                info(f"event at {e['t']:.3f} s: {e['text']}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_session_arguments(p)
    add_log_argument(p, "every frame, reference, estimate, commands, loop timing, events")
    add_live_arguments(p, control=True)


def log_run(cfg: Mapping[str, Any], spec: BusSpec, command: str) -> dict[str, Any]:
    """The ``run`` metadata of a drive's log."""
    return {"command": command, "case": cfg.get("name"), "model": cfg["control"]["model"],
            "bus": spec.as_dict()}


@contextmanager
def drive_log(
    path: str | None, cfg: Mapping[str, Any], spec: BusSpec, command: str,
    args: argparse.Namespace,
) -> Iterator[SessionLog | None]:
    """The drive's session log at ``path`` (None or empty: no log), closed however the run
    ends."""
    if not path:
        yield None
        return
    log = open_log(path, cfg, "hil drive", log_run(cfg, spec, command), args)
    writer_below_loop(log, args)
    try:
        yield log
    finally:
        log.close()


def run(args: argparse.Namespace) -> int:
    check_goal_arguments(args)
    cfg = load_config(args)
    check_logs(args, cfg)
    feas = ensure_feasible(cfg, args.fit, args.force)
    spec = resolve(args.bus, cfg)
    load = check_bus_load(cfg, spec)
    stop, request = threading.Event(), threading.Event()
    with drive_log(args.log, cfg, spec, "hil drive", args) as log, \
            live_session(args, DRIVE_TOPICS, "hil drive", cfg) as live, \
            goal_session(args, cfg, "hil drive") as goals:
        options = drive_options(cfg, args, goals=goals, idle_timeout=args.idle_timeout)
        records = fanout(log, live.sink("drive") if live else None)
        with stop_on_signals(stop, request) as signals:
            drive, status = run_session(
                cfg, spec, options, stop, lambda: header(cfg, spec, load), records,
                on_drive=on_drive_hooks(live, stop, goals, "hil drive"), signals=signals)
        summary = drive.summary()
        if live is not None:
            summary["live"] = live.summary()
        if log is not None:
            log.log_metadata("results", results(summary, status))
    if args.log:
        info(f"log written to {args.log}")
    report(summary)
    if args.json:
        emit_json({**summary, "feasibility": feas.as_dict(), "bus_load": load.as_dict(),
                   "status": status})
    return status
