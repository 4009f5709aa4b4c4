"""Hostile input through the `runner` CLI: every bound of the README's contract refuses with exit 2 and one line.

Each case is the shape of input that hung the evaluator, exhausted memory or printed a
traceback or a warning before the bound existed; the expected line is exact. The CLI
runs as a subprocess, so what is checked is what a user sees on stderr.
"""

import json
import subprocess
import sys
import os

import pytest

from tests.e2e.test_validation import BASE, cli, variant, write_diagram


def one_error(result, path, message: str) -> None:
    assert (result.returncode, result.stderr) == (2, f"error: {path}: {message}\n")


def compact(*edits) -> str:
    """:func:`variant` without indentation: a million-element literal stays under the diagram size limit."""
    return json.dumps(json.loads(variant(*edits)), separators=(",", ":"))


#: (id, --set kp=VALUE, the line after "$.parameters.kp: --set kp: parameter 'kp': ")
EXPRESSIONS = [
    ("int-power-tower", "((10**1000)**1000)**1000",
     "cannot evaluate '10**1000' (col 3): the integer power has more than 1024 bits (the limit)"),
    ("int-product-chain", "(2**1000)*(2**1000)",
     "cannot evaluate '(2**1000)*(2**1000)' (col 1): an integer of 2001 bits is over the limit of 1024 bits"),
    ("int-json", "9" * 400, "an integer of 1329 bits is over the limit of 1024 bits"),
    ("int-literal", "1+" + "9" * 400, "integer literal of 1329 bits is over the limit of 1024 bits (col 3)"),
    ("huge-ones", "sum(ones(3*10**8))",
     "cannot evaluate 'ones(3*10**8)' (col 5): an array of 300000000 elements is over the limit of 100000 per value"),
    ("roots-of-5000", "roots(ones(5000))",
     "cannot evaluate 'roots(ones(5000))' (col 1): a matrix or polynomial of shape (5000,) is over the limit of "
     "200 rows, columns or coefficients"),
    ("outer-product", "sum(ones((1000, 1))*ones((1, 1000)))",
     "cannot evaluate 'ones((1000, 1))*ones((1, 1000))' (col 5): an array of 1000000 elements is over the limit "
     "of 100000 per value"),
    ("list-repetition", "hstack([ones(1000)]*1000)",
     "cannot evaluate '[ones(1000)]*1000' (col 8): an array of 1000000 elements is over the limit of 100000 "
     "per value"),
    ("unary-run", "-" * 10000 + "1", "expression of 10001 characters is over the limit of 10000"),
    ("unary-deep", "-" * 5000 + "1", "expression is nested too deeply (the limit is 200 levels)"),
    ("not-deep", "not " * 250 + "1", "expression is nested too deeply (the limit is 200 levels) (col 801)"),
    ("overflow", "exp(1000)", "cannot evaluate 'exp(1000)' (col 1): FloatingPointError: overflow encountered in exp"),
    ("invalid", "sqrt(-1)", "cannot evaluate 'sqrt(-1)' (col 1): FloatingPointError: invalid value encountered in sqrt"),
]


@pytest.mark.parametrize("value, message", [c[1:] for c in EXPRESSIONS], ids=[c[0] for c in EXPRESSIONS])
def test_hostile_expression_is_refused(tmp_path, value, message):
    path = write_diagram(tmp_path, variant())
    one_error(cli("validate", path, "--set", f"kp={value}", cwd=tmp_path), path,
              f"$.parameters.kp: --set kp: parameter 'kp': {message}")


def test_long_sum_in_the_file_is_refused_by_length(tmp_path):
    path = write_diagram(tmp_path, variant(("parameters.big", "+".join(["1"] * 100000))))
    one_error(cli("validate", path, cwd=tmp_path), path,
              "$.parameters.big: parameter 'big': expression of 199999 characters is over the limit of 10000")


@pytest.mark.parametrize("where", ["parameters.big", "blocks.C.params.K"])
def test_million_element_literal_is_refused(tmp_path, where):
    path = write_diagram(tmp_path, compact((where, [0] * 1_000_000)))
    expected = {"parameters.big": "$.parameters.big: parameter 'big'",
                "blocks.C.params.K": "$.blocks.C.params.K: block 'C' (Gain): parameter 'K'"}[where]
    one_error(cli("validate", path, cwd=tmp_path), path,
              f"{expected}: a value of more than 100000 elements is over the limit per value")


