"""The runtime against hand-written loops and peer tools, side by side in one process and one run.

    python bench/run.py [--quick] [--json bench/results/run.json] [--budget SECONDS]

Sections (bench/README.md explains each row and how to read the ratios):

1. the flagship ``satellite_loopshape`` loop at two horizons (50 s and 500 s
   simulated, Ts = 0.01 s; ``--quick``: 20 s and 200 s) as the runtime's
   default engine without and with MCAP logging, the interpreted engine, the
   compiled step (:func:`compiled_step_variants`), the hand-written numpy
   loop (bench/flagship.py), the plain-float and numba loops
   (bench/loops.py) and the peers bdsim, PathSim and python-control
   (bench/peers/); every trajectory is compared with the default engine's;
2. a nonlinear design study with an observer (engine cost per step);
3. the flagship with the Satellite FMU as plant against a bare fmpy loop;
4. MCAP logging throughput;
5. time to first step of ``runner run``;
6. scaling: 10x the steps, and a chain of 100 blocks against 10.

Timings are wall-clock, best of up to three runs (fewer when one run is
long); ratios are against the hand-written numpy loop of the same run.
Nothing here asserts a timing: the exit code is 1 only when a trajectory
does not match.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from importlib.util import find_spec
from pathlib import Path
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(BENCH))

import loops  # noqa: E402
from flagship import hand_loop  # noqa: E402
from runner.diagram.load import load  # noqa: E402
from runner.engine.plan import compile_plan
from runner.simulation import simulate  # noqa: E402

FLAGSHIP = ROOT / "diagrams" / "satellite_loopshape.json"
FLAGSHIP_FMU = ROOT / "diagrams" / "satellite_loopshape_fmu.json"
PHI = ("satellite", "phi")
#: a trajectory further than this from the engine's (rad) is reported as a mismatch
MATCH_TOL = 1e-6
HAND = "hand-written numpy loop"
#: design studies with a nonlinear plant, in the order an observer diagram of theirs is preferred
NONLINEAR_PLANTS = ("pendulum", "arm", "ballbeam", "vtol")


# -- timing ---------------------------------------------------------------------------

def best_of(prepare: Callable[[], object], execute: Callable[[object], np.ndarray], repeat: int,
            long_run: float = 0.5, min_total: float = 1.0, max_repeat: int = 10) -> tuple[float, float, np.ndarray]:
    """``(best execute seconds, first prepare seconds, result)``: ``prepare`` is untimed per run.

    Runs ``repeat`` times, more (up to ``max_repeat``) while the runs add up to
    less than ``min_total`` seconds, and stops once one run took longer than
    ``long_run``: short runs are the ones a busy machine disturbs most.
    """
    best, setup, result, total, runs = float("inf"), None, None, 0.0, 0
    while runs < repeat or (runs < max_repeat and total < min_total):
        t0 = time.perf_counter()
        ctx = prepare()
        t1 = time.perf_counter()
        result = execute(ctx)
        t2 = time.perf_counter()
        setup = t1 - t0 if setup is None else setup
        best = min(best, t2 - t1)
        total += t2 - t1
        runs += 1
        if t2 - t1 > long_run:
            break
    return best, setup, result


@dataclass
class Variant:
    """One way of running the flagship: ``prepare(t_final)`` (untimed), then ``execute(ctx)`` -> phi."""

    name: str
    prepare: Callable[[float], object]
    execute: Callable[[object], np.ndarray]
    note: str = ""
    skipped: str = ""
    us: dict = field(default_factory=dict)
    setup: float | None = None
    diff: float | None = None
    horizon_skipped: dict = field(default_factory=dict)


def skipped(name: str, reason: str) -> Variant:
    return Variant(name, lambda t: None, lambda c: None, skipped=reason)


# -- flagship variants -------------------------------------------------------------------

def engine_variant(name: str, engine: str | None, log_dir: Path | None) -> Variant:
    def execute(d):
        kwargs = {} if engine is None else {"engine": engine}
        log_path = None if log_dir is None else log_dir / f"{d.name}.mcap"
        res = simulate(d, log_path=log_path, record=[PHI], **kwargs)
        if res.status != "ok":
            raise RuntimeError(str(res.error))
        execute.engine = getattr(res, "engine", "interpreted")
        return res.signals[PHI][:, 0, 0]

    execute.engine = ""
    v = Variant(name, lambda t: load(FLAGSHIP, t_final=t), execute)
    v.engine_used = lambda: execute.engine
    return v


def compiled_step_variants() -> list[Variant]:
    """Rows for the bare compiled step (runner/engine/compile.py), one per backend: python and numba.

    ``compile_step(plan)`` (python) and ``runner.engine.numba_step.compile_numba(plan)``
    (numba) for a batch-1 plan of ``runner.engine.plan.compile_plan`` both return a
    step with ``run(k0, k1, rows)`` stepping ``k0 <= k < k1`` and appending each
    step's signal row (buffer order, ``plan.offsets``) to ``rows``. Code
    generation and numba's compilation (a warm-up run on a throwaway plan) are
    setup, not timed per step.
    """
    from runner.engine.compile import compile_step
    from runner.engine.numba_step import compile_numba, installed

    def bare(label: str, make, note: str) -> Variant:
        def prepare(t_final):
            warm = compile_plan(load(FLAGSHIP, t_final=t_final))
            make(warm).run(0, 2, [])  # numba compiles (or loads its cache) at the first call
            warm.finalize()
            plan = compile_plan(load(FLAGSHIP, t_final=t_final))
            return plan, make(plan)

        def execute(ctx):
            plan, step = ctx
            rows: list = []
            try:
                step.run(0, plan.n_steps + 1, rows)
            finally:
                plan.finalize()
            col = plan.offsets[PHI][0]
            return np.array([row[col] for row in rows])

        return Variant(label, prepare, execute, note=note)

    variants = [bare("compiled step [python]", compile_step, "runner.engine.compile.compile_step, bare")]
    if installed():
        variants.append(bare("compiled step [numba]", compile_numba, "runner.engine.numba_step.compile_numba, bare"))
    else:
        variants.append(skipped("compiled step [numba]", "numba is not installed"))
    return variants


def hand_params(diagram) -> dict:
    """The diagram's parameters with F, Cout and Cin as python-control transfer functions.

    bench/flagship.py's hand loop reads ``G.num[0][0]``, python-control's layout;
    the coefficients are the ones the diagram's TransferFunction blocks hold.
    """
    import control

    design = loops.flagship_design(diagram)
    return {**diagram.parameters, **{name: control.tf(*design[name]) for name, _ in loops.FILTERS}}


def loop_variants(design: dict, params: dict, Ts: float) -> list[Variant]:
    steps_of = lambda t: int(round(t / Ts))  # noqa: E731
    variants = [
        Variant(HAND, lambda t: steps_of(t), lambda n: hand_loop(params, Ts, n), note="bench/flagship.py"),
        Variant("plain-float loop", lambda t: steps_of(t), lambda n: loops.run_float_loop(design, n),
                note="bench/loops.py"),
    ]
    nl = loops.numba_loop()
    if nl is None:
        variants.append(skipped("numba loop", "numba is not installed"))
    else:
        c, half = loops.coefficients(design)
        t0 = time.perf_counter()
        nl(c, half, 1, np.empty(2))
        compile_s = time.perf_counter() - t0
        v = Variant("numba loop", lambda t: steps_of(t), lambda n: nl(c, half, n, np.empty(n + 1)),
                    note=f"@njit of the plain-float loop; compile {compile_s:.2f} s")
        variants.append(v)
    return variants


@contextlib.contextmanager
def quiet_stdout():
    with contextlib.redirect_stdout(io.StringIO()):
        yield


def peer_variants(design: dict) -> list[Variant]:
    Ts = design["Ts"]
    variants = []
    if find_spec("bdsim") is None:
        variants += [skipped("bdsim, all-discrete", "bdsim is not installed"),
                     skipped("bdsim, continuous plant", "bdsim is not installed")]
    else:
        from peers import bdsim_flagship as bf

        for cont, label, note in ((False, "bdsim, all-discrete", "ZOH plant"),
                                  (True, "bdsim, continuous plant", "solve_ivp RK45 between ticks")):
            def prepare(t, cont=cont):
                with quiet_stdout():
                    return bf.build(design, cont), t
            variants.append(Variant(label, prepare, lambda ctx: bf.run(ctx[0], ctx[1], Ts), note=note))
    if find_spec("pathsim") is None:
        variants.append(skipped("PathSim", "pathsim is not installed"))
    else:
        from peers import pathsim_flagship as pf

        variants.append(Variant("PathSim", lambda t: (pf.build(design), t), lambda ctx: pf.run(ctx[0], ctx[1], Ts),
                                note="continuous plant, its RK4 at dt = Ts"))
    if find_spec("control") is None:
        variants.append(skipped("python-control", "control is not installed"))
    else:
        from peers import control_flagship as cf

        variants.append(Variant("python-control", lambda t: (cf.build(design), t),
                                lambda ctx: cf.run(ctx[0], ctx[1], Ts, design),
                                note="interconnect + input_output_response"))
    return variants


def run_flagship(horizons: tuple[float, float], budget: float, log_dir: Path) -> tuple[list[Variant], dict]:
    d = load(FLAGSHIP, t_final=horizons[0])
    design = loops.flagship_design(d)
    default = engine_variant("engine default, no log", None, None)
    variants = [
        default,
        engine_variant("engine default, MCAP log", None, log_dir),
        engine_variant("engine interpreted, no log", "interpreted", None),
        engine_variant("engine interpreted, MCAP log", "interpreted", log_dir),
        engine_variant("engine numba, no log", "numba", None),
        engine_variant("engine numba, MCAP log", "numba", log_dir),
        *compiled_step_variants(),
        *loop_variants(design, hand_params(d), d.Ts),
        *peer_variants(design),
    ]
    reference = {}
    for t_final in horizons:
        steps = int(round(t_final / d.Ts)) + 1
        for v in variants:
            if v.skipped:
                continue
            short = v.us.get(horizons[0])
            if t_final != horizons[0] and short is not None and short * 1e-6 * steps > budget:
                v.horizon_skipped[t_final] = (f"estimated {short * 1e-6 * steps:.0f} s "
                                              f"> budget {budget:g} s")
                continue
            print(f"  {v.name} @ {t_final:g} s ...", end="", flush=True)
            try:
                seconds, setup, phi = best_of(lambda: v.prepare(t_final), v.execute, 3, long_run=2.0)
            except Exception as exc:  # a row that fails is reported, the others still run
                v.skipped = f"failed: {type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
                print(" failed")
                continue
            phi = np.asarray(phi, dtype=float)
            v.us[t_final] = seconds / steps * 1e6
            v.setup = setup if v.setup is None else v.setup
            if v is default:
                reference[t_final] = phi
            ref = reference.get(t_final)
            if ref is not None:
                diff = float(np.max(np.abs(phi - ref))) if phi.shape == ref.shape else float("inf")
                v.diff = diff if v.diff is None else max(v.diff, diff)
            print(f" {v.us[t_final]:.2f} us/step")
    return variants, {"engine_default_used": default.engine_used(), "steps": {
        t: int(round(t / d.Ts)) + 1 for t in horizons}}


# -- the other sections -------------------------------------------------------------------

def observer_study(t_final: float) -> dict:
    """Engine cost per step of a nonlinear design study with an observer."""
    folder = ROOT / "diagrams"
    preferred = [folder / f"{plant}_observer.json" for plant in NONLINEAR_PLANTS]
    candidates = [p for p in preferred if p.exists()] or sorted(folder.glob("*_observer.json"))
    path = (candidates or [folder / "pendulum_pid.json"])[0]
    out = {"diagram": str(path.relative_to(ROOT)), "t_final": t_final, "rows": {}}
    for label, engine in (("engine default, no log", None), ("engine interpreted, no log", "interpreted")):
        def execute(d, engine=engine):
            res = simulate(d, **({} if engine is None else {"engine": engine}))
            if res.status != "ok":
                raise RuntimeError(str(res.error))
            return res
        try:
            seconds, _, res = best_of(lambda: load(path, t_final=t_final), execute, 3)
        except Exception as exc:
            out["rows"][label] = {"skipped": f"failed: {type(exc).__name__}: {exc}"}
            continue
        out["rows"][label] = {"us_per_step": seconds / res.steps * 1e6,
                              "engine": getattr(res, "engine", "interpreted"), "steps": res.steps}
    return out


def fmu_study(t_final: float, design: dict, reference_phi: Callable[[float], np.ndarray]) -> dict:
    """The flagship with the Satellite FMU: the runtime against a bare fmpy loop."""
    out = {"t_final": t_final, "rows": {}}
    try:
        from runner.fmu.build import build_fmus
    except ImportError as exc:
        out["skipped"] = f"runner.fmu.build not importable ({exc})"
        return out
    with tempfile.TemporaryDirectory(prefix="bench_fmu_") as tmp:
        tmp = Path(tmp)
        try:
            (fmu_path,) = build_fmus(tmp / "fmus", ["Satellite"], ["2.0"])
        except Exception as exc:
            out["skipped"] = f"building the Satellite FMU failed: {type(exc).__name__}: {exc}"
            return out
        (tmp / "diagrams").mkdir()
        diagram = tmp / "diagrams" / FLAGSHIP_FMU.name
        diagram.write_text(FLAGSHIP_FMU.read_text())
        phi_ref = reference_phi(t_final)
        steps = len(phi_ref)

        def engine_exec(engine):
            def execute(d):
                res = simulate(d, record=[PHI], **({} if engine is None else {"engine": engine}))
                if res.status != "ok":
                    raise RuntimeError(str(res.error))
                execute.engine = getattr(res, "engine", "interpreted")
                return res.signals[PHI][:, 0, 0]
            return execute

        rows = [("bare fmpy loop", lambda: steps - 1, lambda n: loops.fmu_loop(design, fmu_path, n))]
        for label, engine in (("engine default, no log", None), ("engine compiled, no log", "compiled")):
            rows.append((label, lambda: load(diagram, t_final=t_final), engine_exec(engine)))
        for label, prepare, execute in rows:
            try:
                seconds, _, phi = best_of(prepare, execute, 3)
            except Exception as exc:
                out["rows"][label] = {"skipped": f"failed: {type(exc).__name__}: {' '.join(str(exc).split())[:200]}"}
                continue
            row = {"us_per_step": seconds / steps * 1e6,
                   "max_abs_diff_phi": float(np.max(np.abs(np.asarray(phi) - phi_ref)))}
            if hasattr(execute, "engine"):
                row["engine"] = execute.engine
            out["rows"][label] = row
        bare = out["rows"].get("bare fmpy loop", {}).get("us_per_step")
        for row in out["rows"].values():
            if bare and "us_per_step" in row:
                row["ratio_vs_bare_fmpy"] = row["us_per_step"] / bare
    return out


def mcap_throughput(t_final: float, tmp: Path) -> dict:
    """Block-messages per second written by McapLog with the flagship's channels and rows."""
    from runner.log.writer import ChannelSpec, McapLog

    d = load(FLAGSHIP, t_final=t_final)
    plan = compile_plan(d)
    ports = list(plan.offsets)
    plan.finalize()
    res = simulate(load(FLAGSHIP, t_final=t_final), record=ports)
    rows = np.concatenate([res.signals[p][:, 0, :] for p in ports], axis=1)
    by_block: dict[str, list] = {}
    for block_id, port in d.log:
        a, w = plan.offsets[(block_id, port)]
        by_block.setdefault(block_id, []).append((port, w, a))
    channels = [ChannelSpec(f"/{b}", fields) for b, fields in by_block.items()]
    best = float("inf")
    path = tmp / "throughput.mcap"
    for _ in range(3):
        t0 = time.perf_counter()
        log = McapLog(path, channels=channels, row_width=rows.shape[1], diagram_text=d.text,
                      diagram_name=d.name, metadata={"bench": "throughput"})
        for k, row in enumerate(rows):
            log.append(k, k * d.Ts, row)
        log.close()
        best = min(best, time.perf_counter() - t0)
    messages = len(rows) * len(channels)
    size = path.stat().st_size
    return {"steps": len(rows), "channels": len(channels), "messages": messages, "seconds": best,
            "messages_per_s": messages / best, "MB_per_s": size / best / 1e6, "file_bytes": size,
            "bytes_per_message": size / messages}


