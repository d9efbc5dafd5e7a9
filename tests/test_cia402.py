"""drivers.cia402: wire layouts against frames written out by hand, our host against our emulated
drive on python-can's virtual bus.

Every expected frame is spelled out from CiA 301 / 402 (little-endian; COB-ID = function code +
node id; expedited SDO command bytes 0x2F / 0x2B / 0x23 for 1 / 2 / 4 bytes, 0x40 upload, 0x60
download answer, 0x4F / 0x4B / 0x43 upload answers, 0x80 abort), never produced by the codec.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Iterable
from pathlib import Path

import can
import pytest
import yaml
from frames import MIRRORED_GEARED, PLAIN, frame
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.base import DriverError, WheelMount
from drivers.canopen import nmt
from drivers.cia402 import (
    MODE_CSV,
    OPERATION_ENABLED,
    QUICK_STOP_ACTIVE,
    SWITCH_ON_DISABLED,
    Cia402Device,
    Cia402Host,
    Cia402Scaling,
    CodecError,
    PdoEntry,
    decode_emcy,
    decode_heartbeat,
    decode_sdo,
    encode_sdo_abort,
    encode_sdo_download,
    encode_sdo_upload_request,
    encode_sdo_upload_response,
    interpolation_period,
    nmt_frame,
    sdo_frame,
    statusword_state,
    sync_frame,
)
from hil import config
from hil.config import ConfigError

PERIOD = 0.005
ROOT = Path(__file__).resolve().parent.parent


def wire(msgs: Iterable[can.Message]) -> list[tuple[int, str]]:
    out = []
    for m in msgs:
        assert not m.is_extended_id and not m.is_remote_frame
        assert m.dlc == len(m.data)
        out.append((m.arbitration_id, bytes(m.data).hex()))
    return out


def host(node: int = 5, mount: WheelMount = PLAIN, **kw: object) -> Cia402Host:
    args: dict[str, object] = {"increments_per_rev": 4096, "rated_torque_mnm": 1000}
    args.update(kw)
    return Cia402Host(node, mount, **args)  # type: ignore[arg-type]


class Rig:
    """Host and emulated drive on one virtual bus, on a simulated clock, as the bridge drives
    them: per cycle poll() + command frames, then SYNC; the drive answers; the host drains.
    A third bus records all traffic."""

    def __init__(self, host: Cia402Host, device: Cia402Device | None) -> None:
        channel = f"cia402-{uuid.uuid4()}"
        opts = {"interface": "virtual", "channel": channel, "preserve_timestamps": True}
        self.host, self.device = host, device
        self.hbus = can.Bus(**opts)
        self.dbus = can.Bus(**opts)
        self.sniffer = can.Bus(**opts)
        self.now = 0.0
        self.sync = True
        self.traffic: list[can.Message] = []

    def close(self) -> None:
        for b in (self.hbus, self.dbus, self.sniffer):
            b.shutdown()

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _send(self, bus: can.BusABC, msgs: Iterable[can.Message]) -> None:
        for m in msgs:
            m.timestamp = self.now
            bus.send(m)

    def _record(self) -> None:
        while (m := self.sniffer.recv(0)) is not None:
            self.traffic.append(m)

    def exchange(self, frames: Iterable[can.Message]) -> None:
        self._send(self.hbus, frames)
        if self.device is not None:
            while (m := self.dbus.recv(0)) is not None:
                self._send(self.dbus, self.device.handle(m, self.now))
            self._send(self.dbus, self.device.tick(self.now))
        while (m := self.hbus.recv(0)) is not None:
            self.host.handle(m)
        self._record()

    def cycle(self, command: float | None = None) -> None:
        self.now += PERIOD
        frames = self.host.poll(self.now)
        if command is not None and self.host.arming_done():
            frames += self.host.command_frames(command)
        if self.sync:
            frames.append(sync_frame())
        self.exchange(frames)

    def arm(self, mode: str = "torque", max_cycles: int = 400) -> int:
        self.exchange(self.host.arm_frames(mode))
        for k in range(max_cycles):
            if self.host.arming_done() or self.host.arm_error() is not None:
                return k
            self.cycle()
        raise AssertionError(f"bring-up still running: {self.host.arming_step()}")

    def arm_refusal(self, mode: str = "torque") -> str:
        """Arms; the bring-up must end in an error, which is returned."""
        self.arm(mode)
        error = self.host.arm_error()
        assert error is not None, "armed"
        return error

    def sent_by_host(self, start: int = 0) -> list[tuple[int, str]]:
        n = self.host.node_id
        return [(m.arbitration_id, bytes(m.data).hex()) for m in self.traffic[start:]
                if m.arbitration_id in (0x000, 0x600 + n, 0x200 + n)]

    def emcys(self) -> list[str]:
        n = self.host.node_id
        return [bytes(m.data).hex() for m in self.traffic if m.arbitration_id == 0x80 + n]


@pytest.fixture
def rig() -> Iterable[Rig]:
    with Rig(host(5, MIRRORED_GEARED, rated_torque_mnm=500),
             Cia402Device(5, increments_per_rev=4096, rated_torque_mnm=500)) as r:
        yield r


# --- codec, byte for byte --------------------------------------------------------------------


def test_nmt_and_sync_frames_literal() -> None:
    assert wire([nmt_frame(nmt.NMT_START, 5)]) == [(0x000, "0105")]
    assert wire([nmt_frame(nmt.NMT_STOP, 5)]) == [(0x000, "0205")]
    assert wire([nmt_frame(nmt.NMT_PRE_OPERATIONAL, 5)]) == [(0x000, "8005")]
    assert wire([nmt_frame(nmt.NMT_RESET_NODE, 5)]) == [(0x000, "8105")]
    assert wire([nmt_frame(nmt.NMT_RESET_COMMUNICATION, 0)]) == [(0x000, "8200")]
    assert wire([sync_frame()]) == [(0x080, "")]
    assert wire([sync_frame(3)]) == [(0x080, "03")]


def test_sdo_expedited_requests_literal() -> None:
    # 0x6060:00 = 10, one byte: command 0x2F (ccs 1, n = 3, e = 1, s = 1)
    msg = sdo_frame(5, encode_sdo_download(0x6060, 0, b"\x0a"))
    assert wire([msg]) == [(0x605, "2f6060000a000000")]
    # 0x1017:00 = 100 ms, two bytes: 0x2B
    assert encode_sdo_download(0x1017, 0, b"\x64\x00").hex() == "2b17100064000000"
    # 0x1400:01 = 0x80000205, four bytes: 0x23
    assert encode_sdo_download(0x1400, 1, b"\x05\x02\x00\x80").hex() == "2300140105020080"
    assert encode_sdo_upload_request(0x6041, 0).hex() == "4041600000000000"
    assert wire([sdo_frame(5, bytes(8), response=True)]) == [(0x585, "0000000000000000")]
    with pytest.raises(ValueError):
        encode_sdo_download(0x6040, 0, b"")


def test_sdo_responses_and_abort_literal() -> None:
    up = decode_sdo(bytes.fromhex("4b41600037020000"))  # upload answer, 2 bytes
    assert (up.command, up.index, up.subindex, up.data) == (2, 0x6041, 0, b"\x37\x02")
    assert encode_sdo_upload_response(0x6041, 0, b"\x37\x02").hex() == "4b41600037020000"
    assert encode_sdo_upload_response(0x1000, 0, bytes.fromhex("92010200")).hex() == (
        "4300100092010200")
    assert encode_sdo_abort(0x6060, 0, 0x06090030).hex() == "8060600030000906"
    ab = decode_sdo(bytes.fromhex("8060600030000906"))
    assert (ab.command, ab.index, ab.abort_code) == (4, 0x6060, 0x06090030)
    with pytest.raises(CodecError):
        decode_sdo(b"\x60\x00")


def test_statusword_states() -> None:
    assert statusword_state(0x0627) == OPERATION_ENABLED
    assert statusword_state(0x0250) == SWITCH_ON_DISABLED
    assert statusword_state(0x0231) == "READY TO SWITCH ON"
    assert statusword_state(0x0233) == "SWITCHED ON"
    assert statusword_state(0x0217) == QUICK_STOP_ACTIVE  # bit 5 clear
    assert statusword_state(0x021F) == "FAULT REACTION ACTIVE"
    assert statusword_state(0x0218) == "FAULT"
    assert statusword_state(0x0000) == "NOT READY TO SWITCH ON"
    assert statusword_state(0x0001) == "UNKNOWN"


def test_emcy_heartbeat_and_mapping_literal() -> None:
    e = decode_emcy(bytes.fromhex("1032050000000000"))
    assert (e.code, e.register) == (0x3210, 0x05)
    assert e.text() == "EMCY 0x3210 DC link over-voltage (error register 0x05)"
    assert decode_heartbeat(b"\x05") == 5
    assert decode_heartbeat(b"\xff") == 0x7F  # the node-guarding toggle bit is not state
    assert PdoEntry(0x6040, 0, 16).encode() == 0x60400010
    assert PdoEntry(0x60FF, 0, 32).encode() == 0x60FF0020
    assert PdoEntry.decode(0x60770010) == PdoEntry(0x6077, 0, 16)
    assert interpolation_period(0.005) == (5, -3)
    assert interpolation_period(0.0025) == (25, -4)
    assert interpolation_period(0.01) == (10, -3)


def test_rx_filters() -> None:
    ids = [f["can_id"] for f in host(5).rx_filters()]
    assert ids == [0x085, 0x185, 0x285, 0x585, 0x705]
    assert all(f["can_mask"] == 0x7FF and f["extended"] is False for f in host(5).rx_filters())
    ids = [f["can_id"] for f in Cia402Device(5).rx_filters()]
    assert ids == [0x000, 0x080, 0x605, 0x205, 0x305, 0x405, 0x505]


def test_host_offers_stepped_arming() -> None:
    from drivers.base import SteppedArming
    from drivers.odrive import OdriveHost

    assert isinstance(host(5), SteppedArming)
    assert not isinstance(OdriveHost(1, PLAIN), SteppedArming)  # arms with arm_frames alone


def test_scaling_and_argument_checks() -> None:
    s = Cia402Scaling(4096, 60.0, 500)
    assert s.turns(10240) == 2.5 and s.turns_per_s(-60) == -1.0
    assert s.torque_nm(200) == pytest.approx(0.1) and s.permille(0.25) == pytest.approx(500)
    for bad in (0, -1, math.nan, math.inf):
        with pytest.raises(ValueError):
            Cia402Scaling(bad)
    with pytest.raises(ValueError):
        host(0)
    with pytest.raises(ValueError):
        host(128)
    with pytest.raises(ValueError):
        host(5, control_period=0.0000001)
    with pytest.raises(ValueError):
        host(5).arm_frames("position")
    with pytest.raises(DriverError):
        host(5).command_frames(1.0)


# --- feedback decoding, hand-written frames --------------------------------------------------


def test_tpdo_feedback_hand_written() -> None:
    cia402 = host(5, MIRRORED_GEARED, rated_torque_mnm=500)
    # TPDO1: statusword 0x0237 (operation enabled), position 10240 increments = 2.5 turns
    assert cia402.handle(frame(0x185, "3702002800 00".replace(" ", ""), stamp=1.0))
    assert cia402.feedback.state == OPERATION_ENABLED
    assert cia402.feedback.angle == pytest.approx(-2.5 * 2 * math.pi / 2)
    assert cia402.feedback.stamp is None  # TPDO2 not seen yet: no complete feedback
    # TPDO2: velocity -60 rpm = -1 turn/s (0xFFFFFFC4), torque 200 per-mille of 0.5 N m
    assert cia402.handle(frame(0x285, "c4ffffffc800", stamp=1.001))
    assert cia402.feedback.speed == pytest.approx(math.pi)  # mirrored: -(-1 turn/s) * 2 pi / 2
    assert cia402.feedback.torque == pytest.approx(-0.1 * 2)
    assert cia402.feedback.stamp == 1.0  # the older of the two
    assert not cia402.is_armed()  # operation enabled, but not brought up by us


def test_position_wraps_at_int32() -> None:
    cia402 = host(5, increments_per_rev=1000)
    cia402.handle(frame(0x185, "3702" + "fe ff ff 7f".replace(" ", "")))  # 2^31 - 2
    cia402.handle(frame(0x185, "3702" + "02 00 00 80".replace(" ", "")))  # wrapped: -2^31 + 2
    turns = (2**31 + 2) / 1000  # four increments further, not 2^32 back
    assert cia402.feedback.angle == pytest.approx(turns * 2 * math.pi)


def test_emcy_and_heartbeat_reach_fault() -> None:
    cia402 = host(5)
    assert cia402.fault() is None
    assert cia402.handle(frame(0x085, "1032050000000000"))
    assert cia402.fault() == "node 5: EMCY 0x3210 DC link over-voltage (error register 0x05)"
    assert cia402.feedback.errors == ["EMCY 0x3210 DC link over-voltage (error register 0x05)"]
    assert cia402.handle(frame(0x085, "0000000000000000"))  # error reset
    assert cia402.fault() is None and cia402.feedback.errors == []
    assert cia402.handle(frame(0x705, "7f", stamp=2.0))
    assert cia402.nmt_state == nmt.NMT_PRE_OPERATIONAL_STATE
    assert cia402.feedback.heartbeat_stamp == 2.0
    assert cia402.handle(frame(0x185, "1802" + "00000000"))  # statusword 0x0218: fault
    assert cia402.fault() == "node 5: FAULT (statusword 0x0218); last EMCY 0x3210 DC link " \
        "over-voltage (error register 0x05)"


def test_rejected_frames_are_counted() -> None:
    cia402 = host(5)
    assert not cia402.handle(frame(0x186, "3702000000 00".replace(" ", "")))  # node 6
    assert not cia402.handle(frame(0x185, "3702"))  # too short
    assert not cia402.handle(frame(0x185, "", rtr=True))
    assert not cia402.handle(frame(0x185, "370200000000", ext=True))
    assert not cia402.handle(frame(0x585, "6060600000000000"))  # no SDO request open
    assert not cia402.handle(frame(0x385, "00"))  # TPDO3: not ours to read
    assert cia402.rejected == {"other_node": 1, "dlc": 1, "rtr": 1, "extended_id": 1,
                          "sdo_unexpected": 1, "not_feedback": 1}


# --- bring-up against the emulated drive ------------------------------------------------------


def test_bring_up_sequence_literal(rig: Rig) -> None:
    cycles = rig.arm("torque")
    assert rig.host.arm_error() is None and rig.host.arming_done() and rig.host.is_armed()
    assert cycles < 60  # one SDO per 5 ms cycle: well inside a second
    n5 = 0x605
    assert rig.sent_by_host()[:33] == [
        (0x000, "8005"),  # NMT pre-operational
        (n5, "4076600000000000"),  # read 0x6076 rated torque
        (n5, "2f6060000a000000"),  # 0x6060 = 10 (cyclic synchronous torque)
        (n5, "4061600000000000"),  # read 0x6061 back
        (n5, "2300140105020080"),  # RPDO1 COB-ID 0x205, invalid
        (n5, "2f00140201000000"),  # RPDO1 transmission type 1
        (n5, "2f00160000000000"),  # RPDO1 mapping: count 0
        (n5, "2300160110004060"),  # 0x6040:00, 16 bits
        (n5, "2300160210007160"),  # 0x6071:00, 16 bits
        (n5, "2f00160002000000"),  # count 2
        (n5, "2300140105020000"),  # RPDO1 valid
        (n5, "2300180185010080"),  # TPDO1 COB-ID 0x185, invalid
        (n5, "2f00180201000000"),
        (n5, "2f001a0000000000"),
        (n5, "23001a0110004160"),  # 0x6041:00, 16 bits
        (n5, "23001a0220006460"),  # 0x6064:00, 32 bits
        (n5, "2f001a0002000000"),
        (n5, "2300180185010000"),
        (n5, "2301180185020080"),  # TPDO2 COB-ID 0x285, invalid
        (n5, "2f01180201000000"),
        (n5, "2f011a0000000000"),
        (n5, "23011a0120006c60"),  # 0x606C:00, 32 bits
        (n5, "23011a0210007760"),  # 0x6077:00, 16 bits
        (n5, "2f011a0002000000"),
        (n5, "2301180185020000"),
        (n5, "2302180185030080"),  # TPDO3 off
        (n5, "2303180185040080"),  # TPDO4 off
        (n5, "2fc2600105000000"),  # 0x60C2:01 = 5
        (n5, "2fc26002fd000000"),  # 0x60C2:02 = -3: 5 ms
        (n5, "2306100088130000"),  # 0x1006 = 5000 us
        (n5, "2b17100064000000"),  # 0x1017 = 100 ms
        (n5, "403f600000000000"),  # read 0x603F error code
        (0x000, "0105"),  # NMT start
    ]
    # Then the 402 state machine by controlword in RPDO1, one command per state seen (the SYNC
    # right after NMT start already brought the statusword: switch on disabled).
    rpdos = [d for i, d in rig.sent_by_host() if i == 0x205]
    assert list(dict.fromkeys(rpdos)) == ["06000000", "07000000", "0f000000"]
    d = rig.device
    assert d is not None and d.nmt_state == nmt.NMT_OPERATIONAL and d.state == OPERATION_ENABLED
    assert d.read(0x1A01, 1) == 0x606C0020 and d.read(0x60C2, 2) == -3


def test_velocity_mode_bring_up_maps_target_velocity(rig: Rig) -> None:
    rig.arm("velocity")
    assert rig.host.is_armed()
    assert (0x605, "2f60600009000000") in rig.sent_by_host()  # 0x6060 = 9
    assert (0x605, "230016022000ff60") in rig.sent_by_host()  # 0x60FF:00, 32 bits
    rig.cycle(2 * math.pi)  # one wheel turn/s, gear 2, mirrored: -2 turns/s = -120 rpm
    assert (0x205, "0f0088ffffff") in rig.sent_by_host()
    assert rig.device is not None and rig.device.motor_command() == ("velocity", -2.0)


def test_torque_commands_reach_the_motor_scaled(rig: Rig) -> None:
    rig.arm()
    d = rig.device
    assert d is not None
    rig.cycle(0.3)  # 0.3 N m at the wheel, gear 2, mirrored: -0.15 N m = -300 per-mille of 0.5
    assert rig.sent_by_host()[-1] == (0x205, "0f00d4fe")
    kind, torque = d.motor_command()
    assert kind == "torque" and torque == pytest.approx(-0.15)
    rig.cycle(1e9)  # saturates INTEGER16, then the drive's 0x6072 (3000 per-mille) clamps
    assert rig.sent_by_host()[-1] == (0x205, "0f000080")
    assert d.motor_command()[1] == pytest.approx(-1.5)
    for bad in (math.nan, math.inf, -math.inf):
        rig.cycle(bad)
        assert rig.sent_by_host()[-1] == (0x205, "0f000000")


def test_command_limits_and_plain_rpdo_literal() -> None:
    with Rig(host(5, torque_limit=0.5), Cia402Device(5, increments_per_rev=4096)) as r:
        r.arm()
        assert wire(r.host.command_frames(0.25)) == [(0x205, "0f00fa00")]  # 250 per-mille
        assert wire(r.host.command_frames(3.0)) == [(0x205, "0f00f401")]  # clamped: 500
        assert wire(r.host.command_frames(-3.0)) == [(0x205, "0f000cfe")]  # -500


def test_feedback_through_the_bus(rig: Rig) -> None:
    rig.arm()
    d = rig.device
    assert d is not None
    d.set_motor_state(2.5, -1.0, 0.1)
    rig.cycle(0.0)
    fb = rig.host.feedback
    assert fb.angle == pytest.approx(-2.5 * math.pi)  # -(2.5 turns * 2 pi) / gear 2
    assert fb.speed == pytest.approx(math.pi)
    assert fb.torque == pytest.approx(-0.2)  # 200 per-mille of 0.5 N m, through the gear
    assert fb.stamp == pytest.approx(rig.now) and fb.armed and fb.state == OPERATION_ENABLED


def test_sync_loss_quick_stops_the_drive(rig: Rig) -> None:
    rig.arm()
    d = rig.device
    assert d is not None
    rig.cycle(0.3)
    assert d.motor_command()[0] == "torque" and d.motor_command()[1] != 0
    rig.sync = False
    for _ in range(4):  # three 5 ms periods of 0x1006 pass without SYNC
        rig.cycle(0.3)
    assert rig.emcys() == ["0081110000000000"]  # 0x8100 communication, register 0x11
    assert d.state == QUICK_STOP_ACTIVE and d.motor_command() == ("torque", 0.0)
    assert "EMCY 0x8100 communication (SYNC timeout)" in (rig.host.fault() or "")
    assert not rig.host.is_armed()
    # SYNC is back: the EMCY is reset, but the stale enable-operation RPDO does not re-enable.
    rig.sync = True
    for _ in range(3):
        rig.cycle(0.3)
    assert rig.emcys() == ["0081110000000000", "0000000000000000"]
    assert d.state == QUICK_STOP_ACTIVE and d.motor_command() == ("torque", 0.0)
    assert rig.host.feedback.state == QUICK_STOP_ACTIVE
    assert rig.host.fault() == (
        "node 5: left OPERATION ENABLED: QUICK STOP ACTIVE (statusword 0x0217); "
        "last EMCY 0x8100 communication (SYNC timeout) (error register 0x11)")
    # A new bring-up takes it out of quick stop (disable voltage, then the usual path).
    rig.arm()
    assert rig.host.is_armed() and d.state == OPERATION_ENABLED


def test_drive_in_fault_refuses_to_enable(rig: Rig) -> None:
    d = rig.device
    assert d is not None
    d.inject_fault(0x3210, persistent=True)
    assert rig.arm_refusal() == (
        "node 5: stays in FAULT, fault reset refused for 0.5 s: EMCY 0x3210 DC link "
        "over-voltage (error register 0x05)")
    assert not rig.host.arming_done() and not rig.host.is_armed()
    assert d.state == "FAULT" and d.motor_command() == ("idle", 0.0)
    # fault() says it too, for a bridge that only asks that
    assert (rig.host.fault() or "").startswith("node 5: stays in FAULT")
    # rising edges of bit 7 were tried more than once
    resets = [data for i, data in rig.sent_by_host() if i == 0x205]
    assert resets.count("80000000") > 1 and "00000000" in resets


def test_fault_seen_before_listening_is_named_from_0x603f(rig: Rig) -> None:
    d = rig.device
    assert d is not None
    d.inject_fault(0x4310, persistent=True)
    d.tick(0.0)  # the EMCY went out before the host listened
    assert rig.arm_refusal() == (
        "node 5: stays in FAULT, fault reset refused for 0.5 s: error code 0x4310 excess "
        "temperature drive")


def test_transient_fault_is_reset_during_bring_up(rig: Rig) -> None:
    d = rig.device
    assert d is not None
    d.inject_fault(0x2310)
    rig.arm()
    assert rig.host.is_armed() and d.state == OPERATION_ENABLED
    assert rig.emcys() == ["1023030000000000", "0000000000000000"]  # fault, then reset


def test_sdo_abort_during_bring_up_names_the_object() -> None:
    with Rig(host(5), Cia402Device(5, supported_modes=(MODE_CSV,))) as r:
        assert r.arm_refusal("torque") == (
            "node 5: SDO write 0x6060:00 (modes of operation) = 10 refused: abort 0x06090030 "
            "(value range of parameter exceeded)")
        assert r.host.fault() == r.host.arm_error()
        assert r.host.command_frames(1.0) == []


def test_rated_torque_mismatch_is_refused() -> None:
    with Rig(host(5, rated_torque_mnm=1000), Cia402Device(5, rated_torque_mnm=800)) as r:
        assert r.arm_refusal() == (
            "node 5: 0x6076:00 (motor rated torque) reads 800 mN m but the scaling says 1000 "
            "mN m: every torque would be off by 0.8x")


def test_missing_node_times_out_naming_it() -> None:
    with Rig(host(7), None) as r:
        assert r.arm_refusal() == (
            "node 7: no answer to SDO read 0x6076:00 (motor rated torque) after 3 tries of "
            "0.05 s (node missing, wrong node id or bitrate?)")
        assert [d for i, d in r.sent_by_host() if i == 0x607] == ["4076600000000000"] * 3
    with Rig(host(7, reset_communication=True), None) as r:
        assert r.arm_refusal() == (
            "node 7: no boot-up message (id 0x707) within 1 s of NMT reset communication "
            "(node missing, wrong node id or bitrate?)")


def test_reset_communication_waits_for_boot_up() -> None:
    d = Cia402Device(5)
    with Rig(host(5, reset_communication=True), d) as r:
        assert r.arm() > 0 and r.host.is_armed()
        assert r.sent_by_host()[0] == (0x000, "8205")
        assert [bytes(m.data).hex() for m in r.traffic if m.arbitration_id == 0x705][:2] == [
            "00", "00"]  # power-on, then the reset's boot-up message


def test_no_sync_during_bring_up_is_explained(rig: Rig) -> None:
    rig.sync = False
    assert rig.arm_refusal() == (
        "node 5: no statusword TPDO1 (id 0x185) within 0.5 s of NMT start: is SYNC (id 0x080) "
        "being sent every cycle?")


def test_heartbeat_monitoring(rig: Rig) -> None:
    rig.arm()
    d = rig.device
    assert d is not None
    for _ in range(60):  # 300 ms: heartbeats every 100 ms
        rig.cycle(0.0)
    assert rig.host.fault() is None and rig.host.nmt_state == nmt.NMT_OPERATIONAL
    d.silent = True
    for _ in range(100):
        rig.cycle(0.0)
    assert "heartbeat lost: none for" in (rig.host.fault() or "")
    assert "(producer time 100 ms)" in (rig.host.fault() or "")
    assert not rig.host.is_armed()


def test_nmt_state_change_and_reboot_are_faults(rig: Rig) -> None:
    rig.arm()
    d = rig.device
    assert d is not None
    rig.exchange([nmt_frame(nmt.NMT_PRE_OPERATIONAL, 5)])  # someone else's NMT command
    for _ in range(25):
        rig.cycle(0.0)
    assert "NMT state PRE-OPERATIONAL (expected OPERATIONAL)" in (rig.host.fault() or "")
    assert d.state == QUICK_STOP_ACTIVE  # leaving operational stopped the drive
    d.reboot()
    rig.cycle(0.0)
    assert "rebooted (boot-up message)" in (rig.host.fault() or "")


def test_disarm_frames_literal(rig: Rig) -> None:
    assert wire(host(5).disarm_frames()) == [
        (0x605, "2b40600002000000"),  # 0x6040 = quick stop, by SDO: acts without SYNC
        (0x605, "2b40600000000000"),  # 0x6040 = disable voltage
        (0x000, "8005"),  # NMT pre-operational
    ]
    rig.arm()
    rig.cycle(0.3)
    out = rig.host.disarm_frames()
    assert wire(out) == [
        (0x205, "02000000"),  # quick stop in RPDO1 replaces a pending enable
        (0x605, "2b40600002000000"),
        (0x605, "2b40600000000000"),
        (0x000, "8005"),
    ]
    rig.exchange(out)
    d = rig.device
    assert d is not None
    assert d.state == SWITCH_ON_DISABLED and d.nmt_state == nmt.NMT_PRE_OPERATIONAL_STATE
    assert d.motor_command() == ("idle", 0.0) and not rig.host.is_armed()
    assert rig.host.fault() is None  # a disarm is no fault
    rig.cycle(0.3)  # SYNC continues: no PDOs in pre-operational
    assert d.state == SWITCH_ON_DISABLED


# --- the emulated drive on its own -----------------------------------------------------------


def to_device(d: Cia402Device, msgs: Iterable[can.Message], now: float = 0.0) -> list[
        tuple[int, str]]:
    out: list[can.Message] = []
    for m in msgs:
        out += d.handle(m, now)
    return wire(out)


def test_device_boot_up_nmt_and_heartbeat() -> None:
    d = Cia402Device(5)
    assert wire(d.tick(0.0)) == [(0x705, "00")]  # boot-up
    assert d.nmt_state == nmt.NMT_PRE_OPERATIONAL_STATE
    assert to_device(d, [frame(0x080)]) == []  # pre-operational: no PDOs on SYNC
    assert to_device(d, [frame(0x605, "2b17100064000000")], 0.0) == [(0x585, "6017100000000000")]
    assert wire(d.tick(0.05)) == []
    assert wire(d.tick(0.1)) == [(0x705, "7f")]
    assert to_device(d, [frame(0x000, "0100")]) == []  # start all nodes
    # The EDS's TPDO1 (statusword 0x0240 + mode display 0, type 255) goes on change.
    assert wire(d.tick(0.2)) == [(0x185, "400200"), (0x705, "05")]
    assert wire(d.tick(0.25)) == []
    assert to_device(d, [frame(0x000, "0205")]) == []  # stop
    assert to_device(d, [frame(0x605, "4041600000000000")]) == []  # stopped: no SDO
    assert wire(d.tick(0.3)) == [(0x705, "04")]
    assert to_device(d, [frame(0x000, "8105")]) == [(0x705, "00")]  # reset node: boot-up
    assert d.read(0x1017) == 0  # defaults again
    assert to_device(d, [frame(0x000, "0106")]) == []  # another node's NMT: ignored
    assert d.nmt_state == nmt.NMT_PRE_OPERATIONAL_STATE


def test_device_sdo_server_aborts_literal() -> None:
    d = Cia402Device(5)
    d.tick(0.0)
    cases = [
        ("4000200000000000", "8000200000000206"),  # no object 0x2000: 0x06020000
        ("4018100900000000", "8018100911000906"),  # no sub-index 0x1018:09: 0x06090011
        ("2b41600037020000", "8041600002000106"),  # statusword read only: 0x06010002
        ("2f60600003000000", "8060600030000906"),  # mode 3 unsupported: 0x06090030
        ("2f40600006000000", "8040600010000706"),  # controlword in 1 byte: 0x06070010
        ("2fc26002f9000000", "80c2600232000906"),  # 0x60C2:02 = -7 < -6: 0x06090032
        ("2f00160001000000", "8000160030000906"),  # RPDO1 map while valid: 0x06090030
        ("2300140101020000", "8000140130000906"),  # new COB-ID while valid: 0x06090030
        ("2f001402f1000000", "8000140230000906"),  # transmission type 241: reserved
        ("a000100000000000", "8000100001000405"),  # block upload: command unknown 0x05040001
        ("4060600000000000", "4f60600000000000"),  # mode reads 0
        ("4000100000000000", "4300100092010200"),  # device type 0x00020192
        ("4002650000000000", "4302650000030000"),  # supported modes: CSV | CST
    ]
    for request, answer in cases:
        assert to_device(d, [frame(0x605, request)]) == [(0x585, answer)], request
    # Mapping rules: invalidate, clear, map, count, validate.
    steps = [
        ("2300140105020080", "6000140100000000"),
        ("2f00160000000000", "6000160000000000"),
        ("2300160110001710", "8000160141000406"),  # 0x1017 cannot be mapped: 0x06040041
        ("2300160110004060", "6000160100000000"),
        ("2300160220006460", "8000160241000406"),  # 0x6064 is not an RPDO object
        ("2300160220007160", "8000160241000406"),  # 0x6071 is 16 bits, not 32
        ("2f00160009000000", "8000160031000906"),  # count 9 > HighLimit 8: 0x06090031
        ("2f00160001000000", "6000160000000000"),
        ("2300140105020000", "6000140100000000"),
    ]
    for request, answer in steps:
        assert to_device(d, [frame(0x605, request)]) == [(0x585, answer)], request
    assert to_device(d, [frame(0x605, "4000160100000000")]) == [(0x585, "4300160110004060")]


def test_device_segmented_upload_of_a_string() -> None:
    d = Cia402Device(5)
    d.tick(0.0)
    name = b"hil CiA 402 wheel drive"  # 23 bytes: initiate with size, then 7 + 7 + 7 + 2
    assert to_device(d, [frame(0x605, "4008100000000000")]) == [(0x585, "4108100017000000")]
    assert to_device(d, [frame(0x605, "6000000000000000")]) == [(0x585, "00" + name[:7].hex())]
    assert to_device(d, [frame(0x605, "7000000000000000")]) == [(0x585, "10" + name[7:14].hex())]
    assert to_device(d, [frame(0x605, "6000000000000000")]) == [(0x585, "00" + name[14:21].hex())]
    # last: toggle 1, 5 bytes unused (n = 5 -> 0x0A), c = 1
    assert to_device(d, [frame(0x605, "7000000000000000")]) == [
        (0x585, "1b" + name[21:].hex() + "0000000000")]
    # wrong toggle aborts
    to_device(d, [frame(0x605, "4008100000000000")])
    assert to_device(d, [frame(0x605, "7000000000000000")]) == [(0x585, "8008100000000305")]


def test_device_state_machine_by_sdo_controlword() -> None:
    d = Cia402Device(5)
    d.tick(0.0)

    def cw(value: int) -> str:
        to_device(d, [frame(0x605, f"2b406000{value:02x}000000")])
        return d.state

    assert d.state == SWITCH_ON_DISABLED
    assert cw(0x0F) == SWITCH_ON_DISABLED  # no shortcut from switch on disabled
    assert cw(0x06) == "READY TO SWITCH ON"
    assert cw(0x07) == "SWITCHED ON"
    assert cw(0x0F) == OPERATION_ENABLED
    assert to_device(d, [frame(0x605, "4041600000000000")]) == [(0x585, "4b41600037020000")]
    assert cw(0x02) == QUICK_STOP_ACTIVE  # 0x605A = 6: stay in quick stop active
    assert cw(0x0F) == OPERATION_ENABLED  # transition 16
    assert cw(0x07) == "SWITCHED ON"  # disable operation
    assert cw(0x00) == SWITCH_ON_DISABLED
    d.inject_fault(0x5000)
    assert wire(d.tick(0.01)) == [(0x085, "0050010000000000")]
    assert d.state == "FAULT"
    assert cw(0x06) == "FAULT"
    # rising edge of bit 7: reset, EMCY "error reset", then the SDO answer
    assert to_device(d, [frame(0x605, "2b40600086000000")]) == [
        (0x085, "0000000000000000"), (0x585, "6040600000000000")]
    assert d.state == SWITCH_ON_DISABLED
    # Quick stop option 2: quick stop ends in switch on disabled.
    to_device(d, [frame(0x605, "2b5a600002000000")])
    for value in (0x06, 0x07, 0x0F):
        cw(value)
    assert cw(0x02) == SWITCH_ON_DISABLED


def test_device_overspeed_faults() -> None:
    d = Cia402Device(5, vel_limit_turns_s=10.0)
    d.tick(0.0)
    for value in (0x06, 0x07, 0x0F):
        to_device(d, [frame(0x605, f"2b406000{value:02x}000000")])
    d.set_motor_state(0.0, 11.9, 0.0)
    assert wire(d.tick(0.01)) == [] and d.state == OPERATION_ENABLED
    d.set_motor_state(0.0, 12.1, 0.0)
    assert wire(d.tick(0.02)) == [(0x085, "0084210000000000")]  # 0x8400, profile bit
    assert d.state == "FAULT REACTION ACTIVE" and d.motor_command() == ("idle", 0.0)
    d.tick(0.03)
    assert d.state == "FAULT"


def test_short_rpdo_sends_emcy_and_is_ignored(rig: Rig) -> None:
    rig.arm()
    rig.exchange([frame(0x205, "0f00")])
    assert rig.emcys()[-1] == "1082110000000000"  # 0x8210, communication bit
    assert rig.device is not None and rig.device.state == OPERATION_ENABLED


# --- robustness ------------------------------------------------------------------------------

_IDS = st.sampled_from([0x000, 0x080, 0x085, 0x185, 0x285, 0x385, 0x585, 0x605, 0x705, 0x186,
                        0x7FF]) | st.integers(0, 0x7FF)


@settings(max_examples=400, deadline=None)
@given(st.lists(st.tuples(_IDS, st.binary(max_size=8), st.booleans(), st.booleans()),
                max_size=30),
       st.sampled_from([1e-300, 1.0, 4096.0, 2.0**31]), st.sampled_from([1e-3, 1.0, 1e300]),
       st.sampled_from([1e-300, 1e-9, 1.0, 1e300]))
def test_arbitrary_frames_never_raise_nor_go_non_finite(
    frames: list[tuple[int, bytes, bool, bool]], ipr: float, rated: float, gear: float
) -> None:
    cia402 = Cia402Host(5, WheelMount(-1, gear), increments_per_rev=ipr, rated_torque_mnm=rated,
                   velocity_units_per_rev_s=ipr)
    cia402.arm_frames("torque")
    now = 0.0
    for arb, data, rtr, err in frames:
        msg = can.Message(arbitration_id=arb, data=data, is_remote_frame=rtr,
                          is_error_frame=err, dlc=len(data))
        cia402.handle(msg)
        now += PERIOD
        cia402.poll(now)
        fb = cia402.feedback
        assert all(math.isfinite(x) for x in (fb.angle, fb.speed))
        assert math.isnan(fb.torque) or math.isfinite(fb.torque)
        assert isinstance(cia402.fault() or "", str)


# --- configuration ---------------------------------------------------------------------------


def test_cia402_robot_config_loads() -> None:
    cfg = config.load("case2", ROOT / "config" / "robot-cia402.yaml")
    left, right = cfg["wheels"]["left"], cfg["wheels"]["right"]
    assert left["driver"] == right["driver"] == "cia402"
    assert left["increments_per_rev"] > 0 and right["rated_torque_mnm"] > 0
    # ODrive wheels need none of the CiA 402 keys.
    plain = config.load("case2")
    assert plain["wheels"]["left"]["increments_per_rev"] is None


def test_cia402_wheel_without_its_scaling_is_refused(tmp_path: Path) -> None:
    data = yaml.safe_load((ROOT / "config" / "robot-cia402.yaml").read_text())
    del data["wheels"]["right"]["rated_torque_mnm"]
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"wheels\.right\.rated_torque_mnm: required for a "
                                          r"cia402 wheel"):
        config.load("case2", path)
    data["wheels"]["right"]["rated_torque_mnm"] = -3
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"wheels\.right\.rated_torque_mnm: must be > 0"):
        config.load("case2", path)
