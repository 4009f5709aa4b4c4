"""Diagram parameters: the expression namespace and dependency-ordered resolution.

The diagram's ``parameters`` object and every numeric block parameter given as a
string are expressions (see :mod:`blocks.expression` for the accepted syntax),
evaluated over :data:`PARAMETER_NAMESPACE`: the base math namespace plus
control-design helpers from python-control. python-control is imported inside the
helpers, on first use, because importing it takes about a second.

Example ``parameters``::

    {"Js": 5, "Jp": 1, "tr": 1.0, "wn": "wn_from_tr(tr)", "kp": "wn**2*(Js+Jp)",
     "C": "30*lead(30, 10)*lpf(50)", "C_num": "num(C)", "C_den": "den(C)",
     "K": "place([[0, 1], [0, 0]], [[0], [1]], [-1+1j, -1-1j])"}

A parameter may use parameters defined before or after it; diagram parameters
shadow namespace names of the same spelling.
"""

from __future__ import annotations

import keyword
from collections.abc import Mapping
from typing import Any

import numpy as np

from blocks.expression import MATH_NAMESPACE, ExpressionError, compile_expression, names_in

__all__ = ["PARAMETER_NAMESPACE", "ParameterError", "evaluate_parameter", "resolve_parameters"]


class ParameterError(ValueError):
    """A diagram parameter that cannot be resolved; ``name`` is the parameter."""

    def __init__(self, name: str, message: str):
        super().__init__(message)
        self.name = name


def _control():
    import control

    return control


# -- state feedback -------------------------------------------------------------------


def place(A, B, poles):
    """Gain ``K`` (shape (m, n)) placing the eigenvalues of ``A - B K`` at ``poles``."""
    return np.asarray(_control().place(A, B, poles), dtype=float)


def acker(A, B, poles):
    """Ackermann's formula (single input): gain ``K`` (shape (1, n)) placing ``eig(A - B K)``."""
    return np.atleast_2d(np.asarray(_control().acker(A, B, poles), dtype=float))


def ctrb(A, B):
    """Controllability matrix ``[B, A B, ..., A^(n-1) B]``."""
    return np.asarray(_control().ctrb(A, B), dtype=float)


def obsv(A, C):
    """Observability matrix ``[C; C A; ...; C A^(n-1)]``."""
    return np.asarray(_control().obsv(A, C), dtype=float)


def lqr(A, B, Q, R):
    """LQR gain ``K`` minimizing ``integral(x'Qx + u'Ru)`` with ``u = -K x``."""
    K, _, _ = _control().lqr(A, B, Q, R)
    return np.asarray(K, dtype=float)


# -- systems --------------------------------------------------------------------------


def tf(*args):
    """``tf(num, den)``: transfer function from coefficient vectors (highest power first);
    ``tf(sys)`` converts a state-space system."""
    ct = _control()
    if len(args) == 2:
        return ct.tf(np.atleast_1d(args[0]), np.atleast_1d(args[1]))
    return ct.tf(*args)


def _abcd(args: tuple) -> tuple:
    # A single (A, B, C, D) tuple, as tf2ss returns, stands for its four matrices.
    if len(args) == 1 and isinstance(args[0], tuple) and len(args[0]) == 4:
        return args[0]
    return args


def ss(*args):
    """``ss(A, B, C, D)`` or ``ss((A, B, C, D))``: state-space system; ``ss(G)`` realizes
    a transfer function."""
    return _control().ss(*_abcd(args))


def tf2ss(*args):
    """``tf2ss(num, den)`` or ``tf2ss(G)``: a state-space realization as ``(A, B, C, D)``."""
    ct = _control()
    G = tf(*args) if len(args) == 2 else args[0]
    sys = ct.tf2ss(G)
    return tuple(np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))


def ss2tf(*args):
    """``ss2tf(A, B, C, D)``, ``ss2tf((A, B, C, D))`` or ``ss2tf(sys)``: the transfer
    function of a state-space system."""
    return _control().ss2tf(*_abcd(args))


