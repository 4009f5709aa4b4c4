"""The safe expression evaluator: accepted syntax, refusals with exact messages, closures."""

import ast
import builtins
import math
import re

import numpy as np
import pytest

from blocks.expression import MATH_NAMESPACE, ExpressionError, compile_expression, evaluate, names_in

A = np.array([[0.0, 1.0], [-2.0, -3.0]])
B = np.array([[0.0], [1.0]])
V = np.array([3.0, -1.0, 2.0])
NS = {**MATH_NAMESPACE, "x": 2.0, "n": 3, "A": A, "B": B, "V": V, "kp": 4.0, "kd": 1.5}


def exact(message: str) -> str:
    return "^" + re.escape(message) + "$"


ACCEPTED = [
    ("1 + 2*3", 7),
    ("2**10", 1024),
    ("7 // 2", 3),
    ("7 % 3", 1),
    ("-x + +x", 0.0),
    ("1e-3 * 5", 0.005),
    ("30*pi/180", 30 * math.pi / 180),
    ("x**2 * (kp + kd)", 2.0**2 * (4.0 + 1.5)),
    ("sqrt(2)", math.sqrt(2)),
    ("exp(1) - e", 0.0),
    ("log(e**2) + log10(1000)", 5.0),
    ("sin(pi/6) + cos(0) + tan(pi/4)", 0.5 + 1 + 1),
    ("asin(1) + acos(1) + atan(1)", math.pi / 2 + 0 + math.pi / 4),
    ("atan2(1, -1)", math.atan2(1, -1)),
    ("sinh(1) + cosh(1) - tanh(0.5)", math.sinh(1) + math.cosh(1) - math.tanh(0.5)),
    ("abs(-3) + sign(-2) + floor(2.7) + ceil(2.1)", 3 - 1 + 2 + 3),
    ("round(2.567, 2)", 2.57),
    ("deg2rad(180) + rad2deg(pi)", math.pi + 180),
    ("hypot(3, 4)", 5.0),
    ("min(3, 1, 2) + max(V)", 1 + 3),
    ("max(V, 0)", np.maximum(V, 0)),
    ("min([1, 5], [3, 2])", np.array([1, 2])),
    ("clip(V, -0.5, 2.5)", np.clip(V, -0.5, 2.5)),
    ("where(V > 0, V, 0)", np.where(V > 0, V, 0)),
    ("inf > 1e308", True),
    ("nan != nan", True),
    ("[[0, 1], [-2, -3]]", A),
    ("2*[1, 2]", np.array([2, 4])),
    ("(1, 2) + (3, 4)", np.array([4, 6])),
    ("[[0, 1], [-kp, -kd]]", np.array([[0, 1], [-4.0, -1.5]])),
    ("A @ [1, 2]", A @ np.array([1, 2])),
    ("A @ B", A @ B),
    ("A[0, 1]", 1.0),
    ("A[1]", A[1]),
    ("A[:, 0]", A[:, 0]),
    ("A[-1, -1]", -3.0),
    ("V[1:]", V[1:]),
    ("V[::2]", V[::2]),
    ("V[n - 1]", V[2]),
    ("V[x]", V[2]),
    ("inv(A)", np.linalg.inv(A)),
    ("det(A)", np.linalg.det(A)),
    ("eig(A)", np.linalg.eigvals(A)),
    ("norm(V)", np.linalg.norm(V)),
    ("sum(A, axis=0)", A.sum(axis=0)),
    ("prod(V)", np.prod(V)),
    ("transpose(B)", B.T),
    ("zeros((2, 3))", np.zeros((2, 3))),
    ("ones(2) + eye(2)", np.ones(2) + np.eye(2)),
    ("diag([1, 2])", np.diag([1, 2])),
    ("hstack([A, B])", np.hstack([A, B])),
    ("vstack([A, transpose(B)])", np.vstack([A, B.T])),
    ("block([[A, B], [zeros((1, 2)), 1]])", np.block([[A, B], [np.zeros((1, 2)), 1]])),
    ("concatenate([V, V])", np.concatenate([V, V])),
    ("linspace(0, 1, 5)", np.linspace(0, 1, 5)),
    ("array([1, 2])", np.array([1, 2])),
    ("column_stack([V, -V])", np.column_stack([V, -V])),
    ("2j * 1j", -2),
    ("1 < x <= 2", True),
    ("1 < x < 2", False),
    ("x == 2 and kp != 4", False),
    ("0 or kd", 1.5),
    ("not 0", True),
    ("kp if x > 1 else kd", 4.0),
    ("kp if x > 5 else kd", 1.5),
    ("True + False", 1),
    ("V if V > 0 else -V", np.abs(V)),
    ("0 < V < 2.5", (V > 0) & (V < 2.5)),
    ("V > 0 and V < 2.5", (V > 0) & (V < 2.5)),
    ("V < 0 or V > 2.5", (V < 0) | (V > 2.5)),
    ("not V > 0", ~(V > 0)),
    ("  x + 1", 3.0),
]


