"""CiA 301 communication objects (0x1000-0x1FFF) this project reads and writes, their names, and
where the PDO parameter records sit."""

from __future__ import annotations

from dataclasses import dataclass

from .. import tables

# Object dictionary indices used here.
OD_DEVICE_TYPE = 0x1000
OD_ERROR_REGISTER = 0x1001
OD_ERROR_HISTORY = 0x1003  # pre-defined error field
OD_COB_ID_SYNC = 0x1005
OD_CYCLE_PERIOD = 0x1006
OD_STORE = 0x1010
OD_RESTORE = 0x1011
OD_HEARTBEAT_TIME = 0x1017
OD_RPDO_COMM = 0x1400
OD_RPDO_MAP = 0x1600
OD_TPDO_COMM = 0x1800
OD_TPDO_MAP = 0x1A00

# 0x1010 / 0x1011 sub 1 act only on their signatures, the ASCII of "save" and "load".
STORE_SIGNATURE = 0x65766173
RESTORE_SIGNATURE = 0x64616F6C



def object_label(index: int, subindex: int) -> str:
    """``0x1600:01``: an object as messages name it when they know no more."""
    return f"0x{index:04X}:{subindex:02X}"


# What error messages call the objects (PDO parameters are named by pdo_parameter).
COMMUNICATION_OBJECT_NAMES = tables.load("drivers.canopen", "objects.yaml")["object_name"]


_PDO_RECORDS = {"RPDO": (OD_RPDO_COMM, OD_RPDO_MAP), "TPDO": (OD_TPDO_COMM, OD_TPDO_MAP)}


@dataclass(frozen=True)
class PdoParameter:
    """One PDO parameter record: ``kind`` RPDO or TPDO, ``number`` 1-4, communication or
    ``mapping``."""

    kind: str
    number: int
    mapping: bool

    @property
    def index(self) -> int:
        comm, mapping = _PDO_RECORDS[self.kind]
        return (mapping if self.mapping else comm) + self.number - 1

    def __str__(self) -> str:
        return f"{self.kind}{self.number} {'mapping' if self.mapping else 'communication'}"


def pdo_parameters(kind: str, number: int) -> tuple[int, int]:
    """The communication and mapping parameter indices of ``RPDO``/``TPDO`` ``number`` (1-4)."""
    comm, mapping = _PDO_RECORDS[kind]
    return comm + number - 1, mapping + number - 1


def pdo_parameter(index: int) -> PdoParameter | None:
    """The PDO parameter record at ``index`` (0x1400-0x1403 RPDO communication, ...), or None."""
    for kind, records in _PDO_RECORDS.items():
        for mapping, base in enumerate(records):
            if base <= index < base + 4:
                return PdoParameter(kind, index - base + 1, bool(mapping))
    return None


__all__ = ["COMMUNICATION_OBJECT_NAMES", "OD_COB_ID_SYNC", "OD_CYCLE_PERIOD", "OD_DEVICE_TYPE",
           "OD_ERROR_HISTORY", "OD_ERROR_REGISTER", "OD_HEARTBEAT_TIME", "OD_RESTORE",
           "OD_RPDO_COMM", "OD_RPDO_MAP", "OD_STORE", "OD_TPDO_COMM", "OD_TPDO_MAP",
           "RESTORE_SIGNATURE", "STORE_SIGNATURE", "PdoParameter", "object_label", "pdo_parameter",
           "pdo_parameters"]
