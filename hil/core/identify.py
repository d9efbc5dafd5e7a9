"""The robot's model from a run's wheel commands and wheel feedback: least squares on the
equations of motion (docs/identify.md).

With wheel torques tau_r, tau_l (the commands), the wheels' motion (the odometry's pose, from
the encoder angles, and the drivers' speed estimates) and per-wheel friction
F_c sign(w_i) + c w_i, the model of SPEC.md section 1 reads

    m v'          - (m d) w^2 = (tau_r + tau_l - F_c (s_r + s_l) - c (w_r + w_l)) / r
    (I + m d^2) w' + (m d) v w = b (tau_r - tau_l - F_c (s_r - s_l) - c (w_r - w_l)) / r

in theta = (m, m d, I + m d^2, F_c, c). Nothing is differentiated: over blocks of two halves,
the change of the mean speed (path length and heading from the pose) is the hat-weighted
integral of v' and w', which the model predicts from hat-weighted sums of the torques and the
rest (:func:`windows`). The fit (output error, Gauss-Newton) is weighted per equation by its
residual spread; the command-to-torque delay is the best on a grid over one period; the 95 %
intervals come from the parameters' covariance, through the delta method for
d = (m d) / m and I = (I + m d^2) - (m d)^2 / m.

Blocks where a wheel turns slower than ``min_wheel_speed`` or changes direction are left out:
there the friction is stiction's, not F_c sign(w). So are blocks with a cycle whose torque the
drivers may have cut (:func:`driver_limited`): the commands are then not the torques. A log
that does not excite a parameter (its column zero, or explained by the others) is refused,
naming the parameter and what is missing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

THETA = ("mass", "mass_cm", "axle_inertia", "coulomb", "viscous")
# What a column of the regression needs from the run, said when it is missing.
NEEDS = {
    "mass": "forward acceleration (v' = 0 throughout)",
    "mass_cm": "turning while moving (w^2 and v w are zero)",
    "axle_inertia": "yaw acceleration (w' = 0 throughout: the yaw rate never changes)",
    "coulomb": "wheels that move steadily in one direction",
    "viscous": "wheel speeds that vary",
}
LABEL = {
    "mass": "robot.mass",
    "mass_cm": "robot.cm_offset",
    "axle_inertia": "robot.inertia",
    "coulomb": "robot.friction.coulomb",
    "viscous": "robot.friction.viscous",
}
Z95 = 1.959963984540054


class Unobservable(ValueError):
    """The log does not excite a parameter; ``str()`` says which and why."""


@dataclass
class Estimate:
    value: float
    low: float
    high: float

    @property
    def half_width(self) -> float:
        return 0.5 * (self.high - self.low)

    def as_dict(self) -> dict[str, Any]:
        return {"value": self.value, "ci95": [self.low, self.high]}


@dataclass
class Identified:
    """robot.mass, robot.inertia, robot.cm_offset, robot.friction.coulomb / viscous with their
    95 % intervals; the fit's quality."""

    params: dict[str, Estimate]
    fit: dict[str, Any]
    theta: dict[str, Estimate] = field(default_factory=dict)

    def robot_values(self) -> dict[str, float]:
        """Dotted robot.* keys to their estimates; friction below zero (a wheel that needs no
        torque to turn, within the noise) as zero, what friction can be."""
        return {
            "robot.mass": self.params["mass"].value,
            "robot.inertia": self.params["inertia"].value,
            "robot.cm_offset": self.params["cm_offset"].value,
            "robot.friction.coulomb": max(0.0, self.params["coulomb"].value),
            "robot.friction.viscous": max(0.0, self.params["viscous"].value),
        }

    def as_dict(self) -> dict[str, Any]:
        return {
            "params": {k: e.as_dict() for k, e in self.params.items()},
            "fit": self.fit,
            "regression": {k: e.as_dict() for k, e in self.theta.items()},
        }


