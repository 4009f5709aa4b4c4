"""Diagram parameters: control-design helpers, dependency order, cycles, error messages."""

import math
import re
import subprocess
import sys
import warnings

import control
import numpy as np
import pytest

from blocks.expression import MATH_NAMESPACE, ExpressionError
from runner.diagram.parameters import PARAMETER_NAMESPACE, ParameterError, evaluate_parameter, resolve_parameters

# Satellite (Beard & McLain, design study C) in state form x = (theta, phi, thetadot, phidot).
Js, Jp, k, b = 5.0, 1.0, 0.15, 0.05
A_SAT = np.array(
    [
        [0, 0, 1, 0],
        [0, 0, 0, 1],
        [-k / Js, k / Js, -b / Js, b / Js],
        [k / Jp, -k / Jp, b / Jp, -b / Jp],
    ]
)
B_SAT = np.array([[0], [0], [1 / Js], [0]])
POLES = np.array([-1 + 1j, -1 - 1j, -2 + 2j, -2 - 2j])
SAT_PARAMS = {
    "Js": Js, "Jp": Jp, "k": k, "b": b,
    "A": "[[0, 0, 1, 0], [0, 0, 0, 1], [-k/Js, k/Js, -b/Js, b/Js], [k/Jp, -k/Jp, b/Jp, -b/Jp]]",
    "B": "[[0], [0], [1/Js], [0]]",
    "poles": "[-1+1j, -1-1j, -2+2j, -2-2j]",
}


def exact(message: str) -> str:
    return "^" + re.escape(message) + "$"


def same_tf(G, H, w=np.logspace(-2, 3, 25)):
    np.testing.assert_allclose(G(1j * w), H(1j * w), rtol=1e-10)


def eig_sorted(M):
    v = np.linalg.eigvals(M)
    return v[np.lexsort((v.imag, v.real))]


@pytest.mark.parametrize("fn", ["place", "acker"])
def test_state_feedback_gain(fn):
    K = resolve_parameters({**SAT_PARAMS, "K": f"{fn}(A, B, poles)"})["K"]
    expected = np.atleast_2d(getattr(control, fn)(A_SAT, B_SAT, POLES))
    assert K.shape == (1, 4)
    np.testing.assert_allclose(K, expected, rtol=1e-9)
    np.testing.assert_allclose(eig_sorted(A_SAT - B_SAT @ K), eig_sorted(np.diag(POLES)), atol=1e-8)


def test_ctrb_obsv_rank_and_lqr():
    C = np.array([[1.0, 0, 0, 0]])
    Q, R = np.diag([1.0, 2.0, 0.1, 0.1]), 0.5
    got = resolve_parameters({
        **SAT_PARAMS,
        "C": "[[1, 0, 0, 0]]",
        "Cc": "ctrb(A, B)", "Ob": "obsv(A, C)", "rc": "rank(Cc)",
        "K": "lqr(A, B, diag([1, 2, 0.1, 0.1]), 0.5)",
    })
    np.testing.assert_allclose(got["Cc"], np.hstack([np.linalg.matrix_power(A_SAT, i) @ B_SAT for i in range(4)]))
    np.testing.assert_allclose(got["Ob"], np.vstack([C @ np.linalg.matrix_power(A_SAT, i) for i in range(4)]))
    assert got["rc"] == 4
    np.testing.assert_allclose(got["K"], control.lqr(A_SAT, B_SAT, Q, R)[0], rtol=1e-9)


LOOPSHAPING = [
    ("lead(30, 10)", control.tf([10, 10 * 30 / np.sqrt(10)], [1, 30 * np.sqrt(10)])),
    ("lag(0.7, 10)", control.tf([1, 0.7], [1, 0.07])),
    ("lpf(50)", control.tf([50], [1, 50])),
    ("30*lpf(10)", control.tf([300], [1, 10])),
    ("lpf(50)*lpf(150) + 1", control.tf([50 * 150], [1, 200, 7500]) + 1),
    ("tf([1], [1, 2, 1])", control.tf([1], [1, 2, 1])),
    ("feedback(tf(4, [1, 1, 0]))", control.tf([4], [1, 1, 4])),
    ("series(lpf(2), lpf(3))", control.tf([6], [1, 5, 6])),
    ("parallel(lpf(2), 1)", control.tf([1, 4], [1, 2])),
    ("ss2tf(tf2ss(2, [1, 3, 5]))", control.tf([2], [1, 3, 5])),
    ("ss2tf(ss([[0, 1], [-5, -3]], [[0], [1]], [[2, 0]], 0))", control.tf([2], [1, 3, 5])),
]


@pytest.mark.parametrize("text, expected", LOOPSHAPING)
def test_transfer_functions(text, expected):
    same_tf(evaluate_parameter(text, {}), expected)


