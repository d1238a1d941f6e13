"""Reading a scenario mapping: the schema, section by section.

Turns the TOML form (1-based agents and edges, scalars for "every agent",
per-edge tables, ``{uniform = [lo, hi]}`` draws) into the plain values the
:class:`~etdac.model.scenario.Scenario` dataclasses are built from, with the
file's spelling of every field for error messages.  Nothing here knows the
paper's rules on values (:mod:`.rules`); what is checked is types, shapes,
keys, agent and edge names, the topology's time order and, on random
specifications, that every possible draw satisfies the rules (a rule on the
specification, not on a value).
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import ScenarioError
from .expressions import Expression, parse_expression
from .rules import RULES, SYMMETRY, apply_rule
from .schema import (Edge, check_start, describe, edge_field, edge_label, final_time, integer, is_list, list_of,
                     name_of, number, table, union)

TOP_KEYS = ("name", "agents", "t_final", "seed", "parameters", "references", "initial", "topology", "bounds", "notes",
            "graph", "mechanism")
TOP_REQUIRED = TOP_KEYS[:8]
SCALAR_PARAMS = ("gamma", "mu1", "mu2")
AGENT_PARAMS = ("fbar", "delta", "alpha", "beta")
EDGE_PARAMS = ("sigma", "nu")
PARAM_KEYS = SCALAR_PARAMS + AGENT_PARAMS + EDGE_PARAMS
INITIAL_KEYS = ("z", "c", "c_hat")
BOUND_KEYS = ("eps1", "eps2")
_PHASE_KEYS = ("from", "edges")
_EDGE_KEY = re.compile(r"([0-9]+)-([0-9]+)")
_NEED = {key: f"{rule.condition} ({rule.source})" for key, rule in RULES.items()}


def _agent(value: object, field: str, n: int) -> int:
    agent = integer(value, field, 1)
    if agent > n:
        problem = f"agent {agent} does not exist (agents are 1..{n})"
        raise ScenarioError(field, problem, f"use agents 1..{n} or raise agents")
    return agent - 1


def _phase_edges(value: object, field: str, n: int) -> tuple[Edge, ...]:
    seen: dict[Edge, str] = {}
    for m, pair in enumerate(list_of(value, field, "a list of [i, j] pairs"), 1):
        item = f"{field}[{m}]"
        if not is_list(pair) or len(pair) != 2:
            raise ScenarioError(item, f"expected a pair [i, j] of agents, got {describe(pair)}", "write e.g. [1, 2]")
        i, j = _agent(pair[0], f"{item}[1]", n), _agent(pair[1], f"{item}[2]", n)
        if i == j:
            problem = f"[{i + 1}, {j + 1}] is a self-loop; the paper has a_ii = 0 (Section II-B)"
            raise ScenarioError(item, problem, "join two distinct agents")
        edge = (min(i, j), max(i, j))
        if edge in seen:
            problem = (
                f"[{i + 1}, {j + 1}] repeats {seen[edge]}; "
                "the graph is undirected (Assumption 1), so [i, j] and [j, i] are one link"
            )
            raise ScenarioError(item, problem, "list each link once")
        seen[edge] = item
    return tuple(sorted(seen))


def _phases(value: object, n: int, t_final: float) -> tuple[tuple[float, tuple[Edge, ...]], ...]:
    items = list_of(value, "topology", "a list of [[topology]] tables")
    if not items:
        problem = "has no phases; the paper needs a communication graph (Section II-B)"
        raise ScenarioError("topology", problem, "add a [[topology]] table with from = 0.0")
    phases: list[tuple[float, tuple[Edge, ...]]] = []
    for k, item in enumerate(items, 1):
        field = f"topology[{k}]"
        found = table(item, field, _PHASE_KEYS, _PHASE_KEYS)
        start = number(found["from"], f"{field}.from")
        check_start(start, f"{field}.from", phases[-1][0] if phases else None, t_final)
        phases.append((start, _phase_edges(found["edges"], f"{field}.edges", n)))
    return tuple(phases)


#: ``[graph] superset = "all-pairs"`` declares every pair of agents; above this many agents
#: (n (n - 1) / 2 = 19 900 gain pairs) an explicit list is required.
ALL_PAIRS_MAX = 200


def _superset(value: object, n: int, phases) -> tuple[Edge, ...] | None:
    """The declared superset of edges (``[graph] superset``), sorted; None when no ``[graph]`` table.

    Every phase's edges must be in it: the superset is what the compiled model
    can represent, the phases say which of its edges are active.
    """
    if value is None:
        return None
    found = table(value, "graph", ("superset",), ("superset",))
    spec = found["superset"]
    if spec == "all-pairs":
        if n > ALL_PAIRS_MAX:
            raise ScenarioError("graph.superset", f"all-pairs on {n} agents is {n * (n - 1) // 2} edges",
                                f"list the superset's edges explicitly (all-pairs is for at most {ALL_PAIRS_MAX} agents)")
        superset = tuple((i, j) for i in range(n) for j in range(i + 1, n))
    elif isinstance(spec, str):
        raise ScenarioError("graph.superset", f"unknown value {spec!r}", 'write "all-pairs" or a list of [i, j] pairs')
    else:
        superset = _phase_edges(spec, "graph.superset", n)
    known = set(superset)
    for k, (_, edges) in enumerate(phases, 1):
        for edge in edges:
            if edge not in known:
                raise ScenarioError(f"topology[{k}].edges", f"edge {edge_label(edge)} is not in graph.superset",
                                    "add it to the superset or remove it from the phase")
    return superset


def _agent_values(value: object, field: str, n: int, names: dict) -> tuple[float, ...]:
    """One number per agent; a scalar is every agent's (``names`` records that spelling)."""
    if not is_list(value):
        single = number(value, field, f"a number or a list of {n} numbers")
        names.update({f"{field}[{k}]": field for k in range(1, n + 1)})
        return (single,) * n
    if len(value) != n:
        problem = f"has {len(value)} entries but there are {n} agents"
        raise ScenarioError(field, problem, f"give {n} numbers, or one number for all agents")
    return tuple(number(item, f"{field}[{k}]") for k, item in enumerate(value, 1))


