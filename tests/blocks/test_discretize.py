"""blocks.discretize against scipy.signal: tf2ss realization and cont2discrete, every method."""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest
from scipy.signal import cont2discrete, tf2ss

from blocks.discretize import METHODS, discretize, tf_realization

#: scipy.signal.cont2discrete's name and gbt weight of each method.
SCIPY = {"tustin": ("bilinear", 0.5), "zoh": ("zoh", None), "backward_diff": ("backward_diff", 1.0),
         "forward_diff": ("euler", 0.0)}

SYSTEMS = [
    ([1.0], [1.0, 1.0]),                        # first-order low-pass
    ([300.0], [1.0, 10.0]),                     # the flagship's inner loop 30*lpf(10)
    ([1.5, 0.6], [1.0, 3.0, 0.0]),              # PI x low-pass: a pole at s = 0
    ([2.0, 1.0], [4.0, 2.0, 1.0]),              # non-monic denominator
    ([1.0, 0.0], [0.05, 1.0]),                  # dirty derivative: biproper
    ([3.0, -2.0, 5.0], [2.0, 3.0, 1.0]),        # biproper, second order
    ([1.0], [1.0, 0.0, 0.0]),                   # double integrator
    ([0.7, 0.2, 1.3, 4.0], [1.0, 2.5, 3.1, 1.7, 0.4]),  # fourth order
    ([5.0], [2.0]),                             # static gain
]


@pytest.mark.parametrize("num, den", SYSTEMS)
def test_realization_is_scipys_controllable_canonical_form(num, den):
    mine = tf_realization(np.array(num), np.array(den))
    if len(den) == 1:
        assert [M.shape for M in mine] == [(0, 0), (0, 1), (1, 0), (1, 1)]
        assert mine[3][0, 0] == pytest.approx(num[0] / den[0], rel=1e-12)
        return
    for M, S in zip(mine, tf2ss(num, den)):
        assert M.shape == S.shape
        np.testing.assert_allclose(M, S, rtol=1e-12, atol=1e-12)


def test_round_off_leading_numerator_is_dropped_with_scipys_warning():
    num, den = np.array([1e-16, 2.0, 1.0]), np.array([1.0, 3.0, 2.0])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mine = tf_realization(num, den)
        theirs = tf2ss(num, den)
    messages = [str(w.message) for w in caught]
    assert messages[0] == messages[1] == ("Badly conditioned filter coefficients (numerator): "
                                          "the results may be meaningless")
    for M, S in zip(mine, theirs):
        np.testing.assert_allclose(M, S, rtol=1e-12, atol=1e-12)


def random_ss(seed):
    rng = np.random.default_rng(seed)
    n, m, p = (int(v) for v in rng.integers(1, 5, size=3))
    return rng.normal(size=(n, n)), rng.normal(size=(n, m)), rng.normal(size=(p, n)), rng.normal(size=(p, m))


CASES = [tf2ss(num, den) for num, den in SYSTEMS if len(den) > 1] + [random_ss(seed) for seed in range(6)]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("Ts", [0.01, 0.3])
@pytest.mark.parametrize("case", range(len(CASES)))
def test_discretization_equals_scipy_cont2discrete(method, Ts, case):
    A, B, C, D = CASES[case]
    name, alpha = SCIPY[method]
    sys = discretize(A, B, C, D, Ts, method)
    expected = cont2discrete((A, B, C, D), Ts, method=name)[:4]
    for M, S in zip((sys.A, sys.B, sys.C, sys.D), expected):
        assert M.shape == S.shape
        np.testing.assert_allclose(M, S, rtol=1e-12, atol=1e-12)
    n = A.shape[0]
    np.testing.assert_allclose(sys.E, np.eye(n) if alpha is None else np.eye(n) - alpha * Ts * A, rtol=1e-12)


@pytest.mark.parametrize("method", METHODS)
def test_static_gain_discretizes_to_itself(method):
    sys = discretize(*tf_realization(np.array([5.0]), np.array([2.0])), 0.01, method)
    assert sys.n_states == 0 and sys.feedthrough
    np.testing.assert_allclose(sys.output(np.zeros((3, 0)), np.ones((3, 1))), np.full((3, 1), 2.5))


def test_unknown_method_is_refused():
    with pytest.raises(ValueError, match="^Unknown transformation method 'foh'$"):
        discretize([[0.0]], [[1.0]], [[1.0]], [[0.0]], 0.01, "foh")


def test_discretizing_does_not_import_scipy_signal():
    code = ("import sys, numpy as np; from blocks.discretize import discretize, tf_realization; "
            "[discretize(*tf_realization(np.array([1.0, 2.0]), np.array([1.0, 3.0, 2.0])), 0.01, m) "
            "for m in ('tustin', 'zoh', 'backward_diff', 'forward_diff')]; print('scipy.signal' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
