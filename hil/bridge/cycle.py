"""One control cycle of the drive, readable top to bottom and testable without a bus or a thread.

:meth:`ControlCycle.step` at loop time ``now``:

1. drains the received frames (non-blocking) into the hosts' feedback;
2. while the drivers are not armed yet, one arming step (:mod:`hil.bridge.arming`);
3. the reactions (:mod:`hil.bridge.reactions`): run, hold the last command, zero, or stop;
4. odometry from the new feedback, both wheels brought to one sample time;
5. the controller's command for the plan's sample, or the held or zero one;
6. the command frames (and the master's cycle frames after them, e.g. a SYNC);

and returns the frames to send and a :class:`CycleRecord` of what it did. Sending, logging
and the clock are the caller's (:class:`hil.bridge.drive.Drive`).

The plan's sample follows the loop clock: a cycle the loop skipped (an overrun) skips its
sample too, so plan time stays ``t0 + (now - start)``.

Goals while driving (:meth:`ControlCycle.take_goals`): the reference is then a
:class:`~hil.bridge.goals.Track` that the goal queue may replace at a cycle of its choosing
(``GoalQueue.take``, one attribute read a cycle), and the run does not end with the plan: it
holds at rest, armed, while no goal is pending, until the idle timeout.

:meth:`ControlCycle.request_stop` (SIGINT, SIGTERM, a live client) replaces the rest of the plan
by a stop from the current reference (:func:`hil.core.planner.plan_stop`: decelerating at no
more than ``limits.stop_decel``), which the controller tracks until the robot is at rest
(:data:`STOP_REST_SPEED`, :data:`STOP_REST_YAW` for :data:`REST_CYCLES` cycles once the
stop's reference is still) or ``control.settle_time`` (at least :data:`STOP_SETTLE_MIN_S`)
after the stop's end, whichever comes first; then the cycle sends zero commands and the loop
ends (the caller disarms).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import can
import numpy as np

from drivers.base import DriverHost, SteppedArming

from ..core.flatness import FlatState
from ..core.odometry import Odometry, State
from ..core.planner import Plan, plan_stop
from ..core.setup import Setup, astuple_flat
from ..core.xp import SCALAR
from .arming import Arming
from .reactions import HOLD, RUN, STOP, DriveFault, Reactions
from .router import Router
from .wheels import Wheel, configured_wheels, cycle_frames, make_host

ARMING = -2  # CycleRecord.verdict of a cycle spent arming (else RUN, HOLD, ZERO or STOP)
REST: State = (0.0, 0.0, 0.0, 0.0, 0.0)
NO_REF: tuple[float, ...] = ()
# A stop ends once the estimate is this still for REST_CYCLES cycles in a row: 2 mm/s, and
# the wheels' part of the yaw rate as slow (b w, b = 0.2 m).
STOP_REST_SPEED = 2e-3  # [m/s]
STOP_REST_YAW = 1e-2  # [rad/s]
REST_CYCLES = 5
# After the stop's reference is still, the robot gets control.settle_time, and at least this,
# to come to rest (the yaw damping takes a few tenths of a second; longer on a loaded machine).
STOP_SETTLE_MIN_S = 2.0


@dataclass(slots=True)
class CycleRecord:
    """What one cycle did: ``j`` the plan's sample (-1 while arming), ``t`` its plan time, the
    state the controller used, the commands (right, left) and the reference it followed."""

    verdict: int
    j: int = -1
    t: float = math.nan
    state: State = REST
    right: float = 0.0
    left: float = 0.0
    ref: tuple[float, ...] = NO_REF
    plan_start: bool = False  # the first cycle of the plan (the last driver armed in it)
    last: bool = False  # the loop ends after this cycle
    latency: float = math.nan  # feedback to command [s]; NaN unless computed from new feedback


@dataclass
class Stop:
    """A stop requested at loop time ``requested_at`` for ``why``: from plan time ``t`` (grid
    sample ``k``) along ``plan`` (None: requested before the plan started), sampled as
    ``rows``; it ends at rest, or at plan time ``deadline`` at the latest."""

    why: str
    requested_at: float
    t: float = math.nan
    k: int = 0
    plan: Plan | None = None
    rows: list[tuple[float, ...]] | None = None
    deadline: float = math.inf
    speed: float = 0.0  # of the reference when it was requested [m/s]
    started_at: float | None = None  # loop time of its first sample
    rest_cycles: int = 0
    outcome: str | None = None  # "at rest" | "time bound" | "before the plan" | the caller's
    ended_at: float | None = None  # loop time

    @property
    def duration(self) -> float:
        """The stop's reference from its start to rest [s]."""
        return self.plan.t_end - self.t if self.plan is not None else 0.0

    def describe(self) -> str:
        """How the stop ended, in a few words."""
        took = self.as_dict()["took_s"]
        return {
            "at rest": f"{self.why}: controlled stop, at rest after {took or 0.0:.2f} s",
            "time bound": f"{self.why}: controlled stop, not at rest when its time was up",
            "disarmed at once": f"{self.why}, then a second signal: disarmed at once during "
                                "the stop",
        }.get(self.outcome or "", f"{self.why} before the plan started")

    def as_dict(self) -> dict[str, Any]:
        took = (self.ended_at - self.requested_at if self.ended_at is not None else None)
        return {"why": self.why, "outcome": self.outcome, "t_s": self.t if self.plan else None,
                "from_speed_mps": self.speed, "stop_duration_s": self.duration,
                "bound_s": self.deadline - self.t if self.plan else None, "took_s": took}


