"""Point-to-point planning in the flat outputs (SPEC.md section 3), and what follows the plan.

Terminal conditions (x, y, phi, v, w, eta) at t0 and tf map to (F, F', F'') of each flat output
at both ends: six conditions, one quintic per output. The paper's plans end moving; a plan here
therefore carries a stop segment after tf (a quintic that brings F' and F'' to zero along the
final heading, decelerating at no more than a configured rate) and then holds still.

A :class:`Plan` is a chain of segments; routes (:mod:`hil.core.route`) add two kinds: segments
driven backwards (``direction = -1``: the heading is atan2(y', x') + pi and v < 0) and turns on
the spot (F constant, the heading a rest-to-rest quintic of its own). Such plans also give the
controller a heading reference (:meth:`Plan.heading_rows`) for the low-speed law.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .flatness import BodyTrajectory, FlatState, flat_to_state, state_to_flat


@dataclass(frozen=True)
class Pose:
    """A terminal condition: position, heading, speed, yaw rate and acceleration v'."""

    x: float
    y: float
    phi: float
    v: float = 0.0
    w: float = 0.0
    eta: float = 0.0


def quintic(
    p0: float, d0: float, a0: float, p1: float, d1: float, a1: float, T: float
) -> NDArray[np.float64]:
    """Coefficients c0..c5 of the quintic in local time tau in [0, T] meeting value, first and
    second derivative at both ends."""
    if not T > 0:
        raise ValueError(f"duration must be positive, got {T}")
    m = np.array(
        [[T**3, T**4, T**5], [3 * T**2, 4 * T**3, 5 * T**4], [6 * T, 12 * T**2, 20 * T**3]]
    )
    rhs = np.array([p1 - (p0 + d0 * T + 0.5 * a0 * T**2), d1 - (d0 + a0 * T), a1 - a0])
    c345 = np.linalg.solve(m, rhs)
    return np.array([p0, d0, 0.5 * a0, *c345])


def _poly_eval(
    c: Sequence[float] | NDArray[np.float64], tau: NDArray[np.float64]
) -> tuple[NDArray[np.float64], ...]:
    """Value and first three derivatives of a polynomial c0 + c1 tau + ... (Horner)."""
    if len(c) == 6:  # the quintic, written out: the common case
        c0, c1, c2, c3, c4, c5 = c
        p = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
        d1 = c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5)))
        d2 = 2 * c2 + tau * (6 * c3 + tau * (12 * c4 + tau * 20 * c5))
        d3 = 6 * c3 + tau * (24 * c4 + tau * 60 * c5)
        return p, d1, d2, d3
    out = []
    coeffs = np.asarray(c, dtype=float)
    for _ in range(4):
        acc = np.zeros_like(tau) + coeffs[-1]
        for a in coeffs[-2::-1]:
            acc = acc * tau + a
        out.append(acc)
        coeffs = coeffs[1:] * np.arange(1, coeffs.size)
    return tuple(out)


def hermite(start: Sequence[float], end: Sequence[float], T: float) -> NDArray[np.float64]:
    """Coefficients of the polynomial in tau in [0, T] meeting value and derivatives at both
    ends: three conditions a side give the quintic, four (up to the jerk) the septic."""
    if not T > 0:
        raise ValueError(f"duration must be positive, got {T}")
    n = len(start)
    if len(end) != n:
        raise ValueError("both ends need the same number of conditions")
    low = np.array([start[k] / math.factorial(k) for k in range(n)])
    # The remaining coefficients c_n .. c_{2n-1} from the n conditions at T.
    m = np.zeros((n, n))
    rhs = np.zeros(n)
    for k in range(n):  # the k-th derivative at T
        for j in range(n, 2 * n):
            m[k, j - n] = math.perm(j, k) * T ** (j - k)
        rhs[k] = end[k] - sum(math.perm(j, k) * low[j] * T ** (j - k) for j in range(k, n))
    return np.concatenate([low, np.linalg.solve(m, rhs)])


@dataclass(frozen=True)
class Segment:
    """One piece of a plan: x(tau), y(tau) for tau in [0, duration].

    ``direction`` -1: driven backwards. ``turn``: a turn on the spot, the heading as a
    polynomial of its own while F stays put. ``phi0``: the heading at the segment's start (the
    branch its unwrapped heading starts on, held while the reference is slower than v_min).
    """

    t_start: float
    duration: float
    cx: NDArray[np.float64]
    cy: NDArray[np.float64]
    direction: int = 1
    turn: NDArray[np.float64] | None = None
    phi0: float | None = None


