"""Straight-line code from a function written over numbers, by running it on symbols.

The plants write their equations once (:meth:`blocks.plants.base.Plant.equations`)
for numpy arrays and for floats, through a namespace ``xp`` of the math they
use. Run on :class:`Symbol` values with :func:`namespace` as ``xp``, the same
function records each operation as one assignment, in the order Python
evaluates it, so the recorded lines compute exactly what the function computes
on floats (same operations, same order, same rounding). The compiled step
inlines these lines instead of calling the function (no Python call per
stage), which is also what lets numba compile it.

A function that branches on a value (``if x > 0``), converts one to a Python
number or indexes with it cannot be recorded this way: the symbol raises
:class:`blocks.base.NotCompiled`, and the block falls back to its numpy code.
Branches on parameters (``if self.p["saturate"]``) are fine: they are decided
while recording.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Callable

from blocks.base import NotCompiled


class Recorder:
    """Where the symbols of one recording write their lines.

    ``temp()`` names a new local, ``const(value)`` writes a float literal
    (the compiled step's :meth:`~runner.engine.compile.Emitter.temp` and
    :meth:`~runner.engine.compile.Emitter.const`).
    """

    def __init__(self, temp: Callable[[], str], const: Callable[[float], str]):
        self.temp = temp
        self.const = const
        self.lines: list[str] = []

    def text(self, value) -> str:
        """The code for an operand: a symbol's name or a number's literal."""
        if isinstance(value, Symbol):
            return value.name
        if isinstance(value, bool):
            raise NotCompiled("equations use a boolean as a number")
        if isinstance(value, int):
            return repr(value)
        if isinstance(value, float):
            return self.const(value)
        raise NotCompiled(f"equations use a {type(value).__name__} value")

    def assign(self, expression: str) -> "Symbol":
        name = self.temp()
        self.lines.append(f"{name} = {expression}")
        return Symbol(self, name)


def _binary(op: str, reflected: bool = False):
    def method(self: "Symbol", other) -> "Symbol":
        a, b = self.recorder.text(self), self.recorder.text(other)
        if reflected:
            a, b = b, a
        return self.recorder.assign(f"{a} {op} {b}")

    return method


class Symbol:
    """A named value in the recorded code; arithmetic on it records a line."""

    __slots__ = ("recorder", "name")

    def __init__(self, recorder: Recorder, name: str):
        self.recorder = recorder
        self.name = name

    __add__, __radd__ = _binary("+"), _binary("+", True)
    __sub__, __rsub__ = _binary("-"), _binary("-", True)
    __mul__, __rmul__ = _binary("*"), _binary("*", True)
    __truediv__, __rtruediv__ = _binary("/"), _binary("/", True)
    __rpow__ = _binary("**", True)

    def __pow__(self, exponent) -> "Symbol":
        # numpy squares by multiplying, and numba does for any integer power,
        # where CPython's float ** 2 calls C pow(), which can differ in the
        # last bit: x * x keeps all three equal. Other powers go to C pow() in
        # all three through a float exponent.
        if isinstance(exponent, int) and not isinstance(exponent, bool) and exponent == 2:
            return self.recorder.assign(f"{self.name} * {self.name}")
        if isinstance(exponent, int) and not isinstance(exponent, bool):
            exponent = float(exponent)
        return self.recorder.assign(f"{self.name} ** {self.recorder.text(exponent)}")

    def __neg__(self) -> "Symbol":
        return self.recorder.assign(f"-{self.name}")

    def __pos__(self) -> "Symbol":
        return self

    def __abs__(self) -> "Symbol":
        return self.recorder.assign(f"abs({self.name})")

    def _refuse(self, *args):
        raise NotCompiled("equations branch on or convert a signal value")

    __bool__ = __float__ = __int__ = __index__ = _refuse
    __lt__ = __le__ = __gt__ = __ge__ = _refuse
    __eq__ = __ne__ = _refuse
    __hash__ = None


def namespace(recorder: Recorder) -> SimpleNamespace:
    """The ``xp`` of a recording: the plants' math (sin, cos, clip) as recorded calls.

    ``clip(v, lo, hi)`` records ``min(max(v, lo), hi)``, which is ``numpy.clip``
    on finite floats.
    """

    def call(function: str):
        return lambda value: recorder.assign(f"{function}({recorder.text(value)})")

    def clip(value, lower, upper):
        v, lo, hi = (recorder.text(a) for a in (value, lower, upper))
        return recorder.assign(f"min(max({v}, {lo}), {hi})")

    return SimpleNamespace(sin=call("math.sin"), cos=call("math.cos"), clip=clip)
