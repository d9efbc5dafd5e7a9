"""CiA 301 SDO client: expedited transfers to one node's server (:class:`SdoClient`), the other
end of :class:`~drivers.canopen.sdo.SdoServer`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import can

from .objects import object_label
from .sdo import (
    FORMATS,
    SDO_ABORT_NO_OBJECT,
    SDO_ABORT_NO_SUBINDEX,
    SDO_CS_ABORT,
    SDO_SCS_DOWNLOAD,
    SDO_SCS_UPLOAD,
    Sdo,
    decode_value,
    encode_sdo_download,
    encode_sdo_upload_request,
    encode_value,
    sdo_abort_text,
    sdo_frame,
)

# The aborts of a server that has no such object: what an optional object meets.
ABSENT_OBJECT_ABORTS = frozenset({SDO_ABORT_NO_OBJECT, SDO_ABORT_NO_SUBINDEX})

# How messages name an object: ``(index, subindex) -> "0x6060:00 (modes of operation)"``.
ObjectName = Callable[[int, int], str]


@dataclass(frozen=True)
class SdoTransfer:
    """One expedited transfer: a download (write) of ``value`` when one is given, else an
    upload (read). ``fmt`` is the value's struct format (b B h H i I)."""

    index: int
    subindex: int
    fmt: str
    value: int | None = None

    def request(self) -> bytes:
        if self.value is None:
            return encode_sdo_upload_request(self.index, self.subindex)
        return encode_sdo_download(self.index, self.subindex, encode_value(self.fmt, self.value))

    def describe(self, name: ObjectName = object_label) -> str:
        what = name(self.index, self.subindex)
        return f"SDO read {what}" if self.value is None else f"SDO write {what} = {self.value}"


def sdo_download_frame(node_id: int, index: int, subindex: int, fmt: str,
                       value: int) -> can.Message:
    """An expedited download request sent without waiting for its answer."""
    return sdo_frame(node_id, SdoTransfer(index, subindex, fmt, value).request())


class SdoClient:
    """The client end of one node's SDO channel: one expedited transfer at a time, its answer
    matched by index and sub-index, the request sent again when no answer comes within
    ``timeout`` seconds, ``retries`` times.

    A non-blocking state machine that does no I/O: :meth:`start` gives the request's frame,
    :meth:`handle` takes the server's answers, :meth:`poll` the time (and gives the request
    again when it is due). Once :attr:`done`, ``value`` is what an upload read, or ``error``
    says why the transfer failed (an abort, its code in ``abort_code``; a malformed answer; no
    answer), naming the object by ``name``.
    """

    def __init__(self, node_id: int, *, timeout: float, retries: int,
                 name: ObjectName = object_label) -> None:
        self.node_id = node_id
        self.timeout = timeout
        self.retries = retries
        self.name = name
        self.transfer: SdoTransfer | None = None
        self.tries = 0
        self._sent_at: float | None = None
        self._outcome(done=False)

    def start(self, transfer: SdoTransfer, now: float | None = None) -> can.Message:
        """Begin ``transfer`` (in place of any other) and return its request; the answer's
        timeout runs from ``now``, or from the next :meth:`poll` when None."""
        self.transfer = transfer
        self.tries = 1
        self._sent_at = now
        self._outcome(done=False)
        return sdo_frame(self.node_id, transfer.request())

    def close(self) -> None:
        """Forget the transfer: no answer is taken until the next :meth:`start`."""
        self.transfer = None

    @property
    def absent(self) -> bool:
        """The transfer was refused because the server has no such object or sub-index."""
        return self.abort_code in ABSENT_OBJECT_ABORTS

    def _outcome(self, *, done: bool = True, value: int | None = None,
                 abort_code: int | None = None, error: str | None = None) -> bool:
        """Record how the transfer ended, or (``done`` False) that it is open."""
        self.done = done
        self.value = value
        self.abort_code = abort_code
        self.error = error
        return True

    def handle(self, sdo: Sdo) -> bool:
        """Take an answer from the server; False when it answers no open transfer. Answers
        are taken until :meth:`close` (a repeated one replaces the first)."""
        transfer = self.transfer
        if transfer is None or (sdo.index, sdo.subindex) != (transfer.index, transfer.subindex):
            return False
        what = transfer.describe(self.name)
        if sdo.command == SDO_CS_ABORT:
            code = sdo.abort_code
            return self._outcome(abort_code=code, error=f"{what} refused: abort 0x{code:08X} "
                                                        f"({sdo_abort_text(code)})")
        if transfer.value is not None:
            return sdo.command == SDO_SCS_DOWNLOAD and self._outcome()
        if sdo.command != SDO_SCS_UPLOAD:
            return False
        if not sdo.expedited:
            return self._outcome(error=f"{what}: answered with a segmented transfer, "
                                       f"expected an expedited one")
        size = FORMATS[transfer.fmt].size
        payload = sdo.data if sdo.size_indicated else sdo.data[:size]
        if len(payload) < size:
            return self._outcome(error=f"{what}: answer of {len(payload)} bytes, expected {size}")
        # Some drives answer a u16 in 4 bytes: the low bytes are the value.
        return self._outcome(value=decode_value(transfer.fmt, payload[:size]))

    def poll(self, now: float) -> list[can.Message]:
        """The request again when its answer is overdue; after the last try the transfer ends
        with an error."""
        transfer = self.transfer
        if transfer is None or self.done:
            return []
        if self._sent_at is None:
            self._sent_at = now
            return []
        if now - self._sent_at <= self.timeout:
            return []
        if self.tries > self.retries:
            self._outcome(error=f"no answer to {transfer.describe(self.name)} after "
                                f"{self.tries} tries of {self.timeout:g} s (node missing, wrong "
                                f"node id or bitrate?)")
            return []
        self._sent_at = now
        self.tries += 1
        return [sdo_frame(self.node_id, transfer.request())]


__all__ = ["ABSENT_OBJECT_ABORTS", "ObjectName", "SdoClient", "SdoTransfer",
           "sdo_download_frame"]
