"""A safe evaluator for the arithmetic expressions in diagrams.

Diagram parameters (``"kp": "wn**2*(Js+Jp)"``) and the :class:`~blocks.function.Function`
block are written as Python expressions. They are parsed with :func:`ast.parse` and
every node is checked against a whitelist; the accepted tree is turned into nested
Python closures, so nothing is ever passed to ``eval``/``exec`` and evaluating a
compiled expression repeatedly costs only the closure calls.

Accepted:

- numeric constants (int, float, complex such as ``2j``) and ``True``/``False``;
- names, looked up in the namespace given at evaluation (no names starting with ``__``);
- list and tuple literals: a literal whose leaves are all numbers becomes a numpy
  array (``[[0, 1], [-2, -3]]`` is a 2x2 matrix, so ``2*[1, 2]`` is ``[2, 4]``); a
  literal holding arrays or other objects stays a list/tuple (``block([[A, B], [C, D]])``);
- unary ``+ - not``; binary ``+ - * / // % ** @``; comparisons ``< <= > >= == !=``
  (chained); ``and``/``or``; ``a if c else b``. With array operands ``and``, ``or``,
  ``not``, chained comparisons and ``a if c else b`` act elementwise (``np.where``);
- subscripts with integer and slice indices (``A[0]``, ``A[0, 1]``, ``A[:, 0]``, ``A[1:]``);
- calls of functions found in the namespace, with positional and keyword arguments.

:func:`float_code` writes an elementwise expression as float code for the
compiled step (the :class:`~blocks.function.Function` block's compiled form).

Refused with an :class:`ExpressionError` naming the construct and its column:
attribute access, strings and f-strings, ``None``, lambdas, comprehensions, starred
and ``**`` arguments, dict and set literals, ``:=``, ``is``/``in``, bitwise operators,
calls of anything but a namespace name, and dunder names.

:data:`MATH_NAMESPACE` is the base namespace: constants, elementwise numpy math
and array/linear-algebra helpers.
"""

from __future__ import annotations

import ast
import difflib
import math
import numbers
import operator
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

__all__ = [
    "ExpressionError",
    "CompiledExpression",
    "MATH_NAMESPACE",
    "compile_expression",
    "evaluate",
    "names_in",
    "float_code",
    "divide_code",
]


class ExpressionError(ValueError):
    """An expression that is refused or fails to evaluate; one line.

    Attributes
    ----------
    col : int or None
        1-based column of the offending construct, when known.
    """

    def __init__(self, message: str, col: int | None = None):
        super().__init__(message)
        self.col = col


# -- the base namespace ---------------------------------------------------------------


def _min(*args, **kwargs):
    # One argument reduces an array (numpy min); several compare elementwise.
    if len(args) == 1:
        return np.min(args[0], **kwargs)
    if not args:
        raise TypeError("min() needs at least one argument")
    out = args[0]
    for a in args[1:]:
        out = np.minimum(out, a)
    return out


def _max(*args, **kwargs):
    if len(args) == 1:
        return np.max(args[0], **kwargs)
    if not args:
        raise TypeError("max() needs at least one argument")
    out = args[0]
    for a in args[1:]:
        out = np.maximum(out, a)
    return out


def _round(x, ndigits=0):
    return np.round(x, int(ndigits))


MATH_NAMESPACE: dict[str, Any] = {
    # constants
    "pi": np.pi,
    "e": np.e,
    "inf": np.inf,
    "nan": np.nan,
    # elementwise math
    "sqrt": np.sqrt,
    "exp": np.exp,
    "log": np.log,
    "log10": np.log10,
    "sin": np.sin,
    "cos": np.cos,
    "tan": np.tan,
    "asin": np.arcsin,
    "acos": np.arccos,
    "atan": np.arctan,
    "atan2": np.arctan2,
    "sinh": np.sinh,
    "cosh": np.cosh,
    "tanh": np.tanh,
    "abs": np.abs,
    "min": _min,
    "max": _max,
    "sign": np.sign,
    "floor": np.floor,
    "ceil": np.ceil,
    "round": _round,
    "deg2rad": np.deg2rad,
    "rad2deg": np.rad2deg,
    "hypot": np.hypot,
    "clip": np.clip,
    "where": np.where,
    # arrays and linear algebra
    "array": np.array,
    "zeros": np.zeros,
    "ones": np.ones,
    "eye": np.eye,
    "diag": np.diag,
    "hstack": np.hstack,
    "vstack": np.vstack,
    "column_stack": np.column_stack,
    "block": np.block,
    "transpose": np.transpose,
    "inv": np.linalg.inv,
    "det": np.linalg.det,
    "eig": np.linalg.eigvals,
    "norm": np.linalg.norm,
    "sum": np.sum,
    "prod": np.prod,
    "linspace": np.linspace,
    "concatenate": np.concatenate,
}
"""Constants, elementwise math (numpy ufuncs, so they work on arrays) and array helpers.

``min``/``max`` with one argument reduce it; with several they compare elementwise
(``max(u, 0)``). ``eig`` returns the eigenvalues only.
"""


