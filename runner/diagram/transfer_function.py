"""SISO transfer functions for diagram parameters, without python-control.

Loopshaping parameters (``"C": "30*lead(30, 10)*lpf(50)"``) only need
polynomial products and sums, and importing python-control for them costs
about a second at every ``runner run``. :class:`TransferFunction` does that
arithmetic with :func:`numpy.polymul` / :func:`numpy.polyadd`, step for step as
python-control 0.10 does it for a SISO continuous-time system (same operand
order, same leading-zero truncation, same coefficient dtype), so its
coefficients are the ones a ``control.TransferFunction`` would hold, bit for
bit. The helpers that need python-control convert with :meth:`to_control` and
take results back with :meth:`from_control`.

An operation with anything but a real scalar or another
:class:`TransferFunction` (a state-space system, an array, a complex number)
is handed to python-control, so it behaves, and fails, exactly as it would
there. One exception: ``H / G`` with ``H`` a python-control transfer function
(MIMO or discrete time: the helpers return SISO continuous ones as this class)
raises TypeError, because python-control's division tries to convert ``G``
instead of deferring to it.
"""

from __future__ import annotations

import operator
import sys

import numpy as np
from numpy import polyadd, polymul

from blocks.limits import check_matrix, check_tf_entries

__all__ = ["TransferFunction", "control_module", "is_real_scalar"]


def control_module():
    """python-control if it is imported already, else None (a python-control system
    exists only once it is)."""
    return sys.modules.get("control")


def is_real_scalar(x) -> bool:
    """Whether ``x`` is a real Python or numpy number (not a bool)."""
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)


def _add_siso(num1, den1, num2, den2):
    """``num1/den1 + num2/den2`` over the common denominator ``den1 den2``, uncancelled."""
    return polyadd(polymul(num1, den2), polymul(num2, den1)), polymul(den1, den2)


def _truncate(c: np.ndarray) -> np.ndarray:
    nonzero = np.flatnonzero(c)
    return c[nonzero[0]:] if nonzero.size else np.zeros(1)


