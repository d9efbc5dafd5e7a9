"""The driver kinds the bridge can drive, by the name a robot file gives (``wheels.<side>.driver``).

python-can's interface table is the model: the bridge never names a protocol. A kind is a
:class:`DriverKind` that declares everything the bridge needs of its protocol: its own
``wheels.<side>.*`` keys and their validation, the host and emulated-device factories, the CAN
ids one node uses, the frames the bus needs each cycle, how a command frame decodes, how the
probe recognises its nodes, and how the fault injector forges its malformed frames.

Built-in kinds are listed in :data:`BUILTIN` (imported when first asked for); third-party kinds
load through the entry-point group ``hil.drivers`` (the entry point's name is the kind's name,
its object a :class:`DriverKind` instance or class); a test or a script may :func:`register` one.
"""

from __future__ import annotations

import importlib
import random
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any, ClassVar

import can

from .base import DriverDevice, DriverHost, WheelMount

ENTRY_POINT_GROUP = "hil.drivers"

# name -> "module:attribute" of the kind object, imported on first use.
BUILTIN: dict[str, str] = {
    "odrive": "drivers.odrive.kind:KIND",
    "cia402": "drivers.cia402.kind:KIND",
    "dbc": "drivers.dbc.kind:KIND",
}


class WheelConfigError(ValueError):
    """A wheel's configuration is wrong: ``key`` (under ``wheels.<side>``) and the reason."""

    def __init__(self, key: str, text: str) -> None:
        super().__init__(text)
        self.key = key
        self.text = text


@dataclass(frozen=True)
class WheelField:
    """One ``wheels.<side>.<key>`` a kind reads: its YAML type and what it means.

    ``kind``: ``float`` | ``int`` | ``str`` | ``bool`` | ``mapping``. Kind-specific keys are
    optional in the schema (a key of another kind is ignored); :meth:`DriverKind.parse`
    requires the ones it needs and checks their ranges.
    """

    kind: str
    doc: str = ""
    check: Callable[[Any], str | None] | None = None


@dataclass(frozen=True)
class Wheel:
    """One configured wheel driver; ``firmware`` is ``wheels.<side>.firmware`` ("" for kinds
    without firmware families), ``params`` what its kind parsed from its own keys."""

    side: str
    driver: str
    node_id: int
    mount: WheelMount
    firmware: str = ""
    params: Any = None

    @property
    def label(self) -> str:
        return f"node {self.node_id} ({self.side} wheel, {self.driver})"

    @property
    def kind(self) -> DriverKind:
        return get(self.driver)


@dataclass(frozen=True)
class HostLimits:
    """What a host is built with: motor-side clamps and the bridge's timeouts."""

    torque_nm: float  # motor side [N m]
    turns_per_s: float  # motor side [turns/s]
    control_period: float  # [s]
    answer_timeout: float  # an answer later than this is missing [s]
    arm_timeout: float  # the whole bring-up [s]


@dataclass(frozen=True)
class DeviceSettings:
    """What an emulated device is built with (``plant.*``, in motor units)."""

    torque_limit_nm: float
    vel_limit_turns_s: float
    vel_gain: float  # N m per turn/s, the emulated speed loop's P
    watchdog_timeout_s: float
    heartbeat_rate_ms: float
    encoder_rate_ms: float
    torques_rate_ms: float
    control_period: float


@dataclass(frozen=True)
class Traffic:
    """One cyclic stream of frames on the bus, for the bus-load check: what it is, which way
    (``to drivers`` | ``from drivers`` | ``sync``: the master's per-cycle frames), its data
    length and its rate."""

    what: str
    direction: str
    dlc: int
    per_s: float


@dataclass(frozen=True)
class Command:
    """A command frame decoded: which node, what it sets (``torque`` [N m], ``velocity``
    [rad/s], ``position`` [rad], motor side) and the value, with feed-forwards as further
    (what, value) pairs. ``label`` names the message for the replay's counts; a command at
    its limit may read one ``resolution`` above it after rounding to the wire's integer."""

    node: int
    what: str
    value: float
    label: str
    extra: tuple[tuple[str, float], ...] = ()
    resolution: float = 0.0  # one step of the wire's integer, in the value's unit (0: float)

    def values(self) -> Iterator[tuple[str, float]]:
        yield self.what, self.value
        yield from self.extra


