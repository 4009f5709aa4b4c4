"""Memoryless math blocks (and the rate limiter, which remembers one sample).

All of them work elementwise on ``(batch, width)`` signals unless stated; the
output width follows from the input widths (see each block's ``infer_widths``).
"""

from __future__ import annotations

import numpy as np

from blocks.base import REQUIRED, BlockError, DiscreteBlock, FunctionBlock, Param, component
from blocks.float_code import divide_code
from blocks.sources import common_width


def _common_input_width(in_widths: dict[str, int | None]) -> int | None:
    """The common width of elementwise inputs, width-1 inputs broadcasting.

    ``None`` while it cannot be known yet; raises BlockError naming the first
    input whose width disagrees.
    """
    wide = [(n, w) for n, w in in_widths.items() if w is not None and w != 1]
    if wide:
        first, width = wide[0]
        for name, w in wide[1:]:
            if w != width:
                raise BlockError(
                    f"input '{name}' has width {w} but '{first}' has width {width} "
                    "(inputs need a common width, or width 1)",
                    port=name,
                )
        return width
    if all(w is not None for w in in_widths.values()):
        return 1
    return None


def _check_in_width(in_width: int | None, needed: int, why: str) -> None:
    if in_width is not None and in_width != needed:
        raise BlockError(f"input 'in' has width {in_width} but {why} needs width {needed}", port="in")


def _parse_ops(name: str, text: str, allowed: str, ignored: str = "") -> str:
    ops = "".join(c for c in text if c not in ignored)
    if not ops or any(c not in allowed for c in ops):
        chars = " and ".join(repr(c) for c in allowed + ignored)
        raise BlockError(f"parameter '{name}' must be a non-empty string of {chars}, got {text!r}", param=name)
    return ops


class Gain(FunctionBlock):
    """A gain.

    - ``K`` a scalar: ``y = K u`` elementwise, any width.
    - ``K`` a vector of length n: ``y_i = K_i u_i`` (elementwise), width n.
    - ``K`` an m x n matrix: ``y = K u``, input width n, output width m.

    A 1 x 1 matrix counts as a scalar. A state-feedback row gain must be given
    as a matrix (``[[k1, k2]]``), as ``place``/``acker`` return it.

    Ports
    -----
    in : width n (any for a scalar K)
        The input.
    out : width m (the input width for scalar or vector K)
        The product.

    Parameters
    ----------
    K : array
        The gain (unit: output unit per input unit).
    """

    parameters = {"K": Param(REQUIRED, "", "gain: scalar, vector (elementwise) or matrix (y = K u)", kind="array")}

    def setup(self) -> None:
        K = self.p["K"]
        if K.size == 0:
            raise BlockError("parameter 'K' must not be empty", param="K")
        if K.ndim > 2:
            raise BlockError(f"parameter 'K' must be a scalar, vector or matrix, got shape {K.shape}", param="K")
        if K.size == 1:
            self._mode, self._K = "scalar", float(K.reshape(()))
            self.declare_input("in")
            self.declare_output("out")
        elif K.ndim == 1:
            self._mode, self._K = "elementwise", K
            self.declare_input("in", K.size)
            self.declare_output("out", K.size)
        else:
            self._mode, self._K = "matrix", K
            self.declare_input("in", K.shape[1])
            self.declare_output("out", K.shape[0])

    def infer_widths(self, in_widths):
        w = in_widths["in"]
        K = self._K
        if self._mode == "scalar":
            return {"out": w}
        if self._mode == "elementwise":
            _check_in_width(w, K.size, f"the elementwise gain K of length {K.size}")
            return {"out": K.size}
        _check_in_width(w, K.shape[1], f"K of shape {K.shape[0]}x{K.shape[1]}")
        return {"out": K.shape[0]}

    def output(self, t, u):
        if self._mode == "matrix":
            return (u[0] @ self._K.T,)
        return (u[0] * self._K,)

    def emit(self, g) -> None:
        (u,), (y,) = g.u, g.y
        if self._mode == "matrix":
            for yi, row in zip(y, self._K):
                g.output(f"{yi} = {g.dot(row, u)}")
            return
        K = np.broadcast_to(self._K, (len(y),))
        for j, yj in enumerate(y):
            g.output(f"{yj} = {component(u, j)} * {g.const(K[j])}")


