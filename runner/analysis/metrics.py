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

A run's metrics are computed as it runs (:class:`ResponseTracker`, fed chunk by chunk),
in memory that does not depend on the run's length: the rise, measured over the travel
to the output's level at the segment's end, comes from the output's running records
(:class:`_Records`), not from the stored signal.

A response meets its declared spec (:func:`spec_failures` lists what it
misses) when every step segment ends within ``tolerance`` of its level
(default ``DEFAULT_TOLERANCE`` of the step), the peak effort does not exceed
``limit``, and, where a designed rise time ``tr`` is declared, every measured
rise time is within ``TR_BAND`` (20 %) of it.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

MAX_SEGMENTS = 50
MAX_RECORDS = 2 ** 20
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


def segment_starts(ref: np.ndarray, scale: float | None = None) -> np.ndarray:
    """Indices where a piecewise-constant reference takes a new value (0 included).

    A change is one larger than ``1e-9 * scale``, ``scale`` being ``max(|ref|, 1)`` over
    ``ref`` unless given (a run fed in chunks passes its running maximum).
    """
    if scale is None:
        scale = max(float(np.max(np.abs(ref))), 1.0)
    changes = np.flatnonzero(np.abs(np.diff(ref)) > 1e-9 * scale) + 1
    return np.concatenate([[0], changes])


class _Records:
    """The running maximum of a signal as it is fed: each sample that beat every earlier one.

    The first sample at which ``y`` reaches a level is the first record at or above it,
    so the 10 % and 90 % crossings of a travel known only at the segment's end are found
    from these alone. A signal settling on a level or noisy about it sets few records;
    one that rises through a whole long segment would set one per sample, so past
    ``MAX_RECORDS`` every other one is dropped (a crossing is then found to within the
    gap between the records kept, and ``thinned`` says so).
    """

    def __init__(self, sign: float):
        self.sign = sign
        self.t: list[float] = []
        self.v: list[float] = []
        self.thinned = False

    def feed(self, t: np.ndarray, y: np.ndarray) -> None:
        s = self.sign * y
        best = np.maximum.accumulate(s)
        if self.v:
            best = np.maximum(best, self.v[-1])
            new = s > np.concatenate([[self.v[-1]], best[:-1]])
        else:
            new = np.concatenate([[True], s[1:] > best[:-1]])
        idx = np.flatnonzero(new)
        self.t += t[idx].tolist()
        self.v += s[idx].tolist()
        while len(self.v) > MAX_RECORDS:
            self.t, self.v, self.thinned = self.t[::2], self.v[::2], True

    def first_reaching(self, level: float) -> float | None:
        """Time of the first sample with ``sign * y >= level`` (None if none)."""
        i = bisect.bisect_left(self.v, level)
        return self.t[i] if i < len(self.v) else None


class _SegmentTracker:
    """Step metrics of one segment of the output, ``y`` going from ``start`` to ``target``, fed in chunks.

    Overshoot and the settling band are measured against the target (known from the
    segment's first sample); the rise is measured over the travel to the output's level at
    the segment's end (as MATLAB's stepinfo), which is known only when the segment ends, so
    it comes from the output's records (:class:`_Records`) in both directions.
    """

    def __init__(self, t0: float, start: float, target: float):
        self.t_start = t0
        self.start = start
        self.target = target
        self.step = target - start
        self.flat = abs(self.step) < 1e-12 * max(abs(target), 1.0)
        self.y_max = -math.inf
        self.y_min = math.inf
        self.settled_from: float | None = t0  # time after the last sample outside the band
        self.outside_at_end = False
        self.up, self.down = _Records(1.0), _Records(-1.0)
        self.t_end = t0
        self.y_end = start
        self.final_error = 0.0
        self.peak_effort: float | None = None
        self.samples = 0

    def feed(self, t: np.ndarray, y: np.ndarray, err: np.ndarray, effort: np.ndarray | None) -> None:
        if self.outside_at_end:
            self.settled_from, self.outside_at_end = float(t[0]), False
        if not self.flat:
            z = (y - self.start) / self.step
            outside = np.flatnonzero(np.abs(z - 1.0) > SETTLE_BAND)
            if len(outside):
                last = outside[-1]
                if last == len(z) - 1:
                    self.outside_at_end = True
                else:
                    self.settled_from = float(t[last + 1])
        self.y_max = max(self.y_max, float(np.max(y)))
        self.y_min = min(self.y_min, float(np.min(y)))
        self.up.feed(t, y)
        self.down.feed(t, y)
        self.samples += len(t)
        self.t_end, self.y_end, self.final_error = float(t[-1]), float(y[-1]), float(err[-1])
        if effort is not None:
            peak = float(np.max(np.abs(effort)))
            self.peak_effort = peak if self.peak_effort is None else max(self.peak_effort, peak)

    def rise_time(self, level: float) -> float | None:
        """10-90 % rise of the output's travel from ``start`` to ``level``."""
        travel = level - self.start
        if abs(travel) < 1e-12 * max(abs(level), 1.0):
            return None
        records = self.up if travel > 0 else self.down
        shift = records.sign * self.start
        t10 = records.first_reaching(shift + 0.1 * abs(travel))
        t90 = records.first_reaching(shift + 0.9 * abs(travel))
        return None if t10 is None or t90 is None else t90 - t10

    def overshoot(self) -> float | None:
        if self.flat:
            return None
        peak = self.y_max if self.step > 0 else self.y_min
        return max(((peak - self.start) / self.step - 1.0) * 100.0, 0.0)

    def settling_time(self) -> float | None:
        if self.flat or self.outside_at_end:
            return None
        return self.settled_from - self.t_start

    def segment(self) -> Segment:
        over = self.overshoot()
        return Segment(
            t_start=self.t_start, t_end=self.t_end, start=self.start, target=self.target,
            rise_time=self.rise_time(self.y_end) if over is not None else None, overshoot=over,
            settling_time=self.settling_time(), final_error=self.final_error, peak_effort=self.peak_effort)


