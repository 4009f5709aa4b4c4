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
exactly, a matrix product may sum in another order, and ``math.sin`` may
differ from ``numpy.sin`` in the last bit).

Two backends run the same lines (:mod:`runner.engine.numba_step` for the second):

- ``python``: the generated function is executed by CPython (one sample);
- ``numba``: the same lines compiled by numba in nopython mode, for one
  sample or for a batch of them (a loop over the batch rows around the step
  loop, each row with its own plant constants). It needs every block to emit
  (no fallback block, nothing bound with :meth:`Emitter.bind`), and numba.
  Both backends evaluate the same floating-point operations in the same order,
  so they agree bit for bit (tested on every diagram). Squares are written as
  products (``x * x``, as numpy computes them; CPython's ``x ** 2`` calls C
  ``pow``, which can differ in the last bit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from blocks.base import Block, NotCompiled, StepError
from runner.engine.plan import Plan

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
    """A generated step function over the plan's signals (python backend); run with :meth:`run`."""

    plan: Plan
    source: str
    function: Callable
    state: list[float]
    #: The signal-buffer columns of each row :meth:`run` appends.
    columns: np.ndarray
    fallback: list[str] = field(default_factory=list)
    #: Block ids in plan order (BlockFailed.index indexes this).
    blocks: list[str] = field(default_factory=list)
    #: (source block, rate factor, its table for the current chunk, indexed by k - k0).
    sources: list[tuple[Block, int, list]] = field(default_factory=list)
    #: The engine name a run reports (``runner run --engine``).
    engine: str = "compiled"

    def run(self, k0: int, k1: int, rows: list | None) -> None:
        """Steps ``k0 <= k < k1`` (``k1 <= n_steps + 1``); append each step's signal row to ``rows``.

        Chunks must run in step order: the sources are tabulated chunk by
        chunk, calling their own ``output`` at each of their sample hits.
        Raises :class:`NonFinite` after appending the offending row.
        """
        Ts = self.plan.Ts
        for blk, m, table in self.sources:
            # Python floats: numpy scalars would be slower and warn on inf * 0
            table[:] = [source_row(blk, k * Ts)[0].tolist() if k % m == 0 else None for k in range(k0, k1)]
        self.function(k0, k1, self.state, rows)


def literal(value: float) -> str:
    """A float literal that reads back as exactly ``value``."""
    value = float(value)
    if math.isfinite(value):
        return repr(value)
    return "_nan" if math.isnan(value) else ("_inf" if value > 0 else "(-_inf)")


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

    def __init__(self, gen: "Generator", blk: Block, u: list[list[str]], y: list[list[str]]):
        self._gen = gen
        self._tag = gen.tag()
        self.block = blk
        self.u = u
        self.y = y
        self.t = "t"
        self.Ts = blk.Ts
        self.output_lines: list[str] = []
        self.update_lines: list[str] = []

    def state(self, value) -> str:
        """A new float that keeps its value from step to step.

        ``value`` is its start: a float (the same in every batch row, e.g. a
        block's row-0 state when all rows start alike) or one value per row.
        """
        return self._gen.persistent(self._gen.states, value, self._tag, "x")

    def param(self, value) -> str:
        """A float that holds for the whole run: a float or one value per batch row (a plant's drawn constant)."""
        return self._gen.persistent(self._gen.params, value, self._tag, "p")

    def temp(self) -> str:
        """A new name for a value used within one phase."""
        return self._gen.temp(self._tag)

    def bind(self, obj: Any) -> str:
        """A global name for a Python object (a function, a table) the code calls or indexes.

        Code that binds runs on the python backend only.
        """
        return self._gen.bind(obj)

    def const(self, value: float) -> str:
        """A constant: a float literal that reads back as exactly ``value``, or, when the
        generator holds constants as parameters (the numba backend), a :meth:`param`."""
        if self._gen.constants_as_params:
            return self.param(float(value))
        return literal(value)

    def output(self, line: str) -> None:
        self.output_lines.append(line)

    def update(self, line: str) -> None:
        self.update_lines.append(line)

    def dot(self, coefficients, names: list[str]) -> str:
        """``c0*n0 + c1*n1 + ...`` without the zero terms (``0.0`` if all are zero)."""
        terms = [f"{self.const(c)}*{n}" for c, n in zip(coefficients, names) if c != 0]
        return " + ".join(terms) if terms else "0.0"

    def rk4(self, equations: Callable, x: list[str], u: list[str], substeps: int,
            constants: dict[str, str] | None = None) -> None:
        """Update lines advancing states ``x`` over ``Ts`` by RK4 with ``u`` held.

        ``equations(xp, t, x, u, v) -> tuple`` is the right-hand side written
        over numbers through the math namespace ``xp``, ``v`` the floats named
        in ``constants`` (name -> a name from :meth:`param`); it is recorded as
        inline code (:mod:`runner.engine.symbolic`) for each stage. The arithmetic is
        that of :func:`blocks.base.rk4`. Raises NotCompiled if the equations
        cannot be recorded.
        """
        from runner.engine.symbolic import Recorder, Symbol, namespace

        rec = Recorder(self.temp, self.const)
        xp = namespace(rec)
        v = {name: Symbol(rec, text) for name, text in (constants or {}).items()}
        h = self.Ts / substeps
        hc, h2, h6 = self.const(h), self.const(h / 2), self.const(h / 6)
        lines: list[str] = []
        ti = self.temp()
        indent = ""
        if substeps > 1:
            i = self.temp()
            lines.append(f"for {i} in range({substeps}):")
            indent = "    "
            lines.append(f"{indent}{ti} = t + {i} * {hc}")
        else:
            lines.append(f"{ti} = t")

        def stage(t_text: str, states: list[str]) -> list[str]:
            if t_text != ti:
                tname = self.temp()
                lines.append(f"{indent}{tname} = {t_text}")
                t_text = tname
            result = equations(xp, Symbol(rec, t_text), tuple(Symbol(rec, n) for n in states),
                               tuple(Symbol(rec, n) for n in u), v)
            lines.extend(indent + line for line in rec.lines)
            rec.lines.clear()
            if len(result) != len(x):
                raise NotCompiled(f"equations return {len(result)} derivatives for {len(x)} states")
            return [rec.text(d) for d in result]

        def shifted(step: str, k: list[str]) -> list[str]:
            names = [self.temp() for _ in x]
            lines.extend(f"{indent}{s} = {n} + {step}*{kj}" for s, n, kj in zip(names, x, k))
            return names

        k1 = stage(ti, x)
        k2 = stage(f"{ti} + {h2}", shifted(h2, k1))
        k3 = stage(f"{ti} + {h2}", shifted(h2, k2))
        k4 = stage(f"{ti} + {hc}", shifted(hc, k3))
        lines.extend(f"{indent}{n} = {n} + {h6}*({a} + 2*{b} + 2*{c} + {d})"
                     for n, a, b, c, d in zip(x, k1, k2, k3, k4))
        self.update_lines.extend(lines)


@dataclass
class Section:
    """One block's generated code, with its position in the plan and its rate factor.

    A tabulated source has no lines: ``table`` is its number among the
    tabulated sources and ``names`` its output floats, read from the table by
    the backend's own code.
    """

    index: int
    m: int
    out: list[str]
    upd: list[str]
    table: int | None = None
    names: list[str] = field(default_factory=list)


class Generator:
    """The names and start values of one compiled step, and its blocks' sections.

    ``states`` and ``params`` map a float's name to its start value, a float
    or one value per batch row. With ``constants_as_params``, every constant a
    block emits is a parameter too, so the generated source depends on the
    diagram's structure only, not on its numbers.
    """

    def __init__(self, constants_as_params: bool = False):
        self.constants_as_params = constants_as_params
        self.states: dict[str, Any] = {}
        self.params: dict[str, Any] = {}
        self.globals: dict[str, Any] = {"math": math, "_nan": math.nan, "_inf": math.inf, "_NonFinite": NonFinite,
                                        "_array": np.array, "_Failed": BlockFailed, "_Catch": CAUGHT}
        self.bound = 0
        self.sections: list[Section] = []
        self.fallback: list[str] = []
        self.names: list[str] = []
        self.sources: list[tuple[Block, int]] = []
        self.signals: list[str] = []
        self._count = 0

    def tag(self) -> str:
        self._count += 1
        return f"b{self._count}"

    def persistent(self, table: dict[str, Any], value, tag: str, kind: str) -> str:
        name = f"{tag}_{kind}{len(self.states) + len(self.params)}"
        table[name] = value
        return name

    def temp(self, tag: str) -> str:
        self._count += 1
        return f"{tag}_t{self._count}"

    def bind(self, obj: Any) -> str:
        self.bound += 1
        name = f"_g{len(self.globals)}"
        self.globals[name] = obj
        return name

    def start_values(self, table: dict[str, Any], batch: int) -> np.ndarray:
        """``(batch, len(table))`` start values of ``states`` or ``params``."""
        out = np.empty((batch, len(table)))
        for j, value in enumerate(table.values()):
            out[:, j] = value
        return out


def source_row(blk: Block, t: float) -> np.ndarray:
    """A source's outputs at ``t``, flattened per batch row: ``(batch, total width)``."""
    ys = [np.asarray(y, dtype=float) for y in blk.output(t, [])]
    batch = max((y.shape[0] for y in ys if y.ndim == 2), default=1)
    return np.concatenate([np.broadcast_to(y, (batch, blk.out_width[port.name]))
                           for port, y in zip(blk.output_ports, ys)], axis=1)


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


def generate(plan: Plan, constants_as_params: bool = False) -> Generator:
    """Every block's section of the compiled step of ``plan``, in schedule order.

    Blocks are used, not copied: their current state is the compiled run's
    initial state.
    """
    d = plan.diagram
    gen = Generator(constants_as_params)
    signal = {port: [f"s{a + j}" for j in range(w)] for port, (a, w) in plan.offsets.items()}
    gen.signals = [f"s{i}" for i in range(plan.S.shape[1])]
    for index, (blk, m, _, _) in enumerate(plan.outputs):
        gen.names.append(blk.name)
        u = [signal[d.wiring[(blk.name, p.name)]] for p in blk.input_ports]
        y = [signal[(blk.name, p.name)] for p in blk.output_ports]
        if not blk.input_ports and not blk.has_update and not hasattr(blk, "emit"):
            gen.sections.append(Section(index, m, [], [], len(gen.sources), [n for comps in y for n in comps]))
            gen.sources.append((blk, m))
            continue
        e = Emitter(gen, blk, u, y)
        try:
            if not hasattr(blk, "emit"):
                raise NotCompiled(type(blk).type_name())
            blk.emit(e)
        except NotCompiled:
            e = Emitter(gen, blk, u, y)
            _fallback(e, blk)
            gen.fallback.append(blk.name)
        gen.sections.append(Section(index, m, e.output_lines, e.update_lines))
    return gen


def _guarded(section: Section, lines: list[str], catch: bool) -> list[str]:
    """A section's lines under its sample-hit condition, in a try naming its block when ``catch``."""
    if not lines:
        return []
    if catch:
        # try costs nothing until it catches (Python >= 3.11): a failure names its block.
        lines = ["try:", *("    " + line for line in lines),
                 "except _Catch as _e:", f"    raise _Failed({section.index}, k, _e) from _e"]
    if section.m == 1:
        return lines
    return [f"if k % {section.m} == 0:", *("    " + line for line in lines)]


def finite_check(signals: list[str]) -> list[str]:
    """Lines that leave ``_c`` 0.0 when every signal is finite, NaN otherwise."""
    if not signals:
        return ["_c = 0.0"]
    # The plain sum is one add per signal; it also turns NaN when finite values
    # overflow it, so a NaN sum is confirmed term by term: 0*x is 0 for every
    # finite x and NaN for NaN or infinity, exact and free of overflow.
    return [f"_c = ({' + '.join(signals)}) * 0.0",
            "if _c != 0.0:",
            "    _c = " + " + ".join(f"0.0*{s}" for s in signals)]


def compile_step(plan: Plan, columns: np.ndarray | None = None) -> CompiledStep:
    """Generate the step function of ``plan`` (batch 1) for the python backend.

    Each step's row holds the signal-buffer ``columns`` (default all).
    """
    if plan.batch != 1:
        raise ValueError("the compiled step runs one sample (batch 1)")
    d = plan.diagram
    gen = generate(plan)
    tables: list[list] = [[] for _ in gen.sources]
    out_code: list[str] = []
    upd_code: list[str] = []
    for sec in gen.sections:
        out = sec.out
        if sec.table is not None:
            row = f"_r{sec.table}"
            out = [f"{row} = {gen.bind(tables[sec.table])}[k - k0]",
                   ", ".join(sec.names) + f"{',' if len(sec.names) == 1 else ''} = {row}"]
        out_code += _guarded(sec, out, catch=sec.table is None)
        upd_code += _guarded(sec, sec.upd, catch=True)
    signals = gen.signals
    persistent = signals + list(gen.states)
    values = [float(v) for v in plan.S[0]] + [float(v) for v in gen.start_values(gen.states, 1)[0]]
    unpack = ", ".join(persistent) + ("," if len(persistent) == 1 else "")
    params = list(gen.params)
    param_values = gen.bind([float(v) for v in gen.start_values(gen.params, 1)[0]])
    columns = np.arange(len(signals)) if columns is None else np.asarray(columns, dtype=int)
    row = "(" + "".join(f"{signals[c]}, " for c in columns) + ")"
    body = [
        "def _chunk(k0, k1, st, rows):",
        f"    {unpack} = st",
        *([f"    {', '.join(params)}, = {param_values}"] if params else []),
        f"    Ts = {literal(d.Ts)}",
        "    for k in range(k0, k1):",
        "        t = k * Ts",
        *("        " + line for line in out_code),
        "        if rows is not None:",
        f"            rows.append({row})",
        *("        " + line for line in finite_check(signals)),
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
    return CompiledStep(plan, source, namespace["_chunk"], values, columns, gen.fallback, gen.names,
                        [(blk, m, table) for (blk, m), table in zip(gen.sources, tables)])
