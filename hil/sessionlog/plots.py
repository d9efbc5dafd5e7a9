"""Figures of a logged session (matplotlib, imported only when plotting)."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from ..outputs import OutputError, replacing
from ..plots import _pyplot
from .analysis import plan_interval, truth_times
from .session import FloatArray, Session

FIGURES = ("path", "states", "velocities", "odometry", "commands", "lateness")
"""Every figure a report may write: odometry only with the plant's log, lateness only for a
log with loop timing (an offline run has none)."""


def figure_paths(target: str, names: tuple[str, ...] = FIGURES) -> dict[str, str]:
    """``DIR/`` (or an existing directory) gives DIR/path.png...; anything else is a prefix:
    PREFIX-path.png..."""
    if target.endswith(os.sep) or os.path.isdir(target):
        return {n: os.path.join(target, f"{n}.png") for n in names}
    return {n: f"{target}-{n}.png" for n in names}


def make_folder(target: str) -> None:
    """``DIR/`` is made if its parent exists (a missing parent is refused by the check)."""
    if target.endswith(os.sep) and not os.path.isdir(target):
        parent = os.path.dirname(os.path.abspath(target.rstrip(os.sep)))
        if not os.path.isdir(parent):
            raise OutputError(f"--plot {target}: cannot write: folder {parent} does not exist")
        os.mkdir(target)


def _reference_body(ref: dict[str, FloatArray]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Heading, speed and yaw rate of the reference from its flat outputs."""
    x1, y1, x2, y2 = ref["x1"], ref["y1"], ref["x2"], ref["y2"]
    v = np.hypot(x1, y1)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(v > 1e-9, (x1 * y2 - y1 * x2) / np.maximum(v * v, 1e-18), 0.0)
    # At rest the heading is undefined: hold the last one the reference moved with.
    moving = v > 1e-6
    idx = np.maximum.accumulate(np.where(moving, np.arange(v.size), 0))
    phi = np.arctan2(y1, x1)
    phi = np.where(moving[idx], phi[idx], 0.0)
    return np.unwrap(phi), v, w


