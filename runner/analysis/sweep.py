"""Monte Carlo and parameter sweeps of a diagram: batched, chunked, in-process or on Dask.

``runner sweep DIAGRAM -o OUTDIR`` (:mod:`runner.cli.sweep`) runs N samples of
one diagram and writes a table of per-sample parameters and response metrics,
percentile bands of every logged signal and a summary. This module does the
work and prints nothing.

What varies
-----------
- ``alpha``: the book's parameter uncertainty. ``--alpha A`` sets the block
  parameter ``alpha = A`` on every block that has one (the design-study
  plants); each batch row then draws its own plant from the block's rng
  (:class:`blocks.plants.base.Plant`), uniformly in ``[p(1-A), p(1+A)]``.
- ``--vary NAME=DIST``, a diagram parameter (what ``--set`` reaches):

  ``uniform(a,b)``, ``normal(mu,sigma)``
      random, drawn up front for all N samples; variable ``NAME`` has its own
      stream ``SeedSequence([S, 0, crc32(NAME)])``, so sample i's value does
      not depend on N or on the other ``--vary`` options.
  ``list(v1,v2,...)``, ``grid(a,b,n)`` (``n`` values ``linspace(a, b, n)``)
      a design, not a draw: all list/grid variables together form the
      cartesian product of their values (``--vary`` order, the last one
      fastest, as :func:`itertools.product`) of M combinations, and sample i
      takes combination ``i mod M``. Without ``--samples``, N = M (each
      combination once); N = R*M gives R replicates of each (with ``--alpha``
      or random variables, each replicate has its own draws).

Seeding and chunking
--------------------
S is ``--seed`` (default: the diagram's ``seed``). The N samples are cut into
fixed chunks of ``batch_size`` samples (the last one shorter); chunk c holds
samples ``c*B .. min((c+1)*B, N) - 1``. Within a chunk the samples are grouped
by their ``--vary`` values (groups ordered by first sample): a block takes
scalar parameters, so a group is one diagram load run as one batch. Group g of
chunk c runs with diagram seed ``run_seed(S, c, g)``
(``SeedSequence([S, 1, c, g]).generate_state(1)[0]``), row r of its batch being
the group's r-th sample. Every number of a sample is therefore a function of
(diagram, overrides, S, N, batch_size, the sample index) only: not of where it
runs. In-process runs the chunks one after another in this process; on Dask
(``workers=N`` for a local cluster, ``scheduler=ADDRESS`` for an existing one)
each chunk is one task carrying the diagram path (checked on the worker
against the SHA-256 of its text), the overrides and the sample values, never
Python objects; results are gathered in chunk order. So the table and the
bands are bitwise identical in every mode. Changing ``batch_size`` changes the
chunks, hence the seeds and the draws.

Batching limits
---------------
``--alpha`` alone, and list/grid variables (few distinct combinations), batch
fully: one batch per combination per chunk. A batch runs on the numba
backend of the compiled step (:mod:`runner.engine.numba_step`: the rows side by
side, each with its own drawn plant; about 0.06 us per sample and step on
the flagship) where numba is installed and every block has a compiled form,
else on the interpreted engine's batch dimension (numpy, about 0.25 us per
sample and step plus 140 us per step). ``engine`` (``SweepSpec.engine``,
``runner sweep --engine``) chooses: ``auto`` (that rule), ``numba`` (an error
if it cannot), ``interpreted`` (numpy batches, compiled single samples never).
A continuous variable (uniform, normal) makes every
sample its own group (its own diagram load, about 4 ms for the flagship, and
its own seed). On numba the groups of a chunk still run as one batch
(:func:`_run_merged`): the numba backend's generated code holds no numbers,
so diagrams of one structure share it, each row with its own constants (1000
flagship samples with a varied gain take about 9 s, mostly the loads). Where
that cannot be (numba missing, noise or table sources, diagrams whose
structure differs, ``--engine interpreted``) each group runs alone: a group of
one sample on the python compiled step (:mod:`runner.engine.compile`; blocks without
a compiled form run their own methods inside it). The ``engine`` column says
which engine ran a sample; the numbers do not depend on it beyond rounding
(numba and the compiled step agree bit for bit). A diagram with an ``FMU`` block
cannot batch at all (an FMU instance holds one state): each sample runs with
batch 1, interpreted, and its own group seed, on one FMU instance per
process, reset between samples with :meth:`blocks.fmu.FMU.reset` (a new
diagram load per distinct parameter values, the live instance moved into
it).

Per-sample results
------------------
One table row per sample: ``sample``, ``chunk``, ``seed`` (the group's diagram
seed), ``row`` (the sample's batch row), ``engine`` (``interpreted``,
``compiled`` or ``numba``; empty when the sample did not load), the ``--vary`` values
(column = the parameter's name), the drawn plant constants (``block.constant`` for every
uncertain constant of each plant with alpha > 0, read from the plant's
``values``), then per declared response ``<name>.rise_time`` [s],
``.overshoot`` [%], ``.settling_time`` [s], ``.ss_error``, ``.peak_effort``
(:mod:`runner.analysis.metrics`; the worst over the reference's step segments: the
largest rise, overshoot and settling time, ``ss_error`` the largest
``|final error|``; rise/settling empty when a segment never rises/settles),
and ``met_spec`` (ran to the end and every response's
:func:`runner.analysis.metrics.spec_failures` is empty), ``status`` and ``failures``.

A sample whose signals go non-finite (NaN, inf) does not stop its batch or
the sweep: the step loop runs without its own finiteness check and the sweep
marks that row ``status = "non-finite"`` (naming the first port and time)
with empty metrics. A group whose diagram does not load with the sample's
values, or whose run fails (a block error), marks its rows ``"error"``.
Only samples with status ``"ok"`` enter the bands.

Bands
-----
Percentiles p5, p50, p95 (numpy's linear interpolation) over the ok samples,
of every logged port, at steps ``0, m, 2m, ...`` with the stride ``m`` the
smallest giving at most ``band_points`` points.

The worst sample and its re-run
-------------------------------
Worst: a sample that did not run to the end, else one that missed its spec,
else any; within that, the largest steady-state error over the responses
(lowest index on ties). :func:`rerun_command` is the ``runner run`` command
that re-runs one sample alone: its ``--set`` values, ``--seed`` of its group,
and for each plant with alpha > 0 ``--set-block plant.alpha=0`` plus
``--set-block plant.Js=...`` for the drawn constants (exact float text), with
``--engine`` the engine that ran the sample. Its trajectory equals the
sample's bitwise (the batched numpy operations are row-wise) when the plant
draws are the diagram's only random draws, or when the sample was alone in
its group; other random blocks (noise) draw per batch row from one stream, so
their realization in a batch of several cannot be replayed by a batch-1 run.

Dask's local cluster starts worker processes with ``spawn``: a script calling
:func:`run_sweep` with ``workers`` needs the usual ``if __name__ == "__main__":``
guard.
"""