@pytest.mark.parametrize("text, expected", ACCEPTED)
def test_accepted(text, expected):
    value = evaluate(text, NS)
    np.testing.assert_allclose(np.asarray(value, dtype=complex), np.asarray(expected, dtype=complex), atol=1e-12)
    assert np.shape(value) == np.shape(expected)


REFUSED = [
    ("__import__('os')", "function '__import__' is not allowed"),
    ("().__class__", "attribute access is not allowed: '().__class__' (col 1)"),
    ("x.y", "attribute access is not allowed: 'x.y' (col 1)"),
    ("1 + os.system(1)", "attribute access is not allowed: 'os.system' (col 5)"),
    ("open('f')", "function 'open' is not allowed"),
    ("sqrt('f')", "string constants are not allowed: 'f' (col 6)"),
    ("lambda: 1", "lambda is not allowed (col 1)"),
    ("[x for x in y]", "comprehensions are not allowed (col 1)"),
    ("sum(v for v in V)", "comprehensions are not allowed (col 4)"),
    ("max(*V)", "starred arguments are not allowed (col 5)"),
    ("sum(V, **kw)", "'**' arguments are not allowed (col 10)"),
    ("f'{x}'", "f-strings are not allowed (col 1)"),
    ("{1: 2}", "dict literals are not allowed (col 1)"),
    ("{1, 2}", "set literals are not allowed (col 1)"),
    ("(y := 1)", "assignment expressions (:=) are not allowed (col 2)"),
    ("None", "None is not allowed (col 1)"),
    ("x is 1", "operator 'is' is not allowed (col 1)"),
    ("x in V", "operator 'in' is not allowed (col 1)"),
    ("n & 1", "operator '&' is not allowed (col 1)"),
    ("~n", "operator '~' is not allowed (col 1)"),
    ("__name__", "name '__name__' is not allowed"),
    ("sqrt(2)(3)", "only named functions can be called: 'sqrt(2)(3)' (col 1)"),
    ("V[...]", "'...' is not allowed (col 3)"),
    ("foo + 1", "unknown name 'foo' (did you mean 'floor'?)"),
    ("kpd * 2", "unknown name 'kpd' (did you mean 'kd' or 'kp'?)"),
    ("sinn(x)", "function 'sinn' is not allowed (did you mean 'sin', 'sign' or 'sinh'?)"),
    ("zzz", "unknown name 'zzz'"),
    ("sqr(2)", "function 'sqr' is not allowed (did you mean 'sqrt'?)"),
    ("x(1)", "'x' is not a function (col 1)"),
    ("1 +* 2", "syntax error: invalid syntax (col 4)"),
    ("2*(x + 1", "syntax error: '(' was never closed (col 3)"),
    ("x +", "syntax error: unexpected end of expression (col 4)"),
    ("x = 1", "syntax error: invalid syntax (col 3)"),
    ("", "empty expression"),
    ("V[1.5]", "an index must be an integer, got 1.5 (col 3)"),
    ("V[0:x/4]", "a slice bound must be an integer, got 0.5 (col 3)"),
    ("[[1, 2], [3]]", "rows of different lengths in '[[1, 2], [3]]' (col 1)"),
    ("inv(zeros((2, 2)))", "cannot evaluate 'inv(zeros((2, 2)))' (col 1): LinAlgError: Singular matrix"),
    ("1 + 1/0", "cannot evaluate '1/0' (col 5): ZeroDivisionError: division by zero"),
]


