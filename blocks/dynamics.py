"""Discrete-time dynamic blocks: the book's digital controller building blocks.

Every block here runs at its own sample period ``Ts`` and implements a
continuous-time element the way the book's controller code does (chapter 10,
"Digital implementation of PID controllers"): the trapezoidal integrator, the
Tustin-discretized dirty derivative, and general transfer functions and state
space systems discretized once when the block is built (:mod:`blocks.discretize`).

Each signal channel of an elementwise block (Integrator, DirtyDerivative,
TransferFunction, Prefilter, UnitDelay, ZeroOrderHold) has its own state;
parameters given per channel (``x0``, ``u0``, ...) are a scalar or one value
per channel.
"""

from __future__ import annotations

import numpy as np

from blocks.base import REQUIRED, BlockError, DiscreteBlock, NotCompiled, Param, as_batch, component
from blocks.discretize import METHODS, DiscreteSS, check_state_matrices, discretize, shape_text, tf_realization

_METHOD = Param("tustin", "", "discretization method: " + ", ".join(METHODS), kind="str", choices=METHODS)
_INITIAL_OUTPUT = Param(None, "", "start in the steady state with this output (default: zero state)", kind="vector")


def _per_channel(name: str, value, width: int) -> np.ndarray:
    """Parameter ``name`` as one value per channel, shape ``(width,)``."""
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size not in (1, width):
        raise BlockError(
            f"parameter '{name}' must have 1 or {width} elements (the signal width), got {arr.size}",
            param=name,
        )
    return np.broadcast_to(arr, (width,)).copy()


def _zoh_hint(method: str, strictly_proper: bool) -> str | None:
    """The loop hint of a Tustin-discretized LTI block that ZOH leaves without feedthrough."""
    if method == "tustin" and strictly_proper:
        return 'give it "method": "zoh" (exact for a held input, no feedthrough when D = 0)'
    return None


def _fmt(value) -> str:
    arr = np.asarray(value, dtype=float).reshape(-1)
    return str(arr[0] if arr.size == 1 else arr.tolist())