from __future__ import annotations

import atexit
import dataclasses
import difflib
import hashlib
import itertools
import json
import math
import re
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from runner.diagram.load import Diagram, Port, load
from runner.errors import DiagramError, SimulationError

DEFAULT_BATCH_SIZE = 1000
"""Samples per chunk. Each chunk pays the interpreter's per-step cost once
(about 140 us a step on the flagship, 2.8 s for its 20001 steps) on top of
about 0.27 us per sample and step, so in-process bigger chunks are faster:
1000 samples of the flagship took 7.6 s of CPU in one chunk, 9.4 s in chunks
of 500, 12.6 s in chunks of 250 (bench/sweep.py). A chunk holds its response
signals at every step, 8 bytes x steps x batch per signal (480 MB for the
flagship's three at 1000 x 20001): lower it for long runs, and to at most
N/workers to keep every Dask worker busy."""
DEFAULT_BAND_POINTS = 1000
PERCENTILES = (5, 50, 95)
METRICS = ("rise_time", "overshoot", "settling_time", "ss_error", "peak_effort")
RESERVED_COLUMNS = ("sample", "chunk", "seed", "row", "engine", "met_spec", "status", "failures")
CONNECT_TIMEOUT = 5.0
"""Seconds to reach a ``--scheduler`` before giving up."""
WORKER_TIMEOUT = 30.0
"""Seconds to wait for a ``--scheduler`` to have at least one worker."""

_DRAWS_TAG, _RUNS_TAG = 0, 1
"""Second seed word of the up-front draws and of the run seeds, keeping their streams apart."""


class SweepError(ValueError):
    """A sweep that cannot start: bad option, unknown parameter, unreachable cluster."""


class ClusterError(RuntimeError):
    """A Dask cluster that failed while the sweep ran (a worker lost, a task that failed)."""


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
    """``NAME=DIST(ARGS)`` from ``--vary`` (see the module docstring); raise SweepError."""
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


# -- the sweep description and the chunk tasks ------------------------------------------

@dataclass(frozen=True)
class SweepSpec:
    """What to sweep; ``set_items`` are the ``--set`` texts (for the re-run command)."""

    diagram: str
    samples: int | None = None
    seed: int | None = None
    alpha: float | None = None
    vary: tuple[tuple[str, Distribution], ...] = ()
    set_items: tuple[str, ...] = ()
    t_final: float | None = None
    batch_size: int = DEFAULT_BATCH_SIZE
    band_points: int = DEFAULT_BAND_POINTS
    allow_user_blocks: bool = False
    #: auto, numba or interpreted (see "Batching limits").
    engine: str = "auto"


SWEEP_ENGINES = ("auto", "numba", "interpreted")


@dataclass(frozen=True)
class ChunkTask:
    """One chunk, in plain data: what a worker needs to load and run it."""

    path: str
    sha256: str
    overrides: dict[str, Any]
    block_overrides: dict[tuple[str, str], Any]
    t_final: float | None
    allow_user_blocks: bool
    sweep_seed: int
    chunk: int
    samples: tuple[int, ...]
    names: tuple[str, ...]
    values: tuple[tuple, ...]
    batchable: bool
    plant_columns: tuple[tuple[str, str], ...]
    band_stride: int
    band_points: int
    band_width: int
    trace: tuple[int, ...] = ()
    engine: str = "auto"


@dataclass
class ChunkResult:
    """A chunk's table rows (dicts by column), band samples ``(points, samples, width)``, traces."""

    chunk: int
    rows: list[dict[str, Any]]
    bands: np.ndarray | None
    traces: dict[int, np.ndarray] = field(default_factory=dict)


@dataclass
class SweepResult:
    """A finished sweep; see :func:`run_sweep`.

    ``rows`` holds one dict per sample keyed by ``columns``; ``bands`` is
    ``(len(PERCENTILES), points, width)`` over the logged ports ``band_ports``
    (widths ``band_widths``, concatenated) at steps ``band_steps``, from the
    ``n_band_samples`` samples that ran; ``worst`` is a sample index;
    ``traces`` maps traced sample indices to ``(steps, width)`` arrays.
    """

    spec: SweepSpec
    diagram: Diagram
    seed: int
    n_samples: int
    n_chunks: int
    mode: str
    columns: list[str]
    rows: list[dict[str, Any]]
    band_ports: list[Port]
    band_widths: list[int]
    band_steps: np.ndarray
    bands: np.ndarray
    n_band_samples: int
    worst: int
    elapsed: float
    plant_columns: list[tuple[str, str]]
    traces: dict[int, np.ndarray] = field(default_factory=dict)

    @property
    def pass_count(self) -> int:
        return sum(1 for r in self.rows if r["met_spec"])


# -- planning (main process) ----------------------------------------------------------------

def _alpha_blocks(diagram: Diagram) -> list[str]:
    return [b for b, blk in diagram.blocks.items() if "alpha" in type(blk).all_parameters()]


def _plants_with_draws(diagram: Diagram) -> list[tuple[str, str]]:
    from blocks.plants.base import Plant

    return [(b, name) for b, blk in diagram.blocks.items()
            if isinstance(blk, Plant) and blk.p["alpha"] > 0 for name in blk.uncertain]


