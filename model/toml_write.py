"""A minimal TOML writer for scenario files (``tomllib`` only reads).

Enough for what a scenario holds: strings, integers, floats (written with
``repr``, which round-trips exactly), booleans, lists, inline tables, tables
and arrays of tables.
"""

from __future__ import annotations

import re
from collections.abc import Mapping

_BARE_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _is_list(value: object) -> bool:
    return isinstance(value, (list, tuple))


def _toml_string(text: str) -> str:
    escaped = []
    for char in text:
        if char in '"\\':
            escaped.append("\\" + char)
        elif ord(char) < 0x20 or ord(char) == 0x7F:
            escaped.append(f"\\u{ord(char):04X}")
        else:
            escaped.append(char)
    return '"' + "".join(escaped) + '"'


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else _toml_string(key)


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        # repr round-trips exactly and is valid TOML for finite floats
        return repr(value)
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, Mapping):
        items = ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items())
        return "{ " + items + " }" if items else "{}"
    if _is_list(value):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


def _toml_lines(table: Mapping) -> list[str]:
    return [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items()]


def dumps(data: Mapping) -> str:
    """``data`` (a scenario in file form) as a TOML document."""
    def is_table_list(v: object) -> bool:
        return _is_list(v) and bool(v) and all(isinstance(item, Mapping) for item in v)

    plain = {k: v for k, v in data.items() if not isinstance(v, Mapping) and not is_table_list(v)}
    lines = _toml_lines(plain)
    for key, value in data.items():
        if isinstance(value, Mapping):
            lines += ["", f"[{_toml_key(key)}]", *_toml_lines(value)]
    for key, value in data.items():
        if is_table_list(value):
            for item in value:
                lines += ["", f"[[{_toml_key(key)}]]", *_toml_lines(item)]
    return "\n".join(lines) + "\n"
