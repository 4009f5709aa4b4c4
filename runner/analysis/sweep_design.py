"""The samples of a sweep: ``--vary`` distributions, the list/grid design, the draws and the run seeds.

What each option means, and which seed each number comes from, is in
:mod:`runner.analysis.sweep` ("What varies", "Seeding and chunking").
"""

from __future__ import annotations

import difflib
import itertools
import math
import re
import zlib
from dataclasses import dataclass
from typing import Iterable

import numpy as np

_DRAWS_TAG, _RUNS_TAG = 0, 1
"""Second seed word of the up-front draws and of the run seeds, keeping their streams apart."""


class SweepError(ValueError):
    """A sweep that cannot start: bad option, unknown parameter, unreachable cluster."""


# -- distributions --------------------------------------------------------------------

_ARITY = {"uniform": ("a", "b"), "normal": ("mu", "sigma"), "grid": ("a", "b", "n")}
_USAGE = "uniform(a,b), normal(mu,sigma), list(v1,v2,...) or grid(a,b,n)"
_VARY = re.compile(r"\s*([A-Za-z_][A-Za-z0-9_]*)\s*=\s*([A-Za-z_]+)\s*\((.*)\)\s*")


@dataclass(frozen=True)
class Distribution:
    """How one ``--vary`` parameter varies; ``kind`` is uniform, normal, list or grid."""

    kind: str
    args: tuple[float, ...]
    text: str

    @property
    def is_design(self) -> bool:
        """list and grid: fixed values combined across variables, not random draws."""
        return self.kind in ("list", "grid")

    def levels(self) -> list[float]:
        """The values of a list or grid."""
        if self.kind == "list":
            return list(self.args)
        a, b, n = self.args
        return np.linspace(a, b, int(n)).tolist()

    def draw(self, rng: np.random.Generator, n: int) -> list[float]:
        """``n`` draws of a uniform or normal variable."""
        if self.kind == "uniform":
            return rng.uniform(self.args[0], self.args[1], n).tolist()
        return rng.normal(self.args[0], self.args[1], n).tolist()


def parse_vary(text: str) -> tuple[str, Distribution]:
    """``NAME=DIST(ARGS)`` from ``--vary`` (see :mod:`runner.analysis.sweep`); raise SweepError."""
    m = _VARY.fullmatch(text)
    if not m:
        raise SweepError(f"--vary {text!r}: expected NAME=DIST(ARGS) with DIST one of {_USAGE}")
    name, kind, body = m.group(1), m.group(2), m.group(3)
    where = f"--vary {name}={kind}({body})"
    if kind not in ("uniform", "normal", "list", "grid"):
        close = difflib.get_close_matches(kind, ["uniform", "normal", "list", "grid"], n=1)
        hint = f"did you mean '{close[0]}'? " if close else ""
        raise SweepError(f"{where}: unknown distribution '{kind}' ({hint}use {_USAGE})")
    items = [s.strip() for s in body.split(",")] if body.strip() else []
    args = []
    for item in items:
        try:
            value = float(item)
        except ValueError:
            raise SweepError(f"{where}: {item!r} is not a number") from None
        if not math.isfinite(value):
            raise SweepError(f"{where}: {item!r} is not a finite number")
        args.append(value)
    if kind == "list":
        if not args:
            raise SweepError(f"{where}: list needs at least one value")
    elif len(args) != len(_ARITY[kind]):
        raise SweepError(f"{where}: {kind} takes {len(_ARITY[kind])} numbers "
                         f"({', '.join(_ARITY[kind])}), got {len(args)}")
    if kind == "uniform" and args[0] > args[1]:
        raise SweepError(f"{where}: uniform needs a <= b")
    if kind == "normal" and args[1] < 0:
        raise SweepError(f"{where}: normal needs sigma >= 0")
    if kind == "grid" and (args[2] < 1 or args[2] != int(args[2])):
        raise SweepError(f"{where}: grid needs an integer n >= 1, got {items[2]}")
    return name, Distribution(kind, tuple(args), f"{kind}({body})")


def design_size(vary: Iterable[tuple[str, Distribution]]) -> int:
    """M, the number of list/grid combinations (1 without any)."""
    return math.prod(len(d.levels()) for _, d in vary if d.is_design)


def sample_values(vary: list[tuple[str, Distribution]], n: int, seed: int) -> list[tuple]:
    """The ``--vary`` values of samples 0..n-1, one tuple per sample in ``vary`` order."""
    design = [(i, d.levels()) for i, (_, d) in enumerate(vary) if d.is_design]
    combos = list(itertools.product(*(levels for _, levels in design)))
    columns: list[list] = [[] for _ in vary]
    for j, (i, _) in enumerate(design):
        columns[i] = [combos[s % len(combos)][j] for s in range(n)]
    for i, (name, d) in enumerate(vary):
        if not d.is_design:
            rng = np.random.default_rng(np.random.SeedSequence([seed, _DRAWS_TAG, zlib.crc32(name.encode())]))
            columns[i] = d.draw(rng, n)
    return [tuple(col[s] for col in columns) for s in range(n)]


def run_seed(seed: int, chunk: int, group: int) -> int:
    """Diagram seed of group ``group`` of chunk ``chunk`` in a sweep of seed ``seed``."""
    return int(np.random.SeedSequence([seed, _RUNS_TAG, chunk, group]).generate_state(1)[0])
