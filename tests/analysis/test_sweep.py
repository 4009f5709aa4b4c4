"""runner.analysis.sweep: distributions, the sample design, seeding and chunking, batched runs, outputs."""

from __future__ import annotations

import csv
import itertools
import json
import zlib
from pathlib import Path

import numpy as np
import pytest

from runner import read_log
from runner.cli.main import main as runner_main
from runner.analysis.sweep import SweepSpec, prepare, run_sweep
from runner.analysis.sweep_chunk import release_instances, run_chunk
from runner.analysis.sweep_design import SweepError, parse_vary, run_seed, sample_values
from runner.analysis.sweep_output import rerun_command, write_bands, write_summary, write_table

ROOT = Path(__file__).resolve().parents[2]

PASS_BLOCK = '''
from blocks.base import FunctionBlock


class Pass(FunctionBlock):
    """Test block without a compiled form: out = in."""

    parameters = {}

    def setup(self):
        self.declare_input("in")
        self.declare_output("out")

    def output(self, t, u):
        return (u[0].copy(),)
'''

NAN_BLOCK = '''
import numpy as np
from blocks.base import Param, SourceBlock


class NanAfter(SourceBlock):
    """Test source: 0, except NaN in batch row ``row`` from ``t_nan`` on."""

    parameters = {"row": Param(0, "", "batch row that goes NaN", kind="int"),
                  "t_nan": Param(1.0, "s", "time it goes NaN")}

    def setup(self):
        self.declare_output("out", 1)

    def initialize(self, batch, rng):
        self.batch = batch

    def output(self, t, u):
        y = np.zeros((self.batch, 1))
        if t >= self.p["t_nan"] and self.p["row"] < self.batch:
            y[self.p["row"]] = np.nan
        return (y,)
'''


def loop(tmp_path, t_final=4.0, disturbance=None, name="loop"):
    """r (step at 0.5 s) -> e = r - z -> kp -> MassSpringDamper (well damped); response z, effort F."""
    blocks = {
        "r": {"type": "Step", "params": {"amplitude": "amp", "t_step": 0.5}},
        "e": {"type": "Sum", "params": {"signs": "+-"}},
        "k": {"type": "Gain", "params": {"K": "kp"}},
        "u": {"type": "Sum", "params": {"signs": "++"}},
        "plant": {"type": "MassSpringDamper", "params": {"b": 20.0}},
        "d": disturbance or {"type": "Constant", "params": {"value": 0.0}},
    }
    doc = {
        "name": name, "Ts": 0.01, "t_final": t_final, "seed": 7,
        "parameters": {"kp": 200.0, "amp": 1.0},
        "blocks": blocks,
        "connections": [["r.out", "e.in1"], ["plant.z", "e.in2"], ["e.out", "k.in"], ["k.out", "u.in1"],
                        ["d.out", "u.in2"], ["u.out", "plant.F"]],
        "log": ["r.out", "plant.z", "k.out", "plant.state"],
        "responses": [{"name": "z", "reference": "r.out", "output": "plant.z", "effort": "k.out", "limit": 100}],
    }
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(doc))
    return path


def columns_of(result, trace):
    """Trace array -> {"block.port": (steps, width)}."""
    out, col = {}, 0
    for (b, p), w in zip(result.band_ports, result.band_widths):
        out[f"{b}.{p}"] = trace[:, col:col + w]
        col += w
    return out


# -- --vary syntax ------------------------------------------------------------------------

@pytest.mark.parametrize("text, name, kind, args", [
    ("Js=uniform(4,6)", "Js", "uniform", (4.0, 6.0)),
    (" kp = normal( 10 , 0.5 ) ", "kp", "normal", (10.0, 0.5)),
    ("tr=list(0.5, 1, 2e0)", "tr", "list", (0.5, 1.0, 2.0)),
    ("tr=list(-1)", "tr", "list", (-1.0,)),
    ("x_1=grid(0,1,5)", "x_1", "grid", (0.0, 1.0, 5.0)),
])
def test_parse_vary(text, name, kind, args):
    got_name, dist = parse_vary(text)
    assert (got_name, dist.kind, dist.args) == (name, kind, args)


