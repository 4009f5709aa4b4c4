"""Disturbance against closed forms; Noise statistics and reproducibility for a seed."""

from __future__ import annotations

import math
import re
from fractions import Fraction

import numpy as np
import pytest

from blocks.base import BlockError
from blocks.disturbances import Disturbance, Noise
from tests.blockharness import prepare, simulate

BATCH = 3


@pytest.mark.parametrize(
    "params, width",
    [
        ({"shape": "constant", "amplitude": 0.5}, 1),
        ({"shape": "constant", "amplitude": [1.0, -2.0]}, 2),
        ({"shape": "step", "amplitude": 1.0, "t_start": 0.35}, 2),
        ({"shape": "step", "amplitude": [0.1, 0.2, 0.3], "t_start": 0.7}, 3),
        ({"shape": "sine", "amplitude": 2.0, "omega": 5.0, "t_start": 0.5}, 1),
        ({"shape": "sine", "amplitude": [1.0, 3.0], "omega": 0.7}, 2),
    ],
)
def test_disturbance_adds_closed_form(params, width):
    Ts, n = 0.01, 300
    t_start = params.get("t_start", 0.0)

    def u_of(k, t):
        """A different input per batch row."""
        return np.array([[np.cos(t)], [2.0 + t], [-1.0]]) * np.ones(width)

    blk = Disturbance("d", params, Ts)
    prepare(blk, {"in": width}, BATCH)
    (y,) = simulate(blk, lambda k, t: [u_of(k, t)], n, batch=BATCH)
    k = np.arange(n)
    t = k * Ts
    # The start index in exact arithmetic: the first k with k*Ts >= t_start.
    started = k >= math.ceil(Fraction(str(t_start)) / Fraction(str(Ts)))
    a = np.asarray(params["amplitude"], float)
    d = {
        "constant": np.ones_like(t),
        "step": started.astype(float),
        "sine": np.where(started, np.sin(params.get("omega", 1.0) * (t - t_start)), 0.0),
    }[params["shape"]][:, None, None] * a
    expected = np.stack([u_of(kk, tt) for kk, tt in zip(k, t)]) + d
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-12)


def test_disturbance_feedthrough_and_default_is_unit_step():
    blk = Disturbance("d", {}, 0.1)
    assert blk.feedthrough == {("in", "out")}
    prepare(blk, {"in": 1}, 1)
    (y,) = simulate(blk, lambda k, t: [0.0], 3)
    np.testing.assert_array_equal(y[:, 0, 0], [1.0, 1.0, 1.0])


def test_disturbance_errors():
    with pytest.raises(BlockError, match=re.escape("input 'in' has width 3 but 'amplitude' has length 2")) as err:
        prepare(Disturbance("d", {"amplitude": [1.0, 2.0]}, 0.1), {"in": 3})
    assert err.value.port == "in"
    with pytest.raises(BlockError, match=re.escape(
            "parameter 'shape' must be one of 'constant', 'step', 'sine', got 'ramp'")):
        Disturbance("d", {"shape": "ramp"}, 0.1)


def noise_run(params, n, batch, seed):
    blk = Noise("n", params, 0.01)
    prepare(blk, {}, batch, seed=seed)
    return simulate(blk, lambda k, t: [], n, batch=batch)[0]


@pytest.mark.parametrize(
    "params, width",
    [
        ({"std": 0.5}, 1),
        ({"std": [0.001, 2.0], "mean": [1.0, -1.0]}, 2),
        ({"std": 3.0, "mean": 0.25, "width": 3}, 3),
    ],
)
def test_noise_statistics(params, width):
    n = 100_000
    y = noise_run(params, n, 1, seed=4).reshape(n, width)
    std = np.broadcast_to(np.asarray(params["std"], float), (width,))
    mean = np.broadcast_to(np.asarray(params.get("mean", 0.0), float), (width,))
    # Five standard errors: a false failure has probability ~1e-6 (and the seed is fixed).
    np.testing.assert_array_less(np.abs(y.mean(axis=0) - mean), 5 * std / math.sqrt(n))
    np.testing.assert_array_less(np.abs(y.std(axis=0) / std - 1), 5 * math.sqrt(1 / (2 * n)))
    # White: neighbouring samples are uncorrelated.
    z = (y - mean) / std
    lag1 = (z[1:] * z[:-1]).mean(axis=0)
    np.testing.assert_array_less(np.abs(lag1), 5 / math.sqrt(n))


def test_noise_batch_rows_are_independent_draws():
    n = 100_000
    y = noise_run({"std": 1.0}, n, BATCH, seed=5)[:, :, 0]
    assert y.shape == (n, BATCH)
    corr = np.corrcoef(y.T)
    off_diagonal = corr[~np.eye(BATCH, dtype=bool)]
    np.testing.assert_array_less(np.abs(off_diagonal), 5 / math.sqrt(n))


def test_noise_same_seed_same_sequence():
    a = noise_run({"std": [1.0, 2.0]}, 500, BATCH, seed=11)
    b = noise_run({"std": [1.0, 2.0]}, 500, BATCH, seed=11)
    c = noise_run({"std": [1.0, 2.0]}, 500, BATCH, seed=12)
    np.testing.assert_array_equal(a, b)
    assert not np.any(a == c)


def test_noise_draws_from_the_given_rng():
    n, width = 200, 2
    y = noise_run({"std": [0.5, 2.0], "mean": [1.0, 0.0]}, n, BATCH, seed=3)
    z = np.random.default_rng(3).standard_normal((n, BATCH, width))
    np.testing.assert_allclose(y, np.array([1.0, 0.0]) + np.array([0.5, 2.0]) * z, rtol=1e-15)


@pytest.mark.parametrize(
    "params, message",
    [
        ({"std": -1.0}, "parameter 'std' must be >= 0"),
        ({"std": [1.0, 2.0], "width": 3}, "parameter 'width' is 3 but 'std'/'mean' have length 2"),
        ({"width": 0}, "parameter 'width' must be at least 1, got 0"),
        ({"std": [1.0, 2.0], "mean": [0.0, 0.0, 0.0]}, "parameter 'mean' has length 3 but 'std' has length 2"),
    ],
)
def test_noise_bad_params(params, message):
    with pytest.raises(BlockError, match=re.escape(message)):
        Noise("n", params, 0.01)
