"""`runner run` on the flagship imports nothing heavy it does not use (the lazy imports that
keep its start under a second; bench/startup.py measures the time itself)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FLAGSHIP = ROOT / "diagrams" / "satellite_loopshape.json"

#: Modules the flagship's run must not import: python-control and scipy.signal (its
#: transfer functions and discretization are the project's own), plotting, FMI.
NOT_IMPORTED = ("control", "scipy.signal", "matplotlib", "fmpy")


def imported_modules(*args, cwd) -> set[str]:
    """Every module the command imports, from its ``-X importtime`` report."""
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "runner.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    names = set(re.findall(r"^import time:\s+\d+ \|\s+\d+ \| *(\S+)$", proc.stderr, re.M))
    assert "runner.engine" in names  # the report was parsed
    return names


@pytest.mark.parametrize("log", [["--no-log"], ["-o", "out.mcap"]], ids=["no-log", "mcap-log"])
def test_flagship_run_does_not_import_control_scipy_signal_matplotlib_fmpy(tmp_path, log):
    names = imported_modules("run", FLAGSHIP, "--t-final", "0", "--quiet", *log, cwd=tmp_path)
    found = sorted(n for n in names if any(n == m or n.startswith(m + ".") for m in NOT_IMPORTED))
    assert found == []
    assert ("mcap" in names) == (log != ["--no-log"])
