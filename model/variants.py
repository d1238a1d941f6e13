"""Scenario variants: ``KEY=VALUE`` overrides of the file form, validated like the file.

A scenario is derived, never edited: a variant is the file mapping (or the
resolved :meth:`Scenario.to_dict`) with some keys set, passed through
:func:`~etdac.model.scenario.scenario_from_dict` again, so every rule of the
paper is checked on the variant as on a file.  ``t_final`` is applied last
with :meth:`Scenario.with_t_final`, which drops the topology phases that
start at or after it (``dataclasses.replace(sc, t_final=2)`` refuses the
paper scenario, whose link failure is at 6 s).

Examples
--------
>>> sc = with_overrides(paper_scenario(), {"parameters.fbar": 5, "t_final": 2})
>>> sc = scenario_with_sets(paper_scenario_data(), ["seed=3", "parameters.beta=50"])  # z(0), c(0) redrawn

Overriding a resolved :class:`Scenario` keeps its drawn ``z(0)``, ``c(0)``
(they are numbers in ``to_dict``); overriding the file mapping with a new
``seed`` draws them again, as the file would.
"""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Iterable, Mapping
from typing import Any

from .errors import InputError
from .errors import ScenarioError
from .scenario import Scenario, scenario_from_dict


def parse_assignment(text: str) -> tuple[str, Any]:
    """``"parameters.fbar=5"`` -> ``("parameters.fbar", 5)``; the value is TOML, else a bare string.

    Raises
    ------
    ScenarioError
        No ``=``, or an empty or malformed key.
    """
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part.strip() for part in key.split(".")):
        raise ScenarioError("--set", f"{text!r} is not KEY=VALUE", "e.g. --set parameters.fbar=5")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare word, e.g. name=ring
    return key, value


def _set(data: dict, key: str, value: Any) -> None:
    node = data
    parts = key.split(".")
    for depth, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None and parts[:depth + 1] in (["mechanism"], ["mechanism", "parameters"]):
            # the default file has no [mechanism] table: --set mechanism.name=static makes one
            child = node[part] = {}
        if not isinstance(child, dict):
            where = ".".join(parts[:depth + 1])
            if child is None:
                raise ScenarioError(key, f"{where!r} is not a table of the scenario",
                                    "see scenarios/paper.toml for the keys")
            raise ScenarioError(key, f"{where!r} is not a table (it is {type(child).__name__})")
        node = child
    node[parts[-1]] = value


def apply_overrides(data: Mapping, overrides: Mapping[str, Any]) -> tuple[dict, float | None]:
    """A deep copy of ``data`` with the dotted keys set; ``t_final`` is returned apart, not set."""
    out = copy.deepcopy(dict(data))
    t_final = None
    for key, value in overrides.items():
        if key == "t_final":
            t_final = value
            continue
        _set(out, key, value)
    return out, t_final


def scenario_with_sets(data: Mapping, sets: Iterable[str], source: str = "--set", base_dir=None) -> Scenario:
    """Validate ``data`` with every ``KEY=VALUE`` of ``sets`` applied (later ones win).

    ``mechanism.file`` set here is read relative to ``base_dir`` (the scenario
    file's folder; default: the working directory).

    Raises
    ------
    ScenarioError, ExpressionError
        A malformed assignment, or the variant breaks a rule of the schema or
        the paper (the field names the key).
    """
    pairs = dict(parse_assignment(s) for s in sets)
    return _resolve(data, pairs, source, base_dir)


def with_overrides(scenario: Scenario, overrides: Mapping[str, Any]) -> Scenario:
    """``scenario`` with dotted-key ``overrides`` of its file form, validated again."""
    return _resolve(scenario.to_dict(), dict(overrides), "<overrides>")


def _resolve(data: Mapping, overrides: dict, source: str, base_dir=None) -> Scenario:
    new, t_final = apply_overrides(data, overrides)
    _one_mechanism(new, overrides, base_dir)
    if t_final is not None and isinstance(new.get("t_final"), (int, float)) and isinstance(t_final, (int, float)):
        # validate at the longer horizon, then cut: phases after t_final are dropped, not an error
        new["t_final"] = max(float(new["t_final"]), float(t_final))
    try:
        sc = scenario_from_dict(new)
        return sc.with_t_final(t_final) if t_final is not None else sc
    except InputError as err:
        raise type(err)(f"{source} {err.field}" if source != "<overrides>" else err.field,
                        err.problem, err.fix) from None


def _one_mechanism(new: dict, overrides: Mapping, base_dir) -> None:
    """A ``--set`` of ``mechanism.name`` or ``mechanism.file`` replaces the file's choice (and its parameters)."""
    table = new.get("mechanism")
    if not isinstance(table, dict):
        return
    chosen = [k for k in ("name", "file") if f"mechanism.{k}" in overrides]
    if chosen:
        for other in ("name", "file", "definition", "source"):
            if other not in chosen:
                table.pop(other, None)
        if not any(k.startswith("mechanism.parameters") for k in overrides):
            table.pop("parameters", None)
    if "file" in table:
        from pathlib import Path

        from .scenario import inline_mechanism_file
        inline_mechanism_file(new, Path.cwd() if base_dir is None else Path(base_dir))
