"""Fault injection in the simulated plant: frames, devices and physics, on a schedule.

Three layers, one :class:`FaultInjector` driving them from a :class:`~hil.faults.spec.FaultPlan`:

* *frames*: :class:`FaultyBus` wraps the plant's python-can bus. Frames the plant sends
  (``feedback``) and receives (``commands``) pass the active frame faults in the schedule's
  order: lost (a rate, bursts), delayed (latency plus jitter; frames may then overtake each
  other), duplicated, reordered (held back behind the next frame), and nothing at all while a
  ``bus_off`` episode lasts. ``malformed`` adds bad frames towards the bridge.
* *devices*: the emulated drivers' own fault methods: ``silent`` (transmit nothing, still
  listen), ``reboot`` (down, deaf and mute, for ``duration``, then power-on state: idle, no
  errors), ``driver_error`` (the device's ``inject_error``, in its protocol's numbering).
* *physics*: encoder noise and quantisation (what the emulated encoders report, not the truth),
  torque saturation and motor lag (between the drivers' torque and the dynamics), and model
  mismatch (the truth's mass, inertia and CM offset changed for the window: a payload picked
  up and put down, the sensitivity studies of the paper in a run).

Everything runs in the plant's thread: the bus wrapper calls :meth:`FaultInjector.update` on
every ``send`` and ``recv`` the plant loop makes (``serve`` receives at least every 2 ms), so
time-driven faults start and end within a couple of milliseconds of their schedule. All random
choices come from one generator per fault, seeded by ``faults.seed`` and the fault's index:
the same frames meet the same decisions (which frames a run produces depends on its timing).

Timestamps: python-can's virtual bus stamps a frame when it is sent. Through :class:`FaultyBus`
the plant's frames are stamped by the wrapper instead (the bus is told to keep them): the time
they left the emulated driver (``stamp: origin``) or the time they were finally put on the bus
(``arrival``, the default, as a receiver on a real bus would see it).
"""

from __future__ import annotations

import copy
import dataclasses
import heapq
import itertools
import math
import random
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

import can
from can.interfaces.virtual import VirtualBus

from ..bridge.plant import Plant, PlantEvent
from ..bridge.reactions import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED
from ..core.physics import Truth
from .spec import FRAME_KINDS, Fault, FaultPlan

PENDING, ACTIVE, DONE = 0, 1, 2
FEEDBACK, COMMANDS = "feedback", "commands"
REORDER_TIMEOUT_S = 0.05  # a held-back frame with nothing to follow it goes after this long


def error_frame(bits: int, timestamp: float = 0.0) -> can.Message:
    """A SocketCAN error frame (``can_id`` = the error class bits), as a controller reports."""
    return can.Message(
        timestamp=timestamp, arbitration_id=bits, is_error_frame=True, is_extended_id=False,
        dlc=8, data=bytes(8),
    )


class FaultyTruth(Truth):
    """The plant's truth with torque faults between the drivers and the dynamics."""

    def __init__(self, inner: Truth, torques: Callable[[float, float, float], tuple[float, float]]):
        self.__dict__.update(inner.__dict__)  # the same state; ``inner`` is not used again
        self._torques = torques

    def step(self, torque_right: float, torque_left: float) -> None:
        tr, tl = self._torques(torque_right, torque_left, self.physics_step)
        super().step(tr, tl)