def prepare(spec: SweepSpec, trace: Iterable[int] = ()) -> tuple[Diagram, list[ChunkTask], int]:
    """Validate ``spec`` against the diagram; return the base diagram, the chunk tasks and S."""
    from runner.diagram.load import parse_override

    if spec.samples is not None and spec.samples < 1:
        raise SweepError(f"--samples must be at least 1, got {spec.samples}")
    if spec.batch_size < 1:
        raise SweepError(f"--batch-size must be at least 1, got {spec.batch_size}")
    if spec.band_points < 1:
        raise SweepError(f"--band-points must be at least 1, got {spec.band_points}")
    if spec.seed is not None and spec.seed < 0:
        raise SweepError(f"--seed must be >= 0, got {spec.seed}")
    if spec.engine not in SWEEP_ENGINES:
        raise SweepError(f"--engine must be one of {', '.join(SWEEP_ENGINES)}, got {spec.engine!r}")
    path = Path(spec.diagram).resolve()
    overrides = dict(parse_override(item) for item in spec.set_items)
    names = [name for name, _ in spec.vary]
    for name in names:
        if names.count(name) > 1:
            raise SweepError(f"--vary {name} is given twice")
        if name in overrides:
            raise SweepError(f"--vary {name}: {name} is also given with --set")
        if name in RESERVED_COLUMNS:
            raise SweepError(f"--vary {name}: the name is a column of the sample table "
                             f"({', '.join(RESERVED_COLUMNS)}); rename the parameter")
    base = load(path, overrides=overrides, t_final=spec.t_final, seed=spec.seed,
                allow_user_blocks=spec.allow_user_blocks)
    for name in names:
        if name not in base.parameters:
            close = difflib.get_close_matches(name, list(base.parameters), n=3)
            hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
            raise SweepError(f"--vary {name}: the diagram has no parameter '{name}'{hint}")
    block_overrides: dict[tuple[str, str], Any] = {}
    if spec.alpha is not None:
        targets = _alpha_blocks(base)
        if not targets:
            raise SweepError(f"--alpha: no block of {spec.diagram} has an 'alpha' parameter "
                             f"(the design-study plants do)")
        block_overrides = {(b, "alpha"): float(spec.alpha) for b in targets}
        base = load(path, overrides=overrides, t_final=spec.t_final, seed=spec.seed,
                    allow_user_blocks=spec.allow_user_blocks, block_overrides=block_overrides)
    M = design_size(spec.vary)
    n = spec.samples
    if n is None:
        if not any(d.is_design for _, d in spec.vary):
            raise SweepError("--samples is required (unless a list or grid --vary gives the samples)")
        n = M
    seed = base.seed if spec.seed is None else spec.seed
    values = sample_values(list(spec.vary), n, seed)
    B = min(spec.batch_size, n)
    batchable = "FMU" not in base.types.values()
    stride = -(-(base.n_steps + 1) // spec.band_points)
    band_width = sum(base.blocks[b].out_width[p] for b, p in base.log)
    points = -(-(base.n_steps + 1) // stride)
    plants = tuple(_plants_with_draws(base))
    if spec.engine == "numba":
        _check_numba(base)
    trace = set(trace)
    sha = hashlib.sha256(base.text.encode("utf-8")).hexdigest()
    tasks = []
    for c, start in enumerate(range(0, n, B)):
        idx = tuple(range(start, min(start + B, n)))
        tasks.append(ChunkTask(
            path=str(path), sha256=sha, overrides=overrides, block_overrides=block_overrides,
            t_final=spec.t_final, allow_user_blocks=spec.allow_user_blocks, sweep_seed=seed, chunk=c,
            samples=idx, names=tuple(names), values=tuple(values[i] for i in idx), batchable=batchable,
            plant_columns=plants, band_stride=stride, band_points=points, band_width=band_width,
            trace=tuple(i for i in idx if i in trace), engine=spec.engine))
    return base, tasks, seed


def _check_numba(diagram: Diagram) -> None:
    """``--engine numba``: refuse up front what the numba backend cannot run."""
    from runner.engine.compile import generate
    from runner.engine.plan import compile_plan
    from runner.engine.numba_step import installed

    if not installed():
        raise SweepError("--engine numba: numba is not installed (pip install numba)")
    if "FMU" in diagram.types.values():
        raise SweepError("--engine numba: a diagram with an FMU block runs one sample at a time, interpreted")
    plan = compile_plan(diagram, 1)
    try:
        fallback = generate(plan).fallback
    finally:
        plan.finalize()
    if fallback:
        raise SweepError(f"--engine numba: blocks without a compiled form: {', '.join(fallback)}")


# -- running a chunk (worker or this process) ---------------------------------------------------

def _check_diagram_file(task: ChunkTask) -> None:
    """Fail the sweep (not the samples) when a worker cannot read the diagram the sweep started with."""
    try:
        text = Path(task.path).read_text(encoding="utf-8")
    except OSError as exc:
        raise SweepError(f"{task.path}: cannot read the diagram on this worker: {exc.strerror or exc}") from None
    _check_text(task, text)


def _check_text(task: ChunkTask, text: str) -> None:
    if hashlib.sha256(text.encode("utf-8")).hexdigest() != task.sha256:
        raise SweepError(f"{task.path}: the diagram on this worker differs from the one the sweep "
                         "started with (changed, or another file at that path)")


def _groups(task: ChunkTask) -> list[list[int]]:
    """Positions in the chunk of each group: equal ``--vary`` values (batchable) or one sample each."""
    if not task.batchable:
        return [[i] for i in range(len(task.samples))]
    groups: dict[tuple, list[int]] = {}
    for i, v in enumerate(task.values):
        groups.setdefault(v, []).append(i)
    return list(groups.values())


def _load_group(task: ChunkTask, values: dict[str, Any], seed: int) -> Diagram:
    diagram = load(task.path, overrides={**task.overrides, **values}, t_final=task.t_final, seed=seed,
                   allow_user_blocks=task.allow_user_blocks, block_overrides=task.block_overrides)
    _check_text(task, diagram.text)  # the text this load used, so no change slips in after the check
    return diagram


_SCRATCH: dict[str, np.ndarray] = {}


def _scratch(name: str, shape: tuple[int, ...]) -> np.ndarray:
    """An uninitialized array of ``shape`` reusing this process's buffer ``name``.

    Fresh memory costs a page fault per 4 kB on first touch, which on a
    virtual machine is as slow as the simulation itself at this size; the
    groups and chunks a process runs one after another reuse one buffer.
    """
    size = math.prod(shape)
    buf = _SCRATCH.get(name)
    if buf is None or buf.size < size:
        buf = _SCRATCH[name] = np.empty(size)
    return buf[:size].reshape(shape)


class _Recorder:
    """The step loop's sink: response signals every step, band points, traces, non-finite rows.

    The response signals end up as ``resp[row, column, step]``, so each row's
    metrics read contiguous arrays; they are collected ``_BLOCK`` steps at a
    time and transposed a block at a time (a cache-sized transpose, unlike one
    strided gather per row). The band points go straight into the chunk's
    array ``bands[:, band_rows]``. The compiled step hands over its rows a
    chunk at a time (:meth:`rows`). Call :meth:`finish` after the loop.
    """

    _BLOCK = 64

    def __init__(self, plan, response_ports: list[Port], band_ports: list[Port], stride: int,
                 trace_rows: list[int], bands: np.ndarray, band_rows: list[int]):
        n = plan.n_steps + 1
        batch = plan.batch
        self.resp_cols = plan.columns(response_ports)
        self.band_cols = plan.columns(band_ports)
        self.stride = stride
        self.resp = _scratch("resp", (batch, len(self.resp_cols), n))
        self._block = _scratch("block", (min(self._BLOCK, n), batch, len(self.resp_cols)))
        self._k0 = 0
        self.steps = 0
        self.bands = bands
        self.band_rows = np.asarray(band_rows)
        self.trace_rows = trace_rows
        self.trace = np.full((n, len(trace_rows), len(self.band_cols)), np.nan) if trace_rows else None
        self.bad_step = np.full(batch, -1)
        self.bad_col = np.zeros(batch, dtype=int)

    def __call__(self, k: int, t: float, S: np.ndarray) -> None:
        j = k - self._k0
        self._block[j] = S[:, self.resp_cols]
        self.steps = k + 1
        if j == len(self._block) - 1:
            self._flush()
        if k % self.stride == 0:
            self.bands[k // self.stride, self.band_rows] = S[:, self.band_cols]
        if self.trace is not None:
            self.trace[k] = S[self.trace_rows][:, self.band_cols]
        if not np.isfinite(S.sum()):
            finite = np.isfinite(S)
            new = ~finite.all(axis=1) & (self.bad_step < 0)
            self.bad_step[new] = k
            self.bad_col[new] = np.argmin(finite[new], axis=1)

    def rows(self, k0: int, R: np.ndarray) -> None:
        """Steps ``k0 .. k0 + len(R) - 1`` of a batch-1 run at once (``R[i]`` the signal row of one step)."""
        self.finish()
        k1 = k0 + len(R)
        self.resp[0, :, k0:k1] = R[:, self.resp_cols].T
        self.steps = self._k0 = k1
        ks = np.arange(k0, k1)
        hit = ks % self.stride == 0
        self.bands[ks[hit] // self.stride, self.band_rows[0]] = R[hit][:, self.band_cols]
        if self.trace is not None:
            self.trace[k0:k1, 0] = R[:, self.band_cols]
        finite = np.isfinite(R)
        bad = ~finite.all(axis=1)
        if bad.any() and self.bad_step[0] < 0:
            j = int(np.argmax(bad))
            self.bad_step[0] = k0 + j
            self.bad_col[0] = np.argmin(finite[j])

    def every_step_columns(self) -> np.ndarray:
        """The columns :meth:`run_numba` needs at every step: the responses', and the bands' for a trace."""
        return self.resp_cols if self.trace is None else np.concatenate([self.resp_cols, self.band_cols])

    def run_numba(self, step) -> None:
        """Run every step of a batch on the numba backend (:func:`_numba_batch`), recording as the loop would.

        The response columns go straight into ``resp``, the band points into
        the chunk's band array; traced rows get every step of the band columns
        (recorded for every row then, so only for the few batches a trace asks for).
        """
        from runner.engine.numba_step import BATCH_CHUNK_STEPS

        n = self.resp.shape[2]
        nr = len(self.resp_cols)
        R = self.resp if self.trace is None else np.empty((self.resp.shape[0], len(step.every), n))
        rows = self.band_rows
        contiguous = len(rows) and np.array_equal(rows, np.arange(rows[0], rows[0] + len(rows)))
        Q = self.bands[:, rows[0]:rows[0] + len(rows)] if contiguous else self.bands[:, rows]
        for k0 in range(0, n, BATCH_CHUNK_STEPS):
            step.run_batch(k0, min(k0 + BATCH_CHUNK_STEPS, n), R, 0, Q)
        if not contiguous:
            self.bands[:, rows] = Q
        if self.trace is not None:
            self.resp[:] = R[:, :nr]
            self.trace[:] = R[self.trace_rows, nr:].transpose(2, 0, 1)
        self.steps = self._k0 = n
        self.bad_step[:] = step.BAD
        width = step.plan.S.shape[1]
        for r in np.flatnonzero(step.BAD >= 0):
            self.bad_col[r] = np.argmin(np.isfinite(step.ST[r, :width]))

    def _flush(self) -> None:
        k1 = self.steps
        self.resp[:, :, self._k0:k1] = self._block[:k1 - self._k0].transpose(1, 2, 0)
        self._k0 = k1

    def finish(self) -> None:
        """Move the last partial block of response signals into ``resp``."""
        if self.steps > self._k0:
            self._flush()


def _numba_batch(plan, rec: _Recorder):
    """The numba backend for a batch, recording the response and band columns; None where it cannot run."""
    from runner.engine.numba_step import NotAvailable, compile_numba, installed

    if not installed():
        return None
    try:
        return compile_numba(plan, rec.every_step_columns(), rec.band_cols, rec.stride)
    except NotAvailable:
        return None


def _shares_a_batch(plan) -> bool:
    """Whether plans like ``plan`` (other numbers, same structure) can run as one numba batch."""
    from runner.engine.compile import generate

    gen = generate(plan)
    return not (gen.fallback or gen.bound or gen.sources)


def _column_ports(plan) -> list[Port]:
    """The port of every column of the signal buffer."""
    ports: list[Port] = [("", "")] * plan.S.shape[1]
    for port, (a, w) in plan.offsets.items():
        ports[a:a + w] = [port] * w
    return ports


def _response_row(diagram: Diagram, t: np.ndarray, resp: np.ndarray, response_ports: list[Port],
                  r: int) -> tuple[dict[str, Any], list[str]]:
    """Metric columns and spec failures of batch row ``r``."""
    from runner.analysis.metrics import response_metrics, spec_failures

    first: dict[Port, int] = {}  # column of component 0 of each port
    for p in response_ports:
        first[p] = sum(diagram.blocks[b].out_width[q] for b, q in response_ports[:response_ports.index(p)])
    out: dict[str, Any] = {}
    failures: list[str] = []
    signals = resp[r]
    for spec in diagram.responses:
        ref = signals[first[spec.reference]]
        y = signals[first[spec.output]]
        effort = signals[first[spec.effort]] if spec.effort else None
        m = response_metrics(spec.name, t, ref, y, effort, spec.limit)
        steps = [s for s in m.segments if not (s.rise_time is None and s.overshoot is None)]
        rises = [s.rise_time for s in steps]
        settles = [s.settling_time for s in steps]
        out[f"{spec.name}.rise_time"] = max(rises) if steps and None not in rises else None
        out[f"{spec.name}.overshoot"] = max(s.overshoot for s in steps) if steps else None
        out[f"{spec.name}.settling_time"] = max(settles) if steps and None not in settles else None
        out[f"{spec.name}.ss_error"] = max(abs(s.final_error) for s in steps) if steps else None
        out[f"{spec.name}.peak_effort"] = m.peak_effort
        failures += [f"{spec.name}: {f}" for f in spec_failures(m, spec.tr, spec.tolerance)]
    return out, failures


def _response_ports(diagram: Diagram) -> list[Port]:
    return list(dict.fromkeys(p for r in diagram.responses for p in (r.reference, r.output, r.effort)
                              if p is not None))


def _problems(exc: DiagramError) -> str:
    return "; ".join(p.message for p in exc.problems)


def run_chunk(task: ChunkTask) -> ChunkResult:
    """Run one chunk; the task function of every execution mode."""
    _check_diagram_file(task)
    rows: list[dict[str, Any]] = [{} for _ in task.samples]
    bands = np.full((task.band_points, len(task.samples), task.band_width), np.nan)
    traces: dict[int, np.ndarray] = {}
    groups = _groups(task)
    merged = None
    if task.batchable and task.engine != "interpreted" and len(groups) > 1:
        merged = _run_merged(task, groups, bands, traces)
    if merged is not None:
        rows = [merged[i] for i in range(len(task.samples))]
    else:
        for g, positions in enumerate(groups):
            for i, row in zip(positions, _run_group(task, g, positions, bands, traces)):
                rows[i] = row
    return ChunkResult(task.chunk, rows, bands, traces)


def _run_group(task: ChunkTask, g: int, positions: list[int], bands: np.ndarray,
               traces: dict[int, np.ndarray]) -> list[dict[str, Any]]:
    """Run group ``g`` (chunk positions ``positions``) as one batch; its rows, bands and traces."""
    from runner.engine.select import choose_step
    from runner.engine.plan import compile_plan
    from runner.engine.loops import compiled_loop, step_loop

    seed = run_seed(task.sweep_seed, task.chunk, g)
    rows = [{"sample": task.samples[i], "chunk": task.chunk, "seed": seed, "row": r, "engine": None,
             **dict(zip(task.names, task.values[i]))} for r, i in enumerate(positions)]

    def failed(message: str) -> list[dict[str, Any]]:
        for row in rows:
            row.update(met_spec=False, status="error", failures=" ".join(message.split()))
        return rows

    live = not task.batchable
    try:
        values = dict(zip(task.names, task.values[positions[0]]))
        diagram = _live_diagram(task, values, seed) if live else _load_group(task, values, seed)
    except DiagramError as exc:
        return failed(_problems(exc))
    response_ports = _response_ports(diagram)
    trace_rows = [r for r, i in enumerate(positions) if task.samples[i] in task.trace]
    plan = rec = step = None
    try:
        with np.errstate(all="ignore"):
            plan = compile_plan(diagram, len(positions))
            rec = _Recorder(plan, response_ports, list(diagram.log), task.band_stride, trace_rows, bands,
                            positions)
            if len(rec.band_cols) != task.band_width:
                raise SimulationError("the logged signals have other widths with these parameter values")
            # A batch runs on numba where it can (the rows are independent there,
            # so `runner run --engine numba` re-runs one alone), else as numpy;
            # one sample runs the compiled step (`runner run --engine compiled`).
            if task.engine == "interpreted" or not task.batchable:
                step = None
            elif plan.batch > 1 or task.engine == "numba":
                step = _numba_batch(plan, rec)
            else:
                step = choose_step(plan, "auto")
            if step is None:
                step_loop(plan, rec, check_finite=False)
            elif step.engine == "numba":
                rec.run_numba(step)
            else:
                compiled_loop(plan, step, rec)
        error = None
    except (DiagramError, SimulationError) as exc:
        error = exc
    if rec is not None:
        rec.finish()
    # the compiled step stops at a non-finite sample: that is the row's result, not a failure
    if error is not None and not (step is not None and step.engine == "compiled" and rec.bad_step[0] >= 0):
        if plan is not None:
            plan.finalize()
        if live:
            _drop_live(task)
        return failed(_problems(error) if isinstance(error, DiagramError) else str(error))
    if not live:
        plan.finalize()
    engine = "interpreted" if step is None else step.engine
    column_ports = _column_ports(plan)
    for r, row in enumerate(rows):
        _row_result(task, row, engine, diagram, r, rec, r, response_ports, column_ports)
    for j, r in enumerate(trace_rows):
        traces[task.samples[positions[r]]] = rec.trace[:, j]
    return rows


def _row_result(task: ChunkTask, row: dict[str, Any], engine: str, diagram: Diagram, plant_row: int,
                rec: _Recorder, r: int, response_ports: list[Port], column_ports: list[Port]) -> None:
    """Fill a sample's table row from recorder row ``r``; its plant is row ``plant_row`` of ``diagram``."""
    row["engine"] = engine
    for b, name in task.plant_columns:
        row[f"{b}.{name}"] = float(diagram.blocks[b].values[name][plant_row])
    if rec.bad_step[r] >= 0:
        port = column_ports[rec.bad_col[r]]
        t_bad = rec.bad_step[r] * diagram.Ts
        row.update(met_spec=False, status="non-finite",
                   failures=f"non-finite value in '{port[0]}.{port[1]}' at t = {t_bad:.6g} s")
    else:
        t = np.arange(diagram.n_steps + 1) * diagram.Ts
        metrics, failures = _response_row(diagram, t, rec.resp, response_ports, r)
        row.update(metrics)
        row.update(met_spec=not failures, status="ok", failures="; ".join(failures))


def _run_merged(task: ChunkTask, groups: list[list[int]], bands: np.ndarray,
                traces: dict[int, np.ndarray]) -> dict[int, dict[str, Any]] | None:
    """Every group of the chunk in one numba batch, each group's diagram its own rows.

    The groups keep their seeds and draws (group ``g`` is loaded with its seed
    at its batch size, as :func:`_run_group` does), so the numbers equal the
    group-by-group run's. Returns the rows by chunk position, or None where one
    batch cannot hold them (numba missing, diagrams of different structure,
    noise or table sources, a group that does not load): the caller then runs
    group by group.
    """
    from types import SimpleNamespace

    from runner.engine.plan import compile_plan
    from runner.engine.numba_step import NotAvailable, compile_numba, installed

    if not installed():
        return None
    seeds = [run_seed(task.sweep_seed, task.chunk, g) for g in range(len(groups))]
    diagrams: list[Diagram] = []
    plans = []
    try:
        with np.errstate(all="ignore"):
            for positions, seed in zip(groups, seeds):
                diagrams.append(_load_group(task, dict(zip(task.names, task.values[positions[0]])), seed))
                plans.append(compile_plan(diagrams[-1], len(positions)))
                if len(plans) == 1 and not _shares_a_batch(plans[0]):
                    return None  # known from the first group, before loading the others
            if any(p.offsets != plans[0].offsets for p in plans):
                return None
            order = [i for positions in groups for i in positions]
            response_ports = _response_ports(diagrams[0])
            trace_rows = [r for r, i in enumerate(order) if task.samples[i] in task.trace]
            stacked = SimpleNamespace(n_steps=plans[0].n_steps, batch=len(order), columns=plans[0].columns)
            rec = _Recorder(stacked, response_ports, list(diagrams[0].log), task.band_stride, trace_rows, bands,
                            order)
            if len(rec.band_cols) != task.band_width:
                return None
            try:
                step = compile_numba(plans, rec.every_step_columns(), rec.band_cols, rec.stride)
            except NotAvailable:
                return None
            rec.run_numba(step)
    except (DiagramError, SimulationError):
        return None
    finally:
        for p in plans:
            p.finalize()
    column_ports = _column_ports(plans[0])
    rows: dict[int, dict[str, Any]] = {}
    r = 0
    for g, (positions, seed, diagram) in enumerate(zip(groups, seeds, diagrams)):
        for j, i in enumerate(positions):
            row = rows[i] = {"sample": task.samples[i], "chunk": task.chunk, "seed": seed, "row": j,
                             "engine": None, **dict(zip(task.names, task.values[i]))}
            _row_result(task, row, step.engine, diagram, j, rec, r, response_ports, column_ports)
            r += 1
    for j, r in enumerate(trace_rows):
        traces[task.samples[order[r]]] = rec.trace[:, j]
    return rows


# -- FMU diagrams: one live instance per process, reset between samples -----------------

_LIVE: dict[tuple, tuple[tuple, Diagram]] = {}


def _live_key(task: ChunkTask) -> tuple:
    return (task.path, task.sha256, repr(sorted(task.overrides.items())),
            repr(sorted(task.block_overrides.items())), task.t_final)


def _live_diagram(task: ChunkTask, values: dict[str, Any], seed: int) -> Diagram:
    """The diagram of a non-batchable sample, its FMU blocks holding this process's live instances.

    Same ``--vary`` values as the last sample: the same diagram again (the
    engine's initialize resets each FMU instance). Other values: a fresh load,
    into which the live FMU blocks move (their start values updated), so the
    instances are reused; an FMU block whose other parameters changed gets a
    new instance.
    """
    key = _live_key(task)
    vkey = tuple(sorted(values.items()))
    entry = _LIVE.get(key)
    if entry is not None and entry[0] == vkey:
        diagram = dataclasses.replace(entry[1], seed=seed)
    else:
        diagram = _load_group(task, values, seed)
        if entry is not None:
            for b, old in entry[1].blocks.items():
                if diagram.types.get(b) != "FMU":
                    continue
                new = diagram.blocks[b]
                if all(repr(old.p[k]) == repr(new.p[k]) for k in new.p if k != "start_values"):
                    old.p = new.p
                    diagram.blocks[b] = old
                else:
                    old.finalize()
    _LIVE[key] = (vkey, diagram)
    return diagram


def _drop_live(task: ChunkTask) -> None:
    entry = _LIVE.pop(_live_key(task), None)
    if entry is not None:
        for blk in entry[1].blocks.values():
            blk.finalize()


def release_instances() -> None:
    """Free the FMU instances this process keeps for sweeps."""
    while _LIVE:
        _, (_, diagram) = _LIVE.popitem()
        for blk in diagram.blocks.values():
            blk.finalize()


atexit.register(release_instances)


def _release_process() -> None:
    """After a sweep: free the FMU instances and the scratch buffers of this process."""
    release_instances()
    _SCRATCH.clear()


# -- execution modes --------------------------------------------------------------------

def _run_in_process(tasks: list[ChunkTask], progress) -> list[ChunkResult]:
    results = []
    try:
        for task in tasks:
            results.append(run_chunk(task))
            if progress:
                progress(len(results), len(tasks))
    finally:
        _release_process()
    return results


def _run_on_client(client, tasks: list[ChunkTask], progress) -> list[ChunkResult]:
    from distributed import as_completed

    token = hashlib.sha256(repr((tasks[0].sha256, tasks[0].sweep_seed, time.time_ns())).encode()).hexdigest()[:12]
    futures = [client.submit(run_chunk, task, key=f"sweep-{token}-chunk-{task.chunk}", pure=False)
               for task in tasks]
    done = 0
    try:
        for future in as_completed(futures):
            if future.status == "error":
                exc = future.exception()
                if isinstance(exc, SweepError):
                    raise exc
                raise ClusterError(f"chunk {futures.index(future)} failed on the cluster: "
                                   f"{type(exc).__name__}: {exc}")
            done += 1
            if progress:
                progress(done, len(tasks))
        return client.gather(futures)
    finally:
        try:
            client.run(_release_process)
        except Exception:  # a cluster already gone has no instances left to free
            pass


def _require_distributed(option: str) -> None:
    from importlib.util import find_spec

    if find_spec("distributed") is None:
        raise SweepError(f"{option} needs Dask: pip install 'dask[distributed]' (the project's sweep extra)")


def _run_local_cluster(tasks: list[ChunkTask], workers: int, progress) -> list[ChunkResult]:
    import logging

    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        return _run_on_client(client, tasks, progress)


def connect(address: str):
    """A Dask Client of the scheduler at ``address`` that has a worker; raise SweepError."""
    from distributed import Client

    try:
        client = Client(address, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError, ValueError) as exc:
        raise SweepError(f"--scheduler {address}: cannot connect ({' '.join(str(exc).split())})") from None
    try:
        client.wait_for_workers(1, timeout=WORKER_TIMEOUT)
    except (OSError, TimeoutError):
        client.close()
        raise SweepError(f"--scheduler {address}: no worker joined within {WORKER_TIMEOUT:g} s") from None
    return client


def run_sweep(spec: SweepSpec, *, workers: int | None = None, scheduler: str | None = None,
              trace: Iterable[int] = (), progress: Callable[[int, int], None] | None = None) -> SweepResult:
    """Run the sweep: in-process (default), on ``workers`` local Dask workers, or at ``scheduler``.

    ``trace``: sample indices whose full trajectories (every logged column,
    every step) are kept in ``result.traces`` (to compare with a re-run).
    ``progress(done, total)`` is called as chunks finish.
    """
    if workers is not None and workers < 1:
        raise SweepError(f"--workers must be at least 1, got {workers}")
    if scheduler is not None or workers is not None:
        _require_distributed("--scheduler" if scheduler is not None else "--workers")
    start = time.perf_counter()
    base, tasks, seed = prepare(spec, trace)
    if scheduler is not None:
        client = connect(scheduler)
        try:
            results = _run_on_client(client, tasks, progress)
        finally:
            client.close()
        mode = f"Dask scheduler {scheduler}"
    elif workers is not None:
        results = _run_local_cluster(tasks, workers, progress)
        mode = f"{workers} local Dask worker{'s' if workers > 1 else ''}"
    else:
        results = _run_in_process(tasks, progress)
        mode = "in-process"
    results = sorted(results, key=lambda r: r.chunk)
    return _assemble(spec, base, seed, tasks, results, mode, time.perf_counter() - start)


def _assemble(spec, base: Diagram, seed: int, tasks: list[ChunkTask], results: list[ChunkResult],
              mode: str, elapsed: float) -> SweepResult:
    rows = [row for r in results for row in r.rows]
    names = [name for name, _ in spec.vary]
    plant_columns = list(tasks[0].plant_columns)
    metric_columns = [f"{r.name}.{m}" for r in base.responses for m in METRICS]
    columns = ["sample", "chunk", "seed", "row", "engine", *names, *(f"{b}.{p}" for b, p in plant_columns),
               *metric_columns, "met_spec", "status", "failures"]
    for row in rows:
        for c in columns:
            row.setdefault(c, None)
    band_ports = list(base.log)
    widths = [base.blocks[b].out_width[p] for b, p in band_ports]
    ok = np.array([row["status"] == "ok" for row in rows], dtype=bool)
    n_points = tasks[0].band_points
    samples = np.empty((n_points, int(ok.sum()), sum(widths)))
    filled = 0
    for r in results:
        keep = np.array([row["status"] == "ok" for row in r.rows], dtype=bool)
        samples[:, filled:filled + keep.sum()] = r.bands[:, keep]
        filled += keep.sum()
        r.bands = None
    if ok.any():
        bands = np.percentile(samples, PERCENTILES, axis=1, overwrite_input=True)
    else:
        bands = np.full((len(PERCENTILES), n_points, sum(widths)), np.nan)
    traces = {i: tr for r in results for i, tr in r.traces.items()}
    worst = _worst(rows, base)
    return SweepResult(spec=spec, diagram=base, seed=seed, n_samples=len(rows), n_chunks=len(tasks), mode=mode,
                       columns=columns, rows=rows, band_ports=band_ports, band_widths=widths,
                       band_steps=np.arange(n_points) * tasks[0].band_stride, bands=bands,
                       n_band_samples=int(ok.sum()), worst=worst, elapsed=elapsed,
                       plant_columns=plant_columns, traces=traces)


def worst_key(row: dict[str, Any], diagram: Diagram) -> tuple:
    """Sort key of badness: did not run to the end > missed its spec > met; then steady-state error."""
    rank = 2 if row["status"] != "ok" else 0 if row["met_spec"] else 1
    errors = [row.get(f"{r.name}.ss_error") for r in diagram.responses]
    errors = [e for e in errors if e is not None]
    return rank, max(errors) if errors else -math.inf


def _worst(rows: list[dict[str, Any]], diagram: Diagram) -> int:
    return max(range(len(rows)), key=lambda i: (*worst_key(rows[i], diagram), -i))


# -- outputs ----------------------------------------------------------------------------

def rerun_command(result: SweepResult, sample: int, program: str = "runner") -> list[str]:
    """argv of the ``runner run`` that re-runs ``sample`` alone (see the module docstring)."""
    spec = result.spec
    row = result.rows[sample]
    argv = [program, "run", spec.diagram]
    if spec.t_final is not None:
        argv += ["--t-final", repr(float(spec.t_final))]
    for item in spec.set_items:
        argv += ["--set", item]
    for name, _ in spec.vary:
        argv += ["--set", f"{name}={json.dumps(row[name])}"]
    argv += ["--seed", str(row["seed"])]
    for b in dict.fromkeys(b for b, _ in result.plant_columns):
        argv += ["--set-block", f"{b}.alpha=0"]
        argv += [a for b2, name in result.plant_columns if b2 == b
                 for a in ("--set-block", f"{b}.{name}={json.dumps(row[f'{b}.{name}'])}")]
    if row["engine"] is not None:
        argv += ["--engine", row["engine"]]
    if spec.allow_user_blocks:
        argv.append("--allow-user-blocks")
    return argv


def write_table(result: SweepResult, path: Path, fmt: str = "csv") -> Path:
    """``samples.csv`` (floats as their exact shortest text, empty for none) or ``samples.parquet``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table({c: [row[c] for row in result.rows] for c in result.columns})
        pq.write_table(table, path)
        return path
    import csv

    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(result.columns)
        for row in result.rows:
            writer.writerow(["" if row[c] is None else repr(row[c]) if isinstance(row[c], float) else row[c]
                             for c in result.columns])
    return path


def write_bands(result: SweepResult, path: Path) -> Path:
    """``bands.mcap``: channels ``/p5/<block>``, ``/p50/<block>``, ``/p95/<block>``.

    Each has the fields of the block's run-log channel (one per logged port,
    same widths), so ``/p50/satellite.phi`` plots like ``/satellite.phi`` in a
    run log; ``runner.read_log`` gives ``"p50/satellite.phi"``. One message
    per band point (``sequence`` = the step index, log time = its time).
    """
    from runner.simulation import jsonable as _jsonable
    from runner.log.writer import ChannelSpec, McapLog

    diagram = result.diagram
    width = sum(result.band_widths)
    by_block: dict[str, list[tuple[str, int, int]]] = {}
    offset = 0
    for (b, p), w in zip(result.band_ports, result.band_widths):
        by_block.setdefault(b, []).append((p, w, offset))
        offset += w
    channels = [ChannelSpec(f"/p{q}/{b}", [(p, w, qi * width + o) for p, w, o in fields])
                for qi, q in enumerate(PERCENTILES) for b, fields in by_block.items()]
    spec = result.spec
    meta = {
        "kind": "sweep bands",
        "name": diagram.name,
        "Ts": repr(diagram.Ts),
        "t_final": repr(diagram.t_final),
        "band_stride_steps": str(int(result.band_steps[1] - result.band_steps[0]) if len(result.band_steps) > 1 else 1),
        "percentiles": ",".join(map(str, PERCENTILES)),
        "samples": str(result.n_samples),
        "band_samples": str(result.n_band_samples),
        "seed": str(result.seed),
        "batch_size": str(spec.batch_size),
        "alpha": "" if spec.alpha is None else repr(spec.alpha),
        "vary": ";".join(f"{n}={d.text}" for n, d in spec.vary),
        "overrides": ";".join(spec.set_items),
        "parameters": json.dumps({k: _jsonable(v) for k, v in diagram.parameters.items()}, sort_keys=True),
    }
    row = np.empty(len(PERCENTILES) * width)
    log = McapLog(path, channels=channels, row_width=len(row), diagram_text=diagram.text,
                  diagram_name=diagram.name, metadata=meta)
    with log:
        for j, k in enumerate(result.band_steps):
            for qi in range(len(PERCENTILES)):
                row[qi * width:(qi + 1) * width] = result.bands[qi, j]
            log.append(int(k), int(k) * diagram.Ts, row)
    return Path(path)


def unsettled_counts(result: SweepResult) -> dict[str, int]:
    """Per response, the samples that ran to the end but never settled (settling time None)."""
    return {r.name: sum(1 for row in result.rows if row["status"] == "ok" and row[f"{r.name}.settling_time"] is None)
            for r in result.diagram.responses}


def write_summary(result: SweepResult, path: Path, rerun: list[str]) -> Path:
    """``summary.json``: the sweep's settings, pass rate, worst sample and its re-run command."""
    spec = result.spec
    worst = result.rows[result.worst]
    doc = {
        "diagram": spec.diagram, "name": result.diagram.name, "samples": result.n_samples, "seed": result.seed,
        "batch_size": spec.batch_size, "chunks": result.n_chunks, "alpha": spec.alpha,
        "vary": {n: d.text for n, d in spec.vary}, "set": list(spec.set_items), "t_final": result.diagram.t_final,
        "mode": result.mode, "elapsed_s": result.elapsed, "passed": result.pass_count,
        "pass_rate": result.pass_count / result.n_samples, "band_samples": result.n_band_samples,
        "worst": worst, "rerun": rerun, "did_not_settle": unsettled_counts(result),
    }
    Path(path).write_text(json.dumps(doc, indent=2, default=_jsonable_default), encoding="utf-8")
    return Path(path)


def _jsonable_default(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serializable: {type(value).__name__}")
