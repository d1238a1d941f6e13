"""Reading a file a user names: regular, bounded, UTF-8 (scenario, sweep and mechanism files).

Kept apart from :mod:`.scenario` so that the mechanism registry (which the
scenario imports) and the scenario share one reader.
"""

from __future__ import annotations

import os
import stat
import tomllib
from pathlib import Path

from .errors import ScenarioError
from .schema import describe

#: Largest scenario file read (a generated 10 000-agent scenario is ~2 MB).
MAX_SCENARIO_BYTES = 64 << 20


def read_bounded(path: Path, where: str) -> bytes:
    """The bytes of a regular file of at most MAX_SCENARIO_BYTES.

    A FIFO would block forever and /dev/zero never ends: anything but a
    regular file is refused before it is opened for reading (and opened
    non-blocking, so a FIFO swapped in after the check does not hang).
    """
    if path.is_dir():
        raise IsADirectoryError(where)
    if path.exists() and not path.is_file():
        raise ScenarioError(where, "is not a regular file (a FIFO, device or socket)", "give the path of a .toml file")
    with open(os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC), "rb") as fh:
        if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):  # replaced since the check
            raise ScenarioError(where, "is not a regular file", "give the path of a .toml file")
        data = fh.read(MAX_SCENARIO_BYTES + 1)
    if len(data) > MAX_SCENARIO_BYTES:
        raise ScenarioError(where, f"is larger than {MAX_SCENARIO_BYTES >> 20} MiB", "give a scenario file")
    return data


def inline_mechanism_file(data: dict, base_dir: Path) -> None:
    """Replace ``[mechanism] file = "PATH"`` by the file's table (``definition``), PATH relative to ``base_dir``.

    The file gets the guards of every input file (regular, bounded, UTF-8,
    TOML); its contents are validated with the scenario
    (:func:`~.mechanism_file.mechanism_from_dict`).  A run folder's scenario
    then holds the definition itself, not a path that may change.
    """
    table = data.get("mechanism")
    if not isinstance(table, dict) or "file" not in table:
        return
    name = table["file"]
    if not isinstance(name, str) or not name.strip() or "\0" in name or len(name) > 4096:
        raise ScenarioError("mechanism.file", f"expected a path to a .toml file, got {describe(name)}")
    if "name" in table or "definition" in table:
        raise ScenarioError("mechanism", "needs exactly one of name (a built-in) and file (a mechanism file)")
    path = base_dir / name
    where = f"mechanism.file ({name})"
    try:
        text = read_bounded(path, where).decode("utf-8")
        definition = tomllib.loads(text)
    except FileNotFoundError:
        raise ScenarioError(where, "file not found", "the path is relative to the scenario file") from None
    except IsADirectoryError:
        raise ScenarioError(where, "is a directory, not a mechanism file", "give a .toml file") from None
    except OSError as err:
        raise ScenarioError(where, f"cannot be read: {err.strerror or err}") from None
    except UnicodeDecodeError as err:
        raise ScenarioError(where, f"is not UTF-8 text (byte {err.start})") from None
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(where, f"is not valid TOML: {' '.join(str(err).split())}", "fix the syntax") from None
    # validated here as well, so that an error names the file the user wrote and its field
    # (``mechanism.file (my.toml).guard``), not the ``definition`` the file becomes
    from .mechanism_file import mechanism_from_dict  # CasADi: only once a scenario names a mechanism file
    mechanism_from_dict(definition, source=name, field=f"mechanism.file ({name})")
    del table["file"]
    table["definition"] = definition
    table["source"] = name   # a label for reports and run folders: the file as the user named it
