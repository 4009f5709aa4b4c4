"""Design study A: the single link robot arm."""

from __future__ import annotations

from blocks.base import Param
from blocks.plants import base


class Arm(base.Plant):
    r"""Single link robot arm driven by a torque at the joint (design study A).

    Equation of motion (theta measured from horizontal)::

        (m l^2/3) thetaddot + (m g l/2) cos(theta) = tau - b thetadot

    State ``[theta, thetadot]`` in ``[rad, rad/s]``; default ``x0 = [0, 0]``
    (the book gives no initial condition for the arm).

    Ports
    -----
    tau : input, width 1, N m
        Torque at the joint (the book limits |tau| <= 1 N m; saturating it is
        the controller's job).
    theta : output, width 1, rad
        Arm angle.
    state : output, width 2, [rad, rad/s]
        ``[theta, thetadot]``.

    Parameters
    ----------
    m : float
        Mass of the arm, kg (0.5; uncertain).
    l : float
        Length of the arm, m (0.3; uncertain).
    b : float
        Viscous damping at the joint, N m s (0.01; uncertain).
    g : float
        Gravitational acceleration, m/s^2 (9.8; never drawn).
    alpha : float
        Relative uncertainty of m, l, b (see :class:`~blocks.plants.base.Plant`).
    x0 : vector
        Initial state ``[theta, thetadot]``, rad, rad/s.
    substeps : int
        RK4 substeps per sample period.
    """

    parameters = {
        "m": Param(0.5, "kg", "mass of the arm"),
        "l": Param(0.3, "m", "length of the arm"),
        "b": Param(0.01, "N m s", "viscous damping at the joint"),
        "g": Param(9.8, "m/s^2", "gravitational acceleration"),
        "x0": Param([0.0, 0.0], "[rad, rad/s]", "initial state [theta, thetadot]", kind="vector"),
    }
    states = (("theta", "rad"), ("thetadot", "rad/s"))
    inputs = (("tau", "N m", "torque at the joint"),)
    outputs = ("theta",)
    constants = ("m", "l", "b", "g")
    uncertain = ("m", "l", "b")
    positive = ("m", "l")
    nonnegative = ("b",)

    def equations(self, xp, t: float, x: tuple, u: tuple, v: dict) -> tuple:
        m, l, b, g = v["m"], v["l"], v["b"], v["g"]
        theta, thetadot = x
        (tau,) = u
        thetaddot = 3 / (m * l**2) * (tau - b * thetadot - m * g * l / 2 * xp.cos(theta))
        return thetadot, thetaddot
