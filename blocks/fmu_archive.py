"""FMU archives: safe opening, extraction once into a cache, platform binaries.

An FMU is a zip archive. Before anything reads it, :func:`check_archive`
rejects a path that is not a regular file (a folder, ``/dev/zero``, a FIFO),
a file that is not a zip, a zip without ``modelDescription.xml``, any entry
that would land outside the extraction folder (a ``..`` component, an
absolute path, a drive letter, a backslash separator), a symbolic-link entry,
and an archive whose entries inflate to more than :data:`MAX_EXTRACTED`
bytes (2 GiB; ``$FMU_RUNNER_MAX_EXTRACT`` in bytes overrides it). Extraction
counts the bytes it writes as well, so a lying size field does not get past
the cap.

:func:`extract` unpacks an FMU into ``<cache>/<sha256 of the file>/``, where
``<cache>`` is ``$FMU_RUNNER_CACHE`` or ``~/.cache/fmu-runner/``. The key is
the file's content hash, so a rebuilt FMU gets a fresh folder and the same FMU
reached by different paths shares one. Extraction goes to a temporary folder
inside the cache that is renamed into place, so a crashed or concurrent run
never leaves a half-extracted FMU under the final name.

This module only needs the standard library (and fmpy for reading the model
description), so :mod:`blocks.fmu` can use it without loading the engine.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import stat
import tempfile
import zipfile
from pathlib import Path, PurePosixPath

ENV_VAR = "FMU_RUNNER_CACHE"
MAX_EXTRACTED = 2 << 30
MAX_ENV_VAR = "FMU_RUNNER_MAX_EXTRACT"
_DRIVE = re.compile(r"^[A-Za-z]:")


def max_extracted() -> int:
    """The extraction cap in bytes: ``$FMU_RUNNER_MAX_EXTRACT`` if set, else :data:`MAX_EXTRACTED`."""
    env = os.environ.get(MAX_ENV_VAR)
    return int(env) if env and env.isdigit() else MAX_EXTRACTED


class FMUFileError(ValueError):
    """An FMU file that cannot be used; the message is one line naming the file."""


def cache_root() -> Path:
    """The cache folder: ``$FMU_RUNNER_CACHE`` if set, else ``~/.cache/fmu-runner``."""
    env = os.environ.get(ENV_VAR)
    return Path(env).expanduser() if env else Path.home() / ".cache" / "fmu-runner"


def file_sha256(path: str | os.PathLike) -> str:
    _check_regular(path)
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def unsafe_entry(name: str) -> str | None:
    """Why zip entry ``name`` may not be extracted, or None if it is safe."""
    if "\\" in name:
        return "uses a backslash as path separator"
    if name.startswith("/") or _DRIVE.match(name):
        return "is an absolute path"
    if ".." in PurePosixPath(name).parts:
        return "leads outside the FMU folder ('..')"
    return None


def check_archive(path: str | os.PathLike) -> list[str]:
    """Check that ``path`` is a safe FMU archive; return its entry names.

    Raises FMUFileError with a one-line reason otherwise.
    """
    label = Path(path).name
    _check_regular(path)
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
            names = [i.filename for i in infos]
    except zipfile.BadZipFile:
        raise FMUFileError(f"FMU '{label}' is not a zip archive (an FMU is a zip file)") from None
    except OSError as exc:
        raise FMUFileError(f"FMU '{label}' cannot be read: {exc.strerror or exc}") from None
    for info in infos:
        reason = unsafe_entry(info.filename)
        if reason is None and stat.S_ISLNK(info.external_attr >> 16):
            reason = "is a symbolic link"
        if reason:
            raise FMUFileError(f"FMU '{label}' has an unsafe entry '{info.filename}' that {reason}; "
                               "refusing to extract it")
    total, cap = sum(i.file_size for i in infos), max_extracted()
    if total > cap:
        raise FMUFileError(f"FMU '{label}' inflates to {total} bytes, more than the {cap}-byte cap "
                           f"(set {MAX_ENV_VAR} to raise it)")
    if "modelDescription.xml" not in names:
        raise FMUFileError(f"FMU '{label}' has no modelDescription.xml at the top level of the archive")
    return names


def _check_regular(path: str | os.PathLike) -> None:
    """Refuse a path that is not a regular file before anything opens it."""
    label = Path(path).name
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise FMUFileError(f"FMU file '{path}' does not exist") from None
    except OSError as exc:
        raise FMUFileError(f"FMU '{label}' cannot be read: {exc.strerror or exc}") from None
    if stat.S_ISDIR(mode):
        raise FMUFileError(f"FMU '{label}' is a folder, not an FMU file")
    if not stat.S_ISREG(mode):
        raise FMUFileError(f"FMU '{path}' is not a regular file (a device, FIFO or socket)")


def read_description(path: str | os.PathLike):
    """The fmpy ModelDescription of the FMU at ``path`` (checked with :func:`check_archive`).

    A modelDescription.xml that fmpy cannot read or that fails its validation
    raises FMUFileError with the first problem on one line.
    """
    import fmpy
    from fmpy.model_description import ValidationError

    check_archive(path)
    label = Path(path).name
    try:
        return fmpy.read_model_description(str(path))
    except ValidationError as exc:
        more = f" (and {len(exc.problems) - 1} more)" if len(exc.problems) > 1 else ""
        first = " ".join(str(exc.problems[0]).split()) if exc.problems else "invalid"
        raise FMUFileError(f"FMU '{label}' has an invalid modelDescription.xml: {first}{more}") from None
    except Exception as exc:  # lxml and fmpy raise many types for a malformed XML
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise FMUFileError(f"FMU '{label}' has an unreadable modelDescription.xml: {text}") from None


def extract(path: str | os.PathLike, root: str | os.PathLike | None = None) -> Path:
    """The folder holding the extracted FMU ``path``, extracting it on first use.

    ``root`` overrides :func:`cache_root`. Safe and atomic (see the module
    docstring); raises FMUFileError for an unusable file.
    """
    root = Path(root) if root is not None else cache_root()
    target = root / file_sha256(path)
    if (target / "modelDescription.xml").is_file():
        return target
    check_archive(path)
    try:
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name[:16]}-", dir=root))
    except OSError as exc:
        raise FMUFileError(f"cannot create the FMU cache folder '{root}': {exc.strerror or exc}"
                           f" (set {ENV_VAR} to a writable folder)") from None
    written, cap = 0, max_extracted()
    try:
        base = tmp.resolve()
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                # check_archive already refused such names; this guards against
                # anything the zip module itself would still resolve outside
                dest = (base / info.filename).resolve()
                if dest != base and base not in dest.parents:
                    raise FMUFileError(f"FMU '{Path(path).name}' has an unsafe entry '{info.filename}'")
                written = _extract_capped(zf, info, dest, written, cap, Path(path).name)
        try:
            os.rename(tmp, target)
        except OSError as exc:
            # another process finished the same extraction first: use its copy
            if not (target / "modelDescription.xml").is_file():
                raise FMUFileError(f"cannot extract FMU '{Path(path).name}' into '{target}': "
                                   f"{exc.strerror or exc}") from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return target


def _extract_capped(zf: zipfile.ZipFile, info: zipfile.ZipInfo, dest: Path, written: int, cap: int,
                    label: str) -> int:
    """Write one entry as a plain file or folder, counting the bytes against ``cap``."""
    if info.is_dir():
        dest.mkdir(parents=True, exist_ok=True)
        return written
    dest.parent.mkdir(parents=True, exist_ok=True)
    with zf.open(info) as src, open(dest, "wb") as out:
        for chunk in iter(lambda: src.read(1 << 20), b""):
            written += len(chunk)
            if written > cap:
                raise FMUFileError(f"FMU '{label}' inflates to more than the {cap}-byte cap "
                                   f"(set {MAX_ENV_VAR} to raise it)")
            out.write(chunk)
    return written


_LIB_EXTENSIONS = (".so", ".dll", ".dylib")


def _entries(where: str | os.PathLike) -> list[str]:
    """Archive entry names of an FMU file, or relative file names of an extracted FMU folder."""
    if os.path.isdir(where):
        names = []
        for dirpath, _, files in os.walk(where):
            for f in files:
                names.append(Path(os.path.relpath(os.path.join(dirpath, f), where)).as_posix())
        return names
    with zipfile.ZipFile(where) as zf:
        return zf.namelist()


def binary_platforms(where: str | os.PathLike) -> list[str]:
    """Folders under ``binaries/`` that hold a shared library, e.g. ``['linux64', 'win64']``."""
    found = []
    for name in _entries(where):
        parts = PurePosixPath(name).parts
        if len(parts) == 3 and parts[0] == "binaries" and parts[2].endswith(_LIB_EXTENSIONS):
            if parts[1] not in found:
                found.append(parts[1])
    return sorted(found)


def binary_sha256(path: str | os.PathLike, model_description, model_identifier: str) -> tuple[str, str]:
    """The archive entry of the shared library this machine loads from the FMU at ``path``
    and the SHA-256 of its bytes (what a user checks before running someone else's FMU)."""
    import fmpy

    entry = f"binaries/{this_platform(model_description)}/{model_identifier}{fmpy.sharedLibraryExtension}"
    digest = hashlib.sha256()
    with zipfile.ZipFile(path) as zf, zf.open(entry) as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return entry, digest.hexdigest()


def has_sources(where: str | os.PathLike) -> bool:
    return any(n.startswith("sources/") and n.endswith((".c", ".cpp")) for n in _entries(where))


def this_platform(model_description) -> str:
    """The ``binaries/`` folder name this machine loads: FMI 1/2 ``linux64``, FMI 3 ``x86_64-linux``."""
    import fmpy

    return fmpy.platform_tuple if model_description.fmiMajorVersion >= 3 else fmpy.platform


def check_platform(model_description, unzipdir_or_path: str | os.PathLike, label: str | None = None,
                   interface: str | None = None) -> str | None:
    """Why this machine cannot load the FMU's binary, or None if it can.

    ``interface`` (``"cosimulation"`` / ``"model_exchange"``) names the
    interface whose model identifier must have a binary; None accepts either.
    The message reads ``FMU 'x.fmu' has no binary for linux64 (it has: win64)``.
    """
    import fmpy

    label = label or Path(unzipdir_or_path).name
    platform = this_platform(model_description)
    md = model_description
    wanted = {"cosimulation": [md.coSimulation], "model_exchange": [md.modelExchange],
              None: [md.coSimulation, md.modelExchange]}[interface]
    identifiers = [i.modelIdentifier for i in wanted if i is not None]
    names = set(_entries(unzipdir_or_path))
    for ident in identifiers:
        if f"binaries/{platform}/{ident}{fmpy.sharedLibraryExtension}" in names:
            return None
    have = binary_platforms(unzipdir_or_path)
    if platform in have:
        libs = ", ".join(sorted(f"{ident}{fmpy.sharedLibraryExtension}" for ident in identifiers))
        return (f"FMU '{label}' has binaries/{platform}/ but not the library it needs ({libs})")
    listed = ", ".join(have) if have else "none"
    if has_sources(unzipdir_or_path):
        listed += "; C sources, not compiled"
    return f"FMU '{label}' has no binary for {platform} (it has: {listed})"
