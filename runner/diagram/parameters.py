"""Diagram parameters: the expression namespace and dependency-ordered resolution.

The diagram's ``parameters`` object and every numeric block parameter given as a
string are expressions (see :mod:`blocks.expression` for the accepted syntax),
evaluated over :data:`PARAMETER_NAMESPACE`: the base math namespace plus
control-design helpers. Transfer functions (``tf``, ``lead``, ``lag``, ``lpf``,
their products and sums, ``num``, ``den``) are :class:`runner.diagram.transfer_function.TransferFunction`
and need no python-control; the helpers that do (``place``, ``lqr``, ``margin``,
``feedback``, ``ss``, ...) import it on first use, because importing it takes
about a second, and return SISO transfer functions as the project's class.

Example ``parameters``::

    {"Js": 5, "Jp": 1, "tr": 1.0, "wn": "wn_from_tr(tr)", "kp": "wn**2*(Js+Jp)",
     "C": "30*lead(30, 10)*lpf(50)", "C_num": "num(C)", "C_den": "den(C)",
     "K": "place([[0, 1], [0, 0]], [[0], [1]], [-1+1j, -1-1j])"}

A parameter may use parameters defined before or after it; diagram parameters
shadow namespace names of the same spelling.
"""

from __future__ import annotations

import functools
import keyword
import warnings
from collections.abc import Mapping
from functools import reduce
from typing import Any

import numpy as np

from blocks.expression import MATH_NAMESPACE, ExpressionError, compile_expression, names_in, strict_float
from blocks.limits import LimitExceeded, check_elements, check_json_elements, check_value, linear_algebra
from runner.diagram.transfer_function import TransferFunction, control_module, is_real_scalar

__all__ = ["MAX_PARAMETERS", "PARAMETER_NAMESPACE", "ParameterError", "evaluate_parameter", "resolve_parameters"]

#: Parameters of one diagram (the design studies use a few dozen).
MAX_PARAMETERS = 1000


class ParameterError(ValueError):
    """A diagram parameter that cannot be resolved; ``name`` is the parameter."""

    def __init__(self, name: str, message: str):
        super().__init__(message)
        self.name = name


def _control():
    import control

    return control


def _ct(x):
    """``x`` as python-control takes it: a project transfer function converted, the rest as is."""
    return x.to_control() if isinstance(x, TransferFunction) else x


def _ss_matrix(data, axis: int) -> np.ndarray:
    # python-control's reading of a state-space matrix: a vector is a row
    # (axis 1) or a column (axis 0), a scalar is 1x1, an empty vector 0x0.
    M = np.array(data, dtype=float)
    if M.ndim == 1:
        return M.reshape((0, 0) if M.size == 0 else ((1, -1) if axis == 1 else (-1, 1)))
    if M.ndim == 0:
        return M.reshape(1, 1)
    return M.reshape(0, 0) if M.shape == (1, 0) else M


# -- state feedback -------------------------------------------------------------------


def place(A, B, poles):
    """Gain ``K`` (shape (m, n)) placing the eigenvalues of ``A - B K`` at ``poles``."""
    return np.asarray(_control().place(A, B, poles), dtype=float)


def acker(A, B, poles):
    """Ackermann's formula (single input): gain ``K`` (shape (1, n)) placing ``eig(A - B K)``."""
    return np.atleast_2d(np.asarray(_control().acker(A, B, poles), dtype=float))


def ctrb(A, B):
    """Controllability matrix ``[B, A B, ..., A^(n-1) B]``."""
    A_, B_ = _ss_matrix(A, 1), _ss_matrix(B, 0)
    n = A_.shape[0]
    if A_.ndim != 2 or B_.ndim != 2 or A_.shape[1] != n or B_.shape[0] != n:
        return np.asarray(_control().ctrb(A, B), dtype=float)  # raises python-control's dimension error
    m = B_.shape[1]
    check_elements(n * n * m)
    C = np.zeros((n, n * m))
    C[:, :m] = B_
    for k in range(1, n):
        C[:, k * m:(k + 1) * m] = np.dot(A_, C[:, (k - 1) * m:k * m])
    return C


