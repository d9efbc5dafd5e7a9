"""Nothing non-finite or beyond the limits ever reaches a motor: properties over arbitrary
feedback sequences (hypothesis).

A sequence is several control cycles of wheel feedback (angles, speeds, the feedback's age),
finite or not, extremes included (1e308, -0.0, the smallest subnormal, NaN, +-inf), fed through
the odometry into :class:`hil.core.control.Controller` as the drive does, on the plan's grid from an
arbitrary cycle. Every command the controller returns is finite and within its limit, and the
frames the driver hosts of every shipped robot file (ODrive, CiA 402, DBC) build from it (and
from arbitrary values) decode, through each kind's own decoder, to finite motor commands within
the hosts' own clamps.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.base import DriverHost
from drivers.cia402 import Cia402Host
from drivers.registry import Command, HostLimits, Wheel
from hil import config
from hil.bridge.wheels import configured_wheels, host_limits, make_host
from hil.core.odometry import Odometry
from hil.core.setup import Setup, astuple_flat
from hil.core.xp import SCALAR

EXTREMES = [1e308, -1e308, -0.0, 0.0, 5e-324, -5e-324, math.nan, math.inf, -math.inf, 1e-12,
            3.4e38, -3.5e38, 1e19]
values = st.one_of(
    st.sampled_from(EXTREMES),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-100.0, 100.0),
)
cycle = st.tuples(values, values, values, values, st.one_of(st.just(0.0), values))
sequences = st.lists(cycle, min_size=1, max_size=12)


@cache
def _setup(model: str) -> tuple[Setup, list[tuple[float, ...]]]:
    cfg = config.load("case2", overrides=[f"control.model={model}"])
    setup = Setup.from_config(cfg)
    times = setup.times()
    ref = np.vstack(astuple_flat(setup.plan.sample(times)))
    return setup, [tuple(r) for r in ref.T.tolist()]


ROBOTS = ("config/robot.yaml", "config/robot-cia402.yaml", "config/robot-dbc.yaml")
_TURN = 2.0 * math.pi


@cache
def _hosts(robot: str, mode: str) -> list[tuple[Wheel, DriverHost, HostLimits]]:
    """(right, left): each wheel with its armed host and the motor-side limits it clamps to."""
    cfg = config.load("rest", robot)
    out = []
    for w in configured_wheels(cfg):
        host = make_host(w, cfg)
        host.arm_frames(mode)
        if isinstance(host, Cia402Host):
            host._phase = "armed"  # as after its bring-up: commands go out
        out.append((w, host, host_limits(w, cfg)))
    return out


def _decoded(wheel: Wheel, host: DriverHost, value: float, mode: str) -> Command:
    """The command the host's frame for ``value`` carries, decoded by the wheel's kind (the
    replay's and the soak's decoder): motor side, SI."""
    (frame,) = host.command_frames(value)
    command = wheel.kind.decode_command([wheel], frame.arbitration_id, bytes(frame.data))
    assert command is not None and command.node == wheel.node_id and command.what == mode
    return command


def _check_host(wheel: Wheel, host: DriverHost, limits: HostLimits, value: float,
                mode: str) -> None:
    command = _decoded(wheel, host, value, mode)
    for _what, v in command.values():
        assert math.isfinite(v)
    limit = limits.torque_nm if mode == "torque" else limits.turns_per_s * _TURN
    # f32 rounding of the clamp, or one step of an integer on the wire
    assert abs(command.value) <= limit * (1 + 1e-6) + command.resolution


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    model=st.sampled_from(["dynamic", "kinematic"]),
    start=st.integers(min_value=0, max_value=10**9),
    seq=sequences,
)
def test_commands_from_any_feedback_are_finite_and_within_limits(
    model: str, start: int, seq: list[tuple[float, float, float, float, float]]
) -> None:
    setup, rows = _setup(model)
    ctrl = setup.controller(SCALAR)
    lim = setup.limits
    limit = float(lim.wheel_torque if model == "dynamic" else lim.wheel_speed)
    p = setup.model_params
    odo = Odometry(float(p.wheel_radius), float(p.half_track))
    s = setup.plan.start
    odo.reset(s.x, s.y, s.phi)
    mode = "torque" if model == "dynamic" else "velocity"
    robots = [_hosts(robot, mode) for robot in ROBOTS]
    j0 = start % len(rows)
    for k, (ar, al, sr, sl, age) in enumerate(seq):
        odo.update(ar, al, sr, sl)
        state = odo.predict(age if 0.0 < age < 0.02 else 0.0)
        j = min(j0 + k, len(rows) - 1)
        a, b = ctrl.command(setup.plan.t0 + j * setup.dt, state, rows[j])
        for c in (a, b):
            assert isinstance(c, float) and math.isfinite(c), (state, c)
            assert abs(c) <= limit, (state, c)
        for hosts in robots:
            for (wheel, host, limits), c in zip(hosts, (a, b)):
                _check_host(wheel, host, limits, c, mode)


@settings(max_examples=300, deadline=None)
@given(mode=st.sampled_from(["torque", "velocity"]), value=values)
def test_hosts_encode_any_value_finite_and_clamped(mode: str, value: float) -> None:
    for robot in ROBOTS:
        for wheel, host, limits in _hosts(robot, mode):
            _check_host(wheel, host, limits, value, mode)
            if not math.isfinite(value):
                assert _decoded(wheel, host, value, mode).value == 0.0
