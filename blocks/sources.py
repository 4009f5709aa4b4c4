"""Signal sources: blocks without inputs whose output ``out`` is a function of time.

Amplitude-like parameters are vectors: a length-1 vector gives a scalar
signal, longer vectors give a vector signal (all vector parameters of a block
must have length 1 or a common length, which is the output width).

Event times (a step time, a square-wave edge, a table breakpoint) are compared
with the sample time ``t = k*Ts`` the engine passes in, with a tolerance of
``EVENT_TOL * Ts``: a sample that falls on an event time up to rounding takes
the value *after* the event, so the outcome does not depend on how ``k*Ts``
happened to round.
"""

from __future__ import annotations

import csv
import io
import math

import numpy as np

from blocks.base import BlockError, Param, SourceBlock
from blocks.limits import MAX_TABLE_BYTES, LimitExceeded, read_regular_file

EVENT_TOL = 1e-6
"""Fraction of the sample period within which a sample counts as at an event time."""


def at_or_after(t: float, t_event: float, Ts: float) -> bool:
    """Whether the sample at ``t`` is at or after ``t_event`` (within ``EVENT_TOL*Ts``)."""
    return t >= t_event - EVENT_TOL * Ts


def common_width(params: dict, names: tuple[str, ...]) -> int:
    """The common length of the vector parameters ``names`` (length-1 ones broadcast).

    Also turns their values into 1-D float arrays in ``params``, since
    defaults are not coerced to the parameter kind.
    """
    width = 1
    first = None
    for name in names:
        params[name] = np.atleast_1d(np.asarray(params[name], dtype=float))
        n = params[name].size
        if n == 0:
            raise BlockError(f"parameter '{name}' must not be empty", param=name)
        if n == 1:
            continue
        if first is None:
            first, width = name, n
        elif n != width:
            raise BlockError(
                f"parameter '{name}' has length {n} but '{first}' has length {width}", param=name
            )
    return width


class Constant(SourceBlock):
    """A constant signal.

    ``y(t) = value``

    Ports
    -----
    out : width len(value)
        The constant.

    Parameters
    ----------
    value : vector
        The output value (unit of the signal).
    """

    parameters = {"value": Param(unit="", description="output value", kind="vector")}

    def setup(self) -> None:
        if self.p["value"].size == 0:
            raise BlockError("parameter 'value' must not be empty", param="value")
        self.declare_output("out", self.p["value"].size)

    def initialize(self, batch, rng) -> None:
        self._y = np.broadcast_to(self.p["value"], (batch, self.p["value"].size))

    def output(self, t, u):
        return (self._y,)

    def emit(self, g) -> None:
        for yj, v in zip(g.y[0], self._y[0]):
            g.output(f"{yj} = {g.const(v)}")


class Step(SourceBlock):
    """A step.

    ``y(t) = offset + amplitude * [t >= t_step]``; a sample at ``t_step``
    already has the final value.

    Ports
    -----
    out : width of the vector parameters
        The step signal.

    Parameters
    ----------
    amplitude : vector
        Height of the step (unit of the signal).
    t_step : scalar, s
        Time of the step.
    offset : vector
        Value before the step (unit of the signal).
    """

    parameters = {
        "amplitude": Param(1.0, "", "height of the step", kind="vector"),
        "t_step": Param(0.0, "s", "time of the step"),
        "offset": Param(0.0, "", "value before the step", kind="vector"),
    }

    def setup(self) -> None:
        self.declare_output("out", common_width(self.p, ("amplitude", "offset")))

    def initialize(self, batch, rng) -> None:
        shape = (batch, self.out_width["out"])
        self._before = np.broadcast_to(self.p["offset"], shape)
        self._after = np.broadcast_to(self.p["offset"] + self.p["amplitude"], shape)

    def output(self, t, u):
        return (self._after if at_or_after(t, self.p["t_step"], self.Ts) else self._before,)

    def emit(self, g) -> None:
        threshold = g.const(self.p["t_step"] - EVENT_TOL * self.Ts)  # at_or_after, evaluated once
        for yj, after, before in zip(g.y[0], self._after[0], self._before[0]):
            g.output(f"{yj} = {g.const(after)} if t >= {threshold} else {g.const(before)}")


