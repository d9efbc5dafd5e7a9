"""The batch closed loop compiled with numba: one variant per thread, the whole run in registers.

The same equations as the numpy batch (``hil/control.py``, ``hil/model.py`` run through
``hil/xp.py``), written out once more in the same order of operations, so that its rows equal
the numpy batch's to rounding (tests/test_kernel.py holds them to 1e-9). numba is optional (the
``fast`` extra): without it, or for a configuration this kernel does not cover, the sweep runs
on the numpy batch, which stays the reference.

Inputs are plain arrays: one row of ``hil.batch.PARAMS`` per variant, the reference sampled
once for the batch (it is the same for every variant) and, per step, whether the plan holds and
the reference's speed (the controller hands over to the low-speed law below the variant's
v_min). The output is one row of ``hil.batch.COLUMNS`` per variant.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .batch import COLUMNS, PARAMS

assert len(PARAMS) == 20 and len(COLUMNS) == 25  # the layout _variant reads and writes

# Keys of the plant's section the kernel integrates; anything else there (terms a newer plant
# model may add) must be off (zero, false or absent) for the kernel to be used.
_PLANT_KEYS = frozenset(
    [
        "mass", "inertia", "cm_offset", "wheel_radius", "half_track", "integrator", "substeps",
        # the emulated drivers' settings, which the offline loop does not use
        "watchdog_timeout", "heartbeat_rate_ms", "encoder_rate_ms", "torques_rate_ms",
        "torque_limit", "speed_limit", "velocity_gain", "velocity_integrator_gain",
    ]
)  # fmt: skip

try:
    import numba
except ImportError:  # the optional extra is not installed: the numpy batch runs instead
    numba = None  # type: ignore[assignment]


def available() -> bool:
    return numba is not None and os.environ.get("HIL_NO_KERNEL", "") in ("", "0")


def not_covered(cfg: Mapping[str, Any]) -> str | None:
    """Why the kernel cannot run this configuration exactly, or None if it can."""
    if cfg["control"]["model"] not in ("dynamic", "kinematic"):
        return f"control.model {cfg['control']['model']!r}"
    from .core.setup import feedforward

    if cfg.get("route") is not None:
        return "a route (its heading reference)"
    if feedforward(cfg["robot"]) is not None:
        return "robot.friction.* (the dynamic controller's friction feed-forward)"
    if cfg["plant"]["integrator"] not in ("euler", "rk4"):
        return f"plant.integrator {cfg['plant']['integrator']!r}"
    for key, value in _leaves(cfg["plant"], "plant"):
        if key.split(".")[1] not in _PLANT_KEYS and value not in (0, 0.0, False, None, "none"):
            return f"{key} = {value!r}"
    return None


def _leaves(node: Any, prefix: str) -> list[tuple[str, Any]]:
    if isinstance(node, Mapping):
        return [kv for k, v in node.items() for kv in _leaves(v, f"{prefix}.{k}")]
    return [(prefix, node)]


def set_threads(workers: int) -> int:
    """Use ``workers`` threads (at most the cores numba saw at start); returns the count used."""
    assert numba is not None
    n = max(1, min(workers, numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]
    numba.set_num_threads(n)
    return n


# sin and cos as straight-line arithmetic, so that the loops over a block's variants compile to
# SIMD code (a call to libm's sin would stop that): Cody-Waite reduction by pi/2 and fdlibm's
# kernel polynomials on [-pi/4, pi/4], within an ulp or two of libm (numpy's values).
_TWO_OVER_PI = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e00  # pi/2 in three parts, the first two with trailing zeros
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624879595063154e-21
_S = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
      2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_C = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
      -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)
_S1, _S2, _S3, _S4, _S5, _S6 = _S
_C1, _C2, _C3, _C4, _C5, _C6 = _C

if numba is not None:
    _jit = numba.njit(cache=True, nogil=True, error_model="numpy")

    @_jit
    def _sincos(x: float) -> tuple[float, float]:
        q = np.floor(x * _TWO_OVER_PI + 0.5)
        r = ((x - q * _PIO2_1) - q * _PIO2_2) - q * _PIO2_3
        z = r * r
        sn = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
        hz = 0.5 * z
        one_minus = 1.0 - hz
        cs = one_minus + (((1.0 - one_minus) - hz)
                          + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6))))))
        quadrant = q - 4.0 * np.floor(0.25 * q)  # 0, 1, 2 or 3 (NaN for a non-finite x)
        if quadrant == 0.0:
            return sn, cs
        if quadrant == 1.0:
            return cs, -sn
        if quadrant == 2.0:
            return -sn, -cs
        return -cs, sn

    @_jit
    def _nanmax(a: float, b: float) -> float:
        # np.maximum: NaN from either side wins.
        return math.nan if ((a != a) | (b != b)) else (a if a >= b else b)

    @_jit
    def _guard(a: float, lim: float) -> float:
        # xp.clip(xp.finite_or(a, 0.0), -lim, lim)
        a = a if abs(a) < math.inf else 0.0
        return -lim if a < -lim else (lim if a > lim else a)

    @_jit
    def _torques(m, d, r, b, axle, v, w, dv, dw):  # type: ignore[no-untyped-def]
        total = m * r * (dv - d * w * w)
        diff = r * (axle * dw + d * m * v * w) / b
        return (total + diff) / 2.0, (total - diff) / 2.0

    @_jit
    def _accel(m, d, r, b, axle, v, w, tr, tl):  # type: ignore[no-untyped-def]
        dv = d * w * w + (tr + tl) / (m * r)
        dw = (b * (tr - tl) / r - d * m * v * w) / axle
        return dv, dw

    # The loops below each run one stage for every variant of a block, in straight lines of
    # arithmetic the compiler turns into SIMD code. Rows: pp = PARAMS transposed; der = model
    # I + m d^2, truth I + m d^2, bound of v' (dynamic), bound of v (kinematic); st = x, y,
    # phi, v, w, controller state; cmd = right, left, next controller state, cos, sin.

    @_jit
    def _accumulate(acc, span, e0, e1, e2):  # type: ignore[no-untyped-def]
        # Accumulators, rows: squares, maxima, last values; each x, y, norm of the plan's
        # interval (span = 0) or of the run after it (span = 3).
        for i in range(acc.shape[1]):
            acc[span, i] += e0[i] * e0[i]
            acc[span + 1, i] += e1[i] * e1[i]
            acc[span + 2, i] += e2[i] * e2[i]
            acc[6 + span, i] = _nanmax(acc[6 + span, i], e0[i])
            acc[7 + span, i] = _nanmax(acc[7 + span, i], e1[i])
            acc[8 + span, i] = _nanmax(acc[8 + span, i], e2[i])

    @_jit
    def _errors(st, acc, err, xd, yd, in_plan):  # type: ignore[no-untyped-def]
        e0, e1, e2 = err[0], err[1], err[2]
        huge = False
        for i in range(st.shape[1]):
            ex, ey = st[0, i] - xd, st[1, i] - yd
            e0[i], e1[i] = abs(ex), abs(ey)
            e2[i] = math.sqrt(ex * ex + ey * ey)  # hypot, where no square can overflow
            huge = huge | (not (e0[i] < 1e150)) | (not (e1[i] < 1e150))
        if huge:
            for i in range(st.shape[1]):
                e2[i] = math.hypot(st[0, i] - xd, st[1, i] - yd)
        # Over [t0, tf] into the plan's accumulators, after tf into the run's: the run's are
        # summed up at the end (each sample added once, not twice).
        if in_plan:
            _accumulate(acc, 0, e0, e1, e2)
            acc[12], acc[13], acc[14] = e0, e1, e2
        else:
            _accumulate(acc, 3, e0, e1, e2)
        acc[15], acc[16], acc[17] = e0, e1, e2

    @_jit
    def _heading(st, cmd):  # type: ignore[no-untyped-def]
        for i in range(st.shape[1]):
            cmd[4, i], cmd[3, i] = _sincos(st[2, i])

    @_jit
    def _flat_dynamic(pp, der, st, cmd, r, dt):  # type: ignore[no-untyped-def]
        xd, xd1, xd2, xd3, yd, yd1, yd2, yd3 = r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7]
        for i in range(st.shape[1]):
            x, y, v, w, eta = st[0, i], st[1, i], st[3, i], st[4, i], st[5, i]
            c, s = cmd[3, i], cmd[4, i]
            k0, k1, k2 = pp[10, i], pp[11, i], pp[12, i]
            x1, y1 = v * c, v * s
            x2, y2 = eta * c - v * w * s, eta * s + v * w * c
            zx = xd3 + k2 * (xd2 - x2) + k1 * (xd1 - x1) + k0 * (xd - x)
            zy = yd3 + k2 * (yd2 - y2) + k1 * (yd1 - y1) + k0 * (yd - y)
            dx3 = -2.0 * eta * w * s - v * w * w * c
            dy3 = 2.0 * eta * w * c - v * w * w * s
            ax, ay = zx - dx3, zy - dy3
            eta_hat = c * ax + s * ay
            # The reference's direction of travel (backwards: v < 0) sets the regularisation's sign.
            sign = -1.0 if xd1 * c + yd1 * s < 0.0 else 1.0
            gamma2 = (c * ay - s * ax) / (sign * _nanmax(sign * v, pp[15, i]))
            tr, tl = _torques(pp[0, i], pp[2, i], pp[3, i], pp[4, i], der[0, i], v, w, eta, gamma2)
            cmd[0, i], cmd[1, i] = _guard(tr, pp[13, i]), _guard(tl, pp[13, i])
            cmd[2, i] = _guard(eta + dt * eta_hat, der[2, i])

    @_jit
    def _flat_kinematic(pp, der, st, cmd, r, dt):  # type: ignore[no-untyped-def]
        xd, xd1, xd2, yd, yd1, yd2 = r[0], r[1], r[2], r[4], r[5], r[6]
        for i in range(st.shape[1]):
            x, y, v_cmd = st[0, i], st[1, i], st[5, i]
            c, s = cmd[3, i], cmd[4, i]
            k0, k1, rr, rb, smax = pp[10, i], pp[11, i], pp[3, i], pp[4, i], pp[14, i]
            x1, y1 = v_cmd * c, v_cmd * s
            xi_x = xd2 + k1 * (xd1 - x1) + k0 * (xd - x)
            xi_y = yd2 + k1 * (yd1 - y1) + k0 * (yd - y)
            eta = c * xi_x + s * xi_y
            sign = -1.0 if xd1 * c + yd1 * s < 0.0 else 1.0
            wc = (c * xi_y - s * xi_x) / (sign * _nanmax(sign * v_cmd, pp[15, i]))
            cmd[0, i] = _guard((v_cmd + rb * wc) / rr, smax)
            cmd[1, i] = _guard((v_cmd - rb * wc) / rr, smax)
            cmd[2, i] = _guard(v_cmd + dt * eta, der[3, i])

    @_jit
    def _low(pp, der, st, cmd, r, dynamic):  # type: ignore[no-untyped-def]
        xd, xd1, xd2, yd, yd1, yd2 = r[0], r[1], r[2], r[4], r[5], r[6]
        for i in range(st.shape[1]):
            x, y, v, w = st[0, i], st[1, i], st[3, i], st[4, i]
            c, s = cmd[3, i], cmd[4, i]
            damp = pp[16, i]
            e_along = c * (xd - x) + s * (yd - y)
            v_d, eta_d = c * xd1 + s * yd1, c * xd2 + s * yd2
            if dynamic:
                dv = _guard(eta_d + damp * (v_d - v) + 0.25 * damp * damp * e_along, der[2, i])
                tr, tl = _torques(pp[0, i], pp[2, i], pp[3, i], pp[4, i], der[0, i], v, w, dv,
                                  -damp * w)
                cmd[0, i], cmd[1, i] = _guard(tr, pp[13, i]), _guard(tl, pp[13, i])
                cmd[2, i] = dv
            else:
                v_cmd = _guard(v_d + damp * e_along, der[3, i])
                w_cmd = 0.0 * v_cmd
                cmd[0, i] = _guard((v_cmd + pp[4, i] * w_cmd) / pp[3, i], pp[14, i])
                cmd[1, i] = _guard((v_cmd - pp[4, i] * w_cmd) / pp[3, i], pp[14, i])
                cmd[2, i] = v_cmd

    @_jit
    def _slopes(m, d, r, b, axle, tr, tl, v, w, phi, f, kv, kw, kp):  # type: ignore[no-untyped-def]
        # An RK4 stage of the dynamic model: (x', y', phi', v', w') at (v, w, phi) + f k.
        v_f, w_f, phi_f = v + f * kv, w + f * kw, phi + f * kp
        s, c = _sincos(phi_f)
        dv, dw = _accel(m, d, r, b, axle, v_f, w_f, tr, tl)
        return v_f * c, v_f * s, w_f, dv, dw

    @_jit
    def _rk4(q, sx, k1, k2, k3, k4):  # type: ignore[no-untyped-def]
        # RK4's weighted step of one state variable (sx = step / 6).
        return q + sx * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    @_jit
    def _plant_dynamic(pp, der, st, cmd, step, rk4):  # type: ignore[no-untyped-def]
        """One substep of the truth's dynamics from the heading whose cos, sin are in cmd."""
        for i in range(st.shape[1]):
            m, d, r, b, axle = pp[5, i], pp[7, i], pp[8, i], pp[9, i], der[1, i]
            x, y, phi, v, w = st[0, i], st[1, i], st[2, i], st[3, i], st[4, i]
            a, bb, cp, sp = cmd[0, i], cmd[1, i], cmd[3, i], cmd[4, i]
            if not rk4:
                dv, dw = _accel(m, d, r, b, axle, v, w, a, bb)
                x, y, phi, v, w = (x + step * (v * cp), y + step * (v * sp), phi + step * w,
                                   v + step * dv, w + step * dw)
            else:
                g = 0.5 * step
                k1x, k1y, k1p = v * cp, v * sp, w
                k1v, k1w = _accel(m, d, r, b, axle, v, w, a, bb)
                k2x, k2y, k2p, k2v, k2w = _slopes(m, d, r, b, axle, a, bb, v, w, phi,
                                                  g, k1v, k1w, k1p)
                k3x, k3y, k3p, k3v, k3w = _slopes(m, d, r, b, axle, a, bb, v, w, phi,
                                                  g, k2v, k2w, k2p)
                k4x, k4y, k4p, k4v, k4w = _slopes(m, d, r, b, axle, a, bb, v, w, phi,
                                                  step, k3v, k3w, k3p)
                sx = step / 6.0
                x = _rk4(x, sx, k1x, k2x, k3x, k4x)
                y = _rk4(y, sx, k1y, k2y, k3y, k4y)
                phi = _rk4(phi, sx, k1p, k2p, k3p, k4p)
                v = _rk4(v, sx, k1v, k2v, k3v, k4v)
                w = _rk4(w, sx, k1w, k2w, k3w, k4w)
            st[0, i], st[1, i], st[2, i], st[3, i], st[4, i] = x, y, phi, v, w

    @_jit
    def _wheel_speeds(pp, st, cmd):  # type: ignore[no-untyped-def]
        # The unicycle's v and w follow the commanded wheel speeds at once.
        for i in range(st.shape[1]):
            r, b, a, bb = pp[8, i], pp[9, i], cmd[0, i], cmd[1, i]
            st[3, i], st[4, i] = r * (a + bb) / 2.0, r * (a - bb) / (2.0 * b)

    @_jit
    def _plant_kinematic(st, cmd, step, rk4):  # type: ignore[no-untyped-def]
        """One substep of the unicycle from the heading whose cos, sin are in cmd."""
        for i in range(st.shape[1]):
            x, y, phi, v, w = st[0, i], st[1, i], st[2, i], st[3, i], st[4, i]
            cp, sp = cmd[3, i], cmd[4, i]
            if not rk4:
                x, y, phi = x + step * v * cp, y + step * v * sp, phi + step * w
            else:
                s1, c1 = _sincos(phi + 0.5 * step * w)
                s2, c2 = _sincos(phi + step * w)
                x = x + step * v * (cp + 4.0 * c1 + c2) / 6.0
                y = y + step * v * (sp + 4.0 * s1 + s2) / 6.0
                phi = phi + step * w
            st[0, i], st[1, i], st[2, i] = x, y, phi

    @_jit
    def _block(  # type: ignore[no-untyped-def]
        params, ref, hold, speed, dt, k_plan, dynamic, rk4, substeps, start, out
    ):
        """The whole run of a block of variants in lockstep, stage by stage."""
        pp = np.ascontiguousarray(params.T)
        nb = pp.shape[1]
        der = np.empty((4, nb))
        st = np.empty((6, nb))
        for i in range(nb):
            rm, ri, rd, rr = pp[0, i], pp[1, i], pp[2, i], pp[3, i]
            der[0, i] = ri + rm * rd**2
            der[1, i] = pp[6, i] + pp[5, i] * pp[7, i] ** 2
            der[2, i] = 2.0 * pp[13, i] / (rm * rr)
            der[3, i] = pp[14, i] * rr
            ox = pp[17, i]
            st[0, i], st[1, i], st[2, i] = start[0] + ox, start[1] + pp[18, i], start[2] + pp[19, i]
            st[3, i], st[4, i] = start[3] + 0.0 * ox, start[4] + 0.0 * ox
            st[5, i] = (start[5] if dynamic else start[3]) + 0.0 * ox
        acc = np.zeros((18, nb))
        err = np.empty((3, nb))
        peak = np.zeros(nb)
        cmd = np.empty((5, nb))
        alt = np.empty((5, nb))
        v_min = pp[15]
        lo_v_min, hi_v_min = v_min.min(), v_min.max()
        n = ref.shape[0]
        step = dt / substeps
        for k in range(n):
            _errors(st, acc, err, ref[k, 0], ref[k, 4], k <= k_plan)
            if k == n - 1:
                break
            r = ref[k]
            _heading(st, cmd)
            # The hand-over to the low-speed law is the variant's own; in a block it is almost
            # always the same for all, and both laws run (then one is picked) only where not.
            all_low = hold[k] or speed[k] < lo_v_min
            some_low = hold[k] or speed[k] < hi_v_min
            if all_low:
                _low(pp, der, st, cmd, r, dynamic)
            else:
                if some_low:
                    alt[3], alt[4] = cmd[3], cmd[4]
                    _low(pp, der, st, alt, r, dynamic)
                if dynamic:
                    _flat_dynamic(pp, der, st, cmd, r, dt)
                else:
                    _flat_kinematic(pp, der, st, cmd, r, dt)
                if some_low:
                    for i in range(nb):
                        if speed[k] < v_min[i]:
                            cmd[0, i], cmd[1, i], cmd[2, i] = alt[0, i], alt[1, i], alt[2, i]
            for i in range(nb):
                peak[i] = _nanmax(peak[i], _nanmax(abs(cmd[0, i]), abs(cmd[1, i])))
            if not dynamic:
                _wheel_speeds(pp, st, cmd)
            for q in range(substeps):
                if q > 0:
                    _heading(st, cmd)  # the first substep starts from the controller's heading
                if dynamic:
                    _plant_dynamic(pp, der, st, cmd, step, rk4)
                else:
                    _plant_kinematic(st, cmd, step, rk4)
            st[5] = cmd[2]
        counts = (min(k_plan, n - 1) + 1, n)  # samples in [t0, tf], in the run
        for i in range(nb):
            for q in range(3):  # the run = [t0, tf] and after
                acc[3 + q, i] += acc[q, i]
                acc[9 + q, i] = _nanmax(acc[9 + q, i], acc[6 + q, i])
            for j in range(2):  # the plan's interval, then the run
                for q in range(3):
                    out[i, 9 * j + 3 * q] = math.sqrt(acc[3 * j + q, i] / counts[j])
                    out[i, 9 * j + 3 * q + 1] = acc[6 + 3 * j + q, i]
                    out[i, 9 * j + 3 * q + 2] = acc[12 + 3 * j + q, i]
            finite = True
            for q in range(5):
                out[i, 18 + q] = st[q, i]
                finite = finite and math.isfinite(st[q, i])
            out[i, 23] = peak[i]
            out[i, 24] = 1.0 if finite else 0.0

    BLOCK = 64  # variants in lockstep per thread

    @numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
    def _batch(params, ref, hold, speed, dt, k_plan, dynamic, rk4, substeps, start, out):  # type: ignore[no-untyped-def]
        n_blocks = (params.shape[0] + BLOCK - 1) // BLOCK
        for j in numba.prange(n_blocks):
            lo, hi = j * BLOCK, min((j + 1) * BLOCK, params.shape[0])
            _block(params[lo:hi], ref, hold, speed, dt, k_plan, dynamic, rk4, substeps, start,
                   out[lo:hi])


def run(
    params: NDArray[np.float64],
    ref: NDArray[np.float64],
    hold: NDArray[np.bool_],
    speed: NDArray[np.float64],
    dt: float,
    k_plan: int,
    dynamic: bool,
    rk4: bool,
    substeps: int,
    start: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Rows of COLUMNS for the variants ``params`` (rows of PARAMS)."""
    assert numba is not None
    out = np.empty((params.shape[0], len(COLUMNS)))
    _batch(
        np.ascontiguousarray(params, dtype=np.float64),
        np.ascontiguousarray(ref, dtype=np.float64),
        np.ascontiguousarray(hold, dtype=np.bool_),
        np.ascontiguousarray(speed, dtype=np.float64),
        float(dt),
        int(k_plan),
        bool(dynamic),
        bool(rk4),
        int(substeps),
        np.ascontiguousarray(start, dtype=np.float64),
        out,
    )
    return out
