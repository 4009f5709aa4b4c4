"""Which step runs a plan: interpreted, the compiled step, or the compiled step on numba."""

from __future__ import annotations

import numpy as np

from runner.engine.compile import compile_step
from runner.engine.numba_step import NotAvailable, compile_numba, installed
from runner.engine.plan import Plan
from runner.errors import InputError


ENGINES = ("auto", "compiled", "numba", "interpreted", "compile")
#: ``auto`` turns to numba from this many steps: below it, numba's import and
#: the loading of its cached machine code (about a second) cost more than the
#: python compiled step spends (2-10 us a step).
NUMBA_AUTO_STEPS = 500_000


def choose_step(plan: Plan, engine: str, columns: np.ndarray | None = None):
    """The compiled step for ``plan``, or None to interpret.

    - ``compiled``: the python backend (:mod:`runner.engine.compile`); blocks without
      a compiled form run their own numpy methods inside the generated step,
      at the interpreted engine's cost, so compiling never loses.
    - ``numba``: the numba backend (:mod:`runner.engine.numba_step`); needs numba and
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
    if engine in ("numba", "compile") or (engine == "auto" and plan.n_steps >= NUMBA_AUTO_STEPS):
        if engine == "numba" or installed():
            try:
                return compile_numba(plan, columns)
            except NotAvailable as exc:
                if engine == "numba":
                    raise InputError(f"engine 'numba' cannot run diagram '{plan.diagram.name}': {exc}") from None
    return compile_step(plan, columns)