def series(*systems):
    """Series connection ``systems[-1] * ... * systems[0]``."""
    return _control().series(*systems)


def parallel(*systems):
    """Parallel connection: the sum of the systems."""
    return _control().parallel(*systems)


def feedback(sys1, sys2=1, sign=-1):
    """Closed loop ``sys1 / (1 - sign * sys1 * sys2)`` (negative feedback by default)."""
    return _control().feedback(sys1, sys2, sign)


def dcgain(sys):
    """Steady-state gain ``G(0)`` (a float for a SISO system)."""
    g = np.asarray(_control().dcgain(sys))
    return float(g) if g.size == 1 else g


def pole(sys):
    """Poles of a system."""
    return _control().poles(sys)


def zero(sys):
    """Transmission zeros of a system."""
    return _control().zeros(sys)


def margin(sys):
    """Stability margins ``(gm, pm_deg, wcg, wcp)``: gain margin (ratio), phase margin
    (degrees), the phase-crossover and gain-crossover frequencies (rad/s)."""
    return tuple(float(v) for v in _control().margin(sys))


def bandwidth(sys):
    """Frequency (rad/s) where the gain first drops 3 dB below the DC gain."""
    return float(_control().bandwidth(sys))


# -- loopshaping (Beard & McLain, ch. 18) ---------------------------------------------


def lead(w, M):
    """Lead filter ``M (s + w/sqrt(M)) / (s + w sqrt(M))``, maximum phase at ``w`` rad/s."""
    r = np.sqrt(M)
    return tf([M, M * w / r], [1.0, w * r])


def lag(z, M):
    """Lag filter ``(s + z) / (s + z/M)``: gain ``M`` at low frequency, zero at ``z``."""
    return tf([1.0, z], [1.0, z / M])


def lpf(p):
    """First-order low-pass filter ``p / (s + p)``."""
    return tf([p], [1.0, p])


def _siso_tf(G, who: str):
    ct = _control()
    if isinstance(G, (int, float, np.number)) or (isinstance(G, np.ndarray) and G.size == 1):
        return ct.tf(float(np.asarray(G).reshape(())), 1.0)
    if isinstance(G, ct.StateSpace):
        G = ct.tf(G)
    if not isinstance(G, ct.TransferFunction):
        raise TypeError(f"{who}() needs a transfer function, got {type(G).__name__}")
    if G.ninputs != 1 or G.noutputs != 1:
        raise ValueError(f"{who}() needs a SISO transfer function, got {G.noutputs}x{G.ninputs}")
    return G


def num(G):
    """Numerator coefficients (highest power first) of a SISO transfer function."""
    return np.asarray(_siso_tf(G, "num").num[0][0], dtype=float)


def den(G):
    """Denominator coefficients (highest power first) of a SISO transfer function."""
    return np.asarray(_siso_tf(G, "den").den[0][0], dtype=float)


def wn_from_tr(tr):
    """Natural frequency from the rise time, the book's rule ``wn = 2.2 / tr``."""
    return 2.2 / tr


PARAMETER_NAMESPACE: dict[str, Any] = {
    **MATH_NAMESPACE,
    "place": place,
    "acker": acker,
    "ctrb": ctrb,
    "obsv": obsv,
    "rank": np.linalg.matrix_rank,
    "lqr": lqr,
    "tf": tf,
    "ss": ss,
    "tf2ss": tf2ss,
    "ss2tf": ss2tf,
    "series": series,
    "parallel": parallel,
    "feedback": feedback,
    "dcgain": dcgain,
    "pole": pole,
    "zero": zero,
    "margin": margin,
    "bandwidth": bandwidth,
    "lead": lead,
    "lag": lag,
    "lpf": lpf,
    "num": num,
    "den": den,
    "wn_from_tr": wn_from_tr,
    "roots": np.roots,
    "poly": np.poly,
}
"""Names available in parameter expressions: :data:`blocks.expression.MATH_NAMESPACE`
plus the control-design helpers of this module."""


