"""The scenario schema's building blocks: types, shapes and field names.

Small checks every section of a scenario file uses (a number, an integer, a
table with known keys, a list), the file's spelling of fields and edges
(``parameters.delta[3]``, ``"2-7"``), and the topology's time rules.  The
paper's assumptions are not here but in :mod:`.rules`.
"""

from __future__ import annotations

import difflib
import json
import math
import numbers
from collections.abc import Mapping, Sequence

import numpy as np

from .errors import ScenarioError

Edge = tuple[int, int]

MAX_NAME = 100


def edge_label(edge: Edge) -> str:
    """File form of a 0-based edge.

    Parameters
    ----------
    edge : tuple of int
        ``(i, j)`` with ``i < j``, 0-based.

    Returns
    -------
    str
        ``"i-j"`` numbered from 1, e.g. ``(1, 6) -> "2-7"``.
    """
    return f"{edge[0] + 1}-{edge[1] + 1}"


def join(field: str, key: object) -> str:
    # keys come from the user; repr keeps a key with a newline on one line
    shown = key if isinstance(key, str) and key.isprintable() and key else repr(key)
    return f"{field}.{shown}" if field else shown


def edge_field(field: str, key: object) -> str:
    return f"{field}[{json.dumps(key) if isinstance(key, str) else repr(key)}]"


def describe(value: object) -> str:
    text = repr(value)
    text = text if len(text) <= 30 else text[:27] + "..."
    return f"{type(value).__name__} {text}"


#: Largest magnitude of any number in a scenario.  The flow multiplies a few
#: of them (gains times states times references), so anything near the double
#: range (1e308) overflows at once; 1e100 leaves room for three factors.
MAX_MAGNITUDE = 1e100
#: Shortest horizon [s]: 1e4 times the event bracket width root_tol = 1e-13 s.
MIN_HORIZON = 1e-9
#: Shortest phase before the last, relative to max(1 s, t_final): far above the step round-off (~1e-15 relative).
MIN_PHASE = 1e-9


