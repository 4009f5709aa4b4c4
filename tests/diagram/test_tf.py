"""runner.diagram.transfer_function.TransferFunction and the parameter helpers computed without python-control,
against python-control: arithmetic, helpers, ctrb/obsv, serialization, imports."""

from __future__ import annotations

import json
import operator
import re
import subprocess
import sys
from pathlib import Path

import control
import numpy as np
import pytest

from runner.simulation import jsonable as _jsonable
from runner.diagram.parameters import PARAMETER_NAMESPACE, evaluate_parameter, resolve_parameters
from runner.diagram.transfer_function import TransferFunction

ROOT = Path(__file__).resolve().parents[2]
FLAGSHIP = ROOT / "diagrams" / "satellite_loopshape.json"


def random_pair(seed):
    """A project TF and the python-control TF with the same random coefficients."""
    rng = np.random.default_rng(seed)
    nd = int(rng.integers(1, 5))
    nn = int(rng.integers(1, nd + 1))
    num = rng.normal(size=nn)
    den = np.concatenate([[rng.uniform(0.5, 2.0) * rng.choice([-1, 1])], rng.normal(size=nd - 1)])
    return TransferFunction(num, den), control.tf(num, den)


def assert_same(G, H):
    """Same SISO coefficients as python-control's ``H``, to 1e-12."""
    assert isinstance(G, TransferFunction)
    for ours, theirs in ((G.num, H.num_array[0, 0]), (G.den, H.den_array[0, 0])):
        assert ours.shape == theirs.shape
        np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-12)


BINARY = [operator.mul, operator.add, operator.sub, operator.truediv]
SCALARS = [3, -0.5, np.float64(2.5), np.int64(-2)]


@pytest.mark.parametrize("seed", range(20))
@pytest.mark.parametrize("op", BINARY, ids=lambda op: op.__name__)
def test_binary_operations_between_transfer_functions(seed, op):
    (G1, H1), (G2, H2) = random_pair(seed), random_pair(100 + seed)
    assert_same(op(G1, G2), op(H1, H2))


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("k", SCALARS, ids=repr)
@pytest.mark.parametrize("op", BINARY, ids=lambda op: op.__name__)
def test_binary_operations_with_scalars_on_either_side(seed, k, op):
    G, H = random_pair(seed)
    assert_same(op(G, k), op(H, k))
    assert_same(op(k, G), op(k, H))


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("power", [-2, -1, 0, 1, 2, 3])
def test_integer_powers_and_negation(seed, power):
    G, H = random_pair(seed)
    assert_same(G**power, H**power)
    assert_same(-G, -H)


@pytest.mark.parametrize("seed", range(5))
def test_evaluation_at_complex_frequencies(seed):
    G, H = random_pair(seed)
    s = 1j * np.logspace(-2, 2, 9) + 0.1
    np.testing.assert_allclose(G(s), H(s), rtol=1e-12)
    assert G(2.0) == pytest.approx(complex(H(2.0)), rel=1e-12)


def test_cancellation_and_zero_numerator_as_python_control():
    G, H = TransferFunction([1, 2], [1, 3]), control.tf([1, 2], [1, 3])
    assert_same(G - G, H - H)  # zero numerator: den becomes [1]
    assert_same(G - 1, H - 1)  # leading numerator coefficient cancels
    assert_same(TransferFunction([0, 0, 2], [0, 1, 4]), control.tf([0, 0, 2], [0, 1, 4]))


def test_integer_coefficients_keep_their_dtype_as_in_python_control():
    G = evaluate_parameter("tf([1], [1, 2, 1]) + 1", {})
    H = control.tf([1], [1, 2, 1]) + 1
    assert G.num.dtype == H.num_array[0, 0].dtype and G.den.dtype == H.den_array[0, 0].dtype
    assert _jsonable(G) == _jsonable(H) == {"num": [1, 2, 2], "den": [1, 2, 1]}


@pytest.mark.parametrize("text, expected", [
    ("tf([1, 0.4], [1, 0])", control.tf([1, 0.4], [1, 0])),
    ("lpf(3)", control.tf([3], [1.0, 3])),
    ("lead(30, 10)", control.tf([10, 10 * 30 / np.sqrt(10)], [1.0, 30 * np.sqrt(10)])),
    ("lag(0.7, 10)", control.tf([1.0, 0.7], [1.0, 0.07])),
    ("0.5*tf([1, 0.4], [1, 0])*lpf(3)", 0.5 * control.tf([1, 0.4], [1, 0]) * control.tf([3], [1.0, 3])),
    ("series(lpf(2), lead(3, 4), 2)", 2 * (control.tf([4, 4 * 3 / 2], [1.0, 3 * 2]) * control.tf([2], [1.0, 2]))),
    ("parallel(lpf(2), 1, lag(1, 2))", control.tf([2], [1.0, 2]) + 1 + control.tf([1.0, 1], [1.0, 0.5])),
    ("(lpf(2) - 1/lpf(3))**2 / -lag(1, 2)",
     (control.tf([2], [1.0, 2]) - 1 / control.tf([3], [1.0, 3]))**2 / -control.tf([1.0, 1], [1.0, 0.5])),
    ("feedback(30*lpf(10)*tf(1, [6, 0, 0.15]))",
     control.feedback(30 * control.tf([10], [1.0, 10]) * control.tf(1, [6, 0, 0.15]))),
    ("ss2tf(tf2ss(2, [1, 3, 5]))", control.ss2tf(control.tf2ss(control.tf([2], [1, 3, 5])))),
])
def test_helpers_give_python_controls_coefficients(text, expected):
    assert_same(evaluate_parameter(text, {}), expected)


