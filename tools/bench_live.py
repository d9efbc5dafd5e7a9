"""`tools/bench live`: what the live Foxglove view costs the 5 ms loop, and whether the session
log should move onto foxglove-sdk's MCAP writer, measured in one run.

The product's periodic loop (hil.rt.PeriodicLoop) runs a control-like step and, per cycle, what
the drive logs (2 received and 2 sent frames, reference, state, command, loop timing: 8 calls,
each timed on the loop thread), in rounds that rotate the variants so the machine's noise falls
on all alike:

  off          nothing logged;
  log          the session log (hil.sessionlog.SessionLog, the mcap writer);
  live         the live server (hil.live), no client connected;
  live+client  the live server with a client in another process subscribed to every channel
               and reading everything (a Foxglove app, as far as the server can tell);
  fgmcap       the same records through the same queue into foxglove-sdk's MCAP writer
               (foxglove.open_mcap) instead of the mcap package's;
  fgmcap-direct  foxglove-sdk's own way: Channel.log(dict) called on the loop thread.

``--rt-priority P`` runs the loop at SCHED_FIFO P (where permitted) and the sinks' threads at
P - 1, as ``hil drive --rt-priority`` does with its log writer.

Then the file writers killed: a child process logs 8 records per 5 ms cycle through each MCAP
writer and is killed with SIGKILL; what the mcap reader (hil.sessionlog.LogReader, which reads
a cut file's complete chunks) recovers, against what the child had handed over.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any

import can
import numpy as np
from bench_log import BenchCycle  # the logging benchmark's cycle
from bench_rounds import add_round_options, lateness_figures

from hil.rt import LoopStats, PeriodicLoop, RealtimeOptions
from hil.sessionlog import LogFileError, LogReader, SessionLog
from hil.sessionlog.records import RecordQueue
from hil.sessionlog.schemas import TOPICS, schema_bytes

VARIANTS = ("off", "log", "live", "live+client", "fgmcap", "fgmcap-direct")
BENCH_TOPICS = ("/can/rx", "/can/tx", "/reference", "/state/estimate", "/command", "/loop",
                "/events", "/tf", "/scene")


class FoxgloveMcap(RecordQueue):
    """The session log's records into foxglove-sdk's MCAP writer (the candidate)."""

    thread_name = "fgmcap"

    def __init__(self, path: str) -> None:
        import foxglove

        super().__init__()
        self.context = foxglove.Context()
        self.channels = {t: foxglove.Channel(t, schema=foxglove.Schema(
            name=TOPICS[t], encoding="jsonschema", data=schema_bytes(TOPICS[t])),
            message_encoding="json", context=self.context) for t in BENCH_TOPICS}
        self.writer = foxglove.open_mcap(path, allow_overwrite=True, context=self.context)
        self._start_thread()

    def _emit_bytes(self, topic: str, log_time: int, data: bytes) -> None:
        self.channels[topic].base.log(data, max(log_time, 0))

    def _write_metadata(self, r: tuple[Any, ...]) -> None:
        pass

    def close(self) -> None:
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.writer.close()


class Direct:
    """foxglove-sdk used as its docs show: each record a dict logged on the caller's thread."""

    def __init__(self, path: str) -> None:
        import foxglove

        self.context = foxglove.Context()
        self.ch = {t: foxglove.Channel(t, schema=foxglove.Schema(
            name=TOPICS[t], encoding="jsonschema", data=schema_bytes(TOPICS[t])),
            message_encoding="json", context=self.context) for t in BENCH_TOPICS}
        self.writer = foxglove.open_mcap(path, allow_overwrite=True, context=self.context)

    def log_frame(self, msg: can.Message, direction: str = "rx",
                  timestamp: float | None = None) -> None:
        ts = msg.timestamp or time.time()
        self.ch[f"/can/{direction}"].log({
            "timestamp": {"sec": int(ts), "nsec": int(ts % 1 * 1e9)}, "direction": direction,
            "id": msg.arbitration_id, "extended": msg.is_extended_id, "rtr": False,
            "error": False, "fd": False, "brs": False, "esi": False, "dlc": msg.dlc,
            "data": ""}, log_time=int(ts * 1e9))

    def log_reference(self, t: float, ref8: Any) -> None:
        keys = ("x", "x1", "x2", "x3", "y", "y1", "y2", "y3")
        self.ch["/reference"].log({"t": t, **dict(zip(keys, ref8))})

    def log_state(self, t: float, x: float, y: float, phi: float, v: float, w: float) -> None:
        self.ch["/state/estimate"].log({"t": t, "x": x, "y": y, "phi": phi, "v": v, "w": w})
        self.ch["/tf"].log({"parent_frame_id": "world", "child_frame_id": "base_link",
                            "translation": {"x": x, "y": y, "z": 0.0},
                            "rotation": {"x": 0.0, "y": 0.0, "z": math.sin(phi / 2),
                                         "w": math.cos(phi / 2)}})

    def log_command(self, t: float, right: float, left: float, unit: str, mr: float,
                    ml: float, mu: str | None = None) -> None:
        self.ch["/command"].log({"t": t, "unit": unit, "right": right, "left": left,
                                 "motor_unit": mu or unit, "motor_right": mr,
                                 "motor_left": ml, "feedback_latency": None})

    def log_loop(self, t: float, lateness: float, compute: float, overrun: bool) -> None:
        self.ch["/loop"].log({"t": t, "lateness": lateness, "compute": compute,
                              "overrun": overrun})

    def close(self) -> None:
        self.writer.close()


