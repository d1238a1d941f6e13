"""A run folder as one consistent result: atomic files and a manifest of their hashes.

``etdac simulate`` writes ``summary.json``, ``events.csv`` and
``trajectory.npz`` (and, when it keeps it, the dense solution
``solution.npz`` + ``solution.json``) and, last, ``manifest.json``: a fresh
run id and the SHA-256 of each file.  Results derived from the run (``verification.json``,
a report built into the folder) are added to the manifest's ``derived``
table when they are written.  So

* a folder without a manifest is incomplete (an interrupted simulate) or not
  a run folder, and is refused;
* a file whose hash differs belongs to another run (a mixed or tampered
  folder), and is refused; this holds for every file the manifest lists, the
  optional ones (the saved solution) included, and a file it does not list
  (a ``solution.npz`` copied in) is not this run's (:func:`has_run_file`);
* a derived file not in the current manifest comes from an older run and is
  not presented as this run's; simulate into an old folder removes the derived
  files etdac wrote there (and only those: a hash match proves etdac wrote
  them and nobody changed them since);
* every name in the manifest is a plain relative path, and every file is
  hashed, read or deleted as a regular file inside the folder, never through
  a link (:mod:`.safefs`), so a planted ``up -> ../..`` or ``p -> /proc/self``
  cannot make etdac read or delete anything outside it.

This module sits below every layer that reads or writes run folders.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
import uuid
from collections.abc import Iterable
from pathlib import Path

from .errors import InputError
from .safefs import canonical, read_limited, remove_if_matches, remove_stale_temps, sha256_in

__all__ = ["MANIFEST", "RUN_FILES", "atomic_write", "file_sha256", "begin_run", "finish_run", "check_run",
           "has_run_file", "add_derived", "is_derived", "holds_run"]

MANIFEST = "manifest.json"
RUN_FILES = ("summary.json", "events.csv", "trajectory.npz")
#: Folder of the long-horizon run inside a paper run folder (``etdac paper``): a name of the folder layout,
#: here so that the commands can check it without importing the report builder (matplotlib, sympy: ~1.5 s).
LONG_DIR = "long_horizon"
#: The run folder's format.  2: summary.json's ``solver`` is the grouped settings form
#: (``SolverSettings.as_dict``, settings schema 2).  A folder of an older format is
#: refused by :func:`check_run` naming both versions (re-simulating takes seconds;
#: reading old settings by guesswork could hand C a misread value).
_FORMAT = "etdac-run/2"
_FORMAT_PREFIX = "etdac-run/"
#: A manifest is small; anything larger is not ours (and is not read into memory).
_MAX_MANIFEST_BYTES = 1 << 20


def atomic_write(path: Path, data: bytes | str | Iterable[bytes]) -> None:
    """Write ``data`` (or its chunks) to ``path`` via a temporary file in the same folder and a rename.

    The temporary file is removed on any exception, KeyboardInterrupt included.
    """
    if isinstance(data, str):
        data = data.encode("utf-8")
    chunks = [data] if isinstance(data, bytes) else data
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            for chunk in chunks:
                fh.write(chunk)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; results are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a regular file's contents (a file etdac itself just wrote)."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def _read(folder: Path, any_version: bool = False) -> dict | None:
    """The manifest as a dict, or None when absent or not a manifest (of this format, unless ``any_version``).

    Read as a regular file of the folder, not through a link, and at most 1 MiB.
    """
    try:
        raw = read_limited(folder, MANIFEST, _MAX_MANIFEST_BYTES)
        data = json.loads(raw.decode("utf-8"))
    except (OSError, InputError, UnicodeDecodeError, ValueError):
        return None
    fmt = data.get("format") if isinstance(data, dict) else None
    ok = (isinstance(fmt, str) and (fmt == _FORMAT or (any_version and fmt.startswith(_FORMAT_PREFIX)))
          and isinstance(data.get("run_id"), str) and isinstance(data.get("files"), dict)
          and isinstance(data.get("derived", {}), dict))
    return data if ok else None


def _matches(folder: Path, name: object, digest: object) -> bool:
    """Whether ``folder/name`` is a regular file inside the folder (no link followed) with SHA-256 ``digest``."""
    return canonical(name) is not None and sha256_in(folder, name) == digest


def holds_run(folder: Path) -> bool:
    """Whether ``folder`` holds a run's manifest (of any etdac version): replacing it loses results."""
    return _read(folder, any_version=True) is not None