# -- public API -----------------------------------------------------------------------


class CompiledExpression:
    """A validated expression; call it with a namespace to evaluate it.

    Attributes
    ----------
    text : str
        The source text.
    names : frozenset of str
        The free names it uses (variables and called functions).
    """

    __slots__ = ("text", "names", "_fn")

    def __init__(self, text: str, names: frozenset[str], fn: Callable[[Mapping[str, Any]], Any]):
        self.text = text
        self.names = names
        self._fn = fn

    def __call__(self, namespace: Mapping[str, Any]) -> Any:
        return self._fn(namespace)

    def __repr__(self) -> str:
        return f"CompiledExpression({self.text!r})"


def compile_expression(text: str, allowed_names: Iterable[str] | None = None) -> CompiledExpression:
    """Validate ``text`` once and return a fast evaluator ``f(namespace) -> value``.

    Parameters
    ----------
    text : str
        The expression.
    allowed_names : iterable of str, optional
        The names the namespace will hold; a name outside them is refused now (with
        close matches suggested). ``None`` defers the check to evaluation.

    Raises
    ------
    ExpressionError
        On a syntax error or a refused construct.
    """
    allowed = None if allowed_names is None else frozenset(allowed_names)
    tree, shift = _parse(text)
    compiler = _Compiler(text, shift, allowed)
    try:
        fn = compiler.compile(tree.body)
    except RecursionError:
        raise ExpressionError("expression is nested too deeply") from None
    return CompiledExpression(text, frozenset(compiler.names), fn)


def evaluate(text: str, namespace: Mapping[str, Any]) -> Any:
    """Evaluate ``text`` over ``namespace`` (names are looked up there only)."""
    return compile_expression(text, namespace.keys())(namespace)


def names_in(text: str) -> set[str]:
    """The free names ``text`` uses (variables and called functions).

    Validates the expression (raises :class:`ExpressionError` on refused syntax)
    without checking that the names exist.
    """
    return set(compile_expression(text).names)


# -- implementation -------------------------------------------------------------------

#: Integer powers with a larger exponent are computed in floating point, so a
#: literal like ``10**10**10`` overflows at once instead of building a huge int.
_MAX_INT_EXPONENT = 1000


def _pow(a, b):
    if type(a) is int and type(b) is int and abs(b) > _MAX_INT_EXPONENT:
        return float(a) ** b
    return a**b


_BINOPS: dict[type, Callable[[Any, Any], Any]] = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.FloorDiv: operator.floordiv,
    ast.Mod: operator.mod,
    ast.MatMult: operator.matmul,
    ast.Pow: _pow,
}
_REFUSED_BINOPS = {
    ast.BitAnd: "&",
    ast.BitOr: "|",
    ast.BitXor: "^",
    ast.LShift: "<<",
    ast.RShift: ">>",
}
_COMPARE = {
    ast.Lt: operator.lt,
    ast.LtE: operator.le,
    ast.Gt: operator.gt,
    ast.GtE: operator.ge,
    ast.Eq: operator.eq,
    ast.NotEq: operator.ne,
}
_REFUSED_COMPARE = {ast.Is: "is", ast.IsNot: "is not", ast.In: "in", ast.NotIn: "not in"}

#: Constructs refused outright, with the words used in the message.
_REFUSED_NODES: dict[type, str] = {
    ast.Lambda: "lambda is not allowed",
    ast.ListComp: "comprehensions are not allowed",
    ast.SetComp: "comprehensions are not allowed",
    ast.DictComp: "comprehensions are not allowed",
    ast.GeneratorExp: "comprehensions are not allowed",
    ast.Starred: "starred arguments are not allowed",
    ast.JoinedStr: "f-strings are not allowed",
    ast.FormattedValue: "f-strings are not allowed",
    ast.Dict: "dict literals are not allowed",
    ast.Set: "set literals are not allowed",
    ast.NamedExpr: "assignment expressions (:=) are not allowed",
    ast.Await: "await is not allowed",
    ast.Yield: "yield is not allowed",
    ast.YieldFrom: "yield is not allowed",
}