# -- the loop -----------------------------------------------------------------------------------


def _loop_run(period: float, cycles: int, sink: Any, costs: list[int] | None,
              realtime: RealtimeOptions) -> LoopStats:
    """The loop with, when ``sink`` is given, each cycle's logging timed as a whole."""
    cycle = BenchCycle(period, phi=0.1)
    clock = time.perf_counter_ns

    def step(k: int, deadline: float) -> bool:
        t, wake, right, left = cycle.control(k)
        if sink is not None and costs is not None:
            a = clock()
            cycle.log(sink, t, wake, deadline, right, left)
            costs.append(clock() - a)
        return True

    return PeriodicLoop(period, max_cycles=cycles, realtime=realtime).run(step)


def _lateness(lateness_ns: np.ndarray, misses: int, period: float) -> dict[str, Any]:
    figures = lateness_figures(lateness_ns, misses)
    p99_s = figures["lateness_p99_us"] * 1e-6
    return {**figures, "lateness_p99_pct_of_period": 100 * p99_s / period}


def _client(port: int) -> None:
    """The client process: subscribe to everything, read until the server goes."""
    import websockets

    async def main() -> None:
        n = 0
        async with websockets.connect(f"ws://127.0.0.1:{port}", max_size=None,
                                      subprotocols=["foxglove.websocket.v1"]) as ws:
            channels: list[int] = []
            subscribed = False
            print("connected", flush=True)
            try:
                async for msg in ws:
                    if isinstance(msg, bytes):
                        n += 1
                        continue
                    obj = json.loads(msg)
                    if obj["op"] == "advertise":
                        channels += [c["id"] for c in obj["channels"]]
                    if channels and not subscribed:
                        subscribed = True
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": i + 1, "channelId": c} for i, c in enumerate(channels)]}))
            except websockets.ConnectionClosed:
                pass
        print(n, flush=True)

    asyncio.run(main())


def _open(variant: str, tmp: str, priority: int | None) -> tuple[Any, Any]:
    """The sink of a variant and what must be closed after it."""
    if variant == "off":
        return None, None
    if variant == "log":
        s = SessionLog(os.path.join(tmp, f"log-{time.monotonic_ns()}.mcap"))
    elif variant.startswith("live"):
        from hil.live.server import LiveServer

        server = LiveServer("127.0.0.1", 0, BENCH_TOPICS)
        s = server.sink("bench")
        client = None
        if variant == "live+client":
            client = subprocess.Popen([sys.executable, __file__, "--client", str(server.port)],
                                      stdout=subprocess.PIPE, text=True)
            assert client.stdout is not None
            client.stdout.readline()
            time.sleep(0.5)  # subscribed

        class Closer:
            received = 0

            def close(self) -> None:
                server.close()
                if client is not None:
                    out, _ = client.communicate(timeout=10)
                    self.received = int(out.split()[-1])

        if priority is not None:
            s.set_writer_priority(max(1, priority - 1))
        return s, Closer()
    elif variant == "fgmcap":
        s = FoxgloveMcap(os.path.join(tmp, "fg.mcap"))
    else:
        d = Direct(os.path.join(tmp, "fgd.mcap"))
        return d, d
    if priority is not None:
        s.set_writer_priority(max(1, priority - 1))
    return s, s


