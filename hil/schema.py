"""The configuration's schema language: fields and their checks, coercion, YAML loading and
validation of a tree of mappings, with one-line errors naming the file and the dotted key.

The configuration (:mod:`hil.config`: the robot, the case) and the fault schedules
(:mod:`hil.faults.spec`) are both written in it; neither imports the other's private helpers.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import yamlfile
from .yamlfile import excerpt


class ConfigError(ValueError):
    """A configuration problem; ``str()`` is the one-line message for the user."""


Check = Callable[[Any], "str | None"]


@dataclass(frozen=True)
class Field:
    kind: str  # "float" | "int" | "str" | "bool"
    check: Check | None = None
    doc: str = ""
    # A driver-specific key: may be left out (or null) and is then None; the drivers that need
    # it require it in _check_consistency.
    optional: bool = False


def positive(v: Any) -> str | None:
    return None if v > 0 else f"must be > 0, got {v}"


def non_negative(v: Any) -> str | None:
    return None if v >= 0 else f"must be >= 0, got {v}"


def physical(lo: float, hi: float) -> Check:
    """Positive, and within [lo, hi]: a physical quantity with bounds past which it describes
    no wheeled robot and the numbers stop meaning anything (config/robot.yaml states them)."""
    def check(v: Any) -> str | None:
        if v <= 0:
            return positive(v)
        if lo <= v <= hi:
            return None
        return f"must be between {lo:g} and {hi:g} (physical bounds), got {v:g}"

    return check


def up_to(hi: float) -> Check:
    return physical(0.0, hi)


def between(lo: float, hi: float) -> Check:
    def check(v: Any) -> str | None:
        return None if lo <= v <= hi else f"must be between {lo} and {hi}, got {v}"

    return check


def one_of(*choices: Any) -> Check:
    def check(v: Any) -> str | None:
        known = ", ".join(map(str, choices))
        return None if v in choices else f"must be one of {known}, got {excerpt(v)}"

    return check


Spec = Mapping[str, "Field | Spec"]

def opt(kind: str, check: Check | None, doc: str) -> Field:
    return Field(kind, check, doc, optional=True)


def all_optional(spec: Spec) -> bool:
    return all(
        sub.optional if isinstance(sub, Field) else all_optional(sub) for sub in spec.values()
    )


def load_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yamlfile.loads(yamlfile.read_text(path))
    except yamlfile.YamlError as e:
        raise ConfigError(f"{path}: {e}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: must hold a mapping of keys, got {type(data).__name__}")
    return data


def coerce(kind: str, value: Any) -> tuple[Any, str | None]:
    """The value as ``kind`` (ints accepted for floats), or an error text."""
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, int | float):
            return value, f"must be a number, got {type(value).__name__} {excerpt(value)}"
        try:
            number = float(value)
        except OverflowError:
            return value, f"is too large, got {excerpt(value)}"
        if not math.isfinite(number):
            return value, f"must be finite, got {value}"
        return number, None
    accepts, problem = _TYPES[kind]
    if not accepts(value):
        return value, problem(value)
    return value, None


def _typed(v: Any) -> str:
    return f"{type(v).__name__} {excerpt(v)}"


# kind -> (does the value pass as it is, what to say when it does not); floats are coerced above.
_TYPES: dict[str, tuple[Callable[[Any], bool], Callable[[Any], str]]] = {
    "int": (lambda v: isinstance(v, int) and not isinstance(v, bool),
            lambda v: f"must be an integer, got {_typed(v)}"),
    "str": (lambda v: isinstance(v, str), lambda v: f"must be a string, got {_typed(v)}"),
    "mapping": (lambda v: isinstance(v, dict),
                lambda v: f"must be a mapping of keys, got {v!r}"),
    "bool": (lambda v: isinstance(v, bool),
             lambda v: f"must be true or false, got {excerpt(v)}"),
}


def validate_tree(
    data: Mapping[str, Any], spec: Spec, source: Callable[[str], str], prefix: str = ""
) -> dict[str, Any]:
    """A validated copy of ``data``; ``source(key)`` names where a key's value came from."""
    out: dict[str, Any] = {}
    for key in data:
        if key not in spec:
            known = ", ".join(spec)
            raise ConfigError(f"{source(prefix + str(key))}: {prefix}{cut(str(key))}: unknown "
                              f"key (known here: {known})")
    for key, sub in spec.items():
        dotted = prefix + key
        if isinstance(sub, Field) and sub.optional and data.get(key) is None:
            out[key] = None
            continue
        if not isinstance(sub, Field) and data.get(key) is None and all_optional(sub):
            out[key] = validate_tree({}, sub, source, dotted + ".")  # an optional section: all off
            continue
        if key not in data:
            raise ConfigError(f"{source(dotted)}: {dotted}: missing key")
        value = data[key]
        if isinstance(sub, Field):
            value, err = coerce(sub.kind, value)
            if err is None and sub.check is not None:
                err = sub.check(value)
            if err is not None:
                raise ConfigError(f"{source(dotted)}: {dotted}: {err}")
            out[key] = value
        else:
            if not isinstance(value, dict):
                raise ConfigError(
                    f"{source(dotted)}: {dotted}: must be a mapping of keys, got "
                    f"{excerpt(value)}"
                )
            out[key] = validate_tree(value, sub, source, dotted + ".")
    return out


def lookup(spec: Spec, dotted: str) -> Field | Spec | None:
    """The schema's Field, or a mapping of them, at ``dotted``; None if it has no such key."""
    node: Any = spec
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def leaf_keys(spec: Spec, prefix: str = "") -> list[str]:
    """Every dotted key the schema knows."""
    keys: list[str] = []
    for key, sub in spec.items():
        if isinstance(sub, Field):
            keys.append(prefix + key)
        else:
            keys.extend(leaf_keys(sub, prefix + key + "."))
    return keys


def cut(text: str, limit: int = 60) -> str:
    """Text an error line echoes, cut short."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def get_path(data: Mapping[str, Any], path: Sequence[str]) -> Any:
    """The value at ``path`` (keys, outermost first); get_dotted with the key split already."""
    node: Any = data
    for part in path:
        node = node[part]
    return node


def get_dotted(data: Mapping[str, Any], dotted: str) -> Any:
    return get_path(data, dotted.split("."))
