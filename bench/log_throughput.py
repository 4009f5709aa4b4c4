"""MCAP logging cost: McapLog throughput, and the flagship per step with the log on and off.

    python bench/log_throughput.py [--steps 20000] [--t-final 200] [--repeat 3] [--json FILE]

Sections, all in one process and one run:

1. block-messages per second written by :class:`runner.log.writer.McapLog` (construction to
   ``close()``, wall clock) for the flagship's 14 channels with the flagship's own
   signal rows, and for 10 synthetic channels of one port each of width 1, 2 and 6
   (smooth full-precision signals), in each writer mode the installed McapLog has
   (``background=False``: formatted and written in this process; ``background=True``:
   handed to a writer process). CPU seconds are this process's and the writer
   process's (``RUSAGE_CHILDREN``, counted once it has been joined);
2. the flagship ``satellite_loopshape`` per step through ``runner.simulation.simulate`` with
   ``engine="compiled"`` and ``"interpreted"``, log off, log on (McapLog's default mode)
   and, where the mode exists, log on with ``background=False``;
3. the hand-written numpy loop of bench/flagship.py, the reference of the targets
   (log on at most 1.0x of it per step; at least 200,000 block-messages/s).

Timings are best of ``--repeat``; the machine's other load shows in them, so compare rows
of the same run.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import runner.log.writer  # noqa: E402
from flagship import FLAGSHIP, hand_loop  # noqa: E402
from runner.diagram.load import load  # noqa: E402
from runner.engine.plan import compile_plan  # noqa: E402
from runner.simulation import simulate  # noqa: E402
from runner.log.writer import ChannelSpec, McapLog  # noqa: E402

HAS_MODES = "background" in inspect.signature(McapLog).parameters
MODES = [("background=False", {"background": False}), ("background=True", {"background": True})] \
    if HAS_MODES else [("synchronous", {})]


def hand_params(parameters: dict) -> dict:
    """The diagram's parameters with transfer functions in python-control's layout, which
    bench/flagship.py's hand loop reads (``G.num[0][0]``)."""
    return {name: value.to_control() if hasattr(value, "to_control") else value
            for name, value in parameters.items()}


def children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def flagship_case(n_steps: int):
    """Channels and real signal rows of the flagship (every logged port, as the engine logs)."""
    d = load(FLAGSHIP, t_final=(n_steps - 1) * 0.01)
    plan = compile_plan(d)
    plan.finalize()
    ports = list(plan.offsets)
    res = simulate(load(FLAGSHIP, t_final=d.t_final), record=ports)
    rows = np.concatenate([res.signals[p][:, 0, :] for p in ports], axis=1)
    by_block: dict[str, list] = {}
    for block_id, port in d.log:
        a, w = plan.offsets[(block_id, port)]
        by_block.setdefault(block_id, []).append((port, w, a))
    return [ChannelSpec(f"/{b}", fields) for b, fields in by_block.items()], rows, d.text


def synthetic_case(n_steps: int, width: int, n_channels: int = 10):
    channels = [ChannelSpec(f"/b{i}", [("out", width, i * width)]) for i in range(n_channels)]
    t = np.arange(n_steps)[:, None] * 0.01
    phase = np.arange(n_channels * width)[None, :]
    rows = np.sin(0.37 * t + phase) * np.exp(-0.01 * t) + 1e-3 * phase
    return channels, rows, json.dumps({"name": f"width{width}"})


def time_log(path: Path, channels, rows, text: str, kwargs: dict, repeat: int) -> dict:
    """Construction to close() of a log of ``rows``, best of ``repeat``; ``append_us_per_step``
    is the wall time of the append loop alone, what the simulation's process pays per step."""
    best = None
    for _ in range(repeat):
        c0, p0, t0 = children_cpu(), time.process_time(), time.perf_counter()
        log = McapLog(path, channels=channels, row_width=rows.shape[1], diagram_text=text,
                      diagram_name="bench", metadata={"bench": "log_throughput"}, **kwargs)
        append = log.append
        for k, row in enumerate(rows):
            append(k, k * 0.01, row)
        appended = time.perf_counter()
        log.close()
        wall = time.perf_counter() - t0
        cpu_parent, cpu_child = time.process_time() - p0, children_cpu() - c0
        if best is None or wall < best["seconds"]:
            best = {"seconds": wall, "cpu_parent_s": cpu_parent, "cpu_writer_s": cpu_child,
                    "append_us_per_step": (appended - t0) / len(rows) * 1e6}
    messages = len(rows) * len(channels)
    best.update(steps=len(rows), channels=len(channels), messages=messages,
                messages_per_s=messages / best["seconds"],
                messages_per_cpu_s=messages / (best["cpu_parent_s"] + best["cpu_writer_s"]),
                file_bytes=path.stat().st_size)
    return best