def plot_session(session: Session, truth: Session | None, target: str) -> list[str]:
    plt = _pyplot()
    paths = figure_paths(target)
    ref, st = session.reference, session.state
    tr = truth.truth if truth is not None else None
    tt = truth_times(session, truth) if truth is not None else None
    span = plan_interval(session)
    title = os.path.basename(session.status.path)
    written = []

    def save(fig: Any, name: str) -> None:
        fig.suptitle(f"{title}: {name}")
        with replacing(paths[name]) as tmp:
            fig.savefig(tmp, dpi=110)
        plt.close(fig)
        written.append(paths[name])

    marks = _event_marks(session)

    def mark(a: Any) -> None:
        if span is not None:
            a.axvline(span[1], color="grey", lw=0.6)
            a.annotate("tf", (span[1], 1.0), xycoords=("data", "axes fraction"),
                       xytext=(2, -10), textcoords="offset points", fontsize=8, color="grey")
        for t, color, text in marks:
            a.axvline(t, color=color, lw=0.7, ls=":")
            a.annotate(text, (t, 0.0), xycoords=("data", "axes fraction"), xytext=(2, 3),
                       textcoords="offset points", fontsize=7, color=color, rotation=90)
        a.set_xlabel("t [s]")
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=8)

    fig, a = plt.subplots(figsize=(7, 6), constrained_layout=True)
    if ref["t"].size:
        a.plot(ref["x"], ref["y"], "k--", label="plan")
    if st["t"].size:
        a.plot(st["x"], st["y"], "C0", label="estimate")
    if tr is not None and tr["t"].size:
        a.plot(tr["x"], tr["y"], "C3", lw=0.8, label="truth")
    a.set(xlabel="x [m]", ylabel="y [m]")
    a.axis("equal")
    if a.get_legend_handles_labels()[0]:
        a.legend()
    save(fig, "path")

    phi_r, v_r, w_r = _reference_body(ref) if ref["t"].size else (None, None, None)

    def against_plan(name: str, height: float, rows: list[tuple[str, str, Any]]) -> None:
        """A panel per (key, label, planned values): the plan, the estimate and the truth."""
        fig, ax = plt.subplots(len(rows), 1, figsize=(9, height), sharex=True,
                               constrained_layout=True)
        for a, (key, label, plan) in zip(ax, rows):
            if plan is not None and ref["t"].size:
                a.plot(ref["t"], plan, "k--", label="plan")
            if st["t"].size:
                a.plot(st["t"], st[key], "C0", label="estimate")
            if tr is not None and tt is not None and tr["t"].size:
                a.plot(tt, tr[key], "C3", lw=0.8, label="truth")
            a.set_ylabel(label)
            mark(a)
        save(fig, name)

    against_plan("states", 9, [("x", "x [m]", ref.get("x")), ("y", "y [m]", ref.get("y")),
                               ("phi", "phi [rad]", phi_r)])
    against_plan("velocities", 6, [("v", "v [m/s]", v_r), ("w", "w [rad/s]", w_r)])

    if tr is not None and tt is not None and tr["t"].size and st["t"].size:
        # Odometry error: the estimate minus the truth at the estimate's times.
        fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
        order = np.argsort(tt)
        for a, key, label in ((ax[0], "x", "x [m]"), (ax[1], "y", "y [m]"),
                              (ax[2], "phi", "phi [rad]")):
            truth_at = np.interp(st["t"], tt[order], tr[key][order])
            a.plot(st["t"], st[key] - truth_at, "C0", label="estimate - truth")
            a.axhline(0.0, color="k", lw=0.5)
            a.set_ylabel(label)
            mark(a)
        save(fig, "odometry")

    cmd = session.command
    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True, constrained_layout=True)
    if cmd["t"].size:
        ff = _feed_forward(session.config, cmd["t"])
        if ff is not None:
            ax[0].plot(cmd["t"], ff[0], "--", color="C0", lw=0.9, label="right feed-forward")
            ax[0].plot(cmd["t"], ff[1], "--", color="C1", lw=0.9, label="left feed-forward")
        ax[0].plot(cmd["t"], cmd["right"], "C0", label="right")
        ax[0].plot(cmd["t"], cmd["left"], "C1", label="left")
        ax[1].plot(cmd["t"], cmd["motor_right"], "C0", label="right motor")
        ax[1].plot(cmd["t"], cmd["motor_left"], "C1", label="left motor")
    ax[0].set_ylabel(f"wheel command [{session.command_unit or '?'}]")
    ax[1].set_ylabel(f"motor command [{session.motor_unit or '?'}]")
    for a in ax:
        mark(a)
    save(fig, "commands")

    loop = session.loop
    ok = np.isfinite(loop["lateness"]) if loop["t"].size else np.zeros(0, bool)
    if ok.any():  # an offline run has no loop timing: no empty figure
        lt, lat = loop["t"][ok], loop["lateness"][ok] * 1e6
        p50, p99 = (float(np.percentile(lat, q)) for q in (50, 99))
        period = session.config.get("control", {}).get("period")
        fig, ax = plt.subplots(2, 1, figsize=(9, 7), constrained_layout=True)
        a = ax[0]
        a.plot(lt, lat, ".", ms=2, color="C0", label="lateness")
        if isinstance(period, int | float):
            a.axhline(period * 1e6, color="C3", lw=0.8, label=f"period {period * 1e3:g} ms")
        for q, value, style in ((50, p50, "--"), (99, p99, ":")):
            a.axhline(value, color="k", ls=style, lw=0.8, label=f"p{q} {value:.0f} us")
        a.set(ylabel="lateness [us]", title=f"lateness: p50 {p50:.0f} us, p99 {p99:.0f} us, "
              f"max {lat.max():.0f} us over {lat.size} cycles")
        mark(a)
        a = ax[1]
        a.hist(lat, bins=min(100, max(10, lat.size // 20)), color="C0")
        a.set_yscale("log")
        for q, value, style in ((50, p50, "--"), (99, p99, ":")):
            a.axvline(value, color="k", ls=style, lw=0.8, label=f"p{q}")
        a.set(xlabel="lateness [us]", ylabel="cycles")
        a.legend(fontsize=8)
        save(fig, "lateness")
    return written


def _event_marks(session: Session) -> list[tuple[float, str, str]]:
    """Events worth a line on every time axis: arming, faults, stops."""
    keys = ("armed", "disarmed", "stop", "fault", "interrupted", "re-armed")
    out: list[tuple[float, str, str]] = []
    for e in sorted(session.events, key=lambda e: (e.t, -e.level)):
        text = e.text.lower()
        if e.level >= 3 or any(k in text for k in keys):
            if out and e.t - out[-1][0] < 0.05:
                continue  # one label per instant: the first (most severe) event's
            color = "C3" if e.level >= 4 else "C1" if e.level == 3 else "grey"
            out.append((e.t, color, e.text[:40]))
    return out[:20]


def _feed_forward(config: dict[str, Any], t: FloatArray) -> tuple[Any, Any] | None:
    """The plan's own wheel commands (torques or speeds, by the logged controller) at ``t``,
    from the log's configuration; None if it does not describe a plan."""
    try:
        from ..core.setup import Setup

        setup = Setup.from_config(config)
        body = setup.plan.body(t, float(np.min(setup.v_min)))
        if setup.model == "dynamic":
            from ..core.model import torques_for

            return torques_for(setup.model_params, body.v, body.w, body.eta, body.gamma2)
        from ..core.model import wheel_speeds

        return wheel_speeds(setup.model_params, body.v, body.w)
    except Exception:  # an older or partial configuration: the commands alone
        return None