def _loop_bench(args: argparse.Namespace, priority: int | None) -> dict[str, Any]:
    realtime = RealtimeOptions(gc="freeze", sched_fifo_priority=priority)
    cycles = max(1, round(args.seconds / args.rounds / args.period))
    lateness: dict[str, list[np.ndarray]] = {v: [] for v in VARIANTS}
    misses = dict.fromkeys(VARIANTS, 0)
    costs: dict[str, list[int]] = {v: [] for v in VARIANTS}
    round_p99: dict[str, list[float]] = {v: [] for v in VARIANTS}
    received = 0
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.rounds):
            order = VARIANTS[i % len(VARIANTS):] + VARIANTS[:i % len(VARIANTS)]
            for variant in order:
                sink, closer = _open(variant, tmp, priority)
                stats = _loop_run(args.period, cycles, sink, costs[variant], realtime)
                if closer is not None:
                    closer.close()
                    received += getattr(closer, "received", 0)
                lateness[variant].append(stats.lateness_ns())
                round_p99[variant].append(float(np.percentile(stats.lateness_ns(), 99)) / 1e3)
                misses[variant] += stats.misses
    loop = {v: _lateness(np.concatenate(lateness[v]), misses[v], args.period) for v in VARIANTS}
    for v in VARIANTS:
        # A shared machine's bad second lands in one round: the median round is the figure.
        loop[v]["round_p99_median_us"] = float(np.median(round_p99[v]))
        if costs[v]:
            c = np.asarray(costs[v], dtype=np.float64)
            loop[v]["cycle_log_cost_p50_us"] = float(np.percentile(c, 50)) / 1e3
            loop[v]["cycle_log_cost_p99_us"] = float(np.percentile(c, 99)) / 1e3
    return {"rt_priority": priority, "cycles_per_variant": args.rounds * cycles, "loop": loop,
            "client_messages_received": received}


# -- SIGKILL ------------------------------------------------------------------------------------


def _writer_child(kind: str, path: str) -> None:
    """Log 8 records per 5 ms cycle until killed; print the cycles handed over every 10."""
    sink: Any = SessionLog(path) if kind == "log" else FoxgloveMcap(path)
    msg = can.Message(arbitration_id=0x009, data=bytes(8), is_extended_id=False)

    def step(k: int, deadline: float) -> bool:
        t = k * 0.005
        for d in ("rx", "rx", "tx", "tx"):
            msg.timestamp = time.time()
            sink.log_frame(msg, d)
        sink.log_reference(t, [t] * 8)
        sink.log_state(t, t, 0.0, 0.0, 0.0, 0.0)
        sink.log_command(t, 0.0, 0.0, "N m", 0.0, 0.0)
        sink.log_loop(t, 0.0, 0.0, False)
        if k % 10 == 0:
            print(k + 1, flush=True)
        return True

    PeriodicLoop(0.005).run(step)


def _closed_file(kind: str, path: str, cycles: int = 400) -> dict[str, Any]:
    """A file finished properly: what the mcap reader makes of it."""
    sink: Any = SessionLog(path) if kind == "log" else FoxgloveMcap(path)
    for k in range(cycles):
        t = k * 0.005
        sink.log_state(t, t, 0.0, 0.0, 0.0, 0.0)
        sink.log_loop(t, 0.0, 0.0, False)
        if k % 100 == 0:
            time.sleep(0.01)
    sink.close()
    reader = LogReader(path)
    loops = sum(1 for topic, _, _ in reader.messages() if topic == "/loop")
    schemas = sorted({reader.schemas[ch.schema_id].name for ch in reader.channels.values()})
    return {"cycles_logged": cycles, "loop_messages_read": loops,
            "complete": reader.status.complete, "schemas": schemas}


