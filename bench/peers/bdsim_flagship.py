"""The flagship loop as a bdsim user builds it: a bdsim block diagram with a 100 Hz clock.

Blocks: ``WAVEFORM`` (square reference), ``LTI_SISO_S`` for the prefilter F,
the controllers Cout and Cin (their Tustin discretizations, computed with
scipy, as bdsim's sampled blocks take z-domain coefficients) and the two
dirty derivatives (``(1-beta)/Ts (z - 1)/(z - beta)``), ``GAIN``, ``SUM``,
``CLIP`` for the torque limit, and the satellite either

- all-discrete: ``LTI_SS_S`` holding the ZOH discretization of the 4-state
  plant (exact for the held torque), or
- continuous: ``LTI_SS`` behind a clocked ``ZOH`` on the torque, integrated
  by bdsim between clock ticks with scipy's ``solve_ivp`` (RK45 at its
  default tolerances, bdsim's default).

Either differs from the runtime's one RK4 step per Ts by integration error
only, about 1e-12 rad over these runs (phi is up to 0.54 rad).

bdsim's clock first ticks at ``t = Ts`` (its sampled blocks first update
there, not at 0), so the whole loop runs one sample late; the reference is
delayed (``WAVEFORM`` phase) so that bdsim's phi at
``(k + 1) Ts`` is the runtime's phi at ``k Ts``, which :func:`run` returns.

:func:`build` makes the compiled diagram, :func:`run` simulates it.
"""

from __future__ import annotations

import numpy as np


def _tustin_tf(num, den, Ts):
    from scipy.signal import cont2discrete

    numd, dend, _ = cont2discrete((num, den), Ts, method="bilinear")
    return np.ravel(numd), np.ravel(dend)


def _multi_output(cls):
    """``cls`` with one scalar per output port.

    bdsim 1.4.0's LTI_SS and LTI_SS_S declare one output port per row of C
    but return the whole output vector on the first one, which its own
    port check rejects for more than one row; this returns ``C x`` row by row.
    """

    class MultiOutput(cls):
        def output(self, t, u, x):
            return list(self.C @ x)

    MultiOutput.__name__ = cls.__name__
    return MultiOutput


def build(design: dict, continuous_plant: bool = False):
    """The compiled bdsim diagram of the flagship; returns ``(sim, bd, phi_port)``."""
    import bdsim
    from bdsim.blocks.continuous import LTI_SS
    from bdsim.blocks.sampled import LTI_SS_S
    from scipy.signal import cont2discrete

    Ts = design["Ts"]
    Js, Jp, k, b = (design[n] for n in ("Js", "Jp", "k", "b"))
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1],
                  [-k / Js, k / Js, -b / Js, b / Js], [k / Jp, -k / Jp, b / Jp, -b / Jp]])
    B = np.array([[0], [0], [1 / Js], [0]])
    C = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    sigma = design["sigma"]
    beta = (2 * sigma - Ts) / (2 * sigma + Ts)
    g = (1 - beta) / Ts

    sim = bdsim.BDSim(sysargs=False, graphics=False, animation=False, progress=False, quiet=True,
                      banner=False)
    bd = sim.blockdiagram()
    clock = bd.clock(Ts, "s")
    amp = design["phi_step"] / 2
    # The whole loop runs one tick late (see the module docstring), so the reference is
    # delayed too: by half a sample, which at the ticks is the value one sample earlier,
    # with the wave's edges (multiples of Ts) half a sample away from any tick.
    ref = bd.WAVEFORM(wave="square", freq=1 / design["period"], phase=Ts / 2 / design["period"],
                      amplitude=amp, offset=amp, name="phi_ref")
    F = bd.LTI_SISO_S(clock, *_tustin_tf(*design["F"], Ts), name="F")
    Cout = bd.LTI_SISO_S(clock, *_tustin_tf(*design["Cout"], Ts), name="Cout")
    Cin = bd.LTI_SISO_S(clock, *_tustin_tf(*design["Cin"], Ts), name="Cin")
    phidot = bd.LTI_SISO_S(clock, [g, -g], [1, -beta], name="phidot")
    thetadot = bd.LTI_SISO_S(clock, [g, -g], [1, -beta], name="thetadot")
    kD_phi = bd.GAIN(design["kD_phi"], name="kD_phi")
    kD_th = bd.GAIN(design["kD_th"], name="kD_th")
    e_phi = bd.SUM("+-", name="e_phi")
    theta_r = bd.SUM("+-", name="theta_r")
    e_th = bd.SUM("+-", name="e_th")
    tau_unsat = bd.SUM("+-", name="tau_unsat")
    tau = bd.CLIP(min=-design["tau_max"], max=design["tau_max"], name="tau")
    if continuous_plant:
        plant = _multi_output(LTI_SS)(A=A, B=B, C=C, name="satellite", bd=bd)
    else:
        Ad, Bd, Cd, _, _ = cont2discrete((A, B, C, np.zeros((2, 1))), Ts, method="zoh")
        plant = _multi_output(LTI_SS_S)(clock, A=Ad, B=Bd, C=Cd, name="satellite", bd=bd)

    bd.connect(ref, F)
    bd.connect(F, e_phi[0])
    bd.connect(plant[1], e_phi[1], phidot)
    bd.connect(e_phi, Cout)
    bd.connect(phidot, kD_phi)
    bd.connect(Cout, theta_r[0])
    bd.connect(kD_phi, theta_r[1])
    bd.connect(theta_r, e_th[0])
    bd.connect(plant[0], e_th[1], thetadot)
    bd.connect(e_th, Cin)
    bd.connect(thetadot, kD_th)
    bd.connect(Cin, tau_unsat[0])
    bd.connect(kD_th, tau_unsat[1])
    bd.connect(tau_unsat, tau)
    if continuous_plant:
        hold = bd.ZOH(clock, name="tau_hold")
        bd.connect(tau, hold)
        bd.connect(hold, plant)
    else:
        bd.connect(tau, plant)
    bd.compile(report=False, verbose=False)
    return sim, bd, plant[1]


def run(model, t_final: float, Ts: float) -> np.ndarray:
    """Simulate ``model`` (from :func:`build`) one tick past ``t_final``.

    Returns phi at ``t = (k + 1) Ts``, k = 0..round(t_final/Ts): the runtime's
    phi at ``k Ts`` (bdsim's loop starts one tick late).
    """
    sim, bd, phi = model
    n = int(round(t_final / Ts))
    out = sim.run(bd, T=(n + 1) * Ts, watch=[phi])
    t = np.asarray(out.t, dtype=float)
    y = np.asarray(out.y, dtype=float)[:, 0]
    # one sample per tick: the last value recorded at each t = (k+1) Ts
    grid = np.arange(1, n + 2) * Ts
    idx = np.searchsorted(t, grid + Ts * 1e-6, side="right") - 1
    return y[np.clip(idx, 0, len(y) - 1)]
