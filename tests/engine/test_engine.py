"""Engine and schedule: order, algebraic-loop path, multi-rate hold, time, non-finite stop, batch."""

from __future__ import annotations

import json

import numpy as np
import pytest

from runner.diagram.load import load
from runner.engine.plan import compile_plan
from runner.simulation import simulate
from runner.engine.loops import step_loop
from runner.errors import DiagramError


def write(tmp_path, doc: dict, name: str = "d.json"):
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


def diagram(blocks: dict, connections: list, Ts=0.1, t_final=1.0, **extra) -> dict:
    return {"name": "t", "Ts": Ts, "t_final": t_final, "blocks": blocks, "connections": connections, **extra}


def test_order_follows_feedthrough_not_file_order(tmp_path):
    doc = diagram(
        {
            "g2": {"type": "Gain", "params": {"K": 2}},
            "g1": {"type": "Gain", "params": {"K": 3}},
            "src": {"type": "Constant", "params": {"value": 1}},
            "delay": {"type": "UnitDelay"},
        },
        [["src.out", "g1.in"], ["g1.out", "g2.in"], ["g2.out", "delay.in"]],
    )
    d = load(write(tmp_path, doc))
    # delay has no feedthrough: it may run first; src -> g1 -> g2 must keep their order.
    assert d.order.index("src") < d.order.index("g1") < d.order.index("g2")
    assert d.order == ["src", "g1", "g2", "delay"] or d.order[0] == "delay"


@pytest.mark.parametrize("loop_block, expected", [
    ({"type": "Gain", "params": {"K": 0.5}},
     "algebraic loop: sum1.out -> C.in -> C.out -> sum1.in2"),
    ({"type": "Integrator", "params": {"method": "trapezoidal"}},
     "algebraic loop: sum1.out -> C.in -> C.out -> sum1.in2"),
    ({"type": "Integrator", "params": {"method": "forward_euler"}}, None),
    ({"type": "UnitDelay"}, None),
    ({"type": "TransferFunction", "params": {"num": [1], "den": [1, 1], "method": "zoh"}}, None),
    ({"type": "TransferFunction", "params": {"num": [1], "den": [1, 1], "method": "tustin"}},
     "algebraic loop: sum1.out -> C.in -> C.out -> sum1.in2"),
])
def test_algebraic_loop_path_and_loop_breakers(tmp_path, loop_block, expected):
    doc = diagram(
        {"r": {"type": "Constant", "params": {"value": 1}},
         "sum1": {"type": "Sum", "params": {"signs": "+-"}},
         "C": loop_block},
        [["r.out", "sum1.in1"], ["sum1.out", "C.in"], ["C.out", "sum1.in2"]],
    )
    path = write(tmp_path, doc)
    if expected is None:
        d = load(path)
        assert set(d.order) == {"r", "sum1", "C"}
    else:
        with pytest.raises(DiagramError, match=expected.replace(".", r"\.")):
            load(path)


def test_loop_through_plant_is_not_algebraic(tmp_path):
    doc = diagram(
        {"r": {"type": "Constant", "params": {"value": 0.1}},
         "e": {"type": "Sum", "params": {"signs": "+-"}},
         "k": {"type": "Gain", "params": {"K": 2}},
         "plant": {"type": "MassSpringDamper"}},
        [["r.out", "e.in1"], ["plant.z", "e.in2"], ["e.out", "k.in"], ["k.out", "plant.F"]],
    )
    d = load(write(tmp_path, doc))
    assert d.order.index("plant") < d.order.index("e") < d.order.index("k")


