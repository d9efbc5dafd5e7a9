"""`tools/bench goals`: what goals while driving cost, measured in one run.

1. Replanning time: the planner's whole work for one goal (the reference's flat state at the
   switch, the route to the goal with its durations fitted to the limits, the new track sampled
   for the loop) from states along a moving reference, for pose goals at random places around
   it; percentiles against the switch horizon (hil.bridge.goals.HORIZON_S), the time a plan
   may take without the switch moving later.
2. Loop lateness: the drive's own loop (hil.bridge.drive.Drive, hil drive's default real-time
   options) against the simulated plant in a thread on an in-process virtual bus, as hil demo
   runs them, standing at the origin with a goal queue; rounds alternate (B G, G B, ...)
   between no goals (baseline) and a new pose goal every 100 ms (10 Hz, each replacing the one
   before) so that the machine's noise falls on both alike. Figures: lateness p50/p99/max and
   misses of each variant's cycles, and the ratios goals / baseline (figures under 1 us count
   as 1 us). The machine is shared: compare with the baseline of the same run.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import random
import sys
import threading
import time
from typing import Any

import numpy as np
from bench_rounds import alternate, ratios_to_baseline


def _percentiles_ms(seconds: list[float]) -> dict[str, float]:
    a = np.asarray(seconds) * 1e3
    p50, p99 = np.percentile(a, [50, 99])
    return {"p50_ms": float(p50), "p99_ms": float(p99), "max_ms": float(a.max()),
            "plans": int(a.size)}


def replanning(count: int, seed: int) -> dict[str, Any]:
    from hil import config
    from hil.bridge.goals import HORIZON_S, Track
    from hil.core.route import Bounds, RouteError, Waypoint, goal_plan
    from hil.core.setup import build_plan

    cfg = config.load("route")
    plan = build_plan(cfg)
    bounds = Bounds.from_config(cfg)
    c = cfg["control"]
    rng = random.Random(seed)
    times: list[float] = []
    refused = 0
    for _ in range(count):
        t = round(rng.uniform(plan.t0, plan.t_end) / c["period"]) * c["period"]
        f = plan.sample([t])
        goal = Waypoint(float(f.x[0]) + rng.uniform(-1.0, 1.0),
                        float(f.y[0]) + rng.uniform(-1.0, 1.0), phi=rng.uniform(-3.1, 3.1))
        start = time.perf_counter()
        try:
            new = goal_plan(plan, t, [goal], bounds, cfg["limits"]["stop_decel"])
        except RouteError:
            refused += 1
            continue
        Track.sample(new, round(t / c["period"]), plan.t0, c["period"], c["v_min"],
                     c["settle_time"])
        times.append(time.perf_counter() - start)
    out = {**_percentiles_ms(times), "refused": refused, "horizon_ms": HORIZON_S * 1e3}
    out["p99_share_of_horizon"] = out["p99_ms"] / out["horizon_ms"]
    return out


def _drive_run(index: int, seconds: float, rate_hz: float, seed: int) -> tuple[Any, dict]:
    from hil import config
    from hil.bridge.bus import BusSpec, open_bus
    from hil.bridge.drive import Drive, DriveFault, DriveOptions
    from hil.bridge.goals import GoalQueue
    from hil.bridge.plant import Plant
    from hil.bridge.plant_loop import serve
    from hil.core.route import Bounds
    from hil.rt import RealtimeOptions

    cfg = config.load("rest")
    cfg.pop("plan")
    cfg["route"] = [{"x": 0.0, "y": 0.0, "phi": 0.0}]
    c = cfg["control"]
    spec = BusSpec("virtual", f"bench-goals-{os.getpid()}-{index}", cfg["bus"]["bitrate"])
    plant = Plant.from_config(cfg)
    plant_bus = open_bus(spec)
    stop = threading.Event()
    thread = threading.Thread(target=serve, args=(plant_bus, plant, stop), daemon=True,
                              kwargs={"truth_period": c["period"]})
    thread.start()
    queue = GoalQueue(Bounds.from_config(cfg), c["period"], 0.0, cfg["limits"]["stop_decel"],
                      c["settle_time"])
    sending = threading.Event()

    def send_goals() -> None:
        rng = random.Random(seed)
        while queue.now == 0 and not sending.is_set():  # the loop has not started yet
            time.sleep(0.01)
        end = time.monotonic() + seconds
        while time.monotonic() < end and not sending.is_set():
            queue.submit({"x": rng.uniform(-0.4, 0.4), "y": rng.uniform(-0.4, 0.4)}, "bench")
            time.sleep(1.0 / rate_hz)

    bus = open_bus(spec)
    sender = threading.Thread(target=send_goals, daemon=True) if rate_hz > 0 else None
    try:
        # Goals: the run ends 0.5 s after the last goal's reference is at rest; baseline: it
        # stands for as long as the goals variant sends.
        options = DriveOptions.from_config(cfg, feedback_timeout=0.25, goals=queue,
                                           idle_timeout=0.5 if rate_hz > 0 else seconds,
                                           realtime=RealtimeOptions(gc="freeze"))
        drive = Drive(cfg, bus, spec, options)
        if sender is not None:
            sender.start()
        with contextlib.suppress(DriveFault):
            drive.session()
    finally:
        sending.set()
        bus.shutdown()
        stop.set()
        thread.join(timeout=5.0)
        plant_bus.shutdown()
    assert drive.loop is not None
    s = drive.summary()
    g = s["goals"]
    return drive.loop.stats, {"completed": s["completed"], "fault": s["fault"],
                              "goals": g["received"], "accepted": g["accepted"],
                              "planning_p50_s": g["planning_p50_s"]}


def lateness(rounds: int, seconds: float, rate_hz: float, seed: int) -> dict[str, Any]:
    def one(index: int, side: str) -> tuple[Any, dict[str, Any]]:
        return _drive_run(index, seconds, rate_hz if side == "goals" else 0.0, seed + index // 2)

    loop, rows = alternate(rounds, "goals", one)
    return {"goal_rate_hz": rate_hz, "seconds": seconds, "loop": loop, "rounds": rows,
            "ratios_goals_to_baseline": ratios_to_baseline(loop, "goals")}


def run(argv: list[str]) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="tools/bench goals", description=__doc__.split("\n")[0])
    parser.add_argument("--plans", type=int, default=200, help="goals planned offline (200)")
    parser.add_argument("--rounds", type=int, default=2,
                        help="drive rounds of each variant (2; 0 skips the drive part)")
    parser.add_argument("--seconds", type=float, default=8.0,
                        help="goals sent for this long in each goals round (8)")
    parser.add_argument("--rate", type=float, default=10.0, help="goals per second (10)")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    out: dict[str, Any] = {"replanning": replanning(args.plans, args.seed)}
    r = out["replanning"]
    print(f"replanning ({r['plans']} goals, {r['refused']} refused): p50 {r['p50_ms']:.1f} ms, "
          f"p99 {r['p99_ms']:.1f} ms, max {r['max_ms']:.1f} ms; the switch horizon is "
          f"{r['horizon_ms']:.0f} ms (p99 = {100 * r['p99_share_of_horizon']:.0f} % of it)",
          file=sys.stderr)
    if args.rounds > 0:
        out["lateness"] = lat = lateness(args.rounds, args.seconds, args.rate, args.seed)
        print(f"{'loop lateness':28}{'cycles':>8}{'p50 us':>9}{'p99 us':>9}{'max us':>9}"
              f"{'misses':>8}", file=sys.stderr)
        for variant, label in (("baseline", "no goals"), ("goals", f"goals at {args.rate:g} Hz")):
            v = lat["loop"][variant]
            print(f"{label:28}{v['cycles']:8d}{v['lateness_p50_us']:9.0f}"
                  f"{v['lateness_p99_us']:9.0f}{v['lateness_max_us']:9.0f}{v['misses']:8d}",
                  file=sys.stderr)
        ratios = lat["ratios_goals_to_baseline"]
        print("goals / baseline: " + ", ".join(f"{k} {v:.2f}x" for k, v in ratios.items()),
              file=sys.stderr)
    return out
