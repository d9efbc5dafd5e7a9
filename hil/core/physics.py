"""The simulated plant's truth: the robot's dynamics with its wheels, and a driver's speed loop.

:class:`Truth` advances the dynamic model (SPEC.md section 1, :func:`hil.core.model.step_dynamic`)
by a fixed step with the wheel torques held, and integrates the wheel angles the encoders
report (no slip: the wheels turn as the body moves). With a drivetrain configured
(``plant.friction``, ``plant.motor``, ``plant.traction``: :mod:`hil.core.drivetrain`) the step
goes through its motors, friction and traction instead, and the wheels may slip. :class:`SpeedLoop`
is what a driver in velocity mode does with a speed setpoint: a PI on the measured speed
producing a limited torque, so a kinematic controller drives the same dynamics as a dynamic one.
"""

from __future__ import annotations

import math

from .drivetrain import Body, Drivetrain
from .model import RobotParams, State, step_dynamic, wheel_speeds


class Truth:
    """Robot state (x, y, phi, v, w) and wheel angles (right, left) [rad], stepped by
    ``physics_step`` [s]."""

    def __init__(
        self,
        params: RobotParams,
        state: State,
        physics_step: float,
        integrator: str = "rk4",
        drivetrain: Drivetrain | None = None,
    ) -> None:
        if not physics_step > 0:
            raise ValueError(f"step must be positive, got {physics_step}")
        self.params = params
        self.physics_step = physics_step
        self.integrator = integrator
        self.state: tuple[float, float, float, float, float] = tuple(  # type: ignore[assignment]
            float(s) for s in state
        )
        self.angle_right = 0.0
        self.angle_left = 0.0
        self.time = 0.0  # integrated time [s]
        self.body = (
            Body(params, drivetrain, state, integrator)
            if drivetrain is not None and drivetrain.on
            else None
        )
        self.applied = (0.0, 0.0)  # wheel torques the motors produced in the last step [N m]

    def wheel_speeds(self) -> tuple[float, float]:
        """(right, left) wheel speeds [rad/s] of the current state (a slipping wheel's own)."""
        if self.body is not None:
            return self.body.spin[0], self.body.spin[1]
        _, _, _, v, w = self.state
        wr, wl = wheel_speeds(self.params, v, w)
        return float(wr), float(wl)

    def step(self, torque_right: float, torque_left: float) -> None:
        """One step with the wheel torques [N m] held; non-finite torques count as zero."""
        tr = torque_right if math.isfinite(torque_right) else 0.0
        tl = torque_left if math.isfinite(torque_left) else 0.0
        if self.body is not None:
            body = self.body
            body.params = self.params  # a fault may change the truth's parameters
            body.state = self.state
            body.step(tr, tl, self.physics_step)
            self.state = body.state
            self.angle_right, self.angle_left = body.angle
            self.applied = body.applied
            self.time += self.physics_step
            return
        self.applied = (tr, tl)
        wr0, wl0 = self.wheel_speeds()
        self.state = step_dynamic(self.params, self.state, tr, tl, self.physics_step,
                                  self.integrator, 1)
        wr1, wl1 = self.wheel_speeds()
        # Trapezoid: exact for the wheel speeds' linear change over one short step.
        self.angle_right += 0.5 * self.physics_step * (wr0 + wr1)
        self.angle_left += 0.5 * self.physics_step * (wl0 + wl1)
        self.time += self.physics_step


class SpeedLoop:
    """A driver's velocity controller in motor units: torque = kp e + ki integral(e), limited.

    The integrator is clamped to the torque limit (anti-windup) and cleared by :meth:`reset`
    whenever the driver is not in velocity control, as a driver's is on entering closed loop.
    """

    def __init__(self, kp: float, ki: float, torque_limit: float) -> None:
        self.kp, self.ki, self.limit = kp, ki, torque_limit
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def torque(self, setpoint: float, speed: float, dt: float) -> float:
        e = setpoint - speed
        if not math.isfinite(e):
            return 0.0
        lim = self.limit
        i = self.integral + self.ki * e * dt
        self.integral = lim if i > lim else -lim if i < -lim else i
        t = self.kp * e + self.integral
        return lim if t > lim else -lim if t < -lim else t
