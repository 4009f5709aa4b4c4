"""Design study F: the planar VTOL aircraft."""

from __future__ import annotations

import numpy as np

from blocks.base import BlockError, Param
from blocks.plants import base


class VTOL(base.Plant):
    r"""Planar vertical take-off and landing aircraft with two rotors (design study F).

    Equations of motion (z lateral position, h altitude, theta roll angle;
    total thrust ``F = fr + fl``, torque ``tau = d (fr - fl)``)::

        (mc + 2 mr) zddot     = -(fr + fl) sin(theta) - mu zdot + F_wind
        (mc + 2 mr) hddot     = -(mc + 2 mr) g + (fr + fl) cos(theta)
        (Jc + 2 mr d^2) thetaddot = d (fr - fl)

    ``F_wind`` is a lateral force on the body (the book's wind, F.12); it is an
    input port only with ``wind = true``, else 0. Both rotors have mass ``mr``
    (the book's ``mr = ml``). Hover needs
    ``fr = fl = (mc + 2 mr) g / 2``.

    The rotors can only push, ``0 <= fr, fl <= f_max``. Enforcing that is the
    controller's job (a Saturation block); with ``saturate = true`` the plant
    clips its inputs to ``[0, f_max]`` itself.

    State ``[z, h, theta, zdot, hdot, thetadot]`` in
    ``[m, m, rad, m/s, m/s, rad/s]``; default ``x0 = 0`` (the book gives no
    initial condition).

    Ports
    -----
    fr : input, width 1, N
        Thrust of the right rotor.
    fl : input, width 1, N
        Thrust of the left rotor.
    F_wind : input, width 1, N (only with ``wind = true``)
        Lateral force on the body, positive along z.
    z : output, width 1, m
        Lateral position.
    h : output, width 1, m
        Altitude.
    theta : output, width 1, rad
        Roll angle.
    state : output, width 6, [m, m, rad, m/s, m/s, rad/s]
        ``[z, h, theta, zdot, hdot, thetadot]``.

    Parameters
    ----------
    mc : float
        Mass of the centre pod, kg (1; uncertain).
    Jc : float
        Moment of inertia of the centre pod, kg m^2 (0.0042; uncertain).
    mr : float
        Mass of each rotor, kg (0.25; uncertain, one draw for both rotors).
    d : float
        Distance from the centre to each rotor, m (0.3; uncertain).
    mu : float
        Lateral drag coefficient, kg/s (0.1; uncertain).
    g : float
        Gravitational acceleration, m/s^2 (9.81; never drawn).
    saturate : bool
        Clip fr and fl to ``[0, f_max]`` inside the plant (default false).
    f_max : float
        Largest rotor thrust, N (10), used when ``saturate`` is true.
    wind : bool
        Add the ``F_wind`` input (default false).
    alpha : float
        Relative uncertainty of mc, Jc, mr, d, mu (see :class:`~blocks.plants.base.Plant`).
    x0 : vector
        Initial state ``[z, h, theta, zdot, hdot, thetadot]``, m, m, rad, m/s, m/s, rad/s.
    substeps : int
        RK4 substeps per sample period.
    """

    parameters = {
        "mc": Param(1.0, "kg", "mass of the centre pod"),
        "Jc": Param(0.0042, "kg m^2", "moment of inertia of the centre pod"),
        "mr": Param(0.25, "kg", "mass of each rotor"),
        "d": Param(0.3, "m", "distance from the centre to each rotor"),
        "mu": Param(0.1, "kg/s", "lateral drag coefficient"),
        "g": Param(9.81, "m/s^2", "gravitational acceleration"),
        "saturate": Param(False, "", "clip fr and fl to [0, f_max] inside the plant", kind="bool"),
        "f_max": Param(10.0, "N", "largest rotor thrust (used when saturate is true)"),
        "wind": Param(False, "", "add the F_wind input, a lateral force on the body", kind="bool"),
        "x0": Param([0.0] * 6, "[m, m, rad, m/s, m/s, rad/s]",
                    "initial state [z, h, theta, zdot, hdot, thetadot]", kind="vector"),
    }
    states = (("z", "m"), ("h", "m"), ("theta", "rad"), ("zdot", "m/s"), ("hdot", "m/s"), ("thetadot", "rad/s"))
    inputs = (("fr", "N", "thrust of the right rotor"), ("fl", "N", "thrust of the left rotor"))
    outputs = ("z", "h", "theta")
    constants = ("mc", "Jc", "mr", "d", "mu", "g")
    uncertain = ("mc", "Jc", "mr", "d", "mu")
    positive = ("mc", "Jc", "mr", "d")
    nonnegative = ("mu",)

    def setup(self) -> None:
        f_max = self.p["f_max"]
        if not (np.isfinite(f_max) and f_max > 0):
            raise BlockError(f"parameter 'f_max' must be positive, got {f_max:g}", param="f_max")
        super().setup()
        if self.p["wind"]:
            self.declare_input("F_wind", 1, "N", "lateral force on the body (wind)")

    def equations(self, xp, t: float, x: tuple, u: tuple, v: dict) -> tuple:
        mc, Jc, mr, d, mu, g = v["mc"], v["Jc"], v["mr"], v["d"], v["mu"], v["g"]
        _, _, theta, zdot, hdot, thetadot = x
        fr, fl = u[0], u[1]
        wind = u[2] if self.p["wind"] else 0.0
        if self.p["saturate"]:
            fr = xp.clip(fr, 0.0, self.p["f_max"])
            fl = xp.clip(fl, 0.0, self.p["f_max"])
        mass = mc + 2 * mr
        F = fr + fl
        zddot = (-F * xp.sin(theta) - mu * zdot + wind) / mass
        hddot = -g + F * xp.cos(theta) / mass
        thetaddot = d * (fr - fl) / (Jc + 2 * mr * d**2)
        return zdot, hdot, thetadot, zddot, hddot, thetaddot
