"""The compiled step: a scheduled diagram turned into one generated Python function.

For a run of a single sample (batch 1), the engine's work per block per step
(numpy calls on ``(1, width)`` arrays, buffer copies) costs far more than the
arithmetic. The compiled step removes it: every signal component becomes a
plain Python float local, and the step loop is one generated function whose
body is the blocks' own code in schedule order:

- a block that implements ``emit(g)`` writes its output and update lines
  through the :class:`Emitter` ``g`` (see that class for the vocabulary);
- a source block (no inputs) without ``emit`` is tabulated: its own ``output`` is called at
  each of its sample hits, chunk by chunk just before the chunk runs, in step
  order (noise draws included), so the compiled run sees exactly the
  engine's values;
- any other block runs through its ordinary ``output``/``update`` methods on
  ``(1, width)`` arrays built from the floats (correct, but without the
  speed-up); :func:`compile_step` reports these blocks.

The generated source is built only from the blocks' emitted lines, whose
numbers are ``repr`` literals of floats, and names the compiler made; it
never contains text from the diagram (block ids, expressions), and it is kept
in :attr:`CompiledStep.source` for inspection.

Numerics: the emitted lines follow each block's numpy arithmetic operation
by operation (same order of sums and products), so the compiled run equals the
default engine to rounding (1e-12 is the documented bound; most blocks match
exactly, a matrix product may sum in another order).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from blocks.base import Block, NotCompiled, StepError
from runner.engine import Plan

CHUNK_STEPS = 2000


class NonFinite(Exception):
    """Raised by the generated code at the step whose signals hold a NaN or infinity."""

    def __init__(self, k: int):
        super().__init__(k)
        self.k = k


class BlockFailed(Exception):
    """Raised by the generated code when a block's code fails at step ``k``.

    ``index`` is the block's position in the plan's order, ``error`` what it raised.
    """

    def __init__(self, index: int, k: int, error: BaseException):
        super().__init__(index, k, error)
        self.index = index
        self.k = k
        self.error = error


#: What a block's code may raise that ends the run as a simulation failure
#: (as the interpreted engine treats it); anything else is a bug and propagates.
CAUGHT = (StepError, ArithmeticError, ValueError, np.linalg.LinAlgError)


@dataclass
class CompiledStep:
    """A generated step function over the plan's signals; run with :meth:`run`."""

    plan: Plan
    source: str
    function: Callable
    state: list[float]
    fallback: list[str] = field(default_factory=list)
    #: Block ids in plan order (BlockFailed.index indexes this).
    blocks: list[str] = field(default_factory=list)
    #: (source block, rate factor, its table for the current chunk, indexed by k - k0).
    sources: list[tuple[Block, int, list]] = field(default_factory=list)

    def run(self, k0: int, k1: int, rows: list | None) -> None:
        """Steps ``k0 <= k < k1`` (``k1 <= n_steps + 1``); append each step's signal row to ``rows``.

        Chunks must run in step order: the sources are tabulated chunk by
        chunk, calling their own ``output`` at each of their sample hits.
        Raises :class:`NonFinite` after appending the offending row.
        """
        Ts = self.plan.Ts
        for blk, m, table in self.sources:
            table[:] = [_source_row(blk, k * Ts) if k % m == 0 else None for k in range(k0, k1)]
        self.function(k0, k1, self.state, rows)