def test_num_den_of_a_loopshaped_controller():
    got = resolve_parameters({"C": "30*lpf(10)", "Cn": "num(C)", "Cd": "den(C)", "g": "num(5)", "h": "den(5)"})
    np.testing.assert_allclose(got["Cn"], [300.0])
    np.testing.assert_allclose(got["Cd"], [1.0, 10.0])
    np.testing.assert_allclose(got["g"], [5.0])
    np.testing.assert_allclose(got["h"], [1.0])
    with pytest.raises(ParameterError, match=exact("parameter 'n': cannot evaluate 'num(A)' (col 1): "
                                                   "TypeError: num() needs a transfer function, got tuple")):
        resolve_parameters({"A": "tf2ss(1, [1, 1])", "n": "num(A)"})


def test_tf2ss_returns_a_realization_tuple():
    A, B, C, D = evaluate_parameter("tf2ss([1, 2], [1, 3, 5])", {})
    same_tf(control.ss2tf(A, B, C, D), control.tf([1, 2], [1, 3, 5]))
    A2, _, _, _ = evaluate_parameter("tf2ss(tf([1, 2], [1, 3, 5]))", {})
    np.testing.assert_allclose(A2, A)


def test_analysis_helpers():
    L = control.tf([10], [1, 3, 2, 0])  # type-1 loop
    G = control.tf([2, 1], [1, 3, 2])
    got = resolve_parameters({
        "L": "tf(10, [1, 3, 2, 0])", "G": "tf([2, 1], [1, 3, 2])",
        "m": "margin(L)", "pm": "margin(L)[1]", "bw": "bandwidth(G)", "dc": "dcgain(G)",
        "p": "pole(G)", "z": "zero(G)",
    })
    gm, pm, wcg, wcp = control.margin(L)
    np.testing.assert_allclose(got["m"], (gm, pm, wcg, wcp), rtol=1e-9)
    assert got["pm"] == pytest.approx(pm)
    assert got["bw"] == pytest.approx(control.bandwidth(G))
    assert got["dc"] == pytest.approx(0.5)
    np.testing.assert_allclose(np.sort(got["p"].real), [-2.0, -1.0])
    np.testing.assert_allclose(got["z"].real, [-0.5])


def test_polynomial_and_rise_time_helpers():
    got = resolve_parameters({"tr": 0.8, "wn": "wn_from_tr(tr)", "zeta": 0.707,
                              "ch": "poly([-1, -2])", "r": "roots([1, 3, 2])",
                              "des": "roots([1, 2*zeta*wn, wn**2])"})
    assert got["wn"] == pytest.approx(2.2 / 0.8)
    np.testing.assert_allclose(got["ch"], [1, 3, 2])
    np.testing.assert_allclose(np.sort(got["r"]), [-2, -1])
    wn = 2.2 / 0.8
    np.testing.assert_allclose(np.sort_complex(got["des"]),
                               np.sort_complex(np.roots([1, 2 * 0.707 * wn, wn**2])))


def test_dependency_order_is_free():
    got = resolve_parameters({"kp": "wn**2*(Js + Jp)", "wn": "2.2/tr", "tr": 1.0, "Js": 5, "Jp": 1})
    assert list(got) == ["kp", "wn", "tr", "Js", "Jp"]
    assert got["kp"] == pytest.approx((2.2 / 1.0) ** 2 * 6)


def test_json_values_pass_through_and_lists_become_arrays():
    got = resolve_parameters({"n": 3, "f": 0.5, "on": True, "v": [1, 2, 3], "M": [[1, 0], [0, 1]],
                              "p": ["-wn", "-2*wn"], "c": ["-1+1j", "-1-1j"], "wn": 2})
    assert got["n"] == 3 and got["f"] == 0.5 and got["on"] is True
    assert got["v"].dtype == float and got["v"].tolist() == [1.0, 2.0, 3.0]
    np.testing.assert_array_equal(got["M"], np.eye(2))
    np.testing.assert_allclose(got["p"], [-2.0, -4.0])
    np.testing.assert_allclose(got["c"], [-1 + 1j, -1 - 1j])


def test_parameters_shadow_namespace_names():
    assert resolve_parameters({"e": 0.25, "y": "2*e"})["y"] == 0.5


@pytest.mark.parametrize(
    "params, name, message",
    [
        ({"a": "b + 1", "b": "2*a"}, "a", "parameter cycle: a -> b -> a"),
        ({"a": "a + 1"}, "a", "parameter cycle: a -> a"),
        ({"x": 1, "a": "b", "b": "c", "c": "b"}, "b", "parameter cycle: b -> c -> b"),
        ({"Js": 5, "kp": "2*Jss"}, "kp", "parameter 'kp': unknown name 'Jss' (did you mean 'Js' or 'ss'?)"),
        ({"kp": "2*(1 +"}, "kp", "parameter 'kp': syntax error: '(' was never closed (col 3)"),
        ({"kp": "os.system(1)"}, "kp", "parameter 'kp': attribute access is not allowed: 'os.system' (col 1)"),
        ({"kp": None}, "kp",
         "parameter 'kp': expected a number, a list of numbers or an expression string, got NoneType"),
        ({"M": [[1, 2], [3]]}, "M", "parameter 'M': a list must be a rectangular array of numbers"),
        ({"my-k": 1}, "my-k", "parameter name 'my-k' is not a valid identifier"),
        ({"K": "place([[0, 1], [0, 0]], [[0], [1]], [-1, -1, -1])"}, "K", None),
    ],
)
def test_parameter_errors(params, name, message):
    with pytest.raises(ParameterError) as info:
        resolve_parameters(params)
    assert info.value.name == name
    if message is None:
        assert str(info.value).startswith("parameter 'K': cannot evaluate 'place(")
    else:
        assert str(info.value) == message
    assert isinstance(info.value, ValueError)


