"""The block kinds every block in the library derives from.

A block declares, in :meth:`Block.setup`, its input and output ports (each a
vector of a given width, or ``None`` to take its width from what drives it) and
which inputs reach which outputs within the same step (direct feedthrough). The
engine knows a block only through this interface:

``output(t, u) -> tuple of arrays``
    Called exactly once per sample hit, in dependency order. ``u`` is a list of
    the input signals in declared port order, each an array of shape
    ``(batch, width)``. The inputs are views into the engine's signal buffer,
    valid only during the call: copy what you keep. Returns one array per
    output port (shape ``(batch, width)`` or anything that broadcasts to it).
``update(t, u)``
    Called once per sample hit after every block's output, with the same
    inputs: advance discrete state from step k to k+1.
``derivative(t, x, u) -> dx`` (continuous blocks only)
    The right-hand side of ``x' = f(t, x, u)`` with ``x`` of shape
    ``(batch, n_states)``. The engine integrates ``self.x`` over each sample
    period with the inputs held (RK4 with ``substeps`` substeps).
``get_state() -> dict`` and ``set_state(state)``
    A copy of everything a block carries from step k to k+1 (the attributes
    named in ``state_attributes``), and its restoration: with every block's
    state restored, step k runs again exactly (linearization perturbs it).

Signals always carry a leading batch dimension, so one block instance runs a
batch of parameter samples at once (Monte Carlo sweeps). A block's parameters
are declared as :class:`Param` entries in the class attribute ``parameters``;
the loader checks names, presence and kinds before the block is constructed.
"""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

REQUIRED = object()
"""Marks a parameter without a default: the diagram must give it."""

KINDS = ("scalar", "int", "vector", "matrix", "array", "str", "bool", "path", "mapping", "any")


class BlockError(ValueError):
    """A problem with a block's parameters or ports, named precisely.

    ``param`` or ``port`` name what is wrong; the loader adds file, JSON path
    and block id.
    """

    def __init__(self, message: str, *, param: str | None = None, port: str | None = None):
        super().__init__(message)
        self.param = param
        self.port = port


class StepError(RuntimeError):
    """A block failed while stepping (an FMU returned Error, a solver diverged).

    The engine adds the block id and time, stops the run, finalizes the log and
    reports one line.
    """


class RunTerminated(Exception):
    """A block asks to end the run normally before t_final (an FMU's terminate request).

    Not a failure: the run stops with every step taken so far logged, status
    "terminated" and this exception's message (which names the block and the
    time) as the run's message.
    """


class NotCompiled(Exception):
    """Raised by a block's ``emit`` when this instance has no compiled form.

    The compiled step then runs the block through its numpy methods.
    """


def component(names: list[str], j: int) -> str:
    """Component ``j`` of a signal in the compiled step (a width-1 signal broadcasts)."""
    return names[0] if len(names) == 1 else names[j]


@dataclass(frozen=True)
class Param:
    """Declaration of one block parameter.

    Parameters
    ----------
    default : value or REQUIRED
    unit : str
        SI unit of the value ("" if dimensionless).
    description : str
        One line.
    kind : str
        One of ``scalar`` (a real number), ``int``, ``vector`` (1-D, a scalar
        is promoted), ``matrix`` (2-D, scalars and vectors promoted to a row),
        ``array`` (any real array), ``str``, ``bool``, ``path`` (a file path,
        which the loader resolves relative to the diagram file), ``mapping``
        (an object of named values; the loader evaluates string values as
        expressions over the diagram parameters), ``any``.
    choices : tuple
        Allowed values for a ``str`` parameter.
    """

    default: Any = REQUIRED
    unit: str = ""
    description: str = ""
    kind: str = "scalar"
    choices: tuple = ()

    @property
    def required(self) -> bool:
        return self.default is REQUIRED