class Sum(FunctionBlock):
    """A sum of signed inputs.

    ``y = s_1 u_1 + s_2 u_2 + ... + s_N u_N`` with ``s_i`` the i-th sign.

    Ports
    -----
    in1 .. inN : common width (width-1 inputs broadcast)
        The terms, one per sign.
    out : the common width
        The sum.

    Parameters
    ----------
    signs : str
        One ``+`` or ``-`` per input, e.g. ``"+-"``; ``|`` (a spacer, as in
        Simulink) is ignored.
    """

    parameters = {"signs": Param("++", "", "one + or - per input; | is ignored", kind="str")}

    def setup(self) -> None:
        self._signs = [1.0 if c == "+" else -1.0 for c in _parse_ops("signs", self.p["signs"], "+-", "|")]
        for i in range(len(self._signs)):
            self.declare_input(f"in{i + 1}")
        self.declare_output("out")

    def infer_widths(self, in_widths):
        return {"out": _common_input_width(in_widths)}

    def output(self, t, u):
        y = self._signs[0] * u[0]
        for s, ui in zip(self._signs[1:], u[1:]):
            y = y + ui if s > 0 else y - ui
        return (y,)

    def emit(self, g) -> None:
        for j, yj in enumerate(g.y[0]):
            terms = f"{g.const(self._signs[0])}*{component(g.u[0], j)}"
            for s, ui in zip(self._signs[1:], g.u[1:]):
                terms += f" {'+' if s > 0 else '-'} {component(ui, j)}"
            g.output(f"{yj} = {terms}")


class Product(FunctionBlock):
    """An elementwise product and quotient of inputs.

    ``y = u_1^{e_1} * u_2^{e_2} * ... * u_N^{e_N}`` with ``e_i = +1`` for ``*``
    and ``-1`` for ``/`` (division by zero gives inf/nan as in numpy, also in
    the compiled step).

    Ports
    -----
    in1 .. inN : common width (width-1 inputs broadcast)
        The factors, one per operator.
    out : the common width
        The product.

    Parameters
    ----------
    ops : str
        One ``*`` (multiply) or ``/`` (divide) per input, e.g. ``"**/"``.
    """

    parameters = {"ops": Param("**", "", "one * (multiply) or / (divide) per input", kind="str")}

    def setup(self) -> None:
        self._ops = _parse_ops("ops", self.p["ops"], "*/")
        for i in range(len(self._ops)):
            self.declare_input(f"in{i + 1}")
        self.declare_output("out")

    def infer_widths(self, in_widths):
        return {"out": _common_input_width(in_widths)}

    def output(self, t, u):
        y = u[0] if self._ops[0] == "*" else 1.0 / u[0]
        for op, ui in zip(self._ops[1:], u[1:]):
            y = y * ui if op == "*" else y / ui
        return (y,)

    def emit(self, g) -> None:
        for j, yj in enumerate(g.y[0]):
            y = component(g.u[0], j)
            if self._ops[0] == "/":
                y = self._step(g, divide_code(g.const(1.0), y, g.const))
            for op, ui in zip(self._ops[1:], g.u[1:]):
                uj = component(ui, j)
                y = self._step(g, f"{y} * {uj}" if op == "*" else divide_code(y, uj, g.const))
            g.output(f"{yj} = {y}")

    @staticmethod
    def _step(g, expression: str) -> str:
        name = g.temp()
        g.output(f"{name} = {expression}")
        return name


class _Bounded:
    """Shared setup of an elementwise block with ``lower``/``upper`` bounds.

    A mixin rather than a Block subclass, so it is not a diagram block type.
    """

    def setup(self) -> None:
        self._pw = common_width(self.p, ("lower", "upper"))
        lower = np.broadcast_to(self.p["lower"], self._pw)
        upper = np.broadcast_to(self.p["upper"], self._pw)
        bad = np.nonzero(lower > upper)[0]
        if bad.size:
            i = int(bad[0])
            raise BlockError(
                f"parameter 'lower' must not exceed 'upper' (element {i}: {lower[i]} > {upper[i]})",
                param="lower",
            )
        width = self._pw if self._pw > 1 else None
        self.declare_input("in", width)
        self.declare_output("out", width)

    def infer_widths(self, in_widths):
        w = in_widths["in"]
        if self._pw == 1:
            return {"out": w}
        _check_in_width(w, self._pw, f"'lower'/'upper' of length {self._pw}")
        return {"out": self._pw}