class Integrator(DiscreteBlock):
    r"""Discrete integrator ``y = \int u dt`` with optional limits and reset.

    With ``I[-1] = x0`` and ``u[-1] = 0`` (the book's ``error_d1 = 0``)::

        trapezoidal:     y[k] = y[k-1] + Ts/2 (u[k] + u[k-1])   (the book's I[k])
        backward_euler:  y[k] = y[k-1] + Ts u[k]
        forward_euler:   y[k] = y[k-1] + Ts u[k-1]              (y[0] = x0)

    and ``y[k]`` clamped to ``[lower, upper]`` (the state is the clamped
    value, so the integrator does not wind up past a limit). Forward Euler has
    no feedthrough from ``in``, so it breaks algebraic loops.

    A rising edge of ``reset`` (from <= 0.5 to > 0.5; a reset that is high at
    the first sample counts) restarts the channel at that sample: from there
    on its output is that of a fresh integrator started at that sample.
    ``reset`` feeds through to ``out`` for every method.

    Ports
    -----
    in : input, width w (inherited)
        Signal to integrate, any unit U.
    reset : input, width 1 or w (only with ``reset: true``)
        Restart at a rising edge above 0.5 (a width-1 signal resets every channel).
    out : output, width w
        Integral, U s.

    Parameters
    ----------
    method : str
        ``trapezoidal`` (default), ``forward_euler`` or ``backward_euler``.
    x0 : vector
        Integral before the first sample, ``I[-1]`` (U s); scalar or per channel.
    lower, upper : vector
        Limits of the integral (U s; default unlimited); scalar or per channel.
    reset : bool
        Add the ``reset`` input port.
    """

    parameters = {
        "method": Param("trapezoidal", "", "integration rule", kind="str",
                        choices=("trapezoidal", "forward_euler", "backward_euler")),
        "x0": Param(0.0, "", "integral before the first sample (input unit times s)", kind="vector"),
        "lower": Param(-np.inf, "", "lower limit of the integral", kind="vector"),
        "upper": Param(np.inf, "", "upper limit of the integral", kind="vector"),
        "reset": Param(False, "", "add a reset input (rising edge above 0.5 restarts)", kind="bool"),
    }

    def setup(self) -> None:
        x0, lower, upper = (np.asarray(self.p[k], dtype=float).reshape(-1) for k in ("x0", "lower", "upper"))
        try:
            x0, lower, upper = np.broadcast_arrays(x0, lower, upper)
        except ValueError:
            raise BlockError(
                f"parameters 'x0', 'lower' and 'upper' must have the same number of elements or one, "
                f"got {x0.size}, {lower.size} and {upper.size}",
                param="x0",
            ) from None
        if np.any(lower > upper):
            raise BlockError(f"parameter 'lower' ({_fmt(lower)}) must not exceed 'upper' ({_fmt(upper)})",
                             param="lower")
        if np.any((x0 < lower) | (x0 > upper)):
            raise BlockError(f"parameter 'x0' ({_fmt(x0)}) must lie within [lower, upper]", param="x0")

        self.declare_input("in", description="signal to integrate")
        if self.p["reset"]:
            self.declare_input("reset", description="restart at a rising edge above 0.5")
        self.declare_output("out", description="integral")
        if self.p["method"] == "forward_euler":
            self.declare_no_feedthrough()
        else:
            self.declare_feedthrough("in", "out")
        if self.p["reset"]:
            self.declare_feedthrough("reset", "out")

    state_attributes = ("_I", "_u_prev", "_reset_prev")

    def initialize(self, batch: int, rng: np.random.Generator) -> None:
        w = self.out_width["out"]
        self._x0 = _per_channel("x0", self.p["x0"], w)
        self._lower = _per_channel("lower", self.p["lower"], w)
        self._upper = _per_channel("upper", self.p["upper"], w)
        self._I = as_batch(self._x0, batch, w)
        self._u_prev = np.zeros((batch, w))
        if self.p["reset"]:
            self._reset_prev = np.zeros((batch, self.in_width["reset"]), dtype=bool)

    def output(self, t: float, u: list[np.ndarray]) -> tuple:
        I, u_prev = self._I, self._u_prev
        if self.p["reset"]:
            self._reset_now = u[1] > 0.5
            edge = self._reset_now & ~self._reset_prev
            I = np.where(edge, self._x0, I)
            u_prev = np.where(edge, 0.0, u_prev)
        method = self.p["method"]
        if method == "trapezoidal":
            y = I + (self.Ts / 2) * (u[0] + u_prev)
        elif method == "backward_euler":
            y = I + self.Ts * u[0]
        else:
            y = I + self.Ts * u_prev
        self._y = np.clip(y, self._lower, self._upper)
        return (self._y,)

    def update(self, t: float, u: list[np.ndarray]) -> None:
        self._I = self._y
        self._u_prev = np.broadcast_to(u[0], self._I.shape).copy()
        if self.p["reset"]:
            self._reset_prev = self._reset_now

    def emit(self, g) -> None:
        if self.p["reset"]:
            raise NotCompiled("Integrator with a reset input")
        method, h = self.p["method"], self.Ts
        for j, yj in enumerate(g.y[0]):
            uj = component(g.u[0], j)
            I, up = g.state(self._I[0, j]), g.state(self._u_prev[0, j])
            if method == "trapezoidal":
                expr = f"{I} + {g.const(h / 2)}*({uj} + {up})"
            elif method == "backward_euler":
                expr = f"{I} + {g.const(h)}*{uj}"
            else:
                expr = f"{I} + {g.const(h)}*{up}"
            g.output(f"{yj} = min(max({expr}, {g.const(self._lower[j])}), {g.const(self._upper[j])})")
            g.update(f"{I} = {yj}")
            g.update(f"{up} = {uj}")


