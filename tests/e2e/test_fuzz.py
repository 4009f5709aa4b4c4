"""Property-based fuzzing of the CLI's input: mutated shipped diagrams and hostile expressions.

Every case must end (a hang guard stops a stuck one) with exit 0, 1 or 2, without a
traceback, an "internal error" or a printed warning, and with every line on stderr one
``error: ...`` problem. The cases are drawn by hypothesis, derandomized so every run
draws the same ones; most run in-process through :func:`runner.cli.main.main`, a few
as real ``runner validate`` processes (what a user's terminal shows).
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import signal
import warnings
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from runner.cli.main import main
from tests.e2e.test_validation import cli

ROOT = Path(__file__).resolve().parents[2]
DIAGRAMS = sorted((ROOT / "diagrams").glob("*.json"))
TEXTS = {p.name: p.read_text(encoding="utf-8") for p in DIAGRAMS}

#: A stuck case fails here instead of hanging the suite: a guard, far above any case's need.
HANG_GUARD_S = 60

FUZZ = settings(derandomize=True, database=None, deadline=None, max_examples=120,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


class Hung(BaseException):
    """Raised by the hang guard; a BaseException, so the CLI's own handlers let it through."""


def _hung(signum, frame):
    raise Hung(f"a case ran past the {HANG_GUARD_S} s hang guard")


def run_cli(argv: list[str]) -> tuple[int, str]:
    """``runner ARGV`` in this process: the exit code and stderr; fails on a warning or a hang."""
    err = io.StringIO()
    previous = signal.signal(signal.SIGALRM, _hung)
    signal.alarm(HANG_GUARD_S)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()), \
                warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            code = main(argv)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    assert not caught, [str(w.message) for w in caught]
    return code, err.getvalue()


def check_outcome(code: int, stderr: str) -> None:
    assert code in (0, 1, 2), (code, stderr)
    assert "Traceback" not in stderr and "internal error" not in stderr and "Warning" not in stderr, stderr
    assert all(line.startswith("error: ") for line in stderr.splitlines()), stderr


# -- hostile expressions ---------------------------------------------------------------

ATOMS = st.sampled_from([
    "1", "0", "-1", "2.5", "1e308", "1e-320", "nan", "inf", "kp", "pi", "10**1000", "9" * 320, "2**1023",
    "ones(100000)", "ones((1000, 100))", "eye(200)", "zeros(3)", "[1, 2, 3]", "[[1, 2], [3, 4]]", "(1,)",
    "[ones(3)]", "tf([1], [1, 1])", "lead(1, 10)", "linspace(0, 1, 100000)", "diag(ones(200))",
])
FUNCTIONS = st.sampled_from([
    "exp", "log", "sqrt", "sin", "inv", "det", "eig", "roots", "poly", "ones", "zeros", "eye", "diag", "linspace",
    "hstack", "vstack", "block", "array", "sum", "prod", "norm", "max", "min", "where", "clip", "tf", "lpf",
    "place", "lqr", "ctrb", "obsv", "margin", "dcgain", "num", "den", "feedback", "rank", "transpose", "nope",
])
OPERATORS = st.sampled_from(["+", "-", "*", "/", "//", "%", "**", "@", "<", "==", " and ", " or "])


def _compound(children):
    return st.one_of(
        st.tuples(children, OPERATORS, children).map(lambda t: f"({t[0]}{t[1]}{t[2]})"),
        st.tuples(FUNCTIONS, st.lists(children, max_size=3)).map(lambda t: f"{t[0]}({', '.join(t[1])})"),
        st.tuples(st.sampled_from(["-", "not ", "+"]), children).map("".join),
        st.tuples(children, st.integers(-3, 3)).map(lambda t: f"{t[0]}[{t[1]}]"),
        st.tuples(children, children, children).map(lambda t: f"({t[0]} if {t[1]} else {t[2]})"),
        st.tuples(st.sampled_from(["[", "("]), children, st.integers(1, 100000))
        .map(lambda t: f"{t[0]}{t[1]}{']' if t[0] == '[' else ',)'}*{t[2]}"),
    )


#: Long runs of one construct: the parser's and the evaluator's depth and length.
REPEATED = st.tuples(st.sampled_from(["-{}1", "({}1{})", "1+{}1", "not {}1", "[{}1{}]", "f({}1{})"]),
                     st.sampled_from([10, 199, 201, 1000, 9999, 100000])).map(lambda t: _repeat(*t))


