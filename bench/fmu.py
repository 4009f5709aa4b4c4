"""FMU overhead: `runner run` of a lone FMU against a bare fmpy loop, whole process against whole process.

    python bench/fmu.py [--steps 100000] [--repeats 3]

The model is the Van der Pol oscillator (``fmus/src/events/models/vanderpol.c``,
two states, both outputs), built as an FMI 2.0 FMU with model exchange and
co-simulation (``tests/fmu/event_fmus.py``). Rows, each a fresh Python process
timed from start to exit (the best of ``--repeats``):

* ``bare fmpy CS``: fmpy's ``FMU2Slave``, ``doStep`` + ``getReal`` of both outputs per step;
* ``runner run CS``: the diagram with the FMU block alone, the MCAP log written;
* ``bare fmpy ME``: fmpy's ``FMU2Model``, RK4 at Ts with ``setTime``,
  ``setContinuousStates``, ``getDerivatives`` per stage, ``completedIntegratorStep``
  and ``getReal`` of the outputs per step;
* ``runner run ME``: the same diagram with ``interface: model_exchange``, logged.

The ratios are against the bare loop of the same interface, measured in this run.
Nothing asserts a timing.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TS = 0.01

BARE_CS = """
import sys, fmpy
from fmpy.fmi2 import FMU2Slave
path, n, ts = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
md = fmpy.read_model_description(path)
fmu = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(path), modelIdentifier=md.coSimulation.modelIdentifier)
fmu.instantiate(); fmu.setupExperiment(startTime=0.0); fmu.enterInitializationMode(); fmu.exitInitializationMode()
vrs = [0, 1]
rows = [fmu.getReal(vrs)]
for k in range(n):
    fmu.doStep(k * ts, ts)
    rows.append(fmu.getReal(vrs))
fmu.terminate(); fmu.freeInstance()
"""

BARE_ME = """
import sys, fmpy, numpy as np
from fmpy.fmi2 import FMU2Model
path, n, ts = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
md = fmpy.read_model_description(path)
fmu = FMU2Model(guid=md.guid, unzipDirectory=fmpy.extract(path), modelIdentifier=md.modelExchange.modelIdentifier)
fmu.instantiate(); fmu.setupExperiment(startTime=0.0); fmu.enterInitializationMode(); fmu.exitInitializationMode()
while fmu.newDiscreteStates()[0]:
    pass
fmu.enterContinuousTimeMode()
x = np.zeros(2); dx = np.zeros(2)
fmu.getContinuousStates(x.ctypes.data_as(fmpy.fmi2.POINTER(fmpy.fmi2.c_double)), 2)
px = x.ctypes.data_as(fmpy.fmi2.POINTER(fmpy.fmi2.c_double))
pdx = dx.ctypes.data_as(fmpy.fmi2.POINTER(fmpy.fmi2.c_double))

def f(t, state):
    x[:] = state
    fmu.setTime(t); fmu.setContinuousStates(px, 2); fmu.getDerivatives(pdx, 2)
    return dx.copy()

vrs = [0, 1]
state = x.copy()
rows = [fmu.getReal(vrs)]
for k in range(n):
    t = k * ts
    k1 = f(t, state); k2 = f(t + ts / 2, state + ts / 2 * k1)
    k3 = f(t + ts / 2, state + ts / 2 * k2); k4 = f(t + ts, state + ts * k3)
    state = state + ts / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    x[:] = state
    fmu.setTime(t + ts); fmu.setContinuousStates(px, 2)
    fmu.completedIntegratorStep()
    rows.append(fmu.getReal(vrs))
fmu.terminate(); fmu.freeInstance()
"""


def timed(cmd: list[str], repeats: int) -> float:
    """Best wall-clock seconds of ``repeats`` runs of ``cmd`` (each must exit 0)."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
        elapsed = time.perf_counter() - start
        if done.returncode != 0:
            raise SystemExit(f"{' '.join(cmd[:4])} ... failed:\n{done.stderr}")
        best = min(best, elapsed)
    return best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    sys.path.insert(0, str(REPO))
    from tests.fmu.event_fmus import build

    with tempfile.TemporaryDirectory(prefix="bench-fmu-") as tmp:
        work = Path(tmp)
        fmu = build("VanDerPol", "2.0", work)
        rows = []
        for interface, bare in (("cosimulation", BARE_CS), ("model_exchange", BARE_ME)):
            diagram = {"name": f"vanderpol_{interface}", "Ts": TS, "t_final": args.steps * TS,
                       "blocks": {"vdp": {"type": "FMU", "params": {"path": str(fmu), "interface": interface}}},
                       "connections": []}
            path = work / f"{interface}.json"
            path.write_text(json.dumps(diagram))
            base = timed([sys.executable, "-c", bare, str(fmu), str(args.steps), str(TS)], args.repeats)
            ours = timed([sys.executable, "-m", "runner.cli", "run", str(path), "-o", str(work / "out.mcap"),
                          "--quiet"], args.repeats)
            short = "CS" if interface == "cosimulation" else "ME"
            rows.append((f"bare fmpy {short}", base, 1.0))
            rows.append((f"runner run {short} (logged)", ours, ours / base))
    print(f"Van der Pol FMU (FMI 2.0), {args.steps} steps of {TS} s, whole processes, best of {args.repeats}")
    print(f"{'row':<28} {'s':>8} {'x bare':>8}")
    for name, seconds, ratio in rows:
        print(f"{name:<28} {seconds:8.2f} {ratio:8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