class DirtyDerivative(DiscreteBlock):
    r"""Band-limited derivative ``s/(sigma s + 1)``, Tustin-discretized as in the book.

    ::

        beta = (2 sigma - Ts) / (2 sigma + Ts)
        y[k] = beta y[k-1] + (1 - beta)/Ts (u[k] - u[k-1])

    with ``u[-1] = u0`` and ``y[-1] = y0`` (both 0 in the book's code, so the
    first output is a spike ``2 u[0]/(2 sigma + Ts)`` unless ``u0 = u[0]``).

    Ports
    -----
    in : input, width w (inherited)
        Signal to differentiate, any unit U.
    out : output, width w
        Its derivative, U/s.

    Parameters
    ----------
    sigma : float
        Time constant of the roll-off pole, s (the book's 0.05).
    u0 : vector
        Input before the first sample (U); scalar or per channel.
    y0 : vector
        Output before the first sample (U/s); scalar or per channel.
    """

    parameters = {
        "sigma": Param(0.05, "s", "time constant of the derivative's roll-off"),
        "u0": Param(0.0, "", "input before the first sample", kind="vector"),
        "y0": Param(0.0, "", "output before the first sample (input unit per s)", kind="vector"),
    }

    def setup(self) -> None:
        sigma = self.p["sigma"]
        if not sigma > 0:
            raise BlockError(f"parameter 'sigma' must be positive, got {sigma}", param="sigma")
        self.beta = (2 * sigma - self.Ts) / (2 * sigma + self.Ts)
        self.gain = (1 - self.beta) / self.Ts
        self.declare_input("in", description="signal to differentiate")
        self.declare_output("out", description="dirty derivative")

    state_attributes = ("_y", "_u_prev")

    def initialize(self, batch: int, rng: np.random.Generator) -> None:
        w = self.out_width["out"]
        self._u_prev = as_batch(_per_channel("u0", self.p["u0"], w), batch, w)
        self._y = as_batch(_per_channel("y0", self.p["y0"], w), batch, w)

    def output(self, t: float, u: list[np.ndarray]) -> tuple:
        self._y_new = self.beta * self._y + self.gain * (u[0] - self._u_prev)
        return (self._y_new,)

    def update(self, t: float, u: list[np.ndarray]) -> None:
        self._y = self._y_new
        self._u_prev = np.broadcast_to(u[0], self._y.shape).copy()

    def emit(self, g) -> None:
        for j, yj in enumerate(g.y[0]):
            uj = component(g.u[0], j)
            y_prev, u_prev = g.state(self._y[0, j]), g.state(self._u_prev[0, j])
            g.output(f"{yj} = {g.const(self.beta)} * {y_prev} + {g.const(self.gain)} * ({uj} - {u_prev})")
            g.update(f"{y_prev} = {yj}")
            g.update(f"{u_prev} = {uj}")


class TransferFunction(DiscreteBlock):
    r"""SISO transfer function ``num(s)/den(s)`` discretized at ``Ts``, applied per channel.

    The proper ``G(s)`` is realized in state space and discretized once with
    ``method`` (:mod:`blocks.discretize`). Each channel of a width-w input
    runs its own copy (state shape ``(batch, w, n)``). The block has
    feedthrough only when the discretized ``D`` is nonzero, so a strictly
    proper ``G`` with ``zoh`` or ``forward_diff`` breaks algebraic loops.

    The state starts at zero (all past inputs zero), or, with
    ``initial_output``, in the steady state for the constant input
    ``initial_output / G(0)``.

    Ports
    -----
    in : input, width w (inherited)
        Input signal.
    out : output, width w
        Output signal.

    Parameters
    ----------
    num : vector
        Numerator coefficients, descending powers of s.
    den : vector
        Denominator coefficients, descending powers of s (degree >= degree of num).
    method : str
        ``tustin`` (default), ``zoh``, ``backward_diff`` or ``forward_diff``.
    initial_output : vector or None
        Output of the initial steady state (scalar or per channel; needs a
        finite nonzero DC gain).
    """

    parameters = {
        "num": Param(REQUIRED, "", "numerator, descending powers of s", kind="vector"),
        "den": Param(REQUIRED, "", "denominator, descending powers of s", kind="vector"),
        "method": _METHOD,
        "initial_output": _INITIAL_OUTPUT,
    }

    def coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        """``(num, den)`` of ``G(s)``, leading zeros removed, checked proper."""
        coeffs = {}
        for name in ("num", "den"):
            c = np.asarray(self.p[name], dtype=float).reshape(-1)
            if not np.all(np.isfinite(c)):
                raise BlockError(f"parameter '{name}' must be finite, got {_fmt(c)}", param=name)
            nonzero = np.flatnonzero(c)
            coeffs[name] = c[nonzero[0]:] if nonzero.size else np.zeros(1)
        num, den = coeffs["num"], coeffs["den"]
        if not np.any(den):
            raise BlockError("parameter 'den' must have a nonzero coefficient", param="den")
        if len(num) > len(den):
            raise BlockError(
                f"parameter 'num' has degree {len(num) - 1} above the degree {len(den) - 1} of 'den': "
                "the transfer function must be proper",
                param="num",
            )
        return num, den

    def setup(self) -> None:
        self.num, self.den = self.coefficients()
        self.sys: DiscreteSS = discretize(*tf_realization(self.num, self.den), self.Ts, self.p["method"])
        if self.p["initial_output"] is not None:
            self._state_per_output = self._steady_state_per_output()
        self.declare_input("in")
        self.declare_output("out")
        if not self.sys.feedthrough:
            self.declare_no_feedthrough()

    def _steady_state_per_output(self) -> np.ndarray:
        """Steady state ``(n,)`` in which the output is 1 (zeros if the DC gain is 0)."""
        if self.den[-1] == 0:
            raise BlockError("parameter 'initial_output' needs a finite DC gain, but 'den' has a root at s = 0",
                             param="initial_output")
        if self.num[-1] == 0:
            if np.any(self.p["initial_output"] != 0):
                raise BlockError("parameter 'initial_output' must be 0: the DC gain is zero",
                                 param="initial_output")
            return np.zeros(self.sys.n_states)
        try:
            x_unit, gain = self.sys.steady_state()
        except np.linalg.LinAlgError:
            raise BlockError("parameter 'initial_output' needs a steady state, but the discretized system "
                             "has a pole at z = 1", param="initial_output") from None
        return x_unit[:, 0] / gain[0, 0]

    state_attributes = ("x",)

    def initialize(self, batch: int, rng: np.random.Generator) -> None:
        w = self.out_width["out"]
        n = self.sys.n_states
        if self.p["initial_output"] is None:
            self.x = np.zeros((batch, w, n))
        else:
            y0 = _per_channel("initial_output", self.p["initial_output"], w)
            self.x = np.array(np.broadcast_to(np.outer(y0, self._state_per_output), (batch, w, n)))

    def output(self, t: float, u: list[np.ndarray]) -> tuple:
        return (self.sys.output(self.x, u[0][..., None])[..., 0],)

    def update(self, t: float, u: list[np.ndarray]) -> None:
        self.x = self.sys.next_state(self.x, u[0][..., None])

    def loop_hint(self) -> str | None:
        return _zoh_hint(self.p["method"], len(self.num) < len(self.den) or not np.any(self.num))

    def emit(self, g) -> None:
        for c, yc in enumerate(g.y[0]):
            uc = component(g.u[0], c)
            self.sys.emit(g, [g.state(v) for v in self.x[0, c]], [uc], [yc])


