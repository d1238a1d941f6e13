"""Claiming an output folder before any work: one writer, and no complete run replaced without ``--force``.

``etdac simulate`` and ``etdac paper`` call :func:`claim_out_dir` right after
the scenario and the options are checked and before anything is simulated
(issue 19, item 11: a refusal after 74 s of simulation loses the work; a
silent replacement loses the user's report).  The claim

* takes the folder's writer lock (:func:`~etdac.model.safefs.folder_lock`)
  for the whole command, so a second ``simulate`` into the same folder is
  refused in one line instead of leaving a folder that mixes two runs;
* refuses a folder that holds a complete run (a ``manifest.json``) unless
  ``--force`` was given, naming the flag;
* removes a folder it had to create when the command fails before writing
  anything into it (nothing half-written is left).
"""

from __future__ import annotations

import contextlib
import os
import stat
from collections.abc import Iterator
from pathlib import Path

from .model.errors import InputError
from .model.runfolder import MANIFEST, RUN_FILES, holds_run
from .model.safefs import folder_lock

__all__ = ["claim_out_dir"]


@contextlib.contextmanager
def claim_out_dir(out: Path, force: bool, option: str = "--out") -> Iterator[Path]:
    """Hold ``out`` (created if needed) for writing a new run during the block.

    Raises
    ------
    InputError
        Another etdac is writing into ``out``; or ``out`` holds a complete run
        and ``force`` is false.
    """
    missing = []
    probe = Path(out)
    while not os.path.lexists(probe) and probe != probe.parent:
        missing.append(probe)
        probe = probe.parent
    try:
        out.mkdir(parents=True, exist_ok=True)   # prepare_out_dir checked that it can be
    except OSError as err:
        raise InputError(option, f"cannot create {str(out)!r} ({err.strerror})", "choose a writable folder") from None
    done = False
    try:
        with folder_lock(out, option):
            _check_names(out, option)
            if holds_run(out) and not force:
                raise InputError(option, f"{str(out)!r} holds a complete run (manifest.json); writing a new one "
                                 "replaces it and deletes what was derived from it (verification.json, the "
                                 "report)", "add --force to replace it, or choose another --out")
            yield out
            done = True
    finally:
        if missing and not done:   # created here and nothing of a run written: leave no trace
            for folder in missing:
                try:
                    os.rmdir(folder)
                except OSError:
                    break


#: The files a run writes at fixed names (atomically, by a rename onto the name).
_WRITTEN = (*RUN_FILES, MANIFEST, "solution.npz", "solution.json", "verification.json", "windows.npz")


def _check_names(out: Path, option: str) -> None:
    """Refuse a folder at a name the run's files are renamed onto: the rename would fail only after the
    simulation (a file, a link or a FIFO there is replaced by the rename itself, never written through)."""
    for name in _WRITTEN:
        try:
            st = os.lstat(out / name)
        except FileNotFoundError:
            continue
        if stat.S_ISDIR(st.st_mode):
            raise InputError(option, f"{str(out / name)!r} is a folder; the run writes a file there",
                             "remove it or choose another --out")
