"""Linearization of a whole diagram around its trajectory, from the engine's own step.

The diagram runs (interpreted engine) to step ``K = round(T / Ts)``; the state
there, ``x_K``, stacks the float state of every block (:meth:`blocks.base.Block.get_state`:
plant states, controller and filter states, previous inputs). One step of the engine
at ``t_K`` is then a map

    x_{K+1} = f(x_K, d_K),    y_K = h(x_K, d_K)

from the state and an additive perturbation ``d`` injected at chosen signals to the
next state and the signals read, and its Jacobians at ``d = 0`` are the
discrete-time (Ts) model

    dx_{k+1} = A dx_k + B d_k,    dy_k = C dx_k + D d_k,

with ``A = df/dx``, ``B = df/dd``, ``C = dh/dx``, ``D = dh/dd`` by central
differences, ``(f(v + h_j e_j) - f(v - h_j e_j)) / (2 h_j)`` with the step
``h_j = STEP (1 + |v_j|)`` on each component ``v_j`` (exact to rounding for the
linear blocks; the plants' RK4 step is smooth), divided by ``SHRINK`` until the
differences of two steps agree to 1e-5 where a step reached a limit (a saturation
close to the operating point). Non-float state (a reset edge
detector, a noise generator) is restored with the rest before each evaluation,
so noise draws are the same in every evaluation and cancel.

A signal is ``BLOCK.PORT``: an output port (the perturbation reaches every input
it drives) or an input port (only that block sees it). Opening the loop at a
signal (:func:`loop_transfer`) feeds the blocks downstream of it the operating
value plus ``d`` instead of what upstream computes, and reads what upstream
computes: the negative of the loop transfer.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from blocks.base import Block, BlockError
from runner.diagram.load import Diagram
from runner.engine.loops import step_loop
from runner.engine.plan import Plan, compile_plan
from runner.errors import InputError

#: Relative central-difference step: ``h = STEP (1 + |v|)``.
STEP = 1e-6
#: The step is divided by SHRINK (at most SHRINK_TRIES times) until two steps agree.
SHRINK, SHRINK_TRIES = 10.0, 4


@dataclass(frozen=True)
class Signal:
    """A signal named ``block.port``: an output port (``is_input`` False) or an input port."""

    block: str
    port: str
    is_input: bool
    width: int

    @property
    def name(self) -> str:
        return f"{self.block}.{self.port}"

    def channel_names(self) -> list[str]:
        """Names in python-control, which reserves '.' for its subsystems: ``block:port[i]``."""
        name = f"{self.block}:{self.port}"
        return [name] if self.width == 1 else [f"{name}[{i}]" for i in range(self.width)]


def signal(diagram: Diagram, ref: str, option: str) -> Signal:
    """Resolve ``BLOCK.PORT`` (``option`` names the command-line option in the message).

    Raises InputError naming the diagram file, the block and the ports it has.
    """
    block_id, dot, port = ref.partition(".")
    where = f"{diagram.file}: {option} {ref}"
    if not dot or not block_id or not port:
        raise InputError(f"{where}: expected BLOCK.PORT")
    blk = diagram.blocks.get(block_id)
    if blk is None:
        raise InputError(f"{where}: the diagram has no block '{block_id}' (blocks: {', '.join(diagram.blocks)})")
    outputs = [p.name for p in blk.output_ports]
    inputs = [p.name for p in blk.input_ports]
    if port in outputs:
        return Signal(block_id, port, False, blk.out_width[port])
    if port in inputs:
        return Signal(block_id, port, True, blk.in_width[port])
    raise InputError(f"{where}: block '{block_id}' ({diagram.types[block_id]}) has no port '{port}' "
                     f"(inputs: {', '.join(inputs) or 'none'}; outputs: {', '.join(outputs) or 'none'})")


def operating_plan(diagram: Diagram, at: float) -> tuple[Plan, int]:
    """The plan run up to step ``K = round(at / Ts)``: every block holds ``x_K``, before step K's outputs.

    Raises InputError when ``at`` is outside ``[0, t_final]``, a block runs slower than
    Ts or cannot save its state.
    """
    if not 0 <= at <= diagram.t_final * (1 + 1e-12):
        raise InputError(f"{diagram.file}: --at {at:g} s is outside the run, [0, {diagram.t_final:g}] s")
    slow = [b for b, m in diagram.rate.items() if m != 1]
    if slow:
        raise InputError(f"{diagram.file}: block '{slow[0]}' runs at {diagram.rate[slow[0]]} Ts: linearization "
                         f"needs every block at the diagram's Ts = {diagram.Ts:g} s")
    for block_id, blk in diagram.blocks.items():
        try:
            blk.get_state()
        except BlockError as exc:
            raise InputError(f"{diagram.file}: block '{block_id}': {exc}, so the diagram cannot be "
                             f"linearized") from None
    K = int(round(at / diagram.Ts))
    plan = compile_plan(dataclasses.replace(diagram, t_final=max(K - 1, 0) * diagram.Ts))
    try:
        if K > 0:
            # steps 0..K-1 and the last one's update: the engine's loop stops before it
            step_loop(plan)
            for blk, _, u in plan.updates:
                blk.update((K - 1) * diagram.Ts, u)
    except BaseException:
        plan.finalize()
        raise
    return plan, K


class StepMap:
    """One engine step at ``t_K`` as a function of the flat state and the injected perturbation.

    ``inputs`` are the signals where ``d`` is added (``open_at`` is one of them when the
    loop is opened there, see the module docstring), ``outputs`` the signals read.
    """

    def __init__(self, plan: Plan, k: int, inputs: list[Signal], outputs: list[Signal],
                 open_at: Signal | None = None):
        self.plan = plan
        self.t = k * plan.Ts
        self.inputs = inputs
        self.outputs = outputs
        self.open_at = open_at
        self.snapshot = [blk.get_state() for blk in plan.blocks]
        self.layout = [(i, name, np.shape(value)) for i, state in enumerate(self.snapshot)
                       for name, value in state.items() if _is_float_array(value)]
        sizes = [int(np.prod(shape)) for _, _, shape in self.layout]
        self.bounds = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.x0 = np.concatenate([np.ravel(self.snapshot[i][name]) for i, name, _ in self.layout]
                                 or [np.zeros(0)])
        self.input_slices = _slices([s.width for s in inputs])
        # the signals on the trajectory at step K: one unperturbed step with the loop closed
        self.open_at, self.operating = None, {}
        self(self.x0, np.zeros(sum(s.width for s in inputs)))
        self.open_at, self.operating = open_at, dict(self._upstream)

    def state_names(self) -> list[str]:
        names = []
        for i, name, shape in self.layout:
            label = f"{self.plan.blocks[i].name}:{name.lstrip('_')}"
            size = int(np.prod(shape))
            names += [label] if size == 1 else [f"{label}[{j}]" for j in range(size)]
        return names

    def __call__(self, x: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x_{K+1}, y_K)`` from the flat state ``x_K`` and the perturbation ``d``."""
        self._restore(x)
        S = self.plan.S
        upstream: dict[Signal, np.ndarray] = {}
        seen: dict[str, list[np.ndarray]] = {}
        for blk, _, u, ys in self.plan.outputs:
            seen[blk.name] = u = list(u)
            self._inject_inputs(blk, d, seen, upstream)
            for v, value in zip(ys, blk.output(self.t, u)):
                v[...] = value
            for s, sl in zip(self.inputs, self.input_slices):
                if not s.is_input and s.block == blk.name:
                    view = ys[[p.name for p in blk.output_ports].index(s.port)]
                    upstream[s] = view.copy()
                    view[...] = self._base(s, view) + d[sl]
        # a block without feedthrough may run before what drives it: its update sees the final value
        for blk in self.plan.blocks:
            self._inject_inputs(blk, d, seen, upstream)
        self._upstream = upstream
        if not np.isfinite(S).all():
            raise InputError(f"{self.plan.diagram.file}: a perturbation of the state at t = {self.t:g} s "
                             f"makes a signal non-finite; the diagram cannot be linearized there")
        y = np.concatenate([upstream[s][0] if s == self.open_at else self._read(s, seen)[0]
                            for s in self.outputs] or [np.zeros(0)])
        for blk, _, u in self.plan.updates:
            blk.update(self.t, seen[blk.name])
        return self._flat(), y

    def _inject_inputs(self, blk: Block, d: np.ndarray, seen: dict[str, list[np.ndarray]],
                       upstream: dict[Signal, np.ndarray]) -> None:
        """Replace ``blk``'s perturbed inputs by the driving signal as it is now (or the operating value) plus ``d``."""
        for s, sl in zip(self.inputs, self.input_slices):
            if s.is_input and s.block == blk.name:
                a, w = self.plan.offsets[self.plan.diagram.wiring[(s.block, s.port)]]
                upstream[s] = self.plan.S[:, a:a + w].copy()
                j = [p.name for p in blk.input_ports].index(s.port)
                seen[blk.name][j] = self._base(s, upstream[s]) + d[sl]

    def _base(self, s: Signal, value: np.ndarray) -> np.ndarray:
        return self.operating[s] if s == self.open_at else value

    def _read(self, s: Signal, seen: dict[str, list[np.ndarray]]) -> np.ndarray:
        diagram = self.plan.diagram
        if s.is_input:
            blk = diagram.blocks[s.block]
            if s.block in seen:
                return seen[s.block][[p.name for p in blk.input_ports].index(s.port)].copy()
            source = diagram.wiring[(s.block, s.port)]
        else:
            source = (s.block, s.port)
        a, w = self.plan.offsets[source]
        return self.plan.S[:, a:a + w].copy()

    def _restore(self, x: np.ndarray) -> None:
        for blk, state in zip(self.plan.blocks, self.snapshot):
            blk.set_state(state)
        for (i, name, shape), a, b in zip(self.layout, self.bounds[:-1], self.bounds[1:]):
            setattr(self.plan.blocks[i], name, x[a:b].reshape(shape).copy())

    def _flat(self) -> np.ndarray:
        blocks = self.plan.blocks
        return np.concatenate([np.ravel(getattr(blocks[i], name)) for i, name, _ in self.layout]
                              or [np.zeros(0)]).astype(float)


