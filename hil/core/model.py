"""The differential-drive robot: parameters, kinematics and the projected Euler-Lagrange dynamics.

State (x, y, phi, v, w): axle-centre position [m], heading [rad], forward speed [m/s], yaw rate
[rad/s]. Inputs: right and left wheel torques [N m] (dynamic model) or wheel speeds [rad/s]
(kinematic model). SPEC.md section 1.

    m v'            - d m w^2 = (tr + tl) / r
    (I + m d^2) w'  + d m v w = b (tr - tl) / r
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from .xp import SCALAR, Ops, Real


@dataclass(frozen=True)
class RobotParams:
    """Mass [kg], yaw inertia about the CM [kg m^2], CM offset ahead of the axle [m],
    wheel radius [m], half track (axle centre to wheel) [m]. Floats, or arrays in a batch."""

    mass: Real
    inertia: Real
    cm_offset: Real
    wheel_radius: Real
    half_track: Real

    @property
    def axle_inertia(self) -> Real:
        """Yaw inertia about the axle centre, I + m d^2."""
        return self.inertia + self.mass * self.cm_offset**2


class Wheelbase(Protocol):
    """What the kinematics need: a :class:`RobotParams`, or odometry's own geometry."""

    @property
    def wheel_radius(self) -> Real: ...

    @property
    def half_track(self) -> Real: ...


def wheel_speeds(p: Wheelbase, v: Real, w: Real) -> tuple[Real, Real]:
    """(right, left) wheel speeds [rad/s] for body speeds v, w."""
    return (v + p.half_track * w) / p.wheel_radius, (v - p.half_track * w) / p.wheel_radius


def body_speeds(p: Wheelbase, w_right: Real, w_left: Real) -> tuple[Real, Real]:
    """(v, w) for wheel speeds; inverse of :func:`wheel_speeds`."""
    r = p.wheel_radius
    return r * (w_right + w_left) / 2.0, r * (w_right - w_left) / (2.0 * p.half_track)


def accelerations(p: RobotParams, v: Real, w: Real, tr: Real, tl: Real) -> tuple[Real, Real]:
    """(v', w') = f(v, w) + g (tr, tl)."""
    d, m, r = p.cm_offset, p.mass, p.wheel_radius
    dv = d * w * w + (tr + tl) / (m * r)
    dw = (p.half_track * (tr - tl) / r - d * m * v * w) / p.axle_inertia
    return dv, dw


def torques_for(p: RobotParams, v: Real, w: Real, dv: Real, dw: Real) -> tuple[Real, Real]:
    """(tr, tl) = g^-1 ((v', w') - f(v, w)): the torques that produce accelerations dv, dw."""
    d, m, r = p.cm_offset, p.mass, p.wheel_radius
    total = m * r * (dv - d * w * w)  # tr + tl
    diff = r * (p.axle_inertia * dw + d * m * v * w) / p.half_track  # tr - tl
    return (total + diff) / 2.0, (total - diff) / 2.0


def _derivative(
    xp: Ops, p: RobotParams, s: tuple[Real, Real, Real, Real, Real], tr: Real, tl: Real
) -> tuple[Real, Real, Real, Real, Real]:
    _, _, phi, v, w = s
    dv, dw = accelerations(p, v, w, tr, tl)
    return v * xp.cos(phi), v * xp.sin(phi), w, dv, dw


State = tuple[Real, Real, Real, Real, Real]


def step_dynamic(p: RobotParams, state: State, tr: Real, tl: Real, dt: float,
                 integrator: str = "euler", substeps: int = 1, xp: Ops = SCALAR) -> State:
    """Advance the dynamic model by dt with the torques held (zero-order hold).

    ``euler`` with one substep is the paper's ode1 at the control period; ``rk4`` and/or
    several substeps make a plant more faithful than the controller's clock.
    """
    step = dt / substeps
    x, y, phi, v, w = state
    for _ in range(substeps):
        if integrator == "euler":
            k = _derivative(xp, p, (x, y, phi, v, w), tr, tl)
            x, y, phi = x + step * k[0], y + step * k[1], phi + step * k[2]
            v, w = v + step * k[3], w + step * k[4]
        else:
            # Unrolled: tuples and generators would cost more than the arithmetic.
            k1x, k1y, k1p, k1v, k1w = _derivative(xp, p, (x, y, phi, v, w), tr, tl)
            g = 0.5 * step
            k2x, k2y, k2p, k2v, k2w = _derivative(
                xp, p, (x + g * k1x, y + g * k1y, phi + g * k1p, v + g * k1v, w + g * k1w), tr, tl
            )
            k3x, k3y, k3p, k3v, k3w = _derivative(
                xp, p, (x + g * k2x, y + g * k2y, phi + g * k2p, v + g * k2v, w + g * k2w), tr, tl
            )
            k4x, k4y, k4p, k4v, k4w = _derivative(
                xp, p,
                (x + step * k3x, y + step * k3y, phi + step * k3p, v + step * k3v, w + step * k3w),
                tr, tl,
            )
            s = step / 6.0
            x = x + s * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
            y = y + s * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
            phi = phi + s * (k1p + 2.0 * k2p + 2.0 * k3p + k4p)
            v = v + s * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
            w = w + s * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
    return x, y, phi, v, w


def step_kinematic(p: RobotParams, state: State, w_right: Real, w_left: Real, dt: float,
                   integrator: str = "euler", substeps: int = 1, xp: Ops = SCALAR) -> State:
    """Advance the unicycle by dt with wheel speeds held; v and w follow the wheels at once
    (the same arguments as :func:`step_dynamic`: :meth:`hil.core.setup.Setup.plant_step`
    takes either)."""
    v, w = body_speeds(p, w_right, w_left)
    step = dt / substeps
    x, y, phi = state[0], state[1], state[2]
    for _ in range(substeps):
        if integrator == "euler":
            x, y = x + step * v * xp.cos(phi), y + step * v * xp.sin(phi)
            phi = phi + step * w
        else:
            # Constant v, w over the step: the exact arc, computed as RK4 on phi(t) = phi + w t.
            c0, c1, c2 = xp.cos(phi), xp.cos(phi + 0.5 * step * w), xp.cos(phi + step * w)
            s0, s1, s2 = xp.sin(phi), xp.sin(phi + 0.5 * step * w), xp.sin(phi + step * w)
            x = x + step * v * (c0 + 4.0 * c1 + c2) / 6.0
            y = y + step * v * (s0 + 4.0 * s1 + s2) / 6.0
            phi = phi + step * w
    return x, y, phi, v, w
