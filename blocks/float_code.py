"""Plain-float Python code for the compiled step, written from elementwise expressions.

:func:`float_code` turns an expression (syntax of :mod:`blocks.expression`, whose
parser and whitelist compiler it reuses) into assignment lines of float arithmetic,
comparisons and ``math`` calls for one component: the :class:`~blocks.function.Function`
block's compiled form. :func:`divide_code` is numpy's never-raising ``a / b`` as float
code, also used by :mod:`blocks.math`. The lines never raise: they give numpy's
inf or NaN where Python's float operations raise.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from blocks.expression import MATH_NAMESPACE, ExpressionError, _Compiler, _parse

__all__ = ["float_code", "divide_code"]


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
        """A subexpression without variables, evaluated now as numpy evaluates it (an
        overflow gives inf, as in the numpy form, without numpy's warning)."""
        try:
            with np.errstate(all="ignore"):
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
