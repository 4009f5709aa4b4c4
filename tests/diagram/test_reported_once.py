"""A diagram parameter that fails to evaluate is one problem, not one more per block using it (issue 13)."""

from __future__ import annotations

import json

import pytest

from runner.diagram.load import load
from runner.errors import DiagramError

FAILED = "$.parameters.k: parameter 'k': cannot evaluate '1/0' (col 1): ZeroDivisionError: division by zero"


@pytest.mark.parametrize("block", [
    {"type": "Gain", "params": {"K": "k"}},
    {"type": "Gain", "params": {"K": "[k, 1]"}},
    {"type": "Function", "params": {"expr": "m*u", "params": {"m": "k"}}},
    {"type": "Function", "params": {"expr": "m*u", "params": {"m": "2*kk"}}},
])
def test_failed_parameter_reported_once(tmp_path, block):
    doc = {"name": "bad", "Ts": 0.01, "t_final": 1.0, "parameters": {"k": "1/0", "kk": "k + 1"},
           "blocks": {"r": {"type": "Step"}, "user": block}, "connections": [["r.out", "user.in"]]}
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(DiagramError) as err:
        load(path)
    assert [str(p) for p in err.value.problems] == [f"{path}: {FAILED}"]
