"""The emulated drive's object dictionary, read from its EDS (beside this module)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

EDS_PATH = Path(__file__).with_name("hil_cia402.eds")

# canopen data types -> struct formats (strings have none: uploaded as bytes).
_DATA_TYPE_FORMATS = {0x1: "B", 0x2: "b", 0x3: "h", 0x4: "i", 0x5: "B", 0x6: "H", 0x7: "I"}
_STRING_TYPES = (0x9, 0xA, 0xB)


@dataclass
class Obj:
    """One object dictionary entry as the SDO server and PDOs need it."""

    name: str
    fmt: str | None  # struct format; None for strings
    readable: bool
    writable: bool
    mappable: bool
    low: int | None
    high: int | None
    default: int | str | bytes


def load_object_dictionary(eds: str | Path, node_id: int) -> dict[tuple[int, int], Obj]:
    """The entries of an EDS (parsed by ``canopen``), keyed by (index, subindex)."""
    from canopen.objectdictionary import ODVariable, import_od

    od = import_od(str(eds), node_id)
    out: dict[tuple[int, int], Obj] = {}

    def add(var: ODVariable, name: str) -> None:
        data_type = var.data_type
        fmt = _DATA_TYPE_FORMATS.get(data_type) if data_type is not None else None
        if fmt is None and data_type not in _STRING_TYPES:
            raise ValueError(f"{eds}: 0x{var.index:04X}:{var.subindex:02X} has data type "
                             f"{data_type}, which the emulated drive does not implement")
        empty: int | bytes = 0 if fmt is not None else b""
        default: int | str | bytes = var.default if var.default is not None else empty
        out[(var.index, var.subindex)] = Obj(
            name, fmt, var.readable, var.writable, bool(var.pdo_mappable), var.min, var.max,
            default,
        )

    for index in od:
        obj = od[index]
        if isinstance(obj, ODVariable):
            add(obj, obj.name)
        else:
            for sub in obj:
                var = obj[sub]
                add(var, f"{obj.name}.{var.name}")
    return out


__all__ = ["EDS_PATH", "Obj", "load_object_dictionary"]