def _edge_key(key: object, field: str, n: int) -> Edge:
    match = _EDGE_KEY.fullmatch(key) if isinstance(key, str) else None
    if match is None:
        raise ScenarioError(field, f"key {key!r} is not an edge written \"i-j\"", 'write e.g. "1-2" = 5.0')
    i, j = int(match[1]), int(match[2])
    for agent in (i, j):
        if not 1 <= agent <= n:
            raise ScenarioError(field, f"agent {agent} does not exist (agents are 1..{n})", f"use agents 1..{n}")
    if i == j:
        problem = f"{key} is a self-loop; the paper has a_ii = 0 (Section II-B)"
        raise ScenarioError(field, problem, "join two distinct agents")
    return (min(i, j) - 1, max(i, j) - 1)


_PerEdge = tuple[tuple[float, ...], tuple[str, ...]]


def _edge_table(value: Mapping, field: str, edges: Sequence[Edge], n: int, key: str) -> _PerEdge:
    found: dict[Edge, tuple[float, str]] = {}
    for entry, item in value.items():
        item_field = edge_field(field, entry)
        edge = _edge_key(entry, item_field, n)
        if edge in found:
            first = found[edge][1]
            problem = f"edge {edge_label(edge)} is given twice (also as {first}); the paper needs {SYMMETRY[key]}"
            raise ScenarioError(item_field, problem, "give each undirected edge once")
        if edge not in edges:
            problem = f"{entry} is not an edge of any [[topology]] phase"
            raise ScenarioError(item_field, problem, "remove it or add the edge to a phase")
        found[edge] = (number(item, item_field), item_field)
    missing = [edge_label(e) for e in edges if e not in found]
    if missing:
        shown = ", ".join(missing[:8]) + (", ..." if len(missing) > 8 else "")
        problem = f"has no value for edge(s) {shown}"
        raise ScenarioError(field, problem, "give every edge exactly once, or one number for all edges")
    return tuple(found[e][0] for e in edges), tuple(found[e][1] for e in edges)


