"""`tools/bench log`: what session logging costs the 5 ms loop, measured in one run.

The product's periodic loop (hil.rt.PeriodicLoop, its default real-time options) runs the same
control-like step each cycle, in rounds that alternate two variants (B L, L B, B L, ...) so that
the machine's noise falls on both alike:

  baseline   no logging;
  logging    a SessionLog open, and per cycle what the drive loop logs: 2 received and 2 sent
             frames, the reference, the state, the command and the loop timing (8 calls),
             each call timed on the loop thread.

Figures: each log call's cost on the loop thread (percentiles, by kind and overall, less the
timer's own cost), and the loop's lateness (p50/p99/max, misses) of all baseline cycles against
all logging cycles, and round by round.

Then the real thing (``--drive-rounds``, 0 to skip): the drive's own loop
(hil.bridge.drive.Drive, ``hil drive``'s default real-time options) against the simulated plant
in a thread on an in-process virtual bus, as ``hil demo`` runs them, the ``rest`` case with a
0.5 s settle time, alternately without logs and with both session logs open (the drive's: every
frame, reference, state, commands, loop timing, events; the plant's: truth, frames, events),
exactly what ``hil demo --log`` writes. Figures: lateness p50/p99/max and misses of each
variant's cycles (arming and plan), and the ratios logging / baseline (figures under 1 us count
as 1 us). The machine is shared and noisy: compare logging with the baseline of the same run.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from typing import Any, TextIO

import can
import numpy as np
from bench_rounds import add_round_options, alternate, ratios_to_baseline

from hil.rt import LoopStats, PeriodicLoop
from hil.sessionlog import LogReader, SessionLog

KINDS = ("frame", "reference", "state", "command", "loop")


def _percentiles(ns: list[int]) -> dict[str, float]:
    a = np.asarray(ns, dtype=np.float64)
    p50, p99, p999 = np.percentile(a, [50, 99, 99.9])
    return {"p50_us": p50 / 1e3, "p99_us": p99 / 1e3, "p999_us": p999 / 1e3,
            "max_us": float(a.max()) / 1e3, "calls": int(a.size)}


def _timer_cost_ns() -> float:
    clock = time.perf_counter_ns
    samples = []
    for _ in range(20000):
        a = clock()
        b = clock()
        samples.append(b - a)
    return float(np.median(samples))


def _control(t: float, state: list[float]) -> tuple[float, float]:
    # A few dozen float operations, like one step of the flatness controller.
    x, y, phi, v, w = state
    c, s = math.cos(phi), math.sin(phi)
    ex, ey = 0.1 * t - x, 0.05 * t - y
    u1 = 2.0 * (c * ex + s * ey) + 0.5 * v
    u2 = 3.0 * (-s * ex + c * ey) - 0.2 * w
    return 0.5 * (u1 + u2), 0.5 * (u1 - u2)


def cycle_frames() -> tuple[list[can.Message], list[can.Message]]:
    """Two received and two sent frames: what one drive cycle has to log."""
    rx = [can.Message(timestamp=time.time(), arbitration_id=0x009 | node << 5,
                      data=bytes(8), is_extended_id=False) for node in (0, 1)]
    tx = [can.Message(arbitration_id=0x00E | node << 5, data=bytes(4), is_extended_id=False)
          for node in (0, 1)]
    return rx, tx


def control_step(t: float, state: list[float], period: float) -> tuple[float, float]:
    """The control-like step and a crude plant advance: the loop's own work per cycle."""
    right, left = _control(t, state)
    state[3] += 0.001 * (right + left)
    state[0] += state[3] * period
    return right, left


class BenchCycle:
    """One cycle of the logging benchmarks' loop: the control-like step, and the records the
    drive logs each cycle (2 received and 2 sent frames, reference, state, command, loop
    timing)."""

    def __init__(self, period: float, phi: float = 0.0) -> None:
        self.period = period
        self.state = [0.0, 0.0, phi, 0.0, 0.0]
        self.rx, self.tx = cycle_frames()
        self.ref = [0.0] * 8

    def control(self, k: int) -> tuple[float, float, float, float]:
        """Cycle ``k``'s step: its time, the wake-up's monotonic time, the two commands."""
        t = k * self.period
        wake = time.monotonic()
        right, left = control_step(t, self.state, self.period)
        self.ref[0], self.ref[4] = 0.1 * t, 0.05 * t
        return t, wake, right, left

    def log(self, sink: Any, t: float, wake: float, deadline: float, right: float,
            left: float) -> None:
        """The cycle's records, one call each, to ``sink`` (a session log or alike)."""
        for msg in self.rx:
            msg.timestamp = time.time()
            sink.log_frame(msg, "rx")
        for msg in self.tx:
            sink.log_frame(msg, "tx", time.time())
        sink.log_reference(t, self.ref)
        sink.log_state(t, *self.state)
        sink.log_command(t, right, left, "N m", right, -left)
        sink.log_loop(t, wake - deadline, time.monotonic() - wake, False)