@pytest.mark.parametrize("text, message", [
    ("Js", "--vary 'Js': expected NAME=DIST(ARGS) with DIST one of uniform(a,b), normal(mu,sigma), "
           "list(v1,v2,...) or grid(a,b,n)"),
    ("Js=uniform(4,6", "--vary 'Js=uniform(4,6': expected NAME=DIST(ARGS)"),
    ("Js=unifrom(4,6)", "--vary Js=unifrom(4,6): unknown distribution 'unifrom' (did you mean 'uniform'? use "),
    ("Js=beta(1,2)", "--vary Js=beta(1,2): unknown distribution 'beta' (use uniform(a,b), "),
    ("Js=uniform(4)", "--vary Js=uniform(4): uniform takes 2 numbers (a, b), got 1"),
    ("Js=normal(1,2,3)", "--vary Js=normal(1,2,3): normal takes 2 numbers (mu, sigma), got 3"),
    ("Js=uniform(6,4)", "--vary Js=uniform(6,4): uniform needs a <= b"),
    ("Js=normal(5,-1)", "--vary Js=normal(5,-1): normal needs sigma >= 0"),
    ("Js=uniform(a,6)", "--vary Js=uniform(a,6): 'a' is not a number"),
    ("Js=uniform(nan,6)", "--vary Js=uniform(nan,6): 'nan' is not a finite number"),
    ("Js=list()", "--vary Js=list(): list needs at least one value"),
    ("Js=grid(0,1,2.5)", "--vary Js=grid(0,1,2.5): grid needs an integer n >= 1, got 2.5"),
    ("Js=grid(0,1,0)", "--vary Js=grid(0,1,0): grid needs an integer n >= 1, got 0"),
])
def test_parse_vary_errors(text, message):
    with pytest.raises(SweepError) as err:
        parse_vary(text)
    assert str(err.value).startswith(message)


# -- the sample design ------------------------------------------------------------------------

def test_lists_and_grids_form_a_cycled_cartesian_product():
    vary = [parse_vary("a=list(1,2)"), parse_vary("b=grid(0,1,3)")]
    combos = list(itertools.product([1.0, 2.0], [0.0, 0.5, 1.0]))
    got = sample_values(vary, 14, seed=3)
    assert got == [combos[i % 6] for i in range(14)]


def test_random_draws_follow_their_own_stream_per_name():
    one = sample_values([parse_vary("Js=uniform(4,6)")], 50, seed=11)
    rng = np.random.default_rng(np.random.SeedSequence([11, 0, zlib.crc32(b"Js")]))
    np.testing.assert_array_equal([v[0] for v in one], rng.uniform(4, 6, 50))
    # a prefix of a larger sweep, and unchanged by another --vary option
    more = sample_values([parse_vary("kp=normal(1,2)"), parse_vary("Js=uniform(4,6)")], 80, seed=11)
    assert [v[1] for v in more[:50]] == [v[0] for v in one]
    assert all(4 <= v[0] <= 6 for v in one)


def test_run_seed_is_the_documented_function_of_seed_chunk_group():
    for s, c, g in [(0, 0, 0), (5, 3, 1), (2**31, 7, 12)]:
        assert run_seed(s, c, g) == int(np.random.SeedSequence([s, 1, c, g]).generate_state(1)[0])
    seeds = {run_seed(1, c, g) for c in range(20) for g in range(5)}
    assert len(seeds) == 100


def test_chunks_have_batch_size_samples_and_samples_may_be_implied(tmp_path):
    path = loop(tmp_path)
    _, tasks, seed = prepare(SweepSpec(str(path), samples=23, alpha=0.1, batch_size=10))
    assert seed == 7  # the diagram's seed
    assert [t.samples for t in tasks] == [tuple(range(0, 10)), tuple(range(10, 20)), tuple(range(20, 23))]
    _, tasks, _ = prepare(SweepSpec(str(path), vary=(parse_vary("kp=grid(10,30,3)"), parse_vary("amp=list(1,2)"))))
    assert [t.samples for t in tasks] == [tuple(range(6))]


# -- batched runs -------------------------------------------------------------------------

def test_alpha_draws_each_row_its_own_plant_from_the_chunk_seed(tmp_path):
    path = loop(tmp_path)
    result = run_sweep(SweepSpec(str(path), samples=12, seed=4, alpha=0.2, batch_size=5))
    assert result.plant_columns == [("plant", "m"), ("plant", "k"), ("plant", "b")]
    nominal = {"m": 5.0, "k": 3.0, "b": 20.0}
    for c, rows in enumerate([range(0, 5), range(5, 10), range(10, 12)]):
        seed = int(np.random.SeedSequence([4, 1, c, 0]).generate_state(1)[0])
        rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(b"plant")]))
        spread = 2 * rng.random((len(rows), 3)) - 1
        for r, i in enumerate(rows):
            row = result.rows[i]
            assert (row["sample"], row["chunk"], row["seed"], row["row"]) == (i, c, seed, r)
            for j, name in enumerate(("m", "k", "b")):
                assert row[f"plant.{name}"] == nominal[name] * (1 + 0.2 * spread[r, j])