def _edge_values(value: object, field: str, edges: Sequence[Edge], n: int, key: str) -> _PerEdge:
    """Values per edge and the field naming each (for later messages)."""
    if isinstance(value, Mapping):
        return _edge_table(value, field, edges, n, key)
    single = number(value, field, 'a number or a per-edge table {"1-2" = ...}')
    return (single,) * len(edges), (field,) * len(edges)


def _parameters(value: object, n: int, edges: Sequence[Edge], names: dict) -> dict:
    """The ``Parameters`` fields; ``names`` gets the file's spelling of each positional field."""
    found = table(value, "parameters", PARAM_KEYS, PARAM_KEYS, _NEED)
    out = {key: number(found[key], f"parameters.{key}") for key in SCALAR_PARAMS}
    out.update({key: _agent_values(found[key], f"parameters.{key}", n, names) for key in AGENT_PARAMS})
    for key in EDGE_PARAMS:
        out[key], fields = _edge_values(found[key], f"parameters.{key}", edges, n, key)
        names.update({f"parameters.{key}[{k}]": f for k, f in enumerate(fields, 1)})
    return out


@dataclass(frozen=True)
class _Uniform:
    lo: float
    hi: float
    field: str


@dataclass(frozen=True)
class _Fixed:
    values: tuple[float, ...]
    fields: tuple[str, ...]


def _uniform(value: Mapping, field: str, key: str | None) -> _Uniform:
    table(value, field, ("uniform",), ("uniform",))
    item = f"{field}.uniform"
    pair = value["uniform"]
    if not is_list(pair) or len(pair) != 2:
        raise ScenarioError(item, f"expected [low, high], got {describe(pair)}", "write e.g. uniform = [60.0, 80.0]")
    lo, hi = number(pair[0], f"{item}[1]"), number(pair[1], f"{item}[2]")
    if lo > hi:
        raise ScenarioError(item, f"low end {lo:g} exceeds high end {hi:g}", "write [low, high] with low <= high")
    if key:
        # hi >= lo, so the low end decides whether every draw meets the rule
        apply_rule(key, lo, item)
    return _Uniform(lo, hi, item)


def _z_spec(value: object, n: int) -> _Uniform | _Fixed:
    if isinstance(value, Mapping):
        return _uniform(value, "initial.z", None)
    values = _agent_values(value, "initial.z", n, {})
    return _Fixed(values, tuple(f"initial.z[{k}]" for k in range(1, n + 1)))


def _gain_spec(value: object, key: str, edges: Sequence[Edge], n: int) -> _Uniform | _Fixed:
    field = f"initial.{key}"
    if isinstance(value, Mapping) and "uniform" in value:
        return _uniform(value, field, key)
    return _Fixed(*_edge_values(value, field, edges, n, key))


def _check_gain_ranges(c: _Uniform | _Fixed, c_hat: _Uniform | _Fixed, edges: Sequence[Edge]) -> None:
    """Reject random specs under which some edge could draw c(0) < c_hat(0) (Section III-C).

    Two fixed values are the drawn values themselves, which the Scenario checks.
    """
    need = "the paper needs c_ij(0) >= c_hat_ij(0) (Section III-C)"
    if isinstance(c, _Fixed) and isinstance(c_hat, _Fixed):
        return
    for k, edge in enumerate(edges):
        c_low = c.lo if isinstance(c, _Uniform) else c.values[k]
        c_hat_high = c_hat.hi if isinstance(c_hat, _Uniform) else c_hat.values[k]
        if c_low >= c_hat_high:
            continue
        where = f"on edge {edge_label(edge)}"
        if isinstance(c, _Uniform):
            problem = f"low end {c_low:g} is below c_hat(0) = {c_hat_high:g} {where}; {need}"
            raise ScenarioError(c.field, problem, "raise the low end of c or lower c_hat")
        if isinstance(c_hat, _Uniform):
            problem = f"high end {c_hat_high:g} exceeds c(0) = {c_low:g} {where}; {need}"
            raise ScenarioError(c_hat.field, problem, "lower the high end of c_hat or raise c")


def _draw(spec: _Uniform | _Fixed, size: int, rng: np.random.Generator) -> tuple[float, ...]:
    if isinstance(spec, _Fixed):
        return spec.values
    return tuple(float(x) for x in rng.uniform(spec.lo, spec.hi, size=size))