def obsv(A, C):
    """Observability matrix ``[C; C A; ...; C A^(n-1)]``."""
    A_, C_ = _ss_matrix(A, 1), _ss_matrix(C, 1)
    n = A_.shape[0]
    if A_.ndim != 2 or C_.ndim != 2 or A_.shape[1] != n or C_.shape[1] != n:
        return np.asarray(_control().obsv(A, C), dtype=float)  # raises python-control's dimension error
    p = C_.shape[0]
    check_elements(n * p * n)
    Ob = np.zeros((n * p, n))
    Ob[:p, :] = C_
    for k in range(1, n):
        Ob[k * p:(k + 1) * p, :] = np.dot(Ob[(k - 1) * p:k * p, :], A_)
    return Ob


def lqr(A, B, Q, R):
    """LQR gain ``K`` minimizing ``integral(x'Qx + u'Ru)`` with ``u = -K x``."""
    K, _, _ = _control().lqr(A, B, Q, R)
    return np.asarray(K, dtype=float)


# -- systems --------------------------------------------------------------------------


def tf(*args):
    """``tf(num, den)``: transfer function from coefficient vectors (highest power first);
    ``tf(sys)`` converts a state-space system."""
    if len(args) == 2:
        num, den = (np.atleast_1d(a) for a in args)
        if TransferFunction.accepts(num) and TransferFunction.accepts(den):
            return TransferFunction(num, den)
        # MIMO coefficient lists, or python-control's error for bad ones.
        return TransferFunction.from_control(_control().tf(num, den))
    if len(args) == 1 and isinstance(args[0], TransferFunction):
        return TransferFunction(args[0].num, args[0].den)
    return TransferFunction.from_control(_control().tf(*args))


def _abcd(args: tuple) -> tuple:
    # A single (A, B, C, D) tuple, as tf2ss returns, stands for its four matrices.
    if len(args) == 1 and isinstance(args[0], tuple) and len(args[0]) == 4:
        return args[0]
    return tuple(_ct(a) for a in args)


def ss(*args):
    """``ss(A, B, C, D)`` or ``ss((A, B, C, D))``: state-space system; ``ss(G)`` realizes
    a transfer function."""
    return _control().ss(*_abcd(args))


def tf2ss(*args):
    """``tf2ss(num, den)`` or ``tf2ss(G)``: a state-space realization as ``(A, B, C, D)``."""
    ct = _control()
    G = tf(*args) if len(args) == 2 else args[0]
    sys = ct.tf2ss(_ct(G))
    return tuple(np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))


def ss2tf(*args):
    """``ss2tf(A, B, C, D)``, ``ss2tf((A, B, C, D))`` or ``ss2tf(sys)``: the transfer
    function of a state-space system."""
    return TransferFunction.from_control(_control().ss2tf(*_abcd(args)))


def _native(systems: tuple) -> bool:
    """Whether a connection of ``systems`` is computed without python-control."""
    return (any(isinstance(s, TransferFunction) for s in systems)
            and all(isinstance(s, TransferFunction) or is_real_scalar(s) for s in systems))


def series(*systems):
    """Series connection ``systems[-1] * ... * systems[0]``."""
    if _native(systems):
        return reduce(lambda x, y: y * x, systems[1:], systems[0])
    return TransferFunction.from_control(_control().series(*map(_ct, systems)))


def parallel(*systems):
    """Parallel connection: the sum of the systems."""
    if _native(systems):
        return reduce(lambda x, y: x + y, systems[1:], systems[0])
    return TransferFunction.from_control(_control().parallel(*map(_ct, systems)))


def feedback(sys1, sys2=1, sign=-1):
    """Closed loop ``sys1 / (1 - sign * sys1 * sys2)`` (negative feedback by default)."""
    return TransferFunction.from_control(_control().feedback(_ct(sys1), _ct(sys2), sign))


