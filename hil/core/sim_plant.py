"""The realistic plant in the offline loop: what ``hil sim`` steps when ``plant.*`` configures a
drivetrain (:mod:`hil.core.drivetrain`), and what its controller then sees.

Per control period: the commands are held over ``plant.substeps`` steps of the body with its
motors, friction and traction (a kinematic controller's wheel speeds through the drivers' speed
loop, as on a bus); then the encoders are read. When they measure the wheels rather than the
body (slip, counts, noise) the controller gets odometry from them, as ``hil drive`` does, and
the truth drifts away from what it believes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from .drivetrain import Body, Drivetrain, Encoder
from .model import RobotParams, State
from .odometry import Odometry
from .physics import SpeedLoop


class SimPlant:
    def __init__(
        self,
        cfg: Mapping[str, Any],
        params: RobotParams,
        drivetrain: Drivetrain,
        state: State,
        model: str,
        dt: float,
    ) -> None:
        plant = cfg["plant"]
        self.body = Body(params, drivetrain, state, plant["integrator"])
        self.drivetrain = drivetrain
        self.model = model
        self.dt = dt
        self.substeps = int(plant["substeps"])
        self.loops = [
            SpeedLoop(plant["velocity_gain"], plant["velocity_integrator_gain"],
                      plant["torque_limit"])
            for _ in range(2)
        ]
        self.encoders = (
            [Encoder(drivetrain.encoder, i) for i in range(2)] if drivetrain.encoder.on else None
        )
        robot = cfg["robot"]
        self.odometry: Odometry | None = None
        if drivetrain.measures_wheels:
            self.odometry = Odometry(robot["wheel_radius"], robot["half_track"])
            self.odometry.reset(*self.body.state[:3])
        self.measured = self._read()

    @property
    def truth(self) -> State:
        return self.body.state

    def feedback(self) -> State:
        """The state the controller sees: the truth, or odometry from the encoders."""
        if self.odometry is None:
            return self.body.state
        return self.odometry.state

    def step(self, right: float, left: float) -> None:
        """One control period with the wheel commands held."""
        substep = self.dt / self.substeps
        body = self.body
        for _ in range(self.substeps):
            if self.model == "kinematic":
                speeds = self.measured[2:] if self.encoders is not None else body.spin
                tr = self.loops[0].torque(right, speeds[0], substep)
                tl = self.loops[1].torque(left, speeds[1], substep)
            else:
                tr, tl = right, left
            body.step(tr, tl, substep)
        self.measured = self._read()

    def _read(self) -> tuple[float, float, float, float]:
        """Encoder readings at the wheel (angle right, left, speed right, left); the odometry
        moves on with them."""
        body, g = self.body, self.drivetrain.gear
        angles, speeds = list(body.angle), list(body.spin)
        if self.encoders is not None:
            prev = getattr(self, "_motor_angles", [g[i] * angles[i] for i in range(2)])
            now = [g[i] * angles[i] for i in range(2)]
            for i, enc in enumerate(self.encoders):
                ang, spd = enc.measure(prev[i], now[i], self.dt, g[i] * speeds[i])
                angles[i], speeds[i] = ang / g[i], spd / g[i]
            self._motor_angles = now
        if self.odometry is not None:
            self.odometry.update(angles[0], angles[1], speeds[0], speeds[1])
        out = (angles[0], angles[1], speeds[0], speeds[1])
        return out if all(math.isfinite(x) for x in out) else (0.0, 0.0, 0.0, 0.0)