def _parse(text: str) -> tuple[ast.Expression, int]:
    if not isinstance(text, str):
        raise ExpressionError(f"an expression must be a string, got {type(text).__name__}")
    stripped = text.lstrip()
    shift = len(text) - len(stripped)
    if not stripped.strip():
        raise ExpressionError("empty expression")
    try:
        tree = ast.parse(stripped, mode="eval")
    except SyntaxError as exc:
        lineno, offset, msg = exc.lineno, exc.offset, exc.msg
        if not offset:
            # CPython reports offset 0 when the text ends in the middle of an expression.
            lines = stripped.splitlines() or [""]
            lineno, offset = len(lines), len(lines[-1]) + 1
            if msg == "invalid syntax":
                msg = "unexpected end of expression"
        where = _where_text(lineno, offset - 1, shift)
        raise ExpressionError(f"syntax error: {msg}{where}", _col(lineno, offset, shift)) from None
    except ValueError as exc:
        raise ExpressionError(f"syntax error: {exc}") from None
    return tree, shift


def _col(lineno, offset, shift):
    if offset is None:
        return None
    return offset + (shift if lineno in (None, 1) else 0)


def _where_text(lineno, col_offset, shift) -> str:
    if col_offset is None:
        return ""
    if lineno not in (None, 1):
        return f" (line {lineno}, col {col_offset + 1})"
    return f" (col {col_offset + shift + 1})"


def _suggest(name: str, candidates: Iterable[str]) -> str:
    pool = sorted(c for c in candidates if not c.startswith("__"))
    # Two-letter names (u3, kq) share at most one letter with their neighbours.
    close = difflib.get_close_matches(name, pool, n=3, cutoff=0.5 if len(name) <= 2 else 0.6)
    close.sort(key=lambda c: (-difflib.SequenceMatcher(None, name, c).ratio(), c))
    if not close:
        return ""
    quoted = [f"'{c}'" for c in close]
    listed = quoted[0] if len(quoted) == 1 else ", ".join(quoted[:-1]) + " or " + quoted[-1]
    return f" (did you mean {listed}?)"


def _is_scalar(x: Any) -> bool:
    if isinstance(x, np.ndarray):
        return x.ndim == 0
    return isinstance(x, (numbers.Number, np.bool_))


def _all_scalar_leaves(x: Any) -> bool:
    if isinstance(x, (list, tuple)):
        return all(_all_scalar_leaves(y) for y in x)
    return _is_scalar(x)


def _is_array(x: Any) -> bool:
    return isinstance(x, np.ndarray) and x.ndim > 0


def _index(value: Any, what: str) -> int:
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if isinstance(value, (bool, np.bool_)):
        raise ExpressionError(f"{what} must be an integer, got {value!r}")
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)) and float(value).is_integer():
        return int(value)
    raise ExpressionError(f"{what} must be an integer, got {_short(value)}")


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


