"""What stands between a wheel command and the ground on a real robot: motors, friction, traction.

The paper's plant is a rigid body driven by ideal torque sources (:mod:`hil.core.model`). This
module adds, per wheel, what a hub-motor robot on field-oriented motor drivers has (docs/plant.md):

* **Motor** (motor side, ``gear`` motor turns per wheel turn): torque ``Kt i``; the current is
  held within ``current_limit`` and within what the bus voltage can push against the back-EMF,
  ``(V - Kt w_m) / R`` (the torque-speed envelope, ``V = bus_voltage / sqrt(3)``), and follows
  its reference with the current loop's first-order lag ``current_time_constant``.
* **Friction** at each wheel: Coulomb ``coulomb`` plus rolling resistance ``c_rr N r`` opposing
  the wheel's turning, viscous ``viscous w``, and a breakaway level ``static`` that holds a wheel
  turning slower than ``stiction_band`` at rest (Karnopp's model, resolved at the velocity
  level: a stuck wheel ends the step at rest unless the torque on it exceeds the breakaway).
* **Traction**: a rolling wheel's ground force is what its net torque asks, ``(tau - f) / r``
  (wheels massless while they roll, their inertia counted in ``m`` and ``I``); beyond
  ``mu N`` (``N = load_share m g / 2``) the wheel slips: the ground gives ``mu N`` against the
  slip, and the wheel spins up on its own inertia ``wheel_inertia`` until the slip ends.
* **Encoder**: counts per revolution and the driver's PLL speed estimate, plus speed noise.

Everything is off unless configured; with everything off the body is stepped by exactly
:func:`hil.core.model.step_dynamic`, the paper's plant.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Protocol, TypeVar

import numpy as np

from .model import RobotParams, State, body_speeds, step_dynamic, wheel_speeds

GRAVITY = 9.81  # [m/s^2]
SIDES = ("right", "left")


class _Dataclass(Protocol):
    __dataclass_fields__: ClassVar[dict[str, Any]]


T = TypeVar("T", bound=_Dataclass)


@dataclass(frozen=True)
class Friction:
    """Per wheel, at the wheel: kinetic Coulomb [N m], breakaway [N m], stiction band [rad/s],
    viscous [N m s/rad], rolling-resistance coefficient (force c_rr N at the contact)."""

    coulomb: float = 0.0
    static: float = 0.0
    stiction_band: float = 0.0
    viscous: float = 0.0
    rolling_resistance: float = 0.0

    @property
    def on(self) -> bool:
        return any(
            (self.coulomb, self.static, self.viscous, self.rolling_resistance)
        )


@dataclass(frozen=True)
class Motor:
    """Motor side: Kt [N m/A], current limit [A], bus voltage [V] (None: no back-EMF limit),
    DC-equivalent winding resistance [ohm], current-loop time constant [s] (0: none)."""

    torque_constant: float
    current_limit: float = math.inf
    bus_voltage: float | None = None
    phase_resistance: float = 0.1
    current_time_constant: float = 0.0

    def envelope(self, motor_speed: float) -> tuple[float, float]:
        """(lowest, highest) current [A] possible at ``motor_speed`` [rad/s]."""
        lo, hi = -self.current_limit, self.current_limit
        if self.bus_voltage is not None:
            volts = self.bus_voltage / math.sqrt(3.0)
            emf = self.torque_constant * motor_speed
            hi = min(hi, (volts - emf) / self.phase_resistance)
            lo = max(lo, (-volts - emf) / self.phase_resistance)
        return lo, hi


@dataclass(frozen=True)
class Traction:
    """Friction coefficient, share of the weight on the two drive wheels, wheel inertia about
    its axle including the rotor [kg m^2]."""

    mu: float
    load_share: float = 1.0
    wheel_inertia: float = 0.02


@dataclass(frozen=True)
class EncoderSpec:
    """Counts per motor revolution (None: exact angles), the driver's PLL bandwidth [rad/s],
    speed noise (standard deviation, motor side) [rad/s], the noise's seed."""

    cpr: int | None = None
    bandwidth: float = 1000.0
    speed_noise: float = 0.0
    seed: int = 0

    @property
    def on(self) -> bool:
        return self.cpr is not None or self.speed_noise > 0.0


