"""The compiled step's numba backend: the generated lines compiled to machine code.

:func:`runner.engine.compile.generate` gives each block's lines. Here they become one
function over a batch of rows, compiled by numba in nopython mode::

    _run(k0, k1, kR, ST, P, BAD, R, [Q,] T0, T1, ...)

For each batch row ``r`` (skipping rows already failed, ``BAD[r] >= 0``) it
loads the row's signals and states from ``ST[r]`` and its parameters (every
constant of the blocks' code, the plants' drawn ones included) from ``P[r]``, takes the steps ``k0 <= k < k1``
exactly as the python backend does, writes the recorded signals of step
``k`` to ``R[r, :, k - kR]`` (and, every ``stride`` steps, to
``Q[k // stride, r]``), and stores the row's floats back into ``ST[r]``.
A row whose signals turn non-finite at step ``k`` stops there with
``BAD[r] = k`` (its ``ST[r]`` then holds that step's signals). Tabulated
sources (noise, tables) are read from ``T0, T1, ...``, each
``(k1 - k0, batch, width)``, filled chunk by chunk from the blocks' own
``output`` like the python backend's tables.

The rows are independent, so a row's numbers do not depend on the batch it
ran in: a sweep's sample re-runs alone bit for bit. Division by zero gives inf
or NaN as in numpy (``error_model='numpy'``); the blocks' code guards the
operations that CPython would refuse, so both backends see the same values.

Compiling takes a second or more, so the source is written once to
``<cache>/compiled/step_<hash>.py`` (``<cache>`` as in
:func:`blocks.fmu_archive.cache_root`) and compiled with numba's on-disk
cache: the next run of the same structure loads machine code (where the cache
cannot be written, a temporary folder removed at exit serves the run). Every constant
is a parameter, not a literal (:class:`runner.engine.compile.Generator`'s
``constants_as_params``), so other gains, other draws of alpha and other
samples of a sweep share one compiled function.
"""

from __future__ import annotations

import atexit
import hashlib
import importlib.util
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from blocks.base import Block
from runner.engine.compile import Generator, NonFinite, finite_check, generate, literal, source_row
from runner.engine.plan import Plan

#: Steps per call of the batched function (a chunk of tabulated sources is this long).
BATCH_CHUNK_STEPS = 2000


class NotAvailable(Exception):
    """The numba backend cannot run this plan (the message says why)."""


def installed() -> bool:
    """Whether numba can be imported (checked without importing it)."""
    return importlib.util.find_spec("numba") is not None


@dataclass
class NumbaStep:
    """A plan compiled by numba: batch rows run side by side, each its own sample.

    ``every`` are the signal-buffer columns written at every step,
    ``strided`` those written at every ``stride``-th step (a sweep's band
    points). ``ST``, ``P`` and ``BAD`` hold every row's floats between chunks.
    """

    plan: Plan
    source: str
    function: Callable
    ST: np.ndarray
    P: np.ndarray
    BAD: np.ndarray
    every: np.ndarray
    strided: np.ndarray
    stride: int
    blocks: list[str] = field(default_factory=list)
    sources: list[tuple[Block, int]] = field(default_factory=list)
    fallback: list[str] = field(default_factory=list)
    engine: str = "numba"

    @property
    def state(self) -> np.ndarray:
        """Row 0's floats (signals first), as :attr:`runner.engine.compile.CompiledStep.state`."""
        return self.ST[0]

    def run_batch(self, k0: int, k1: int, R: np.ndarray, kR: int = 0, Q: np.ndarray | None = None) -> None:
        """Steps ``k0 <= k < k1`` of every row not failed yet.

        Writes ``R[row, c, k - kR]`` (``c`` indexing :attr:`every`) and, at the
        steps with ``k % stride == 0``, ``Q[k // stride, row, c]`` (``c``
        indexing :attr:`strided`). A row failing at step ``k`` leaves the
        entries after ``k`` untouched and gets ``BAD[row] = k``.
        """
        L, B = k1 - k0, self.ST.shape[0]
        Ts = self.plan.Ts
        tables = []
        for blk, m in self.sources:
            table = np.full((L, B, sum(blk.out_width[p.name] for p in blk.output_ports)), np.nan)
            for k in range(k0 + (-k0) % m, k1, m):
                table[k - k0] = source_row(blk, k * Ts)
            tables.append(table)
        extra = (Q,) if len(self.strided) else ()
        self.function(k0, k1, kR, self.plan.n_steps, self.ST, self.P, self.BAD, R, *extra, *tables)

    def load(self) -> None:
        """Make numba load (or compile) the machine code now: an empty chunk, no step taken."""
        self.run_batch(0, 0, np.empty((self.ST.shape[0], len(self.every), 0)), 0,
                       np.empty((0, self.ST.shape[0], len(self.strided))) if len(self.strided) else None)

    def run(self, k0: int, k1: int, rows: list | None) -> None:
        """The python backend's contract (batch 1): append signal rows, raise NonFinite."""
        R = np.empty((1, len(self.every), k1 - k0))
        self.run_batch(k0, k1, R, k0)
        bad = int(self.BAD[0])
        if rows is not None:
            rows.extend(R[0, :, : (bad - k0 + 1) if bad >= 0 else k1 - k0].T)
        if bad >= 0:
            raise NonFinite(bad)


