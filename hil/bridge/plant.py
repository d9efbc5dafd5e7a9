"""The simulated plant as a machine of frames in and frames out: emulated drivers on the robot.

Every configured wheel gets an emulated driver (:func:`~hil.bridge.wheels.make_device`); the
robot's truth (:class:`~hil.core.physics.Truth`) moves under the torques the drivers apply.
Nothing here touches a bus or reads a clock: :meth:`Plant.handle` takes a received frame and
:meth:`Plant.advance` the current time, and both return the frames to send.

Start: the truth is the case's start state (plan start + initial_offset, moving at the plan's
start speed), *held* there until every driver is in closed loop and one of them applies a
non-zero command: as if the robot were carried in at the plan's initial speed and let go when
the controller takes over, which is the offline simulation's start. A plan that starts at rest
is unaffected. With the drivers idle (disarmed, tripped), the wheels get no torque and the
robot coasts.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import can

from drivers.base import DriverDevice

from ..core.drivetrain import Encoder
from ..core.drivetrain import from_config as drivetrain_from_config
from ..core.physics import SpeedLoop, Truth
from ..core.setup import Setup
from .wheels import Wheel, configured_wheels, make_device, speed_loop_gains


@dataclass
class EmulatedWheel:
    wheel: Wheel
    device: DriverDevice
    loop: SpeedLoop
    armed: bool = False
    watchdog_trips: int = 0
    torque: float = 0.0  # motor N m applied in the last step
    encoder: Encoder | None = None  # plant.encoder: counts and the driver's speed estimate
    motor_angle: float = 0.0  # [rad] at the last encoder sample


@dataclass
class PlantEvent:
    """Something the plant's operator should hear about (a driver armed, disarmed, tripped)."""

    time: float
    text: str


