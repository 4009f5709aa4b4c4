"""Property-based fuzzing of FMU archives: a real FMU's zip, mutated.

Entries dropped, renamed to hostile paths (``../``, absolute, ``binaries/../..``) or turned
into symlinks; the model description truncated, filled with junk or given bad attribute
values; the archive's bytes flipped. ``runner fmu info`` (in-process: it reads the archive
and its XML, never its binaries) and ``runner validate`` of a diagram using the FMU (a real
process: it loads the binary) must end with exit 0, 1 or 2, one ``error:`` line per problem,
no traceback, no "internal error", and nothing written outside the FMU cache.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import stat
import subprocess
import sys
import warnings
import zipfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from runner.cli.main import main
from tests.fmu_fixtures import events_fmu  # noqa: F401 (a fixture)

ROOT = Path(__file__).resolve().parents[2]
def fuzz(examples: int) -> settings:
    return settings(derandomize=True, database=None, deadline=None, max_examples=examples,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

HOSTILE_NAMES = ["../escape.txt", "/absolute.txt", "binaries/../../up.txt", "a/./../../b.so", "C:\\win.txt",
                 "binaries/linux64/../../../../etc/x", "documentation/\x00nul", "resources/" + "d/" * 200 + "f"]
XML_EDITS = [
    ('fmiVersion="2.0"', 'fmiVersion="9.9"'), ('valueReference="4"', 'valueReference="-1"'),
    ('causality="output"', 'causality="nonsense"'), ('<Real start="0.35"/>', '<Real start="nan"/>'),
    ('modelIdentifier="Events"', 'modelIdentifier="../../evil"'), ('dependencies="1 7"', 'dependencies="99"'),
    ('<ModelExchange modelIdentifier="Events"/>', ''), ('index="5"', 'index="500"'),
]


@st.composite
def mutated_archives(draw, base: bytes) -> bytes:
    """The base FMU with one to three mutations."""
    src = zipfile.ZipFile(io.BytesIO(base))
    entries = [(info, src.read(info)) for info in src.infolist()]
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["drop", "rename", "symlink", "xml_cut", "xml_junk", "xml_edit", "add"]))
        i = draw(st.integers(0, max(len(entries) - 1, 0)))
        if not entries:
            break
        info, data = entries[i]
        if kind == "drop":
            entries.pop(i)
        elif kind == "rename":
            entries[i] = (zipfile.ZipInfo(draw(st.sampled_from(HOSTILE_NAMES))), data)
        elif kind == "symlink":
            link = zipfile.ZipInfo(info.filename)
            link.external_attr = (stat.S_IFLNK | 0o777) << 16
            entries[i] = (link, draw(st.sampled_from([b"/etc/passwd", b"../../..", b"binaries"])))
        elif kind == "add":
            entries.append((zipfile.ZipInfo(draw(st.sampled_from(HOSTILE_NAMES))), b"x"))
        elif info.filename == "modelDescription.xml":
            if kind == "xml_cut":
                data = data[:draw(st.integers(0, len(data)))]
            elif kind == "xml_junk":
                at = draw(st.integers(0, len(data)))
                data = data[:at] + draw(st.binary(min_size=1, max_size=40)) + data[at:]
            else:
                old, new = draw(st.sampled_from(XML_EDITS))
                data = data.replace(old.encode(), new.encode())
            entries[i] = (info, data)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # duplicate entry names are one of the hostile cases
        for info, data in entries:
            zf.writestr(info, data)
    archive = bytearray(out.getvalue())
    for _ in range(draw(st.integers(0, 2))):  # bytes flipped anywhere, headers included
        at = draw(st.integers(0, len(archive) - 1))
        archive[at] ^= draw(st.integers(1, 255))
    return bytes(archive)


def assert_clean_end(code: int, stderr: str) -> None:
    assert code in (0, 1, 2), (code, stderr)
    assert "Traceback" not in stderr and "internal error" not in stderr, stderr
    assert all(line.startswith(("error:", "warning:")) for line in stderr.splitlines() if line), stderr


def test_fmu_info_on_mutated_archives(tmp_path_factory, monkeypatch, events_fmu):  # noqa: F811
    base = events_fmu.read_bytes()
    work = tmp_path_factory.mktemp("fuzz-info")
    monkeypatch.setenv("FMU_RUNNER_CACHE", str(work / "cache"))
    monkeypatch.chdir(work)

    @fuzz(150)
    @given(mutated_archives(base))
    def check(archive: bytes) -> None:
        path = work / "m.fmu"
        path.write_bytes(archive)
        err = io.StringIO()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            code = main(["fmu", "info", str(path)])
        assert_clean_end(code, err.getvalue())
        assert sorted(p.name for p in work.iterdir()) in (["m.fmu"], ["cache", "m.fmu"])

    check()


def test_validate_and_run_on_mutated_archives(tmp_path_factory, events_fmu):  # noqa: F811
    """As processes: a diagram whose FMU is mutated, validated and run for a few steps."""
    base = events_fmu.read_bytes()
    work = tmp_path_factory.mktemp("fuzz-run")
    (work / "d.json").write_text(json.dumps({
        "name": "fuzz", "Ts": 0.01, "t_final": 0.05,
        "blocks": {"u": {"type": "Step"}, "z": {"type": "Constant", "params": {"value": 0.0}},
                   "fmu": {"type": "FMU", "params": {"path": "m.fmu"}}},
        "connections": [["u.out", "fmu.u"], ["z.out", "fmu.k"], ["z.out", "fmu.stop"]]}))
    env = {**os.environ, "FMU_RUNNER_CACHE": str(work / "cache")}
    (work / "m.fmu").write_bytes(base)
    unmutated = subprocess.run([sys.executable, "-m", "runner.cli", "run", "--no-log", str(work / "d.json")],
                               capture_output=True, text=True, cwd=ROOT, timeout=120, env=env)
    assert unmutated.returncode == 0, unmutated.stderr  # mutations start from a diagram that runs

    @fuzz(12)
    @given(mutated_archives(base))
    def check(archive: bytes) -> None:
        (work / "m.fmu").write_bytes(archive)
        for command in (["validate"], ["run", "--no-log", "--quiet"]):
            res = subprocess.run([sys.executable, "-m", "runner.cli", *command, str(work / "d.json")],
                                 capture_output=True, text=True, cwd=ROOT, timeout=120, env=env)
            assert_clean_end(res.returncode, res.stderr)

    check()
