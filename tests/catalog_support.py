"""Helpers shared by the design-study catalog tests (tests/test_catalog_*.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest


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


def assert_observer_block(obs, L, poles, A, B, C) -> None:
    """An Observer block holds the design model, the gain ``L`` and the book's 10 substeps; ``A - L C`` has ``poles``."""
    np.testing.assert_allclose(obs.p["L"], L, rtol=1e-9)
    for name, value in (("A", A), ("B", B), ("C", C)):
        np.testing.assert_allclose(obs.p[name], value, rtol=1e-12)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A - obs.p["L"] @ C)), np.sort_complex(poles),
                               atol=1e-9)
    assert obs.p["substeps"] == 10


def assert_dist_observer_block(obs, L, Ld, A2, C2, poles) -> None:
    """A DisturbanceObserver block holds ``L`` and ``Ld``; the augmented ``A2 - [L; Ld] C2`` has ``poles``."""
    np.testing.assert_allclose(obs.p["L"], L, rtol=1e-9)
    np.testing.assert_allclose(obs.p["Ld"], Ld, rtol=1e-9)
    L2 = np.vstack([obs.p["L"], obs.p["Ld"]])
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A2 - L2 @ C2)), np.sort_complex(poles),
                               atol=1e-9)


def cascade_loop(A, B, C, p: dict, Ts: float | None = None):
    """z_r -> (z, F) of a successive-loop loopshaping design on the 4-state model ``(A, B, C)``, outputs
    (z, theta): prefilter ``p["Fpre"]``, outer ``p["Cout"]`` (z error to theta_r), inner ``p["Cin"]``
    (theta error to F); without the saturations; ZOH plant and Tustin controllers when discrete."""
    import control as ct

    plant = ct.ss(A, B, C, np.zeros((2, 1)), inputs="F", outputs=["z", "theta"], name="plant")
    parts = [(p["Fpre"], "r", "rf", "prefilter"), (p["Cout"], "e_z", "theta_r", "Cout"), (p["Cin"], "e_th", "F", "Cin")]
    dt = 0 if Ts is None else Ts
    systems = [plant if Ts is None else ct.sample_system(plant, Ts, "zoh", name="plant")]
    for G, inp, out, name in parts:
        sys_ = ct.ss(to_control(G))
        if Ts is not None:
            sys_ = ct.sample_system(sys_, Ts, "tustin")
        systems.append(ct.ss(sys_, inputs=inp, outputs=out, name=name))
    systems += [ct.summing_junction(["rf", "-z"], "e_z", dt=dt, name="sum_z"),
                ct.summing_junction(["theta_r", "-theta"], "e_th", dt=dt, name="sum_th")]
    return ct.interconnect(systems, inputs="r", outputs=["z", "F"])


def run_cache(path):
    """``get(design, batch=1, t_final=None, **overrides)``: the diagram ``path(design)`` run once per
    arguments with every port recorded (compiled for one sample, numpy for a batch), checked to end ok."""
    from runner.diagram.load import load
    from runner.simulation import simulate

    cache = {}

    def get(design: str, batch: int = 1, t_final: float | None = None, **overrides):
        key = (design, batch, t_final, repr(sorted(overrides.items())))
        if key not in cache:
            diagram = load(path(design), overrides=overrides, t_final=t_final)
            result = simulate(diagram, record=all_ports(diagram), batch=batch)
            assert result.status == "ok", result.error
            cache[key] = result
        return cache[key]

    return get


def at(run, t: float) -> int:
    """The step index of time ``t`` in a run."""
    k = int(round(t / (run.t[1] - run.t[0])))
    assert run.t[k] == pytest.approx(t)
    return k
