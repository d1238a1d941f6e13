"""Identity of the code that computes a sweep row: a digest of etdac's own source files.

A run key names the resolved scenario, the solver settings and what is
measured; the version string alone does not change when the code does, and a
rerun of a sweep folder after a change of the loop or of a check would keep
rows computed by the old code beside new ones (seen once: 1 474 cells
differed under equal keys after the compiled loop changed).  The digest covers
every source file that can change a row's numbers (the model, the
integrators with their C, the checks, the sweep's worker): the report layer
is left out, since it only draws the rows.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
from pathlib import Path

#: Packages whose source determines a row (etdac itself holds run.py and the sweep worker).
_PACKAGES = ("etdac", "etdac.sweep", "etdac.model", "etdac.integrators", "etdac.verification")
_SUFFIXES = (".py", ".c", ".h")


def _folder(package: str) -> Path:
    # found without importing, so the digest costs no CasADi import
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError(f"etdac package {package} not found")
    return Path(next(iter(spec.submodule_search_locations)))


@functools.lru_cache(maxsize=None)
def code_digest(packages: tuple = _PACKAGES, files: tuple = ()) -> str:
    """SHA-256 (24 hex digits) over the names and contents of the row-determining source files.

    ``packages``: every source file of these packages; ``files``: ``(package, file name)``
    pairs of single files besides (``etdac identify`` names its worker's files and
    ``etdac/run.py`` this way, so an edit of a command or a report keeps its rows).
    """
    h = hashlib.sha256()
    paths = [(package, path) for package in packages for path in sorted(
        p for p in _folder(package).iterdir() if p.suffix in _SUFFIXES and p.is_file())]
    paths += [(package, _folder(package) / name) for package, name in files]
    for package, path in paths:
        data = path.read_bytes()
        h.update(f"{package}/{path.name}\0{len(data)}\0".encode())
        h.update(data)
    return h.hexdigest()[:24]
