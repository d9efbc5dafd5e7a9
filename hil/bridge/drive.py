"""A controller session on a bus: find the drivers, arm them, run the plan on the 5 ms loop, disarm.

Phases (:meth:`Drive.session`):

1. *presence*: every configured node must send heartbeats and encoder estimates (a driver
   with a stepped bring-up: its heartbeat only; its feedback starts with the bring-up);
2. on the loop (:class:`hil.rt.PeriodicLoop`), *arming*: each host's ``arm_frames``, then zero
   commands every period (they feed the drivers' watchdogs) until a heartbeat shows closed
   loop; a driver that stays idle or reports a fault ends the session naming it. A host with
   a stepped bring-up (:class:`~drivers.base.SteppedArming`) gets ``poll(now)`` every
   period instead, until ``arming_done()``; its ``arm_error()`` ends the session;
3. on the loop, *the plan*, from the cycle the last driver armed: each cycle drains the
   received frames without blocking, updates the feedback and the odometry, computes the
   controller's command for the plan time t0 + j period and sends it. The run lasts to the
   plan's rest point plus ``control.settle_time`` (the controller's rest hold after tf);
4. *disarming*, on every exit path: the end of the run, a fault, an exception, SIGINT/SIGTERM.

Watchdog: a node whose encoder feedback is older than ``bus.feedback_timeout``, or whose
heartbeat shows it left closed loop, ends the loop at once: zero commands, disarm, and a
:class:`DriveFault` naming the node (exit status 3).

Cycle frames: what the configured driver kinds need from the bus master every cycle (a SYNC:
:func:`~hil.bridge.wheels.cycle_frames`) goes out after the cycle's commands (the drives apply
them and sample their feedback on it), from the first arming cycle on.

The estimated state starts at the plan's start plus the case's ``initial_offset`` (where the
case says the robot stands) and moves by odometry.

Goals while driving (``DriveOptions.goals``, a :class:`~hil.bridge.goals.GoalQueue`, fed by
``--goals`` or the live view): the cycle follows the queue's tracks (see
:mod:`hil.bridge.cycle`); the run ends when held at rest with no goal pending for
``DriveOptions.idle_timeout``; the measures then compare with the reference stitched from
every track followed.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import can
import numpy as np

from drivers.base import DriverHost, SteppedArming

from ..config import public
from ..core.control import Controller
from ..core.setup import astuple_flat
from ..rt import PeriodicLoop, RealtimeOptions
from .bus import BusSpec
from .cycle import ControlCycle
from .drive_log import DriveLog
from .reactions import DriveFault, error_text
from .record import RunRecord
from .wheels import Wheel

if TYPE_CHECKING:
    from ..sessionlog.records import RecordSink

__all__ = ["Drive", "DriveFault", "DriveOptions"]

GOALS_RECORD_S = 1800.0  # with goals the run has no fixed end: cycles recorded for this long


class StoppedBeforeLoop(Exception):
    """A stop (SIGINT/SIGTERM) while waiting for the drivers, before the loop started."""


@dataclass
class DriveOptions:
    feedback_timeout: float = 0.025
    arm_timeout: float = 1.0
    wait_timeout: float = 1.0  # for the drivers' first heartbeats and encoder estimates
    realtime: RealtimeOptions = field(default_factory=RealtimeOptions)
    spin_s: float | None = None
    hold_cycles: int | None = None  # stale feedback: last command held; None: timeout / period
    rearm_after_reboot: bool = False
    goals: Any = None  # hil.bridge.goals.GoalQueue: goals while driving
    idle_timeout: float | None = None  # with goals: held at rest this long, then disarmed

    def recorded(self) -> dict[str, Any]:
        """What the drive ran with (the timeouts its reactions used), for the summary and the
        log: the configuration's, or what an option changed."""
        return {"feedback_timeout": self.feedback_timeout, "arm_timeout": self.arm_timeout,
                "wait_timeout": self.wait_timeout, "hold_cycles": self.hold_cycles,
                "rearm_after_reboot": self.rearm_after_reboot,
                "idle_timeout": self.idle_timeout}

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any], **kw: Any) -> DriveOptions:
        b = cfg["bus"]
        kw.setdefault("hold_cycles", b.get("hold_cycles"))
        kw.setdefault("rearm_after_reboot", bool(b.get("rearm_after_reboot")))
        kw.setdefault("feedback_timeout", b["feedback_timeout"])
        kw.setdefault("arm_timeout", b["arm_timeout"])
        kw.setdefault("wait_timeout", b["arm_timeout"])
        return cls(**kw)