class _Compiler:
    """Checks each node against the whitelist and builds its closure."""

    def __init__(self, text: str, shift: int, allowed: frozenset[str] | None):
        self.text = text.lstrip()
        self.shift = shift
        self.allowed = allowed
        self.names: set[str] = set()

    # -- helpers --------------------------------------------------------------------
    def where(self, node: ast.AST) -> str:
        return _where_text(getattr(node, "lineno", None), getattr(node, "col_offset", None), self.shift)

    def col(self, node: ast.AST) -> int | None:
        offset = getattr(node, "col_offset", None)
        return None if offset is None else _col(node.lineno, offset + 1, self.shift)

    def segment(self, node: ast.AST) -> str:
        seg = (ast.get_source_segment(self.text, node) or ast.unparse(node)).replace("\n", " ")
        return seg if len(seg) <= 60 else seg[:57] + "..."

    def refuse(self, node: ast.AST, message: str) -> ExpressionError:
        return ExpressionError(f"{message}{self.where(node)}", self.col(node))

    def guarded(self, node: ast.AST, fn: Callable[[Mapping[str, Any]], Any]):
        """Wrap ``fn`` so a Python/numpy failure names the sub-expression and column."""
        seg = self.segment(node)
        where = self.where(node)
        col = self.col(node)

        def run(ns):
            try:
                return fn(ns)
            except ExpressionError:
                raise
            except Exception as exc:  # any numpy/linalg/control failure, reported in one line
                detail = str(exc).splitlines()[0] if str(exc) else ""
                kind = type(exc).__name__
                raise ExpressionError(
                    f"cannot evaluate '{seg}'{where}: {kind}{': ' + detail if detail else ''}", col
                ) from None

        return run

    # -- dispatch -------------------------------------------------------------------
    def compile(self, node: ast.AST):
        refused = _REFUSED_NODES.get(type(node))
        if refused is not None:
            raise self.refuse(node, refused)
        method = getattr(self, "c_" + type(node).__name__, None)
        if method is None:
            raise self.refuse(node, f"'{self.segment(node)}' is not allowed")
        return method(node)

    def c_Constant(self, node: ast.Constant):
        value = node.value
        if isinstance(value, bool) or isinstance(value, (int, float, complex)):
            return lambda ns: value
        if isinstance(value, str):
            raise self.refuse(node, f"string constants are not allowed: {self.segment(node)}")
        if value is None:
            raise self.refuse(node, "None is not allowed")
        raise self.refuse(node, f"'{self.segment(node)}' is not allowed")

    def check_name(self, node: ast.Name, as_function: bool) -> str:
        name = node.id
        if name.startswith("__"):
            what = "function" if as_function else "name"
            raise ExpressionError(f"{what} '{name}' is not allowed", self.col(node))
        if self.allowed is not None and name not in self.allowed:
            hint = _suggest(name, self.allowed)
            if as_function:
                raise ExpressionError(f"function '{name}' is not allowed{hint}", self.col(node))
            raise ExpressionError(f"unknown name '{name}'{hint}", self.col(node))
        self.names.add(name)
        return name

    def c_Name(self, node: ast.Name):
        name = self.check_name(node, as_function=False)
        col = self.col(node)

        def run(ns):
            try:
                return ns[name]
            except KeyError:
                raise ExpressionError(f"unknown name '{name}'{_suggest(name, ns.keys())}", col) from None

        return run

    def c_Attribute(self, node: ast.Attribute):
        raise self.refuse(node, f"attribute access is not allowed: '{self.segment(node)}'")

    # -- literals -------------------------------------------------------------------
    def raw_sequence(self, node: ast.List | ast.Tuple):
        """Closure building nested Python lists/tuples (no array conversion yet)."""
        parts = [
            self.raw_sequence(elt) if isinstance(elt, (ast.List, ast.Tuple)) else self.compile(elt)
            for elt in node.elts
        ]
        if isinstance(node, ast.Tuple):
            return lambda ns: tuple(p(ns) for p in parts)
        return lambda ns: [p(ns) for p in parts]

    def c_List(self, node: ast.List | ast.Tuple):
        build = self.raw_sequence(node)
        seg = self.segment(node)
        where = self.where(node)
        col = self.col(node)

        def run(ns):
            raw = build(ns)
            if not _all_scalar_leaves(raw):
                return raw
            try:
                return np.array(raw)
            except ValueError:
                raise ExpressionError(f"rows of different lengths in '{seg}'{where}", col) from None

        return run

    c_Tuple = c_List

    # -- operators ------------------------------------------------------------------
    def c_UnaryOp(self, node: ast.UnaryOp):
        operand = self.compile(node.operand)
        if isinstance(node.op, ast.USub):
            return self.guarded(node, lambda ns: -operand(ns))
        if isinstance(node.op, ast.UAdd):
            return self.guarded(node, lambda ns: +operand(ns))
        if isinstance(node.op, ast.Not):

            def run(ns):
                v = operand(ns)
                return np.logical_not(v) if _is_array(v) else not v

            return self.guarded(node, run)
        raise self.refuse(node, "operator '~' is not allowed")

    def c_BinOp(self, node: ast.BinOp):
        op_type = type(node.op)
        if op_type in _REFUSED_BINOPS:
            raise self.refuse(node, f"operator '{_REFUSED_BINOPS[op_type]}' is not allowed")
        left = self.compile(node.left)
        right = self.compile(node.right)
        op = _BINOPS[op_type]
        return self.guarded(node, lambda ns: op(left(ns), right(ns)))

    def c_BoolOp(self, node: ast.BoolOp):
        parts = [self.compile(v) for v in node.values]
        is_and = isinstance(node.op, ast.And)
        combine = np.logical_and if is_and else np.logical_or

        def run(ns):
            value = parts[0](ns)
            for part in parts[1:]:
                if _is_array(value):
                    value = combine(value, part(ns))
                    continue
                if bool(value) != is_and:
                    return value
                value = part(ns)
            return value

        return self.guarded(node, run)

    def c_Compare(self, node: ast.Compare):
        for op in node.ops:
            if type(op) in _REFUSED_COMPARE:
                raise self.refuse(node, f"operator '{_REFUSED_COMPARE[type(op)]}' is not allowed")
        first = self.compile(node.left)
        rest = [(_COMPARE[type(op)], self.compile(c)) for op, c in zip(node.ops, node.comparators)]

        def run(ns):
            left = first(ns)
            result = True
            for op, comparator in rest:
                right = comparator(ns)
                r = op(left, right)
                if _is_array(r) or _is_array(result):
                    result = np.logical_and(result, r)
                elif not r:
                    return r
                else:
                    result = r
                left = right
            return result

        return self.guarded(node, run)

    def c_IfExp(self, node: ast.IfExp):
        test = self.compile(node.test)
        body = self.compile(node.body)
        orelse = self.compile(node.orelse)

        def run(ns):
            c = test(ns)
            if _is_array(c):
                return np.where(c, body(ns), orelse(ns))
            return body(ns) if c else orelse(ns)

        return self.guarded(node, run)

    # -- subscripts -----------------------------------------------------------------
    def index_part(self, node: ast.AST):
        where = self.where(node)
        col = self.col(node)

        def as_int(value, what):
            try:
                return _index(value, what)
            except ExpressionError as exc:
                raise ExpressionError(f"{exc}{where}", col) from None

        if isinstance(node, ast.Slice):
            parts = [None if p is None else self.compile(p) for p in (node.lower, node.upper, node.step)]

            def run_slice(ns):
                lo, hi, st = (None if p is None else as_int(p(ns), "a slice bound") for p in parts)
                return slice(lo, hi, st)

            return run_slice
        value = self.compile(node)
        return lambda ns: as_int(value(ns), "an index")

    def c_Subscript(self, node: ast.Subscript):
        target = self.compile(node.value)
        sl = node.slice
        if isinstance(sl, ast.Tuple):
            parts = [self.index_part(p) for p in sl.elts]
            key = lambda ns: tuple(p(ns) for p in parts)  # noqa: E731
        else:
            key = self.index_part(sl)
        return self.guarded(node, lambda ns: target(ns)[key(ns)])

    # -- calls ----------------------------------------------------------------------
    def c_Call(self, node: ast.Call):
        if not isinstance(node.func, ast.Name):
            if isinstance(node.func, ast.Attribute):
                raise self.refuse(node.func, f"attribute access is not allowed: '{self.segment(node.func)}'")
            raise self.refuse(node, f"only named functions can be called: '{self.segment(node)}'")
        name = self.check_name(node.func, as_function=True)
        args = [self.compile(a) for a in node.args]
        kwargs = []
        for kw in node.keywords:
            if kw.arg is None:
                raise self.refuse(kw.value, "'**' arguments are not allowed")
            if kw.arg.startswith("__"):
                raise self.refuse(kw.value, f"keyword '{kw.arg}' is not allowed")
            kwargs.append((kw.arg, self.compile(kw.value)))
        col = self.col(node.func)
        where = self.where(node.func)

        def run(ns):
            try:
                fn = ns[name]
            except KeyError:
                raise ExpressionError(f"function '{name}' is not allowed{_suggest(name, ns.keys())}", col) from None
            if not callable(fn):
                raise ExpressionError(f"'{name}' is not a function{where}", col)
            return fn(*[a(ns) for a in args], **{k: v(ns) for k, v in kwargs})

        return self.guarded(node, run)