def dcgain(sys):
    """Steady-state gain ``G(0)`` (a float for a SISO system)."""
    g = np.asarray(_control().dcgain(_ct(sys)))
    return float(g) if g.size == 1 else g


def pole(sys):
    """Poles of a system."""
    return _control().poles(_ct(sys))


def zero(sys):
    """Transmission zeros of a system."""
    return _control().zeros(_ct(sys))


def margin(sys):
    """Stability margins ``(gm, pm_deg, wcg, wcp)``: gain margin (ratio), phase margin
    (degrees), the phase-crossover and gain-crossover frequencies (rad/s)."""
    return tuple(float(v) for v in _control().margin(_ct(sys)))


def bandwidth(sys):
    """Frequency (rad/s) where the gain first drops 3 dB below the DC gain."""
    return float(_control().bandwidth(_ct(sys)))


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
    if isinstance(G, TransferFunction):
        return G
    if isinstance(G, (int, float, np.number)) or (isinstance(G, np.ndarray) and G.size == 1):
        return TransferFunction(float(np.asarray(G).reshape(())), 1.0)
    ct = control_module()
    if ct is not None:
        if isinstance(G, ct.StateSpace):
            G = ct.tf(G)
        if isinstance(G, ct.TransferFunction):
            if G.ninputs != 1 or G.noutputs != 1:
                raise ValueError(f"{who}() needs a SISO transfer function, got {G.noutputs}x{G.ninputs}")
            return TransferFunction(G.num_array[0, 0], G.den_array[0, 0])
    raise TypeError(f"{who}() needs a transfer function, got {type(G).__name__}")


def num(G):
    """Numerator coefficients (highest power first) of a SISO transfer function."""
    return np.asarray(_siso_tf(G, "num").num, dtype=float)


def den(G):
    """Denominator coefficients (highest power first) of a SISO transfer function."""
    return np.asarray(_siso_tf(G, "den").den, dtype=float)


def wn_from_tr(tr):
    """Natural frequency from the rise time, the book's rule ``wn = 2.2 / tr``."""
    return 2.2 / tr


def _design_helper(fn):
    """``fn`` bounded in its matrix sizes (:func:`blocks.limits.linear_algebra`), quiet inside.

    python-control and scipy divide by zero on the way to finite answers (an infinite
    gain margin) and warn about what they handle: inside a helper numpy's floating-point
    errors and warnings are theirs, not the diagram's, and are neither raised nor printed.
    """
    checked = linear_algebra(fn)

    @functools.wraps(fn)
    def run(*args, **kwargs):
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return checked(*args, **kwargs)

    return run


_DESIGN_HELPERS: dict[str, Any] = {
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
    "roots": np.roots,
    "poly": np.poly,
}

PARAMETER_NAMESPACE: dict[str, Any] = {
    **MATH_NAMESPACE,
    **{name: _design_helper(fn) for name, fn in _DESIGN_HELPERS.items()},
    "lead": lead,
    "lag": lag,
    "lpf": lpf,
    "num": num,
    "den": den,
    "wn_from_tr": wn_from_tr,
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
        with strict_float():
            return compile_expression(value, namespace.keys() if allowed is None else allowed)(namespace)
    try:
        check_json_elements(value)
        check_value(value)
    except LimitExceeded as exc:
        raise ExpressionError(str(exc)) from None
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
    if len(params) > MAX_PARAMETERS:
        raise ParameterError("", f"{len(params)} parameters are over the limit of {MAX_PARAMETERS} per diagram")
    deps: dict[str, list[str]] = {}
    for name, value in params.items():
        if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name) or name.startswith("__"):
            raise ParameterError(str(name), f"parameter name {name!r} is not a valid identifier")
        used: set[str] = set()
        try:
            check_json_elements(value)  # before walking it
        except LimitExceeded as exc:
            raise ParameterError(name, f"parameter '{name}': {exc}") from None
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
    allowed = frozenset(namespace.keys() | params.keys())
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