def test_design_helper_size_is_refused_in_a_block_parameter(tmp_path):
    path = write_diagram(tmp_path, variant(("blocks.C.params.K", "det(eye(201))")))
    one_error(cli("validate", path, cwd=tmp_path), path,
              "$.blocks.C.params.K: block 'C' (Gain): parameter 'K': cannot evaluate 'det(eye(201))' (col 1): "
              "a matrix or polynomial of shape (201, 201) is over the limit of 200 rows, columns or coefficients")


def test_too_many_chained_parameters_are_refused(tmp_path):
    chain = {"p0": 1.0, **{f"p{i}": f"p{i - 1} + 1" for i in range(1, 20000)}}
    path = write_diagram(tmp_path, variant(("parameters", {**chain, "kp": "p19999"})))
    one_error(cli("validate", path, cwd=tmp_path), path,
              "$.parameters: 20001 parameters are over the limit of 1000 per diagram")


@pytest.mark.parametrize("text, message", [
    ("[" * 100000 + "]" * 100000, "invalid JSON at line 1:65: nested deeper than 64 levels"),
    ('{"a": ' * 100000 + "1" + "}" * 100000, "invalid JSON at line 1:385: nested deeper than 64 levels"),
    ('{"name": "[[[[", ' + '"x": ' + "[" * 63 + "]" * 63 + "}", None),  # brackets in a string do not count
    (variant().replace('"ref": {', '"C": {"type": "Step"}, "ref": {'),
     "invalid JSON: key 'C' appears twice in one object (only one can count)"),
    (variant().replace('"kp": 2.0', '"kp": 2.0, "kp": 3.0'),
     "invalid JSON: key 'kp' appears twice in one object (only one can count)"),
    (variant().replace('"kp": 2.0', '"kp": ' + "9" * 5000),
     "invalid JSON: Exceeds the limit (4300 digits) for integer string conversion: value has 5000 digits"),
], ids=["arrays-100k-deep", "objects-100k-deep", "brackets-in-strings", "duplicate-block", "duplicate-parameter",
        "5000-digit-integer"])
def test_json_text_limits(tmp_path, text, message):
    path = write_diagram(tmp_path, text)
    result = cli("validate", path, cwd=tmp_path)
    if message is None:  # nesting 68 deep counting the string's brackets, 64 without: past the depth check
        assert result.returncode == 2 and "nested deeper" not in result.stderr and "Traceback" not in result.stderr
    else:
        one_error(result, path, message)


@pytest.mark.parametrize("Ts, message", [
    ("NaN", "Ts must be a finite number >= 1e-06 s, got nan"),
    ("Infinity", "Ts must be a finite number >= 1e-06 s, got inf"),
    ("1e400", "Ts must be a finite number >= 1e-06 s, got inf"),
    ("1e-12", "Ts must be a finite number >= 1e-06 s, got 1e-12"),
    ("9.99e-7", "Ts must be a finite number >= 1e-06 s, got 9.99e-07"),
    ("-Infinity", "-inf is less than or equal to the minimum of 0"),  # the schema's bound
])
def test_sample_period_is_bounded(tmp_path, Ts, message):
    path = write_diagram(tmp_path, variant().replace('"Ts": 0.01', f'"Ts": {Ts}'))
    one_error(cli("validate", path, cwd=tmp_path), path, f"$.Ts: {message}")