# -- float code for the compiled step -------------------------------------------------

#: Largest arguments of exp, cosh and sinh with a finite result (beyond them the
#: float functions raise OverflowError where numpy returns inf).
_EXP_MAX = 709.782712893384
_COSH_MAX = 710.4758600739439

#: Elementwise functions with a float form that never raises: where ``math``
#: raises (domain or range error) the template gives numpy's value (NaN or
#: inf). ``{0}``, ``{1}`` are the arguments' names, ``{inf}``/``{nan}`` literals.
_FLOAT_FUNCTIONS: dict[str, tuple[int, str]] = {
    "sin": (1, "math.sin({0}) if {0} - {0} == 0.0 else {nan}"),
    "cos": (1, "math.cos({0}) if {0} - {0} == 0.0 else {nan}"),
    "tan": (1, "math.tan({0}) if {0} - {0} == 0.0 else {nan}"),
    "sqrt": (1, "math.sqrt({0}) if {0} >= 0.0 else {nan}"),
    "exp": (1, "math.exp({0}) if not {0} > " + repr(_EXP_MAX) + " else {inf}"),
    "log": (1, "math.log({0}) if {0} > 0.0 else (-{inf} if {0} == 0.0 else {nan})"),
    "log10": (1, "math.log10({0}) if {0} > 0.0 else (-{inf} if {0} == 0.0 else {nan})"),
    "asin": (1, "math.asin({0}) if -1.0 <= {0} <= 1.0 else {nan}"),
    "acos": (1, "math.acos({0}) if -1.0 <= {0} <= 1.0 else {nan}"),
    "atan": (1, "math.atan({0})"),
    "atan2": (2, "math.atan2({0}, {1})"),
    "sinh": (1, "math.sinh({0}) if abs({0}) <= " + repr(_COSH_MAX) + " else {0} * {inf}"),
    "cosh": (1, "math.cosh({0}) if abs({0}) <= " + repr(_COSH_MAX) + " else abs({0}) * {inf}"),
    "tanh": (1, "math.tanh({0})"),
    "abs": (1, "abs({0})"),
    "sign": (1, "1.0 if {0} > 0.0 else (-1.0 if {0} < 0.0 else (0.0 if {0} == 0.0 else {0}))"),
    "floor": (1, "float(math.floor({0})) if {0} - {0} == 0.0 else {0}"),
    "ceil": (1, "float(math.ceil({0})) if {0} - {0} == 0.0 else {0}"),
    # Halving is exact, so the second form only avoids math's OverflowError.
    "hypot": (2, "math.hypot({0}, {1}) if abs({0}) + abs({1}) < 1e308 else math.hypot({0} * 0.5, {1} * 0.5) * 2.0"),
    "deg2rad": (1, "{0} * " + repr(np.pi / 180.0)),
    "rad2deg": (1, "{0} * " + repr(180.0 / np.pi)),
}


