"""The fixed-step engine: a compiled plan and the step loop.

:func:`compile_plan` does all the work that needs the graph, once: it lays every
output port out in one signal buffer ``S`` of shape ``(batch, width)``, hands
each block views of that buffer for its inputs and outputs, and lists the
blocks in schedule order with their rate factors. :func:`step_loop` then only
steps. Per step k, with ``t_k = k * Ts`` (computed from k, never accumulated):

1. outputs, in schedule order, of the blocks with a sample hit (``k % m == 0``
   for a block at ``m * Ts``; other blocks hold their outputs);
2. a finiteness check of the whole buffer, then the log row;
3. updates of the blocks with a hit (discrete state; continuous state over
   ``[t_k, t_k + m Ts]`` with the inputs held).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from blocks.base import Block, BlockError, StepError
from runner.diagram import Diagram, Port
from runner.errors import DiagramError, InputError, Problem, SimulationError


@dataclass
class Plan:
    """Everything the step loop needs, with no graph left in it."""

    diagram: Diagram
    batch: int
    S: np.ndarray
    offsets: dict[Port, tuple[int, int]]
    outputs: list[tuple[Block, int, list[np.ndarray], list[np.ndarray]]]
    updates: list[tuple[Block, int, list[np.ndarray]]]
    blocks: list[Block] = field(default_factory=list)

    @property
    def Ts(self) -> float:
        return self.diagram.Ts

    @property
    def n_steps(self) -> int:
        return self.diagram.n_steps

    def columns(self, ports: list[Port]) -> np.ndarray:
        """Buffer column indices of ``ports``, concatenated."""
        cols = [np.arange(a, a + w) for a, w in (self.offsets[p] for p in ports)]
        return np.concatenate(cols) if cols else np.zeros(0, dtype=int)

    def finalize(self) -> None:
        for blk in self.blocks:
            blk.finalize()


def block_rng(seed: int, block_id: str) -> np.random.Generator:
    """The generator of one block: a function of the run seed and the block id only."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(block_id.encode())]))


def compile_plan(diagram: Diagram, batch: int = 1) -> Plan:
    """Lay out the signal buffer, wire views and initialize every block."""
    offsets: dict[Port, tuple[int, int]] = {}
    width = 0
    for block_id in diagram.order:
        blk = diagram.blocks[block_id]
        for p in blk.output_ports:
            w = blk.out_width[p.name]
            offsets[(block_id, p.name)] = (width, w)
            width += w
    S = np.zeros((batch, width))

    def view(port: Port) -> np.ndarray:
        a, w = offsets[port]
        return S[:, a:a + w]

    outputs, updates, blocks = [], [], []
    for block_id in diagram.order:
        blk = diagram.blocks[block_id]
        u = [view(diagram.wiring[(block_id, p.name)]) for p in blk.input_ports]
        y = [view((block_id, p.name)) for p in blk.output_ports]
        m = diagram.rate[block_id]
        outputs.append((blk, m, u, y))
        if blk.has_update:
            updates.append((blk, m, u))
        blocks.append(blk)
    plan = Plan(diagram, batch, S, offsets, outputs, updates, blocks)
    initialized = []
    try:
        for blk in blocks:
            blk.initialize(batch, block_rng(diagram.seed, blk.name))
            initialized.append(blk)
    except BaseException as exc:
        for done in initialized:
            done.finalize()
        where = f"block '{blk.name}' ({diagram.types[blk.name]})"
        if isinstance(exc, BlockError):
            sub = f".params.{exc.param}" if exc.param else ""
            raise DiagramError([Problem(str(diagram.file), f"$.blocks.{blk.name}{sub}", f"{where}: {exc}")]) from None
        if isinstance(exc, StepError):
            raise SimulationError(f"{where} failed to initialize: {exc}", block=blk.name, t=0.0, step=0) from None
        raise
    return plan


Sink = Callable[[int, float, np.ndarray], None]


