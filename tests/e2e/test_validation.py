"""Malformed diagrams through the `runner` CLI: exit code 2, one exact line per problem, no traceback.

Each case is a small diagram written to ``tmp_path`` and run as a subprocess, so what is
checked is what a user sees on stderr. The positive cases run the worked example and the
user block of docs/diagram-format.md, so the documentation cannot drift from the code.
"""

import copy
import json
import re
import subprocess
import sys
from pathlib import Path

import control
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "diagram-format.md"

# A valid loop: step reference, error sum, gain controller, mass-spring-damper plant.
BASE = {
    "name": "loop",
    "Ts": 0.01,
    "t_final": 0.1,
    "parameters": {"kp": 2.0},
    "blocks": {
        "ref": {"type": "Step"},
        "err": {"type": "Sum", "params": {"signs": "+-"}},
        "C": {"type": "Gain", "params": {"K": "kp"}},
        "plant": {"type": "MassSpringDamper"},
    },
    "connections": [["ref.out", "err.in1"], ["err.out", "C.in"], ["C.out", "plant.F"], ["plant.z", "err.in2"]],
}

LOOP = {
    "name": "alg",
    "Ts": 0.01,
    "t_final": 0.1,
    "blocks": {"ref": {"type": "Step"}, "sum1": {"type": "Sum"}, "C": {"type": "Gain", "params": {"K": 0.5}}},
    "connections": [["ref.out", "sum1.in1"], ["sum1.out", "C.in"], ["C.out", "sum1.in2"]],
}


def variant(*edits, base=BASE) -> str:
    """The JSON text of ``base`` with ``edits`` applied: ``(path, value)`` sets, ``(path,)`` deletes.

    A path is dot-separated; integer parts index lists, ``connections.+`` appends.
    """
    doc = copy.deepcopy(base)
    for edit in edits:
        *parents, last = edit[0].split(".")
        node = doc
        for key in parents:
            node = node[int(key)] if isinstance(node, list) else node.setdefault(key, {})
        if last == "+":
            node.append(edit[1])
            continue
        key = int(last) if isinstance(node, list) else last
        if len(edit) == 1:
            del node[key]
        else:
            node[key] = edit[1]
    return json.dumps(doc, indent=2)


def cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "runner.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=60)


def files_in(folder: Path) -> set[Path]:
    return {p.relative_to(folder) for p in folder.rglob("*")}


