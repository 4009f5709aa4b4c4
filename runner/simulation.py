"""A run: a diagram's plan stepped by the chosen engine, each step logged to MCAP.

The one place where the engine (:mod:`runner.engine`) meets the log
(:mod:`runner.log`): it opens the log with the run's channels and metadata,
feeds it every step taken and finalizes it on every way out (done, a failing
step, Ctrl-C).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from time import perf_counter
from typing import Callable, Protocol

import numpy as np

from runner.diagram.load import Diagram, Port
from runner.engine.compile import CHUNK_STEPS
from runner.engine.loops import compiled_loop, step_loop
from runner.engine.plan import Plan, compile_plan
from runner.engine.select import choose_step
from blocks.base import RunTerminated
from runner.errors import LogFailed, LogWriterError, SimulationError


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
    #: Seconds in the step loop itself (the blocks' code), without logging, taps and loading.
    loop_seconds: float = 0.0
    #: Seconds numba took to load (or compile) the step's machine code; 0 for other engines.
    load_seconds: float = 0.0


class Tap(Protocol):
    """Something that watches ports over a run: ``feed(t, values)`` per chunk of steps.

    ``values`` has shape ``(steps, batch, columns)``, the ports' columns concatenated in
    ``ports`` order; the array is reused after the call, so a tap keeps a copy of what it
    needs.
    """

    ports: list[Port]

    def feed(self, t: np.ndarray, values: np.ndarray) -> None: ...


class _Recording:
    """The ``record`` ports' values, kept as the run goes (memory grows with the steps taken only)."""

    def __init__(self, ports: list[Port]):
        self.ports = ports
        self.chunks: list[np.ndarray] = []

    def feed(self, t: np.ndarray, values: np.ndarray) -> None:
        self.chunks.append(values.copy())

    def signals(self, plan: Plan, batch: int) -> dict[Port, np.ndarray]:
        width = sum(plan.offsets[p][1] for p in self.ports)
        rec = np.concatenate(self.chunks) if self.chunks else np.empty((0, batch, width))
        out, col = {}, 0
        for port in self.ports:
            w = plan.offsets[port][1]
            out[port] = rec[:, :, col:col + w]
            col += w
        return out