def test_metrics_of_each_sample_from_its_trajectory(tmp_path):
    path = loop(tmp_path, t_final=8.0)
    result = run_sweep(SweepSpec(str(path), samples=6, seed=2, alpha=0.3, batch_size=6), trace=range(6))
    t = np.arange(801) * 0.01
    for i, row in enumerate(result.rows):
        sig = columns_of(result, result.traces[i])
        ref, z, u = sig["r.out"][:, 0], sig["plant.z"][:, 0], sig["k.out"][:, 0]
        a = 50  # the step at 0.5 s
        frac = (z[a:] - z[a]) / (1.0 - z[a])
        travel = (z[a:] - z[a]) / (z[-1] - z[a])  # the rise is over the output's own travel
        rise = t[a:][np.argmax(travel >= 0.9)] - t[a:][np.argmax(travel >= 0.1)]
        assert row["z.rise_time"] == pytest.approx(rise, abs=1e-12)
        assert row["z.overshoot"] == pytest.approx(max(frac.max() - 1, 0) * 100, rel=1e-12)
        assert row["z.ss_error"] == pytest.approx(abs(ref[-1] - z[-1]), rel=1e-12)
        assert row["z.peak_effort"] == pytest.approx(np.abs(u).max(), rel=1e-12)
        # a P loop on a spring: the error settles at k/(k + kp) of the step, far above 1 %
        assert row["z.ss_error"] == pytest.approx(row["plant.k"] / (row["plant.k"] + 200.0), rel=1e-2)
        assert row["met_spec"] is False and row["status"] == "ok"
        assert row["failures"].startswith("z: error ")


def test_grid_values_reach_the_diagram_and_batch_per_value(tmp_path):
    path = loop(tmp_path, t_final=8.0)
    result = run_sweep(SweepSpec(str(path), samples=6, seed=1, vary=(parse_vary("kp=list(100,400)"),)),
                       trace=range(6))
    assert [row["kp"] for row in result.rows] == [100.0, 400.0] * 3
    # two groups in the one chunk: rows 0..2 of each group's batch
    assert [row["row"] for row in result.rows] == [0, 0, 1, 1, 2, 2]
    for row in result.rows:
        # without alpha the plant is nominal (k = 3): P-loop steady-state error k/(k + kp)
        assert row["z.ss_error"] == pytest.approx(3 / (3 + row["kp"]), rel=1e-2)
        assert not result.plant_columns


def test_a_non_finite_sample_fails_alone_and_leaves_the_bands(tmp_path):
    (tmp_path / "nanblock.py").write_text(NAN_BLOCK)
    path = loop(tmp_path, disturbance={"type": "nanblock:NanAfter", "params": {"row": 2, "t_nan": 1.0}})
    spec = SweepSpec(str(path), samples=5, seed=1, alpha=0.2, allow_user_blocks=True, band_points=50)
    result = run_sweep(spec, trace=range(5))
    statuses = [row["status"] for row in result.rows]
    assert statuses == ["ok", "ok", "non-finite", "ok", "ok"]
    bad = result.rows[2]
    assert bad["failures"] == "non-finite value in 'd.out' at t = 1 s"
    assert bad["met_spec"] is False and bad["z.ss_error"] is None
    assert result.rows[3]["z.ss_error"] > 0
    assert result.n_band_samples == 4
    ok = np.stack([result.traces[i][result.band_steps] for i in (0, 1, 3, 4)], axis=1)
    np.testing.assert_array_equal(result.bands, np.percentile(ok, [5, 50, 95], axis=1))
    assert result.worst == 2


