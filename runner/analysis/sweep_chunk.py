"""Running one chunk of a sweep (in this process or on a Dask worker): its groups, batches and table rows.

:func:`run_chunk` is the task function of every execution mode. A chunk's
groups run as one numba batch where they can (:func:`_run_merged`), else
group by group (:func:`_run_group`); a diagram with an FMU block runs its
samples one at a time on this process's live FMU instances. See
:mod:`runner.analysis.sweep` ("Batching limits", "Per-sample results").
"""

from __future__ import annotations

import atexit
import dataclasses
import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from runner.analysis.sweep_design import SweepError, run_seed
from runner.analysis.sweep_recorder import _SCRATCH, _Recorder
from runner.diagram.load import Diagram, Port, load
from runner.errors import DiagramError, SimulationError


@dataclass(frozen=True)
class ChunkTask:
    """One chunk, in plain data: what a worker needs to load and run it."""

    path: str
    sha256: str
    overrides: dict[str, Any]
    block_overrides: dict[tuple[str, str], Any]
    t_final: float | None
    allow_user_blocks: bool
    allow_outside_data: bool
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
                   allow_user_blocks=task.allow_user_blocks, block_overrides=task.block_overrides,
                   allow_outside_data=task.allow_outside_data)
    _check_text(task, diagram.text)  # the text this load used, so no change slips in after the check
    return diagram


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