class CommandFrameError(ValueError):
    """A frame at a command's id that does not decode (wrong length, unknown layout);
    ``label`` names the message as :attr:`Command.label` would."""

    def __init__(self, text: str, label: str) -> None:
        super().__init__(text)
        self.label = label


@dataclass
class Heard:
    """One node the probe recognised: ``report`` is its JSON entry (``node_id``, ``protocol``,
    ``configured_as`` and the kind's own fields), ``line`` the human line, ``owned`` the ids it
    accounts for."""

    node_id: int
    report: dict[str, Any]
    line: str
    owned: set[int] = field(default_factory=set)


class Listener:
    """A kind's part of the probe's census: fed every standard frame, then asked what it heard.

    :meth:`add` returns True when the frame can be nothing but this kind's (later kinds do not
    see it). :meth:`heard` is given the ids earlier kinds' nodes account for, so an id shared
    by two protocols is given to the node that was certainly heard.
    """

    def add(self, msg: can.Message) -> bool:
        return False

    def heard(self, duration: float, taken: set[int],
              ids: Counter[tuple[int, bool]]) -> list[Heard]:
        return []

    def bus_ids(self) -> set[int]:
        """Bus-wide ids (a master's) expected when this kind's nodes are on the bus (or
        configured)."""
        return set()

    def why_unknown(self, arbitration_id: int) -> str | None:
        """Why a frame no heard node accounts for may be this kind's, or None."""
        return None


class DriverKind:
    """What a driver kind declares (see the module doc). Subclass it and set :attr:`name`."""

    name: str = ""
    protocol: str = ""  # what the probe calls it, e.g. "odrive"
    # wheels.<side>.<key> this kind reads beyond the common ones (driver, node_id, direction,
    # gear_ratio, firmware).
    fields: ClassVar[Mapping[str, WheelField]] = {}
    node_ids: tuple[int, int] = (0, 127)  # (lowest, highest) valid node id
    census_order: int = 100  # kinds with certain recognition first

    # -- configuration -------------------------------------------------------------------

    def parse(self, wheel: Mapping[str, Any], base_dir: str | None = None) -> Any:
        """Validate this kind's keys of one ``wheels.<side>`` mapping; return its params.

        Raises :class:`WheelConfigError` naming the key. ``base_dir``: the robot file's folder
        (for keys naming files).
        """
        lo, hi = self.node_ids
        node = wheel["node_id"]
        if not lo <= node <= hi:
            raise WheelConfigError("node_id", f"{self.protocol or self.name} node ids are "
                                   f"{lo}..{hi}, got {node}")
        return None

    def check(self, wheel: Wheel, limits: HostLimits) -> None:
        """Checks that need the rest of the configuration (the motor-side limits): raise
        :class:`WheelConfigError` naming the key. Called after :meth:`parse`."""

    # -- the two ends ------------------------------------------------------------------------

    def make_host(self, wheel: Wheel, limits: HostLimits) -> DriverHost:
        raise NotImplementedError

    def make_device(self, wheel: Wheel, settings: DeviceSettings) -> DriverDevice:
        raise NotImplementedError

    # -- the bus -----------------------------------------------------------------------------

    def can_ids(self, wheel: Wheel, bus_wide: bool = True) -> dict[int, str]:
        """The standard ids one node uses, each with what it carries; with ``bus_wide`` also
        the ids of the protocol's master that every such bus carries."""
        return {}

    def frame_name(self, wheel: Wheel, can_id: int) -> str | None:
        """What a frame of this node with ``can_id`` is, by name (a report's table), or None
        if the node does not use it."""
        return self.can_ids(wheel).get(can_id)

    def rx_filters(self, wheels: Sequence[Wheel]) -> list[dict[str, int | bool]]:
        """python-can receive filters for every frame of these nodes (both ends use them)."""
        return [{"can_id": i, "can_mask": 0x7FF, "extended": False}
                for w in wheels for i in self.can_ids(w)]

    def cycle_frames(self, wheels: Sequence[Wheel]) -> list[can.Message]:
        """Frames the bus needs from the bridge once per control cycle (e.g. CANopen SYNC)
        while these wheels of this kind are driven; the same objects every cycle."""
        return []

    def streams(self, wheel: Wheel, settings: DeviceSettings, mode: str) -> list[Traffic]:
        """The cyclic frames of one node in ``mode`` (``torque`` | ``velocity``), both ways,
        at the rates the robot file gives (``settings``, which the real driver must match)."""
        return []

    def bus_streams(self, wheels: Sequence[Wheel], period: float) -> list[Traffic]:
        """The :meth:`cycle_frames` as streams, one of each per ``period``."""
        return [Traffic(f"cycle frame 0x{m.arbitration_id:03X}", "sync", len(m.data), 1 / period)
                for m in self.cycle_frames(wheels)]

    def decode_command(self, wheels: Sequence[Wheel], arbitration_id: int,
                       data: bytes) -> Command | None:
        """The command a standard data frame carries, or None when it is no command of this
        kind (``wheels``: the configured ones of this kind, for their units). Raises
        :class:`CommandFrameError` when it is a command that does not decode."""
        return None

    def absent_text(self, wheel: Wheel, timeout: float, where: str) -> str:
        """The one line when a node sent no heartbeat in ``timeout`` (``where``: " on BUS")."""
        return (f"{wheel.label}: no heartbeat within {timeout:g} s: is it powered, "
                f"wired{where} and configured with node id {wheel.node_id}?")

    def listener(self, configured: Mapping[int, str], wheels: Sequence[Wheel] = ()) -> Listener:
        """A fresh census part; ``configured``: node id -> what the robot file calls it;
        ``wheels``: those wheels, parsed (for kinds whose ids come from their params)."""
        return Listener()

    def malformed(self, wheel: Wheel, what: str, stranger: int,
                  rng: random.Random) -> tuple[int, bytes, bool, bool]:
        """A malformed feedback frame of ``wheel`` for the fault injector: (id, data, extended,
        remote). ``what``: ``dlc`` | ``nonfinite`` | ``unknown_cmd`` | ``other_node`` (from
        node ``stranger``) | ``extended`` | ``rtr``."""
        raise NotImplementedError(f"{self.name}: no malformed frames")


