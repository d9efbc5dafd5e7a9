"""One CiA 402 drive as the bus sees it, for the simulated plant (:class:`Cia402Device`)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can

if TYPE_CHECKING:
    from drivers.base import DriverDevice, DriverHost, SteppedArming

from ..canopen.emcy import EMCY_OVERSPEED, EMCY_SYNC_TIMEOUT, emcy_frame, error_register_for
from ..canopen.ids import COB_NMT, COB_RPDO, COB_SDO_REQUEST, check_node_id
from ..canopen.nmt import (
    NMT_BOOTUP,
    NMT_COMMAND_STATES,
    NMT_OPERATIONAL,
    NMT_PRE_OPERATIONAL_STATE,
    NMT_RESET_COMMUNICATION,
    NMT_RESET_NODE,
    NMT_STATE_NAMES,
    decode_nmt,
    heartbeat_frame,
)
from ..canopen.objects import (
    OD_COB_ID_SYNC,
    OD_CYCLE_PERIOD,
    OD_ERROR_HISTORY,
    OD_ERROR_REGISTER,
    OD_HEARTBEAT_TIME,
    OD_RESTORE,
    OD_STORE,
    RESTORE_SIGNATURE,
    STORE_SIGNATURE,
    PdoParameter,
    pdo_parameter,
    pdo_parameters,
)
from ..canopen.pdo import PDO_EVENT_DRIVEN, PDO_INVALID, PDO_MAX_ENTRIES, PdoEntry, PdoLayout
from ..canopen.sdo import (
    FORMATS,
    SDO_ABORT_LENGTH,
    SDO_ABORT_NO_OBJECT,
    SDO_ABORT_NO_SUBINDEX,
    SDO_ABORT_NOT_MAPPABLE,
    SDO_ABORT_PDO_LENGTH,
    SDO_ABORT_READ_ONLY,
    SDO_ABORT_STORE,
    SDO_ABORT_UNSUPPORTED_ACCESS,
    SDO_ABORT_VALUE_HIGH,
    SDO_ABORT_VALUE_LOW,
    SDO_ABORT_VALUE_RANGE,
    SDO_ABORT_WRITE_ONLY,
    SdoServer,
    decode_value,
    encode_value,
    saturate,
    sdo_frame,
    wrap_int32,
)
from ..device import DeviceBase
from ..wire import RATE_EPS, frame
from .host import Cia402Host
from .od import EDS_PATH, Obj, load_object_dictionary
from .profile import (
    CW_FAULT_RESET,
    DEVICE_CONTROL,
    FAULT,
    FAULT_REACTION_ACTIVE,
    MODE_CST,
    MODE_CSV,
    MODE_NONE,
    MODE_SUPPORT_BITS,
    NOT_READY_TO_SWITCH_ON,
    OD_CONTROLWORD,
    OD_ERROR_CODE,
    OD_INTERPOLATION_PERIOD,
    OD_MAX_TORQUE,
    OD_MODES,
    OD_MODES_DISPLAY,
    OD_POSITION_ACTUAL,
    OD_QUICK_STOP_OPTION,
    OD_RATED_TORQUE,
    OD_STATUSWORD,
    OD_SUPPORTED_MODES,
    OD_TARGET_TORQUE,
    OD_TARGET_VELOCITY,
    OD_TORQUE_ACTUAL,
    OD_VELOCITY_ACTUAL,
    OPERATION_ENABLED,
    QUICK_STOP_ACTIVE,
    STATUSWORD_BITS,
    SW_REMOTE,
    SWITCH_ON_DISABLED,
    Cia402Scaling,
    controlword_command,
)

# Live values, commands and the storage commands themselves are not parameters to store.
_NOT_STORED = frozenset({OD_ERROR_HISTORY, OD_STORE, OD_RESTORE, OD_CONTROLWORD, OD_MODES,
                         OD_TARGET_TORQUE, OD_TARGET_VELOCITY})
EMCY_DEFAULT_INJECTED = 0x2310  # continuous over-current: the fault injector's default


@dataclass
class _Pdo:
    """A PDO's configuration as compiled from its communication and mapping parameters."""

    number: int  # 1-4
    valid: bool = False
    can_id: int = 0
    trans_type: int = 255
    layout: PdoLayout | None = None
    pending: bytes | None = None  # RPDO received, waiting for the next SYNC
    sync_count: int = 0  # TPDO: SYNCs since the last transmission
    last_data: bytes | None = None  # TPDO: last transmitted payload
    last_time: float | None = None  # TPDO: last transmission time (event timer / inhibit)