def test_smallest_sample_period_is_accepted(tmp_path):
    path = write_diagram(tmp_path, variant(("Ts", 1e-6), ("t_final", 1e-4)))
    result = cli("validate", path, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "100 steps of 1e-06 s" in result.stdout


@pytest.mark.parametrize("edits, args, message", [
    ((("t_final", 1e8),), ["validate"], "$.t_final: t_final = 1e+08 s is 1e+10 steps of Ts = 0.01 s, over the limit of 1e+09 steps"),
    ((), ["run", "--no-log", "--t-final", "1.00000001e7"],
     "$.t_final: t_final = 1e+07 s is 1e+09 steps of Ts = 0.01 s, over the limit of 1e+09 steps"),
    ((("blocks.C.sample_time", 1e300),), ["validate"],
     "$.blocks.C.sample_time: block 'C': sample_time must be a finite number of at most 1e+09 periods Ts, got 1e+300"),
], ids=["t_final", "--t-final", "sample_time"])
def test_step_limit(tmp_path, edits, args, message):
    path = write_diagram(tmp_path, variant(*edits))
    one_error(cli(args[0], path, *args[1:], cwd=tmp_path), path, message)


def test_step_limit_itself_is_accepted(tmp_path):
    path = write_diagram(tmp_path, variant(("t_final", 1e7)))
    result = cli("validate", path, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "1000000000 steps of 0.01 s" in result.stdout


@pytest.mark.parametrize("name", ["x\n", "a/b", "..\\x", "x\ty", ""])
def test_unsafe_name_is_refused(tmp_path, name):
    path = write_diagram(tmp_path, variant(("name", name)))
    one_error(cli("validate", path, cwd=tmp_path), path,
              f"$.name: name {name!r} is not a safe file name (the log is runs/<name>.mcap): use letters, digits, "
              "'_', '.' and '-'")


def test_block_id_with_a_newline_is_refused(tmp_path):
    path = write_diagram(tmp_path, variant().replace('"ref": {', '"ref\\n": {'))
    one_error(cli("validate", path, cwd=tmp_path), path,
              "$.blocks: 'ref\\n' does not match '^[A-Za-z_][A-Za-z0-9_]*$'")


# -- files ---------------------------------------------------------------------------


def table_diagram(tmp_path, table_path: str):
    """A diagram in tmp_path/d whose reference is a Table reading ``table_path``."""
    folder = tmp_path / "d"
    folder.mkdir(exist_ok=True)
    return write_diagram(folder, variant(("blocks.ref", {"type": "Table", "params": {"path": table_path}})))


def table_error(path, message: str) -> str:
    return f"$.blocks.ref.params.path: block 'ref' (Table): {message}"


def _fifo(folder):
    os.mkfifo(folder / "fifo")
    return "fifo"


def _binary(folder):
    (folder / "table.csv").write_bytes(bytes(range(256)))
    return "table.csv"


def _sparse(folder):
    with open(folder / "table.csv", "wb") as f:
        f.truncate(16 * 2**20 + 1)
    return "table.csv"


def _secret_row(folder):
    (folder / "table.csv").write_text("0,1\n1,password=" + "x" * 100 + "\n")
    return "table.csv"


def _folder(folder):
    (folder / "sub").mkdir()
    return "sub"


TABLE_FILES = [
    ("fifo", _fifo, lambda d: f"cannot read table file '{d}/fifo': a FIFO, not a regular file"),
    ("directory", _folder, lambda d: f"cannot read table file '{d}/sub': a directory, not a regular file"),
    ("binary", _binary, lambda d: f"table file '{d}/table.csv' is not UTF-8 text (invalid start byte at byte 128)"),
    ("over-16-MiB", _sparse,
     lambda d: f"cannot read table file '{d}/table.csv': larger than the limit of 16777216 bytes"),
    ("excerpt-only", _secret_row,
     lambda d: f"table file '{d}/table.csv', data row 2: expected 2 numbers, got '1,password=xxxxxxxxxxxxxxxxxxxxxxxxxx'..."),
]


@pytest.mark.parametrize("make, message", [c[1:] for c in TABLE_FILES], ids=[c[0] for c in TABLE_FILES])
def test_table_file_is_refused(tmp_path, make, message):
    folder = tmp_path / "d"
    folder.mkdir()
    path = table_diagram(tmp_path, make(folder))
    one_error(cli("validate", path, cwd=tmp_path), path, table_error(path, message(folder)))


@pytest.mark.parametrize("target", ["/dev/zero", "../outside.csv", "/etc/passwd", "link.csv"])
def test_table_outside_the_diagram_folder_needs_the_flag(tmp_path, target):
    (tmp_path / "outside.csv").write_text("0,1\n1,2\n")
    path = table_diagram(tmp_path, target)
    (tmp_path / "d" / "link.csv").symlink_to(tmp_path / "outside.csv")
    folder = str((tmp_path / "d").resolve())
    one_error(cli("validate", path, cwd=tmp_path), path,
              table_error(path, f"parameter 'path': data file {target!r} is outside the diagram's folder {folder!r} "
                                "(pass --allow-outside-data to read it)"))


def test_flag_reads_outside_data_and_still_refuses_devices(tmp_path):
    (tmp_path / "outside.csv").write_text("0,1\n1,2\n")
    result = cli("validate", table_diagram(tmp_path, "../outside.csv"), "--allow-outside-data", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    path = table_diagram(tmp_path, "/dev/zero")
    one_error(cli("validate", path, "--allow-outside-data", cwd=tmp_path), path,
              table_error(path, "cannot read table file '/dev/zero': a character device, not a regular file"))


def test_table_in_a_subfolder_is_inside(tmp_path):
    (tmp_path / "d" / "data").mkdir(parents=True)
    (tmp_path / "d" / "data" / "t.csv").write_text("time,value\n0,1\n1,2\n")
    result = cli("validate", table_diagram(tmp_path, "data/t.csv"), cwd=tmp_path)
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("target, message", [
    ("/dev/zero", "cannot read diagram: a character device, not a regular file"),
    ("fifo", "cannot read diagram: a FIFO, not a regular file"),
    ("big.json", f"cannot read diagram: larger than the limit of {8 * 2**20} bytes"),
])
def test_diagram_file_is_refused(tmp_path, target, message):
    if target == "fifo":
        os.mkfifo(tmp_path / target)
    if target == "big.json":
        (tmp_path / target).write_text(json.dumps({**BASE, "description": "x" * 8 * 2**20}))
    one_error(cli("validate", target, cwd=tmp_path), target, message)


def test_run_time_overflow_is_one_line_without_numpy_warnings(tmp_path):
    path = write_diagram(tmp_path, variant(("blocks.C", {"type": "Function", "params": {"expr": "sqrt(-u) + exp(1000*u)"}})))
    for engine in ("interpreted", "compiled"):
        result = cli("run", path, "--no-log", "--engine", engine, cwd=tmp_path)
        assert (result.returncode, result.stderr) == (1, "error: non-finite value in 'C.out' (Function) at t = 0 s "
                                                         "(step 0)\n"), engine



def test_a_warning_is_one_line(tmp_path):
    """A library's warning (here scipy-style badly conditioned coefficients) prints as one
    ``warning:`` line, not Python's file, line and source."""
    path = tmp_path / "w.json"
    path.write_text(json.dumps({
        "name": "w", "Ts": 0.01, "t_final": 0.1,
        "blocks": {"r": {"type": "Step"},
                   "g": {"type": "TransferFunction", "params": {"num": [1e-20, 1.0], "den": [1.0, 1.0]}}},
        "connections": [["r.out", "g.in"]]}))
    res = subprocess.run([sys.executable, "-m", "runner.cli", "run", str(path), "--no-log", "--quiet"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0
    assert res.stderr.splitlines() == [
        "warning: block 'g' (TransferFunction): Badly conditioned filter coefficients (numerator): the results "
        "may be meaningless"]


def test_a_sweep_takes_the_outside_data_flag_too(tmp_path):
    """`runner sweep` loads the diagram in every chunk: without the flag it refuses the
    outside table as `run` does, with it the sweep runs and its rerun command keeps it."""
    (tmp_path / "outside.csv").write_text("0,1\n1,2\n")
    path = table_diagram(tmp_path, "../outside.csv")
    refused = cli("sweep", path, "-o", tmp_path / "s1", "--samples", "2", "--alpha", "0.1", cwd=tmp_path)
    assert refused.returncode == 2 and "pass --allow-outside-data" in refused.stderr
    ran = cli("sweep", path, "-o", tmp_path / "s2", "--samples", "2", "--alpha", "0.1", "--allow-outside-data",
              cwd=tmp_path)
    assert ran.returncode in (0, 1), ran.stderr  # 1: a sample misses its spec, not a refusal
    assert "Traceback" not in ran.stderr and "outside the diagram's folder" not in ran.stderr
    summary = json.loads((tmp_path / "s2" / "summary.json").read_text())
    assert "--allow-outside-data" in json.dumps(summary)
