"""The flat outputs F = (x, y) and the diffeomorphism to the robot's state (SPEC.md section 2).

Forward map (state -> flat): F' = v (cos phi, sin phi), F'' = eta (cos, sin) + v w (-sin, cos),
F''' as the jerk equation. Inverse map (flat -> state) for forward motion, v > 0. The inverse
divides by v: callers pass ``v_min`` and the division uses max(v, v_min), which bounds the result
at and near rest instead of producing inf or NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .xp import ARRAY, SCALAR, Ops, Real


@dataclass(frozen=True)
class FlatState:
    """Flat outputs with derivatives up to the third: x, x', x'', x''' and the same for y."""

    x: Real
    x1: Real
    x2: Real
    x3: Real
    y: Real
    y1: Real
    y2: Real
    y3: Real


def jerk_drift(c: Real, s: Real, v: Real, w: Real, eta: Real) -> tuple[Real, Real]:
    """The part of (x''', y''') that does not depend on (eta', w'); c, s = cos, sin of phi."""
    return -2.0 * eta * w * s - v * w * w * c, 2.0 * eta * w * c - v * w * w * s


def state_to_flat(x: Real, y: Real, phi: Real, v: Real, w: Real, eta: Real,
                  eta_hat: Real = 0.0, gamma2: Real = 0.0, xp: Ops = SCALAR) -> FlatState:
    """(x, y, phi, v, w, eta = v', eta' , w') -> F, F', F'', F'''."""
    c, s = xp.cos(phi), xp.sin(phi)
    dx3, dy3 = jerk_drift(c, s, v, w, eta)
    return FlatState(
        x=x,
        x1=v * c,
        x2=eta * c - v * w * s,
        x3=dx3 + c * eta_hat - v * s * gamma2,
        y=y,
        y1=v * s,
        y2=eta * s + v * w * c,
        y3=dy3 + s * eta_hat + v * c * gamma2,
    )


def solve_heading_frame(
    xp: Ops, c: Real, s: Real, v: Real, ax: Real, ay: Real, v_min: Real, sign: Real = 1.0
) -> tuple[Real, Real]:
    """Solve [[cos, -v sin], [sin, v cos]] [a; b] = [ax; ay] with v regularised to >= v_min.

    The matrix is a rotation times diag(1, v): its inverse is diag(1, 1/v) times the
    transposed rotation, so the only division is by the (regularised) speed. c, s = cos, sin
    of the heading (the callers have them already). ``sign`` is the direction the reference
    travels (-1: backwards, v < 0): the regularised speed is sign max(sign v, v_min), so
    |v| >= v_min and a reversing robot is not steered as if it drove forwards.
    """
    return c * ax + s * ay, (c * ay - s * ax) / (sign * xp.maximum(sign * v, v_min))


@dataclass(frozen=True)
class BodyTrajectory:
    """The state a flat trajectory implies, sample by sample (arrays)."""

    phi: NDArray[np.float64]
    v: NDArray[np.float64]
    w: NDArray[np.float64]
    eta: NDArray[np.float64]  # v'
    eta_hat: NDArray[np.float64]  # v''
    gamma2: NDArray[np.float64]  # w'


def flat_to_state(
    f: FlatState, v_min: float, phi_at_rest: float = 0.0, direction: int = 1
) -> BodyTrajectory:
    """Sampled flat outputs -> heading (unwrapped), v, w, v', v'', w'.

    atan2 of the velocity gives the heading modulo 2 pi; it is unwrapped along the samples so a
    manoeuvre that turns through large angles has a continuous heading. Where the speed is
    below ``v_min`` the velocity's direction says little, so the heading is held from the
    nearest sample that moves (or ``phi_at_rest`` if none does). ``direction`` -1: driven
    backwards, heading atan2(y', x') + pi and v = -|F'| (v', w and the rest follow unchanged).
    """
    x1, y1 = np.asarray(f.x1, float), np.asarray(f.y1, float)
    x2, y2 = np.asarray(f.x2, float), np.asarray(f.y2, float)
    x3, y3 = np.asarray(f.x3, float), np.asarray(f.y3, float)
    speed = np.hypot(x1, y1)
    moving = speed >= v_min
    raw = np.arctan2(y1, x1) + (np.pi if direction < 0 else 0.0)
    v = speed if direction >= 0 else -speed
    if moving.any():
        idx = np.where(moving, np.arange(v.size), -1)
        idx = np.maximum.accumulate(idx)  # hold the last moving sample forwards
        first = int(np.argmax(moving))
        idx[idx < 0] = first  # and the first one backwards
        raw = raw[idx]
        phi = np.unwrap(raw)
        # Start the unwrapped heading on the branch nearest the given rest heading.
        phi = phi + 2.0 * np.pi * np.round((phi_at_rest - phi[0]) / (2.0 * np.pi))
    else:
        phi = np.full(v.shape, phi_at_rest)
    vr = np.maximum(speed, v_min) * (1.0 if direction >= 0 else -1.0)
    eta = (x1 * x2 + y1 * y2) / vr
    w = (x1 * y2 - y1 * x2) / vr**2
    c, s = np.cos(phi), np.sin(phi)
    dx3, dy3 = jerk_drift(c, s, v, w, eta)
    eta_hat, gamma2 = solve_heading_frame(ARRAY, c, s, v, x3 - dx3, y3 - dy3, v_min,
                                          1.0 if direction >= 0 else -1.0)
    return BodyTrajectory(phi=phi, v=v, w=w, eta=eta, eta_hat=eta_hat, gamma2=gamma2)