_FIRST_STEP_PROBE = """
import sys, time
import runner.simulation as simulation
def _mark(fn):
    def wrapped(*a, **k):
        if not getattr(_mark, 'done', False):
            _mark.done = True
            sys.stderr.write('FIRST-STEP %r\\n' % time.time())
            sys.stderr.flush()
        return fn(*a, **k)
    return wrapped
for name in ('step_loop', 'compiled_loop'):
    setattr(simulation, name, _mark(getattr(simulation, name)))
from runner.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


def startup(tmp: Path, repeat: int) -> dict:
    """Time to first step of ``runner run``, against a bare interpreter start."""
    runner_cmd = shutil.which("runner")
    base = [runner_cmd] if runner_cmd else [sys.executable, "-m", "runner.cli"]
    args = ["run", str(FLAGSHIP), "--t-final", "0", "--quiet", "-o", str(tmp / "startup.mcap")]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}

    def wall(cmd) -> float:
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True)
        elapsed = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd[:3])} ... exited {proc.returncode}: "
                               f"{proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ''}")
        return elapsed

    def first_step() -> float:
        t0 = time.time()
        proc = subprocess.run([sys.executable, "-c", _FIRST_STEP_PROBE, *args], cwd=tmp, env=env,
                              capture_output=True, text=True)
        marks = [line for line in proc.stderr.splitlines() if line.startswith("FIRST-STEP ")]
        if proc.returncode != 0 or not marks:
            tail = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""
            raise RuntimeError(f"probe exited {proc.returncode}: {tail}")
        return float(marks[0].split()[1]) - t0

    out = {"command": " ".join(["runner" if runner_cmd else "python -m runner.cli", *args[:1], "FLAGSHIP",
                                *args[2:5]])}
    py, whole, first = [], [], []
    try:
        for _ in range(repeat):  # in turns, so a change of the machine's load hits all three alike
            py.append(wall([sys.executable, "-c", "pass"]))
            whole.append(wall(base + args))
            first.append(first_step())
    except Exception as exc:
        out["skipped"] = f"failed: {type(exc).__name__}: {exc}"
        return out
    out.update({
        "python_c_pass_s": statistics.median(py),
        "runner_run_t_final_0_s": statistics.median(whole),
        "first_step_s": statistics.median(first),
        "runner_run_minus_python_s": statistics.median(whole) - statistics.median(py),
        "first_step_minus_python_s": statistics.median(first) - statistics.median(py),
        "repeat": repeat,
    })
    return out


def chain_diagram(n_blocks: int, t_final: float) -> dict:
    """Step -> n_blocks alternating Gain and TransferFunction 1/(0.1 s + 1) blocks, in series."""
    blocks = {"src": {"type": "Step", "params": {"amplitude": 1.0, "t_step": 0.1}}}
    connections = []
    prev = "src"
    for i in range(1, n_blocks + 1):
        name = f"b{i}"
        if i % 2:
            blocks[name] = {"type": "Gain", "params": {"K": 1.0}}
        else:
            blocks[name] = {"type": "TransferFunction", "params": {"num": [1.0], "den": [0.1, 1.0]}}
        connections.append([f"{prev}.out", f"{name}.in"])
        prev = name
    return {"name": f"chain_{n_blocks}", "description": f"benchmark chain of {n_blocks} blocks",
            "Ts": 0.01, "t_final": t_final, "seed": 0, "parameters": {}, "blocks": blocks,
            "connections": connections, "log": "all"}


def alternating(runs: dict, repeat: int) -> dict:
    """Best seconds of each of ``runs`` (key -> callable returning seconds), run in turn ``repeat`` times.

    Taking turns spreads a change of the machine's load over every key alike.
    """
    best = {key: float("inf") for key in runs}
    for _ in range(repeat):
        for key, run in runs.items():
            best[key] = min(best[key], run())
    return best


def timed_simulate(path: Path, t_final: float | None, engine: str | None, log_path: Path | None = None):
    """A callable: load ``path`` (untimed), then time ``simulate``; returns seconds."""
    def run() -> float:
        d = load(path) if t_final is None else load(path, t_final=t_final)
        t0 = time.perf_counter()
        res = simulate(d, log_path=log_path, **({} if engine is None else {"engine": engine}))
        seconds = time.perf_counter() - t0
        if res.status != "ok":
            raise RuntimeError(str(res.error))
        run.engine = getattr(res, "engine", "interpreted")
        return seconds
    run.engine = ""
    return run


def scaling(horizons: tuple[float, float], t_chain: float, tmp: Path, repeat: int) -> dict:
    """10x the steps and 100 blocks against 10, each pair measured in turns (see :func:`alternating`)."""
    out = {"repeat": repeat, "steps_10x": {}, "chain": {}}
    Ts = load(FLAGSHIP).Ts
    steps = [int(round(h / Ts)) + 1 for h in horizons]
    rows = {"engine default, no log": (None, None), "engine default, MCAP log": (None, tmp / "scaling.mcap"),
            "engine interpreted, no log": ("interpreted", None)}
    runs = {(label, h): timed_simulate(FLAGSHIP, h, engine, log)
            for label, (engine, log) in rows.items() for h in horizons}
    params = hand_params(load(FLAGSHIP))

    def hand(n):
        def run():
            t0 = time.perf_counter()
            hand_loop(params, Ts, n)
            return time.perf_counter() - t0
        return run

    for h, n in zip(horizons, steps):
        runs[(HAND, h)] = hand(n - 1)
    try:
        best = alternating(runs, repeat)
    except Exception as exc:
        out["steps_10x"] = {"skipped": f"failed: {type(exc).__name__}: {exc}"}
    else:
        for label in [*rows, HAND]:
            short, long_ = best[(label, horizons[0])], best[(label, horizons[1])]
            out["steps_10x"][label] = {"seconds_short": short, "seconds_long": long_, "time_ratio": long_ / short,
                                       "step_ratio": steps[1] / steps[0]}
    # the same from the long horizon on, where the per-run cost (compiling, starting the
    # log's writer process) no longer weighs on the shorter run
    long_horizons = (horizons[1], 10 * horizons[1])
    long_rows = {k: v for k, v in rows.items() if k.startswith("engine default")}
    runs = {(label, h): timed_simulate(FLAGSHIP, h, engine, log)
            for label, (engine, log) in long_rows.items() for h in long_horizons}
    try:
        best = alternating(runs, 2)
    except Exception as exc:
        out["steps_10x_long"] = {"skipped": f"failed: {type(exc).__name__}: {exc}"}
    else:
        n_long = [int(round(h / Ts)) + 1 for h in long_horizons]
        out["steps_10x_long"] = {label: {"seconds_short": best[(label, long_horizons[0])],
                                         "seconds_long": best[(label, long_horizons[1])],
                                         "time_ratio": best[(label, long_horizons[1])] / best[(label, long_horizons[0])],
                                         "step_ratio": n_long[1] / n_long[0], "horizons_s": list(long_horizons)}
                                 for label in long_rows}
    paths = {}
    for n in (10, 100, 1000):
        paths[n] = tmp / f"chain_{n}.json"
        paths[n].write_text(json.dumps(chain_diagram(n, t_chain)))
    chain_steps = int(round(t_chain / 0.01)) + 1
    # 1000 blocks only on the default engine (the interpreted one takes about 3 ms a step there)
    for label, engine, sizes in (("engine default, no log", None, (10, 100, 1000)),
                                 ("engine interpreted, no log", "interpreted", (10, 100))):
        runs = {n: timed_simulate(paths[n], None, engine) for n in sizes}
        try:
            best = alternating(runs, repeat)
        except Exception as exc:
            out["chain"][label] = {"skipped": f"failed: {type(exc).__name__}: {exc}"}
            continue
        per = {n: {"us_per_step": best[n] / chain_steps * 1e6, "engine": runs[n].engine} for n in sizes}
        per["ratio_100_vs_10"] = per[100]["us_per_step"] / per[10]["us_per_step"]
        if 1000 in per:
            per["ratio_1000_vs_100"] = per[1000]["us_per_step"] / per[100]["us_per_step"]
        out["chain"][label] = per
    return out


# -- report ---------------------------------------------------------------------------------

def fmt(x, spec=".2f", none="-"):
    return none if x is None else format(x, spec)


def print_flagship(variants: list[Variant], horizons: tuple[float, float]) -> None:
    hand = next(v for v in variants if v.name == HAND)
    h0, h1 = horizons
    print(f"\nflagship satellite_loopshape, Ts 0.01 s: us per step at {h0:g} s / {h1:g} s simulated, "
          f"x = ratio to the {HAND} at the same horizon; max|dphi| against the default engine (rad)")
    head = (f"{'variant':30s} {'us@' + format(h0, 'g'):>10s} {'us@' + format(h1, 'g'):>10s} "
            f"{'x hand':>9s} {'x hand':>9s} {'max|dphi|':>10s} {'setup s':>8s}  note")
    print(head)
    print("-" * len(head))
    for v in variants:
        if v.skipped and not v.us:
            print(f"{v.name:30s} skipped: {v.skipped}")
            continue
        ratios = [v.us[h] / hand.us[h] if h in v.us and h in hand.us else None for h in horizons]
        note = v.note
        if v.name.startswith("engine default"):
            note = f"engine={v.engine_used()}"
        for h, why in v.horizon_skipped.items():
            note += f"; {h:g} s not run ({why})"
        if v.skipped:
            note += f"; {v.skipped}"
        flag = " MISMATCH" if v.diff is not None and v.diff > MATCH_TOL else ""
        print(f"{v.name:30s} {fmt(v.us.get(h0)):>10s} {fmt(v.us.get(h1)):>10s} "
              f"{fmt(ratios[0], '.3f'):>9s} {fmt(ratios[1], '.3f'):>9s} {fmt(v.diff, '.1e'):>10s} "
              f"{fmt(v.setup, '.3f'):>8s}  {note}{flag}")


#: The issue's flagship targets: (what, row, baseline row, bound, "max" or "min" of row/baseline).
TARGETS = [
    ("default engine, no log <= 0.5x hand loop", "engine default, no log", HAND, 0.5, "max"),
    ("default engine, MCAP log <= 1.0x hand loop", "engine default, MCAP log", HAND, 1.0, "max"),
    ("compiled step <= 2x plain-float loop", "compiled step [python]", "plain-float loop", 2.0, "max"),
    ("compiled step on numba <= 10x numba loop", "compiled step [numba]", "numba loop", 10.0, "max"),
    ("bdsim >= 50x the default engine", "bdsim, all-discrete", "engine default, no log", 50.0, "min"),
    ("PathSim >= 50x the default engine", "PathSim", "engine default, no log", 50.0, "min"),
]


def targets(variants: list[Variant], horizons: tuple[float, float]) -> list[dict]:
    """Each target's ratio at both horizons, and whether it is met."""
    by_name = {v.name: v for v in variants}
    out = []
    for what, row, base, bound, kind in TARGETS:
        a, b = by_name.get(row), by_name.get(base)
        ratios = {}
        for h in horizons:
            if a is not None and b is not None and h in a.us and h in b.us:
                ratios[f"{h:g}"] = a.us[h] / b.us[h]
        met = None if not ratios else all((r <= bound) if kind == "max" else (r >= bound) for r in ratios.values())
        out.append({"target": what, "ratio": ratios, "met": met})
    return out


