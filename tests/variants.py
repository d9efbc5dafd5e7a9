"""Variants of one configuration for the batch tests: dotted keys changed in deep copies."""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any

from hil.schema import get_path


def variants(base: dict[str, Any], changes: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One deep copy of ``base`` per change, with each dotted key of the change set to its
    value (``{"control.gains.k0": 2.0}``)."""
    out = []
    for change in changes:
        cfg = copy.deepcopy(base)
        for key, value in change.items():
            *parents, leaf = key.split(".")
            get_path(cfg, parents)[leaf] = value
        out.append(cfg)
    return out
