"""The simulated plant on a bus: frames in, physics on the monotonic clock, frames out.

The physics clock never waits on the bus: each wake-up receives at most one frame with a
timeout no longer than the time to the next physics step (and never longer than ``max_wait``),
so a silent bus only means no frames, and a busy one is drained frame by frame between steps.
Each wake-up does little work, which keeps a plant thread from holding the GIL for long when it
runs beside the controller in one process.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import can

from .plant import Plant

if TYPE_CHECKING:
    from ..sessionlog.records import RecordSink


@dataclass
class ServeStats:
    wakeups: int = 0
    send_failed: int = 0
    max_step_lag_s: float = 0.0  # how late a physics step ran after it was due
    elapsed_s: float = 0.0


def serve(
    bus: can.BusABC,
    plant: Plant,
    stop: threading.Event,
    *,
    duration: float | None = None,
    max_wait: float = 0.002,
    max_batch: int = 64,
    on_event: Callable[[str], None] | None = None,
    clock: Callable[[], float] = time.monotonic,
    log: RecordSink | None = None,
    truth_period: float = 0.0,
) -> ServeStats:
    """Run ``plant`` on ``bus`` until ``stop`` is set (or ``duration`` seconds have passed).

    ``log``: a session log for the plant's truth (at most one sample per ``truth_period`` of
    physics time), its frames and its events (:mod:`hil.bridge.plant_log`); not closed here."""
    stats = ServeStats()
    step = plant.physics_step
    start = clock()
    end = start + duration if duration is not None else None
    reported = 0
    plog = None
    if log is not None:
        from .plant_log import PlantLog

        plog = PlantLog(log, plant, start, clock, truth_period)

    def send(frames: list[can.Message]) -> None:
        for f in frames:
            try:
                bus.send(f)
            except can.CanError:  # e.g. the transmit queue is full: a lost frame, as on a wire
                stats.send_failed += 1
                continue
            if plog is not None:
                plog.tx(f)

    send(plant.advance(start))
    due = start + step
    while not stop.is_set():
        now = clock()
        if end is not None and now >= end:
            break
        wait = due - now
        msg = bus.recv(timeout=max_wait if wait > max_wait else wait if wait > 0 else 0.0)
        stats.wakeups += 1
        now = clock()
        # Whatever queued up is handled before the drivers' timers run: after a stall of this
        # process the watchdogs must see the frames that did arrive in time.
        n = 0
        while msg is not None:
            if plog is not None:
                plog.rx(msg)
            send(plant.handle(msg, now))
            n += 1
            if n >= max_batch:
                break
            msg = bus.recv(timeout=0.0)
        if now >= due:
            lag = now - due
            if lag > stats.max_step_lag_s:
                stats.max_step_lag_s = lag
            send(plant.advance(now))
            if plog is not None:
                plog.truth()
            due += step
            if due <= now:  # behind: the plant integrates what it missed, on a fresh grid
                due = now + step
        if reported < len(plant.events) and (on_event is not None or plog is not None):
            for ev in plant.events[reported:]:
                if on_event is not None:
                    on_event(ev.text)
                if plog is not None:
                    plog.event(ev.time, ev.text)
            reported = len(plant.events)
    stats.elapsed_s = clock() - start
    if plog is not None:
        plog.end(start + stats.elapsed_s)
    return stats


def wait_released(plant: Plant, seconds: float) -> bool:
    """Wait (at most ``seconds``) until the plant, served on another thread, has seen every
    driver go idle: its truth is then where the drive let go of the robot. True if it has."""
    until = time.monotonic() + seconds
    while any(wheel.armed for wheel in plant.wheels):
        if time.monotonic() >= until:
            return False
        time.sleep(0.005)
    return True
