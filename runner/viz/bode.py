"""The Bode plot of a loop transfer with its margins: ``runner margins --plot FILE.png``.

Magnitude ``20 log10 |L(e^{j w Ts})|`` (dB) and phase ``angle L`` (deg, unwrapped) against
``w`` (rad/s, logarithmic, up to the Nyquist frequency ``pi/Ts``), with 0 dB and
-180 deg marked, the gain crossovers (where the phase margin is read) and the phase
crossovers (where the gain margin is read). matplotlib through its Agg canvas only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from runner.analysis.margins import Margins, response
from runner.viz.plot import FIGURE_FORMATS, check_output_path

#: Frequencies drawn, from 1e-4 of the Nyquist frequency up to it.
POINTS = 2000


def plot_bode(L, result: Margins, out_path, title: str) -> Path:
    """Draw the Bode plot of ``L`` with ``result`` marked and write it to ``out_path``.

    Raises :class:`runner.viz.plot.PlotError` for a directory or an unsupported file type.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out = Path(out_path)
    check_output_path(out, FIGURE_FORMATS)
    nyquist = np.pi / L.dt
    omega = np.geomspace(1e-4 * nyquist, nyquist, POINTS)
    values = response(L, omega)
    fig = Figure(figsize=(6.4, 5.6), layout="constrained")
    FigureCanvasAgg(fig)
    fig.suptitle(f"{title}\nGM = {result.gain_margin_db:.3g} dB, PM = {result.phase_margin_deg:.3g} deg")
    mag_ax, phase_ax = fig.subplots(2, 1, sharex=True)
    with np.errstate(divide="ignore"):
        mag_ax.semilogx(omega, 20 * np.log10(np.abs(values)), color="C0")
    phase = np.degrees(np.unwrap(np.angle(values)))
    # unwrap from the phase at the lowest frequency, put in (-360, 0] as the book draws it
    phase -= 360.0 * np.ceil(phase[0] / 360.0)
    phase_ax.semilogx(omega, phase, color="C0")
    mag_ax.axhline(0.0, color="k", linewidth=0.8)
    for k in range(int(np.floor(phase.min() / 180.0)), int(np.ceil(phase.max() / 180.0)) + 1):
        if k % 2:
            phase_ax.axhline(180.0 * k, color="k", linewidth=0.8)
    for w in result.gain_crossover_rad_s:
        for ax in (mag_ax, phase_ax):
            ax.axvline(w, color="C2", linestyle="--", linewidth=0.9)
    for w in result.phase_crossover_rad_s:
        for ax in (mag_ax, phase_ax):
            ax.axvline(max(w, omega[0]), color="C3", linestyle=":", linewidth=0.9)
    mag_ax.set_ylabel("|L| [dB]")
    phase_ax.set_ylabel("angle L [deg]")
    phase_ax.set_xlabel("w [rad/s]")
    for ax in (mag_ax, phase_ax):
        ax.grid(True, which="both", alpha=0.3)
    mag_ax.plot([], [], color="C2", linestyle="--", label="gain crossover (PM)")
    mag_ax.plot([], [], color="C3", linestyle=":", label="phase crossover (GM)")
    mag_ax.legend(fontsize=8, loc="best")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    return out