@dataclass
class Windows:
    """Per block: the measured changes of the mean speed ``dv`` [m/s] and yaw rate ``dw``
    [rad/s] between its halves, and the hat-weighted sums (times the period) of what drives
    them: torque sums and differences, signs and turning of the wheels, w^2 and v w."""

    dv: FloatArray
    dw: FloatArray
    t_sum: FloatArray
    t_diff: FloatArray
    s_sum: FloatArray
    s_diff: FloatArray
    w_sum: FloatArray
    w_diff: FloatArray
    w2: FloatArray
    vw: FloatArray

    @property
    def count(self) -> int:
        return int(self.dv.size)

    def equation_error(self, r: float, b: float) -> FloatArray:
        """The rows of the equations written linearly in theta (two per block), for the
        excitation check."""
        n = self.count
        a = np.zeros((2 * n, 5))
        a[0::2] = np.column_stack([r * self.dv, -r * self.w2, np.zeros(n), self.s_sum,
                                   self.w_sum])
        a[1::2] = np.column_stack([np.zeros(n), (r / b) * self.vw, (r / b) * self.dw,
                                   self.s_diff, self.w_diff])
        return a


def driver_limited(
    tau: FloatArray,
    w: FloatArray,
    speed_limit: float,
    velocity_gain: float,
    torque_limit: float = math.inf,
    margin: float = 0.1,
) -> NDArray[np.bool_]:
    """Cycles whose commanded torque [N m] a driver may have cut, at wheel speed ``w`` [rad/s]:
    in torque mode a driver may not push a wheel past its velocity limit, so it holds the torque
    within (speed_limit - |w|) velocity_gain in the direction of motion, and
    within ``torque_limit`` always. ``margin`` widens both bands by that share, for the lag and
    noise of the speed estimate the driver limits with."""
    tau, w = np.asarray(tau, dtype=np.float64), np.asarray(w, dtype=np.float64)
    headroom = (speed_limit - np.abs(w)) * velocity_gain
    onward = np.sign(tau) == np.sign(w)
    with np.errstate(invalid="ignore"):
        cut = onward & (np.abs(tau) >= (1.0 - margin) * headroom)
        return np.asarray(cut | (np.abs(tau) >= (1.0 - margin) * torque_limit), dtype=np.bool_)


