"""CiA 301 SDO: the codec (initiate, abort, typed values), abort codes, and the server side of
expedited and segmented transfers (:class:`SdoServer`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from struct import Struct

import can

from .. import tables
from ..wire import expect, frame
from .ids import COB_SDO_REQUEST, COB_SDO_RESPONSE

SDO_ABORT_TOGGLE = 0x05030000
SDO_ABORT_TIMEOUT = 0x05040000
SDO_ABORT_COMMAND = 0x05040001
SDO_ABORT_UNSUPPORTED_ACCESS = 0x06010000
SDO_ABORT_WRITE_ONLY = 0x06010001
SDO_ABORT_READ_ONLY = 0x06010002
SDO_ABORT_NO_OBJECT = 0x06020000
SDO_ABORT_NOT_MAPPABLE = 0x06040041
SDO_ABORT_PDO_LENGTH = 0x06040042
SDO_ABORT_LENGTH = 0x06070010
SDO_ABORT_NO_SUBINDEX = 0x06090011
SDO_ABORT_VALUE_RANGE = 0x06090030
SDO_ABORT_VALUE_HIGH = 0x06090031
SDO_ABORT_VALUE_LOW = 0x06090032
SDO_ABORT_GENERAL = 0x08000000
SDO_ABORT_STORE = 0x08000020  # data cannot be transferred or stored to the application
SDO_ABORT_DEVICE_STATE = 0x08000022
SDO_ABORT_TEXTS = tables.load("drivers.canopen", "sdo.yaml")["abort_code"]


def sdo_abort_text(code: int) -> str:
    return SDO_ABORT_TEXTS.get(code, "unknown abort code")


SDO_LAYOUT = Struct("<BHB4s")
SDO_ABORT_LAYOUT = Struct("<BHBI")
FORMATS = {"b": Struct("<b"), "B": Struct("<B"), "h": Struct("<h"), "H": Struct("<H"),
            "i": Struct("<i"), "I": Struct("<I")}
_RANGES = {"b": (-0x80, 0x7F), "B": (0, 0xFF), "h": (-0x8000, 0x7FFF), "H": (0, 0xFFFF),
           "i": (-0x80000000, 0x7FFFFFFF), "I": (0, 0xFFFFFFFF)}


# SDO command specifiers (bits 7-5 of byte 0).
SDO_CCS_DOWNLOAD_SEGMENT = 0
SDO_CCS_DOWNLOAD = 1
SDO_CCS_UPLOAD = 2
SDO_CCS_UPLOAD_SEGMENT = 3
SDO_CS_ABORT = 4
SDO_SCS_UPLOAD_SEGMENT = 0
SDO_SCS_DOWNLOAD_SEGMENT = 1
SDO_SCS_UPLOAD = 2
SDO_SCS_DOWNLOAD = 3


def _expedited(specifier: int, index: int, subindex: int, payload: bytes) -> bytes:
    """An expedited initiate frame of 1-4 bytes, size indicated (the unused count in bits 3-2)."""
    n = len(payload)
    if not 1 <= n <= 4:
        raise ValueError(f"expedited SDO carries 1..4 bytes, got {n}")
    command = (specifier << 5) | ((4 - n) << 2) | 0x03
    return SDO_LAYOUT.pack(command, index, subindex, payload.ljust(4, b"\x00"))


def encode_sdo_download(index: int, subindex: int, payload: bytes) -> bytes:
    """Expedited initiate-download request: 0x2F/0x2B/0x27/0x23 for 1-4 bytes."""
    return _expedited(SDO_CCS_DOWNLOAD, index, subindex, payload)


def encode_sdo_upload_request(index: int, subindex: int) -> bytes:
    return SDO_LAYOUT.pack(SDO_CCS_UPLOAD << 5, index, subindex, b"\x00" * 4)


def encode_sdo_download_response(index: int, subindex: int) -> bytes:
    return SDO_LAYOUT.pack(SDO_SCS_DOWNLOAD << 5, index, subindex, b"\x00" * 4)


def encode_sdo_upload_response(index: int, subindex: int, payload: bytes) -> bytes:
    """Expedited initiate-upload response: 0x4F/0x4B/0x47/0x43 for 1-4 bytes."""
    return _expedited(SDO_SCS_UPLOAD, index, subindex, payload)


def encode_sdo_abort(index: int, subindex: int, code: int) -> bytes:
    return SDO_ABORT_LAYOUT.pack(SDO_CS_ABORT << 5, index, subindex, code)


@dataclass(frozen=True)
class Sdo:
    """An initiate / abort SDO frame. ``data`` is bytes 4-7, cut to the indicated size of an
    expedited transfer; ``abort_code`` is those bytes as u32 (meaningful for aborts)."""

    command: int  # the command specifier, bits 7-5 of byte 0
    index: int
    subindex: int
    expedited: bool
    size_indicated: bool
    data: bytes

    @property
    def abort_code(self) -> int:
        return int.from_bytes(self.data.ljust(4, b"\x00")[:4], "little")


def decode_sdo(data: bytes | bytearray) -> Sdo:
    expect(data, 8, "SDO")
    head, index, subindex, payload = SDO_LAYOUT.unpack(data)
    command = head >> 5
    expedited = bool(head & 0x02)
    size_indicated = bool(head & 0x01)
    if command in (SDO_CCS_DOWNLOAD, SDO_SCS_UPLOAD) and expedited and size_indicated:
        payload = payload[: 4 - ((head >> 2) & 0x03)]
    return Sdo(command, index, subindex, expedited, size_indicated, bytes(payload))


def encode_value(fmt: str, value: int) -> bytes:
    """An integer in the struct format ``fmt`` (b B h H i I), little-endian."""
    return FORMATS[fmt].pack(value)


def decode_value(fmt: str, data: bytes | bytearray) -> int:
    st = FORMATS[fmt]
    expect(data, st.size, f"{fmt!r} value")
    (value,) = st.unpack(data)
    return int(value)


def saturate(fmt: str, value: float) -> int:
    """``value`` rounded to the nearest integer of format ``fmt``, clamped to its range."""
    lo, hi = _RANGES[fmt]
    if not math.isfinite(value):
        return 0
    if value >= hi:
        return hi
    if value <= lo:
        return lo
    return round(value)


def wrap_int32(value: int) -> int:
    return ((value + 0x80000000) & 0xFFFFFFFF) - 0x80000000


def sdo_frame(node_id: int, payload: bytes, *, response: bool = False,
              timestamp: float = 0.0) -> can.Message:
    """An SDO frame of node ``node_id``: a request (0x600 + id) or a response (0x580 + id)."""
    return frame((COB_SDO_RESPONSE if response else COB_SDO_REQUEST) + node_id, payload, timestamp)


# -- server ------------------------------------------------------------------------------------

# The owner's object access: ``read(index, sub)`` gives the value's bytes or an abort code;
# ``write(index, sub, payload, exact, now)`` stores it and gives None or an abort code
# (``exact``: the payload is the value's whole length; an expedited download without its size
# indicated carries 4 bytes whose tail may be padding).
SdoRead = Callable[[int, int], bytes | int]
SdoWrite = Callable[[int, int, bytes, bool, float], int | None]


class SdoServer:
    """One SDO server channel (CiA 301): expedited and segmented download and upload, aborts.

    :meth:`handle` takes a request's 8 data bytes and returns the response's (None for an
    abort request, which has no answer). Object access is the owner's: a transfer only moves
    bytes. One transfer at a time, as CiA 301 has it: a new initiate ends a pending one.
    """

    def __init__(self, read: SdoRead, write: SdoWrite) -> None:
        self.read, self.write = read, write
        self._upload: tuple[int, int, bytes, int] | None = None  # index, sub, rest, toggle
        # index, sub, size (if indicated), data so far, toggle
        self._download: tuple[int, int, int | None, bytes, int] | None = None

    def reset(self) -> None:
        self._upload = self._download = None

    def handle(self, data: bytes, now: float) -> bytes | None:
        command = data[0] >> 5
        if command == SDO_CS_ABORT:
            self.reset()
            return None
        if command == SDO_CCS_UPLOAD_SEGMENT:
            return self._upload_segment(data[0])
        if command == SDO_CCS_DOWNLOAD_SEGMENT:
            return self._download_segment(data, now)
        req = decode_sdo(data)
        index, sub = req.index, req.subindex
        self.reset()
        if command == SDO_CCS_UPLOAD:
            return self._initiate_upload(index, sub)
        if command == SDO_CCS_DOWNLOAD:
            if not req.expedited:
                # Segmented: the size (when indicated) now, the data in segments.
                size = int.from_bytes(req.data, "little") if req.size_indicated else None
                self._download = (index, sub, size, b"", 0)
                return encode_sdo_download_response(index, sub)
            code = self.write(index, sub, req.data, req.size_indicated, now)
            if code is not None:
                return encode_sdo_abort(index, sub, code)
            return encode_sdo_download_response(index, sub)
        return encode_sdo_abort(index, sub, SDO_ABORT_COMMAND)

    def _initiate_upload(self, index: int, sub: int) -> bytes:
        raw = self.read(index, sub)
        if isinstance(raw, int):
            return encode_sdo_abort(index, sub, raw)
        if 1 <= len(raw) <= 4:
            return encode_sdo_upload_response(index, sub, raw)
        # Segmented upload: initiate with the size, segments follow on request.
        self._upload = (index, sub, raw, 0)
        return SDO_LAYOUT.pack((SDO_SCS_UPLOAD << 5) | 0x01, index, sub,
                               len(raw).to_bytes(4, "little"))

    def _upload_segment(self, head: int) -> bytes:
        upload = self._upload
        if upload is None:
            return encode_sdo_abort(0, 0, SDO_ABORT_COMMAND)
        index, sub, rest, toggle = upload
        if head & 0x10 != toggle:
            self._upload = None
            return encode_sdo_abort(index, sub, SDO_ABORT_TOGGLE)
        chunk, rest = rest[:7], rest[7:]
        last = not rest
        command = (SDO_SCS_UPLOAD_SEGMENT << 5) | toggle | ((7 - len(chunk)) << 1) | int(last)
        self._upload = None if last else (index, sub, rest, toggle ^ 0x10)
        return bytes((command,)) + chunk.ljust(7, b"\x00")

    def _download_segment(self, data: bytes, now: float) -> bytes:
        download = self._download
        if download is None:
            return encode_sdo_abort(0, 0, SDO_ABORT_COMMAND)
        index, sub, size, got, toggle = download
        head = data[0]
        if head & 0x10 != toggle:
            self._download = None
            return encode_sdo_abort(index, sub, SDO_ABORT_TOGGLE)
        got += data[1 : 8 - ((head >> 1) & 0x07)]
        reply = bytes(((SDO_SCS_DOWNLOAD_SEGMENT << 5) | toggle,)) + bytes(7)
        if not head & 0x01:
            self._download = (index, sub, size, got, toggle ^ 0x10)
            return reply
        self._download = None
        if size is not None and len(got) != size:
            return encode_sdo_abort(index, sub, SDO_ABORT_LENGTH)
        code = self.write(index, sub, got, True, now)
        return reply if code is None else encode_sdo_abort(index, sub, code)


__all__ = ["FORMATS", "SDO_ABORT_COMMAND", "SDO_ABORT_DEVICE_STATE", "SDO_ABORT_GENERAL",
           "SDO_ABORT_LAYOUT", "SDO_ABORT_LENGTH", "SDO_ABORT_NOT_MAPPABLE", "SDO_ABORT_NO_OBJECT",
           "SDO_ABORT_NO_SUBINDEX", "SDO_ABORT_PDO_LENGTH", "SDO_ABORT_READ_ONLY",
           "SDO_ABORT_STORE", "SDO_ABORT_TEXTS", "SDO_ABORT_TIMEOUT", "SDO_ABORT_TOGGLE",
           "SDO_ABORT_UNSUPPORTED_ACCESS", "SDO_ABORT_VALUE_HIGH", "SDO_ABORT_VALUE_LOW",
           "SDO_ABORT_VALUE_RANGE", "SDO_ABORT_WRITE_ONLY", "SDO_CCS_DOWNLOAD",
           "SDO_CCS_DOWNLOAD_SEGMENT", "SDO_CCS_UPLOAD", "SDO_CCS_UPLOAD_SEGMENT", "SDO_CS_ABORT",
           "SDO_LAYOUT", "SDO_SCS_DOWNLOAD", "SDO_SCS_DOWNLOAD_SEGMENT", "SDO_SCS_UPLOAD",
           "SDO_SCS_UPLOAD_SEGMENT", "Sdo", "SdoRead", "SdoServer", "SdoWrite", "decode_sdo",
           "decode_value", "encode_sdo_abort", "encode_sdo_download",
           "encode_sdo_download_response", "encode_sdo_upload_request",
           "encode_sdo_upload_response", "encode_value", "saturate", "sdo_abort_text", "sdo_frame",
           "wrap_int32"]