def divide_code(a: str, b: str, const: Callable[[float], str]) -> str:
    """Float code for numpy's ``a / b`` (names ``a``, ``b``): inf or NaN at ``b == 0`` where Python raises.

    ``x / ±0`` is ``x * ±inf`` in IEEE arithmetic (``±inf`` for nonzero ``x``,
    NaN for 0 and NaN), so the code never raises.
    """
    return f"{a} / {b} if {b} != 0.0 else {a} * math.copysign({const(math.inf)}, {b})"


def float_code(text: str, namespace: Mapping[str, Any], variables: Mapping[str, tuple[str, bool]],
               component: int, width: int, const: Callable[[float], str], temp: Callable[[], str],
               line: Callable[[str], None]) -> str:
    """Float code for component ``component`` of the elementwise expression ``text``.

    The compiled step's form of evaluating ``text`` on numpy arrays (the
    :class:`~blocks.function.Function` block): ``variables`` maps the names
    that vary during a run to ``(code, is_array)``, the float holding this
    component and whether numpy sees an array (an input; ``t`` is a Python
    float); every other name is a constant of ``namespace``. Each operation
    becomes one assignment ``line(f"{temp()} = ...")`` of float arithmetic,
    comparisons, conditional expressions and ``math`` functions, in the order
    numpy evaluates it, with literals written by ``const`` (subexpressions
    without variables are evaluated once, here, as numpy does). The returned
    code is that of the result, a float.

    The lines never raise: division, powers and functions give numpy's inf
    or NaN where Python's float operations raise, and both branches of a
    conditional are evaluated, as ``where`` does. Arithmetic, comparisons,
    ``min``/``max``/``clip``/``where``, ``abs``, ``sign``, ``floor``,
    ``ceil``, ``sqrt`` and numpy's shortcuts ``x**2``, ``x**0.5``, ``x**-1``
    equal numpy bit for bit; ``sin`` and ``cos`` did on the numpy builds
    checked (2.4, x86-64); ``exp``, ``log``, ``log10``, ``tan``, the inverse
    trigonometric and hyperbolic functions, ``atan2``, ``hypot`` and the
    other powers are numpy's own vectorized routines, which differ from the C
    library's ``math`` in the last bit for some arguments.

    Raises :class:`~blocks.base.NotCompiled` for what has no elementwise float
    form: indexing, matrix products, reductions, array constructors, ``%``,
    ``//``, complex values, powers with a non-constant or a negative or
    fractional exponent (other than the three above), constants that are not
    scalars or vectors of length 1 or ``width``, booleans used as numbers.
    """
    from blocks.base import NotCompiled

    tree, shift = _parse(text)
    compiler = _Compiler(text, shift, None)
    return _FloatCode(compiler, namespace, variables, component, width, const, temp, line, NotCompiled).result(
        tree.body)