def windows(
    t: FloatArray,
    tau_r: FloatArray,
    tau_l: FloatArray,
    w_r: FloatArray,
    w_l: FloatArray,
    r: float,
    b: float,
    length: int,
    min_wheel_speed: float,
    path: FloatArray,
    heading: FloatArray,
    delay: float = 0.0,
    limited: NDArray[np.bool_] | None = None,
) -> Windows:
    """Non-overlapping blocks of 2 ``length`` periods where both wheels turn steadily in one
    direction faster than ``min_wheel_speed``. Per block k..m..e: how much faster the robot
    went over the second half than over the first, from the path length s and the heading phi,

        (s_e - s_m) / (t_e - t_m) - (s_m - s_k) / (t_m - t_k) = integral of h(t) v'(t) dt

    with the hat h = (t - t_k) / (t_m - t_k) before t_m and (t_e - t) / (t_e - t_m) after (and
    likewise phi with w'), and the hat-weighted sums of what drives v' and w'. Positions come
    from the encoders' angles (odometry), exact to a count: the noise of the speed estimates,
    which the controller reacts to, stays out of the measured side. ``t`` are the samples'
    actual times; tau[k] is held from t[k] to t[k+1]. Cycles ``limited`` (whose torque the
    drivers may not have applied as commanded) end the blocks around them."""
    dt = np.diff(t)
    n = t.size - 1
    # Over each period: the wheels' direction at its middle, the torque held.
    wr_m, wl_m = 0.5 * (w_r[1:] + w_r[:-1]), 0.5 * (w_l[1:] + w_l[:-1])
    sr, sl = np.sign(wr_m), np.sign(wl_m)
    # The motion over each period from the pose (the wheels' angles), on the same clock as the
    # positions: the speed estimates lag and are noisy, and the controller reacts to them.
    ds, dphi = np.diff(path), np.diff(heading)
    v_m, w_m = ds / dt, dphi / dt
    per = {
        "t_sum": (tau_r[:-1] + tau_l[:-1]) * dt,
        "t_diff": (tau_r[:-1] - tau_l[:-1]) * dt,
        "w2": w_m * w_m * dt,
        "vw": v_m * w_m * dt,
        "s_sum": (sr + sl) * dt,
        "s_diff": (sr - sl) * dt,
        "w_sum": 2.0 * ds / r,  # (w_r + w_l) dt
        "w_diff": 2.0 * b * dphi / r,  # (w_r - w_l) dt
    }
    finite = (
        np.isfinite(tau_r[:-1]) & np.isfinite(tau_l[:-1]) & np.isfinite(w_r[1:])
        & np.isfinite(w_l[1:]) & np.isfinite(w_r[:-1]) & np.isfinite(w_l[:-1])
        & np.isfinite(path[1:]) & np.isfinite(path[:-1]) & np.isfinite(heading[1:])
        & np.isfinite(heading[:-1])
    )
    if limited is not None:
        finite &= ~np.asarray(limited, dtype=np.bool_)[:-1]
    slow = ~(np.minimum(np.abs(w_r), np.abs(w_l)) >= min_wheel_speed)  # NaN counts as slow
    period = float(np.median(dt)) if n else 0.0
    # A missed cycle (the loop skips late deadlines: the process stalled, and the feedback and
    # the timing around it with it) ends the blocks around it; jitter within a period does not.
    gap = ~(np.abs(dt - period) < 0.5 * period)
    span = 2 * length
    starts: list[int] = []
    k = 1  # the period before a block may reach into it (``delay``)
    while k + span <= n:
        e = k + span
        s_r, s_l = np.sign(w_r[k : e + 1]), np.sign(w_l[k : e + 1])
        if (
            slow[k : e + 1].any() or gap[k - 1 : e].any() or not finite[k - 1 : e].all()
            or (s_r != s_r[0]).any() or (s_l != s_l[0]).any()
        ):
            k += 1
            continue
        starts.append(k)
        k = e
    ks = np.array(starts, dtype=np.int64)
    ms, es = ks + length, ks + span
    idx = ks[:, None] + np.arange(span)[None, :]
    # The kernel at each period's middle: rising over the first half, falling over the second.
    mid = 0.5 * (t[idx] + t[idx + 1])
    tk, tm, te = t[ks][:, None], t[ms][:, None], t[es][:, None]
    first = idx < ms[:, None]
    hat = np.where(first, (mid - tk) / (tm - tk), (te - mid) / (te - tm))

    def total(name: str) -> FloatArray:
        return np.asarray((per[name][idx] * hat).sum(axis=1), dtype=np.float64)

    # The torques act ``delay`` after their cycle (transport, the drivers' current loops): the
    # kernel at each period's middle moved by it, from the period before the block on.
    tidx = np.concatenate([idx[:, :1] - 1, idx], axis=1)
    tmid = 0.5 * (t[tidx] + t[tidx + 1]) + delay
    thot = np.where(tmid < tm, (tmid - tk) / (tm - tk), (te - tmid) / (te - tm))
    thot = np.clip(thot, 0.0, None)

    def torque(name: str) -> FloatArray:
        return np.asarray((per[name][tidx] * thot).sum(axis=1), dtype=np.float64)

    def change(a: FloatArray) -> FloatArray:
        """Mean rate over the second half less mean rate over the first."""
        return np.asarray((a[es] - a[ms]) / (t[es] - t[ms]) - (a[ms] - a[ks]) / (t[ms] - t[ks]),
                          dtype=np.float64)

    return Windows(
        dv=change(path), dw=change(heading),
        t_sum=torque("t_sum"), t_diff=torque("t_diff"), s_sum=total("s_sum"),
        s_diff=total("s_diff"), w_sum=total("w_sum"), w_diff=total("w_diff"),
        w2=total("w2"), vw=total("vw"),
    )


def _predict(win: Windows, theta: FloatArray, r: float, b: float) -> tuple[FloatArray, FloatArray]:
    """The changes of v and w the model with ``theta`` predicts for each block."""
    m, md, ia, fc, c = theta
    push = win.t_sum - fc * win.s_sum - c * win.w_sum
    turn = win.t_diff - fc * win.s_diff - c * win.w_diff
    return push / (m * r) + (md / m) * win.w2, b * turn / (r * ia) - (md / ia) * win.vw


def _jacobian(win: Windows, theta: FloatArray, r: float, b: float) -> FloatArray:
    m, md, ia, fc, c = theta
    n = win.count
    push = win.t_sum - fc * win.s_sum - c * win.w_sum
    turn = win.t_diff - fc * win.s_diff - c * win.w_diff
    j = np.zeros((2 * n, 5))
    j[0::2] = np.column_stack([
        -push / (m * m * r) - md * win.w2 / (m * m), win.w2 / m, np.zeros(n),
        -win.s_sum / (m * r), -win.w_sum / (m * r),
    ])
    j[1::2] = np.column_stack([
        np.zeros(n), -win.vw / ia, -b * turn / (r * ia * ia) + md * win.vw / (ia * ia),
        -b * win.s_diff / (r * ia), -b * win.w_diff / (r * ia),
    ])
    return j