class ResponseTracker:
    """The metrics of one response over a run fed in chunks, in memory that does not grow with the run.

    ``feed(t, ref, y, effort)`` takes consecutive chunks of the run's samples;
    :meth:`result` gives the same :class:`ResponseMetrics` as :func:`response_metrics` over
    the whole arrays (to rounding of the RMS error's sum). A segment's state is a few
    numbers and the output's records (:class:`_Records`).
    """

    def __init__(self, name: str, limit: float | None = None):
        self.name = name
        self.limit = limit
        self._segments: list[_SegmentTracker] | None = []
        self._count = 0  # segments started (MAX_SEGMENTS + 1 or more: a ramp or a sine)
        self._ref_last: float | None = None
        self._scale = 1.0
        self._n = 0
        self._sum_sq = 0.0
        self._peak_error = 0.0
        self._peak_effort: float | None = None

    def feed(self, t: np.ndarray, ref: np.ndarray, y: np.ndarray, effort: np.ndarray | None = None) -> None:
        if len(t) == 0:
            return
        err = ref - y
        self._n += len(t)
        self._sum_sq += float(np.sum(err ** 2))
        self._peak_error = max(self._peak_error, float(np.max(np.abs(err))))
        if effort is not None:
            peak = float(np.max(np.abs(effort)))
            self._peak_effort = peak if self._peak_effort is None else max(self._peak_effort, peak)
        self._scale = max(self._scale, float(np.max(np.abs(ref))))
        if self._ref_last is None:
            starts = segment_starts(ref, self._scale)
        else:
            starts = segment_starts(np.concatenate([[self._ref_last], ref]), self._scale)[1:] - 1
        self._ref_last = float(ref[-1])
        if self._segments is None:
            return
        self._count += len(starts)
        if self._count > MAX_SEGMENTS:
            self._segments = None
            return
        new = set(starts.tolist())
        bounds = sorted(new | {0, len(t)})
        for a, b in zip(bounds[:-1], bounds[1:]):
            if a in new:
                self._segments.append(_SegmentTracker(float(t[a]), float(y[a]), float(ref[a])))
            self._segments[-1].feed(t[a:b], y[a:b], err[a:b], None if effort is None else effort[a:b])

    def result(self) -> ResponseMetrics:
        # a reference change at the very last sample has no response yet
        segments = [s.segment() for s in self._segments or () if s.samples >= 2]
        rms = math.sqrt(self._sum_sq / self._n) if self._n else math.nan
        return ResponseMetrics(self.name, segments, rms, self._peak_error, self._peak_effort, self.limit)


def step_metrics(t: np.ndarray, y: np.ndarray, start: float, target: float) -> tuple:
    """(rise time, overshoot %, settling time) of ``y`` stepping from ``start`` to ``target``."""
    seg = _SegmentTracker(float(t[0]), start, target)
    seg.feed(t, y, target - y, None)
    return seg.rise_time(target), seg.overshoot(), seg.settling_time()


def response_metrics(name: str, t: np.ndarray, ref: np.ndarray, y: np.ndarray,
                     effort: np.ndarray | None = None, limit: float | None = None) -> ResponseMetrics:
    """Metrics of one response; ``ref``, ``y``, ``effort`` are 1-D arrays over ``t``."""
    tracker = ResponseTracker(name, limit)
    tracker.feed(t, ref, y, effort)
    return tracker.result()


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
