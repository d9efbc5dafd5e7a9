"""The realistic plant (hil.core.drivetrain) against closed forms derived by hand.

Straight-line motion (w = 0, both wheels alike) reduces the body to m v' = (T_r + T_l) / r
whatever the CM offset, with each wheel turning at v / r. Each test writes the solution of that
scalar equation for one effect and compares the stepped body with it.
"""

from __future__ import annotations

import math

import pytest

from hil import config
from hil.core.drivetrain import (
    GRAVITY,
    Body,
    Drivetrain,
    Encoder,
    EncoderSpec,
    Friction,
    Motor,
    Traction,
)
from hil.core.drivetrain import from_config as drivetrain_from_config
from hil.core.model import RobotParams
from hil.core.odometry import Odometry

P = RobotParams(mass=20.0, inertia=0.3, cm_offset=0.05, wheel_radius=0.0825, half_track=0.2)
H = 0.00125


def run(body: Body, seconds: float, torque: float = 0.0) -> list[tuple[float, ...]]:
    out = []
    for _ in range(round(seconds / H)):
        body.step(torque, torque, H)
        out.append(body.state)
    return out


def test_coast_down_under_coulomb_viscous_and_rolling_friction() -> None:
    tc, cv, crr = 0.08, 0.01, 0.012
    fr = Friction(coulomb=tc, static=0.12, stiction_band=0.02, viscous=cv, rolling_resistance=crr)
    body = Body(P, Drivetrain(friction=fr), (0.0, 0.0, 0.0, 1.0, 0.0))
    r, m, v0 = P.wheel_radius, P.mass, 1.0
    # Per wheel: kinetic torque tc + c_rr (m g / 2) r, viscous cv (v / r).
    kinetic = tc + crr * 0.5 * m * GRAVITY * r
    a, b = 2.0 * kinetic / (m * r), 2.0 * cv / (m * r * r)  # v' = -a - b v
    t_stop = math.log(1.0 + b * v0 / a) / b
    x_stop = (v0 - a * t_stop) / b
    states = run(body, t_stop + 2.0)
    stopped = next(k for k, s in enumerate(states) if s[3] == 0.0)
    assert (stopped + 1) * H == pytest.approx(t_stop, abs=2 * H)
    assert states[-1][0] == pytest.approx(x_stop, rel=1e-4)
    # Halfway, on the closed form's curve (friction is held over each step: first order in H).
    k = round(0.5 * t_stop / H) - 1
    t = (k + 1) * H
    assert states[k][3] == pytest.approx((v0 + a / b) * math.exp(-b * t) - a / b, rel=5e-4)
    # At rest, stiction holds it there: no creep, no reversal.
    assert all(s[3] == 0.0 and s[4] == 0.0 for s in states[stopped:])
    assert body.spin == [0.0, 0.0]


def test_stiction_holds_below_breakaway_and_slides_above() -> None:
    fr = Friction(coulomb=0.08, static=0.15, stiction_band=0.02)
    held = Body(P, Drivetrain(friction=fr), (0.0,) * 5)
    run(held, 1.0, torque=0.14)
    assert held.state[3] == 0.0 and held.state[0] == 0.0
    moving = Body(P, Drivetrain(friction=fr), (0.0,) * 5)
    states = run(moving, 1.0, torque=0.16)
    # Once it breaks away the kinetic level applies: v' = 2 (tau - tc) / (m r).
    accel = 2.0 * (0.16 - 0.08) / (P.mass * P.wheel_radius)
    assert states[-1][3] == pytest.approx(accel * 1.0, rel=1e-3)


