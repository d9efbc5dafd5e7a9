"""Monte Carlo draws for sweeps: ``normal(MEAN,SD)``, ``uniform(LO,HI)``, ``lognormal(MU,SIGMA)``.

Draws are made in blocks of :data:`BLOCK` variants, each block from its own generator seeded by
(seed, block number): variant i gets the same values however the sweep is cut into chunks and
wherever a chunk runs (a thread here, a worker of a cluster).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

BLOCK = 4096

_FORM = re.compile(r"^\s*([a-z]+)\s*\(\s*([^,()]+?)\s*,\s*([^,()]+?)\s*\)\s*$")
# The distributions, named as numpy's Generator methods that draw them, with their forms.
KINDS = {
    "normal": "normal(MEAN,SD)",
    "uniform": "uniform(LO,HI)",
    "lognormal": "lognormal(MU,SIGMA): exp of normal(MU,SIGMA)",
}


@dataclass(frozen=True)
class Dist:
    """One of :data:`KINDS` with its two parameters, in the order of its form."""

    kind: str
    params: tuple[float, float]

    def __str__(self) -> str:
        return f"{self.kind}({self.params[0]:g},{self.params[1]:g})"

    def draw(self, rng: np.random.Generator, n: int) -> NDArray[np.float64]:
        values: NDArray[np.float64] = getattr(rng, self.kind)(*self.params, n)
        return values


def parse_dist(text: str) -> Dist:
    """``normal(0.2,0.01)`` and the like; ValueError with the forms known otherwise."""
    m = _FORM.match(text)
    forms = ", ".join(KINDS.values())
    if m is None or m.group(1) not in KINDS:
        raise ValueError(f"expected one of {forms}; got {text!r}")
    kind = m.group(1)
    try:
        a, b = float(m.group(2)), float(m.group(3))
    except ValueError:
        raise ValueError(f"{KINDS[kind]} takes two numbers, got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{text}: the parameters must be finite")
    if kind == "uniform" and not b > a:
        raise ValueError(f"{text}: uniform(LO,HI) needs HI > LO")
    if kind in ("normal", "lognormal") and b < 0:
        raise ValueError(f"{text}: the standard deviation must be >= 0")
    return Dist(kind, (a, b))


def draws(dists: tuple[Dist, ...], seed: int, start: int, stop: int) -> NDArray[np.float64]:
    """(stop - start, len(dists)): the values of variants start .. stop - 1."""
    out = np.empty((stop - start, len(dists)))
    first, last = start // BLOCK, (stop - 1) // BLOCK
    for block in range(first, last + 1):
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(block,)))
        values = np.column_stack([d.draw(rng, BLOCK) for d in dists])
        lo, hi = max(start, block * BLOCK), min(stop, (block + 1) * BLOCK)
        out[lo - start : hi - start] = values[lo - block * BLOCK : hi - block * BLOCK]
    return out