class TransferFunction:
    """Continuous-time SISO transfer function ``num(s) / den(s)``.

    Parameters
    ----------
    num, den : array_like
        Real polynomial coefficients, descending powers of ``s`` (a scalar is a
        constant polynomial). Leading zeros are dropped; a zero numerator
        makes the denominator ``[1.0]``.

    Attributes
    ----------
    num, den : ndarray
        1-D coefficient arrays, float (or integer, when given as integers:
        python-control keeps them so).

    Supports ``G * H``, ``G + H``, ``G - H``, ``G / H`` with real scalars and
    other transfer functions, ``-G``, ``G ** k`` for an int ``k``, and
    ``G(s)`` to evaluate at complex ``s``.

    Raises
    ------
    TypeError
        For coefficients that are not a real vector.
    ValueError
        For a zero denominator.
    """

    __slots__ = ("num", "den")
    # numpy scalars and arrays defer to the reflected operators below instead
    # of broadcasting over this object.
    __array_ufunc__ = None
    ninputs = 1
    noutputs = 1

    def __init__(self, num, den):
        num, den = self.coefficients(num, "numerator"), self.coefficients(den, "denominator")
        if not np.any(den):
            raise ValueError("Input 1, output 1 has a zero denominator.")
        if not np.any(num):
            den = np.ones(1)
        self.num = _truncate(num)
        self.den = _truncate(den)

    @staticmethod
    def accepts(c) -> bool:
        """Whether ``c`` is a real coefficient vector (1-D, integer or float)."""
        return isinstance(c, np.ndarray) and c.ndim == 1 and c.dtype.kind in "iuf"

    @classmethod
    def coefficients(cls, data, name: str) -> np.ndarray:
        c = np.atleast_1d(np.array(data))
        if not cls.accepts(c):
            raise TypeError(f"the {name} must be a real coefficient vector, got {c.dtype} of shape {c.shape}")
        # Products of transfer functions grow the degree: bounded here, each product is cheap.
        check_matrix(c)
        return c

    # -- python-control ---------------------------------------------------------------

    def to_control(self):
        """The same system as a ``control.TransferFunction`` (imports python-control)."""
        import control

        return control.tf(self.num, self.den)

    @classmethod
    def from_control(cls, sys_):
        """A SISO continuous-time ``control.TransferFunction`` as a :class:`TransferFunction`;
        anything else (MIMO, discrete time, state space, arrays) is returned unchanged."""
        ct = control_module()
        if (ct is not None and isinstance(sys_, ct.TransferFunction) and sys_.ninputs == sys_.noutputs == 1
                and sys_.dt == 0):
            return cls(sys_.num_array[0, 0], sys_.den_array[0, 0])
        return sys_

    def _delegate(self, op, a, b):
        # Mixed with a python-control system, an array or a complex number:
        # python-control decides, as it would without this class.
        check_tf_entries(b if a is self else a)
        a = a.to_control() if a is self else a
        b = b.to_control() if b is self else b
        return TransferFunction.from_control(op(a, b))

    # -- evaluation -------------------------------------------------------------------

    def __call__(self, s):
        """``num(s) / den(s)`` at complex ``s`` (scalar or array)."""
        x = np.asarray(s).astype(complex, copy=False)
        return np.polyval(self.num, x) / np.polyval(self.den, x)

    def __repr__(self) -> str:
        return f"TransferFunction({self.num.tolist()}, {self.den.tolist()})"

    # -- arithmetic, as python-control 0.10 ---------------------------------------------
    # A real scalar k enters a product or quotient as (np.eye(1) * k) / 1 and a sum
    # as [k] / [1], and a product accumulates onto 0/1, as in control.xferfcn.

    @staticmethod
    def _gain(k) -> np.ndarray:
        return (np.eye(1) * k)[0]

    def _product(self, num: np.ndarray, den: np.ndarray) -> TransferFunction:
        return TransferFunction(*_add_siso(np.array([0]), np.array([1]), num, den))

    def __neg__(self) -> TransferFunction:
        return TransferFunction(self.num * -1, self.den)

    def __add__(self, other):
        if is_real_scalar(other):
            other = TransferFunction(np.array([other]), np.array([1]))
        elif not isinstance(other, TransferFunction):
            return self._delegate(operator.add, self, other)
        return TransferFunction(*_add_siso(self.num, self.den, other.num, other.den))

    def __radd__(self, other):
        if not is_real_scalar(other):
            return self._delegate(operator.add, other, self)
        return self + other

    def __sub__(self, other):
        if not (is_real_scalar(other) or isinstance(other, TransferFunction)):
            return self._delegate(operator.sub, self, other)
        return self + (-other)

    def __rsub__(self, other):
        if not is_real_scalar(other):
            return self._delegate(operator.sub, other, self)
        return (-self) + other

    def __mul__(self, other):
        if is_real_scalar(other):
            return self._product(polymul(self.num, self._gain(other)), polymul(self.den, np.array([1])))
        if not isinstance(other, TransferFunction):
            return self._delegate(operator.mul, self, other)
        return self._product(polymul(self.num, other.num), polymul(self.den, other.den))

    def __rmul__(self, other):
        if not is_real_scalar(other):
            return self._delegate(operator.mul, other, self)
        return self._product(polymul(self._gain(other), self.num), polymul(np.array([1]), self.den))

    def __truediv__(self, other):
        if is_real_scalar(other):
            other_num, other_den = self._gain(other), np.array([1])
        elif isinstance(other, TransferFunction):
            other_num, other_den = other.num, other.den
        else:
            return self._delegate(operator.truediv, self, other)
        return TransferFunction(polymul(self.num, other_den), polymul(self.den, other_num))

    def __rtruediv__(self, other):
        if not is_real_scalar(other):
            return self._delegate(operator.truediv, other, self)
        return TransferFunction(polymul(np.array([other]), self.den), polymul(np.array([1]), self.num))

    def __pow__(self, other):
        if type(other) is not int:
            raise ValueError("Exponent must be an integer")
        if other == 0:
            return TransferFunction([1], [1])
        if other > 0:
            return self * (self ** (other - 1))
        return (TransferFunction([1], [1]) / self) * (self ** (other + 1))