# -- evaluation -----------------------------------------------------------------------


def _strings_in(value: Any) -> list[str]:
    if isinstance(value, str):
        return [value]
    if isinstance(value, list):
        return [s for v in value for s in _strings_in(v)]
    return []


def _resolve_value(value: Any, namespace: Mapping[str, Any], allowed=None) -> Any:
    """A JSON value: numbers pass through, strings are expressions, lists become arrays."""
    if isinstance(value, str):
        return compile_expression(value, namespace.keys() if allowed is None else allowed)(namespace)
    if isinstance(value, (bool, int, float, np.number, np.ndarray)):
        return value
    if isinstance(value, list):
        items = [_resolve_value(v, namespace, allowed) for v in value]
        try:
            arr = np.array(items)
        except ValueError:
            raise ExpressionError("a list must be a rectangular array of numbers") from None
        if arr.dtype.kind in "biuf":
            return arr.astype(float)
        if arr.dtype.kind == "c":
            return arr
        raise ExpressionError("a list must be a rectangular array of numbers")
    raise ExpressionError(
        f"expected a number, a list of numbers or an expression string, got {type(value).__name__}"
    )


def evaluate_parameter(text: Any, values: Mapping[str, Any]) -> Any:
    """Evaluate one parameter value over :data:`PARAMETER_NAMESPACE` and ``values``.

    Parameters
    ----------
    text : str, number or list
        An expression string; numbers pass through and lists become numpy arrays
        (their string entries are evaluated).
    values : mapping
        Resolved diagram parameters (from :func:`resolve_parameters`); they shadow
        namespace names.

    Raises
    ------
    ExpressionError
    """
    return _resolve_value(text, {**PARAMETER_NAMESPACE, **values})


def resolve_parameters(params: Mapping[str, Any]) -> dict[str, Any]:
    """Evaluate a diagram's ``parameters`` object in dependency order.

    Returns the values in the order of ``params``. Raises :class:`ParameterError`
    naming the parameter (``"parameter 'kp': unknown name 'Jsp' (did you mean 'Js' or 'Jp'?)"``)
    or the cycle (``"parameter cycle: a -> b -> a"``).
    """
    deps: dict[str, list[str]] = {}
    for name, value in params.items():
        if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name) or name.startswith("__"):
            raise ParameterError(str(name), f"parameter name {name!r} is not a valid identifier")
        used: set[str] = set()
        try:
            for text in _strings_in(value):
                used |= names_in(text)
        except ExpressionError as exc:
            raise ParameterError(name, f"parameter '{name}': {exc}") from None
        deps[name] = sorted(used & params.keys())

    order = _topological_order(deps)
    namespace = dict(PARAMETER_NAMESPACE)
    # Every parameter is allowed (so suggestions cover them all); the dependency
    # order guarantees the ones an expression uses are resolved before it.
    allowed = namespace.keys() | params.keys()
    resolved: dict[str, Any] = {}
    for name in order:
        try:
            resolved[name] = _resolve_value(params[name], namespace, allowed)
        except ExpressionError as exc:
            raise ParameterError(name, f"parameter '{name}': {exc}") from None
        namespace[name] = resolved[name]
    return {name: resolved[name] for name in params}


def _topological_order(deps: dict[str, list[str]]) -> list[str]:
    """Names so that each comes after the names it uses; ParameterError on a cycle."""
    order: list[str] = []
    state: dict[str, int] = {}  # 1 = on the current path, 2 = done
    for root in deps:
        if state.get(root) == 2:
            continue
        path = [root]
        stack = [iter(deps[root])]
        state[root] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                done = path.pop()
                stack.pop()
                state[done] = 2
                order.append(done)
            elif state.get(nxt) == 1:
                cycle = path[path.index(nxt):] + [nxt]
                raise ParameterError(nxt, "parameter cycle: " + " -> ".join(cycle))
            elif state.get(nxt) is None:
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(deps[nxt]))
    return order