class SquareWave(SourceBlock):
    """A square wave, high first (the book's reference signal).

    With ``s = (t - delay) / period`` (periods elapsed) and ``f = s - floor(s)``::

        y(t) = offset + amplitude   if f < duty
        y(t) = offset - amplitude   otherwise

    so each period starts at ``offset + amplitude`` for ``duty * period``
    seconds, then drops to ``offset - amplitude``: intervals are closed at the
    start and open at the end, and a sample exactly at an edge (up to
    ``EVENT_TOL * Ts``) already has the new level. The wave is periodic for
    all ``t``, including ``t < delay``. It is computed from the time passed in,
    so it does not drift over long runs. A negative amplitude starts low.

    Ports
    -----
    out : width of the vector parameters
        The square wave.

    Parameters
    ----------
    amplitude : vector
        Half the peak-to-peak height (unit of the signal).
    period : scalar, s
        Period; give either ``period`` or ``frequency``.
    frequency : scalar, Hz
        Frequency ``1/period``; give either ``period`` or ``frequency``.
    offset : vector
        Mean level (unit of the signal).
    duty : scalar
        Fraction of the period at the high level, in (0, 1).
    delay : scalar, s
        Time shift of the wave (the first rising edge at or after 0 is at ``delay``).
    """

    parameters = {
        "amplitude": Param(1.0, "", "half the peak-to-peak height", kind="vector"),
        "period": Param(None, "s", "period (or give frequency)"),
        "frequency": Param(None, "Hz", "frequency (or give period)"),
        "offset": Param(0.0, "", "mean level", kind="vector"),
        "duty": Param(0.5, "", "fraction of the period at the high level"),
        "delay": Param(0.0, "s", "time shift of the wave"),
    }

    def setup(self) -> None:
        period, frequency = self.p["period"], self.p["frequency"]
        if (period is None) == (frequency is None):
            raise BlockError("give exactly one of 'period' and 'frequency'", param="period")
        if period is None:
            if not frequency > 0:
                raise BlockError(f"parameter 'frequency' must be positive, got {frequency}", param="frequency")
            period = 1.0 / frequency
        elif not period > 0:
            raise BlockError(f"parameter 'period' must be positive, got {period}", param="period")
        if not 0 < self.p["duty"] < 1:
            raise BlockError(f"parameter 'duty' must be in (0, 1), got {self.p['duty']}", param="duty")
        self._period = period
        self.declare_output("out", common_width(self.p, ("amplitude", "offset")))

    def initialize(self, batch, rng) -> None:
        shape = (batch, self.out_width["out"])
        self._high = np.broadcast_to(self.p["offset"] + self.p["amplitude"], shape)
        self._low = np.broadcast_to(self.p["offset"] - self.p["amplitude"], shape)
        self._tol = EVENT_TOL * self.Ts / self._period

    def output(self, t, u):
        s = (t - self.p["delay"]) / self._period
        # Bumping s by the tolerance before floor() puts a sample that rounds to
        # just below a period boundary into the new period (f slightly negative).
        f = s - math.floor(s + self._tol)
        return (self._high if f < self.p["duty"] - self._tol else self._low,)

    def emit(self, g) -> None:
        s, f = g.temp(), g.temp()
        g.output(f"{s} = (t - {g.const(self.p['delay'])}) / {g.const(self._period)}")
        g.output(f"{f} = {s} - math.floor({s} + {g.const(self._tol)})")
        duty = g.const(self.p["duty"] - self._tol)
        for yj, high, low in zip(g.y[0], self._high[0], self._low[0]):
            g.output(f"{yj} = {g.const(high)} if {f} < {duty} else {g.const(low)}")