def test_step_against_the_torque_speed_envelope() -> None:
    kt, i_max, volts, res = 0.5, 10.0, 12.0, 0.5
    motor = Motor(torque_constant=kt, current_limit=i_max, bus_voltage=volts, phase_resistance=res)
    body = Body(P, Drivetrain(motor=motor), (0.0,) * 5)
    r, m = P.wheel_radius, P.mass
    vp = volts / math.sqrt(3.0)
    # Current-limited until the back-EMF leaves less than i_max: w_c = (V - R i_max) / Kt.
    accel = 2.0 * kt * i_max / (m * r)
    v_corner = r * (vp - res * i_max) / kt
    t_corner = v_corner / accel
    # Then voltage-limited: m r v' = 2 Kt (V - Kt v / r) / R, towards v_nl with T.
    v_nl = r * vp / kt
    tau_v = m * r * r * res / (2.0 * kt * kt)
    states = run(body, t_corner + 2.0 * tau_v, torque=100.0)
    k = round(0.5 * t_corner / H) - 1
    assert states[k][3] == pytest.approx(accel * (k + 1) * H, rel=1e-9)
    assert body.applied[0] < kt * i_max  # on the envelope, below the current limit
    expected = v_nl - (v_nl - v_corner) * math.exp(-2.0)
    assert states[-1][3] == pytest.approx(expected, rel=2e-3)
    # The last step's torque: from the speed at its start.
    assert body.applied[0] == pytest.approx(kt * (vp - kt * states[-2][3] / r) / res, rel=1e-12)


def test_current_loop_lag_is_first_order() -> None:
    motor = Motor(torque_constant=0.5, current_limit=20.0, current_time_constant=0.002)
    body = Body(P, Drivetrain(motor=motor), (0.0,) * 5)
    for n in range(1, 9):
        body.step(2.0, 2.0, H)
        assert body.applied[0] == pytest.approx(2.0 * (1.0 - math.exp(-n * H / 0.002)), rel=1e-12)


def test_slip_under_a_torque_step_on_low_mu_and_odometry_drifts() -> None:
    mu, share, jw, tau = 0.1, 0.8, 0.02, 3.0
    body = Body(P, Drivetrain(traction=Traction(mu, share, jw)), (0.0,) * 5)
    n_load = 0.5 * share * P.mass * GRAVITY
    assert tau > mu * n_load * P.wheel_radius  # the ground cannot take it: slip
    odo = Odometry(P.wheel_radius, P.half_track)
    odo.reset(0.0, 0.0, 0.0)
    odo.update(0.0, 0.0, 0.0, 0.0)
    t = 0.5
    for _ in range(round(t / H)):
        body.step(tau, tau, H)
        odo.update(body.angle[0], body.angle[1], body.spin[0], body.spin[1])
    assert body.slipping == [True, True]
    # Body: m v' = 2 mu N; wheel: J w' = tau - r mu N.
    assert body.state[3] == pytest.approx(2.0 * mu * n_load / P.mass * t, rel=1e-9)
    spin = (tau - P.wheel_radius * mu * n_load) / jw * t
    assert body.spin[0] == pytest.approx(spin, rel=1e-9)
    # The encoders measure the wheel: odometry believes r theta, the truth went 1/2 a t^2.
    assert body.state[0] == pytest.approx(0.5 * 2.0 * mu * n_load / P.mass * t * t, rel=1e-2)
    assert odo.x == pytest.approx(P.wheel_radius * 0.5 * spin * t, rel=1e-2)
    assert odo.x > 5.0 * body.state[0]


def test_slip_ends_and_the_wheel_rolls_again() -> None:
    body = Body(P, Drivetrain(traction=Traction(0.1, 0.8, 0.02)), (0.0,) * 5)
    run(body, 0.2, torque=3.0)
    run(body, 1.0, torque=0.0)  # the ground pulls the wheel back to rolling
    assert body.slipping == [False, False]
    assert body.spin[0] == pytest.approx(body.state[3] / P.wheel_radius, rel=1e-12)


def test_below_traction_the_wheel_rolls() -> None:
    body = Body(P, Drivetrain(traction=Traction(0.8, 0.8, 0.02)), (0.0,) * 5)
    states = run(body, 0.5, torque=1.0)
    assert body.slipping == [False, False]
    assert states[-1][3] == pytest.approx(2.0 * 1.0 / (P.mass * P.wheel_radius) * 0.5, rel=1e-9)


