"""Discretization of continuous-time linear systems at a block's sample period.

The book implements every controller digitally: a continuous design ``G(s)`` is
turned into a difference equation at the sample period ``Ts`` (Tustin for the
dirty derivative and the integrator). This module does that once, when a block
is built, for the linear blocks in :mod:`blocks.dynamics`, and steps the result
on batched signals.

Methods (names and formulas as in :func:`scipy.signal.cont2discrete`; the work
is done here with numpy, and :func:`scipy.linalg.expm` for ``zoh``, because
importing :mod:`scipy.signal` costs about a second at every ``runner run``):

``tustin``
    Bilinear transform ``s = 2/Ts (z-1)/(z+1)`` (the book's choice).
``zoh``
    Exact for inputs held constant over each sample period.
``backward_diff``
    ``s = (z-1)/(Ts z)``.
``forward_diff``
    ``s = (z-1)/Ts`` (forward Euler); a strictly proper system stays strictly
    proper, so the block breaks algebraic loops.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from blocks.base import BlockError

METHODS = ("tustin", "zoh", "backward_diff", "forward_diff")

#: Weight ``alpha`` of the generalized bilinear transform behind each method
#: other than ``zoh`` (scipy's ``gbt``).
_GBT_ALPHA = {"tustin": 0.5, "forward_diff": 0.0, "backward_diff": 1.0}


@dataclass(frozen=True)
class DiscreteSS:
    """A discrete state-space system ``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]``.

    Signals carry any number of leading dimensions (batch, channel): ``x`` has
    shape ``(..., n)``, ``u`` ``(..., m)``, ``y`` ``(..., p)``.

    Attributes
    ----------
    A, B, C, D : ndarray
        Discrete matrices, shapes ``(n, n)``, ``(n, m)``, ``(p, n)``, ``(p, m)``.
    E : ndarray
        ``(n, n)`` map from a continuous state to the discrete state with the
        same zero-input response (identity for ``zoh``, ``I - alpha Ts A_c``
        for the bilinear family, whose realization scales the state).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    E: np.ndarray

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def feedthrough(self) -> bool:
        """Whether the output at step k depends on the input at step k."""
        return self._feedthrough

    def __post_init__(self) -> None:
        # Read on every output call: decide once.
        object.__setattr__(self, "_feedthrough", bool(np.any(self.D != 0)))

    def output(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        y = x @ self.C.T
        # Without feedthrough ``u`` may be a signal not computed yet this step.
        if self.feedthrough:
            y = y + u @ self.D.T
        return y

    def next_state(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return x @ self.A.T + u @ self.B.T

    def emit(self, g, x: list[str], u: list[str], y: list[str]) -> None:
        """Compiled-step lines: ``y = C x + D u`` (output), ``x = A x + B u`` (update)."""
        for yi, c, d in zip(y, self.C, self.D):
            g.output(f"{yi} = ({g.dot(c, x)}) + ({g.dot(d, u)})" if self.feedthrough else f"{yi} = {g.dot(c, x)}")
        new = [g.temp() for _ in x]
        for ni, a, b in zip(new, self.A, self.B):
            g.update(f"{ni} = ({g.dot(a, x)}) + ({g.dot(b, u)})")
        for xi, ni in zip(x, new):
            g.update(f"{xi} = {ni}")

    def state_from_continuous(self, x0: np.ndarray) -> np.ndarray:
        """Discrete state whose zero-input output sequence starts at ``C_c x0``."""
        return x0 @ self.E.T

    def steady_state(self) -> tuple[np.ndarray, np.ndarray]:
        """State per unit constant input, ``(I - A)^-1 B``, and the DC gain.

        Raises ``numpy.linalg.LinAlgError`` when the system has a pole at
        ``z = 1`` (no steady state for a constant input).
        """
        x = np.linalg.solve(np.eye(self.n_states) - self.A, self.B)
        return x, self.C @ x + self.D


def shape_text(M: np.ndarray) -> str:
    """``"3x2"`` for a 3 x 2 matrix, for error messages."""
    return "x".join(map(str, M.shape))


def check_state_matrices(p: dict, names: tuple[str, ...] = ("A", "B", "C")) -> tuple[int, int, int]:
    """Check ``x' = A x + B u``, ``y = C x`` matrices in parameters ``p``; return ``(n, m, q)``.

    Every matrix in ``names`` must be finite; ``A`` square and nonempty, ``B``
    with n rows, ``C`` with n columns. Raises BlockError naming the parameter.
    """
    for name in names:
        if not np.all(np.isfinite(p[name])):
            raise BlockError(f"parameter '{name}' must be finite", param=name)
    A, B, C = p["A"], p["B"], p["C"]
    n = A.shape[0]
    if A.shape[0] != A.shape[1] or A.size == 0:
        raise BlockError(f"parameter 'A' must be a nonempty square matrix, got {shape_text(A)}", param="A")
    if B.shape[0] != n:
        hint = " (write a column as [[b1], [b2], ...])" if B.shape == (1, n) else ""
        raise BlockError(f"parameter 'B' must have {n} rows (A is {n}x{n}), got {B.shape[0]}{hint}", param="B")
    if C.shape[1] != n:
        raise BlockError(f"parameter 'C' must have {n} columns (A is {n}x{n}), got {C.shape[1]}", param="C")
    return n, B.shape[1], C.shape[0]


def discretize(A, B, C, D, Ts: float, method: str) -> DiscreteSS:
    """Discretize ``x' = A x + B u``, ``y = C x + D u`` at period ``Ts`` with ``method``.

    ``zoh``: ``[[Ad, Bd], [0, I]] = expm([[A, B], [0, 0]] Ts)``, ``Cd = C``, ``Dd = D``.
    The generalized bilinear transform with weight ``alpha`` (0 forward, 1/2
    Tustin, 1 backward difference), with ``M = I - alpha Ts A``:
    ``Ad = M^-1 (I + (1 - alpha) Ts A)``, ``Bd = M^-1 Ts B``, ``Cd = C M^-1``,
    ``Dd = D + alpha C Bd``.
    """
    A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C, D))
    n = A.shape[0]
    if method == "zoh":
        from scipy.linalg import expm

        m = B.shape[1]
        em = np.vstack((np.hstack((A, B)), np.zeros((m, n + m))))
        ms = expm(Ts * em)[:n, :]
        return DiscreteSS(ms[:, :n], ms[:, n:], C, D, np.eye(n))
    try:
        alpha = _GBT_ALPHA[method]
    except KeyError:
        raise ValueError(f"Unknown transformation method '{method}'") from None
    E = np.eye(n) - alpha * Ts * A
    Ad = np.linalg.solve(E, np.eye(n) + (1.0 - alpha) * Ts * A)
    Bd = np.linalg.solve(E, Ts * B)
    Cd = np.linalg.solve(E.T, C.T).T
    Dd = D + alpha * np.dot(C, Bd)
    return DiscreteSS(Ad, Bd, Cd, Dd, E)