def write_diagram(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "diagram.json"
    path.write_text(text, encoding="utf-8")
    return path


# (id, diagram text, extra CLI arguments, expected stderr lines after "error: <file>: "[, marks])
CASES = [
    ("json-syntax", '{\n  "name": "loop",\n  "Ts": 0.01,,\n  "t_final": 1\n}', [],
     ["invalid JSON at line 3:14: Expecting property name enclosed in double quotes"]),
    ("missing-Ts", variant(("Ts",)), [],
     ["$: 'Ts' is missing (required)"]),
    ("unknown-top-level-key", variant(("seeed", 1)), [],
     ["$: unknown key 'seeed' (did you mean 'seed'?)"]),
    ("schema-type", variant(("Ts", "0.01")), [],
     ["$.Ts: '0.01' is not of type 'number'"]),
    ("bad-connection-form", variant(("connections.0", ["ref.out"])), [],
     ['$.connections[0]: ["ref.out"] is not a connection: use ["block.port", "block.port"] or '
      '{"from": "block.port", "to": ["block.port", ...]}']),
    ("unknown-block-type", variant(("blocks.C.type", "Gian")), [],
     ["$.blocks.C.type: block 'C': unknown block type 'Gian' (did you mean 'Gain'?)"]),
    ("unknown-parameter", variant(("blocks.err.params.sings", "+-")), [],
     ["$.blocks.err.params.sings: block 'err' (Sum): unknown parameter 'sings' (did you mean 'signs'?)"]),
    ("missing-parameter", variant(("blocks.C.params",)), [],
     ["$.blocks.C.params: block 'C' (Gain): missing parameter 'K' "
      "(gain: scalar, vector (elementwise) or matrix (y = K u))"]),
    ("null-parameter", variant(("blocks.C.params.K", None)), [],
     ["$.blocks.C.params.K: block 'C' (Gain): parameter 'K': null is not a number"]),
    ("wrong-kind", variant(("blocks.plant.params", {"substeps": 1.5})), [],
     ["$.blocks.plant.params.substeps: block 'plant' (MassSpringDamper): parameter 'substeps': "
      "must be an integer, got 1.5"]),
    ("state-space-B-rows", variant(("blocks.C", {"type": "StateSpace", "params": {
        "A": [[0, 1], [-1, -1]], "B": [[0], [1], [2]], "C": [[1, 0]]}})), [],
     ["$.blocks.C.params.B: block 'C' (StateSpace): parameter 'B' must have 2 rows (A is 2x2), got 3"]),
    ("gain-matrix-vs-width", variant(("blocks.C.params.K", [[1, 2], [3, 4]])), [],
     ["$.connections[1]: block 'C' (Gain): input 'in' has width 1 but K of shape 2x2 needs width 2"]),
    ("width-mismatch", variant(("connections.2", ["plant.state", "plant.F"]), ("connections.3", ["C.out", "err.in2"])),
     [], ["$.connections[2]: width mismatch: 'plant.state' (width 2) drives 'plant.F' (width 1)"]),
    ("unconnected-input", variant(("connections.3",)), [],
     ["$.connections: input 'err.in2' is not connected"]),
    ("driven-twice", variant(("connections.+", ["ref.out", "err.in2"])), [],
     ["$.connections[4]: input 'err.in2' is driven twice: by 'plant.z' ($.connections[3]) and by 'ref.out'"]),
    ("no-such-port", variant(("connections.3", ["plant.zz", "err.in2"])), [],
     ["$.connections[3]: 'plant.zz': block 'plant' (MassSpringDamper) has no output port 'zz' (did you mean 'z'?)"]),
    ("no-such-block", variant(("connections.3", ["plnt.z", "err.in2"])), [],
     ["$.connections[3]: 'plnt.z': no block 'plnt' (did you mean 'plant'?)"]),
    ("ambiguous-block-reference", variant(("connections.3", ["plant", "err.in2"])), [],
     ["$.connections[3]: 'plant': block 'plant' has 2 outputs (z, state); name one as 'plant.<port>'"]),
    # The wire names no input of err, so err.in2 is really left unconnected.
    ("output-used-as-input", variant(("connections.3", ["plant.z", "err.out"])), [],
     ["$.connections[3]: 'err.out': 'out' is an output of block 'err', expected an input",
      "$.connections: input 'err.in2' is not connected"]),
    ("input-used-as-output", variant(("connections.3", ["err.in1", "err.in2"])), [],
     ["$.connections[3]: 'err.in1': 'in1' is an input of block 'err', expected an output"]),
    ("sample-time-not-multiple", variant(("blocks.C.sample_time", 0.015)), [],
     ["$.blocks.C.sample_time: block 'C': sample_time 0.015 s is not an integer multiple of Ts = 0.01 s"]),
    ("algebraic-loop", variant(base=LOOP), [],
     ["$.connections: algebraic loop: sum1.out -> C.in -> C.out -> sum1.in2 "
      "(break it with a block without direct feedthrough, e.g. UnitDelay)"]),
    ("log-unknown-port", variant(("log", ["plant.q"])), [],
     ["$.log[0]: 'plant.q': block 'plant' (MassSpringDamper) has no output port 'q' (its outputs: z, state)"]),
    ("response-unknown-port", variant(("responses", [{"reference": "ref", "output": "plant.zz"}])), [],
     ["$.responses[0].output: 'plant.zz': block 'plant' (MassSpringDamper) has no output port 'zz' "
      "(did you mean 'z'?)"]),
    # A bad diagram parameter is reported once, not again by the block parameter using it.
    ("parameter-unknown-name", variant(("parameters.kp", "kpp*2")), [],
     ["$.parameters.kp: parameter 'kp': unknown name 'kpp' (did you mean 'kp'?)"]),
    ("block-parameter-unknown-name", variant(("blocks.C.params.K", "kpp*2")), [],
     ["$.blocks.C.params.K: block 'C' (Gain): parameter 'K': unknown name 'kpp' (did you mean 'kp'?)"]),
    ("parameter-cycle", variant(("parameters.a", "b + 1"), ("parameters.b", "c*2"), ("parameters.c", "a")), [],
     ["$.parameters.a: parameter cycle: a -> b -> c -> a"]),
    ("parameter-evaluation-error", variant(("parameters.kp", "1/0")), [],
     ["$.parameters.kp: parameter 'kp': cannot evaluate '1/0' (col 1): ZeroDivisionError: division by zero"]),
    ("parameter-not-numeric", variant(("parameters.kp", "lpf(2)")), [],
     ["$.blocks.C.params.K: block 'C' (Gain): parameter 'K': must be numeric, got a TransferFunction"]),
    ("two-independent-bad-parameters",
     variant(("parameters.a", "sqr(2)"), ("parameters.b", "a*2"), ("parameters.c", "undefined_x + 1"),
             ("parameters.kp", "b")), [],
     ["$.parameters.a: parameter 'a': function 'sqr' is not allowed (did you mean 'sqrt' or 'lqr'?)",
      "$.parameters.c: parameter 'c': unknown name 'undefined_x'"]),
    ("evaluator-import", variant(("parameters.kp", "__import__('os')")), [],
     ["$.parameters.kp: parameter 'kp': function '__import__' is not allowed"]),
    ("evaluator-import-attribute", variant(("parameters.kp", "__import__('os').system('echo hi')")), [],
     ["$.parameters.kp: parameter 'kp': attribute access is not allowed: '__import__('os').system' (col 1)"]),
    ("evaluator-attribute", variant(("parameters.kp", "pi.real")), [],
     ["$.parameters.kp: parameter 'kp': attribute access is not allowed: 'pi.real' (col 1)"]),
    ("evaluator-lambda", variant(("parameters.kp", "(lambda: 1)()")), [],
     ["$.parameters.kp: parameter 'kp': only named functions can be called: '(lambda: 1)()' (col 1)"]),
    ("evaluator-import-in-block-parameter", variant(("blocks.C.params.K", "__import__('os')")), [],
     ["$.blocks.C.params.K: block 'C' (Gain): parameter 'K': function '__import__' is not allowed"]),
    ("evaluator-attribute-in-block-parameter", variant(("blocks.C.params.K", "(1).real")), [],
     ["$.blocks.C.params.K: block 'C' (Gain): parameter 'K': attribute access is not allowed: '(1).real' (col 1)"]),
    ("set-unknown-parameter", variant(), ["--set", "kpp=3"],
     ["$.parameters: --set kpp: the diagram has no parameter 'kpp' (did you mean 'kp'?)"]),
    ("set-bad-expression", variant(), ["--set", "kp=foo("],
     ["$.parameters.kp: --set kp: parameter 'kp': syntax error: '(' was never closed (col 4)"]),
    ("user-block-not-allowed", variant(("blocks.C", {"type": "refused_blocks:Gain2"})), [],
     ["$.blocks.C.type: block 'C': block type 'refused_blocks:Gain2' is user code; "
      "run with --allow-user-blocks to load it"]),
    ("several-problems",
     variant(("parameters.kd", "kpp/2"), ("blocks.err.params.sings", "+-"), ("blocks.C.type", "Gian"),
             ("blocks.lim", {"type": "Saturation", "params": {"upper": 2}, "sample_time": 0.025}),
             ("connections.3", ["plant.zz", "err.in2"])), [],
     ["$.parameters.kd: parameter 'kd': unknown name 'kpp' (did you mean 'kp'?)",
      "$.blocks.err.params.sings: block 'err' (Sum): unknown parameter 'sings' (did you mean 'signs'?)",
      "$.blocks.C.type: block 'C': unknown block type 'Gian' (did you mean 'Gain'?)",
      "$.blocks.lim.sample_time: block 'lim': sample_time 0.025 s is not an integer multiple of Ts = 0.01 s",
      "$.connections[3]: 'plant.zz': block 'plant' (MassSpringDamper) has no output port 'zz' (did you mean 'z'?)"]),
]

# Cases also run through `runner run`: none may leave a log behind.
RUN_CASES = {"unknown-block-type", "algebraic-loop", "set-unknown-parameter", "several-problems",
             "user-block-not-allowed"}

REFUSED_MODULE = """\
from pathlib import Path
Path(__file__).with_name("imported.txt").write_text("user code ran")
from blocks.math import Gain as Gain2
"""


def _params(cases, commands):
    return [pytest.param(text, args, expected, command, id=f"{command}:{case_id}", marks=marks)
            for case_id, text, args, expected, *marks in cases for command in commands
            if command == "validate" or case_id in RUN_CASES]


@pytest.mark.parametrize("text, args, expected, command", _params(CASES, ("validate", "run")))
def test_malformed_diagram(tmp_path, text, args, expected, command):
    path = write_diagram(tmp_path, text)
    (tmp_path / "refused_blocks.py").write_text(REFUSED_MODULE)
    before = files_in(tmp_path)
    out = ["-o", tmp_path / "out.mcap"] if command == "run" else []
    proc = cli(command, path, *args, *out, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr.splitlines() == [f"error: {path}: {line}" for line in expected]
    assert proc.stdout == ""
    # Nothing written: no log, no .part file, no runs/ folder, no user code imported.
    assert files_in(tmp_path) == before


def test_set_malformed_override(tmp_path):
    path = write_diagram(tmp_path, variant())
    proc = cli("validate", path, "--set", "kp", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == ["error: --set: expected NAME=VALUE, got 'kp'"]


def test_missing_file(tmp_path):
    proc = cli("validate", tmp_path / "nope.json", cwd=tmp_path)
    assert proc.returncode == 2
    missing = tmp_path / "nope.json"
    assert proc.stderr.splitlines() == [f"error: {missing}: cannot read diagram: No such file or directory"]


@pytest.mark.parametrize("value, kp", [("3", 3.0), ("2*pi", 2 * np.pi), ('"2*pi"', 2 * np.pi), ("[4]", 4.0)])
def test_set_overrides_json_or_expression(tmp_path, value, kp):
    """``--set`` takes a JSON value or an expression; the gain in the log is the new value."""
    path = write_diagram(tmp_path, variant(("blocks.ref.params", {"amplitude": 1.0}), ("blocks.plant",),
                                           ("connections", [["ref", "C"]]), ("blocks.err",)))
    proc = cli("run", path, "--set", f"kp={value}", "-o", tmp_path / "o.mcap", "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    from runner import read_log

    np.testing.assert_allclose(read_log(tmp_path / "o.mcap")["C.out"], kp, rtol=1e-15)


# -- positive cases: the documentation's examples ---------------------------------------------


def doc_block(marker: str) -> str:
    """The fenced code block following ``<!-- marker -->`` in docs/diagram-format.md."""
    match = re.search(rf"<!-- {re.escape(marker)} -->\n```\w*\n(.*?)\n```", DOC.read_text(encoding="utf-8"), re.S)
    assert match, f"no block marked {marker!r} in {DOC}"
    return match.group(1) + "\n"


def test_doc_example_is_the_shipped_diagram():
    assert json.loads(doc_block("example: diagrams/example_mass_pd.json")) == \
        json.loads((ROOT / "diagrams" / "example_mass_pd.json").read_text(encoding="utf-8"))


def test_doc_example_runs_as_designed(tmp_path):
    """The worked example against the continuous closed loop of the same design (python-control)."""
    diagram = ROOT / "diagrams" / "example_mass_pd.json"
    proc = cli("validate", diagram, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0] == f"{diagram}: valid (9 blocks, 10 output ports, 2000 steps of 0.01 s)"
    proc = cli("run", diagram, "-o", tmp_path / "ex.mcap", "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    from runner import read_log

    log = read_log(tmp_path / "ex.mcap")
    m, k, b, sigma, z_r, F_max = 5.0, 3.0, 0.5, 0.05, 0.5, 2.0
    wn = 2.2 / 2.5
    kp, kd = m * wn**2 - k, 2 * 0.707 * wn * m - b
    s = control.tf("s")
    plant = 1 / (m * s**2 + b * s + k)
    # F = (kp + k) r - (kp + kd s/(sigma s + 1)) z
    loop = control.feedback(plant * (kp + k), (kp + kd * s / (sigma * s + 1)) / (kp + k))
    r = np.where(log.t >= 1.0, z_r, 0.0)
    _, z = control.forced_response(loop, log.t, r)
    assert np.max(np.abs(log["F.out"])) < F_max  # never saturates, so the linear loop applies
    # Difference: the controller is sampled (Ts = 0.01 s) and its derivative Tustin-discretized.
    np.testing.assert_allclose(log["plant.z"], z, atol=2e-3)
    assert abs(log["plant.z"][-1] - z_r) < 1e-6


def test_user_block_from_doc_loads_with_flag_and_runs(tmp_path):
    (tmp_path / "my_blocks.py").write_text(doc_block("user-block-example: my_blocks.py"), encoding="utf-8")
    tau, Ts, amplitude = 0.5, 0.1, 2.0
    path = write_diagram(tmp_path, json.dumps({
        "name": "smooth", "Ts": Ts, "t_final": 1.0, "parameters": {"tau": tau},
        "blocks": {"u": {"type": "Step", "params": {"amplitude": amplitude}},
                   "f": {"type": "my_blocks:Smoother", "params": {"tau": "tau"}}},
        "connections": [["u", "f"]]}))
    refused = cli("run", path, "-o", tmp_path / "o.mcap", cwd=tmp_path)
    assert refused.returncode == 2
    assert refused.stderr.splitlines() == [
        f"error: {path}: $.blocks.f.type: block 'f': block type 'my_blocks:Smoother' is user code; "
        "run with --allow-user-blocks to load it"]
    proc = cli("run", path, "-o", tmp_path / "o.mcap", "--quiet", "--allow-user-blocks", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    from runner import read_log

    log = read_log(tmp_path / "o.mcap")
    # y[k] = x[k] of x[k+1] = a x[k] + (1 - a) u: the step response sampled exactly.
    np.testing.assert_allclose(log["f.out"], amplitude * (1 - np.exp(-log.t / tau)), rtol=1e-12, atol=1e-15)


def test_user_block_parameter_error_names_the_block(tmp_path):
    (tmp_path / "my_blocks.py").write_text(doc_block("user-block-example: my_blocks.py"), encoding="utf-8")
    path = write_diagram(tmp_path, json.dumps({
        "name": "smooth", "Ts": 0.1, "t_final": 1.0,
        "blocks": {"u": {"type": "Step"}, "f": {"type": "my_blocks:Smoother", "params": {"tau": -1}}},
        "connections": [["u", "f"]]}))
    proc = cli("validate", path, "--allow-user-blocks", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"error: {path}: $.blocks.f.params.tau: block 'f' (my_blocks:Smoother): parameter 'tau' must be > 0, got -1"]


def test_user_block_missing_class_is_named(tmp_path):
    (tmp_path / "my_blocks.py").write_text(doc_block("user-block-example: my_blocks.py"), encoding="utf-8")
    path = write_diagram(tmp_path, variant(("blocks.C", {"type": "my_blocks:Smoothr"})))
    proc = cli("validate", path, "--allow-user-blocks", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"error: {path}: $.blocks.C.type: block 'C': module 'my_blocks' has no class 'Smoothr' "
        "(did you mean 'Smoother'?)"]