class Emitter:
    """What a block's ``emit(g)`` writes its code through.

    Attributes
    ----------
    u : list[list[str]]
        Per input port, per component: the name of the float holding it.
    y : list[list[str]]
        Per output port, per component: the name to assign.
    t : str
        Name of the current time (``k * Ts``).
    Ts : float
        The block's own sample period.
    """

    def __init__(self, gen: "_Generator", blk: Block, u: list[list[str]], y: list[list[str]]):
        self._gen = gen
        self._tag = gen.tag()
        self.block = blk
        self.u = u
        self.y = y
        self.t = "t"
        self.Ts = blk.Ts
        self.output_lines: list[str] = []
        self.update_lines: list[str] = []

    def state(self, value: float) -> str:
        """A new float that keeps its value from step to step, starting at ``value``."""
        return self._gen.state(float(value), self._tag)

    def temp(self) -> str:
        """A new name for a value used within one phase."""
        return self._gen.temp(self._tag)

    def bind(self, obj: Any) -> str:
        """A global name for a Python object (a function, a table) the code calls or indexes."""
        return self._gen.bind(obj)

    @staticmethod
    def const(value: float) -> str:
        """A float literal that reads back as exactly ``value``."""
        value = float(value)
        if math.isfinite(value):
            return repr(value)
        return "_nan" if math.isnan(value) else ("_inf" if value > 0 else "(-_inf)")

    def output(self, line: str) -> None:
        self.output_lines.append(line)

    def update(self, line: str) -> None:
        self.update_lines.append(line)

    def dot(self, coefficients, names: list[str]) -> str:
        """``c0*n0 + c1*n1 + ...`` without the zero terms (``0.0`` if all are zero)."""
        terms = [f"{self.const(c)}*{n}" for c, n in zip(coefficients, names) if c != 0]
        return " + ".join(terms) if terms else "0.0"

    def rk4(self, rhs: Callable, x: list[str], u: list[str], substeps: int) -> None:
        """Update lines advancing states ``x`` over ``Ts`` by RK4 with ``u`` held.

        ``rhs(t, x_tuple, u_tuple) -> tuple`` is the scalar right-hand side.
        The arithmetic is that of :func:`blocks.base.rk4`.
        """
        f = self.bind(rhs)
        h = self.Ts / substeps
        hc, h2, h6 = self.const(h), self.const(h / 2), self.const(h / 6)
        ut = "(" + "".join(f"{n}, " for n in u) + ")"
        k = [self.temp() for _ in range(4)]
        ti = self.temp()
        indent = ""
        if substeps > 1:
            i = self.temp()
            self.update(f"for {i} in range({substeps}):")
            indent = "    "
            self.update(f"{indent}{ti} = t + {i} * {hc}")
        else:
            self.update(f"{ti} = t")

        def shifted(step: str, kk: str | None) -> str:
            if kk is None:
                return "(" + "".join(f"{n}, " for n in x) + ")"
            return "(" + "".join(f"{n} + {step}*{kk}[{j}], " for j, n in enumerate(x)) + ")"

        self.update(f"{indent}{k[0]} = {f}({ti}, {shifted('', None)}, {ut})")
        self.update(f"{indent}{k[1]} = {f}({ti} + {h2}, {shifted(h2, k[0])}, {ut})")
        self.update(f"{indent}{k[2]} = {f}({ti} + {h2}, {shifted(h2, k[1])}, {ut})")
        self.update(f"{indent}{k[3]} = {f}({ti} + {hc}, {shifted(hc, k[2])}, {ut})")
        for j, n in enumerate(x):
            self.update(f"{indent}{n} = {n} + {h6}*({k[0]}[{j}] + 2*{k[1]}[{j}] + 2*{k[2]}[{j}] + {k[3]}[{j}])")


class _Generator:
    def __init__(self):
        self.state_names: list[str] = []
        self.state_values: list[float] = []
        self.globals: dict[str, Any] = {"_nan": math.nan, "_inf": math.inf, "_NonFinite": NonFinite,
                                        "_array": np.array, "_Failed": BlockFailed, "_Catch": CAUGHT}
        self._count = 0

    def tag(self) -> str:
        self._count += 1
        return f"b{self._count}"

    def state(self, value: float, tag: str) -> str:
        name = f"{tag}_x{len(self.state_names)}"
        self.state_names.append(name)
        self.state_values.append(value)
        return name

    def temp(self, tag: str) -> str:
        self._count += 1
        return f"{tag}_t{self._count}"

    def bind(self, obj: Any) -> str:
        name = f"_g{len(self.globals)}"
        self.globals[name] = obj
        return name


def _source_row(blk: Block, t: float) -> tuple[float, ...]:
    """A source's outputs at ``t``, flattened."""
    row = []
    for port, y in zip(blk.output_ports, blk.output(t, [])):
        row.extend(np.broadcast_to(np.asarray(y, dtype=float), (1, blk.out_width[port.name]))[0].tolist())
    return tuple(row)