def begin_run(folder: Path) -> None:
    """Before a run is written into ``folder``: invalidate the old run and remove what etdac derived from it.

    The old manifest goes first, so an interrupted write leaves a folder that
    :func:`check_run` refuses.  Derived files are removed only when their hash
    still matches (etdac wrote them, nobody changed them); folders they leave
    empty are removed too.  Nothing is reached through a link
    (:func:`~.safefs.remove_if_matches`), and nothing else is touched except
    the temporary files a killed etdac left (:func:`~.safefs.remove_stale_temps`;
    the caller holds the folder's lock, so no etdac is writing them).
    """
    old = _read(folder, any_version=True)  # an older etdac's derived files go too
    remove_stale_temps(folder)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(folder / MANIFEST)   # unlink never follows a link: a planted one goes, its target stays
    if old is None:
        return
    # the old run's optional files (a saved solution) go too: the new run may not write them
    optional = {k: v for k, v in old["files"].items() if k not in RUN_FILES}
    for name, digest in {**optional, **old.get("derived", {})}.items():
        remove_if_matches(folder, name, digest)


def finish_run(folder: Path, names: Iterable[str] = RUN_FILES, digests: dict | None = None) -> str:
    """Record ``names`` (written into ``folder``; :data:`RUN_FILES` and optional ones) as one run.

    ``digests`` are SHA-256 the writer already computed (the saved solution's,
    100 MB and more, is not read a second time).  Returns the new run id.
    """
    run_id = uuid.uuid4().hex
    digests = digests or {}
    files = {name: digests.get(name) or file_sha256(folder / name) for name in names}
    _write(folder, {"format": _FORMAT, "run_id": run_id, "files": files, "derived": {}})
    return run_id


def _write(folder: Path, manifest: dict) -> None:
    atomic_write(folder / MANIFEST, json.dumps(manifest, indent=2, sort_keys=True) + "\n")


def check_run(folder: Path) -> str:
    """Check that ``folder`` holds one complete run; returns its run id.

    Raises
    ------
    InputError
        No manifest (an interrupted simulate, or not a simulate output), a
        manifest of another run folder format (an older etdac), or a run file
        missing or changed since simulate wrote it.
    """
    m = _read(folder, any_version=True)
    if m is None:
        raise InputError(str(folder), f"has no valid {MANIFEST}: not a complete etdac run (simulate was "
                         "interrupted, or the folder was not written by etdac simulate)",
                         "run etdac simulate --out DIR again")
    if m["format"] != _FORMAT:
        raise InputError(str(folder), f"was written by another etdac version (run folder format {m['format']}; "
                         f"this version reads {_FORMAT})", "simulate again with this version")
    for table in ("files", "derived"):
        bad = next((k for k in m.get(table, {}) if canonical(k) is None), None)
        if bad is not None:
            raise InputError(str(folder / MANIFEST), f"lists {bad[:80]!r}, which is not a plain name inside the "
                             "folder (etdac writes none such)", "run etdac simulate --out DIR again")
    for name in (*RUN_FILES, *sorted(set(m["files"]) - set(RUN_FILES))):
        if name not in m["files"] or not _matches(folder, name, m["files"][name]):
            path = folder / name
            state = ("is missing" if not os.path.lexists(path) else
                     "is not a regular file inside the folder (a link or a special file)"
                     if sha256_in(folder, name) is None else "differs from the run that wrote it")
            raise InputError(str(path), f"{state}: the folder mixes files of different runs or was "
                             "changed after simulate", "run etdac simulate --out DIR again")
    return m["run_id"]


def has_run_file(folder: Path, name: str) -> bool:
    """Whether the folder's manifest lists ``name`` as a file of its run (checked by :func:`check_run`)."""
    m = _read(folder)
    return m is not None and name in m["files"]


def add_derived(folder: Path, paths: Iterable[Path]) -> None:
    """Record files derived from the run in ``folder`` (written inside it) in its manifest."""
    m = _read(folder)
    if m is None:
        return
    root = folder.resolve()
    for p in paths:
        try:   # the name inside the folder; a file reached through a link is not recorded (nor ever deleted)
            rel = (Path(p).parent.resolve().relative_to(root) / Path(p).name).as_posix()
        except ValueError:
            continue
        digest = sha256_in(folder, rel) if canonical(rel) is not None else None
        if digest is not None:
            m["derived"][rel] = digest
    _write(folder, m)


def is_derived(folder: Path, name: str) -> bool:
    """True when ``folder/name`` is recorded as derived from the folder's current run and unchanged."""
    m = _read(folder)
    return m is not None and name in m["derived"] and _matches(folder, name, m["derived"][name])
