"""Loop transfers of design-study diagrams rebuilt with python-control from the book's equations.

Each builder takes the loaded diagram (for its tuning parameters) and returns the discrete
loop transfer as the engine runs it: controllers discretized by Tustin (the blocks'
default, the book's digital PID), plants by ZOH (the engine holds the input over Ts).
Everything is combined in state space: products of discrete transfer functions lose the
low-frequency response to cancellation (the satellite's loops have 20 states).
"""

from __future__ import annotations

import control as ct
import numpy as np

TS = 0.01
SIGMA = 0.05


def tustin(sys):
    """Tustin of one low-order factor (the bilinear map of a product is the product of the maps)."""
    return ct.c2d(ct.ss(sys), TS, "tustin")


def dirty_derivative():
    """The book's dirty derivative s/(sigma s + 1), Tustin."""
    return tustin(ct.tf([1, 0], [SIGMA, 1]))


def pid(kp, ki, kd):
    """kp + ki/s + kd s/(sigma s + 1), each term Tustin (the PID block's difference equations)."""
    return kp + ki * tustin(ct.tf([1], [1, 0])) + kd * dirty_derivative()


def arm_plant(theta0=0.0, m=0.5, l=0.3, b=0.01, g=9.8):
    """The arm linearized by hand at theta0 (book A.2): (m l^2/3) th'' = tau - b th' - m g l/2 cos th, so
    d th''/d th = (3 g / 2 l) sin(theta0)."""
    b0 = 3 / (m * l**2)
    return ct.c2d(ct.ss(ct.tf([b0], [1, 3 * b / (m * l**2), -3 * g / (2 * l) * np.sin(theta0)])), TS, "zoh")


def satellite_plants(Js=5.0, Jp=1.0, k=0.15, b=0.05):
    """(tau -> theta, tau -> phi) of the book's satellite (C.2), ZOH."""
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-k / Js, k / Js, -b / Js, b / Js], [k / Jp, -k / Jp, b / Jp, -b / Jp]])
    P = ct.c2d(ct.ss(A, [[0], [0], [1 / Js], [0]], np.eye(4)[:2], 0), TS, "zoh")
    return P[0, 0], P[1, 0]


def mass_plant(m=5.0, k=3.0, b=0.5):
    """The book's mass-spring-damper (D.2), m z'' + b z' + k z = F, ZOH."""
    return ct.c2d(ct.ss(ct.tf([1], [m, b, k])), TS, "zoh")


def mass_controller(diagram):
    p = diagram.parameters
    return pid(p["kp"], p["ki"], p["kd"])


def mass_pid(diagram):
    return mass_controller(diagram) * mass_plant()


def arm_controller_at(diagram, theta0):
    """The arm PID of arm_pid.json held at theta0, from -theta to tau: the integral scaled by
    cos(theta0) and the gravity feedforward m g l/2 cos(theta) fed back with slope -(m g l/2) sin(theta0)."""
    p = diagram.parameters
    return pid(p["kp"], p["ki"] * np.cos(theta0), p["kd"]) + 0.5 * 9.8 * 0.3 / 2 * np.sin(theta0)


def arm_pid_at(theta0):
    def build(diagram):
        return arm_controller_at(diagram, theta0) * arm_plant(theta0)
    return build


def arm_loopshape(diagram):
    """C(s) of the book's A.18 design on the arm at theta = 0 (the feedforward's slope is zero there)."""
    p = diagram.parameters
    s = ct.tf("s")
    factors = [(s + 0.7) / (s + 0.7 / 10), 10 * (s + 30 / np.sqrt(10)) / (s + 30 * np.sqrt(10)),
               50 / (s + 50), 150 / (s + 150)]
    C = pid(p["kp"], p["ki"], p["kd"])
    for factor in factors:
        C = C * tustin(factor)
    return C * arm_plant()


def _satellite_controllers(diagram):
    s = ct.tf("s")
    p = diagram.parameters
    Cin = tustin(30 * 10 / (s + 10))
    Cout = tustin(0.5 * (s + 0.4) / s) * tustin(3 / (s + 3))
    D = dirty_derivative()
    return Cin, Cout, p["kD_th"] * D, p["kD_phi"] * D


def satellite_loopshape_tau(diagram):
    """Opened at the torque: tau = Cin (theta_r - theta) - kD_th D theta, theta_r = -(Cout + kD_phi D) phi."""
    Cin, Cout, Dth, Dphi = _satellite_controllers(diagram)
    P1, P2 = satellite_plants()
    return Cin * (Cout + Dphi) * P2 + (Cin + Dth) * P1


def satellite_loopshape_outer(diagram):
    """Opened at theta_r, the inner loop closed: theta_r -> phi is Cin P2 / (1 + (Cin + kD_th D) P1)."""
    Cin, Cout, Dth, Dphi = _satellite_controllers(diagram)
    P1, P2 = satellite_plants()
    return (Cout + Dphi) * Cin * P2 * ct.feedback(1, (Cin + Dth) * P1)