STOP_PEAK = 1.5
"""The stop from speed v to rest over T (no acceleration at either end, rest point v T / 2
ahead) is x(s) = v T (s - s^3 + s^4 / 2) in s = t / T: its velocity v (1 - 3 s^2 + 2 s^3), its
acceleration -6 v s (1 - s) / T, largest at s = 1/2: 1.5 v / T."""


def stop_duration(v: float, max_decel: float) -> float:
    """Length of the stop quintic from speed v whose peak deceleration is ``max_decel``."""
    return STOP_PEAK * abs(v) / max_decel


@dataclass(frozen=True)
class Plan:
    """Piecewise-quintic flat trajectory: the manoeuvre on [t0, tf], then a stop, then rest."""

    segments: tuple[Segment, ...]
    t0: float
    tf: float
    start: Pose
    end: Pose
    # Routes: the controller also tracks the reference's heading at low speed (turns).
    tracks_heading: bool = False
    # Routes: each pose as (x, y, the planned time the reference reaches it).
    waypoints: tuple[tuple[float, float, float], ...] = ()

    @property
    def t_end(self) -> float:
        """When the reference comes to rest (tf when the plan already ends at rest)."""
        last = self.segments[-1]
        return last.t_start + last.duration

    def sample(self, t: NDArray[np.float64] | Sequence[float] | float) -> FlatState:
        """F and its first three derivatives at the times t (vectorised)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((8, t.size))
        first = self.segments[0]
        # Before t0 the reference stays at the start; after the last segment, at rest.
        p0 = _poly_eval(first.cx, np.zeros(1)), _poly_eval(first.cy, np.zeros(1))
        last = self.segments[-1]
        pe = (
            _poly_eval(last.cx, np.full(1, last.duration)),
            _poly_eval(last.cy, np.full(1, last.duration)),
        )
        before = t < first.t_start
        out[0, before], out[4, before] = p0[0][0][0], p0[1][0][0]
        after = t > self.t_end
        out[0, after], out[4, after] = pe[0][0][0], pe[1][0][0]
        for seg in self.segments:
            end = seg.t_start + seg.duration
            # Half-open segments, except that the last one includes its end point.
            sel = (t >= seg.t_start) & ((t < end) | ((t == end) & (seg is last)))
            if not sel.any():
                continue
            tau = t[sel] - seg.t_start
            out[0:4, sel] = _poly_eval(seg.cx, tau)
            out[4:8, sel] = _poly_eval(seg.cy, tau)
        return FlatState(*out)

    def body(self, t: NDArray[np.float64], v_min: float) -> BodyTrajectory:
        """The reference's heading, speeds and accelerations at the times t."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        f = self.sample(t)
        if not self.tracks_heading:
            return flat_to_state(f, v_min, phi_at_rest=self.start.phi)
        # Segment by segment: each has its own direction, or is a turn with its own heading.
        out = {k: np.zeros(t.size) for k in ("phi", "v", "w", "eta", "eta_hat", "gamma2")}
        out["phi"][:] = self.start.phi
        out["phi"][t > self.t_end] = self.end.phi
        last = self.segments[-1]
        for seg in self.segments:
            end = seg.t_start + seg.duration
            sel = (t >= seg.t_start) & ((t < end) | ((t == end) & (seg is last)))
            if not sel.any():
                continue
            if seg.turn is not None:
                ph, w, dw, _ = _poly_eval(seg.turn, t[sel] - seg.t_start)
                out["phi"][sel], out["w"][sel], out["gamma2"][sel] = ph, w, dw
                continue
            part = FlatState(*(np.asarray(getattr(f, k))[sel] for k in FLAT_KEYS))
            phi0 = self.start.phi if seg.phi0 is None else seg.phi0
            b = flat_to_state(part, v_min, phi_at_rest=phi0, direction=seg.direction)
            for k, arr in out.items():
                arr[sel] = getattr(b, k)
        return BodyTrajectory(**out)

    def heading_rows(self, t: NDArray[np.float64], v_min: float) -> list[tuple[float, ...]]:
        """(phi, w, w') of the reference at the times t, for the controller's low-speed law."""
        b = self.body(t, v_min)
        return [tuple(r) for r in np.vstack([b.phi, b.w, b.gamma2]).T.tolist()]


FLAT_KEYS = ("x", "x1", "x2", "x3", "y", "y1", "y2", "y3")


def _flat_conditions(p: Pose) -> FlatState:
    return state_to_flat(p.x, p.y, p.phi, p.v, p.w, p.eta)