class _FloatCode:
    """The walk behind :func:`float_code`.

    Values are ``(code, kind)``, ``code`` a name or a literal. The kind says
    what numpy sees, which decides its shortcuts for powers: ``"array"``,
    ``"scalar"`` (a Python or numpy scalar), ``"mixed"`` (either, known only
    at run time), or a comparison's ``"bool_array"``/``"bool_scalar"``/``"bool_mixed"``.
    """

    def __init__(self, compiler, namespace, variables, component, width, const, temp, line, refuse):
        self.compiler = compiler
        self.namespace = namespace
        self.variables = variables
        self.j = component
        self.width = width
        self.const = const
        self.temp = temp
        self.line = line
        self.refuse = refuse

    def result(self, node: ast.AST) -> str:
        code, kind = self.value(node)
        if kind.startswith("bool"):
            return self.assign(f"1.0 if {code} else 0.0")
        return code

    def assign(self, expression: str) -> str:
        name = self.temp()
        self.line(f"{name} = {expression}")
        return name

    def number(self, node: ast.AST) -> tuple[str, str]:
        code, kind = self.value(node)
        if kind.startswith("bool"):
            raise self.refuse("a comparison used as a number")
        return code, kind

    def varies(self, node: ast.AST) -> bool:
        return any(isinstance(n, ast.Name) and n.id in self.variables for n in ast.walk(node))

    def constant(self, node: ast.AST):
        """A subexpression without variables, evaluated now as numpy evaluates it."""
        try:
            return self.compiler.compile(node)(self.namespace)
        except ExpressionError as exc:
            raise self.refuse(f"a constant that fails to evaluate ({exc})") from None

    def folded(self, node: ast.AST) -> tuple[str, str]:
        value = self.constant(node)
        if isinstance(value, (bool, np.bool_)):
            return ("True" if value else "False"), "bool_scalar"
        arr = np.asarray(value)
        if arr.dtype.kind not in "iuf" or arr.ndim > 1:
            raise self.refuse(f"a constant of type {arr.dtype} and shape {arr.shape}")
        if arr.ndim == 0:
            return self.const(float(arr)), "scalar"
        if arr.size not in (1, self.width):
            raise self.refuse(f"a constant of {arr.size} elements for width {self.width}")
        return self.const(float(arr[self.j if arr.size > 1 else 0])), "array"

    def value(self, node: ast.AST) -> tuple[str, str]:
        if not self.varies(node):
            return self.folded(node)
        method = getattr(self, "v_" + type(node).__name__, None)
        if method is None:
            raise self.refuse(f"{type(node).__name__} in an expression")
        return method(node)

    @staticmethod
    def join(*kinds: str) -> str:
        """The kind of an elementwise operation's result (a comparison's without the ``bool_``)."""
        kinds = tuple(k.removeprefix("bool_") for k in kinds)
        if "array" in kinds:
            return "array"
        return "mixed" if "mixed" in kinds else "scalar"

    def v_Name(self, node: ast.Name) -> tuple[str, str]:
        code, is_array = self.variables[node.id]
        return code, "array" if is_array else "scalar"

    def v_UnaryOp(self, node: ast.UnaryOp) -> tuple[str, str]:
        if isinstance(node.op, ast.Not):
            code, kind = self.value(node.operand)
            test = f"not {code}" if kind.startswith("bool") else f"{code} == 0.0"
            return self.assign(test), "bool_" + self.join(kind)
        code, kind = self.number(node.operand)
        if isinstance(node.op, ast.USub):
            return self.assign(f"-{code}"), kind
        if isinstance(node.op, ast.UAdd):
            return code, kind
        raise self.refuse("operator '~'")

    def v_BinOp(self, node: ast.BinOp) -> tuple[str, str]:
        a, ka = self.number(node.left)
        if isinstance(node.op, ast.Pow):
            return self.power(a, ka, node.right)
        b, kb = self.number(node.right)
        kind = self.join(ka, kb)
        op = type(node.op)
        if op in (ast.Add, ast.Sub, ast.Mult):
            sym = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*"}[op]
            return self.assign(f"{a} {sym} {b}"), kind
        if op is ast.Div:
            return self.assign(divide_code(a, b, self.const)), kind
        raise self.refuse(f"operator {op.__name__}")

    def power(self, a: str, ka: str, exponent: ast.AST) -> tuple[str, str]:
        if self.varies(exponent):
            raise self.refuse("a power with a varying exponent")
        value = self.constant(exponent)
        if isinstance(value, (bool, np.bool_)) or np.asarray(value).dtype.kind not in "iuf" \
                or np.ndim(value) != 0:
            raise self.refuse("a power with an exponent that is not a real scalar")
        p = float(value)
        if p == 0.0:
            return self.const(1.0), ka
        if p == 1.0:
            return a, ka
        if p in (2.0, 0.5, -1.0):
            # numpy's shortcuts for an array raised to these scalars.
            if ka == "mixed":
                raise self.refuse("a power of a value that is an array or a scalar at run time")
            if ka == "array":
                if p == 2.0:
                    return self.assign(f"{a} * {a}"), ka
                if p == 0.5:
                    return self.assign(_FLOAT_FUNCTIONS["sqrt"][1].format(a, nan=self.const(math.nan))), ka
                return self.assign(divide_code(self.const(1.0), a, self.const)), ka
        if not (p > 0 and p == int(p)):
            raise self.refuse(f"the power {p!r}")
        # A positive integer power is real for every base, and overflows (where
        # math.pow raises) only for bases beyond this bound.
        bound = self.const(float(np.finfo(float).max) ** (1.0 / p) * (1 - 1e-12))
        big = f"math.copysign({self.const(math.inf)}, {a})" if p % 2 else self.const(math.inf)
        return self.assign(f"math.pow({a}, {self.const(p)}) if not abs({a}) >= {bound} else {big}"), ka

    def v_BoolOp(self, node: ast.BoolOp) -> tuple[str, str]:
        parts = [self.value(v) for v in node.values]
        if not all(kind.startswith("bool") for _, kind in parts):
            raise self.refuse("'and'/'or' of numbers")
        word = " and " if isinstance(node.op, ast.And) else " or "
        return self.assign(word.join(code for code, _ in parts)), "bool_" + self.join(*(k for _, k in parts))

    def v_Compare(self, node: ast.Compare) -> tuple[str, str]:
        ops = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!="}
        left, kind = self.number(node.left)
        kinds = [kind]
        tests = []
        for op, comparator in zip(node.ops, node.comparators):
            if type(op) not in ops:
                raise self.refuse(f"comparison {type(op).__name__}")
            right, kind = self.number(comparator)
            kinds.append(kind)
            tests.append(f"{left} {ops[type(op)]} {right}")
            left = right
        return self.assign(" and ".join(tests)), "bool_" + self.join(*kinds)

    def condition(self, node: ast.AST) -> tuple[str, str]:
        code, kind = self.value(node)
        return (code if kind.startswith("bool") else f"{code} != 0.0"), kind.removeprefix("bool_")

    def select(self, test: str, test_kind: str, body: ast.AST, orelse: ast.AST, where: bool) -> tuple[str, str]:
        # Both branches are evaluated (as numpy's where does); the lines never raise.
        a, ka = self.number(body)
        b, kb = self.number(orelse)
        if where or test_kind == "array" or ka == kb:
            kind = "array" if where or test_kind == "array" else ka
        else:
            kind = "mixed"
        return self.assign(f"{a} if {test} else {b}"), kind

    def v_IfExp(self, node: ast.IfExp) -> tuple[str, str]:
        test, kind = self.condition(node.test)
        return self.select(test, kind, node.body, node.orelse, where=False)

    def v_Call(self, node: ast.Call) -> tuple[str, str]:
        name = node.func.id if isinstance(node.func, ast.Name) else None
        if name is None or node.keywords or self.namespace.get(name) is not MATH_NAMESPACE.get(name, object()):
            raise self.refuse("a call other than an elementwise math function")
        args = node.args
        if name == "where" and len(args) == 3:
            test, kind = self.condition(args[0])
            return self.select(test, kind, args[1], args[2], where=True)
        values = [self.number(a) for a in args]
        kind = self.join(*(k for _, k in values))
        codes = [c for c, _ in values]
        if name in ("min", "max") and len(codes) >= 2:
            out = codes[0]
            for c in codes[1:]:
                out = self.extreme(name, out, c)
            return out, kind
        if name == "clip" and len(codes) == 3:
            return self.extreme("min", self.extreme("max", codes[0], codes[1]), codes[2]), kind
        if name not in _FLOAT_FUNCTIONS or len(codes) != _FLOAT_FUNCTIONS[name][0]:
            raise self.refuse(f"function '{name}' with {len(codes)} arguments")
        template = _FLOAT_FUNCTIONS[name][1]
        return self.assign(template.format(*codes, inf=self.const(math.inf), nan=self.const(math.nan))), kind

    def extreme(self, name: str, a: str, b: str) -> str:
        """numpy's ``minimum``/``maximum``: NaN if either is NaN, else the smaller/larger."""
        op = "<" if name == "min" else ">"
        return self.assign(f"{a} if {a} {op} {b} or {a} != {a} else {b}")
