"""The step loops: interpreted (each block's numpy code) and through a compiled step.

Per step k, with ``t_k = k * Ts`` (computed from k, never accumulated):

1. outputs, in schedule order, of the blocks with a sample hit (``k % m == 0``
   for a block at ``m * Ts``; other blocks hold their outputs);
2. a finiteness check of the whole buffer, then the log row;
3. updates of the blocks with a hit (discrete state; continuous state over
   ``[t_k, t_k + m Ts]`` with the inputs held).
"""

from __future__ import annotations

import functools
from typing import Callable

import numpy as np

from blocks.base import Block, StepError
from runner.diagram.load import Port
from runner.engine.compile import CHUNK_STEPS, BlockFailed, NonFinite
from runner.engine.plan import Plan
from runner.errors import SimulationError
from runner.signals import stops_deferred

Sink = Callable[[int, float, np.ndarray], None]


def _quiet(loop):
    """``loop`` with numpy's floating-point warnings off: a NaN or an infinity is reported
    once, as the non-finite signal it makes (one line, exit 1), not as a warning printed
    with a source line for each operation on the way."""

    @functools.wraps(loop)
    def run(*args, **kwargs):
        with np.errstate(all="ignore"):
            return loop(*args, **kwargs)

    return run


@_quiet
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


@_quiet
def compiled_loop(plan: Plan, step, sink: Sink | None = None, progress: Callable[[int], None] | None = None) -> int:
    """:func:`step_loop` through a compiled step (:mod:`runner.engine.compile`), same contract.

    Runs in chunks so the sink (log, recording) sees every step taken, also
    when a non-finite signal or Ctrl-C stops the run inside a chunk. A sink
    with a ``rows(k0, R)`` method gets each chunk's rows at once, holding the
    step's ``columns`` of the signal buffer (all of them unless the step was
    compiled for fewer); a plain sink needs every column.
    """
    n = plan.n_steps + 1
    Ts = plan.Ts
    rows: list | None = [] if sink is not None else None

    bulk = getattr(sink, "rows", None)

    def feed(k0: int) -> None:
        # Whole or not at all: a Ctrl-C inside would drop the chunk's later steps, taken
        # but never logged.
        with stops_deferred():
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