def plan_point_to_point(
    start: Pose, end: Pose, t0: float, duration: float, stop_decel: float | None = None
) -> Plan:
    """The quintic pair from ``start`` at t0 to ``end`` at t0 + duration, then (when the end
    moves and ``stop_decel`` is given) the stop segment along the final heading."""
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"plan duration must be a positive number of seconds, got {duration}")
    a, b = _flat_conditions(start), _flat_conditions(end)
    segs = [
        Segment(
            t0,
            duration,
            quintic(a.x, a.x1, a.x2, b.x, b.x1, b.x2, duration),
            quintic(a.y, a.y1, a.y2, b.y, b.y1, b.y2, duration),
        )
    ]
    tf = t0 + duration
    speed = math.hypot(b.x1, b.y1)
    if stop_decel is not None and speed > 0:
        T = stop_duration(speed, stop_decel)
        # Rest point: straight ahead by the distance a smooth stop from `speed` covers (v T / 2).
        ux, uy = b.x1 / speed, b.y1 / speed
        dist = speed * T / 2.0
        segs.append(
            Segment(
                tf,
                T,
                quintic(b.x, b.x1, b.x2, b.x + ux * dist, 0.0, 0.0, T),
                quintic(b.y, b.y1, b.y2, b.y + uy * dist, 0.0, 0.0, T),
            )
        )
    return Plan(segments=tuple(segs), t0=t0, tf=tf, start=start, end=end)


def _stop_segment(at: FlatState, t: float, T: float) -> Segment:
    """The quintic pair from ``at`` (F, F', F'' at time t) to rest after T. The rest point is
    p0 + F'(0) T/2 + F''(0) T^2/12 per axis: from F'' = 0 the stop of the plans after tf."""
    def axis(p: float, d: float, a: float) -> NDArray[np.float64]:
        return quintic(p, d, a, p + d * T / 2.0 + a * T * T / 12.0, 0.0, 0.0, T)

    return Segment(t, T, axis(at.x, at.x1, at.x2), axis(at.y, at.y1, at.y2))


def peak_acceleration(seg: Segment, samples: int = 256) -> float:
    """The largest |F''| along a segment (the quintic's acceleration, sampled)."""
    tau = np.linspace(0.0, seg.duration, samples)
    ax, ay = _poly_eval(seg.cx, tau)[2], _poly_eval(seg.cy, tau)[2]
    return float(np.max(np.hypot(ax, ay)))


def plan_stop(at: FlatState, t: float, max_decel: float, phi: float,
              min_duration: float = 0.05) -> Plan:
    """A stop from an arbitrary reference: from the flat state ``at`` (F, F', F'' of each
    output, floats) at time ``t`` to rest, then hold still.

    Its length is the shortest (to 1 %) whose acceleration stays within ``max_decel``, or
    within the reference's own acceleration at ``t`` where that is larger (it cannot drop at
    once). ``phi`` is the heading at ``t`` (that of F' when it moves): the plan's start pose.
    """
    if not (math.isfinite(max_decel) and max_decel > 0):
        raise ValueError(f"stop deceleration must be positive, got {max_decel}")
    speed = math.hypot(at.x1, at.y1)
    bound = max(max_decel, math.hypot(at.x2, at.y2)) * (1.0 + 1e-9)
    def within(T: float) -> bool:
        return peak_acceleration(_stop_segment(at, t, T)) <= bound

    # Bracket the shortest duration within the bound, then bisect it to 1 %.
    hi = max(stop_duration(speed, max_decel), min_duration)
    while not within(hi):
        hi *= 1.25
    lo = hi / 1.25
    while lo > min_duration and within(lo):
        hi, lo = lo, lo / 1.25
    lo = max(lo, min_duration)
    while hi - lo > 0.01 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if within(mid) else (mid, hi)
    seg = _stop_segment(at, t, hi)
    cos, sin = math.cos(phi), math.sin(phi)
    yaw_rate = (at.x1 * at.y2 - at.y1 * at.x2) / (speed * speed) if speed > 0.0 else 0.0
    start = Pose(at.x, at.y, phi, cos * at.x1 + sin * at.y1, yaw_rate,
                 cos * at.x2 + sin * at.y2)
    # At rest the heading is where the path last pointed (the stop may still curve).
    (px, dx, _, _), (py, dy, _, _) = (_poly_eval(c, np.array([hi, 0.999 * hi]))
                                      for c in (seg.cx, seg.cy))
    moving = math.hypot(dx[1], dy[1]) > 0.0
    heading = math.atan2(dy[1], dx[1]) if moving else phi
    if moving and math.cos(heading - phi) < 0.0:  # reversing: the robot faces the other way
        heading += math.pi
    end = Pose(float(px[0]), float(py[0]), math.atan2(math.sin(heading), math.cos(heading)))
    return Plan(segments=(seg,), t0=t, tf=t, start=start, end=end)
