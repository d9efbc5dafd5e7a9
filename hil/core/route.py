"""Routes: a chain of flat-output segments through a list of poses (pure math, no I/O).

Any smooth curve of the flat outputs F = (x, y) is a motion the robot can make, so a route is a
chain of them, one septic per output and segment. Each pose is a *knot* with F, F', F'' and
F''' fixed, shared by the segments on both sides: the joins are continuous up to the jerk, so
v, w, v' and w' are continuous and the wheel torques (which depend on nothing else) have no
step at a join; :func:`join_steps` measures what remains over one control period.

At a knot that moves, F' is the speed along the travel direction, F'' the centripetal part of
the circle through the neighbouring poses, F''' that circle's jerk (v' = w' = 0 there). At a
knot at rest F' = F'' = 0 and F''' points along the travel direction, so the reference leaves
and reaches it along the robot's heading (atan2(y', x'), + pi backwards).

A heading that must change at rest (the next pose lies well off the current heading, or a stop
names its ``phi``) is a turn on the spot: F stays put and the heading follows a rest-to-rest
quintic of its own, as fast as the yaw rate and yaw acceleration the wheel limits allow.

Durations not given are the shortest for which the segment passes the feasibility check
(:mod:`hil.core.feasibility`), found segment by segment; a pose's ``t`` stretches the segments
since the last timed pose to arrive then. A route the limits or geometry refuse raises
:class:`RouteError` naming the pose and the reason.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.polynomial import polynomial as P

from .feasibility import Feasibility, check, shortest
from .model import RobotParams, torques_for
from .planner import STOP_PEAK, Plan, Pose, Segment, hermite

# A rest knot's jerk, as a multiple of (segment length / T^3): small enough that the speed
# along a straight rest-to-rest segment never dips below zero, large enough to set the
# direction the reference leaves in.
REST_JERK = 12.0
# From rest the reference may curve away from the heading by up to this much; further off
# the robot first turns on the spot (a reference that turns while slower than v_min leaves
# the robot behind: the low-speed law follows it only along the heading).
CURVE_MAX = math.radians(45.0)
# Headings closer than this need no turn on the spot.
TURN_TOL = 1e-3
# Two poses closer than this are at the same place: a turn on the spot.
SAME_PLACE = 1e-4
# The cruise speed a pose gets when it names none: this share of the top speed the wheel
# limits allow, lowered at corners.
CRUISE_SHARE = 0.5
# Fitting: never shorter than this (a segment of a millimetre still takes a few periods).
MIN_DURATION = 0.05
# A turn on the spot takes at least this long: faster, the yaw acceleration's own changes
# (its rate is 60 dphi / T^3) outrun what one control period's held command can follow.
MIN_TURN = 0.6
MAX_FACTOR = 40.0


class RouteError(ValueError):
    """A route the planner refuses; ``str()`` names the pose (its index in the list) and why."""


@dataclass(frozen=True)
class Waypoint:
    """A pose of a route as given: ``phi``, ``v`` and ``t`` are chosen when left out."""

    x: float
    y: float
    phi: float | None = None
    v: float | None = None
    t: float | None = None
    speed: float | None = None  # cruise bound for the segment into this pose [m/s]
    stop: bool = False
    reverse: bool = False  # the segment into this pose is driven backwards

    @property
    def at_rest(self) -> bool:
        return self.stop or (self.v is not None and self.v == 0.0)


WAYPOINT_KEYS = ("x", "y", "phi", "v", "t", "speed", "stop", "reverse")


def parse_waypoints(items: Any, where: str) -> list[Waypoint]:
    """A route given as data (YAML, JSON): a list of mappings. ``where`` prefixes errors."""
    if not isinstance(items, list | tuple) or not items:
        raise RouteError(f"{where}: must be a non-empty list of poses, got {items!r}")
    out = []
    for i, item in enumerate(items):
        at = f"{where}: pose {i}"
        if not isinstance(item, Mapping):
            raise RouteError(f"{at}: must be a mapping like {{x: 1.0, y: 0.5}}, got {item!r}")
        unknown = [k for k in item if k not in WAYPOINT_KEYS]
        if unknown:
            known = ", ".join(WAYPOINT_KEYS)
            raise RouteError(f"{at}: unknown key {unknown[0]!r} (known: {known})")
        kw: dict[str, Any] = {}
        for key in WAYPOINT_KEYS:
            value = item.get(key)
            if value is None:
                if key in ("x", "y"):
                    raise RouteError(f"{at}: missing key {key}")
                continue
            if key in ("stop", "reverse"):
                if not isinstance(value, bool):
                    raise RouteError(f"{at}: {key} must be true or false, got {value!r}")
            else:
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise RouteError(f"{at}: {key} must be a number, got {value!r}")
                if not math.isfinite(value):
                    raise RouteError(f"{at}: {key} must be finite, got {value}")
                value = float(value)
                if key == "speed" and value <= 0:
                    raise RouteError(f"{at}: speed must be > 0, got {value}")
            kw[key] = value
        out.append(Waypoint(**kw))
    return out


@dataclass(frozen=True)
class Bounds:
    """What a route must fit: the controller's model, the wheel limits and the share of them a
    plan may use, the control period (the check's sampling) and v_min."""

    params: RobotParams
    wheel_torque: float
    wheel_speed: float
    fraction: float
    v_min: float
    dt: float

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> Bounds:
        from .params import body_params, control_period

        lim, c = cfg["limits"], cfg["control"]
        return cls(body_params(cfg["robot"]), lim["wheel_torque"], lim["wheel_speed"],
                   lim["plan_fraction"], c["v_min"], control_period(cfg))

    def check(self, plan: Plan) -> Feasibility:
        return check(plan, self.params, self.wheel_torque, self.wheel_speed, self.fraction,
                     self.v_min, self.dt)

    @property
    def top_speed(self) -> float:
        return self.fraction * self.wheel_speed * float(self.params.wheel_radius)


@dataclass(frozen=True)
class Knot:
    """F and its first three derivatives at a pose, with the heading there (unwrapped)."""

    x: float
    y: float
    heading: float
    dx: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # the first 4 derivatives
    dy: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    rest: bool = True

    def with_heading(self, heading: float) -> Knot:
        return Knot(self.x, self.y, heading, self.dx, self.dy, self.rest)

    @classmethod
    def moving(cls, x: float, y: float, heading: float, direction: int, speed: float,
               curvature: float) -> Knot:
        """Passing at ``speed`` on a circle of the given curvature (in the travel direction)."""
        tx, ty = direction * math.cos(heading), direction * math.sin(heading)
        nx, ny = -ty, tx
        # Uniform motion on the circle: F2 = v^2 k n, F3 = -v^3 k^2 t, F4 = -(v k)^2 F2.
        a, j = speed * speed * curvature, -(speed**3) * curvature**2
        s = -((speed * curvature) ** 2) * a
        return cls(x, y, heading, (speed * tx, a * nx, j * tx, s * nx),
                   (speed * ty, a * ny, j * ty, s * ny), rest=False)

    @property
    def speed(self) -> float:
        return math.hypot(self.dx[0], self.dy[0])


@dataclass(frozen=True)
class Primitive:
    """One planned piece before it has its start time: a segment between two knots, or a turn."""

    a: Knot
    b: Knot
    direction: int
    duration: float
    pose: int  # the route pose this piece leads to (a turn at a pose belongs to it)
    turn: bool = False
    speed: float | None = None

    def segment(self, t_start: float, duration: float | None = None) -> Segment:
        T = self.duration if duration is None else duration
        if self.turn:
            const = np.array([self.a.x, 0, 0, 0, 0, 0.0]), np.array([self.a.y, 0, 0, 0, 0, 0.0])
            heading = hermite((self.a.heading, 0.0, 0.0), (self.b.heading, 0.0, 0.0), T)
            return Segment(t_start, T, const[0], const[1], 1, heading, self.a.heading)
        jx, jy = _rest_jerk(self, T)
        a, b = self.a, self.b
        cx = hermite((a.x, a.dx[0], a.dx[1], a.dx[2] + jx[0], a.dx[3]),
                     (b.x, b.dx[0], b.dx[1], b.dx[2] + jx[1], b.dx[3]), T)
        cy = hermite((a.y, a.dy[0], a.dy[1], a.dy[2] + jy[0], a.dy[3]),
                     (b.y, b.dy[0], b.dy[1], b.dy[2] + jy[1], b.dy[3]), T)
        return Segment(t_start, T, cx, cy, self.direction, None, self.a.heading)


def _rest_jerk(p: Primitive, T: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """The jerk a rest end adds (x at a, x at b), (y at a, y at b): along the travel direction."""
    length = math.hypot(p.b.x - p.a.x, p.b.y - p.a.y)
    j = REST_JERK * length / T**3
    out = []
    for k in (p.a, p.b):
        if k.rest:
            jd = j * p.direction
            out.append((jd * math.cos(k.heading), jd * math.sin(k.heading)))
        else:
            out.append((0.0, 0.0))
    return (out[0][0], out[1][0]), (out[0][1], out[1][1])


def wrap(a: float) -> float:
    """An angle in (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def turn_delta(target: float, current: float) -> float:
    """The rotation from ``current`` to the heading ``target``: the shorter way, except that a
    half turn keeps the sign it was given (+pi turns left, -pi right)."""
    delta = target - current
    while delta > math.pi + 1e-3:
        delta -= 2 * math.pi
    while delta < -math.pi - 1e-3:
        delta += 2 * math.pi
    return delta


def _unit(dx: float, dy: float) -> tuple[float, float]:
    n = math.hypot(dx, dy)
    return (dx / n, dy / n) if n > 0 else (0.0, 0.0)


@dataclass
class _Builder:
    poses: Sequence[Waypoint]
    bounds: Bounds
    start: Knot | None
    prims: list[Primitive] = field(default_factory=list)
    pace: list[float | None] = field(default_factory=list)

    # -- the route's shape ---------------------------------------------------------------------

    def plan(self, t0: float) -> Plan:
        poses = self.poses
        n = len(poses)
        if n == 1 and self.start is None:
            return _stand(poses[0], t0)  # one pose: stand there (goals may follow)
        if n < 1:
            raise RouteError("a route needs at least one pose")
        last = poses[-1]
        if last.v is not None and last.v != 0.0:
            raise RouteError(f"pose {n - 1}: a route ends at rest: leave v out or give 0")
        pts = self._points()
        dirs = [0] + [-1 if p.reverse else 1 for p in poses[1:]]
        if self.start is not None:
            dirs[0] = -1 if poses[0].reverse else 1
        rest = self._rest_flags(pts, dirs)
        self.pace = self._paces(pts, t0)
        cur = self._start_knot(pts, dirs, rest)
        for i in range(1 if self.start is None else 0, n):
            pose = poses[i]
            px, py = pts[i + (0 if self.start is None else 1)]
            prev = cur
            same = math.hypot(px - prev.x, py - prev.y) < SAME_PLACE
            if same:
                if not prev.rest:
                    raise RouteError(f"pose {i}: at the same place as the pose before while moving")
                if pose.phi is None:
                    raise RouteError(
                        f"pose {i}: at the same place as the pose before: give phi for a turn "
                        "on the spot, or leave the pose out"
                    )
                cur = self._turn(prev, prev.heading + turn_delta(pose.phi, prev.heading), i)
                continue
            d = dirs[i]
            chord = math.atan2(py - prev.y, px - prev.x) + (math.pi if d < 0 else 0.0)
            if prev.rest and abs(wrap(chord - prev.heading)) > CURVE_MAX:
                prev = self._turn(prev, prev.heading + wrap(chord - prev.heading), i)
            elif not prev.rest and d != _travel(prev):
                where = f"pose {i - 1}" if i > 0 else "the start"
                raise RouteError(
                    f"{where}: the direction of travel changes here (a cusp) without a "
                    "stop: add stop: true"
                )
            knot = self._arrival(i, pts, dirs, rest, prev, chord)
            self.prims.append(Primitive(prev, knot, d, 0.0, i, speed=pose.speed))
            cur = knot
            if knot.rest and pose.phi is not None and i > 0:
                target = knot.heading + turn_delta(pose.phi, knot.heading)
                if abs(target - knot.heading) > TURN_TOL:
                    cur = self._turn(knot, target, i)
        self._fit()
        self._times(t0)
        return self._assemble(t0)

    def _points(self) -> list[tuple[float, float]]:
        pts = [(p.x, p.y) for p in self.poses]
        if self.start is not None:
            pts = [(self.start.x, self.start.y), *pts]
        return pts

    def _rest_flags(self, pts: Sequence[tuple[float, float]], dirs: Sequence[int]) -> list[bool]:
        """Per route pose: does the reference come to rest there?"""
        poses, n = self.poses, len(self.poses)
        off = 0 if self.start is None else 1
        rest = [p.at_rest for p in poses]
        rest[-1] = True
        if self.start is None:
            rest[0] = poses[0].v is None or poses[0].v == 0.0
        for i in range(1, n):
            a, b = pts[i - 1 + off], pts[i + off]
            if math.hypot(b[0] - a[0], b[1] - a[1]) < SAME_PLACE:
                rest[i] = rest[i - 1] = True  # a turn on the spot starts and ends at rest
        for i, p in enumerate(poses):
            if p.v is None or rest[i]:
                continue
            if abs(p.v) < self.bounds.v_min:
                raise RouteError(
                    f"pose {i}: v = {p.v:g} m/s is below control.v_min "
                    f"({self.bounds.v_min:g} m/s): give v: 0 or stop: true to stop here"
                )
            backwards = dirs[i] < 0 if i > 0 else (dirs[1] < 0 if n > 1 else False)
            if p.v < 0 and not backwards:
                raise RouteError(f"pose {i}: v < 0 means backwards: mark the segment into the "
                                 "next pose with reverse: true")
        for i in range(0 if self.start is not None else 1, n - 1):
            if not rest[i] and dirs[i] != dirs[i + 1]:
                raise RouteError(
                    f"pose {i}: the direction of travel changes here (a cusp) without a stop: "
                    "add stop: true"
                )
        return rest

    def _paces(self, pts: Sequence[tuple[float, float]], t0: float) -> list[float | None]:
        """Per pose: the average speed between the timed poses around it (None: untimed)."""
        off = 0 if self.start is None else 1
        out: list[float | None] = [None] * len(self.poses)
        anchor, length = (0, t0), 0.0
        for i, p in enumerate(self.poses):
            if i > 0 or self.start is not None:
                a, b = pts[i - 1 + off], pts[i + off]
                length += math.hypot(b[0] - a[0], b[1] - a[1])
            if p.t is None or (i == 0 and self.start is None):
                continue
            span = p.t - anchor[1]
            if span > 0:
                for k in range(anchor[0], i + 1):
                    out[k] = length / span
            anchor, length = (i, p.t), 0.0
        return out

    def _start_knot(self, pts: Sequence[tuple[float, float]], dirs: Sequence[int],
                    rest: Sequence[bool]) -> Knot:
        if self.start is not None:
            return self.start
        p0, p1 = self.poses[0], pts[1]
        d = dirs[1]
        chord = math.atan2(p1[1] - p0.y, p1[0] - p0.x) + (math.pi if d < 0 else 0.0)
        heading = p0.phi if p0.phi is not None else chord
        if rest[0]:
            return Knot(p0.x, p0.y, heading)
        assert p0.v is not None
        return Knot.moving(p0.x, p0.y, heading, d, abs(p0.v), 0.0)

    def _arrival(self, i: int, pts: Sequence[tuple[float, float]], dirs: Sequence[int],
                 rest: Sequence[bool], prev: Knot, chord: float) -> Knot:
        """The knot at pose i, reached from ``prev`` along a segment whose chord heading is
        ``chord`` (unwrapped next to the heading before)."""
        pose = self.poses[i]
        off = 0 if self.start is None else 1
        px, py = pts[i + off]
        d = dirs[i]
        if rest[i]:
            heading = chord
            if pose.phi is not None and abs(wrap(pose.phi - chord)) <= CURVE_MAX:
                heading = pose.phi
            return Knot(px, py, prev.heading + wrap(heading - prev.heading))
        nx, ny = pts[i + off + 1]
        u_in = _unit(px - prev.x, py - prev.y)
        u_out = _unit(nx - px, ny - py)
        if pose.phi is not None:
            heading, curvature = pose.phi, 0.0
        else:
            tx, ty = u_in[0] + u_out[0], u_in[1] + u_out[1]
            if math.hypot(tx, ty) < 1e-6:
                raise RouteError(f"pose {i}: the route turns straight back here: add stop: true")
            heading = math.atan2(ty, tx) + (math.pi if d < 0 else 0.0)
            cross = u_in[0] * u_out[1] - u_in[1] * u_out[0]
            span = math.hypot(nx - prev.x, ny - prev.y)
            curvature = 2.0 * cross / span if span > 0 else 0.0
        if pose.v is not None:
            speed = abs(pose.v)
        else:
            cos_turn = u_in[0] * u_out[0] + u_in[1] * u_out[1]
            corner = max(0.25, math.sqrt(max(0.0, (1.0 + cos_turn) / 2.0)))
            cruise = CRUISE_SHARE * self.bounds.top_speed
            pace = self.pace[i]
            if pace is not None:  # between timed poses: pass at their average speed
                cruise = min(cruise, pace)
            for k in (i, i + 1):
                s = self.poses[k].speed
                if s is not None:
                    cruise = min(cruise, s)
            speed = max(2.0 * self.bounds.v_min, cruise * corner)
        return Knot.moving(px, py, prev.heading + wrap(heading - prev.heading), d, speed,
                           curvature)

    def _turn(self, knot: Knot, target: float, pose: int) -> Knot:
        end = knot.with_heading(target)
        self.prims.append(Primitive(knot, end, 1, 0.0, pose, turn=True))
        return end

    # -- durations -----------------------------------------------------------------------------

    def _feasible(self, prim: Primitive, T: float) -> tuple[bool, str]:
        seg = prim.segment(0.0, T)
        plan = _single(seg, prim)
        feas = self.bounds.check(plan)
        if not feas.ok:
            return False, feas.worst().describe()
        if not prim.turn:
            f = plan.sample(np.arange(0.0, T + self.bounds.dt / 2, self.bounds.dt))
            speed = np.hypot(f.x1, f.y1)
            if prim.speed is not None and speed.max() > prim.speed * (1 + 1e-6):
                return False, f"needs {speed.max():.3g} m/s, above its speed {prim.speed:g} m/s"
            # The velocity must keep to the travel direction: a segment that doubles back
            # would be a cusp without a stop.
            heading = np.unwrap(np.arctan2(f.y1, f.x1))
            fast = speed >= self.bounds.v_min
            if fast.sum() > 1 and np.abs(np.diff(heading[fast])).max() > 1.0:
                return False, "it would double back on the way (a cusp without a stop)"
            if prim.a.rest and prim.b.rest:
                ux, uy = _unit(prim.b.x - prim.a.x, prim.b.y - prim.a.y)
                if (f.x1 * ux + f.y1 * uy < -1e-9).any():
                    return False, "it would back up on the way"
        return True, ""

    def _fit(self) -> None:
        top = self.bounds.top_speed
        for k, prim in enumerate(self.prims):
            if prim.turn:
                # A rest-to-rest quintic's peak rate is 15/8 of its mean (the wheels' b w).
                lo = max(MIN_TURN, abs(prim.b.heading - prim.a.heading) * 1.875
                         * float(self.bounds.params.half_track) / top)
            else:
                length = math.hypot(prim.b.x - prim.a.x, prim.b.y - prim.a.y)
                lo = max(MIN_DURATION, length / top)
            def fits(T: float, p: Primitive = prim) -> bool:
                return self._feasible(p, T)[0]

            T = shortest(fits, lo, MAX_FACTOR)
            if T is None:
                why = self._feasible(prim, lo * MAX_FACTOR)[1]
                what = "the turn on the spot at" if prim.turn else "the segment into"
                raise RouteError(
                    f"pose {prim.pose}: {what} this pose cannot fit the limits at any duration "
                    f"({why})"
                )
            self.prims[k] = Primitive(prim.a, prim.b, prim.direction, T, prim.pose, prim.turn,
                                      prim.speed)

    def _times(self, t0: float) -> None:
        """Stretch the pieces between timed poses so that each is reached at its ``t``."""
        poses = self.poses
        anchor_t, anchor_k = t0, 0
        for i, pose in enumerate(poses):
            if pose.t is None or (i == 0 and self.start is None):
                continue
            # The pieces up to the arrival at pose i (its own turn after arrival excluded).
            ks = [k for k in range(anchor_k, len(self.prims))
                  if self.prims[k].pose < i or (self.prims[k].pose == i
                                                and not self._after_arrival(k))]
            need = sum(self.prims[k].duration for k in ks)
            span = pose.t - anchor_t
            if span < need * (1 - 1e-9):
                raise RouteError(
                    f"pose {i}: t = {pose.t:g} s is too early: getting there within the limits "
                    f"takes until t = {anchor_t + need:.3g} s"
                )
            scale = span / need if need > 0 else 1.0
            for k in ks:
                p = self.prims[k]
                T = p.duration * scale
                ok, why = self._feasible(p, T)
                if not ok:
                    raise RouteError(
                        f"pose {i}: t = {pose.t:g} s stretches the piece into pose {p.pose} to "
                        f"{T:.3g} s, which does not fit ({why})"
                    )
                self.prims[k] = Primitive(p.a, p.b, p.direction, T, p.pose, p.turn, p.speed)
            anchor_t = pose.t
            anchor_k = (ks[-1] + 1) if ks else anchor_k

    def _after_arrival(self, k: int) -> bool:
        """A turn that follows the arrival at its pose (rather than preceding the departure)."""
        p = self.prims[k]
        return p.turn and k > 0 and not self.prims[k - 1].turn and self.prims[k - 1].pose == p.pose

    def _assemble(self, t0: float) -> Plan:
        if not self.prims:
            raise RouteError("pose 0: nothing to do: the route starts where it ends")
        segs, t = [], t0
        arrivals: dict[int, float] = {}
        for k, p in enumerate(self.prims):
            segs.append(p.segment(t))
            t += p.duration
            if not self._after_arrival(k):
                arrivals[p.pose] = t
        first = self.prims[0].a
        end = self.prims[-1].b
        v0 = _travel(first) * first.speed if not first.rest else 0.0
        start = Pose(first.x, first.y, first.heading, v0)
        if self.start is None:
            arrivals[0] = t0
        waypoints = tuple((p.x, p.y, arrivals.get(i, t0)) for i, p in enumerate(self.poses))
        plan = Plan(tuple(segs), t0, t, start, Pose(end.x, end.y, end.heading),
                    tracks_heading=True, waypoints=waypoints)
        return plan


def _travel(k: Knot) -> int:
    """+1 if a moving knot's velocity points along its heading, -1 if backwards."""
    return 1 if k.dx[0] * math.cos(k.heading) + k.dy[0] * math.sin(k.heading) >= 0 else -1


def _single(seg: Segment, prim: Primitive) -> Plan:
    a, b = prim.a, prim.b
    return Plan((seg,), seg.t_start, seg.t_start + seg.duration, Pose(a.x, a.y, a.heading),
                Pose(b.x, b.y, b.heading), tracks_heading=True)


def plan_route(poses: Sequence[Waypoint], bounds: Bounds, t0: float | None = None,
               start: Knot | None = None) -> Plan:
    """The plan through ``poses``. Without ``start`` the first pose is where it begins (at rest
    unless it gives v); with ``start`` (a replan from a running reference) every pose is a
    goal after it. Raises :class:`RouteError`."""
    if t0 is None:
        t0 = poses[0].t if poses and poses[0].t is not None and start is None else 0.0
    return _Builder(poses, bounds, start).plan(t0)


def knot_at(plan: Plan, t: float, v_min: float) -> Knot:
    """The reference's own flat state at time t (F, its first four derivatives, the heading),
    as the knot a new route starts from: the switch to it is continuous up to the fourth."""
    f = plan.sample([t])
    b = plan.body(np.array([t]), v_min)
    d4x = d4y = 0.0
    for seg in plan.segments:
        if seg.t_start <= t <= seg.t_start + seg.duration:
            tau = t - seg.t_start
            d4x = float(P.polyval(tau, P.polyder(seg.cx, 4)))
            d4y = float(P.polyval(tau, P.polyder(seg.cy, 4)))
            break
    dx = (float(f.x1[0]), float(f.x2[0]), float(f.x3[0]), d4x)
    dy = (float(f.y1[0]), float(f.y2[0]), float(f.y3[0]), d4y)
    moving = math.hypot(dx[0], dy[0]) > 1e-9 or math.hypot(dx[1], dy[1]) > 1e-9
    return Knot(float(f.x[0]), float(f.y[0]), float(b.phi[0]), dx, dy, rest=not moving)


def join_steps(plan: Plan, bounds: Bounds) -> list[dict[str, float]]:
    """At every join: the change of each wheel's torque over the control period that ends at
    the join, against what the limits allow in one period.

    The joins are continuous up to F''', so the torques are continuous and what remains is the
    torque's own slope times one period. The allowance is the headroom the plan leaves the
    feedback, (1 - limits.plan_fraction) of the torque limit: a step within it is absorbed in
    one period without saturating a wheel.
    """
    out = []
    dt = bounds.dt
    allowed = (1.0 - bounds.fraction) * bounds.wheel_torque
    for seg in plan.segments[1:]:
        t = np.array([seg.t_start - dt, seg.t_start])
        b = plan.body(t, bounds.v_min)
        tr, tl = torques_for(bounds.params, b.v, b.w, b.eta, b.gamma2)
        step = float(max(abs(tr[1] - tr[0]), abs(tl[1] - tl[0])))
        out.append({"t": seg.t_start, "torque_step": step, "allowed": allowed})
    return out


def waypoint_report(plan: Plan, t: Any, x: Any, y: Any) -> list[dict[str, float]]:
    """Per route pose: the run's closest approach to it (``miss_m``) and when (``t_s``), looked
    for between the planned times of the poses before and after it (a route that passes a
    place twice is judged at the right pass); ``t_plan_s``: when the reference is there."""
    t, x, y = (np.asarray(a, dtype=float) for a in (t, x, y))
    marks = plan.waypoints
    out = []
    for i, (px, py, tp) in enumerate(marks):
        lo = marks[i - 1][2] if i > 0 else -math.inf
        hi = marks[i + 1][2] if i + 1 < len(marks) else math.inf
        sel = (t >= lo) & (t <= hi)
        if not sel.any():
            sel = np.ones(t.size, dtype=bool)
        d = np.hypot(x[sel] - px, y[sel] - py)
        k = int(np.argmin(d))
        out.append({"x": px, "y": py, "t_plan_s": tp, "t_s": float(t[sel][k]),
                    "miss_m": float(d[k])})
    return out


def route_summary(plan: Plan, bounds: Bounds, t: Any, x: Any, y: Any) -> dict[str, Any]:
    """What ``--json`` reports about a route run: its waypoints, joins and pieces."""
    return {
        "waypoints": waypoint_report(plan, t, x, y),
        "joins": join_steps(plan, bounds),
        "segments": [
            {"t_start": s.t_start, "duration": s.duration,
             "kind": "turn" if s.turn is not None else
             ("reverse" if s.direction < 0 else "forward")}
            for s in plan.segments
        ],
    }


# Paths (--path): points closer than this are one; the simplified path keeps within this of
# the given one; a corner sharper than PATH_CORNER becomes a stop with a turn on the spot.
PATH_SAME = 1e-3
PATH_TOLERANCE = 0.01
PATH_CORNER = math.radians(45.0)


@dataclass(frozen=True)
class PathPoint:
    """A point of a path planner's output; ``label`` names it in errors (its file row)."""

    x: float
    y: float
    t: float | None
    label: str


def path_waypoints(points: Sequence[PathPoint]) -> tuple[list[Waypoint], list[str]]:
    """A dense path as a route: duplicates dropped, simplified to within PATH_TOLERANCE
    (Ramer-Douglas-Peucker: what a planner's grid or sampling adds goes, the shape stays),
    the start at rest facing along the path, sharp corners as stops, the end at rest. The
    route's knots then make the curve smooth (continuous to F''''). Returns the poses and the
    label of the point each came from."""
    kept: list[PathPoint] = []
    for p in points:
        if not kept or math.hypot(p.x - kept[-1].x, p.y - kept[-1].y) >= PATH_SAME:
            kept.append(p)
    if len(kept) < 2:
        raise RouteError(f"{points[-1].label}: the path does not go anywhere (all its points "
                         f"within {PATH_SAME * 1000:g} mm)")
    keep = _simplify([(p.x, p.y) for p in kept], PATH_TOLERANCE)
    pts = [kept[i] for i in sorted(keep)]
    poses = []
    for i, p in enumerate(pts):
        phi = stop = None
        if i == 0:  # facing along the path's first 10 cm as given (not the simplified chord)
            ahead = next((q for q in kept[1:] if math.hypot(q.x - p.x, q.y - p.y) >= 0.1),
                         kept[-1])
            phi = math.atan2(ahead.y - p.y, ahead.x - p.x)
        elif i < len(pts) - 1:
            a, b = pts[i - 1], pts[i + 1]
            turn = wrap(math.atan2(b.y - p.y, b.x - p.x) - math.atan2(p.y - a.y, p.x - a.x))
            stop = abs(turn) > PATH_CORNER or None
        poses.append(Waypoint(p.x, p.y, phi=phi, t=p.t, stop=bool(stop)))
    return poses, [p.label for p in pts]


def _simplify(pts: Sequence[tuple[float, float]], tol: float) -> set[int]:
    """Indices Ramer-Douglas-Peucker keeps (iterative: long paths need no deep recursion)."""
    keep = {0, len(pts) - 1}
    stack = [(0, len(pts) - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        (ax, ay), (bx, by) = pts[i], pts[j]
        dx, dy = bx - ax, by - ay
        n = math.hypot(dx, dy)
        worst, k_worst = -1.0, -1
        for k in range(i + 1, j):
            px, py = pts[k]
            d = (abs(dy * (px - ax) - dx * (py - ay)) / n if n > 0
                 else math.hypot(px - ax, py - ay))
            if d > worst:
                worst, k_worst = d, k
        if worst > tol:
            keep.add(k_worst)
            stack += [(i, k_worst), (k_worst, j)]
    return keep


# A route of one pose stands there for this long (then holds at rest like any plan's end).
STAND_S = 0.1


def _stand(p: Waypoint, t0: float) -> Plan:
    phi = 0.0 if p.phi is None else p.phi
    const = np.array([p.x, 0, 0, 0, 0, 0.0]), np.array([p.y, 0, 0, 0, 0, 0.0])
    seg = Segment(t0, STAND_S, const[0], const[1], 1, None, phi)
    pose = Pose(p.x, p.y, phi)
    return Plan((seg,), t0, t0 + STAND_S, pose, pose, tracks_heading=True,
                waypoints=((p.x, p.y, t0),))


def switch_time(plan: Plan, t: float) -> float:
    """The first time at or after t a new plan may start from ``plan``'s reference: not inside
    a turn on the spot (its yaw rate would jump), else t itself."""
    for seg in plan.segments:
        if seg.turn is not None and seg.t_start < t < seg.t_start + seg.duration:
            return seg.t_start + seg.duration
    return t


def goal_plan(plan: Plan, t: float, poses: Sequence[Waypoint], bounds: Bounds,
              stop_decel: float) -> Plan:
    """A route from ``plan``'s own flat state at time t through ``poses``: the switch to it is
    continuous in F and its first four derivatives (and in the heading). A goal that drives
    the other way than the reference moves at t first stops (as :func:`stop_plan` would)."""
    start = knot_at(plan, t, bounds.v_min)
    if start.speed < 1e-9 and math.hypot(start.dx[1], start.dy[1]) < 1e-9:
        start = Knot(start.x, start.y, start.heading)  # at rest: a rest knot
    elif start.speed > 1e-6 and poses and (-1 if poses[0].reverse else 1) != _travel(start):
        return plan_route([_stop_pose(start, stop_decel), *poses], bounds, t0=t, start=start)
    try:
        return plan_route(poses, bounds, t0=t, start=start)
    except RouteError as first:
        if start.rest:
            raise
        # Moving, and no curve from here fits (the goal lies behind, say): stop first, then
        # go; if that fails too, the reason is the goal's own.
        try:
            return plan_route([_stop_pose(start, stop_decel), *poses], bounds, t0=t,
                              start=start)
        except RouteError:
            raise first from None


# A route's stop starts from wherever its reference is, often still accelerating: it is given
# 1.25 times the time a stop from steady speed takes (planner.stop_duration, peak 1.5 v / T),
# the room that acceleration needs for the stop to slow down all the way without doubling back.
ROUTE_STOP_ROOM = 1.25


def _stop_time(speed: float, decel: float) -> float:
    return max(MIN_DURATION, ROUTE_STOP_ROOM * STOP_PEAK * speed / decel)


def _stop_pose(start: Knot, decel: float) -> Waypoint:
    x, y, reverse = _stop_point(start, decel)
    return Waypoint(x, y, stop=True, reverse=reverse)


def _stop_point(start: Knot, decel: float) -> tuple[float, float, bool]:
    """Where a smooth stop from the knot's speed at ``decel`` comes to rest, straight on."""
    speed = start.speed
    T = _stop_time(speed, decel)
    dist = speed * T / 2.0
    return (start.x + start.dx[0] / speed * dist, start.y + start.dy[0] / speed * dist,
            _travel(start) < 0)


def stop_plan(plan: Plan, t: float, bounds: Bounds, decel: float) -> Plan:
    """A controlled stop from ``plan``'s reference at time t: straight on along its direction
    of travel to rest in the time a smooth stop at ``decel`` (limits.stop_decel) takes from its
    speed; at rest already, a plan that stands where it is. The reference may be accelerating
    at t (the stop keeps its acceleration continuous), so the distance is the first of a few
    around v T / 2 over which the stop neither doubles back nor exceeds the limits."""
    start = knot_at(plan, t, bounds.v_min)
    speed = start.speed
    if speed < 1e-6:
        return _stand(Waypoint(start.x, start.y, start.heading), t)
    T = _stop_time(speed, decel)
    x, y, reverse = _stop_point(start, decel)
    for f in (1.0, 1.2, 0.85, 1.5, 2.0, 0.7, 3.0):
        end = Waypoint(start.x + f * (x - start.x), start.y + f * (y - start.y), t=t + T,
                       reverse=reverse)
        try:
            return plan_route([end], bounds, t0=t, start=start)
        except RouteError:
            continue
    # None fits that time: the shortest stop that fits the limits.
    return plan_route([Waypoint(x, y, reverse=reverse)], bounds, t0=t, start=start)
