"""What the simulated plant (:func:`hil.bridge.plant_loop.serve`) writes to its session log.

The plant's log holds its truth (``/plant/truth`` and ``world -> base_link_truth`` on ``/tf``),
every frame it received and sent (with the bus's timestamps), and its events: each emulated
driver arming (closed loop), going idle, or tripping its watchdog. Run time 0 is the start of
:func:`~hil.bridge.plant_loop.serve` (the log's epoch is set to its wall time), so the plant's
run clock is its own; ``hil report`` puts the truth on the drive's clock through the wall times
both logs carry. Every call here is a non-blocking ``log_*`` call.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import can

if TYPE_CHECKING:
    from ..sessionlog.records import RecordSink
    from .plant import Plant

# Plant events that are faults rather than news.
_WARNING_WORDS = ("watchdog", "timeout", "fault", "error")


class PlantLog:
    """The plant's side of a session log. ``truth_period`` [s]: at most one truth sample per
    this much physics time (0: one per physics advance)."""

    def __init__(self, log: RecordSink, plant: Plant, start: float,
                 clock: Any = time.monotonic, truth_period: float = 0.0) -> None:
        self.log = log
        self.plant = plant
        self.start = start
        self.truth_period = truth_period
        self._next_truth = -1.0
        self._log_frame = log.log_frame
        # Run time 0 = ``start`` on the serve clock; its wall time now minus the time since.
        epoch = time.time_ns() - round((clock() - start) * 1e9)
        log.set_epoch_ns(epoch, "the plant: run time 0 at the start of serving the bus")
        labels = ", ".join(emulated.wheel.label for emulated in plant.wheels)
        log.log_event(0.0, "info",
                      f"plant serving {labels}; physics step {plant.physics_step * 1e3:g} ms")
        self.truth()

    def rx(self, msg: can.Message) -> None:
        self._log_frame(msg, "rx")

    def tx(self, msg: can.Message) -> None:
        # A sent frame has no bus timestamp (what its builder put there may be any clock's):
        # the wall time of the send.
        self._log_frame(msg, "tx", time.time())

    def truth(self) -> None:
        """The truth at the physics' own time (after an advance)."""
        at = self.plant.clock
        t = 0.0 if at is None else at - self.start
        if t < self._next_truth:
            return
        self._next_truth = t + self.truth_period - 1e-9
        x, y, phi, v, w = self.plant.truth.state
        self.log.log_truth(t, x, y, phi, v, w)

    def event(self, at: float, text: str) -> None:
        lowered = text.lower()
        level = "warning" if any(w in lowered for w in _WARNING_WORDS) else "info"
        self.log.log_event(at - self.start, level, text)

    def end(self, now: float) -> None:
        p = self.plant
        trips = sum(emulated.watchdog_trips for emulated in p.wheels)
        self.log.log_event(now - self.start, "warning" if trips else "info",
                           f"plant stopped: frames in {p.frames_in}, out {p.frames_out}, "
                           f"watchdog trips {trips}")