def _loop_run(period: float, cycles: int, log: SessionLog | None,
              costs: dict[str, list[int]] | None) -> LoopStats:
    """The loop with, when ``log`` is given, each of the cycle's log calls timed by kind."""
    cycle = BenchCycle(period)
    clock = time.perf_counter_ns

    def step(k: int, deadline: float) -> bool:
        t, wake, right, left = cycle.control(k)
        if log is not None and costs is not None:
            for msg in cycle.rx:
                msg.timestamp = time.time()
                a = clock()
                log.log_frame(msg, "rx")
                costs["frame"].append(clock() - a)
            for msg in cycle.tx:
                a = clock()
                log.log_frame(msg, "tx")
                costs["frame"].append(clock() - a)
            a = clock()
            log.log_reference(t, cycle.ref)
            b = clock()
            log.log_state(t, *cycle.state)
            c = clock()
            log.log_command(t, right, left, "N m", right, -left)
            d = clock()
            log.log_loop(t, wake - deadline, time.monotonic() - wake, False)
            e = clock()
            costs["reference"].append(b - a)
            costs["state"].append(c - b)
            costs["command"].append(d - c)
            costs["loop"].append(e - d)
        return True

    return PeriodicLoop(period, max_cycles=cycles).run(step)


def _drive_run(directory: str, index: int, logging: bool,
               priority: int | None = None) -> tuple[LoopStats, dict[str, Any]]:
    """One drive session against the plant thread, with or without the two session logs."""
    import contextlib
    import threading

    from hil import config
    from hil.bridge.bus import BusSpec, open_bus
    from hil.bridge.drive import Drive, DriveFault, DriveOptions
    from hil.bridge.plant import Plant
    from hil.bridge.plant_loop import serve
    from hil.config import public
    from hil.rt import RealtimeOptions

    cfg = config.load("rest", overrides=["control.settle_time=0.5"])
    spec = BusSpec("virtual", f"bench-log-{os.getpid()}-{index}", cfg["bus"]["bitrate"])
    plant = Plant.from_config(cfg)
    drive_log = plant_log = None
    if logging:
        meta = {"config": public(cfg)}
        drive_log = SessionLog(os.path.join(directory, f"drive-{index}.mcap"), meta)
        if priority is not None:  # as hil drive --rt-priority P does
            drive_log.set_writer_priority(max(1, priority - 1))
        plant_log = SessionLog(os.path.join(directory, f"drive-{index}.plant.mcap"), meta)
    plant_bus = open_bus(spec)
    stop = threading.Event()
    thread = threading.Thread(target=serve, args=(plant_bus, plant, stop), daemon=True,
                              kwargs={"log": plant_log, "truth_period": cfg["control"]["period"]})
    thread.start()
    bus = open_bus(spec)
    try:
        # As hil demo runs it in one process: the plant thread may be starved for a while.
        options = DriveOptions.from_config(cfg, feedback_timeout=0.25,
                                           realtime=RealtimeOptions(
                                               gc="freeze", sched_fifo_priority=priority))
        drive = Drive(cfg, bus, spec, options, log=drive_log)
        with contextlib.suppress(DriveFault):
            drive.session()
    finally:
        bus.shutdown()
        stop.set()
        thread.join(timeout=5.0)
        plant_bus.shutdown()
    messages = dropped = 0
    for log in (drive_log, plant_log):
        if log is not None:
            log.close()
            dropped += log.dropped
            messages += sum(1 for _ in LogReader(log.path).messages())
    assert drive.loop is not None
    s = drive.summary()
    return drive.loop.stats, {"completed": s["completed"], "fault": s["fault"],
                              "log_messages": messages, "dropped": dropped,
                              "frames_sent": s["frames"]["sent"],
                              "frames_received": s["frames"]["received"]}


def _drive_bench(rounds: int, priority: int | None = None) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        loop, rows = alternate(rounds, "logging", lambda index, side: _drive_run(
            tmp, index, side == "logging", priority))
    return {"case": "rest, settle 0.5 s", "rt_priority": priority, "loop": loop, "rounds": rows,
            "ratios_logging_to_baseline": ratios_to_baseline(loop, "logging")}