def test_evaluate_parameter_uses_resolved_values():
    values = resolve_parameters({"wn": 2.0, "zeta": 0.5})
    assert evaluate_parameter("2*zeta*wn", values) == pytest.approx(2.0)
    np.testing.assert_allclose(evaluate_parameter(["wn", 1], values), [2.0, 1.0])
    assert evaluate_parameter(3.5, values) == 3.5
    with pytest.raises(ExpressionError, match=exact("unknown name 'zetaa' (did you mean 'zeta'?)")):
        evaluate_parameter("zetaa", values)


def test_namespace_is_math_plus_control_helpers():
    assert MATH_NAMESPACE.items() <= PARAMETER_NAMESPACE.items()
    helpers = {"place", "acker", "ctrb", "obsv", "rank", "tf", "ss", "tf2ss", "ss2tf", "series", "parallel",
               "feedback", "dcgain", "pole", "zero", "margin", "bandwidth", "lqr", "lead", "lag", "lpf",
               "num", "den", "wn_from_tr", "roots", "poly"}
    assert set(PARAMETER_NAMESPACE) - set(MATH_NAMESPACE) == helpers


def test_importing_the_namespace_does_not_import_control():
    code = ("import sys, runner.diagram.parameters as m; m.resolve_parameters({'a': '2*sqrt(b)', 'b': 4}); "
            "print('control' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("params, name, message", [
    ({"a": "ctrb(eye(100), ones((100, 20)))"}, "a",
     "parameter 'a': cannot evaluate 'ctrb(eye(100), ones((100, 20)))' (col 1): an array of 200000 elements is over "
     "the limit of 100000 per value"),
    ({"a": "obsv(eye(100), ones((20, 100)))"}, "a",
     "parameter 'a': cannot evaluate 'obsv(eye(100), ones((20, 100)))' (col 1): an array of 200000 elements is over "
     "the limit of 100000 per value"),
    ({"a": "roots(ones(202))"}, "a",
     "parameter 'a': cannot evaluate 'roots(ones(202))' (col 1): a matrix or polynomial of shape (202,) is over the "
     "limit of 200 rows, columns or coefficients"),
    ({"a": "lqr(eye(201), eye(201), eye(201), eye(201))"}, "a",
     "parameter 'a': cannot evaluate 'lqr(eye(201), eye(201), eye(201), eye(201))' (col 1): a matrix or polynomial "
     "of shape (201, 201) is over the limit of 200 rows, columns or coefficients"),
    # A product of transfer functions grows the degree: each product is bounded.
    ({"G": "lpf(1)**201"}, "G",
     "parameter 'G': cannot evaluate 'lpf(1)**201' (col 1): a matrix or polynomial of shape (201,) is over the limit "
     "of 200 rows, columns or coefficients"),
    ({"a": 2**1025}, "a", "parameter 'a': an integer of 1026 bits is over the limit of 1024 bits"),
    ({"a": "ones((11, 10)) + lead(1, 10)"}, "a",
     "parameter 'a': cannot evaluate 'ones((11, 10)) + lead(1, 10)' (col 1): a transfer function matrix of 110 "
     "entries is over the limit of 100"),
    # A matrix of transfer functions would cost a Python call per element in every later operation.
    ({"a": "where(eye(2) > 0, lead(1, 10), 0)"}, "a",
     "parameter 'a': cannot evaluate 'where(eye(2) > 0, lead(1, 10), 0)' (col 1): an array of objects is not a "
     "number array"),
    ({"a": [[0.0] * 1000] * 101}, "a", "parameter 'a': a value of more than 100000 elements is over the limit per value"),
    ({f"p{i}": i for i in range(1001)}, "", "1001 parameters are over the limit of 1000 per diagram"),
])
def test_parameter_limits(params, name, message):
    with pytest.raises(ParameterError, match=exact(message)) as info:
        resolve_parameters(params)
    assert info.value.name == name


def test_parameter_limits_admit_their_bounds():
    chain = {"p0": 1.0, **{f"p{i}": f"p{i - 1} + 1" for i in range(1, 1000)}}
    assert resolve_parameters(chain)["p999"] == 1000.0
    G = resolve_parameters({"G": "lpf(1)**199"})["G"]  # 200 coefficients: (s + 1)**199
    np.testing.assert_allclose(G.den, [float(math.comb(199, k)) for k in range(200)], rtol=1e-12)


def test_design_helpers_print_no_warning_and_keep_their_answers():
    # python-control divides by zero on the way to an infinite gain margin: inside a helper that
    # is neither an error nor a printed warning, and the answer is python-control's.
    L = control.tf([1], [1, 1, 0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        expected = control.margin(L)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = resolve_parameters({"m": "margin(tf([1], [1, 1, 0]))"})["m"]
    np.testing.assert_allclose(got, expected)
