"""The single link arm's linear design model, shared by the block tests of state feedback and observers."""

from __future__ import annotations

import numpy as np

TS = 0.01
ARM = {"m": 0.5, "l": 0.3, "g": 9.8, "b": 0.01}


def arm_model():
    """``(A, B, C)`` of theta'' = 3/(m l^2) (tau - b thetadot), state [theta, thetadot], theta measured."""
    m, l, b = ARM["m"], ARM["l"], ARM["b"]
    A = np.array([[0.0, 1.0], [0.0, -3 * b / (m * l**2)]])
    B = np.array([[0.0], [3 / (m * l**2)]])
    C = np.array([[1.0, 0.0]])
    return A, B, C


def arm_zoh():
    """The exact (zero-order-hold) discretization of :func:`arm_model` at ``TS``: ``(Ad, Bd)``."""
    from scipy.signal import cont2discrete

    A, B, C = arm_model()
    Ad, Bd, *_ = cont2discrete((A, B, C, np.zeros((1, 1))), TS, method="zoh")
    return Ad, Bd
