"""What the six design-study plants share.

A plant declares its physical constants in ``parameters`` (with units and a
one-line description), names its states, inputs and measured outputs, and
writes its equations of motion once, in :meth:`Plant.equations`, over state
and input components and the constants; the same code runs on numpy columns
(the engine, batched) and is recorded as inline code for the compiled step. The base class checks the constants, draws the
uncertain ones (the book's ``alpha`` uncertainty), sets the initial state and
declares the ports.
"""

from __future__ import annotations

from abc import abstractmethod
from types import SimpleNamespace
from typing import ClassVar

import numpy as np

from blocks.base import BlockError, ContinuousBlock, Param, as_batch


class Plant(ContinuousBlock):
    """Base of the design-study plants: ``x' = f(x, u; p)``, ``y = x[outputs]``.

    Parameter uncertainty follows the book: at :meth:`initialize` each
    constant named in ``uncertain`` is drawn as
    ``p * (1 + alpha * (2 U - 1))`` with ``U`` uniform on [0, 1) from the
    block's rng, i.e. uniformly in ``[p(1-alpha), p(1+alpha)]``, once per
    batch row, so a batch of N rows is N different plants. The draws are one
    ``(batch, n_uncertain)`` array, so row ``i`` gets the same plant whatever
    the batch size. With ``alpha = 0`` nothing is drawn and every row holds
    the nominal values exactly. Every constant, drawn or not, is in
    ``self.values[name]`` as an array of shape ``(batch,)``.

    Outputs depend on the state only (no direct feedthrough): one width-1
    port per measured output, then ``state`` with the full state vector.

    Parameters
    ----------
    alpha : float
        Relative uncertainty of the uncertain constants, ``0 <= alpha < 1``
        (dimensionless; the book uses 0.2).
    x0 : vector
        Initial state, in the plant's state order; each plant declares it in
        its ``parameters`` with its own default.
    substeps : int
        RK4 substeps per sample period (common to continuous blocks).
    """

    common_parameters = {
        **ContinuousBlock.common_parameters,
        "alpha": Param(0.0, "", "relative uncertainty: uncertain constants drawn uniformly in [p(1-alpha), p(1+alpha)]"),
    }
    #: State components in order, as (name, unit).
    states: ClassVar[tuple[tuple[str, str], ...]] = ()
    #: Input ports in order, as (name, unit, description); each has width 1.
    inputs: ClassVar[tuple[tuple[str, str, str], ...]] = ()
    #: Names of the states that are measured outputs, in port order.
    outputs: ClassVar[tuple[str, ...]] = ()
    #: Constants drawn with ``alpha`` (every physical constant except g).
    uncertain: ClassVar[tuple[str, ...]] = ()
    #: Constants that must be > 0 (masses, lengths, inertias).
    positive: ClassVar[tuple[str, ...]] = ()
    #: Constants that must be >= 0 (damping, stiffness).
    nonnegative: ClassVar[tuple[str, ...]] = ()
    #: Every physical constant, in declaration order (checked finite, kept in ``values``).
    constants: ClassVar[tuple[str, ...]] = ()

    values: dict[str, np.ndarray]

    @abstractmethod
    def equations(self, xp, t: float, x: tuple, u: tuple, v: dict) -> tuple:
        """The state derivative as a tuple of components.

        ``x`` and ``u`` are tuples of state and input components, ``v`` the
        constants by name; all are numpy arrays over the batch (``xp`` =
        :data:`ARRAYS`), or symbols that record the operations as code for the
        compiled step (:mod:`runner.engine.symbolic`). Only arithmetic operators and
        ``xp.sin``, ``xp.cos``, ``xp.clip`` are used, and a branch may test the
        block's parameters but not these values.
        """

    def derivative(self, t: float, x: np.ndarray, u: list[np.ndarray]) -> np.ndarray:
        return columns(*self.equations(ARRAYS, t, tuple(x.T), tuple(ui[:, 0] for ui in u), self.values))

    def emit(self, g) -> None:
        """Compiled step: outputs copy states; the update is RK4 over :meth:`equations`, inlined.

        The drawn constants are per-row parameters of the compiled step, so one
        compiled batch runs every row's own plant.
        """
        x = [g.state(self.x[:, i]) for i in range(len(self.states))]
        for port, i in zip(g.y, self._out_index):
            g.output(f"{port[0]} = {x[i]}")
        for name, xi in zip(g.y[-1], x):
            g.output(f"{name} = {xi}")
        v = {name: g.param(values) for name, values in self.values.items()}
        g.rk4(self.equations, x, [port[0] for port in g.u], self.p["substeps"], v)

    def setup(self) -> None:
        self._check_parameters()
        for name, unit, description in self.inputs:
            self.declare_input(name, 1, unit, description)
        state_index = {name: i for i, (name, _) in enumerate(self.states)}
        for name in self.outputs:
            self.declare_output(name, 1, self.states[state_index[name]][1], f"measured {name}")
        names = ", ".join(name for name, _ in self.states)
        units = ", ".join(unit for _, unit in self.states)
        self.declare_output("state", len(self.states), f"[{units}]", f"full state ({names})")
        self.declare_no_feedthrough()
        self._out_index = [state_index[name] for name in self.outputs]

    def _check_parameters(self) -> None:
        for name in self.constants:
            value = self.p[name]
            if not np.isfinite(value):
                raise BlockError(f"parameter '{name}' must be finite, got {value}", param=name)
            if name in self.positive and not value > 0:
                raise BlockError(f"parameter '{name}' must be positive, got {value:g}", param=name)
            if name in self.nonnegative and not value >= 0:
                raise BlockError(f"parameter '{name}' must be nonnegative, got {value:g}", param=name)
        alpha = self.p["alpha"]
        if not 0 <= alpha < 1:
            raise BlockError(f"parameter 'alpha' must satisfy 0 <= alpha < 1, got {alpha:g}", param="alpha")
        x0 = np.asarray(self.p["x0"], dtype=float).reshape(-1)
        n = len(self.states)
        if x0.size != n:
            names = ", ".join(name for name, _ in self.states)
            raise BlockError(f"parameter 'x0' must have {n} elements ({names}), got {x0.size}", param="x0")
        if not np.all(np.isfinite(x0)):
            raise BlockError("parameter 'x0' must be finite", param="x0")
        self._x0 = x0

    def initialize(self, batch: int, rng: np.random.Generator) -> None:
        alpha = self.p["alpha"]
        self.values = {name: np.full(batch, self.p[name]) for name in self.constants}
        if alpha > 0 and self.uncertain:
            spread = 2 * rng.random((batch, len(self.uncertain))) - 1
            for j, name in enumerate(self.uncertain):
                self.values[name] = self.p[name] * (1 + alpha * spread[:, j])
        self.x = as_batch(self._x0, batch, len(self.states))

    def output(self, t: float, u: list[np.ndarray]) -> tuple:
        x = self.x
        # Views suffice: the engine copies outputs into its signal buffer.
        return tuple(x[:, i : i + 1] for i in self._out_index) + (x,)


#: The math the equations use, on numpy arrays.
ARRAYS = SimpleNamespace(sin=np.sin, cos=np.cos, clip=np.clip)


def columns(*cols: np.ndarray) -> np.ndarray:
    """``(batch, len(cols))`` array from per-column ``(batch,)`` arrays (cheaper than np.stack)."""
    out = np.empty((cols[0].shape[0], len(cols)))
    for i, col in enumerate(cols):
        out[:, i] = col
    return out