def compile_numba(plan: Plan | list[Plan], every: np.ndarray | None = None, strided: np.ndarray | None = None,
                  stride: int = 1) -> NumbaStep:
    """Compile ``plan`` (any batch) with numba; raise NotAvailable if it cannot run there.

    ``every`` defaults to all signal columns, ``strided`` to none. A list of
    plans of one structure (the same diagram with other numbers, e.g. a
    sweep's samples) runs as one batch, their rows stacked in order: the
    generated source holds no numbers, so they share it, each row with its own
    constants. Tabulated sources (noise, tables) need a single plan.
    """
    if not installed():
        raise NotAvailable("numba is not installed (pip install numba)")
    plans = [plan] if isinstance(plan, Plan) else list(plan)
    gens = [generate(p, constants_as_params=True) for p in plans]
    gen = gens[0]
    if gen.fallback:
        raise NotAvailable("blocks without a compiled form: " + ", ".join(gen.fallback))
    if gen.bound:
        raise NotAvailable("a block's compiled code calls Python objects")
    width = plans[0].S.shape[1]
    every = np.arange(width) if every is None else np.asarray(every, dtype=int)
    strided = np.zeros(0, dtype=int) if strided is None else np.asarray(strided, dtype=int)
    source = _source(plans[0], gen, every, strided, stride)
    if len(plans) > 1:
        if gen.sources:
            raise NotAvailable("several diagrams with tabulated sources (noise, tables) cannot share a batch")
        if any(g.fallback or g.bound or _source(p, g, every, strided, stride) != source
               for p, g in zip(plans[1:], gens[1:])):
            raise NotAvailable("the diagrams differ in structure")
    function = _load(source)
    ST = np.concatenate([np.concatenate([p.S, g.start_values(g.states, p.batch)], axis=1)
                         for p, g in zip(plans, gens)])
    P = np.concatenate([g.start_values(g.params, p.batch) for p, g in zip(plans, gens)])
    return NumbaStep(plans[0], source, function, ST, P, np.full(len(ST), -1, dtype=np.int64), every, strided,
                     stride, gen.names, gen.sources)


def _source(plan: Plan, gen: Generator, every: np.ndarray, strided: np.ndarray, stride: int) -> str:
    d = plan.diagram
    tables = [f"T{i}" for i in range(len(gen.sources))]
    persistent = gen.signals + list(gen.states)
    out_code: list[str] = []
    upd_code: list[str] = []
    for sec in gen.sections:
        out = sec.out
        if sec.table is not None:
            out = [f"{n} = T{sec.table}[k - k0, r, {j}]" for j, n in enumerate(sec.names)]
        for code, lines in ((out_code, out), (upd_code, sec.upd)):
            if lines and sec.m != 1:
                code.append(f"if k % {sec.m} == 0:")
                code.extend("    " + line for line in lines)
            else:
                code.extend(lines)
    record = [f"R[r, {c}, k - kR] = {gen.signals[col]}" for c, col in enumerate(every)]
    if len(strided):
        record.append(f"if k % {stride} == 0:")
        record += [f"    Q[k // {stride}, r, {c}] = {gen.signals[col]}" for c, col in enumerate(strided)]
    # the last step comes in as kN, not as a literal: the source, and so numba's cached
    # machine code, is then the same for every t_final
    args = "k0, k1, kR, kN, ST, P, BAD, R" + (", Q" if len(strided) else "") + "".join(", " + t for t in tables)
    body = [
        f"def _run({args}):",
        f"    Ts = {literal(d.Ts)}",
        "    for r in range(ST.shape[0]):",
        "        if BAD[r] >= 0:",
        "            continue",
        *(f"        {name} = ST[r, {j}]" for j, name in enumerate(persistent)),
        *(f"        {name} = P[r, {j}]" for j, name in enumerate(gen.params)),
        "        for k in range(k0, k1):",
        "            t = k * Ts",
        *("            " + line for line in out_code),
        *("            " + line for line in record),
        *("            " + line for line in finite_check(gen.signals)),
        "            if _c != 0.0:",
        "                BAD[r] = k",
        "                break",
        "            if k == kN:",
        "                break",
        *("            " + line for line in upd_code),
        *(f"        ST[r, {j}] = {name}" for j, name in enumerate(persistent)),
        "    return 0",
    ]
    return "\n".join(body) + "\n"


_HEADER = ("# Generated by runner.engine.numba_step from a diagram's compiled step; safe to delete.\n"
           "import math\n\nfrom numba import njit\n\n_nan = math.nan\n_inf = math.inf\n\n\n"
           "@njit(cache=True, error_model='numpy', nogil=True)\n")
_LOADED: dict[str, Callable] = {}


def _load(source: str) -> Callable:
    """The numba function of ``source``, from this process, the disk cache, or compiled now."""
    text = _HEADER + source
    key = hashlib.sha256(text.encode()).hexdigest()[:24]
    if key in _LOADED:
        return _LOADED[key]
    try:
        path = _write_source(cache_folder(), key, text)
    except OSError:
        # an unwritable cache costs the compilation at every run, nothing else
        folder = tempfile.mkdtemp(prefix="runner_step_")
        atexit.register(shutil.rmtree, folder, ignore_errors=True)
        path = _write_source(Path(folder), key, text)
    name = f"_runner_step_{key}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    # numba's cache finds the function's module by name when it loads machine code
    sys.modules[name] = module
    spec.loader.exec_module(module)
    _LOADED[key] = module._run
    return module._run


def _write_source(folder: Path, key: str, text: str) -> Path:
    """``folder/step_<key>.py`` holding ``text``, written atomically unless it is there."""
    path = folder / f"step_{key}.py"
    if not path.exists():
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    return path


def cache_folder() -> Path:
    """Where the generated sources and numba's machine code are kept."""
    from blocks.fmu_archive import cache_root

    return cache_root() / "compiled"