def test_num_den_of_the_flagship_controllers_and_their_metadata():
    doc = json.loads(FLAGSHIP.read_text())
    got = resolve_parameters(doc["parameters"])
    expected = {
        "Cin": 30 * control.tf([10], [1.0, 10]),
        "Cout": 0.5 * control.tf([1, 0.4], [1, 0]) * control.tf([3], [1.0, 3]),
        "F": control.tf([0.8], [1.0, 0.8]),
    }
    for name, H in expected.items():
        assert_same(got[name], H)
        np.testing.assert_allclose(evaluate_parameter(f"num({name})", got), H.num_array[0, 0], rtol=1e-12)
        np.testing.assert_allclose(evaluate_parameter(f"den({name})", got), H.den_array[0, 0], rtol=1e-12)
        assert _jsonable(got[name]) == _jsonable(H)


def test_mixing_with_python_control_systems_is_python_controls_result():
    G, H = TransferFunction([1, 2], [1, 3, 5]), control.tf([1, 2], [1, 3, 5])
    S = control.ss([[0, 1], [-2, -1]], [[0], [1]], [[1, 0]], 0)
    for ours, theirs in ((G * S, H * S), (S * G, S * H), (G + S, H + S), (S - G, S - H)):
        if isinstance(theirs, control.TransferFunction):
            assert_same(ours, theirs)  # a SISO transfer function comes back as the project's
        else:
            assert type(ours) is type(theirs)
            np.testing.assert_allclose(ours(1j * np.arange(1, 4)), theirs(1j * np.arange(1, 4)), rtol=1e-12)
    assert_same(G + H, H + H)
    assert_same(G / H, H / H)
    M = np.array([[1.0, 2.0]])
    mimo = M * G
    assert isinstance(mimo, control.TransferFunction) and mimo.ninputs == 2
    np.testing.assert_allclose(mimo(1j), (M * H)(1j))
    assert_same(np.float64(2.0) * G, 2.0 * H)


def test_num_and_den_accept_python_control_systems():
    S = control.ss([[0, 1], [-5, -3]], [[0], [1]], [[2, 0]], 0)
    values = {"S": S, "H": control.tf([1, 2], [1, 3])}
    np.testing.assert_array_equal(evaluate_parameter("num(S)", values), control.tf(S).num_array[0, 0])
    np.testing.assert_array_equal(evaluate_parameter("den(S)", values), control.tf(S).den_array[0, 0])
    np.testing.assert_array_equal(evaluate_parameter("den(H)", values), [1.0, 3.0])


def test_to_control_and_back():
    G = TransferFunction([2.0, 1.0], [1.0, 3.0, 2.0])
    H = G.to_control()
    assert isinstance(H, control.TransferFunction)
    assert_same(G, H)
    assert_same(TransferFunction.from_control(H), H)
    D = control.tf([1], [1, 0.5], 0.1)
    assert TransferFunction.from_control(D) is D  # discrete time stays python-control's


@pytest.mark.parametrize("make, error, message", [
    (lambda: TransferFunction([1], [0, 0]), ValueError, "Input 1, output 1 has a zero denominator."),
    (lambda: TransferFunction([1], [1, 1]) ** 2.0, ValueError, "Exponent must be an integer"),
    (lambda: TransferFunction([1], [1, 1]) / 0, ValueError, "Input 1, output 1 has a zero denominator."),
    (lambda: TransferFunction([1j], [1, 1]), TypeError,
     "the numerator must be a real coefficient vector, got complex128 of shape (1,)"),
])
def test_errors(make, error, message):
    with pytest.raises(error, match="^" + re.escape(message) + "$"):
        make()


@pytest.mark.parametrize("seed", range(4))
def test_ctrb_obsv_equal_python_controls(seed):
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 5)), int(rng.integers(1, 3))
    A, B, C = rng.normal(size=(n, n)), rng.normal(size=(n, m)), rng.normal(size=(m, n))
    values = {"A": A, "B": B, "C": C, "b": B[:, 0], "c": C[0]}
    for text, expected in (("ctrb(A, B)", control.ctrb(A, B)), ("obsv(A, C)", control.obsv(A, C)),
                           ("ctrb(A, b)", control.ctrb(A, B[:, 0])), ("obsv(A, c)", control.obsv(A, C[0]))):
        got = evaluate_parameter(text, values)
        assert got.shape == expected.shape
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("fn", ["ctrb", "obsv"])
def test_ctrb_obsv_dimension_errors_are_python_controls(fn):
    A, X = np.ones((2, 3)), np.ones((2, 1))
    with pytest.raises(ValueError) as expected:
        getattr(control, fn)(A, X)
    with pytest.raises(type(expected.value), match="^" + re.escape(str(expected.value)) + "$"):
        PARAMETER_NAMESPACE[fn](A, X)


def test_flagship_parameters_do_not_import_control_or_scipy_signal():
    code = ("import json, sys; from runner.diagram.parameters import resolve_parameters; "
            f"v = resolve_parameters(json.load(open({str(FLAGSHIP)!r}))['parameters']); "
            "from runner.diagram.load import load; load(" + repr(str(FLAGSHIP)) + "); "
            "print(sorted(m for m in ('control', 'scipy.signal') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"
