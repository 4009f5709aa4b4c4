"""Response metrics against closed forms of a second-order step response."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from runner.analysis.metrics import format_table, response_metrics, segment_starts, spec_failures, step_metrics


def second_order(t, zeta, wn):
    wd = wn * math.sqrt(1 - zeta**2)
    return 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))


@pytest.mark.parametrize("zeta, wn", [(0.3, 2.0), (0.5, 1.0), (0.707, 2.2), (0.9, 0.22)])
def test_step_metrics_match_closed_forms(zeta, wn):
    dt = 1e-3 / wn
    t = np.arange(0, 40 / (zeta * wn), dt)
    y = second_order(t, zeta, wn)
    rise, overshoot, settling = step_metrics(t, y, 0.0, 1.0)
    t10 = brentq(lambda s: second_order(np.array(s), zeta, wn) - 0.1, 0, math.pi / wn)
    t90 = brentq(lambda s: second_order(np.array(s), zeta, wn) - 0.9, 0, math.pi / (wn * math.sqrt(1 - zeta**2)))
    assert rise == pytest.approx(t90 - t10, abs=2 * dt)
    assert overshoot == pytest.approx(100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), abs=1e-3)
    # settling: the last crossing of the 2 % band, found on a 10x finer grid
    fine = np.arange(0, t[-1], dt / 10)
    outside = np.flatnonzero(np.abs(second_order(fine, zeta, wn) - 1) > 0.02)
    assert settling == pytest.approx(fine[outside[-1]], abs=2 * dt)


def test_step_down_and_offset_levels():
    t = np.linspace(0, 20, 20001)
    y = 3 - 2 * second_order(t, 0.5, 1.0)  # from 3 down to 1
    rise, overshoot, _ = step_metrics(t, y, 3.0, 1.0)
    ref_rise, ref_over, _ = step_metrics(t, second_order(t, 0.5, 1.0), 0.0, 1.0)
    assert rise == pytest.approx(ref_rise, abs=1e-12)
    assert overshoot == pytest.approx(ref_over, abs=1e-9)


def test_square_wave_segments_and_final_errors():
    Ts = 0.01
    k = np.arange(20001)
    t = k * Ts
    ref = np.where((k // 5000) % 2 == 0, 1.0, 0.0)
    assert segment_starts(ref).tolist() == [0, 5000, 10000, 15000, 20000]
    # a first-order follower of the reference
    y = np.zeros_like(ref)
    for i in range(1, len(k)):
        y[i] = y[i - 1] + Ts * (ref[i - 1] - y[i - 1])
    m = response_metrics("y", t, ref, y, effort=ref - y, limit=1.0)
    assert len(m.segments) == 4  # the one-sample segment at t = 200 s is skipped
    for seg in m.segments:
        assert seg.final_error == pytest.approx(ref[int(round(seg.t_end / Ts))] - y[int(round(seg.t_end / Ts))])
    assert m.peak_effort == pytest.approx(1.0)
    assert spec_failures(m) == []
    assert spec_failures(m, tolerance=1e-30)[0].startswith("error ")
    assert "rise time" in spec_failures(m, tr=0.5)[0]
    m.limit = 0.5
    assert spec_failures(m)[-1] == "peak effort 1 > limit 0.5"


def test_non_piecewise_reference_gets_rms_only():
    t = np.linspace(0, 10, 1001)
    ref = np.sin(t)
    y = np.sin(t - 0.1)
    m = response_metrics("s", t, ref, y)
    assert m.segments == []
    assert m.rms_error == pytest.approx(np.sqrt(np.mean((ref - y) ** 2)))
    assert "rms" in format_table([m])


def test_rise_time_is_over_the_travel_when_the_output_settles_off_the_level():
    """A first-order response settling at 80 % of a unit step: 10-90 % of its own travel is ln(9) tau."""
    tau = 0.7
    t = np.arange(0, 20, 1e-3)
    ref = np.ones_like(t)
    y = 0.8 * (1 - np.exp(-t / tau))
    (seg,) = response_metrics("y", t, ref, y).segments
    assert seg.rise_time == pytest.approx(math.log(9) * tau, abs=2e-3)
    assert seg.final_error == pytest.approx(0.2, abs=1e-9)
    # the spec then misses on the error, not on the rise
    assert spec_failures(response_metrics("y", t, ref, y), tr=math.log(9) * tau) == [
        "error 0.2 > 0.01 at t = 19.999 s"]


def test_a_step_that_never_settles_says_so():
    """Undamped oscillation about the level: always outside the 2 % band, so no settling time."""
    t = np.arange(0, 10, 0.01)
    ref = np.ones_like(t)
    ref[0] = 0.0
    y = 1.0 - np.cos(2.0 * t)
    m = response_metrics("y", t, ref, y)
    assert m.segments[-1].settling_time is None
    row = [line for line in format_table([m]).splitlines() if line.startswith("y ")][-1]
    assert "not settled" in row


@pytest.mark.parametrize("seed", range(6))
def test_metrics_fed_in_chunks_equal_the_whole_arrays(seed):
    """A run's tracker sees its samples in chunks of any size: the metrics do not depend on the cut."""
    from runner.analysis.metrics import ResponseTracker

    rng = np.random.default_rng(seed)
    Ts = 0.01
    t = np.arange(6000) * Ts
    levels = rng.uniform(-2, 2, size=4)
    ref = levels[np.minimum((t // 15).astype(int), 3)]
    ref[:50 * seed] = 0.0
    y = np.zeros_like(ref)
    v = 0.0
    for i in range(1, len(t)):  # an underdamped follower plus sensor noise
        v += Ts * (4 * (ref[i - 1] - y[i - 1]) - 1.2 * v)
        y[i] = y[i - 1] + Ts * v
    y += rng.normal(0, 1e-3, size=len(y))
    effort = 4 * (ref - y)
    whole = response_metrics("y", t, ref, y, effort, 3.0)
    cuts = np.sort(rng.choice(np.arange(1, len(t)), size=40, replace=False))
    tracker = ResponseTracker("y", 3.0)
    for a, b in zip([0, *cuts], [*cuts, len(t)]):
        tracker.feed(t[a:b], ref[a:b], y[a:b], effort[a:b])
    chunked = tracker.result()
    assert len(whole.segments) >= 3
    assert chunked.segments == whole.segments
    assert (chunked.peak_error, chunked.peak_effort) == (whole.peak_error, whole.peak_effort)
    assert chunked.rms_error == pytest.approx(whole.rms_error, rel=1e-12)
    # and the whole-array rise is the first-crossing rise of the travel, recomputed by hand
    for seg in whole.segments:
        a, b = int(round(seg.t_start / Ts)), int(round(seg.t_end / Ts)) + 1
        z = (y[a:b] - y[a]) / (y[b - 1] - y[a])
        assert seg.rise_time == pytest.approx(t[a:b][np.argmax(z >= 0.9)] - t[a:b][np.argmax(z >= 0.1)], abs=1e-12)


def test_records_past_their_cap_are_thinned_and_say_so(monkeypatch):
    import runner.analysis.metrics as metrics

    monkeypatch.setattr(metrics, "MAX_RECORDS", 100)
    t = np.arange(1000) * 0.01
    records = metrics._Records(1.0)
    records.feed(t, t.copy())  # a ramp: every sample is a record
    assert records.thinned and len(records.v) <= 100
    assert records.first_reaching(5.0) == pytest.approx(5.0, abs=0.01 * 2 ** 4)