class _Sync(McapLog):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, background=False, **kwargs)


def time_flagship(t_final: float, engine: str, log: str, tmp: Path, repeat: int) -> dict:
    """us per step through simulate (compile and log included): wall, this process's CPU and
    the writer process's CPU, of the run with the best wall time."""
    best = None
    original = runner.log.writer.McapLog
    for i in range(repeat):
        d = load(FLAGSHIP, t_final=t_final)
        path = None if log == "off" else tmp / f"flagship_{engine}_{i}.mcap"
        if log == "on, background=False":
            runner.log.writer.McapLog = _Sync
        try:
            c0, p0, t0 = children_cpu(), time.process_time(), time.perf_counter()
            res = simulate(d, log_path=path, engine=engine)
            wall, cpu, writer = (time.perf_counter() - t0, time.process_time() - p0,
                                 children_cpu() - c0)
        finally:
            runner.log.writer.McapLog = original
        if res.status != "ok":
            raise RuntimeError(str(res.error))
        row = {"us_per_step": wall / res.steps * 1e6, "cpu_us_per_step": cpu / res.steps * 1e6,
               "writer_cpu_us_per_step": writer / res.steps * 1e6}
        if best is None or row["us_per_step"] < best["us_per_step"]:
            best = row
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20001, help="steps per throughput case")
    ap.add_argument("--t-final", type=float, default=200.0, help="flagship horizon (s)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", default="", help="also write the results here")
    args = ap.parse_args()
    result: dict = {"cpus": os.cpu_count(), "throughput": {}, "flagship": {}}

    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        cases = {"flagship (14 channels)": flagship_case(args.steps)}
        for width in (1, 2, 6):
            cases[f"10 channels x width {width}"] = synthetic_case(args.steps, width)
        print(f"McapLog throughput, {args.steps} steps per case (best of {args.repeat})")
        print(f"{'case':24s} {'mode':17s} {'msg/s wall':>11s} {'msg/CPU-s':>10s} {'CPU this':>9s} "
              f"{'CPU writer':>10s} {'append us':>10s} {'MB':>6s}")
        for case, (channels, rows, text) in cases.items():
            for mode, kwargs in MODES:
                row = time_log(tmp / "t.mcap", channels, rows, text, kwargs, args.repeat)
                result["throughput"][f"{case}, {mode}"] = row
                print(f"{case:24s} {mode:17s} {row['messages_per_s']:11,.0f} {row['messages_per_cpu_s']:10,.0f} "
                      f"{row['cpu_parent_s']:9.3f} {row['cpu_writer_s']:10.3f} {row['append_us_per_step']:10.2f} "
                      f"{row['file_bytes'] / 1e6:6.2f}")

        d = load(FLAGSHIP, t_final=args.t_final)
        steps = d.n_steps + 1
        params = hand_params(d.parameters)
        hand = float("inf")
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            hand_loop(params, d.Ts, d.n_steps)
            hand = min(hand, (time.perf_counter() - t0) / steps * 1e6)
        result["flagship"]["hand-written numpy loop"] = {"us_per_step": hand}
        logs = ["off", "on"] + (["on, background=False"] if HAS_MODES else [])
        for engine in ("compiled", "interpreted"):
            for log in logs:
                result["flagship"][f"engine {engine}, log {log}"] = time_flagship(
                    args.t_final, engine, log, tmp, args.repeat)
    print(f"\nflagship satellite_loopshape, {steps} steps (t_final {args.t_final:g} s), best of {args.repeat}")
    print(f"{'variant':42s} {'us/step':>9s} {'x hand loop':>12s} {'CPU this':>9s} {'CPU writer':>11s}")
    for name, row in result["flagship"].items():
        us = row["us_per_step"]
        row["ratio_vs_hand_numpy"] = us / hand
        cpu = "".join(f" {row[key]:9.2f}  " if key in row else "" for key in
                      ("cpu_us_per_step", "writer_cpu_us_per_step"))
        print(f"{name:42s} {us:9.2f} {us / hand:12.2f}{cpu}")
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2))
        print(f"written {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
