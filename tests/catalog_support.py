"""Helpers shared by the design-study catalog tests (tests/test_catalog_*.py)."""

from __future__ import annotations

import math

import numpy as np


def all_ports(diagram) -> list[tuple[str, str]]:
    """Every output port of a loaded diagram, to record them all."""
    return [(b, p.name) for b, blk in diagram.blocks.items() for p in blk.output_ports]


def sig(run, port: str, row: int = 0, col: int = 0) -> np.ndarray:
    """One component of a recorded signal, ``"block.port"``, over time."""
    block, name = port.split(".")
    return run.signals[(block, name)][:, row, col]


def to_control(G):
    """A transfer-function parameter as a ``control.TransferFunction`` (the loader keeps its own SISO class)."""
    return G.to_control() if hasattr(G, "to_control") else G


def same_tf(G, H, rtol=1e-9):
    """Transfer functions equal up to a common scale of numerator and denominator."""
    G, H = to_control(G), to_control(H)
    gn, gd = np.trim_zeros(np.ravel(G.num[0][0]), "f"), np.trim_zeros(np.ravel(G.den[0][0]), "f")
    hn, hd = np.trim_zeros(np.ravel(H.num[0][0]), "f"), np.trim_zeros(np.ravel(H.den[0][0]), "f")
    scale = hd[0] / gd[0]
    np.testing.assert_allclose(gd * scale, hd, rtol=rtol, atol=1e-12 * np.abs(hd).max())
    np.testing.assert_allclose(gn * scale, hn, rtol=rtol, atol=1e-12 * np.abs(hn).max())



def pair(wn: float, zeta: float) -> np.ndarray:
    """The complex pole pair of ``s^2 + 2 zeta wn s + wn^2`` (zeta < 1)."""
    wd = wn * math.sqrt(1 - zeta**2)
    return np.array([-zeta * wn + 1j * wd, -zeta * wn - 1j * wd])
