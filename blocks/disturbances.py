"""Disturbances and measurement noise.

Where a :class:`Disturbance` sits decides what it models: between the
controller and the plant input it is an *input disturbance* (a force or
torque the actuator does not know about, as in the book's design studies);
between the plant output and the controller's measurement it is an *output
disturbance* (a sensor bias or offset). :class:`Noise` is a source; add it to
a measurement with a ``Sum`` to model sensor noise.
"""

from __future__ import annotations

import numpy as np

from blocks.base import BlockError, FunctionBlock, Param, SourceBlock, component
from blocks.sources import EVENT_TOL, at_or_after, common_width


class Disturbance(FunctionBlock):
    """An additive disturbance.

    ``y(t) = u(t) + d(t)`` with, by ``shape``:

    - ``constant``: ``d(t) = amplitude`` for all ``t`` (``t_start`` is not used);
    - ``step``: ``d(t) = amplitude * [t >= t_start]`` (a sample at ``t_start``
      already has the disturbance);
    - ``sine``: ``d(t) = amplitude * sin(omega * (t - t_start))`` for
      ``t >= t_start``, 0 before.

    Placed on the plant input it models an input disturbance; placed on the
    measured output, an output disturbance.

    Ports
    -----
    in : any width (the length of ``amplitude`` if it is a vector)
        The undisturbed signal.
    out : the input width
        The signal plus the disturbance.

    Parameters
    ----------
    shape : str
        ``constant``, ``step`` or ``sine``.
    amplitude : vector
        Size of the disturbance (unit of the signal).
    t_start : scalar, s
        Time the step or sine starts.
    omega : scalar, rad/s
        Angular frequency of the sine.
    """

    parameters = {
        "shape": Param("step", "", "constant, step or sine", kind="str", choices=("constant", "step", "sine")),
        "amplitude": Param(1.0, "", "size of the disturbance", kind="vector"),
        "t_start": Param(0.0, "s", "time the step or sine starts"),
        "omega": Param(1.0, "rad/s", "angular frequency of the sine"),
    }

    def setup(self) -> None:
        self._pw = common_width(self.p, ("amplitude",))
        width = self._pw if self._pw > 1 else None
        self.declare_input("in", width)
        self.declare_output("out", width)

    def infer_widths(self, in_widths):
        w = in_widths["in"]
        if self._pw == 1:
            return {"out": w}
        if w is not None and w != self._pw:
            raise BlockError(
                f"input 'in' has width {w} but 'amplitude' has length {self._pw}", port="in"
            )
        return {"out": self._pw}

    def disturbance(self, t: float) -> np.ndarray:
        """``d(t)``, shape ``(width,)`` or ``(1,)``."""
        p = self.p
        if p["shape"] == "constant":
            return p["amplitude"]
        if not at_or_after(t, p["t_start"], self.Ts):
            return np.zeros_like(p["amplitude"])
        if p["shape"] == "step":
            return p["amplitude"]
        return p["amplitude"] * np.sin(p["omega"] * (t - p["t_start"]))

    def output(self, t, u):
        return (u[0] + self.disturbance(t),)

    def emit(self, g) -> None:
        p = self.p
        amplitude = [g.const(a) for a in p["amplitude"]]
        if p["shape"] != "constant":
            started = g.temp()
            # at_or_after, with the threshold evaluated once
            g.output(f"{started} = t >= {g.const(p['t_start'] - EVENT_TOL * self.Ts)}")
        if p["shape"] == "sine":
            s = g.temp()
            g.output(f"{s} = {g.const(p['omega'])} * (t - {g.const(p['t_start'])})")
            g.output(f"{s} = math.sin({s}) if {started} else 0.0")
        for j, yj in enumerate(g.y[0]):
            uj, aj = component(g.u[0], j), component(amplitude, j)
            if p["shape"] == "constant":
                g.output(f"{yj} = {uj} + {aj}")
            elif p["shape"] == "step":
                g.output(f"{yj} = {uj} + ({aj} if {started} else 0.0)")
            else:
                g.output(f"{yj} = {uj} + ({aj} * {s} if {started} else 0.0)")


class Noise(SourceBlock):
    """Gaussian white noise, one new draw per sample hit.

    ``y[k] = mean + std * z[k]``, ``z[k] ~ N(0, I)`` independent over samples,
    output elements and batch rows, drawn from the block's seeded generator:
    the sequence is the same for the same seed.

    Ports
    -----
    out : width ``width``, or the length of ``std``/``mean``
        The noise.

    Parameters
    ----------
    std : vector
        Standard deviation, >= 0 (unit of the signal).
    mean : vector
        Mean (unit of the signal).
    width : int
        Output width; by default the length of ``std``/``mean``.
    """

    parameters = {
        "std": Param(1.0, "", "standard deviation (>= 0)", kind="vector"),
        "mean": Param(0.0, "", "mean", kind="vector"),
        "width": Param(None, "", "output width (default: length of std/mean)", kind="int"),
    }

    def setup(self) -> None:
        pw = common_width(self.p, ("std", "mean"))
        if np.any(self.p["std"] < 0):
            raise BlockError("parameter 'std' must be >= 0", param="std")
        width = self.p["width"]
        if width is None:
            width = pw
        elif width < 1:
            raise BlockError(f"parameter 'width' must be at least 1, got {width}", param="width")
        elif pw > 1 and width != pw:
            raise BlockError(f"parameter 'width' is {width} but 'std'/'mean' have length {pw}", param="width")
        self.declare_output("out", width)

    state_attributes = ("_rng",)

    def initialize(self, batch, rng) -> None:
        self._rng = rng
        self._shape = (batch, self.out_width["out"])

    def output(self, t, u):
        return (self.p["mean"] + self.p["std"] * self._rng.standard_normal(self._shape),)
