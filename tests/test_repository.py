"""What a clone holds: no path of the machine it was written on, nothing a fresh clone lacks."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def tracked_text_files() -> dict[str, str]:
    names = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    files = {}
    for name in filter(None, names.decode().split("\0")):
        path = ROOT / name
        if not path.is_file():  # deleted in the work tree, not yet committed
            continue
        data = path.read_bytes()
        if b"\0" not in data:
            files[name] = data.decode("utf-8", errors="replace")
    return files


def machine_paths() -> list[str]:
    """Absolute paths of this checkout and this user: a file naming one works only here."""
    paths = {str(ROOT), str(ROOT.parent) + "/", str(Path.home()) + "/"}
    return sorted(p for p in paths if len(p) > 2)


def test_no_tracked_file_names_a_path_of_this_machine():
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    found = [f"{name}: {p}" for name, text in tracked_text_files().items() for p in machine_paths() if p in text]
    assert found == []