def _kill_bench(seconds: float) -> dict[str, Any]:
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for kind in ("log", "fgmcap"):
            path = os.path.join(tmp, f"{kind}.mcap")
            child = subprocess.Popen([sys.executable, __file__, "--writer", kind, path],
                                     stdout=subprocess.PIPE, text=True)
            assert child.stdout is not None
            handed = 0
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                line = child.stdout.readline()
                if not line:
                    break
                handed = int(line)
            child.send_signal(signal.SIGKILL)
            child.wait()
            try:
                reader = LogReader(path)
                kept = sum(1 for topic, _, _ in reader.messages() if topic == "/loop")
            except LogFileError as e:  # nothing complete to read
                kept, status = 0, str(e)
            else:
                status = reader.status.describe()
            out[kind] = {"cycles_handed_over": handed, "cycles_read_back": kept,
                         "lost_cycles": max(0, handed - kept),
                         "lost_s": max(0, handed - kept) * 0.005,
                         "reader_status": status,
                         "bytes": os.path.getsize(path),
                         "closed_file": _closed_file(kind, os.path.join(tmp, f"{kind}-c.mcap"))}
    return out


def run(argv: list[str]) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="tools/bench live", description=__doc__.split("\n")[0])
    add_round_options(parser, 6.0, "loop time of each variant", "rotations of the variants")
    parser.add_argument("--rt-priority", type=int, metavar="1..99",
                        help="also run every variant with the loop at SCHED_FIFO P")
    parser.add_argument("--kill-seconds", type=float, default=3.0,
                        help="how long each writer logs before SIGKILL (3; 0 skips)")
    args = parser.parse_args(argv)
    result: dict[str, Any] = {"period_s": args.period,
                              "default": _loop_bench(args, None)}
    if args.rt_priority is not None:
        result["sched_fifo"] = _loop_bench(args, args.rt_priority)
    if args.kill_seconds > 0:
        result["sigkill"] = _kill_bench(args.kill_seconds)
    _print(result)
    return result


def _print(r: dict[str, Any]) -> None:
    out = sys.stderr
    for part in ("default", "sched_fifo"):
        b = r.get(part)
        if b is None:
            continue
        where = (f"SCHED_FIFO {b['rt_priority']}" if b["rt_priority"] else "default priority")
        print(f"live view and MCAP writers on a {r['period_s'] * 1e3:g} ms loop at {where}, "
              f"{b['cycles_per_variant']} cycles per variant", file=out)
        print(f"  {'variant':15}{'lat p50':>9}{'lat p99':>9}{'p99 %':>7}{'rnd p99':>9}"
              f"{'lat max':>9}{'misses':>7}{'cost p50':>10}{'cost p99':>10}   [us]", file=out)
        for v, s in b["loop"].items():
            print(f"  {v:15}{s['lateness_p50_us']:9.1f}{s['lateness_p99_us']:9.1f}"
                  f"{s['lateness_p99_pct_of_period']:7.2f}{s['round_p99_median_us']:9.1f}"
                  f"{s['lateness_max_us']:9.1f}{s['misses']:7d}"
                  f"{s.get('cycle_log_cost_p50_us', 0):10.1f}"
                  f"{s.get('cycle_log_cost_p99_us', 0):10.1f}", file=out)
        print(f"  (rnd p99: the median of the rounds' p99; the client received "
              f"{b['client_messages_received']} messages)", file=out)
    k = r.get("sigkill")
    if k:
        print("killed with SIGKILL while logging (what the mcap reader recovers):", file=out)
        for kind, s in k.items():
            c = s["closed_file"]
            print(f"  {kind:8} handed {s['cycles_handed_over']} cycles, read back "
                  f"{s['cycles_read_back']}, lost {s['lost_s']:.3f} s; {s['reader_status']}; "
                  f"closed properly: {c['loop_messages_read']} of {c['cycles_logged']} read "
                  f"back, complete: {c['complete']}", file=out)


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--client":
        _client(int(sys.argv[2]))
    elif len(sys.argv) > 3 and sys.argv[1] == "--writer":
        _writer_child(sys.argv[2], sys.argv[3])
    else:
        print(json.dumps(run(sys.argv[1:])))
