"""A finished sweep's outputs: the sample table, the percentile bands, the summary, the re-run command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from runner.analysis.sweep import PERCENTILES, SweepResult


def rerun_command(result: SweepResult, sample: int, program: str = "runner") -> list[str]:
    """argv of the ``runner run`` that re-runs ``sample`` alone (see :mod:`runner.analysis.sweep`)."""
    spec = result.spec
    row = result.rows[sample]
    argv = [program, "run", spec.diagram]
    if spec.t_final is not None:
        argv += ["--t-final", repr(float(spec.t_final))]
    for item in spec.set_items:
        argv += ["--set", item]
    for name, _ in spec.vary:
        argv += ["--set", f"{name}={json.dumps(row[name])}"]
    argv += ["--seed", str(row["seed"])]
    for b in dict.fromkeys(b for b, _ in result.plant_columns):
        argv += ["--set-block", f"{b}.alpha=0"]
        argv += [a for b2, name in result.plant_columns if b2 == b
                 for a in ("--set-block", f"{b}.{name}={json.dumps(row[f'{b}.{name}'])}")]
    if row["engine"] is not None:
        argv += ["--engine", row["engine"]]
    if spec.allow_user_blocks:
        argv.append("--allow-user-blocks")
    if spec.allow_outside_data:
        argv.append("--allow-outside-data")
    return argv


def write_table(result: SweepResult, path: Path, fmt: str = "csv") -> Path:
    """``samples.csv`` (floats as their exact shortest text, empty for none) or ``samples.parquet``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table({c: [row[c] for row in result.rows] for c in result.columns})
        pq.write_table(table, path)
        return path
    import csv

    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(result.columns)
        for row in result.rows:
            writer.writerow(["" if row[c] is None else repr(row[c]) if isinstance(row[c], float) else row[c]
                             for c in result.columns])
    return path


def write_bands(result: SweepResult, path: Path) -> Path:
    """``bands.mcap``: channels ``/p5/<block>``, ``/p50/<block>``, ``/p95/<block>``.

    Each has the fields of the block's run-log channel (one per logged port,
    same widths), so ``/p50/satellite.phi`` plots like ``/satellite.phi`` in a
    run log; ``runner.read_log`` gives ``"p50/satellite.phi"``. One message
    per band point (``sequence`` = the step index, log time = its time).
    """
    from runner.simulation import jsonable as _jsonable
    from runner.log.writer import ChannelSpec, McapLog

    diagram = result.diagram
    width = sum(result.band_widths)
    by_block: dict[str, list[tuple[str, int, int]]] = {}
    offset = 0
    for (b, p), w in zip(result.band_ports, result.band_widths):
        by_block.setdefault(b, []).append((p, w, offset))
        offset += w
    channels = [ChannelSpec(f"/p{q}/{b}", [(p, w, qi * width + o) for p, w, o in fields])
                for qi, q in enumerate(PERCENTILES) for b, fields in by_block.items()]
    spec = result.spec
    meta = {
        "kind": "sweep bands",
        "name": diagram.name,
        "Ts": repr(diagram.Ts),
        "t_final": repr(diagram.t_final),
        "band_stride_steps": str(int(result.band_steps[1] - result.band_steps[0]) if len(result.band_steps) > 1 else 1),
        "percentiles": ",".join(map(str, PERCENTILES)),
        "samples": str(result.n_samples),
        "band_samples": str(result.n_band_samples),
        "seed": str(result.seed),
        "batch_size": str(spec.batch_size),
        "alpha": "" if spec.alpha is None else repr(spec.alpha),
        "vary": ";".join(f"{n}={d.text}" for n, d in spec.vary),
        "overrides": ";".join(spec.set_items),
        "parameters": json.dumps({k: _jsonable(v) for k, v in diagram.parameters.items()}, sort_keys=True),
    }
    row = np.empty(len(PERCENTILES) * width)
    log = McapLog(path, channels=channels, row_width=len(row), diagram_text=diagram.text,
                  diagram_name=diagram.name, metadata=meta)
    with log:
        for j, k in enumerate(result.band_steps):
            for qi in range(len(PERCENTILES)):
                row[qi * width:(qi + 1) * width] = result.bands[qi, j]
            log.append(int(k), int(k) * diagram.Ts, row)
    return Path(path)


def unsettled_counts(result: SweepResult) -> dict[str, int]:
    """Per response, the samples that ran to the end but never settled (settling time None)."""
    return {r.name: sum(1 for row in result.rows if row["status"] == "ok" and row[f"{r.name}.settling_time"] is None)
            for r in result.diagram.responses}


def write_summary(result: SweepResult, path: Path, rerun: list[str]) -> Path:
    """``summary.json``: the sweep's settings, pass rate, worst sample and its re-run command."""
    spec = result.spec
    worst = result.rows[result.worst]
    doc = {
        "diagram": spec.diagram, "name": result.diagram.name, "samples": result.n_samples, "seed": result.seed,
        "batch_size": spec.batch_size, "chunks": result.n_chunks, "alpha": spec.alpha,
        "vary": {n: d.text for n, d in spec.vary}, "set": list(spec.set_items), "t_final": result.diagram.t_final,
        "mode": result.mode, "elapsed_s": result.elapsed, "passed": result.pass_count,
        "pass_rate": result.pass_count / result.n_samples, "band_samples": result.n_band_samples,
        "worst": worst, "rerun": rerun, "did_not_settle": unsettled_counts(result),
    }
    Path(path).write_text(json.dumps(doc, indent=2, default=_jsonable_default), encoding="utf-8")
    return Path(path)


def _jsonable_default(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serializable: {type(value).__name__}")