@pytest.mark.parametrize("text, message", REFUSED)
def test_refused(text, message):
    with pytest.raises(ExpressionError, match=exact(message)):
        evaluate(text, NS)


def test_numpy_failure_names_the_subexpression():
    # numpy's own wording is not ours to pin down; the prefix is.
    with pytest.raises(ExpressionError, match=r"^cannot evaluate 'A @ V' \(col 5\): ValueError: matmul: "):
        evaluate("1 + A @ V", NS)


def test_error_carries_column():
    with pytest.raises(ExpressionError) as info:
        evaluate("1 + os.system", NS)
    assert info.value.col == 5
    assert isinstance(info.value, ValueError)


def test_compile_checks_names_once_and_reuses_closures():
    f = compile_expression("kp*x + t", ["kp", "x", "t"])
    assert f.names == {"kp", "x", "t"}
    for kp, x, t in [(1.0, 2.0, 0.0), (3.0, -1.0, 0.5)]:
        assert f({"kp": kp, "x": x, "t": t}) == kp * x + t
    with pytest.raises(ExpressionError, match=exact("unknown name 'kpp' (did you mean 'kp'?)")):
        compile_expression("kpp*x", ["kp", "x"])


def test_compile_without_allowed_names_checks_at_evaluation():
    f = compile_expression("a + b")
    assert f({"a": 1, "b": 2}) == 3
    with pytest.raises(ExpressionError, match=exact("unknown name 'b' (did you mean 'bb'?)")):
        f({"a": 1, "bb": 2})


def test_names_in_lists_free_names_including_functions():
    assert names_in("wn**2*(Js + Jp) + sqrt(zeta) + K[0, 1]") == {"wn", "Js", "Jp", "sqrt", "zeta", "K"}
    with pytest.raises(ExpressionError, match=exact("attribute access is not allowed: 'a.b' (col 1)")):
        names_in("a.b")