class Prefilter(TransferFunction):
    r"""Unit-DC-gain low-pass prefilter ``(p/(s + p))^order``, discretized like TransferFunction.

    Smooths a reference step so the loop is not asked for more than it can
    deliver; the DC gain is 1, so the filtered reference settles at the
    reference.

    Ports
    -----
    in : input, width w (inherited)
        Reference, any unit U.
    out : output, width w
        Filtered reference, U.

    Parameters
    ----------
    p : float
        Pole (bandwidth) of each first-order section, rad/s.
    order : int
        Number of cascaded sections (>= 1).
    method : str
        ``tustin`` (default), ``zoh``, ``backward_diff`` or ``forward_diff``.
    initial_output : vector or None
        Start in the steady state with this output (scalar or per channel),
        e.g. the initial reference.
    """

    parameters = {
        "p": Param(REQUIRED, "rad/s", "pole of each first-order section"),
        "order": Param(1, "", "number of cascaded first-order sections", kind="int"),
        "method": _METHOD,
        "initial_output": _INITIAL_OUTPUT,
    }

    def coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        p, n = self.p["p"], self.p["order"]
        if not (p > 0 and np.isfinite(p)):
            raise BlockError(f"parameter 'p' must be positive, got {p}", param="p")
        if n < 1:
            raise BlockError(f"parameter 'order' must be at least 1, got {n}", param="order")
        return np.array([p**n]), np.poly(np.full(n, -p))


