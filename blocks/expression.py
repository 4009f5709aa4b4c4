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

Refused with an :class:`ExpressionError` naming the construct and its column:
attribute access, strings and f-strings, ``None``, lambdas, comprehensions, starred
and ``**`` arguments, dict and set literals, ``:=``, ``is``/``in``, bitwise operators,
calls of anything but a namespace name, and dunder names.

:data:`MATH_NAMESPACE` is the base namespace: constants, elementwise numpy math
and array/linear-algebra helpers.

The same parsed expressions are written as float code for the compiled step by
:mod:`blocks.float_code`.
"""

from __future__ import annotations

import ast
import difflib
import numbers
import operator
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

from blocks.limits import (
    MAX_EXPRESSION_DEPTH,
    MAX_EXPRESSION_LENGTH,
    MAX_INT_BITS,
    SIZED,
    LimitExceeded,
    check_binop,
    check_broadcast,
    check_matmul,
    check_pow,
    check_value,
    linear_algebra,
)

__all__ = [
    "ExpressionError",
    "CompiledExpression",
    "MATH_NAMESPACE",
    "compile_expression",
    "evaluate",
    "names_in",
    "strict_float",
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
    **SIZED,
    "transpose": np.transpose,
    "inv": linear_algebra(np.linalg.inv),
    "det": linear_algebra(np.linalg.det),
    "eig": linear_algebra(np.linalg.eigvals),
    "norm": np.linalg.norm,
    "sum": np.sum,
    "prod": np.prod,
}
"""Constants, elementwise math (numpy ufuncs, so they work on arrays) and array helpers.

``min``/``max`` with one argument reduce it; with several they compare elementwise
(``max(u, 0)``). ``eig`` returns the eigenvalues only. The array constructors and
linear algebra are bounded by :mod:`blocks.limits`.
"""

#: Functions that broadcast their arguments elementwise besides the ufuncs.
_BROADCASTING = (np.where, np.clip, _min, _max)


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
    # A frozenset is taken as is: a diagram's parameters share one (copying it for
    # each of thousands of parameters was quadratic).
    allowed = allowed_names if allowed_names is None or isinstance(allowed_names, frozenset) \
        else frozenset(allowed_names)
    tree, shift = _parse(text)
    compiler = _Compiler(text, shift, allowed)
    fn = compiler.compile(tree.body)
    return CompiledExpression(text, frozenset(compiler.names), fn)


def evaluate(text: str, namespace: Mapping[str, Any]) -> Any:
    """Evaluate ``text`` over ``namespace`` (names are looked up there only), once.

    A floating-point error (overflow, division by zero, an invalid operation such as
    ``sqrt(-1)``) is an :class:`ExpressionError` here (see :func:`strict_float`).
    """
    with strict_float():
        return compile_expression(text, namespace.keys())(namespace)


def strict_float():
    """A context where numpy raises on overflow, division by zero and invalid operations.

    A value computed once (a parameter, a constant) that overflows is a mistake in the
    diagram: raised, it is reported as one line naming the sub-expression, where numpy
    would print a warning with a source line and go on with inf or NaN. Underflow to
    zero is no error.
    """
    return np.errstate(over="raise", divide="raise", invalid="raise", under="ignore")


def names_in(text: str) -> set[str]:
    """The free names ``text`` uses (variables and called functions).

    Validates the expression (raises :class:`ExpressionError` on refused syntax)
    without checking that the names exist.
    """
    return set(compile_expression(text).names)


# -- implementation -------------------------------------------------------------------

def _pow(a, b):
    check_pow(a, b)
    return a**b


def _matmul(a, b):
    check_matmul(a, b)
    return a @ b


_BINOPS: dict[type, Callable[[Any, Any], Any]] = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.FloorDiv: operator.floordiv,
    ast.Mod: operator.mod,
    ast.MatMult: _matmul,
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


_TOO_DEEP = f"expression is nested too deeply (the limit is {MAX_EXPRESSION_DEPTH} levels)"


def _parse(text: str) -> tuple[ast.Expression, int]:
    if not isinstance(text, str):
        raise ExpressionError(f"an expression must be a string, got {type(text).__name__}")
    stripped = text.lstrip()
    shift = len(text) - len(stripped)
    if not stripped.strip():
        raise ExpressionError("empty expression")
    if len(text) > MAX_EXPRESSION_LENGTH:
        raise ExpressionError(f"expression of {len(text)} characters is over the limit of {MAX_EXPRESSION_LENGTH}")
    try:
        tree = ast.parse(stripped, mode="eval")
    except (MemoryError, RecursionError):
        # CPython's parser gives up on deep nesting (a long run of unary minus) this way.
        raise ExpressionError(_TOO_DEEP) from None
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
        self.depth = 0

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
                return check_value(fn(ns))
            except ExpressionError:
                raise
            except LimitExceeded as exc:
                raise ExpressionError(f"cannot evaluate '{seg}'{where}: {exc}", col) from None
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
        # Each level is a few nested closure calls at evaluation: bounded well inside
        # Python's recursion limit.
        self.depth += 1
        if self.depth > MAX_EXPRESSION_DEPTH:
            raise self.refuse(node, _TOO_DEEP)
        try:
            return method(node)
        finally:
            self.depth -= 1

    def c_Constant(self, node: ast.Constant):
        value = node.value
        if type(value) is int and value.bit_length() > MAX_INT_BITS:
            raise self.refuse(node, f"integer literal of {value.bit_length()} bits is over the limit of "
                                    f"{MAX_INT_BITS} bits")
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

        def run(ns):
            a, b = left(ns), right(ns)
            check_binop(a, b)
            return op(a, b)

        return self.guarded(node, run)

    def c_BoolOp(self, node: ast.BoolOp):
        parts = [self.compile(v) for v in node.values]
        is_and = isinstance(node.op, ast.And)
        combine = np.logical_and if is_and else np.logical_or

        def run(ns):
            value = parts[0](ns)
            for part in parts[1:]:
                if _is_array(value):
                    other = part(ns)
                    check_broadcast(value, other)
                    value = combine(value, other)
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
                check_broadcast(left, right, result)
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
                a, b = body(ns), orelse(ns)
                check_broadcast(c, a, b)
                return np.where(c, a, b)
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
            values = [a(ns) for a in args]
            if isinstance(fn, np.ufunc) or any(fn is f for f in _BROADCASTING):
                check_broadcast(*values)
            return fn(*values, **{k: v(ns) for k, v in kwargs})

        return self.guarded(node, run)