def _start(win: Windows, r: float, b: float) -> FloatArray:
    """A first theta from the two equations solved apart, each linear in its own unknowns:
    dv = (1/m) T/r + d Q - (F_c/m) S/r - (c/m) W/r, and likewise dw with 1/(I + m d^2)."""
    a1 = np.column_stack([win.t_sum / r, win.w2, -win.s_sum / r, -win.w_sum / r])
    beta, *_ = np.linalg.lstsq(a1, win.dv, rcond=None)
    a2 = np.column_stack([b * win.t_diff / r, -win.vw, -b * win.s_diff / r,
                          -b * win.w_diff / r])
    gamma, *_ = np.linalg.lstsq(a2, win.dw, rcond=None)
    m = 1.0 / beta[0] if beta[0] > 0 else 1.0
    ia = 1.0 / gamma[0] if gamma[0] > 0 else 1.0
    return np.array([m, m * beta[1], ia, m * beta[2], m * beta[3]])


def _check_excitation(a: FloatArray, windows_used: int) -> None:
    if windows_used < 10:
        raise Unobservable(
            f"only {windows_used} usable blocks in the log (both wheels turning steadily in "
            "one direction, faster than --min-wheel-speed): nothing is observable; drive "
            "config/cases/identify.yaml"
        )
    scale = np.sqrt(np.mean(a * a, axis=0))
    big = float(scale.max())
    for j, name in enumerate(THETA):
        if scale[j] <= 1e-9 * big or scale[j] == 0.0:
            raise Unobservable(f"{LABEL[name]} is unobservable: the log has no {NEEDS[name]}")
    z = a / scale
    for j, name in enumerate(THETA):
        others = np.delete(z, j, axis=1)
        coef, *_ = np.linalg.lstsq(others, z[:, j], rcond=None)
        resid = z[:, j] - others @ coef
        explained = 1.0 - float(resid @ resid) / float(z[:, j] @ z[:, j])
        if explained > 1.0 - 1e-4:
            names = [n for n in THETA if n != name]
            partner = names[int(np.argmax(np.abs(coef)))]
            raise Unobservable(
                f"{LABEL[name]} is unobservable: the log has no {NEEDS[name]}, so its effect is "
                f"indistinguishable from {LABEL[partner]}'s ({100 * explained:.3f} % explained)"
            )


def _fit(win: Windows, r: float, b: float) -> tuple[float, Any, Any, Any, Any]:
    """Gauss-Newton from :func:`_start`, weighted per equation by its residual spread: (cost,
    theta, weights, residuals, measured). The cost is the Gaussian likelihood's, n log var
    summed over the two equations."""
    measured = np.empty(2 * win.count)
    measured[0::2], measured[1::2] = win.dv, win.dw
    eq = np.arange(measured.size) % 2  # 0: sum equation (v), 1: difference equation (w)
    theta = _start(win, r, b)
    weights = np.ones(measured.size)

    def residuals(theta: FloatArray) -> FloatArray:
        pv, pw = _predict(win, theta, r, b)
        out = measured.copy()
        out[0::2] -= pv
        out[1::2] -= pw
        return out

    for it in range(30):
        resid = residuals(theta)
        if it % 5 == 0:
            for q in (0, 1):
                weights[eq == q] = 1.0 / max(float(np.mean(resid[eq == q] ** 2)), 1e-30)
        jac = _jacobian(win, theta, r, b)
        sw = np.sqrt(weights)
        delta, *_ = np.linalg.lstsq(jac * sw[:, None], resid * sw, rcond=None)
        theta = theta + delta
        if not (theta[0] > 0 and theta[2] > 0):
            raise Unobservable("the fit diverged (mass or inertia not positive): the log does "
                               "not excite the model; drive config/cases/identify.yaml")
        if np.all(np.abs(delta) <= 1e-10 * (np.abs(theta) + 1e-12)):
            break
    resid = residuals(theta)
    cost = sum(
        float(np.sum(eq == q)) * math.log(max(float(np.mean(resid[eq == q] ** 2)), 1e-300))
        for q in (0, 1)
    )
    return cost, theta, weights, resid, measured