class ControlCycle:
    """The drive's cycle over ``hosts`` (right, left); ``recv(timeout)`` reads one frame or None.

    The run is complete after the plan's last sample. ``log_event(level, text)`` receives the
    cycle's own events (an arming refusal, a watchdog stop).
    """

    def __init__(
        self,
        setup: Setup,
        wheels: Sequence[Wheel],
        hosts: Sequence[DriverHost],
        reactions: Reactions,
        router: Router,
        odometry: Odometry,
        recv: Callable[[float], can.Message | None],
        *,
        mode: str,
        arm_timeout: float,
        cycle_frames: Sequence[can.Message] = (),
        wall: Callable[[], float] = time.time,
        log_event: Callable[[str, str], None] | None = None,
    ) -> None:
        self.setup = setup
        self.wheels, self.hosts = list(wheels), list(hosts)
        self.reactions, self.router, self.odometry = reactions, router, odometry
        self.recv = recv
        # The plan on its grid: F_d and derivatives (x then y) at times t0 + j dt, as rows of
        # Python floats (indexing numpy scalars costs more than the controller's math).
        self.times = setup.times()
        self.ref = np.vstack(astuple_flat(setup.plan.sample(self.times)))
        self.rows: list[tuple[float, ...]] = [tuple(r) for r in self.ref.T.tolist()]
        self.t0, self.dt = float(setup.plan.t0), float(setup.dt)
        # Routes: the heading the low-speed law tracks (turns on the spot); else None.
        self.headings: list[tuple[float, ...] | None] = (
            list(setup.plan.heading_rows(self.times, float(setup.v_min)))
            if setup.plan.tracks_heading else [None] * len(self.rows)
        )
        self.goals: Any = None  # hil.bridge.goals.GoalQueue, with take_goals()
        self.track: Any = None
        self.tracks: list[Any] = []  # every track followed, in order (each from its k0)
        self._idle_cycles: int | None = None
        self._settle_cycles = 0
        self._idle_since = -1
        self.mode = mode
        self._sync_out = list(cycle_frames)  # the same frames every cycle: built once
        self.sync = bool(self._sync_out)
        self.wall = wall
        self.log_event = log_event
        self.arming = Arming(wheels, hosts, mode, arm_timeout, self._sync_out)
        self.controller = setup.controller(SCALAR)
        self._pollers = [host for host in self.hosts if isinstance(host, SteppedArming)]
        self._held = (0.0, 0.0)  # the last commands computed, for cycles that hold them
        # Encoder stamps are the bus's receive times on the wall clock (socketcan, virtual);
        # a skew or an age beyond this means another time base: not corrected for.
        self.max_age = 4.0 * self.dt
        self.plan_started_at: float | None = None  # loop time of the plan's first sample
        self.completed = False
        self.fault: DriveFault | None = None
        self.stop: Stop | None = None

    @classmethod
    def from_config(
        cls,
        cfg: Mapping[str, Any],
        recv: Callable[[float], can.Message | None],
        *,
        feedback_timeout: float,
        arm_timeout: float,
        hold_cycles: int | None = None,
        rearm_after_reboot: bool = False,
        bus: str = "the bus",
        wall: Callable[[], float] = time.time,
    ) -> ControlCycle:
        """The cycle of the configured robot and wheels: hosts, reactions, router, odometry
        placed at the plan's start plus the case's ``initial_offset``, the plan sampled on its
        grid."""
        setup = Setup.from_config(cfg)
        mode = "torque" if setup.model == "dynamic" else "velocity"
        wheels = configured_wheels(cfg)
        hosts = [make_host(wheel, cfg, answer_timeout=feedback_timeout, arm_timeout=arm_timeout)
                 for wheel in wheels]
        reactions = Reactions(
            wheels, hosts, setup.dt, feedback_timeout=feedback_timeout, arm_timeout=arm_timeout,
            hold_cycles=hold_cycles, rearm_after_reboot=rearm_after_reboot, mode=mode, bus=bus,
            wall=wall,
        )
        params = setup.model_params
        odometry = Odometry(float(params.wheel_radius), float(params.half_track))
        start, offset = setup.plan.start, setup.offset
        odometry.reset(start.x + float(offset[0]), start.y + float(offset[1]),
                       start.phi + float(offset[2]))
        return cls(setup, wheels, hosts, reactions, Router(hosts, reactions), odometry, recv,
                   mode=mode, arm_timeout=arm_timeout, cycle_frames=cycle_frames(wheels),
                   wall=wall)

    def take_goals(self, queue: Any, idle_timeout: float | None) -> None:
        """Follow goals from ``queue`` (hil.bridge.goals.GoalQueue) after the case's plan; at
        rest with none pending, hold for ``idle_timeout`` seconds (None: until the source
        ends, then for control.settle_time) before the run completes."""
        from .goals import Track

        self.goals = queue
        k_rest = int(round((self.setup.plan.t_end - self.t0) / self.dt))
        self.track = Track(self.setup.plan, 0, self.rows, self.headings, k_rest)
        self.tracks = [self.track]
        self._idle_cycles = None if idle_timeout is None else int(round(idle_timeout / self.dt))
        self._settle_cycles = int(round(self.setup.settle_time / self.dt))

    def _goal_reference(self, j: int) -> tuple[tuple[float, ...], tuple[float, ...] | None]:
        """With goals: this cycle's reference, from a new track if the queue starts one now."""
        new = self.goals.take(j)
        if new is not None:
            self.track = new
            self.tracks.append(new)
            self.controller.t_hold = new.plan.tf
        row: tuple[tuple[float, ...], tuple[float, ...] | None] = self.track.row(j)
        return row

    def _goals_done(self, j: int) -> bool:
        """With goals: the run ends once held at rest, no goal pending, for the idle timeout
        (or, the source having ended, for the settle time)."""
        if j < self.track.k_rest or not self.goals.idle():
            self._idle_since = -1
            return False
        if self._idle_since < 0:
            self._idle_since = j
        waited = j - self._idle_since
        return (self._idle_cycles is not None and waited >= self._idle_cycles) or (
            self.goals.closed and waited >= self._settle_cycles)

    def warm_up(self) -> None:
        """A first call costs more than later ones (far more on a slow machine): make it
        before any driver is armed, on a controller of its own."""
        self.setup.controller(SCALAR).command(self.t0, self.odometry.state, self.rows[0])

    # -- the cycle -------------------------------------------------------------------------

    def step(self, now: float) -> tuple[list[can.Message], CycleRecord]:
        """One cycle at loop time ``now`` [s]: the frames to send and what it did."""
        self.router.drain(self.recv)
        frames: list[can.Message] = []
        stop = self.stop
        if stop is not None and stop.plan is None:  # requested before the plan: no motion yet
            frames += self._zero_armed()
            self._end_stop(stop, now, "before the plan")
            return frames, CycleRecord(ARMING, last=True)
        plan_start = False
        if self.plan_started_at is None:
            arming = self.arming
            frames += arming.step(now)
            if arming.fault is not None:
                self.fault = arming.fault
                self._event("error", f"arming failed: {arming.fault}")
                return frames, CycleRecord(ARMING, last=True)
            if not arming.done:
                return frames, CycleRecord(ARMING)
            # The last driver armed in this cycle: its feedback is the odometry's start, and
            # the plan's first sample is this cycle's.
            start_right, start_left = self.hosts[0].feedback, self.hosts[1].feedback
            self.odometry.update(start_right.angle, start_left.angle, start_right.speed,
                                 start_left.speed)
            self.plan_started_at = now
            plan_start = True

        verdict, more = self.reactions.cycle(now, self.router.received)
        frames += more
        if verdict == STOP:
            frames += self.halt()
            return frames, CycleRecord(STOP, last=True)

        state, latency_from = self._estimate()
        if stop is None:
            j = round((now - self.plan_started_at) / self.dt)
            if self.goals is None:
                j = min(j, len(self.rows) - 1)
                ref, heading = self.rows[j], self.headings[j]
            else:  # the goal queue's seam: a new track from this cycle on, or none
                ref, heading = self._goal_reference(j)
            t = self.t0 + j * self.dt
        else:
            (j, t, ref), heading = self._stop_sample(stop, now), None
        latency = math.nan
        if verdict == RUN:
            right, left = self._held = self.controller.command(t, state, ref, heading)
            # Feedback to command: from the older of the two feedback frames it came from
            # (both new this cycle); outside [0, timeout] it is another clock's.
            latency = self.wall() - latency_from
            if not 0.0 <= latency <= self.reactions.timeout:
                latency = math.nan
        elif verdict == HOLD:
            self.controller.command(t, state, ref, heading)  # its extension keeps plan time
            right, left = self._held
        else:  # ZERO: a driver is re-arming
            right = left = 0.0
        if stop is not None:
            last = self._stop_done(stop, now, t, state)
        else:
            last = j >= len(self.rows) - 1 if self.goals is None else self._goals_done(j)
        if last and stop is not None:
            right = left = 0.0  # at rest (or out of time): nothing more to hold against
        right_host, left_host = self.hosts
        frames += right_host.command_frames(right)
        frames += left_host.command_frames(left)
        for poller in self._pollers:  # heartbeat supervision (nothing once armed)
            frames += poller.poll(now)
        if self.sync:
            frames += self._sync_out  # after the commands: the drives apply them on it
        if last and stop is None:
            self.completed = True
        return frames, CycleRecord(verdict, j, t, state, right, left, ref, plan_start, last,
                                   latency)

    def _estimate(self) -> tuple[State, float]:
        """The odometry's state at this cycle, from the feedback the reactions found new, and
        the stamp of the older of the two feedback frames it used."""
        odometry = self.odometry
        right, left = self.hosts[0].feedback, self.hosts[1].feedback
        stamp_r, stamp_l = right.stamp, left.stamp
        assert stamp_r is not None and stamp_l is not None  # both armed with feedback
        # Wheels sampled at different instants (two protocols, two encoder phases): both
        # angles at the newer sample time, or the pose would turn by their difference.
        skew = stamp_r - stamp_l
        if self.reactions.moved:
            if 0.0 < skew < self.max_age:
                odometry.update(right.angle, left.angle + left.speed * skew, right.speed,
                                left.speed)
            elif 0.0 < -skew < self.max_age:
                odometry.update(right.angle - right.speed * skew, left.angle, right.speed,
                                left.speed)
            else:
                odometry.update(right.angle, left.angle, right.speed, left.speed)
        # Feedback is up to one encoder period old: the state now, moving on from it.
        age = self.wall() - (stamp_r if skew > 0.0 else stamp_l)
        state = odometry.predict(age if 0.0 < age < self.max_age else 0.0)
        return state, (stamp_l if skew > 0.0 else stamp_r)

    # -- stopping --------------------------------------------------------------------------

    def request_stop(self, now: float, why: str) -> Stop:
        """Stop from the reference of this cycle on (module doc); a second request changes
        nothing. Returns the stop (its ``plan`` None: the plan had not started)."""
        if self.stop is not None:
            return self.stop
        stop = self.stop = Stop(why, now)
        if self.plan_started_at is None:
            self._event("warning", f"stop ({why}) before the plan started: disarming")
            return stop
        j = round((now - self.plan_started_at) / self.dt)
        if self.goals is None:
            j = min(j, len(self.rows) - 1)
            current = self.rows[j]
        else:
            current = self.track.row(j)[0]
        stop.k, stop.t = j, self.t0 + j * self.dt
        at = FlatState(*current[:8])
        stop.speed = math.hypot(at.x1, at.y1)
        stop.plan = plan = plan_stop(at, stop.t, self.setup.stop_decel, self.odometry.phi)
        stop.deadline = plan.t_end + max(self.setup.settle_time, STOP_SETTLE_MIN_S)
        n = math.ceil((stop.deadline - stop.t) / self.dt - 1e-9) + 1
        times = np.asarray(stop.t + self.dt * np.arange(n), dtype=np.float64)
        stop.rows = [tuple(r) for r in np.vstack(astuple_flat(plan.sample(times))).T.tolist()]
        self._event(
            "warning",
            f"stop ({why}) at t = {stop.t:.3f} s from {stop.speed:.3f} m/s: decelerating at "
            f"most {self.setup.stop_decel:g} m/s^2 to rest in {stop.duration:.2f} s, then "
            f"disarming (at the latest {stop.deadline - stop.t:.2f} s from now)",
        )
        return stop

    def _stop_sample(self, stop: Stop, now: float) -> tuple[int, float, tuple[float, ...]]:
        """The stop's sample for loop time ``now``: grid index, plan time, reference."""
        assert stop.rows is not None
        if stop.started_at is None:
            stop.started_at = now
        i = min(round((now - stop.started_at) / self.dt), len(stop.rows) - 1)
        return stop.k + i, stop.t + i * self.dt, stop.rows[i]

    def _stop_done(self, stop: Stop, now: float, t: float, state: State) -> bool:
        """Whether the robot is at rest after the stop (or its time is up)."""
        assert stop.plan is not None
        if t < stop.plan.t_end - 1e-9:
            return False
        if abs(state[3]) < STOP_REST_SPEED and abs(state[4]) < STOP_REST_YAW:
            stop.rest_cycles += 1
        else:
            stop.rest_cycles = 0
        if stop.rest_cycles >= REST_CYCLES:
            self._end_stop(stop, now, "at rest")
            self._event("info", f"stop: at rest {now - stop.requested_at:.2f} s after the "
                        "request: zero commands, disarming")
            return True
        if t >= stop.deadline - 1e-9:
            self._end_stop(stop, now, "time bound")
            self._event("warning", f"stop: not at rest {now - stop.requested_at:.2f} s after "
                        f"the request (v = {state[3]:.4f} m/s, w = {state[4]:.4f} rad/s): zero "
                        "commands, disarming")
            return True
        return False

    @staticmethod
    def _end_stop(stop: Stop, now: float, outcome: str) -> None:
        stop.outcome, stop.ended_at = outcome, now

    def _zero_armed(self) -> list[can.Message]:
        """Zero commands to the drivers whose mode the arming chose."""
        frames: list[can.Message] = []
        if self.arming.started:
            for host in self.hosts:
                if getattr(host, "mode", None) is not None:  # arm_frames chose one
                    frames += host.command_frames(0.0)
        return frames

    def halt(self) -> list[can.Message]:
        """After a STOP of the reactions (a wheel's fault, or the bus's): zero commands, and
        :attr:`fault` says why."""
        r = self.reactions
        frames: list[can.Message] = []
        if r.stop_index is None:  # the bus
            frames += self._zero_armed()
            self.fault = DriveFault(r.stop_text(), None)
            return frames
        for host in self.hosts:
            frames += host.command_frames(0.0)
        i = r.stop_index
        wheel, host = self.wheels[i], self.hosts[i]
        fault = host.fault()
        self.fault = DriveFault(f"{wheel.label}: {r.stop_why}{'; ' + fault if fault else ''}",
                                wheel.node_id)
        r.event("error", f"{self.fault}: zero commands, every driver disarmed", wheel.node_id)
        self._event("error", f"watchdog: {self.fault}; zero commands, disarming")
        return frames

    def _event(self, level: str, text: str) -> None:
        if self.log_event is not None:
            self.log_event(level, text)
