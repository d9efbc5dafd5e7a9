"""Protocol name tables kept as data: a YAML file beside the module that speaks the protocol
(package data, so a wheel has it), each table a mapping of code -> name. The module derives
its tables and named constants from it, so a code and its name are written once."""

from __future__ import annotations

from collections.abc import Mapping
from importlib import resources

import yaml

_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def load(package: str, resource: str) -> dict[str, dict[int, str]]:
    """Every table in ``package``'s data file ``resource``: table -> {code: name}, in file
    order. A key that is no integer or a name that is no string is refused (YAML reads
    ``ON`` or ``NO`` as booleans: quote such names)."""
    text = resources.files(package).joinpath(resource).read_text(encoding="utf-8")
    tables: dict[str, dict[int, str]] = {}
    for table, entries in yaml.load(text, Loader=_LOADER).items():
        for code, name in entries.items():
            if not (type(code) is int and isinstance(name, str)):
                raise ValueError(f"{package}/{resource}: {table}: {code!r}: {name!r} is not "
                                 "an integer code and its name")
        tables[str(table)] = dict(entries)
    return tables


def code(table: Mapping[int, str], name: str) -> int:
    """The code ``name`` has in ``table``; KeyError when it has none."""
    for value, text in table.items():
        if text == name:
            return value
    raise KeyError(name)