def identify(t: FloatArray, tau_r: FloatArray, tau_l: FloatArray, w_r: FloatArray,
             w_l: FloatArray, x: FloatArray, y: FloatArray, phi: FloatArray,
             wheel_radius: float, half_track: float, *, window: int = 20,
             min_wheel_speed: float = 0.2,
             limited: NDArray[np.bool_] | None = None) -> Identified:
    """Estimates from per-cycle wheel torque commands [N m], wheel speeds [rad/s] and the
    odometry's pose (x, y [m], phi [rad]), all from the wheels' feedback.

    The residuals are the measured second differences of path length and heading over each
    block less the model's prediction from the torques (output error), fitted by Gauss-Newton
    from the two equations' separate linear solutions, weighted per equation by its residual
    spread. Blocks with a cycle ``limited`` (see :func:`driver_limited`) are left out."""
    t, tau_r, tau_l, w_r, w_l, x, y, phi = (
        np.asarray(a, dtype=np.float64) for a in (t, tau_r, tau_l, w_r, w_l, x, y, phi)
    )
    r, b = wheel_radius, half_track
    # Heading, and the signed path length: each step of the pose along the mid heading.
    heading = np.unwrap(np.where(np.isfinite(phi), phi, 0.0))
    heading[~np.isfinite(phi)] = np.nan
    mid = 0.5 * (heading[1:] + heading[:-1])
    step = np.cos(mid) * np.diff(x) + np.sin(mid) * np.diff(y)
    path = np.concatenate([[0.0], np.cumsum(step)])
    period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    win = windows(t, tau_r, tau_l, w_r, w_l, r, b, window, min_wheel_speed, path, heading,
                  limited=limited)
    _check_excitation(win.equation_error(r, b), win.count)
    # The delay from a command to its torque, unknown on a bus: the one that fits best, on a
    # grid over one control period.
    best: tuple[float, float, Any] | None = None
    for delay in np.linspace(0.0, period, 11):
        w_d = windows(t, tau_r, tau_l, w_r, w_l, r, b, window, min_wheel_speed, path, heading,
                      float(delay), limited)
        trial = _fit(w_d, r, b)
        if best is None or trial[0] < best[0]:
            best = (trial[0], float(delay), (w_d, *trial[1:]))
    assert best is not None
    _, delay, (win, theta, weights, resid, measured) = best
    eq = np.arange(measured.size) % 2
    dof = max(1, measured.size - 5)
    chi2 = float(np.sum(weights * resid * resid)) / dof
    jac = _jacobian(win, theta, r, b)
    cov = np.linalg.inv((jac * weights[:, None]).T @ jac) * chi2
    th = {name: float(v) for name, v in zip(THETA, theta)}
    se = np.sqrt(np.diag(cov))
    theta_est = {
        name: Estimate(th[name], th[name] - Z95 * float(s), th[name] + Z95 * float(s))
        for name, s in zip(THETA, se)
    }
    m, md, ia = th["mass"], th["mass_cm"], th["axle_inertia"]
    d = md / m
    inertia = ia - md * md / m

    def derived(grad: list[float], value: float) -> Estimate:
        g = np.array(grad)
        s = math.sqrt(max(0.0, float(g @ cov @ g)))
        return Estimate(value, value - Z95 * s, value + Z95 * s)

    params = {
        "mass": theta_est["mass"],
        "inertia": derived([md * md / (m * m), -2.0 * md / m, 1.0, 0.0, 0.0], inertia),
        "cm_offset": derived([-md / (m * m), 1.0 / m, 0.0, 0.0, 0.0], d),
        "coulomb": theta_est["coulomb"],
        "viscous": theta_est["viscous"],
    }
    r2 = {}
    for q, label in ((0, "v"), (1, "w")):
        yq, rq = measured[eq == q], resid[eq == q]
        tot = float(np.sum((yq - yq.mean()) ** 2))
        r2[label] = 1.0 - float(rq @ rq) / tot if tot > 0 else 0.0
    dur = float(np.median(np.diff(t))) * window if t.size > 1 else 0.0
    fit = {
        "blocks": win.count,
        "limited_cycles": 0 if limited is None else int(np.count_nonzero(limited)),
        "delay_s": delay,  # command to torque, the best fit on the grid
        "block_s": 2.0 * dur,
        # Share of the measured changes of v and w over the windows that the model explains.
        "r2": r2,
        # What it leaves unexplained: RMS of the residual changes [m/s], [rad/s].
        "rms_residual": {"v": float(np.sqrt(np.mean(resid[eq == 0] ** 2))),
                         "w": float(np.sqrt(np.mean(resid[eq == 1] ** 2)))},
    }
    return Identified(params, fit, theta_est)
