"""Step-response metrics of a logged run: rise time, overshoot, settling, error, effort.

A reference that is piecewise constant (steps, square waves) is cut into
segments at its changes; each segment is a step from the output's value at the
segment's start to the new reference level, and gets:

- rise time: from 10 % to 90 % of the output's travel to its level at the
  segment's end (the step itself when the output settles on the reference; the
  book's ``tr`` in ``wn = 2.2/tr``);
- overshoot: peak past the new level, in percent of the step;
- settling time: from the segment's start until the output stays within 2 %
  of the step around the new level (None if it never does within the segment);
- steady-state error: reference minus output at the segment's last sample;
- peak |effort| within the segment, against the declared limit.

A reference that changes at more than ``MAX_SEGMENTS`` samples (a ramp, a
sine) gets only the RMS and peak tracking error and the peak effort.

A response meets its declared spec (:func:`spec_failures` lists what it
misses) when every step segment ends within ``tolerance`` of its level
(default ``DEFAULT_TOLERANCE`` of the step), the peak effort does not exceed
``limit``, and, where a designed rise time ``tr`` is declared, every measured
rise time is within ``TR_BAND`` (20 %) of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_SEGMENTS = 50
SETTLE_BAND = 0.02
DEFAULT_TOLERANCE = 0.01
TR_BAND = 0.2


@dataclass
class Segment:
    t_start: float
    t_end: float
    start: float
    target: float
    rise_time: float | None
    overshoot: float | None
    settling_time: float | None
    final_error: float
    peak_effort: float | None


@dataclass
class ResponseMetrics:
    name: str
    segments: list[Segment]
    rms_error: float
    peak_error: float
    peak_effort: float | None
    limit: float | None


def segment_starts(ref: np.ndarray) -> np.ndarray:
    """Indices where a piecewise-constant reference takes a new value (0 included)."""
    scale = max(float(np.max(np.abs(ref))), 1.0)
    changes = np.flatnonzero(np.abs(np.diff(ref)) > 1e-9 * scale) + 1
    return np.concatenate([[0], changes])


def step_metrics(t: np.ndarray, y: np.ndarray, start: float, target: float) -> tuple:
    """(rise time, overshoot %, settling time) of ``y`` stepping from ``start`` to ``target``."""
    step = target - start
    if abs(step) < 1e-12 * max(abs(target), 1.0):
        return None, None, None
    z = (y - start) / step
    i10 = np.flatnonzero(z >= 0.1)
    i90 = np.flatnonzero(z >= 0.9)
    rise = float(t[i90[0]] - t[i10[0]]) if len(i90) and len(i10) else None
    overshoot = max(float(np.max(z) - 1.0) * 100.0, 0.0)
    outside = np.flatnonzero(np.abs(z - 1.0) > SETTLE_BAND)
    if len(outside) == 0:
        settling = 0.0
    elif outside[-1] == len(z) - 1:
        settling = None
    else:
        settling = float(t[outside[-1] + 1] - t[0])
    return rise, overshoot, settling


def response_metrics(name: str, t: np.ndarray, ref: np.ndarray, y: np.ndarray,
                     effort: np.ndarray | None = None, limit: float | None = None) -> ResponseMetrics:
    """Metrics of one response; ``ref``, ``y``, ``effort`` are 1-D arrays over ``t``."""
    err = ref - y
    peak_effort = float(np.max(np.abs(effort))) if effort is not None and len(effort) else None
    starts = segment_starts(ref)
    segments = []
    if len(starts) <= MAX_SEGMENTS:
        ends = np.concatenate([starts[1:], [len(t)]])
        for a, b in zip(starts, ends):
            if b - a < 2:  # a reference change at the very last sample has no response yet
                continue
            rise, over, settle = step_metrics(t[a:b], y[a:b], float(y[a]), float(ref[a]))
            if over is not None:
                # 10-90 % of the travel the output makes (to its level at the segment's end, as
                # MATLAB's stepinfo), which differs from the step when it settles off the level
                rise = step_metrics(t[a:b], y[a:b], float(y[a]), float(y[b - 1]))[0]
            segments.append(Segment(
                t_start=float(t[a]), t_end=float(t[b - 1]), start=float(y[a]), target=float(ref[a]),
                rise_time=rise, overshoot=over, settling_time=settle, final_error=float(err[b - 1]),
                peak_effort=float(np.max(np.abs(effort[a:b]))) if effort is not None else None))
    return ResponseMetrics(name, segments, float(np.sqrt(np.mean(err ** 2))), float(np.max(np.abs(err))),
                           peak_effort, limit)


def spec_failures(m: ResponseMetrics, tr: float | None = None, tolerance: float | None = None) -> list[str]:
    """What ``m`` misses of its declared spec, one short phrase each (empty: met)."""
    failures = []
    for s in m.segments:
        step = abs(s.target - s.start)
        if s.rise_time is None and s.overshoot is None:
            continue
        allowed = tolerance if tolerance is not None else DEFAULT_TOLERANCE * step
        if abs(s.final_error) > allowed:
            failures.append(f"error {abs(s.final_error):.3g} > {allowed:.3g} at t = {s.t_end:g} s")
        if tr is not None and (s.rise_time is None or abs(s.rise_time - tr) > TR_BAND * tr):
            rise = "none" if s.rise_time is None else f"{s.rise_time:.3g} s"
            failures.append(f"rise time {rise} not within {TR_BAND:.0%} of tr = {tr:g} s (t = {s.t_start:g} s)")
    if m.limit is not None and m.peak_effort is not None and m.peak_effort > m.limit * (1 + 1e-9):
        failures.append(f"peak effort {m.peak_effort:.3g} > limit {m.limit:g}")
    return failures


def format_table(metrics: list[ResponseMetrics]) -> str:
    """A fixed-width text table, one row per step segment."""
    header = ("response", "t [s]", "step", "rise [s]", "overshoot", "settle [s]", "final err", "peak |u|")
    rows = [header]

    def num(v, fmt="{:.3g}"):
        return "-" if v is None else fmt.format(v)

    for m in metrics:
        limit = f" / {m.limit:g}" if m.limit is not None else ""
        for s in m.segments:
            if s.rise_time is None and s.overshoot is None:
                continue
            rows.append((m.name, f"{s.t_start:g}-{s.t_end:g}", f"{s.start:.3g} -> {s.target:.3g}",
                         num(s.rise_time), num(s.overshoot, "{:.1f} %"),
                         "not settled" if s.settling_time is None else num(s.settling_time),
                         f"{s.final_error:.2e}", num(s.peak_effort) + limit))
        if not any(s.rise_time is not None or s.overshoot is not None for s in m.segments):
            rows.append((m.name, "all", "-", "-", "-", "-", f"rms {m.rms_error:.2e}",
                         num(m.peak_effort) + limit))
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