def _repeat(template: str, n: int) -> str:
    """``template`` with the text before each ``{}`` repeated ``n`` times: ``-{}1`` -> ``---1``."""
    opening, _, rest = template.partition("{}")
    middle, _, closing = rest.partition("{}")
    return opening * n + middle + closing * n


# Two levels of compounds over the atoms (st.recursive's repr grows past what hypothesis likes to print).
EXPRESSIONS = st.one_of(
    ATOMS,
    _compound(st.one_of(ATOMS, _compound(ATOMS))),
    REPEATED,
    st.text(max_size=40),
)


def diagram_file(tmp_path_factory, text: str) -> Path:
    path = tmp_path_factory.mktemp("fuzz") / "diagram.json"
    path.write_text(text, encoding="utf-8")
    return path


BASE = json.loads(TEXTS["satellite_pid.json"])


@FUZZ
@given(expr=EXPRESSIONS, place=st.sampled_from(["parameter", "block", "--set", "--set-block", "Function"]))
def test_hostile_expression(tmp_path_factory, expr, place):
    doc = copy.deepcopy(BASE)
    argv = ["validate"]
    if place == "parameter":
        doc["parameters"]["kp_th"] = expr
    elif place == "block":
        doc["blocks"]["extra"] = {"type": "Constant", "params": {"value": expr}}
    elif place == "Function":
        doc["blocks"]["extra"] = {"type": "Function", "params": {"expr": expr, "n_inputs": 0, "width": 1}}
    else:
        argv += ["--set", f"kp_th={expr}"] if place == "--set" else ["--set-block", f"satellite.Js={expr}"]
    path = diagram_file(tmp_path_factory, json.dumps(doc))
    check_outcome(*run_cli([*argv, str(path)]))


# -- mutated diagrams ------------------------------------------------------------------

JSON_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-10**300, 10**300),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([1e-12, 1e300, -0.0, 1e7, 5e-7]),
    st.text(max_size=20), EXPRESSIONS,
    st.lists(st.integers(-5, 5), max_size=4), st.lists(st.lists(st.floats(-1e3, 1e3), max_size=3), max_size=3),
    st.dictionaries(st.text(max_size=6), st.integers(), max_size=2),
)


def locations(node, path=()):
    """Every (container path, key) in a JSON document, depth first."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, child in items:
        yield path, key
        yield from locations(child, path + (key,))


def at(doc, path):
    for key in path:
        doc = doc[key]
    return doc


@st.composite
def mutated_diagram(draw) -> str:
    """The JSON text of a shipped diagram with one to three keys deleted, retyped, given a
    hostile value, renamed (unicode, a copy of another key) or duplicated in the text."""
    doc = json.loads(TEXTS[draw(st.sampled_from(sorted(TEXTS)))])
    duplicate = None
    for _ in range(draw(st.integers(1, 3))):
        where = list(locations(doc))
        if not where:
            break
        path, key = where[draw(st.integers(0, len(where) - 1))]
        parent = at(doc, path)
        op = draw(st.sampled_from(["delete", "value", "rename", "duplicate", "wrap"]))
        if op == "delete":
            del parent[key]
        elif op == "value":
            parent[key] = draw(JSON_VALUES)
        elif op == "wrap":
            parent[key] = [parent[key]] if draw(st.booleans()) else {"x": parent[key]}
        elif isinstance(parent, dict) and op == "rename":
            new = draw(st.one_of(st.text(max_size=8), st.sampled_from(sorted(parent))))
            parent[new] = parent.pop(key)
        elif isinstance(parent, dict):
            duplicate = key
    text = json.dumps(doc, indent=1)
    if duplicate is not None:
        text = text.replace(f'"{duplicate}": ', f'"{duplicate}": 0, "{duplicate}": ', 1)
    return text


@FUZZ
@given(text=mutated_diagram(), command=st.sampled_from(["validate", "run"]))
def test_mutated_diagram(tmp_path_factory, text, command):
    path = diagram_file(tmp_path_factory, text)
    # A run is kept short, and on the interpreted engine: no compile, no log.
    extra = ["--no-log", "--quiet", "--t-final", "0.05", "--engine", "interpreted"] if command == "run" else []
    check_outcome(*run_cli([command, str(path), *extra]))


@settings(FUZZ, max_examples=6)
@given(text=mutated_diagram(), expr=EXPRESSIONS)
def test_mutated_diagram_as_a_process(tmp_path_factory, text, expr):
    path = diagram_file(tmp_path_factory, text)
    result = cli("validate", path, "--set", f"kp={expr}", cwd=path.parent)
    check_outcome(result.returncode, result.stderr)