class Saturation(_Bounded, FunctionBlock):
    """A saturation.

    ``y = min(max(u, lower), upper)`` elementwise.

    Ports
    -----
    in : any width (the bounds' length if they are vectors)
        The input.
    out : the input width
        The clipped input.

    Parameters
    ----------
    lower : vector
        Lower limit (unit of the signal); default no limit.
    upper : vector
        Upper limit (unit of the signal); default no limit.
    """

    parameters = {
        "lower": Param(-np.inf, "", "lower limit", kind="vector"),
        "upper": Param(np.inf, "", "upper limit", kind="vector"),
    }

    def output(self, t, u):
        return (np.clip(u[0], self.p["lower"], self.p["upper"]),)

    def emit(self, g) -> None:
        (u,), (y,) = g.u, g.y
        lower = np.broadcast_to(self.p["lower"], (len(y),))
        upper = np.broadcast_to(self.p["upper"], (len(y),))
        for j, yj in enumerate(y):
            g.output(f"{yj} = min(max({component(u, j)}, {g.const(lower[j])}), {g.const(upper[j])})")


class DeadZone(_Bounded, FunctionBlock):
    """A dead zone.

    ``y = u - upper`` for ``u > upper``, ``y = u - lower`` for ``u < lower``,
    ``y = 0`` for ``lower <= u <= upper`` (elementwise).

    Ports
    -----
    in : any width (the bounds' length if they are vectors)
        The input.
    out : the input width
        The input outside the dead band, shifted to be continuous.

    Parameters
    ----------
    lower : vector
        Lower edge of the dead band (unit of the signal).
    upper : vector
        Upper edge of the dead band (unit of the signal).
    """

    parameters = {
        "lower": Param(REQUIRED, "", "lower edge of the dead band", kind="vector"),
        "upper": Param(REQUIRED, "", "upper edge of the dead band", kind="vector"),
    }

    def output(self, t, u):
        x = u[0]
        lower, upper = self.p["lower"], self.p["upper"]
        return (np.where(x > upper, x - upper, np.where(x < lower, x - lower, 0.0)),)


class RateLimiter(DiscreteBlock):
    """A discrete rate limiter (direct feedthrough).

    ``y[k] = y[k-1] + clip(u[k] - y[k-1], falling * Ts, rising * Ts)``

    with ``y[-1] = y0``, or ``y[-1] = u[0]`` (so ``y[0] = u[0]``) when ``y0``
    is not given.

    Ports
    -----
    in : any width (the parameters' length if they are vectors)
        The input.
    out : the input width
        The rate-limited input.

    Parameters
    ----------
    rising : vector
        Largest rate of increase, >= 0 (unit of the signal per second); default no limit.
    falling : vector
        Largest rate of decrease as a negative number, <= 0 (unit of the
        signal per second), as in Simulink; default no limit.
    y0 : vector
        Output before the first sample (unit of the signal); default the first input.
    """

    parameters = {
        "rising": Param(np.inf, "1/s", "largest rate of increase (>= 0)", kind="vector"),
        "falling": Param(-np.inf, "1/s", "largest rate of decrease (<= 0)", kind="vector"),
        "y0": Param(None, "", "output before the first sample (default: first input)", kind="vector"),
    }

    def setup(self) -> None:
        names = ("rising", "falling") + (("y0",) if self.p["y0"] is not None else ())
        self._pw = common_width(self.p, names)
        if np.any(self.p["rising"] < 0):
            raise BlockError("parameter 'rising' must be >= 0", param="rising")
        if np.any(self.p["falling"] > 0):
            raise BlockError("parameter 'falling' must be <= 0 (a rate of decrease is negative)", param="falling")
        width = self._pw if self._pw > 1 else None
        self.declare_input("in", width)
        self.declare_output("out", width)

    def infer_widths(self, in_widths):
        w = in_widths["in"]
        if self._pw == 1:
            return {"out": w}
        _check_in_width(w, self._pw, f"parameters of length {self._pw}")
        return {"out": self._pw}

    state_attributes = ("_prev",)

    def initialize(self, batch, rng) -> None:
        width = self.out_width["out"]
        y0 = self.p["y0"]
        self._prev = None if y0 is None else np.array(np.broadcast_to(y0, (batch, width)))
        self._lo = self.p["falling"] * self.Ts
        self._hi = self.p["rising"] * self.Ts

    def output(self, t, u):
        prev = u[0] if self._prev is None else self._prev
        self._y = prev + np.clip(u[0] - prev, self._lo, self._hi)
        return (self._y,)

    def update(self, t, u):
        self._prev = self._y.copy()