def test_a_sample_whose_values_do_not_load_is_an_error_row(tmp_path):
    path = loop(tmp_path)
    result = run_sweep(SweepSpec(str(path), seed=1, vary=(parse_vary("amp=list(1, 2)"),),
                                 set_items=("kp=20",), t_final=1.0))
    assert [row["status"] for row in result.rows] == ["ok", "ok"]
    # plant mass drawn negative cannot load: the sample is an error row, the sweep goes on
    path2 = tmp_path / "neg.json"
    doc = json.loads(path.read_text())
    doc["parameters"]["m"] = 5.0
    doc["blocks"]["plant"]["params"] = {"m": "m"}
    path2.write_text(json.dumps(doc))
    result = run_sweep(SweepSpec(str(path2), seed=1, vary=(parse_vary("m=list(5, -1)"),), t_final=1.0))
    assert [row["status"] for row in result.rows] == ["ok", "error"]
    assert result.rows[1]["failures"] == "block 'plant' (MassSpringDamper): parameter 'm' must be positive, got -1"
    assert result.worst == 1


def test_chunks_do_not_depend_on_what_ran_before(tmp_path):
    path = loop(tmp_path)
    _, tasks, _ = prepare(SweepSpec(str(path), samples=9, seed=5, alpha=0.2, batch_size=4,
                                    vary=(parse_vary("kp=list(15,25)"),)))
    forward = [run_chunk(t) for t in tasks]
    backward = [run_chunk(t) for t in reversed(tasks)][::-1]
    for a, b in zip(forward, backward):
        assert a.rows == b.rows
        np.testing.assert_array_equal(a.bands, b.bands)


