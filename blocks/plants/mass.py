"""Design study D: the mass spring damper."""

from __future__ import annotations

from blocks.base import Param
from blocks.plants import base


class MassSpringDamper(base.Plant):
    r"""Mass on a spring and damper pushed by a force (design study D).

    Equation of motion::

        m zddot = F - b zdot - k z

    State ``[z, zdot]`` in ``[m, m/s]``; default ``x0 = [0, 0]`` (the book
    gives no initial condition).

    Ports
    -----
    F : input, width 1, N
        Force on the mass (the book limits |F| <= 2 N in D.8; saturating it is
        the controller's job).
    z : output, width 1, m
        Position of the mass.
    state : output, width 2, [m, m/s]
        ``[z, zdot]``.

    Parameters
    ----------
    m : float
        Mass, kg (5; uncertain).
    k : float
        Spring constant, N/m (3; uncertain).
    b : float
        Damping coefficient, N s/m (0.5; uncertain).
    alpha : float
        Relative uncertainty of m, k, b (see :class:`~blocks.plants.base.Plant`).
    x0 : vector
        Initial state ``[z, zdot]``, m, m/s.
    substeps : int
        RK4 substeps per sample period.
    """

    parameters = {
        "m": Param(5.0, "kg", "mass"),
        "k": Param(3.0, "N/m", "spring constant"),
        "b": Param(0.5, "N s/m", "damping coefficient"),
        "x0": Param([0.0, 0.0], "[m, m/s]", "initial state [z, zdot]", kind="vector"),
    }
    states = (("z", "m"), ("zdot", "m/s"))
    inputs = (("F", "N", "force on the mass"),)
    outputs = ("z",)
    constants = ("m", "k", "b")
    uncertain = ("m", "k", "b")
    positive = ("m",)
    nonnegative = ("k", "b")

    def equations(self, xp, t: float, x: tuple, u: tuple, v: dict) -> tuple:
        z, zdot = x
        (F,) = u
        zddot = (F - v["b"] * zdot - v["k"] * z) / v["m"]
        return zdot, zddot