class FaultInjector:
    """Applies ``plan`` to ``plant``; see the module doc. :attr:`counts` counts what each kind
    did (``frame_loss.dropped``, ``duplicate.sent``, ...), :attr:`injected` the faults that
    started."""

    def __init__(self, plan: FaultPlan, plant: Plant) -> None:
        self.plan = plan
        self.plant = plant
        self.faults: tuple[Fault, ...] = plan.faults
        n = len(self.faults)
        self.rng = [random.Random(plan.seed * 1_000_003 + f.index) for f in self.faults]
        self.state = [PENDING] * n
        self.started_at: list[float | None] = [None] * n
        self.ended_at: list[float | None] = [None] * n
        self.origin: float | None = None  # plant clock at the first update
        self.armed_at: float | None = None  # plant clock when every driver was first armed
        self.counts: Counter[str] = Counter()
        self.injected = 0
        self.outbox: list[can.Message] = []  # frames for the bridge that bypass frame faults
        # Held-back frames released by the bus wrapper: (due, direction, frame, keep stamp).
        self.outbox_later: list[tuple[float, str, can.Message, bool]] = []
        self.frame_active: list[int] = []
        self.bus_off = 0
        self.down: set[int] = set()  # nodes rebooting: deaf and mute
        self._burst = [0] * n
        # Reorder: frames held back per (fault, direction, id) until the next of that id.
        self._held: dict[tuple[int, str, int], tuple[float, can.Message, bool, float]] = {}
        self._acc = [0.0] * n
        self._last: float | None = None
        self._lag = [[0.0, 0.0] for _ in range(n)]
        self._wheel = {emulated.wheel.node_id: i for i, emulated in enumerate(plant.wheels)}
        self._drivers = [(emulated.wheel.node_id, emulated.wheel) for emulated in plant.wheels]
        # Every id a configured node uses -> that node (the first wheel's, should two share).
        self._node_of: dict[int, int] = {}
        for emulated in plant.wheels:
            for i in emulated.wheel.kind.can_ids(emulated.wheel, bus_wide=False):
                self._node_of.setdefault(i, emulated.wheel.node_id)
        kinds = {f.kind for f in self.faults}
        # The truth's own parameters, restored when no model_mismatch is active.
        self._base_params = plant.truth.params if "model_mismatch" in kinds else None
        if kinds & {"torque_saturation", "motor_lag"}:
            plant.truth = FaultyTruth(plant.truth, self.torques)
        if "encoder_noise" in kinds:
            for w, emulated in enumerate(plant.wheels):
                # An instance attribute, found before the method: the plant calls it.
                emulated.device.set_motor_state = self._encoder_hook(  # type: ignore[method-assign,assignment]
                    w, emulated.device
                )

    # -- time ------------------------------------------------------------------------------

    def fault_time(self, now: float) -> float | None:
        """``now`` (plant clock) on the faults' clock; None before the plan clock starts."""
        if self.plan.clock == "plant":
            return None if self.origin is None else now - self.origin
        return None if self.armed_at is None else now - self.armed_at

    def update(self, now: float) -> None:
        """Start, run and end the scheduled faults up to ``now`` (the plant's clock)."""
        if self.origin is None:
            self.origin = now
        if self.armed_at is None and all(emulated.armed for emulated in self.plant.wheels):
            self.armed_at = now
            self._event(now, "faults: every driver in closed loop: plan clock starts")
        t = self.fault_time(now)
        dt = 0.0 if self._last is None else now - self._last
        self._last = now
        if t is None:
            return
        changed = False
        for i, f in enumerate(self.faults):
            st = self.state[i]
            if st == DONE:
                continue
            if st == PENDING:
                if t < f.start:
                    continue
                self.state[i] = st = ACTIVE
                self.started_at[i] = now
                self.injected += 1
                changed = True
                self._begin(i, f, now)
            end = f.start + (f.duration or 0.0) if f.kind == "reboot" else f.end
            if f.kind == "driver_error" and f.duration is None:
                end = f.start
            if t >= end:
                self.state[i] = DONE
                self.ended_at[i] = now
                changed = True
                self._finish(i, f, now)
            else:
                self._during(i, f, now, dt)
        if changed and self._base_params is not None:
            self._mismatch()
        if changed:
            self.frame_active = [
                i for i, f in enumerate(self.faults)
                if self.state[i] == ACTIVE and f.kind in FRAME_KINDS
            ]

    def active(self, i: int) -> bool:
        return self.state[i] == ACTIVE

    # -- devices ---------------------------------------------------------------------------

    def _device(self, node: int) -> Any:
        return self.plant.wheels[self._wheel[node]].device

    def _event(self, now: float, text: str) -> None:
        self.plant.events.append(PlantEvent(now, text))

    def _begin(self, i: int, f: Fault, now: float) -> None:
        p = f.params
        if f.kind == "reboot":
            span = f"down {f.duration or 0.0:g} s"
        elif f.kind == "driver_error":
            span = "once" if f.duration is None else f"held {f.duration:g} s"
        else:
            span = f"{f.duration:g} s" if f.duration is not None else "to the end"
        self._event(now, f"fault {i}: {f.describe()} at plant time "
                    f"{now - (self.origin or now):.3f} s ({span})")
        if f.kind == "silent":
            self._device(p["node"]).silent = True
        elif f.kind == "reboot":
            self._device(p["node"]).silent = True
            self.down.add(p["node"])
        elif f.kind == "driver_error":
            self._inject_error(p["node"], p["code"], persistent=f.duration is not None)
        elif f.kind == "bus_off":
            self.bus_off += 1
            if p["error_frames"]:
                self.outbox.append(error_frame(CAN_ERR_BUSOFF))
        elif f.kind == "malformed":
            self._acc[i] = 0.0

    def _finish(self, i: int, f: Fault, now: float) -> None:
        p = f.params
        if f.kind == "silent":
            node = p["node"]
            if not any(
                self.state[j] == ACTIVE and g.kind == "silent" and g.params["node"] == node
                for j, g in enumerate(self.faults)
            ):
                self._device(node).silent = False
        elif f.kind == "reboot":
            self.down.discard(p["node"])
            self._device(p["node"]).reboot()
            self._event(now, f"fault {i}: node {p['node']} powered on again (idle, no errors)")
        elif f.kind == "driver_error":
            self._device(p["node"]).clear_fault()
        elif f.kind == "bus_off":
            self.bus_off -= 1
            if p["error_frames"]:
                self.outbox.append(error_frame(CAN_ERR_RESTARTED))
        elif f.kind == "reorder":
            for key in [k for k in self._held if k[0] == i]:
                t, m, keep, _ = self._held.pop(key)
                self.outbox_later.append((t, key[1], m, keep))
        if f.kind not in ("reboot", "driver_error") or f.duration:
            self._event(now, f"fault {i}: {f.kind} ends")

    def _during(self, i: int, f: Fault, now: float, dt: float) -> None:
        if f.kind == "driver_error":
            dev = self._device(f.params["node"])
            # Persistent: an error cleared by the bridge comes straight back (devices that
            # refuse a fault reset themselves never clear it).
            if not dev.has_error():
                self._inject_error(f.params["node"], f.params["code"], persistent=True)
        elif f.kind == "malformed" and not self.bus_off:
            self._acc[i] += f.params["rate"] * dt
            while self._acc[i] >= 1.0:
                self._acc[i] -= 1.0
                self.outbox.append(self._malformed(i, f))
                self.counts["malformed.sent"] += 1

    def _inject_error(self, node: int, code: int | None, persistent: bool) -> None:
        self._device(node).inject_error(code, persistent=persistent)
        self.counts["driver_error.injected"] += 1

    def _malformed(self, i: int, f: Fault) -> can.Message:
        rng = self.rng[i]
        kind = rng.choice(f.params["types"])
        _node, wheel = rng.choice(self._drivers)
        arb, data, ext, rtr = wheel.kind.malformed(wheel, kind, self._stranger(), rng)
        self.counts[f"malformed.{kind}"] += 1
        if rtr:
            return can.Message(arbitration_id=arb, is_extended_id=False, is_remote_frame=True,
                               dlc=8)
        return can.Message(arbitration_id=arb, is_extended_id=ext, data=data)

    def _stranger(self) -> int:
        """A node id no wheel has (below 63, so that it suits every kind's id range)."""
        used = {n for n, _ in self._drivers}
        return next(n for n in range(62, 0, -1) if n not in used)

    # -- frames ----------------------------------------------------------------------------

    def node_of(self, msg: can.Message) -> int | None:
        if msg.is_extended_id or msg.is_error_frame:
            return None
        return self._node_of.get(msg.arbitration_id)

    def route(
        self, msg: can.Message, direction: str, now: float
    ) -> list[tuple[float, can.Message, bool]]:
        """What becomes of one frame: (due time, frame, keep its origin stamp) for each copy
        that leaves, none when it is lost."""
        if self.bus_off:
            self.counts["bus_off.dropped"] += 1
            return []
        node = self.node_of(msg)
        if node is not None and node in self.down:
            self.counts["reboot.dropped"] += 1
            return []
        out = [(now, msg, False)]
        for i in self.frame_active:
            f = self.faults[i]
            p = f.params
            if p["direction"] != "both" and p["direction"] != direction:
                continue
            if p["nodes"] is not None and node not in p["nodes"]:
                continue
            out = self._apply(i, f, out, direction, now)
            if not out:
                break
        return out

    def _apply(
        self,
        i: int,
        f: Fault,
        frames: list[tuple[float, can.Message, bool]],
        direction: str,
        now: float,
    ) -> list[tuple[float, can.Message, bool]]:
        rng, p, kind = self.rng[i], f.params, f.kind
        out: list[tuple[float, can.Message, bool]] = []
        for t, m, keep in frames:
            if kind == "frame_loss":
                if self._burst[i] > 0:
                    self._burst[i] -= 1
                elif rng.random() < p["rate"]:
                    self._burst[i] = p["burst"] - 1
                else:
                    out.append((t, m, keep))
                    continue
                self.counts["frame_loss.dropped"] += 1
            elif kind == "duplicate":
                out.append((t, m, keep))
                if rng.random() < p["rate"]:
                    out.append((t, copy.copy(m), keep))
                    self.counts["duplicate.sent"] += 1
            elif kind == "delay":
                extra = p["delay"] + (rng.uniform(0.0, p["jitter"]) if p["jitter"] else 0.0)
                out.append((t + extra, m, keep or p["stamp"] == "origin"))
                self.counts["delay.delayed"] += 1
            else:  # reorder
                key = (i, direction, m.arbitration_id | (m.is_extended_id << 31))
                held = self._held.get(key)
                if held is None and rng.random() < p["rate"]:
                    self._held[key] = (t, m, keep or p["stamp"] == "origin", now)
                    self.counts["reorder.held"] += 1
                    continue
                out.append((t, m, keep))
                if held is not None:
                    del self._held[key]
                    out.append((max(t, held[0]), held[1], held[2]))
        return out

    def expired_holds(self, now: float) -> list[tuple[float, str, can.Message, bool]]:
        """Held-back frames nothing followed within :data:`REORDER_TIMEOUT_S`, and those of
        reorder faults that ended."""
        out = self.outbox_later
        self.outbox_later = []
        for key in [k for k, v in self._held.items() if now - v[3] > REORDER_TIMEOUT_S]:
            t, m, keep, _ = self._held.pop(key)
            out.append((t, key[1], m, keep))
        return out

    # -- physics ---------------------------------------------------------------------------

    def _applies(self, f: Fault, w: int) -> bool:
        nodes = f.params.get("nodes")
        return nodes is None or self.plant.wheels[w].wheel.node_id in nodes

    def torques(self, right: float, left: float, dt: float) -> tuple[float, float]:
        """Wheel torques [N m] after saturation and lag (right, left)."""
        out = [right if math.isfinite(right) else 0.0, left if math.isfinite(left) else 0.0]
        for i, f in enumerate(self.faults):
            if f.kind == "torque_saturation" and self.state[i] == ACTIVE:
                lim = f.params["limit"]
                for w in (0, 1):
                    if self._applies(f, w) and abs(out[w]) > lim:
                        out[w] = math.copysign(lim, out[w])
                        self.counts["torque_saturation.clipped_steps"] += 1
            elif f.kind == "motor_lag":
                lag = self._lag[i]
                tau = f.params["time_constant"]
                for w in (0, 1):
                    if self.state[i] == ACTIVE and self._applies(f, w):
                        lag[w] += dt / (tau + dt) * (out[w] - lag[w])
                        out[w] = lag[w]
                    else:
                        lag[w] = out[w]  # follows the input, so the lag starts without a jump
        return out[0], out[1]

    def _mismatch(self) -> None:
        """The truth's parameters under the active model_mismatch faults, in schedule order
        (scales multiply; a later cm_offset wins). Speeds and pose carry on: the mass changes
        with the payload moving along."""
        base = self._base_params
        assert base is not None
        mass, inertia, cm = base.mass, base.inertia, base.cm_offset
        for i, f in enumerate(self.faults):
            if f.kind == "model_mismatch" and self.state[i] == ACTIVE:
                mass *= f.params["mass_scale"]
                inertia *= f.params["inertia_scale"]
                if f.params["cm_offset"] is not None:
                    cm = f.params["cm_offset"]
        self.plant.truth.params = dataclasses.replace(
            base, mass=mass, inertia=inertia, cm_offset=cm
        )

    def _encoder_hook(self, w: int, device: Any) -> Callable[[float, float, float], None]:
        original = device.set_motor_state
        gear = self.plant.wheels[w].wheel.mount.gear_ratio
        scale = gear / (2.0 * math.pi)  # wheel rad -> motor turns
        faults = [(i, f) for i, f in enumerate(self.faults) if f.kind == "encoder_noise"]

        def set_motor_state(turns: float, turns_per_s: float, torque: float) -> None:
            for i, f in faults:
                if self.state[i] != ACTIVE or not self._applies(f, w):
                    continue
                p, rng = f.params, self.rng[i]
                if p["angle_sigma"]:
                    turns += rng.gauss(0.0, p["angle_sigma"] * scale)
                if p["speed_sigma"]:
                    turns_per_s += rng.gauss(0.0, p["speed_sigma"] * scale)
                if p["counts_per_rev"]:
                    turns = math.floor(turns * p["counts_per_rev"]) / p["counts_per_rev"]
            original(turns, turns_per_s, torque)

        return set_motor_state

    # -- results ---------------------------------------------------------------------------

    def summary(self) -> dict[str, Any]:
        names = ("pending", "active", "done")
        return {
            **self.plan.as_dict(),
            "injected": self.injected,
            "armed_at_s": None if self.armed_at is None or self.origin is None
            else self.armed_at - self.origin,
            "states": [
                {
                    "index": f.index,
                    "kind": f.kind,
                    "state": names[self.state[i]],
                    "started_s": _rel(self.started_at[i], self.origin),
                    "ended_s": _rel(self.ended_at[i], self.origin),
                }
                for i, f in enumerate(self.faults)
            ],
            "counts": dict(sorted(self.counts.items())),
        }