def step_loop(plan: Plan, sink: Sink | None = None, progress: Callable[[int], None] | None = None,
              progress_every: int = 0, check_finite: bool = True) -> int:
    """Run every step of ``plan``; return the number of samples taken (n_steps + 1).

    ``sink(k, t, S)`` receives the buffer after the outputs of step k (log,
    recording); ``progress(k)`` is called every ``progress_every`` steps.
    Raises SimulationError naming block, port and time on a non-finite signal
    or a failing block. Does not finalize the blocks (the caller does).
    ``check_finite=False`` skips the non-finite check and lets NaN/inf ride
    in their batch rows: a sweep marks those rows failed (from its sink)
    instead of stopping every row of the batch.
    """
    Ts = plan.Ts
    n = plan.n_steps
    S = plan.S
    outputs = plan.outputs
    updates = plan.updates
    report = progress_every if progress is not None and progress_every > 0 else n + 1
    blk: Block | None = None
    k = 0
    t = 0.0
    try:
        for k in range(n + 1):
            t = k * Ts
            for blk, m, u, ys in outputs:
                if m == 1 or k % m == 0:
                    for v, value in zip(ys, blk.output(t, u)):
                        v[...] = value
            blk = None
            if check_finite and not np.isfinite(S.sum()):
                bad = _non_finite_port(plan)
                if bad is not None:
                    if sink is not None:
                        sink(k, t, S)
                    raise SimulationError(
                        f"non-finite value in '{bad[0]}.{bad[1]}' ({plan.diagram.types[bad[0]]}) at "
                        f"t = {t:.6g} s (step {k})", block=bad[0], port=bad[1], t=t, step=k)
            if sink is not None:
                sink(k, t, S)
            if k == n:
                break
            for blk, m, u in updates:
                if m == 1 or k % m == 0:
                    blk.update(t, u)
            blk = None
            if k % report == 0 and k:
                progress(k)
    except StepError as exc:
        raise SimulationError(f"block '{blk.name}' ({plan.diagram.types[blk.name]}) failed at t = {t:.6g} s "
                              f"(step {k}): {exc}", block=blk.name, t=t, step=k) from exc
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        if blk is None:
            raise
        raise SimulationError(f"block '{blk.name}' ({plan.diagram.types[blk.name]}) failed at t = {t:.6g} s "
                              f"(step {k}): {type(exc).__name__}: {exc}", block=blk.name, t=t, step=k) from exc
    return n + 1


def _non_finite_port(plan: Plan) -> Port | None:
    """The first port in schedule order holding a NaN or infinity."""
    for port, (a, w) in plan.offsets.items():
        if not np.isfinite(plan.S[:, a:a + w]).all():
            return port
    return None


def compiled_loop(plan: Plan, step, sink: Sink | None = None, progress: Callable[[int], None] | None = None) -> int:
    """:func:`step_loop` through a compiled step (:mod:`runner.compile`), same contract.

    Runs in chunks so the sink (log, recording) sees every step taken, also
    when a non-finite signal or Ctrl-C stops the run inside a chunk. A sink
    with a ``rows(k0, R)`` method gets each chunk's rows at once, holding the
    step's ``columns`` of the signal buffer (all of them unless the step was
    compiled for fewer); a plain sink needs every column.
    """
    from runner.compile import CHUNK_STEPS, BlockFailed, NonFinite

    n = plan.n_steps + 1
    Ts = plan.Ts
    rows: list | None = [] if sink is not None else None

    bulk = getattr(sink, "rows", None)

    def feed(k0: int) -> None:
        if rows:
            R = np.asarray(rows, dtype=float).reshape(len(rows), -1)
            if bulk is not None:
                bulk(k0, R)
            else:
                for i in range(len(R)):
                    sink(k0 + i, (k0 + i) * Ts, R[i:i + 1])
            rows.clear()
        plan.S[0] = step.state[:plan.S.shape[1]]

    k = 0
    while k < n:
        k1 = min(k + CHUNK_STEPS, n)
        try:
            step.run(k, k1, rows)
        except NonFinite as exc:
            feed(k)
            plan.S[0] = step.state[:plan.S.shape[1]]
            bad = _non_finite_port(plan)
            t = exc.k * Ts
            raise SimulationError(
                f"non-finite value in '{bad[0]}.{bad[1]}' ({plan.diagram.types[bad[0]]}) at "
                f"t = {t:.6g} s (step {exc.k})", block=bad[0], port=bad[1], t=t, step=exc.k) from None
        except BlockFailed as exc:
            feed(k)
            name = step.blocks[exc.index]
            t = exc.k * Ts
            what = str(exc.error) if isinstance(exc.error, StepError) else f"{type(exc.error).__name__}: {exc.error}"
            raise SimulationError(f"block '{name}' ({plan.diagram.types[name]}) failed at t = {t:.6g} s "
                                  f"(step {exc.k}): {what}", block=name, t=t, step=exc.k) from exc.error
        except BaseException:
            feed(k)
            raise
        feed(k)
        if progress is not None:
            progress(k1 - 1)
        k = k1
    return n