def simulate(diagram: Diagram, *, log_path=None, record: list[Port] | None = None, batch: int = 1,
             progress: Callable[[int], None] | None = None, progress_every: int = 0,
             metadata: dict[str, str] | None = None, engine: str = "auto",
             taps: list[Tap] = ()) -> RunResult:
    """Compile and run ``diagram``, log to MCAP at ``log_path`` (if given), record ``record`` ports.

    ``engine`` picks the step loop (:func:`choose_step`): both give the same
    results (to rounding); the compiled one is many times faster for a
    single run. ``taps`` (:class:`Tap`) see their ports' values chunk by chunk as the
    run goes, so what they compute (response metrics, say) needs no stored signal.

    A SimulationError is returned in the result (status "error") with the log
    finalized up to the failing step; KeyboardInterrupt finalizes the log as
    "interrupted" and propagates.
    """
    record = list(dict.fromkeys(record or []))
    recording = _Recording(record) if record else None
    taps = [*taps, *([recording] if recording else [])]
    tapped = list(dict.fromkeys(p for tap in taps for p in tap.ports))
    plan = compile_plan(diagram, batch)
    step = None
    try:
        n = plan.n_steps + 1
        tap_cols = plan.columns(tapped)
        # each tap's columns within the tapped ones
        position = {c: i for i, c in enumerate(tap_cols.tolist())}
        picks = [np.array([position[c] for c in plan.columns(tap.ports).tolist()], dtype=int) for tap in taps]
        # Before the log opens, so an engine that cannot run leaves no file; numba's
        # machine code is made (or loaded) at the first step, with the log open.
        # without a log, the compiled rows need only the tapped columns
        step = choose_step(plan, engine, tap_cols if log_path is None else None)
        log = _open_log(plan, log_path, metadata) if log_path is not None else None
        taken = 0
        buffer = np.empty((CHUNK_STEPS, batch, len(tap_cols)))
        held = 0  # steps in ``buffer`` not yet fed to the taps

        def feed_taps(k0: int, values: np.ndarray) -> None:
            t = (k0 + np.arange(len(values))) * diagram.Ts
            for tap, pick in zip(taps, picks):
                tap.feed(t, values[:, :, pick])

        def flush() -> None:
            nonlocal held
            if held:
                feed_taps(taken - held, buffer[:held])
                held = 0

        sink_seconds = 0.0  # in the sink: the log and the taps, not the step

        class Sink:
            def __call__(self, k: int, t: float, S: np.ndarray) -> None:
                nonlocal taken, held, sink_seconds
                entered = perf_counter()
                taken = k + 1
                if taps:
                    buffer[held] = S[:, tap_cols]
                    held += 1
                    if held == CHUNK_STEPS:
                        flush()
                if log is not None:
                    log.append(k, t, S[0])
                sink_seconds += perf_counter() - entered

            def rows(self, k0: int, R: np.ndarray) -> None:
                nonlocal taken, sink_seconds
                entered = perf_counter()
                taken = k0 + len(R)
                if taps:
                    feed_taps(k0, (R if log is None else R[:, tap_cols])[:, None, :])
                if log is not None:
                    for i in range(len(R)):
                        log.append(k0 + i, (k0 + i) * diagram.Ts, R[i])
                sink_seconds += perf_counter() - entered

        sink = Sink()

        status, error = "ok", None
        load_seconds = loop_seconds = 0.0
        try:
            active = sink if (taps or log is not None) else None
            started = perf_counter()
            try:
                if hasattr(step, "load"):
                    step.load()
                    load_seconds = perf_counter() - started
                if step is None:
                    step_loop(plan, active, progress, progress_every)
                else:
                    compiled_loop(plan, step, active, progress)
            finally:
                loop_seconds = perf_counter() - started - load_seconds - sink_seconds
                flush()
            if active is None:
                taken = n
        except SimulationError as exc:
            status, error = "error", exc
        except RunTerminated as exc:  # a block (an FMU) ended the run: a normal end, logged as such
            status, error = "terminated", None
            if log is not None:
                log.close(status=status, message=str(exc))
                log = None
        except LogWriterError as exc:  # the log is finalized as far as it could be, or removed
            status, error = "error", LogFailed(str(exc))
            log = None
        except KeyboardInterrupt as exc:
            if log is not None:
                log.close(status="interrupted", message=getattr(exc, "reason", "interrupted (Ctrl-C)"))
            raise
        except BaseException as exc:
            if log is not None:
                log.close(status="error", message=f"{type(exc).__name__}: {exc}")
            raise
        if log is not None:
            try:
                log.close(status=status, message=str(error) if error else "")
            except LogWriterError as exc:
                status, error = "error", LogFailed(str(exc))
    finally:
        plan.finalize()
    signals = recording.signals(plan, batch) if recording else {}
    t = np.arange(taken) * diagram.Ts
    return RunResult(t, signals, taken, status, error, "interpreted" if step is None else step.engine,
                     [] if step is None else step.fallback, loop_seconds, load_seconds)


def _open_log(plan: Plan, path, metadata: dict[str, str] | None):
    from runner.log.writer import DEFAULT_CHUNK_STEPS, ChannelSpec, McapLog  # mcap only for a run that logs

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
        "parameters": json.dumps({k: jsonable(v) for k, v in diagram.parameters.items()}, sort_keys=True),
        "block_types": json.dumps(diagram.types),
        "responses": json.dumps([
            {"name": r.name, "reference": ".".join(r.reference), "output": ".".join(r.output),
             "effort": ".".join(r.effort) if r.effort else None, "limit": r.limit}
            for r in diagram.responses]),
        **(metadata or {}),
    }
    # A run longer than a buffer gets its writer process from the start, so a crash of this
    # process (a segfault in an FMU, SIGKILL) at any step leaves a log the writer finalizes.
    background = True if diagram.n_steps + 1 > DEFAULT_CHUNK_STEPS else None
    return McapLog(path, channels=channels, row_width=plan.S.shape[1], diagram_text=diagram.text,
                   diagram_name=diagram.name, metadata=meta, background=background)


def jsonable(value):
    """A parameter value as JSON: numbers, nested lists, complex as [re, im], SISO TFs as num/den."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, complex):
        return [value.real, value.imag]
    if isinstance(value, (int, float, str, bool)) or value is None:
        return value
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if hasattr(value, "num") and hasattr(value, "den") and value.ninputs == value.noutputs == 1:
        # a SISO transfer function: runner.diagram.transfer_function's (1-D arrays) or python-control's (nested lists)
        num, den = (c if isinstance(c, np.ndarray) else c[0][0] for c in (value.num, value.den))
        return {"num": np.asarray(num).tolist(), "den": np.asarray(den).tolist()}
    return " ".join(repr(value).split())
