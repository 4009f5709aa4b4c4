"""`runner plot` gives each component of a vector signal its own colour and legend label (issue 13)."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.colors import to_rgba

import runner
from runner.viz.plot import _draw, response_panels

VECTOR_LOOP = {
    "name": "vector", "Ts": 0.01, "t_final": 0.5,
    "blocks": {"ref": {"type": "Constant", "params": {"value": [1.0, 2.0, 3.0]}},
               "y": {"type": "Gain", "params": {"K": 0.5}}},
    "connections": [["ref.out", "y.in"]],
    "responses": [{"name": "y", "reference": "ref.out", "output": "y.out", "effort": "y.out", "limit": 2.0}],
}


@pytest.fixture(scope="module")
def panels():
    return response_panels(runner.run(VECTOR_LOOP))


def test_components_have_their_own_colours_and_labels(panels):
    tracking, effort = panels
    assert [line.label for line in tracking.lines] == [f"ref.out[{i}] (reference)" for i in range(3)] + \
        [f"y.out[{i}] (output)" for i in range(3)]
    colours = [line.style["color"] for line in tracking.lines]
    # component i of the reference (dashed) and of the output share a colour; the components differ
    assert colours[:3] == colours[3:] and len(set(colours[:3])) == 3
    assert [line.style.get("linestyle") for line in tracking.lines] == ["--"] * 3 + [None] * 3
    assert len({line.style["color"] for line in effort.lines}) == 3
    np.testing.assert_allclose(effort.lines[2].y, 1.5)


def test_the_figure_draws_distinct_colours_with_a_legend(panels):
    fig = _draw(np.arange(51) * 0.01, panels, "vector", "")
    effort_axis = fig.axes[1]
    assert len({to_rgba(line.get_color()) for line in effort_axis.get_lines()[:3]}) == 3
    assert [t.get_text() for t in effort_axis.get_legend().get_texts()][:3] == [f"y.out[{i}]" for i in range(3)]