@dataclass(frozen=True)
class Drivetrain:
    friction: Friction = field(default_factory=Friction)
    motor: Motor | None = None
    traction: Traction | None = None
    encoder: EncoderSpec = field(default_factory=EncoderSpec)
    gear: tuple[float, float] = (1.0, 1.0)  # (right, left) motor turns per wheel turn

    @property
    def on(self) -> bool:
        return (
            self.friction.on or self.motor is not None or self.traction is not None
            or self.encoder.on
        )

    @property
    def measures_wheels(self) -> bool:
        """True when what the encoders report is not the body's motion (slip, quantisation,
        noise): a controller must then see odometry, not the truth."""
        return self.traction is not None or self.encoder.on


def _from_section(cls: type[T], section: Mapping[str, Any]) -> T:
    """``cls`` from a configuration section: each field the section sets (not null) as the
    field's type (int or float), the others at the dataclass's own defaults."""
    values = {f.name: int(v) if str(f.type).startswith("int") else float(v)
              for f in fields(cls) if (v := section.get(f.name)) is not None}
    return cls(**values)


def from_config(cfg: Mapping[str, Any]) -> Drivetrain:
    """The drivetrain of ``plant.*`` (sections absent or null: off)."""
    plant = cfg["plant"]
    fr = plant.get("friction") or {}
    mo = plant.get("motor") or {}
    tr = plant.get("traction") or {}
    en = plant.get("encoder") or {}

    def num(section: Mapping[str, Any], key: str, default: float) -> float:
        value = section.get(key)
        return default if value is None else float(value)

    coulomb = num(fr, "coulomb", 0.0)
    friction = Friction(
        coulomb=coulomb,
        static=max(coulomb, num(fr, "static", coulomb)),
        stiction_band=num(fr, "stiction_band", 0.0),
        viscous=num(fr, "viscous", 0.0),
        rolling_resistance=num(plant, "rolling_resistance", 0.0),
    )
    motor = _from_section(Motor, mo) if mo.get("torque_constant") is not None else None
    traction = _from_section(Traction, tr) if tr.get("mu") is not None else None
    encoder = _from_section(EncoderSpec, en)
    wheels = cfg.get("wheels", {})
    gear = tuple(float(wheels.get(s, {}).get("gear_ratio", 1.0)) for s in SIDES)
    return Drivetrain(friction, motor, traction, encoder, (gear[0], gear[1]))


def friction_levels(drivetrain: Drivetrain, p: RobotParams) -> tuple[float, float, float]:
    """(kinetic, breakaway, viscous) friction torques at one wheel, rolling resistance
    included (c_rr N r, with N the wheel's share of the weight)."""
    f = drivetrain.friction
    share = drivetrain.traction.load_share if drivetrain.traction is not None else 1.0
    rolling = f.rolling_resistance * normal_load(p, share) * p.wheel_radius
    return f.coulomb + rolling, max(f.static, f.coulomb) + rolling, f.viscous


def normal_load(p: RobotParams, load_share: float) -> float:
    """Normal force on one drive wheel [N]: its half of the share of the weight they carry."""
    return 0.5 * load_share * p.mass * GRAVITY


def _sign(a: float) -> float:
    return 1.0 if a > 0 else -1.0 if a < 0 else 0.0


