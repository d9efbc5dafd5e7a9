"""``hil probe``: listen to a bus without sending anything, and report the drivers on it.

Reports each driver node heard, as its driver kind recognises and decodes it (node id, protocol,
firmware or state, errors, message rates), ids nobody configured, configured nodes that stayed
silent, and the bus load at the configured bitrate. Exit status 0 when every configured wheel
answered, 3 when one did not.
"""

from __future__ import annotations

import argparse
import threading
import time

from ..bridge.bus import BUS_HELP, open_bus, resolve
from ..bridge.census import Census
from ..bridge.wheels import SIDES, configured_wheels
from ..errors import UsageError
from ..rt.signals import stop_on_signals
from .common import add_robot_arguments, emit_json, info, load_config

EXIT_MISSING = 3


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bus", help=BUS_HELP)
    p.add_argument(
        "--duration", type=float, default=1.0, metavar="SECONDS", help="listen this long (1.0)"
    )
    add_robot_arguments(p, "bus.bitrate=1000000")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def run(args: argparse.Namespace) -> int:
    if not (args.duration > 0):
        raise UsageError(f"--duration {args.duration}: must be > 0")
    args.case, args.model = "case2", None  # the robot file is what matters here
    cfg = load_config(args)
    spec = resolve(args.bus, cfg)
    configured: dict[str, dict[int, str]] = {}
    for side in SIDES:
        w = cfg["wheels"][side]
        configured.setdefault(w["driver"], {})[w["node_id"]] = f"{side} wheel ({w['driver']})"
    census = Census(configured, configured_wheels(cfg))
    bus = open_bus(spec)  # no filters: everything on the bus is of interest
    stop = threading.Event()
    info(f"probe: listening on {spec} for {args.duration:g} s (sending nothing)")
    start = time.monotonic()
    try:
        with stop_on_signals(stop):
            end = start + args.duration
            while not stop.is_set():
                left = end - time.monotonic()
                if left <= 0:
                    break
                msg = bus.recv(timeout=min(left, 0.1))
                if msg is not None:
                    census.add(msg)
    finally:
        bus.shutdown()
    elapsed = min(time.monotonic() - start, args.duration)
    rep = census.report(elapsed, spec.bitrate)
    for d in rep["drivers"]:
        info(d["summary"])
    for u in rep["unexpected_ids"]:
        info(f"id {u['id']}: {u['count']} frames, {u['why']}")
    for m in rep["missing"]:
        info(f"node {m['node_id']:2d}: configured as {m['configured_as']}, not heard")
    load = rep["load"]
    info(
        f"{rep['frames']} frames in {elapsed:.2f} s; bus load {load['bits_per_s'] / 1000:.1f} "
        f"kbit/s ({100 * load['fraction']:.1f} % of {spec.bitrate} bit/s; at most "
        f"{100 * load['fraction_worst']:.1f} % with stuff bits)"
    )
    if args.json:
        emit_json({"bus": spec.as_dict(), **rep})
    return EXIT_MISSING if rep["missing"] else 0