def tf_realization(num: np.ndarray, den: np.ndarray):
    """A state-space realization ``(A, B, C, D)`` of the proper SISO ``num(s)/den(s)``.

    ``num`` and ``den`` are in descending powers of ``s`` without leading zeros;
    a constant ``den`` gives a static gain with no state. The realization is
    :func:`scipy.signal.tf2ss`'s controllable canonical form: with ``den``
    scaled monic to ``[1, a1, ..., an]`` and ``num`` to ``[b0, ..., bn]``
    (padded with leading zeros), ``A = [[-a1 ... -an], [I 0]]``,
    ``B = e1``, ``C = [b1 - b0 a1, ..., bn - b0 an]``, ``D = b0``.
    """
    if len(den) == 1:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[num[0] / den[0]]])
    num = np.asarray(num) / den[0]
    den = np.asarray(den) / den[0]
    # Like scipy.signal.normalize: numerator coefficients at round-off level
    # ahead of the first significant one are dropped (keeping at least one).
    significant = np.flatnonzero(np.abs(num) > 1e-14)
    lead = significant[0] if significant.size else len(num)
    if lead:
        warnings.warn("Badly conditioned filter coefficients (numerator): the results may be meaningless",
                      stacklevel=2)
        num = num[min(lead, len(num) - 1):]
    K = len(den)
    b = np.hstack((np.zeros(K - len(num), dtype=num.dtype), num))[None, :]
    A = np.r_[-np.array([den[1:]]), np.eye(K - 2, K - 1)]
    B = np.eye(K - 1, 1)
    C = b[:, 1:] - np.outer(b[:, 0], den[1:])
    D = b[:, :1]
    return A, B, C, D