class Body:
    """The robot with its drivetrain: body state (x, y, phi, v, w), each wheel's own speed and
    angle (they differ from the body's motion while a wheel slips), motor currents.

    :meth:`step` advances by ``dt`` with the wheel torque commands held; :attr:`applied` holds
    the torques the motors then produced (at the wheel).
    """

    def __init__(
        self, p: RobotParams, drivetrain: Drivetrain, state: State, integrator: str = "rk4"
    ) -> None:
        self.params = p
        self.drivetrain = drivetrain
        self.integrator = integrator
        self.state: tuple[float, float, float, float, float] = tuple(  # type: ignore[assignment]
            float(s) for s in state
        )
        wr, wl = wheel_speeds(p, self.state[3], self.state[4])
        self.spin = [float(wr), float(wl)]  # wheel speeds [rad/s]
        self.angle = [0.0, 0.0]  # wheel angles [rad]
        self.current = [0.0, 0.0]  # motor currents [A]
        self.slipping = [False, False]
        self.applied = (0.0, 0.0)  # wheel torques produced by the motors [N m]
        self.friction = (0.0, 0.0)  # friction torques on the wheels [N m]

    # -- motors --------------------------------------------------------------------------------

    def _motor_torques(self, cmd: tuple[float, float], dt: float) -> tuple[float, float]:
        m = self.drivetrain.motor
        if m is None:
            return cmd
        out = []
        lag = (
            1.0 - math.exp(-dt / m.current_time_constant) if m.current_time_constant > 0 else 1.0
        )
        for i in range(2):
            g = self.drivetrain.gear[i]
            lo, hi = m.envelope(g * self.spin[i])
            ref = min(max(cmd[i] / (g * m.torque_constant), lo), hi)
            cur = self.current[i] + (ref - self.current[i]) * lag
            cur = min(max(cur, lo), hi)  # the voltage cannot hold more, lag or not
            self.current[i] = cur
            out.append(g * m.torque_constant * cur)
        return out[0], out[1]

    # -- one step ------------------------------------------------------------------------------

    def _wheel_gains(self) -> tuple[list[list[float]], list[float]]:
        """Rolling wheels' accelerations = A (net wheel torques) + c (the body's Coriolis terms):
        A and c at the current state."""
        p = self.params
        _, _, _, v, w = self.state
        r, b, m, d = p.wheel_radius, p.half_track, p.mass, p.cm_offset
        ia = p.axle_inertia
        a, beta = 1.0 / (m * r * r), b * b / (ia * r * r)
        dv0, dw0 = d * w * w, -d * m * v * w / ia
        return [[a + beta, a - beta], [a - beta, a + beta]], [
            (dv0 + b * dw0) / r,
            (dv0 - b * dw0) / r,
        ]

    def step(self, cmd_right: float, cmd_left: float, dt: float) -> None:
        """One step of ``dt`` [s] with the commanded wheel torques held (non-finite: zero)."""
        cmd = (
            cmd_right if math.isfinite(cmd_right) else 0.0,
            cmd_left if math.isfinite(cmd_left) else 0.0,
        )
        p = self.params
        tau = self._motor_torques(cmd, dt)
        self.applied = tau
        kinetic, breakaway, viscous = friction_levels(self.drivetrain, p)
        band = self.drivetrain.friction.stiction_band
        spin = self.spin
        a_mat, c = self._wheel_gains()
        # Friction on each wheel as if it slides on, then the wheels it would stop (or that sit
        # inside the stiction band) resolved to end the step at rest, up to the breakaway.
        fr = [_sign(spin[i]) * kinetic + viscous * spin[i] for i in range(2)]
        net = [tau[i] - fr[i] for i in range(2)]
        ground = self._ground_torques(net)
        stuck: list[int] = []
        for i in range(2):
            if self.slipping[i] or not (breakaway > 0 or viscous > 0):
                continue
            alpha = sum(a_mat[i][j] * ground[j] for j in range(2)) + c[i]
            after = spin[i] + dt * alpha
            if abs(spin[i]) <= band or _sign(after) != _sign(spin[i]):
                stuck.append(i)
        if stuck:
            fr, stuck = self._hold(stuck, tau, fr, ground, a_mat, c, dt, kinetic, breakaway)
            net = [tau[i] - fr[i] for i in range(2)]
            ground = self._ground_torques(net)
        self.friction = (fr[0], fr[1])
        self._advance(ground, net, dt)
        if stuck:
            speeds = list(wheel_speeds(p, self.state[3], self.state[4]))
            for i in stuck:
                speeds[i] = 0.0
            v, w = body_speeds(p, speeds[0], speeds[1])
            x, y, phi = self.state[:3]
            self.state = (x, y, phi, float(v), float(w))
            for i in stuck:
                self.spin[i] = 0.0
            self._roll_spins()

    def _ground_torques(self, net: list[float]) -> list[float]:
        """r times the ground force on each wheel: a rolling wheel passes on its net torque up
        to traction (beyond it, it starts to slip); a slipping one gets mu N against the slip."""
        tr = self.drivetrain.traction
        if tr is None:
            return list(net)
        p = self.params
        limit = tr.mu * normal_load(p, tr.load_share) * p.wheel_radius
        ground_speed = self._contact_speeds()
        out = []
        for i in range(2):
            if not self.slipping[i] and abs(net[i]) > limit:
                self.slipping[i] = True  # from rolling: the wheel's own speed starts equal
            if self.slipping[i]:
                slip = p.wheel_radius * self.spin[i] - ground_speed[i]
                direction = _sign(slip) if slip != 0.0 else _sign(net[i])
                out.append(direction * limit)
            else:
                out.append(net[i])
        return out

    def _contact_speeds(self) -> tuple[float, float]:
        p = self.params
        _, _, _, v, w = self.state
        return v + p.half_track * w, v - p.half_track * w

    def _hold(
        self,
        stuck: list[int],
        tau: tuple[float, float],
        fr: list[float],
        ground: list[float],
        a_mat: list[list[float]],
        c: list[float],
        dt: float,
        kinetic: float,
        breakaway: float,
    ) -> tuple[list[float], list[int]]:
        """Friction on the ``stuck`` wheels that brings them to rest at the step's end, each
        within its breakaway level; a wheel that needs more breaks away at the kinetic level."""
        spin = self.spin
        fr = list(fr)
        held = list(stuck)
        for _ in range(2):
            if not held:
                break
            free = [j for j in range(2) if j not in held]
            # Wanted accelerations of the held wheels, less what the free wheels contribute.
            rhs = [
                -spin[i] / dt - c[i] - sum(a_mat[i][j] * ground[j] for j in free) for i in held
            ]
            if len(held) == 1:
                i = held[0]
                need = [rhs[0] / a_mat[i][i]]
            else:
                (a11, a12), (a21, a22) = a_mat
                det = a11 * a22 - a12 * a21
                need = [(a22 * rhs[0] - a12 * rhs[1]) / det, (a11 * rhs[1] - a21 * rhs[0]) / det]
            f_need = {i: tau[i] - need[k] for k, i in enumerate(held)}
            band = self.drivetrain.friction.stiction_band
            level = {i: breakaway if abs(spin[i]) <= band else kinetic for i in held}
            broke = [i for i in held if abs(f_need[i]) > level[i]]
            for i in held:
                fr[i] = f_need[i]
            if not broke:
                break
            for i in broke:
                fr[i] = _sign(f_need[i]) * kinetic + self.drivetrain.friction.viscous * spin[i]
                ground[i] = tau[i] - fr[i]
            held = [i for i in held if i not in broke]
        return fr, held

    def _advance(self, ground: list[float], net: list[float], dt: float) -> None:
        p = self.params
        before = list(self.spin)
        self.state = step_dynamic(p, self.state, ground[0], ground[1], dt, self.integrator, 1)
        contact1 = self._contact_speeds()
        tr = self.drivetrain.traction
        for i in range(2):
            if not self.slipping[i]:
                continue
            assert tr is not None
            # The wheel's own spin under motor, friction and the ground's reaction.
            self.spin[i] += dt * (net[i] - ground[i]) / tr.wheel_inertia
            slip = p.wheel_radius * self.spin[i] - contact1[i]
            if _sign(slip) != _sign(ground[i]):
                self.slipping[i] = False  # the slip ended within the step: rolling again
        self._roll_spins()
        for i in range(2):
            self.angle[i] += 0.5 * dt * (before[i] + self.spin[i])

    def _roll_spins(self) -> None:
        """Rolling wheels turn with the body."""
        p = self.params
        wr, wl = wheel_speeds(p, self.state[3], self.state[4])
        for i, speed in enumerate((float(wr), float(wl))):
            if not self.slipping[i]:
                self.spin[i] = speed