class Drive:
    """One session of the controller with the configured wheel drivers on an open bus."""

    def __init__(
        self,
        cfg: Mapping[str, Any],
        bus: can.BusABC,
        spec: BusSpec | None = None,
        options: DriveOptions | None = None,
        stop: threading.Event | None = None,
        info: Callable[[str], None] | None = None,
        log: RecordSink | None = None,
        request: threading.Event | None = None,
        reason: Callable[[], str] | None = None,
    ) -> None:
        self.cfg = cfg
        self.bus = bus
        self.spec = spec
        self.options = options if options is not None else DriveOptions.from_config(cfg)
        # ``stop`` ends the loop at once (the drivers are disarmed); ``request`` asks for the
        # controlled stop (SIGINT, SIGTERM, a live client's stop), ``reason()`` says whose.
        self.stop = stop if stop is not None else threading.Event()
        self.stop_request = request if request is not None else threading.Event()
        self.stop_reason = reason if reason is not None else (lambda: "a stop request")
        self.info = info if info is not None else (lambda _text: None)
        options = self.options
        self.cycle = cycle = ControlCycle.from_config(
            cfg, bus.recv, feedback_timeout=options.feedback_timeout,
            arm_timeout=options.arm_timeout, hold_cycles=options.hold_cycles,
            rearm_after_reboot=options.rearm_after_reboot,
            bus=str(spec) if spec is not None else "the bus",
        )
        self.setup = setup = cycle.setup
        self.mode = cycle.mode
        self.wheels: list[Wheel] = cycle.wheels
        self.hosts: list[DriverHost] = cycle.hosts
        self.reactions, self.router, self.odometry = cycle.reactions, cycle.router, cycle.odometry
        # Stepped bring-up by poll() (SteppedArming); the master's cycle frames are the cycle's.
        self.stepped = [isinstance(host, SteppedArming) for host in self.hosts]
        self.filters = [f for host in self.hosts for f in host.rx_filters()]
        self.times, self.ref = cycle.times, cycle.ref
        self.goals = options.goals
        capacity = self.times.size
        if self.goals is not None:
            cycle.take_goals(self.goals, options.idle_timeout)
            capacity = max(capacity, int(GOALS_RECORD_S / setup.dt))
        self.record = RunRecord(capacity)
        self.sent = self.send_failed = 0
        self.fault: DriveFault | None = None
        self.interrupted = False
        self.loop: PeriodicLoop | None = None
        # The session log (hil.bridge.drive_log): frames, cycles, loop timing, events.
        self.session_log: DriveLog | None = None
        if log is not None:
            params = setup.model_params
            self.session_log = session_log = DriveLog(
                log, t0=setup.plan.t0, dt=setup.dt, mode=self.mode, wheels=self.wheels,
                plan_x=self.ref[0], plan_y=self.ref[4], half_track=float(params.half_track),
                wheel_radius=float(params.wheel_radius),
            )
            self.reactions.sink = session_log.event
            self.router.on_frame = session_log.rx
            cycle.log_event = session_log.event

    # -- what the cycle did ----------------------------------------------------------------

    @property
    def completed(self) -> bool:
        return self.cycle.completed

    @property
    def armed_any(self) -> bool:
        """Arm frames went out: a disarm is owed."""
        return self.cycle.arming.started

    @property
    def controller(self) -> Controller:
        """The cycle's controller: a live client's gain and limit changes go to it."""
        return self.cycle.controller

    @property
    def received(self) -> int:
        return self.router.received

    # -- frames ----------------------------------------------------------------------------

    def _send(self, frames: list[can.Message]) -> None:
        session_log = self.session_log
        for frame in frames:
            try:
                self.bus.send(frame)
                self.sent += 1
                if session_log is not None:
                    session_log.tx(frame)
            except (can.CanError, OSError) as e:
                self.send_failed += 1
                self.reactions.send_failed(e)  # a bus that is gone ends the run

    def _pump(self, seconds: float, done: Callable[[], bool]) -> bool:
        """Receive for up to ``seconds`` (before the loop, where waiting is fine); True as soon
        as ``done()`` holds."""
        end = time.monotonic() + seconds
        while True:
            if self.stop.is_set() or self.stop_request.is_set():
                raise StoppedBeforeLoop()
            if done():
                return True
            now = time.monotonic()
            if now >= end:
                return False
            try:
                msg = self.bus.recv(timeout=min(0.01, end - now))
                while msg is not None:
                    self.router.dispatch(msg)
                    msg = self.bus.recv(timeout=0.0)
            except (OSError, can.CanOperationError) as e:  # the bus is gone: one line, exit 3
                self.reactions.lose_bus(f"receive failed: {error_text(e)}")
                raise DriveFault(self.reactions.stop_text(), None) from None

    # -- phases ----------------------------------------------------------------------------

    def wait_present(self) -> None:
        timeout = self.options.wait_timeout

        # A driver with a stepped bring-up is present by its heartbeat (or boot-up message):
        # its feedback flows only once the bring-up has set it up.
        needs_feedback = [not s for s in self.stepped]

        def present() -> bool:
            return all(
                host.feedback.heartbeat_stamp is not None
                and (host.feedback.stamp is not None or not fb)
                for host, fb in zip(self.hosts, needs_feedback)
            )

        if self._pump(timeout, present):
            return
        where = f" on {self.spec}" if self.spec is not None else ""
        for wheel, host in zip(self.wheels, self.hosts):
            if host.feedback.heartbeat_stamp is None:
                raise DriveFault(wheel.kind.absent_text(wheel, timeout, where), wheel.node_id)
            if host.feedback.stamp is None:
                raise DriveFault(
                    f"{wheel.label}: heartbeats but no encoder estimates within {timeout:g} s: "
                    "enable its cyclic encoder message (docs/bringup.md)",
                    wheel.node_id,
                )

    def _sync_odometry(self) -> None:
        r, left = self.hosts[0].feedback, self.hosts[1].feedback
        if r.stamp is None or left.stamp is None:
            return  # a stepped driver reports only once armed: the first update then is the start
        self.odometry.update(r.angle, left.angle, r.speed, left.speed)

    def run(self) -> None:
        """Arming and the plan, both on the loop (:class:`~hil.bridge.cycle.ControlCycle`);
        returns when the run is complete, stopped or faulted."""
        cycle, record, send = self.cycle, self.record.add, self._send
        session_log = self.session_log
        arming = cycle.arming
        request = self.stop_request

        def step(k: int, deadline: float) -> bool:
            if session_log is not None:
                session_log.cycle_start(k, deadline)
            if request.is_set() and cycle.stop is None:
                self._start_stop(deadline)
            frames, done = cycle.step(deadline)
            send(frames)
            if done.j >= 0:
                if done.plan_start and session_log is not None:
                    session_log.plan_start(k, deadline, arming.time_s or 0.0, arming.cycles)
                ref = done.ref
                record(done.j, done.t, done.state, done.right, done.left, ref[0], ref[4],
                       done.latency)
                if session_log is not None:
                    session_log.cycle(done.j, done.state, done.right, done.left, done.ref,
                                      done.latency)
            return not done.last

        cycle.warm_up()
        if self.goals is not None:
            self.goals.start(cycle.track)
        options = self.options
        kw: dict[str, Any] = {} if options.spin_s is None else {"spin_s": options.spin_s}
        self.loop = PeriodicLoop(self.setup.dt, stop=self.stop, realtime=options.realtime, **kw)
        if session_log is not None:
            session_log.attach(self.loop)
        try:
            self.loop.run(step)
        except (OSError, can.CanOperationError) as e:  # a receive on a bus that is gone
            self.reactions.lose_bus(f"receive failed: {error_text(e)}")
            send(cycle.halt())
        finally:
            if self.goals is not None:
                self.goals.shutdown()
                self._stitch_tracks()
        self.fault = cycle.fault
        if not self.completed and self.fault is None:
            self.interrupted = True
        stop = cycle.stop
        if stop is not None and stop.outcome is None and self.fault is None:
            # The loop ended before the stop did: a second signal (or the caller's stop).
            stop.outcome, stop.ended_at = "disarmed at once", time.monotonic()
            text = "stop: a second signal: disarming at once"
            self.info(text)
            if session_log is not None:
                session_log.event("warning", text)
        if session_log is not None:
            session_log.loop_end(self.completed, self.interrupted)

    def _stitch_tracks(self) -> None:
        """After a run with goals: the reference over every recorded cycle, each cycle from
        the track it followed, as ``times`` and ``ref`` (what the measures compare with)."""
        n = max(self.times.size, (int(self.record.indices().max()) + 1) if self.record.n else 0)
        setup = self.setup
        times = np.asarray(setup.plan.t0 + setup.dt * np.arange(n), dtype=np.float64)
        ref = np.zeros((8, n))
        tracks = self.cycle.tracks
        starts = [t.k0 for t in tracks] + [n]
        for track, a, b in zip(tracks, starts, starts[1:]):
            if b > a:
                ref[:, a:b] = np.vstack(astuple_flat(track.plan.sample(times[a:b])))
        self.times, self.ref = times, ref

    def _start_stop(self, now: float) -> None:
        """The controlled stop, from this cycle on: printed, and room for its samples."""
        stop = self.cycle.request_stop(now, self.stop_reason())
        if stop.rows is None:
            self.info(f"stop ({stop.why}) before the plan started: disarming")
            return
        self.record.mark_stop()
        self.record.reserve(len(stop.rows))
        self.info(f"stop ({stop.why}): from {stop.speed:.3f} m/s to rest in "
                  f"{stop.duration:.2f} s at most {self.setup.stop_decel:g} m/s^2, then "
                  "disarming; a second SIGINT disarms at once")

    def interruption(self) -> str:
        """How an interrupted session ended, in a few words."""
        stop = self.cycle.stop
        if stop is None:
            return "stopped before the loop" if self.loop is None else "stopped"
        return stop.describe()

    def disarm(self) -> None:
        if not self.armed_any:
            return
        for host in self.hosts:
            self._send(host.disarm_frames())
        if self.session_log is not None:
            labels = ", ".join(wheel.label for wheel in self.wheels)
            self.session_log.event("info", f"disarmed: {labels}")

    def session(self) -> None:
        """Presence, arming, loop; disarms on the way out whatever happened. Raises
        :class:`DriveFault` (after disarming) when a driver ended it."""
        try:
            self.wait_present()
            if self.session_log is not None:
                present = ", ".join(wheel.label for wheel in self.wheels)
                self.session_log.event("info", f"present: {present}")
            self._sync_odometry()
            for wheel, host in zip(self.wheels, self.hosts):
                fault = host.fault()
                if fault:
                    self.info(f"{wheel.label}: clearing errors before arming: {fault}")
                    if self.session_log is not None:
                        self.session_log.event("warning",
                                               f"{wheel.label}: clearing errors: {fault}")
            self.run()
        except DriveFault as e:
            self.fault = e
            if self.session_log is not None:
                self.session_log.event("error", f"fault: {e}")
        except StoppedBeforeLoop:
            self.interrupted = True
            if self.session_log is not None:
                self.session_log.event("warning", "stopped (SIGINT/SIGTERM) before the loop")
        finally:
            self.disarm()
            if self.session_log is not None:
                self.session_log.finish()
        if self.fault is not None:
            raise self.fault

    # -- results ---------------------------------------------------------------------------

    def _goal_summary(self) -> dict[str, Any]:
        """The queue's summary, each accepted goal with the run's closest approach to its end
        after its switch (``miss_m``) and when (``t_s``)."""
        out: dict[str, Any] = self.goals.summary()
        if not self.record.n:
            return out
        t = self.record.column("t")
        x, y = self.record.column("x"), self.record.column("y")
        for g in out["goals"]:
            if g["status"] != "accepted" or g["end"] is None:
                continue
            sel = t >= g["t_switch"]
            if sel.any():
                d = np.hypot(x[sel] - g["end"][0], y[sel] - g["end"][1])
                i = int(np.argmin(d))
                g["miss_m"], g["t_s"] = float(d[i]), float(t[sel][i])
        return out

    def summary(self) -> dict[str, Any]:
        setup = self.setup
        limit = setup.limits.wheel_torque if setup.model == "dynamic" else setup.limits.wheel_speed
        out: dict[str, Any] = {
            "parameters": public(self.cfg),
            "bus": self.spec.as_dict() if self.spec is not None else None,
            "mode": self.mode,
            "drive_options": self.options.recorded(),
            "completed": self.completed,
            "interrupted": self.interrupted,
            "fault": str(self.fault) if self.fault is not None else None,
            **self.record.summary(setup.plan.tf, float(limit)),
            "stop": self.cycle.stop.as_dict() if self.cycle.stop is not None else None,
            "arm_cycles": self.cycle.arming.cycles,
            "arm_time_s": self.cycle.arming.time_s,
            "t_plan_end": setup.plan.tf,
            "t_rest": setup.plan.t_end,
            "t_run_end": float(self.times[-1]),
        }
        if setup.plan.waypoints and self.record.n:
            from ..core.route import route_summary

            out["route"] = route_summary(setup.plan, setup.bounds(), self.record.column("t"),
                                         self.record.column("x"), self.record.column("y"))
        if self.goals is not None:
            out["goals"] = self._goal_summary()
        loop = self.loop
        out["loop"] = (
            {**loop.stats.summary(), **self.record.feedback_latency(), "warnings": loop.warnings}
            if loop is not None
            else None
        )
        rejected: dict[str, int] = {}
        for host in self.hosts:
            for reason, n in getattr(host, "rejected", {}).items():
                rejected[reason] = rejected.get(reason, 0) + n
        out["frames"] = {
            "sent": self.sent,
            "received": self.received,
            "ignored": self.router.ignored,
            "rejected": rejected,
            "send_failed": self.send_failed,
        }
        start = loop.stats.start_ns if loop is not None else None
        out["reactions"] = self.reactions.summary(start * 1e-9 if start else None)
        out["drivers"] = [
            {
                "side": wheel.side,
                "driver": wheel.driver,
                "node_id": wheel.node_id,
                "state": host.feedback.state,
                "errors": list(host.feedback.errors),
                "fault": host.fault(),
            }
            for wheel, host in zip(self.wheels, self.hosts)
        ]
        return out