class Cia402Device(DeviceBase):
    """One CiA 402 drive as the bus sees it, for the simulated plant.

    The object dictionary comes from ``eds`` (default ``drivers/cia402/hil_cia402.eds``). Emulated:

    * NMT slave: boot-up message on power-on (the first :meth:`tick` or frame) and after reset
      node / reset communication, then pre-operational; SDO in pre-operational and operational,
      PDOs in operational only, nothing but NMT and heartbeat in stopped. Leaving operational
      while enabled quick-stops the drive (as 0x6007 "quick stop" would);
    * SDO server: expedited and segmented download and upload, 0x1010 store ("save") and
      0x1011 restore ("load", at the next reset), 0x1003 error history (every EMCY, newest at
      sub 1; 0 to sub 0 clears it), aborts 0x06020000
      no object, 0x06090011 no sub-index, 0x06010002 read only, 0x06010001 write only,
      0x06070010 length, 0x06090031/32 above HighLimit / below LowLimit, 0x06090030 value range
      (unsupported mode, reserved transmission type, COB-ID changed while valid, mapping
      changed while the PDO is valid), 0x06040041 not mappable, 0x06040042 PDO too long,
      0x05040001 unknown command specifier, 0x08000020 store or restore without its signature;
    * PDOs as the master maps them (CiA 301 rules as CANopenNode applies them): synchronous
      RPDOs (type 0-240) act at the next SYNC, event-driven ones (254/255) at once; TPDOs of
      type 1-240 go every n-th SYNC, type 0 on SYNC when changed, 254/255 on change (inhibit
      time) and on the event timer; an RPDO shorter than its mapping: EMCY 0x8210;
    * the 402 state machine by controlword (level-triggered; fault reset on the rising edge of
      bit 7), modes 9 (CSV) and 10 (CST) per 0x6502, quick stop per 0x605A (5-8: stay in
      QUICK STOP ACTIVE, else to SWITCH ON DISABLED), 0x6072 max torque;
    * heartbeat at 0x1017 (``heartbeat_ms``: its stored value, which resets restore as they
      do a drive's saved parameters; None: the EDS's, 0 = none); SYNC monitoring: once a SYNC
      came in operational, no SYNC for ``sync_timeout_s`` (None: ``sync_timeout_factor``
      periods of 0x1006 as CANopenNode counts it, default 1.5; else of 0x60C2; 0 = off) sends
      EMCY 0x8100 and quick-stops an enabled drive (torque, or speed in CSV, to 0). A quick
      stop the drive raised itself is left only by an enable-operation command given anew, so a
      SYNC that comes back does not restore torque with the stale controlword;
    * faults: :meth:`inject_fault` (EMCY, 0x603F, 0x1001, FAULT REACTION ACTIVE -> FAULT;
      ``persistent`` refuses fault resets until :meth:`clear_fault`), overspeed beyond
      ``vel_limit_tolerance`` x ``vel_limit_turns_s`` (EMCY 0x8400), fault reset -> EMCY 0x0000.

    Not emulated: ramps (quick stop and disable act at once), SDO block transfers, node
    guarding, LSS, the 0x6007 / 0x605B-0x605E option codes' reactions (the objects are there
    to read and write), profile position/velocity/torque modes.
    """

    def __init__(
        self,
        node_id: int,
        *,
        increments_per_rev: float = 4096,
        velocity_units_per_rev_s: float = 60.0,
        rated_torque_mnm: float = 1000.0,
        torque_limit_nm: float = math.inf,
        vel_limit_turns_s: float = math.inf,
        vel_limit_tolerance: float = 1.2,
        sync_timeout_s: float | None = None,
        sync_timeout_factor: float = 1.5,
        heartbeat_ms: int | None = None,
        supported_modes: Iterable[int] = (MODE_CSV, MODE_CST),
        eds: str | Path = EDS_PATH,
    ) -> None:
        check_node_id(node_id)
        super().__init__(node_id, torque_limit_nm=torque_limit_nm,
                         vel_limit_turns_s=vel_limit_turns_s)
        if sync_timeout_s is not None and not (math.isfinite(sync_timeout_s)
                                               and sync_timeout_s >= 0):
            raise ValueError(f"sync_timeout_s must be >= 0 (0 = off), got {sync_timeout_s}")
        self.firmware = "cia402"  # what the plant reports as the driver's firmware
        self.scaling = Cia402Scaling(increments_per_rev, velocity_units_per_rev_s,
                                     rated_torque_mnm)
        self.vel_limit_tolerance = vel_limit_tolerance
        self.sync_timeout_s = sync_timeout_s
        # CANopenNode (CO_SYNC.c): periodTimeoutTime = 0x1006 / 2 * 3, a SYNC more than half a
        # period late is a timeout.
        if not (math.isfinite(sync_timeout_factor) and sync_timeout_factor >= 1.0):
            raise ValueError(f"sync_timeout_factor must be >= 1, got {sync_timeout_factor}")
        self.sync_timeout_factor = sync_timeout_factor
        modes = tuple(supported_modes)
        for m in modes:
            if m not in MODE_SUPPORT_BITS:
                raise ValueError(f"unknown CiA 402 mode {m}")
        self._support_bits = sum(MODE_SUPPORT_BITS[m] for m in set(modes))
        self.objects = load_object_dictionary(eds, node_id)
        self._sdo_server = SdoServer(self._sdo_read, self._sdo_write)
        self._factory = {key: obj.default for key, obj in self.objects.items()}
        if heartbeat_ms is not None:
            if not (isinstance(heartbeat_ms, int) and 0 <= heartbeat_ms <= 0xFFFF):
                raise ValueError(f"heartbeat_ms must be 0..65535 (0 = off), got {heartbeat_ms!r}")
            hb = self.objects.get((OD_HEARTBEAT_TIME, 0))
            if hb is not None:
                hb.default = heartbeat_ms  # the stored value: power-on and resets restore it
        self._persistent_fault: int | None = None
        self._power_on()

    # -- power, reset ----------------------------------------------------------------------

    def _power_on(self) -> None:
        self.values: dict[tuple[int, int], int | str | bytes] = {
            key: obj.default for key, obj in self.objects.items()
        }
        self._apply_overrides()
        self.nmt_state = NMT_BOOTUP  # until the boot-up message is out
        self._booted = False
        self.state = SWITCH_ON_DISABLED  # NOT READY -> SWITCH ON DISABLED happens at once
        self._cw_prev = 0
        self._qs_latched = False
        self.error_code = 0
        self.error_register = 0
        self._outbox: list[can.Message] = []
        self._sdo_server.reset()  # a transfer does not survive a reset
        self._last_sync: float | None = None
        self._sync_lost = False
        self._last_heartbeat: float | None = None
        self._compile_pdos()
        if self._persistent_fault is not None:
            self._raise_fault(self._persistent_fault)

    def _apply_overrides(self) -> None:
        """The constructor's settings, where the EDS has an object for them."""
        values = self.values
        values[(OD_RATED_TORQUE, 0)] = round(self.scaling.rated_torque_mnm)
        values[(OD_SUPPORTED_MODES, 0)] = self._support_bits
        if math.isfinite(self.torque_limit_nm):
            values[(OD_MAX_TORQUE, 0)] = saturate("H",
                                                  self.scaling.permille(self.torque_limit_nm))

    def _reset_communication(self) -> None:
        for key, obj in self.objects.items():
            if 0x1000 <= key[0] <= 0x1FFF:
                self.values[key] = obj.default
        self._compile_pdos()
        self._last_sync = None
        self._sync_lost = False

    def reboot(self) -> None:
        """Power cycle: defaults, SWITCH ON DISABLED, boot-up message at the next tick."""
        self._power_on()
        self.silent = False

    # -- faults ----------------------------------------------------------------------------

    def inject_fault(self, code: int, *, persistent: bool = False) -> None:
        """A drive fault with EMCY ``code`` (sent at the next tick). ``persistent``: the cause
        stays, so fault resets are refused (and a reboot faults again) until clear_fault()."""
        if not 0 < code <= 0xFFFF:
            raise ValueError(f"EMCY error code must be 0x0001..0xFFFF, got {code}")
        if persistent:
            self._persistent_fault = code
        self._raise_fault(code)

    def clear_fault(self) -> None:
        """The cause of a persistent fault is gone: the next fault reset succeeds."""
        self._persistent_fault = None

    def inject_error(self, code: int | None = None, *, persistent: bool = False) -> None:
        """:meth:`inject_fault` with EMCY ``code`` (default 0x2310, continuous over-current)."""
        self.inject_fault(code or EMCY_DEFAULT_INJECTED, persistent=persistent)

    def has_error(self) -> bool:
        return self.state in (FAULT, FAULT_REACTION_ACTIVE)

    def watchdog_expired(self) -> bool:
        """True after a SYNC timeout (0x603F = 0x8100)."""
        return self.error_code == EMCY_SYNC_TIMEOUT

    def watchdog_text(self) -> str:
        return (f"SYNC timeout (none for {self._sync_timeout():g} s): EMCY 0x8100, "
                f"{self.state}")

    def active(self) -> bool:
        """True in OPERATION ENABLED (a quick stop holds zero, but no longer drives)."""
        return self.state == OPERATION_ENABLED

    def status(self) -> dict[str, Any]:
        return {"drive_state": self.state,
                "nmt_state": NMT_STATE_NAMES.get(self.nmt_state, "unknown")}

    def _raise_fault(self, code: int) -> None:
        self.error_code = code
        self.error_register = error_register_for(code)
        if self.state != FAULT:
            self.state = FAULT_REACTION_ACTIVE
        self._emcy(code)

    def _emcy(self, code: int) -> None:
        register = self.error_register if code else 0
        self._send_emcy(code, register)

    def _send_emcy(self, code: int, register: int, timestamp: float = 0.0) -> None:
        """An EMCY out, its code (when not a reset) pushed onto 0x1003, newest first."""
        self._outbox.append(emcy_frame(self.node_id, code, register, timestamp=timestamp))
        if code and (OD_ERROR_HISTORY, 0) in self.values:
            depth = sum(1 for key in self.objects if key[0] == OD_ERROR_HISTORY) - 1
            history = [self._int(OD_ERROR_HISTORY, k) for k in range(1, depth + 1)]
            history = [code, *history[: depth - 1]]
            for k, value in enumerate(history, start=1):
                self.values[(OD_ERROR_HISTORY, k)] = value
            self.values[(OD_ERROR_HISTORY, 0)] = min(depth, self._int(OD_ERROR_HISTORY, 0) + 1)

    def _fault_reset(self) -> None:
        if self._persistent_fault is not None:
            return  # the cause is still there: stays in FAULT
        self.state = SWITCH_ON_DISABLED
        self.error_code = 0
        self.error_register = 0
        self._emcy(0)

    # -- 402 state machine -----------------------------------------------------------------

    def _quick_stop(self, *, latched: bool) -> None:
        option = self._int(OD_QUICK_STOP_OPTION, 0)
        if 5 <= option <= 8:
            self.state = QUICK_STOP_ACTIVE
            self._qs_latched = latched
        else:  # 0: disable drive function; 1-4: stop, then switch on disabled
            self.state = SWITCH_ON_DISABLED

    def _controlword(self, cw: int) -> None:
        prev, self._cw_prev = self._cw_prev, cw
        state = self.state
        if state == FAULT:
            if cw & CW_FAULT_RESET and not prev & CW_FAULT_RESET:
                self._fault_reset()
            return
        if state in (FAULT_REACTION_ACTIVE, NOT_READY_TO_SWITCH_ON):
            return
        command = controlword_command(cw)
        if command != "enable operation":
            self._qs_latched = False
        target = DEVICE_CONTROL.get((state, command))
        if target == QUICK_STOP_ACTIVE:
            self._quick_stop(latched=False)
        elif target == OPERATION_ENABLED and state == QUICK_STOP_ACTIVE and self._qs_latched:
            return  # a quick stop the drive raised itself waits for enable operation anew
        elif target is not None:
            self.state = target

    @property
    def statusword(self) -> int:
        return STATUSWORD_BITS[self.state] | SW_REMOTE

    def _int(self, index: int, sub: int) -> int:
        value = self.values.get((index, sub), 0)
        return value if isinstance(value, int) else 0

    # -- object access ---------------------------------------------------------------------

    def read(self, index: int, sub: int = 0) -> int | str | bytes:
        """An object's current value (live values for statusword, actual values, errors)."""
        if index == OD_STATUSWORD:
            return self.statusword
        if index == OD_MODES_DISPLAY:
            return self._int(OD_MODES, 0)
        if index == OD_POSITION_ACTUAL:
            inc = self.scaling.increments(self.turns)
            return wrap_int32(round(inc)) if math.isfinite(inc) else 0
        if index == OD_VELOCITY_ACTUAL:
            return saturate("i", self.scaling.velocity_units(self.turns_per_s))
        if index == OD_TORQUE_ACTUAL:
            return saturate("h", self.scaling.permille(self.torque_estimate))
        if index == OD_ERROR_CODE:
            return self.error_code
        if index == OD_ERROR_REGISTER:
            return self.error_register
        if index == OD_CONTROLWORD:
            return self._cw_prev
        return self.values[(index, sub)]

    def _check_write(self, index: int, sub: int, value: int) -> int | None:
        """The abort code a write of ``value`` gets beyond type and limits, or None."""
        if index == OD_STORE and value != STORE_SIGNATURE:
            return SDO_ABORT_STORE  # CiA 301: only "save" stores
        if index == OD_RESTORE and value != RESTORE_SIGNATURE:
            return SDO_ABORT_STORE
        if index == OD_ERROR_HISTORY and (sub != 0 or value != 0):
            return SDO_ABORT_VALUE_RANGE  # only 0 to sub 0: clear the history
        if index == OD_MODES:
            if value != MODE_NONE and not self._support_bits & MODE_SUPPORT_BITS.get(value, 0):
                return SDO_ABORT_VALUE_RANGE
        elif index == OD_COB_ID_SYNC:
            if value & 0x7FFFF800:  # bit 30 = produce SYNC: this drive does not
                return SDO_ABORT_VALUE_RANGE
        elif (record := pdo_parameter(index)) is not None:
            return self._check_pdo_write(record, sub, value)
        return None

    def _check_pdo_write(self, record: PdoParameter, sub: int, value: int) -> int | None:
        """:meth:`_check_write` of a PDO's communication or mapping parameter."""
        pdo = self._pdo(record)
        if not record.mapping:
            if sub == 1:
                valid = not value & PDO_INVALID
                can_id = value & 0x7FF
                if value & 0x3FFFF800:
                    return SDO_ABORT_VALUE_RANGE
                if valid and pdo.valid and can_id != pdo.can_id:
                    return SDO_ABORT_VALUE_RANGE  # the id may change only while invalid
                if valid and (can_id == 0 or pdo.layout is None):
                    return SDO_ABORT_VALUE_RANGE
            elif sub == 2 and 240 < value < 254:
                return SDO_ABORT_VALUE_RANGE  # reserved, or RTR-only (not emulated)
            return None
        if pdo.valid:
            return SDO_ABORT_VALUE_RANGE  # CiA 301: invalidate the PDO first
        rx = record.kind == "RPDO"
        if sub == 0:
            if value > PDO_MAX_ENTRIES:
                return SDO_ABORT_VALUE_RANGE
            bits = 0
            for k in range(1, value + 1):
                entry = PdoEntry.decode(self._int(record.index, k))
                if self._mappable(entry, rx) is None:
                    return SDO_ABORT_NOT_MAPPABLE
                bits += entry.bits
            if bits > 64:
                return SDO_ABORT_PDO_LENGTH
            return None
        if self._int(record.index, 0) != 0:
            return SDO_ABORT_VALUE_RANGE  # CiA 301: set sub 0 to 0 first
        if value and self._mappable(PdoEntry.decode(value), rx) is None:
            return SDO_ABORT_NOT_MAPPABLE
        return None

    def _mappable(self, entry: PdoEntry, rx: bool) -> str | None:
        """The struct format of a mapping entry, or None when it cannot be mapped."""
        obj = self.objects.get((entry.index, entry.subindex))
        if obj is None or obj.fmt is None or not obj.mappable:
            return None
        if (rx and not obj.writable) or (not rx and not obj.readable):
            return None
        if FORMATS[obj.fmt].size * 8 != entry.bits:
            return None
        return obj.fmt

    def _write(self, index: int, sub: int, value: int, now: float) -> None:
        """Store a value (checked already) with its side effects."""
        if index == OD_STORE:
            # Parameters survive resets and power cycles: the stored values become defaults.
            for key, obj in self.objects.items():
                if obj.writable and key[0] not in _NOT_STORED:
                    obj.default = self.values.get(key, obj.default)
            return
        if index == OD_RESTORE:
            # The factory values come back at the next reset, as CiA 301 has it.
            for key, obj in self.objects.items():
                obj.default = self._factory[key]
            return
        if index == OD_ERROR_HISTORY:
            for key in self.objects:
                if key[0] == OD_ERROR_HISTORY:
                    self.values[key] = 0
            return
        self.values[(index, sub)] = value
        if index == OD_CONTROLWORD:
            self._controlword(value)
        elif pdo_parameter(index) is not None:
            self._compile_pdos()
        elif index == OD_HEARTBEAT_TIME:
            self._last_heartbeat = now  # the first heartbeat one period from now
        elif index == OD_COB_ID_SYNC:
            self._sync_id = value & 0x7FF

    def _compile_pdos(self) -> None:
        self._sync_id = self._int(OD_COB_ID_SYNC, 0) & 0x7FF
        self._rpdos = [self._compile(k, True) for k in range(4)]
        self._tpdos = [self._compile(k, False) for k in range(4)]
        self._rpdo_by_id = {p.can_id: p for p in self._rpdos if p.valid}

    def _pdo(self, record: PdoParameter) -> _Pdo:
        """The compiled PDO a parameter record configures."""
        return (self._rpdos if record.kind == "RPDO" else self._tpdos)[record.number - 1]

    def _compile(self, k: int, rx: bool) -> _Pdo:
        comm, mapping = pdo_parameters("RPDO" if rx else "TPDO", k + 1)
        old = getattr(self, "_rpdos" if rx else "_tpdos", None)
        cob = self._int(comm, 1)
        pdo = _Pdo(k + 1, trans_type=self._int(comm, 2), can_id=cob & 0x7FF)
        objects: list[tuple[int, int, str]] = []
        for s in range(1, self._int(mapping, 0) + 1):
            entry = PdoEntry.decode(self._int(mapping, s))
            fmt = self._mappable(entry, rx)
            if fmt is None:
                objects = []
                break
            objects.append((entry.index, entry.subindex, fmt))
        pdo.layout = PdoLayout(objects) if objects else None
        pdo.valid = not cob & PDO_INVALID and pdo.layout is not None and pdo.can_id != 0
        if old is not None:  # keep transmission bookkeeping across unrelated writes
            prev = old[k]
            pdo.sync_count, pdo.last_data, pdo.last_time = (
                prev.sync_count, prev.last_data, prev.last_time)
        return pdo

    # -- bus -------------------------------------------------------------------------------

    def rx_filters(self) -> list[dict[str, int | bool]]:
        """python-can receive filters for what this drive listens to: NMT, SYNC, its SDO
        requests and its four RPDOs (the pre-defined ids; a master that moves an RPDO elsewhere
        needs a wider filter)."""
        n = self.node_id
        ids = (COB_NMT, self._sync_id, COB_SDO_REQUEST + n, *(base + n for base in COB_RPDO))
        return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]

    def _boot(self, now: float) -> None:
        """Power-on / reset: the boot-up message, then pre-operational."""
        self._booted = True
        self.nmt_state = NMT_PRE_OPERATIONAL_STATE
        self._last_heartbeat = now
        self._outbox.insert(0, heartbeat_frame(self.node_id, NMT_BOOTUP, now))

    def _flush(self, out: list[can.Message]) -> list[can.Message]:
        if self._outbox:
            out = self._outbox + out
            self._outbox = []
        return [] if self.silent else out

    def handle(self, msg: can.Message, now: float) -> list[can.Message]:
        if not self._booted:
            self._boot(now)
        if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
            return self._flush([])
        arb = msg.arbitration_id
        data = bytes(msg.data)
        out: list[can.Message] = []
        state = self.nmt_state
        if arb == COB_NMT:
            self._nmt(data, now)
        elif arb == self._sync_id:
            if state == NMT_OPERATIONAL:
                out = self._sync(data, now)
        elif arb == COB_SDO_REQUEST + self.node_id:
            if state in (NMT_PRE_OPERATIONAL_STATE, NMT_OPERATIONAL):
                reply = self._sdo(data, now)
                if reply is not None:
                    out = [sdo_frame(self.node_id, reply, response=True, timestamp=now)]
            else:
                self.ignored["sdo_stopped"] += 1
        elif arb in self._rpdo_by_id:
            if state == NMT_OPERATIONAL:
                self._rpdo(self._rpdo_by_id[arb], data, now)
            else:
                self.ignored["pdo_not_operational"] += 1
        return self._flush(out)

    def _nmt(self, data: bytes, now: float) -> None:
        if len(data) != 2:
            self.ignored["nmt_dlc"] += 1
            return
        command, node = decode_nmt(data)
        if node not in (0, self.node_id):
            return
        was_operational = self.nmt_state == NMT_OPERATIONAL
        if command in NMT_COMMAND_STATES:
            self.nmt_state = NMT_COMMAND_STATES[command]
        elif command == NMT_RESET_NODE:
            silent = self.silent
            self._power_on()
            self.silent = silent
            self._boot(now)
            return
        elif command == NMT_RESET_COMMUNICATION:
            self._reset_communication()
            if self.state == OPERATION_ENABLED:
                self._quick_stop(latched=True)
            self._boot(now)
            return
        else:
            self.ignored["nmt_command"] += 1
            return
        if was_operational and self.nmt_state != NMT_OPERATIONAL:
            for pdo in self._rpdos:
                pdo.pending = None
            self._last_sync = None
            if self.state == OPERATION_ENABLED:
                self._quick_stop(latched=True)  # communication lost its PDOs: stop

    def _sync(self, data: bytes, now: float) -> list[can.Message]:
        if len(data) > 1:
            self.ignored["sync_dlc"] += 1
            self._emcy_once(0x8240)
            return []
        self._last_sync = now
        if self._sync_lost:
            self._sync_lost = False
            if self.state != FAULT and self.error_code == EMCY_SYNC_TIMEOUT:
                self.error_code = 0
                self.error_register = 0
                self._emcy(0)
        # Actuate the RPDOs received since the last SYNC, then sample and send the TPDOs.
        for pdo in self._rpdos:
            if pdo.valid and pdo.pending is not None and pdo.trans_type <= 240:
                pending, pdo.pending = pdo.pending, None
                self._apply_rpdo(pdo, pending)
        out: list[can.Message] = []
        for pdo in self._tpdos:
            if not pdo.valid or pdo.layout is None or pdo.trans_type > 240:
                continue
            payload = self._tpdo_payload(pdo.layout)
            if pdo.trans_type == 0:
                if payload == pdo.last_data:
                    continue
            else:
                pdo.sync_count += 1
                if pdo.sync_count < pdo.trans_type:
                    continue
                pdo.sync_count = 0
            pdo.last_data = payload
            pdo.last_time = now
            out.append(frame(pdo.can_id, payload, now))
        return out

    def _emcy_once(self, code: int) -> None:
        self._send_emcy(code, error_register_for(code))

    def _rpdo(self, pdo: _Pdo, data: bytes, now: float) -> None:
        layout = pdo.layout
        if layout is None:
            return
        if len(data) < layout.size:
            self.ignored["rpdo_short"] += 1
            self._emcy_once(0x8210)
            return
        if pdo.trans_type <= 240:
            pdo.pending = data[: layout.size]  # the newest wins; acts at the next SYNC
        else:
            self._apply_rpdo(pdo, data[: layout.size])

    def _apply_rpdo(self, pdo: _Pdo, data: bytes) -> None:
        layout = pdo.layout
        if layout is None:
            return
        controlword: int | None = None
        for entry, value in zip(layout.entries, layout.unpack(data)):
            if entry.index == OD_CONTROLWORD:
                controlword = value
                self.values[(entry.index, entry.subindex)] = value
            elif entry.index == OD_MODES and value != MODE_NONE and not (
                self._support_bits & MODE_SUPPORT_BITS.get(value, 0)
            ):
                self.ignored["rpdo_mode"] += 1
            else:
                self.values[(entry.index, entry.subindex)] = value
        if controlword is not None:  # the targets are in place before the state changes
            self._controlword(controlword)

    def _tpdo_payload(self, layout: PdoLayout) -> bytes:
        values = [self.read(e.index, e.subindex) for e in layout.entries]
        return layout.pack(*values)

    # -- SDO server ------------------------------------------------------------------------

    def _sdo(self, data: bytes, now: float) -> bytes | None:
        if len(data) != 8:
            self.ignored["sdo_dlc"] += 1
            return None
        return self._sdo_server.handle(data, now)

    def _lookup(self, index: int, sub: int) -> Obj | int:
        obj = self.objects.get((index, sub))
        if obj is not None:
            return obj
        if any(key[0] == index for key in self.objects):
            return SDO_ABORT_NO_SUBINDEX
        return SDO_ABORT_NO_OBJECT

    def _sdo_read(self, index: int, sub: int) -> bytes | int:
        """An object's value as the SDO server sends it, or the abort code."""
        obj = self._lookup(index, sub)
        if isinstance(obj, int):
            return obj
        if not obj.readable:
            return SDO_ABORT_WRITE_ONLY
        value = self.read(index, sub)
        if obj.fmt is not None:
            return encode_value(obj.fmt, int(value))
        return value.encode("ascii") if isinstance(value, str) else (
            value if isinstance(value, bytes) else b"")

    def _sdo_write(self, index: int, sub: int, payload: bytes, exact: bool,
                   now: float) -> int | None:
        """A downloaded value stored with its checks and side effects; None or the abort."""
        obj = self._lookup(index, sub)
        if isinstance(obj, int):
            return obj
        if not obj.writable:
            return SDO_ABORT_READ_ONLY
        if obj.fmt is None:
            if not exact:
                return SDO_ABORT_UNSUPPORTED_ACCESS
            self.values[(index, sub)] = payload.decode("ascii", "replace")
            return None
        size = FORMATS[obj.fmt].size
        if not exact:
            payload = payload[:size]
        if len(payload) != size:
            return SDO_ABORT_LENGTH
        value = decode_value(obj.fmt, payload)
        if obj.high is not None and value > obj.high:
            return SDO_ABORT_VALUE_HIGH
        if obj.low is not None and value < obj.low:
            return SDO_ABORT_VALUE_LOW
        code = self._check_write(index, sub, value)
        if code is not None:
            return code
        self._write(index, sub, value, now)
        return None

    # -- timers ----------------------------------------------------------------------------

    def _sync_timeout(self) -> float:
        if self.sync_timeout_s is not None:
            return self.sync_timeout_s
        period_us = self._int(OD_CYCLE_PERIOD, 0)
        k = self.sync_timeout_factor
        if period_us > 0:
            return k * period_us * 1e-6
        value = self._int(OD_INTERPOLATION_PERIOD, 1)
        index = self._int(OD_INTERPOLATION_PERIOD, 2)
        return k * value * 10.0**index if value > 0 else 0.0

    def tick(self, now: float) -> list[can.Message]:
        if not self._booted:
            self._boot(now)
        if self.state == FAULT_REACTION_ACTIVE:
            self.state = FAULT  # the reaction (stop, power off) takes no time here
        out: list[can.Message] = []
        if self.nmt_state == NMT_OPERATIONAL:
            self._check_sync(now)
            out = self._event_tpdos(now)
        if self.state == OPERATION_ENABLED:
            self._check_overspeed()
        period = self._int(OD_HEARTBEAT_TIME, 0) * 1e-3
        last = self._last_heartbeat
        if period > 0 and (last is None or now - last >= period - RATE_EPS):
            self._last_heartbeat = now
            out.append(heartbeat_frame(self.node_id, self.nmt_state, now))
        return self._flush(out)

    def _check_sync(self, now: float) -> None:
        last = self._last_sync
        timeout = self._sync_timeout()
        if self._sync_lost or last is None or timeout <= 0 or now - last <= timeout:
            return
        self._sync_lost = True
        if self.state != FAULT:
            self.error_code = EMCY_SYNC_TIMEOUT
            self.error_register = error_register_for(EMCY_SYNC_TIMEOUT)
        self._send_emcy(EMCY_SYNC_TIMEOUT, error_register_for(EMCY_SYNC_TIMEOUT), now)
        if self.state == OPERATION_ENABLED:
            self._quick_stop(latched=True)

    def _check_overspeed(self) -> None:
        limit = self.vel_limit_turns_s
        if not math.isfinite(limit):
            return
        vel = self.turns_per_s
        if math.isfinite(vel) and abs(vel) <= self.vel_limit_tolerance * limit:
            return
        self._raise_fault(EMCY_OVERSPEED)

    def _event_tpdos(self, now: float) -> list[can.Message]:
        out: list[can.Message] = []
        for k, pdo in enumerate(self._tpdos):
            if not pdo.valid or pdo.layout is None or pdo.trans_type not in PDO_EVENT_DRIVEN:
                continue
            comm = pdo_parameters("TPDO", k + 1)[0]
            inhibit = self._int(comm, 3) * 1e-4
            timer = self._int(comm, 5) * 1e-3
            last = pdo.last_time
            if last is not None and now - last < inhibit - RATE_EPS:
                continue
            payload = self._tpdo_payload(pdo.layout)
            due = timer > 0 and (last is None or now - last >= timer - RATE_EPS)
            if due or payload != pdo.last_data:
                pdo.last_data = payload
                pdo.last_time = now
                out.append(frame(pdo.can_id, payload, now))
        return out

    # -- physics interface -----------------------------------------------------------------

    def motor_command(self) -> tuple[str, float]:
        state = self.state
        mode = self._int(OD_MODES, 0)
        if state == QUICK_STOP_ACTIVE:
            if mode == MODE_CST:
                return ("torque", 0.0)
            if mode == MODE_CSV:
                return ("velocity", 0.0)
            return ("idle", 0.0)
        if state != OPERATION_ENABLED:
            return ("idle", 0.0)
        if mode == MODE_CST:
            permille = self._int(OD_TARGET_TORQUE, 0)
            limit = self._int(OD_MAX_TORQUE, 0)
            permille = max(-limit, min(limit, permille))
            torque = self.scaling.torque_nm(permille)
            lim = self.torque_limit_nm
            return ("torque", max(-lim, min(lim, torque)))
        if mode == MODE_CSV:
            vel = self.scaling.turns_per_s(self._int(OD_TARGET_VELOCITY, 0))
            lim = self.vel_limit_turns_s
            return ("velocity", max(-lim, min(lim, vel)))
        return ("idle", 0.0)


if TYPE_CHECKING:
    # mypy proves the classes satisfy the protocols of drivers.base.
    def _conforms(
        host: Cia402Host, device: Cia402Device
    ) -> tuple[DriverHost, SteppedArming, DriverDevice]:
        return host, host, device


__all__ = ["EMCY_DEFAULT_INJECTED", "Cia402Device"]