class StateSpace(DiscreteBlock):
    r"""Continuous state-space system discretized at ``Ts``.

    ``x' = A x + B u``, ``y = C x + D u``, discretized once with ``method``
    (:mod:`blocks.discretize`). The block has feedthrough only when the
    discretized ``D`` is nonzero (``D = 0`` with ``zoh`` or ``forward_diff``).

    ``x0`` is the continuous initial state: the zero-input output starts at
    ``C x0`` and follows the discretized free response; the input's effect
    adds to it as for a system at rest (for ``zoh`` the discrete state is the
    continuous state at the samples; the bilinear family's realization
    carries ``(I - alpha Ts A) x``).

    Ports
    -----
    in : input, width m = columns of B
        Input vector.
    out : output, width p = rows of C
        Output vector.

    Parameters
    ----------
    A : matrix
        n x n system matrix.
    B : matrix
        n x m input matrix.
    C : matrix
        p x n output matrix.
    D : matrix
        p x m feedthrough matrix (default 0: zeros).
    x0 : vector
        Initial continuous state (n elements, or a scalar for all).
    method : str
        ``tustin`` (default), ``zoh``, ``backward_diff`` or ``forward_diff``.
    """

    parameters = {
        "A": Param(REQUIRED, "", "system matrix (n x n)", kind="matrix"),
        "B": Param(REQUIRED, "", "input matrix (n x m)", kind="matrix"),
        "C": Param(REQUIRED, "", "output matrix (p x n)", kind="matrix"),
        "D": Param(0.0, "", "feedthrough matrix (p x m; default zeros)", kind="matrix"),
        "x0": Param(0.0, "", "initial continuous state", kind="vector"),
        "method": _METHOD,
    }

    def setup(self) -> None:
        A, B, C = (self.p[k] for k in ("A", "B", "C"))
        D = np.atleast_2d(np.asarray(self.p["D"], dtype=float))
        n, m, p = check_state_matrices({**self.p, "D": D}, ("A", "B", "C", "D"))
        if D.shape == (1, 1) and D[0, 0] == 0:
            D = np.zeros((p, m))
        if D.shape != (p, m):
            raise BlockError(f"parameter 'D' must be {p}x{m} (rows of C x columns of B), got {shape_text(D)}",
                             param="D")
        x0 = np.asarray(self.p["x0"], dtype=float).reshape(-1)
        if x0.size not in (1, n):
            raise BlockError(f"parameter 'x0' must have {n} elements (A is {n}x{n}), got {x0.size}", param="x0")
        self.x0 = np.broadcast_to(x0, (n,)).copy()
        self.sys: DiscreteSS = discretize(A, B, C, D, self.Ts, self.p["method"])
        self.declare_input("in", width=m)
        self.declare_output("out", width=p)
        if not self.sys.feedthrough:
            self.declare_no_feedthrough()

    state_attributes = ("x",)

    def initialize(self, batch: int, rng: np.random.Generator) -> None:
        self.x = as_batch(self.sys.state_from_continuous(self.x0), batch, self.sys.n_states)

    def output(self, t: float, u: list[np.ndarray]) -> tuple:
        return (self.sys.output(self.x, u[0]),)

    def update(self, t: float, u: list[np.ndarray]) -> None:
        self.x = self.sys.next_state(self.x, u[0])

    def loop_hint(self) -> str | None:
        return _zoh_hint(self.p["method"], not np.any(self.p["D"]))

    def emit(self, g) -> None:
        self.sys.emit(g, [g.state(v) for v in self.x[0]], g.u[0], g.y[0])


class UnitDelay(DiscreteBlock):
    r"""One-sample delay ``y[k] = u[k-1]``, ``y[0] = x0``; no feedthrough.

    Ports
    -----
    in : input, width w (inherited)
        Signal, any unit U.
    out : output, width w
        The signal one sample period ago, U.

    Parameters
    ----------
    x0 : vector
        Output at the first sample (U); scalar or per channel.
    """

    parameters = {
        "x0": Param(0.0, "", "output at the first sample", kind="vector"),
    }

    def setup(self) -> None:
        self.declare_input("in")
        self.declare_output("out")
        self.declare_no_feedthrough()

    state_attributes = ("_x",)

    def initialize(self, batch: int, rng: np.random.Generator) -> None:
        w = self.out_width["out"]
        self._x = as_batch(_per_channel("x0", self.p["x0"], w), batch, w)

    def output(self, t: float, u: list[np.ndarray]) -> tuple:
        return (self._x,)

    def update(self, t: float, u: list[np.ndarray]) -> None:
        self._x = np.broadcast_to(u[0], self._x.shape).copy()

    def emit(self, g) -> None:
        for j, yj in enumerate(g.y[0]):
            x = g.state(self._x[0, j])
            g.output(f"{yj} = {x}")
            g.update(f"{x} = {component(g.u[0], j)}")


class ZeroOrderHold(DiscreteBlock):
    r"""Sample and hold: ``y = u`` at the block's sample hits, held in between.

    The engine evaluates a block only at its sample hits and holds its outputs
    in between, so this block is the identity; it is meaningful with a
    ``sample_time`` that is a multiple of the diagram's ``Ts`` (a slower
    sampler inside a faster diagram). Direct feedthrough.

    Ports
    -----
    in : input, width w (inherited)
        Signal, any unit U.
    out : output, width w
        Sampled signal, U.
    """

    has_update = False
    state_attributes = ()

    def setup(self) -> None:
        self.declare_input("in")
        self.declare_output("out")

    def output(self, t: float, u: list[np.ndarray]) -> tuple:
        return (u[0].copy(),)

    def emit(self, g) -> None:
        for j, yj in enumerate(g.y[0]):
            g.output(f"{yj} = {component(g.u[0], j)}")