def coerce_param(name: str, spec: Param, value: Any) -> Any:
    """Convert ``value`` to the declared kind of parameter ``name``.

    Raises BlockError naming the parameter when the value does not fit.
    """
    k = spec.kind
    if k == "any":
        return value
    if k == "mapping":
        if not isinstance(value, dict):
            raise BlockError(f"parameter '{name}' must be an object {{name: value}}, got {_describe(value)}",
                             param=name)
        return dict(value)
    if k == "path":
        if not isinstance(value, str):
            raise BlockError(f"parameter '{name}' must be a file path, got {_describe(value)}", param=name)
        return value
    if k == "str":
        if not isinstance(value, str):
            raise BlockError(f"parameter '{name}' must be a string, got {_describe(value)}", param=name)
        if spec.choices and value not in spec.choices:
            raise BlockError(
                f"parameter '{name}' must be one of {', '.join(map(repr, spec.choices))}, got {value!r}",
                param=name,
            )
        return value
    if k == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise BlockError(f"parameter '{name}' must be true or false, got {_describe(value)}", param=name)
        return bool(value)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise BlockError(f"parameter '{name}' must be numeric, got {_describe(value)}", param=name) from None
    if k == "scalar":
        if arr.size != 1:
            raise BlockError(f"parameter '{name}' must be a scalar, got shape {arr.shape}", param=name)
        return float(arr.reshape(()))
    if k == "int":
        if arr.size != 1 or float(arr.reshape(())) != int(arr.reshape(())):
            raise BlockError(f"parameter '{name}' must be an integer, got {_describe(value)}", param=name)
        return int(arr.reshape(()))
    if k == "vector":
        if arr.ndim > 1 and sum(d > 1 for d in arr.shape) > 1:
            raise BlockError(f"parameter '{name}' must be a vector, got shape {arr.shape}", param=name)
        return arr.reshape(-1)
    if k == "matrix":
        if arr.ndim > 2:
            raise BlockError(f"parameter '{name}' must be a matrix, got shape {arr.shape}", param=name)
        return np.atleast_2d(arr)
    return arr


def _describe(value: Any) -> str:
    """A value for an error message: its short repr, or its type for other objects (a TransferFunction)."""
    if not isinstance(value, (str, bytes, int, float, complex, list, tuple, dict, np.ndarray, np.generic)) \
            and value is not None:
        return f"a {type(value).__name__}"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


@dataclass
class PortSpec:
    name: str
    width: int | None
    unit: str = ""
    description: str = ""


@dataclass
class _Ports:
    inputs: list[PortSpec] = field(default_factory=list)
    outputs: list[PortSpec] = field(default_factory=list)


