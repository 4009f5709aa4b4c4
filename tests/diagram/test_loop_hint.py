"""An algebraic loop's message names the parameter that removes a block's feedthrough (issue 13)."""

from __future__ import annotations

import json

import pytest

from runner.diagram.load import load
from runner.errors import DiagramError


def loop(tmp_path, plant: dict, controller: dict) -> str:
    doc = {"name": "alg", "Ts": 0.01, "t_final": 1.0,
           "blocks": {"ref": {"type": "Step"}, "e": {"type": "Sum", "params": {"signs": "+-"}},
                      "C": controller, "plant": plant},
           "connections": [["ref.out", "e.in1"], ["e.out", "C.in"], ["C.out", "plant.in"],
                           ["plant.out", "e.in2"]]}
    path = tmp_path / "alg.json"
    path.write_text(json.dumps(doc))
    return str(path)


PI = {"type": "TransferFunction", "params": {"num": [2, 1], "den": [1, 0]}}
SS = {"type": "StateSpace", "params": {"A": [[0, 1], [0, -1]], "B": [[0], [1]], "C": [[1, 0]]}}
TF = {"type": "TransferFunction", "params": {"num": [1], "den": [1, 1, 0]}}
ZOH_HINT = '(break it: \'plant\': give it "method": "zoh" (exact for a held input, no feedthrough when D = 0))'


@pytest.mark.parametrize("plant, message", [
    (SS, "algebraic loop: e.out -> C.in -> C.out -> plant.in -> plant.out -> e.in2 " + ZOH_HINT),
    (TF, "algebraic loop: e.out -> C.in -> C.out -> plant.in -> plant.out -> e.in2 " + ZOH_HINT),
    ({**SS, "params": {**SS["params"], "D": [[0.5]]}},
     "algebraic loop: e.out -> C.in -> C.out -> plant.in -> plant.out -> e.in2 "
     "(break it with a block without direct feedthrough, e.g. UnitDelay)"),
])
def test_tustin_plant_loop_suggests_zoh(tmp_path, plant, message):
    with pytest.raises(DiagramError) as err:
        load(loop(tmp_path, plant, PI))
    assert [p.message for p in err.value.problems] == [message]


@pytest.mark.parametrize("plant", [SS, TF])
def test_the_suggestion_removes_the_loop(tmp_path, plant):
    zoh = {**plant, "params": {**plant["params"], "method": "zoh"}}
    assert load(loop(tmp_path, zoh, PI)).order == ["ref", "plant", "e", "C"]
