"""Time from process start to the first step of ``runner run``, against a bare interpreter start.

    python bench/startup.py [--runs 11] [--diagram diagrams/satellite_loopshape.json] [--bytecode]
                            [--json bench/results/startup.json]

Each run spawns a fresh interpreter. The first-step rows run ``runner run DIAGRAM
--t-final 0 --quiet`` under a probe that wraps the engine's step loops and
prints the monotonic clock when the first loop starts (the diagram loaded,
parameters evaluated, blocks discretized, schedule and compiled step built);
the time is counted from just before the spawn. ``python -c pass`` and the
whole ``python -m runner.cli run ... --no-log`` command are timed around the
subprocess. The variants take turns within each round so that load on a shared
machine falls on all of them alike; medians are printed.

``--bytecode`` lets the children cache bytecode (in a temporary
``PYTHONPYCACHEPREFIX``, after one warm-up round), as an installed package
does; without it the environment decides (``PYTHONDONTWRITEBYTECODE=1``
makes every project module compile from source at every start).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FLAGSHIP = ROOT / "diagrams" / "satellite_loopshape.json"

#: Modules whose presence after the run the report lists.
WATCHED = ("control", "scipy.signal", "scipy.linalg", "matplotlib", "fmpy", "networkx", "jsonschema", "mcap")

_PROBE = """
import sys, time
import runner.simulation as simulation

def _mark(fn):
    def wrapped(*a, **k):
        if not _mark.done:
            _mark.done = True
            sys.stderr.write('FIRST-STEP %r\\n' % time.monotonic())
        return fn(*a, **k)
    return wrapped

_mark.done = False
simulation.step_loop = _mark(simulation.step_loop)
simulation.compiled_loop = _mark(simulation.compiled_loop)
from runner.cli.main import main
code = main(sys.argv[1:])
sys.stderr.write('MODULES %s\\n' % ','.join(m for m in WATCHED if m in sys.modules))
sys.exit(code)
""".replace("WATCHED", repr(WATCHED))


def _check(proc: subprocess.CompletedProcess, what: str) -> None:
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""
        raise SystemExit(f"{what} exited {proc.returncode}: {tail}")


def wall(cmd: list[str], env: dict, cwd: Path) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    _check(proc, " ".join(cmd[:4]))
    return elapsed


def first_step(args: list[str], env: dict, cwd: Path) -> tuple[float, str]:
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", _PROBE, *args], env=env, cwd=cwd, capture_output=True, text=True)
    _check(proc, "probe")
    marks = dict(line.split(" ", 1) for line in proc.stderr.splitlines()
                 if line.startswith(("FIRST-STEP ", "MODULES ")))
    return float(marks["FIRST-STEP"]) - t0, marks.get("MODULES", "").strip()


def measure(diagram: Path, runs: int, bytecode: bool) -> dict:
    with tempfile.TemporaryDirectory(prefix="startup_") as tmp:
        cwd = Path(tmp)
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        if bytecode:
            env.pop("PYTHONDONTWRITEBYTECODE", None)
            env["PYTHONPYCACHEPREFIX"] = str(cwd / "pycache")
        run = ["run", str(diagram), "--t-final", "0", "--quiet"]
        variants = {
            "python -c pass": lambda: wall([sys.executable, "-c", "pass"], env, cwd),
            "runner run --no-log (whole process)":
                lambda: wall([sys.executable, "-m", "runner.cli", *run, "--no-log"], env, cwd),
            "first step, --no-log": lambda: first_step([*run, "--no-log"], env, cwd)[0],
            "first step, MCAP log": lambda: first_step([*run, "-o", str(cwd / "out.mcap")], env, cwd)[0],
        }
        if bytecode:
            for fn in variants.values():
                fn()
        times: dict[str, list[float]] = {name: [] for name in variants}
        for _ in range(runs):
            for name, fn in variants.items():
                times[name].append(fn())
        modules = {label: first_step([*run, *extra], env, cwd)[1]
                   for label, extra in (("--no-log", ["--no-log"]), ("MCAP log", ["-o", str(cwd / "out.mcap")]))}
    bare = statistics.median(times["python -c pass"])
    rows = {name: {"median_s": statistics.median(ts), "min_s": min(ts), "max_s": max(ts),
                   "minus_bare_python_s": statistics.median(ts) - bare} for name, ts in times.items()}
    return {"diagram": str(diagram.relative_to(ROOT) if diagram.is_relative_to(ROOT) else diagram),
            "runs": runs, "bytecode_cached": bytecode,
            "PYTHONDONTWRITEBYTECODE": None if bytecode else os.environ.get("PYTHONDONTWRITEBYTECODE"),
            "cpus": os.cpu_count(), "load_average": os.getloadavg(), "rows": rows, "modules_imported": modules}


def report(res: dict) -> None:
    cache = "cached bytecode" if res["bytecode_cached"] else \
        f"bytecode as the environment has it (PYTHONDONTWRITEBYTECODE={res['PYTHONDONTWRITEBYTECODE']})"
    print(f"{res['diagram']}: {res['runs']} interleaved runs, {cache}, "
          f"load average {res['load_average'][0]:.1f} on {res['cpus']} CPUs")
    print(f"{'':38s} {'median':>8s} {'min':>8s} {'max':>8s} {'- python':>9s}")
    for name, r in res["rows"].items():
        print(f"{name:38s} {r['median_s'] * 1e3:6.0f}ms {r['min_s'] * 1e3:6.0f}ms {r['max_s'] * 1e3:6.0f}ms "
              f"{r['minus_bare_python_s'] * 1e3:7.0f}ms")
    for label, mods in res["modules_imported"].items():
        print(f"watched modules imported ({label}): {mods or 'none'} (of {', '.join(WATCHED)})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=11)
    ap.add_argument("--diagram", type=Path, default=FLAGSHIP)
    ap.add_argument("--bytecode", action="store_true", help="let the children cache bytecode (temporary prefix)")
    ap.add_argument("--json", type=Path, help="also write the results here")
    args = ap.parse_args()
    res = measure(args.diagram.resolve(), args.runs, args.bytecode)
    report(res)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