def test_no_eval_exec_or_code_compilation_is_used(monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("eval/exec must not be used")

    real_compile = builtins.compile

    def parse_only(source, filename, mode, flags=0, *args, **kwargs):
        # ast.parse goes through compile() with PyCF_ONLY_AST; anything else would make code.
        assert flags & ast.PyCF_ONLY_AST, "compile() must only be used to build an AST"
        return real_compile(source, filename, mode, flags, *args, **kwargs)

    monkeypatch.setattr(builtins, "eval", forbidden)
    monkeypatch.setattr(builtins, "exec", forbidden)
    monkeypatch.setattr(builtins, "compile", parse_only)
    f = compile_expression("sqrt(x) + A[0, 1] if x > 1 else 0", NS.keys())
    assert f(NS) == math.sqrt(2.0) + 1.0


def test_huge_integer_power_is_refused_before_it_is_computed():
    with pytest.raises(ExpressionError, match=exact(
            "cannot evaluate '10**10**10' (col 1): the integer power has more than 1024 bits (the limit)")):
        evaluate("10**10**10", NS)


def test_batched_arrays_are_elementwise():
    u = np.arange(6.0).reshape(3, 2) - 2.5
    got = evaluate("clip(u, -1, 1) + (u if u > 0 else 0)", {**MATH_NAMESPACE, "u": u})
    np.testing.assert_allclose(got, np.clip(u, -1, 1) + np.maximum(u, 0))


def over(what: str, count: int) -> str:
    return f"cannot evaluate '{what}' (col 1): an array of {count} elements is over the limit of 100000 per value"


def matrix_over(what: str, shape: tuple) -> str:
    return (f"cannot evaluate '{what}' (col 1): a matrix or polynomial of shape {shape} is over the limit of "
            "200 rows, columns or coefficients")


DEEP = "expression is nested too deeply (the limit is 200 levels)"

#: Each bound of blocks.limits, refused before the work it bounds.
OVER_LIMITS = [
    ("ones(100001)", over("ones(100001)", 100001)),
    ("zeros((400, 400))", over("zeros((400, 400))", 160000)),
    ("eye(317)", over("eye(317)", 100489)),
    ("eye(2, 50001)", over("eye(2, 50001)", 100002)),
    ("diag(ones(317))", over("diag(ones(317))", 100489)),
    ("linspace(0, 1, 100001)", over("linspace(0, 1, 100001)", 100001)),
    ("hstack([ones(60000), ones(60000)])", over("hstack([ones(60000), ones(60000)])", 120000)),
    ("array([ones(60000), ones(60000)])", over("array([ones(60000), ones(60000)])", 120000)),
    ("ones((400, 1)) + ones((1, 400))", over("ones((400, 1)) + ones((1, 400))", 160000)),
    ("ones((400, 1)) < ones((1, 400))", over("ones((400, 1)) < ones((1, 400))", 160000)),
    ("hypot(ones((400, 1)), ones((1, 400)))", over("hypot(ones((400, 1)), ones((1, 400)))", 160000)),
    ("ones((400, 1)) @ ones((1, 400))", over("ones((400, 1)) @ ones((1, 400))", 160000)),
    ("[V]*40000", over("[V]*40000", 120000)),
    ("2**1024", "cannot evaluate '2**1024' (col 1): the integer power has more than 1024 bits (the limit)"),
    # 3**700 passes the estimate from 3's bits (700) and is caught on its result (1110 bits).
    ("3**700", "cannot evaluate '3**700' (col 1): an integer of 1110 bits is over the limit of 1024 bits"),
    ("1 + " + "9" * 400, "integer literal of 1329 bits is over the limit of 1024 bits (col 5)"),
    ("inv(eye(201))", matrix_over("inv(eye(201))", (201, 201))),
    ("det(ones((2, 201)))", matrix_over("det(ones((2, 201)))", (2, 201))),
    ("eig(eye(201))", matrix_over("eig(eye(201))", (201, 201))),
    ("x" * 10001, "expression of 10001 characters is over the limit of 10000"),
    ("1" + "+1" * 200, DEEP + " (col 1)"),
    ("-" * 200 + "x", DEEP + " (col 201)"),
    ("-" * 3000 + "1", DEEP),
    ("(" * 201 + "1" + ")" * 201, "syntax error: too many nested parentheses (col 201)"),
    ("exp(1000)", "cannot evaluate 'exp(1000)' (col 1): FloatingPointError: overflow encountered in exp"),
    ("1 / zeros(2)", "cannot evaluate '1 / zeros(2)' (col 1): FloatingPointError: divide by zero encountered in divide"),
    ("log(-x)", "cannot evaluate 'log(-x)' (col 1): FloatingPointError: invalid value encountered in log"),
]


@pytest.mark.parametrize("text, message", OVER_LIMITS)
def test_over_a_limit_is_refused(text, message):
    with pytest.raises(ExpressionError, match=exact(message)):
        evaluate(text, NS)


#: The largest values each bound admits.
AT_LIMITS = [
    ("sum(ones(100000))", 100000.0),
    ("sum(ones((1000, 1)) * ones((1, 100)))", 100000.0),
    ("2**1023 == 2**1023", True),
    ("det(eye(200))", 1.0),
    ("-" * 199 + "1", -1),
    ("exp(-1000)", 0.0),  # underflow to zero is no error
]


@pytest.mark.parametrize("text, value", AT_LIMITS)
def test_at_a_limit_is_accepted(text, value):
    assert evaluate(text, NS) == value


def test_compiled_expression_keeps_numpy_semantics_at_run_time():
    # The Function block evaluates per step; an overflow there is the run's non-finite signal, not a refusal.
    f = compile_expression("exp(x)", ["exp", "x"])
    with np.errstate(all="ignore"):
        assert f({**MATH_NAMESPACE, "x": 1000.0}) == math.inf