def test_bands_are_percentiles_of_all_samples_on_the_strided_grid(tmp_path):
    path = loop(tmp_path, t_final=2.0)
    result = run_sweep(SweepSpec(str(path), samples=30, seed=9, alpha=0.2, batch_size=8, band_points=40),
                       trace=range(30))
    stride = -(-201 // 40)
    np.testing.assert_array_equal(result.band_steps, np.arange(0, 201, stride))
    stack = np.stack([result.traces[i][::stride] for i in range(30)], axis=1)
    np.testing.assert_array_equal(result.bands, np.percentile(stack, [5, 50, 95], axis=1))
    path_b = write_bands(result, tmp_path / "bands.mcap")
    log = read_log(path_b)
    np.testing.assert_allclose(log.t, np.arange(0, 201, stride) * 0.01, rtol=0, atol=1e-12)
    assert sorted(log.topics) == sorted(f"/p{q}/{b}" for q in (5, 50, 95) for b in ("r", "plant", "k"))
    for qi, q in enumerate((5, 50, 95)):
        for name, values in columns_of(result, result.bands[qi]).items():
            np.testing.assert_array_equal(log[f"p{q}/{name}"].reshape(len(log.t), -1), values)
    assert log.metadata["run"]["band_samples"] == "30"


def test_the_table_round_trips_exactly(tmp_path):
    path = loop(tmp_path, t_final=1.0)
    result = run_sweep(SweepSpec(str(path), samples=4, seed=3, alpha=0.2, vary=(parse_vary("kp=uniform(10,30)"),)))
    with open(write_table(result, tmp_path / "samples.csv")) as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["sample", "chunk", "seed", "row", "engine", "kp", "plant.m", "plant.k", "plant.b",
                             "z.rise_time", "z.overshoot", "z.settling_time", "z.ss_error", "z.peak_effort",
                             "met_spec", "status", "failures"]
    for got, row in zip(rows, result.rows):
        assert float(got["kp"]) == row["kp"] and float(got["plant.m"]) == row["plant.m"]
        assert float(got["z.ss_error"]) == row["z.ss_error"]
        assert got["z.settling_time"] == ("" if row["z.settling_time"] is None else repr(row["z.settling_time"]))
    pq = pytest.importorskip("pyarrow.parquet")
    table = pq.read_table(write_table(result, tmp_path / "samples.parquet", "parquet")).to_pylist()
    assert table == result.rows


def test_continuous_values_are_one_group_each_run_together_on_numba(tmp_path):
    """Each sample its own group (seed, diagram), all of a chunk in one numba batch; the same numbers one by one."""
    pytest.importorskip("numba")
    path = loop(tmp_path, t_final=1.0)
    spec = dict(samples=5, seed=3, alpha=0.2, vary=(parse_vary("kp=normal(20,2)"),))
    result = run_sweep(SweepSpec(str(path), **spec), trace=range(5))
    assert [row["row"] for row in result.rows] == [0] * 5
    assert len({row["seed"] for row in result.rows}) == 5
    assert {row["engine"] for row in result.rows} == {"numba"}
    # chunks of one sample: one group each, run alone on the python compiled step
    alone = run_sweep(SweepSpec(str(path), **spec, batch_size=1), trace=range(5))
    assert {row["engine"] for row in alone.rows} == {"compiled"}
    for i, (a, b) in enumerate(zip(result.rows, alone.rows)):
        assert a["kp"] == b["kp"]
        if a["seed"] == b["seed"]:  # the same sample: numba in a batch and CPython alone agree bit for bit
            assert a["plant.m"] == b["plant.m"]
            np.testing.assert_array_equal(result.traces[i], alone.traces[i])
    interpreted = run_sweep(SweepSpec(str(path), **spec, engine="interpreted"), trace=range(5))
    assert {row["engine"] for row in interpreted.rows} == {"interpreted"}
    for a, b in zip(result.rows, interpreted.rows):
        assert a["kp"] == b["kp"] and a["plant.m"] == b["plant.m"] and a["seed"] == b["seed"]
        assert a["z.ss_error"] == pytest.approx(b["z.ss_error"], rel=1e-9, abs=1e-12)
    for i in range(5):
        np.testing.assert_allclose(result.traces[i], interpreted.traces[i], rtol=0, atol=1e-12)
    batched = run_sweep(SweepSpec(str(path), samples=5, seed=3, alpha=0.1))
    assert {row["engine"] for row in batched.rows} == {"numba"}


def test_a_non_finite_single_sample_on_the_compiled_step(tmp_path):
    (tmp_path / "nanblock.py").write_text(NAN_BLOCK)
    path = loop(tmp_path, disturbance={"type": "nanblock:NanAfter", "params": {"row": 0, "t_nan": 1.0}})
    result = run_sweep(SweepSpec(str(path), samples=2, seed=1, vary=(parse_vary("kp=uniform(100,200)"),),
                                 allow_user_blocks=True))
    for row in result.rows:
        assert (row["engine"], row["status"]) == ("compiled", "non-finite")
        assert row["failures"] == "non-finite value in 'd.out' at t = 1 s"
    assert result.n_band_samples == 0 and np.isnan(result.bands).all()


# -- the worst sample re-runs alone ----------------------------------------------------------------

def test_rerun_command_reproduces_the_sample_exactly(tmp_path, capsys):
    path = loop(tmp_path)
    spec = SweepSpec(str(path), samples=10, seed=8, alpha=0.3, batch_size=6,
                     vary=(parse_vary("kp=list(10,20)"),), set_items=("amp=2",))
    result = run_sweep(spec, trace=range(10))
    single = run_sweep(SweepSpec(str(path), samples=3, seed=8, alpha=0.3, vary=(parse_vary("kp=uniform(10,20)"),),
                                 batch_size=1), trace=[1])
    assert single.rows[1]["engine"] == "compiled"
    merged = run_sweep(SweepSpec(str(path), samples=3, seed=8, alpha=0.3, vary=(parse_vary("kp=uniform(10,20)"),)),
                       trace=[2])
    assert merged.rows[2]["engine"] == "numba"
    for result, i in ((result, result.worst), (result, 7), (single, 1), (merged, 2)):
        argv = rerun_command(result, i)
        assert argv[:3] == ["runner", "run", str(path)]
        out = tmp_path / f"rerun{i}.mcap"
        assert runner_main([*argv[1:], "-o", str(out), "--quiet"]) == 0
        log = read_log(out)
        for name, values in columns_of(result, result.traces[i]).items():
            np.testing.assert_array_equal(log[name].reshape(len(log.t), -1), values, err_msg=name)
    capsys.readouterr()


def test_noise_of_a_single_sample_reruns_exactly_with_a_block_without_compiled_form(tmp_path, capsys):
    (tmp_path / "passblock.py").write_text(PASS_BLOCK)
    path = loop(tmp_path, disturbance={"type": "Noise", "params": {"std": 5.0}})
    doc = json.loads(path.read_text())
    doc["blocks"]["p"] = {"type": "passblock:Pass"}
    doc["connections"] = [c for c in doc["connections"] if c != ["d.out", "u.in2"]] + [["d.out", "p.in"],
                                                                                        ["p.out", "u.in2"]]
    path.write_text(json.dumps(doc))
    spec = SweepSpec(str(path), samples=2, seed=4, t_final=1.0, vary=(parse_vary("kp=uniform(100,200)"),),
                     allow_user_blocks=True)
    result = run_sweep(spec, trace=[1])
    assert result.rows[1]["engine"] == "compiled"
    argv = rerun_command(result, 1)
    assert argv[-3:] == ["--engine", "compiled", "--allow-user-blocks"]
    out = tmp_path / "rerun.mcap"
    assert runner_main([*argv[1:], "-o", str(out), "--quiet"]) == 0
    log = read_log(out)
    for name, values in columns_of(result, result.traces[1]).items():
        np.testing.assert_array_equal(log[name].reshape(len(log.t), -1), values, err_msg=name)
    assert np.ptp(log["k.out"]) > 1  # the noise really reached the loop
    capsys.readouterr()


# -- bad input ---------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, message", [
    ({"samples": 0}, "--samples must be at least 1, got 0"),
    ({"samples": 5, "batch_size": 0}, "--batch-size must be at least 1, got 0"),
    ({"samples": 5, "band_points": 0}, "--band-points must be at least 1, got 0"),
    ({"samples": 5, "seed": -1}, "--seed must be >= 0, got -1"),
    ({}, "--samples is required (unless a list or grid --vary gives the samples)"),
    ({"samples": 5, "vary": (parse_vary("kpp=list(1,2)"),)},
     "--vary kpp: the diagram has no parameter 'kpp' (did you mean 'kp'?)"),
    ({"samples": 5, "vary": (parse_vary("kp=list(1,2)"), parse_vary("kp=list(3)"))}, "--vary kp is given twice"),
    ({"samples": 5, "vary": (parse_vary("kp=list(1,2)"),), "set_items": ("kp=3",)},
     "--vary kp: kp is also given with --set"),
])
def test_bad_sweeps(tmp_path, kwargs, message):
    with pytest.raises(SweepError) as err:
        prepare(SweepSpec(str(loop(tmp_path)), **kwargs))
    assert str(err.value) == message