def print_targets(rows: list[dict]) -> None:
    print("\ntargets (ratio at each horizon):")
    for row in rows:
        ratios = " / ".join(f"{r:.3g}" for r in row["ratio"].values()) or "-"
        verdict = {True: "met", False: "MISSED", None: "not measured"}[row["met"]]
        print(f"  {row['target']:44s} {ratios:>18s}  {verdict}")


def print_sections(res: dict) -> None:
    obs = res["observer"]
    print(f"\nobserver design study {obs['diagram']} ({obs['t_final']:g} s simulated):")
    for label, row in obs["rows"].items():
        if "skipped" in row:
            print(f"  {label:34s} skipped: {row['skipped']}")
        else:
            print(f"  {label:34s} {row['us_per_step']:10.2f} us/step  (engine={row['engine']})")
    fmu = res["fmu"]
    print(f"\nFMU plant (satellite_loopshape_fmu, Satellite FMI 2.0 CS, {fmu['t_final']:g} s simulated): "
          "x = ratio to the bare fmpy loop")
    if "skipped" in fmu:
        print(f"  skipped: {fmu['skipped']}")
    for label, row in fmu["rows"].items():
        if "skipped" in row:
            print(f"  {label:34s} skipped: {row['skipped']}")
            continue
        extra = f"  (engine={row['engine']})" if "engine" in row else ""
        print(f"  {label:34s} {row['us_per_step']:10.2f} us/step  x {fmt(row.get('ratio_vs_bare_fmpy'), '.3f')}"
              f"  max|dphi| vs native engine {row['max_abs_diff_phi']:.1e}{extra}")
    m = res["mcap"]
    print(f"\nMCAP logging throughput (McapLog, flagship channels): {m['messages_per_s']:,.0f} block-messages/s "
          f"({m['messages']:,} messages = {m['steps']} steps x {m['channels']} channels in {m['seconds']:.2f} s; "
          f"{m['MB_per_s']:.1f} MB/s, {m['bytes_per_message']:.1f} B/message lz4)")
    s = res["startup"]
    print(f"\ntime to first step of `{s['command']}` (median of {s.get('repeat', '-')}):")
    if "skipped" in s:
        print(f"  skipped: {s['skipped']}")
    else:
        print(f"  python -c pass                  {s['python_c_pass_s']:.3f} s")
        print(f"  runner run, whole process       {s['runner_run_t_final_0_s']:.3f} s "
              f"({s['runner_run_minus_python_s']:+.3f} s over python)")
        print(f"  first step reached (probe)      {s['first_step_s']:.3f} s "
              f"({s['first_step_minus_python_s']:+.3f} s over python)")
    sc = res["scaling"]
    print(f"\nscaling, 10x the steps (total time ratio, best of {sc['repeat']} in turns; linear = 10):")
    if "skipped" in sc["steps_10x"]:
        print(f"  skipped: {sc['steps_10x']['skipped']}")
    for key in ("steps_10x", "steps_10x_long"):
        rows = sc.get(key, {})
        if key == "steps_10x_long" and rows:
            first = next((r for r in rows.values() if "horizons_s" in r), None)
            if first is not None:
                print(f"  from the long horizon, {first['horizons_s'][0]:g} s -> {first['horizons_s'][1]:g} s "
                      "(best of 2):")
        for label, row in rows.items():
            if label == "skipped":
                print(f"  skipped: {row}")
                continue
            print(f"  {label:34s} {row['seconds_short']:.3f} s -> {row['seconds_long']:.3f} s: "
                  f"x {row['time_ratio']:.2f} (steps x {row['step_ratio']:.2f})")
    print(f"scaling, chain of 10, 100, 1000 blocks (per-step cost ratio, best of {sc['repeat']} in turns; "
          "linear = 10):")
    for label, per in sc["chain"].items():
        if "skipped" in per:
            print(f"  {label:34s} skipped: {per['skipped']}")
            continue
        sizes = [n for n in (10, 100, 1000) if n in per]
        costs = " / ".join(f"{per[n]['us_per_step']:.2f}" for n in sizes)
        ratios = f"100 vs 10 x {per['ratio_100_vs_10']:.2f}"
        if "ratio_1000_vs_100" in per:
            ratios += f", 1000 vs 100 x {per['ratio_1000_vs_100']:.2f}"
        print(f"  {label:34s} {' / '.join(map(str, sizes))} blocks {costs} us/step: {ratios}  "
              f"(engine={per[100]['engine']})")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20 s and 200 s instead of 50 s and 500 s")
    ap.add_argument("--json", default=str(BENCH / "results" / "run.json"), help="results file")
    ap.add_argument("--budget", type=float, default=None,
                    help="skip a row's long horizon when its short run predicts more seconds than this "
                         "(default 15 with --quick, unlimited otherwise)")
    args = ap.parse_args()
    horizons = (20.0, 200.0) if args.quick else (50.0, 500.0)
    budget = args.budget if args.budget is not None else (15.0 if args.quick else float("inf"))
    started = time.perf_counter()
    print(f"bench/run.py{' --quick' if args.quick else ''}: horizons {horizons[0]:g} s and {horizons[1]:g} s, "
          f"{os.cpu_count()} cores, Python {platform.python_version()}")
    with tempfile.TemporaryDirectory(prefix="bench_run_") as tmp:
        tmp = Path(tmp)
        print("flagship:")
        variants, info = run_flagship(horizons, budget, tmp)
        design = loops.flagship_design(load(FLAGSHIP))
        default = variants[0]

        def reference_phi(t_final):
            return default.execute(load(FLAGSHIP, t_final=t_final))

        print("observer study, FMU, MCAP, startup, scaling ...", flush=True)
        results = {
            "observer": observer_study(horizons[0]),
            "fmu": fmu_study(horizons[0], design, reference_phi),
            "mcap": mcap_throughput(horizons[1], tmp),
            "startup": startup(tmp, 5),
            "scaling": scaling(horizons, horizons[0], tmp, 2 if args.quick else 3),
        }
    print_flagship(variants, horizons)
    goals = targets(variants, horizons)
    print_targets(goals)
    print_sections(results)
    hand = next(v for v in variants if v.name == HAND)
    flagship = {}
    for v in variants:
        entry = {"note": v.note}
        if v.skipped:
            entry["skipped"] = v.skipped
        if v.us:
            entry.update({
                "us_per_step": {f"{h:g}": v.us[h] for h in v.us},
                "ratio_vs_hand_numpy": {f"{h:g}": v.us[h] / hand.us[h] for h in v.us if h in hand.us},
                "setup_s": v.setup, "max_abs_diff_phi_vs_engine": v.diff})
        if v.horizon_skipped:
            entry["horizon_skipped"] = {f"{h:g}": why for h, why in v.horizon_skipped.items()}
        flagship[v.name] = entry
    doc = {"quick": args.quick, "horizons_s": list(horizons), "Ts": 0.01, "cores": os.cpu_count(),
           "python": platform.python_version(), "numpy": np.__version__, **info,
           "flagship": flagship, "targets": goals, **results, "elapsed_s": time.perf_counter() - started}
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2, default=str))
    print(f"\nwritten {out} ({doc['elapsed_s']:.0f} s)")
    mismatched = [v.name for v in variants if v.diff is not None and v.diff > MATCH_TOL]
    if mismatched:
        print(f"trajectory mismatch (> {MATCH_TOL:g} rad): {', '.join(mismatched)}")
    return 1 if mismatched else 0


if __name__ == "__main__":
    sys.exit(main())
