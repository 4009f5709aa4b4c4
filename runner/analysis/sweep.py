"""Monte Carlo and parameter sweeps of a diagram: batched, chunked, in-process or on Dask.

``runner sweep DIAGRAM -o OUTDIR`` (:mod:`runner.cli.sweep`) runs N samples of
one diagram and writes a table of per-sample parameters and response metrics,
percentile bands of every logged signal and a summary. This module (the
sweep's semantics, the spec, planning the chunks, :func:`run_sweep` and
assembling its result) and its siblings do the work and print nothing:
:mod:`runner.analysis.sweep_design` (distributions, sample values, seeds),
:mod:`runner.analysis.sweep_chunk` (running one chunk),
:mod:`runner.analysis.sweep_recorder` (what a batch records),
:mod:`runner.analysis.sweep_cluster` (Dask) and
:mod:`runner.analysis.sweep_output` (table, bands, summary, re-run command).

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
(:func:`~runner.analysis.sweep_chunk._run_merged`): the numba backend's generated code holds no numbers,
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
(lowest index on ties). :func:`~runner.analysis.sweep_output.rerun_command` is the ``runner run`` command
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

import difflib
import hashlib
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from runner.analysis.sweep_chunk import ChunkResult, ChunkTask, _release_process, run_chunk
from runner.analysis.sweep_cluster import _require_distributed, _run_local_cluster, _run_on_client, connect
from runner.analysis.sweep_design import Distribution, SweepError, design_size, sample_values
from runner.diagram.load import Diagram, Port, load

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


# -- the sweep description and its result ---------------------------------------------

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
    #: Data files (tables) may lie outside the diagram's folder (``--allow-outside-data``).
    allow_outside_data: bool = False
    #: auto, numba or interpreted (see "Batching limits").
    engine: str = "auto"


SWEEP_ENGINES = ("auto", "numba", "interpreted")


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
                allow_user_blocks=spec.allow_user_blocks, allow_outside_data=spec.allow_outside_data)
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
                    allow_user_blocks=spec.allow_user_blocks, block_overrides=block_overrides,
                    allow_outside_data=spec.allow_outside_data)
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
            t_final=spec.t_final, allow_user_blocks=spec.allow_user_blocks,
            allow_outside_data=spec.allow_outside_data, sweep_seed=seed, chunk=c,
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