class Block(ABC):
    """Base of all blocks.

    Subclasses set ``parameters`` and ``kind``, and implement :meth:`setup` to
    declare ports from the (already checked) parameter values in ``self.p``.

    Attributes
    ----------
    name : str
        The block's id in the diagram.
    p : dict
        Parameter values, defaults filled in, coerced to their kinds.
    Ts : float
        The block's own sample period in seconds (the diagram's Ts times the
        block's rate factor).
    in_width, out_width : dict[str, int]
        Port widths, known once the loader has resolved them (before
        :meth:`initialize`).
    """

    parameters: ClassVar[dict[str, Param]] = {}
    #: Parameters every block of a kind has (merged under ``parameters``).
    common_parameters: ClassVar[dict[str, Param]] = {}
    kind: ClassVar[str] = "function"
    #: Default direct feedthrough for every (input, output) pair when the block
    #: does not declare pairs itself.
    feedthrough_default: ClassVar[bool] = True

    def __init__(self, name: str, params: dict[str, Any], Ts: float):
        self.name = name
        self.p = self._fill(params)
        self.Ts = float(Ts)
        self._ports = _Ports()
        self._feedthrough: set[tuple[str, str]] | None = None
        self.in_width: dict[str, int] = {}
        self.out_width: dict[str, int] = {}
        self.setup()

    @classmethod
    def type_name(cls) -> str:
        return cls.__name__

    @classmethod
    def all_parameters(cls) -> dict[str, Param]:
        return {**cls.common_parameters, **cls.parameters}

    @classmethod
    def _fill(cls, params: dict[str, Any]) -> dict[str, Any]:
        values = {}
        declared = cls.all_parameters()
        for name, spec in declared.items():
            if name in params:
                values[name] = coerce_param(name, spec, params[name])
            elif spec.required:
                raise BlockError(f"missing parameter '{name}'", param=name)
            else:
                values[name] = spec.default
        unknown = sorted(set(params) - set(declared))
        if unknown:
            raise BlockError(f"unknown parameter '{unknown[0]}'", param=unknown[0])
        return values

    # -- declarations, for setup() ------------------------------------------------
    def setup(self) -> None:
        """Declare ports (and feedthrough) from ``self.p``."""

    def declare_input(self, name: str, width: int | None = None, unit: str = "", description: str = "") -> None:
        self._ports.inputs.append(PortSpec(name, width, unit, description))

    def declare_output(self, name: str, width: int | None = None, unit: str = "", description: str = "") -> None:
        self._ports.outputs.append(PortSpec(name, width, unit, description))

    def declare_feedthrough(self, input_name: str, output_name: str) -> None:
        """Declare that ``output_name`` depends on ``input_name`` within a step.

        Once any pair is declared, only declared pairs have feedthrough.
        """
        if self._feedthrough is None:
            self._feedthrough = set()
        self._feedthrough.add((input_name, output_name))

    def declare_no_feedthrough(self) -> None:
        """Declare that no output depends on any input within a step."""
        self._feedthrough = set()

    # -- what the loader and engine read --------------------------------------------
    @property
    def input_ports(self) -> list[PortSpec]:
        return self._ports.inputs

    @property
    def output_ports(self) -> list[PortSpec]:
        return self._ports.outputs

    @property
    def feedthrough(self) -> set[tuple[str, str]]:
        if self._feedthrough is not None:
            return set(self._feedthrough)
        if not self.feedthrough_default:
            return set()
        return {(i.name, o.name) for i in self.input_ports for o in self.output_ports}

    def infer_widths(self, in_widths: dict[str, int | None]) -> dict[str, int | None]:
        """Output widths from input widths (``None`` where not known yet).

        Default: a declared width is kept; an undeclared output takes the
        common width of the inputs (elementwise blocks). Raise BlockError
        naming the port when input widths disagree.
        """
        known = {n: w for n, w in in_widths.items() if w is not None}
        common = None
        if known:
            widths = set(known.values())
            if len(widths) > 1 and not (len(widths) == 2 and 1 in widths):
                detail = ", ".join(f"{n}: {w}" for n, w in known.items())
                raise BlockError(f"inputs have different widths ({detail})", port=next(iter(known)))
            common = max(widths)
            if len(known) < len(in_widths):
                common = None
        out = {}
        for port in self.output_ports:
            out[port.name] = port.width if port.width is not None else common
        return out

    def initialize(self, batch: int, rng: np.random.Generator) -> None:
        """Allocate state for ``batch`` parallel runs; widths are known now.

        ``rng`` is this block's own seeded generator (derived from the run's
        seed and the block id), for noise and parameter draws.
        """

    @abstractmethod
    def output(self, t: float, u: list[np.ndarray]) -> tuple:
        """One array per output port at time ``t`` (see the module docstring)."""

    #: Set to True by blocks that implement update().
    has_update: ClassVar[bool] = False

    #: Attributes holding what the block carries from one step to the next (arrays,
    #: a generator, None where unused); ``None`` for a block whose state cannot be
    #: copied (an FMU), which :meth:`get_state` refuses. Values computed by
    #: ``output`` for the same step's ``update`` are not state: ``output`` recomputes them.
    state_attributes: ClassVar[tuple[str, ...] | None] = None

    def get_state(self) -> dict[str, Any]:
        """A deep copy of the block's state between steps, ``{attribute: value}``.

        Restoring it with :meth:`set_state` before step k makes ``output`` and
        ``update`` of step k return what they returned the first time, noise
        draws included (a generator is copied with its position). Attributes
        a configuration does not use (a reset input not declared) are left out.
        Raises BlockError for a block without ``state_attributes``.
        """
        if self.state_attributes is None:
            raise BlockError(f"{self.type_name()} blocks cannot save and restore their state")
        return {name: copy.deepcopy(getattr(self, name)) for name in self.state_attributes if hasattr(self, name)}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` (copied, so one state restores many times)."""
        for name, value in state.items():
            setattr(self, name, copy.deepcopy(value))

    def update(self, t: float, u: list[np.ndarray]) -> None:
        """Advance discrete state; only called when ``has_update`` is True."""

    def finalize(self) -> None:
        """Release resources (files, FMU instances) at the end of a run or on error."""

    def loop_hint(self) -> str | None:
        """How a parameter of this block removes its direct feedthrough, for an algebraic loop's
        message (None: no parameter does)."""
        return None


class SourceBlock(Block):
    """A block without inputs: ``y = f(t)``."""

    kind = "source"
    state_attributes = ()


class FunctionBlock(Block):
    """A memoryless block: ``y = f(t, u)``; every input feeds every output."""

    kind = "function"
    state_attributes = ()


class DiscreteBlock(Block):
    """A block with discrete state: ``y[k] = g(x[k], u[k])``, ``x[k+1] = h(x[k], u[k])``."""

    kind = "discrete"
    has_update = True


class ContinuousBlock(Block):
    """A block with continuous state: ``x' = f(t, x, u)``, ``y = g(t, x, u)``.

    Subclasses set ``self.x`` (shape ``(batch, n)``) in :meth:`initialize` and
    implement :meth:`derivative`. Outputs that depend only on the state have no
    feedthrough (the default here), so continuous plants break algebraic loops;
    a block whose output uses ``u`` declares those pairs.

    The engine integrates ``self.x`` over each sample period with the inputs
    held, RK4 with ``substeps`` equal substeps (parameter ``substeps``, common
    to every continuous block).
    """

    kind = "continuous"
    feedthrough_default = False
    has_update = True
    state_attributes = ("x",)
    common_parameters = {
        "substeps": Param(1, "", "RK4 substeps per sample period", kind="int"),
    }
    x: np.ndarray

    def update(self, t: float, u: list[np.ndarray]) -> None:
        """Advance ``self.x`` from ``t`` to ``t + Ts`` with ``u`` held (RK4)."""
        n = self.p["substeps"]
        self.x = rk4(self.derivative, t, self.x, u, self.Ts / n, n)
        self.after_step(t + self.Ts)

    @abstractmethod
    def derivative(self, t: float, x: np.ndarray, u: list[np.ndarray]) -> np.ndarray:
        """``dx/dt`` of shape ``(batch, n)``."""

    def after_step(self, t: float) -> None:
        """Hook called after the state was advanced to time ``t`` (events, logging)."""


def rk4(f, t: float, x: np.ndarray, u: list[np.ndarray], h: float, n: int) -> np.ndarray:
    """``n`` classical Runge-Kutta steps of size ``h`` of ``x' = f(t, x, u)``, ``u`` held.

    Substep times are ``t + i*h`` (computed from the index, not accumulated).
    """
    for i in range(n):
        ti = t + i * h
        k1 = f(ti, x, u)
        k2 = f(ti + h / 2, x + (h / 2) * k1, u)
        k3 = f(ti + h / 2, x + (h / 2) * k2, u)
        k4 = f(ti + h, x + h * k3, u)
        x = x + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def as_batch(value: Any, batch: int, width: int) -> np.ndarray:
    """A fresh ``(batch, width)`` float array from a scalar, a ``(width,)`` vector or a batch."""
    return np.array(np.broadcast_to(np.asarray(value, dtype=float), (batch, width)), dtype=float)
