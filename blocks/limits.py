"""Bounds on what a diagram may ask for, so hostile input fails at once instead of hanging.

A diagram from someone else is evaluated before anything runs: without bounds,
``((10**1000)**1000)**1000`` computes for hours, ``ones(3*10**8)`` takes gigabytes
and a table at ``/dev/zero`` is read forever. Each bound on an expression is checked
before the work it bounds where the work could be large (integer powers, array
constructors, broadcasting, stacking, linear algebra), and every value an operation
returns is checked after it. A value over a bound raises :class:`LimitExceeded`; the
evaluator reports it with the sub-expression and column. Files are read by
:func:`read_regular_file`. The README's contract section lists the same numbers.
"""

from __future__ import annotations

import functools
import math
import os
import stat
from typing import Any

import numpy as np

#: Characters in one expression.
MAX_EXPRESSION_LENGTH = 10_000
#: Nested operations in one expression (``1+1+...`` counts one level per ``+``).
MAX_EXPRESSION_DEPTH = 200
#: Bits of an integer (2**1024 is past the largest float, about 1.8e308).
MAX_INT_BITS = 1024
#: Elements of one array value.
MAX_ELEMENTS = 100_000
#: Entries of a matrix combined with a transfer function (python-control builds a MIMO
#: system of that many transfer functions, in time that grows with the cube of the count).
MAX_TF_ENTRIES = 100
#: Bytes of a table file (a ``Table`` block's CSV).
MAX_TABLE_BYTES = 16 * 2**20
#: Rows and columns of a matrix, and coefficients of a polynomial, given to
#: linear algebra and the design helpers (``inv``, ``eig``, ``roots``, ``place``, ``tf``, ...):
#: their cost grows with the cube of the size.
MAX_MATRIX_DIM = 200


class LimitExceeded(ValueError):
    """A value, a computation or a file past one of this module's bounds."""


