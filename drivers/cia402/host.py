"""The bridge's end of one CiA 402 drive (:class:`Cia402Host`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import can

from drivers.base import WheelMount

from ..canopen.emcy import Emcy, decode_emcy, emcy_text
from ..canopen.ids import (
    COB_EMCY,
    COB_HEARTBEAT,
    COB_RPDO,
    COB_SDO_RESPONSE,
    COB_TPDO,
    check_node_id,
)
from ..canopen.nmt import (
    NMT_BOOTUP,
    NMT_OPERATIONAL,
    NMT_PRE_OPERATIONAL,
    NMT_PRE_OPERATIONAL_STATE,
    NMT_RESET_COMMUNICATION,
    NMT_START,
    NMT_STATE_NAMES,
    decode_heartbeat,
    nmt_frame,
)
from ..canopen.objects import OD_CYCLE_PERIOD, OD_HEARTBEAT_TIME, pdo_parameters
from ..canopen.pdo import PDO_INVALID, PDO_SYNC_EVERY, PdoLayout, pdo_cob_id
from ..canopen.sdo import Sdo, decode_sdo, saturate, wrap_int32
from ..canopen.sdo_client import SdoClient, SdoTransfer, sdo_download_frame
from ..host import MODES, HostBase
from .profile import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    CW_QUICK_STOP,
    ENABLE_PATH,
    FAULT,
    FAULT_REACTION_ACTIVE,
    MODE_CST,
    MODE_CSV,
    OD_CONTROLWORD,
    OD_ERROR_CODE,
    OD_MAX_TORQUE,
    OD_MODES,
    OD_MODES_DISPLAY,
    OD_RATED_TORQUE,
    OPERATION_ENABLED,
    RPDO1_TORQUE,
    RPDO1_VELOCITY,
    TPDO1_STATUS_POSITION,
    TPDO2_VELOCITY_TORQUE,
    Cia402Scaling,
    interpolation_period,
    interpolation_period_writes,
    object_name,
    statusword_state,
)


@dataclass
class _Step:
    """One step of the bring-up. ``kind``: ``nmt`` (send ``command`` and go on), ``sdo`` (the
    transfer ``sdo``, waiting for its answer), ``bootup`` (wait for the boot-up message),
    ``enable`` (402 state machine by controlword in RPDO1)."""

    kind: str
    sdo: SdoTransfer | None = None
    command: int = 0
    optional: bool = False  # sdo: skipped when the drive has no such object
    check: Callable[[int], str | None] | None = None  # read: error text, or None when fine
    then: Callable[[float], None] | None = None  # after success, with the poll time

    def describe(self) -> str:
        if self.sdo is not None:
            return self.sdo.describe(object_name)
        if self.kind == "nmt":
            return f"NMT 0x{self.command:02X}"
        if self.kind == "bootup":
            return "waiting for the boot-up message"
        return "402 state machine to OPERATION ENABLED"


def _write(index: int, subindex: int, fmt: str, value: int, *, optional: bool = False,
           then: Callable[[float], None] | None = None) -> _Step:
    return _Step("sdo", SdoTransfer(index, subindex, fmt, value), optional=optional, then=then)


def _read(index: int, subindex: int, fmt: str, check: Callable[[int], str | None]) -> _Step:
    """An optional read: a drive without the object skips its ``check``."""
    return _Step("sdo", SdoTransfer(index, subindex, fmt), optional=True, check=check)


class Cia402Host(HostBase):
    """The bridge's end of one CiA 402 drive.

    Bring-up (a non-blocking state machine: :meth:`arm_frames` starts it, :meth:`handle`
    advances it on SDO answers and TPDOs, :meth:`poll` on time and sends its next step):
    NMT pre-operational (or reset communication and wait for the boot-up message when
    ``reset_communication``), then over SDO: check 0x6076 rated torque against the scaling,
    0x6060 mode (10 torque / 9 velocity) and 0x6061 read back, RPDO1 = controlword + target
    torque | target velocity, TPDO1 = statusword + position actual, TPDO2 = velocity actual +
    torque actual (all transmission type 1: on every SYNC), TPDO3/4 off, 0x60C2 interpolation
    period and 0x1006 cycle period = ``control_period``, 0x1017 heartbeat, optionally 0x6072,
    0x603F read; then NMT start and the 402 state machine by controlword in RPDO1 (fault reset
    first when in FAULT; shutdown, switch on, enable operation) until TPDO1 reports OPERATION
    ENABLED. :meth:`arming_done` / :meth:`arm_error` tell the outcome; errors name the node,
    the object and the SDO abort code's text.

    Feedback (TPDO1, TPDO2) lands in :attr:`feedback` in wheel units; ``feedback.stamp`` is the
    older of the two TPDOs' receive times, so it is only as fresh as its stalest part. EMCY and
    heartbeat are monitored: an active EMCY, a 402 fault, leaving OPERATION ENABLED once armed,
    a heartbeat that stops or reports another NMT state, or a reboot make :meth:`fault` say so.

    ``torque_limit`` [N m] and ``vel_limit`` [turns/s] are *motor-side* clamps on every command
    (None: none beyond the wire format). ``max_torque_permille`` is also written to 0x6072.

    Times are on the clock :meth:`poll` is given: ``sdo_timeout`` per SDO try (``sdo_retries``
    more tries), ``boot_timeout`` for the boot-up message, ``enable_timeout`` for the 402 phase,
    ``heartbeat_timeout`` the silence allowed beyond one producer time ``heartbeat_ms`` (default
    three producer times). With 5 ms cycles the bring-up takes about 35 cycles (one SDO each).

    ``rejected`` counts refused frames by reason: ``error_frame``, ``extended_id``, ``rtr``,
    ``other_node``, ``dlc``, ``nonfinite``, ``sdo_unexpected``, ``not_feedback``.
    """

    def __init__(
        self,
        node_id: int,
        mount: WheelMount,
        *,
        increments_per_rev: float,
        velocity_units_per_rev_s: float = 60.0,
        rated_torque_mnm: float,
        control_period: float = 0.005,
        heartbeat_ms: int = 100,
        heartbeat_timeout: float | None = None,
        torque_limit: float | None = None,
        vel_limit: float | None = None,
        max_torque_permille: int | None = None,
        reset_communication: bool = False,
        sdo_timeout: float = 0.05,
        sdo_retries: int = 2,
        boot_timeout: float = 1.0,
        enable_timeout: float = 0.5,
        check_rated_torque: bool = True,
    ) -> None:
        check_node_id(node_id)
        self.scaling = Cia402Scaling(increments_per_rev, velocity_units_per_rev_s,
                                     rated_torque_mnm)
        interpolation_period(control_period)  # refuses a period 0x60C2 cannot express
        self.control_period = control_period
        if not (isinstance(heartbeat_ms, int) and 0 <= heartbeat_ms <= 0xFFFF):
            raise ValueError(f"heartbeat_ms must be 0..65535 (0 = off), got {heartbeat_ms!r}")
        self.heartbeat_ms = heartbeat_ms
        self.heartbeat_timeout = (
            3.0 * heartbeat_ms * 1e-3 if heartbeat_timeout is None else heartbeat_timeout
        )
        for name, value in (("sdo_timeout", sdo_timeout), ("boot_timeout", boot_timeout),
                            ("enable_timeout", enable_timeout),
                            ("heartbeat_timeout", self.heartbeat_timeout)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be >= 0, got {value}")
        super().__init__(node_id, mount, torque_limit=torque_limit, vel_limit=vel_limit)
        if max_torque_permille is not None and not 0 < max_torque_permille <= 0xFFFF:
            raise ValueError(f"max_torque_permille must be 1..65535, got {max_torque_permille}")
        self.max_torque_permille = max_torque_permille
        self.reset_communication = reset_communication
        self.sdo_timeout = sdo_timeout
        self.sdo_retries = sdo_retries
        self.boot_timeout = boot_timeout
        self.enable_timeout = enable_timeout
        self.check_rated_torque = check_rated_torque
        self._layout: PdoLayout = RPDO1_TORQUE
        n = node_id
        self._id_tpdo1 = COB_TPDO[0] + n
        self._id_tpdo2 = COB_TPDO[1] + n
        self._id_sdo = COB_SDO_RESPONSE + n
        self._id_emcy = COB_EMCY + n
        self._id_heartbeat = COB_HEARTBEAT + n
        self._id_rpdo1 = COB_RPDO[0] + n
        self._tpdo1_unpack = TPDO1_STATUS_POSITION.unpack
        self._tpdo1_size = TPDO1_STATUS_POSITION.size
        self._tpdo2_unpack = TPDO2_VELOCITY_TORQUE.unpack
        self._tpdo2_size = TPDO2_VELOCITY_TORQUE.size
        self._reset()

    def _reset(self) -> None:
        """Forget everything learnt about the drive (a new bring-up)."""
        self.statusword: int | None = None
        self.nmt_state: int | None = None  # from the heartbeat
        self.emcy: Emcy | None = None  # the newest EMCY
        self.last_error: Emcy | None = None  # the newest EMCY with a non-zero code
        self.error_code = 0  # 0x603F as read during bring-up
        self._phase = "idle"  # idle | arming | armed | failed | disarmed
        self._error: str | None = None  # why the bring-up failed, without the node prefix
        self._steps: list[_Step] = []
        self._step = 0
        self._sdo = SdoClient(self.node_id, timeout=self.sdo_timeout, retries=self.sdo_retries,
                              name=object_name)
        self._started_at: float | None = None  # of the current waiting step
        self._bootup_seen = False
        self._rpdo_ours = False  # RPDO1 is mapped as self._layout says
        self._cw = CW_DISABLE_VOLTAGE
        self._cw_since: float | None = None
        self._was_enabled = False
        self._rebooted = False
        self._hb_count = 0
        self._hb_seen_count = 0
        self._hb_seen_at: float | None = None  # poll time the newest heartbeat was noticed
        self._hb_watch = False
        self._hb_lost: str | None = None
        self._pos_raw: int | None = None
        self._pos_acc = 0
        self._tpdo1_at: float | None = None  # receive times of the newest TPDO1 and TPDO2
        self._tpdo2_at: float | None = None
        fb = self.feedback
        fb.armed = False
        fb.state = "unknown"
        fb.errors = []
        fb.stamp = None

    # -- receiving -------------------------------------------------------------------------

    def rx_filters(self) -> list[dict[str, int | bool]]:
        ids = (self._id_emcy, self._id_tpdo1, self._id_tpdo2, self._id_sdo, self._id_heartbeat)
        return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]

    def _decode(self, msg: can.Message) -> bool:
        if msg.is_remote_frame:
            return self._reject("rtr")
        arb = msg.arbitration_id
        data = msg.data
        if arb == self._id_tpdo1:
            if len(data) != self._tpdo1_size:
                return self._reject("dlc")
            statusword, position = self._tpdo1_unpack(data)
            raw = self._pos_raw
            # Position actual is INTEGER32 and wraps: accumulate the wrapped differences.
            acc = self._pos_acc + (position if raw is None else wrap_int32(position - raw))
            angle = self.mount.wheel_angle(self.scaling.turns(acc))
            # Checked after conversion: an extreme scaling or gear can still overflow.
            if not math.isfinite(angle):
                return self._reject("nonfinite")
            self._apply_statusword(statusword)
            self._pos_acc = acc
            self._pos_raw = position
            self.feedback.angle = angle
            self._tpdo1_at = msg.timestamp
            self._update_stamp()
            return True
        if arb == self._id_tpdo2:
            if len(data) != self._tpdo2_size:
                return self._reject("dlc")
            velocity, torque = self._tpdo2_unpack(data)
            if not self._accept(speed=self.mount.wheel_speed(self.scaling.turns_per_s(velocity)),
                                torque=self.mount.wheel_torque(self.scaling.torque_nm(torque))):
                return False
            self._tpdo2_at = msg.timestamp
            self._update_stamp()
            return True
        if arb == self._id_sdo:
            if len(data) != 8:
                return self._reject("dlc")
            return self._sdo_answer(decode_sdo(data))
        if arb == self._id_emcy:
            if len(data) != 8:
                return self._reject("dlc")
            self._apply_emcy(decode_emcy(data))
            return True
        if arb == self._id_heartbeat:
            if len(data) != 1:
                return self._reject("dlc")
            self._apply_heartbeat(decode_heartbeat(data), msg.timestamp)
            return True
        if (arb & 0x7F) != self.node_id:
            return self._reject("other_node")
        return self._reject("not_feedback")

    def _update_stamp(self) -> None:
        tpdo1_at, tpdo2_at = self._tpdo1_at, self._tpdo2_at
        self.feedback.stamp = (None if tpdo1_at is None or tpdo2_at is None
                               else min(tpdo1_at, tpdo2_at))

    def _apply_statusword(self, statusword: int) -> None:
        self.statusword = statusword
        state = statusword_state(statusword)
        fb = self.feedback
        fb.state = state
        if self._phase == "armed" and state == OPERATION_ENABLED:
            self._was_enabled = True
        fb.armed = self.is_armed()
        fb.errors = self._error_list()

    def _apply_emcy(self, emcy: Emcy) -> None:
        self.emcy = emcy
        if emcy.code != 0:
            self.last_error = emcy
        self.feedback.armed = self.is_armed()
        self.feedback.errors = self._error_list()

    def _apply_heartbeat(self, state: int, stamp: float) -> None:
        self._hb_count += 1
        self.feedback.heartbeat_stamp = stamp
        if state == NMT_BOOTUP:
            self._bootup_seen = True
            if self._phase == "armed":
                self._rebooted = True  # a reset drive forgets our configuration
            self.nmt_state = NMT_PRE_OPERATIONAL_STATE  # boot-up ends in pre-operational
        else:
            self.nmt_state = state
        self.feedback.armed = self.is_armed()
        self.feedback.errors = self._error_list()

    def _sdo_answer(self, sdo: Sdo) -> bool:
        step = self._current()
        if step is None or not self._sdo.handle(sdo):
            return self._reject("sdo_unexpected")
        if self._sdo.error is not None and not (step.optional and self._sdo.absent):
            self._fail(self._sdo.error)
        return True

    # -- state -----------------------------------------------------------------------------

    @property
    def rebooted(self) -> bool:
        """True once a boot-up message came after the bring-up: the drive forgot its set-up."""
        return self._rebooted

    def arming_done(self) -> bool:
        """True once the drive reported OPERATION ENABLED after a complete bring-up."""
        return self._phase == "armed"

    def arm_error(self) -> str | None:
        """Why the bring-up failed (one line naming the node), or None."""
        return None if self._error is None else f"node {self.node_id}: {self._error}"

    def arming_step(self) -> str:
        """What the bring-up is doing or waiting for (progress and error messages)."""
        step = self._current()
        return self._phase if step is None else step.describe()

    def is_armed(self) -> bool:
        return (
            self._phase == "armed"
            and self.feedback.state == OPERATION_ENABLED
            and self._hb_lost is None
            and not self._rebooted
            and not (self.emcy is not None and self.emcy.code != 0)
        )

    def _error_list(self) -> list[str]:
        out: list[str] = []
        if self.emcy is not None and self.emcy.code != 0:
            out.append(self.emcy.text())
        if self.feedback.state in (FAULT, FAULT_REACTION_ACTIVE):
            out.append(self.feedback.state)
        return out

    def fault(self) -> str | None:
        parts: list[str] = []
        if self._error is not None:
            parts.append(self._error)
        if self.emcy is not None and self.emcy.code != 0:
            parts.append(self.emcy.text())
        state = self.feedback.state
        sw = self.statusword
        sw_text = f"{state} (statusword 0x{sw:04X})" if sw is not None else state
        if state in (FAULT, FAULT_REACTION_ACTIVE):
            parts.append(sw_text)
        elif self._was_enabled and state != OPERATION_ENABLED:
            parts.append(f"left OPERATION ENABLED: {sw_text}")
        if parts and self._error is None and (self.emcy is None or self.emcy.code == 0):
            # The drive stopped but its EMCY was reset or never seen: say the last one known.
            if self.last_error is not None:
                parts.append(f"last {self.last_error.text()}")
            elif self.error_code:
                parts.append(f"error code 0x{self.error_code:04X} {emcy_text(self.error_code)}")
        if self._rebooted:
            parts.append("rebooted (boot-up message): its configuration is lost")
        if self._hb_lost is not None:
            parts.append(self._hb_lost)
        elif (self._phase == "armed" and self.nmt_state is not None
              and self.nmt_state != NMT_OPERATIONAL and not self._rebooted):
            name = NMT_STATE_NAMES.get(self.nmt_state, f"0x{self.nmt_state:02X}")
            parts.append(f"NMT state {name} (expected OPERATIONAL)")
        if not parts:
            return None
        return f"node {self.node_id}: " + "; ".join(parts)

    # -- bring-up --------------------------------------------------------------------------

    def _current(self) -> _Step | None:
        if self._phase != "arming" or self._step >= len(self._steps):
            return None
        return self._steps[self._step]

    def _fail(self, text: str) -> None:
        self._error = text
        self._phase = "failed"
        self._sdo.close()
        self.feedback.armed = False

    def _build_steps(self, mode: str) -> list[_Step]:
        steps: list[_Step] = []
        if self.reset_communication:
            steps += [_Step("nmt", command=NMT_RESET_COMMUNICATION), _Step("bootup")]
        else:
            steps.append(_Step("nmt", command=NMT_PRE_OPERATIONAL))
        if self.check_rated_torque:
            steps.append(_read(OD_RATED_TORQUE, 0, "I", self._check_rated))
        target = MODE_CST if mode == "torque" else MODE_CSV
        steps.append(_write(OD_MODES, 0, "b", target))
        steps.append(_read(OD_MODES_DISPLAY, 0, "b",
                           lambda v: None if v == target else
                           f"0x6061:00 (modes of operation display) reads {v} after writing "
                           f"0x6060:00 = {target}"))
        rpdo = self._pdo_steps("RPDO", 1, self._layout)
        rpdo[-1].then = self._own_rpdo
        steps += rpdo
        steps += self._pdo_steps("TPDO", 1, TPDO1_STATUS_POSITION)
        steps += self._pdo_steps("TPDO", 2, TPDO2_VELOCITY_TORQUE)
        for number in (3, 4):  # TPDO3/4 off: no unread frames on every SYNC
            comm, _mapping = pdo_parameters("TPDO", number)
            cob = pdo_cob_id("TPDO", number, self.node_id)
            steps.append(_write(comm, 1, "I", PDO_INVALID | cob, optional=True))
        steps += [_Step("sdo", write) for write in interpolation_period_writes(self.control_period)]
        steps.append(_write(OD_CYCLE_PERIOD, 0, "I", round(self.control_period * 1e6),
                            optional=True))
        steps.append(_write(OD_HEARTBEAT_TIME, 0, "H", self.heartbeat_ms,
                            then=self._watch_heartbeat))
        if self.max_torque_permille is not None:
            steps.append(_write(OD_MAX_TORQUE, 0, "H", self.max_torque_permille))
        steps.append(_read(OD_ERROR_CODE, 0, "H", self._note_error_code))
        steps.append(_Step("nmt", command=NMT_START))
        steps.append(_Step("enable"))
        return steps

    def _pdo_steps(self, kind: str, number: int, layout: PdoLayout) -> list[_Step]:
        """CiA 301's order: invalidate, transmission type, clear, entries, count, validate."""
        comm, mapping = pdo_parameters(kind, number)
        cob = pdo_cob_id(kind, number, self.node_id)
        steps = [
            _write(comm, 1, "I", PDO_INVALID | cob),
            _write(comm, 2, "B", PDO_SYNC_EVERY),
            _write(mapping, 0, "B", 0),
        ]
        for k, value in enumerate(layout.mapping_values(), start=1):
            steps.append(_write(mapping, k, "I", value))
        steps.append(_write(mapping, 0, "B", len(layout.entries)))
        steps.append(_write(comm, 1, "I", cob))
        return steps

    def _check_rated(self, value: int) -> str | None:
        expected = self.scaling.rated_torque_mnm
        if abs(value - expected) > 0.5:
            return (f"0x6076:00 (motor rated torque) reads {value} mN m but the scaling says "
                    f"{expected:g} mN m: every torque would be off by {value / expected:.3g}x")
        return None

    def _own_rpdo(self, _now: float) -> None:
        self._rpdo_ours = True

    def _note_error_code(self, value: int) -> str | None:
        self.error_code = value
        return None

    def _watch_heartbeat(self, now: float) -> None:
        if self.heartbeat_ms > 0 and self.heartbeat_timeout > 0:
            self._hb_watch = True
            self._hb_seen_at = now  # the first heartbeat is due one producer time from here

    def arm_frames(self, mode: str) -> list[can.Message]:
        """Start the bring-up into ``mode`` and return its first frames; :meth:`poll` sends the
        rest. Send :func:`sync_frame` every cycle meanwhile (the statusword comes on SYNC)."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self._reset()
        self.mode = mode
        self._layout = RPDO1_TORQUE if mode == "torque" else RPDO1_VELOCITY
        self._steps = self._build_steps(mode)
        self._phase = "arming"
        return self._sends()

    def _next(self) -> None:
        self._step += 1
        self._sdo.close()
        self._started_at = None

    def _sends(self, now: float | None = None) -> list[can.Message]:
        """Frames of the steps that can go now: NMT commands, the next SDO request (its answer
        timeout runs from ``now``, or from the next poll when sent outside one)."""
        out: list[can.Message] = []
        while (step := self._current()) is not None:
            if step.kind == "nmt":
                out.append(nmt_frame(step.command, self.node_id))
                self._next()
                continue
            if step.sdo is not None and self._sdo.transfer is None:
                out.append(self._sdo.start(step.sdo, now))
            break
        return out

    def poll(self, now: float) -> list[can.Message]:
        """Frames this driver wants sent now (the next bring-up step, retries, the 402
        controlword); also checks timeouts and the heartbeat. Call once per cycle."""
        if self._phase == "armed":
            self._check_heartbeat(now)
            return []
        step = self._current()
        if step is None:
            return []
        if step.sdo is not None:
            sdo = self._sdo
            if not sdo.done:
                again = sdo.poll(now)
                if sdo.error is not None:  # no answer after the last try
                    self._fail(sdo.error)
                return again
            # Answered (a refusal has failed the bring-up already, unless the step is optional
            # and the drive has no such object).
            if step.check is not None and sdo.value is not None:
                problem = step.check(sdo.value)
                if problem is not None:
                    self._fail(problem)
                    return []
            if step.then is not None:
                step.then(now)
            self._next()
            return self._sends(now)
        if step.kind == "bootup":
            if self._bootup_seen:
                self._next()
                return self._sends(now)
            if self._started_at is None:
                self._started_at = now
            elif now - self._started_at > self.boot_timeout:
                self._fail(f"no boot-up message (id 0x{self._id_heartbeat:03X}) within "
                           f"{self.boot_timeout:g} s of NMT reset communication (node missing, "
                           f"wrong node id or bitrate?)")
            return []
        return self._enable(now)

    def _enable(self, now: float) -> list[can.Message]:
        """One cycle of the 402 state machine: the controlword the state asks for."""
        if self._started_at is None:
            self._started_at = now
        state = self.feedback.state
        if self.statusword is not None and state == OPERATION_ENABLED:
            self._phase = "armed"
            self._was_enabled = True
            # PDOs flow only in NMT operational: that is the state now, whatever the last
            # heartbeat (perhaps the boot-up message) said.
            self.nmt_state = NMT_OPERATIONAL
            self.feedback.armed = self.is_armed()
            return []
        if now - self._started_at > self.enable_timeout:
            self._fail(self._enable_failure())
            return []
        if self.statusword is None:
            cw = CW_DISABLE_VOLTAGE  # state unknown until the first TPDO1: no torque
        elif state == FAULT:
            # A rising edge of bit 7 resets; hold each level two cycles so that a SYNC sees it.
            hold = 2.0 * self.control_period
            if self._cw_since is None or now - self._cw_since >= hold - 1e-9:
                cw = CW_DISABLE_VOLTAGE if self._cw & CW_FAULT_RESET else CW_FAULT_RESET
            else:
                cw = self._cw
        else:  # a step on; quick stop active, fault reaction, not ready: disable voltage first
            cw = ENABLE_PATH.get(state, CW_DISABLE_VOLTAGE)
        if cw != self._cw or self._cw_since is None:
            self._cw = cw
            self._cw_since = now
        return [self._rpdo(cw, 0)]

    def _enable_failure(self) -> str:
        within = f"{self.enable_timeout:g} s"
        if self.statusword is None:
            return (f"no statusword TPDO1 (id 0x{self._id_tpdo1:03X}) within {within} of NMT "
                    f"start: "
                    f"is SYNC (id 0x080) being sent every cycle?")
        state = self.feedback.state
        why = ""
        err = self.last_error
        if err is not None:
            why = f": {err.text()}"
        elif self.error_code:
            why = f": error code 0x{self.error_code:04X} {emcy_text(self.error_code)}"
        if state == FAULT:
            return f"stays in FAULT, fault reset refused for {within}{why}"
        return (f"did not reach OPERATION ENABLED within {within}: stuck in {state} "
                f"(statusword 0x{self.statusword:04X}){why}")

    def _check_heartbeat(self, now: float) -> None:
        if self._hb_count != self._hb_seen_count:
            self._hb_seen_count = self._hb_count
            self._hb_seen_at = now
        if not self._hb_watch or self._hb_lost is not None or self._hb_seen_at is None:
            return
        # Measured on the poll clock: heartbeats are noticed at the poll after their arrival.
        limit = self.heartbeat_timeout + self.heartbeat_ms * 1e-3
        if now - self._hb_seen_at > limit:
            self._hb_lost = (f"heartbeat lost: none for {now - self._hb_seen_at:.3g} s "
                             f"(producer time {self.heartbeat_ms} ms)")
            self.feedback.armed = False

    # -- sending ---------------------------------------------------------------------------

    def _rpdo(self, controlword: int, target: int) -> can.Message:
        return can.Message(arbitration_id=self._id_rpdo1, is_extended_id=False,
                           data=self._layout.pack(controlword, target))

    def command_frames(self, value: float) -> list[can.Message]:
        """RPDO1: controlword enable operation + the target (per-mille of the rated torque,
        INTEGER16; or velocity units, INTEGER32). Nothing while the bring-up runs (:meth:`poll`
        owns RPDO1 then) or after it failed."""
        mode, motor = self._setpoint(value)
        if self._phase != "armed":
            return []
        if mode == "torque":
            target = saturate("h", self.scaling.permille(motor))
        else:
            target = saturate("i", self.scaling.velocity_units(motor))
        return [self._rpdo(CW_ENABLE_OPERATION, target)]

    def disarm_frames(self) -> list[can.Message]:
        """Quick stop then disable voltage, by SDO so that they act without a SYNC, then NMT
        pre-operational. Once RPDO1 is mapped as ours, a quick-stop RPDO1 goes first: it
        replaces a pending enable-operation RPDO that a SYNC could otherwise apply later."""
        n = self.node_id
        out: list[can.Message] = []
        if self._rpdo_ours:
            out.append(self._rpdo(CW_QUICK_STOP, 0))
        out += [
            sdo_download_frame(n, OD_CONTROLWORD, 0, "H", CW_QUICK_STOP),
            sdo_download_frame(n, OD_CONTROLWORD, 0, "H", CW_DISABLE_VOLTAGE),
            nmt_frame(NMT_PRE_OPERATIONAL, n),
        ]
        if self._phase in ("arming", "armed"):
            self._phase = "disarmed"
        self._was_enabled = False  # leaving OPERATION ENABLED is asked for now, not a fault
        self.feedback.armed = False
        return out


__all__ = ["MODES", "Cia402Host"]
