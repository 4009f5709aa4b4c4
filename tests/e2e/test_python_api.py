"""The Python API (runner/__init__.py): runner.run gives what runner.read_log reads from `runner run`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import runner
from runner.errors import DiagramError

FLAGSHIP = Path(__file__).resolve().parents[2] / "diagrams" / "satellite_loopshape.json"


def test_run_reads_back_what_the_cli_writes(tmp_path):
    out = tmp_path / "cli.mcap"
    done = subprocess.run([sys.executable, "-m", "runner.cli", "run", str(FLAGSHIP), "-o", str(out), "--quiet",
                           "--t-final", "20", "--set", "tr_th=0.8", "--set-block", "satellite.Js=4.5"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    expected = runner.read_log(out)
    got = runner.run(FLAGSHIP, set={"tr_th": 0.8}, set_block={"satellite.Js": 4.5}, t_final=20)
    assert type(got) is type(expected)
    np.testing.assert_array_equal(got.t, expected.t)
    assert got.signals.keys() == expected.signals.keys()
    for name in expected.signals:
        np.testing.assert_array_equal(got[name], expected[name])
    assert got.diagram == expected.diagram and got.status == "ok"


def test_run_a_dict_into_a_given_log(tmp_path):
    doc = json.loads(FLAGSHIP.read_text())
    got = runner.run(doc, t_final=1.0, log=tmp_path / "run.mcap")
    assert got.t[-1] == pytest.approx(1.0)
    np.testing.assert_array_equal(runner.read_log(tmp_path / "run.mcap")["satellite.phi"], got["satellite.phi"])


def test_run_reports_a_bad_override():
    with pytest.raises(DiagramError, match=r"satellite_loopshape.json: \$.parameters: --set tr_x: the diagram "
                                           r"has no parameter 'tr_x'"):
        runner.run(FLAGSHIP, set={"tr_x": 1.0})