_FILE_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
               (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def read_regular_file(path: str | os.PathLike, max_bytes: int) -> bytes:
    """The bytes of the regular file at ``path`` (symbolic links followed).

    Raises :class:`LimitExceeded` for anything else (a FIFO would block the read, a
    device never end it) and for a file over ``max_bytes``, and ``OSError`` when it
    cannot be read.
    """
    mode = os.stat(path).st_mode
    if not stat.S_ISREG(mode):
        kind = next((name for test, name in _FILE_KINDS if test(mode)), "a special file")
        raise LimitExceeded(f"{kind}, not a regular file")
    with open(path, "rb") as f:
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise LimitExceeded(f"larger than the limit of {max_bytes} bytes")
    return data


def check_elements(n: int) -> None:
    if n > MAX_ELEMENTS:
        raise LimitExceeded(f"an array of {n} elements is over the limit of {MAX_ELEMENTS} per value")


def check_int(value: int) -> None:
    if value.bit_length() > MAX_INT_BITS:
        raise LimitExceeded(f"an integer of {value.bit_length()} bits is over the limit of {MAX_INT_BITS} bits")


def check_value(value: Any) -> Any:
    """``value`` unchanged when it is within the bounds (its size, or its bits for a Python int)."""
    if isinstance(value, np.ndarray):
        check_elements(value.size)
        if value.dtype == object:
            # An array of transfer functions (``where(M, G, 0)``) costs a Python call per
            # element in every later operation, and no block takes one.
            raise LimitExceeded("an array of objects is not a number array")
    elif type(value) is int:
        check_int(value)
    return value


def check_pow(a: Any, b: Any) -> None:
    """Refuse ``a ** b`` of two Python ints before computing it, from its size."""
    if type(a) is int and type(b) is int and abs(a) > 1 and b > 0:
        # |a| >= 2**(bits-1), so a**b has more than (bits-1)*b bits.
        if (a.bit_length() - 1) * b >= MAX_INT_BITS:
            raise LimitExceeded(f"the integer power has more than {MAX_INT_BITS} bits (the limit)")


def _shape(x: Any) -> tuple[int, ...] | None:
    if isinstance(x, np.ndarray):
        return x.shape
    return None


def check_broadcast(*operands: Any) -> None:
    """Refuse an elementwise operation whose broadcast result is too large, before computing it."""
    shapes = [s for s in map(_shape, operands) if s]
    if len(shapes) < 2:
        return
    try:
        shape = np.broadcast_shapes(*shapes)
    except ValueError:
        return  # the operation itself reports the mismatch
    check_elements(math.prod(shape))


def check_binop(a: Any, b: Any) -> None:
    """Refuse a binary operation with a too large result, before computing it: a list
    repeated (``[A]*n``) or arrays broadcast against each other."""
    for seq, n in ((a, b), (b, a)):
        if isinstance(seq, (list, tuple)) and isinstance(n, (int, np.integer)):
            check_elements(total_elements(seq) * int(n))
    check_broadcast(a, b)


def check_matmul(a: Any, b: Any) -> None:
    """Refuse ``a @ b`` of two matrices (or stacks of them) whose product is too large."""
    sa, sb = _shape(a), _shape(b)
    if not (sa and sb and len(sa) >= 2 and len(sb) >= 2):
        return
    try:
        stack = np.broadcast_shapes(sa[:-2], sb[:-2])
    except ValueError:
        return
    check_elements(math.prod(stack) * sa[-2] * sb[-1])


def total_elements(x: Any) -> int:
    """Elements of the arrays and numbers in ``x`` (nested lists and tuples of them)."""
    if isinstance(x, (list, tuple)):
        return sum(map(total_elements, x))
    return x.size if isinstance(x, np.ndarray) else 1


def check_json_elements(value: Any) -> None:
    """Refuse a JSON value (nested lists and objects) holding more than :data:`MAX_ELEMENTS` leaves,
    counted before any of them is converted."""
    count = 0
    pending = [value]
    while pending:
        item = pending.pop()
        if isinstance(item, (list, dict)):
            pending.extend(item.values() if isinstance(item, dict) else item)
        else:
            count += 1
            if count > MAX_ELEMENTS:
                raise LimitExceeded(f"a value of more than {MAX_ELEMENTS} elements is over the limit per value")


def _count(n: Any) -> int:
    """An element count given as a number or a shape; 0 for what numpy will refuse itself."""
    try:
        return math.prod(int(d) for d in np.atleast_1d(np.asarray(n)).ravel())
    except (TypeError, ValueError, OverflowError):
        return 0


def _sized_shape(fn):
    @functools.wraps(fn)
    def run(shape, *args, **kwargs):
        check_elements(_count(shape))
        return fn(shape, *args, **kwargs)

    return run


def _eye(N, M=None, *args, **kwargs):
    check_elements(_count(N) * _count(N if M is None else M))
    return np.eye(N, M, *args, **kwargs)


def _linspace(start, stop, num=50, *args, **kwargs):
    check_elements(_count(num))
    return np.linspace(start, stop, num, *args, **kwargs)


def _diag(v, k=0):
    v = np.asarray(v)
    if v.ndim == 1:
        check_elements((v.size + abs(_count(k))) ** 2)
    return np.diag(v, k)


def _stacking(fn):
    """``fn`` (hstack, block, array, ...) refused when its inputs hold too many elements together."""

    @functools.wraps(fn)
    def run(*args, **kwargs):
        check_elements(total_elements(args))
        return fn(*args, **kwargs)

    return run


def linear_algebra(fn):
    """``fn`` refused for an array argument with more than :data:`MAX_MATRIX_DIM` rows,
    columns or coefficients (also inside tuples and lists, as ``tf2ss`` returns them)."""

    @functools.wraps(fn)
    def run(*args, **kwargs):
        for arg in (*args, *kwargs.values()):
            check_matrix(arg)
        return fn(*args, **kwargs)

    return run


def check_tf_entries(x: Any) -> None:
    n = np.size(x) if isinstance(x, (np.ndarray, list, tuple)) else 1
    if n > MAX_TF_ENTRIES:
        raise LimitExceeded(f"a transfer function matrix of {n} entries is over the limit of {MAX_TF_ENTRIES}")


def check_matrix(x: Any) -> None:
    if isinstance(x, (list, tuple)):
        for item in x:
            check_matrix(item)
        return
    shape = np.shape(x) if isinstance(x, np.ndarray) else ()
    if any(d > MAX_MATRIX_DIM for d in shape):
        raise LimitExceeded(f"a matrix or polynomial of shape {shape} is over the limit of "
                            f"{MAX_MATRIX_DIM} rows, columns or coefficients")


#: Sized versions of the numpy constructors and stacking functions of the namespace.
SIZED = {
    "array": _stacking(np.array),
    "zeros": _sized_shape(np.zeros),
    "ones": _sized_shape(np.ones),
    "eye": _eye,
    "diag": _diag,
    "linspace": _linspace,
    "hstack": _stacking(np.hstack),
    "vstack": _stacking(np.vstack),
    "column_stack": _stacking(np.column_stack),
    "block": _stacking(np.block),
    "concatenate": _stacking(np.concatenate),
}