class Sine(SourceBlock):
    """A sinusoid.

    ``y(t) = offset + amplitude * sin(omega * t + phase)``

    Ports
    -----
    out : width of the vector parameters
        The sinusoid.

    Parameters
    ----------
    amplitude : vector
        Peak amplitude (unit of the signal).
    omega : vector, rad/s
        Angular frequency.
    phase : vector, rad
        Phase at ``t = 0``.
    offset : vector
        Mean level (unit of the signal).
    """

    parameters = {
        "amplitude": Param(1.0, "", "peak amplitude", kind="vector"),
        "omega": Param(1.0, "rad/s", "angular frequency", kind="vector"),
        "phase": Param(0.0, "rad", "phase at t = 0", kind="vector"),
        "offset": Param(0.0, "", "mean level", kind="vector"),
    }

    def setup(self) -> None:
        self.declare_output("out", common_width(self.p, ("amplitude", "omega", "phase", "offset")))

    def output(self, t, u):
        p = self.p
        y = p["offset"] + p["amplitude"] * np.sin(p["omega"] * t + p["phase"])
        return (np.broadcast_to(y, (1, self.out_width["out"])),)


class Ramp(SourceBlock):
    """A ramp starting at ``t_start``.

    ``y(t) = offset + slope * max(0, t - t_start)``

    Ports
    -----
    out : width of the vector parameters
        The ramp.

    Parameters
    ----------
    slope : vector
        Rate of rise (unit of the signal per second).
    t_start : scalar, s
        Time the ramp starts rising.
    offset : vector
        Value before the ramp starts (unit of the signal).
    """

    parameters = {
        "slope": Param(1.0, "1/s", "rate of rise", kind="vector"),
        "t_start": Param(0.0, "s", "time the ramp starts rising"),
        "offset": Param(0.0, "", "value before the ramp starts", kind="vector"),
    }

    def setup(self) -> None:
        self.declare_output("out", common_width(self.p, ("slope", "offset")))

    def output(self, t, u):
        y = self.p["offset"] + self.p["slope"] * max(0.0, t - self.p["t_start"])
        return (np.broadcast_to(y, (1, self.out_width["out"])),)


