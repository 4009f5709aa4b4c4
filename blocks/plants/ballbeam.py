"""Design study E: the ball on a beam."""

from __future__ import annotations

from blocks.base import Param
from blocks.plants import base


class BallBeam(base.Plant):
    r"""Ball rolling on a beam pivoted at one end, force at the other (design study E).

    Equations of motion (Euler-Lagrange; z the ball position along the beam
    from the pivot, theta the beam angle from horizontal, the ball a point
    mass without rolling inertia)::

        m1 zddot = m1 z thetadot^2 - m1 g sin(theta)
        (m2 l^2/3 + m1 z^2) thetaddot = F l cos(theta) - 2 m1 z zdot thetadot
                                        - m1 g z cos(theta) - m2 g l/2 cos(theta)

    The equilibrium at ``theta = 0`` and any ``z`` needs
    ``F = m1 g z / l + m2 g / 2``. The model has no beam ends: z is not
    limited to ``[0, l]``.

    State ``[z, theta, zdot, thetadot]`` in ``[m, rad, m/s, rad/s]``; default
    ``x0 = 0`` (the book gives no initial condition).

    Ports
    -----
    F : input, width 1, N
        Force at the end of the beam (the book limits |F| <= 15 N; saturating
        it is the controller's job).
    z : output, width 1, m
        Ball position along the beam.
    theta : output, width 1, rad
        Beam angle.
    state : output, width 4, [m, rad, m/s, rad/s]
        ``[z, theta, zdot, thetadot]``.

    Parameters
    ----------
    m1 : float
        Mass of the ball, kg (0.35; uncertain).
    m2 : float
        Mass of the beam, kg (2; uncertain).
    l : float
        Length of the beam, m (0.5; uncertain).
    g : float
        Gravitational acceleration, m/s^2 (9.8; never drawn).
    alpha : float
        Relative uncertainty of m1, m2, l (see :class:`~blocks.plants.base.Plant`).
    x0 : vector
        Initial state ``[z, theta, zdot, thetadot]``, m, rad, m/s, rad/s.
    substeps : int
        RK4 substeps per sample period.
    """

    parameters = {
        "m1": Param(0.35, "kg", "mass of the ball"),
        "m2": Param(2.0, "kg", "mass of the beam"),
        "l": Param(0.5, "m", "length of the beam"),
        "g": Param(9.8, "m/s^2", "gravitational acceleration"),
        "x0": Param([0.0, 0.0, 0.0, 0.0], "[m, rad, m/s, rad/s]",
                    "initial state [z, theta, zdot, thetadot]", kind="vector"),
    }
    states = (("z", "m"), ("theta", "rad"), ("zdot", "m/s"), ("thetadot", "rad/s"))
    inputs = (("F", "N", "force at the end of the beam"),)
    outputs = ("z", "theta")
    constants = ("m1", "m2", "l", "g")
    uncertain = ("m1", "m2", "l")
    positive = ("m1", "m2", "l")

    def equations(self, xp, t: float, x: tuple, u: tuple, v: dict) -> tuple:
        m1, m2, l, g = v["m1"], v["m2"], v["l"], v["g"]
        z, theta, zdot, thetadot = x
        (F,) = u
        c = xp.cos(theta)
        zddot = z * thetadot**2 - g * xp.sin(theta)
        thetaddot = (F * l * c - 2 * m1 * z * zdot * thetadot - m1 * g * z * c - m2 * g * l / 2 * c) / (
            m2 * l**2 / 3 + m1 * z**2
        )
        return zdot, thetadot, zddot, thetaddot