def _rel(t: float | None, origin: float | None) -> float | None:
    return None if t is None or origin is None else t - origin


class FaultyBus(can.BusABC):
    """The plant's bus through the faults of ``injector`` (see the module doc). Owns ``inner``:
    :meth:`shutdown` closes it too."""

    def __init__(
        self,
        inner: can.BusABC,
        injector: FaultInjector,
        *,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.inner = inner
        self.injector = injector
        self._clock, self._wall = clock, wall
        # Stamps of our own (origin or arrival) need a bus that keeps the sender's.
        self._stamps = isinstance(inner, VirtualBus)
        if isinstance(inner, VirtualBus):
            inner.preserve_timestamps = True
        self._inbox: deque[can.Message] = deque()
        self._later: list[tuple[float, int, str, can.Message, bool]] = []
        self._seq = itertools.count()
        self.send_failed = 0
        super().__init__(channel=getattr(inner, "channel", None) or inner.channel_info)
        self.channel_info = f"{inner.channel_info} (with faults)"

    # -- plumbing --------------------------------------------------------------------------

    def _put(self, msg: can.Message, keep: bool) -> None:
        """On the wire towards the bridge."""
        if self._stamps and not keep:
            msg.timestamp = self._wall()
        self.inner.send(msg)

    def _deliver(self, due: float, direction: str, msg: can.Message, keep: bool,
                 now: float) -> None:
        if due > now:
            heapq.heappush(self._later, (due, next(self._seq), direction, msg, keep))
        elif direction == COMMANDS:
            self._inbox.append(msg)
        else:
            try:
                self._put(msg, keep)
            except can.CanError:
                self.send_failed += 1

    def _tick(self, now: float) -> None:
        inj = self.injector
        inj.update(now)
        if inj.outbox:
            frames, inj.outbox = inj.outbox, []
            for f in frames:
                try:
                    self._put(f, False)
                except can.CanError:
                    self.send_failed += 1
        for due, direction, msg, keep in inj.expired_holds(now):
            self._deliver(due, direction, msg, keep, now)
        later = self._later
        while later and later[0][0] <= now:
            _, _, direction, msg, keep = heapq.heappop(later)
            if inj.bus_off:  # a frame waiting in a queue is lost with the bus
                inj.counts["bus_off.dropped"] += 1
                continue
            self._deliver(now, direction, msg, keep, now)

    # -- BusABC ----------------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        now = self._clock()
        self._tick(now)
        if self._stamps:
            msg = copy.copy(msg)  # the caller's frame keeps its own stamp
            msg.timestamp = self._wall()
        routed = self.injector.route(msg, FEEDBACK, now)
        for i, (due, m, keep) in enumerate(routed):
            if due > now or i > 0:
                self._deliver(due, FEEDBACK, m, keep, now)
            else:
                self._put(m, keep)  # the frame itself: a failure is the caller's to count

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        now = self._clock()
        self._tick(now)
        if self._inbox:
            return self._inbox.popleft(), True
        if self._later:
            wait = max(0.0, self._later[0][0] - now)
            timeout = wait if timeout is None else min(timeout, wait)
        msg = self.inner.recv(timeout)
        now = self._clock()
        if msg is not None:
            for due, m, _keep in self.injector.route(msg, COMMANDS, now):
                self._deliver(due, COMMANDS, m, False, now)
        self._tick(now)
        return (self._inbox.popleft() if self._inbox else None), True

    def _apply_filters(self, filters: Any) -> None:
        if filters is not None:  # None comes from BusABC's constructor: keep the inner's
            self.inner.set_filters(filters)

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()