class Table(SourceBlock):
    """A signal given as a table of times and values.

    Between breakpoints ``time[i] <= t < time[i+1]``:

    - ``linear``: ``y = values[i] + (t - time[i]) / (time[i+1] - time[i]) * (values[i+1] - values[i])``
    - ``zoh``: ``y = values[i]`` (the previous value; a sample at a breakpoint,
      up to ``EVENT_TOL * Ts``, takes the new value).

    Before ``time[0]`` the output holds ``values[0]``, after ``time[-1]`` it
    holds ``values[-1]``.

    The table is given inline (``time`` and ``values``) or as a CSV file
    (``path``): comma-separated, first column time, then one column per output
    element, an optional header row.

    Ports
    -----
    out : width = number of value columns
        The interpolated signal.

    Parameters
    ----------
    time : vector, s
        Breakpoint times, strictly increasing.
    values : array
        Values at the breakpoints: a vector (one per time) or a matrix with
        one row per time and one column per output element.
    path : path
        CSV file with the table (instead of ``time`` and ``values``): UTF-8 text of
        at most 16 MiB, inside the diagram's folder (or below it) unless the command
        is given ``--allow-outside-data``.
    interpolation : str
        ``linear`` or ``zoh`` (hold the previous value).
    """

    parameters = {
        "time": Param(None, "s", "breakpoint times, strictly increasing", kind="vector"),
        "values": Param(None, "", "values at the breakpoints, one row per time", kind="array"),
        "path": Param(None, "", "CSV file: time column, then value columns", kind="path"),
        "interpolation": Param("linear", "", "linear or zoh (previous value)", kind="str",
                               choices=("linear", "zoh")),
    }
    #: Parameters naming a file read as data: the loader keeps it inside the diagram's folder.
    data_files = ("path",)

    def setup(self) -> None:
        inline = self.p["time"] is not None or self.p["values"] is not None
        if inline == (self.p["path"] is not None):
            raise BlockError("give either 'time' and 'values' or 'path'", param="path")
        if inline:
            time, values = self._inline()
        else:
            time, values = _read_csv(self.p["path"])
        if time.size == 0:
            raise BlockError("the table has no rows", param="time" if inline else "path")
        if not np.all(np.isfinite(time)) or not np.all(np.isfinite(values)):
            raise BlockError("the table has non-finite entries", param="time" if inline else "path")
        if np.any(np.diff(time) <= 0):
            i = int(np.argmax(np.diff(time) <= 0)) + 1
            raise BlockError(
                f"table times must be strictly increasing (row {i}: {time[i]} after {time[i - 1]})",
                param="time" if inline else "path",
            )
        self._time, self._values = time, values
        self.declare_output("out", values.shape[1])

    def _inline(self) -> tuple[np.ndarray, np.ndarray]:
        time, values = self.p["time"], self.p["values"]
        if time is None:
            raise BlockError("parameter 'time' is missing (needed with 'values')", param="time")
        if values is None:
            raise BlockError("parameter 'values' is missing (needed with 'time')", param="values")
        if values.ndim not in (1, 2) or values.shape[0] != time.size or values.size == 0:
            raise BlockError(
                f"parameter 'values' must have one row per time ({time.size}), got shape {values.shape}",
                param="values",
            )
        return time, values.reshape(time.size, -1)

    def output(self, t, u):
        time, values = self._time, self._values
        if self.p["interpolation"] == "zoh":
            i = int(np.searchsorted(time, t + EVENT_TOL * self.Ts, side="right")) - 1
            return (values[max(i, 0)][None, :],)
        if t <= time[0]:
            return (values[0][None, :],)
        if t >= time[-1]:
            return (values[-1][None, :],)
        i = int(np.searchsorted(time, t, side="right")) - 1
        w = (t - time[i]) / (time[i + 1] - time[i])
        return (((1 - w) * values[i] + w * values[i + 1])[None, :],)


def _read_csv(path: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        text = read_regular_file(path, MAX_TABLE_BYTES).decode("utf-8")
    except OSError as e:
        raise BlockError(f"cannot read table file {path!r}: {e.strerror}", param="path") from None
    except LimitExceeded as e:
        raise BlockError(f"cannot read table file {path!r}: {e}", param="path") from None
    except UnicodeDecodeError as e:
        raise BlockError(f"table file {path!r} is not UTF-8 text ({e.reason} at byte {e.start})",
                         param="path") from None
    try:
        rows = [r for r in csv.reader(io.StringIO(text, newline="")) if any(cell.strip() for cell in r)]
    except csv.Error as e:  # a field longer than the csv module reads, a NUL byte
        raise BlockError(f"table file {path!r} is not CSV: {e}", param="path") from None
    if rows and not _is_numeric(rows[0]):
        rows = rows[1:]
    if not rows:
        raise BlockError(f"table file {path!r} has no data rows", param="path")
    ncol = len(rows[0])
    if ncol < 2:
        raise BlockError(f"table file {path!r} needs a time column and at least one value column", param="path")
    data = np.empty((len(rows), ncol))
    for i, row in enumerate(rows):
        if len(row) != ncol or not _is_numeric(row):
            raise BlockError(
                f"table file {path!r}, data row {i + 1}: expected {ncol} numbers, got {_excerpt(','.join(row))}",
                param="path",
            )
        data[i] = [float(c) for c in row]
    return data[:, 0].copy(), data[:, 1:].copy()


def _excerpt(text: str) -> str:
    """At most 40 characters of a file's content: an error must not print the file."""
    return repr(text) if len(text) <= 40 else repr(text[:37]) + "..."


def _is_numeric(row: list[str]) -> bool:
    try:
        [float(c) for c in row]
    except ValueError:
        return False
    return True