def run(argv: list[str]) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="tools/bench log", description=__doc__.split("\n")[0])
    add_round_options(parser, 12.0, "total loop time of each variant", "alternations")
    parser.add_argument("--drive-rounds", type=int, default=2,
                        help="alternations of the real drive + plant with and without their "
                             "session logs (2; 0 skips)")
    parser.add_argument("--drive-rt-priority", type=int, metavar="1..99",
                        help="run the drive's loop at SCHED_FIFO (its log's writer one below), "
                             "as hil drive --rt-priority does (default: hil drive's defaults)")
    args = parser.parse_args(argv)
    cycles = max(1, round(args.seconds / args.rounds / args.period))
    timer_ns = _timer_cost_ns()
    costs: dict[str, list[int]] = {k: [] for k in KINDS}
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.mcap")
        log = SessionLog(path, {"bench": {"period": args.period, "cycles": cycles}})

        def one(index: int, side: str) -> tuple[LoopStats, dict[str, Any]]:
            logging = side == "logging"
            return _loop_run(args.period, cycles, log if logging else None,
                             costs if logging else None), {}

        loop, rounds = alternate(args.rounds, "logging", one)
        t0 = time.monotonic()
        log.close()
        close_s = time.monotonic() - t0
        size = os.path.getsize(path)
        reader = LogReader(path)
        messages = sum(1 for _ in reader.messages())
        complete = reader.status.complete
        dropped = log.dropped

    net = {k: [max(0, v - round(timer_ns)) for v in vals] for k, vals in costs.items()}
    every = [v for vals in net.values() for v in vals]
    per_call = {"all": _percentiles(every), **{k: _percentiles(v) for k, v in net.items()}}
    base_p99 = max(1e-3, loop["baseline"]["lateness_p99_us"])
    logged_s = args.rounds * cycles * args.period
    result: dict[str, Any] = {
        "period_s": args.period,
        "cycles_per_variant": args.rounds * cycles,
        "timer_overhead_ns": timer_ns,
        "log_call_cost": per_call,
        "loop": loop,
        "rounds": rounds,
        "lateness_p99_ratio_logging_to_baseline": loop["logging"]["lateness_p99_us"] / base_p99,
        "log_file": {"bytes": size, "messages": messages, "complete": complete,
                     "dropped": dropped, "close_s": close_s, "bytes_per_s": size / logged_s},
    }
    if args.drive_rounds > 0:
        result["drive"] = _drive_bench(args.drive_rounds, args.drive_rt_priority)
    _print(result)
    return result


def _lateness_table(r: dict[str, Any], width: int, out: TextIO) -> None:
    """Lateness per variant (``r["loop"]``), then per round (``r["rounds"]``)."""
    print(f"  {'run':{width}}{'lat p50':>9}{'lat p99':>9}{'lat max':>9}{'misses':>8}   [us]",
          file=out)
    rows = list(r["loop"].items())
    rows += [(f" round {i + 1} {name[0]}", s) for i, row in enumerate(r["rounds"])
             for name, s in row.items()]
    for name, s in rows:
        print(f"  {name:{width}}{s['lateness_p50_us']:9.1f}{s['lateness_p99_us']:9.1f}"
              f"{s['lateness_max_us']:9.1f}{s['misses']:8d}", file=out)


def _print(r: dict[str, Any]) -> None:
    out = sys.stderr
    print(f"session logging on a {r['period_s'] * 1e3:g} ms loop, {r['cycles_per_variant']} "
          f"cycles per variant in {len(r['rounds'])} rounds (timer overhead "
          f"{r['timer_overhead_ns']:.0f} ns subtracted)", file=out)
    print(f"  {'log call':10}{'p50':>9}{'p99':>9}{'p99.9':>9}{'max':>9}   [us]", file=out)
    for kind, p in r["log_call_cost"].items():
        print(f"  {kind:10}{p['p50_us']:9.2f}{p['p99_us']:9.2f}{p['p999_us']:9.2f}"
              f"{p['max_us']:9.1f}", file=out)
    _lateness_table(r, 10, out)
    f = r["log_file"]
    print(f"  p99 lateness with logging / without: "
          f"{r['lateness_p99_ratio_logging_to_baseline']:.2f}; log {f['messages']} messages, "
          f"{f['bytes'] / 1e3:.0f} kB ({f['bytes_per_s'] / 1e3:.1f} kB/s), "
          f"{f['dropped']} dropped, complete: {f['complete']}", file=out)
    d = r.get("drive")
    if d is None:
        return
    rt = f", loop at SCHED_FIFO {d['rt_priority']}" if d["rt_priority"] else ""
    print(f"the drive's loop against the plant thread ({d['case']}{rt}), without and with both "
          "session logs:", file=out)
    _lateness_table(d, 12, out)
    ratios = d["ratios_logging_to_baseline"]
    print("  lateness with logging / without: " + ", ".join(f"{k} {v:.2f}"
                                                        for k, v in ratios.items()), file=out)


if __name__ == "__main__":
    import json

    print(json.dumps(run(sys.argv[1:])))
