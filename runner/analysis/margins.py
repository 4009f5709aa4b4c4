"""Gain and phase margins of a discrete-time loop transfer, from its frequency response.

With ``L(e^{j w Ts})`` the loop transfer (negative feedback, closed loop ``1/(1+L)``)
on ``0 <= w <= pi/Ts``:

- a phase crossover ``w_pc`` is where ``L`` is real and negative (``Im L = 0``,
  ``Re L < 0``; also at ``w = 0`` and at the Nyquist frequency when ``L`` is finite and
  negative there); its gain margin is ``GM = 1/|L(w_pc)|``, in dB ``-20 log10 |L(w_pc)|``;
- a gain crossover ``w_gc`` is where ``|L| = 1``; its phase margin is
  ``PM = (angle L(w_gc) mod 360 deg) - 180 deg``.

Crossings are bracketed on a logarithmic grid of :data:`GRID_POINTS` frequencies
from ``1e-6 pi/Ts`` to ``pi/Ts`` and refined by Brent's method on ``Im L`` and
``log |L|``. The margins reported are the smallest, as python-control's
``stability_margins``: the gain margin with the smallest ``|log GM|``, the phase
margin with the smallest ``|PM|``; infinite where there is no crossing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Grid frequencies per run of margins (6 decades below the Nyquist frequency).
GRID_POINTS = 6000
#: The grid's lowest frequency as a fraction of the Nyquist frequency.
GRID_LOW = 1e-6


@dataclass
class Margins:
    """Margins of a loop transfer; lists are ordered by frequency.

    Attributes
    ----------
    gain_margin_db, phase_margin_deg : float
        The smallest margins (``inf`` without a crossing).
    gain_crossover_rad_s : list of float
        Frequencies where ``|L| = 1``, with ``phase_margins_deg`` there.
    phase_crossover_rad_s : list of float
        Frequencies where ``L`` is real and negative, with ``gain_margins_db`` there.
    """

    gain_margin_db: float
    phase_margin_deg: float
    gain_crossover_rad_s: list[float]
    phase_crossover_rad_s: list[float]
    gain_margins_db: list[float]
    phase_margins_deg: list[float]

    def as_json(self) -> dict:
        """The margins as JSON values (an infinite margin as null)."""
        def value(x: float):
            return float(x) if np.isfinite(x) else None

        return {"gain_margin_db": value(self.gain_margin_db), "phase_margin_deg": value(self.phase_margin_deg),
                "gain_crossover_rad_s": [value(w) for w in self.gain_crossover_rad_s],
                "phase_crossover_rad_s": [value(w) for w in self.phase_crossover_rad_s],
                "gain_margins_db": [value(g) for g in self.gain_margins_db],
                "phase_margins_deg": [value(p) for p in self.phase_margins_deg]}


def response(L, omega: np.ndarray) -> np.ndarray:
    """``L(e^{j w Ts})`` of a SISO discrete-time system at the frequencies ``omega`` (rad/s)."""
    z = np.exp(1j * np.asarray(omega, dtype=float) * L.dt)
    return np.asarray(L(z, warn_infinite=False)).reshape(z.shape)


def margins(L) -> Margins:
    """Gain and phase margins of the SISO discrete-time loop transfer ``L`` (see the module docstring)."""
    from scipy.optimize import brentq

    nyquist = np.pi / L.dt
    grid = np.geomspace(GRID_LOW * nyquist, nyquist, GRID_POINTS)[:-1]
    values = response(L, grid)

    def imag(w: float) -> float:
        return float(response(L, np.array([w]))[0].imag)

    def log_gain(w: float) -> float:
        return float(np.log(np.abs(response(L, np.array([w]))[0])))

    phase_cross = [brentq(imag, grid[i], grid[i + 1], xtol=1e-14, rtol=1e-13)
                   for i in _sign_changes(values.imag)]
    with np.errstate(divide="ignore"):
        gains = np.log(np.abs(values))
    gain_cross = [brentq(log_gain, grid[i], grid[i + 1], xtol=1e-14, rtol=1e-13) for i in _sign_changes(gains)]
    ends = [w for w in (0.0, nyquist) if _finite_real(L, w)]
    phase_cross = sorted(w for w in ends + phase_cross if response(L, np.array([w]))[0].real < 0)
    at_pc = response(L, np.array(phase_cross))
    at_gc = response(L, np.array(gain_cross))
    with np.errstate(divide="ignore"):
        gm_db = list(-20 * np.log10(np.abs(at_pc)))
    pm = list(np.remainder(np.degrees(np.angle(at_gc)), 360.0) - 180.0)
    return Margins(min(gm_db, key=abs, default=np.inf), min(pm, key=abs, default=np.inf),
                   gain_cross, phase_cross, gm_db, pm)


def _sign_changes(values: np.ndarray) -> np.ndarray:
    finite = np.isfinite(values[:-1]) & np.isfinite(values[1:])
    return np.nonzero(finite & (np.sign(values[:-1]) * np.sign(values[1:]) < 0))[0]


def _finite_real(L, w: float) -> bool:
    """Whether ``L`` is finite at ``z = 1`` or ``z = -1`` (where it is real): no pole there."""
    z = np.exp(1j * w * L.dt)
    return bool(np.min(np.abs(np.linalg.eigvals(L.A) - z), initial=np.inf) > 1e-6)