def _initial(value: object, n: int, edges: Sequence[Edge], seed: int, names: dict) -> tuple[tuple[float, ...], ...]:
    """Resolve z(0), c(0), c_hat(0); draws in the fixed order z, c, c_hat."""
    found = table(value, "initial", INITIAL_KEYS, INITIAL_KEYS)
    z = _z_spec(found["z"], n)
    c = _gain_spec(found["c"], "c", edges, n)
    c_hat = _gain_spec(found["c_hat"], "c_hat", edges, n)
    _check_gain_ranges(c, c_hat, edges)
    for key, spec in (("c", c), ("c_hat", c_hat)):
        fields = (spec.field,) * len(edges) if isinstance(spec, _Uniform) else spec.fields
        names.update({f'initial.{key}["{edge_label(e)}"]': f for e, f in zip(edges, fields)})  # JSON form of "i-j"
    rng = np.random.default_rng(seed)
    return _draw(z, n, rng), _draw(c, len(edges), rng), _draw(c_hat, len(edges), rng)


def _references(value: object, n: int) -> tuple[Expression, ...]:
    found = table(value, "references", ("r",), ("r",))
    formulas = list_of(found["r"], "references.r", f"a list of {n} formulas in t")
    if len(formulas) != n:
        problem = f"has {len(formulas)} formulas but there are {n} agents"
        raise ScenarioError("references.r", problem, "give exactly one reference r_i(t) per agent")
    return tuple(parse_expression(f, field=f"references.r[{k}]") for k, f in enumerate(formulas, 1))


def _bounds(value: object) -> dict:
    found = table(value, "bounds", BOUND_KEYS)
    return {key: number(found[key], f"bounds.{key}") for key in BOUND_KEYS if key in found}


def _notes(value: object) -> tuple[str, ...]:
    items = list_of(value, "notes", "a list of strings")
    for k, note in enumerate(items, 1):
        if not isinstance(note, str):
            raise ScenarioError(f"notes[{k}]", f"expected a string, got {describe(note)}", 'quote it: "..."')
    return tuple(items)


@dataclass(frozen=True)
class Parsed:
    """A scenario mapping checked against the schema, random draws done.

    ``fields`` are the arguments of ``Scenario`` (``parameters`` and
    ``bounds`` as the arguments of ``Parameters`` and ``Bounds``, ``phases``
    as ``(start, edges)`` pairs); ``names`` maps a field as the dataclasses
    name it (positional: ``parameters.sigma[2]``) to the file's spelling
    (``parameters.sigma["2-3"]``, or ``parameters.sigma`` for one number).
    """

    fields: dict
    names: dict


def parse(data: object) -> Parsed:
    """Check ``data`` against the schema and draw the random initial values.

    The paper's rules on the values are not applied here but by the
    dataclasses built from the result (see :mod:`.rules`); Assumption 2 on the
    references is, since it needs the references sampled.
    """
    top = table(data, "", TOP_KEYS, TOP_REQUIRED)
    names: dict = {}
    name = name_of(top["name"])
    n = integer(top["agents"], "agents", 1)
    t_final = final_time(top["t_final"], "t_final")
    seed = integer(top["seed"], "seed", 0)
    phases = _phases(top["topology"], n, t_final)
    superset = _superset(top.get("graph"), n, phases)
    # with a superset, every per-edge value (and draw) is over the superset: the compiled model's edges
    edges = union([e for _, e in phases]) if superset is None else superset
    # references first: their count bounds n by the file's size before scalars are expanded to n entries
    references = _references(top["references"], n)
    parameters = _parameters(top["parameters"], n, edges, names)
    bounds = _bounds(top.get("bounds", {}))
    notes = _notes(top.get("notes", []))
    z0, c0, c_hat0 = _initial(top["initial"], n, edges, seed, names)
    from .mechanisms import resolve
    mechanism, values = resolve(top.get("mechanism"), n)
    return Parsed(dict(name=name, n_agents=n, t_final=t_final, seed=seed, parameters=parameters,
                       references=references, z0=z0, edges=edges, c0=c0, c_hat0=c_hat0, phases=phases,
                       bounds=bounds, notes=notes, superset=superset, mechanism=mechanism,
                       mechanism_values=tuple(values.items())), names)
