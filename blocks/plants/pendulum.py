"""Design study B: the inverted pendulum on a cart."""

from __future__ import annotations

import numpy as np

from blocks.base import Param
from blocks.plants import base


class Pendulum(base.Plant):
    r"""Rod balanced on a cart pushed by a horizontal force (design study B).

    Equations of motion (z the cart position, theta the rod angle from
    straight up)::

        [ m1+m2             m1 l/2 cos(theta) ] [ zddot     ]   [ m1 l/2 thetadot^2 sin(theta) + F - b zdot ]
        [ m1 l/2 cos(theta) m1 l^2/4          ] [ thetaddot ] = [ m1 g l/2 sin(theta)                       ]

    solved in closed form for the accelerations (the mass matrix has
    determinant ``m1 l^2/4 (m1 + m2 - m1 cos^2 theta) > 0``).

    State ``[z, theta, zdot, thetadot]`` in ``[m, rad, m/s, rad/s]``; default
    ``x0 = [0, 10 deg, 0, 0]``, the book's balance test (HW B.8e: "give the
    pendulum angle an initial condition of 10 deg"); pass ``x0`` to start
    elsewhere (e.g. zeros for reference-step designs).

    Ports
    -----
    F : input, width 1, N
        Horizontal force on the cart (the book limits |F| <= 5 N; saturating
        it is the controller's job).
    z : output, width 1, m
        Cart position.
    theta : output, width 1, rad
        Rod angle from vertical.
    state : output, width 4, [m, rad, m/s, rad/s]
        ``[z, theta, zdot, thetadot]``.

    Parameters
    ----------
    m1 : float
        Mass of the rod, kg (0.25; uncertain).
    m2 : float
        Mass of the cart, kg (1.0; uncertain).
    l : float
        Length of the rod, m (1.0; uncertain).
    b : float
        Viscous friction on the cart, N s (0.05; uncertain).
    g : float
        Gravitational acceleration, m/s^2 (9.8; never drawn).
    alpha : float
        Relative uncertainty of m1, m2, l, b (see :class:`~blocks.plants.base.Plant`).
    x0 : vector
        Initial state ``[z, theta, zdot, thetadot]``, m, rad, m/s, rad/s.
    substeps : int
        RK4 substeps per sample period.
    """

    parameters = {
        "m1": Param(0.25, "kg", "mass of the rod"),
        "m2": Param(1.0, "kg", "mass of the cart"),
        "l": Param(1.0, "m", "length of the rod"),
        "b": Param(0.05, "N s", "viscous friction on the cart"),
        "g": Param(9.8, "m/s^2", "gravitational acceleration"),
        "x0": Param([0.0, np.deg2rad(10.0), 0.0, 0.0], "[m, rad, m/s, rad/s]",
                    "initial state [z, theta, zdot, thetadot]", kind="vector"),
    }
    states = (("z", "m"), ("theta", "rad"), ("zdot", "m/s"), ("thetadot", "rad/s"))
    inputs = (("F", "N", "horizontal force on the cart"),)
    outputs = ("z", "theta")
    constants = ("m1", "m2", "l", "b", "g")
    uncertain = ("m1", "m2", "l", "b")
    positive = ("m1", "m2", "l")
    nonnegative = ("b",)

    def equations(self, xp, t: float, x: tuple, u: tuple, v: dict) -> tuple:
        m1, m2, l, b, g = v["m1"], v["m2"], v["l"], v["b"], v["g"]
        _, theta, zdot, thetadot = x
        (F,) = u
        s, c = xp.sin(theta), xp.cos(theta)
        M11 = m1 + m2
        M12 = m1 * l / 2 * c
        M22 = m1 * l**2 / 4
        r1 = m1 * l / 2 * thetadot**2 * s + F - b * zdot
        r2 = m1 * g * l / 2 * s
        det = M11 * M22 - M12**2
        zddot = (M22 * r1 - M12 * r2) / det
        thetaddot = (M11 * r2 - M12 * r1) / det
        return zdot, thetadot, zddot, thetaddot