def test_alpha_needs_a_block_with_alpha(tmp_path):
    doc = {"name": "g", "Ts": 0.1, "t_final": 1, "blocks": {"c": {"type": "Constant", "params": {"value": 1}}}}
    path = tmp_path / "g.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(SweepError, match=r"^--alpha: no block of .*g\.json has an 'alpha' parameter"):
        prepare(SweepSpec(str(path), samples=2, alpha=0.2))


def test_a_changed_diagram_file_is_refused_on_the_worker(tmp_path):
    path = loop(tmp_path)
    _, tasks, _ = prepare(SweepSpec(str(path), samples=2, alpha=0.1))
    path.write_text(path.read_text().replace('"kp": 200.0', '"kp": 201.0'))
    with pytest.raises(SweepError, match="differs from the one the sweep started with"):
        run_chunk(tasks[0])


# -- FMU plants: batch 1, one instance reused with reset --------------------------------------

@pytest.fixture(scope="module")
def fmu_diagram(tmp_path_factory):
    from runner.fmu.build import build_fmus

    root = tmp_path_factory.mktemp("fmu")
    build_fmus(root / "fmus", ["Satellite"], ["2.0"])
    (root / "diagrams").mkdir()
    path = root / "diagrams" / "satellite_loopshape_fmu.json"
    path.write_text((ROOT / "diagrams" / "satellite_loopshape_fmu.json").read_text())
    return path


def test_fmu_samples_reuse_one_instance_and_match_fresh_runs(fmu_diagram):
    from runner.diagram.load import load
    from runner.engine.plan import compile_plan
    from runner.engine.loops import step_loop
    from runner.analysis.sweep_chunk import _LIVE

    spec = SweepSpec(str(fmu_diagram), samples=4, seed=1, t_final=3.0, batch_size=2,
                     vary=(parse_vary("Js=list(4.5, 5.5)"),))
    _, tasks, _ = prepare(spec)
    try:
        run_chunk(tasks[0])
        (_, first), = _LIVE.values()
        instance = first.blocks["satellite"]._fmu
        run_chunk(tasks[1])
        (_, second), = _LIVE.values()
        assert second.blocks["satellite"]._fmu is instance
    finally:
        release_instances()
    result = run_sweep(spec, trace=range(4))
    assert not result.plant_columns
    assert [row["row"] for row in result.rows] == [0, 0, 0, 0]
    ports = result.band_ports
    for i, row in enumerate(result.rows):
        plan = compile_plan(load(fmu_diagram, overrides={"Js": row["Js"]}, t_final=3.0))
        cols = plan.columns(ports)
        steps = []
        try:
            step_loop(plan, lambda k, t, S: steps.append(S[0, cols].copy()))
        finally:
            plan.finalize()
        np.testing.assert_array_equal(result.traces[i], np.array(steps))