def test_multirate_block_holds_between_hits(tmp_path):
    doc = diagram(
        {"t": {"type": "Ramp", "params": {"slope": 1.0}},
         "slow": {"type": "ZeroOrderHold", "sample_time": 0.3},
         "fast": {"type": "Gain", "params": {"K": 1}}},
        [["t.out", "slow.in"], ["t.out", "fast.in"]], Ts=0.1, t_final=1.0,
    )
    d = load(write(tmp_path, doc))
    res = simulate(d, record=[("slow", "out"), ("fast", "out")])
    k = np.arange(11)
    np.testing.assert_allclose(res.signals[("fast", "out")][:, 0, 0], k * 0.1)
    np.testing.assert_allclose(res.signals[("slow", "out")][:, 0, 0], (k // 3) * 3 * 0.1)


def test_multirate_discrete_block_updates_at_its_own_period(tmp_path):
    # A forward-Euler integrator at 3*Ts of a constant 1 rises by 3*Ts per own sample.
    doc = diagram(
        {"one": {"type": "Constant", "params": {"value": 1}},
         "int": {"type": "Integrator", "params": {"method": "forward_euler"}, "sample_time": 0.03}},
        [["one.out", "int.in"]], Ts=0.01, t_final=0.3,
    )
    d = load(write(tmp_path, doc))
    res = simulate(d, record=[("int", "out")])
    k = np.arange(31)
    np.testing.assert_allclose(res.signals[("int", "out")][:, 0, 0], (k // 3) * 0.03, atol=1e-15)


@pytest.mark.parametrize("factor", [0.025, 0.15, 0.25])
def test_sample_time_must_be_multiple_of_Ts(tmp_path, factor):
    doc = diagram({"c": {"type": "Constant", "params": {"value": 1}, "sample_time": factor}}, [], Ts=0.1)
    with pytest.raises(DiagramError, match=rf"\$\.blocks\.c\.sample_time: block 'c': sample_time {factor:g} s "
                                           r"is not an integer multiple of Ts = 0\.1 s"):
        load(write(tmp_path, doc))


def test_no_time_drift_over_a_million_steps(tmp_path):
    """t_k = k*Ts exactly: an accumulated t += Ts would be off by ~1e-7 here."""
    Ts = 0.001
    n = 10 ** 6
    doc = diagram({"t": {"type": "Ramp", "params": {"slope": 1.0}}}, [], Ts=Ts, t_final=n * Ts)
    d = load(write(tmp_path, doc))
    assert d.n_steps == n
    plan = compile_plan(d)
    seen = {}

    def sink(k, t, S):
        if k % 250000 == 0 or k == n:
            seen[k] = (t, S[0, 0])

    assert step_loop(plan, sink) == n + 1
    for k, (t, ramp) in seen.items():
        assert t == k * Ts
        assert ramp == k * Ts
    accumulated = 0.0
    for _ in range(n):
        accumulated += Ts
    assert abs(accumulated - n * Ts) > 1e-9  # why step-index time matters
    assert seen[n][0] == n * Ts


def test_non_finite_signal_stops_with_block_port_and_time(tmp_path):
    # 1/u with u crossing zero at t = 0.5: inf at step 5.
    doc = diagram(
        {"t": {"type": "Ramp", "params": {"slope": 1.0, "offset": -0.5}},
         "inv": {"type": "Function", "params": {"expr": "1/u"}},
         "g": {"type": "Gain", "params": {"K": 2}}},
        [["t.out", "inv.in"], ["inv.out", "g.in"]], Ts=0.1, t_final=1.0,
    )
    d = load(write(tmp_path, doc))
    with np.errstate(divide="ignore"):
        res = simulate(d, record=[("g", "out")])
    assert res.status == "error"
    assert str(res.error) == "non-finite value in 'inv.out' (Function) at t = 0.5 s (step 5)"
    assert res.error.block == "inv" and res.error.port == "out" and res.error.step == 5
    assert res.steps == 6
    np.testing.assert_allclose(res.signals[("g", "out")][:5, 0, 0], 2 / (np.arange(5) * 0.1 - 0.5))


def test_batch_rows_are_independent_runs(tmp_path):
    doc = diagram(
        {"r": {"type": "Step", "params": {"amplitude": 1.0}},
         "e": {"type": "Sum", "params": {"signs": "+-"}},
         "k": {"type": "Gain", "params": {"K": 4}},
         "plant": {"type": "MassSpringDamper", "params": {"alpha": 0.2}}},
        [["r.out", "e.in1"], ["plant.z", "e.in2"], ["e.out", "k.in"], ["k.out", "plant.F"]],
        Ts=0.01, t_final=2.0, seed=3,
    )
    d = load(write(tmp_path, doc))
    batch = simulate(d, record=[("plant", "z")], batch=5)
    z = batch.signals[("plant", "z")][:, :, 0]
    assert z.shape == (201, 5)
    assert np.ptp(z[-1]) > 1e-3  # the five drawn plants differ
    # Same seed, batch of 1: the first row is the same plant and the same run.
    d1 = load(write(tmp_path, doc, "d1.json"))
    single = simulate(d1, record=[("plant", "z")], batch=1)
    np.testing.assert_allclose(single.signals[("plant", "z")][:, 0, 0], z[:, 0], rtol=0, atol=1e-15)


def test_same_seed_same_noise_different_seed_different(tmp_path):
    doc = diagram({"n": {"type": "Noise", "params": {"std": 1.0}}}, [], Ts=0.1, t_final=1.0, seed=7)
    path = write(tmp_path, doc)
    a = simulate(load(path), record=[("n", "out")]).signals[("n", "out")]
    b = simulate(load(path), record=[("n", "out")]).signals[("n", "out")]
    c = simulate(load(path, seed=8), record=[("n", "out")]).signals[("n", "out")]
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_t_final_not_a_multiple_of_Ts_rounds_to_nearest_step(tmp_path):
    doc = diagram({"c": {"type": "Constant", "params": {"value": 1}}}, [], Ts=0.1, t_final=0.34)
    d = load(write(tmp_path, doc))
    assert d.n_steps == 3
    assert simulate(d).steps == 4


def test_log_metadata_holds_parameters_including_complex_and_tf(tmp_path):
    import runner

    doc = diagram({"c": {"type": "Constant", "params": {"value": "k"}}}, [], Ts=0.1, t_final=0.2,
                  parameters={"k": 2.0, "poles": "roots([1, 2, 5])", "G": "lpf(3)"})
    out = tmp_path / "m.mcap"
    res = simulate(load(write(tmp_path, doc)), log_path=out)
    assert res.status == "ok"
    params = json.loads(runner.read_log(out).metadata["run"]["parameters"])
    assert params["k"] == 2.0
    assert sorted(map(tuple, params["poles"])) == [(-1.0, -2.0), (-1.0, 2.0)]
    assert params["G"] == {"num": [3.0], "den": [1.0, 3.0]}
