"""Cost per step of the flagship loop: the engine against a hand-written numpy loop, same run.

    python bench/flagship.py [--t-final 50] [--repeat 3] [--json bench/results/flagship.json]

Rows: the engine without logging, the engine with MCAP logging, and a
hand-written numpy loop of the same design (the diagram's own parameter values,
Tustin-discretized controllers, the book's dirty derivative, RK4 plant with one
step per Ts). The trajectories are compared (max |phi| difference printed) so
the rows time the same computation. Ratios are against the hand loop measured
in this run.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from runner.diagram.load import load  # noqa: E402
from runner.simulation import simulate  # noqa: E402
from runner.diagram.parameters import PARAMETER_NAMESPACE  # noqa: E402

from loops import FilterBank, tustin_ss  # noqa: E402  (bench/ is this script's folder)

num, den = PARAMETER_NAMESPACE["num"], PARAMETER_NAMESPACE["den"]

FLAGSHIP = ROOT / "diagrams" / "satellite_loopshape.json"


def hand_loop(p: dict, Ts: float, n_steps: int) -> np.ndarray:
    """The flagship written out by hand with numpy arrays; returns phi per step."""
    Js, Jp, k, b = p["Js"], p["Jp"], p["k"], p["b"]
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-k / Js, k / Js, -b / Js, b / Js], [k / Jp, -k / Jp, b / Jp, -b / Jp]])
    B = np.array([0, 0, 1 / Js, 0])
    bank = FilterBank({name: tustin_ss(num(p[name]), den(p[name]), Ts) for name in ("F", "Cout", "Cin")})
    sigma = p["sigma"]
    beta = (2 * sigma - Ts) / (2 * sigma + Ts)
    x = np.zeros(4)
    d_phi = d_th = 0.0
    phi_prev = th_prev = 0.0
    amp, period, tau_max = p["phi_step"], p["period"], p["tau_max"]
    half = int(round(period / 2 / Ts))
    out = np.empty(n_steps + 1)

    def f(x, tau):
        return A @ x + B * tau

    for i in range(n_steps + 1):
        theta, phi = x[0], x[1]
        ref = amp if (i // half) % 2 == 0 else 0.0
        rf = bank.out("F", ref)
        d_phi = beta * d_phi + (1 - beta) / Ts * (phi - phi_prev)
        d_th = beta * d_th + (1 - beta) / Ts * (theta - th_prev)
        e_phi = rf - phi
        theta_r = bank.out("Cout", e_phi) - p["kD_phi"] * d_phi
        e_th = theta_r - theta
        tau = float(np.clip(bank.out("Cin", e_th) - p["kD_th"] * d_th, -tau_max, tau_max))
        out[i] = phi
        if i == n_steps:
            break
        bank.update("F", ref)
        bank.update("Cout", e_phi)
        bank.update("Cin", e_th)
        phi_prev, th_prev = phi, theta
        k1 = f(x, tau)
        k2 = f(x + Ts / 2 * k1, tau)
        k3 = f(x + Ts / 2 * k2, tau)
        k4 = f(x + Ts * k3, tau)
        x = x + Ts / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return out


def best_of(fn, repeat: int) -> tuple[float, object]:
    best, result = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-final", type=float, default=50.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", default=str(ROOT / "bench" / "results" / "flagship.json"))
    args = ap.parse_args()

    diagram = load(FLAGSHIP, t_final=args.t_final)
    n = diagram.n_steps
    steps = n + 1
    p = diagram.parameters
    rows = {}

    t_hand, phi_hand = best_of(lambda: hand_loop(p, diagram.Ts, n), args.repeat)
    rows["hand-written numpy loop"] = t_hand

    def engine(log_path=None):
        d = load(FLAGSHIP, t_final=args.t_final)
        return simulate(d, log_path=log_path, record=[("satellite", "phi")])

    t_eng, res = best_of(engine, args.repeat)
    rows["engine, no log"] = t_eng
    with tempfile.TemporaryDirectory() as tmp:
        t_log, _ = best_of(lambda: engine(Path(tmp) / "b.mcap"), args.repeat)
    rows["engine, MCAP log"] = t_log

    diff = float(np.max(np.abs(res.signals[("satellite", "phi")][:, 0, 0] - phi_hand)))
    print(f"flagship satellite_loopshape, {steps} steps (t_final {args.t_final:g} s, Ts {diagram.Ts:g} s)")
    print(f"max |phi engine - phi hand loop| = {diff:.3e} rad")
    print(f"{'variant':28s} {'us/step':>10s} {'x hand loop':>12s}")
    result = {"steps": steps, "t_final": args.t_final, "max_abs_diff_phi": diff, "rows": {}}
    for name, seconds in rows.items():
        us = seconds / steps * 1e6
        ratio = seconds / t_hand
        result["rows"][name] = {"us_per_step": us, "ratio_vs_hand_numpy": ratio}
        print(f"{name:28s} {us:10.2f} {ratio:12.2f}")
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"written {out}")
    return 0 if diff < 1e-9 else 1


if __name__ == "__main__":
    sys.exit(main())