def _is_float_array(value) -> bool:
    return isinstance(value, np.ndarray) and value.dtype.kind == "f"


def _slices(widths: list[int]) -> list[slice]:
    edges = np.concatenate([[0], np.cumsum(widths)]).astype(int)
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]


def jacobians(step: StepMap) -> tuple[np.ndarray, ...]:
    """``A, B, C, D`` of ``step`` at ``(x_K, 0)`` by central differences (see the module docstring).

    The step of an input component scales with the operating value of the signal it perturbs.
    """
    x0 = step.x0
    d0 = np.zeros(sum(s.width for s in step.inputs))
    d_scale = np.concatenate([step.operating[s][0] for s in step.inputs] or [np.zeros(0)])

    def difference(j: int, on_state: bool, h: float) -> np.ndarray:
        vector = x0 if on_state else d0
        ends = []
        for sign in (1, -1):
            moved = vector.copy()
            moved[j] += sign * h
            ends.append(np.concatenate(step(moved, d0) if on_state else step(x0, moved)))
        return (ends[0] - ends[1]) / (2 * h)

    def column(j: int, on_state: bool) -> np.ndarray:
        h = STEP * (1 + abs(x0[j] if on_state else d_scale[j]))
        col = difference(j, on_state, h)
        # a step that reaches a limit (a saturation near the operating point) changes the
        # difference with the step: shrink it until two steps agree
        for _ in range(SHRINK_TRIES):
            finer = difference(j, on_state, h / SHRINK)
            if np.linalg.norm(finer - col) <= 1e-5 * np.linalg.norm(finer) + 1e-10:
                return finer
            h, col = h / SHRINK, finer
        return col

    n = x0.size
    ny = sum(s.width for s in step.outputs)
    by_state = np.array([column(j, True) for j in range(n)]).reshape(n, n + ny).T
    by_input = np.array([column(j, False) for j in range(d0.size)]).reshape(d0.size, n + ny).T
    return by_state[:n], by_input[:n], by_state[n:], by_input[n:]