def _fallback(e: Emitter, blk: Block) -> None:
    """Lines that call the block's own numpy methods on (1, width) arrays."""
    out = e.bind(blk.output)
    upd = e.bind(blk.update) if blk.has_update else None
    args = "[" + ", ".join(f"_array([[{', '.join(c)}{',' if len(c) == 1 else ''}]])" for c in e.u) + "]"
    ys = e.temp()
    e.output(f"{ys} = {out}(t, {args})")
    for i, comps in enumerate(e.y):
        arr = e.temp()
        e.output(f"{arr} = _array({ys}[{i}], dtype=float).reshape(-1)")
        for j, name in enumerate(comps):
            e.output(f"{name} = float({arr}[{j} if {arr}.size > 1 else 0])")
    if upd is not None:
        e.update(f"{upd}(t, {args})")


def compile_step(plan: Plan) -> CompiledStep:
    """Generate the step function of ``plan`` (batch 1). Blocks are used, not copied:
    their current state is the compiled run's initial state."""
    if plan.batch != 1:
        raise ValueError("the compiled step runs one sample (batch 1)")
    d = plan.diagram
    gen = _Generator()
    signal = {port: [f"s{a + j}" for j in range(w)] for port, (a, w) in plan.offsets.items()}
    width = plan.S.shape[1]
    out_code: list[str] = []
    upd_code: list[str] = []
    fallback = []
    names = []
    sources: list[tuple[Block, int, list]] = []
    for index, (blk, m, _, _) in enumerate(plan.outputs):
        names.append(blk.name)
        u = [signal[d.wiring[(blk.name, p.name)]] for p in blk.input_ports]
        y = [signal[(blk.name, p.name)] for p in blk.output_ports]
        e = Emitter(gen, blk, u, y)
        if not blk.input_ports and not blk.has_update and not hasattr(blk, "emit"):
            table: list = []
            sources.append((blk, m, table))
            row = e.temp()
            e.output(f"{row} = {e.bind(table)}[k - k0]")
            flat = [name for comps in y for name in comps]
            e.output(", ".join(flat) + f"{',' if len(flat) == 1 else ''} = {row}")
        else:
            try:
                if not hasattr(blk, "emit"):
                    raise NotCompiled(type(blk).type_name())
                blk.emit(e)
            except NotCompiled:
                e = Emitter(gen, blk, u, y)
                _fallback(e, blk)
                fallback.append(blk.name)
        for code, lines in ((out_code, e.output_lines), (upd_code, e.update_lines)):
            if not lines:
                continue
            # try costs nothing until it catches (Python >= 3.11): a failure names its block.
            block = ["try:", *("    " + line for line in lines),
                     "except _Catch as _e:", f"    raise _Failed({index}, k, _e) from _e"]
            if m == 1:
                code.extend(block)
            else:
                code.append(f"if k % {m} == 0:")
                code.extend("    " + line for line in block)
    signals = [f"s{i}" for i in range(width)]
    persistent = signals + gen.state_names
    values = [float(v) for v in plan.S[0]] + gen.state_values
    unpack = ", ".join(persistent) + ("," if len(persistent) == 1 else "")
    row = "(" + "".join(f"{s}, " for s in signals) + ")"
    # 0*x is 0 for every finite x and NaN for NaN or infinity: exact, and
    # cannot overflow the way a plain sum of large finite values can.
    check = " + ".join(f"0.0*{s}" for s in signals) if signals else "0.0"
    body = [
        "def _chunk(k0, k1, st, rows):",
        f"    {unpack} = st",
        f"    Ts = {Emitter.const(d.Ts)}",
        "    for k in range(k0, k1):",
        "        t = k * Ts",
        *("        " + line for line in out_code),
        "        if rows is not None:",
        f"            rows.append({row})",
        f"        _c = {check}",
        "        if _c != 0.0:",
        f"            st[:] = [{', '.join(persistent)}]",
        "            raise _NonFinite(k)",
        f"        if k == {d.n_steps}:",
        "            break",
        *("        " + line for line in upd_code),
        f"    st[:] = [{', '.join(persistent)}]",
    ]
    source = "\n".join(body) + "\n"
    namespace = dict(gen.globals)
    # The source is generated here from the blocks' emitted lines only (see the module doc).
    exec(compile(source, f"<compiled step of {d.name}>", "exec"), namespace)
    return CompiledStep(plan, source, namespace["_chunk"], values, fallback, names, sources)