# -- engines ---------------------------------------------------------------------------------

def test_numba_and_numpy_batches_give_the_same_samples(tmp_path):
    """The numba batch (rows side by side) against the interpreted engine's batch dimension."""
    pytest.importorskip("numba")
    path = loop(tmp_path)
    common = dict(samples=12, seed=4, alpha=0.3, batch_size=5, trace=None)
    common.pop("trace")
    numba = run_sweep(SweepSpec(str(path), **common, engine="numba"), trace=[0, 7])
    numpy = run_sweep(SweepSpec(str(path), **common, engine="interpreted"), trace=[0, 7])
    assert {r["engine"] for r in numba.rows} == {"numba"} and {r["engine"] for r in numpy.rows} == {"interpreted"}
    for a, b in zip(numba.rows, numpy.rows):
        assert a["plant.m"] == b["plant.m"] and a["plant.k"] == b["plant.k"]  # the same draws
        assert a["met_spec"] == b["met_spec"]
        for key in ("z.rise_time", "z.overshoot", "z.settling_time", "z.ss_error", "z.peak_effort"):
            if a[key] is None or b[key] is None:  # a sample that never settles (or rises) in the run
                assert a[key] is b[key] is None, key
            else:
                assert a[key] == pytest.approx(b[key], rel=1e-9, abs=1e-12), key
    assert any(r["z.settling_time"] is None for r in numba.rows)  # the None case is compared too
    for i in (0, 7):
        np.testing.assert_allclose(numba.traces[i], numpy.traces[i], rtol=0, atol=1e-12)
    np.testing.assert_allclose(numba.bands, numpy.bands, rtol=0, atol=1e-12)


def test_the_summary_counts_the_samples_that_never_settle(tmp_path):
    """The settling time of a sample still outside the 2 % band at t_final is empty in the
    table, and summary.json counts those samples per response."""
    path = loop(tmp_path)
    result = run_sweep(SweepSpec(str(path), samples=12, seed=4, alpha=0.3, batch_size=12))
    table = write_table(result, tmp_path / "samples.csv")
    with open(table, newline="") as f:
        empty = sum(1 for row in csv.DictReader(f) if row["status"] == "ok" and row["z.settling_time"] == "")
    assert empty > 0  # the draws include springs too soft to settle in the run
    summary = json.loads(write_summary(result, tmp_path / "summary.json", []).read_text())
    assert summary["did_not_settle"] == {"z": empty}


def test_a_numba_batch_marks_only_the_diverging_rows(tmp_path):
    """Rows whose plant goes unstable stop alone; the table says where, like the numpy batch."""
    pytest.importorskip("numba")
    path = loop(tmp_path, t_final=30.0)
    spec = dict(samples=10, seed=1, set_items=("kp=-1e5",), alpha=0.9, batch_size=10)
    numba = run_sweep(SweepSpec(str(path), **spec, engine="numba"))
    numpy = run_sweep(SweepSpec(str(path), **spec, engine="interpreted"))
    statuses = [r["status"] for r in numba.rows]
    assert statuses == [r["status"] for r in numpy.rows]
    assert "non-finite" in statuses
    assert [r["failures"] for r in numba.rows] == [r["failures"] for r in numpy.rows]


def test_engine_numba_refuses_a_diagram_it_cannot_run(tmp_path):
    pytest.importorskip("numba")
    (tmp_path / "passblock.py").write_text(PASS_BLOCK)
    path = loop(tmp_path)
    doc = json.loads(path.read_text())
    doc["blocks"]["p"] = {"type": "passblock:Pass"}
    doc["connections"] = [["d.out", "p.in"] if c == ["d.out", "u.in2"] else c for c in doc["connections"]] + [
        ["p.out", "u.in2"]]
    path.write_text(json.dumps(doc))
    with pytest.raises(SweepError, match=r"^--engine numba: blocks without a compiled form: p$"):
        run_sweep(SweepSpec(str(path), samples=2, alpha=0.1, engine="numba", allow_user_blocks=True))
    with pytest.raises(SweepError, match=r"^--engine must be one of auto, numba, interpreted, got 'fast'$"):
        run_sweep(SweepSpec(str(path), samples=2, engine="fast", allow_user_blocks=True))