def test_encoder_counts_are_whole_and_the_pll_tracks_speed() -> None:
    cpr = 4096
    enc = Encoder(EncoderSpec(cpr=cpr, bandwidth=500.0))
    speed, dt = 7.3, 0.005  # motor rad/s
    angle = 0.0
    for _ in range(200):
        reported, est = enc.measure(angle, angle + speed * dt, dt, speed)
        angle += speed * dt
        counts = reported / (2.0 * math.pi / cpr)
        assert counts == pytest.approx(round(counts), abs=1e-6)
        assert angle - 2.0 * math.pi / cpr < reported <= angle
    # One count per sample step at most in the estimate (resolution 2 pi / cpr / (1/8000 s)).
    assert est == pytest.approx(speed, abs=2.0 * math.pi / cpr * 8000.0 * 0.02)


def test_encoder_noise_has_the_configured_spread() -> None:
    enc = Encoder(EncoderSpec(speed_noise=0.2, seed=3))
    samples = [enc.measure(0.0, 0.0, 0.005, 1.0)[1] - 1.0 for _ in range(4000)]
    mean = sum(samples) / len(samples)
    spread = math.sqrt(sum((s - mean) ** 2 for s in samples) / len(samples))
    assert abs(mean) < 0.02 and spread == pytest.approx(0.2, rel=0.05)


def test_defaults_leave_the_papers_plant() -> None:
    cfg = config.load("case2")
    assert not drivetrain_from_config(cfg).on
    real = config.load("case2", config.CONFIG_DIR / "robot-real.yaml")
    dt = drivetrain_from_config(real)
    assert dt.on and dt.motor is not None and dt.traction is not None and dt.encoder.cpr


REAL = [
    "plant.friction.coulomb=0.1",
    "plant.friction.static=0.15",
    "plant.friction.stiction_band=0.02",
    "plant.encoder.cpr=2048",
]


def test_the_emulated_drivers_report_whole_counts_and_a_disarmed_robot_stops() -> None:
    from test_bridge_plant import Rig

    rig = Rig("case2", REAL)
    rig.arm("torque")
    rig.run(1.0, (1.0, 1.0))  # carried in at 0.1 m/s, then pushed on
    devices = [ew.device for ew in rig.plant.wheels]
    for dev in devices:
        counts = dev.turns * 2048
        assert counts == pytest.approx(round(counts), abs=1e-6)
    moving = rig.plant.truth.state[3]
    assert moving > 0.1
    # Coulomb alone (0.1 N m a wheel) stops it in v / (2 tc / (m r)) once the drivers let go.
    for host in rig.hosts:
        rig.send(host.disarm_frames())
    t_stop = moving / (2.0 * 0.1 / (P.mass * P.wheel_radius))
    rig.run(t_stop + 0.2)
    assert rig.plant.truth.state[3] == 0.0 and rig.plant.truth.state[4] == 0.0
    x = rig.plant.truth.state[0]
    rig.run(1.0)
    assert rig.plant.truth.state[0] == x
    assert all(abs(dev.turns_per_s) < 0.05 for dev in devices)  # the PLL settles at rest


def test_the_plant_reports_the_motor_torque_it_produced() -> None:
    from test_bridge_plant import Rig

    rig = Rig("case2", ["plant.motor.torque_constant=0.5", "plant.motor.current_limit=4"])
    rig.arm("torque")
    rig.run(0.1, (5.0, 5.0))
    # 5 N m asked, Kt i_max = 2 N m produced; the drivers' torque estimate says so.
    assert [abs(ew.torque) for ew in rig.plant.wheels] == pytest.approx([2.0, 2.0])
    assert [abs(ew.device.torque_estimate) for ew in rig.plant.wheels] == pytest.approx([2.0, 2.0])


def test_sim_on_the_realistic_plant_and_sweep_refuses_it(tmp_path: object) -> None:
    from hil.simulate import simulate, simulate_batch

    cfg = config.load("case2", config.CONFIG_DIR / "robot-real.yaml")
    result = simulate(cfg)
    ideal = simulate(config.load("case2"))
    # Friction the model does not know costs tracking; the run still ends at rest.
    assert result.measures["plan"]["norm"]["rmse"] > ideal.measures["plan"]["norm"]["rmse"]
    assert result.summary()["final"]["v"] == pytest.approx(0.0, abs=0.02)
    with pytest.raises(ValueError, match="plant.friction.coulomb is set"):
        simulate_batch([cfg, cfg])
