"""drivers.canopen.sdo_client: the client end of an SDO channel, against frames written out by
hand from CiA 301 (initiate download 0x2F/0x2B/0x23, upload 0x40, answers 0x60/0x4x/0x80)."""

from __future__ import annotations

import pytest

from drivers.canopen.sdo import decode_sdo
from drivers.canopen.sdo_client import SdoClient, SdoTransfer, sdo_download_frame

NODE = 5


@pytest.fixture
def sdo() -> SdoClient:
    return SdoClient(NODE, timeout=0.05, retries=2)


def answer(client: SdoClient, hexdata: str) -> bool:
    return client.handle(decode_sdo(bytes.fromhex(hexdata)))


@pytest.mark.parametrize(
    ("transfer", "wire"),
    [
        (SdoTransfer(0x6060, 0, "b", 10), "2f6060000a000000"),  # 1 byte: 0x2F
        (SdoTransfer(0x1017, 0, "H", 100), "2b17100064000000"),  # 2 bytes: 0x2B
        (SdoTransfer(0x1800, 1, "I", 0x80000185), "2300180185010080"),  # 4 bytes: 0x23
        (SdoTransfer(0x6076, 0, "I"), "4076600000000000"),  # upload: 0x40
    ],
)
def test_requests_literal(sdo: SdoClient, transfer: SdoTransfer, wire: str) -> None:
    msg = sdo.start(transfer)
    assert (msg.arbitration_id, bytes(msg.data).hex()) == (0x605, wire)
    assert not msg.is_extended_id and not sdo.done


def test_download_frame_without_a_transfer_literal() -> None:
    msg = sdo_download_frame(NODE, 0x6040, 0, "H", 0x0002)
    assert (msg.arbitration_id, bytes(msg.data).hex()) == (0x605, "2b40600002000000")


def test_download_answered(sdo: SdoClient) -> None:
    sdo.start(SdoTransfer(0x6060, 0, "b", 10))
    assert not answer(sdo, "6061600000000000")  # another object's answer is not ours
    assert not answer(sdo, "4360600000000000")  # an upload answer does not end a download
    assert not sdo.done
    assert answer(sdo, "6060600000000000")
    assert sdo.done and sdo.error is None and sdo.value is None


@pytest.mark.parametrize(
    ("fmt", "response", "value"),
    [
        ("H", "4b766000e8030000", 1000),  # size indicated, 2 bytes
        ("I", "4376600010270000", 10000),  # size indicated, 4 bytes
        ("H", "4276600034120000", 0x1234),  # size not indicated: the low bytes are the value
    ],
)
def test_upload_values(sdo: SdoClient, fmt: str, response: str, value: int) -> None:
    sdo.start(SdoTransfer(0x6076, 0, fmt))
    assert answer(sdo, response)
    assert sdo.done and sdo.error is None and sdo.value == value


def test_abort_names_the_object_and_its_code() -> None:
    named = SdoClient(NODE, timeout=0.05, retries=2,
                      name=lambda i, s: f"0x{i:04X}:{s:02X} (modes of operation)")
    named.start(SdoTransfer(0x6060, 0, "b", 10))
    assert answer(named, "8060600030000906")
    assert named.done and named.abort_code == 0x06090030 and not named.absent
    assert named.error == ("SDO write 0x6060:00 (modes of operation) = 10 refused: abort "
                           "0x06090030 (value range of parameter exceeded)")


def test_absent_object(sdo: SdoClient) -> None:
    sdo.start(SdoTransfer(0x6076, 0, "I"))
    assert answer(sdo, "8076600000000206")
    assert sdo.absent and sdo.error == ("SDO read 0x6076:00 refused: abort 0x06020000 (object "
                                        "does not exist in the object dictionary)")


def test_malformed_upload_answers(sdo: SdoClient) -> None:
    sdo.start(SdoTransfer(0x6076, 0, "I"))
    assert answer(sdo, "4176600004000000")  # a segmented initiate, size 4
    assert sdo.error == ("SDO read 0x6076:00: answered with a segmented transfer, expected an "
                         "expedited one")
    sdo.start(SdoTransfer(0x6076, 0, "I"))
    assert answer(sdo, "4f76600001000000")  # 1 byte of a 4-byte value
    assert sdo.error == "SDO read 0x6076:00: answer of 1 bytes, expected 4"


def test_resent_when_unanswered_then_fails(sdo: SdoClient) -> None:
    sent = sdo.start(SdoTransfer(0x1017, 0, "H", 100))  # outside a poll: timed from the next
    assert sdo.poll(0.0) == []
    assert sdo.poll(0.05) == []  # the timeout itself: not yet
    again = sdo.poll(0.051)
    assert [bytes(m.data) for m in again] == [bytes(sent.data)] and sdo.tries == 2
    assert len(sdo.poll(0.102)) == 1 and sdo.tries == 3
    assert sdo.poll(0.153) == [] and sdo.done
    assert sdo.error == ("no answer to SDO write 0x1017:00 = 100 after 3 tries of 0.05 s "
                         "(node missing, wrong node id or bitrate?)")


def test_close_stops_taking_answers(sdo: SdoClient) -> None:
    sdo.start(SdoTransfer(0x6060, 0, "b", 10), now=0.0)
    sdo.close()
    assert not answer(sdo, "6060600000000000")
    assert sdo.poll(1.0) == []