class Encoder:
    """What a driver reports of one wheel: the angle in whole counts and the speed its PLL
    estimates from them (a motor driver's usual estimator: kp = 2 bandwidth, ki = kp^2 / 4, run at
    ``rate`` Hz), both on the motor side, plus Gaussian speed noise.

    :meth:`measure` takes the motor angle at the start and end of an interval (the estimator
    samples the encoder linearly in between) and returns (angle, speed) [rad, rad/s]."""

    def __init__(self, spec: EncoderSpec, salt: int = 0, rate: float = 8000.0) -> None:
        self.spec = spec
        self.rate = rate
        self.rng = np.random.default_rng([spec.seed, salt])
        self.pos: float | None = None
        self.vel = 0.0

    def quantise(self, angle: float) -> float:
        cpr = self.spec.cpr
        if cpr is None:
            return angle
        step = 2.0 * math.pi / cpr
        return math.floor(angle / step) * step

    def measure(self, angle0: float, angle1: float, dt: float, speed: float) -> tuple[float, float]:
        """``speed``: the true motor speed, the estimate when no cpr is configured."""
        spec = self.spec
        reported = self.quantise(angle1)
        if spec.cpr is None:
            est = speed
        else:
            if self.pos is None:
                self.pos, self.vel = self.quantise(angle0), speed
            n = max(1, int(math.ceil(dt * self.rate - 1e-9)))
            hs = dt / n
            kp = 2.0 * spec.bandwidth
            ki = 0.25 * kp * kp
            pos, vel = self.pos, self.vel
            for k in range(1, n + 1):
                sample = self.quantise(angle0 + (angle1 - angle0) * k / n)
                pos += hs * vel
                delta = sample - pos
                pos += hs * kp * delta
                vel += hs * ki * delta
            self.pos, self.vel = pos, vel
            est = vel
        if spec.speed_noise > 0.0:
            est += float(self.rng.normal(0.0, spec.speed_noise))
        return reported, est