def is_number(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def is_list(value: object) -> bool:
    return isinstance(value, (list, tuple))


def number(value: object, field: str, expected: str = "a number") -> float:
    if not is_number(value):
        raise ScenarioError(field, f"expected {expected}, got {describe(value)}", "write a plain number such as 1.0")
    try:
        number = float(value)
    except OverflowError:  # an integer literal with hundreds of digits
        raise ScenarioError(field, f"{describe(value)} is too large for a float", "use a finite value") from None
    if not math.isfinite(number):
        raise ScenarioError(field, f"{number} is not a finite number", "use a finite value")
    if abs(number) > MAX_MAGNITUDE:
        raise ScenarioError(field, f"{number:g} is beyond +-{MAX_MAGNITUDE:g}: the closed loop multiplies such values "
                            "and overflows double precision", "use a physically meaningful magnitude")
    return number


def integer(value: object, field: str, minimum: int) -> int:
    if not isinstance(value, numbers.Integral) or isinstance(value, (bool, np.bool_)):
        raise ScenarioError(field, f"expected an integer, got {describe(value)}", f"write a whole number >= {minimum}")
    if value < minimum:
        raise ScenarioError(field, f"{value} is below {minimum}", f"write a whole number >= {minimum}")
    return int(value)


def table(value: object, field: str, allowed: Sequence[str], required: Sequence[str] = (),
          need: Mapping[str, str] | None = None) -> Mapping:
    """``value`` as a table with keys from ``allowed``, every ``required`` key present.

    ``need`` maps a required key to what the paper needs of it, for the message.
    """
    if not isinstance(value, Mapping):
        where = field or "scenario"
        raise ScenarioError(where, f"expected a table, got {describe(value)}", "see scenarios/paper.toml")
    for key in value:
        if key not in allowed:
            close = difflib.get_close_matches(str(key), allowed, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ScenarioError(
                join(field, key),
                f"unknown key {key!r}{hint}; allowed keys: {', '.join(allowed)}",
                "remove or rename it",
            )
    for key in required:
        if key not in value:
            why = f"; the paper needs {need[key]}" if need and key in need else ""
            raise ScenarioError(join(field, key), f"is missing{why}", f"add {key} = ... (see scenarios/paper.toml)")
    return value


def list_of(value: object, field: str, expected: str) -> Sequence:
    if not is_list(value):
        raise ScenarioError(field, f"expected {expected}, got {describe(value)}", "see scenarios/paper.toml")
    return value



def is_index_pair(pair: object) -> bool:
    return (
        isinstance(pair, tuple)
        and len(pair) == 2
        and all(isinstance(a, int) and not isinstance(a, bool) for a in pair)
    )


def check_edges_tuple(edges: object, field: str) -> None:
    if not isinstance(edges, tuple):
        raise ScenarioError(field, f"expected a tuple of 0-based (i, j) pairs, got {describe(edges)}")
    for pair in edges:
        if not is_index_pair(pair) or not 0 <= pair[0] < pair[1]:
            raise ScenarioError(field, f"edge {pair!r} is not a 0-based pair (i, j) with 0 <= i < j")
    if list(edges) != sorted(set(edges)):
        raise ScenarioError(field, "edges must be sorted and distinct")



def name_of(value: object) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ScenarioError("name", f"expected a non-empty string, got {describe(value)}", 'write e.g. name = "paper"')
    if len(value) > MAX_NAME or not value.isprintable():
        raise ScenarioError("name", f"must be one printable line of at most {MAX_NAME} characters", "shorten it")
    return value


def final_time(value: object, field: str) -> float:
    t_final = number(value, field)
    if t_final <= 0:
        raise ScenarioError(field, f"t_final = {t_final:g} is not positive", "use a simulation end time > 0, e.g. 20.0")
    if t_final < MIN_HORIZON:
        raise ScenarioError(field, f"t_final = {t_final:g} s is shorter than {MIN_HORIZON:g} s, within a few event "
                            "brackets (root_tol 1e-13 s) of the start", "use a simulation end time of at least 1e-9 s")
    return t_final


def check_start(start: float, field: str, previous: float | None, t_final: float) -> None:
    if previous is None and start != 0.0:
        problem = f"the first phase starts at {start:g}, not 0.0; the graph must be defined from t = 0"
        raise ScenarioError(field, problem, "set from = 0.0")
    if previous is not None and start <= previous:
        problem = f"from = {start:g} does not come after the previous phase's from = {previous:g}"
        raise ScenarioError(field, problem, "list phases in strictly increasing from")
    shortest = MIN_PHASE * max(1.0, t_final)
    if previous is not None and start - previous < shortest:
        # a phase within round-off of its start ended the run in a step size underflow after 0 steps
        problem = (f"from = {start:g} leaves the previous phase {start - previous:.3g} s, shorter than the "
                   f"{shortest:.3g} s a phase must last ({MIN_PHASE:g} of max(1 s, t_final))")
        raise ScenarioError(field, problem, "merge the two phases or move this one later")
    if start >= t_final:
        problem = f"from = {start:g} is not before t_final = {t_final:g}"
        raise ScenarioError(field, problem, "drop the phase or raise t_final")


def union(edge_lists: Sequence[Sequence[Edge]]) -> tuple[Edge, ...]:
    """The sorted union of several edge lists (the scenario's ``edges`` from its phases')."""
    return tuple(sorted({edge for edges in edge_lists for edge in edges}))



def active_edges(phase_edges: Sequence, superset: Sequence[Edge] | None, n_phases: int) -> tuple:
    """One sorted edge tuple per phase, each edge inside ``superset`` (``Scenario.with_edges``)."""
    if superset is None:
        raise ScenarioError("graph.superset", "is not declared, so the edges are part of the model's structure",
                            'add [graph] superset = "all-pairs" to the base scenario')
    phase_edges = list(phase_edges)
    if len(phase_edges) != n_phases:
        raise ScenarioError("topology", f"{len(phase_edges)} edge lists for {n_phases} phases",
                            "give one edge list per phase")
    known, out = set(superset), []
    for k, edges in enumerate(phase_edges, 1):
        found = {(min(int(i), int(j)), max(int(i), int(j))) for i, j in edges}
        outside = sorted(e for e in found if e not in known)
        if outside:
            raise ScenarioError(f"topology[{k}].edges", f"edge {edge_label(outside[0])} is not in graph.superset",
                                "choose edges of the superset")
        out.append(tuple(sorted(found)))
    return tuple(out)


def check_superset(superset: object, edges: tuple, phase_edges: Sequence, n: int) -> None:
    """A Scenario's declared superset: sorted pairs of its agents, equal to ``edges``, holding every phase's edges."""
    check_edges_tuple(superset, "graph.superset")
    if superset != edges or any(j >= n for _, j in superset):
        raise ScenarioError("graph.superset", "must equal edges and name agents of the scenario")
    known = set(superset)
    for k, phase in enumerate(phase_edges, 1):
        if any(e not in known for e in phase):
            raise ScenarioError(f"topology[{k}].edges", "has an edge outside graph.superset")