class Mux(FunctionBlock):
    """Concatenate inputs into one vector.

    ``y = [u_1; u_2; ...; u_N]``

    Ports
    -----
    in1 .. inN : widths ``widths[i]``, or inferred when ``n`` is given
        The parts.
    out : the sum of the input widths
        The concatenation.

    Parameters
    ----------
    widths : vector
        Width of each input (give ``widths`` or ``n``).
    n : int
        Number of inputs, widths taken from what drives them.
    """

    parameters = {
        "widths": Param(None, "", "width of each input (or give n)", kind="vector"),
        "n": Param(None, "", "number of inputs of inferred width (or give widths)", kind="int"),
    }

    def setup(self) -> None:
        self._widths = _split_spec(self.p)
        for i, w in enumerate(self._widths):
            self.declare_input(f"in{i + 1}", w)
        self.declare_output("out")

    def infer_widths(self, in_widths):
        for port, declared in zip(self.input_ports, self._widths):
            w = in_widths[port.name]
            if declared is not None and w is not None and w != declared:
                raise BlockError(
                    f"input '{port.name}' has width {w} but 'widths' gives {declared}", port=port.name
                )
        widths = list(in_widths.values())
        return {"out": sum(widths) if all(w is not None for w in widths) else None}

    def output(self, t, u):
        return (np.concatenate(u, axis=1),)

    def emit(self, g) -> None:
        for yj, uj in zip(g.y[0], [name for comps in g.u for name in comps]):
            g.output(f"{yj} = {uj}")


class Demux(FunctionBlock):
    """Split a vector into parts.

    ``[y_1; y_2; ...; y_N] = u``

    Ports
    -----
    in : the sum of ``widths``, or a multiple of ``n``
        The vector to split.
    out1 .. outN : widths ``widths[i]``, or ``width(in) / n`` each
        The parts, in order.

    Parameters
    ----------
    widths : vector
        Width of each output (give ``widths`` or ``n``).
    n : int
        Number of equal parts.
    """

    parameters = {
        "widths": Param(None, "", "width of each output (or give n)", kind="vector"),
        "n": Param(None, "", "number of equal parts (or give widths)", kind="int"),
    }

    def setup(self) -> None:
        self._widths = _split_spec(self.p)
        total = None if self._widths[0] is None else sum(self._widths)
        self.declare_input("in", total)
        for i, w in enumerate(self._widths):
            self.declare_output(f"out{i + 1}", w)

    def infer_widths(self, in_widths):
        w = in_widths["in"]
        names = [p.name for p in self.output_ports]
        if self._widths[0] is not None:
            _check_in_width(w, sum(self._widths), f"'widths' {list(self._widths)}")
            return dict(zip(names, self._widths))
        n = len(names)
        if w is None:
            return dict.fromkeys(names)
        if w % n:
            raise BlockError(f"input 'in' has width {w}, which does not split into n = {n} equal parts", port="in")
        return dict.fromkeys(names, w // n)

    def initialize(self, batch, rng) -> None:
        edges = np.cumsum([0] + [self.out_width[p.name] for p in self.output_ports])
        self._slices = [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]

    def output(self, t, u):
        return tuple(u[0][:, s].copy() for s in self._slices)

    def emit(self, g) -> None:
        for s, ys in zip(self._slices, g.y):
            for yj, uj in zip(ys, g.u[0][s]):
                g.output(f"{yj} = {uj}")


def _split_spec(p: dict) -> list[int | None]:
    """Port widths from ``widths`` or ``n`` (``None`` = inferred), exactly one given."""
    widths, n = p["widths"], p["n"]
    if (widths is None) == (n is None):
        raise BlockError("give exactly one of 'widths' and 'n'", param="widths")
    if n is not None:
        if n < 1:
            raise BlockError(f"parameter 'n' must be at least 1, got {n}", param="n")
        return [None] * n
    if widths.size == 0 or np.any(widths < 1) or np.any(widths != np.round(widths)):
        raise BlockError(
            f"parameter 'widths' must be a non-empty list of positive integers, got {widths.tolist()}",
            param="widths",
        )
    return [int(w) for w in widths]