# -- the table ---------------------------------------------------------------------------------

_kinds: dict[str, DriverKind] = {}
_loaded_entry_points = False


def register(kind: DriverKind | type[DriverKind], name: str | None = None) -> DriverKind:
    """Add a kind (an instance, or a class made with no arguments); returns the instance."""
    obj = kind() if isinstance(kind, type) else kind
    key = name or obj.name
    if not key:
        raise ValueError("a driver kind needs a name")
    obj.name = key
    _kinds[key] = obj
    return obj


def unregister(name: str) -> None:
    _kinds.pop(name, None)


def _load_entry_points() -> None:
    global _loaded_entry_points
    if _loaded_entry_points:
        return
    _loaded_entry_points = True
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in _kinds or ep.name in BUILTIN:
            continue
        try:
            register(ep.load(), ep.name)
        except Exception as e:  # a broken plug-in must not take the built-in kinds down
            _broken[ep.name] = f"{type(e).__name__}: {e}"


_broken: dict[str, str] = {}


def get(name: str) -> DriverKind:
    """The kind called ``name``; KeyError (its text lists the known names) when none is."""
    kind = _kinds.get(name)
    if kind is not None:
        return kind
    target = BUILTIN.get(name)
    if target is not None:
        module, _, attr = target.partition(":")
        return register(getattr(importlib.import_module(module), attr), name)
    _load_entry_points()
    kind = _kinds.get(name)
    if kind is None:
        why = f"its plug-in failed to load: {_broken[name]}; " if name in _broken else ""
        raise KeyError(f"{why}known: {', '.join(names())}")
    return kind


def names() -> list[str]:
    """Every kind's name: the built-in ones, the registered and the entry points'."""
    _load_entry_points()
    return list(dict.fromkeys([*BUILTIN, *_kinds]))


def kinds() -> list[DriverKind]:
    return [get(n) for n in names()]


def all_fields() -> dict[str, WheelField]:
    """Every kind-specific wheel key any kind reads (the schema accepts them all)."""
    out: dict[str, WheelField] = {}
    for kind in kinds():
        for key, f in kind.fields.items():
            out.setdefault(key, f)
    return out