@dataclass
class Plant:
    wheels: list[EmulatedWheel]  # (right, left)
    truth: Truth
    max_catch_up: float = 0.05  # [s] of physics integrated after a stall; the rest is dropped
    held: bool = True
    frames_in: int = 0
    frames_out: int = 0
    steps: int = 0
    dropped_s: float = 0.0
    events: list[PlantEvent] = field(default_factory=list)
    # The truth when the last armed driver went idle: where the bridge let go of the robot
    # (which, disarmed and without friction, may roll on until the plant stops).
    released: tuple[float, tuple[float, ...]] | None = None
    _physics_time: float | None = None  # on the caller's time base
    _held_speeds: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> Plant:
        setup = Setup.from_config(cfg)
        drivetrain = drivetrain_from_config(cfg)
        truth = Truth(setup.plant_params, setup.initial_state(), setup.dt / setup.substeps,
                      setup.integrator, drivetrain)
        wheels = []
        for i, w in enumerate(configured_wheels(cfg)):
            gains = speed_loop_gains(w, cfg["plant"])
            wheels.append(
                EmulatedWheel(
                    w,
                    make_device(w, cfg),
                    SpeedLoop(gains.kp, gains.ki, gains.torque_limit),
                    encoder=Encoder(drivetrain.encoder, i) if drivetrain.encoder.on else None,
                )
            )
        plant = cls(wheels, truth)
        plant._held_speeds = truth.wheel_speeds()
        plant._sync_encoders()
        return plant

    @property
    def physics_step(self) -> float:
        """The truth's integration step [s]: the control period over ``plant.substeps``."""
        return self.truth.physics_step

    @property
    def clock(self) -> float | None:
        """Where the physics is, on the caller's time base (None before the first advance):
        the time of :attr:`truth`'s state."""
        return self._physics_time

    def handle(self, msg: can.Message, now: float) -> list[can.Message]:
        self.frames_in += 1
        out: list[can.Message] = []
        for emulated in self.wheels:
            out.extend(emulated.device.handle(msg, now))
        self.frames_out += len(out)
        return out

    def advance(self, now: float) -> list[can.Message]:
        """Integrate the physics up to ``now`` in steps of :attr:`physics_step`, running the
        drivers' timers after each step."""
        if self._physics_time is None:
            self._physics_time = now
        lag = now - self._physics_time
        if lag > self.max_catch_up:
            # A stall (suspended process, overloaded machine): do not integrate a burst.
            self.dropped_s += lag - self.max_catch_up
            self._physics_time = now - self.max_catch_up
        step = self.physics_step
        out: list[can.Message] = []
        while self._physics_time + step <= now:
            self._step()
            self._physics_time += step
            # The drivers' timers run on the physics grid, every step: cyclic messages then
            # keep their rate exactly instead of losing the wake-up latency every period.
            t = self._physics_time
            for emulated in self.wheels:
                out.extend(emulated.device.tick(t))
                self._watch(emulated, t)
        self.frames_out += len(out)
        return out

    def _step(self) -> None:
        commands = [emulated.device.motor_command() for emulated in self.wheels]
        if self.held:
            if all(k != "idle" for k, _ in commands) and any(v != 0.0 for _, v in commands):
                self.held = False
            else:
                for emulated in self.wheels:
                    emulated.loop.reset()
                    emulated.torque = 0.0
                self._sync_encoders()
                return
        torques = []
        for emulated, (kind, value), speed in zip(self.wheels, commands, self.truth.wheel_speeds()):
            if kind == "velocity":
                measured = emulated.wheel.mount.motor_turns_per_s(speed)
                motor = emulated.loop.torque(value, measured, self.physics_step)
            else:
                emulated.loop.reset()
                motor = value if kind == "torque" else 0.0
            emulated.torque = motor if math.isfinite(motor) else 0.0
            torques.append(emulated.wheel.mount.wheel_torque(emulated.torque))
        self.truth.step(torques[0], torques[1])
        if self.truth.body is not None:  # the motors' own limits and lag: what they produced
            for emulated, applied in zip(self.wheels, self.truth.applied):
                emulated.torque = emulated.wheel.mount.motor_torque(applied)
        self.steps += 1
        self._sync_encoders()

    def _sync_encoders(self) -> None:
        t = self.truth
        speeds = self._held_speeds if self.held else t.wheel_speeds()
        for emulated, angle, speed in zip(self.wheels, (t.angle_right, t.angle_left), speeds):
            m = emulated.wheel.mount
            # turns = direction * angle * gear / (2 pi): the same map as speeds.
            turns, turns_per_s = m.motor_turns_per_s(angle), m.motor_turns_per_s(speed)
            if emulated.encoder is not None:
                turn = 2.0 * math.pi
                motor_angle = turns * turn
                if self.held:  # carried in: the estimator starts from the release
                    emulated.encoder.pos = None
                    measured, rate = emulated.encoder.quantise(motor_angle), turns_per_s * turn
                else:
                    measured, rate = emulated.encoder.measure(
                        emulated.motor_angle, motor_angle, self.physics_step, turns_per_s * turn
                    )
                emulated.motor_angle = motor_angle
                turns, turns_per_s = measured / turn, rate / turn
            emulated.device.set_motor_state(turns, turns_per_s, emulated.torque)

    def _watch(self, emulated: EmulatedWheel, now: float) -> None:
        armed = emulated.device.active()
        if armed == emulated.armed:
            return
        emulated.armed = armed
        label = emulated.wheel.label
        if not armed and not any(w.armed for w in self.wheels):
            self.released = (now, tuple(self.truth.state))
        if armed:
            self.events.append(PlantEvent(now, f"{label}: closed loop"))
        elif emulated.device.watchdog_expired():
            emulated.watchdog_trips += 1
            self.events.append(PlantEvent(now, f"{label}: {emulated.device.watchdog_text()}"))
        else:
            self.events.append(PlantEvent(now, f"{label}: idle"))

    def summary(self) -> dict[str, Any]:
        x, y, phi, v, w = self.truth.state
        return {
            "truth": {"x": x, "y": y, "phi": phi, "v": v, "w": w},
            "truth_at_release": None if self.released is None else dict(
                zip(("x", "y", "phi", "v", "w"), self.released[1]), time_s=self.released[0]),
            "held": self.held,
            "physics_time_s": self.truth.time,
            "physics_steps": self.steps,
            "physics_step_s": self.physics_step,
            "physics_dropped_s": self.dropped_s,
            "frames_in": self.frames_in,
            "frames_out": self.frames_out,
            "watchdog_trips": sum(emulated.watchdog_trips for emulated in self.wheels),
            "drivers": [
                {
                    "side": emulated.wheel.side,
                    "node_id": emulated.wheel.node_id,
                    "firmware": emulated.device.firmware,
                    "state": "closed_loop" if emulated.device.active() else "idle",
                    "error": emulated.device.error_code,
                    "watchdog_trips": emulated.watchdog_trips,
                    **emulated.device.status(),
                }
                for emulated in self.wheels
            ],
        }
