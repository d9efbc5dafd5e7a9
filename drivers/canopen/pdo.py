"""CiA 301 PDO: COB-IDs, mapping entries and layouts compiled to one struct."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from struct import Struct
from typing import Any

from .ids import COB_RPDO, COB_TPDO
from .sdo import FORMATS

PDO_INVALID = 0x80000000  # COB-ID bit 31: the PDO does not exist
PDO_NO_RTR = 0x40000000  # COB-ID bit 30: no RTR allowed on this PDO
PDO_SYNC_EVERY = 1  # transmission type 1: on every SYNC
PDO_EVENT_DRIVEN = (254, 255)
PDO_MAX_ENTRIES = 8


def pdo_cob_id(kind: str, number: int, node_id: int) -> int:
    """Pre-defined COB-ID of ``RPDO``/``TPDO`` ``number`` (1-4)."""
    base = COB_RPDO if kind == "RPDO" else COB_TPDO
    return base[number - 1] + node_id


@dataclass(frozen=True)
class PdoEntry:
    """One object a PDO maps: its index, sub-index and length in bits."""

    index: int
    subindex: int
    bits: int

    def encode(self) -> int:
        """The mapping parameter value ``index << 16 | subindex << 8 | bits``."""
        return (self.index << 16) | (self.subindex << 8) | self.bits

    @classmethod
    def decode(cls, value: int) -> PdoEntry:
        return cls(value >> 16 & 0xFFFF, value >> 8 & 0xFF, value & 0xFF)


class PdoLayout:
    """A PDO mapping compiled to one struct: objects in mapping order, each an integer of format
    ``b B h H i I``. ``pack`` / ``unpack`` are the per-cycle path."""

    def __init__(self, objects: Sequence[tuple[int, int, str]]) -> None:
        if len(objects) > PDO_MAX_ENTRIES:
            raise ValueError(f"a PDO maps at most {PDO_MAX_ENTRIES} objects")
        self.formats = tuple(fmt for _i, _s, fmt in objects)
        self.entries = tuple(
            PdoEntry(index, sub, FORMATS[fmt].size * 8) for index, sub, fmt in objects
        )
        self.struct = Struct("<" + "".join(self.formats))
        if self.struct.size > 8:
            raise ValueError(f"PDO of {self.struct.size} bytes exceeds 8")
        self.size = self.struct.size
        self.pack: Callable[..., bytes] = self.struct.pack
        self.unpack: Callable[[bytes | bytearray], tuple[Any, ...]] = self.struct.unpack

    def mapping_values(self) -> list[int]:
        return [e.encode() for e in self.entries]

    def __eq__(self, other: object) -> bool:
        return isinstance(other, PdoLayout) and other.entries == self.entries

    def __hash__(self) -> int:
        return hash(self.entries)

    def __repr__(self) -> str:
        inner = ", ".join(f"0x{e.index:04X}:{e.subindex:02X}/{e.bits}" for e in self.entries)
        return f"PdoLayout({inner})"


__all__ = ["PDO_EVENT_DRIVEN", "PDO_INVALID", "PDO_MAX_ENTRIES", "PDO_NO_RTR", "PDO_SYNC_EVERY",
           "PdoEntry", "PdoLayout", "pdo_cob_id"]
