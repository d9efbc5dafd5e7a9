"""The wheel drivers named in the configuration (``wheels.left|right``), as host or device objects.

Every protocol detail comes from the driver kind the wheel names (:mod:`drivers.registry`); this
module only turns the configuration's limits and timeouts into what a kind's factories take.
The controller's commands come as (right, left); every list here keeps that order.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from drivers import registry
from drivers.base import DriverDevice, DriverHost, WheelMount
from drivers.registry import DeviceSettings, HostLimits, Wheel, WheelConfigError

from ..core.params import control_period
from ..errors import UsageError

SIDES = ("right", "left")

__all__ = ["SIDES", "Wheel", "configured_wheels", "cycle_frames", "make_device", "make_host",
           "node_filters", "speed_loop_gains"]


def parse_wheel(side: str, w: Mapping[str, Any], base_dir: str | None = None) -> Wheel:
    """One ``wheels.<side>`` mapping as a :class:`Wheel`; its kind parses its own keys."""
    try:
        kind = registry.get(w["driver"])
    except KeyError as e:
        raise UsageError(f"wheels.{side}.driver: {w['driver']}: no such driver kind "
                         f"({e.args[0]})") from None
    try:
        params = kind.parse(w, base_dir)
    except WheelConfigError as e:
        raise UsageError(f"wheels.{side}.{e.key}: {e.text}") from None
    return Wheel(side, w["driver"], w["node_id"], WheelMount(w["direction"], w["gear_ratio"]),
                 w.get("firmware") or "", params)


def configured_wheels(cfg: Mapping[str, Any]) -> list[Wheel]:
    """(right, left) from ``wheels.*``; refuses drivers no kind is registered for."""
    robot = cfg.get("_sources", {}).get("robot")
    base_dir = str(Path(robot).resolve().parent) if robot else None
    return [parse_wheel(side, cfg["wheels"][side], base_dir) for side in SIDES]


def host_limits(
    wheel: Wheel,
    cfg: Mapping[str, Any],
    *,
    answer_timeout: float | None = None,
    arm_timeout: float | None = None,
) -> HostLimits:
    """What a host of ``wheel`` holds to: ``limits.*`` on the motor side, the loop's period and
    the timeouts. ``answer_timeout`` (default ``bus.feedback_timeout``) is how late an answer
    may be before it counts as missing; ``arm_timeout`` (default ``bus.arm_timeout``) bounds
    the bring-up."""
    lim, g = cfg["limits"], wheel.mount.gear_ratio
    return HostLimits(
        torque_nm=lim["wheel_torque"] / g,
        turns_per_s=lim["wheel_speed"] * g / (2.0 * math.pi),
        control_period=control_period(cfg),
        answer_timeout=cfg["bus"]["feedback_timeout"] if answer_timeout is None
        else answer_timeout,
        arm_timeout=cfg["bus"]["arm_timeout"] if arm_timeout is None else arm_timeout,
    )


def make_host(wheel: Wheel, cfg: Mapping[str, Any], **timeouts: float | None) -> DriverHost:
    """The bridge's end, clamping every command to ``limits.*`` once more on the motor side;
    ``timeouts``: ``answer_timeout`` and ``arm_timeout`` as :func:`host_limits` takes them."""
    return wheel.kind.make_host(wheel, host_limits(wheel, cfg, **timeouts))


@dataclass(frozen=True)
class SpeedLoopGains:
    """A driver's velocity loop in motor units (N m per turn/s, N m per turn)."""

    kp: float
    ki: float
    torque_limit: float


def speed_loop_gains(wheel: Wheel, plant: Mapping[str, Any]) -> SpeedLoopGains:
    # Wheel units -> motor units: T_m = T_w / g and n_m = g w / (2 pi), so k_m = 2 pi k_w / g^2.
    g = wheel.mount.gear_ratio
    scale = 2.0 * math.pi / (g * g)
    return SpeedLoopGains(
        plant["velocity_gain"] * scale,
        plant["velocity_integrator_gain"] * scale,
        plant["torque_limit"] / g,
    )


def cyclic_rate_ms(configured: float | None, period_ms: float) -> float:
    """A driver's cyclic message rate: as configured, or (null) one per control period, so
    that a faster loop gets feedback every cycle."""
    return period_ms if configured is None else float(configured)


def device_settings(wheel: Wheel, cfg: Mapping[str, Any]) -> DeviceSettings:
    """``plant.*`` in the motor units of this wheel: what its emulated driver runs with (and
    what the real one must be configured to)."""
    p, g = cfg["plant"], wheel.mount.gear_ratio
    gains = speed_loop_gains(wheel, p)
    period_ms = control_period(cfg) * 1e3
    return DeviceSettings(
        torque_limit_nm=gains.torque_limit,
        vel_limit_turns_s=p["speed_limit"] * g / (2.0 * math.pi),
        vel_gain=gains.kp,
        watchdog_timeout_s=p["watchdog_timeout"],
        heartbeat_rate_ms=p["heartbeat_rate_ms"],
        encoder_rate_ms=cyclic_rate_ms(p.get("encoder_rate_ms"), period_ms),
        torques_rate_ms=cyclic_rate_ms(p.get("torques_rate_ms"), period_ms),
        control_period=control_period(cfg),
    )


def make_device(wheel: Wheel, cfg: Mapping[str, Any]) -> DriverDevice:
    """The plant's emulation of the driver, with the plant's limits, rates and watchdog."""
    return wheel.kind.make_device(wheel, device_settings(wheel, cfg))


def by_kind(wheels: list[Wheel]) -> dict[str, list[Wheel]]:
    """The wheels grouped by driver kind, in the order the kinds first appear."""
    out: dict[str, list[Wheel]] = {}
    for w in wheels:
        out.setdefault(w.driver, []).append(w)
    return out


def cycle_frames(wheels: list[Wheel]) -> list[can.Message]:
    """The frames the bus needs from the bridge every control cycle (e.g. a SYNC), for all
    the configured kinds together."""
    return [m for name, ws in by_kind(wheels).items() for m in registry.get(name).cycle_frames(ws)]


def node_filters(wheels: list[Wheel], cfg: Mapping[str, Any]) -> list[dict[str, int | bool]]:
    """Receive filters for every frame of these nodes (the plant's side wants the same ones)."""
    out: list[dict[str, int | bool]] = []
    for name, ws in by_kind(wheels).items():
        for f in registry.get(name).rx_filters(ws):
            if f not in out:
                out.append(f)
    return out
