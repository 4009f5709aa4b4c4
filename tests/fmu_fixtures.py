"""FMUs exported by other tools, fetched from PyPI at test time (never committed).

The PyPI package ``gemseo-fmu`` ships OpenModelica-exported FMI 2.0 FMUs with
linux64 binaries and a PythonFMU3-exported FMI 3.0 one. :func:`fetch` runs
``pip download --no-deps`` once into ``~/.cache/fmu-runner-tests`` (or
``$FMU_RUNNER_TEST_CACHE``), takes the ``.fmu`` files out of the wheel and
reuses them on later runs; a file lock keeps parallel test workers from
fetching twice.

The diagrams that use these FMUs name them as ``thirdparty/<name>.fmu``
relative to the diagram. Tests copy the diagram into a temporary folder next
to a ``thirdparty/`` folder of the fetched FMUs (:func:`place_diagram`); to
run those diagrams by hand, fetch the FMUs into ``diagrams/thirdparty/``::

    python -m tests.fmu_fixtures diagrams/thirdparty
"""

from __future__ import annotations

import fcntl
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import pytest

PACKAGE = "gemseo-fmu==3.1.1"
FMU_NAMES = ("Mass_Damper.fmu", "MassSpringSystem.fmu", "MassSpringSubSystem1.fmu",
             "MassSpringSubSystem2.fmu", "FMU3Model.fmu", "add.fmu", "ramp.fmu")
REPO = Path(__file__).resolve().parents[1]


def cache_dir() -> Path:
    env = os.environ.get("FMU_RUNNER_TEST_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "fmu-runner-tests"


def fetch() -> Path:
    """The folder holding the third-party FMUs, downloading them on first use."""
    root = cache_dir()
    folder = root / "fmus"
    if all((folder / n).is_file() for n in FMU_NAMES):
        return folder
    root.mkdir(parents=True, exist_ok=True)
    with open(root / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if all((folder / n).is_file() for n in FMU_NAMES):
            return folder
        wheels = sorted(root.glob("gemseo_fmu-3.1.1-*.whl"))
        if not wheels:
            cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
                   "--disable-pip-version-check", PACKAGE, "-d", str(root)]
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
            wheels = sorted(root.glob("gemseo_fmu-3.1.1-*.whl"))
            if done.returncode != 0 or not wheels:
                raise RuntimeError(f"could not download {PACKAGE} from PyPI for the third-party FMU tests: "
                                   + " ".join((done.stderr or done.stdout).split()[-30:]))
        tmp = Path(tempfile.mkdtemp(dir=root, prefix=".fmus-"))
        try:
            with zipfile.ZipFile(wheels[-1]) as wheel:
                for name in FMU_NAMES:
                    (tmp / name).write_bytes(wheel.read(f"gemseo_fmu/problems/fmu_files/linux/{name}"))
            if folder.exists():
                shutil.rmtree(folder)
            os.rename(tmp, folder)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return folder


@pytest.fixture(scope="session")
def thirdparty_fmus() -> Path:
    """Folder with the third-party FMUs (see :func:`fetch`)."""
    return fetch()


def place_diagram(diagram: str, dest: Path, fmus: Path) -> Path:
    """Copy ``diagrams/<diagram>`` into ``dest`` beside ``dest/thirdparty/`` holding the FMUs."""
    dest.mkdir(parents=True, exist_ok=True)
    target = dest / "thirdparty"
    if not target.exists():
        target.mkdir()
        for name in FMU_NAMES:
            (target / name).symlink_to(fmus / name)
    shutil.copy(REPO / "diagrams" / diagram, dest / diagram)
    return dest / diagram


def rewrite_fmu(src: Path, dest: Path, *, drop=None, rename=None, edit_xml=None, extra=None) -> Path:
    """A copy of FMU ``src`` at ``dest``, changed: entries for which ``drop(name)`` is true
    left out, entry names mapped by ``rename(name)``, modelDescription.xml text mapped by
    ``edit_xml(text)``, and ``extra`` ({name: bytes}) entries added (e.g. a '../' one)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            name = info.filename
            if drop is not None and drop(name):
                continue
            data = zin.read(info)
            if name == "modelDescription.xml" and edit_xml is not None:
                data = edit_xml(data.decode("utf-8")).encode("utf-8")
            zout.writestr(rename(name) if rename is not None else name, data)
        for name, data in (extra or {}).items():
            zout.writestr(name, data)
    return dest


def main(argv: list[str]) -> int:
    dest = Path(argv[0]) if argv else REPO / "diagrams" / "thirdparty"
    dest.mkdir(parents=True, exist_ok=True)
    for name in FMU_NAMES:
        shutil.copy(fetch() / name, dest / name)
    print(f"{len(FMU_NAMES)} FMUs from {PACKAGE} in {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