ENGINES = ("auto", "compiled", "numba", "interpreted", "compile")
#: ``auto`` turns to numba from this many steps: below it, numba's import and
#: the loading of its cached machine code (about a second) cost more than the
#: python compiled step spends (2-10 us a step).
NUMBA_AUTO_STEPS = 500_000


def choose_step(plan: Plan, engine: str, columns: np.ndarray | None = None):
    """The compiled step for ``plan``, or None to interpret.

    - ``compiled``: the python backend (:mod:`runner.compile`); blocks without
      a compiled form run their own numpy methods inside the generated step,
      at the interpreted engine's cost, so compiling never loses.
    - ``numba``: the numba backend (:mod:`runner.numba_step`); needs numba and
      every block compiled, else InputError saying why.
    - ``auto``: ``compiled``, or ``numba`` for runs of at least
      :data:`NUMBA_AUTO_STEPS` steps where it can run; a batch is interpreted.
    - ``compile`` (``runner run --compile``): ``numba`` where it can run
      (installed, every block compiled), else ``compiled``, whatever the length.
    - ``interpreted``: never compiles.

    ``compiled`` and ``numba`` run one sample (batch 1). ``columns`` are the
    signal-buffer columns the step's rows hold (default all).
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if engine == "interpreted" or plan.batch != 1:
        if engine in ("compiled", "numba", "compile"):
            raise ValueError("the compiled step runs one sample (batch 1)")
        return None
    from runner.compile import compile_step

    if engine in ("numba", "compile") or (engine == "auto" and plan.n_steps >= NUMBA_AUTO_STEPS):
        from runner.numba_step import NotAvailable, compile_numba, installed

        if engine == "numba" or installed():
            try:
                return compile_numba(plan, columns)
            except NotAvailable as exc:
                if engine == "numba":
                    raise InputError(f"engine 'numba' cannot run diagram '{plan.diagram.name}': {exc}") from None
    return compile_step(plan, columns)


@dataclass
class RunResult:
    """What a run produced: sample times and the recorded signals (batch x width per port)."""

    t: np.ndarray
    signals: dict[Port, np.ndarray]
    steps: int
    status: str
    error: SimulationError | None = None
    engine: str = "interpreted"
    #: Blocks that ran their numpy methods inside a compiled step.
    fallback: list[str] = field(default_factory=list)


def simulate(diagram: Diagram, *, log_path=None, record: list[Port] | None = None, batch: int = 1,
             progress: Callable[[int], None] | None = None, progress_every: int = 0,
             metadata: dict[str, str] | None = None, engine: str = "auto") -> RunResult:
    """Compile and run ``diagram``, log to MCAP at ``log_path`` (if given), record ``record`` ports.

    ``engine`` picks the step loop (:func:`choose_step`): both give the same
    results (to rounding); the compiled one is many times faster for a
    single run.

    A SimulationError is returned in the result (status "error") with the log
    finalized up to the failing step; KeyboardInterrupt finalizes the log as
    "interrupted" and propagates.
    """
    record = list(dict.fromkeys(record or []))
    plan = compile_plan(diagram, batch)
    step = None
    try:
        n = plan.n_steps + 1
        rec_cols = plan.columns(record)
        rec = np.full((n, batch, len(rec_cols)), np.nan)
        # Before the log opens, so an engine that cannot run leaves no file; numba's
        # machine code is made (or loaded) at the first step, with the log open.
        # without a log, the compiled rows need only the recorded columns
        step = choose_step(plan, engine, rec_cols if log_path is None else None)
        log = _open_log(plan, log_path, metadata) if log_path is not None else None
        taken = 0

        class Sink:
            def __call__(self, k: int, t: float, S: np.ndarray) -> None:
                nonlocal taken
                taken = k + 1
                if record:
                    rec[k] = S[:, rec_cols]
                if log is not None:
                    log.append(k, t, S[0])

            def rows(self, k0: int, R: np.ndarray) -> None:
                nonlocal taken
                taken = k0 + len(R)
                if record:
                    rec[k0:taken, 0, :] = R if log is None else R[:, rec_cols]
                if log is not None:
                    for i in range(len(R)):
                        log.append(k0 + i, (k0 + i) * diagram.Ts, R[i])

        sink = Sink()

        status, error = "ok", None
        try:
            active = sink if (record or log is not None) else None
            if step is None:
                step_loop(plan, active, progress, progress_every)
            else:
                compiled_loop(plan, step, active, progress)
            if active is None:
                taken = n
        except SimulationError as exc:
            status, error = "error", exc
        except KeyboardInterrupt:
            if log is not None:
                log.close(status="interrupted", message="interrupted (Ctrl-C)")
            raise
        except BaseException as exc:
            if log is not None:
                log.close(status="error", message=f"{type(exc).__name__}: {exc}")
            raise
        if log is not None:
            log.close(status=status, message=str(error) if error else "")
    finally:
        plan.finalize()
    signals = {}
    col = 0
    for port in record:
        w = plan.offsets[port][1]
        signals[port] = rec[:taken, :, col:col + w]
        col += w
    t = np.arange(taken) * diagram.Ts
    return RunResult(t, signals, taken, status, error, "interpreted" if step is None else step.engine,
                     [] if step is None else step.fallback)


def _open_log(plan: Plan, path, metadata: dict[str, str] | None):
    import json

    from runner.log import ChannelSpec, McapLog

    diagram = plan.diagram
    by_block: dict[str, list[tuple[str, int, int]]] = {}
    for block_id, port in diagram.log:
        a, w = plan.offsets[(block_id, port)]
        by_block.setdefault(block_id, []).append((port, w, a))
    channels = [ChannelSpec(f"/{b}", fields) for b, fields in by_block.items()]
    meta = {
        "name": diagram.name,
        "Ts": repr(diagram.Ts),
        "t_final": repr(diagram.t_final),
        "n_steps": str(diagram.n_steps),
        "seed": str(diagram.seed),
        "parameters": json.dumps({k: _jsonable(v) for k, v in diagram.parameters.items()}, sort_keys=True),
        "block_types": json.dumps(diagram.types),
        "responses": json.dumps([
            {"name": r.name, "reference": ".".join(r.reference), "output": ".".join(r.output),
             "effort": ".".join(r.effort) if r.effort else None, "limit": r.limit}
            for r in diagram.responses]),
        **(metadata or {}),
    }
    return McapLog(path, channels=channels, row_width=plan.S.shape[1], diagram_text=diagram.text,
                   diagram_name=diagram.name, metadata=meta)


def _jsonable(value):
    """A parameter value as JSON: numbers, nested lists, complex as [re, im], SISO TFs as num/den."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, complex):
        return [value.real, value.imag]
    if isinstance(value, (int, float, str, bool)) or value is None:
        return value
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "num") and hasattr(value, "den") and value.ninputs == value.noutputs == 1:
        # a SISO transfer function: runner.tf's (1-D arrays) or python-control's (nested lists)
        num, den = (c if isinstance(c, np.ndarray) else c[0][0] for c in (value.num, value.den))
        return {"num": np.asarray(num).tolist(), "den": np.asarray(den).tolist()}
    return " ".join(repr(value).split())
