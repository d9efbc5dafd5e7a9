"""The flatness-based tracking controllers (SPEC.md section 4).

Both take the robot's state (x, y, phi, v, w), the reference F_d and its derivatives at t, and
return wheel commands; both keep their dynamic-extension state themselves.

* Kinematic: F'' = xi = F_d'' + k1 e' + k0 e. Solving for (eta, w) and integrating eta gives the
  commanded speed v (the controller's state); the commands are wheel speeds.
* Dynamic: F''' = zeta = F_d''' + k2 e'' + k1 e' + k0 e. Removing the jerk drift and solving for
  (eta', w'), integrating eta' gives eta (the controller's state); tau = g^-1 ((eta, w') - f).

Both invert a matrix of determinant v. Below ``v_min`` the division uses v_min: the commands stay
bounded (at most |xi| / v_min) and point the same way, and the torque or speed limits then cap
them. While the reference itself moves slower than v_min (starting from or coming to rest, and
after the plan) both hand over to :func:`low_speed_law`. Whatever the inputs, the commands that
leave are finite and within the limits; a non-finite input yields zero commands and resets the
extension state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .flatness import jerk_drift, solve_heading_frame
from .model import RobotParams, State, torques_for, wheel_speeds
from .xp import SCALAR, Ops, Real


@dataclass(frozen=True)
class Gains:
    """Error polynomial s^3 + k2 s^2 + k1 s + k0 (dynamic); s^2 + k1 s + k0 (kinematic)."""

    k0: Real
    k1: Real
    k2: Real


@dataclass(frozen=True)
class FrictionFeedForward:
    """``robot.friction.*``: the friction the dynamic controller adds to its torques, per wheel:
    Coulomb [N m] ramped in over ``band`` [rad/s] of wheel speed, and viscous [N m s/rad]."""

    coulomb: Real = 0.0
    viscous: Real = 0.0
    band: Real = 0.05

    def torques(
        self, xp: Ops, p: RobotParams, v: Real, w: Real, tr: Real, tl: Real
    ) -> tuple[Real, Real]:
        """(tr, tl) with the friction the wheels will meet added. A wheel at rest gets the
        Coulomb level in the direction it is being pushed (to break it away)."""
        out = []
        for speed, tau in zip(wheel_speeds(p, v, w), (tr, tl)):
            ramp = xp.clip(speed / self.band, -1.0, 1.0)
            push = xp.clip(tau / 1e-3, -1.0, 1.0)  # the sign of the torque asked for
            rest = 1.0 - xp.maximum(ramp, -ramp)
            coulomb = self.coulomb * xp.clip(ramp + rest * push, -1.0, 1.0)
            out.append(tau + coulomb + self.viscous * speed)
        return out[0], out[1]


@dataclass(frozen=True)
class Limits:
    wheel_torque: Real  # |tau| per wheel [N m]
    wheel_speed: Real  # |omega| per wheel [rad/s]


Reference = tuple[Real, Real, Real, Real, Real, Real, Real, Real]
"""F_d at t: x and its first three derivatives, then those of y."""


def within(xp: Ops, a: Real, b: Real, limit: Real) -> tuple[Real, Real]:
    """A pair of wheel commands within +-limit, a non-finite one as zero."""
    return (xp.clip(xp.finite_or(a, 0.0), -limit, limit),
            xp.clip(xp.finite_or(b, 0.0), -limit, limit))


def dynamic_law(xp: Ops, p: RobotParams, k: Gains, lim: Limits, v_min: Real, dt: float,
                state: State, eta: Real, ref: Reference,
                friction: FrictionFeedForward | None = None) -> tuple[Real, Real, Real]:
    """One step of the dynamic controller: (tau_right, tau_left, eta at the next step)."""
    x, y, phi, v, w = state
    xd, xd1, xd2, xd3, yd, yd1, yd2, yd3 = ref
    c, s = xp.cos(phi), xp.sin(phi)
    # The robot's flat outputs, with eta (the controller's state) standing for v'.
    x1, y1 = v * c, v * s
    x2, y2 = eta * c - v * w * s, eta * s + v * w * c
    zx = xd3 + k.k2 * (xd2 - x2) + k.k1 * (xd1 - x1) + k.k0 * (xd - x)
    zy = yd3 + k.k2 * (yd2 - y2) + k.k1 * (yd1 - y1) + k.k0 * (yd - y)
    dx3, dy3 = jerk_drift(c, s, v, w, eta)
    # The reference's direction of travel (backwards: v < 0) sets the regularisation's sign.
    sign = xp.where(xd1 * c + yd1 * s < 0.0, -1.0, 1.0)
    eta_hat, gamma2 = solve_heading_frame(xp, c, s, v, zx - dx3, zy - dy3, v_min, sign)
    tr, tl = torques_for(p, v, w, eta, gamma2)
    if friction is not None:
        tr, tl = friction.torques(xp, p, v, w, tr, tl)
    # Never let a non-finite value out, and keep the integrator where the motors can follow.
    tr, tl = within(xp, tr, tl, lim.wheel_torque)
    a_max = 2.0 * lim.wheel_torque / (p.mass * p.wheel_radius)
    eta_next = xp.clip(xp.finite_or(eta + dt * eta_hat, 0.0), -a_max, a_max)
    return tr, tl, eta_next


def kinematic_law(xp: Ops, p: RobotParams, k: Gains, lim: Limits, v_min: Real, dt: float,
                  state: State, v_cmd: Real, ref: Reference) -> tuple[Real, Real, Real]:
    """One step of the kinematic controller: (omega_right, omega_left, v_cmd at the next step)."""
    x, y, phi = state[0], state[1], state[2]
    xd, xd1, xd2, _, yd, yd1, yd2, _ = ref
    c, s = xp.cos(phi), xp.sin(phi)
    x1, y1 = v_cmd * c, v_cmd * s
    xi_x = xd2 + k.k1 * (xd1 - x1) + k.k0 * (xd - x)
    xi_y = yd2 + k.k1 * (yd1 - y1) + k.k0 * (yd - y)
    sign = xp.where(xd1 * c + yd1 * s < 0.0, -1.0, 1.0)
    eta, w = solve_heading_frame(xp, c, s, v_cmd, xi_x, xi_y, v_min, sign)
    wr, wl = within(xp, *wheel_speeds(p, v_cmd, w), lim.wheel_speed)
    v_max = lim.wheel_speed * p.wheel_radius
    v_next = xp.clip(xp.finite_or(v_cmd + dt * eta, 0.0), -v_max, v_max)
    return wr, wl, v_next


def low_speed_law(
    xp: Ops,
    p: RobotParams,
    lim: Limits,
    model: str,
    c: Real,
    state: State,
    ref: Reference,
    heading: tuple[float, float, float] | None = None,
    friction: FrictionFeedForward | None = None,
) -> tuple[Real, Real, Real]:
    """The behaviour while the reference moves slower than v_min, and at rest after the plan.

    Near rest the flat inverse would turn hard to remove any lateral error (1/v); instead the
    robot follows the reference only along its own heading and its yaw rate is damped out:
    dynamic v' = eta_d + c (v_d - v) + c^2/4 e_along (critically damped), w' = -c w;
    kinematic v = v_d + c e_along, w = 0. Returns the two wheel commands and the value the
    dynamic extension takes (v' or v), so the flat controller resumes without a jump.

    With a heading reference (phi_d, w_d, w_d') (routes: turns on the spot, the hold between
    segments) the yaw follows it the same way: w' = w_d' + c (w_d - w) + c^2/4 (phi_d - phi),
    kinematic w = w_d + c (phi_d - phi). Signs need no care: v_d is F' along the heading, so
    a reference backing up gives v_d < 0.
    """
    x, y, phi, v, w = state
    xd, xd1, xd2, _, yd, yd1, yd2, _ = ref
    cs, sn = xp.cos(phi), xp.sin(phi)
    e_along = cs * (xd - x) + sn * (yd - y)
    v_d, eta_d = cs * xd1 + sn * yd1, cs * xd2 + sn * yd2
    if model == "dynamic":
        dv = eta_d + c * (v_d - v) + 0.25 * c * c * e_along
        a_max = 2.0 * lim.wheel_torque / (p.mass * p.wheel_radius)
        dv = xp.clip(xp.finite_or(dv, 0.0), -a_max, a_max)
        if heading is None:
            dw = -c * w
        else:
            phi_d, w_d, dw_d = heading
            dw = xp.finite_or(dw_d + c * (w_d - w) + 0.25 * c * c * (phi_d - phi), 0.0)
        tr, tl = torques_for(p, v, w, dv, dw)
        if friction is not None:
            tr, tl = friction.torques(xp, p, v, w, tr, tl)
        tr, tl = within(xp, tr, tl, lim.wheel_torque)
        return tr, tl, dv
    v_max = lim.wheel_speed * p.wheel_radius
    v_cmd = xp.clip(xp.finite_or(v_d + c * e_along, 0.0), -v_max, v_max)
    w_cmd = 0.0 * v_cmd
    if heading is not None:
        w_cmd = xp.finite_or(heading[1] + c * (heading[0] - phi), 0.0) + w_cmd
    wr, wl = within(xp, *wheel_speeds(p, v_cmd, w_cmd), lim.wheel_speed)
    return wr, wl, v_cmd


class Controller:
    """A stateful controller for one robot (floats), or for a batch of variants (arrays).

    ``command(t, state, ref)`` returns the pair of wheel commands (right, left): torques [N m]
    for ``dynamic``, wheel speeds [rad/s] for ``kinematic``. ``ref`` is F_d and its first
    three derivatives, x terms then y terms. From ``t_hold`` on (the plan's tf: its stop and
    the rest after it), and whenever the reference moves slower than v_min, the low-speed
    law drives instead of the flat law; ``heading`` (phi_d, w_d, w_d'), when given, is the
    reference heading it then tracks (routes: turns on the spot).
    """

    def __init__(
        self,
        model: str,
        params: RobotParams,
        gains: Gains,
        limits: Limits,
        v_min: float,
        dt: float,
        t_hold: float,
        rest_damping: float,
        xp: Ops = SCALAR,
        friction: FrictionFeedForward | None = None,
    ) -> None:
        if model not in ("dynamic", "kinematic"):
            raise ValueError(f"control model must be 'dynamic' or 'kinematic', got {model!r}")
        self.model = model
        self.params, self.gains, self.limits = params, gains, limits
        self.v_min, self.dt, self.t_hold, self.rest_damping = v_min, dt, t_hold, rest_damping
        self.xp = xp
        # robot.friction.*: the dynamic controller's feed-forward (torques only)
        self.friction = friction if model == "dynamic" else None
        self.ext: Real = 0.0  # eta (dynamic) or commanded v (kinematic)

    def reset(self, ext: Real) -> None:
        """Start the dynamic extension at ``ext``: the robot's v' (dynamic) or v (kinematic)."""
        self.ext = ext

    def command(
        self,
        t: float,
        state: State,
        ref: tuple[Real, ...],
        heading: tuple[float, ...] | None = None,
    ) -> tuple[Real, Real]:
        # The reference is one for the whole batch; v_min may differ between its variants, so
        # the hand-over is a bool, or an array of them that is usually all alike.
        low = t >= self.t_hold or math.hypot(ref[1], ref[5]) < self.v_min
        if not isinstance(low, np.ndarray):
            low = bool(low)
        elif low.all() or not low.any():
            low = bool(low.flat[0])
        if isinstance(low, bool):
            a, b, self.ext = self._low(state, ref, heading) if low else self._flat(state, ref)
            return a, b
        a_low, b_low, ext_low = self._low(state, ref, heading)
        a_flat, b_flat, ext_flat = self._flat(state, ref)
        where = self.xp.where
        self.ext = where(low, ext_low, ext_flat)
        return where(low, a_low, a_flat), where(low, b_low, b_flat)

    def _low(
        self, state: State, ref: tuple[Real, ...], heading: tuple[float, ...] | None
    ) -> tuple[Real, Real, Real]:
        return low_speed_law(
            self.xp, self.params, self.limits, self.model, self.rest_damping, state, ref,
            heading, self.friction,  # type: ignore[arg-type]
        )

    def _flat(self, state: State, ref: tuple[Real, ...]) -> tuple[Real, Real, Real]:
        xp, p = self.xp, self.params
        if self.model == "dynamic":
            return dynamic_law(
                xp, p, self.gains, self.limits, self.v_min, self.dt, state, self.ext, ref,
                self.friction,
            )
        return kinematic_law(
            xp, p, self.gains, self.limits, self.v_min, self.dt, state, self.ext, ref
        )
