"""`runner validate` and `runner run` name the native code a diagram loads, with its SHA-256."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import zipfile
from pathlib import Path

from tests.fmu_fixtures import events_fmu  # noqa: F401 (a fixture)

ROOT = Path(__file__).resolve().parents[2]


def test_validate_and_run_list_the_binaries_with_their_sha256(tmp_path, events_fmu):  # noqa: F811
    fmu = tmp_path / "ev.fmu"
    fmu.write_bytes(events_fmu.read_bytes())
    diagram = tmp_path / "d.json"
    diagram.write_text(json.dumps({
        "name": "native", "Ts": 0.01, "t_final": 0.05,
        "blocks": {"u": {"type": "Step"}, "z": {"type": "Constant", "params": {"value": 0.0}},
                   "plant": {"type": "FMU", "params": {"path": "ev.fmu"}}},
        "connections": [["u.out", "plant.u"], ["z.out", "plant.k"], ["z.out", "plant.stop"]]}))
    with zipfile.ZipFile(fmu) as zf:
        sha = hashlib.sha256(zf.read("binaries/linux64/Events.so")).hexdigest()
    line = f"block 'plant' loads native code binaries/linux64/Events.so from {fmu} (sha256 {sha})"
    for command in (["validate"], ["run", "--no-log"]):
        res = subprocess.run([sys.executable, "-m", "runner.cli", *command, str(diagram)], capture_output=True,
                             text=True, cwd=ROOT, timeout=120)
        assert res.returncode == 0, res.stderr
        assert line in res.stdout.splitlines()
