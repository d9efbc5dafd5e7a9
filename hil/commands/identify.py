"""``hil identify LOG.mcap``: the robot's model (mass, inertia, CM offset, friction) from a log.

Reads the wheel torque commands (``/command``) and the wheel speeds the controller measured
(``/state/estimate``: the drivers' speed feedback through the inverse kinematics) of a
``hil drive``, ``hil demo`` or ``hil sim`` log and fits the model's equations of motion
(:mod:`hil.core.identify`, docs/identify.md). No truth is needed. ``--write ROBOT.yaml`` sets the
file's ``robot.*`` keys in place, comments kept, after printing the change as a diff.
"""

from __future__ import annotations

import argparse
import difflib
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from .. import config, schema, yamlfile
from ..core.identify import Identified, Unobservable, driver_limited, identify
from ..errors import UsageError
from ..sessionlog import load
from ..yaml_edit import YamlEditError, set_values
from .common import emit_json, info


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG.mcap",
                   help="session log of a dynamic-controller run (hil drive/demo/sim --log)")
    p.add_argument("--config", metavar="ROBOT.yaml",
                   help="robot file giving robot.wheel_radius and robot.half_track "
                   "(default: the log's own configuration)")
    p.add_argument("--write", metavar="ROBOT.yaml",
                   help="update the file's robot.mass, robot.inertia, robot.cm_offset and "
                   "robot.friction.* in place (a diff is printed first)")
    p.add_argument("--window", type=int, default=20, metavar="N",
                   help="control periods in each half of a regression block (default 20)")
    p.add_argument("--min-wheel-speed", type=float, default=0.2, metavar="RAD/S",
                   help="leave out blocks where a wheel turns slower (stiction; default 0.2)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def _geometry(args: argparse.Namespace, logged: dict[str, Any]) -> tuple[float, float, str]:
    """(wheel radius, half track, where they came from)."""
    if args.config is not None:
        robot = _robot_section(Path(args.config))
        source = args.config
    else:
        found = logged.get("robot")
        source = f"{args.log} (its configuration)"
        if not isinstance(found, dict):
            raise UsageError(f"{args.log}: no configuration in the log: give --config ROBOT.yaml "
                             "for robot.wheel_radius and robot.half_track")
        robot = found
    try:
        r, b = float(robot["wheel_radius"]), float(robot["half_track"])
    except (KeyError, TypeError, ValueError):
        raise UsageError(f"{source}: robot.wheel_radius and robot.half_track are needed") from None
    if not (r > 0 and b > 0 and np.isfinite(r) and np.isfinite(b)):
        raise UsageError(f"{source}: robot.wheel_radius and robot.half_track must be positive")
    return r, b, source


def _robot_section(path: Path) -> dict[str, Any]:
    data = schema.load_yaml(path)  # one-line errors for missing, unreadable, bad YAML
    robot = data.get("robot")
    if not isinstance(robot, dict):
        raise UsageError(f"{path}: robot: missing (a robot file has a robot: section)")
    return robot


def run(args: argparse.Namespace) -> int:
    if args.window < 2:
        raise UsageError(f"--window {args.window}: must be at least 2")
    if not args.min_wheel_speed >= 0:
        raise UsageError(f"--min-wheel-speed {args.min_wheel_speed}: must be >= 0")
    target = Path(args.write) if args.write is not None else None
    if target is not None:
        _check_target(target, Path(args.log), args)
    session = load(args.log)
    if not session.status.complete:
        info(session.status.describe())
    if session.command_unit and session.command_unit != "N m":
        raise UsageError(
            f"{args.log}: its commands are wheel speeds ({session.command_unit}, the kinematic "
            "controller): identification needs wheel torques; drive with --model dynamic"
        )
    cmd, st = session.command, session.state
    if cmd.get("t") is None or cmd["t"].size < 3 or st["t"].size < 3:
        raise UsageError(f"{args.log}: no /command and /state/estimate records to identify from")
    r, b, source = _geometry(args, session.config)
    t, w_r, w_l, tau_r, tau_l, pose = _aligned(cmd, st, r, b, args.log)
    t = _actual_times(t, session.loop)
    limited = _limited(session.config, tau_r, tau_l, w_r, w_l)
    try:
        result = identify(t, tau_r, tau_l, w_r, w_l, *pose, r, b, window=args.window,
                          min_wheel_speed=args.min_wheel_speed, limited=limited)
    except Unobservable as e:
        raise UsageError(f"{args.log}: {e}") from None
    info(_text(result, args.log, r, b, source))
    wrote = None
    if target is not None:
        wrote = _write(target, result, r, b)
    if args.json:
        emit_json({
            "log": args.log,
            "geometry": {"wheel_radius": r, "half_track": b, "source": source},
            **result.as_dict(),
            "robot": result.robot_values(),
            "written": wrote,
        })
    return 0


def _aligned(cmd: dict[str, Any], st: dict[str, Any], r: float, b: float,
             log: str) -> tuple[Any, Any, Any, Any, Any, tuple[Any, Any, Any]]:
    """Commands and the state they were computed from, matched by run time."""
    ts, tc = st["t"], cmd["t"]
    keep_s = np.isfinite(ts)
    keep_c = np.isfinite(tc)
    ts, v, w = ts[keep_s], st["v"][keep_s], st["w"][keep_s]
    x, y, phi = st["x"][keep_s], st["y"][keep_s], st["phi"][keep_s]
    tc, right, left = tc[keep_c], cmd["right"][keep_c], cmd["left"][keep_c]
    # Each cycle logs its state and its command with the same run time.
    common, i_s, i_c = np.intersect1d(np.round(ts, 9), np.round(tc, 9), return_indices=True)
    if common.size < 3:
        raise UsageError(f"{log}: /command and /state/estimate share no cycles")
    v, w = v[i_s], w[i_s]
    pose = (x[i_s], y[i_s], phi[i_s])
    return common, (v + b * w) / r, (v - b * w) / r, right[i_c], left[i_c], pose


def _limited(logged: dict[str, Any], tau_r: Any, tau_l: Any, w_r: Any, w_l: Any) -> Any:
    """The cycles whose torque the drivers may have cut, by the driver settings of the log's
    configuration (``plant.speed_limit``, ``plant.velocity_gain``, ``plant.torque_limit``, at
    the wheel: what the drivers run with); None when the log does not say."""
    plant = logged.get("plant") if isinstance(logged, dict) else None
    if not isinstance(plant, dict):
        return None
    try:
        speed, gain = float(plant["speed_limit"]), float(plant["velocity_gain"])
        torque = float(plant.get("torque_limit") or np.inf)
    except (KeyError, TypeError, ValueError):
        return None
    return driver_limited(tau_r, w_r, speed, gain, torque) | driver_limited(tau_l, w_l, speed,
                                                                            gain, torque)


def _actual_times(t: Any, loop: dict[str, Any]) -> Any:
    """The cycles' run times moved by their lateness (``/loop``, a bus log): when the state was
    read and the command sent. An offline log has no loop timing: its times are exact."""
    lt, late = loop.get("t"), loop.get("lateness")
    if lt is None or late is None or lt.size == 0:
        return t
    keep = np.isfinite(lt) & np.isfinite(late)
    _, i_t, i_l = np.intersect1d(np.round(t, 9), np.round(lt[keep], 9), return_indices=True)
    out = np.array(t, dtype=np.float64)
    out[i_t] += late[keep][i_l]
    return out


def _text(result: Identified, log: str, r: float, b: float, source: str) -> str:
    p = result.params
    lines = [f"{log}: {result.fit['blocks']} blocks of {result.fit['block_s'] * 1e3:.0f} ms, "
             f"command-to-torque delay {result.fit['delay_s'] * 1e3:.1f} ms; "
             + (f"{result.fit['limited_cycles']} cycles the drivers may have limited left "
                "out; " if result.fit["limited_cycles"] else "") +
             f"r = {r:g} m, b = {b:g} m from {source}",
             f"{'':26}{'estimate':>12}{'95 % interval':>28}"]
    for key, label, unit in (
        ("mass", "robot.mass", "kg"),
        ("inertia", "robot.inertia", "kg m^2"),
        ("cm_offset", "robot.cm_offset", "m"),
        ("coulomb", "robot.friction.coulomb", "N m"),
        ("viscous", "robot.friction.viscous", "N m s/rad"),
    ):
        e = p[key]
        lines.append(f"{label:26}{e.value:12.5g}   [{e.low:11.5g}, {e.high:11.5g}] {unit}")
    r2 = result.fit["r2"]
    rms = result.fit["rms_residual"]
    lines.append(f"fit: R^2 {r2['v']:.4f} (changes of v), {r2['w']:.4f} (changes of w); "
                 f"residual RMS {rms['v']:.3g} m/s, {rms['w']:.3g} rad/s per block")
    return "\n".join(lines)


def _check_target(target: Path, log: Path, args: argparse.Namespace) -> None:
    """Refuse a --write that could destroy or contradict an input."""
    if target.exists() and log.exists() and os.path.samefile(target, log):
        raise UsageError(f"--write {target}: is the log being read")
    if not target.exists():
        raise UsageError(f"--write {target}: no such file (it updates an existing robot file)")
    if not target.is_file():
        raise UsageError(f"--write {target}: not a regular file")
    if args.config is not None and Path(args.config).exists() and not os.path.samefile(
        args.config, target
    ):
        # r and b from one file, the estimates written to another: they must agree.
        other = _robot_section(Path(args.config))
        mine = _robot_section(target)
        for key in ("wheel_radius", "half_track"):
            if other.get(key) != mine.get(key):
                raise UsageError(
                    f"--write {target}: robot.{key} is {mine.get(key)} there but "
                    f"{other.get(key)} in --config {args.config}: the estimates hold for the "
                    "geometry they were fitted with"
                )


def _write(target: Path, result: Identified, r: float, b: float) -> str:
    text = target.read_text()
    robot = _robot_section(target)
    for key, value in (("wheel_radius", r), ("half_track", b)):
        mine = robot.get(key)
        if not isinstance(mine, int | float) or abs(float(mine) - value) > 1e-12 * value:
            raise UsageError(
                f"--write {target}: robot.{key} is {mine} there but the log was fitted with "
                f"{value:g}: the estimates hold for that geometry only"
            )
    values: dict[str, object] = {
        k: float(f"{v:.6g}") for k, v in result.robot_values().items()
    }
    try:
        new = set_values(text, values)
    except YamlEditError as e:
        raise UsageError(f"--write {target}: {e}") from None
    # The edited file must still be a valid robot file before it replaces the old one.
    _validate_text(new, target)
    diff = "".join(difflib.unified_diff(text.splitlines(True), new.splitlines(True),
                                        f"{target} (before)", f"{target} (after)"))
    sys.stderr.write(diff if diff else f"{target}: already holds these values\n")
    if new == text:
        return str(target)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(new)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, target.stat().st_mode & 0o7777)
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    info(f"{target}: robot.mass, robot.inertia, robot.cm_offset, robot.friction.* updated")
    return str(target)


def _validate_text(text: str, target: Path) -> None:
    try:
        data = yamlfile.loads(text)
    except yamlfile.YamlError as e:
        raise UsageError(f"--write {target}: the edit would not be valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise UsageError(f"--write {target}: the edit would not leave a mapping")
    data.pop("faults", None)
    try:
        schema.validate_tree(data, config.ROBOT_SPEC, lambda _k: f"--write {target}")
    except config.ConfigError as e:
        raise UsageError(f"the edited file would be refused: {e}") from None