def linearize(diagram: Diagram, inputs: list[str], outputs: list[str], at: float = 0.0, *,
              open_at: str | None = None):
    """The diagram's discrete-time linearization around its trajectory at ``at`` seconds.

    Parameters
    ----------
    diagram : Diagram
        A loaded diagram (:func:`runner.diagram.load.load`); its blocks are run.
    inputs, outputs : list of str
        Signals ``BLOCK.PORT`` where an additive perturbation enters and that are read.
    at : float
        Time of the operating point, s (step ``round(at / Ts)``).
    open_at : str, optional
        One of ``inputs`` where the loop is opened instead (see the module docstring).

    Returns
    -------
    control.StateSpace
        ``dx[k+1] = A dx[k] + B d[k]``, ``dy[k] = C dx[k] + D d[k]`` with ``dt = Ts``,
        inputs and outputs named ``block:port`` (``block:port[i]`` for a vector; python-control
        does not allow '.' in a name) and states ``block:attribute[i]``.
    """
    import control

    ins = [signal(diagram, ref, "--input") for ref in inputs]
    outs = [signal(diagram, ref, "--output") for ref in outputs]
    plan, k = operating_plan(diagram, at)
    try:
        opened = ins[inputs.index(open_at)] if open_at is not None else None
        step = StepMap(plan, k, ins, outs, opened)
        A, B, C, D = jacobians(step)
        names = step.state_names()
    finally:
        plan.finalize()
    return control.ss(A, B, C, D, diagram.Ts,
                      inputs=[n for s in ins for n in s.channel_names()],
                      outputs=[n for s in outs for n in s.channel_names()],
                      states=names or None)


def loop_transfer(diagram: Diagram, at_signal: str, at: float = 0.0):
    """The loop transfer ``L`` at a signal, negative-feedback convention (closed loop ``1/(1+L)``).

    The loop is opened at ``at_signal`` (a width-1 signal): ``L = -dy/dd`` where ``d``
    replaces the signal downstream and ``y`` is what upstream computes for it.
    Returns a ``control.StateSpace`` with ``dt = Ts``.
    """
    s = signal(diagram, at_signal, "--at")
    if s.width != 1:
        raise InputError(f"{diagram.file}: --at {at_signal}: the signal has width {s.width}; margins need "
                         f"a scalar signal")
    import control

    opened = linearize(diagram, [at_signal], [at_signal], at, open_at=at_signal)
    return control.ss(opened.A, opened.B, -opened.C, -opened.D, opened.dt, inputs=opened.input_labels,
                      outputs=opened.output_labels, states=opened.state_labels, name="L")
