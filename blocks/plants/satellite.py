"""Design study C: the satellite with a flexible solar panel."""

from __future__ import annotations

from blocks.base import Param
from blocks.plants import base


class Satellite(base.Plant):
    r"""Satellite body with a flexibly attached solar panel (design study C).

    Equations of motion (linear; theta the body angle, phi the panel angle)::

        Js thetaddot = tau - b (thetadot - phidot) - k (theta - phi)
        Jp phiddot   =     - b (phidot - thetadot) - k (phi - theta)

    State ``[theta, phi, thetadot, phidot]`` in ``[rad, rad, rad/s, rad/s]``;
    default ``x0 = 0`` (the book gives no initial condition).

    Ports
    -----
    tau : input, width 1, N m
        Torque on the body (the book limits |tau| <= 5 N m; saturating it is
        the controller's job).
    theta : output, width 1, rad
        Body angle (star tracker).
    phi : output, width 1, rad
        Panel angle.
    state : output, width 4, [rad, rad, rad/s, rad/s]
        ``[theta, phi, thetadot, phidot]``.

    Parameters
    ----------
    Js : float
        Moment of inertia of the body, kg m^2 (5; uncertain).
    Jp : float
        Moment of inertia of the panel, kg m^2 (1; uncertain).
    k : float
        Torsional spring constant of the panel joint, N m (0.15; uncertain).
    b : float
        Torsional damping of the panel joint, N m s (0.05; uncertain).
    alpha : float
        Relative uncertainty of Js, Jp, k, b (see :class:`~blocks.plants.base.Plant`).
    x0 : vector
        Initial state ``[theta, phi, thetadot, phidot]``, rad, rad, rad/s, rad/s.
    substeps : int
        RK4 substeps per sample period.
    """

    parameters = {
        "Js": Param(5.0, "kg m^2", "moment of inertia of the body"),
        "Jp": Param(1.0, "kg m^2", "moment of inertia of the panel"),
        "k": Param(0.15, "N m", "torsional spring constant of the panel joint"),
        "b": Param(0.05, "N m s", "torsional damping of the panel joint"),
        "x0": Param([0.0, 0.0, 0.0, 0.0], "[rad, rad, rad/s, rad/s]",
                    "initial state [theta, phi, thetadot, phidot]", kind="vector"),
    }
    states = (("theta", "rad"), ("phi", "rad"), ("thetadot", "rad/s"), ("phidot", "rad/s"))
    inputs = (("tau", "N m", "torque on the body"),)
    outputs = ("theta", "phi")
    constants = ("Js", "Jp", "k", "b")
    uncertain = ("Js", "Jp", "k", "b")
    positive = ("Js", "Jp")
    nonnegative = ("k", "b")

    def equations(self, xp, t: float, x: tuple, u: tuple, v: dict) -> tuple:
        Js, Jp, k, b = v["Js"], v["Jp"], v["k"], v["b"]
        theta, phi, thetadot, phidot = x
        (tau,) = u
        coupling = b * (thetadot - phidot) + k * (theta - phi)
        thetaddot = (tau - coupling) / Js
        phiddot = coupling / Jp
        return thetadot, phidot, thetaddot, phiddot
